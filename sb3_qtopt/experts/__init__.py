"""Scripted PD experts for panda-gym v3 and the offline data they generate (paper, section 3)."""

import panda_gym  # noqa: F401  (registers the Panda envs with gymnasium)

from sb3_qtopt.experts.callback import PDExpertCallback
from sb3_qtopt.experts.controllers import (
    SUPPORTED_ENV_IDS,
    PandaPDController,
    PDState,
    PickAndPlacePDController,
    PushPDController,
    ReachPDController,
    make_pd_controller,
)
from sb3_qtopt.experts.dataset import FORMAT_VERSION, OfflineDataset
from sb3_qtopt.experts.evaluation import evaluate_pd_controller
from sb3_qtopt.experts.mixture import EPISODE_KINDS, FAILURE_MODES, EpisodePlan, PDMixture, sample_episode_plans
from sb3_qtopt.experts.rollout import collect_offline_dataset

__all__ = [
    "EPISODE_KINDS",
    "FAILURE_MODES",
    "FORMAT_VERSION",
    "SUPPORTED_ENV_IDS",
    "EpisodePlan",
    "OfflineDataset",
    "PDExpertCallback",
    "PDMixture",
    "PDState",
    "PandaPDController",
    "PickAndPlacePDController",
    "PushPDController",
    "ReachPDController",
    "collect_offline_dataset",
    "evaluate_pd_controller",
    "make_pd_controller",
    "sample_episode_plans",
]
