"""ExpertCallback with experts other than the panda-gym PD controllers, on a Box env and a small goal env."""

import re
from pathlib import Path

import numpy as np
import pytest
from envs import PointGoalEnv
from stable_baselines3 import SAC
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecEnv

from sb3_qtopt import ExpertCallback, HerHggReplayBuffer, PDExpertCallback
from sb3_qtopt.experts import EPISODE_KINDS, FailureMode, make_pd_controller
from sb3_qtopt.experts.mixture import resolve_mixture
from sb3_qtopt.offline import collect_expert_dataset
from sb3_qtopt.offline.adapters import check_failures_supported

TINY = dict(net_arch=[16])


def swing_up(obs: np.ndarray) -> np.ndarray:
    """Pendulum-v1 expert: energy pumping, PD control near the top; batched (n_envs, 3) -> (n_envs, 1)."""
    cos, sin, velocity = obs[:, 0], obs[:, 1], obs[:, 2]
    energy = 0.5 * velocity**2 + 15.0 * (cos - 1.0)
    pump = np.where(energy < 0, 2.0 * np.sign(velocity + 1e-6), -0.5 * velocity)
    return np.clip(np.where(cos > 0.95, -10.0 * np.arctan2(sin, cos) - 2.0 * velocity, pump), -2.0, 2.0)[:, None]


def to_goal(obs: dict[str, np.ndarray]) -> np.ndarray:
    """PointGoalEnv expert: straight to the goal."""
    return np.clip(5.0 * (obs["desired_goal"] - obs["achieved_goal"]), -1.0, 1.0)


def pendulum(n_envs: int, episode_length: int = 20) -> VecEnv:
    return make_vec_env("Pendulum-v1", n_envs=n_envs, seed=0, env_kwargs=dict(max_episode_steps=episode_length))


def point(n_envs: int) -> VecEnv:
    return make_vec_env(PointGoalEnv, n_envs=n_envs, seed=0, env_kwargs=dict(episode_length=10))


def goal_learner(env: VecEnv, buffer_size: int) -> SAC:
    """A tiny SAC with a HerHggReplayBuffer, the learner the goal-env experts fill."""
    return SAC(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerHggReplayBuffer,
        buffer_size=buffer_size,
        learning_starts=10,
        batch_size=32,
        policy_kwargs=TINY,
        seed=0,
    )


def expert_steps(dataset, expected_scaled: np.ndarray) -> np.ndarray:
    """Which recorded actions are the expert's (its action at the recorded observation)."""
    return np.isclose(dataset.actions, expected_scaled, atol=1e-5).all(axis=1)


def step_observations(dataset):
    """Observation of each step (``o_t`` of each transition), in dataset order."""
    episode_of_step = np.repeat(np.arange(dataset.n_episodes), dataset.episode_lengths)
    rows = np.arange(dataset.n_steps) + episode_of_step
    if isinstance(dataset.observations, dict):
        return {key: value[rows] for key, value in dataset.observations.items()}
    return dataset.observations[rows]


def split_by_episode(values: np.ndarray, dataset) -> list[np.ndarray]:
    return np.split(values, np.cumsum(dataset.episode_lengths)[:-1])


def test_callable_expert_fills_box_buffer():
    env = pendulum(n_envs=2)
    model = SAC("MlpPolicy", env, buffer_size=5000, learning_starts=10, batch_size=32, policy_kwargs=TINY, seed=0)
    callback = ExpertCallback(swing_up, n_offline_steps=2000, seed=0)
    model.learn(40, callback=callback)
    dataset, buffer = callback.dataset, model.replay_buffer
    assert callback.offline_steps == 2000 and model.num_timesteps == 40
    assert buffer.size() * buffer.n_envs == 2000 + 40
    # The buffer holds each slot's stream of episodes, actions scaled to [-1, 1] as SB3 stores them
    np.testing.assert_array_equal(buffer.actions[:1000, 0], dataset.actions[:1000])
    np.testing.assert_array_equal(buffer.actions[:1000, 1], dataset.actions[1000:])
    assert buffer.dones[999].all() and np.abs(dataset.actions).max() <= 1.0

    # Mixture proportions over 100 episodes of 20 steps (default mixture: the paper's kinds, no failures)
    kinds = dataset.episode_kinds
    assert dataset.n_episodes == 100 and set(kinds) == set(EPISODE_KINDS)
    for kind, share in zip(EPISODE_KINDS, (0.56, 0.20, 0.24), strict=True):
        assert abs(np.mean(kinds == kind) - share) < 0.12, kind
    assert set(dataset.episode_failures) == {"none"}
    # Expert episodes are the expert's actions (torque / 2), random ones are not, mixed ones one random segment
    mine = split_by_episode(expert_steps(dataset, swing_up(step_observations(dataset)) / 2.0), dataset)
    for kind, steps in zip(kinds, mine, strict=True):
        if kind == "pd":
            assert steps.all()
        elif kind == "random":
            assert not steps.any()
        else:
            random_steps = np.flatnonzero(~steps)
            assert 1 <= len(random_steps) <= 10 and np.all(np.diff(random_steps) == 1)


def test_sb3_model_expert_on_goal_env_with_offline_share():
    expert = SAC("MultiInputPolicy", point(1), policy_kwargs=TINY, seed=1)
    env = point(n_envs=2)
    model = goal_learner(env, buffer_size=2000)
    callback = ExpertCallback(expert, n_offline_steps=400, mixture={"pd": 0.5, "random": 0.5, "pd_random": 0.0}, seed=0)
    model.learn(40, callback=callback)
    dataset, buffer = callback.dataset, model.replay_buffer
    assert dataset.metadata["expert"] == "SAC" and dataset.metadata["mixture"]["pd"] == 0.5
    # 200 offline steps per slot are 20 whole episodes, 20 online steps per env 2 more: the share is exact
    assert buffer.offline_markers[:200].all() and not buffer.offline_markers[200:220].any()
    assert buffer.offline_fraction == pytest.approx(400 / 440)
    actions, _ = expert.predict(step_observations(dataset), deterministic=True)
    mine = split_by_episode(expert_steps(dataset, actions), dataset)
    for kind, steps in zip(dataset.episode_kinds, mine, strict=True):
        assert steps.all() if kind == "pd" else not steps.any()
    assert {"pd", "random"} == set(dataset.episode_kinds)
    samples = buffer.sample(64)  # HER relabelling over the offline episodes
    assert samples.actions.shape == (64, 2) and set(samples.rewards.unique().tolist()) <= {-1.0, 0.0}


class ScriptedExpert:
    """A user expert with SB3's predict and the optional failure and replanning hooks; records the calls."""

    def __init__(self) -> None:
        self.failures: list[str] = []
        self.replans = 0
        self.episode_starts = 0

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.episode_starts += int(np.sum(episode_start))
        return to_goal(obs), state

    def inject_failure(self, mask: np.ndarray, failure: FailureMode, drop_after: int) -> None:
        self.failures.extend([str(failure)] * int(np.sum(mask)))

    def replan(self, mask: np.ndarray) -> None:
        self.replans += int(np.sum(mask))


def test_predict_expert_with_failure_hooks():
    expert = ScriptedExpert()
    dataset = collect_expert_dataset(point(1), expert, 600, mixture="paper", seed=0)
    n = dataset.n_episodes
    # One injection per started episode (the last one starts after the budget is spent), in episode order
    assert expert.failures[:n] == list(dataset.episode_failures) and len(expert.failures) in (n, n + 1)
    assert {"open_finger", "drop"} <= set(dataset.episode_failures)
    assert expert.episode_starts == n  # predict sees episode_start at each episode's first step
    # Replanning after each random segment that ends inside its episode
    assert 0 < expert.replans <= np.sum(dataset.episode_kinds == "pd_random")


def test_failure_mixture_refused():
    with pytest.raises(ValueError, match=r"expert 'swing_up' cannot inject them.*mixture='no_failures'"):
        ExpertCallback(swing_up, n_offline_steps=100, mixture="paper")
    model_expert = SAC("MlpPolicy", pendulum(1), policy_kwargs=TINY)
    with pytest.raises(ValueError, match="expert 'SAC' cannot inject"):
        collect_expert_dataset(pendulum(1), model_expert, 100, mixture={"drop": 0.2})
    # PD controllers take failures (they only apply where the task has a gripper), as do experts with the hook
    for expert in (make_pd_controller("PandaPush-v3"), make_pd_controller("PandaPickAndPlace-v3"), ScriptedExpert()):
        check_failures_supported(expert, resolve_mixture("paper"))
    assert isinstance(PDExpertCallback(n_offline_steps=10), ExpertCallback)


def test_callable_contract_is_batched():
    def one_action(obs):
        return np.zeros(1, dtype=np.float32)  # written for a single observation

    with pytest.raises(ValueError, match=r"shape \(1,\), expected \(2, 1\).*batched observations"):
        collect_expert_dataset(pendulum(2), one_action, 10)
    with pytest.raises(TypeError, match="predict"):
        collect_expert_dataset(pendulum(2), "not an expert", 10)


def test_loaded_buffer_is_not_filled_again(tmp_path):
    model = SAC("MlpPolicy", pendulum(1), buffer_size=1000, learning_starts=10, policy_kwargs=TINY, seed=0)
    model.learn(10, callback=ExpertCallback(swing_up, n_offline_steps=100, seed=0))
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    restored = SAC("MlpPolicy", pendulum(1), buffer_size=1000, learning_starts=10, policy_kwargs=TINY, seed=0)
    restored.load_replay_buffer(tmp_path / "buffer.pkl")
    callback = ExpertCallback(swing_up, n_offline_steps=100, seed=0)
    restored.learn(10, callback=callback)
    assert callback.offline_steps == 100 and callback.dataset is None
    assert restored.replay_buffer.size() == 100 + 10 + 10


def docs_example() -> str:
    text = (Path(__file__).parent.parent / "docs" / "guide" / "experts.md").read_text()
    return re.search(r"<!-- example: own expert -->\n```python\n(.*?)```", text, re.S).group(1)


@pytest.mark.slow
def test_docs_example_runs(capsys):
    exec(compile(docs_example(), "docs/guide/experts.md", "exec"), {})
    mean_reward = float(re.search(r"mean episode reward: (-?\d+)", capsys.readouterr().out).group(1))
    assert mean_reward > -600  # random actions score about -1200, the expert about -150


def test_expert_named_by_import_path_as_in_a_yml_file():
    """rl-zoo3 builds the callback from a yml-style entry: the expert is an import path plus its kwargs."""
    from rl_zoo3.utils import get_callback_list

    entry = {
        "sb3_qtopt.ExpertCallback": {
            "expert": "envs:GoalSeekingExpert",
            "expert_kwargs": {"gain": 2.0},
            "n_offline_steps": 200,
            "mixture": "no_failures",
            "seed": 0,
        }
    }
    [callback] = get_callback_list({"callback": [entry]})
    assert isinstance(callback, ExpertCallback) and callback.expert.gain == 2.0
    model = goal_learner(point(1), buffer_size=1000)
    model.learn(10, callback=callback)
    dataset = callback.dataset
    assert callback.offline_steps == 200 and dataset.metadata["expert"] == "GoalSeekingExpert"
    observations = step_observations(dataset)
    expected = np.clip(2.0 * (observations["desired_goal"] - observations["achieved_goal"]), -1.0, 1.0)
    mine = split_by_episode(expert_steps(dataset, expected), dataset)
    kinds = np.asarray(dataset.episode_kinds)
    assert all(steps.all() for steps in np.asarray(mine)[kinds == "pd"])
    assert not any(steps.any() for steps in np.asarray(mine)[kinds == "random"])
    # A function is taken as it is (dotted path form)
    assert ExpertCallback("test_expert_callback.to_goal", n_offline_steps=10).expert is to_goal


@pytest.mark.parametrize(
    ("expert", "expert_kwargs", "error", "message"),
    [
        ("envs:NoSuchExpert", None, ValueError, "expert='envs:NoSuchExpert' cannot be imported"),
        ("no_such_module.Expert", None, ValueError, "cannot be imported"),
        ("GoalSeekingExpert", None, ValueError, "is not an import path"),
        ("test_expert_callback.to_goal", {"gain": 1.0}, ValueError, "expert_kwargs=.* only apply"),
        (None, {"gain": 1.0}, ValueError, "expert_kwargs=.* only apply"),
        ("envs.PointGoalEnv", {"episode_length": 5}, TypeError, "An expert needs SB3's predict"),
        (42, None, TypeError, "got int"),
    ],
)
def test_bad_expert_is_refused_naming_the_argument(expert, expert_kwargs, error, message):
    with pytest.raises(error, match=message):
        ExpertCallback(expert, n_offline_steps=10, expert_kwargs=expert_kwargs)
