"""QT-Opt core: CEM, TD targets, learning, conservative penalty, offline pre-training, image inputs."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import TINY_NET
from gymnasium import spaces
from stable_baselines3.common.logger import KVWriter, Logger
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.her import HerReplayBuffer

from sb3_qtopt import QTOpt
from sb3_qtopt.common.evaluation import success_rate
from sb3_qtopt.qtopt.cem import CEMConfig, cem_maximize, q_values_of_action_samples


def test_cem_finds_maximum_of_concave_function_batched():
    # One optimum per state, the last one outside the box: CEM must return its projection.
    optima = th.tensor([[0.3, -0.5, 0.1], [-0.8, 0.6, 0.0], [0.0, 0.0, 0.9], [1.7, -2.0, 0.5]])
    calls = []

    def score(actions: th.Tensor) -> th.Tensor:
        calls.append(actions.shape)
        return -((actions - optima[:, None, :]) ** 2).sum(-1)

    th.manual_seed(0)
    best, value = cem_maximize(score, batch_size=4, action_dim=3, config=CEMConfig(128, 10, 10))
    expected = optima.clamp(-1, 1)
    assert th.allclose(best, expected, atol=0.05)
    assert best.abs().max() <= 1.0
    assert th.allclose(value, score(best[:, None, :]).squeeze(1))
    # One scoring call per iteration, covering all states and samples at once.
    assert calls[:10] == [th.Size([4, 128, 3])] * 10


def test_cem_fixed_noise_is_deterministic():
    score = lambda a: -(a**2).sum(-1)  # noqa: E731
    noise = th.randn(2, 16, 2)
    first = cem_maximize(score, 3, 2, CEMConfig(16, 4, 2), noise=noise)[0]
    second = cem_maximize(score, 3, 2, CEMConfig(16, 4, 2), noise=noise)[0]
    assert th.equal(first, second)


def test_split_first_layer_equals_concatenated_input():
    net = th.nn.Sequential(th.nn.Linear(5 + 2, 8), th.nn.ReLU(), th.nn.Linear(8, 1))
    features, actions = th.randn(3, 5), th.rand(3, 4, 2) * 2 - 1
    expected = net(th.cat([features[:, None].expand(3, 4, 5), actions], dim=-1)).squeeze(-1)
    assert th.allclose(q_values_of_action_samples(net, features, actions), expected, atol=1e-6)


def _set_linear_head(head: th.nn.Sequential, state_weights, action_weight: float, bias: float) -> None:
    with th.no_grad():
        head[0].weight.copy_(th.tensor([[*state_weights, action_weight]], dtype=th.float32))
        head[0].bias.fill_(bias)


def test_td_target_matches_hand_computation():
    model = QTOpt("MlpPolicy", "Pendulum-v1", gamma=0.9, policy_kwargs=dict(net_arch=[]), seed=0)
    # Linear heads Q(s, a) = w.s + u*a + b: the greedy action in [-1, 1] is a = sign(u) = +1.
    heads = {
        ("critic_target", 0): ([1.0, 0.0, 0.0], 2.0, 0.5),
        ("critic_target", 1): ([0.0, 1.0, 0.0], 1.0, -0.2),
        ("critic_lagged", 0): ([0.5, 0.5, 0.0], 3.0, 0.0),
        ("critic_lagged", 1): ([0.0, 0.0, 1.0], 0.5, 1.0),
    }
    for (name, index), params in heads.items():
        _set_linear_head(getattr(model.policy, name).q_networks[index], *params)
    next_obs = th.tensor([[1.0, 2.0, 0.0], [-1.0, 0.5, 3.0]])
    rewards = th.tensor([[-1.0], [0.5]])
    dones = th.tensor([[0.0], [1.0]])
    batch = ReplayBufferSamples(th.zeros(2, 3), th.zeros(2, 1), next_obs, dones, rewards)

    target = model.td_target(batch)

    state = next_obs[0].numpy()
    value = {key: np.dot(w, state) + u * 1.0 + b for key, (w, u, b) in heads.items()}
    polyak = (value[("critic_target", 0)] + value[("critic_target", 1)]) / 2
    lagged = (value[("critic_lagged", 0)] + value[("critic_lagged", 1)]) / 2
    expected_first = -1.0 + 0.9 * min(polyak, lagged)
    assert target[0, 0].item() == pytest.approx(expected_first, abs=1e-4)
    # Terminal transition: no bootstrap.
    assert target[1, 0].item() == pytest.approx(0.5)

    model.target_bounds = (-1.0, 0.0)
    clipped = model.td_target(batch)
    assert clipped[0, 0].item() == pytest.approx(float(np.clip(expected_first, -1.0, 0.0)), abs=1e-4)
    assert clipped[1, 0].item() == 0.0


class CaptureWriter(KVWriter):
    def __init__(self) -> None:
        self.keys: set[str] = set()

    def write(self, key_values, key_excluded, step: int = 0) -> None:
        self.keys.update(key_values)


@pytest.mark.slow
def test_defaults_learn_panda_reach():
    env = gym.make("PandaReach-v3")
    model = QTOpt("MultiInputPolicy", env, seed=0)
    assert isinstance(model.replay_buffer, HerReplayBuffer)
    # The goal-env defaults normalise the critics' inputs, so this run is also the learning test of the normalisation
    assert model.policy.normalize_observations and model.policy.action_heads == "mean"
    writer = CaptureWriter()
    model.set_logger(Logger(folder=None, output_formats=[writer]))
    model.learn(2000, log_interval=10)
    # Training is not bit-repeatable across machines (panda-gym draws unseeded goals from OS entropy, and
    # float results differ between CPUs), so the bound leaves room for a run's spread: 9 local runs scored
    # 0.98-1.0 on 50 test episodes and an untrained policy 0.02-0.10. CI once drew 0.85 on 20 episodes.
    assert success_rate(model, "PandaReach-v3", n_episodes=50, seed=1000) >= 0.8
    assert {"train/critic_loss", "train/q_mean", "train/target_q_mean", "train/n_updates", "rollout/success_rate"} <= (
        writer.keys
    )


def _fill_constant_action_buffer(model: QTOpt, n: int = 300) -> None:
    rng = np.random.default_rng(0)
    for _ in range(n):
        obs = rng.uniform(-1, 1, size=(1, 3)).astype(np.float32)
        next_obs = rng.uniform(-1, 1, size=(1, 3)).astype(np.float32)
        model.replay_buffer.add(obs, next_obs, np.zeros((1, 1)), np.array([-1.0]), np.array([False]), [{}])


def _unseen_minus_seen_q(model: QTOpt) -> float:
    obs = th.rand(64, 3) * 2 - 1
    with th.no_grad():
        seen = model.critic(obs, th.zeros(64, 1))[0].mean()
        unseen = model.critic(obs, th.ones(64, 1))[0].mean()
    return float(unseen - seen)


def test_conservative_penalty_lowers_q_of_actions_absent_from_data():
    gaps = {}
    for weight in (0.0, 1.0):
        model = QTOpt("MlpPolicy", "Pendulum-v1", conservative_weight=weight, policy_kwargs=TINY_NET, seed=0)
        model.set_logger(Logger(folder=None, output_formats=[CaptureWriter()]))
        _fill_constant_action_buffer(model)
        model.train(gradient_steps=300, batch_size=64)
        gaps[weight] = _unseen_minus_seen_q(model)
    # The data only ever used a = 0: the penalty must push Q(s, a=+max) well below Q(s, 0).
    assert gaps[1.0] < gaps[0.0] - 0.5
    assert gaps[1.0] < 0


def test_conservative_penalty_is_bounded_and_fades_once_data_action_is_best():
    model = QTOpt("MlpPolicy", "Pendulum-v1", conservative_weight=1.0, policy_kwargs=TINY_NET, seed=0)
    model.set_logger(Logger(folder=None, output_formats=[CaptureWriter()]))
    _fill_constant_action_buffer(model)
    batch = model.replay_buffer.sample(64)
    data_q = model.critic(batch.observations, batch.actions)
    # The data action is one of the candidates, so logsumexp >= Q(data) for every head.
    assert model._conservative_penalty(batch.observations, data_q).item() >= 0
    # With every other candidate far below the data action, the penalty vanishes.
    lowered = tuple(q + 1e3 for q in data_q)
    assert model._conservative_penalty(batch.observations, lowered).item() == pytest.approx(0.0, abs=1e-4)


def test_offline_pretrain_runs_once_after_prefill(reach_env):
    from sb3_qtopt import OfflinePretrainCallback, PDExpertCallback

    model = QTOpt("MultiInputPolicy", reach_env, learning_starts=10_000, policy_kwargs=TINY_NET, batch_size=32)
    pretrain = OfflinePretrainCallback(gradient_steps=40, chunk=15)
    model.learn(20, callback=[PDExpertCallback(n_offline_steps=200, seed=0), pretrain])
    assert model._n_updates == 40
    model.learn(20, callback=[pretrain], reset_num_timesteps=False)
    assert model._n_updates == 40


def test_offline_pretrain_needs_data(reach_env):
    from sb3_qtopt import OfflinePretrainCallback

    model = QTOpt("MultiInputPolicy", reach_env, policy_kwargs=TINY_NET)
    with pytest.raises(RuntimeError, match="replay buffer is empty"):
        model.learn(5, callback=OfflinePretrainCallback(10))
    with pytest.raises(ValueError, match="gradient_steps"):
        OfflinePretrainCallback(-1)


class TinyImageEnv(gym.Env):
    observation_space = spaces.Box(0, 255, (36, 36, 3), dtype=np.uint8)
    action_space = spaces.Box(-1, 1, (2,), dtype=np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.steps = 0
        return self.observation_space.sample(), {}

    def step(self, action):
        self.steps += 1
        return self.observation_space.sample(), -float(np.abs(action).sum()), False, self.steps >= 10, {}


def test_cnn_policy_trains_on_images():
    model = QTOpt("CnnPolicy", TinyImageEnv(), buffer_size=500, learning_starts=20, batch_size=8, seed=0)
    model.learn(40)
    assert model._n_updates == 20
    assert type(model.critic.features_extractor).__name__ == "NatureCNN"
