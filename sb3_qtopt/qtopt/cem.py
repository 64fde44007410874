"""Batched cross-entropy method (CEM) maximiser over a box of continuous actions, optionally with one-hot discrete blocks."""

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch as th
from torch import nn
from torch.nn import functional as F

from sb3_qtopt.common.checks import check_float, check_int


@dataclass(frozen=True)
class CEMConfig:
    """
    Settings of one CEM search (Algorithm 1 of the paper).

    :param n_samples: Actions sampled per state and iteration.
    :param n_elites: Best samples kept to refit the Gaussian.
    :param n_iterations: Number of sample/refit rounds.
    :param init_std: Standard deviation of the first Gaussian (actions live in ``[-1, 1]``).
    :param min_std: Lower bound of the refitted standard deviation, so the search never collapses onto one point.
    :param uniform_mix: Weight of the uniform distribution mixed into each refitted categorical of a discrete block
        (hybrid actions), so that no choice's probability falls below ``uniform_mix / n_choices``.
    :param prefix: Prefix of the argument names in error messages (``"cem_"`` or ``"target_cem_"``).
    """

    n_samples: int = 64
    n_elites: int = 6
    n_iterations: int = 2
    init_std: float = 0.5
    min_std: float = 0.05
    uniform_mix: float = 0.1

    prefix: str = "cem_"

    def __post_init__(self) -> None:
        # Frozen dataclass: normalised values are written through object.__setattr__.
        p = self.prefix
        object.__setattr__(self, "n_samples", check_int(f"{p}samples", self.n_samples, minimum=1))
        object.__setattr__(self, "n_elites", check_int(f"{p}elites", self.n_elites, minimum=1))
        object.__setattr__(self, "n_iterations", check_int(f"{p}iterations", self.n_iterations, minimum=1))
        if self.n_elites > self.n_samples:
            raise ValueError(f"{p}elites must be in [1, {p}samples={self.n_samples}], got {self.n_elites}")
        object.__setattr__(self, "init_std", check_float("cem_init_std", self.init_std, low=0.0, low_open=True))
        object.__setattr__(self, "min_std", check_float("cem_min_std", self.min_std, low=0.0))
        object.__setattr__(self, "uniform_mix", check_float("cem_uniform_mix", self.uniform_mix, low=0.0, high=1.0))


# Maps candidate actions of shape (batch, n, action_dim) to scores of shape (batch, n).
ActionScorer = Callable[[th.Tensor], th.Tensor]


def cem_maximize(
    score: ActionScorer,
    batch_size: int,
    action_dim: int,
    config: CEMConfig,
    device: th.device | str = "cpu",
    noise: th.Tensor | None = None,
    candidates: th.Tensor | None = None,
    discrete_sizes: Sequence[int] = (),
) -> tuple[th.Tensor, th.Tensor]:
    """
    Maximise ``score`` over actions in ``[-1, 1]^action_dim`` for a whole batch of states at once.

    Every iteration scores ``batch_size * n_samples`` actions with a single call of ``score``. With ``discrete_sizes``
    (hybrid actions, see :class:`~sb3_qtopt.hybrid.HybridActionLayout`) the last ``sum(discrete_sizes)`` columns are
    one-hot blocks, each sampled from a categorical distribution refitted on the elites' choices.

    :param score: Function from candidate actions ``(batch, n, action_dim)`` to scores ``(batch, n)``.
    :param batch_size: Number of states.
    :param action_dim: Dimension of the action (continuous columns and one-hot blocks together).
    :param config: CEM settings.
    :param device: Device of the samples.
    :param noise: Optional fixed standard-normal noise ``(n_iterations, [batch,] n_samples, noise_dim)``, ``noise_dim``
        from :func:`cem_noise_dim` (``action_dim`` without discrete blocks; ``None``: fresh).
    :param candidates: Optional extra actions ``(batch, k, action_dim)`` scored in the first iteration (e.g. warm starts).
    :param discrete_sizes: Number of choices of each one-hot block at the end of the action (empty: all continuous).
    :return: The best action seen for each state ``(batch, action_dim)`` and its score ``(batch,)``.
    """
    if discrete_sizes:
        return _cem_maximize_hybrid(score, batch_size, action_dim, config, device, noise, candidates, tuple(discrete_sizes))
    mean = th.zeros(batch_size, 1, action_dim, device=device)
    std = th.full_like(mean, config.init_std)
    best_actions = th.zeros(batch_size, action_dim, device=device)
    best_scores = th.full((batch_size,), -th.inf, device=device)
    batch_index = th.arange(batch_size, device=device)
    for iteration in range(config.n_iterations):
        eps = th.randn(batch_size, config.n_samples, action_dim, device=device) if noise is None else noise[iteration]
        samples = (mean + std * eps).clamp_(-1.0, 1.0)
        if iteration == 0 and candidates is not None:
            samples = th.cat([samples, candidates.clamp(-1.0, 1.0)], dim=1)
        elites, best_actions, best_scores = _score_and_keep_best(
            score, samples, config.n_elites, batch_index, best_actions, best_scores
        )
        if iteration + 1 < config.n_iterations:
            mean = elites.mean(dim=1, keepdim=True)
            std = elites.std(dim=1, keepdim=True, unbiased=False).clamp_min(config.min_std)
    return best_actions, best_scores


def _score_and_keep_best(
    score: ActionScorer,
    samples: th.Tensor,
    n_elites: int,
    batch_index: th.Tensor,
    best_actions: th.Tensor,
    best_scores: th.Tensor,
) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """One CEM iteration's scoring: the elites ``(batch, n_elites, action_dim)`` and the best actions and scores so far."""
    elite_scores, elite_index = score(samples).topk(n_elites, dim=1)
    elites = samples[batch_index[:, None], elite_index]
    improved = elite_scores[:, 0] > best_scores
    best_scores = th.where(improved, elite_scores[:, 0], best_scores)
    best_actions = th.where(improved[:, None], elites[:, 0], best_actions)
    return elites, best_actions, best_scores


def cem_noise_dim(action_dim: int, discrete_sizes: Sequence[int] = ()) -> int:
    """
    Standard-normal numbers the CEM draws per sample: one per continuous column, one per discrete block.

    :param action_dim: Dimension of the action (continuous columns and one-hot blocks together).
    :param discrete_sizes: Number of choices of each one-hot block.
    :return: The last dimension of :func:`cem_maximize`'s ``noise``.
    """
    return action_dim - sum(discrete_sizes) + len(discrete_sizes)


def _one_hot_choices(probs: th.Tensor, uniforms: th.Tensor) -> th.Tensor:
    """One-hot samples ``(batch, n, k)`` of categoricals ``probs`` ``(batch, 1, k)`` by inverse CDF of ``uniforms``."""
    cdf = probs.cumsum(dim=-1)[..., :-1]
    index = (cdf < uniforms.unsqueeze(-1)).sum(dim=-1)
    return F.one_hot(index, probs.shape[-1]).to(probs.dtype)


def _cem_maximize_hybrid(
    score: ActionScorer,
    batch_size: int,
    action_dim: int,
    config: CEMConfig,
    device: th.device | str,
    noise: th.Tensor | None,
    candidates: th.Tensor | None,
    discrete_sizes: tuple[int, ...],
) -> tuple[th.Tensor, th.Tensor]:
    # Each discrete block gets its own categorical, refitted on the elites' choice frequencies (with a uniform share
    # mixed in so no choice dies out), rather than enumerating every combination of choices: the combinations grow as
    # a product (MultiBinary(8) alone has 256, more than the samples), while sampling keeps the cost at n_samples per
    # iteration, the same batched forward as the continuous search. With few choices (a gripper's two) every choice
    # is still drawn many times per iteration. One standard normal per block is drawn next to the continuous noise and
    # turned into a uniform (normal CDF), so that fixed noise makes the hybrid search deterministic as well.
    continuous_dim = action_dim - sum(discrete_sizes)
    if continuous_dim < 0:
        raise ValueError(f"discrete_sizes {discrete_sizes} need more than action_dim={action_dim} columns")
    mean = th.zeros(batch_size, 1, continuous_dim, device=device)
    std = th.full_like(mean, config.init_std)
    probs = [th.full((batch_size, 1, size), 1.0 / size, device=device) for size in discrete_sizes]
    starts = [continuous_dim + sum(discrete_sizes[:index]) for index in range(len(discrete_sizes))]
    best_actions = th.zeros(batch_size, action_dim, device=device)
    best_scores = th.full((batch_size,), -th.inf, device=device)
    batch_index = th.arange(batch_size, device=device)
    noise_dim = cem_noise_dim(action_dim, discrete_sizes)
    for iteration in range(config.n_iterations):
        eps = th.randn(batch_size, config.n_samples, noise_dim, device=device) if noise is None else noise[iteration]
        continuous = (mean + std * eps[..., :continuous_dim]).clamp_(-1.0, 1.0)
        uniforms = th.special.ndtr(eps[..., continuous_dim:])
        blocks = [_one_hot_choices(block_probs, uniforms[..., index]) for index, block_probs in enumerate(probs)]
        samples = th.cat([continuous, *blocks], dim=-1)
        if iteration == 0 and candidates is not None:
            samples = th.cat([samples, candidates.clamp(-1.0, 1.0)], dim=1)
        elites, best_actions, best_scores = _score_and_keep_best(
            score, samples, config.n_elites, batch_index, best_actions, best_scores
        )
        if iteration + 1 < config.n_iterations:
            if continuous_dim:  # a space of discrete parts only has no Gaussian to refit
                mean = elites[..., :continuous_dim].mean(dim=1, keepdim=True)
                std = elites[..., :continuous_dim].std(dim=1, keepdim=True, unbiased=False).clamp_min(config.min_std)
            for index, (start, size) in enumerate(zip(starts, discrete_sizes, strict=True)):
                counts = elites[..., start : start + size].sum(dim=1, keepdim=True)
                frequencies = counts / counts.sum(dim=-1, keepdim=True).clamp_min(1e-12)
                probs[index] = (1.0 - config.uniform_mix) * frequencies + config.uniform_mix / size
    return best_actions, best_scores


def uniform_actions(
    batch_size: int, n: int, action_dim: int, discrete_sizes: Sequence[int] = (), device: th.device | str = "cpu"
) -> th.Tensor:
    """
    Uniformly random actions: continuous columns uniform in ``[-1, 1]``, each one-hot block a uniform choice.

    :param batch_size: Number of states.
    :param n: Actions per state.
    :param action_dim: Dimension of the action (continuous columns and one-hot blocks together).
    :param discrete_sizes: Number of choices of each one-hot block at the end of the action.
    :param device: Device of the actions.
    :return: Actions ``(batch_size, n, action_dim)``.
    """
    continuous_dim = action_dim - sum(discrete_sizes)
    parts = [th.rand(batch_size, n, continuous_dim, device=device) * 2 - 1]
    for size in discrete_sizes:
        index = th.randint(size, (batch_size, n), device=device)
        parts.append(F.one_hot(index, size).float())
    return th.cat(parts, dim=-1)


def q_values_of_action_samples(q_net: nn.Sequential, features: th.Tensor, actions: th.Tensor) -> th.Tensor:
    """
    Evaluate an MLP ``Q([features, action])`` for many actions per state.

    The first linear layer is split into its state and action columns, so the state part is
    computed once per state instead of once per sample; the result equals
    ``q_net(th.cat([features, action], dim=-1))``.

    :param q_net: ``nn.Sequential`` whose first module is the ``nn.Linear`` on ``[features, action]``.
    :param features: State features ``(batch, features_dim)``.
    :param actions: Candidate actions ``(batch, n, action_dim)``.
    :return: Q-values ``(batch, n)``.
    """
    first = q_net[0]
    features_dim = features.shape[1]
    state_part = F.linear(features, first.weight[:, :features_dim], first.bias)
    hidden = state_part.unsqueeze(1) + F.linear(actions, first.weight[:, features_dim:])
    return q_net[1:](hidden).squeeze(-1)
