"""Hybrid action spaces (continuous + discrete parts): the flat layout, the CEM, QTOpt, buffers, save/load."""

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import TINY_NET
from envs import PointGoalEnv
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer, NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer

from sb3_qtopt import QTOpt
from sb3_qtopt.buffers import EnergyDynamicBuffer, HerHggReplayBuffer
from sb3_qtopt.hybrid import HybridActionLayout
from sb3_qtopt.qtopt.cem import CEMConfig, cem_maximize
from sb3_qtopt.qtopt.policies import QTOptPolicy

ALL_PARTS = spaces.Dict(
    arm=spaces.Box(-2.0, 1.0, (3,), np.float32),
    gripper=spaces.Discrete(2),
    mode=spaces.MultiDiscrete([3, 2], start=[1, 0]),
    buttons=spaces.MultiBinary(2),
    wrist=spaces.Box(0.0, 5.0, (2, 2), np.float32),
)


def assert_same_action(first: Any, second: Any) -> None:
    keys = first.keys() if isinstance(first, dict) else range(len(first))
    assert type(first) is type(second) and list(keys) == list(second.keys() if isinstance(second, dict) else keys)
    for key in keys:
        np.testing.assert_allclose(np.asarray(first[key], np.float64), np.asarray(second[key], np.float64), atol=1e-5)


class ToyHybridEnv(gym.Env):
    """
    One-step task: observe ``g`` in ``[-1, 1]``; the reward is ``1 - |arm - g|`` when ``gripper`` is 1 for ``g > 0`` and 0
    for ``g <= 0``, else ``-1``. The optimum needs the right discrete choice and the right continuous value.
    """

    observation_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = spaces.Dict(arm=spaces.Box(-1.0, 1.0, (1,), np.float32), gripper=spaces.Discrete(2))

    def __init__(self) -> None:
        self.g = np.zeros(1, np.float32)
        self.received: list[Any] = []

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.g = self.np_random.uniform(-1.0, 1.0, (1,)).astype(np.float32)
        return self.g.copy(), {}

    def step(self, action: dict[str, Any]) -> tuple[np.ndarray, float, bool, bool, dict]:
        assert self.action_space.contains(action), action
        self.received.append(action)
        right = int(action["gripper"]) == int(self.g[0] > 0)
        reward = 1.0 - abs(float(action["arm"][0]) - float(self.g[0])) if right else -1.0
        return self.g.copy(), reward, True, False, {}


class HybridPointEnv(PointGoalEnv):
    """PointGoalEnv (goal-conditioned, HER) whose action has a continuous move and every kind of discrete part."""

    def __init__(self) -> None:
        super().__init__(episode_length=5)
        self.action_space = spaces.Dict(
            move=spaces.Box(-1.0, 1.0, (2,), np.float32),
            gripper=spaces.Discrete(3, start=-1),
            mode=spaces.MultiDiscrete([3, 2]),
            bits=spaces.MultiBinary(2),
        )
        self.received: list[Any] = []

    def step(self, action: dict[str, Any]) -> tuple[dict, float, bool, bool, dict]:
        assert self.action_space.contains(action), action
        self.received.append(action)
        return super().step(action["move"])


class DictObsHybridEnv(HybridPointEnv):
    """Dict observations without goal keys (SB3's DictReplayBuffer)."""

    def __init__(self) -> None:
        super().__init__()
        box = spaces.Box(-2.0, 2.0, (2,), np.float32)
        self.observation_space = spaces.Dict({"position": box, "target": box})

    def _get_obs(self) -> dict[str, np.ndarray]:
        return {"position": self.position.copy(), "target": np.asarray(self.goal, np.float32).copy()}

    def step(self, action: dict[str, Any]) -> tuple[dict, float, bool, bool, dict]:
        self.received.append(action)
        move = np.asarray(action["move"], np.float32)
        self.position = np.clip(self.position + 0.2 * move, -2.0, 2.0).astype(np.float32)
        self.t += 1
        return self._get_obs(), -1.0, False, self.t >= self.episode_length, {}


# The flat layout


def test_layout_round_trip_single_batched_and_per_env():
    layout = HybridActionLayout(ALL_PARTS)
    # continuous parts first (3 + 4 columns), then the blocks: gripper (2), mode (3 + 2), one two-way block per bit
    assert (layout.continuous_dim, layout.flat_dim) == (7, 7 + 2 + 5 + 4)
    assert layout.block_sizes == (2, 3, 2, 2, 2)
    assert [block.part for block in layout.blocks] == ["gripper", "mode[0]", "mode[1]", "buttons[0]", "buttons[1]"]
    ALL_PARTS.seed(0)
    batch = [ALL_PARTS.sample() for _ in range(20)]
    for action in batch:
        flat = layout.to_flat(action)
        assert flat.shape == (layout.flat_dim,) and layout.flat_space.contains(flat)
        for block in layout.blocks:
            assert flat[block.start : block.start + block.size].sum() == 1.0
        back = layout.from_flat(flat)
        assert ALL_PARTS.contains(back)
        assert_same_action(action, back)
    flat = layout.to_flat(batch)  # one action per env
    assert flat.shape == (20, layout.flat_dim)
    np.testing.assert_array_equal(flat, layout.to_flat(np.array(batch)))  # SB3's np.array of dicts
    batched_parts = {key: np.stack([action[key] for action in batch]) for key in ALL_PARTS.spaces}
    np.testing.assert_array_equal(flat, layout.to_flat(batched_parts))  # gymnasium's batched dict
    for action, back in zip(batch, layout.from_flat(flat), strict=True):
        assert_same_action(action, back)
    random = layout.from_flat(layout.sample_flat(200, np.random.default_rng(0)))
    assert all(ALL_PARTS.contains(action) for action in random)
    assert {int(action["gripper"]) for action in random} == {0, 1}


def test_tuple_space_gives_tuples():
    space = spaces.Tuple((spaces.Box(-1.0, 1.0, (2,), np.float32), spaces.Discrete(3, start=-1)))
    layout = HybridActionLayout(space)
    action = (np.array([0.25, -0.5], np.float32), np.int64(1))
    np.testing.assert_allclose(layout.to_flat(action), [0.25, -0.5, 0.0, 0.0, 1.0])
    back = layout.from_flat(layout.to_flat(action))
    assert isinstance(back, tuple) and space.contains(back)
    assert_same_action(action, back)
    assert len(layout.from_flat(layout.to_flat([action, action]))) == 2


def test_invalid_actions_are_refused():
    layout = HybridActionLayout(ToyHybridEnv.action_space)
    with pytest.raises(ValueError, match=r"'gripper'.*outside"):
        layout.to_flat({"arm": np.zeros(1), "gripper": 2})
    with pytest.raises(ValueError, match="no part 'gripper'"):
        layout.to_flat({"arm": np.zeros(1)})
    with pytest.raises(ValueError, match="'arm' has shape"):
        layout.to_flat({"arm": np.zeros(2), "gripper": 0})


@pytest.mark.parametrize(
    ("space", "message"),
    [
        (spaces.Dict(arm=spaces.Box(-1, 1, (3,)), grip=spaces.Dict(open=spaces.Discrete(2))), "part 'grip'.*nested Dict"),
        (spaces.Dict(arm=spaces.Box(-np.inf, np.inf, (3,)), gripper=spaces.Discrete(2)), "part 'arm'.*unbounded.*finite"),
        (spaces.Dict(arm=spaces.Box(-1, 1, (3,)), name=spaces.Text(5)), "part 'name': Text is not supported"),
        (spaces.Tuple((spaces.Discrete(2), spaces.Tuple((spaces.Discrete(2),)))), r"part \[1\].*nested Tuple"),
        (spaces.Dict(), "no part"),
    ],
)
def test_bad_spaces_are_refused_naming_the_part(space, message):
    with pytest.raises(ValueError, match=message):
        HybridActionLayout(space)

    class BadEnv(gym.Env):
        observation_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        action_space = space

    with pytest.raises(ValueError, match=message):
        QTOpt("MlpPolicy", BadEnv())


# The CEM


def hill_and_peak(actions: th.Tensor) -> th.Tensor:
    """
    A Q-function of the flat action ``[arm, gripper0, gripper1]`` that is linear in the one-hot columns, as a critic's
    first layer is: a broad hill (0.6 at arm=-0.5) with gripper 0, a narrow peak (1.0 at arm=0.8) with gripper 1.
    """
    arm, h0, h1 = actions[..., 0], actions[..., 1], actions[..., 2]
    return h0 * (0.6 - (arm + 0.5) ** 2) + h1 * (1.0 - 10.0 * (arm - 0.8) ** 2)


def test_hybrid_cem_finds_the_discrete_and_continuous_optimum_a_relaxation_does_not():
    layout = HybridActionLayout(ToyHybridEnv.action_space)
    config = CEMConfig(64, 6, 3)
    th.manual_seed(0)
    best, value = cem_maximize(hill_and_peak, 4, layout.flat_dim, config, discrete_sizes=layout.block_sizes)
    for action in layout.from_flat(best.numpy()):
        assert int(action["gripper"]) == 1 and abs(float(action["arm"][0]) - 0.8) < 0.05
    assert (value > 0.97).all()
    # The relaxation: the Box CEM over the same columns, the one-hot ones searched as continuous, then decoded by argmax.
    # Off the one-hot points the linear critic is extrapolated, and its maximiser decodes to a poor action.
    th.manual_seed(0)
    relaxed, _ = cem_maximize(hill_and_peak, 4, layout.flat_dim, config)
    decoded = th.as_tensor(layout.to_flat(layout.from_flat(relaxed.numpy())))
    assert (hill_and_peak(decoded) < 0.6).all()


def test_categorical_refit_keeps_a_floor_probability():
    seen = []

    def prefers_gripper_zero(actions: th.Tensor) -> th.Tensor:
        seen.append(actions.clone())
        return actions[..., 1] - 0.01 * actions[..., 0].abs()

    for uniform_mix, expect_ones in ((0.1, True), (0.0, False)):
        seen.clear()
        th.manual_seed(0)
        cem_maximize(prefers_gripper_zero, 2, 3, CEMConfig(256, 10, 2, uniform_mix=uniform_mix), discrete_sizes=(2,))
        first, second = seen
        assert 0.3 < first[..., 2].mean() < 0.7  # uniform at first
        # all elites chose gripper 0: a floor of uniform_mix / 2 keeps gripper 1 alive (about 13 of 256 samples)
        assert (second[..., 2].sum(dim=1) > 0).all() == expect_ones
        assert (second[..., 1:].sum(dim=-1) == 1).all()


# QTOpt with hybrid actions


def toy_model(env: Any = None, **kwargs: Any) -> QTOpt:
    settings = dict(
        learning_starts=100, batch_size=64, buffer_size=10_000, gamma=0.0, learning_rate=3e-3, cem_samples=32, seed=0
    )
    return QTOpt("MlpPolicy", env or ToyHybridEnv(), **{"policy_kwargs": TINY_NET, **settings, **kwargs})


def greedy_return(model: QTOpt, n: int = 100) -> float:
    env, rewards = ToyHybridEnv(), []
    for seed in range(n):
        obs, _ = env.reset(seed=seed)
        action, _ = model.predict(obs, deterministic=True)
        rewards.append(env.step(action)[1])
    return float(np.mean(rewards))


def test_qtopt_learns_the_toy_task_and_save_load_predicts_the_same_dicts(tmp_path):
    model = toy_model()
    model.learn(1000)
    # random actions score about -0.25; the right gripper with the arm near g scores close to 1
    assert greedy_return(model) > 0.8
    observations = [ToyHybridEnv().reset(seed=seed)[0] for seed in range(8)]
    before = [model.predict(obs, deterministic=True)[0] for obs in observations]
    assert all(isinstance(action, dict) and ToyHybridEnv.action_space.contains(action) for action in before)
    model.save(tmp_path / "hybrid")
    for env in (None, ToyHybridEnv()):
        loaded = QTOpt.load(tmp_path / "hybrid", env=env)
        assert loaded.action_space == ToyHybridEnv.action_space
        assert loaded.replay_buffer is None or loaded.replay_buffer.action_space == model.policy.critic_action_space
        for obs, action in zip(observations, before, strict=True):
            assert_same_action(action, loaded.predict(obs, deterministic=True)[0])
    loaded.learn(50, reset_num_timesteps=False)  # and it trains on
    model.policy.save(tmp_path / "policy.pth")  # the policy alone keeps the space too
    policy = QTOptPolicy.load(tmp_path / "policy.pth")
    for obs, action in zip(observations, before, strict=True):
        assert_same_action(action, policy.predict(obs, deterministic=True)[0])


@pytest.mark.parametrize("n_envs", [1, 3])
def test_shapes_with_vec_envs(n_envs):
    venv = make_vec_env(ToyHybridEnv, n_envs=n_envs, seed=0)
    model = toy_model(venv, learning_starts=30, batch_size=16)
    model.learn(60)
    layout = model.action_layout
    assert model.replay_buffer.actions.shape[1:] == (n_envs, layout.flat_dim)
    obs = venv.reset()
    for deterministic in (True, False):
        actions, _ = model.predict(obs, deterministic=deterministic)
        assert isinstance(actions, list) and len(actions) == n_envs
        assert all(ToyHybridEnv.action_space.contains(action) for action in actions)
    single, _ = model.predict(obs[0], deterministic=True)
    assert isinstance(single, dict) and ToyHybridEnv.action_space.contains(single)
    assert_same_action(single, model.predict(obs, deterministic=True)[0][0])
    mean_reward, _ = evaluate_policy(model, venv, n_eval_episodes=2 * n_envs)  # SB3's own loop steps the VecEnv
    assert -1.0 <= mean_reward <= 1.0


def test_exploration_samples_valid_random_actions():
    model = toy_model(exploration_epsilon=1.0)
    obs = np.zeros((200, 1), np.float32)
    greedy = model.predict(obs, deterministic=True)[0]
    explored = model.predict(obs, deterministic=False)[0]
    assert len({int(action["gripper"]) for action in greedy}) == 1  # one state, one greedy action
    assert {int(action["gripper"]) for action in explored} == {0, 1}
    assert all(ToyHybridEnv.action_space.contains(action) for action in explored)
    assert np.std([float(action["arm"][0]) for action in explored]) > 0.4  # uniform in [-1, 1]: 0.58


def test_hybrid_conservative_penalty_and_action_penalty_train():
    model = toy_model(conservative_weight=1.0, learning_starts=50, policy_kwargs={**TINY_NET, "action_penalty": 0.5})
    model.learn(120)
    assert ToyHybridEnv.action_space.contains(model.predict(np.zeros(1, np.float32), deterministic=True)[0])


@pytest.mark.parametrize(
    "space",
    [
        spaces.Dict(choice=spaces.Discrete(3)),  # discrete parts only: no Gaussian
        spaces.Dict(arm=spaces.Box(-1.0, 1.0, (2,), np.float32)),  # continuous parts only: the Box CEM
        spaces.Tuple((spaces.MultiBinary(3), spaces.MultiDiscrete([2, 4]))),
    ],
)
def test_every_kind_of_hybrid_space_trains_and_predicts(space):
    class Env(gym.Env):
        observation_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        action_space = space

        def reset(self, *, seed=None, options=None):
            return np.zeros(2, np.float32), {}

        def step(self, action):
            assert self.action_space.contains(action), action
            return np.zeros(2, np.float32), 0.0, True, False, {}

    model = toy_model(Env(), learning_starts=10, batch_size=8, conservative_weight=0.5)
    model.learn(30)
    assert space.contains(model.predict(np.zeros(2, np.float32), deterministic=True)[0])


def test_action_noise_keeps_actions_valid_and_must_fit_the_continuous_columns():
    noise = NormalActionNoise(np.zeros(1), np.full(1, 0.3))
    model = toy_model(action_noise=noise, learning_starts=20, gradient_steps=0)
    model.learn(40)
    layout, stored = model.action_layout, model.replay_buffer.actions[:40, 0]
    assert all(ToyHybridEnv.action_space.contains(action) for action in layout.from_flat(stored))
    assert set(stored[:, 1:].sum(axis=1)) == {1.0}  # one-hot gripper blocks, untouched
    with pytest.raises(ValueError, match="1 continuous dimensions"):
        toy_model(action_noise=NormalActionNoise(np.zeros(2), np.ones(2)), learning_starts=5).learn(10)


BUFFER_CASES = {
    "ReplayBuffer": (ToyHybridEnv, "MlpPolicy", {}, ReplayBuffer),
    "NStepReplayBuffer": (ToyHybridEnv, "MlpPolicy", {"n_steps": 2}, NStepReplayBuffer),
    "DictReplayBuffer": (DictObsHybridEnv, "MultiInputPolicy", {}, DictReplayBuffer),
    "HerReplayBuffer": (HybridPointEnv, "MultiInputPolicy", {"replay_buffer_class": HerReplayBuffer}, HerReplayBuffer),
    "HerHggReplayBuffer": (HybridPointEnv, "MultiInputPolicy", {}, HerHggReplayBuffer),
    "HerHggReplayBuffer n-step": (HybridPointEnv, "MultiInputPolicy", {"n_steps": 2}, HerHggReplayBuffer),
    "EnergyDynamicBuffer": (
        HybridPointEnv,
        "MultiInputPolicy",
        {"replay_buffer_class": EnergyDynamicBuffer},
        EnergyDynamicBuffer,
    ),
}


@pytest.mark.parametrize("case", list(BUFFER_CASES))
def test_buffers_store_the_flat_action_and_give_it_back(case):
    env_class, policy, kwargs, buffer_class = BUFFER_CASES[case]
    env = env_class()
    # gradient_steps=0: collection only, random actions first, then the CEM's (predict) after learning_starts
    model = QTOpt(
        policy,
        env,
        learning_starts=15,
        gradient_steps=0,
        batch_size=8,
        buffer_size=1000,
        policy_kwargs=TINY_NET,
        seed=0,
        **kwargs,
    )
    model.learn(40)
    buffer = model.replay_buffer
    assert type(buffer) is buffer_class
    layout = model.action_layout
    assert buffer.action_space == layout.flat_space
    stored = np.asarray(buffer.actions[:40, 0])
    assert len(env.received) == 40
    for flat, action in zip(stored, env.received, strict=True):
        assert_same_action(action, layout.from_flat(flat))  # what the env got is what the buffer holds
    samples = buffer.sample(32, env=None).actions.numpy()  # HER relabels goals, never actions
    assert all(any(np.array_equal(row, flat) for flat in stored) for row in samples)
    assert all(env.action_space.contains(action) for action in layout.from_flat(samples))


@pytest.mark.slow
def test_distributed_run_with_hybrid_actions_saves_and_loads(tmp_path):
    pytest.importorskip("ray")
    import panda_gym  # noqa: F401

    from sb3_qtopt import distributed
    from sb3_qtopt.hybrid import DiscreteGripperWrapper

    # PandaReach has a blocked gripper: the wrapper gives Dict(arm=Box(3), terminate=Discrete(2)), rebuilt by collectors
    wrapper = lambda env: DiscreteGripperWrapper(env, terminate_action=True)  # noqa: E731
    venv = make_vec_env("PandaReach-v3", wrapper_class=wrapper, seed=0)
    model = QTOpt(
        "MultiInputPolicy", venv, policy_kwargs=TINY_NET, batch_size=32, buffer_size=2000, learning_starts=50, seed=0
    )
    distributed.learn(model, 100, n_collectors=1, n_bellman_updaters=0)
    assert model.num_timesteps >= 100 and model.replay_buffer.size() == model.num_timesteps
    stored = model.replay_buffer.actions[: model.replay_buffer.size(), 0]
    assert all(venv.action_space.contains(action) for action in model.action_layout.from_flat(stored))
    obs = venv.reset()
    actions, _ = model.predict(obs, deterministic=True)
    assert isinstance(actions, list) and venv.action_space.contains(actions[0])
    model.save(tmp_path / "model")
    loaded = QTOpt.load(tmp_path / "model", env=venv)
    assert_same_action(actions[0], loaded.predict(obs, deterministic=True)[0][0])
