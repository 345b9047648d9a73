"""Hartigan's search (the start of the analytic EM) against a naive reference that refits every type of every
role for every candidate move."""

import numpy as np
import pytest

from mtfactors import collect_uniform
from mtfactors.envs import LakeCrossing
from mtfactors.envs.lake import LakeParams
from mtfactors.models import MTFactors, _hartigan_kernel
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


def lake_roles(per_type, n_samples, **settings):
    """The analytic start's roles (the paper's rows I(f)) of MT-factors on a lake of ``per_type`` objects of
    each type."""
    lake = LakeCrossing(LakeParams.with_density((per_type,) * 4))
    data = collect_uniform(n_samples, 0, domain=lake)
    captured = {}

    def capture(self, roles, n_objects, rng):
        captured.update(family=self.family_, roles=[(length, stats) for length, _, stats, _ in roles],
                        n_objects=n_objects)
        raise StopIteration

    model = MTFactors(lake, random_state=0, **settings)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(MTFactors, "_hartigan", capture)
        with pytest.raises(StopIteration):
            model.fit(data)
    return captured


@pytest.mark.parametrize("compiled", [False, True])
@pytest.mark.parametrize("per_type, n_samples", [(3, 150), (12, 30)])
def test_the_cached_search_makes_the_moves_of_the_naive_one(per_type, n_samples, compiled):
    """The caches (a value kept until its type's members change; a role in which the object has no rows kept
    whole) change nothing: the same types from the same random numbers. With 12 objects per type most objects
    never meet the agent, so the roles with it are mostly kept."""
    captured = lake_roles(per_type, n_samples)
    roles = captured["roles"]
    if per_type == 12:
        assert (roles[1][1].count == 0).mean() > 0.5
    for seed in range(2):
        search = HartiganSearch(captured["family"], roles, captured["n_objects"], 4, compiled=compiled)
        types, value = search.run(np.random.default_rng(seed))
        expected, expected_value = naive_hartigan(captured["family"], roles, captured["n_objects"], 4,
                                                  np.random.default_rng(seed))
        np.testing.assert_array_equal(types, expected)
        assert value == pytest.approx(expected_value, rel=1e-9)


@pytest.mark.parametrize("settings", [{}, {"shrink_to_pooled": True}, {"covariance_prior": 0.0, "ridge": 0.0},
                                      {"ridge": 1.0, "covariance_floor": 1e-3}])
def test_the_compiled_values_are_the_generic_family_fits(settings):
    """The kernel's ridge MAP and own log-likelihood of every type against the family's fit and paired score,
    with the covariance prior, the pooled centre, ridge 0 (the jitter) and a larger floor. Without ridge a
    role's models interpolate their rows and its values agree to 1e-8 only (Cholesky against LU)."""
    captured = lake_roles(5, 120, **settings)
    rtol = 1e-8 if settings.get("ridge") == 0 else 1e-10
    family = captured["family"]
    rng = np.random.default_rng(0)
    for length, stats in captured["roles"]:
        one_hot = np.eye(4)[rng.integers(4, size=captured["n_objects"])].T
        sums = stats.combine(one_hot)
        centre = family.prior_weights.get(stats.n_features)
        prior_covariance = (np.zeros((stats.xty.shape[-1],) * 2) if family.prior_covariance is None
                            else family.prior_covariance)
        values, ok = _hartigan_kernel.own_values(
            sums.xtx, sums.xty, sums.yty, sums.count, float(family.ridge), float(family.covariance_floor),
            float(family.prior_count), prior_covariance,
            np.zeros(stats.xty.shape[1:]) if centre is None else centre, centre is not None)
        assert ok
        np.testing.assert_allclose(values, own_log_likelihood(family, sums, length), rtol=rtol)
        single, _ = _hartigan_kernel.own_values(stats.xtx[:3], stats.xty[:3], stats.yty[:3], stats.count[:3],
                                               float(family.ridge), float(family.covariance_floor),
                                               float(family.prior_count), prior_covariance,
                                               np.zeros(stats.xty.shape[1:]) if centre is None else centre,
                                               centre is not None)
        np.testing.assert_allclose(single, own_log_likelihood(family, stats[np.arange(3)], length), rtol=rtol,
                                   atol=1e-9)


def test_the_compiled_search_is_the_generic_one_on_many_objects():
    """121 factors: the same types and objective as the generic search."""
    captured = lake_roles(30, 60)
    assert HartiganSearch(captured["family"], captured["roles"], captured["n_objects"], 4).compiled
    for seed in range(2):
        runs = [HartiganSearch(captured["family"], captured["roles"], captured["n_objects"], 4,
                               compiled=compiled).run(np.random.default_rng(seed)) for compiled in (True, False)]
        np.testing.assert_array_equal(runs[0][0], runs[1][0])
        assert runs[0][1] == pytest.approx(runs[1][1], rel=1e-10)


def test_a_failed_factorisation_falls_back_to_the_generic_search(monkeypatch):
    """Where the kernel cannot factor a covariance (the generic fit clips its eigenvalues instead), the start is
    run again by the generic search from the same random numbers."""
    captured = lake_roles(3, 80)
    calls = []
    original = HartiganSearch._run_generic

    def spy(self, rng):
        calls.append(1)
        return original(self, rng)

    monkeypatch.setattr(HartiganSearch, "_run_generic", spy)
    monkeypatch.setattr(_hartigan_kernel, "own_values", lambda *args: (np.zeros(args[3].shape[0]), False))
    search = HartiganSearch(captured["family"], captured["roles"], captured["n_objects"], 4, compiled=True)
    types, value = search.run(np.random.default_rng(3))
    assert calls == [1]
    monkeypatch.undo()
    expected = HartiganSearch(captured["family"], captured["roles"], captured["n_objects"], 4,
                              compiled=False).run(np.random.default_rng(3))
    np.testing.assert_array_equal(types, expected[0])
    assert value == expected[1]


def test_the_best_start_is_the_first_of_those_tied_to_round_off():
    from mtfactors.models.mt_factors import best_start

    a, b, c = np.array([0, 1]), np.array([1, 0]), np.array([1, 1])
    assert best_start([(a, 1000.0), (b, 1000.0 + 1e-9), (c, 10.0)]) is a  # a tie: the first
    assert best_start([(a, 1000.0), (b, 1000.1), (c, 10.0)]) is b  # better by more than round-off
    assert best_start([(c, -5.0), (a, -3.0), (b, -3.0)]) is a


def test_the_compiled_search_off_the_main_thread_is_the_same():
    """Off the main thread the sweeps try one after the other (numba's workqueue layer would abort on two
    threads' parallel kernels at once): the same types and objective as on the main thread's parallel tries."""
    from concurrent.futures import ThreadPoolExecutor

    captured = lake_roles(30, 60)

    def run():
        return HartiganSearch(captured["family"], captured["roles"], captured["n_objects"], 4).run(
            np.random.default_rng(3))

    on_main = run()
    with ThreadPoolExecutor(1) as pool:
        off_main = pool.submit(run).result()
    np.testing.assert_array_equal(on_main[0], off_main[0])
    assert on_main[1] == off_main[1]
