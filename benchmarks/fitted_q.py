"""Fitted-Q backends side by side: this package's Extra-Trees builder against scikit-learn's.

Three measurements, on the same 500,000 transitions of the boat alone (the
agent model: ST-factors, ridge 0.1, fitted on 12,000 uniform samples, as in
``benchmarks/planning.py``):

1. **Side by side**, 3 iterations, 15 trees, leaf 2, in this process after a
   warm-up of each (numba's compiled kernels loaded, scikit-learn imported):
   ``FittedQ(backend="numba")``, ``FittedQ(backend="sklearn")`` (scikit-learn
   builds the trees, the package's evaluator predicts), and a plain
   scikit-learn Fitted-Q loop (one ``ExtraTreesRegressor`` per action, its own
   ``predict``: the way MushroomRL's FQI does it). Ratios to the sklearn
   backend and to the plain loop.
2. **The paper's full settings** (footnote 5: 40 iterations, 15 trees, the
   leaf size by holdout from {1, 2, 5, 10, 20, 50}), each backend in a fresh
   subprocess: wall seconds, peak RSS of that process (interpreter, data and
   agent model included).
3. **End to end**: the True-Model lookahead (depth 5, 4 rollouts, the
   simulator) with the Q-function of each backend, 3 x 100 episodes (3 seeds
   of episodes): value, success and mean length of the successful episodes.

Targets: side by side at most 0.25 of the sklearn backend's time; the paper's
settings in at most 120 s and at most 2 GB peak memory (the ``fitted-q``
section states each as met or not).

Usage::

    python -m benchmarks.fitted_q [--quick] [--no-write] [--out benchmarks/fitted_q.json]
    python -m benchmarks.fitted_q --render        # the docs section again from --out

Writes the JSON (atomically) and the ``fitted-q`` section of ``docs/benchmarks.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from mtfactors import LakeCrossing, collect_uniform
from mtfactors._io import atomic_write_text
from mtfactors.models import STFactors
from mtfactors.planning import FittedQ, LookaheadPolicy, agent_alone_transitions, evaluate

from ._report import machine, write_section

HERE = Path(__file__).resolve().parent


THREADS = 2


def peak_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def load():
    return round(os.getloadavg()[0], 2)


def agent_model(domain, seed):
    data = collect_uniform(12_000, random_state=np.random.default_rng([seed, 0]), domain=domain)
    return STFactors(domain, ridge=0.1).fit(data)


def plain_sklearn_fqi(transitions, n_actions, gamma, n_iterations, n_estimators, leaf, seed):
    """Fitted-Q as a plain scikit-learn loop (the peer): fit per action, scikit-learn's predict."""
    from sklearn.ensemble import ExtraTreesRegressor

    states, actions, rewards, next_states, absorbing = transitions
    x, x_next = states.astype(np.float32), next_states.astype(np.float32)
    rows = [actions == a for a in range(n_actions)]
    targets = rewards.copy()
    for iteration in range(n_iterations):
        forests = [ExtraTreesRegressor(n_estimators=n_estimators, min_samples_leaf=leaf, n_jobs=THREADS,
                                       random_state=seed + 100 * iteration + a).fit(x[r], targets[r])
                   for a, r in enumerate(rows)]
        q_next = np.column_stack([forest.predict(x_next) for forest in forests])
        targets = rewards + gamma * np.where(absorbing, 0.0, q_next.max(axis=1))
    return targets


def side_by_side(quick, seed, repeats=3):
    domain = LakeCrossing()
    model = agent_model(domain, seed)
    n = 20_000 if quick else 500_000
    transitions = agent_alone_transitions(model, domain, n, np.random.default_rng([seed, 1]))
    settings = dict(n_iterations=3, n_estimators=15, min_samples_leaf=2, n_jobs=THREADS)
    warm = agent_alone_transitions(model, domain, 5000, np.random.default_rng([seed, 2]))
    for backend in ("numba", "sklearn"):
        FittedQ(n_iterations=1, n_estimators=2, min_samples_leaf=2, backend=backend, n_jobs=THREADS,
                random_state=0).fit_transitions(*warm, n_actions=domain.n_actions, gamma=domain.gamma)
    plain_sklearn_fqi(warm, domain.n_actions, domain.gamma, 1, 2, 2, 0)
    out = {"n_transitions": n, **settings, "repeats": repeats, "load_before": load()}
    runs = {"numba": [], "sklearn": [], "plain_sklearn": []}
    builds = {"numba": [], "sklearn": []}  # of each run, the seconds spent building the trees (history_)
    nodes = {}
    for repeat in range(repeats):  # interleaved, so that every variant sees the same machine
        for backend in ("numba", "sklearn"):
            start = time.perf_counter()
            q = FittedQ(backend=backend, **settings, random_state=seed + repeat).fit_transitions(
                *transitions, n_actions=domain.n_actions, gamma=domain.gamma)
            runs[backend].append(time.perf_counter() - start)
            builds[backend].append(sum(record["build_seconds"] for record in q.history_))
            nodes[backend] = q.n_nodes_
        start = time.perf_counter()
        plain_sklearn_fqi(transitions, domain.n_actions, domain.gamma, 3, 15, 2, seed + repeat)
        runs["plain_sklearn"].append(time.perf_counter() - start)
        print("side by side, repeat", repeat, {k: round(v[-1], 2) for k, v in runs.items()}, flush=True)
    for name, seconds in runs.items():
        out[name] = {"seconds": seconds, "median": float(np.median(seconds)), "min": float(np.min(seconds))}
        if name in nodes:
            out[name]["n_nodes"] = nodes[name]
    for name, seconds in builds.items():
        out[name]["build_seconds"] = seconds
        out[name]["build_median"] = float(np.median(seconds))
    out["build_ratio_median"] = out["numba"]["build_median"] / out["sklearn"]["build_median"]
    out["load_after"] = load()
    for statistic in ("median", "min"):
        out[f"ratio_to_sklearn_backend_{statistic}"] = out["numba"][statistic] / out["sklearn"][statistic]
        out[f"ratio_to_plain_sklearn_{statistic}"] = out["numba"][statistic] / out["plain_sklearn"][statistic]
    return out


def worker(backend, quick, seed):
    """Paper settings with one backend, then 3 x 100 True-Model episodes: one JSON line on stdout."""
    domain = LakeCrossing()
    model = agent_model(domain, seed)
    sizes = dict(n_samples=20_000, n_iterations=5) if quick else {}
    result = {"backend": backend, "load_before": load()}
    start = time.perf_counter()
    q = FittedQ(backend=backend, n_jobs=THREADS, **sizes, random_state=np.random.default_rng([seed, 3])).fit(
        model, domain=domain)
    result.update(seconds=time.perf_counter() - start, peak_mb=peak_mb(), min_samples_leaf=q.min_samples_leaf_,
                  validation_mse={str(k): v for k, v in q.validation_mse_.items()}, n_nodes=q.n_nodes_,
                  iteration_seconds=[h["seconds"] for h in q.history_], load_after_fit=load())
    episodes = 10 if quick else 100
    result["true_model"] = []
    for trial in range(3):
        run = evaluate(LookaheadPolicy(domain, q, domain=domain), n_episodes=episodes,
                       random_state=np.random.default_rng([seed, 4, trial]), domain=domain)
        success = run["success"]
        result["true_model"].append({
            "value": run["value"], "success_rate": run["success_rate"], "seconds": run["seconds"],
            "success_mean_length": float(run["lengths"][success].mean()) if success.any() else None,
        })
    return result


def full_settings(backend, quick, seed):
    command = [sys.executable, "-m", __spec__.name, "--worker", backend, "--seed", str(seed)] + (
        ["--quick"] if quick else [])
    out = subprocess.run(command, check=True, capture_output=True, text=True, cwd=HERE.parent)
    return json.loads(out.stdout.strip().splitlines()[-1])


def render(results):
    side = results["side_by_side"]
    lines = [
        "## Fitted-Q: the numba Extra-Trees builder against scikit-learn's (`benchmarks/fitted_q.py`)",
        "",
        f"Machine: {results['machine']}; commit {results['commit']}; {THREADS} threads for every backend.",
        "Agent model: ST-factors (ridge 0.1) on 12,000 uniform samples; its boat-alone transitions.",
        "",
        f"### Side by side: {side['n_transitions']:,} transitions, {side['n_iterations']} iterations, "
        f"{side['n_estimators']} trees, leaf {side['min_samples_leaf']}",
        "",
        f"One process, after a warm-up of each; 1-min load average {side['load_before']} before, "
        f"{side['load_after']} after.",
        "",
        f"{side['repeats']} runs of each, interleaved; median (min) wall seconds. The sklearn backend predicts "
        "with this package's evaluator too (which this change made 3 to 7 times faster than before), so the "
        "backends differ by how they build the trees; the plain loop also predicts with scikit-learn.",
        "",
        "| Fitted-Q | seconds, median (min) | each run | ratio of numba to it, median (min) |",
        "|---|---:|---|---:|",
    ]
    names = {
        "numba": '`backend="numba"` (this package\'s builder and evaluator)',
        "sklearn": '`backend="sklearn"` (scikit-learn builds, this package\'s evaluator predicts)',
        "plain_sklearn": "plain scikit-learn loop (its `fit` and `predict`, like MushroomRL's FQI)",
    }
    ratios = {"numba": "", "sklearn": "ratio_to_sklearn_backend", "plain_sklearn": "ratio_to_plain_sklearn"}
    for name, label in names.items():
        row = side[name]
        ratio = (f"**{side[ratios[name] + '_median']:.2f}** ({side[ratios[name] + '_min']:.2f})"
                 if ratios[name] else "")
        lines.append(f"| {label} | {row['median']:.2f} ({row['min']:.2f}) | "
                     f"{', '.join(f'{s:.2f}' for s in row['seconds'])} | {ratio} |")
    if "build_ratio_median" in side:
        lines += [
            "",
            "The trees' build alone (`FittedQ.history_`'s `build_seconds`: scikit-learn's `fit` and the conversion "
            "of its trees for the sklearn backend), median of the runs: numba "
            f"{side['numba']['build_median']:.2f} s ({', '.join(f'{v:.2f}' for v in side['numba']['build_seconds'])})"
            f", sklearn {side['sklearn']['build_median']:.2f} s "
            f"({', '.join(f'{v:.2f}' for v in side['sklearn']['build_seconds'])}): ratio "
            f"**{side['build_ratio_median']:.2f}**. The rest of each run is the same evaluator predicting "
            "`max_a Q(s', a)`.",
        ]
    lines += [
        "",
        "### The paper's full settings and the True-Model with each backend's Q-function",
        "",
        (f"Measured at {results['full_measured']} (the side by side above is newer). " if "full_measured" in results
         else "")
        + "Each backend in a fresh process: 500,000 transitions, 40 iterations, 15 trees, leaf by holdout from "
        "{1, 2, 5, 10, 20, 50}; peak RSS of that process (data and agent model included). Then the True-Model "
        "lookahead (depth 5, 4 rollouts) with that Q-function, 3 x 100 episodes: mean ± std over the 3.",
        "",
        "| backend | Fitted-Q seconds | peak RSS MB | leaf chosen | nodes | True-Model value | success | "
        "mean length of successes | load |",
        "|---|---:|---:|---:|---:|---|---|---|---|",
    ]
    for backend in ("numba", "sklearn"):
        full = results["full"][backend]
        runs = full["true_model"]
        values = np.array([r["value"] for r in runs])
        success = np.array([r["success_rate"] for r in runs])
        lengths = np.array([r["success_mean_length"] or np.nan for r in runs])
        lines.append(
            f"| {backend} | {full['seconds']:.1f} | {full['peak_mb']:.0f} | {full['min_samples_leaf']} | "
            f"{full['n_nodes']:,} | {values.mean():.3f} ± {values.std(ddof=1):.3f} | "
            f"{100 * success.mean():.1f}% ± {100 * success.std(ddof=1):.1f} | {np.nanmean(lengths):.1f} | "
            f"{full['load_before']}-{full['load_after_fit']} |"
        )
    numba_full, sklearn_full = results["full"]["numba"], results["full"]["sklearn"]
    lines += [
        "",
        f"Paper settings: numba {numba_full['seconds']:.1f} s against scikit-learn's {sklearn_full['seconds']:.1f} s "
        f"(ratio {numba_full['seconds'] / sklearn_full['seconds']:.2f}); holdout MSE by leaf size, numba: "
        + ", ".join(f"{k}: {v:.4f}" for k, v in numba_full["validation_mse"].items())
        + "; scikit-learn: "
        + ", ".join(f"{k}: {v:.4f}" for k, v in sklearn_full["validation_mse"].items()) + ".",
    ]
    side_ratio = side["ratio_to_sklearn_backend_median"]
    lines += [
        "",
        "Targets: side by side at most 0.25 of the sklearn backend: "
        + ("met" if side_ratio <= 0.25 else "**not met**") + f" ({side_ratio:.2f}; "
        f"{side['ratio_to_plain_sklearn_median']:.2f} of the plain scikit-learn loop); the paper's settings in at "
        "most 120 s: " + ("met" if numba_full["seconds"] <= 120 else "**not met**")
        + f" ({numba_full['seconds']:.0f} s); peak memory at most 2 GB: "
        + ("met" if numba_full["peak_mb"] <= 2048 else "**not met**") + f" ({numba_full['peak_mb']:.0f} MB).",
    ]
    if results.get("quick"):
        lines += ["", "**--quick: a smoke run at small sizes, not the benchmark.**"]
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes (a smoke run, not the benchmark)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-write", action="store_true", help="do not touch docs/")
    parser.add_argument("--out", default=str(HERE / "fitted_q.json"))
    parser.add_argument("--render", action="store_true", help="only render --out's results into docs/")
    parser.add_argument("--side-by-side-only", action="store_true",
                        help="measure the side-by-side part only; keep the paper-settings part of --out")
    parser.add_argument("--worker", choices=("numba", "sklearn"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args.worker, args.quick, args.seed)))
        return
    if args.render:
        text = render(json.loads(Path(args.out).read_text()))
        print(text)
        if not args.no_write:
            write_section("fitted-q", text)
        return
    commit = subprocess.run(["git", "-C", str(HERE), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    results = {"machine": machine(), "commit": commit, "quick": args.quick, "command": " ".join(sys.argv)}
    results["side_by_side"] = side_by_side(args.quick, args.seed)
    if args.side_by_side_only:  # the paper-settings part kept from --out's earlier run
        previous = json.loads(Path(args.out).read_text())
        results["full"] = previous["full"]
        results["full_measured"] = previous.get("full_measured", f"{previous['commit']}, {previous['machine']}")
    else:
        results["full"] = {}
        for backend in ("numba", "sklearn"):
            results["full"][backend] = full_settings(backend, args.quick, args.seed)
            print(f"paper settings, {backend}: {results['full'][backend]['seconds']:.1f} s", flush=True)
    atomic_write_text(args.out, json.dumps(results, indent=1))
    text = render(results)
    print(text)
    if not args.no_write:
        write_section("fitted-q", text)


if __name__ == "__main__":
    main()
