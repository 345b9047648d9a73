"""Command-line options shared by the commands that plan: the lookahead's and Fitted-Q's."""

from __future__ import annotations

import argparse


def add_planning_options(parser: argparse.ArgumentParser, *, fqi_samples_help: str) -> None:
    """Add ``--depth``, ``--rollouts``, ``--crn``, ``--noise-scale`` and the ``--fqi-*`` options to ``parser``."""
    parser.add_argument("--depth", type=int, default=5, help="lookahead depth (default 5)")
    parser.add_argument("--rollouts", type=int, default=4, help="rollouts per action (default 4)")
    parser.add_argument("--crn", action="store_true",
                        help="beyond the paper: common random numbers, the same noise for every action compared")
    parser.add_argument("--noise-scale", type=float, default=1.0,
                        help="beyond the paper: the rollouts' noise times this (default 1, the paper; 0: the mean)")
    parser.add_argument("--fqi-samples", type=int, default=500_000,
                        help=fqi_samples_help)
    parser.add_argument("--fqi-iterations", type=int, default=40, help="Fitted-Q iterations (default 40)")
    parser.add_argument("--fqi-frozen", type=int, default=0,
                        help="extra Fitted-Q iterations with frozen tree structures (default 0)")
    parser.add_argument("--fqi-trees", type=int, default=15, help="trees per forest (default 15)")
    parser.add_argument("--fqi-leaf", type=int, nargs="+", default=None,
                        help="leaf size, or several to choose from by holdout (default 1 2 5 10 20 50)")
    parser.add_argument("--fqi-backend", choices=("numba", "sklearn"), default="numba",
                        help="who builds the Extra Trees: this package (numba, default) or scikit-learn")
