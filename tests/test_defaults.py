"""QTOpt's defaults by task: the one-liner on a goal env builds the object recipe, other envs keep today's values,
saved models keep what they were built with, and relabel_dones is refused where its assumption fails."""

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from envs import PointGoalEnv
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.save_util import load_from_zip_file, save_to_zip_file
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_qtopt import HerHggReplayBuffer, QTOpt
from sb3_qtopt.common.goal_envs import ends_on_success, sparse_goal_reward
from sb3_qtopt.qtopt.policies import QTOptPolicy
from sb3_qtopt.qtopt.settings import GENERIC_POLICY_DEFAULTS
from zoo_plugin.recipes import constructor_kwargs, read_entry

TINY = dict(net_arch=[32, 32])
# What a model built before the defaults depended on the task had, goal env or not.
TODAY = dict(tau=0.005, lagged_target_interval=1000, exploration_epsilon=0.1, target_bounds=None)
TODAY_POLICY = dict(action_heads="first", normalize_observations=False, action_penalty=0.0)


def settings(model: QTOpt) -> dict:
    policy = model.policy
    buffer = model.replay_buffer
    return dict(
        tau=model.tau,
        gamma=model.gamma,
        lagged_target_interval=model.lagged_target_interval,
        exploration_epsilon=model.exploration_epsilon,
        target_bounds=None if model.target_bounds is None else tuple(model.target_bounds),  # a list once saved (json)
        batch_size=model.batch_size,
        learning_rate=model.learning_rate,
        n_steps=model.n_steps,
        action_heads=policy.action_heads,
        normalize_observations=policy.normalize_observations,
        action_penalty=policy.action_penalty,
        net_arch=policy.net_arch,
        n_critics=policy.n_critics,
        cem=policy.cem_config,
        target_cem=policy.target_cem_config,
        buffer=type(buffer),
        relabel_dones=getattr(buffer, "relabel_dones", None),
        n_sampled_goal=getattr(buffer, "n_sampled_goal", None),
        goal_selection_strategy=getattr(buffer, "goal_selection_strategy", None),
    )


def test_the_one_liner_on_a_goal_env_builds_the_object_recipe():
    one_liner = QTOpt("MultiInputPolicy", gym.make("PandaPush-v3"), seed=0)
    recipe = QTOpt("MultiInputPolicy", gym.make("PandaPush-v3"), seed=0, **constructor_kwargs(read_entry("PandaPush-v3")))
    # Everything the zoo's recipe builds, but for the buffer's capacity and when learning starts (the entry's own).
    assert settings(one_liner) == settings(recipe)
    assert settings(one_liner)["target_bounds"] == (-20.0, 0.0) and settings(one_liner)["relabel_dones"] is True
    assert (one_liner.buffer_size, one_liner.learning_starts) == (1_000_000, 100)
    assert (recipe.buffer_size, recipe.learning_starts) == (200_000, 1000)
    # Kept resolved, so that a saved model says what it was built with.
    assert {key: one_liner.policy_kwargs[key] for key in TODAY_POLICY} == dict(
        action_heads="mean", normalize_observations=True, action_penalty=0.2
    )


def test_other_envs_keep_todays_defaults():
    model = QTOpt("MlpPolicy", "Pendulum-v1", policy_kwargs=TINY, seed=0)
    assert {key: getattr(model, key) for key in TODAY} == TODAY
    assert {key: getattr(model.policy, key) for key in TODAY_POLICY} == TODAY_POLICY
    assert type(model.replay_buffer) is ReplayBuffer


def test_explicit_values_win_over_the_defaults_by_task():
    model = QTOpt(
        "MultiInputPolicy",
        gym.make("PandaReach-v3"),
        policy_kwargs={**TINY, **TODAY_POLICY},
        replay_buffer_kwargs=dict(relabel_dones=False),
        seed=0,
        **TODAY,
    )
    assert {key: getattr(model, key) for key in TODAY} == TODAY
    assert {key: getattr(model.policy, key) for key in TODAY_POLICY} == TODAY_POLICY
    assert model.replay_buffer.relabel_dones is False
    # None in policy_kwargs is "by task", as the policy's own default; other options keep their own None.
    kwargs = dict(**TINY, action_heads=None, target_cem_samples=None)
    model = QTOpt("MultiInputPolicy", gym.make("PandaReach-v3"), policy_kwargs=kwargs, seed=0)
    assert model.policy.action_heads == "mean"
    assert model.policy.target_cem_config.n_samples == model.policy.cem_config.n_samples == 64  # not the 16 of the default


def test_the_policy_resolves_its_options_from_its_observation_space():
    goal_env, box_env = PointGoalEnv(), gym.make("Pendulum-v1")
    goal = QTOptPolicy(goal_env.observation_space, goal_env.action_space, lambda _: 1e-3, **TINY)
    box = QTOptPolicy(box_env.observation_space, box_env.action_space, lambda _: 1e-3, **TINY)
    assert (goal.action_heads, goal.normalize_observations, goal.action_penalty) == ("mean", True, 0.2)
    assert (box.action_heads, box.normalize_observations, box.action_penalty) == ("first", False, 0.0)


def test_task_properties_are_read_from_the_env():
    push, dense = DummyVecEnv([lambda: gym.make("PandaPush-v3")]), DummyVecEnv([lambda: gym.make("PandaPushDense-v3")])
    point = DummyVecEnv([PointGoalEnv])
    assert ends_on_success(push) is True and sparse_goal_reward(push)
    assert ends_on_success(dense) is True and not sparse_goal_reward(dense)
    assert ends_on_success(point) is None and sparse_goal_reward(point)  # it says nothing of its episode ends
    # A dense reward: no -1/0 bounds, and success cannot be read from a relabelled reward.
    model = QTOpt("MultiInputPolicy", dense, policy_kwargs=TINY, seed=0)
    assert model.target_bounds is None and model.replay_buffer.relabel_dones is False
    model = QTOpt("MultiInputPolicy", point, policy_kwargs=TINY, seed=0)
    assert model.target_bounds == (-20.0, 0.0) and model.replay_buffer.relabel_dones is False


@pytest.mark.parametrize("task", ["Reach", "Push", "Slide", "PickAndPlace", "Stack", "Flip"])
def test_every_panda_task_ends_on_success_with_a_sparse_reward(task):
    sparse, dense = DummyVecEnv([lambda: gym.make(f"Panda{task}-v3")]), DummyVecEnv([lambda: gym.make(f"Panda{task}Dense-v3")])
    assert ends_on_success(sparse) is True and sparse_goal_reward(sparse)  # Flip's goal is a quaternion
    assert ends_on_success(dense) is True and not sparse_goal_reward(dense)
    sparse.close(), dense.close()


def predictions(model: QTOpt, env: gym.Env) -> np.ndarray:
    return np.stack([model.predict(env.reset(seed=seed)[0], deterministic=True)[0] for seed in range(4)])


def test_save_load_keeps_the_resolved_defaults(tmp_path):
    env = gym.make("PandaReach-v3")
    model = QTOpt("MultiInputPolicy", env, policy_kwargs=TINY, learning_starts=50, seed=0)
    model.learn(100)
    model.save(tmp_path / "model")
    loaded = QTOpt.load(tmp_path / "model", env=gym.make("PandaReach-v3"))
    assert settings(loaded) == settings(model)
    np.testing.assert_array_equal(predictions(loaded, env), predictions(model, env))


def test_a_model_saved_before_the_defaults_by_task_loads_as_it_was_built(tmp_path):
    # Built as the one-liner built a goal env before: today's values, the acting options absent from policy_kwargs.
    env = gym.make("PandaReach-v3")
    model = QTOpt(
        "MultiInputPolicy",
        env,
        policy_kwargs={**TINY, **TODAY_POLICY},
        replay_buffer_kwargs=dict(relabel_dones=False),
        learning_starts=50,
        seed=0,
        **TODAY,
    )
    model.learn(100)
    model.save(tmp_path / "model.zip")
    data, params, variables = load_from_zip_file(tmp_path / "model.zip")
    data["policy_kwargs"] = {key: value for key, value in data["policy_kwargs"].items() if key not in TODAY_POLICY}
    assert data["policy_kwargs"] == TINY
    save_to_zip_file(tmp_path / "model.zip", data=data, params=params, pytorch_variables=variables)

    loaded = QTOpt.load(tmp_path / "model.zip", env=gym.make("PandaReach-v3"))
    assert {key: getattr(loaded.policy, key) for key in TODAY_POLICY} == TODAY_POLICY == GENERIC_POLICY_DEFAULTS
    assert {key: getattr(loaded, key) for key in TODAY} == TODAY
    np.testing.assert_array_equal(predictions(loaded, env), predictions(model, env))


def test_relabel_dones_is_refused_for_an_env_that_does_not_end_on_success():
    pytest.importorskip("gymnasium_robotics")
    from sb3_qtopt.common.envs import ensure_gymnasium_robotics_registered

    ensure_gymnasium_robotics_registered()
    fetch = DummyVecEnv([lambda: gym.make("FetchReach-v4")])
    assert ends_on_success(fetch) is False and sparse_goal_reward(fetch)
    # The one-liner leaves it off there (Fetch's episodes never end on success) ...
    assert QTOpt("MultiInputPolicy", fetch, policy_kwargs=TINY).replay_buffer.relabel_dones is False
    # ... and asking for it names the argument and the fix.
    with pytest.raises(ValueError, match=r"relabel_dones=True .* do not end on success .* pass relabel_dones=False"):
        HerHggReplayBuffer(1000, fetch.observation_space, fetch.action_space, fetch, relabel_dones=True)


def transition(env: DummyVecEnv) -> tuple:
    obs = env.reset()
    return obs, obs, np.zeros((1, *env.action_space.shape), dtype=np.float32)


def test_relabel_dones_refuses_transitions_that_contradict_it():
    # An env that says nothing of its episode ends is checked on its transitions.
    point = DummyVecEnv([PointGoalEnv])
    buffer = HerHggReplayBuffer(1000, point.observation_space, point.action_space, point, relabel_dones=True)
    obs, next_obs, action = transition(point)
    buffer.add(obs, next_obs, action, np.array([-1.0]), np.array([False]), [{}])
    buffer.add(obs, next_obs, action, np.array([-1.0]), np.array([True]), [{"TimeLimit.truncated": True}])
    buffer.add(obs, next_obs, action, np.array([-1.0]), np.array([True]), [{}])  # a failure may end an episode too
    assert buffer.size() == 3
    with pytest.raises(ValueError, match=r"relabel_dones=True .* goes on where the goal is reached.*relabel_dones=False"):
        buffer.add(obs, next_obs, action, np.array([0.0]), np.array([False]), [{}])
    with pytest.raises(ValueError, match=r"is_success'\] is True with reward -0.03.*relabel_dones=False"):
        buffer.add(obs, next_obs, action, np.array([-0.03]), np.array([True]), [{"is_success": True}])
    assert buffer.size() == 3
    # Without relabel_dones the same transitions are stored as they come.
    plain = HerHggReplayBuffer(1000, point.observation_space, point.action_space, point)
    plain.add(obs, next_obs, action, np.array([0.0]), np.array([False]), [{}])
    assert plain.size() == 1


def test_panda_gym_ends_its_episodes_on_success_so_relabelled_dones_hold():
    # The goal put where the gripper is: the next step is a success, and panda-gym ends the episode there.
    env = gym.make("PandaReach-v3")
    obs, _ = env.reset(seed=0)
    env.unwrapped.task.goal = obs["achieved_goal"].copy()
    _, reward, terminated, truncated, info = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    assert (reward, terminated, truncated, info["is_success"]) == (0.0, True, False, True)
    # So the one-liner's buffer (relabel_dones on) stores a real run without complaint.
    model = QTOpt("MultiInputPolicy", gym.make("PandaReach-v3"), policy_kwargs=TINY, learning_starts=300, seed=0)
    assert model.replay_buffer.relabel_dones is True
    model.learn(300)
    stored = model.replay_buffer
    rewards, dones = stored.rewards[: stored.size()], stored.dones[: stored.size()] * (1 - stored.timeouts[: stored.size()])
    np.testing.assert_array_equal(dones, (rewards >= 0).astype(np.float32))


def test_the_one_liner_benchmark_configurations_differ_from_the_recipes_only_by_the_defaults():
    sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
    try:
        import configs
    finally:
        sys.path.pop(0)
    for one_liner, recipe in (("pickplace_oneliner", "pickplace_recipe"), ("push_oneliner", "push_recipe")):
        built = {}
        for name in (one_liner, recipe):
            model, callbacks = configs.build(configs.EXPERIMENTS[name], seed=0)
            model.get_env().close()
            steps = [
                (type(callback).__name__, getattr(callback, "n_offline_steps", getattr(callback, "gradient_steps", 0)))
                for callback in callbacks
            ]
            built[name] = (settings(model), model.buffer_size, steps, model.learning_starts)
        # The same model, expert data and pre-training; only learning_starts is the entry's own (100 against 1000).
        assert built[one_liner][:3] == built[recipe][:3]
        assert (built[one_liner][3], built[recipe][3]) == (100, 1000)
        assert configs.EXPERIMENTS[one_liner].buffer == "default" and configs.EXPERIMENTS[one_liner].model_kwargs == {}
