"""Why the True-Model's value is 1.50, not the paper's 1.8: its planner's settings one at a time.

For each trial, the Q-function of the paper grid's 12,000-sample trial job
(the same data, agent model and Fitted-Q seeds) and the grid's evaluation
seeds; then the True-Model (the lookahead on the simulator) with: the
paper's settings (depth 5, 4 rollouts: the grid's number), common random
numbers, the rollouts on the simulator's mean (noise off), half the noise in
the rollouts, depth 3 and 10, 1 and 16 rollouts, and the greedy policy of the
Q-function (depth 0). Every variant plays the same 100 episodes per trial.
Each trial is one unit, written atomically to
``benchmarks/true_model/t{trial}.json``; a rerun skips finished units.
``--render`` writes the section "true-model-study" of ``docs/benchmarks.md``.

Usage::

    python -m benchmarks.true_model [--trials 3] [--render]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from ._report import machine, write_section

HERE = Path(__file__).resolve().parent
OUT = HERE / "true_model"

SIZE = 12000
#: name -> LookaheadPolicy settings (depth, n_rollouts, common_random_numbers, noise_scale)
VARIANTS = {
    "paper (depth 5, 4 rollouts)": (5, 4, False, 1.0),
    "common random numbers": (5, 4, True, 1.0),
    "noise off in the rollouts": (5, 4, False, 0.0),
    "half the noise in the rollouts": (5, 4, False, 0.5),
    "depth 3": (3, 4, False, 1.0),
    "depth 10": (10, 4, False, 1.0),
    "1 rollout": (5, 1, False, 1.0),
    "16 rollouts": (5, 16, False, 1.0),
    "greedy on the Q-function (depth 0)": (0, 1, False, 1.0),
}


def run_unit(trial, preset="paper"):
    from mtfactors.experiments import resolve_config
    from mtfactors.experiments.jobs import evaluate_policy, fit_q_function, select, trial_data, trial_domain
    from mtfactors.planning import LookaheadPolicy

    config = resolve_config(preset)
    domain = trial_domain(config)
    out = {"trial": trial, "size": SIZE, "machine": machine(), "rows": []}
    start = time.perf_counter()
    data = trial_data(config, domain, "data", SIZE, trial)
    agent_model = select(config, data, domain, "st", SIZE, trial, stream="st-fit")
    q_function = fit_q_function(config, agent_model, domain, SIZE, trial, 1)
    out["q_seconds"] = time.perf_counter() - start
    for name, (depth, rollouts, crn, noise) in VARIANTS.items():
        t = time.perf_counter()
        policy = LookaheadPolicy(domain, q_function, depth=depth, n_rollouts=rollouts, domain=domain,
                                 common_random_numbers=crn, noise_scale=noise)
        result = evaluate_policy(config, policy, domain, "true-model", SIZE, trial)
        success = np.asarray(result["success"], dtype=bool)
        lengths = np.asarray(result["lengths"], dtype=float)
        out["rows"].append({"variant": name, "value": float(np.mean(result["returns"])),
                            "success": float(success.mean()),
                            "success_mean_length": float(lengths[success].mean()) if success.any() else None,
                            "seconds": time.perf_counter() - t})
        print(f"t{trial} {name}: value {out['rows'][-1]['value']:.3f} success {success.mean():.2f} "
              f"length {out['rows'][-1]['success_mean_length']}", flush=True)
    return out


def render(out=OUT):
    units = [json.loads(p.read_text()) for p in sorted(Path(out).glob("t*.json"))]
    if not units:
        raise ValueError(f"{out}: no results yet; run the script first")
    lines = [
        "## The True-Model's settings one at a time (`benchmarks/true_model.py`)",
        "",
        f"Machine: {units[0]['machine']}. The Q-function of each of {len(units)} trials of the paper grid at "
        f"{SIZE} samples (same seeds as the grid, so the first row is the grid's True-Model), 100 episodes per "
        "variant with the grid's evaluation seeds; mean ± std over the trials.",
        "",
        "| Variant | Value | Success | Mean length of successful episodes |",
        "|---|---|---|---:|",
    ]
    for name in VARIANTS:
        rows = [r for u in units for r in u["rows"] if r["variant"] == name]
        if not rows:
            continue
        value = np.array([r["value"] for r in rows])
        success = np.array([r["success"] for r in rows])
        lengths = [r["success_mean_length"] for r in rows if r["success_mean_length"] is not None]
        std = lambda a: a.std(ddof=1) if a.size > 1 else float("nan")  # noqa: E731
        lines.append(f"| {name} | {value.mean():.3f} ± {std(value):.3f} | {100 * success.mean():.1f}% ± "
                     f"{100 * std(success):.1f} | {f'{np.mean(lengths):.1f}' if lengths else '-'} |")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=3)
    parser.add_argument("--out", default=str(OUT))
    parser.add_argument("--render", action="store_true")
    args = parser.parse_args(argv)
    if args.render:
        text = render(args.out)
        print(text)
        write_section("true-model-study", text)
        return
    from mtfactors._io import atomic_write_text

    Path(args.out).mkdir(parents=True, exist_ok=True)
    for trial in range(args.trials):
        path = Path(args.out) / f"t{trial:03d}.json"
        if not path.exists():
            atomic_write_text(path, json.dumps(run_unit(trial), indent=1))


if __name__ == "__main__":
    main()
