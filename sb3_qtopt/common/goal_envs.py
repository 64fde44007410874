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


def _probe_goals(space: spaces.Space, n: int = 8) -> np.ndarray:
    # Goals of the space's shape from a private generator: drawing from space.sample() would move the space's own.
    rng = np.random.default_rng(0)
    return rng.normal(size=(n, *space.shape)).astype(space.dtype)  # type: ignore[misc]


def sparse_goal_reward(env: VecEnv) -> bool:
    """
    Whether the env's ``compute_reward`` is the sparse -1/0 goal reward: 0 where the desired goal equals the achieved
    one, -1 for goals far from it (probed on a few goals; the env is not stepped).

    :param env: A goal-conditioned VecEnv.
    :return: ``True`` for a -1/0 reward (panda-gym's and Fetch's default ``reward_type="sparse"``), ``False`` for any
        other reward (e.g. ``reward_type="dense"``, ``-distance``) or an env whose ``compute_reward`` cannot be called so.
    """
    if not is_goal_space(env.observation_space) or not env.has_attr("compute_reward"):
        return False
    achieved = _probe_goals(env.observation_space["desired_goal"])  # type: ignore[index]
    far = (achieved + 10.0).astype(achieved.dtype)
    infos: Any = [{} for _ in achieved]
    try:
        reached = env.env_method("compute_reward", achieved, achieved.copy(), infos, indices=[0])[0]
        missed = env.env_method("compute_reward", achieved, far, infos, indices=[0])[0]
    except Exception:  # an env whose compute_reward takes other arguments: no promise can be read
        return False
    reached, missed = np.asarray(reached, dtype=np.float64), np.asarray(missed, dtype=np.float64)
    return reached.shape == missed.shape == (len(achieved),) and bool(np.all(reached == 0.0) and np.all(missed == -1.0))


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
        goal = _probe_goals(env.observation_space["desired_goal"], n=1)[0]  # type: ignore[index]
        try:
            return bool(env.env_method("compute_terminated", goal, goal.copy(), {}, indices=[0])[0])
        except Exception:  # a compute_terminated of another signature: cannot tell
            return None
    specs = env.get_attr("spec") if env.has_attr("spec") else []
    from_panda = [str(getattr(spec, "entry_point", "")).startswith("panda_gym") for spec in specs if spec is not None]
    if (from_panda and all(from_panda)) or all(env.has_attr(name) for name in ("task", "robot", "sim")):
        return True
    return None
