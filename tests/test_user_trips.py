"""What a new user tripped over: progress in log files, output they cannot act on, envs without a zoo entry."""

import importlib.util
import os
import re
import subprocess
import sys
import time
import warnings

import pytest
import yaml

from sb3_qtopt.common.progress import INTERVAL_ENV, ProgressLines, progress_bar_context, progress_interval_s

PYBULLET_NOISE = ("argv[0]=", "background_color", "pybullet build time")


def run_python(code: str, timeout: float = 300, **env: str) -> str:
    result = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "OMP_NUM_THREADS": "1", **env},
    )
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout + result.stderr


# ------------------------------------------------------------------------------------------- progress in log files
def test_learn_progress_reaches_a_log_file_while_it_runs():
    # Long enough (a few seconds on an idle 2-core machine) for several 0.3 s progress lines before the end.
    STEPS = 3000
    code = (
        "from sb3_qtopt import QTOpt\n"
        "model = QTOpt('MlpPolicy', 'Pendulum-v1', learning_starts=150, buffer_size=1000, batch_size=32,"
        " policy_kwargs={'net_arch': [32, 32]})\n"
        f"model.learn({STEPS}, progress_bar=True)\n"
    )
    process = subprocess.Popen(
        [sys.executable, "-c", code],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1", INTERVAL_ENV: "0.3"},
    )
    seen_while_running = []
    lines = []
    for line in process.stdout:  # a pipe, as a log file: not a terminal
        lines.append(line.rstrip())
        match = re.match(rf"training: +\d+% (\d+)/{STEPS} steps, [\d.]+ steps/s, .* elapsed", line)
        if match and process.poll() is None:
            seen_while_running.append(int(match.group(1)))
    assert process.wait(timeout=300) == 0, "\n".join(lines)
    assert len(seen_while_running) >= 2, lines
    assert seen_while_running == sorted(seen_while_running) and 0 < seen_while_running[0] < STEPS
    assert lines[-1].startswith(f"training: 100% {STEPS}/{STEPS} steps in "), lines


def test_progress_lines_instead_of_a_bar_when_output_is_not_a_terminal(capsys):
    # What PD-data collection, offline data loading and pre-training use.
    with progress_bar_context(10, True, "PD data", unit="steps", interval_s=0.01) as bar:
        assert isinstance(bar, ProgressLines)
        for _ in range(10):
            time.sleep(0.012)
            bar.update(1)
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "PD data:   0% 0/10 steps"
    assert re.fullmatch(r"PD data: +\d+% \d/10 steps, [\d.]+ steps/s, 0 s elapsed, about 0 s left", lines[1]), lines
    assert lines[-1].startswith("PD data: 100% 10/10 steps in 0 s")
    assert len(lines) >= 5
    with progress_bar_context(10, False, "nothing") as bar:
        bar.update(10)
    assert capsys.readouterr().out == ""


def test_progress_interval_setting(monkeypatch):
    monkeypatch.delenv(INTERVAL_ENV, raising=False)
    assert progress_interval_s() == 30.0
    monkeypatch.setenv(INTERVAL_ENV, "5")
    assert progress_interval_s() == 5.0 and progress_interval_s(2) == 2.0
    monkeypatch.setenv(INTERVAL_ENV, "often")
    with pytest.raises(ValueError, match=f"{INTERVAL_ENV}='often'"):
        progress_interval_s()
    with pytest.raises(ValueError, match="positive number of seconds"):
        progress_interval_s(0)


# ------------------------------------------------------------------------------------------- noise
def test_panda_envs_are_made_without_pybullet_lines():
    output = run_python(
        "from sb3_qtopt.common.envs import ensure_panda_gym_registered\n"
        "ensure_panda_gym_registered('PandaReach-v3')\n"
        "import gymnasium as gym\n"
        "print('made', flush=True)\n"
        "for env_id in ('PandaReach-v3', 'PandaPush-v3'):\n"
        "    env = gym.make(env_id); env.reset(seed=0); env.close()\n"
        "print('closed')\n"
    )
    assert output.split() == ["made", "closed"], output


def test_heartbeat_storage_without_experimental_warning(tmp_path):
    pytest.importorskip("optuna")
    from zoo_plugin.storage import heartbeat_storage

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        storage = heartbeat_storage(f"sqlite:///{tmp_path / 'study.db'}")
    assert storage is not None and storage.heartbeat_interval == 60
    assert [str(warning.message) for warning in caught if "experimental" in str(warning.message)] == []


# ------------------------------------------------------------------------------------------- envs without a zoo entry
@pytest.mark.parametrize(
    ("env_id", "policy", "note"),
    [
        ("PandaReachJoints-v3", "MultiInputPolicy", ", with MultiInputPolicy for its Dict observations and HER"),
        ("Pendulum-v1", "MlpPolicy", ")"),
    ],
)
def test_zoo_env_without_entry_uses_default_entry_and_says_so(tmp_path, env_id, policy, note):
    from zoo_plugin import default_hyperparams_file

    with open(default_hyperparams_file()) as file:
        assert env_id not in yaml.safe_load(file)
    # gymnasium-robotics prints a notice about the Adroit hand when imported (as --gym-packages does for Fetch)
    packages = ["--gym-packages", "gymnasium_robotics"] if importlib.util.find_spec("gymnasium_robotics") else []
    result = subprocess.run(
        [
            *(sys.executable, "-m", "rl_zoo3.train", "--algo", "qtopt", "--env", env_id, "-n", "120", "--progress"),
            *("--eval-freq", "-1", "-f", str(tmp_path), "--verbose", "0", "-params", "learning_starts:60", "batch_size:32"),
            *packages,
        ],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "OMP_NUM_THREADS": "1", INTERVAL_ENV: "0.5"},
    )
    output = result.stdout + result.stderr
    assert result.returncode == 0, output
    assert (
        f"sb3-qtopt: qtopt.yml has no entry for {env_id}: rl-zoo3 uses its generic, untuned `default` entry (120 steps{note}"
        in output
    )
    assert "training: 100% 120/120 steps in" in output  # --progress writes lines into a log
    assert not [word for word in (*PYBULLET_NOISE, "AdroitHand") if word in output], output
    run = tmp_path / "qtopt" / f"{env_id}_1"
    assert (run / f"{env_id}.zip").is_file()
    with open(run / env_id / "config.yml") as file:
        assert dict(yaml.load(file, Loader=yaml.UnsafeLoader))["policy"] == policy
