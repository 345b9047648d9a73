"""The generated sections of ``docs/results.md``, from the committed full grids in ``results/paper`` and
``results/beyond/grid``.

Usage::

    python -m benchmarks.paper_results [--preset paper|beyond] [--results DIR] [--no-write]

Reads the run directory of the preset (refused unless it holds every job of
the preset with the code's current configuration), and replaces the sections
between ``<!-- results-...:begin/end -->`` markers of ``docs/results.md``
(``results-summary`` etc. for the paper preset, ``results-beyond-grid-summary``
etc. for the beyond preset):
the summary table (with the mean length of the successful episodes and the
models chosen), the paper's claims checked by rule, Figure 5 by true type,
and the compute. The prose around them is written by hand.
``tests/test_paper_results.py`` checks that the committed sections and the
committed CSV files are what this code renders from the committed jobs.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mtfactors._io import format_value
from mtfactors.envs.lake import LakeCrossing
from mtfactors.experiments import make_jobs, report, resolve_config
from mtfactors.experiments.grid import job_name
from mtfactors.experiments.store import RunDirectory

from ._report import write_section

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


RESULTS = ROOT / "results" / "paper"
RESULTS_MD = ROOT / "docs" / "results.md"
#: preset -> (its committed full grid, the prefix of its sections' markers in docs/results.md)
RUNS = {"paper": (RESULTS, "results"), "beyond": (ROOT / "results" / "beyond" / "grid", "results-beyond-grid")}


def load_results(directory=RESULTS, preset="paper"):
    """``(config, [(job, result)])`` of the complete grid of ``preset`` in ``directory``."""
    config = resolve_config(preset)
    run = RunDirectory(directory, config)
    results, missing = [], []
    for job in make_jobs(config):
        stored = run.load(job)
        if stored is None:
            missing.append(job_name(job))
        else:
            results.append((job, stored))
    if missing:
        raise ValueError(f"{directory}: {len(missing)} of {len(results) + len(missing)} jobs missing "
                         f"(e.g. {missing[:3]}); finish the run first")
    return config, results


def _pooled_success_length(rows, episodes):
    """Mean length over all successful episodes of the rows (each row: success rate and their mean length)."""
    weights = np.array([r["success"] * episodes for r in rows if r.get("success_mean_length") is not None])
    lengths = np.array([r["success_mean_length"] for r in rows if r.get("success_mean_length") is not None])
    return float(np.sum(weights * lengths) / np.sum(weights)) if weights.size and weights.sum() > 0 else None


def _choices(rows):
    counts = {}
    for r in rows:
        key = (r["n_components"], r["ridge"]) if r["method"] == "mt" else (None, r["ridge"])
        counts[key] = counts.get(key, 0) + 1
    parts = []
    for (c, ridge), n in sorted(counts.items(), key=lambda kv: (-kv[1], str(kv[0]))):
        parts.append((f"C={c}, λ={ridge:g}" if c is not None else f"λ={ridge:g}") + f": {n}")
    return "; ".join(parts)


def summary_section(config, results):
    runs = report.collect_runs(results)
    summary = report.summarize(runs)
    episodes = config["evaluation"]["episodes"]
    lines = [
        "| Method | Size | Trials | Value (mean ± std) | Success (mean ± std) | p MT vs ST: paired (Welch) | "
        "p MT vs Plain: paired (Welch) | Mean length of successful episodes | Chosen (trials) |",
        "|---|---:|---:|---|---|---:|---:|---:|---|",
    ]
    for row in summary:
        rows = [r for r in runs if r["method"] == row["method"] and r["size"] == row["size"]]
        length = _pooled_success_length(rows, episodes)
        chosen = _choices(rows) if row["method"] in ("mt", "st") else ""
        size = row["size"] if row["method"] != "random" else "-"
        tests = ["", ""]
        if row["method"] == "mt":
            for i, (other, column) in enumerate((("st", "p_mt_vs_st"), ("plain-fqi", "p_mt_vs_plain"))):
                others = [r["value"] for r in runs if r["method"] == other and r["size"] == row["size"]]
                welch = _welch([r["value"] for r in rows], others)
                tests[i] = f"{format_value(row[column], '.2g')} ({format_value(welch, '.2g')})"
        lines.append(
            f"| {report.LABELS[row['method']]} | {size} | {row['trials']} | {row['value_mean']:.3f} ± "
            f"{row['value_std']:.3f} | {100 * row['success_mean']:.1f}% ± {100 * row['success_std']:.1f} | "
            f"{tests[0]} | {tests[1]} | {format_value(length, '.1f')} | {chosen} |"
        )
    return "\n".join(lines)


def _welch(a, b):
    """Two-sided Welch t-test p-value (unpaired, unequal variances); NaN with fewer than two each."""
    if len(a) < 2 or len(b) < 2:
        return float("nan")
    from scipy.stats import ttest_ind

    return float(ttest_ind(a, b, equal_var=False).pvalue)


def claims_section(config, results):
    runs = report.collect_runs(results)
    summary = report.summarize(runs)
    domain = LakeCrossing.from_config(config["domain"])
    matrix, _ = report.coassignment(results, domain.n_factors)
    return "\n".join(report.claims(config, summary, matrix, domain.object_types[1:]))


def figure5_section(config, results):
    domain = LakeCrossing.from_config(config["domain"])
    matrix, n_runs = report.coassignment(results, domain.n_factors)
    types, blocks = report.type_blocks(matrix, domain.object_types[1:])
    rows = [row for _, result in results for row in result["rows"] if row["method"] == "types"]
    lines = [
        f"Mean frequency, over {n_runs} runs at {config['types']['size']} samples, that two objects share a fitted "
        "type, by true type (diagonal: two distinct objects of the same type):",
        "",
        *report.type_block_table(types, blocks),
    ]
    lines += ["", "Chosen by the selection (runs): " + _choices([{**r, "method": "mt"} for r in rows]) + "."]
    return "\n".join(lines)


def compute_section(config, results):
    wall = sum(result["seconds"] for _, result in results)
    cpu = sum(result.get("cpu_seconds") or 0.0 for _, result in results)
    by_kind = {}
    for job, result in results:
        part = by_kind.setdefault(job["kind"], [0, 0.0, 0.0])
        part[0] += 1
        part[1] += result["seconds"]
        part[2] += result.get("cpu_seconds") or 0.0
    trial_rows = {}
    for job, result in results:
        if job["kind"] == "trial":
            trial_rows[(job["size"], job["trial"])] = result["rows"][0]
    fqi = np.array([row["fqi_seconds"] for row in trial_rows.values()])
    leaves = {}
    for row in trial_rows.values():
        leaves[row["fqi_min_samples_leaf"]] = leaves.get(row["fqi_min_samples_leaf"], 0) + 1
    lines = [
        "| Jobs | Count | Wall hours (summed over jobs) | CPU hours |",
        "|---|---:|---:|---:|",
    ]
    for kind, (count, seconds, cpu_seconds) in sorted(by_kind.items()):
        lines.append(f"| {kind} | {count} | {seconds / 3600:.2f} | {cpu_seconds / 3600:.2f} |")
    lines.append(f"| all | {len(results)} | {wall / 3600:.2f} | {cpu / 3600:.2f} |")
    lines += [
        "",
        f"Fitted-Q per trial (in its job): {fqi.mean():.0f} s mean, {fqi.min():.0f}-{fqi.max():.0f} s; "
        "leaf size chosen by its holdout (trials): "
        + ", ".join(f"{leaf}: {n}" for leaf, n in sorted(leaves.items())) + ".",
    ]
    return "\n".join(lines)


SECTIONS = {
    "summary": summary_section,
    "claims": claims_section,
    "figure5": figure5_section,
    "compute": compute_section,
}


def sections(preset="paper"):
    """{marker name in docs/results.md: the function rendering it from ``(config, results)``} of a preset."""
    prefix = RUNS[preset][1]
    return {f"{prefix}-{key}": make for key, make in SECTIONS.items()}


def render(directory=None, preset="paper"):
    """{marker name: markdown} of the complete run of ``preset`` in ``directory`` (default: its committed grid)."""
    config, results = load_results(RUNS[preset][0] if directory is None else directory, preset)
    return {name: make(config, results) for name, make in sections(preset).items()}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", choices=sorted(RUNS), default="paper")
    parser.add_argument("--results", default=None, help="the run directory (default: the preset's committed grid)")
    parser.add_argument("--no-write", action="store_true", help="print, do not touch docs/results.md")
    args = parser.parse_args(argv)
    for name, text in render(None if args.results is None else Path(args.results), args.preset).items():
        print(f"<!-- {name} -->\n{text}\n")
        if not args.no_write:
            write_section(name, text, path=RESULTS_MD)


if __name__ == "__main__":
    main()
