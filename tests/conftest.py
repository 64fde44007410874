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
