"""Offline data as local Minari datasets: round trips into SB3 buffers, foreign datasets, space checks, npz migration."""

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from envs import PointGoalEnv
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.env_util import make_vec_env

from sb3_qtopt import (
    EnergyDynamicBuffer,
    ExpertCallback,
    HerHggReplayBuffer,
    load_minari_dataset,
    load_minari_into_buffer,
    npz_to_minari,
    save_minari_dataset,
)
from sb3_qtopt.offline import add_offline_data, collect_expert_dataset, dataset_exists

minari = pytest.importorskip("minari")


@pytest.fixture(autouse=True)
def local_minari(tmp_path, monkeypatch):
    """Datasets in a fresh folder; any use of Minari's remote functions fails the test."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))

    def no_network(*args, **kwargs):
        raise AssertionError("Minari's remote functions must not be used")

    from minari.storage import hosting

    for name in ("download_dataset", "list_remote_datasets", "upload_dataset"):
        monkeypatch.setattr(hosting, name, no_network)
        monkeypatch.setattr(minari, name, no_network)


def to_goal(obs):
    return np.clip(5.0 * (obs["desired_goal"] - obs["achieved_goal"]), -1.0, 1.0)


def swing(obs):
    return np.clip(-3.0 * obs[:, 2:3], -2.0, 2.0)


def point(n_envs=2):
    return make_vec_env(PointGoalEnv, n_envs=n_envs, seed=0, env_kwargs=dict(episode_length=10))


def pendulum(n_envs=2):
    return make_vec_env("Pendulum-v1", n_envs=n_envs, seed=0, env_kwargs=dict(max_episode_steps=25))


def assert_same_rows(buffer, other, n_rows):
    observations = buffer.observations if isinstance(buffer.observations, dict) else {"": buffer.observations}
    others = other.observations if isinstance(other.observations, dict) else {"": other.observations}
    for key, values in observations.items():
        np.testing.assert_array_equal(values[:n_rows], others[key][:n_rows])
    np.testing.assert_allclose(buffer.actions[:n_rows], other.actions[:n_rows], atol=1e-6)
    for name in ("rewards", "dones", "timeouts"):
        np.testing.assert_array_equal(getattr(buffer, name)[:n_rows], getattr(other, name)[:n_rows])


@pytest.mark.parametrize("buffer_class", [HerHggReplayBuffer, EnergyDynamicBuffer, DictReplayBuffer])
def test_goal_env_round_trip(buffer_class):
    env = point()
    dataset = collect_expert_dataset(env, to_goal, 300, seed=0)
    saved = save_minari_dataset(dataset, "qtopt/point-v0", env.observation_space, env.action_space)
    assert saved.total_steps == 300 and saved.total_episodes == dataset.n_episodes
    assert saved.storage.metadata["sb3_qtopt"]["mixture"] == dataset.metadata["mixture"]
    assert saved.storage.metadata["author"] == {"sb3-qtopt"} and "to_goal" in saved.storage.metadata["algorithm_name"]
    first = next(iter(saved))  # Minari's own view: o_0 .. o_T, T actions
    assert len(first.observations["observation"]) == dataset.episode_lengths[0] + 1

    def make_buffer():
        kwargs = {} if buffer_class is DictReplayBuffer else dict(env=env)
        return buffer_class(400, env.observation_space, env.action_space, n_envs=2, **kwargs)

    direct, loaded = make_buffer(), make_buffer()
    add_offline_data(direct, dataset)
    assert load_minari_into_buffer("qtopt/point-v0", loaded) == 300
    assert_same_rows(direct, loaded, 150)
    assert loaded.dones[149].all()  # every slot's share ends with a closed episode
    if buffer_class is not DictReplayBuffer:
        assert loaded.offline_fraction == 1.0 and (loaded.ep_length[:150] > 0).all()
        samples = loaded.sample(64)  # HER relabelling over the loaded episodes
        assert samples.observations["desired_goal"].shape == (64, 2)
        assert set(samples.rewards.unique().tolist()) <= {-1.0, 0.0}


def test_box_env_round_trip_keeps_kinds_and_scales_actions():
    env = pendulum()
    dataset = collect_expert_dataset(env, swing, 300, mixture={"pd": 0.4, "random": 0.6, "pd_random": 0.0}, seed=0)
    saved = save_minari_dataset(dataset, "pendulum-v0", env.observation_space, env.action_space, env_spec="Pendulum-v1")
    # Minari holds the env's actions (torque in [-2, 2]); buffers the scaled ones
    stored = np.concatenate([episode.actions for episode in saved])
    np.testing.assert_allclose(stored, 2.0 * dataset.actions, atol=1e-6)
    assert np.abs(stored).max() > 1.0
    assert saved.recover_environment().spec.id == "Pendulum-v1"

    loaded = load_minari_dataset("pendulum-v0", env.observation_space, env.action_space)
    np.testing.assert_array_equal(loaded.observations, dataset.observations)
    np.testing.assert_allclose(loaded.actions, dataset.actions, atol=1e-6)
    for name in ("rewards", "terminated", "truncated", "episode_lengths", "episode_kinds", "episode_failures"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(dataset, name))
    assert loaded.env_id == "Pendulum-v1" and loaded.metadata["mixture"] == dataset.metadata["mixture"]

    direct = ReplayBuffer(400, env.observation_space, env.action_space, n_envs=2)
    from_minari = ReplayBuffer(400, env.observation_space, env.action_space, n_envs=2)
    add_offline_data(direct, dataset)
    load_minari_into_buffer(saved, from_minari)
    assert_same_rows(direct, from_minari, 150)


def test_foreign_dataset_loads_with_episode_ends():
    """A dataset written with Minari's own API (no infos, an episode without an end flag) into a HER buffer."""
    from minari.data_collector import EpisodeBuffer

    env = point(1)
    rng = np.random.default_rng(0)

    def episode(length, terminated):
        goal = np.full((length + 1, 2), 0.5, np.float32)
        position = rng.uniform(-1, 1, (length + 1, 2)).astype(np.float32)
        return EpisodeBuffer(
            observations={"observation": position, "achieved_goal": position, "desired_goal": goal},
            actions=rng.uniform(-1, 1, (length, 2)).astype(np.float32),
            rewards=-np.ones(length),
            terminations=np.eye(1, length, length - 1, dtype=bool)[0] if terminated else np.zeros(length, bool),
            truncations=np.zeros(length, bool),
        )

    with pytest.warns(UserWarning):
        minari.create_dataset_from_buffers(
            "someone/points-v1",
            [episode(7, True), episode(5, False), episode(8, False)],
            observation_space=env.observation_space,
            action_space=env.action_space,
        )
    dataset = load_minari_dataset("someone/points-v1")
    assert list(dataset.episode_kinds) == ["unknown"] * 3 and dataset.env_id == ""
    np.testing.assert_array_equal(dataset.truncated[np.cumsum(dataset.episode_lengths) - 1], [False, True, True])
    buffer = HerHggReplayBuffer(100, env.observation_space, env.action_space, env=env)
    assert load_minari_into_buffer("someone/points-v1", buffer) == 20
    np.testing.assert_array_equal(np.flatnonzero(buffer.dones[:20, 0]), [6, 11, 19])
    np.testing.assert_array_equal(np.flatnonzero(buffer.timeouts[:20, 0]), [11, 19])
    np.testing.assert_array_equal(buffer.ep_length[:20, 0], [7] * 7 + [5] * 5 + [8] * 8)
    assert buffer.sample(16).actions.shape == (16, 2)


def test_space_mismatch_errors():
    env = point(1)
    save_minari_dataset(
        collect_expert_dataset(env, to_goal, 30, seed=0), "qtopt/point-v1", env.observation_space, env.action_space
    )
    box = spaces.Box(-2.0, 2.0, (3,), np.float32)
    wider_goal = spaces.Dict({"observation": env.observation_space["observation"], "achieved_goal": box, "desired_goal": box})
    buffer = HerHggReplayBuffer(100, wider_goal, env.action_space, env=None)
    with pytest.raises(
        ValueError, match=r"'qtopt/point-v1'.*observation space.*'achieved_goal': shape \(2,\) in the dataset, \(3,\)"
    ):
        load_minari_into_buffer("qtopt/point-v1", buffer)
    with pytest.raises(ValueError, match=r"'qtopt/point-v1'.*action space.*shape \(2,\) in the dataset, \(3,\) in the env"):
        load_minari_dataset("qtopt/point-v1", env.observation_space, spaces.Box(-1, 1, (3,), np.float32))
    with pytest.raises(ValueError, match=r"action space differs \(bounds"):
        load_minari_dataset("qtopt/point-v1", env.observation_space, spaces.Box(-2, 2, (2,), np.float32))
    flat = ReplayBuffer(100, spaces.Box(-1, 1, (6,), np.float32), env.action_space)
    with pytest.raises(ValueError, match="observation space differs \\(a Dict in the dataset, a Box in the env"):
        load_minari_into_buffer("qtopt/point-v1", flat)
    with pytest.raises(FileNotFoundError, match="No local Minari dataset 'qtopt/missing-v0'"):
        load_minari_dataset("qtopt/missing-v0")


def test_npz_to_minari_and_callback_dataset_path(tmp_path):
    env = pendulum(1)
    dataset = collect_expert_dataset(env, swing, 120, seed=0)
    dataset.save(tmp_path / "pendulum.npz")
    converted = npz_to_minari(tmp_path / "pendulum.npz", "converted/pendulum-v0")  # spaces from the env id
    loaded = load_minari_dataset(converted)
    np.testing.assert_allclose(loaded.actions, dataset.actions, atol=1e-6)
    np.testing.assert_array_equal(loaded.episode_kinds, dataset.episode_kinds)

    # The callback writes a Minari dataset on the first run and reads it (by id or folder) on the next ones
    def learn(callback):
        model = SAC("MlpPolicy", pendulum(1), buffer_size=500, learning_starts=10, policy_kwargs=dict(net_arch=[8]))
        model.learn(2, callback=callback)
        return model

    first = learn(ExpertCallback(swing, n_offline_steps=100, dataset_path="qtopt/swing-v0", seed=1))
    folder = tmp_path / "minari" / "qtopt" / "swing-v0"
    for path in ("qtopt/swing-v0", folder):
        callback = ExpertCallback(None, n_offline_steps=None, dataset_path=path)
        second = learn(callback)
        assert callback.loaded_from_file and callback.offline_steps == 100
        assert_same_rows(first.replay_buffer, second.replay_buffer, 100)
    with pytest.raises(ValueError, match="generated with mixture"):
        learn(ExpertCallback(swing, n_offline_steps=100, dataset_path="qtopt/swing-v0", mixture="random"))
    with pytest.raises(ValueError, match=r"neither a \.npz file, a folder holding a Minari dataset, nor a Minari dataset id"):
        ExpertCallback(swing, dataset_path=str(tmp_path / "no-version"))


class NotRecorded(gym.Wrapper):
    """A user wrapper that does not record its constructor arguments (no ``RecordConstructorArgs``)."""


def test_datasets_written_from_a_monitored_vec_env_recover_their_env():
    # make_vec_env (and the zoo) wrap every env in SB3's Monitor, which gym.make cannot re-create from a spec
    def learn(env, callback):
        model = SAC("MlpPolicy", env, buffer_size=500, learning_starts=10, policy_kwargs=dict(net_arch=[8]))
        model.learn(2, callback=callback)

    learn(pendulum(1), ExpertCallback(swing, n_offline_steps=60, dataset_path="qtopt/monitored-v0", seed=0))
    recovered = minari.load_dataset("qtopt/monitored-v0").recover_environment()
    assert recovered.spec.id == "Pendulum-v1" and recovered.spec.additional_wrappers == ()
    recovered.reset(seed=0)
    recovered.step(recovered.action_space.sample())

    # A wrapper of the user's that records nothing is left out too, with a warning that names it
    env = make_vec_env("Pendulum-v1", n_envs=1, seed=0, wrapper_class=NotRecorded)
    with pytest.warns(UserWarning, match=r"without the wrappers \['NotRecorded'\]"):
        learn(env, ExpertCallback(swing, n_offline_steps=60, dataset_path="qtopt/wrapped-v0", seed=0))
    assert minari.load_dataset("qtopt/wrapped-v0").recover_environment().spec.id == "Pendulum-v1"


def test_import_does_not_load_minari():
    code = "import sys, sb3_qtopt; print([m for m in ('minari', 'h5py') if m in sys.modules])"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() == "[]"


def test_interrupted_write_leaves_no_dataset(tmp_path, monkeypatch):
    env = point(1)
    dataset = collect_expert_dataset(env, to_goal, 30, seed=0)
    from minari.dataset.minari_storage import MinariStorage

    def killed(*args, **kwargs):
        raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(MinariStorage, "update_metadata", killed)  # dies after Minari wrote metadata.json
        with pytest.raises(KeyboardInterrupt):
            save_minari_dataset(dataset, "qtopt/cut-v0", env.observation_space, env.action_space)
    root = tmp_path / "minari"
    assert not dataset_exists("qtopt/cut-v0") and not [p.name for p in root.iterdir() if p.name.startswith(".")]
    save_minari_dataset(dataset, "qtopt/cut-v0", env.observation_space, env.action_space)
    assert dataset_exists("qtopt/cut-v0") and load_minari_dataset("qtopt/cut-v0").n_steps == 30
    with pytest.raises(ValueError, match="already exists"):
        save_minari_dataset(dataset, "qtopt/cut-v0", env.observation_space, env.action_space)
