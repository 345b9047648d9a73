"""Extra per-factor features (beyond the paper): the lake's make its mean step linear in the features."""

import numpy as np
import pytest

from mtfactors import collect_uniform
from mtfactors.envs.lake import LakeCrossing
from mtfactors.features import FeatureMap
from mtfactors.models import MTFactors, STFactors, load_model


@pytest.fixture(scope="module")
def lake():
    return LakeCrossing()


@pytest.fixture(scope="module")
def extra_features(lake):
    return FeatureMap.for_domain(lake, extra_features=True)


def _moving_states(lake, rng, n):
    """Uniform lake states whose velocities are not tiny (and one at rest)."""
    states = lake.sample_uniform(rng, (n,))
    states[0, :, 2:4] = 0.0
    return states


def test_counts_and_layout(lake, extra_features):
    quadratic = FeatureMap.for_domain(lake)
    assert [extra_features.n_features(length) for length in (1, 2, 3)] == [36 + 6, 91 + 12, 171 + 18]
    rng = np.random.default_rng(0)
    x_h = lake.sample_uniform(rng, (9,))[:, :3]
    actions = rng.integers(0, lake.n_actions, 9)
    phi = extra_features.transform(x_h, actions)
    np.testing.assert_array_equal(phi[:, :171], quadratic.transform(x_h, actions))
    for position in range(3):  # then the 6 extras of each factor of the tuple, in the tuple's order
        np.testing.assert_allclose(phi[:, 171 + 6 * position:171 + 6 * (position + 1)],
                                   lake.extra_features(x_h[:, position], actions))


@pytest.mark.parametrize("length, prefix", [(2, 1), (3, 1), (3, 2), (3, 3)])
def test_prefix_columns_with_extras(lake, extra_features, length, prefix):
    rng = np.random.default_rng(length + 10 * prefix)
    x_h = lake.sample_uniform(rng, (5,))[:, :length]
    actions = rng.integers(0, lake.n_actions, 5)
    full = extra_features.transform(x_h, actions)
    np.testing.assert_array_equal(full[:, extra_features.prefix_columns(length, prefix)],
                                  extra_features.transform(x_h[:, :prefix], actions))


def _least_squares_residual(phi, target):
    weights, *_ = np.linalg.lstsq(phi, target, rcond=None)
    return np.max(np.abs(phi @ weights - target))


def test_the_boat_alone_is_exact_with_extras_and_not_without(lake, extra_features):
    # The noise-free step of the boat in an empty lake (its action term divides by the speed).
    rng = np.random.default_rng(1)
    boat = _moving_states(lake, rng, 3000)[:, :1]
    actions = rng.integers(0, lake.n_actions, 3000)
    alone = np.full((3000, 1, lake.max_dependencies), -1)
    alone[..., 0] = 0
    target = (lake._expected_next_reference(boat, actions, alone, lake._constants.types[:1]) - boat)[:, 0]
    assert _least_squares_residual(extra_features.transform(boat, actions), target) < 1e-6
    quadratic = FeatureMap.for_domain(lake).transform(boat, actions)
    assert _least_squares_residual(quadratic, target) > 1e-2  # the paper's features only approximate it


@pytest.mark.parametrize("factor, neighbours", [(0, (5,)), (0, (25, 35)), (12, (3,)), (33, (21, 2))])
def test_interactions_of_one_type_tuple_are_exact(lake, extra_features, factor, neighbours):
    # Every row whose tuple has the same types has one exact linear model: the weights w depend on the types only.
    rng = np.random.default_rng(factor + sum(neighbours))
    n = 2000
    states = _moving_states(lake, rng, n)
    actions = rng.integers(0, lake.n_actions, n)
    dependency = np.full((n, lake.n_factors, lake.max_dependencies), -1)
    dependency[..., 0] = np.arange(lake.n_factors)
    tuple_ = (factor, *neighbours)
    dependency[:, factor, :len(tuple_)] = tuple_
    target = lake._expected_next_reference(states, actions, dependency)[:, factor] - states[:, factor]
    phi = extra_features.transform(states[:, list(tuple_)], actions)
    assert _least_squares_residual(phi, target) < 1e-6


def test_extra_features_are_validated(lake):
    with pytest.raises(ValueError, match="x must have shape"):
        lake.extra_features(np.zeros((3, 4)), np.zeros(3, dtype=int))
    with pytest.raises(ValueError, match="actions must be in"):
        lake.extra_features(np.zeros((3, 5)), np.full(3, lake.n_actions))
    with pytest.raises(TypeError, match="actions must be integers"):
        lake.extra_features(np.zeros((3, 5)), np.zeros(3))


class _NoExtras:
    """A domain without extra features (the synthetic test domain's interface is enough)."""

    action_table = np.zeros((2, 1))
    factor_dim = 2


def test_a_domain_without_extras_is_refused():
    with pytest.raises(ValueError, match="extra_features=True needs a domain"):
        FeatureMap.for_domain(_NoExtras(), extra_features=True)
    with pytest.raises(ValueError, match="go together"):
        FeatureMap(np.zeros((2, 1)), 2, extra=lambda x, a: x, n_extra=0)
    with pytest.raises(TypeError, match="extra must be a callable"):
        FeatureMap(np.zeros((2, 1)), 2, extra=3, n_extra=1)


@pytest.fixture(scope="module")
def data():
    return collect_uniform(1500, random_state=3)


@pytest.mark.parametrize("cls, kwargs", [(STFactors, {}), (MTFactors, {"n_components": 2, "random_state": 0,
                                                                        "n_init": 1, "max_iter": 3})])
def test_models_fit_sample_and_round_trip_with_extras(cls, kwargs, data, tmp_path, lake):
    model = cls(lake, ridge=0.1, extra_features=True, **kwargs).fit(data)
    assert model.parameters_[1].weights.shape[1] == 42
    held_out = collect_uniform(500, random_state=4)
    # the boat's own motion (no object near) is far better predicted: the quadratic features cannot divide by the
    # speed (measured at 1500 samples: velocity RMSE about 0.035 against 0.127, rotation 0.017 against 0.128)
    plain = cls(lake, ridge=0.1, **kwargs).fit(data)
    alone = (lake.dependency(held_out.states)[:, 0] >= 0).sum(-1) == 1
    truth = lake.expected_next(held_out.states, held_out.actions)[alone, 0, 2:]
    boat_error = {}
    for name, m in (("extra", model), ("plain", plain)):
        mean = m.transition_with_noise(held_out.states, held_out.actions, np.zeros_like(held_out.states))
        boat_error[name] = np.sqrt(np.mean((mean[alone, 0, 2:] - truth) ** 2, axis=0))
    assert np.all(boat_error["extra"] < 0.6 * boat_error["plain"]), boat_error
    # it scores with the extras (the kernel against the features: tests/test_gaussian.py)
    assert np.all(np.isfinite(model.log_likelihood(held_out)))
    path = tmp_path / "model.npz"
    model.save(path)
    loaded = load_model(path)
    assert loaded.extra_features is True
    np.testing.assert_allclose(loaded.log_likelihood(held_out), model.log_likelihood(held_out))
    noise = np.random.default_rng(5).standard_normal(held_out.states.shape)
    np.testing.assert_allclose(loaded.transition_with_noise(held_out.states, held_out.actions, noise),
                               model.transition_with_noise(held_out.states, held_out.actions, noise))


def test_extra_features_must_be_a_bool(data, lake):
    with pytest.raises(TypeError, match="extra_features must be True or False"):
        STFactors(lake, extra_features="yes").fit(data)
