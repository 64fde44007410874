"""Hybrid (continuous + discrete) action spaces for QT-Opt."""

from sb3_qtopt.hybrid.spaces import DiscreteBlock, HybridActionLayout, hybrid_layout_or_none, is_hybrid_space

__all__ = [
    "DiscreteBlock",
    "HybridActionLayout",
    "hybrid_layout_or_none",
    "is_hybrid_space",
]
