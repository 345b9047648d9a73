"""Types with the ``beyond`` options: MT-factors' holdout with and without the extra features.

With the ``beyond`` options (extra features, the pooled-centred prior, common
random numbers) the holdout chooses C = 2 and merges the lake's types 1 and 2,
although the pooled-centred prior alone finds the four types from 8000 samples
on. ``[beyond] select_types_without_extra_features`` chooses C, lambda and the
types with the paper's features (and the pooled prior), then fits the model
with the extra features from those types. Both ways run on the same data,
split and seeds as the ``beyond`` preset's jobs:

* a ``trial`` unit (size, trial) is the preset's trial job for MT-factors: the
  same data, agent model and Q-function, MT-factors selected each way, each
  evaluated on the grid's 100 episodes (stream ``mt``), so the two are paired;
* a ``types`` unit (size, run) is the preset's Figure-5 job each way: the
  co-assignment of the objects by true type, and the chosen C.

Each unit is written atomically to ``benchmarks/beyond_types/<kind>-s{size}-{k}.json``
as it finishes; a rerun skips finished units. ``--render`` writes the tables
into the ``beyond-types`` section of ``docs/benchmarks.md``.

Usage::

    python -m benchmarks.beyond_types [--sizes 8000] [--trials 5] [--types-runs 10] [--workers 2] [--render]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from ._report import machine, machines, run_units, write_section

HERE = Path(__file__).resolve().parent
OUT = HERE / "beyond_types"
WAYS = ("extra-features", "types-without")  # the beyond preset as it is; with the option on


def configs(preset="beyond"):
    """The preset with the ``beyond`` options as in the ``beyond`` preset but
    ``select_types_without_extra_features`` off, and the same with it on (``preset="tiny"``: a smoke run)."""
    from mtfactors.experiments import resolve_config
    from mtfactors.experiments.config import load_preset

    raw = load_preset(preset)
    options = {**load_preset("beyond")["beyond"], "select_types_without_extra_features": False}
    off = dict(raw, beyond=options)
    on = dict(raw, beyond={**options, "select_types_without_extra_features": True})
    return {"extra-features": resolve_config(off), "types-without": resolve_config(on)}


def _types_summary(model, object_types):
    from mtfactors.experiments.report import type_blocks
    from mtfactors.models import most_frequent_assignment, type_recovery

    _, blocks = type_blocks(np.asarray(model.coassignment_, dtype=float), object_types[1:])
    return {"n_components": int(model.n_components), "ridge": float(model.ridge),
            "ari": type_recovery(most_frequent_assignment(model.assignments_), object_types),
            "blocks": blocks.tolist()}


def run_unit(kind, size, index, threads, preset="beyond"):
    """One unit (see the module's docstring): a JSON-ready dict."""
    from threadpoolctl import threadpool_limits

    from mtfactors._threads import numba_threads
    from mtfactors.experiments.config import lookahead_settings
    from mtfactors.experiments.jobs import evaluate_policy, fit_q_function, select, trial_data, trial_domain
    from mtfactors.planning import make_policy

    settings = configs(preset)
    base = settings["extra-features"]
    out = {"kind": kind, "size": size, "index": index, "machine": machine(), "ways": {}}
    start = time.perf_counter()
    with threadpool_limits(limits=1), numba_threads(threads):
        domain = trial_domain(base)
        object_types = np.asarray(domain.object_types)  # the agent first
        if kind == "types":
            data = trial_data(base, domain, "types-data", size, index)
            for way, config in settings.items():
                t = time.perf_counter()
                model = select(config, data, domain, "mt", size, index, stream="types-fit")
                out["ways"][way] = {**_types_summary(model, object_types), "seconds": time.perf_counter() - t}
        else:
            data = trial_data(base, domain, "data", size, index)
            agent_model = select(base, data, domain, "st", size, index, stream="st-fit")
            q_function = fit_q_function(base, agent_model, domain, size, index, threads)
            for way, config in settings.items():
                t = time.perf_counter()
                model = select(config, data, domain, "mt", size, index)
                policy = make_policy("mt", domain, model=model, q_function=q_function,
                                     lookahead=lookahead_settings(config))
                result = evaluate_policy(config, policy, domain, "mt", size, index)
                out["ways"][way] = {**_types_summary(model, object_types),
                                    "value": float(np.mean(result["returns"])),
                                    "success": float(np.mean(result["success"])),
                                    "seconds": time.perf_counter() - t}
    out["seconds"] = time.perf_counter() - start
    return out


def _unit_path(out, kind, size, index):
    return Path(out) / f"{kind}-s{size:05d}-{index:03d}.json"


def _run_and_save(out, kind, size, index, threads):
    from mtfactors._io import atomic_write_text

    result = run_unit(kind, size, index, threads)
    atomic_write_text(_unit_path(out, kind, size, index), json.dumps(result, indent=1))
    ways = result["ways"]
    return (f"{kind} s{size} #{index}: " + "; ".join(
        f"{way} C={w['n_components']} 1&2={w['blocks'][0][1]:.2f}"
        + (f" success {w['success']:.2f} value {w['value']:.3f}" if "success" in w else "")
        for way, w in ways.items()) + f" ({result['seconds']:.0f} s)")


def render(out=OUT):
    from mtfactors.experiments.report import paired_t_test

    units = [json.loads(p.read_text()) for p in sorted(Path(out).glob("*.json"))]
    if not units:
        raise SystemExit(f"no results in {out}")
    lines = [
        "## Types with the `beyond` options: the holdout with and without the extra features "
        "(`benchmarks/beyond_types.py`)",
        "",
        "`extra-features`: the `beyond` preset as it is (the holdout on the model with the extra features); "
        "`types-without`: `select_types_without_extra_features = true` (C, lambda and the types chosen without "
        "the extra features, then the model with them fitted from those types). Same data, split, seeds and "
        "evaluation episodes as the preset's jobs. " + machines(units, "units") + ".",
        "",
    ]
    trials = [u for u in units if u["kind"] == "trial"]
    for size in sorted({u["size"] for u in trials}):
        rows = [u for u in trials if u["size"] == size]
        lines += [f"MT-factors at {size} samples, {len(rows)} trials (paired; p: paired t-test):", "",
                  "| | extra-features | types-without | p |", "|---|---|---|---:|"]
        for key, fmt in (("success", "{:.1%}"), ("value", "{:.3f}"), ("ari", "{:.2f}")):
            a = np.array([u["ways"]["extra-features"][key] for u in rows])
            b = np.array([u["ways"]["types-without"][key] for u in rows])
            p = paired_t_test(b, a) if len(rows) > 1 and key != "ari" else float("nan")
            lines.append(f"| {key} (mean) | {fmt.format(a.mean())} | {fmt.format(b.mean())} | "
                         f"{'' if np.isnan(p) else f'{p:.2g}'} |")
        for way in WAYS:
            chosen = [u["ways"][way]["n_components"] for u in rows]
            lines.append(f"| chosen C ({way}) | " + ", ".join(map(str, chosen)) + " | | |")
        lines.append("")
    types = [u for u in units if u["kind"] == "types"]
    for size in sorted({u["size"] for u in types}):
        rows = [u for u in types if u["size"] == size]
        lines += [f"Figure 5 at {size} samples, {len(rows)} runs: mean co-assignment of two objects of these true "
                  "types, and the chosen C:", "", "| | " + " | ".join(WAYS) + " |", "|---|" + "---:|" * len(WAYS)]
        blocks = {way: np.mean([u["ways"][way]["blocks"] for u in rows], axis=0) for way in WAYS}
        n_types = blocks[WAYS[0]].shape[0]
        for i in range(n_types):
            for j in range(i, n_types):
                lines.append(f"| types {i + 1}&{j + 1} | " + " | ".join(f"{blocks[w][i, j]:.2f}" for w in WAYS) + " |")
        lines.append("| chosen C | " + " | ".join(
            ", ".join(f"{c}: {n}" for c, n in zip(*np.unique([u["ways"][w]["n_components"] for u in rows],
                                                             return_counts=True), strict=True)) for w in WAYS) + " |")
        lines.append("| mean ARI | " + " | ".join(f"{np.mean([u['ways'][w]['ari'] for u in rows]):.2f}"
                                                 for w in WAYS) + " |")
        lines.append("| seconds per selection (mean) | " + " | ".join(
            f"{np.mean([u['ways'][w]['seconds'] for u in rows]):.1f}" for w in WAYS) + " |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[8000])
    parser.add_argument("--trials", type=int, default=5)
    parser.add_argument("--types-size", type=int, default=8000)
    parser.add_argument("--types-runs", type=int, default=10)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default=str(OUT))
    parser.add_argument("--render", action="store_true", help="only write the docs section from the files present")
    args = parser.parse_args(argv)
    if args.render:
        text = render(args.out)
        print(text)
        write_section("beyond-types", text)
        return
    Path(args.out).mkdir(parents=True, exist_ok=True)
    units = [("trial", s, t) for s in sorted(args.sizes, reverse=True) for t in range(args.trials)]
    units += [("types", args.types_size, r) for r in range(args.types_runs)]
    units = [u for u in units if not _unit_path(args.out, *u).exists()]
    threads = max(1, (os.cpu_count() or 1) // args.workers)
    run_units(_run_and_save, [(args.out, *unit, threads) for unit in units], args.workers)


if __name__ == "__main__":
    main()
