"""Callbacks that fill the replay buffer with expert offline data before online training."""

import os
import time
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from sb3_qtopt.common.callbacks import learn_shows_progress
from sb3_qtopt.experts.mixture import PDMixture, resolve_mixture
from sb3_qtopt.offline.adapters import Expert, check_failures_supported, resolve_expert
from sb3_qtopt.offline.buffers import BUFFER_MARKER, add_offline_data, offline_steps_in
from sb3_qtopt.offline.dataset import OfflineDataset
from sb3_qtopt.offline.rollout import collect_expert_dataset, collect_offline_dataset, vec_env_id
from sb3_qtopt.offline.store import check_location, dataset_exists, load_offline_dataset, save_offline_dataset

__all__ = ["BUFFER_MARKER", "ExpertCallback", "PDExpertCallback"]


class ExpertCallback(BaseCallback):
    """
    Fill the replay buffer with expert offline data at the start of training.

    At the first ``learn()`` the callback either loads ``dataset_path`` (when it exists) or rolls out the
    expert/random episode mixture on the training VecEnv (and saves the dataset to ``dataset_path`` when given),
    then adds every transition, whole episodes in order, to ``model.replay_buffer`` with the ordinary ``add()``.
    A buffer with ``offline_mode(enabled)`` marks these transitions as offline. Afterwards the env is reset so
    that online training starts from fresh episodes. The offline data do not advance ``model.num_timesteps``;
    ``offline_steps`` tells how many transitions were added (benchmarks add it to the env-step count).

    Nothing is added again on a later ``learn()``, nor when the buffer already holds offline data (e.g. after
    ``load_replay_buffer``).

    The expert is called once per step with the batched, unnormalised observations of all the envs of the
    VecEnv (a dict of ``(n_envs, ...)`` arrays for goal envs, an ``(n_envs, ...)`` array otherwise) and answers
    ``(n_envs, *action_shape)`` actions in the env's action space: as ``expert.predict(obs, state, episode_start,
    deterministic)`` when it has ``predict`` (SB3 model, PD controller, user class), else as ``expert(obs)``.

    Without ``mixture``, the data get the paper's episode kinds without injected failures (``"no_failures"``) and a
    loaded dataset is accepted whatever its mixture; with one, a loaded dataset must have been generated with it.
    Failures need an expert that injects them (a PD controller, or one with ``inject_failure(mask, failure,
    drop_after)``): for any other expert a mixture with failures is refused here. ``dataset_path`` is a ``.npz``
    file, a Minari dataset folder or a local Minari dataset id (``"namespace/name-v0"`` under
    ``MINARI_DATASETS_PATH``), see :mod:`sb3_qtopt.offline.store`.

    In a yml file (rl-zoo3's ``callback:`` list) the expert is an import path, e.g.
    ``- sb3_qtopt.ExpertCallback: {expert: "my_package.experts:MyExpert", expert_kwargs: {gain: 5.0}}``.

    :param expert: The expert, or the import path of one (``"package.module:Name"``; a class is instantiated with
        ``expert_kwargs``), or ``None``: only load ``dataset_path``, which must exist.
    :param n_offline_steps: Offline transitions, ``n_envs * (n // n_envs)`` are added (``None``: all of a loaded dataset).
    :param mixture: Episode mixture: a :class:`PDMixture`, a preset name of ``MIXTURE_PRESETS`` or a dict of fields.
    :param dataset_path: Where the data are loaded from if they exist, else written to (``None``: neither).
    :param seed: Seed of the episode plans and random actions (and of the first env reset).
    :param env_id: Env id stored with the data and checked against a loaded dataset (default: from the envs' spec).
    :param deterministic: Passed to the expert's ``predict``.
    :param progress_bar: Show a progress bar (also shown when ``verbose >= 1`` or the run shows one).
    :param expert_kwargs: Keyword arguments of the expert class that ``expert`` names.
    :param verbose: Verbosity level: 0 no output, 1 info.
    """

    def __init__(
        self,
        expert: Expert | str | None,
        n_offline_steps: int | None = 30_000,
        mixture: PDMixture | str | dict[str, Any] | None = None,
        dataset_path: str | os.PathLike | None = None,
        seed: int | None = None,
        env_id: str | None = None,
        deterministic: bool = True,
        progress_bar: bool = False,
        expert_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        if n_offline_steps is not None and n_offline_steps < 1:
            raise ValueError(f"n_offline_steps must be positive, got {n_offline_steps}")
        if dataset_path is not None:
            check_location(dataset_path)
        if expert is not None or expert_kwargs:
            expert = resolve_expert(expert, expert_kwargs)
        self.expert = expert
        self.n_offline_steps = n_offline_steps
        # None: no mixture asked for, so a loaded dataset of any mixture is fine
        self.requested_mixture = resolve_mixture(mixture, "no_failures") if mixture is not None else None
        self.mixture = self.requested_mixture or resolve_mixture("no_failures")
        if expert is not None:
            check_failures_supported(expert, self.mixture)
        self.dataset_path = os.fspath(dataset_path) if dataset_path is not None else None
        self.seed = seed
        self.env_id = env_id
        self.deterministic = deterministic
        self.progress_bar = progress_bar
        self.offline_steps = 0
        self.dataset: OfflineDataset | None = None
        self.loaded_from_file = False
        self._done = False

    @property
    def _name(self) -> str:
        return type(self).__name__

    def _on_training_start(self) -> None:
        if self._done:
            return
        self._done = True
        if not isinstance(self.model, OffPolicyAlgorithm) or self.model.replay_buffer is None:
            raise TypeError(f"{self._name} needs an off-policy algorithm with a replay buffer")
        buffer = self.model.replay_buffer
        already = offline_steps_in(buffer)
        if already > 0:
            # Offline data already in the buffer (loaded replay buffer): count it, add nothing
            self.offline_steps = already
            if self.verbose >= 1:
                print(f"{self._name}: replay buffer already holds {already} offline transitions")
            return

        env = self.model.get_env()
        assert env is not None, f"{self._name} needs the model's training env"
        show_progress = self.progress_bar or self.verbose >= 1 or learn_shows_progress(self)
        start_time = time.time()
        self.dataset = self._get_dataset(env, show_progress)
        n_steps = self.n_offline_steps if self.n_offline_steps is not None else self.dataset.n_steps
        self.offline_steps = add_offline_data(
            buffer, self.dataset, n_steps, progress_bar=show_progress, name=self.dataset_path or "generated data"
        )
        setattr(buffer, BUFFER_MARKER, self.offline_steps)

        # Online training starts from fresh episodes, not from where the rollout left the envs
        self.model._last_obs = env.reset()  # type: ignore[assignment]
        self.model._last_episode_starts = np.ones((env.num_envs,), dtype=bool)
        vec_normalize = self.model.get_vec_normalize_env()
        if vec_normalize is not None:
            self.model._last_original_obs = vec_normalize.get_original_obs()

        self.logger.record("offline/steps", self.offline_steps)
        self.logger.record("offline/episodes", self.dataset.n_episodes)
        self.logger.record("offline/success_rate", self.dataset.success_rate)
        self.logger.record("offline/time_s", time.time() - start_time)
        if self.verbose >= 1:
            source = f"loaded from {self.dataset_path}" if self.loaded_from_file else "generated"
            print(
                f"{self._name}: {self.offline_steps} offline transitions ({source}, "
                f"{self.dataset.n_episodes} episodes, success rate {self.dataset.success_rate:.2f})"
            )

    def _resolve_env_id(self, env: VecEnv) -> str:
        """Env id stored with the data (``""`` for envs made without one)."""
        if self.env_id is not None:
            return self.env_id
        spec = env.get_attr("spec", indices=[0])[0]
        return spec.id if spec is not None else ""

    def _collect(self, env: VecEnv, env_id: str, n_steps: int, show_progress: bool) -> OfflineDataset:
        """Roll out the mixture with the expert (the hook :class:`PDExpertCallback` overrides)."""
        if self.expert is None:
            raise ValueError(f"{self._name} has no expert to generate data with, and no dataset at {self.dataset_path!r}")
        return collect_expert_dataset(
            env,
            self.expert,
            n_steps,
            mixture=self.mixture,
            env_id=env_id,
            seed=self.seed,
            progress_bar=show_progress,
            deterministic=self.deterministic,
        )

    def _get_dataset(self, env: VecEnv, show_progress: bool) -> OfflineDataset:
        env_id = self._resolve_env_id(env)
        path = self.dataset_path
        if path is not None and dataset_exists(path):
            dataset = load_offline_dataset(path, env_id or None, env.observation_space, env.action_space)
            stored_mixture = dataset.metadata.get("mixture")
            wanted = self.requested_mixture
            if wanted is not None and stored_mixture is not None and stored_mixture != wanted.to_dict():
                raise ValueError(
                    f"Offline dataset {path!r} was generated with mixture {stored_mixture}, "
                    f"not with the requested {wanted.to_dict()}"
                )
            if self.n_offline_steps is not None and dataset.n_steps < self.n_offline_steps:
                raise ValueError(
                    f"Offline dataset {path!r} holds {dataset.n_steps} transitions, "
                    f"fewer than n_offline_steps={self.n_offline_steps}"
                )
            self.loaded_from_file = True
            return dataset
        if self.n_offline_steps is None:
            raise ValueError(f"{self._name}: n_offline_steps=None needs an existing dataset, none at {path!r}")
        dataset = self._collect(env, env_id, self.n_offline_steps, show_progress)
        if path is not None:
            spec = env.get_attr("spec", indices=[0])[0]
            save_offline_dataset(dataset, path, env.observation_space, env.action_space, env_spec=spec)
        return dataset

    def _on_step(self) -> bool:
        return True


class PDExpertCallback(ExpertCallback):
    """
    :class:`ExpertCallback` with the scripted PD controller of the panda-gym task (paper, section 3).

    The controller is made from the env id at the first ``learn()``; the mixture defaults to the paper's,
    failures included (they apply to the tasks with a gripper).

    :param n_offline_steps: Number of offline transitions (the paper uses 30k or 10k); ``n_envs * (n // n_envs)`` are added.
    :param mode: Mixture preset, a key of ``MIXTURE_PRESETS`` (``"paper"``, ``"pd_episode"`` or ``"random"``).
    :param mixture: Finer control: a :class:`PDMixture` (replaces the preset) or a dict of fields overriding ``mode``.
    :param dataset_path: ``.npz`` file, Minari dataset folder or id: loaded if it exists (same env and mixture), else written.
    :param seed: Seed of the episode plans and random actions (and of the first env reset).
    :param env_id: Env id of the training env (default: read from the envs' spec).
    :param progress_bar: Show a progress bar (also shown when ``verbose >= 1`` or the run shows one).
    :param controller_kwargs: Keyword arguments of the PD controller.
    :param verbose: Verbosity level: 0 no output, 1 info.
    """

    def __init__(
        self,
        n_offline_steps: int = 30_000,
        mode: str = "paper",
        mixture: PDMixture | dict[str, Any] | None = None,
        dataset_path: str | os.PathLike | None = None,
        seed: int | None = None,
        env_id: str | None = None,
        progress_bar: bool = False,
        controller_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
    ) -> None:
        if n_offline_steps < 1:
            raise ValueError(f"n_offline_steps must be positive, got {n_offline_steps}")
        super().__init__(
            None,
            n_offline_steps,
            mixture=resolve_mixture(mixture, mode),
            dataset_path=dataset_path,
            seed=seed,
            env_id=env_id,
            progress_bar=progress_bar,
            verbose=verbose,
        )
        self.controller_kwargs = controller_kwargs

    def _resolve_env_id(self, env: VecEnv) -> str:
        # The PD controller is chosen by the env id: an env without one cannot have a PD expert
        return self.env_id if self.env_id is not None else vec_env_id(env)

    def _collect(self, env: VecEnv, env_id: str, n_steps: int, show_progress: bool) -> OfflineDataset:
        return collect_offline_dataset(
            env,
            n_steps,
            mixture=self.mixture,
            env_id=env_id,
            seed=self.seed,
            progress_bar=show_progress,
            controller_kwargs=self.controller_kwargs,
        )
