"""PD controller of FetchPickAndPlace-v4: grasp the cube from above and carry it to the goal."""

import numpy as np

from sb3_qtopt.experts.controllers.base import PDState
from sb3_qtopt.experts.controllers.fetch_base import FetchPDController
from sb3_qtopt.experts.controllers.grasp import GraspScript
from sb3_qtopt.experts.controllers.layout import FetchObservationLayout


class FetchPickAndPlacePDController(FetchPDController, GraspScript):
    """
    PD controller for ``FetchPickAndPlace-v4``.

    The same script as :class:`~sb3_qtopt.experts.controllers.PickAndPlacePDController`: phases 0 move above the
    object with open fingers, 1 descend around it, 2 close the fingers, 3 carry the object to the goal (the object,
    not the grip, is steered there, lifted clear of the table on the way), 4 released (after an injected failure:
    the fingers open while the arm stops, then it rises clear of the object and goes on above the goal without it).
    A grasp that slips during the transport restarts the script unless a failure was injected on purpose.

    Injected failures (``PDState.failure``): ``FailureMode.OPEN_FINGER`` keeps the fingers open at the grasp so the
    object is never lifted; ``FailureMode.DROP`` opens the fingers ``drop_after`` steps into the transport, dropping
    the object.

    :param kp: Proportional gain.
    :param kd: Derivative gain.
    :param max_speed: Largest norm of the translation command.
    :param approach_height: Height (m) above the object before descending.
    :param grasp_steps: Steps spent closing the fingers before lifting.
    :param carry_height: Smallest height (m) of the object above the table while it is carried towards the goal.
    :param position_tolerance: Horizontal and vertical grip-object distance (m) of a finished descent (twice: of a held grasp).
    """

    task = "PickAndPlace"
    layout = FetchObservationLayout(has_gripper=True, n_objects=1)

    def __init__(
        self,
        kp: float = 20.0,
        kd: float = 0.2,
        max_speed: float = 1.0,
        approach_height: float = 0.05,
        grasp_steps: int = 3,
        carry_height: float = 0.08,
        position_tolerance: float = 0.01,
    ) -> None:
        super().__init__(kp, kd, max_speed)
        self.approach_height = approach_height
        self.grasp_steps = grasp_steps
        self.carry_height = carry_height
        self.position_tolerance = position_tolerance

    def _compute_actions(self, obs: dict[str, np.ndarray], state: PDState) -> np.ndarray:
        cube = self.layout.objects[0]
        ee = obs["observation"][:, self.layout.ee_position]
        obj = obs["observation"][:, cube.position]
        rel = obs["observation"][:, cube.relative_position]  # object - grip
        goal = obs["desired_goal"]
        xy_err = np.linalg.norm(rel[:, :2], axis=1)
        z_err = np.abs(rel[:, 2])
        tolerance = self.position_tolerance
        self._advance_phases(state, xy_err, z_err, tolerance)
        phase = state.phase

        target = obj.copy()
        approach = phase == self.APPROACH
        target[approach, 2] += self.approach_height
        carry = phase == self.CARRY
        # The object sits a little off the grip: steer the object onto the goal, lifted clear of the table until it
        # is above the goal (dragged on the table, a dropped object would still slide to a goal on the table)
        target[carry] = goal[carry] - rel[carry]
        far = carry & (np.linalg.norm(goal[:, :2] - obj[:, :2], axis=1) > 2 * tolerance)
        target[far, 2] = np.maximum(target[far, 2], self.TABLE_OBJECT_Z + self.carry_height - rel[far, 2])
        # Released: above the goal without the object. Rise clear of it first, or the open fingers, still around
        # it, drag it along (to the goal, for goals on the table: the failure would not fail)
        released = phase == self.RELEASED
        target[released] = goal[released] + np.array([0.0, 0.0, self.approach_height])
        rise = released & (xy_err < self.OBJECT_SIZE) & (ee[:, 2] < obj[:, 2] + self.approach_height - tolerance)
        target[rise] = ee[rise] + np.array([0.0, 0.0, self.approach_height])
        # Stop while the fingers open, so that the object is let go of, not thrown on along the transport
        opening = released & (state.phase_steps <= self.grasp_steps)
        target[opening] = ee[opening]
        return self._with_fingers(self._pd(target, obs), self._finger_commands(state))
