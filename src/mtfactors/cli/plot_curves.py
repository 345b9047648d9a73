"""``mtfactors plot-curves``: the learning curves of several ``mtfactors learn`` runs in one figure."""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import argparse


def add_parser(subparsers: argparse._SubParsersAction[Any]) -> None:
    parser = subparsers.add_parser(
        "plot-curves",
        help="draw the learning curves of several `mtfactors learn` runs in one figure (PNG)",
        description="Read each run directory of `mtfactors learn` (its finished rounds) and draw the success and "
        "the value of its evaluation episodes against the environment steps gathered, one line per run, into one "
        "PNG. Each line is labelled with its directory and the run's method, bonus and seed.",
    )
    parser.add_argument("runs", nargs="+", metavar="RUN", help="run directories of `mtfactors learn`")
    parser.add_argument("--out", required=True, help="output figure (.png)")
    parser.add_argument("--title", default=None, help="figure title (default: none)")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> None:
    from pathlib import Path

    from ..online import load_run, plot_learning_curves
    from ..online.report import run_label

    if not str(args.out).lower().endswith(".png"):
        raise ValueError(f"--out must end with .png, got {args.out!r}")
    curves = {}
    for directory in args.runs:
        run = load_run(directory)
        if not run["records"]:
            raise ValueError(f"{directory}: no finished round to draw")
        curves[f"{Path(directory).name}: {run_label(run['config'])}"] = run["records"]
    if len(curves) < len(args.runs):
        raise ValueError("the same run directory is given twice")
    plot_learning_curves(curves, args.out, title=args.title)
    print(json.dumps({"out": args.out, "runs": list(curves),
                      "rounds": {label: len(records) for label, records in curves.items()}}))
