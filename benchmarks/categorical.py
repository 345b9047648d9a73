"""The categorical (multinomial) factor family: its speed, and MT- against ST-factors on the herding domain.

Usage::

    python -m benchmarks.categorical [--seeds 5] [--no-write]

1. **Speed.** One categorical MT-factors fit (C = 4, the default settings:
   ``n_init=3``, ``n_gibbs_samples=10``, ``max_iter=30``, ``alpha=2``) of 40
   sheep (``Herding(n_objects_per_type=(10, 10, 10, 10), n_cells=80)``: the
   default density) on 20,000 uniform transitions, after a first call has
   compiled and warmed everything; the median of ``--seeds`` fits, with the
   share of the domain's ``g_f(s)`` in it, and an ST fit beside.
2. **Accuracy.** On the default herding domain (20 sheep, 4 types), for N in
   {10, 30, 100, 400} uniform transitions (N rows per sheep) and ``--seeds``
   data sets: the held-out log-likelihood of 2,000 transitions (the learned
   headings; the positions are the domain's rule) of MT-factors (C = 4),
   MT-factors with the paper's analytic start (``analytic_rows="paper"``),
   ST-factors with the pooled prior (the default) and with the uniform one
   (the paper-like estimator), and of the true tables; the ARI of MT's types.
3. **Mixed factors.** The noisy beads (``noise_std=1``, where their real
   numbers hardly tell the types apart at small N) with their discrete mood
   (``mood=True``): the ARI of MT-factors' types (C = 2, both with every
   row of an object in the start, ``analytic_rows="all"``) with and without
   the mood, at N = 10, 20 and 40, ``--seeds`` data sets.

Writes ``benchmarks/categorical/results.json`` and the ``categorical``
section of ``docs/benchmarks.md`` (``--no-write``: neither).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
import warnings
from pathlib import Path

import numpy as np
from sklearn.exceptions import ConvergenceWarning

from mtfactors import Transitions, collect_uniform
from mtfactors._io import atomic_write_text
from mtfactors.envs import BeadsOnAWire, Herding
from mtfactors.models import MTFactors, STFactors, most_frequent_assignment, type_recovery

from ._report import machine, write_section

OUT = Path(__file__).resolve().parent / "categorical"
SIZES = (10, 30, 100, 400)
MOOD_SIZES = (10, 20, 40)


def _quiet_fit(model, data):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return model.fit(data)


def speed(seeds):
    domain = Herding(n_objects_per_type=(10, 10, 10, 10), n_cells=80)
    data = collect_uniform(20000, random_state=0, domain=domain)
    _quiet_fit(MTFactors(domain, random_state=0), collect_uniform(500, random_state=1, domain=domain))
    fits, recovered = [], []
    for seed in range(seeds):
        start = time.perf_counter()
        model = _quiet_fit(MTFactors(domain, random_state=seed), data)
        fits.append(time.perf_counter() - start)
        recovered.append(type_recovery(most_frequent_assignment(model.assignments_), domain.object_types))
    start = time.perf_counter()
    domain.dependency(data.states)
    dependency = time.perf_counter() - start
    start = time.perf_counter()
    STFactors(domain).fit(data)
    st = time.perf_counter() - start
    return {"n_objects": 40, "n_samples": 20000, "mt_seconds": fits, "mt_median": statistics.median(fits),
            "dependency_seconds": dependency, "st_seconds": st, "ari": recovered}


def true_log_likelihood(domain, data):
    """The held-out log-likelihood of the learned numbers (the headings) under the true tables."""
    probabilities = domain.next_heading_probabilities(data.states, data.actions)
    value = data.next_states[..., 1].astype(int)
    return float(np.log(np.take_along_axis(probabilities, value[..., None], -1)).sum())


def accuracy(seeds):
    domain = Herding()
    rows = []
    for n in SIZES:
        for seed in range(seeds):
            train = collect_uniform(n, random_state=seed, domain=domain)
            test = collect_uniform(2000, random_state=1000 + seed, domain=domain)
            mt = _quiet_fit(MTFactors(domain, random_state=seed), train)
            paper = _quiet_fit(MTFactors(domain, analytic_rows="paper", random_state=seed), train)
            row = {"n": n, "seed": seed, "mt": float(mt.log_likelihood(test).sum()),
                   "mt_paper_start": float(paper.log_likelihood(test).sum()),
                   "st_pooled": float(STFactors(domain).fit(train).log_likelihood(test).sum()),
                   "st_uniform": float(STFactors(domain, prior="uniform").fit(train).log_likelihood(test).sum()),
                   "true": true_log_likelihood(domain, test),
                   "ari": type_recovery(most_frequent_assignment(mt.assignments_), domain.object_types),
                   "ari_paper_start": type_recovery(most_frequent_assignment(paper.assignments_),
                                                    domain.object_types)}
            rows.append(row)
            print(f"herding N={n} seed {seed}: MT {row['mt']:.0f} (ARI {row['ari']:.2f}), ST {row['st_pooled']:.0f}")
    return rows


def mixed(seeds):
    plain, moody = BeadsOnAWire(noise_std=1.0), BeadsOnAWire(noise_std=1.0, mood=True)
    rows = []
    for n in MOOD_SIZES:
        for seed in range(seeds):
            train = collect_uniform(n, random_state=seed, domain=moody)
            real = Transitions(train.states[..., :3], train.actions, train.next_states[..., :3],
                               object_types=train.object_types, domain=plain.to_config())
            out = {"n": n, "seed": seed}
            for name, domain, data in (("without_mood", plain, real), ("with_mood", moody, train)):
                model = _quiet_fit(MTFactors(domain, n_components=2, analytic_rows="all", random_state=seed), data)
                out[name] = type_recovery(most_frequent_assignment(model.assignments_), domain.object_types)
            rows.append(out)
            print(f"beads N={n} seed {seed}: ARI without mood {out['without_mood']:.2f}, with {out['with_mood']:.2f}")
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--no-write", action="store_true", help="write neither the JSON nor docs/")
    args = parser.parse_args(argv)
    record = {"speed": speed(args.seeds), "accuracy": accuracy(args.seeds), "mixed": mixed(args.seeds),
              "machine": machine()}
    s = record["speed"]
    print(f"categorical MT fit, 40 objects, 20,000 transitions: median {s['mt_median']:.2f} s "
          f"(g_f(s) {s['dependency_seconds']:.2f} s), ST {s['st_seconds']:.2f} s")
    if not args.no_write:
        atomic_write_text(OUT / "results.json", json.dumps(record, indent=1) + "\n")
        write_section("categorical", render(record))


def render(record):
    """The ``categorical`` section of ``docs/benchmarks.md``."""
    s = record["speed"]
    lines = ["## The categorical factor family (`benchmarks/categorical.py`)", "",
             f"**Speed.** One categorical MT-factors fit (C = 4, default settings) of 40 objects on 20,000 uniform "
             f"herding transitions, after a first call: median {s['mt_median']:.2f} s over "
             f"{len(s['mt_seconds'])} fits ({', '.join(f'{t:.2f}' for t in s['mt_seconds'])} s; the domain's "
             f"g_f(s) alone {s['dependency_seconds']:.2f} s of it), types recovered with ARI "
             f"{', '.join(f'{a:.2f}' for a in s['ari'])}; an ST fit {s['st_seconds']:.2f} s. Goal: at most 1 s.", "",
             "**Accuracy** (the default herding domain: 20 sheep of 4 types; N uniform transitions = N rows per sheep; "
             "held-out log-likelihood of 2,000 transitions, mean over the seeds; ARI of MT's most frequent types):", "",
             "| N | MT | MT, paper's start | ST, pooled prior | ST, uniform prior | true tables | ARI MT | ARI paper's "
             "start |", "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for n in SIZES:
        rows = [r for r in record["accuracy"] if r["n"] == n]
        mean = {key: float(np.mean([r[key] for r in rows])) for key in rows[0] if key not in ("n", "seed")}
        lines.append(f"| {n} | {mean['mt']:.0f} | {mean['mt_paper_start']:.0f} | {mean['st_pooled']:.0f} | "
                     f"{mean['st_uniform']:.0f} | {mean['true']:.0f} | {mean['ari']:.2f} | "
                     f"{mean['ari_paper_start']:.2f} |")
    lines += ["", "**Mixed factors** (the beads with `noise_std=1` and their discrete mood: MT-factors, C = 2, every "
              "row of an object in the start; ARI of the types, mean over the seeds):", "",
              "| N | without the mood | with the mood |", "|---:|---:|---:|"]
    for n in MOOD_SIZES:
        rows = [r for r in record["mixed"] if r["n"] == n]
        lines.append(f"| {n} | {np.mean([r['without_mood'] for r in rows]):.2f} | "
                     f"{np.mean([r['with_mood'] for r in rows]):.2f} |")
    lines += ["", f"Machine: {record['machine']}."]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
