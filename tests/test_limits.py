"""What a machine cannot give: memory for a goal buffer, a Ray cluster at an address. Both fail fast and say why."""

import time
import warnings

import gymnasium as gym
import numpy as np
import psutil
import pytest
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_qtopt import QTOpt
from sb3_qtopt.buffers import EnergyDynamicBuffer, HerHggReplayBuffer
from sb3_qtopt.common.checks import buffer_nbytes

pytest.importorskip("panda_gym")


@pytest.fixture(scope="module")
def reach_env():
    import panda_gym  # noqa: F401

    env = DummyVecEnv([lambda: gym.make("PandaReach-v3")])
    yield env
    env.close()


@pytest.mark.parametrize("buffer_class", [HerHggReplayBuffer, EnergyDynamicBuffer])
@pytest.mark.parametrize("copy_info_dict", [False, True])
def test_goal_buffer_estimate_matches_its_arrays(reach_env, buffer_class, copy_info_dict):
    space, action_space = reach_env.observation_space, reach_env.action_space
    buffer = buffer_class(1000, space, action_space, reach_env, n_envs=1, copy_info_dict=copy_info_dict)
    estimate = buffer_class.estimate_nbytes(1000, space, action_space, 1, copy_info_dict)
    # Arrays that do not grow with buffer_size (one entry per env) are left out of the estimate.
    assert 0 <= buffer_nbytes(buffer) - estimate <= 64


def test_goal_buffer_keeps_sb3_attributes(reach_env):
    space, action_space = reach_env.observation_space, reach_env.action_space
    ours = HerHggReplayBuffer(200, space, action_space, reach_env)
    sb3 = HerReplayBuffer(200, space, action_space, reach_env)
    assert set(vars(sb3)) <= set(vars(ours))
    assert (ours.her_ratio, ours.goal_selection_strategy, ours.n_sampled_goal) == (
        sb3.her_ratio,
        sb3.goal_selection_strategy,
        sb3.n_sampled_goal,
    )


def test_goal_buffer_stores_and_samples_info_dicts(reach_env):
    space, action_space = reach_env.observation_space, reach_env.action_space
    buffer = HerHggReplayBuffer(200, space, action_space, reach_env, copy_info_dict=True)
    obs = reach_env.reset()
    for step in range(60):
        action = np.array([action_space.sample()])
        next_obs, reward, done, infos = reach_env.step(action)
        infos[0]["step"] = step
        buffer.add(obs, next_obs, action, reward, done, infos)
        obs = next_obs
    assert buffer.infos[5, 0]["step"] == 5
    assert buffer.sample(16).rewards.shape == (16, 1)


def test_goal_buffer_too_large_fails_before_allocating(reach_env):
    rss = psutil.Process().memory_info().rss
    start = time.perf_counter()
    with pytest.raises(
        MemoryError, match=r"HerHggReplayBuffer: 10000000000 x 1 transitions, estimated .* GiB.*lower buffer_size"
    ):
        HerHggReplayBuffer(int(1e10), reach_env.observation_space, reach_env.action_space, reach_env)
    assert time.perf_counter() - start < 5
    assert psutil.Process().memory_info().rss - rss < 100 * 2**20


def test_large_goal_buffer_is_built_in_seconds(reach_env):
    # 3e7 transitions: SB3's layout spent about 35 s and 4.7 GiB on one info dict per row before any warning.
    space, action_space = reach_env.observation_space, reach_env.action_space
    size = int(3e7)
    if HerHggReplayBuffer.estimate_nbytes(size, space, action_space) > psutil.virtual_memory().total:
        pytest.skip("this machine cannot hold the buffer once full")
    rss = psutil.Process().memory_info().rss
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # may not fit in what is available now: only the time matters here
        buffer = HerHggReplayBuffer(size, space, action_space, reach_env)
    assert time.perf_counter() - start < 5
    assert psutil.Process().memory_info().rss - rss < 500 * 2**20
    del buffer


def test_goal_buffer_above_available_memory_warns(reach_env):
    space, action_space = reach_env.observation_space, reach_env.action_space
    memory = psutil.virtual_memory()
    ceiling = memory.total + psutil.swap_memory().total
    if ceiling - memory.available < 2**30:
        pytest.skip("too little memory in use on this machine to land between available and total")
    row = HerHggReplayBuffer.estimate_nbytes(1, space, action_space)
    size = int((memory.available + ceiling) / 2 / row)
    with pytest.warns(
        UserWarning, match=r"estimated .* GiB when full .*: it will not fit in memory once full; lower buffer_size"
    ):
        HerHggReplayBuffer(size, space, action_space, reach_env)


def test_unreachable_ray_address_fails_fast():
    pytest.importorskip("ray")
    import ray

    from sb3_qtopt import distributed

    model = QTOpt("MlpPolicy", "Pendulum-v1", learning_starts=10, buffer_size=1000, policy_kwargs={"net_arch": [32, 32]})
    start = time.perf_counter()
    with pytest.raises(ConnectionError, match=r"ray_address='127.0.0.1:1'.*ray start --head"):
        distributed.learn(model, 100, ray_address="127.0.0.1:1")
    assert time.perf_counter() - start < 30
    assert not ray.is_initialized()  # nothing started: no Ray, so no actors
    assert model.num_timesteps == 0
    with pytest.raises(ValueError, match="ray_connect_timeout_s"):
        distributed.learn(model, 100, ray_address="127.0.0.1:1", ray_connect_timeout_s=0)
