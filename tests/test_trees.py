"""The Extra-Trees builder and the forest evaluator, held to exact properties and to scikit-learn."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.ensemble import ExtraTreesRegressor

from mtfactors import LakeCrossing
from mtfactors.planning import _tree_bits, _tree_eval, agent_alone_transitions, trees
from mtfactors.planning.trees import Forests, build_forests, float_keys, locality_order


def seeds_for(n_groups, n_trees, seed=0):
    return np.random.default_rng(seed).integers(0, 2**64, size=(n_groups, n_trees), dtype=np.uint64)


def small_data(n=600, d=3, n_groups=2, seed=0, distinct=True):
    rng = np.random.default_rng(seed)
    x = rng.random((n, d)).astype(np.float32)
    if not distinct:
        x = np.round(x * 4) / 4  # many ties, constant features in small nodes
    y = np.sin(6 * x[:, 0]) + x[:, 1] * x[:, -1] + 0.1 * rng.standard_normal(n)
    groups = rng.integers(0, n_groups, size=n)
    return x, y, groups


def naive_paths(forest, root, x):
    """Nodes visited by each row from ``root``, following the layout's rule in plain Python."""
    paths = []
    for row in x:
        node, path = int(root), [int(root)]
        while forest.child[node] != node:
            go_right = row[forest.feature[node]] > forest.threshold[node]
            node = int(forest.child[node]) + int(go_right)
            path.append(node)
        paths.append(path)
    return paths


def rows_per_node(forest, x, groups):
    """{node: indices of the training rows that reach it}, over every tree."""
    reach = {}
    for g in range(forest.n_groups):
        rows = np.flatnonzero(groups == g)
        for root in forest.roots[g]:
            for i, path in zip(rows, naive_paths(forest, root, x[rows]), strict=True):
                for node in path:
                    reach.setdefault(node, []).append(i)
    return {node: np.asarray(index) for node, index in reach.items()}


@pytest.mark.parametrize("leaf", [1, 3])
@pytest.mark.parametrize("distinct", [True, False])
def test_exact_properties_of_the_trees(leaf, distinct):
    x, y, groups = small_data(distinct=distinct)
    forest = build_forests(x, y, groups, 2, n_trees=3, min_samples_leaf=leaf, seeds=seeds_for(2, 3))
    reach = rows_per_node(forest, x, groups)
    assert set(reach) == set(range(forest.n_nodes))  # every node is reached by training rows
    leaf_mask = forest.is_leaf()
    for node, index in reach.items():
        # Every node's value is the mean of the training targets that reach it.
        np.testing.assert_allclose(forest.value[node], y[index].mean(), rtol=1e-12, atol=1e-12)
        if leaf_mask[node]:
            assert index.size >= leaf  # no leaf smaller than min_samples_leaf
            assert forest.threshold[node] == np.inf
            continue
        # The threshold lies inside the node's range of its feature: both
        # sides get rows (stored as float32 rounded down, see the module).
        values = x[index, forest.feature[node]]
        assert values.min() <= forest.threshold[node] < values.max()
        assert index.size >= max(2, 2 * leaf)
        # Children come in pairs, after their parent.
        assert forest.child[node] > node
    # With leaf 1 every drawn split is valid, so a leaf that could be split
    # (enough rows, targets not constant) has constant inputs.
    for node in np.flatnonzero(leaf_mask):
        index = reach[node]
        if leaf == 1 and index.size >= 2 and np.var(y[index]) > trees.EPSILON:
            assert np.all(x[index] == x[index[0]])


def test_ties_go_to_a_random_feature():
    # Two rows: every feature's split separates them alike, so the root's
    # feature must be uniform over the three, not the first (300 trees:
    # each count within 5 standard deviations of 100).
    x = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], dtype=np.float32)
    forest = build_forests(x, np.array([0.0, 1.0]), np.zeros(2, int), 1, n_trees=300, min_samples_leaf=1,
                           seeds=seeds_for(1, 300))
    counts = np.bincount(forest.feature[forest.roots[0]], minlength=3)
    assert np.all(np.abs(counts - 100) < 5 * np.sqrt(300 * (1 / 3) * (2 / 3))), counts


def test_stops_at_constant_targets_and_constant_inputs():
    x, _, groups = small_data(n=200, n_groups=1)
    constant = build_forests(x, np.full(200, 3.5), groups * 0, 1, n_trees=2, min_samples_leaf=1,
                             seeds=seeds_for(1, 2))
    assert constant.n_nodes == 2 and np.all(constant.is_leaf())
    np.testing.assert_array_equal(constant.value, 3.5)
    same_inputs = build_forests(np.ones((50, 2)), np.arange(50.0), np.zeros(50, int), 1, n_trees=1,
                                min_samples_leaf=1, seeds=seeds_for(1, 1))
    assert same_inputs.n_nodes == 1 and same_inputs.value[0] == pytest.approx(24.5)


def test_leaf_one_and_distinct_inputs_reproduce_the_training_targets():
    x, y, groups = small_data(n=800, n_groups=3)
    forest = build_forests(x, y, groups, 3, n_trees=4, min_samples_leaf=1, seeds=seeds_for(3, 4))
    predicted = forest.predict(x)[np.arange(x.shape[0]), groups]
    np.testing.assert_allclose(predicted, y, rtol=0, atol=1e-12)


def test_same_seed_same_forest_for_one_and_two_threads():
    x, y, groups = small_data(n=3000, n_groups=3)
    a = build_forests(x, y, groups, 3, n_trees=5, min_samples_leaf=2, seeds=seeds_for(3, 5), threads=1)
    b = build_forests(x, y, groups, 3, n_trees=5, min_samples_leaf=2, seeds=seeds_for(3, 5), threads=2)
    for name in ("roots", "depth", "feature", "threshold", "child", "value"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    c = build_forests(x, y, groups, 3, n_trees=5, min_samples_leaf=2, seeds=seeds_for(3, 5, seed=1))
    assert c.n_nodes != a.n_nodes or not np.array_equal(c.threshold, a.threshold)


@pytest.mark.slow
def test_same_mean_squared_error_as_scikit_learn_on_fitted_q_first_regression():
    """Held-out MSE of the reward regression (Fitted-Q's iteration 1) on 50,000
    boat-alone transitions, our forests against scikit-learn's, 5 seeds.

    50 trees rather than the paper's 15 make the comparison sharp: the MSE
    then varies by about 0.5% between seeds (by about 2.5% with 15 trees).
    """
    domain = LakeCrossing()
    states, actions, rewards, _, _ = agent_alone_transitions(domain, domain, 100_000, 42)
    x = states.astype(np.float32)
    train, test = slice(0, 50_000), slice(50_000, None)
    ours, theirs = [], []
    for seed in range(5):
        forest = build_forests(x[train], rewards[train], actions[train], 5, n_trees=50, min_samples_leaf=2,
                               seeds=seeds_for(5, 50, seed), threads=2)
        predicted = forest.predict(x[test], 2)[np.arange(50_000), actions[test]]
        ours.append(np.mean((predicted - rewards[test]) ** 2))
        predicted = np.empty(50_000)
        for a in range(5):
            fit_rows, test_rows = actions[train] == a, actions[test] == a
            reference = ExtraTreesRegressor(n_estimators=50, min_samples_leaf=2, random_state=seed, n_jobs=2)
            reference.fit(x[train][fit_rows], rewards[train][fit_rows])
            predicted[test_rows] = reference.predict(x[test][test_rows])
        theirs.append(np.mean((predicted - rewards[test]) ** 2))
    assert np.mean(ours) == pytest.approx(np.mean(theirs), rel=0.03)


@pytest.fixture(scope="module")
def sklearn_forests():
    rng = np.random.default_rng(1)
    x = rng.random((3000, 4)).astype(np.float32)
    y = np.sin(6 * x[:, 0]) + x[:, 1] * x[:, 2] + 0.05 * rng.standard_normal(3000)
    fitted = [ExtraTreesRegressor(n_estimators=4, min_samples_leaf=2, random_state=k).fit(x, y + k)
              for k in range(3)]
    return fitted, Forests.from_sklearn(fitted)


def test_evaluator_paths_match_each_other_and_scikit_learn(sklearn_forests):
    fitted, forest = sklearn_forests
    x = np.random.default_rng(2).random((20_000, 4)).astype(np.float32)  # more than the serial limit
    expected = np.column_stack([f.predict(x) for f in fitted])
    # The parallel kernel with 5 blocks and the serial kernel, called directly
    # (whatever the number of cores of the machine running the test).
    parallel = _tree_eval.predict_parallel(x, forest.arrays, 4096)
    serial = _tree_eval.predict_serial(x, forest.arrays, 4096)
    np.testing.assert_array_equal(parallel, serial)
    np.testing.assert_allclose(parallel, expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(forest.predict(x, 2), serial)
    np.testing.assert_array_equal(forest.predict(x[:100], 2), serial[:100])  # below the serial limit
    # The last partial group of lanes and inputs of one row.
    np.testing.assert_array_equal(forest.predict(x[:37]), serial[:37])
    np.testing.assert_array_equal(forest.predict(x[5:6]), serial[5:6])


def test_apply_matches_scikit_learn_apply(sklearn_forests):
    fitted, forest = sklearn_forests
    x = np.random.default_rng(3).random((20_000, 4)).astype(np.float32)
    for g, reference in enumerate(fitted):
        theirs = reference.apply(x)
        parallel = _tree_eval.apply_parallel(x, forest.arrays, g, 4096)
        serial = _tree_eval.apply_serial(x, forest.arrays, g, 4096)
        np.testing.assert_array_equal(parallel, serial)
        np.testing.assert_array_equal(forest.apply(x, g, 2), serial)
        assert forest.is_leaf()[serial].all()
        for t, estimator in enumerate(reference.estimators_):
            # The same partition of the rows into leaves, with the same values.
            pairs = np.unique(np.column_stack([serial[:, t], theirs[:, t]]), axis=0)
            assert len(pairs) == len(np.unique(serial[:, t])) == len(np.unique(theirs[:, t]))
            np.testing.assert_allclose(forest.value[pairs[:, 0]], estimator.tree_.value[pairs[:, 1], 0, 0],
                                       rtol=1e-12)


def test_refresh_sets_leaf_values_to_the_mean_target():
    x, y, groups = small_data(n=500, n_groups=1)
    forest = build_forests(x, y, groups * 0, 1, n_trees=3, min_samples_leaf=5, seeds=seeds_for(1, 3))
    leaves = forest.apply(x, 0)
    new_targets = np.cos(3 * x[:, 1].astype(np.float64))
    forest.refresh(0, leaves, new_targets)
    for t in range(3):
        for leaf in np.unique(leaves[:, t]):
            np.testing.assert_allclose(forest.value[leaf], new_targets[leaves[:, t] == leaf].mean(), rtol=1e-12)


def test_refresh_from_the_parallel_paths_leaves_keeps_counts_and_unreached_leaves():
    x, y, groups = small_data(n=3000, n_groups=2)
    forest = build_forests(x, y, groups, 2, n_trees=4, min_samples_leaf=3, seeds=seeds_for(2, 4))
    before = forest.value.copy()
    rows = np.random.default_rng(5).random((20_000, x.shape[1])).astype(np.float32) * 0.5  # half the space
    leaves = forest.apply(rows, 1, threads=2)  # the parallel path (more than the serial limit)
    np.testing.assert_array_equal(leaves, _tree_eval.apply_reference(rows, forest.arrays, 1))
    targets = np.cos(3 * rows[:, 0].astype(np.float64))
    forest.refresh(1, leaves, targets)
    expected = before.copy()
    for t in range(forest.n_trees):
        for leaf in np.unique(leaves[:, t]):
            expected[leaf] = targets[leaves[:, t] == leaf].mean()
    np.testing.assert_allclose(forest.value, expected, rtol=1e-12, atol=1e-12)
    reached = np.zeros(forest.n_nodes, dtype=bool)
    reached[leaves.ravel()] = True
    np.testing.assert_array_equal(forest.value[~reached], before[~reached])  # other forest, unreached leaves
    # A second call with the same rows reuses the counts of the first.
    forest.refresh(1, leaves, 2.0 * targets)
    np.testing.assert_allclose(forest.value[reached], 2.0 * expected[reached], rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(forest.predict(rows, threads=2), _tree_eval.predict_reference(rows, forest.arrays))


finite_floats = st.floats(allow_nan=False, allow_infinity=False, width=32)


@settings(max_examples=200, deadline=None)
@given(st.lists(finite_floats, min_size=2, max_size=50))
def test_float_keys_order_like_the_floats(values):
    x = np.array(values, dtype=np.float32)
    keys = float_keys(x)
    # Equal floats (0.0 and -0.0 included) have equal keys, and the order is the same.
    np.testing.assert_array_equal(keys[:, None] <= keys[None, :], x[:, None] <= x[None, :])
    np.testing.assert_array_equal(_tree_bits.keys_to_floats(keys), x)  # the inverse (the kernels': test_kernels_trees)


def test_locality_order_is_a_permutation_that_groups_neighbours():
    x = np.random.default_rng(4).random((5000, 3))
    order = locality_order(x)
    np.testing.assert_array_equal(np.sort(order), np.arange(5000))
    # Consecutive rows in the order are much closer than random pairs.
    step = np.linalg.norm(np.diff(x[order], axis=0), axis=1).mean()
    assert step < 0.25 * np.linalg.norm(np.diff(x, axis=0), axis=1).mean()
    np.testing.assert_array_equal(locality_order(np.zeros((3, 2))), [0, 1, 2])


def test_bad_arguments():
    x, y, groups = small_data(n=50)
    with pytest.raises(ValueError, match="seeds must have shape"):
        build_forests(x, y, groups, 2, n_trees=3, min_samples_leaf=1, seeds=seeds_for(2, 2))
    with pytest.raises(ValueError, match="groups must lie in"):
        build_forests(x, y, groups + 1, 2, n_trees=3, min_samples_leaf=1, seeds=seeds_for(2, 3))
    with pytest.raises(ValueError, match="every group needs at least one row"):
        build_forests(x, y, groups * 0, 2, n_trees=3, min_samples_leaf=1, seeds=seeds_for(2, 3))
    with pytest.raises(ValueError, match="min_samples_leaf"):
        build_forests(x, y, groups, 2, n_trees=3, min_samples_leaf=0, seeds=seeds_for(2, 3))
    with pytest.raises(ValueError, match="x must have shape"):
        build_forests(x[:, 0], y, groups, 2, n_trees=3, min_samples_leaf=1, seeds=seeds_for(2, 3))
    with pytest.raises(ValueError, match="finite"):
        build_forests(np.where(x > 0.5, np.nan, x), y, groups, 2, n_trees=3, min_samples_leaf=1,
                      seeds=seeds_for(2, 3))
