"""FeatureMap: phi(x_h, a) = upper triangle of z (x) z, z = (1, x_h/scale, a/scale) (Sec. 5.2)."""

import numpy as np
import pytest

from mtfactors.envs.lake import LakeCrossing
from mtfactors.features import FeatureMap


def reference_phi(x_h, action_vector, state_scale, action_scale):
    """phi of one row, written out: every z_i z_j with i <= j, row-major."""
    z = np.concatenate([[1.0], (x_h / state_scale).ravel(), action_vector / action_scale])
    return np.array([z[i] * z[j] for i in range(z.size) for j in range(i, z.size)])


@pytest.fixture(scope="module")
def lake_features():
    return FeatureMap.for_domain(LakeCrossing())


def test_feature_counts_are_the_papers(lake_features):
    # |h| = 1, 2, 3 with D = 5 and a 2-d action: len(z) = 8, 13, 18 and B = 36, 91, 171.
    assert [lake_features.z_dim(length) for length in (1, 2, 3)] == [8, 13, 18]
    assert [lake_features.n_features(length) for length in (1, 2, 3)] == [36, 91, 171]


@pytest.mark.parametrize("length", [1, 2, 3])
def test_transform_matches_the_written_out_products(lake_features, length):
    rng = np.random.default_rng(length)
    lake = LakeCrossing()
    x_h = lake.sample_uniform(rng, (7,))[:, :length]
    actions = rng.integers(0, lake.n_actions, size=7)
    phi = lake_features.transform(x_h, actions)
    assert phi.shape == (7, lake_features.n_features(length))
    for row in range(7):
        expected = reference_phi(x_h[row], lake.action_table[actions[row]], lake.state_scale, lake.action_scale)
        np.testing.assert_allclose(phi[row], expected, rtol=1e-13, atol=1e-15)


def test_scaling_is_division_before_the_products():
    rng = np.random.default_rng(0)
    table = rng.normal(size=(4, 3))
    state_scale, action_scale = np.array([2.0, 5.0]), np.array([1.0, 3.0, 0.5])
    scaled = FeatureMap(table, 2, state_scale, action_scale)
    raw = FeatureMap(table / action_scale, 2)
    x_h = rng.normal(size=(6, 2, 2))
    actions = rng.integers(0, 4, size=6)
    np.testing.assert_allclose(scaled.transform(x_h, actions), raw.transform(x_h / state_scale, actions))
    # the constant feature is first, and 1
    np.testing.assert_array_equal(scaled.transform(x_h, actions)[:, 0], 1.0)


@pytest.mark.parametrize("length, prefix", [(2, 1), (3, 1), (3, 2), (3, 3), (1, 1)])
def test_prefix_columns_give_the_features_of_the_prefix(lake_features, length, prefix):
    rng = np.random.default_rng(10 * length + prefix)
    lake = LakeCrossing()
    x_h = lake.sample_uniform(rng, (5,))[:, :length]
    actions = rng.integers(0, lake.n_actions, size=5)
    full = lake_features.transform(x_h, actions)
    columns = lake_features.prefix_columns(length, prefix)
    np.testing.assert_allclose(full[:, columns], lake_features.transform(x_h[:, :prefix], actions))


def test_other_dimensions_and_action_tables():
    # D = 3, a 1-d action table: len(z) = 1 + 3 L + 1
    features = FeatureMap(np.array([[-1.0], [0.0], [1.0]]), 3)
    assert [features.n_features(length) for length in (1, 2)] == [15, 36]
    phi = features.transform(np.ones((2, 2, 3)), np.array([0, 2]))
    assert phi.shape == (2, 36)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"action_table": np.zeros(3)}, "action_table must have shape"),
        ({"action_table": np.zeros((0, 2))}, "action_table must have shape"),
        ({"state_scale": np.array([1.0, 0.0])}, "state_scale must be 2 positive"),
        ({"state_scale": np.array([1.0])}, "state_scale must be 2 positive"),
        ({"action_scale": np.array([np.nan])}, "action_scale must be 1 positive"),
        ({"action_table": "abc"}, "action_table must be an array of numbers"),
    ],
)
def test_bad_construction_is_refused(kwargs, message):
    arguments = {"action_table": np.zeros((3, 1)), "factor_dim": 2, **kwargs}
    with pytest.raises((ValueError, TypeError), match=message):
        FeatureMap(**arguments)


def test_prefix_length_out_of_range(lake_features):
    with pytest.raises(ValueError, match="prefix_length must be in"):
        lake_features.prefix_columns(2, 3)
    with pytest.raises(ValueError, match="prefix_length must be in"):
        lake_features.prefix_columns(2, 0)


# ------------------------------------------------------------ features relative to the factor itself
def reference_relative_z(x_h, action_vector, state_scale, action_scale, positions, relative):
    """z of one row with relative entries, written out: the factor's own numbers without the positions, then
    each member's numbers, minus the factor's own on the positions and relative entries."""
    own = [x_h[0, k] / state_scale[k] for k in range(x_h.shape[1]) if k not in positions]
    members = []
    for g in range(1, x_h.shape[0]):
        for k in range(x_h.shape[1]):
            value = x_h[g, k] - x_h[0, k] if (k in positions or k in relative) else x_h[g, k]
            members.append(value / state_scale[k])
    return np.concatenate([[1.0], own, members, action_vector / action_scale])


@pytest.mark.parametrize("positions, relative", [((0, 1), (2, 3)), ((1,), ()), ((), (4,))])
def test_relative_features_match_the_written_out_products(positions, relative):
    lake = LakeCrossing()
    features = FeatureMap(lake.action_table, 5, lake.state_scale, lake.action_scale, position_entries=positions,
                          relative_entries=relative)
    assert not features.plain and FeatureMap(lake.action_table, 5).plain
    rng = np.random.default_rng(len(positions))
    for length in (1, 2, 3):
        x_h = lake.sample_uniform(rng, (6,))[:, :length]
        actions = rng.integers(0, lake.n_actions, 6)
        phi = features.transform(x_h, actions)
        assert phi.shape == (6, features.n_features(length))
        assert features.z_dim(length) == 1 + 5 * length - len(positions) + 2
        for row in range(6):
            z = reference_relative_z(x_h[row], lake.action_table[actions[row]], lake.state_scale, lake.action_scale,
                                     positions, relative)
            expected = np.array([z[i] * z[j] for i in range(z.size) for j in range(i, z.size)])
            np.testing.assert_allclose(phi[row], expected, rtol=1e-12, atol=1e-15)
        for prefix in range(1, length + 1):  # a prefix's features are columns of the tuple's
            np.testing.assert_allclose(phi[:, features.prefix_columns(length, prefix)],
                                       features.transform(x_h[:, :prefix], actions), rtol=1e-12, atol=1e-15)
        moved = x_h.copy()  # the whole scene moved along the positions: the same features
        moved[:, :, list(positions)] += 41.5
        np.testing.assert_allclose(features.transform(moved, actions), phi, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("kwargs, error, message", [
    ({"position_entries": [5]}, ValueError, r"position_entries must be distinct indices in \[0, 5\)"),
    ({"relative_entries": [1, 1]}, ValueError, "relative_entries must be distinct indices"),
    ({"position_entries": [0.5]}, TypeError, "position_entries must be a sequence of ints"),
    ({"position_entries": [0, 1], "relative_entries": [1]}, ValueError, "must be disjoint"),
])
def test_relative_entries_are_checked(kwargs, error, message):
    with pytest.raises(error, match=message):
        FeatureMap(np.eye(2), 5, **kwargs)


def test_relative_features_leave_a_moved_data_set_s_fit_unchanged():
    from synthetic_domain import BeadsOnAWire

    from mtfactors import Transitions, collect_uniform
    from mtfactors.models import MTFactors, STFactors

    class MovingBeads(BeadsOnAWire):  # the beads' dependency is by distance: the same tuples when moved
        position_entries = (0,)

    plain, relative = BeadsOnAWire(), MovingBeads()
    data = collect_uniform(300, random_state=3, domain=plain)
    shift = np.zeros(3)
    shift[0] = 23.0
    moved = Transitions(data.states + shift, data.actions, data.next_states + shift)
    np.testing.assert_array_equal(relative.dependency(moved.states), relative.dependency(data.states))
    makers = (lambda domain: STFactors(domain, ridge=0.1),
              lambda domain: MTFactors(domain, n_components=2, ridge=0.1, n_gibbs_samples=2, random_state=0))
    for make in makers:
        fits = [make(domain).fit(d) for domain in (relative, plain) for d in (data, moved)]
        for length, params in fits[0].parameters_.items():
            np.testing.assert_allclose(fits[1].parameters_[length].weights, params.weights, rtol=1e-6, atol=1e-9)
            # the paper's absolute features see the move (the check can fail)
            assert not np.allclose(fits[3].parameters_[length].weights, fits[2].parameters_[length].weights,
                                   rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(fits[1].log_likelihood(moved), fits[0].log_likelihood(data), rtol=1e-6)
    # sampling (numpy's path) uses the relative features too: the mean step of a moved scene is the moved step
    states, actions = data.states[:7], data.actions[:7]
    zero = np.zeros(states.shape)
    for fit, moves in ((fits[0], True), (fits[2], False)):
        step = fit.transition_with_noise(states, actions, zero)
        step_moved = fit.transition_with_noise(states + shift, actions, zero)
        assert np.allclose(step_moved, step + shift, rtol=1e-9, atol=1e-9) == moves
