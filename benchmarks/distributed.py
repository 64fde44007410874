"""Synchronous ``QTOpt.learn`` against ``sb3_qtopt.distributed.learn`` (1 collector + 1 Bellman updater).

Same task, networks, batch, buffer and update-to-data ratio (the headline's QTOpt settings from
``benchmarks/configs.py``, with a HerHggReplayBuffer and no PD data: the throughput of the online phase). The
distributed run goes twice: with the default ``label_while_waiting=True`` and with the learner waiting for the
updater's targets. Also times each role's unit of work in this process and counts each process's CPU seconds, for
the scaling model of ``docs/guide/distributed.md``. Writes
``benchmarks/results/distributed.json``.

Example::

    OMP_NUM_THREADS=1 python benchmarks/distributed.py --steps 3000
"""

import argparse
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np
import psutil
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_qtopt import HerHggReplayBuffer, QTOpt, distributed
from sb3_qtopt.distributed.ray_session import connect

RESULTS = Path(__file__).parent / "results"


def make_model(env_id: str, learning_starts: int, buffer_size: int, seed: int, **overrides: Any) -> QTOpt:
    from configs import QTOPT_KWARGS  # the headline settings (nets, batch, targets, CEM)

    kwargs = {**QTOPT_KWARGS, "learning_starts": learning_starts, **overrides}
    return QTOpt(
        "MultiInputPolicy",
        env_id,
        buffer_size=buffer_size,
        replay_buffer_class=HerHggReplayBuffer,
        replay_buffer_kwargs=dict(n_sampled_goal=4, goal_selection_strategy="future"),
        seed=seed,
        **kwargs,
    )


def per_call_ms(fn: Any, n: int) -> float:
    fn()  # warm-up
    start = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - start) / n * 1e3


def role_costs(model: QTOpt, n: int = 200) -> dict[str, float]:
    """Milliseconds per unit of work of each role, on a model whose buffer holds data."""
    env = model.get_env()
    obs = env.reset()
    actions = lambda: np.array([model.action_space.sample()])  # noqa: E731
    batch = model.replay_buffer.sample(model.batch_size)
    target = model.td_target(batch)
    return {
        "env_step_ms": per_call_ms(lambda: env.step(actions()), n),
        "act_cem_ms": per_call_ms(lambda: model.predict(obs, deterministic=False), n),
        "sample_batch_ms": per_call_ms(lambda: model.replay_buffer.sample(model.batch_size), n),
        "target_batch_ms": per_call_ms(lambda: model.td_target(batch), n),
        "gradient_step_ms": per_call_ms(lambda: model.gradient_step(batch, target), n),
        "sync_train_step_ms": per_call_ms(lambda: model.train(1, model.batch_size), n),
    }


def synchronous(args: argparse.Namespace) -> tuple[dict[str, float], QTOpt]:
    model = make_model(args.env, args.learning_starts, args.steps + 1000, args.seed)
    process = psutil.Process()
    cpu_start, start = process.cpu_times(), time.perf_counter()
    model.learn(args.steps)
    wall, cpu_end = time.perf_counter() - start, process.cpu_times()
    return {
        "load_average_after": os.getloadavg()[0],
        "env_steps": model.num_timesteps,
        "gradient_steps": model._n_updates,
        "wall_s": wall,
        "cpu_s": cpu_end.user + cpu_end.system - cpu_start.user - cpu_start.system,
        "env_steps_per_s": model.num_timesteps / wall,
        "gradient_steps_per_s": model._n_updates / wall,
    }, model


class CpuAccount(BaseCallback):
    """CPU seconds of the learner, the actors and everything else on the machine (Ray's own processes) in a run."""

    def __init__(self) -> None:
        super().__init__()
        self.cpu_s: dict[str, float] = {}
        self.system_s: dict[str, float] = {}  # the kernel's part of cpu_s, per process

    def _on_training_start(self) -> None:
        import ray

        run = self.locals["run"]
        pids = {"learner": os.getpid()}
        pids.update({f"collector_{i}": pid for i, pid in enumerate(ray.get([c.pid.remote() for c in run.collectors]))})
        pids.update({f"updater_{i}": pid for i, pid in enumerate(ray.get([u.pid.remote() for u in run.updaters]))})
        self.processes = {name: psutil.Process(pid) for name, pid in pids.items()}
        self.start = {name: process.cpu_times() for name, process in self.processes.items()}
        self.machine_start = self._machine_cpu()

    def _on_step(self) -> bool:
        return True

    @staticmethod
    def _machine_cpu() -> float:
        times = psutil.cpu_times()
        return times.user + times.system + times.nice

    def _on_training_end(self) -> None:
        for name, process in self.processes.items():
            end, start = process.cpu_times(), self.start[name]
            self.system_s[name] = end.system - start.system
            self.cpu_s[name] = end.user - start.user + self.system_s[name]
        machine = self._machine_cpu() - self.machine_start
        self.cpu_s["everything_else"] = machine - sum(self.cpu_s.values())


def asynchronous(
    args: argparse.Namespace,
    label_while_waiting: bool,
    n_collectors: int = 1,
    n_updaters: int = 1,
    num_cpus: int = 2,
    device: str = "cpu",
) -> dict[str, Any]:
    import ray

    start = time.perf_counter()
    # Started as distributed.learn starts its embedded Ray (workers at the learner's priority), but timed apart.
    connect(None, n_collectors + n_updaters, num_cpus, {"log_to_driver": False})
    ray_start = time.perf_counter() - start
    model = make_model(args.env, args.learning_starts, args.steps + 1000, args.seed, device=device)
    run = distributed.DistributedRun(
        model, n_collectors=n_collectors, n_bellman_updaters=n_updaters, label_while_waiting=label_while_waiting
    )
    account = CpuAccount()
    start = time.perf_counter()
    run.learn(args.steps, callback=account)
    wall = time.perf_counter() - start
    ray.shutdown()
    summary = run.summary
    return {
        "load_average_after": os.getloadavg()[0],
        "env_steps": model.num_timesteps,
        "gradient_steps": model._n_updates,
        # From the first chunk to the end: actor start-up (process, imports, env) excluded, as Ray's own start.
        "wall_s": summary["wall_s"],
        "env_steps_per_s": summary["env_steps_per_s"],
        "gradient_steps_per_s": summary["gradient_steps_per_s"],
        "wall_with_startup_s": wall,
        "ray_init_s": ray_start,
        "utd_ratio": summary["utd_ratio"],
        "target_staleness_mean": summary["target_staleness_mean"],
        "collector_env_steps_per_busy_s": summary["collector_env_steps_per_busy_s"],
        "updater_batches_per_busy_s": summary["updater_batches_per_busy_s"],
        "learner_gradient_steps_per_busy_s": summary["learner_gradient_steps_per_busy_s"],
        "learner_wait_targets_s": summary["learner_wait_targets_s"],
        "local_targets": summary["local_targets"],
        "label_while_waiting": label_while_waiting,
        "n_collectors": n_collectors,
        "n_bellman_updaters": n_updaters,
        "device": device,
        # From the first chunk to the last gradient step; the machine's other jobs are in everything_else too.
        "cpu_s": account.cpu_s,
        "system_cpu_s": account.system_s,
        "learner_wait_data_s": summary["learner_wait_data_s"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="PandaPickAndPlace-v3")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--learning-starts", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=RESULTS / "distributed.json")
    args = parser.parse_args()
    th.set_num_threads(1)
    load_before = os.getloadavg()[0]  # other jobs on the machine: the ratio is only meaningful on a quiet one

    sync, model = synchronous(args)
    costs = role_costs(model)
    dist = asynchronous(args, label_while_waiting=True)
    waiting = asynchronous(args, label_while_waiting=False)
    result = {
        "command": f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', '')} python benchmarks/distributed.py "
        f"--env {args.env} --steps {args.steps} --learning-starts {args.learning_starts} --seed {args.seed}",
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs",
        "load_average_before": load_before,
        "synchronous": sync,
        "distributed_1c_1u": dist,
        "ratio_env_steps_per_s": dist["env_steps_per_s"] / sync["env_steps_per_s"],
        "ratio_gradient_steps_per_s": dist["gradient_steps_per_s"] / sync["gradient_steps_per_s"],
        "distributed_1c_1u_learner_waits": waiting,
        "ratio_env_steps_per_s_learner_waits": waiting["env_steps_per_s"] / sync["env_steps_per_s"],
        "role_costs_ms": costs,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
