"""Resumable experiment runner: named configurations x seeds, evaluated with the paper's protocol.

Every ``eval_freq`` online steps the deterministic policy plays ``--eval-episodes`` test episodes (no
updates, real goal distribution) and a row ``env_steps, online_steps, wall_s, success_rate,
offline_fraction`` is appended to ``benchmarks/results/<config>/<seed>.csv`` (``env_steps`` includes the
offline steps). A checkpoint (model + replay buffer) is written at each evaluation, so an interrupted run
continues where it stopped; finished runs (a ``<seed>.done`` file) are skipped.

Examples::

    python benchmarks/run.py --list
    python benchmarks/run.py --configs pickplace_full_her pickplace_tqc_her --seeds 0 1 2 --jobs 2
"""

import argparse
import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).parent / "results"
CHECKPOINTS = Path(os.environ.get("QTOPT_CHECKPOINTS", Path(__file__).parent / "checkpoints"))
FIELDS = ["env_steps", "online_steps", "wall_s", "success_rate", "offline_fraction"]


def run_paths(config: str, seed: int) -> tuple[Path, Path, Path]:
    folder = RESULTS / config
    return folder / f"{seed}.csv", folder / f"{seed}.done", CHECKPOINTS / config / str(seed)


def run_one(config: str, seed: int, eval_episodes: int) -> None:
    """Run (or continue) one configuration with one seed, in this process."""
    import panda_gym  # noqa: F401
    import torch as th
    from configs import EXPERIMENTS, build
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList

    from sb3_qtopt.common.evaluation import success_rate

    th.set_num_threads(1)
    experiment = EXPERIMENTS[config]
    csv_path, done_path, checkpoint = run_paths(config, seed)
    csv_path.parent.mkdir(parents=True, exist_ok=True)
    state_path = checkpoint / "state.json"
    eval_seed = 100_000 + 1_000 * seed

    model, callbacks = build(experiment, seed)
    state = {"online_steps": 0, "wall_s": 0.0, "offline_steps": experiment.offline_steps}
    if state_path.exists():
        state = json.loads(state_path.read_text())
        model = type(model).load(checkpoint / "model.zip", env=model.get_env())
        model.load_replay_buffer(checkpoint / "buffer.pkl")
        callbacks = []  # the offline data is in the restored buffer
        rows = [r for r in csv.DictReader(csv_path.open()) if int(r["online_steps"]) <= state["online_steps"]]
    else:
        rows = []
    with csv_path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=FIELDS)
        writer.writeheader()
        writer.writerows(rows)

    start = time.perf_counter() - state["wall_s"]

    def record(online_steps: int) -> None:
        wall = time.perf_counter() - start
        success = success_rate(model, experiment.env_id, eval_episodes, eval_seed)
        fraction = getattr(model.replay_buffer, "offline_fraction", None)
        row = {
            "env_steps": online_steps + state["offline_steps"],
            "online_steps": online_steps,
            "wall_s": round(wall, 1),
            "success_rate": success,
            "offline_fraction": "" if fraction is None else round(float(fraction), 4),
        }
        with csv_path.open("a", newline="") as handle:
            csv.DictWriter(handle, fieldnames=FIELDS).writerow(row)
        print(f"[{config} seed {seed}] {row}", flush=True)
        checkpoint.mkdir(parents=True, exist_ok=True)
        model.save(checkpoint / "model.zip")
        model.save_replay_buffer(checkpoint / "buffer.pkl")
        state.update(online_steps=online_steps, wall_s=time.perf_counter() - start)
        state_path.write_text(json.dumps(state))

    class PaperEvaluation(BaseCallback):
        def _on_training_start(self) -> None:
            if not rows:
                record(0)

        def _on_step(self) -> bool:
            if self.num_timesteps % experiment.eval_freq == 0:
                record(self.num_timesteps)
            return True

    online_budget = experiment.budget - experiment.offline_steps
    remaining = online_budget - state["online_steps"]
    if remaining > 0:
        model.learn(remaining, callback=CallbackList([*callbacks, PaperEvaluation()]), reset_num_timesteps=not rows)
    done_path.write_text(json.dumps({"wall_s": round(time.perf_counter() - start, 1)}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--configs", nargs="*", default=[])
    parser.add_argument("--seeds", nargs="*", type=int, default=[0, 1, 2])
    parser.add_argument("--jobs", type=int, default=1, help="runs in parallel, one thread each")
    parser.add_argument("--eval-episodes", type=int, default=50)
    parser.add_argument("--list", action="store_true", help="list the configurations")
    parser.add_argument("--single", nargs=2, metavar=("CONFIG", "SEED"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    sys.path.insert(0, str(Path(__file__).parent))

    if args.single:
        run_one(args.single[0], int(args.single[1]), args.eval_episodes)
        return
    from configs import EXPERIMENTS

    if args.list:
        for name, experiment in EXPERIMENTS.items():
            print(f"{name:<22} {experiment.env_id:<22} {experiment.budget:>7} steps  {experiment.description}")
        return
    unknown = sorted(set(args.configs) - set(EXPERIMENTS))
    if unknown:
        parser.error(f"unknown configurations {unknown}; see --list")
    pending = [(c, s) for c in args.configs for s in args.seeds if not run_paths(c, s)[1].exists()]
    running: list[subprocess.Popen] = []
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    while pending or running:
        while pending and len(running) < args.jobs:
            config, seed = pending.pop(0)
            command = [sys.executable, __file__, "--single", config, str(seed), "--eval-episodes", str(args.eval_episodes)]
            running.append(subprocess.Popen(command, env=env))
        time.sleep(2)
        finished = [p for p in running if p.poll() is not None]
        for process in finished:
            if process.returncode != 0:
                print(f"run {process.args[-4:-2]} failed with exit code {process.returncode}", file=sys.stderr)
            running.remove(process)


if __name__ == "__main__":
    main()
