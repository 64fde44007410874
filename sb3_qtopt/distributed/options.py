"""Settings of a distributed QT-Opt run, checked before any actor starts."""

from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any

import gymnasium as gym
from stable_baselines3.common.type_aliases import TrainFrequencyUnit

from sb3_qtopt.common.checks import check_bool, check_float, check_int


@dataclass
class DistributedOptions:
    """
    Everything ``sb3_qtopt.distributed.learn(**options)`` accepts besides its named arguments.

    :param env_fn: Builds one collector env (a ``gym.Env``); ``None`` rebuilds the model's env from its spec.
    :param envs_per_collector: Envs stepped together (one batched CEM per step) by each collector.
    :param collect_chunk_steps: Env steps per env in one collector call (``None``: the env's episode length, else 50).
    :param utd_ratio: Gradient steps per env step (``None``: the synchronous run's, ``gradient_steps / train_freq``).
    :param max_utd_lag: Gradient steps the learner may fall behind ``utd_ratio * env_steps``
        (``None``: ``utd_ratio * collect_chunk_steps * envs_per_collector * (n_collectors + 1)``).
    :param policy_sync_interval: Gradient steps between two broadcasts of the online critic to the collectors.
    :param target_sync_interval: Gradient steps between two snapshots of the target and lagged critics for the updaters.
    :param batches_in_flight: Batches each Bellman updater is given ahead of the learner.
    :param label_while_waiting: The learner labels a batch itself when no updater's targets are ready (``False``:
        it waits for them).
    :param actor_num_cpus: Ray CPUs reserved by each collector and updater actor.
    :param updater_device: Torch device of the Bellman updaters (``"cuda"`` reserves one GPU per updater).
    :param max_restarts: Ray restarts of a dead collector or updater actor.
    :param max_task_retries: Ray retries of a call to an actor that died during it.
    :param num_cpus: CPUs of the embedded Ray (``None``: what the actors reserve, at least 1).
    :param ray_init_kwargs: Extra keyword arguments of ``ray.init`` (``runtime_env``, ``log_to_driver``...).
    :param ray_connect_timeout_s: Longest wait, in seconds, for the cluster at ``ray_address`` to answer before
        ``learn`` fails with a ``ConnectionError`` naming the address.
    :param log_interval: Episodes between two dumps of the SB3 logger, as in ``learn()`` (``None``: at the end only).
    :param tb_log_name: Name of the tensorboard run.
    :param reset_num_timesteps: Whether to reset the step counter (``False`` continues a loaded run).
    :param seed: Seed of the collectors' envs and acting noise and of the target-CEM noise (``None``: the model's seed).
    """

    env_fn: Callable[[], gym.Env] | None = None
    envs_per_collector: int = 1
    collect_chunk_steps: int | None = None
    utd_ratio: float | None = None
    max_utd_lag: float | None = None
    policy_sync_interval: int = 50
    target_sync_interval: int = 10
    batches_in_flight: int = 2
    label_while_waiting: bool = True
    actor_num_cpus: float = 1.0
    updater_device: str = "cpu"
    max_restarts: int = 3
    max_task_retries: int = 3
    num_cpus: int | None = None
    ray_init_kwargs: dict[str, Any] = field(default_factory=dict)
    ray_connect_timeout_s: float = 30.0
    log_interval: int | None = 4
    tb_log_name: str = "QTOpt"
    reset_num_timesteps: bool = True
    seed: int | None = None

    def __post_init__(self) -> None:
        check_int("envs_per_collector", self.envs_per_collector, minimum=1)
        if self.collect_chunk_steps is not None:
            check_int("collect_chunk_steps", self.collect_chunk_steps, minimum=1)
        if self.utd_ratio is not None:
            check_float("utd_ratio", self.utd_ratio, low=0.0, low_open=True)
        if self.max_utd_lag is not None:
            check_float("max_utd_lag", self.max_utd_lag, low=0.0)
        check_int("policy_sync_interval", self.policy_sync_interval, minimum=1)
        check_int("target_sync_interval", self.target_sync_interval, minimum=1)
        check_int("batches_in_flight", self.batches_in_flight, minimum=1)
        check_bool("label_while_waiting", self.label_while_waiting)
        check_float("actor_num_cpus", self.actor_num_cpus, low=0.0)
        check_int("max_restarts", self.max_restarts, minimum=-1)
        check_int("max_task_retries", self.max_task_retries, minimum=-1)
        if self.num_cpus is not None:
            check_int("num_cpus", self.num_cpus, minimum=1)
        check_float("ray_connect_timeout_s", self.ray_connect_timeout_s, low=0.0, low_open=True)
        if self.log_interval is not None:
            check_int("log_interval", self.log_interval, minimum=1)

    @classmethod
    def from_kwargs(cls, options: dict[str, Any]) -> "DistributedOptions":
        """
        :param options: The ``**options`` given to ``learn``.
        :return: The checked options (an unknown name raises ``TypeError`` listing the known ones).
        """
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(options) - known)
        if unknown:
            raise TypeError(f"unknown distributed option(s) {unknown}; known: {sorted(known)}")
        return cls(**options)


def synchronous_utd_ratio(model: Any) -> float:
    """
    Gradient steps per env step of the model's own ``learn()``, which the distributed run holds by default.

    :param model: A QTOpt model.
    :return: ``gradient_steps / train_freq`` (``gradient_steps=-1`` trains as many steps as were collected: 1).
    """
    train_freq = model.train_freq
    if train_freq.unit != TrainFrequencyUnit.STEP:
        raise ValueError(
            f"train_freq={train_freq} counts episodes: the gradient steps per env step depend on episode lengths; "
            "pass utd_ratio=... to distributed.learn"
        )
    if model.gradient_steps < 0:
        return 1.0
    return model.gradient_steps / train_freq.frequency
