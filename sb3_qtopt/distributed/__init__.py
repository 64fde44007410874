"""Distributed QT-Opt on Ray: asynchronous collectors and Bellman updaters around one learner (docs/guide/distributed.md)."""

from sb3_qtopt.distributed.options import DistributedOptions
from sb3_qtopt.distributed.run import DistributedRun, learn

__all__ = ["DistributedOptions", "DistributedRun", "learn"]
