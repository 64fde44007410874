"""
Success of trained models under other acting searches: the same Q-networks, other CEM settings, Q-heads and action
penalties.

Each model (a checkpoint's ``model.zip`` with the seed of its run) is evaluated on the runner's test episodes
(``configs.eval_seed``, as benchmarks/run.py; ``--held-out`` moves them 50,000 seeds on, to choose a setting on other
episodes than the ones it is reported on) once per setting, through ``QTOpt.set_acting``; one json line per model and
setting is appended to ``--out``.

    OMP_NUM_THREADS=1 python benchmarks/diagnostics/acting_cem.py \
        benchmarks/checkpoints/pickplace_v3_relabel_mean_heads/3/step-000120000/model.zip:3 \
        --settings 64x6x2 256x10x3 --heads first mean min --episodes 100 --out benchmarks/results/acting_cem.jsonl
"""

import argparse
import itertools
import json
import sys
from pathlib import Path

# benchmarks/: configs.py, imported by name as when the script is run from there.
BENCHMARKS = Path(__file__).resolve().parents[1]

# Seeds of the held-out episodes start this far after the test episodes' first seed.
HELD_OUT_OFFSET = 50_000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("models", nargs="+", help="MODEL.zip:SEED, the seed of the run that trained it")
    parser.add_argument("--env", default="PandaPickAndPlace-v3")
    parser.add_argument("--settings", nargs="+", default=["64x6x2", "256x10x3"], help="SAMPLESxELITESxITERATIONS")
    parser.add_argument("--heads", nargs="+", default=["first", "mean", "min"])
    parser.add_argument("--action-penalties", nargs="+", type=float, default=[0.0], help="weights w of |a|^2")
    parser.add_argument("--held-out", action="store_true", help="episodes other than the runner's test episodes")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()

    import torch as th

    sys.path.insert(0, str(BENCHMARKS))
    from configs import eval_seed, load_trained, parse_search

    from sb3_qtopt.common.evaluation import evaluate_success

    th.set_num_threads(1)
    settings = [parse_search(setting) for setting in args.settings]
    for spec in args.models:
        path, seed = spec.rsplit(":", 1)
        model = load_trained(path, args.env)
        trained = model.policy.cem_config, model.policy.action_heads
        first_episode_seed = eval_seed(int(seed)) + (HELD_OUT_OFFSET if args.held_out else 0)
        for (samples, elites, iterations), heads, penalty in itertools.product(settings, args.heads, args.action_penalties):
            model.set_acting(
                cem_samples=samples, cem_elites=elites, cem_iterations=iterations, action_heads=heads, action_penalty=penalty
            )
            result = evaluate_success(model, args.env, args.episodes, first_episode_seed)
            row = dict(model=path, seed=int(seed), samples=samples, elites=elites, iterations=iterations)
            row.update(heads=heads, action_penalty=penalty, first_episode_seed=first_episode_seed)
            row.update(trained_with=f"{trained[0].n_samples}x{trained[0].n_iterations} {trained[1]}")
            with args.out.open("a") as out:
                out.write(json.dumps({**row, **result}) + "\n")
            print(row, result["success_rate"], flush=True)


if __name__ == "__main__":
    main()
