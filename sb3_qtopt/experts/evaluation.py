"""Success rate of the PD experts, measured with the common evaluator (:mod:`sb3_qtopt.common.evaluation`)."""

from typing import Any

from sb3_qtopt.common.evaluation import evaluate_success
from sb3_qtopt.experts.controllers import PandaPDController, make_pd_controller
from sb3_qtopt.hybrid.wrappers import HYBRID_ENV_IDS, HybridActionExpert, continuous_env_id


def evaluate_pd_controller(
    env_id: str,
    n_episodes: int = 100,
    seed: int = 0,
    n_envs: int = 4,
    controller: PandaPDController | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> dict[str, float]:
    """
    Success rate of a pure PD controller, with episode ``k`` reset from ``seed + k`` (see :func:`evaluate_success`).

    :param env_id: panda-gym v3 or Fetch env id, or a hybrid id of :data:`sb3_qtopt.hybrid.HYBRID_ENV_IDS` (the
        controller of the wrapped task then acts through :class:`sb3_qtopt.hybrid.HybridActionExpert`).
    :param n_episodes: Number of episodes to run.
    :param seed: Seed of the first episode.
    :param n_envs: Number of envs stepped together (the controller is called on their batch; no effect on the result).
    :param controller: Controller to evaluate (default: ``make_pd_controller(env_id)``).
    :param env_kwargs: Keyword arguments of ``gym.make``.
    :return: ``success_rate``, ``mean_episode_length`` and ``n_episodes``.
    """
    controller = controller if controller is not None else make_pd_controller(continuous_env_id(env_id))
    terminate_action = bool((env_kwargs or {}).get("terminate_action", False))
    expert = HybridActionExpert(controller, terminate_action=terminate_action) if env_id in HYBRID_ENV_IDS else controller
    return evaluate_success(expert, env_id, n_episodes=n_episodes, seed=seed, n_envs=n_envs, env_kwargs=env_kwargs)
