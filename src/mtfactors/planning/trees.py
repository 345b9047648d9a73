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
"""

from __future__ import annotations

import numba
import numpy as np
from llvmlite import ir as llvm_ir
from numba.extending import intrinsic

from .._threads import numba_threads

#: Targets whose variance in a node is at most this are constant (scikit-learn's EPSILON).
EPSILON = float(np.finfo(np.float64).eps)

# Rows that descend a tree together (independent descents in flight).
_LANES = 16
# Descend this many levels between checks whether all lanes reached a leaf.
_CHECK_EVERY = 8
# Inputs of at most this many rows are evaluated without a parallel region.
_SERIAL_ROWS = 8192
# Nodes of fewer rows are split by loops over the rows (all features at once);
# larger ones by a loop per feature (vectorised).
_SMALL_NODE = 32
# Node indices are uint32.
_MAX_NODES = 2**32 - 1
# Smallest and largest block of rows of an evaluation.
_MIN_BLOCK = 4096
_SERIAL_BLOCK = 131072
# Fast-math flags for the builder's reductions (reassociation lets LLVM
# vectorise them; no assumption about NaN or infinity). The functions that
# use them are not inlined at numba's level, which would drop the flags.
_REDUCTION_MATH = {"reassoc", "nsz", "contract"}


class Forests:
    """The trees of ``n_groups`` forests of ``n_trees`` trees each, in flat arrays.

    Build with :func:`build_forests` or :meth:`from_sklearn`; the layout is
    described in the module docstring.

    Attributes
    ----------
    roots : int64 array of shape (n_groups, n_trees)
    depth : int32 array of shape (n_groups, n_trees)
    feature : uint32 array of shape (n_nodes,)
    threshold : float32 array of shape (n_nodes,)
    child : uint32 array of shape (n_nodes,)
    value : float64 array of shape (n_nodes,)
    """

    def __init__(self, roots, depth, feature, threshold, child, value):
        self.roots = roots
        self.depth = depth
        self.feature = feature
        self.threshold = threshold
        self.child = child
        self.value = value
        self._counts = {}

    @property
    def n_nodes(self):
        return int(self.child.size)

    @property
    def n_groups(self):
        return int(self.roots.shape[0])

    @property
    def n_trees(self):
        return int(self.roots.shape[1])

    def is_leaf(self):
        """Bool array of shape (n_nodes,): which nodes are leaves."""
        return self.child == np.arange(self.n_nodes)

    @classmethod
    def from_sklearn(cls, forests):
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
        out = _from_node_lists(starts, left, right, feature, threshold, value.astype(np.float64))
        roots, depth, feature, threshold, child, value = out
        return cls(roots.reshape(sizes.shape), depth.reshape(sizes.shape), feature, threshold, child, value)

    # ---------------------------------------------------------- evaluation
    def predict(self, x, threads=1):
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
            kernel = _predict_parallel if parallel else _predict_serial
            return kernel(x, self.roots, self.depth, self.feature, self.threshold, self.child, self.value, block)

    def apply(self, x, group, threads=1):
        """The leaf each row reaches in each tree of one forest: int64 array of shape (n, n_trees)."""
        x = np.ascontiguousarray(x, dtype=np.float32)
        block, parallel = _block_size(x.shape[0], threads)
        with numba_threads(threads):
            kernel = _apply_parallel if parallel else _apply_serial
            return kernel(x, self.roots[group], self.depth[group], self.feature, self.threshold, self.child, block)

    def refresh(self, group, leaves, targets):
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


def build_forests(x, targets, groups, n_groups, *, n_trees, min_samples_leaf, seeds, threads=1):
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


def build_sorted(keys, targets, group_start, *, n_trees, min_samples_leaf, seeds, threads=1):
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
        out = _build_trees(keys, targets, group_start, tree_group, seeds.ravel(), int(min_samples_leaf),
                           offsets)
        roots, depth, feature, threshold, child, value = _compact(offsets, *out)
    shape = (n_groups, n_trees)
    return Forests(roots.reshape(shape), depth.reshape(shape), feature, threshold, child, value)


def float_keys(x):
    """int32 keys that order like the float32 values (``-0.0`` taken as ``+0.0``).

    The builder compares and takes minima and maxima of keys: integer
    reductions vectorise, float ones do not (NaN rules). Inputs must not be NaN.
    """
    bits = (np.asarray(x, dtype=np.float32) + np.float32(0.0)).view(np.int32)
    return np.where(bits >= 0, bits, bits ^ np.int32(0x7FFFFFFF)).astype(np.int32)


def locality_order(x, bits=10):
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
    return np.argsort(_morton_codes(x, low, (1 << bits) / span, bits), kind="stable")


# ---------------------------------------------------------------- kernels
@numba.njit(cache=True)
def _morton_codes(x, low, scale, bits):
    """Interleave the ``bits``-bit quantised features of each row into one code."""
    n, n_features = x.shape
    codes = np.zeros(n, dtype=np.uint64)
    top = (1 << bits) - 1
    one = np.uint64(1)
    for i in range(n):
        code = np.uint64(0)
        for k in range(n_features):
            q = np.uint64(min(max(np.int64((x[i, k] - low[k]) * scale[k]), 0), top))
            for b in range(bits):
                code |= ((q >> np.uint64(b)) & one) << np.uint64(b * n_features + k)
        codes[i] = code
    return codes


@numba.njit(inline="always")
def _next_uniform(state):
    """SplitMix64 (Steele, Lea and Flood 2014): advance ``state[0]``, return a double in [0, 1)."""
    z = state[0] + np.uint64(0x9E3779B97F4A7C15)
    state[0] = z
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    return np.float64(z >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@numba.njit(inline="always")
def _float32_at_most(t):
    """The largest float32 that is ``<= t`` (float64)."""
    t32 = np.float32(t)
    if np.float64(t32) > t:
        t32 = _float32_below(t32)
    return t32


@numba.njit(inline="always")
def _float32_below(value):
    """The largest float32 below a finite float32 (``np.nextafter`` towards -inf, without the libm call)."""
    bits = _bits_of_float32(value)
    if value > 0:
        return _float32_of_bits(bits - np.int32(1))
    if value < 0:
        return _float32_of_bits(bits + np.int32(1))
    return _float32_of_bits(np.int32(-2147483647))  # -0x7FFFFFFF: the negative smallest subnormal


@intrinsic
def _bits_of_float32(typingctx, value):
    """The bits of a float32 as an int32 (no conversion)."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], llvm_ir.IntType(32))

    return numba.types.int32(numba.types.float32), codegen


@intrinsic
def _float32_of_bits(typingctx, bits):
    """The float32 whose bits an int32 holds."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], llvm_ir.FloatType())

    return numba.types.float32(numba.types.int32), codegen


@numba.njit(inline="always")
def _key_to_float(key):
    """Inverse of :func:`float_keys` for one key."""
    return _float32_of_bits(key if key >= 0 else key ^ np.int32(0x7FFFFFFF))


@numba.njit(inline="always")
def _float_to_key(value):
    bits = _bits_of_float32(value + np.float32(0.0))
    return bits if bits >= 0 else bits ^ np.int32(0x7FFFFFFF)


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
    sampling), as scikit-learn's random visiting order does. Returns
    ``(feature, threshold, n_left)``, feature -1 when no drawn split leaves
    ``min_leaf`` rows on each side.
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
        low = np.float64(_key_to_float(lows[k]))
        high = np.float64(_key_to_float(highs[k]))
        cut = _float32_at_most(low + _next_uniform(state) * (high - low))
        if cut >= high:
            cut = _float32_below(np.float32(high))
        cuts[k] = _float_to_key(cut)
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
            if _next_uniform(state) * ties >= 1.0:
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


@numba.njit(inline="always")
def _partition(keys, ys, source, start, stop, feature, cut, n_left, destination):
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


@numba.njit(inline="always")
def _node_arrays(n):
    """feature (0: a leaf's), threshold, child, value of ``n`` nodes."""
    return (np.zeros(n, dtype=np.uint32), np.empty(n, dtype=np.float32), np.empty(n, dtype=np.uint32),
            np.empty(n, dtype=np.float64))


@numba.njit(parallel=True, cache=True)
def _build_trees(keys, targets, group_start, tree_group, seeds, min_leaf, offsets):
    n_features = keys.shape[0]
    n_total = offsets[-1]
    n_all_trees = tree_group.size
    feature, threshold, child, value = _node_arrays(n_total)
    n_nodes = np.zeros(n_all_trees, dtype=np.int64)
    depth = np.zeros(n_all_trees, dtype=np.int32)
    min_split = max(2, 2 * min_leaf)
    for t in numba.prange(n_all_trees):
        g = tree_group[t]
        lo = group_start[g]
        n = group_start[g + 1] - lo
        base = offsets[t]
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
        state[0] = seeds[t]
        # Pending nodes, depth first: at most one per leaf still to come.
        stack = np.empty((n // min_leaf + 2, 5), dtype=np.int64)  # start, stop, node, depth, buffer
        stack[0, 0] = 0
        stack[0, 1] = n
        stack[0, 2] = 0
        stack[0, 3] = 0
        stack[0, 4] = 0
        top = 1
        used = 1
        deepest = 0
        while top > 0:
            top -= 1
            start = stack[top, 0]
            stop = stack[top, 1]
            local = stack[top, 2]
            level = stack[top, 3]
            source = stack[top, 4]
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
            threshold[node] = _key_to_float(cut)
            child[node] = used
            # The right child takes this slot, the left child the next (popped first).
            _partition(cols, ys, source, start, stop, best, cut, n_left, destination)
            stack[top, 0] = start + n_left
            stack[top, 1] = stop
            stack[top, 2] = used + 1
            stack[top, 3] = level + 1
            stack[top, 4] = 1 - source
            stack[top + 1, 0] = start
            stack[top + 1, 1] = start + n_left
            stack[top + 1, 2] = used
            stack[top + 1, 3] = level + 1
            stack[top + 1, 4] = 1 - source
            top += 2
            used += 2
        n_nodes[t] = used
        depth[t] = deepest
    return n_nodes, depth, feature, threshold, child, value


@numba.njit(parallel=True, cache=True)
def _compact(offsets, n_nodes, depth, feature, threshold, child, value):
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
def _from_node_lists(starts, left, right, feature, threshold, value):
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
            out_threshold[new] = _float32_at_most(threshold[old])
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


@numba.njit(inline="always")
def _predict_block(x, start, stop, roots, depth, feature, threshold, child, value, out):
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
def _predict_parallel(x, roots, depth, feature, threshold, child, value, block):
    n = x.shape[0]
    out = np.zeros((n, roots.shape[0]))
    n_blocks = (n + block - 1) // block
    for b in numba.prange(n_blocks):
        _predict_block(x, b * block, min(n, (b + 1) * block), roots, depth, feature, threshold, child, value, out)
    return out


@numba.njit(cache=True)
def _predict_serial(x, roots, depth, feature, threshold, child, value, block):
    n = x.shape[0]
    out = np.zeros((n, roots.shape[0]))
    for start in range(0, n, block):
        _predict_block(x, start, min(n, start + block), roots, depth, feature, threshold, child, value, out)
    return out


@numba.njit(inline="always")
def _apply_block(x, start, stop, roots, depth, feature, threshold, child, out):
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
def _apply_parallel(x, roots, depth, feature, threshold, child, block):
    n = x.shape[0]
    out = np.empty((n, roots.size), dtype=np.int64)
    n_blocks = (n + block - 1) // block
    for b in numba.prange(n_blocks):
        _apply_block(x, b * block, min(n, (b + 1) * block), roots, depth, feature, threshold, child, out)
    return out


@numba.njit(cache=True)
def _apply_serial(x, roots, depth, feature, threshold, child, block):
    n = x.shape[0]
    out = np.empty((n, roots.size), dtype=np.int64)
    for start in range(0, n, block):
        _apply_block(x, start, min(n, start + block), roots, depth, feature, threshold, child, out)
    return out


def _block_size(n, threads):
    """Rows per block, and whether to run in parallel.

    A block keeps a tree in cache while its rows descend; one or two blocks
    per thread keep the threads busy; small inputs run without a parallel
    region (its start and end cost more than they save).
    """
    parallel = n > _SERIAL_ROWS and threads > 1
    per_block = -(-n // (2 * threads)) if parallel else _SERIAL_BLOCK
    return max(_MIN_BLOCK, min(_SERIAL_BLOCK, per_block)), parallel
