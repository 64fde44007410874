"""Quick start without rl-zoo3: the README's main job (QTOpt on PandaReach-v3) in plain Python.

The hyperparameters are read from the ``PandaReach-v3`` entry of ``hyperparams/qtopt.yml`` (the copy installed
with the package), the budget and evaluation schedule are those of ``python -m rl_zoo3.train --algo qtopt --env
PandaReach-v3 -n 3000 --eval-freq 1000 --eval-episodes 20``: a progress bar while training, the success rate of
20 deterministic test episodes every 1000 steps, and the final one at the end. Run with::

    OMP_NUM_THREADS=1 python -m sb3_qtopt.quickstart [--steps N] [--eval-freq N] [--eval-episodes N] [--seed S]
        [--conf FILE]

The test episodes follow the benchmarks' protocol (:func:`sb3_qtopt.common.evaluation.evaluate_success`: fresh
envs, seeded resets, the real goals), so the numbers can differ a little from rl-zoo3's ``EvalCallback``.
"""

import argparse
import functools
import os
import time
from collections.abc import Callable

import gymnasium as gym
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

from sb3_qtopt import QTOpt
from sb3_qtopt.common.envs import ensure_panda_gym_registered
from sb3_qtopt.common.evaluation import evaluate_success

#: The entry of the hyperparameter file the quick start trains with.
RECIPE_ENV_ID = "PandaReach-v3"


def _wrapper_chain(specs: list[tuple[str, dict]]) -> Callable[[gym.Env], gym.Env] | None:
    """The entry's ``env_wrapper`` list as one callable for ``make_vec_env``, innermost first (as rl-zoo3 applies it)."""
    from zoo_plugin.recipes import import_name

    wrappers = [functools.partial(import_name(name), **kwargs) for name, kwargs in specs]
    if not wrappers:
        return None

    def wrap(env: gym.Env) -> gym.Env:
        for wrapper in wrappers:
            env = wrapper(env)
        return env

    return wrap


def make_model(
    env_id: str = RECIPE_ENV_ID, seed: int = 0, conf: str | os.PathLike = "qtopt.yml", net_arch: list[int] | None = None
) -> QTOpt:
    """
    QTOpt with the settings of the ``PandaReach-v3`` entry, on a new env (Monitor and the entry's wrappers, as the zoo).

    :param env_id: Panda task to train on.
    :param seed: Seed of the model and the env.
    :param conf: Hyperparameter file: a shipped one's name or a path (the zoo's ``-conf``).
    :param net_arch: Hidden layers instead of the entry's.
    :return: The model.
    """
    # Read where the zoo reads it, so that the quick start trains the yml's recipe and nothing else.
    from zoo_plugin.recipes import constructor_kwargs, named_specs, read_entry

    entry = read_entry(RECIPE_ENV_ID, conf)
    kwargs = constructor_kwargs(entry)
    if net_arch is not None:
        kwargs["policy_kwargs"] = {**(kwargs.get("policy_kwargs") or {}), "net_arch": net_arch}
    ensure_panda_gym_registered(env_id)
    env = make_vec_env(env_id, n_envs=1, seed=seed, wrapper_class=_wrapper_chain(named_specs(entry.get("env_wrapper"))))
    return QTOpt(entry["policy"], env, seed=seed, verbose=0, **kwargs)


class SuccessRateCallback(BaseCallback):
    """
    Print the success rate of the deterministic policy every ``eval_freq`` steps.

    :param env_id: Env of the test episodes (made fresh for each evaluation).
    :param eval_freq: Steps between two evaluations.
    :param n_episodes: Test episodes per evaluation.
    :param seed: Seed of the first test episode.
    """

    def __init__(self, env_id: str, eval_freq: int, n_episodes: int, seed: int) -> None:
        super().__init__()
        self.env_id = env_id
        self.eval_freq = eval_freq
        self.n_episodes = n_episodes
        self.seed = seed
        self.results: list[tuple[int, float]] = []

    def _on_step(self) -> bool:
        if self.eval_freq > 0 and self.n_calls % self.eval_freq == 0:
            result = evaluate_success(self.model, self.env_id, n_episodes=self.n_episodes, seed=self.seed)
            self.results.append((self.num_timesteps, result["success_rate"]))
            self.logger.record("eval/success_rate", result["success_rate"])
            print(
                f"Eval num_timesteps={self.num_timesteps}: Success rate: {result['success_rate']:.2%} "
                f"({self.n_episodes} episodes, mean length {result['mean_episode_length']:.1f})",
                flush=True,
            )
        return True


def main(argv: list[str] | None = None) -> float:
    """
    :param argv: Command-line arguments (default: ``sys.argv[1:]``).
    :return: The final success rate.
    """
    parser = argparse.ArgumentParser(
        description="Train QTOpt on PandaReach-v3 with the zoo's settings and report its success rate."
    )
    parser.add_argument("--env", default="PandaReach-v3", help="Panda task (trained with PandaReach-v3's settings)")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--eval-freq", type=int, default=1000, help="steps between evaluations (0: only at the end)")
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--net-arch", type=int, nargs="+", default=None, help="hidden layers (default: the entry's)")
    parser.add_argument("--conf", default="qtopt.yml", help="hyperparameter file to read PandaReach-v3's entry from")
    args = parser.parse_args(argv)
    th.set_num_threads(1)

    model = make_model(args.env, args.seed, args.conf, args.net_arch)
    env = model.get_env()
    # Test episodes seeded apart from the training ones, with the protocol of the benchmarks
    evaluation = SuccessRateCallback(args.env, args.eval_freq, args.eval_episodes, seed=args.seed + 10_000)
    start = time.perf_counter()
    model.learn(args.steps, callback=evaluation, progress_bar=not args.no_progress)
    elapsed = time.perf_counter() - start

    if evaluation.results and evaluation.results[-1][0] == model.num_timesteps:
        rate = evaluation.results[-1][1]
    else:
        rate = evaluate_success(model, args.env, n_episodes=args.eval_episodes, seed=args.seed + 10_000)["success_rate"]
    print(
        f"{args.env}: {model.num_timesteps} steps in {elapsed:.0f} s, "
        f"success rate {rate:.2f} over {args.eval_episodes} episodes"
    )
    env.close()
    return rate


if __name__ == "__main__":
    main()
