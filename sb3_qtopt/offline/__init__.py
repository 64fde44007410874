"""Offline data (paper, section 3): the dataset type, expert rollouts that make it, its ``.npz`` and Minari files,
and its replay into SB3 buffers (``ExpertCallback`` does all of it before learning).

Importing this package imports neither panda_gym, pybullet nor minari: the functions that make a Panda env register
panda-gym themselves, and those that read or write a Minari dataset import minari (the ``minari`` extra).
"""

from sb3_qtopt.offline.adapters import as_batch_expert, scale_actions, unscale_actions
from sb3_qtopt.offline.buffers import BUFFER_MARKER, add_offline_data, load_minari_into_buffer, offline_steps_in
from sb3_qtopt.offline.callback import ExpertCallback, PDExpertCallback
from sb3_qtopt.offline.dataset import FORMAT_VERSION, UNKNOWN_KIND, OfflineDataset
from sb3_qtopt.offline.minari_io import load_minari_dataset, open_minari_dataset, save_minari_dataset
from sb3_qtopt.offline.rollout import collect_expert_dataset, collect_offline_dataset
from sb3_qtopt.offline.spaces import check_minari_spaces, space_difference
from sb3_qtopt.offline.store import dataset_exists, load_offline_dataset, npz_to_minari, save_offline_dataset

__all__ = [
    "BUFFER_MARKER",
    "FORMAT_VERSION",
    "UNKNOWN_KIND",
    "ExpertCallback",
    "OfflineDataset",
    "PDExpertCallback",
    "add_offline_data",
    "as_batch_expert",
    "check_minari_spaces",
    "collect_expert_dataset",
    "collect_offline_dataset",
    "dataset_exists",
    "load_minari_dataset",
    "load_minari_into_buffer",
    "load_offline_dataset",
    "npz_to_minari",
    "offline_steps_in",
    "open_minari_dataset",
    "save_minari_dataset",
    "save_offline_dataset",
    "scale_actions",
    "space_difference",
    "unscale_actions",
]
