"""Issue 12's device checks in one short run: GPU against CPU learner, and 1/2/4/8 collectors.

Part ``learner``: the headline QTOpt settings (``benchmarks/configs.py``: 256x256 critics, 2 heads, batch 256, target
CEM 16x1) on a buffer of random PickAndPlace transitions; milliseconds per synchronous ``train(1)`` (sample, targets,
gradient step), per target batch and per gradient step, on the CPU (one thread) and on CUDA when there is one; the
same at batch 1024. Part ``scaling``: ``distributed.learn`` with 1, 2, 4 and 8 collectors (and as many updaters, at
most 4), learner on CUDA when there is one; env steps/s, the update-to-data ratio and each role's busy rate. Meant for
a lent device machine (``docs/guide/distributed.md``); on a laptop it runs too, slowly.

Example::

    OMP_NUM_THREADS=1 python benchmarks/diagnostics/device_check.py --out benchmarks/results/device_check.json
"""

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import torch as th

# benchmarks/: distributed.py, imported by name as when the script is run from there.
BENCHMARKS = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(BENCHMARKS))
import distributed as throughput  # noqa: E402  (benchmarks/distributed.py)

RESULTS = BENCHMARKS / "results"
FILL_STEPS = 2_000


def learner_costs(env_id: str, device: str, batch_size: int, n: int) -> dict[str, float]:
    """Milliseconds per learner unit of work on ``device``, the buffer filled with random transitions."""
    # learning_starts = FILL_STEPS: random actions and no training while the buffer fills.
    model = throughput.make_model(env_id, FILL_STEPS, FILL_STEPS + 100, 0, device=device, batch_size=batch_size)
    model.learn(FILL_STEPS)
    batch = model.replay_buffer.sample(batch_size)
    target = model.td_target(batch)

    def timed(fn: Any) -> float:
        if not device.startswith("cuda"):
            return throughput.per_call_ms(fn, n)
        # CUDA kernels run asynchronously: each call counts until its kernels have finished.
        return throughput.per_call_ms(lambda: (fn(), th.cuda.synchronize()), n)

    return {
        "sync_train_step_ms": timed(lambda: model.train(1, batch_size)),
        "target_batch_ms": timed(lambda: model.td_target(batch)),
        "gradient_step_ms": timed(lambda: model.gradient_step(batch, target)),
        "sample_batch_ms": timed(lambda: model.replay_buffer.sample(batch_size)),
    }


def scaling(args: argparse.Namespace, device: str) -> list[dict[str, Any]]:
    runs = []
    for n_collectors in args.collectors:
        n_updaters = min(n_collectors, 4)
        num_cpus = max(os.cpu_count() or 1, n_collectors + n_updaters)
        run = throughput.asynchronous(args, True, n_collectors, n_updaters, num_cpus=num_cpus, device=device)
        runs.append(run)
        print(json.dumps({k: v for k, v in run.items() if not isinstance(v, dict)}), flush=True)
    return runs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="PandaPickAndPlace-v3")
    parser.add_argument("--parts", nargs="*", default=["learner", "scaling"], choices=["learner", "scaling"])
    parser.add_argument("--repeats", type=int, default=100, help="timed calls per learner unit")
    parser.add_argument("--collectors", nargs="*", type=int, default=[1, 2, 4, 8])
    parser.add_argument("--steps", type=int, default=2000, help="env steps per scaling run")
    parser.add_argument("--learning-starts", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=RESULTS / "device_check.json")
    args = parser.parse_args()
    th.set_num_threads(1)
    devices = ["cpu"] + (["cuda"] if th.cuda.is_available() else [])
    result: dict[str, Any] = {
        "arguments": {key: str(value) if isinstance(value, Path) else value for key, value in vars(args).items()},
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs",
        "gpu": th.cuda.get_device_name(0) if th.cuda.is_available() else None,
        "torch": th.__version__,
    }
    started = time.perf_counter()
    if "learner" in args.parts:
        result["learner_ms"] = {
            f"{device}_batch{batch}": learner_costs(args.env, device, batch, args.repeats)
            for device in devices
            for batch in (256, 1024)
        }
        print(json.dumps(result["learner_ms"], indent=2), flush=True)
    if "scaling" in args.parts:
        result["scaling"] = scaling(args, devices[-1])
    result["wall_s"] = time.perf_counter() - started
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
