"""
Patches that teach rl-zoo3 about QT-Opt.

:mod:`zoo_plugin._hook` calls ``patch_utils``, ``patch_hyperparams_opt`` and ``patch_exp_manager``
right after the corresponding rl-zoo3 module has executed, i.e. before ``train.py``/``enjoy.py``
bind its names. Every patch is idempotent and changes rl-zoo3's behaviour for ``--algo qtopt`` only,
except where rl-zoo3 tests for ``HerReplayBuffer`` by equality or by substring: there the test
becomes ``issubclass`` for every algorithm, so that our ``HerReplayBuffer`` subclasses get the same
treatment as the original.

This module is only imported once rl-zoo3 (and therefore torch and SB3) is being imported.
"""

from __future__ import annotations

import contextvars
import functools
import importlib
import inspect
import os
import sys
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import yaml
from stable_baselines3 import HerReplayBuffer

from zoo_plugin import ALGO_NAME, default_hyperparams_file

# Attribute set on every callable we wrap, so that a second patch (reload, late ``register()``) is a no-op.
_WRAPPED = "__sb3_qtopt_zoo_wrapped__"

# Names that yml strings (``replay_buffer_class``, ``replay_buffer_kwargs``, ``policy_kwargs``) and ``-params``
# values may use without a module path, like rl-zoo3's own ``HerReplayBuffer``: name -> module that defines it.
EXPORTED_NAMES: dict[str, str] = {
    "QTOpt": "sb3_qtopt",
    "HerHggReplayBuffer": "sb3_qtopt.buffers",
    "EnergyDynamicBuffer": "sb3_qtopt.buffers",
    "HGGGoalWrapper": "sb3_qtopt.buffers",
    "HGGCallback": "sb3_qtopt.hgg",
    "PDExpertCallback": "sb3_qtopt.offline",
    "ExpertCallback": "sb3_qtopt.offline",
}


@dataclass
class ActiveTrial:
    """
    The configuration an ``ExperimentManager.objective`` call optimises, and what its sampler chose for the
    trial's callbacks.

    :param hyperparams: The manager's preprocessed hyperparameters (``callback`` is no longer among them).
    :param callbacks: The manager's ``specified_callbacks``, the very object the objective later hands to
        ``get_callback_list``.
    :param trial_callbacks: The trial's callback list, when the sampler returned one (HGG's sampled constants).
    :param applied: Whether ``get_callback_list`` has built the trial's callbacks from ``trial_callbacks``.
    """

    hyperparams: dict[str, Any]
    callbacks: Any
    trial_callbacks: Any = None
    applied: bool = False


# Set while ``ExperimentManager.objective`` runs. The samplers get the buffer class and the callback list
# from here (rl-zoo3 only hands them ``using_her_replay_buffer`` and the buffer kwargs), and the trial's
# callbacks are built from what the sampler chose for them. A context variable keeps Optuna's ``--n-jobs``
# threads apart: each trial runs its objective in its own thread, on the one shared manager.
_ACTIVE_TRIAL: contextvars.ContextVar[ActiveTrial | None] = contextvars.ContextVar("sb3_qtopt_active_trial", default=None)

# Keyword-dict hyperparameters that a study's trial only partly sets: merged into the configured value
# instead of replacing it when a trial is loaded with ``--trial-id``.
MERGED_KWARGS_KEYS = ("policy_kwargs", "replay_buffer_kwargs")


# --------------------------------------------------------------------------------------------- helpers
def _mark_wrapped(wrapper: Callable, original: Callable) -> Callable:
    functools.update_wrapper(wrapper, original)
    setattr(wrapper, _WRAPPED, True)
    return wrapper


def _is_wrapped(func: Any) -> bool:
    return bool(getattr(func, _WRAPPED, False))


def eval_namespace() -> dict[str, Any]:
    """
    Objects that our yml strings may name, e.g. ``replay_buffer_class: HerHggReplayBuffer``.

    Components that fail to import are skipped with a warning: the others stay usable.

    :return: Name -> object, plus the ``sb3_qtopt`` package for dotted names (a new dict each call).
    """
    return dict(_load_eval_namespace())


@functools.cache  # imported and warned about once per process
def _load_eval_namespace() -> dict[str, Any]:
    import sb3_qtopt

    namespace: dict[str, Any] = {"sb3_qtopt": sb3_qtopt}
    for name, module_name in EXPORTED_NAMES.items():
        try:
            namespace[name] = getattr(importlib.import_module(module_name), name)
        except Exception as exc:  # one broken component must not hide QT-Opt from the zoo
            warnings.warn(f"sb3-qtopt: {module_name}.{name} is not available to rl-zoo3 configs: {exc!r}", RuntimeWarning)
    return namespace


def _inject_names(namespace: dict[str, Any]) -> None:
    # setdefault: never shadow a name of rl-zoo3 itself.
    for name, obj in eval_namespace().items():
        namespace.setdefault(name, obj)


def is_her_buffer(buffer_class: Any) -> bool:
    """
    :param buffer_class: A ``replay_buffer_class`` value (class, ``None``, ...).
    :return: Whether it is ``HerReplayBuffer`` or a subclass of it.
    """
    return isinstance(buffer_class, type) and issubclass(buffer_class, HerReplayBuffer)


def resolve_buffer_class(value: Any) -> type | None:
    """
    Turn a ``replay_buffer_class`` value of a config into a class, as rl-zoo3 does when training.

    :param value: A class, a name evaluated in ``rl_zoo3.exp_manager``'s namespace (``"HerReplayBuffer"``,
        ``"HerHggReplayBuffer"``) or a dotted path.
    :return: The class, or ``None`` when it cannot be resolved.
    """
    if isinstance(value, type):
        return value
    if not isinstance(value, str) or not value.strip():
        return None
    exp_manager = sys.modules.get("rl_zoo3.exp_manager")
    namespace = {**(vars(exp_manager) if exp_manager is not None else {}), **eval_namespace()}
    try:
        # Same evaluation as rl-zoo3's ``_preprocess_hyperparams`` (configs are trusted code there too).
        resolved = eval(value, namespace)
    except Exception:
        module_name, _, name = value.strip().rpartition(".")
        try:
            resolved = getattr(importlib.import_module(module_name), name)
        except (ImportError, AttributeError, ValueError):
            return None
    return resolved if isinstance(resolved, type) else None


class HerBufferName(str):
    """
    ``replay_buffer_class`` name for which ``"HerReplayBuffer" in name`` answers "does loading this model
    need the environment?", i.e. ``issubclass(cls, HerReplayBuffer)``, instead of a substring test.

    ``rl_zoo3.enjoy`` passes ``env=`` to ``ALGOS[algo].load()`` only when that test holds, and SB3 cannot
    rebuild a HER buffer (ours included) without it.

    :param name: The configured name.
    :param needs_env: Value of the ``"HerReplayBuffer" in name`` test.
    """

    needs_env: bool

    def __new__(cls, name: str, needs_env: bool) -> HerBufferName:
        obj = super().__new__(cls, name)
        obj.needs_env = needs_env
        return obj

    def __contains__(self, item: object) -> bool:
        if item == "HerReplayBuffer":
            return self.needs_env
        return super().__contains__(item)  # type: ignore[operator]

    def __reduce__(self) -> tuple[type, tuple[str]]:
        # Pickled / dumped as the plain string it stands for.
        return str, (str(self),)


def _trained_algo(stats_path: str) -> str | None:
    """
    :param stats_path: ``<log folder>/<algo>/<env>_<id>/<env>`` folder of a run trained by rl-zoo3.
    :return: The ``--algo`` recorded in its ``args.yml``, if any.
    """
    args_file = os.path.join(stats_path, "args.yml")
    if not os.path.isfile(args_file):
        return None
    try:
        with open(args_file) as file:
            # rl-zoo3 writes this file with python tags and reads it back with the same loader.
            return yaml.load(file, Loader=yaml.UnsafeLoader).get("algo")
    except Exception:
        return None


def _mark_her_buffer(hyperparams: dict[str, Any], stats_path: str) -> None:
    value = hyperparams.get("replay_buffer_class")
    trained_with_qtopt = _trained_algo(stats_path) == ALGO_NAME
    if value is None and not trained_with_qtopt:
        return
    # QTOpt picks a HER buffer by itself for goal-conditioned envs when none is configured, and passing
    # the env to load() is harmless otherwise: a QT-Opt model always gets it.
    needs_env = trained_with_qtopt or is_her_buffer(resolve_buffer_class(value))
    name = "" if value is None else str(value)
    if isinstance(value, type):
        # A class given with ``-params`` is saved as a python tag: rl-zoo3's substring test would raise.
        name = f"{value.__module__}.{value.__qualname__}"
    hyperparams["replay_buffer_class"] = HerBufferName(name, needs_env)


def _rebind(original: Callable, replacement: Callable) -> None:
    # Modules imported before a late ``register()`` keep the original under their own name.
    for name, module in list(sys.modules.items()):
        if (name == "rl_zoo3" or name.startswith("rl_zoo3.")) and module is not None:
            for attr, value in list(vars(module).items()):
                if value is original:
                    setattr(module, attr, replacement)


# ------------------------------------------------------------------------------------------ rl_zoo3.utils
def patch_utils(utils: ModuleType) -> None:
    """
    Register ``qtopt`` in ``ALGOS``, let ``-params`` values name our classes and make
    ``get_saved_hyperparams`` mark configs whose model needs the env at load time.

    :param utils: The ``rl_zoo3.utils`` module.
    """
    from sb3_qtopt import QTOpt
    from sb3_qtopt.common.quiet import drop_adroit_notice, silence_pybullet_connect

    utils.ALGOS[ALGO_NAME] = QTOpt
    # Before rl-zoo3 imports panda-gym (rl_zoo3.import_envs) and --gym-packages gymnasium_robotics: output that the
    # user cannot act on (pybullet's lines at every env, the Adroit notice).
    silence_pybullet_connect()
    drop_adroit_notice()
    # ``StoreDict`` (``-params key:value``) evaluates values in this module's namespace.
    _inject_names(vars(utils))

    original = utils.get_saved_hyperparams
    if _is_wrapped(original):
        return

    def get_saved_hyperparams(stats_path: str, *args: Any, **kwargs: Any) -> tuple[dict[str, Any], str | None]:
        hyperparams, maybe_stats_path = original(stats_path, *args, **kwargs)
        if maybe_stats_path is not None:
            _mark_her_buffer(hyperparams, stats_path)
        return hyperparams, maybe_stats_path

    wrapped = _mark_wrapped(get_saved_hyperparams, original)
    utils.get_saved_hyperparams = wrapped
    _rebind(original, wrapped)


# -------------------------------------------------------------------------------- rl_zoo3.hyperparams_opt
def _her_aware_sampler(sampler: Callable) -> Callable:
    """
    Wrap a rl-zoo3 sampler so that ``using_her_replay_buffer`` means ``issubclass(cls, HerReplayBuffer)``
    (rl-zoo3 compares with ``==``) and the sampler also sees the configured buffer class, hyperparameters and
    callback list. A ``callback`` list the sampler returns is taken out of the hyperparameters (they go to the
    model's constructor) and kept for the trial's callbacks (see ``_wrap_get_callback_list``).

    :param sampler: ``sampler(trial, n_actions, n_envs, additional_args) -> hyperparams``.
    :return: The wrapped sampler.
    """
    if _is_wrapped(sampler):
        return sampler

    def her_aware_sampler(trial: Any, n_actions: int, n_envs: int, additional_args: dict[str, Any]) -> dict[str, Any]:
        active = _ACTIVE_TRIAL.get()
        if active is not None:
            hyperparams = active.hyperparams
            buffer_class = hyperparams.get("replay_buffer_class")
            additional_args["replay_buffer_class"] = buffer_class
            additional_args["base_hyperparams"] = hyperparams
            additional_args["callbacks"] = active.callbacks
            additional_args["using_her_replay_buffer"] = bool(additional_args.get("using_her_replay_buffer")) or (
                is_her_buffer(buffer_class)
            )
        sampled = sampler(trial, n_actions, n_envs, additional_args)
        if active is not None and isinstance(sampled, dict) and "callback" in sampled:
            active.trial_callbacks = sampled.pop("callback")
        return sampled

    return _mark_wrapped(her_aware_sampler, sampler)


def patch_hyperparams_opt(hyperparams_opt: ModuleType) -> None:
    """
    Add the QT-Opt sampler and converter, and make every sampler HER-subclass aware.

    :param hyperparams_opt: The ``rl_zoo3.hyperparams_opt`` module.
    """
    from zoo_plugin.sampler import convert_qtopt_params, sample_qtopt_params

    samplers = hyperparams_opt.HYPERPARAMS_SAMPLER
    samplers[ALGO_NAME] = sample_qtopt_params
    # In place: ``exp_manager`` holds a reference to these very dicts.
    for name, sampler in list(samplers.items()):
        samplers[name] = _her_aware_sampler(sampler)
    hyperparams_opt.HYPERPARAMS_CONVERTER[ALGO_NAME] = convert_qtopt_params


# ------------------------------------------------------------------------------------ rl_zoo3.exp_manager
def merge_kwargs_value(base: Any, update: dict[str, Any]) -> Any:
    """
    Merge keyword arguments into a configured ``*_kwargs`` hyperparameter, keeping its form.

    :param base: The configured value: ``None``, a dict, or a string that rl-zoo3 will evaluate.
    :param update: Keyword arguments that take precedence.
    :return: A dict, or a string that evaluates to the merged dict (so that ``config.yml`` stays readable).
    """
    if not update:
        return base
    if base is None or base == "":
        return dict(update)
    if isinstance(base, dict):
        return {**base, **update}
    return f"dict({base}, **{update!r})"


def _wrap_init(manager_class: type) -> None:
    original = manager_class.__init__
    if _is_wrapped(original):
        return
    signature = inspect.signature(original)

    def __init__(self: Any, *args: Any, **kwargs: Any) -> None:
        original(self, *args, **kwargs)
        if self.algo == ALGO_NAME:
            from zoo_plugin.resume import continue_in_run_folder

            continue_in_run_folder(self)  # -i of a --save-freq checkpoint: the run goes on in its folder
        if self.algo != ALGO_NAME or signature.bind(self, *args, **kwargs).arguments.get("config"):
            return
        # rl-zoo3 looks for hyperparams/<algo>.yml inside its own package; ours ships with sb3-qtopt.
        path = default_hyperparams_file()
        if path is None:
            warnings.warn("sb3-qtopt: hyperparams/qtopt.yml is missing from the installation, pass -conf", RuntimeWarning)
        else:
            self.config = str(path)

    manager_class.__init__ = _mark_wrapped(__init__, original)


def _wrap_objective(manager_class: type) -> None:
    original = manager_class.objective
    if _is_wrapped(original):
        return

    def objective(self: Any, trial: Any) -> float:
        active = ActiveTrial(self._hyperparams, getattr(self, "specified_callbacks", None))
        token = _ACTIVE_TRIAL.set(active)
        try:
            result = original(self, trial)
        finally:
            _ACTIVE_TRIAL.reset(token)
        if active.trial_callbacks is not None and not active.applied:
            # rl-zoo3 changed how the objective builds its callbacks: the trial ran with the configured ones.
            warnings.warn(
                "sb3-qtopt: the trial's sampled callback arguments (HGG's hgg_c / hgg_L) did not reach its "
                "callbacks; it ran with the configured ones",
                RuntimeWarning,
                stacklevel=2,
            )
        return result

    manager_class.objective = _mark_wrapped(objective, original)


def _wrap_get_callback_list(exp_manager: ModuleType) -> None:
    """
    Build an optimisation trial's callbacks from its sampled callback list.

    rl-zoo3's objective builds them with ``get_callback_list({"callback": self.specified_callbacks})``, after
    the sampler ran: the module-level name is wrapped so that, inside that objective, the manager's list
    (recognised by identity) is replaced with the trial's. The manager itself is never changed, since
    ``--n-jobs`` trials share it.

    :param exp_manager: The ``rl_zoo3.exp_manager`` module.
    """
    original = exp_manager.get_callback_list
    if _is_wrapped(original):
        return

    def get_callback_list(hyperparams: dict[str, Any]) -> list[Any]:
        active = _ACTIVE_TRIAL.get()
        if (
            active is not None
            and active.trial_callbacks is not None
            and isinstance(hyperparams, dict)
            and hyperparams.get("callback") is active.callbacks
        ):
            hyperparams = {**hyperparams, "callback": active.trial_callbacks}
            active.applied = True
        return original(hyperparams)

    exp_manager.get_callback_list = _mark_wrapped(get_callback_list, original)


def _merge_trial_callbacks(hyperparams: dict[str, Any], saved_hyperparams: dict[str, Any], updates: list[Any]) -> None:
    """
    Merge a loaded trial's callback arguments (HGGCallback's ``c``/``lipschitz``) into the configured callbacks.

    A callback the configuration does not have is not added (a study never switches HGG on): its values are
    dropped with a warning.
    """
    from zoo_plugin.sampler import merge_callback_kwargs

    merged, unmatched = merge_callback_kwargs(hyperparams.get("callback"), updates)
    if unmatched:
        warnings.warn(
            f"sb3-qtopt: the trial sets arguments of {', '.join(unmatched)}, which this configuration's callback "
            "list does not have: they are ignored",
            RuntimeWarning,
            stacklevel=3,
        )
    if "callback" in hyperparams or merged:
        hyperparams["callback"] = saved_hyperparams["callback"] = merged


class _TruthyInt(int):
    """An ``int`` that is true even when it is 0 (a trial number where rl-zoo3 tests truthiness)."""

    def __bool__(self) -> bool:
        return True


def _wrap_read_hyperparameters(manager_class: type) -> None:
    original = manager_class.read_hyperparameters
    if _is_wrapped(original):
        return

    def read_hyperparameters(self: Any) -> tuple[dict[str, Any], dict[str, Any]]:
        if self.algo != ALGO_NAME or not (self.storage and self.study_name and self.trial_id is not None):
            return original(self)
        trial_id = self.trial_id
        # rl-zoo3 tests ``if ... and self.trial_id``: ``--trial-id 0``, the study's first trial, would be ignored.
        self.trial_id = _TruthyInt(trial_id)
        # rl-zoo3 does ``hyperparams.update(trial_params)``: a trial's partial ``replay_buffer_kwargs``
        # (HER/EBP values only) would drop the configured ones (``energy_sampling_prob``, ``dynamic``, ...), and
        # its ``callback`` list (HGGCallback's c / lipschitz only) the configured callbacks.
        # Hold these keys back while it merges, then merge them key by key (callbacks entry by entry).
        held_back: dict[str, dict[str, Any]] = {}
        held_back_callbacks: list[Any] = []
        load_trial = self.load_trial

        def load_trial_holding_back(*args: Any, **kwargs: Any) -> dict[str, Any]:
            params = load_trial(*args, **kwargs)
            for key in MERGED_KWARGS_KEYS:
                if isinstance(params.get(key), dict):
                    held_back[key] = params.pop(key)
            if isinstance(params.get("callback"), list):
                held_back_callbacks.extend(params.pop("callback"))
            return params

        self.load_trial = load_trial_holding_back
        try:
            hyperparams, saved_hyperparams = original(self)
        finally:
            del self.load_trial
            self.trial_id = trial_id
        custom = self.custom_hyperparams or {}
        for key, update in held_back.items():
            if key in custom:
                continue  # ``-params`` wins over the study, as in rl-zoo3
            hyperparams[key] = saved_hyperparams[key] = merge_kwargs_value(hyperparams.get(key), update)
        if held_back_callbacks and "callback" not in custom:
            _merge_trial_callbacks(hyperparams, saved_hyperparams, held_back_callbacks)
        return hyperparams, saved_hyperparams

    manager_class.read_hyperparameters = _mark_wrapped(read_hyperparameters, original)


def prepare_study_storage(storage: str, study_name: str, attempts: int = 20) -> None:
    """
    Create the schema and the study of an RDB storage, retrying on the races of concurrent workers.

    Two ``-optimize`` workers started at once on a fresh database both create the tables and the study;
    on SQLite the loser fails with ``table ... already exists`` or ``database is locked`` before Optuna's
    ``load_if_exists`` can help. Once this returns, rl-zoo3's own ``create_study(load_if_exists=True)``
    only loads.

    :param storage: SQLAlchemy URL (``sqlite:///qtopt.db``, ``postgresql://user:pass@host/db``, ...).
    :param study_name: Study shared by the workers.
    :param attempts: Tries before the last error is raised.
    """
    import random
    import time

    import optuna
    from sqlalchemy.exc import IntegrityError, OperationalError

    for attempt in range(attempts):
        try:
            optuna.create_study(storage=storage, study_name=study_name, load_if_exists=True, direction="maximize")
            return
        except (OperationalError, IntegrityError, optuna.exceptions.DuplicatedStudyError):
            if attempt == attempts - 1:
                raise
            # Jitter so that the workers stop colliding.
            time.sleep(0.05 + random.random() * 0.2 * (attempt + 1))


def _wrap_hyperparameters_optimization(manager_class: type) -> None:
    original = manager_class.hyperparameters_optimization
    if _is_wrapped(original):
        return

    def hyperparameters_optimization(self: Any) -> None:
        url = self.storage
        if not (self.algo == ALGO_NAME and isinstance(url, str) and self.study_name and "://" in url):
            return original(self)
        from zoo_plugin.storage import fail_stale_trials, heartbeat_storage

        prepare_study_storage(url, self.study_name)
        storage = heartbeat_storage(url)
        if storage is None:
            return original(self)
        # Before rl-zoo3 counts RUNNING trials for --max-total-trials: a killed worker's trial is not running.
        fail_stale_trials(storage, self.study_name)
        # rl-zoo3 hands ``self.storage`` to ``optuna.create_study``: with heartbeat, a killed worker's trial
        # becomes FAIL instead of staying RUNNING forever.
        self.storage = storage
        try:
            return original(self)
        finally:
            self.storage = url

    manager_class.hyperparameters_optimization = _mark_wrapped(hyperparameters_optimization, original)


def _wrap_create_callbacks(manager_class: type) -> None:
    original = manager_class.create_callbacks
    if _is_wrapped(original):
        return

    def create_callbacks(self: Any) -> None:
        original(self)
        if self.algo != ALGO_NAME:
            return
        from stable_baselines3.common.callbacks import CheckpointCallback, ProgressBarCallback

        from sb3_qtopt.common.progress import ProgressCallback
        from zoo_plugin.resume import qtopt_checkpoint_callback

        def replace(callback: Any) -> Any:
            if type(callback) is CheckpointCallback:
                # --save-freq checkpoints without the replay buffer cannot resume a QT-Opt run.
                return qtopt_checkpoint_callback(callback)
            if type(callback) is ProgressBarCallback:
                # --progress: SB3's rich bar shows nothing in a log file until the run ends; lines are written there.
                return ProgressCallback()
            return callback

        self.callbacks = [replace(callback) for callback in self.callbacks]

    manager_class.create_callbacks = _mark_wrapped(create_callbacks, original)


def _yml_entries(config: Any) -> set[str] | None:
    """
    :param config: The manager's ``config`` (a yml path, a python file or module name).
    :return: The entry names of a yml config, ``None`` for other configs.
    """
    if not isinstance(config, str) or not config.endswith((".yml", ".yaml")) or not os.path.isfile(config):
        return None
    with open(config) as file:
        entries = yaml.safe_load(file)
    return set(entries) if isinstance(entries, dict) else None


def use_default_entry(manager: Any, hyperparams: dict[str, Any], saved_hyperparams: dict[str, Any], env: Any) -> None:
    """
    For an env without an entry in the config, say that rl-zoo3 took the ``default`` entry and what it runs, and give
    a ``Dict``-observation env (goal envs) ``MultiInputPolicy`` instead of the entry's ``MlpPolicy``, which SB3
    refuses for them. A ``policy`` given with ``-params`` is kept.

    :param manager: The ``ExperimentManager``.
    :param hyperparams: Its preprocessed hyperparameters (changed in place).
    :param saved_hyperparams: What it writes to ``config.yml`` (changed in place).
    :param env: The training env.
    """
    env_id = manager.env_name.gym_id
    entries = _yml_entries(manager.config)
    if entries is None or env_id in entries or "default" not in entries:
        return
    from gymnasium import spaces

    from sb3_qtopt.buffers.her_hgg_buffer import GOAL_KEYS

    note = ""
    space = env.observation_space
    if (
        isinstance(space, spaces.Dict)
        and hyperparams.get("policy") == "MlpPolicy"
        and "policy" not in (manager.custom_hyperparams or {})
    ):
        hyperparams["policy"] = saved_hyperparams["policy"] = "MultiInputPolicy"
        note = ", with MultiInputPolicy for its Dict observations"
        if set(GOAL_KEYS) <= set(space.spaces) and hyperparams.get("replay_buffer_class") is None:
            note += " and HER (HerHggReplayBuffer, 4 future goals)"
        if set(GOAL_KEYS) <= set(space.spaces):
            note += "; QTOpt's defaults for goal envs: the object recipe's settings, docs/guide/qtopt.md"
    print(
        f"sb3-qtopt: {os.path.basename(manager.config)} has no entry for {env_id}: rl-zoo3 uses its generic, untuned "
        f"`default` entry ({manager.n_timesteps} steps{note}); -n sets the steps, -params key:value the rest"
    )


def _wrap_preprocess_action_noise(manager_class: type) -> None:
    original = manager_class._preprocess_action_noise
    if _is_wrapped(original):
        return

    def _preprocess_action_noise(
        self: Any, hyperparams: dict[str, Any], saved_hyperparams: dict[str, Any], env: Any
    ) -> dict[str, Any]:
        if self.algo == ALGO_NAME:
            # The first point where the env (its observation space) and the hyperparameters are both known.
            use_default_entry(self, hyperparams, saved_hyperparams, env)
        return original(self, hyperparams, saved_hyperparams, env)

    manager_class._preprocess_action_noise = _mark_wrapped(_preprocess_action_noise, original)


def _wrap_load_pretrained_agent(manager_class: type) -> None:
    original = manager_class._load_pretrained_agent
    if _is_wrapped(original):
        return

    def _load_pretrained_agent(self: Any, hyperparams: dict[str, Any], env: Any) -> Any:
        if self.algo != ALGO_NAME:
            return original(self, hyperparams, env)
        from zoo_plugin.resume import load_pretrained_agent

        # rl-zoo3 loads ``replay_buffer.pkl`` whatever checkpoint ``-i`` names, and lets a damaged file
        # surface as a bare unpickling error.
        return load_pretrained_agent(self, hyperparams, env)

    manager_class._load_pretrained_agent = _mark_wrapped(_load_pretrained_agent, original)


class _ContinuingModel:
    """
    What ``ExperimentManager.learn`` gets for a resumed model: ``learn()`` continues ``num_timesteps``
    (``reset_num_timesteps=False``), every other attribute is the model's.

    A proxy rather than a ``learn`` attribute set on the model, which ``model.save()`` would try to pickle.

    :param model: The loaded model.
    """

    def __init__(self, model: Any) -> None:
        self._model = model

    def learn(self, *args: Any, **kwargs: Any) -> Any:
        kwargs.setdefault("reset_num_timesteps", False)
        return self._model.learn(*args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._model, name)


def _wrap_learn(manager_class: type) -> None:
    original = manager_class.learn
    if _is_wrapped(original):
        return

    def learn(self: Any, model: Any) -> None:
        if self.algo != ALGO_NAME or not self.continue_training:
            return original(self, model)
        # -n keeps rl-zoo3's meaning (steps this run trains), but ``num_timesteps`` goes on from the
        # checkpoint's instead of restarting at 0: logs, checkpoint names and schedules continue.
        print(f"Resuming at {model.num_timesteps} timesteps: training {self.n_timesteps} more")
        return original(self, _ContinuingModel(model))

    manager_class.learn = _mark_wrapped(learn, original)


def register_env_ids() -> None:
    """
    Register sb3-qtopt's own env ids with Gymnasium (the hybrid-action robot tasks, e.g. ``PandaPickAndPlaceHybrid-v3``,
    see :mod:`sb3_qtopt.hybrid.wrappers`), before ``train.py`` checks ``--env`` against the registry. Registering
    imports no simulator; a failure only warns, as for the other components.
    """
    try:
        from sb3_qtopt.hybrid import register_hybrid_envs

        register_hybrid_envs()
    except Exception as exc:  # one broken component must not hide QT-Opt from the zoo
        warnings.warn(f"sb3-qtopt: the hybrid env ids are not registered: {exc!r}", RuntimeWarning)


def patch_exp_manager(exp_manager: ModuleType) -> None:
    """
    Let yml strings name our classes and adapt ``ExperimentManager`` for QT-Opt: default config path,
    buffer-aware samplers whose callback arguments (HGG) reach the trial's callbacks, ``--trial-id`` merging,
    concurrent study creation with heartbeat, checkpoints with the replay buffer and resuming from them; and register
    sb3-qtopt's env ids (:func:`register_env_ids`).

    :param exp_manager: The ``rl_zoo3.exp_manager`` module.
    """
    # ``_preprocess_hyperparams`` evaluates ``replay_buffer_class``/``*_kwargs`` strings in this namespace.
    _inject_names(vars(exp_manager))
    register_env_ids()
    manager_class = exp_manager.ExperimentManager
    _wrap_init(manager_class)
    _wrap_objective(manager_class)
    _wrap_get_callback_list(exp_manager)
    _wrap_read_hyperparameters(manager_class)
    _wrap_hyperparameters_optimization(manager_class)
    _wrap_create_callbacks(manager_class)
    _wrap_load_pretrained_agent(manager_class)
    _wrap_learn(manager_class)
    _wrap_preprocess_action_noise(manager_class)
