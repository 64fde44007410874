"""Your own expert as offline data: a hand-written swing-up controller pre-fills QT-Opt's buffer on Pendulum-v1.

    OMP_NUM_THREADS=1 python examples/own_expert_pendulum.py                   # 10k expert + 10k online steps
    OMP_NUM_THREADS=1 python examples/own_expert_pendulum.py --offline-steps 1000 --online-steps 500

The expert is any function of the VecEnv's batched observations (an SB3 model or any object with ``predict`` works
too); ``ExpertCallback`` rolls it out in the paper's mixture of expert, random and expert-with-random-steps episodes.
"""

import argparse

import numpy as np
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_qtopt import ExpertCallback, OfflinePretrainCallback, QTOpt


def swing_up(obs: np.ndarray) -> np.ndarray:
    """Energy pumping far from the top, PD control near it: obs (n_envs, 3) -> torque (n_envs, 1)."""
    cos, sin, velocity = obs[:, 0], obs[:, 1], obs[:, 2]
    energy = 0.5 * velocity**2 + 15.0 * (cos - 1.0)  # 0 at rest at the top
    pump = np.where(energy < 0, 2.0 * np.sign(velocity + 1e-6), -0.5 * velocity)
    torque = np.where(cos > 0.95, -10.0 * np.arctan2(sin, cos) - 2.0 * velocity, pump)
    return np.clip(torque, -2.0, 2.0)[:, None]


parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--offline-steps", type=int, default=10_000, help="env steps of expert data")
parser.add_argument("--online-steps", type=int, default=10_000, help="env steps of online training")
parser.add_argument("--episodes", type=int, default=8, help="test episodes at the end")
args = parser.parse_args()

env = make_vec_env("Pendulum-v1", n_envs=4, seed=0)
model = QTOpt("MlpPolicy", env, learning_starts=min(1000, args.offline_steps), policy_kwargs=dict(net_arch=[64, 64]), seed=0)
callbacks = [
    ExpertCallback(swing_up, n_offline_steps=args.offline_steps, seed=0),
    OfflinePretrainCallback(gradient_steps=max(1, args.offline_steps // 10)),
]
model.learn(args.online_steps, callback=callbacks)  # the expert data come on top
mean_reward, _ = evaluate_policy(model, env, n_eval_episodes=args.episodes)
# Random actions score about -1200, the expert about -150
print(f"mean episode reward: {mean_reward:.0f}")
