"""
Hybrid action spaces (a ``Dict`` or ``Tuple`` of continuous and discrete parts) as one flat ``Box``.

QT-Opt's CEM, Q-networks and replay buffers work on a flat vector: first every continuous part, scaled to
``[-1, 1]`` (as SB3 scales a ``Box``), then one one-hot block per discrete choice. :class:`HybridActionLayout` is the
one home of the conversion between the env's actions and that vector; the algorithm converts at the env boundary
only, so buffers, HER relabelling and the Bellman targets only ever see flat actions.

Discrete parts and their blocks:

- ``Discrete(n)``: one block of ``n`` columns;
- ``MultiDiscrete(nvec)``: one block per entry (``nvec[i]`` columns each), in C order of ``nvec``;
- ``MultiBinary(n)``: one two-column block per bit (``[1, 0]`` is 0, ``[0, 1]`` is 1), so that every bit is a choice
  of its own for the CEM, like the entries of a ``MultiDiscrete``.
"""

from collections.abc import Hashable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

HYBRID_SPACE_TYPES = (spaces.Dict, spaces.Tuple)
_PART_TYPES = "Box (bounded), Discrete, MultiDiscrete or MultiBinary"


def is_hybrid_space(space: spaces.Space) -> bool:
    """
    Whether ``space`` is a composite (``Dict`` or ``Tuple``) action space, for :class:`HybridActionLayout`.

    :param space: An action space.
    :return: ``True`` for a ``gymnasium.spaces.Dict`` or ``Tuple``.
    """
    return isinstance(space, HYBRID_SPACE_TYPES)


@dataclass(frozen=True)
class DiscreteBlock:
    """
    One discrete choice: a block of one-hot columns in the flat action.

    :param part: Label of the space's part it belongs to (e.g. ``"gripper"``, ``"buttons[2]"``).
    :param start: Its first column in the flat action.
    :param size: Its number of choices (columns).
    """

    part: str
    start: int
    size: int


@dataclass(frozen=True)
class _Part:
    key: Hashable
    label: str
    space: spaces.Space
    columns: slice  # continuous columns (Box) or the columns of its blocks
    n_blocks: int = 0  # discrete blocks of the part (0 for a Box)


def _label(key: Hashable) -> str:
    return repr(key) if isinstance(key, str) else f"[{key}]"


def _check_part(label: str, space: spaces.Space) -> None:
    if isinstance(space, HYBRID_SPACE_TYPES):
        raise ValueError(
            f"action space part {label}: a nested {type(space).__name__} is not supported; flatten it into the top-level "
            f"space (one part per leaf, e.g. 'arm_xyz', 'gripper'), each a {_PART_TYPES}"
        )
    if isinstance(space, spaces.Box):
        low, high = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
        if not (np.isfinite(low).all() and np.isfinite(high).all()):
            raise ValueError(
                f"action space part {label}: {space} is unbounded; give the Box finite low and high (e.g. Box(-1, 1, shape)),"
                " since the CEM searches inside the bounds"
            )
        if not (high > low).all():
            raise ValueError(f"action space part {label}: {space} has high <= low somewhere; every dimension needs low < high")
        if space.shape is None or int(np.prod(space.shape)) == 0:
            raise ValueError(f"action space part {label}: {space} has no dimension; drop the part")
        return
    if isinstance(space, spaces.Discrete):
        return
    if isinstance(space, spaces.MultiDiscrete):
        if np.asarray(space.nvec).size == 0:
            raise ValueError(f"action space part {label}: {space} has no entry; drop the part")
        return
    if isinstance(space, spaces.MultiBinary):
        if int(np.prod(space.shape)) == 0:
            raise ValueError(f"action space part {label}: {space} has no bit; drop the part")
        return
    raise ValueError(
        f"action space part {label}: {type(space).__name__} is not supported; QTOpt's hybrid actions take {_PART_TYPES} "
        "parts (encode the choice as a Discrete or MultiDiscrete part)"
    )


class HybridActionLayout:
    """
    Where each part of a ``Dict``/``Tuple`` action space lives in QT-Opt's flat action, and the conversions.

    The flat action is the continuous parts (in the space's part order), each ``Box`` flattened and scaled to
    ``[-1, 1]``, followed by the one-hot blocks of the discrete parts (``blocks``, in part order). Its attributes:
    ``action_space`` (the space given), ``continuous_dim`` (the continuous columns), ``flat_dim`` (all columns),
    ``blocks`` (a :class:`DiscreteBlock` per choice) and ``flat_space``, the ``Box`` the buffers and critics are built
    with (``[-1, 1]`` for continuous columns, ``[0, 1]`` for one-hot ones).

    :param action_space: A ``gymnasium.spaces.Dict`` or ``Tuple`` of bounded ``Box``, ``Discrete``, ``MultiDiscrete``
        and ``MultiBinary`` parts (no nesting).
    :raises ValueError: For any other space, naming the part at fault and the fix.
    """

    def __init__(self, action_space: spaces.Space) -> None:
        if not is_hybrid_space(action_space):
            raise ValueError(f"HybridActionLayout needs a Dict or Tuple action space, got {action_space}")
        items = list(action_space.spaces.items()) if isinstance(action_space, spaces.Dict) else list(enumerate(action_space))
        if not items:
            raise ValueError(f"the action space {action_space} has no part; give it at least one {_PART_TYPES} part")
        for key, part in items:
            _check_part(_label(key), part)
        self.action_space = action_space
        continuous = [(key, part) for key, part in items if isinstance(part, spaces.Box)]
        discrete = [(key, part) for key, part in items if not isinstance(part, spaces.Box)]
        parts: dict[Hashable, _Part] = {}
        column = 0
        lows, highs = [], []
        for key, part in continuous:
            size = int(np.prod(part.shape))
            parts[key] = _Part(key, _label(key), part, slice(column, column + size))
            lows.append(np.asarray(part.low, np.float64).reshape(-1))
            highs.append(np.asarray(part.high, np.float64).reshape(-1))
            column += size
        self.continuous_dim = column
        blocks: list[DiscreteBlock] = []
        for key, part in discrete:
            sizes = self._block_sizes(part)
            first = column
            for index, size in enumerate(sizes):
                label = str(key) if isinstance(part, spaces.Discrete) else f"{key}[{index}]"
                blocks.append(DiscreteBlock(label, column, size))
                column += size
            parts[key] = _Part(key, _label(key), part, slice(first, column), len(sizes))
        self.flat_dim = column
        self.blocks: tuple[DiscreteBlock, ...] = tuple(blocks)
        # Parts in the space's own order, so that actions are rebuilt as gymnasium gives them.
        self._parts = [parts[key] for key, _ in items]
        self._low = np.concatenate(lows) if lows else np.zeros(0)
        self._high = np.concatenate(highs) if highs else np.zeros(0)
        flat_low = np.concatenate([-np.ones(self.continuous_dim), np.zeros(self.flat_dim - self.continuous_dim)])
        self.flat_space = spaces.Box(flat_low.astype(np.float32), np.ones(self.flat_dim, np.float32), dtype=np.float32)

    @staticmethod
    def _block_sizes(part: spaces.Space) -> list[int]:
        if isinstance(part, spaces.Discrete):
            return [int(part.n)]
        if isinstance(part, spaces.MultiDiscrete):
            return [int(n) for n in np.asarray(part.nvec).reshape(-1)]
        return [2] * int(np.prod(part.shape))  # MultiBinary: one two-way block per bit

    @property
    def block_sizes(self) -> tuple[int, ...]:
        """Number of choices of each discrete block, in flat order (what :func:`~sb3_qtopt.qtopt.cem.cem_maximize` takes)."""
        return tuple(block.size for block in self.blocks)

    def __repr__(self) -> str:
        parts = ", ".join(f"{part.label}: columns {part.columns.start}:{part.columns.stop}" for part in self._parts)
        return f"HybridActionLayout({parts}; flat_dim={self.flat_dim})"

    # Env actions -> flat

    def _part_values(self, actions: Any) -> tuple[list[np.ndarray], bool]:
        """Per part, its values as a batch ``(n, ...)``; and whether ``actions`` was a batch."""
        # A list (or an object array, as np.array of dicts gives) holds one action per env
        if isinstance(actions, list) or (isinstance(actions, np.ndarray) and actions.dtype == object):
            elements = list(actions)
            if not elements:
                raise ValueError("to_flat got an empty batch of actions")
            result = []
            for part in self._parts:
                value = np.asarray([self._get(element, part) for element in elements])
                if value.shape[1:] != self._shape(part):
                    raise ValueError(f"action part {part.label} has shape {value.shape[1:]}, expected {self._shape(part)}")
                result.append(value)
            return result, True
        values = [np.asarray(self._get(actions, part)) for part in self._parts]
        first, first_part = values[0], self._parts[0]
        batched = first.ndim == len(self._shape(first_part)) + 1
        result = []
        for value, part in zip(values, self._parts, strict=True):
            shape = self._shape(part)
            if value.ndim != len(shape) + int(batched) or tuple(value.shape[int(batched) :]) != shape:
                raise ValueError(
                    f"action part {part.label} has shape {value.shape}, expected {shape}"
                    + (
                        f" (or (n, *{shape}) for a batch)"
                        if not batched
                        else f" after the batch dimension of part {first_part.label}"
                    )
                )
            result.append(value if batched else value[None])
        return result, batched

    def _get(self, action: Any, part: _Part) -> Any:
        try:
            return action[part.key]
        except (KeyError, IndexError, TypeError) as error:
            raise ValueError(f"the action {action!r} has no part {part.label} of the space {self.action_space}") from error

    @staticmethod
    def _shape(part: _Part) -> tuple[int, ...]:
        return tuple(part.space.shape or ())

    def to_flat(self, actions: Any) -> np.ndarray:
        """
        Flat actions from actions of the env's space.

        :param actions: One action (a dict or tuple, as the space samples), a list of them (one per env), or a dict/tuple
            whose parts carry a leading batch dimension.
        :return: ``(flat_dim,)`` for one action, ``(n, flat_dim)`` for a batch, in float32.
        :raises ValueError: For a discrete value outside its part, or a part of the wrong shape.
        """
        values, batched = self._part_values(actions)
        n = values[0].shape[0]
        flat = np.zeros((n, self.flat_dim), np.float64)
        for value, part in zip(values, self._parts, strict=True):
            if isinstance(part.space, spaces.Box):
                columns = part.columns
                low, high = self._low[columns], self._high[columns]
                scaled = 2.0 * (value.reshape(n, -1).astype(np.float64) - low) / (high - low) - 1.0
                flat[:, columns] = np.clip(scaled, -1.0, 1.0)
                continue
            choices = self._choices(value.reshape(n, -1), part)
            column = part.columns.start
            for block, sizes in enumerate(self._block_sizes(part.space)):
                flat[np.arange(n), column + choices[:, block]] = 1.0
                column += sizes
        flat32 = flat.astype(np.float32)
        return flat32 if batched else flat32[0]

    def _choices(self, value: np.ndarray, part: _Part) -> np.ndarray:
        """Index of the choice of each block ``(n, n_blocks)`` (checked to lie in the part)."""
        space = part.space
        if isinstance(space, spaces.MultiBinary):
            start, sizes = np.zeros(part.n_blocks, np.int64), np.full(part.n_blocks, 2)
        elif isinstance(space, spaces.Discrete):
            start, sizes = np.array([int(space.start)]), np.array([int(space.n)])
        else:
            start = np.asarray(space.start, np.int64).reshape(-1)
            sizes = np.asarray(space.nvec, np.int64).reshape(-1)
        if not np.all(np.isclose(value, np.round(value))):
            raise ValueError(f"action part {part.label}: discrete values must be integers, got {value.tolist()}")
        choices = np.round(value).astype(np.int64) - start
        if ((choices < 0) | (choices >= sizes)).any():
            raise ValueError(f"action part {part.label}: {(choices + start).tolist()} lies outside {space}")
        return choices

    # Flat -> env actions

    def from_flat(self, flat: np.ndarray) -> Any:
        """
        Actions of the env's space from flat actions (each block's largest column is its choice).

        :param flat: ``(flat_dim,)`` or ``(n, flat_dim)`` flat actions (continuous columns are clipped to ``[-1, 1]``).
        :return: One action (a dict or tuple, as the space samples) for a 1-D input, else a list of ``n`` actions (what
            a ``VecEnv`` steps with, one per env).
        """
        flat = np.asarray(flat)
        single = flat.ndim == 1
        if flat.shape[-1:] != (self.flat_dim,):
            raise ValueError(f"from_flat needs flat actions of {self.flat_dim} columns, got shape {flat.shape}")
        flat = flat.reshape(-1, self.flat_dim)
        n = flat.shape[0]
        continuous = np.clip(flat[:, : self.continuous_dim].astype(np.float64), -1.0, 1.0)
        unscaled = self._low + 0.5 * (continuous + 1.0) * (self._high - self._low)
        per_part = []
        for part in self._parts:
            space = part.space
            if isinstance(space, spaces.Box):
                values = np.clip(unscaled[:, part.columns], self._low[part.columns], self._high[part.columns])
                per_part.append(values.astype(space.dtype).reshape(n, *space.shape))
                continue
            choices, column = [], part.columns.start
            for size in self._block_sizes(part.space):
                choices.append(flat[:, column : column + size].argmax(axis=1))
                column += size
            index = np.stack(choices, axis=1)
            if isinstance(space, spaces.Discrete):
                per_part.append((index[:, 0] + int(space.start)).astype(space.dtype))
            elif isinstance(space, spaces.MultiDiscrete):
                start = np.asarray(space.start, np.int64).reshape(-1)
                per_part.append((index + start).astype(space.dtype).reshape(n, *space.shape))
            else:
                per_part.append(index.astype(space.dtype).reshape(n, *space.shape))
        actions = [self._element([values[row] for values in per_part]) for row in range(n)]
        return actions[0] if single else actions

    def _element(self, values: Sequence[Any]) -> Any:
        if isinstance(self.action_space, spaces.Dict):
            return {part.key: value for part, value in zip(self._parts, values, strict=True)}
        return tuple(values)

    # Random and noisy flat actions

    def sample_flat(self, n: int, rng: Any = np.random) -> np.ndarray:
        """
        Uniformly random valid flat actions: continuous columns uniform in ``[-1, 1]``, one uniform choice per block.

        :param n: Number of actions.
        :param rng: Source of ``random(size)`` (``numpy.random``, the default, as QTOpt's Box exploration, or a Generator).
        :return: ``(n, flat_dim)`` float32.
        """
        flat = np.zeros((n, self.flat_dim), np.float32)
        flat[:, : self.continuous_dim] = 2.0 * rng.random((n, self.continuous_dim)) - 1.0
        if self.blocks:
            uniforms = rng.random((n, len(self.blocks)))
            for index, block in enumerate(self.blocks):
                choice = np.minimum((uniforms[:, index] * block.size).astype(np.int64), block.size - 1)
                flat[np.arange(n), block.start + choice] = 1.0
        return flat

    def add_noise(self, flat: np.ndarray, noise: np.ndarray) -> np.ndarray:
        """
        Flat actions with action noise added to their continuous columns (clipped to ``[-1, 1]``); blocks unchanged.

        :param flat: ``(n, flat_dim)`` flat actions.
        :param noise: Noise of the continuous columns, ``(continuous_dim,)`` or ``(n, continuous_dim)``.
        :return: A noisy copy.
        """
        noise = np.asarray(noise)
        if noise.shape[-1:] != (self.continuous_dim,):
            raise ValueError(
                f"action_noise of a hybrid action space acts on its {self.continuous_dim} continuous dimensions, got noise "
                f"of shape {noise.shape}; build it with mean/sigma of shape ({self.continuous_dim},)"
            )
        noisy = np.array(flat, dtype=np.float32, copy=True)
        columns = slice(0, self.continuous_dim)
        noisy[..., columns] = np.clip(noisy[..., columns] + noise, -1.0, 1.0)
        return noisy

    def env_and_buffer_actions(self, actions: Any, noise: np.ndarray | None = None) -> tuple[list[Any], np.ndarray]:
        """
        What an off-policy collector steps the env with and stores, as SB3's ``_sample_action`` does for a ``Box``.

        :param actions: A batch of env actions (see :meth:`to_flat`), one per env.
        :param noise: Optional action noise of the continuous columns.
        :return: The per-env actions (a list) and their flat form ``(n_envs, flat_dim)`` for the buffer.
        """
        flat = self.to_flat(actions)
        flat = flat.reshape(-1, self.flat_dim)
        if noise is not None:
            flat = self.add_noise(flat, noise)
        return self.from_flat(flat), flat


def hybrid_layout_or_none(action_space: spaces.Space) -> HybridActionLayout | None:
    """
    The layout of a hybrid action space, ``None`` for any other space.

    :param action_space: An action space.
    :return: Its :class:`HybridActionLayout` if it is a ``Dict``/``Tuple`` (checked), else ``None``.
    """
    return HybridActionLayout(action_space) if is_hybrid_space(action_space) else None
