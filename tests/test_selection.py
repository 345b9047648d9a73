"""Model selection by holdout (Sec. 4.3): 2/3 train, 1/3 validation, refit on all."""

import warnings

import numpy as np
import pytest
from sklearn.exceptions import ConvergenceWarning
from synthetic_domain import BeadsOnAWire

from mtfactors import collect_uniform
from mtfactors.models import PAPER_GRID, MTFactors, STFactors, select_model

BEADS = BeadsOnAWire()


@pytest.fixture(scope="module")
def data():
    return collect_uniform(300, random_state=4, domain=BEADS)


def test_paper_grid():
    assert PAPER_GRID["mt"] == {"n_components": (2, 4, 6), "ridge": (1.0, 0.1, 0.01)}
    assert PAPER_GRID["st"] == {"ridge": (1.0, 0.1, 0.01)}


def test_st_selection_scores_every_value_on_the_holdout_and_refits_on_all(data):
    model = select_model(data, "st", random_state=3, domain=BEADS)
    assert isinstance(model, STFactors)
    assert [record["ridge"] for record in model.selection_] == [1.0, 0.1, 0.01]
    # the same split by hand: the score of each value is its held-out log-likelihood
    train, validation = data.split(2 / 3, np.random.default_rng(3))
    assert train.n_samples == 200 and validation.n_samples == 100
    for record in model.selection_:
        expected = STFactors(BEADS, ridge=record["ridge"]).fit(train).log_likelihood(validation).sum()
        assert record["validation_log_likelihood"] == pytest.approx(expected, rel=1e-10)
        assert record["seconds"] > 0
    best = max(model.selection_, key=lambda record: record["validation_log_likelihood"])
    assert model.selected_ == {"ridge": best["ridge"]} and model.ridge == best["ridge"]
    # refitted on all the data: every row of every transition is behind some model
    assert sum(int(rows.sum()) for rows in model.n_rows_.values()) == data.n_samples * BEADS.n_factors


def test_mt_selection_over_a_custom_grid(data):
    model = select_model(data, "mt", random_state=0, domain=BEADS, grid={"n_components": [1, 2]},
                         n_gibbs_samples=3)
    assert isinstance(model, MTFactors)
    assert [record["n_components"] for record in model.selection_] == [1, 2]
    # two clearly different types: two components explain the validation third better than one
    scores = {record["n_components"]: record["validation_log_likelihood"] for record in model.selection_}
    assert scores[2] > scores[1]
    assert model.selected_ == {"n_components": 2} and model.n_components == 2
    assert model.n_gibbs_samples == 3 and model.assignments_.shape == (3, 12)


def test_same_seed_same_selection(data):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        a = select_model(data, "mt", random_state=5, domain=BEADS, grid={"ridge": [0.1, 1.0]}, n_components=2)
        b = select_model(data, "mt", random_state=5, domain=BEADS, grid={"ridge": [0.1, 1.0]}, n_components=2)
    scores = [[r["validation_log_likelihood"] for r in model.selection_] for model in (a, b)]
    assert scores[0] == scores[1]
    np.testing.assert_array_equal(a.assignments_, b.assignments_)


def test_types_from_chooses_the_values_and_types_with_another_template(data):
    from mtfactors.models import most_frequent_assignment

    grid = {"n_components": [1, 2]}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        model = select_model(data, MTFactors(BEADS, ridge=0.5), random_state=2, grid=grid, n_gibbs_samples=3,
                             types_from=MTFactors(shrink_to_pooled=True, ridge=0.05))
        alone = select_model(data, MTFactors(BEADS, shrink_to_pooled=True, ridge=0.05), random_state=2, grid=grid,
                             n_gibbs_samples=3)
    # the holdout and the types are the other template's selection (same split and seeds) ...
    assert model.selection_ == [dict(r, seconds=m["seconds"])
                                for r, m in zip(alone.selection_, model.selection_, strict=True)]
    assert model.selected_ == alone.selected_ == {"n_components": 2}
    types = model.types_model_
    assert types.shrink_to_pooled and types.ridge == 0.05 and types.n_gibbs_samples == 3
    np.testing.assert_array_equal(types.assignments_, alone.assignments_)
    # ... and the model is the method's template with the chosen values, fitted from those types
    assert not model.shrink_to_pooled and model.ridge == 0.5 and model.n_components == 2
    np.testing.assert_array_equal(model.initial_types, most_frequent_assignment(types.assignments_))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        refit = MTFactors(BEADS, ridge=0.5, n_components=2, n_gibbs_samples=3, initial_types=model.initial_types,
                          random_state=model.random_state).fit(data)
    np.testing.assert_array_equal(model.assignments_, refit.assignments_)


def test_threads_give_the_same_selection(data):
    from mtfactors.models import rows

    def run(n_jobs):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            return select_model(data, "mt", random_state=5, domain=BEADS, grid={"n_components": [1, 2],
                                "ridge": [0.1, 1.0]}, n_gibbs_samples=2, n_jobs=n_jobs)

    computed = []
    original = rows.reuse

    def counting(transitions, domain, tag, compute):
        return original(transitions, domain, tag, lambda: (computed.append((id(transitions), tag)), compute())[1])

    serial = run(1)
    with pytest.MonkeyPatch.context() as patch:
        for module in ("mtfactors.models.base", "mtfactors.models.mt_factors"):
            patch.setattr(f"{module}.reuse", counting)
        threaded = run(3)
    drop = lambda records: [{k: v for k, v in r.items() if k != "seconds"} for r in records]  # noqa: E731
    assert drop(threaded.selection_) == drop(serial.selection_)
    np.testing.assert_array_equal(threaded.assignments_, serial.assignments_)
    assert threaded.selected_ == serial.selected_
    assert len(computed) == len(set(computed))  # the threads share the preprocessing: each piece made once
    with pytest.raises(ValueError, match="n_jobs must be >= 1"):
        select_model(data, "st", domain=BEADS, n_jobs=0)


@pytest.mark.parametrize(
    "kwargs, error, message",
    [
        ({"types_from": STFactors()}, TypeError, "types_from must be an MTFactors"),
        ({"method": "st", "types_from": MTFactors()}, ValueError, "types_from needs MT-factors as the method"),
        ({"types_from": MTFactors(initial_types=[1] * 12)}, ValueError, "types_from must not have initial_types"),
        ({"types_from": MTFactors(ridge=-1.0)}, ValueError, "ridge must be >= 0"),
    ],
)
def test_bad_types_from(data, kwargs, error, message):
    arguments = {"method": "mt", "random_state": 0, "domain": BEADS, "grid": {"n_components": [2]}, **kwargs}
    with pytest.raises(error, match=message):
        select_model(data, **arguments)


@pytest.mark.parametrize(
    "kwargs, error, message",
    [
        ({"method": "lstm"}, ValueError, "method must be one of"),
        ({"grid": {}}, ValueError, "grid must name at least one hyperparameter"),
        ({"grid": {"n_components": [2]}}, ValueError, "'n_components' is not a hyperparameter of STFactors"),
        ({"grid": {"ridge": []}}, ValueError, r"grid\['ridge'\] must be a non-empty sequence"),
        ({"grid": {"ridge": "0.1"}}, ValueError, r"grid\['ridge'\] must be a non-empty sequence"),
        ({"grid": {"ridge": [-1.0]}}, ValueError, "ridge must be >= 0"),
        ({"train_fraction": 1.5}, ValueError, r"fraction must be in \(0, 1\)"),
    ],
)
def test_bad_arguments(data, kwargs, error, message):
    arguments = {"method": "st", "random_state": 0, "domain": BEADS, **kwargs}
    with pytest.raises(error, match=message):
        select_model(data, **arguments)


def test_bad_data():
    with pytest.raises(TypeError, match="transitions must be a mtfactors.Transitions"):
        select_model(np.zeros((10, 13, 3)), "st")
    with pytest.raises(ValueError, match="cannot split 1 samples"):
        select_model(collect_uniform(1, random_state=0, domain=BEADS), "st", domain=BEADS)
    few = collect_uniform(6, random_state=0, domain=BEADS)
    with pytest.raises(ValueError, match=r"n_components must be <= the number of objects \(12\)"):
        select_model(few, "mt", domain=BEADS, grid={"n_components": [13]})


@pytest.fixture(scope="module")
def split_lake_data():
    from mtfactors import collect_uniform

    data = collect_uniform(1500, random_state=11)
    return data.split(2 / 3, np.random.default_rng(11))


@pytest.mark.parametrize("cls, kwargs", [(STFactors, {"ridge": 0.01}),
                                         (MTFactors, {"ridge": 0.1, "n_components": 4, "random_state": 0,
                                                      "n_init": 1, "max_iter": 5})])
def test_the_pooled_prior_rescues_the_rare_tuples(cls, kwargs, split_lake_data, tmp_path):
    # The paper's ridge pulls the weights of a tuple with few rows toward 0; the pooled-centred one toward the
    # average tuple of its length, which predicts held-out rows of rare tuples far better.
    from mtfactors.models import load_model

    train, validation = split_lake_data
    paper = cls(**kwargs).fit(train)
    pooled = cls(**kwargs, shrink_to_pooled=True).fit(train)
    assert pooled.log_likelihood(validation).sum() > paper.log_likelihood(validation).sum() + 1000
    path = tmp_path / "pooled.npz"
    pooled.save(path)
    loaded = load_model(path)
    assert loaded.shrink_to_pooled is True
    np.testing.assert_allclose(loaded.log_likelihood(validation), pooled.log_likelihood(validation))
    # refitting with the option off is the paper's fit again (no prior left from the previous fit)
    np.testing.assert_allclose(pooled.set_params(shrink_to_pooled=False).fit(train).log_likelihood(validation),
                               paper.log_likelihood(validation))
