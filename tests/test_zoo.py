"""
rl-zoo3 integration, tested on the installed package (``pip install -e .`` or ``pip install .``).

The end-to-end tests run the zoo's own entry points (``python -m rl_zoo3.train`` etc.) in subprocesses,
exactly as a user would, with tiny settings: a few hundred steps on PandaReach-v3 with small nets,
batches and CEM searches.
"""

import json
import os
import pickle
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import optuna
import pytest
import yaml
from stable_baselines3.common.buffers import DictReplayBuffer

import zoo_plugin
from sb3_qtopt.buffers import EnergyDynamicBuffer, HerHggReplayBuffer
from zoo_plugin.registration import HerBufferName, merge_kwargs_value
from zoo_plugin.sampler import convert_qtopt_params, sample_qtopt_params, sampled_buffer_params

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


def test_enjoy_loads_trained_model(trained_run):
    result = run_zoo("enjoy", "--algo", "qtopt", "--env", ENV_ID, "-f", "logs", "--no-render", "-n", "50", cwd=trained_run)
    assert "Episode Length" in result.stdout


def test_record_video_headless(trained_run, tmp_path):
    run_zoo("record_video", "--algo", "qtopt", "--env", ENV_ID, "-f", "logs", "-n", "5", "-o", str(tmp_path), cwd=trained_run)
    assert list(tmp_path.glob("*.mp4"))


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


def test_optimize_runs_two_trials(optimized_study):
    _, storage, study_name = optimized_study
    study = optuna.load_study(study_name=study_name, storage=storage)
    assert len(study.trials) == 2
    assert all(trial.state.is_finished() for trial in study.trials)
    params = study.trials[0].params
    assert {"learning_rate", "cem_samples", "cem_elite_fraction", "cem_iterations", "exploration_epsilon"} <= set(params)
    # Reach's HerHggReplayBuffer: HER parameters are searched, HGG ones not (hgg is off).
    assert {"n_sampled_goal", "goal_selection_strategy"} <= set(params)
    assert "hgg_c" not in params


def test_trial_id_loads_into_custom_conf(optimized_study):
    workdir, storage, study_name = optimized_study
    conf = workdir / "custom.yml"
    conf.write_text(
        f"{ENV_ID}:\n"
        "  n_timesteps: 80\n"
        "  policy: 'MultiInputPolicy'\n"
        "  learning_starts: 50\n"
        "  buffer_size: 1000\n"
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
        ignore=shutil.ignore_patterns(".git", "build", "dist", "logs", "*.egg-info", "__pycache__", ".*_cache", "*.db"),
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
    assert "zoo_plugin/hyperparams/qtopt.yml" in names
    assert "sb3_qtopt_zoo.pth," in recorded
    assert pth.startswith("import zoo_plugin._hook")


# ----------------------------------------------------------------------------------- in-process units
def test_buffer_params_follow_buffer_class():
    assert sampled_buffer_params(None, {}) == []
    assert sampled_buffer_params(DictReplayBuffer, {}) == []
    assert sampled_buffer_params(HerHggReplayBuffer, {}) == ["n_sampled_goal", "goal_selection_strategy"]
    assert sampled_buffer_params(HerHggReplayBuffer, {"hgg": True})[-2:] == ["hgg_c", "hgg_L"]
    full = sampled_buffer_params(EnergyDynamicBuffer, {"hgg": True, "energy_sampling_prob": 0.25})
    assert {"hgg_c", "hgg_L", "energy_sampling_prob", "clip_energy", "energy_temperature", "offline_sample_ratio"} <= set(full)
    # EBP switched off in the configuration stays off: its constants are not searched.
    assert "clip_energy" not in sampled_buffer_params(EnergyDynamicBuffer, {"energy_sampling_prob": 0.0})


def test_sampler_merges_into_configured_kwargs():
    trial = optuna.trial.FixedTrial(
        {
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
    )
    additional_args = {
        "replay_buffer_class": HerHggReplayBuffer,
        "her_kwargs": {"hgg": True, "hgg_pool_size": 50},
        "base_hyperparams": {"policy_kwargs": {"activation_fn": "tanh", "net_arch": [8]}},
    }
    hyperparams = sample_qtopt_params(trial, n_actions=3, n_envs=1, additional_args=additional_args)
    assert hyperparams["gamma"] == pytest.approx(0.95)
    assert hyperparams["batch_size"] == 64
    assert hyperparams["cem_elites"] == 8
    assert hyperparams["policy_kwargs"] == {"activation_fn": "tanh", "net_arch": [64, 64]}
    assert hyperparams["replay_buffer_kwargs"] == {
        "hgg": True,
        "hgg_pool_size": 50,
        "n_sampled_goal": 2,
        "goal_selection_strategy": "final",
        "hgg_c": 2.0,
        "hgg_L": 4.0,
    }
    # What ``--trial-id`` gets back from the stored raw parameters.
    assert convert_qtopt_params(trial.params)["replay_buffer_kwargs"]["hgg_c"] == 2.0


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
