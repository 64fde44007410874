"""
rl-zoo3 integration, tested on the installed package (``pip install -e .`` or ``pip install .``).

The end-to-end tests run the zoo's own entry points (``python -m rl_zoo3.train`` etc.) in subprocesses,
exactly as a user would, with tiny settings: a few hundred steps on PandaReach-v3 with small nets,
batches and CEM searches.
"""

import argparse
import inspect
import json
import os
import pickle
import shutil
import subprocess
import sys
import threading
import zipfile
from pathlib import Path

import gymnasium as gym
import optuna
import pytest
import yaml
from stable_baselines3.common.buffers import DictReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv

import zoo_plugin
from sb3_qtopt import HGGCallback, HGGGoalWrapper, OfflinePretrainCallback, PDExpertCallback, QTOpt
from sb3_qtopt.buffers import EnergyDynamicBuffer, HerHggReplayBuffer
from zoo_plugin.recipes import ZOO_KEYS
from zoo_plugin.registration import HerBufferName, eval_namespace, merge_kwargs_value
from zoo_plugin.sampler import (
    HGG_PARAMS,
    buffer_init_parameters,
    convert_qtopt_params,
    merge_callback_kwargs,
    sample_qtopt_params,
    sampled_buffer_params,
    sampled_callback_params,
)

ENV_ID = "PandaReach-v3"
# Small enough for a few hundred CPU steps in seconds; values are evaluated by rl-zoo3's StoreDict.
TINY_PARAMS = [
    "learning_starts:50",
    "buffer_size:2000",
    "batch_size:32",
    "policy_kwargs:dict(net_arch=[16])",
    "cem_samples:8",
    "cem_elites:2",
    "target_cem_samples:8",
    "target_cem_elites:2",
]
HEAVY_MODULES = ("torch", "rl_zoo3", "sb3_qtopt", "stable_baselines3", "optuna", "gymnasium", "numpy")


def zoo_env() -> dict[str, str]:
    env = dict(os.environ)
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    return env


def run_zoo(script: str, *args: str, cwd: Path, timeout: float = 240) -> subprocess.CompletedProcess:
    """
    Run ``python -m rl_zoo3.<script> *args`` and fail with its output when it fails.

    :return: The completed process (stdout and stderr merged in ``stdout``).
    """
    command = [sys.executable, "-m", f"rl_zoo3.{script}", *args]
    result = subprocess.run(
        command, cwd=cwd, env=zoo_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=timeout
    )
    assert result.returncode == 0, f"{' '.join(command)} failed:\n{result.stdout[-6000:]}"
    assert "could not register QT-Opt" not in result.stdout, result.stdout[-6000:]
    return result


def optimize_args(storage: str, study_name: str, n_trials: int) -> list[str]:
    return [
        "--algo",
        "qtopt",
        "--env",
        ENV_ID,
        "-optimize",
        "--n-trials",
        str(n_trials),
        "--n-jobs",
        "1",
        "--sampler",
        "tpe",
        "--pruner",
        "median",
        "--storage",
        storage,
        "--study-name",
        study_name,
        "-n",
        "100",
        "--n-evaluations",
        "1",
        "--eval-episodes",
        "1",
        "--no-optim-plots",
        "-params",
        "learning_starts:50",
        "buffer_size:2000",
        "target_cem_samples:8",
        "target_cem_elites:2",
    ]


# ------------------------------------------------------------------------------------------- start-up
def test_startup_imports_nothing_heavy():
    code = (
        "import json, sys; "
        "print(json.dumps({'modules': sorted(sys.modules), "
        "'hook': any(getattr(f, 'sb3_qtopt_zoo_hook', False) for f in sys.meta_path)}))"
    )
    result = subprocess.run([sys.executable, "-c", code], env=zoo_env(), capture_output=True, text=True, check=True)
    state = json.loads(result.stdout)
    assert state["hook"], "the sb3_qtopt_zoo.pth start-up hook is not installed (pip install -e .)"
    heavy = [name for name in state["modules"] if name.split(".")[0] in HEAVY_MODULES]
    assert heavy == []


@pytest.mark.slow
def test_late_register_patches_loaded_modules():
    # Without the start-up hook (removed here), zoo_plugin.register() must patch what is already imported.
    code = (
        "import zoo_plugin, zoo_plugin._hook as hook; hook.uninstall(); "
        "import rl_zoo3, rl_zoo3.exp_manager; assert 'qtopt' not in rl_zoo3.ALGOS; "
        "zoo_plugin.register(); zoo_plugin.register(); "
        "from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER; "
        "assert rl_zoo3.ALGOS['qtopt'].__name__ == 'QTOpt'; "
        "assert 'qtopt' in HYPERPARAMS_SAMPLER and 'qtopt' in HYPERPARAMS_CONVERTER; "
        "assert rl_zoo3.get_saved_hyperparams is rl_zoo3.utils.get_saved_hyperparams; "
        "assert rl_zoo3.get_saved_hyperparams.__wrapped__.__module__ == 'rl_zoo3.utils'; "
        "assert 'HerHggReplayBuffer' in vars(rl_zoo3.exp_manager)"
    )
    result = subprocess.run([sys.executable, "-c", code], env=zoo_env(), capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stderr[-6000:]


@pytest.mark.slow
def test_help_lists_qtopt(tmp_path):
    result = run_zoo("train", "--help", cwd=tmp_path)
    choices = result.stdout.split("--algo {", 1)[1].split("}", 1)[0].split(",")
    assert "qtopt" in choices


# --------------------------------------------------------------------------- train / enjoy / video / resume
@pytest.fixture(scope="module")
def trained_run(tmp_path_factory) -> Path:
    """A tiny QT-Opt run on PandaReach-v3 with the default hyperparameter file and its replay buffer."""
    workdir = tmp_path_factory.mktemp("zoo_train")
    result = run_zoo(
        "train",
        *("--algo", "qtopt", "--env", ENV_ID, "-n", "300", "--eval-freq", "-1", "--seed", "0", "-f", "logs"),
        "--save-replay-buffer",
        "-params",
        *TINY_PARAMS,
        cwd=workdir,
    )
    # Our file, found without -conf (rl-zoo3 would look for rl_zoo3/hyperparams/qtopt.yml).
    assert f"Loading hyperparameters from: {zoo_plugin.default_hyperparams_file()}" in result.stdout
    run_dir = workdir / "logs" / "qtopt" / f"{ENV_ID}_1"
    assert (run_dir / f"{ENV_ID}.zip").is_file()
    assert (run_dir / "replay_buffer.pkl").is_file()
    return workdir


@pytest.mark.slow
def test_enjoy_loads_trained_model(trained_run):
    result = run_zoo("enjoy", "--algo", "qtopt", "--env", ENV_ID, "-f", "logs", "--no-render", "-n", "50", cwd=trained_run)
    assert "Episode Length" in result.stdout


@pytest.mark.slow
def test_record_video_headless(trained_run, tmp_path):
    run_zoo("record_video", "--algo", "qtopt", "--env", ENV_ID, "-f", "logs", "-n", "5", "-o", str(tmp_path), cwd=trained_run)
    assert list(tmp_path.glob("*.mp4"))


@pytest.mark.slow
def test_resume_with_replay_buffer(trained_run):
    first = trained_run / "logs" / "qtopt" / f"{ENV_ID}_1"
    result = run_zoo(
        "train",
        *("--algo", "qtopt", "--env", ENV_ID, "-n", "100", "--eval-freq", "-1", "-f", "logs"),
        *("-i", str(first / f"{ENV_ID}.zip"), "--save-replay-buffer"),
        cwd=trained_run,
    )
    assert "Loading pretrained agent" in result.stdout
    assert "Loading replay buffer" in result.stdout
    with open(trained_run / "logs" / "qtopt" / f"{ENV_ID}_2" / "replay_buffer.pkl", "rb") as file:
        buffer = pickle.load(file)
    assert isinstance(buffer, HerHggReplayBuffer)
    # The 300 saved transitions plus the 100 of the resumed run.
    assert buffer.size() == 400


# -------------------------------------------------------------------------------------------- optimize
@pytest.fixture(scope="module")
def optimized_study(tmp_path_factory) -> tuple[Path, str, str]:
    """Two tiny trials stored in SQLite."""
    workdir = tmp_path_factory.mktemp("zoo_optimize")
    storage, study_name = f"sqlite:///{workdir / 'qtopt.db'}", "qtopt-test"
    run_zoo("train", *optimize_args(storage, study_name, n_trials=2), "-f", "logs", cwd=workdir)
    return workdir, storage, study_name


@pytest.mark.slow
def test_optimize_runs_two_trials(optimized_study):
    _, storage, study_name = optimized_study
    study = optuna.load_study(study_name=study_name, storage=storage)
    assert len(study.trials) == 2
    assert all(trial.state.is_finished() for trial in study.trials)
    params = study.trials[0].params
    assert {"learning_rate", "cem_samples", "cem_elite_fraction", "cem_iterations", "exploration_epsilon"} <= set(params)
    # Reach's HerHggReplayBuffer: HER parameters are searched, HGG ones not (no HGGCallback configured).
    assert {"n_sampled_goal", "goal_selection_strategy"} <= set(params)
    assert "hgg_c" not in params


@pytest.mark.slow
def test_trial_id_loads_into_custom_conf(optimized_study):
    workdir, storage, study_name = optimized_study
    conf = workdir / "custom.yml"
    conf.write_text(
        f"{ENV_ID}:\n"
        "  n_timesteps: 80\n"
        "  policy: 'MultiInputPolicy'\n"
        "  learning_starts: 50\n"
        # Not below the largest sampled batch_size (2^10): QTOpt rejects a batch larger than its buffer.
        "  buffer_size: 2000\n"
        "  lagged_target_interval: 123\n"
        "  target_cem_samples: 8\n"
        "  target_cem_elites: 2\n"
        "  replay_buffer_class: HerHggReplayBuffer\n"
        '  replay_buffer_kwargs: "dict(n_sampled_goal=4, copy_info_dict=True)"\n'
    )
    result = run_zoo(
        "train",
        *("--algo", "qtopt", "--env", ENV_ID, "--eval-freq", "-1", "-f", "logs_trial", "-conf", str(conf)),
        # Trial 0 on purpose: rl-zoo3 alone ignores ``--trial-id 0`` (it tests the id's truthiness).
        *("--storage", storage, "--study-name", study_name, "--trial-id", "0"),
        cwd=workdir,
    )
    assert f"Loading hyperparameters from: {conf}" in result.stdout
    assert "Loading from Optuna study..." in result.stdout
    trial = optuna.load_study(study_name=study_name, storage=storage).trials[0]
    with open(workdir / "logs_trial" / "qtopt" / f"{ENV_ID}_1" / ENV_ID / "config.yml") as file:
        config = dict(yaml.load(file, Loader=yaml.UnsafeLoader))
    assert config["lagged_target_interval"] == 123
    assert config["gamma"] == pytest.approx(1 - trial.params["one_minus_gamma"])
    assert config["batch_size"] == 2 ** trial.params["batch_size_pow"]
    # The trial's HER values are merged into the configured kwargs instead of replacing them.
    buffer_kwargs = eval(config["replay_buffer_kwargs"], {"dict": dict})
    assert buffer_kwargs["copy_info_dict"] is True
    assert buffer_kwargs["n_sampled_goal"] == trial.params["n_sampled_goal"]


@pytest.mark.slow
def test_optimize_and_trial_id_give_hgg_values_to_callback(tmp_path):
    """PandaPush-v3 with HGG as a callback: a trial searches hgg_c / hgg_L, and --trial-id trains with them."""
    conf = tmp_path / "push.yml"
    # TINY_PARAMS in a file: -params callback:... would win over the study's values with --trial-id.
    conf.write_text(
        "PandaPush-v3:\n"
        "  n_timesteps: 150\n"
        "  policy: 'MultiInputPolicy'\n"
        "  learning_starts: 50\n"
        "  buffer_size: 2000\n"
        "  batch_size: 32\n"
        "  policy_kwargs: 'dict(net_arch=[16])'\n"
        "  cem_samples: 8\n"
        "  cem_elites: 2\n"
        "  target_cem_samples: 8\n"
        "  target_cem_elites: 2\n"
        "  env_wrapper: [sb3_qtopt.SeededResetWrapper, sb3_qtopt.HGGGoalWrapper]\n"
        "  replay_buffer_class: HerHggReplayBuffer\n"
        # A goal update after two episodes.
        "  callback:\n"
        "    - sb3_qtopt.HGGCallback: {c: 3.0, lipschitz: 5.0, pool_size: 2, n_tasks: 2, verbose: 1}\n"
    )
    storage, study_name = f"sqlite:///{tmp_path / 'push.db'}", "push"
    common = ("--algo", "qtopt", "--env", "PandaPush-v3", "-conf", str(conf), "--storage", storage, "--study-name", study_name)
    result = run_zoo(
        "train",
        *common,
        *("-optimize", "--n-trials", "1", "--n-jobs", "1", "--sampler", "random", "--n-evaluations", "1"),
        *("--eval-episodes", "1", "--no-optim-plots", "-f", "logs"),
        cwd=tmp_path,
    )
    assert "did not reach" not in result.stdout
    assert "HGG update" in result.stdout  # the trial's HGGCallback ran (verbose=1 from the configured entry)
    (trial,) = optuna.load_study(study_name=study_name, storage=storage).trials
    assert {"hgg_c", "hgg_L", "n_sampled_goal"} <= set(trial.params)

    result = run_zoo("train", *common, "--trial-id", "0", "--eval-freq", "-1", "-f", "logs_trial", cwd=tmp_path)
    assert "HGG update" in result.stdout
    with open(tmp_path / "logs_trial" / "qtopt" / "PandaPush-v3_1" / "PandaPush-v3" / "config.yml") as file:
        config = dict(yaml.load(file, Loader=yaml.UnsafeLoader))
    assert config["callback"] == [
        {
            "sb3_qtopt.HGGCallback": {
                "c": trial.params["hgg_c"],
                "lipschitz": trial.params["hgg_L"],
                "pool_size": 2,
                "n_tasks": 2,
                "verbose": 1,
            }
        }
    ]


@pytest.mark.slow
def test_concurrent_workers_share_study(tmp_path):
    storage, study_name = f"sqlite:///{tmp_path / 'shared.db'}", "qtopt-shared"
    commands = [
        [sys.executable, "-m", "rl_zoo3.train", *optimize_args(storage, study_name, n_trials=1), "-f", f"logs_{worker}"]
        for worker in range(2)
    ]
    # Started together on a fresh database: both create the schema and the study at the same time.
    workers = [
        subprocess.Popen(command, cwd=tmp_path, env=zoo_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        for command in commands
    ]
    outputs = [worker.communicate(timeout=300)[0] for worker in workers]
    for worker, output in zip(workers, outputs, strict=True):
        assert worker.returncode == 0, output[-6000:]
    study = optuna.load_study(study_name=study_name, storage=storage)
    assert len(study.trials) == 2
    assert all(trial.state.is_finished() for trial in study.trials)


# -------------------------------------------------------------------------------------------- packaging
@pytest.mark.slow
def test_wheel_ships_hook_and_hyperparams(tmp_path):
    """The regular wheel holds the .pth at its root (so RECORD lists it and uninstall removes it) and the yml."""
    # Built without isolation (offline, fast): needs setuptools' own bdist_wheel (70.1+) or the wheel package.
    setuptools = pytest.importorskip("setuptools")
    if tuple(int(part) for part in setuptools.__version__.split(".")[:2]) < (70, 1):
        pytest.importorskip("wheel")
    root = Path(__file__).resolve().parents[1]
    source = tmp_path / "src"
    # A copy, so that the in-tree build leaves no build/ or egg-info in the checkout.
    shutil.copytree(
        root,
        source,
        ignore=shutil.ignore_patterns(
            ".git", "build", "dist", "logs", "checkpoints", "*.egg-info", "__pycache__", ".*_cache", "*.db"
        ),
    )
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path), str(source)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    (wheel_path,) = tmp_path.glob("sb3_qtopt-*.whl")
    with zipfile.ZipFile(wheel_path) as wheel:
        names = set(wheel.namelist())
        record = next(name for name in names if name.endswith(".dist-info/RECORD"))
        recorded = wheel.read(record).decode()
        pth = wheel.read("sb3_qtopt_zoo.pth").decode()
    assert {"zoo_plugin/hyperparams/qtopt.yml", "zoo_plugin/hyperparams/qtopt_paper.yml"} <= names
    assert "sb3_qtopt_zoo.pth," in recorded
    assert pth.startswith("import zoo_plugin._hook")
    # Installed from the wheel, the recipes (quickstart, benchmarks) are read from the copy inside the package.
    installed = tmp_path / "site"
    with zipfile.ZipFile(wheel_path) as wheel:
        wheel.extractall(installed)
    script = "from zoo_plugin.recipes import read_entry; import zoo_plugin; read_entry('PandaReach-v3'); "
    script += "print(zoo_plugin.hyperparams_file('qtopt.yml'))"
    found = subprocess.run(
        [sys.executable, "-c", script],
        env={**zoo_env(), "PYTHONPATH": str(installed)},
        cwd=tmp_path,
        check=True,
        capture_output=True,
        text=True,
        timeout=120,
    ).stdout.strip()
    assert Path(found) == installed / "zoo_plugin" / "hyperparams" / "qtopt.yml"


# ----------------------------------------------------------------------------------- in-process units
# Every parameter sample_qtopt_params may ask for (FixedTrial answers only what is asked).
FIXED_TRIAL_PARAMS = {
    "one_minus_gamma": 0.05,
    "batch_size_pow": 6,
    "cem_samples": 32,
    "cem_elite_fraction": 0.25,
    "learning_rate": 1e-3,
    "tau": 0.01,
    "cem_iterations": 2,
    "exploration_epsilon": 0.1,
    "net_arch": "small",
    "n_sampled_goal": 2,
    "goal_selection_strategy": "final",
    "hgg_c": 2.0,
    "hgg_L": 4.0,
}
# A PickAndPlace-like list with HGG added in its place (after the PD expert, before pre-training).
HGG_CALLBACKS = [
    {"sb3_qtopt.PDExpertCallback": {"n_offline_steps": 100}},
    {"sb3_qtopt.HGGCallback": {"c": 3.0, "lipschitz": 5.0, "pool_size": 50, "n_tasks": 10}},
    {"sb3_qtopt.OfflinePretrainCallback": {"gradient_steps": 20}},
]


def test_buffer_params_follow_buffer_class():
    assert sampled_buffer_params(None, {}) == []
    assert sampled_buffer_params(DictReplayBuffer, {}) == []
    assert sampled_buffer_params(HerHggReplayBuffer, {}) == ["n_sampled_goal", "goal_selection_strategy"]
    full = sampled_buffer_params(EnergyDynamicBuffer, {"energy_sampling_prob": 0.25})
    assert {"energy_sampling_prob", "clip_energy", "energy_temperature", "offline_sample_ratio"} <= set(full)
    # HGG is a callback: its constants are never buffer parameters.
    assert not set(HGG_PARAMS) & set(full)
    # EBP switched off in the configuration stays off: its constants are not searched.
    assert "clip_energy" not in sampled_buffer_params(EnergyDynamicBuffer, {"energy_sampling_prob": 0.0})


def test_hgg_params_follow_callback_list():
    assert sampled_callback_params(None) == []
    assert sampled_callback_params([]) == []
    assert sampled_callback_params([{"sb3_qtopt.PDExpertCallback": {"n_offline_steps": 10}}]) == []
    # Any of rl-zoo3's forms, and any import path of the class.
    assert sampled_callback_params("sb3_qtopt.HGGCallback") == ["hgg_c", "hgg_L"]
    assert sampled_callback_params({"sb3_qtopt.hgg.callback.HGGCallback": None}) == ["hgg_c", "hgg_L"]
    assert sampled_callback_params(HGG_CALLBACKS) == ["hgg_c", "hgg_L"]


def test_merge_callback_kwargs():
    merged, unmatched = merge_callback_kwargs(HGG_CALLBACKS, [{"sb3_qtopt.hgg.HGGCallback": {"c": 1.0}}])
    assert merged == [
        HGG_CALLBACKS[0],
        {"sb3_qtopt.HGGCallback": {"c": 1.0, "lipschitz": 5.0, "pool_size": 50, "n_tasks": 10}},
        HGG_CALLBACKS[2],
    ]
    assert unmatched == []
    assert HGG_CALLBACKS[1]["sb3_qtopt.HGGCallback"]["c"] == 3.0  # the configured list is not changed
    # A bare name gets keyword arguments; a callback that is not configured is never added.
    assert merge_callback_kwargs("sb3_qtopt.HGGCallback", [{"sb3_qtopt.HGGCallback": {"c": 1.0}}]) == (
        [{"sb3_qtopt.HGGCallback": {"c": 1.0}}],
        [],
    )
    assert merge_callback_kwargs(None, [{"sb3_qtopt.HGGCallback": {"c": 1.0}}]) == ([], ["sb3_qtopt.HGGCallback"])


def test_sampler_merges_into_configured_kwargs():
    trial = optuna.trial.FixedTrial(FIXED_TRIAL_PARAMS)
    additional_args = {
        "replay_buffer_class": HerHggReplayBuffer,
        "her_kwargs": {"copy_info_dict": True, "n_sampled_goal": 4},
        "base_hyperparams": {"policy_kwargs": {"activation_fn": "tanh", "net_arch": [8]}},
        "callbacks": HGG_CALLBACKS,
    }
    hyperparams = sample_qtopt_params(trial, n_actions=3, n_envs=1, additional_args=additional_args)
    assert hyperparams["gamma"] == pytest.approx(0.95)
    assert hyperparams["batch_size"] == 64
    assert hyperparams["cem_elites"] == 8
    assert hyperparams["policy_kwargs"] == {"activation_fn": "tanh", "net_arch": [64, 64]}
    assert hyperparams["replay_buffer_kwargs"] == {
        "copy_info_dict": True,
        "n_sampled_goal": 2,
        "goal_selection_strategy": "final",
    }
    # HGG's trial values go to its callback, the other callbacks and HGG's other arguments are kept.
    assert "hgg_c" in trial.params and "hgg_L" in trial.params
    assert hyperparams["callback"] == [
        HGG_CALLBACKS[0],
        {"sb3_qtopt.HGGCallback": {"c": 2.0, "lipschitz": 4.0, "pool_size": 50, "n_tasks": 10}},
        HGG_CALLBACKS[2],
    ]
    # What ``--trial-id`` gets back from the stored raw parameters: a partial callback list.
    converted = convert_qtopt_params(trial.params)
    assert converted["callback"] == [{"sb3_qtopt.HGGCallback": {"c": 2.0, "lipschitz": 4.0}}]
    assert not set(HGG_PARAMS) & set(converted["replay_buffer_kwargs"])

    # Without HGGCallback, HGG is not searched.
    trial = optuna.trial.FixedTrial(FIXED_TRIAL_PARAMS)
    hyperparams = sample_qtopt_params(trial, 3, 1, {**additional_args, "callbacks": HGG_CALLBACKS[:1]})
    assert "hgg_c" not in trial.params
    assert "callback" not in hyperparams


def make_manager(tmp_path: Path, env_id: str, **kwargs):
    from rl_zoo3.exp_manager import ExperimentManager

    return ExperimentManager(argparse.Namespace(), "qtopt", env_id, str(tmp_path / "logs"), verbose=0, **kwargs)


def test_manager_attributes_the_plugin_reads(tmp_path):
    # Instance attributes cannot be listed in sb3_qtopt.common.compat: an rl-zoo3 upgrade that drops one fails here.
    manager = make_manager(tmp_path, ENV_ID)
    names = (
        "algo",
        "config",
        "custom_hyperparams",
        "storage",
        "study_name",
        "trial_id",
        "specified_callbacks",
        "_hyperparams",
        "callbacks",
        "continue_training",
        "n_timesteps",
        "trained_agent",
        "seed",
        "tensorboard_log",
        "verbose",
        "device",
        "truncate_last_trajectory",
    )
    assert [name for name in names if not hasattr(manager, name)] == []


class _RecordingModel:
    """Stands in for QTOpt in ``ExperimentManager.objective``: records what a trial builds, trains nothing."""

    def __init__(self, env, built: list, **kwargs):
        self.env = env
        self.kwargs = kwargs
        built.append(self)

    def learn(self, total_timesteps, callback=None, **kwargs):
        self.callbacks = list(callback)
        return self


def test_objective_gives_sampled_hgg_values_to_callback(tmp_path, monkeypatch):
    """rl-zoo3's own objective, with a stand-in model: HGG's trial values reach the HGGCallback the trial builds."""
    from rl_zoo3 import exp_manager

    conf = tmp_path / "hgg.yml"
    conf.write_text(
        yaml.safe_dump(
            {
                "PandaPush-v3": {
                    "n_timesteps": 100,
                    "policy": "MultiInputPolicy",
                    "env_wrapper": "sb3_qtopt.HGGGoalWrapper",
                    "replay_buffer_class": "HerHggReplayBuffer",
                    "replay_buffer_kwargs": "dict(n_sampled_goal=4)",
                    "callback": HGG_CALLBACKS,
                }
            }
        )
    )
    manager = make_manager(tmp_path, "PandaPush-v3", optimize_hyperparameters=True, n_evaluations=1, config=str(conf))
    hyperparams, _ = manager.read_hyperparameters()
    manager._hyperparams, *_ = manager._preprocess_hyperparams(hyperparams)
    configured = manager.specified_callbacks
    assert configured == HGG_CALLBACKS

    built: list = []
    monkeypatch.setitem(exp_manager.ALGOS, "qtopt", lambda env, **kwargs: _RecordingModel(env, built, **kwargs))
    # Two trials at once on the one manager, as with --n-jobs 2: both sample before either builds its callbacks.
    barrier = threading.Barrier(2, timeout=30)

    def create_envs(n_envs, eval_env=False, no_log=False):
        if not eval_env:
            barrier.wait()
        return DummyVecEnv([lambda: gym.make("Pendulum-v1")])

    monkeypatch.setattr(manager, "create_envs", create_envs)
    trials = [optuna.trial.FixedTrial({**FIXED_TRIAL_PARAMS, "hgg_c": c, "hgg_L": 2 * c}) for c in (1.5, 6.0)]
    errors: list = []

    def run(trial):
        try:
            manager.objective(trial)
        except Exception as exc:  # surfaced below
            errors.append(exc)

    threads = [threading.Thread(target=run, args=(trial,)) for trial in trials]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=60)
    assert errors == []
    assert len(built) == 2
    by_c = {}
    for model in built:
        assert "callback" not in model.kwargs  # nothing of it reaches the model's constructor
        assert model.kwargs["replay_buffer_kwargs"]["n_sampled_goal"] == 2
        pd_expert, hgg, pretrain, trial_eval = model.callbacks
        assert isinstance(pd_expert, PDExpertCallback) and pd_expert.n_offline_steps == 100
        assert isinstance(pretrain, OfflinePretrainCallback)
        assert isinstance(hgg, HGGCallback)
        assert (hgg.pool_size, hgg.n_tasks) == (50, 10)
        by_c[hgg.c] = hgg.lipschitz
        assert type(trial_eval).__name__ == "TrialEvalCallback"
    assert by_c == {1.5: 3.0, 6.0: 12.0}
    # The manager's own list is unchanged for the next trials.
    assert manager.specified_callbacks is configured
    assert configured[1]["sb3_qtopt.HGGCallback"]["c"] == 3.0


def test_trial_id_puts_hgg_values_into_callback(tmp_path):
    # A study whose trial holds HGG's values under their old names (as when HGG was a buffer option).
    storage, study_name = f"sqlite:///{tmp_path / 'hgg.db'}", "hgg"
    study = optuna.create_study(storage=storage, study_name=study_name, direction="maximize")
    distributions = {
        "hgg_c": optuna.distributions.FloatDistribution(0.5, 10.0, log=True),
        "hgg_L": optuna.distributions.FloatDistribution(0.5, 20.0, log=True),
        "n_sampled_goal": optuna.distributions.IntDistribution(1, 8),
    }
    params = {"hgg_c": 2.0, "hgg_L": 4.0, "n_sampled_goal": 2}
    study.add_trial(optuna.trial.create_trial(params=params, distributions=distributions, value=0.0))
    trial_args = dict(storage=storage, study_name=study_name, trial_id=0)

    # No shipped entry uses HGG any more: an entry that lists HGGCallback, as a user's file would.
    conf = tmp_path / "hgg.yml"
    conf.write_text(
        yaml.safe_dump(
            {
                "PandaSlide-v3": {
                    **yml_entries()["PandaSlide-v3"],
                    "replay_buffer_kwargs": "dict(goal_selection_strategy='future', n_sampled_goal=4)",
                    "env_wrapper": ["sb3_qtopt.SeededResetWrapper", "sb3_qtopt.HGGGoalWrapper"],
                    "callback": [{"sb3_qtopt.HGGCallback": {"c": 3.0, "lipschitz": 5.0}}],
                }
            }
        )
    )
    hyperparams, saved = make_manager(tmp_path, "PandaSlide-v3", config=str(conf), **trial_args).read_hyperparameters()
    assert hyperparams["callback"] == saved["callback"] == [{"sb3_qtopt.HGGCallback": {"c": 2.0, "lipschitz": 4.0}}]
    buffer_kwargs = eval(hyperparams["replay_buffer_kwargs"], eval_namespace())
    assert buffer_kwargs == {"goal_selection_strategy": "future", "n_sampled_goal": 2}

    # Entries without HGGCallback keep their callbacks: the study does not switch HGG on.
    with pytest.warns(RuntimeWarning, match="HGGCallback"):
        hyperparams, _ = make_manager(tmp_path, "PandaPickAndPlace-v3", **trial_args).read_hyperparameters()
    assert hyperparams["callback"] == [
        {"sb3_qtopt.PDExpertCallback": {"n_offline_steps": 30000}},
        {"sb3_qtopt.OfflinePretrainCallback": {"gradient_steps": 5000}},
    ]
    with pytest.warns(RuntimeWarning, match="HGGCallback"):
        hyperparams, _ = make_manager(tmp_path, "PandaFlip-v3", **trial_args).read_hyperparameters()
    assert hyperparams["callback"] == []


# ------------------------------------------------------------------------------------- hyperparams/qtopt.yml
def yml_entries(name: str = "qtopt.yml") -> dict:
    with open(zoo_plugin.hyperparams_file(name)) as file:
        return yaml.safe_load(file)  # as rl-zoo3 reads it (anchors and merges resolved)


def _class_names(spec) -> list[str]:
    entries = spec if isinstance(spec, list) else [] if spec is None else [spec]
    return [entry if isinstance(entry, str) else next(iter(entry)) for entry in entries]


@pytest.mark.parametrize(
    ("file", "env_id"),
    [(file, env_id) for file in ("qtopt.yml", "qtopt_paper.yml") for env_id in yml_entries(file)],
)
def test_yml_entry_builds(file, env_id):
    """Every entry's buffer kwargs, callbacks and wrappers exist as configured (a stale ``hgg=True`` fails here)."""
    from rl_zoo3 import exp_manager
    from rl_zoo3.utils import get_callback_list, get_class_by_name

    hyperparams = yml_entries(file)[env_id]
    qtopt_params = inspect.signature(QTOpt.__init__).parameters
    assert sorted(set(hyperparams) - ZOO_KEYS - set(qtopt_params)) == []

    # Evaluated as rl-zoo3's _preprocess_hyperparams does, where the plugin put its names.
    namespace = {**vars(exp_manager), **eval_namespace()}
    evaluated = {
        key: eval(value, namespace) if isinstance(value, str) else value
        for key, value in hyperparams.items()
        if key in ("policy_kwargs", "replay_buffer_class", "replay_buffer_kwargs")
    }
    buffer_class = evaluated.get("replay_buffer_class")
    buffer_kwargs = evaluated.get("replay_buffer_kwargs") or {}
    if buffer_kwargs:
        assert isinstance(buffer_class, type)
        assert sorted(set(buffer_kwargs) - set(buffer_init_parameters(buffer_class))) == []

    callbacks = get_callback_list({"callback": hyperparams.get("callback")})
    assert all(isinstance(callback, BaseCallback) for callback in callbacks)
    wrappers = [get_class_by_name(name) for name in _class_names(hyperparams.get("env_wrapper"))]
    # HGG needs both its wrapper and a HerHggReplayBuffer (HGGCallback raises otherwise); the wrapper is only
    # worth having with the callback.
    uses_hgg = any(isinstance(callback, HGGCallback) for callback in callbacks)
    assert uses_hgg == any(issubclass(wrapper, HGGGoalWrapper) for wrapper in wrappers)
    if uses_hgg:
        assert issubclass(buffer_class, HerHggReplayBuffer)


def _benchmark_configs():
    sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
    try:
        import configs
    finally:
        sys.path.pop(0)
    return configs


def test_benchmark_configurations_are_built_from_the_yml(tmp_path):
    """The measured configurations read the yml: an edit of a copy shows in the models the benchmark builds."""
    configs = _benchmark_configs()
    for name in ("qtopt.yml", "qtopt_paper.yml"):
        shutil.copy(zoo_plugin.hyperparams_file(name), tmp_path / name)
    zoo, paper = yml_entries(), yml_entries("qtopt_paper.yml")
    pick = zoo["PandaPickAndPlace-v3"]
    pick["lagged_target_interval"] = 300
    pick["policy_kwargs"] = "dict(action_penalty=0.3)"  # the entry leaves it to QTOpt's goal-env default, 0.2
    pick["callback"] = [
        {"sb3_qtopt.PDExpertCallback": {"n_offline_steps": 20000}},
        {"sb3_qtopt.OfflinePretrainCallback": {"gradient_steps": 400}},
    ]
    paper["PandaPush-v3"]["learning_rate"] = 5e-4
    paper["PandaPush-v3"]["replay_buffer_kwargs"] = paper["PandaPush-v3"]["replay_buffer_kwargs"].replace(
        "energy_sampling_prob=0.25", "energy_sampling_prob=0.5"
    )
    (tmp_path / "qtopt.yml").write_text(yaml.safe_dump(zoo))
    (tmp_path / "qtopt_paper.yml").write_text(yaml.safe_dump(paper))
    edited = configs.grid(tmp_path)

    def built(experiments, name):
        model, callbacks = configs.build(experiments[name], seed=0)
        model.get_env().close()
        return model, {type(callback).__name__: callback for callback in callbacks}

    for name in ("pickplace_recipe", "pickplace_recipe_300k"):  # the zoo's entry and its longer run
        for experiments, interval, penalty, offline, pretrain in (
            (configs.EXPERIMENTS, 200, 0.2, 30000, 5000),
            (edited, 300, 0.3, 20000, 400),
        ):
            model, callbacks = built(experiments, name)
            assert model.lagged_target_interval == interval and model.policy.action_penalty == penalty, name
            assert experiments[name].offline_steps == offline  # the runner's online budget follows
            assert callbacks["PDExpertCallback"].n_offline_steps == offline
            assert callbacks["OfflinePretrainCallback"].gradient_steps == pretrain
    # The paper's entry, and the levers built on it (Push v5), follow; PickAndPlace's paper entry is not edited.
    for name, learning_rate, energy in (("push_full_her", 5e-4, 0.5), ("push_v5_obs_norm", 5e-4, None)):
        model, _ = built(edited, name)
        assert model.learning_rate == learning_rate
        if energy is not None:
            assert model.replay_buffer.energy_sampling_prob == energy
    assert edited["pickplace_full_her"] == configs.EXPERIMENTS["pickplace_full_her"]


def test_recipe_reader_reads_entries_as_the_zoo(tmp_path):
    from zoo_plugin.recipes import constructor_kwargs, named_specs, read_entry

    kwargs = constructor_kwargs(read_entry("PandaPush-v3"))  # merged from the her-defaults anchor
    assert kwargs["replay_buffer_class"] is HerHggReplayBuffer and kwargs["replay_buffer_kwargs"]["relabel_dones"]
    # What the recipe shares with QTOpt's goal-env defaults is left to them (their one home): the entry has the rest.
    assert kwargs["learning_starts"] == 1000 and kwargs["buffer_size"] == 200000
    assert not {"policy_kwargs", "target_bounds", "tau", "lagged_target_interval"} & set(kwargs)
    assert not {"n_timesteps", "policy", "env_wrapper", "callback"} & set(kwargs)
    assert named_specs("a.B") == [("a.B", {})] and named_specs(None) == [] and named_specs([]) == []
    assert named_specs(["a.B", {"c.D": {"x": 1}}, {"e.F": None}]) == [("a.B", {}), ("c.D", {"x": 1}), ("e.F", {})]
    with pytest.raises(ValueError, match="one-key"):
        named_specs([{"a.B": {}, "c.D": {}}])
    with pytest.raises(KeyError, match="PandaReach-v3"):  # the message lists the entries
        read_entry("NoSuchEnv-v0")
    with pytest.raises(FileNotFoundError, match=r"missing\.yml"):
        read_entry("PandaReach-v3", tmp_path / "missing.yml")


def test_benchmark_refuses_entries_it_cannot_follow(tmp_path):
    configs = _benchmark_configs()
    entries = yml_entries()
    entries["PandaPush-v3"]["callback"] = list(reversed(entries["PandaPush-v3"]["callback"]))
    entries["PandaPush-v3"]["n_envs"] = 4
    (tmp_path / "qtopt.yml").write_text(yaml.safe_dump(entries))
    with pytest.raises(ValueError, match="one plain env"):
        configs.from_recipe(tmp_path / "qtopt.yml", "PandaPush-v3", 150_000, "")
    del entries["PandaPush-v3"]["n_envs"]
    (tmp_path / "qtopt.yml").write_text(yaml.safe_dump(entries))
    with pytest.raises(ValueError, match="in this order"):
        configs.from_recipe(tmp_path / "qtopt.yml", "PandaPush-v3", 150_000, "")


def test_yml_callbacks_per_entry():
    entries = yml_entries()
    # One object recipe: the tasks with a PD expert take its data and pre-training, Flip (none) the rest of it.
    for env_id in ("PandaPush-v3", "PandaPickAndPlace-v3", "PandaSlide-v3", "PandaStack-v3"):
        assert _class_names(entries[env_id]["callback"]) == [
            "sb3_qtopt.PDExpertCallback",
            "sb3_qtopt.OfflinePretrainCallback",
        ]
    assert entries["PandaFlip-v3"]["callback"] == []
    push = entries["PandaPush-v3"]
    for env_id in ("PandaPickAndPlace-v3", "PandaSlide-v3", "PandaStack-v3", "PandaFlip-v3"):
        differing = sorted(key for key in {*push, *entries[env_id]} if push.get(key) != entries[env_id].get(key))
        # Flip: no expert data (150k online steps), and panda-gym's batched reward fixed (FlipRewardWrapper)
        assert differing == ([] if env_id != "PandaFlip-v3" else ["callback", "env_wrapper", "n_timesteps"]), env_id
    assert not any("HGGCallback" in _class_names(entry.get("callback")) for entry in entries.values())
    assert "callback" not in entries["PandaReach-v3"]
    # No replay buffer takes HGG's old arguments any more.
    assert not any("hgg" in str(entry.get("replay_buffer_kwargs", "")) for entry in entries.values())


def test_merge_kwargs_value_keeps_form():
    assert merge_kwargs_value(None, {"a": 1}) == {"a": 1}
    assert merge_kwargs_value({"a": 1, "b": 2}, {"a": 3}) == {"a": 3, "b": 2}
    merged = merge_kwargs_value("dict(a=1, b=2)", {"a": 3})
    assert isinstance(merged, str)
    assert eval(merged) == {"a": 3, "b": 2}


def test_her_buffer_name_answers_by_subclass():
    # rl_zoo3.enjoy passes env= to load() only if '"HerReplayBuffer" in replay_buffer_class'.
    assert "HerReplayBuffer" in HerBufferName("HerHggReplayBuffer", needs_env=True)
    assert "HerReplayBuffer" not in HerBufferName("HerReplayBufferLookalike", needs_env=False)
    assert pickle.loads(pickle.dumps(HerBufferName("X", needs_env=True))) == "X"
