"""Target-network updates."""

import torch as th


def foreach_polyak_update(params: list[th.Tensor], target_params: list[th.Tensor], tau: float) -> None:
    """
    Polyak update ``target = (1 - tau) * target + tau * param`` of every pair, in place.

    The same operations as SB3's ``polyak_update`` (the same weights bit for bit) in two multi-tensor calls instead
    of two calls per tensor.

    :param params: Parameters (or buffers) to copy from.
    :param target_params: Parameters to update, in the same order.
    :param tau: The soft update coefficient, in ``[0, 1]``.
    """
    if len(params) != len(target_params):
        raise ValueError(f"foreach_polyak_update: {len(params)} params against {len(target_params)} target params")
    if not params:
        return
    with th.no_grad():
        targets = [target.data for target in target_params]
        th._foreach_mul_(targets, 1 - tau)
        th._foreach_add_(targets, [param.data for param in params], alpha=tau)
