"""Train QT-Opt on PandaReach-v3, save it, load it back and measure its success rate.

    OMP_NUM_THREADS=1 python examples/train_reach.py                  # 2000 steps, about a minute on one core
    OMP_NUM_THREADS=1 python examples/train_reach.py --steps 300 --out /tmp/reach

The same training through rl-zoo3, with the hyperparameters of ``hyperparams/qtopt.yml``:

    python -m rl_zoo3.train --algo qtopt --env PandaReach-v3 -n 3000 --eval-freq 1000 --eval-episodes 20 --progress
"""

import argparse
from pathlib import Path

import gymnasium as gym
import panda_gym  # noqa: F401  (registers the Panda environments)

from sb3_qtopt import QTOpt
from sb3_qtopt.common.evaluation import success_rate

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--steps", type=int, default=2000, help="env steps to train for")
parser.add_argument("--episodes", type=int, default=20, help="test episodes at the end")
parser.add_argument("--out", type=Path, default=Path("."), help="folder for qtopt_reach.zip")
args = parser.parse_args()

env = gym.make("PandaReach-v3")
# Goal env: the replay buffer defaults to HER ("future" goals); the network and CEM settings go to the policy.
model = QTOpt("MultiInputPolicy", env, learning_starts=200, policy_kwargs=dict(net_arch=[64, 64]), seed=0)
model.learn(args.steps)
model.save(args.out / "qtopt_reach")

model = QTOpt.load(args.out / "qtopt_reach", env=env)
obs, _ = env.reset(seed=0)
action, _ = model.predict(obs, deterministic=True)  # the CEM maximiser of Q(s, .)
print(f"action for the first test state: {action}")
# Deterministic policy, fresh envs with seeded resets (the benchmarks' protocol)
print(f"success rate: {success_rate(model, 'PandaReach-v3', n_episodes=args.episodes):.2f}")
