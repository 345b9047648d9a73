"""The report of a run: CSV tables, t-tests, the paper's figures, report.md.

Everything here is computed from the stored job results only, so the report
of a run is the same whether its jobs ran in one go or over several resumed
runs, serially or on a cluster.
"""

from __future__ import annotations

import io
import math
import warnings
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeAlias

import numpy as np
from numpy.typing import ArrayLike

from .._io import atomic_write_text, format_value, plural, write_csv
from .._validation import StrPath
from ..envs import domain_from_config
from .config import PRESETS, resolve_config
from .figures import LABELS, plot_coassignment, plot_curves

METHOD_ORDER = ("mt", "st", "plain-fqi", "true-model", "random")
RUN_COLUMNS = ("method", "size", "trial", "value", "value_std", "success", "mean_length", "success_mean_length",
               "n_components", "ridge", "seconds", "shared_seconds", "fqi_seconds", "fqi_min_samples_leaf")
SUMMARY_COLUMNS = ("method", "size", "trials", "value_mean", "value_std", "success_mean", "success_std",
                   "p_mt_vs_st", "p_mt_vs_plain")
# The paper's figures (Sec. 5.4).
PAPER: dict[str, Any] = {"random": (-0.3, 0.0), "true-model": (1.8, 0.95), "significance": 0.01, "from_size": 2000}
#: ``[(job, result), ...]`` of a run: the stored results of its jobs.
Results: TypeAlias = "Sequence[tuple[Mapping[str, Any], Mapping[str, Any]]]"

FILES = ("runs.csv", "summary.csv", "fig3_value.png", "fig4_success.png", "fig5_coassignment.png",
         "fig5_coassignment.csv", "report.md", "config.json")


# ---------------------------------------------------------------- tables
def collect_runs(results: Results) -> list[dict[str, Any]]:
    """The rows of ``runs.csv`` from ``[(job, result), ...]``, in a fixed order."""
    rows = [row for _, result in results for row in result["rows"] if row["method"] in METHOD_ORDER]
    return sorted(rows, key=lambda r: (METHOD_ORDER.index(r["method"]), r["size"], r["trial"]))


def paired_t_test(a: ArrayLike, b: ArrayLike) -> float:
    """Two-sided paired t-test p-value of ``a`` vs ``b`` (paired by trial: the
    methods of a trial share its data). NaN with fewer than two pairs; 1.0
    when every difference is zero."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.size < 2 or a.size != b.size:
        return math.nan
    difference = a - b
    if np.all(difference == difference[0]):
        return 1.0 if difference[0] == 0 else 0.0
    from scipy.stats import ttest_rel

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return float(ttest_rel(a, b).pvalue)


def summarize(runs: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The rows of ``summary.csv``: mean and standard deviation (ddof=1, over
    trials) per method and size, and on the MT-factors rows the paired t-test
    p-values of MT vs ST and MT vs Plain Fitted-Q on the value (None, an empty
    cell, where a test is undefined: fewer than two paired trials)."""
    by_key: dict[tuple[str, int], list[Mapping[str, Any]]] = {}
    for row in runs:
        by_key.setdefault((row["method"], row["size"]), []).append(row)
    summary = []
    for (method, size), rows in sorted(by_key.items(), key=lambda kv: (METHOD_ORDER.index(kv[0][0]), kv[0][1])):
        values = np.array([r["value"] for r in rows])
        success = np.array([r["success"] for r in rows])
        entry = {
            "method": method, "size": size, "trials": len(rows),
            "value_mean": float(values.mean()), "value_std": _std(values),
            "success_mean": float(success.mean()), "success_std": _std(success),
            "p_mt_vs_st": None, "p_mt_vs_plain": None,
        }
        if method == "mt":
            for other, column in (("st", "p_mt_vs_st"), ("plain-fqi", "p_mt_vs_plain")):
                pairs = _paired(rows, by_key.get((other, size), []))
                p = math.nan if pairs is None else paired_t_test(*pairs)
                entry[column] = None if math.isnan(p) else p
        summary.append(entry)
    return summary


def _std(values):
    return float(np.std(values, ddof=1)) if values.size > 1 else math.nan


def _paired(rows, others):
    mine = {r["trial"]: r["value"] for r in rows}
    theirs = {r["trial"]: r["value"] for r in others}
    trials = sorted(set(mine) & set(theirs))
    if not trials:
        return None
    return [mine[t] for t in trials], [theirs[t] for t in trials]


def coassignment(results: Results, n_factors: int) -> tuple[np.ndarray | None, int]:
    """Mean co-assignment matrix of the objects over the ``types`` runs
    (Figure 5), shape (n_objects, n_objects), and the number of runs."""
    matrices = [result["arrays"]["coassignment"] for job, result in results if job["kind"] == "types"]
    if not matrices:
        return None, 0
    matrix = np.mean(np.stack(matrices), axis=0)
    if matrix.shape[0] == n_factors:  # drop the agent's row and column
        matrix = matrix[1:, 1:]
    return matrix, len(matrices)


# ---------------------------------------------------------------- report
def _entry(summary, method, size=None):
    for row in summary:
        if row["method"] == method and (size is None or row["size"] == size):
            return row
    return None


def type_blocks(matrix: np.ndarray, object_types: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean co-assignment between and within true types: (types, (T, T) array)."""
    types = np.unique(object_types)
    blocks = np.empty((types.size, types.size))
    for i, a in enumerate(types):
        for j, b in enumerate(types):
            block = matrix[np.ix_(object_types == a, object_types == b)]
            if a == b:  # pairs of distinct objects only
                block = block[~np.eye(block.shape[0], dtype=bool)] if block.shape[0] > 1 else np.ones(1)
            blocks[i, j] = float(np.mean(block))
    return types, blocks


def type_block_table(types: np.ndarray, blocks: np.ndarray) -> list[str]:
    """The markdown rows of :func:`type_blocks`' table (true type by true type)."""
    lines = ["| | " + " | ".join(f"type {t}" for t in types) + " |", "|---|" + "---:|" * types.size]
    for i, t in enumerate(types):
        lines.append(f"| type {t} | " + " | ".join(f"{blocks[i, j]:.2f}" for j in range(types.size)) + " |")
    return lines


def claims(config: Mapping[str, Any], summary: Sequence[Mapping[str, Any]], matrix: np.ndarray | None,
           object_types: np.ndarray) -> list[str]:
    """The table of the paper's claims (Sec. 5.4) against a run's ``summary`` and co-assignment ``matrix``
    (None without the types job), as Markdown lines: each claim, this run's numbers and whether they agree."""
    lines = ["| Paper (Sec. 5.4) | This run | Agrees |", "|---|---|---|"]
    smaller = _smaller_than_paper(config)
    def because(*keys):
        return "; ".join(smaller[key] for key in keys if key in smaller)

    why = {  # what of this run is smaller than the paper's grid, by kind of claim
        "test": because("trials", "episodes", "fitted_q"),
        "level": because("baseline_trials", "episodes", "fitted_q"),
        "types": because("types"),
    }
    significance, from_size = PAPER["significance"], PAPER["from_size"]
    sizes = [s for s in config["grid"]["sizes"] if s >= from_size]
    for other, label, column in (("st", "ST-factors", "p_mt_vs_st"), ("plain-fqi", "Plain Fitted-Q", "p_mt_vs_plain")):
        for size in sizes:
            mt, them = _entry(summary, "mt", size), _entry(summary, other, size)
            if mt is None or them is None:
                continue
            p = mt[column]
            better = mt["value_mean"] > them["value_mean"] and p is not None and not math.isnan(p) and p < significance
            lines.append(
                f"| MT-factors better than {label} at {size} samples (t-test, 1%) | value "
                f"{format_value(mt['value_mean'])} vs {format_value(them['value_mean'])}, paired p = "
                f"{format_value(p, '.2g')} | {_verdict(better, why['test'])} |"
            )
    for method in ("random", "true-model"):
        row = _entry(summary, method)
        if row is None:
            continue
        value, success = PAPER[method]
        close = abs(row["value_mean"] - value) <= 0.3 and abs(row["success_mean"] - success) <= 0.1
        lines.append(
            f"| {LABELS[method]}: value {value}, success {success:.0%} | value {format_value(row['value_mean'])}, "
            f"success {row['success_mean']:.0%} ({plural(row['trials'], 'trial')}) | {_verdict(close, why['level'])} "
            f"(criterion: value within 0.3, success within 10 points) |"
        )
    true_model = _entry(summary, "true-model")
    learned = [r for r in summary if r["method"] in ("mt", "st", "plain-fqi")]
    if true_model is not None and learned:
        best = max(learned, key=lambda r: r["success_mean"])
        below = best["success_mean"] < true_model["success_mean"]
        lines.append(
            f"| No learned method reaches the True-Model's success | best: {LABELS[best['method']]} at {best['size']} "
            f"samples, {best['success_mean']:.0%} vs {true_model['success_mean']:.0%} | "
            f"{_verdict(below, why['level'])} |"
        )
    if matrix is not None:
        types, blocks = type_blocks(matrix, object_types)
        within = min(blocks[i, i] for i in range(types.size))
        lines.append(
            f"| Figure 5: objects of the same type always share a type (frequency 1.0) | lowest within-type "
            f"frequency {within:.2f} | {_verdict(within >= 0.99, why['types'])} |"
        )
        if types.size >= 4:
            lines.append(f"| Types 3 and 4 almost always merged | frequency {blocks[2, 3]:.2f} | "
                         f"{_verdict(blocks[2, 3] >= 0.8, why['types'])} |")
            lines.append(f"| Types 1 and 4 never merged | frequency {blocks[0, 3]:.2f} | "
                         f"{_verdict(blocks[0, 3] == 0, why['types'])} |")
        groups = merged_types(types, blocks)
        paper_groups = [[1], [2], [3, 4]]
        lines.append(
            "| Which types merged: {1}, {2}, {3, 4} | "
            + ", ".join("{" + ", ".join(str(t) for t in group) + "}" for group in groups)
            + f" (frequency >= 0.5) | {_verdict(groups == paper_groups, why['types'])} |"
        )
    return lines


def _verdict(agrees, smaller):
    """``yes``, or ``no`` with what of this run is smaller than the paper's grid when it is."""
    if agrees:
        return "yes"
    return f"no ({smaller}: see the note above the table)" if smaller else "no"


def _smaller_than_paper(config):
    """What of a run's configuration is smaller than the paper's grid, by kind, as text."""
    paper = resolve_config("paper")
    grid, evaluation, fitted_q, types = config["grid"], config["evaluation"], config["fitted_q"], config["types"]
    out = {}
    if grid["trials"] < paper["grid"]["trials"]:
        out["trials"] = f"{plural(grid['trials'], 'trial')} (the paper: {paper['grid']['trials']})"
        out["baseline_trials"] = out["trials"]
    if evaluation["episodes"] < paper["evaluation"]["episodes"]:
        out["episodes"] = f"{plural(evaluation['episodes'], 'episode')} (the paper: {paper['evaluation']['episodes']})"
    if fitted_q["n_samples"] < paper["fitted_q"]["n_samples"]:
        out["fitted_q"] = (f"Fitted-Q on {fitted_q['n_samples']} samples (the paper: "
                           f"{paper['fitted_q']['n_samples']})")
    if types["runs"] < paper["types"]["runs"]:
        out["types"] = f"{plural(types['runs'], 'run')} (the paper: {paper['types']['runs']})"
    return out


def merged_types(types: np.ndarray, blocks: np.ndarray, threshold: float = 0.5) -> list[list[int]]:
    """Groups of true types whose objects share a fitted type with frequency
    >= ``threshold`` (linked types joined transitively), sorted."""
    group = {int(t): {int(t)} for t in types}
    for i in range(types.size):
        for j in range(i + 1, types.size):
            if blocks[i, j] >= threshold:
                joined = group[int(types[i])] | group[int(types[j])]
                for t in joined:
                    group[t] = joined
    return [list(g) for g in sorted({tuple(sorted(g)) for g in group.values()})]


def write_report(directory: StrPath, config: Mapping[str, Any], results: Results, *,
                 preset: str | None = None) -> list[str]:
    """Write every output of a run into ``directory`` from ``[(job, result)]``; ``preset``: the file the
    configuration came from, named in ``report.md`` (a shipped preset is named by its name alone).

    Returns the list of files written (``config.json`` is written by the run).
    """
    directory = Path(directory)
    domain = domain_from_config(config["domain"])
    object_types = domain.object_types[1:]
    runs = collect_runs(results)
    summary = summarize(runs)
    write_csv(directory / "runs.csv", RUN_COLUMNS, runs)
    write_csv(directory / "summary.csv", SUMMARY_COLUMNS, summary)
    plot_curves(summary, "value", "value (mean discounted return)", "Figure 3: value", directory / "fig3_value.png")
    plot_curves(summary, "success", "success rate", "Figure 4: success rate", directory / "fig4_success.png")
    matrix, n_runs = coassignment(results, domain.n_factors)
    written = ["runs.csv", "summary.csv", "fig3_value.png", "fig4_success.png"]
    if matrix is not None:
        header = ",".join(f"o{i + 1}" for i in range(matrix.shape[0]))
        buffer = io.StringIO()
        np.savetxt(buffer, matrix, delimiter=",", fmt="%.6g", header=header, comments="")
        atomic_write_text(directory / "fig5_coassignment.csv", buffer.getvalue())
        plot_coassignment(matrix, directory / "fig5_coassignment.png", true_types=object_types,
                          title=f"Figure 5: co-assignment frequency ({plural(n_runs, 'run')})")
        written += ["fig5_coassignment.png", "fig5_coassignment.csv"]
    type_rows = [row for _, result in results for row in result["rows"] if row["method"] == "types"]
    compute = (len(results), sum(result["seconds"] for _, result in results),
               sum(result.get("cpu_seconds") or 0.0 for _, result in results))
    atomic_write_text(directory / "report.md",
                      _markdown(config, runs, summary, matrix, object_types, type_rows, compute, preset))
    written.append("report.md")
    return written


def _markdown(config, runs, summary, matrix, object_types, type_rows, compute, preset=None):
    grid, evaluation = config["grid"], config["evaluation"]
    fq, look, sel = config["fitted_q"], config["lookahead"], config["selection"]
    source = f" (file `{preset}`)" if preset is not None and preset not in PRESETS else ""
    out = [
        f"# Reproduction of Simm et al. (2012), Sec. 5.4: preset `{config['name']}`{source}, seed {config['seed']}",
        "",
        f"Sizes {grid['sizes']}, {plural(grid['trials'], 'trial')} each, "
        f"{plural(evaluation['episodes'], 'evaluation episode')} of at most {evaluation['max_steps']} steps. Model "
        f"selection over C in {sel['n_components']} and lambda in "
        f"{sel['ridge']} (holdout 2/3, 1/3). Fitted-Q: {fq['n_samples']} samples of the agent alone, "
        f"{fq['n_iterations']} iterations, {fq['n_estimators']} trees. Lookahead depth {look['depth']}, "
        f"{look['n_rollouts']} rollouts. True-Model: Q-function from {grid['true_model_size']} samples.",
        "",
        *_caveat(config),
        f"Compute: the {plural(compute[0], 'job')} took {compute[1]:.0f} s of wall time and {compute[2]:.0f} s of CPU "
        "time, "
        "each summed over the jobs (with several workers the run itself took less wall time; `runs.csv`: "
        "`seconds` per method, `shared_seconds` for the data, agent model and Q-function of its trial, "
        "`fqi_seconds` for the Q-function alone).",
        "",
        "## The paper's claims and this run",
        "",
        *(claims(config, summary, matrix, object_types) if config["domain"].get("domain") == "lake" else
          [f"The paper's claims are about the lake crossing task; this run is on the "
           f"`{config['domain'].get('domain')}` domain, so they are not checked here."]),
        "",
        "Tests: two-sided paired t-tests over trials (the methods of a trial share its data); "
        "\"better\" means a higher mean value and p < 0.01.",
        "",
        "## Summary (mean and standard deviation over trials)",
        "",
        "| Method | Size | Trials | Value | Success | p MT vs ST | p MT vs Plain |",
        "|---|---:|---:|---|---|---:|---:|",
    ]
    for row in summary:
        size = row["size"] if row["method"] != "random" else "-"
        out.append(
            f"| {LABELS[row['method']]} | {size} | {row['trials']} "
            f"| {format_value(row['value_mean'])} ± {format_value(row['value_std'])} "
            f"| {format_value(row['success_mean'])} ± {format_value(row['success_std'])} "
            f"| {format_value(row['p_mt_vs_st'], '.2g')} "
            f"| {format_value(row['p_mt_vs_plain'], '.2g')} |"
        )
    chosen = [r for r in runs if r["method"] == "mt"]
    if chosen:
        counts = {}
        for r in chosen:
            counts.setdefault(r["size"], {}).setdefault((r["n_components"], r["ridge"]), 0)
            counts[r["size"]][(r["n_components"], r["ridge"])] += 1
        out += ["", "## Models chosen by MT-factors' selection (C, lambda: trials)", ""]
        for size in sorted(counts):
            choices = ", ".join(f"C={c}, lambda={ridge:g}: {n}" for (c, ridge), n in sorted(counts[size].items()))
            out.append(f"- {size} samples: {choices}")
    out += ["", "![value](fig3_value.png) ![success](fig4_success.png)", ""]
    if matrix is not None:
        types, blocks = type_blocks(matrix, object_types)
        out += [
            f"## Figure 5: co-assignment at {config['types']['size']} samples over {plural(len(type_rows), 'run')}",
            "",
            "Mean frequency that two objects share a type, by true type (diagonal: distinct objects of one type):",
            "",
            *type_block_table(types, blocks),
        ]
        components = {}
        for r in type_rows:
            components[r["n_components"]] = components.get(r["n_components"], 0) + 1
        out += [
            "",
            "Components chosen: " + ", ".join(f"C={c}: {plural(n, 'run')}" for c, n in sorted(components.items())),
            "",
            "![co-assignment](fig5_coassignment.png)",
            "",
        ]
    return "\n".join(out) + "\n"


def _caveat(config):
    smaller = _smaller_than_paper(config)
    grid, paper = config["grid"], resolve_config("paper")["grid"]
    if not smaller and set(paper["sizes"]) <= set(grid["sizes"]):
        return []
    parts = list(dict.fromkeys(smaller.values()))
    if not set(paper["sizes"]) <= set(grid["sizes"]):
        parts.insert(0, f"sizes {grid['sizes']} (the paper: {paper['sizes']})")
    return [f"Preset `{config['name']}` is smaller than the paper's grid (`--preset paper`): "
            f"{'; '.join(parts)}. A claim it does not reproduce may hold on the full grid: fewer trials cannot reach "
            "the paper's 1% level, a smaller Fitted-Q makes every lookahead weaker (the True-Model's value "
            "first), fewer runs make Figure 5 coarser. The full grid was run and committed: `docs/results.md` and "
            "`results/paper/` in the repository give the real comparison, claim by claim.", ""]


