"""
Environment registration done lazily, where an env is made (panda-gym imports pybullet, gymnasium-robotics MuJoCo).

These are for the env-making helpers (evaluation, expert rollouts, the distributed collectors, the quick start,
the benchmarks); ``QTOpt`` itself registers nothing, as SB3's algorithms do: make a Panda env after
``import panda_gym``, or pass the id as ``"panda_gym:PandaReach-v3"`` (Gymnasium imports the module).
"""

import contextlib
import io

# Env id prefix of the gymnasium-robotics tasks registered here (the Fetch arm; other gymnasium-robotics
# families, e.g. the Shadow hand or the mazes, are not covered by the experts and are left to the user)
FETCH_PREFIX = "Fetch"


def is_fetch_env_id(env_id: str) -> bool:
    """
    Whether an env id names a gymnasium-robotics Fetch task (``FetchReach-v4``, ``FetchPickAndPlaceDense-v4``...).

    :param env_id: Gymnasium env id.
    :return: ``True`` for ``Fetch*`` ids.
    """
    return env_id.startswith(FETCH_PREFIX)


def ensure_gymnasium_robotics_registered(env_id: str | None = None) -> None:
    """
    Register the gymnasium-robotics envs with Gymnasium before a Fetch env is made.

    Importing ``gymnasium_robotics`` registers them (``gym.register_envs`` makes that import explicit); it imports
    MuJoCo, so it is done only here, for ``Fetch*`` ids, and ``import sb3_qtopt`` stays free of both. The Farama
    notice that gymnasium-robotics 1.4 prints on stderr at import (about the Adroit hand's rewards, unrelated to
    Fetch) is swallowed.

    :param env_id: Id of the env about to be made: gymnasium_robotics is imported only for ``Fetch*`` ids
        (``None``: always).
    :raises ImportError: With the install command, if gymnasium-robotics or MuJoCo is missing.
    """
    if env_id is not None and not is_fetch_env_id(env_id):
        return
    import gymnasium as gym

    try:
        with contextlib.redirect_stderr(io.StringIO()):
            import gymnasium_robotics
    except ImportError as error:
        raise ImportError(
            f"{env_id or 'The Fetch tasks'} need gymnasium-robotics and MuJoCo: pip install 'sb3-qtopt[fetch]' "
            f"(gymnasium-robotics 1.4.x with mujoco >= 3.3.7, < 3.12; see docs/guide/fetch.md). Import failed: {error}"
        ) from error
    gym.register_envs(gymnasium_robotics)


def ensure_panda_gym_registered(env_id: str | None = None) -> None:
    """
    Register the env package an env id needs with Gymnasium before the env is made: panda-gym for ``Panda*``
    ids, gymnasium-robotics for ``Fetch*`` ids (see :func:`ensure_gymnasium_robotics_registered`).

    Call it right before ``gym.make``/``make_vec_env`` rather than importing panda_gym at module level, so that
    ``import sb3_qtopt`` stays free of pybullet (and of MuJoCo).

    :param env_id: Id of the env about to be made: panda_gym is imported only for ``Panda*`` ids (``None``: always,
        gymnasium-robotics never), gymnasium_robotics only for ``Fetch*`` ids.
    """
    if env_id is not None and is_fetch_env_id(env_id):
        ensure_gymnasium_robotics_registered(env_id)
    elif env_id is None or env_id.startswith("Panda"):
        from sb3_qtopt.common.quiet import silence_pybullet_connect

        silence_pybullet_connect()  # before panda_gym's import, which imports pybullet
        import panda_gym  # noqa: F401


# The general name: every call site of ensure_panda_gym_registered covers the Fetch ids too
ensure_env_registered = ensure_panda_gym_registered
