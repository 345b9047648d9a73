"""The numba kernels of the trees (planning._tree_bits, _tree_build, _tree_eval) against their numpy references."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.ensemble import ExtraTreesRegressor

from mtfactors.planning import _tree_bits, _tree_build, _tree_eval, trees
from mtfactors.planning.trees import Forests, build_forests, locality_order

N_ROWS = 20_000  # more than trees._SERIAL_ROWS: predict and apply take the parallel path with threads > 1


def _data(n, d, seed):
    rng = np.random.default_rng(seed)
    x = rng.random((n, d)).astype(np.float32)
    y = np.sin(6 * x[:, 0]) + x[:, 1] * x[:, -1] + 0.1 * rng.standard_normal(n)
    return x, y


@pytest.fixture(scope="module", params=["built", "sklearn"])
def forest(request):
    """Three forests of five trees: from the numba builder, or converted from scikit-learn."""
    x, y = _data(3000, 4, seed=0)
    if request.param == "built":
        groups = np.random.default_rng(1).integers(0, 3, size=x.shape[0])
        seeds = np.random.default_rng(2).integers(0, 2**64, size=(3, 5), dtype=np.uint64)
        return build_forests(x, y, groups, 3, n_trees=5, min_samples_leaf=2, seeds=seeds), None
    fitted = [ExtraTreesRegressor(n_estimators=5, min_samples_leaf=2, random_state=k).fit(x, y + k) for k in range(3)]
    return Forests.from_sklearn(fitted), fitted


@pytest.fixture(scope="module")
def rows(forest):
    """Rows beyond the serial limit, some of them exactly on a node's threshold (ties go left)."""
    forest, _ = forest
    x = np.random.default_rng(3).random((N_ROWS, 4)).astype(np.float32)
    inner = np.flatnonzero(~forest.is_leaf())
    nodes = np.random.default_rng(4).choice(inner, size=2000)
    x[np.arange(2000), forest.feature[nodes]] = forest.threshold[nodes]
    return x


def test_the_parallel_path_is_taken_beyond_the_serial_limit():
    assert trees._block_size(N_ROWS, 2)[1] and not trees._block_size(N_ROWS, 1)[1]
    assert not trees._block_size(trees._SERIAL_ROWS, 2)[1]


def test_predict_serial_and_parallel_equal_the_numpy_reference(forest, rows):
    forest, fitted = forest
    expected = _tree_eval.predict_reference(rows, forest.arrays)
    serial = forest.predict(rows, threads=1)
    np.testing.assert_array_equal(serial, expected)
    np.testing.assert_array_equal(forest.predict(rows, threads=2), expected)  # the parallel path
    # The kernels called directly with five blocks (whatever the number of cores of the machine).
    np.testing.assert_array_equal(_tree_eval.predict_parallel(rows, forest.arrays, 4096), expected)
    np.testing.assert_array_equal(_tree_eval.predict_serial(rows, forest.arrays, 4096), expected)
    # Below the serial limit, a last partial group of lanes, one row, no row.
    for part in (slice(0, 100), slice(0, 37), slice(5, 6), slice(0, 0)):
        np.testing.assert_array_equal(forest.predict(rows[part], threads=2), expected[part])
    if fitted is not None:  # the reference itself reads the converted trees as scikit-learn does
        np.testing.assert_allclose(expected, np.column_stack([f.predict(rows) for f in fitted]), rtol=1e-12,
                                   atol=1e-12)


def test_apply_serial_and_parallel_equal_the_numpy_reference(forest, rows):
    forest, fitted = forest
    for g in range(forest.n_groups):
        expected = _tree_eval.apply_reference(rows, forest.arrays, g)
        assert forest.is_leaf()[expected].all()
        np.testing.assert_array_equal(forest.apply(rows, g, threads=1), expected)
        np.testing.assert_array_equal(forest.apply(rows, g, threads=2), expected)  # the parallel path
        np.testing.assert_array_equal(_tree_eval.apply_parallel(rows, forest.arrays, g, 4096), expected)
        np.testing.assert_array_equal(_tree_eval.apply_serial(rows, forest.arrays, g, 4096), expected)
        np.testing.assert_array_equal(forest.apply(rows[:37], g, threads=2), expected[:37])
        if fitted is not None:  # scikit-learn's leaves partition the rows alike
            theirs = fitted[g].apply(rows)
            for t in range(forest.n_trees):
                pairs = np.unique(np.column_stack([expected[:, t], theirs[:, t]]), axis=0)
                assert len(pairs) == len(np.unique(expected[:, t])) == len(np.unique(theirs[:, t]))


def test_reference_follows_the_layouts_rule_row_by_row(forest):
    forest, _ = forest
    x = np.random.default_rng(5).random((50, 4)).astype(np.float32)
    leaves = _tree_eval.apply_reference(x, forest.arrays, 1)
    for i, row in enumerate(x):
        for t, root in enumerate(forest.roots[1]):
            node = int(root)
            while forest.child[node] != node:
                node = int(forest.child[node]) + int(row[forest.feature[node]] > forest.threshold[node])
            assert leaves[i, t] == node


@pytest.mark.parametrize("n_features, bits", [(3, 10), (3, 21), (1, 30), (7, 9)])
def test_morton_codes_equal_the_numpy_reference(n_features, bits):
    x = np.random.default_rng(6).normal(size=(3000, n_features))
    x[:10] = x.min(axis=0)  # the lowest cell
    x[10:20] = x.max(axis=0)  # the highest cell: clipped to 2**bits - 1
    low = x.min(axis=0)
    scale = (1 << bits) / (x.max(axis=0) - low)
    codes = _tree_bits.morton_codes(x, low, scale, bits)
    np.testing.assert_array_equal(codes, _tree_bits.morton_codes_reference(x, low, scale, bits))
    assert codes[:10].max() == 0 and np.all(codes[10:20] == np.uint64(2 ** (bits * n_features) - 1))


def test_locality_order_is_the_stable_order_of_the_reference_codes():
    x = np.random.default_rng(7).random((5000, 3))
    x[:, 2] = 0.5  # a constant feature (span 0)
    low, span = x.min(axis=0), np.ptp(x, axis=0)
    span[span == 0] = 1.0
    expected = np.argsort(_tree_bits.morton_codes_reference(x, low, (1 << 10) / span, 10), kind="stable")
    np.testing.assert_array_equal(locality_order(x), expected)


def _bits(value):
    return np.float32(value).view(np.int32)


def test_key_conversions_equal_the_numpy_reference():
    rng = np.random.default_rng(8)
    values = np.r_[rng.normal(size=500) * 10.0 ** rng.integers(-40, 38, 500), 0.0, -0.0, 1e-45, -1e-45,
                   np.finfo(np.float32).max, -np.finfo(np.float32).max, np.inf, -np.inf].astype(np.float32)
    keys = _tree_bits.float_keys(values)
    low, high = _tree_bits.float_keys(np.array([-np.inf, np.inf], dtype=np.float32))
    random_keys = rng.integers(low, high, size=500, endpoint=True).astype(np.int32)  # every non-NaN key
    for value, key in zip(values, keys, strict=True):
        assert _tree_bits.float_to_key(value) == key
    for key in np.r_[keys, random_keys, np.int32(-1)]:  # -1 is the key of -0.0
        assert _bits(_tree_bits.key_to_float(key)) == _bits(_tree_bits.keys_to_floats(key))
    # keys_to_floats inverts float_keys (-0.0 comes back as +0.0) and keys order like the floats.
    np.testing.assert_array_equal(_bits(_tree_bits.keys_to_floats(keys)), _bits(values + np.float32(0.0)))
    order = np.argsort(random_keys)
    assert np.all(np.diff(_tree_bits.keys_to_floats(random_keys[order])) >= 0)


@settings(max_examples=200, deadline=None)
@given(st.floats(allow_nan=False, allow_infinity=False, min_value=-3e38, max_value=3e38))
def test_float32_at_most_equals_the_numpy_reference(t):
    t32 = _tree_bits.float32_at_most(t)
    assert _bits(t32) == _bits(_tree_bits.float32_at_most_reference(t))
    # The largest float32 <= t: it sends every float32 input the same way as t.
    assert np.float64(t32) <= t
    assert np.float64(np.nextafter(np.float32(t32), np.float32(np.inf))) > t


def test_float32_below_is_nextafter():
    rng = np.random.default_rng(9)
    bits = rng.integers(-(2**31), 2**31, size=1000).astype(np.int32)
    values = bits.view(np.float32)
    values = np.r_[values[np.isfinite(values)], 0.0, -0.0, 1e-45, -1e-45, np.finfo(np.float32).max].astype(np.float32)
    for value in values:
        assert _bits(_tree_bits.float32_below(value)) == _bits(np.nextafter(value, np.float32(-np.inf)))


def test_next_uniform_is_splitmix64():
    seeds = np.array([0, 1, 2**63 + 12345, 2**64 - 1], dtype=np.uint64)
    expected = _tree_bits.splitmix64_reference(seeds, 100)
    for seed, row in zip(seeds, expected, strict=True):
        state = np.array([seed], dtype=np.uint64)
        draws = [_tree_bits.next_uniform(state) for _ in range(100)]
        np.testing.assert_array_equal(draws, row)
    assert expected.min() >= 0.0 and expected.max() < 1.0


@pytest.mark.parametrize("n", [7, 31, 32, 500])  # both sides of _SMALL_NODE: loops over rows, or scatter
@pytest.mark.parametrize("source", [0, 1])
def test_partition_is_a_stable_partition(n, source):
    rng = np.random.default_rng(n)
    n_features, start = 3, 4
    size = start + n + 5
    keys = rng.integers(-50, 50, size=(2, n_features, size)).astype(np.int32)
    ys = rng.normal(size=(2, size))
    before_keys, before_ys = keys.copy(), ys.copy()
    feature, cut = 1, np.int32(3)
    rows = np.arange(start, start + n)
    left = keys[source, feature, rows] <= cut
    order = np.r_[rows[left], rows[~left]]  # the reference: left rows, then right rows, each in order
    _tree_build.partition(keys, ys, source, start, start + n, feature, cut, int(left.sum()),
                       np.empty(n, dtype=np.uint32))
    target = 1 - source
    np.testing.assert_array_equal(keys[target][:, rows], before_keys[source][:, order])
    np.testing.assert_array_equal(ys[target, rows], before_ys[source, order])
    # Nothing else moves: the source buffer and the target outside the node stay as they were.
    np.testing.assert_array_equal(keys[source], before_keys[source])
    outside = np.setdiff1d(np.arange(size), rows)
    np.testing.assert_array_equal(keys[target][:, outside], before_keys[target][:, outside])
    np.testing.assert_array_equal(ys[target, outside], before_ys[target, outside])
