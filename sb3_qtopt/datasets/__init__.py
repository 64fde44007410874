"""Old import path of the offline-data functions, kept for existing scripts: they live in :mod:`sb3_qtopt.offline`.

Only the names below are kept; the submodules (``sb3_qtopt.datasets.store``...) moved to ``sb3_qtopt.offline``.
"""

from sb3_qtopt.offline import (
    BUFFER_MARKER,
    OfflineDataset,
    add_offline_data,
    check_minari_spaces,
    dataset_exists,
    load_minari_dataset,
    load_minari_into_buffer,
    load_offline_dataset,
    npz_to_minari,
    offline_steps_in,
    open_minari_dataset,
    save_minari_dataset,
    save_offline_dataset,
    space_difference,
)

__all__ = [
    "BUFFER_MARKER",
    "OfflineDataset",
    "add_offline_data",
    "check_minari_spaces",
    "dataset_exists",
    "load_minari_dataset",
    "load_minari_into_buffer",
    "load_offline_dataset",
    "npz_to_minari",
    "offline_steps_in",
    "open_minari_dataset",
    "save_minari_dataset",
    "save_offline_dataset",
    "space_difference",
]
