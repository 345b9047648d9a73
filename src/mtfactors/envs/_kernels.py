"""The numba kernels of the lake simulator, each beside its plain-numpy reference.

:mod:`mtfactors.envs.lake` holds the task (its constants, checks and public
methods); this module holds the loops of its hot path and the equations in
numpy that the tests hold them to:

* :func:`nearest_within` (the dependency tuples ``g_f(s)``, eq. 5):
  :func:`nearest_within_reference`, all pairwise distances at once. Beyond
  :data:`GRID_MIN_FACTORS` factors the kernels look only into the 3 x 3
  cells around a factor of a uniform grid of cells at least the interaction
  radius wide (about one object per cell), O(F) per state instead of the
  O(F^2) scan, with the same tuples (ties included: the order is by distance,
  then by index, whatever order the candidates come in);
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
    type_weight : float64 array of shape (T + 1, T + 1)
        ``rho[t, t'] * inertia[t']``: the unnormalised weight of a factor of type ``t'`` on one of type ``t``.
    types : int64 array of shape (F,)
        The type of every factor (0 the boat); the weight of ``f'`` on ``f`` is
        ``type_weight[types[f], types[f']]`` (no (F, F) table: memory linear in F).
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
    use_grid : bool
        Find the neighbours in a cell grid (more than :data:`GRID_MIN_FACTORS` factors) instead of a scan.
    """

    type_weight: np.ndarray
    types: np.ndarray
    action_table: np.ndarray
    noise_std: np.ndarray
    radius2: float
    max_neighbours: int
    boat_inertia: float
    max_speed: float
    max_rotation: float
    size: float
    reflect: bool
    use_grid: bool


#: Above this many factors the neighbours are found in a cell grid; at the paper's 41 the scan is faster
#: (41 ns against 109 ns per factor-row in a micro-benchmark on 2 cores, 2026-12-21; at 401 and 4,001 factors
#: the grid's cost per factor-row stays about 100 ns while the scan's grows to 700 and 5,900 ns).
GRID_MIN_FACTORS = 100


# ---------------------------------------------------------------- dependency
@numba.njit(cache=True, nogil=True, inline="always")
def _insert(best_d, best_i, count, max_neighbours, dist2, g):
    """Insert ``(dist2, g)`` into the sorted list (by distance, then index) of ``count`` entries, keeping at
    most ``max_neighbours``; returns the new count."""
    j = count
    while j > 0 and (best_d[j - 1] > dist2 or (best_d[j - 1] == dist2 and best_i[j - 1] > g)):
        best_d[j] = best_d[j - 1]
        best_i[j] = best_i[j - 1]
        j -= 1
    best_d[j] = dist2
    best_i[j] = g
    return count + 1 if count < max_neighbours else count


@numba.njit(cache=True, nogil=True, inline="always")
def _consider(positions, f, g, radius2, max_neighbours, best_d, best_i, count):
    """Insert factor ``g`` among ``f``'s neighbours if it is another factor closer than the radius."""
    if g == f:
        return count
    db = positions[g, 0] - positions[f, 0]
    dd = positions[g, 1] - positions[f, 1]
    dist2 = db * db + dd * dd
    return _insert(best_d, best_i, count, max_neighbours, dist2, g) if dist2 < radius2 else count


@numba.njit(cache=True, nogil=True, inline="always")
def _nearest_into(positions, f, radius2, max_neighbours, best_d, best_i):
    """The at most ``max_neighbours`` factors other than ``f`` with squared
    distance to ``f`` below ``radius2``, nearest first (ties: lower index
    first), written into ``best_i[:count]``; returns ``count``.

    positions : (F, 2). One O(F) scan with insertion into a short sorted list.
    """
    count = 0
    for g in range(positions.shape[0]):
        count = _consider(positions, f, g, radius2, max_neighbours, best_d, best_i, count)
    return count


@numba.njit(cache=True, nogil=True)
def _build_grid(positions, radius, cell_of, order, start):
    """A uniform grid over the bounding box of ``positions`` (F, 2): cells at least ``radius`` wide (so that two
    factors closer than it are in neighbouring cells) and at most ``ceil(sqrt(F))`` per side (about one factor
    per cell at any density). Fills ``cell_of`` (F,), ``order`` (F,: the factors cell by cell, by index within a
    cell) and ``start[:n_cells + 1]`` (where each cell's factors begin in ``order``); returns ``(nx, ny)``."""
    n = positions.shape[0]
    x0 = x1 = positions[0, 0]
    y0 = y1 = positions[0, 1]
    for f in range(1, n):
        x0 = min(x0, positions[f, 0])
        x1 = max(x1, positions[f, 0])
        y0 = min(y0, positions[f, 1])
        y1 = max(y1, positions[f, 1])
    side = int(math.ceil(math.sqrt(n)))
    nx = max(1, min(int((x1 - x0) / radius), side))
    ny = max(1, min(int((y1 - y0) / radius), side))
    cx = (x1 - x0) / nx if x1 > x0 else 1.0
    cy = (y1 - y0) / ny if y1 > y0 else 1.0
    n_cells = nx * ny
    start[:n_cells + 1] = 0
    for f in range(n):
        cell = min(int((positions[f, 1] - y0) / cy), ny - 1) * nx + min(int((positions[f, 0] - x0) / cx), nx - 1)
        cell_of[f] = cell
        start[cell + 1] += 1
    for c in range(n_cells):
        start[c + 1] += start[c]
    fill = start[:n_cells].copy()
    for f in range(n):  # a counting sort, stable in the index
        order[fill[cell_of[f]]] = f
        fill[cell_of[f]] += 1
    return nx, ny


@numba.njit(cache=True, nogil=True, inline="always")
def _nearest_in_grid(positions, f, radius2, max_neighbours, nx, ny, cell_of, order, start, best_d, best_i):
    """:func:`_nearest_into` from the factors of the 3 x 3 cells around ``f`` (:func:`_build_grid`)."""
    cell = cell_of[f]
    ix = cell % nx
    iy = cell // nx
    count = 0
    for jy in range(max(iy - 1, 0), min(iy + 2, ny)):
        for jx in range(max(ix - 1, 0), min(ix + 2, nx)):
            c = jy * nx + jx
            for k in range(start[c], start[c + 1]):
                count = _consider(positions, f, order[k], radius2, max_neighbours, best_d, best_i, count)
    return count


@numba.njit(cache=True, nogil=True)
def nearest_within(positions, radius2, max_neighbours, use_grid=False):
    """Dependency tuples: for each factor itself, then the at most
    ``max_neighbours`` other factors with squared distance below ``radius2``,
    nearest first (ties: lower index first), padded with -1.

    A numba kernel: a scan of all pairs per state (O(F^2)), or with
    ``use_grid`` the cell grid (O(F); :data:`GRID_MIN_FACTORS`); both give the
    reference's tuples.

    positions : (N, F, 2) float64 -> (N, F, 1 + max_neighbours) int64.
    """
    n_states, n, _ = positions.shape
    out = np.full((n_states, n, 1 + max_neighbours), -1, dtype=np.int64)
    best_d = np.empty(max_neighbours + 1)
    best_i = np.empty(max_neighbours + 1, dtype=np.int64)
    cell_of = np.empty(n, dtype=np.int64)
    order = np.empty(n, dtype=np.int64)
    side = int(math.ceil(math.sqrt(n)))
    start = np.empty(side * side + 1, dtype=np.int64)
    radius = math.sqrt(radius2) * (1.0 + 1e-9)  # cells a little wider: rounding never splits a close pair
    for s in range(n_states):
        x = positions[s, :, :2]
        nx, ny = _build_grid(x, radius, cell_of, order, start) if use_grid and n > 0 else (1, 1)
        for f in range(n):
            out[s, f, 0] = f
            if use_grid:
                count = _nearest_in_grid(x, f, radius2, max_neighbours, nx, ny, cell_of, order, start, best_d,
                                         best_i)
            else:
                count = _nearest_into(x, f, radius2, max_neighbours, best_d, best_i)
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
    (type_weight, types, action_table, noise_std, radius2, max_neighbours, boat_inertia, max_speed, max_rotation,
     size, reflect, use_grid) = constants
    n_states, n, dim = states.shape
    out = np.empty_like(states)
    rotated = np.empty((n, 2))
    best_d = np.empty(max_neighbours + 1)
    best_i = np.empty(max_neighbours + 1, dtype=np.int64)
    weight = np.empty(max_neighbours + 1)
    cell_of = np.empty(n, dtype=np.int64)
    order = np.empty(n, dtype=np.int64)
    side = int(math.ceil(math.sqrt(n)))
    start = np.empty(side * side + 1, dtype=np.int64)
    radius = math.sqrt(radius2) * (1.0 + 1e-9)
    for s in range(n_states):
        x = states[s]
        y = out[s]
        positions = x[:, :2]
        nx, ny = _build_grid(positions, radius, cell_of, order, start) if use_grid and n > 0 else (1, 1)
        for f in range(n):
            c = math.cos(x[f, 4])
            sn = math.sin(x[f, 4])
            rotated[f, 0] = x[f, 2] * c - x[f, 3] * sn
            rotated[f, 1] = x[f, 2] * sn + x[f, 3] * c
        for f in range(n):
            if use_grid:
                count = _nearest_in_grid(positions, f, radius2, max_neighbours, nx, ny, cell_of, order, start,
                                         best_d, best_i)
            else:
                count = _nearest_into(positions, f, radius2, max_neighbours, best_d, best_i)
            own = type_weight[types[f], types[f]]
            total = own
            for j in range(count):
                weight[j] = type_weight[types[f], types[best_i[j]]]
                total += weight[j]
            vb = (own / total) * rotated[f, 0]
            vd = (own / total) * rotated[f, 1]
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
    weighted by ``type_weight`` (by the two factors' types) normalised to sum to one; ``nu`` is kept; the
    boat (factor 0) adds ``(a1 - v) I_0 (db, dd) / v`` (0 at ``v = 0``) and
    ``(a2 - nu) v / v_max``.

    Parameters
    ----------
    states : float64 array of shape (..., F, 5)
    actions : int array of shape (...)
    dependency : int array of shape (..., F, L)
        ``g_f(s)``, padded with -1.
    constants : LakeConstants
        Its ``type_weight``, ``types`` (of shape (F,)), ``action_table``,
        ``boat_inertia`` and ``max_speed`` are used.

    Returns
    -------
    float64 array of shape (..., F, 5)
    """
    type_weight, types, action_table = constants.type_weight, constants.types, constants.action_table
    boat_inertia, max_speed = constants.boat_inertia, constants.max_speed
    db, dd, nu = states[..., 2], states[..., 3], states[..., 4]
    cos, sin = np.cos(nu), np.sin(nu)
    rotated = np.stack([db * cos - dd * sin, db * sin + dd * cos], axis=-1)  # (..., F, 2)
    valid = dependency >= 0
    index = np.where(valid, dependency, 0)
    factor = np.arange(types.shape[0])[:, None]
    weight = np.where(valid, type_weight[types[factor], types[index]], 0.0)  # (..., F, L)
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
