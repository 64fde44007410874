"""Environment wrappers: repeatable seeded resets, HGG goal injection, and their state for resuming a run."""

from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np

IDENTITY_QUATERNION = np.array([0.0, 0.0, 0.0, 1.0])


def reset_as_vec_env(env: gym.Env, seed: int | None, options: dict[str, Any] | None) -> tuple[Any, dict[str, Any]]:
    """
    Reset ``env`` as SB3's VecEnvs do: ``options`` only when there are some, so that an env whose ``reset()``
    takes ``seed`` but not ``options`` works through our wrappers as it does without them.

    :param env: The wrapped environment.
    :param seed: Seed of this reset (``None``: unseeded).
    :param options: Reset options (``None`` or empty: not passed).
    :return: What ``env.reset`` returned.
    """
    return env.reset(seed=seed, **({"options": options} if options else {}))


def needs_seeded_resets(env: gym.Env) -> bool:
    """
    Whether seeded runs on ``env`` need :class:`SeededResetWrapper`: panda-gym envs, which reseed their tasks from
    OS entropy at every unseeded reset. Envs keeping their generator across resets (Gymnasium's way) do not.

    :param env: A Gymnasium environment (possibly wrapped).
    :return: ``True`` for panda-gym envs.
    """
    return type(env.unwrapped).__module__.split(".")[0] == "panda_gym"


class ResumableWrapper(gym.Wrapper):
    """
    Wrapper with state that a checkpoint must keep for a resumed run to continue the same run.

    The saved state is the one *before the latest reset*: a vectorised env has already auto-reset into the
    episode that follows a checkpoint, and a resumed run re-creates that episode with a fresh ``reset()``.
    ``get_resume_state``/``set_resume_state`` cover every ``ResumableWrapper`` in the wrapper chain, outermost
    first, so ``VecEnv.env_method`` reaches them all (also through ``SubprocVecEnv``).
    """

    def _own_resume_state(self) -> Any:
        raise NotImplementedError

    def _set_own_resume_state(self, state: Any) -> None:
        raise NotImplementedError

    def _resumable_chain(self) -> list["ResumableWrapper"]:
        chain, env = [], self
        while isinstance(env, gym.Wrapper):
            if isinstance(env, ResumableWrapper):
                chain.append(env)
            env = env.env
        return chain

    def get_resume_state(self) -> list[tuple[str, Any]]:
        """
        :return: ``(wrapper class name, state before its latest reset)`` of each resumable wrapper of the chain.
        """
        return [(type(wrapper).__name__, wrapper._own_resume_state()) for wrapper in self._resumable_chain()]

    def set_resume_state(self, states: list[tuple[str, Any]]) -> None:
        """
        Restore what :meth:`get_resume_state` returned: the next ``reset()`` repeats the latest one of the saved run.

        :param states: States of the same wrapper chain.
        """
        chain = self._resumable_chain()
        names = [type(wrapper).__name__ for wrapper in chain]
        if names != [name for name, _ in states]:
            raise ValueError(f"the saved env state is of the wrappers {[n for n, _ in states]}, this env has {names}")
        for wrapper, (_, state) in zip(chain, states, strict=True):
            wrapper._set_own_resume_state(state)


class SeededResetWrapper(ResumableWrapper):
    """
    Make every episode of a seeded environment follow its seed, not only the first one.

    Gymnasium environments keep their random generator across resets, so one ``reset(seed=s)`` fixes all
    the episodes that follow. panda-gym v3 instead re-creates its task generator from OS entropy at every
    reset without a seed (panda-gym issue #94, still open for Push, PickAndPlace, Stack and Flip): two
    training runs with the same seed diverge from their second episode on. This wrapper passes a seed to
    every reset: an explicit seed goes through unchanged and seeds a generator that draws the seeds of
    the following unseeded resets. Before the first explicit seed, resets pass through unseeded.

    SB3 seeds the first reset of each env (``make_vec_env(..., seed=...)`` or ``model.set_random_seed``)
    and lets the VecEnv auto-reset without a seed, so with this wrapper a whole run is a function of
    the seed. Goals and object positions keep their distribution: only where the randomness comes
    from changes.

    ``QTOpt`` adds it by itself only around a plain panda-gym env (:func:`needs_seeded_resets`). Other envs
    do not need it for seeded runs; wrapping one anyway saves the seed of its next episode with the model, so
    that ``QTOpt.load(..., restore_rng=True)`` continues a saved run exactly.

    :param env: Environment to wrap (any Gymnasium env; panda-gym envs need it for seeded runs to repeat).
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._reset_seeds: np.random.Generator | None = None
        # How the latest reset was seeded: ("explicit", seed) or ("drawn", generator state before the draw).
        self._latest_reset: tuple[str, Any] | None = None
        # Seed of a restored explicit reset, used by the next unseeded reset.
        self._replay_seed: int | None = None

    def _own_resume_state(self) -> tuple[str, Any] | None:
        return self._latest_reset

    def _set_own_resume_state(self, state: tuple[str, Any] | None) -> None:
        self._latest_reset = state
        self._replay_seed = None
        if state is None:
            self._reset_seeds = None
            return
        kind, value = state
        if kind == "explicit":
            # The next unseeded reset re-creates the generator from that seed, as the saved run's reset did.
            self._reset_seeds = None
            self._replay_seed = value
        else:
            self._reset_seeds = np.random.default_rng()
            self._reset_seeds.bit_generator.state = value
            self._replay_seed = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        replay_seed, self._replay_seed = self._replay_seed, None
        if seed is None:
            seed = replay_seed
        if seed is not None:
            self._latest_reset = ("explicit", seed)
            self._reset_seeds = np.random.default_rng(seed)
        elif self._reset_seeds is not None:
            self._latest_reset = ("drawn", self._reset_seeds.bit_generator.state)
            seed = int(self._reset_seeds.integers(2**31 - 1))
        return reset_as_vec_env(self.env, seed, options)


class HGGGoalWrapper(ResumableWrapper):
    """
    Replace the goal of each new episode by an HGG intermediate goal, and record the real tasks.

    :class:`sb3_qtopt.HGGCallback` fills a queue of goals
    through ``VecEnv.env_method("set_hgg_goals", goals)``; every ``reset()`` pops one. With an empty queue
    the episode keeps its real goal. The real task of every reset (initial achieved goal, i.e. the
    state abstraction ``phi(s0)``, and real desired goal) is recorded for ``get_recent_tasks()``, from
    which the buffer draws the target tasks. Works through ``DummyVecEnv`` and ``SubprocVecEnv``.

    Wrap only the training environment: evaluation environments must keep their real goals. Wrap the
    goal environment directly (``make_vec_env(..., wrapper_class=HGGGoalWrapper)``): the observation is
    re-read from the unwrapped environment after the goal is replaced, which would bypass observation
    wrappers placed in between.

    Supported environments: panda-gym (``unwrapped.task.goal``; the ``"target"`` marker is moved) and
    environments storing their goal in ``unwrapped.goal`` (gymnasium-robotics style). panda-gym ends an
    episode as soon as its goal is reached, with respect to the replaced goal: a queued goal that the
    reset state already achieves is skipped, since it would give an episode without a single useful step.

    ``n_hgg_resets`` counts the episodes started with an HGG goal; ``info["hgg_goal"]`` flags them at reset.

    :param env: Goal-conditioned environment with ``achieved_goal``/``desired_goal`` observations.
    :param task_history: Number of recent real tasks kept for ``get_recent_tasks()``.
    """

    def __init__(self, env: gym.Env, task_history: int = 200) -> None:
        super().__init__(env)
        base = env.unwrapped
        self._panda = hasattr(getattr(base, "task", None), "goal")
        if not self._panda and not hasattr(base, "goal"):
            raise ValueError(
                f"HGGGoalWrapper cannot set the goal of {type(base).__name__}: it needs a panda-gym task "
                "(unwrapped.task.goal) or an unwrapped.goal attribute"
            )
        if task_history < 1:
            raise ValueError(f"task_history must be >= 1, got {task_history}")
        self._goal_queue: deque[np.ndarray] = deque()
        self._recent_tasks: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=task_history)
        self.n_hgg_resets = 0
        self._state_before_reset: dict[str, Any] = self._snapshot()

    def _snapshot(self) -> dict[str, Any]:
        return {
            "goal_queue": [goal.copy() for goal in self._goal_queue],
            "recent_tasks": list(self._recent_tasks),
            "n_hgg_resets": self.n_hgg_resets,
        }

    def _own_resume_state(self) -> dict[str, Any]:
        return self._state_before_reset

    def _set_own_resume_state(self, state: dict[str, Any]) -> None:
        self._goal_queue = deque(np.asarray(goal) for goal in state["goal_queue"])
        self._recent_tasks = deque(state["recent_tasks"], maxlen=self._recent_tasks.maxlen)
        self.n_hgg_resets = state["n_hgg_resets"]
        self._state_before_reset = self._snapshot()

    def set_hgg_goals(self, goals: np.ndarray) -> None:
        """
        Replace the queue of goals used by the next resets.

        :param goals: Goals, shape ``(n, goal_dim)`` (``n`` may be 0 to clear the queue).
        """
        goals = np.asarray(goals, dtype=np.float64)
        self._goal_queue = deque(goal.copy() for goal in goals.reshape(len(goals), -1)) if goals.size else deque()

    def hgg_queue_size(self) -> int:
        """
        :return: Number of goals still queued.
        """
        return len(self._goal_queue)

    def get_recent_tasks(self) -> tuple[np.ndarray, np.ndarray]:
        """
        Real tasks of the recent resets, before any goal replacement.

        :return: Initial achieved goals ``(n, goal_dim)`` and real desired goals ``(n, goal_dim)``.
        """
        if not self._recent_tasks:
            dim = int(np.prod(self.observation_space["desired_goal"].shape))
            return np.zeros((0, dim)), np.zeros((0, dim))
        initial, goals = zip(*self._recent_tasks, strict=True)
        return np.stack(initial), np.stack(goals)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict[str, np.ndarray], dict]:
        self._state_before_reset = self._snapshot()
        obs, info = reset_as_vec_env(self.env, seed, options)
        self._recent_tasks.append(
            (np.array(obs["achieved_goal"], dtype=np.float64), np.array(obs["desired_goal"], dtype=np.float64))
        )
        info = {**info, "hgg_goal": False}
        while self._goal_queue:
            goal = self._goal_queue.popleft()
            if self._is_success(obs["achieved_goal"], goal):
                continue
            obs = self._set_goal(obs, goal)
            info.update(hgg_goal=True, is_success=False)
            self.n_hgg_resets += 1
            break
        return obs, info

    def _set_goal(self, obs: dict[str, np.ndarray], goal: np.ndarray) -> dict[str, np.ndarray]:
        base = self.env.unwrapped
        if self._panda:
            base.task.goal = goal.copy()
            base.task.sim.set_base_pose("target", goal, IDENTITY_QUATERNION)
        else:
            base.goal = goal.copy()
        if hasattr(base, "_get_obs"):
            return base._get_obs()
        obs = dict(obs)
        obs["desired_goal"] = goal.astype(obs["desired_goal"].dtype).reshape(obs["desired_goal"].shape)
        return obs

    def _is_success(self, achieved_goal: np.ndarray, goal: np.ndarray) -> bool:
        base = self.env.unwrapped
        if self._panda:
            return bool(base.task.is_success(achieved_goal, goal))
        if hasattr(base, "_is_success"):
            return bool(base._is_success(achieved_goal, goal))
        return False
