"""Training throughput of QTOpt against sb3-contrib TQC on the same task, network and buffer.

Both run PandaReach-v3 with HerReplayBuffer, a 256x256 network, batch 256 and one gradient step per
environment step; the timed window starts after ``learning_starts`` so that only training steps count.
Also times ``QTOpt.predict()`` (CEM) for a single observation. With ``--configs``, times benchmark
configurations instead (``benchmarks/configs.py``: their env, buffer and model settings, without the offline data),
so that two recipes can be compared on the same machine.

Examples::

    OMP_NUM_THREADS=1 python benchmarks/throughput.py --steps 2000
    OMP_NUM_THREADS=1 python benchmarks/throughput.py --configs pickplace_v8_acting_cem pickplace_v13_target_cem
"""

import argparse
import csv
import json
import platform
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


def config_steps_per_second(name: str, steps: int, learning_starts: int) -> float:
    """Training env steps per second of a benchmark configuration, as ``benchmarks/run.py`` builds it."""
    from configs import EXPERIMENTS, build

    model, _ = build(EXPERIMENTS[name], seed=0)  # the offline-data callbacks are left out: only online steps count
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
    parser.add_argument(
        "--qtopt-policy-kwargs",
        type=json.loads,
        default=None,
        help="extra QTOpt policy_kwargs as JSON, e.g. '{\"batched_heads\": true}'",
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

    rows = []
    qtopt_sps = training_steps_per_second(QTOpt, args.env, args.steps, args.learning_starts, args.qtopt_policy_kwargs)
    tqc_sps = training_steps_per_second(TQC, args.env, args.steps, args.learning_starts)
    rows.append({"metric": "QTOpt env-steps/s (training)", "value": round(qtopt_sps, 2)})
    rows.append({"metric": "TQC env-steps/s (training)", "value": round(tqc_sps, 2)})
    rows.append({"metric": "ratio QTOpt/TQC", "value": round(qtopt_sps / tqc_sps, 3)})
    rows.append({"metric": "QTOpt predict() latency, 1 obs (ms)", "value": round(predict_latency_ms(args.env), 3)})

    width = max(len(row["metric"]) for row in rows)
    print(f"{args.env}, 256x256, batch 256, 1 gradient step/env step, {args.threads} thread(s), {args.steps} steps")
    for row in rows:
        print(f"{row['metric']:<{width}}  {row['value']:>10}")

    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "env": args.env,
        "steps": args.steps,
        "threads": args.threads,
        "qtopt_policy_kwargs": args.qtopt_policy_kwargs,
        "torch": th.__version__,
        "machine": platform.processor() or platform.machine(),
        "numpy": np.__version__,
    }
    args.out.with_suffix(".json").write_text(json.dumps({"meta": meta, "results": rows}, indent=2))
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
        row.update(steps=args.steps, threads=args.threads, machine=platform.processor() or platform.machine())
        print(row)
        with args.out.with_suffix(".jsonl").open("a") as handle:
            handle.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
