"""benchmarks/poker.py: a point of E1 and a seed of E2 on Kuhn, and the resumable files."""

import json

import pytest

from benchmarks import poker


def test_an_e1_point_orders_the_methods():
    record = poker.point("kuhn", 5, 0)
    values = record["values"]
    assert set(values) == set(poker.METHODS) and record["transitions"] > 0
    # the ceiling above every learned response, every response above uniform play
    for name in ("pooled", "st-uniform", "st-pooled", "mt", "mt-true-start", "style"):
        assert values["random"] < values[name] <= values["true-model"] + 1e-9, name


@pytest.mark.slow  # about 15 s
def test_an_e2_seed_and_the_summary(tmp_path, monkeypatch):
    monkeypatch.setattr(poker, "OUT", tmp_path)
    record = poker.newcomers("kuhn", 0)
    assert record["hands"] == list(poker.NEWCOMER_HANDS)
    curves = record["values"]
    assert all(len(curve) == len(poker.NEWCOMER_HANDS) for curve in curves.values())
    assert max(curves["mt"]) <= curves["true-model"][0] + 1e-9
    (tmp_path / "kuhn-E2-seed0.json").write_text(json.dumps(record))
    summary = poker.e2_summary("kuhn")
    assert summary["seeds"] == 1 and summary["p_mt_vs_st_pooled"] is None
    assert abs(summary["first_hands_mean"]["equilibrium"] - curves["equilibrium"][0]) < 1e-12


def test_an_e2b_run_compares_the_partner_aware_and_agnostic_models():
    record = poker.scouting("kuhn", 0, True)
    values = record["values"]
    assert set(values) == {"aware", "agnostic", "true-model", "equilibrium"} and record["scout_hands"] == 20
    for name in ("aware", "agnostic"):
        assert values[name] <= values["true-model"] + 1e-9


def test_the_points_run_as_jobs_in_worker_processes(tmp_path, monkeypatch):
    from mtfactors.experiments.backends import execute

    jobs = [{"kind": "e1", "k": 2, "seed": 0}, {"kind": "e2b", "seed": 0, "partner_effects": False}]
    results = dict((poker.job_name(job), result) for job, result in
                   execute(jobs, {"game": "kuhn"}, 2, None, function=poker.poker_job, name=poker.job_name))
    assert set(results) == {"K2-seed0", "E2b-no-partners-seed0"}
    alone = poker.point("kuhn", 2, 0)
    assert results["K2-seed0"]["values"] == alone["values"]  # deterministic: the same in a worker
    monkeypatch.setattr(poker, "OUT", tmp_path)
    (tmp_path / "kuhn-K2-seed0.json").write_text(json.dumps(alone))
    rows = poker.summary("kuhn")
    assert rows[0]["k"] == 2 and rows[0]["p_mt_vs_st_pooled"] is None


def test_an_e3_point_the_grouping_and_the_figures(tmp_path, monkeypatch):
    # Kuhn: the lookahead between its rollout policy and the best response to the same model, for both rollout
    # policies; the co-assignment job refits E1's MT (the same ARI); the summary, the section and the figures
    record = poker.lookahead_check("kuhn", 0)
    values = record["values"]
    for name in poker.ROLLOUT_POLICIES:
        assert values[name] < values[f"lookahead-{name}"] <= values["best-response"] + 0.02, name
    types = poker.types_point("kuhn", 5, 0)
    assert abs(types["ari"] - poker.point("kuhn", 5, 0)["ari"]) < 1e-12
    assert len(types["coassignment"]) == len(types["object_types"]) == 40
    monkeypatch.setattr(poker, "OUT", tmp_path)
    monkeypatch.setattr(poker, "FIGURES", tmp_path)
    for job, result in (({"kind": "e3", "seed": 0}, record), ({"kind": "types", "k": 5, "seed": 0}, types)):
        (tmp_path / f"kuhn-{poker.job_name(job)}.json").write_text(json.dumps(result))
    summary = poker.e3_summary("kuhn")
    assert summary["seeds"] == 1 and summary["random"]["between"] in (0, 1)
    assert "E3, the generic lookahead" in poker.render("kuhn", [])
    written = poker.figures("kuhn")
    assert [path.name for path in written] == ["poker_kuhn_coassignment_K5.png"] and written[0].stat().st_size > 0
    assert {job["kind"] for job in poker.jobs_of(poker.EXPERIMENTS, 1)} == set(poker.EXPERIMENTS)
