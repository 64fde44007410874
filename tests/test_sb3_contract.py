"""What SB3's off-policy algorithms accept, QTOpt accepts too (some cases adapted from SB3's own tests)."""

import random
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from envs import PointGoalEnv
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_qtopt import EnergyDynamicBuffer, HerHggReplayBuffer, HGGGoalWrapper, QTOpt, SeededResetWrapper

TINY = dict(net_arch=[32, 32])
FAST = dict(cem_samples=16, cem_elites=4, policy_kwargs=TINY)


def _parameters(model: QTOpt) -> th.Tensor:
    return th.nn.utils.parameters_to_vector(model.policy.parameters()).detach().clone()


# ---------------------------------------------------------------------------------- buffer smaller than a batch
@pytest.mark.parametrize(
    ("env_fn", "buffer_class"),
    [
        (lambda: gym.make("Pendulum-v1"), None),
        (lambda: PointGoalEnv(episode_length=10), HerHggReplayBuffer),
        (lambda: PointGoalEnv(episode_length=10), EnergyDynamicBuffer),
    ],
    ids=["replay-buffer", "her-hgg", "energy-dynamic"],
)
def test_buffer_smaller_than_a_batch_samples_with_replacement(env_fn, buffer_class):
    env = env_fn()
    policy = "MlpPolicy" if isinstance(env.observation_space, spaces.Box) else "MultiInputPolicy"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # not even a warning: SB3 does not warn either
        model = QTOpt(policy, env, buffer_size=30, batch_size=64, learning_starts=20, replay_buffer_class=buffer_class, **FAST)
    model.learn(60)
    assert model.replay_buffer.full and model._n_updates == 60 - 20
    batch = model.replay_buffer.sample(64)
    assert len(batch.actions) == 64  # 64 rows drawn from 30 stored transitions


# ---------------------------------------------------------------------------------- gradient_steps 0 and -1
def test_gradient_steps_zero_collects_without_training():
    model = QTOpt("MlpPolicy", "Pendulum-v1", gradient_steps=0, learning_starts=10, **FAST)
    before = _parameters(model)
    model.learn(50)
    assert model.replay_buffer.size() == 50 and model._n_updates == 0
    assert th.equal(before, _parameters(model))


@pytest.mark.parametrize("train_freq", [3, (3, "step")])
def test_gradient_steps_minus_one_trains_one_step_per_env_step(train_freq):
    # SB3's test_offpolicy_multi_env: as many gradient steps as transitions collected, over all envs
    env = make_vec_env("Pendulum-v1", n_envs=2)
    model = QTOpt("MlpPolicy", env, learning_starts=0, train_freq=train_freq, gradient_steps=-1, batch_size=4, **FAST)
    model.learn(total_timesteps=3)
    assert model.logger.name_to_value["train/n_updates"] == 3 * env.num_envs


# ---------------------------------------------------------------------------------- envs without reset options
class SeedOnlyPointGoalEnv(PointGoalEnv):
    """A goal env whose ``reset()`` takes ``seed`` but not ``options`` (older user envs, SB3's own test envs)."""

    def reset(self, seed=None):  # type: ignore[override]
        return super().reset(seed=seed)


@pytest.mark.parametrize(
    "wrap",
    [SeededResetWrapper, HGGGoalWrapper, lambda env: HGGGoalWrapper(SeededResetWrapper(env))],
    ids=["seeded-reset", "hgg-goal", "both"],
)
def test_our_wrappers_reset_as_a_vec_env_does(wrap):
    venv = DummyVecEnv([lambda: wrap(SeedOnlyPointGoalEnv(episode_length=10))])
    venv.seed(3)
    first = venv.reset()
    assert venv.reset()["desired_goal"].shape == first["desired_goal"].shape
    model = QTOpt("MultiInputPolicy", venv, learning_starts=20, batch_size=8, seed=0, **FAST)
    model.learn(40)
    assert model._n_updates == 20


def test_reset_options_still_reach_the_env():
    seen = []

    class OptionsEnv(PointGoalEnv):
        def reset(self, *, seed=None, options=None):
            seen.append(options)
            return super().reset(seed=seed)

    venv = DummyVecEnv([lambda: HGGGoalWrapper(SeededResetWrapper(OptionsEnv()))])
    venv.set_options({"level": 2})
    venv.reset()
    venv.reset()
    assert seen == [{"level": 2}, None]  # given once, as SB3 passes them


# ---------------------------------------------------------------------------------- predict
def test_predict_of_a_gym_reset_tuple_raises_sb3s_error():
    model = QTOpt("MlpPolicy", "Pendulum-v1", **FAST)
    obs_and_info = gym.make("Pendulum-v1").reset(seed=0)
    with pytest.raises(ValueError, match=r"You are probably mixing Gym API with SB3 VecEnv API"):
        model.predict(obs_and_info)


def test_predict_shapes_as_sb3():
    # SB3's test_predict: one observation or a batch from a VecEnv
    model = QTOpt("MlpPolicy", "Pendulum-v1", **FAST)
    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=0)
    for deterministic in (True, False):
        action, _ = model.predict(obs, deterministic=deterministic)
        assert action.shape == env.action_space.shape and env.action_space.contains(action)
    vec_env = DummyVecEnv([lambda: gym.make("Pendulum-v1")] * 2)
    actions, _ = model.predict(vec_env.reset())
    assert actions.shape == (2, *env.action_space.shape)


# ---------------------------------------------------------------------------------- SB3's generic off-policy tests
@pytest.mark.parametrize(
    "action_noise",
    [NormalActionNoise(np.zeros(1), 0.1 * np.ones(1)), OrnsteinUhlenbeckActionNoise(np.zeros(1), 0.1 * np.ones(1))],
)
def test_sb3_run_with_action_noise(action_noise):
    # SB3's test_deterministic_pg: a buffer of 250, 100 random steps first
    model = QTOpt("MlpPolicy", "Pendulum-v1", learning_starts=100, buffer_size=250, action_noise=action_noise, **FAST)
    model.learn(total_timesteps=200)
    assert model._n_updates == 100


@pytest.mark.parametrize("train_freq", [4, (4, "step"), (1, "episode")])
def test_sb3_train_freq_and_load_with_train_freq(tmp_path, train_freq):
    # SB3's test_train_freq, Pendulum episodes shortened to keep it quick
    env = make_vec_env(lambda: gym.wrappers.TimeLimit(gym.make("Pendulum-v1"), 25), n_envs=1)
    model = QTOpt("MlpPolicy", env, learning_starts=20, buffer_size=10_000, train_freq=train_freq, batch_size=16, **FAST)
    model.learn(total_timesteps=50)
    model.save(tmp_path / "test_save.zip")
    model = QTOpt.load(tmp_path / "test_save.zip", env=env)
    model.learn(total_timesteps=50)
    model = QTOpt.load(tmp_path / "test_save.zip", train_freq=train_freq, env=env)
    model.learn(total_timesteps=50)
    assert model._n_updates > 0


@pytest.mark.parametrize("train_freq", ["4", ("1", "episode"), "non_sense", (1, "close")])
def test_sb3_train_freq_fail(train_freq):
    with pytest.raises(ValueError, match="train_freq"):
        QTOpt("MlpPolicy", "Pendulum-v1", train_freq=train_freq, **FAST)


def test_sb3_offpolicy_multi_env_with_time_limits():
    # SB3's test_offpolicy_multi_env: two envs, time-outs handled, vectorised action noise
    env = make_vec_env(lambda: gym.wrappers.TimeLimit(gym.make("Pendulum-v1"), 50), n_envs=2)
    noise = NormalActionNoise(np.zeros(1), 0.1 * np.ones(1))
    model = QTOpt("MlpPolicy", env, learning_starts=100, buffer_size=10_000, train_freq=5, action_noise=noise, **FAST)
    model.learn(total_timesteps=150)
    assert model.num_timesteps == 150


def test_sb3_subclassed_space_env_and_float_total_timesteps():
    # SB3's test_subclassed_space_env (its env's reset takes no options), and learn(1e2) as SB3 takes floats
    class SubClassedBox(spaces.Box):
        pass

    class CustomSubClassedSpaceEnv(gym.Env):
        def __init__(self):
            super().__init__()
            self.observation_space = SubClassedBox(-1, 1, shape=(2,), dtype=np.float32)
            self.action_space = SubClassedBox(-1, 1, shape=(2,), dtype=np.float32)

        def reset(self, seed=None):
            return self.observation_space.sample(), {}

        def step(self, action):
            return self.observation_space.sample(), 0.0, np.random.rand() > 0.5, False, {}

    model = QTOpt("MlpPolicy", CustomSubClassedSpaceEnv(), learning_starts=50, **FAST)
    model.learn(1e2)
    assert model.num_timesteps == 100


def test_float_learning_starts_and_total_timesteps_as_sb3_takes_them():
    # rl-zoo3 files write 1e4-style numbers; SB3 compares both with num_timesteps
    model = QTOpt("MlpPolicy", "Pendulum-v1", learning_starts=1e1, batch_size=8, **FAST)
    model.learn(3e1)
    assert model.num_timesteps == 30 and model._n_updates == 20


# ---------------------------------------------------------------------------------- least surprise
def _global_states() -> tuple:
    return random.getstate(), np.random.get_state()[1].copy(), th.get_rng_state().clone()


def _assert_same_states(a: tuple, b: tuple) -> None:
    assert a[0] == b[0]
    np.testing.assert_array_equal(a[1], b[1])
    assert th.equal(a[2], b[2])


def test_load_leaves_the_global_generators_as_they_were(tmp_path):
    model = QTOpt("MlpPolicy", "Pendulum-v1", learning_starts=20, batch_size=8, seed=7, **FAST)
    model.learn(40)
    model.save(tmp_path / "model")
    random.seed(123), np.random.seed(123), th.manual_seed(123)  # the user's own generator state
    before = _global_states()
    loaded = QTOpt.load(tmp_path / "model", env=gym.make("Pendulum-v1"))
    _assert_same_states(before, _global_states())
    loaded.learn(20, reset_num_timesteps=False)  # still trains

    # restore_rng=True brings back the saved run's generators instead
    model.save(tmp_path / "model")
    at_save = _global_states()
    random.seed(5), np.random.seed(5), th.manual_seed(5)
    QTOpt.load(tmp_path / "model", restore_rng=True)
    _assert_same_states(at_save, _global_states())


def test_only_panda_gym_envs_get_seeded_resets():
    from stable_baselines3.common.env_util import is_wrapped

    pendulum = QTOpt("MlpPolicy", "Pendulum-v1", **FAST).get_env().envs[0]
    assert not is_wrapped(pendulum, SeededResetWrapper)
    reach = QTOpt("MultiInputPolicy", gym.make("PandaReach-v3"), **FAST).get_env().envs[0]
    assert is_wrapped(reach, SeededResetWrapper)


def test_panda_gym_ids_in_module_form_work():
    # Gymnasium's "module:EnvId" form imports panda_gym itself (otherwise users import panda_gym first)
    model = QTOpt("MultiInputPolicy", "panda_gym:PandaReach-v3", **FAST)
    assert type(model.get_env().envs[0].unwrapped).__module__.startswith("panda_gym")
