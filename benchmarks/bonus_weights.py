"""The default weight of each form of the exploration bonus, per domain, by one rule fixed before any result.

Usage::

    python -m benchmarks.bonus_weights [--domain lake beads] [--seed 100] [--episodes 20]

The rule (the online agent's experiment, ``docs/online.md``): ``beta`` makes
the mean summed bonus per simulated step of the lookahead about 1% of the
goal's reward (0.1 reward units for a goal worth 10). It is measured on
MT-factors (C = the domain's number of object types, lambda = 0.1) fitted on
``--episodes`` episodes of the random policy of seed ``--seed`` (a seed no
experiment uses), at the first simulated step of the lookahead from every
state of those episodes, i.e. every state with every action: the mean of
``sum_f u_f`` (the model's ``uncertainty`` of every factor's row), per unit
of ``beta``. The weight is
``0.01 * goal_reward / measured``, rounded to one significant digit; the
domains' ``bonus_weights`` hold it (``LookaheadPolicy(bonus=...)`` without a
``bonus_beta`` takes it).

Writes ``benchmarks/bonus_weights/<domain>.json`` and the ``bonus-weights``
section of ``docs/benchmarks.md`` (``--no-write``: only the JSON).
"""

from __future__ import annotations

import argparse
import json
import math
import warnings
from pathlib import Path

import numpy as np

from mtfactors._io import atomic_write_text
from mtfactors.domain import UNCERTAINTY_KINDS
from mtfactors.envs import KNOWN_DOMAINS
from mtfactors.models import MTFactors
from mtfactors.planning import RandomPolicy, evaluate

from ._report import machine, write_section

OUT = Path(__file__).resolve().parent / "bonus_weights"


def measure(domain_name, seed, episodes):
    from sklearn.exceptions import ConvergenceWarning

    domain = KNOWN_DOMAINS[domain_name]()
    gathered = evaluate(RandomPolicy(domain), n_episodes=episodes, max_steps=int(getattr(domain, "max_steps", 200)),
                        random_state=seed, domain=domain, keep_transitions=True)
    data = gathered["transitions"]
    n_types = int(np.max(domain.object_types))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        model = MTFactors(domain, n_components=n_types, ridge=0.1, random_state=seed).fit(data)
    goal = float(getattr(getattr(domain, "params", domain), "goal_reward", 10.0))
    record = {"domain": domain_name, "seed": seed, "episodes": episodes, "transitions": int(data.n_samples),
              "goal_reward": goal, "per_unit_beta": {}, "spread_over_actions": {}, "weights": {}}
    for kind in UNCERTAINTY_KINDS:
        per_action = np.stack([model.uncertainty(data.states, np.full(data.n_samples, action), kind=kind).sum(axis=-1)
                               for action in range(domain.n_actions)], axis=-1)
        per_step = float(per_action.mean())
        weight = 0.01 * goal / per_step
        record["per_unit_beta"][kind] = per_step
        record["spread_over_actions"][kind] = float((per_action.max(axis=-1) - per_action.min(axis=-1)).mean())
        record["weights"][kind] = round(weight, -int(math.floor(math.log10(weight))))
    return record


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--domain", nargs="+", default=sorted(KNOWN_DOMAINS), choices=sorted(KNOWN_DOMAINS))
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--no-write", action="store_true", help="do not touch docs/")
    args = parser.parse_args(argv)
    for name in args.domain:
        record = measure(name, args.seed, args.episodes)
        record["machine"] = machine()
        atomic_write_text(OUT / f"{name}.json", json.dumps(record, indent=1) + "\n")
        shown = ", ".join(f"{kind} {record['per_unit_beta'][kind]:.3g} per unit of beta -> {record['weights'][kind]:g}"
                          for kind in UNCERTAINTY_KINDS)
        print(f"{name} ({record['transitions']} transitions): {shown}")
    if not args.no_write:
        write_section("bonus-weights", render())


def render():
    """The ``bonus-weights`` section of ``docs/benchmarks.md`` from the JSON files."""
    records = [json.loads(path.read_text()) for path in sorted(OUT.glob("*.json"))]
    lines = ["## The exploration bonus's default weights (`benchmarks/bonus_weights.py`)", "",
             "The rule, fixed before any result: `beta` makes the mean summed bonus at the first simulated step of "
             "the lookahead (every state of 20 random episodes of seed 100, every action) 1% of the goal's reward, "
             "for MT-factors (C = the number of object types, lambda = 0.1) fitted on those episodes; rounded to one "
             "significant digit. The domains' `bonus_weights` hold the result.", "",
             "| domain | transitions | goal reward | count: per unit of beta | count: beta | variance: per unit of "
             "beta | variance: beta | variance: spread over the actions |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in records:
        lines.append(f"| {r['domain']} | {r['transitions']} | {r['goal_reward']:g} | {r['per_unit_beta']['count']:.3g} "
                     f"| {r['weights']['count']:g} | {r['per_unit_beta']['variance']:.3g} | "
                     f"{r['weights']['variance']:g} | {r['spread_over_actions']['variance']:.3g} |")
    machines = sorted({r.get("machine", "") for r in records})
    lines += ["", f"Machine: {'; '.join(machines)}. The count form does not depend on the action (a row's tuple is "
              "set by the state): it steers only through the states the rollouts reach."]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
