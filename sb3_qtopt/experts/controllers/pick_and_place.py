"""PD controller of PandaPickAndPlace-v3: grasp the cube from above and carry it to the goal."""

import numpy as np

from sb3_qtopt.experts.controllers.base import PDState
from sb3_qtopt.experts.controllers.grasp import GraspScript
from sb3_qtopt.experts.controllers.layout import ObservationLayout


class PickAndPlacePDController(GraspScript):
    """
    PD controller for ``PandaPickAndPlace-v3``.

    Phases: 0 move above the object with open fingers, 1 descend around it, 2 close the fingers,
    3 carry the object to the goal, 4 released (after an injected failure: fingers open, the arm
    goes on to the goal without the object). A grasp that slips during the transport restarts the
    script unless a failure was injected on purpose.

    Injected failures (``PDState.failure``): ``FailureMode.OPEN_FINGER`` keeps the fingers open at the
    grasp so the object is never lifted; ``FailureMode.DROP`` opens the fingers ``drop_after`` steps into
    the transport, dropping the object.

    :param kp: Proportional gain.
    :param kd: Derivative gain.
    :param max_speed: Largest norm of the translation command.
    :param approach_height: Height (m) above the object before descending.
    :param grasp_steps: Steps spent closing the fingers before lifting.
    """

    task = "PickAndPlace"
    layout = ObservationLayout(has_gripper=True, n_objects=1)

    def __init__(
        self,
        kp: float = 20.0,
        kd: float = 0.2,
        max_speed: float = 0.6,
        approach_height: float = 0.05,
        grasp_steps: int = 3,
    ) -> None:
        super().__init__(kp, kd, max_speed)
        self.approach_height = approach_height
        self.grasp_steps = grasp_steps

    def _compute_actions(self, obs: dict[str, np.ndarray], state: PDState) -> np.ndarray:
        ee = obs["observation"][:, self.layout.ee_position]
        obj = obs["observation"][:, self.layout.objects[0].position]
        goal = obs["desired_goal"]
        xy_err = np.linalg.norm(ee[:, :2] - obj[:, :2], axis=1)
        z_err = np.abs(ee[:, 2] - obj[:, 2])
        self._advance_phases(state, xy_err, z_err, tolerance=0.01)
        phase = state.phase

        target = obj.copy()
        approach = phase == self.APPROACH
        target[approach, 2] += self.approach_height
        to_goal = (phase == self.CARRY) | (phase == self.RELEASED)
        target[to_goal] = goal[to_goal]
        return np.concatenate([self._pd(target, obs), self._finger_commands(state)[:, None]], axis=1)
