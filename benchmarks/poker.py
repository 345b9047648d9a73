"""E1 of the poker population (Sec. 6.1): how well each model's best response exploits the opponents, by the
number of hands per opponent.

Usage::

    python -m benchmarks.poker [--seeds 10] [--game leduc] [--workers 2 | --scheduler ADDRESS]
    python -m benchmarks.poker --summary                          # the summary only

The points are jobs of the experiment's machinery (:func:`mtfactors.experiments.backends.execute`: this
process, local worker processes, or a Dask cluster); each is deterministic, so any split gives the same files.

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

from mtfactors import Transitions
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


#: E1: the hands per opponent whose co-assignments of the opponents are drawn (Figure 5's analogue).
COASSIGNMENT_SIZES = (5, 20)


def types_point(game: str, k: int, seed: int) -> dict:
    """E1's MT-factors at ``k`` hands per opponent and ``seed`` again (the same data and fit as :func:`point`):
    how often two opponents share a type (``coassignment_``), for the figure of the grouping."""
    domain = PopulationPoker(game=game)
    data = hands(domain, k, k, random_state=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        mt = select_model(data, "mt", random_state=seed, domain=domain)
    return {"game": game, "k": k, "seed": seed, "coassignment": mt.coassignment_.tolist(),
            "object_types": domain.object_types[1:].tolist(),
            "ari": type_recovery(most_frequent_assignment(mt.assignments_), domain.object_types)}


#: E2: the hands of a newcomer after which its type posterior and the responses are scored.
NEWCOMER_HANDS = tuple(range(26)) + (50, 100)
#: E2: the newcomer's first hands over which the goals average (the responses after 0..24 of its hands).
FIRST_HANDS = 25
#: E2: the hands per opponent of the population MT-factors is fitted on.
POPULATION_HANDS = 50


def newcomers(game: str, seed: int) -> dict:
    """E2: MT-factors fitted on the population (``POPULATION_HANDS`` hands per opponent, C = 4), then 40 new
    individuals (another draw of the styles and their perturbations) each take an opponent's place and play the
    agent (uniform over its legal actions) hand after hand; after ``n`` of its hands the agent's best response
    to the newcomer is scored exactly against its true strategy, from: MT's type posterior of the newcomer
    (``type_posterior`` of its rows, no refit) over the fitted types' strategies; the strong ST (the newcomer's
    own Dirichlet table centred on the population: ST-factors fitted on the population's and the newcomer's
    hands); MT given the newcomer's true type (the oracle library); the newcomer's true strategy."""
    domain = PopulationPoker(game=game)
    population = hands(domain, POPULATION_HANDS, POPULATION_HANDS, random_state=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        mt = MTFactors(domain, n_components=4, random_state=seed).fit(population)
    st_population = STFactors(domain).fit(population)
    centre = st_population.family_.centre(2)  # the population's table facing a partner: the strong ST's centre
    fresh = PopulationPoker(game=game, individual_seed=1000 + seed, shuffle_seed=1000 + seed)
    found = most_frequent_assignment(mt.assignments_)
    label = {style: int(np.bincount(found[domain.object_types[1:] == style]).argmax()) for style in range(1, 5)}
    equilibrium = equilibrium_strategy(game)
    rng = np.random.default_rng(seed)
    last = max(NEWCOMER_HANDS)
    values: dict[str, list[list[float]]] = {name: [] for name in ("equilibrium", "mt", "st-pooled", "mt-true-type",
                                                                  "true-model")}
    for slot in range(1, domain.n_factors):
        # the newcomer's hands against the agent, one by one (the agent alternating seats, uniform)
        states, actions, following = _newcomer_hands(fresh, slot, last, rng)
        per_hand = _hand_index(fresh, states, following)
        truth = true_strategy(fresh, slot)
        ceiling = value_against(fresh, respond(fresh, truth[None]), slot)
        mt_strategies = {t: model_strategies_of_type(mt, domain, slot, t) for t in range(1, mt.n_components + 1)}
        oracle = mt_strategies[label[int(fresh.object_types[slot])]]
        curves = {name: [] for name in values}
        for n in NEWCOMER_HANDS:
            rows = per_hand < n
            if n == 0:  # before its first hand: the types' prior (uniform)
                posterior = np.full(mt.n_components, 1.0 / mt.n_components)
            else:
                seen = Transitions(states[rows], actions[rows], following[rows], domain=domain.to_config())
                posterior = mt.type_posterior(seen, slot)
            strategies = np.stack([mt_strategies[t] for t in range(1, mt.n_components + 1)])
            curves["mt"].append(value_against(fresh, respond(fresh, strategies, posterior), slot))
            curves["st-pooled"].append(value_against(fresh, respond(fresh, _strong_st(
                fresh, slot, states[rows], following[rows], centre, st_population.alpha)[None]), slot))
            curves["mt-true-type"].append(value_against(fresh, respond(fresh, oracle[None]), slot))
            curves["equilibrium"].append(value_against(fresh, (equilibrium, equilibrium), slot))
            curves["true-model"].append(ceiling)
        for name, curve in curves.items():
            values[name].append(curve)
    return {"game": game, "seed": seed, "hands": list(NEWCOMER_HANDS),
            "values": {name: np.mean(v, axis=0).tolist() for name, v in values.items()}}


#: E2b: the newcomer's hands against other opponents the agent watches before it plays.
SCOUT_HANDS = 20


def scouting(game: str, seed: int, partner_effects: bool) -> dict:
    """E2b: MT-factors fitted on the population (``POPULATION_HANDS`` hands per opponent against the agent and as
    many watched) with the partner's type in its rows (``(c_f, c_partner)``, the paper's chatters) and without
    (``(c_f)``, partner-agnostic); then each opponent in turn is replaced by a newcomer (another draw), whose
    ``SCOUT_HANDS`` hands against other opponents are watched; its type posterior under each model, and the
    agent's best response to the posterior's mixture of the types' strategies facing the agent, scored exactly."""
    aware = PopulationPoker(game=game, partner_effects=partner_effects)
    agnostic = PopulationPoker(game=game, partner_effects=partner_effects, partner_in_rows=False)
    population = hands(aware, POPULATION_HANDS, POPULATION_HANDS, random_state=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        models = {"aware": (MTFactors(aware, n_components=4, random_state=seed).fit(population), aware),
                  "agnostic": (MTFactors(agnostic, n_components=4, random_state=seed).fit(population), agnostic)}
    fresh = PopulationPoker(game=game, partner_effects=partner_effects, individual_seed=2000 + seed,
                            shuffle_seed=2000 + seed)
    rng = np.random.default_rng(seed)
    equilibrium = equilibrium_strategy(game)
    values: dict[str, list[float]] = {"aware": [], "agnostic": [], "true-model": [], "equilibrium": []}
    for slot in range(1, aware.n_factors):
        world = aware.with_newcomer(slot, fresh)
        others = 1 + (slot - 1 + rng.integers(1, aware.n_factors - 1, size=SCOUT_HANDS)) % (aware.n_factors - 1)
        first = np.where(np.arange(SCOUT_HANDS) % 2 == 0, slot, others)
        second = np.where(np.arange(SCOUT_HANDS) % 2 == 0, others, slot)
        states, actions, following, _ = world.play_tables(first, second, rng)
        seen = Transitions(states, actions, following, domain=aware.to_config())
        for name, (model, domain) in models.items():
            posterior = model.type_posterior(seen, slot)
            strategies = np.stack([model_strategies_of_type(model, domain, slot, t)
                                   for t in range(1, model.n_components + 1)])
            values[name].append(value_against(world, respond(world, strategies, posterior), slot))
        values["true-model"].append(value_against(world, respond(world, true_strategy(world, slot)[None]), slot))
        values["equilibrium"].append(value_against(world, (equilibrium, equilibrium), slot))
    return {"game": game, "seed": seed, "partner_effects": partner_effects, "scout_hands": SCOUT_HANDS,
            "values": {name: float(np.mean(v)) for name, v in values.items()}}


#: E3: rollouts per action of the lookahead, and its draws per information set (the induced strategy's).
LOOKAHEAD_ROLLOUTS = 8
LOOKAHEAD_DRAWS = 2
#: E3: the rollout policies the lookahead improves on.
ROLLOUT_POLICIES = ("random", "equilibrium")


def lookahead_check(game: str, seed: int) -> dict:
    """E3, the generic lookahead as a cross-check of the exact best response, all on one model: MT-factors (C = 4)
    fitted on ``POPULATION_HANDS`` hands per opponent; for each rollout policy (uniform legal play, the
    equilibrium) the lookahead with ``LOOKAHEAD_ROLLOUTS`` rollouts per action to the hand's end on the model
    (its rollouts drawing the opponent's card and type sample from the model's posterior given the agent's view,
    common random numbers, no leaf value); against every opponent's true strategy, the exact values of the
    rollout policy and of the Bayesian best response to the model, and the lookahead's: the exact value of its
    induced strategy (its action frequencies over ``LOOKAHEAD_DRAWS`` calls at every information set of the
    agent, an unbiased estimate of its value in play)."""
    from mtfactors.planning import LookaheadPolicy, RandomPolicy, ZeroQ
    from mtfactors.planning.opponents import HiddenCardPosterior, StrategyPolicy, induced_strategy

    domain = PopulationPoker(game=game)
    population = hands(domain, POPULATION_HANDS, POPULATION_HANDS, random_state=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        mt = MTFactors(domain, n_components=4, random_state=seed).fit(population)
    equilibrium = equilibrium_strategy(game)
    strategies = {"random": (uniform_strategy(domain.game, 0), uniform_strategy(domain.game, 1)),
                  "equilibrium": (equilibrium, equilibrium)}
    policies = {"random": RandomPolicy(domain), "equilibrium": StrategyPolicy(domain, strategies["equilibrium"])}
    opponents = range(1, domain.n_factors)
    start = time.perf_counter()
    values = {"best-response": [value_against(domain, respond(domain, *model_strategies(mt, domain, o)), o)
                                for o in opponents]}
    for name in ROLLOUT_POLICIES:
        lookahead = LookaheadPolicy(mt, ZeroQ(domain.n_actions), depth=domain.max_steps,
                                    n_rollouts=LOOKAHEAD_ROLLOUTS, domain=domain, rollout_policy=policies[name],
                                    common_random_numbers=True, hidden_posterior=HiddenCardPosterior(domain, mt))
        values[name] = [value_against(domain, strategies[name], o) for o in opponents]
        values[f"lookahead-{name}"] = [value_against(domain, induced_strategy(
            lookahead, domain, o, LOOKAHEAD_DRAWS, random_state=np.random.default_rng([seed, o])), o)
            for o in opponents]
    return {"game": game, "seed": seed, "rollouts": LOOKAHEAD_ROLLOUTS, "draws": LOOKAHEAD_DRAWS,
            "values": {name: float(np.mean(v)) for name, v in values.items()},
            "seconds": time.perf_counter() - start}


def model_strategies_of_type(model: MTFactors, domain: PopulationPoker, slot: int, type_: int) -> np.ndarray:
    """MT-factors' strategy of an opponent of type ``type_`` facing the agent, read at ``slot``'s place."""
    assignments = np.array(model.assignments_[:1])
    assignments[0, slot - 1] = type_
    return model_strategies(model.with_assignments(assignments), domain, slot)[0][0]


def _strong_st(domain: PopulationPoker, slot: int, states: np.ndarray, following: np.ndarray, centre: np.ndarray,
               alpha: float) -> np.ndarray:
    """The strong ST's strategy of a newcomer: its own counts per information set, Dirichlet-smoothed toward the
    population's table (``(n + alpha pi) / (N + alpha)``, ST-factors' estimator of its tuple with the population's
    pooled centre), as a behaviour strategy (n_infosets, 3)."""
    from mtfactors.envs.poker import ACTION

    dependency = domain.dependency(states)
    acting = dependency[:, slot, 0] == slot
    infoset = domain.context_map.encode(states[acting, slot][:, None], np.ones(int(acting.sum()), dtype=np.int64))
    chosen = following[acting, slot, ACTION].astype(np.int64)
    counts = np.zeros(centre.shape)
    np.add.at(counts, (infoset, chosen), 1.0)
    theta = (counts + alpha * centre) / (counts.sum(-1, keepdims=True) + alpha)
    legal = domain.game.infoset_legal
    table = np.where(legal, theta, 0.0)
    return np.where(legal.any(-1, keepdims=True), table / np.maximum(table.sum(-1, keepdims=True), 1e-300), 0.0)


def _newcomer_hands(domain: PopulationPoker, slot: int, n: int, rng: np.random.Generator):
    """``n`` hands of ``slot`` against the agent (seats alternating), every step hand after hand: states, actions,
    next states."""
    first = np.where(np.arange(n) % 2 == 0, 0, slot)
    second = np.where(np.arange(n) % 2 == 0, slot, 0)
    states, actions, following, hand = domain.play_tables(first, second, rng)
    order = np.argsort(hand, kind="stable")
    return states[order], actions[order], following[order]


def _hand_index(domain: PopulationPoker, states: np.ndarray, following: np.ndarray) -> np.ndarray:
    """The hand of every step of hands laid out one after the other (a new hand after each terminal step)."""
    ended = domain.terminal(following)
    return np.r_[0, np.cumsum(ended)[:-1]]


def poker_job(job: dict, config: dict, threads: int = 1) -> dict:
    """One point of E1, E2, E2b or E3 (a job of :func:`mtfactors.experiments.backends.execute`)."""
    game = config["game"]
    if job["kind"] == "e1":
        return point(game, job["k"], job["seed"])
    if job["kind"] == "e2":
        return newcomers(game, job["seed"])
    if job["kind"] == "e3":
        return lookahead_check(game, job["seed"])
    if job["kind"] == "types":
        return types_point(game, job["k"], job["seed"])
    return scouting(game, job["seed"], job["partner_effects"])


def job_name(job: dict) -> str:
    """The file name (without ``.json``) of a job's result."""
    if job["kind"] == "e1":
        return f"K{job['k']}-seed{job['seed']}"
    if job["kind"] == "e2":
        return f"E2-seed{job['seed']}"
    if job["kind"] == "e3":
        return f"E3-seed{job['seed']}"
    if job["kind"] == "types":
        return f"types-K{job['k']}-seed{job['seed']}"
    return f"E2b-{'partners' if job['partner_effects'] else 'no-partners'}-seed{job['seed']}"


#: The experiments of the script, in the order they run.
EXPERIMENTS = ("e1", "e2", "e2b", "e3", "types")


def jobs_of(experiments: tuple[str, ...], seeds: int) -> list[dict]:
    """Every point of the experiments."""
    out = []
    for experiment in experiments:
        if experiment == "e1":
            out += [{"kind": "e1", "k": k, "seed": seed} for k in SIZES for seed in range(seeds)]
        elif experiment == "types":
            out += [{"kind": "types", "k": k, "seed": seed} for k in COASSIGNMENT_SIZES for seed in range(seeds)]
        elif experiment == "e2b":
            out += [{"kind": "e2b", "seed": seed, "partner_effects": effects} for effects in (True, False)
                    for seed in range(seeds)]
        else:
            out += [{"kind": experiment, "seed": seed} for seed in range(seeds)]
    return out


def run(game: str, seeds: int, workers: int = 1, scheduler: str | None = None,
        experiments: tuple[str, ...] = EXPERIMENTS) -> None:
    """Every point not yet done, in ``workers`` local processes (or on a Dask ``scheduler``), each written as it
    finishes."""
    from mtfactors.experiments.backends import execute

    todo = [job for job in jobs_of(experiments, seeds) if not (OUT / f"{game}-{job_name(job)}.json").exists()]
    with tqdm(total=len(todo), desc=f"poker {', '.join(experiments)} ({game})", unit="point") as bar:
        for job, result in execute(todo, {"game": game}, workers, scheduler, function=poker_job, name=job_name):
            atomic_write_text(OUT / f"{game}-{job_name(job)}.json", json.dumps(result, indent=1) + "\n")
            bar.update()


def e2b_summary(game: str) -> dict | None:
    """The partner-aware against the partner-agnostic model after watched hands, with and without partner effects."""
    out = {}
    for effects in (True, False):
        records = [json.loads(p.read_text()) for p in sorted(OUT.glob(
            f"{game}-E2b-{'partners' if effects else 'no-partners'}-seed*.json"))]
        if not records:
            return None
        aware = np.array([r["values"]["aware"] for r in records])
        agnostic = np.array([r["values"]["agnostic"] for r in records])
        difference = aware - agnostic
        half = (float(2.262 * difference.std(ddof=1) / np.sqrt(difference.size)) if difference.size > 1
                else float("nan"))  # the t quantile of 9 degrees of freedom at 97.5%; exact for 10 seeds
        out["partners" if effects else "no-partners"] = {
            "seeds": len(records), "aware": float(aware.mean()), "agnostic": float(agnostic.mean()),
            "difference": float(difference.mean()), "interval": [float(difference.mean() - half),
                                                                 float(difference.mean() + half)],
            "p": float(ttest_rel(aware, agnostic).pvalue) if difference.size > 1 else None,
            "true-model": float(np.mean([r["values"]["true-model"] for r in records])),
            "equilibrium": float(np.mean([r["values"]["equilibrium"] for r in records]))}
    return out


def e3_summary(game: str) -> dict | None:
    """The lookahead against its rollout policy and the best response to the same model (means over the seeds,
    paired t-tests, and the seeds where it lies strictly between)."""
    records = [json.loads(path.read_text()) for path in sorted(OUT.glob(f"{game}-E3-seed*.json"))]
    if not records:
        return None
    values = {name: np.array([r["values"][name] for r in records]) for name in records[0]["values"]}
    out: dict = {"seeds": len(records), "rollouts": records[0]["rollouts"], "draws": records[0]["draws"],
                 "best-response": float(values["best-response"].mean()),
                 "seconds": float(np.sum([r["seconds"] for r in records]))}
    for name in ROLLOUT_POLICIES:
        base, planned, best = values[name], values[f"lookahead-{name}"], values["best-response"]
        two = len(records) > 1
        out[name] = {"base": float(base.mean()), "lookahead": float(planned.mean()),
                     "between": int(((base < planned) & (planned < best)).sum()),
                     "p_vs_base": float(ttest_rel(planned, base).pvalue) if two else None,
                     "p_vs_best_response": float(ttest_rel(planned, best).pvalue) if two else None}
    return out


def e2_summary(game: str) -> dict | None:
    """The newcomers' curves (mean over the seeds) and the goals over their first ``FIRST_HANDS`` hands."""
    records = [json.loads(path.read_text()) for path in sorted(OUT.glob(f"{game}-E2-seed*.json"))]
    if not records:
        return None
    hands_ = records[0]["hands"]
    first = [i for i, n in enumerate(hands_) if n < FIRST_HANDS]
    per_seed = {name: np.array([[r["values"][name][i] for i in first] for r in records]).mean(axis=1)
                for name in records[0]["values"]}
    gain = {name: float((per_seed[name].mean() - per_seed["equilibrium"].mean())
                        / (per_seed["true-model"].mean() - per_seed["equilibrium"].mean()))
            for name in ("mt", "st-pooled", "mt-true-type")}
    return {"seeds": len(records), "hands": hands_,
            "curves": {name: np.mean([r["values"][name] for r in records], axis=0).tolist()
                       for name in records[0]["values"]},
            "first_hands_mean": {name: float(v.mean()) for name, v in per_seed.items()},
            "share_of_true_advantage": gain,
            "mt_vs_true_type": float(per_seed["mt"].mean() / per_seed["mt-true-type"].mean() - 1),
            "p_mt_vs_st_pooled": float(ttest_rel(per_seed["mt"], per_seed["st-pooled"]).pvalue)
            if len(records) > 1 else None}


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
    e2 = e2_summary(game)
    if e2 is not None:
        mean, share = e2["first_hands_mean"], e2["share_of_true_advantage"]
        p = e2["p_mt_vs_st_pooled"]
        lines += ["", f"**E2, newcomers** ({e2['seeds']} seeds; MT-factors fitted on {POPULATION_HANDS} hands per "
                  "population opponent, then 40 new individuals of new styles' draws, each scored after each of its "
                  f"first hands): mean chips per hand over the first {FIRST_HANDS} hands, and the share of the "
                  "True-Model's advantage over the equilibrium, (v - v_eq) / (v_True - v_eq):", "",
                  "| method | mean over the first hands | share of the True-Model's advantage |", "|---|---:|---:|"]
        for name in ("equilibrium", "st-pooled", "mt", "mt-true-type", "true-model"):
            shown = f"{share[name]:.2f}" if name in share else ""
            lines.append(f"| {name} | {mean[name]:.3f} | {shown} |")
        lines += ["", f"MT against MT given the true type: {100 * e2['mt_vs_true_type']:+.1f}%; MT against the strong "
                  f"ST, paired over the seeds: p = {'' if p is None else f'{p:.2g}'}. After n hands (mean over the "
                  "seeds): " + ", ".join(f"n={n}: MT {e2['curves']['mt'][i]:.3f}, ST {e2['curves']['st-pooled'][i]:.3f}"
                                         for i, n in enumerate(e2["hands"]) if n in (0, 1, 5, 25, 100)) + "."]
    e2b = e2b_summary(game)
    if e2b is not None:
        lines += ["", f"**E2b, watched newcomers** ({SCOUT_HANDS} watched hands of a newcomer against other "
                  "opponents, then the best response to its type posterior; MT-factors C = 4 with the partner's type "
                  "in its rows (aware) and without (agnostic)):", "",
                  "| partner effects | seeds | aware | agnostic | difference (95% interval) | p | True-Model | "
                  "equilibrium |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
        for key, shown in (("partners", "on"), ("no-partners", "off")):
            row = e2b[key]
            p = row["p"]
            lines.append(f"| {shown} | {row['seeds']} | {row['aware']:.3f} | {row['agnostic']:.3f} | "
                         f"{row['difference']:+.3f} ({row['interval'][0]:+.3f}, {row['interval'][1]:+.3f}) | "
                         f"{'' if p is None else f'{p:.2g}'} | {row['true-model']:.3f} | {row['equilibrium']:.3f} |")
    e3 = e3_summary(game)
    if e3 is not None:
        lines += ["", f"**E3, the generic lookahead on the same model** ({e3['seeds']} seeds; MT-factors C = 4 on "
                  f"{POPULATION_HANDS} hands per opponent; {e3['rollouts']} rollouts per action to the hand's end, the "
                  "opponent's card and type sample drawn from the model's posterior; the lookahead's value is the "
                  f"exact value of its induced strategy, {e3['draws']} calls per information set): mean chips per hand "
                  "over the 40 opponents. The exact best response to the model: "
                  f"{e3['best-response']:.3f}.", "",
                  "| rollout policy | its value | the lookahead's | seeds strictly between | p vs the rollout "
                  "policy | p vs the best response |", "|---|---:|---:|---:|---:|---:|"]
        for name in ROLLOUT_POLICIES:
            row = e3[name]
            p_base, p_best = ("" if row[key] is None else f"{row[key]:.2g}" for key in ("p_vs_base",
                                                                                      "p_vs_best_response"))
            lines.append(f"| {name} | {row['base']:.3f} | {row['lookahead']:.3f} | {row['between']} of "
                         f"{e3['seeds']} | {p_base} | {p_best} |")
    lines += ["", f"Machine: {machine()}."]
    return "\n".join(lines)


FIGURES = Path(__file__).resolve().parent.parent / "docs" / "figures"
#: E1's curves in the figure, with their labels.
CURVES = {"true-model": "True-Model (ceiling)", "style": "oracle library of styles", "mt": "MT-factors",
          "st-pooled": "strong ST", "pooled": "one pooled model (C = 1)", "st-uniform": "ST, uniform prior",
          "equilibrium": "equilibrium"}


def figures(game: str) -> list[Path]:
    """E1's chips per hand against K, E2's newcomer curves and the co-assignments of the opponents (ordered by
    style), as PNGs in ``docs/figures`` (each written atomically); the figures whose points exist."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mtfactors._io import save_figure
    from mtfactors.experiments.figures import plot_coassignment

    written = []
    records = [json.loads(path.read_text()) for path in sorted(OUT.glob(f"{game}-K*-seed*.json"))]
    if records:
        figure, axes = plt.subplots(figsize=(7.2, 3.8))
        sizes = [k for k in SIZES if any(r["k"] == k for r in records)]
        for name, label in CURVES.items():
            per_k = [np.array([r["values"][name] for r in records if r["k"] == k]) for k in sizes]
            means = np.array([v.mean() for v in per_k])
            errors = np.array([v.std(ddof=1) / np.sqrt(v.size) if v.size > 1 else 0.0 for v in per_k])
            style = "--" if name in ("true-model", "style", "equilibrium") else "-"
            axes.errorbar(sizes, means, yerr=errors, linestyle=style, marker="o", markersize=3, capsize=2,
                          label=label)
        axes.set_xscale("log")
        axes.set_xlabel("hands per opponent against the agent (K; as many watched)")
        axes.set_ylabel("chips per hand")
        axes.set_title(f"E1 ({game}): the best response to each model against the true opponents")
        axes.grid(alpha=0.3)
        axes.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0,
                    title="mean ± s.e. over the seeds", title_fontsize=8)
        save_figure(figure, FIGURES / f"poker_{game}_e1.png")
        plt.close(figure)
        written.append(FIGURES / f"poker_{game}_e1.png")
    e2 = e2_summary(game)
    if e2 is not None:
        figure, axes = plt.subplots(figsize=(7.2, 3.8))
        shown = [i for i, n in enumerate(e2["hands"]) if n <= FIRST_HANDS]
        for name, label in (("true-model", "True-Model (ceiling)"), ("mt-true-type", "MT given the true type"),
                            ("mt", "MT-factors (type posterior)"), ("st-pooled", "strong ST"),
                            ("equilibrium", "equilibrium")):
            axes.plot([e2["hands"][i] for i in shown], [e2["curves"][name][i] for i in shown], marker="o",
                      markersize=3, linestyle="--" if name in ("true-model", "equilibrium") else "-", label=label)
        axes.set_xlabel("the newcomer's hands against the agent so far")
        axes.set_ylabel("chips per hand")
        axes.set_title(f"E2 ({game}): 40 newcomers, mean over {e2['seeds']} seeds")
        axes.grid(alpha=0.3)
        axes.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
        save_figure(figure, FIGURES / f"poker_{game}_e2.png")
        plt.close(figure)
        written.append(FIGURES / f"poker_{game}_e2.png")
    for k in COASSIGNMENT_SIZES:
        points = [json.loads(path.read_text()) for path in sorted(OUT.glob(f"{game}-types-K{k}-seed*.json"))]
        if not points:
            continue
        types = np.array(points[0]["object_types"])
        order = np.argsort(types, kind="stable")
        mean = np.mean([np.array(p["coassignment"]) for p in points], axis=0)[np.ix_(order, order)]
        path = FIGURES / f"poker_{game}_coassignment_K{k}.png"
        plot_coassignment(mean, path, true_types=types[order],
                          title=f"Opponents sharing a type, K = {k} (mean over {len(points)} seeds; "
                          f"ARI {np.mean([p['ari'] for p in points]):.2f})")
        written.append(path)
    return written


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--game", choices=("leduc", "kuhn"), default="leduc")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--workers", type=int, default=1, help="local worker processes (default 1)")
    parser.add_argument("--scheduler", default=None, help="a Dask scheduler's address (instead of --workers)")
    parser.add_argument("--summary", action="store_true", help="only the summary of the points already run")
    parser.add_argument("--experiments", default=",".join(EXPERIMENTS),
                        help=f"which to run, comma-separated (default all: {','.join(EXPERIMENTS)})")
    args = parser.parse_args(argv)
    experiments = tuple(part.strip() for part in args.experiments.split(",") if part.strip())
    unknown = sorted(set(experiments) - set(EXPERIMENTS))
    if unknown or not experiments:
        parser.error(f"--experiments must be some of {','.join(EXPERIMENTS)}, got {args.experiments!r}")
    if not args.summary:
        start = time.perf_counter()
        run(args.game, args.seeds, args.workers, args.scheduler, experiments)
        print(f"{', '.join(experiments)} points in {time.perf_counter() - start:.0f} s")
    rows = summary(args.game)
    if rows:
        write_csv(OUT / f"{args.game}-summary.csv", list(rows[0]), rows)
        write_section(f"poker-e1-{args.game}", render(args.game, rows))
    for path in figures(args.game):
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
