"""PD experts, offline-data mixture, dataset files and PDExpertCallback (real rollouts, small sizes)."""

import os
import warnings

import numpy as np
import pytest
from stable_baselines3 import SAC, HerReplayBuffer
from stable_baselines3.common.env_util import make_vec_env

from sb3_qtopt.experts import EPISODE_KINDS, PDMixture, evaluate_pd_controller, make_pd_controller, sample_episode_plans
from sb3_qtopt.offline import FORMAT_VERSION, OfflineDataset, PDExpertCallback, collect_offline_dataset
from sb3_qtopt.offline.callback import BUFFER_MARKER

PICK = "PandaPickAndPlace-v3"


# ---------------------------------------------------------------------------------------------- controllers
@pytest.mark.parametrize(
    ("env_id", "minimum"),
    [("PandaReach-v3", 1.0), ("PandaPush-v3", 0.85), (PICK, 0.85), ("PandaStack-v3", 0.8), ("PandaSlide-v3", 0.85)],
)
def test_pd_success(env_id, minimum):
    result = evaluate_pd_controller(env_id, n_episodes=20, seed=0, n_envs=4)
    assert result["n_episodes"] == 20
    assert result["success_rate"] >= minimum


@pytest.mark.parametrize("env_id", ["PandaFlip-v3", "PandaSlideJoints-v3", "PandaReachJoints-v3", "CartPole-v1"])
def test_unsupported_envs(env_id):
    with pytest.raises(NotImplementedError, match="PandaPickAndPlace-v3"):
        make_pd_controller(env_id)


def test_controller_is_vectorised():
    controller = make_pd_controller(PICK)
    rng = np.random.default_rng(0)
    obs = {
        "observation": rng.uniform(-0.2, 0.2, size=(5, 19)).astype(np.float32),
        "achieved_goal": rng.uniform(-0.2, 0.2, size=(5, 3)).astype(np.float32),
        "desired_goal": rng.uniform(-0.2, 0.2, size=(5, 3)).astype(np.float32),
    }
    actions, state = controller.predict(obs)
    assert actions.shape == (5, 4) and np.abs(actions).max() <= 1.0
    # Each env of the batch gets what it would get alone
    for i in range(5):
        single, _ = controller.predict({key: value[i] for key, value in obs.items()})
        assert single.shape == (4,)
        np.testing.assert_allclose(single, actions[i], atol=1e-6)
    with pytest.raises(ValueError, match="state tracks"):
        controller.predict({key: value[:2] for key, value in obs.items()}, state)


# ---------------------------------------------------------------------------------------------- mixture
def test_mixture_proportions():
    mixture = PDMixture()
    n = 20_000
    plans = sample_episode_plans(mixture, n, np.random.default_rng(0), has_gripper=True)
    kinds = np.array([plan.kind for plan in plans])
    for kind, expected in zip(EPISODE_KINDS, (0.56, 0.20, 0.24), strict=True):
        assert abs(np.mean(kinds == kind) - expected) < 0.015  # > 4 standard deviations
    controlled = [plan for plan in plans if plan.kind != "random"]
    failures = np.array([plan.failure for plan in controlled])
    assert abs(np.mean(failures == "open_finger") - mixture.open_finger) < 0.015
    assert abs(np.mean(failures == "drop") - mixture.drop) < 0.015
    assert all(plan.failure == "none" for plan in plans if plan.kind == "random")
    segments = [plan for plan in plans if plan.kind == "pd_random"]
    starts = np.array([plan.random_start for plan in segments])
    lengths = np.array([plan.random_length for plan in segments])
    assert starts.min() == mixture.random_start[0] and starts.max() == mixture.random_start[1]
    assert lengths.min() == mixture.random_length[0] and lengths.max() == mixture.random_length[1]
    plan = segments[0]
    random_steps = [step for step in range(60) if plan.is_random_step(step)]
    assert random_steps == list(range(plan.random_start, plan.random_start + plan.random_length))
    # No gripper: no failure mode
    plans = sample_episode_plans(mixture, 1000, np.random.default_rng(1), has_gripper=False)
    assert {plan.failure for plan in plans} == {"none"}


def test_mixture_presets_and_validation():
    episode = PDMixture.from_preset("pd_episode")
    plans = sample_episode_plans(episode, 2000, np.random.default_rng(0))
    assert {plan.kind for plan in plans} == {"pd", "random"}
    assert {plan.failure for plan in plans} == {"none"}
    assert {plan.kind for plan in sample_episode_plans(PDMixture.from_preset("random"), 200, np.random.default_rng(0))} == {
        "random"
    }
    assert PDMixture.from_preset("paper", random_length=[1, 2]).random_length == (1, 2)
    with pytest.raises(ValueError, match="sum to 1"):
        PDMixture(pd=0.5, random=0.2, pd_random=0.2)
    with pytest.raises(ValueError, match="non-negative"):
        PDMixture(pd=1.2, random=-0.2, pd_random=0.0)
    with pytest.raises(ValueError, match="must not exceed 1"):
        PDMixture(open_finger=0.7, drop=0.5)
    with pytest.raises(ValueError, match="random_length"):
        PDMixture(random_length=(5, 2))
    with pytest.raises(ValueError, match="Unknown mixture mode"):
        PDMixture.from_preset("per_step")
    with pytest.raises(ValueError, match="Unknown mixture parameters"):
        PDMixture.from_preset("paper", pd_fraction=0.5)


# ---------------------------------------------------------------------------------------------- datasets
@pytest.fixture(scope="module")
def pick_dataset():
    env = make_vec_env(PICK, n_envs=2)
    dataset = collect_offline_dataset(env, 2000, mixture="paper", seed=0)
    env.close()
    return dataset


def test_dataset_structure(pick_dataset):
    dataset = pick_dataset
    assert dataset.n_steps == 2000 and dataset.env_id == PICK
    assert dataset.actions.shape == (2000, 4) and np.abs(dataset.actions).max() <= 1.0
    assert dataset.observations["observation"].shape == (2000 + dataset.n_episodes, 19)
    ends = np.cumsum(dataset.episode_lengths) - 1
    assert (dataset.terminated | dataset.truncated)[ends].all()
    # panda-gym v3 terminates on success: a terminated episode is a successful one
    assert (dataset.is_success[dataset.terminated]).all()
    # Sparse reward: 0 when the (terminal) observation reaches the goal, -1 otherwise
    np.testing.assert_array_equal(dataset.rewards == 0, dataset.is_success)
    # Whole episodes: each one starts from a fresh reset (object on the table, fingers closed at rest)
    starts = np.cumsum(dataset.episode_lengths) - dataset.episode_lengths + np.arange(dataset.n_episodes)
    assert np.allclose(dataset.observations["observation"][starts, 3:6], 0.0, atol=1e-3)


def test_failures_in_pick_and_place_data(pick_dataset):
    dataset = pick_dataset
    success = dataset.episode_success
    pd_failures = (dataset.episode_kinds == "pd") & (dataset.episode_failures != "none")
    assert (pd_failures & ~success).any(), "expected failed PD episodes with injected failures"
    assert set(dataset.episode_failures[pd_failures]) <= {"open_finger", "drop"}
    clean_pd = (
        (dataset.episode_kinds == "pd")
        & (dataset.episode_failures == "none")
        & ~dataset.truncated[np.cumsum(dataset.episode_lengths) - 1]
    )
    assert success[clean_pd].mean() >= 0.85
    assert set(dataset.episode_kinds) == set(EPISODE_KINDS)


def test_dataset_round_trip(pick_dataset, tmp_path):
    path = tmp_path / "pick.npz"
    pick_dataset.save(path)
    assert os.listdir(tmp_path) == ["pick.npz"]  # exactly at the path, no temporary left
    loaded = OfflineDataset.load(path, env_id=PICK)
    assert loaded.env_id == PICK and loaded.metadata == pick_dataset.metadata
    for name in ("actions", "rewards", "terminated", "truncated", "is_success", "episode_lengths"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(pick_dataset, name))
        assert getattr(loaded, name).dtype == getattr(pick_dataset, name).dtype
    np.testing.assert_array_equal(loaded.episode_kinds, pick_dataset.episode_kinds)
    np.testing.assert_array_equal(loaded.episode_failures, pick_dataset.episode_failures)
    assert loaded.observations.keys() == pick_dataset.observations.keys()
    for key, value in pick_dataset.observations.items():
        np.testing.assert_array_equal(loaded.observations[key], value)


def test_dataset_load_errors(pick_dataset, tmp_path):
    path = tmp_path / "pick.npz"
    pick_dataset.save(path)
    with pytest.raises(ValueError, match="recorded on 'PandaPickAndPlace-v3', not on 'PandaPush-v3'"):
        OfflineDataset.load(path, env_id="PandaPush-v3")
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(path.read_bytes()[: os.path.getsize(path) // 2])
    with pytest.raises(ValueError, match="corrupt or truncated"):
        OfflineDataset.load(truncated)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(os.urandom(1000))
    with pytest.raises(ValueError, match="corrupt or truncated"):
        OfflineDataset.load(garbage)
    with np.load(path) as npz:
        arrays = {key: npz[key] for key in npz.files}
    wrong_version = tmp_path / "v99.npz"
    np.savez(wrong_version, **{**arrays, "format_version": np.array(FORMAT_VERSION + 98)})
    with pytest.raises(ValueError, match="format version 99"):
        OfflineDataset.load(wrong_version)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(ValueError, match="not an sb3-qtopt offline dataset"):
        OfflineDataset.load(other)
    inconsistent = tmp_path / "inconsistent.npz"
    np.savez(inconsistent, **{**arrays, "rewards": arrays["rewards"][:-1]})
    with pytest.raises(ValueError, match="rewards has shape"):
        OfflineDataset.load(inconsistent)
    with pytest.raises(FileNotFoundError):
        OfflineDataset.load(tmp_path / "missing.npz")


# ---------------------------------------------------------------------------------------------- callback
class RecordingHerBuffer(HerReplayBuffer):
    """HER buffer with an ``offline_mode`` switch that records which transitions were added as offline."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.offline = False
        self.mode_calls: list[bool] = []
        self.offline_adds = 0

    def offline_mode(self, enabled: bool) -> None:
        self.offline = enabled
        self.mode_calls.append(enabled)

    def add(self, *args, **kwargs) -> None:
        self.offline_adds += int(self.offline)
        super().add(*args, **kwargs)


def _her_model(n_envs: int, buffer_class=HerReplayBuffer) -> SAC:
    env = make_vec_env(PICK, n_envs=n_envs)
    return SAC(
        "MultiInputPolicy",
        env,
        replay_buffer_class=buffer_class,
        buffer_size=4000,
        learning_starts=10,
        batch_size=32,
        policy_kwargs=dict(net_arch=[16]),
        seed=0,
    )


def _stored(model: SAC) -> int:
    return model.replay_buffer.size() * model.replay_buffer.n_envs


@pytest.mark.parametrize("n_envs", [1, 2])
def test_callback_fills_buffer_then_learns(n_envs):
    model = _her_model(n_envs, RecordingHerBuffer)
    callback = PDExpertCallback(n_offline_steps=300, seed=0)
    model.learn(60, callback=callback)
    buffer = model.replay_buffer
    assert callback.offline_steps == 300 and buffer.offline_adds == 300 // n_envs
    assert buffer.mode_calls == [True, False]
    assert model.num_timesteps == 60  # offline data do not count as env steps
    assert _stored(model) == 300 + 60
    assert model._n_updates > 0
    # Every offline row belongs to a complete episode of its env slot (HER bookkeeping)
    assert (buffer.ep_length[: 300 // n_envs] > 0).all()
    # Offline transitions first, then online ones from a fresh episode
    assert buffer.dones[300 // n_envs - 1].all()
    np.testing.assert_allclose(buffer.observations["observation"][300 // n_envs, :, 3:6], 0.0, atol=1e-3)
    # A second learn() adds no offline data
    model.learn(40, callback=callback, reset_num_timesteps=False)
    assert _stored(model) == 300 + 100 and buffer.mode_calls == [True, False]


def test_callback_saves_then_replays_dataset(tmp_path):
    path = tmp_path / "offline.npz"
    first = _her_model(1)
    first.learn(1, callback=PDExpertCallback(n_offline_steps=400, dataset_path=path, seed=1))
    dataset = OfflineDataset.load(path, env_id=PICK)
    assert dataset.n_steps == 400

    # Replayed into two env slots: each slot receives one contiguous half of the episode stream
    second = _her_model(2)
    callback = PDExpertCallback(n_offline_steps=400, dataset_path=path, verbose=0)
    second.learn(2, callback=callback)
    assert callback.loaded_from_file and callback.offline_steps == 400
    buffer = second.replay_buffer
    for slot in range(2):
        np.testing.assert_array_equal(buffer.actions[:200, slot], dataset.actions[slot * 200 : (slot + 1) * 200])
    assert (buffer.ep_length[:200] > 0).all()
    assert buffer.dones[199].all()  # each stream ends with a closed (possibly cut) episode

    with pytest.raises(ValueError, match="fewer than n_offline_steps"):
        _her_model(1).learn(1, callback=PDExpertCallback(n_offline_steps=800, dataset_path=path))


def test_callback_skips_loaded_buffer(tmp_path):
    model = _her_model(1)
    model.learn(20, callback=PDExpertCallback(n_offline_steps=200, seed=0))
    assert getattr(model.replay_buffer, BUFFER_MARKER) == 200
    model.save_replay_buffer(tmp_path / "buffer.pkl")

    restored = _her_model(1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # HerReplayBuffer warns that it closes the last (online) trajectory
        restored.load_replay_buffer(tmp_path / "buffer.pkl")
    callback = PDExpertCallback(n_offline_steps=200, seed=0)
    restored.learn(20, callback=callback)
    assert callback.offline_steps == 200 and callback.dataset is None
    assert _stored(restored) == 200 + 20 + 20
