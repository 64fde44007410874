"""DiscreteGripperWrapper: the hybrid space of the robot tasks, the terminate action, the PD experts driving it."""

import importlib.util
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.env_util import make_vec_env
from zoo_settings import PD_CALLBACKS, TINY_PARAMS

from sb3_qtopt import PDExpertCallback, QTOpt
from sb3_qtopt.common.evaluation import evaluate_success
from sb3_qtopt.experts import evaluate_pd_controller, make_pd_controller
from sb3_qtopt.hybrid import (
    HYBRID_ENV_IDS,
    DiscreteGripperWrapper,
    HybridActionExpert,
    HybridActionLayout,
    continuous_env_id,
    to_hybrid,
)
from sb3_qtopt.offline import add_offline_data, collect_offline_dataset

PICK = "PandaPickAndPlace-v3"
PICK_HYBRID = "PandaPickAndPlaceHybrid-v3"
HAS_FETCH = importlib.util.find_spec("mujoco") is not None and importlib.util.find_spec("gymnasium_robotics") is not None
needs_fetch = pytest.mark.skipif(not HAS_FETCH, reason="the Fetch tasks need MuJoCo: pip install 'sb3-qtopt[fetch]'")
FINGERS_WIDTH = 6  # index of the fingers' width in panda-gym's observation (free gripper)


def fetch_env(env_id: str) -> gym.Env:
    from sb3_qtopt.common.envs import ensure_gymnasium_robotics_registered

    ensure_gymnasium_robotics_registered(env_id)
    return gym.make(env_id)


def test_the_hybrid_space_and_the_registered_id():
    env = gym.make(PICK_HYBRID)
    assert env.action_space == spaces.Dict(arm=spaces.Box(-1, 1, (3,), np.float32), gripper=spaces.Discrete(2))
    assert env.observation_space == gym.make(PICK).observation_space
    # One time limit, outside the wrapper, with the continuous env's episode length
    assert env.spec.max_episode_steps == 50 and env.spec.id == PICK_HYBRID
    assert str(env).count("TimeLimit") == 1
    with_terminate = DiscreteGripperWrapper(gym.make(PICK), terminate_action=True)
    assert set(with_terminate.action_space.spaces) == {"arm", "gripper", "terminate"}
    assert continuous_env_id(PICK_HYBRID) == PICK and continuous_env_id(PICK) == PICK
    assert set(HYBRID_ENV_IDS) <= set(gym.registry)


def test_registering_imports_no_simulator():
    code = (
        "import sys, gymnasium as gym, sb3_qtopt.hybrid\n"
        f"assert {PICK_HYBRID!r} in gym.registry\n"
        "simulators = {'panda_gym', 'pybullet', 'mujoco'} & set(sys.modules)\n"
        "assert not simulators, sorted(simulators)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]


def test_gripper_choices_open_and_close_the_fingers():
    env = gym.make(PICK_HYBRID)
    obs, _ = env.reset(seed=0)
    arm = np.zeros(3, np.float32)
    for _ in range(5):
        obs, *_ = env.step({"arm": arm, "gripper": 1})
    closed = obs["observation"][FINGERS_WIDTH]
    for _ in range(5):
        obs, *_ = env.step({"arm": arm, "gripper": 0})
    opened = obs["observation"][FINGERS_WIDTH]
    assert closed < 0.01 and opened > 0.07, (closed, opened)
    wrapper = env.get_wrapper_attr("action")
    np.testing.assert_array_equal(wrapper({"arm": np.ones(3), "gripper": 0}), [1, 1, 1, 1])
    np.testing.assert_array_equal(wrapper({"arm": np.ones(3), "gripper": 1}), [1, 1, 1, -1])


def test_to_hybrid_maps_the_finger_sign_and_batches():
    actions = np.array([[0.1, -0.2, 0.3, 1.0], [0.0, 0.5, -0.5, -1.0], [0.2, 0.2, 0.2, -0.01]], np.float32)
    hybrid = to_hybrid(actions, terminate_action=True)
    np.testing.assert_array_equal(hybrid["arm"], actions[:, :3])
    np.testing.assert_array_equal(hybrid["gripper"], [0, 1, 1])  # negative: close
    np.testing.assert_array_equal(hybrid["terminate"], [0, 0, 0])
    single = to_hybrid(actions[1])
    assert single["arm"].shape == (3,) and int(single["gripper"]) == 1 and "terminate" not in single
    wrapper = DiscreteGripperWrapper(gym.make(PICK))
    assert wrapper.action_space.contains(wrapper.to_hybrid(actions[0]))
    # The PD experts' finger commands are +-1: their actions go through the wrapper unchanged
    for action in actions[:2]:
        np.testing.assert_array_equal(wrapper.action(wrapper.to_hybrid(action)), action)
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 4\)"):
        to_hybrid(actions[:, :3])


def test_blocked_gripper_is_refused_unless_terminate():
    with pytest.raises(ValueError, match=r"PandaPush-v3 has a blocked gripper.*terminate_action=True"):
        DiscreteGripperWrapper(gym.make("PandaPush-v3"))
    env = DiscreteGripperWrapper(gym.make("PandaPush-v3"), terminate_action=True)
    assert set(env.action_space.spaces) == {"arm", "terminate"}
    assert env.action({"arm": np.ones(3), "terminate": 0}).shape == (3,)
    with pytest.raises(ValueError, match="end-effector action Box"):
        DiscreteGripperWrapper(gym.make("Pendulum-v1"))


def test_random_actions_pass_the_passive_checker():
    # gym.make puts gymnasium's PassiveEnvChecker around the wrapper; panda-gym itself fails check_env's determinism
    # checks (its resets and PyBullet steps do not repeat), so the full checker runs on Fetch below
    env = gym.make(PICK_HYBRID)
    env.action_space.seed(0)
    obs, _ = env.reset(seed=0)
    for _ in range(60):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs) and reward in (-1.0, 0.0) and "is_success" in info
        if terminated or truncated:
            obs, _ = env.reset()


def test_terminate_ends_the_episode_judged_at_that_step():
    env = DiscreteGripperWrapper(gym.make(PICK), terminate_action=True)
    obs, _ = env.reset(seed=1)
    obs, reward, terminated, truncated, info = env.step({"arm": np.zeros(3), "gripper": 0, "terminate": 0})
    assert not terminated and "terminated_by_agent" not in info
    obs, reward, terminated, truncated, info = env.step({"arm": np.zeros(3), "gripper": 0, "terminate": 1})
    assert terminated and not truncated and info["terminated_by_agent"] and not info["is_success"]
    # The reward is the env's for the reached state: what compute_reward (and so HER) gives
    assert reward == -1.0 == env.unwrapped.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)


def test_a_priced_termination_in_step_and_in_compute_reward():
    env = DiscreteGripperWrapper(gym.make("PandaReach-v3"), terminate_action=True, terminate_failure_reward=-20.0)
    obs, _ = env.reset(seed=0)
    assert env.step({"arm": np.zeros(3), "terminate": 0})[1] == -1.0
    obs, reward, terminated, _, info = env.step({"arm": np.zeros(3), "terminate": 1})
    assert terminated and reward == -20.0 and not info["is_success"]
    # HER's relabelled rewards (infos passed with copy_info_dict=True): priced where the agent ended short of the goal
    goal = obs["achieved_goal"]
    achieved = np.stack([goal, goal, goal + 0.5, goal + 0.5])
    desired = np.stack([goal] * 4)
    infos = np.array([{"terminated_by_agent": True}, {}, {"terminated_by_agent": True}, {}])
    np.testing.assert_array_equal(env.compute_reward(achieved, desired, infos), [0.0, 0.0, -20.0, -1.0])
    assert env.get_wrapper_attr("compute_reward")(achieved[2], desired[2], {"terminated_by_agent": True}) == -20.0
    with pytest.raises(ValueError, match="terminate_action=True"):
        DiscreteGripperWrapper(gym.make(PICK), terminate_failure_reward=-20.0)


@needs_fetch
def test_fetch_passes_the_env_checker_and_terminates_on_success():
    env = DiscreteGripperWrapper(fetch_env("FetchPickAndPlace-v4"), terminate_action=True)
    assert env.spec.id == "FetchPickAndPlace-v4" and env.spec.additional_wrappers[-1].kwargs["terminate_action"]
    check_env(env, skip_render_check=True)
    expert = HybridActionExpert.for_env(make_pd_controller("FetchPickAndPlace-v4"), env)
    obs, _ = env.reset(seed=0)
    state, start, info = None, np.array([True]), {"is_success": False}
    for _ in range(50):  # Fetch episodes do not end on success: the agent ends them
        action, state = expert.predict(obs, state, start)
        start = np.array([False])
        if info["is_success"]:
            action["terminate"] = 1
        obs, reward, terminated, _, info = env.step(action)
        if terminated:
            break
    assert terminated and info["terminated_by_agent"] and info["is_success"] and reward == 0.0
    blocked = DiscreteGripperWrapper(fetch_env("FetchPush-v4"), terminate_action=True)
    assert set(blocked.action_space.spaces) == {"arm", "terminate"}
    assert blocked.action({"arm": np.ones(3), "terminate": 1})[3] == 0.0  # Fetch's ignored finger entry


def test_pd_expert_succeeds_on_the_wrapped_env_as_on_the_continuous_one():
    continuous = evaluate_success(make_pd_controller(PICK), PICK, n_episodes=20, n_envs=4)
    hybrid = evaluate_success(HybridActionExpert(make_pd_controller(PICK)), PICK_HYBRID, n_episodes=20, n_envs=4)
    assert continuous["success_rate"] >= 0.9
    assert hybrid == continuous  # the same episodes: the expert's finger commands are already open/close
    assert evaluate_pd_controller(PICK_HYBRID, n_episodes=4, env_kwargs={"terminate_action": True})["success_rate"] == 1.0


def test_offline_data_of_the_wrapped_env_in_a_her_buffer():
    env = make_vec_env(PICK_HYBRID, n_envs=2, seed=0)
    dataset = collect_offline_dataset(env, 300, mixture="paper", seed=0)
    layout = HybridActionLayout(env.action_space)
    # Flat actions: the arm in [-1, 1], then the gripper's one-hot block (what QTOpt's buffers store)
    assert dataset.actions.shape == (300, layout.flat_dim) == (300, 5)
    np.testing.assert_array_equal(dataset.actions[:, 3:].sum(axis=1), 1.0)
    assert set(np.unique(dataset.actions[:, 3:])) == {0.0, 1.0} and np.abs(dataset.actions[:, :3]).max() <= 1.0
    assert dataset.success_rate > 0.3 and {"pd", "random"} <= set(dataset.episode_kinds)
    buffer = HerReplayBuffer(2_000, env.observation_space, layout.flat_space, env=env, n_envs=2)
    assert add_offline_data(buffer, dataset) == 300
    batch = buffer.sample(256)
    # Rewards of the relabelled goals come from the wrapped env's compute_reward: panda-gym's 5 cm threshold
    achieved, goal = batch.next_observations["achieved_goal"].numpy(), batch.observations["desired_goal"].numpy()
    rewards = batch.rewards.numpy().ravel()
    np.testing.assert_array_equal(rewards, -(np.linalg.norm(achieved - goal, axis=1) > 0.05).astype(np.float32))
    assert (rewards == 0).any() and (rewards == -1).any()
    env.close()


def test_offline_data_of_a_blocked_gripper_with_terminate():
    env = make_vec_env(
        "PandaPush-v3", n_envs=1, seed=0, wrapper_class=DiscreteGripperWrapper, wrapper_kwargs={"terminate_action": True}
    )
    dataset = collect_offline_dataset(env, 300, mixture="pd_episode", seed=0)
    assert dataset.actions.shape == (300, 5)  # the arm, then terminate's one-hot block
    expert_steps = np.repeat(dataset.episode_kinds == "pd", dataset.episode_lengths)
    # The expert never terminates; random steps choose uniformly, so random episodes end after two steps on average
    np.testing.assert_array_equal(dataset.actions[expert_steps, 3:], [[1.0, 0.0]] * int(expert_steps.sum()))
    assert (dataset.actions[~expert_steps, 4] == 1.0).any() and dataset.success_rate > 0.5
    env.close()


@pytest.mark.slow
def test_qtopt_learns_the_wrapped_reach_with_the_expert():
    # Reach's gripper is blocked: the hybrid part is the terminate action, priced at -1 / (1 - gamma) when it fails
    def make_env() -> gym.Env:
        return DiscreteGripperWrapper(gym.make("PandaReach-v3"), terminate_action=True, terminate_failure_reward=-20.0)

    model = QTOpt(
        "MultiInputPolicy",
        make_env(),
        policy_kwargs=dict(net_arch=[64, 64]),
        replay_buffer_kwargs=dict(copy_info_dict=True),
        seed=0,
    )
    assert model.gamma == 0.95
    expert = PDExpertCallback(n_offline_steps=500, seed=0)
    model.learn(1500, callback=expert)
    assert expert.offline_steps == 500 and expert.dataset.actions.shape == (500, 5)  # arm, then terminate's one-hot
    env, successes = make_env(), []
    for episode in range(10):
        obs, _ = env.reset(seed=1000 + episode)
        done = False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            assert env.action_space.contains(action)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        successes.append(info["is_success"])
    # An untrained policy reaches about 1 goal in 10 (and quits at once under the env's reward of a termination)
    assert np.mean(successes) >= 0.5, successes


@pytest.mark.slow
def test_zoo_trains_the_hybrid_entry(tmp_path):
    # The yml entry of the hybrid id, with tiny settings and its callbacks shortened; the plugin registers the id
    params = [*TINY_PARAMS, PD_CALLBACKS]
    command = [sys.executable, "-m", "rl_zoo3.train", "--algo", "qtopt", "--env", PICK_HYBRID, "-n", "150"]
    command += ["--seed", "0", "-f", str(tmp_path), "-params", *params]
    result = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert "PDExpertCallback: 100 offline transitions (generated" in result.stdout
    [saved] = tmp_path.glob(f"qtopt/{PICK_HYBRID}_1/{PICK_HYBRID}.zip")
    env = gym.make(PICK_HYBRID)
    model = QTOpt.load(saved, env=env)
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert env.action_space.contains(action)
