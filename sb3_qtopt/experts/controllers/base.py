"""Base class and per-env state of the vectorised PD controllers.

Every controller maps a batch of goal-conditioned observations to actions in ``[-1, 1]``
(end-effector displacement, times 0.05 m inside panda-gym, plus a finger command when the
gripper is free). The translation command is ``Kp * (target - ee_position) - Kd * ee_velocity``;
a small per-env state machine picks the target (above the object, at the object, at the goal...).
"""

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from sb3_qtopt.experts.controllers.layout import ObservationLayout
from sb3_qtopt.experts.failures import FailureMode

# Wide enough for every FailureMode label: a narrower unicode array would silently cut them
_FAILURE_DTYPE = np.dtype(f"<U{max(len(mode.value) for mode in FailureMode)}")


@dataclass
class PDState:
    """
    Per-env state of a PD controller (one entry per environment of the batch).

    :param phase: Current phase of the script (task specific integer code).
    :param phase_steps: Steps spent in the current phase.
    :param failure: Injected failure of each env, as :class:`FailureMode` labels (compare with the members).
    :param drop_after: For ``FailureMode.DROP``: number of lifted transport steps before the object is released.
    """

    phase: np.ndarray
    phase_steps: np.ndarray
    failure: np.ndarray
    drop_after: np.ndarray

    @classmethod
    def zeros(cls, n_envs: int) -> "PDState":
        """
        Fresh state for ``n_envs`` environments (first phase, no failure injected).

        :param n_envs: Number of environments.
        :return: The state.
        """
        return cls(
            phase=np.zeros(n_envs, dtype=np.int64),
            phase_steps=np.zeros(n_envs, dtype=np.int64),
            failure=np.full(n_envs, FailureMode.NONE.value, dtype=_FAILURE_DTYPE),
            drop_after=np.zeros(n_envs, dtype=np.int64),
        )

    @property
    def n_envs(self) -> int:
        """Number of environments tracked."""
        return len(self.phase)

    def reset(self, mask: np.ndarray) -> None:
        """
        Start a new episode for the selected environments (also clears injected failures).

        :param mask: Boolean mask of shape ``(n_envs,)``.
        """
        self.replan(mask)
        self.failure[mask] = FailureMode.NONE.value
        self.drop_after[mask] = 0

    def replan(self, mask: np.ndarray) -> None:
        """
        Restart the script from its first phase, keeping the injected failure mode.

        Used after random actions took over for a while: the world may have changed, so the
        script re-evaluates from the start instead of trusting its old phase.

        :param mask: Boolean mask of shape ``(n_envs,)``.
        """
        self.phase[mask] = 0
        self.phase_steps[mask] = 0

    def inject_failure(self, mask: np.ndarray, failure: FailureMode | str, drop_after: int = 0) -> None:
        """
        Make the selected environments fail on purpose in their current episode.

        :param mask: Boolean mask of shape ``(n_envs,)`` (or indices).
        :param failure: The failure, a :class:`FailureMode` or its label (``"none"``, ``"open_finger"``, ``"drop"``).
        :param drop_after: For ``FailureMode.DROP``: lifted transport steps before the object is released.
        """
        self.failure[mask] = FailureMode(failure).value
        self.drop_after[mask] = drop_after


class PandaPDController:
    """
    Base class of the vectorised PD controllers.

    A subclass sets ``task`` (the panda-gym task name, e.g. ``"PickAndPlace"``) and ``layout`` (its observation
    layout), implements ``_compute_actions``, and is listed in ``controllers/registry.py``.
    The controller follows the SB3 ``predict`` convention, so it can be used where a policy
    is expected (e.g. ``evaluate_policy``): the ``state`` plays the role of a recurrent state.

    :param kp: Proportional gain on the end-effector position error (in action units per metre).
    :param kd: Derivative gain on the end-effector velocity (action units per m/s), small: the velocity lags a step.
    :param max_speed: Largest norm of the translation command (below full speed, so the arm does not overshoot).
    """

    task: ClassVar[str] = ""
    layout: ClassVar[ObservationLayout]

    def __init__(self, kp: float = 20.0, kd: float = 0.2, max_speed: float = 0.6) -> None:
        if kp <= 0 or kd < 0 or not 0 < max_speed <= np.sqrt(3):
            raise ValueError(f"Expected kp > 0, kd >= 0 and 0 < max_speed <= sqrt(3), got {kp=}, {kd=}, {max_speed=}")
        self.kp = kp
        self.kd = kd
        self.max_speed = max_speed

    @property
    def has_gripper(self) -> bool:
        """Whether the task's gripper is free (the action then has a finger command)."""
        return self.layout.has_gripper

    @property
    def action_dim(self) -> int:
        """Dimension of the action (3 translation components, plus the fingers if the gripper is free)."""
        return 4 if self.has_gripper else 3

    def initial_state(self, n_envs: int) -> PDState:
        """
        Fresh controller state.

        :param n_envs: Number of environments.
        :return: The state.
        """
        return PDState.zeros(n_envs)

    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: PDState | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, PDState]:
        """
        Compute the actions of a batch of observations.

        :param observation: Goal-conditioned observation dict, arrays shaped ``(n_envs, dim)`` (or ``(dim,)``: one env).
        :param state: Controller state from the previous call (``None``: fresh state). It is updated in place.
        :param episode_start: Boolean mask ``(n_envs,)``: envs whose episode just started get a fresh state.
        :param deterministic: Unused (the controller is deterministic), kept for SB3 compatibility.
        :return: Actions of shape ``(n_envs, action_dim)`` (``(action_dim,)`` for a single env) and the state.
        """
        single = np.ndim(observation["observation"]) == 1
        obs = {key: np.atleast_2d(np.asarray(value, dtype=np.float64)) for key, value in observation.items()}
        n_envs = obs["observation"].shape[0]
        if state is None:
            state = self.initial_state(n_envs)
        if state.n_envs != n_envs:
            raise ValueError(f"Controller state tracks {state.n_envs} envs but the observation batch has {n_envs}")
        if episode_start is not None:
            state.reset(np.asarray(episode_start, dtype=bool).reshape(n_envs))
        actions = np.clip(self._compute_actions(obs, state), -1.0, 1.0).astype(np.float32)
        return (actions[0] if single else actions), state

    def _compute_actions(self, obs: dict[str, np.ndarray], state: PDState) -> np.ndarray:
        """Unclipped actions ``(n_envs, action_dim)`` of a batch (2D arrays); advances ``state`` in place."""
        raise NotImplementedError

    def _pd(self, target: np.ndarray, obs: dict[str, np.ndarray], max_speed: np.ndarray | float | None = None) -> np.ndarray:
        """PD command towards ``target`` (shape ``(n_envs, 3)``), its norm capped at ``max_speed``."""
        ee_pos = obs["observation"][:, self.layout.ee_position]
        command = self.kp * (target - ee_pos) - self.kd * self._ee_velocity(obs)
        cap = self.max_speed if max_speed is None else max_speed
        norm = np.linalg.norm(command, axis=1)
        return command * np.minimum(1.0, cap / np.maximum(norm, 1e-9))[:, None]

    def _ee_velocity(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """End-effector velocity (m/s) of a batch, ``(n_envs, 3)``."""
        return obs["observation"][:, self.layout.ee_velocity]

    @staticmethod
    def _set_phase(state: PDState, mask: np.ndarray, phase: int) -> None:
        """Move the selected envs to ``phase`` and restart its step count."""
        state.phase_steps[mask] = 0
        state.phase[mask] = phase
