"""Energy-based prioritisation and the dynamic offline/online buffer of the paper (Fig. 4)."""

from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

from sb3_qtopt.buffers.energy import energy_priorities, trajectory_energy
from sb3_qtopt.buffers.her_hgg_buffer import HerHggReplayBuffer

RETIRE_SCAN_ROWS = 4096


class EnergyDynamicBuffer(HerHggReplayBuffer):
    """
    :class:`HerHggReplayBuffer` (HER, offline markers; HGG goals come from :class:`~sb3_qtopt.hgg.HGGCallback`) with EBP
    (Energy-Based Prioritisation, Zhao & Tresp, 2018) and the dynamic buffer of the paper (Fig. 4).

    EBP: when an episode finishes, the energy of its achieved-goal trajectory
    (:func:`sb3_qtopt.buffers.energy.trajectory_energy`) becomes its priority. A batch element drawn
    "by energy" picks a trajectory with probability proportional to ``energy_priorities(priority)`` and
    a time step uniformly within it; the others are drawn uniformly over transitions. HER relabelling
    then applies to the whole batch as usual.

    Dynamic buffer: offline transitions (added under ``offline_mode(True)``, normally before any online
    data) are retired, oldest first, as online data comes in: after ``n`` online transitions, the oldest
    ``floor(n * N_off / offline_decay_steps)`` of the ``N_off`` offline transitions ever added no longer
    get sampled (retirement is checked each time an online episode finishes, and works per transition:
    goals for HER may still come from the retired part of a partly retired episode). With the default
    ``offline_decay_steps=None`` each online transition replaces one offline transition, as if the buffer
    had the size of the offline data set. ``dynamic=False`` keeps offline data until SB3's circular buffer
    overwrites it (the paper's "normal buffer").

    Batch composition: with ``offline_sample_ratio=None`` transitions are drawn from all sampleable data,
    so the offline share of a batch follows ``offline_fraction``; with a number, that share of the batch
    (stochastically rounded) comes from offline data and the rest from online data, or everything from
    the one pool that is not empty. Inside each pool an element is drawn by energy with probability
    ``energy_sampling_prob`` (the paper's alpha), else uniformly. The paper's Fig. 7/8 runs use "an 80%
    sampling rate between online and offline data", which reads as ``offline_sample_ratio=0.2``
    (80% online); the default alpha of 0.25 follows Fig. 4 ("with 1 - alpha ... the rest 3/4").

    The statistics of the last batch are kept in ``last_batch_offline_share`` and
    ``last_batch_energy_share``; ``offline_fraction`` is the offline share of the sampleable (non-retired)
    transitions.

    :param buffer_size: Max number of elements in the buffer.
    :param observation_space: Goal-conditioned ``Dict`` observation space.
    :param action_space: Action space.
    :param env: The training VecEnv.
    :param energy_sampling_prob: Probability ``alpha`` that a batch element is drawn by energy (0 disables EBP).
    :param energy_temperature: Temperature ``> 0`` of the energy weights, ``(energy + eps) ** (1 / T)``.
    :param energy_rank: Weight trajectories by the rank of their energy instead of the energy itself.
    :param clip_energy: Upper bound ``>= 0`` of the per-step energy gain (0.5 in the reference for PickAndPlace).
    :param w_potential: Weight of the potential energy.
    :param w_kinetic: Weight of the kinetic energy.
    :param energy_dt: Control period of the environment in seconds (panda-gym: 0.04), for velocities.
    :param dynamic: Retire offline data as online data arrives (dynamic buffer); False keeps it (normal buffer).
    :param offline_decay_steps: Online transitions after which all offline data is retired (``None``: as many as offline).
    :param offline_sample_ratio: Share of each batch taken from offline data (``None``: in proportion to what is stored).
    :param kwargs: Further arguments of :class:`HerHggReplayBuffer` (HER settings, device, n_envs, ...).
    """

    #: ``trajectory_energies`` (float64) and ``retired`` (bool), for the memory estimate made before allocation.
    extra_row_nbytes = 9

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Dict,
        action_space: spaces.Space,
        env: VecEnv | None,
        energy_sampling_prob: float = 0.25,
        energy_temperature: float = 1.0,
        energy_rank: bool = False,
        clip_energy: float = 0.5,
        w_potential: float = 1.0,
        w_kinetic: float = 1.0,
        energy_dt: float = 0.04,
        dynamic: bool = True,
        offline_decay_steps: int | None = None,
        offline_sample_ratio: float | None = None,
        **kwargs: Any,
    ):
        problems = []
        if not 0.0 <= energy_sampling_prob <= 1.0:
            problems.append(f"energy_sampling_prob must be in [0, 1], got {energy_sampling_prob}")
        if offline_sample_ratio is not None and not 0.0 <= offline_sample_ratio <= 1.0:
            problems.append(f"offline_sample_ratio must be in [0, 1] or None, got {offline_sample_ratio}")
        if clip_energy < 0:
            problems.append(f"clip_energy must be >= 0, got {clip_energy}")
        if energy_temperature <= 0:
            problems.append(f"energy_temperature must be > 0, got {energy_temperature}")
        if energy_dt <= 0:
            problems.append(f"energy_dt must be > 0, got {energy_dt}")
        if offline_decay_steps is not None and offline_decay_steps < 1:
            problems.append(f"offline_decay_steps must be >= 1 or None, got {offline_decay_steps}")
        if problems:
            raise ValueError(f"{type(self).__name__}: invalid arguments:\n  - " + "\n  - ".join(problems))
        super().__init__(buffer_size, observation_space, action_space, env, **kwargs)

        self.energy_sampling_prob = energy_sampling_prob
        self.energy_temperature = energy_temperature
        self.energy_rank = energy_rank
        self.clip_energy = clip_energy
        self.w_potential = w_potential
        self.w_kinetic = w_kinetic
        self.energy_dt = energy_dt
        self.dynamic = dynamic
        self.offline_decay_steps = offline_decay_steps
        self.offline_sample_ratio = offline_sample_ratio

        # Priority of the episode each transition belongs to (set when the episode finishes).
        self.trajectory_energies = np.zeros((self.buffer_size, self.n_envs), dtype=np.float64)
        self.retired = np.zeros((self.buffer_size, self.n_envs), dtype=bool)
        self.n_offline_added = 0
        self.n_offline_active = 0  # stored, not retired
        self.n_online_after_offline = 0
        self.last_batch_energy_share: float | None = None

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
        # Offline data overwritten by the circular buffer is gone without being retired.
        self.n_offline_active -= int(np.count_nonzero(self.offline_markers[self.pos] & ~self.retired[self.pos]))
        self.retired[self.pos] = False
        self.trajectory_energies[self.pos] = 0.0
        if self._offline_mode:
            self.n_offline_added += self.n_envs
            self.n_offline_active += self.n_envs
        elif self.n_offline_added:
            self.n_online_after_offline += self.n_envs
        super().add(obs, next_obs, action, reward, done, infos)
        if self.dynamic and not self._offline_mode and np.any(done):
            self._retire_offline()

    def _on_episode_end(self, env_idx: int, indices: np.ndarray) -> None:
        super()._on_episode_end(env_idx, indices)
        self.trajectory_energies[indices, env_idx] = trajectory_energy(
            self.episode_achieved_goals(env_idx, indices),
            dt=self.energy_dt,
            w_potential=self.w_potential,
            w_kinetic=self.w_kinetic,
            clip_energy=self.clip_energy,
        )

    def _retire_offline(self) -> None:
        """Retire the oldest offline transitions beyond what the replacement schedule still allows."""
        if self.n_offline_added == 0:
            return
        decay_steps = self.offline_decay_steps or self.n_offline_added
        replaced = min(self.n_offline_added, self.n_online_after_offline * self.n_offline_added // decay_steps)
        excess = self.n_offline_active - (self.n_offline_added - replaced)
        if excess <= 0:
            return
        self.n_offline_active -= excess
        self.invalidate_sampling_cache()
        # Scan rows from the oldest (environments in index order within a row) in chunks: offline data
        # is normally the oldest, so the scan stops early even in a large buffer.
        start, stop = (self.pos, self.pos + self.buffer_size) if self.full else (0, self.pos)
        for lo in range(start, stop, RETIRE_SCAN_ROWS):
            rows = np.arange(lo, min(lo + RETIRE_SCAN_ROWS, stop)) % self.buffer_size
            found = np.flatnonzero((self.offline_markers[rows] & ~self.retired[rows]).ravel())[:excess]
            self.retired[rows[found // self.n_envs], found % self.n_envs] = True
            excess -= len(found)
            if excess == 0:
                return

    def _sampleable_mask(self) -> np.ndarray:
        return (self.ep_length > 0) & ~self.retired

    # ----------------------------------------------------------------- sampling
    def _pool_indices(self, name: str) -> np.ndarray:
        def compute() -> np.ndarray:
            mask = self._sampleable_mask()
            if name == "offline":
                mask &= self.offline_markers
            elif name == "online":
                mask &= ~self.offline_markers
            return np.flatnonzero(mask)

        return self._cached(name, compute)

    def _energy_cdf(self, name: str) -> np.ndarray:
        def compute() -> np.ndarray:
            indices = self._pool_indices(name)
            weights = energy_priorities(
                self.trajectory_energies.ravel()[indices], temperature=self.energy_temperature, rank=self.energy_rank
            )
            # Dividing by the episode length turns a per-transition draw into "trajectory by energy,
            # then a uniform time step".
            return np.cumsum(weights / self.ep_length.ravel()[indices])

        return self._cached(f"{name}_energy_cdf", compute)

    def _draw(self, name: str, n_samples: int) -> tuple[np.ndarray, int]:
        indices = self._pool_indices(name)
        n_energy = int(np.random.binomial(n_samples, self.energy_sampling_prob))
        uniform = np.random.choice(indices, size=n_samples - n_energy, replace=True)
        if n_energy == 0:
            return uniform, 0
        cdf = self._energy_cdf(name)
        picks = np.searchsorted(cdf, np.random.random(n_energy) * cdf[-1], side="right")
        return np.concatenate([indices[np.minimum(picks, len(indices) - 1)], uniform]), n_energy

    def _sample_transition_indices(self, batch_size: int) -> tuple[np.ndarray, np.ndarray]:
        if len(self._pool_indices("all")) == 0:
            raise RuntimeError(
                "Unable to sample before the end of the first episode. We recommend choosing a value "
                "for learning_starts that is greater than the maximum number of timesteps in the environment."
            )
        if self.offline_sample_ratio is None:
            plan = [("all", batch_size)]
        elif len(self._pool_indices("offline")) == 0:
            plan = [("online", batch_size)]
        elif len(self._pool_indices("online")) == 0:
            plan = [("offline", batch_size)]
        else:
            expected = self.offline_sample_ratio * batch_size
            n_offline = int(expected) + int(np.random.random() < expected - int(expected))
            plan = [("offline", n_offline), ("online", batch_size - n_offline)]

        drawn, n_energy = [], 0
        for name, n_samples in plan:
            indices, n_by_energy = self._draw(name, n_samples)
            drawn.append(indices)
            n_energy += n_by_energy
        self.last_batch_energy_share = n_energy / batch_size
        return np.unravel_index(np.concatenate(drawn), self.ep_length.shape)
