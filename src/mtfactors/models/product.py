"""Mixed factors: a product of factor families over a factor's numbers (real numbers Gaussian, categorical ones
categorical), sharing one type per object.

For a factor with real and categorical numbers::

    P(x'_f | x_h, a, m) = N(x'_real | x_real + W_m^T phi, Sigma_m) * prod_e Cat(x'_e | theta_{m, e}(ctx))

The parts are independent given the model, so everything that is a sum of
log-likelihoods adds over the parts (the E-step tables, Hartigan's
objective, held-out scores), and each part has its own M-step given the
types: one type per object explains both its continuous and its discrete
behaviour. Statistics and parameters are tuples of the parts'; every
operation applies to each part.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..data import Transitions
from .rows import RowBlock


def _total(values: Sequence[Any]) -> Any:
    """The sum of the parts' arrays (no starting 0)."""
    out = values[0]
    for value in values[1:]:
        out = out + value
    return out


class ProductRows(tuple):
    """The parts' rows of a block (``rows[index]`` selects rows of every part)."""

    def __getitem__(self, index: Any) -> Any:
        return ProductRows(part[index] for part in tuple.__iter__(self))

    def part(self, i: int) -> Any:
        return tuple.__getitem__(self, i)


class ProductStatistics:
    """The parts' statistics, with the operations of every family's statistics applied part by part."""

    def __init__(self, parts: Sequence[Any]) -> None:
        self.parts = tuple(parts)

    @property
    def count(self) -> np.ndarray:
        return self.parts[0].count

    def __getitem__(self, index: Any) -> ProductStatistics:
        return ProductStatistics([part[index] for part in self.parts])

    def __add__(self, other: ProductStatistics) -> ProductStatistics:
        return ProductStatistics([a + b for a, b in zip(self.parts, other.parts, strict=True)])

    def __sub__(self, other: ProductStatistics) -> ProductStatistics:
        return ProductStatistics([a - b for a, b in zip(self.parts, other.parts, strict=True)])

    def combine(self, weights: Any) -> ProductStatistics:
        return ProductStatistics([part.combine(weights) for part in self.parts])

    def scatter(self, index: np.ndarray, size: int) -> ProductStatistics:
        return ProductStatistics([part.scatter(index, size) for part in self.parts])

    def moved(self, old: int, new: int, own: ProductStatistics) -> ProductStatistics:
        return ProductStatistics([a.moved(old, new, b) for a, b in zip(self.parts, own.parts, strict=True)])

    @staticmethod
    def concatenate(parts: Sequence[ProductStatistics]) -> ProductStatistics:
        return ProductStatistics([type(group[0]).concatenate(group) for group in zip(*(p.parts for p in parts),
                                                                                       strict=True)])


class ProductParameters:
    """The parts' parameters of the same models."""

    def __init__(self, parts: Sequence[Any]) -> None:
        self.parts = tuple(parts)

    def __getitem__(self, index: Any) -> ProductParameters:
        return ProductParameters([part[index] for part in self.parts])

    @property
    def n_models(self) -> int:
        return self.parts[0].n_models

    def problems(self) -> list[str]:
        return [problem for part in self.parts for problem in part.problems()]

    @staticmethod
    def concatenate(parts: Sequence[ProductParameters]) -> ProductParameters:
        return ProductParameters([type(group[0]).concatenate(group) for group in zip(*(p.parts for p in parts),
                                                                                       strict=True)])


class ProductFamily:
    """A product of factor families over disjoint numbers of a factor.

    Parameters
    ----------
    parts : sequence of families
        For example a :class:`~mtfactors.models.gaussian_family.GaussianFamily` over the real numbers
        (``entries=``) and a :class:`~mtfactors.models.categorical.CategoricalFamily` over the categorical ones.
    """

    name = "product"

    def __init__(self, parts: Sequence[Any]) -> None:
        self.parts = tuple(parts)
        self.needs_rows_alone = any(part.needs_rows_alone for part in self.parts)
        self.samples_empty_rows = all(part.samples_empty_rows for part in self.parts)
        self.needs_length_statistics = any(part.needs_length_statistics for part in self.parts)
        self.uses_prefix = any(part.uses_prefix for part in self.parts)
        self.uncertainty_needs: dict[str, str] = {}
        for part in self.parts:
            self.uncertainty_needs.update(part.uncertainty_needs)
        self.contexts = next((part.contexts for part in self.parts if hasattr(part, "contexts")), None)

    @property
    def categorical_part(self) -> Any:
        """The part that models the categorical numbers (None without one)."""
        return next((part for part in self.parts if getattr(part, "categorical_part", None) is part), None)

    def _each(self, method: str, *args: Any, **kwargs: Any) -> list[Any]:
        return [getattr(part, method)(*args, **kwargs) for part in self.parts]

    # ------------------------------------------------------------------- rows
    def row_data(self, block: RowBlock) -> ProductRows:
        return ProductRows(self._each("row_data", block))

    def block_statistics(self, block: RowBlock, group: np.ndarray, n_groups: int) -> ProductStatistics:
        return ProductStatistics([part.block_statistics(_PartBlock(block, i), group, n_groups)
                                  for i, part in enumerate(self.parts)])

    def set_statistics(self, block: RowBlock, group: np.ndarray, n_groups: int) -> ProductStatistics:
        return ProductStatistics([part.set_statistics(_PartBlock(block, i), group, n_groups)
                                  for i, part in enumerate(self.parts)])

    def statistics(self, data: ProductRows, group: np.ndarray, n_groups: int,
                   weight: np.ndarray | None = None) -> ProductStatistics:
        return ProductStatistics([part.statistics(data.part(i), group, n_groups, weight)
                                  for i, part in enumerate(self.parts)])

    def prefers_rows(self, n_groups: int, n_rows: int, length: int) -> bool:
        return any(self._each("prefers_rows", n_groups, n_rows, length))

    def prefix_data(self, data: ProductRows, length: int, prefix_length: int) -> ProductRows:
        return ProductRows(part.prefix_data(data.part(i), length, prefix_length) for i, part in enumerate(self.parts))

    def prefix_statistics(self, stats: ProductStatistics, length: int, prefix_length: int) -> ProductStatistics:
        return ProductStatistics([part.prefix_statistics(s, length, prefix_length)
                                  for part, s in zip(self.parts, stats.parts, strict=True)])

    # -------------------------------------------------------------------- fit
    def fit_pooled(self, alone: ProductStatistics | None, by_length: Mapping[int, ProductStatistics]
                   ) -> ProductParameters:
        return ProductParameters([part.fit_pooled(None if alone is None else alone.parts[i],
                                                  {length: s.parts[i] for length, s in by_length.items()})
                                  for i, part in enumerate(self.parts)])

    def fit(self, stats: ProductStatistics, length: int, prefix: ProductParameters | None = None
            ) -> ProductParameters:
        return ProductParameters([part.fit(stats.parts[i], length, None if prefix is None else prefix.parts[i])
                                  for i, part in enumerate(self.parts)])

    def empty(self, n_models: int, length: int) -> ProductParameters:
        return ProductParameters(self._each("empty", n_models, length))

    def with_fitted(self, empty: ProductParameters, fitted: np.ndarray, fit: ProductParameters) -> ProductParameters:
        return ProductParameters([part.with_fitted(e, fitted, f)
                                  for part, e, f in zip(self.parts, empty.parts, fit.parts, strict=True)])

    @staticmethod
    def concatenate(parts: list[ProductParameters]) -> ProductParameters:
        return ProductParameters.concatenate(parts)

    # ---------------------------------------------------------------- scoring
    def table(self, stats: ProductStatistics, params: ProductParameters) -> np.ndarray:
        return _total([part.table(s, p) for part, s, p in zip(self.parts, stats.parts, params.parts, strict=True)])

    def row_table(self, data: ProductRows, params: ProductParameters) -> np.ndarray:
        return _total([part.row_table(data.part(i), params.parts[i]) for i, part in enumerate(self.parts)])

    def paired(self, stats: ProductStatistics, params: ProductParameters) -> np.ndarray:
        return _total([part.paired(s, p) for part, s, p in zip(self.parts, stats.parts, params.parts, strict=True)])

    def row_log_density(self, data: ProductRows, params: ProductParameters, model: np.ndarray) -> np.ndarray:
        return _total([part.row_log_density(data.part(i), params.parts[i], model)
                       for i, part in enumerate(self.parts)])

    def parameter_change(self, old: ProductParameters, new: ProductParameters) -> float:
        return max(part.parameter_change(a, b) for part, a, b in zip(self.parts, old.parts, new.parts, strict=True))

    # --------------------------------------------------------------- sampling
    def sample(self, states: np.ndarray, actions: np.ndarray, dependency: np.ndarray, lengths: np.ndarray,
               model: np.ndarray, noise: np.ndarray, parameters: Mapping[int, ProductParameters]) -> np.ndarray:
        """Every part draws its own numbers from its noise columns."""
        out = states.copy()
        for i, part in enumerate(self.parts):
            drawn = part.sample(states, actions, dependency, lengths, model, noise,
                                {length: p.parts[i] for length, p in parameters.items()})
            out[..., part.entries] = drawn[..., part.entries]
        return out

    def sample_alone(self, x: np.ndarray, actions: np.ndarray, params: ProductParameters, model: np.ndarray,
                     noise: np.ndarray) -> np.ndarray:
        out = x[:, 0].copy()
        for part, p in zip(self.parts, params.parts, strict=True):
            out[:, part.entries] = part.sample_alone(x, actions, p, model, noise)[:, part.entries]
        return out

    def mean_change(self, block: RowBlock, params: ProductParameters, model: np.ndarray) -> np.ndarray:
        return _total([part.mean_change(_PartBlock(block, i), params.parts[i], model)
                       for i, part in enumerate(self.parts)])

    # ------------------------------------------------------------ uncertainty
    def uncertainty_statistics(self, stats: ProductStatistics) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {}
        for part, s in zip(self.parts, stats.parts, strict=True):
            out.update(part.uncertainty_statistics(s))
        return out

    def empty_uncertainty_statistics(self, length: int) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {}
        for part in self.parts:
            out.update(part.empty_uncertainty_statistics(length))
        return out

    def row_uncertainty(self, kind: str, block: RowBlock, params: ProductParameters | None, model: np.ndarray,
                        inputs: dict[str, Any]) -> np.ndarray:
        """``"count"``: the mean of the parts' (in (0, 1]); ``"variance"``: their sum."""
        values = []
        for i, part in enumerate(self.parts):
            view = _PartBlock(block, i)
            values.append(part.row_uncertainty(kind, view, None if params is None else params.parts[i], model,
                                               inputs))
        total = _total(values)
        return total / len(values) if kind == "count" else total

    # ------------------------------------------------------------ data checks
    def check_data(self, transitions: Transitions, name: str = "transitions") -> None:
        self._each("check_data", transitions, name)

    def check_states(self, states: np.ndarray, name: str = "states") -> None:
        self._each("check_states", states, name)

    def model_bytes(self, length: int) -> int:
        return sum(self._each("model_bytes", length))

    def problems(self, params: ProductParameters) -> list[str]:
        return params.problems()

    # ------------------------------------------------------------------ files
    def to_arrays(self, parameters: Mapping[int, ProductParameters]) -> dict[str, np.ndarray]:
        arrays: dict[str, np.ndarray] = {}
        for i, part in enumerate(self.parts):
            arrays.update(part.to_arrays({length: p.parts[i] for length, p in parameters.items()}))
        return arrays

    def from_arrays(self, arrays: Mapping[str, np.ndarray], lengths: list[int]) -> dict[int, ProductParameters]:
        loaded = [part.from_arrays(arrays, lengths) for part in self.parts]
        out = {}
        for length in lengths:
            params = ProductParameters([part[length] for part in loaded])
            if len({p.n_models for p in params.parts}) != 1:
                raise ValueError(f"the parts of the models of tuple length {length} hold different numbers of "
                                 f"models: {[p.n_models for p in params.parts]}")
            out[length] = params
        return out


class _PartBlock:
    """A block seen by one part of a product: its rows' data are that part's."""

    def __init__(self, block: RowBlock, index: int) -> None:
        self._block, self._index = block, index

    def __getattr__(self, name: str) -> Any:
        return getattr(self._block, name)

    @property
    def data(self) -> Any:
        return self._block.data.part(self._index)
