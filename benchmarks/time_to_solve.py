"""Time to solve: wall-clock seconds and env steps until three consecutive evaluations reach 0.95 (and 0.8).

Each (configuration, seed) trains in a fresh child process, built and evaluated as ``benchmarks/run.py`` does
(``configs.build``, the paper's test episodes every ``eval_freq`` steps, an evaluation at step 0, env steps
counting the offline steps), without its checkpoints. Its clock starts when the parent launches the child, so
interpreter start-up, imports, the offline data and pre-training count. A run stops once three consecutive
evaluations are >= 0.95 (``--to-budget``: it goes on to the budget). A level counts as reached at the *first* of the
three evaluations; the ``*_confirmed_*`` fields give the third, when the run can know it.

The order is interleaved (config A seed 0, config B seed 0, A seed 1, ...). By default each run has the whole machine
in turn; with ``--side-by-side`` the configurations of one seed run at the same time, each on an equal share of the
cores (pinned when the cores divide evenly). Torch uses ``--threads`` threads per run (default 1, as
``benchmarks/run.py`` trains; a distributed configuration's actors use the other cores). One JSON object per run is
appended to ``--out``; progress lines go to the terminal and to ``--log``.

Examples::

    python benchmarks/time_to_solve.py --smoke
    python benchmarks/time_to_solve.py --configs pickplace_recipe pickplace_tqc_her_pd --seeds 0 1 2
"""

import argparse
import contextlib
import dataclasses
import fcntl
import json
import os
import platform
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).parent / "results"
DEFAULT_CONFIGS = ["pickplace_recipe", "pickplace_tqc_her_pd"]
SMOKE_CONFIGS = ["test_tiny_reach", "test_tiny_reach_tqc"]
LEVELS = {"095": 0.95, "08": 0.8}
CONSECUTIVE = 3
# Success rates are means over test episodes: a rate printed as 0.95 may be a hair below it in floating point.
TOLERANCE = 1e-9


def first_of_consecutive(
    rows: list[dict[str, Any]], threshold: float, count: int = CONSECUTIVE
) -> tuple[dict[str, Any], dict[str, Any]] | None:
    """
    :param rows: Evaluations in order, each with ``success_rate``.
    :param threshold: Success rate to reach.
    :param count: Consecutive evaluations that must reach it.
    :return: The first and the last evaluation of the first ``count`` consecutive ones ``>= threshold``, or ``None``.
    """
    streak = 0
    for index, row in enumerate(rows):
        streak = streak + 1 if row["success_rate"] >= threshold - TOLERANCE else 0
        if streak == count:
            return rows[index - count + 1], row
    return None


def solve_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """
    :param rows: Evaluations in order, each with ``success_rate``, ``env_steps`` and ``wall_s``.
    :return: ``wall_s_to_<level>``, ``env_steps_to_<level>`` (first of the three) and ``*_confirmed_<level>`` (the
        third) for the levels 0.95 (``095``) and 0.8 (``08``); ``None`` where never reached.
    """
    summary: dict[str, Any] = {}
    for name, threshold in LEVELS.items():
        found = first_of_consecutive(rows, threshold)
        first, confirmed = found if found is not None else ({}, {})
        summary[f"wall_s_to_{name}"] = first.get("wall_s")
        summary[f"env_steps_to_{name}"] = first.get("env_steps")
        summary[f"wall_s_confirmed_{name}"] = confirmed.get("wall_s")
        summary[f"env_steps_confirmed_{name}"] = confirmed.get("env_steps")
    return summary


def run_order(configs: list[str], seeds: list[int]) -> list[tuple[str, int]]:
    """
    :param configs: Configuration names.
    :param seeds: Seeds.
    :return: The runs, interleaved: every configuration with the first seed, then with the next one, ...
    """
    return [(config, seed) for seed in seeds for config in configs]


def cpu_model() -> str:
    """:return: The CPU model named in ``/proc/cpuinfo`` (else what ``platform`` says)."""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def available_cores() -> list[int]:
    """:return: The CPU cores this process may run on."""
    return sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else list(range(os.cpu_count() or 1))


def git_commit() -> str | None:
    """:return: The checkout's commit, with ``-dirty`` when files differ from it (``None`` outside git)."""
    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True)
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], cwd=root, capture_output=True, text=True
        )
    except (OSError, subprocess.CalledProcessError):
        return None
    return commit.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")


def append_line(path: Path, text: str) -> None:
    """
    Append one line under an exclusive lock, so that runs side by side never interleave their lines.

    :param path: The file.
    :param text: The line, without its newline.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as file:
        fcntl.flock(file, fcntl.LOCK_EX)
        file.write(text + "\n")
        file.flush()


def progress(spec: dict[str, Any], message: str) -> None:
    """
    :param spec: The run (its ``log``).
    :param message: A progress line, printed and appended to the log file.
    """
    line = f"{time.strftime('%H:%M:%S')} {message}"
    print(line, flush=True)
    append_line(Path(spec["log"]), line)


def run_one(spec: dict[str, Any]) -> dict[str, Any]:
    """
    Train one configuration with one seed in this process, evaluating as ``benchmarks/run.py`` does.

    :param spec: The run: ``config``, ``seed``, ``started_at`` (``time.time()`` when the process was launched),
        ``threads``, ``cpus`` and the settings of :func:`run_specs`.
    :return: The run's record (also appended to ``spec["out"]``).
    """
    if spec["cpus"]:
        os.sched_setaffinity(0, spec["cpus"])
    started_at = spec["started_at"]

    def wall() -> float:
        return round(time.time() - started_at, 1)

    import panda_gym  # noqa: F401
    import torch as th
    from configs import EXPERIMENTS, TEST_EXPERIMENTS, build, eval_seed
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList

    from sb3_qtopt.common.evaluation import success_rate

    th.set_num_threads(spec["threads"])
    name, seed = spec["config"], spec["seed"]
    experiment = {**EXPERIMENTS, **TEST_EXPERIMENTS}[name]
    changes = {key: spec[key] for key in ("budget", "eval_freq") if spec.get(key) is not None}
    experiment = dataclasses.replace(experiment, **changes)
    tag = f"[{name} seed {seed}]"
    imports_s = wall()
    progress(spec, f"{tag} starts ({spec['threads']} thread(s), cpus {spec['cpus'] or 'any'}, budget {experiment.budget})")
    model, callbacks = build(experiment, seed)
    rows: list[dict[str, Any]] = []
    marks: dict[str, float] = {"imports_s": imports_s}

    def evaluate(online_steps: int) -> bool:
        """Evaluate; return whether the run may stop (0.95 held three times, and stopping asked for)."""
        start = time.time()
        success = success_rate(model, experiment.env_id, spec["eval_episodes"], eval_seed(seed))
        row = dict(
            env_steps=online_steps + experiment.offline_steps,
            online_steps=online_steps,
            wall_s=wall(),
            success_rate=success,
            eval_s=round(time.time() - start, 1),
        )
        rows.append(row)
        summary = solve_summary(rows)
        reached = [
            f">= {LEVELS[level]} since {summary[f'env_steps_to_{level}']}"
            for level in LEVELS
            if summary[f"env_steps_to_{level}"] is not None
        ]
        progress(
            spec,
            f"{tag} {row['env_steps']} env steps, {row['wall_s']} s: success {success:.2f}"
            + (f" ({', '.join(reached)})" if reached else ""),
        )
        return summary["env_steps_confirmed_095"] is not None and not spec["to_budget"]

    class TimeToSolve(BaseCallback):
        # After the PD data and pre-training callbacks (they come first in the list): its first evaluation is step 0.
        def _on_training_start(self) -> None:
            marks["online_start_s"] = wall()
            if experiment.offline_steps:
                progress(spec, f"{tag} offline data and pre-training done at {marks['online_start_s']} s")
            self.solved = evaluate(0)

        def _on_step(self) -> bool:
            if self.solved:
                return False
            if self.num_timesteps % experiment.eval_freq == 0:
                self.solved = evaluate(self.num_timesteps)
            return not self.solved

    callback = CallbackList([*callbacks, TimeToSolve()])
    online_budget = experiment.budget - experiment.offline_steps
    if experiment.distributed is None:
        model.learn(online_budget, callback=callback)
    else:
        from sb3_qtopt import distributed

        distributed.learn(model, online_budget, callback=callback, **experiment.distributed)
    record = {
        "config": name,
        "env_id": experiment.env_id,
        "seed": seed,
        "algo": experiment.algo,
        **solve_summary(rows),
        "wall_s_total": wall(),
        "env_steps_total": rows[-1]["env_steps"],
        "budget": experiment.budget,
        "offline_steps": experiment.offline_steps,
        "eval_freq": experiment.eval_freq,
        "eval_episodes": spec["eval_episodes"],
        "stop_when_solved": not spec["to_budget"],
        **marks,
        "side_by_side": spec["side_by_side"],
        "concurrent_runs": spec["concurrent_runs"],
        "cpu_share": spec["cpu_share"],
        "cpus": spec["cpus"],
        "threads": spec["threads"],
        "cores": spec["cores"],
        "machine": cpu_model(),
        "load_at_start": spec["load_at_start"],
        "torch": th.__version__,
        "git_commit": spec["git_commit"],
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(started_at)),
        "command": spec["command"],
        "evaluations": rows,
    }
    append_line(Path(spec["out"]), json.dumps(record))
    progress(
        spec,
        f"{tag} done in {record['wall_s_total']} s: >= 0.95 at {record['env_steps_to_095']} env steps "
        f"({record['wall_s_to_095']} s), >= 0.8 at {record['env_steps_to_08']} ({record['wall_s_to_08']} s)",
    )
    return record


def run_specs(args: argparse.Namespace, command: str) -> list[list[dict[str, Any]]]:
    """
    :param args: The parsed command line.
    :param command: The command line, recorded with every run.
    :return: The runs in rounds: each round's runs start together (one run a round unless ``--side-by-side``).
    """
    cores = available_cores()
    order = run_order(args.configs, args.seeds)
    per_round = len(args.configs) if args.side_by_side else 1
    rounds = [order[start : start + per_round] for start in range(0, len(order), per_round)]
    pinned = per_round <= len(cores) and len(cores) % per_round == 0
    share = len(cores) // per_round if pinned else 1
    threads = args.threads
    commit = git_commit()
    specs = []
    for runs in rounds:
        specs.append(
            [
                dict(
                    config=config,
                    seed=seed,
                    budget=args.budget,
                    eval_freq=args.eval_freq,
                    eval_episodes=args.eval_episodes,
                    to_budget=args.to_budget,
                    threads=threads,
                    # Pinned only side by side: a run alone may use every core.
                    cpus=cores[index * share : (index + 1) * share] if args.side_by_side and pinned else [],
                    cores=len(cores),
                    side_by_side=args.side_by_side,
                    concurrent_runs=len(runs),
                    cpu_share=round(len(cores) / len(runs), 3),
                    out=str(args.out),
                    log=str(args.log),
                    git_commit=commit,
                    command=command,
                )
                for index, (config, seed) in enumerate(runs)
            ]
        )
    return specs


def launch(spec: dict[str, Any]) -> subprocess.Popen:
    """
    :param spec: One run (see :func:`run_one`).
    :return: Its child process, whose clock starts now.
    """
    spec = {**spec, "started_at": time.time(), "load_at_start": [round(load, 2) for load in os.getloadavg()]}
    threads = str(spec["threads"])
    env = {**os.environ, "OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads}
    command = [sys.executable, __file__, "--single", json.dumps(spec), "--parent-pid", str(os.getpid())]
    return subprocess.Popen(command, env=env)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--configs", nargs="+", help=f"configurations of benchmarks/configs.py (default {DEFAULT_CONFIGS})")
    parser.add_argument("--seeds", nargs="+", type=int, help="seeds (default 0 1 2; --smoke: 0)")
    parser.add_argument("--side-by-side", action="store_true", help="run the configurations of a seed at the same time")
    parser.add_argument(
        "--threads", type=int, default=1, help="torch threads per run (default 1, as benchmarks/run.py trains)"
    )
    parser.add_argument("--to-budget", action="store_true", help="train on to the budget once solved")
    parser.add_argument("--budget", type=int, help="env steps per run, offline steps included (default: the config's)")
    parser.add_argument("--eval-freq", type=int, help="online steps between evaluations (default: the config's)")
    parser.add_argument("--eval-episodes", type=int, default=50)
    parser.add_argument("--out", type=Path, help="JSON lines file (default results/time_to_solve.jsonl)")
    parser.add_argument("--log", type=Path, help="progress log (default: --out with .log)")
    parser.add_argument(
        "--smoke", action="store_true", help="tiny PandaReach configs, seed 0, 300 steps, 3 test episodes, into *_smoke.jsonl"
    )
    parser.add_argument("--single", help=argparse.SUPPRESS)
    parser.add_argument("--parent-pid", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    sys.path.insert(0, str(Path(__file__).parent))
    if args.single:
        from run import die_with_parent

        if args.parent_pid is not None:
            die_with_parent(args.parent_pid)
        run_one(json.loads(args.single))
        return

    if args.smoke:
        args.configs = args.configs or SMOKE_CONFIGS
        args.budget, args.eval_freq = args.budget or 300, args.eval_freq or 100
        args.eval_episodes = min(args.eval_episodes, 3)
        args.seeds = args.seeds or [0]
    args.seeds = args.seeds or [0, 1, 2]
    args.configs = args.configs or DEFAULT_CONFIGS
    args.out = args.out or RESULTS / ("time_to_solve_smoke.jsonl" if args.smoke else "time_to_solve.jsonl")
    args.log = args.log or args.out.with_suffix(".log")
    from configs import EXPERIMENTS, TEST_EXPERIMENTS

    unknown = sorted(set(args.configs) - set(EXPERIMENTS) - set(TEST_EXPERIMENTS))
    if unknown:
        parser.error(f"unknown configurations {unknown}; see python benchmarks/run.py --list")
    command = shlex.join(["python", os.path.relpath(__file__), *sys.argv[1:]])
    failed = []
    for runs in run_specs(args, command):
        processes = [(launch(spec), spec) for spec in runs]
        for process, spec in processes:
            if process.wait() != 0:
                failed.append(f"{spec['config']} seed {spec['seed']} (exit code {process.returncode})")
    if failed:
        raise SystemExit(f"time_to_solve: runs failed: {', '.join(failed)}")


if __name__ == "__main__":
    main()
