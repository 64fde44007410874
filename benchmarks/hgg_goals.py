"""Where do HGG's intermediate goals lie at the end of a run? Heights of the last goals against the real ones.

Reads the replay buffers of the runner's checkpoints (``benchmarks/checkpoints/<config>/<seed>/buffer.pkl``,
the latest evaluation of each run) and prints a markdown table: the share of the last HGG update's goals
that lie in the air (above the resting height of the object by more than the success distance) next to
the share of real PandaPickAndPlace goals in the air.

Usage::

    python benchmarks/hgg_goals.py --out benchmarks/results/hgg_goals.md
"""

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import panda_gym  # noqa: F401  (registers the Panda environments)
from run import CHECKPOINTS
from stable_baselines3.common.save_util import load_from_pkl

ENV_ID = "PandaPickAndPlace-v3"


def real_goal_heights(n_resets: int = 2000) -> tuple[np.ndarray, float, float]:
    """
    :param n_resets: Number of seeded resets to draw real goals from.
    :return: Real goal heights, resting height of the object, success distance of the task.
    """
    env = gym.make(ENV_ID)
    heights = np.array([env.reset(seed=seed)[0]["desired_goal"][2] for seed in range(n_resets)])
    resting = float(env.reset(seed=0)[0]["achieved_goal"][2])
    threshold = float(env.unwrapped.task.distance_threshold)
    env.close()
    return heights, resting, threshold


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", nargs="+", default=["pickplace_full_hgg_v0_unscaled_value", "fig7_hgg_dynamic"])
    parser.add_argument("--out", type=Path, default=None, help="also write the table to this markdown file")
    args = parser.parse_args()

    heights, resting, threshold = real_goal_heights()
    in_air = resting + threshold
    lines = [
        f"HGG goals in the air (z > {in_air:.3f} m: resting height {resting:.3f} + success distance {threshold:.2f})",
        "",
        "| configuration | seed | env steps | HGG updates | last goals in the air | mean goal z (m) |",
        "| --- | --- | --- | --- | --- | --- |",
        f"| real goals of {ENV_ID} | - | - | - | {(heights > in_air).mean():.2f} | {heights.mean():.3f} |",
    ]
    for config in args.configs:
        for run_dir in sorted((CHECKPOINTS / config).glob("*")):
            buffer_path = run_dir / "buffer.pkl"
            if not buffer_path.exists():
                continue
            state = json.loads((run_dir / "state.json").read_text())
            buffer = load_from_pkl(buffer_path)
            goals = buffer.last_hgg_goals
            if goals is None:
                continue
            steps = state["online_steps"] + state["offline_steps"]
            lines.append(
                f"| {config} | {run_dir.name} | {steps} | {buffer.n_hgg_updates} | "
                f"{(goals[:, 2] > in_air).mean():.2f} | {goals[:, 2].mean():.3f} |"
            )
    table = "\n".join(lines)
    print(table)
    if args.out is not None:
        args.out.write_text(table + "\n")


if __name__ == "__main__":
    main()
