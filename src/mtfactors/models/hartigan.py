"""Hartigan's search: the start of MT-factors' analytic EM (hard types improved by single-object moves).

The objective is the classification log-likelihood: the rows ``I(f)`` of
each type's members under the type's own fit, summed over types and roles.
Each object in turn moves to the type that most increases it (its rows leave
the old type's fit and join the new one's), until no move improves it.
Unlike an EM step, a move accounts for the object's own weight in its type's
fit, so it escapes the fixed points where every object prefers the type it
is already in (with many parameters per type, the fit of a type explains its
own members best). It works for any factor family: it needs only the
family's statistics (``+``, ``-``, ``concatenate``, ``moved``), its ``fit`` and
its ``paired`` log-likelihood.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from typing import Any

import numpy as np

from . import _hartigan_kernel
from .family import FactorFamily


def own_log_likelihood(family: FactorFamily, stats: Any, length: int) -> np.ndarray:
    """Log-likelihood of each row set under its own fit (0 for a set without rows): shape (n_sets,)."""
    out = np.zeros(stats.count.shape[0])
    has = stats.count > 1e-12
    if has.any():
        out[has] = family.paired(stats[has], family.fit(stats[has], length))
    return out


class HartiganSearch:
    """One search over hard types of ``n_objects`` objects.

    Parameters
    ----------
    family : FactorFamily
    roles : sequence of (length, statistics of shape (n_objects, ...))
        The rows ``I(f)`` of every object by role (App. C).
    n_objects, n_components : int
    max_sweeps : int, default 50
    compiled : bool, default True
        Run the Gaussian family's search compiled (:mod:`._hartigan_kernel`: the same moves, the values to
        round-off). Other families always run the generic search.

    The value of "type t with object f added" (and of "f's type without f")
    changes only when type t's members change, so it is kept until then
    (a version number per type).
    """

    def __init__(self, family: FactorFamily, roles: Sequence[tuple[int, Any]], n_objects: int, n_components: int,
                 max_sweeps: int = 50, compiled: bool = True) -> None:
        self.family, self.roles = family, list(roles)
        self.compiled = bool(compiled)
        self.n_objects, self.n_components, self.max_sweeps = n_objects, n_components, max_sweeps
        lengths = [length for length, _ in self.roles]
        # roles of one tuple length have statistics of one shape: scored in one call
        self.batches = [[i for i, length in enumerate(lengths) if length == size] for size in sorted(set(lengths))]

    def run(self, rng: np.random.Generator) -> tuple[np.ndarray, float]:
        """Types (n_objects,) in 0..C-1 from a random start, and the objective at the end."""
        if self.compiled and getattr(self.family, "name", None) == "gaussian":
            state = rng.bit_generator.state
            result = self._run_compiled(rng)
            if result is not None:
                return result
            rng.bit_generator.state = state  # a factorisation failed: the same start, by the generic search
        return self._run_generic(rng)

    def _run_compiled(self, rng: np.random.Generator) -> tuple[np.ndarray, float] | None:
        """:meth:`run` with the sweeps in :func:`~._hartigan_kernel.hartigan_sweep` (None if a factorisation
        failed: the fit's own error handling then comes from the generic search)."""
        family: Any = self.family  # a GaussianFamily: its fit's settings
        c, n_objects = self.n_components, self.n_objects
        types = rng.integers(c, size=n_objects)
        one_hot = np.eye(c)[types].T
        sums = [stats.combine(one_hot) for _, stats in self.roles]
        owns = [stats for _, stats in self.roles]
        dim = owns[0].xty.shape[-1]
        prior_covariance = (np.zeros((dim, dim)) if family.prior_covariance is None
                            else np.ascontiguousarray(family.prior_covariance, dtype=np.float64))
        centre = [family.prior_weights.get(stats.n_features) for stats in owns]
        prior_weights = [np.zeros((stats.n_features, dim)) if w is None else np.ascontiguousarray(w, dtype=np.float64)
                         for stats, w in zip(owns, centre, strict=True)]
        prior, prior_index = _hartigan_kernel.pack([[w] for w in prior_weights])
        centred = np.array([w is not None for w in centre])
        settings = (float(family.ridge), float(family.covariance_floor), float(family.prior_count),
                    prior_covariance)
        sums_count = np.array([part.count for part in sums], dtype=float)
        values = np.zeros((len(owns), c))
        for r, part in enumerate(sums):
            values[r], ok = _hartigan_kernel.own_values(
                np.ascontiguousarray(part.xtx), np.ascontiguousarray(part.xty), np.ascontiguousarray(part.yty),
                sums_count[r], *settings, prior_weights[r], bool(centred[r]))
            if not ok:
                return None
        objective = values.sum(0)
        # one flat array per kind of statistics: one compiled signature whatever the number of roles
        packed_sums, sums_index = _hartigan_kernel.pack([[part.xtx, part.xty, part.yty] for part in sums])
        packed_owns, owns_index = _hartigan_kernel.pack([[part.xtx, part.xty, part.yty] for part in owns])
        batch_roles = np.array([index for batch in self.batches for index in batch], dtype=np.int64)
        batch_start = np.cumsum([0] + [len(batch) for batch in self.batches]).astype(np.int64)
        n_roles = len(owns)
        state = dict(
            version=np.zeros(c, dtype=np.int64), with_cache=np.zeros((n_objects, c)),
            with_roles=np.zeros((n_objects, c, n_roles)), with_version=np.full((n_objects, c), -1, dtype=np.int64),
            without_cache=np.zeros(n_objects), without_roles=np.zeros((n_objects, n_roles)),
            without_key=np.full((n_objects, 2), -1, dtype=np.int64))
        owns_count = np.array([part.count for part in owns], dtype=float)
        has_rows = np.ascontiguousarray((owns_count > 1e-12).T)
        for _ in range(self.max_sweeps):
            moved, ok = _hartigan_kernel.hartigan_sweep(
                rng.permutation(n_objects), types, packed_sums, sums_index, sums_count, packed_owns, owns_index,
                owns_count, has_rows, batch_roles, batch_start, values, objective, state["version"],
                state["with_cache"], state["with_roles"], state["with_version"], state["without_cache"],
                state["without_roles"], state["without_key"], *settings, prior, prior_index, centred,
                threading.current_thread() is threading.main_thread())
            if not ok:
                return None
            if not moved:
                break
        return types, float(objective.sum())

    def _run_generic(self, rng: np.random.Generator) -> tuple[np.ndarray, float]:
        """:meth:`run` for any family."""
        c, n_objects = self.n_components, self.n_objects
        types = rng.integers(c, size=n_objects)
        one_hot = np.eye(c)[types].T  # (C, n_objects)
        sums = [stats.combine(one_hot) for _, stats in self.roles]  # per role: (C, ...)
        owns = [[stats[np.array([f])] for f in range(n_objects)] for _, stats in self.roles]
        # f's rows in each role: a role without any keeps every type's value when f joins or leaves it
        has_rows = np.array([stats.count > 1e-12 for _, stats in self.roles]).T  # (n_objects, n_roles)
        values = np.array([own_log_likelihood(self.family, total, length)
                           for (length, _), total in zip(self.roles, sums, strict=True)])  # (n_roles, C)
        objective = values.sum(0)
        version = np.zeros(c, dtype=np.int64)
        with_cache = np.zeros((n_objects, c))
        with_roles = np.zeros((n_objects, c, len(self.roles)))
        with_version = np.full((n_objects, c), -1, dtype=np.int64)
        without_cache = np.zeros(n_objects)
        without_roles = np.zeros((n_objects, len(self.roles)))
        without_key = np.full((n_objects, 2), -1, dtype=np.int64)  # (type, its version)
        for _ in range(self.max_sweeps):
            moved = False
            for f in rng.permutation(n_objects):
                old = types[f]
                stale = np.flatnonzero(with_version[f] != version)
                stale = stale[stale != old]
                need_without = without_key[f, 0] != old or without_key[f, 1] != version[old]
                if stale.size or need_without:
                    with_f, without, by_role = self._trial(f, old, stale, need_without, sums, owns, values,
                                                           has_rows[f])
                    with_cache[f, stale] = with_f
                    with_roles[f, stale] = by_role[:, :stale.size].T
                    with_version[f, stale] = version[stale]
                    if need_without:
                        without_cache[f] = without
                        without_roles[f] = by_role[:, stale.size]
                        without_key[f] = old, version[old]
                with_f = with_cache[f].copy()
                without = without_cache[f]
                with_f[old] = objective[old]  # ...but it is already in its own
                gain = with_f + without - objective - objective[old]
                gain[old] = 0.0
                best = int(np.argmax(gain))
                if gain[best] > 1e-9 * max(1.0, abs(objective.sum())):
                    for index, total in enumerate(sums):
                        sums[index] = total.moved(old, best, owns[index][f])
                    objective[old], objective[best] = without, with_f[best]
                    values[:, old], values[:, best] = without_roles[f], with_roles[f, best]
                    types[f] = best
                    version[old] += 1
                    version[best] += 1
                    moved = True
            if not moved:
                break
        return types, float(objective.sum())

    def _trial(self, f, old, stale, need_without, sums, owns, values, has_rows):
        """The objective of the stale types with ``f`` added, and of ``f``'s type without it; and each role's
        part of them (n_roles, targets). A role in which ``f`` has no rows keeps its value (``values``, the
        current objective of every role and type): its statistics do not change."""
        with_f = np.zeros(stale.size)
        without = 0.0
        targets = stale.size + (1 if need_without else 0)
        columns = np.append(stale, old)[:targets]
        by_role = values[:, columns]  # (n_roles, targets), a copy
        for batch in self.batches:  # roles of one tuple length: one call
            fresh = [index for index in batch if has_rows[index]]
            if fresh:
                parts = []
                for index in fresh:
                    own, total = owns[index][f], sums[index]
                    statistics = type(total)
                    # f added to the stale types, and f removed from its own
                    parts.append(statistics.concatenate([total[stale] + own, total[[old]] - own])[:targets])
                trial = type(parts[0]).concatenate(parts)
                length = self.roles[batch[0]][0]
                by_role[fresh] = own_log_likelihood(self.family, trial, length).reshape(len(fresh), targets)
            value = by_role[batch].sum(0)
            with_f += value[:stale.size]
            if need_without:
                without += value[stale.size]
        return with_f, without, by_role
