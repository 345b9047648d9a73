"""The report of a run (tables, t-tests, claims, figures) and the run's
configuration and store, on hand-made job results with known answers."""

import csv
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from scipy.stats import ttest_rel

from mtfactors.experiments import make_jobs, report, resolve_config
from mtfactors.experiments.grid import job_name, job_seed
from mtfactors.experiments.store import RunDirectory


def _row(method, size, trial, value, success, **extra):
    row = {"method": method, "size": size, "trial": trial, "value": value, "value_std": 0.5,
           "success": success, "mean_length": 50.0, "n_components": None, "ridge": None,
           "seconds": 1.0, "shared_seconds": 2.0}
    row.update(extra)
    return row


def _results(mt_values, st_values, plain_values, sizes=(1000, 2000)):
    results = []
    for size in sizes:
        for trial, (a, b, c) in enumerate(zip(mt_values, st_values, plain_values, strict=True)):
            rows = [_row("mt", size, trial, a + size / 1000, 0.5, n_components=4, ridge=0.1),
                    _row("st", size, trial, b, 0.2, ridge=0.1),
                    _row("plain-fqi", size, trial, c, 0.1)]
            results.append(({"kind": "trial", "size": size, "trial": trial, "methods": ["mt", "st", "plain-fqi"]},
                            {"rows": rows, "arrays": {}, "seconds": 3.0, "cpu_seconds": 2.5}))
    for trial in range(len(mt_values)):
        results.append(({"kind": "random", "size": 0, "trial": trial},
                        {"rows": [_row("random", 0, trial, -0.3 + 0.01 * trial, 0.0)], "arrays": {}, "seconds": 1.0}))
    return results


def test_paired_t_test_matches_scipy_and_edge_cases():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=10), rng.normal(size=10)
    assert report.paired_t_test(a, b) == pytest.approx(ttest_rel(a, b).pvalue)
    assert math.isnan(report.paired_t_test([1.0], [0.0]))
    assert report.paired_t_test([1.0, 2.0], [1.0, 2.0]) == 1.0
    assert report.paired_t_test([2.0, 3.0], [1.0, 2.0]) == 0.0  # constant, non-zero difference


def test_summary_means_stds_and_p_values():
    mt, st, plain = [1.0, 1.2, 0.9, 1.1], [0.2, 0.5, 0.1, 0.3], [0.0, -0.1, 0.1, 0.05]
    runs = report.collect_runs(_results(mt, st, plain))
    assert [r["method"] for r in runs[:8]] == ["mt"] * 8  # fixed order: method, size, trial
    assert [(r["size"], r["trial"]) for r in runs[:4]] == [(1000, t) for t in range(4)]
    summary = report.summarize(runs)
    row = report._entry(summary, "mt", 2000)
    values = np.array(mt) + 2
    assert row["value_mean"] == pytest.approx(values.mean())
    assert row["value_std"] == pytest.approx(values.std(ddof=1))
    assert row["p_mt_vs_st"] == pytest.approx(ttest_rel(values, st).pvalue)
    assert row["p_mt_vs_plain"] == pytest.approx(ttest_rel(values, plain).pvalue)
    st_row = report._entry(summary, "st", 1000)
    assert st_row["p_mt_vs_st"] is None and st_row["success_mean"] == pytest.approx(0.2)
    random_row = report._entry(summary, "random")
    assert random_row["trials"] == 4 and random_row["value_mean"] == pytest.approx(-0.3 + 0.015)


def _blocks_matrix(object_types, merged=((3, 4),)):
    same = object_types[:, None] == object_types[None, :]
    for a, b in merged:
        pair = np.isin(object_types, (a, b))
        same |= pair[:, None] & pair[None, :]
    return same.astype(float)


def test_type_blocks_and_claims_of_figure_5():
    types = np.repeat([1, 2, 3, 4], 10)
    matrix = _blocks_matrix(types)
    found, blocks = report.type_blocks(matrix, types)
    assert list(found) == [1, 2, 3, 4]
    assert np.allclose(np.diag(blocks), 1.0) and blocks[2, 3] == 1.0 and blocks[0, 3] == 0.0
    config = resolve_config("tiny", sizes=[1000, 2000], trials=4)
    runs = report.collect_runs(_results([1.0, 1.2, 0.9, 1.1], [0.2, 0.5, 0.1, 0.3], [0.0, -0.1, 0.1, 0.05]))
    lines = "\n".join(report.claims(config, report.summarize(runs), matrix, types))
    assert "better than ST-factors at 2000 samples" in lines and "at 1000 samples" not in lines
    assert "| Random: value -0.3, success 0% | value -0.28, success 0% (4 trials) | yes" in lines
    assert "lowest within-type frequency 1.00 | yes" in lines
    assert "Types 3 and 4 almost always merged | frequency 1.00 | yes" in lines
    assert "Types 1 and 4 never merged | frequency 0.00 | yes" in lines
    assert "| Which types merged: {1}, {2}, {3, 4} | {1}, {2}, {3, 4} (frequency >= 0.5) | yes |" in lines
    assert report.merged_types(np.arange(1, 5), np.eye(4) + np.eye(4, k=1) * 0.6) == [[1, 2, 3, 4]]
    # MT no better than ST: the claim is reported as not holding.
    runs = report.collect_runs(_results([0.0, 0.1, 0.2, 0.3], [2.5, 2.6, 2.7, 2.8], [0.0, 0.1, 0.2, 0.4]))
    lines = report.claims(config, report.summarize(runs), _blocks_matrix(types, merged=((1, 4),)), types)
    st_claim = [line for line in lines if "better than ST-factors at 2000" in line][0]
    verdict = st_claim.split("|")[-2].strip()
    assert verdict.startswith("no (") and "(the paper: 10)" in verdict and "see the note above the table" in verdict
    # with the paper's settings a claim that does not hold is a plain "no", without a reason of size
    paper_lines = report.claims(resolve_config("paper"), report.summarize(runs),
                                 _blocks_matrix(types, merged=((1, 4),)), types)
    assert [line for line in paper_lines if "better than ST-factors at 2000" in line][0].endswith("| no |")
    assert [line for line in paper_lines if "Types 1 and 4" in line][0].endswith("| no |")
    merged = [line for line in paper_lines if "Which types merged" in line][0]
    assert merged.endswith("{1, 4}, {2}, {3} (frequency >= 0.5) | no |")
    assert [line for line in lines if "Types 1 and 4" in line][0].endswith("(the paper: 100): see the note above "
                                                                            "the table) |")


def test_write_report_files_and_csv_round_trip(tmp_path):
    config = resolve_config("tiny", sizes=[1000, 2000], trials=3)
    results = _results([1.0, 1.2, 0.9], [0.2, 0.5, 0.1], [0.0, -0.1, 0.1])
    types = np.concatenate([[0], np.repeat([1, 2, 3, 4], 10)])
    for run in range(2):
        results.append(({"kind": "types", "size": 8000, "trial": run},
                        {"rows": [{"method": "types", "size": 8000, "trial": run, "n_components": 3, "ridge": 0.1,
                                   "seconds": 1.0}],
                         "arrays": {"coassignment": _blocks_matrix(types[None].repeat(1, 0)[0])}, "seconds": 1.0}))
    written = report.write_report(tmp_path, config, results)
    assert set(written) == set(report.FILES) - {"config.json"}
    with open(tmp_path / "runs.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 2 * 3 * 3 + 3 and rows[0]["method"] == "mt"
    assert float(rows[0]["value"]) == 2.0 and rows[-1]["method"] == "random" and rows[-1]["n_components"] == ""
    matrix = np.loadtxt(tmp_path / "fig5_coassignment.csv", delimiter=",", skiprows=1)
    assert matrix.shape == (40, 40) and np.array_equal(matrix, _blocks_matrix(types[1:]))
    text = (tmp_path / "report.md").read_text()
    assert "Components chosen: C=3: 2 runs" in text and "| MT-factors | 2000 | 3 |" in text
    assert "Compute: the 11 jobs took 23 s of wall time and 15 s of CPU time" in text
    for figure in ("fig3_value.png", "fig4_success.png", "fig5_coassignment.png"):
        assert (tmp_path / figure).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ------------------------------------------------------------ configuration
def test_resolve_config_overrides_and_errors(tmp_path):
    config = resolve_config("tiny", sizes=[500, 100], trials=3, episodes=7, seed=5)
    assert config["grid"]["sizes"] == [100, 500] and config["grid"]["trials"] == 3
    assert config["evaluation"]["episodes"] == 7 and config["seed"] == 5 and config["domain"]["domain"] == "lake"
    assert json.loads(json.dumps(config)) == config
    with pytest.raises(ValueError, match="grid.trials must be >= 1, got 0"):
        resolve_config("tiny", trials=0)
    with pytest.raises(ValueError, match="preset must be one of"):
        resolve_config("huge")
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n[grid]\nsize = [10]\n')
    with pytest.raises(ValueError, match=r"preset \[grid\]: unknown keys \['size'\]; expected some of"):
        resolve_config(bad)
    bad.write_text("[grid\n")
    with pytest.raises(ValueError, match="not valid TOML"):
        resolve_config(bad)
    raw = json.loads(json.dumps(config))
    raw["grid"]["methods"] = ["mt", "dqn"]
    with pytest.raises(ValueError, match=r"unknown \['dqn'\]"):
        resolve_config({k: v for k, v in raw.items() if k != "domain"})
    raw["grid"]["methods"] = ["mt"]
    raw["fitted_q"]["backend"] = "torch"
    with pytest.raises(ValueError, match=r"fitted_q.backend must be one of \('numba', 'sklearn'\), got 'torch'"):
        resolve_config({k: v for k, v in raw.items() if k != "domain"})


def test_a_preset_names_only_what_differs_from_the_defaults(tmp_path):
    from mtfactors.experiments.config import SECTIONS, default_preset, load_preset

    mine = tmp_path / "mine.toml"
    mine.write_text('[grid]\ntrials = 3\n\n[fitted_q]\nn_samples = 5000\n')
    config = resolve_config(mine)
    paper = resolve_config("paper")
    expected = json.loads(json.dumps(paper))
    expected["name"], expected["grid"]["trials"], expected["fitted_q"]["n_samples"] = "custom", 3, 5000
    assert config == expected
    assert resolve_config({}) == {**paper, "name": "custom"}  # the paper preset names every default
    assert {section: sorted(table) for section, table in default_preset().items() if section != "seed"} == {
        section: sorted(keys) for section, keys in SECTIONS.items()}
    # a preset written before a key existed resolves: the key takes its default
    old = load_preset("tiny")
    del old["fitted_q"]["backend"]
    assert resolve_config(old) == resolve_config("tiny")
    # the run records the resolved configuration, every key
    RunDirectory(tmp_path / "run", config).close()
    assert json.loads((tmp_path / "run" / "config.json").read_text())["config"] == config
    # each value is checked by its class, the message naming section.key
    for preset, error, message in (
            ({"fitted_q": {"n_samples": 1}}, ValueError, r"fitted_q.n_samples must be >= 2, got 1"),
            ({"fitted_q": {"min_samples_leaf": [5, 0]}}, ValueError, r"fitted_q.min_samples_leaf must be >= 1"),
            ({"mt_factors": {"n_init": 0}}, ValueError, r"mt_factors.n_init must be >= 1, got 0"),
            ({"lookahead": {"n_rollouts": 0}}, ValueError, r"lookahead.n_rollouts must be >= 1, got 0"),
            ({"selection": {"n_components": [50]}}, ValueError, r"selection.n_components must be <= the number of "
                                                                r"objects \(40\), got 50"),
            ({"selection": {"ridge": [-1.0]}}, ValueError, r"selection.ridge must be >= 0"),
            ({"grid": {"methods": ["dqn"]}}, ValueError, r"grid.methods: unknown \['dqn'\]"),
            ({"fitted_q": []}, ValueError, r"preset: \[fitted_q\] must be a table")):
        with pytest.raises(error, match=message):
            resolve_config(preset)


def test_beyond_options_are_recorded_only_when_on():
    from mtfactors._rundir import config_digest
    from mtfactors.experiments.config import BEYOND, beyond_options, load_preset

    raw = load_preset("tiny")
    plain = resolve_config(raw)
    assert "beyond" not in plain and beyond_options(plain) == {
        "extra_features": False, "shrink_to_pooled": False, "common_random_numbers": False, "noise_scale": 1.0,
        "select_types_without_extra_features": False}
    assert tuple(beyond_options(plain)) == BEYOND
    # a table of defaults is the paper: same configuration, same digest (the committed grid stays valid)
    same = resolve_config({**raw, "beyond": {"extra_features": False, "noise_scale": 1}})
    assert same == plain and config_digest(same) == config_digest(plain)
    on = resolve_config({**raw, "beyond": {"common_random_numbers": True}})
    assert on["beyond"] == {"extra_features": False, "shrink_to_pooled": False, "common_random_numbers": True,
                            "noise_scale": 1.0, "select_types_without_extra_features": False}
    assert config_digest(on) != config_digest(plain)
    with pytest.raises(ValueError, match=r"preset \[beyond\]: unknown keys \['rollouts'\]"):
        resolve_config({**raw, "beyond": {"rollouts": 8}})
    with pytest.raises(TypeError, match="beyond.extra_features must be True or False"):
        resolve_config({**raw, "beyond": {"extra_features": 1}})
    with pytest.raises(ValueError, match="beyond.noise_scale must be >= 0"):
        resolve_config({**raw, "beyond": {"noise_scale": -1.0}})
    with pytest.raises(TypeError, match="beyond.select_types_without_extra_features must be True or False"):
        resolve_config({**raw, "beyond": {"extra_features": True, "select_types_without_extra_features": "yes"}})
    with pytest.raises(ValueError, match="select_types_without_extra_features = true needs extra_features = true"):
        resolve_config({**raw, "beyond": {"select_types_without_extra_features": True}})
    with pytest.raises(ValueError, match=r"\[beyond\] must be a table"):
        resolve_config({**raw, "beyond": [1]})
    # the paper preset documents the table with every option off; the beyond preset is the paper's with options on
    assert "beyond" in load_preset("paper") and "beyond" not in resolve_config("paper")
    paper, beyond = resolve_config("paper"), resolve_config("beyond")
    assert {k: v for k, v in beyond.items() if k not in ("name", "beyond")} == {k: v for k, v in paper.items()
                                                                             if k != "name"}
    assert beyond["beyond"]["extra_features"] and beyond["beyond"]["common_random_numbers"]


def test_jobs_pass_the_beyond_options_to_the_models_and_the_lookahead(monkeypatch):
    from mtfactors.envs.lake import LakeCrossing
    from mtfactors.experiments import jobs
    from mtfactors.planning import LookaheadPolicy

    config = resolve_config({**load_tiny(), "beyond": {"extra_features": True, "common_random_numbers": True,
                                                      "noise_scale": 0.5, "shrink_to_pooled": True}})
    seen = {}
    original = LookaheadPolicy.__init__

    def spy(self, model, *args, **kwargs):
        seen.setdefault("models", []).append("simulator" if isinstance(model, LakeCrossing) else
                                             (model._kind, model.extra_features, model.shrink_to_pooled))
        seen.setdefault("lookahead", []).append((kwargs["common_random_numbers"], kwargs["noise_scale"]))
        original(self, model, *args, **kwargs)

    monkeypatch.setattr(LookaheadPolicy, "__init__", spy)
    job = [j for j in make_jobs(config) if j["kind"] == "trial" and "true-model" in j["methods"]][0]
    jobs.run_job(job, config, 1)
    assert set(seen["lookahead"]) == {(True, 0.5)}
    # both models with the extra features; only MT-factors with the pooled prior
    assert sorted(map(str, seen["models"])) == ["('mt', True, True)", "('st', True, False)", "simulator"]


def test_jobs_select_the_types_without_the_extra_features_when_asked():
    from mtfactors.experiments import jobs
    from mtfactors.experiments.config import types_template
    from mtfactors.models import MTFactors, most_frequent_assignment

    raw = load_tiny()
    config = resolve_config({**raw, "beyond": {"extra_features": True, "shrink_to_pooled": True,
                                               "select_types_without_extra_features": True}})
    template = types_template(config, "mt")
    assert isinstance(template, MTFactors) and not template.extra_features and template.shrink_to_pooled
    assert types_template(config, "st") is None
    assert types_template(resolve_config({**raw, "beyond": {"extra_features": True}}), "mt") is None
    domain = jobs.trial_domain(config)
    data = jobs.trial_data(config, domain, "data", 300, 0)
    model = jobs.select(config, data, domain, "mt", 300, 0)
    types = model.types_model_
    assert model.extra_features and model.shrink_to_pooled and not types.extra_features and types.shrink_to_pooled
    assert model.n_components == types.n_components and model.ridge == types.ridge
    np.testing.assert_array_equal(model.initial_types, most_frequent_assignment(types.assignments_))
    # the types model is what the plain selection without the extra features gives on the same stream
    plain = jobs.select(resolve_config({**raw, "beyond": {"shrink_to_pooled": True}}), data, domain, "mt", 300, 0)
    assert [r["validation_log_likelihood"] for r in model.selection_] == [
        r["validation_log_likelihood"] for r in plain.selection_]
    np.testing.assert_array_equal(types.assignments_, plain.assignments_)


def load_tiny():
    from mtfactors.experiments.config import load_preset

    return load_preset("tiny")


def test_every_preset_is_valid_and_paper_is_the_papers_grid():
    paper = resolve_config("paper")
    assert paper["grid"]["sizes"] == [1000, 2000, 4000, 8000, 12000] and paper["grid"]["trials"] == 10
    assert paper["evaluation"] == {"episodes": 100, "max_steps": 200}
    assert {k: paper["fitted_q"][k] for k in ("n_samples", "n_iterations", "n_estimators", "backend")} == {
        "n_samples": 500000, "n_iterations": 40, "n_estimators": 15, "backend": "numba"}
    assert paper["types"] == {"size": 8000, "runs": 100} and paper["grid"]["true_model_size"] == 12000
    jobs = make_jobs(paper)
    assert sum(job["kind"] == "trial" for job in jobs) == 50 and sum(job["kind"] == "types" for job in jobs) == 100
    assert [job for job in jobs if job["kind"] == "trial" and "true-model" in job["methods"]][0]["size"] == 12000
    assert len({job_name(job) for job in jobs}) == len(jobs)
    quick = resolve_config("quick")
    assert set(quick["grid"]["methods"]) == set(paper["grid"]["methods"])


def test_run_directory_refuses_another_configuration(tmp_path):
    config = resolve_config("tiny")
    RunDirectory(tmp_path / "run", config)
    stored = json.loads((tmp_path / "run" / "config.json").read_text())
    assert stored["config"] == config and stored["seed"] == 0 and stored["versions"]["numpy"]
    RunDirectory(tmp_path / "run", config)  # the same configuration: resumes
    with pytest.raises(ValueError, match=r"another configuration \(evaluation.episodes: 3 there, 9 now\)"):
        RunDirectory(tmp_path / "run", resolve_config("tiny", episodes=9))
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="not empty and not a reproduce run"):
        RunDirectory(tmp_path / "other", config)


def test_job_store_round_trip_and_foreign_file(tmp_path):
    config = resolve_config("tiny")
    directory = RunDirectory(tmp_path, config)
    job = {"kind": "types", "size": 400, "trial": 1}
    assert directory.load(job) is None
    result = {"rows": [{"method": "types", "size": 400, "trial": 1, "n_components": 2, "ridge": 0.1, "seconds": 0.5}],
              "arrays": {"coassignment": np.eye(3)}, "seconds": 0.5}
    directory.save(job, result)
    loaded = directory.load(job)
    assert loaded["rows"] == result["rows"] and np.array_equal(loaded["arrays"]["coassignment"], np.eye(3))
    os.replace(directory.job_path(job), directory.job_path({"kind": "types", "size": 400, "trial": 0}))
    with pytest.raises(ValueError, match="result of another job"):
        directory.load({"kind": "types", "size": 400, "trial": 0})


def test_job_seed_does_not_depend_on_the_process():
    code = ("from mtfactors.experiments.grid import job_seed; "
            "print(list(job_seed(3, 'mt', 2000, 4).generate_state(4)))")
    outputs = {
        subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                       env={**os.environ, "PYTHONHASHSEED": str(h)}).stdout
        for h in (1, 2)
    }
    assert outputs == {str(list(job_seed(3, "mt", 2000, 4).generate_state(4))) + "\n"}
    states = {tuple(job_seed(0, s, n, t).generate_state(2)) for s in ("mt", "st") for n in (1, 2) for t in (0, 1)}
    assert len(states) == 8


def test_a_failing_job_is_named():
    from mtfactors.experiments.backends import JobError, execute

    with pytest.raises(JobError, match="job nope-s00001-t000 failed: ValueError: job kind must be"):
        list(execute([{"kind": "nope", "size": 1, "trial": 0}], resolve_config("tiny"), 1, None))
