"""Transition models: ST-factors, MT-factors, model selection and I/O, for the Gaussian and the categorical
factor families."""

from .base import FactoredGaussianModel, FactoredModel
from .categorical import CategoricalFamily, ContextMap
from .gaussian_family import GaussianFamily
from .io import load_model
from .mt_factors import MTFactors, most_frequent_assignment, type_recovery
from .selection import CATEGORICAL_GRID, PAPER_GRID, default_grid, select_model
from .st_factors import STFactors

__all__ = [
    "CATEGORICAL_GRID", "CategoricalFamily", "ContextMap", "FactoredGaussianModel", "FactoredModel", "GaussianFamily",
    "MTFactors", "PAPER_GRID", "STFactors", "default_grid", "load_model", "most_frequent_assignment", "select_model",
    "type_recovery",
]
