"""Driver types from highway-env traffic: MT-factors against ST-factors, a pooled model and two forecasts.

For every seed: one training pool and one test set of :class:`mtfactors.envs.HighwayTraffic` (13 vehicles, 3
driver types of 4 vehicles, 3 lanes, its process noise; ``collect_simulated``), the pool's first N vehicle
transitions (N / 12 scene steps: a row is one vehicle's step) for every N of ``--sizes``. On each:

* **MT-factors** and **ST-factors** chosen by holdout (``select_model``: C in {2, 3, 4} and lambda in
  {1, 0.1, 0.01}, lambda alone for ST), **pooled** (one type, C = 1, lambda by holdout), all with
  ``covariance_floor = 1e-3`` (the heading and, between lane changes, the lateral position move without noise);
* the forecasts **constant** (next speed = speed, next lateral position = lateral position) and **true IDM**
  (the simulator's car following of the vehicle's true type, integrated over the step's 15 sub-steps of 1/15 s
  with the leader in its lane, at any distance, at constant speed; lateral position constant: it has no lane
  changes).

Scored on the test set (the 12 other vehicles; the ego, a P-controlled MDPVehicle, left out): the held-out
log-likelihood per vehicle transition (the models), the RMSE of the next speed and of the next lateral position
(each model's mean step under its first type sample), the adjusted Rand index of MT-factors' most frequent type
sample against the true types, and its co-assignment matrix (the figure). These settings, the types and the
noise were fixed before the first run (``docs/highway.md``).

Each seed is one unit, written atomically to ``benchmarks/highway/seed-KK.json`` as it finishes (its training
pool and test set kept as ``benchmarks/highway/data/`` parts, so an interrupted collection resumes); a rerun
skips finished seeds. ``--render`` writes ``docs/highway.md``'s results section and the figures.

Usage::

    python -m benchmarks.highway [--seeds 10] [--sizes 240 600 1200 2400 6000 12000 24000] [--workers 1]
    python -m benchmarks.highway --render
"""

from __future__ import annotations

import argparse
import json
import os
import time
import warnings
from pathlib import Path

import numpy as np

from ._report import machine, machines, run_units, write_section

HERE = Path(__file__).resolve().parent
OUT = HERE / "highway"
SIZES = (240, 600, 1200, 2400, 6000, 12000, 24000)
TEST_STEPS = 300
FLOOR = 1e-3
MT_GRID = {"n_components": (2, 3, 4), "ridge": (1.0, 0.1, 0.01)}
RIDGES = {"ridge": (1.0, 0.1, 0.01)}
METHODS = ("mt", "st", "pooled", "constant", "true-idm")
#: Added after the first run's results (``--all-rows``, on the same data): MT-factors whose analytic start uses
#: every row of a vehicle (``analytic_rows="all"``) instead of the paper's rows I(f).
VARIANTS = ("mt-all-rows",)


def true_idm_step(states, object_types, dt=1.0 / 15.0, sub_steps=15):
    """The next speed of every vehicle under highway-env's IDM of its true type (the leader in its lane at any
    distance, moving at constant speed), integrated as highway-env does (position with the old speed, then the
    speed): shape (..., n_factors). The ego's (type 0) is its speed unchanged."""
    from mtfactors.envs.highway import DRIVER_TYPES, LANE_WIDTH

    params = list(DRIVER_TYPES.values())
    x, y, v = states[..., 0].copy(), states[..., 1], states[..., 2].copy()
    n = states.shape[-2]
    centre = LANE_WIDTH * np.round(y / LANE_WIDTH)
    ahead = x[..., None, :] - x[..., :, None]
    in_lane = (np.abs(y[..., None, :] - centre[..., :, None]) <= 2.5) & (ahead > 0)
    in_lane[..., np.arange(n), np.arange(n)] = False
    gap = np.where(in_lane, ahead, np.inf)
    leader = gap.argmin(axis=-1)
    has_leader = np.isfinite(gap.min(axis=-1))
    table = {key: np.array([0.0] + [p[key] for p in params]) for key in params[0]}
    a_max, target = table["COMFORT_ACC_MAX"][object_types], table["target_speed"][object_types]
    d0, tau = table["DISTANCE_WANTED"][object_types], table["TIME_WANTED"][object_types]
    comfort_min = -5.0
    leader_x = np.take_along_axis(x, leader, axis=-1)
    leader_v = np.take_along_axis(v, leader, axis=-1)
    for _ in range(sub_steps):
        free = a_max * (1.0 - np.power(np.maximum(v, 0.0) / np.maximum(np.abs(target), 1e-2), 4.0))
        d = np.where(has_leader, leader_x - x, np.inf)
        d_star = d0 + v * tau + v * (v - leader_v) / (2.0 * np.sqrt(-a_max * comfort_min + 1e-300))
        acceleration = np.clip(free - np.where(has_leader, a_max * (d_star / np.maximum(d, 1e-2)) ** 2, 0.0), -6, 6)
        x = x + v * dt
        leader_x = leader_x + leader_v * dt
        v = v + np.where(object_types > 0, acceleration, 0.0) * dt
    return v


def _mean_step(model, states, actions):
    return model.transition_with_noise(states, actions, np.zeros(states.shape))


def _data(seed, traffic, max_size, test_steps, out_dir):
    """A seed's training pool and test set (read back from their parts when collected before)."""
    from mtfactors import collect_simulated

    rows_per_step = traffic.n_factors - 1
    data_dir = Path(out_dir) / "data"
    pool = collect_simulated(max_size // rows_per_step, np.random.SeedSequence([2027, seed, 0]).generate_state(1)[0],
                             traffic, parts=data_dir / f"pool-{seed:02d}")
    test = collect_simulated(test_steps, np.random.SeedSequence([2027, seed, 1]).generate_state(1)[0], traffic,
                             parts=data_dir / f"test-{seed:02d}")
    return pool, test


def _score(method, model, traffic, test, size, steps, seed):
    """The record of a fitted model on the test set."""
    from mtfactors.models import most_frequent_assignment, type_recovery

    others = slice(1, None)
    record = {"size": size, "steps": steps, "method": method,
              # per vehicle transition: the scene's (over the type samples, eq. 10) over its 13 vehicles, and the
              # 12 other vehicles' rows alone under the first type sample
              "log_likelihood": float(model.log_likelihood(test).mean() / traffic.n_factors),
              "vehicle_log_likelihood": float(model.row_log_likelihood(test, 0)[:, others].mean())}
    step = _mean_step(model, test.states, test.actions)[:, others]
    truth = test.next_states[:, others]
    record["speed_rmse"] = float(np.sqrt(np.mean((step[..., 2] - truth[..., 2]) ** 2)))
    record["lateral_rmse"] = float(np.sqrt(np.mean((step[..., 1] - truth[..., 1]) ** 2)))
    record.update({k: (int(v) if k == "n_components" else float(v)) for k, v in model.selected_.items()})
    if method.startswith("mt"):
        record["ari"] = type_recovery(most_frequent_assignment(model.assignments_), traffic.object_types)
        record["coassignment"] = np.asarray(model.coassignment_).round(4).tolist()
    return record


def _select(method, train, traffic, seed):
    from mtfactors.models import MTFactors, STFactors, select_model

    if method == "st":
        return select_model(train, STFactors(traffic, covariance_floor=FLOOR), random_state=seed, grid=RIDGES)
    if method == "pooled":
        return select_model(train, MTFactors(traffic, n_components=1, covariance_floor=FLOOR), random_state=seed,
                            grid=RIDGES)
    rows = "all" if method == "mt-all-rows" else "auto"
    return select_model(train, MTFactors(traffic, covariance_floor=FLOOR, analytic_rows=rows), random_state=seed,
                        grid=MT_GRID)


def run_unit(seed, sizes=SIZES, test_steps=TEST_STEPS, out_dir=OUT, methods=METHODS):
    """Every method of ``methods`` at every size of one seed: a JSON-ready dict."""
    from threadpoolctl import threadpool_limits

    from mtfactors.envs import HighwayTraffic

    traffic = HighwayTraffic()
    rows_per_step = traffic.n_factors - 1
    out = {"seed": seed, "machine": machine(), "sizes": list(sizes), "test_steps": test_steps, "results": []}
    start = time.perf_counter()
    pool, test = _data(seed, traffic, max(sizes), test_steps, out_dir)
    out["collect_seconds"] = time.perf_counter() - start
    others = slice(1, None)
    truth = test.next_states[:, others]
    idm = true_idm_step(test.states, traffic.object_types)[:, others]
    forecasts = {"constant": (test.states[:, others, 2], test.states[:, others, 1]),
                 "true-idm": (idm, test.states[:, others, 1])}
    with threadpool_limits(limits=1), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for size in sizes:
            train = pool.subset(np.arange(size // rows_per_step))
            for method in methods:
                if method in forecasts:
                    speed, lateral = forecasts[method]
                    out["results"].append({
                        "size": size, "steps": train.n_samples, "method": method,
                        "speed_rmse": float(np.sqrt(np.mean((speed - truth[..., 2]) ** 2))),
                        "lateral_rmse": float(np.sqrt(np.mean((lateral - truth[..., 1]) ** 2)))})
                else:
                    model = _select(method, train, traffic, seed)
                    out["results"].append(_score(method, model, traffic, test, size, train.n_samples, seed))
    out["seconds"] = time.perf_counter() - start
    return out


def add_variants(out, seed):
    """Add the :data:`VARIANTS` records to a finished seed's file (the same data, read from its parts)."""
    from mtfactors._io import atomic_write_text

    path = _path(out, seed)
    unit = json.loads(path.read_text())
    missing = [v for v in VARIANTS if not any(r["method"] == v for r in unit["results"])]
    if not missing:
        return f"seed {seed}: nothing to add"
    extra = run_unit(seed, unit["sizes"], unit.get("test_steps", TEST_STEPS), out, methods=tuple(missing))
    unit["results"] += extra["results"]
    unit["variants_seconds"] = extra["seconds"]
    unit["variants_machine"] = extra["machine"]
    atomic_write_text(path, json.dumps(unit, indent=1))
    return f"seed {seed}: added {missing} ({extra['seconds']:.0f} s)"


def _path(out, seed):
    return Path(out) / f"seed-{seed:02d}.json"


def _run_and_save(out, seed, sizes, test_steps):
    from mtfactors._io import atomic_write_text

    result = run_unit(seed, sizes, test_steps, out)
    atomic_write_text(_path(out, seed), json.dumps(result, indent=1))
    mt = [r for r in result["results"] if r["method"] == "mt"]
    return f"seed {seed}: ARI by size " + ", ".join(f"{r['size']}: {r['ari']:.2f}" for r in mt) + \
        f" ({result['seconds']:.0f} s)"


LABELS = {"mt": "MT-factors", "mt-all-rows": "MT, start on all rows", "st": "ST-factors", "pooled": "pooled (C = 1)",
          "constant": "constant forecast", "true-idm": "true IDM forecast"}
DOC = HERE.parent / "docs" / "highway.md"
FIGURES = HERE.parent / "docs" / "figures"


def _load(out):
    units = [json.loads(p.read_text()) for p in sorted(Path(out).glob("seed-*.json"))]
    if not units:
        raise SystemExit(f"no results in {out}")
    return units


def _values(units, method, size, key):
    return np.array([r[key] for u in units for r in u["results"]
                     if r["method"] == method and r["size"] == size and key in r])


def render(out=OUT, figures=FIGURES):
    """The results section of ``docs/highway.md`` (markdown) and its two figures."""
    from mtfactors.experiments.report import paired_t_test

    units = _load(out)
    sizes = sorted({r["size"] for u in units for r in u["results"]})
    n = len(units)

    def mean_se(values):
        return f"{values.mean():.3f} ± {values.std(ddof=1) / np.sqrt(values.size):.3f}" if values.size > 1 else \
            f"{values.mean():.3f}"

    lines = [f"{n} seeds; per size the mean ± standard error over the seeds. {machines(units, 'seeds')}. Collection "
             f"{np.mean([u['collect_seconds'] for u in units]):.0f} s a seed, all of a seed "
             f"{np.mean([u['seconds'] for u in units]):.0f} s (one process).", ""]
    for key, title in (("log_likelihood", "Held-out log-likelihood per vehicle transition (the scene's over its 13 "
                                          "vehicles)"),
                       ("speed_rmse", "RMSE of the next speed (m/s), the 12 other vehicles"),
                       ("lateral_rmse", "RMSE of the next lateral position (m), the 12 other vehicles")):
        methods = [m for m in ("mt", *VARIANTS, "st", "pooled", "constant", "true-idm")
                   if _values(units, m, sizes[0], key).size]
        lines += [f"**{title}**", "", "| vehicle transitions (scene steps) | " + " | ".join(LABELS[m] for m in methods)
                  + " |", "|---|" + "---:|" * len(methods)]
        for size in sizes:
            steps = _values(units, "mt", size, "steps")
            lines.append(f"| {size} ({int(steps[0])}) | " + " | ".join(mean_se(_values(units, m, size, key))
                                                                    for m in methods) + " |")
        lines.append("")
    typed = [m for m in ("mt", *VARIANTS) if _values(units, m, sizes[0], "ari").size]
    lines += ["**MT-factors' types**: ARI of its most frequent type sample against the true types, and the number "
              "of types chosen (C: seeds)", "", "| vehicle transitions | "
              + " | ".join(f"{LABELS[m]}: ARI | C chosen" for m in typed) + " |", "|---|" + "---:|---|" * len(typed)]
    for size in sizes:
        cells = []
        for method in typed:
            chosen = _values(units, method, size, "n_components").astype(int)
            counts = ", ".join(f"{c}: {k}" for c, k in zip(*np.unique(chosen, return_counts=True), strict=True))
            cells.append(f"{mean_se(_values(units, method, size, 'ari'))} | {counts}")
        lines.append(f"| {size} | " + " | ".join(cells) + " |")
    # the goals, for MT-factors as fixed before the run, then for the variant added after its results
    lines += ["", "**The goals** (MT-factors as fixed before the study; in brackets the start on all rows, added "
              "after the first results)", "", "| goal | measured | met |", "|---|---|---|"]
    typed_variants = [v for v in VARIANTS if _values(units, v, sizes[0], "ari").size]

    def goal_ll(method):
        pairs = [(size, _values(units, method, size, "log_likelihood"), _values(units, "st", size, "log_likelihood"))
                 for size in sizes if size <= 2000]
        met = all(a.mean() > b.mean() and paired_t_test(a, b) < 0.01 for _, a, b in pairs)
        return "; ".join(f"{size}: {a.mean():.2f} vs {b.mean():.2f} (p = {paired_t_test(a, b):.2g})"
                         for size, a, b in pairs), met

    def goal_ari(method):
        values = [(size, _values(units, method, size, "ari").mean()) for size in sizes if size >= 5000]
        return "; ".join(f"{size}: {v:.2f}" for size, v in values), bool(values) and min(v for _, v in values) >= 0.9

    near = min(sizes, key=lambda size: abs(size - 10000))
    idm_rmse = _values(units, "true-idm", near, "speed_rmse").mean()

    def goal_rmse(method):
        rmse = _values(units, method, near, "speed_rmse").mean()
        return f"{rmse:.3f} vs {idm_rmse:.3f} m/s ({100 * (rmse / idm_rmse - 1):+.1f}%)", rmse <= 1.2 * idm_rmse

    goals = (("MT's held-out log-likelihood above ST's at every N up to 2,000 (paired t-test over the seeds, 1%)",
              goal_ll), ("ARI >= 0.9 from 5,000 vehicle transitions on", goal_ari),
             (f"MT's speed RMSE within 20% of the true IDM forecast's at 10,000 (measured at {near})", goal_rmse))
    for text, goal in goals:
        measured, met = goal("mt")
        cell, verdict = measured, "yes" if met else "no"
        for variant in typed_variants:
            v_measured, v_met = goal(variant)
            cell += f" [{v_measured}]"
            verdict += f" [{'yes' if v_met else 'no'}]"
        lines.append(f"| {text} | {cell} | {verdict} |")
    _figures(units, sizes, figures)
    lines += ["", "![learning curves](figures/highway_curves.png)", "",
              f"![co-assignment at {sizes[-1]}](figures/highway_coassignment.png)"]
    return "\n".join(lines)


def _figures(units, sizes, figures):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figures = Path(figures)
    figures.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for ax, key, title in zip(axes, ("log_likelihood", "speed_rmse", "ari"),
                              ("held-out LL per vehicle transition", "next-speed RMSE (m/s)", "ARI of MT's types"),
                              strict=True):
        for method in (("mt", *VARIANTS) if key == "ari" else ("mt", *VARIANTS, "st", "pooled", "constant",
                                                              "true-idm")):
            values = [_values(units, method, size, key) for size in sizes]
            if not all(v.size for v in values):
                continue
            means = np.array([v.mean() for v in values])
            errors = np.array([v.std(ddof=1) / np.sqrt(v.size) if v.size > 1 else 0.0 for v in values])
            ax.errorbar(sizes, means, yerr=errors, marker="o", capsize=2, label=LABELS[method])
        ax.set_xscale("log")
        ax.set_xlabel("vehicle transitions")
        ax.set_title(title)
        if key == "log_likelihood":
            ax.set_yscale("symlog")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(figures / "highway_curves.png", dpi=110)
    plt.close(fig)
    from mtfactors.envs import HighwayTraffic

    types = HighwayTraffic().object_types[1:]
    order = np.argsort(types, kind="stable")
    methods = [m for m in ("mt", *VARIANTS) if _values(units, m, sizes[-1], "ari").size]
    fig, axes = plt.subplots(1, len(methods), figsize=(4.4 * len(methods), 4), squeeze=False)
    for index, (ax, method) in enumerate(zip(axes[0], methods, strict=True)):
        matrices = [np.asarray(r["coassignment"]) for u in units for r in u["results"]
                    if r["method"] == method and r["size"] == sizes[-1]]
        matrix = np.mean(matrices, axis=0)[np.ix_(order, order)]
        image = ax.imshow(matrix, vmin=0, vmax=1, cmap="viridis")
        ax.set_title(f"{LABELS[method]}: co-assignment\n{sizes[-1]} vehicle transitions, {len(matrices)} seeds",
                     fontsize=9)
        ticks = [types[order].tolist().index(t) + 1.5 for t in (1, 2, 3)]
        ax.set_xticks(ticks, ["cautious", "normal", "hasty"])
        ax.set_yticks(ticks, ["cautious", "normal", "hasty"] if index == 0 else ["", "", ""])
    fig.colorbar(image, ax=axes[0].tolist())
    fig.savefig(figures / "highway_coassignment.png", dpi=110)
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    parser.add_argument("--test-steps", type=int, default=TEST_STEPS)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--out", default=str(OUT))
    parser.add_argument("--render", action="store_true", help="only write docs/highway.md's results and figures")
    parser.add_argument("--all-rows", action="store_true",
                        help="add the variants (MT-factors' start on all rows) to the finished seeds")
    args = parser.parse_args(argv)
    if args.render:
        text = render(args.out)
        print(text)
        write_section("highway-study", text, path=DOC)
        return
    if args.all_rows:
        run_units(add_variants, [(args.out, seed) for seed in range(args.seeds) if _path(args.out, seed).exists()],
                  args.workers)
        return
    Path(args.out).mkdir(parents=True, exist_ok=True)
    units = [(args.out, seed, tuple(args.sizes), args.test_steps) for seed in range(args.seeds)
             if not _path(args.out, seed).exists()]
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    run_units(_run_and_save, units, args.workers)


if __name__ == "__main__":
    main()
