"""Command-line options shared by several commands: the task (``--domain``), the lookahead's and Fitted-Q's."""

from __future__ import annotations

import argparse
import importlib
from typing import Any

DOMAIN_HELP = ("the task: lake (the paper's), beads (docs/own-domain.md), or package.module:factory, a function "
               "of no arguments that returns your own domain (the protocols of mtfactors.domain)")


def add_domain_option(parser: argparse.ArgumentParser, *, default: str | None = "lake", where: str = "") -> None:
    """Add ``--domain`` to ``parser`` (default ``default``; None: the domain recorded in the input file)."""
    shown = f"default {default}" if default is not None else f"default: the one recorded in {where}"
    parser.add_argument("--domain", default=default, help=f"{DOMAIN_HELP} ({shown})")


def domain_from_option(spec: str | None, protocol: type, *, data: Any = None, path: Any = None) -> Any:
    """The domain of ``--domain spec``: a known domain by name, or ``package.module:factory()``.

    With ``data`` (transitions read from ``path``): ``spec`` None means the
    domain the file records (rebuilt by name; the lake for a file that
    records none), and a given domain must be the one the file records.

    Raises
    ------
    ValueError
        If ``spec`` names no known domain and cannot be imported.
    TypeError
        If the factory's domain lacks a member of ``protocol``.
    """
    import json

    from ..domain import KNOWN_DOMAINS, check_provides, domain_from_config, resolve_domain

    if data is not None:
        recorded = data.domain
        if spec is None:
            if recorded is None:
                return resolve_domain(None)
            if recorded.get("domain") not in KNOWN_DOMAINS:
                raise ValueError(f"{path}: its domain {recorded.get('domain')!r} is not one of "
                                 f"{sorted(KNOWN_DOMAINS)}; pass --domain package.module:factory")
            return domain_from_config(recorded, source=str(path))
        given = domain_from_option(spec, protocol)
        config = getattr(given, "to_config", None)
        if recorded is not None and callable(config) and json.loads(json.dumps(config())) != recorded:
            raise ValueError(f"{path}: its transitions come from another domain than --domain gives "
                             f"({recorded.get('domain')!r} with other settings); pass the domain they come from")
        return given
    if spec is None:
        raise ValueError("--domain: expected a domain, got none")
    if spec in KNOWN_DOMAINS:
        return KNOWN_DOMAINS[spec]()
    module, colon, name = spec.partition(":")
    if not colon or not module or not name:
        raise ValueError(f"--domain must be one of {', '.join(sorted(KNOWN_DOMAINS))} or package.module:factory, "
                         f"got {spec!r}")
    try:
        factory = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as error:
        raise ValueError(f"--domain {spec}: cannot import {name!r} from {module!r} ({error})") from error
    if not callable(factory):
        raise TypeError(f"--domain {spec}: {name} is not callable")
    return check_provides(factory(), protocol, f"--domain {spec}")


def check_planning_options(args: argparse.Namespace) -> None:
    """The options of :func:`add_planning_options`, checked before any work and named as on the command line."""
    import math

    minimums = (("--depth", args.depth, 0), ("--rollouts", args.rollouts, 1), ("--fqi-samples", args.fqi_samples, 2),
                ("--fqi-iterations", args.fqi_iterations, 1), ("--fqi-frozen", args.fqi_frozen, 0),
                ("--fqi-trees", args.fqi_trees, 1), *(("--fqi-leaf", leaf, 1) for leaf in args.fqi_leaf or ()))
    for option, value, minimum in minimums:
        if value < minimum:
            raise ValueError(f"{option} must be >= {minimum}, got {value}")
    if not (math.isfinite(args.noise_scale) and args.noise_scale >= 0):  # also refuses nan
        raise ValueError(f"--noise-scale must be a number >= 0 (finite), got {args.noise_scale}")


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
