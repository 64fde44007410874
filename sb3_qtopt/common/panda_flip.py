"""PandaFlip-v3 with a reward that HER can score in batches."""

from typing import Any

import gymnasium as gym
import numpy as np


class FlipRewardWrapper(gym.Wrapper):
    """
    ``compute_reward`` of PandaFlip-v3 (panda-gym 3.0.x) for batches of goals, as HER relabelling calls it.

    panda-gym scores an orientation goal with ``1 - np.inner(a, b) ** 2``: for batches ``a``, ``b`` of shape
    ``(n, 4)``, ``np.inner`` is the ``(n, n)`` matrix of all pairs, so a replay buffer gets ``n * n`` rewards for
    ``n`` goals (QTOpt then fails on mismatched tensor sizes). This wrapper computes the same distance pair by pair
    (``1 - (a . b) ** 2`` per row), with the task's own threshold and reward type. Single goals get panda-gym's value.

    :param env: A PandaFlip-v3 env (``PandaFlipDense-v3`` too), possibly wrapped.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        task = getattr(env.unwrapped, "task", None)
        if task is None or not hasattr(task, "distance_threshold") or not hasattr(task, "reward_type"):
            raise TypeError(f"FlipRewardWrapper wraps panda-gym's PandaFlip envs, got {env.unwrapped!r}")
        self.distance_threshold = float(task.distance_threshold)
        self.reward_type = str(task.reward_type)

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """
        Reward of each (achieved, desired) orientation pair.

        :param achieved_goal: Quaternions ``(4,)`` or ``(n, 4)``.
        :param desired_goal: Quaternions of the same shape.
        :param info: Unused (kept for the goal-env signature).
        :return: The rewards, shape ``()`` or ``(n,)``: -1/0 (sparse) or minus the distance (dense).
        """
        achieved, desired = np.asarray(achieved_goal), np.asarray(desired_goal)
        if achieved.shape != desired.shape:
            raise ValueError(f"achieved_goal {achieved.shape} and desired_goal {desired.shape} must have the same shape")
        distance = 1.0 - np.sum(achieved * desired, axis=-1) ** 2
        if self.reward_type == "sparse":
            return -np.array(distance > self.distance_threshold, dtype=np.float32)
        return -distance.astype(np.float32)
