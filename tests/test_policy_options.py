"""The critic options of QTOptPolicy: action_heads, normalize_observations, action_penalty; the removed ones."""

import warnings

import numpy as np
import pytest
import torch as th
from envs import PointGoalEnv
from stable_baselines3.common.save_util import load_from_zip_file, save_to_zip_file
from torch import nn

from sb3_qtopt import HerHggReplayBuffer, QTOpt
from sb3_qtopt.qtopt.normalization import NormalizedExtractor, RunningNormalizer
from sb3_qtopt.qtopt.policies import native_bfloat16

TINY = dict(net_arch=[16, 16])


def point_model(**policy_kwargs) -> QTOpt:
    return QTOpt(
        "MultiInputPolicy",
        PointGoalEnv(episode_length=10),
        replay_buffer_class=HerHggReplayBuffer,
        learning_starts=50,
        batch_size=32,
        policy_kwargs={**TINY, **policy_kwargs},
        seed=0,
    )


def test_running_normalizer_matches_numpy_and_only_learns_from_training_passes():
    normalizer = RunningNormalizer(3, clip=5.0)
    rng = np.random.default_rng(0)
    batches = [rng.normal([1.0, -2.0, 50.0], [0.1, 3.0, 20.0], size=(n, 3)) for n in (7, 64, 1, 200)]
    for batch in batches:
        normalizer(th.as_tensor(batch, dtype=th.float32))
    seen = np.concatenate(batches)
    np.testing.assert_allclose(normalizer.running_mean.numpy(), seen.mean(axis=0), rtol=1e-6)
    np.testing.assert_allclose(normalizer.running_var.numpy(), seen.var(axis=0), rtol=1e-5)
    assert normalizer.running_count.item() == len(seen)

    before = {name: buffer.clone() for name, buffer in normalizer.named_buffers()}
    with th.no_grad():  # a CEM search or a value query
        normalizer(th.ones(10, 3) * 1e3)
    normalizer.eval()
    out = normalizer(th.as_tensor(np.array([[1.0, -2.0, 1e6]]), dtype=th.float32))
    for name, buffer in normalizer.named_buffers():
        assert th.equal(buffer, before[name]), name
    # Standardised, then clipped at 5
    expected = (np.array([1.0, -2.0]) - seen.mean(axis=0)[:2]) / seen.std(axis=0)[:2]
    np.testing.assert_allclose(out[0, :2].numpy(), expected, rtol=1e-4)
    assert out[0, 2].item() == 5.0


def test_normalize_observations_trains_targets_and_survives_save_load(tmp_path):
    model = point_model(normalize_observations=True)
    assert isinstance(model.critic.features_extractor, NormalizedExtractor)
    model.learn(150)
    normalizer = model.critic.features_extractor.normalizer
    # One training forward pass per gradient step (the critic loss), batch 32
    assert normalizer.running_count.item() == model._n_updates * model.batch_size > 0
    features_dim = 6  # observation, achieved and desired goal: 2 each
    assert normalizer.running_mean.shape == (features_dim,) and normalizer.running_var.min() > 0
    # The target critics normalise with the same statistics (copied with each update, as BatchNorm's are)
    target = model.critic_target.features_extractor.normalizer
    assert th.equal(target.running_mean, normalizer.running_mean) and th.equal(target.running_var, normalizer.running_var)

    obs = model.get_env().reset()
    action, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "model")
    loaded = QTOpt.load(tmp_path / "model", env=model.get_env())
    assert loaded.policy.normalize_observations
    loaded_normalizer = loaded.critic.features_extractor.normalizer
    assert th.equal(loaded_normalizer.running_mean, normalizer.running_mean)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], action)


def action_linear_head(n_features: int, weights: list[float]) -> nn.Sequential:
    """A Q-head that ignores the state: ``Q(s, a) = w . a`` (a Sequential from a Linear, as the CEM expects)."""
    layer = nn.Linear(n_features + len(weights), 1)
    with th.no_grad():
        layer.weight.zero_()
        layer.weight[0, n_features:] = th.tensor(weights)
        layer.bias.zero_()
    return nn.Sequential(layer)


def set_heads(critic: nn.Module, weights: list[list[float]]) -> None:
    """Replace the critic's Q-heads with state-blind linear ones, ``Q_i(s, a) = weights[i] . a``."""
    n_features = critic.features_extractor.features_dim
    for index, head_weights in enumerate(weights):
        head = action_linear_head(n_features, head_weights)
        critic.q_networks[index] = head
        critic.add_module(f"qf{index}", head)


def test_action_heads_choose_which_heads_the_acting_cem_maximises():
    # Q0 = -a0, Q1 = 3 a0: "first" wants a0 = -1, the "mean" (a0) wants +1, the "min" (min(-a0, 3 a0)) wants 0.
    chosen = {}
    for action_heads in ("first", "mean", "min"):
        model = point_model(action_heads=action_heads)
        set_heads(model.critic, [[-1.0, 0.0], [3.0, 0.0]])
        chosen[action_heads] = model.predict(model.get_env().reset(), deterministic=True)[0][0, 0]
    assert chosen["first"] < -0.8 and chosen["mean"] > 0.8 and abs(chosen["min"]) < 0.3, chosen


def test_unknown_action_heads_is_refused():
    with pytest.raises(ValueError, match="action_heads must be one of"):
        point_model(action_heads="max")


@pytest.mark.slow
def test_target_bfloat16_follows_the_device_unless_set():
    native = native_bfloat16(th.device("cpu"))
    assert point_model().policy.target_bfloat16 is native
    assert point_model(target_cem_bfloat16=False).policy.target_bfloat16 is False
    policy = point_model(target_cem_bfloat16=True).policy
    if native:
        assert policy.target_bfloat16 is True
        return
    # Honoured as given, with one warning that it is slow here
    with pytest.warns(UserWarning, match="target_cem_bfloat16=True on cpu, which has no native bfloat16"):
        assert policy.target_bfloat16 is True
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert policy.target_bfloat16 is True


@pytest.mark.parametrize("target_cem_samples", [16, None])
def test_set_acting_changes_the_search_and_is_kept_on_save_load(tmp_path, target_cem_samples):
    model = point_model(target_cem_samples=target_cem_samples)
    model.learn(100)
    trained_target = model.policy.target_cem_config
    env = PointGoalEnv(episode_length=10)
    observations = [env.reset(seed=seed)[0] for seed in range(8)]
    before = [model.predict(obs, deterministic=True)[0] for obs in observations]

    model.set_acting(cem_samples=128, cem_iterations=3, action_heads="min")
    config = model.policy.cem_config
    assert (config.n_samples, config.n_elites, config.n_iterations) == (128, 6, 3)
    assert model.policy.action_heads == "min"
    assert model.policy.cem_fixed_noise.shape == (3, 128, model.policy.action_dim)
    assert model.policy.target_cem_config == trained_target
    after = [model.predict(obs, deterministic=True)[0] for obs in observations]
    assert any(not np.array_equal(a, b) for a, b in zip(before, after, strict=True))

    model.save(tmp_path / "model")
    loaded = QTOpt.load(tmp_path / "model", env=PointGoalEnv(episode_length=10))
    assert loaded.policy.cem_config == config and loaded.policy.action_heads == "min"
    # A target CEM that followed the acting one (None) keeps the settings the Q-networks were trained with.
    assert loaded.policy.target_cem_config == trained_target
    for obs, action in zip(observations, after, strict=True):
        np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], action)


def test_set_acting_rejects_bad_values_and_changes_nothing():
    model = point_model()
    # policy_kwargs hold the options by task resolved (saved with the model): a refused change leaves them as they are
    config, heads, kwargs = model.policy.cem_config, model.policy.action_heads, dict(model.policy_kwargs)
    with pytest.raises(ValueError, match="cem_elites"):
        model.set_acting(cem_elites=200, action_heads="min")
    with pytest.raises(ValueError, match="action_heads"):
        model.set_acting(cem_samples=128, action_heads="max")
    with pytest.raises(ValueError, match="cem_samples"):
        model.set_acting(cem_samples=0)
    assert model.policy.cem_config == config and model.policy.action_heads == heads
    assert model.policy_kwargs == kwargs


def test_action_penalty_takes_gentler_actions_keeps_the_targets_and_survives_save_load(tmp_path):
    model = point_model()
    model.learn(100)
    env = PointGoalEnv(episode_length=10)
    obs_batch = [env.reset(seed=seed)[0] for seed in range(16)]
    tensors, _ = model.policy.obs_to_tensor({key: np.stack([o[key] for o in obs_batch]) for key in obs_batch[0]})
    th.manual_seed(0)
    targets = model.policy.target_q_values(tensors)
    plain = np.stack([model.predict(obs, deterministic=True)[0] for obs in obs_batch])

    model.set_acting(action_penalty=5.0)
    gentle = np.stack([model.predict(obs, deterministic=True)[0] for obs in obs_batch])
    # A weight far above the Q-values' spread over actions pulls every greedy action towards 0.
    assert np.square(gentle).sum() < 0.5 * np.square(plain).sum()
    th.manual_seed(0)
    th.testing.assert_close(model.policy.target_q_values(tensors), targets)

    model.save(tmp_path / "model")
    loaded = QTOpt.load(tmp_path / "model", env=PointGoalEnv(episode_length=10))
    assert loaded.policy.action_penalty == 5.0 and loaded.policy_kwargs["action_penalty"] == 5.0
    np.testing.assert_array_equal(np.stack([loaded.predict(obs, deterministic=True)[0] for obs in obs_batch]), gentle)


def test_action_penalty_is_checked_where_given():
    with pytest.raises(ValueError, match="action_penalty"):
        point_model(action_penalty=-0.1)
    model = point_model(action_penalty=0.0)
    kwargs = dict(model.policy_kwargs)
    with pytest.raises(TypeError, match="action_penalty"):
        model.set_acting(cem_samples=128, action_penalty="0.2")
    assert model.policy.action_penalty == 0.0 and model.policy.cem_config.n_samples == 64
    assert model.policy_kwargs == kwargs


def with_saved_policy_kwargs(path, **policy_kwargs) -> None:
    """Rewrite a saved model as an older sb3-qtopt saved it, with these options in its policy_kwargs."""
    data, params, variables = load_from_zip_file(path)
    data["policy_kwargs"] = {**data["policy_kwargs"], **policy_kwargs}
    save_to_zip_file(path, data=data, params=params, pytorch_variables=variables)


def test_a_model_saved_with_the_removed_options_at_their_defaults_still_loads(tmp_path):
    model = point_model()
    model.learn(100)
    env = PointGoalEnv(episode_length=10)
    observations = [env.reset(seed=seed)[0] for seed in range(4)]
    actions = [model.predict(obs, deterministic=True)[0] for obs in observations]
    model.save(tmp_path / "model.zip")
    old_defaults = dict(layer_norm=False, acting_snapshots=0, acting_snapshot_interval=5000, explore_with_snapshots=True)
    with_saved_policy_kwargs(tmp_path / "model.zip", **old_defaults)
    loaded = QTOpt.load(tmp_path / "model.zip", env=PointGoalEnv(episode_length=10))
    for obs, action in zip(observations, actions, strict=True):
        np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], action)
    loaded.learn(20)  # and trains on


@pytest.mark.parametrize("name, value", [("acting_snapshots", 2), ("layer_norm", True)])
def test_a_model_saved_with_a_removed_option_in_use_fails_naming_it(tmp_path, name, value):
    point_model().save(tmp_path / "model.zip")
    with_saved_policy_kwargs(tmp_path / "model.zip", **{name: value})
    with pytest.raises(ValueError, match=f"saved with {name}={value}, an option that sb3-qtopt .* no longer has"):
        QTOpt.load(tmp_path / "model.zip", env=PointGoalEnv(episode_length=10))


def test_an_unknown_policy_option_is_a_type_error():
    with pytest.raises(TypeError, match="unexpected keyword argument 'layer_norms'"):
        point_model(layer_norms=True)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(acting_snapshots=-1), "acting_snapshots"),
        (dict(layer_norm=1), "layer_norm"),
        (dict(normalize_observations="yes"), "normalize_observations"),
    ],
)
def test_bad_policy_settings_are_refused_by_name(kwargs, name):
    with pytest.raises((ValueError, TypeError), match=name):
        point_model(**kwargs)
