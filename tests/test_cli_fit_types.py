"""``mtfactors fit`` and ``mtfactors types``."""

import json

import numpy as np
import pytest
from sklearn.metrics import adjusted_rand_score
from synthetic_domain import BeadsOnAWire

from mtfactors import LakeParams, Transitions, collect_uniform
from mtfactors.cli import main
from mtfactors.envs.lake import LakeCrossing
from mtfactors.models import MTFactors, STFactors, load_model, most_frequent_assignment

# A small lake (8 objects of 3 types) keeps the command-line fits fast; the command rebuilds it
# from the data file's config.
SMALL_LAKE = LakeCrossing(LakeParams(n_objects_per_type=(3, 3, 2), inertia=(0.05, 0.01, 0.3, 0.6),
                                     rho=tuple((1.0,) * 4 for _ in range(4))))


@pytest.fixture(scope="module")
def data_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("cli") / "data.npz"
    collect_uniform(240, random_state=0, domain=SMALL_LAKE).save(path)
    return path


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_fit_mt_with_given_hyperparameters(data_path, tmp_path, capsys):
    out_path = tmp_path / "mt.npz"
    code, out, err = run(capsys, "fit", data_path, "--method", "mt", "--components", 2, "--ridge", 0.5,
                         "--gibbs-samples", 3, "--seed", 4, "--out", out_path)
    assert code == 0, err
    summary = json.loads(out)
    assert summary["method"] == "mt" and summary["components"] == 2 and summary["ridge"] == 0.5
    assert summary["held_out_transitions"] == 80 and summary["n_samples"] == 240
    assert np.isfinite(summary["held_out_log_likelihood"])
    assert summary["held_out_log_likelihood_per_transition"] == pytest.approx(summary["held_out_log_likelihood"] / 80)
    assert summary["iterations"] >= 1 and summary["seconds"] > 0
    model = load_model(out_path)
    assert isinstance(model, MTFactors) and model.n_components == 2 and model.assignments_.shape == (3, 8)
    # the saved model is refitted on all the data; the held-out score is of a 2/3 fit on the other third
    # (select_model over the grid of the one point given)
    data = Transitions.load(data_path)
    rng = np.random.default_rng(4)
    train, validation = data.split(2 / 3, rng)
    seeds = rng.integers(2**31, size=2)
    held_out = MTFactors(SMALL_LAKE, n_components=2, ridge=0.5, n_gibbs_samples=3,
                         random_state=int(seeds[0])).fit(train)
    assert summary["held_out_log_likelihood"] == pytest.approx(held_out.log_likelihood(validation).sum(), rel=1e-9)
    # same seed, same model
    again = tmp_path / "again.npz"
    assert run(capsys, "fit", data_path, "--method", "mt", "--components", 2, "--ridge", 0.5, "--gibbs-samples", 3,
               "--seed", 4, "--out", again)[0] == 0
    np.testing.assert_array_equal(load_model(again).assignments_, model.assignments_)


def test_fit_st_with_selection(data_path, tmp_path, capsys):
    out_path = tmp_path / "st.npz"
    code, out, err = run(capsys, "fit", data_path, "--method", "st", "--select", "--out", out_path)
    assert code == 0, err
    summary = json.loads(out)
    assert summary["components"] is None
    assert [r["ridge"] for r in summary["selection"]] == [1.0, 0.1, 0.01]
    best = max(summary["selection"], key=lambda r: r["validation_log_likelihood"])
    assert summary["ridge"] == best["ridge"]
    assert summary["held_out_log_likelihood"] == best["validation_log_likelihood"]
    assert summary["held_out_transitions"] == 80
    assert isinstance(load_model(out_path), STFactors)


def test_fit_with_extra_features(data_path, tmp_path, capsys):
    out_path = tmp_path / "st-extra.npz"
    code, out, err = run(capsys, "fit", data_path, "--method", "st", "--extra-features", "--out", out_path)
    assert code == 0, err
    assert json.loads(out)["extra_features"] is True
    model = load_model(out_path)
    assert model.extra_features is True and model.parameters_[1].weights.shape[1] == 36 + 6


def test_fit_mt_with_selection(data_path, tmp_path, capsys):
    code, out, err = run(capsys, "fit", data_path, "--method", "mt", "--select", "--gibbs-samples", 2,
                         "--max-iter", 3, "--out", tmp_path / "sel.npz")
    assert code == 0, err
    summary = json.loads(out)
    assert len(summary["selection"]) == 9
    assert summary["components"] in (2, 4, 6) and summary["ridge"] in (1.0, 0.1, 0.01)


def test_types_draws_the_figure_and_scores_the_types(data_path, tmp_path, capsys):
    model_path = tmp_path / "mt.npz"
    assert run(capsys, "fit", data_path, "--method", "mt", "--components", 4, "--gibbs-samples", 3,
               "--out", model_path)[0] == 0
    figure = tmp_path / "types.png"
    code, out, err = run(capsys, "types", model_path, "--out", figure, "--data", data_path)
    assert code == 0, err
    summary = json.loads(out)
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    model = load_model(model_path)
    assignment = most_frequent_assignment(model.assignments_)
    assert summary["most_frequent_assignment"] == assignment.tolist()
    truth = SMALL_LAKE.object_types[1:]
    assert summary["adjusted_rand_index"] == pytest.approx(adjusted_rand_score(truth, assignment))
    # without data: the figure, no index
    code, out, _ = run(capsys, "types", model_path, "--out", tmp_path / "plain.png")
    assert code == 0 and "adjusted_rand_index" not in json.loads(out)


def test_most_frequent_assignment():
    samples = np.array([[1, 2, 2], [1, 1, 2], [1, 2, 2], [2, 2, 1]])
    np.testing.assert_array_equal(most_frequent_assignment(samples), [1, 2, 2])
    np.testing.assert_array_equal(most_frequent_assignment(samples[[3, 1]]), [2, 2, 1])  # tie: the first
    with pytest.raises(ValueError, match="assignments must have shape"):
        most_frequent_assignment(np.zeros((0, 3)))


@pytest.fixture(scope="module")
def files(data_path, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("files")
    lake_data = Transitions.load(data_path)
    STFactors(SMALL_LAKE).fit(lake_data).save(tmp / "st.npz")
    MTFactors(SMALL_LAKE, n_components=2, n_gibbs_samples=2, max_iter=2, random_state=0).fit(
        lake_data.subset(np.arange(60))).save(tmp / "mt.npz")
    collect_uniform(20, random_state=0, domain=BeadsOnAWire()).save(tmp / "beads.npz")
    Transitions(lake_data.states, lake_data.actions, lake_data.next_states).save(tmp / "notypes.npz")
    return {"data": data_path, "beads": tmp / "beads.npz", "st": tmp / "st.npz", "mt": tmp / "mt.npz",
            "notypes": tmp / "notypes.npz"}


@pytest.mark.parametrize(
    "argv, message",
    [
        (["fit", "{data}", "--method", "mt", "--select", "--components", "2", "--out", "{tmp}/m.npz"],
         "--select chooses"),
        (["fit", "{data}", "--method", "st", "--components", "2", "--out", "{tmp}/m.npz"],
         "--components is for --method mt"),
        (["fit", "{data}", "--method", "st", "--ridge", "-1", "--out", "{tmp}/m.npz"], "ridge must be >= 0"),
        (["fit", "{data}", "--method", "mt", "--components", "0", "--out", "{tmp}/m.npz"], "--components must be >= 1"),
        (["fit", "{data}", "--method", "mt", "--components", "9", "--out", "{tmp}/m.npz"],
         "--components must be <= the number of objects"),
        (["fit", "{data}", "--method", "mt", "--gibbs-samples", "0", "--out", "{tmp}/m.npz"],
         "--gibbs-samples must be"),
        (["fit", "{data}", "--method", "st", "--out", "{tmp}/m.pkl"], "--out must end with .npz"),
        (["fit", "{tmp}/missing.npz", "--method", "st", "--out", "{tmp}/m.npz"], "no such file"),
        (["fit", "{data}", "--method", "st", "--seed", "-1", "--out", "{tmp}/m.npz"], "--seed must be a non-negative"),
        (["fit", "{beads}", "--method", "st", "--domain", "lake", "--out", "{tmp}/m.npz"],
         "come from another domain than --domain gives"),
        (["fit", "{data}", "--method", "st", "--domain", "nope", "--out", "{tmp}/m.npz"],
         "--domain must be one of beads, herding, highway, kuhn, lake, poker or package.module:factory"),
        (["fit", "{data}", "--method", "st", "--domain", "no_such_module:f", "--out", "{tmp}/m.npz"],
         "cannot import 'f' from 'no_such_module'"),
        (["fit", "{data}", "--method", "lstm", "--out", "{tmp}/m.npz"], "invalid choice"),
        (["types", "{st}", "--out", "{tmp}/t.png"], "an ST-factors model has no object types"),
        (["types", "{data}", "--out", "{tmp}/t.png"], "expected a mtfactors.model file"),
        (["types", "{mt}", "--out", "{tmp}/t.pdf"], "--out must end with .png"),
        (["types", "{mt}", "--out", "{tmp}/t.png", "--data", "{notypes}"], "carry no object_types"),
        (["types", "{mt}", "--out", "{tmp}/no/such/dir/t.png"], "cannot write"),
    ],
)
def test_errors_are_one_line_and_exit_2(argv, message, files, tmp_path, capsys):
    argv = [a.format(tmp=tmp_path, **files) for a in argv]
    try:
        code = main(argv)
    except SystemExit as exit_:  # argparse errors
        code = exit_.code
    _, err = capsys.readouterr()
    assert code == 2
    assert message in err and len(err.strip().splitlines()) == 1
