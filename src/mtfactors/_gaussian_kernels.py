"""The numba kernel of the Gaussian factor model, beside its plain-numpy reference.

:func:`sample_factors` draws every factor's next state of a batch in one
pass (the planner's hot path, behind :func:`mtfactors.gaussian.sample_factors`,
which checks the inputs and lays out the parameters);
:func:`sample_factors_reference` is the same computation in vectorised numpy,
the reference the tests hold it to.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, parallel=True)
def sample_factors(states, actions, dependency, lengths, model, noise, state_scale, scaled_actions,
                   weights, cholesky, extras):
    """Every factor's next state of a batch, one sample per parallel iteration.

    For row ``(n, f)`` the features ``z`` of the first ``L = lengths[n, f]``
    entries of ``dependency[n, f]`` are formed in a scratch vector, then
    ``x' = x_f + W_m^T phi(z) + cholesky_m @ noise[n, f]`` plus the extra
    features' terms, with ``m = model[n, f]`` of the length-``L`` parameters.
    The inputs are checked by :func:`mtfactors.gaussian.sample_factors`.

    Parameters
    ----------
    states : float64 array of shape (n, n_factors, D)
    actions : int64 array of shape (n,)
    dependency : int64 array of shape (n, n_factors, L_max)
    lengths, model : int64 arrays of shape (n, n_factors)
    noise : float64 array of shape (n, n_factors, D)
    state_scale : float64 array of shape (D,)
    scaled_actions : float64 array of shape (n_actions, action_dim)
    weights : tuple of float64 arrays of shape (M_L, B_L, D)
        Entry ``L - 1`` holds the models of tuple length ``L`` (a dummy for
        lengths without parameters).
    cholesky : tuple of float64 arrays of shape (M_L, D, D)
    extras : float64 array of shape (n, n_factors, E)

    Returns
    -------
    float64 array of shape (n, n_factors, D)
    """
    n, n_factors, d = states.shape
    action_dim = scaled_actions.shape[1]
    n_extra = extras.shape[2]
    out = np.empty_like(states)
    for s in numba.prange(n):
        z = np.empty(1 + dependency.shape[2] * d + action_dim)
        step = np.empty(d)
        for f in range(n_factors):
            length = lengths[s, f]
            z[0] = 1.0
            for position in range(length):
                g = dependency[s, f, position]
                for k in range(d):
                    z[1 + position * d + k] = states[s, g, k] / state_scale[k]
            base = 1 + length * d
            for k in range(action_dim):
                z[base + k] = scaled_actions[actions[s], k]
            m = model[s, f]
            width = base + action_dim
            w = weights[length - 1][m]
            _quadratic_step(z, width, w, cholesky[length - 1][m], noise[s, f], step)
            column = width * (width + 1) // 2
            for position in range(length):
                g = dependency[s, f, position]
                for c in range(n_extra):
                    e = extras[s, g, c]
                    for k in range(d):
                        step[k] += e * w[column, k]
                    column += 1
            for k in range(d):
                out[s, f, k] = states[s, f, k] + step[k]
    return out


@numba.njit(cache=True, nogil=True)
def _quadratic_step(z, width, weights, cholesky, noise, out):
    """``out = W^T phi(z[:width]) + cholesky @ noise``, ``phi`` the row-major
    upper triangle of ``z z^T`` (the column order of ``FeatureMap``)."""
    d = out.shape[0]
    for k in range(d):
        out[k] = 0.0
    column = 0
    for i in range(width):
        zi = z[i]
        for j in range(i, width):
            p = zi * z[j]
            for k in range(d):
                out[k] += p * weights[column, k]
            column += 1
    for k in range(d):
        acc = 0.0
        for e in range(k + 1):
            acc += cholesky[k, e] * noise[e]
        out[k] += acc


def sample_factors_reference(states, actions, dependency, lengths, model, noise, state_scale, scaled_actions,
                             weights, cholesky, extras):
    """:func:`sample_factors` in vectorised numpy, the rows of each tuple length at once.

    For row ``(n, f)`` of length ``L`` and model ``m``: ``z = (1, x_{g_1} /
    state_scale, ..., x_{g_L} / state_scale, scaled_actions[a])``, ``phi`` the
    row-major upper triangle of ``z z^T`` then ``extras[n, g_1], ...,
    extras[n, g_L]``, and ``x' = x_f + W_m^T phi + tril(cholesky_m) @ noise[n, f]``.

    Parameters
    ----------
    states : float64 array of shape (n, n_factors, D)
    actions : int64 array of shape (n,)
    dependency : int64 array of shape (n, n_factors, L_max)
    lengths, model : int64 arrays of shape (n, n_factors)
    noise : float64 array of shape (n, n_factors, D)
    state_scale : float64 array of shape (D,)
    scaled_actions : float64 array of shape (n_actions, action_dim)
    weights : tuple of float64 arrays of shape (M_L, B_L, D)
        Entry ``L - 1`` holds the models of tuple length ``L``.
    cholesky : tuple of float64 arrays of shape (M_L, D, D)
    extras : float64 array of shape (n, n_factors, E)

    Returns
    -------
    float64 array of shape (n, n_factors, D)
    """
    out = np.empty_like(states, dtype=np.float64)
    for length in np.unique(lengths):
        s, f = np.nonzero(lengths == length)
        factors = dependency[s, f, :length]  # (r, L)
        z = np.concatenate([np.ones((s.size, 1)), (states[s[:, None], factors] / state_scale).reshape(s.size, -1),
                            scaled_actions[actions[s]]], axis=1)
        i, j = np.triu_indices(z.shape[1])
        phi = np.concatenate([z[:, i] * z[:, j], extras[s[:, None], factors].reshape(s.size, -1)], axis=1)
        m = model[s, f]
        mean = np.einsum("rb,rbd->rd", phi, weights[length - 1][m])
        spread = np.einsum("rde,re->rd", np.tril(cholesky[length - 1][m]), noise[s, f])
        out[s, f] = states[s, f] + mean + spread
    return out
