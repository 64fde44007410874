"""The Q-heads evaluated as one batched ensemble (``batched_heads=True``) give the numbers of SB3's loop over the modules.

The reference below is the module-loop code of the policy (one ``q_values_of_action_samples`` or ``q_net(...)`` call
per head). On the CPUs tested the values and gradients are bit for bit equal; the tolerance is float32 rounding (atol
1e-6, rtol 1e-5) because a batched product may sum in another order than one ``nn.Linear`` per head elsewhere.
"""

import copy

import pytest
import torch as th
from stable_baselines3.common.policies import ContinuousCritic
from torch import nn
from torch.nn import functional as F

from sb3_qtopt import QTOpt
from sb3_qtopt.qtopt.cem import cem_maximize, q_values_of_action_samples
from sb3_qtopt.qtopt.ensemble import QTOptCritic, ensemble_q_values, stackable
from sb3_qtopt.qtopt.policies import QTOptPolicy

FLOAT32 = dict(atol=1e-6, rtol=1e-5)


def loop_cem_argmax(policy: QTOptPolicy, critic, features, config, candidates=None, bfloat16=False, heads=None):
    """Today's ``cem_argmax``: the heads scored one module at a time."""
    q_nets = critic.q_networks if heads else critic.q_networks[:1]

    def score(actions):
        with th.autocast(features.device.type, dtype=th.bfloat16, enabled=bfloat16):
            values = th.stack([q_values_of_action_samples(q_net, features, actions) for q_net in q_nets]).float()
        return values.min(dim=0).values if heads == "min" else values.mean(dim=0)

    return cem_maximize(score, features.shape[0], policy.action_dim, config, features.device, candidates=candidates)


def loop_target_q_values(policy: QTOptPolicy, next_obs, candidates=None) -> th.Tensor:
    """Today's ``target_q_values``: Polyak heads one by one, the lagged critic through SB3's ``forward``."""
    target_features = policy.critic_target.extract_features(next_obs, policy.critic_target.features_extractor)
    next_actions, _ = loop_cem_argmax(
        policy, policy.critic_target, target_features, policy.target_cem_config, candidates, policy.target_bfloat16
    )
    chosen = next_actions[:, None, :]
    polyak = th.stack(
        [q_values_of_action_samples(q_net, target_features, chosen) for q_net in policy.critic_target.q_networks], dim=1
    ).mean(dim=1)
    lagged = th.cat(ContinuousCritic.forward(policy.critic_lagged, next_obs, next_actions), dim=1).mean(dim=1, keepdim=True)
    return th.minimum(polyak, lagged)


@pytest.fixture(scope="module")
def trained() -> tuple[QTOpt, object]:
    # Three heads; the Polyak target drifts from the online critic and the lagged one stays at the first weights, so the
    # three networks differ; observations are normalised, so every network has its own features as well.
    model = QTOpt(
        "MlpPolicy",
        "Pendulum-v1",
        buffer_size=1000,
        learning_starts=100,
        batch_size=64,
        tau=0.05,
        lagged_target_interval=10_000,
        policy_kwargs=dict(net_arch=[32, 32], n_critics=3, normalize_observations=True, batched_heads=True),
        seed=0,
    )
    model.learn(300)
    batch = model.replay_buffer.sample(64, env=model._vec_normalize_env)
    return model, batch


def test_critics_are_the_batched_ensemble(trained, tmp_path):
    model, _ = trained
    for name in ("critic", "critic_target", "critic_lagged"):
        critic = getattr(model.policy, name)
        assert isinstance(critic, QTOptCritic) and critic.batched_heads and stackable(critic.q_networks)
    # an option, off by default, kept by save/load
    assert not QTOpt("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8])).policy.critic.batched_heads
    model.save(tmp_path / "model")
    assert QTOpt.load(tmp_path / "model").policy.critic_lagged.batched_heads
    # the parameter layout (and so saved models' and weight snapshots' state-dict keys) is SB3's
    assert "qf2.4.weight" in model.policy.critic.state_dict()
    target, lagged = model.policy.critic_target.state_dict(), model.policy.critic_lagged.state_dict()
    assert not th.equal(target["qf0.0.weight"], lagged["qf0.0.weight"])


@pytest.mark.parametrize("bfloat16", [False, True])
@pytest.mark.parametrize("with_candidates", [False, True])
def test_td_targets_equal_the_module_loop(trained, bfloat16, with_candidates):
    model, batch = trained
    model.policy.target_cem_bfloat16 = bfloat16
    candidates = batch.actions[:, None, :] if with_candidates else None
    try:
        with th.no_grad():
            th.manual_seed(1)
            expected = loop_target_q_values(model.policy, batch.next_observations, candidates)
            th.manual_seed(1)
            values = model.policy.target_q_values(batch.next_observations, candidates)
    finally:
        model.policy.target_cem_bfloat16 = None
    assert values.shape == expected.shape == (64, 1)
    th.testing.assert_close(values, expected, **FLOAT32)
    # and the TD targets built from them, with the algorithm's own candidates
    th.manual_seed(2)
    targets = model.td_target(batch)
    th.manual_seed(2)
    next_actions = getattr(batch, "next_actions", None)
    with th.no_grad():
        next_values = loop_target_q_values(
            model.policy, batch.next_observations, None if next_actions is None else next_actions[:, None, :]
        )
    expected_targets = batch.rewards + (1 - batch.dones) * model.gamma * next_values
    if model.target_bounds is not None:
        expected_targets = expected_targets.clamp(*model.target_bounds)
    th.testing.assert_close(targets, expected_targets, **FLOAT32)


@pytest.mark.parametrize("heads", ["mean", "min"])
def test_acting_on_several_heads_equals_the_module_loop(trained, heads):
    model, batch = trained
    policy = model.policy
    features = policy.critic.extract_features(batch.observations, policy.critic.features_extractor)
    with th.no_grad():
        th.manual_seed(3)
        expected = loop_cem_argmax(policy, policy.critic, features, policy.cem_config, heads=heads)
        th.manual_seed(3)
        actions, scores = policy.cem_argmax(policy.critic, batch.observations, policy.cem_config, heads=heads)
    th.testing.assert_close(actions, expected[0], **FLOAT32)
    th.testing.assert_close(scores, expected[1], **FLOAT32)


def test_critic_loss_gradients_equal_the_module_loop(trained):
    model, batch = trained
    critic = copy.deepcopy(model.policy.critic)
    critic.set_training_mode(False)  # the normalisation statistics stay as they are between the two forwards
    target_q = th.randn(64, 1)

    def gradients(forward) -> tuple[list[th.Tensor], dict[str, th.Tensor]]:
        critic.zero_grad(set_to_none=True)
        current_q = forward(critic, batch.observations, batch.actions)
        sum(F.mse_loss(q, target_q) for q in current_q).backward()
        return list(current_q), {name: param.grad.clone() for name, param in critic.named_parameters()}

    values, grads = gradients(QTOptCritic.forward)
    expected_values, expected_grads = gradients(ContinuousCritic.forward)
    assert len(values) == 3 and values[0].shape == (64, 1)
    for value, expected in zip(values, expected_values, strict=True):
        th.testing.assert_close(value, expected, **FLOAT32)
    # every parameter's gradient, the heads' own and none missing
    assert grads.keys() == expected_grads.keys() and len(grads) == 3 * 6
    for name, grad in grads.items():
        th.testing.assert_close(grad, expected_grads[name], **FLOAT32, msg=lambda message, name=name: f"{name}: {message}")
    # and the gradient step itself: the same weights after one Adam step
    reference = copy.deepcopy(model)
    reference.critic.forward = lambda obs, actions: ContinuousCritic.forward(reference.critic, obs, actions)
    stepped = copy.deepcopy(model)
    stepped.gradient_step(batch, target_q)
    reference.gradient_step(batch, target_q)
    for name, param in stepped.policy.state_dict().items():
        th.testing.assert_close(param, reference.policy.state_dict()[name], **FLOAT32)


def test_heads_of_other_layouts_are_scored_one_by_one():
    # a head with another width cannot be stacked: the values are the per-head ones all the same
    heads = [
        nn.Sequential(nn.Linear(5, 8), nn.ReLU(), nn.Linear(8, 1)),
        nn.Sequential(nn.Linear(5, 4), nn.Tanh(), nn.Linear(4, 1)),
    ]
    features, actions = th.randn(3, 3), th.rand(3, 7, 2) * 2 - 1
    assert not stackable(heads) and stackable(heads[:1] * 2)
    expected = th.stack([q_values_of_action_samples(head, features, actions) for head in heads])
    th.testing.assert_close(ensemble_q_values(heads, features, actions), expected)
