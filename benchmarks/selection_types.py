"""Does the holdout selection find the lake's four types? The paper's prior against the pooled-centred one.

For every (size, data set) the paper's holdout (2/3 train, 1/3 validation,
C in {2, 4, 6} x lambda in {1, 0.1, 0.01}, then a refit on all data) runs
twice on the same data and split: with the paper's ridge prior centred on 0,
and with ``shrink_to_pooled=True`` (the ridge centred on the pooled model of
each tuple length). Recorded: the chosen (C, lambda), the adjusted Rand
index of the refitted model's first type sample against the true types, and
the validation log-likelihood of every grid point. Each (size, data set) is
one unit, written atomically to ``benchmarks/selection_types/s{size}-d{k}.json``;
a rerun skips finished units.

``--diagnose`` prints, for one data set, where the validation
log-likelihood of the paper's choice (C = 2, lambda = 1) beats that of
C = 4, lambda = 0.1: by tuple length, for the boat and the objects.

Usage::

    python -m benchmarks.selection_types [--sizes 4000 8000 12000] [--datasets 10] [--workers 2] [--render]
    python -m benchmarks.selection_types --diagnose [--size 8000] [--dataset 0]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from ._report import machine, run_units, write_section

HERE = Path(__file__).resolve().parent
OUT = HERE / "selection_types"

SEED = 2026  # data sets: SeedSequence([SEED, size, k]), apart from every grid stream


def _data(size, dataset):
    from mtfactors import collect_uniform

    return collect_uniform(size, random_state=np.random.default_rng(np.random.SeedSequence([SEED, size, dataset])))


def run_unit(size, dataset):
    from mtfactors.envs.lake import LakeCrossing
    from mtfactors.models import select_model, type_recovery

    lake = LakeCrossing()
    data = _data(size, dataset)
    out = {"size": size, "dataset": dataset, "machine": machine()}
    for name, shrink in (("paper", False), ("pooled-prior", True)):
        start = time.perf_counter()
        model = select_model(data, "mt", random_state=dataset, domain=lake, shrink_to_pooled=shrink)
        out[name] = {
            "C": int(model.selected_["n_components"]), "ridge": float(model.selected_["ridge"]),
            "ari": type_recovery(model.assignments_[0], lake.object_types),
            "grid": [{k: float(v) for k, v in r.items()} for r in model.selection_],
            "seconds": time.perf_counter() - start,
        }
    return out


def _unit_path(out, size, dataset):
    return Path(out) / f"s{size:05d}-d{dataset:02d}.json"


def _run_and_save(out, size, dataset):
    from mtfactors._io import atomic_write_text

    result = run_unit(size, dataset)
    atomic_write_text(_unit_path(out, size, dataset), json.dumps(result, indent=1))
    return (f"s{size} d{dataset}: paper C={result['paper']['C']} ARI {result['paper']['ari']:.2f}; pooled prior "
            f"C={result['pooled-prior']['C']} ARI {result['pooled-prior']['ari']:.2f}")


def render(out=OUT):
    units = [json.loads(p.read_text()) for p in sorted(Path(out).glob("s*-d*.json"))]
    if not units:
        raise ValueError(f"{out}: no results yet; run the script first")
    sizes = sorted({u["size"] for u in units})
    lines = [
        "## Model selection and the types: the paper's ridge prior and the pooled-centred one "
        "(`benchmarks/selection_types.py`)",
        "",
        f"Machine: {units[0]['machine'].rsplit(',', 1)[0]}; "
        f"runs of {min(u['machine'].rsplit(', ', 1)[1] for u in units)}"
        f" to {max(u['machine'].rsplit(', ', 1)[1] for u in units)}. The paper's holdout (2/3 train, 1/3 validation, "
        "C in {2, 4, 6} x lambda in {1, 0.1, 0.01}, refit on all data) on data sets of uniform transitions, with the "
        "ridge prior centred on 0 (the paper) and on the pooled model of each tuple length (`shrink_to_pooled=True`), "
        "same data and split. ARI: adjusted Rand index of the refitted model's first type sample against the true "
        "types (1 = the four types exactly).",
        "",
        "| Size | Data sets | Prior | Chosen C (data sets) | Chosen lambda (data sets) | ARI mean | ARI = 1 "
        "| seconds per selection |",
        "|---:|---:|---|---|---|---:|---:|---:|",
    ]
    for size in sizes:
        part = [u for u in units if u["size"] == size]
        for name in ("paper", "pooled-prior"):
            rows = [u[name] for u in part]
            cs = {c: sum(r["C"] == c for r in rows) for c in sorted({r["C"] for r in rows})}
            lams = {lam: sum(r["ridge"] == lam for r in rows)
                    for lam in sorted({r["ridge"] for r in rows}, reverse=True)}
            ari = np.array([r["ari"] for r in rows])
            lines.append(
                f"| {size} | {len(rows)} | {name} | " + ", ".join(f"{c}: {n}" for c, n in cs.items()) + " | "
                + ", ".join(f"{lam:g}: {n}" for lam, n in lams.items()) + f" | {ari.mean():.2f} | "
                f"{int(np.sum(ari > 0.999))} of {ari.size} | {np.mean([r['seconds'] for r in rows]):.0f} |"
            )
    return "\n".join(lines)


def diagnose(size, dataset):
    """Validation log-likelihood of C = 2, lambda = 1 minus that of C = 4, lambda = 0.1, by kind of row."""
    from mtfactors.envs.lake import LakeCrossing
    from mtfactors.models import MTFactors

    lake = LakeCrossing()
    data = _data(size, dataset)
    train, validation = data.split(2 / 3, np.random.default_rng(dataset))

    def per_row(model):
        """Log-density of every (transition, factor) of the validation third, and its tuple length."""
        return model.row_log_likelihood(validation, 0), (lake.dependency(validation.states) >= 0).sum(-1)

    lines = [f"size {size}, data set {dataset}: validation log-likelihood, C = 2, lambda = 1 minus C = 4, lambda = 0.1"]
    for shrink in (False, True):
        two, full = per_row(MTFactors(lake, n_components=2, ridge=1.0, random_state=dataset,
                                      shrink_to_pooled=shrink).fit(train))
        four, _ = per_row(MTFactors(lake, n_components=4, ridge=0.1, random_state=dataset,
                                    shrink_to_pooled=shrink).fit(train))
        diff = two - four
        boat = np.broadcast_to(lake.object_types == 0, diff.shape)
        lines.append(f"  {'pooled prior' if shrink else 'paper prior'}: total {diff.sum():.0f}")
        for length in (1, 2, 3):
            for who, mask in (("boat", boat), ("objects", ~boat)):
                rows = (full == length) & mask
                if rows.any():
                    lines.append(f"    tuple length {length}, {who}: {rows.sum()} rows, "
                                 f"difference {diff[rows].sum():.0f}"
                                 f" (mean {diff[rows].mean():.2f}, largest {diff[rows].max():.0f})")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[4000, 8000, 12000])
    parser.add_argument("--datasets", type=int, default=10)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default=str(OUT))
    parser.add_argument("--render", action="store_true", help="only write the docs section from the files present")
    parser.add_argument("--diagnose", action="store_true", help="only print the row breakdown of one data set")
    parser.add_argument("--size", type=int, default=8000)
    parser.add_argument("--dataset", type=int, default=0)
    args = parser.parse_args(argv)
    if args.diagnose:
        print(diagnose(args.size, args.dataset))
        return
    if args.render:
        text = render(args.out)
        print(text)
        write_section("selection-types", text)
        return
    Path(args.out).mkdir(parents=True, exist_ok=True)
    units = [(s, k) for s in sorted(args.sizes) for k in range(args.datasets)
             if not _unit_path(args.out, s, k).exists()]
    run_units(_run_and_save, [(args.out, size, k) for size, k in units], args.workers)


if __name__ == "__main__":
    main()
