"""Scripted, vectorised PD controllers for the panda-gym v3 end-effector tasks.

Every controller maps a batch of goal-conditioned observations to actions in ``[-1, 1]``
(end-effector displacement, times 0.05 m inside panda-gym, plus a finger command when the
gripper is free). The translation command is ``Kp * (target - ee_position) - Kd * ee_velocity``;
a small per-env state machine picks the target (above the object, at the object, at the goal...).
"""

import re
from dataclasses import dataclass
from typing import Any

import numpy as np

# Observation layout of panda-gym v3 (robot part first, then the task part)
EE_POS = slice(0, 3)
EE_VEL = slice(3, 6)
FINGERS_WIDTH = 6  # only present when the gripper is not blocked

FAILURE_NONE = 0
FAILURE_OPEN_FINGER = 1
FAILURE_DROP = 2

SUPPORTED_TASKS = ("Reach", "Push", "PickAndPlace", "Stack")
SUPPORTED_ENV_IDS = tuple(f"Panda{task}{dense}-v3" for task in SUPPORTED_TASKS for dense in ("", "Dense"))

_ENV_ID_PATTERN = re.compile(r"^Panda(?P<task>[A-Za-z]+?)(?P<joints>Joints)?(?P<dense>Dense)?-v3$")


@dataclass
class PDState:
    """
    Per-env state of a PD controller (one entry per environment of the batch).

    :param phase: Current phase of the script (task specific integer code).
    :param phase_steps: Steps spent in the current phase.
    :param failure: Injected failure mode (``FAILURE_NONE``, ``FAILURE_OPEN_FINGER`` or ``FAILURE_DROP``).
    :param drop_after: For ``FAILURE_DROP``: number of lifted transport steps before the object is released.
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
            failure=np.full(n_envs, FAILURE_NONE, dtype=np.int64),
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
        self.failure[mask] = FAILURE_NONE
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


class PandaPDController:
    """
    Base class of the vectorised PD controllers.

    The controller follows the SB3 ``predict`` convention, so it can be used where a policy
    is expected (e.g. ``evaluate_policy``): the ``state`` plays the role of a recurrent state.

    :param kp: Proportional gain on the end-effector position error (in action units per metre).
    :param kd: Derivative gain on the end-effector velocity (in action units per m/s). Keep it small:
        the observed velocity lags the command by a step, and ``kd`` above about 1 makes the loop oscillate.
    :param max_speed: Largest norm of the translation command. At full speed the arm overshoots
        its target by several centimetres (and hits the object); a lower cap removes the overshoot.
    """

    task: str = ""
    has_gripper: bool = False

    def __init__(self, kp: float = 20.0, kd: float = 0.2, max_speed: float = 0.6) -> None:
        if kp <= 0 or kd < 0 or not 0 < max_speed <= np.sqrt(3):
            raise ValueError(f"Expected kp > 0, kd >= 0 and 0 < max_speed <= sqrt(3), got {kp=}, {kd=}, {max_speed=}")
        self.kp = kp
        self.kd = kd
        self.max_speed = max_speed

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

        :param observation: Observation dict with ``observation``, ``achieved_goal`` and ``desired_goal``
            arrays of shape ``(n_envs, dim)`` (or ``(dim,)`` for a single env).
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

    def _pd(self, target: np.ndarray, obs: dict[str, np.ndarray], max_speed: np.ndarray | float | None = None) -> np.ndarray:
        """PD command towards ``target`` (shape ``(n_envs, 3)``), its norm capped at ``max_speed``."""
        ee_pos = obs["observation"][:, EE_POS]
        ee_vel = obs["observation"][:, EE_VEL]
        command = self.kp * (target - ee_pos) - self.kd * ee_vel
        cap = self.max_speed if max_speed is None else max_speed
        norm = np.linalg.norm(command, axis=1)
        return command * np.minimum(1.0, cap / np.maximum(norm, 1e-9))[:, None]

    @staticmethod
    def _set_phase(state: PDState, mask: np.ndarray, phase: int) -> None:
        state.phase_steps[mask] = 0
        state.phase[mask] = phase

    def _compute_actions(self, obs: dict[str, np.ndarray], state: PDState) -> np.ndarray:
        raise NotImplementedError


class ReachPDController(PandaPDController):
    """
    PD controller for ``PandaReach-v3``: drive the end-effector straight to the goal.

    :param kp: Proportional gain.
    :param kd: Derivative gain.
    :param max_speed: Largest norm of the translation command.
    """

    task = "Reach"

    def _compute_actions(self, obs: dict[str, np.ndarray], state: PDState) -> np.ndarray:
        state.phase_steps += 1
        return self._pd(obs["desired_goal"], obs)


class PushPDController(PandaPDController):
    """
    PD controller for ``PandaPush-v3``.

    The cube is pushed through the centre of one of its faces, along the face normal: pushing
    obliquely makes the finger slide along the face and the cube goes off sideways. The goal offset
    is therefore reduced one cube axis at a time (the axis with the larger remaining offset first).
    Phases: 0 move (above the cube) behind the chosen face, 1 lower to the table, 2 push. When the
    end-effector loses the face, or the offset along the current axis is done, it goes back to 0.

    A cube far from the robot that must come back towards it cannot be pushed: the arm does not
    reach behind it. It is dragged instead, pressing on its top (phases 3 above the cube, 4 press,
    5 drag).

    :param kp: Proportional gain.
    :param kd: Derivative gain.
    :param max_speed: Largest norm of the translation command.
    :param approach_offset: Distance (m) from the cube centre where the end-effector is lowered to the table.
    :param contact_offset: Distance (m) between the cube centre and the end-effector when in contact.
    :param push_lead: How far (m) ahead of the contact point the push target is placed.
    :param max_push_speed: Largest translation command while pushing: a fast push makes the cube spin away.
    :param push_gain: The push speed is at most ``push_gain * sqrt(remaining offset)``: the cube slides on
        after the finger stops, about ``v**2 / 2a``, so the push slows down as the goal gets near.
    :param max_drag_speed: Largest translation command while dragging (a faster drag loses the cube).
    :param clearance: Height (m) above the cube used to travel around it.
    :param axis_tolerance: Remaining offset (m) along the pushed axis at which the push along it stops.
    :param reach_radius: Horizontal distance (m) from the robot base beyond which the arm cannot get behind the cube.
    :param press_height: Height (m) of the end-effector target above the cube centre while dragging (below
        the reachable height, so the finger presses on the cube).
    """

    task = "Push"
    APPROACH, LOWER, PUSH, DRAG_APPROACH, DRAG_LOWER, DRAG = range(6)
    ROBOT_BASE_XY = np.array([-0.6, 0.0])  # base position of the Panda in panda-gym v3 tasks

    def __init__(
        self,
        kp: float = 20.0,
        kd: float = 0.2,
        max_speed: float = 0.6,
        approach_offset: float = 0.055,
        contact_offset: float = 0.035,
        push_lead: float = 0.03,
        max_push_speed: float = 0.5,
        push_gain: float = 1.6,
        max_drag_speed: float = 0.3,
        clearance: float = 0.05,
        axis_tolerance: float = 0.01,
        reach_radius: float = 0.78,
        press_height: float = 0.02,
    ) -> None:
        super().__init__(kp, kd, max_speed)
        self.approach_offset = approach_offset
        self.contact_offset = contact_offset
        self.push_lead = push_lead
        self.max_push_speed = max_push_speed
        self.push_gain = push_gain
        self.max_drag_speed = max_drag_speed
        self.clearance = clearance
        self.axis_tolerance = axis_tolerance
        self.reach_radius = reach_radius
        self.press_height = press_height

    def _compute_actions(self, obs: dict[str, np.ndarray], state: PDState) -> np.ndarray:
        rows = np.arange(len(state.phase))
        ee = obs["observation"][:, EE_POS]
        obj = obs["observation"][:, 6:9]
        goal = obs["desired_goal"]
        yaw = obs["observation"][:, 11]
        phase = state.phase  # updated in place by the transitions below
        # Cube axes in the table plane, shape (n_envs, 2 axes, 2 coordinates)
        axes = np.stack([np.stack([np.cos(yaw), np.sin(yaw)], 1), np.stack([-np.sin(yaw), np.cos(yaw)], 1)], 1)
        offset = np.einsum("nac,nc->na", axes, goal[:, :2] - obj[:, :2])
        rel = np.einsum("nac,nc->na", axes, ee[:, :2] - obj[:, :2])

        # Axis the end-effector currently pushes along (the face it sits behind), and the one still to do
        current = np.argmax(np.abs(rel), axis=1)
        cur_offset, cur_rel, cur_side = offset[rows, current], rel[rows, current], rel[rows, 1 - current]
        keep_pushing = (
            (np.abs(cur_offset) > self.axis_tolerance)
            & (np.sign(cur_rel) == -np.sign(cur_offset))
            & (np.abs(cur_rel) > 0.6 * self.contact_offset)
            & (np.abs(cur_side) < 0.015)
        )
        self._set_phase(state, (phase == self.PUSH) & ~keep_pushing, self.APPROACH)
        axis = np.where(phase == self.PUSH, current, np.argmax(np.abs(offset), axis=1))
        sign = np.where(offset[rows, axis] < 0, -1.0, 1.0)
        direction = axes[rows, axis] * sign[:, None]
        behind = obj.copy()
        behind[:, :2] -= direction * self.approach_offset
        behind_err = np.linalg.norm(ee[:, :2] - behind[:, :2], axis=1)
        top_err = np.linalg.norm(ee[:, :2] - obj[:, :2], axis=1)
        unreachable = np.linalg.norm(behind[:, :2] - self.ROBOT_BASE_XY, axis=1) > self.reach_radius

        self._set_phase(state, (phase == self.DRAG) & (top_err > 0.02), self.APPROACH)
        self._set_phase(state, (phase == self.DRAG_LOWER) & (ee[:, 2] < obj[:, 2] + 0.035), self.DRAG)
        self._set_phase(state, (phase == self.DRAG_LOWER) & (top_err > 0.02), self.DRAG_APPROACH)
        self._set_phase(state, (phase == self.DRAG_APPROACH) & (top_err < 0.01), self.DRAG_LOWER)
        self._set_phase(state, (phase == self.LOWER) & (np.abs(ee[:, 2] - obj[:, 2]) < 0.01), self.PUSH)
        self._set_phase(state, (phase == self.LOWER) & (behind_err > 0.02), self.APPROACH)
        self._set_phase(state, (phase == self.APPROACH) & unreachable, self.DRAG_APPROACH)
        self._set_phase(state, (phase == self.APPROACH) & (behind_err < 0.01), self.LOWER)
        state.phase_steps += 1

        dragging = (phase == self.DRAG_APPROACH) | (phase == self.DRAG_LOWER) | (phase == self.DRAG)
        target = np.where(dragging[:, None], obj, behind)
        anchor_err = np.where(dragging, top_err, behind_err)
        approach = (phase == self.APPROACH) | (phase == self.DRAG_APPROACH)
        target[approach, 2] = obj[approach, 2] + self.clearance
        # Low and not yet above the anchor point: rise before moving sideways, to avoid hitting the cube
        rise = approach & (ee[:, 2] < obj[:, 2] + 0.75 * self.clearance) & (anchor_err > 0.02)
        target[rise, :2] = ee[rise, :2]
        press = (phase == self.DRAG_LOWER) | (phase == self.DRAG)
        target[press, 2] = obj[press, 2] + self.press_height
        drag = phase == self.DRAG
        # Move the cube centre (not the finger) to the goal: keep the finger's offset from the centre
        target[drag, :2] = goal[drag, :2] + ee[drag, :2] - obj[drag, :2]
        push = phase == self.PUSH
        lead = np.minimum(np.abs(offset[rows, axis]), self.push_lead) - self.contact_offset
        target[push, :2] = obj[push, :2] + direction[push] * lead[push, None]

        # The cube keeps sliding when the finger stops: slow down when the remaining offset gets small
        remaining = np.where(drag, np.linalg.norm(goal[:, :2] - obj[:, :2], axis=1), np.abs(offset[rows, axis]))
        speed = np.clip(self.push_gain * np.sqrt(remaining), 0.1, np.where(drag, self.max_drag_speed, self.max_push_speed))
        return self._pd(target, obs, np.where(push | drag, np.minimum(speed, self.max_speed), self.max_speed))


class PickAndPlacePDController(PandaPDController):
    """
    PD controller for ``PandaPickAndPlace-v3``.

    Phases: 0 move above the object with open fingers, 1 descend around it, 2 close the fingers,
    3 carry the object to the goal, 4 released (after an injected failure: fingers open, the arm
    goes on to the goal without the object). A grasp that slips during the transport restarts the
    script unless a failure was injected on purpose.

    Injected failures (``PDState.failure``): ``FAILURE_OPEN_FINGER`` keeps the fingers open at the
    grasp so the object is never lifted; ``FAILURE_DROP`` opens the fingers ``drop_after`` steps into
    the transport, dropping the object.

    :param kp: Proportional gain.
    :param kd: Derivative gain.
    :param max_speed: Largest norm of the translation command.
    :param approach_height: Height (m) above the object before descending.
    :param grasp_steps: Steps spent closing the fingers before lifting.
    """

    task = "PickAndPlace"
    has_gripper = True
    APPROACH, DESCEND, GRASP, CARRY, RELEASED = 0, 1, 2, 3, 4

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
        ee = obs["observation"][:, EE_POS]
        obj = obs["observation"][:, 7:10]
        goal = obs["desired_goal"]
        xy_err = np.linalg.norm(ee[:, :2] - obj[:, :2], axis=1)
        z_err = np.abs(ee[:, 2] - obj[:, 2])
        phase = state.phase  # updated in place by the transitions below
        open_finger = state.failure == FAILURE_OPEN_FINGER

        held = (xy_err < 0.02) & (z_err < 0.02)
        slipped = (phase == self.CARRY) & ~held
        self._set_phase(state, slipped & (state.failure == FAILURE_NONE), self.APPROACH)
        # An injected failure whose object got away anyway ends like a release: no recovery
        self._set_phase(state, slipped & (state.failure != FAILURE_NONE), self.RELEASED)
        drop = (phase == self.CARRY) & (state.failure == FAILURE_DROP) & (state.phase_steps >= state.drop_after)
        self._set_phase(state, drop, self.RELEASED)
        grasped = (phase == self.GRASP) & (state.phase_steps >= self.grasp_steps)
        self._set_phase(state, grasped & open_finger, self.RELEASED)
        self._set_phase(state, grasped & ~open_finger, self.CARRY)
        self._set_phase(state, (phase == self.DESCEND) & (xy_err < 0.01) & (z_err < 0.01), self.GRASP)
        self._set_phase(state, (phase == self.DESCEND) & (xy_err > 0.02), self.APPROACH)
        self._set_phase(state, (phase == self.APPROACH) & (xy_err < 0.01), self.DESCEND)
        state.phase_steps += 1

        target = obj.copy()
        approach = phase == self.APPROACH
        target[approach, 2] += self.approach_height
        to_goal = (phase == self.CARRY) | (phase == self.RELEASED)
        target[to_goal] = goal[to_goal]
        fingers = np.ones(len(phase))
        fingers[(phase == self.GRASP) | (phase == self.CARRY)] = -1.0
        fingers[(phase == self.GRASP) & open_finger] = 1.0
        return np.concatenate([self._pd(target, obs), fingers[:, None]], axis=1)


class StackPDController(PandaPDController):
    """
    PD controller for ``PandaStack-v3``: the first (blue) cube on its goal, the second (green) one on top.

    The script is a sequence of pick-and-place jobs, ``phase = job * 10 + sub_phase``. Jobs:
    0 move the second cube out of the way (when it lies near the first goal or on the first cube),
    1 first cube to its goal, 2 second cube on top of the first one, 3 done (hold above). Sub-phases
    of a job: 0 above the cube with open fingers, 1 descend, 2 close, 3 carry above the destination,
    4 lower, 5 open, 6 lift, 7 failed (after an injected failure: open fingers, no recovery).
    The job is chosen from the state of the world at the episode start, after each job and after a
    replan, so a script interrupted by random actions resumes sensibly.

    :param kp: Proportional gain.
    :param kd: Derivative gain.
    :param max_speed: Largest norm of the translation command.
    :param approach_height: Height (m) above a cube before descending.
    :param grasp_steps: Steps spent closing the fingers before lifting.
    :param release_steps: Steps spent opening the fingers before lifting.
    :param lower_steps: Most steps spent lowering a cube before releasing it anyway (it may rest on something).
    :param carry_height: Height (m) above the destination at which a cube is carried.
    :param carry_speed: Largest translation command with a cube in the fingers (the 2 kg cube swings).
    :param clearance: Smallest distance (m) from the first cube and its goal of the spot where a blocking
        second cube is put.
    :param placed_tolerance: Distance (m) from its goal within which the first cube counts as placed (the
        task succeeds within 0.1 m for both cubes together).
    """

    task = "Stack"
    has_gripper = True
    N_SUB = 10
    RELOCATE, FIRST, SECOND, DONE = 0, 1, 2, 3
    APPROACH, DESCEND, GRASP, CARRY, LOWER, RELEASE, LIFT, FAILED = range(8)
    CUBE_SIZE = 0.04

    def __init__(
        self,
        kp: float = 20.0,
        kd: float = 0.2,
        max_speed: float = 0.6,
        approach_height: float = 0.05,
        grasp_steps: int = 3,
        release_steps: int = 2,
        lower_steps: int = 6,
        carry_height: float = 0.05,
        carry_speed: float = 0.5,
        clearance: float = 0.08,
        placed_tolerance: float = 0.04,
    ) -> None:
        super().__init__(kp, kd, max_speed)
        self.approach_height = approach_height
        self.grasp_steps = grasp_steps
        self.release_steps = release_steps
        self.lower_steps = lower_steps
        self.carry_height = carry_height
        self.carry_speed = carry_speed
        self.clearance = clearance
        self.placed_tolerance = placed_tolerance
        grid = np.linspace(-0.14, 0.14, 8)
        self._spots = np.stack(np.meshgrid(grid, grid), axis=-1).reshape(-1, 2)  # candidate spots for relocation

    def _select_job(self, state: PDState, mask: np.ndarray, cubes: np.ndarray, goals: np.ndarray) -> None:
        first_placed = (np.linalg.norm(cubes[:, 0, :2] - goals[:, 0, :2], axis=1) < self.placed_tolerance) & (
            cubes[:, 0, 2] < 0.75 * self.CUBE_SIZE
        )
        near_first_goal = np.linalg.norm(cubes[:, 1, :2] - goals[:, 0, :2], axis=1) < 1.5 * self.CUBE_SIZE
        on_first_cube = (np.linalg.norm(cubes[:, 1, :2] - cubes[:, 0, :2], axis=1) < 0.75 * self.CUBE_SIZE) & (
            cubes[:, 1, 2] > 0.75 * self.CUBE_SIZE
        )
        job = np.where(first_placed, self.SECOND, np.where(near_first_goal | on_first_cube, self.RELOCATE, self.FIRST))
        self._set_phase(state, mask, 0)
        state.phase[mask] = job[mask] * self.N_SUB + self.APPROACH

    def _job_targets(self, state: PDState, cubes: np.ndarray, goals: np.ndarray) -> tuple[np.ndarray, ...]:
        """Current job, sub-phase, cube handled and its destination."""
        rows = np.arange(len(state.phase))
        job, sub = state.phase // self.N_SUB, state.phase % self.N_SUB
        cube = cubes[rows, np.where(job == self.FIRST, 0, 1)]
        # The second cube goes on top of the first one where it actually lies (near enough to its goal)
        dest = np.where((job == self.FIRST)[:, None], goals[:, 0], cubes[:, 0] + np.array([0.0, 0.0, self.CUBE_SIZE]))
        # Relocation: the spot closest to the second cube that is clear of the first cube and of its goal
        blocked = (
            np.minimum(
                np.linalg.norm(self._spots[None] - goals[:, None, 0, :2], axis=2),
                np.linalg.norm(self._spots[None] - cubes[:, None, 0, :2], axis=2),
            )
            < self.clearance
        )
        distance = np.linalg.norm(self._spots[None] - cubes[:, None, 1, :2], axis=2) + 10.0 * blocked
        relocate = job == self.RELOCATE
        dest[relocate, :2] = self._spots[np.argmin(distance, axis=1)][relocate]
        dest[relocate, 2] = self.CUBE_SIZE / 2
        return job, sub, cube, dest

    def _compute_actions(self, obs: dict[str, np.ndarray], state: PDState) -> np.ndarray:
        n_envs = len(state.phase)
        ee = obs["observation"][:, EE_POS]
        cubes = np.stack([obs["observation"][:, 7:10], obs["observation"][:, 19:22]], axis=1)
        goals = obs["desired_goal"].reshape(n_envs, 2, 3)
        fresh = (state.phase % self.N_SUB == self.APPROACH) & (state.phase_steps == 0) & (state.phase < self.DONE * self.N_SUB)
        self._select_job(state, fresh, cubes, goals)  # episode start or replan

        job, sub, cube, dest = self._job_targets(state, cubes, goals)
        xy_err = np.linalg.norm(ee[:, :2] - cube[:, :2], axis=1)
        z_err = np.abs(ee[:, 2] - cube[:, 2])
        held = (xy_err < 0.025) & (z_err < 0.025)
        dest_xy = np.linalg.norm(cube[:, :2] - dest[:, :2], axis=1)
        dest_z = np.abs(cube[:, 2] - dest[:, 2])
        open_finger = state.failure == FAILURE_OPEN_FINGER

        def go(mask: np.ndarray, new_sub: int) -> None:
            self._set_phase(state, mask, 0)
            state.phase[mask] = job[mask] * self.N_SUB + new_sub

        slipped = (sub == self.CARRY) & ~held
        go(slipped & (state.failure == FAILURE_NONE), self.APPROACH)
        go(slipped & (state.failure != FAILURE_NONE), self.FAILED)
        go((sub == self.CARRY) & (state.failure == FAILURE_DROP) & (state.phase_steps >= state.drop_after), self.FAILED)
        lifted = (sub == self.LIFT) & (ee[:, 2] > dest[:, 2] + 0.05)
        self._set_phase(state, lifted, 0)
        state.phase[lifted] = np.minimum(job[lifted] + 1, self.DONE) * self.N_SUB
        self._select_job(state, lifted & (job + 1 < self.DONE), cubes, goals)
        go((sub == self.RELEASE) & (state.phase_steps >= self.release_steps), self.LIFT)
        placed = ((dest_z < 0.012) & (dest_xy < 0.015)) | (state.phase_steps >= self.lower_steps)
        go((sub == self.LOWER) & placed, self.RELEASE)
        go((sub == self.CARRY) & held & (dest_xy < 0.01), self.LOWER)
        grasped = (sub == self.GRASP) & (state.phase_steps >= self.grasp_steps)
        go(grasped & open_finger, self.FAILED)
        go(grasped & ~open_finger, self.CARRY)
        go((sub == self.DESCEND) & (xy_err < 0.01) & (z_err < 0.01), self.GRASP)
        go((sub == self.DESCEND) & (xy_err > 0.02), self.APPROACH)
        go((sub == self.APPROACH) & (xy_err < 0.01), self.DESCEND)
        state.phase_steps += 1

        job, sub, cube, dest = self._job_targets(state, cubes, goals)
        target = cube.copy()
        target[sub == self.APPROACH, 2] += self.approach_height
        # The heavy cube shifts in the fingers: steer the cube to the destination, not the end-effector
        carry, lower = sub == self.CARRY, sub == self.LOWER
        target[carry] = dest[carry] + np.array([0.0, 0.0, self.carry_height]) + ee[carry] - cube[carry]
        target[lower] = dest[lower] + ee[lower] - cube[lower]
        release, lift, failed = sub == self.RELEASE, sub == self.LIFT, sub == self.FAILED
        target[release] = ee[release]
        target[lift] = np.c_[ee[lift, :2], dest[lift, 2] + 0.08]
        target[failed] = dest[failed] + np.array([0.0, 0.0, self.carry_height])
        done = job == self.DONE
        target[done] = np.c_[ee[done, :2], goals[done, 1, 2] + 0.1]
        fingers = np.ones(n_envs)
        fingers[(sub == self.GRASP) | carry | lower] = -1.0
        fingers[(sub == self.GRASP) & open_finger] = 1.0
        speed = np.where(carry | lower, self.carry_speed, self.max_speed)
        return np.concatenate([self._pd(target, obs, speed), fingers[:, None]], axis=1)


_CONTROLLERS: dict[str, type[PandaPDController]] = {
    "Reach": ReachPDController,
    "Push": PushPDController,
    "PickAndPlace": PickAndPlacePDController,
    "Stack": StackPDController,
}


def parse_panda_env_id(env_id: str) -> str:
    """
    Task name of a panda-gym v3 env id, checking that a PD controller exists for it.

    :param env_id: Gymnasium env id, e.g. ``"PandaPickAndPlace-v3"`` (dense rewards accepted).
    :return: The task name (``"Reach"``, ``"Push"``, ``"PickAndPlace"`` or ``"Stack"``).
    :raises NotImplementedError: For joint control, or for tasks without a PD controller (Slide, Flip).
    """
    match = _ENV_ID_PATTERN.match(env_id)
    supported = ", ".join(SUPPORTED_ENV_IDS)
    if match is None or match.group("task") not in _CONTROLLERS:
        raise NotImplementedError(f"No PD expert for env {env_id!r}; supported envs: {supported}")
    if match.group("joints"):
        raise NotImplementedError(
            f"PD experts command the end-effector, joint control ({env_id!r}) is not supported; supported envs: {supported}"
        )
    return match.group("task")


def make_pd_controller(env_id: str, **kwargs: Any) -> PandaPDController:
    """
    Create the PD controller of a panda-gym v3 task.

    :param env_id: Gymnasium env id (``PandaReach-v3``, ``PandaPush-v3``, ``PandaPickAndPlace-v3``,
        ``PandaStack-v3``, or their ``Dense`` variants).
    :param kwargs: Keyword arguments of the controller class (gains, offsets).
    :return: The controller.
    :raises NotImplementedError: If there is no PD controller for ``env_id``.
    """
    return _CONTROLLERS[parse_panda_env_id(env_id)](**kwargs)
