"""Base class of the PD controllers of the gymnasium-robotics Fetch tasks (MuJoCo, v4 envs)."""

from typing import ClassVar

import numpy as np

from sb3_qtopt.experts.controllers.base import PandaPDController
from sb3_qtopt.experts.controllers.layout import FetchObservationLayout


class FetchPDController(PandaPDController):
    """
    Base class of the vectorised PD controllers of the Fetch tasks.

    The Fetch arm is driven like panda-gym's: the first three action entries move the grip (times 0.05 m, through
    a MuJoCo mocap body re-anchored at the grip every step), the fourth commands the fingers (ignored where the
    gripper is blocked, i.e. Reach and Push). The action therefore always has 4 entries. The observation's
    velocities are per env step: the PD law converts them to m/s, so the gains mean the same as for panda-gym.

    A subclass sets ``task`` (the gymnasium-robotics task name, e.g. ``"PickAndPlace"``) and ``layout``, implements
    ``_compute_actions``, and is listed in ``FETCH_CONTROLLERS`` of ``controllers/registry.py``.

    :param kp: Proportional gain on the grip position error (in action units per metre).
    :param kd: Derivative gain on the grip velocity (action units per m/s).
    :param max_speed: Largest norm of the translation command.
    """

    layout: ClassVar[FetchObservationLayout]  # type: ignore[assignment]
    # Table height (z of an object resting on it) in the Fetch tasks' world frame
    TABLE_OBJECT_Z: ClassVar[float] = 0.42489
    OBJECT_SIZE: ClassVar[float] = 0.05  # edge of the Fetch cube (m)

    @property
    def action_dim(self) -> int:
        """Dimension of the action: always 4 (the finger command is ignored where the gripper is blocked)."""
        return 4

    def _ee_velocity(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Grip velocity (m/s) of a batch: the observation's is per env step."""
        return obs["observation"][:, self.layout.ee_velocity] / self.layout.step_duration

    @staticmethod
    def _with_fingers(translation: np.ndarray, fingers: np.ndarray | float = 0.0) -> np.ndarray:
        """Append the finger command (``1`` open, ``-1`` closed) to a translation command ``(n_envs, 3)``."""
        column = np.broadcast_to(np.asarray(fingers, dtype=np.float64), (len(translation),))
        return np.concatenate([translation, column[:, None]], axis=1)
