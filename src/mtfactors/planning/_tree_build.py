"""The builder of the extremely randomised trees: its numba kernels and what each is held to.

:mod:`mtfactors.planning.trees` states the builder's rules (scikit-learn's
``ExtraTreesRegressor`` with ``max_features=1.0``, no bootstrap) and checks
the inputs; this module holds the loops. Its roles are scikit-learn's
(``sklearn/tree/_splitter.pyx``, ``_tree.pyx``), one function each:

* **the splitter and criterion** (:func:`_draw_split`): one uniform
  threshold per non-constant feature, the largest variance reduction wins;
* **the partitioner** (:func:`partition`): reference a stable sort of the
  rows by side (``tests/test_kernels_trees.py``);
* **the tree builder** (:func:`_grow_tree`, one tree depth first from an
  explicit stack of pending nodes) and :func:`build_trees` (every tree of
  every forest in one parallel region), then :func:`compact` (the trees'
  reserved node ranges closed up into the flat layout of
  :class:`~mtfactors.planning.trees.ForestArrays`): reference
  scikit-learn's ``ExtraTreesRegressor``, the same rules with other random
  numbers (``tests/test_trees.py``: held-out error and exact properties of
  the trees);
* **the converter** (:func:`from_node_lists`, scikit-learn's trees in the
  same layout): reference scikit-learn's own ``predict`` and ``apply`` of
  the converted trees (``tests/test_trees.py``, ``tests/test_kernels_trees.py``).

The keys, the random stream and the threshold rounding are
:mod:`mtfactors.planning._tree_bits`'. Arrays are the layout's:
``feature`` uint32, ``threshold`` float32, ``child`` uint32, ``value``
float64, all of shape (n_nodes,).
"""

from __future__ import annotations

import numba
import numpy as np

from ._tree_bits import float32_at_most, float32_below, float_to_key, key_to_float, next_uniform

#: Targets whose variance in a node is at most this are constant (scikit-learn's EPSILON).
EPSILON = float(np.finfo(np.float64).eps)

# Nodes of fewer rows are split by loops over the rows (all features at once);
# larger ones by a loop per feature (vectorised).
_SMALL_NODE = 32
# Fast-math flags for the builder's reductions (reassociation lets LLVM
# vectorise them; no assumption about NaN or infinity). The functions that
# use them are not inlined at numba's level, which would drop the flags.
_REDUCTION_MATH = {"reassoc", "nsz", "contract"}
# The columns of the builder's stack of pending nodes (numba folds these
# globals into constants): the node's rows start:stop, its index in the
# tree, its depth, and the buffer (0 or 1) that holds its rows.
_START, _STOP, _NODE, _DEPTH, _BUFFER = range(5)


# ---------------------------------------------------------------- splitter and criterion
@numba.njit(fastmath=_REDUCTION_MATH, cache=True)
def _mean(y):
    total = 0.0
    for i in range(y.size):
        total += y[i]
    return total / y.size


@numba.njit(fastmath=_REDUCTION_MATH, cache=True)
def _mean_and_variance(y):
    total = 0.0
    for i in range(y.size):
        total += y[i]
    mean = total / y.size
    spread = 0.0
    for i in range(y.size):
        spread += (y[i] - mean) * (y[i] - mean)
    return mean, spread / y.size


@numba.njit(cache=True)
def _key_range(keys):
    low = keys[0]
    high = keys[0]
    for i in range(1, keys.size):
        low = min(low, keys[i])
        high = max(high, keys[i])
    return low, high


@numba.njit(fastmath=_REDUCTION_MATH, cache=True)
def _left_count_and_sum(keys, y, cut):
    count = 0
    total = 0.0
    for i in range(keys.size):
        left = keys[i] <= cut
        count += left
        total += y[i] if left else 0.0
    return count, total


@numba.njit(inline="always")
def _draw_split(keys, y, start, stop, total, min_leaf, state, lows, highs, cuts, counts, sums):
    """Draw one threshold per feature not constant in rows start:stop; the best valid split.

    Ties (common in small nodes: with two rows every split separates them
    alike) go to a uniformly random one of the tied features (reservoir
    sampling), as scikit-learn's random visiting order does.

    Parameters
    ----------
    keys : int32 array of shape (n_features, n)
        The rows of one buffer, one row of keys per feature.
    y : float64 array of shape (n,)
    start, stop : int
        The node's rows.
    total : float
        Sum of ``y[start:stop]``.
    min_leaf : int
    state : uint64 array of shape (1,)
        The tree's random stream (:func:`~mtfactors.planning._tree_bits.next_uniform`).
    lows, highs, cuts, counts, sums : arrays of shape (n_features,)
        Work arrays, overwritten: each feature's smallest and largest key in
        the node and the key of its drawn threshold (int32), its rows left
        of the cut (int64) and their target sum (float64). Separate arrays,
        not one NamedTuple: bundled (and unpacked at every node), they made
        the builder measurably slower.

    Returns
    -------
    ``(feature, threshold key, n_left)``; feature -1 when no drawn split
    leaves ``min_leaf`` rows on each side.
    """
    n_features = keys.shape[0]
    n = stop - start
    small = n < _SMALL_NODE
    if small:
        _small_ranges(keys, start, stop, lows, highs)
    else:
        for k in range(n_features):
            lows[k], highs[k] = _key_range(keys[k, start:stop])
    candidates = 0
    for k in range(n_features):
        if lows[k] == highs[k]:
            cuts[k] = highs[k]  # constant in this node: no candidate (nothing lies above the cut)
            continue
        candidates += 1
        low = np.float64(key_to_float(lows[k]))
        high = np.float64(key_to_float(highs[k]))
        cut = float32_at_most(low + next_uniform(state) * (high - low))
        if cut >= high:
            cut = float32_below(np.float32(high))
        cuts[k] = float_to_key(cut)
    if candidates == 0:
        return -1, np.int32(0), 0
    if small:
        _small_left_counts_and_sums(keys, y, start, stop, cuts, counts, sums)
    else:
        for k in range(n_features):
            if lows[k] != highs[k]:
                counts[k], sums[k] = _left_count_and_sum(keys[k, start:stop], y[start:stop], cuts[k])
    best = -1
    best_proxy = -np.inf
    best_count = 0
    ties = 0
    for k in range(n_features):
        count = counts[k]
        if lows[k] == highs[k] or count < min_leaf or n - count < min_leaf:
            continue
        left_sum = sums[k]
        right_sum = total - left_sum
        # Variance reduction = (proxy - total^2 / n) / n: the largest proxy wins.
        proxy = left_sum * left_sum / count + right_sum * right_sum / (n - count)
        if proxy > best_proxy:
            ties = 1
        elif proxy == best_proxy:
            ties += 1
            if next_uniform(state) * ties >= 1.0:
                continue  # keep the earlier one, with probability 1 - 1/ties
        else:
            continue
        best_proxy = proxy
        best = k
        best_count = count
    if best < 0:
        return -1, np.int32(0), 0
    return best, cuts[best], best_count


@numba.njit(inline="always")
def _small_ranges(keys, start, stop, lows, highs):
    """Every feature's key range over a few rows, in one pass over the rows."""
    n_features = keys.shape[0]
    for k in range(n_features):
        lows[k] = keys[k, start]
        highs[k] = keys[k, start]
    for i in range(start + 1, stop):
        for k in range(n_features):
            v = keys[k, i]
            lows[k] = min(lows[k], v)
            highs[k] = max(highs[k], v)


@numba.njit(inline="always")
def _small_left_counts_and_sums(keys, y, start, stop, cuts, counts, sums):
    """Every feature's rows and target sum left of its cut, over a few rows in one pass."""
    n_features = keys.shape[0]
    for k in range(n_features):
        counts[k] = 0
        sums[k] = 0.0
    for i in range(start, stop):
        for k in range(n_features):
            if keys[k, i] <= cuts[k]:
                counts[k] += 1
                sums[k] += y[i]


# ---------------------------------------------------------------- partitioner
@numba.njit(inline="always")
def partition(keys, ys, source, start, stop, feature, cut, n_left, destination):
    """Stable partition of rows start:stop by ``key[feature] <= cut``, from buffer ``source`` into the other."""
    n = stop - start
    target = 1 - source
    if n < _SMALL_NODE:
        left = start
        right = start + n_left
        for i in range(start, stop):
            goes_left = keys[source, feature, i] <= cut
            j = left if goes_left else right
            for k in range(keys.shape[1]):
                keys[target, k, j] = keys[source, k, i]
            ys[target, j] = ys[source, i]
            if goes_left:
                left += 1
            else:
                right += 1
        return
    left = np.uint32(0)
    right = np.uint32(n_left)
    column = keys[source, feature, start:stop]
    for i in range(n):
        goes_left = np.uint32(column[i] <= cut)
        destination[i] = right + goes_left * (left - right)
        left += goes_left
        right += np.uint32(1) - goes_left
    for k in range(keys.shape[1]):
        _scatter(keys[source, k, start:stop], keys[target, k, start:stop], destination)
    _scatter(ys[source, start:stop], ys[target, start:stop], destination)


@numba.njit(cache=True)
def _scatter(source, target, destination):
    """``target[destination[i]] = source[i]`` (unsigned indices: no wraparound checks)."""
    for i in range(source.size):
        target[destination[i]] = source[i]


# ---------------------------------------------------------------- builder
@numba.njit(inline="always")
def _node_arrays(n):
    """feature (0: a leaf's), threshold, child, value of ``n`` nodes."""
    return (np.zeros(n, dtype=np.uint32), np.empty(n, dtype=np.float32), np.empty(n, dtype=np.uint32),
            np.empty(n, dtype=np.float64))


@numba.njit(inline="always")
def _grow_tree(keys, targets, lo, n, seed, min_leaf, base, feature, threshold, child, value):
    """Grow one tree depth first on rows lo:lo+n, into the nodes from ``base``; returns ``(n_nodes, depth)``.

    Parameters
    ----------
    keys : int32 array of shape (n_features, n_rows)
        :func:`~mtfactors.planning._tree_bits.float_keys` of all the inputs.
    targets : float64 array of shape (n_rows,)
    lo, n : int
        The tree's rows, ``lo:lo + n``.
    seed : uint64
        Seed of the tree's random stream.
    min_leaf : int
    base : int
        The first node of the tree's reserved range (its root).
    feature, threshold, child, value : arrays of shape (n_nodes,)
        Written in place from ``base`` on; ``child`` holds indices local to
        the tree (``child[base + i] = j``: node ``base + j``).

    Returns
    -------
    n_nodes : int
        Nodes used, at most the reserved range's size.
    depth : int
        Depth of the deepest leaf.

    Notes
    -----
    The arrays are whole, with indices ``lo`` and ``base``, not slices:
    slices (a strided 2-D view of ``keys``) make the builder a little slower.
    """
    n_features = keys.shape[0]
    min_split = max(2, 2 * min_leaf)
    # Two buffers: a node's rows live in one, its children's in the other.
    cols = np.empty((2, n_features, n), dtype=np.int32)
    ys = np.empty((2, n), dtype=np.float64)
    for k in range(n_features):
        for i in range(n):
            cols[0, k, i] = keys[k, lo + i]
    for i in range(n):
        ys[0, i] = targets[lo + i]
    destination = np.empty(n, dtype=np.uint32)
    lows = np.empty(n_features, dtype=np.int32)
    highs = np.empty(n_features, dtype=np.int32)
    cuts = np.empty(n_features, dtype=np.int32)
    counts = np.empty(n_features, dtype=np.int64)
    sums = np.empty(n_features, dtype=np.float64)
    state = np.empty(1, dtype=np.uint64)
    state[0] = seed
    # Pending nodes, depth first: at most one per leaf still to come.
    stack = np.empty((n // min_leaf + 2, 5), dtype=np.int64)
    stack[0, _START] = 0
    stack[0, _STOP] = n
    stack[0, _NODE] = 0
    stack[0, _DEPTH] = 0
    stack[0, _BUFFER] = 0
    top = 1
    used = 1
    deepest = 0
    while top > 0:
        top -= 1
        start = stack[top, _START]
        stop = stack[top, _STOP]
        local = stack[top, _NODE]
        level = stack[top, _DEPTH]
        source = stack[top, _BUFFER]
        deepest = max(deepest, level)
        node = base + local
        best = -1
        cut = np.int32(0)
        n_left = 0
        if stop - start < min_split:
            value[node] = _mean(ys[source, start:stop])
        else:
            mean, variance = _mean_and_variance(ys[source, start:stop])
            value[node] = mean
            if variance > EPSILON:
                best, cut, n_left = _draw_split(cols[source], ys[source], start, stop, mean * (stop - start),
                                                min_leaf, state, lows, highs, cuts, counts, sums)
        if best < 0:
            feature[node] = 0
            threshold[node] = np.inf
            child[node] = local
            continue
        feature[node] = best
        threshold[node] = key_to_float(cut)
        child[node] = used
        # The right child takes this slot, the left child the next (popped first).
        partition(cols, ys, source, start, stop, best, cut, n_left, destination)
        stack[top, _START] = start + n_left
        stack[top, _STOP] = stop
        stack[top, _NODE] = used + 1
        stack[top, _DEPTH] = level + 1
        stack[top, _BUFFER] = 1 - source
        stack[top + 1, _START] = start
        stack[top + 1, _STOP] = start + n_left
        stack[top + 1, _NODE] = used
        stack[top + 1, _DEPTH] = level + 1
        stack[top + 1, _BUFFER] = 1 - source
        top += 2
        used += 2
    return used, deepest


@numba.njit(parallel=True, cache=True)
def build_trees(keys, targets, group_start, tree_group, seeds, min_leaf, offsets):
    """Grow every tree of every forest, one tree per parallel iteration, into its reserved node range.

    Parameters
    ----------
    keys : int32 array of shape (n_features, n)
        :func:`~mtfactors.planning._tree_bits.float_keys` of the inputs, rows sorted by group.
    targets : float64 array of shape (n,)
    group_start : int64 array of shape (n_groups + 1,)
        Group ``g`` holds rows ``group_start[g]:group_start[g + 1]``.
    tree_group : int64 array of shape (n_all_trees,)
        The group of each tree.
    seeds : uint64 array of shape (n_all_trees,)
    min_leaf : int
    offsets : int64 array of shape (n_all_trees + 1,)
        Tree ``t`` may use nodes ``offsets[t]:offsets[t + 1]``.

    Returns
    -------
    n_nodes (n_all_trees,) int64, depth (n_all_trees,) int32, and feature,
    threshold, child (local to the tree), value of shape (offsets[-1],)
    """
    n_all_trees = tree_group.size
    feature, threshold, child, value = _node_arrays(offsets[-1])
    n_nodes = np.zeros(n_all_trees, dtype=np.int64)
    depth = np.zeros(n_all_trees, dtype=np.int32)
    for t in numba.prange(n_all_trees):
        lo = group_start[tree_group[t]]
        n = group_start[tree_group[t] + 1] - lo
        used, deepest = _grow_tree(keys, targets, lo, n, seeds[t], min_leaf, offsets[t], feature, threshold, child,
                                   value)
        n_nodes[t] = used
        depth[t] = deepest
    return n_nodes, depth, feature, threshold, child, value


@numba.njit(parallel=True, cache=True)
def compact(offsets, n_nodes, depth, feature, threshold, child, value):
    """Close the gaps between the trees' reserved ranges; children become global indices."""
    n_all_trees = n_nodes.size
    starts = np.zeros(n_all_trees + 1, dtype=np.int64)
    for t in range(n_all_trees):
        starts[t + 1] = starts[t] + n_nodes[t]
    total = starts[-1]
    out_feature, out_threshold, out_child, out_value = _node_arrays(total)
    for t in numba.prange(n_all_trees):
        source = offsets[t]
        target = starts[t]
        for j in range(n_nodes[t]):
            out_feature[target + j] = feature[source + j]
            out_threshold[target + j] = threshold[source + j]
            out_child[target + j] = child[source + j] + target
            out_value[target + j] = value[source + j]
    return starts[:-1].copy(), depth, out_feature, out_threshold, out_child, out_value


@numba.njit(cache=True)
def from_node_lists(starts, left, right, feature, threshold, value):
    """scikit-learn's trees (node lists, children anywhere) in the pairwise layout."""
    n_all_trees = starts.size - 1
    total = starts[-1]
    out_feature, out_threshold, out_child, out_value = _node_arrays(total)
    roots = np.empty(n_all_trees, dtype=np.int64)
    depth = np.zeros(n_all_trees, dtype=np.int32)
    stack = np.empty((total + 1, 3), dtype=np.int64)  # old node, new node, depth
    for t in range(n_all_trees):
        base = starts[t]
        roots[t] = base
        stack[0, 0] = 0
        stack[0, 1] = base
        stack[0, 2] = 0
        top = 1
        used = base + 1
        while top > 0:
            top -= 1
            old = base + stack[top, 0]
            new = stack[top, 1]
            level = stack[top, 2]
            depth[t] = max(depth[t], level)
            out_value[new] = value[old]
            if left[old] < 0:
                out_threshold[new] = np.inf
                out_child[new] = new
                continue
            out_feature[new] = feature[old]
            out_threshold[new] = float32_at_most(threshold[old])
            out_child[new] = used
            stack[top, 0] = right[old]
            stack[top, 1] = used + 1
            stack[top, 2] = level + 1
            stack[top + 1, 0] = left[old]
            stack[top + 1, 1] = used
            stack[top + 1, 2] = level + 1
            top += 2
            used += 2
    return roots, depth, out_feature, out_threshold, out_child, out_value
