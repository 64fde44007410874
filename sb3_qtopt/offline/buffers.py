"""Offline data into any SB3 replay buffer, marked offline where the buffer can tell offline from online."""

import warnings
from typing import Any

from stable_baselines3.common.buffers import BaseBuffer

from sb3_qtopt.offline.dataset import OfflineDataset
from sb3_qtopt.offline.minari_io import load_minari_dataset

# Set on the replay buffer once it holds offline data: it travels with save/load_replay_buffer
BUFFER_MARKER = "_pd_expert_offline_steps"


def offline_steps_in(buffer: Any) -> int:
    """
    Offline transitions a buffer already holds: our marker, or the buffer's own ``offline_fraction``.

    :param buffer: A replay buffer.
    :return: Number of offline transitions (0 for a buffer that cannot tell).
    """
    marked = int(getattr(buffer, BUFFER_MARKER, 0))
    if marked > 0:
        return marked
    fraction = getattr(buffer, "offline_fraction", None)
    if fraction is None:
        return 0
    return round(float(fraction) * buffer.size() * buffer.n_envs)


def check_dataset_fits(dataset: OfflineDataset, buffer: BaseBuffer, name: str) -> None:
    """
    Check that the observations and actions of a dataset have the buffer's structure and shapes.

    :param dataset: The dataset.
    :param buffer: The replay buffer.
    :param name: Name of the dataset in the error (its file or Minari id).
    :raises ValueError: On a mismatch, naming the dataset and the mismatching space.
    """
    obs_shape: Any = getattr(buffer, "obs_shape", None)
    problems = []
    if isinstance(obs_shape, dict) != isinstance(dataset.observations, dict):
        kind = "a dict" if isinstance(dataset.observations, dict) else "an array"
        problems.append(f"observation space: the dataset holds {kind} of observations, the buffer expects {obs_shape}")
    elif isinstance(obs_shape, dict):
        keys = set(dataset.observations)  # type: ignore[arg-type]
        if keys != set(obs_shape):
            problems.append(f"observation space: keys {sorted(keys)} in the dataset, {sorted(obs_shape)} in the buffer")
        else:
            for key, shape in obs_shape.items():
                found = dataset.observations[key].shape[1:]  # type: ignore[index]
                if found != tuple(shape):
                    problems.append(
                        f"observation space: key {key!r} has shape {found} in the dataset, {tuple(shape)} in the buffer"
                    )
    elif obs_shape is not None and dataset.observations.shape[1:] != tuple(obs_shape):  # type: ignore[union-attr]
        found = dataset.observations.shape[1:]  # type: ignore[union-attr]
        problems.append(f"observation space: shape {found} in the dataset, {tuple(obs_shape)} in the buffer")
    action_dim = getattr(buffer, "action_dim", None)
    if action_dim is not None and dataset.actions.shape[1] != action_dim:
        problems.append(f"action space: {dataset.actions.shape[1]} dimensions in the dataset, {action_dim} in the buffer")
    if problems:
        raise ValueError(f"Offline dataset {name!r} does not fit the replay buffer: " + "; ".join(problems))


def add_offline_data(
    replay_buffer: BaseBuffer,
    dataset: OfflineDataset,
    n_steps: int | None = None,
    progress_bar: bool = False,
    name: str = "offline dataset",
) -> int:
    """
    Add whole episodes of a dataset, in order, to a replay buffer as offline data.

    Episodes go through the buffer's ordinary ``add()`` with ``done`` at their last step (a time-out in the infos
    for truncations), split over the buffer's env slots as :meth:`OfflineDataset.iter_transitions` says, so that
    HER's episode bookkeeping holds. A buffer with ``offline_mode(enabled)`` (:class:`sb3_qtopt.HerHggReplayBuffer`,
    :class:`sb3_qtopt.EnergyDynamicBuffer`) marks them offline; any buffer gets a marker counting them, so a
    filling callback adds nothing again after ``load_replay_buffer``.

    :param replay_buffer: An SB3 replay buffer (``ReplayBuffer``, ``DictReplayBuffer``, ``HerReplayBuffer``...).
    :param dataset: The dataset.
    :param n_steps: Number of transitions to use (default: all); ``n_envs * (n_steps // n_envs)`` are added.
    :param progress_bar: Show a progress bar.
    :param name: Name of the dataset in errors.
    :return: Number of transitions added.
    :raises ValueError: If the dataset's observations or actions do not fit the buffer.
    """
    check_dataset_fits(dataset, replay_buffer, name)
    n_steps = dataset.n_steps if n_steps is None else n_steps
    capacity = replay_buffer.buffer_size * replay_buffer.n_envs
    if n_steps > capacity:
        warnings.warn(
            f"{n_steps} offline transitions do not fit in the replay buffer ({capacity}): the oldest are overwritten",
            stacklevel=2,
        )
    offline_mode = getattr(replay_buffer, "offline_mode", None)
    if callable(offline_mode):
        offline_mode(True)
    try:
        added = dataset.add_to_buffer(replay_buffer, n_steps, progress_bar=progress_bar)  # type: ignore[arg-type]
    finally:
        if callable(offline_mode):
            offline_mode(False)
    setattr(replay_buffer, BUFFER_MARKER, int(getattr(replay_buffer, BUFFER_MARKER, 0)) + added)
    return added


def load_minari_into_buffer(
    source: Any, replay_buffer: BaseBuffer, n_steps: int | None = None, progress_bar: bool = False
) -> int:
    """
    Add a local Minari dataset to a replay buffer as offline data, whole episodes in order (see :func:`add_offline_data`).

    :param source: A ``minari.MinariDataset``, a local dataset id or a dataset folder.
    :param replay_buffer: An SB3 replay buffer; its observation and action spaces must match the dataset's.
    :param n_steps: Number of transitions to use (default: all).
    :param progress_bar: Show a progress bar.
    :return: Number of transitions added.
    :raises ValueError: Naming the dataset and the mismatching space.
    """
    dataset = load_minari_dataset(source, replay_buffer.observation_space, replay_buffer.action_space)
    return add_offline_data(replay_buffer, dataset, n_steps, progress_bar, name=dataset.metadata["minari_dataset_id"])
