"""Resumable experiment runner: named configurations x seeds, evaluated with the paper's protocol.

Every ``eval_freq`` online steps the deterministic policy plays ``--eval-episodes`` test episodes (no
updates, real goal distribution) and a row ``env_steps, online_steps, wall_s, success_rate,
offline_fraction`` is recorded in ``benchmarks/results/<config>/<seed>.csv`` (``env_steps`` includes the
offline steps). A checkpoint (model + replay buffer + state with the rows so far) follows each evaluation
in ``<checkpoints>/<config>/<seed>/step-<online steps>/``, so an interrupted run continues where it stopped;
finished runs (a ``<seed>.done`` file) are skipped. It is written once that step's transition is stored, its
gradient steps are done and the episode has ended (``num_timesteps`` in its ``state.json``), so that a run
resumed from it is bit-identical to the uninterrupted one on the same machine (QT-Opt; tests/test_chaos_resume.py).

Crash safety: every file is written atomically (temporary file, fsync, rename), ``state.json`` last, so a
checkpoint without it is incomplete. The last two checkpoints are kept: a damaged newest one is removed
with a warning and the run resumes from the previous one. The CSV is rewritten from the checkpoint's
rows, so it holds exactly the evaluations of the checkpoint a run resumes from; a run with no checkpoint left
starts over and keeps the CSV it had as ``<seed>.csv.started-over``. One process at a time may
write a run (a lock in its checkpoint folder), and a ``--single`` child ends when its parent ends.
``QTOPT_RESULTS`` and ``QTOPT_CHECKPOINTS`` move the result and checkpoint folders.

Examples::

    python benchmarks/run.py --list
    python benchmarks/run.py --configs pickplace_full_her pickplace_tqc_her --seeds 0 1 2 --jobs 2
"""

import argparse
import contextlib
import csv
import ctypes
import fcntl
import hashlib
import json
import os
import pickle
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from sb3_qtopt.common.files import (
    CorruptFileError,
    atomic_write,
    check_zip_file,
    remove_stale_temp_files,
    write_text_atomic,
)

RESULTS = Path(os.environ.get("QTOPT_RESULTS", Path(__file__).parent / "results"))
CHECKPOINTS = Path(os.environ.get("QTOPT_CHECKPOINTS", Path(__file__).parent / "checkpoints"))
FIELDS = ["env_steps", "online_steps", "wall_s", "success_rate", "offline_fraction"]
CHECKPOINT_FILES = ("model.zip", "buffer.pkl")
# The newest checkpoint and one to fall back to when the newest turns out damaged.
KEEP_CHECKPOINTS = 2
LOCK_NAME = "writer.lock"
EXIT_LOCKED = 3
EXIT_ORPHANED = 4
PR_SET_PDEATHSIG = 1
# Test hook: ``<step folder>/<file>`` (e.g. ``step-000000300/buffer.pkl``) whose write hangs before its
# rename, so a test can kill the runner in the middle of a checkpoint.
HANG_ENV = "QTOPT_TEST_HANG_IN_WRITE"
_STEP_PATTERN = re.compile(r"^step-(\d+)$")


def run_paths(config: str, seed: int) -> tuple[Path, Path, Path]:
    """
    :param config: Configuration name.
    :param seed: Seed of the run.
    :return: The run's CSV, its ``.done`` marker and its checkpoint folder.
    """
    folder = RESULTS / config
    return folder / f"{seed}.csv", folder / f"{seed}.done", CHECKPOINTS / config / str(seed)


def die_with_parent(parent_pid: int) -> None:
    """
    End this process when its parent ``run.py`` ends, so that no orphan keeps writing the run.

    :param parent_pid: Pid of the parent that started this process.
    """
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    # Fallback where prctl is missing, and for a parent that died before prctl took effect.
    threading.Thread(target=_watch_parent, args=(parent_pid,), name="parent-watchdog", daemon=True).start()


def _watch_parent(parent_pid: int, interval: float = 1.0) -> None:
    while os.getppid() == parent_pid:
        time.sleep(interval)
    print(f"run.py: parent process {parent_pid} is gone, stopping this run's writer", file=sys.stderr, flush=True)
    os._exit(EXIT_ORPHANED)


def hold_writer_lock(run_folder: Path, run: str) -> int:
    """
    Take the run's writer lock for the life of this process, or exit with :data:`EXIT_LOCKED`.

    ``flock`` locks are released by the kernel when their holder dies, so a killed writer never blocks.

    :param run_folder: The run's checkpoint folder.
    :param run: Name of the run, for the message.
    :return: The descriptor holding the lock (keep it open).
    """
    run_folder.mkdir(parents=True, exist_ok=True)
    path = run_folder / LOCK_NAME
    descriptor = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(descriptor, 32, 0).decode(errors="replace").strip() or "?"
        os.close(descriptor)
        print(
            f"run.py: {run} is already being trained by process {holder} (it holds {path}); "
            "a second writer would corrupt its checkpoints and CSV, so this one exits",
            file=sys.stderr,
        )
        raise SystemExit(EXIT_LOCKED) from None
    os.ftruncate(descriptor, 0)
    os.pwrite(descriptor, f"{os.getpid()}\n".encode(), 0)
    return descriptor


def _step_folder(run_folder: Path, online_steps: int) -> Path:
    return run_folder / f"step-{online_steps:09d}"


def checkpoint_folders(run_folder: Path) -> list[Path]:
    """
    :param run_folder: The run's checkpoint folder.
    :return: Its checkpoint folders, complete or not, newest first.
    """
    if not run_folder.is_dir():
        return []
    folders = [path for path in run_folder.iterdir() if path.is_dir() and _STEP_PATTERN.match(path.name)]
    return sorted(folders, key=lambda path: int(path.name[5:]), reverse=True)


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as file:
        for chunk in iter(lambda: file.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _maybe_hang(path: Path, file: IO) -> None:
    if os.environ.get(HANG_ENV) == f"{path.parent.name}/{path.name}":
        print(f"test hook: hanging in the write of {file.name}", flush=True)
        while True:
            time.sleep(1)


def _save(path: Path, save: Callable[[IO], None]) -> dict[str, Any]:
    # Through a file object: SB3's and sb3-contrib's own save() write the final path in place.
    with atomic_write(path) as file:
        save(file)
        file.flush()
        _maybe_hang(path, file)
    return {"size": path.stat().st_size, "sha256": _sha256(path)}


def write_checkpoint(model: Any, run_folder: Path, state: dict[str, Any]) -> None:
    """
    Write a checkpoint of ``state["online_steps"]``; its ``state.json``, written last, commits it.

    :param model: The model (QTOpt or an SB3 / sb3-contrib off-policy algorithm).
    :param run_folder: The run's checkpoint folder.
    :param state: Online steps, wall time, offline steps and the evaluation rows so far.
    """
    folder = _step_folder(run_folder, state["online_steps"])
    if folder.exists():  # an abandoned write of this step
        shutil.rmtree(folder)
    files = {
        "model.zip": _save(folder / "model.zip", model.save),
        "buffer.pkl": _save(folder / "buffer.pkl", model.save_replay_buffer),
    }
    write_text_atomic(folder / "state.json", json.dumps({**state, "files": files}))


def read_checkpoint(folder: Path) -> dict[str, Any]:
    """
    :param folder: A checkpoint folder.
    :return: Its state.
    :raises CorruptFileError: When the checkpoint is incomplete or a file differs from what was written.
    """
    state_path = folder / "state.json"
    if not state_path.is_file():
        raise CorruptFileError(f"{folder} has no state.json: its write was interrupted")
    try:
        state = json.loads(state_path.read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise CorruptFileError(f"{state_path} is damaged ({exc})") from exc
    for name in CHECKPOINT_FILES:
        path, expected = folder / name, state.get("files", {}).get(name)
        if not path.is_file():
            raise CorruptFileError(f"{path} is missing")
        if expected and (path.stat().st_size != expected["size"] or _sha256(path) != expected["sha256"]):
            raise CorruptFileError(
                f"{path} is damaged: {path.stat().st_size} bytes, {expected['size']} were written (or its checksum differs)"
            )
    check_zip_file(folder / "model.zip")
    return state


def _load_replay_buffer(model: Any, path: Path) -> None:
    # QTOpt raises CorruptFileError itself; SB3's loader raises pickle's errors.
    try:
        model.load_replay_buffer(path)
    except (pickle.UnpicklingError, EOFError) as exc:
        raise CorruptFileError(f"{path} is truncated or damaged ({type(exc).__name__}: {exc})") from exc


def restore(model: Any, run_folder: Path) -> tuple[Any, dict[str, Any]] | None:
    """
    Load the newest checkpoint that is intact; the damaged or incomplete newer ones are removed with a warning.

    :param model: A freshly built model of the run (its class and env are used).
    :param run_folder: The run's checkpoint folder.
    :return: The restored model and its state, or ``None`` when there is no intact checkpoint.
    """
    damaged = False
    for folder in checkpoint_folders(run_folder):
        try:
            state = read_checkpoint(folder)
            restored = type(model).load(folder / "model.zip", env=model.get_env(), restore_rng=True)
            _load_replay_buffer(restored, folder / "buffer.pkl")
        except CorruptFileError as exc:
            warnings.warn(f"checkpoint {folder.name} is damaged or incomplete, removing it and falling back: {exc}")
            shutil.rmtree(folder)
            damaged = True
            continue
        print(
            f"resuming from checkpoint {folder} (online step {state['online_steps']}); the model is at step "
            f"{restored.num_timesteps}",
            flush=True,
        )
        return restored, state
    if damaged:
        warnings.warn(f"no intact checkpoint left in {run_folder}: the run starts over")
    return None


def prune_checkpoints(run_folder: Path) -> None:
    """
    Remove every checkpoint folder but the :data:`KEEP_CHECKPOINTS` newest complete ones.

    :param run_folder: The run's checkpoint folder.
    """
    complete = [folder for folder in checkpoint_folders(run_folder) if (folder / "state.json").is_file()]
    for folder in set(checkpoint_folders(run_folder)) - set(complete[:KEEP_CHECKPOINTS]):
        shutil.rmtree(folder)


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    """
    Write the evaluation rows atomically, so a reader never sees a partial or duplicated row.

    :param path: The run's CSV.
    :param rows: Rows of :data:`FIELDS`.
    """
    with atomic_write(path, "w") as file:
        writer = csv.DictWriter(file, fieldnames=FIELDS)
        writer.writeheader()
        writer.writerows(rows)


def _legacy_rows(csv_path: Path, online_steps: int) -> list[dict[str, Any]]:
    # The earlier runner appended rows in place: drop a cut last line and rows a second writer repeated.
    if not csv_path.is_file():
        return []
    text = csv_path.read_text()
    lines = text.splitlines(keepends=True)
    if lines and not text.endswith("\n"):
        lines.pop()
    rows: dict[int, dict[str, Any]] = {}
    for row in csv.DictReader(lines):
        with contextlib.suppress(TypeError, ValueError):
            if None not in row.values() and int(row["online_steps"]) <= online_steps:
                rows.setdefault(int(row["online_steps"]), row)
    return [rows[steps] for steps in sorted(rows)]


def adopt_legacy_checkpoint(run_folder: Path, csv_path: Path) -> None:
    """
    Move a checkpoint of the earlier layout (files directly in the run's folder) into a step folder.

    :param run_folder: The run's checkpoint folder.
    :param csv_path: The run's CSV, the only record of that checkpoint's rows.
    """
    legacy_state = run_folder / "state.json"
    if not legacy_state.is_file():
        return
    try:
        state = json.loads(legacy_state.read_text())
        folder = _step_folder(run_folder, int(state["online_steps"]))
    except (ValueError, KeyError, TypeError) as exc:
        warnings.warn(f"{legacy_state} is damaged ({exc}): its checkpoint cannot be resumed")
        folder = None
    for name in CHECKPOINT_FILES:
        if folder is not None and (run_folder / name).exists():
            folder.mkdir(exist_ok=True)
            os.replace(run_folder / name, folder / name)
        (run_folder / name).unlink(missing_ok=True)
    if folder is not None:
        write_text_atomic(folder / "state.json", json.dumps({**state, "rows": _legacy_rows(csv_path, state["online_steps"])}))
    legacy_state.unlink()


def set_aside_rows_of_lost_run(csv_path: Path) -> Path | None:
    """
    Keep the CSV of a run that has no checkpoint left to resume (e.g. a new checkout or machine), instead of the
    fresh run overwriting it: its rows are the only record of how far that run got.

    :param csv_path: The run's CSV.
    :return: Where its rows now are (``<seed>.csv.started-over[-N]``, which the report does not read), or ``None`` if
        it held no evaluation.
    """
    if not csv_path.is_file() or len(csv_path.read_text().splitlines()) < 2:
        return None
    kept = csv_path.with_name(f"{csv_path.name}.started-over")
    number = 1
    while kept.exists():
        number += 1
        kept = csv_path.with_name(f"{csv_path.name}.started-over-{number}")
    os.replace(csv_path, kept)
    return kept


def remove_stale_files(run_folder: Path, results_folder: Path) -> None:
    """
    :param run_folder: The run's checkpoint folder.
    :param results_folder: The configuration's result folder.
    """
    for folder in [results_folder, run_folder, *checkpoint_folders(run_folder)]:
        for path in remove_stale_temp_files(folder):
            print(f"removed {path}, left by a writer that was killed", flush=True)


def run_one(config: str, seed: int, eval_episodes: int) -> None:
    """
    Run (or continue) one configuration with one seed, in this process.

    :param config: Configuration name.
    :param seed: Seed of the run.
    :param eval_episodes: Test episodes per evaluation.
    """
    csv_path, done_path, run_folder = run_paths(config, seed)
    hold_writer_lock(run_folder, f"{config} seed {seed}")  # its descriptor stays open until the process ends
    if done_path.exists():
        print(f"[{config} seed {seed}] already finished ({done_path})")
        return
    csv_path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_files(run_folder, csv_path.parent)
    adopt_legacy_checkpoint(run_folder, csv_path)

    import panda_gym  # noqa: F401
    import torch as th
    from configs import EXPERIMENTS, TEST_EXPERIMENTS, build, eval_seed
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList

    from sb3_qtopt import HGGCallback
    from sb3_qtopt.common.callbacks import SettledCheckpointMixin
    from sb3_qtopt.common.evaluation import success_rate

    th.set_num_threads(1)
    experiment = {**EXPERIMENTS, **TEST_EXPERIMENTS}[config]
    first_test_seed = eval_seed(seed)

    model, callbacks = build(experiment, seed)
    state: dict[str, Any] = {"online_steps": 0, "wall_s": 0.0, "offline_steps": experiment.offline_steps, "rows": []}
    restored = restore(model, run_folder)
    if restored is not None:
        model, state = restored
        state.pop("files", None)
        # The offline data is in the restored buffer; HGG continues from the state saved with the model.
        callbacks = [callback for callback in callbacks if isinstance(callback, HGGCallback)]
    elif (kept := set_aside_rows_of_lost_run(csv_path)) is not None:
        print(
            f"[{config} seed {seed}] no checkpoint to resume in {run_folder}: the run starts over; "
            f"the rows it had reached are kept in {kept}",
            flush=True,
        )
    rows: list[dict[str, Any]] = state["rows"]
    write_csv(csv_path, rows)

    start = time.perf_counter() - state["wall_s"]

    def evaluate(online_steps: int) -> None:
        success = success_rate(model, experiment.env_id, eval_episodes, first_test_seed)
        fraction = getattr(model.replay_buffer, "offline_fraction", None)
        rows.append(
            {
                "env_steps": online_steps + state["offline_steps"],
                "online_steps": online_steps,
                "wall_s": round(time.perf_counter() - start, 1),
                "success_rate": success,
                "offline_fraction": "" if fraction is None else round(float(fraction), 4),
            }
        )

    def commit() -> None:
        # The folder is named after the evaluation; num_timesteps says where the model is (at the episode's end).
        state.update(
            online_steps=rows[-1]["online_steps"], num_timesteps=model.num_timesteps, wall_s=time.perf_counter() - start
        )
        write_checkpoint(model, run_folder, state)
        # Only after the checkpoint is committed: the CSV never holds a row that a resume would repeat.
        write_csv(csv_path, rows)
        prune_checkpoints(run_folder)
        print(f"[{config} seed {seed}] {rows[-1]} (checkpoint at step {model.num_timesteps})", flush=True)

    class PaperEvaluation(SettledCheckpointMixin, BaseCallback):
        # Evaluates at every eval_freq steps; the checkpoint with that row follows once the step's transition and
        # gradient steps are done and the episode has ended (see SettledCheckpointMixin), so a resume is exact.
        save_at_once = experiment.distributed is not None

        def _on_training_start(self) -> None:
            if restored is None:
                evaluate(0)
                commit()

        def _checkpoint_due(self) -> bool:
            if self.num_timesteps % experiment.eval_freq != 0:
                return False
            evaluate(self.num_timesteps)
            return True

        def _save_checkpoint(self) -> None:
            commit()

    online_budget = experiment.budget - experiment.offline_steps
    remaining = online_budget - model.num_timesteps
    if remaining > 0:
        callback = CallbackList([*callbacks, PaperEvaluation()])
        if experiment.distributed is None:
            model.learn(remaining, callback=callback, reset_num_timesteps=restored is None)
        else:
            from sb3_qtopt import distributed

            # The callbacks run on the learner, once per transition added: evaluations fall on the same steps.
            distributed.learn(
                model, remaining, callback=callback, reset_num_timesteps=restored is None, **experiment.distributed
            )
    write_text_atomic(done_path, json.dumps({"wall_s": round(time.perf_counter() - start, 1)}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--configs", nargs="*", default=[])
    parser.add_argument("--seeds", nargs="*", type=int, default=[0, 1, 2])
    parser.add_argument("--jobs", type=int, default=1, help="runs in parallel, one thread each")
    parser.add_argument("--eval-episodes", type=int, default=50)
    parser.add_argument("--list", action="store_true", help="list the configurations")
    parser.add_argument("--single", nargs=2, metavar=("CONFIG", "SEED"), help=argparse.SUPPRESS)
    parser.add_argument("--parent-pid", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    sys.path.insert(0, str(Path(__file__).parent))

    if args.single:
        if args.parent_pid is not None:
            die_with_parent(args.parent_pid)
        run_one(args.single[0], int(args.single[1]), args.eval_episodes)
        return
    from configs import EXPERIMENTS, TEST_EXPERIMENTS

    if args.list:
        for name, experiment in EXPERIMENTS.items():
            print(f"{name:<22} {experiment.env_id:<22} {experiment.budget:>7} steps  {experiment.description}")
        return
    unknown = sorted(set(args.configs) - set(EXPERIMENTS) - set(TEST_EXPERIMENTS))
    if unknown:
        parser.error(f"unknown configurations {unknown}; see --list")
    run_all([(c, s) for c in args.configs for s in args.seeds if not run_paths(c, s)[1].exists()], args)


def run_all(pending: list[tuple[str, int]], args: argparse.Namespace) -> None:
    """
    Run every pending (configuration, seed) in a ``--single`` child, ``args.jobs`` at a time.

    :param pending: Runs to do.
    :param args: The parsed command line.
    """
    running: dict[subprocess.Popen, tuple[str, int]] = {}
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    while pending or running:
        while pending and len(running) < args.jobs:
            config, seed = pending.pop(0)
            command = [sys.executable, __file__, "--single", config, str(seed), "--eval-episodes", str(args.eval_episodes)]
            running[subprocess.Popen([*command, "--parent-pid", str(os.getpid())], env=env)] = (config, seed)
        time.sleep(2)
        for process in [p for p in running if p.poll() is not None]:
            config, seed = running.pop(process)
            if process.returncode == EXIT_LOCKED:
                print(f"run {config} seed {seed} skipped: another process is training it", file=sys.stderr)
            elif process.returncode != 0:
                print(f"run {config} seed {seed} failed with exit code {process.returncode}", file=sys.stderr)


if __name__ == "__main__":
    main()
