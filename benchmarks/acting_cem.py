"""
Success of trained models under other acting searches: the same Q-networks, other CEM settings and Q-heads.

Each model (a checkpoint's ``model.zip`` with the seed of its run) is evaluated on the runner's test episodes
(``configs.eval_seed``, as benchmarks/run.py) once per setting, through ``QTOpt.set_acting``; one json line per
model and setting is appended to ``--out``.

    OMP_NUM_THREADS=1 python benchmarks/acting_cem.py \
        benchmarks/checkpoints/pickplace_v3_relabel_mean_heads/3/step-000120000/model.zip:3 \
        --settings 64x6x2 256x10x3 --heads first mean min --episodes 100 --out benchmarks/results/acting_cem.jsonl
"""

import argparse
import json
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("models", nargs="+", help="MODEL.zip:SEED, the seed of the run that trained it")
    parser.add_argument("--env", default="PandaPickAndPlace-v3")
    parser.add_argument("--settings", nargs="+", default=["64x6x2", "256x10x3"], help="SAMPLESxELITESxITERATIONS")
    parser.add_argument("--heads", nargs="+", default=["first", "mean", "min"])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()

    import torch as th
    from configs import eval_seed, load_trained, parse_search

    from sb3_qtopt.common.evaluation import evaluate_success

    th.set_num_threads(1)
    settings = [parse_search(setting) for setting in args.settings]
    for spec in args.models:
        path, seed = spec.rsplit(":", 1)
        model = load_trained(path, args.env)
        trained = model.policy.cem_config, model.policy.action_heads
        for samples, elites, iterations in settings:
            for heads in args.heads:
                model.set_acting(cem_samples=samples, cem_elites=elites, cem_iterations=iterations, action_heads=heads)
                result = evaluate_success(model, args.env, args.episodes, eval_seed(int(seed)))
                row = dict(model=path, seed=int(seed), samples=samples, elites=elites, iterations=iterations)
                row.update(heads=heads, trained_with=f"{trained[0].n_samples}x{trained[0].n_iterations} {trained[1]}")
                with args.out.open("a") as out:
                    out.write(json.dumps({**row, **result}) + "\n")
                print(row, result["success_rate"], flush=True)


if __name__ == "__main__":
    main()
