"""Offline datasets as local Minari datasets (the Farama standard): save, load, check against an env's spaces.

``minari`` is imported inside the functions, so that ``import sb3_qtopt`` stays light. Only local datasets are
read or written (``MINARI_DATASETS_PATH``, default ``~/.minari/datasets``): nothing here downloads.

Layout of a dataset written here: Minari's own fields (observations ``o_0 .. o_T``, actions in the env's action
space, rewards, terminations, truncations, ``infos["is_success"]`` with ``T + 1`` entries, the first for the
reset), the dataset metadata key ``"sb3_qtopt"`` (env id, mixture, seed, expert...) and, per episode, the
metadata ``sb3_qtopt_kind`` and ``sb3_qtopt_failure``.
"""

import dataclasses
import os
import shutil
import tempfile
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec

from sb3_qtopt.common.extras import is_missing, missing_extra
from sb3_qtopt.experts.failures import FailureMode
from sb3_qtopt.offline.adapters import check_action_space, scale_actions, unscale_actions
from sb3_qtopt.offline.dataset import FORMAT_NAME, FORMAT_VERSION, UNKNOWN_KIND, OfflineDataset
from sb3_qtopt.offline.spaces import check_minari_spaces

METADATA_KEY = "sb3_qtopt"
_KIND_KEY, _FAILURE_KEY = "sb3_qtopt_kind", "sb3_qtopt_failure"
# Minari warns about every missing optional field; these are optional for a local dataset
_QUIET_FIELDS = r"`(code_permalink|author_email|eval_env)` is set to None|env_spec is None"


def import_minari() -> Any:
    """
    The ``minari`` module.

    :return: The module.
    :raises ImportError: With the install command, when it is missing.
    """
    try:
        import minari
    except ImportError as exc:
        if not is_missing(exc, "minari"):
            raise
        raise missing_extra("minari", "minari", "A Minari dataset") from exc
    return minari


def is_minari_id(name: str) -> bool:
    """
    Whether a string is a Minari dataset id, ``(namespace/)name-v<version>``.

    :param name: The string.
    :return: ``True`` for a dataset id.
    """
    import_minari()
    from minari.dataset.minari_dataset import parse_dataset_id

    try:
        parse_dataset_id(name)
    except (ValueError, TypeError):  # TypeError: no version (minari parses int(None))
        return False
    return True


def minari_data_path(location: str | os.PathLike) -> str | None:
    """
    Folder holding a local Minari dataset's ``metadata.json``, if the dataset exists.

    :param location: A Minari dataset id (under ``MINARI_DATASETS_PATH``), a dataset folder or its ``data`` folder.
    :return: The ``data`` folder, or ``None`` when there is no such dataset.
    """
    location = os.fspath(location)
    candidates = [location, os.path.join(location, "data")]
    if is_minari_id(location):
        from minari.storage.datasets_root_dir import get_dataset_path

        candidates.append(os.path.join(get_dataset_path(location), "data"))
    return next((path for path in candidates if os.path.isfile(os.path.join(path, "metadata.json"))), None)


def open_minari_dataset(source: Any) -> Any:
    """
    Open a local Minari dataset.

    :param source: A ``minari.MinariDataset``, a dataset id or a dataset folder.
    :return: The ``minari.MinariDataset``.
    :raises FileNotFoundError: If there is no such local dataset (nothing is downloaded).
    """
    minari = import_minari()
    if isinstance(source, minari.MinariDataset):
        return source
    data_path = minari_data_path(source)
    if data_path is None:
        raise FileNotFoundError(f"No local Minari dataset {os.fspath(source)!r} (searched MINARI_DATASETS_PATH and the path)")
    return minari.MinariDataset(data_path)


# Wrappers that keep no constructor arguments but change nothing of the task: left out of a stored spec quietly.
# SB3's Monitor (make_vec_env and the zoo add it) only records episode statistics; SeededResetWrapper only seeds.
BOOKKEEPING_WRAPPERS = ("stable_baselines3.common.monitor:Monitor", "sb3_qtopt.common.wrappers:SeededResetWrapper")


def recoverable_spec(env_spec: EnvSpec) -> EnvSpec:
    """
    The spec without the wrappers that ``gym.make`` cannot re-create, so that ``recover_environment()`` works.

    Gymnasium re-creates a wrapper only from the constructor arguments it recorded (``RecordConstructorArgs``); a spec
    read from a wrapped env (``env.spec``) also lists wrappers that recorded none, and ``gym.make`` then refuses it.

    :param env_spec: The env's spec, e.g. ``vec_env.get_attr("spec")[0]``.
    :return: The same spec with only the re-creatable wrappers.
    """
    kept = tuple(wrapper for wrapper in env_spec.additional_wrappers if wrapper.kwargs is not None)
    dropped = [w.name for w in env_spec.additional_wrappers if w.kwargs is None and w.entry_point not in BOOKKEEPING_WRAPPERS]
    if dropped:
        warnings.warn(
            f"The env spec is stored without the wrappers {dropped}, which do not record their constructor arguments "
            "(gymnasium.utils.RecordConstructorArgs): recover_environment() makes the env without them",
            stacklevel=3,
        )
    return dataclasses.replace(env_spec, additional_wrappers=kept)


def save_minari_dataset(
    dataset: OfflineDataset,
    dataset_id: str,
    observation_space: spaces.Space,
    action_space: spaces.Space,
    env_spec: EnvSpec | str | None = None,
    author: str = "sb3-qtopt",
    algorithm_name: str | None = None,
    description: str | None = None,
    data_format: str | None = None,
) -> Any:
    """
    Write an offline dataset as a new local Minari dataset.

    :param dataset: The dataset (actions scaled to ``[-1, 1]``; Minari gets them in the env's action space).
    :param dataset_id: New Minari dataset id, ``(namespace/)name-v<version>``, created under ``MINARI_DATASETS_PATH``.
    :param observation_space: The env's observation space.
    :param action_space: The env's bounded ``Box`` action space.
    :param env_spec: Spec (or registered id) of the env, so that ``dataset.recover_environment()`` works.
    :param author: Author stored in the metadata.
    :param algorithm_name: Stored in the metadata (default: the expert's name and the mixture's generator).
    :param description: Stored in the metadata (default: a summary of the data).
    :param data_format: Minari storage format (default: Minari's, HDF5).
    :return: The ``minari.MinariDataset``.
    :raises ValueError: If a dataset with this id exists (Minari does not overwrite), or the spaces do not fit the data.
    """
    minari = import_minari()
    from minari.data_collector import EpisodeBuffer

    box = check_action_space(action_space)
    if isinstance(observation_space, spaces.Dict) != isinstance(dataset.observations, dict):
        raise ValueError(f"Observation space {observation_space} does not fit the dataset's observations")
    if isinstance(env_spec, str):
        import gymnasium as gym

        env_spec = gym.spec(env_spec)
    if env_spec is not None:
        env_spec = recoverable_spec(env_spec)
    episodes = []
    for episode in dataset.episodes():
        actions = unscale_actions(episode.actions.reshape(len(episode.actions), *box.shape), box).astype(box.dtype)
        episodes.append(
            EpisodeBuffer(
                observations=episode.observations,
                actions=actions,
                rewards=episode.rewards,
                terminations=episode.terminated,
                truncations=episode.truncated,
                infos={"is_success": np.concatenate([[False], episode.is_success])},
            )
        )
    expert = dataset.metadata.get("expert", "an expert")
    summary = (
        f"{dataset.n_steps} transitions in {dataset.n_episodes} episodes on {dataset.env_id or 'an env'}, "
        f"from {expert} with the episode mixture {dataset.metadata.get('mixture')}"
    )
    with _new_dataset_folder(dataset_id), warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=_QUIET_FIELDS)
        storage = minari.create_dataset_from_buffers(
            dataset_id,
            episodes,
            observation_space=observation_space,
            action_space=box,
            algorithm_name=algorithm_name or f"sb3_qtopt expert mixture ({expert})",
            author=author,
            description=description or summary,
            data_format=data_format,
        ).storage
        ours = {"format": FORMAT_NAME, "format_version": FORMAT_VERSION, "env_id": dataset.env_id, **dataset.metadata}
        storage.update_metadata({METADATA_KEY: ours})
        labels = zip(dataset.episode_kinds, dataset.episode_failures, strict=True)
        storage.update_episode_metadata([{_KIND_KEY: str(kind), _FAILURE_KEY: str(failure)} for kind, failure in labels])
        if env_spec is not None:
            try:
                storage.update_metadata({"env_spec": env_spec.to_json()})
            except (TypeError, ValueError) as exc:  # kwargs that JSON cannot hold
                warnings.warn(f"The env spec of {dataset_id!r} cannot be stored ({exc}): recover_environment() will not work")
    return open_minari_dataset(dataset_id)


@contextmanager
def _new_dataset_folder(dataset_id: str) -> Iterator[None]:
    """
    Build a new dataset in a hidden folder of the datasets root, then move it in place in one ``os.replace``.

    Minari writes its ``metadata.json`` first and the episodes after: a run killed in between would leave a dataset
    that looks complete. Minari reads its root from ``MINARI_DATASETS_PATH`` at each call, hence the variable is
    pointed at the hidden folder while the body runs (Minari's listings skip hidden folders).
    """
    from minari.dataset.minari_dataset import parse_dataset_id
    from minari.namespace import create_namespace, list_local_namespaces
    from minari.storage.datasets_root_dir import get_dataset_path

    final = get_dataset_path(dataset_id)
    if final.exists():
        raise ValueError(f"A Minari dataset {dataset_id!r} already exists at {final}: Minari datasets are not overwritten")
    namespace = parse_dataset_id(dataset_id)[0]
    if namespace is not None and namespace not in list_local_namespaces():
        create_namespace(namespace)
    building = tempfile.mkdtemp(prefix=".sb3_qtopt-", dir=get_dataset_path())
    previous = os.environ.get("MINARI_DATASETS_PATH")
    try:
        os.environ["MINARI_DATASETS_PATH"] = building
        try:
            yield
        finally:
            if previous is None:
                del os.environ["MINARI_DATASETS_PATH"]
            else:
                os.environ["MINARI_DATASETS_PATH"] = previous
        final.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.replace(os.path.join(building, dataset_id), final)
        except OSError as exc:  # another process wrote it meanwhile
            raise ValueError(f"A Minari dataset {dataset_id!r} already exists at {final}") from exc
    finally:
        shutil.rmtree(building, ignore_errors=True)


def _step_success(infos: dict[str, Any] | None, n_steps: int) -> np.ndarray:
    """``is_success`` of each step from Minari infos (``T + 1`` entries, the reset first, or ``T``), else all False."""
    values = None
    for key in ("is_success", "success"):
        if infos and key in infos and not isinstance(infos[key], dict):
            values = np.asarray(infos[key], dtype=bool).reshape(-1)
            break
    if values is None or len(values) not in (n_steps, n_steps + 1):
        return np.zeros(n_steps, dtype=bool)
    return values[len(values) - n_steps :]


def load_minari_dataset(
    source: Any, observation_space: spaces.Space | None = None, action_space: spaces.Space | None = None
) -> OfflineDataset:
    """
    Read a local Minari dataset (ours or anyone's) into an :class:`OfflineDataset`, episode after episode.

    ``Box`` actions are scaled to ``[-1, 1]`` with the dataset's action bounds (and clipped there), as SB3
    buffers store them. An episode whose last step is neither terminated nor truncated is closed as a time-out.
    Episodes of foreign datasets get the kind ``UNKNOWN_KIND``.

    :param source: A ``minari.MinariDataset``, a local dataset id or a dataset folder.
    :param observation_space: The env's observation space, checked against the dataset's (``None``: not checked).
    :param action_space: The env's action space, checked against the dataset's (``None``: not checked).
    :return: The dataset; its metadata holds ours (mixture, seed...) when we wrote it, and ``minari_dataset_id``.
    :raises ValueError: If the spaces do not match, or an episode has a termination before its last step.
    """
    minari_dataset = open_minari_dataset(source)
    check_minari_spaces(minari_dataset, observation_space, action_space)
    name = minari_dataset.id
    dataset_action_space = minari_dataset.action_space
    if isinstance(dataset_action_space, spaces.Dict | spaces.Tuple) or (
        isinstance(minari_dataset.observation_space, spaces.Dict)
        and any(not isinstance(sub, spaces.Box) for sub in minari_dataset.observation_space.spaces.values())
    ):
        raise ValueError(
            f"Minari dataset {name!r}: only Box (or Discrete) actions and Box or flat Dict observations are supported"
        )
    episode_ids = minari_dataset.episode_indices
    extra = list(minari_dataset.storage.get_episode_metadata(episode_ids))
    observations, actions, rewards, terminated, truncated, success, lengths = [], [], [], [], [], [], []
    kinds, failures = [], []
    for episode, episode_metadata in zip(minari_dataset.iterate_episodes(episode_ids), extra, strict=True):
        n_steps = len(episode)
        if n_steps == 0:
            continue
        ends = np.asarray(episode.terminations, dtype=bool), np.asarray(episode.truncations, dtype=bool)
        if ends[0][:-1].any() or ends[1][:-1].any():
            raise ValueError(f"Minari dataset {name!r}: episode {episode.id} ends before its last step")
        step_actions = np.asarray(episode.actions).reshape(n_steps, -1)
        if isinstance(dataset_action_space, spaces.Box):
            step_actions = np.clip(
                scale_actions(step_actions.reshape(n_steps, *dataset_action_space.shape), dataset_action_space), -1.0, 1.0
            )
        observations.append(episode.observations)
        actions.append(step_actions.reshape(n_steps, -1))
        rewards.append(np.asarray(episode.rewards, dtype=np.float32))
        terminated.append(ends[0])
        truncated.append(ends[1] | (np.arange(n_steps) == n_steps - 1) & ~ends[0])
        success.append(_step_success(episode.infos, n_steps))
        lengths.append(n_steps)
        kinds.append(str(episode_metadata.get(_KIND_KEY, UNKNOWN_KIND)))
        failures.append(str(episode_metadata.get(_FAILURE_KEY, FailureMode.NONE.value)))
    if not lengths:
        raise ValueError(f"Minari dataset {name!r} holds no steps")
    ours = dict(minari_dataset.storage.metadata.get(METADATA_KEY) or {})
    for key in ("format", "format_version"):
        ours.pop(key, None)
    env_spec = minari_dataset.env_spec
    env_id = ours.pop("env_id", None) or (env_spec.id if env_spec is not None else "")
    if isinstance(observations[0], dict):
        stacked: Any = {key: np.concatenate([obs[key] for obs in observations]) for key in observations[0]}
    else:
        stacked = np.concatenate(observations)
    return OfflineDataset(
        env_id=env_id,
        observations=stacked,
        actions=np.concatenate(actions),
        rewards=np.concatenate(rewards),
        terminated=np.concatenate(terminated),
        truncated=np.concatenate(truncated),
        is_success=np.concatenate(success),
        episode_lengths=np.array(lengths),
        episode_kinds=np.array(kinds),
        episode_failures=np.array(failures),
        metadata={**ours, "minari_dataset_id": name},
    )
