"""The Gaussian factor model from sufficient statistics (eq. 2, App. B), against independent references."""

import dataclasses

import numpy as np
import pytest
import scipy.sparse
from scipy.stats import multivariate_normal
from sklearn.linear_model import Ridge

from mtfactors.features import FeatureMap
from mtfactors.gaussian import (
    GaussianParameters,
    SetStatistics,
    Statistics,
    fit_ridge,
    fit_ridge_rows,
    grouped_matmul,
    grouped_statistics,
    log_density_assigned,
    log_density_rows,
    log_likelihood_from_statistics,
    log_likelihood_paired,
    sample_assigned,
    sample_factors,
)


def make_rows(n=200, b=10, d=3, seed=0, noise=0.3):
    rng = np.random.default_rng(seed)
    phi = np.c_[np.ones(n), rng.normal(size=(n, b - 1))]
    w = rng.normal(size=(b, d))
    mix = rng.normal(size=(d, d))
    dx = phi @ w + noise * rng.normal(size=(n, d)) @ mix
    return phi, dx


def random_parameters(m, b, d, seed=1):
    rng = np.random.default_rng(seed)
    weights = rng.normal(size=(m, b, d))
    a = rng.normal(size=(m, d, d))
    covariance = a @ np.swapaxes(a, -1, -2) + 0.5 * np.eye(d)
    return GaussianParameters.from_weights_and_covariance(weights, covariance)


@pytest.mark.parametrize("ridge", [0.0, 0.01, 1.0, 25.0])
def test_ridge_weights_match_sklearn(ridge):
    # Our prior penalises every column of phi, the constant included:
    # sklearn's Ridge without its own intercept on phi is the same problem.
    phi, dx = make_rows()
    params = fit_ridge(_batched(phi, dx), ridge)
    reference = Ridge(alpha=ridge, fit_intercept=False, solver="cholesky" if ridge else "svd").fit(phi, dx)
    np.testing.assert_allclose(params.weights[0], reference.coef_.T, rtol=1e-7, atol=1e-9)


def _batched(phi, dx, weight=None):
    stats = Statistics.from_rows(phi, dx, weight)
    return Statistics(stats.xtx[None], stats.xty[None], stats.yty[None], np.asarray(stats.count)[None])


def test_ridge_weights_and_covariance_match_the_closed_form():
    phi, dx = make_rows(n=150, b=8, d=4, seed=3)
    ridge, floor = 0.7, 1e-4
    params = fit_ridge(_batched(phi, dx), ridge, covariance_floor=floor)
    w = np.linalg.solve(phi.T @ phi + ridge * np.eye(8), phi.T @ dx)
    resid = dx - phi @ w
    np.testing.assert_allclose(params.weights[0], w, rtol=1e-10)
    np.testing.assert_allclose(params.covariance[0], resid.T @ resid / 150 + floor * np.eye(4), rtol=1e-9)
    np.testing.assert_allclose(params.cholesky[0] @ params.cholesky[0].T, params.covariance[0], rtol=1e-12)
    np.testing.assert_allclose(params.precision[0], np.linalg.inv(params.covariance[0]), rtol=1e-9)
    sign, logdet = np.linalg.slogdet(params.covariance[0])
    np.testing.assert_allclose(params.log_norm[0], 4 * np.log(2 * np.pi) + logdet, rtol=1e-12)


def test_ridge_centred_on_prior_weights_minimises_the_shifted_penalty():
    # W = argmin ||dX - Phi W||^2 + lambda ||W - W_0||^2, also with fewer rows than features
    for n in (150, 5):
        phi, dx = make_rows(n=n, b=8, d=3, seed=n)
        prior = np.random.default_rng(9).normal(size=(8, 3))
        params = fit_ridge(_batched(phi, dx), 0.7, prior_weights=prior)
        expected = np.linalg.solve(phi.T @ phi + 0.7 * np.eye(8), phi.T @ dx + 0.7 * prior)
        np.testing.assert_allclose(params.weights[0], expected, rtol=1e-10)
        resid = dx - phi @ expected
        np.testing.assert_allclose(params.covariance[0], resid.T @ resid / n + 1e-6 * np.eye(3), rtol=1e-8, atol=1e-12)
    # no rows' worth of evidence: the prior itself; W_0 = 0 is the paper's fit
    empty = Statistics(np.zeros((1, 8, 8)), np.zeros((1, 8, 3)), np.zeros((1, 3, 3)), np.full(1, 1e-9))
    np.testing.assert_allclose(fit_ridge(empty, 0.7, prior_weights=prior).weights[0], prior, rtol=1e-12)
    np.testing.assert_array_equal(fit_ridge(_batched(phi, dx), 0.7, prior_weights=np.zeros((8, 3))).weights,
                                  fit_ridge(_batched(phi, dx), 0.7).weights)


def test_covariance_prior_adds_pseudo_rows():
    phi, dx = make_rows(n=40, b=6, d=2, seed=4)
    sigma0 = np.array([[2.0, 0.3], [0.3, 1.0]])
    nu, ridge = 4.0, 0.1
    params = fit_ridge(_batched(phi, dx), ridge, covariance_floor=1e-6, prior_count=nu, prior_covariance=sigma0)
    w = np.linalg.solve(phi.T @ phi + ridge * np.eye(6), phi.T @ dx)
    rss = (dx - phi @ w).T @ (dx - phi @ w)
    np.testing.assert_allclose(params.covariance[0], (rss + nu * sigma0) / (40 + nu) + 1e-6 * np.eye(2), rtol=1e-10)


def test_gibbs_average_is_app_b_with_k_lambda():
    # App. B: W = (Phi'Phi + K lambda I)^-1 Phi'dX over the rows of K samples;
    # fit_ridge receives statistics averaged over the samples (weights 1/K).
    k, ridge = 3, 0.5
    parts = [make_rows(n=30 + 10 * i, b=5, d=2, seed=10 + i) for i in range(k)]
    phi = np.concatenate([p for p, _ in parts])
    dx = np.concatenate([x for _, x in parts])
    averaged = _batched(phi, dx, np.full(phi.shape[0], 1.0 / k))
    params = fit_ridge(averaged, ridge)
    w = np.linalg.solve(phi.T @ phi + k * ridge * np.eye(5), phi.T @ dx)
    np.testing.assert_allclose(params.weights[0], w, rtol=1e-10)
    resid = dx - phi @ w
    np.testing.assert_allclose(params.covariance[0] - 1e-6 * np.eye(2), resid.T @ resid / phi.shape[0], rtol=1e-9)


def test_ridge_zero_with_a_singular_gram_is_solvable():
    phi, dx = make_rows(n=4, b=10, d=2)  # fewer rows than features
    params = fit_ridge(_batched(phi, dx), 0.0)
    assert np.all(np.isfinite(params.weights)) and np.all(np.linalg.eigvalsh(params.covariance[0]) > 0)


def test_statistics_add_over_rows_and_groups():
    phi, dx = make_rows(n=120, b=7, d=3, seed=5)
    rng = np.random.default_rng(0)
    group = rng.integers(0, 5, size=120)
    group[group == 3] = 4  # group 3 stays empty
    stats = grouped_statistics(phi, dx, group, 5)
    for g in range(5):
        rows = group == g
        np.testing.assert_allclose(stats.xtx[g], phi[rows].T @ phi[rows], atol=1e-12)
        np.testing.assert_allclose(stats.xty[g], phi[rows].T @ dx[rows], atol=1e-12)
        np.testing.assert_allclose(stats.yty[g], dx[rows].T @ dx[rows], atol=1e-12)
        assert stats.count[g] == rows.sum()
    total = stats.combine(np.ones((1, 5)))
    stacked = Statistics.from_rows(phi, dx)
    for name in ("xtx", "xty", "yty"):
        np.testing.assert_allclose(getattr(total, name)[0], getattr(stacked, name), rtol=1e-12)
    assert total.count[0] == 120
    # __add__ of two halves is the statistics of all rows
    half = Statistics.from_rows(phi[:50], dx[:50]) + Statistics.from_rows(phi[50:], dx[50:])
    np.testing.assert_allclose(half.xtx, stacked.xtx, rtol=1e-12)
    assert half.count == 120


@pytest.mark.parametrize("fresh", [False, True])
@pytest.mark.parametrize("weighted", [False, True])
def test_groups_of_one_row_are_the_per_group_products_bit_for_bit(weighted, fresh, monkeypatch):
    # most groups of one row, some of several, unsorted, chunked: every group's statistics are exactly those of
    # Statistics.from_rows on its rows (the loop the one-row groups skip), added into existing statistics
    import mtfactors.gaussian as gaussian

    monkeypatch.setattr(gaussian, "_SINGLE_CHUNK", 7)
    phi, dx = make_rows(n=300, b=6, d=3, seed=8)
    rng = np.random.default_rng(2)
    group = rng.permutation(np.r_[np.arange(250), rng.integers(0, 250, 50)])
    weight = rng.random(300) if weighted else None
    start = Statistics.zeros((260,), 6, 3)
    start.xtx += 0.5
    offset = 0.0 if fresh else 0.5
    stats = grouped_statistics(phi, dx, group, 260, weight, out=None if fresh else start)
    for g in range(260):
        rows = np.flatnonzero(group == g)
        if rows.size == 0:
            assert stats.count[g] == 0 and (stats.xtx[g] == offset).all()
            continue
        own = Statistics.from_rows(phi[rows], dx[rows], None if weight is None else weight[rows])
        np.testing.assert_array_equal(stats.xtx[g], offset + own.xtx)
        np.testing.assert_array_equal(stats.xty[g], own.xty)
        np.testing.assert_array_equal(stats.yty[g], own.yty)
        assert stats.count[g] == own.count


def test_weighted_and_sparse_combinations():
    phi, dx = make_rows(n=60, b=4, d=2, seed=6)
    weight = np.random.default_rng(1).random(60)
    group = np.arange(60) % 3
    weighted = grouped_statistics(phi, dx, group, 3, weight)
    rows = group == 1
    np.testing.assert_allclose(weighted.xtx[1], (phi[rows] * weight[rows, None]).T @ phi[rows], rtol=1e-12)
    np.testing.assert_allclose(weighted.count[1], weight[rows].sum())
    matrix = np.array([[1.0, 0.0, 2.0], [0.5, 0.5, 0.0]])
    dense = weighted.combine(matrix)
    sparse = weighted.combine(scipy.sparse.csr_matrix(matrix))
    np.testing.assert_allclose(dense.xty, sparse.xty)
    np.testing.assert_allclose(dense.xtx[0], weighted.xtx[0] + 2 * weighted.xtx[2])


def test_select_features_is_the_statistics_of_the_columns():
    phi, dx = make_rows(n=50, b=6, d=2, seed=7)
    columns = np.array([0, 2, 5])
    sub = _batched(phi, dx).select_features(columns)
    np.testing.assert_allclose(sub.xtx[0], phi[:, columns].T @ phi[:, columns])
    np.testing.assert_allclose(sub.xty[0], phi[:, columns].T @ dx)


def test_log_density_matches_scipy():
    phi, dx = make_rows(n=25, b=5, d=3, seed=8)
    params = random_parameters(4, 5, 3)
    table = log_density_rows(phi, dx, params)
    assert table.shape == (25, 4)
    for m in range(4):
        for i in range(25):
            expected = multivariate_normal(phi[i] @ params.weights[m], params.covariance[m]).logpdf(dx[i])
            np.testing.assert_allclose(table[i, m], expected, rtol=1e-10)
    model = np.random.default_rng(0).integers(0, 4, size=25)
    np.testing.assert_allclose(log_density_assigned(phi, dx, params, model), table[np.arange(25), model], rtol=1e-10)


def test_log_likelihood_from_statistics_is_the_sum_of_row_densities():
    phi, dx = make_rows(n=90, b=6, d=3, seed=9)
    params = random_parameters(3, 6, 3, seed=2)
    group = np.arange(90) % 4
    stats = grouped_statistics(phi, dx, group, 4)
    rows = log_density_rows(phi, dx, params)
    expected = np.stack([rows[group == g].sum(0) for g in range(4)])
    np.testing.assert_allclose(log_likelihood_from_statistics(stats, params), expected, rtol=1e-9)
    paired = stats[np.array([0, 1, 2])]
    np.testing.assert_allclose(log_likelihood_paired(paired, params), np.diag(expected[:3]), rtol=1e-9)


def test_sample_assigned_moments_match_the_model():
    rng = np.random.default_rng(11)
    params = random_parameters(2, 4, 3, seed=3)
    n = 40000
    phi = np.tile(np.array([1.0, 0.5, -0.2, 2.0]), (n, 1))
    model = np.r_[np.zeros(n // 2, int), np.ones(n // 2, int)]
    draws = sample_assigned(phi, params, model, rng.standard_normal((n, 3)))
    for m in range(2):
        part = draws[model == m]
        mean = phi[0] @ params.weights[m]
        scale = np.sqrt(np.diag(params.covariance[m]))
        # 5 standard errors of the mean and of the covariance entries
        assert np.all(np.abs(part.mean(0) - mean) < 5 * scale / np.sqrt(part.shape[0]))
        err = np.cov(part.T) - params.covariance[m]
        assert np.all(np.abs(err) < 5 * np.outer(scale, scale) * np.sqrt(2.0 / part.shape[0]))


def _nonlinear_extra(x, actions):
    """3 per-factor features of a factor of dimension 2 and an action of {0, 1}."""
    a = np.asarray(actions, dtype=float)
    return np.stack(np.broadcast_arrays(np.sin(x[..., 0]), x[..., 1] ** 3 * a, np.exp(-x[..., 0] ** 2) + a), axis=-1)


def _sample_factors_case(model_counts, seed=13, extra=False):
    """6 samples x 4 factors of dimension 2, tuples of the lengths in
    ``model_counts`` (some rows use a prefix of their dependency), 2 actions;
    with ``extra``, 3 extra features per factor."""
    rng = np.random.default_rng(seed)
    n, n_factors, d = 6, 4, 2
    features = FeatureMap(np.array([[0.0], [2.0]]), d, state_scale=np.array([2.0, 4.0]),
                          extra=_nonlinear_extra if extra else None, n_extra=3 if extra else 0)
    params = {length: random_parameters(m, features.n_features(length), d, seed=length)
              for length, m in model_counts.items()}
    states = rng.normal(size=(n, n_factors, d))
    actions = rng.integers(0, 2, n)
    dependency = np.full((n, n_factors, 3), -1)
    lengths = rng.choice(sorted(params), (n, n_factors))
    for s in range(n):
        for f in range(n_factors):
            others = rng.permutation(np.delete(np.arange(n_factors), f))
            full = rng.integers(lengths[s, f], 4)  # the dependency may be longer than the length used
            dependency[s, f, :full] = np.r_[f, others][:full]
    model = np.vectorize(lambda length: rng.integers(params[length].n_models))(lengths)
    noise = rng.standard_normal((n, n_factors, d))
    return features, params, (states, actions, dependency, lengths, model, noise)


@pytest.mark.parametrize("extra", [False, True])
@pytest.mark.parametrize("model_counts", [{1: 3, 2: 3, 3: 3}, {1: 2, 3: 5}, {1: 4}])
def test_sample_factors_is_the_naive_per_row_formula(model_counts, extra):
    # every length present, a missing length (2), only length 1; different model counts per length;
    # with and without extra per-factor features
    features, params, (states, actions, dependency, lengths, model, noise) = _sample_factors_case(model_counts,
                                                                                                   extra=extra)
    extras = features.extras(states, actions[:, None]) if extra else None
    out = sample_factors(states, actions, dependency, lengths, model, noise, features.state_scale,
                         features.scaled_actions, params, extras)
    for s in range(states.shape[0]):
        for f in range(states.shape[1]):
            length, m = lengths[s, f], model[s, f]
            phi = features.transform(states[s, dependency[s, f, :length]][None], actions[s:s + 1])[0]
            expected = states[s, f] + phi @ params[length].weights[m] + params[length].cholesky[m] @ noise[s, f]
            np.testing.assert_allclose(out[s, f], expected, rtol=1e-12, atol=1e-12)
    # float32 parameters (e.g. from a model file) give the same draws up to float32 rounding
    single = {k: dataclasses.replace(v, weights=v.weights.astype(np.float32), cholesky=v.cholesky.astype(np.float32))
              for k, v in params.items()}
    np.testing.assert_allclose(sample_factors(states, actions, dependency, lengths, model, noise,
                                              features.state_scale, features.scaled_actions, single, extras),
                               out, rtol=1e-5, atol=1e-5)


def test_sample_factors_refuses_parameters_of_other_features():
    features, params, args = _sample_factors_case({1: 2, 2: 2, 3: 2}, extra=True)
    states, actions = args[0], args[1]
    with pytest.raises(ValueError, match="features, expected"):  # extra-feature parameters without the extras
        sample_factors(*args, features.state_scale, features.scaled_actions, params)
    with pytest.raises(ValueError, match="extras must have shape"):
        sample_factors(*args, features.state_scale, features.scaled_actions, params, np.zeros((2, 2, 3)))
    extras = features.extras(states, actions[:, None])
    out = sample_factors(*args, features.state_scale, features.scaled_actions, params, extras)
    assert out.shape == states.shape


def test_sample_factors_does_not_depend_on_the_number_of_threads():
    import numba

    from mtfactors._threads import numba_threads

    features, params, args = _sample_factors_case({1: 3, 2: 3, 3: 3}, seed=14)
    runs = []
    for threads in sorted({1, numba.config.NUMBA_NUM_THREADS}):
        with numba_threads(threads):
            runs.append(sample_factors(*args, features.state_scale, features.scaled_actions, params))
    for other in runs[1:]:
        np.testing.assert_array_equal(other, runs[0])


def test_sample_factors_rejects_rows_it_cannot_sample():
    features, params, (states, actions, dependency, lengths, model, noise) = _sample_factors_case({1: 2, 3: 5})
    scale, table = features.state_scale, features.scaled_actions
    bad = lengths.copy()
    bad[0, 0] = 2  # no parameters of length 2
    with pytest.raises(ValueError, match="got a row of length 2"):
        sample_factors(states, actions, dependency, bad, model, noise, scale, table, params)
    bad[0, 0] = 0
    with pytest.raises(ValueError, match="got a row of length 0"):
        sample_factors(states, actions, dependency, bad, model, noise, scale, table, params)
    bad_model = model.copy()
    bad_model[lengths == 1] = 2  # length 1 has 2 models
    with pytest.raises(ValueError, match=r"must lie in \[0, 1\] for its length 1, got 2"):
        sample_factors(states, actions, dependency, lengths, bad_model, noise, scale, table, params)
    padded = dependency.copy()
    row = np.argwhere(lengths == 3)[0]
    padded[row[0], row[1], 2] = -1
    with pytest.raises(ValueError, match="padding only after them"):
        sample_factors(states, actions, padded, lengths, model, noise, scale, table, params)
    with pytest.raises(ValueError, match="lengths and model must have shape"):
        sample_factors(states, actions, dependency, lengths[:, :2], model, noise, scale, table, params)


def test_grouped_matmul_is_per_row_product():
    rng = np.random.default_rng(12)
    x = rng.normal(size=(30, 4))
    matrices = rng.normal(size=(5, 4, 2))
    model = rng.integers(0, 5, size=30)
    expected = np.stack([x[i] @ matrices[model[i]] for i in range(30)])
    np.testing.assert_allclose(grouped_matmul(x, model, matrices), expected, rtol=1e-12)
    assert grouped_matmul(x[:0], model[:0], matrices).shape == (0, 2)


def test_an_indefinite_covariance_is_repaired_not_fatal():
    covariance = np.array([[[1.0, 1.0], [1.0, 1.0 - 1e-17]]])  # singular/indefinite by round-off
    params = GaussianParameters.from_weights_and_covariance(np.zeros((1, 3, 2)), covariance)
    assert np.all(np.isfinite(params.log_norm)) and np.all(np.linalg.eigvalsh(params.covariance) > 0)


def _statistics_of_sets(phi, dx):
    """Plain statistics of row sets phi (M, L, B), dx (M, L, D)."""
    t = np.swapaxes(phi, -1, -2)
    return Statistics(t @ phi, t @ dx, np.swapaxes(dx, -1, -2) @ dx, np.full(phi.shape[0], float(phi.shape[1])))


@pytest.mark.parametrize("n_rows", [1, 2, 7, 11])
@pytest.mark.parametrize("centred", [False, True])
def test_the_dual_form_equals_the_primal_ridge_fit(n_rows, centred):
    """W = Phi^T K^-1 (dX - s Phi W_0) + s W_0 and the residuals' RSS: the fit_ridge of the same rows."""
    rng = np.random.default_rng(n_rows)
    m, b, d = 6, 12, 3
    phi, dx = rng.normal(size=(m, n_rows, b)), rng.normal(size=(m, n_rows, d))
    prior_weights = rng.normal(size=(b, d)) if centred else None
    settings = (0.3, 1e-6, 5.0, np.diag([1.0, 2.0, 0.5]), prior_weights)
    weights, covariance = fit_ridge_rows(phi, dx, *settings)
    reference = fit_ridge(_statistics_of_sets(phi, dx), *settings)
    np.testing.assert_allclose(weights, reference.weights, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(covariance, reference.covariance, rtol=1e-10, atol=1e-12)


def test_the_dual_form_without_ridge_is_the_minimum_norm_interpolant():
    """ridge = 0 with fewer rows than features: the jittered solution is the pseudo-inverse's (rows fitted
    exactly, RSS 0, the covariance the floor) to the jitter's accuracy."""
    rng = np.random.default_rng(4)
    phi, dx = rng.normal(size=(3, 4, 10)), rng.normal(size=(3, 4, 2))
    weights, covariance = fit_ridge_rows(phi, dx, 0.0, 1e-6)
    np.testing.assert_allclose(weights, np.linalg.pinv(phi) @ dx, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(covariance, np.broadcast_to(1e-6 * np.eye(2), covariance.shape), atol=1e-12)


def _set_statistics(rng, sizes, b=12, d=3):
    """SetStatistics of sets of ``sizes`` rows (the sets of at least b rows dense) and the rows of every set."""
    rows = [(rng.normal(size=(size, b)), rng.normal(size=(size, d))) for size in sizes]
    sizes = np.asarray(sizes)
    dense_sets, few_sets = np.flatnonzero(sizes >= b), np.flatnonzero(sizes < b)
    dense = (Statistics.concatenate([_batched(*rows[i]) for i in dense_sets]) if dense_sets.size
             else Statistics.zeros((0,), b, d))
    phi = np.concatenate([rows[i][0] for i in few_sets])
    dx = np.concatenate([rows[i][1] for i in few_sets])
    return SetStatistics(dense, dense_sets, phi, dx, few_sets, sizes[few_sets], sizes.size), rows


def test_set_statistics_fit_count_combine_and_gram_equal_plain_statistics():
    rng = np.random.default_rng(5)
    stats, rows = _set_statistics(rng, [1, 30, 3, 1, 12, 5, 3, 20])
    plain = Statistics.concatenate([_batched(p, x) for p, x in rows])
    np.testing.assert_array_equal(stats.count, plain.count)
    settings = (0.2, 1e-6, 5.0, np.eye(3), rng.normal(size=(12, 3)))
    fitted, reference = stats.fit(*settings), fit_ridge(plain, *settings)
    np.testing.assert_allclose(fitted.weights, reference.weights, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(fitted.covariance, reference.covariance, rtol=1e-9, atol=1e-12)
    weights = rng.uniform(size=(2, 8))
    for name in ("xtx", "xty", "yty", "count"):
        np.testing.assert_allclose(getattr(stats.combine(weights), name), getattr(plain.combine(weights), name),
                                   rtol=1e-12, atol=1e-12)
    order = np.array([6, 1, 0, 4, 6])
    np.testing.assert_allclose(stats.gram(order), plain.xtx[order], rtol=1e-12, atol=1e-12)


def test_set_statistics_of_few_row_sets_only():
    """No set with B rows: the dense part is empty and everything still works."""
    stats, rows = _set_statistics(np.random.default_rng(6), [1, 2, 1])
    plain = Statistics.concatenate([_batched(p, x) for p, x in rows])
    np.testing.assert_allclose(stats.combine(np.ones((1, 3))).xtx, plain.combine(np.ones((1, 3))).xtx, atol=1e-12)
    np.testing.assert_allclose(stats.fit(0.1).weights, fit_ridge(plain, 0.1).weights, rtol=1e-10, atol=1e-12)
