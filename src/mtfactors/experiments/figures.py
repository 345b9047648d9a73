"""The figures: Figures 3 and 4 (value and success against the training size) and Figure 5 (co-assignment).

Every figure is written atomically (a temporary file, then a rename), so an
interrupted run never leaves half a PNG.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .._io import plural, save_figure
from .._validation import StrPath

LABELS = {
    "mt": "MT-factors", "st": "ST-factors", "plain-fqi": "Plain Fitted-Q",
    "true-model": "True-Model", "random": "Random",
}


def plot_curves(summary: Sequence[Mapping[str, Any]], column: str, ylabel: str, title: str, path: StrPath) -> None:
    """Mean and standard deviation over trials against sample size, as Figures 3 and 4.

    Random and True-Model (not in the paper's figures) are horizontal levels
    in their own colours, drawn above the curves so that a level on a curve
    stays visible; the legend sits beside the axes and says what the error
    bars are.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(6.8, 3.6))
    markers = {"mt": "o", "st": "s", "plain-fqi": "^"}
    trials = sorted({int(r["trials"]) for r in summary if r["method"] in markers and "trials" in r})
    for method in ("mt", "st", "plain-fqi"):
        rows = [r for r in summary if r["method"] == method]
        if rows:
            sizes = [r["size"] for r in rows]
            means = [r[f"{column}_mean"] for r in rows]
            stds = [0.0 if math.isnan(r[f"{column}_std"]) else r[f"{column}_std"] for r in rows]
            axes.errorbar(sizes, means, yerr=stds, marker=markers[method], capsize=3, label=LABELS[method])
    for method, style, colour in (("true-model", "--", "black"), ("random", ":", "tab:red")):
        rows = [r for r in summary if r["method"] == method]
        if rows:
            axes.axhline(rows[0][f"{column}_mean"], color=colour, linestyle=style, linewidth=1.4, zorder=5,
                         label=f"{LABELS[method]} ({rows[0][f'{column}_mean']:.2f})")
    axes.set_xlabel("training samples")
    axes.set_ylabel(ylabel)
    axes.set_title(title)
    axes.grid(alpha=0.3)
    over = plural(trials[0], "trial") if len(trials) == 1 else "the trials"
    axes.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0,
                title=f"mean ± std over {over}", title_fontsize=8)
    try:
        save_figure(figure, path)
    finally:
        plt.close(figure)


def plot_coassignment(coassignment: ArrayLike, path: StrPath, *, true_types: ArrayLike | None = None,
                      title: str | None = None) -> None:
    """Figure 5: how often two objects share a type, as a dot plot written to ``path`` (PNG).

    Objects on both axes; a dot whose area and colour are the frequency, no
    dot where two objects never shared a type. With ``true_types`` the true
    types are marked along both axes (coloured bars, lines between blocks).

    Parameters
    ----------
    coassignment : array of shape (n_objects, n_objects)
        Frequencies in [0, 1] (:attr:`MTFactors.coassignment_`, or the average
        over runs).
    path : str or path
    true_types : int array of shape (n_objects,), optional
        Types numbered from 1, objects of a type in one block.
    title : str, optional
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    coassignment = np.asarray(coassignment, dtype=float)
    if coassignment.ndim != 2 or coassignment.shape[0] != coassignment.shape[1]:
        raise ValueError(f"coassignment must be a square matrix (n, n), got shape {coassignment.shape}")
    n = coassignment.shape[0]
    directory = Path(path).resolve().parent
    if not directory.is_dir():
        raise OSError(f"cannot write {path}: no directory {directory}")
    size = min(12.0, 3.0 + 0.18 * n)
    fig, ax = plt.subplots(figsize=(size + 1.0, size))
    try:
        i, j = np.nonzero(coassignment > 0)
        frequency = coassignment[i, j]
        cell = (0.9 * 72 * size * 0.8 / n) ** 2  # area of a full cell in points^2
        dots = ax.scatter(j + 1, i + 1, s=frequency * cell, c=frequency, cmap="viridis", vmin=0, vmax=1,
                          marker="o", linewidths=0)
        fig.colorbar(dots, ax=ax, fraction=0.04, pad=0.02, label="frequency of sharing a type")
        if true_types is not None:
            true_types = np.asarray(true_types)
            colours = plt.get_cmap("tab10")
            for k in range(n):
                colour = colours((int(true_types[k]) - 1) % 10)
                ax.add_patch(plt.Rectangle((k + 0.5, 0.0), 1.0, 0.45, color=colour, clip_on=False))
                ax.add_patch(plt.Rectangle((0.0, k + 0.5), 0.45, 1.0, color=colour, clip_on=False))
            for edge in np.flatnonzero(true_types[1:] != true_types[:-1]):
                ax.axhline(edge + 1.5, color="0.7", linewidth=0.6)
                ax.axvline(edge + 1.5, color="0.7", linewidth=0.6)
            import matplotlib.patches as mpatches

            keys: list[Any] = [mpatches.Patch(color=colours((int(t) - 1) % 10), label=f"true type {int(t)}")
                               for t in np.unique(true_types)]
            keys.append(plt.Line2D([], [], color="0.7", linewidth=0.6, label="between true types"))
            ax.legend(handles=keys, fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.07), ncol=len(keys),
                      frameon=False)
            ax.set_xlabel("object (bar: true type)")
            ax.set_ylabel("object (bar: true type)")
        else:
            ax.set_xlabel("object")
            ax.set_ylabel("object")
        ax.set_xlim(0.0, n + 0.5)
        ax.set_ylim(n + 0.5, 0.0)
        ax.set_aspect("equal")
        step = max(1, n // 20)
        ticks = np.arange(1, n + 1, step)
        ax.set_xticks(ticks)
        ax.set_yticks(ticks)
        if title:
            ax.set_title(title)
        save_figure(fig, path)
    finally:
        plt.close(fig)
