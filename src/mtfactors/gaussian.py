"""The Gaussian factor model ``x' = x + W^T phi + noise`` (eq. 2, App. B).

Everything is computed from sufficient statistics of the rows
``(phi_i, dx_i = x'_i - x_i)``::

    xtx = Phi^T Phi   (B, B)      xty = Phi^T dX   (B, D)
    yty = dX^T dX     (D, D)      count = number of rows

so that statistics add over rows, factors and Gibbs samples without touching
the rows again. The ridge MAP of App. B, for statistics summed over the ``K``
Gibbs samples that contributed rows, is::

    W     = (Phi^T Phi + K lambda I)^{-1} Phi^T dX
    Sigma = (dX - Phi W)^T (dX - Phi W) / L

which is the same as ``W = (xtx + lambda I)^{-1} xty`` for statistics
*averaged* over the samples (what :func:`fit_ridge` receives: weights of
``1/K`` per sample). ``Sigma`` gets ``covariance_floor * I`` added so that it
stays positive definite when a model has fewer rows than dimensions or the
data are noise-free. All functions are batched over leading model axes.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from . import _gaussian_kernels

DEFAULT_COVARIANCE_FLOOR = 1e-6
#: Largest weight and variance of a usable model (:meth:`GaussianParameters.problems`): far beyond any fit of
#: data whose features do not overflow, far below where a mean or a draw would overflow float64.
MAX_WEIGHT = 1e100
MAX_VARIANCE = 1e200


@dataclasses.dataclass
class Statistics:
    """Sufficient statistics of one or many row sets (leading axes ``...``).

    Attributes
    ----------
    xtx : ndarray of shape (..., B, B)
    xty : ndarray of shape (..., B, D)
    yty : ndarray of shape (..., D, D)
    count : ndarray of shape (...)
        Number (or total weight) of rows.
    """

    xtx: np.ndarray
    xty: np.ndarray
    yty: np.ndarray
    count: np.ndarray

    @property
    def n_features(self) -> int:
        return self.xtx.shape[-1]

    @classmethod
    def from_rows(cls, phi: np.ndarray, dx: np.ndarray, weight: np.ndarray | None = None) -> Statistics:
        """Statistics of rows ``phi (n, B)``, ``dx (n, D)``, optionally weighted."""
        if weight is None:
            return cls(phi.T @ phi, phi.T @ dx, dx.T @ dx, np.asarray(float(phi.shape[0])))
        wphi = phi * weight[:, None]
        return cls(wphi.T @ phi, wphi.T @ dx, (dx * weight[:, None]).T @ dx, np.asarray(float(weight.sum())))

    @classmethod
    def zeros(cls, shape: tuple[int, ...], n_features: int, dim: int) -> Statistics:
        shape = tuple(shape)
        return cls(
            np.zeros(shape + (n_features, n_features)), np.zeros(shape + (n_features, dim)),
            np.zeros(shape + (dim, dim)), np.zeros(shape),
        )

    def __add__(self, other):
        return Statistics(self.xtx + other.xtx, self.xty + other.xty, self.yty + other.yty, self.count + other.count)

    def __sub__(self, other):
        """These statistics without the rows of ``other`` (the count clipped at 0 against round-off)."""
        return Statistics(self.xtx - other.xtx, self.xty - other.xty, self.yty - other.yty,
                          np.maximum(self.count - other.count, 0.0))

    def __getitem__(self, index):
        return Statistics(self.xtx[index], self.xty[index], self.yty[index], self.count[index])

    def scatter(self, index: np.ndarray, size: int) -> Statistics:
        """Statistics of ``size`` row sets: set ``index[i]`` holds ``self[i]``, the others are empty."""
        out = Statistics.zeros((size,), self.xtx.shape[-1], self.xty.shape[-1])
        out.xtx[index], out.xty[index], out.yty[index], out.count[index] = self.xtx, self.xty, self.yty, self.count
        return out

    def moved(self, old: int, new: int, own: Statistics) -> Statistics:
        """These sums after the row set ``own`` (leading axis 1) moves from set ``old`` to set ``new``."""
        out = Statistics(self.xtx.copy(), self.xty.copy(), self.yty.copy(), self.count.copy())
        for name in ("xtx", "xty", "yty", "count"):
            getattr(out, name)[old] -= getattr(own, name)[0]
            getattr(out, name)[new] += getattr(own, name)[0]
        out.count[old] = max(out.count[old], 0.0)
        return out

    @staticmethod
    def concatenate(parts: Sequence[Statistics]) -> Statistics:
        """The row sets of every part, in order, along the leading axis."""
        fields = ("xtx", "xty", "yty", "count")
        return Statistics(*(np.concatenate([getattr(part, name) for part in parts]) for name in fields))

    def combine(self, weights: Any) -> Statistics:
        """Weighted sums over the leading axis: ``weights (M, G)`` @ statistics ``(G, ...)``.

        ``weights`` may be a dense array or a scipy.sparse matrix.
        """
        g = self.count.shape[0]
        flat = lambda a: a.reshape(g, -1)  # noqa: E731
        m = weights.shape[0]
        return Statistics(
            np.asarray(weights @ flat(self.xtx)).reshape((m,) + self.xtx.shape[1:]),
            np.asarray(weights @ flat(self.xty)).reshape((m,) + self.xty.shape[1:]),
            np.asarray(weights @ flat(self.yty)).reshape((m,) + self.yty.shape[1:]),
            np.asarray(weights @ self.count).reshape(m),
        )

    def select_features(self, columns: np.ndarray) -> Statistics:
        """Statistics of a subset of the feature columns (e.g. a tuple's prefix)."""
        return Statistics(self.xtx[..., columns[:, None], columns[None, :]], self.xty[..., columns, :], self.yty,
                          self.count)


def grouped_statistics(phi: np.ndarray, dx: np.ndarray, group: np.ndarray, n_groups: int,
                       weight: np.ndarray | None = None, out: Statistics | None = None) -> Statistics:
    """Statistics of the rows of each group: one matrix product per non-empty group.

    Parameters
    ----------
    phi : ndarray of shape (n_rows, B)
    dx : ndarray of shape (n_rows, D)
    group : int array of shape (n_rows,), values in [0, n_groups)
    n_groups : int
    weight : array of shape (n_rows,), optional
    out : Statistics with leading axis ``n_groups``, optional
        Add into these statistics (for rows processed in chunks).

    Returns
    -------
    Statistics with leading axis ``n_groups`` (empty groups are zero).
    """
    fresh = out is None  # zeros: a one-row group's statistics are written, not added
    if out is None:
        out = Statistics.zeros((n_groups,), phi.shape[1], dx.shape[1])
    if phi.shape[0] == 0:
        return out
    if np.all(group[1:] >= group[:-1]):  # already sorted: no copy of the rows
        sorted_group = group
    else:
        order = np.argsort(group, kind="stable")
        sorted_group = group[order]
        phi, dx = phi[order], dx[order]
        weight = None if weight is None else weight[order]
    bounds = np.flatnonzero(np.r_[True, sorted_group[1:] != sorted_group[:-1], True])
    single = np.diff(bounds) == 1
    if single.any():  # groups of one row (most of them with many objects): outer products, no loop
        _add_single_rows(out, phi, dx, weight, sorted_group, bounds[:-1][single], fresh)
    for start, stop in zip(bounds[:-1][~single], bounds[1:][~single], strict=True):
        g = sorted_group[start]
        w = None if weight is None else weight[start:stop]
        s = Statistics.from_rows(phi[start:stop], dx[start:stop], w)
        out.xtx[g] += s.xtx
        out.xty[g] += s.xty
        out.yty[g] += s.yty
        out.count[g] += s.count
    return out


#: Rows of single-row groups whose outer products are formed at once (bounds the temporary memory).
_SINGLE_CHUNK = 1024


def _add_single_rows(out: Statistics, phi: np.ndarray, dx: np.ndarray, weight: np.ndarray | None,
                     group: np.ndarray, rows: np.ndarray, fresh: bool) -> None:
    """Add the statistics of one-row groups (``rows`` of ``phi``, each its own group ``group[rows]``) into
    ``out`` (written where ``fresh``: ``out`` is zeros there): the products :meth:`Statistics.from_rows` forms
    for one row, the same numbers bit for bit."""
    for begin in range(0, rows.size, _SINGLE_CHUNK):
        at = rows[begin:begin + _SINGLE_CHUNK]
        g, p, d = group[at], phi[at], dx[at]
        if weight is None:
            wp, wd, count = p, d, 1.0
        else:
            w = weight[at]
            wp, wd, count = p * w[:, None], d * w[:, None], w
        parts = (wp[:, :, None] * p[:, None, :], wp[:, :, None] * d[:, None, :], wd[:, :, None] * d[:, None, :],
                 count)
        for name, value in zip(("xtx", "xty", "yty", "count"), parts, strict=True):
            target = getattr(out, name)
            if fresh:
                target[g] = value
            else:
                target[g] += value


@dataclasses.dataclass
class SetStatistics:
    """Statistics of row sets that each get their own model (ST-factors' tuples), a set with fewer rows than
    features kept as its rows.

    With many objects most dependency tuples occur once or twice: a ``(B, B)``
    Gram matrix per tuple would cost ``B^2`` numbers per row (91 x 91 for a
    pair of lake objects) and its solve ``B^3`` per row, where the rows
    themselves hold ``B + D`` numbers and the dual form of the ridge MAP
    (:func:`fit_ridge_rows`) costs ``L^2 B`` for a set of ``L`` rows.

    Attributes
    ----------
    dense : Statistics with leading axis n_dense
        The sets of at least ``B`` rows.
    dense_sets : int ndarray of shape (n_dense,)
        Their positions among the sets.
    phi : ndarray of shape (R, B)
    dx : ndarray of shape (R, D)
        The rows of the other sets, sorted by set.
    few_sets : int ndarray of shape (n_few,)
        Their positions among the sets, increasing.
    few_sizes : int ndarray of shape (n_few,)
        Rows of each (1 .. B - 1); set ``few_sets[i]`` has rows ``few_starts[i] ...`` of ``phi``.
    n_sets : int
    """

    dense: Statistics
    dense_sets: np.ndarray
    phi: np.ndarray
    dx: np.ndarray
    few_sets: np.ndarray
    few_sizes: np.ndarray
    n_sets: int

    @property
    def few_starts(self) -> np.ndarray:
        return np.r_[0, np.cumsum(self.few_sizes)[:-1]].astype(np.int64)

    @property
    def n_features(self) -> int:
        return self.phi.shape[1]

    @property
    def count(self) -> np.ndarray:
        """Rows of every set (n_sets,)."""
        out = np.zeros(self.n_sets)
        out[self.dense_sets] = self.dense.count
        out[self.few_sets] = self.few_sizes
        return out

    def combine(self, weights: Any) -> Statistics:
        """Weighted sums over the sets, ``weights (M, n_sets)`` (dense): as :meth:`Statistics.combine`."""
        weights = np.asarray(weights, dtype=float)
        out = (self.dense.combine(weights[:, self.dense_sets]) if self.dense_sets.size
               else Statistics.zeros((weights.shape[0],), self.n_features, self.dx.shape[1]))
        row_weight = np.repeat(weights[:, self.few_sets], self.few_sizes, axis=1)  # (M, R)
        for m, w in enumerate(row_weight):
            part = Statistics.from_rows(self.phi, self.dx, w)
            out.xtx[m] += part.xtx
            out.xty[m] += part.xty
            out.yty[m] += part.yty
            out.count[m] += part.count
        return out

    def _by_size(self, few: np.ndarray | None = None):
        """``(positions in few, row indices (n, L))`` for every size ``L`` among the few sets ``few`` (positions
        among the few sets; all by default)."""
        few = np.arange(self.few_sets.size) if few is None else few
        starts, sizes = self.few_starts[few], self.few_sizes[few]
        for size in np.unique(sizes).tolist():
            which = np.flatnonzero(sizes == size)
            yield which, starts[which][:, None] + np.arange(size)

    def gram(self, sets: np.ndarray) -> np.ndarray:
        """``Phi^T Phi`` (n, B, B) of the sets ``sets`` (n,)."""
        sets = np.asarray(sets, dtype=np.int64)
        b = self.n_features
        out = np.empty((sets.size, b, b))
        position = np.full(self.n_sets, -1, dtype=np.int64)  # among the dense sets, or -2 - among the few
        position[self.dense_sets] = np.arange(self.dense_sets.size)
        position[self.few_sets] = -2 - np.arange(self.few_sets.size)
        at = position[sets]
        dense = at >= 0
        out[dense] = self.dense.xtx[at[dense]]
        targets = np.flatnonzero(~dense)
        for which, rows in self._by_size(-2 - at[targets]):
            phi = self.phi[rows]  # (n, L, B)
            out[targets[which]] = np.swapaxes(phi, -1, -2) @ phi
        return out

    def fit(self, ridge: float, covariance_floor: float = DEFAULT_COVARIANCE_FLOOR, prior_count: float = 0.0,
            prior_covariance: np.ndarray | None = None, prior_weights: np.ndarray | None = None
            ) -> GaussianParameters:
        """:func:`fit_ridge` of every set: the dense sets from their statistics, the others in the dual form
        (:func:`fit_ridge_rows`, one batched solve per number of rows)."""
        b, d = self.n_features, self.dx.shape[1]
        weights, covariance = np.empty((self.n_sets, b, d)), np.empty((self.n_sets, d, d))
        settings = (ridge, covariance_floor, prior_count, prior_covariance, prior_weights)
        if self.dense_sets.size:
            dense = fit_ridge(self.dense, *settings)
            weights[self.dense_sets], covariance[self.dense_sets] = dense.weights, dense.covariance
        for which, rows in self._by_size():
            at = self.few_sets[which]
            weights[at], covariance[at] = fit_ridge_rows(self.phi[rows], self.dx[rows], *settings)
        return GaussianParameters.from_weights_and_covariance(weights, covariance)


class SetGrams:
    """The ``Phi^T Phi`` of every set of a :class:`SetStatistics`, formed when indexed (what the variance form of
    the uncertainty reads: ``shape`` and ``grams[index]``), so that a fit keeps no ``(B, B)`` matrix per tuple."""

    def __init__(self, stats: SetStatistics) -> None:
        self.stats = stats
        self.shape = (stats.n_sets, stats.n_features, stats.n_features)

    def __getitem__(self, index: np.ndarray) -> np.ndarray:
        return self.stats.gram(index)


@dataclasses.dataclass
class GaussianParameters:
    """Fitted Gaussian factor models, batched over a leading model axis.

    Attributes
    ----------
    weights : ndarray of shape (M, B, D)
        ``W``: the mean change is ``W^T phi``.
    covariance : ndarray of shape (M, D, D)
    cholesky : ndarray of shape (M, D, D)
        Lower Cholesky factor of ``covariance``.
    precision : ndarray of shape (M, D, D)
    log_norm : ndarray of shape (M,)
        ``D log(2 pi) + log det covariance``.
    """

    weights: np.ndarray
    covariance: np.ndarray
    cholesky: np.ndarray
    precision: np.ndarray
    log_norm: np.ndarray

    @classmethod
    def from_weights_and_covariance(cls, weights: np.ndarray, covariance: np.ndarray) -> GaussianParameters:
        try:
            cholesky = np.linalg.cholesky(covariance)
        except np.linalg.LinAlgError:
            # Round-off made a covariance indefinite: clip its eigenvalues at
            # a tiny fraction of its scale, then factor again.
            values, vectors = np.linalg.eigh(covariance)
            floor = 1e-12 * np.maximum(values.max(axis=-1, keepdims=True), 1e-300)
            covariance = (vectors * np.maximum(values, floor)[..., None, :]) @ np.swapaxes(vectors, -1, -2)
            cholesky = np.linalg.cholesky(covariance)
        inv_chol = np.linalg.inv(cholesky)
        precision = np.swapaxes(inv_chol, -1, -2) @ inv_chol
        log_det = 2.0 * np.log(np.diagonal(cholesky, axis1=-2, axis2=-1)).sum(-1)
        log_norm = covariance.shape[-1] * math.log(2 * math.pi) + log_det
        return cls(weights, covariance, cholesky, precision, log_norm)

    def __getitem__(self, index):
        return GaussianParameters(self.weights[index], self.covariance[index], self.cholesky[index],
                                  self.precision[index], self.log_norm[index])

    @property
    def n_models(self) -> int:
        return self.weights.shape[0]

    def problems(self) -> list[str]:
        """What makes these parameters unusable (empty for usable ones): an
        array with a NaN or an infinity, weights beyond :data:`MAX_WEIGHT` or
        variances beyond :data:`MAX_VARIANCE` (whose products with features
        or noise would overflow float64)."""
        out = [f"{field.name} not finite" for field in dataclasses.fields(self)
               if not np.all(np.isfinite(getattr(self, field.name)))]
        if not out:
            if self.weights.size and np.abs(self.weights).max() > MAX_WEIGHT:
                out.append(f"weights up to {np.abs(self.weights).max():.3g} (more than {MAX_WEIGHT:g})")
            variances = np.diagonal(self.covariance, axis1=-2, axis2=-1)
            if variances.size and variances.max() > MAX_VARIANCE:
                out.append(f"variances up to {variances.max():.3g} (more than {MAX_VARIANCE:g})")
        return out

    @classmethod
    def concatenate(cls, parts: Sequence[GaussianParameters]) -> GaussianParameters:
        return cls(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in dataclasses.fields(cls)))


def fit_ridge(stats: Statistics, ridge: float, covariance_floor: float = DEFAULT_COVARIANCE_FLOOR,
              prior_count: float = 0.0, prior_covariance: np.ndarray | None = None,
              prior_weights: np.ndarray | None = None) -> GaussianParameters:
    """The ridge MAP of App. B for statistics batched over models.

    Parameters
    ----------
    stats : Statistics with leading axis M (every count > 0)
    ridge : float
        ``lambda >= 0``.
    covariance_floor : float
        Added to the diagonal of every covariance.
    prior_count : float, default 0
        ``nu``: pseudo-rows of an inverse-Wishart-like prior on ``Sigma``,
        ``Sigma = (RSS + nu Sigma_0) / (L + nu)``. 0 is the paper's estimator.
    prior_covariance : array of shape (D, D), optional
        ``Sigma_0`` (required when ``prior_count > 0``).
    prior_weights : array of shape (B, D), optional
        ``W_0``, the centre of the ridge prior (beyond the paper):
        ``log P(W) = -lambda ||W - W_0||^2``, so
        ``W = (Phi^T Phi + lambda I)^-1 (Phi^T dX + lambda W_0)``. None is
        the paper's ``W_0 = 0``.

    Returns
    -------
    GaussianParameters with M models.
    """
    lhs = regularised_gram(stats.xtx, ridge)
    rhs = stats.xty if prior_weights is None else stats.xty + ridge * prior_weights
    weights = np.linalg.solve(lhs, rhs)
    cross = np.swapaxes(stats.xty, -1, -2) @ weights
    rss = stats.yty - cross - np.swapaxes(cross, -1, -2) + np.swapaxes(weights, -1, -2) @ stats.xtx @ weights
    covariance = _covariance(rss, stats.count, covariance_floor, prior_count, prior_covariance)
    return GaussianParameters.from_weights_and_covariance(weights, covariance)


def _covariance(rss: np.ndarray, count: np.ndarray, covariance_floor: float, prior_count: float,
                prior_covariance: np.ndarray | None) -> np.ndarray:
    """``Sigma = (RSS + nu Sigma_0) / (L + nu) + floor I`` of :func:`fit_ridge` from the residual sums of squares
    ``RSS`` (M, D, D) (symmetrised) and the row counts ``L`` (M,)."""
    rss = 0.5 * (rss + np.swapaxes(rss, -1, -2))
    if prior_count > 0:
        rss = rss + prior_count * prior_covariance  # type: ignore[operator]  # required when prior_count > 0
    covariance = rss / np.maximum(count + prior_count, 1e-300)[..., None, None]
    return covariance + covariance_floor * _eye(rss.shape[-1])


def fit_ridge_rows(phi: np.ndarray, dx: np.ndarray, ridge: float, covariance_floor: float = DEFAULT_COVARIANCE_FLOOR,
                   prior_count: float = 0.0, prior_covariance: np.ndarray | None = None,
                   prior_weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`fit_ridge` of row sets of ``L`` rows each, from the rows, in the dual form (for ``L < B``).

    With ``A = Phi^T Phi + lambda' I`` and ``K = Phi Phi^T + lambda' I`` (L, L)
    (``lambda'`` of :func:`regularised_gram`, the same for both), the
    identity ``A^-1 Phi^T = Phi^T K^-1`` gives the ridge MAP as::

        W = Phi^T K^-1 (dX - s Phi W_0) + s W_0,    s = lambda / lambda'

    and ``RSS = (dX - Phi W)^T (dX - Phi W)`` from the residuals themselves:
    ``L^2 B + L^3`` operations per set instead of ``L B^2 + B^3``, and no
    ``(B, B)`` matrix (a set of one row, most sets when objects are many,
    costs ``O(B D)``).

    Parameters
    ----------
    phi : ndarray of shape (M, L, B)
    dx : ndarray of shape (M, L, D)
    ridge, covariance_floor, prior_count, prior_covariance, prior_weights
        As for :func:`fit_ridge`.

    Returns
    -------
    weights : ndarray of shape (M, B, D)
    covariance : ndarray of shape (M, D, D)
    """
    n_rows = phi.shape[1]
    kernel = phi @ np.swapaxes(phi, -1, -2)  # (M, L, L)
    if ridge == 0:
        scale = 1e-10 * np.maximum(np.einsum("mlb,mlb->m", phi, phi), 1.0)  # the jitter of regularised_gram
    else:
        scale = np.full(phi.shape[0], float(ridge))
    kernel = kernel + scale[:, None, None] * _eye(n_rows)
    if prior_weights is None:
        weights = np.swapaxes(phi, -1, -2) @ np.linalg.solve(kernel, dx)
    else:
        shrink = (ridge / scale)[:, None, None]
        weights = (np.swapaxes(phi, -1, -2) @ np.linalg.solve(kernel, dx - shrink * (phi @ prior_weights))
                   + shrink * prior_weights)
    resid = dx - phi @ weights
    rss = np.swapaxes(resid, -1, -2) @ resid
    covariance = _covariance(rss, np.full(phi.shape[0], float(n_rows)), covariance_floor, prior_count,
                             prior_covariance)
    return weights, covariance


def regularised_gram(xtx: np.ndarray, ridge: float) -> np.ndarray:
    """``Phi^T Phi + lambda' I``, the matrix :func:`fit_ridge` solves with.

    ``lambda' = lambda``, except for ``lambda = 0``, where a jitter
    ``1e-10 max(tr(Phi^T Phi), 1)`` keeps a singular ``Phi^T Phi`` solvable.
    xtx : (..., B, B) -> (..., B, B).
    """
    b = xtx.shape[-1]
    lhs = xtx + ridge * _eye(b)
    if ridge == 0:
        # A tiny jitter keeps ridge = 0 solvable when Phi^T Phi is singular.
        lhs = lhs + 1e-10 * np.maximum(np.trace(xtx, axis1=-2, axis2=-1), 1.0)[..., None, None] * _eye(b)
    return lhs


def empty_regulariser(ridge: float) -> float:
    """``lambda'`` of :func:`regularised_gram` for a model without rows (``Phi^T Phi = 0``)."""
    return float(ridge) if ridge != 0 else 1e-10


def variance_factors(xtx: np.ndarray, ridge: float) -> np.ndarray:
    """``G_m = L_m^{-T}`` of every model, ``L_m`` the lower Cholesky factor of
    :func:`regularised_gram` ``A_m = Phi_m^T Phi_m + lambda' I``, so that
    ``phi^T A_m^{-1} phi = |phi^T G_m|^2`` (what :func:`predictive_variance`
    needs). Computed from the sufficient statistics' ``Phi^T Phi`` alone.

    xtx : (M, B, B) -> (M, B, B), C-contiguous, upper triangular (up to round-off).
    """
    cholesky = np.linalg.cholesky(regularised_gram(xtx, ridge))
    return np.ascontiguousarray(np.swapaxes(np.linalg.inv(cholesky), -1, -2))


def predictive_variance(phi: np.ndarray, model: np.ndarray, factors: np.ndarray, ridge: float) -> np.ndarray:
    """The ridge regression's predictive variance of each row under its model.

    ``v_i = phi_i^T (Phi_m^T Phi_m + lambda' I)^{-1} phi_i = |phi_i^T G_m|^2``
    with ``m = model[i]`` and ``G_m`` its factor of :func:`variance_factors`
    (the variance of ``w^T phi_i`` under the Gaussian posterior of each
    output's weights, in units of that output's noise variance). A row with
    ``model[i] < 0`` has a model without rows (``Phi^T Phi = 0``):
    ``|phi_i|^2 / lambda'`` with ``lambda'`` of :func:`empty_regulariser`.

    Parameters
    ----------
    phi : ndarray of shape (n, B)
    model : int array of shape (n,), values in [-1, M)
    factors : ndarray of shape (M, B, B)
    ridge : float
        ``lambda`` of the fit.

    Returns
    -------
    ndarray of shape (n,), >= 0
    """
    out = np.empty(phi.shape[0])
    empty = model < 0
    if empty.any():
        out[empty] = np.einsum("nb,nb->n", phi[empty], phi[empty]) / empty_regulariser(ridge)
    if not empty.any():
        z = grouped_matmul(phi, model, factors)
        out[:] = np.einsum("nb,nb->n", z, z)
    elif not empty.all():
        rows = np.flatnonzero(~empty)
        z = grouped_matmul(phi[rows], model[rows], factors)
        out[rows] = np.einsum("nb,nb->n", z, z)
    return out


@functools.lru_cache(maxsize=16)
def _eye(size):
    eye = np.eye(size)
    eye.setflags(write=False)
    return eye


def log_likelihood_from_statistics(stats: Statistics, params: GaussianParameters) -> np.ndarray:
    """Summed log-density of every row set under every model.

    Parameters
    ----------
    stats : Statistics with leading axis G
    params : GaussianParameters with M models

    Returns
    -------
    ndarray of shape (G, M): ``sum_rows log N(dx; W_m^T phi, Sigma_m)`` of group g.
    """
    g = stats.count.shape[0]
    m = params.n_models
    wp = params.weights @ params.precision  # (M, B, D)
    quad = wp @ np.swapaxes(params.weights, -1, -2)  # (M, B, B) = W P W^T
    trace = (
        stats.yty.reshape(g, -1) @ params.precision.reshape(m, -1).T
        - 2.0 * stats.xty.reshape(g, -1) @ wp.reshape(m, -1).T
        + stats.xtx.reshape(g, -1) @ quad.reshape(m, -1).T
    )
    return -0.5 * (stats.count[:, None] * params.log_norm[None, :] + trace)


def log_likelihood_paired(stats: Statistics, params: GaussianParameters) -> np.ndarray:
    """Summed log-density of row set ``i`` under model ``i``: shape (M,)."""
    wp = params.weights @ params.precision
    quad = wp @ np.swapaxes(params.weights, -1, -2)
    trace = (
        np.einsum("mde,mde->m", stats.yty, params.precision)
        - 2.0 * np.einsum("mbd,mbd->m", stats.xty, wp)
        + np.einsum("mbc,mbc->m", stats.xtx, quad)
    )
    return -0.5 * (stats.count * params.log_norm + trace)


def log_density_rows(phi: np.ndarray, dx: np.ndarray, params: GaussianParameters) -> np.ndarray:
    """Log-density of every row under every model.

    phi : (n, B), dx : (n, D) -> ndarray of shape (n, M).
    """
    n, d = dx.shape
    m = params.n_models
    # L_m^-1 (dx - W_m^T phi) = G_m dx - (W_m G_m^T)^T phi with G_m = L_m^-1: two matrix products over all models
    whiten = np.linalg.inv(params.cholesky)  # (M, D, D)
    of_dx = np.swapaxes(whiten, -1, -2).transpose(1, 0, 2).reshape(d, m * d)  # [e, (m, d)] = G_m[d, e]
    of_phi = (params.weights @ np.swapaxes(whiten, -1, -2)).transpose(1, 0, 2).reshape(phi.shape[1], m * d)
    whitened = dx @ of_dx - phi @ of_phi  # (n, M D)
    quad = np.einsum("nk,nk->n", whitened.reshape(n * m, d), whitened.reshape(n * m, d)).reshape(n, m)
    return -0.5 * (params.log_norm[None, :] + quad)


def log_density_assigned(phi: np.ndarray, dx: np.ndarray, params: GaussianParameters, model: np.ndarray) -> np.ndarray:
    """Log-density of row ``i`` under its own model ``model[i]``: shape (n,)."""
    resid = dx - grouped_matmul(phi, model, params.weights)
    z = grouped_solve_lower(resid, model, params.cholesky)
    return -0.5 * (params.log_norm[model] + np.einsum("nd,nd->n", z, z))


def sample_assigned(phi: np.ndarray, params: GaussianParameters, model: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """Draw ``dx`` of each row from its model: mean ``W^T phi`` plus
    ``cholesky @ noise`` (``noise`` standard normal of shape (n, D))."""
    mean = grouped_matmul(phi, model, params.weights)
    return mean + np.einsum("nde,ne->nd", params.cholesky[model], noise)


def sample_factors(states: ArrayLike, actions: ArrayLike, dependency: ArrayLike, lengths: ArrayLike, model: ArrayLike,
                   noise: ArrayLike, state_scale: ArrayLike, scaled_actions: ArrayLike,
                   params: Mapping[int, GaussianParameters], extras: ArrayLike | None = None) -> np.ndarray:
    """Draw every factor's next state of a batch in one pass (the planner's
    hot path): for row ``(n, f)`` the features of
    ``z = (1, x_{g_1} / state_scale, ..., x_{g_L} / state_scale, a / action_scale)``
    over the first ``L = lengths[n, f]`` entries of ``dependency[n, f]`` are
    formed on the fly, and ``x'_{n,f} = x_{n,f} + W_m^T phi + cholesky_m @ noise[n, f]``
    with ``m = model[n, f]`` of the length-``L`` parameters (eq. 2).

    Parameters
    ----------
    states : array of shape (n, n_factors, D)
    actions : int array of shape (n,)
    dependency : int array of shape (n, n_factors, L_max)
        ``g_f(s)``, padded with -1.
    lengths : int array of shape (n, n_factors)
        Tuple length used by each row: in ``[1, L_max]``, a key of
        ``params``, at most the row's non-padded dependency entries.
    model : int array of shape (n, n_factors)
        Model of each row among the parameters of its length
        (``0 <= model < params[length].n_models``).
    noise : array of shape (n, n_factors, D), standard normal
    state_scale : array of shape (D,)
    scaled_actions : array of shape (n_actions, action_dim)
        The action table divided by its scale.
    params : dict {length: GaussianParameters}
    extras : array of shape (n, n_factors, E), optional
        The per-factor extra features of :class:`~mtfactors.features.FeatureMap`
        (beyond the paper): the row's features are the quadratic ones, then
        ``extras[n, g_1], ..., extras[n, g_L]``. None: ``E = 0``.

    Returns
    -------
    ndarray of shape (n, n_factors, D)

    Notes
    -----
    The numba kernel and its numpy reference are in :mod:`mtfactors._gaussian_kernels`.
    """
    states = np.asarray(states)
    d = states.shape[-1]
    if extras is None:
        extras = np.zeros(states.shape[:2] + (0,))
    extras = np.asarray(extras, dtype=np.float64)
    if extras.ndim != 3 or extras.shape[:2] != states.shape[:2]:
        raise ValueError(f"extras must have shape {states.shape[:2]} + (E,), got {extras.shape}")
    dependency = np.asarray(dependency)
    if dependency.ndim != 3 or dependency.shape[:2] != states.shape[:2]:
        raise ValueError(f"dependency must have shape {states.shape[:2]} + (L_max,), got {dependency.shape}")
    lengths = np.asarray(lengths)
    model = np.asarray(model)
    if lengths.shape != states.shape[:2] or model.shape != states.shape[:2]:
        raise ValueError(f"lengths and model must have shape {states.shape[:2]}, got {lengths.shape} and {model.shape}")
    l_max = dependency.shape[-1]
    if not lengths.size:
        present = []
    elif lengths.min() < 1:
        present = [int(lengths.min())]  # rejected below
    else:
        present = np.flatnonzero(np.bincount(lengths.ravel())).tolist()
    for length in present:
        if not 1 <= length <= l_max or length not in params:
            raise ValueError(
                f"lengths must lie in [1, {l_max}] and have parameters "
                f"(lengths with parameters: {sorted(params)}), got a row of length {length}"
            )
    if lengths.size:
        n_models = np.zeros(l_max + 1, dtype=np.int64)
        for length in present:
            n_models[length] = params[int(length)].n_models
        outside = (model < 0) | (model >= n_models[lengths])
        if outside.any():
            row = tuple(np.argwhere(outside)[0])
            raise ValueError(f"model[{row[0]}, {row[1]}] must lie in [0, {n_models[lengths[row]] - 1}] for its "
                             f"length {lengths[row]}, got {model[row]}")
        # the first lengths[n, f] entries must be factors
        bad = np.zeros(lengths.shape, dtype=bool)
        for position in range(l_max):
            entry = dependency[..., position]
            bad |= (lengths > position) & ((entry < 0) | (entry >= states.shape[1]))
        if bad.any():
            raise ValueError(f"the first lengths[n, f] entries of dependency[n, f] must be factors in "
                             f"[0, {states.shape[1] - 1}] (padding only after them)")
    action_dim, n_extra = np.shape(scaled_actions)[-1], extras.shape[2]
    for length, parameters in params.items():
        width = 1 + int(length) * d + action_dim
        expected = width * (width + 1) // 2 + int(length) * n_extra
        if parameters.weights.shape[-2] != expected:
            raise ValueError(f"params[{length}] has {parameters.weights.shape[-2]} features, expected {expected} "
                             f"(quadratic, plus {n_extra} extra per factor)")
    top = max(int(dependency.shape[-1]), max(params))
    empty_w, empty_c = np.zeros((1, 1, d)), np.zeros((1, d, d))
    weights = tuple(np.ascontiguousarray(params[k].weights, dtype=np.float64) if k in params else empty_w
                    for k in range(1, top + 1))
    cholesky = tuple(np.ascontiguousarray(params[k].cholesky, dtype=np.float64) if k in params else empty_c
                     for k in range(1, top + 1))
    return _gaussian_kernels.sample_factors(
        np.ascontiguousarray(states, dtype=np.float64), np.ascontiguousarray(actions, dtype=np.int64),
        np.ascontiguousarray(dependency, dtype=np.int64), np.ascontiguousarray(lengths, dtype=np.int64),
        np.ascontiguousarray(model, dtype=np.int64), np.ascontiguousarray(noise, dtype=np.float64),
        np.ascontiguousarray(state_scale, dtype=np.float64), np.ascontiguousarray(scaled_actions, dtype=np.float64),
        weights, cholesky, np.ascontiguousarray(extras),
    )


def grouped_matmul(x: np.ndarray, model: np.ndarray, matrices: np.ndarray) -> np.ndarray:
    """``out[i] = x[i] @ matrices[model[i]]`` for x (n, B), matrices (M, B, D).

    The rows are sorted by model once; then one matrix product per distinct
    model on a contiguous slice, not one per row.
    """
    n, d = x.shape[0], matrices.shape[-1]
    out = np.empty((n, d))
    if n == 0:
        return out
    if np.all(model[1:] >= model[:-1]):  # already sorted: contiguous slices, no copy
        bounds = np.flatnonzero(np.r_[True, model[1:] != model[:-1], True])
        for start, stop in zip(bounds[:-1], bounds[1:], strict=True):
            np.matmul(x[start:stop], matrices[model[start]], out=out[start:stop])
        return out
    order = np.argsort(model, kind="stable")
    sorted_model = model[order]
    bounds = np.flatnonzero(np.r_[True, sorted_model[1:] != sorted_model[:-1], True])
    x_sorted = np.ascontiguousarray(x[order])
    result = np.empty_like(out)
    for start, stop in zip(bounds[:-1], bounds[1:], strict=True):
        np.matmul(x_sorted[start:stop], matrices[sorted_model[start]], out=result[start:stop])
    out[order] = result
    return out


def grouped_solve_lower(x: np.ndarray, model: np.ndarray, lower: np.ndarray) -> np.ndarray:
    """``out[i] = solve(lower[model[i]], x[i])`` (lower triangular), per model."""
    from scipy.linalg import solve_triangular

    out = np.empty_like(x)
    for index, rows in _segments(model):
        out[rows] = solve_triangular(lower[index], x[rows].T, lower=True).T
    return out


def _segments(model):
    """Yield ``(model index, row indices)`` for each distinct model."""
    if model.size == 0:
        return
    order = np.argsort(model, kind="stable")
    sorted_model = model[order]
    bounds = np.flatnonzero(np.r_[True, sorted_model[1:] != sorted_model[:-1], True])
    for start, stop in zip(bounds[:-1], bounds[1:], strict=True):
        yield sorted_model[start], order[start:stop]
