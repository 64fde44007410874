"""Time of one learner update (``td_target`` + ``gradient_step``) and of one acting CEM, per batch, on the recipe's networks.

Builds QTOpt as the shipped PandaPickAndPlace-v3 recipe does (hyperparams/qtopt.yml: 256x256, two Q-heads, target CEM
16 samples / 4 elites / 1 iteration, normalised inputs, acting on the mean of the heads), fills a buffer with random
steps, then times updates on batches of ``--batch-size``, with the module loop over the Q-heads or, with
``--batched-heads``, the batched ensemble. With ``--compare DIR``, runs itself in turn on the sb3_qtopt package in DIR
(e.g. an older checkout: ``git archive <commit> sb3_qtopt | tar -x -C DIR``), on the installed one with the module loop
and with the batched heads, ``--repeats`` times each, and prints the medians.

Examples::

    OMP_NUM_THREADS=1 python benchmarks/ensemble_speed.py
    git archive 984409c sb3_qtopt | tar -x -C /tmp/before
    OMP_NUM_THREADS=1 python benchmarks/ensemble_speed.py --compare /tmp/before --repeats 3
    OMP_NUM_THREADS=1 python benchmarks/ensemble_speed.py --compare /tmp/before --sides module-loop bfloat16-updates
"""

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

RECIPE = dict(
    buffer_size=5000,
    batch_size=256,
    tau=0.05,
    lagged_target_interval=200,
    target_bounds=(-20.0, 0.0),
    target_cem_samples=16,
    target_cem_iterations=1,
    policy_kwargs=dict(net_arch=[256, 256], action_heads="mean", normalize_observations=True, action_penalty=0.2),
)

# The installed-package variants of --compare: flag name -> label
SIDES = {
    "module-loop": "installed, module loop",
    "batched-heads": "installed, batched heads",
    "bfloat16-updates": "installed, bfloat16 updates",
}


def measure(
    env_id: str, batch_size: int, updates: int, fill_steps: int, batched_heads: bool, bfloat16_updates: bool = False
) -> dict[str, float]:
    """Median milliseconds of ``td_target``, ``gradient_step`` and ``predict`` on the recipe's model."""
    import gymnasium as gym
    import numpy as np
    import panda_gym  # noqa: F401
    import torch as th

    import sb3_qtopt
    from sb3_qtopt import QTOpt

    th.set_num_threads(1)
    env = gym.make(env_id)
    settings = {**RECIPE, "batch_size": batch_size}
    if batched_heads:  # not passed otherwise, so that older versions without the option run too
        settings["policy_kwargs"] = {**RECIPE["policy_kwargs"], "batched_heads": True}
    if bfloat16_updates:
        settings["policy_kwargs"] = {**settings["policy_kwargs"], "update_bfloat16": True}
    model = QTOpt("MultiInputPolicy", env, learning_starts=10**9, seed=0, **settings)
    model.learn(fill_steps)  # random actions only: learning never starts
    timings: dict[str, list[float]] = {"td_target_ms": [], "gradient_step_ms": [], "update_ms": [], "predict_ms": []}
    obs, _ = env.reset(seed=0)
    for index in range(updates + 10):  # the first 10 warm up
        batch = model.replay_buffer.sample(batch_size, env=model._vec_normalize_env)
        start = time.perf_counter()
        target = model.td_target(batch)
        middle = time.perf_counter()
        model.gradient_step(batch, target)
        end = time.perf_counter()
        model.predict(obs, deterministic=True)
        acted = time.perf_counter()
        if index >= 10:
            timings["td_target_ms"].append((middle - start) * 1000)
            timings["gradient_step_ms"].append((end - middle) * 1000)
            timings["update_ms"].append((end - start) * 1000)
            timings["predict_ms"].append((acted - end) * 1000)
    env.close()
    result = {name: round(statistics.median(values), 3) for name, values in timings.items()}
    # The tenth percentile as well: on a shared machine the median takes in other jobs' time slices, the fast tail less
    result.update({f"p10_{name}": round(statistics.quantiles(values, n=10)[0], 3) for name, values in timings.items()})
    result["package"] = str(Path(sb3_qtopt.__file__).parent.parent)
    result["numpy"] = np.__version__
    return result


def compare(args: argparse.Namespace) -> None:
    """Runs in turn on ``args.compare`` and on the installed package with each of ``args.sides``; print runs and medians."""
    runs: dict[str, list[dict[str, float]]] = {"compare": [], **{SIDES[side]: [] for side in args.sides}}
    flags_of = {SIDES[side]: [f"--{side}"] if side != "module-loop" else [] for side in args.sides}
    command = [sys.executable, __file__, "--env", args.env, "--batch-size", str(args.batch_size)]
    command += ["--updates", str(args.updates), "--fill-steps", str(args.fill_steps), "--json"]
    for _ in range(args.repeats):
        for side in runs:
            env = dict(os.environ)
            if side == "compare":
                env["PYTHONPATH"] = os.pathsep.join([str(args.compare), env.get("PYTHONPATH", "")])
            load = os.getloadavg()[0]
            flags = flags_of.get(side, [])
            output = subprocess.run(command + flags, env=env, check=True, capture_output=True, text=True).stdout
            row = {**json.loads(output.strip().splitlines()[-1]), "load_1min": round(load, 2)}
            runs[side].append(row)
            print(side, row, flush=True)
    for side, rows in runs.items():
        medians = {name: statistics.median(row[name] for row in rows) for name in rows[0] if name.endswith("_ms")}
        print(f"median {side} ({rows[0]['package']}): {medians}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="PandaPickAndPlace-v3")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--updates", type=int, default=100, help="timed updates per run")
    parser.add_argument("--fill-steps", type=int, default=600, help="random env steps put in the buffer first")
    parser.add_argument("--compare", type=Path, help="a folder holding another sb3_qtopt package to alternate with")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--batched-heads", action="store_true", help="policy_kwargs batched_heads=True")
    parser.add_argument("--bfloat16-updates", action="store_true", help="policy_kwargs update_bfloat16=True")
    parser.add_argument(
        "--sides", nargs="+", choices=list(SIDES), default=list(SIDES), help="installed-package variants run by --compare"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON line (used by --compare)")
    args = parser.parse_args()
    if args.compare:
        print(f"{platform.processor() or platform.machine()}, 1 thread, batch {args.batch_size}, {args.repeats} repeats")
        compare(args)
        return
    result = measure(args.env, args.batch_size, args.updates, args.fill_steps, args.batched_heads, args.bfloat16_updates)
    print(json.dumps(result) if args.json else result)


if __name__ == "__main__":
    main()
