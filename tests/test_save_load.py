"""Save/load: exact continuation, policy-only round trip, damaged files and foreign buffers."""

import io

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import TINY_NET
from envs import PointGoalEnv
from stable_baselines3.her import HerReplayBuffer

from sb3_qtopt import HerHggReplayBuffer, HGGCallback, HGGGoalWrapper, QTOpt, SeededResetWrapper
from sb3_qtopt.common.files import CorruptFileError
from sb3_qtopt.qtopt.policies import QTOptPolicy

TINY = dict(net_arch=[16, 16])


def _pendulum_model(seed: int, env_wrapper: type[gym.Wrapper] | None = None) -> QTOpt:
    env = gym.make("Pendulum-v1") if env_wrapper is None else env_wrapper(gym.make("Pendulum-v1"))
    return QTOpt("MlpPolicy", env, learning_starts=100, batch_size=16, policy_kwargs=TINY, seed=seed)


def _hgg_model(seed: int, env_wrapper: type[gym.Wrapper] | None = None) -> QTOpt:
    env = PointGoalEnv(episode_length=20)
    return QTOpt(
        "MultiInputPolicy",
        HGGGoalWrapper(env if env_wrapper is None else env_wrapper(env)),
        learning_starts=60,
        batch_size=16,
        policy_kwargs=TINY,
        replay_buffer_class=HerHggReplayBuffer,
        seed=seed,
    )


def _callbacks(model: QTOpt) -> list:
    # HGG keeps its state on the model, so a new callback continues a loaded run.
    return [HGGCallback(pool_size=8, n_tasks=4)] if isinstance(model.get_env().envs[0].env, HGGGoalWrapper) else []


def _assert_same_run(a: QTOpt, b: QTOpt) -> None:
    assert a.num_timesteps == b.num_timesteps and a._n_updates == b._n_updates
    for (name, x), (_, y) in zip(a.policy.state_dict().items(), b.policy.state_dict().items(), strict=True):
        assert th.equal(x, y), name
    buffer_a, buffer_b = a.replay_buffer, b.replay_buffer
    assert buffer_a.pos == buffer_b.pos
    observations = buffer_a.observations
    for key in observations if isinstance(observations, dict) else [None]:
        stored_a = observations if key is None else observations[key]
        stored_b = buffer_b.observations if key is None else buffer_b.observations[key]
        np.testing.assert_array_equal(stored_a[: buffer_a.pos], stored_b[: buffer_b.pos])
    np.testing.assert_array_equal(buffer_a.actions[: buffer_a.pos], buffer_b.actions[: buffer_b.pos])


@pytest.mark.slow
@pytest.mark.parametrize(
    ("make_model", "first", "second"),
    [(_pendulum_model, 400, 200), (_hgg_model, 300, 200)],
    ids=["pendulum", "goal-env-her-hgg"],
)
def test_save_load_continue_is_bit_identical(tmp_path, make_model, first, second):
    # SeededResetWrapper saves the seed of the env's next episode with the model (these envs do not need it otherwise).
    straight = make_model(seed=3, env_wrapper=SeededResetWrapper)
    straight.learn(first + second, callback=_callbacks(straight))

    interrupted = make_model(seed=3, env_wrapper=SeededResetWrapper)
    interrupted.learn(first, callback=_callbacks(interrupted))
    interrupted.save(tmp_path / "model")
    interrupted.save_replay_buffer(tmp_path / "buffer")
    fresh_env = make_model(seed=99, env_wrapper=SeededResetWrapper).get_env()  # a new process would build a new env
    resumed = QTOpt.load(tmp_path / "model", env=fresh_env, restore_rng=True)
    resumed.load_replay_buffer(tmp_path / "buffer")
    resumed.learn(second, reset_num_timesteps=False, callback=_callbacks(resumed))

    _assert_same_run(straight, resumed)
    if hasattr(straight, "hgg_state"):
        assert straight.hgg_state.n_updates > interrupted.hgg_state.n_updates > 0
        assert resumed.hgg_state.n_updates == straight.hgg_state.n_updates
        np.testing.assert_array_equal(straight.hgg_state.last_goals, resumed.hgg_state.last_goals)


@pytest.mark.slow
def test_seeded_runs_are_repeatable_on_panda_reach():
    # panda-gym reseeds unseeded resets from OS entropy; QTOpt wraps a plain env so that the seed holds.
    models = []
    for _ in range(2):
        model = QTOpt("MultiInputPolicy", "PandaReach-v3", learning_starts=120, batch_size=16, policy_kwargs=TINY, seed=5)
        model.learn(200)
        models.append(model)
    _assert_same_run(*models)


def test_policy_alone_round_trip(tmp_path):
    model = _pendulum_model(seed=0)
    model.learn(150)
    model.policy.save(tmp_path / "policy.pth")
    policy = QTOptPolicy.load(tmp_path / "policy.pth")
    obs = np.random.default_rng(0).uniform(-1, 1, (5, 3)).astype(np.float32)
    expected, _ = model.policy.predict(obs, deterministic=True)
    actual, _ = policy.predict(obs, deterministic=True)
    np.testing.assert_array_equal(expected, actual)
    assert policy.target_cem_config == model.policy.target_cem_config and policy.n_critics == model.policy.n_critics


def test_truncated_model_and_buffer_name_the_file(tmp_path):
    model = _pendulum_model(seed=0)
    model.learn(120)
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    for name in ("model.zip", "buffer.pkl"):
        data = (tmp_path / name).read_bytes()
        (tmp_path / f"cut_{name}").write_bytes(data[: len(data) // 3])
    (tmp_path / "empty.zip").write_bytes(b"")
    for name in ("cut_model.zip", "empty.zip"):
        with pytest.raises(CorruptFileError, match=rf"{name} is corrupt or truncated"):
            QTOpt.load(tmp_path / name)
    with pytest.raises(CorruptFileError, match=r"cut_buffer.pkl is corrupt or truncated"):
        model.load_replay_buffer(tmp_path / "cut_buffer.pkl")


def test_buffer_of_another_env_is_refused(tmp_path):
    goal_model = QTOpt("MultiInputPolicy", PointGoalEnv(), learning_starts=50, policy_kwargs=TINY)
    goal_model.learn(60)
    goal_model.save_replay_buffer(tmp_path / "goal_buffer.pkl")
    with pytest.raises(ValueError, match=r"made for another environment: its observation_space"):
        _pendulum_model(seed=0).load_replay_buffer(tmp_path / "goal_buffer.pkl")
    wide = QTOpt("MultiInputPolicy", PointGoalEnv(action_shape=(3,)), learning_starts=50, policy_kwargs=TINY)
    with pytest.raises(ValueError, match=r"its action_space"):
        wide.load_replay_buffer(tmp_path / "goal_buffer.pkl")


def test_save_is_atomic_when_interrupted(tmp_path, monkeypatch):
    model = _pendulum_model(seed=0)
    model.learn(120)
    model.save(tmp_path / "model.zip")
    before = (tmp_path / "model.zip").read_bytes()

    def fail_midway(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr("stable_baselines3.common.base_class.save_to_zip_file", fail_midway)
    with pytest.raises(KeyboardInterrupt):
        model.save(tmp_path / "model.zip")
    assert (tmp_path / "model.zip").read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.zip"]  # no temp file left behind


def _observations(env, n: int, seed: int = 0) -> list:
    obs_list = []
    for i in range(n):
        obs, _ = env.reset(seed=seed + i)
        obs_list.append(obs)
    return obs_list


@pytest.mark.slow
def test_save_load_round_trip_and_continue(tmp_path, reach_env):
    model = QTOpt("MultiInputPolicy", reach_env, learning_starts=100, policy_kwargs=TINY_NET, batch_size=32, seed=1)
    model.learn(150)
    observations = _observations(reach_env, 10)
    before = [model.predict(obs, deterministic=True)[0] for obs in observations]

    model.save(tmp_path / "qtopt")
    model.save_replay_buffer(tmp_path / "buffer")
    loaded = QTOpt.load(tmp_path / "qtopt", env=reach_env)
    after = [loaded.predict(obs, deterministic=True)[0] for obs in observations]
    np.testing.assert_array_equal(np.array(before), np.array(after))
    for name in ("critic", "critic_target", "critic_lagged"):
        for p_old, p_new in zip(
            getattr(model.policy, name).parameters(), getattr(loaded.policy, name).parameters(), strict=True
        ):
            assert th.equal(p_old, p_new)
    assert loaded.exploration_epsilon == model.exploration_epsilon
    assert loaded.policy.cem_config == model.policy.cem_config

    loaded.load_replay_buffer(tmp_path / "buffer")
    updates = loaded._n_updates
    loaded.learn(60, reset_num_timesteps=False)
    assert loaded.num_timesteps == 210
    assert loaded._n_updates == updates + 60

    clone = QTOpt("MultiInputPolicy", reach_env, policy_kwargs=TINY_NET, seed=2)
    clone.set_parameters(model.get_parameters())
    cloned = [clone.predict(obs, deterministic=True)[0] for obs in observations]
    np.testing.assert_array_equal(np.array(before), np.array(cloned))


def test_replay_buffer_save_load(tmp_path, reach_env):
    model = QTOpt(
        "MultiInputPolicy",
        reach_env,
        replay_buffer_class=HerReplayBuffer,
        learning_starts=100,
        policy_kwargs=TINY_NET,
        batch_size=32,
    )
    model.learn(120)
    model.save_replay_buffer(tmp_path / "buffer")
    fresh = QTOpt(
        "MultiInputPolicy", reach_env, replay_buffer_class=HerReplayBuffer, policy_kwargs=TINY_NET, learning_starts=1
    )
    fresh.load_replay_buffer(tmp_path / "buffer")
    assert isinstance(fresh.replay_buffer, HerReplayBuffer)
    assert fresh.replay_buffer.size() == model.replay_buffer.size()
    for key in ("observation", "achieved_goal", "desired_goal"):
        np.testing.assert_array_equal(fresh.replay_buffer.observations[key], model.replay_buffer.observations[key])
    np.testing.assert_array_equal(fresh.replay_buffer.actions, model.replay_buffer.actions)
    fresh.learn(60)
    assert fresh._n_updates > 0


def test_stream_save_load(reach_env):
    model = QTOpt("MultiInputPolicy", reach_env, policy_kwargs=TINY_NET)
    buffer = io.BytesIO()
    model.save(buffer)
    buffer.seek(0)
    loaded = QTOpt.load(buffer, env=reach_env)
    obs, _ = reach_env.reset(seed=3)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])


def test_load_without_env(tmp_path):
    # As in SB3, only HER buffers need the env at load time; a Box env's model loads alone.
    model = QTOpt("MlpPolicy", "Pendulum-v1", policy_kwargs=TINY_NET)
    model.save(tmp_path / "qtopt")
    loaded = QTOpt.load(tmp_path / "qtopt")
    obs = np.array([0.5, -0.5, 0.1], dtype=np.float32)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
