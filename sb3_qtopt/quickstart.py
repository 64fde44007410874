"""Quick start: train QTOpt on PandaReach-v3 for a few minutes and print its success rate.

Run with ``OMP_NUM_THREADS=1 python -m sb3_qtopt.quickstart [--steps N] [--seed S]``.
"""

import argparse
import time

import gymnasium as gym
import panda_gym  # noqa: F401  (registers the Panda environments)
import torch as th
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_qtopt import QTOpt


def main() -> None:
    parser = argparse.ArgumentParser(description="Train QTOpt on a Panda task and report its success rate.")
    parser.add_argument("--env", default="PandaReach-v3")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=50)
    args = parser.parse_args()
    th.set_num_threads(1)

    env = gym.make(args.env)
    model = QTOpt("MultiInputPolicy", env, seed=args.seed, verbose=0)
    start = time.perf_counter()
    model.learn(args.steps, progress_bar=True)
    elapsed = time.perf_counter() - start

    successes: list[float] = []

    def record_success(local_vars: dict, _globals: dict) -> None:
        if local_vars["done"]:
            successes.append(float(local_vars["info"].get("is_success", 0.0)))

    eval_env = gym.make(args.env)
    eval_env.reset(seed=args.seed + 10_000)
    evaluate_policy(model, eval_env, n_eval_episodes=args.eval_episodes, deterministic=True, callback=record_success)
    rate = sum(successes) / len(successes)
    print(f"{args.env}: {args.steps} steps in {elapsed:.0f} s, success rate {rate:.2f} over {len(successes)} episodes")


if __name__ == "__main__":
    main()
