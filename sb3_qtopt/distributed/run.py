"""The learner: the driver process that owns the model and its buffer and steers collectors and Bellman updaters."""

import math
import time
from typing import Any

import numpy as np
import ray
from ray.exceptions import RayActorError
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import is_wrapped
from stable_baselines3.common.type_aliases import MaybeCallback

from sb3_qtopt.common.checks import check_int, check_total_timesteps
from sb3_qtopt.common.wrappers import HGGGoalWrapper
from sb3_qtopt.distributed.actors import BellmanUpdater, Collector, CollectResult
from sb3_qtopt.distributed.envs import env_fn_from_vec_env
from sb3_qtopt.distributed.episodes import Episode, add_episode
from sb3_qtopt.distributed.hgg import HGGGoalRouter
from sb3_qtopt.distributed.options import DistributedOptions, synchronous_utd_ratio
from sb3_qtopt.distributed.ray_session import connect
from sb3_qtopt.distributed.stats import RunStats
from sb3_qtopt.distributed.targets import TargetPipeline
from sb3_qtopt.distributed.weights import AlgorithmView, PolicySpec, policy_snapshot
from sb3_qtopt.qtopt.qtopt import QTOpt, TrainStats

# Gradient steps between two looks at the collectors, so that a finished chunk never waits long for its successor.
STEPS_BETWEEN_HARVESTS = 4


class DistributedRun:
    """
    One distributed training of a :class:`~sb3_qtopt.QTOpt` model (``sb3_qtopt.distributed.learn`` makes one).

    The attributes ``collectors``, ``updaters`` (Ray actor handles, during the run) and ``stats`` / ``summary`` are
    public so that callbacks (``self.locals["run"]``) and tests can watch or disturb a run.

    :param model: The model to train; its env (one env) stays with the learner for PD data, HGG and HER rewards.
    :param n_collectors: Collector actors.
    :param n_bellman_updaters: Bellman-updater actors (0: the learner computes the targets itself).
    :param ray_address: ``None`` for an embedded local Ray, ``"auto"`` / ``"ray://..."`` to join a cluster.
    :param options: See :class:`~sb3_qtopt.distributed.options.DistributedOptions`.
    """

    def __init__(
        self,
        model: QTOpt,
        n_collectors: int = 1,
        n_bellman_updaters: int = 1,
        ray_address: str | None = None,
        **options: Any,
    ) -> None:
        if not isinstance(model, QTOpt):
            raise TypeError(f"distributed.learn trains a sb3_qtopt.QTOpt, got {type(model).__name__}")
        if model.env is None:
            raise ValueError("distributed.learn needs the model's env (the learner keeps it for PD data, HGG, HER)")
        if model.n_envs != 1:
            raise ValueError(
                f"distributed.learn needs a model built with one env (got {model.n_envs}): the learner's buffer stores "
                "whole episodes one after another in a single column; use n_collectors / envs_per_collector for "
                "parallel collection"
            )
        if model.get_vec_normalize_env() is not None:
            raise ValueError("distributed.learn does not support VecNormalize: its statistics live in one env process")
        self.model = model
        self.n_collectors = check_int("n_collectors", n_collectors, minimum=1)
        self.n_updaters = check_int("n_bellman_updaters", n_bellman_updaters, minimum=0)
        self.ray_address = ray_address
        self.options = DistributedOptions.from_kwargs(options)
        self.utd_ratio = self.options.utd_ratio or synchronous_utd_ratio(model)
        self.collectors: list[Any] = []
        self.updaters: list[Any] = []
        self.stats = RunStats()
        self.summary: dict[str, float] = {}
        self.router: HGGGoalRouter | None = None
        self.actor_nodes: dict[str, str] = {}
        self._reset_state()

    def _reset_state(self) -> None:
        # Everything one learn() call builds up; a second call starts afresh.
        self.episode_steps = self._episode_steps() or self.options.collect_chunk_steps or 50
        self.chunk = self.options.collect_chunk_steps or self.episode_steps
        self.max_lag = self._max_lag()
        self.seed = self._seed()
        self._in_flight: dict[Any, int] = {}  # collect call -> collector index
        self.targets: TargetPipeline | None = None
        self._pids: dict[int, int] = {}
        self._unfinished = [0] * self.n_collectors
        self._failures = [0] * self.n_collectors  # consecutive failed calls; -1: given up
        self._stop = False
        self._train_log = TrainStats()
        self._n_updates_start = self.model._n_updates
        self._steps_start = max(self.model.learning_starts, self.model.num_timesteps)

    # ----------------------------------------------------------------- set-up and tear-down
    def _episode_steps(self) -> int | None:
        specs = self.model.env.get_attr("spec", indices=[0])  # type: ignore[union-attr]
        length = getattr(specs[0], "max_episode_steps", None)
        return int(length) if length else None

    def _max_lag(self) -> float:
        if self.options.max_utd_lag is not None:
            return self.options.max_utd_lag
        # Per collector: one chunk in flight and its unfinished episodes; plus one chunk waiting for its
        # gradient steps. Any smaller bound could leave every collector waiting for a learner that waits for data.
        envs = self.options.envs_per_collector
        unfinished = envs * (self.episode_steps - 1)
        return self.utd_ratio * (self.n_collectors * (unfinished + envs * self.chunk) + envs * self.chunk)

    def _seed(self) -> int:
        seed = self.options.seed if self.options.seed is not None else self.model.seed
        return int(np.random.randint(2**31 - 1)) if seed is None else int(seed)

    def _start_actors(self) -> None:
        model, options = self.model, self.options
        env_fn = options.env_fn or env_fn_from_vec_env(model.env)  # type: ignore[arg-type]
        if self.router is not None:
            probe = env_fn()
            wrapped = is_wrapped(probe, HGGGoalWrapper)
            probe.close()
            if not wrapped:
                raise ValueError("HGG is on (the model's env has an HGGGoalWrapper) but env_fn builds envs without one")
        spec = PolicySpec.of(model.policy)
        settings = AlgorithmView.settings_of(model)
        keep_infos = bool(getattr(model.replay_buffer, "copy_info_dict", False))
        common = dict(max_restarts=options.max_restarts, max_task_retries=options.max_task_retries)
        collector_class = ray.remote(Collector).options(num_cpus=options.actor_num_cpus, **common)
        self.collectors = [
            collector_class.remote(
                index,
                env_fn,
                options.envs_per_collector,
                spec,
                settings,
                model.action_noise,
                keep_infos,
                self.seed + 1000 * (index + 1),
            )
            for index in range(self.n_collectors)
        ]
        gpus = 1 if options.updater_device.startswith("cuda") else 0
        updater_class = ray.remote(BellmanUpdater).options(num_cpus=options.actor_num_cpus, num_gpus=gpus, **common)
        self.updaters = [updater_class.remote(spec, settings, options.updater_device) for _ in range(self.n_updaters)]
        if self.router is not None:
            self.router.targets = [(c, i) for c in self.collectors for i in range(options.envs_per_collector)]

    def _drain(self, timeout: float = 10.0) -> None:
        # Let the calls still running end (prefetched batches, a last chunk): killing an actor during a call makes
        # Ray log a retry that will never come.
        refs = list(self._in_flight) + (self.targets.pending_refs if self.targets else [])
        if refs:
            ray.wait(refs, num_returns=len(refs), timeout=timeout)

    def _stop_actors(self, wait: bool = True, timeout: float = 30.0) -> None:
        actors = self.collectors + self.updaters
        for actor in actors:
            ray.kill(actor, no_restart=True)
        # ray.kill only asks the GCS: a call sent straight to the worker can still be answered for a while, so wait
        # until each actor is gone and the caller's Ray has its CPUs back when learn() returns.
        deadline = time.monotonic() + (timeout if wait else 0.0)
        for actor in actors:
            while time.monotonic() < deadline:
                try:
                    ray.get(actor.ping.remote(), timeout=max(0.1, deadline - time.monotonic()))
                except (RayActorError, ray.exceptions.GetTimeoutError):
                    break
                time.sleep(0.05)
        self.collectors, self.updaters = [], []
        self._in_flight.clear()
        if self.targets is not None:
            self.targets.clear()

    # ----------------------------------------------------------------- the run
    def learn(self, total_timesteps: int, callback: MaybeCallback = None, progress_bar: bool = False) -> QTOpt:
        """
        Train until ``model.num_timesteps`` (env steps of whole episodes in the buffer) reaches ``total_timesteps``.

        :param total_timesteps: Env steps to add to the buffer (the last episodes may pass it by less than a chunk).
        :param callback: SB3 callback(s), run on the learner: ``on_training_start`` before any collection,
            ``on_step`` once per transition added to the buffer.
        :param progress_bar: Show SB3's progress bar.
        :return: The trained model (the same object).
        """
        check_total_timesteps(total_timesteps)  # before Ray and its actors start
        model, options = self.model, self.options
        self._reset_state()
        started_ray, original_env = False, model.env
        try:
            needed = options.actor_num_cpus * (self.n_collectors + self.n_updaters)
            started_ray = connect(
                self.ray_address, needed, options.num_cpus, options.ray_init_kwargs, options.ray_connect_timeout_s
            )
            if model.env.env_is_wrapped(HGGGoalWrapper)[0]:  # type: ignore[union-attr]
                self.router = HGGGoalRouter(model.env)  # type: ignore[arg-type]
                model.env = self.router
            total_timesteps, callback = model._setup_learn(
                total_timesteps, callback, options.reset_num_timesteps, options.tb_log_name, progress_bar
            )
            # Actors start (import torch, build envs) while the learner's callbacks run (PD data, pre-training).
            self._start_actors()
            callback.on_training_start({"run": self, "total_timesteps": total_timesteps}, globals())
            self._locate_actors()
            self._begin_online_phase()
            self._loop(total_timesteps, callback)
            if not self._stop:
                self._train(math.inf)  # the final ratio is exact: every due gradient step is done
            callback.on_training_end()
            self._dump()
            self.summary = self.stats.summary(self.utd_ratio, self._utd_achieved())
            self._drain()
        finally:
            self._stop_actors(wait=not started_ray)  # a Ray of our own is shut down next, actors and all
            model.env = original_env
            if started_ray:
                ray.shutdown()
        return model

    def _locate_actors(self) -> None:
        # Waits for every actor's constructor: a broken env or import fails here with the actor's traceback.
        handles = self.collectors + self.updaters
        names = [f"collector_{i}" for i in range(self.n_collectors)] + [f"updater_{i}" for i in range(self.n_updaters)]
        self.actor_nodes = dict(zip(names, ray.get([h.node_id.remote() for h in handles]), strict=True))
        for index, pid in enumerate(ray.get([c.pid.remote() for c in self.collectors])):
            self._pids[index] = pid

    def _begin_online_phase(self) -> None:
        model = self.model
        model.policy.set_training_mode(True)
        # Callbacks may have trained (offline pre-training) or loaded data: the ratio counts from here.
        self._n_updates_start = model._n_updates
        self._steps_start = max(model.learning_starts, model.num_timesteps)
        self.stats = RunStats()
        options = self.options
        self.targets = TargetPipeline(
            model,
            self.updaters,
            options.batches_in_flight,
            options.max_restarts,
            self.seed,
            self.stats,
            options.label_while_waiting,
        )
        self._publish_policy()
        self.targets.publish()

    def _loop(self, total_timesteps: int, callback: BaseCallback) -> None:
        model = self.model
        while not self._stop and model.num_timesteps < total_timesteps:
            harvested = self._harvest(callback, timeout=0.0)
            if self._stop or model.num_timesteps >= total_timesteps:
                break
            self._issue(total_timesteps)
            trained = self._train(STEPS_BETWEEN_HARVESTS)
            if not harvested and trained == 0:
                start = time.perf_counter()
                self._harvest(callback, timeout=1.0)
                self.stats.learner_wait_data_s += time.perf_counter() - start

    # ----------------------------------------------------------------- update-to-data ratio
    def _gradient_steps_done(self) -> int:
        return self.model._n_updates - self._n_updates_start

    def _gradient_steps_due(self, env_steps: float) -> int:
        return math.floor(self.utd_ratio * max(0.0, env_steps - self._steps_start))

    def _utd_achieved(self) -> float:
        eligible = self.model.num_timesteps - self._steps_start
        return self._gradient_steps_done() / eligible if eligible > 0 else 0.0

    def _in_flight_steps(self) -> int:
        return len(self._in_flight) * self.chunk * self.options.envs_per_collector

    # ----------------------------------------------------------------- collectors
    def _issue(self, total_timesteps: int) -> None:
        """Give idle collectors a chunk, as long as the learner is within ``max_lag`` of the ratio."""
        chunk_steps = self.chunk * self.options.envs_per_collector
        busy = set(self._in_flight.values())
        for index, collector in enumerate(self.collectors):
            if index in busy or self._failures[index] < 0:
                continue
            planned = self.model.num_timesteps + self._in_flight_steps()
            if planned >= total_timesteps:
                return
            # The most env steps the buffer can hold once everything given out has come back.
            reachable = planned + sum(self._unfinished) + chunk_steps
            lag = self._gradient_steps_due(reachable) - self._gradient_steps_done()
            caught_up = self._gradient_steps_due(self.model.num_timesteps) == self._gradient_steps_done()
            if lag > self.max_lag and not (caught_up and not self._in_flight):
                return  # the collectors wait for the learner (a max_lag below the default must not stall the run)
            random_actions = planned < self.model.learning_starts
            ref = collector.collect.remote(self.chunk, self._policy_version, [self._policy_ref], random_actions)
            self._in_flight[ref] = index

    def _harvest(self, callback: BaseCallback, timeout: float) -> bool:
        if not self._in_flight:
            return False
        refs = list(self._in_flight)
        ready, _ = ray.wait(refs, num_returns=1 if timeout > 0 else len(refs), timeout=timeout)
        for ref in ready:
            index = self._in_flight.pop(ref)
            try:
                result: CollectResult = ray.get(ref)
            except RayActorError:
                self._collector_failed(index)
                continue
            self._failures[index] = 0
            self._on_result(index, result, callback)
            if self._stop:
                break
        return bool(ready)

    def _collector_failed(self, index: int) -> None:
        # Ray restarts the actor (max_restarts) and retries its calls (max_task_retries); a call fails only when
        # retries ran out. The episodes in progress died with the process: nothing of them reached the buffer.
        self.stats.collector_failures += 1
        self._failures[index] += 1
        self._unfinished[index] = 0  # a restarted collector starts new episodes
        if self._failures[index] > self.options.max_restarts + 1 and self.options.max_restarts >= 0:
            self._failures[index] = -1  # given up: no more chunks for it
        if all(count < 0 for count in self._failures):
            raise RuntimeError("distributed.learn: every collector died more often than max_restarts allows")

    def _on_result(self, index: int, result: CollectResult, callback: BaseCallback) -> None:
        stats = self.stats
        if self._pids.get(index) not in (None, result.pid):
            stats.collector_restarts += 1
        self._pids[index] = result.pid
        self._unfinished[index] = result.n_unfinished
        stats.env_steps_collected += result.n_steps
        stats.collector_busy_s += result.busy_s
        stats.policy_staleness.append(self.model._n_updates - result.policy_version)
        for episode in result.episodes:
            self._add(episode, callback)

    def _add(self, episode: Episode, callback: BaseCallback) -> None:
        model = self.model
        if self.router is not None:
            self.router.record_episode(episode)  # before the buffer's episode-end hook runs HGG's update
        add_episode(model.replay_buffer, episode)  # type: ignore[arg-type]
        model._episode_num += 1
        model.ep_info_buffer.append({"r": episode.episode_return, "l": len(episode), "t": self.stats.wall_s()})  # type: ignore[union-attr]
        if episode.success is not None:
            model.ep_success_buffer.append(episode.success)  # type: ignore[union-attr]
        self.stats.episodes_added += 1
        self.stats.env_steps_added += len(episode)
        for t in range(len(episode)):
            model.num_timesteps += 1
            if self._stop:
                continue  # the whole episode is in the buffer: count it, but call no more callbacks
            callback.update_locals(
                {"run": self, "episode": episode, "dones": episode.dones[t : t + 1], "infos": [episode.infos[t]]}
            )
            if not callback.on_step():
                self._stop = True
        model._update_current_progress_remaining(model.num_timesteps, model._total_timesteps)
        if self.options.log_interval is not None and model._episode_num % self.options.log_interval == 0:
            self._dump()

    # ----------------------------------------------------------------- weights
    def _publish_policy(self) -> None:
        self._policy_ref = ray.put(policy_snapshot(self.model))
        self._policy_version = self.model._n_updates

    # ----------------------------------------------------------------- gradient steps
    def _train(self, max_steps: float) -> int:
        """Do the gradient steps the ratio allows now, at most ``max_steps``; return how many."""
        model, options = self.model, self.options
        due = self._gradient_steps_due(model.num_timesteps) - self._gradient_steps_done()
        n_steps = int(min(max_steps, due))
        if n_steps <= 0:
            return 0
        self.stats.utd_lag_max = max(self.stats.utd_lag_max, float(due))
        model._update_learning_rate(model.critic.optimizer)
        assert self.targets is not None
        for _ in range(n_steps):
            batch, target = self.targets.next()
            start = time.perf_counter()
            self._train_log.add(model.gradient_step(batch, target))
            self.stats.gradient_time_s += time.perf_counter() - start
            self.stats.gradient_steps += 1
            if model._n_updates % options.policy_sync_interval == 0:
                self._publish_policy()
            if model._n_updates % options.target_sync_interval == 0:
                self.targets.publish()
        return n_steps

    # ----------------------------------------------------------------- logs
    def _dump(self) -> None:
        due = self._gradient_steps_due(self.model.num_timesteps) - self._gradient_steps_done()
        self._train_log.record(self.model)
        self.stats.record(self.model.logger, self.utd_ratio, self._utd_achieved(), float(due))
        self.model.dump_logs()


def learn(
    model: QTOpt,
    total_timesteps: int,
    n_collectors: int = 1,
    n_bellman_updaters: int = 1,
    ray_address: str | None = None,
    callback: MaybeCallback = None,
    progress_bar: bool = False,
    **options: Any,
) -> QTOpt:
    """
    Train a QTOpt model with asynchronous collectors and Bellman updaters on Ray (QT-Opt's distributed design).

    The model is trained in place and returned; ``save()``, ``load()`` and ``predict()`` work afterwards as after
    ``model.learn()``. Design, guarantees and measurements: ``docs/guide/distributed.md``.

    :param model: A QTOpt model built with one env.
    :param total_timesteps: Env steps to add to the replay buffer.
    :param n_collectors: Collector actors (each with ``envs_per_collector`` envs).
    :param n_bellman_updaters: Bellman-updater actors (0: the learner computes the targets).
    :param ray_address: ``None`` starts an embedded local Ray (or uses one already initialised); ``"auto"`` or
        ``"ray://host:port"`` joins a cluster.
    :param callback: SB3 callback(s), run on the learner.
    :param progress_bar: Show SB3's progress bar.
    :param options: See :class:`~sb3_qtopt.distributed.options.DistributedOptions`.
    :return: The trained model.
    """
    run = DistributedRun(model, n_collectors, n_bellman_updaters, ray_address, **options)
    return run.learn(total_timesteps, callback=callback, progress_bar=progress_bar)
