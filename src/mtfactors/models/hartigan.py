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

from collections.abc import Sequence
from typing import Any

import numpy as np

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

    The value of "type t with object f added" (and of "f's type without f")
    changes only when type t's members change, so it is kept until then
    (a version number per type).
    """

    def __init__(self, family: FactorFamily, roles: Sequence[tuple[int, Any]], n_objects: int, n_components: int,
                 max_sweeps: int = 50) -> None:
        self.family, self.roles = family, list(roles)
        self.n_objects, self.n_components, self.max_sweeps = n_objects, n_components, max_sweeps
        lengths = [length for length, _ in self.roles]
        # roles of one tuple length have statistics of one shape: scored in one call
        self.batches = [[i for i, length in enumerate(lengths) if length == size] for size in sorted(set(lengths))]

    def run(self, rng: np.random.Generator) -> tuple[np.ndarray, float]:
        """Types (n_objects,) in 0..C-1 from a random start, and the objective at the end."""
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
