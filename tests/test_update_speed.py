"""Speed levers of the update that must not change what it computes (or change it only within bfloat16 rounding)."""

import copy

import torch as th
from stable_baselines3.common.utils import polyak_update

from sb3_qtopt import QTOpt
from sb3_qtopt.qtopt.targets import foreach_polyak_update


def test_foreach_polyak_update_gives_sb3s_weights_bit_for_bit():
    generator = th.Generator().manual_seed(0)
    params = [th.randn(7, 5, generator=generator), th.randn(5, generator=generator)]
    expected = [th.randn(7, 5, generator=generator), th.randn(5, generator=generator)]
    targets = [tensor.clone() for tensor in expected]
    polyak_update(params, expected, 0.05)
    foreach_polyak_update(params, targets, 0.05)
    assert all(th.equal(a, b) for a, b in zip(expected, targets, strict=True))


def test_the_critic_optimiser_takes_the_multi_tensor_path_unless_told_otherwise():
    model = QTOpt("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8]))
    assert model.critic.optimizer.defaults["foreach"] is True
    model = QTOpt("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8], optimizer_kwargs=dict(foreach=False)))
    assert model.critic.optimizer.defaults["foreach"] is False


def trained_pair():
    kwargs = dict(learning_starts=100, batch_size=64, policy_kwargs=dict(net_arch=[32, 32]), seed=0)
    model = QTOpt("MlpPolicy", "Pendulum-v1", **kwargs)
    model.learn(300)
    fast = copy.deepcopy(model)
    fast.policy.update_bfloat16 = True
    return model, fast


def test_bfloat16_updates_stay_within_bfloat16_rounding_of_float32_and_keep_float32_weights():
    model, fast = trained_pair()
    data = model.replay_buffer.sample(64, env=None)
    th.manual_seed(1)
    target = model.td_target(data)
    th.manual_seed(1)
    fast_target = fast.td_target(data)
    assert fast_target.dtype == th.float32
    # The same CEM noise, and the target CEM in bfloat16 on both where the CPU has it: the chosen actions agree, the final
    # scoring differs by bfloat16 rounding only (8 bits of mantissa: well under 2% of the values' scale).
    scale = target.abs().mean()
    assert (fast_target - target).abs().max() < 0.02 * scale + 1e-3
    stats, fast_stats = model.gradient_step(data, target), fast.gradient_step(data, target)
    assert abs(fast_stats["critic_loss"] - stats["critic_loss"]) < 0.05 * stats["critic_loss"] + 1e-4
    assert all(param.dtype == th.float32 for param in fast.critic.parameters())
    moved = [(a - b).abs().max().item() for a, b in zip(model.critic.parameters(), fast.critic.parameters(), strict=True)]
    assert max(moved) < 1e-2  # one Adam step moves a weight by about the learning rate


def test_bfloat16_updates_are_saved_with_the_model(tmp_path):
    model = QTOpt("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8], update_bfloat16=True))
    model.save(tmp_path / "model")
    assert QTOpt.load(tmp_path / "model").policy.update_bfloat16 is True
