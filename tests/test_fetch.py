"""gymnasium-robotics Fetch tasks: lazy registration, PD experts (registry, layout, success, failures), HGG goals."""

import dataclasses
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml

pytest.importorskip("mujoco", reason="the Fetch tasks need MuJoCo: pip install 'sb3-qtopt[fetch]'")
pytest.importorskip("gymnasium_robotics", reason="the Fetch tasks need gymnasium-robotics: pip install 'sb3-qtopt[fetch]'")

from gymnasium_robotics.utils import rotations
from stable_baselines3.common.env_util import make_vec_env

import zoo_plugin
from sb3_qtopt import HerHggReplayBuffer, HGGGoalWrapper, PDExpertCallback, QTOpt
from sb3_qtopt.common.envs import ensure_env_registered, ensure_gymnasium_robotics_registered
from sb3_qtopt.experts import CONTROLLERS, FailureMode, PandaPDController, evaluate_pd_controller, make_pd_controller
from sb3_qtopt.experts.controllers import (
    FETCH_CONTROLLERS,
    FETCH_ENV_IDS,
    FETCH_UNSUPPORTED_TASKS,
    FetchPickAndPlacePDController,
    FetchPushPDController,
    FetchReachPDController,
)

ensure_gymnasium_robotics_registered()
PICK = "FetchPickAndPlace-v4"
TINY = dict(learning_starts=50, batch_size=32, policy_kwargs=dict(net_arch=[16, 16]), cem_samples=16, cem_iterations=1)


# ---------------------------------------------------------------------------------------------- lazy imports
def test_import_stays_free_of_mujoco():
    # Registry and controllers are importable (and a controller made) without MuJoCo; making the env imports it
    code = (
        "import sys, sb3_qtopt, sb3_qtopt.experts\n"
        "from sb3_qtopt.experts import make_pd_controller\n"
        "make_pd_controller('FetchPickAndPlace-v4')\n"
        "heavy = [m for m in ('mujoco', 'gymnasium_robotics', 'panda_gym', 'pybullet') if m in sys.modules]\n"
        "assert heavy == [], heavy\n"
        "from sb3_qtopt.common.envs import ensure_env_registered\n"
        "ensure_env_registered('PandaReach-v3')\n"
        "assert 'gymnasium_robotics' not in sys.modules\n"
        "ensure_env_registered('FetchReach-v4')\n"
        "import gymnasium\n"
        "gymnasium.make('FetchReach-v4').reset(seed=0)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert "Adroit" not in result.stderr  # gymnasium-robotics' import-time notice is swallowed


# ---------------------------------------------------------------------------------------------- registry
def test_fetch_registry():
    assert set(FETCH_CONTROLLERS) == {"Reach", "Push", "PickAndPlace"}
    assert set(CONTROLLERS) == {"Reach", "Push", "PickAndPlace", "Stack", "Slide"}  # the panda-gym registry is unchanged
    classes = {"Reach": FetchReachPDController, "Push": FetchPushPDController, "PickAndPlace": FetchPickAndPlacePDController}
    for env_id in FETCH_ENV_IDS:
        task = env_id.removeprefix("Fetch").removesuffix("-v4").removesuffix("Dense")
        controller = make_pd_controller(env_id, kp=10.0)
        assert type(controller) is classes[task] and controller.kp == 10.0
        assert isinstance(controller, PandaPDController)  # the rollout treats it as a PD controller (failures)
    assert type(make_pd_controller("PandaPush-v3")) is CONTROLLERS["Push"]
    with pytest.raises(NotImplementedError, match=FETCH_UNSUPPORTED_TASKS["Slide"]):
        make_pd_controller("FetchSlide-v4")
    with pytest.raises(NotImplementedError, match="v4"):
        make_pd_controller("FetchReach-v1")


@pytest.mark.parametrize("env_id", ["FetchReach-v4", "FetchPush-v4", PICK])
def test_layout_matches_the_env(env_id):
    env = gym.make(env_id)
    obs, _ = env.reset(seed=0)
    for _ in range(3):  # moving, so that the velocities are not all zero
        obs, *_ = env.step(np.array([0.5, -0.3, 0.2, -1.0]))
    controller = make_pd_controller(env_id)
    layout, base = controller.layout, env.unwrapped
    utils = base._utils
    observation = obs["observation"]
    assert observation.shape == (layout.size,) and env.action_space.shape == (controller.action_dim,)
    assert controller.has_gripper == (not base.block_gripper) and layout.n_objects == int(base.has_object)
    np.testing.assert_allclose(observation[layout.ee_position], utils.get_site_xpos(base.model, base.data, "robot0:grip"))
    grip_velocity = utils.get_site_xvelp(base.model, base.data, "robot0:grip")
    np.testing.assert_allclose(observation[layout.ee_velocity] / layout.step_duration, grip_velocity, atol=1e-6)
    np.testing.assert_allclose(layout.step_duration, base.dt)
    robot_qpos, robot_qvel = utils.robot_get_obs(base.model, base.data, base._model_names.joint_names)
    np.testing.assert_allclose(observation[layout.fingers], robot_qpos[-2:])  # the two finger joints
    np.testing.assert_allclose(observation[layout.fingers_velocity], robot_qvel[-2:] * base.dt)
    for item in layout.objects:
        position = utils.get_site_xpos(base.model, base.data, "object0")
        np.testing.assert_allclose(observation[item.position], position)
        np.testing.assert_allclose(observation[item.relative_position], position - observation[layout.ee_position])
        np.testing.assert_allclose(obs["achieved_goal"], position)
        rotation = rotations.mat2euler(utils.get_site_xmat(base.model, base.data, "object0"))
        np.testing.assert_allclose(observation[item.rotation], rotation, atol=1e-9)
        velocity = utils.get_site_xvelp(base.model, base.data, "object0") - grip_velocity
        np.testing.assert_allclose(observation[item.velocity], velocity * base.dt, atol=1e-9)
        angular_velocity = utils.get_site_xvelr(base.model, base.data, "object0")
        np.testing.assert_allclose(observation[item.angular_velocity], angular_velocity * base.dt, atol=1e-9)
    env.close()


# ---------------------------------------------------------------------------------------------- experts
@pytest.mark.parametrize(("env_id", "bound"), [("FetchReach-v4", 1.0), ("FetchPush-v4", 0.85), (PICK, 0.85)])
def test_expert_success(env_id, bound):
    # 100% over 100 episodes (docs/guide/fetch.md); a few episodes here
    result = evaluate_pd_controller(env_id, n_episodes=8, seed=0, n_envs=4)
    assert result["success_rate"] >= bound, result


def _pick_episode(seed: int, failure: FailureMode) -> tuple[bool, np.ndarray, np.ndarray]:
    """Success, object heights and grip-object distances of one PickAndPlace episode with an injected failure."""
    env = gym.make(PICK)
    obs, _ = env.reset(seed=seed)
    controller = make_pd_controller(PICK)
    state = controller.initial_state(1)
    state.inject_failure(np.array([True]), failure, drop_after=2)
    heights, gaps = [], []
    for _ in range(50):
        action, state = controller.predict(obs, state)
        obs, _, _, _, info = env.step(action)
        heights.append(obs["achieved_goal"][2])
        gaps.append(np.linalg.norm(obs["observation"][controller.layout.objects[0].relative_position]))
    env.close()
    return bool(info["is_success"]), np.array(heights), np.array(gaps)


def test_pick_and_place_failures():
    table = FetchPickAndPlacePDController.TABLE_OBJECT_Z
    seed = 1  # a goal in the air, far from the object: none of the failures reaches it by chance
    success, heights, _ = _pick_episode(seed, FailureMode.NONE)
    assert success and heights.max() > table + 0.05
    success, heights, gaps = _pick_episode(seed, FailureMode.OPEN_FINGER)
    assert not success and heights.max() < table + 0.01 and gaps[-1] > 0.05  # never lifted, left behind
    success, heights, gaps = _pick_episode(seed, FailureMode.DROP)
    assert not success and heights.max() > table + 0.02  # lifted...
    assert abs(heights[-1] - table) < 0.005 and gaps[-1] > 0.05  # ...and dropped on the table


def test_pd_expert_callback_fills_the_buffer():
    ensure_env_registered(PICK)
    env = make_vec_env(PICK, n_envs=2, seed=0)
    model = QTOpt("MultiInputPolicy", env, replay_buffer_class=HerHggReplayBuffer, seed=0, **TINY)
    model.learn(10, callback=PDExpertCallback(n_offline_steps=400, seed=0))
    buffer = model.replay_buffer
    assert buffer.size() * buffer.n_envs >= 400 and buffer.offline_fraction > 0.9
    env.close()


# ---------------------------------------------------------------------------------------------- HGG goals
def test_hgg_goal_reaches_observation_reward_and_marker():
    env = HGGGoalWrapper(gym.make("FetchPush-v4"))
    obs, _ = env.reset(seed=0)
    real_goal = obs["desired_goal"].copy()
    hgg_goal = obs["achieved_goal"] + np.array([0.1, 0.0, 0.0])
    # The first queued goal is achieved at reset (the env's _is_success): skipped, the second one is used.
    # The same seed again: the same initial state.
    env.set_hgg_goals(np.stack([obs["achieved_goal"] + 0.01, hgg_goal]))
    obs, info = env.reset(seed=0)
    assert info["hgg_goal"] and env.hgg_queue_size() == 0 and env.n_hgg_resets == 1
    np.testing.assert_allclose(obs["desired_goal"], hgg_goal)
    np.testing.assert_allclose(env.unwrapped.goal, hgg_goal)
    # The env computes reward and success against the new goal
    obs, reward, _, _, info = env.step(np.zeros(4))
    distance = np.linalg.norm(obs["achieved_goal"] - hgg_goal)
    assert reward == -float(distance > 0.05) and info["is_success"] == float(distance < 0.05)
    # The target marker follows unwrapped.goal at every render (gymnasium-robotics' _render_callback)
    base = env.unwrapped
    base._render_callback()
    site = base._mujoco.mj_name2id(base.model, base._mujoco.mjtObj.mjOBJ_SITE, "target0")
    np.testing.assert_allclose(base.data.site_xpos[site], hgg_goal, atol=1e-6)
    # The real tasks are recorded before the goal replacement
    initial, goals = env.get_recent_tasks()
    assert len(goals) == 2 and not np.allclose(goals[1], hgg_goal)
    np.testing.assert_allclose(goals, [real_goal, real_goal])
    np.testing.assert_allclose(initial[1], obs["achieved_goal"], atol=0.01)
    env.close()


# ---------------------------------------------------------------------------------------------- zoo, benchmarks
def test_yml_entries_and_benchmark_configs():
    with open(zoo_plugin.default_hyperparams_file()) as file:
        entries = yaml.safe_load(file)
    reach = entries["FetchReach-v4"]
    assert "callback" not in reach and reach["replay_buffer_class"] == "HerHggReplayBuffer"
    for env_id in ("FetchPush-v4", PICK):
        assert [next(iter(item)) for item in entries[env_id]["callback"]] == [
            "sb3_qtopt.PDExpertCallback",
            "sb3_qtopt.OfflinePretrainCallback",
        ]
        assert entries[env_id]["env_wrapper"] is None and entries[env_id]["replay_buffer_class"] == "EnergyDynamicBuffer"

    sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
    try:
        from configs import EXPERIMENTS, build
    finally:
        sys.path.pop(0)
    for name in ("fetch_pickplace_full_her", "fetch_pickplace_tqc_her", "fetch_push_full_her", "fetch_push_tqc_her"):
        assert EXPERIMENTS[name].env_id in FETCH_ENV_IDS and EXPERIMENTS[name].budget == 150_000
    # build() registers gymnasium-robotics itself and makes the PD-data model
    experiment = dataclasses.replace(EXPERIMENTS["fetch_pickplace_full_her"], budget=2_000)
    model, callbacks = build(experiment, seed=0)
    assert model.env.observation_space["observation"].shape == (25,)
    assert any(isinstance(callback, PDExpertCallback) for callback in callbacks)
    model.env.close()
