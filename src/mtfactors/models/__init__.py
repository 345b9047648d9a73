"""Transition models: ST-factors, MT-factors, model selection and I/O."""

from .base import FactoredGaussianModel
from .io import load_model
from .mt_factors import MTFactors, most_frequent_assignment, type_recovery
from .selection import PAPER_GRID, select_model
from .st_factors import STFactors

__all__ = [
    "FactoredGaussianModel", "MTFactors", "PAPER_GRID", "STFactors", "load_model", "most_frequent_assignment",
    "select_model", "type_recovery",
]
