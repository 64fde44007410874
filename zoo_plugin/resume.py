"""
Resuming ``--algo qtopt`` runs with ``-i``: checkpoints that hold the replay buffer, the buffer that matches
the model, a step counter that goes on, and clear errors for damaged files.

rl-zoo3's ``--save-freq`` checkpoints hold the model only, ``-i`` looks for ``replay_buffer.pkl`` whatever
file it is given, and ``learn()`` restarts ``num_timesteps`` at 0. For QT-Opt the buffer *is* most of the
training state (PD-expert offline data, the dynamic-buffer schedule, the episodes that HGGCallback's pool is
rebuilt from when a model lacks its HGG state), so these three points are fixed here for ``--algo qtopt``.

Only imported once rl-zoo3 (and therefore SB3) is being imported.
"""

from __future__ import annotations

import contextlib
import os
import re
import warnings
from pathlib import Path
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import CheckpointCallback
from stable_baselines3.common.vec_env import VecEnv

from sb3_qtopt.common.callbacks import SettledCheckpointMixin
from sb3_qtopt.common.files import CorruptFileError, check_zip_file

# Number of checkpoint replay buffers kept per run (the newest ones); 0 keeps them all.
KEEP_BUFFERS_ENV = "SB3_QTOPT_ZOO_KEEP_BUFFERS"
DEFAULT_KEEP_BUFFERS = 2

# ``<prefix>_<N>_steps.zip``, the name SB3's CheckpointCallback gives a model checkpoint.
_CHECKPOINT_PATTERN = re.compile(r"^(?P<prefix>.+)_(?P<steps>\d+)_steps\.zip$")
FINAL_BUFFER_NAME = "replay_buffer.pkl"


def keep_buffers() -> int:
    """
    :return: How many checkpoint replay buffers a run keeps (``SB3_QTOPT_ZOO_KEEP_BUFFERS``, 0: all).
    """
    value = os.environ.get(KEEP_BUFFERS_ENV, "").strip()
    if not value:
        return DEFAULT_KEEP_BUFFERS
    try:
        keep = int(value)
    except ValueError:
        raise ValueError(f"{KEEP_BUFFERS_ENV} must be an integer (0 keeps all buffers), got {value!r}") from None
    if keep < 0:
        raise ValueError(f"{KEEP_BUFFERS_ENV} must be >= 0 (0 keeps all buffers), got {keep}")
    return keep


def checkpoint_buffer_path(model_path: str | os.PathLike) -> Path:
    """
    Replay buffer that belongs to a saved model.

    :param model_path: ``rl_model_<N>_steps.zip`` (a ``--save-freq`` checkpoint) or any other model zip.
    :return: ``rl_model_replay_buffer_<N>_steps.pkl`` for a checkpoint (SB3's CheckpointCallback name), else
        ``replay_buffer.pkl`` next to the model (rl-zoo3's ``--save-replay-buffer`` name).
    """
    path = Path(model_path)
    match = _CHECKPOINT_PATTERN.match(path.name)
    if match is None:
        return path.with_name(FINAL_BUFFER_NAME)
    return path.with_name(f"{match['prefix']}_replay_buffer_{match['steps']}_steps.pkl")


def _pickle_looks_complete(path: Path) -> bool:
    # Every pickle ends with the STOP opcode; a cheap test for a file cut short, without unpickling it.
    try:
        size = path.stat().st_size
        if size == 0:
            return False
        with open(path, "rb") as file:
            file.seek(size - 1)
            return file.read(1) == b"."
    except OSError:
        return False


def intact_checkpoints(folder: str | os.PathLike, below_steps: int | None = None) -> list[tuple[int, Path, Path]]:
    """
    Checkpoints of a run folder whose model and replay buffer both look complete, newest first.

    :param folder: Folder of a run (``logs/qtopt/<env>_<id>``).
    :param below_steps: Only checkpoints taken before this step count (``None``: all).
    :return: ``(steps, model path, buffer path)`` tuples.
    """
    found = []
    for path in Path(folder).glob("*_steps.zip"):
        match = _CHECKPOINT_PATTERN.match(path.name)
        if match is None:
            continue
        steps = int(match["steps"])
        if below_steps is not None and steps >= below_steps:
            continue
        buffer_path = checkpoint_buffer_path(path)
        if not _pickle_looks_complete(buffer_path):
            continue
        try:
            check_zip_file(path)
        except CorruptFileError:
            continue
        found.append((steps, path, buffer_path))
    return sorted(found, key=lambda item: item[0], reverse=True)


def _fallback_hint(model_path: Path) -> str:
    match = _CHECKPOINT_PATTERN.match(model_path.name)
    below = int(match["steps"]) if match is not None else None
    candidates = intact_checkpoints(model_path.parent, below_steps=below)
    if not candidates:
        return " No older checkpoint with a complete replay buffer was found in that folder."
    steps, path, buffer_path = candidates[0]
    return (
        f" An older checkpoint with a complete replay buffer exists ({steps} steps): resume with -i {path}"
        f" (its buffer: {buffer_path.name})."
    )


class QTOptCheckpointCallback(SettledCheckpointMixin, CheckpointCallback):
    """
    ``--save-freq`` checkpoint that always holds the replay buffer, so that ``-i rl_model_<N>_steps.zip`` resumes
    with the data the model was trained on.

    A checkpoint due at a step is written once that step's transition is in the buffer, its gradient steps are done
    and (with one env) the episode has ended (see :class:`~sb3_qtopt.common.callbacks.SettledCheckpointMixin`):
    ``rl_model_<N>_steps`` is named after the model's ``num_timesteps`` then, its buffer holds exactly the ``N``
    transitions (plus offline data) the model has seen, and resuming from it continues the same run.
    The buffer is written before the model (both atomically, by ``QTOpt.save*``): a checkpoint model on disk
    therefore always has its complete buffer next to it, even after a kill. Only the newest ``keep_buffers``
    checkpoint buffers of the run are kept (every checkpoint model is), since each one is a full copy of the
    buffer (hundreds of MB for the object tasks).

    :param save_freq: Save a checkpoint every ``save_freq`` calls of the callback.
    :param save_path: Folder of the checkpoints.
    :param name_prefix: Common prefix of the checkpoint files.
    :param keep_buffers: Number of newest checkpoint buffers kept (0: all).
    :param verbose: Verbosity level: 0 no output, 2 a line per saved file.
    """

    def __init__(
        self,
        save_freq: int,
        save_path: str,
        name_prefix: str = "rl_model",
        keep_buffers: int = DEFAULT_KEEP_BUFFERS,
        verbose: int = 0,
    ) -> None:
        super().__init__(save_freq, save_path, name_prefix=name_prefix, save_replay_buffer=True, verbose=verbose)
        self.keep_buffers = keep_buffers
        self.saved_buffers: list[str] = []

    def _on_training_start(self) -> None:
        # Due at every multiple of save_freq steps of the run, not of this process: a resumed run (whose
        # checkpoint may have waited for an episode end) keeps the schedule of the uninterrupted one.
        self._steps_between = self.save_freq * self.training_env.num_envs
        self._next_due = (self.model.num_timesteps // self._steps_between + 1) * self._steps_between

    def _checkpoint_due(self) -> bool:
        if self.model.num_timesteps < self._next_due:
            return False
        while self._next_due <= self.model.num_timesteps:
            self._next_due += self._steps_between
        return True

    def _save_checkpoint(self) -> None:
        self.num_timesteps = self.model.num_timesteps
        if getattr(self.model, "replay_buffer", None) is not None:
            buffer_path = self._checkpoint_path("replay_buffer_", extension="pkl")
            self.model.save_replay_buffer(buffer_path)  # type: ignore[attr-defined]
            self.saved_buffers.append(buffer_path)
            if self.verbose >= 2:
                print(f"Saving model replay buffer checkpoint to {buffer_path}")
        model_path = self._checkpoint_path(extension="zip")
        self.model.save(model_path)
        if self.verbose >= 2:
            print(f"Saving model checkpoint to {model_path}")
        self._remove_old_buffers()

    def _remove_old_buffers(self) -> None:
        # Only files this callback wrote: never another run's, nor one a user put there.
        if self.keep_buffers <= 0:
            return
        while len(self.saved_buffers) > self.keep_buffers:
            old = self.saved_buffers.pop(0)
            with contextlib.suppress(FileNotFoundError):
                os.remove(old)


def qtopt_checkpoint_callback(callback: CheckpointCallback) -> QTOptCheckpointCallback:
    """
    :param callback: The checkpoint callback rl-zoo3 created for ``--save-freq``.
    :return: The same checkpoint schedule, saving the replay buffer too.
    """
    return QTOptCheckpointCallback(
        save_freq=callback.save_freq,
        save_path=callback.save_path,
        name_prefix=callback.name_prefix,
        keep_buffers=keep_buffers(),
        verbose=callback.verbose,
    )


def load_pretrained_agent(manager: Any, hyperparams: dict[str, Any], env: VecEnv) -> BaseAlgorithm:
    """
    ``ExperimentManager._load_pretrained_agent`` for QT-Opt: load ``-i``'s model and the replay buffer that
    belongs to it, and say which file is damaged (and which older checkpoint is not) when one is.

    :param manager: The ``ExperimentManager`` (``algo``, ``trained_agent``, ``seed``, ... are read).
    :param hyperparams: Preprocessed hyperparameters (``policy``/``policy_kwargs`` are dropped, as rl-zoo3 does).
    :param env: Training env.
    :return: The loaded model, its buffer attached.
    """
    from rl_zoo3.utils import ALGOS

    print("Loading pretrained agent")
    # As rl-zoo3: the policy of a saved model cannot change.
    hyperparams.pop("policy", None)
    hyperparams.pop("policy_kwargs", None)
    model_path = Path(manager.trained_agent)
    try:
        model = ALGOS[manager.algo].load(
            manager.trained_agent,
            env=env,
            restore_rng=True,  # a resume continues the saved run exactly
            seed=manager.seed,
            tensorboard_log=manager.tensorboard_log,
            verbose=manager.verbose,
            device=manager.device,
            **hyperparams,
        )
    except CorruptFileError as exc:
        raise CorruptFileError(f"cannot resume from {model_path}: {exc}.{_fallback_hint(model_path)}") from exc

    buffer_path = checkpoint_buffer_path(model_path)
    if not buffer_path.exists():
        # Checkpoints written before buffers were saved with them, or a run without --save-replay-buffer.
        warnings.warn(
            f"sb3-qtopt: no replay buffer {buffer_path.name} next to {model_path}: training resumes with an empty "
            f"buffer (PD-expert data and the dynamic-buffer schedule start over).{_fallback_hint(model_path)}",
            RuntimeWarning,
            stacklevel=2,
        )
        return model
    print(f"Loading replay buffer {buffer_path}")
    try:
        # ``truncate_last_traj`` only matters for HER buffers (the last episode was cut by the save).
        model.load_replay_buffer(str(buffer_path), truncate_last_traj=manager.truncate_last_trajectory)  # type: ignore[attr-defined]
    except CorruptFileError as exc:
        raise CorruptFileError(
            f"cannot resume from {model_path}: its replay buffer {exc}.{_fallback_hint(model_path)}"
        ) from exc
    return model
