"""Hindsight Goal Generation (Ren et al., 2019): achieved-trajectory pool and goal matching (Eq. 5-7)."""

import numpy as np
from gymnasium import spaces


class AchievedTrajectoryPool:
    """
    Ring buffer of achieved-goal trajectories with the initial observation of each.

    :param capacity: Number of trajectories kept (the oldest is replaced first).
    :param observation_space: Goal-conditioned ``Dict`` observation space of the environment.
    """

    def __init__(self, capacity: int, observation_space: spaces.Dict) -> None:
        self.capacity = capacity
        goal_dim = int(np.prod(observation_space["achieved_goal"].shape))
        # Grown on demand: episode lengths are only known once episodes finish (panda-gym stops on success).
        self.achieved = np.zeros((capacity, 2, goal_dim), dtype=np.float32)
        self.lengths = np.zeros(capacity, dtype=np.int64)
        self.initial_obs = {
            key: np.zeros((capacity, *space.shape), dtype=space.dtype) for key, space in observation_space.spaces.items()
        }
        self.pos = 0
        self.size = 0

    def add(self, achieved: np.ndarray, initial_obs: dict[str, np.ndarray]) -> None:
        """
        Store one trajectory.

        :param achieved: Achieved goals ``ag_0 .. ag_T``, shape ``(T + 1, goal_dim)``.
        :param initial_obs: Observation at ``t = 0`` (one entry per key, without batch dimension).
        """
        length = len(achieved)
        if length > self.achieved.shape[1]:
            grown = np.zeros((self.capacity, length, self.achieved.shape[2]), dtype=self.achieved.dtype)
            grown[:, : self.achieved.shape[1]] = self.achieved
            self.achieved = grown
        self.achieved[self.pos, :length] = achieved
        self.achieved[self.pos, length:] = 0.0
        self.lengths[self.pos] = length
        for key, value in initial_obs.items():
            self.initial_obs[key][self.pos] = value
        self.pos = (self.pos + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def candidate_mask(self) -> np.ndarray:
        """
        Which ``(trajectory, t)`` pairs may become goals.

        ``t = 0`` is excluded: that goal is achieved at reset, so panda-gym would end the episode at once.

        :return: Boolean mask ``(size, T_max)``.
        """
        steps = np.arange(self.achieved.shape[1])
        return (steps[None, :] >= 1) & (steps[None, :] < self.lengths[: self.size, None])


def goal_space_diameter(initial_goals: np.ndarray, goals: np.ndarray) -> float:
    """
    Largest distance between the initial achieved goal and the goal of the given tasks.

    :param initial_goals: ``phi(s0)`` of the tasks, ``(K, goal_dim)``.
    :param goals: Their goals, ``(K, goal_dim)``.
    :return: The diameter estimate ``D`` (``> 0``; a tiny floor keeps the value term defined).
    """
    distances = np.linalg.norm(np.asarray(goals, dtype=np.float64) - np.asarray(initial_goals, dtype=np.float64), axis=-1)
    return max(float(distances.max(initial=0.0)), 1e-6)


def hgg_value_in_distance_units(values: np.ndarray, gamma: float, diameter: float) -> np.ndarray:
    """
    Rescale values ``V`` of a ``{-1, 0}`` reward to distance units for the matching cost: ``V (1 - gamma) D``.

    ``V`` lies in ``[-1 / (1 - gamma), 0]`` and goal distances in ``[0, D]``; used raw, the value term outweighs
    every distance (``docs/developer/design_notes.md``). Ren et al.'s code applies the same scaling.

    :param values: Values ``V(s0, g)``.
    :param gamma: Discount factor of the values.
    :param diameter: Goal-space diameter ``D`` (:func:`goal_space_diameter`).
    :return: ``V (1 - gamma) D``, in ``[-D, 0]`` for values in range.
    """
    return np.asarray(values, dtype=np.float64) * (1.0 - gamma) * diameter


def hgg_cost_matrix(
    pool_initial: np.ndarray,
    pool_achieved: np.ndarray,
    pool_values: np.ndarray,
    candidates: np.ndarray,
    task_initial: np.ndarray,
    task_goals: np.ndarray,
    c: float,
    lipschitz: float,
) -> tuple[np.ndarray, np.ndarray]:
    """
    HGG matching cost between pool trajectories and target tasks (Eq. 6-7).

    ``cost[p, k] = c * ||phi(s0_k) - phi(s0'_p)|| + min_t (||g_k - ag'_{p,t}|| - V(s0'_p, ag'_{p,t}) / L)``.

    :param pool_initial: ``phi(s0')`` of the pool trajectories, ``(P, goal_dim)``.
    :param pool_achieved: Achieved goals of the pool trajectories, ``(P, T, goal_dim)``.
    :param pool_values: ``V(s0'_p, ag'_{p,t})`` in distance units, ``(P, T)`` (ignored where ``candidates`` is false).
    :param candidates: Which ``(p, t)`` may be chosen, ``(P, T)``; each trajectory needs at least one.
    :param task_initial: ``phi(s0)`` of the target tasks, ``(K, goal_dim)``.
    :param task_goals: Real goals of the target tasks, ``(K, goal_dim)``.
    :param c: Weight of the initial-state distance (``> 0``).
    :param lipschitz: Lipschitz constant ``L`` of the value function (``> 0``).
    :return: ``cost`` ``(P, K)`` and ``best_t`` ``(P, K)``, the minimising step of trajectory ``p`` for task ``k``.
    """
    n_pool, horizon, goal_dim = pool_achieved.shape
    points = pool_achieved.reshape(-1, goal_dim).astype(np.float64)
    goals = np.asarray(task_goals, dtype=np.float64)
    # Expanded squared distance keeps memory at (P*T, K) instead of (P*T, K, goal_dim).
    sq_dist = (points**2).sum(1)[:, None] + (goals**2).sum(1)[None, :] - 2.0 * points @ goals.T
    goal_dist = np.sqrt(np.maximum(sq_dist, 0.0)).reshape(n_pool, horizon, -1)
    residual = goal_dist - np.asarray(pool_values, dtype=np.float64)[:, :, None] / lipschitz
    residual = np.where(np.asarray(candidates, dtype=bool)[:, :, None], residual, np.inf)
    best_t = residual.argmin(axis=1)
    best = np.take_along_axis(residual, best_t[:, None, :], axis=1)[:, 0]
    initial_dist = np.linalg.norm(
        np.asarray(pool_initial, dtype=np.float64)[:, None, :] - np.asarray(task_initial, dtype=np.float64)[None], axis=-1
    )
    return c * initial_dist + best, best_t


def match_trajectories(cost: np.ndarray) -> np.ndarray:
    """
    Minimum-cost bipartite matching of pool trajectories (rows) to target tasks (columns).

    :param cost: Cost matrix ``(P, K)``.
    :return: For each task ``k`` the matched trajectory index, ``(K,)``; ``-1`` where ``P < K`` leaves it unmatched.
    """
    from scipy.optimize import linear_sum_assignment  # scipy loads in ~0.3 s: only when HGG is used

    rows, cols = linear_sum_assignment(cost)
    assignment = np.full(cost.shape[1], -1, dtype=np.int64)
    assignment[cols] = rows
    return assignment


def select_hgg_goals(
    pool_initial: np.ndarray,
    pool_achieved: np.ndarray,
    pool_values: np.ndarray,
    candidates: np.ndarray,
    task_initial: np.ndarray,
    task_goals: np.ndarray,
    c: float,
    lipschitz: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Intermediate goals for the target tasks: the minimising achieved goal of each matched trajectory.

    Parameters as in :func:`hgg_cost_matrix`; needs ``P >= K``.

    :return: ``goals`` ``(K, goal_dim)``, matched trajectory ``(K,)`` and step ``(K,)`` of each goal.
    """
    cost, best_t = hgg_cost_matrix(
        pool_initial, pool_achieved, pool_values, candidates, task_initial, task_goals, c=c, lipschitz=lipschitz
    )
    trajectories = match_trajectories(cost)
    steps = best_t[trajectories, np.arange(len(trajectories))]
    return pool_achieved[trajectories, steps].copy(), trajectories, steps
