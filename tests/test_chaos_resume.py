"""
Resumes after SIGKILLs at random moments are the uninterrupted run, bit for bit, on each resume path (the runner,
rl-zoo3's ``-i``, ``save``/``load``), and the temporary files of interrupted writes are removed by the next writer.

The kill plans come from a seeded generator (``benchmarks/chaos_resume.py``, whose command line is the long
version); the first kills of each run are timed to land inside a checkpoint write.
"""

import importlib.util
import os
import random
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import TINY_NET

from sb3_qtopt import QTOpt
from sb3_qtopt.common.files import atomic_write, write_text_atomic

CHAOS_PATH = Path(__file__).resolve().parent.parent / "benchmarks" / "chaos_resume.py"
KILLS = 4


def _chaos_module():
    spec = importlib.util.spec_from_file_location("benchmarks_chaos_resume", CHAOS_PATH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


chaos = _chaos_module()


def _check(report) -> None:
    print(report.line())
    assert report.differences == []
    assert report.left_temp_files == []
    assert report.kills >= 2 and report.kills_in_write >= 1, report.line()


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_runner_resumes_after_kills_as_the_uninterrupted_run(tmp_path):
    # benchmarks/run.py resumes by itself; its CSV rows (but their wall times) must match too.
    _check(chaos.chaos_runner(tmp_path, random.Random("runner-0"), KILLS))


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_zoo_resumes_after_kills_as_the_uninterrupted_run(tmp_path):
    _check(chaos.chaos_zoo(tmp_path, random.Random("zoo-0"), KILLS))


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_save_load_resumes_after_kills_as_the_uninterrupted_run(tmp_path):
    _check(chaos.chaos_save_load(tmp_path, random.Random("save-load-0"), KILLS, total=600, buffer_size=100_000))


def _dead_pid() -> int:
    process = subprocess.Popen([sys.executable, "-c", "pass"])
    process.wait()
    return process.pid


def _temp_of(path: Path, pid: int) -> Path:
    temp = path.with_name(f".{path.name}.tmp-{pid}")
    temp.write_bytes(b"partial write")
    return temp


def _write_model(path: Path) -> None:
    QTOpt("MlpPolicy", "Pendulum-v1", policy_kwargs=TINY_NET).save(path)


def _write_buffer(path: Path) -> None:
    model = QTOpt("MlpPolicy", "Pendulum-v1", buffer_size=100, policy_kwargs=TINY_NET)
    model.save_replay_buffer(path)


def _write_text(path: Path) -> None:
    write_text_atomic(path, "done")


@pytest.mark.parametrize("write", [_write_model, _write_buffer, _write_text], ids=["save", "save_replay_buffer", "text"])
def test_writer_removes_temp_files_of_dead_writers_only(tmp_path, write):
    suffix = {"_write_model": ".zip", "_write_buffer": ".pkl"}.get(write.__name__, ".json")
    target = tmp_path / f"checkpoint{suffix}"
    stale = _temp_of(target, _dead_pid())
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        running = _temp_of(target, sleeper.pid)  # a writer still at work: its file stays
        other = _temp_of(tmp_path / "other.zip", _dead_pid())  # another file's: not this writer's to judge
        write(target)
        assert target.is_file()
        assert not stale.exists()
        assert running.exists() and other.exists()
    finally:
        sleeper.kill()
        sleeper.wait()


def test_interrupted_atomic_write_leaves_the_old_file_and_no_temp_file(tmp_path):
    target = tmp_path / "state.json"
    write_text_atomic(target, "old")
    with pytest.raises(KeyboardInterrupt), atomic_write(target, "w") as file:
        file.write("new, half")
        raise KeyboardInterrupt
    assert target.read_text() == "old"
    assert sorted(os.listdir(tmp_path)) == ["state.json"]
