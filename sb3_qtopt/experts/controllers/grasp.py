"""Phase script shared by the pick-and-place PD controllers: approach, descend, grasp, carry, release."""

import numpy as np

from sb3_qtopt.experts.controllers.base import PandaPDController, PDState
from sb3_qtopt.experts.failures import FailureMode


class GraspScript(PandaPDController):
    """
    Phase transitions of a single-object pick-and-place script, shared by the panda-gym and Fetch controllers.

    Phases: 0 move above the object with open fingers, 1 descend around it, 2 close the fingers, 3 carry the object
    to the goal, 4 released (after an injected failure: an open-finger grasp, a drop, or an object that got away).
    A grasp that slips during the transport restarts the script unless a failure was injected; a subclass sets
    ``grasp_steps`` and computes the targets of each phase.
    """

    APPROACH, DESCEND, GRASP, CARRY, RELEASED = 0, 1, 2, 3, 4
    grasp_steps: int

    def _advance_phases(self, state: PDState, xy_err: np.ndarray, z_err: np.ndarray, tolerance: float) -> None:
        """
        Move every env to its next phase and count the step (in place).

        :param state: The controller state.
        :param xy_err: Horizontal grip-object distance per env.
        :param z_err: Vertical grip-object distance per env.
        :param tolerance: Distance of a finished approach or descent; twice that is a held grasp.
        """
        phase = state.phase  # updated in place by the transitions below
        open_finger = state.failure == FailureMode.OPEN_FINGER
        held = (xy_err < 2 * tolerance) & (z_err < 2 * tolerance)
        slipped = (phase == self.CARRY) & ~held
        self._set_phase(state, slipped & (state.failure == FailureMode.NONE), self.APPROACH)
        # An injected failure whose object got away anyway ends like a release: no recovery
        self._set_phase(state, slipped & (state.failure != FailureMode.NONE), self.RELEASED)
        drop = (phase == self.CARRY) & (state.failure == FailureMode.DROP) & (state.phase_steps >= state.drop_after)
        self._set_phase(state, drop, self.RELEASED)
        grasped = (phase == self.GRASP) & (state.phase_steps >= self.grasp_steps)
        self._set_phase(state, grasped & open_finger, self.RELEASED)
        self._set_phase(state, grasped & ~open_finger, self.CARRY)
        self._set_phase(state, (phase == self.DESCEND) & (xy_err < tolerance) & (z_err < tolerance), self.GRASP)
        self._set_phase(state, (phase == self.DESCEND) & (xy_err > 2 * tolerance), self.APPROACH)
        self._set_phase(state, (phase == self.APPROACH) & (xy_err < tolerance), self.DESCEND)
        state.phase_steps += 1

    def _finger_commands(self, state: PDState) -> np.ndarray:
        """Finger command per env: closed while grasping and carrying (open at an injected open-finger grasp)."""
        fingers = np.ones(len(state.phase))
        fingers[(state.phase == self.GRASP) | (state.phase == self.CARRY)] = -1.0
        fingers[(state.phase == self.GRASP) & (state.failure == FailureMode.OPEN_FINGER)] = 1.0
        return fingers
