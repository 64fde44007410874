"""
rl-zoo3 runs that survive interruptions and repeat: ``-i`` from ``--save-freq`` checkpoints (buffer, step count,
damaged files), seeded runs, and Optuna workers killed mid-trial.

Like ``test_zoo.py``, the end-to-end tests run ``python -m rl_zoo3.train`` in subprocesses on real files.
"""

import json
import os
import pickle
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import optuna
import pytest
import torch as th
from zoo_settings import PD_CALLBACKS, TINY_PARAMS

from zoo_plugin.resume import checkpoint_buffer_path
from zoo_plugin.storage import GRACE_PERIOD_ENV, HEARTBEAT_INTERVAL_ENV, heartbeat_settings


def zoo_env(**extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", **extra)
    return env


def zoo_train(*args: str, cwd: Path, check: bool = True, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """
    Run ``python -m rl_zoo3.train *args``; with ``check``, fail with its output when it fails.

    :return: The completed process (stdout and stderr merged in ``stdout``).
    """
    command = [sys.executable, "-m", "rl_zoo3.train", *args]
    result = subprocess.run(
        command, cwd=cwd, env=env or zoo_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=300
    )
    if check:
        assert result.returncode == 0, f"{' '.join(command)} failed:\n{result.stdout[-6000:]}"
    return result


def saved_num_timesteps(model_path: Path) -> int:
    # Read from the archive: loading a HER model would need its env.
    with zipfile.ZipFile(model_path) as archive:
        return json.loads(archive.read("data"))["num_timesteps"]


def load_buffer(path: Path):
    with open(path, "rb") as file:
        return pickle.load(file)


# ------------------------------------------------------------------------------------ A: resume with -i
def test_checkpoint_buffer_path():
    assert checkpoint_buffer_path("run/rl_model_1200_steps.zip") == Path("run/rl_model_replay_buffer_1200_steps.pkl")
    assert checkpoint_buffer_path("run/PandaReach-v3.zip") == Path("run/replay_buffer.pkl")
    assert checkpoint_buffer_path("run/best_model.zip") == Path("run/replay_buffer.pkl")


@pytest.mark.slow
def test_resume_from_checkpoint_with_buffer(tmp_path):
    common = ("--algo", "qtopt", "--env", "PandaPickAndPlace-v3", "--eval-freq", "-1", "--seed", "0", "-f", "logs")
    zoo_train(*common, "-n", "300", "--save-freq", "100", "-params", *TINY_PARAMS, PD_CALLBACKS, cwd=tmp_path)
    first = tmp_path / "logs" / "qtopt" / "PandaPickAndPlace-v3_1"
    assert {path.name for path in first.glob("rl_model_*")} == {
        "rl_model_100_steps.zip",
        "rl_model_200_steps.zip",
        "rl_model_300_steps.zip",
        # Where the monitor files ended at each checkpoint, for a resume in this folder.
        "rl_model_record_100_steps.json",
        "rl_model_record_200_steps.json",
        "rl_model_record_300_steps.json",
        # The newest two buffers are kept.
        "rl_model_replay_buffer_200_steps.pkl",
        "rl_model_replay_buffer_300_steps.pkl",
    }
    # Saved once the 200th transition is stored: 100 PD-expert transitions + 200 online ones.
    buffer = load_buffer(first / "rl_model_replay_buffer_200_steps.pkl")
    assert buffer.size() == 300

    # A buffer cut short (a kill while an older, non-atomic writer wrote it): a clear error and the way out.
    damaged = first / "rl_model_replay_buffer_300_steps.pkl"
    damaged.write_bytes(b"")
    failed = zoo_train(*common, "-n", "100", "-i", str(first / "rl_model_300_steps.zip"), cwd=tmp_path, check=False)
    assert failed.returncode != 0
    assert "CorruptFileError" in failed.stdout
    assert f"{damaged} is corrupt or truncated (0 bytes" in failed.stdout
    assert f"resume with -i {first / 'rl_model_200_steps.zip'}" in failed.stdout

    resumed = zoo_train(
        *common,
        *("-n", "100", "--save-freq", "100", "--save-replay-buffer", "-i", str(first / "rl_model_200_steps.zip")),
        # The same callbacks as the first run: they must see the loaded buffer and add nothing.
        *("-params", PD_CALLBACKS),
        cwd=tmp_path,
    )
    assert f"Loading replay buffer {first / 'rl_model_replay_buffer_200_steps.pkl'}" in resumed.stdout
    assert "PDExpertCallback: replay buffer already holds 100 offline transitions" in resumed.stdout
    assert "offline pre-training" not in resumed.stdout
    # The run goes on in its folder (rl-zoo3 would start a new one), its monitor rows up to step 200 kept.
    second = tmp_path / resumed.stdout.split("Log path: ", 1)[1].splitlines()[0]
    assert second == first and sorted(path.name for path in first.parent.iterdir()) == [first.name]
    assert f"Continuing the run in {first} from step 200: 0.monitor.csv continued" in resumed.stdout
    # -n counts the steps of this run; the step count goes on from the checkpoint's 200.
    assert saved_num_timesteps(second / "PandaPickAndPlace-v3.zip") == 300
    assert (second / "rl_model_300_steps.zip").is_file()
    buffer = load_buffer(second / "replay_buffer.pkl")
    assert buffer.size() == 400  # 300 loaded + 100 new, no second PD-expert fill
    assert buffer._pd_expert_offline_steps == 100


# ------------------------------------------------------------------------------------ B: seeded Reach runs
@pytest.mark.slow
def test_seeded_reach_runs_repeat(tmp_path):
    runs = []
    for name in ("a", "b"):
        zoo_train(
            *("--algo", "qtopt", "--env", "PandaReach-v3", "-n", "150", "--eval-freq", "-1", "--seed", "0"),
            *("-f", f"logs_{name}", "--save-replay-buffer", "-params", *TINY_PARAMS),
            cwd=tmp_path,
        )
        runs.append(tmp_path / f"logs_{name}" / "qtopt" / "PandaReach-v3_1")
    buffers = [load_buffer(run / "replay_buffer.pkl") for run in runs]
    assert buffers[0].size() == buffers[1].size() == 150  # three 50-step episodes
    for key in ("desired_goal", "observation"):
        # panda-gym draws the goals of episodes 2 and 3 from OS entropy unless the resets are seeded.
        np.testing.assert_array_equal(buffers[0].observations[key][:150], buffers[1].observations[key][:150])
    policies = []
    for run in runs:
        with zipfile.ZipFile(run / "PandaReach-v3.zip") as archive, archive.open("policy.pth") as file:
            policies.append(th.load(file, weights_only=True))
    assert policies[0].keys() == policies[1].keys()
    for name, tensor in policies[0].items():
        assert th.equal(tensor, policies[1][name]), name


# -------------------------------------------------------------------------------- C: killed Optuna workers
def test_heartbeat_settings(monkeypatch):
    monkeypatch.delenv(HEARTBEAT_INTERVAL_ENV, raising=False)
    monkeypatch.delenv(GRACE_PERIOD_ENV, raising=False)
    assert heartbeat_settings() == (60, 120)
    monkeypatch.setenv(HEARTBEAT_INTERVAL_ENV, "5")
    assert heartbeat_settings() == (5, 10)
    monkeypatch.setenv(GRACE_PERIOD_ENV, "30")
    assert heartbeat_settings() == (5, 30)
    monkeypatch.setenv(GRACE_PERIOD_ENV, "5")
    with pytest.raises(ValueError, match="must be longer"):
        heartbeat_settings()
    monkeypatch.setenv(HEARTBEAT_INTERVAL_ENV, "0")
    assert heartbeat_settings() is None


def optimize_args(storage: str, n_timesteps: int, log_folder: str) -> list[str]:
    return [
        *("--algo", "qtopt", "--env", "PandaReach-v3", "-optimize", "--n-trials", "1", "--n-jobs", "1"),
        *("--sampler", "random", "--pruner", "none", "--storage", storage, "--study-name", "killed"),
        *("-n", str(n_timesteps), "--n-evaluations", "1", "--eval-episodes", "1", "--no-optim-plots", "-f", log_folder),
        *("-params", "learning_starts:50", "buffer_size:2000", "target_cem_samples:8", "target_cem_elites:2"),
    ]


def trial_states(storage: str) -> list[optuna.trial.TrialState]:
    study = optuna.load_study(study_name="killed", storage=storage)
    return [trial.state for trial in study.get_trials(deepcopy=False)]


@pytest.mark.slow
def test_killed_worker_trial_fails(tmp_path):
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    env = zoo_env(**{HEARTBEAT_INTERVAL_ENV: "1", GRACE_PERIOD_ENV: "2"})
    # A trial far too long to finish: the worker is killed in the middle of it.
    worker = subprocess.Popen(
        [sys.executable, "-m", "rl_zoo3.train", *optimize_args(storage, 1_000_000, "logs_killed")],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        deadline = time.monotonic() + 120
        while True:
            assert worker.poll() is None, worker.stdout.read()[-6000:]
            assert time.monotonic() < deadline, "the worker started no trial"
            try:
                if trial_states(storage) == [optuna.trial.TrialState.RUNNING]:
                    break
            except Exception:  # KeyError, OperationalError, ...: the worker is still creating the schema or study
                pass
            time.sleep(0.5)
        time.sleep(1.5)  # at least one heartbeat written
        os.kill(worker.pid, signal.SIGKILL)
        worker.wait(timeout=30)
    finally:
        if worker.poll() is None:
            os.kill(worker.pid, signal.SIGKILL)
            worker.wait(timeout=30)
        worker.stdout.close()
    # Nobody told the study: the trial still looks alive.
    assert trial_states(storage) == [optuna.trial.TrialState.RUNNING]

    time.sleep(3)  # past the grace period
    result = zoo_train(*optimize_args(storage, 100, "logs_next"), cwd=tmp_path, env=env)
    assert "trials [0] of study 'killed' had no heartbeat (killed worker): marked FAIL" in result.stdout
    assert trial_states(storage) == [optuna.trial.TrialState.FAIL, optuna.trial.TrialState.COMPLETE]
