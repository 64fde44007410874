"""Tests of sb3_qtopt.buffers: energies, dynamic buffer, episode hook, persistence, SB3 use."""

import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.save_util import load_from_pkl, save_to_pkl
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_qtopt.buffers import EnergyDynamicBuffer, HerHggReplayBuffer, HGGGoalWrapper, trajectory_energy

PANDA_REACH = "panda_gym:PandaReach-v3"


@pytest.fixture(autouse=True)
def _seed_numpy():
    # The buffers draw from numpy's global generator, as SB3's do.
    np.random.seed(0)


class PointGoalEnv(gym.Env):
    """Tiny goal env: a 3-D point moved by the action; sparse reward, success ends the episode."""

    def __init__(self, max_steps: int = 10) -> None:
        box = spaces.Box(-10.0, 10.0, (3,), np.float32)
        self.observation_space = spaces.Dict(
            observation=spaces.Box(-1e6, 1e6, (4,), np.float32), achieved_goal=box, desired_goal=box
        )
        self.action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
        self.max_steps = max_steps
        self.pos = np.zeros(3)
        self.goal = np.ones(3)
        self.steps = 0

    def _get_obs(self) -> dict[str, np.ndarray]:
        return {
            "observation": np.concatenate([self.pos, [self.steps]]).astype(np.float32),
            "achieved_goal": self.pos.astype(np.float32),
            "desired_goal": self.goal.astype(np.float32),
        }

    def _is_success(self, achieved_goal: np.ndarray, desired_goal: np.ndarray) -> bool:
        return bool(np.linalg.norm(achieved_goal - desired_goal) < 0.05)

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        return -(np.linalg.norm(achieved_goal - desired_goal, axis=-1) > 0.05).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        self.pos = self.np_random.uniform(-0.1, 0.1, 3)
        self.goal = self.np_random.uniform(-0.5, 0.5, 3)
        self.steps = 0
        return self._get_obs(), {}

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict]:
        self.pos = self.pos + 0.1 * np.asarray(action)
        self.steps += 1
        obs = self._get_obs()
        success = self._is_success(obs["achieved_goal"], self.goal)
        return obs, -float(not success), success, self.steps >= self.max_steps, {"is_success": success}


class NoRewardEnv(PointGoalEnv):
    compute_reward = None  # type: ignore[assignment]

    def __getattribute__(self, name: str) -> Any:
        if name == "compute_reward":
            raise AttributeError(name)
        return super().__getattribute__(name)


class DistanceValue:
    """Stands in for a critic: V(s, g) = -||g - ag(s)||; records the batch size of each call."""

    def __init__(self) -> None:
        self.batch_sizes: list[int] = []

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        self.batch_sizes.append(len(obs["desired_goal"]))
        return -np.linalg.norm(obs["desired_goal"] - obs["achieved_goal"], axis=1)


def point_vec_env(n_envs: int = 1, wrap: bool = False) -> DummyVecEnv:
    return DummyVecEnv([(lambda: HGGGoalWrapper(PointGoalEnv())) if wrap else PointGoalEnv for _ in range(n_envs)])


def make_buffer(cls: type = EnergyDynamicBuffer, n_envs: int = 1, wrap: bool = False, **kwargs: Any) -> Any:
    env = point_vec_env(n_envs, wrap=wrap)
    return cls(1000, env.observation_space, env.action_space, env, n_envs=n_envs, **kwargs)


def add_episode(buffer: Any, achieved: np.ndarray, traj_id: float, offline: bool = False) -> None:
    """Add one hand-built episode (n_envs=1); ``observation = [traj_id, offline, t, 0]``."""
    buffer.offline_mode(offline)
    achieved = np.asarray(achieved, dtype=np.float32)
    goal = np.full((1, 3), 5.0, dtype=np.float32)

    def obs(step: int) -> dict[str, np.ndarray]:
        return {
            "observation": np.array([[traj_id, offline, step, 0.0]], dtype=np.float32),
            "achieved_goal": achieved[step][None],
            "desired_goal": goal,
        }

    for t in range(len(achieved) - 1):
        done = np.array([t == len(achieved) - 2])
        buffer.add(obs(t), obs(t + 1), np.zeros((1, 3)), np.array([-1.0]), done, [{}])
    buffer.offline_mode(False)


def line(n_steps: int, dz: float = 0.0, dx: float = 0.0) -> np.ndarray:
    return np.arange(n_steps + 1)[:, None] * np.array([dx, 0.0, dz])


# --------------------------------------------------------------------------- energy
def test_trajectory_energy_matches_hand_computation():
    achieved = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.1], [0.0, 0.0, 0.1], [0.04, 0.0, 0.05], [0.04, 0.0, -0.2]])
    # E_t = m g max(dz, 0) + m |v|^2 / 2 with v = dpos / 0.04
    e1 = 9.81 * 0.1 + 0.5 * (0.1 / 0.04) ** 2  # 4.106
    e2 = 9.81 * 0.1  # at rest
    e3 = 9.81 * 0.05 + 0.5 * ((0.04 / 0.04) ** 2 + (0.05 / 0.04) ** 2)
    e4 = 0.0 + 0.5 * (0.25 / 0.04) ** 2  # below the start: no potential energy
    gains = np.diff([0.0, e1, e2, e3, e4])
    assert trajectory_energy(achieved, clip_energy=np.inf) == pytest.approx(np.clip(gains, 0, None).sum())
    assert trajectory_energy(achieved, clip_energy=0.5) == pytest.approx(1.5)
    assert trajectory_energy(achieved, clip_energy=1.0) == pytest.approx(1.0 + (e3 - e2) + 1.0)
    kinetic_only = trajectory_energy(achieved, w_potential=0.0, clip_energy=np.inf)
    assert kinetic_only == pytest.approx(0.5 * (0.1 / 0.04) ** 2 + (e3 - 9.81 * 0.05) + (e4 - (e3 - 9.81 * 0.05)))
    batched = trajectory_energy(np.stack([achieved, achieved[::-1]]), clip_energy=0.5)
    assert batched.shape == (2,) and batched[0] == pytest.approx(1.5)

    buffer = make_buffer(clip_energy=0.5)
    add_episode(buffer, achieved, traj_id=0)
    np.testing.assert_allclose(buffer.trajectory_energies[:4, 0], 1.5, rtol=1e-5)


# --------------------------------------------------------------------------- dynamic buffer
def test_offline_data_retired_oldest_first():
    buffer = make_buffer(energy_sampling_prob=0.0)
    for i in range(4):
        add_episode(buffer, line(5), traj_id=i, offline=True)
    assert buffer.offline_fraction == 1.0 and not buffer.retired.any()
    add_episode(buffer, line(5), traj_id=10)
    np.testing.assert_array_equal(np.flatnonzero(buffer.retired[:, 0]), np.arange(5))
    add_episode(buffer, line(3), traj_id=11)
    np.testing.assert_array_equal(np.flatnonzero(buffer.retired[:, 0]), np.arange(8))
    assert buffer.offline_fraction == pytest.approx(12 / 20)
    ids = buffer.sample(2000).observations["observation"][:, :3].numpy()
    offline_steps = ids[ids[:, 0] < 4]
    assert len(offline_steps) and (offline_steps[:, 0] * 5 + offline_steps[:, 2] >= 8).all()
    for i in range(12, 15):
        add_episode(buffer, line(4), traj_id=i)
    assert buffer.retired[:20, 0].all() and buffer.offline_fraction == 0.0
    assert (buffer.sample(500).observations["observation"][:, 0] >= 10).all()

    slow = make_buffer(offline_decay_steps=40)
    for i in range(4):
        add_episode(slow, line(5), traj_id=i, offline=True)
    add_episode(slow, line(5), traj_id=10)  # 5 * 20 / 40 -> 2 offline transitions replaced
    np.testing.assert_array_equal(np.flatnonzero(slow.retired[:, 0]), [0, 1])

    normal = make_buffer(dynamic=False)
    add_episode(normal, line(5), traj_id=0, offline=True)
    add_episode(normal, line(20), traj_id=1)
    assert not normal.retired.any() and normal.offline_fraction == pytest.approx(5 / 25)


def test_circular_overwrite_counts_as_replacement():
    env = point_vec_env()
    buffer = EnergyDynamicBuffer(30, env.observation_space, env.action_space, env, offline_decay_steps=100)
    for i in range(4):
        add_episode(buffer, line(5), traj_id=i, offline=True)
    add_episode(buffer, line(5), traj_id=10)  # 5 * 20 // 100 = 1 replaced
    add_episode(buffer, line(5), traj_id=11)  # 2 replaced
    np.testing.assert_array_equal(np.flatnonzero(buffer.retired[:, 0]), [0, 1])
    add_episode(buffer, line(5), traj_id=12)  # overwrites rows 0-4: 3 more offline transitions gone, 3 replaced
    assert not buffer.retired.any() and buffer.n_offline_active == 15
    assert buffer.offline_fraction == pytest.approx(15 / 30)


def test_retirement_order_with_two_envs():
    buffer = make_buffer(n_envs=2)
    zeros = {"observation": np.zeros((2, 4)), "achieved_goal": np.zeros((2, 3)), "desired_goal": np.zeros((2, 3))}
    buffer.offline_mode(True)
    for t in range(5):
        buffer.add(zeros, zeros, np.zeros((2, 3)), np.zeros(2), np.array([t == 4, t == 4]), [{}, {}])
    buffer.offline_mode(False)
    for t in range(2):  # episode of env 0 ends after 2 steps: 4 online transitions so far
        buffer.add(zeros, zeros, np.zeros((2, 3)), np.zeros(2), np.array([t == 1, False]), [{}, {}])
    np.testing.assert_array_equal(
        buffer.retired[:5], [[True, True], [True, True], [False, False], [False, False], [False, False]]
    )


def observed_share(buffer: Any, column: int, value: float, n_batches: int = 40, batch_size: int = 256) -> tuple[float, float]:
    shares, reported = [], []
    for _ in range(n_batches):
        obs = buffer.sample(batch_size).observations["observation"][:, column].numpy()
        shares.append(np.mean(obs == value))
        reported.append(buffer.last_batch_offline_share)
    return float(np.mean(shares)), float(np.mean(reported))


def test_batch_offline_share_follows_parameter():
    buffer = make_buffer(offline_sample_ratio=0.3, dynamic=False, energy_sampling_prob=0.0)
    for i in range(4):
        add_episode(buffer, line(5), traj_id=i, offline=True)
    for i in range(4):
        add_episode(buffer, line(5, dz=0.01), traj_id=10 + i)
    share, reported = observed_share(buffer, column=1, value=1.0)
    assert share == pytest.approx(0.3, abs=0.01) and reported == pytest.approx(share)

    buffer.offline_sample_ratio = None  # proportional to what is stored: 20 / 40
    share, _ = observed_share(buffer, column=1, value=1.0)
    assert share == pytest.approx(0.5, abs=0.03)

    only_offline = make_buffer(offline_sample_ratio=0.3)
    add_episode(only_offline, line(5), traj_id=0, offline=True)
    assert observed_share(only_offline, column=1, value=1.0, n_batches=2)[0] == 1.0


@pytest.mark.parametrize("alpha", [0.0, 0.5, 1.0])
@pytest.mark.parametrize("rank", [False, True])
def test_energy_sampling_share(alpha, rank):
    buffer = make_buffer(energy_sampling_prob=alpha, energy_rank=rank, clip_energy=np.inf)
    add_episode(buffer, line(4, dz=0.05), traj_id=0)  # short, high energy
    add_episode(buffer, line(12, dx=0.004), traj_id=1)  # long, low energy
    energy_a, energy_b = buffer.trajectory_energies[0, 0], buffer.trajectory_energies[4, 0]
    assert energy_a > 10 * energy_b > 0
    weight_a, weight_b = (2.0, 1.0) if rank else (energy_a, energy_b)
    expected = alpha * weight_a / (weight_a + weight_b) + (1 - alpha) * 4 / 16
    n = 20000
    share = np.mean(buffer.sample(n).observations["observation"][:, 0].numpy() == 0)
    assert share == pytest.approx(expected, abs=5 * np.sqrt(expected * (1 - expected) / n) + 1e-3)
    assert buffer.last_batch_energy_share == pytest.approx(alpha, abs=0.02)


# --------------------------------------------------------------------------- persistence
def assert_same(left: Any, right: Any, path: str = "") -> None:
    if hasattr(left, "__dict__") and not isinstance(left, type):
        assert_same(vars(left), vars(right), path)
    elif isinstance(left, np.ndarray):
        assert isinstance(right, np.ndarray) and left.dtype == right.dtype, path
        np.testing.assert_array_equal(left, right, err_msg=path)
    elif isinstance(left, dict):
        assert left.keys() == right.keys(), path
        for key in left:
            assert_same(left[key], right[key], f"{path}.{key}")
    else:
        assert left == right, path


def test_save_load_round_trip(tmp_path):
    buffer = make_buffer(wrap=True)
    buffer.add_episode_listener(lambda episode: None)  # listeners are not pickled
    rng = np.random.default_rng(1)
    for i in range(4):
        add_episode(buffer, rng.random((6, 3)), traj_id=i, offline=True)
    buffer.env.reset()
    for i in range(3):
        add_episode(buffer, rng.random((4 + i, 3)), traj_id=10 + i)
        buffer.env.reset()
    assert buffer.retired.any()

    save_to_pkl(tmp_path / "buffer.pkl", buffer)
    loaded = load_from_pkl(tmp_path / "buffer.pkl")
    assert loaded.env is None and loaded._episode_listeners == []
    skipped = ("env", "_episode_listeners", "_cache", "device")
    state = {key: value for key, value in vars(buffer).items() if key not in skipped}
    assert_same(state, {key: value for key, value in vars(loaded).items() if key in state})
    assert set(state) | set(skipped) == set(vars(loaded))
    loaded.set_env(point_vec_env(wrap=True))
    assert loaded.sample(32).observations["observation"].shape == (32, 4)


def test_episode_listener_sees_every_finished_episode():
    buffer = make_buffer(HerHggReplayBuffer)
    seen = []
    buffer.add_episode_listener(seen.append)
    buffer.add_episode_listener(seen.append)  # idempotent
    add_episode(buffer, line(3, dz=0.1), traj_id=1, offline=True)
    add_episode(buffer, line(5, dx=0.1), traj_id=2)
    assert [(len(e.achieved_goals), e.offline, float(e.initial_obs["observation"][0])) for e in seen] == [
        (4, True, 1.0),
        (6, False, 2.0),
    ]
    np.testing.assert_allclose(seen[1].achieved_goals, line(5, dx=0.1), atol=1e-6)
    assert [(len(e.achieved_goals), e.offline) for e in buffer.finished_episodes()] == [(4, True), (6, False)]
    buffer.remove_episode_listener(seen.append)
    add_episode(buffer, line(2), traj_id=3)
    assert len(seen) == 2


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"energy_sampling_prob": 1.5}, "energy_sampling_prob"),
        ({"energy_sampling_prob": -0.1}, "energy_sampling_prob"),
        ({"offline_sample_ratio": 1.2}, "offline_sample_ratio"),
        ({"clip_energy": -0.1}, "clip_energy"),
        ({"energy_temperature": 0.0}, "energy_temperature"),
    ],
)
def test_bad_parameters_raise(kwargs, message):
    with pytest.raises(ValueError, match=message):
        make_buffer(wrap=True, **kwargs)


def test_bad_environment_raises():
    env = point_vec_env()
    no_reward = DummyVecEnv([NoRewardEnv])
    with pytest.raises(ValueError, match="compute_reward"):
        HerHggReplayBuffer(100, no_reward.observation_space, no_reward.action_space, no_reward)
    with pytest.raises(ValueError, match="Dict"):
        HerHggReplayBuffer(100, spaces.Box(-1, 1, (3,)), env.action_space, env)
    loaded = make_buffer(HerHggReplayBuffer)
    loaded.env = None
    with pytest.raises(ValueError, match="compute_reward"):
        loaded.set_env(no_reward)


# --------------------------------------------------------------------------- with SB3 algorithms
def sac(env: Any, buffer_class: type, **buffer_kwargs: Any) -> SAC:
    return SAC(
        "MultiInputPolicy",
        env,
        learning_starts=60,
        batch_size=32,
        buffer_size=20_000,  # SB3's HER builds one info dict per slot: a 1e6 default costs seconds
        policy_kwargs={"net_arch": [16]},
        replay_buffer_class=buffer_class,
        replay_buffer_kwargs=buffer_kwargs,
        seed=0,
        device="cpu",
    )


@pytest.mark.slow
def test_sac_learns_with_her_hgg_buffer():
    model = sac(make_vec_env(PANDA_REACH, n_envs=1), HerHggReplayBuffer)
    model.learn(200)
    assert model.replay_buffer.last_batch_offline_share == 0.0 and model.replay_buffer.offline_fraction == 0.0


@pytest.mark.slow
def test_sac_with_dynamic_buffer_and_offline_data():
    model = sac(make_vec_env(PANDA_REACH, n_envs=1), EnergyDynamicBuffer, offline_sample_ratio=0.5, offline_decay_steps=1000)
    buffer, env = model.replay_buffer, model.env
    buffer.offline_mode(True)
    obs = env.reset()
    for _ in range(100):
        action = np.array([env.action_space.sample()])
        next_obs, reward, done, infos = env.step(action)
        stored_next = infos[0]["terminal_observation"] if done[0] else next_obs
        stored_next = {key: np.asarray(value).reshape(1, -1) for key, value in stored_next.items()}
        buffer.add(obs, stored_next, action, reward, done, infos)
        obs = next_obs
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "the last trajectory will be truncated": intended
        buffer.truncate_last_trajectory()
    buffer.offline_mode(False)
    assert buffer.offline_fraction == 1.0
    model.learn(300)
    # Episodes last at most 50 steps: the last retirement saw 250 to 300 of the 1000 online steps.
    assert 25 <= buffer.retired.sum() <= 30 and 0.0 < buffer.offline_fraction < 1.0
    assert buffer.last_batch_offline_share == pytest.approx(0.5, abs=0.2)


def test_samples_carry_the_next_stored_action():
    buffer = make_buffer(HerHggReplayBuffer)
    goal = np.full((1, 3), 5.0, dtype=np.float32)
    lengths = {1.0: 4, 2.0: 6}
    for traj_id, length in lengths.items():
        for t in range(length):

            def obs(step: int, traj_id: float = traj_id) -> dict[str, np.ndarray]:
                return {
                    "observation": np.array([[traj_id, 0.0, step, 0.0]], dtype=np.float32),
                    "achieved_goal": np.zeros((1, 3), dtype=np.float32),
                    "desired_goal": goal,
                }

            action = np.array([[traj_id / 10, t / 10, 0.0]])
            buffer.add(obs(t), obs(t + 1), action, np.array([-1.0]), np.array([t == length - 1]), [{}])
    batch = buffer.sample(512)
    traj = batch.observations["observation"][:, 0].numpy()
    step = batch.observations["observation"][:, 2].numpy()
    last = np.array([lengths[float(k)] - 1 for k in traj])
    expected_step = np.minimum(step + 1, last)
    np.testing.assert_allclose(batch.next_actions[:, 1].numpy(), expected_step / 10, atol=1e-6)
    np.testing.assert_allclose(batch.next_actions[:, 0].numpy(), traj / 10, atol=1e-6)
    np.testing.assert_allclose(batch.actions[:, 1].numpy(), step / 10, atol=1e-6)
    assert (step == last).any() and (step < last).any()


# --------------------------------------------------------------------------- n-step returns
def expected_n_step(achieved: np.ndarray, goal: np.ndarray, step: int, real: bool, n: int, gamma: float) -> tuple:
    """Walk the episode from ``step`` as the n-step definition says; returns (return, steps used, done)."""
    last = len(achieved) - 2
    total, k = 0.0, 0
    while True:
        reward = -float(np.linalg.norm(achieved[step + k + 1] - goal) > 0.05)
        total += gamma**k * reward
        terminal = step + k == last if real else reward == 0.0
        if terminal or k == n - 1 or step + k == last:
            return total, k + 1, terminal
        k += 1


@pytest.mark.parametrize("relabel_dones", [True, False])
def test_n_step_returns_follow_each_samples_goal(relabel_dones):
    n, gamma = 3, 0.5
    buffer = make_buffer(HerHggReplayBuffer, relabel_dones=relabel_dones, n_steps=n, gamma=gamma)
    achieved = line(7, dx=0.1).astype(np.float32)
    add_episode(buffer, achieved, traj_id=1.0)
    batch = buffer.sample(400)
    goals = batch.observations["desired_goal"].numpy()
    steps = batch.observations["observation"][:, 2].numpy().astype(int)
    real = np.isclose(goals, 5.0).all(axis=1)
    assert real.any() and (~real).any()
    for i in range(len(steps)):
        if not relabel_dones and not real[i]:
            continue  # SB3's rule: relabelled samples keep the stored done (checked below)
        total, used, done = expected_n_step(achieved, goals[i], steps[i], bool(real[i]), n, gamma)
        assert batch.rewards[i, 0].item() == pytest.approx(total)
        assert batch.discounts[i, 0].item() == pytest.approx(gamma**used)
        assert batch.dones[i, 0].item() == float(done)
        assert batch.next_observations["observation"][i, 2].item() == steps[i] + used
        np.testing.assert_allclose(batch.next_observations["desired_goal"][i].numpy(), goals[i])
    used = np.round(np.log(batch.discounts[:, 0].numpy()) / np.log(gamma)).astype(int)
    assert set(used) == {1, 2, 3}  # windows cut by success, by the episode's end, and full ones
    if not relabel_dones:
        # Relabelled samples: terminal only at the stored end of the episode.
        ends = steps + used - 1 == len(achieved) - 2
        np.testing.assert_array_equal(batch.dones[~real, 0].numpy(), ends[~real].astype(np.float32))


def test_n_steps_one_is_the_one_step_sample():
    one = make_buffer(HerHggReplayBuffer, relabel_dones=True)
    add_episode(one, line(7, dx=0.1), traj_id=1.0)
    np.random.seed(1)
    batch = one.sample(64)
    assert batch.discounts is None
    three = make_buffer(HerHggReplayBuffer, relabel_dones=True, n_steps=3, gamma=0.9)
    add_episode(three, line(7, dx=0.1), traj_id=1.0)
    np.random.seed(1)
    longer = three.sample(64)
    # Same draws: same observations and actions, only the returns' horizon differs.
    for key in batch.observations:
        np.testing.assert_array_equal(batch.observations[key].numpy(), longer.observations[key].numpy())
    one_step = np.isclose(longer.discounts[:, 0].numpy(), 0.9)
    assert one_step.any() and (~one_step).any()
    # A window of one step (cut by a success or the episode's end) is exactly the one-step sample.
    for name in ("rewards", "dones"):
        np.testing.assert_array_equal(getattr(batch, name)[one_step].numpy(), getattr(longer, name)[one_step].numpy())
    for key in batch.next_observations:
        np.testing.assert_array_equal(
            batch.next_observations[key][one_step].numpy(), longer.next_observations[key][one_step].numpy()
        )


def test_qtopt_gives_its_n_steps_and_gamma_to_the_goal_buffer():
    from sb3_qtopt import QTOpt

    env = point_vec_env()
    model = QTOpt("MultiInputPolicy", env, n_steps=3, gamma=0.9, learning_starts=0, buffer_size=300)
    assert (model.replay_buffer.n_steps, model.replay_buffer.gamma) == (3, 0.9)
    sb3_way = QTOpt("MultiInputPolicy", env, replay_buffer_kwargs=dict(n_steps=2), buffer_size=300)
    assert (sb3_way.n_steps, sb3_way.replay_buffer.n_steps, sb3_way.replay_buffer.gamma) == (2, 2, sb3_way.gamma)
    with pytest.raises(ValueError, match="n_steps"):
        QTOpt("MultiInputPolicy", env, n_steps=3, replay_buffer_kwargs=dict(n_steps=2), buffer_size=300)
    with pytest.raises(ValueError, match="gamma"):
        QTOpt("MultiInputPolicy", env, gamma=0.9, replay_buffer_kwargs=dict(n_steps=2, gamma=0.5), buffer_size=300)
    with pytest.raises(ValueError, match="n_steps"):
        make_buffer(HerHggReplayBuffer, n_steps=0)


def test_buffer_pickled_before_n_step_returns_samples_one_step():
    # Checkpoints written by earlier versions have no n_steps/gamma in their pickled buffer.
    buffer = make_buffer(HerHggReplayBuffer)
    add_episode(buffer, line(7, dx=0.1), traj_id=1.0)
    state = buffer.__getstate__()
    del state["n_steps"], state["gamma"]
    old = HerHggReplayBuffer.__new__(HerHggReplayBuffer)
    old.__setstate__(state)
    old.set_env(buffer.env)
    assert old.n_steps == 1 and old.sample(8).discounts is None
