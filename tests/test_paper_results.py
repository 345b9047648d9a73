"""The committed full grids (``results/paper``, ``results/beyond/grid``) are what the current code renders: their
numbers cannot go stale.

If a preset, the simulator's constants or the job format change, the
committed run no longer matches the code and these tests fail: rerun the
grid (``mtfactors reproduce --preset paper --out results/paper``, the same
with ``beyond`` and ``results/beyond/grid``) or undo the change.
"""

from pathlib import Path

import pytest

from benchmarks import beyond_results, paper_results
from mtfactors.experiments import report

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module", params=sorted(paper_results.RUNS))
def committed(request):
    # Refuses a run of another configuration, and an incomplete one.
    preset = request.param
    directory = paper_results.RUNS[preset][0]
    return preset, directory, *paper_results.load_results(directory, preset)


def test_the_committed_run_is_the_whole_grid(committed):
    preset, _, config, results = committed
    assert config["name"] == preset and len(results) == 160
    kinds = [job["kind"] for job, _ in results]
    assert kinds.count("trial") == 50 and kinds.count("types") == 100 and kinds.count("random") == 10


def test_rendering_the_committed_jobs_gives_the_committed_files(committed, tmp_path):
    _, directory, config, results = committed
    report.write_report(tmp_path, config, results)
    for name in ("runs.csv", "summary.csv", "fig5_coassignment.csv", "report.md"):
        assert (tmp_path / name).read_text() == (directory / name).read_text(), name


def test_the_generated_sections_of_docs_results_are_current(committed):
    preset, _, config, results = committed
    text = (ROOT / "docs" / "results.md").read_text()
    for name, make in paper_results.sections(preset).items():
        block = f"<!-- {name}:begin -->\n{make(config, results).rstrip()}\n<!-- {name}:end -->"
        assert block in text, (f"docs/results.md: section {name} is stale; "
                               f"run python -m benchmarks.paper_results --preset {preset}")


def test_the_beyond_section_of_docs_results_is_current():
    # the runs with options beyond the paper (results/beyond), against the same trials of the paper grid
    text = (ROOT / "docs" / "results.md").read_text()
    block = f"<!-- results-beyond:begin -->\n{beyond_results.render().rstrip()}\n<!-- results-beyond:end -->"
    assert block in text, "docs/results.md: section results-beyond is stale; run python -m benchmarks.beyond_results"
