"""Settings are used as given or refused with an error naming the argument; bad data is caught where it enters."""

import gymnasium as gym
import numpy as np
import pytest
from conftest import TINY_NET
from envs import PointGoalEnv
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env

from sb3_qtopt import QTOpt

TINY = dict(net_arch=[16, 16])


def test_policy_kwargs_are_used_as_given():
    policy_kwargs = dict(n_critics=1, cem_samples=8, cem_elites=2, target_cem_samples=4, net_arch=[8])
    given = dict(policy_kwargs)
    model = QTOpt("MlpPolicy", "Pendulum-v1", policy_kwargs=policy_kwargs)
    policy = model.policy
    assert policy.n_critics == 1 and len(policy.critic.q_networks) == 1
    assert (policy.cem_config.n_samples, policy.cem_config.n_elites) == (8, 2)
    assert policy.target_cem_config.n_samples == 4
    assert policy_kwargs == given  # the caller's dict is not modified


def test_aliases_fill_policy_kwargs_and_conflicts_raise():
    model = QTOpt("MlpPolicy", "Pendulum-v1", n_critics=3, cem_samples=12, policy_kwargs=TINY)
    assert model.policy.n_critics == 3 and model.policy.cem_config.n_samples == 12
    assert QTOpt("MlpPolicy", "Pendulum-v1", n_critics=1, policy_kwargs=dict(n_critics=1)).policy.n_critics == 1
    with pytest.raises(ValueError, match=r"n_critics is given twice with different values"):
        QTOpt("MlpPolicy", "Pendulum-v1", n_critics=2, policy_kwargs=dict(n_critics=1))


def test_one_default_for_the_target_cem():
    from sb3_qtopt.qtopt.policies import QTOptPolicy

    env = gym.make("Pendulum-v1")
    standalone = QTOptPolicy(env.observation_space, env.action_space, lambda _: 1e-3)
    assert standalone.target_cem_config == QTOpt("MlpPolicy", env).policy.target_cem_config


def test_sac_style_net_arch():
    with pytest.warns(UserWarning, match=r"net_arch\['pi'\] is not used"):
        model = QTOpt("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=dict(qf=[24, 12], pi=[64])))
    linear_sizes = [layer.out_features for layer in model.policy.critic.q_networks[0] if hasattr(layer, "out_features")]
    assert linear_sizes == [24, 12, 1]
    with pytest.raises(ValueError, match=r"net_arch as a dict needs a 'qf' key"):
        QTOpt("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=dict(vf=[8])))


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({"cem_samples": 2.5}, TypeError, r"cem_samples must be an int, got 2.5"),
        ({"cem_samples": "64"}, TypeError, r"cem_samples must be an int, got '64'"),
        ({"target_cem_elites": 40}, ValueError, r"target_cem_elites must be in \[1, target_cem_samples=16\]"),
        ({"batch_size": 0}, ValueError, r"batch_size must be >= 1"),
        ({"tau": 2}, ValueError, r"tau must be in \[0.0, 1.0\]"),
        ({"tau": -0.1}, ValueError, r"tau must be in \[0.0, 1.0\]"),
        ({"gamma": 1.5}, ValueError, r"gamma must be in \[0.0, 1.0\]"),
        ({"buffer_size": 0}, ValueError, r"buffer_size must be >= 1"),
        ({"learning_rate": -1e-3}, ValueError, r"learning_rate must be in \(0.0"),
        ({"gradient_steps": -2}, ValueError, r"gradient_steps must be >= 0, or -1 for as many gradient steps as env steps"),
        ({"gradient_steps": 1.5}, TypeError, r"gradient_steps must be an int"),
        ({"conservative_weight": -1.0}, ValueError, r"conservative_weight must be in \[0.0"),
    ],
)
def test_bad_arguments_name_themselves(kwargs, error, message):
    with pytest.raises(error, match=message):
        QTOpt("MlpPolicy", "Pendulum-v1", **kwargs)


def test_her_buffer_shorter_than_an_episode():
    with pytest.raises(ValueError, match=r"fewer than one episode \(max_episode_steps=50\)"):
        QTOpt("MultiInputPolicy", "PandaReach-v3", buffer_size=40, batch_size=16)


class CorruptAt(gym.Wrapper):
    """Puts a NaN in the observation or the reward at one step."""

    def __init__(self, env: gym.Env, step: int, what: str) -> None:
        super().__init__(env)
        self.step_to_corrupt, self.what, self.count = step, what, 0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.count += 1
        if self.count == self.step_to_corrupt:
            if self.what == "reward":
                reward = float("nan")
            else:
                obs = {**obs, "desired_goal": np.full_like(obs["desired_goal"], np.inf)}
        return obs, reward, terminated, truncated, info


@pytest.mark.parametrize(
    ("what", "message"),
    [
        ("reward", r"non-finite value nan in reward at index \(0,\) at timestep 7"),
        ("obs", r"non-finite value inf in next observation\['desired_goal'\] at index \(0, 0\) at timestep 7"),
    ],
)
def test_non_finite_data_is_refused_before_learning_starts(what, message):
    model = QTOpt("MultiInputPolicy", CorruptAt(PointGoalEnv(), 7, what), learning_starts=1000, policy_kwargs=TINY)
    with pytest.raises(ValueError, match=message):
        model.learn(50)
    assert model.replay_buffer.pos == 6  # nothing corrupt was stored


def test_predict_refuses_non_finite_observations():
    model = QTOpt("MlpPolicy", "Pendulum-v1", policy_kwargs=TINY)
    with pytest.raises(ValueError, match=r"non-finite value nan in observation at index \(1,\) given to predict"):
        model.predict(np.array([0.0, np.nan, 0.0], dtype=np.float32))


def test_buffer_memory_is_stated_and_oversize_warns(capsys, monkeypatch):
    QTOpt("MlpPolicy", "Pendulum-v1", buffer_size=10_000, verbose=1, policy_kwargs=TINY)
    assert "replay buffer ReplayBuffer: 10000 x 1 transitions, estimated 0.00 GiB when full" in capsys.readouterr().out

    class TinyMemory:
        available = 1024

    monkeypatch.setattr("psutil.virtual_memory", lambda: TinyMemory())
    with pytest.warns(UserWarning, match=r"will not fit in memory once full; lower buffer_size"):
        QTOpt("MlpPolicy", "Pendulum-v1", buffer_size=10_000, policy_kwargs=TINY)


def test_two_envs_share_one_buffer_with_her():
    venv = make_vec_env(PointGoalEnv, n_envs=2, seed=0)
    model = QTOpt("MultiInputPolicy", venv, learning_starts=50, batch_size=16, policy_kwargs=TINY, seed=0)
    model.learn(100)
    assert model.replay_buffer.n_envs == 2 and model.replay_buffer.pos == 50


@pytest.mark.parametrize(
    ("env_id", "kwargs", "message"),
    [
        ("CartPole-v1", {}, "Box action space"),
        ("Pendulum-v1", {"cem_elites": 65}, "cem_elites"),
        ("Pendulum-v1", {"cem_elites": 0}, "cem_elites"),
        ("Pendulum-v1", {"cem_iterations": 0}, "cem_iterations"),
        ("Pendulum-v1", {"cem_samples": 0}, "cem_samples"),
        ("Pendulum-v1", {"n_critics": 0}, "n_critics"),
        ("Pendulum-v1", {"loss": "l1"}, "loss"),
        ("Pendulum-v1", {"exploration_epsilon": 1.5}, "exploration_epsilon"),
        ("Pendulum-v1", {"lagged_target_interval": 0}, "lagged_target_interval"),
        ("Pendulum-v1", {"target_bounds": (0.0, -1.0)}, "target_bounds"),
    ],
)
def test_bad_input_raises_clear_error(env_id, kwargs, message):
    with pytest.raises(ValueError, match=message):
        QTOpt("MlpPolicy", env_id, **kwargs)


def test_multidiscrete_action_space_rejected():
    class MultiDiscreteEnv(gym.Env):
        observation_space = spaces.Box(-1, 1, (2,))
        action_space = spaces.MultiDiscrete([3, 2])

    with pytest.raises(ValueError, match="Box action space"):
        QTOpt("MlpPolicy", MultiDiscreteEnv())


def test_dict_observation_needs_multi_input_policy(reach_env):
    with pytest.raises(ValueError, match="MultiInputPolicy"):
        QTOpt("MlpPolicy", reach_env)


def test_non_finite_loss_stops_training():
    model = QTOpt("MlpPolicy", "Pendulum-v1", learning_starts=1000, batch_size=8, policy_kwargs=TINY_NET)
    model.learn(30)
    # Data that bypassed the checks at add time (e.g. a buffer edited by hand) still stops training clearly.
    model.replay_buffer.rewards[:] = np.nan
    with pytest.raises(RuntimeError, match=r"non-finite critic loss .* at gradient step 1"):
        model.train(gradient_steps=1, batch_size=8)
