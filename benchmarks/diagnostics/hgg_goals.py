"""Where do HGG's intermediate goals lie at the end of a run? Heights of the last goals against the real ones.

Reads the newest checkpoint of each run (``benchmarks/checkpoints/<config>/<seed>/step-*/``: the HGG state saved with
``model.zip``; runs from before HGGCallback kept the goals in ``buffer.pkl``) and prints a markdown table: the share
of the last HGG update's goals that lie in the air (above the resting height of the object by more than the
success distance) next to the share of real PandaPickAndPlace goals in the air.

Usage::

    python benchmarks/diagnostics/hgg_goals.py --out benchmarks/results/hgg_goals.md
"""

import argparse
import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import panda_gym  # noqa: F401  (registers the Panda environments)
from stable_baselines3.common.save_util import load_from_pkl, load_from_zip_file

# benchmarks/: run.py, imported by name as when the script is run from there.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from run import CHECKPOINTS, checkpoint_folders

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


def last_goals(run_dir: Path) -> tuple[int, int, np.ndarray] | None:
    """
    :param run_dir: Checkpoint folder of one run.
    :return: Env steps, number of HGG updates and the last HGG goals of its newest checkpoint, if any.
    """
    folders = checkpoint_folders(run_dir) or [run_dir]  # old runs kept their files in the run folder
    folder = folders[0]
    state_path = folder / "state.json"
    if not state_path.exists():
        return None
    state = json.loads(state_path.read_text())
    steps = state["online_steps"] + state["offline_steps"]
    if (folder / "model.zip").exists():
        data, _, _ = load_from_zip_file(folder / "model.zip", load_data=True)
        hgg_state = data.get("hgg_state")
        if hgg_state is not None and hgg_state.last_goals is not None:
            return steps, hgg_state.n_updates, hgg_state.last_goals
    if (folder / "buffer.pkl").exists():
        buffer = load_from_pkl(folder / "buffer.pkl")
        if getattr(buffer, "last_hgg_goals", None) is not None:
            return steps, buffer.n_hgg_updates, buffer.last_hgg_goals
    return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", nargs="+", default=["fig7_hgg_normal", "fig7_hgg_normal_callback"])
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
            found = last_goals(run_dir)
            if found is None:
                continue
            steps, n_updates, goals = found
            lines.append(
                f"| {config} | {run_dir.name} | {steps} | {n_updates} | "
                f"{(goals[:, 2] > in_air).mean():.2f} | {goals[:, 2].mean():.3f} |"
            )
    table = "\n".join(lines)
    print(table)
    if args.out is not None:
        args.out.write_text(table + "\n")


if __name__ == "__main__":
    main()
