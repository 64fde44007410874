"""QTOpt's argument checks (one home for the constructor and ``QTOpt.load(**kwargs)``: errors name the argument) and
its defaults that depend on the task (one home for ``QTOpt`` and ``QTOptPolicy``)."""

from typing import Any

from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv
from torch.nn import functional as F

from sb3_qtopt.common.checks import check_float, check_int, check_learning_rate, check_train_freq
from sb3_qtopt.common.goal_envs import ends_on_success, is_goal_space, sparse_goal_reward

LOSSES = {"huber": F.smooth_l1_loss, "mse": F.mse_loss}


def _check_gradient_steps(gradient_steps: Any) -> None:
    check_int("gradient_steps", gradient_steps)
    if gradient_steps < -1:
        raise ValueError(
            f"gradient_steps must be >= 0, or -1 for as many gradient steps as env steps collected, got {gradient_steps}"
        )


def _check_target_bounds(target_bounds: Any) -> None:
    if isinstance(target_bounds, str) and target_bounds == AUTO:
        return
    if target_bounds is not None and not (
        len(target_bounds) == 2
        and check_float("target_bounds[0]", target_bounds[0]) < check_float("target_bounds[1]", target_bounds[1])
    ):
        raise ValueError(f"target_bounds must be (low, high) with low < high, None or {AUTO!r}, got {target_bounds}")


def _check_loss(loss: Any) -> None:
    if loss not in LOSSES:
        raise ValueError(f"loss must be one of {sorted(LOSSES)}, got {loss!r}")


# What QTOpt cannot run, by argument. Values SB3's off-policy algorithms accept stay accepted: a buffer smaller
# than a batch (sampled with replacement), gradient_steps 0 (collect only) and -1 (one step per env step).
SETTING_CHECKS: dict[str, Any] = {
    "learning_rate": check_learning_rate,
    "buffer_size": lambda value: check_int("buffer_size", value, minimum=1),
    # SB3 only compares it with num_timesteps, so a float such as 1e4 (from a yml file) runs as well
    "learning_starts": lambda value: check_float("learning_starts", value, low=0.0),
    "batch_size": lambda value: check_int("batch_size", value, minimum=1),
    "tau": lambda value: check_float("tau", value, 0.0, 1.0),
    "gamma": lambda value: check_float("gamma", value, 0.0, 1.0),
    "train_freq": check_train_freq,
    "gradient_steps": _check_gradient_steps,
    "n_steps": lambda value: check_int("n_steps", value, minimum=1),
    "exploration_epsilon": lambda value: check_float("exploration_epsilon", value, 0.0, 1.0),
    "lagged_target_interval": lambda value: check_int("lagged_target_interval", value, minimum=1),
    "loss": _check_loss,
    "conservative_weight": lambda value: check_float("conservative_weight", value, low=0.0),
    "conservative_samples": lambda value: check_int("conservative_samples", value, minimum=1),
    "target_bounds": _check_target_bounds,
}


def check_settings(**settings: Any) -> None:
    """
    Refuse settings that QTOpt cannot run with an error naming the argument; the constructor and
    ``QTOpt.load(**kwargs)`` both call it.

    :param settings: QTOpt arguments by name; names without a check (e.g. ``verbose``) pass.
    """
    for name, value in settings.items():
        if name in SETTING_CHECKS:
            SETTING_CHECKS[name](value)


# Defaults that depend on the task. QTOpt and QTOptPolicy take ``None`` for them ("by task"; ``target_bounds``:
# ``"auto"``) and resolve it here, at build time: a goal-conditioned env (``observation``/``achieved_goal``/
# ``desired_goal``) gets the object-task recipe's values, measured on PandaPush-v3 and PandaPickAndPlace-v3
# (docs/results.md), every other env the values these settings had before they depended on the task. This is the one
# home of these numbers: the zoo's recipe entries leave them out.
AUTO = "auto"
GENERIC_DEFAULTS: dict[str, Any] = dict(tau=0.005, lagged_target_interval=1000, exploration_epsilon=0.1)
GOAL_DEFAULTS: dict[str, Any] = dict(tau=0.05, lagged_target_interval=200, exploration_epsilon=0.2)
# The acting and input options of QTOptPolicy. GENERIC_POLICY_DEFAULTS are also what a model saved before these
# defaults depended on the task was built with (its saved policy_kwargs lack them).
GENERIC_POLICY_DEFAULTS: dict[str, Any] = dict(action_heads="first", normalize_observations=False, action_penalty=0.0)
GOAL_POLICY_DEFAULTS: dict[str, Any] = dict(action_heads="mean", normalize_observations=True, action_penalty=0.2)


def task_defaults(observation_space: spaces.Space | None) -> dict[str, Any]:
    """
    :param observation_space: The env's observation space (``None``: not known yet).
    :return: ``tau``, ``lagged_target_interval`` and ``exploration_epsilon`` for this task.
    """
    return dict(GOAL_DEFAULTS if is_goal_space(observation_space) else GENERIC_DEFAULTS)


def policy_defaults(observation_space: spaces.Space | None) -> dict[str, Any]:
    """
    :param observation_space: The policy's observation space.
    :return: ``action_heads``, ``normalize_observations`` and ``action_penalty`` for this task.
    """
    return dict(GOAL_POLICY_DEFAULTS if is_goal_space(observation_space) else GENERIC_POLICY_DEFAULTS)


def default_target_bounds(env: VecEnv | None, gamma: float) -> tuple[float, float] | None:
    """
    ``target_bounds="auto"``: the range of every return of a -1/0 goal reward, ``(-1 / (1 - gamma), 0)``, where the
    env's ``compute_reward`` is that reward (:func:`~sb3_qtopt.common.goal_envs.sparse_goal_reward`); else no clip.

    :param env: The training env (``None``: not known).
    :param gamma: Discount factor.
    :return: The bounds, or ``None``.
    """
    if env is None or gamma >= 1.0 or not sparse_goal_reward(env):
        return None
    return (round(-1.0 / (1.0 - gamma), 9), 0.0)  # rounded: gamma 0.95 gives -20.0, not -19.999999999999982


def default_relabel_dones(env: VecEnv | None) -> bool:
    """
    The ``relabel_dones`` of QTOpt's default goal buffer: ``True`` where the env ends its episodes on success and its
    reward is -1/0, so that success can be read from a relabelled reward (panda-gym's sparse tasks); else ``False``
    (Fetch's episodes never end on success).

    :param env: The training env.
    :return: Whether relabelled successes are terminal.
    """
    return env is not None and ends_on_success(env) is True and sparse_goal_reward(env)
