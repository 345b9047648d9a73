"""MT-factors: latent object types by EM (Sec. 4, Algorithm 1, App. A-C)."""

import json
import warnings

import numpy as np
import pytest
from scipy.special import logsumexp
from scipy.stats import multivariate_normal
from sklearn.exceptions import ConvergenceWarning
from synthetic_domain import BeadsOnAWire

from mtfactors import LakeParams, Transitions, collect_uniform
from mtfactors._io import atomic_savez
from mtfactors.envs.lake import LakeCrossing
from mtfactors.models import MTFactors, load_model
from mtfactors.models.rows import build_blocks

LAKE = LakeCrossing()
BEADS = BeadsOnAWire()


@pytest.fixture(scope="module")
def lake_data():
    return collect_uniform(600, random_state=1)


@pytest.fixture(scope="module")
def beads_data():
    return collect_uniform(400, random_state=2, domain=BEADS)


@pytest.fixture(scope="module")
def beads_mt(beads_data):
    return MTFactors(BEADS, n_components=2, ridge=0.1, n_gibbs_samples=5, random_state=0).fit(beads_data)


def test_learned_state(beads_mt):
    model = beads_mt
    assert model.assignments_.shape == (5, BEADS.n_factors - 1)
    assert model.assignments_.min() >= 1 and model.assignments_.max() <= 2
    co = model.coassignment_
    assert co.shape == (12, 12)
    np.testing.assert_array_equal(co, co.T)
    np.testing.assert_array_equal(np.diag(co), 1.0)
    np.testing.assert_allclose(co, (model.assignments_[:, :, None] == model.assignments_[:, None, :]).mean(0))
    assert len(model.log_likelihood_) == model.n_iter_ >= 1
    assert len(model.analytic_log_likelihood_) == model.analytic_n_iter_
    assert isinstance(model.converged_, bool) and model.fit_seconds_ > 0
    assert model.n_type_samples == 5


def test_same_seed_same_model(beads_data, beads_mt):
    again = MTFactors(BEADS, n_components=2, ridge=0.1, n_gibbs_samples=5, random_state=0).fit(beads_data)
    np.testing.assert_array_equal(again.assignments_, beads_mt.assignments_)
    for length in again.parameters_:
        np.testing.assert_array_equal(again.parameters_[length].weights, beads_mt.parameters_[length].weights)
    generator = MTFactors(BEADS, n_components=2, ridge=0.1, n_gibbs_samples=5,
                          random_state=np.random.default_rng(0)).fit(beads_data)
    np.testing.assert_array_equal(generator.assignments_, beads_mt.assignments_)


def _random_start(self, roles, n_objects, rng, max_sweeps=50):
    """Replaces the Hartigan start: random hard types (to give the analytic EM work to do)."""
    return rng.integers(self.n_components, size=n_objects), 0.0


def test_analytic_em_is_monotone_with_an_exact_m_step(monkeypatch):
    # With covariance_prior=0, a vanishing ridge and floor, the M-step is the exact maximiser of the
    # expected complete log-likelihood of the rows I(f): the marginal log-likelihood of the mixture
    # (eq. 4) must not decrease, beyond round-off, from any start.
    monkeypatch.setattr(MTFactors, "_hartigan", _random_start)
    data = collect_uniform(150, random_state=5)
    for seed in range(3):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            model = MTFactors(n_components=4, ridge=1e-9, covariance_prior=0.0, covariance_floor=1e-12, tol=0.0,
                              analytic_max_iter=25, max_iter=1, n_init=1, random_state=seed).fit(data)
        history = np.array(model.analytic_log_likelihood_)
        assert history.size > 2
        assert history[-1] > history[0]  # the EM did move
        assert np.diff(history).min() >= -1e-10 * np.abs(history).max()


def test_analytic_phase_never_decreases_on_lake_data(lake_data):
    # The default model (ridge 0.1, covariance prior nu = D + 2, floor 1e-6): the M-step is not the
    # exact maximiser of the unpenalised marginal likelihood that is recorded, so only round-off
    # level changes are allowed here, from the Hartigan starts the fit really uses.
    for seed in range(2):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            model = MTFactors(n_components=4, tol=0.0, analytic_max_iter=15, max_iter=1, n_init=1,
                              random_state=seed).fit(lake_data)
        history = np.array(model.analytic_log_likelihood_)
        assert history.size >= 2
        assert np.diff(history).min() >= -1e-9 * np.abs(history).max()


def closed_form(stats_phi, stats_dx, ridge, nu, sigma0, floor=1e-6):
    w = np.linalg.solve(stats_phi.T @ stats_phi + ridge * np.eye(stats_phi.shape[1]), stats_phi.T @ stats_dx)
    rss = (stats_dx - stats_phi @ w).T @ (stats_dx - stats_phi @ w)
    return w, (rss + nu * sigma0) / (stats_phi.shape[0] + nu) + floor * np.eye(stats_dx.shape[1])


@pytest.mark.parametrize("domain_name", ["lake", "beads"])
def test_one_component_is_one_pooled_model_per_tuple_of_types(domain_name, lake_data, beads_data):
    domain, data = (LAKE, lake_data.subset(np.arange(300))) if domain_name == "lake" else (BEADS, beads_data)
    model = MTFactors(domain, n_components=1, ridge=0.3, n_gibbs_samples=3, random_state=0).fit(data)
    np.testing.assert_array_equal(model.assignments_, 1)
    np.testing.assert_array_equal(model.coassignment_, 1.0)
    blocks = build_blocks(model.family_, data.states, data.actions, domain.dependency(data.states), data.next_states)
    alone = blocks[1]
    _, sigma0 = closed_form(alone.data.phi, alone.data.dx, 0.3, 0.0, 0.0)  # the pooled model: paper's estimator
    nu = domain.factor_dim + 2
    for length, block in blocks.items():
        types = (block.keys > 0).astype(int)  # agent 0, every object type 1
        index = types @ (2 ** np.arange(length - 1, -1, -1))
        for m in np.unique(index):
            rows = index == m
            w, s = closed_form(block.data.phi[rows], block.data.dx[rows], 0.3, nu, sigma0)
            assert model.fitted_[length][m]
            np.testing.assert_allclose(model.parameters_[length].weights[m], w, rtol=1e-6, atol=1e-8)
            np.testing.assert_allclose(model.parameters_[length].covariance[m], s, rtol=1e-6, atol=1e-12)
        assert model.fitted_[length].sum() == np.unique(index).size


def with_assignments(model, assignments, path, domain):
    """A copy of ``model`` whose stored type samples are ``assignments`` (through the file format)."""
    model.save(path)
    with np.load(path, allow_pickle=False) as handle:
        arrays = {name: handle[name] for name in handle.files}
    meta = json.loads(str(arrays.pop("__meta__")))
    arrays["assignments"] = np.asarray(assignments)
    atomic_savez(path, meta, arrays)
    return load_model(path, domain=domain)


def test_held_out_likelihood_is_the_log_mean_exp_over_type_samples(beads_data, beads_mt, tmp_path):
    test = collect_uniform(50, random_state=7, domain=BEADS)
    total = beads_mt.log_likelihood(test)
    assert total.shape == (50,)
    per_sample = np.stack([
        with_assignments(beads_mt, beads_mt.assignments_[[k]], tmp_path / f"k{k}.npz", BEADS).log_likelihood(test)
        for k in range(beads_mt.n_type_samples)
    ])
    np.testing.assert_allclose(total, logsumexp(per_sample, axis=0) - np.log(beads_mt.n_type_samples), rtol=1e-10)


def test_sample_next_uses_the_type_sample_and_matches_its_model(beads_mt, tmp_path):
    # A sample in which object 1 has type 1 and one in which it has type 2.
    flipped = beads_mt.assignments_[:1].copy()
    flipped = np.r_[flipped, 3 - flipped]
    model = with_assignments(beads_mt, flipped, tmp_path / "flip.npz", BEADS)
    state = np.zeros((BEADS.n_factors, 3))
    state[:, 0] = 2.0 + 4.5 * np.arange(BEADS.n_factors)  # everybody alone
    state[:, 1:] = np.random.default_rng(3).uniform(-1, 1, size=(BEADS.n_factors, 2))
    n = 20000
    rng = np.random.default_rng(4)
    f = 1
    phi = model.features_.transform(state[[f]][None], np.array([0]))[0]
    for k in range(2):
        draws = model.sample_next(np.broadcast_to(state, (n,) + state.shape), np.zeros(n, int), rng,
                                  type_sample=np.full(n, k))
        t = flipped[k, f - 1]  # object f is column f - 1 of assignments_
        assert model.fitted_[1][t]
        mean = state[f] + phi @ model.parameters_[1].weights[t]
        cov = model.parameters_[1].covariance[t]
        scale = np.sqrt(np.diag(cov))
        x = draws[:, f]
        assert np.all(np.abs(x.mean(0) - mean) < 5 * scale / np.sqrt(n))
        assert np.all(np.abs(np.cov(x.T) - cov) < 5 * np.outer(scale, scale) * np.sqrt(2 / n))
    # one type sample for a whole batch; a scalar broadcasts
    out = model.sample_next(np.broadcast_to(state, (2, 3) + state.shape), np.zeros((2, 3), int), 0, type_sample=1)
    assert out.shape == (2, 3) + state.shape
    with pytest.raises(ValueError, match=r"type_sample must be in \[0, 1\]"):
        model.sample_next(state, 0, 0, type_sample=2)
    with pytest.raises(TypeError, match="type_sample must be integers"):
        model.sample_next(state, 0, 0, type_sample=0.5)


def test_log_density_of_one_row_matches_scipy(beads_mt):
    # The transition with everybody alone: the sum over factors of their own type's Gaussian.
    state = np.zeros((BEADS.n_factors, 3))
    state[:, 0] = 2.0 + 4.5 * np.arange(BEADS.n_factors)
    nxt = BEADS.step(state[None], np.array([2]), 0)
    model = beads_mt
    data = Transitions(state[None], np.array([2]), nxt)
    expected_per_k = []
    for k in range(model.n_type_samples):
        types = np.r_[0, model.assignments_[k]]
        total = 0.0
        for f in range(BEADS.n_factors):
            phi = model.features_.transform(state[[f]][None], np.array([2]))[0]
            params = model.parameters_[1]
            total += multivariate_normal(phi @ params.weights[types[f]], params.covariance[types[f]]).logpdf(
                nxt[0, f] - state[f])
        expected_per_k.append(total)
    expected = logsumexp(expected_per_k) - np.log(model.n_type_samples)
    np.testing.assert_allclose(model.log_likelihood(data)[0], expected, rtol=1e-9)


def test_max_iter_reached_warns(beads_data):
    with pytest.warns(ConvergenceWarning, match="did not converge in max_iter=1"):
        model = MTFactors(BEADS, n_components=2, max_iter=1, n_gibbs_samples=2, random_state=0).fit(beads_data)
    assert model.converged_ is False and model.n_iter_ == 1


@pytest.mark.parametrize(
    "kwargs, error, message",
    [
        ({"n_components": 0}, ValueError, "n_components must be >= 1"),
        ({"n_components": 13}, ValueError, r"n_components must be <= the number of objects \(12\)"),
        ({"n_components": 2.5}, TypeError, "n_components must be an int"),
        ({"ridge": -1.0}, ValueError, "ridge must be >= 0"),
        ({"n_gibbs_samples": 0}, ValueError, "n_gibbs_samples must be >= 1"),
        ({"max_iter": 0}, ValueError, "max_iter must be >= 1"),
        ({"n_init": 0}, ValueError, "n_init must be >= 1"),
        ({"tol": -1e-3}, ValueError, "tol must be >= 0"),
        ({"covariance_floor": -1.0}, ValueError, "covariance_floor must be > 0"),
        ({"random_state": "zero"}, TypeError, "random_state must be None"),
        ({"random_state": -3}, ValueError, "random_state must be a non-negative int"),
    ],
)
def test_bad_hyperparameters(beads_data, kwargs, error, message):
    with pytest.raises(error, match=message):
        MTFactors(BEADS, **{"n_components": 2, **kwargs}).fit(beads_data)


def test_bad_data(beads_data, beads_mt, lake_data):
    with pytest.raises(TypeError, match="transitions must be a mtfactors.Transitions"):
        MTFactors(BEADS, n_components=2).fit((beads_data.states, beads_data.actions, beads_data.next_states))
    with pytest.raises(ValueError, match="the domain expects 13 of dimension 3"):
        MTFactors(BEADS, n_components=2).fit(lake_data)
    with pytest.raises(ValueError, match="not fitted yet"):
        MTFactors(BEADS).log_likelihood(beads_data)
    bad_actions = Transitions(beads_data.states[:3], np.array([0, 1, 3]), beads_data.next_states[:3])
    with pytest.raises(ValueError, match=r"actions must be in \[0, 2\]"):
        beads_mt.log_likelihood(bad_actions)
    with pytest.raises(ValueError, match=r"states must have shape \(\.\.\., 13, 3\)"):
        beads_mt.sample_next(np.zeros((13, 4)), 0, 0)
    agent_only = LakeCrossing(LakeParams(n_objects_per_type=(0,), inertia=(0.05, 0.1), rho=((1.0, 1.0), (1.0, 1.0))))
    with pytest.raises(ValueError, match="needs at least one object"):
        MTFactors(agent_only, n_components=1).fit(collect_uniform(10, random_state=0, domain=agent_only))


def test_initial_types_start_the_em_from_them_and_are_checked():
    from sklearn.metrics import adjusted_rand_score

    from mtfactors.models import most_frequent_assignment

    beads = BeadsOnAWire()
    data = collect_uniform(1500, random_state=0, domain=beads)
    truth = beads.object_types[1:]
    # with no analytic iterations the analytic phase returns its start: the given types
    with pytest.warns(ConvergenceWarning):  # one Gibbs iteration: not converged, as asked
        model = MTFactors(beads, n_components=2, analytic_max_iter=0, max_iter=1, n_gibbs_samples=1,
                          initial_types=truth, random_state=0).fit(data)
    assert model.analytic_n_iter_ == 0
    warm = MTFactors(beads, n_components=2, initial_types=truth, random_state=0).fit(data)
    assert adjusted_rand_score(truth, most_frequent_assignment(warm.assignments_)) == 1.0
    for bad, message in (([1, 2], "initial_types must be 12 ints in 1..2"), (truth + 1, "in 1..2"),
                         (truth.astype(float), "dtype float64")):
        with pytest.raises(ValueError, match=message):
            MTFactors(beads, n_components=2, initial_types=bad).fit(data)


def test_e_step_tables_hold_every_entry_a_type_vector_can_select(lake_data, monkeypatch):
    """The tables are scored per agent pattern on its models alone: the entries a type vector (the agent 0, the
    objects 1..C) selects equal a naive table of every fitted model on every group (prefix fallback for the
    others), and the Gibbs sweeps never read the others (NaN there changes no sample)."""
    from mtfactors.models._gibbs import gibbs_sweeps

    seen = []
    original = MTFactors._tables

    def spy(self, fit, parameters, fitted):
        tables = original(self, fit, parameters, fitted)
        seen.append((self, fit, parameters, fitted, tables))
        return tables

    monkeypatch.setattr(MTFactors, "_tables", spy)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        MTFactors(LAKE, n_components=3, ridge=0.1, n_gibbs_samples=3, max_iter=2, random_state=0).fit(lake_data)
    model, fit, parameters, fitted, tables = seen[-1]
    base = model._base

    def naive(block, length):
        table = np.empty((block.n_groups, base**length))
        mask = fitted[length]
        table[:, mask] = block.log_likelihood(parameters[length][np.flatnonzero(mask)], prefix_length=length)
        if not mask.all():
            fallback = (block.log_likelihood(parameters[1][-1:], prefix_length=1) if length == 1
                        else naive(block, length - 1)[:, np.flatnonzero(~mask) // base])
            table[:, ~mask] = fallback
        return table

    masked = {}
    for length, block in fit.blocks.items():
        digits = (np.arange(base**length)[:, None] // base ** np.arange(length - 1, -1, -1)) % base
        valid = np.all((digits[None, :, :] == 0) == (block.keys == 0)[:, None, :], axis=2)  # (G, M)
        assert valid.any(axis=1).all()
        np.testing.assert_allclose(tables[length][valid], naive(block, length)[valid], rtol=1e-12, atol=1e-9)
        masked[length] = np.where(valid, tables[length], np.nan)
    assert 1 in fit.blocks and len(fit.blocks) >= 2
    types = np.r_[0, np.random.default_rng(0).integers(1, 4, LAKE.n_factors - 1)]
    uniform = np.random.default_rng(1).random((4, LAKE.n_factors - 1))
    np.testing.assert_array_equal(gibbs_sweeps(types, 3, fit.layout, masked, uniform),
                                  gibbs_sweeps(types, 3, fit.layout, tables, uniform))


@pytest.mark.parametrize("shape", [(60, 7, 3), (5, 4, 1), (3, 0, 2), (4, 2, 0), (20, 5, 4)])
def test_tuple_lengths_count_the_entries_before_the_first_padding(shape):
    from mtfactors.models.rows import tuple_lengths

    dependency = np.random.default_rng(sum(shape)).integers(-1, 5, shape)
    expected = np.zeros(shape[:-1], dtype=np.int64)  # naive: walk each tuple until its first -1
    for index in np.ndindex(*shape[:-1]):
        while expected[index] < shape[-1] and dependency[index][expected[index]] >= 0:
            expected[index] += 1
    np.testing.assert_array_equal(tuple_lengths(dependency), expected)
