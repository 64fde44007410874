"""Policies for QT-Opt: an ensemble of Q-networks whose greedy action is found by CEM."""

import dataclasses
import functools
import inspect
import warnings
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy, ContinuousCritic
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    CombinedExtractor,
    FlattenExtractor,
    NatureCNN,
)
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_qtopt.common.checks import check_bool, check_float, check_int
from sb3_qtopt.hybrid.spaces import HybridActionLayout, hybrid_layout_or_none
from sb3_qtopt.qtopt.cem import CEMConfig, cem_maximize, cem_noise_dim, q_values_of_action_samples
from sb3_qtopt.qtopt.ensemble import QTOptCritic, ensemble_q_values
from sb3_qtopt.qtopt.normalization import NormalizedExtractor
from sb3_qtopt.qtopt.settings import policy_defaults
from sb3_qtopt.version import __version__


def critic_net_arch(net_arch: list[int] | dict[str, list[int]] | None) -> list[int]:
    """
    Hidden layer sizes of the Q-networks from a ``net_arch`` given as a list or SAC-style dict.

    :param net_arch: ``None`` (``[256, 256]``), a list of ints, or ``dict(qf=[...], pi=[...])``.
    :return: The Q-network hidden layer sizes.
    """
    if net_arch is None:
        return [256, 256]
    if isinstance(net_arch, dict):
        unknown = set(net_arch) - {"qf", "pi"}
        if unknown or "qf" not in net_arch:
            raise ValueError(f"net_arch as a dict needs a 'qf' key (and at most 'pi'), got keys {sorted(net_arch)}")
        if "pi" in net_arch:
            warnings.warn("QT-Opt has no actor network: net_arch['pi'] is not used, the Q-networks use net_arch['qf']")
        net_arch = net_arch["qf"]
    if not isinstance(net_arch, (list, tuple)) or not all(
        isinstance(size, (int, np.integer)) and not isinstance(size, bool) and size > 0 for size in net_arch
    ):
        raise ValueError(f"net_arch must be a list of positive ints (or dict(qf=[...])), got {net_arch!r}")
    return [int(size) for size in net_arch]


ACTION_HEADS = ("first", "mean", "min")

# Options that the policy no longer has, with the value that left the policy as it is now. A model saved
# with that value still loads (the value is ignored); any other value is refused, since the policy it describes no
# longer exists.
REMOVED_OPTIONS: dict[str, Any] = {
    "layer_norm": False,
    "acting_snapshots": 0,
    "acting_snapshot_interval": 5000,
    "explore_with_snapshots": True,
}


def check_removed_options(options: dict[str, Any]) -> None:
    """
    Accept the removed options of an older saved model where they keep their old default, refuse them otherwise.

    :param options: Keyword arguments that ``QTOptPolicy`` does not take.
    :raises ValueError: For a removed option with another value than its old default.
    :raises TypeError: For an option the policy never had.
    """
    for name in options:
        if name not in REMOVED_OPTIONS:
            raise TypeError(f"QTOptPolicy.__init__() got an unexpected keyword argument {name!r}")
    for name, value in options.items():
        # interval and exploration flag only mattered with snapshots: any value is harmless without them
        harmless = name in ("acting_snapshot_interval", "explore_with_snapshots") and not options.get("acting_snapshots")
        if value != REMOVED_OPTIONS[name] and not harmless:
            raise ValueError(
                f"This model was saved with {name}={value!r}, an option that sb3-qtopt {__version__} no longer has (its "
                f"results did not support it): load it with the sb3-qtopt version that saved it, or train again without it"
            )


def foreach_by_default(optimizer_class: type[th.optim.Optimizer], kwargs: dict[str, Any]) -> dict[str, Any]:
    """
    ``kwargs`` with ``foreach=True`` unless given, for optimisers that take it.

    PyTorch's default is the per-parameter loop on a CPU; the multi-tensor update gives the same weights in fewer calls.

    :param optimizer_class: The optimiser class.
    :param kwargs: Its keyword arguments, as given by the user.
    :return: The keyword arguments to build it with.
    """
    if "foreach" in kwargs or "fused" in kwargs or "foreach" not in inspect.signature(optimizer_class).parameters:
        return kwargs
    return {**kwargs, "foreach": True}


@functools.lru_cache
def native_bfloat16(device: th.device) -> bool:
    """
    Whether ``device`` computes bfloat16 matrix products natively, so that bfloat16 scoring is faster than float32.

    :param device: The device.
    :return: CUDA: ``torch.cuda.is_bf16_supported()``; CPU: AVX512-BF16 or AMX present; else ``False``.
    """
    # Cached: asked at every target computation, and the answer never changes for a device
    if device.type == "cuda":
        return th.cuda.is_bf16_supported()
    if device.type == "cpu":
        return bool(th.cpu._is_avx512_bf16_supported() or th.cpu._is_amx_tile_supported())
    return False


class QTOptPolicy(BasePolicy):
    """
    Policy class for QT-Opt.

    It holds the online critics, their Polyak-averaged target copy and a lagged target copy
    (hard-updated by the algorithm). Actions are the CEM maximiser of the first Q-network; actions
    live in ``[-1, 1]`` internally and are rescaled to the action space by ``predict()``.

    A hybrid action space (a ``Dict`` or ``Tuple`` of ``Box`` and discrete parts) is searched and scored as its flat
    form (:class:`~sb3_qtopt.hybrid.HybridActionLayout`: continuous columns, then one-hot blocks); ``predict()``
    returns elements of the space (a list of them, one per env, for a batch of observations).

    :param observation_space: Observation space.
    :param action_space: Action space (a bounded ``Box``, or a ``Dict``/``Tuple`` of bounded ``Box``, ``Discrete``,
        ``MultiDiscrete`` and ``MultiBinary`` parts).
    :param lr_schedule: Learning rate schedule (could be constant).
    :param net_arch: Hidden layer sizes of each Q-network (a list, or SAC-style ``dict(qf=[...])``).
    :param activation_fn: Activation function.
    :param features_extractor_class: Features extractor to use.
    :param features_extractor_kwargs: Keyword arguments to pass to the features extractor.
    :param normalize_images: Whether to normalize images or not, dividing by 255.0.
    :param optimizer_class: The optimizer to use.
    :param optimizer_kwargs: Additional keyword arguments, excluding the learning rate, to pass to the optimizer.
    :param n_critics: Number of Q-networks in the ensemble.
    :param cem_samples: CEM samples per state and iteration when acting.
    :param cem_elites: CEM elites when acting.
    :param cem_iterations: CEM iterations when acting.
    :param cem_init_std: Standard deviation of the first CEM Gaussian.
    :param cem_min_std: Minimum standard deviation of the CEM Gaussian.
    :param target_cem_samples: CEM samples for the Bellman targets (``None``: ``cem_samples``).
    :param target_cem_elites: CEM elites for the Bellman targets (``None``: ``cem_elites``).
    :param target_cem_iterations: CEM iterations for the Bellman targets (``None``: ``cem_iterations``).
    :param target_cem_bfloat16: Score the target CEM samples under bfloat16 autocast (the chosen value stays float32);
        ``None``: where the device computes bfloat16 natively (see :func:`native_bfloat16`).
    :param action_heads: Which online Q-heads the acting CEM maximises: ``"first"``, their ``"mean"`` or ``"min"``
        (``None``: by task, as ``normalize_observations`` and ``action_penalty``: the object-task recipe's ``"mean"``,
        ``True``, ``0.2`` for a goal-conditioned observation space, else ``"first"``, ``False``, ``0.0``;
        ``sb3_qtopt.qtopt.settings.policy_defaults``).
    :param normalize_observations: Normalise the critics' inputs (observation and goals) by their running mean and
        std, clipped to ``[-5, 5]``, as the HER reference code does.
    :param action_penalty: The acting CEM maximises ``Q(s, a) - action_penalty * |a|^2``, so that of near-equal
        actions the gentler one is taken (0: the plain argmax); the Bellman targets keep the plain one.
    :param batched_heads: Evaluate the Q-heads of a critic, and the Polyak and lagged heads that score the target action,
        in one batched product per hidden layer instead of one module at a time (the same values and gradients). Off
        by default: on a CPU it is slower than the module loop (docs/lab/speed.md).
    :param update_bfloat16: Compute the products of the critic loss (forward and backward) and the targets' final
        scoring under bfloat16 autocast; weights, optimiser state, losses and targets stay float32.
    :param removed_options: Options of older versions (``REMOVED_OPTIONS``), which their saved models may hold: ignored
        at their old default, refused otherwise.
    """

    critic: QTOptCritic
    critic_target: QTOptCritic
    critic_lagged: QTOptCritic

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        n_critics: int = 2,
        cem_samples: int = 64,
        cem_elites: int = 6,
        cem_iterations: int = 2,
        cem_init_std: float = 0.5,
        cem_min_std: float = 0.05,
        target_cem_samples: int | None = 16,
        target_cem_elites: int | None = 4,
        target_cem_iterations: int | None = 1,
        target_cem_bfloat16: bool | None = None,
        action_heads: str | None = None,
        normalize_observations: bool | None = None,
        action_penalty: float | None = None,
        batched_heads: bool = False,
        update_bfloat16: bool = False,
        **removed_options: Any,
    ):
        check_removed_options(removed_options)
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            squash_output=True,
            normalize_images=normalize_images,
        )
        self.net_arch = critic_net_arch(net_arch)
        self.activation_fn = activation_fn
        self.n_critics = check_int("n_critics", n_critics, minimum=1)
        self.cem_config = CEMConfig(cem_samples, cem_elites, cem_iterations, cem_init_std, cem_min_std)
        self.target_cem_config = CEMConfig(
            cem_samples if target_cem_samples is None else target_cem_samples,
            cem_elites if target_cem_elites is None else target_cem_elites,
            cem_iterations if target_cem_iterations is None else target_cem_iterations,
            cem_init_std,
            cem_min_std,
            prefix="target_cem_",
        )
        self.target_cem_bfloat16 = target_cem_bfloat16
        self._warned_slow_bfloat16 = False
        given = dict(action_heads=action_heads, normalize_observations=normalize_observations, action_penalty=action_penalty)
        options = {**policy_defaults(observation_space), **{name: value for name, value in given.items() if value is not None}}
        action_heads, normalize_observations = options["action_heads"], options["normalize_observations"]
        action_penalty = options["action_penalty"]
        if action_heads not in ACTION_HEADS:
            raise ValueError(f"action_heads must be one of {ACTION_HEADS}, got {action_heads!r}")
        self.action_heads = action_heads
        self.normalize_observations = check_bool("normalize_observations", normalize_observations)
        self.action_penalty = check_float("action_penalty", action_penalty, low=0.0)
        self.batched_heads = check_bool("batched_heads", batched_heads)
        self.update_bfloat16 = check_bool("update_bfloat16", update_bfloat16)
        self.action_layout: HybridActionLayout | None = hybrid_layout_or_none(action_space)
        # The critics take the flat action: a Box as SB3 stores it, a hybrid space as its layout's flat Box.
        self.critic_action_space = action_space if self.action_layout is None else self.action_layout.flat_space
        # Multi-dimensional boxes are searched flat, as SB3's critics and buffers store them.
        self.action_dim = int(np.prod(self.critic_action_space.shape))
        self.discrete_sizes = () if self.action_layout is None else self.action_layout.block_sizes
        self._build(lr_schedule)

    def _build(self, lr_schedule: Schedule) -> None:
        self.critic = self.make_critic()
        self.critic_target = self.make_critic()
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic_lagged = self.make_critic()
        self.critic_lagged.load_state_dict(self.critic.state_dict())
        self.critic_target.set_training_mode(False)
        self.critic_lagged.set_training_mode(False)
        self.critic.optimizer = self.optimizer_class(
            self.critic.parameters(),
            lr=lr_schedule(1),  # type: ignore[call-arg]
            **foreach_by_default(self.optimizer_class, self.optimizer_kwargs),
        )
        self.register_buffer("cem_fixed_noise", self._fixed_noise())

    def _fixed_noise(self) -> th.Tensor:
        """
        Noise of the deterministic acting CEM, drawn from a fixed seed.

        Fixed noise makes deterministic actions a pure function of the observation (reproducible across calls and
        after save/load), while exploration draws fresh noise.

        :return: Standard-normal noise ``(cem_iterations, cem_samples, noise_dim)``, ``noise_dim`` the action dimension
            for a ``Box`` (see :func:`~sb3_qtopt.qtopt.cem.cem_noise_dim` for hybrid actions).
        """
        generator = th.Generator().manual_seed(0)
        config = self.cem_config
        noise_dim = cem_noise_dim(self.action_dim, self.discrete_sizes)
        return th.randn(config.n_iterations, config.n_samples, noise_dim, generator=generator)

    def set_acting(
        self,
        cem_samples: int | None = None,
        cem_elites: int | None = None,
        cem_iterations: int | None = None,
        action_heads: str | None = None,
        action_penalty: float | None = None,
    ) -> None:
        """
        Change how the greedy action is searched for; the Q-networks and the target CEM stay as they are.

        :param cem_samples: CEM samples per state and iteration when acting (``None``: unchanged).
        :param cem_elites: CEM elites when acting (``None``: unchanged).
        :param cem_iterations: CEM iterations when acting (``None``: unchanged).
        :param action_heads: ``"first"``, ``"mean"`` or ``"min"`` of the online Q-heads (``None``: unchanged).
        :param action_penalty: Weight of ``|a|^2`` subtracted from the acting scores (``None``: unchanged).
        """
        if action_heads is not None and action_heads not in ACTION_HEADS:
            raise ValueError(f"action_heads must be one of {ACTION_HEADS}, got {action_heads!r}")
        if action_penalty is not None:
            action_penalty = check_float("action_penalty", action_penalty, low=0.0)
        changes = dict(n_samples=cem_samples, n_elites=cem_elites, n_iterations=cem_iterations)
        self.cem_config = dataclasses.replace(
            self.cem_config, **{field: value for field, value in changes.items() if value is not None}
        )
        if action_heads is not None:
            self.action_heads = action_heads
        if action_penalty is not None:
            self.action_penalty = action_penalty
        self.cem_fixed_noise = self._fixed_noise().to(self.cem_fixed_noise.device)

    def make_critic(self) -> QTOptCritic:
        """
        Create one Q-network ensemble with its own features extractor.

        :return: The critic.
        """
        features_extractor = self.make_features_extractor()
        if self.normalize_observations:
            features_extractor = NormalizedExtractor(self.observation_space, features_extractor)
        critic = QTOptCritic(
            self.observation_space,
            self.critic_action_space,
            net_arch=self.net_arch,
            features_extractor=features_extractor,
            features_dim=features_extractor.features_dim,
            activation_fn=self.activation_fn,
            normalize_images=self.normalize_images,
            n_critics=self.n_critics,
            # No actor trains the features: the critic loss must reach the extractor.
            share_features_extractor=False,
            batched_heads=self.batched_heads,
        )
        return critic.to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        target = self.target_cem_config
        data.update(
            dict(
                net_arch=self.net_arch,
                activation_fn=self.activation_fn,
                n_critics=self.n_critics,
                cem_samples=self.cem_config.n_samples,
                cem_elites=self.cem_config.n_elites,
                cem_iterations=self.cem_config.n_iterations,
                cem_init_std=self.cem_config.init_std,
                cem_min_std=self.cem_config.min_std,
                target_cem_samples=target.n_samples,
                target_cem_elites=target.n_elites,
                target_cem_iterations=target.n_iterations,
                target_cem_bfloat16=self.target_bfloat16,
                action_heads=self.action_heads,
                action_penalty=self.action_penalty,
                normalize_observations=self.normalize_observations,
                batched_heads=self.batched_heads,
                update_bfloat16=self.update_bfloat16,
                lr_schedule=self._dummy_schedule,  # not needed to load the policy alone
                optimizer_class=self.optimizer_class,
                optimizer_kwargs=self.optimizer_kwargs,
                features_extractor_class=self.features_extractor_class,
                features_extractor_kwargs=self.features_extractor_kwargs,
            )
        )
        return data

    def cem_argmax(
        self,
        critic: ContinuousCritic,
        obs: PyTorchObs,
        config: CEMConfig,
        deterministic: bool = False,
        candidates: th.Tensor | None = None,
        bfloat16: bool = False,
        features: th.Tensor | None = None,
        heads: str | None = None,
        action_penalty: float = 0.0,
    ) -> tuple[th.Tensor, th.Tensor]:
        """
        Greedy action of ``critic``'s first Q-network, found by CEM for a batch of observations.

        :param critic: The critic to maximise (online, target or lagged).
        :param obs: Batch of (preprocessed-by-``obs_to_tensor``) observations.
        :param config: CEM settings.
        :param deterministic: Use the fixed noise (only with the acting settings).
        :param candidates: Optional extra candidate actions ``(batch, k, action_dim)``.
        :param bfloat16: Score the samples under bfloat16 autocast (scores are returned in float32).
        :param features: ``critic``'s features of ``obs`` if the caller already has them.
        :param heads: ``None`` scores with the first Q-network, ``"mean"``/``"min"`` combine all of them.
        :param action_penalty: Weight of ``|a|^2`` subtracted from the Q-values before maximising (continuous columns only).
        :return: Actions in ``[-1, 1]`` ``(batch, action_dim)`` and their scores ``(batch,)`` (Q-values less the penalty).
        """
        if features is None:
            features = critic.extract_features(obs, critic.features_extractor)
        # The state features are extracted once, outside the CEM iterations
        q_nets = critic.q_networks if heads else critic.q_networks[:1]
        device_type = features.device.type
        # One-hot blocks add the same |a|^2 to every sample: the penalty is on the continuous columns
        continuous_dim = self.action_dim - sum(self.discrete_sizes)

        def score(actions: th.Tensor) -> th.Tensor:
            with th.autocast(device_type, dtype=th.bfloat16, enabled=bfloat16):
                values = ensemble_q_values(q_nets, features, actions, batched=self.batched_heads).float()
            combined = values.min(dim=0).values if heads == "min" else values.mean(dim=0)
            if not action_penalty:
                return combined
            penalised = actions[..., :continuous_dim] if self.discrete_sizes else actions
            return combined - action_penalty * penalised.square().sum(dim=-1)

        return cem_maximize(
            score,
            batch_size=features.shape[0],
            action_dim=self.action_dim,
            config=config,
            device=features.device,
            noise=self.cem_fixed_noise if deterministic else None,
            candidates=candidates,
            discrete_sizes=self.discrete_sizes,
        )

    def predict_flat(
        self, observation: np.ndarray | dict[str, np.ndarray], deterministic: bool = False
    ) -> tuple[np.ndarray, bool]:
        """
        The CEM action in QT-Opt's internal form (in ``[-1, 1]``; hybrid: continuous columns then one-hot blocks).

        :param observation: One observation or a batch of them (as ``predict()`` takes them).
        :param deterministic: Use the fixed CEM noise.
        :return: Flat actions ``(batch, action_dim)`` and whether ``observation`` was a batch.
        """
        if isinstance(observation, tuple) and len(observation) == 2 and isinstance(observation[1], dict):
            raise ValueError(
                "predict() got an (observation, info) tuple: pass the observation alone (`obs, info = env.reset()` is "
                "Gymnasium's API, `obs = vec_env.reset()` SB3's VecEnv API)"
            )
        self.set_training_mode(False)
        obs_tensor, vectorized_env = self.obs_to_tensor(observation)
        with th.no_grad():
            actions = self._predict(obs_tensor, deterministic=deterministic)
        return actions.cpu().numpy().reshape(-1, self.action_dim), vectorized_env

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[Any, tuple[np.ndarray, ...] | None]:
        """
        The CEM action for an observation, in the action space (SB3's ``predict``).

        :param observation: The input observation (or a batch of them).
        :param state: Unused (no recurrent policy).
        :param episode_start: Unused (no recurrent policy).
        :param deterministic: Use the fixed CEM noise.
        :return: The action(s) and the (unused) state; a hybrid space gives one element of the space (dict or tuple) for
            one observation, a list of them (one per env, what a ``VecEnv`` steps with) for a batch.
        """
        if self.action_layout is None:
            return super().predict(observation, state, episode_start, deterministic)
        flat, vectorized_env = self.predict_flat(observation, deterministic)
        actions = self.action_layout.from_flat(flat)
        return (actions if vectorized_env else actions[0]), state

    def forward(self, obs: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self._predict(obs, deterministic=deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        heads = None if self.action_heads == "first" else self.action_heads
        actions, _ = self.cem_argmax(
            self.critic,
            observation,
            self.cem_config,
            deterministic=deterministic,
            heads=heads,
            action_penalty=self.action_penalty,
        )
        return actions

    @property
    def target_bfloat16(self) -> bool:
        """Whether the target CEM scores under bfloat16: ``target_cem_bfloat16``, or by device where it is ``None``."""
        if self.target_cem_bfloat16 is None:
            return native_bfloat16(self.device)
        if self.target_cem_bfloat16 and not self._warned_slow_bfloat16 and not native_bfloat16(self.device):
            self._warned_slow_bfloat16 = True
            warnings.warn(
                f"target_cem_bfloat16=True on {self.device}, which has no native bfloat16: the target CEM runs slower "
                "than in float32 (1.7x slower on a CPU without AVX512-BF16/AMX). Leave it None to choose by device",
                stacklevel=2,
            )
        return self.target_cem_bfloat16

    def predict_value(self, obs: PyTorchObs) -> th.Tensor:
        """
        State value ``V(s) = min_i Q_i(s, a*)`` at a CEM action ``a*`` of the online critic.

        Used by HGG to score thousands of candidate goals at once, so the search uses the cheaper target
        CEM settings (and bfloat16 scoring when ``target_bfloat16``); the value itself is float32.

        :param obs: Batch of observations as returned by ``obs_to_tensor()``.
        :return: Values ``(batch,)``.
        """
        with th.no_grad():
            actions, _ = self.cem_argmax(self.critic, obs, self.target_cem_config, bfloat16=self.target_bfloat16)
            q_values = th.cat(self.critic(obs, actions), dim=1)
        return q_values.min(dim=1).values

    def target_q_values(self, next_obs: PyTorchObs, candidates: th.Tensor | None = None) -> th.Tensor:
        """
        Clipped double-Q estimate of ``max_a Q(s', a)`` (Equation 4).

        The action is the CEM maximiser of the Polyak target network; its value is the minimum of the
        Polyak target's and the lagged target's estimates, each the mean over its ``n_critics`` heads.

        :param next_obs: Batch of next observations.
        :param candidates: Optional actions ``(batch, k, action_dim)`` scored next to the samples (the data's next actions).
        :return: Next-state values ``(batch, 1)``.
        """
        target_features = self.critic_target.extract_features(next_obs, self.critic_target.features_extractor)
        next_actions, _ = self.cem_argmax(
            self.critic_target,
            next_obs,
            self.target_cem_config,
            candidates=candidates,
            bfloat16=self.target_bfloat16,
            features=target_features,
        )
        # Each network's estimate averages its heads; the clipped double-Q minimum is taken between the
        # two networks. A minimum over every head of both was measured to drive PickAndPlace values
        # below the -1 / (1 - gamma) floor of the sparse reward.
        with th.autocast(target_features.device.type, dtype=th.bfloat16, enabled=self.update_bfloat16):
            polyak, lagged = self._target_estimates(next_obs, target_features, next_actions)
        return th.minimum(polyak.float(), lagged.float())

    def _target_estimates(
        self, next_obs: PyTorchObs, target_features: th.Tensor, next_actions: th.Tensor
    ) -> tuple[th.Tensor, th.Tensor]:
        """The Polyak target's and the lagged target's estimates at ``next_actions``, each the mean of its heads."""
        # The target's features are reused from the search instead of being extracted a second time.
        if not self.batched_heads:
            chosen = next_actions[:, None, :]
            polyak = th.stack(
                [q_values_of_action_samples(q_net, target_features, chosen) for q_net in self.critic_target.q_networks],
                dim=1,
            ).mean(dim=1)
            lagged = th.cat(self.critic_lagged(next_obs, next_actions), dim=1).mean(dim=1, keepdim=True)
            return polyak, lagged
        # Batched: the Polyak and lagged heads score the chosen action together, each head on its network's features
        lagged_features = self.critic_lagged.extract_features(next_obs, self.critic_lagged.features_extractor)
        polyak_heads, lagged_heads = self.critic_target.q_networks, self.critic_lagged.q_networks
        features = th.cat(
            [target_features.expand(len(polyak_heads), -1, -1), lagged_features.expand(len(lagged_heads), -1, -1)]
        )
        values = ensemble_q_values([*polyak_heads, *lagged_heads], features, next_actions[:, None, :])
        return values[: len(polyak_heads)].mean(dim=0), values[len(polyak_heads) :].mean(dim=0)

    def set_training_mode(self, mode: bool) -> None:
        """
        Put the online critic in training or evaluation mode (targets always stay in evaluation mode).

        :param mode: If true, set to training mode, else set to evaluation mode.
        """
        # Called around every prediction and update: the walk over the modules is skipped when nothing changes
        if mode != self.critic.training:
            self.critic.set_training_mode(mode)
        self.training = mode


MlpPolicy = QTOptPolicy


class CnnPolicy(QTOptPolicy):
    """
    QT-Opt policy with a NatureCNN features extractor, for image observations.

    Parameters are those of :class:`QTOptPolicy`; only the default features extractor differs.
    """

    def __init__(self, *args: Any, features_extractor_class: type[BaseFeaturesExtractor] = NatureCNN, **kwargs: Any) -> None:
        super().__init__(*args, features_extractor_class=features_extractor_class, **kwargs)


class MultiInputPolicy(QTOptPolicy):
    """
    QT-Opt policy for ``Dict`` observations (e.g. goal-conditioned panda-gym tasks).

    Parameters are those of :class:`QTOptPolicy`; only the default features extractor differs.
    """

    def __init__(
        self, *args: Any, features_extractor_class: type[BaseFeaturesExtractor] = CombinedExtractor, **kwargs: Any
    ) -> None:
        super().__init__(*args, features_extractor_class=features_extractor_class, **kwargs)
