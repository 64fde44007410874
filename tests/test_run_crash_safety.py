"""Crash safety of ``benchmarks/run.py`` with real processes: kills in a checkpoint write, damaged checkpoints,
orphaned children and a second writer."""

import csv
import fcntl
import importlib.util
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from types import ModuleType

import psutil
import pytest

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"
RUN = BENCHMARKS / "run.py"
CONFIG = "test_tiny_reach"
EVALUATIONS = [0, 100, 200, 300, 400, 500]
HANG_MARKER = "test hook: hanging in the write of "


def _module(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"benchmarks_{name}", BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def env(tmp_path: Path) -> dict[str, str]:
    """Environment of the runner's processes, with results and checkpoints under ``tmp_path``."""
    variables = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    variables.update(QTOPT_RESULTS=str(tmp_path / "results"), QTOPT_CHECKPOINTS=str(tmp_path / "checkpoints"))
    variables.pop("QTOPT_TEST_HANG_IN_WRITE", None)
    return variables


def _start(env: dict[str, str], *args: str, hang: str) -> subprocess.Popen:
    command = [sys.executable, str(RUN), *args, "--eval-episodes", "2"]
    environment = {**env, "QTOPT_TEST_HANG_IN_WRITE": hang}
    return subprocess.Popen(command, env=environment, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _run(env: dict[str, str], *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    command = [sys.executable, str(RUN), *args, "--eval-episodes", "2"]
    return subprocess.run(command, env=env, capture_output=True, text=True, timeout=timeout)


def _wait_for_hang(process: subprocess.Popen) -> Path:
    """Read the process's output until the test hook says it hangs; return the temporary file it writes."""
    output = []
    for line in process.stdout:
        output.append(line)
        if line.startswith(HANG_MARKER):
            return Path(line[len(HANG_MARKER) :].strip())
    raise AssertionError(f"the runner ended (code {process.wait()}) before the hook:\n{''.join(output)}")


def _online_steps(csv_path: Path) -> list[int]:
    with csv_path.open() as file:
        return [int(row["online_steps"]) for row in csv.DictReader(file)]


def _steps(run_folder: Path) -> list[str]:
    return sorted(path.name for path in run_folder.iterdir() if path.is_dir())


def _gone(process: psutil.Process, timeout: float) -> bool:
    """Whether the process ends within ``timeout`` s: a zombie counts once its other threads (and files) are gone."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if process.status() == psutil.STATUS_ZOMBIE and process.num_threads() <= 1:
                return True
        except psutil.NoSuchProcess:
            return True
        time.sleep(0.1)
    return False


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_kill_in_checkpoint_write_resumes_from_previous_checkpoint(env, tmp_path, monkeypatch):
    results, run_folder = tmp_path / "results" / CONFIG, tmp_path / "checkpoints" / CONFIG / "0"
    process = _start(env, "--single", CONFIG, "0", hang="step-000000300/buffer.pkl")
    temp = _wait_for_hang(process)
    process.kill()
    process.wait()
    assert temp.is_file() and temp.parent == run_folder / "step-000000300"
    assert not (temp.parent / "state.json").exists()
    assert _online_steps(results / "0.csv") == [0, 100, 200]
    assert _steps(run_folder) == ["step-000000100", "step-000000200", "step-000000300"]

    # The committed newest checkpoint loses its end on disk, as in the bug report's truncated buffer.pkl.
    buffer = run_folder / "step-000000200" / "buffer.pkl"
    with buffer.open("r+b") as file:
        file.truncate(buffer.stat().st_size // 2)
    stale_csv = results / f".0.csv.tmp-{process.pid}"
    stale_csv.write_text("env_steps,online")

    finished = _run(env, "--single", CONFIG, "0")
    assert finished.returncode == 0, finished.stderr
    assert "checkpoint step-000000300 is damaged or incomplete" in finished.stderr
    assert "checkpoint step-000000200 is damaged or incomplete" in finished.stderr
    assert "(online step 100)" in finished.stdout
    assert f"removed {stale_csv}" in finished.stdout
    assert not list(tmp_path.rglob("*.tmp-*"))
    assert _online_steps(results / "0.csv") == EVALUATIONS
    assert (results / "0.done").is_file()
    assert _steps(run_folder) == ["step-000000400", "step-000000500"]

    report = _module("report")
    monkeypatch.setattr(report, "RESULTS", tmp_path / "results")
    run = report.read_csvs(CONFIG)[0]
    assert run["online_steps"].tolist() == EVALUATIONS
    assert (run["env_steps"][1:] > run["env_steps"][:-1]).all()


def test_run_without_checkpoint_keeps_the_rows_it_had_reached(env, tmp_path, monkeypatch):
    # What a new checkout finds: the CSV of a run whose checkpoints stayed on another machine.
    results = tmp_path / "results" / CONFIG
    results.mkdir(parents=True)
    lost = ",".join(_module("run").FIELDS) + "\n0,0,0.1,0.0,\n100,100,9.9,0.75,\n"
    (results / "0.csv").write_text(lost)

    finished = _run(env, "--single", CONFIG, "0")
    assert finished.returncode == 0, finished.stderr
    assert f"the rows it had reached are kept in {results / '0.csv.started-over'}" in finished.stdout
    assert (results / "0.csv.started-over").read_text() == lost
    assert _online_steps(results / "0.csv") == EVALUATIONS

    report = _module("report")
    monkeypatch.setattr(report, "RESULTS", tmp_path / "results")
    assert {seed: run["online_steps"].tolist() for seed, run in report.read_csvs(CONFIG).items()} == {0: EVALUATIONS}


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_distributed_run_killed_in_a_checkpoint_write_resumes(env, tmp_path):
    # The same runner through sb3_qtopt.distributed.learn (issue 12's headline configurations): a kill loses at
    # most the evaluations after the last committed checkpoint, and the resumed run ends with every evaluation.
    config = "test_tiny_reach_distributed"
    results = tmp_path / "results" / config
    process = _start(env, "--single", config, "0", hang="step-000000300/buffer.pkl")
    _wait_for_hang(process)
    process.kill()
    process.wait()
    assert _online_steps(results / "0.csv") == [0, 100, 200]

    finished = _run(env, "--single", config, "0", timeout=600)
    assert finished.returncode == 0, finished.stderr
    assert "(online step 200)" in finished.stdout
    assert _online_steps(results / "0.csv") == EVALUATIONS
    assert (results / "0.done").is_file()
    with (results / "0.csv").open() as file:
        env_steps = [int(row["env_steps"]) for row in csv.DictReader(file)]
    assert env_steps == EVALUATIONS  # no offline steps: the learner's step counter went on from the checkpoint


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_child_dies_with_parent_and_second_writer_is_refused(env, tmp_path):
    lock = tmp_path / "checkpoints" / CONFIG / "0" / "writer.lock"
    parent = _start(env, "--configs", CONFIG, "--seeds", "0", hang="step-000000100/buffer.pkl")
    child = None
    try:
        _wait_for_hang(parent)
        child = psutil.Process(int(lock.read_text()))
        assert child.ppid() == parent.pid

        second = _run(env, "--single", CONFIG, "0")
        assert second.returncode == 3
        assert f"is already being trained by process {child.pid}" in second.stderr

        parent.kill()
        parent.wait()
        assert _gone(child, timeout=10)
    finally:
        parent.kill()
        parent.wait()
        parent.stdout.close()
        if child is not None and child.is_running():
            child.kill()
    descriptor = os.open(lock, os.O_RDWR)
    fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)  # the kernel released the dead writer's lock
    os.close(descriptor)
    assert _online_steps(tmp_path / "results" / CONFIG / "0.csv") == [0]


@pytest.mark.timeout(120)
def test_watchdog_stops_a_child_whose_parent_died_before_it_watched(tmp_path):
    # The shell exits at once, before the child can ask for a parent-death signal: only the watchdog is left.
    code = f"import sys, time; sys.path.insert(0, {str(BENCHMARKS)!r}); import run; run.die_with_parent(int(sys.argv[1]))"
    code += "; time.sleep(60)"
    log = tmp_path / "child.log"
    shell = f'{sys.executable} -c "{code}" $$ > {log} 2>&1 & echo $!'
    orphan = psutil.Process(int(subprocess.run(["sh", "-c", shell], capture_output=True, text=True, check=True).stdout))
    try:
        assert _gone(orphan, timeout=60)
    finally:
        if orphan.is_running():
            orphan.kill()
    assert "is gone, stopping this run's writer" in log.read_text()


@pytest.fixture
def benchmarks(monkeypatch) -> tuple[ModuleType, ModuleType]:
    """``benchmarks/run.py`` and ``benchmarks/configs.py`` imported in this process."""
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    import configs

    return _module("run"), configs


def _state(online_steps: int) -> dict:
    rows = [{"env_steps": s, "online_steps": s, "wall_s": 0.0, "success_rate": 0.0, "offline_fraction": ""} for s in (0, 100)]
    return {"online_steps": online_steps, "wall_s": 0.0, "offline_steps": 0, "rows": rows[: online_steps // 100 + 1]}


@pytest.mark.parametrize("config", ["test_tiny_reach", "test_tiny_reach_tqc"])
def test_zero_byte_model_falls_back_to_previous_checkpoint(benchmarks, config, tmp_path):
    run, configs = benchmarks
    model, _ = configs.build(configs.TEST_EXPERIMENTS[config], seed=0)
    model.learn(60)
    run.write_checkpoint(model, tmp_path, _state(0))
    run.write_checkpoint(model, tmp_path, _state(100))
    (tmp_path / "step-000000100" / "model.zip").write_bytes(b"")

    with pytest.warns(UserWarning, match="step-000000100 is damaged or incomplete"):
        restored, state = run.restore(model, tmp_path)
    assert type(restored) is type(model)
    assert state["online_steps"] == 0 and len(state["rows"]) == 1
    assert restored.replay_buffer.size() == model.replay_buffer.size()
    assert _steps(tmp_path) == ["step-000000000"]
    assert not list(tmp_path.rglob("*.tmp-*"))


def test_legacy_checkpoint_is_adopted_without_duplicated_rows(benchmarks, tmp_path):
    run, configs = benchmarks
    model, _ = configs.build(configs.TEST_EXPERIMENTS[CONFIG], seed=0)
    model.learn(60)
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    (tmp_path / "state.json").write_text(json.dumps({"online_steps": 100, "wall_s": 1.0, "offline_steps": 0}))
    # What two writers and a kill left: rows repeated, a row past the checkpoint and a cut last line.
    csv_path = tmp_path / "0.csv"
    csv_path.write_text(",".join(run.FIELDS) + "\n0,0,0.0,0.0,\n100,100,1.0,0.5,\n100,100,1.1,0.0,\n200,200,2.0,0.5,\n300,3")

    run.adopt_legacy_checkpoint(tmp_path, csv_path)
    _, state = run.restore(model, tmp_path)
    assert [int(row["online_steps"]) for row in state["rows"]] == [0, 100]
    assert state["rows"][1]["success_rate"] == "0.5"
    assert not (tmp_path / "state.json").exists() and not (tmp_path / "model.zip").exists()
