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

import gymnasium as gym
import numpy as np
import pytest
from conftest import TINY_NET
from envs import PointGoalEnv
from stable_baselines3.common.callbacks import BaseCallback

from sb3_qtopt import QTOpt, SeededResetWrapper
from sb3_qtopt.common.callbacks import SettledCheckpointMixin
from sb3_qtopt.common.files import atomic_write, write_text_atomic

CHAOS_PATH = Path(__file__).resolve().parent.parent / "benchmarks" / "chaos_resume.py"
KILLS = 3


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


class _EndsWhenOut(gym.Wrapper):
    """Episodes end when the point leaves [-1.2, 1.2]^2: their lengths vary, checkpoints fall inside episodes."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated or bool(np.abs(obs["observation"]).max() > 1.2), truncated, info


class _SaveEvery(SettledCheckpointMixin, BaseCallback):
    def __init__(self, folder: Path, every: int) -> None:
        super().__init__()
        self.folder, self.every, self.saved = folder, every, []

    def _checkpoint_due(self) -> bool:
        return self.num_timesteps % self.every == 0

    def _save_checkpoint(self) -> None:
        self.model.save_replay_buffer(self.folder / f"buffer_{self.num_timesteps}.pkl")
        self.model.save(self.folder / f"model_{self.num_timesteps}.zip")
        self.saved.append(self.num_timesteps)


def _varying_episodes_model(seed: int) -> QTOpt:
    env = SeededResetWrapper(_EndsWhenOut(PointGoalEnv(episode_length=20)))
    return QTOpt("MultiInputPolicy", env, learning_starts=40, batch_size=16, policy_kwargs=TINY_NET, seed=seed)


def test_settled_checkpoint_waits_for_the_episode_end_and_resumes_exactly(tmp_path):
    straight = _varying_episodes_model(seed=3)
    saver = _SaveEvery(tmp_path, every=50)
    straight.learn(300, callback=saver)
    straight.save(tmp_path / "straight.zip")
    straight.save_replay_buffer(tmp_path / "straight.pkl")
    # Requested at 50, 100, ...; written after the transition and the gradient step, once the episode has ended.
    deferred = [steps for steps in saver.saved if steps % 50 != 0]
    assert deferred and all(0 <= steps - 50 * (steps // 50) < 20 for steps in saver.saved), saver.saved
    steps = deferred[0]

    resumed = QTOpt.load(tmp_path / f"model_{steps}.zip", env=_varying_episodes_model(seed=99).get_env(), restore_rng=True)
    resumed.load_replay_buffer(tmp_path / f"buffer_{steps}.pkl")
    assert resumed.num_timesteps == steps and resumed.replay_buffer.dones[steps - 1].all()  # the episode had ended
    resumed.learn(300 - steps, reset_num_timesteps=False)
    resumed.save(tmp_path / "resumed.zip")
    resumed.save_replay_buffer(tmp_path / "resumed.pkl")
    assert chaos.compare_models(tmp_path / "straight.zip", tmp_path / "resumed.zip") == []
    assert chaos.compare_buffers(tmp_path / "straight.pkl", tmp_path / "resumed.pkl") == []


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
