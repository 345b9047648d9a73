"""The online agent's experiment (``docs/online.md``, "The experiment").

Learning curves of ``mtfactors.online.learn`` on the lake: MT- and
ST-factors, exploration bonus none / count / variance, seeds 0..N-1, each
run to ``ROUNDS`` learning rounds (past 12,000 environment steps), and beside
them the *uniform-data* agent with the very same settings: the same model
(fixed C and lambda), Fitted-Q, lookahead and the same evaluation episodes
(``round_seed(seed, 0, "evaluate")``), but learnt from ``size`` transitions
of ``collect_uniform`` (the paper's data) instead of the agent's own.

Every online run is a ``learn`` run directory ``benchmarks/online/runs/<method>-<bonus>-seed<k>``
(resumable round by round); every uniform point one JSON file
``benchmarks/online/uniform/<method>-s<size>-seed<k>.json``, written
atomically; a rerun skips what is finished. ``--summary`` writes
``benchmarks/online/summary.csv``, ``benchmarks/online/curves.png`` and
the section ``online-experiment`` of ``docs/online.md`` (its tables).

The bonus weights are fixed before any run by one rule, not by the
results: ``beta`` makes the mean summed bonus per step of MT-factors
(C = 4, lambda = 0.1) fitted on 20 random episodes of seed 100 (no seed
of the experiment) about 0.1 reward units (1% of the goal's reward):
measured 0.89 (count) and 5.7 (variance) per unit of beta, hence
``beta = 0.1`` (count) and ``0.02`` (variance). The same beta serves ST.
They are the lake's default weights (``LakeCrossing.bonus_weights``, by the
same rule in ``benchmarks/bonus_weights.py``), given here explicitly.

Usage::

    python -m benchmarks.online [--seeds 5] [--workers 2]      # the runs and the uniform points
    python -m benchmarks.online --summary                       # tables and figure
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path

import numpy as np

from ._report import machine

HERE = Path(__file__).resolve().parent
OUT = HERE / "online"
DOCS = HERE.parent / "docs" / "online.md"

METHODS = ("mt", "st")
BONUSES = {"none": 0.0, "count": 0.1, "variance": 0.02}
ROUNDS = 5
UNIFORM_SIZES = (2000, 6000, 12000)
#: Every setting of the experiment but the method, the bonus and the seed (``learn``'s parameters).
SETTINGS = {
    "rounds": ROUNDS, "episodes_per_round": 25, "initial_random_episodes": 20, "eval_episodes": 50,
    "fqi_samples": 20000, "fqi_min_samples_leaf": 2,
}
MODEL = {"mt": {"n_components": 4, "ridge": 0.1}, "st": {"ridge": 1.0}}


def run_name(method, bonus, seed):
    return f"{method}-{bonus}-seed{seed}"


def online_unit(out, method, bonus, seed):
    from mtfactors.models import MTFactors, STFactors
    from mtfactors.online import learn
    from mtfactors.planning import FittedQ, LookaheadSettings

    out = out / "runs" / run_name(method, bonus, seed)
    settings = dict(SETTINGS)
    q_function = FittedQ(n_samples=settings.pop("fqi_samples"), min_samples_leaf=settings.pop("fqi_min_samples_leaf"))
    model = MTFactors(**MODEL["mt"]) if method == "mt" else STFactors(**MODEL["st"])
    lookahead = (LookaheadSettings() if bonus == "none" else
                 LookaheadSettings(bonus=bonus, bonus_beta=BONUSES[bonus]))
    agent = learn(out=out, model=model, q_function=q_function, lookahead=lookahead, random_state=seed, **settings)
    return f"{out.name}: {agent.curve_[-1]['steps']} steps, success {agent.curve_[-1]['success']:.0%}"


def uniform_unit(out, method, size, seed):
    """The agent's round with ``size`` uniform transitions as its data (same model, Fitted-Q, lookahead,
    evaluation episodes)."""
    import warnings

    from sklearn.exceptions import ConvergenceWarning

    from mtfactors import collect_uniform
    from mtfactors._io import atomic_write_text
    from mtfactors.envs import LakeCrossing
    from mtfactors.models import MTFactors, STFactors
    from mtfactors.online import round_seed
    from mtfactors.planning import FittedQ, LookaheadPolicy, evaluate

    path = out / "uniform" / f"{method}-s{size:05d}-seed{seed}.json"
    if path.exists():
        return f"{path.name}: done"
    start = time.perf_counter()
    lake = LakeCrossing()
    streams = np.random.SeedSequence([seed, size, 14]).spawn(3)  # data, model, Fitted-Q: apart from the agent's
    data = collect_uniform(size, random_state=np.random.default_rng(streams[0]), domain=lake)
    model_rng = np.random.default_rng(streams[1])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        model = (MTFactors(**MODEL["mt"], domain=lake, random_state=model_rng) if method == "mt"
                 else STFactors(**MODEL["st"], domain=lake)).fit(data)
    q_function = FittedQ(n_samples=SETTINGS["fqi_samples"], min_samples_leaf=(SETTINGS["fqi_min_samples_leaf"],),
                         random_state=np.random.default_rng(streams[2])).fit(model, domain=lake)
    policy = LookaheadPolicy(model, q_function, domain=lake)
    evaluation = evaluate(policy, n_episodes=SETTINGS["eval_episodes"], max_steps=200,
                          random_state=np.random.default_rng(round_seed(seed, 0, "evaluate")), domain=lake)
    record = {"method": method, "size": size, "seed": seed, "value": float(evaluation["value"]),
              "success": float(evaluation["success_rate"]), "mean_length": float(evaluation["mean_length"]),
              "seconds": time.perf_counter() - start, "machine": machine()}
    atomic_write_text(path, json.dumps(record, indent=1))
    return f"{path.name}: success {record['success']:.0%}"


def run_unit(job, out):
    """One unit of the experiment: ``(\"online\", method, bonus, seed)`` or ``(\"uniform\", method, size, seed)``."""
    kind, *args = job
    return online_unit(out, *args) if kind == "online" else uniform_unit(out, *args)


def jobs(n_seeds):
    out = []
    for seed in range(n_seeds):  # seed-major: a stopped experiment has whole seeds
        out += [("online", method, bonus, seed) for method in METHODS for bonus in BONUSES]
        out += [("uniform", method, size, seed) for method in METHODS for size in UNIFORM_SIZES]
    return out


# ----------------------------------------------------------------- summary
def _float(text):
    return float(text) if text not in ("", "None") else float("nan")


def finished_runs(out):
    """{(method, bonus, seed): rows of its curve.csv} of the runs with every round finished."""
    runs = {}
    for path in sorted((out / "runs").glob("*-seed*/curve.csv")):
        method, bonus, seed = path.parent.name.split("-")
        with open(path, newline="") as handle:
            rows = list(csv.DictReader(handle))
        if len(rows) == ROUNDS + 1:
            runs[(method, bonus, int(seed[4:]))] = [
                {"round": int(r["round"]), "steps": int(r["steps"]), "value": _float(r["value"]),
                 "success": _float(r["success"]), "gather_success": _float(r["gather_success"]),
                 "types_ari": _float(r["types_ari"]), "seconds": _float(r["seconds"])} for r in rows]
    return runs


def _uniform(out):
    return [json.loads(path.read_text()) for path in sorted((out / "uniform").glob("*.json"))]


def _curves(runs):
    """{(method, bonus): (steps, success, value, seeds)}, arrays of shape (n_seeds, ROUNDS + 1)."""
    curves = {}
    for method in METHODS:
        for bonus in BONUSES:
            seeds = sorted(s for (m, b, s) in runs if m == method and b == bonus)
            if seeds:
                curves[(method, bonus)] = tuple(
                    np.array([[r[key] for r in runs[(method, bonus, s)]] for s in seeds])
                    for key in ("steps", "success", "value")) + (seeds,)
    return curves


def render(out=None):
    """The tables of ``docs/online.md`` ("The experiment") from the finished runs and uniform points."""
    from scipy import stats

    out = Path(out or OUT)
    runs, uniform = finished_runs(out), _uniform(out)
    curves = _curves(runs)
    lines = ["| Method | Bonus (beta) | Seeds | " + " | ".join(f"Round {r}" for r in range(ROUNDS + 1)) + " |",
             "|---|---|---:|" + "---|" * (ROUNDS + 1)]
    for (method, bonus), (steps, success, value, seeds) in curves.items():
        cells = [f"{steps[:, r].mean():.0f}: {value[:, r].mean():.3f} / {100 * success[:, r].mean():.1f}%"
                 for r in range(ROUNDS + 1)]
        lines.append(f"| {method.upper()} online | {bonus} ({BONUSES[bonus]:g}) | {len(seeds)} | "
                     + " | ".join(cells) + " |")
    lines += ["", "Each cell: mean environment steps gathered before the round: value / success of its 50 "
              "evaluation episodes, mean over the seeds (round 0 is the random policy).", "",
              "| Method | Uniform transitions | Seeds | Value | Success |", "|---|---:|---:|---:|---:|"]
    for method in METHODS:
        for size in UNIFORM_SIZES:
            points = [u for u in uniform if u["method"] == method and u["size"] == size]
            if points:
                lines.append(f"| {method.upper()} uniform data | {size} | {len(points)} | "
                             f"{np.mean([u['value'] for u in points]):.3f} | "
                             f"{100 * np.mean([u['success'] for u in points]):.1f}% |")
    target = {u["seed"]: u["success"] for u in uniform if u["method"] == "mt" and u["size"] == 12000}
    lines += ["", "| Online run | Success at the last round with at most 6000 steps | Its mean steps | "
              f"Uniform-data MT at 12,000, same seeds | p (paired) | Mean success, rounds {min(2, ROUNDS)}-{ROUNDS} | "
              "Without bonus (same seeds) | p (paired) |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for (method, bonus), (steps, success, _value, seeds) in curves.items():
        last = np.array([np.flatnonzero(steps[i] <= 6000)[-1] for i in range(len(seeds))])
        at_half = success[np.arange(len(seeds)), last]
        cells = [f"{100 * at_half.mean():.1f}%", f"{steps[np.arange(len(seeds)), last].mean():.0f}"]
        common = [i for i, s in enumerate(seeds) if s in target]
        if common:
            reference = np.array([target[seeds[i]] for i in common])
            p = (stats.ttest_rel(at_half[common], reference).pvalue
                 if len(common) > 1 and np.any(at_half[common] != reference) else float("nan"))
            cells += [f"{100 * reference.mean():.1f}%", f"{p:.2g}"]
        else:
            cells += ["", ""]
        first = min(2, ROUNDS)  # round 1 learns from the random episodes alone, the same for every bonus
        mean_success = success[:, first:].mean(axis=1)
        cells.append(f"{100 * mean_success.mean():.1f}%")
        base = curves.get((method, "none"))
        if bonus != "none" and base is not None:
            shared = [s for s in seeds if s in base[3]]
            a = np.array([mean_success[seeds.index(s)] for s in shared])
            b = np.array([base[1][base[3].index(s)][first:].mean() for s in shared])
            p = stats.ttest_rel(a, b).pvalue if len(shared) > 1 and np.any(a != b) else float("nan")
            cells += [f"{100 * b.mean():.1f}%", f"{p:.2g}"]
        else:
            cells += ["", ""]
        lines.append(f"| {method.upper()}, bonus {bonus} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot(out=None):
    """``curves.png``: mean success and value against the environment steps, with the uniform-data points."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mtfactors._io import save_figure

    out = Path(out or OUT)
    curves, uniform = _curves(finished_runs(out)), _uniform(out)
    figure, axes = plt.subplots(1, 2, figsize=(11.0, 4.2))
    colours = {"none": "tab:blue", "count": "tab:orange", "variance": "tab:green"}
    try:
        for (method, bonus), (steps, success, value, seeds) in curves.items():
            style = "-" if method == "mt" else "--"
            label = f"{method.upper()} online, bonus {bonus} ({len(seeds)} seeds)"
            for axis, y in zip(axes, (100 * success, value), strict=True):
                axis.plot(steps.mean(0), y.mean(0), style, marker="o", color=colours[bonus], label=label)
        for method, marker in (("mt", "s"), ("st", "^")):
            points = [[u for u in uniform if u["method"] == method and u["size"] == size] for size in UNIFORM_SIZES]
            sizes = [size for size, p in zip(UNIFORM_SIZES, points, strict=True) if p]
            points = [p for p in points if p]
            if points:
                label = f"{method.upper()} uniform data, same settings ({len(points[-1])} seeds)"
                axes[0].plot(sizes, [100 * np.mean([u["success"] for u in p]) for p in points], ":",
                             marker=marker, color="black", label=label)
                axes[1].plot(sizes, [np.mean([u["value"] for u in p]) for p in points], ":", marker=marker,
                             color="black", label=label)
        for axis, name in zip(axes, ("success of the evaluation episodes (%)", "value of the evaluation episodes"),
                              strict=True):
            axis.set_xlabel("environment steps gathered (uniform data: transitions)")
            axis.set_ylabel(name)
            axis.grid(alpha=0.3)
        axes[0].legend(fontsize=7, loc="lower right")
        figure.suptitle("The online agent on the lake, mean over seeds (benchmarks/online.py)")
        figure.tight_layout()
        save_figure(figure, out / "curves.png")
    finally:
        plt.close(figure)


def summary(out=None):
    """``summary.csv`` (every round of every finished run), ``curves.png`` and the section of docs/online.md."""
    from mtfactors._io import atomic_write

    from ._report import write_section

    out = Path(out or OUT)
    rows = [dict(method=m, bonus=b, seed=s, **r) for (m, b, s), records in sorted(finished_runs(out).items())
            for r in records]
    if not rows:
        raise SystemExit(f"{out}: no finished run")
    def write(handle):
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)

    atomic_write(out / "summary.csv", write, binary=False)
    plot(out)
    write_section("online-experiment", render(out), path=DOCS)
    print(render(out))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--summary", action="store_true")
    parser.add_argument("--out", type=Path, default=None, help="results directory (default benchmarks/online)")
    args = parser.parse_args(argv)
    out = (args.out or OUT).resolve()
    if args.summary:
        summary(out)
        return
    from concurrent.futures import ProcessPoolExecutor, as_completed

    todo = jobs(args.seeds)
    with ProcessPoolExecutor(args.workers) as pool:
        futures = [pool.submit(run_unit, job, out) for job in todo]
        for done, future in enumerate(as_completed(futures), 1):
            print(f"[{done}/{len(todo)}] {future.result()}", flush=True)


if __name__ == "__main__":
    main()
