"""``mtfactors collect``: the paper's uniform training data into an ``.npz``."""

from __future__ import annotations

import json
import time
from typing import TYPE_CHECKING, Any

from ._options import add_domain_option, domain_from_option

if TYPE_CHECKING:
    import argparse


def add_parser(subparsers: argparse._SubParsersAction[Any]) -> None:
    parser = subparsers.add_parser(
        "collect",
        help="draw uniform transitions of the lake or another --domain (the paper's training data)",
        description="Draw transitions from states uniform over the lake's state space and uniform actions "
        "(non-episodic, Sec. 5.4) and save them as .npz.",
    )
    parser.add_argument("--samples", type=int, required=True, help="number of transitions")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--out", required=True, help="output file (.npz)")
    parser.add_argument("--objects-per-type", type=int, default=None, metavar="K",
                        help="the lake with K objects of each of its 4 types at the paper's density (its side "
                        "200 sqrt(4K / 40); LakeParams.with_density); default the paper's 10")
    add_domain_option(parser)
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> None:
    from .._validation import check_int, check_random_state
    from ..data import collect_uniform
    from ..domain import CollectingDomain

    start = time.perf_counter()
    # Every option before the (possibly long) collection.
    samples = check_int(args.samples, "--samples", minimum=1)
    rng = check_random_state(args.seed, "--seed")
    if not str(args.out).endswith(".npz"):
        raise ValueError(f"--out must end with .npz, got {args.out!r}")
    if args.objects_per_type is None:
        domain = domain_from_option(args.domain, CollectingDomain)
    else:
        if args.domain != "lake":
            raise ValueError(f"--objects-per-type is for the lake, got --domain {args.domain}")
        from ..envs import LakeCrossing
        from ..envs.lake import LakeParams

        per_type = check_int(args.objects_per_type, "--objects-per-type", minimum=1)
        domain = LakeCrossing(LakeParams.with_density((per_type,) * 4))
    data = collect_uniform(samples, random_state=rng, domain=domain)
    data.save(args.out)
    print(json.dumps({"out": args.out, "domain": args.domain, "samples": data.n_samples, "seed": args.seed,
                      "seconds": round(time.perf_counter() - start, 3)}))
