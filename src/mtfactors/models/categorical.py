"""The paper's multinomial factor model: a Dirichlet-smoothed table ``P(next value | discrete context)`` per model.

For a domain whose factors have discrete numbers (``entry_kinds`` with
``("categorical", V)`` items), each learned number ``e`` of a factor's next
state is drawn from a categorical distribution given the row's *context*
``k = ctx(x_h, a)``, independently of the other numbers given the context::

    P(x'_f | x_h, a, model m) = prod_e theta_{m, k, e}[x'_f[e]]

Statistics are counts ``n[k, s]`` (``s`` runs over the values of every
learned number, ``S = sum_e V_e`` slots), which add over rows, factors and
Gibbs samples as the Gaussian statistics do. The M-step is the posterior
mean under ``theta_{m,k,e} ~ Dir(alpha * pi_{k,e})``::

    theta_{m,k,e}[v] = (n_{m,k,e,v} + alpha * pi_{k,e}[v]) / (n_{m,k} + alpha)

(also the MAP under ``Dir(alpha * pi + 1)``, the paper's "MAP" with a shifted
prior). The prior centre ``pi`` is ``"pooled"`` (default: the smoothed table
of all rows of the tuple length, so rare contexts borrow from the
population), ``"uniform"`` (``1 / V_e``, the paper-like estimator) or
``"prefix"`` (the model of the tuple without its last factor, at the
projected context: a hierarchical back-off, down to the pooled centre for a
factor alone). The
E-step table is one matrix product ``counts (G, K S) @ log theta (K S, M)``.
The pooled fallback is the table of *all* rows, marginalised over the
dropped factors to the contexts of a factor alone (no rows of factors alone
are needed).

Sampling from given standard-normal noise ``eps`` keeps the
``transition_with_noise`` contract: ``x'_f[e]`` is the inverse CDF of
``theta_{m,k,e}`` at ``u = Phi(eps_e)``; a noise of exactly 0 (the lookahead's
``noise_scale = 0``) gives the mode.

Contexts (:class:`ContextMap`): by default the action and the categorical
numbers of the factors of the tuple, in a mixed radix whose last factor's
digits are the least significant, so that the context of a tuple's prefix is
an integer division. A domain may give its own (coarser) map as
``context_map`` (a :class:`ContextMap` subclass).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy.special import ndtr

from .._validation import check_memory
from ..data import Transitions
from .family import CATEGORICAL
from .files import stored_array
from .rows import RowBlock

#: The forms of the categorical prior centre ``pi``.
PRIORS = ("pooled", "uniform", "prefix")


class ContextMap:
    """The discrete context ``k = ctx(x_h, a)`` of a row, and the projection of contexts onto a tuple's prefix.

    Parameters
    ----------
    entry_kinds : tuple
        The domain's kinds of a factor's numbers (:func:`~mtfactors.models.family.entry_kinds`).
    n_actions : int
        The action is the context's first (most significant) digit.

    Subclasses (a domain's own ``context_map``) override :meth:`n_contexts`,
    :meth:`encode` and :meth:`project`; the projection of a prefix must be a
    function of the full context.
    """

    def __init__(self, entry_kinds: Sequence[Any], n_actions: int) -> None:
        self.entry_kinds = tuple(entry_kinds)
        self.n_actions = int(n_actions)
        self.entries = np.array([i for i, kind in enumerate(self.entry_kinds) if isinstance(kind, tuple)
                                 and kind[0] == CATEGORICAL], dtype=np.int64)
        self.sizes = np.array([self.entry_kinds[i][1] for i in self.entries], dtype=np.int64)
        self.per_factor = int(np.prod(self.sizes))

    def n_contexts(self, length: int) -> int:
        """The number of contexts of a tuple of ``length`` factors."""
        return self.n_actions * self.per_factor**length

    def encode(self, x_h: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Context code of every row: x_h (R, length, D), actions (R,) -> int array (R,) in [0, n_contexts)."""
        code = np.asarray(actions, dtype=np.int64).copy()
        for position in range(x_h.shape[1]):
            for entry, size in zip(self.entries.tolist(), self.sizes.tolist(), strict=True):
                code = code * size + x_h[:, position, entry].astype(np.int64)
        return code

    def project(self, length: int, prefix_length: int) -> np.ndarray:
        """The context of the first ``prefix_length`` factors of every context of ``length``: int array
        (n_contexts(length),)."""
        return np.arange(self.n_contexts(length)) // self.per_factor ** (length - prefix_length)

    def describe(self) -> dict[str, Any]:
        """What a model file records of the map (checked against the domain's at load)."""
        return {"n_contexts": [self.n_contexts(length) for length in (1, 2, 3)]}


@dataclasses.dataclass
class CategoricalRows:
    """Rows of the categorical family: context ``context`` (R,) among ``n_contexts``, and the slot of every learned
    value ``slots`` (R, E) (None for rows without next states)."""

    context: np.ndarray
    slots: np.ndarray | None
    n_contexts: int

    def __getitem__(self, index: Any) -> CategoricalRows:
        return CategoricalRows(self.context[index], None if self.slots is None else self.slots[index], self.n_contexts)


@dataclasses.dataclass
class CountStatistics:
    """Counts of one or many row sets (leading axis).

    Attributes
    ----------
    counts : ndarray of shape (..., K, S)
        Weighted number of rows in context ``k`` with value slot ``s``.
    count : ndarray of shape (...)
        Weighted number of rows.
    """

    counts: np.ndarray
    count: np.ndarray

    def __getitem__(self, index: Any) -> CountStatistics:
        return CountStatistics(self.counts[index], self.count[index])

    def __add__(self, other: CountStatistics) -> CountStatistics:
        return CountStatistics(self.counts + other.counts, self.count + other.count)

    def __sub__(self, other: CountStatistics) -> CountStatistics:
        return CountStatistics(np.maximum(self.counts - other.counts, 0.0), np.maximum(self.count - other.count, 0.0))

    def combine(self, weights: Any) -> CountStatistics:
        """``weights (M, G)`` (dense or scipy.sparse) @ statistics ``(G, ...)``."""
        g, m = self.count.shape[0], weights.shape[0]
        return CountStatistics(np.asarray(weights @ self.counts.reshape(g, -1)).reshape((m,) + self.counts.shape[1:]),
                               np.asarray(weights @ self.count).reshape(m))

    def scatter(self, index: np.ndarray, size: int) -> CountStatistics:
        out = CountStatistics(np.zeros((size,) + self.counts.shape[1:]), np.zeros(size))
        out.counts[index], out.count[index] = self.counts, self.count
        return out

    def moved(self, old: int, new: int, own: CountStatistics) -> CountStatistics:
        """These sums after one row set ``own`` (leading axis 1) moves from set ``old`` to ``new``."""
        out = CountStatistics(self.counts.copy(), self.count.copy())
        out.counts[old] = np.maximum(out.counts[old] - own.counts[0], 0.0)
        out.counts[new] += own.counts[0]
        out.count[old] = max(out.count[old] - own.count[0], 0.0)
        out.count[new] += own.count[0]
        return out

    @staticmethod
    def concatenate(parts: Sequence[CountStatistics]) -> CountStatistics:
        return CountStatistics(np.concatenate([p.counts for p in parts]), np.concatenate([p.count for p in parts]))


@dataclasses.dataclass
class CategoricalParameters:
    """Fitted categorical models, batched over a leading model axis.

    Attributes
    ----------
    counts : ndarray of shape (M, K, S)
        The (weighted) counts the model was fitted on.
    centre : ndarray of shape (M, K, S)
        The prior centre ``pi`` (each entry's slots sum to 1).
    alpha : float
    theta : ndarray of shape (M, K, S)
        ``(counts + alpha centre) / (n_k + alpha)``: each entry's slots sum to 1.
    log_theta : ndarray of shape (M, K, S)
    total : ndarray of shape (M, K)
        Rows behind each context (``n_k``).
    """

    counts: np.ndarray
    centre: np.ndarray
    alpha: float
    theta: np.ndarray
    log_theta: np.ndarray
    total: np.ndarray

    @classmethod
    def from_counts(cls, counts: np.ndarray, centre: np.ndarray, alpha: float, first_entry: slice
                    ) -> CategoricalParameters:
        total = counts[..., first_entry].sum(-1)
        with np.errstate(divide="ignore", invalid="ignore"):
            theta = (counts + alpha * centre) / (total[..., None] + alpha)
            log_theta = np.log(theta)
        return cls(counts, centre, float(alpha), theta, log_theta, total)

    def __getitem__(self, index: Any) -> CategoricalParameters:
        return CategoricalParameters(self.counts[index], self.centre[index], self.alpha, self.theta[index],
                                     self.log_theta[index], self.total[index])

    @property
    def n_models(self) -> int:
        return self.counts.shape[0]

    def problems(self) -> list[str]:
        bad = [name for name in ("counts", "centre", "theta") if not np.all(np.isfinite(getattr(self, name)))]
        return [f"{name} not finite" for name in bad]

    @staticmethod
    def concatenate(parts: Sequence[CategoricalParameters]) -> CategoricalParameters:
        def joined(name: str) -> np.ndarray:
            return np.concatenate([getattr(part, name) for part in parts])

        return CategoricalParameters(joined("counts"), joined("centre"), parts[0].alpha, joined("theta"),
                                     joined("log_theta"), joined("total"))


class CategoricalFamily:
    """The categorical (multinomial) factor family of one fit.

    Parameters
    ----------
    entry_kinds : tuple
        The domain's kinds (at least one categorical, no real number).
    n_actions : int
    alpha : float
        Dirichlet concentration, > 0.
    prior : {"pooled", "uniform", "prefix"}
        The centre ``pi`` of every model's Dirichlet prior.
    context_map : ContextMap, optional
        The domain's own map; :class:`ContextMap` of the kinds by default.
    """

    name = "categorical"
    needs_rows_alone = False
    samples_empty_rows = True
    #: :meth:`fit_pooled` marginalises all rows of every length.
    needs_length_statistics = True

    def __init__(self, entry_kinds: Sequence[Any], n_actions: int, alpha: float, prior: str,
                 context_map: ContextMap | None = None) -> None:
        default = ContextMap(entry_kinds, n_actions)  # the numbers learned and their sizes, whatever the contexts
        self.contexts = default if context_map is None else context_map
        self.entries, self.sizes = default.entries, default.sizes
        self.offsets = np.r_[0, np.cumsum(self.sizes)[:-1]].astype(np.int64)
        self.n_slots = int(self.sizes.sum())
        self.factor_dim = len(tuple(entry_kinds))
        self.alpha, self.prior = float(alpha), str(prior)
        self.first_entry = slice(0, int(self.sizes[0]))
        self.centres: dict[int, np.ndarray] = {}
        # slot s belongs to entry entry_of_slot[s]
        self.entry_of_slot = np.repeat(np.arange(self.sizes.size), self.sizes)

    @property
    def categorical_part(self) -> CategoricalFamily:
        """This family (the part that models the categorical numbers)."""
        return self

    # ------------------------------------------------------------------- rows
    def row_data(self, block: RowBlock) -> CategoricalRows:
        context = self.contexts.encode(block.x_h, block.actions)
        slots = None
        if block.next_states is not None:
            slots = block.next_states[:, self.entries].astype(np.int64) + self.offsets
        return CategoricalRows(context, slots, self.contexts.n_contexts(block.length))

    def block_statistics(self, block: RowBlock, group: np.ndarray, n_groups: int) -> CountStatistics:
        return self.statistics(block.data, group, n_groups)

    #: A table per set is as small as the set's rows allow: the sets of ST-factors are plain statistics.
    set_statistics = block_statistics

    def statistics(self, data: CategoricalRows, group: np.ndarray, n_groups: int,
                   weight: np.ndarray | None = None) -> CountStatistics:
        if data.slots is None:
            raise ValueError("statistics need rows with next states")
        k, s = data.n_contexts, self.n_slots
        cell = (group.astype(np.int64) * k + data.context) * s
        size = n_groups * k * s
        counts = np.zeros(size)
        for column in range(data.slots.shape[1]):
            counts += np.bincount(cell + data.slots[:, column], weights=weight, minlength=size)
        count = np.bincount(group, weights=weight, minlength=n_groups).astype(float)
        return CountStatistics(counts.reshape(n_groups, k, s), count)

    def prefers_rows(self, n_groups: int, n_rows: int, length: int) -> bool:
        return False

    def prefix_data(self, data: CategoricalRows, length: int, prefix_length: int) -> CategoricalRows:
        if prefix_length >= length:
            return data
        return CategoricalRows(self._projection(length, prefix_length)[data.context], data.slots,
                               self.contexts.n_contexts(prefix_length))

    def prefix_statistics(self, stats: CountStatistics, length: int, prefix_length: int) -> CountStatistics:
        if prefix_length >= length:
            return stats
        projection = self._projection(length, prefix_length)
        n_prefix = self.contexts.n_contexts(prefix_length)
        g = stats.count.shape[0]
        ratio = projection.size // n_prefix
        if projection.size == n_prefix * ratio and np.array_equal(projection, np.arange(projection.size) // ratio):
            counts = stats.counts.reshape(g, n_prefix, ratio, self.n_slots).sum(2)
        else:
            by_context = np.zeros((n_prefix, g, self.n_slots))
            np.add.at(by_context, projection, np.swapaxes(stats.counts, 0, 1))
            counts = np.swapaxes(by_context, 0, 1)
        return CountStatistics(counts, stats.count)

    @functools.lru_cache(maxsize=16)  # noqa: B019  (bounded; keyed on a family that never changes its map)
    def _projection(self, length: int, prefix_length: int) -> np.ndarray:
        projection = np.asarray(self.contexts.project(length, prefix_length), dtype=np.int64)
        if projection.shape != (self.contexts.n_contexts(length),) or (projection.size and (
                projection.min() < 0 or projection.max() >= self.contexts.n_contexts(prefix_length))):
            raise ValueError(f"context_map.project({length}, {prefix_length}) must give a context of "
                             f"{prefix_length} factors for each of the {self.contexts.n_contexts(length)} contexts")
        return projection

    # -------------------------------------------------------------------- fit
    def uniform(self, length: int) -> np.ndarray:
        """The uniform centre of every context of ``length``: (K, S)."""
        row = 1.0 / self.sizes[self.entry_of_slot]
        return np.broadcast_to(row, (self.contexts.n_contexts(length), self.n_slots))

    def smoothed(self, counts: np.ndarray, centre: np.ndarray) -> np.ndarray:
        """``(counts + alpha centre) / (n_k + alpha)`` of counts (..., K, S)."""
        total = counts[..., self.first_entry].sum(-1)
        return (counts + self.alpha * centre) / (total[..., None] + self.alpha)

    def fit_pooled(self, alone: CountStatistics | None, by_length: Mapping[int, CountStatistics]
                   ) -> CategoricalParameters:
        """The pooled fallback: all rows of every length marginalised to the contexts of a factor alone,
        smoothed toward uniform; with ``prior="pooled"`` each length's centre is the smoothed table of all
        rows of that length."""
        pooled = np.zeros((1, self.contexts.n_contexts(1), self.n_slots))
        self.centres = {}
        for length, stats in by_length.items():
            pooled += self.prefix_statistics(stats, length, 1).counts
            if self.prior != "uniform":
                self.centres[length] = self.smoothed(stats.counts[0], self.uniform(length))
        return CategoricalParameters.from_counts(pooled, self.uniform(1)[None].copy(), self.alpha, self.first_entry)

    def centre(self, length: int) -> np.ndarray:
        """The prior centre of every model of ``length``: (K, S)."""
        centre = self.centres.get(length)
        return self.uniform(length) if centre is None else centre

    @property
    def uses_prefix(self) -> bool:
        """Whether :meth:`fit` takes each model's prefix model (``prior="prefix"``)."""
        return self.prior == "prefix"

    def fit(self, stats: CountStatistics, length: int, prefix: CategoricalParameters | None = None
            ) -> CategoricalParameters:
        """The posterior mean of every model in ``stats`` (closed form); with ``prior="prefix"``, ``prefix`` holds
        each model's prefix model (tuples of ``length - 1``), whose probabilities are its centre."""
        if self.uses_prefix and prefix is not None and length > 1:
            centre = prefix.theta[:, self._projection(length, length - 1)]
        else:
            centre = np.broadcast_to(self.centre(length), stats.counts.shape).copy()
        return CategoricalParameters.from_counts(stats.counts, centre, self.alpha, self.first_entry)

    def empty(self, n_models: int, length: int) -> CategoricalParameters:
        shape = (n_models, self.contexts.n_contexts(length), self.n_slots)
        return CategoricalParameters.from_counts(np.zeros(shape), np.broadcast_to(self.centre(length), shape).copy(),
                                                 self.alpha, self.first_entry)

    def with_fitted(self, empty: CategoricalParameters, fitted: np.ndarray, fit: CategoricalParameters
                    ) -> CategoricalParameters:
        counts, centre = empty.counts.copy(), empty.centre.copy()
        counts[fitted], centre[fitted] = fit.counts, fit.centre
        return CategoricalParameters.from_counts(counts, centre, self.alpha, self.first_entry)

    @staticmethod
    def concatenate(parts: list[CategoricalParameters]) -> CategoricalParameters:
        return CategoricalParameters.concatenate(parts)

    # ---------------------------------------------------------------- scoring
    def table(self, stats: CountStatistics, params: CategoricalParameters) -> np.ndarray:
        g, m = stats.count.shape[0], params.n_models
        log_theta = np.where(params.theta > 0, params.log_theta, 0.0)  # a zero-probability slot has no count
        return stats.counts.reshape(g, -1) @ log_theta.reshape(m, -1).T

    def row_table(self, data: CategoricalRows, params: CategoricalParameters) -> np.ndarray:
        if data.slots is None:
            raise ValueError("scoring needs rows with next states")
        return params.log_theta[:, data.context[:, None], data.slots].sum(-1).T

    def paired(self, stats: CountStatistics, params: CategoricalParameters) -> np.ndarray:
        log_theta = np.where(params.theta > 0, params.log_theta, 0.0)
        return np.einsum("mks,mks->m", stats.counts, log_theta)

    def row_log_density(self, data: CategoricalRows, params: CategoricalParameters, model: np.ndarray
                        ) -> np.ndarray:
        if data.slots is None:
            raise ValueError("scoring needs rows with next states")
        return params.log_theta[model[:, None], data.context[:, None], data.slots].sum(-1)

    def parameter_change(self, old: CategoricalParameters, new: CategoricalParameters) -> float:
        """Largest change of a probability."""
        return float(np.abs(new.theta - old.theta).max()) if new.theta.size else 0.0

    # --------------------------------------------------------------- sampling
    def _draw(self, theta_rows: np.ndarray, noise: np.ndarray) -> np.ndarray:
        """Values (R, E) from per-row probabilities (R, S) and standard-normal noise (R, E): the inverse CDF at
        ``Phi(noise)``, the mode where the noise is exactly 0."""
        out = np.empty(noise.shape)
        u = ndtr(noise)
        for column, (offset, size) in enumerate(zip(self.offsets.tolist(), self.sizes.tolist(), strict=True)):
            p = theta_rows[:, offset:offset + size]
            value = np.minimum((np.cumsum(p, axis=1) < u[:, column:column + 1]).sum(1), size - 1)
            out[:, column] = np.where(noise[:, column] == 0.0, np.argmax(p, axis=1), value)
        return out

    def sample(self, states: np.ndarray, actions: np.ndarray, dependency: np.ndarray, lengths: np.ndarray,
               model: np.ndarray, noise: np.ndarray, parameters: Mapping[int, CategoricalParameters]) -> np.ndarray:
        """Next states (N, F, D) of every row of length >= 1 (the other numbers as in ``states``)."""
        out = states.copy()
        for length in np.unique(lengths).tolist():
            if length == 0:
                continue
            sample, factor = np.nonzero(lengths == length)
            keys = dependency[sample, factor, :length]
            context = self.contexts.encode(states[sample[:, None], keys], actions[sample])
            theta = parameters[length].theta[model[sample, factor], context]
            drawn = self._draw(theta, noise[sample, factor][:, self.entries])
            out[sample[:, None], factor[:, None], self.entries[None, :]] = drawn
        return out

    def sample_alone(self, x: np.ndarray, actions: np.ndarray, params: CategoricalParameters, model: np.ndarray,
                     noise: np.ndarray) -> np.ndarray:
        out = x[:, 0].copy()
        theta = params.theta[model, self.contexts.encode(x, actions)]
        out[:, self.entries] = self._draw(theta, noise[:, self.entries])
        return out

    def mean_change(self, block: RowBlock, params: CategoricalParameters, model: np.ndarray) -> np.ndarray:
        """The mean change of each row: the expected value of every learned number minus its value now (0 for the
        other numbers)."""
        out = np.zeros(block.x_h[:, 0].shape)
        theta = params.theta[model, block.data.context]
        for column, (offset, size) in enumerate(zip(self.offsets.tolist(), self.sizes.tolist(), strict=True)):
            entry = self.entries[column]
            out[:, entry] = theta[:, offset:offset + size] @ np.arange(size, dtype=float) - block.x_h[:, 0, entry]
        return out

    # ------------------------------------------------------------ uncertainty
    #: Both forms come from the parameters' counts (kept in model files too).
    uncertainty_needs: dict[str, str] = {}

    def row_uncertainty(self, kind: str, block: RowBlock, params: CategoricalParameters | None, model: np.ndarray,
                        inputs: dict[str, Any]) -> np.ndarray:
        """``kind="count"``: ``1 / sqrt(n_{m,k} + 1)`` with the rows behind the model in the row's context;
        ``"variance"``: :meth:`variance`."""
        if params is None:
            model = np.full(model.shape, -1)
            params = self.empty(0, block.length)
        if kind == "count":
            return 1.0 / np.sqrt(self.context_counts(block, params, model) + 1.0)
        return self.variance(block, params, model)

    def uncertainty_statistics(self, stats: CountStatistics) -> dict[str, np.ndarray]:
        return {}

    def empty_uncertainty_statistics(self, length: int) -> dict[str, np.ndarray]:
        return {}

    def context_counts(self, block: RowBlock, params: CategoricalParameters, model: np.ndarray) -> np.ndarray:
        """``n_{m,k}``: the rows behind each row's model in its context (0 without a model)."""
        if params.n_models == 0:
            return np.zeros(model.shape)
        return np.where(model >= 0, params.total[np.maximum(model, 0), block.data.context], 0.0)

    def variance(self, block: RowBlock, params: CategoricalParameters, model: np.ndarray) -> np.ndarray:
        """The Dirichlet posterior variance of the row's probabilities, summed over values and learned numbers:
        ``sum_e (1 - sum_v theta_v^2) / (n_k + alpha + 1)`` (a model without rows: its prior's)."""
        context = block.data.context
        out = np.empty(model.shape)
        has = model >= 0
        if has.any():
            theta = params.theta[model[has], context[has]]
            n = params.total[model[has], context[has]]
            spread = sum(1.0 - (theta[:, o:o + v] ** 2).sum(1)
                         for o, v in zip(self.offsets.tolist(), self.sizes.tolist(), strict=True))
            out[has] = spread / (n + self.alpha + 1.0)
        if not has.all():
            out[~has] = float(np.sum(1.0 - 1.0 / self.sizes)) / (self.alpha + 1.0)
        return out

    # ------------------------------------------------------------ data checks
    def check_data(self, transitions: Transitions, name: str = "transitions") -> None:
        """Refuse data whose categorical numbers are not integers in ``[0, V)``."""
        self.check_states(transitions.states, f"{name}.states")
        self.check_states(transitions.next_states, f"{name}.next_states")

    def check_states(self, states: np.ndarray, name: str = "states") -> None:
        """Refuse states (..., D) whose categorical numbers are not integers in ``[0, V)``, naming the first."""
        values = states[..., self.entries]
        bad = (values != np.round(values)) | (values < 0) | (values >= self.sizes)
        if bad.any():
            where = tuple(int(i) for i in np.argwhere(bad)[0])
            entry = int(self.entries[where[-1]])
            index = ", ".join(map(str, where[:-1] + (entry,)))
            raise ValueError(f"{name}[{index}] must be a category in 0..{self.sizes[where[-1]] - 1} "
                             f"(entry_kinds[{entry}] is categorical), got {states[where[:-1] + (entry,)]!r}")

    def model_bytes(self, length: int) -> int:
        """Bytes of one model's arrays (counts, centre, theta, log theta) of tuple ``length``."""
        return 8 * 4 * self.contexts.n_contexts(length) * self.n_slots

    def check_memory(self, n_models: int, length: int, what: str, remedy: str) -> None:
        check_memory(n_models * self.model_bytes(length), what, remedy)

    def problems(self, params: CategoricalParameters) -> list[str]:
        return params.problems()

    # ------------------------------------------------------------------ files
    def to_arrays(self, parameters: Mapping[int, CategoricalParameters]) -> dict[str, np.ndarray]:
        arrays = {}
        for length, params in parameters.items():
            arrays[f"counts_{length}"] = params.counts
            arrays[f"centre_{length}"] = params.centre
        return arrays

    def from_arrays(self, arrays: Mapping[str, np.ndarray], lengths: list[int]) -> dict[int, CategoricalParameters]:
        """The parameters of a model file, checked: counts finite and >= 0, centres on the simplex, shapes of the
        domain's context map.

        Raises
        ------
        ValueError
            Naming the array.
        """
        out = {}
        for length in lengths:
            k = self.contexts.n_contexts(length)
            counts = stored_array(arrays, f"counts_{length}", "float", ("n_models", k, self.n_slots))
            if counts.shape[0] < 1:
                raise ValueError(f"counts_{length} must hold at least one model, got shape {counts.shape}")
            centre = stored_array(arrays, f"centre_{length}", "float", counts.shape)
            if not np.all(np.isfinite(counts)) or counts.size and counts.min() < 0:
                raise ValueError(f"counts_{length} must be finite and >= 0")
            if not np.all(np.isfinite(centre)) or centre.size and centre.min() < 0:
                raise ValueError(f"centre_{length} must be finite and >= 0")
            for offset, size in zip(self.offsets.tolist(), self.sizes.tolist(), strict=True):
                sums = centre[..., offset:offset + size].sum(-1)
                if not np.allclose(sums, 1.0, atol=1e-9):
                    raise ValueError(f"centre_{length} must sum to 1 over the values of every categorical number")
                totals = counts[..., offset:offset + size].sum(-1)
                if not np.allclose(totals, counts[..., self.first_entry].sum(-1), rtol=1e-9, atol=1e-9):
                    raise ValueError(f"counts_{length} must count every row once per categorical number")
            out[length] = CategoricalParameters.from_counts(counts, centre, self.alpha, self.first_entry)
        return out


def check_alpha(alpha: Any) -> float:
    """``alpha`` checked: a finite number > 0."""
    if isinstance(alpha, bool) or not isinstance(alpha, (int, float, np.integer, np.floating)) or not (
            math.isfinite(float(alpha)) and float(alpha) > 0):
        raise ValueError(f"alpha must be a finite number > 0 (the Dirichlet concentration), got {alpha!r}")
    return float(alpha)
