"""PD-expert registry, observation layouts, FailureMode labels, light imports and the shared evaluator."""

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

from sb3_qtopt.common.envs import ensure_panda_gym_registered
from sb3_qtopt.common.evaluation import evaluate_success, success_rate
from sb3_qtopt.common.progress import progress_bar_context
from sb3_qtopt.experts import (
    CONTROLLERS,
    FAILURE_MODES,
    SUPPORTED_ENV_IDS,
    UNSUPPORTED_TASKS,
    EpisodePlan,
    FailureMode,
    PDMixture,
    PDState,
    SlidePDController,
    StackPDController,
    evaluate_pd_controller,
    make_pd_controller,
    sample_episode_plans,
)
from sb3_qtopt.experts.controllers import FAILURE_DROP, FAILURE_NONE, FAILURE_OPEN_FINGER
from sb3_qtopt.offline.dataset import progress_bar_context as dataset_progress


# ---------------------------------------------------------------------------------------------- registry
@pytest.mark.parametrize("env_id", SUPPORTED_ENV_IDS)
def test_every_supported_env_id_makes_its_controller(env_id):
    controller = make_pd_controller(env_id, kp=10.0)
    task = env_id.removeprefix("Panda").removesuffix("-v3").removesuffix("Dense")
    assert type(controller) is CONTROLLERS[task] and controller.task == task and controller.kp == 10.0


def test_registry_lists_every_task_once():
    assert set(CONTROLLERS) == {"Reach", "Push", "PickAndPlace", "Stack", "Slide"}
    assert CONTROLLERS["Stack"] is StackPDController and CONTROLLERS["Slide"] is SlidePDController
    assert all(cls.task == task for task, cls in CONTROLLERS.items())
    assert not set(CONTROLLERS) & set(UNSUPPORTED_TASKS)
    assert len(SUPPORTED_ENV_IDS) == 2 * len(CONTROLLERS)


@pytest.mark.parametrize("task", sorted(UNSUPPORTED_TASKS))
def test_unsupported_task_names_reason_and_supported_envs(task):
    with pytest.raises(NotImplementedError) as error:
        make_pd_controller(f"Panda{task}-v3")
    message = str(error.value)
    assert UNSUPPORTED_TASKS[task] in message
    assert all(env_id in message for env_id in SUPPORTED_ENV_IDS)


@pytest.mark.parametrize("task", sorted(CONTROLLERS))
def test_layout_matches_the_env(task):
    # The named slices must describe panda-gym's real observation and action vectors
    ensure_panda_gym_registered()
    env = gym.make(f"Panda{task}-v3")
    obs, _ = env.reset(seed=0)
    controller = CONTROLLERS[task]()
    layout = controller.layout
    assert obs["observation"].shape == (layout.size,)
    assert env.action_space.shape == (controller.action_dim,)
    np.testing.assert_allclose(obs["observation"][layout.ee_position], env.unwrapped.robot.get_ee_position(), atol=1e-6)
    assert (layout.fingers_width is not None) == controller.has_gripper
    for index, item in enumerate(layout.objects):
        name = "object" if layout.n_objects == 1 else f"object{index + 1}"
        position = env.unwrapped.sim.get_base_position(name)
        np.testing.assert_allclose(obs["observation"][item.position], position, atol=1e-6)
        rotation = env.unwrapped.sim.get_base_rotation(name)
        np.testing.assert_allclose(obs["observation"][item.rotation], rotation, atol=1e-5)
    env.close()


# ---------------------------------------------------------------------------------------------- failure modes
def test_failure_mode_accepts_the_old_labels():
    assert FAILURE_MODES == ("none", "open_finger", "drop")
    for label in FAILURE_MODES:
        mode = FailureMode(label)
        assert mode == label and str(mode) == label and f"{mode}" == label
        assert EpisodePlan(kind="pd", failure=label).failure is mode
    assert tuple(FailureMode) == (FAILURE_NONE, FAILURE_OPEN_FINGER, FAILURE_DROP)
    assert {FailureMode.NONE} == {"none"}  # same hash as the label
    with pytest.raises(ValueError, match="dorp"):
        EpisodePlan(kind="pd", failure="dorp")
    # Plans hold members, arrays of them hold the labels (what the dataset files store)
    plans = sample_episode_plans(PDMixture(open_finger=0.5, drop=0.5), 50, np.random.default_rng(0))
    assert all(isinstance(plan.failure, FailureMode) for plan in plans)
    assert set(np.array([plan.failure for plan in plans]).tolist()) <= set(FAILURE_MODES)


def test_pd_state_failures():
    state = PDState.zeros(3)
    state.inject_failure(np.array([False, True, False]), "open_finger")
    state.inject_failure(np.array([False, False, True]), FailureMode.DROP, drop_after=4)
    assert state.failure.tolist() == ["none", "open_finger", "drop"] and state.drop_after.tolist() == [0, 0, 4]
    assert (state.failure == FailureMode.DROP).tolist() == [False, False, True]
    state.reset(np.array([True, True, True]))
    assert (state.failure == FailureMode.NONE).all() and not state.drop_after.any()


# ---------------------------------------------------------------------------------------------- imports, evaluation
def test_experts_import_without_panda_gym():
    code = "import sb3_qtopt.experts, sys; assert 'panda_gym' not in sys.modules and 'pybullet' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_progress_bar_has_one_home():
    assert dataset_progress is progress_bar_context
    with progress_bar_context(3, False, "nothing shown") as bar:
        bar.update(3)


def test_one_evaluator_for_controllers_and_models():
    env_id = "PandaPickAndPlace-v3"
    batched = evaluate_pd_controller(env_id, n_episodes=4, seed=3, n_envs=2)
    # The stateful PD controller goes through the common evaluator too; env count does not matter
    alone = evaluate_success(make_pd_controller(env_id), env_id, n_episodes=4, seed=3)
    assert batched == alone and batched["n_episodes"] == 4
    assert success_rate(make_pd_controller(env_id), env_id, n_episodes=4, seed=3) == batched["success_rate"]
    with pytest.raises(ValueError, match="must be positive"):
        success_rate(make_pd_controller(env_id), env_id, n_episodes=0)
