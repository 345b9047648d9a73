"""Cost against the number of objects: the lake at the paper's density with F = 41, 401 and 4,001 factors and the
same number of factor-rows at every F.

Usage::

    python -m benchmarks.scaling [--rows 1000000] [--sizes 10,100,1000]   # objects per type
    python -m benchmarks.scaling --summary                                 # the table and figure only
    python -m benchmarks.scaling --sharing                                 # MT against ST by population size
    python -m benchmarks.scaling --per-object                              # MT on the same N at every size

For K objects of each of the 4 types (``LakeParams.with_density``: the lake's side 200 sqrt(4K / 40), the start and
the goal the paper's) and N = rows / F transitions, each measured in a fresh process (its peak resident memory is
that process's through the five stages, before the held-out scoring): the cost per factor-row (N x F) of

* ``step``: one simulator step of the N states (``LakeCrossing.step``), the best of 3;
* ``collect``: the uniform data (``collect_uniform``: states, the step and the dependency tuples);
* ``st``: an ST-factors fit; ``mt``: an MT-factors fit (C = 4, the paper's settings; its numba kernels compiled
  before, by a fit on 20 transitions);
* ``lookahead``: one decision of the paper's lookahead (5 actions x 4 rollouts x depth 5) on the fitted MT model,
  per simulated factor-row (its value function a constant, so only the rollouts are timed);

and, from the same fits, MT's types against the true ones (ARI) and the held-out log-likelihood per factor-row of
MT and ST on 1,000 other transitions. Each size is one JSON file ``benchmarks/scaling/K<k>.json``, written
atomically (a rerun skips what exists); the summary writes ``docs/benchmarks.md``'s section ``scaling`` and
``docs/figures/scaling.png`` (cost per factor-row against F on log axes, with each stage's fitted slope).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import resource
import time
import warnings
from pathlib import Path

import numpy as np

from mtfactors._io import atomic_write_text

from ._report import machine, write_section

OUT = Path(__file__).resolve().parent / "scaling"
FIGURE = Path(__file__).resolve().parent.parent / "docs" / "figures" / "scaling.png"
STAGES = ("step", "collect", "st", "mt", "lookahead")
HELD_OUT = 1000


def measure(per_type: int, rows: int) -> dict:
    """Every stage at ``per_type`` objects of each type (run in a fresh process by :func:`run`)."""
    from sklearn.exceptions import ConvergenceWarning

    from mtfactors import collect_uniform
    from mtfactors.envs import LakeCrossing
    from mtfactors.envs.lake import LakeParams
    from mtfactors.models import MTFactors, STFactors, most_frequent_assignment, type_recovery
    from mtfactors.planning import LookaheadPolicy, ZeroQ

    lake = LakeCrossing(LakeParams.with_density((per_type,) * 4))
    n_factors = lake.n_factors
    n = max(1, rows // n_factors)
    rng = np.random.default_rng(0)
    seconds = {}
    states = lake.sample_uniform(rng, (n,))
    actions = lake.sample_actions(rng, (n,))
    lake.step(states[:2], actions[:2], rng)  # compiled before timing
    best = []
    for _ in range(3):
        start = time.perf_counter()
        lake.step(states, actions, rng)
        best.append(time.perf_counter() - start)
    seconds["step"] = min(best)
    del states
    start = time.perf_counter()
    data = collect_uniform(n, 1, domain=lake)
    seconds["collect"] = time.perf_counter() - start
    start = time.perf_counter()
    st = STFactors(lake).fit(data)
    seconds["st"] = time.perf_counter() - start
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        MTFactors(lake, n_components=4, random_state=0).fit(data.subset(np.arange(20)))  # kernels compiled
        start = time.perf_counter()
        mt = MTFactors(lake, n_components=4, random_state=0).fit(data)
        seconds["mt"] = time.perf_counter() - start
    policy = LookaheadPolicy(mt, ZeroQ(lake.n_actions), depth=5, n_rollouts=4, domain=lake)
    state = lake.sample_initial(np.random.default_rng(2), (1,))
    policy.act(state, [np.random.default_rng(3)])  # compiled before timing
    start = time.perf_counter()
    policy.act(state, [np.random.default_rng(4)])
    seconds["lookahead"] = time.perf_counter() - start
    held_out = collect_uniform(HELD_OUT, 5, domain=lake)
    per_row = {"step": n * n_factors, "collect": n * n_factors, "st": n * n_factors, "mt": n * n_factors,
               "lookahead": lake.n_actions * 4 * 5 * n_factors}
    return {"objects_per_type": per_type, "n_factors": n_factors, "n_samples": n, "factor_rows": n * n_factors,
            "size": lake.params.size, "seconds": seconds,
            "ns_per_factor_row": {stage: 1e9 * seconds[stage] / per_row[stage] for stage in STAGES},
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "ari": type_recovery(most_frequent_assignment(mt.assignments_), lake.object_types),
            "held_out_per_factor_row": {
                "mt": float(mt.log_likelihood(held_out).sum() / (HELD_OUT * n_factors)),
                "st": float(st.log_likelihood(held_out).sum() / (HELD_OUT * n_factors))},
            "machine": machine()}


def _child(per_type: int, rows: int, queue) -> None:
    queue.put(measure(per_type, rows))


def run(sizes: tuple[int, ...], rows: int) -> None:
    """Each size not yet measured, in its own process, written as it finishes."""
    OUT.mkdir(exist_ok=True)
    context = multiprocessing.get_context("spawn")
    for per_type in sizes:
        path = OUT / f"K{per_type}.json"
        if path.exists():
            continue
        queue = context.Queue()
        process = context.Process(target=_child, args=(per_type, rows, queue))
        process.start()
        record = queue.get()
        process.join()
        atomic_write_text(path, json.dumps(record, indent=1) + "\n")
        print(f"K={per_type}: F={record['n_factors']}, " + ", ".join(
            f"{stage} {record['ns_per_factor_row'][stage]:.0f} ns" for stage in STAGES), flush=True)


#: The sharing experiment: objects per type, and transitions.
SHARING_SIZES = (10, 100)
SHARING_SAMPLES = (2000, 8000)


def sharing_point(per_type: int, n_samples: int) -> dict:
    """ST-factors and MT-factors (C = 4, the paper's start and the start from all rows) on ``n_samples``
    transitions of the lake with ``per_type`` objects of each type: MT's ARI and every model's held-out
    log-likelihood per factor-row (``HELD_OUT`` other transitions)."""
    from sklearn.exceptions import ConvergenceWarning

    from mtfactors import collect_uniform
    from mtfactors.envs import LakeCrossing
    from mtfactors.envs.lake import LakeParams
    from mtfactors.models import MTFactors, STFactors, most_frequent_assignment, type_recovery

    lake = LakeCrossing(LakeParams.with_density((per_type,) * 4))
    data = collect_uniform(n_samples, 1, domain=lake)
    held_out = collect_uniform(HELD_OUT, 5, domain=lake)
    rows = HELD_OUT * lake.n_factors
    models = {"st": STFactors(lake)}
    for start in ("paper", "all"):
        models[f"mt-{start}"] = MTFactors(lake, n_components=4, random_state=0, analytic_rows=start)
    out = {"objects_per_type": per_type, "n_factors": lake.n_factors, "n_samples": n_samples, "held_out": {},
           "ari": {}, "seconds": {}}
    for name, model in models.items():
        start = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            model.fit(data)
        out["seconds"][name] = time.perf_counter() - start
        out["held_out"][name] = float(model.log_likelihood(held_out).sum() / rows)
        if name != "st":
            out["ari"][name] = type_recovery(most_frequent_assignment(model.assignments_), lake.object_types)
    return out


def run_sharing() -> None:
    OUT.mkdir(exist_ok=True)
    for per_type in SHARING_SIZES:
        for n_samples in SHARING_SAMPLES:
            path = OUT / f"sharing-K{per_type}-N{n_samples}.json"
            if not path.exists():
                record = sharing_point(per_type, n_samples)
                atomic_write_text(path, json.dumps(record, indent=1) + "\n")
                print(f"K={per_type} N={n_samples}: ARI {record['ari']}, held-out {record['held_out']}", flush=True)


#: The fixed number of transitions of ``--per-object``: the N of the largest lake of the main table.
PER_OBJECT_SAMPLES = 249


def per_object_point(per_type: int, n_samples: int = PER_OBJECT_SAMPLES) -> dict:
    """One MT-factors fit (C = 4, the paper's settings, its kernels compiled before) on ``n_samples``
    transitions of the lake with ``per_type`` objects of each type: seconds in all and per object."""
    from sklearn.exceptions import ConvergenceWarning

    from mtfactors import collect_uniform
    from mtfactors.envs import LakeCrossing
    from mtfactors.envs.lake import LakeParams
    from mtfactors.models import MTFactors

    lake = LakeCrossing(LakeParams.with_density((per_type,) * 4))
    data = collect_uniform(n_samples, 1, domain=lake)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        MTFactors(lake, n_components=4, random_state=0).fit(data.subset(np.arange(min(20, n_samples))))
        start = time.perf_counter()
        MTFactors(lake, n_components=4, random_state=0).fit(data)
        seconds = time.perf_counter() - start
    return {"objects_per_type": per_type, "n_factors": lake.n_factors, "n_samples": n_samples,
            "mt_seconds": seconds, "mt_ms_per_object": 1e3 * seconds / (lake.n_factors - 1), "machine": machine()}


def run_per_object(sizes: tuple[int, ...]) -> None:
    OUT.mkdir(exist_ok=True)
    for per_type in sizes:
        path = OUT / f"per-object-K{per_type}.json"
        if not path.exists():
            record = per_object_point(per_type)
            atomic_write_text(path, json.dumps(record, indent=1) + "\n")
            print(f"K={per_type}: MT fit {record['mt_seconds']:.2f} s, {record['mt_ms_per_object']:.2f} ms per "
                  "object", flush=True)


def render_per_object(records: list[dict]) -> str:
    n = records[0]["n_samples"]
    return "\n".join(["", f"**Per object** (`--per-object`): one MT fit on the same N = {n} transitions at every F "
                       "(the rows per object fixed, so the rows grow with F): "
                       + ", ".join(f"F = {r['n_factors']:,}: {r['mt_seconds']:.2f} s, {r['mt_ms_per_object']:.2f} ms "
                                   "per object" for r in records) + "."])


def render_sharing(records: list[dict]) -> str:
    lines = ["", "**Sharing by population size** (`--sharing`): ST-factors and MT-factors (C = 4; the paper's analytic "
             "start, from the rows of an object alone and with the boat, and the start from all its rows, "
             "`analytic_rows=\"all\"`) on N transitions of the lake with F factors at the paper's density; MT's ARI "
             f"and the held-out log-likelihood per factor-row ({HELD_OUT:,} other transitions).", "",
             "| F | N | ARI (paper start) | ARI (all rows) | held-out ST | MT (paper start) | MT (all rows) | "
             "seconds ST / MT / MT |", "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in records:
        ll, sec = r["held_out"], r["seconds"]
        lines.append(f"| {r['n_factors']} | {r['n_samples']:,} | {r['ari']['mt-paper']:.2f} | "
                     f"{r['ari']['mt-all']:.2f} | {ll['st']:.3f} | {ll['mt-paper']:.3f} | {ll['mt-all']:.3f} | "
                     f"{sec['st']:.0f} / {sec['mt-paper']:.0f} / {sec['mt-all']:.0f} |")
    return "\n".join(lines)


def slopes(records: list[dict]) -> dict[str, float]:
    """The least-squares slope of log cost per factor-row against log F, per stage."""
    f = np.log([r["n_factors"] for r in records])
    return {stage: float(np.polyfit(f, np.log([r["ns_per_factor_row"][stage] for r in records]), 1)[0])
            if len(records) > 1 else float("nan") for stage in STAGES}


def render(records: list[dict]) -> str:
    fitted = slopes(records)
    lines = ["## Scaling with the number of objects (`benchmarks/scaling.py`)", "",
             f"The lake at the paper's density (`LakeParams.with_density`) with F factors and about "
             f"{records[0]['factor_rows']:,} factor-rows (N x F) at every F; cost per factor-row in ns (the "
             "lookahead: per simulated factor-row of one decision, 5 actions x 4 rollouts x depth 5), peak resident "
             "memory of the process measuring the size through the five stages (before the held-out scoring), "
             "MT's ARI, the held-out log-likelihood per factor-row "
             f"({HELD_OUT:,} other transitions). Goal: each cost per factor-row at F = 4,001 within 2x of F = 41 "
             "(slope <= 0.15).", "",
             "| F | N | side | " + " | ".join(STAGES) + " | peak MB | ARI (MT) | held-out ll MT | ST |",
             "|---:|---:|---:|" + "---:|" * len(STAGES) + "---:|---:|---:|---:|"]
    for r in records:
        cost = r["ns_per_factor_row"]
        lines.append(f"| {r['n_factors']:,} | {r['n_samples']:,} | {r['size']:.0f} | "
                     + " | ".join(f"{cost[stage]:,.0f}" for stage in STAGES)
                     + f" | {r['peak_rss_mb']:,.0f} | {r['ari']:.2f} | {r['held_out_per_factor_row']['mt']:.3f} | "
                     f"{r['held_out_per_factor_row']['st']:.3f} |")
    lines.append("| slope | | | " + " | ".join(f"{fitted[stage]:.2f}" for stage in STAGES) + " | | | | |")
    if len(records) > 1:
        first, last = records[0], records[-1]
        ratio = {stage: last["ns_per_factor_row"][stage] / first["ns_per_factor_row"][stage] for stage in STAGES}
        lines += ["", f"F = {last['n_factors']:,} against F = {first['n_factors']}: "
                  + ", ".join(f"{stage} {ratio[stage]:.1f}x" for stage in STAGES) + "."]
    lines += ["", "![cost per factor-row against F](figures/scaling.png)"]
    shared = sorted((json.loads(path.read_text()) for path in OUT.glob("sharing-*.json")),
                    key=lambda r: (r["n_factors"], r["n_samples"]))
    if shared:
        lines.append(render_sharing(shared))
    per_object = sorted((json.loads(path.read_text()) for path in OUT.glob("per-object-K*.json")),
                        key=lambda r: r["n_factors"])
    if per_object:
        lines.append(render_per_object(per_object))
    lines += ["", f"Machine: {records[-1]['machine']}."]
    return "\n".join(lines)


def figure(records: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mtfactors._io import save_figure

    fitted = slopes(records)
    f = [r["n_factors"] for r in records]
    fig, axes = plt.subplots(figsize=(6.8, 3.8))
    for stage in STAGES:
        axes.plot(f, [r["ns_per_factor_row"][stage] for r in records], marker="o",
                  label=f"{stage} (slope {fitted[stage]:.2f})")
    axes.set_xscale("log")
    axes.set_yscale("log")
    axes.set_xlabel("factors F (the paper's density)")
    axes.set_ylabel("ns per factor-row")
    axes.set_title("Cost per factor-row against the number of objects")
    axes.grid(alpha=0.3, which="both")
    axes.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    try:
        save_figure(fig, FIGURE)
    finally:
        plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rows", type=int, default=1_000_000, help="factor-rows at every size (default 10^6)")
    parser.add_argument("--sizes", default="10,100,1000", help="objects per type, comma-separated")
    parser.add_argument("--summary", action="store_true", help="only the table and figure of the sizes measured")
    parser.add_argument("--sharing", action="store_true", help="MT against ST by population size (not the costs)")
    parser.add_argument("--per-object", action="store_true",
                        help=f"MT fits on the same {PER_OBJECT_SAMPLES} transitions at every size (not the costs)")
    args = parser.parse_args(argv)
    sizes = tuple(int(part) for part in args.sizes.split(","))
    if args.sharing:
        run_sharing()
    elif args.per_object:
        run_per_object(sizes)
    elif not args.summary:
        run(sizes, args.rows)
    records = sorted((json.loads(path.read_text()) for path in OUT.glob("K*.json")), key=lambda r: r["n_factors"])
    if records:
        write_section("scaling", render(records))
        figure(records)


if __name__ == "__main__":
    main()
