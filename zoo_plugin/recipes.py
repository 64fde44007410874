"""
Read an entry of our hyperparameter files the way rl-zoo3 reads it, for code that builds a model without the zoo.

The yml files (``hyperparams/qtopt.yml``, ``hyperparams/qtopt_paper.yml``) are the one home of every shipped
recipe: the quick start (:mod:`sb3_qtopt.quickstart`) and the benchmark's configurations (``benchmarks/configs.py``)
take their settings from here instead of keeping copies.
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path
from typing import Any

import yaml

from zoo_plugin import hyperparams_file
from zoo_plugin.registration import eval_namespace

# Keys that rl-zoo3 takes out of an entry before the rest goes to the algorithm's constructor.
ZOO_KEYS = frozenset(
    {
        "n_timesteps",
        "n_envs",
        "policy",
        "env_wrapper",
        "vec_env_wrapper",
        "callback",
        "normalize",
        "frame_stack",
        "env_kwargs",
        "monitor_kwargs",
    }
)
# Constructor arguments whose strings rl-zoo3 evaluates (``ExperimentManager._preprocess_hyperparams``).
EVALUATED_KEYS = ("policy_kwargs", "replay_buffer_class", "replay_buffer_kwargs")


def read_entry(env_id: str, file: str | os.PathLike = "qtopt.yml") -> dict[str, Any]:
    """
    One entry of a hyperparameter file, anchors and merges resolved, as rl-zoo3 reads it (``yaml.safe_load``).

    :param env_id: Environment id, the entry's key.
    :param file: A shipped file's name (``"qtopt.yml"``, ``"qtopt_paper.yml"``, see
        :func:`zoo_plugin.hyperparams_file`) or the path of any yml file.
    :return: The entry (a new dict).
    """
    path = Path(file)
    if not path.is_file():
        shipped = hyperparams_file(os.fspath(file))
        if shipped is None:
            raise FileNotFoundError(f"file={file!r}: neither a yml file nor one of sb3-qtopt's hyperparameter files")
        path = shipped
    with open(path) as stream:
        entries = yaml.safe_load(stream)
    if env_id not in entries:
        raise KeyError(f"env_id={env_id!r} has no entry in {path} (entries: {', '.join(entries)})")
    return dict(entries[env_id])


def constructor_kwargs(entry: dict[str, Any]) -> dict[str, Any]:
    """
    The keyword arguments rl-zoo3 gives the algorithm's constructor for an entry: the zoo's own keys removed,
    ``policy_kwargs`` / ``replay_buffer_class`` / ``replay_buffer_kwargs`` strings evaluated with the names our
    yml files may use (:func:`zoo_plugin.registration.eval_namespace`).

    :param entry: An entry of :func:`read_entry`.
    :return: Keyword arguments of :class:`sb3_qtopt.QTOpt` (without ``policy`` and ``env``).
    """
    namespace = eval_namespace()
    kwargs = {key: value for key, value in entry.items() if key not in ZOO_KEYS}
    for key in EVALUATED_KEYS:
        if isinstance(kwargs.get(key), str):
            kwargs[key] = eval(kwargs[key], namespace)
    return kwargs


def named_specs(value: Any) -> list[tuple[str, dict[str, Any]]]:
    """
    An ``env_wrapper`` or ``callback`` value as ``(dotted name, keyword arguments)`` pairs, in order.

    :param value: ``None``, a dotted name, a one-key ``{name: kwargs}`` dict, or a list of those.
    :return: The pairs (empty for ``None`` or ``[]``).
    """
    items = [] if value is None else value if isinstance(value, list) else [value]
    specs = []
    for item in items:
        if isinstance(item, str):
            specs.append((item, {}))
        elif isinstance(item, dict) and len(item) == 1:
            name, kwargs = next(iter(item.items()))
            specs.append((name, dict(kwargs or {})))
        else:
            raise ValueError(f"{item!r}: expected a dotted name or a one-key {{name: kwargs}} mapping")
    return specs


def import_name(dotted: str) -> Any:
    """
    :param dotted: ``package.module.Name`` (e.g. ``sb3_qtopt.SeededResetWrapper``).
    :return: The object it names.
    """
    module_name, _, name = dotted.rpartition(".")
    if not module_name:
        raise ValueError(f"{dotted!r} is not a dotted import path (module.Name)")
    return getattr(importlib.import_module(module_name), name)
