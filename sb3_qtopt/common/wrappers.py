"""Environment wrappers that make seeded training runs repeatable."""

from typing import Any

import gymnasium as gym
import numpy as np


class SeededResetWrapper(gym.Wrapper):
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

    :param env: Environment to wrap (any Gymnasium env; only those that reseed on unseeded resets need it).
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._reset_seeds: np.random.Generator | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        if seed is not None:
            self._reset_seeds = np.random.default_rng(seed)
        elif self._reset_seeds is not None:
            seed = int(self._reset_seeds.integers(2**31 - 1))
        return self.env.reset(seed=seed, options=options)
