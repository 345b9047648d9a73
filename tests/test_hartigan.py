"""Hartigan's search (the start of the analytic EM) against a naive reference that refits every type of every
role for every candidate move."""

import numpy as np
import pytest

from mtfactors import collect_uniform
from mtfactors.envs import LakeCrossing
from mtfactors.envs.lake import LakeParams
from mtfactors.models import MTFactors
from mtfactors.models.hartigan import HartiganSearch, own_log_likelihood


def naive_hartigan(family, roles, n_objects, n_components, rng, max_sweeps=50):
    """Hartigan's method as written: each object in turn moves to the type with the best total objective,
    every objective refitted from the one-hot sums of its members."""
    types = rng.integers(n_components, size=n_objects)

    def objective(assignment):
        one_hot = np.eye(n_components)[assignment].T
        return sum(own_log_likelihood(family, stats.combine(one_hot), length).sum() for length, stats in roles)

    current = objective(types)
    for _ in range(max_sweeps):
        moved = False
        for f in rng.permutation(n_objects):
            candidates = []
            for t in range(n_components):
                trial = types.copy()
                trial[f] = t
                candidates.append(current if t == types[f] else objective(trial))
            best = int(np.argmax(candidates))
            if candidates[best] - current > 1e-9 * max(1.0, abs(current)):
                types[f], current, moved = best, candidates[best], True
        if not moved:
            break
    return types, current


def lake_roles(per_type, n_samples):
    """The analytic start's roles (the paper's rows I(f)) of MT-factors on a lake of ``per_type`` objects of
    each type."""
    lake = LakeCrossing(LakeParams.with_density((per_type,) * 4))
    data = collect_uniform(n_samples, 0, domain=lake)
    captured = {}

    def capture(self, roles, n_objects, rng):
        captured.update(family=self.family_, roles=[(length, stats) for length, _, stats, _ in roles],
                        n_objects=n_objects)
        raise StopIteration

    model = MTFactors(lake, random_state=0)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(MTFactors, "_hartigan", capture)
        with pytest.raises(StopIteration):
            model.fit(data)
    return captured


@pytest.mark.parametrize("per_type, n_samples", [(3, 150), (12, 30)])
def test_the_cached_search_makes_the_moves_of_the_naive_one(per_type, n_samples):
    """The caches (a value kept until its type's members change; a role in which the object has no rows kept
    whole) change nothing: the same types from the same random numbers. With 12 objects per type most objects
    never meet the agent, so the roles with it are mostly kept."""
    captured = lake_roles(per_type, n_samples)
    roles = captured["roles"]
    if per_type == 12:
        assert (roles[1][1].count == 0).mean() > 0.5
    for seed in range(2):
        search = HartiganSearch(captured["family"], roles, captured["n_objects"], 4)
        types, value = search.run(np.random.default_rng(seed))
        expected, expected_value = naive_hartigan(captured["family"], roles, captured["n_objects"], 4,
                                                  np.random.default_rng(seed))
        np.testing.assert_array_equal(types, expected)
        assert value == pytest.approx(expected_value, rel=1e-9)
