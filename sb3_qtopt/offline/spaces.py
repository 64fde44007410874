"""Whether a dataset's observation and action spaces fit an env's, with the first difference in words."""

from typing import Any

import numpy as np
from gymnasium import spaces


def space_difference(dataset_space: spaces.Space, env_space: spaces.Space, bounds: bool) -> str | None:
    """
    First difference between a dataset's space and the env's, in words.

    :param dataset_space: Space stored in the dataset.
    :param env_space: Space of the env (or buffer).
    :param bounds: Compare ``Box`` bounds too (actions: their scaling depends on them).
    :return: The difference, or ``None`` when they match.
    """
    if type(dataset_space) is not type(env_space):
        return f"a {type(dataset_space).__name__} in the dataset, a {type(env_space).__name__} in the env"
    if isinstance(dataset_space, spaces.Dict):
        if set(dataset_space.spaces) != set(env_space.spaces):  # type: ignore[attr-defined]
            return f"keys {sorted(dataset_space.spaces)} in the dataset, {sorted(env_space.spaces)} in the env"  # type: ignore[attr-defined]
        for key, subspace in dataset_space.spaces.items():
            difference = space_difference(subspace, env_space[key], bounds)  # type: ignore[index]
            if difference is not None:
                return f"key {key!r}: {difference}"
        return None
    if isinstance(dataset_space, spaces.Box):
        assert isinstance(env_space, spaces.Box)
        if dataset_space.shape != env_space.shape:
            return f"shape {dataset_space.shape} in the dataset, {env_space.shape} in the env"
        same_bounds = np.allclose(dataset_space.low, env_space.low) and np.allclose(dataset_space.high, env_space.high)
        if bounds and not same_bounds:
            found, expected = f"{dataset_space.low}..{dataset_space.high}", f"{env_space.low}..{env_space.high}"
            return f"bounds {found} in the dataset, {expected} in the env"
        return None
    return None if dataset_space == env_space else f"{dataset_space} in the dataset, {env_space} in the env"


def check_minari_spaces(
    dataset: Any, observation_space: spaces.Space | None = None, action_space: spaces.Space | None = None
) -> None:
    """
    Check a Minari dataset's spaces against an env's: observation structure and shapes, action shape and bounds.

    :param dataset: The ``minari.MinariDataset``.
    :param observation_space: The env's observation space (``None``: not checked).
    :param action_space: The env's action space (``None``: not checked).
    :raises ValueError: Naming the dataset and the mismatching space.
    """
    for label, env_space, dataset_space, bounds in (
        ("observation", observation_space, dataset.observation_space, False),
        ("action", action_space, dataset.action_space, True),
    ):
        difference = None if env_space is None else space_difference(dataset_space, env_space, bounds)
        if difference is not None:
            raise ValueError(
                f"Minari dataset {dataset.id!r} does not match the env: its {label} space differs ({difference}).\n"
                f"  dataset: {dataset_space}\n  env:     {env_space}"
            )
