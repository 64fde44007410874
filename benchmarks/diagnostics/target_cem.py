"""
How much the Bellman targets of a trained model change with the budget of the target CEM.

Issue 13 asks whether the target search (16 samples, 4 elites, 1 iteration, plus the data's next action) finds
the maximum of ``Q_target(s', .)`` well enough. For a checkpoint (model and replay buffer) this samples training
batches as the model trains on them, computes the TD targets with the trained target search and with wider ones
(the same batches, the same clipped double-Q and bounds; the trained search also with other seeds, which
measures its own noise), and reports per search: the maximised score (head 0 of
the Polyak target), the next-state value that enters the target, the mean TD target, its mean change against
the trained search (also by the grip's distance to the object, for tasks with an object and a scripted expert),
the online critic's mean TD error under each target and the time of one batch's targets. One json line per
checkpoint and search is appended to ``--out``.

    OMP_NUM_THREADS=1 python benchmarks/diagnostics/target_cem.py benchmarks/checkpoints/fetch_push_full_her/1/step-000120000 \
        --env FetchPush-v4 --out benchmarks/results/target_cem.jsonl
"""

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

# benchmarks/: configs.py, imported by name as when the script is run from there.
BENCHMARKS = Path(__file__).resolve().parents[1]

# Bands of the grip's distance to the object in the next observation (m): at the object, near it, away from it.
DISTANCE_BANDS = ((0.0, 0.03), (0.03, 0.1), (0.1, float("inf")))
# (samples, elites, iterations), other than the trained search (which is always measured first, as the reference).
SEARCHES = ((16, 4, 2), (32, 4, 1), (32, 4, 2), (64, 6, 2), (256, 10, 3), (1024, 20, 4))


def parse_search(text: str) -> tuple[int, int, int]:
    """
    :param text: ``SAMPLESxELITESxITERATIONS``, e.g. ``64x6x2``.
    :return: The three integers.
    """
    samples, elites, iterations = (int(part) for part in text.split("x"))
    return samples, elites, iterations


def grip_object_distance(env_id: str, observations: np.ndarray) -> np.ndarray | None:
    """
    :param env_id: Environment id.
    :param observations: The ``observation`` entries of a batch ``(n, obs_dim)``.
    :return: The grip's distance to the (first) object, or ``None`` where the task has no object or no expert layout.
    """
    from sb3_qtopt.experts import make_pd_controller

    try:
        layout = make_pd_controller(env_id).layout
    except (NotImplementedError, ValueError):  # no scripted expert for this env
        return None
    if not layout.objects:
        return None
    grip, position = layout.ee_position, layout.objects[0].position
    return np.linalg.norm(observations[:, grip] - observations[:, position], axis=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoints", nargs="+", type=Path, help="checkpoint folders (model.zip + buffer.pkl)")
    parser.add_argument("--env", default="PandaPickAndPlace-v3")
    parser.add_argument("--batches", type=int, default=8, help="training batches per checkpoint")
    parser.add_argument("--searches", nargs="*", type=parse_search, default=list(SEARCHES))
    parser.add_argument(
        "--repeats", type=int, default=2, help="extra runs of the trained search with other seeds (its own noise)"
    )
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()

    import torch as th

    sys.path.insert(0, str(BENCHMARKS))
    from configs import load_trained

    th.set_num_threads(1)
    for folder in args.checkpoints:
        model = load_trained(str(folder / "model.zip"), args.env)
        model.load_replay_buffer(str(folder / "buffer.pkl"))
        policy = model.policy
        policy.set_training_mode(False)
        trained = policy.target_cem_config
        np.random.seed(0)
        batches = [model.replay_buffer.sample(model.batch_size, env=model._vec_normalize_env) for _ in range(args.batches)]
        dict_obs = isinstance(batches[0].next_observations, dict)
        next_obs = th.cat([b.next_observations["observation"] for b in batches]).numpy() if dict_obs else None
        distance = None if next_obs is None else grip_object_distance(args.env, next_obs)
        with th.no_grad():
            q_data = [th.stack(policy.critic(b.observations, b.actions), dim=0).mean(dim=0) for b in batches]
        trained_search = (trained.n_samples, trained.n_elites, trained.n_iterations)
        base_targets = None
        searches = [trained_search] * (1 + args.repeats) + [s for s in args.searches if s != trained_search]
        for seed, (samples, elites, iterations) in enumerate(searches):
            policy.target_cem_config = dataclasses.replace(
                trained, n_samples=samples, n_elites=elites, n_iterations=iterations
            )
            th.manual_seed(seed)
            scores, values, targets = [], [], []
            seconds = 0.0
            with th.no_grad():
                for batch in batches:
                    next_actions = getattr(batch, "next_actions", None) if model.next_action_candidates else None
                    candidates = None if next_actions is None else next_actions[:, None, :]
                    _, score = policy.cem_argmax(
                        policy.critic_target,
                        batch.next_observations,
                        policy.target_cem_config,
                        candidates=candidates,
                        bfloat16=policy.target_bfloat16,
                    )
                    scores.append(score)
                    values.append(policy.target_q_values(batch.next_observations, candidates).squeeze(1))
                    start = time.perf_counter()
                    targets.append(model.td_target(batch).squeeze(1))
                    seconds += time.perf_counter() - start
            target = th.cat(targets)
            if base_targets is None:
                base_targets = target
            td_error = (th.cat([q.squeeze(1) for q in q_data]) - target).abs()
            row = dict(
                checkpoint=str(folder),
                search=f"{samples}x{elites}x{iterations}",
                search_seed=seed,
                trained_search="x".join(map(str, trained_search)),
                transitions=int(target.numel()),
                max_score=float(th.cat(scores).mean()),
                next_value=float(th.cat(values).mean()),
                td_target=float(target.mean()),
                target_change=float((target - base_targets).mean()),
                target_change_abs=float((target - base_targets).abs().mean()),
                target_change_std=float((target - base_targets).std()),
                td_error_abs=float(td_error.mean()),
                ms_per_target_batch=round(1000 * seconds / len(batches), 1),
            )
            if distance is not None:
                change = (target - base_targets).numpy()
                bands = {f"{low}-{high}": (distance >= low) & (distance < high) for low, high in DISTANCE_BANDS}
                row["transitions_by_distance"] = {band: int(mask.sum()) for band, mask in bands.items()}
                row["target_change_by_distance"] = {
                    band: float(change[mask].mean()) if mask.any() else None for band, mask in bands.items()
                }
            with args.out.open("a") as out:
                out.write(json.dumps(row) + "\n")
            print(row, flush=True)
        policy.target_cem_config = trained


if __name__ == "__main__":
    main()
