"""Command-line options shared by several commands: the task (``--domain``), the lookahead's and Fitted-Q's.

The options become the library's objects here (:func:`fitted_q_option`,
:func:`lookahead_option`), checked by the classes they belong to; a class's
message names its parameter, which :func:`~mtfactors._validation.parameters_named`
turns into the option (``n_samples`` -> ``--fqi-samples``).
"""

from __future__ import annotations

import argparse
import importlib
from typing import Any

DOMAIN_HELP = ("the task: lake (the paper's), beads (docs/own-domain.md), herding (discrete states, docs/discrete.md), "
               "poker or kuhn (a population of opponents, docs/poker.md), highway (motorway traffic of highway-env, "
               "the extra mtfactors[highway], docs/highway.md), "
               "or package.module:factory, a function of no arguments that returns your own domain (the protocols of "
               "mtfactors.domain)")


def add_domain_option(parser: argparse.ArgumentParser, *, default: str | None = "lake", where: str = "") -> None:
    """Add ``--domain`` to ``parser`` (default ``default``; None: the domain recorded in the input file)."""
    shown = f"default {default}" if default is not None else f"default: the one recorded in {where}"
    parser.add_argument("--domain", default=default, help=f"{DOMAIN_HELP} ({shown})")


def add_objects_option(parser: argparse.ArgumentParser) -> None:
    """Add ``--objects-per-type K``: the lake with K objects of each type at the paper's density."""
    parser.add_argument("--objects-per-type", type=int, default=None, metavar="K",
                        help="the lake with K objects of each of its 4 types at the paper's density (its side "
                        "200 sqrt(4K / 40); LakeParams.with_density); default the paper's 10")


def sized_domain_option(args: argparse.Namespace, protocol: type) -> Any:
    """The domain of ``--domain`` and ``--objects-per-type`` (:func:`add_objects_option`)."""
    if args.objects_per_type is None:
        return domain_from_option(args.domain, protocol)
    if args.domain != "lake":
        raise ValueError(f"--objects-per-type is for the lake, got --domain {args.domain}")
    from .._validation import check_int
    from ..envs import LakeCrossing
    from ..envs.lake import LakeParams

    per_type = check_int(args.objects_per_type, "--objects-per-type", minimum=1)
    return LakeCrossing(LakeParams.with_density((per_type,) * 4))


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

    from ..domain import check_provides
    from ..envs import KNOWN_DOMAINS, domain_from_config, resolve_domain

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


#: The option of each parameter of :class:`~mtfactors.planning.FittedQ` that the commands set.
FITTED_Q_OPTIONS = {"n_samples": "--fqi-samples", "n_iterations": "--fqi-iterations", "n_estimators": "--fqi-trees",
                    "min_samples_leaf": "--fqi-leaf", "n_frozen_iterations": "--fqi-frozen",
                    "backend": "--fqi-backend"}
#: The option of each field of :class:`~mtfactors.planning.LookaheadSettings`.
LOOKAHEAD_OPTIONS = {"depth": "--depth", "n_rollouts": "--rollouts", "common_random_numbers": "--crn",
                     "noise_scale": "--noise-scale", "bonus": "--bonus", "bonus_beta": "--beta"}
#: The option of each parameter of MT- and ST-factors that the commands set.
MODEL_OPTIONS = {"n_components": "--components", "ridge": "--ridge", "n_gibbs_samples": "--gibbs-samples",
                 "max_iter": "--max-iter", "n_init": "--n-init", "extra_features": "--extra-features",
                 "alpha": "--alpha", "prior": "--prior", "random_state": "--seed"}


def fitted_q_option(args: argparse.Namespace) -> Any:
    """The unfitted :class:`~mtfactors.planning.FittedQ` of the ``--fqi-*`` options, checked by the class before
    any work (its messages name the options)."""
    from .._validation import parameters_named
    from ..planning import DEFAULT_LEAF_GRID, FittedQ

    template = FittedQ(n_samples=args.fqi_samples, n_iterations=args.fqi_iterations, n_estimators=args.fqi_trees,
                       min_samples_leaf=DEFAULT_LEAF_GRID if args.fqi_leaf is None else tuple(args.fqi_leaf),
                       n_frozen_iterations=args.fqi_frozen, backend=args.fqi_backend)
    with parameters_named(FITTED_Q_OPTIONS):
        template.check_params()
    return template


def lookahead_option(args: argparse.Namespace) -> Any:
    """The :class:`~mtfactors.planning.LookaheadSettings` of ``--depth``, ``--rollouts``, ``--crn``,
    ``--noise-scale`` (and, where the command has them, ``--bonus`` and ``--beta``), checked by the class."""
    from .._validation import parameters_named
    from ..planning import LookaheadSettings

    bonus = getattr(args, "bonus", "none")
    with parameters_named(LOOKAHEAD_OPTIONS):
        return LookaheadSettings(depth=args.depth, n_rollouts=args.rollouts, common_random_numbers=args.crn,
                                 noise_scale=args.noise_scale, bonus=None if bonus == "none" else bonus,
                                 bonus_beta=getattr(args, "beta", None))


def add_planning_options(parser: argparse.ArgumentParser, *, fqi_samples_help: str) -> None:
    """Add ``--depth``, ``--rollouts``, ``--crn``, ``--noise-scale`` and the ``--fqi-*`` options to ``parser``;
    their defaults are those of :class:`~mtfactors.planning.LookaheadSettings` and
    :class:`~mtfactors.planning.FittedQ`. ``fqi_samples_help`` ends with ``{default}`` filled in."""
    from ..planning import BACKENDS, DEFAULT_LEAF_GRID, FittedQ, LookaheadSettings

    look, fq = LookaheadSettings(), FittedQ()
    parser.add_argument("--depth", type=int, default=look.depth, help=f"lookahead depth (default {look.depth})")
    parser.add_argument("--rollouts", type=int, default=look.n_rollouts,
                        help=f"rollouts per action (default {look.n_rollouts})")
    parser.add_argument("--crn", action="store_true",
                        help="beyond the paper: common random numbers, the same noise for every action compared")
    parser.add_argument("--noise-scale", type=float, default=look.noise_scale,
                        help=f"beyond the paper: the rollouts' noise times this (default {look.noise_scale:g}, the "
                        "paper; 0: the mean)")
    parser.add_argument("--fqi-samples", type=int, default=fq.n_samples,
                        help=fqi_samples_help.format(default=fq.n_samples))
    parser.add_argument("--fqi-iterations", type=int, default=fq.n_iterations,
                        help=f"Fitted-Q iterations (default {fq.n_iterations})")
    parser.add_argument("--fqi-frozen", type=int, default=fq.n_frozen_iterations,
                        help="extra Fitted-Q iterations with frozen tree structures "
                        f"(default {fq.n_frozen_iterations})")
    parser.add_argument("--fqi-trees", type=int, default=fq.n_estimators,
                        help=f"trees per forest (default {fq.n_estimators})")
    parser.add_argument("--fqi-leaf", type=int, nargs="+", default=None,
                        help="leaf size, or several to choose from by holdout (default "
                        f"{' '.join(str(leaf) for leaf in DEFAULT_LEAF_GRID)})")
    parser.add_argument("--fqi-backend", choices=BACKENDS, default=fq.backend,
                        help=f"who builds the Extra Trees: this package (numba) or scikit-learn (default {fq.backend})")
