"""QTOpt's argument checks, one home for the constructor and ``QTOpt.load(**kwargs)``: errors name the argument."""

from typing import Any

from torch.nn import functional as F

from sb3_qtopt.common.checks import check_float, check_int, check_learning_rate, check_train_freq

LOSSES = {"huber": F.smooth_l1_loss, "mse": F.mse_loss}


def _check_gradient_steps(gradient_steps: Any) -> None:
    check_int("gradient_steps", gradient_steps)
    if gradient_steps < -1:
        raise ValueError(
            f"gradient_steps must be >= 0, or -1 for as many gradient steps as env steps collected, got {gradient_steps}"
        )


def _check_target_bounds(target_bounds: Any) -> None:
    if target_bounds is not None and not (
        len(target_bounds) == 2
        and check_float("target_bounds[0]", target_bounds[0]) < check_float("target_bounds[1]", target_bounds[1])
    ):
        raise ValueError(f"target_bounds must be (low, high) with low < high, got {target_bounds}")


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
