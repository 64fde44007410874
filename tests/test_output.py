"""
What a person sees: the README's main job, the quick start and the progress of the offline phase.

The main job is the README's own command line, run with a tiny budget: it must show a progress bar and the
evaluations' success rates, not a log table every few episodes.
"""

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest
import yaml
from stable_baselines3.common.callbacks import ProgressBarCallback

import sb3_qtopt.common.callbacks as callbacks_module
from sb3_qtopt import HerHggReplayBuffer, OfflinePretrainCallback, PDExpertCallback, QTOpt, SeededResetWrapper
from sb3_qtopt.common.callbacks import learn_shows_progress
from sb3_qtopt.quickstart import make_model

ROOT = Path(__file__).resolve().parents[1]
TINY_NET = "policy_kwargs:dict(net_arch=[16, 16])"
# A logger table's section header, e.g. "| rollout/           |          |"
TABLE_HEADER = re.compile(r"^\|\s+[\w ]+/\s+\|", re.MULTILINE)
# Less than one table per evaluation: 3000 steps of the full job printed 250 tables with SB3's defaults.
MAX_TABLES = 2


def readme_main_command() -> list[str]:
    """Arguments of the README's main job (``python -m rl_zoo3.train ...`` in "Two commands")."""
    text = (ROOT / "README.md").read_text()
    section = text.split("## Two commands", 1)[1].split("\n## ", 1)[0]
    line = next(line for line in section.splitlines() if "python -m rl_zoo3.train" in line)
    return shlex.split(line.split("python -m rl_zoo3.train", 1)[1])


def with_value(args: list[str], option: str, value: str) -> list[str]:
    """``args`` with the value of ``option`` replaced (the option must be there)."""
    index = args.index(option)
    return [*args[: index + 1], value, *args[index + 2 :]]


def count_tables(output: str) -> int:
    """Number of SB3 logger tables in ``output`` (each opens with a section header right after its border)."""
    return sum(1 for match in re.finditer(r"^-{10,}\n(?=\|)", output, re.MULTILINE))


def test_count_tables():
    table = "-" * 33 + "\n| rollout/           |          |\n|    ep_len_mean     | 40.2     |\n" + "-" * 33 + "\n"
    assert count_tables(table * 3 + "Eval num_timesteps=300\n" + table) == 4
    assert TABLE_HEADER.search(table)


@pytest.mark.slow
def test_main_job_shows_progress_and_success_rates(tmp_path):
    args = readme_main_command()
    assert args[:4] == ["--algo", "qtopt", "--env", "PandaReach-v3"], args
    for option, value in (("-n", "600"), ("--eval-freq", "300"), ("--eval-episodes", "2")):
        args = with_value(args, option, value)
    tensorboard = tmp_path / "tb"
    command = [
        sys.executable,
        "-m",
        "rl_zoo3.train",
        *args,
        "--seed",
        "0",
        "-f",
        str(tmp_path / "logs"),
        "--tensorboard-log",
        str(tensorboard),
        "-params",
        TINY_NET,
    ]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    result = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    output = result.stdout + result.stderr
    assert result.returncode == 0, output[-6000:]
    # The progress bar (rich), finished
    assert re.search(r"100%.*600/600", result.stdout), result.stdout[-3000:]
    # Both evaluations, with their success rates
    assert re.findall(r"^Eval num_timesteps=(\d+)", result.stdout, re.MULTILINE) == ["300", "600"], result.stdout
    assert len(re.findall(r"^Success rate: \d+\.\d+%$", result.stdout, re.MULTILINE)) == 2, result.stdout
    tables = count_tables(result.stdout)
    assert tables < MAX_TABLES, f"{tables} logger tables:\n{result.stdout[-3000:]}"
    assert len(result.stdout.splitlines()) < 80, result.stdout
    # The tables are not lost: with --tensorboard-log they go to TensorBoard
    from test_tensorboard import scalar_tags

    tags = scalar_tags(tensorboard)
    assert {"rollout/ep_rew_mean", "train/critic_loss", "eval/success_rate"} <= tags, sorted(tags)


# ----------------------------------------------------------------------------------------- quick start
def test_quickstart_reads_the_zoo_entry(tmp_path):
    """The quick start trains the yml's PandaReach-v3 recipe: an edit of a copy shows in its model."""
    model = make_model(seed=0)
    assert model.lagged_target_interval == 500 and model.gamma == 0.95 and model.policy.net_arch == [64, 64]
    assert isinstance(model.replay_buffer, HerHggReplayBuffer) and model.replay_buffer.n_sampled_goal == 4
    assert isinstance(model.get_env().envs[0], SeededResetWrapper)  # the entry's env_wrapper, as the zoo applies it
    model.get_env().close()
    with open(ROOT / "hyperparams" / "qtopt.yml") as file:
        entries = yaml.safe_load(file)
    reach = entries["PandaReach-v3"]
    reach.update(gamma=0.9, lagged_target_interval=123, policy_kwargs="dict(net_arch=[8])", env_wrapper=None)
    reach["replay_buffer_kwargs"] = reach["replay_buffer_kwargs"].replace("n_sampled_goal=4", "n_sampled_goal=2")
    (tmp_path / "edited.yml").write_text(yaml.safe_dump(entries))
    model = make_model(seed=0, conf=tmp_path / "edited.yml")
    assert model.lagged_target_interval == 123 and model.gamma == 0.9 and model.policy.net_arch == [8]
    assert model.replay_buffer.n_sampled_goal == 2
    assert not isinstance(model.get_env().envs[0], SeededResetWrapper)
    model.get_env().close()
    # and the README's budget and evaluation schedule are the quick start's defaults
    args = readme_main_command()
    from sb3_qtopt import quickstart

    source = Path(quickstart.__file__).read_text()
    for option, name in (("-n", "--steps"), ("--eval-freq", "--eval-freq"), ("--eval-episodes", "--eval-episodes")):
        value = args[args.index(option) + 1]
        assert re.search(rf'"{name}", type=int, default={value}\b', source), (option, value)


@pytest.mark.slow
def test_quickstart_prints_success_rates(capsys):
    from sb3_qtopt.quickstart import main

    rate = main(["--steps", "300", "--eval-freq", "150", "--eval-episodes", "2", "--net-arch", "16", "16"])
    output = capsys.readouterr().out
    assert re.findall(r"^Eval num_timesteps=(\d+): Success rate: \d+\.\d+%", output, re.MULTILINE) == ["150", "300"]
    assert re.search(r"100%.*300/300", output), output
    assert "PandaReach-v3: 300 steps in" in output and f"success rate {rate:.2f} over 2 episodes" in output


# ------------------------------------------------------------------------------ offline phase progress
@pytest.fixture
def prefilled_learn(monkeypatch):
    """``learn(**kwargs)`` of a fresh tiny model with 200 PD transitions and 40 pre-training steps; bars recorded."""
    bars: list[tuple[int, bool, str]] = []
    original = callbacks_module.progress_bar_context

    def recording_bar(total, enabled, desc):
        bars.append((total, enabled, desc))
        return original(total, enabled, desc)

    monkeypatch.setattr(callbacks_module, "progress_bar_context", recording_bar)

    def learn(model_verbose=0, extra_callbacks=(), **pretrain_kwargs):
        env = gym.make("PandaReach-v3")
        model = QTOpt(
            "MultiInputPolicy",
            env,
            learning_starts=10_000,
            buffer_size=2_000,
            batch_size=32,
            policy_kwargs=dict(net_arch=[16]),
            verbose=model_verbose,
        )
        progress_bar = pretrain_kwargs.pop("learn_progress_bar", False)
        pretrain = OfflinePretrainCallback(gradient_steps=40, chunk=20, **pretrain_kwargs)
        model.learn(
            2,
            callback=[PDExpertCallback(n_offline_steps=200, seed=0), pretrain, *extra_callbacks],
            progress_bar=progress_bar,
        )
        env.close()
        assert model._n_updates == 40
        return pretrain

    learn.bars = bars
    return learn


def test_pretrain_silent_by_default(prefilled_learn, capsys):
    prefilled_learn()
    assert "offline pre-training" not in capsys.readouterr().out
    assert prefilled_learn.bars == [(40, False, "offline pre-training")]


def test_pretrain_progress_lines_when_verbose(prefilled_learn, capsys):
    prefilled_learn(verbose=1)
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("offline pre-training")]
    assert lines[0].startswith("offline pre-training: 40 gradient steps on 200 buffered transitions"), lines
    assert [line.split(" gradient")[0] for line in lines[1:]] == [
        "offline pre-training: 20/40",
        "offline pre-training: 40/40",
    ], lines
    assert "about" in lines[1] and "about" not in lines[2]


def test_pretrain_lines_when_model_verbose(prefilled_learn, capsys):
    prefilled_learn(model_verbose=1)
    assert "offline pre-training: 40/40 gradient steps" in capsys.readouterr().out


@pytest.mark.parametrize("how", ["callback", "learn", "progress_bar_callback"])
def test_pretrain_bar_follows_the_run(prefilled_learn, how):
    if how == "callback":
        prefilled_learn(progress_bar=True)
    elif how == "learn":
        prefilled_learn(learn_progress_bar=True)
    else:  # rl-zoo3's --progress
        prefilled_learn(extra_callbacks=[ProgressBarCallback()])
    assert prefilled_learn.bars == [(40, True, "offline pre-training")]


def test_learn_shows_progress_reads_learn_locals():
    class Probe(OfflinePretrainCallback):
        pass

    probe = Probe(0)
    assert not learn_shows_progress(probe)
    probe.locals = {"progress_bar": False, "callback": None}
    assert not learn_shows_progress(probe)
    probe.locals = {"progress_bar": True}
    assert learn_shows_progress(probe)


def test_pd_data_generation_shows_progress(capsys):
    env = gym.make("PandaReach-v3")
    model = QTOpt("MultiInputPolicy", env, learning_starts=10_000, buffer_size=2_000, policy_kwargs=dict(net_arch=[16]))
    model.learn(2, callback=PDExpertCallback(n_offline_steps=200, seed=0, verbose=1))
    env.close()
    output = capsys.readouterr().out
    # A bar over the 200 generated transitions, then the summary line
    assert re.search(r"100%.*200/200", output), output
    assert "PDExpertCallback: 200 offline transitions (generated" in output, output
