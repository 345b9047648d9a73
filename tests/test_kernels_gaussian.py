"""The sampling kernel of the Gaussian factor model (mtfactors._gaussian_kernels) against its numpy reference."""

import numpy as np
import pytest

from mtfactors import LakeCrossing, _gaussian_kernels
from mtfactors._threads import numba_threads
from mtfactors.features import FeatureMap
from mtfactors.gaussian import GaussianParameters, sample_factors

LAKE = LakeCrossing()


def _parameters(n_models, n_features, d, seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n_models, d, d))
    covariance = a @ np.swapaxes(a, -1, -2) + 0.1 * np.eye(d)
    return GaussianParameters.from_weights_and_covariance(0.1 * rng.normal(size=(n_models, n_features, d)),
                                                          covariance)


def _lake_case(model_counts, extra, n=40, seed=0):
    """Lake states squeezed together (tuples of every length), the kernel's arguments laid out as by
    :func:`mtfactors.gaussian.sample_factors` (a dummy for a length without parameters)."""
    rng = np.random.default_rng(seed)
    features = FeatureMap(LAKE.action_table, 5, state_scale=LAKE.state_scale, action_scale=LAKE.action_scale,
                          extra=LAKE.extra_features if extra else None, n_extra=LAKE.n_extra_features if extra else 0)
    states = LAKE.sample_uniform(rng, (n,))
    states[..., :2] = 50.0 + rng.uniform(0, 20, states[..., :2].shape)
    actions = LAKE.sample_actions(rng, (n,))
    dependency = LAKE.dependency(states)
    available = (dependency >= 0).sum(-1)
    lengths = np.minimum(available, rng.integers(1, 4, available.shape))  # some rows use a prefix
    present = sorted(model_counts)
    lengths = np.array(present)[np.searchsorted(present, lengths, side="right") - 1]  # a length with parameters
    params = {length: _parameters(m, features.n_features(length), 5, seed=length) for length, m in model_counts.items()}
    model = np.vectorize(lambda length: rng.integers(params[length].n_models))(lengths)
    noise = rng.standard_normal(states.shape)
    extras = features.extras(states, actions[:, None]) if extra else np.zeros(states.shape[:2] + (0,))
    empty_w, empty_c = np.zeros((1, 1, 5)), np.zeros((1, 5, 5))
    weights = tuple(params[k].weights if k in params else empty_w for k in (1, 2, 3))
    cholesky = tuple(params[k].cholesky if k in params else empty_c for k in (1, 2, 3))
    kernel_args = (states, actions.astype(np.int64), dependency, lengths.astype(np.int64), model.astype(np.int64),
                   noise, features.state_scale, features.scaled_actions, weights, cholesky, extras)
    return features, params, kernel_args


@pytest.mark.parametrize("extra", [False, True])
@pytest.mark.parametrize("model_counts", [{1: 3, 2: 4, 3: 2}, {1: 2, 3: 5}])
def test_kernel_and_public_function_equal_the_numpy_reference(model_counts, extra):
    features, params, args = _lake_case(model_counts, extra)
    assert set(np.unique(args[3])) == set(model_counts)  # every length with parameters is used
    expected = _gaussian_kernels.sample_factors_reference(*args)
    runs = []
    for threads in (1, 2):
        with numba_threads(threads):
            runs.append(_gaussian_kernels.sample_factors(*args))
    np.testing.assert_array_equal(runs[1], runs[0])  # the result does not depend on the number of threads
    np.testing.assert_allclose(runs[0], expected, rtol=1e-12, atol=1e-12)
    states, actions, dependency, lengths, model, noise = args[:6]
    public = sample_factors(states, actions, dependency, lengths, model, noise, features.state_scale,
                            features.scaled_actions, params, args[-1] if extra else None)
    np.testing.assert_array_equal(public, runs[0])


def test_reference_is_the_feature_maps_formula_row_by_row():
    features, params, args = _lake_case({1: 2, 2: 2, 3: 2}, extra=True, n=5, seed=1)
    states, actions, dependency, lengths, model, noise = args[:6]
    out = _gaussian_kernels.sample_factors_reference(*args)
    for s in range(states.shape[0]):
        for f in range(states.shape[1]):
            length, m = lengths[s, f], model[s, f]
            phi = features.transform(states[s, dependency[s, f, :length]][None], actions[s:s + 1])[0]
            expected = states[s, f] + phi @ params[length].weights[m] + params[length].cholesky[m] @ noise[s, f]
            np.testing.assert_allclose(out[s, f], expected, rtol=1e-12, atol=1e-12)


def test_an_empty_batch():
    _, _, args = _lake_case({1: 2, 2: 2, 3: 2}, extra=False, n=3)
    empty = tuple(a[:0] if i < 6 or i == 10 else a for i, a in enumerate(args))
    assert _gaussian_kernels.sample_factors(*empty).shape == (0, LAKE.n_factors, 5)
    assert _gaussian_kernels.sample_factors_reference(*empty).shape == (0, LAKE.n_factors, 5)
