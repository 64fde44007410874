"""Scripted PD experts for panda-gym v3 and Fetch (paper, section 3), and the episode mixture of their offline data.

The rollouts that turn an expert into a dataset, and ``ExpertCallback``, are in :mod:`sb3_qtopt.offline`.
Importing this package does not import panda_gym (nor pybullet): the functions that make a Panda env register
panda-gym themselves (:func:`sb3_qtopt.common.envs.ensure_panda_gym_registered`).
"""

from sb3_qtopt.experts.controllers import (
    CONTROLLERS,
    SUPPORTED_ENV_IDS,
    UNSUPPORTED_TASKS,
    ObservationLayout,
    PandaPDController,
    PDState,
    PickAndPlacePDController,
    PushPDController,
    ReachPDController,
    SlidePDController,
    StackPDController,
    make_pd_controller,
)
from sb3_qtopt.experts.evaluation import evaluate_pd_controller
from sb3_qtopt.experts.failures import FAILURE_MODES, FailureMode
from sb3_qtopt.experts.mixture import (
    EPISODE_KINDS,
    MIXTURE_PRESETS,
    EpisodePlan,
    ExpertMixture,
    PDMixture,
    sample_episode_plans,
)

__all__ = [
    "CONTROLLERS",
    "EPISODE_KINDS",
    "FAILURE_MODES",
    "MIXTURE_PRESETS",
    "SUPPORTED_ENV_IDS",
    "UNSUPPORTED_TASKS",
    "EpisodePlan",
    "ExpertMixture",
    "FailureMode",
    "ObservationLayout",
    "PDMixture",
    "PDState",
    "PandaPDController",
    "PickAndPlacePDController",
    "PushPDController",
    "ReachPDController",
    "SlidePDController",
    "StackPDController",
    "evaluate_pd_controller",
    "make_pd_controller",
    "sample_episode_plans",
]
