"""The command line on another domain than the lake: ``--domain beads`` and ``--domain package.module:factory``."""

from __future__ import annotations

import json

import pytest

from mtfactors.cli import main


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_collect_fit_types_and_evaluate_on_the_beads(tmp_path, capsys):
    data, model = tmp_path / "b.npz", tmp_path / "mt.npz"
    code, out, _ = run(capsys, "collect", "--samples", 2000, "--domain", "beads", "--out", data)
    assert code == 0 and json.loads(out)["domain"] == "beads"
    # fit and types rebuild the beads from the files' recorded domain: no --domain needed
    code, out, _ = run(capsys, "fit", data, "--method", "mt", "--components", 2, "--out", model)
    assert code == 0 and json.loads(out)["components"] == 2
    code, out, _ = run(capsys, "types", model, "--data", data, "--out", tmp_path / "t.png")
    assert code == 0 and json.loads(out)["adjusted_rand_index"] == 1.0
    code, out, _ = run(capsys, "evaluate", "--policy", "mt", "--model", model, "--domain", "beads", "--episodes", 4,
                       "--max-steps", 30, "--fqi-samples", 3000, "--fqi-iterations", 5, "--fqi-trees", 2, "--json")
    assert code == 0 and json.loads(out)["domain"] == "beads"
    # the lake (the default of evaluate) is not the domain the model was fitted on
    code, _, err = run(capsys, "evaluate", "--policy", "mt", "--model", model, "--episodes", 1)
    assert code == 2 and "was fitted on domain 'beads', not on the 'lake' given" in err


def test_collect_fit_types_evaluate_and_learn_on_the_discrete_herding(tmp_path, capsys):
    data, model = tmp_path / "h.npz", tmp_path / "mt.npz"
    code, out, _ = run(capsys, "collect", "--samples", 400, "--domain", "herding", "--out", data)
    assert code == 0 and json.loads(out)["domain"] == "herding"
    code, out, _ = run(capsys, "fit", data, "--method", "mt", "--alpha", 1.0, "--out", model)
    summary = json.loads(out)
    assert code == 0 and summary["family"] == "categorical" and summary["alpha"] == 1.0 and "ridge" not in summary
    code, out, _ = run(capsys, "types", model, "--data", data, "--out", tmp_path / "t.png")
    assert code == 0 and json.loads(out)["adjusted_rand_index"] == 1.0
    code, out, _ = run(capsys, "fit", data, "--method", "st", "--select", "--out", tmp_path / "st.npz")
    assert code == 0 and {record["alpha"] for record in json.loads(out)["selection"]} == {0.5, 2.0, 8.0}
    code, _, err = run(capsys, "fit", data, "--method", "st", "--ridge", 0.1, "--out", tmp_path / "x.npz")
    assert code == 2 and "--ridge is for Gaussian factors; this domain's factors are categorical: use --alpha" in err
    code, out, _ = run(capsys, "evaluate", "--policy", "mt", "--model", model, "--domain", "herding", "--episodes", 4,
                       "--max-steps", 30, "--fqi-samples", 1000, "--fqi-iterations", 5, "--fqi-trees", 2, "--json")
    assert code == 0 and json.loads(out)["domain"] == "herding"
    code, out, _ = run(capsys, "learn", "--domain", "herding", "--rounds", 1, "--episodes-per-round", 2,
                       "--initial-episodes", 2, "--eval-episodes", 2, "--max-steps", 30, "--components", 4,
                       "--alpha", 2.0, "--fqi-samples", 500, "--fqi-iterations", 3, "--fqi-trees", 2, "--quiet",
                       "--out", tmp_path / "run")
    assert code == 0 and "2 rounds" in out
    report = (tmp_path / "run" / "report.md").read_text()
    assert "alpha 2" in report


def test_collect_fit_types_and_evaluate_on_a_population_of_poker_opponents(tmp_path, capsys):
    data, model = tmp_path / "k.npz", tmp_path / "mt.npz"
    code, out, _ = run(capsys, "collect", "--samples", 3000, "--domain", "kuhn", "--out", data)
    assert code == 0
    code, out, _ = run(capsys, "fit", data, "--method", "mt", "--out", model)
    assert code == 0 and json.loads(out)["family"] == "categorical"
    code, out, _ = run(capsys, "types", model, "--data", data, "--out", tmp_path / "t.png")
    assert code == 0 and json.loads(out)["adjusted_rand_index"] > 0.5
    values = {}
    for policy in ("mt", "true-model", "random"):
        extra = ("--model", model) if policy == "mt" else ()
        code, out, _ = run(capsys, "evaluate", "--policy", policy, *extra, "--domain", "kuhn", "--episodes", 3000,
                           "--json")
        assert code == 0
        values[policy] = json.loads(out)["value"]
    assert values["random"] < values["mt"] and values["random"] < values["true-model"]
    code, _, err = run(capsys, "evaluate", "--policy", "plain-fqi", "--domain", "kuhn")
    assert code == 2 and "a population of opponents to play" in err
    code, _, err = run(capsys, "reproduce", "--preset", "tiny", "--domain", "poker", "--out", tmp_path / "r")
    assert code == 2 and "python -m benchmarks.poker" in err


def test_a_domain_factory_by_its_import_path(tmp_path, capsys):
    data = tmp_path / "c.npz"
    code, out, _ = run(capsys, "collect", "--samples", 50, "--domain", "mtfactors.envs.beads:BeadsOnAWire",
                       "--out", data)
    assert code == 0
    code, out, _ = run(capsys, "fit", data, "--method", "st", "--domain", "mtfactors.envs.beads:BeadsOnAWire",
                       "--out", tmp_path / "st.npz")
    assert code == 0


@pytest.mark.parametrize(("spec", "message"), [
    ("pond", "--domain must be one of beads, herding, highway, kuhn, lake, poker or package.module:factory, "
             "got 'pond'"),
    ("no_such_module:make", "--domain no_such_module:make: cannot import 'make' from 'no_such_module'"),
    ("mtfactors.envs.beads:nothing", "cannot import 'nothing' from 'mtfactors.envs.beads'"),
    ("mtfactors.envs.beads:__doc__", "is not callable"),
    ("mtfactors.data:Transitions", ""),  # a callable that needs arguments or is no domain: refused, one line
])
def test_a_bad_domain_is_refused_in_one_line(tmp_path, capsys, spec, message):
    code, _, err = run(capsys, "collect", "--samples", 10, "--domain", spec, "--out", tmp_path / "x.npz")
    assert code == 2 and len(err.strip().splitlines()) == 1 and message in err


def test_reproduce_on_the_beads_runs_and_does_not_check_the_lake_s_claims(tmp_path, capsys):
    code, _, _ = run(capsys, "reproduce", "--preset", "tiny", "--domain", "beads", "--out", tmp_path / "r",
                     "--workers", 1, "--quiet")
    assert code == 0
    text = (tmp_path / "r" / "report.md").read_text()
    assert "this run is on the `beads` domain, so they are not checked here" in text
    config = json.loads((tmp_path / "r" / "config.json").read_text())["config"]
    assert config["domain"]["domain"] == "beads"
    code, _, err = run(capsys, "reproduce", "--preset", "tiny", "--domain", "mtfactors.envs.beads:BeadsOnAWire",
                       "--out", tmp_path / "r2")
    assert code == 2 and "reproduce runs a domain its jobs can rebuild by name" in err
