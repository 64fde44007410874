"""Q-networks of an ensemble evaluated together: one batched matrix product per hidden layer for all heads."""

from collections.abc import Sequence
from typing import Any

import torch as th
from stable_baselines3.common.policies import ContinuousCritic
from torch import nn
from torch.nn import functional as F

from sb3_qtopt.qtopt.cem import q_values_of_action_samples


def stackable(q_nets: Sequence[nn.Module]) -> bool:
    """
    Whether the heads can be evaluated as one batched MLP: two or more ``nn.Sequential`` of the same layout with
    a hidden layer, ``nn.Linear`` layers of the same shapes in the same places, parameter-free modules (activations)
    everywhere else.

    :param q_nets: The Q-networks.
    :return: ``True`` where :func:`ensemble_q_values` applies.
    """
    first = q_nets[0]
    if len(q_nets) < 2 or not isinstance(first, nn.Sequential) or len(first) < 2 or not isinstance(first[0], nn.Linear):
        return False
    for q_net in q_nets:
        if not isinstance(q_net, nn.Sequential) or len(q_net) != len(first):
            return False
        for module, reference in zip(q_net, first, strict=True):
            if type(module) is not type(reference):
                return False
            if isinstance(module, nn.Linear):
                if module.weight.shape != reference.weight.shape or module.bias is None:
                    return False
            elif next(module.parameters(), None) is not None or next(module.buffers(), None) is not None:
                return False
    return True


Layer = tuple[th.Tensor, th.Tensor] | list[nn.Linear] | nn.Module


def _stacked_layers(q_nets: Sequence[nn.Sequential], start: int = 0) -> list[Layer]:
    # Stacked every call (not cached) so that gradients reach each head's own parameters and in-place updates
    # (optimizer, Polyak, load_state_dict) are always seen; the copy is cheap next to the matrix products.
    layers: list[Layer] = []
    for index, module in enumerate(q_nets[0]):
        if index < start:
            continue
        if isinstance(module, nn.Linear) and module.out_features == 1:
            # A one-output layer is a matrix-vector product, which a batched product sums in another order: kept per
            # head, so that the values are bit for bit those of the modules (a CEM argmax would flip on near-ties).
            layers.append([q_net[index] for q_net in q_nets])
        elif isinstance(module, nn.Linear):
            weights = th.stack([q_net[index].weight for q_net in q_nets]).transpose(1, 2)  # (heads, in, out)
            biases = th.stack([q_net[index].bias for q_net in q_nets]).unsqueeze(1)  # (heads, 1, out)
            layers.append((weights, biases))
        else:
            layers.append(module)
    return layers


def _rest(layers: list[Layer], hidden: th.Tensor) -> th.Tensor:
    """The layers after the first on ``hidden`` ``(heads, rows, width)``."""
    for layer in layers:
        if isinstance(layer, tuple):
            weights, biases = layer
            hidden = th.baddbmm(biases, hidden, weights)
        elif isinstance(layer, list):
            hidden = th.stack([F.linear(rows, head.weight, head.bias) for rows, head in zip(hidden, layer, strict=True)])
        else:
            hidden = layer(hidden)
    return hidden


def ensemble_q_values(
    q_nets: Sequence[nn.Sequential], features: th.Tensor, actions: th.Tensor, batched: bool = True
) -> th.Tensor:
    """
    Q-values of every head for many actions per state, all heads in one batched product per hidden layer.

    As in :func:`~sb3_qtopt.qtopt.cem.q_values_of_action_samples`, the first layer's state columns are applied
    once per state. Heads that :func:`stackable` refuses are evaluated one by one.

    :param q_nets: The Q-networks (``nn.Sequential`` whose first module is the ``nn.Linear`` on ``[features, action]``).
    :param features: State features, ``(batch, features_dim)`` for all heads or ``(heads, batch, features_dim)``.
    :param actions: Candidate actions ``(batch, n, action_dim)``.
    :param batched: ``False``: one head at a time, as :func:`~sb3_qtopt.qtopt.cem.q_values_of_action_samples` does.
    :return: Q-values ``(heads, batch, n)``.
    """
    if not batched or not stackable(q_nets):
        per_head = features.unbind(0) if features.dim() == 3 else [features] * len(q_nets)
        return th.stack([q_values_of_action_samples(q_net, f, actions) for q_net, f in zip(q_nets, per_head, strict=True)])
    n_heads, (batch_size, n_actions, action_dim) = len(q_nets), actions.shape
    features_dim = features.shape[-1]
    (weights, biases), *layers = _stacked_layers(q_nets)
    if features.dim() == 2:
        features = features.expand(n_heads, -1, -1)
    state_part = th.baddbmm(biases, features, weights[:, :features_dim])  # (heads, batch, width)
    flat_actions = actions.reshape(1, batch_size * n_actions, action_dim).expand(n_heads, -1, -1)
    action_part = th.bmm(flat_actions, weights[:, features_dim:]).view(n_heads, batch_size, n_actions, -1)
    hidden = (state_part.unsqueeze(2) + action_part).view(n_heads, batch_size * n_actions, -1)
    return _rest(layers, hidden).view(n_heads, batch_size, n_actions)


def ensemble_forward(q_nets: Sequence[nn.Sequential], inputs: th.Tensor) -> th.Tensor:
    """
    Every head on the same inputs ``[features, action]``, in one batched product per hidden layer.

    :param q_nets: Q-networks that :func:`stackable` accepts.
    :param inputs: ``(batch, features_dim + action_dim)``.
    :return: Q-values ``(heads, batch, 1)``.
    """
    n_heads, first = len(q_nets), [q_net[0] for q_net in q_nets]
    # The first layer of all heads as one wide product on the shared inputs (its weight gradients are then bit for bit
    # the modules' ones, which a batched product on expanded inputs does not give for small inputs).
    weight, bias = th.cat([layer.weight for layer in first]), th.cat([layer.bias for layer in first])
    hidden = F.linear(inputs, weight, bias).view(inputs.shape[0], n_heads, -1).transpose(0, 1)
    return _rest(_stacked_layers(q_nets, start=1), hidden)


class QTOptCritic(ContinuousCritic):
    """
    SB3's ``ContinuousCritic`` (same modules and state-dict keys, ``qf0``, ``qf1``, ...) whose ``forward`` can evaluate
    all Q-networks in one batched product per hidden layer. Values and gradients are those of SB3's loop over the
    modules (bit for bit where the batched products round as the per-head ones do, as on the CPUs tested).

    :param args: Positional arguments of ``ContinuousCritic``.
    :param batched_heads: Evaluate the heads together (``False``: SB3's loop over the modules).
    :param kwargs: Keyword arguments of ``ContinuousCritic``.
    """

    def __init__(self, *args: Any, batched_heads: bool = True, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.batched_heads = batched_heads

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        if not self.batched_heads or not stackable(self.q_networks):
            return super().forward(obs, actions)
        with th.set_grad_enabled(not self.share_features_extractor):
            features = self.extract_features(obs, self.features_extractor)
        values = ensemble_forward(self.q_networks, th.cat([features, actions], dim=1))
        return tuple(values.unbind(0))
