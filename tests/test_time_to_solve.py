"""benchmarks/time_to_solve.py (time to three consecutive evaluations >= 0.95 / 0.8) and benchmarks/profile_roles.py."""

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"
REQUIRED = {
    "config": str,
    "env_id": str,
    "seed": int,
    "budget": int,
    "cores": int,
    "machine": str,
    "threads": int,
    "side_by_side": bool,
    "command": str,
    "evaluations": list,
}
LEVEL_KEYS = ["wall_s_to_095", "env_steps_to_095", "wall_s_to_08", "env_steps_to_08"]


@pytest.fixture
def benchmarks(monkeypatch):
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    import profile_roles
    import time_to_solve

    return time_to_solve, profile_roles


def rows(*rates):
    return [dict(env_steps=1000 * i, wall_s=10.0 * i, success_rate=rate) for i, rate in enumerate(rates)]


def test_first_of_three_consecutive_evaluations(benchmarks):
    time_to_solve, _ = benchmarks
    # 0.8 held from 2000 on (0.82, 0.9, 0.96); 0.95 twice at 4000-5000, broken, then three times from 7000 on.
    summary = time_to_solve.solve_summary(rows(0.1, 0.5, 0.82, 0.9, 0.96, 0.96, 0.7, 0.95, 0.98, 1.0))
    assert summary["env_steps_to_08"] == 2000 and summary["wall_s_to_08"] == 20.0
    assert summary["env_steps_confirmed_08"] == 4000
    assert summary["env_steps_to_095"] == 7000 and summary["wall_s_to_095"] == 70.0
    assert summary["env_steps_confirmed_095"] == 9000
    assert summary["env_steps_to_08"] <= summary["env_steps_to_095"]
    # Two in a row are not three; never reached is None.
    summary = time_to_solve.solve_summary(rows(0.9, 0.96, 0.96, 0.5, 0.85))
    assert summary["env_steps_to_08"] == 0 and summary["env_steps_to_095"] is None
    assert summary["wall_s_to_095"] is None and summary["wall_s_confirmed_095"] is None
    assert all(value is None for value in time_to_solve.solve_summary(rows(0.0, 0.5, 0.9)).values())
    # A mean of test episodes a hair below 0.95 in floating point counts as 0.95.
    assert time_to_solve.first_of_consecutive(rows(*[sum([0.05] * 19)] * 3), 0.95) is not None


def test_runs_are_interleaved(benchmarks):
    time_to_solve, _ = benchmarks
    assert time_to_solve.run_order(["a", "b"], [0, 1, 2]) == [("a", 0), ("b", 0), ("a", 1), ("b", 1), ("a", 2), ("b", 2)]


def test_smoke_run_appends_one_record(tmp_path):
    out, log = tmp_path / "tts.jsonl", tmp_path / "tts.log"
    out.write_text('{"config": "an earlier run"}\n')
    command = [sys.executable, str(BENCHMARKS / "time_to_solve.py"), "--smoke", "--configs", "test_tiny_reach"]
    command += ["--budget", "200", "--eval-episodes", "1", "--out", str(out), "--log", str(log)]
    started = time.time()
    subprocess.run(command, check=True, timeout=300, cwd=tmp_path)
    elapsed = time.time() - started
    lines = out.read_text().splitlines()
    assert len(lines) == 2 and json.loads(lines[0]) == {"config": "an earlier run"}
    record = json.loads(lines[1])
    for key, kind in REQUIRED.items():
        assert isinstance(record[key], kind), key
    assert record["config"] == "test_tiny_reach" and record["env_id"] == "PandaReach-v3" and record["seed"] == 0
    assert record["budget"] == 200 and record["threads"] == 1 and record["side_by_side"] is False
    assert "--smoke" in record["command"]
    # Evaluations at 0, 100 and 200 env steps, their clock from the launch: start-up included, within the run's time.
    evaluations = record["evaluations"]
    assert [row["env_steps"] for row in evaluations] == [0, 100, 200]
    walls = [row["wall_s"] for row in evaluations]
    assert 0 < record["imports_s"] < walls[0] and walls == sorted(walls) and walls[-1] <= record["wall_s_total"] <= elapsed
    # The levels follow from the evaluations: None where three in a row never reached them.
    summary = {key: record[key] for key in LEVEL_KEYS}
    rates = [row["success_rate"] for row in evaluations]
    for level, threshold in (("095", 0.95), ("08", 0.8)):
        reached = all(rate >= threshold for rate in rates)
        assert (record[f"env_steps_to_{level}"] == 0) if reached else (record[f"env_steps_to_{level}"] is None), summary
        assert (record[f"wall_s_to_{level}"] is None) == (record[f"env_steps_to_{level}"] is None)
    if record["env_steps_to_095"] is not None:
        assert record["env_steps_to_08"] is not None and record["env_steps_to_08"] <= record["env_steps_to_095"]
    assert "[test_tiny_reach seed 0] 200 env steps" in log.read_text()


def test_profile_roles_add_up_to_the_window(benchmarks):
    _, profile_roles = benchmarks
    started = time.perf_counter()
    result = profile_roles.profile("test_tiny_reach", steps=60, learning_starts=100)
    elapsed = time.perf_counter() - started
    roles = result["roles"]
    assert list(roles) == profile_roles.ROLES
    # Every step of the window acts, steps the env and trains once (train_freq 1, one gradient step).
    assert result["env_steps"] == 60 and result["gradient_steps"] == 60
    for role in ("simulation", "acting_cem", "buffer_sampling", "target_cem", "gradient_step"):
        assert roles[role]["calls"] == 60 and roles[role]["seconds"] > 0, role
    # The timed roles are exclusive (none counted twice), so they fit in the window with the rest >= 0.
    assert roles["python_overhead"]["seconds"] >= 0
    assert sum(row["seconds"] for row in roles.values()) == pytest.approx(result["window_wall_s"], abs=0.01)
    assert sum(row["share"] for row in roles.values()) == pytest.approx(1.0, abs=0.002)
    assert 0 < result["window_wall_s"] < elapsed
    table = profile_roles.table(result)
    assert all(role in table for role in roles)


def test_tqc_baselines_get_the_recipes_expert_data(monkeypatch):
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    import configs

    for baseline, recipe in (
        ("pickplace_tqc_her_pd", "pickplace_recipe"),
        ("push_tqc_her_pd", "push_recipe"),
    ):
        tqc, shipped = configs.EXPERIMENTS[baseline], configs.EXPERIMENTS[recipe]
        assert (tqc.algo, tqc.buffer, tqc.env_id, tqc.budget) == ("tqc", "her", shipped.env_id, shipped.budget)
        assert (tqc.offline_steps, tqc.offline_mode) == (shipped.offline_steps, shipped.offline_mode) == (30_000, "paper")
