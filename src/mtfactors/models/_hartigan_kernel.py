"""Hartigan's search for the Gaussian family as a numba kernel, beside the family-generic search it is tested
against (:class:`~mtfactors.models.hartigan.HartiganSearch`).

The search itself is sequential (each object's move depends on the moves before it), so the reference pays
numpy's call overhead for every try of a move: a few hundred microseconds, whatever the size of the statistics.
With many objects the tries are many (every object, after every change of a type it could join) and that
overhead is the whole cost of an MT fit. Here one sweep over the objects runs compiled: a try refits the
Gaussian of each role of the candidate type with the object's statistics added (or removed) by a Cholesky
factorisation, the ridge MAP of :func:`~mtfactors.gaussian.fit_ridge` with its covariance prior, floor and
pooled centre, and scores it by the log-likelihood of the type's own rows
(:func:`~mtfactors.gaussian.log_likelihood_paired`). The moves, the caches and the order in which the values add
are the reference's; the values agree with it to round-off (Cholesky instead of LAPACK's LU), so the two make
the same moves except where two moves' gains tie to round-off.
"""

from __future__ import annotations

import math

import numba
import numpy as np

_LOG_2PI = math.log(2.0 * math.pi)


@numba.njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def _cholesky(a: np.ndarray) -> bool:
    """Lower Cholesky factor of the symmetric ``a`` (n, n), in place (the upper triangle is left as it was);
    False when ``a`` is not positive definite to working precision."""
    n = a.shape[0]
    for j in range(n):
        s = a[j, j]
        for k in range(j):
            s -= a[j, k] * a[j, k]
        if not s > 0.0 or not math.isfinite(s):
            return False
        d = math.sqrt(s)
        a[j, j] = d
        for i in range(j + 1, n):
            t = a[i, j]
            for k in range(j):
                t -= a[i, k] * a[j, k]
            a[i, j] = t / d
    return True


@numba.njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def _solve_cholesky(lower: np.ndarray, rhs: np.ndarray) -> None:
    """Solve ``L L^T x = rhs`` (n, m) in place, ``L`` the lower triangle of ``lower`` (n, n), column by column."""
    n = lower.shape[0]
    for e in range(rhs.shape[1]):
        for i in range(n):
            t = rhs[i, e]
            for k in range(i):
                t -= lower[i, k] * rhs[k, e]
            rhs[i, e] = t / lower[i, i]
        for i in range(n - 1, -1, -1):
            t = rhs[i, e]
            for k in range(i + 1, n):
                t -= lower[k, i] * rhs[k, e]
            rhs[i, e] = t / lower[i, i]


@numba.njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def _own_log_likelihood(xtx, xty, yty, count, ridge, floor, prior_count, prior_covariance, prior_weights,
                        centred):
    """Log-likelihood of a row set's rows under the ridge MAP fitted on them (0 for a set without rows), and
    whether every factorisation succeeded.

    ``xtx`` (B, B), ``xty`` (B, D), ``yty`` (D, D): the set's statistics; the settings those of
    :func:`~mtfactors.gaussian.fit_ridge` (``prior_weights`` (B, D) used when ``centred``).
    """
    if not count > 1e-12:
        return 0.0, True
    b, d = xty.shape
    lhs = xtx.copy()
    shift = ridge
    if ridge == 0.0:
        trace = 0.0
        for i in range(b):
            trace += xtx[i, i]
        shift = 1e-10 * max(trace, 1.0)
    for i in range(b):
        lhs[i, i] += shift
    if not _cholesky(lhs):
        return 0.0, False
    weights = xty.copy()
    if centred:
        for i in range(b):
            for e in range(d):
                weights[i, e] += ridge * prior_weights[i, e]
    rhs = weights.copy()
    _solve_cholesky(lhs, weights)
    # rss = yty - cross - cross^T + W^T xtx W with cross = xty^T W, and xtx W = rhs - shift W (A W = rhs)
    rss = yty.copy()
    for e in range(d):
        for g in range(d):
            cross_eg = 0.0
            cross_ge = 0.0
            quad = 0.0
            for i in range(b):
                cross_eg += xty[i, e] * weights[i, g]
                cross_ge += xty[i, g] * weights[i, e]
                quad += weights[i, e] * (rhs[i, g] - shift * weights[i, g])
            rss[e, g] += quad - cross_eg - cross_ge
    covariance = np.empty((d, d))
    scale = 1.0 / max(count + prior_count, 1e-300)
    for e in range(d):
        for g in range(d):
            value = 0.5 * (rss[e, g] + rss[g, e])
            if prior_count > 0.0:
                value += prior_count * prior_covariance[e, g]
            covariance[e, g] = value * scale
        covariance[e, e] += floor
    if not _cholesky(covariance):
        return 0.0, False
    log_det = 0.0
    for e in range(d):
        log_det += 2.0 * math.log(covariance[e, e])
    # the paired log-likelihood's trace tr(P RSS) (P = Sigma^-1, RSS unpenalised): tr(Y) for Sigma Y = RSS
    solved = rss.copy()
    _solve_cholesky(covariance, solved)
    trace_term = 0.0
    for e in range(d):
        trace_term += solved[e, e]
    return -0.5 * (count * (d * _LOG_2PI + log_det) + trace_term), True


@numba.njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def own_values(xtx, xty, yty, count, ridge, floor, prior_count, prior_covariance, prior_weights, centred):
    """:func:`_own_log_likelihood` of every set (leading axis M): values (M,) and success."""
    out = np.zeros(count.shape[0])
    for m in range(count.shape[0]):
        value, ok = _own_log_likelihood(xtx[m], xty[m], yty[m], count[m], ridge, floor, prior_count,
                                        prior_covariance, prior_weights, centred)
        if not ok:
            return out, False
        out[m] = value
    return out, True


def pack(parts: list[list[np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Arrays of every role (``parts[r]``: the same number of arrays of at most 3 axes for every role) in one flat
    float64 array and an index ``(n_roles, n_fields, 4)`` of offset and shape (padded with 1s): one compiled
    signature whatever the number of roles (a tuple of arrays would compile once per length)."""
    n_fields = len(parts[0])
    index = np.ones((len(parts), n_fields, 4), dtype=np.int64)
    pieces, offset = [], 0
    for r, arrays in enumerate(parts):
        for k, array in enumerate(arrays):
            array = np.ascontiguousarray(array, dtype=np.float64)
            index[r, k, 0] = offset
            index[r, k, 1:1 + array.ndim] = array.shape
            pieces.append(array.ravel())
            offset += array.size
    flat = np.concatenate(pieces) if pieces else np.zeros(0)
    return flat, index


@numba.njit(cache=True, nogil=True)
def _part(flat, index, r, field):
    """Role ``r``'s array ``field`` of a :func:`pack` (a 3-axis view: a 2-axis array has a last axis of 1)."""
    offset, a, b, c = index[r, field, 0], index[r, field, 1], index[r, field, 2], index[r, field, 3]
    return flat[offset:offset + a * b * c].reshape((a, b, c))


@numba.njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def _try(r, t, f, sign, sums, sums_index, sums_count, owns, owns_index, owns_count, ridge, floor, prior_count,
         prior_covariance, prior, prior_index, centred):
    """Role ``r``'s value of type ``t`` with object ``f``'s statistics added (``sign`` 1.0) or removed (-1.0)."""
    xtx = _part(sums, sums_index, r, 0)[t] + sign * _part(owns, owns_index, r, 0)[f]
    xty = _part(sums, sums_index, r, 1)[t] + sign * _part(owns, owns_index, r, 1)[f]
    yty = _part(sums, sums_index, r, 2)[t] + sign * _part(owns, owns_index, r, 2)[f]
    count = max(sums_count[r, t] + sign * owns_count[r, f], 0.0)
    return _own_log_likelihood(xtx, xty, yty, count, ridge, floor, prior_count, prior_covariance,
                               _part(prior, prior_index, r, 0)[:, :, 0], centred[r])


@numba.njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def _trial(trial, f, targets, n_stale, columns, has_rows, values, by_role, failed, sums, sums_index, sums_count,
           owns, owns_index, owns_count, ridge, floor, prior_count, prior_covariance, prior, prior_index, centred):
    """Try ``trial`` (role ``trial // targets``, column ``trial % targets``) of object ``f``: that role's value
    with ``f`` added to the type ``columns[column]`` (the first ``n_stale`` columns) or removed from it (the
    next), into ``by_role[role, column]``; ``failed[trial]`` flags a failed factorisation."""
    role, column = trial // targets, trial % targets
    failed[trial] = False
    if has_rows[f, role]:
        value, ok = _try(role, columns[column], f, 1.0 if column < n_stale else -1.0, sums, sums_index, sums_count,
                         owns, owns_index, owns_count, ridge, floor, prior_count, prior_covariance, prior,
                         prior_index, centred)
        by_role[role, column] = value
        failed[trial] = not ok
    else:
        by_role[role, column] = values[role, columns[column]]


@numba.njit(cache=True, nogil=True, parallel=True, fastmath={"reassoc", "contract"})
def _trials_in_parallel(f, targets, n_stale, columns, has_rows, values, by_role, failed, sums, sums_index,
                        sums_count, owns, owns_index, owns_count, ridge, floor, prior_count, prior_covariance, prior,
                        prior_index, centred):
    """Every :func:`_trial` of object ``f`` on numba's threads (they are independent: each value is the same
    whatever the number of threads)."""
    for trial in numba.prange(by_role.shape[0] * targets):
        _trial(trial, f, targets, n_stale, columns, has_rows, values, by_role, failed, sums, sums_index, sums_count,
               owns, owns_index, owns_count, ridge, floor, prior_count, prior_covariance, prior, prior_index,
               centred)


@numba.njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def hartigan_sweep(order, types, sums, sums_index, sums_count, owns, owns_index, owns_count, has_rows, batch_roles,
                   batch_start, values, objective, version, with_cache, with_roles, with_version, without_cache,
                   without_roles, without_key, ridge, floor, prior_count, prior_covariance, prior, prior_index,
                   centred, parallel):
    """One sweep of :meth:`HartiganSearch.run` over the objects in ``order``, updating the state arrays in place.

    Parameters
    ----------
    sums, sums_index : :func:`pack` of every role's types' ``xtx``, ``xty``, ``yty`` (C, ...); ``sums_count``
        (n_roles, C)
    owns, owns_index : :func:`pack` of every role's objects' statistics (n_objects, ...); ``owns_count``
        (n_roles, n_objects)
    has_rows : bool (n_objects, n_roles)
    batch_roles, batch_start : the roles grouped by tuple length (the reference's batches), flat
    values : (n_roles, C) every role's current value of every type; objective : (C,) their sums
    the caches as in the reference; prior, prior_index : :func:`pack` of each role's ``W_0`` (B, D), used
    where ``centred[r]``

    Returns
    -------
    (moved, ok): whether an object moved, and whether every factorisation succeeded (else the state is
    partly updated and the caller starts again with the reference).
    """
    n_components = objective.shape[0]
    n_roles = values.shape[0]
    n_batches = batch_start.shape[0] - 1
    moved = False
    by_role = np.empty((n_roles, n_components + 1))
    failed = np.zeros(n_roles * (n_components + 1), dtype=np.bool_)
    columns = np.empty(n_components + 1, dtype=np.int64)
    for f in order:
        old = types[f]
        n_stale = 0
        for t in range(n_components):
            if t != old and with_version[f, t] != version[t]:
                columns[n_stale] = t
                n_stale += 1
        need_without = without_key[f, 0] != old or without_key[f, 1] != version[old]
        if n_stale > 0 or need_without:
            targets = n_stale + (1 if need_without else 0)
            if need_without:
                columns[n_stale] = old
            if parallel:
                _trials_in_parallel(f, targets, n_stale, columns, has_rows, values, by_role, failed, sums,
                                    sums_index, sums_count, owns, owns_index, owns_count, ridge, floor,
                                    prior_count, prior_covariance, prior, prior_index, centred)
            else:
                for trial in range(n_roles * targets):
                    _trial(trial, f, targets, n_stale, columns, has_rows, values, by_role, failed, sums,
                           sums_index, sums_count, owns, owns_index, owns_count, ridge, floor, prior_count,
                           prior_covariance, prior, prior_index, centred)
            for k in range(n_roles * targets):
                if failed[k]:
                    return moved, False
            for j in range(targets):  # the reference's order: per batch the roles in turn, then the batches
                total = 0.0
                for batch in range(n_batches):
                    part = by_role[batch_roles[batch_start[batch]], j]
                    for k in range(batch_start[batch] + 1, batch_start[batch + 1]):
                        part += by_role[batch_roles[k], j]
                    total += part
                column = columns[j]
                if j < n_stale:
                    with_cache[f, column] = total
                    for r in range(n_roles):
                        with_roles[f, column, r] = by_role[r, j]
                    with_version[f, column] = version[column]
                else:
                    without_cache[f] = total
                    for r in range(n_roles):
                        without_roles[f, r] = by_role[r, j]
                    without_key[f, 0] = old
                    without_key[f, 1] = version[old]
        without = without_cache[f]
        total_objective = 0.0
        for t in range(n_components):
            total_objective += objective[t]
        # np.argmax: the first largest gain (old's gain is 0)
        best = 0
        best_gain = -np.inf
        for t in range(n_components):
            gain = 0.0 if t == old else with_cache[f, t] + without - objective[t] - objective[old]
            if gain > best_gain:
                best, best_gain = t, gain
        if best_gain > 1e-9 * max(1.0, abs(total_objective)):
            for r in range(n_roles):
                for field in range(3):
                    own = _part(owns, owns_index, r, field)[f]
                    _part(sums, sums_index, r, field)[old] -= own
                    _part(sums, sums_index, r, field)[best] += own
                sums_count[r, old] = max(sums_count[r, old] - owns_count[r, f], 0.0)
                sums_count[r, best] += owns_count[r, f]
                values[r, old] = without_roles[f, r]
                values[r, best] = with_roles[f, best, r]
            objective[old] = without
            objective[best] = with_cache[f, best]
            types[f] = best
            version[old] += 1
            version[best] += 1
            moved = True
    return moved, True
