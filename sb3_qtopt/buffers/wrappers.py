"""Gymnasium wrapper that lets the HGG buffer choose the goals of training episodes."""

from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np

IDENTITY_QUATERNION = np.array([0.0, 0.0, 0.0, 1.0])


class HGGGoalWrapper(gym.Wrapper):
    """
    Replace the goal of each new episode by an HGG intermediate goal, and record the real tasks.

    The buffer (:class:`sb3_qtopt.buffers.HerHggReplayBuffer` with ``hgg=True``) fills a queue of goals
    through ``VecEnv.env_method("set_hgg_goals", goals)``; every ``reset()`` pops one. With an empty queue
    the episode keeps its real goal. The real task of every reset (initial achieved goal, i.e. the
    state abstraction ``phi(s0)``, and real desired goal) is recorded for ``get_recent_tasks()``, from
    which the buffer draws the target tasks. Works through ``DummyVecEnv`` and ``SubprocVecEnv``.

    Wrap only the training environment: evaluation environments must keep their real goals. Wrap the
    goal environment directly (``make_vec_env(..., wrapper_class=HGGGoalWrapper)``): the observation is
    re-read from the unwrapped environment after the goal is replaced, which would bypass observation
    wrappers placed in between.

    Supported environments: panda-gym (``unwrapped.task.goal``; the ``"target"`` marker is moved) and
    environments storing their goal in ``unwrapped.goal`` (gymnasium-robotics style). panda-gym ends an
    episode as soon as its goal is reached, with respect to the replaced goal: a queued goal that the
    reset state already achieves is skipped, since it would give an episode without a single useful step.

    ``n_hgg_resets`` counts the episodes started with an HGG goal; ``info["hgg_goal"]`` flags them at reset.

    :param env: Goal-conditioned environment with ``achieved_goal``/``desired_goal`` observations.
    :param task_history: Number of recent real tasks kept for ``get_recent_tasks()``.
    """

    def __init__(self, env: gym.Env, task_history: int = 200) -> None:
        super().__init__(env)
        base = env.unwrapped
        self._panda = hasattr(getattr(base, "task", None), "goal")
        if not self._panda and not hasattr(base, "goal"):
            raise ValueError(
                f"HGGGoalWrapper cannot set the goal of {type(base).__name__}: it needs a panda-gym task "
                "(unwrapped.task.goal) or an unwrapped.goal attribute"
            )
        if task_history < 1:
            raise ValueError(f"task_history must be >= 1, got {task_history}")
        self._goal_queue: deque[np.ndarray] = deque()
        self._recent_tasks: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=task_history)
        self.n_hgg_resets = 0

    def set_hgg_goals(self, goals: np.ndarray) -> None:
        """
        Replace the queue of goals used by the next resets.

        :param goals: Goals, shape ``(n, goal_dim)`` (``n`` may be 0 to clear the queue).
        """
        goals = np.asarray(goals, dtype=np.float64)
        self._goal_queue = deque(goal.copy() for goal in goals.reshape(len(goals), -1)) if goals.size else deque()

    def hgg_queue_size(self) -> int:
        """
        :return: Number of goals still queued.
        """
        return len(self._goal_queue)

    def get_recent_tasks(self) -> tuple[np.ndarray, np.ndarray]:
        """
        Real tasks of the recent resets, before any goal replacement.

        :return: Initial achieved goals ``(n, goal_dim)`` and real desired goals ``(n, goal_dim)``.
        """
        if not self._recent_tasks:
            dim = int(np.prod(self.observation_space["desired_goal"].shape))
            return np.zeros((0, dim)), np.zeros((0, dim))
        initial, goals = zip(*self._recent_tasks, strict=True)
        return np.stack(initial), np.stack(goals)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict[str, np.ndarray], dict]:
        obs, info = self.env.reset(seed=seed, options=options)
        self._recent_tasks.append(
            (np.array(obs["achieved_goal"], dtype=np.float64), np.array(obs["desired_goal"], dtype=np.float64))
        )
        info = {**info, "hgg_goal": False}
        while self._goal_queue:
            goal = self._goal_queue.popleft()
            if self._is_success(obs["achieved_goal"], goal):
                continue
            obs = self._set_goal(obs, goal)
            info.update(hgg_goal=True, is_success=False)
            self.n_hgg_resets += 1
            break
        return obs, info

    def _set_goal(self, obs: dict[str, np.ndarray], goal: np.ndarray) -> dict[str, np.ndarray]:
        base = self.env.unwrapped
        if self._panda:
            base.task.goal = goal.copy()
            base.task.sim.set_base_pose("target", goal, IDENTITY_QUATERNION)
        else:
            base.goal = goal.copy()
        if hasattr(base, "_get_obs"):
            return base._get_obs()
        obs = dict(obs)
        obs["desired_goal"] = goal.astype(obs["desired_goal"].dtype).reshape(obs["desired_goal"].shape)
        return obs

    def _is_success(self, achieved_goal: np.ndarray, goal: np.ndarray) -> bool:
        base = self.env.unwrapped
        if self._panda:
            return bool(base.task.is_success(achieved_goal, goal))
        if hasattr(base, "_is_success"):
            return bool(base._is_success(achieved_goal, goal))
        return False
