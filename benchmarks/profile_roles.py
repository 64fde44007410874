"""Where a training step's time goes: simulation, acting CEM, buffer sampling, target CEM, gradient step, the rest.

A configuration of ``benchmarks/configs.py`` is built as ``benchmarks/run.py`` builds it, without its offline data,
and trained for ``learning_starts + --steps`` env steps. Over the window after ``learning_starts`` (every step acts
with the policy and trains) timers around the methods that do each role add up their own time, a nested call's
time going to the inner role only:

- ``simulation``: ``env.step`` of the training VecEnv (physics, the env's wrappers and its auto-resets);
- ``acting_cem``: ``model.predict`` during collection (QT-Opt: the CEM search over actions; TQC: the actor);
- ``buffer_add``: ``replay_buffer.add`` (storing the transition);
- ``buffer_sampling``: ``replay_buffer.sample`` (HER relabelling included);
- ``target_cem``: ``model.td_target`` (QT-Opt: the CEM search over next actions on the target critics);
- ``gradient_step``: ``model.gradient_step`` (QT-Opt: loss, backward, optimiser, Polyak and lagged updates); for TQC,
  whose ``train`` does target and update in one, ``train`` less its sampling;
- ``python_overhead``: the rest of the window (SB3's loop, callbacks, logging, ``train``'s own bookkeeping).

The profile goes to ``results/profile_<config>.json`` and a table is printed.

Examples::

    python benchmarks/profile_roles.py --config pickplace_recipe --steps 2000
"""

import argparse
import functools
import json
import os
import subprocess
import sys
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).parent / "results"
ROLES = ["simulation", "acting_cem", "buffer_add", "buffer_sampling", "target_cem", "gradient_step", "python_overhead"]


class RoleTimers:
    """Exclusive wall time of wrapped methods, by role: a call's time less that of the wrapped calls inside it."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self.enabled = False
        self._inner: list[float] = []  # per open call: time spent in wrapped calls inside it
        self._wrapped: list[tuple[Any, str]] = []

    def wrap(self, owner: Any, method: str, role: str) -> None:
        """
        Time ``owner.method`` as ``role`` (an attribute of the instance shadows its class's method until :meth:`unwrap`).

        :param owner: The object (model, buffer, env).
        :param method: Name of the method.
        :param role: Role its time counts to.
        """
        original: Callable[..., Any] = getattr(owner, method)

        @functools.wraps(original)
        def timed(*args: Any, **kwargs: Any) -> Any:
            if not self.enabled:
                return original(*args, **kwargs)
            self._inner.append(0.0)
            start = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                elapsed = time.perf_counter() - start
                self.seconds[role] += elapsed - self._inner.pop()
                self.calls[role] += 1
                if self._inner:
                    self._inner[-1] += elapsed

        setattr(owner, method, timed)
        self._wrapped.append((owner, method))

    def unwrap(self) -> None:
        """Remove every timer (the instances fall back on their class's methods)."""
        for owner, method in self._wrapped:
            delattr(owner, method)
        self._wrapped = []


def profile(config: str, steps: int, seed: int = 0, learning_starts: int | None = None) -> dict[str, Any]:
    """
    Train a configuration without its offline data and time each role over ``steps`` env steps after ``learning_starts``.

    :param config: Configuration name (``benchmarks/configs.py``, test configurations included).
    :param steps: Env steps in the timed window.
    :param seed: Seed of the run.
    :param learning_starts: Steps before the window (default: the configuration's ``learning_starts``).
    :return: The profile: ``roles`` (role -> ``seconds``, ``share`` of the window, ``ms_per_env_step``, ``calls``),
        ``window_wall_s``, ``env_steps``, ``gradient_steps`` and the run's settings.
    """
    import panda_gym  # noqa: F401
    import torch as th
    from configs import EXPERIMENTS, TEST_EXPERIMENTS, build
    from stable_baselines3.common.callbacks import BaseCallback
    from time_to_solve import cpu_model, git_commit

    from sb3_qtopt import QTOpt

    experiment = {**EXPERIMENTS, **TEST_EXPERIMENTS}[config]
    if experiment.distributed is not None:
        raise ValueError(f"{config} trains through distributed.learn: profile_roles times synchronous training only")
    model, _ = build(experiment, seed)  # the offline-data callbacks are left out: the window is online training
    if learning_starts is not None:
        model.learning_starts = learning_starts
    start_step = model.learning_starts
    timers = RoleTimers()
    timers.wrap(model.env, "step", "simulation")
    timers.wrap(model, "predict", "acting_cem")
    timers.wrap(model.replay_buffer, "add", "buffer_add")
    timers.wrap(model.replay_buffer, "sample", "buffer_sampling")
    if isinstance(model, QTOpt):
        timers.wrap(model, "td_target", "target_cem")
        timers.wrap(model, "gradient_step", "gradient_step")
    else:  # TQC's train computes the target and does the update itself
        timers.wrap(model, "train", "gradient_step")
    window: dict[str, float] = {}

    class Window(BaseCallback):
        # After the step that reaches learning_starts: from the next step on every step acts with the policy and trains.
        def _on_step(self) -> bool:
            if self.num_timesteps == start_step:
                timers.enabled = True
                window.update(start=time.perf_counter(), updates=model._n_updates)
            return True

    model.learn(start_step + steps, callback=Window())
    wall = time.perf_counter() - window["start"]
    timers.enabled = False
    timers.unwrap()
    model.env.close()
    measured = {role: timers.seconds.get(role, 0.0) for role in ROLES[:-1]}
    measured["python_overhead"] = wall - sum(measured.values())
    roles = {
        role: {
            "seconds": round(seconds, 3),
            "share": round(seconds / wall, 4),
            "ms_per_env_step": round(1000 * seconds / steps, 3),
            "calls": timers.calls.get(role, 0) if role != "python_overhead" else None,
        }
        for role, seconds in measured.items()
    }
    return {
        "config": config,
        "env_id": experiment.env_id,
        "algo": experiment.algo,
        "seed": seed,
        "learning_starts": start_step,
        "env_steps": steps,
        "gradient_steps": model._n_updates - window["updates"],
        "window_wall_s": round(wall, 3),
        "env_steps_per_s": round(steps / wall, 2),
        "roles": roles,
        "threads": th.get_num_threads(),
        "cores": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "machine": cpu_model(),
        "torch": th.__version__,
        "git_commit": git_commit(),
    }


def table(result: dict[str, Any]) -> str:
    """
    :param result: A profile from :func:`profile`.
    :return: The roles as a text table.
    """
    lines = [
        f"{result['config']} ({result['env_id']}), {result['env_steps']} env steps after {result['learning_starts']}, "
        f"{result['gradient_steps']} gradient steps, {result['threads']} thread(s): {result['window_wall_s']} s "
        f"({result['env_steps_per_s']} env steps/s)",
        f"{'role':<16} {'seconds':>9} {'share':>7} {'ms/step':>8} {'calls':>7}",
    ]
    for role, row in result["roles"].items():
        calls = "" if row["calls"] is None else row["calls"]
        lines.append(f"{role:<16} {row['seconds']:>9.2f} {row['share']:>7.1%} {row['ms_per_env_step']:>8.2f} {calls:>7}")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--config", default="pickplace_recipe")
    parser.add_argument("--steps", type=int, default=2000, help="env steps in the timed window")
    parser.add_argument("--learning-starts", type=int, help="steps before the window (default: the config's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (benchmarks/run.py trains with 1)")
    parser.add_argument("--out", type=Path, help="JSON file (default results/profile_<config>.json)")
    args = parser.parse_args()
    sys.path.insert(0, str(Path(__file__).parent))
    import torch as th

    th.set_num_threads(args.threads)
    load_before = [round(load, 2) for load in os.getloadavg()]
    result = profile(args.config, args.steps, args.seed, args.learning_starts)
    uptime = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    result.update(
        load_before=load_before,
        load_after=[round(load, 2) for load in os.getloadavg()],
        uptime_after=uptime,
        date_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        command=" ".join(["python", os.path.relpath(__file__), *sys.argv[1:]]),
    )
    out = args.out or RESULTS / f"profile_{args.config}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(table(result))
    print(f"load {load_before} before, {result['load_after']} after ({uptime}); written to {out}")


if __name__ == "__main__":
    main()
