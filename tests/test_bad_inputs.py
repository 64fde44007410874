"""Inputs that were silent or misleading get an error naming the argument and the fix."""

import math

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_qtopt import QTOpt

FAST = dict(cem_samples=16, cem_elites=4, policy_kwargs=dict(net_arch=[32, 32]))


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    path = tmp_path_factory.mktemp("bad_inputs") / "model.zip"
    QTOpt("MlpPolicy", "Pendulum-v1", learning_starts=10, batch_size=8, **FAST).learn(20).save(path)
    return path


@pytest.mark.parametrize("n_steps", [0, -3])
def test_n_steps_below_one_is_refused(n_steps):
    with pytest.raises(ValueError, match=rf"n_steps must be >= 1, got {n_steps}"):
        QTOpt("MlpPolicy", "Pendulum-v1", n_steps=n_steps, **FAST)


def test_train_freq_zero_is_refused_at_construction():
    with pytest.raises(ValueError, match=r"train_freq must be >= 1"):
        QTOpt("MlpPolicy", "Pendulum-v1", train_freq=0, **FAST)
    with pytest.raises(ValueError, match=r"train_freq must be >= 1"):
        QTOpt("MlpPolicy", "Pendulum-v1", train_freq=(0, "episode"), **FAST)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"gamma": 2.0}, r"gamma must be in \[0.0, 1.0\], got 2.0"),
        ({"tau": -1}, r"tau must be in \[0.0, 1.0\], got -1"),
        ({"exploration_epsilon": 5}, r"exploration_epsilon must be in \[0.0, 1.0\], got 5"),
        ({"train_freq": 0}, r"train_freq must be >= 1"),
        ({"loss": "l1"}, r"loss must be one of"),
        ({"learning_rate": lambda _: math.nan}, r"the learning_rate schedule returned nan at progress_remaining=1"),
    ],
)
def test_load_checks_its_settings_as_the_constructor_does(saved, kwargs, message):
    with pytest.raises(ValueError, match=message):
        QTOpt("MlpPolicy", "Pendulum-v1", **kwargs, **FAST)
    with pytest.raises(ValueError, match=message):
        QTOpt.load(saved, **kwargs)


def test_load_takes_good_settings(saved):
    model = QTOpt.load(saved, gamma=0.9, exploration_epsilon=0.2)
    assert (model.gamma, model.exploration_epsilon) == (0.9, 0.2)


@pytest.mark.parametrize("total_timesteps", [0, -5, math.nan])
def test_learn_nothing_is_refused_before_anything_starts(total_timesteps):
    model = QTOpt("MlpPolicy", "Pendulum-v1", **FAST)
    with pytest.raises(ValueError, match=r"total_timesteps must be a finite number > 0"):
        model.learn(total_timesteps)
    assert model._last_obs is None and model.num_timesteps == 0  # no env reset, no logger, no callback


def test_distributed_learn_nothing_is_refused_before_ray_starts():
    ray = pytest.importorskip("ray")
    from sb3_qtopt import distributed

    model = QTOpt("MlpPolicy", "Pendulum-v1", **FAST)
    was_running = ray.is_initialized()
    with pytest.raises(ValueError, match=r"total_timesteps must be a finite number > 0"):
        distributed.learn(model, -5)
    assert ray.is_initialized() == was_running


def test_load_takes_an_env_id(saved):
    model = QTOpt.load(saved, env="Pendulum-v1")
    assert model.get_env().envs[0].unwrapped.spec.id == "Pendulum-v1"
    model.learn(20, reset_num_timesteps=False)


def test_loading_another_algorithms_zip_names_it(tmp_path):
    tqc = pytest.importorskip("sb3_contrib").TQC
    tqc("MlpPolicy", "Pendulum-v1", buffer_size=100, policy_kwargs=dict(net_arch=[8])).save(tmp_path / "tqc")
    with pytest.raises(ValueError, match=r"tqc.zip holds a TQC model .*: load it with sb3_contrib.TQC.load\(\)"):
        QTOpt.load(tmp_path / "tqc")
    with open(tmp_path / "tqc.zip", "rb") as file, pytest.raises(ValueError, match=r"this file holds a TQC model"):
        QTOpt.load(file)


def test_learning_rate_schedule_returning_nan_is_refused():
    with pytest.raises(ValueError, match=r"the learning_rate schedule returned nan at progress_remaining=1"):
        QTOpt("MlpPolicy", "Pendulum-v1", learning_rate=lambda _: math.nan, **FAST)
    # A schedule that goes bad later is stopped at the update that would feed it to Adam
    model = QTOpt(
        "MlpPolicy",
        DummyVecEnv([lambda: gym.make("Pendulum-v1")]),
        learning_rate=lambda progress: 1e-3 if progress > 0.5 else -np.inf,
        learning_starts=10,
        batch_size=8,
        **FAST,
    )
    with pytest.raises(ValueError, match=r"the learning_rate schedule returned -inf at progress_remaining=0.\d+"):
        model.learn(40)
    assert 0 < model._n_updates < 30  # the good half trained
