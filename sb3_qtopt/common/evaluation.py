"""Success-rate evaluation with the paper's protocol, for SB3 models and PD controllers alike."""

from typing import Any

import gymnasium as gym
import numpy as np

from sb3_qtopt.common.envs import ensure_panda_gym_registered


def _stack(observations: list[Any]) -> Any:
    """Batch of the observations of several envs (dict observations are stacked key by key)."""
    if isinstance(observations[0], dict):
        return {key: np.stack([obs[key] for obs in observations]) for key in observations[0]}
    return np.stack(observations)


def _take(actions: Any, index: int) -> Any:
    """Action of one env of a batch (hybrid actions: a dict or tuple of batched parts, or a list of actions)."""
    if isinstance(actions, dict):
        return {key: value[index] for key, value in actions.items()}
    if isinstance(actions, tuple):
        return tuple(value[index] for value in actions)
    return actions[index]


def evaluate_success(
    model: Any,
    env_id: str,
    n_episodes: int = 50,
    seed: int = 0,
    n_envs: int = 1,
    env_kwargs: dict[str, Any] | None = None,
) -> dict[str, float]:
    """
    Success rate of the deterministic policy on test episodes, with no updates.

    Episode ``k`` starts from ``env.reset(seed=seed + k)`` on environments made here, never the training ones, so
    it always uses the real goal distribution (never HGG goals) and is reproducible. The ``n_envs`` envs are
    stepped in lock-step by hand rather than through a VecEnv: VecEnv auto-resets are unseeded, and panda-gym v3
    then draws a fresh task generator from OS entropy. The result is reproducible for a given ``n_envs``, but not
    across ``n_envs``: a panda-gym (PyBullet) env reset with a seed does not replay a fresh env's episode exactly
    (the simulation keeps state from earlier episodes), so a learned policy can end some episodes differently
    when they run on another env.

    :param model: Anything with SB3's ``predict(obs, state, episode_start, deterministic=True)`` (model, PD controller).
    :param env_id: Gymnasium id of a goal environment reporting ``info["is_success"]``.
    :param n_episodes: Number of test episodes.
    :param seed: Seed of the first episode.
    :param n_envs: Number of envs stepped together; with more than one, ``model`` gets their batched observations.
    :param env_kwargs: Keyword arguments of ``gym.make``.
    :return: ``success_rate`` (in ``[0, 1]``), ``mean_episode_length`` and ``n_episodes``.
    """
    if n_episodes < 1 or n_envs < 1:
        raise ValueError(f"n_episodes and n_envs must be positive, got {n_episodes} and {n_envs}")
    ensure_panda_gym_registered(env_id)
    n_envs = min(n_envs, n_episodes)
    envs = [gym.make(env_id, **(env_kwargs or {})) for _ in range(n_envs)]
    try:
        observations = [env.reset(seed=seed + i)[0] for i, env in enumerate(envs)]
        next_episode = n_envs
        active = np.ones(n_envs, dtype=bool)
        episode_start = np.ones(n_envs, dtype=bool)  # tells recurrent policies and PD controllers to reset
        lengths = np.zeros(n_envs, dtype=np.int64)
        state = None
        successes: list[bool] = []
        episode_lengths: list[int] = []
        while active.any():
            # A single env gets its observation unbatched, as SB3's own single-env loops pass it
            obs = _stack(observations) if n_envs > 1 else observations[0]
            actions, state = model.predict(obs, state=state, episode_start=episode_start, deterministic=True)
            actions = actions if n_envs > 1 else [actions]
            episode_start = np.zeros(n_envs, dtype=bool)
            for i in np.flatnonzero(active):
                observations[i], _, terminated, truncated, info = envs[i].step(_take(actions, i))
                lengths[i] += 1
                if not (terminated or truncated):
                    continue
                successes.append(bool(info.get("is_success", False)))
                episode_lengths.append(int(lengths[i]))
                lengths[i] = 0
                episode_start[i] = True
                if next_episode < n_episodes:
                    observations[i] = envs[i].reset(seed=seed + next_episode)[0]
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


def success_rate(model: Any, env_id: str, n_episodes: int = 50, seed: int = 0, n_envs: int = 1) -> float:
    """
    Share of successful test episodes of the deterministic policy (see :func:`evaluate_success` for the protocol).

    :param model: Anything with SB3's ``predict(obs, state, episode_start, deterministic=True)``.
    :param env_id: Gymnasium id of a goal environment reporting ``info["is_success"]``.
    :param n_episodes: Number of test episodes.
    :param seed: Seed of the first episode.
    :param n_envs: Number of envs stepped together (see :func:`evaluate_success`: keep it fixed to compare runs).
    :return: Success rate in ``[0, 1]``.
    """
    return evaluate_success(model, env_id, n_episodes, seed, n_envs)["success_rate"]
