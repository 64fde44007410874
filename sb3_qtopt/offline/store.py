"""Where offline data lives, behind one load/save pair: a ``.npz`` file or a local Minari dataset.

A location is read as:

1. a path ending in ``.npz``: an :class:`OfflineDataset` file (``OfflineDataset.save``/``load``);
2. an existing folder holding a Minari dataset (the dataset's folder or its ``data`` folder);
3. a Minari dataset id ``(namespace/)name-v<version>``: ``$MINARI_DATASETS_PATH/<id>`` (default root
   ``~/.minari/datasets``), read when it exists, else created there.
"""

import os
from typing import Any

from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec

from sb3_qtopt.offline.dataset import OfflineDataset

Location = str | os.PathLike


def is_npz(location: Location) -> bool:
    """
    Whether a location names a ``.npz`` file.

    :param location: The location.
    :return: ``True`` for a ``.npz`` path.
    """
    return os.fspath(location).endswith(".npz")


def check_location(location: Location) -> None:
    """
    Check that a location is one of the three accepted forms (see the module docstring).

    :param location: The location.
    :raises ValueError: If it is neither a ``.npz`` path, an existing Minari dataset folder nor a Minari dataset id.
    """
    if is_npz(location):
        return
    from sb3_qtopt.offline.minari_io import is_minari_id, minari_data_path

    if minari_data_path(location) is None and not is_minari_id(os.fspath(location)):
        raise ValueError(
            f"Offline dataset location {os.fspath(location)!r} is neither a .npz file, a folder holding a Minari dataset, "
            "nor a Minari dataset id '(namespace/)name-v<version>'"
        )


def dataset_exists(location: Location) -> bool:
    """
    Whether there is a dataset at a location.

    :param location: The location.
    :return: ``True`` when the ``.npz`` file or the local Minari dataset exists.
    """
    if is_npz(location):
        return os.path.isfile(location)
    from sb3_qtopt.offline.minari_io import minari_data_path

    return minari_data_path(location) is not None


def load_offline_dataset(
    location: Location,
    env_id: str | None = None,
    observation_space: spaces.Space | None = None,
    action_space: spaces.Space | None = None,
) -> OfflineDataset:
    """
    Read the dataset at a location.

    :param location: A ``.npz`` path, a Minari dataset folder or a local Minari dataset id.
    :param env_id: If given, the env id the data must come from (when the dataset records one).
    :param observation_space: The env's observation space, checked against a Minari dataset's.
    :param action_space: The env's action space, checked against a Minari dataset's.
    :return: The dataset.
    :raises ValueError: If the env id or the spaces do not match.
    """
    if is_npz(location):
        return OfflineDataset.load(location, env_id=env_id)
    from sb3_qtopt.offline.minari_io import load_minari_dataset

    dataset = load_minari_dataset(location, observation_space, action_space)
    if env_id and dataset.env_id and dataset.env_id != env_id:
        raise ValueError(f"Minari dataset {os.fspath(location)!r} was recorded on {dataset.env_id!r}, not on {env_id!r}")
    return dataset


def save_offline_dataset(
    dataset: OfflineDataset,
    location: Location,
    observation_space: spaces.Space | None = None,
    action_space: spaces.Space | None = None,
    env_spec: EnvSpec | str | None = None,
) -> None:
    """
    Write a dataset to a ``.npz`` file or as a new local Minari dataset.

    :param dataset: The dataset.
    :param location: A ``.npz`` path or a new Minari dataset id.
    :param observation_space: The env's observation space (Minari only).
    :param action_space: The env's action space (Minari only).
    :param env_spec: The env's spec or id, stored in a Minari dataset.
    :raises ValueError: If ``location`` is neither, or a Minari dataset lacks its spaces.
    """
    if is_npz(location):
        dataset.save(location)
        return
    from sb3_qtopt.offline.minari_io import is_minari_id, save_minari_dataset

    name = os.fspath(location)
    if not is_minari_id(name):
        raise ValueError(
            f"Cannot write a dataset to {name!r}: give a .npz path or a Minari dataset id '(namespace/)name-v<version>'"
        )
    if observation_space is None or action_space is None:
        raise ValueError(f"Writing the Minari dataset {name!r} needs the env's observation and action spaces")
    save_minari_dataset(dataset, name, observation_space, action_space, env_spec=env_spec)


def npz_to_minari(
    npz_path: Location,
    dataset_id: str,
    observation_space: spaces.Space | None = None,
    action_space: spaces.Space | None = None,
    **kwargs: Any,
) -> Any:
    """
    Convert a ``.npz`` offline dataset into a new local Minari dataset (episodes, kinds, failures, metadata kept).

    :param npz_path: The ``.npz`` file.
    :param dataset_id: New Minari dataset id.
    :param observation_space: The env's observation space (default: made from the file's env id).
    :param action_space: The env's action space (default: made from the file's env id).
    :param kwargs: Further arguments of :func:`sb3_qtopt.offline.save_minari_dataset` (``author``, ``description``...).
    :return: The ``minari.MinariDataset``.
    """
    import gymnasium as gym

    from sb3_qtopt.common.envs import ensure_panda_gym_registered
    from sb3_qtopt.offline.minari_io import save_minari_dataset

    dataset = OfflineDataset.load(npz_path)
    env_spec = None
    if dataset.env_id:
        ensure_panda_gym_registered(dataset.env_id)
        env_spec = gym.spec(dataset.env_id)
    if observation_space is None or action_space is None:
        if env_spec is None:
            raise ValueError(f"{os.fspath(npz_path)!r} records no env id: pass observation_space and action_space")
        env = gym.make(env_spec)
        observation_space = observation_space or env.observation_space
        action_space = action_space or env.action_space
        env.close()
    return save_minari_dataset(dataset, dataset_id, observation_space, action_space, env_spec=env_spec, **kwargs)
