"""How good is the policy after offline pre-training alone? (Diagnostic for the headline configuration.)

Builds a configuration of ``configs.py``, fills its buffer with the PD-expert data, then runs offline
gradient steps only, evaluating the deterministic CEM policy on test episodes (the runner's protocol)
every ``--eval-every`` steps. No online step is taken. Along 10 episodes driven by the pure PD expert it
also compares the CEM action with the expert's: the online critic's ``Q(s, a_cem) - Q(s, a_pd)`` (large
and positive = CEM exploits values the data never backed), how often the finger command has the
expert's sign, and the cosine of the two translation commands. Prints a table and writes
``benchmarks/results/offline_probe/<config>_<label>_<seed>.csv``.

Example::

    OMP_NUM_THREADS=1 python benchmarks/diagnostics/offline_probe.py --config pickplace_full_her --steps 20000
    OMP_NUM_THREADS=1 python benchmarks/diagnostics/offline_probe.py --set conservative_weight=1.0 --label cql1
"""

import argparse
import ast
import csv
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

BENCHMARKS = Path(__file__).resolve().parents[1]  # configs.py, imported by name
RESULTS = BENCHMARKS / "results" / "offline_probe"


def expert_states(env_id: str, n_episodes: int, seed: int) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Observations and actions of the pure PD expert on ``n_episodes`` test episodes."""
    import gymnasium as gym

    from sb3_qtopt.experts import make_pd_controller

    env = gym.make(env_id)
    controller = make_pd_controller(env_id)
    observations, actions = [], []
    for episode in range(n_episodes):
        obs, _ = env.reset(seed=seed + episode)
        state, done = None, False
        while not done:
            action, state = controller.predict(obs, state)
            observations.append(obs)
            actions.append(action)
            obs, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
    env.close()
    batch = {key: np.stack([o[key] for o in observations]) for key in observations[0]}
    return batch, np.stack(actions)


def expert_agreement(model: Any, observations: dict[str, np.ndarray], expert_actions: np.ndarray) -> dict[str, float]:
    """Q advantage of the CEM action over the expert's, finger-sign agreement and translation cosine."""
    import torch as th

    cem_actions, _ = model.predict(observations, deterministic=True)
    obs_tensor, _ = model.policy.obs_to_tensor(observations)
    with th.no_grad():
        q_cem, q_expert = (
            th.cat(model.critic(obs_tensor, th.as_tensor(a, device=model.device)), dim=1).mean(dim=1).cpu().numpy()
            for a in (cem_actions, expert_actions)
        )
    move_cem, move_expert = cem_actions[:, :3], expert_actions[:, :3]
    norms = np.linalg.norm(move_cem, axis=1) * np.linalg.norm(move_expert, axis=1) + 1e-8
    result = {
        "q_cem_minus_q_expert": float(np.mean(q_cem - q_expert)),
        "q_expert": float(np.mean(q_expert)),
        "translation_cosine": float(np.mean(np.sum(move_cem * move_expert, axis=1) / norms)),
    }
    if expert_actions.shape[1] > 3:
        result["finger_sign_agreement"] = float(np.mean(np.sign(cem_actions[:, 3]) == np.sign(expert_actions[:, 3])))
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--config", default="pickplace_full_her")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=20_000, help="offline gradient steps in total")
    parser.add_argument("--eval-every", type=int, default=2_500)
    parser.add_argument("--eval-episodes", type=int, default=50)
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="override model keyword arguments")
    parser.add_argument("--label", default="default")
    args = parser.parse_args()
    sys.path.insert(0, str(BENCHMARKS))

    import panda_gym  # noqa: F401
    import torch as th
    from configs import EXPERIMENTS, build, eval_seed

    from sb3_qtopt import PDExpertCallback
    from sb3_qtopt.common.evaluation import success_rate

    th.set_num_threads(1)
    experiment = EXPERIMENTS[args.config]
    overrides = {key: ast.literal_eval(value) for key, value in (item.split("=", 1) for item in args.set)}
    experiment.model_kwargs = {**experiment.model_kwargs, **overrides}
    model, callbacks = build(experiment, args.seed)
    fill = next(c for c in callbacks if isinstance(c, PDExpertCallback))
    start = time.perf_counter()
    _, callback = model._setup_learn(total_timesteps=1, callback=fill)
    callback.on_training_start(locals(), globals())

    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{args.config}_{args.label}_{args.seed}.csv"
    rows = []
    done = 0
    first_test_seed = eval_seed(args.seed)
    observations, expert_actions = expert_states(experiment.env_id, 10, first_test_seed)
    while True:
        success = success_rate(model, experiment.env_id, args.eval_episodes, first_test_seed)
        agreement = {key: round(value, 3) for key, value in expert_agreement(model, observations, expert_actions).items()}
        rows.append(
            {"gradient_steps": done, "wall_s": round(time.perf_counter() - start, 1), "success_rate": success, **agreement}
        )
        print("  ".join(f"{key} {value}" for key, value in rows[-1].items()), flush=True)
        if done >= args.steps:
            break
        chunk = min(args.eval_every, args.steps - done)
        model.train(gradient_steps=chunk, batch_size=model.batch_size)
        done += chunk
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
