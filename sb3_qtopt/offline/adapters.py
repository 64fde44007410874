"""One batched interface over the experts the rollout accepts: PD controllers, ``predict`` objects, callables.

The rollout works with actions in SB3's buffer convention, scaled to ``[-1, 1]`` per dimension of the ``Box``
action space (the flat layout of :class:`sb3_qtopt.hybrid.HybridActionLayout` for a hybrid ``Dict``/``Tuple`` space);
experts answer in the env's own action space (SB3's ``predict`` convention), except the PD controllers, whose outputs
already are in ``[-1, 1]`` (the panda-gym action space; on a :class:`sb3_qtopt.hybrid.DiscreteGripperWrapper` env they
go through :func:`sb3_qtopt.hybrid.to_hybrid`).
"""

import importlib
from collections.abc import Callable
from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_qtopt.experts.controllers import PandaPDController
from sb3_qtopt.experts.failures import FailureMode
from sb3_qtopt.experts.mixture import PDMixture
from sb3_qtopt.hybrid.spaces import HybridActionLayout, hybrid_layout_or_none
from sb3_qtopt.hybrid.wrappers import to_hybrid_space

# What ``ExpertCallback`` and ``collect_expert_dataset`` take as ``expert``
Expert = Any  # an object with SB3's predict(obs, state, episode_start, deterministic), or a callable obs -> actions


def resolve_expert(expert: Expert | str, expert_kwargs: dict[str, Any] | None = None) -> Expert:
    """
    The expert itself, or the one an import path names (how a yml file, e.g. rl-zoo3's, gives an expert).

    :param expert: An expert, or ``"package.module:Name"`` / ``"package.module.Name"``: a class is instantiated
        with ``expert_kwargs``, anything else (a function, an instance) is used as it is.
    :param expert_kwargs: Keyword arguments of the named class.
    :return: The expert.
    :raises ValueError: If the path cannot be imported, or ``expert_kwargs`` is given for something that is not a class.
    :raises TypeError: If the expert has no ``predict`` and is not callable.
    """
    if isinstance(expert, str):
        module_name, colon, attribute = expert.partition(":")
        if not colon:
            module_name, _, attribute = expert.rpartition(".")
        if not module_name or not attribute:
            raise ValueError(f"expert={expert!r} is not an import path such as 'my_package.experts:MyExpert'")
        try:
            target: Any = importlib.import_module(module_name)
            for name in attribute.split("."):
                target = getattr(target, name)
        except (ImportError, AttributeError) as error:
            raise ValueError(f"expert={expert!r} cannot be imported: {error}") from error
        if isinstance(target, type):
            expert = target(**(expert_kwargs or {}))
            expert_kwargs = None
        else:
            expert = target
    if expert_kwargs:
        raise ValueError(
            f"expert_kwargs={expert_kwargs!r} only apply when expert is the import path of a class, "
            f"got {type(expert).__name__}"
        )
    if not callable(getattr(expert, "predict", None)) and not callable(expert):
        raise not_an_expert(expert)
    return expert


def not_an_expert(expert: Any) -> TypeError:
    """The error for an object that is no expert."""
    return TypeError(
        "An expert needs SB3's predict(obs, state, episode_start, deterministic) or must be a callable "
        f"obs -> actions, got {type(expert).__name__}"
    )


def scale_actions(actions: np.ndarray, action_space: spaces.Box) -> np.ndarray:
    """
    Actions of the env's ``Box`` mapped to ``[-1, 1]`` (SB3's ``policy.scale_action``), in float64.

    :param actions: Actions in the env's action space, shape ``(n, *action_shape)``.
    :param action_space: The bounded ``Box``.
    :return: The scaled actions.
    """
    low, high = action_space.low.astype(np.float64), action_space.high.astype(np.float64)
    return 2.0 * (np.asarray(actions, dtype=np.float64) - low) / (high - low) - 1.0


def unscale_actions(scaled: np.ndarray, action_space: spaces.Box) -> np.ndarray:
    """
    Scaled actions in ``[-1, 1]`` mapped back to the env's ``Box`` (SB3's ``policy.unscale_action``), in float64.

    :param scaled: Scaled actions, shape ``(n, *action_shape)``.
    :param action_space: The bounded ``Box``.
    :return: The actions in the env's space.
    """
    low, high = action_space.low.astype(np.float64), action_space.high.astype(np.float64)
    return low + 0.5 * (np.asarray(scaled, dtype=np.float64) + 1.0) * (high - low)


def check_action_space(action_space: spaces.Space) -> spaces.Box:
    """
    The action space, if it is a bounded ``Box`` (the mixture draws random actions uniformly in it).

    :param action_space: Action space of the env.
    :return: The same space.
    :raises TypeError: For other spaces.
    """
    if not isinstance(action_space, spaces.Box) or not (
        np.isfinite(action_space.low).all() and np.isfinite(action_space.high).all()
    ):
        raise TypeError(f"Expert data need a bounded Box action space, got {action_space}")
    return action_space


def expert_name(expert: Expert) -> str:
    """
    Readable name of an expert, stored in the dataset metadata.

    :param expert: The expert.
    :return: Its class name, or a function's qualified name.
    """
    if isinstance(expert, PandaPDController) or hasattr(expert, "predict") or not hasattr(expert, "__qualname__"):
        return type(expert).__name__
    return expert.__qualname__


def accepts_failures(expert: Expert) -> bool:
    """
    Whether an expert takes a mixture with injected failures.

    :param expert: The expert.
    :return: ``True`` for PD controllers (failures apply where the task has a gripper) and experts with ``inject_failure``.
    """
    return isinstance(expert, PandaPDController) or callable(getattr(expert, "inject_failure", None))


def check_failures_supported(expert: Expert, mixture: PDMixture) -> None:
    """
    Refuse a mixture with failures the expert cannot inject (the data would silently lack them).

    :param expert: The expert.
    :param mixture: The episode mixture.
    :raises ValueError: If ``open_finger`` or ``drop`` is positive and the expert cannot inject failures.
    """
    if (mixture.open_finger > 0 or mixture.drop > 0) and not accepts_failures(expert):
        raise ValueError(
            f"The mixture asks for injected failures (open_finger={mixture.open_finger}, drop={mixture.drop}) but the "
            f"expert {expert_name(expert)!r} cannot inject them: only PD controllers and experts with an "
            "inject_failure(mask, failure, drop_after) method can. Set open_finger=0 and drop=0 "
            "(e.g. mixture='no_failures')"
        )


class BatchExpert:
    """
    The expert of the ``n_envs`` env slots of a rollout, behind the calls the mixture needs.

    :param action_space: The env's bounded ``Box`` action space (the flat ``Box`` of ``layout`` for a hybrid space).
    :param n_envs: Number of env slots.
    :param layout: The layout of the env's hybrid action space (``None``: a ``Box`` space).
    """

    can_inject_failures = False

    def __init__(self, action_space: spaces.Box, n_envs: int, layout: HybridActionLayout | None = None) -> None:
        self.action_space = action_space
        self.n_envs = n_envs
        self.layout = layout

    def start(self, mask: np.ndarray, failure: FailureMode, drop_after: int) -> None:
        """
        New episodes begin in the selected slots, with this injected failure.

        :param mask: Boolean mask ``(n_envs,)``.
        :param failure: Failure of the new episodes (``FailureMode.NONE`` when none).
        :param drop_after: Transport steps before the drop (``FailureMode.DROP``).
        """

    def replan(self, mask: np.ndarray) -> None:
        """
        Random actions took over in the selected slots for a while: a scripted expert restarts its script.

        :param mask: Boolean mask ``(n_envs,)``.
        """

    def act(self, obs: Any) -> np.ndarray:
        """
        Scaled actions of a batch of observations.

        :param obs: Batched (unnormalised) observations of the ``n_envs`` slots.
        :return: Actions in ``[-1, 1]``, shape ``(n_envs, *action_shape)``, float32.
        """
        raise NotImplementedError

    def _scaled(self, actions: Any, source: str) -> np.ndarray:
        expected = (self.n_envs, *self.action_space.shape)
        if self.layout is not None:
            # Hybrid actions (a list of dicts, or a dict of batched parts) in the buffer's flat layout
            flat = self.layout.to_flat(actions).reshape(-1, self.layout.flat_dim)
            if flat.shape != expected:
                raise ValueError(f"{source} returned {len(flat)} hybrid actions, expected {self.n_envs} (one per env)")
            return flat
        actions = np.asarray(actions)
        if actions.shape != expected:
            raise ValueError(
                f"{source} returned actions of shape {actions.shape}, expected {expected} (one action per env of the "
                "VecEnv: experts get the batched observations of all envs)"
            )
        clipped = np.clip(actions, self.action_space.low, self.action_space.high)
        return np.clip(scale_actions(clipped, self.action_space), -1.0, 1.0).astype(np.float32)


class PDBatchExpert(BatchExpert):
    """
    A PD controller: its per-env state holds the script phase and the injected failure.

    :param controller: The PD controller (outputs in ``[-1, 1]``, the scaled convention already).
    :param action_space: The env's action space.
    :param n_envs: Number of env slots.
    """

    def __init__(
        self, controller: PandaPDController, action_space: spaces.Box, n_envs: int, layout: HybridActionLayout | None = None
    ) -> None:
        super().__init__(action_space, n_envs, layout)
        self.controller = controller
        self.state = controller.initial_state(n_envs)
        # Tasks without a gripper have nothing to drop: their plans carry no failure (no refusal either)
        self.can_inject_failures = controller.has_gripper

    def start(self, mask: np.ndarray, failure: FailureMode, drop_after: int) -> None:
        self.state.reset(mask)
        self.state.inject_failure(mask, failure, drop_after)

    def replan(self, mask: np.ndarray) -> None:
        self.state.replan(mask)

    def act(self, obs: Any) -> np.ndarray:
        actions, self.state = self.controller.predict(obs, self.state)
        if self.layout is not None:
            return self.layout.to_flat(to_hybrid_space(actions, self.layout.action_space)).reshape(self.n_envs, -1)
        return actions


class PredictBatchExpert(BatchExpert):
    """
    An object with SB3's ``predict(obs, state, episode_start, deterministic)``: an SB3 model, a user class.

    Optional hooks of a user expert: ``inject_failure(mask, failure, drop_after)`` (called at every episode start,
    with ``FailureMode.NONE`` too) makes it accept mixtures with failures; ``replan(mask)`` is called after the
    random segment of a ``pd_random`` episode.

    :param expert: The expert.
    :param action_space: The env's action space.
    :param n_envs: Number of env slots.
    :param deterministic: Passed to ``predict``.
    """

    def __init__(
        self,
        expert: Any,
        action_space: spaces.Box,
        n_envs: int,
        deterministic: bool = True,
        layout: HybridActionLayout | None = None,
    ) -> None:
        super().__init__(action_space, n_envs, layout)
        self.expert = expert
        self.deterministic = deterministic
        self.state: Any = None
        self.episode_start = np.ones(n_envs, dtype=bool)
        self.can_inject_failures = callable(getattr(expert, "inject_failure", None))

    def start(self, mask: np.ndarray, failure: FailureMode, drop_after: int) -> None:
        self.episode_start[mask] = True
        if self.can_inject_failures:
            self.expert.inject_failure(mask, failure, drop_after)

    def replan(self, mask: np.ndarray) -> None:
        if callable(getattr(self.expert, "replan", None)):
            self.expert.replan(mask)

    def act(self, obs: Any) -> np.ndarray:
        actions, self.state = self.expert.predict(
            obs, state=self.state, episode_start=self.episode_start.copy(), deterministic=self.deterministic
        )
        self.episode_start[:] = False
        return self._scaled(actions, f"{type(self.expert).__name__}.predict")


class CallableBatchExpert(BatchExpert):
    """
    A plain function ``obs -> actions``, called once per step with the batched observations of all envs.

    :param function: The function.
    :param action_space: The env's action space.
    :param n_envs: Number of env slots.
    """

    def __init__(
        self,
        function: Callable[[Any], Any],
        action_space: spaces.Box,
        n_envs: int,
        layout: HybridActionLayout | None = None,
    ) -> None:
        super().__init__(action_space, n_envs, layout)
        self.function = function

    def act(self, obs: Any) -> np.ndarray:
        return self._scaled(self.function(obs), f"Expert {expert_name(self.function)!r}")


def as_batch_expert(expert: Expert, action_space: spaces.Space, n_envs: int, deterministic: bool = True) -> BatchExpert:
    """
    Wrap an expert for the rollout: a PD controller, else anything with ``predict``, else a callable.

    :param expert: The expert.
    :param action_space: The env's action space (a bounded ``Box``, or a hybrid ``Dict``/``Tuple``).
    :param n_envs: Number of env slots.
    :param deterministic: Passed to ``predict``.
    :return: The batched expert.
    :raises TypeError: If ``expert`` has no ``predict`` and is not callable, or the action space is neither a bounded
        ``Box`` nor a hybrid space.
    """
    layout = hybrid_layout_or_none(action_space)
    box = layout.flat_space if layout is not None else check_action_space(action_space)
    if isinstance(expert, PandaPDController):
        return PDBatchExpert(expert, box, n_envs, layout)
    if callable(getattr(expert, "predict", None)):
        return PredictBatchExpert(expert, box, n_envs, deterministic, layout)
    if callable(expert):
        return CallableBatchExpert(expert, box, n_envs, layout)
    raise not_an_expert(expert)
