"""Input checks shared by the algorithm and the buffers: clear errors that name the argument."""

import numbers
from typing import Any

import numpy as np
from gymnasium import spaces


def check_int(name: str, value: Any, minimum: int | None = None) -> int:
    """
    :param name: Argument name, for the error message.
    :param value: The value given.
    :param minimum: Smallest allowed value, if any.
    :return: ``value`` as an ``int``.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an int, got {value!r} ({type(value).__name__})")
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return int(value)


def check_bool(name: str, value: Any) -> bool:
    """
    :param name: Argument name, for the error message.
    :param value: The value given.
    :return: ``value`` as a ``bool`` (a NumPy bool is accepted, a string or a number is not).
    """
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False, got {value!r} ({type(value).__name__})")
    return bool(value)


def check_float(name: str, value: Any, low: float | None = None, high: float | None = None, low_open: bool = False) -> float:
    """
    :param name: Argument name, for the error message.
    :param value: The value given.
    :param low: Lower bound, if any.
    :param high: Upper bound (inclusive), if any.
    :param low_open: Whether ``low`` itself is excluded.
    :return: ``value`` as a ``float``.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a number, got {value!r} ({type(value).__name__})")
    value = float(value)
    if not np.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    too_low = low is not None and (value <= low if low_open else value < low)
    too_high = high is not None and value > high
    if too_low or too_high:
        left = "(" if low_open else "["
        raise ValueError(f"{name} must be in {left}{low}, {high}], got {value}")
    return value


def _same_space(a: spaces.Space, b: spaces.Space) -> bool:
    if isinstance(a, spaces.Dict) and isinstance(b, spaces.Dict):
        return a.spaces.keys() == b.spaces.keys() and all(_same_space(a[k], b[k]) for k in a.spaces)
    return type(a) is type(b) and a.shape == b.shape and getattr(a, "dtype", None) == getattr(b, "dtype", None)


def check_buffer_spaces(buffer: Any, observation_space: spaces.Space, action_space: spaces.Space, source: str) -> None:
    """
    Raise ``ValueError`` when a replay buffer was made for other observation or action spaces.

    :param buffer: The replay buffer.
    :param observation_space: The model's observation space.
    :param action_space: The model's action space.
    :param source: Where the buffer comes from, for the message.
    """
    for label, ours in (("observation_space", observation_space), ("action_space", action_space)):
        theirs = getattr(buffer, label, None)
        if theirs is not None and not _same_space(theirs, ours):
            raise ValueError(
                f"the replay buffer from {source} was made for another environment: its {label} is {theirs}, "
                f"the model's is {ours}"
            )


def check_finite(name: str, value: Any, where: str = "") -> None:
    """
    Raise ``ValueError`` naming the key and position of the first NaN/inf in an array or dict of arrays.

    :param name: What the value is (``"observation"``, ``"reward"``, ...).
    :param value: An array, a number or a dict of arrays.
    :param where: Context appended to the message (e.g. ``" at timestep 1200"``).
    """
    items = value.items() if isinstance(value, dict) else [(None, value)]
    for key, array in items:
        array = np.asarray(array)
        if array.dtype.kind not in "fc":
            continue
        bad = ~np.isfinite(array)
        if bad.any():
            label = name if key is None else f"{name}[{key!r}]"
            position = tuple(int(i) for i in np.argwhere(bad)[0])
            raise ValueError(
                f"non-finite value {array[position]} in {label} at index {position}{where}: NaN/inf would poison "
                "the replay buffer and the critics; check the environment (or normalise / clip it)"
            )


def buffer_nbytes(buffer: Any) -> int:
    """
    :param buffer: A replay buffer.
    :return: Bytes of its numpy storage once full (arrays are allocated lazily, so this is what it grows to).
    """
    total = 0
    for value in vars(buffer).values():
        arrays = value.values() if isinstance(value, dict) else [value]
        total += sum(array.nbytes for array in arrays if isinstance(array, np.ndarray))
    return total


def describe_buffer_memory(buffer: Any) -> tuple[str, bool]:
    """
    :param buffer: A replay buffer.
    :return: A line stating its estimated size against the available memory, and whether it does not fit.
    """
    import psutil

    needed = buffer_nbytes(buffer)
    available = psutil.virtual_memory().available
    line = (
        f"replay buffer {type(buffer).__name__}: {buffer.buffer_size} x {buffer.n_envs} transitions, "
        f"estimated {needed / 2**30:.2f} GiB when full ({available / 2**30:.1f} GiB available)"
    )
    return line, needed > available
