"""E1 of the poker population (Sec. 6.1): how well each model's best response exploits the opponents, by the
number of hands per opponent.

Usage::

    python -m benchmarks.poker [--seeds 10] [--game leduc]      # the points (resumable), then the summary
    python -m benchmarks.poker --summary                          # the summary only

For every K in :data:`SIZES` and seed: every opponent of ``PopulationPoker(game)`` (40 in 4 styles, partner
effects on) plays K hands against the agent (seats alternating, the agent uniform over its legal actions) and
K hands against other opponents are watched (all cards shown at the end); each method's model is fitted on
those hands, and the agent's Bayesian best response to the model's strategy of each opponent (facing the
agent) is scored *exactly* against that opponent's true strategy: chips per hand, the seats alternating,
every deal and history enumerated (no sampling noise). The methods:

* ``random``: the agent uniform over its legal actions; ``equilibrium``: the game's CFR equilibrium (no model);
* ``pooled``: MT-factors with C = 1 (one model for all opponents); ``st-uniform``: ST-factors with the uniform
  prior centre (the paper's standard prior); ``st-pooled``: ST-factors centred on the population (the strong
  ST); ``mt``: MT-factors, C and alpha by holdout; ``mt-true-start``: MT-factors (C = 4) started from the
  true styles;
* ``style``: the best response to the opponent's style's strategy (an oracle library of types, HBA's
  setting); ``true-model``: the best response to the opponent's own true strategy (the ceiling).

Every point is one JSON file ``benchmarks/poker/<game>-K<k>-seed<s>.json`` written atomically (a rerun skips
what is finished); the summary writes ``benchmarks/poker/<game>-summary.csv`` and the ``poker-e1`` section of
``docs/benchmarks.md``, with paired t-tests over the seeds (MT against the strong ST).
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np
from scipy.stats import ttest_rel
from sklearn.exceptions import ConvergenceWarning
from tqdm import tqdm

from mtfactors._io import atomic_write_text, write_csv
from mtfactors.envs.poker import PopulationPoker, equilibrium_strategy
from mtfactors.models import MTFactors, STFactors, most_frequent_assignment, select_model, type_recovery
from mtfactors.planning.opponents import model_strategies, respond, true_strategy, value_against
from mtfactors.planning.poker_solvers import uniform_strategy

from ._report import machine, write_section

OUT = Path(__file__).resolve().parent / "poker"
SIZES = (2, 5, 10, 20, 50, 200)
METHODS = ("random", "equilibrium", "pooled", "st-uniform", "st-pooled", "mt", "mt-true-start", "style",
           "true-model")

def hands(domain, *args, **kwargs):
    """``domain.play_hands(...)`` as the models' Transitions."""
    from mtfactors import Transitions

    return Transitions(*domain.play_hands(*args, **kwargs), object_types=domain.object_types,
                       domain=domain.to_config())



def point(game: str, k: int, seed: int) -> dict:
    domain = PopulationPoker(game=game)
    opponents = range(1, domain.n_factors)
    data = hands(domain, k, k, random_state=seed)
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        models = {
            "pooled": MTFactors(domain, n_components=1, random_state=seed).fit(data),
            "st-uniform": STFactors(domain, prior="uniform").fit(data),
            "st-pooled": STFactors(domain).fit(data),
            "mt": select_model(data, "mt", random_state=seed, domain=domain),
            "mt-true-start": MTFactors(domain, n_components=4, initial_types=domain.object_types[1:],
                                       random_state=seed).fit(data),
        }
    fit_seconds = time.perf_counter() - start
    uniform = (uniform_strategy(domain.game, 0), uniform_strategy(domain.game, 1))
    equilibrium = equilibrium_strategy(game)
    values = {name: [] for name in METHODS}
    for opponent in opponents:
        values["random"].append(value_against(domain, uniform, opponent))
        values["equilibrium"].append(value_against(domain, (equilibrium, equilibrium), opponent))
        for name, model in models.items():
            values[name].append(value_against(domain, respond(domain, *model_strategies(model, domain, opponent)),
                                              opponent))
        style = domain.style_strategies[domain.object_types[opponent], 0]
        values["style"].append(value_against(domain, respond(domain, style[None]), opponent))
        values["true-model"].append(value_against(domain, respond(domain, true_strategy(domain, opponent)[None]),
                                                  opponent))
    mt = models["mt"]
    return {"game": game, "k": k, "seed": seed, "transitions": int(data.n_samples),
            "values": {name: float(np.mean(v)) for name, v in values.items()},
            "ari": type_recovery(most_frequent_assignment(mt.assignments_), domain.object_types),
            "selected": mt.selected_, "fit_seconds": fit_seconds, "seconds": time.perf_counter() - start}


def run(game: str, seeds: int) -> None:
    todo = [(k, seed) for k in SIZES for seed in range(seeds) if not _path(game, k, seed).exists()]
    for k, seed in tqdm(todo, desc=f"poker E1 ({game})", unit="point"):
        atomic_write_text(_path(game, k, seed), json.dumps(point(game, k, seed), indent=1) + "\n")


def _path(game: str, k: int, seed: int) -> Path:
    return OUT / f"{game}-K{k}-seed{seed}.json"


def summary(game: str) -> list[dict]:
    records = [json.loads(path.read_text()) for path in sorted(OUT.glob(f"{game}-K*-seed*.json"))]
    rows = []
    for k in SIZES:
        mine = sorted((r for r in records if r["k"] == k), key=lambda r: r["seed"])
        if not mine:
            continue
        row = {"k": k, "seeds": len(mine), "transitions": int(np.mean([r["transitions"] for r in mine]))}
        for name in METHODS:
            row[name] = float(np.mean([r["values"][name] for r in mine]))
        row["ari"] = float(np.mean([r["ari"] for r in mine]))
        mt, st = ([r["values"][name] for r in mine] for name in ("mt", "st-pooled"))
        row["p_mt_vs_st_pooled"] = float(ttest_rel(mt, st).pvalue) if len(mine) > 1 else None
        rows.append(row)
    return rows


def render(game: str, rows: list[dict]) -> str:
    lines = [f"## Poker population E1: the best response to each model (`benchmarks/poker.py`, {game})", "",
             "Chips per hand of the agent's Bayesian best response to each model's strategy of an opponent, "
             "against that opponent's true strategy (exact, seats alternating), mean over the 40 opponents and "
             "the seeds; K hands per opponent against the agent and K watched. p: paired t-test over the seeds, "
             "MT against the strong ST (`st-pooled`).", "",
             "| K | seeds | " + " | ".join(METHODS) + " | ARI (MT) | p (MT vs st-pooled) |",
             "|---:|---:|" + "---:|" * len(METHODS) + "---:|---:|"]
    for row in rows:
        p = row["p_mt_vs_st_pooled"]
        lines.append(f"| {row['k']} | {row['seeds']} | " + " | ".join(f"{row[name]:.3f}" for name in METHODS)
                     + f" | {row['ari']:.2f} | {'' if p is None else f'{p:.2g}'} |")
    lines += ["", f"Machine: {machine()}."]
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--game", choices=("leduc", "kuhn"), default="leduc")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--summary", action="store_true", help="only the summary of the points already run")
    args = parser.parse_args(argv)
    if not args.summary:
        start = time.perf_counter()
        run(args.game, args.seeds)
        print(f"E1 points in {time.perf_counter() - start:.0f} s")
    rows = summary(args.game)
    if rows:
        write_csv(OUT / f"{args.game}-summary.csv", list(rows[0]), rows)
        write_section(f"poker-e1-{args.game}", render(args.game, rows))


if __name__ == "__main__":
    main()
