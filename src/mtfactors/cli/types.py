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
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from ._options import add_domain_option, domain_from_option

if TYPE_CHECKING:
    import argparse


def add_parser(subparsers: argparse._SubParsersAction[Any]) -> None:
    parser = subparsers.add_parser(
        "types",
        help="draw the co-assignment of objects to types of an MT-factors model (Figure 5); ARI vs true types",
        description="Draw how often two objects share a type in the model's stored type samples (the paper's "
        "Figure 5) into a PNG; with --data carrying object_types, mark the true types and print the adjusted "
        "Rand index of the most frequent assignment against them (one JSON line).",
    )
    parser.add_argument("model", help="an MT-factors model (.npz from `mtfactors fit --method mt`)")
    parser.add_argument("--out", required=True, help="output figure (.png)")
    parser.add_argument("--data", help="transitions (.npz) whose object_types are the true types "
                        "(default: none, no adjusted Rand index)")
    add_domain_option(parser, default=None, where="the model file")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> None:
    from ..data import Transitions
    from ..domain import FactoredDomain
    from ..experiments.figures import plot_coassignment
    from ..models import MTFactors, load_model, most_frequent_assignment, type_recovery

    start = time.perf_counter()
    if not str(args.out).lower().endswith(".png"):
        raise ValueError(f"--out must end with .png, got {args.out!r}")
    domain = domain_from_option(args.domain, FactoredDomain) if args.domain is not None else None
    model = load_model(args.model, domain=domain)
    if not isinstance(model, MTFactors):
        raise ValueError(f"{args.model}: an ST-factors model has no object types; give an MT-factors model")
    n_objects = model.assignments_.shape[1]
    true_types = object_types = None
    if args.data is not None:
        data = Transitions.load(args.data)
        if data.object_types is None:
            raise ValueError(f"{args.data}: the transitions carry no object_types")
        if data.n_factors != n_objects + 1:
            raise ValueError(f"{args.data}: {data.n_factors - 1} objects, the model has {n_objects}")
        object_types = data.object_types
        true_types = object_types[1:]
    assignment = most_frequent_assignment(model.assignments_)
    plot_coassignment(model.coassignment_, args.out, true_types=true_types,
                      title=f"MT-factors, C = {model.n_components}, K = {model.assignments_.shape[0]} samples")
    summary = {"model": args.model, "out": args.out, "n_objects": int(n_objects),
               "n_components": int(model.n_components), "n_type_samples": int(model.assignments_.shape[0]),
               "types_used": int(np.unique(assignment).size), "most_frequent_assignment": assignment.tolist()}
    if object_types is not None and true_types is not None:
        summary["adjusted_rand_index"] = type_recovery(assignment, object_types)
        summary["true_types"] = true_types.tolist()
    summary["seconds"] = time.perf_counter() - start
    print(json.dumps(summary))
