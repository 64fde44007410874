"""Success-rate evaluation with the paper's protocol."""

from typing import Any

import gymnasium as gym


def success_rate(model: Any, env_id: str, n_episodes: int = 50, seed: int = 0) -> float:
    """
    Share of successful test episodes of the deterministic policy, with no updates.

    Each episode ``k`` starts from ``env.reset(seed=seed + k)`` on a fresh, unwrapped-by-us environment, so
    it always uses the real goal distribution (never HGG goals) and is reproducible.

    :param model: Anything with SB3's ``predict(obs, deterministic=True)``.
    :param env_id: Gymnasium id of a goal environment reporting ``info["is_success"]``.
    :param n_episodes: Number of test episodes.
    :param seed: Seed of the first episode.
    :return: Success rate in ``[0, 1]``.
    """
    env = gym.make(env_id)
    successes = 0.0
    for episode in range(n_episodes):
        obs, _ = env.reset(seed=seed + episode)
        done, info = False, {}
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        successes += float(info.get("is_success", 0.0))
    env.close()
    return successes / n_episodes
