"""Distributed QT-Opt on Ray: asynchronous collectors and Bellman updaters around one learner (docs/guide/distributed.md).

Ray is the ``distributed`` extra (``pip install "sb3-qtopt[distributed]"``): this package imports without it, and
:func:`learn` and :class:`DistributedRun` then raise an ImportError that says so.
"""

from typing import Any

from sb3_qtopt.common.extras import is_missing, missing_extra
from sb3_qtopt.distributed.options import DistributedOptions

try:
    from sb3_qtopt.distributed.run import DistributedRun, learn
except ImportError as error:
    if not is_missing(error, "ray"):
        raise
    _no_ray = error

    def learn(*args: Any, **kwargs: Any) -> Any:  # type: ignore[misc]
        """``sb3_qtopt.distributed.learn`` needs Ray: ``pip install "sb3-qtopt[distributed]"``."""
        raise missing_extra("ray", "distributed", "sb3_qtopt.distributed.learn") from _no_ray

    class DistributedRun:  # type: ignore[no-redef]
        """``sb3_qtopt.distributed.DistributedRun`` needs Ray: ``pip install "sb3-qtopt[distributed]"``."""

        def __init__(self, *args: Any, **kwargs: Any) -> None:
            raise missing_extra("ray", "distributed", "sb3_qtopt.distributed.DistributedRun") from _no_ray


__all__ = ["DistributedOptions", "DistributedRun", "learn"]
