"""The paper's recipe in small: PD-expert offline data, offline pre-training, then online QT-Opt on PandaPush-v3.

    OMP_NUM_THREADS=1 python examples/expert_data_push.py                       # 30k expert + 70k online steps
    OMP_NUM_THREADS=1 python examples/expert_data_push.py --offline-steps 500 --online-steps 300 --out /tmp/push

The scripted PD controller plays the paper's mixture of episodes (56% expert, 20% random, 24% expert with random
steps, with injected grasp failures where the task has a gripper); the data are saved to an ``.npz`` file, which a
second run loads instead of generating it again. The zoo's ``PandaPush-v3`` entry trains the tuned version:

    python -m rl_zoo3.train --algo qtopt --env PandaPush-v3 --progress --verbose 0
"""

import argparse
from pathlib import Path

from stable_baselines3.common.env_util import make_vec_env

from sb3_qtopt import OfflinePretrainCallback, PDExpertCallback, QTOpt, SeededResetWrapper
from sb3_qtopt.common.envs import ensure_panda_gym_registered
from sb3_qtopt.common.evaluation import success_rate

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--env", default="PandaPush-v3", help="PandaReach-v3, PandaPush-v3, PandaPickAndPlace-v3, PandaStack-v3")
parser.add_argument("--offline-steps", type=int, default=30_000, help="env steps of expert data")
parser.add_argument("--pretrain-steps", type=int, default=None, help="offline gradient steps (default: offline-steps / 6)")
parser.add_argument("--online-steps", type=int, default=70_000, help="env steps of online training")
parser.add_argument("--episodes", type=int, default=50, help="test episodes at the end")
parser.add_argument("--net-arch", type=int, nargs="+", default=[256, 256], help="hidden layers of the Q-networks")
parser.add_argument("--out", type=Path, default=Path("."), help="folder for the data set and the model")
args = parser.parse_args()

ensure_panda_gym_registered(args.env)
# panda-gym reseeds object tasks from OS entropy at unseeded resets: the wrapper makes seeded runs repeat exactly
env = make_vec_env(args.env, n_envs=1, seed=0, wrapper_class=SeededResetWrapper)
model = QTOpt(
    "MultiInputPolicy",
    env,
    learning_starts=0,
    tau=0.05,
    lagged_target_interval=200,
    target_bounds=(-20.0, 0.0),  # -1 / (1 - gamma) for the sparse -1/0 reward
    policy_kwargs=dict(net_arch=args.net_arch),
    seed=0,
)
dataset = args.out / f"{args.env}_pd_{args.offline_steps}.npz"
callbacks = [
    PDExpertCallback(n_offline_steps=args.offline_steps, mode="paper", dataset_path=dataset, seed=0),
    OfflinePretrainCallback(gradient_steps=args.pretrain_steps or max(1, args.offline_steps // 6)),
]
# The expert transitions do not count in num_timesteps (the paper's figures add them to the x axis)
model.learn(args.online_steps, callback=callbacks)
model.save(args.out / "qtopt_push")
print(f"expert data: {dataset} ({model.replay_buffer.size()} transitions in the buffer)")
print(f"success rate: {success_rate(model, args.env, n_episodes=args.episodes):.2f}")
