"""``mtfactors collect``: the paper's uniform training data into an ``.npz``."""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ._options import add_domain_option, add_objects_option, sized_domain_option

if TYPE_CHECKING:
    import argparse


def add_parser(subparsers: argparse._SubParsersAction[Any]) -> None:
    parser = subparsers.add_parser(
        "collect",
        help="draw uniform transitions of the lake or another --domain (the paper's training data)",
        description="Draw transitions from states uniform over the lake's state space and uniform actions "
        "(non-episodic, Sec. 5.4) and save them as .npz. A domain that runs its own simulator (highway) "
        "collects episodes of its data policy instead, with a progress bar, in parts kept beside --out "
        "(OUT.parts) until the end: started again with the same arguments it collects only the rest.",
    )
    parser.add_argument("--samples", type=int, required=True, help="number of transitions")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--out", required=True, help="output file (.npz)")
    add_objects_option(parser)
    add_domain_option(parser)
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> None:
    from .._validation import check_int, check_random_state
    from ..data import collect_simulated, collect_uniform
    from ..domain import CollectingDomain, FactoredDomain, check_provides

    start = time.perf_counter()
    # Every option before the (possibly long) collection.
    samples = check_int(args.samples, "--samples", minimum=1)
    rng = check_random_state(args.seed, "--seed")
    if not str(args.out).endswith(".npz"):
        raise ValueError(f"--out must end with .npz, got {args.out!r}")
    domain = sized_domain_option(args, FactoredDomain)
    if callable(getattr(domain, "simulate", None)):  # a domain that runs its own simulator (highway-env)
        # its finished parts beside --out: an interrupted collection started again collects only the rest
        parts = Path(str(args.out) + ".parts")
        data = collect_simulated(samples, rng, domain, progress=True, parts=parts)
        data.save(args.out)
        shutil.rmtree(parts, ignore_errors=True)
    else:
        data = collect_uniform(samples, random_state=rng, domain=check_provides(domain, CollectingDomain, "--domain"))
        data.save(args.out)
    print(json.dumps({"out": args.out, "domain": args.domain, "samples": data.n_samples, "seed": args.seed,
                      "seconds": round(time.perf_counter() - start, 3)}))
