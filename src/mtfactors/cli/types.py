"""``mtfactors types``: the learned object types of an MT-factors model (the paper's Figure 5).

Draws the co-assignment matrix (how often two objects share a type over the
model's ``K`` stored type samples) as a dot plot: objects on both axes, a dot
whose area is proportional to the frequency, no dot where two objects never
shared a type. With ``--data`` whose transitions carry ``object_types``, the
true types are marked along both axes (coloured bars, lines between blocks)
and the adjusted Rand index of the most frequent assignment against them is
printed.

The *most frequent assignment* is the type vector that occurs most often
among the ``K`` samples (the first of them on a tie): a real sample of the
chain, so labels are consistent across objects.
"""

from __future__ import annotations

import json
import os
import time

import numpy as np


def most_frequent_assignment(assignments):
    """The row of ``assignments`` (K, n_objects) that occurs most often (first on a tie)."""
    assignments = np.asarray(assignments)
    if assignments.ndim != 2 or assignments.shape[0] < 1:
        raise ValueError(f"assignments must have shape (K, n_objects) with K >= 1, got {assignments.shape}")
    unique, first, counts = np.unique(assignments, axis=0, return_index=True, return_counts=True)
    best = np.flatnonzero(counts == counts.max())
    return assignments[first[best].min()].copy()


def add_parser(subparsers):
    parser = subparsers.add_parser(
        "types",
        help="draw the co-assignment of objects to types of an MT-factors model (Figure 5); ARI vs true types",
        description="Draw how often two objects share a type in the model's stored type samples (the paper's "
        "Figure 5) into a PNG; with --data carrying object_types, mark the true types and print the adjusted "
        "Rand index of the most frequent assignment against them (one JSON line).",
    )
    parser.add_argument("model", help="an MT-factors model (.npz from `mtfactors fit --method mt`)")
    parser.add_argument("--out", required=True, help="output figure (.png)")
    parser.add_argument("--data", help="transitions (.npz) whose object_types are the true types")
    parser.set_defaults(run=run)


def run(args):
    from ..data import Transitions
    from ..models import MTFactors, load_model

    start = time.perf_counter()
    if not str(args.out).lower().endswith(".png"):
        raise ValueError(f"--out must end with .png, got {args.out!r}")
    model = load_model(args.model)
    if not isinstance(model, MTFactors):
        raise ValueError(f"{args.model}: an ST-factors model has no object types; give an MT-factors model")
    n_objects = model.assignments_.shape[1]
    true_types = None
    if args.data is not None:
        data = Transitions.load(args.data)
        if data.object_types is None:
            raise ValueError(f"{args.data}: the transitions carry no object_types")
        if data.n_factors != n_objects + 1:
            raise ValueError(f"{args.data}: {data.n_factors - 1} objects, the model has {n_objects}")
        true_types = data.object_types[1:]
    assignment = most_frequent_assignment(model.assignments_)
    draw_coassignment(model.coassignment_, args.out, true_types=true_types,
                      title=f"MT-factors, C = {model.n_components}, K = {model.assignments_.shape[0]} samples")
    summary = {"model": args.model, "out": args.out, "n_objects": int(n_objects),
               "n_components": int(model.n_components), "n_type_samples": int(model.assignments_.shape[0]),
               "types_used": int(np.unique(assignment).size), "most_frequent_assignment": assignment.tolist()}
    if true_types is not None:
        from sklearn.metrics import adjusted_rand_score

        summary["adjusted_rand_index"] = float(adjusted_rand_score(true_types, assignment))
        summary["true_types"] = true_types.tolist()
    summary["seconds"] = time.perf_counter() - start
    print(json.dumps(summary))


def draw_coassignment(coassignment, path, true_types=None, title=None):
    """Write the dot plot of a co-assignment matrix (n, n) to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    coassignment = np.asarray(coassignment, dtype=float)
    n = coassignment.shape[0]
    directory = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(directory):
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
            for k in np.flatnonzero(true_types[1:] != true_types[:-1]):
                ax.axhline(k + 1.5, color="0.7", linewidth=0.6)
                ax.axvline(k + 1.5, color="0.7", linewidth=0.6)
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
        fig.savefig(path, dpi=100, bbox_inches="tight")
    finally:
        plt.close(fig)
