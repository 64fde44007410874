"""
Optuna search space of QT-Opt for ``rl_zoo3.train --algo qtopt -optimize``.

``sample_qtopt_params`` is registered in ``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER`` and
``convert_qtopt_params`` in ``HYPERPARAMS_CONVERTER`` (used by ``--trial-id``): the sampler draws raw
trial parameters and converts them with the converter, so that a stored trial reloads to exactly the
hyperparameters it was run with.

Buffer-specific parameters are only drawn when the configured ``replay_buffer_class`` accepts them
(its constructor signature is inspected), and those of an optional mechanism only when the
configuration enables it: HGG's ``c``/``L`` need ``hgg=True``, EBP's share, clip and temperature need
energy-based sampling (``energy_sampling_prob > 0``): a search never switches a mechanism on or off.
"""

from __future__ import annotations

import inspect
from typing import TYPE_CHECKING, Any

from stable_baselines3 import HerReplayBuffer

if TYPE_CHECKING:
    import optuna

# Net sizes by name (critic MLP hidden layers): names are what the study stores.
NET_ARCHS: dict[str, list[int]] = {
    "small": [64, 64],
    "medium": [256, 256],
    "big": [400, 300],
    "large": [256, 256, 256],
}

HER_PARAMS = ("n_sampled_goal", "goal_selection_strategy")
HGG_PARAMS = ("hgg_c", "hgg_L")
EBP_PARAMS = ("energy_sampling_prob", "clip_energy", "energy_temperature")
DYNAMIC_BUFFER_PARAMS = ("offline_sample_ratio",)
#: Trial parameters that are replay buffer keyword arguments.
BUFFER_PARAMS = HER_PARAMS + HGG_PARAMS + EBP_PARAMS + DYNAMIC_BUFFER_PARAMS


def buffer_init_parameters(buffer_class: type | None) -> dict[str, inspect.Parameter]:
    """
    Keyword arguments accepted by a replay buffer class, following ``**kwargs`` up the MRO.

    :param buffer_class: Replay buffer class (``None``: none configured).
    :return: Name -> parameter (with its default).
    """
    parameters: dict[str, inspect.Parameter] = {}
    if not isinstance(buffer_class, type):
        return parameters
    for klass in buffer_class.__mro__:
        init = vars(klass).get("__init__")
        if init is None:
            continue
        try:
            signature = inspect.signature(init)
        except (TypeError, ValueError):
            break
        for parameter in signature.parameters.values():
            if parameter.kind in (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY):
                parameters.setdefault(parameter.name, parameter)
        # A constructor without ``**kwargs`` does not forward unknown names to its parents.
        if not any(parameter.kind is inspect.Parameter.VAR_KEYWORD for parameter in signature.parameters.values()):
            break
    return parameters


def _configured(parameters: dict[str, inspect.Parameter], buffer_kwargs: dict[str, Any], name: str) -> Any:
    """Value a buffer will use for ``name``: the configured one, else the constructor's default (``None`` if unknown)."""
    if name in buffer_kwargs:
        return buffer_kwargs[name]
    parameter = parameters.get(name)
    if parameter is None or parameter.default is inspect.Parameter.empty:
        return None
    return parameter.default


def sampled_buffer_params(buffer_class: type | None, buffer_kwargs: dict[str, Any]) -> list[str]:
    """
    Buffer parameters worth tuning for a configuration.

    :param buffer_class: Configured ``replay_buffer_class``.
    :param buffer_kwargs: Configured ``replay_buffer_kwargs``.
    :return: Names from ``BUFFER_PARAMS``.
    """
    parameters = buffer_init_parameters(buffer_class)
    names: list[str] = []
    if isinstance(buffer_class, type) and issubclass(buffer_class, HerReplayBuffer):
        names += HER_PARAMS
    # HGG's matching constants mean nothing while HGG is off.
    if "hgg" not in parameters or _configured(parameters, buffer_kwargs, "hgg"):
        names += [name for name in HGG_PARAMS if name in parameters]
    # Same for EBP: a zero probability of energy-based sampling disables it.
    energy_prob = _configured(parameters, buffer_kwargs, "energy_sampling_prob")
    if "energy_sampling_prob" not in parameters or (energy_prob is not None and energy_prob > 0):
        names += [name for name in EBP_PARAMS if name in parameters]
    names += [name for name in DYNAMIC_BUFFER_PARAMS if name in parameters]
    return names


def _suggest_buffer_param(trial: optuna.Trial, name: str) -> Any:
    if name == "n_sampled_goal":
        return trial.suggest_int("n_sampled_goal", 1, 8)
    if name == "goal_selection_strategy":
        return trial.suggest_categorical("goal_selection_strategy", ["final", "episode", "future"])
    if name == "hgg_c":
        return trial.suggest_float("hgg_c", 0.5, 10.0, log=True)
    if name == "hgg_L":
        return trial.suggest_float("hgg_L", 0.5, 20.0, log=True)
    if name == "energy_sampling_prob":
        return trial.suggest_float("energy_sampling_prob", 0.05, 1.0)
    if name == "clip_energy":
        return trial.suggest_float("clip_energy", 0.05, 5.0, log=True)
    if name == "energy_temperature":
        return trial.suggest_float("energy_temperature", 0.1, 10.0, log=True)
    if name == "offline_sample_ratio":
        return trial.suggest_float("offline_sample_ratio", 0.0, 0.5)
    raise KeyError(f"no search space for buffer parameter {name!r}")


def cem_elites_from_fraction(cem_samples: int, elite_fraction: float) -> int:
    """
    :param cem_samples: CEM samples per iteration.
    :param elite_fraction: Share of the samples kept as elites.
    :return: Number of elites, in ``[1, cem_samples]`` as ``QTOpt`` requires.
    """
    return min(cem_samples, max(1, round(elite_fraction * cem_samples)))


def convert_qtopt_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """
    Turn raw trial parameters into ``QTOpt`` hyperparameters.

    :param sampled_params: ``trial.params`` of a trial drawn by ``sample_qtopt_params``.
    :return: Hyperparameters; buffer parameters are grouped in ``replay_buffer_kwargs`` and the net size in
        ``policy_kwargs`` (both partial: merged into the configured values by the caller).
    """
    params = dict(sampled_params)
    hyperparams: dict[str, Any] = {}
    if "one_minus_gamma" in params:
        hyperparams["gamma"] = 1.0 - params.pop("one_minus_gamma")
    if "batch_size_pow" in params:
        hyperparams["batch_size"] = 2 ** params.pop("batch_size_pow")
    # The elite count is searched as a fraction so that every (samples, fraction) pair is valid.
    if "cem_elite_fraction" in params:
        fraction = params.pop("cem_elite_fraction")
        hyperparams["cem_elites"] = cem_elites_from_fraction(params.get("cem_samples", 64), fraction)
    if "net_arch" in params:
        hyperparams["policy_kwargs"] = {"net_arch": list(NET_ARCHS[params.pop("net_arch")])}
    buffer_kwargs = {name: params.pop(name) for name in BUFFER_PARAMS if name in params}
    if buffer_kwargs:
        hyperparams["replay_buffer_kwargs"] = buffer_kwargs
    # learning_rate, tau, cem_samples, cem_iterations, exploration_epsilon: QTOpt kwargs as they are.
    hyperparams.update(params)
    return hyperparams


def sample_qtopt_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict[str, Any]) -> dict[str, Any]:
    """
    Sampler for QT-Opt hyperparameters (rl-zoo3 sampler signature).

    :param trial: Optuna trial.
    :param n_actions: Action dimension (unused: CEM needs no action noise).
    :param n_envs: Number of training envs (unused).
    :param additional_args: From rl-zoo3 (``her_kwargs``: configured buffer kwargs) and from our wrapper
        (``replay_buffer_class``, ``base_hyperparams``: the configuration being optimised).
    :return: Hyperparameters that update the configured ones.
    """
    one_minus_gamma = trial.suggest_float("one_minus_gamma", 0.005, 0.2, log=True)
    batch_size_pow = trial.suggest_int("batch_size_pow", 5, 10)
    cem_samples = trial.suggest_categorical("cem_samples", [16, 32, 64, 128])
    cem_elite_fraction = trial.suggest_float("cem_elite_fraction", 0.05, 0.3)
    params: dict[str, Any] = {
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 3e-3, log=True),
        "batch_size_pow": batch_size_pow,
        "one_minus_gamma": one_minus_gamma,
        "tau": trial.suggest_float("tau", 1e-3, 0.1, log=True),
        "cem_samples": cem_samples,
        "cem_elite_fraction": cem_elite_fraction,
        "cem_iterations": trial.suggest_int("cem_iterations", 1, 4),
        "exploration_epsilon": trial.suggest_float("exploration_epsilon", 0.0, 0.5),
        "net_arch": trial.suggest_categorical("net_arch", list(NET_ARCHS)),
    }
    buffer_kwargs = dict(additional_args.get("her_kwargs") or {})
    for name in sampled_buffer_params(additional_args.get("replay_buffer_class"), buffer_kwargs):
        params[name] = _suggest_buffer_param(trial, name)

    # Display the derived values next to the raw ones.
    trial.set_user_attr("gamma", 1.0 - one_minus_gamma)
    trial.set_user_attr("batch_size", 2**batch_size_pow)
    trial.set_user_attr("cem_elites", cem_elites_from_fraction(cem_samples, cem_elite_fraction))

    hyperparams = convert_qtopt_params(params)
    # Keep what the configuration sets besides the tuned keys (hgg=True, activation_fn, ...).
    base = additional_args.get("base_hyperparams") or {}
    base_policy_kwargs = base.get("policy_kwargs")
    if isinstance(base_policy_kwargs, dict):
        hyperparams["policy_kwargs"] = {**base_policy_kwargs, **hyperparams["policy_kwargs"]}
    if "replay_buffer_kwargs" in hyperparams:
        hyperparams["replay_buffer_kwargs"] = {**buffer_kwargs, **hyperparams["replay_buffer_kwargs"]}
    return hyperparams


__all__ = ["BUFFER_PARAMS", "NET_ARCHS", "convert_qtopt_params", "sample_qtopt_params", "sampled_buffer_params"]
