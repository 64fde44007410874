"""
Where a trained PickAndPlace/Push policy still fails: test episodes split by the goal's height and what the object did.

Loads a saved model (a checkpoint's ``model.zip``), runs deterministic test episodes with the runner's seeds
(``configs.eval_seed``, as benchmarks/run.py) and counts, per goal kind (on the table / in the air), the
episodes that succeeded, that never moved the object, that dropped it off the table, that lifted it but missed, and
that moved it without lifting (the final distances of the failures come with them).

    OMP_NUM_THREADS=1 python benchmarks/diagnostics/failures.py benchmarks/checkpoints/<config>/<seed>/step-<n>/model.zip \
        --env PandaPickAndPlace-v3 --seed 3 --episodes 100 --out benchmarks/results/failures_<config>_<seed>.json
"""

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

import gymnasium as gym
import numpy as np

# benchmarks/: configs.py, imported by name as when the script is run from there.
BENCHMARKS = Path(__file__).resolve().parents[1]

# panda-gym's cube has half-size 0.02: a goal or an object above this (plus a margin) is off the table.
TABLE_HEIGHT = 0.02
MARGIN = 0.01
# An object that moved less than this over the episode was never touched.
MOVED = 0.01


def classify(goal: np.ndarray, object_path: np.ndarray, success: bool) -> tuple[str, str]:
    """
    :param goal: Desired goal (object position to reach).
    :param object_path: Object positions over the episode, one row per step (first row: after reset).
    :param success: Whether the episode ended in success.
    :return: Goal kind (``table``/``air``) and outcome (``success``, ``untouched``, ``off the table``, ``lifted, missed``
        or ``moved, not lifted``).
    """
    kind = "air" if goal[2] > TABLE_HEIGHT + MARGIN else "table"
    if success:
        return kind, "success"
    if np.linalg.norm(object_path - object_path[0], axis=1).max() < MOVED:
        return kind, "untouched"
    if object_path[-1, 2] < 0.0:  # the cube's centre below the table top: it fell off
        return kind, "off the table"
    if object_path[:, 2].max() > TABLE_HEIGHT + MARGIN:
        return kind, "lifted, missed"
    return kind, "moved, not lifted"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("model", type=Path, help="a saved QTOpt model (model.zip)")
    parser.add_argument("--env", default="PandaPickAndPlace-v3")
    parser.add_argument("--seed", type=int, default=0, help="the run's seed: test episodes as the runner's")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--acting", default=None, help="SAMPLESxELITESxITERATIONS of the acting CEM (default: trained)")
    parser.add_argument("--heads", default=None, help="acting Q-heads: first, mean or min (default: trained)")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()

    import panda_gym  # noqa: F401
    import torch as th

    sys.path.insert(0, str(BENCHMARKS))
    from configs import eval_seed, load_trained, parse_search

    th.set_num_threads(1)
    model = load_trained(str(args.model), args.env)
    if args.acting is not None or args.heads is not None:
        samples, elites, iterations = parse_search(args.acting) if args.acting else (None, None, None)
        model.set_acting(cem_samples=samples, cem_elites=elites, cem_iterations=iterations, action_heads=args.heads)
    env = gym.make(args.env)
    counts: Counter[tuple[str, str]] = Counter()
    final_distances: dict[str, list[float]] = {"table": [], "air": []}
    missed_by: dict[str, list[float]] = {"table": [], "air": []}
    first_seed = eval_seed(args.seed)
    for episode in range(args.episodes):
        obs, _ = env.reset(seed=first_seed + episode)
        path, done, info = [obs["achieved_goal"]], False, {}
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            path.append(obs["achieved_goal"])
            done = terminated or truncated
        kind, outcome = classify(obs["desired_goal"], np.array(path), bool(info.get("is_success", False)))
        counts[(kind, outcome)] += 1
        distance = float(np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"]))
        final_distances[kind].append(distance)
        if outcome != "success":
            missed_by[kind].append(distance)
    env.close()

    summary = {
        "model": str(args.model),
        "acting": f"{model.policy.cem_config.n_samples}x{model.policy.cem_config.n_elites}x"
        f"{model.policy.cem_config.n_iterations} {model.policy.action_heads}",
        "env": args.env,
        "episodes": args.episodes,
        "first_seed": first_seed,
        "counts": {f"{kind}: {outcome}": n for (kind, outcome), n in sorted(counts.items())},
        "success_by_goal": {
            kind: round(counts[(kind, "success")] / len(distances), 3) if distances else None
            for kind, distances in final_distances.items()
        },
        "episodes_by_goal": {kind: len(distances) for kind, distances in final_distances.items()},
        "failures_final_distance": {kind: sorted(round(d, 3) for d in distances) for kind, distances in missed_by.items()},
    }
    print(json.dumps(summary, indent=2))
    if args.out is not None:
        args.out.write_text(json.dumps(summary, indent=2) + "\n")


if __name__ == "__main__":
    main()
