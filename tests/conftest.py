import os

# Small tensors everywhere: one thread is much faster than oversubscribing 2 cores.
os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium as gym
import panda_gym  # noqa: F401  (registers the Panda environments)
import pytest
import torch as th

th.set_num_threads(1)

TINY_NET = dict(net_arch=[32, 32])


@pytest.fixture
def reach_env():
    env = gym.make("PandaReach-v3")
    yield env
    env.close()


def success_rate(model, env_id: str, n_episodes: int, seed: int = 1000) -> float:
    """Deterministic evaluation on fresh episodes with fixed seeds, no updates."""
    env = gym.make(env_id)
    successes = []
    for episode in range(n_episodes):
        obs, _ = env.reset(seed=seed + episode)
        done = False
        info = {}
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        successes.append(float(info["is_success"]))
    env.close()
    return sum(successes) / n_episodes
