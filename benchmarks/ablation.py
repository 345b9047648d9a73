"""Why the learned lookaheads lag the True-Model: swap one part of the rollout model at a time.

For every (size, trial) the data, the agent model (ST-factors), the
Q-function and the MT-factors model are those of the paper grid's trial job
(the same seeds, ``mtfactors.experiments.grid.job_seed``), so the
"learned" rows reproduce the grid's numbers. Then the lookahead (depth 5,
4 rollouts, 100 episodes with the grid's evaluation seeds) runs with:

* ``learned``: the learned model as it is (the paper's MT or ST lookahead);
* ``boat-alone-true``: (a) the boat's rows without an object in its tuple
  (its own no-interaction motion) from the simulator, everything else learned;
* ``rest-true``: (b) the boat alone learned, everything else (the boat's
  interactions and every object) from the simulator;
* ``noise-off``: (c) the learned model's means (``noise_scale=0``);
* ``simulator-noise``: (c) the learned means plus the simulator's noise
  (its diagonal standard deviations instead of the learned covariances);
* ``q-true``: (d) the Q-function fitted on the simulator's boat alone
  instead of the learned agent model's;
* ``crn``: (e) common random numbers: every action's rollout ``r`` sees the
  same noise (``common_random_numbers=True``).

and, as references, the True-Model (the simulator) with the trial's
Q-function and with the simulator-boat Q-function. Each (size, trial) is one
unit, written atomically to ``benchmarks/ablation/s{size}-t{trial}.json`` as
it finishes; a rerun skips finished units.

Usage::

    python -m benchmarks.ablation [--sizes 4000 12000] [--trials 5] [--workers 2] [--render]
    python -m benchmarks.ablation --preset tiny --sizes 200 --trials 1 --workers 1 --out /tmp/ablation  # smoke

``--render`` writes the table (mean and std over trials of value, success and
mean length of the successful episodes) into the ``ablation`` section of
``docs/benchmarks.md`` from the files present.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from ._report import machine, run_units, write_section

HERE = Path(__file__).resolve().parent
OUT = HERE / "ablation"

VARIANTS = ("learned", "boat-alone-true", "rest-true", "noise-off", "simulator-noise", "q-true", "crn")
REFERENCES = ("true-model", "true-model-q-true")


class Hybrid:
    """A rollout model that takes each factor's next state from a learned model or from the simulator.

    Parameters
    ----------
    learned : STFactors or MTFactors (fitted)
    simulator : LakeCrossing
    boat_alone, rest : {"learned", "true"}
        Who moves the boat's rows without an object in its tuple, and every
        other row (the boat with objects, and the objects).
    noise : {"model", "simulator"}
        The learned rows' noise: the learned covariances, or the simulator's
        diagonal standard deviations around the learned means.
    """

    def __init__(self, learned, simulator, *, boat_alone="learned", rest="learned", noise="model"):
        self.learned, self.simulator = learned, simulator
        self.boat_alone, self.rest, self.noise = boat_alone, rest, noise
        self.n_type_samples = learned.n_type_samples

    def sample_next(self, states, actions, rng, *, type_sample=None):
        rng = np.random.default_rng(rng)
        noise = rng.standard_normal(np.shape(states))
        return self.transition_with_noise(states, actions, noise, type_sample=type_sample)

    def transition_with_noise(self, states, actions, noise, *, type_sample=None):
        states = np.ascontiguousarray(states, dtype=float)
        actions = np.ascontiguousarray(actions)
        if self.noise == "simulator":
            means = self.learned.transition_with_noise(states, actions, np.zeros_like(states), type_sample=type_sample)
            learned = means + noise * np.asarray(self.simulator.params.noise_std)
        else:
            learned = self.learned.transition_with_noise(states, actions, noise, type_sample=type_sample)
        if self.boat_alone == "learned" and self.rest == "learned":
            return learned
        true = self.simulator.transition_with_noise(states, actions, np.ascontiguousarray(noise))
        dependency = self.simulator.dependency(states)
        boat_alone = (dependency[..., 0, :] >= 0).sum(-1) == 1
        use_true = np.full(states.shape[:-1], self.rest == "true")
        use_true[..., 0] = np.where(boat_alone, self.boat_alone == "true", self.rest == "true")
        return np.where(use_true[..., None], true, learned)


def run_unit(size, trial, threads, preset="paper"):
    """Every variant and reference of one (size, trial): a JSON-ready dict."""
    from threadpoolctl import threadpool_limits

    from mtfactors._threads import numba_threads
    from mtfactors.experiments import resolve_config
    from mtfactors.experiments.jobs import evaluate_policy, fit_q_function, select, trial_data, trial_domain
    from mtfactors.planning import LookaheadPolicy

    config = resolve_config(preset)
    look = config["lookahead"]
    out = {"preset": preset, "size": size, "trial": trial,
           "started": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "rows": []}
    start = time.perf_counter()
    with threadpool_limits(limits=1), numba_threads(threads):
        domain = trial_domain(config)
        data = trial_data(config, domain, "data", size, trial)
        agent_model = select(config, data, domain, "st", size, trial, stream="st-fit")

        q_function = fit_q_function(config, agent_model, domain, size, trial, threads)
        q_true = fit_q_function(config, domain, domain, size, trial, threads, stream="q-true")
        models = {"st": agent_model, "mt": select(config, data, domain, "mt", size, trial)}
        out["mt_chosen"] = {"n_components": int(models["mt"].n_components), "ridge": float(models["mt"].ridge)}
        out["st_chosen"] = {"ridge": float(agent_model.ridge)}

        def evaluation(name, model_name, policy):
            # The grid's evaluation seeds: stream = the method ("mt", "st", "true-model").
            t = time.perf_counter()
            result = evaluate_policy(config, policy, domain, model_name, size, trial)
            success = np.asarray(result["success"], dtype=bool)
            lengths = np.asarray(result["lengths"], dtype=float)
            out["rows"].append({
                "method": model_name, "variant": name, "value": float(np.mean(result["returns"])),
                "success": float(success.mean()), "mean_length": float(lengths.mean()),
                "success_mean_length": float(lengths[success].mean()) if success.any() else None,
                "seconds": time.perf_counter() - t,
            })
            print(f"s{size} t{trial} {model_name} {name}: value {out['rows'][-1]['value']:.3f} "
                  f"success {out['rows'][-1]['success']:.2f}", flush=True)

        depth, rollouts = look["depth"], look["n_rollouts"]
        for model_name, model in models.items():
            variants = {
                "learned": LookaheadPolicy(model, q_function, depth, rollouts, domain),
                "boat-alone-true": LookaheadPolicy(Hybrid(model, domain, boat_alone="true"), q_function, depth,
                                                   rollouts, domain),
                "rest-true": LookaheadPolicy(Hybrid(model, domain, rest="true"), q_function, depth, rollouts, domain),
                "noise-off": LookaheadPolicy(model, q_function, depth, rollouts, domain, noise_scale=0.0),
                "simulator-noise": LookaheadPolicy(Hybrid(model, domain, noise="simulator"), q_function, depth,
                                                   rollouts, domain),
                "q-true": LookaheadPolicy(model, q_true, depth, rollouts, domain),
                "crn": LookaheadPolicy(model, q_function, depth, rollouts, domain, common_random_numbers=True),
            }
            for name, policy in variants.items():
                evaluation(name, model_name, policy)
        evaluation("true-model", "true-model", LookaheadPolicy(domain, q_function, depth, rollouts, domain))
        evaluation("true-model-q-true", "true-model", LookaheadPolicy(domain, q_true, depth, rollouts, domain))
    out["seconds"] = time.perf_counter() - start
    out["q_min_samples_leaf"] = int(q_function.min_samples_leaf_)
    out["q_true_min_samples_leaf"] = int(q_true.min_samples_leaf_)
    return out


def _unit_path(out, size, trial):
    return Path(out) / f"s{size:05d}-t{trial:03d}.json"


def _run_and_save(out, size, trial, threads, preset):
    from mtfactors._io import atomic_write_text

    result = run_unit(size, trial, threads, preset)
    result["machine"] = machine()
    atomic_write_text(_unit_path(out, size, trial), json.dumps(result, indent=1))
    return size, trial, result["seconds"]


def render(out=OUT):
    units = [json.loads(path.read_text()) for path in sorted(Path(out).glob("s*-t*.json"))]
    if not units:
        raise SystemExit(f"no results in {OUT}")
    sizes = sorted({u["size"] for u in units})
    counts = ", ".join(f"{size}: {sum(u['size'] == size for u in units)} trials" for size in sizes)
    lines = [
        "## Why the learned lookaheads lag the True-Model: one part of the rollout model swapped at a time "
        "(`benchmarks/ablation.py`)",
        "",
        f"Data, agent model, Q-function and MT-factors model of the paper grid's trial jobs (same seeds: the "
        f"`learned` rows are the grid's numbers); 100 episodes per cell with the grid's evaluation seeds; mean ± "
        f"std over trials ({counts}). "
        "Machines and dates: " + "; ".join(sorted({u["machine"] for u in units}))[:300] + ".",
        "",
        "| Rollout model | Size | Value | Success | Mean length of successes |",
        "|---|---:|---|---|---:|",
    ]
    labels = {
        "learned": "learned (the paper's lookahead)", "boat-alone-true": "(a) boat's own motion true",
        "rest-true": "(b) boat alone learned, the rest true", "noise-off": "(c) learned means, no noise",
        "simulator-noise": "(c) learned means, the simulator's noise", "q-true": "(d) Q from the simulator's boat",
        "crn": "(e) common random numbers", "true-model": "True-Model (simulator), trial's Q",
        "true-model-q-true": "True-Model, Q from the simulator's boat",
    }
    for method in ("mt", "st", "true-model"):
        for variant in (VARIANTS if method != "true-model" else REFERENCES):
            for size in sizes:
                rows = [r for u in units if u["size"] == size for r in u["rows"]
                        if r["method"] == method and r["variant"] == variant]
                if not rows:
                    continue
                value = np.array([r["value"] for r in rows])
                success = np.array([r["success"] for r in rows])
                lengths = [r["success_mean_length"] for r in rows if r["success_mean_length"] is not None]
                prefix = {"mt": "MT: ", "st": "ST: ", "true-model": ""}[method]
                spread = (value.std(ddof=1), success.std(ddof=1)) if len(rows) > 1 else (0.0, 0.0)
                length = f"{np.mean(lengths):.1f}" if lengths else "n/a"
                lines.append(
                    f"| {prefix}{labels[variant]} | {size} | {value.mean():.3f} ± {spread[0]:.3f} "
                    f"| {100 * success.mean():.1f}% ± {100 * spread[1]:.1f} | {length} |"
                )
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[4000, 12000])
    parser.add_argument("--trials", type=int, default=5)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--preset", default="paper", help="the experiment's settings (tiny: a smoke run)")
    parser.add_argument("--out", default=str(OUT))
    parser.add_argument("--render", action="store_true", help="only write the docs section from the files present")
    args = parser.parse_args(argv)
    if args.render:
        text = render(args.out)
        print(text)
        if args.preset == "paper":
            write_section("ablation", text)
        return
    Path(args.out).mkdir(parents=True, exist_ok=True)
    units = [(s, t) for s in sorted(args.sizes, reverse=True) for t in range(args.trials)
             if not _unit_path(args.out, s, t).exists()]
    threads = max(1, (os.cpu_count() or 1) // args.workers)
    run_units(_run_and_save, [(args.out, size, trial, threads, args.preset) for size, trial in units], args.workers)


if __name__ == "__main__":
    main()
