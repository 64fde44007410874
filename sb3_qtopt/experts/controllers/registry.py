"""The one registry of PD controllers: which panda-gym v3 and Fetch tasks have one, and which do not and why."""

import re
from typing import Any

from sb3_qtopt.common.envs import is_fetch_env_id
from sb3_qtopt.experts.controllers.base import PandaPDController
from sb3_qtopt.experts.controllers.fetch_pick_and_place import FetchPickAndPlacePDController
from sb3_qtopt.experts.controllers.fetch_push import FetchPushPDController
from sb3_qtopt.experts.controllers.fetch_reach import FetchReachPDController
from sb3_qtopt.experts.controllers.pick_and_place import PickAndPlacePDController
from sb3_qtopt.experts.controllers.push import PushPDController
from sb3_qtopt.experts.controllers.reach import ReachPDController
from sb3_qtopt.experts.controllers.slide import SlidePDController
from sb3_qtopt.experts.controllers.stack import StackPDController


def _by_task(*classes: type[PandaPDController]) -> dict[str, type[PandaPDController]]:
    registry: dict[str, type[PandaPDController]] = {}
    for cls in classes:
        if not cls.task or cls.task in registry or not hasattr(cls, "layout"):
            raise TypeError(f"{cls.__name__} needs a unique non-empty `task` and a `layout`")
        registry[cls.task] = cls
    return registry


# To add an expert: write its controller module, then list its class here
CONTROLLERS: dict[str, type[PandaPDController]] = _by_task(
    ReachPDController, PushPDController, PickAndPlacePDController, StackPDController, SlidePDController
)

# panda-gym v3 tasks without a PD controller, with the reason given in the error
UNSUPPORTED_TASKS: dict[str, str] = {
    "Flip": (
        "the goal is an orientation of the cube, which the position-only PD scripts do not control: the gripper cannot"
        " rotate, and a pushed cube slides instead of tipping over"
    ),
}

SUPPORTED_ENV_IDS: tuple[str, ...] = tuple(f"Panda{task}{dense}-v3" for task in CONTROLLERS for dense in ("", "Dense"))

_ENV_ID_PATTERN = re.compile(r"^Panda(?P<task>[A-Za-z]+?)(?P<joints>Joints)?(?P<dense>Dense)?-v3$")

# gymnasium-robotics Fetch tasks (the MuJoCo v4 envs), keyed by task name like CONTROLLERS
FETCH_CONTROLLERS: dict[str, type[PandaPDController]] = _by_task(
    FetchReachPDController, FetchPushPDController, FetchPickAndPlacePDController
)
FETCH_UNSUPPORTED_TASKS: dict[str, str] = {
    "Slide": "the goal lies out of the arm's reach, so the puck must be struck to slide there, not steered",
}
FETCH_ENV_IDS: tuple[str, ...] = tuple(f"Fetch{task}{dense}-v4" for task in FETCH_CONTROLLERS for dense in ("", "Dense"))
_FETCH_ENV_ID_PATTERN = re.compile(r"^Fetch(?P<task>[A-Za-z]+?)(?P<dense>Dense)?-v(?P<version>[0-9]+)$")


def parse_panda_env_id(env_id: str) -> str:
    """
    Task name of a panda-gym v3 env id, checking that a PD controller exists for it.

    :param env_id: Gymnasium env id, e.g. ``"PandaPickAndPlace-v3"`` (dense rewards accepted).
    :return: The task name, a key of ``CONTROLLERS``.
    :raises NotImplementedError: For joint control, or for tasks without a PD controller (``UNSUPPORTED_TASKS``).
    """
    match = _ENV_ID_PATTERN.match(env_id)
    supported = ", ".join(SUPPORTED_ENV_IDS)
    task = match.group("task") if match is not None else None
    if task not in CONTROLLERS:
        reason = f" ({UNSUPPORTED_TASKS[task]})" if task in UNSUPPORTED_TASKS else ""
        raise NotImplementedError(f"No PD expert for env {env_id!r}{reason}; supported envs: {supported}")
    if match.group("joints"):
        raise NotImplementedError(
            f"PD experts command the end-effector, joint control ({env_id!r}) is not supported; supported envs: {supported}"
        )
    return task


def parse_fetch_env_id(env_id: str) -> str:
    """
    Task name of a gymnasium-robotics Fetch env id, checking that a PD controller exists for it.

    :param env_id: Gymnasium env id, e.g. ``"FetchPickAndPlace-v4"`` (dense rewards accepted).
    :return: The task name, a key of ``FETCH_CONTROLLERS``.
    :raises NotImplementedError: For tasks without a PD controller (``FETCH_UNSUPPORTED_TASKS``) and for versions
        other than v4 (v1 runs on the old mujoco-py bindings; the layout is checked on v4 only).
    """
    match = _FETCH_ENV_ID_PATTERN.match(env_id)
    supported = ", ".join(FETCH_ENV_IDS)
    task = match.group("task") if match is not None else None
    if task not in FETCH_CONTROLLERS:
        reason = f" ({FETCH_UNSUPPORTED_TASKS[task]})" if task in FETCH_UNSUPPORTED_TASKS else ""
        raise NotImplementedError(f"No PD expert for env {env_id!r}{reason}; supported Fetch envs: {supported}")
    if match.group("version") != "4":
        raise NotImplementedError(f"The Fetch PD experts are made for the v4 envs, got {env_id!r}; supported: {supported}")
    return task


def make_pd_controller(env_id: str, **kwargs: Any) -> PandaPDController:
    """
    Create the PD controller of a panda-gym v3 task or of a gymnasium-robotics Fetch task.

    :param env_id: Gymnasium env id, one of ``SUPPORTED_ENV_IDS`` or ``FETCH_ENV_IDS``.
    :param kwargs: Keyword arguments of the controller class (gains, offsets).
    :return: The controller.
    :raises NotImplementedError: If there is no PD controller for ``env_id``.
    """
    if is_fetch_env_id(env_id):
        return FETCH_CONTROLLERS[parse_fetch_env_id(env_id)](**kwargs)
    return CONTROLLERS[parse_panda_env_id(env_id)](**kwargs)
