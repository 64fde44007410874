"""QT-Opt: Q-learning with a CEM maximiser and clipped double-Q over lagged target networks."""

import base64
import contextlib
import io
import json
import pathlib
import random
import warnings
import zipfile
from collections.abc import Iterable, Iterator
from typing import Any, ClassVar, TypeVar

import cloudpickle
import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.env_util import is_wrapped
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import load_from_pkl
from stable_baselines3.common.type_aliases import (
    DictReplayBufferSamples,
    GymEnv,
    MaybeCallback,
    ReplayBufferSamples,
    Schedule,
)
from stable_baselines3.common.utils import get_parameters_by_name
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer

from sb3_qtopt.buffers.her_hgg_buffer import GoalReplayBufferSamples, HerHggReplayBuffer
from sb3_qtopt.common.checks import (
    check_bool,
    check_buffer_spaces,
    check_finite,
    check_schedule_value,
    check_total_timesteps,
    describe_buffer_memory,
)
from sb3_qtopt.common.files import atomic_write, check_zip_file, load_pickle, resolve_save_path
from sb3_qtopt.common.goal_envs import is_goal_space
from sb3_qtopt.common.progress import ProgressCallback
from sb3_qtopt.common.wrappers import SeededResetWrapper, needs_seeded_resets
from sb3_qtopt.hybrid.spaces import HybridActionLayout, hybrid_layout_or_none, is_hybrid_space
from sb3_qtopt.qtopt.cem import q_values_of_action_samples, uniform_actions
from sb3_qtopt.qtopt.policies import CnnPolicy, MlpPolicy, MultiInputPolicy, QTOptPolicy
from sb3_qtopt.qtopt.settings import (
    AUTO,
    GENERIC_POLICY_DEFAULTS,
    LOSSES,
    check_settings,
    default_relabel_dones,
    default_target_bounds,
    policy_defaults,
    task_defaults,
)
from sb3_qtopt.qtopt.targets import foreach_polyak_update

SelfQTOpt = TypeVar("SelfQTOpt", bound="QTOpt")

# Settings whose home is the policy; QTOpt takes them as keyword aliases for rl-zoo3 configs and scripts.
POLICY_ALIASES = (
    "n_critics",
    "cem_samples",
    "cem_elites",
    "cem_iterations",
    "target_cem_samples",
    "target_cem_elites",
    "target_cem_iterations",
)


def merge_policy_aliases(policy_kwargs: dict[str, Any] | None, **aliases: Any) -> dict[str, Any]:
    """
    A copy of ``policy_kwargs`` with the aliases that were given (not ``None``) filled in.

    :param policy_kwargs: The caller's policy keyword arguments (never modified).
    :param aliases: ``QTOpt`` keyword aliases of policy settings.
    :return: The merged policy keyword arguments.
    """
    merged = dict(policy_kwargs or {})
    for name, value in aliases.items():
        if value is None:
            continue
        if name in merged and merged[name] != value:
            raise ValueError(
                f"{name} is given twice with different values: {name}={value} and policy_kwargs[{name!r}]={merged[name]}"
            )
        merged[name] = value
    return merged


@contextlib.contextmanager
def _global_generators_kept() -> Iterator[None]:
    """Put the process-wide generators back as they were (building networks and SB3's seeding draw from them)."""
    python, numpy, torch = random.getstate(), np.random.get_state(), th.get_rng_state()
    cuda = th.cuda.get_rng_state_all() if th.cuda.is_initialized() else None
    try:
        yield
    finally:
        random.setstate(python)
        np.random.set_state(numpy)
        th.set_rng_state(torch)
        if cuda is not None:
            th.cuda.set_rng_state_all(cuda)


def _check_saved_algorithm(path: str | pathlib.Path | io.BufferedIOBase, custom_objects: dict[str, Any] | None) -> None:
    """
    Refuse a zip saved by another algorithm, naming it, before SB3 builds a QTOpt around the other's policy.

    :param path: The model file (or open binary file).
    :param custom_objects: ``load``'s custom objects (a ``policy_class`` there replaces the saved one).
    """
    if custom_objects and "policy_class" in custom_objects:
        return
    if isinstance(path, (str, pathlib.Path)):
        path = pathlib.Path(path)
        if not path.exists():  # SB3 adds the suffix
            path = path.with_suffix(".zip")
        if not path.is_file():
            return  # SB3 raises its own FileNotFoundError
        start = None
    elif path.seekable():
        start = path.tell()
    else:
        return
    try:
        with zipfile.ZipFile(path) as archive:
            entry = json.loads(archive.read("data")).get("policy_class")
    except (KeyError, ValueError, zipfile.BadZipFile):
        return  # SB3's load says what is wrong with the file
    finally:
        if start is not None:
            path.seek(start)  # type: ignore[union-attr]
    if not isinstance(entry, dict):
        return
    module = str(entry.get("__module__", ""))
    if module.split(".")[0] == "sb3_qtopt":
        return
    try:
        policy_class = cloudpickle.loads(base64.b64decode(entry[":serialized:"]))
    except Exception:  # any failure to rebuild the class means it is not one of ours
        policy_class = None
    if isinstance(policy_class, type) and issubclass(policy_class, QTOptPolicy):
        return  # a user's own QTOptPolicy subclass
    parts = module.split(".")
    if len(parts) >= 3 and parts[1] != "common":
        algorithm = f"a {parts[1].upper()} model (its policy comes from {module}), not a QTOpt one: load it with "
        algorithm += f"{parts[0]}.{parts[1].upper()}.load()"
    else:
        algorithm = f"a model whose policy comes from {module or 'an unknown module'}, not a QTOpt one: load it with "
        algorithm += "the algorithm that saved it"
    raise ValueError(f"{path if isinstance(path, pathlib.Path) else 'this file'} holds {algorithm}")


class TrainStats:
    """The values of ``QTOpt.gradient_step`` since the last ``record``, logged as their means under ``train/``."""

    def __init__(self) -> None:
        self.values: dict[str, list[float]] = {}

    def add(self, step_stats: dict[str, float]) -> None:
        """
        Keep the values of one gradient step.

        :param step_stats: What ``gradient_step`` returned.
        """
        for key, value in step_stats.items():
            self.values.setdefault(key, []).append(value)

    def record(self, model: "QTOpt") -> None:
        """
        Write the means (and the update count and buffer statistics) to the model's logger, then start again.

        :param model: The model that did the steps.
        """
        model.logger.record("train/n_updates", model._n_updates, exclude="tensorboard")
        for key, values in self.values.items():
            model.logger.record(f"train/{key}", float(np.mean(values)))
        model._record_buffer_stats()
        self.values.clear()


class QTOpt(OffPolicyAlgorithm):
    """
    QT-Opt (Kalashnikov et al., 2018) for continuous actions, as used by the paper
    "Accelerate Training of Reinforcement Learning Agent by Utilization of Current and Previous Experience".

    Q-learning without an actor: the greedy action is found by a cross-entropy-method (CEM) search
    over the action box, both to act and to compute Bellman targets. The TD target is
    ``r + gamma * (1 - done) * min(Q_target(s', a*), Q_lagged(s', a*))`` with ``a*`` the CEM
    maximiser of the Polyak-averaged target network and ``Q_lagged`` a hard copy of it refreshed
    every ``lagged_target_interval`` gradient steps (clipped double-Q, Equation 4).

    For goal-conditioned ``Dict`` environments (``observation``/``achieved_goal``/``desired_goal``
    keys), the default replay buffer is hindsight relabelling
    (:class:`sb3_qtopt.buffers.HerHggReplayBuffer`, HER's ``future`` strategy, 4 sampled goals);
    an explicit ``replay_buffer_class`` always wins.

    Some defaults depend on the task (``None``, or ``"auto"`` for ``target_bounds``; the values:
    ``sb3_qtopt/qtopt/settings.py``, docs/guide/qtopt.md "Defaults"): a goal-conditioned env gets the object-task
    recipe's ``tau``, ``lagged_target_interval``, ``exploration_epsilon`` and acting options (``policy_kwargs``
    ``action_heads``, ``normalize_observations``, ``action_penalty``), targets clipped to ``(-1 / (1 - gamma), 0)``
    where its reward is -1/0, and relabelled successes terminal in the default buffer where it also ends its episodes
    on success; any other env gets the values these settings always had. The model keeps and saves the resolved values.

    A hybrid action space, a ``Dict`` or ``Tuple`` of bounded ``Box`` and ``Discrete``/``MultiDiscrete``/``MultiBinary``
    parts, is searched, scored and stored as one flat vector (:class:`~sb3_qtopt.hybrid.HybridActionLayout`); the env
    and ``predict()`` get elements of the space.

    A panda-gym env given as a ``gym.Env`` or an id is wrapped in :class:`~sb3_qtopt.common.wrappers.SeededResetWrapper`
    so that a seeded run repeats (panda-gym reseeds from OS entropy at unseeded resets); other envs are used as given.

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, MultiInputPolicy, ...).
    :param env: The environment to learn from (if registered in Gym, can be str; a panda-gym id needs ``import panda_gym``
        first, or the ``"panda_gym:PandaReach-v3"`` form).
    :param learning_rate: Learning rate of the critics' optimizer (may be a schedule).
    :param buffer_size: Size of the replay buffer (it may be smaller than ``batch_size``: batches are drawn with replacement).
    :param learning_starts: How many steps of the model to collect transitions for before learning starts.
    :param batch_size: Minibatch size for each gradient update.
    :param tau: Polyak coefficient of the target network (between 0 and 1; ``None``: by task, see above).
    :param gamma: Discount factor.
    :param train_freq: Update the model every ``train_freq`` steps (int or tuple like ``(5, "step")``).
    :param gradient_steps: Gradient steps after each rollout (``0``: collect only, ``-1``: as many as environment steps).
    :param action_noise: Optional action noise added to exploratory actions.
    :param replay_buffer_class: Replay buffer class (see the note on goal-conditioned environments).
    :param replay_buffer_kwargs: Keyword arguments for the replay buffer.
    :param optimize_memory_usage: Memory efficient replay buffer variant (see SB3's ``ReplayBuffer``).
    :param n_steps: n-step returns (SB3's ``NStepReplayBuffer`` for Box envs; ``HerHggReplayBuffer`` and its subclasses
        get it with ``gamma`` through their keyword arguments).
    :param exploration_epsilon: Probability of a uniformly random action when acting stochastically (``None``: by task).
    :param lagged_target_interval: Gradient steps between hard copies of the target into the lagged target (``None``:
        by task).
    :param loss: TD loss, ``"huber"`` or ``"mse"``.
    :param n_critics: Alias of ``policy_kwargs["n_critics"]`` (``None``: the policy's default).
    :param cem_samples: Alias of ``policy_kwargs["cem_samples"]`` (``None``: the policy's default).
    :param cem_elites: Alias of ``policy_kwargs["cem_elites"]`` (``None``: the policy's default).
    :param cem_iterations: Alias of ``policy_kwargs["cem_iterations"]`` (``None``: the policy's default).
    :param target_cem_samples: Alias of ``policy_kwargs["target_cem_samples"]`` (``None``: the policy's default).
    :param target_cem_elites: Alias of ``policy_kwargs["target_cem_elites"]`` (``None``: the policy's default).
    :param target_cem_iterations: Alias of ``policy_kwargs["target_cem_iterations"]`` (``None``: the policy's default).
    :param next_action_candidates: Score the buffer's stored next action as one more target-CEM candidate.
    :param conservative_weight: Weight of the conservative (CQL-style) penalty, 0 for plain QT-Opt (see the design notes).
    :param conservative_samples: Random actions per state for the conservative penalty.
    :param target_bounds: ``(low, high)`` clip of the TD targets, ``None`` for none, ``"auto"``: ``(-1 / (1 - gamma), 0)``
        where the env's ``compute_reward`` is a -1/0 goal reward, else none.
    :param policy_kwargs: Additional arguments to be passed to the policy on creation.
    :param stats_window_size: Window size for the rollout logging.
    :param tensorboard_log: The log location for tensorboard (if None, no logging).
    :param verbose: Verbosity level: 0 no output, 1 info, 2 debug.
    :param seed: Seed for the pseudo random generators.
    :param device: Device (cpu, cuda, ...) on which the code should be run.
    :param _init_setup_model: Whether or not to build the network at the creation of the instance.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: QTOptPolicy

    def __init__(
        self,
        policy: str | type[QTOptPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 1_000_000,
        learning_starts: int = 100,
        batch_size: int = 256,
        tau: float | None = None,
        gamma: float = 0.95,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        exploration_epsilon: float | None = None,
        lagged_target_interval: int | None = None,
        loss: str = "huber",
        n_critics: int | None = None,
        cem_samples: int | None = None,
        cem_elites: int | None = None,
        cem_iterations: int | None = None,
        target_cem_samples: int | None = None,
        target_cem_elites: int | None = None,
        target_cem_iterations: int | None = None,
        next_action_candidates: bool = True,
        conservative_weight: float = 0.0,
        conservative_samples: int = 8,
        target_bounds: tuple[float, float] | str | None = AUTO,
        policy_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        # Fail before any environment or network is built (the defaults by task are resolved once the env is known).
        by_task = dict(tau=tau, exploration_epsilon=exploration_epsilon, lagged_target_interval=lagged_target_interval)
        check_settings(
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            n_steps=n_steps,
            loss=loss,
            conservative_weight=conservative_weight,
            conservative_samples=conservative_samples,
            target_bounds=target_bounds,
            **{name: value for name, value in by_task.items() if value is not None},
        )
        policy_kwargs = merge_policy_aliases(
            policy_kwargs,
            n_critics=n_critics,
            cem_samples=cem_samples,
            cem_elites=cem_elites,
            cem_iterations=cem_iterations,
            target_cem_samples=target_cem_samples,
            target_cem_elites=target_cem_elites,
            target_cem_iterations=target_cem_iterations,
        )

        super().__init__(
            policy,
            env,
            learning_rate,
            buffer_size,
            learning_starts,
            batch_size,
            tau,
            gamma,
            train_freq,
            gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            sde_support=False,
            support_multi_env=True,
        )
        if self.env is not None:
            self._check_action_space()
        # The defaults by task (sb3_qtopt.qtopt.settings), resolved from the env; the model keeps the resolved values.
        # Without an env (QTOpt.load builds the model first, then sets its saved attributes) the space is not known yet
        observation_space = getattr(self, "observation_space", None)
        by_task = {**task_defaults(observation_space), **{k: v for k, v in by_task.items() if v is not None}}
        self.tau = by_task["tau"]
        self.exploration_epsilon = by_task["exploration_epsilon"]
        self.lagged_target_interval = by_task["lagged_target_interval"]
        self.loss = loss
        self.next_action_candidates = next_action_candidates
        self.conservative_weight = conservative_weight
        self.conservative_samples = conservative_samples
        if isinstance(target_bounds, str):
            target_bounds = default_target_bounds(self.env, self.gamma)
        self.target_bounds = None if target_bounds is None else (float(target_bounds[0]), float(target_bounds[1]))
        if observation_space is not None:
            # None is "by task" for these options only (target_cem_samples=None, e.g., follows the acting CEM)
            options = policy_defaults(observation_space)
            given = {key: value for key, value in self.policy_kwargs.items() if value is not None or key not in options}
            self.policy_kwargs = {**options, **given}
        if self.replay_buffer_class is None and self.env is not None and self._is_goal_env():
            self.replay_buffer_class = HerHggReplayBuffer
            self.replay_buffer_kwargs = {
                "n_sampled_goal": 4,
                "goal_selection_strategy": "future",
                "relabel_dones": default_relabel_dones(self.env),
                **self.replay_buffer_kwargs,
            }
        if self._buffer_takes_n_steps():
            self._forward_n_steps()

        if _init_setup_model:
            self._setup_model()

    def _check_action_space(self) -> None:
        space = self.action_space
        if is_hybrid_space(space):
            HybridActionLayout(space)  # raises, naming the part at fault
            return
        if not isinstance(space, spaces.Box):
            raise ValueError(
                f"QTOpt needs a continuous Box action space (CEM searches a box), or a Dict/Tuple of Box and Discrete/"
                f"MultiDiscrete/MultiBinary parts for hybrid actions (e.g. Dict(choice={space}) for this one), got "
                f"{type(space).__name__}: {space}"
            )
        if not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
            raise ValueError(f"QTOpt needs a bounded Box action space (finite low and high), got {space}")

    @staticmethod
    def _wrap_env(env: GymEnv, verbose: int = 0, monitor_wrapper: bool = True) -> VecEnv:
        # Only an env that needs it (see needs_seeded_resets) gets SeededResetWrapper, so that a seeded run follows
        # its seed in every episode; other envs stay as given, and a VecEnv is the caller's to wrap.
        if isinstance(env, gym.Env) and needs_seeded_resets(env) and not is_wrapped(env, SeededResetWrapper):
            env = SeededResetWrapper(env)
        return OffPolicyAlgorithm._wrap_env(env, verbose, monitor_wrapper)

    def _is_goal_env(self) -> bool:
        return is_goal_space(self.observation_space)

    def _buffer_takes_n_steps(self) -> bool:
        buffer_class = self.replay_buffer_class
        return isinstance(buffer_class, type) and issubclass(buffer_class, HerHggReplayBuffer)

    def _forward_n_steps(self) -> None:
        # One home per setting: the goal buffer builds its n-step returns with QTOpt's n_steps and gamma. SB3's own
        # way for custom buffers, replay_buffer_kwargs=dict(n_steps=...), is accepted too.
        kwargs = self.replay_buffer_kwargs
        if self.n_steps > 1 and kwargs.setdefault("n_steps", self.n_steps) != self.n_steps:
            raise ValueError(f"replay_buffer_kwargs['n_steps']={kwargs['n_steps']!r} differs from n_steps={self.n_steps!r}")
        self.n_steps = kwargs.get("n_steps", 1)
        if "gamma" in kwargs and kwargs["gamma"] != self.gamma:
            raise ValueError(f"replay_buffer_kwargs['gamma']={kwargs['gamma']!r} differs from gamma={self.gamma!r}")
        if self.n_steps > 1:
            kwargs["gamma"] = self.gamma

    def _setup_model(self) -> None:
        # A model saved before these options depended on the task saved only the ones given: it was built with these.
        self.policy_kwargs = {**GENERIC_POLICY_DEFAULTS, **self.policy_kwargs}
        with warnings.catch_warnings():
            if self._buffer_takes_n_steps():  # SB3 warns that custom buffers ignore n_steps; ours takes it
                warnings.filterwarnings("ignore", message=r"`n_steps=\d+` is ignored")
            with self._buffer_takes_flat_actions():
                super()._setup_model()
        self.critic = self.policy.critic
        self.critic_target = self.policy.critic_target
        self.critic_lagged = self.policy.critic_lagged
        # Running statistics of batch norm are copied, not averaged, as in SAC/TD3.
        self.critic_batch_norm_stats = get_parameters_by_name(self.critic, ["running_"])
        self.critic_batch_norm_stats_target = get_parameters_by_name(self.critic_target, ["running_"])
        self._loss_fn = LOSSES[self.loss]
        self._report_buffer_memory()

    @contextlib.contextmanager
    def _buffer_takes_flat_actions(self) -> Iterator[None]:
        """
        For a hybrid action space, SB3's ``_setup_model`` builds the replay buffer with the flat ``Box`` of its
        :class:`~sb3_qtopt.hybrid.HybridActionLayout` (buffers store flat actions and know nothing of the layout),
        and the policy with the hybrid space itself; ``action_space`` stays the env's (saved, checked on load).
        """
        layout = hybrid_layout_or_none(self.action_space)
        if layout is None:
            yield
            return
        hybrid, policy_class = self.action_space, self.policy_class

        def hybrid_policy(observation_space: spaces.Space, _flat: spaces.Box, lr_schedule: Schedule, **kwargs: Any) -> Any:
            return policy_class(observation_space, hybrid, lr_schedule, **kwargs)

        self.action_space, self.policy_class = layout.flat_space, hybrid_policy  # type: ignore[assignment]
        try:
            yield
        finally:
            self.action_space, self.policy_class = hybrid, policy_class
        if self.seed is not None:  # SB3's set_random_seed seeded the flat Box in its place
            self.action_space.seed(self.seed)

    @property
    def action_layout(self) -> HybridActionLayout | None:
        """The flat layout of a hybrid action space (``None`` for a ``Box``), as the policy holds it."""
        return self.policy.action_layout

    def _report_buffer_memory(self) -> None:
        line, too_large = describe_buffer_memory(self.replay_buffer)
        # Goal buffers compare their size with the memory themselves, before they allocate.
        if too_large and not isinstance(self.replay_buffer, HerHggReplayBuffer):
            warnings.warn(f"{line}: it will not fit in memory once full; lower buffer_size")
        elif self.verbose >= 1:
            print(line)

    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """
        Save the model as SB3 does; a path is written atomically (a kill leaves the previous file intact).

        The random state of the run is saved too, for ``QTOpt.load(..., restore_rng=True)``.

        :param path: Path (``.zip`` added when it has no suffix) or open binary file.
        :param exclude: Names of parameters that should be excluded in addition to the default ones.
        :param include: Names of parameters that might be excluded but should be included anyway.
        """
        self._resume_state = self._capture_resume_state()
        if isinstance(path, (str, pathlib.Path)):
            with atomic_write(resolve_save_path(path, "zip")) as file:
                super().save(file, exclude, include)  # type: ignore[arg-type]
        else:
            super().save(path, exclude, include)

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfQTOpt],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | str | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        restore_rng: bool = False,
        **kwargs: Any,
    ) -> SelfQTOpt:
        """
        Load a model as SB3 does; a truncated or damaged file raises :class:`~sb3_qtopt.common.files.CorruptFileError`.

        The process-wide random generators (``random``, ``numpy.random``, PyTorch, CUDA) are left as they were,
        unless ``restore_rng=True``.

        :param path: Path of the saved model (or open binary file).
        :param env: Environment to attach (needed to continue training and by HER buffers), or a Gymnasium env id.
        :param device: Device on which the model is loaded.
        :param custom_objects: Objects replacing saved ones at load time (see SB3's ``load``).
        :param print_system_info: Print the system info of the saving and loading machines.
        :param force_reset: Reset the env before the next ``learn()``.
        :param restore_rng: Restore the saved run's random state (process-wide generators, action space, the env
            wrappers' resume state), so that ``learn(reset_num_timesteps=False)`` continues the saved run exactly.
        :param kwargs: Attributes to change in the loaded model, checked as the constructor checks them.
        :return: The loaded model.
        """
        check_bool("restore_rng", restore_rng)
        check_settings(**kwargs)
        if isinstance(path, (str, pathlib.Path)):
            check_zip_file(path)
        _check_saved_algorithm(path, custom_objects)
        if isinstance(env, str):
            env = maybe_make_env(env, verbose=0)  # as the constructor takes env ids
        with _global_generators_kept():
            model = super().load(path, env, device, custom_objects, print_system_info, force_reset, **kwargs)
        if restore_rng:
            model._restore_resume_state()
        return model

    def _capture_resume_state(self) -> dict[str, Any]:
        """
        What a continuation needs besides the parameters SB3 saves: the random generators and the env wrappers'
        state (:class:`~sb3_qtopt.common.wrappers.ResumableWrapper`).
        """
        state: dict[str, Any] = {
            "python": random.getstate(),
            "numpy": np.random.get_state(),
            "torch": th.get_rng_state(),
            "action_space": self.action_space.np_random.bit_generator.state,
        }
        if th.cuda.is_available():
            state["cuda"] = th.cuda.get_rng_state_all()
        if self.env is not None and self.env.has_attr("get_resume_state"):
            state["env"] = self.env.env_method("get_resume_state")
        return state

    def _restore_resume_state(self) -> None:
        state = getattr(self, "_resume_state", None)
        if not state:
            return
        random.setstate(state["python"])
        np.random.set_state(state["numpy"])
        th.set_rng_state(state["torch"])
        self.action_space.np_random.bit_generator.state = state["action_space"]
        if "cuda" in state and th.cuda.is_available():
            th.cuda.set_rng_state_all(state["cuda"])
        env_states = state.get("env")
        if self.env is None or env_states is None:
            return
        if len(env_states) != self.env.num_envs or not self.env.has_attr("set_resume_state"):
            this_env = (
                f"{self.env.num_envs} envs"
                if len(env_states) != self.env.num_envs
                else "no resumable wrappers (e.g. SeededResetWrapper)"
            )
            warnings.warn(
                f"the saved run had {len(env_states)} envs with resumable wrappers, this env has {this_env}: "
                "the continuation starts new episodes instead of the saved run's"
            )
            return
        for index, env_state in enumerate(env_states):
            self.env.env_method("set_resume_state", env_state, indices=[index])
        # load() seeded the env's next reset afresh (set_random_seed); the restored wrappers know the right one.
        venv = self.env
        while isinstance(venv, VecEnvWrapper):
            venv = venv.venv
        venv._reset_seeds()

    def save_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        """
        Pickle the replay buffer; a path is written atomically (a kill leaves the previous file intact).

        :param path: Path (``.pkl`` added when it has no suffix) or open binary file.
        """
        if isinstance(path, (str, pathlib.Path)):
            with atomic_write(resolve_save_path(path, "pkl")) as file:
                super().save_replay_buffer(file)  # type: ignore[arg-type]
        else:
            super().save_replay_buffer(path)

    def load_replay_buffer(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        truncate_last_traj: bool = True,
    ) -> None:
        """
        Load a replay buffer from a pickle file and check that it fits this model's spaces.

        :param path: Path to the pickled replay buffer.
        :param truncate_last_traj: With HER buffers, whether the last stored trajectory is treated as finished.
        """
        buffer = load_pickle(path) if isinstance(path, (str, pathlib.Path)) else load_from_pkl(path, self.verbose)
        if not isinstance(buffer, ReplayBuffer):
            raise TypeError(f"load_replay_buffer: {path} holds a {type(buffer).__name__}, not an SB3 ReplayBuffer")
        check_buffer_spaces(buffer, self.observation_space, self.policy.critic_action_space, source=str(path))
        self.replay_buffer = buffer
        # The rest as in SB3's OffPolicyAlgorithm.load_replay_buffer (which would unpickle the file again).
        if isinstance(buffer, HerReplayBuffer):
            if self.env is None:
                raise ValueError("load_replay_buffer: a HER replay buffer needs the model's env; pass env= to load()")
            buffer.set_env(self.env)
            if truncate_last_traj:
                buffer.truncate_last_trajectory()
        buffer.device = self.device

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        """
        Sample the replay buffer and do ``gradient_steps`` TD updates of the critics.

        :param gradient_steps: Number of gradient steps.
        :param batch_size: Minibatch size.
        """
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.critic.optimizer)
        assert self.replay_buffer is not None

        stats = TrainStats()
        for _ in range(gradient_steps):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[arg-type]
            stats.add(self.gradient_step(replay_data, self.td_target(replay_data)))
        stats.record(self)

    def gradient_step(self, replay_data: Any, target_q: th.Tensor) -> dict[str, float]:
        """
        One TD update of the critics towards given targets, then the Polyak and lagged target updates.

        ``train()`` calls it with ``td_target(replay_data)``; the distributed learner with targets computed by
        Bellman updaters.

        :param replay_data: A batch, on the model's device.
        :param target_q: Its TD targets ``(batch, 1)``.
        :return: ``critic_loss``, ``q_mean``, ``target_q_mean`` (and ``conservative_penalty``) of the step.
        """
        with th.autocast(self.device.type, dtype=th.bfloat16, enabled=self.policy.update_bfloat16):
            current_q = self.critic(replay_data.observations, replay_data.actions)
        current_q = tuple(q.float() for q in current_q)
        critic_loss = sum(self._loss_fn(q, target_q) for q in current_q)
        assert isinstance(critic_loss, th.Tensor)
        stats: dict[str, float] = {}
        if self.conservative_weight > 0:
            penalty = self._conservative_penalty(replay_data.observations, current_q)
            stats["conservative_penalty"] = penalty.item()
            critic_loss = critic_loss + self.conservative_weight * penalty
        if not th.isfinite(critic_loss):
            raise RuntimeError(
                f"QTOpt: non-finite critic loss ({critic_loss.item()}) at gradient step {self._n_updates + 1} "
                f"(timestep {self.num_timesteps}); check rewards/observations for NaN/inf or lower the learning rate"
            )
        self.critic.optimizer.zero_grad()
        critic_loss.backward()
        self.critic.optimizer.step()
        self._n_updates += 1

        foreach_polyak_update(list(self.critic.parameters()), list(self.critic_target.parameters()), self.tau)
        foreach_polyak_update(self.critic_batch_norm_stats, self.critic_batch_norm_stats_target, 1.0)
        if self._n_updates % self.lagged_target_interval == 0:
            self.critic_lagged.load_state_dict(self.critic_target.state_dict())
        stats.update(critic_loss=critic_loss.item(), q_mean=current_q[0].mean().item(), target_q_mean=target_q.mean().item())
        return stats

    def _conservative_penalty(
        self, observations: th.Tensor | dict[str, th.Tensor], data_q: tuple[th.Tensor, ...]
    ) -> th.Tensor:
        """
        Sum over heads of ``mean_s [logsumexp_j Q(s, a_j) - Q(s, a_data)]`` (always >= 0); the ``a_j`` are the
        data action, uniformly random actions and the CEM maximiser of the online critic (found without
        gradient, with the target CEM settings).
        """
        features = self.critic.extract_features(observations, self.critic.features_extractor)
        random_actions = uniform_actions(
            features.shape[0], self.conservative_samples, self.policy.action_dim, self.policy.discrete_sizes, features.device
        )
        with th.no_grad():
            greedy_actions, _ = self.policy.cem_argmax(
                self.critic,
                observations,
                self.policy.target_cem_config,
                bfloat16=self.policy.target_bfloat16,
                features=features.detach(),
            )
        actions = th.cat([random_actions, greedy_actions[:, None, :]], dim=1)
        penalty = th.zeros((), device=features.device)
        for q_net, q_data in zip(self.critic.q_networks, data_q, strict=True):
            q_candidates = th.cat([q_data, q_values_of_action_samples(q_net, features, actions)], dim=1)
            penalty = penalty + (th.logsumexp(q_candidates, dim=1) - q_data.squeeze(1)).mean()
        return penalty

    def td_target(self, replay_data: ReplayBufferSamples | DictReplayBufferSamples | GoalReplayBufferSamples) -> th.Tensor:
        """
        Clipped double-Q TD target ``r + gamma * (1 - done) * min(Q_target, Q_lagged)(s', a*)`` (Equation 4),
        clipped to ``target_bounds`` if given.

        :param replay_data: A batch from the replay buffer (``dones`` already exclude time-outs).
        :return: Targets of shape ``(batch, 1)``.
        """
        discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
        with th.no_grad():
            next_actions = getattr(replay_data, "next_actions", None) if self.next_action_candidates else None
            candidates = None if next_actions is None else next_actions[:, None, :]
            next_values = self.policy.target_q_values(replay_data.next_observations, candidates)
            target = replay_data.rewards + (1 - replay_data.dones) * discounts * next_values
            if self.target_bounds is not None:
                target = target.clamp(*self.target_bounds)
            return target

    def _record_buffer_stats(self) -> None:
        for attribute, key in (
            ("offline_fraction", "buffer/offline_fraction"),
            ("last_batch_offline_share", "buffer/batch_offline_share"),
        ):
            value = getattr(self.replay_buffer, attribute, None)
            if value is not None:
                self.logger.record(key, float(value))

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        # Reject NaN/inf before it reaches the buffer: found later, it is only a NaN loss with no origin.
        where = f" at timestep {self.num_timesteps}"
        check_finite("observation", self._last_obs, where)
        check_finite("next observation", new_obs, where)
        check_finite("reward", reward, where)
        for env_index, info in enumerate(infos):
            if info.get("terminal_observation") is not None:
                check_finite("terminal observation", info["terminal_observation"], f"{where} (env {env_index})")
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """
        Get the CEM action (``deterministic=True``) or an exploratory one: with probability
        ``exploration_epsilon`` per environment a uniformly random action, else CEM with fresh noise.

        :param observation: The input observation.
        :param state: Unused (no recurrent policy).
        :param episode_start: Unused (no recurrent policy).
        :param deterministic: Whether to return the deterministic CEM action.
        :return: The action(s) and the (unused) state. A hybrid action space gives an element of the space (a dict or
            tuple) for one observation, a list of them (one per env, what a ``VecEnv`` steps with) for a batch.
        """
        if not isinstance(observation, tuple):  # an (obs, info) tuple gets SB3's "mixing Gym API" error
            check_finite("observation", observation, " given to predict()")
        layout = self.policy.action_layout
        if layout is not None:
            flat, vectorized_env = self.policy.predict_flat(observation, deterministic)
            if not deterministic and self.exploration_epsilon > 0:
                explore = np.random.random(len(flat)) < self.exploration_epsilon
                if explore.any():
                    flat[explore] = layout.sample_flat(int(explore.sum()))  # valid random choices, as the Box case
            hybrid_actions = layout.from_flat(flat)
            return (hybrid_actions if vectorized_env else hybrid_actions[0]), state
        actions, state = self.policy.predict(observation, state, episode_start, deterministic)
        if deterministic or self.exploration_epsilon <= 0:
            return actions, state
        batch_actions = actions.reshape(-1, *self.action_space.shape)
        explore = np.random.random(len(batch_actions)) < self.exploration_epsilon
        if explore.any():
            low, high = self.action_space.low, self.action_space.high  # type: ignore[attr-defined]
            batch_actions = batch_actions.copy()
            batch_actions[explore] = np.random.uniform(low, high, size=(int(explore.sum()), *low.shape))
        return batch_actions.reshape(actions.shape), state

    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[Any, np.ndarray]:
        layout = self.policy.action_layout
        if layout is None:
            return super()._sample_action(learning_starts, action_noise, n_envs)
        # As SB3 does for a Box: the env steps with its own actions (here a list, one per env), the buffer stores the
        # flat ones (continuous columns in [-1, 1], action noise added there, then the one-hot blocks).
        if self.num_timesteps < learning_starts:
            actions = [self.action_space.sample() for _ in range(n_envs)]
        else:
            assert self._last_obs is not None, "self._last_obs was not set"
            actions, _ = self.predict(self._last_obs, deterministic=False)
        return layout.env_and_buffer_actions(actions, None if action_noise is None else action_noise())

    def set_acting(
        self,
        cem_samples: int | None = None,
        cem_elites: int | None = None,
        cem_iterations: int | None = None,
        action_heads: str | None = None,
        action_penalty: float | None = None,
    ) -> None:
        """
        Change how the policy searches for its actions, e.g. a wider CEM search to deploy a trained model.

        The Q-networks are untouched; exploration uses the new settings too, and ``save()``/``load()`` keep them.

        :param cem_samples: CEM samples per state and iteration when acting (``None``: unchanged).
        :param cem_elites: CEM elites when acting (``None``: unchanged).
        :param cem_iterations: CEM iterations when acting (``None``: unchanged).
        :param action_heads: ``"first"``, ``"mean"`` or ``"min"`` of the online Q-heads (``None``: unchanged).
        :param action_penalty: Weight of ``|a|^2`` subtracted from the acting scores (``None``: unchanged).
        """
        self.policy.set_acting(cem_samples, cem_elites, cem_iterations, action_heads, action_penalty)
        # The saved policy_kwargs rebuild the policy on load, so they take the policy's settings as they now are: the
        # fixed CEM noise gets the new shape, and target settings that followed the acting ones (None) keep what the
        # Q-networks were trained with.
        settings = self.policy._get_constructor_parameters()
        names = ["cem_samples", "cem_elites", "cem_iterations", "action_heads"]
        names += ["action_penalty"] if action_penalty is not None else []
        names += [
            name
            for name in ("target_cem_samples", "target_cem_elites", "target_cem_iterations")
            if self.policy_kwargs.get(name, 0) is None
        ]
        self.policy_kwargs = {**self.policy_kwargs, **{name: settings[name] for name in names}}

    def learn(
        self: SelfQTOpt,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "QTOpt",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfQTOpt:
        check_total_timesteps(total_timesteps)
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def _update_learning_rate(self, optimizers: list[th.optim.Optimizer] | th.optim.Optimizer) -> None:
        # A schedule that returns NaN would otherwise surface as a NaN loss blamed on the data.
        progress = self._current_progress_remaining
        check_schedule_value("learning_rate", self.lr_schedule(progress), progress)
        super()._update_learning_rate(optimizers)

    def _init_callback(self, callback: MaybeCallback, progress_bar: bool = False) -> BaseCallback:
        # SB3's bar of progress_bar=True shows nothing in a log file until the end; ProgressCallback writes lines there.
        callback = super()._init_callback(callback, progress_bar=False)
        if progress_bar:
            callback = CallbackList([callback, ProgressCallback()])
            callback.init_callback(self)
        return callback

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "critic",
            "critic_target",
            "critic_lagged",
            "_loss_fn",
            "critic_batch_norm_stats",
            "critic_batch_norm_stats_target",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "critic.optimizer"], []
