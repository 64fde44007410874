"""The panda-gym tasks beyond Push and PickAndPlace: PandaFlip-v3's batched reward, the Flip recipe's first updates."""

import dataclasses
import os
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from sb3_qtopt.common.envs import ensure_panda_gym_registered
from sb3_qtopt.common.panda_flip import FlipRewardWrapper


def make_flip(env_id: str = "PandaFlip-v3") -> gym.Env:
    import panda_gym.assets

    # The panda-gym 3.0.7 wheel lacks the cube's texture file (panda-gym issue #71): PandaFlip cannot be made then
    if not os.path.isfile(os.path.join(panda_gym.assets.get_data_path(), "colored_cube.png")):
        pytest.skip("panda-gym's assets/colored_cube.png is missing (panda-gym 3.0.7 wheel), PandaFlip cannot be made")
    ensure_panda_gym_registered(env_id)
    return gym.make(env_id)


@pytest.mark.parametrize("env_id", ["PandaFlip-v3", "PandaFlipDense-v3"])
def test_flip_reward_is_scored_pair_by_pair(env_id):
    env = make_flip(env_id)
    wrapped = FlipRewardWrapper(env)
    rng = np.random.default_rng(0)
    achieved = rng.normal(size=(6, 4))
    achieved /= np.linalg.norm(achieved, axis=1, keepdims=True)
    desired = achieved.copy()
    desired[1] = -desired[1]  # the same orientation
    desired[3:] = rng.normal(size=(3, 4))
    desired[3:] /= np.linalg.norm(desired[3:], axis=1, keepdims=True)
    assert np.shape(env.unwrapped.compute_reward(achieved, desired, {})) == (6, 6)  # panda-gym's all-pairs matrix
    rewards = wrapped.compute_reward(achieved, desired, [{}] * 6)
    assert rewards.shape == (6,)
    expected = [env.unwrapped.compute_reward(a, d, {}) for a, d in zip(achieved, desired, strict=True)]
    np.testing.assert_allclose(rewards, expected, atol=1e-6)
    assert wrapped.compute_reward(achieved[0], desired[0], {}) == pytest.approx(expected[0])
    with pytest.raises(ValueError, match="same shape"):
        wrapped.compute_reward(achieved, desired[:2], {})
    env.close()
    with pytest.raises(TypeError, match="PandaFlip"):
        FlipRewardWrapper(gym.make("Pendulum-v1"))


def test_flip_recipe_trains_with_relabelled_goals():
    # Without FlipRewardWrapper the first gradient step fails: HER gets n * n rewards for n relabelled goals.
    make_flip().close()
    sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
    try:
        from configs import EXPERIMENTS, build
    finally:
        sys.path.pop(0)
    experiment = dataclasses.replace(
        EXPERIMENTS["flip_recipe"], budget=1_500, model_kwargs=dict(EXPERIMENTS["flip_recipe"].model_kwargs)
    )
    experiment.model_kwargs.update(learning_starts=200, batch_size=32, policy_kwargs={"net_arch": [32, 32]})
    model, callbacks = build(experiment, seed=0)
    assert callbacks == [] and experiment.offline_steps == 0
    model.learn(300)
    samples = model.replay_buffer.sample(64, env=None)
    assert samples.rewards.shape == (64, 1) and set(samples.rewards.unique().tolist()) <= {-1.0, 0.0}
    model.get_env().close()
