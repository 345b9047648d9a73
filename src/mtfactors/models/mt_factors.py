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

Rows are grouped by their factor tuple ``h`` (:mod:`~mtfactors.models.groups`):
all rows of a group share the model under every assignment, so the E-step
works on per-group log-likelihood tables. Everything here works through the
factor family (:mod:`~mtfactors.models.family`): the same EM fits the
paper's Gaussian and its multinomial factors. The state of one fit (its
blocks, the occurrences of every object, the pooled fallback) lives in a
local :class:`_EMData`, not on the model.
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Any

import numpy as np
import scipy.sparse
from numpy.typing import ArrayLike
from scipy.special import logsumexp
from sklearn.exceptions import ConvergenceWarning

from .._params import clone
from .._threads import single_threaded_blas
from .._validation import RandomState, check_choice, check_float, check_int, check_memory, check_random_state
from ..data import Transitions
from ..domain import FactoredDomain
from ._gibbs import SweepLayout, gibbs_sweeps, sweep_layout
from .base import FactoredModel, require_rows_alone
from .files import stored_array
from .groups import GroupBlock
from .hartigan import HartiganSearch
from .rows import reuse

#: The rows of the analytic start (``analytic_rows``).
ANALYTIC_ROWS = ("auto", "paper", "all")


@dataclasses.dataclass
class _EMData:
    """What one fit's EM works on (local to the fit): the grouped blocks by tuple length, where each factor occurs
    in them, the strides of the type-tuple index by length and the pooled fallback's parameters."""

    blocks: dict[int, GroupBlock]
    occurrences: dict[int, list[tuple[np.ndarray, np.ndarray]]]
    strides: dict[int, np.ndarray]
    pooled: Any
    layout: SweepLayout


def best_start(starts: list[tuple[np.ndarray, float]]) -> np.ndarray:
    """The types of the first start whose objective is the best to within ``1e-9`` of its size.

    Starts that end in one partition (often with the types' labels permuted) have objectives equal up to
    round-off; taking the strict maximum would let round-off choose among them (and the labels steer the Gibbs
    phase's draws), so the first of them is taken, whatever computed the objectives.
    """
    tied = tied_with_best([value for _, value in starts])
    return starts[int(np.argmax(tied))][0]


def tied_with_best(values: list[float]) -> np.ndarray:
    """Which objectives are the best to within ``1e-9`` of its size (bool, one per value)."""
    best = max(values)
    return np.asarray(values) >= best - 1e-9 * max(1.0, abs(best))


class MTFactors(FactoredModel):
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
    alpha : float, default 2.0
        The categorical family (domains whose learned numbers are
        categorical): the Dirichlet concentration of every model's prior.
        Ignored by the Gaussian family, as ``ridge`` and the covariance
        settings are by the categorical one.
    prior : {"pooled", "uniform", "prefix"}, default "pooled"
        The categorical family: the centre of every model's Dirichlet prior,
        the smoothed table of all rows of its tuple length, uniform, or the
        model of its type tuple without the last type (a hierarchical back-off).
    analytic_rows : {"auto", "paper", "all"}, default "auto"
        The rows of the analytic start. ``"paper"``: the rows ``I(f)`` of
        App. C (the object alone, with the agent only, the agent with it
        only), whose model depends on ``c_f`` alone. ``"all"`` (beyond the
        paper): also every other row of the object, each under a model of
        ``c_f`` alone (its partners' types ignored in the start only), for
        domains where objects are seldom alone or next to the agent (a game
        where every row has a partner). ``"auto"``: ``"paper"`` for the
        Gaussian family (the lake keeps the paper's start), ``"all"`` for the
        categorical one (``docs/discrete.md`` measures both).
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
    start_rows_ : {"paper", "all"}
        The rows the analytic start used (``analytic_rows`` resolved).
    n_iter_, analytic_n_iter_ : int
    converged_ : bool
    family_ : GaussianFamily or CategoricalFamily
        The factor family of the fit (from the domain's ``entry_kinds``).
    parameters_ : dict {length: GaussianParameters or CategoricalParameters}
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
                 extra_features: bool = False, shrink_to_pooled: bool = False, alpha: float = 2.0,
                 prior: str = "pooled", analytic_rows: str = "auto", random_state: RandomState = None,
                 initial_types: ArrayLike | None = None) -> None:
        super().__init__(domain, ridge=ridge, covariance_prior=covariance_prior, covariance_floor=covariance_floor,
                         extra_features=extra_features, shrink_to_pooled=shrink_to_pooled, alpha=alpha, prior=prior)
        self.n_components = n_components
        self.n_gibbs_samples = n_gibbs_samples
        self.max_iter = max_iter
        self.analytic_max_iter = analytic_max_iter
        self.tol = tol
        self.n_init = n_init
        self.analytic_rows = analytic_rows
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
        check_choice(self.analytic_rows, "analytic_rows", ANALYTIC_ROWS)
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
        base = int(self.n_components) + 1
        lengths = range(1, self.max_length_ + 1)
        n_bytes = sum(base**length * self.family_.model_bytes(length) for length in lengths)
        check_memory(n_bytes, f"MTFactors: n_components={self.n_components} on tuples of up to {self.max_length_} "
                     f"factors ({sum(base**length for length in lengths)} models, (C+1)^L per length L)",
                     "use fewer components")

    def _fit_models(self, transitions):
        """The two-phase EM (called by ``fit``)."""
        rng = check_random_state(self.random_state)
        domain = self._domain()
        n_factors = domain.n_factors
        family = self.family_
        self._base = self.n_components + 1

        def group_blocks():
            _, row_blocks = self._rows(transitions)
            return {length: GroupBlock(block, n_factors, family) for length, block in row_blocks.items()}

        blocks = reuse(transitions, domain, self._tag("mt-groups"), group_blocks)
        if not blocks:
            raise ValueError("transitions: no row has a learned model (every dependency tuple is empty)")
        if family.needs_rows_alone:
            require_rows_alone(blocks)
        strides = {length: self._base ** np.arange(length - 1, -1, -1) for length in blocks}
        # The pooled fallback: every row of a factor alone (and, where the family needs them, all rows by length).
        alone = None
        if 1 in blocks:
            one = blocks[1]
            alone = one.model_statistics(np.arange(one.n_groups), np.zeros(one.n_groups, dtype=np.int64),
                                         np.ones(one.n_groups), 1)
        by_length = {}
        if family.needs_length_statistics:
            by_length = {length: block.group_statistics().combine(np.ones((1, block.n_groups)))
                         for length, block in blocks.items()}
        pooled = family.fit_pooled(alone, by_length)
        occurrences = reuse(transitions, domain, self._tag("mt-occurrences"),
                            lambda: self._find_occurrences(blocks, n_factors))
        layout = sweep_layout({length: block.keys for length, block in blocks.items()}, occurrences, strides,
                              {length: self._base**length for length in blocks}, n_factors)
        fit = _EMData(blocks, occurrences, strides, pooled, layout)
        types = self._analytic_phase(fit, rng)
        self._gibbs_phase(fit, types, rng)
        self.coassignment_ = (self.assignments_[:, :, None] == self.assignments_[:, None, :]).mean(axis=0)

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
    def _m_step(self, fit, pairs):
        """MAP of every model from weighted (group, model) pairs.

        pairs : {length: (group, model, weight)} with weights summing to one
        per group and sample (the ``1/K`` of eq. 10).

        Returns ``(parameters, fitted, kept)``; ``kept`` {length: (count (M,)
        of every model, as fitted (0 without rows), the models with rows, the
        family's uncertainty statistics of those)}, or None for a length
        without rows: what :meth:`uncertainty` keeps of the last M-step.
        """
        family = self.family_
        parameters, fitted, kept = {}, {}, {}
        for length in range(1, self.max_length_ + 1):  # shortest first: a prefix model is fitted before its tuples
            n_models = self._base**length
            params = family.empty(n_models, length)
            has_rows = np.zeros(n_models, dtype=bool)
            kept[length] = None
            block = fit.blocks.get(length)
            if block is not None and length in pairs and pairs[length][0].size:
                group, model, weight = pairs[length]
                # The statistics of the models with pairs only (most of (C+1)^L have none): no zeros to fill
                # and copy; each model's sums are those of the full array's, bit for bit.
                used, compact = np.unique(model, return_inverse=True)
                stats = block.model_statistics(group, compact.ravel(), weight, used.size)
                has = stats.count > 1e-12
                if not has.all():
                    stats = stats[has]
                models = used[has]
                has_rows[models] = True
                count = np.zeros(n_models)
                count[models] = stats.count
                kept[length] = (count, models, family.uncertainty_statistics(stats))
                if models.size:
                    prefix = None
                    if family.uses_prefix and length > 1:  # model (t_1..t_L)'s prefix is (t_1..t_{L-1}): m // (C+1)
                        prefix = parameters[length - 1][models // self._base]
                    params = family.with_fitted(params, has_rows, family.fit(stats, length, prefix))
            if length == 1:
                params = family.concatenate([params, fit.pooled])
            parameters[length], fitted[length] = params, has_rows
        return parameters, fitted, kept

    def _pairs_from_samples(self, fit, samples):
        """(group, model, weight) of every block for type samples (K, F+1)."""
        pairs = {}
        n_samples = samples.shape[0]
        for length, block in fit.blocks.items():
            models = samples[:, block.keys] @ fit.strides[length]  # (K, G)
            n_models = self._base**length
            code = (np.arange(block.n_groups)[None, :] * n_models + models).ravel()
            unique, counts = np.unique(code, return_counts=True)
            pairs[length] = (unique // n_models, unique % n_models, counts / n_samples)
        return pairs

    # ------------------------------------------------------------ E-step
    def _tables(self, fit, parameters, fitted):
        """Effective log-likelihood tables (G, M) of every block, with the fallback."""
        return {length: self._effective_table(fit, block, length, parameters, fitted)
                for length, block in fit.blocks.items()}

    def _effective_table(self, fit, block, length, parameters, fitted):
        """The effective table (G, M) of one block: only the entries a type vector can select are computed.

        The agent's type is 0 and every object's is in 1..C, so a group reads only the models whose type is 0
        exactly where its tuple holds the agent: the groups are scored per such pattern on its models alone (the
        most common pattern on all groups at once, the others then on their own groups). The other entries
        are left as they come (never read).
        """
        n_models = self._base**length
        table = np.zeros((block.n_groups, n_models))
        agent = block.keys == 0
        pattern = agent @ (1 << np.arange(length))
        codes, counts = np.unique(pattern, return_counts=True)
        digits = (np.arange(n_models)[:, None] // self._base ** np.arange(length - 1, -1, -1)) % self._base
        for rank, code in enumerate(codes[np.argsort(-counts, kind="stable")]):
            at_agent = (code >> np.arange(length)) & 1 == 1
            columns = np.flatnonzero(np.all((digits == 0) == at_agent, axis=1))
            groups = None if rank == 0 else np.flatnonzero(pattern == code)
            part = self._table_columns(fit, block, length, parameters, fitted, columns, groups)
            if groups is None:
                table[:, columns] = part
            else:
                table[np.ix_(groups, columns)] = part
        return table

    def _table_columns(self, fit, block, length, parameters, fitted, columns, groups):
        """The effective table's ``columns`` (sorted models of ``length``) for ``groups`` (all when None):
        each fitted model's log-likelihood, the others' fallback to their prefix model (the pooled model at
        length 1)."""
        n_groups = block.n_groups if groups is None else groups.size
        out = np.empty((n_groups, columns.size))
        mask = fitted[length][columns]
        if mask.any():
            out[:, mask] = block.log_likelihood(parameters[length][columns[mask]], prefix_length=length,
                                                groups=groups)
        if not mask.all():
            if length == 1:
                out[:, ~mask] = block.log_likelihood(fit.pooled, prefix_length=1, groups=groups)
            else:
                prefixes, where = np.unique(columns[~mask] // self._base, return_inverse=True)
                shorter = self._table_columns(fit, block, length - 1, parameters, fitted, prefixes, groups)
                out[:, ~mask] = shorter[:, where.ravel()]
        return out

    def _complete_log_likelihood(self, fit, tables, types):
        total = 0.0
        for length, block in fit.blocks.items():
            models = types[block.keys] @ fit.strides[length]
            total += tables[length][np.arange(block.n_groups), models].sum()
        return total

    def _gibbs_e_step(self, fit, tables, types, rng):
        """K Gibbs sweeps (eq. 7) from ``types``; returns samples (K, F+1) and
        the mean complete log-likelihood of the samples."""
        uniform = rng.random((self.n_gibbs_samples, types.size - 1))
        samples = gibbs_sweeps(types, self.n_components, fit.layout, tables, uniform)
        mean_ll = np.mean([self._complete_log_likelihood(fit, tables, sample) for sample in samples])
        return samples, float(mean_ll)

    # ------------------------------------------------------ analytic phase
    def _role_statistics(self, fit):
        """Statistics of the rows I(f) of every object, by role (App. C).

        Returns ``(roles, agent)``: ``roles`` is a list of
        ``(length, model index by type (C,), statistics (n_objects, ...), has_rows (n_objects,))``
        for f alone ``(c)``, f affected by the agent ``(c, 0)`` and the agent
        affected by f ``(0, c)``; ``agent`` the statistics of the agent alone (or None).
        """
        n_objects = self._domain().n_factors - 1
        types = np.arange(1, self.n_components + 1)
        roles = []

        def per_object(block, mask, which):
            objects = block.keys[mask, which] - 1
            has = np.zeros(n_objects, dtype=bool)
            has[objects] = True
            return block.group_statistics(mask).scatter(objects, n_objects), has

        agent = None
        if 1 in fit.blocks:
            alone = fit.blocks[1]
            roles.append((1, types) + per_object(alone, alone.keys[:, 0] > 0, 0))
            agent_mask = alone.keys[:, 0] == 0
            agent = alone.group_statistics(agent_mask) if agent_mask.any() else None
        if 2 in fit.blocks:
            keys = fit.blocks[2].keys
            affected = (keys[:, 1] == 0) & (keys[:, 0] > 0)
            affecting = keys[:, 0] == 0
            if affected.any():
                roles.append((2, types * self._base) + per_object(fit.blocks[2], affected, 0))
            if affecting.any():
                roles.append((2, types) + per_object(fit.blocks[2], affecting, 1))
        if self.start_rows_ == "all":  # beyond the paper: every other row of an object, partners' types ignored
            for length, block in fit.blocks.items():
                keys = block.keys
                mask = keys[:, 0] > 0
                if length == 2:
                    mask &= keys[:, 1] > 0
                if length < 2 or not mask.any():
                    continue
                objects = keys[mask, 0] - 1
                indicator = scipy.sparse.csr_matrix((np.ones(objects.size), (objects, np.arange(objects.size))),
                                                    shape=(n_objects, objects.size))
                has = np.zeros(n_objects, dtype=bool)
                has[objects] = True
                roles.append((length, types, block.group_statistics(mask).combine(indicator), has))
        return roles, agent

    def _hartigan(self, roles, n_objects, rng):
        """A Hartigan start (:class:`~mtfactors.models.hartigan.HartiganSearch`): types (n_objects,) and objective."""
        search = HartiganSearch(self.family_, [(length, stats) for length, _, stats, _ in roles], n_objects,
                                self.n_components)
        return search.run(rng)

    def _analytic_phase(self, fit, rng):
        """EM on the rows I(f) (Sec. 4.4, App. C, eq. 4); returns MAP types (F+1,).

        Started from the best of ``n_init`` Hartigan runs (see
        :meth:`_hartigan`); then exact EM: the E-step is the mixture
        posterior of each object's type given its rows I(f) (eq. 4); the
        M-step the MAP of each role and type on the rows weighted by
        the posterior. Without any row I(f) (objects that never meet the
        agent alone), the types start at random and the Gibbs phase finds them.
        """
        family = self.family_
        n_factors = self._domain().n_factors
        n_objects = n_factors - 1
        c = self.n_components
        self.start_rows_ = (("paper" if family.name == "gaussian" else "all") if self.analytic_rows == "auto"
                            else self.analytic_rows)
        roles, agent = self._role_statistics(fit)
        if self.initial_types is not None:  # a warm start (beyond the paper)
            types = self._initial_types(n_objects)
        elif not roles:
            types = rng.integers(c, size=n_objects)
        else:
            starts = [self._hartigan(roles, n_objects, rng) for _ in range(self.n_init)]
            types = best_start(starts)
        agent_ll = 0.0
        if agent is not None:
            agent_ll = float(family.paired(agent, family.fit(agent, 1)).sum())
        q = np.eye(c)[types]
        history = []
        for _ in range(self.analytic_max_iter if roles else 0):
            ll = np.zeros((n_objects, c))
            for length, _, stats, has_rows in roles:  # M-step, then the E-step's table
                weighted = stats.combine(q.T)
                has = weighted.count > 1e-12
                table = np.full((n_objects, c), -np.inf)
                if has.any():
                    table[:, has] = family.table(stats, family.fit(weighted[has], length))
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
    def _gibbs_phase(self, fit, types, rng):
        samples = types[None, :]
        parameters, fitted, kept = self._m_step(fit, self._pairs_from_samples(fit, samples))
        self.log_likelihood_ = []
        self.converged_ = False
        for iteration in range(1, self.max_iter + 1):
            tables = self._tables(fit, parameters, fitted)
            samples, mean_ll = self._gibbs_e_step(fit, tables, samples[-1], rng)
            parameters_new, fitted_new, kept = self._m_step(fit, self._pairs_from_samples(fit, samples))
            self.log_likelihood_.append(mean_ll)
            change = self._parameter_change(parameters, fitted, parameters_new, fitted_new)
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
        self._set_kept_statistics(kept)
        self._type_vectors = samples
        self.assignments_ = samples[:, 1:].copy()

    def _parameter_change(self, old, old_fitted, new, new_fitted):
        """Largest change (the family's measure) over the models fitted in both; infinite when the set of
        fitted models changed."""
        change = 0.0
        for length in new:
            both = np.flatnonzero(old_fitted[length] & new_fitted[length])
            if both.size == 0:
                continue
            change = max(change, self.family_.parameter_change(old[length][both], new[length][both]))
        if any((old_fitted[length] != new_fitted[length]).any() for length in new):
            change = np.inf
        return change

    def _set_kept_statistics(self, kept):
        """``row_counts_`` (and the Gaussian ``gram_``, 0 for a model without rows) of the last M-step's
        statistics (a length without rows: every model of it has none)."""
        counts, grams = {}, {}
        for length, entry in kept.items():
            n_models = self._base**length
            if entry is None:  # no model of this length has rows: uncertainty treats them as without a model
                counts[length] = np.zeros(n_models)
                empty = self.family_.empty_uncertainty_statistics(length)
                if "gram" in empty:
                    grams[length] = empty["gram"]
                continue
            count, models, statistics = entry
            counts[length] = count
            if "gram" in statistics:
                gram = statistics["gram"]
                grams[length] = np.zeros((n_models,) + gram.shape[1:])
                grams[length][models] = gram
        self._set_uncertainty_statistics(counts, grams if grams else None)

    def with_assignments(self, assignments: ArrayLike) -> MTFactors:
        """A copy of this fitted model whose stored type samples are ``assignments`` (the same parameters): to
        predict as if the objects had other types (a newcomer's posterior draw, the true types).

        Parameters
        ----------
        assignments : int array of shape (K, n_objects), values in 1..n_components

        Returns
        -------
        MTFactors
        """
        self._check_fitted()
        n_objects = self._domain().n_factors - 1
        types = np.asarray(assignments)
        if (types.ndim != 2 or types.shape[0] < 1 or types.shape[1] != n_objects
                or not np.issubdtype(types.dtype, np.integer) or types.min() < 1 or types.max() > self.n_components):
            raise ValueError(f"assignments must be (K, {n_objects}) ints in 1..{self.n_components} with K >= 1, got "
                             f"shape {types.shape}, dtype {types.dtype}")
        copy = clone(self)
        copy.__dict__.update({name: value for name, value in self.__dict__.items() if name.endswith("_")
                              or name in ("_base", "_codes", "_default_lake")})
        copy.assignments_ = types.astype(np.int64)
        copy._type_vectors = np.concatenate([np.zeros((types.shape[0], 1), dtype=np.int64), copy.assignments_], 1)
        copy.coassignment_ = (copy.assignments_[:, :, None] == copy.assignments_[:, None, :]).mean(axis=0)
        return copy

    # ------------------------------------------------- a newcomer's type
    def type_posterior(self, transitions: Transitions, factor: int, prior: ArrayLike | None = None) -> np.ndarray:
        """The posterior over the type of object ``factor`` given its rows in ``transitions``, the fitted models and
        the other objects' stored type samples held fixed: the E-step of one object (eq. 4 for all its rows).

        Use it for a newcomer that takes the place of object ``factor`` (its rows only in ``transitions``, the
        others' types those the fit found) or for a second look at a member. Beyond the paper; any domain.

        Parameters
        ----------
        transitions : Transitions
            Of the model's domain; only the rows that involve ``factor`` (its own and those whose tuple holds
            it) count.
        factor : int
            The object, in ``1 .. n_factors - 1``.
        prior : array of shape (n_components,), optional
            ``P(c_f = t)`` for t = 1..C (normalised); uniform by default (the paper's prior).

        Returns
        -------
        ndarray of shape (n_components,)
            ``P(c_f = t | rows)`` for t = 1..C: ``prior(t) (1/K) sum_k P(rows | c_f = t, zeta_k of the others)``,
            normalised.
        """
        self._check_fitted()
        transitions = self._check_transitions(transitions)
        self._check_scale(transitions)
        n_objects = self._domain().n_factors - 1
        factor = check_int(factor, "factor", minimum=1, maximum=n_objects)
        c = int(self.n_components)
        if prior is None:
            log_prior = np.zeros(c)
        else:
            weights = np.asarray(prior, dtype=float)
            if weights.shape != (c,) or not np.all(np.isfinite(weights)) or weights.min() < 0 or weights.sum() <= 0:
                raise ValueError(f"prior must be {c} non-negative finite numbers (n_components) with a positive "
                                 f"sum, got {np.asarray(prior)!r}")
            with np.errstate(divide="ignore"):
                log_prior = np.log(weights / weights.sum())
        saved = self._type_vectors
        others = np.delete(saved, factor, axis=1)
        _, first, counts = np.unique(others, axis=0, return_index=True, return_counts=True)
        dependency, blocks = self._rows(transitions)
        n = transitions.n_samples
        log_likelihood = np.zeros((first.size, c))
        try:
            with single_threaded_blas():
                for t in range(c):
                    vectors = saved.copy()
                    vectors[:, factor] = t + 1
                    self._type_vectors = vectors
                    for row, k in enumerate(first.tolist()):
                        lengths, model = self._resolve(dependency, np.full(n, k))
                        for full_length, block in blocks.items():
                            involved = (block.keys == factor).any(axis=1)
                            used = lengths[block.sample, block.factor]
                            for length in np.unique(used[involved]).tolist():
                                rows = involved & (used == length)
                                data = self.family_.prefix_data(block.data[rows], full_length, length)
                                index = (block.sample[rows], block.factor[rows])
                                log_likelihood[row, t] += self.family_.row_log_density(
                                    data, self.parameters_[length], model[index]).sum()
        finally:
            self._type_vectors = saved
        share = np.log(counts / counts.sum())[:, None]
        log_posterior = logsumexp(log_likelihood + share, axis=0) + log_prior
        return np.exp(log_posterior - logsumexp(log_posterior))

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
            "n_components": int(self.n_components), "n_gibbs_samples": int(self.n_gibbs_samples),
            "max_iter": int(self.max_iter), "analytic_max_iter": int(self.analytic_max_iter), "tol": float(self.tol),
            "n_init": int(self.n_init), "analytic_rows": str(self.analytic_rows), **self._common_hyperparameters(),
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

    def _summary(self):
        return {"converged": bool(self.converged_), "n_iter": int(self.n_iter_),
                "log_likelihood": float(self.log_likelihood_[-1]) if self.log_likelihood_ else None}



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
