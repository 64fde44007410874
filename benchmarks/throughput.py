"""Training throughput of QTOpt against sb3-contrib TQC on the same task, network and buffer.

Both run PandaReach-v3 with HerReplayBuffer, a 256x256 network, batch 256 and one gradient step per
environment step; the timed window starts after ``learning_starts`` so that only training steps count.
Also times ``QTOpt.predict()`` (CEM) for a single observation. With ``--configs``, times benchmark
configurations instead (``benchmarks/configs.py``: their env, buffer and model settings, without the offline data),
so that two recipes can be compared on the same machine.

Each of ``--rounds`` interleaved rounds times every QTOpt variant (``--variants``), then TQC; the ratios are taken
within a round, and the medians over the rounds are reported. ``--recipe`` times a benchmark configuration as the
QTOpt side (its env, buffer and settings, without the offline data) against TQC on its env.

Examples::

    OMP_NUM_THREADS=1 python benchmarks/throughput.py --steps 1000
    OMP_NUM_THREADS=1 python benchmarks/throughput.py --steps 1000 --variants '{"f32": {}, "bf16": {"update_bfloat16": true}}'
    OMP_NUM_THREADS=1 python benchmarks/throughput.py --steps 1000 --recipe pickplace_recipe
    OMP_NUM_THREADS=1 python benchmarks/throughput.py --configs pickplace_v8_acting_cem pickplace_v13_target_cem
"""

import argparse
import csv
import json
import os
import statistics
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import panda_gym  # noqa: F401
import torch as th
from sb3_contrib import TQC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.her import HerReplayBuffer
from time_to_solve import cpu_model

from sb3_qtopt import QTOpt

RESULTS = Path(__file__).parent / "results"


class StepTimer(BaseCallback):
    """Records the wall time at which the model passes ``start_step`` and at the end."""

    def __init__(self, start_step: int) -> None:
        super().__init__()
        self.start_step = start_step
        self.start_time: float | None = None

    def _on_step(self) -> bool:
        if self.start_time is None and self.num_timesteps >= self.start_step:
            self.start_time = time.perf_counter()
        return True


def timed_learn(model: BaseAlgorithm, steps: int, learning_starts: int) -> float:
    """Train ``learning_starts + steps`` env steps; return the env steps per second after ``learning_starts``."""
    timer = StepTimer(learning_starts + 1)
    model.learn(learning_starts + steps, callback=timer)
    return (steps - 1) / (time.perf_counter() - timer.start_time)


def training_steps_per_second(
    algo: type, env_id: str, steps: int, learning_starts: int, policy_kwargs: dict | None = None, **kwargs
) -> float:
    env = gym.make(env_id)
    model = algo(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        batch_size=256,
        learning_starts=learning_starts,
        train_freq=1,
        gradient_steps=1,
        policy_kwargs=dict(net_arch=[256, 256], **(policy_kwargs or {})),
        seed=0,
        **kwargs,
    )
    sps = timed_learn(model, steps, learning_starts)
    env.close()
    return sps


def config_steps_per_second(name: str, steps: int, learning_starts: int, policy_kwargs: dict | None = None) -> float:
    """Training env steps per second of a benchmark configuration, as ``benchmarks/run.py`` builds it."""
    from configs import EXPERIMENTS, build, with_levers

    experiment = EXPERIMENTS[name]
    if policy_kwargs:
        experiment = with_levers(experiment, experiment.description, dict(policy_kwargs=policy_kwargs))
    model, _ = build(experiment, seed=0)  # the offline-data callbacks are left out: only online steps count
    model.learning_starts = learning_starts
    sps = timed_learn(model, steps, learning_starts)
    model.env.close()
    return sps


def predict_latency_ms(env_id: str, repeats: int = 500) -> float:
    env = gym.make(env_id)
    model = QTOpt("MultiInputPolicy", env, policy_kwargs=dict(net_arch=[256, 256]))
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        model.predict(obs, deterministic=True)
    start = time.perf_counter()
    for _ in range(repeats):
        model.predict(obs, deterministic=True)
    return (time.perf_counter() - start) / repeats * 1000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="PandaReach-v3")
    parser.add_argument("--steps", type=int, default=2000, help="timed training steps per algorithm")
    parser.add_argument("--learning-starts", type=int, default=500)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds (each: every QTOpt variant, then TQC)")
    parser.add_argument(
        "--qtopt-policy-kwargs",
        type=json.loads,
        default=None,
        help="extra QTOpt policy_kwargs as JSON, e.g. '{\"batched_heads\": true}'",
    )
    parser.add_argument(
        "--variants",
        type=json.loads,
        default=None,
        help="QTOpt variants timed in each round, JSON name -> policy_kwargs, e.g. "
        '\'{"f32": {}, "bf16": {"update_bfloat16": true}}\'',
    )
    parser.add_argument(
        "--recipe",
        help="time this benchmark configuration (e.g. pickplace_recipe) as the QTOpt side instead of the plain QTOpt, "
        "against TQC on its env",
    )
    parser.add_argument("--configs", nargs="+", help="time these benchmark configurations instead of QTOpt vs TQC")
    parser.add_argument(
        "--out", type=Path, default=None, help="results file stem (default results/throughput, results/throughput_configs)"
    )
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    args.out = args.out or RESULTS / ("throughput_configs" if args.configs else "throughput")
    if args.configs:
        time_configs(args)
        return
    if args.recipe:
        from configs import EXPERIMENTS

        args.env = EXPERIMENTS[args.recipe].env_id
    variants = args.variants or {"qtopt": args.qtopt_policy_kwargs or {}}

    rounds = []
    for round_index in range(args.rounds):
        sps = {}
        for name, policy_kwargs in variants.items():
            if args.recipe:
                sps[name] = config_steps_per_second(args.recipe, args.steps, args.learning_starts, policy_kwargs)
            else:
                sps[name] = training_steps_per_second(QTOpt, args.env, args.steps, args.learning_starts, policy_kwargs)
        sps["tqc"] = training_steps_per_second(TQC, args.env, args.steps, args.learning_starts)
        row = {f"{name}_env_steps_per_s": round(value, 2) for name, value in sps.items()}
        row.update({f"ratio_{name}_tqc": round(sps[name] / sps["tqc"], 3) for name in variants})
        row.update(round=round_index, load=list(os.getloadavg()))
        print(row, flush=True)
        rounds.append(row)

    rows = []
    for key in rounds[0]:
        if key.endswith("_per_s") or key.startswith("ratio_"):
            rows.append({"metric": f"{key} (median of {args.rounds})", "value": statistics.median(r[key] for r in rounds)})
    rows.append({"metric": "QTOpt predict() latency, 1 obs (ms)", "value": round(predict_latency_ms(args.env), 3)})

    width = max(len(row["metric"]) for row in rows)
    qtopt_side = args.recipe or "QTOpt 256x256"
    print(f"{args.env}, {qtopt_side} vs TQC 256x256, batch 256, 1 gradient step/env step, {args.threads} thread(s)")
    for row in rows:
        print(f"{row['metric']:<{width}}  {row['value']:>10}")

    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "env": args.env,
        "recipe": args.recipe,
        "steps": args.steps,
        "rounds": args.rounds,
        "threads": args.threads,
        "variants": variants,
        "torch": th.__version__,
        "machine": cpu_model(),
        "cores": os.cpu_count(),
        "numpy": np.__version__,
        "command": " ".join(["python", *sys.argv]),
    }
    args.out.with_suffix(".json").write_text(json.dumps({"meta": meta, "rounds": rounds, "results": rows}, indent=2))
    with args.out.with_suffix(".csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=["metric", "value"])
        writer.writeheader()
        writer.writerows(rows)


def time_configs(args: argparse.Namespace) -> None:
    """Print and append (``--out``, JSON lines) the training throughput of each named configuration."""
    args.out.parent.mkdir(parents=True, exist_ok=True)
    for name in args.configs:
        sps = config_steps_per_second(name, args.steps, args.learning_starts)
        row = {"config": name, "env_steps_per_s": round(sps, 2), "ms_per_env_step": round(1000 / sps, 1)}
        row.update(steps=args.steps, threads=args.threads, machine=cpu_model())
        print(row)
        with args.out.with_suffix(".jsonl").open("a") as handle:
            handle.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
