"""Speed and memory of the planning code, against its targets (below).

* Fitted-Q at the paper's settings (footnote 5): 500,000 transitions of the
  agent alone, 40 iterations, 15 trees, the leaf size chosen by holdout from
  the default grid. Agent model: ST-factors fitted on 12,000 uniform samples
  (``--agent-model st``, the True-Model's Q-function of footnote 6), or the
  simulator's own no-interaction dynamics (``--agent-model simulator``).
  Also records ``Q(start, .)`` after every iteration: does the Q-function at
  the boat's start see the goal?
* One 100-episode evaluation of the lookahead policy (depth 5, 4 rollouts)
  on the simulator (True-Model) and, when the models are available, with the
  ST-factors model.
* The True-Model on an empty lake (no objects), to separate what the
  objects cost from what the Q-function costs.
* Peak resident memory of the process after each phase.

Targets (2 cores): Fitted-Q < 6 min, one 100-episode lookahead evaluation
< 60 s, peak memory < 4 GB.

Usage::

    python -m benchmarks.planning [--quick] [--out benchmarks/planning.json]

Writes a JSON file (atomically) and prints a markdown summary.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import time

import numpy as np


def peak_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes (a smoke run, not the benchmark)")
    parser.add_argument("--agent-model", choices=("st", "simulator"), default="st")
    parser.add_argument("--frozen", type=int, default=0, help="extra frozen-structure iterations")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="benchmarks/planning.json")
    args = parser.parse_args(argv)

    from mtfactors import LakeCrossing, LakeParams, collect_uniform
    from mtfactors._io import atomic_write_text
    from mtfactors.models import STFactors
    from mtfactors.planning import FittedQ, LookaheadPolicy, RandomPolicy, evaluate

    domain = LakeCrossing()
    data_rng, q_rng, eval_rng = np.random.default_rng(args.seed).spawn(3)
    sizes = dict(n_samples=20_000, n_iterations=5, n_estimators=5) if args.quick else {}
    results = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "quick": args.quick,
        "agent_model": args.agent_model,
    }

    start = time.perf_counter()
    data = collect_uniform(12_000, random_state=data_rng, domain=domain)
    st_model = STFactors(domain, ridge=0.1).fit(data)
    results["st_fit_seconds"] = time.perf_counter() - start
    agent_model = st_model if args.agent_model == "st" else domain

    start = time.perf_counter()
    q = FittedQ(n_frozen_iterations=args.frozen, **sizes, random_state=q_rng).fit(
        agent_model, domain=domain, progress=True,
        monitor=np.asarray(domain.params.boat_start)[None],
    )
    results["fqi"] = {
        "seconds": time.perf_counter() - start,
        "n_samples": q.n_samples, "n_iterations": q.n_iterations, "n_estimators": q.n_estimators,
        "n_frozen_iterations": q.n_frozen_iterations,
        "min_samples_leaf": q.min_samples_leaf_, "validation_mse": q.validation_mse_,
        "n_nodes": q.n_nodes_,
        "iteration_seconds": [h["seconds"] for h in q.history_],
        "q_start": [h["monitor"][0].tolist() for h in q.history_],
        "peak_mb": peak_mb(),
    }

    evaluations = {
        "random": RandomPolicy(domain),
        "true-model": LookaheadPolicy(domain, q, domain=domain),
        "st-lookahead": LookaheadPolicy(st_model, q, domain=domain),
    }
    # The same True-Model on an empty lake (no objects): what the objects cost.
    empty = LakeCrossing(LakeParams(n_objects_per_type=(0,) * domain.n_types))
    evaluations["true-model, empty lake"] = LookaheadPolicy(empty, q, domain=empty)
    results["evaluations"] = {}
    for name, policy in evaluations.items():
        result = evaluate(policy, n_episodes=args.episodes, random_state=eval_rng.spawn(1)[0],
                          domain=empty if "empty" in name else domain, progress=True)
        results["evaluations"][name] = {
            "seconds": result["seconds"], "value": result["value"], "success_rate": result["success_rate"],
            "mean_length": result["mean_length"], "peak_mb": peak_mb(),
            "shore_share": float(np.mean(~result["success"] & (result["lengths"] < result["max_steps"]))),
            "truncated_share": float(np.mean(~result["success"] & (result["lengths"] == result["max_steps"]))),
            "success_mean_length": float(result["lengths"][result["success"]].mean()) if result["success"].any()
            else None,
        }
    results["peak_mb"] = peak_mb()

    atomic_write_text(args.out, json.dumps(results, indent=1))

    fq = results["fqi"]
    print(f"machine: {results['machine']}; {results['date']}")
    print(f"| Fitted-Q ({fq['n_samples']} samples, {fq['n_iterations']}+{fq['n_frozen_iterations']} iterations, "
          f"{fq['n_estimators']} trees, leaf {fq['min_samples_leaf']}) | {fq['seconds']:.1f} s | "
          f"{fq['peak_mb']:.0f} MB |")
    for name, e in results["evaluations"].items():
        print(f"| {args.episodes} episodes, {name} | {e['seconds']:.1f} s | value {e['value']:.3f}, "
              f"success {100 * e['success_rate']:.0f}%, mean length {e['mean_length']:.1f}, "
              f"shore {100 * e['shore_share']:.0f}%, truncated {100 * e['truncated_share']:.0f}% |")
    print(f"peak memory {results['peak_mb']:.0f} MB; Q(start) after the last iteration: "
          f"{np.round(fq['q_start'][-1], 3).tolist()}")


if __name__ == "__main__":
    main()
