"""The online experiment's script (benchmarks/online.py): a tiny run end to end, and the committed tables current."""

import csv
from pathlib import Path

import pytest

from benchmarks import online

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def tiny(monkeypatch, tmp_path):
    monkeypatch.setattr(online, "ROUNDS", 1)
    monkeypatch.setattr(online, "UNIFORM_SIZES", (300,))
    monkeypatch.setattr(online, "SETTINGS", dict(online.SETTINGS, rounds=1, episodes_per_round=2,
                                                 initial_random_episodes=2, eval_episodes=2, fqi_samples=500))
    monkeypatch.setattr(online, "DOCS", tmp_path / "online.md")
    return tmp_path


@pytest.mark.slow
def test_a_tiny_experiment_runs_resumes_and_renders(tiny):
    for job in [("online", "mt", "none", 0), ("online", "mt", "count", 0), ("uniform", "mt", 300, 0)]:
        online.run_unit(job, tiny)
    assert online.run_unit(("uniform", "mt", 300, 0), tiny).endswith("done")  # a finished point is skipped
    online.summary(tiny)
    with open(tiny / "summary.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert [(r["bonus"], r["round"]) for r in rows] == [("count", "0"), ("count", "1"), ("none", "0"), ("none", "1")]
    assert (tiny / "curves.png").stat().st_size > 1000
    text = (tiny / "online.md").read_text()
    assert "| MT online | count (0.1) | 1 |" in text and "| MT uniform data | 300 | 1 |" in text
    # both runs share round 0 and round 1's model (same data); the bonus only changes what round 1 gathers
    by_bonus = {b: [r for r in rows if r["bonus"] == b] for b in ("none", "count")}
    assert by_bonus["none"][1]["success"] == by_bonus["count"][1]["success"]


def test_an_unfinished_run_is_left_out(tiny):
    run = tiny / "runs" / "st-none-seed3"
    run.mkdir(parents=True)
    (run / "curve.csv").write_text("round,steps,value,success,gather_success,types_ari,seconds\n"
                                   "0,0,-0.3,0.0,0.0,,1.0\n")
    assert online.finished_runs(tiny) == {}


def test_the_experiment_section_of_docs_online_is_current():
    # the committed runs' curves and uniform points (benchmarks/online/) against the committed tables
    text = (ROOT / "docs" / "online.md").read_text()
    block = f"<!-- online-experiment:begin -->\n{online.render().rstrip()}\n<!-- online-experiment:end -->"
    assert block in text, "docs/online.md: section online-experiment is stale: python -m benchmarks.online --summary"
