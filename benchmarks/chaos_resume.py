"""Chaos test of the three resume paths: SIGKILLs at random moments, about half of them inside a checkpoint write.

Each path trains one small run uninterrupted, then the same run again while a seeded random generator picks
when to kill it (``SIGKILL`` a random time after the process starts writing, or right after a checkpoint write has
started, found by polling for its ``.tmp-<pid>`` file), resumes it from its newest checkpoint each time, and finally
compares every policy tensor, optimizer state, counter and replay-buffer row of the two runs' last checkpoints. No
temporary file may be left behind. The paths:

- ``runner``: ``benchmarks/run.py --single test_tiny_reach 0`` (PandaReach, HER buffer, 500 steps), which resumes
  by itself;
- ``zoo``: ``python -m rl_zoo3.train --algo qtopt --env PandaReach-v3 --save-freq 100 --eval-freq 100`` resumed
  with ``-i rl_model_<N>_steps.zip``, which must also continue the first run's folder (one folder, the same monitor
  rows and evaluation steps);
- ``save-load``: a user's loop of ``learn(200)``, ``save_replay_buffer``, ``save`` on Pendulum, resumed with
  ``QTOpt.load``, ``load_replay_buffer`` and ``learn(..., reset_num_timesteps=False)`` (the ``worker`` command).

``tests/test_chaos_resume.py`` runs a few kills per path; this script is its long version::

    python benchmarks/chaos_resume.py --kills 12 --seed 0
    python benchmarks/chaos_resume.py --paths zoo --kills 20 --seed 3 --keep /tmp/chaos
"""

import argparse
import contextlib
import csv
import inspect
import io
import json
import os
import pickle
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

BENCHMARKS = Path(__file__).resolve().parent
TEMP_MARKER = ".tmp-"
RUNNER_CONFIG = "test_tiny_reach"
# rl-zoo3 settings of a tiny PandaReach run. The large buffer makes each checkpoint write last long enough (tens of
# ms, most of it the pickle of the buffer) for a kill to land inside it.
ZOO_STEPS, ZOO_SAVE_FREQ = 400, 100
ZOO_PARAMS = [
    "learning_starts:50",
    "buffer_size:100000",
    "batch_size:16",
    "policy_kwargs:dict(net_arch=[32,32])",
    "cem_samples:8",
    "cem_elites:2",
    "target_cem_samples:8",
    "target_cem_elites:2",
]
SAVE_LOAD_STEPS, SAVE_LOAD_CHUNK = 1000, 200  # Pendulum's episodes last 200 steps: each save ends an episode
_ZOO_CHECKPOINT = re.compile(r"^rl_model_(\d+)_steps\.zip$")
_WORKER_MODEL = re.compile(r"^model_(\d+)\.zip$")


# ------------------------------------------------------------------------------------ comparing two runs
def _tensors_differ(a: Any, b: Any, where: str) -> list[str]:
    import torch as th

    if isinstance(a, th.Tensor) or isinstance(b, th.Tensor):
        same = isinstance(a, th.Tensor) and isinstance(b, th.Tensor) and a.shape == b.shape and th.equal(a, b)
        return [] if same else [where]
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return [f"{where}: keys {sorted(a, key=str)} != {sorted(b, key=str)}"]
        return [diff for key in a for diff in _tensors_differ(a[key], b[key], f"{where}.{key}")]
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        if len(a) != len(b):
            return [f"{where}: length {len(a)} != {len(b)}"]
        return [diff for i, (x, y) in enumerate(zip(a, b, strict=True)) for diff in _tensors_differ(x, y, f"{where}[{i}]")]
    return [] if a == b else [f"{where}: {a!r} != {b!r}"]


def compare_models(path_a: Path, path_b: Path) -> list[str]:
    """
    :param path_a: A model zip written by ``save()``.
    :param path_b: Another one.
    :return: What differs: every ``.pth`` member (policy, optimizers) tensor by tensor, and the step counters.
    """
    import torch as th

    differences = []
    with zipfile.ZipFile(path_a) as a, zipfile.ZipFile(path_b) as b:
        members = sorted(name for name in a.namelist() if name.endswith(".pth"))
        if members != sorted(name for name in b.namelist() if name.endswith(".pth")):
            return [f"members {a.namelist()} != {b.namelist()}"]
        for name in members:
            with a.open(name) as file_a, b.open(name) as file_b:
                state_a = th.load(io.BytesIO(file_a.read()), weights_only=False)
                state_b = th.load(io.BytesIO(file_b.read()), weights_only=False)
            differences += _tensors_differ(state_a, state_b, name)
        data_a, data_b = json.loads(a.read("data")), json.loads(b.read("data"))
    for key in ("num_timesteps", "_n_updates", "_episode_num"):
        if data_a.get(key) != data_b.get(key):
            differences.append(f"data.{key}: {data_a.get(key)} != {data_b.get(key)}")
    return differences


def _arrays_differ(a: Any, b: Any, where: str) -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return [f"{where}: keys differ"]
        return [diff for key in a for diff in _arrays_differ(a[key], b[key], f"{where}[{key!r}]")]
    if isinstance(a, np.ndarray) and a.dtype != object:
        if not (isinstance(b, np.ndarray) and a.shape == b.shape and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")):
            rows = (
                np.flatnonzero((a != b).reshape(len(a), -1).any(axis=1))
                if isinstance(b, np.ndarray) and a.shape == b.shape
                else []
            )
            return [f"{where}: rows {list(rows[:5])}{'...' if len(rows) > 5 else ''} differ"]
        return []
    if isinstance(a, (bool, int, float, np.integer, np.floating, np.bool_)):
        return [] if a == b else [f"{where}: {a} != {b}"]
    return []  # env references, devices, object arrays of info dicts


def compare_buffers(path_a: Path, path_b: Path) -> list[str]:
    """
    :param path_a: A pickled replay buffer.
    :param path_b: Another one.
    :return: What differs: every numeric array of the buffer (observations, actions, rewards, dones, episode
        bookkeeping, whole arrays, so every row) and its counters (``pos``, ``full``, ...).
    """
    with open(path_a, "rb") as file:
        a = pickle.load(file)
    with open(path_b, "rb") as file:
        b = pickle.load(file)
    if type(a) is not type(b):
        return [f"buffer classes {type(a).__name__} != {type(b).__name__}"]
    return [diff for name in sorted(vars(a)) for diff in _arrays_differ(vars(a)[name], vars(b).get(name), name)]


def temp_files(folder: Path) -> list[Path]:
    """
    :param folder: A folder.
    :return: The temporary files of interrupted or running atomic writes under it.
    """
    return [Path(root) / name for root, _, names in os.walk(folder) for name in names if TEMP_MARKER in name]


# ------------------------------------------------------------------------------------ killing at random moments
@dataclass
class ChaosReport:
    """What happened to one path's interrupted run."""

    path: str
    kills: int = 0
    kills_in_write: int = 0
    processes: int = 0
    wall_s: float = 0.0
    differences: list[str] = field(default_factory=list)
    left_temp_files: list[str] = field(default_factory=list)

    @property
    def identical(self) -> bool:
        return not self.differences

    def line(self) -> str:
        return (
            f"{self.path}: {self.kills} kills ({self.kills_in_write} inside a write) over {self.processes} processes, "
            f"identical: {'yes' if self.identical else 'NO'}, temp files left: {len(self.left_temp_files)}, "
            f"{self.wall_s:.0f} s"
        )


def _newest_mtime_ns(folder: Path) -> int:
    newest = 0
    for root, _, names in os.walk(folder):
        for name in names:
            with contextlib.suppress(FileNotFoundError):
                newest = max(newest, os.stat(os.path.join(root, name)).st_mtime_ns)
    return newest


def _own_temp_files(folder: Path, pid: int) -> list[Path]:
    return [path for path in temp_files(folder) if path.name.endswith(f"{TEMP_MARKER}{pid}")]


def kill_at_random_moment(
    process: subprocess.Popen, watch: Path, rng: random.Random, max_delay: float, in_write: bool = False
) -> str | None:
    """
    SIGKILL ``process`` at a moment drawn from ``rng``: right after the start of its 1st to 3rd atomic write (a
    ``.tmp-<pid>`` file under ``watch``), or a random time up to ``max_delay`` s after it first wrote a file.

    :param process: The process.
    :param watch: Folder it writes to.
    :param rng: Generator of the plan.
    :param max_delay: Longest delay of a timed kill.
    :param in_write: Kill in a write whatever ``rng`` draws.
    :return: ``"in write"`` (a temporary file of the killed process is left), ``"killed"``, or ``None`` when the
        process ended by itself first.
    """
    in_write = rng.random() < 0.5 or in_write
    skip, delay = rng.randrange(3), rng.uniform(0.0, max_delay)
    started_ns, seen, deadline = time.time_ns(), set(), None
    while process.poll() is None:
        own = _own_temp_files(watch, process.pid)
        seen.update(path.name for path in own)
        if in_write and own and len(seen) > skip:
            break
        if not in_write:
            if deadline is None and (own or _newest_mtime_ns(watch) >= started_ns):
                deadline = time.monotonic() + delay
            if deadline is not None and time.monotonic() >= deadline:
                break
        time.sleep(0.001)
    else:
        return None
    process.send_signal(signal.SIGKILL)
    process.wait()
    return "in write" if _own_temp_files(watch, process.pid) else "killed"


def run_with_kills(
    report: ChaosReport,
    start: Callable[[], subprocess.Popen | None],
    watch: Path,
    rng: random.Random,
    kills: int,
    max_delay: float,
) -> None:
    """
    Start (and resume) a run until ``start`` says it is finished, killing the first ``kills`` processes (until one
    kill has landed inside a write, each kill is planned there).

    :param report: Counts are added to it.
    :param start: Starts the next process of the run (resuming it), or returns ``None`` when the run is finished.
    :param watch: Folder the run writes to.
    :param rng: Generator of the kill plans.
    :param kills: Number of kills.
    :param max_delay: Longest delay of a timed kill.
    """
    while (process := start()) is not None:
        report.processes += 1
        outcome = None
        if report.kills < kills:
            outcome = kill_at_random_moment(process, watch, rng, max_delay, in_write=report.kills_in_write == 0)
        if outcome is None:
            _finish(process, report.path)
            continue
        process.output.close()  # type: ignore[attr-defined]
        report.kills += 1
        report.kills_in_write += outcome == "in write"
        if report.processes > 4 * kills + 10:
            raise RuntimeError(f"{report.path}: no end after {report.processes} processes")


def _popen(command: list[str], cwd: Path, env: dict[str, str] | None = None) -> subprocess.Popen:
    environment = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1", **(env or {})}
    # A file, not a pipe: nobody reads the output while the process runs, and a full pipe would block it.
    output = tempfile.TemporaryFile("w+")  # noqa: SIM115  (closed by _finish or after the kill)
    process = subprocess.Popen(command, cwd=cwd, env=environment, stdout=output, stderr=subprocess.STDOUT, text=True)
    process.output = output  # type: ignore[attr-defined]
    return process


def _finish(process: subprocess.Popen, name: str) -> str:
    """Wait for ``process``; return its output, or raise with it when the process failed."""
    process.wait()
    process.output.seek(0)  # type: ignore[attr-defined]
    output = process.output.read()  # type: ignore[attr-defined]
    process.output.close()  # type: ignore[attr-defined]
    if process.returncode != 0:
        raise RuntimeError(f"{name}: {' '.join(map(str, process.args))} failed ({process.returncode}):\n{output[-6000:]}")
    return output


def _run_to_end(start: Callable[[], subprocess.Popen | None], name: str) -> float:
    """Run without kills; return the wall time, which scales the delays of the timed kills."""
    begin = time.perf_counter()
    while (process := start()) is not None:
        _finish(process, name)
    return time.perf_counter() - begin


# ------------------------------------------------------------------------------------ path 1: benchmarks/run.py
def run_straight_and_killed(
    report: ChaosReport,
    work: Path,
    start: Callable[[Path], Callable[[], subprocess.Popen | None]],
    rng: random.Random,
    kills: int,
) -> None:
    """
    Run a path to its end undisturbed in ``work/straight``, then again in ``work/killed`` with SIGKILLs.

    :param report: The path's report (its kill counts are filled in).
    :param work: Empty folder for both runs.
    :param start: Folder -> starter of that run's processes.
    :param rng: Generator of the kill plans.
    :param kills: Number of kills.
    """
    for name in ("straight", "killed"):
        (work / name).mkdir(parents=True)
    wall_s = _run_to_end(start(work / "straight"), report.path)
    run_with_kills(report, start(work / "killed"), work / "killed", rng, kills, max_delay=0.5 * wall_s)


def _runner_start(folder: Path, config: str) -> Callable[[], subprocess.Popen | None]:
    env = {"QTOPT_RESULTS": str(folder / "results"), "QTOPT_CHECKPOINTS": str(folder / "checkpoints")}
    command = [sys.executable, str(BENCHMARKS / "run.py"), "--single", config, "0", "--eval-episodes", "2"]

    def start() -> subprocess.Popen | None:
        if (folder / "results" / config / "0.done").exists():
            return None
        return _popen(command, folder, env)

    return start


def _runner_result(folder: Path, config: str) -> tuple[Path, list[dict[str, str]]]:
    run_folder = folder / "checkpoints" / config / "0"
    newest = max((path for path in run_folder.iterdir() if path.name.startswith("step-")), key=lambda path: path.name)
    with (folder / "results" / config / "0.csv").open() as file:
        rows = [{key: value for key, value in row.items() if key != "wall_s"} for row in csv.DictReader(file)]
    return newest, rows


def chaos_runner(work: Path, rng: random.Random, kills: int, config: str = RUNNER_CONFIG) -> ChaosReport:
    """
    :param work: Empty folder for both runs.
    :param rng: Generator of the kill plans.
    :param kills: Number of kills.
    :param config: A configuration of ``benchmarks/configs.py`` (QT-Opt, one env).
    :return: The report.
    """
    report, begin = ChaosReport("runner"), time.perf_counter()
    run_straight_and_killed(report, work, lambda folder: _runner_start(folder, config), rng, kills)
    (straight, straight_rows), (killed, killed_rows) = (_runner_result(work / n, config) for n in ("straight", "killed"))
    report.differences += compare_models(straight / "model.zip", killed / "model.zip")
    report.differences += compare_buffers(straight / "buffer.pkl", killed / "buffer.pkl")
    if straight_rows != killed_rows:
        report.differences.append(f"CSV rows (without wall_s) differ: {straight_rows} != {killed_rows}")
    report.left_temp_files = [str(path) for path in temp_files(work)]
    report.wall_s = time.perf_counter() - begin
    return report


# ------------------------------------------------------------------------------------ path 2: rl-zoo3 -i
def zoo_checkpoints(logs: Path) -> list[tuple[int, Path, Path]]:
    """
    :param logs: rl-zoo3's log folder (``-f``).
    :return: ``(steps, model, buffer)`` of every intact ``--save-freq`` checkpoint of every run folder, newest first.
    """
    from zoo_plugin.resume import intact_checkpoints

    folders = [path for path in (logs / "qtopt").glob("*") if path.is_dir()] if (logs / "qtopt").is_dir() else []
    return sorted((item for folder in folders for item in intact_checkpoints(folder)), key=lambda item: item[0], reverse=True)


def _monitor_rows(path: Path) -> list[dict[str, str]]:
    # The episodes' returns, lengths and successes; their times differ from run to run.
    with path.open() as file:
        next(file)  # the JSON header
        return [{key: value for key, value in row.items() if key != "t"} for row in csv.DictReader(file)]


def _evaluation_steps(path: Path) -> list[int]:
    # The steps of the evaluations (their episodes are of a fresh evaluation env after each resume).
    with np.load(path) as data:
        return data["timesteps"].tolist()


def _zoo_start(folder: Path, steps: int) -> Callable[[], subprocess.Popen | None]:
    common = ["--algo", "qtopt", "--env", "PandaReach-v3", "--seed", "0", "-f", "logs"]
    common += ["--eval-freq", str(ZOO_SAVE_FREQ), "--eval-episodes", "2"]
    common += ["--save-freq", str(ZOO_SAVE_FREQ), "-params", *ZOO_PARAMS]

    def start() -> subprocess.Popen | None:
        checkpoints = zoo_checkpoints(folder / "logs")
        if checkpoints and checkpoints[0][0] >= steps:
            return None
        if not checkpoints:  # killed before its first checkpoint: the user starts the run over, in a clean folder
            shutil.rmtree(folder / "logs", ignore_errors=True)
        resume = ["-i", str(checkpoints[0][1])] if checkpoints else []
        remaining = steps - (checkpoints[0][0] if checkpoints else 0)
        return _popen([sys.executable, "-m", "rl_zoo3.train", *common, "-n", str(remaining), *resume], folder)

    return start


def chaos_zoo(work: Path, rng: random.Random, kills: int) -> ChaosReport:
    """
    :param work: Empty folder for both runs.
    :param rng: Generator of the kill plans.
    :param kills: Number of kills.
    :return: The report.
    """
    report, begin = ChaosReport("zoo"), time.perf_counter()
    run_straight_and_killed(report, work, lambda folder: _zoo_start(folder, ZOO_STEPS), rng, kills)
    (_, model_a, buffer_a), (_, model_b, buffer_b) = (
        zoo_checkpoints(work / name / "logs")[0] for name in ("straight", "killed")
    )
    report.differences += compare_models(model_a, model_b)
    report.differences += compare_buffers(buffer_a, buffer_b)
    # One record: every resume went on in the first run's folder, with its monitor rows and evaluation steps.
    folders = sorted(path.name for path in (work / "killed" / "logs" / "qtopt").iterdir())
    if folders != [model_b.parent.name]:
        report.differences.append(f"the resumed run is spread over the folders {folders}")
    for name, read in (("0.monitor.csv", _monitor_rows), ("evaluations.npz", _evaluation_steps)):
        if read(model_a.parent / name) != read(model_b.parent / name):
            report.differences.append(f"{name}: {read(model_a.parent / name)} != {read(model_b.parent / name)}")
    report.left_temp_files = [str(path) for path in temp_files(work)]
    report.wall_s = time.perf_counter() - begin
    return report


# ------------------------------------------------------------------------------------ path 3: save / load / learn
def _pendulum_model(buffer_size: int) -> Any:
    import gymnasium as gym

    from sb3_qtopt import QTOpt, SeededResetWrapper

    kwargs = dict(learning_starts=100, batch_size=16, buffer_size=buffer_size, policy_kwargs=dict(net_arch=[32, 32]))
    # SeededResetWrapper saves the seed of the episode that follows a save with the model (QTOpt adds it to
    # panda-gym envs only).
    return QTOpt("MlpPolicy", SeededResetWrapper(gym.make("Pendulum-v1")), seed=3, **kwargs)


def _load_kwargs(load: Callable) -> dict[str, Any]:
    # Restoring the random generators is what a resume wants (an explicit choice where load() offers it).
    return {"restore_rng": True} if "restore_rng" in inspect.signature(load).parameters else {}


def save_load_worker(folder: Path, total: int, chunk: int, buffer_size: int) -> None:
    """
    What a user's training script does: ``learn(chunk)`` then save the buffer and the model (the model, written
    last, commits the pair), resuming from the newest complete pair.

    :param folder: Folder of the saved pairs.
    :param total: Steps of the whole run.
    :param chunk: Steps between two saves.
    :param buffer_size: Replay buffer size.
    """
    import torch as th

    from sb3_qtopt import QTOpt

    th.set_num_threads(1)
    folder.mkdir(parents=True, exist_ok=True)
    saved = sorted((int(m[1]) for path in folder.iterdir() if (m := _WORKER_MODEL.match(path.name))), reverse=True)
    model = _pendulum_model(buffer_size)
    if saved:
        env = model.get_env()  # a new process builds a new env
        model = QTOpt.load(folder / f"model_{saved[0]}.zip", env=env, **_load_kwargs(QTOpt.load))
        model.load_replay_buffer(folder / f"buffer_{saved[0]}.pkl")
        print(f"resumed from step {model.num_timesteps}", flush=True)
    while model.num_timesteps < total:
        model.learn(min(chunk, total - model.num_timesteps), reset_num_timesteps=model.num_timesteps == 0)
        model.save_replay_buffer(folder / f"buffer_{model.num_timesteps}.pkl")
        model.save(folder / f"model_{model.num_timesteps}.zip")
        for steps in sorted(int(m[1]) for path in folder.iterdir() if (m := _WORKER_MODEL.match(path.name)))[:-2]:
            (folder / f"model_{steps}.zip").unlink()  # the model first: a pair without it is never resumed
            (folder / f"buffer_{steps}.pkl").unlink()


def _save_load_start(folder: Path, total: int, buffer_size: int) -> Callable[[], subprocess.Popen | None]:
    command = [sys.executable, str(Path(__file__).resolve()), "worker", str(folder / "saves")]
    command += ["--total", str(total), "--chunk", str(SAVE_LOAD_CHUNK), "--buffer-size", str(buffer_size)]

    def start() -> subprocess.Popen | None:
        if (folder / "saves" / f"model_{total}.zip").exists():
            return None
        return _popen(command, folder)

    return start


def chaos_save_load(
    work: Path, rng: random.Random, kills: int, total: int = SAVE_LOAD_STEPS, buffer_size: int = 300_000
) -> ChaosReport:
    """
    :param work: Empty folder for both runs.
    :param rng: Generator of the kill plans.
    :param kills: Number of kills.
    :param total: Steps of the run (a multiple of 200, Pendulum's episode length).
    :param buffer_size: Replay buffer size (a large one makes each save last long enough to be hit).
    :return: The report.
    """
    report, begin = ChaosReport("save-load"), time.perf_counter()
    run_straight_and_killed(report, work, lambda folder: _save_load_start(folder, total, buffer_size), rng, kills)
    a, b = (work / name / "saves" for name in ("straight", "killed"))
    report.differences += compare_models(a / f"model_{total}.zip", b / f"model_{total}.zip")
    report.differences += compare_buffers(a / f"buffer_{total}.pkl", b / f"buffer_{total}.pkl")
    report.left_temp_files = [str(path) for path in temp_files(work)]
    report.wall_s = time.perf_counter() - begin
    return report


PATHS: dict[str, Callable[[Path, random.Random, int], ChaosReport]] = {
    "runner": chaos_runner,
    "zoo": chaos_zoo,
    "save-load": chaos_save_load,
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command")
    worker = sub.add_parser("worker", help="the save/load training script (what the chaos test kills)")
    worker.add_argument("folder", type=Path)
    worker.add_argument("--total", type=int, default=SAVE_LOAD_STEPS)
    worker.add_argument("--chunk", type=int, default=SAVE_LOAD_CHUNK)
    worker.add_argument("--buffer-size", type=int, default=300_000)
    parser.add_argument("--paths", nargs="*", choices=sorted(PATHS), default=list(PATHS))
    parser.add_argument("--kills", type=int, default=12, help="kills per path")
    parser.add_argument("--seed", type=int, default=0, help="seed of the kill plans")
    parser.add_argument("--keep", type=Path, help="work in this (empty) folder and keep it")
    args = parser.parse_args()
    if args.command == "worker":
        save_load_worker(args.folder, args.total, args.chunk, args.buffer_size)
        return
    sys.path.insert(0, str(BENCHMARKS.parent))
    work = args.keep or Path(tempfile.mkdtemp(prefix="chaos_resume_"))
    try:
        reports = [PATHS[name](work / name, random.Random(f"{args.seed}-{name}"), args.kills) for name in args.paths]
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    for report in reports:
        print(report.line())
        for line in report.differences[:20] + report.left_temp_files[:20]:
            print(f"  {line}")
    if not all(report.identical and not report.left_temp_files for report in reports):
        raise SystemExit(1)


if __name__ == "__main__":
    main()
