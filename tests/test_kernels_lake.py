"""The numba kernels of the lake (mtfactors.envs._kernels) against their numpy references."""

import numpy as np
import pytest

from mtfactors.envs import _kernels
from mtfactors.envs.lake import LakeCrossing, LakeParams


def _positions(rng, n_states, n_factors, grid):
    """Positions in a small square; on an integer grid many distances tie exactly."""
    positions = rng.uniform(40, 60, (n_states, n_factors, 2))
    return np.round(positions) if grid else positions


@pytest.mark.parametrize("max_neighbours", [0, 1, 2, 3, 45])
@pytest.mark.parametrize("grid", [False, True])
@pytest.mark.parametrize("use_grid", [False, True])
def test_nearest_within_equals_the_numpy_reference(max_neighbours, grid, use_grid):
    # the scan and the cell grid, with exact ties (integer positions), the cap, one and two factors
    rng = np.random.default_rng(max_neighbours + 10 * grid)
    for n_factors in (1, 2, 41, 300):
        positions = _positions(rng, 30, n_factors, grid)
        out = _kernels.nearest_within(positions, 25.0, max_neighbours, use_grid)
        assert out.shape == (30, n_factors, 1 + max_neighbours) and out.dtype == np.int64
        np.testing.assert_array_equal(out, _kernels.nearest_within_reference(positions, 25.0, max_neighbours))


@pytest.mark.parametrize("seed", range(4))
def test_the_grid_finds_the_scans_tuples_on_any_layout(seed):
    # a lake of 4,001 factors at the paper's density, clusters, far outliers (objects float past the shore),
    # pairs at exactly the radius, everything at one point
    rng = np.random.default_rng(seed)
    layouts = [rng.uniform(0, 2000, (2, 4001, 2)), 50 + rng.normal(0, 3, (2, 500, 2)),
               np.concatenate([rng.uniform(0, 200, (2, 300, 2)), rng.uniform(-1e6, 1e6, (2, 5, 2))], axis=1),
               np.round(rng.uniform(0, 60, (2, 400, 2)) / 5) * 5, np.full((2, 150, 2), 7.0)]
    for positions in layouts:
        grid = _kernels.nearest_within(positions, 25.0, 2, True)
        np.testing.assert_array_equal(grid, _kernels.nearest_within(positions, 25.0, 2, False))
        if positions.shape[1] <= 500:
            np.testing.assert_array_equal(grid, _kernels.nearest_within_reference(positions, 25.0, 2))


def test_a_large_lake_steps_with_the_grid_as_with_the_scan():
    lake = LakeCrossing(LakeParams(n_objects_per_type=(60, 60, 60, 60), size=200 * np.sqrt(6)))
    assert lake._constants.use_grid
    rng = np.random.default_rng(0)
    states = lake.sample_uniform(rng, (20,))
    actions = lake.sample_actions(rng, (20,)).astype(np.int64)
    noise = rng.standard_normal(states.shape)
    scan = lake._constants._replace(use_grid=False)
    for with_noise in (False, True):
        np.testing.assert_array_equal(_kernels.transition(states, actions, noise, with_noise, lake._constants),
                                      _kernels.transition(states, actions, noise, with_noise, scan))
    np.testing.assert_allclose(_kernels.transition(states, actions, noise, True, lake._constants),
                               _kernels.transition_reference(states, actions, noise, True, lake._constants),
                               rtol=1e-12, atol=1e-12)


def test_the_lakes_constants_are_its_parameters():
    p = LakeParams(rho=0.3, radius=4.0, max_neighbours=3, object_shore="reflect", noise_std=(1, 2, 3, 4, 5))
    lake = LakeCrossing(p)
    constants = lake._constants
    assert isinstance(constants, _kernels.LakeConstants)
    types = lake.object_types
    inertia = np.asarray(p.inertia)
    expected = np.where(types[:, None] == types[None, :], 1.0, 0.3) * inertia[types][None, :]
    np.testing.assert_array_equal(constants.type_weight[constants.types[:, None], constants.types[None, :]], expected)
    assert constants.type_weight.shape == (5, 5) and not constants.use_grid  # 41 factors: the scan
    np.testing.assert_array_equal(constants.action_table, lake.action_table)
    np.testing.assert_array_equal(constants.noise_std, [1, 2, 3, 4, 5])
    assert (constants.radius2, constants.max_neighbours, constants.boat_inertia) == (16.0, 3, p.inertia[0])
    assert (constants.max_speed, constants.max_rotation, constants.size) == (p.max_speed, p.max_rotation, p.size)
    assert constants.reflect and not LakeCrossing()._constants.reflect


@pytest.mark.parametrize("object_shore", ["none", "reflect"])
@pytest.mark.parametrize("max_neighbours", [0, 2, 3])
def test_transition_equals_the_numpy_reference(object_shore, max_neighbours):
    rng = np.random.default_rng(max_neighbours)
    rho = np.eye(5) + (1 - np.eye(5)) * rng.uniform(0, 1, (5, 5))
    lake = LakeCrossing(LakeParams(rho=rho, max_neighbours=max_neighbours, object_shore=object_shore))
    states = lake.sample_uniform(rng, (64,))
    states[:32, :, :2] = 50.0 + rng.uniform(0, 15, (32, lake.n_factors, 2))  # dense: many interactions
    states[40:, :, :2] = rng.uniform(-2, 2, (24, lake.n_factors, 2)) + rng.choice([0.0, 200.0], (24, lake.n_factors, 2))
    states[5, 0, 2:4] = 0.0  # the boat at rest: no push
    actions = lake.sample_actions(rng, (64,)).astype(np.int64)
    noise = rng.standard_normal(states.shape) * 20  # large: clipping and the shore
    for with_noise in (False, True):
        args = (states, actions, noise if with_noise else np.empty((0, 0, 0)), with_noise, lake._constants)
        np.testing.assert_allclose(_kernels.transition(*args), _kernels.transition_reference(*args), rtol=1e-12,
                                   atol=1e-12)


def test_reference_takes_any_batch_shape():
    lake = LakeCrossing(LakeParams(object_shore="reflect"))
    rng = np.random.default_rng(3)
    states = lake.sample_uniform(rng, (2, 3))
    actions = lake.sample_actions(rng, (2, 3))
    noise = rng.standard_normal(states.shape) * 5
    constants = lake._constants
    batched = _kernels.transition_reference(states, actions, noise, True, constants)
    flat = _kernels.transition_reference(states.reshape(6, -1, 5), actions.reshape(6), noise.reshape(6, -1, 5), True,
                                         constants)
    np.testing.assert_array_equal(batched.reshape(flat.shape), flat)
    single = _kernels.transition_reference(states[1, 2], actions[1, 2], noise[1, 2], True, constants)
    np.testing.assert_array_equal(single, batched[1, 2])


def test_the_lakes_methods_run_the_kernels_and_the_references():
    lake = LakeCrossing()
    rng = np.random.default_rng(4)
    states = lake.sample_uniform(rng, (8,))
    actions = lake.sample_actions(rng, (8,))
    noise = rng.standard_normal(states.shape)
    constants = lake._constants
    np.testing.assert_array_equal(lake.transition_with_noise(states, actions, noise),
                                  _kernels.transition(states, actions, noise, True, constants))
    np.testing.assert_array_equal(lake.expected_next(states, actions),
                                  _kernels.transition(states, actions, noise, False, constants))
    np.testing.assert_array_equal(lake.transition_with_noise_reference(states, actions, noise),
                                  _kernels.transition_reference(states, actions, noise, True, constants))
    np.testing.assert_array_equal(lake._expected_next_reference(states, actions, lake.dependency(states)),
                                  _kernels.transition_reference(states, actions, noise, False, constants))
    next_states, reward, terminal = lake.step_unchecked(states, actions, noise)
    np.testing.assert_array_equal(next_states, _kernels.transition(states, actions, noise, True, constants))
    np.testing.assert_array_equal(reward, lake.reward(states, actions, next_states))
    np.testing.assert_array_equal(terminal, lake.terminal(next_states))
    np.testing.assert_array_equal(lake.dependency(states),
                                  _kernels.nearest_within_reference(states[..., :2], 25.0, 2))
