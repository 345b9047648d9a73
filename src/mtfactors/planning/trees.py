"""Extremely randomised regression trees in flat arrays: builder and evaluator.

Fitted-Q (``fqi.py``) fits one forest per action at every iteration and
evaluates all of them at every next state; this module holds both halves.

**Builder** (:func:`build_forests`): Extra Trees of Geurts, Ernst and
Wehenkel (2006), the regressor of Ernst et al. (2005). At a node, for every
input feature that is not constant in the node (K = all features, like
scikit-learn's ``max_features=1.0``), one threshold is drawn uniformly
between the node's minimum and maximum of that feature; of the candidate
splits that leave at least ``min_samples_leaf`` rows on each side, the one
with the largest variance reduction wins (ties, common in small nodes, go
to a random one of the tied features, like scikit-learn's random order of
visiting them). A node is a leaf, holding the
mean of its rows' targets, when it has fewer than
``max(2, 2 * min_samples_leaf)`` rows, when its targets are constant (the
variance at most machine epsilon), when its inputs are constant, or when no
drawn split leaves ``min_samples_leaf`` rows on both sides. These are
scikit-learn's rules for ``ExtraTreesRegressor(max_features=1.0,
bootstrap=False)`` (its ``min_samples_split=2`` default, raised to
``2 * min_samples_leaf`` by the leaf constraint), with one difference: a
feature is constant here when its minimum equals its maximum, there when
they differ by at most 1e-7. The trees are the same in distribution, not
bit for bit (other random numbers); ``tests/test_trees.py`` holds them to
scikit-learn's held-out error.

Every tree is built from its own 64-bit seed by its own random stream
(SplitMix64), and all the trees of all the forests are built in one
parallel region over the trees, so the result does not depend on the number
of threads. Each tree works on its own column-major copy of its rows, as
int32 keys that order like the float32 inputs (:func:`float_keys`: integer
minima and maxima vectorise, float ones do not), with the targets beside
them; the tree grows depth first and a split moves its node's rows, stably,
into a second buffer (the children's rows then lie in order there), so every
pass over a node's rows reads memory in order. Nodes of fewer than
``_SMALL_NODE`` rows are handled by loops over the rows, larger ones by a
vectorised loop per feature.

**Layout** (:class:`Forests`): the trees of ``n_groups`` forests of
``n_trees`` trees each, in flat arrays indexed by node:

* ``child[node]``: the left child; the right child is ``child[node] + 1``.
  A leaf is its own child (``child[leaf] == leaf``), with threshold
  ``+inf``, so a row that reached it stays there.
* ``feature[node]`` (uint32), ``threshold[node]`` (float32): a row goes left
  when ``x[feature] <= threshold``, right otherwise. Inputs are float32; a
  float64 threshold ``t`` is stored as the largest float32 ``<= t``, which
  sends every float32 input the same way.
* ``value[node]`` (float64): the mean target of the node's training rows.
* ``roots[g, t]`` and ``depth[g, t]``: root node and depth of tree ``t`` of
  forest ``g``.

Children are allocated in pairs in depth-first order, so a path from the
root stays in nearby memory. scikit-learn's trees are converted into the
same layout (:meth:`Forests.from_sklearn`): both backends of Fitted-Q share
the evaluator.

**Evaluator** (:meth:`Forests.predict`, :meth:`Forests.apply`): rows in
blocks (one parallel region over the blocks); within a block the trees run
outside and the rows inside, so one tree stays in cache for the whole
block; rows descend 16 at a time, without branches (``node = child[node] +
(x > threshold)``), so the 16 independent descents overlap in the
processor instead of waiting on mispredicted branches. Rows that are close
in space take similar paths; :func:`locality_order` gives an order that
keeps them together (Fitted-Q sorts its fixed next states by it once).
Each row's sum runs over the trees in a fixed order, so the result does not
depend on the number of threads.

The numba loops live in three private modules, each kernel beside the
numpy reference the tests hold it to: :mod:`mtfactors.planning._tree_bits`
(float keys, the random stream, Morton codes), :mod:`mtfactors.planning._tree_build`
(the builder; its reference is scikit-learn) and
:mod:`mtfactors.planning._tree_eval` (the evaluator). The kernels take the
layout as one :class:`ForestArrays`; this module holds the rules, the layout
and the checks.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from .._threads import numba_threads
from . import _tree_build, _tree_eval
from ._tree_bits import float_keys, morton_codes
from ._tree_build import EPSILON

__all__ = ["EPSILON", "ForestArrays", "Forests", "build_forests", "build_sorted", "float_keys", "locality_order"]

# Inputs of at most this many rows are evaluated without a parallel region.
_SERIAL_ROWS = 8192
# Node indices are uint32.
_MAX_NODES = 2**32 - 1
# Smallest and largest block of rows of an evaluation.
_MIN_BLOCK = 4096
_SERIAL_BLOCK = 131072


class ForestArrays(NamedTuple):
    """The flat arrays of ``n_groups`` forests of ``n_trees`` trees each, as the kernels take them.

    The layout is described in the module docstring; the kernels of
    :mod:`mtfactors.planning._tree_eval` take one of these instead of six
    arrays (as pynndescent's kernels take its ``FlatTree``).

    Attributes
    ----------
    roots : int64 array of shape (n_groups, n_trees)
        Root node of each tree.
    depth : int32 array of shape (n_groups, n_trees)
        Depth of each tree's deepest leaf.
    feature : uint32 array of shape (n_nodes,)
    threshold : float32 array of shape (n_nodes,)
    child : uint32 array of shape (n_nodes,)
        The left child; the right child is ``child + 1``; a leaf is its own child.
    value : float64 array of shape (n_nodes,)
    """

    roots: np.ndarray
    depth: np.ndarray
    feature: np.ndarray
    threshold: np.ndarray
    child: np.ndarray
    value: np.ndarray


class Forests:
    """The trees of ``n_groups`` forests of ``n_trees`` trees each, in flat arrays.

    Build with :func:`build_forests` or :meth:`from_sklearn`; the layout is
    described in the module docstring.

    Parameters
    ----------
    roots, depth, feature, threshold, child, value : ndarray
        The fields of :class:`ForestArrays`.

    Attributes
    ----------
    arrays : ForestArrays
        The six arrays below, as one tuple (what the kernels take).
    roots : int64 array of shape (n_groups, n_trees)
    depth : int32 array of shape (n_groups, n_trees)
    feature : uint32 array of shape (n_nodes,)
    threshold : float32 array of shape (n_nodes,)
    child : uint32 array of shape (n_nodes,)
    value : float64 array of shape (n_nodes,)
    """

    def __init__(self, roots: np.ndarray, depth: np.ndarray, feature: np.ndarray, threshold: np.ndarray,
                 child: np.ndarray, value: np.ndarray) -> None:
        self.arrays = ForestArrays(roots, depth, feature, threshold, child, value)
        self._counts: dict[int, np.ndarray] = {}

    @property
    def roots(self) -> np.ndarray:
        return self.arrays.roots

    @property
    def depth(self) -> np.ndarray:
        return self.arrays.depth

    @property
    def feature(self) -> np.ndarray:
        return self.arrays.feature

    @property
    def threshold(self) -> np.ndarray:
        return self.arrays.threshold

    @property
    def child(self) -> np.ndarray:
        return self.arrays.child

    @property
    def value(self) -> np.ndarray:
        return self.arrays.value

    @property
    def n_nodes(self) -> int:
        return int(self.child.size)

    @property
    def n_groups(self) -> int:
        return int(self.roots.shape[0])

    @property
    def n_trees(self) -> int:
        return int(self.roots.shape[1])

    def is_leaf(self) -> np.ndarray:
        """Bool array of shape (n_nodes,): which nodes are leaves."""
        return self.child == np.arange(self.n_nodes)

    @classmethod
    def from_sklearn(cls, forests: Sequence[Any]) -> Forests:
        """The trees of fitted scikit-learn forests (one per group, equally many trees each)."""
        trees = [[estimator.tree_ for estimator in forest.estimators_] for forest in forests]
        if len({len(row) for row in trees}) != 1:
            raise ValueError("every forest must have the same number of trees")
        sizes = np.array([[tree.node_count for tree in row] for row in trees], dtype=np.int64)
        starts = np.concatenate([[0], np.cumsum(sizes.ravel())])
        if starts[-1] >= _MAX_NODES:
            raise ValueError(f"the forests have {starts[-1]} nodes, more than the layout's {_MAX_NODES}")
        left = np.concatenate([tree.children_left for row in trees for tree in row]).astype(np.int64)
        right = np.concatenate([tree.children_right for row in trees for tree in row]).astype(np.int64)
        feature = np.concatenate([tree.feature for row in trees for tree in row]).astype(np.int64)
        threshold = np.concatenate([tree.threshold for row in trees for tree in row]).astype(np.float64)
        value = np.concatenate([tree.value.reshape(tree.node_count) for row in trees for tree in row])
        out = _tree_build.from_node_lists(starts, left, right, feature, threshold, value.astype(np.float64))
        roots, depth, feature, threshold, child, value = out
        return cls(roots.reshape(sizes.shape), depth.reshape(sizes.shape), feature, threshold, child, value)

    # ---------------------------------------------------------- evaluation
    def predict(self, x: ArrayLike, threads: int = 1) -> np.ndarray:
        """Mean over the trees of each forest.

        Parameters
        ----------
        x : float32 array of shape (n, n_features)
        threads : int
            Threads of the parallel path (the result does not depend on it).

        Returns
        -------
        ndarray of shape (n, n_groups)
        """
        x = np.ascontiguousarray(x, dtype=np.float32)
        block, parallel = _block_size(x.shape[0], threads)
        with numba_threads(threads):
            kernel = _tree_eval.predict_parallel if parallel else _tree_eval.predict_serial
            return kernel(x, self.arrays, block)

    def apply(self, x: ArrayLike, group: int, threads: int = 1) -> np.ndarray:
        """The leaf each row reaches in each tree of one forest: int64 array of shape (n, n_trees)."""
        x = np.ascontiguousarray(x, dtype=np.float32)
        block, parallel = _block_size(x.shape[0], threads)
        with numba_threads(threads):
            kernel = _tree_eval.apply_parallel if parallel else _tree_eval.apply_serial
            return kernel(x, self.arrays, group, block)

    def refresh(self, group: int, leaves: np.ndarray, targets: ArrayLike) -> None:
        """Leaf values of one forest := the mean target of the rows in them.

        ``leaves`` (n, n_trees) is :meth:`apply` of the rows whose targets
        are given; leaves no row reaches keep their value. The counts per
        leaf are kept from the first call for the group (the frozen-structure
        iterations call it with the same rows every time).
        """
        if group not in self._counts:
            self._counts[group] = np.bincount(leaves.ravel(), minlength=self.n_nodes)
        counts = self._counts[group]
        sums = np.bincount(leaves.ravel(), weights=np.repeat(targets, leaves.shape[1]), minlength=self.n_nodes)
        used = counts > 0
        self.value[used] = sums[used] / counts[used]


def build_forests(x: ArrayLike, targets: ArrayLike, groups: ArrayLike, n_groups: int, *, n_trees: int,
                  min_samples_leaf: int, seeds: ArrayLike, threads: int = 1) -> Forests:
    """Extra-Trees forests, one per group of rows, built in one parallel region.

    Parameters
    ----------
    x : array of shape (n, n_features)
        Inputs (used as float32, like scikit-learn's trees).
    targets : array of shape (n,)
        Regression targets (float64).
    groups : int array of shape (n,)
        The forest each row trains, in ``[0, n_groups)``; every group needs
        at least one row.
    n_groups : int
    n_trees : int
        Trees per forest.
    min_samples_leaf : int
        Fewest rows in a leaf.
    seeds : uint64 array of shape (n_groups, n_trees)
        One seed per tree.
    threads : int
        Threads (the result does not depend on it).

    Returns
    -------
    Forests
    """
    x = np.asarray(x, dtype=np.float32)
    targets = np.asarray(targets, dtype=np.float64)
    groups = np.asarray(groups, dtype=np.int64)
    seeds = np.asarray(seeds, dtype=np.uint64)
    if x.ndim != 2 or targets.shape != (x.shape[0],) or groups.shape != (x.shape[0],):
        raise ValueError(
            f"x must have shape (n, n_features) and targets, groups shape (n,); got {x.shape}, "
            f"{targets.shape}, {groups.shape}"
        )
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(targets))):
        raise ValueError("x and targets must be finite (as float32 and float64)")
    if seeds.shape != (n_groups, n_trees):
        raise ValueError(f"seeds must have shape ({n_groups}, {n_trees}), got {seeds.shape}")
    if min_samples_leaf < 1:
        raise ValueError(f"min_samples_leaf must be >= 1, got {min_samples_leaf}")
    if groups.size and (groups.min() < 0 or groups.max() >= n_groups):
        raise ValueError(f"groups must lie in [0, {n_groups}), got values in [{groups.min()}, {groups.max()}]")
    counts = np.bincount(groups, minlength=n_groups)
    if counts.min(initial=1) < 1 or counts.size != n_groups:
        raise ValueError(f"every group needs at least one row; group sizes {counts.tolist()}")
    order = np.argsort(groups, kind="stable")
    keys = np.ascontiguousarray(float_keys(x[order].T))
    sorted_targets = np.ascontiguousarray(targets[order])
    group_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    return build_sorted(keys, sorted_targets, group_start, n_trees=n_trees,
                        min_samples_leaf=min_samples_leaf, seeds=seeds, threads=threads)


def build_sorted(keys: np.ndarray, targets: np.ndarray, group_start: np.ndarray, *, n_trees: int,
                 min_samples_leaf: int, seeds: np.ndarray, threads: int = 1) -> Forests:
    """:func:`build_forests` on rows already sorted by group, as keys.

    ``keys`` is :func:`float_keys` of the inputs, int32 of shape
    (n_features, n), C-contiguous (one row per feature); group ``g`` holds
    rows ``group_start[g]:group_start[g+1]``; ``targets`` (n,) float64 in
    the same order. Fitted-Q sorts and converts its rows once and calls this
    at every iteration.
    """
    n_groups = group_start.size - 1
    sizes = np.diff(group_start)
    tree_group = np.repeat(np.arange(n_groups, dtype=np.int64), n_trees)
    # At most n // leaf leaves, so at most 2 * (n // leaf) - 1 nodes per tree.
    capacity = np.maximum(2 * (sizes[tree_group] // min_samples_leaf) - 1, 1)
    offsets = np.concatenate([[0], np.cumsum(capacity)]).astype(np.int64)
    if offsets[-1] >= _MAX_NODES:
        raise ValueError(f"the forests could need {offsets[-1]} nodes, more than the layout's {_MAX_NODES}")
    with numba_threads(threads):
        out = _tree_build.build_trees(keys, targets, group_start, tree_group, seeds.ravel(), int(min_samples_leaf),
                                      offsets)
        roots, depth, feature, threshold, child, value = _tree_build.compact(offsets, *out)
    shape = (n_groups, n_trees)
    return Forests(roots.reshape(shape), depth.reshape(shape), feature, threshold, child, value)


def locality_order(x: ArrayLike, bits: int = 10) -> np.ndarray:
    """An order of the rows that keeps rows close in space together.

    The Z-order (Morton) curve over the features scaled to ``[0, 1]`` and
    quantised to ``bits`` bits each: evaluating the rows in this order makes
    consecutive rows take similar paths down the trees (fewer cache misses).

    Parameters
    ----------
    x : array of shape (n, n_features)

    Returns
    -------
    int64 array of shape (n,): a permutation of the rows.
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    n_features = x.shape[1]
    bits = max(1, min(bits, 63 // max(n_features, 1)))
    low = x.min(axis=0)
    span = x.max(axis=0) - low
    span[span == 0] = 1.0
    return np.argsort(morton_codes(x, low, (1 << bits) / span, bits), kind="stable")


def _block_size(n, threads):
    """Rows per block, and whether to run in parallel.

    A block keeps a tree in cache while its rows descend; one or two blocks
    per thread keep the threads busy; small inputs run without a parallel
    region (its start and end cost more than they save).
    """
    parallel = n > _SERIAL_ROWS and threads > 1
    per_block = -(-n // (2 * threads)) if parallel else _SERIAL_BLOCK
    return max(_MIN_BLOCK, min(_SERIAL_BLOCK, per_block)), parallel
