"""
Success of a trained model acting alone and with an earlier checkpoint's critic as an acting snapshot.

For each run's checkpoint directory the two newest checkpoints are evaluated on the runner's test episodes
(``configs.eval_seed``): the newest alone, the one before alone, and the newest with the one before's critic in
``policy.critic_snapshots`` (what ``policy_kwargs=dict(acting_snapshots=1, acting_snapshot_interval=...)`` acts on
after training). One json line per run and setting is appended to ``--out``.

    OMP_NUM_THREADS=1 python benchmarks/acting_snapshots.py benchmarks/checkpoints/pickplace_v8_acting_cem/0:0 \
        --episodes 100 --out benchmarks/results/acting_snapshots.jsonl
"""

import argparse
import json
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", help="CHECKPOINT_DIR:SEED, the seed of the run that wrote it")
    parser.add_argument("--env", default="PandaPickAndPlace-v3")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()

    import torch as th
    from configs import eval_seed, load_trained

    from sb3_qtopt.common.evaluation import evaluate_success
    from sb3_qtopt.qtopt.snapshots import CriticSnapshots

    th.set_num_threads(1)
    for spec in args.runs:
        directory, seed = spec.rsplit(":", 1)
        previous_dir, newest_dir = sorted(Path(directory).glob("step-*"))[-2:]
        newest, previous = (load_trained(str(path / "model.zip"), args.env) for path in (newest_dir, previous_dir))
        settings = [("newest", newest, None), ("previous", previous, None)]
        settings.append(("newest+previous", newest, CriticSnapshots.of([previous.policy.critic])))
        for label, model, snapshots in settings:
            model.policy.critic_snapshots = snapshots
            result = evaluate_success(model, args.env, args.episodes, eval_seed(int(seed)))
            row = dict(run=directory, seed=int(seed), checkpoints=[newest_dir.name, previous_dir.name], acting=label)
            with args.out.open("a") as out:
                out.write(json.dumps({**row, **result}) + "\n")
            print(row, result["success_rate"], flush=True)


if __name__ == "__main__":
    main()
