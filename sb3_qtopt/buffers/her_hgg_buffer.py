"""HER replay buffer with offline markers, next actions and an episode-end hook."""

import copy
import warnings
from collections.abc import Callable, Iterator
from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.vec_env import VecEnv, VecNormalize
from stable_baselines3.her.goal_selection_strategy import KEY_TO_GOAL_STRATEGY, GoalSelectionStrategy
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer

from sb3_qtopt.common.goal_envs import GOAL_KEYS, ends_on_success


class GoalReplayBufferSamples(NamedTuple):
    """
    ``DictReplayBufferSamples`` plus the action stored at the next step of the same episode.

    ``next_actions`` lets a CEM maximiser score the behaviour policy's next action as one more
    candidate for ``max_a Q(s', a)``; at the last step of an episode it repeats ``actions``
    (its value is masked by ``dones`` or only a lower bound after a time-out).
    """

    observations: dict[str, th.Tensor]
    actions: th.Tensor
    next_observations: dict[str, th.Tensor]
    dones: th.Tensor
    rewards: th.Tensor
    discounts: th.Tensor | None = None
    next_actions: th.Tensor | None = None


class FinishedEpisode(NamedTuple):
    """
    An episode that the buffer just closed, as given to the episode-end listeners.

    :param env_idx: Environment column of the episode.
    :param indices: Buffer rows of the episode, in time order.
    :param initial_obs: Observation at ``t = 0`` (one entry per key, without batch dimension).
    :param achieved_goals: Achieved goals ``ag_0 .. ag_T``, ``(T + 1, goal_dim)``.
    :param offline: Whether the episode was added in offline mode.
    """

    env_idx: int
    indices: np.ndarray
    initial_obs: dict[str, np.ndarray]
    achieved_goals: np.ndarray
    offline: bool


EpisodeListener = Callable[[FinishedEpisode], None]


class HerHggReplayBuffer(HerReplayBuffer):
    """
    SB3's :class:`~stable_baselines3.HerReplayBuffer` (episode bookkeeping and relabelling unchanged) with
    offline markers, the next stored action of each sample, and an episode-end hook.

    Offline data: every stored transition carries a boolean marker (``offline_markers``, shape
    ``(buffer_size, n_envs)``); ``offline_mode(True)`` marks the transitions added afterwards as offline
    (PD-expert / bootstrap data) until ``offline_mode(False)``.

    Episode-end hook: ``add_episode_listener(fn)`` calls ``fn(FinishedEpisode(...))`` each time an episode is
    closed (also by ``truncate_last_trajectory``), e.g. for :class:`sb3_qtopt.HGGCallback`'s trajectory pool.
    Listeners are not pickled with the buffer.

    Memory: the constructor estimates what the buffer takes once full and compares it with the machine's memory
    before allocating anything: a ``MemoryError`` when it exceeds the physical memory and swap, a warning when it
    exceeds what is available now. Unlike SB3's, the buffer holds info dicts only with ``copy_info_dict=True``
    (SB3 builds one empty dict per row whatever the setting, which takes a long time and much memory for large
    buffers).

    :param buffer_size: Max number of elements in the buffer.
    :param observation_space: Goal-conditioned ``Dict`` observation space (observation, achieved/desired goal).
    :param action_space: Action space.
    :param env: The training VecEnv (used for ``compute_reward``).
    :param device: PyTorch device.
    :param n_envs: Number of parallel environments.
    :param optimize_memory_usage: Not supported by HER, must stay False.
    :param handle_timeout_termination: Treat timeouts as non-terminal (see SB3's ``ReplayBuffer``).
    :param n_sampled_goal: Number of virtual transitions per real transition.
    :param goal_selection_strategy: HER strategy: ``"future"``, ``"final"`` or ``"episode"``.
    :param copy_info_dict: Whether to store the info dicts and pass them to ``compute_reward()``.
    :param relabel_dones: Relabelled transitions are terminal where their new goal is reached, read from the relabelled
        reward (0: reached). Valid for envs whose episodes end exactly on success with a -1/0 reward (panda-gym); refused
        for an env that says it does not end on success (Fetch), and for stored transitions whose end contradicts it.
    :param n_steps: Steps of each sample's return: up to ``n_steps`` rewards of its episode under the sample's goal
        (relabelled or real), cut at the first terminal step and at the episode's end.
    :param gamma: Discount of the n-step returns (QTOpt passes its own ``gamma``).
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Dict,
        action_space: spaces.Space,
        env: VecEnv | None,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        n_sampled_goal: int = 4,
        goal_selection_strategy: GoalSelectionStrategy | str = "future",
        copy_info_dict: bool = False,
        relabel_dones: bool = False,
        n_steps: int = 1,
        gamma: float = 0.99,
    ):
        problems = _space_problems(observation_space)
        if not isinstance(n_steps, (int, np.integer)) or isinstance(n_steps, bool) or n_steps < 1:
            problems.append(f"n_steps must be an integer >= 1, got {n_steps!r}")
        if not 0.0 <= gamma <= 1.0:
            problems.append(f"gamma must be in [0, 1], got {gamma!r}")
        if env is not None:
            problems += self._env_problems(env)
            problems += _episode_length_problems(env, buffer_size, n_envs)
            problems += _relabel_dones_problems(env, relabel_dones)
        if problems:
            raise ValueError(f"{type(self).__name__}: invalid arguments:\n  - " + "\n  - ".join(problems))
        self._check_memory(buffer_size, observation_space, action_space, n_envs, copy_info_dict)
        # HerReplayBuffer.__init__ without its per-row info dicts (see the class docstring); the attributes are SB3's.
        DictReplayBuffer.__init__(
            self,
            buffer_size,
            observation_space,
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=optimize_memory_usage,
            handle_timeout_termination=handle_timeout_termination,
        )
        self.env = env
        self.copy_info_dict = copy_info_dict
        if isinstance(goal_selection_strategy, str):
            goal_selection_strategy = KEY_TO_GOAL_STRATEGY[goal_selection_strategy.lower()]
        if not isinstance(goal_selection_strategy, GoalSelectionStrategy):
            raise ValueError(
                f"goal_selection_strategy must be one of {list(GoalSelectionStrategy)}, got {goal_selection_strategy!r}"
            )
        self.goal_selection_strategy = goal_selection_strategy
        self.n_sampled_goal = n_sampled_goal
        self.her_ratio = 1 - (1.0 / (self.n_sampled_goal + 1))
        # Rows are written by add() before they can be sampled: no need to fill them (None until then).
        self.infos = np.empty((self.buffer_size if copy_info_dict else 0, self.n_envs), dtype=object)
        self.ep_start = np.zeros((self.buffer_size, self.n_envs), dtype=np.int64)
        self.ep_length = np.zeros((self.buffer_size, self.n_envs), dtype=np.int64)
        self._current_ep_start = np.zeros(self.n_envs, dtype=np.int64)

        self.offline_markers = np.zeros((self.buffer_size, self.n_envs), dtype=bool)
        self._offline_mode = False
        self.last_batch_offline_share: float | None = None

        self.relabel_dones = relabel_dones
        self.n_steps = int(n_steps)
        self.gamma = float(gamma)

        self._episode_listeners: list[EpisodeListener] = []
        # Index caches are valid while ``_version`` is unchanged (see ``invalidate_sampling_cache``).
        self._version = 0
        self._cache: dict[str, Any] = {}

    #: Bytes per stored transition of the arrays a subclass adds.
    extra_row_nbytes = 0

    @classmethod
    def estimate_nbytes(
        cls,
        buffer_size: int,
        observation_space: spaces.Dict,
        action_space: spaces.Space,
        n_envs: int = 1,
        copy_info_dict: bool = False,
    ) -> int:
        """
        Memory the buffer's arrays take once full, computed from the spaces without allocating anything.

        :param buffer_size: Max number of elements in the buffer.
        :param observation_space: Goal-conditioned ``Dict`` observation space.
        :param action_space: Action space.
        :param n_envs: Number of parallel environments.
        :param copy_info_dict: Whether info dicts are stored (counted as one pointer per transition, without the dicts).
        :return: Bytes.
        """
        observation = sum(int(np.prod(space.shape)) * space.dtype.itemsize for space in observation_space.spaces.values())
        action_dtype = np.float32 if action_space.dtype == np.float64 else action_space.dtype  # SB3's cast
        action = get_action_dim(action_space) * np.dtype(action_dtype).itemsize
        # observations and next_observations, actions, rewards/dones/timeouts (float32), ep_start/ep_length (int64),
        # offline markers, info pointers.
        row = 2 * observation + action + 3 * 4 + 2 * 8 + 1 + (8 if copy_info_dict else 0) + cls.extra_row_nbytes
        return max(buffer_size // n_envs, 1) * n_envs * row

    def _check_memory(
        self, buffer_size: int, observation_space: spaces.Dict, action_space: spaces.Space, n_envs: int, copy_info_dict: bool
    ) -> None:
        import psutil

        needed = self.estimate_nbytes(buffer_size, observation_space, action_space, n_envs, copy_info_dict)
        memory = psutil.virtual_memory()
        ceiling = memory.total + psutil.swap_memory().total
        line = (
            f"replay buffer {type(self).__name__}: {max(buffer_size // n_envs, 1)} x {n_envs} transitions, "
            f"estimated {needed / 2**30:.2f} GiB when full ({memory.available / 2**30:.1f} GiB available, "
            f"{ceiling / 2**30:.1f} GiB of memory and swap)"
        )
        if needed > ceiling:
            raise MemoryError(f"{line}: it can never fit on this machine; lower buffer_size")
        if needed > memory.available:
            warnings.warn(f"{line}: it will not fit in memory once full; lower buffer_size", stacklevel=3)

    def _env_problems(self, env: VecEnv) -> list[str]:
        problems = []
        if not env.has_attr("compute_reward"):
            problems.append("the environment has no compute_reward(achieved_goal, desired_goal, info) method")
        return problems

    def set_env(self, env: VecEnv) -> None:
        """
        Set the environment after unpickling (checks it as the constructor does).

        :param env: The training VecEnv.
        """
        problems = self._env_problems(env) + _relabel_dones_problems(env, getattr(self, "relabel_dones", False))
        if problems:
            raise ValueError(f"{type(self).__name__}.set_env: " + "; ".join(problems))
        super().set_env(env)

    # ----------------------------------------------------------------- pickling and hooks
    def __getstate__(self) -> dict[str, Any]:
        state = super().__getstate__()
        # Listeners belong to their callbacks (which register again); caches are rebuilt lazily.
        state["_episode_listeners"] = []
        state["_cache"] = {}
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        # Buffers pickled before n-step returns existed (resumable checkpoints) sample one-step returns.
        state.setdefault("n_steps", 1)
        state.setdefault("gamma", 0.99)
        super().__setstate__(state)

    def add_episode_listener(self, listener: EpisodeListener) -> None:
        """
        Call ``listener(FinishedEpisode)`` whenever an episode is closed (idempotent for the same listener).

        :param listener: Function of the finished episode.
        """
        if listener not in self._episode_listeners:
            self._episode_listeners.append(listener)

    def remove_episode_listener(self, listener: EpisodeListener) -> None:
        """
        Stop calling ``listener`` (no error when it is not registered).

        :param listener: A function given to :meth:`add_episode_listener`.
        """
        if listener in self._episode_listeners:
            self._episode_listeners.remove(listener)

    def finished_episodes(self) -> Iterator[FinishedEpisode]:
        """
        The finished episodes stored now, oldest first (ordered by their last row; environments in index order).

        :return: Iterator of episodes.
        """
        starts, lengths = self.ep_start, self.ep_length
        episodes = set()
        for row, env_idx in zip(*np.nonzero(lengths > 0), strict=True):
            episodes.add((int(starts[row, env_idx]), int(lengths[row, env_idx]), int(env_idx)))
        # Age of an episode's last row relative to the write position: larger is older.
        last_age = {e: (self.pos - (e[0] + e[1] - 1)) % self.buffer_size for e in episodes}
        for start, length, env_idx in sorted(episodes, key=lambda e: (-last_age[e], e[2])):
            yield self._finished_episode(env_idx, np.arange(start, start + length) % self.buffer_size)

    def _finished_episode(self, env_idx: int, indices: np.ndarray) -> FinishedEpisode:
        return FinishedEpisode(
            env_idx=env_idx,
            indices=indices,
            initial_obs={key: obs[indices[0], env_idx] for key, obs in self.observations.items()},
            achieved_goals=self.episode_achieved_goals(env_idx, indices),
            offline=bool(self.offline_markers[indices[0], env_idx]),
        )

    # ----------------------------------------------------------------- offline markers
    def offline_mode(self, enabled: bool) -> None:
        """
        Mark the transitions added from now on as offline (``True``) or online (``False``).

        :param enabled: Whether subsequently added transitions are offline.
        """
        self._offline_mode = bool(enabled)

    @property
    def is_offline_mode(self) -> bool:
        """Whether added transitions are currently marked offline."""
        return self._offline_mode

    def _sampleable_mask(self) -> np.ndarray:
        # Only finished episodes can be relabelled (same rule as SB3's HerReplayBuffer).
        return self.ep_length > 0

    @property
    def offline_fraction(self) -> float:
        """Share of the sampleable stored transitions that are offline (0 when the buffer is empty)."""

        def compute() -> float:
            mask = self._sampleable_mask()
            n_valid = int(mask.sum())
            return float((mask & self.offline_markers).sum() / n_valid) if n_valid else 0.0

        return self._cached("offline_fraction", compute)

    # ----------------------------------------------------------------- storage
    def add(  # type: ignore[override]
        self,
        obs: dict[str, np.ndarray],
        next_obs: dict[str, np.ndarray],
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        if np.any(self.ep_length[self.pos] > 0):
            # HerReplayBuffer.add() is about to invalidate the old episode stored here.
            self.invalidate_sampling_cache()
        if self.relabel_dones:
            self._check_ends_on_success(reward, done, infos)
        self.offline_markers[self.pos] = self._offline_mode
        super().add(obs, next_obs, action, reward, done, infos)

    def _check_ends_on_success(self, reward: np.ndarray, done: np.ndarray, infos: list[dict[str, Any]]) -> None:
        """
        Refuse a transition that contradicts what relabel_dones assumes: a reached goal (reward >= 0) ends the episode,
        and success is what the reward says (an ``info["is_success"]`` with a negative reward is a dense reward).
        Episodes that also end for other reasons (a failure) are allowed: their real samples keep that end.
        """
        # A time-out says nothing of success: only the episodes that the env ended itself count as ended.
        timeouts = np.array([bool(info.get("TimeLimit.truncated", False)) for info in infos])
        terminal = np.asarray(done, dtype=bool).reshape(-1) & ~timeouts
        rewards = np.asarray(reward, dtype=np.float64).reshape(-1)
        success = np.array([bool(info.get("is_success", False)) for info in infos])
        for env_idx in np.flatnonzero(((rewards >= 0) & ~terminal) | (success & (rewards < 0))):
            problem = (
                "its episode goes on where the goal is reached (reward 0): the env does not end its episodes on success"
                if rewards[env_idx] >= 0
                else f"info['is_success'] is True with reward {rewards[env_idx]}: success cannot be read from the reward"
            )
            raise ValueError(
                "relabel_dones=True makes relabelled transitions terminal where the relabelled reward is 0 (the goal "
                f"reached), but in env {env_idx} {problem}. Pass replay_buffer_kwargs=dict(relabel_dones=False)"
            )

    def _compute_episode_length(self, env_idx: int) -> None:
        start, end = int(self._current_ep_start[env_idx]), self.pos
        if end < start:
            end += self.buffer_size
        super()._compute_episode_length(env_idx)
        if end > start:
            self.invalidate_sampling_cache()
            self._on_episode_end(env_idx, np.arange(start, end) % self.buffer_size)

    def _on_episode_end(self, env_idx: int, indices: np.ndarray) -> None:
        """
        Hook called once per finished episode (also for episodes closed by ``truncate_last_trajectory``).

        :param env_idx: Environment column of the episode.
        :param indices: Buffer rows of the episode, in time order.
        """
        if self._episode_listeners:
            episode = self._finished_episode(env_idx, indices)
            for listener in list(self._episode_listeners):
                listener(episode)

    def episode_achieved_goals(self, env_idx: int, indices: np.ndarray) -> np.ndarray:
        """
        :param env_idx: Environment column of a stored episode.
        :param indices: Its buffer rows, in time order.
        :return: Achieved goals ``ag_0 .. ag_T`` of the episode, ``(T + 1, goal_dim)``.
        """
        first = self.observations["achieved_goal"][indices[0], env_idx].reshape(1, -1)
        following = self.next_observations["achieved_goal"][indices, env_idx].reshape(len(indices), -1)
        return np.concatenate([first, following])

    # ----------------------------------------------------------------- sampling
    def invalidate_sampling_cache(self) -> None:
        """
        Drop the cached sampling indices. The buffer calls it whenever an episode ends or is overwritten; a
        subclass whose ``_sampleable_mask`` depends on anything else must call it when that changes.
        """
        self._version += 1

    def _cached(self, key: str, compute: Any) -> Any:
        if self._cache.get("_version") != self._version:
            self._cache = {"_version": self._version}
        if key not in self._cache:
            self._cache[key] = compute()
        return self._cache[key]

    def _sample_transition_indices(self, batch_size: int) -> tuple[np.ndarray, np.ndarray]:
        """
        Choose the transitions of a batch (before relabelling).

        :param batch_size: Number of transitions.
        :return: Row and environment indices.
        """
        valid = self._cached("valid", lambda: np.flatnonzero(self._sampleable_mask()))
        if len(valid) == 0:
            raise RuntimeError(
                "Unable to sample before the end of the first episode. We recommend choosing a value "
                "for learning_starts that is greater than the maximum number of timesteps in the environment."
            )
        return np.unravel_index(np.random.choice(valid, size=batch_size, replace=True), self.ep_length.shape)

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> GoalReplayBufferSamples:  # type: ignore[override]
        """
        Sample a batch and relabel part of it with HER (``her_ratio`` of the batch gets new goals).

        :param batch_size: Number of transitions.
        :param env: VecNormalize to normalise observations and rewards, if any.
        :return: Samples.
        """
        batch_indices, env_indices = self._sample_transition_indices(batch_size)
        self.last_batch_offline_share = float(self.offline_markers[batch_indices, env_indices].mean())
        # Which samples get a new goal must not depend on how the indices were drawn.
        order = np.random.permutation(batch_size)
        batch_indices, env_indices = batch_indices[order], env_indices[order]

        nb_virtual = int(self.her_ratio * batch_size)
        virtual_batch_indices, real_batch_indices = np.split(batch_indices, [nb_virtual])
        virtual_env_indices, real_env_indices = np.split(env_indices, [nb_virtual])
        real_data = self._get_real_samples(real_batch_indices, real_env_indices, env)
        virtual_data = self._get_virtual_samples(virtual_batch_indices, virtual_env_indices, env)
        samples = GoalReplayBufferSamples(
            observations={
                key: th.cat((real_data.observations[key], virtual_data.observations[key])) for key in real_data.observations
            },
            actions=th.cat((real_data.actions, virtual_data.actions)),
            next_observations={
                key: th.cat((real_data.next_observations[key], virtual_data.next_observations[key]))
                for key in real_data.next_observations
            },
            dones=th.cat((real_data.dones, self._virtual_dones(virtual_data, env))),
            rewards=th.cat((real_data.rewards, virtual_data.rewards)),
            next_actions=self.to_torch(
                self._next_actions(
                    np.concatenate([real_batch_indices, virtual_batch_indices]),
                    np.concatenate([real_env_indices, virtual_env_indices]),
                )
            ),
        )
        if self.n_steps == 1:
            return samples
        return self._n_step_samples(
            samples,
            np.concatenate([real_batch_indices, virtual_batch_indices]),
            np.concatenate([real_env_indices, virtual_env_indices]),
            n_real=len(real_batch_indices),
            env=env,
        )

    def _n_step_samples(
        self,
        samples: GoalReplayBufferSamples,
        batch_indices: np.ndarray,
        env_indices: np.ndarray,
        n_real: int,
        env: VecNormalize | None,
    ) -> GoalReplayBufferSamples:
        """
        Replace each sample's reward, done and next observation by those of the next ``n_steps`` steps of its
        episode under its own goal; ``discounts`` become ``gamma ** steps`` of the steps actually used.
        """
        if env is not None:
            raise ValueError("n_steps > 1 scores relabelled goals on raw observations: it does not support VecNormalize")
        batch_size, n = len(batch_indices), self.n_steps
        goals = samples.observations["desired_goal"].cpu().numpy()
        in_episode = (self._episode_last_rows(batch_indices, env_indices) - batch_indices) % self.buffer_size + 1
        offsets = np.minimum(np.arange(n)[None, :], in_episode[:, None] - 1)  # repeats the last row past the end
        rows = (batch_indices[:, None] + offsets) % self.buffer_size
        envs = np.broadcast_to(env_indices[:, None], rows.shape)
        valid = np.arange(n)[None, :] < in_episode[:, None]

        # Real samples keep their stored rewards and dones; relabelled ones are scored under their new goal.
        rewards = self.rewards[rows, envs].astype(np.float32)
        dones = (self.dones[rows, envs] * (1 - self.timeouts[rows, envs])).astype(np.float32)
        if n_real < batch_size:
            virtual_rows, virtual_envs = rows[n_real:].ravel(), envs[n_real:].ravel()
            achieved = self.next_observations["achieved_goal"][virtual_rows, virtual_envs]
            infos = copy.deepcopy(self.infos[virtual_rows, virtual_envs]) if self.copy_info_dict else [{}] * len(virtual_rows)
            virtual_goals = np.repeat(goals[n_real:], n, axis=0).reshape(len(virtual_rows), *achieved.shape[1:])
            scored = self.env.env_method("compute_reward", achieved, virtual_goals, infos, indices=[0])[0]  # type: ignore[union-attr]
            rewards[n_real:] = np.asarray(scored, dtype=np.float32).reshape(-1, n)
            if self.relabel_dones:
                dones[n_real:] = (rewards[n_real:] >= 0).astype(np.float32)

        terminal = (dones > 0) & valid
        used = np.where(terminal.any(axis=1), terminal.argmax(axis=1), np.minimum(in_episode, n) - 1)
        kept = np.arange(n)[None, :] <= used[:, None]
        returns = (rewards * kept * self.gamma ** np.arange(n)[None, :]).sum(axis=1).astype(np.float32)
        end_rows = rows[np.arange(batch_size), used]
        next_obs = {key: obs[end_rows, env_indices] for key, obs in self.next_observations.items()}
        next_obs["desired_goal"] = goals.reshape(next_obs["desired_goal"].shape).astype(next_obs["desired_goal"].dtype)
        return samples._replace(
            next_observations={key: self.to_torch(value) for key, value in next_obs.items()},
            rewards=self.to_torch(returns.reshape(-1, 1)),
            dones=self.to_torch(terminal[np.arange(batch_size), used].astype(np.float32).reshape(-1, 1)),
            discounts=self.to_torch((self.gamma ** (used + 1.0)).astype(np.float32).reshape(-1, 1)),
            next_actions=self.to_torch(self._next_actions(end_rows, env_indices)),
        )

    def _virtual_dones(self, virtual_data: Any, env: VecNormalize | None) -> th.Tensor:
        if not self.relabel_dones:
            return virtual_data.dones
        if env is not None and env.norm_reward:
            raise ValueError("relabel_dones=True reads success from the raw reward: use VecNormalize(norm_reward=False)")
        # The episode would have ended where the relabelled goal is reached (success reward 0), and only there.
        return (virtual_data.rewards >= 0).float()

    def _next_actions(self, batch_indices: np.ndarray, env_indices: np.ndarray) -> np.ndarray:
        """Stored action of the following step of the same episode (the transition's own at episode ends)."""
        last = self._episode_last_rows(batch_indices, env_indices)
        following = np.where(batch_indices == last, batch_indices, (batch_indices + 1) % self.buffer_size)
        return self.actions[following, env_indices]

    def _episode_last_rows(self, batch_indices: np.ndarray, env_indices: np.ndarray) -> np.ndarray:
        """Buffer row of the last step of each transition's episode."""
        return (self.ep_start[batch_indices, env_indices] + self.ep_length[batch_indices, env_indices] - 1) % self.buffer_size


def _space_problems(observation_space: spaces.Space) -> list[str]:
    if not isinstance(observation_space, spaces.Dict) or not set(GOAL_KEYS) <= set(observation_space.spaces):
        return [f"the observation space must be a Dict with keys {GOAL_KEYS}, got {observation_space}"]
    if observation_space["achieved_goal"].shape != observation_space["desired_goal"].shape:
        return ["achieved_goal and desired_goal must have the same shape"]
    return []


def _relabel_dones_problems(env: VecEnv, relabel_dones: bool) -> list[str]:
    # What the env says of its episode ends; an env that cannot tell is checked transition by transition (add()).
    if relabel_dones and ends_on_success(env) is False:
        return [
            "relabel_dones=True makes relabelled transitions terminal where their goal is reached, but this env's "
            "episodes do not end on success (its compute_terminated(goal, goal, info) is False, as for gymnasium-robotics "
            "Fetch): pass relabel_dones=False"
        ]
    return []


def _episode_length_problems(env: VecEnv, buffer_size: int, n_envs: int) -> list[str]:
    # HER relabels finished episodes only: a buffer that cannot hold one episode per env never has one to sample.
    specs = env.get_attr("spec") if env.has_attr("spec") else []
    lengths = [spec.max_episode_steps for spec in specs if spec is not None and spec.max_episode_steps]
    per_env = max(buffer_size // n_envs, 1)
    if lengths and per_env < max(lengths):
        return [
            f"buffer_size={buffer_size} holds {per_env} transitions per env, fewer than one episode "
            f"(max_episode_steps={max(lengths)}): HER could never sample a finished episode"
        ]
    return []
