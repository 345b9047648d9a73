"""The paper's Gaussian factor family (eq. 2, App. B) behind the factor-family seam.

``x'_f = x_f + W_m^T phi(x_h, a) + noise``, ``noise ~ N(0, Sigma_m)``, with
the quadratic features of :class:`~mtfactors.features.FeatureMap` and the
ridge MAP of :func:`~mtfactors.gaussian.fit_ridge`. The maths lives in
:mod:`mtfactors.gaussian`; this class only gives it the interface of
:class:`~mtfactors.models.family.FactorFamily`. The pooled fallback is fitted
on the rows of factors alone, and its covariance is the centre ``Sigma_0`` of
every other model's covariance prior.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from .._validation import check_memory
from ..data import Transitions
from ..features import FeatureMap
from ..gaussian import (
    GaussianParameters,
    SetGrams,
    SetStatistics,
    Statistics,
    fit_ridge,
    grouped_matmul,
    grouped_statistics,
    log_density_assigned,
    log_density_rows,
    log_likelihood_from_statistics,
    log_likelihood_paired,
    predictive_variance,
    sample_assigned,
    sample_factors,
    variance_factors,
)
from .files import stored_array
from .rows import RowBlock, reuse

#: Largest bound on a sum of squared features or changes that a fit accepts: the statistics, their products in
#: the ridge fit and the log-densities then stay far from float64's 1.8e308.
OVERFLOW_BOUND = 1e250


@dataclasses.dataclass
class GaussianRows:
    """Rows of the Gaussian family: features ``phi`` (R, B) and changes ``dx = x'_f - x_f`` (R, D) or None."""

    phi: np.ndarray
    dx: np.ndarray | None

    def __getitem__(self, index: Any) -> GaussianRows:
        return GaussianRows(self.phi[index], None if self.dx is None else self.dx[index])

    @property
    def targets(self) -> np.ndarray:
        """``dx``, which rows of training or scoring data have."""
        if self.dx is None:
            raise ValueError("these rows have no next states to fit or score")
        return self.dx


class GaussianFamily:
    """The Gaussian factor family of one fit.

    Parameters
    ----------
    features : FeatureMap
    ridge : float
        ``lambda`` of the prior ``-lambda ||W - W_0||^2``.
    covariance_floor : float
    prior_count : float
        ``nu`` of the covariance prior (0: the paper's estimator).
    shrink_to_pooled : bool
        Centre ``W_0`` of every model's ridge prior on the pooled fit of its tuple length (beyond the paper).
    entries : int array, optional
        The numbers of a factor this family models (its real numbers, in a
        factor that also has categorical or known ones): the targets are
        ``x'_f[entries] - x_f[entries]`` and the inputs ``phi`` those numbers
        of the tuple's factors (``features`` is then the map of
        ``len(entries)`` numbers). None (default): every number (then
        sampling runs the numba kernel; with ``entries``, numpy).
    """

    name = "gaussian"
    needs_rows_alone = True
    samples_empty_rows = False
    #: Rows whose features are formed at once by :meth:`block_statistics`.
    chunk_rows = 16384

    def __init__(self, features: FeatureMap, ridge: float, covariance_floor: float, prior_count: float,
                 shrink_to_pooled: bool, entries: np.ndarray | None = None) -> None:
        self.features = features
        self.entries = None if entries is None else np.asarray(entries, dtype=np.int64)
        self.ridge, self.covariance_floor = float(ridge), float(covariance_floor)
        self.prior_count, self.shrink_to_pooled = float(prior_count), bool(shrink_to_pooled)
        self.prior_covariance: np.ndarray | None = None
        self.prior_weights: dict[int, np.ndarray] = {}

    @property
    def needs_length_statistics(self) -> bool:
        """Whether :meth:`fit_pooled` needs the statistics of all rows of every length (``shrink_to_pooled``)."""
        return self.shrink_to_pooled

    @property
    def factor_dim(self) -> int:
        """The number of modelled numbers of a factor (the dimension of ``dx``)."""
        return self.features.factor_dim if self.entries is None else int(self.entries.size)

    def _inputs(self, x: np.ndarray) -> np.ndarray:
        """The numbers of factors ``x`` (..., D) the features are formed from."""
        return x if self.entries is None else x[..., self.entries]

    def _change(self, next_states: np.ndarray, states: np.ndarray) -> np.ndarray:
        """``dx`` of rows: the modelled numbers of ``next_states - states`` (R, D)."""
        if self.entries is None:
            return next_states - states
        return next_states[:, self.entries] - states[:, self.entries]

    # ------------------------------------------------------------------- rows
    def row_data(self, block: RowBlock) -> GaussianRows:
        dx = None if block.next_states is None else self._change(block.next_states, block.x_h[:, 0])
        return GaussianRows(self.features.transform(self._inputs(block.x_h), block.actions), dx)

    def block_statistics(self, block: RowBlock, group: np.ndarray, n_groups: int,
                         rows: np.ndarray | None = None) -> Statistics:
        """Statistics of the rows of each group, forming the features chunk by chunk (never all rows' features
        at once: the rows of factors alone are most of the data). With ``rows``, of those rows of the block only
        (``group`` then gives their groups)."""
        if block.next_states is None:
            raise ValueError("statistics need rows with next states")
        dx = self._change(block.next_states, block.x_h[:, 0])
        if rows is None and "data" in block.__dict__:
            return grouped_statistics(block.data.phi, dx, group, n_groups)
        if rows is None:
            order = None if np.all(group[1:] >= group[:-1]) else np.argsort(group, kind="stable")
            count = block.n_rows
        else:  # the groups of all rows (-1: not used), the chosen rows in order of group
            order, count = rows[np.argsort(group, kind="stable")], rows.size
            full = np.full(block.n_rows, -1, dtype=np.int64)
            full[rows] = group
            group = full
        out = Statistics.zeros((n_groups,), self.features.n_features(block.length), dx.shape[1])
        for start in range(0, count, self.chunk_rows):
            part = slice(start, start + self.chunk_rows) if order is None else order[start:start + self.chunk_rows]
            grouped_statistics(self._features(block, part), dx[part], group[part], n_groups, out=out)
        return out

    def set_statistics(self, block: RowBlock, group: np.ndarray, n_groups: int) -> Statistics | SetStatistics:
        """Statistics of row sets that each get their own model (ST-factors' tuples, every group non-empty): a
        group of fewer rows than features is kept as its rows (:class:`~mtfactors.gaussian.SetStatistics`, fitted
        in the dual form), the others as :meth:`block_statistics`; all groups large: plain statistics."""
        sizes = np.bincount(group, minlength=n_groups)
        few = sizes < self.features.n_features(block.length)
        if not few.any():
            return self.block_statistics(block, group, n_groups)
        if block.next_states is None:
            raise ValueError("statistics need rows with next states")
        dense_sets, few_sets = np.flatnonzero(~few), np.flatnonzero(few)
        in_few = few[group]
        dense_rows, few_rows = np.flatnonzero(~in_few), np.flatnonzero(in_few)
        position = np.cumsum(~few) - 1  # a dense group's position among the dense groups
        dense = self.block_statistics(block, position[group[dense_rows]], dense_sets.size, rows=dense_rows)
        few_rows = few_rows[np.argsort(group[few_rows], kind="stable")]
        dx = self._change(block.next_states[few_rows], block.x_h[few_rows, 0])
        return SetStatistics(dense, dense_sets, self._features(block, few_rows), dx, few_sets, sizes[few_sets],
                             n_groups)

    def _features(self, block: RowBlock, rows: Any) -> np.ndarray:
        """``phi`` of the rows ``rows`` of ``block``: its row data's when formed, else formed for these rows."""
        if "data" in block.__dict__:
            return block.data.phi[rows]
        return self.features.transform(self._inputs(block.x_h[rows]), block.actions[rows])

    def statistics(self, data: GaussianRows, group: np.ndarray, n_groups: int,
                   weight: np.ndarray | None = None) -> Statistics:
        return grouped_statistics(data.phi, data.targets, group, n_groups, weight)

    def prefers_rows(self, n_groups: int, n_rows: int, length: int) -> bool:
        return n_groups * self.features.n_features(length) > n_rows

    def prefix_data(self, data: GaussianRows, length: int, prefix_length: int) -> GaussianRows:
        if prefix_length >= length:
            return data
        return GaussianRows(data.phi[:, self.features.prefix_columns(length, prefix_length)], data.dx)

    def prefix_statistics(self, stats: Statistics, length: int, prefix_length: int) -> Statistics:
        if prefix_length >= length:
            return stats
        return stats.select_features(self.features.prefix_columns(length, prefix_length))

    # -------------------------------------------------------------------- fit
    def fit_pooled(self, alone: Statistics | None, by_length: Mapping[int, Statistics]) -> GaussianParameters:
        """The pooled model of the factors alone (the paper's estimator); its covariance is ``Sigma_0``. With
        ``shrink_to_pooled``, ``W_0`` of each length is the ridge fit (toward 0) of all rows of that length."""
        if alone is None:
            raise ValueError("the Gaussian pooled fallback is fitted on the rows of factors alone")
        pooled = fit_ridge(alone, self.ridge, self.covariance_floor)
        self.prior_covariance = pooled.covariance[0]
        self.prior_weights = {}
        if self.shrink_to_pooled:
            for stats in by_length.values():
                if stats.count[0] > 0:
                    self.prior_weights[stats.xtx.shape[-1]] = fit_ridge(stats, self.ridge).weights[0]
        return pooled

    #: The Gaussian prior is centred on 0 or the pooled fit, never on a prefix model.
    uses_prefix = False

    def fit(self, stats: Statistics, length: int, prefix: GaussianParameters | None = None) -> GaussianParameters:
        """Ridge MAP (App. B) of every model in ``stats``, with the covariance prior (and, with
        ``shrink_to_pooled``, the ridge centred on the pooled model of the tuple length)."""
        prior = self.prior_weights.get(stats.n_features)
        settings = (self.ridge, self.covariance_floor, self.prior_count, self.prior_covariance, prior)
        return stats.fit(*settings) if isinstance(stats, SetStatistics) else fit_ridge(stats, *settings)

    def fit_alone(self, stats: Statistics) -> GaussianParameters:
        """The fit of :meth:`fit` for models of length 1 (the agent alone in the analytic phase)."""
        return self.fit(stats, 1)

    def empty(self, n_models: int, length: int) -> GaussianParameters:
        b, d = self.features.n_features(length), self.factor_dim
        return GaussianParameters.from_weights_and_covariance(
            np.zeros((n_models, b, d)), np.broadcast_to(np.eye(d), (n_models, d, d)).copy())

    def with_fitted(self, empty: GaussianParameters, fitted: np.ndarray, fit: GaussianParameters) -> GaussianParameters:
        """``empty`` models with those at ``fitted`` replaced by ``fit`` (one model per True of ``fitted``)."""
        weights, covariance = empty.weights.copy(), empty.covariance.copy()
        weights[fitted], covariance[fitted] = fit.weights, fit.covariance
        return GaussianParameters.from_weights_and_covariance(weights, covariance)

    @staticmethod
    def concatenate(parts: list[GaussianParameters]) -> GaussianParameters:
        return GaussianParameters.concatenate(parts)

    # ---------------------------------------------------------------- scoring
    def table(self, stats: Statistics, params: GaussianParameters) -> np.ndarray:
        return log_likelihood_from_statistics(stats, params)

    def row_table(self, data: GaussianRows, params: GaussianParameters) -> np.ndarray:
        return log_density_rows(data.phi, data.targets, params)

    def paired(self, stats: Statistics, params: GaussianParameters) -> np.ndarray:
        return log_likelihood_paired(stats, params)

    def row_log_density(self, data: GaussianRows, params: GaussianParameters, model: np.ndarray) -> np.ndarray:
        return log_density_assigned(data.phi, data.targets, params, model)

    def parameter_change(self, old: GaussianParameters, new: GaussianParameters) -> float:
        """Largest change of ``W``, relative to the largest ``|W|`` before."""
        return float(np.abs(new.weights - old.weights).max() / max(np.abs(old.weights).max(), 1e-12))

    # --------------------------------------------------------------- sampling
    def sample(self, states: np.ndarray, actions: np.ndarray, dependency: np.ndarray, lengths: np.ndarray,
               model: np.ndarray, noise: np.ndarray, parameters: Mapping[int, GaussianParameters]) -> np.ndarray:
        """Next states (N, F, D) of every row (lengths >= 1) from standard-normal ``noise`` (the numba kernel; numpy
        for a subset of the numbers)."""
        if self.entries is not None or not self.features.plain:  # numpy: the kernel forms the paper's z only
            out = states.copy()
            entries = np.arange(states.shape[-1]) if self.entries is None else self.entries
            for length in np.unique(lengths).tolist():
                if length == 0:
                    continue
                sample, factor = np.nonzero(lengths == length)
                keys = dependency[sample, factor, :length]
                phi = self.features.transform(self._inputs(states[sample[:, None], keys]), actions[sample])
                change = _draw_per_row(phi, parameters[length], model[sample, factor],
                                       noise[sample, factor][:, entries])
                out[sample[:, None], factor[:, None], entries[None, :]] += change
            return out
        extras = self.features.extras(states, actions[:, None]) if self.features.n_extra else None
        return sample_factors(states, actions, dependency, lengths, model, noise, self.features.state_scale,
                              self.features.scaled_actions, parameters, extras)

    def sample_alone(self, x: np.ndarray, actions: np.ndarray, params: GaussianParameters, model: np.ndarray,
                     noise: np.ndarray) -> np.ndarray:
        """Next states (n, D) of factors alone, x (n, 1, D), under ``model`` (n,) of length 1."""
        phi = self.features.transform(self._inputs(x), actions)
        if self.entries is None:
            return x[:, 0] + sample_assigned(phi, params, model, noise)
        out = x[:, 0].copy()
        out[:, self.entries] += _draw_per_row(phi, params, model, noise[:, self.entries])
        return out

    def mean_change(self, block: RowBlock, params: GaussianParameters, model: np.ndarray) -> np.ndarray:
        """The mean change ``W_m^T phi`` (R, D) of each row of ``block`` under ``model`` (R,) (0 for the numbers
        not modelled)."""
        change = grouped_matmul(block.data.phi, model, params.weights)
        if self.entries is None:
            return change
        out = np.zeros(block.x_h[:, 0].shape)
        out[:, self.entries] = change
        return out

    # ------------------------------------------------------------ uncertainty
    #: The model attribute each form of the uncertainty needs (set by a fit, not by loading a file).
    uncertainty_needs = {"count": "row_counts_", "variance": "gram_"}

    def row_uncertainty(self, kind: str, block: RowBlock, params: GaussianParameters | None, model: np.ndarray,
                        inputs: dict[str, Any]) -> np.ndarray:
        """The uncertainty of each row under its model (-1: none): ``kind="count"``: ``1 / sqrt(n + 1)`` with
        ``n = inputs["count"][model]``; ``"variance"``: :meth:`variance` from ``inputs["gram"]``."""
        if kind == "count":
            counts = inputs["count"]
            n = np.zeros(model.shape) if counts is None or counts.size == 0 else np.where(
                model >= 0, counts[np.maximum(model, 0)], 0.0)
            return 1.0 / np.sqrt(n + 1.0)
        gram = inputs["gram"]
        if gram is None:
            gram = np.zeros((0,) + (self.features.n_features(block.length),) * 2)
        return self.variance(block, model, {"gram": gram}, inputs["cache"])

    def uncertainty_statistics(self, stats: Statistics | SetStatistics) -> dict[str, Any]:
        """What the variance form of the uncertainty keeps of a final fit's statistics: ``Phi^T Phi`` (kept,
        not copied; of sets kept as rows, formed when a model's factor is first needed)."""
        return {"gram": SetGrams(stats) if isinstance(stats, SetStatistics) else stats.xtx}

    def empty_uncertainty_statistics(self, length: int) -> dict[str, np.ndarray]:
        b = self.features.n_features(length)
        return {"gram": np.zeros((0, b, b))}

    def variance(self, block: RowBlock, model: np.ndarray, kept: dict[str, np.ndarray], cache: dict[str, Any]
                 ) -> np.ndarray:
        """The ridge predictive variance ``phi^T (Phi^T Phi + lambda' I)^-1 phi`` of each row under its model
        (-1: without rows), each model's factor computed on first use and kept in ``cache``."""
        phi = block.data.phi
        gram = kept["gram"]
        if gram.shape[0] == 0:
            return predictive_variance(phi, np.full_like(model, -1), np.zeros((0, 0, 0)), self.ridge)
        if "factors" not in cache:
            cache["factors"] = np.empty(gram.shape)  # pages used when written
            cache["ready"] = np.zeros(gram.shape[0], dtype=bool)
        factors, ready = cache["factors"], cache["ready"]
        needed = np.unique(model[model >= 0])
        missing = needed[~ready[needed]]
        if missing.size:  # each model's factor alone, in any batch
            factors[missing] = variance_factors(gram[missing], self.ridge)
            ready[missing] = True
        return predictive_variance(phi, model, factors, self.ridge)

    # ------------------------------------------------------------ data checks
    def check_data(self, transitions: Transitions, name: str = "transitions") -> None:
        """Refuse data whose features or state changes would overflow float64.

        Bounds, without forming them, the statistics of the fit: a feature is
        at most ``z_max^2`` with ``z_max`` the largest entry of
        ``z = (1, x / state_scale, a / action_scale)``, a change ``dx`` at most
        ``|x| + |x'|``, and a sum runs over ``n_samples * n_factors`` rows.
        """
        n_rows = transitions.n_samples * transitions.n_factors

        def largest():  # of the data alone: once per data set inside shared_preprocessing
            return np.abs(transitions.states).max(axis=(0, 1)), np.abs(transitions.next_states).max(axis=(0, 1))

        largest_state, largest_next = reuse(transitions, None, "largest-abs", largest)
        with np.errstate(over="ignore", invalid="ignore"):
            # a number taken relative to the factor's own is at most twice the largest
            spread = 1.0 if self.features.plain else 2.0
            z_max = float(max(1.0, spread * (self._inputs(largest_state) / self.features.state_scale).max(),
                              np.abs(self.features.scaled_actions).max()))
            change = largest_state + largest_next
            dx_max = float((change if self.entries is None else change[self.entries]).max())
        log_bound = math.log(OVERFLOW_BOUND)
        if not np.isfinite(z_max) or math.log(n_rows) + 4 * math.log(z_max) > log_bound:
            raise ValueError(
                f"{name}: states too large: their features overflow float64 (the largest |state / state_scale| "
                f"is {z_max:.3g}, over {n_rows} rows); rescale the domain's state_scale or the data"
            )
        if not np.isfinite(dx_max) or (dx_max > 0 and math.log(n_rows) + 2 * math.log(dx_max) > log_bound):
            raise ValueError(
                f"{name}: state changes too large: their squares overflow float64 (|next_state - state| up to "
                f"{dx_max:.3g}, over {n_rows} rows); rescale the data"
            )

    def check_states(self, states: np.ndarray, name: str = "states") -> None:
        """Every finite real number is an input of the Gaussian family (the shapes are checked by the models)."""

    def model_bytes(self, length: int) -> int:
        """Bytes of one model's parameters of tuple ``length``."""
        d = self.factor_dim
        return 8 * (self.features.n_features(length) * d + d * d)

    def check_memory(self, n_models: int, length: int, what: str, remedy: str) -> None:
        check_memory(n_models * self.model_bytes(length), what, remedy)

    def problems(self, params: GaussianParameters) -> list[str]:
        return params.problems()

    # ------------------------------------------------------------------ files
    def to_arrays(self, parameters: Mapping[int, GaussianParameters]) -> dict[str, np.ndarray]:
        arrays = {}
        for length, params in parameters.items():
            arrays[f"weights_{length}"] = params.weights
            arrays[f"covariance_{length}"] = params.covariance
        return arrays

    def from_arrays(self, arrays: Mapping[str, np.ndarray], lengths: list[int]) -> dict[int, GaussianParameters]:
        """The parameters of a model file, checked (finite, symmetric positive-definite covariances, usable).

        Raises
        ------
        ValueError
            Naming the array.
        """
        d = self.factor_dim
        out = {}
        for length in lengths:
            b = self.features.n_features(length)
            weights = stored_array(arrays, f"weights_{length}", "float", ("n_models", b, d))
            n_models = weights.shape[0]
            if n_models < 1:
                raise ValueError(f"weights_{length} must hold at least one model, got shape {weights.shape}")
            covariance = stored_array(arrays, f"covariance_{length}", "float", (n_models, d, d))
            for name, array in ((f"weights_{length}", weights), (f"covariance_{length}", covariance)):
                if not np.all(np.isfinite(array)):
                    raise ValueError(f"{name} must be finite, got {int(np.sum(~np.isfinite(array)))} NaN/inf entries")
            asymmetry = np.abs(covariance - np.swapaxes(covariance, -1, -2)).max(axis=(-2, -1))
            scale = np.abs(covariance).max(axis=(-2, -1))
            asymmetric = asymmetry > 1e-6 * scale
            if np.any(asymmetric):
                raise ValueError(f"covariance_{length} must be symmetric, model {int(np.argmax(asymmetric))} is not")
            # A saved covariance is positive definite: refuse rather than repair a corrupt one.
            try:
                np.linalg.cholesky(covariance)
            except np.linalg.LinAlgError:
                raise ValueError(f"covariance_{length} must be positive definite, model "
                                 f"{_first_not_positive_definite(covariance)} is not") from None
            with np.errstate(over="ignore", divide="ignore", invalid="ignore"):  # an extreme one is refused below
                params = GaussianParameters.from_weights_and_covariance(weights, covariance)
            bad = params.problems()
            if bad:
                raise ValueError(f"weights_{length} / covariance_{length} are not usable: {'; '.join(bad)}")
            out[length] = params
        return out


def _draw_per_row(phi: np.ndarray, params: GaussianParameters, model: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """``W_m^T phi + L_m noise`` of every row, each row's sums on its own (no matrix product over a batch), so that
    a row's draw does not depend on the batch it is in (the lookahead's batches decide as their episodes one by
    one; the numba kernel of the full factors has the same property)."""
    mean = np.einsum("nb,nbd->nd", phi, params.weights[model], optimize=False)
    return mean + np.einsum("nde,ne->nd", params.cholesky[model], noise, optimize=False)


def _first_not_positive_definite(covariance: np.ndarray) -> int:
    """Index of the first matrix of a stack that has no Cholesky factor."""
    for index, matrix in enumerate(covariance):
        try:
            np.linalg.cholesky(matrix)
        except np.linalg.LinAlgError:
            return index
    return -1  # pragma: no cover  (called when one of them failed)
