"""The categorical (multinomial) factor family against independent references, on the herding domain.

References: the exact posterior over all type vectors (enumeration) for the Gibbs E-step, hand-computed
Dirichlet posterior means for the M-step, explicit sums over rows for the E-step table, the model's own
probabilities for the sampler (chi-square), and the true types for recovery.
"""

import itertools
import warnings

import numpy as np
import pytest
from scipy.stats import chisquare
from sklearn.exceptions import ConvergenceWarning

from mtfactors import collect_uniform
from mtfactors.envs import Herding
from mtfactors.models import (
    CategoricalFamily,
    MTFactors,
    STFactors,
    load_model,
    most_frequent_assignment,
    select_model,
    type_recovery,
)
from mtfactors.models.family import entry_kinds, family_name
from mtfactors.models.rows import build_blocks

HERD = Herding()
TINY = Herding(n_objects_per_type=(2, 2), n_cells=10)


def fit_quietly(model, data):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return model.fit(data)


@pytest.fixture(scope="module")
def herd_data():
    return collect_uniform(400, random_state=3, domain=HERD)


@pytest.fixture(scope="module")
def herd_test():
    return collect_uniform(1000, random_state=4, domain=HERD)


def test_the_family_follows_from_the_entry_kinds():
    assert STFactors(HERD).family == "categorical" and MTFactors().family == "gaussian"
    assert entry_kinds(HERD) == ("known", ("categorical", 3))
    assert family_name(("real", "known")) == "gaussian"
    with pytest.raises(ValueError, match="no number to learn"):
        family_name(("known", "known"))

    class Bad(Herding):
        entry_kinds = ("known", ("categorical", 1))

    with pytest.raises(ValueError, match=r"entry_kinds\[1\] must be 'real', 'known' or \('categorical', V\)"):
        STFactors(Bad()).check_params()


def test_the_m_step_is_the_dirichlet_posterior_mean(herd_data):
    alpha = 1.5
    st = STFactors(HERD, alpha=alpha).fit(herd_data)
    uniform = STFactors(HERD, alpha=alpha, prior="uniform").fit(herd_data)
    dependency = HERD.dependency(herd_data.states)
    length = (dependency >= 0).sum(-1)
    # every row of length 2, counted by hand: context (action, own heading, neighbour's heading), next heading
    n, f = np.nonzero(length == 2)
    g = dependency[n, f, 1]
    own, other = herd_data.states[n, f, 1].astype(int), herd_data.states[n, g, 1].astype(int)
    context = (herd_data.actions[n] * 3 + own) * 3 + other
    value = herd_data.next_states[n, f, 1].astype(int)
    pooled = np.zeros((27, 3))
    np.add.at(pooled, (context, value), 1.0)
    centre = (pooled + alpha / 3) / (pooled.sum(1, keepdims=True) + alpha)
    keys = st.keys_[2]
    for index in (0, keys.shape[0] // 2, keys.shape[0] - 1):
        rows = (f == keys[index, 0]) & (g == keys[index, 1])
        counts = np.zeros((27, 3))
        np.add.at(counts, (context[rows], value[rows]), 1.0)
        total = counts.sum(1, keepdims=True)
        np.testing.assert_allclose(st.parameters_[2].theta[index], (counts + alpha * centre) / (total + alpha))
        np.testing.assert_allclose(uniform.parameters_[2].theta[index], (counts + alpha / 3) / (total + alpha))
        assert st.n_rows_[2][index] == rows.sum()


def test_the_table_is_the_sum_over_each_groups_rows(herd_data):
    st = STFactors(HERD).fit(herd_data)
    family = st.family_
    dependency = HERD.dependency(herd_data.states)
    block = build_blocks(family, herd_data.states, herd_data.actions, dependency, herd_data.next_states)[2]
    group = np.arange(block.n_rows) % 7
    stats = family.statistics(block.data, group, 7)
    params = st.parameters_[2][np.arange(5)]
    table = family.table(stats, params)
    rows = family.row_table(block.data, params)
    np.testing.assert_allclose(table, np.stack([rows[group == k].sum(0) for k in range(7)]), rtol=1e-12)
    for m in range(5):
        np.testing.assert_allclose(family.row_log_density(block.data, params, np.full(block.n_rows, m)), rows[:, m])
    # the prefix: contexts projected, the statistics summed over the dropped digit
    prefix = family.prefix_statistics(stats, 2, 1)
    projected = family.prefix_data(block.data, 2, 1)
    alone = st.parameters_[1][np.arange(3)]
    np.testing.assert_allclose(family.table(prefix, alone),
                               np.stack([family.row_table(projected, alone)[group == k].sum(0) for k in range(7)]))


def test_the_gibbs_e_step_samples_the_exact_posterior(monkeypatch):
    data = collect_uniform(60, random_state=5, domain=TINY)
    captured = {}
    gibbs_phase = MTFactors._gibbs_phase

    def capture(self, fit, types, rng):
        captured["fit"] = fit
        gibbs_phase(self, fit, types, rng)

    monkeypatch.setattr(MTFactors, "_gibbs_phase", capture)
    model = fit_quietly(MTFactors(TINY, n_components=2, n_gibbs_samples=3, max_iter=3, random_state=0), data)
    fit = captured["fit"]
    tables = model._tables(fit, model.parameters_, model.fitted_)
    vectors = [np.array((0,) + types) for types in itertools.product((1, 2), repeat=4)]
    log_p = np.array([model._complete_log_likelihood(fit, tables, v) for v in vectors])
    exact = np.exp(log_p - log_p.max())
    exact /= exact.sum()
    model.n_gibbs_samples = 6000
    samples, _ = model._gibbs_e_step(fit, tables, vectors[0], np.random.default_rng(1))
    codes = (samples[:, 1:] - 1) @ (2 ** np.arange(3, -1, -1))
    frequency = np.bincount(codes, minlength=16) / codes.size
    assert 0.5 * np.abs(frequency - exact).sum() < 0.03


def test_the_sampler_draws_the_models_probabilities(herd_data):
    mt = fit_quietly(MTFactors(HERD, random_state=0), herd_data)
    state = HERD.sample_uniform(np.random.default_rng(2))
    action = 2
    noise = np.random.default_rng(3).standard_normal((20000,) + state.shape)
    states = np.broadcast_to(state, noise.shape)
    drawn = mt.transition_with_noise(states, np.full(20000, action), noise)
    dependency = HERD.dependency(state[None])
    lengths, model = mt._resolve(dependency, np.zeros(1, dtype=np.int64))
    family = mt.family_
    for factor in (1, 5, 9):
        length = int(lengths[0, factor])
        keys = dependency[0, factor, :length][None]
        context = family.contexts.encode(state[keys], np.array([action]))
        probabilities = mt.parameters_[length].theta[model[0, factor], context[0]]
        counts = np.bincount(drawn[:, factor, 1].astype(int), minlength=3)
        assert chisquare(counts, probabilities * counts.sum()).pvalue > 1e-3
        # the known position follows the drawn heading by the domain's rule
        expected = np.clip(state[factor, 0] + drawn[:, factor, 1] - 1, 0, HERD.n_cells - 1)
        np.testing.assert_array_equal(drawn[:, factor, 0], expected)
    # a noise of exactly 0 gives the mode; a batch steps as its elements one by one
    mode = mt.transition_with_noise(state, action, np.zeros(state.shape))
    for factor in (1, 5, 9):
        length = int(lengths[0, factor])
        context = family.contexts.encode(state[dependency[0, factor, :length][None]], np.array([action]))
        assert mode[factor, 1] == np.argmax(mt.parameters_[length].theta[model[0, factor], context[0]])
    one = np.stack([mt.transition_with_noise(states[i], action, noise[i]) for i in range(4)])
    np.testing.assert_array_equal(one, drawn[:4])


def test_types_are_recovered_with_400_rows_per_object(herd_data, herd_test):
    # N = 400 transitions: every one of the 20 sheep has 400 rows
    mt = fit_quietly(MTFactors(HERD, random_state=1), herd_data)
    assert type_recovery(most_frequent_assignment(mt.assignments_), HERD.object_types) == 1.0
    st = STFactors(HERD).fit(herd_data)
    assert mt.log_likelihood(herd_test).sum() > st.log_likelihood(herd_test).sum()


def test_mt_beats_both_sts_with_30_rows_per_object(herd_test):
    # N = 30 transitions: 30 rows per sheep
    data = collect_uniform(30, random_state=6, domain=HERD)
    mt = fit_quietly(MTFactors(HERD, random_state=0), data).log_likelihood(herd_test).sum()
    pooled = STFactors(HERD).fit(data).log_likelihood(herd_test).sum()
    uniform = STFactors(HERD, prior="uniform").fit(data).log_likelihood(herd_test).sum()
    assert mt > pooled + 1000 and mt > uniform + 1000


def test_the_paper_start_needs_rows_alone_or_with_the_agent():
    # Sheep are seldom alone or next to the dog only: from the rows I(f) of App. C alone, 30 rows per sheep do
    # not find the types; every row of the object in the start does (3 data sets, N = 30 each).
    recovered = {"paper": [], "auto": []}
    for seed in range(3):
        data = collect_uniform(30, random_state=seed, domain=HERD)
        for rows in recovered:
            model = fit_quietly(MTFactors(HERD, analytic_rows=rows, random_state=seed), data)
            assert model.start_rows_ == ("paper" if rows == "paper" else "all")
            recovered[rows].append(type_recovery(most_frequent_assignment(model.assignments_), HERD.object_types))
    assert np.mean(recovered["paper"]) < 0.4 and np.mean(recovered["auto"]) > 0.9


def test_the_holdout_picks_the_true_number_of_types():
    data = collect_uniform(100, random_state=0, domain=HERD)
    model = select_model(data, "mt", random_state=0, domain=HERD)
    assert model.selected_["n_components"] == 4
    assert {record["alpha"] for record in model.selection_} == {0.5, 2.0, 8.0}


def test_rows_without_a_learned_model(herd_data):
    class Deaf(Herding):
        """The dog's row has no learned model: its heading is set by the rules (here: kept)."""

        def dependency(self, states):
            out = super().dependency(states).copy()
            out[..., 0, :] = -1
            return out

        def complete(self, states, actions, next_states, noise=None):
            return super().complete(states, actions, next_states, noise)

    deaf = Deaf()
    data = collect_uniform(200, random_state=1, domain=deaf)
    for model in (STFactors(deaf), MTFactors(deaf, n_components=2, random_state=0)):
        fit_quietly(model, data)
        rows = model.row_log_likelihood(data)
        np.testing.assert_array_equal(rows[:, 0], 0.0)
        assert np.all(rows[:, 1:] < 0)
        state = deaf.sample_uniform(np.random.default_rng(0), (3,))
        following = model.sample_next(state, [2, 2, 2], 0)
        np.testing.assert_array_equal(following[:, 0, 1], state[:, 0, 1])  # no model: the heading stays
        np.testing.assert_array_equal(model.uncertainty(state, [2, 2, 2])[:, 0], 0.0)


def test_uncertainty_counts_rows_per_context(herd_data):
    st = STFactors(HERD).fit(herd_data)
    state = HERD.sample_uniform(np.random.default_rng(4), (6,))
    actions = np.arange(6) % 3
    count = st.uncertainty(state, actions)
    variance = st.uncertainty(state, actions, kind="variance")
    dependency = HERD.dependency(state)
    for n, f in ((0, 3), (2, 7), (5, 11)):
        length = int((dependency[n, f] >= 0).sum())
        keys = dependency[n, f, :length]
        index = st._model_index(keys[None], np.zeros(1, dtype=np.int64), length)[0]
        context = st.family_.contexts.encode(state[n][keys][None], actions[[n]])[0]
        total = st.parameters_[length].total[index, context] if index >= 0 else 0.0
        np.testing.assert_allclose(count[n, f], 1.0 / np.sqrt(total + 1.0))
        theta = st.parameters_[length].theta[index, context]
        np.testing.assert_allclose(variance[n, f], (1.0 - (theta**2).sum()) / (total + st.alpha + 1.0))
    assert np.all((count > 0) & (count <= 1)) and np.all(variance > 0)


def test_model_files_round_trip_and_refuse_bad_counts(herd_data, herd_test, tmp_path):
    mt = fit_quietly(MTFactors(HERD, n_components=3, random_state=0), herd_data)
    st = STFactors(HERD, alpha=0.5, prior="uniform").fit(herd_data)
    for model in (mt, st):
        path = tmp_path / f"{model._kind}.npz"
        model.save(path)
        loaded = load_model(path)
        assert loaded.family_.name == "categorical" and loaded.get_params()["alpha"] == model.alpha
        np.testing.assert_array_equal(loaded.log_likelihood(herd_test), model.log_likelihood(herd_test))
        state = HERD.sample_uniform(np.random.default_rng(0), (4,))
        np.testing.assert_array_equal(loaded.uncertainty(state, [0, 1, 2, 0], kind="variance"),
                                      model.uncertainty(state, [0, 1, 2, 0], kind="variance"))
    path = tmp_path / "mt.npz"
    with np.load(path, allow_pickle=False) as handle:
        arrays = dict(handle)

    def broken(name, change):
        out = dict(arrays)
        out[name] = change(out[name].copy())
        target = tmp_path / f"bad-{name}.npz"
        np.savez(target, **out)
        return target

    def negative(a):
        a[0, 0, 0] = -1.0
        return a

    def unnormalised(a):
        a[0, 0, 0] += 0.5
        return a

    for name, change, message in [("counts_2", negative, "counts_2 must be finite and >= 0"),
                                  ("counts_1", lambda a: a[:, :4], r"counts_1 must have shape"),
                                  ("centre_2", unnormalised, "centre_2 must sum to 1"),
                                  ("counts_2", lambda a: a * np.nan, "counts_2 must be finite")]:
        with pytest.raises(ValueError, match=message):
            load_model(broken(name, change))
    # a file of another family, and a context map that does not match the domain, are refused
    other = Herding(n_cells=12)
    with pytest.raises(ValueError, match="fitted on another domain"):
        load_model(path, domain=other)


def test_categorical_values_are_checked(herd_data):
    bad = collect_uniform(20, random_state=0, domain=HERD)
    bad.next_states[3, 2, 1] = 1.5
    with pytest.raises(ValueError, match=r"next_states\[3, 2, 1\] must be a category in 0..2"):
        STFactors(HERD).fit(bad)
    with pytest.raises(ValueError, match="alpha must be a finite number > 0"):
        MTFactors(HERD, alpha=0.0).check_params()
    with pytest.raises(ValueError, match="prior must be one of"):
        STFactors(HERD, prior="flat").check_params()
    with pytest.raises(ValueError, match="extra_features=True applies to factors of real numbers only"):
        STFactors(HERD, extra_features=True).check_params()


def test_the_context_map_is_the_mixed_radix_of_the_categorical_numbers():
    family = CategoricalFamily(HERD.entry_kinds, 3, alpha=2.0, prior="pooled")
    x_h = np.array([[[5, 2], [7, 0]], [[0, 1], [3, 2]]], dtype=float)
    np.testing.assert_array_equal(family.contexts.encode(x_h, np.array([1, 2])), [(1 * 3 + 2) * 3 + 0,
                                                                                    (2 * 3 + 1) * 3 + 2])
    np.testing.assert_array_equal(family.contexts.project(2, 1), np.arange(27) // 3)
    assert [family.contexts.n_contexts(length) for length in (1, 2)] == [9, 27]


def test_states_out_of_range_are_refused_at_the_boundary(herd_data):
    mt = fit_quietly(MTFactors(HERD, n_components=2, random_state=0), herd_data)
    state = HERD.sample_uniform(np.random.default_rng(0), (2,))
    state[1, 4, 1] = 3.0
    for call in (lambda: mt.sample_next(state, [0, 1], 0), lambda: mt.uncertainty(state, [0, 1]),
                 lambda: mt.transition_with_noise(state, [0, 1], np.zeros(state.shape)),
                 lambda: mt.predict_mean(state, [0, 1])):
        with pytest.raises(ValueError, match=r"states\[1, 4, 1\] must be a category in 0..2"):
            call()
    with pytest.raises(ValueError, match=r"agent_states\[0, 0, 1\] must be a category"):
        mt.sample_agent_alone(np.array([[3.0, 0.5]]), [1], 0)


def test_the_type_posterior_of_a_newcomer(herd_data):
    # The population's model, then newcomers: the same slots filled by objects of other types (another shuffle
    # of the types); 60 of their transitions each identify their type among the fitted ones.
    mt = fit_quietly(MTFactors(HERD, random_state=1), herd_data)
    found = most_frequent_assignment(mt.assignments_)
    label = {true: int(np.bincount(found[HERD.object_types[1:] == true]).argmax()) for true in range(1, 5)}
    other = Herding(shuffle_seed=7)
    arrivals = collect_uniform(60, random_state=9, domain=other)
    arrivals = type(arrivals)(arrivals.states, arrivals.actions, arrivals.next_states, domain=HERD.to_config())
    changed = np.flatnonzero(other.object_types != HERD.object_types)
    for factor in changed[:4].tolist():
        posterior = mt.type_posterior(arrivals, factor)
        assert posterior.shape == (4,) and abs(posterior.sum() - 1) < 1e-12
        assert posterior.argmax() + 1 == label[int(other.object_types[factor])] and posterior.max() > 0.9
    # a prior enters as a factor; a bad factor or prior is refused
    flat = mt.type_posterior(arrivals, int(changed[0]), prior=[1, 1, 1, 1])
    np.testing.assert_allclose(flat, mt.type_posterior(arrivals, int(changed[0])))
    with pytest.raises(ValueError, match="factor must be"):
        mt.type_posterior(arrivals, 0)
    with pytest.raises(ValueError, match="prior must be 4 non-negative"):
        mt.type_posterior(arrivals, 1, prior=[1, -1, 0, 0])


def test_predict_proba_is_the_models_table(herd_data):
    mt = fit_quietly(MTFactors(HERD, n_components=4, random_state=1), herd_data)
    state = HERD.sample_uniform(np.random.default_rng(3), (5,))
    actions = np.array([0, 1, 2, 1, 0])
    proba = mt.predict_proba(state, actions, type_sample=0)
    assert proba.shape == (5, HERD.n_factors, 1, 3)
    np.testing.assert_allclose(proba.sum(-1), 1.0)
    # the sampler draws from it: the mode at zero noise
    mode = mt.transition_with_noise(state, actions, np.zeros(state.shape), type_sample=0)
    np.testing.assert_array_equal(mode[..., 1], proba[..., 0, :].argmax(-1))
    mean = mt.predict_proba(state, actions)
    np.testing.assert_allclose(mean.sum(-1), 1.0)
    with pytest.raises(ValueError, match="predict_proba needs categorical numbers"):
        STFactors().fit(collect_uniform(50, random_state=0)).predict_proba(
            np.zeros((41, 5)), 0)


def test_with_assignments_predicts_as_if_the_types_were_others(herd_data):
    mt = fit_quietly(MTFactors(HERD, n_components=4, random_state=1), herd_data)
    state = HERD.sample_uniform(np.random.default_rng(8), (4,))
    actions = np.array([0, 1, 2, 1])
    same = mt.with_assignments(mt.assignments_)
    np.testing.assert_array_equal(same.predict_proba(state, actions), mt.predict_proba(state, actions))
    swapped = np.array(mt.assignments_[:1])
    swapped[0, 0] = 1 + swapped[0, 0] % 4  # the first object takes another type
    other = mt.with_assignments(swapped)
    assert other.n_type_samples == 1 and mt.n_type_samples == mt.n_gibbs_samples
    assert not np.allclose(other.predict_proba(state, actions, type_sample=0)[:, 1],
                           mt.predict_proba(state, actions, type_sample=0)[:, 1])
    np.testing.assert_array_equal(mt.assignments_, fit_quietly(MTFactors(HERD, n_components=4, random_state=1),
                                                               herd_data).assignments_)  # the original unchanged
    with pytest.raises(ValueError, match="assignments must be"):
        mt.with_assignments(np.zeros((1, HERD.n_factors - 1), dtype=int))
