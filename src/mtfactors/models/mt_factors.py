"""MT-factors: objects grouped into latent types by EM (Sec. 4, Algorithm 1, App. A-C).

Every object ``f >= 1`` has a latent type ``c_f in {1..C}``; the agent has the
fixed pseudo type ``c_0 = 0``. A row of factor ``f`` with dependency tuple
``h`` uses the shared model ``beta_{c_f, c_h}`` of the tuple of types
``c_h`` (``c_f`` first): objects of one type share their own dynamics and
their effect on others. Model ``(t_1, ..., t_L)`` of length ``L`` has the
index ``sum_j t_j (C+1)^(L-1-j)``, so dropping the last factor of a tuple is
an integer division by ``C+1``.

Fitting, as in the paper:

1. *Analytic phase* (Sec. 4.4, App. C, eq. 4). EM on the rows ``I(f)`` whose
   model depends on ``c_f`` alone: object ``f`` alone, ``f`` affected only by
   the agent, the agent affected only by ``f`` (and the agent alone, whose
   model is constant). The types are then conditionally independent and the
   E-step is an exact mixture posterior per object.
2. *Gibbs phase* (App. A-B, eq. 7, 10, 11). An M-step on all rows with the
   analytic MAP types, then alternately: E-step = ``K`` Gibbs sweeps drawing
   each ``c_f`` in turn from ``P(c_f | c_-f, data)`` (eq. 7); M-step = ridge
   MAP of every ``(c', c'')`` on the rows of all ``K`` samples (eq. 10-11),
   until the log-likelihood or the parameters stop changing.

Rows are grouped by their factor tuple ``h``: all rows of a group share the
model under every assignment, so the E-step works on per-group
log-likelihood tables. Blocks whose groups are large (the factors alone) keep
per-group sufficient statistics; blocks of small groups (interactions) keep
their rows.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import scipy.sparse
from numpy.typing import ArrayLike
from scipy.special import logsumexp
from sklearn.exceptions import ConvergenceWarning

from .._validation import RandomState, check_float, check_int, check_memory, check_random_state
from ..domain import FactoredDomain
from ..gaussian import (
    GaussianParameters,
    Statistics,
    grouped_statistics,
    log_density_rows,
    log_likelihood_from_statistics,
    log_likelihood_paired,
)
from .base import FactoredGaussianModel, encode_keys, require_rows_alone, reuse, stored_array


class _GroupBlock:
    """The rows of one tuple length, grouped by factor tuple.

    Attributes
    ----------
    length : int
    keys : (G, length) int      the factor tuple of each group
    sizes : (G,) int            rows per group
    stats : Statistics (G, ...) or None      (statistics mode)
    phi, dx : (R, B), (R, D) or None           (rows mode; rows sorted by group)
    starts : (G,) int           first row of each group (rows mode)
    """

    def __init__(self, block, n_factors, features):
        self.length = block.length
        self.features = features
        codes, first, group = np.unique(encode_keys(block.keys, n_factors), return_index=True, return_inverse=True)
        group = group.ravel()
        self.keys = block.keys[first]
        self.sizes = np.bincount(group, minlength=codes.size)
        n_groups, n_features = codes.size, features.n_features(block.length)
        self.rows_mode = n_groups * n_features > block.n_rows
        if self.rows_mode:
            order = np.argsort(group, kind="stable")
            self.phi, self.dx = block.phi[order], block.dx[order]
            self.starts = np.r_[0, np.cumsum(self.sizes)[:-1]]
            self.stats = None
        else:
            self.stats = block.statistics(group, n_groups)
            self.phi = self.dx = self.starts = None

    @property
    def n_groups(self):
        return self.keys.shape[0]

    def group_statistics(self, mask=None):
        """Statistics of the groups in ``mask`` (all by default)."""
        mask = np.ones(self.n_groups, dtype=bool) if mask is None else mask
        if not self.rows_mode:
            return self.stats[mask]
        index = np.flatnonzero(mask)
        rows = _expand_groups(self.starts[index], self.sizes[index])
        group = np.repeat(np.arange(index.size), self.sizes[index])
        return grouped_statistics(self.phi[rows], self.dx[rows], group, index.size)

    def log_likelihood(self, params, prefix_length=None):
        """Summed log-density of each group under each model: (G, M).

        With ``prefix_length``, the rows are scored with the features of the
        first ``prefix_length`` factors of their tuple (the fallback).
        """
        columns = None
        if prefix_length is not None and prefix_length < self.length:
            columns = self.features.prefix_columns(self.length, prefix_length)
        if self.rows_mode:
            phi = self.phi if columns is None else self.phi[:, columns]
            rows = log_density_rows(phi, self.dx, params)
            return np.add.reduceat(rows, self.starts, axis=0) if rows.shape[0] else np.zeros((0, params.n_models))
        stats = self.stats if columns is None else self.stats.select_features(columns)
        return log_likelihood_from_statistics(stats, params)

    def model_statistics(self, group, model, weight, n_models):
        """Statistics of every model from weighted (group, model) pairs."""
        if self.rows_mode:
            rows = _expand_groups(self.starts[group], self.sizes[group])
            row_model = np.repeat(model, self.sizes[group])
            row_weight = np.repeat(weight, self.sizes[group])
            return grouped_statistics(self.phi[rows], self.dx[rows], row_model, n_models, row_weight)
        matrix = scipy.sparse.csr_matrix((weight, (model, group)), shape=(n_models, self.n_groups))
        return self.stats.combine(matrix)


def _expand_groups(starts, sizes):
    """Row indices ``starts[i] .. starts[i] + sizes[i] - 1`` for all i, concatenated."""
    total = int(sizes.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    offsets = np.repeat(starts - np.r_[0, np.cumsum(sizes)[:-1]], sizes)
    return np.arange(total) + offsets


class MTFactors(FactoredGaussianModel):
    """Multi-task factored model: objects share models through latent types.

    Parameters
    ----------
    domain : LakeCrossing or compatible, optional
        Dependency function, action table and feature scales; the lake by default.
    n_components : int, default 4
        ``C``, the number of latent object types.
    ridge : float, default 0.1
        ``lambda`` of the prior ``log P(W) = -lambda ||W||^2`` (App. B).
    n_gibbs_samples : int, default 10
        ``K``, type samples drawn per E-step (one Gibbs sweep each).
    max_iter : int, default 30
        Gibbs EM iterations at most; reaching it raises a ``ConvergenceWarning``.
    analytic_max_iter : int, default 100
        Iterations at most of the analytic phase.
    tol : float, default 1e-4
        Convergence threshold on the relative change of the log-likelihood
        or of the parameters ``W`` between iterations.
    n_init : int, default 3
        Random starts of the analytic phase; the one with the highest
        log-likelihood is kept.
    initial_types : int array of shape (n_objects,), optional
        Beyond the paper (a warm start, e.g. from the previous round of the
        online agent): the analytic phase starts from these types (values in
        ``1..n_components``) instead of ``n_init`` random starts.
    covariance_prior : float or None, default None
        Pseudo-rows of the prior on every covariance (see STFactors);
        None means ``D + 2``, 0 the paper's estimator.
    covariance_floor : float, default 1e-6
    extra_features : bool, default False
        Beyond the paper: append the domain's per-factor features
        (``domain.extra_features``; see :class:`~mtfactors.features.FeatureMap`)
        to the quadratic ones. False is the paper.
    shrink_to_pooled : bool, default False
        Beyond the paper: the ridge prior of every model (type tuple) is
        centred on the pooled model of its tuple length instead of on 0 (see
        STFactors); rare type tuples then borrow from the common ones, which
        keeps the holdout from punishing the models with more types.
        False is the paper.
    random_state : None, int or numpy.random.Generator

    Attributes
    ----------
    assignments_ : ndarray of shape (K, n_objects)
        The last E-step's type samples ``zeta_k`` (values 1..C) of the objects
        (factors 1..F); the agent's pseudo type 0 is implied.
    coassignment_ : ndarray of shape (n_objects, n_objects)
        Frequency over the samples that two objects share a type (Figure 5).
    log_likelihood_ : list of float
        Per Gibbs iteration: mean over the samples of the training
        log-likelihood ``log P(S'|S, A, beta, zeta_k)`` (eq. 10, times K).
    analytic_log_likelihood_ : list of float
        Per analytic iteration: the marginal log-likelihood of the rows I(f)
        (and of the agent alone) under the mixture: non-decreasing up to
        round-off for an exact M-step (``covariance_prior=0``, tiny ridge);
        the ridge and covariance prior can make it dip (docs/models.md).
    n_iter_, analytic_n_iter_ : int
    converged_ : bool
    parameters_ : dict {length: GaussianParameters}
        Model ``m`` of length ``L`` at index ``m``; ``fitted_[L][m]`` says
        whether it had rows; at length 1 the extra last model is the pooled
        fallback.
    fitted_ : dict {length: bool ndarray}
    row_counts_ : dict {length: ndarray of shape ((C+1)^length,)}
        Training rows behind each type tuple's model in the last M-step, per
        type sample (the statistics' weight ``1/K`` per row and sample; 0
        without rows): the ``n`` of :meth:`uncertainty` (``kind="count"``).
    gram_ : dict {length: ndarray of shape ((C+1)^length, B, B)}
        Each type tuple's ``Phi^T Phi`` in the last M-step, averaged over the
        K samples (0 without rows): with ``lambda I`` added, the matrix of its
        ridge fit. For :meth:`uncertainty` (``kind="variance"``). Set by
        ``fit`` (as ``row_counts_``); a model read from a file has neither.
    fit_seconds_ : float
    """

    _kind = "mt"

    def __init__(self, domain: FactoredDomain | None = None, *, n_components: int = 4, ridge: float = 0.1,
                 n_gibbs_samples: int = 10, max_iter: int = 30, analytic_max_iter: int = 100, tol: float = 1e-4,
                 n_init: int = 3, covariance_prior: float | None = None, covariance_floor: float = 1e-6,
                 extra_features: bool = False, shrink_to_pooled: bool = False,
                 random_state: RandomState = None, initial_types: ArrayLike | None = None) -> None:
        super().__init__(domain, ridge=ridge, covariance_prior=covariance_prior, covariance_floor=covariance_floor,
                         extra_features=extra_features, shrink_to_pooled=shrink_to_pooled)
        self.n_components = n_components
        self.n_gibbs_samples = n_gibbs_samples
        self.max_iter = max_iter
        self.analytic_max_iter = analytic_max_iter
        self.tol = tol
        self.n_init = n_init
        self.random_state = random_state
        self.initial_types = initial_types

    @property
    def n_type_samples(self) -> int:
        return self.assignments_.shape[0] if hasattr(self, "assignments_") else 1

    def _distinct_type_samples(self):
        # The posterior is often so sharp that all K samples are equal: score each distinct one once.
        _, first, counts = np.unique(self.assignments_, axis=0, return_index=True, return_counts=True)
        return first.astype(np.int64), counts.astype(float)

    # ------------------------------------------------------------------ fit
    def _check_hyperparameters(self):
        super()._check_hyperparameters()
        n_objects = self._domain().n_factors - 1
        if n_objects < 1:
            raise ValueError("MTFactors needs at least one object besides the agent (n_factors >= 2)")
        check_int(self.n_components, "n_components", minimum=1)
        if self.n_components > n_objects:
            raise ValueError(f"n_components must be <= the number of objects ({n_objects}), got {self.n_components}")
        check_int(self.n_gibbs_samples, "n_gibbs_samples", minimum=1)
        check_int(self.max_iter, "max_iter", minimum=1)
        check_int(self.analytic_max_iter, "analytic_max_iter", minimum=0)
        check_int(self.n_init, "n_init", minimum=1)
        check_float(self.tol, "tol", minimum=0.0)
        if self.initial_types is not None:
            self._initial_types(n_objects)

    def _initial_types(self, n_objects):
        """``initial_types`` checked, 0-based: int array of shape (n_objects,)."""
        types = np.asarray(self.initial_types)
        if (types.shape != (n_objects,) or not np.issubdtype(types.dtype, np.integer)
                or np.any(types < 1) or np.any(types > self.n_components)):
            raise ValueError(f"initial_types must be {n_objects} ints in 1..{self.n_components} (n_components), "
                             f"got shape {types.shape}, dtype {types.dtype}")
        return types.astype(np.int64) - 1

    def _check_resources(self, transitions, name="transitions"):
        """Also refuse a number of models whose parameters (``(C+1)^L`` per
        tuple length ``L``, made by every M-step) are beyond the machine's memory."""
        super()._check_resources(transitions, name)
        base, d = int(self.n_components) + 1, self.features_.factor_dim
        lengths = range(1, self.max_length_ + 1)
        n_bytes = 8 * sum(base**length * (self.features_.n_features(length) * d + d * d) for length in lengths)
        check_memory(n_bytes, f"MTFactors: n_components={self.n_components} on tuples of up to {self.max_length_} "
                     f"factors ({sum(base**length for length in lengths)} models, (C+1)^L per length L)",
                     "use fewer components")

    def _fit_models(self, transitions):
        """The two-phase EM (called by ``fit``)."""
        rng = check_random_state(self.random_state)
        domain = self._domain()
        n_factors = domain.n_factors
        self._base = self.n_components + 1

        def group_blocks():
            _, row_blocks = self._rows(transitions)
            return {length: _GroupBlock(block, n_factors, self.features_) for length, block in row_blocks.items()}

        blocks = reuse(transitions, domain, self._tag("mt-groups"), group_blocks)
        require_rows_alone(blocks)
        self._strides = {length: self._base ** np.arange(length - 1, -1, -1) for length in blocks}
        # The pooled fallback: every row of a factor alone.
        alone = blocks[1]
        pooled_stats = alone.model_statistics(np.arange(alone.n_groups), np.zeros(alone.n_groups, dtype=np.int64),
                                              np.ones(alone.n_groups), 1)
        self._pooled = self._fit_pooled(pooled_stats)
        self._set_prior_weights({length: block.group_statistics().combine(np.ones((1, block.n_groups)))
                                 for length, block in blocks.items()} if self.shrink_to_pooled else {})
        self._occurrences = reuse(transitions, domain, "mt-occurrences",
                                  lambda: self._find_occurrences(blocks, n_factors))

        types = self._analytic_phase(blocks, rng)
        self._gibbs_phase(blocks, types, rng)
        self.coassignment_ = (self.assignments_[:, :, None] == self.assignments_[:, None, :]).mean(axis=0)
        del self._occurrences

    @staticmethod
    def _find_occurrences(blocks, n_factors):
        """For each factor and length: the groups that contain it and where."""
        occurrences = {}
        for length, block in blocks.items():
            group, position = np.nonzero(block.keys >= 0)
            factor = block.keys[group, position]
            order = np.argsort(factor, kind="stable")
            factor, group, position = factor[order], group[order], position[order]
            bounds = np.searchsorted(factor, np.arange(n_factors + 1))
            occurrences[length] = [(group[bounds[f]:bounds[f + 1]], position[bounds[f]:bounds[f + 1]])
                                   for f in range(n_factors)]
        return occurrences

    # ------------------------------------------------------------ M-step
    def _m_step(self, blocks, pairs):
        """Ridge MAP of every model from weighted (group, model) pairs.

        pairs : {length: (group, model, weight)} with weights summing to one
        per group and sample (the ``1/K`` of eq. 10).

        Returns ``(parameters, fitted, grams)``; ``grams`` {length: (count (M,),
        Phi^T Phi (M, B, B))} of every model, as fitted (0 without rows), or
        None for a length without rows: what :meth:`uncertainty` keeps of the last M-step.
        """
        parameters, fitted, grams = {}, {}, {}
        for length, block in blocks.items():
            n_models = self._base**length
            b = self.features_.n_features(length)
            d = self.features_.factor_dim
            weights = np.zeros((n_models, b, d))
            covariance = np.broadcast_to(np.eye(d), (n_models, d, d)).copy()
            has_rows = np.zeros(n_models, dtype=bool)
            grams[length] = None
            if length in pairs and pairs[length][0].size:
                group, model, weight = pairs[length]
                stats = block.model_statistics(group, model, weight, n_models)
                has_rows = stats.count > 1e-12
                grams[length] = (np.where(has_rows, stats.count, 0.0), stats.xtx)
                if has_rows.any():
                    fit = self._fit(stats[has_rows])
                    weights[has_rows], covariance[has_rows] = fit.weights, fit.covariance
            params = GaussianParameters.from_weights_and_covariance(weights, covariance)
            if length == 1:
                params = GaussianParameters.concatenate([params, self._pooled])
            parameters[length], fitted[length] = params, has_rows
        for length in range(1, self.max_length_ + 1):
            if length not in parameters:  # no rows of this length: nothing fitted
                n_models = self._base**length
                b, d = self.features_.n_features(length), self.features_.factor_dim
                parameters[length] = GaussianParameters.from_weights_and_covariance(
                    np.zeros((n_models, b, d)), np.broadcast_to(np.eye(d), (n_models, d, d)).copy())
                fitted[length] = np.zeros(n_models, dtype=bool)
                grams[length] = None
        return parameters, fitted, grams

    def _pairs_from_samples(self, blocks, samples):
        """(group, model, weight) of every block for type samples (K, F+1)."""
        pairs = {}
        n_samples = samples.shape[0]
        for length, block in blocks.items():
            models = samples[:, block.keys] @ self._strides[length]  # (K, G)
            n_models = self._base**length
            code = (np.arange(block.n_groups)[None, :] * n_models + models).ravel()
            unique, counts = np.unique(code, return_counts=True)
            pairs[length] = (unique // n_models, unique % n_models, counts / n_samples)
        return pairs

    # ------------------------------------------------------------ E-step
    def _tables(self, blocks, parameters, fitted):
        """Effective log-likelihood tables (G, M) of every block, with the fallback."""
        return {length: self._effective_table(block, length, parameters, fitted) for length, block in blocks.items()}

    def _effective_table(self, block, length, parameters, fitted):
        n_models = self._base**length
        table = np.empty((block.n_groups, n_models))
        mask = fitted[length]
        if mask.any():
            table[:, mask] = block.log_likelihood(parameters[length][np.flatnonzero(mask)], prefix_length=length)
        if not mask.all():
            if length == 1:
                table[:, ~mask] = block.log_likelihood(self._pooled, prefix_length=1)
            else:
                shorter = self._effective_table(block, length - 1, parameters, fitted)
                table[:, ~mask] = shorter[:, np.flatnonzero(~mask) // self._base]
        return table

    def _complete_log_likelihood(self, tables, blocks, types):
        total = 0.0
        for length, block in blocks.items():
            models = types[block.keys] @ self._strides[length]
            total += tables[length][np.arange(block.n_groups), models].sum()
        return total

    def _gibbs_e_step(self, blocks, tables, types, rng):
        """K Gibbs sweeps (eq. 7) from ``types``; returns samples (K, F+1) and
        the mean complete log-likelihood of the samples."""
        n_factors = types.size
        candidates = np.arange(1, self.n_components + 1)
        samples = np.empty((self.n_gibbs_samples, n_factors), dtype=np.int64)
        types = types.copy()
        for k in range(self.n_gibbs_samples):
            for f in range(1, n_factors):
                score = np.zeros(self.n_components)
                for length, block in blocks.items():
                    group, position = self._occurrences[length][f]
                    if group.size == 0:
                        continue
                    stride = self._strides[length][position]
                    base = types[block.keys[group]] @ self._strides[length] - types[f] * stride
                    score += tables[length][group[:, None], base[:, None] + stride[:, None] * candidates].sum(0)
                probability = np.exp(score - score.max())
                probability /= probability.sum()
                types[f] = 1 + min(np.searchsorted(np.cumsum(probability), rng.random()), self.n_components - 1)
            samples[k] = types
        mean_ll = np.mean([self._complete_log_likelihood(tables, blocks, sample) for sample in samples])
        return samples, float(mean_ll)

    # ------------------------------------------------------ analytic phase
    def _role_statistics(self, blocks):
        """Statistics of the rows I(f) of every object, by role (App. C).

        Returns ``(roles, agent)``: ``roles`` is a list of
        ``(length, model index by type (C,), Statistics (n_objects, ...), has_rows (n_objects,))``
        for f alone ``(c)``, f affected by the agent ``(c, 0)`` and the agent
        affected by f ``(0, c)``; ``agent`` the statistics of the agent alone.
        """
        n_factors = self._domain().n_factors
        n_objects = n_factors - 1
        types = np.arange(1, self.n_components + 1)
        roles = []

        def per_object(block, mask, which):
            stats = block.group_statistics(mask)
            out = Statistics.zeros((n_objects,), stats.xtx.shape[-1], stats.xty.shape[-1])
            has = np.zeros(n_objects, dtype=bool)
            objects = block.keys[mask, which] - 1
            for name in ("xtx", "xty", "yty", "count"):
                getattr(out, name)[objects] = getattr(stats, name)
            has[objects] = True
            return out, has

        alone = blocks[1]
        roles.append((1, types) + per_object(alone, alone.keys[:, 0] > 0, 0))
        agent_mask = alone.keys[:, 0] == 0
        agent = alone.group_statistics(agent_mask) if agent_mask.any() else None
        if 2 in blocks:
            keys = blocks[2].keys
            affected = (keys[:, 1] == 0) & (keys[:, 0] > 0)
            affecting = keys[:, 0] == 0
            if affected.any():
                roles.append((2, types * self._base) + per_object(blocks[2], affected, 0))
            if affecting.any():
                roles.append((2, types) + per_object(blocks[2], affecting, 1))
        return roles, agent

    def _fit_or_none(self, stats):
        """Ridge fit of every model with rows; None where a model has no rows."""
        has = stats.count > 1e-12
        return self._fit(stats[has]) if has.any() else None, has

    def _own_log_likelihood(self, stats):
        """Log-likelihood of each row set under its own ridge fit (0 if empty)."""
        out = np.zeros(stats.count.shape[0])
        params, has = self._fit_or_none(stats)
        if params is not None:
            out[has] = log_likelihood_paired(stats[has], params)
        return out

    def _hartigan(self, roles, n_objects, rng, max_sweeps=50):
        """Start of the analytic EM: hard types improved by single-object moves.

        The objective is the classification log-likelihood: the rows I(f) of
        each type's members under the type's own ridge fit, summed over types
        and roles. Each object in turn moves to the type that most increases
        it (its rows leave the old type's fit and join the new one's), until
        no move improves it. Unlike an EM step, a move accounts for the
        object's own weight in its type's fit, so it escapes the fixed points
        where every object prefers the type it is already in (with many
        features per type, the fit of a type explains its own members best).
        """
        c = self.n_components
        types = rng.integers(c, size=n_objects)
        one_hot = np.eye(c)[types].T  # (C, n_objects)
        sums = [stats.combine(one_hot) for _, _, stats, _ in roles]  # per role: (C, ...)
        owns = [[stats[np.array([f])] for f in range(n_objects)] for _, _, stats, _ in roles]
        objective = np.array([self._own_log_likelihood(total) for total in sums]).sum(0)
        sizes = [role[2].xtx.shape[-1] for role in roles]
        batches = [[i for i, size in enumerate(sizes) if size == b] for b in sorted(set(sizes))]
        # The value of "type t with object f added" (and of "f's type without
        # f") only changes when type t's members change: keep it until then.
        version = np.zeros(c, dtype=np.int64)
        with_cache = np.zeros((n_objects, c))
        with_version = np.full((n_objects, c), -1, dtype=np.int64)
        without_cache = np.zeros(n_objects)
        without_key = np.full((n_objects, 2), -1, dtype=np.int64)  # (type, its version)
        for _ in range(max_sweeps):
            moved = False
            for f in rng.permutation(n_objects):
                old = types[f]
                stale = np.flatnonzero(with_version[f] != version)
                stale = stale[stale != old]
                need_without = without_key[f, 0] != old or without_key[f, 1] != version[old]
                if stale.size or need_without:
                    with_f = np.zeros(stale.size)
                    without = 0.0
                    targets = np.concatenate([stale, [old]]) if need_without else stale
                    for batch in batches:  # roles with features of one size: one call
                        parts = []
                        for index in batch:
                            own, total = owns[index][f], sums[index]
                            parts.append(Statistics(
                                np.concatenate([total.xtx[stale] + own.xtx, total.xtx[[old]] - own.xtx]),
                                np.concatenate([total.xty[stale] + own.xty, total.xty[[old]] - own.xty]),
                                np.concatenate([total.yty[stale] + own.yty, total.yty[[old]] - own.yty]),
                                np.concatenate([total.count[stale] + own.count,
                                                np.maximum(total.count[[old]] - own.count, 0.0)]),
                            )[:targets.size])  # f added to the stale types, and f removed from its own
                        trial = Statistics(*(np.concatenate([getattr(p, name) for p in parts])
                                             for name in ("xtx", "xty", "yty", "count")))
                        value = self._own_log_likelihood(trial).reshape(len(batch), targets.size).sum(0)
                        with_f += value[:stale.size]
                        if need_without:
                            without += value[stale.size]
                    with_cache[f, stale] = with_f
                    with_version[f, stale] = version[stale]
                    if need_without:
                        without_cache[f] = without
                        without_key[f] = old, version[old]
                with_f = with_cache[f].copy()
                without = without_cache[f]
                with_f[old] = objective[old]  # ...but it is already in its own
                gain = with_f + without - objective - objective[old]
                gain[old] = 0.0
                best = int(np.argmax(gain))
                if gain[best] > 1e-9 * max(1.0, abs(objective.sum())):
                    for index, total in enumerate(sums):
                        sums[index] = _update_rows(total, old, best, owns[index][f])
                    objective[old], objective[best] = without, with_f[best]
                    types[f] = best
                    version[old] += 1
                    version[best] += 1
                    moved = True
            if not moved:
                break
        return types, float(objective.sum())

    def _analytic_phase(self, blocks, rng):
        """EM on the rows I(f) (Sec. 4.4, App. C, eq. 4); returns MAP types (F+1,).

        Started from the best of ``n_init`` Hartigan runs (see
        :meth:`_hartigan`); then exact EM: the E-step is the mixture
        posterior of each object's type given its rows I(f) (eq. 4); the
        M-step the ridge MAP of each role and type on the rows weighted by
        the posterior.
        """
        n_factors = self._domain().n_factors
        n_objects = n_factors - 1
        c = self.n_components
        roles, agent = self._role_statistics(blocks)
        if self.initial_types is not None:  # a warm start (beyond the paper)
            types = self._initial_types(n_objects)
        else:
            starts = [self._hartigan(roles, n_objects, rng) for _ in range(self.n_init)]
            types = max(starts, key=lambda start: start[1])[0]
        agent_ll = 0.0
        if agent is not None:
            agent_params = self._fit(agent)
            agent_ll = float(log_likelihood_paired(agent, agent_params).sum())
        q = np.eye(c)[types]
        history = []
        for _ in range(self.analytic_max_iter):
            ll = np.zeros((n_objects, c))
            for _, _, stats, has_rows in roles:  # M-step, then the E-step's table
                params, has = self._fit_or_none(stats.combine(q.T))
                table = np.full((n_objects, c), -np.inf)
                if params is not None:
                    table[:, has] = log_likelihood_from_statistics(stats, params)
                ll[has_rows] += table[has_rows]
            marginal = float(logsumexp(ll - np.log(c), axis=1).sum() + agent_ll)
            q = np.exp(ll - logsumexp(ll, axis=1, keepdims=True))
            history.append(marginal)
            if len(history) > 1 and abs(history[-1] - history[-2]) <= self.tol * abs(history[-2]):
                break
        self.analytic_log_likelihood_ = history
        self.analytic_n_iter_ = len(history)
        out = np.zeros(n_factors, dtype=np.int64)
        out[1:] = 1 + np.argmax(q, axis=1)
        return out

    # --------------------------------------------------------- Gibbs phase
    def _gibbs_phase(self, blocks, types, rng):
        samples = types[None, :]
        parameters, fitted, grams = self._m_step(blocks, self._pairs_from_samples(blocks, samples))
        self.log_likelihood_ = []
        self.converged_ = False
        for iteration in range(1, self.max_iter + 1):
            tables = self._tables(blocks, parameters, fitted)
            samples, mean_ll = self._gibbs_e_step(blocks, tables, samples[-1], rng)
            parameters_new, fitted_new, grams = self._m_step(blocks, self._pairs_from_samples(blocks, samples))
            self.log_likelihood_.append(mean_ll)
            change = _parameter_change(parameters, fitted, parameters_new, fitted_new)
            parameters, fitted = parameters_new, fitted_new
            self.n_iter_ = iteration
            if len(self.log_likelihood_) > 1:
                ll_change = (abs(self.log_likelihood_[-1] - self.log_likelihood_[-2])
                             / max(abs(self.log_likelihood_[-2]), 1e-300))
                if ll_change <= self.tol or change <= self.tol:
                    self.converged_ = True
                    break
        if not self.converged_:
            warnings.warn(
                f"MTFactors did not converge in max_iter={self.max_iter} Gibbs EM iterations; "
                "increase max_iter or tol", ConvergenceWarning, stacklevel=3,
            )
        self.parameters_, self.fitted_ = parameters, fitted
        self._set_uncertainty_grams(grams)
        self._type_vectors = samples
        self.assignments_ = samples[:, 1:].copy()

    def _set_uncertainty_grams(self, grams):
        """``row_counts_`` and ``gram_`` of the last M-step's statistics (a
        length without rows: every model of it has none)."""
        counts, xtx = {}, {}
        for length, gram in grams.items():
            if gram is None:  # no model of this length has rows: uncertainty treats them as without a model
                b = self.features_.n_features(length)
                gram = (np.zeros(self._base**length), np.zeros((0, b, b)))
            counts[length], xtx[length] = gram
        self._set_uncertainty_statistics(counts, xtx)

    # ------------------------------------------------------ model assignment
    def _model_index(self, keys, type_sample, length):
        if length not in self.parameters_:
            return np.full(keys.shape[0], -1, dtype=np.int64)
        types = self._type_vectors[type_sample[:, None], keys]  # (R, length)
        model = types @ (self._base ** np.arange(length - 1, -1, -1))
        return np.where(self.fitted_[length][model], model, -1)

    # ------------------------------------------------------------------ I/O
    def _hyperparameters(self):
        return {
            "n_components": int(self.n_components), "ridge": float(self.ridge),
            "n_gibbs_samples": int(self.n_gibbs_samples), "max_iter": int(self.max_iter),
            "analytic_max_iter": int(self.analytic_max_iter), "tol": float(self.tol), "n_init": int(self.n_init),
            "covariance_prior": None if self.covariance_prior is None else float(self.covariance_prior),
            "covariance_floor": float(self.covariance_floor),
            "extra_features": bool(self.extra_features), "shrink_to_pooled": bool(self.shrink_to_pooled),
        }

    def _state_arrays(self):
        arrays = super()._state_arrays()
        for length, mask in self.fitted_.items():
            arrays[f"fitted_{length}"] = mask
        arrays["assignments"] = self.assignments_
        arrays["log_likelihood"] = np.asarray(self.log_likelihood_, dtype=float)
        arrays["analytic_log_likelihood"] = np.asarray(self.analytic_log_likelihood_, dtype=float)
        return arrays

    def restore(self, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        super().restore(arrays, meta)  # checks the hyperparameters too
        self._base = self.n_components + 1
        self.fitted_ = {}
        for length, params in self.parameters_.items():
            mask = stored_array(arrays, f"fitted_{length}", "bool")
            extra = 1 if length == 1 else 0
            if mask.shape != (self._base**length,) or params.n_models != mask.size + extra:
                raise ValueError(
                    f"fitted_{length} does not match the parameters: expected {self._base**length} flags "
                    f"((n_components + 1)^{length}) for the {self._base**length + extra} models of weights_{length}, "
                    f"got {mask.shape[0] if mask.ndim == 1 else mask.shape} flags and {params.n_models} models"
                )
            self.fitted_[length] = mask
        assignments = stored_array(arrays, "assignments", "int")
        n_objects = self._domain().n_factors - 1
        if (assignments.ndim != 2 or assignments.shape[0] < 1 or assignments.shape[1] != n_objects
                or assignments.min() < 1 or assignments.max() > self.n_components):
            raise ValueError(f"assignments must be (K, {n_objects}) types in 1..{self.n_components} with K >= 1, "
                             f"got shape {assignments.shape}"
                             + (f" and values {assignments.min()}..{assignments.max()}" if assignments.size else ""))
        self.assignments_ = assignments
        self._type_vectors = np.concatenate([np.zeros((assignments.shape[0], 1), dtype=np.int64), self.assignments_], 1)
        self.coassignment_ = (self.assignments_[:, :, None] == self.assignments_[:, None, :]).mean(axis=0)
        self.log_likelihood_ = list(map(float, stored_array(arrays, "log_likelihood", "float", ("n_iter",))))
        self.analytic_log_likelihood_ = list(map(float, stored_array(arrays, "analytic_log_likelihood", "float",
                                                                     ("analytic_n_iter",))))
        self.n_iter_ = len(self.log_likelihood_)
        self.analytic_n_iter_ = len(self.analytic_log_likelihood_)
        summary = meta.get("summary", {})
        if not isinstance(summary, dict) or not isinstance(summary.get("converged", False), bool):
            raise ValueError(f"summary must be a dict with converged true or false, got {repr(summary)[:80]}")
        self.converged_ = summary.get("converged", False)
        self._pooled = self.parameters_[1][np.array([self.parameters_[1].n_models - 1])]

    def _summary(self):
        return {"converged": bool(self.converged_), "n_iter": int(self.n_iter_),
                "log_likelihood": float(self.log_likelihood_[-1]) if self.log_likelihood_ else None}


def _update_rows(total, old, new, own):
    """Type sums after moving one object's statistics ``own`` from ``old`` to ``new``."""
    out = Statistics(total.xtx.copy(), total.xty.copy(), total.yty.copy(), total.count.copy())
    for name in ("xtx", "xty", "yty", "count"):
        getattr(out, name)[old] -= getattr(own, name)[0]
        getattr(out, name)[new] += getattr(own, name)[0]
    out.count[old] = max(out.count[old], 0.0)
    return out


def _parameter_change(old, old_fitted, new, new_fitted):
    """Largest relative change of W over the models fitted in both."""
    change = 0.0
    for length in new:
        both = np.flatnonzero(old_fitted[length] & new_fitted[length])
        if both.size == 0:
            continue
        before, after = old[length].weights[both], new[length].weights[both]
        change = max(change, float(np.abs(after - before).max() / max(np.abs(before).max(), 1e-12)))
    if any((old_fitted[length] != new_fitted[length]).any() for length in new):
        change = np.inf
    return change


def most_frequent_assignment(assignments: ArrayLike) -> np.ndarray:
    """The type vector that occurs most often among the stored type samples (the first of them on a tie).

    A real sample of the Gibbs chain, so its labels are consistent across
    objects (unlike a per-object mode).

    Parameters
    ----------
    assignments : int array of shape (K, n_objects)
        For example :attr:`MTFactors.assignments_`.

    Returns
    -------
    ndarray of shape (n_objects,)
    """
    assignments = np.asarray(assignments)
    if assignments.ndim != 2 or assignments.shape[0] < 1:
        raise ValueError(f"assignments must have shape (K, n_objects) with K >= 1, got {assignments.shape}")
    _, first, counts = np.unique(assignments, axis=0, return_index=True, return_counts=True)
    best = np.flatnonzero(counts == counts.max())
    return assignments[first[best].min()].copy()


def type_recovery(types: ArrayLike, object_types: ArrayLike) -> float:
    """How well recovered object types match the true ones: the adjusted Rand index (1 for the same grouping).

    Parameters
    ----------
    types : int array of shape (n_objects,)
        A type per object, e.g. :func:`most_frequent_assignment` of :attr:`MTFactors.assignments_`.
    object_types : int array of shape (n_objects + 1,)
        The true type of every factor, the agent first (a domain's or the
        data's ``object_types``); the agent's is left out.

    Returns
    -------
    float
        In [-1, 1]; labels need not match, only the grouping.
    """
    from sklearn.metrics import adjusted_rand_score

    types = np.asarray(types)
    object_types = np.asarray(object_types)
    if types.ndim != 1 or object_types.shape != (types.size + 1,):
        raise ValueError(f"types of shape (n_objects,) and object_types of shape (n_objects + 1,) (the agent "
                         f"first) expected, got shapes {types.shape} and {object_types.shape}")
    return float(adjusted_rand_score(object_types[1:], types))
