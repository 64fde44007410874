"""
Resuming ``--algo qtopt`` runs with ``-i``: checkpoints that hold the replay buffer, the buffer that matches
the model, a step counter that goes on, and clear errors for damaged files.

rl-zoo3's ``--save-freq`` checkpoints hold the model only, ``-i`` looks for ``replay_buffer.pkl`` whatever
file it is given, and ``learn()`` restarts ``num_timesteps`` at 0. For QT-Opt the buffer *is* most of the
training state (PD-expert offline data, the dynamic-buffer schedule, the episodes that HGGCallback's pool is
rebuilt from when a model lacks its HGG state), so these three points are fixed here for ``--algo qtopt``.
``-i <run>/rl_model_<N>_steps.zip`` also goes on in ``<run>`` instead of a new folder, so that the checkpoints,
monitor files, evaluations and final model of an interrupted run stay one record (:func:`continue_in_run_folder`).

Only imported once rl-zoo3 (and therefore SB3) is being imported.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import warnings
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper

from sb3_qtopt.common.callbacks import SettledCheckpointMixin
from sb3_qtopt.common.files import CorruptFileError, check_zip_file, write_text_atomic

# Number of checkpoint replay buffers kept per run (the newest ones); 0 keeps them all.
KEEP_BUFFERS_ENV = "SB3_QTOPT_ZOO_KEEP_BUFFERS"
DEFAULT_KEEP_BUFFERS = 2

# ``<prefix>_<N>_steps.zip``, the name SB3's CheckpointCallback gives a model checkpoint.
_CHECKPOINT_PATTERN = re.compile(r"^(?P<prefix>.+)_(?P<steps>\d+)_steps\.zip$")
FINAL_BUFFER_NAME = "replay_buffer.pkl"
# Set to 1 for rl-zoo3's own behaviour: every -i run in a new folder.
NEW_FOLDER_ENV = "SB3_QTOPT_ZOO_RESUME_NEW_FOLDER"
MONITOR_SUFFIX = ".monitor.csv"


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


def checkpoint_record_path(model_path: str | os.PathLike) -> Path:
    """
    :param model_path: ``rl_model_<N>_steps.zip``.
    :return: ``rl_model_record_<N>_steps.json``: how long the run's monitor files were when that checkpoint was taken.
    """
    path = Path(model_path)
    match = _CHECKPOINT_PATTERN.match(path.name)
    if match is None:
        raise ValueError(f"{path} is not a --save-freq checkpoint (rl_model_<N>_steps.zip)")
    return path.with_name(f"{match['prefix']}_record_{match['steps']}_steps.json")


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

    def _init_callback(self) -> None:
        super()._init_callback()
        # A run resumed in its folder (continue_in_run_folder) prunes the buffers of its earlier processes too.
        pattern = re.compile(rf"^{re.escape(self.name_prefix)}_replay_buffer_(\d+)_steps\.pkl$")
        found = [(int(m[1]), name) for name in os.listdir(self.save_path) if (m := pattern.match(name))]
        self.saved_buffers = [os.path.join(self.save_path, name) for _, name in sorted(found)]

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
            if buffer_path in self.saved_buffers:  # written again by a resumed run
                self.saved_buffers.remove(buffer_path)
            self.saved_buffers.append(buffer_path)
            if self.verbose >= 2:
                print(f"Saving model replay buffer checkpoint to {buffer_path}")
        model_path = self._checkpoint_path(extension="zip")
        # Monitor files hold every finished episode (a row is flushed at each episode end): their lengths now are
        # where a run resumed from this checkpoint continues them.
        monitors = {name: os.path.getsize(os.path.join(self.save_path, name)) for name in _monitor_files(self.save_path)}
        write_text_atomic(checkpoint_record_path(model_path), json.dumps({"monitor_bytes": monitors}))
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


def _monitor_files(folder: str | os.PathLike) -> list[str]:
    return sorted(name for name in os.listdir(folder) if name.endswith(MONITOR_SUFFIX))


class _ResumedRecord:
    """
    The record of an interrupted run that a resume in its folder continues: the monitor rows up to the checkpoint,
    read before rl-zoo3's new ``Monitor`` truncates the files.

    :param folder: The run folder.
    :param steps: Steps of the checkpoint resumed.
    :param monitors: Monitor file name -> its content up to the checkpoint.
    :param exact: Whether the checkpoint said where the monitor files ended (else they are kept whole).
    """

    def __init__(self, folder: Path, steps: int, monitors: dict[str, str], exact: bool) -> None:
        self.folder, self.steps, self.monitors, self.exact = folder, steps, monitors, exact

    @classmethod
    def read(cls, model_path: Path, steps: int) -> _ResumedRecord:
        folder, monitor_bytes, exact = model_path.parent, None, True
        with contextlib.suppress(FileNotFoundError, ValueError):
            monitor_bytes = json.loads(checkpoint_record_path(model_path).read_text())["monitor_bytes"]
        if monitor_bytes is None:  # a checkpoint of an earlier version: keep the files whole
            monitor_bytes, exact = {name: None for name in _monitor_files(folder)}, False
        monitors = {}
        for name, size in monitor_bytes.items():
            with contextlib.suppress(FileNotFoundError):
                monitors[name] = (folder / name).read_bytes()[:size].decode()
        return cls(folder, steps, monitors, exact)

    def restore_monitors(self, env: VecEnv) -> list[str]:
        """
        Put the kept rows back in front of the new monitors' files, and start their clocks at the first run's.

        :param env: The training env (its monitors just rewrote their files).
        :return: Where each monitor file's earlier rows are.
        """
        venv = env
        while isinstance(venv, VecEnvWrapper):
            venv = venv.venv
        placed = []
        for sub_env in venv.envs if isinstance(venv, DummyVecEnv) else []:
            monitor = sub_env
            while not isinstance(monitor, Monitor) and hasattr(monitor, "env"):
                monitor = monitor.env
            writer = getattr(monitor, "results_writer", None)
            name = os.path.basename(writer.file_handler.name) if writer is not None else None
            if not isinstance(monitor, Monitor) or name not in self.monitors:
                continue
            kept = self.monitors.pop(name)
            with contextlib.suppress(ValueError, IndexError):
                monitor.t_start = json.loads(kept.splitlines()[0][1:])["t_start"]
            writer.file_handler.seek(0)
            writer.file_handler.truncate()
            writer.file_handler.write(kept)
            writer.file_handler.flush()
            placed.append(f"{name} continued")
        for name, kept in self.monitors.items():  # envs in other processes (SubprocVecEnv): keep the rows aside
            aside = self.folder / f"{name}.until-{self.steps}"
            aside.write_text(kept)
            placed.append(f"{name}: the rows up to step {self.steps} are in {aside.name}")
        return placed

    def continue_evaluations(self, callbacks: list[Any], num_timesteps: int, n_envs: int) -> list[str]:
        """
        Let the run's ``EvalCallback`` continue ``evaluations.npz`` (its rows up to the checkpoint), its best mean
        reward, and its schedule on the steps of the whole run.

        :param callbacks: rl-zoo3's callbacks.
        :param num_timesteps: Steps of the loaded model.
        :param n_envs: Number of training envs.
        :return: What was continued.
        """
        continued = []
        for callback in callbacks:
            if not isinstance(callback, EvalCallback):
                continue
            callback.n_calls = num_timesteps // n_envs
            path = Path(f"{callback.log_path}.npz") if callback.log_path is not None else None
            if path is None or not path.is_file():
                continue
            with np.load(path) as data:
                keep = data["timesteps"] <= self.steps
                callback.evaluations_timesteps = data["timesteps"][keep].tolist()
                callback.evaluations_results = data["results"][keep].tolist()
                callback.evaluations_length = data["ep_lengths"][keep].tolist()
                if "successes" in data:
                    callback.evaluations_successes = data["successes"][keep].tolist()
            if callback.evaluations_results:
                callback.best_mean_reward = float(max(np.mean(results) for results in callback.evaluations_results))
            continued.append(f"{path.name} continued ({len(callback.evaluations_timesteps)} evaluations kept)")
        return continued


def continue_in_run_folder(manager: Any) -> None:
    """
    ``ExperimentManager.__init__`` for ``-i <run>/rl_model_<N>_steps.zip``: the resumed run writes to ``<run>``,
    not to a new folder, so that the interrupted run's checkpoints, monitor files, evaluations and final model
    stay one record. What the killed process wrote after step ``N`` is replaced by what the resumed run writes
    (the same, when the resume is exact). The first run's ``config.yml``, ``args.yml`` and ``command.txt`` are kept
    in ``<run>/<env>/before_resume/``. ``-i`` of any other model (e.g. a final ``<env>.zip``) starts a new folder, as
    in rl-zoo3, as does every ``-i`` with ``SB3_QTOPT_ZOO_RESUME_NEW_FOLDER=1``.

    :param manager: The ``ExperimentManager`` just built.
    """
    if not manager.continue_training or os.environ.get(NEW_FOLDER_ENV, "").strip() not in ("", "0"):
        return
    model_path = Path(manager.trained_agent)
    match = _CHECKPOINT_PATTERN.match(model_path.name)
    if match is None:
        return
    folder = model_path.parent
    manager.save_path = str(folder)
    manager.params_path = f"{folder}/{manager.env_name}"
    params = Path(manager.params_path)
    for name in ("config.yml", "args.yml", "command.txt"):
        kept = params / "before_resume" / name
        if (params / name).is_file() and not kept.exists():
            kept.parent.mkdir(exist_ok=True)
            shutil.copy2(params / name, kept)
    manager._sb3_qtopt_resumed_record = _ResumedRecord.read(model_path, int(match["steps"]))


def _continue_record(manager: Any, model: BaseAlgorithm, env: VecEnv) -> None:
    record: _ResumedRecord | None = getattr(manager, "_sb3_qtopt_resumed_record", None)
    if record is None:
        return
    parts = record.restore_monitors(env)
    parts += record.continue_evaluations(getattr(manager, "callbacks", []), model.num_timesteps, env.num_envs)
    if not record.exact:
        parts.append("the monitor files are kept whole (this checkpoint does not say where they ended)")
    print(f"Continuing the run in {record.folder} from step {record.steps}: {'; '.join(parts) or 'no earlier record'}")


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
    _continue_record(manager, model, env)
    return model
