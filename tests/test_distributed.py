"""Distributed QT-Opt on Ray: exact Bellman targets, update-to-data control, faults, callbacks, HGG, save/load."""

import copy
import math
import os
import re
import signal

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from conftest import TINY_NET
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure

from sb3_qtopt import (
    HGGCallback,
    HGGGoalWrapper,
    OfflinePretrainCallback,
    PDExpertCallback,
    QTOpt,
    SeededResetWrapper,
    distributed,
)
from sb3_qtopt.common.compat import missing_names
from sb3_qtopt.common.evaluation import success_rate
from sb3_qtopt.distributed.actors import BellmanUpdater
from sb3_qtopt.distributed.envs import SpecEnvFactory
from sb3_qtopt.distributed.ray_session import connect
from sb3_qtopt.distributed.weights import AlgorithmView, PolicySpec, batch_to, seeded_td_target, target_snapshot

ray = pytest.importorskip("ray")

FAST = dict(policy_kwargs=TINY_NET, batch_size=32, buffer_size=20_000, learning_starts=100, seed=0)


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    # One Ray for the module: its start-up (seconds) is paid once. Started as distributed.learn starts its own
    # (workers at the learner's priority), so that the tests also run beside other jobs.
    assert connect(None, 2, 2, {"log_to_driver": False})
    yield
    ray.shutdown()


def reach_model(**kwargs) -> QTOpt:
    return QTOpt("MultiInputPolicy", "PandaReach-v3", **{**FAST, **kwargs})


class Probe(BaseCallback):
    """Records what a test wants to see from inside a run (``self.locals["run"]`` is the DistributedRun)."""

    def __init__(self, at_step=None):
        super().__init__()
        self.at_step = at_step or {}
        self.n_steps = 0
        self.episodes = {}
        self.lags = []
        self.in_flight_at_start = None
        self.buffer_size_at_start = None

    def _on_training_start(self):
        run = self.locals["run"]
        self.in_flight_at_start = len(run._in_flight)
        self.buffer_size_at_start = self.model.replay_buffer.size()

    def _on_step(self):
        run = self.locals["run"]
        self.n_steps += 1
        self.episodes[id(self.locals["episode"])] = self.locals["episode"]
        self.lags.append((run._gradient_steps_due(self.num_timesteps) - run._gradient_steps_done(), run.max_lag))
        if self.num_timesteps in self.at_step:
            self.at_step.pop(self.num_timesteps)(run)
        return True


# Private names the learner calls (beyond sb3_qtopt.common.compat's list): an upgrade that drops one fails here.
LEARNER_PRIVATE_NAMES = (
    "stable_baselines3.common.off_policy_algorithm:OffPolicyAlgorithm._setup_learn",
    "stable_baselines3.common.base_class:BaseAlgorithm._update_current_progress_remaining",
    "sb3_qtopt.qtopt.qtopt:QTOpt._conservative_penalty",
    "sb3_qtopt.qtopt.qtopt:QTOpt._record_buffer_stats",
)


def test_private_names_used_by_the_learner_exist():
    assert missing_names(LEARNER_PRIVATE_NAMES) == []


def _fill_buffer(model: QTOpt, n_steps: int) -> None:
    model.learn(n_steps)  # synchronous: random actions until learning_starts, then a few updates


def test_gradient_step_equals_qtopt_train():
    # gradient_step is QTOpt.train's loop body with given targets: same batch, same noise -> same weights.
    model = reach_model(learning_starts=60, conservative_weight=0.5)
    _fill_buffer(model, 120)
    start = {k: v.clone() for k, v in model.policy.state_dict().items()}
    optimizer = copy.deepcopy(model.critic.optimizer.state_dict())  # Adam updates its state in place

    np.random.seed(1), th.manual_seed(2)
    model.train(1, model.batch_size)
    expected = {k: v.clone() for k, v in model.policy.state_dict().items()}

    model.policy.load_state_dict(start)
    model.critic.optimizer.load_state_dict(optimizer)
    model._n_updates -= 1
    np.random.seed(1), th.manual_seed(2)
    batch = model.replay_buffer.sample(model.batch_size)
    model.gradient_step(batch, model.td_target(batch))
    for name, value in model.policy.state_dict().items():
        assert th.equal(value, expected[name]), name
    assert not th.equal(expected["critic.qf0.0.weight"], start["critic.qf0.0.weight"])


def test_updater_targets_equal_td_target():
    model = reach_model(learning_starts=60, lagged_target_interval=7, target_bounds=(-20.0, 0.0))
    _fill_buffer(model, 150)  # 90 updates: online, Polyak and lagged nets all differ
    assert not th.equal(model.critic_target.qf0[0].weight, model.critic_lagged.qf0[0].weight)
    batch, seed = model.replay_buffer.sample(model.batch_size), 12345
    expected = seeded_td_target(model, batch, seed)

    updater = ray.remote(BellmanUpdater).remote(PolicySpec.of(model.policy), AlgorithmView.settings_of(model))
    snapshot = ray.put(target_snapshot(model))
    slim = batch_to(batch, "cpu", slim=True)
    target, version, _ = ray.get(updater.targets.remote(slim, seed, 5, [snapshot]))
    assert version == 5
    assert th.equal(target, expected)
    # The comparison can fail: other CEM noise, or another snapshot, gives other targets.
    other_seed, _, _ = ray.get(updater.targets.remote(slim, seed + 1, 5, [snapshot]))
    assert not th.equal(other_seed, expected)
    model.train(5, model.batch_size)
    newer, _, _ = ray.get(updater.targets.remote(slim, seed, 6, [ray.put(target_snapshot(model))]))
    assert not th.equal(newer, expected)
    assert th.equal(newer, seeded_td_target(model, batch, seed))
    ray.kill(updater)


def _minor_page_faults(pid: int) -> int:
    with open(f"/proc/{pid}/stat") as stat:
        return int(stat.read().rsplit(")", 1)[1].split()[7])  # field 10, counted after the command name


def _default_heap_updater() -> type:
    """:return: A Bellman updater that leaves glibc's adaptive heap thresholds alone (defined here so Ray pickles it
    by value: the workers cannot import the test module)."""

    class DefaultHeapUpdater(BellmanUpdater):
        def __init__(self, *args, **kwargs):
            import sb3_qtopt.distributed.actors as actors

            actors.keep_freed_heap = lambda: False  # only in this actor's own process
            super().__init__(*args, **kwargs)

    return DefaultHeapUpdater


def _faults_per_batch(updater_class, model, batches, snapshot, n_batches=20) -> float:
    updater = ray.remote(updater_class).remote(PolicySpec.of(model.policy), AlgorithmView.settings_of(model))
    pid = ray.get(updater.pid.remote())
    for seed in range(3):
        ray.get(updater.targets.remote(batches[seed], seed, 0, [snapshot]))
    before = _minor_page_faults(pid)
    for seed in range(n_batches):
        ray.get(updater.targets.remote(batches[seed % len(batches)], seed, 0, [snapshot]))
    faults = (_minor_page_faults(pid) - before) / n_batches
    ray.kill(updater)
    return faults


@pytest.mark.skipif(not os.path.exists("/proc/self/stat"), reason="reads page faults from /proc (Linux)")
def test_updater_keeps_its_heap_between_batches():
    # With glibc's adaptive thresholds a Ray actor gave the heap back after every batch of 256 x 16 candidates and
    # faulted it in again. The actors fix the thresholds (keep_freed_heap); measured against an actor without the fix
    # in the same run, since the absolute count depends on the machine (CI saw 600 per batch with the fix).
    model = reach_model(policy_kwargs=dict(net_arch=[256, 256]), batch_size=256, learning_starts=200)
    _fill_buffer(model, 120)
    snapshot = ray.put(target_snapshot(model))
    batches = [ray.put(batch_to(model.replay_buffer.sample(256), "cpu", slim=True)) for _ in range(4)]
    # The fewest of two measurements each, interleaved: one run of the fixed actor beside a burst of other work
    # once measured above half the default's (a CI machine is shared too).
    default_class = _default_heap_updater()
    measured = [
        (
            _faults_per_batch(BellmanUpdater, model, batches, snapshot),
            _faults_per_batch(default_class, model, batches, snapshot),
        )
        for _ in range(2)
    ]
    fixed, default = (min(values) for values in zip(*measured, strict=True))
    print(f"minor page faults per batch: {fixed:.0f} with the fix, {default:.0f} without")
    assert fixed < default / 2, (fixed, default)


@pytest.mark.parametrize("label_while_waiting", [True, False])
def test_learner_labels_batches_while_the_updater_is_busy(label_while_waiting):
    from sb3_qtopt.distributed.stats import RunStats
    from sb3_qtopt.distributed.targets import TargetPipeline

    # Defined here, not at module level: Ray's workers cannot import the test module.
    class SlowUpdater:
        """A Bellman updater that takes ``delay_s`` per batch (a busy updater on a loaded machine)."""

        def __init__(self, spec, settings, delay_s):
            self.updater = BellmanUpdater(spec, settings)
            self.delay_s = delay_s

        def ready(self):
            return True

        def targets(self, batch, seed, version, snapshot):
            import time

            time.sleep(self.delay_s)
            return self.updater.targets(batch, seed, version, snapshot)

    model = reach_model(learning_starts=60)
    _fill_buffer(model, 150)
    updater = ray.remote(SlowUpdater).remote(PolicySpec.of(model.policy), AlgorithmView.settings_of(model), 3.0)
    assert ray.get(updater.ready.remote())  # started: the delays below are the updater's, not its start-up
    stats = RunStats()
    pipeline = TargetPipeline(model, [updater], 1, 3, 0, stats, label_while_waiting=label_while_waiting)
    pipeline.publish()
    batches = [pipeline.next() for _ in range(3)]
    if label_while_waiting:
        # The updater's first batch is 3 s away: the learner labelled three batches itself and kept it waiting.
        assert stats.local_targets == 3 and stats.learner_wait_targets_s == 0.0
        assert len(pipeline.pending_refs) == 1
    else:
        assert stats.local_targets == 0 and stats.learner_wait_targets_s >= 2 * 3.0
    assert stats.updater_failures == 0
    assert all(target.shape == (model.batch_size, 1) and th.isfinite(target).all() for _, target in batches)
    ray.kill(updater)


def test_bad_arguments_fail_before_any_actor_starts():
    with pytest.raises(TypeError, match="unknown distributed option"):
        distributed.DistributedRun(reach_model(), chunk=5)
    with pytest.raises(TypeError, match="label_while_waiting"):
        distributed.DistributedRun(reach_model(), label_while_waiting="yes")
    with pytest.raises(ValueError, match="one env"):
        distributed.DistributedRun(QTOpt("MultiInputPolicy", make_vec_env("PandaReach-v3", n_envs=2), **FAST))
    with pytest.raises(ValueError, match="utd_ratio"):
        distributed.DistributedRun(reach_model(train_freq=(1, "episode")))
    assert distributed.DistributedRun(reach_model(train_freq=(1, "episode")), utd_ratio=0.5).utd_ratio == 0.5
    assert distributed.DistributedRun(reach_model(train_freq=4, gradient_steps=2)).utd_ratio == 0.5


class StubCollector:
    """Stands for a collector actor: records the chunks it is given."""

    def __init__(self):
        self.chunks = []
        self.collect = self

    def remote(self, *args):
        self.chunks.append(args)
        return object()


@pytest.mark.parametrize("max_utd_lag", [None, 10.0])
def test_collectors_wait_for_a_learner_behind_the_ratio(max_utd_lag):
    model = reach_model()
    run = distributed.DistributedRun(model, n_collectors=2, max_utd_lag=max_utd_lag)
    run.collectors = [StubCollector(), StubCollector()]
    run._policy_version, run._policy_ref = 0, None
    model.num_timesteps = 1000  # 900 gradient steps due, none done
    run._issue(total_timesteps=10_000)
    assert not run._in_flight, "a chunk was given out while the learner is 900 steps behind"
    model._n_updates = 890
    run._issue(total_timesteps=10_000)
    assert len(run._in_flight) == (2 if max_utd_lag is None else 0)
    if max_utd_lag is not None:
        # Caught up with nothing in flight: a bound below the default must not stall the run.
        model._n_updates = 900
        run._issue(total_timesteps=10_000)
        assert len(run._in_flight) == 1


def test_collector_env_rebuilt_from_spec():
    venv = make_vec_env("PandaReach-v3", wrapper_class=lambda env: HGGGoalWrapper(SeededResetWrapper(env)))
    env = SpecEnvFactory(venv.get_attr("spec")[0])()
    chain = []
    while hasattr(env, "env"):
        chain.append(env)
        env = env.env
    # SB3's Monitor is left out; rl-zoo3, once imported, replaces gymnasium's TimeLimit by a subclass.
    assert [type(wrapper).__name__ for wrapper in chain[:2]] == ["HGGGoalWrapper", "SeededResetWrapper"]
    assert isinstance(chain[2], gym.wrappers.TimeLimit)


@pytest.mark.slow
def test_run_holds_utd_ratio_logs_and_survives_save_load(tmp_path):
    model = reach_model(train_freq=2, gradient_steps=1)
    model.set_logger(configure(str(tmp_path / "log"), ["csv"]))
    probe = Probe()
    distributed.learn(model, 400, callback=probe, collect_chunk_steps=25)

    assert 400 <= model.num_timesteps < 450 and probe.n_steps == model.num_timesteps
    assert model.replay_buffer.size() == model.num_timesteps
    # Never ahead of the data, never further behind than the stated bound; exact at the end.
    assert all(0 <= lag <= bound for lag, bound in probe.lags)
    assert max(lag for lag, _ in probe.lags) > 0  # the bound is tested, not idle
    assert model._n_updates == math.floor(0.5 * (model.num_timesteps - model.learning_starts))
    log = np.genfromtxt(tmp_path / "log" / "progress.csv", delimiter=",", names=True, deletechars="")
    assert log["distributed/utd_ratio"][-1] == pytest.approx(0.5, abs=0.01)
    assert log["distributed/target_staleness_max"][-1] >= 1  # targets came from snapshots
    assert np.all(log["distributed/env_steps_per_s"] > 0) and np.all(log["distributed/gradient_steps_per_s"][1:] > 0)
    # The learner logs the same train/ keys as QTOpt.train (one TrainStats for both)
    assert np.isfinite(log["train/critic_loss"][-1]) and log["train/target_q_mean"][-1] <= 0.0

    obs = model.get_env().reset()
    action, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "buffer")
    loaded = QTOpt.load(tmp_path / "model", env=model.get_env())
    assert loaded.num_timesteps == model.num_timesteps and loaded._n_updates == model._n_updates
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], action)
    # A stopped learner resumes from its checkpoint: the step and update counters go on.
    loaded.load_replay_buffer(tmp_path / "buffer")
    steps, updates = loaded.num_timesteps, loaded._n_updates
    distributed.learn(loaded, 60, reset_num_timesteps=False)
    assert loaded.num_timesteps >= steps + 60 and loaded.replay_buffer.size() == loaded.num_timesteps
    assert loaded._n_updates == updates + math.floor(0.5 * (loaded.num_timesteps - steps))


@pytest.mark.slow
def test_dead_collector_and_updater_are_restarted_and_no_transition_is_lost():
    model = reach_model(buffer_size=5_000)
    seen = {}

    def kill_collector(run):
        seen["collector_pid"] = run._pids[0]
        os.kill(run._pids[0], signal.SIGKILL)

    def kill_updater(run):
        seen["updater_pid"] = ray.get(run.updaters[0].pid.remote())
        os.kill(seen["updater_pid"], signal.SIGKILL)

    def look(run):
        seen["updater_pid_after"] = ray.get(run.updaters[0].pid.remote())

    probe = Probe(at_step={150: kill_collector, 250: kill_updater, 450: look})
    run = distributed.DistributedRun(model)
    run.learn(550, callback=probe)

    assert run.stats.collector_restarts + run.stats.collector_failures >= 1
    assert run._pids[0] != seen["collector_pid"]
    assert seen["updater_pid_after"] != seen["updater_pid"]
    buffer = model.replay_buffer
    # Every transition that reached the learner is in the buffer, and only whole episodes.
    assert buffer.size() == probe.n_steps == model.num_timesteps == sum(len(e) for e in probe.episodes.values())
    lengths = buffer.ep_length[: buffer.size(), 0]
    assert np.all(lengths > 0)
    starts = np.unique(buffer.ep_start[: buffer.size(), 0])
    assert len(starts) == len(probe.episodes) == run.stats.episodes_added
    last_rows = [start + buffer.ep_length[start, 0] - 1 for start in starts]
    assert np.all(buffer.dones[last_rows, 0] + buffer.timeouts[last_rows, 0] > 0)
    assert model._n_updates == model.num_timesteps - model.learning_starts


@pytest.mark.slow
def test_ctrl_c_stops_every_actor_and_keeps_the_callers_ray():
    model = reach_model()
    actors = []

    def interrupt(run):
        actors.extend(run.collectors + run.updaters)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        distributed.learn(model, 1000, n_collectors=2, n_bellman_updaters=0, callback=Probe({60: interrupt}))
    assert len(actors) == 2 and ray.is_initialized()
    for actor in actors:
        with pytest.raises(ray.exceptions.RayActorError):
            ray.get(actor.ping.remote(), timeout=30)


@pytest.mark.slow
def test_callbacks_run_on_learner_before_collection():
    # PD data and offline pre-training happen in on_training_start, before any collector steps.
    model = reach_model(learning_starts=0)
    probe = Probe()
    callbacks = CallbackList([PDExpertCallback(n_offline_steps=200, seed=0), OfflinePretrainCallback(30), probe])
    distributed.learn(model, 200, callback=callbacks)
    assert probe.in_flight_at_start == 0 and probe.buffer_size_at_start == 200
    assert model.replay_buffer.size() == 200 + model.num_timesteps
    assert model.replay_buffer.offline_markers[:200, 0].all() and not model.replay_buffer.offline_markers[200:, 0].any()
    assert model._n_updates == 30 + model.num_timesteps


@pytest.mark.slow
def test_hgg_goals_chosen_by_learner_reach_collector_envs():
    env = make_vec_env("PandaReach-v3", seed=0, wrapper_class=lambda e: HGGGoalWrapper(SeededResetWrapper(e)))
    model = QTOpt("MultiInputPolicy", env, **FAST)
    hgg = HGGCallback(pool_size=4, n_tasks=2, update_interval=2)
    probe = Probe()
    run = distributed.DistributedRun(model, envs_per_collector=2)
    run.learn(300, callback=CallbackList([hgg, probe]))

    assert hgg.n_updates >= 2 and run.router.n_goal_updates == hgg.n_updates
    sent = np.concatenate(run.router.sent_goals)
    with_hgg = [e for e in probe.episodes.values() if e.hgg_goal]
    assert with_hgg, "no collector episode used an HGG goal"
    for episode in with_hgg:
        goal = episode.observations["desired_goal"][0]
        assert np.isclose(sent, goal, atol=1e-6).all(axis=1).any()
    # The tasks HGG matches against are the collectors' real ones.
    assert len(run.router.tasks) == len(probe.episodes)


@pytest.mark.slow
def test_zoo_cli_trains_and_saves_like_the_zoo(tmp_path):
    from sb3_qtopt.distributed.train import main

    main(["--env", "PandaReach-v3", "-n", "300", "-f", str(tmp_path), "--seed", "0", "--verbose", "0"])
    saved = tmp_path / "qtopt" / "PandaReach-v3_1" / "PandaReach-v3.zip"
    model = QTOpt.load(saved, env=make_vec_env("PandaReach-v3", wrapper_class=SeededResetWrapper))
    assert model.num_timesteps >= 300 and model._n_updates == model.num_timesteps - model.learning_starts
    assert model.policy.net_arch == [64, 64]  # the yml's PandaReach-v3 entry


@pytest.mark.slow
def test_panda_reach_learns_distributed():
    model = QTOpt(
        "MultiInputPolicy",
        "PandaReach-v3",
        buffer_size=100_000,
        batch_size=256,
        learning_starts=200,
        tau=0.05,
        lagged_target_interval=500,
        policy_kwargs=dict(net_arch=[64, 64]),
        seed=0,
    )
    run = distributed.DistributedRun(model, n_collectors=1, n_bellman_updaters=1)
    run.learn(3000)
    assert run.summary["utd_ratio"] == pytest.approx(1.0, abs=1e-3)
    assert success_rate(model, "PandaReach-v3", n_episodes=30) >= 0.9


def test_actors_ask_ray_without_its_deprecation_warning():
    # Ray's was_current_actor_reconstructed reads its own deprecated actor_id: a warning in every collector.
    @ray.remote(num_cpus=0)
    class Asker:
        def ask(self):
            import warnings

            from sb3_qtopt.distributed.actors import _was_restarted

            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                restarted = _was_restarted()
            return restarted, [str(warning.message) for warning in caught]

    asker = Asker.remote()
    assert ray.get(asker.ask.remote()) == (False, [])
    ray.kill(asker)


def test_progress_lines_of_a_distributed_run(capsys):
    # Output not a terminal (captured, as in a log file): lines instead of a bar that shows nothing until the end.
    distributed.learn(reach_model(), 150, n_collectors=1, n_bellman_updaters=0, progress_bar=True, log_interval=None)
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("training:")]
    assert lines[0] == "training:   0% 0/150 steps", lines
    # Whole episodes reach the buffer: the run may end a few steps past its total.
    assert re.fullmatch(r"training: 1\d\d% 1[5-9]\d/150 steps in \d+ s \([\d.]+ steps/s\)", lines[-1]), lines
