"""rl-zoo3 training through ``sb3_qtopt.distributed.learn``: ``python -m sb3_qtopt.distributed.train --env ENV [...]``.

Everything rl-zoo3's ``train`` does (hyperparameters from ``hyperparams/qtopt.yml``, env wrappers, callbacks,
evaluation, checkpoints, saving under ``-f logs/``) stays the zoo's; only the model's ``learn`` is replaced by the
distributed one. Options of this script come first, every other argument goes to ``rl_zoo3.train`` as it is::

    python -m sb3_qtopt.distributed.train --env PandaPickAndPlace-v3 --n-collectors 2 -n 150000 --seed 0
    python -m sb3_qtopt.distributed.train --env PandaPush-v3 --ray-address auto --eval-freq 5000

This glue lives in the zoo plugin, so that ``sb3_qtopt.distributed`` itself never imports rl-zoo3.
"""

import argparse
import sys
from typing import Any

from sb3_qtopt.common.extras import is_missing, missing_extra
from zoo_plugin import ALGO_NAME, default_hyperparams_file


class DistributedModel:
    """
    The model as rl-zoo3's ``ExperimentManager`` sees it: ``learn()`` is ``distributed.learn``, every other
    attribute is the model's (a proxy rather than an attribute set on the model, which ``save()`` would pickle).

    :param model: The QTOpt model the zoo built.
    :param options: Arguments of ``distributed.learn`` (``n_collectors``, ``ray_address``...).
    """

    def __init__(self, model: Any, **options: Any) -> None:
        self._model = model
        self._options = options

    def learn(
        self,
        total_timesteps: int,
        callback: Any = None,
        log_interval: int | None = 4,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
        **_: Any,
    ) -> Any:
        from sb3_qtopt.distributed import learn

        return learn(
            self._model,
            total_timesteps,
            callback=callback,
            progress_bar=progress_bar,
            log_interval=log_interval,
            reset_num_timesteps=reset_num_timesteps,
            **self._options,
        )

    def __getattr__(self, name: str) -> Any:
        return getattr(self._model, name)


def make_parser() -> argparse.ArgumentParser:
    """
    :return: The parser of this script's own options (``--help`` is handled by :func:`main`, with rl-zoo3's).
    """
    parser = argparse.ArgumentParser(
        prog="python -m sb3_qtopt.distributed.train",
        description="Train QT-Opt with rl-zoo3 through sb3_qtopt.distributed.learn. Every other argument is "
        "rl_zoo3.train's (listed after these), with --algo qtopt.",
        add_help=False,
    )
    parser.add_argument("-h", "--help", action="store_true", help="show this help (and rl_zoo3.train's) and exit")
    parser.add_argument("--env", required=True, help="environment id (an entry of the yml)")
    parser.add_argument("--n-collectors", type=int, default=1, help="Ray actors collecting experience (default: 1)")
    parser.add_argument("--n-bellman-updaters", type=int, default=1, help="Ray actors computing TD targets (default: 1)")
    parser.add_argument("--envs-per-collector", type=int, default=1, help="envs of each collector (default: 1)")
    parser.add_argument("--ray-address", default=None, help="'auto' or 'ray://host:port' (default: a local Ray)")
    parser.add_argument("--conf", default=None, help="hyperparameter yml (default: the installed hyperparams/qtopt.yml)")
    return parser


def parse_args(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    """
    :param argv: Command-line arguments (without the program name), not asking for ``--help``.
    :return: This script's options and the arguments left for ``rl_zoo3.train``.
    """
    parser = make_parser()
    args, rest = parser.parse_known_args(argv)
    if any(flag in rest for flag in ("-optimize", "--optimize-hyperparameters")):
        parser.error("hyperparameter search runs through python -m rl_zoo3.train (one synchronous learner per trial)")
    return args, rest


def run_zoo_train(argv: list[str]) -> None:
    """
    Run ``rl_zoo3.train`` as if called with these arguments.

    :param argv: Its command-line arguments (without the program name).
    """
    import rl_zoo3.train  # registers the qtopt algorithm (zoo_plugin's import hook)

    saved_argv = sys.argv
    sys.argv = [saved_argv[0], *argv]
    try:
        rl_zoo3.train.train()
    finally:
        sys.argv = saved_argv


def main(argv: list[str] | None = None) -> None:
    """
    :param argv: Command-line arguments (default: ``sys.argv[1:]``).
    """
    argv = sys.argv[1:] if argv is None else argv
    if "-h" in argv or "--help" in argv:
        # This script's options, then every option of rl_zoo3.train (its own --help, which exits)
        make_parser().print_help()
        print("\nOptions of rl_zoo3.train, which takes every other argument (--algo is qtopt):\n", flush=True)
        run_zoo_train(["--help"])
        return
    args, rest = parse_args(argv)
    try:
        import ray  # noqa: F401  (checked before the zoo builds envs and model)
    except ImportError as error:
        if not is_missing(error, "ray"):
            raise
        raise missing_extra("ray", "distributed", "python -m sb3_qtopt.distributed.train") from error
    from rl_zoo3.exp_manager import ExperimentManager

    conf = args.conf or default_hyperparams_file()
    options = dict(
        n_collectors=args.n_collectors,
        n_bellman_updaters=args.n_bellman_updaters,
        ray_address=args.ray_address,
        envs_per_collector=args.envs_per_collector,
    )
    original = ExperimentManager.setup_experiment

    def setup_experiment(self: Any) -> Any:
        result = original(self)
        if result is None or result[0] is None:
            return result
        return DistributedModel(result[0], **options), result[1]

    # rl_zoo3.train builds everything and then calls exp_manager.learn(model) and save_trained_model(model):
    # handing it the proxy is the one change.
    ExperimentManager.setup_experiment = setup_experiment  # type: ignore[method-assign]
    try:
        run_zoo_train(["--algo", ALGO_NAME, "--env", args.env, *(["-conf", str(conf)] if conf else []), *rest])
    finally:
        ExperimentManager.setup_experiment = original  # type: ignore[method-assign]
