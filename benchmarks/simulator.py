"""Speed of the lake simulator's ``step`` on a batch of 2000 states.

Usage: ``python -m benchmarks.simulator [--batch 2000] [--repeats 50] [--no-write]``

Measures ``LakeCrossing.step`` (validation, noise, the fused numba kernel) and
its parts through public methods only (``transition_with_noise`` with its
checks, ``step_unchecked`` without them, ``dependency``, and the numpy
reference ``transition_with_noise_reference``), on states uniform over the
state space (the paper's training distribution) with 41 factors, and writes
the ``simulator`` section of ``docs/benchmarks.md`` (machine and date
included). Aim: under 20 ms per step of 2000 states.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from mtfactors.envs.lake import LakeCrossing

from ._report import machine, write_section


def best_time(function, repeats):
    """Median and best wall time of ``repeats`` calls, in seconds."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return float(np.median(times)), float(np.min(times))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--no-write", action="store_true", help="print only, do not touch docs/benchmarks.md")
    args = parser.parse_args(argv)

    lake = LakeCrossing()
    rng = np.random.default_rng(0)
    states = lake.sample_uniform(rng, (args.batch,))
    actions = lake.sample_actions(rng, (args.batch,))
    noise = rng.standard_normal(states.shape)
    lake.step(states, actions, rng)  # compile / load the numba kernels
    parts = {
        "step (total)": lambda: lake.step(states, actions, rng),
        "noise draw": lambda: rng.standard_normal(states.shape),
        "transition_with_noise (validation + kernel)": lambda: lake.transition_with_noise(states, actions, noise),
        "step_unchecked (kernel + reward + terminal, no validation)": lambda: lake.step_unchecked(states, actions,
                                                                                                 noise),
        "dependency (validation + scan)": lambda: lake.dependency(states),
        "numpy reference (not used by step)": lambda: lake.transition_with_noise_reference(states, actions, noise),
    }
    results = {name: best_time(function, args.repeats) for name, function in parts.items()}
    median_step = results["step (total)"][0]
    summary = {
        "batch": args.batch,
        "n_factors": lake.n_factors,
        "ms_per_step": round(1000 * median_step, 2),
        "steps_per_second": round(1 / median_step, 1),
        "state_transitions_per_second": round(args.batch / median_step),
    }
    print(json.dumps(summary))
    lines = [
        "## Lake simulator: `LakeCrossing.step` (`benchmarks/simulator.py`)",
        "",
        f"Machine: {machine()}.",
        "",
        f"Batch of {args.batch} states x {lake.n_factors} factors, uniform over the state space; "
        f"median (best) of {args.repeats} calls. Aim: under 20 ms per step.",
        "",
        "| part | median ms | best ms |",
        "|---|---|---|",
    ]
    lines += [f"| {name} | {1000 * med:.2f} | {1000 * best:.2f} |" for name, (med, best) in results.items()]
    lines += [
        "",
        f"`step`: **{summary['steps_per_second']} steps/s** of the whole batch, "
        f"i.e. {summary['state_transitions_per_second']:,} state transitions/s.",
    ]
    if not args.no_write:
        write_section("simulator", "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
