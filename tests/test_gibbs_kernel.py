"""MT-factors' Gibbs sweeps (eq. 7): the numba kernel draws the numpy reference's types from the same numbers."""

from types import SimpleNamespace

import numpy as np
import pytest

from mtfactors.models._gibbs import gibbs_sweeps, gibbs_sweeps_reference, sweep_layout
from mtfactors.models.mt_factors import MTFactors


def _problem(rng, n_factors, n_components, lengths):
    base = n_components + 1
    keys, tables = {}, {}
    for length in lengths:
        n_groups = int(rng.integers(0, 3 * n_factors))
        rows = [rng.choice(n_factors, size=length, replace=False) for _ in range(n_groups)]
        keys[length] = np.array(rows, dtype=np.int64).reshape(n_groups, length)
        tables[length] = rng.normal(0, 3, (n_groups, base**length))
    strides = {length: base ** np.arange(length - 1, -1, -1) for length in keys}
    occurrences = MTFactors._find_occurrences({k: SimpleNamespace(keys=v) for k, v in keys.items()}, n_factors)
    return keys, tables, strides, occurrences


@pytest.mark.parametrize("seed", range(6))
def test_the_kernel_draws_the_references_types(seed):
    rng = np.random.default_rng(seed)
    n_factors, n_components = int(rng.integers(2, 60)), int(rng.integers(1, 6))
    lengths = [(1,), (1, 2), (1, 2, 3), (2, 3)][seed % 4]
    keys, tables, strides, occurrences = _problem(rng, n_factors, n_components, lengths)
    layout = sweep_layout(keys, occurrences, strides, {k: (n_components + 1) ** k for k in keys}, n_factors)
    types = np.r_[0, rng.integers(1, n_components + 1, n_factors - 1)]
    uniform = rng.random((7, n_factors - 1))
    kernel = gibbs_sweeps(types, n_components, layout, tables, uniform)
    reference = gibbs_sweeps_reference(types, n_components, keys, occurrences, strides, tables, uniform)
    np.testing.assert_array_equal(kernel, reference)
    assert (kernel[:, 0] == 0).all() and kernel.min(initial=1) >= 0 and kernel.max() <= n_components


def test_a_decisive_table_fixes_every_type():
    # every object's own rows favour one type by 1,000 nats: every sweep draws it
    rng = np.random.default_rng(0)
    n_factors, n_components = 12, 3
    keys = {1: np.arange(n_factors).reshape(-1, 1)}
    wanted = np.r_[0, rng.integers(1, n_components + 1, n_factors - 1)]
    tables = {1: np.where(np.arange(n_components + 1)[None, :] == wanted[:, None], 0.0, -1e3)}
    strides = {1: np.array([1])}
    occurrences = MTFactors._find_occurrences({1: SimpleNamespace(keys=keys[1])}, n_factors)
    layout = sweep_layout(keys, occurrences, strides, {1: n_components + 1}, n_factors)
    samples = gibbs_sweeps(np.r_[0, np.ones(n_factors - 1, int)], n_components, layout, tables,
                           rng.random((3, n_factors - 1)))
    np.testing.assert_array_equal(samples, np.broadcast_to(wanted, samples.shape))
