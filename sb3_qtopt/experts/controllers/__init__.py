"""Scripted, vectorised PD controllers for the panda-gym v3 end-effector tasks and the gymnasium-robotics Fetch tasks
(one module per task)."""

from sb3_qtopt.experts.controllers.base import PandaPDController, PDState
from sb3_qtopt.experts.controllers.fetch_base import FetchPDController
from sb3_qtopt.experts.controllers.fetch_pick_and_place import FetchPickAndPlacePDController
from sb3_qtopt.experts.controllers.fetch_push import FetchPushPDController
from sb3_qtopt.experts.controllers.fetch_reach import FetchReachPDController
from sb3_qtopt.experts.controllers.layout import FetchObjectLayout, FetchObservationLayout, ObjectLayout, ObservationLayout
from sb3_qtopt.experts.controllers.pick_and_place import PickAndPlacePDController
from sb3_qtopt.experts.controllers.push import PushPDController
from sb3_qtopt.experts.controllers.reach import ReachPDController
from sb3_qtopt.experts.controllers.registry import (
    CONTROLLERS,
    FETCH_CONTROLLERS,
    FETCH_ENV_IDS,
    FETCH_UNSUPPORTED_TASKS,
    SUPPORTED_ENV_IDS,
    UNSUPPORTED_TASKS,
    make_pd_controller,
    parse_fetch_env_id,
    parse_panda_env_id,
)
from sb3_qtopt.experts.controllers.slide import SlidePDController
from sb3_qtopt.experts.controllers.stack import StackPDController
from sb3_qtopt.experts.failures import FailureMode

# Old names, kept importable: the task names and the injected-failure codes (now FailureMode members)
SUPPORTED_TASKS = tuple(CONTROLLERS)
FAILURE_NONE = FailureMode.NONE
FAILURE_OPEN_FINGER = FailureMode.OPEN_FINGER
FAILURE_DROP = FailureMode.DROP

__all__ = [
    "CONTROLLERS",
    "FETCH_CONTROLLERS",
    "FETCH_ENV_IDS",
    "FETCH_UNSUPPORTED_TASKS",
    "SUPPORTED_ENV_IDS",
    "UNSUPPORTED_TASKS",
    "FetchObjectLayout",
    "FetchObservationLayout",
    "FetchPDController",
    "FetchPickAndPlacePDController",
    "FetchPushPDController",
    "FetchReachPDController",
    "ObjectLayout",
    "ObservationLayout",
    "PDState",
    "PandaPDController",
    "PickAndPlacePDController",
    "PushPDController",
    "ReachPDController",
    "SlidePDController",
    "StackPDController",
    "make_pd_controller",
    "parse_fetch_env_id",
    "parse_panda_env_id",
]
