"""ST-factors: one ridge-MAP Gaussian per factor and dependency tuple (eq. 1, App. B with K = 1)."""

import numpy as np
import pytest
from scipy.stats import multivariate_normal
from synthetic_domain import BeadsOnAWire

from mtfactors import Transitions, collect_uniform
from mtfactors.envs.lake import LakeCrossing
from mtfactors.features import FeatureMap
from mtfactors.models import STFactors

LAKE = LakeCrossing()


@pytest.fixture(scope="module")
def lake_data():
    return collect_uniform(400, random_state=3)


@pytest.fixture(scope="module")
def lake_rows(lake_data):
    return rows_of(LAKE, lake_data)


@pytest.fixture(scope="module")
def st(lake_data):
    return STFactors(ridge=0.1).fit(lake_data)


def rows_of(domain, data):
    """Every (sample, factor) row: its tuple, features at full length and dx."""
    features = FeatureMap.for_domain(domain)
    dependency = domain.dependency(data.states)
    out = []
    for n in range(data.n_samples):
        for f in range(domain.n_factors):
            h = tuple(int(v) for v in dependency[n, f] if v >= 0)
            phi = features.transform(data.states[n, list(h)][None], data.actions[n : n + 1])[0]
            out.append((h, phi, data.next_states[n, f] - data.states[n, f]))
    return out


def closed_form(phi, dx, ridge, nu=0.0, sigma0=None, floor=1e-6):
    w = np.linalg.solve(phi.T @ phi + ridge * np.eye(phi.shape[1]), phi.T @ dx)
    rss = (dx - phi @ w).T @ (dx - phi @ w)
    if nu:
        rss = rss + nu * sigma0
    return w, rss / (phi.shape[0] + nu) + floor * np.eye(dx.shape[1])


def test_one_model_per_factor_and_tuple_equals_the_closed_form(lake_data, lake_rows, st):
    rows = lake_rows
    # the pooled model: every row of a factor alone, the paper's estimator
    alone = [(phi, dx) for h, phi, dx in rows if len(h) == 1]
    w0, s0 = closed_form(np.array([p for p, _ in alone]), np.array([x for _, x in alone]), 0.1)
    pooled = st.parameters_[1][np.array([st.parameters_[1].n_models - 1])]
    np.testing.assert_allclose(pooled.weights[0], w0, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(pooled.covariance[0], s0, rtol=1e-7)
    # the tuples: exactly those seen, with as many rows as seen
    seen = {}
    for h, phi, dx in rows:
        seen.setdefault(h, []).append((phi, dx))
    for length in (1, 2, 3):
        keys = [tuple(k) for k in st.keys_[length]]
        assert sorted(keys) == sorted(h for h in seen if len(h) == length)
        assert [len(seen[k]) for k in keys] == list(st.n_rows_[length])
    assert sum(int(v.sum()) for v in st.n_rows_.values()) == lake_data.n_samples * LAKE.n_factors
    # every tuple's model, with the covariance prior nu = D + 2 and Sigma_0 = pooled covariance
    rng = np.random.default_rng(0)
    for length in (1, 2, 3):
        for index in rng.choice(len(st.keys_[length]), size=min(4, len(st.keys_[length])), replace=False):
            h = tuple(st.keys_[length][index])
            phi = np.array([p for p, _ in seen[h]])
            dx = np.array([x for _, x in seen[h]])
            w, s = closed_form(phi, dx, 0.1, nu=7.0, sigma0=s0)
            np.testing.assert_allclose(st.parameters_[length].weights[index], w, rtol=1e-6, atol=1e-8)
            np.testing.assert_allclose(st.parameters_[length].covariance[index], s, rtol=1e-6, atol=1e-12)


def test_covariance_prior_zero_is_the_papers_estimator(lake_data, lake_rows):
    model = STFactors(ridge=0.1, covariance_prior=0.0).fit(lake_data)
    rows = lake_rows
    for length, index in ((1, 3), (2, 0)):
        h = tuple(model.keys_[length][index])
        phi = np.array([p for k, p, _ in rows if k == h])
        dx = np.array([x for k, _, x in rows if k == h])
        w, s = closed_form(phi, dx, 0.1)  # Sigma = RSS / L (+ floor)
        np.testing.assert_allclose(model.parameters_[length].weights[index], w, rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(model.parameters_[length].covariance[index], s, rtol=1e-6, atol=1e-12)


def per_factor_logpdf(params, index, phi, dx):
    return multivariate_normal(phi @ params.weights[index], params.covariance[index]).logpdf(dx)


def test_log_likelihood_is_the_sum_over_factors_of_their_models(lake_data, st):
    test = collect_uniform(5, random_state=99)
    rows = rows_of(LAKE, test)
    expected = np.zeros(5)
    for i, (h, phi, dx) in enumerate(rows):
        n = i // LAKE.n_factors
        # the model of the tuple, or of its longest seen prefix, or the pooled one
        for length in range(len(h), 0, -1):
            keys = [tuple(k) for k in st.keys_[length]]
            if h[:length] in keys:
                index = keys.index(h[:length])
                columns = st.features_.prefix_columns(len(h), length)
                expected[n] += per_factor_logpdf(st.parameters_[length], index, phi[columns], dx)
                break
        else:
            expected[n] += per_factor_logpdf(st.parameters_[1], st.parameters_[1].n_models - 1,
                                             phi[st.features_.prefix_columns(len(h), 1)], dx)
    np.testing.assert_allclose(st.log_likelihood(test), expected, rtol=1e-9)
    assert st.score(test) == pytest.approx(expected.mean())


def test_unseen_tuple_falls_back_to_its_prefix():
    # Beads: the tuple (f, g) is seen only if f and g were ever within the radius.
    domain = BeadsOnAWire()
    data = collect_uniform(300, random_state=0, domain=domain)
    f, g = 3, 7
    data = data.subset(domain.dependency(data.states)[:, f, 1] != g)  # (f, g) never seen
    model = STFactors(domain, ridge=0.1).fit(data)
    assert (f, g) not in {tuple(k) for k in model.keys_[2]}
    assert (f,) in {tuple(k) for k in model.keys_[1]}
    # a state where only f and g touch: positions spread 5 apart, g next to f
    state = np.zeros((domain.n_factors, 3))
    state[:, 0] = 2.0 + 4.5 * np.arange(domain.n_factors)
    state[g, 0] = state[f, 0] + 1.0
    state[:, 1:] = np.random.default_rng(1).uniform(-1, 1, size=(domain.n_factors, 2))
    dependency = domain.dependency(state)
    assert tuple(dependency[f]) == (f, g)
    # two next states that differ only in factor f: the log-likelihoods differ by f's density
    # under the model of (f,) alone, scored on the features of (f,)
    action = np.array([1])
    next_a = domain.step(state[None], action, 0)[0]
    next_b = next_a.copy()
    next_b[f] += np.array([0.05, -0.1, 0.08])
    pair = Transitions(np.stack([state, state]), np.r_[action, action], np.stack([next_a, next_b]))
    ll = model.log_likelihood(pair)
    index = [tuple(k) for k in model.keys_[1]].index((f,))
    phi = model.features_.transform(state[[f]][None], action)[0]
    expected = (per_factor_logpdf(model.parameters_[1], index, phi, next_b[f] - state[f])
                - per_factor_logpdf(model.parameters_[1], index, phi, next_a[f] - state[f]))
    np.testing.assert_allclose(ll[1] - ll[0], expected, rtol=1e-8)
    # sample_next predicts f as if the unknown interaction were absent: its mean is the (f,) model's
    draws = model.sample_next(np.broadcast_to(state, (4000,) + state.shape), np.ones(4000, int), 2)
    mean = state[f] + phi @ model.parameters_[1].weights[index]
    se = np.sqrt(np.diag(model.parameters_[1].covariance[index]) / 4000)
    assert np.all(np.abs(draws[:, f].mean(0) - mean) < 5 * se)


def test_factor_never_seen_alone_falls_back_to_the_pooled_model():
    domain = BeadsOnAWire()
    rng = np.random.default_rng(5)
    states = domain.sample_uniform(rng, (300,))
    states[:, 5, 0] = states[:, 6, 0] + 0.01  # factor 5 always has a neighbour
    actions = domain.sample_actions(rng, (300,))
    data = Transitions(states, actions, domain.step(states, actions, rng))
    model = STFactors(domain, ridge=0.1).fit(data)
    assert (5,) not in {tuple(k) for k in model.keys_[1]}
    state = np.zeros((domain.n_factors, 3))
    state[:, 0] = 2.0 + 4.5 * np.arange(domain.n_factors)  # everybody alone
    action = np.array([0])
    next_a = domain.step(state[None], action, 0)[0]
    next_b = next_a.copy()
    next_b[5, 1] += 0.1
    ll = model.log_likelihood(Transitions(np.stack([state, state]), np.r_[action, action], np.stack([next_a, next_b])))
    pooled = model.parameters_[1].n_models - 1
    phi = model.features_.transform(state[[5]][None], action)[0]
    expected = (per_factor_logpdf(model.parameters_[1], pooled, phi, next_b[5] - state[5])
                - per_factor_logpdf(model.parameters_[1], pooled, phi, next_a[5] - state[5]))
    np.testing.assert_allclose(ll[1] - ll[0], expected, rtol=1e-8)


def test_sample_next_moments_match_the_fitted_model(st):
    rng = np.random.default_rng(7)
    state = LAKE.sample_uniform(rng, ())
    action = 2
    dependency = LAKE.dependency(state)
    f = 4
    h = tuple(int(v) for v in dependency[f] if v >= 0)
    keys = [tuple(k) for k in st.keys_[len(h)]]
    length = len(h) if h in keys else 1  # (f,) is always seen with 400 uniform transitions
    if length == 1:
        h = h[:1]
    index = [tuple(k) for k in st.keys_[length]].index(h)
    params = st.parameters_[length]
    phi = st.features_.transform(state[list(h)][None], np.array([action]))[0]
    n = 20000
    draws = st.sample_next(np.broadcast_to(state, (4, n // 4) + state.shape), np.full((4, n // 4), action), rng)
    assert draws.shape == (4, n // 4) + state.shape
    x = draws[..., f, :].reshape(n, -1)
    mean = state[f] + phi @ params.weights[index]
    scale = np.sqrt(np.diag(params.covariance[index]))
    assert np.all(np.abs(x.mean(0) - mean) < 5 * scale / np.sqrt(n))
    assert np.all(np.abs(np.cov(x.T) - params.covariance[index]) < 5 * np.outer(scale, scale) * np.sqrt(2 / n))


def test_sample_next_and_agent_alone_shapes_and_seeds(st):
    states = LAKE.sample_uniform(0, (2, 3))
    actions = np.zeros((2, 3), dtype=int)
    a = st.sample_next(states, actions, 11)
    b = st.sample_next(states, actions, np.random.default_rng(11))
    np.testing.assert_array_equal(a, b)
    assert a.shape == states.shape
    single = st.sample_next(states[0, 0], 1, 0)
    assert single.shape == states[0, 0].shape
    agent = st.sample_agent_alone(states[..., 0, :], actions, 0)
    assert agent.shape == (2, 3, 5)


def test_fit_is_deterministic_and_returns_self(lake_data, st):
    other = STFactors(ridge=0.1)
    assert other.fit(lake_data) is other
    for length in st.parameters_:
        np.testing.assert_array_equal(other.parameters_[length].weights, st.parameters_[length].weights)
    assert st.get_params()["ridge"] == 0.1 and "STFactors(ridge=0.1" in repr(st)


@pytest.mark.parametrize(
    "kwargs, error, message",
    [
        ({"ridge": -0.1}, ValueError, "ridge must be >= 0"),
        ({"ridge": "big"}, TypeError, "ridge must be a real number"),
        ({"ridge": float("nan")}, ValueError, "ridge must be finite"),
        ({"covariance_floor": 0.0}, ValueError, "covariance_floor must be > 0"),
        ({"covariance_prior": -1.0}, ValueError, "covariance_prior must be >= 0"),
    ],
)
def test_bad_hyperparameters(lake_data, kwargs, error, message):
    with pytest.raises(error, match=message):
        STFactors(**kwargs).fit(lake_data)


def test_bad_data_and_use_before_fit(lake_data, st):
    with pytest.raises(TypeError, match="transitions must be a mtfactors.Transitions"):
        STFactors().fit(lake_data.states)
    with pytest.raises(TypeError, match="transitions must be a mtfactors.Transitions"):
        STFactors().fit({"states": lake_data.states})
    beads = collect_uniform(20, random_state=0, domain=BeadsOnAWire())
    with pytest.raises(ValueError, match="the domain expects 41 of dimension 5"):
        STFactors().fit(beads)
    with pytest.raises(ValueError, match="not fitted yet"):
        STFactors().log_likelihood(lake_data)
    with pytest.raises(ValueError, match="not fitted yet"):
        STFactors().sample_next(lake_data.states[0], 0, 0)
    with pytest.raises(ValueError, match=r"states must have shape \(\.\.\., 41, 5\)"):
        st.sample_next(np.zeros((3, 40, 5)), np.zeros(3, int), 0)
    bad = lake_data.states[:2].copy()
    bad[0, 3, 1] = np.nan
    with pytest.raises(ValueError, match="states must be finite"):
        st.sample_next(bad, np.zeros(2, int), 0)
    with pytest.raises(ValueError, match=r"actions must be in \[0, 4\]"):
        st.sample_next(lake_data.states[:2], np.array([0, 7]), 0)
    with pytest.raises(ValueError, match=r"actions must have shape \(2,\)"):
        st.sample_next(lake_data.states[:2], np.zeros(3, int), 0)
    with pytest.raises(TypeError, match="rng must be None"):
        st.sample_next(lake_data.states[:2], np.zeros(2, int), "seed")
    with pytest.raises(ValueError, match="the domain expects"):
        st.log_likelihood(beads)
    with pytest.raises(TypeError, match="domain must provide .*'dependency'.*FactoredDomain"):
        STFactors(domain=object()).fit(lake_data)


def test_empty_or_nan_data_is_refused_by_transitions():
    states = np.zeros((0, 41, 5))
    with pytest.raises(ValueError, match="at least one transition"):
        Transitions(states, np.zeros(0, int), states)
    states = LAKE.sample_uniform(0, (3,))
    nxt = states.copy()
    nxt[1, 2, 2] = np.nan
    with pytest.raises(ValueError, match="next_states must be finite"):
        Transitions(states, np.zeros(3, int), nxt)


@pytest.mark.parametrize("shrink", [False, True])
def test_tuples_kept_as_rows_fit_as_their_statistics(monkeypatch, shrink):
    """A lake of 121 factors, where most pairs and triples of objects occur once: the tuples of fewer rows than
    features, fitted in the dual form from their rows, give the models (and the variance form of the
    uncertainty) of the plain statistics."""
    from mtfactors.envs.lake import LakeParams
    from mtfactors.models.gaussian_family import GaussianFamily

    lake = LakeCrossing(LakeParams.with_density((30,) * 4))
    data = collect_uniform(150, random_state=0, domain=lake)
    query = collect_uniform(20, random_state=1, domain=lake)
    dual = STFactors(lake, shrink_to_pooled=shrink).fit(data)
    assert type(dual.gram_[2]).__name__ == "SetGrams" and int((dual.n_rows_[2] == 1).sum()) > 100
    monkeypatch.setattr(GaussianFamily, "set_statistics", GaussianFamily.block_statistics)
    plain = STFactors(lake, shrink_to_pooled=shrink).fit(data)
    assert isinstance(plain.gram_[2], np.ndarray)
    for length, params in plain.parameters_.items():
        np.testing.assert_array_equal(dual.keys_[length], plain.keys_[length])
        np.testing.assert_array_equal(dual.n_rows_[length], plain.n_rows_[length])
        np.testing.assert_allclose(dual.parameters_[length].weights, params.weights, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(dual.parameters_[length].covariance, params.covariance, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(dual.uncertainty(query.states, query.actions, kind="variance"),
                               plain.uncertainty(query.states, query.actions, kind="variance"), rtol=1e-7)
