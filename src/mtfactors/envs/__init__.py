"""Environments: the lake crossing task (batched simulator and Gymnasium env)."""

from .lake import LakeCrossing, LakeParams

__all__ = ["LakeCrossing", "LakeParams"]
