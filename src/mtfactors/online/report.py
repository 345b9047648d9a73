"""What a learn run shows: ``curve.csv``, ``curve.png`` and ``report.md``, and the learning curves of several runs."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from .._io import atomic_write_text, csv_text, format_value, plural, save_figure
from .._validation import StrPath
from .store import CURVE_COLUMNS, load_run

__all__ = ["curve_csv", "plot_learning_curves", "report_markdown", "run_label", "write_outputs"]


def write_outputs(directory: StrPath, config: Mapping[str, Any], records: Sequence[Mapping[str, Any]]) -> list[str]:
    """Write ``curve.csv``, ``curve.png`` and ``report.md`` of a run into ``directory`` (atomically); their paths."""
    directory = Path(directory)
    label = run_label(config)
    files = [directory / "curve.csv", directory / "curve.png", directory / "report.md"]
    atomic_write_text(files[0], curve_csv(records))
    plot_learning_curves({label: records}, files[1], title=f"online {label}")
    atomic_write_text(files[2], report_markdown(config, records))
    return [str(file) for file in files]


def run_label(config: Mapping[str, Any]) -> str:
    """A short name of a run: method, bonus and seed, e.g. ``"mt, bonus count 0.5, seed 0"``."""
    look = config["lookahead"]
    bonus = "no bonus" if look["bonus"] is None else f"bonus {look['bonus']} {look['bonus_beta']:g}"
    return f"{config['method']}, {bonus}, seed {config['seed']}"


def curve_csv(records: Sequence[Mapping[str, Any]]) -> str:
    """The text of ``curve.csv``: a row per round, the columns of :data:`CURVE_COLUMNS` (empty for None)."""
    return csv_text(CURVE_COLUMNS, records)


def plot_learning_curves(runs: Mapping[str, Sequence[Mapping[str, Any]] | StrPath], path: StrPath, *,
                         title: str | None = None) -> None:
    """Success and value of the evaluation episodes against the environment steps, one line per run (PNG).

    Parameters
    ----------
    runs : dict {label: records or run directory}
        A run's records (``OnlineAgent.curve_``, ``load_run(...)["records"]``)
        or the path of its run directory.
    path : str or path
        The PNG, written atomically.
    title : str, optional
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not isinstance(runs, Mapping) or not runs:
        raise ValueError("runs must be a non-empty dict {label: records or run directory}")
    curves = {label: load_run(value)["records"] if isinstance(value, (str, os.PathLike)) else list(value)
              for label, value in runs.items()}
    figure, axes = plt.subplots(1, 2, figsize=(10.0, 3.6))
    try:
        for label, records in curves.items():
            steps = [record["steps"] for record in records]
            axes[0].plot(steps, [100 * record["success"] for record in records], marker="o", label=label)
            axes[1].plot(steps, [record["value"] for record in records], marker="o", label=label)
        for axis, name in zip(axes, ("success of the evaluation episodes (%)", "value of the evaluation episodes"),
                              strict=True):
            axis.set_xlabel("environment steps gathered")
            axis.set_ylabel(name)
            axis.grid(alpha=0.3)
        axes[1].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
        if title:
            figure.suptitle(title)
        save_figure(figure, path)
    finally:
        plt.close(figure)


def report_markdown(config: Mapping[str, Any], records: Sequence[Mapping[str, Any]]) -> str:
    """The text of ``report.md``: the settings, the curve as a table, what the numbers mean."""
    model, fq, look = config["model"], config["fitted_q"], config["lookahead"]
    domain = config["domain"].get("domain") if isinstance(config["domain"], dict) else config["domain"]
    chosen = ", ".join(f"{k}={v}" for k, v in model["fixed"].items() if k in _SHOWN_FIXED)
    selected = ", ".join(f"{k} in {v}" for k, v in model["grid"].items())
    total = sum(float(record["seconds"]) for record in records)
    lines = [
        f"# Online {config['method'].upper()}-factors agent: {run_label(config)}", "",
        f"Domain `{domain}`; round 0: {config['initial_random_episodes']} episodes of the random policy; every "
        f"later round: fit {config['method'].upper()}-factors on all the transitions so far"
        + (f" (selected by holdout over {selected}" + (f"; fixed {chosen})" if chosen else ")") if selected
           else f" ({chosen})")
        + f", Fitted-Q on its agent-alone model ({fq['n_samples']} samples, {fq['n_iterations']} iterations"
        f"{' + ' + str(fq['n_frozen_iterations']) + ' frozen' if fq['n_frozen_iterations'] else ''}, "
        f"{fq['n_estimators']} trees, leaf {fq['min_samples_leaf']}), then {config['episodes_per_round']} episodes "
        f"of the lookahead (depth {look['depth']}, {look['n_rollouts']} rollouts"
        + (", common random numbers" if look["common_random_numbers"] else "")
        + (f", noise scale {look['noise_scale']:g}" if look["noise_scale"] != 1.0 else "")
        + (f", exploration bonus {look['bonus']} with beta {look['bonus_beta']:g}" if look["bonus"] else "")
        + f") gathered and appended. Episodes of at most {config['max_steps']} steps.", "",
        f"Value and success: {config['eval_episodes']} evaluation episodes of each round's policy "
        "(`mtfactors.planning.evaluate`, without exploration bonus; the same episodes every round; their steps are "
        "not counted). *Steps*: environment steps gathered before the round (its model's training data); "
        "*types ARI*: the adjusted Rand index of MT-factors' most frequent type assignment against the true types "
        f"(1: the same grouping). {plural(len(records), 'round')}, {total:.1f} s in all.", "",
        "![Learning curve](curve.png)", "",
        "| round | steps | model | C | lambda | types ARI | value | success | gathered steps | gather success "
        "| seconds |",
        "|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for record in records:
        types, ridge = (format_value(record[name], "g", missing="") for name in ("n_components", "ridge"))
        if record.get("alpha") is not None:  # categorical factors: the Dirichlet alpha in the regulariser's column
            ridge = f"alpha {format_value(record['alpha'], 'g')}"
        ari = format_value(record.get("types_ari"), ".2f", missing="")
        lines.append(
            f"| {record['round']} | {record['steps']} | {record['model']} | {types} | "
            f"{ridge} | {ari} | {record['value']:.3f} | {100 * record['success']:.0f}% | "
            f"{record['gathered_steps']} | {100 * record['gather_success']:.0f}% | {record['seconds']:.1f} |")
    lines += ["", "Files: `curve.csv` (every column), `curve.png`, `rounds/round-XXX.npz` (each round's transitions "
              "and record), `config.json` (every setting).", ""]
    return "\n".join(lines)


#: The model settings the report's text names (``config.json`` holds them all).
_SHOWN_FIXED = ("n_components", "ridge", "n_gibbs_samples", "max_iter", "n_init")
