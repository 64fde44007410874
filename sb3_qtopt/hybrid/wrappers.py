"""
Hybrid action spaces for the robot tasks: the arm's displacement stays continuous, the gripper becomes open/close.

:class:`DiscreteGripperWrapper` turns the ``Box(-1, 1, (4,))`` action of panda-gym's and Fetch's end-effector tasks into
``Dict(arm=Box(-1, 1, (3,)), gripper=Discrete(2))``, optionally with QT-Opt's ``terminate=Discrete(2)``. Observations,
rewards and ``compute_reward`` are the env's. :func:`to_hybrid` maps a continuous action (a PD expert's) to the dict.

The hybrid env ids of :data:`HYBRID_ENV_IDS` (e.g. ``PandaPickAndPlaceHybrid-v3``) are registered with Gymnasium
when :mod:`sb3_qtopt.hybrid` is imported (and by the rl-zoo3 plugin): registering imports neither panda-gym nor
gymnasium-robotics, making one of the envs does.
"""

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import load_env_creator

from sb3_qtopt.common.envs import ensure_panda_gym_registered

# Keys of the hybrid action dict
ARM, GRIPPER, TERMINATE = "arm", "gripper", "terminate"
# Values of the gripper part
OPEN, CLOSE = 0, 1
# Set in the info of the step where the agent chose to terminate
TERMINATED_BY_AGENT = "terminated_by_agent"

# Hybrid env id -> the continuous env it wraps, and its episode length (the wrapped env's)
HYBRID_ENV_IDS: dict[str, tuple[str, int]] = {
    "PandaPickAndPlaceHybrid-v3": ("PandaPickAndPlace-v3", 50),
    "PandaStackHybrid-v3": ("PandaStack-v3", 100),
    "FetchPickAndPlaceHybrid-v4": ("FetchPickAndPlace-v4", 50),
}


def has_free_gripper(env: gym.Env) -> bool:
    """
    Whether the env's action commands the gripper: panda-gym's ``robot.block_gripper``, gymnasium-robotics'
    ``block_gripper`` (Fetch keeps a 4th, ignored, action entry when blocked), else a 4-dim action.

    :param env: The env (possibly wrapped).
    :return: ``True`` when the fingers are free.
    """
    base = env.unwrapped
    robot = getattr(base, "robot", None)
    if hasattr(robot, "block_gripper"):
        return not robot.block_gripper  # type: ignore[union-attr]
    if hasattr(base, "block_gripper"):
        return not base.block_gripper
    return env.action_space.shape == (4,)


def to_hybrid(continuous_action: np.ndarray, gripper: bool = True, terminate_action: bool = False) -> dict[str, np.ndarray]:
    """
    The hybrid action of a continuous end-effector action: its first 3 entries, and the sign of its 4th.

    A negative finger command means close (panda-gym's and Fetch's convention), anything else open.
    The terminate part, when asked for, is ``0``: a continuous action never ends the episode.

    :param continuous_action: Action of shape ``(..., 3)`` or ``(..., 4)`` (a batch of actions too).
    :param gripper: Whether the hybrid action has a gripper part (then the action needs its 4th entry).
    :param terminate_action: Whether the hybrid action has a terminate part.
    :return: ``{"arm": (..., 3) float32, "gripper": (...) int64, "terminate": (...) int64}``, the parts asked for.
    """
    action = np.asarray(continuous_action, dtype=np.float32)
    if action.ndim == 0 or action.shape[-1] not in (3, 4) or (gripper and action.shape[-1] != 4):
        raise ValueError(
            f"to_hybrid needs actions of shape (..., 4) (3 arm entries and the finger command; (..., 3) with "
            f"gripper=False), got shape {action.shape}"
        )
    hybrid = {ARM: action[..., :3].copy()}
    if gripper:
        hybrid[GRIPPER] = np.where(action[..., 3] < 0, CLOSE, OPEN).astype(np.int64)
    if terminate_action:
        hybrid[TERMINATE] = np.zeros(action.shape[:-1], dtype=np.int64)
    return hybrid


class DiscreteGripperWrapper(gym.ActionWrapper, gym.utils.RecordConstructorArgs):
    """
    Continuous arm, discrete gripper: ``Dict(arm=Box(-1, 1, (3,)), gripper=Discrete(2))`` on an end-effector task.

    ``gripper=0`` opens the fingers, ``1`` closes them: the env gets its full finger command, the high bound of its
    4th action entry (``+1``, open) or the low one (``-1``, close), as panda-gym and Fetch read it. The arm part goes
    through unchanged (its bounds are the env's).

    With ``terminate_action=True`` the space gets ``terminate=Discrete(2)`` (QT-Opt's): on ``terminate=1`` the step's
    commands are executed, then the episode ends (``terminated=True``) and is judged on the state they reached:
    ``info["is_success"]`` is the env's and ``info["terminated_by_agent"]`` is ``True``. The reward is the env's reward
    of that step (for the sparse tasks ``0`` if the goal is reached, else ``-1``), what ``compute_reward`` gives for the
    reached goal, so HER's relabelled rewards stay consistent. With the sparse ``-1`` per step, though, an unsuccessful
    termination also ends the stream of ``-1``: quitting is cheaper than trying for more than two steps.
    ``terminate_failure_reward`` prices it instead, e.g. ``-1 / (1 - gamma)``, the return of failing for ever: an
    unsuccessful termination gets that reward, in ``step`` and in the wrapper's ``compute_reward`` (for transitions
    whose info says ``terminated_by_agent``: HER passes the infos only with ``copy_info_dict=True``).

    Tasks whose gripper is blocked (panda-gym's Reach, Push, Slide; Fetch's Reach, Push, Slide) have no gripper to
    make discrete: they are refused, unless ``terminate_action=True``, which gives ``Dict(arm, terminate)`` (the
    blocked finger entry of Fetch gets ``0``).

    :param env: A goal env with a ``Box`` action of 3 (blocked gripper) or 4 entries: the displacement, the fingers.
    :param terminate_action: Add QT-Opt's terminate action.
    :param terminate_failure_reward: Reward of an unsuccessful termination (``None``: the env's reward of that step).
    """

    def __init__(self, env: gym.Env, terminate_action: bool = False, terminate_failure_reward: float | None = None) -> None:
        # Recorded so that the wrapped env's spec (read by SB3 and the rollouts) can name and re-create the wrapper
        gym.utils.RecordConstructorArgs.__init__(
            self, terminate_action=terminate_action, terminate_failure_reward=terminate_failure_reward
        )
        gym.ActionWrapper.__init__(self, env)
        box = env.action_space
        if not isinstance(box, spaces.Box) or box.shape not in ((3,), (4,)):
            raise ValueError(
                f"DiscreteGripperWrapper needs an end-effector action Box of shape (3,) or (4,) (panda-gym, Fetch), got {box}"
            )
        self.gripper = has_free_gripper(env)
        name = env.spec.id if env.spec is not None else type(env.unwrapped).__name__
        if self.gripper and box.shape != (4,):
            raise ValueError(f"{name} has a free gripper but a 3-dim action {box}: no finger command to make discrete")
        if not self.gripper and not terminate_action:
            raise ValueError(
                f"{name} has a blocked gripper: there is no gripper part to make discrete. Use the env as it is, or "
                "pass terminate_action=True for Dict(arm, terminate)"
            )
        if terminate_failure_reward is not None and not terminate_action:
            raise ValueError("terminate_failure_reward prices the terminate action: pass terminate_action=True with it")
        if terminate_failure_reward is not None and self._success_function() is None:
            raise ValueError(
                f"terminate_failure_reward needs the success test of the task to price relabelled terminations: {name} has "
                "neither panda-gym's task.is_success nor gymnasium-robotics' _is_success"
            )
        self.terminate_action = terminate_action
        self.terminate_failure_reward = terminate_failure_reward
        parts: dict[str, spaces.Space] = {ARM: spaces.Box(box.low[:3], box.high[:3], dtype=box.dtype)}
        if self.gripper:
            parts[GRIPPER] = spaces.Discrete(2)
        if terminate_action:
            parts[TERMINATE] = spaces.Discrete(2)
        self.action_space = spaces.Dict(parts)
        self._continuous_space = box
        # Full open / full close commands of the finger entry (Fetch's blocked one gets 0, it is ignored)
        self.finger_commands = (float(box.high[-1]), float(box.low[-1])) if box.shape == (4,) else None

    def action(self, action: dict[str, Any]) -> np.ndarray:
        """
        The continuous action of a hybrid one (a single action).

        :param action: Dict with the parts of ``action_space``.
        :return: The env's action.
        """
        arm = np.asarray(action[ARM], dtype=self._continuous_space.dtype).reshape(3)
        if self.finger_commands is None:
            return arm
        finger = 0.0
        if self.gripper:
            finger = self.finger_commands[int(np.asarray(action[GRIPPER]).reshape(()))]
        return np.append(arm, np.asarray(finger, dtype=arm.dtype))

    def to_hybrid(self, continuous_action: np.ndarray) -> dict[str, np.ndarray]:
        """
        The hybrid action of this wrapper's space for a continuous action (see :func:`to_hybrid`).

        :param continuous_action: Continuous action(s) of the wrapped env, shape ``(..., 3)`` or ``(..., 4)``.
        :return: The hybrid action(s).
        """
        return to_hybrid(continuous_action, gripper=self.gripper, terminate_action=self.terminate_action)

    def step(self, action: dict[str, Any]) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(self.action(action))
        if self.terminate_action and int(np.asarray(action[TERMINATE]).reshape(())) == 1:
            terminated = True
            info = {**info, TERMINATED_BY_AGENT: True}
            if self.terminate_failure_reward is not None and not info.get("is_success", False):
                reward = self.terminate_failure_reward
        return obs, reward, terminated, truncated, info

    def _success_function(self) -> Any:
        base = self.env.unwrapped
        task = getattr(base, "task", None)
        if callable(getattr(task, "is_success", None)):
            return task.is_success  # type: ignore[union-attr]
        return getattr(base, "_is_success", None)

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> Any:
        """
        The env's ``compute_reward``, with ``terminate_failure_reward`` where an agent's termination misses the goal.

        :param achieved_goal: Achieved goal(s).
        :param desired_goal: Desired goal(s).
        :param info: The step's info dict, or one per transition (HER).
        :return: The reward(s).
        """
        reward = self.env.get_wrapper_attr("compute_reward")(achieved_goal, desired_goal, info)
        if self.terminate_failure_reward is None:
            return reward
        infos = [info] if isinstance(info, dict) else list(info)
        by_agent = np.array([bool(item.get(TERMINATED_BY_AGENT, False)) for item in infos])
        if not by_agent.any():
            return reward
        success = np.asarray(self._success_function()(achieved_goal, desired_goal), dtype=bool).reshape(by_agent.shape)
        priced = np.where(by_agent & ~success, self.terminate_failure_reward, np.reshape(reward, by_agent.shape))
        return priced.astype(np.asarray(reward).dtype).reshape(np.shape(reward))


def continuous_env_id(env_id: str) -> str:
    """
    The continuous env that a hybrid env id wraps (the PD experts are looked up with it); other ids unchanged.

    :param env_id: Gymnasium env id.
    :return: E.g. ``"PandaPickAndPlace-v3"`` for ``"PandaPickAndPlaceHybrid-v3"``.
    """
    return HYBRID_ENV_IDS[env_id][0] if env_id in HYBRID_ENV_IDS else env_id


def make_hybrid_env(
    env_id: str, terminate_action: bool = False, terminate_failure_reward: float | None = None, **kwargs: Any
) -> DiscreteGripperWrapper:
    """
    The entry point of the hybrid env ids: the continuous env, without its time limit (``gym.make`` of the hybrid id
    puts it outside), wrapped in :class:`DiscreteGripperWrapper`.

    :param env_id: Id of the continuous env, e.g. ``"PandaPickAndPlace-v3"``.
    :param terminate_action: Add QT-Opt's terminate action.
    :param terminate_failure_reward: Reward of an unsuccessful termination (``None``: the env's reward of that step).
    :param kwargs: Keyword arguments of the continuous env (``render_mode``, ``reward_type``...).
    :return: The wrapped env.
    """
    ensure_panda_gym_registered(env_id)
    spec = gym.spec(env_id)
    creator = load_env_creator(spec.entry_point) if isinstance(spec.entry_point, str) else spec.entry_point
    env = creator(**{**spec.kwargs, **kwargs})
    return DiscreteGripperWrapper(env, terminate_action=terminate_action, terminate_failure_reward=terminate_failure_reward)


def register_hybrid_envs() -> None:
    """Register the ids of :data:`HYBRID_ENV_IDS` with Gymnasium (idempotent; imports no simulator)."""
    for hybrid_id, (env_id, max_episode_steps) in HYBRID_ENV_IDS.items():
        if hybrid_id not in gym.registry:
            gym.register(
                hybrid_id,
                entry_point=f"{__name__}:make_hybrid_env",
                kwargs={"env_id": env_id},
                max_episode_steps=max_episode_steps,
            )


class HybridActionExpert:
    """
    A continuous expert (a PD controller, a model of the continuous task) that acts in the hybrid space.

    It computes its action on the observation, which the wrapper leaves unchanged, and maps it with :func:`to_hybrid`;
    SB3's ``predict`` convention, so it goes where a policy is expected (``evaluate_success``, ``ExpertCallback``).

    :param expert: Anything with SB3's ``predict(obs, state, episode_start, deterministic)`` on the continuous env.
    :param gripper: Whether the hybrid space has a gripper part.
    :param terminate_action: Whether the hybrid space has a terminate part (the expert never terminates).
    """

    def __init__(self, expert: Any, gripper: bool = True, terminate_action: bool = False) -> None:
        self.expert = expert
        self.gripper = gripper
        self.terminate_action = terminate_action

    @classmethod
    def for_env(cls, expert: Any, env: gym.Env) -> "HybridActionExpert":
        """
        The hybrid expert for the space of a wrapped env.

        :param expert: The continuous expert.
        :param env: An env wrapped in :class:`DiscreteGripperWrapper` (possibly under other wrappers).
        :return: The hybrid expert.
        """
        wrapper = find_gripper_wrapper(env)
        return cls(expert, gripper=wrapper.gripper, terminate_action=wrapper.terminate_action)

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[dict[str, np.ndarray], Any]:
        """
        The hybrid actions of a (batch of) observation(s).

        :param observation: Observation(s) of the env.
        :param state: The expert's state.
        :param episode_start: Envs whose episode just started.
        :param deterministic: Passed to the expert.
        :return: The hybrid action(s) (a dict of arrays batched like the observation) and the expert's state.
        """
        actions, state = self.expert.predict(
            observation, state=state, episode_start=episode_start, deterministic=deterministic
        )
        return to_hybrid(actions, gripper=self.gripper, terminate_action=self.terminate_action), state

    def __getattr__(self, name: str) -> Any:
        # The PD hooks of the rollout (initial_state, has_gripper, inject_failure...) are the expert's
        if name == "expert":
            raise AttributeError(name)
        return getattr(self.expert, name)


def find_gripper_wrapper(env: gym.Env) -> DiscreteGripperWrapper:
    """
    The :class:`DiscreteGripperWrapper` in an env's wrapper chain.

    :param env: The env.
    :return: The wrapper.
    :raises ValueError: If the env has none.
    """
    current = env
    while isinstance(current, gym.Wrapper):
        if isinstance(current, DiscreteGripperWrapper):
            return current
        current = current.env
    raise ValueError(f"{env} is not wrapped in DiscreteGripperWrapper")


def to_hybrid_space(continuous_action: np.ndarray, action_space: spaces.Space) -> dict[str, np.ndarray]:
    """
    :func:`to_hybrid` for the space of a :class:`DiscreteGripperWrapper` (its parts say which ones to make).

    :param continuous_action: Continuous action(s), shape ``(..., 3)`` or ``(..., 4)``.
    :param action_space: The wrapper's ``Dict`` space (``arm``, and ``gripper`` and/or ``terminate``).
    :return: The hybrid action(s).
    :raises TypeError: For another space: a continuous expert's action maps only to the wrapper's parts.
    """
    keys = set(action_space.spaces) if isinstance(action_space, spaces.Dict) else set()
    if ARM not in keys or not keys <= {ARM, GRIPPER, TERMINATE}:
        raise TypeError(
            f"A continuous end-effector action (a PD expert's) maps to the Dict(arm, gripper, terminate) spaces of "
            f"DiscreteGripperWrapper, not to {action_space}: give an expert that answers in that space"
        )
    return to_hybrid(continuous_action, gripper=GRIPPER in keys, terminate_action=TERMINATE in keys)
