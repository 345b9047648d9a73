"""The calibration of the lake's open interaction strength ``rho``.

The True-Model (the lookahead policy on the simulator itself, Q-function
from 12,000 samples, Sec. 5.4) is run for 3 seeds x 100 episodes on lakes
that differ only in ``rho`` (one number ``r`` between any two different
types, ``LakeParams(rho=r)``). The Q-function is learned once: it is fitted
on transitions of the boat alone from ST-factors' no-interaction model of
the boat (footnote 5), and the rows of the boat alone do not depend on
``rho`` (``collect_uniform`` draws the states before the step), so the same
Q-function serves every ``r``.

The rule the default was chosen by (``docs/lake.md``, "Calibration of rho"):
the largest ``r`` of the sweep at which the True-Model's mean success rate
reaches the paper's 95%.

Usage::

    python -m benchmarks.calibrate_rho [--frozen 0] [--out benchmarks/calibration.json] [--quick]

About 10 minutes for the Fitted-Q at the paper's settings plus 30 s per
100-episode evaluation on 2 idle cores. Writes the JSON atomically after
every evaluation and prints a markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np

RHOS = (1.0, 0.5, 0.2, 0.1, 0.05, 0.02, 0.0)


def write_json(results, path):
    from mtfactors._io import atomic_write_text

    atomic_write_text(path, json.dumps(results, indent=1))


def table(results):
    lines = ["| rho | value (mean; per seed) | success (mean; per seed) | mean length | length of the successful | "
             "shore | truncated |", "|---|---|---|---|---|---|---|"]
    for rho in sorted({run["rho"] for run in results["runs"]}, reverse=True):
        runs = [run for run in results["runs"] if run["rho"] == rho]
        value = [run["value"] for run in runs]
        success = [run["success"] for run in runs]
        successful = [run["success_length"] for run in runs if run["success_length"] is not None]
        successful_length = f"{np.mean(successful):.1f}" if successful else "-"
        lines.append(
            f"| {rho:g} | {np.mean(value):.3f} ({', '.join(f'{v:.2f}' for v in value)}) | "
            f"{100 * np.mean(success):.1f}% ({', '.join(f'{100 * s:.0f}' for s in success)}) | "
            f"{np.mean([run['length'] for run in runs]):.1f} | {successful_length} | "
            f"{100 * np.mean([run['shore'] for run in runs]):.1f}% | "
            f"{100 * np.mean([run['truncated'] for run in runs]):.1f}% |"
        )
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frozen", type=int, default=0, help="extra frozen-structure Fitted-Q iterations")
    parser.add_argument("--rhos", type=float, nargs="+", default=RHOS)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--out", default="benchmarks/calibration.json")
    parser.add_argument("--quick", action="store_true",
                        help="tiny sizes: a smoke run of the script, not the calibration")
    args = parser.parse_args(argv)
    sizes = dict(n_samples=20_000, n_iterations=3, n_estimators=3, min_samples_leaf=5) if args.quick else {}

    from tqdm.auto import tqdm

    from mtfactors import LakeCrossing, LakeParams, collect_uniform
    from mtfactors.models import STFactors
    from mtfactors.planning import FittedQ, LookaheadPolicy, evaluate

    base = LakeCrossing()
    data_rng, q_rng = np.random.default_rng(0).spawn(2)
    data = collect_uniform(12_000, random_state=data_rng, domain=base)
    agent_model = STFactors(base, ridge=1.0).fit(data)
    start = time.perf_counter()
    q = FittedQ(n_frozen_iterations=args.frozen, **sizes, random_state=q_rng).fit(
        agent_model, domain=base, progress=True, monitor=np.asarray(base.params.boat_start)[None]
    )
    results = {
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "command": " ".join(["python", "benchmarks/calibrate_rho.py"] + (argv if argv is not None else sys.argv[1:])),
        "fqi_seconds": time.perf_counter() - start, "leaf": q.min_samples_leaf_, "frozen": args.frozen,
        "q_start": q.history_[-1]["monitor"][0].tolist(), "runs": [],
    }
    bar = tqdm(total=len(args.rhos) * args.seeds, desc="True-Model evaluations", unit="run")
    for rho in args.rhos:
        lake = LakeCrossing(LakeParams(rho=rho))
        for seed in range(args.seeds):
            result = evaluate(LookaheadPolicy(lake, q, domain=lake), n_episodes=args.episodes, random_state=seed,
                              domain=lake)
            success, lengths = result["success"], result["lengths"]
            results["runs"].append({
                "rho": rho, "seed": seed, "value": result["value"], "success": result["success_rate"],
                "length": result["mean_length"],
                "shore": float(np.mean(~success & (lengths < result["max_steps"]))),
                "truncated": float(np.mean(~success & (lengths == result["max_steps"]))),
                "success_length": float(lengths[success].mean()) if success.any() else None,
                "seconds": result["seconds"],
            })
            write_json(results, args.out)
            run = results["runs"][-1]
            bar.update(1)
            bar.write(f"rho {rho:g} seed {seed}: value {run['value']:.3f}, success {100 * run['success']:.0f}%, "
                      f"mean length {run['length']:.1f}")
    bar.close()
    print(f"Fitted-Q: {q.n_iterations} + {args.frozen} iterations, leaf {results['leaf']}, "
          f"{results['fqi_seconds']:.0f} s; "
          f"Q(start, .) = {np.round(results['q_start'], 3).tolist()}")
    print(table(results))


if __name__ == "__main__":
    main()
