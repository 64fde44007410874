"""PD controller of PandaSlide-v3: strike the puck so that it slides through its goal, out of the arm's reach."""

import numpy as np

from sb3_qtopt.experts.controllers.base import PandaPDController, PDState
from sb3_qtopt.experts.controllers.layout import ObservationLayout

# Measured speed of the end-effector (and of the puck it pushes) per unit of action, in m/s
ACTION_SPEED = 1.0


class SlidePDController(PandaPDController):
    """
    PD controller for ``PandaSlide-v3`` (the gripper is blocked).

    The goal lies beyond the arm's reach, so the puck is launched: the end-effector lines up behind the puck on the
    line goal -> puck, lowers to the table, pushes along that line at the launch speed, then stops dead and the
    low-friction puck slides on. The episode ends on success, so the puck only needs to pass through its goal: it is
    launched fast enough to get there still moving (``arrival_speed``, with the table's measured deceleration). A
    puck that stops short is struck again.

    The puck leaves along the contact normal, and the closed fingers are a box of fixed orientation: a push on its
    flat front face sends the puck straight ahead (+x) whatever the push's direction. The puck is therefore pushed
    with a vertical edge of the front face (on the goal's side), placed on the line goal -> puck, one contact radius
    from the puck's centre. Phases: 0 move (above the puck) behind it, 1 lower to the table, 2 push, 3 stop,
    4 rise and wait for the puck.

    :param kp: Proportional gain.
    :param kd: Derivative gain.
    :param max_speed: Largest norm of the translation command.
    :param approach_gap: Distance (m) between the puck and the fingers' edge where the end-effector is lowered.
    :param contact_radius: Distance (m) from the puck centre of the fingers' edge in contact.
    :param finger_edge: Position (m) of the fingers' front edges from the end-effector: ahead (+x), sideways (+-y).
    :param edge_shift: Further sideways shift (m) of the edge for oblique pushes (15 degrees and more; measured: the
        rounded edge sends the puck less obliquely than a sharp one would).
    :param clearance: Height (m) above the puck used to travel around it.
    :param height: Height (m) of the end-effector above the puck centre while pushing.
    :param deceleration: Deceleration (m/s^2) of the sliding puck by friction (measured on panda-gym's table).
    :param arrival_speed: Speed (m/s) the puck should still have at its goal.
    :param lateral_gain: Gain of the correction that keeps the end-effector on the line through the puck to the goal.
    :param max_push_steps: Most steps of a push before the end-effector stops.
    :param rest_speed: Puck speed (m/s) below which a puck that did not reach its goal is struck again.
    """

    task = "Slide"
    layout = ObservationLayout(has_gripper=False, n_objects=1)
    APPROACH, LOWER, PUSH, STOP, WAIT = range(5)

    def __init__(
        self,
        kp: float = 20.0,
        kd: float = 0.2,
        max_speed: float = 0.6,
        approach_gap: float = 0.03,
        contact_radius: float = 0.031,
        finger_edge: tuple[float, float] = (0.0125, 0.02),
        edge_shift: float = 0.004,
        clearance: float = 0.05,
        height: float = 0.005,
        deceleration: float = 0.21,
        arrival_speed: float = 0.4,
        lateral_gain: float = 30.0,
        max_push_steps: int = 12,
        rest_speed: float = 0.02,
    ) -> None:
        super().__init__(kp, kd, max_speed)
        self.approach_gap = approach_gap
        self.contact_radius = contact_radius
        self.finger_edge = np.asarray(finger_edge, dtype=np.float64)
        self.edge_shift = edge_shift
        self.clearance = clearance
        self.height = height
        self.deceleration = deceleration
        self.arrival_speed = arrival_speed
        self.lateral_gain = lateral_gain
        self.max_push_steps = max_push_steps
        self.rest_speed = rest_speed

    def launch_speed(self, distance: np.ndarray) -> np.ndarray:
        """
        Speed (m/s) that brings the puck ``distance`` metres away with ``arrival_speed`` left.

        :param distance: Distance (m) from the puck to its goal, per env.
        :return: The launch speed per env.
        """
        return np.sqrt(self.arrival_speed**2 + 2.0 * self.deceleration * distance)

    def _compute_actions(self, obs: dict[str, np.ndarray], state: PDState) -> np.ndarray:
        puck = self.layout.objects[0]
        ee = obs["observation"][:, self.layout.ee_position]
        obj = obs["observation"][:, puck.position]
        obj_velocity = obs["observation"][:, puck.velocity]
        goal = obs["desired_goal"]
        phase = state.phase  # updated in place by the transitions below

        to_goal = goal[:, :2] - obj[:, :2]
        distance = np.linalg.norm(to_goal, axis=1)
        direction = to_goal / np.maximum(distance, 1e-9)[:, None]
        # End-effector position whose fingers' edge (on the goal's side) touches the puck on the line to the goal
        sideways = self.finger_edge[1] + self.edge_shift * np.minimum(1.0, np.abs(direction[:, 1]) / np.sin(np.radians(15)))
        edge = np.c_[np.full(len(ee), self.finger_edge[0]), np.where(direction[:, 1] < 0, -sideways, sideways)]
        contact = obj[:, :2] - direction * self.contact_radius - edge
        behind = np.c_[contact - direction * self.approach_gap, obj[:, 2] + self.height]
        behind_err = np.linalg.norm(ee[:, :2] - behind[:, :2], axis=1)
        speed = np.linalg.norm(obj_velocity[:, :2], axis=1)
        rel = ee[:, :2] - contact
        along = np.einsum("nc,nc->n", rel, direction)  # negative: behind the contact position
        side = np.abs(rel[:, 0] * direction[:, 1] - rel[:, 1] * direction[:, 0])

        launched = speed >= 0.9 * self.launch_speed(distance)
        lost = (side > 0.02) | (along < -(self.approach_gap + 0.03))
        self._set_phase(state, (phase == self.WAIT) & (speed < self.rest_speed), self.APPROACH)
        self._set_phase(state, (phase == self.STOP) & (state.phase_steps >= 3), self.WAIT)
        pushed = launched | lost | (state.phase_steps >= self.max_push_steps)
        self._set_phase(state, (phase == self.PUSH) & pushed, self.STOP)
        self._set_phase(state, (phase == self.LOWER) & (np.abs(ee[:, 2] - behind[:, 2]) < 0.01), self.PUSH)
        self._set_phase(state, (phase == self.LOWER) & (behind_err > 0.02), self.APPROACH)
        self._set_phase(state, (phase == self.APPROACH) & (behind_err < 0.01) & (speed < self.rest_speed), self.LOWER)
        state.phase_steps += 1

        target = behind.copy()
        approach = phase == self.APPROACH
        target[approach, 2] = obj[approach, 2] + self.clearance
        # Low and not yet behind the puck: rise before moving sideways, so as not to hit it
        rise = approach & (ee[:, 2] < obj[:, 2] + 0.75 * self.clearance) & (behind_err > 0.02)
        target[rise, :2] = ee[rise, :2]
        waiting = (phase == self.STOP) | (phase == self.WAIT)
        target[waiting] = np.c_[ee[waiting, :2], obj[waiting, 2] + self.clearance]
        actions = self._pd(target, obs)
        actions[phase == self.STOP] = 0.0  # the end-effector stops dead: the puck leaves it

        # Push: the launch speed along the line, and a correction back onto it (sideways and in height)
        push = phase == self.PUSH
        offset = contact - ee[:, :2]
        offset -= np.einsum("nc,nc->n", offset, direction)[:, None] * direction  # its sideways part only
        command = np.zeros_like(ee)
        command[:, :2] = direction * (self.launch_speed(distance) / ACTION_SPEED)[:, None] + self.lateral_gain * offset
        command[:, 2] = self.kp * (behind[:, 2] - ee[:, 2])
        actions[push] = command[push]
        return actions
