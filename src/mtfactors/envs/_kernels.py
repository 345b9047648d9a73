"""The numba kernels of the lake simulator, each beside its plain-numpy reference.

:mod:`mtfactors.envs.lake` holds the task (its constants, checks and public
methods); this module holds the loops of its hot path and the equations in
numpy that the tests hold them to:

* :func:`nearest_within` (the dependency tuples ``g_f(s)``, eq. 5):
  :func:`nearest_within_reference`, all pairwise distances at once;
* :func:`transition` (the whole step of Sec. 5.1, with or without noise):
  :func:`transition_reference`, built from :func:`expected_next_reference`
  (the paper's equations), :func:`add_noise_and_clip` and the shore rule.

The step's kernel and references take the lake's constants as one
:class:`LakeConstants`, built once by
:class:`~mtfactors.envs.lake.LakeCrossing`.

The references are readable, not fast; :func:`expected_next_reference` and
:func:`add_noise_and_clip` also run the boat's dynamics in an empty lake
(:meth:`LakeCrossing.sample_agent_alone <mtfactors.envs.LakeCrossing.sample_agent_alone>`),
where there is no pair scan to speed up.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np


class LakeConstants(NamedTuple):
    """The constants of the lake's step, as :func:`transition` and the references take them.

    Attributes
    ----------
    pair_weight : float64 array of shape (F, F)
        ``rho[type_f, type_f'] * inertia[type_f']``, the unnormalised weights.
    action_table : float64 array of shape (n_actions, 2)
        ``(a1, a2)`` of each action.
    noise_std : float64 array of shape (5,)
        Standard deviation of the noise on each entry of a factor.
    radius2 : float
        Squared interaction radius.
    max_neighbours : int
        At most this many other factors in a dependency tuple.
    boat_inertia : float
        ``I_0``.
    max_speed, max_rotation : float
        The clipping bounds of velocity components and rotation speeds.
    size : float
        The lake is ``[0, size]^2``.
    reflect : bool
        Objects bounce at the shore (``object_shore="reflect"``).
    """

    pair_weight: np.ndarray
    action_table: np.ndarray
    noise_std: np.ndarray
    radius2: float
    max_neighbours: int
    boat_inertia: float
    max_speed: float
    max_rotation: float
    size: float
    reflect: bool


# ---------------------------------------------------------------- dependency
@numba.njit(cache=True, nogil=True, inline="always")
def _nearest_into(positions, f, radius2, max_neighbours, best_d, best_i):
    """The at most ``max_neighbours`` factors other than ``f`` with squared
    distance to ``f`` below ``radius2``, nearest first (ties: lower index
    first), written into ``best_i[:count]``; returns ``count``.

    positions : (F, 2). One O(F) scan with insertion into a short sorted list.
    """
    n = positions.shape[0]
    count = 0
    bf = positions[f, 0]
    df = positions[f, 1]
    for g in range(n):
        if g == f:
            continue
        db = positions[g, 0] - bf
        dd = positions[g, 1] - df
        dist2 = db * db + dd * dd
        if dist2 >= radius2:
            continue
        j = count
        while j > 0 and best_d[j - 1] > dist2:
            best_d[j] = best_d[j - 1]
            best_i[j] = best_i[j - 1]
            j -= 1
        best_d[j] = dist2
        best_i[j] = g
        if count < max_neighbours:
            count += 1
    return count


@numba.njit(cache=True, nogil=True)
def nearest_within(positions, radius2, max_neighbours):
    """Dependency tuples: for each factor itself, then the at most
    ``max_neighbours`` other factors with squared distance below ``radius2``,
    nearest first (ties: lower index first), padded with -1.

    A numba kernel: the O(F^2) pair scan per state is the simulator's hot
    spot, and numpy needs several passes over an (N, F, F) array for it.

    positions : (N, F, 2) float64 -> (N, F, 1 + max_neighbours) int64.
    """
    n_states, n, _ = positions.shape
    out = np.full((n_states, n, 1 + max_neighbours), -1, dtype=np.int64)
    best_d = np.empty(max_neighbours + 1)
    best_i = np.empty(max_neighbours + 1, dtype=np.int64)
    for s in range(n_states):
        for f in range(n):
            out[s, f, 0] = f
            count = _nearest_into(positions[s, :, :2], f, radius2, max_neighbours, best_d, best_i)
            for j in range(count):
                out[s, f, 1 + j] = best_i[j]
    return out


def nearest_within_reference(positions, radius2, max_neighbours):
    """:func:`nearest_within` in numpy: every pairwise distance, a stable sort per factor.

    Parameters
    ----------
    positions : float64 array of shape (N, F, 2)
    radius2 : float
    max_neighbours : int

    Returns
    -------
    int64 array of shape (N, F, 1 + max_neighbours)
        Each factor, then the at most ``max_neighbours`` others with squared
        distance below ``radius2``, nearest first (ties: lower index first),
        padded with -1.
    """
    n_states, n, _ = positions.shape
    delta = positions[:, None, :, :] - positions[:, :, None, :]  # [s, f, g]: position of g minus that of f
    dist2 = delta[..., 0] * delta[..., 0] + delta[..., 1] * delta[..., 1]
    dist2[:, np.arange(n), np.arange(n)] = np.inf
    dist2 = np.where(dist2 < radius2, dist2, np.inf)
    nearest = np.argsort(dist2, axis=-1, kind="stable")[..., :max_neighbours]
    within = np.take_along_axis(dist2, nearest, axis=-1) < np.inf
    out = np.full((n_states, n, 1 + max_neighbours), -1, dtype=np.int64)
    out[..., 0] = np.arange(n)
    out[..., 1:1 + nearest.shape[-1]] = np.where(within, nearest, -1)
    return out


# ---------------------------------------------------------------- transition
@numba.njit(cache=True, nogil=True)
def transition(states, actions, noise, with_noise, constants):
    """The whole transition of one batch in one pass (Sec. 5.1).

    The same equations as :func:`expected_next_reference` (and, with
    ``with_noise``, :func:`transition_reference`), state by state, without
    the temporary (N, F, L, 2) arrays numpy needs:

    - ``w_f' = pair_weight[f, f'] / sum`` over ``f' in g_f(s)`` (the fields of ``constants``);
    - ``(db', dd')_f = sum_f' w_f' R(nu_f') (db, dd)_f'``, ``(b', d') = (b, d) + (db, dd)``,
      ``nu' = nu``;
    - the boat adds ``(a1 - v) I_0 (db, dd) / v`` (0 at ``v = 0``) and
      ``(a2 - nu) v / v_max``;
    - with noise: ``+ noise * noise_std``, velocities and rotation clipped,
      and, with ``reflect``, objects (not the boat) reflected at the shore.

    Parameters
    ----------
    states : float64 array of shape (N, F, 5)
    actions : int64 array of shape (N,)
    noise : float64 array of shape (N, F, 5)
        Standard normal; unused (any shape) without ``with_noise``.
    with_noise : bool
        Add the noise, clip, apply the shore rule; else the noise-free step only.
    constants : LakeConstants

    Returns
    -------
    float64 array of shape (N, F, 5)
    """
    (pair_weight, action_table, noise_std, radius2, max_neighbours, boat_inertia, max_speed, max_rotation, size,
     reflect) = constants
    n_states, n, dim = states.shape
    out = np.empty_like(states)
    rotated = np.empty((n, 2))
    best_d = np.empty(max_neighbours + 1)
    best_i = np.empty(max_neighbours + 1, dtype=np.int64)
    weight = np.empty(max_neighbours + 1)
    for s in range(n_states):
        x = states[s]
        y = out[s]
        for f in range(n):
            c = math.cos(x[f, 4])
            sn = math.sin(x[f, 4])
            rotated[f, 0] = x[f, 2] * c - x[f, 3] * sn
            rotated[f, 1] = x[f, 2] * sn + x[f, 3] * c
        for f in range(n):
            count = _nearest_into(x[:, :2], f, radius2, max_neighbours, best_d, best_i)
            total = pair_weight[f, f]
            for j in range(count):
                weight[j] = pair_weight[f, best_i[j]]
                total += weight[j]
            vb = (pair_weight[f, f] / total) * rotated[f, 0]
            vd = (pair_weight[f, f] / total) * rotated[f, 1]
            for j in range(count):
                g = best_i[j]
                vb += (weight[j] / total) * rotated[g, 0]
                vd += (weight[j] / total) * rotated[g, 1]
            y[f, 0] = x[f, 0] + x[f, 2]
            y[f, 1] = x[f, 1] + x[f, 3]
            y[f, 2] = vb
            y[f, 3] = vd
            y[f, 4] = x[f, 4]
        # The boat's action term.
        a1 = action_table[actions[s], 0]
        a2 = action_table[actions[s], 1]
        speed = math.hypot(x[0, 2], x[0, 3])
        if speed > 1e-12:
            push = (a1 - speed) * boat_inertia / speed
            y[0, 2] += push * x[0, 2]
            y[0, 3] += push * x[0, 3]
        y[0, 4] += (a2 - x[0, 4]) * speed / max_speed
        if not with_noise:
            continue
        for f in range(n):
            for k in range(dim):
                y[f, k] += noise[s, f, k] * noise_std[k]
            for k in (2, 3):
                y[f, k] = min(max(y[f, k], -max_speed), max_speed)
            y[f, 4] = min(max(y[f, 4], -max_rotation), max_rotation)
            if f == 0 or not reflect:
                continue  # the boat does not bounce: the shore ends the episode
            for k in (0, 1):
                if y[f, k] < 0.0:
                    y[f, k] = -y[f, k]
                    y[f, k + 2] = -y[f, k + 2]
                elif y[f, k] > size:
                    y[f, k] = 2.0 * size - y[f, k]
                    y[f, k + 2] = -y[f, k + 2]
                y[f, k] = min(max(y[f, k], 0.0), size)
    return out


def expected_next_reference(states, actions, dependency, constants):
    """The paper's noise-free step (Sec. 5.1) in numpy, for any batch shape.

    Positions advance by the velocity; the velocity becomes the mean of the
    rotated velocities ``R(nu) (db, dd)`` of the factors of ``dependency``
    weighted by ``pair_weight`` normalised to sum to one; ``nu`` is kept; the
    boat (factor 0) adds ``(a1 - v) I_0 (db, dd) / v`` (0 at ``v = 0``) and
    ``(a2 - nu) v / v_max``.

    Parameters
    ----------
    states : float64 array of shape (..., F, 5)
    actions : int array of shape (...)
    dependency : int array of shape (..., F, L)
        ``g_f(s)``, padded with -1.
    constants : LakeConstants
        Its ``pair_weight`` (of shape (F, F)), ``action_table``,
        ``boat_inertia`` and ``max_speed`` are used.

    Returns
    -------
    float64 array of shape (..., F, 5)
    """
    pair_weight, action_table = constants.pair_weight, constants.action_table
    boat_inertia, max_speed = constants.boat_inertia, constants.max_speed
    db, dd, nu = states[..., 2], states[..., 3], states[..., 4]
    cos, sin = np.cos(nu), np.sin(nu)
    rotated = np.stack([db * cos - dd * sin, db * sin + dd * cos], axis=-1)  # (..., F, 2)
    valid = dependency >= 0
    index = np.where(valid, dependency, 0)
    factor = np.arange(pair_weight.shape[0])[:, None]
    weight = np.where(valid, pair_weight[factor, index], 0.0)  # (..., F, L)
    weight = weight / weight.sum(axis=-1, keepdims=True)
    neighbour_velocity = _gather_factors(rotated, index)  # (..., F, L, 2)
    velocity = np.einsum("...fl,...flk->...fk", weight, neighbour_velocity)
    out = np.empty_like(states)
    out[..., 0] = states[..., 0] + db
    out[..., 1] = states[..., 1] + dd
    out[..., 2:4] = velocity
    out[..., 4] = nu
    # The boat's action term (Sec. 5.1).
    a1 = action_table[actions, 0]
    a2 = action_table[actions, 1]
    boat = states[..., 0, :]
    speed = np.hypot(boat[..., 2], boat[..., 3])
    moving = speed > 1e-12
    safe_speed = np.where(moving, speed, 1.0)
    push = np.where(moving, (a1 - speed) * boat_inertia / safe_speed, 0.0)
    out[..., 0, 2] += push * boat[..., 2]
    out[..., 0, 3] += push * boat[..., 3]
    out[..., 0, 4] += (a2 - boat[..., 4]) * speed / max_speed
    return out


def add_noise_and_clip(out, noise, constants):
    """``out + noise * noise_std`` with velocities and rotation speeds clipped to the state space, in place.

    Parameters
    ----------
    out : float64 array of shape (..., F, 5)
        Modified in place.
    noise : float64 array of shape (..., F, 5)
        Standard normal.
    constants : LakeConstants
        Its ``noise_std``, ``max_speed`` and ``max_rotation`` are used.

    Returns
    -------
    ``out``
    """
    max_speed, max_rotation = constants.max_speed, constants.max_rotation
    out += noise * constants.noise_std
    np.clip(out[..., 2:4], -max_speed, max_speed, out=out[..., 2:4])
    np.clip(out[..., 4], -max_rotation, max_rotation, out=out[..., 4])
    return out


def transition_reference(states, actions, noise, with_noise, constants):
    """:func:`transition` in numpy, step by step, for any batch shape.

    The dependency tuples (:func:`nearest_within_reference`), the equations
    (:func:`expected_next_reference`), then with ``with_noise`` the noise and
    the clipping (:func:`add_noise_and_clip`) and, with ``reflect``, the
    objects' (not the boat's) bounce at the shore.

    Parameters
    ----------
    As :func:`transition`, with ``states`` (..., F, 5), ``actions`` (...),
    ``noise`` (..., F, 5) (unused without ``with_noise``).

    Returns
    -------
    float64 array of shape (..., F, 5)
    """
    n = states.shape[-2]
    positions = states.reshape((-1, n, states.shape[-1]))[..., :2]
    dependency = nearest_within_reference(positions, constants.radius2, constants.max_neighbours)
    dependency = dependency.reshape(states.shape[:-2] + dependency.shape[-2:])
    out = expected_next_reference(states, actions, dependency, constants)
    if not with_noise:
        return out
    out = add_noise_and_clip(out, noise, constants)
    if not constants.reflect:
        return out
    size = constants.size
    # object_shore="reflect": objects bounce off the shore; the boat (factor 0) does not.
    objects = out[..., 1:, :]
    for axis in (0, 1):
        pos = objects[..., axis]
        vel = objects[..., axis + 2]
        low, high = pos < 0, pos > size
        pos[:] = np.where(low, -pos, np.where(high, 2 * size - pos, pos))
        vel[:] = np.where(low | high, -vel, vel)
        np.clip(pos, 0.0, size, out=pos)
    return out


def _gather_factors(values, index):
    """``values[..., index[..., f, l], :]`` for every f, l.

    values : (..., F, K), index : (..., F, L) -> (..., F, L, K).
    """
    batch = values.shape[:-2]
    n, k = values.shape[-2:]
    flat_values = values.reshape((-1, n, k))
    flat_index = index.reshape((flat_values.shape[0],) + index.shape[-2:])
    rows = np.arange(flat_values.shape[0])[:, None, None]
    return flat_values[rows, flat_index].reshape(batch + index.shape[-2:] + (k,))
