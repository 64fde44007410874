"""The two remote roles: collectors (envs + a CPU policy copy) and Bellman updaters (CEM targets on a snapshot).

Both are plain classes; :mod:`sb3_qtopt.distributed.run` turns them into Ray actors. Every call that needs weights
carries their version and a reference to them (``[ObjectRef]``, nested so that Ray does not fetch it on every
call): an actor restarted by Ray, which lost everything, catches up from its next call.
"""

import copy
import os
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import ray
import torch as th
from ray.util.annotations import RayDeprecationWarning
from stable_baselines3.common.noise import ActionNoise, VectorizedActionNoise
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_qtopt.common.wrappers import HGGGoalWrapper
from sb3_qtopt.distributed.episodes import Episode, EpisodeRecorder, split_batched
from sb3_qtopt.distributed.memory import keep_freed_heap
from sb3_qtopt.distributed.weights import AlgorithmView, PolicySpec, batch_to, load_snapshot, seeded_td_target


def _was_restarted() -> bool:
    if not ray.is_initialized():
        return False
    with warnings.catch_warnings():
        # Ray's own property reads its deprecated ``actor_id``: a RayDeprecationWarning in every actor, about Ray's code.
        warnings.filterwarnings("ignore", message=r"This API is deprecated", category=RayDeprecationWarning)
        return ray.get_runtime_context().was_current_actor_reconstructed


class _Actor:
    """What every actor does first (one torch thread, a heap that keeps freed memory) and answers: where it runs."""

    def __init__(self) -> None:
        th.set_num_threads(1)
        keep_freed_heap()

    def pid(self) -> int:
        """:return: The process id."""
        return os.getpid()

    def node_id(self) -> str:
        """:return: The Ray node id (``""`` outside Ray)."""
        return ray.get_runtime_context().get_node_id() if ray.is_initialized() else ""

    def ping(self) -> bool:
        """:return: ``True`` once the constructor has run."""
        return True


@dataclass
class CollectResult:
    """
    What one ``Collector.collect`` call returns.

    :param episodes: The episodes that ended during the call (whole episodes only).
    :param n_steps: Env steps taken (those of unfinished episodes included).
    :param busy_s: Seconds spent in the call.
    :param policy_version: Version of the weights that acted.
    :param pid: Process id of the collector (a new one means Ray restarted it).
    :param n_unfinished: Steps of the episodes still in progress (they reach the learner with later calls).
    """

    episodes: list[Episode]
    n_steps: int
    busy_s: float
    policy_version: int
    pid: int
    n_unfinished: int


class Collector(_Actor):
    """
    Steps its own envs with its own CPU copy of the policy and keeps each episode until it ends.

    :param index: Index of the collector (in the episodes it sends and in its seed).
    :param env_fn: Builds one env.
    :param n_envs: Envs stepped together (one batched CEM per step).
    :param policy_spec: How to build the policy copy.
    :param settings: QTOpt settings of :class:`AlgorithmView` (exploration ``epsilon``, action space...).
    :param action_noise: The model's action noise, if any (each collector gets its own copy).
    :param keep_infos: Send whole info dicts (the buffer's ``copy_info_dict``).
    :param seed: Seed of the envs and of the acting noise (a restarted collector draws a fresh one).
    """

    def __init__(
        self,
        index: int,
        env_fn: Callable[[], gym.Env],
        n_envs: int,
        policy_spec: PolicySpec,
        settings: dict[str, Any],
        action_noise: ActionNoise | None = None,
        keep_infos: bool = False,
        seed: int | None = None,
    ) -> None:
        super().__init__()
        self.index = index
        if _was_restarted():
            seed = None  # the same seed would replay the episodes lost with the dead process
        if seed is not None:
            set_random_seed(seed)
        self.env = DummyVecEnv([env_fn] * n_envs)
        self.env.seed(seed)
        self.env.action_space.seed(seed)
        self.policy = policy_spec.build("cpu")
        self.view = AlgorithmView(self.policy, **settings)
        self.action_space = self.env.action_space
        noise = copy.deepcopy(action_noise)
        if noise is not None and n_envs > 1 and not isinstance(noise, VectorizedActionNoise):
            noise = VectorizedActionNoise(noise, n_envs)
        self.action_noise = noise
        self.hgg = all(self.env.env_is_wrapped(HGGGoalWrapper))
        self.recorders = [EpisodeRecorder(keep_infos) for _ in range(n_envs)]
        self.version = -1
        self.obs = self.env.reset()
        for env_index in range(n_envs):
            self._begin_episode(env_index)

    def _begin_episode(self, env_index: int) -> None:
        recorder = self.recorders[env_index]
        recorder.hgg_goal = bool(self.env.reset_infos[env_index].get("hgg_goal", False))
        recorder.task = None
        if self.hgg:
            initial, goals = self.env.env_method("get_recent_tasks", indices=[env_index])[0]
            recorder.task = (initial[-1], goals[-1])

    def _actions(self, random_actions: bool) -> tuple[Any, np.ndarray]:
        # As SB3's OffPolicyAlgorithm._sample_action: the buffer stores actions scaled to [-1, 1].
        layout = self.policy.action_layout
        if layout is not None:  # hybrid: as QTOpt._sample_action, per-env actions for the env, flat ones stored
            if random_actions:
                actions = [self.action_space.sample() for _ in range(self.env.num_envs)]
            else:
                actions, _ = self.view.predict(self.obs, deterministic=False)
            return layout.env_and_buffer_actions(actions, None if self.action_noise is None else self.action_noise())
        if random_actions:
            unscaled = np.array([self.action_space.sample() for _ in range(self.env.num_envs)])
        else:
            unscaled, _ = self.view.predict(self.obs, deterministic=False)
        scaled = self.policy.scale_action(unscaled)
        if self.action_noise is not None:
            scaled = np.clip(scaled + self.action_noise(), -1, 1)
        return self.policy.unscale_action(scaled), scaled

    def collect(self, n_steps: int, version: int, weights: list[Any], random_actions: bool = False) -> CollectResult:
        """
        Step every env ``n_steps`` times and return the episodes that ended.

        :param n_steps: Steps per env.
        :param version: Version (learner gradient step) of ``weights``.
        :param weights: ``[ObjectRef]`` of the online critic's weights (loaded when ``version`` is new).
        :param random_actions: Act uniformly at random (the warm-up before ``learning_starts``).
        :return: The finished episodes and the call's statistics.
        """
        start = time.perf_counter()
        if version != self.version:
            load_snapshot(self.policy, ray.get(weights[0]))
            self.version = version
        episodes = []
        n_envs = self.env.num_envs
        for _ in range(n_steps):
            actions, buffer_actions = self._actions(random_actions)
            new_obs, rewards, dones, infos = self.env.step(actions)
            current, following = split_batched(self.obs, n_envs), split_batched(new_obs, n_envs)
            for env_index in range(n_envs):
                info = infos[env_index]
                next_obs = info["terminal_observation"] if dones[env_index] else following[env_index]
                recorder = self.recorders[env_index]
                recorder.record(current[env_index], next_obs, buffer_actions[env_index], rewards[env_index], info)
                if dones[env_index]:
                    recorder.policy_version = self.version
                    episodes.append(recorder.finish(self.index))
                    if self.action_noise is not None:
                        self.action_noise.reset(**({"indices": [env_index]} if n_envs > 1 else {}))
                    self._begin_episode(env_index)
            self.obs = new_obs
        unfinished = sum(len(recorder.steps) for recorder in self.recorders)
        return CollectResult(episodes, n_steps * n_envs, time.perf_counter() - start, self.version, os.getpid(), unfinished)

    def set_hgg_goals(self, env_index: int, goals: np.ndarray) -> None:
        """
        Queue HGG goals for the next resets of one env (its ``HGGGoalWrapper.set_hgg_goals``).

        :param env_index: Env of this collector.
        :param goals: Goals ``(n, goal_dim)``.
        """
        self.env.env_method("set_hgg_goals", goals, indices=[env_index])


class BellmanUpdater(_Actor):
    """
    Computes TD targets (QTOpt's own ``td_target``) for batches the learner samples, on a snapshot of the target and
    lagged critics.

    :param policy_spec: How to build the policy copy.
    :param settings: QTOpt settings of :class:`AlgorithmView` (``gamma``, ``target_bounds``...).
    :param device: Torch device of the computation.
    """

    def __init__(self, policy_spec: PolicySpec, settings: dict[str, Any], device: str = "cpu") -> None:
        super().__init__()
        self.device = th.device(device)
        self.view = AlgorithmView(policy_spec.build(self.device), **settings)
        self.version = -1

    def targets(self, batch: Any, seed: int, version: int, weights: list[Any]) -> tuple[th.Tensor, int, float]:
        """
        :param batch: A slim batch (see :func:`~sb3_qtopt.distributed.weights.batch_to`).
        :param seed: Seed of the target-CEM noise.
        :param version: Version (learner gradient step) of ``weights``.
        :param weights: ``[ObjectRef]`` of the target and lagged critics' weights (loaded when ``version`` is new).
        :return: Targets ``(batch, 1)`` on the CPU, the version they were computed with, seconds spent.
        """
        start = time.perf_counter()
        if version != self.version:
            load_snapshot(self.view.policy, ray.get(weights[0]))
            self.version = version
        target = seeded_td_target(self.view, batch_to(batch, self.device), seed)
        return target.cpu(), self.version, time.perf_counter() - start
