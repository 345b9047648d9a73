"""Wall time of ``mtfactors reproduce``: the quick preset end to end, and the
paper preset's jobs measured one by one with an estimate for its whole grid.

Usage::

    python -m benchmarks.reproduce quick [--figure docs/reproduce_quick_value.png] [--no-write]
    python -m benchmarks.reproduce paper [--sizes 1000,12000] [--no-write]

``quick`` runs ``mtfactors reproduce --preset quick`` (default workers: the
CPUs) into a fresh directory and reports its wall time; ``--figure`` copies
its ``fig3_value.png`` (for the README).

``paper`` runs, at the paper's settings (``presets/paper.toml``) and in two
worker processes side by side as a real run would, ``--trials-per-size``
``trial`` jobs at each of ``--sizes`` (the 12000 one also evaluates the
True-Model), two ``types`` jobs (Figure 5) and two ``random`` jobs, and times
each. The time of a ``trial``
job at a size not measured is interpolated linearly in the size between the
measured ones (the Q-function's cost does not depend on the size; model
selection and the lookahead grow with it). The whole grid is then scheduled
longest-first on two workers, as ``reproduce`` submits it, to estimate its
wall time. Each writes its own section of ``docs/benchmarks.md``.
"""

from __future__ import annotations

import argparse
import heapq
import json
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from mtfactors.experiments.backends import execute
from mtfactors.experiments.config import resolve_config
from mtfactors.experiments.grid import job_name, make_jobs

from ._report import machine, write_section


def quick(args):
    out = Path(tempfile.mkdtemp(prefix="mtfactors-quick-")) / "run"
    command = ["mtfactors", "reproduce", "--preset", "quick", "--out", str(out), "--quiet"]
    import resource

    load_before = os.getloadavg()[0]
    start = time.perf_counter()
    subprocess.run(command, check=True)
    seconds = time.perf_counter() - start
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = usage.ru_utime + usage.ru_stime
    load = f"load average {load_before:.1f} before, {os.getloadavg()[0]:.1f} after (2 = both cores busy)"
    config = resolve_config("quick")
    summary = (out / "summary.csv").read_text()
    if args.figure:
        shutil.copyfile(out / "fig3_value.png", args.figure)
    grid = config["grid"]
    body = "\n".join([
        "## `mtfactors reproduce --preset quick` (benchmarks/reproduce.py quick)",
        "",
        f"Machine: {machine()}.",
        "",
        f"Wall time: **{seconds:.0f} s** ({seconds / 60:.1f} min; target < 5 min; {cpu:.0f} CPU s in all, "
        f"i.e. {cpu / max(seconds, 1e-9):.2f} of the cores on average) for {len(make_jobs(config))} jobs "
        f"on {os.cpu_count()} local worker processes: sizes {grid['sizes']}, {grid['trials']} trials, "
        f"{config['evaluation']['episodes']} episodes, Fitted-Q on {config['fitted_q']['n_samples']} samples, "
        f"{config['types']['runs']} Figure-5 runs at {config['types']['size']} samples; {load}.",
        "",
        "Its summary.csv:",
        "",
        "```",
        summary.strip(),
        "```",
    ])
    print(body)
    if not args.no_write:
        write_section("reproduce-quick", body)


def _lpt_makespan(durations, workers):
    """Wall time of running ``durations`` longest first on ``workers`` workers."""
    loads = [0.0] * workers
    for duration in sorted(durations, reverse=True):
        heapq.heapreplace(loads, loads[0] + duration)
    return max(loads)


def paper(args):
    config = resolve_config("paper")
    all_jobs = make_jobs(config)
    sizes = sorted(args.sizes)
    per_size = args.trials_per_size
    measured = [job for job in all_jobs if job["kind"] == "trial" and job["size"] in sizes and job["trial"] < per_size]
    measured += [job for job in all_jobs if job["kind"] in ("types", "random") and job["trial"] < 2]
    print(f"running {len(measured)} paper jobs on 2 workers: {[job_name(j) for j in measured]}", flush=True)
    results = {}
    load_before = os.getloadavg()[0]
    start = time.perf_counter()
    for job, result in execute(measured, config, 2, None):
        results[job_name(job)] = result
        print(f"{job_name(job)}: {result['seconds']:.1f} s  {json.dumps(result['rows'])[:300]}", flush=True)
    wall = time.perf_counter() - start
    if args.save:
        Path(args.save).write_text(json.dumps(
            {name: {k: v for k, v in result.items() if k != "arrays"} for name, result in results.items()}, indent=1))
    load = f"load average {load_before:.1f} before, {os.getloadavg()[0]:.1f} after (2 = both cores busy)"

    def mean_of(kind, size=None, without_true_model=False):
        """Mean CPU seconds of the measured jobs of a kind (and size): the
        machine is shared, so CPU time, not wall time, is what transfers to
        an idle 2-core run (each job is single-threaded there)."""
        values = []
        for job in measured:
            if job["kind"] == kind and (size is None or job["size"] == size):
                result = results[job_name(job)]
                seconds = result["cpu_seconds"]
                if without_true_model:
                    share = result["cpu_seconds"] / result["seconds"]
                    seconds -= share * sum(r["seconds"] for r in result["rows"] if r["method"] == "true-model")
                values.append(seconds)
        return float(np.mean(values))

    true_model_size = config["grid"]["true_model_size"]
    trial_times = {s: mean_of("trial", s, without_true_model=True) for s in sizes}
    true_model_extra = (mean_of("trial", true_model_size) - trial_times[true_model_size]
                        if true_model_size in sizes else None)

    def estimate(job):
        if job["kind"] != "trial":
            return mean_of(job["kind"])
        seconds = float(np.interp(job["size"], sizes, [trial_times[s] for s in sizes]))
        if "true-model" in job["methods"]:
            seconds += true_model_extra if true_model_extra is not None else 0.0
        return seconds

    durations = [estimate(job) for job in all_jobs]
    makespan = _lpt_makespan(durations, 2)
    parts = {}
    for job, seconds in zip(all_jobs, durations, strict=True):
        key = f"trial {job['size']}" if job["kind"] == "trial" else job["kind"]
        parts[key] = parts.get(key, 0.0) + seconds
    rows = []
    for job in measured:
        result = results[job_name(job)]
        methods = ", ".join(f"{r['method']} {r['seconds']:.0f} s" for r in result["rows"] if r["method"] != "types")
        shared = result["rows"][0].get("shared_seconds", 0.0) if job["kind"] == "trial" else 0.0
        rows.append(f"| {job_name(job)} | {result['seconds']:.0f} | {result['cpu_seconds']:.0f} | {shared:.0f} "
                    f"| {methods or '-'} |")
    body = "\n".join([
        "## Paper preset: per-job times and the whole grid (benchmarks/reproduce.py paper)",
        "",
        f"Machine: {machine()}. Jobs at the paper's settings (presets/paper.toml: Fitted-Q on 500,000 samples, "
        "40 iterations, 15 trees; 100 episodes; selection over C in {2,4,6} x lambda in {1,0.1,0.01}), "
        f"run two at a time in 2 worker processes; {wall:.0f} s wall for these {len(measured)} jobs; {load}.",
        "",
        "| Job | Wall s | CPU s | Shared wall s (data, agent model, Q-function) | Per method wall s "
        "(selection + evaluation) |",
        "|---|---:|---:|---:|---|",
        *rows,
        "",
        f"Estimate for the whole paper grid ({len(all_jobs)} jobs: {sum(j['kind'] == 'trial' for j in all_jobs)} "
        f"trial, {sum(j['kind'] == 'types' for j in all_jobs)} types, {sum(j['kind'] == 'random' for j in all_jobs)} "
        f"random) from the jobs' CPU seconds, trial jobs interpolated linearly in the size between {sizes}: "
        f"**{sum(durations) / 3600:.2f} CPU hours, {makespan / 3600:.2f} h wall on 2 idle cores** "
        "(2 single-threaded workers, longest job first; target < 4 h).",
        "",
        "| Part | CPU hours |",
        "|---|---:|",
        *[f"| {key} | {seconds / 3600:.2f} |" for key, seconds in parts.items()],
    ])
    print(body)
    if not args.no_write:
        write_section("reproduce-paper", body)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="mode", required=True)
    q = sub.add_parser("quick")
    q.add_argument("--figure", help="copy the run's fig3_value.png here")
    q.add_argument("--no-write", action="store_true")
    p = sub.add_parser("paper")
    p.add_argument("--sizes", type=lambda t: [int(x) for x in t.split(",")], default=[1000, 12000])
    p.add_argument("--trials-per-size", type=int, default=1, help="trial jobs measured per size (default 1)")
    p.add_argument("--save", help="also write every measured job's rows and times to this JSON file")
    p.add_argument("--no-write", action="store_true")
    args = parser.parse_args(argv)
    quick(args) if args.mode == "quick" else paper(args)


if __name__ == "__main__":
    main()
