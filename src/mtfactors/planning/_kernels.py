"""The numba kernels of the extremely randomised trees, each beside a plain-numpy reference.

:mod:`mtfactors.planning.trees` holds the maths (the rules of the builder,
the flat layout of :class:`~mtfactors.planning.trees.Forests`, the checks
of the public entry points); this module holds the loops it runs, and for
each of them the reference the tests hold it to:

* **float keys** (:func:`float_to_key`, :func:`key_to_float`,
  :func:`float32_at_most`, :func:`float32_below`): numpy's bit views and
  ``np.nextafter`` (:func:`float_keys`, which the builder also uses to convert
  its inputs, :func:`keys_to_floats`, :func:`float32_at_most_reference`);
* **the random stream** (:func:`next_uniform`, SplitMix64):
  :func:`splitmix64_reference`;
* **the Z-order** (:func:`morton_codes`): :func:`morton_codes_reference`;
* **the builder** (:func:`build_trees`, :func:`compact`): scikit-learn's
  ``ExtraTreesRegressor``, the same rules with other random numbers
  (``tests/test_trees.py``: held-out error and exact properties of the trees);
  :func:`partition`: a stable sort by side; :func:`from_node_lists`:
  scikit-learn's own ``predict`` and ``apply`` of the converted trees;
* **the evaluator** (:func:`predict_serial`, :func:`predict_parallel`,
  :func:`apply_serial`, :func:`apply_parallel`): :func:`predict_reference`
  and :func:`apply_reference`, which descend every tree node by node with
  vectorised numpy and sum over the trees in the kernels' order (the
  results are equal bit for bit).

Arrays are the layout's: ``feature`` uint32, ``threshold`` float32,
``child`` uint32, ``value`` float64, all of shape (n_nodes,); ``roots``
int64 and ``depth`` int32 of shape (n_groups, n_trees); inputs ``x``
float32 of shape (n, n_features), C-contiguous.
"""

from __future__ import annotations

import numba
import numpy as np
from llvmlite import ir as llvm_ir
from numba.extending import intrinsic

#: Targets whose variance in a node is at most this are constant (scikit-learn's EPSILON).
EPSILON = float(np.finfo(np.float64).eps)

# Rows that descend a tree together (independent descents in flight).
_LANES = 16
# Descend this many levels between checks whether all lanes reached a leaf.
_CHECK_EVERY = 8
# Nodes of fewer rows are split by loops over the rows (all features at once);
# larger ones by a loop per feature (vectorised).
_SMALL_NODE = 32
# Fast-math flags for the builder's reductions (reassociation lets LLVM
# vectorise them; no assumption about NaN or infinity). The functions that
# use them are not inlined at numba's level, which would drop the flags.
_REDUCTION_MATH = {"reassoc", "nsz", "contract"}


# ---------------------------------------------------------------- float keys
def float_keys(x):
    """int32 keys that order like the float32 values (``-0.0`` taken as ``+0.0``).

    The builder compares and takes minima and maxima of keys: integer
    reductions vectorise, float ones do not (NaN rules). Inputs must not be NaN.
    The numpy reference of :func:`float_to_key`.

    Parameters
    ----------
    x : array of any shape (used as float32)

    Returns
    -------
    int32 array of the same shape
    """
    bits = (np.asarray(x, dtype=np.float32) + np.float32(0.0)).view(np.int32)
    return np.where(bits >= 0, bits, bits ^ np.int32(0x7FFFFFFF)).astype(np.int32)


def keys_to_floats(keys):
    """The float32 values of int32 keys (inverse of :func:`float_keys`): the reference of :func:`key_to_float`.

    Parameters
    ----------
    keys : int32 array of any shape

    Returns
    -------
    float32 array of the same shape
    """
    keys = np.asarray(keys, dtype=np.int32)
    return np.where(keys >= 0, keys, keys ^ np.int32(0x7FFFFFFF)).astype(np.int32).view(np.float32)


def float32_at_most_reference(t):
    """The largest float32 ``<= t`` for float64 ``t`` (array of any shape): the reference of :func:`float32_at_most`."""
    t = np.asarray(t, dtype=np.float64)
    t32 = t.astype(np.float32)
    return np.where(t32.astype(np.float64) > t, np.nextafter(t32, np.float32(-np.inf)), t32).astype(np.float32)


@numba.njit(inline="always")
def float32_at_most(t):
    """The largest float32 that is ``<= t`` (float64)."""
    t32 = np.float32(t)
    if np.float64(t32) > t:
        t32 = float32_below(t32)
    return t32


@numba.njit(inline="always")
def float32_below(value):
    """The largest float32 below a finite float32 (reference ``np.nextafter`` towards -inf, without the libm call)."""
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
def key_to_float(key):
    """The float32 of one int32 key (inverse of :func:`float_keys`; reference :func:`keys_to_floats`)."""
    return _float32_of_bits(key if key >= 0 else key ^ np.int32(0x7FFFFFFF))


@numba.njit(inline="always")
def float_to_key(value):
    """The int32 key of one float32 (reference :func:`float_keys`)."""
    bits = _bits_of_float32(value + np.float32(0.0))
    return bits if bits >= 0 else bits ^ np.int32(0x7FFFFFFF)


# ---------------------------------------------------------------- random stream
@numba.njit(inline="always")
def next_uniform(state):
    """SplitMix64 (Steele, Lea and Flood 2014): advance ``state[0]``, return a double in [0, 1)."""
    z = state[0] + np.uint64(0x9E3779B97F4A7C15)
    state[0] = z
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    return np.float64(z >> np.uint64(11)) * (1.0 / 9007199254740992.0)


def splitmix64_reference(seeds, n):
    """The first ``n`` doubles of the SplitMix64 stream of each seed (the reference of :func:`next_uniform`).

    Parameters
    ----------
    seeds : uint64 array of shape (m,)
    n : int

    Returns
    -------
    float64 array of shape (m, n), in [0, 1)
    """
    state = np.array(seeds, dtype=np.uint64).reshape(-1)
    out = np.empty((state.size, n))
    for i in range(n):
        state += np.uint64(0x9E3779B97F4A7C15)
        z = (state ^ (state >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
        out[:, i] = (z >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)
    return out


# ---------------------------------------------------------------- Z-order
@numba.njit(cache=True)
def morton_codes(x, low, scale, bits):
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


def morton_codes_reference(x, low, scale, bits):
    """:func:`morton_codes` in vectorised numpy.

    Parameters
    ----------
    x : float64 array of shape (n, n_features)
    low, scale : float64 arrays of shape (n_features,)
        Each feature is quantised as ``(x - low) * scale``, clipped to ``[0, 2**bits - 1]``.
    bits : int
        Bits per feature, with ``bits * n_features <= 64``.

    Returns
    -------
    uint64 array of shape (n,)
    """
    n, n_features = x.shape
    quantised = np.clip(((x - low) * scale).astype(np.int64), 0, (1 << bits) - 1).astype(np.uint64)
    codes = np.zeros(n, dtype=np.uint64)
    for b in range(bits):
        for k in range(n_features):
            codes |= ((quantised[:, k] >> np.uint64(b)) & np.uint64(1)) << np.uint64(b * n_features + k)
    return codes


# ---------------------------------------------------------------- builder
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


@numba.njit(inline="always")
def _node_arrays(n):
    """feature (0: a leaf's), threshold, child, value of ``n`` nodes."""
    return (np.zeros(n, dtype=np.uint32), np.empty(n, dtype=np.float32), np.empty(n, dtype=np.uint32),
            np.empty(n, dtype=np.float64))


@numba.njit(parallel=True, cache=True)
def build_trees(keys, targets, group_start, tree_group, seeds, min_leaf, offsets):
    """Grow every tree of every forest, one tree per parallel iteration, into its reserved node range.

    Parameters
    ----------
    keys : int32 array of shape (n_features, n)
        :func:`float_keys` of the inputs, rows sorted by group.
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
            threshold[node] = key_to_float(cut)
            child[node] = used
            # The right child takes this slot, the left child the next (popped first).
            partition(cols, ys, source, start, stop, best, cut, n_left, destination)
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


# ---------------------------------------------------------------- evaluator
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
    """Rows start:stop of :func:`predict_parallel` into ``out`` (n, n_groups): trees outside, rows inside."""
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
def predict_parallel(x, roots, depth, feature, threshold, child, value, block):
    """Mean over the trees of each forest, one block of ``block`` rows per parallel iteration.

    Parameters
    ----------
    x : float32 array of shape (n, n_features)
    roots : int64 array of shape (n_groups, n_trees)
    depth : int32 array of shape (n_groups, n_trees)
    feature, threshold, child, value : arrays of shape (n_nodes,)
    block : int

    Returns
    -------
    float64 array of shape (n, n_groups)
    """
    n = x.shape[0]
    out = np.zeros((n, roots.shape[0]))
    n_blocks = (n + block - 1) // block
    for b in numba.prange(n_blocks):
        _predict_block(x, b * block, min(n, (b + 1) * block), roots, depth, feature, threshold, child, value, out)
    return out


@numba.njit(cache=True)
def predict_serial(x, roots, depth, feature, threshold, child, value, block):
    """:func:`predict_parallel` without a parallel region (the blocks one after the other)."""
    n = x.shape[0]
    out = np.zeros((n, roots.shape[0]))
    for start in range(0, n, block):
        _predict_block(x, start, min(n, start + block), roots, depth, feature, threshold, child, value, out)
    return out


@numba.njit(inline="always")
def _apply_block(x, start, stop, roots, depth, feature, threshold, child, out):
    """Rows start:stop of :func:`apply_parallel` into ``out`` (n, n_trees): trees outside, rows inside."""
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
def apply_parallel(x, roots, depth, feature, threshold, child, block):
    """The leaf each row reaches in each tree of one forest, one block of rows per parallel iteration.

    Parameters
    ----------
    x : float32 array of shape (n, n_features)
    roots : int64 array of shape (n_trees,)
    depth : int32 array of shape (n_trees,)
    feature, threshold, child : arrays of shape (n_nodes,)
    block : int

    Returns
    -------
    int64 array of shape (n, n_trees)
    """
    n = x.shape[0]
    out = np.empty((n, roots.size), dtype=np.int64)
    n_blocks = (n + block - 1) // block
    for b in numba.prange(n_blocks):
        _apply_block(x, b * block, min(n, (b + 1) * block), roots, depth, feature, threshold, child, out)
    return out


@numba.njit(cache=True)
def apply_serial(x, roots, depth, feature, threshold, child, block):
    """:func:`apply_parallel` without a parallel region (the blocks one after the other)."""
    n = x.shape[0]
    out = np.empty((n, roots.size), dtype=np.int64)
    for start in range(0, n, block):
        _apply_block(x, start, min(n, start + block), roots, depth, feature, threshold, child, out)
    return out


def apply_reference(x, roots, feature, threshold, child):
    """The leaf each row reaches in each tree, descending node by node in numpy.

    The reference of :func:`apply_serial` and :func:`apply_parallel`: every
    row not yet at a leaf moves to ``child[node]`` when ``x[feature[node]] <=
    threshold[node]``, to ``child[node] + 1`` otherwise; the tree depth is not
    used.

    Parameters
    ----------
    x : float32 array of shape (n, n_features)
    roots : int array of shape (n_trees,)
    feature, threshold, child : arrays of shape (n_nodes,)

    Returns
    -------
    int64 array of shape (n, n_trees)
    """
    x = np.asarray(x, dtype=np.float32)
    child = np.asarray(child).astype(np.int64)
    out = np.empty((x.shape[0], np.size(roots)), dtype=np.int64)
    for t, root in enumerate(np.ravel(roots)):
        nodes = np.full(x.shape[0], root, dtype=np.int64)
        moving = np.flatnonzero(child[nodes] != nodes)
        while moving.size:
            at = nodes[moving]
            nodes[moving] = child[at] + (x[moving, feature[at]] > threshold[at])
            moving = moving[child[nodes[moving]] != nodes[moving]]
        out[:, t] = nodes
    return out


def predict_reference(x, roots, feature, threshold, child, value):
    """Mean over the trees of each forest of the leaf values, from :func:`apply_reference`.

    The reference of :func:`predict_serial` and :func:`predict_parallel`:
    the sum runs over the trees in their order, then is divided by
    ``n_trees``, as there (the results are equal bit for bit).

    Parameters
    ----------
    x : float32 array of shape (n, n_features)
    roots : int array of shape (n_groups, n_trees)
    feature, threshold, child, value : arrays of shape (n_nodes,)

    Returns
    -------
    float64 array of shape (n, n_groups)
    """
    n_groups, n_trees = np.shape(roots)
    out = np.zeros((np.shape(x)[0], n_groups))
    for g in range(n_groups):
        leaves = apply_reference(x, roots[g], feature, threshold, child)
        for t in range(n_trees):
            out[:, g] += value[leaves[:, t]]
        out[:, g] /= n_trees
    return out
