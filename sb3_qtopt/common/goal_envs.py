"""What a goal-conditioned env promises about its rewards and episode ends, read from the env without stepping it."""

from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

# Keys of a goal-conditioned observation (gymnasium-robotics convention); the one definition in the package.
GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")


def is_goal_space(space: spaces.Space | None) -> bool:
    """
    :param space: An observation space.
    :return: Whether it is a goal-conditioned ``Dict`` (``observation``/``achieved_goal``/``desired_goal`` keys).
    """
    return isinstance(space, spaces.Dict) and set(GOAL_KEYS) <= set(space.spaces)


def _probe_goals(space: spaces.Space, n: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """
    Pairs of goals far apart: unit vectors and unit vectors orthogonal to them, so that they are far apart both as
    positions (distance sqrt(2)) and as orientations (a quaternion goal, PandaFlip's: half a turn).

    :param space: The goal space.
    :return: Goals and far goals, ``(n, *space.shape)`` each.
    """
    # A private generator: drawing from space.sample() would move the space's own.
    rng = np.random.default_rng(0)
    goals = rng.normal(size=(n, int(np.prod(space.shape))))
    goals /= np.linalg.norm(goals, axis=1, keepdims=True)
    if goals.shape[1] == 1:
        far = -goals
    else:
        far = rng.normal(size=goals.shape)
        far -= (far * goals).sum(axis=1, keepdims=True) * goals
        far /= np.linalg.norm(far, axis=1, keepdims=True)
    shape = (n, *space.shape)  # type: ignore[misc]
    return goals.reshape(shape).astype(space.dtype), far.reshape(shape).astype(space.dtype)  # type: ignore[arg-type]


def sparse_goal_reward(env: VecEnv) -> bool:
    """
    Whether the env's ``compute_reward`` is the sparse -1/0 goal reward: 0 where the desired goal equals the achieved
    one, -1 for goals far from it (probed on a few pairs of goals; the env is not stepped).

    :param env: A goal-conditioned VecEnv.
    :return: ``True`` for a -1/0 reward (panda-gym's and Fetch's default ``reward_type="sparse"``), ``False`` for any
        other reward (e.g. ``reward_type="dense"``, ``-distance``) or an env whose ``compute_reward`` cannot be called so.
    """
    if not is_goal_space(env.observation_space) or not env.has_attr("compute_reward"):
        return False
    achieved, far = _probe_goals(env.observation_space["desired_goal"])  # type: ignore[index]

    def reward(goal: np.ndarray, desired: np.ndarray) -> float:
        # One pair at a time: not every compute_reward takes batches (PandaFlip's np.inner makes a matrix of them).
        value: Any = env.env_method("compute_reward", goal, desired, {}, indices=[0])[0]
        return float(np.asarray(value, dtype=np.float64).reshape(-1)[0]) if np.size(value) == 1 else np.nan

    try:
        values = [(reward(goal, goal.copy()), reward(goal, other)) for goal, other in zip(achieved, far, strict=True)]
    except Exception:  # an env whose compute_reward takes other arguments: no promise can be read
        return False
    return all(reached == 0.0 and missed == -1.0 for reached, missed in values)


def ends_on_success(env: VecEnv) -> bool | None:
    """
    Whether the env ends an episode (``terminated``) exactly where its goal is reached.

    Read from the env's own promise, never by stepping it: gymnasium-robotics envs answer through
    ``compute_terminated(goal, goal, info)`` (``False`` for the Fetch and Shadow-hand tasks, continuing tasks);
    panda-gym v3's ``RobotTaskEnv.step`` sets ``terminated = task.is_success(...)`` for every task.

    :param env: A goal-conditioned VecEnv.
    :return: ``True`` or ``False`` where the env says so, ``None`` where it cannot tell.
    """
    if not is_goal_space(env.observation_space):
        return None
    if env.has_attr("compute_terminated"):
        goal = _probe_goals(env.observation_space["desired_goal"], n=1)[0][0]  # type: ignore[index]
        try:
            return bool(env.env_method("compute_terminated", goal, goal.copy(), {}, indices=[0])[0])
        except Exception:  # a compute_terminated of another signature: cannot tell
            return None
    specs = env.get_attr("spec") if env.has_attr("spec") else []
    from_panda = [str(getattr(spec, "entry_point", "")).startswith("panda_gym") for spec in specs if spec is not None]
    if (from_panda and all(from_panda)) or all(env.has_attr(name) for name in ("task", "robot", "sim")):
        return True
    return None
