"""The committed full grid (``results/paper``) is what the current code renders: its numbers cannot go stale.

If the paper preset, the simulator's constants or the job format change, the
committed run no longer matches the code and these tests fail: rerun the
grid (``mtfactors reproduce --preset paper --out results/paper``) or undo the
change.
"""

from pathlib import Path

import pytest

from benchmarks import beyond_results, paper_results
from mtfactors.experiments import report

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results" / "paper"


@pytest.fixture(scope="module")
def committed():
    # Refuses a run of another configuration, and an incomplete one.
    return paper_results.load_results(RESULTS)


def test_the_committed_run_is_the_whole_paper_grid(committed):
    config, results = committed
    assert config["name"] == "paper" and len(results) == 160
    kinds = [job["kind"] for job, _ in results]
    assert kinds.count("trial") == 50 and kinds.count("types") == 100 and kinds.count("random") == 10


def test_rendering_the_committed_jobs_gives_the_committed_files(committed, tmp_path):
    config, results = committed
    report.write_report(tmp_path, config, results)
    for name in ("runs.csv", "summary.csv", "fig5_coassignment.csv", "report.md"):
        assert (tmp_path / name).read_text() == (RESULTS / name).read_text(), name


def test_the_generated_sections_of_docs_results_are_current(committed):
    text = (ROOT / "docs" / "results.md").read_text()
    config, results = committed
    for name, make in paper_results.SECTIONS.items():
        block = f"<!-- {name}:begin -->\n{make(config, results).rstrip()}\n<!-- {name}:end -->"
        assert block in text, f"docs/results.md: section {name} is stale; run python -m benchmarks.paper_results"


def test_the_beyond_section_of_docs_results_is_current():
    # the runs with options beyond the paper (results/beyond), against the same trials of the paper grid

    text = (ROOT / "docs" / "results.md").read_text()
    block = f"<!-- results-beyond:begin -->\n{beyond_results.render().rstrip()}\n<!-- results-beyond:end -->"
    assert block in text, "docs/results.md: section results-beyond is stale; run python -m benchmarks.beyond_results"
