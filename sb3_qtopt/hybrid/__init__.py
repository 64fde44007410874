"""Hybrid (continuous + discrete) action spaces for QT-Opt."""

from sb3_qtopt.hybrid.spaces import DiscreteBlock, HybridActionLayout, hybrid_layout_or_none, is_hybrid_space
from sb3_qtopt.hybrid.wrappers import (
    HYBRID_ENV_IDS,
    DiscreteGripperWrapper,
    HybridActionExpert,
    continuous_env_id,
    register_hybrid_envs,
    to_hybrid,
)

# The hybrid env ids (e.g. "PandaPickAndPlaceHybrid-v3") are known to gym.make once this package is imported;
# registering imports no simulator (see sb3_qtopt.hybrid.wrappers)
register_hybrid_envs()

__all__ = [
    "HYBRID_ENV_IDS",
    "DiscreteBlock",
    "DiscreteGripperWrapper",
    "HybridActionExpert",
    "HybridActionLayout",
    "continuous_env_id",
    "hybrid_layout_or_none",
    "is_hybrid_space",
    "register_hybrid_envs",
    "to_hybrid",
]
