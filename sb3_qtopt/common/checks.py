"""Input checks shared by the algorithm and the buffers: clear errors that name the argument."""

import numbers
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.type_aliases import TrainFrequencyUnit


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


def check_train_freq(train_freq: Any) -> None:
    """
    Refuse a ``train_freq`` that SB3 would only reject once ``learn()`` runs (its assert on ``0``) or not at all.

    :param train_freq: An int number of steps or a ``(frequency, "step" | "episode")`` tuple.
    """
    if isinstance(train_freq, tuple):
        if len(train_freq) != 2:
            raise ValueError(f"train_freq must be an int or a (frequency, unit) tuple like (4, 'step'), got {train_freq!r}")
        frequency, unit = train_freq
        try:
            TrainFrequencyUnit(unit)
        except ValueError:
            raise ValueError(f"train_freq's unit must be 'step' or 'episode', got {unit!r}") from None
    else:
        frequency = train_freq
    # A Python int, and ValueError for a wrong type too, as SB3's own train_freq check (a NumPy int fails there).
    if isinstance(frequency, bool) or not isinstance(frequency, int):
        kind = type(frequency).__name__
        raise ValueError(f"train_freq must be an int (or an (int, unit) tuple), got {frequency!r} ({kind})")
    if frequency < 1:
        raise ValueError(f"train_freq must be >= 1 (steps or episodes collected between updates), got {frequency}")


def check_schedule_value(name: str, value: Any, progress_remaining: float) -> float:
    """
    Refuse what a schedule returned when it is not a finite number >= 0.

    :param name: The schedule's argument name (``"learning_rate"``).
    :param value: What the schedule returned.
    :param progress_remaining: Where it was evaluated (1 at the start of training, 0 at the end).
    :return: ``value`` as a ``float``.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not np.isfinite(value) or value < 0:
        raise ValueError(
            f"the {name} schedule returned {value!r} at progress_remaining={progress_remaining:g}: "
            "it must return a finite number >= 0 for every progress_remaining in [0, 1]"
        )
    return float(value)


def check_learning_rate(learning_rate: Any) -> None:
    """
    A constant learning rate must be a finite number > 0; a schedule must give a finite number >= 0 at the start.

    :param learning_rate: A number or a schedule (``progress_remaining -> value``).
    """
    if callable(learning_rate):
        check_schedule_value("learning_rate", learning_rate(1.0), 1.0)
    else:
        check_float("learning_rate", learning_rate, low=0.0, low_open=True)


def check_total_timesteps(total_timesteps: Any) -> None:
    """
    Refuse a training length of zero or less before anything starts (SB3 would silently do nothing).

    :param total_timesteps: Number of env steps to train for (an int, or a float such as ``1e5``, as SB3 takes).
    """
    if isinstance(total_timesteps, bool) or not isinstance(total_timesteps, numbers.Real):
        raise TypeError(f"total_timesteps must be a number of env steps, got {total_timesteps!r}")
    if not np.isfinite(total_timesteps) or total_timesteps <= 0:
        raise ValueError(f"total_timesteps must be a finite number > 0 of env steps to train for, got {total_timesteps}")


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
