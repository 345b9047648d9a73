"""Hartigan's starts on the paper preset's MT fits: the compiled search against the generic one, and ties.

Usage::

    python -m benchmarks.hartigan_starts [--trials 3] [--types-runs 6]

For the first ``--trials`` trials of every size of the paper preset (each an MT selection: the 9 grid points and
the refit, as ``mtfactors reproduce`` fits them) and the first ``--types-runs`` Figure-5 selections, every
Hartigan start is run by the generic and by the compiled search from the same random numbers. Counted: the
starts whose types differ, the largest relative difference of their objectives, the fits in which two or more
starts tie to round-off (within 1e-9 of the best), the fits in which the strict maximum takes another start than
:func:`mtfactors.models.mt_factors.best_start` (the first of the tied ones), and the fits in which that rule, or
the strict maximum, chooses differently on the two searches' objectives. Written to ``benchmarks/hartigan_starts.json``.
"""

from __future__ import annotations

import argparse
import copy
import json
import warnings
from pathlib import Path

import numpy as np

from mtfactors._io import atomic_write_text

OUT = Path(__file__).resolve().parent / "hartigan_starts.json"


def count(trials: int, types_runs: int, preset: str = "paper", sizes: tuple[int, ...] | None = None) -> dict:
    """The counts of the module docstring (the fits run with the generic search's starts, as ``reproduce``)."""
    from mtfactors.experiments.config import resolve_config
    from mtfactors.experiments.jobs import select, trial_data, trial_domain
    from mtfactors.models import MTFactors
    from mtfactors.models.hartigan import HartiganSearch
    from mtfactors.models.mt_factors import best_start, tied_with_best

    config = resolve_config(preset)
    domain = trial_domain(config)
    record = {"fits": 0, "starts": 0, "types_differ": 0, "objective_max_rel": 0.0, "ties": 0,
              "strict_maximum_differs": 0, "compiled_rule_differs": 0, "compiled_strict_maximum_differs": 0}
    seen: list[tuple[tuple[np.ndarray, float], tuple[np.ndarray, float]]] = []

    def both(model, roles, n_objects, rng):
        statistics = [(length, stats) for length, _, stats, _ in roles]
        twin = copy.deepcopy(rng)
        generic = HartiganSearch(model.family_, statistics, n_objects, model.n_components, compiled=False).run(rng)
        compiled = HartiganSearch(model.family_, statistics, n_objects, model.n_components,
                                  compiled=True).run(twin)
        record["starts"] += 1
        record["types_differ"] += int(not np.array_equal(generic[0], compiled[0]))
        record["objective_max_rel"] = max(record["objective_max_rel"],
                                          abs(generic[1] - compiled[1]) / max(abs(generic[1]), 1e-300))
        seen.append((generic, compiled))
        return generic

    analytic = MTFactors._analytic_phase

    def counted(model, fit, rng):
        seen.clear()
        out = analytic(model, fit, rng)
        if seen:
            generic = [g for g, _ in seen]
            compiled = [c for _, c in seen]
            values = [value for _, value in generic]
            record["fits"] += 1
            record["ties"] += int(tied_with_best(values).sum() > 1)
            record["strict_maximum_differs"] += int(best_start(generic) is not generic[int(np.argmax(values))][0])
            chosen = [best_start(generic) is g[0] for g in generic]
            record["compiled_rule_differs"] += int(chosen != [best_start(compiled) is c[0] for c in compiled])
            record["compiled_strict_maximum_differs"] += int(
                int(np.argmax(values)) != int(np.argmax([value for _, value in compiled])))
        return out

    jobs = [("data", "mt-fit", size, trial) for size in (sizes or config["grid"]["sizes"]) for trial in range(trials)]
    jobs += [("types-data", "types-fit", config["types"]["size"], run) for run in range(types_runs)]
    original = MTFactors._hartigan
    MTFactors._hartigan, MTFactors._analytic_phase = both, counted
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for data_stream, fit_stream, size, trial in jobs:
                data = trial_data(config, domain, data_stream, size, trial)
                select(config, data, domain, "mt", size, trial, stream=fit_stream)
                print(data_stream, size, trial, json.dumps(record), flush=True)
    finally:
        MTFactors._hartigan, MTFactors._analytic_phase = original, analytic
    return record


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=3)
    parser.add_argument("--types-runs", type=int, default=6)
    args = parser.parse_args(argv)
    record = count(args.trials, args.types_runs)
    atomic_write_text(OUT, json.dumps({"trials": args.trials, "types_runs": args.types_runs, **record}, indent=1)
                      + "\n")


if __name__ == "__main__":
    main()
