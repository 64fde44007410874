"""Offline dataset of whole episodes: ``.npz`` storage and replay into SB3 replay buffers."""

import json
import os
import warnings
import zipfile
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_qtopt.common.files import atomic_write
from sb3_qtopt.common.progress import progress_bar_context
from sb3_qtopt.experts.failures import FAILURE_MODES
from sb3_qtopt.experts.mixture import EPISODE_KINDS

FORMAT_NAME = "sb3_qtopt.offline_dataset"
FORMAT_VERSION = 1

# Kind of the episodes of data that did not come from the mixture (e.g. a foreign Minari dataset)
UNKNOWN_KIND = "unknown"

# Observations of a goal env (one array per key) or of a Box env, rows first
Observations = dict[str, np.ndarray] | np.ndarray

# A batch of transitions for ``ReplayBuffer.add``: obs, next_obs, actions, rewards, dones, infos
TransitionBatch = tuple[Observations, Observations, np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]


def take_rows(observations: Observations, rows: Any) -> Observations:
    """
    Rows of dict or array observations.

    :param observations: Dict of arrays or one array, rows first.
    :param rows: Row index, slice or index array.
    :return: The selected rows, in the same structure.
    """
    if isinstance(observations, dict):
        return {key: value[rows] for key, value in observations.items()}
    return observations[rows]


class EpisodeView(NamedTuple):
    """
    One episode of an :class:`OfflineDataset` (views into its arrays).

    :param observations: Observations ``o_0 .. o_T`` (``T + 1`` rows).
    :param actions: Scaled actions, ``T`` rows.
    :param rewards: Rewards.
    :param terminated: Termination flags.
    :param truncated: Truncation flags.
    :param is_success: ``info["is_success"]`` of each step.
    :param kind: Episode kind (one of ``EPISODE_KINDS`` or ``UNKNOWN_KIND``).
    :param failure: Injected failure label.
    """

    observations: Observations
    actions: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    is_success: np.ndarray
    kind: str
    failure: str


@dataclass
class OfflineDataset:
    """
    Whole episodes of offline data, stored episode after episode.

    Every episode of ``T`` steps contributes ``T`` transitions and ``T + 1`` observations
    (``o_0 ... o_T``, the last one being the terminal observation), so ``next_obs`` of a step is
    simply the following observation row.

    :param env_id: Id of the environment the data comes from (``""`` when unknown: an env made without an id).
    :param observations: One array per key (goal envs) or one array (``Box`` envs), ``(n_steps + n_episodes, *obs_shape)``.
    :param actions: Actions in the buffer's scaled ``[-1, 1]`` convention, shape ``(n_steps, action_dim)``.
    :param rewards: Rewards, shape ``(n_steps,)``.
    :param terminated: Termination flags (panda-gym v3 terminates on success), shape ``(n_steps,)``.
    :param truncated: Truncation flags (time limit, or end of the data budget), shape ``(n_steps,)``.
    :param is_success: ``info["is_success"]`` of each step, shape ``(n_steps,)``.
    :param episode_lengths: Number of steps of each episode, shape ``(n_episodes,)``.
    :param episode_kinds: Kind of each episode (one of ``EPISODE_KINDS``, or ``UNKNOWN_KIND``), shape ``(n_episodes,)``.
    :param episode_failures: Injected failure of each episode (a :class:`FailureMode` label), shape ``(n_episodes,)``.
    :param metadata: JSON-serialisable description (mixture, seed...).
    """

    env_id: str
    observations: Observations
    actions: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    is_success: np.ndarray
    episode_lengths: np.ndarray
    episode_kinds: np.ndarray
    episode_failures: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.actions = np.asarray(self.actions, dtype=np.float32)
        self.rewards = np.asarray(self.rewards, dtype=np.float32)
        self.terminated = np.asarray(self.terminated, dtype=bool)
        self.truncated = np.asarray(self.truncated, dtype=bool)
        self.is_success = np.asarray(self.is_success, dtype=bool)
        self.episode_lengths = np.asarray(self.episode_lengths, dtype=np.int64)
        self.episode_kinds = np.asarray(self.episode_kinds, dtype=str)
        self.episode_failures = np.asarray(self.episode_failures, dtype=str)
        self._validate()

    def _validate(self) -> None:
        n_steps, n_episodes = len(self.actions), len(self.episode_lengths)
        problems = []
        if self.actions.ndim != 2:
            problems.append(f"actions must be 2D, got shape {self.actions.shape}")
        for name in ("rewards", "terminated", "truncated", "is_success"):
            if getattr(self, name).shape != (n_steps,):
                problems.append(f"{name} has shape {getattr(self, name).shape}, expected ({n_steps},)")
        for name in ("episode_kinds", "episode_failures"):
            if getattr(self, name).shape != (n_episodes,):
                problems.append(f"{name} has shape {getattr(self, name).shape}, expected ({n_episodes},)")
        if (self.episode_lengths < 1).any() or self.episode_lengths.sum() != n_steps:
            problems.append(f"episode lengths must be positive and sum to the {n_steps} steps")
        arrays = self.observations if isinstance(self.observations, dict) else {"": self.observations}
        if not arrays:
            problems.append("no observation keys")
        for key, value in arrays.items():
            if len(value) != n_steps + n_episodes:
                problems.append(f"observations[{key!r}] has {len(value)} rows, expected {n_steps + n_episodes}")
        kinds = {*EPISODE_KINDS, UNKNOWN_KIND}
        if not set(self.episode_kinds) <= kinds or not set(self.episode_failures) <= set(FAILURE_MODES):
            problems.append("unknown episode kind or failure label")
        if not problems:
            ends = np.cumsum(self.episode_lengths) - 1
            inner = np.ones(n_steps, dtype=bool)
            inner[ends] = False
            if (self.terminated | self.truncated)[inner].any() or not (self.terminated | self.truncated)[ends].all():
                problems.append("every episode must end (terminated or truncated) exactly at its last step")
        if problems:
            raise ValueError(f"Inconsistent offline dataset for {self.env_id!r}: " + "; ".join(problems))

    @property
    def n_steps(self) -> int:
        """Number of transitions."""
        return len(self.actions)

    @property
    def n_episodes(self) -> int:
        """Number of episodes."""
        return len(self.episode_lengths)

    @property
    def episode_success(self) -> np.ndarray:
        """Whether each episode ended in success (``is_success`` of its last step), shape ``(n_episodes,)``."""
        return self.is_success[np.cumsum(self.episode_lengths) - 1]

    @property
    def success_rate(self) -> float:
        """Share of successful episodes (episodes cut by the end of the data budget count as they ended)."""
        return float(self.episode_success.mean()) if self.n_episodes else 0.0

    def episodes(self) -> Iterator[EpisodeView]:
        """
        The episodes in order.

        :return: Iterator of :class:`EpisodeView`.
        """
        step = 0
        for episode, length in enumerate(self.episode_lengths):
            steps = slice(step, step + length)
            rows = slice(step + episode, step + episode + length + 1)
            yield EpisodeView(
                take_rows(self.observations, rows),
                self.actions[steps],
                self.rewards[steps],
                self.terminated[steps],
                self.truncated[steps],
                self.is_success[steps],
                str(self.episode_kinds[episode]),
                str(self.episode_failures[episode]),
            )
            step += length

    # ------------------------------------------------------------------ storage
    def save(self, path: str | os.PathLike) -> None:
        """
        Save to a compressed ``.npz`` file (written atomically, exactly at ``path``).

        :param path: Destination file.
        """
        path = os.fspath(path)
        arrays: dict[str, np.ndarray] = {
            "format": np.array(FORMAT_NAME),
            "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
            "env_id": np.array(self.env_id),
            "actions": self.actions,
            "rewards": self.rewards,
            "terminated": self.terminated,
            "truncated": self.truncated,
            "is_success": self.is_success,
            "episode_lengths": self.episode_lengths,
            "episode_kinds": self.episode_kinds,
            "episode_failures": self.episode_failures,
            "metadata": np.array(json.dumps(self.metadata)),
        }
        if isinstance(self.observations, dict):
            arrays["obs_keys"] = np.array(list(self.observations))
            arrays.update({f"obs.{key}": value for key, value in self.observations.items()})
        else:
            arrays["observations"] = self.observations
        # Through a file object: np.savez would otherwise append ".npz" to the name.
        with atomic_write(path) as file:
            np.savez_compressed(file, **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike, env_id: str | None = None) -> "OfflineDataset":
        """
        Load a dataset saved by :meth:`save`.

        :param path: File to read.
        :param env_id: If given, the env id the data must come from.
        :return: The dataset.
        :raises FileNotFoundError: If ``path`` does not exist.
        :raises ValueError: If the file is not a readable dataset (corrupt, truncated, other format or version) or env.
        """
        path = os.fspath(path)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"No offline dataset at {path!r}")
        try:
            with np.load(path, allow_pickle=False) as npz:
                raw = {key: npz[key] for key in npz.files}
        except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error, AttributeError) as exc:
            raise ValueError(f"Cannot read offline dataset {path!r} (corrupt or truncated file?): {exc}") from exc

        def scalar(key: str) -> Any:
            if key not in raw or raw[key].ndim != 0:
                raise ValueError(f"{path!r} is not an sb3-qtopt offline dataset (missing or malformed {key!r})")
            return raw[key][()]

        if str(scalar("format")) != FORMAT_NAME:
            raise ValueError(f"{path!r} is not an sb3-qtopt offline dataset (format {scalar('format')!r})")
        version = int(scalar("format_version"))
        if version != FORMAT_VERSION:
            raise ValueError(f"Offline dataset {path!r} has format version {version}, this code reads {FORMAT_VERSION}")
        stored_env_id = str(scalar("env_id"))
        if env_id is not None and stored_env_id and stored_env_id != env_id:
            raise ValueError(f"Offline dataset {path!r} was recorded on {stored_env_id!r}, not on {env_id!r}")
        try:
            metadata = json.loads(str(scalar("metadata")))
            observations: Observations
            if "obs_keys" in raw:
                observations = {str(key): raw[f"obs.{key}"] for key in raw["obs_keys"]}
            else:
                observations = raw["observations"]
            fields_ = {
                name: raw[name]
                for name in (
                    "actions",
                    "rewards",
                    "terminated",
                    "truncated",
                    "is_success",
                    "episode_lengths",
                    "episode_kinds",
                    "episode_failures",
                )
            }
        except (KeyError, json.JSONDecodeError) as exc:
            raise ValueError(f"Offline dataset {path!r} is incomplete: {exc}") from exc
        return cls(env_id=stored_env_id, observations=observations, metadata=metadata, **fields_)

    # ------------------------------------------------------------------ replay
    def iter_transitions(self, n_envs: int, n_steps: int | None = None) -> Iterator[TransitionBatch]:
        """
        Batches of transitions for ``ReplayBuffer.add``, as ``n_envs`` parallel episode streams.

        The first ``n_steps`` transitions (all by default) are split in ``n_envs`` contiguous
        chunks, one per env slot, so that each slot sees whole, consecutive episodes (what the
        per-env episode bookkeeping of ``HerReplayBuffer`` needs). An episode cut by a chunk
        boundary is closed as a time-out (``done=True``, ``TimeLimit.truncated=True``), like
        ``HerReplayBuffer.truncate_last_trajectory`` does, and its rest starts a new episode.
        ``n_steps % n_envs`` trailing transitions are left out.

        :param n_envs: Number of env slots of the buffer.
        :param n_steps: Number of transitions to use (default: all).
        :return: Iterator over ``(obs, next_obs, actions, rewards, dones, infos)``, arrays shaped ``(n_envs, ...)``.
        """
        n_steps = self.n_steps if n_steps is None else n_steps
        if not 0 <= n_steps <= self.n_steps:
            raise ValueError(f"Cannot replay {n_steps} transitions from a dataset of {self.n_steps}")
        per_env = n_steps // n_envs
        episode_of_step = np.repeat(np.arange(self.n_episodes), self.episode_lengths)
        obs_rows = np.arange(self.n_steps) + episode_of_step
        episode_end = np.zeros(self.n_steps, dtype=bool)
        episode_end[np.cumsum(self.episode_lengths) - 1] = True
        steps = np.arange(per_env * n_envs).reshape(n_envs, per_env)
        dones = episode_end[steps]
        dones[:, -1:] = True  # close the episodes cut by the end of a slot's chunk
        timeouts = dones & ~self.terminated[steps]
        for i in range(per_env):
            idx = steps[:, i]
            obs = take_rows(self.observations, obs_rows[idx])
            next_obs = take_rows(self.observations, obs_rows[idx] + 1)
            infos: list[dict[str, Any]] = []
            for env_idx, step in enumerate(idx):
                info: dict[str, Any] = {
                    "is_success": bool(self.is_success[step]),
                    "TimeLimit.truncated": bool(timeouts[env_idx, i]),
                }
                if dones[env_idx, i]:
                    info["terminal_observation"] = take_rows(next_obs, env_idx)
                infos.append(info)
            yield obs, next_obs, self.actions[idx], self.rewards[idx], dones[:, i].copy(), infos

    def add_to_buffer(self, replay_buffer: ReplayBuffer, n_steps: int | None = None, progress_bar: bool = False) -> int:
        """
        Add transitions to an SB3 replay buffer through its ordinary ``add()``.

        :param replay_buffer: A buffer for the observations (``ReplayBuffer``, ``DictReplayBuffer``, ``HerReplayBuffer``...).
        :param n_steps: Number of transitions to use (default: all); see :meth:`iter_transitions`.
        :param progress_bar: Show a progress bar.
        :return: Number of transitions added (``n_envs * (n_steps // n_envs)``).
        """
        n_envs = replay_buffer.n_envs
        n_steps = self.n_steps if n_steps is None else n_steps
        if n_steps % n_envs:
            warnings.warn(
                f"{n_steps} offline transitions do not split evenly over {n_envs} envs: "
                f"the last {n_steps % n_envs} are left out",
                stacklevel=2,
            )
        per_env = n_steps // n_envs
        batches = self.iter_transitions(n_envs, n_steps)
        with progress_bar_context(per_env * n_envs, progress_bar, "offline data") as bar:
            for obs, next_obs, actions, rewards, dones, infos in batches:
                replay_buffer.add(obs, next_obs, actions, rewards, dones, infos)
                bar.update(n_envs)
        return per_env * n_envs
