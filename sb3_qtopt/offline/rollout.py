"""Generation of the offline dataset by rolling out the expert/random episode mixture on a VecEnv."""

from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecEnv, unwrap_vec_normalize

from sb3_qtopt.common.envs import ensure_panda_gym_registered
from sb3_qtopt.common.progress import progress_bar_context
from sb3_qtopt.experts.controllers import make_pd_controller
from sb3_qtopt.experts.mixture import EpisodePlan, PDMixture, resolve_mixture, sample_episode_plans
from sb3_qtopt.hybrid.spaces import is_hybrid_space
from sb3_qtopt.hybrid.wrappers import continuous_env_id
from sb3_qtopt.offline.adapters import Expert, as_batch_expert, check_failures_supported, expert_name, unscale_actions
from sb3_qtopt.offline.dataset import Observations, OfflineDataset, take_rows


def vec_env_id(env: VecEnv) -> str:
    """
    Gymnasium id of the envs of a VecEnv (from their ``spec``).

    :param env: The VecEnv.
    :return: The env id.
    :raises ValueError: If the envs have no spec (not created with ``gym.make``).
    """
    spec = env.get_attr("spec", indices=[0])[0]
    if spec is None:
        raise ValueError("Cannot tell the env id of the VecEnv (its envs have no spec): pass env_id explicitly")
    return spec.id


def _copy(observations: Observations) -> Observations:
    if isinstance(observations, dict):
        return {key: np.asarray(value).copy() for key, value in observations.items()}
    return np.asarray(observations).copy()


def _stack(observations: list[Observations]) -> Observations:
    if isinstance(observations[0], dict):
        return {key: np.stack([obs[key] for obs in observations]) for key in observations[0]}  # type: ignore[index]
    return np.stack(observations)  # type: ignore[arg-type]


class _EpisodeBuffer:
    """Steps of the episode running in one env slot."""

    def __init__(self, first_obs: Observations, plan: EpisodePlan) -> None:
        self.plan = plan
        self.observations = [first_obs]
        self.actions: list[np.ndarray] = []
        self.rewards: list[float] = []
        self.terminated: list[bool] = []
        self.is_success: list[bool] = []

    def __len__(self) -> int:
        return len(self.actions)


class _DatasetBuilder:
    """Collects finished episodes, slot by slot, into an :class:`OfflineDataset`."""

    def __init__(self, n_envs: int) -> None:
        self.episodes: list[list[tuple[_EpisodeBuffer, bool]]] = [[] for _ in range(n_envs)]

    def close(self, slot: int, episode: _EpisodeBuffer, last_obs: Observations, terminated: bool) -> None:
        episode.observations.append(last_obs)
        episode.terminated[-1] = terminated
        self.episodes[slot].append((episode, terminated))

    def build(self, env_id: str, metadata: dict[str, Any]) -> OfflineDataset:
        # Slot after slot: replaying with the same number of envs gives every slot its own stream back
        episodes = [item for slot_episodes in self.episodes for item in slot_episodes]
        truncated = []
        for episode, terminated in episodes:
            flags = np.zeros(len(episode), dtype=bool)
            flags[-1] = not terminated
            truncated.append(flags)
        return OfflineDataset(
            env_id=env_id,
            observations=_stack([o for ep, _ in episodes for o in ep.observations]),
            actions=np.concatenate([np.asarray(ep.actions) for ep, _ in episodes]),
            rewards=np.concatenate([np.asarray(ep.rewards) for ep, _ in episodes]),
            terminated=np.concatenate([np.asarray(ep.terminated) for ep, _ in episodes]),
            truncated=np.concatenate(truncated),
            is_success=np.concatenate([np.asarray(ep.is_success) for ep, _ in episodes]),
            episode_lengths=np.array([len(ep) for ep, _ in episodes], dtype=np.int64),
            episode_kinds=np.array([ep.plan.kind for ep, _ in episodes]),
            episode_failures=np.array([ep.plan.failure for ep, _ in episodes]),
            metadata=metadata,
        )


def collect_offline_dataset(
    env: VecEnv | str,
    n_steps: int,
    mixture: PDMixture | str | dict[str, Any] | None = None,
    env_id: str | None = None,
    seed: int | None = None,
    progress_bar: bool = False,
    controller_kwargs: dict[str, Any] | None = None,
) -> OfflineDataset:
    """
    Roll out the PD/random episode mixture of a panda-gym task (:func:`collect_expert_dataset` with its PD controller).

    panda-gym v3 draws an unseeded task RNG at every reset without a seed, so only the episode
    plans and random actions (and the first episode of each env) follow ``seed``, unless the envs are
    wrapped in :class:`sb3_qtopt.SeededResetWrapper`: then the whole dataset does.

    :param env: The VecEnv to roll out on (it is reset first), or an env id to make a single-env one.
    :param n_steps: Number of transitions to record.
    :param mixture: Episode mixture (a :class:`PDMixture`, a preset name or a dict, default: the paper's).
    :param env_id: Env id used to pick the PD controller (default: read from the envs' spec); a hybrid id of
        :data:`sb3_qtopt.hybrid.HYBRID_ENV_IDS` gets the controller of the env it wraps.
    :param seed: Seed of the plans, random actions and of the first reset.
    :param progress_bar: Show a progress bar.
    :param controller_kwargs: Keyword arguments of the PD controller.
    :return: The dataset.
    """
    if n_steps < 1:
        raise ValueError(f"n_steps must be positive, got {n_steps}")
    mixture = resolve_mixture(mixture)  # the paper's by default, failures included
    if isinstance(env, str):
        ensure_panda_gym_registered(env)
        own_env = make_vec_env(env, n_envs=1)
        try:
            return collect_offline_dataset(own_env, n_steps, mixture, env_id, seed, progress_bar, controller_kwargs)
        finally:
            own_env.close()
    env_id = env_id if env_id is not None else vec_env_id(env)
    controller = make_pd_controller(continuous_env_id(env_id), **(controller_kwargs or {}))
    hybrid = is_hybrid_space(env.action_space)
    if not (isinstance(env.action_space, spaces.Box) or hybrid) or not isinstance(env.observation_space, spaces.Dict):
        raise TypeError(
            "PD experts need a Box action space (or DiscreteGripperWrapper's hybrid one) and Dict (goal-conditioned) "
            "observations"
        )
    return collect_expert_dataset(env, controller, n_steps, mixture, env_id=env_id, seed=seed, progress_bar=progress_bar)


def collect_expert_dataset(
    env: VecEnv,
    expert: Expert,
    n_steps: int,
    mixture: PDMixture | str | dict[str, Any] | None = "no_failures",
    env_id: str | None = None,
    seed: int | None = None,
    progress_bar: bool = False,
    deterministic: bool = True,
) -> OfflineDataset:
    """
    Roll out the expert/random episode mixture and record exactly ``n_steps`` transitions.

    Each env slot runs its own sequence of episodes; a new plan (kind, random segment, injected
    failure) is drawn at every episode start. The episodes still running when the step budget is
    spent are closed as truncated, so the dataset only holds whole episodes. The VecEnv auto-resets:
    the terminal observation is taken from ``infos[i]["terminal_observation"]`` like SB3 does.

    The expert sees the unnormalised batched observations of all envs (what the buffer stores) and answers
    one action per env in the env's action space (see :func:`sb3_qtopt.offline.adapters.as_batch_expert`);
    the dataset holds actions scaled to ``[-1, 1]``, as SB3 buffers do. The env may have goal-conditioned ``Dict``
    or plain observations, and needs a bounded ``Box`` action space, or a hybrid ``Dict``/``Tuple`` one: then the
    dataset holds the flat actions of :class:`sb3_qtopt.hybrid.HybridActionLayout`, what QTOpt's buffers store.
    A mixture with failures needs an expert that injects them (:func:`sb3_qtopt.offline.adapters.check_failures_supported`).

    :param env: The VecEnv to roll out on (it is reset first).
    :param expert: A PD controller, anything with SB3's ``predict``, or a callable ``batched_obs -> (n_envs, *action_shape)``.
    :param n_steps: Number of transitions to record.
    :param mixture: Episode mixture (a :class:`PDMixture`, a preset name or a dict of fields over ``"no_failures"``).
    :param env_id: Env id stored in the dataset (default: read from the envs' spec, ``""`` without one).
    :param seed: Seed of the plans, random actions and of the first reset.
    :param progress_bar: Show a progress bar.
    :param deterministic: Passed to the expert's ``predict``.
    :return: The dataset.
    """
    if n_steps < 1:
        raise ValueError(f"n_steps must be positive, got {n_steps}")
    mixture = resolve_mixture(mixture, "no_failures")
    if env_id is None:
        spec = env.get_attr("spec", indices=[0])[0]
        env_id = spec.id if spec is not None else ""
    n_envs = env.num_envs
    check_failures_supported(expert, mixture)
    batch_expert = as_batch_expert(expert, env.action_space, n_envs, deterministic)
    action_space = batch_expert.action_space
    layout = batch_expert.layout
    vec_normalize = unwrap_vec_normalize(env)
    rng = np.random.default_rng(seed)

    def raw(obs: Observations) -> Observations:
        # The experts and the buffer work on unnormalised observations, as SB3 stores them
        return vec_normalize.get_original_obs() if vec_normalize is not None else obs

    def start(slot: int, obs: Observations) -> _EpisodeBuffer:
        plan = sample_episode_plans(mixture, 1, rng, has_gripper=batch_expert.can_inject_failures)[0]
        batch_expert.start(np.arange(n_envs) == slot, plan.failure, plan.drop_after)
        return _EpisodeBuffer(_copy(take_rows(obs, slot)), plan)

    if seed is not None:
        env.seed(seed)
    obs = raw(env.reset())
    quotas = [n_steps // n_envs + (1 if slot < n_steps % n_envs else 0) for slot in range(n_envs)]
    recorded = [0] * n_envs
    builder = _DatasetBuilder(n_envs)
    episodes = [start(slot, obs) for slot in range(n_envs)]
    label = "PD expert rollout" if env_id.startswith("Panda") else f"{expert_name(expert)} rollout"
    with progress_bar_context(n_steps, progress_bar, label) as bar:
        while any(recorded[slot] < quotas[slot] for slot in range(n_envs)):
            for slot, episode in enumerate(episodes):
                plan = episode.plan
                if plan.kind == "pd_random" and len(episode) == plan.random_start + plan.random_length:
                    # The random segment moved things around: restart the script from its first phase
                    batch_expert.replan(np.arange(n_envs) == slot)
            scaled = batch_expert.act(obs)
            for slot, episode in enumerate(episodes):
                if episode.plan.is_random_step(len(episode)):
                    if layout is not None:
                        scaled[slot] = layout.sample_flat(1, rng)[0]
                    else:
                        scaled[slot] = rng.uniform(-1.0, 1.0, size=scaled.shape[1:])
            if layout is not None:
                actions = layout.from_flat(scaled)  # one hybrid action per env
            else:
                actions = unscale_actions(scaled, action_space).astype(action_space.dtype)
            new_obs, rewards, dones, infos = env.step(actions)
            new_obs = raw(new_obs)
            if vec_normalize is not None:
                rewards = vec_normalize.get_original_reward()
            for slot, episode in enumerate(episodes):
                if recorded[slot] >= quotas[slot]:
                    continue
                episode.actions.append(scaled[slot].copy())
                episode.rewards.append(float(rewards[slot]))
                episode.terminated.append(False)
                episode.is_success.append(bool(infos[slot].get("is_success", False)))
                recorded[slot] += 1
                bar.update(1)
                if dones[slot]:
                    terminal = infos[slot]["terminal_observation"]
                    if vec_normalize is not None:
                        terminal = vec_normalize.unnormalize_obs(terminal)
                    terminated = not infos[slot].get("TimeLimit.truncated", False)
                    builder.close(slot, episode, _copy(terminal), terminated)
                    episodes[slot] = start(slot, new_obs)
                elif recorded[slot] == quotas[slot]:
                    # Data budget spent mid-episode: close it as a time-out
                    builder.close(slot, episode, _copy(take_rows(new_obs, slot)), False)
                else:
                    episode.observations.append(_copy(take_rows(new_obs, slot)))
            obs = new_obs
    metadata = {
        "mixture": mixture.to_dict(),
        "seed": seed,
        "n_envs": n_envs,
        "n_steps": n_steps,
        "expert": expert_name(expert),
    }
    return builder.build(env_id, metadata)
