"""Reproducible success-rate measurement of the PD experts."""

from typing import Any

import gymnasium as gym
import numpy as np
import panda_gym  # noqa: F401  (registers the Panda envs)

from sb3_qtopt.experts.controllers import PandaPDController, make_pd_controller


def evaluate_pd_controller(
    env_id: str,
    n_episodes: int = 100,
    seed: int = 0,
    n_envs: int = 4,
    controller: PandaPDController | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> dict[str, float]:
    """
    Success rate of a pure PD controller, with every episode reset from its own seed.

    panda-gym v3 draws a fresh, unseeded task RNG at every reset without a seed (which VecEnv
    auto-resets are), so the envs are stepped here in lock-step by hand and episode ``k`` is reset
    with ``seed + k``: the figures are reproducible and independent of ``n_envs``.

    :param env_id: panda-gym v3 env id.
    :param n_episodes: Number of episodes to run.
    :param seed: Seed of the first episode.
    :param n_envs: Number of envs stepped together (the controller is called on the batch).
    :param controller: Controller to evaluate (default: ``make_pd_controller(env_id)``).
    :param env_kwargs: Keyword arguments of ``gym.make``.
    :return: ``success_rate``, ``mean_episode_length`` and ``n_episodes``.
    """
    if n_episodes < 1 or n_envs < 1:
        raise ValueError(f"n_episodes and n_envs must be positive, got {n_episodes} and {n_envs}")
    controller = controller if controller is not None else make_pd_controller(env_id)
    n_envs = min(n_envs, n_episodes)
    envs = [gym.make(env_id, **(env_kwargs or {})) for _ in range(n_envs)]
    try:
        obs_list = [env.reset(seed=seed + i)[0] for i, env in enumerate(envs)]
        next_episode = n_envs
        active = np.ones(n_envs, dtype=bool)
        lengths = np.zeros(n_envs, dtype=np.int64)
        state = controller.initial_state(n_envs)
        successes: list[bool] = []
        episode_lengths: list[int] = []
        while active.any():
            batch = {key: np.stack([obs[key] for obs in obs_list]) for key in obs_list[0]}
            actions, state = controller.predict(batch, state)
            for i in np.flatnonzero(active):
                obs_list[i], _, terminated, truncated, info = envs[i].step(actions[i])
                lengths[i] += 1
                if not (terminated or truncated):
                    continue
                successes.append(bool(info.get("is_success", False)))
                episode_lengths.append(int(lengths[i]))
                lengths[i] = 0
                state.reset(np.arange(n_envs) == i)
                if next_episode < n_episodes:
                    obs_list[i] = envs[i].reset(seed=seed + next_episode)[0]
                    next_episode += 1
                else:
                    active[i] = False
    finally:
        for env in envs:
            env.close()
    return {
        "success_rate": float(np.mean(successes)),
        "mean_episode_length": float(np.mean(episode_lengths)),
        "n_episodes": len(successes),
    }
