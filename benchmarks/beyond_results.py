"""The section "results-beyond" of ``docs/results.md``: runs with options beyond the paper against the paper grid.

Every run directory under ``results/beyond/`` was made by ``mtfactors
reproduce`` with a preset whose ``[beyond]`` table turns options on (and,
to save time, fewer sizes and trials than the paper's grid). Its trials have
the paper grid's seeds, so each (method, size, trial) is compared with the
same trial of the committed paper grid (``results/paper``): the table gives,
per run, method and size, the mean value and success over the trials the run
has, the paper grid's over the same trials, and the paired t-tests of
MT-factors against ST-factors and Plain Fitted-Q within the run.

Usage::

    python -m benchmarks.beyond_results [--no-write]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from mtfactors._io import format_value
from mtfactors.experiments import make_jobs, report
from mtfactors.experiments.config import beyond_options
from mtfactors.experiments.store import RunDirectory

from ._report import write_section

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


BEYOND = ROOT / "results" / "beyond"
PAPER = ROOT / "results" / "paper"
RESULTS_MD = ROOT / "docs" / "results.md"


def _finished(directory):
    """``(config, runs, results)`` of the finished jobs of a run directory."""
    config = json.loads((Path(directory) / "config.json").read_text())["config"]
    run = RunDirectory(directory, config)
    results = [(job, stored) for job in make_jobs(config) if (stored := run.load(job)) is not None]
    return config, report.collect_runs(results), results


def _figure5(config, results):
    """One line on the Figure-5 runs of a run directory, or None."""
    from mtfactors.envs.lake import LakeCrossing

    domain = LakeCrossing.from_config(config["domain"])
    matrix, n_runs = report.coassignment(results, domain.n_factors)
    if matrix is None:
        return None
    types, blocks = report.type_blocks(matrix, domain.object_types[1:])
    chosen = [row["n_components"] for _, r in results for row in r["rows"] if row["method"] == "types"]
    pairs = ", ".join(f"{i + 1}&{j + 1} {blocks[i, j]:.2f}" for i in range(types.size) for j in range(i, types.size))
    counts = ", ".join(f"C={c}: {chosen.count(c)}" for c in sorted(set(chosen)))
    return (f"Figure 5 over {n_runs} runs at {config['types']['size']} samples (frequency that two objects of these "
            f"true types share a fitted type): {pairs}; chosen {counts}.")


def _paper_runs():
    from . import paper_results

    config, results = paper_results.load_results(PAPER)
    return report.collect_runs(results)


def render(directory=BEYOND):
    paper = {(r["method"], r["size"], r["trial"]): r for r in _paper_runs()}
    runs = sorted(p for p in Path(directory).iterdir() if (p / "config.json").exists())
    if not runs:
        raise ValueError(f"{directory}: no runs")
    lines = [
        "| Run: options on | Method | Size | Trials | Value: run (paper grid, same trials) | Success: run (paper grid) "
        "| p MT vs ST (run) | p MT vs Plain (run) |",
        "|---|---|---:|---:|---|---|---:|---:|",
    ]
    notes = []
    for path in runs:
        config, rows, results = _finished(path)
        figure5 = _figure5(config, results)
        if figure5 is not None:
            notes.append(f"`{path.name}`: {figure5}")
        options, defaults = beyond_options(config), beyond_options({})
        on = ", ".join(k if isinstance(v, bool) else f"{k}={v:g}" for k, v in options.items()
                       if v != defaults[k]) or "none"
        summary = report.summarize(rows)
        for entry in summary:
            method, size = entry["method"], entry["size"]
            trials = sorted(r["trial"] for r in rows if r["method"] == method and r["size"] == size)
            if method == "random":
                continue
            mine = [r for r in rows if r["method"] == method and r["size"] == size]
            theirs = [paper.get((method, size, t)) for t in trials]
            if any(t is None for t in theirs):
                paper_value = paper_success = "-"
            else:
                paper_value = f"{np.mean([t['value'] for t in theirs]):.3f}"
                paper_success = f"{100 * np.mean([t['success'] for t in theirs]):.1f}%"
            tests = ["", ""]
            if method == "mt":
                tests = [format_value(entry["p_mt_vs_st"], ".2g"), format_value(entry["p_mt_vs_plain"], ".2g")]
            lines.append(
                f"| `{path.name}`: {on} | {report.LABELS[method]} | {size} | {len(mine)} | "
                f"{entry['value_mean']:.3f} ± {format_value(entry['value_std'], '.3f')} ({paper_value}) | "
                f"{100 * entry['success_mean']:.1f}% ({paper_success}) | {tests[0]} | {tests[1]} |"
            )
    return "\n".join(lines + ([""] + notes if notes else []))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", default=str(BEYOND))
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args(argv)
    text = render(Path(args.results))
    print(text)
    if not args.no_write:
        write_section("results-beyond", text, path=RESULTS_MD)


if __name__ == "__main__":
    main()
