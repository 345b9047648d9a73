"""The evaluator of the extremely randomised trees: numba kernels, each beside its plain-numpy reference.

:mod:`mtfactors.planning.trees` describes the flat layout and why the
evaluator descends as it does (:meth:`~mtfactors.planning.trees.Forests.predict`,
:meth:`~mtfactors.planning.trees.Forests.apply`); this module holds the loops,
and for each of them the reference the tests (``tests/test_kernels_trees.py``)
hold it to:

* **the mean over the trees** (:func:`predict_serial`,
  :func:`predict_parallel`): :func:`predict_reference`;
* **the leaves** (:func:`apply_serial`, :func:`apply_parallel`):
  :func:`apply_reference`.

The references descend every tree node by node with vectorised numpy and
sum over the trees in the kernels' order: the results are equal bit for bit.

Every function takes the forests as one
:class:`~mtfactors.planning.trees.ForestArrays` (``roots`` int64 and
``depth`` int32 of shape (n_groups, n_trees); ``feature`` uint32,
``threshold`` float32, ``child`` uint32, ``value`` float64 of shape
(n_nodes,)); inputs ``x`` are float32 of shape (n, n_features),
C-contiguous.
"""

from __future__ import annotations

import numba
import numpy as np

# Rows that descend a tree together (independent descents in flight).
_LANES = 16
# Descend this many levels between checks whether all lanes reached a leaf.
_CHECK_EVERY = 8


@numba.njit(inline="always")
def _descend(x, first, root, steps, feature, threshold, child, nodes):
    """Move the ``_LANES`` rows from ``first`` down one tree to their leaves, branch-free.

    Indices are unsigned: numba then skips its negative-index wraparound,
    which otherwise doubles the instructions of a step.
    """
    for g in range(_LANES):
        nodes[g] = root
    done_steps = 0
    while done_steps < steps:
        for _ in range(_CHECK_EVERY):
            for g in range(_LANES):
                node = nodes[g]
                row = np.uint64(first + g)
                nodes[g] = child[node] + np.uint64(x[row, feature[node]] > threshold[node])
        done_steps += _CHECK_EVERY
        finished = True
        for g in range(_LANES):
            if child[nodes[g]] != nodes[g]:
                finished = False
        if finished:
            break


@numba.njit(inline="always")
def _leaf_of(x, i, root, feature, threshold, child):
    """The leaf one row reaches (the rows after the last full group of lanes)."""
    node = root
    row = np.uint64(i)
    while child[node] != node:
        node = child[node] + np.uint64(x[row, feature[node]] > threshold[node])
    return node


# ---------------------------------------------------------------- predict
@numba.njit(inline="always")
def _predict_block(x, start, stop, forest, out):
    """Rows start:stop of :func:`predict_parallel` into ``out`` (n, n_groups): trees outside, rows inside."""
    roots, depth, feature, threshold, child, value = forest
    nodes = np.empty(_LANES, dtype=np.uint64)
    n_groups, n_trees = roots.shape
    full = start + (stop - start) // _LANES * _LANES
    for a in range(n_groups):
        for t in range(n_trees):
            root = np.uint64(roots[a, t])
            for first in range(start, full, _LANES):
                _descend(x, first, root, depth[a, t], feature, threshold, child, nodes)
                for g in range(_LANES):
                    out[first + g, a] += value[nodes[g]]
            for i in range(full, stop):
                out[i, a] += value[_leaf_of(x, i, root, feature, threshold, child)]
        for i in range(start, stop):
            out[i, a] /= n_trees


@numba.njit(parallel=True, cache=True)
def predict_parallel(x, forest, block):
    """Mean over the trees of each forest, one block of ``block`` rows per parallel iteration.

    Parameters
    ----------
    x : float32 array of shape (n, n_features)
    forest : ForestArrays
        ``n_groups`` forests of ``n_trees`` trees.
    block : int

    Returns
    -------
    float64 array of shape (n, n_groups)
    """
    n = x.shape[0]
    out = np.zeros((n, forest.roots.shape[0]))
    n_blocks = (n + block - 1) // block
    for b in numba.prange(n_blocks):
        _predict_block(x, b * block, min(n, (b + 1) * block), forest, out)
    return out


@numba.njit(cache=True)
def predict_serial(x, forest, block):
    """:func:`predict_parallel` without a parallel region (the blocks one after the other)."""
    n = x.shape[0]
    out = np.zeros((n, forest.roots.shape[0]))
    for start in range(0, n, block):
        _predict_block(x, start, min(n, start + block), forest, out)
    return out


def predict_reference(x, forest):
    """Mean over the trees of each forest of the leaf values, from :func:`apply_reference`.

    The reference of :func:`predict_serial` and :func:`predict_parallel`:
    the sum runs over the trees in their order, then is divided by
    ``n_trees``, as there (the results are equal bit for bit).

    Parameters
    ----------
    x : float32 array of shape (n, n_features)
    forest : ForestArrays
        ``n_groups`` forests of ``n_trees`` trees.

    Returns
    -------
    float64 array of shape (n, n_groups)
    """
    n_groups, n_trees = np.shape(forest.roots)
    out = np.zeros((np.shape(x)[0], n_groups))
    for g in range(n_groups):
        leaves = apply_reference(x, forest, g)
        for t in range(n_trees):
            out[:, g] += forest.value[leaves[:, t]]
        out[:, g] /= n_trees
    return out


# ---------------------------------------------------------------- apply
@numba.njit(inline="always")
def _apply_block(x, start, stop, forest, group, out):
    """Rows start:stop of :func:`apply_parallel` into ``out`` (n, n_trees): trees outside, rows inside."""
    roots = forest.roots[group]
    depth = forest.depth[group]
    feature, threshold, child = forest.feature, forest.threshold, forest.child
    nodes = np.empty(_LANES, dtype=np.uint64)
    full = start + (stop - start) // _LANES * _LANES
    for t in range(roots.size):
        root = np.uint64(roots[t])
        for first in range(start, full, _LANES):
            _descend(x, first, root, depth[t], feature, threshold, child, nodes)
            for g in range(_LANES):
                out[first + g, t] = nodes[g]
        for i in range(full, stop):
            out[i, t] = _leaf_of(x, i, root, feature, threshold, child)


@numba.njit(parallel=True, cache=True)
def apply_parallel(x, forest, group, block):
    """The leaf each row reaches in each tree of one forest, one block of rows per parallel iteration.

    Parameters
    ----------
    x : float32 array of shape (n, n_features)
    forest : ForestArrays
    group : int
        The forest, in ``[0, n_groups)``.
    block : int

    Returns
    -------
    int64 array of shape (n, n_trees)
    """
    n = x.shape[0]
    out = np.empty((n, forest.roots.shape[1]), dtype=np.int64)
    n_blocks = (n + block - 1) // block
    for b in numba.prange(n_blocks):
        _apply_block(x, b * block, min(n, (b + 1) * block), forest, group, out)
    return out


@numba.njit(cache=True)
def apply_serial(x, forest, group, block):
    """:func:`apply_parallel` without a parallel region (the blocks one after the other)."""
    n = x.shape[0]
    out = np.empty((n, forest.roots.shape[1]), dtype=np.int64)
    for start in range(0, n, block):
        _apply_block(x, start, min(n, start + block), forest, group, out)
    return out


def apply_reference(x, forest, group):
    """The leaf each row reaches in each tree of one forest, descending node by node in numpy.

    The reference of :func:`apply_serial` and :func:`apply_parallel`: every
    row not yet at a leaf moves to ``child[node]`` when ``x[feature[node]] <=
    threshold[node]``, to ``child[node] + 1`` otherwise; the tree depth is not
    used.

    Parameters
    ----------
    x : float32 array of shape (n, n_features)
    forest : ForestArrays
    group : int
        The forest, in ``[0, n_groups)``.

    Returns
    -------
    int64 array of shape (n, n_trees)
    """
    x = np.asarray(x, dtype=np.float32)
    feature, threshold = forest.feature, forest.threshold
    child = np.asarray(forest.child).astype(np.int64)
    roots = np.ravel(forest.roots[group])
    out = np.empty((x.shape[0], roots.size), dtype=np.int64)
    for t, root in enumerate(roots):
        nodes = np.full(x.shape[0], root, dtype=np.int64)
        moving = np.flatnonzero(child[nodes] != nodes)
        while moving.size:
            at = nodes[moving]
            nodes[moving] = child[at] + (x[moving, feature[at]] > threshold[at])
            moving = moving[child[nodes[moving]] != nodes[moving]]
        out[:, t] = nodes
    return out
