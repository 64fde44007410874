"""sb3-qtopt: QT-Opt for Stable-Baselines3 with hindsight goals, energy-based prioritisation and PD-expert data."""

from sb3_qtopt.buffers import EnergyDynamicBuffer, HerHggReplayBuffer, HGGGoalWrapper
from sb3_qtopt.common.callbacks import OfflinePretrainCallback
from sb3_qtopt.common.wrappers import SeededResetWrapper
from sb3_qtopt.experts import ExpertMixture, PDMixture
from sb3_qtopt.hgg import HGGCallback
from sb3_qtopt.offline import (
    ExpertCallback,
    OfflineDataset,
    PDExpertCallback,
    load_minari_dataset,
    load_minari_into_buffer,
    npz_to_minari,
    save_minari_dataset,
)
from sb3_qtopt.qtopt import QTOpt
from sb3_qtopt.version import __version__

__all__ = [
    "EnergyDynamicBuffer",
    "ExpertCallback",
    "ExpertMixture",
    "HGGCallback",
    "HGGGoalWrapper",
    "HerHggReplayBuffer",
    "OfflineDataset",
    "OfflinePretrainCallback",
    "PDExpertCallback",
    "PDMixture",
    "QTOpt",
    "SeededResetWrapper",
    "__version__",
    "load_minari_dataset",
    "load_minari_into_buffer",
    "npz_to_minari",
    "save_minari_dataset",
]
