"""Milliseconds of each piece of a QTOpt training step on the throughput benchmark's model, per variant.

Builds QTOpt as ``benchmarks/throughput.py`` does (PandaReach-v3, HerReplayBuffer, 256x256, batch 256, defaults
otherwise), trains it to its ``learning_starts``, then times buffer sampling, ``td_target``, ``gradient_step`` (less
its target), a deterministic ``predict`` and one ``train(1)`` call. Each time is the fastest of 20 chunks of 10 calls:
on a machine shared with other jobs the fastest chunk is the one least slowed by them. Variants are QTOpt policy
options (JSON name -> policy_kwargs), built once and timed in turn, three rounds. To time an older checkout, run the
script with ``PYTHONPATH`` set to it and a variant it knows (``{"before": {}}``).

Example::

    OMP_NUM_THREADS=1 python benchmarks/diagnostics/update_components.py '{"f32": {}, "bf16": {"update_bfloat16": true}}'
"""

import json
import sys
import time
from collections.abc import Callable

import gymnasium as gym
import panda_gym  # noqa: F401
import torch as th
from stable_baselines3.her import HerReplayBuffer

from sb3_qtopt import QTOpt


def build(**policy_kwargs: object) -> QTOpt:
    """The throughput benchmark's QTOpt, trained to its ``learning_starts``."""
    model = QTOpt(
        "MultiInputPolicy",
        gym.make("PandaReach-v3"),
        replay_buffer_class=HerReplayBuffer,
        batch_size=256,
        learning_starts=600,
        train_freq=1,
        gradient_steps=1,
        policy_kwargs=dict(net_arch=[256, 256], **policy_kwargs),
        seed=0,
    )
    model.learn(600)
    return model


def fastest_ms(function: Callable[[], object], chunks: int = 20, calls: int = 10) -> float:
    """Milliseconds per call of the fastest of ``chunks`` chunks of ``calls`` calls (after 20 warm-up calls)."""
    for _ in range(20):
        function()
    best = float("inf")
    for _ in range(chunks):
        start = time.perf_counter()
        for _ in range(calls):
            function()
        best = min(best, (time.perf_counter() - start) / calls * 1000)
    return best


def components(model: QTOpt) -> dict[str, float]:
    """Milliseconds of sampling, target, gradient step, predict and one ``train(1)``."""
    batch = model.replay_buffer.sample(256, env=None)
    target = model.td_target(batch)
    obs = model._last_obs
    times = dict(
        sample=fastest_ms(lambda: model.replay_buffer.sample(256, env=None)),
        td_target=fastest_ms(lambda: model.td_target(batch)),
        gradient_step=fastest_ms(lambda: model.gradient_step(batch, target)),
        predict=fastest_ms(lambda: model.predict(obs, deterministic=True)),
        train=fastest_ms(lambda: model.train(1, 256)),
    )
    return {name: round(value, 2) for name, value in times.items()}


def main() -> None:
    th.set_num_threads(1)
    variants = json.loads(sys.argv[1]) if len(sys.argv) > 1 else {"default": {}}
    models = {name: build(**policy_kwargs) for name, policy_kwargs in variants.items()}
    for round_index in range(3):
        for name, model in models.items():
            print(json.dumps({"round": round_index, "variant": name, **components(model)}), flush=True)


if __name__ == "__main__":
    main()
