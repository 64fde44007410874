"""Every script of examples/ runs to the end with a small budget and does what it says."""

import os
import re
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

from sb3_qtopt import QTOpt
from sb3_qtopt.common.envs import ensure_panda_gym_registered

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def run_example(name: str, *args: str) -> str:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    result = subprocess.run(
        [sys.executable, str(EXAMPLES / name), *args], capture_output=True, text=True, timeout=300, env=env
    )
    assert result.returncode == 0, f"{name} failed:\n{result.stdout[-3000:]}\n{result.stderr[-5000:]}"
    return result.stdout


def printed_number(label: str, output: str) -> float:
    match = re.search(rf"{label}: (-?[0-9.]+)", output)
    assert match, f"no '{label}: ...' line in:\n{output}"
    return float(match.group(1))


def test_every_example_has_a_test():
    tested = {"train_reach.py", "expert_data_push.py", "own_expert_pendulum.py"}
    assert {path.name for path in EXAMPLES.glob("*.py")} == tested


def test_train_reach(tmp_path):
    output = run_example("train_reach.py", "--steps", "300", "--episodes", "2", "--out", str(tmp_path))
    assert 0.0 <= printed_number("success rate", output) <= 1.0
    ensure_panda_gym_registered("PandaReach-v3")
    model = QTOpt.load(tmp_path / "qtopt_reach.zip", env=gym.make("PandaReach-v3"))
    assert model.num_timesteps == 300


def test_expert_data_push(tmp_path):
    args = ["--offline-steps", "500", "--online-steps", "100", "--pretrain-steps", "10", "--episodes", "2"]
    output = run_example("expert_data_push.py", *args, "--net-arch", "32", "32", "--out", str(tmp_path))
    # every expert and online transition reached the buffer, and the expert data were saved for the next run
    assert re.search(r"\(600 transitions in the buffer\)", output), output
    with np.load(tmp_path / "PandaPush-v3_pd_500.npz", allow_pickle=False) as data:
        assert len(data.files) > 0
    assert 0.0 <= printed_number("success rate", output) <= 1.0
    assert (tmp_path / "qtopt_push.zip").is_file()


def test_own_expert_pendulum():
    output = run_example("own_expert_pendulum.py", "--offline-steps", "1000", "--online-steps", "200", "--episodes", "2")
    # Pendulum's episode reward lies in [-16.3 * 200, 0]
    assert -3300.0 <= printed_number("mean episode reward", output) <= 0.0
