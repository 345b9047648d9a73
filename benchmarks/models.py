"""Accuracy, type recovery, speed and memory of ST- and MT-factors on the lake.

Usage::

    python -m benchmarks.models [--quick] [--seeds 5] [--sizes 1000 2000 ...] [--no-write]

Writes the ``models`` section of ``docs/benchmarks.md`` (machine, date, load
average) and the co-assignment figure ``docs/figures/coassignment_n8000.png``;
the raw numbers go to ``--json`` (default ``benchmarks/results/models.json``).

What is measured:

* **Accuracy.** For every training size N and seed: uniform training data
  (``collect_uniform``), both models chosen by ``select_model`` (the paper's
  grid and 2/3-1/3 holdout, refit on all N), scored on an independent test set
  of ``--test`` uniform transitions (one per seed):

  - held-out log-likelihood per test transition (all 41 factors), for MT, ST;
  - the same on the test transitions where nothing was clipped, for MT, ST
    and the true simulator. The simulator's density is exact there: every
    factor is ``N(expected_next, diag(noise_std^2))``. Where a velocity or a
    rotation speed was clipped the true next state has a point mass at the
    bound and no density, so those transitions are left out of this column;
  - one-step error of the boat's next velocity ``(db', dd')`` on the test
    transitions where the boat touches an object (``g_0(s)`` has a second
    entry): RMSE of the model's mean prediction (for MT the mean over its
    ``K`` type samples of the Gaussian means) against the observed next
    state; for the simulator its noise-free step (equations, then clipping),
    i.e. the noise floor.

* **Type recovery** at N = 8000: adjusted Rand index of the most frequent
  type sample (``mtfactors.models.most_frequent_assignment``) of the
  selected MT model against the true types, per seed, and the co-assignment
  matrix averaged over seeds (as a type x type table of mean frequencies and
  as a figure, like the paper's Figure 5).

* **Speed and memory.** Each measurement runs in a fresh subprocess: wall time
  of one MT fit (C = 4, lambda = 0.1) for every N, of ``select_model(.., "mt")``
  at the largest N, and of one ST fit; peak memory as the child's peak RSS
  (``resource.getrusage``, the whole interpreter included) and the peak of
  ``tracemalloc`` (Python and numpy allocations) in a separate run.

* **Covariance prior** (docs/models.md): the selected MT model with the
  default covariance prior (nu = D + 2) and with ``covariance_prior=0`` (the
  paper's ``Sigma = RSS/L``) at N = 4000: held-out log-likelihood and ARI.

* **MT with C fixed** (``FIXED``) at the recovery N: held-out LL, ARI and
  co-assignment, for comparison with the selected model.

With ``--resume`` the parts already in ``--json`` are kept and only the rest
run (``--skip`` leaves parts out). Every part records the commit, date, the
lake's ``rho`` between different types, the 1-min load averages and its wall
time (``commits`` and ``conditions`` in the JSON); the report names the parts
measured with a ``rho`` other than the current default. ``notes`` in the JSON
holds remarks written by hand (e.g. ``notes["speed"]``), printed after the
speed table.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
import tracemalloc
import warnings
from pathlib import Path

import numpy as np

from mtfactors import collect_uniform
from mtfactors._io import atomic_write_text
from mtfactors.envs.lake import LakeCrossing
from mtfactors.experiments.figures import plot_coassignment
from mtfactors.experiments.report import type_blocks
from mtfactors.models import (
    MTFactors,
    STFactors,
    most_frequent_assignment,
    select_model,
    type_recovery,
)

from ._report import machine, write_section

HERE = Path(__file__).resolve().parent


SIZES = (1000, 2000, 4000, 8000, 12000)
FIXED = ((4, 1.0), (4, 0.1), (6, 1.0))  # C, lambda of the fixed-C runs at the recovery N
FIGURE = HERE.parent / "docs" / "figures" / "coassignment_n8000.png"


# ------------------------------------------------------------------ helpers
def clipped(lake, next_states):
    """True for transitions where some factor's velocity or rotation sits at its bound."""
    p = lake.params
    at_bound = (np.abs(next_states[..., 2:4]) >= p.max_speed - 1e-12).any(-1)
    at_bound |= np.abs(next_states[..., 4]) >= p.max_rotation - 1e-12
    return at_bound.any(-1)


def simulator_log_likelihood(lake, test):
    """Exact log-density of each test transition under the simulator (valid where nothing was clipped)."""
    mean = lake.expected_next(test.states, test.actions)
    std = np.asarray(lake.params.noise_std)
    z = (test.next_states - mean) / std
    return (-0.5 * z**2 - np.log(std) - 0.5 * np.log(2 * np.pi)).sum(axis=(1, 2))


def rho_strength(lake):
    """The lake's interaction strength between different types: one number, or None if they differ."""
    rho = np.asarray(lake.params.rho)
    between = rho[~np.eye(rho.shape[0], dtype=bool)]
    return float(between[0]) if np.all(between == between[0]) else None


def boat_velocity_rmse(prediction, test, touching):
    error = prediction[touching, 0, 2:4] - test.next_states[touching, 0, 2:4]
    return float(np.sqrt(np.mean(error**2)))


def accuracy_run(n, seed, test, lake):
    """Select and fit both models on N transitions; score them on the test set."""
    data_rng = np.random.default_rng([seed, n])
    data = collect_uniform(n, random_state=data_rng, domain=lake)
    dependency = lake.dependency(test.states)
    touching = dependency[:, 0, 1] >= 0
    unclipped = ~clipped(lake, test.next_states)
    row = {"n": n, "seed": seed, "test": test.n_samples, "test_unclipped": int(unclipped.sum()),
           "test_touching": int(touching.sum())}
    for method in ("mt", "st"):
        start = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = select_model(data, method, random_state=np.random.default_rng([seed, n, 1]), domain=lake)
        seconds = time.perf_counter() - start
        ll = model.log_likelihood(test)
        touching_test = test.subset(touching)
        mean = model.predict_mean(touching_test.states, touching_test.actions)
        row[method] = {
            "selected": model.selected_, "select_seconds": seconds, "selection": model.selection_,
            "ll": float(ll.mean()), "ll_unclipped": float(ll[unclipped].mean()) if unclipped.any() else None,
            "boat_velocity_rmse": boat_velocity_rmse(mean, touching_test, np.ones(touching_test.n_samples, bool)),
        }
        if method == "mt":
            row[method].update({
                "n_iter": int(model.n_iter_), "analytic_n_iter": int(model.analytic_n_iter_),
                "converged": bool(model.converged_),
                "ari": ari(model, lake), "coassignment": model.coassignment_.tolist(),
                "analytic_min_step": float(np.min(np.diff(model.analytic_log_likelihood_)))
                if len(model.analytic_log_likelihood_) > 1 else None,
            })
    sim_ll = simulator_log_likelihood(lake, test)
    noise_free = lake.transition_with_noise(test.states, test.actions, np.zeros(test.states.shape))
    row["sim"] = {"ll_unclipped": float(sim_ll[unclipped].mean()) if unclipped.any() else None,
                  "boat_velocity_rmse": boat_velocity_rmse(noise_free, test, touching)}
    return row


def ari(model, lake):
    return type_recovery(most_frequent_assignment(model.assignments_), lake.object_types)


def prior_run(seed, test, lake, n=4000):
    """Selected MT with the default covariance prior and with covariance_prior=0."""
    data = collect_uniform(n, random_state=np.random.default_rng([seed, n]), domain=lake)
    out = {"seed": seed, "n": n}
    for name, prior in (("default", None), ("paper", 0.0)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = select_model(data, "mt", random_state=np.random.default_rng([seed, n, 1]), domain=lake,
                                 covariance_prior=prior)
        out[name] = {"ll": float(model.log_likelihood(test).mean()), "ari": ari(model, lake),
                     "selected": model.selected_}
    return out


def fixed_run(seed, test, lake, n, settings):
    """MT with C and lambda fixed (not selected) on the same data as accuracy_run."""
    data = collect_uniform(n, random_state=np.random.default_rng([seed, n]), domain=lake)
    out = {"seed": seed, "n": n}
    for c, ridge in settings:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = MTFactors(lake, n_components=c, ridge=ridge, random_state=seed).fit(data)
        out[f"{c},{ridge:g}"] = {"ll": float(model.log_likelihood(test).mean()), "ari": ari(model, lake),
                                 "coassignment": model.coassignment_.tolist()}
    return out


# ------------------------------------------------------- speed (subprocess)
def measure(kind, n, seed, trace):
    """One measurement in this (fresh) process; prints a JSON line."""
    lake = LakeCrossing()
    data = collect_uniform(n, random_state=np.random.default_rng([seed, n]), domain=lake)
    # warm up numba / imports outside the measurement (MT-factors' kernels: the Gibbs sweeps, Hartigan's search)
    warm = collect_uniform(50, random_state=0, domain=lake)
    STFactors(lake).fit(warm)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        MTFactors(lake, n_components=4, ridge=0.1, random_state=0).fit(warm)
    base_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    if trace:
        tracemalloc.start()
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if kind == "mt_fit":
            model = MTFactors(lake, n_components=4, ridge=0.1, random_state=seed).fit(data)
        elif kind == "st_fit":
            model = STFactors(lake, ridge=0.1).fit(data)
        elif kind == "mt_select":
            model = select_model(data, "mt", random_state=seed, domain=lake)
        elif kind == "mt_select_threads":  # the grid points two at a time (select_model(n_jobs=2))
            model = select_model(data, "mt", random_state=seed, domain=lake, n_jobs=2)
        else:
            raise ValueError(kind)
    seconds = time.perf_counter() - start
    result = {"kind": kind, "n": n, "seconds": seconds, "load": os.getloadavg()[0],
              "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
              "rss_before_mb": base_rss / 1024}
    if trace:
        result["tracemalloc_peak_mb"] = tracemalloc.get_traced_memory()[1] / 2**20
        tracemalloc.stop()
    if kind == "mt_fit":
        result.update(n_iter=int(model.n_iter_), analytic_n_iter=int(model.analytic_n_iter_))
    print(json.dumps(result))


def run_measure(kind, n, seed=0, trace=False):
    command = [sys.executable, "-m", __spec__.name, "--measure", kind, "--n", str(n), "--seed", str(seed)]
    if trace:
        command.append("--trace")
    out = subprocess.run(command, check=True, capture_output=True, text=True, cwd=HERE.parent)
    return json.loads(out.stdout.strip().splitlines()[-1])


# ------------------------------------------------------------------ report
def mean_std(values):
    values = np.asarray([v for v in values if v is not None], dtype=float)
    if values.size == 0:
        return "n/a"
    return f"{values.mean():.1f} ± {values.std():.1f}" if values.size > 1 else f"{values.mean():.1f}"


def mean_std3(values):
    values = np.asarray(values, dtype=float)
    return f"{values.mean():.3f} ± {values.std():.3f}" if values.size > 1 else f"{values.mean():.3f}"


def report(results, args, started):
    load = os.getloadavg()
    current = rho_strength(LakeCrossing())
    fmt_rho = lambda r: "a matrix (not one number)" if r is None else f"{r:g}"  # noqa: E731
    conditions = results.get("conditions", {})

    def when(part):  # commit, date, rho and load a part was measured at
        cond = conditions.get(part, {})
        text = f"at {results['commits'][part]}"
        if "rho" in cond:
            text += f", lake rho = {fmt_rho(cond['rho'])} between different types"
        if cond.get("load"):
            low, high = f"{min(cond['load']):.1f}", f"{max(cond['load']):.1f}"
            text += f", 1-min load {low}" + (f" to {high}" if high != low else "")
        if "minutes" in cond:
            text += f", {cond['minutes']:.1f} min"
        return text

    known = [part for part in results.get("commits", {}) if "rho" in conditions.get(part, {})]
    stale = [part for part in known if conditions[part]["rho"] != current]
    lines = ["## Transition models: ST- and MT-factors (`benchmarks/models.py`)", "",
             f"Machine: {machine()}; load average at the end {load[0]:.2f}, {load[1]:.2f}, {load[2]:.2f} "
             f"(other jobs shared the 2 cores); this invocation {(time.perf_counter() - started) / 60:.1f} min "
             "(parts already in the results file are not re-run). "
             "Measured in parts: " + "; ".join(f"{part} {when(part)}" for part in results.get("commits", {})) + "."]
    if stale:
        fresh = [part for part in known if part not in stale]
        lines.append(
            "**Not re-run after the change of the lake's default rho** (`docs/lake.md`, \"Interaction strength "
            "rho\"): " + ", ".join(f"{part} (rho = {fmt_rho(conditions[part]['rho'])})" for part in stale) + "."
            + (f" Measured with the current default rho = {fmt_rho(current)}: " + ", ".join(fresh) + "."
               if fresh else ""))
    lines += ["",
             f"Training data: `collect_uniform(N)`; {len(args.seeds)} seeds per N; both models chosen by "
             "`select_model` (paper's grid, 2/3-1/3 holdout, refit on all N). Test: an independent uniform set of "
             f"{args.test} transitions per seed. *LL*: held-out log-likelihood per test transition (41 factors). "
             "*LL unclipped*: the same on the test transitions where no factor's velocity or rotation was "
             "clipped (the simulator's density is exact only there; "
             f"{mean_std([r['test_unclipped'] for r in results['accuracy']])} of {args.test} transitions). "
             "*Boat RMSE*: one-step RMSE of the boat's next velocity (db', dd') on the test transitions where the "
             f"boat touches an object ({mean_std([r['test_touching'] for r in results['accuracy']])} of them), "
             "model mean vs observed; for the simulator its noise-free step (the noise floor, noise std 0.05). "
             "Mean ± std over seeds.", "",
             "| N | MT LL | ST LL | MT - ST | MT LL unclipped | ST LL unclipped | simulator LL unclipped | "
             "MT boat RMSE | ST boat RMSE | simulator boat RMSE | MT chosen (C, λ) | ST chosen λ | MT iterations |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for n in args.sizes:
        rows = [r for r in results["accuracy"] if r["n"] == n]
        if not rows:
            continue
        get = lambda method, key, rows=rows: [r[method][key] for r in rows]  # noqa: E731
        chosen_mt = ", ".join(f"({r['mt']['selected']['n_components']}, {r['mt']['selected']['ridge']:g})"
                              for r in rows)
        chosen_st = ", ".join(f"{r['st']['selected']['ridge']:g}" for r in rows)
        iters = ", ".join(f"{r['mt']['analytic_n_iter']}+{r['mt']['n_iter']}" for r in rows)
        diff = [a - b for a, b in zip(get("mt", "ll"), get("st", "ll"), strict=True)]
        lines.append(
            f"| {n} | {mean_std(get('mt', 'll'))} | {mean_std(get('st', 'll'))} | {mean_std(diff)} | "
            f"{mean_std(get('mt', 'll_unclipped'))} | {mean_std(get('st', 'll_unclipped'))} | "
            f"{mean_std(get('sim', 'll_unclipped'))} | {mean_std3(get('mt', 'boat_velocity_rmse'))} | "
            f"{mean_std3(get('st', 'boat_velocity_rmse'))} | {mean_std3(get('sim', 'boat_velocity_rmse'))} | "
            f"{chosen_mt} | {chosen_st} | {iters} |")
    lines += ["", "MT iterations: analytic + Gibbs EM iterations of the final refit, per seed.", ""]
    wins = [r["mt"]["ll"] > r["st"]["ll"] for r in results["accuracy"]]
    rmse_wins = [r["mt"]["boat_velocity_rmse"] < r["st"]["boat_velocity_rmse"] for r in results["accuracy"]]
    lines.append(f"MT-factors has the higher held-out LL in {sum(wins)} of {len(wins)} (N, seed) runs and the "
                 f"lower boat RMSE in {sum(rmse_wins)} of {len(rmse_wins)}.")
    lines.append("")

    recovery = [r for r in results["accuracy"] if r["n"] == args.recovery_n]
    if recovery:
        lake = LakeCrossing()
        types = lake.object_types[1:]
        average = np.mean([np.asarray(r["mt"]["coassignment"]) for r in recovery], axis=0)
        kinds, table = type_blocks(average, types)
        lines += [f"### Type recovery at N = {args.recovery_n}", "",
                  "Adjusted Rand index of the most frequent type sample vs the true types, per seed: "
                  + ", ".join(f"{r['mt']['ari']:.3f}" for r in recovery)
                  + f" (mean {np.mean([r['mt']['ari'] for r in recovery]):.3f}). Paper (Figure 5): same type "
                  "always together, types 3 and 4 almost always merged, types 1 and 4 never.", "",
                  "Mean co-assignment frequency between objects of true types (rows, columns), averaged over "
                  "seeds (diagonal blocks without the trivial self-pairs):", "",
                  "| type | " + " | ".join(str(k) for k in kinds) + " |",
                  "|---|" + "---|" * kinds.size]
        lines += [f"| {k} | " + " | ".join(f"{v:.2f}" for v in table[a]) + " |" for a, k in enumerate(kinds)]
        if not args.no_write:
            FIGURE.parent.mkdir(parents=True, exist_ok=True)
            plot_coassignment(average, str(FIGURE), true_types=types,
                              title=f"MT-factors, N = {args.recovery_n}, mean over {len(recovery)} seeds")
        lines += ["", f"Figure: `docs/figures/{FIGURE.name}` (dot area = frequency).", ""]

    fixed = results.get("fixed")
    if fixed:
        lake = LakeCrossing()
        types = lake.object_types[1:]
        chosen = sorted({(r["mt"]["selected"]["n_components"], r["mt"]["selected"]["ridge"])
                         for r in results["accuracy"] if r["n"] == fixed[0]["n"]})
        lines += [f"### MT-factors with C fixed, N = {fixed[0]['n']}", "",
                  "Selection chose (C, λ) " + ", ".join(f"({c}, {lam:g})" for c, lam in chosen)
                  + " at this N. The same data with C and λ fixed instead: held-out LL per test "
                  "transition and ARI (mean ± std over seeds), and the mean co-assignment between true types "
                  "(rows 1-4, as above).", "",
                  "| C, λ | LL | ARI | co-assignment by true type (rows 1..4) |", "|---|---|---|---|"]
        for key in [k for k in fixed[0] if "," in k]:
            average = np.mean([np.asarray(r[key]["coassignment"]) for r in fixed], axis=0)
            kinds, table = type_blocks(average, types)
            block = "; ".join(" ".join(f"{v:.2f}" for v in row) for row in table)
            lines.append(f"| {key.replace(',', ', ')} | {mean_std([r[key]['ll'] for r in fixed])} | "
                         f"{mean_std3([r[key]['ari'] for r in fixed])} | {block} |")
        lines.append("")

    speed = results.get("speed")
    if speed:
        lines += ["### Speed and memory", ""]
        if "speed" in stale:
            lines += [f"Measured {when('speed')}, i.e. before the lake's default rho became {fmt_rho(current)}, "
                      "and not re-run since: a fit's work per iteration is set by its rows and tuples, which depend "
                      "only on the states (`collect_uniform` draws them before the step, the same for any rho).", ""]
        lines += ["Fresh subprocess per measurement, after a warm-up fit; wall seconds; peak RSS of the whole "
                  "process (interpreter, numpy, numba, data included) and tracemalloc peak of the call alone "
                  "(separate run). Targets at N = 12000: one fit < 1 s, selection < 15 s, memory < 2 GB, fit "
                  "time growing no faster than linearly in N.", "",
                  "| what | N | seconds | peak RSS MB | tracemalloc peak MB | iterations (analytic+Gibbs) | load |",
                  "|---|---|---|---|---|---|---|"]
        for m in speed:
            its = f"{m['analytic_n_iter']}+{m['n_iter']}" if "n_iter" in m else ""
            traced = f"{m['tracemalloc_peak_mb']:.0f}" if "tracemalloc_peak_mb" in m else ""
            lines.append(f"| {m['kind']} | {m['n']} | {m['seconds']:.2f} | {m['peak_rss_mb']:.0f} | {traced} | {its} "
                         f"| {m.get('load', float('nan')):.1f} |")
        fits = sorted((m["n"], m["seconds"]) for m in speed if m["kind"] == "mt_fit")
        if len(fits) > 1:
            ns, ts = np.array(fits).T
            slope = np.polyfit(np.log(ns), np.log(ts), 1)[0]
            lines += ["", f"Log-log slope of one MT fit's time against N: {slope:.2f} (1 = linear)."]
        lines += results.get("notes", {}).get("speed", [])  # by-hand remarks on these measurements
        verdict = lambda ok: "met" if ok else "NOT met"  # noqa: E731
        largest = max(m["n"] for m in speed)
        fit = [m for m in speed if m["kind"] == "mt_fit" and m["n"] == largest]
        select = [m for m in speed if m["kind"] == "mt_select" and m["n"] == largest]
        peak = max(m["peak_rss_mb"] for m in speed)
        if fit and select:
            lines.append(f"At N = {largest}: one MT fit {fit[0]['seconds']:.2f} s (target < 1 s: "
                         f"{verdict(fit[0]['seconds'] < 1)}), selection {select[0]['seconds']:.1f} s (target < 15 s: "
                         f"{verdict(select[0]['seconds'] < 15)}), largest peak RSS {peak:.0f} MB (target < 2 GB: "
                         f"{verdict(peak < 2048)})"
                         + (f"; 1-min load average during the measurements {min(m['load'] for m in speed):.1f} to "
                            f"{max(m['load'] for m in speed):.1f} on 2 cores." if all("load" in m for m in speed)
                            else "."))
        lines.append("")

    prior = results.get("prior")
    if prior:
        lines += ["### Covariance prior: default (ν = D + 2) vs the paper's Σ = RSS/L (`covariance_prior=0`)", "",
                  f"Selected MT model at N = {prior[0]['n']}, per seed: held-out LL per test transition and ARI.", "",
                  "| seed | LL default | LL paper | ARI default | ARI paper | chosen default | chosen paper |",
                  "|---|---|---|---|---|---|---|"]
        for p in prior:
            fmt = lambda s: f"({s['n_components']}, {s['ridge']:g})"  # noqa: E731
            lines.append(f"| {p['seed']} | {p['default']['ll']:.1f} | {p['paper']['ll']:.1f} | "
                         f"{p['default']['ari']:.3f} | {p['paper']['ari']:.3f} | {fmt(p['default']['selected'])} | "
                         f"{fmt(p['paper']['selected'])} |")
        lines.append(f"| mean | {np.mean([p['default']['ll'] for p in prior]):.1f} | "
                     f"{np.mean([p['paper']['ll'] for p in prior]):.1f} | "
                     f"{np.mean([p['default']['ari'] for p in prior]):.3f} | "
                     f"{np.mean([p['paper']['ari'] for p in prior]):.3f} | | |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="N in {1000, 4000}, 2 seeds, smaller test set")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--sizes", type=int, nargs="+", default=None)
    parser.add_argument("--test", type=int, default=None, help="test transitions per seed (default 10000)")
    parser.add_argument("--no-write", action="store_true", help="do not touch docs/")
    parser.add_argument("--skip", nargs="*", default=(), choices=("accuracy", "speed", "prior", "fixed"))
    parser.add_argument("--resume", action="store_true", help="keep the results already in --json, run the rest")
    parser.add_argument("--json", default=str(HERE / "results" / "models.json"))
    parser.add_argument("--measure", help=argparse.SUPPRESS)
    parser.add_argument("--n", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--seed", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--trace", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.measure:
        return measure(args.measure, args.n, args.seed, args.trace)
    from tqdm import tqdm

    started = time.perf_counter()
    args.sizes = tuple(args.sizes or ((1000, 4000) if args.quick else SIZES))
    args.seeds = list(range(2 if args.quick else args.seeds))
    args.test = args.test or (3000 if args.quick else 10000)
    args.recovery_n = 8000 if 8000 in args.sizes else max(args.sizes)
    lake = LakeCrossing()
    tests = {seed: collect_uniform(args.test, random_state=np.random.default_rng([seed, 999]), domain=lake)
             for seed in args.seeds}
    results = {"accuracy": [], "speed": [], "prior": []}
    if args.resume and Path(args.json).exists():
        results.update(json.loads(Path(args.json).read_text()))
    head = subprocess.run(["git", "-C", str(HERE), "rev-parse", "--short", "HEAD"],
                          capture_output=True, text=True).stdout.strip()
    commits = results.setdefault("commits", {})
    conditions = results.setdefault("conditions", {})

    part_started = {}

    def ran(part):  # record the commit, date and lake rho a part was measured at
        commits[part] = f"{head} ({time.strftime('%Y-%m-%d %H:%M', time.gmtime())} UTC)"
        conditions[part] = {"rho": rho_strength(lake), "load": []}
        part_started[part] = time.perf_counter()

    def loaded(part):  # after each item of a part: the 1-min load average and the part's wall time so far
        conditions[part]["load"].append(os.getloadavg()[0])
        conditions[part]["minutes"] = (time.perf_counter() - part_started[part]) / 60

    def save():
        atomic_write_text(args.json, json.dumps(results, indent=1))

    if "speed" not in args.skip and not results["speed"]:
        jobs = [("mt_fit", n, False) for n in args.sizes] + [("st_fit", max(args.sizes), False),
                                                             ("mt_select", max(args.sizes), False),
                                                             ("mt_fit", max(args.sizes), True),
                                                             ("mt_select", max(args.sizes), True)]
        ran("speed")
        for kind, n, trace in tqdm(jobs, desc="speed"):
            result = run_measure(kind, n, trace=trace)
            if trace:  # attach the tracemalloc peak to the untraced measurement
                for m in results["speed"]:
                    if m["kind"] == kind and m["n"] == n and "tracemalloc_peak_mb" not in m:
                        m["tracemalloc_peak_mb"] = result["tracemalloc_peak_mb"]
            else:
                results["speed"].append(result)
            loaded("speed")
            save()
    if "accuracy" not in args.skip:
        done = {(r["n"], r["seed"]) for r in results["accuracy"]}
        todo = [(n, seed) for seed in args.seeds for n in args.sizes if (n, seed) not in done]
        if todo:
            ran("accuracy")
        for n, seed in tqdm(todo, desc="accuracy (seed, N)"):
            results["accuracy"].append(accuracy_run(n, seed, tests[seed], lake))
            loaded("accuracy")
            save()
    if "fixed" not in args.skip:
        done = {r["seed"] for r in results.setdefault("fixed", [])}
        if len(done) < len(args.seeds):
            ran("fixed")
        for seed in tqdm([seed for seed in args.seeds if seed not in done], desc="fixed C"):
            results["fixed"].append(fixed_run(seed, tests[seed], lake, args.recovery_n, FIXED))
            loaded("fixed")
            save()
    if "prior" not in args.skip:
        done = {r["seed"] for r in results["prior"]}
        if len(done) < len(args.seeds):
            ran("prior")
        for seed in tqdm([seed for seed in args.seeds if seed not in done], desc="covariance prior"):
            results["prior"].append(prior_run(seed, tests[seed], lake, n=4000))
            loaded("prior")
            save()
    text = report(results, args, started)
    if not args.no_write:
        write_section("models", text)
    print(text)


if __name__ == "__main__":
    main()
