"""What one job of the experiment does (see :mod:`mtfactors.experiments.reproduce`).

:func:`run_job` is a pure function of ``(job, config)``: every random stream
comes from :func:`~mtfactors.experiments.grid.job_seed`, so a job gives
the same result in this process, in a local worker or on a Dask worker. It
returns plain data (rows of floats and small arrays) that the launching
process stores.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..domain import domain_from_config
from .config import beyond_options
from .grid import job_seed


def run_job(job: Mapping[str, Any], config: Mapping[str, Any], threads: int = 1) -> dict[str, Any]:
    """Run one job.

    Parameters
    ----------
    job : dict
        ``{"kind": "trial" | "random" | "types", "size", "trial"[, "methods"]}``
        from :func:`~mtfactors.experiments.grid.make_jobs`.
    config : dict
        From :func:`~mtfactors.experiments.config.resolve_config`.
    threads : int
        Threads for Fitted-Q's trees (its result does not depend on them).

    Returns
    -------
    dict
        ``{"rows": [dict, ...], "arrays": {name: ndarray}, "seconds": float,
        "cpu_seconds": float}`` (wall and CPU time of this process);
        a row per evaluated method (``method, size, trial, value, value_std,
        success, mean_length, success_mean_length (None without a success),
        n_components, ridge, seconds, shared_seconds, fqi_seconds, fqi_min_samples_leaf``; the last two are
        the trial's Fitted-Q, None for jobs without one).
    """
    from threadpoolctl import threadpool_limits

    from .._threads import numba_threads

    start, start_cpu = time.perf_counter(), time.process_time()
    # One BLAS thread per job: jobs run side by side in workers, and the
    # same arithmetic whatever the backend; numba's parallel kernels (the
    # simulator, the models' sampling, the forests) get the job's budget.
    with threadpool_limits(limits=1), numba_threads(threads):
        if job["kind"] == "trial":
            rows, arrays = _trial(job, config, threads)
        elif job["kind"] == "random":
            rows, arrays = _random(job, config)
        elif job["kind"] == "types":
            rows, arrays = _types(job, config)
        else:
            raise ValueError(f"job kind must be trial, random or types, got {job['kind']!r}")
    return {"rows": rows, "arrays": arrays, "seconds": time.perf_counter() - start,
            "cpu_seconds": time.process_time() - start_cpu}


def _domain(config):
    return domain_from_config(config["domain"])


def _rng(config, stream, size, trial):
    return np.random.default_rng(job_seed(config["seed"], stream, size, trial))


def _data(config, domain, stream, size, trial):
    from ..data import collect_uniform

    return collect_uniform(size, random_state=_rng(config, stream, size, trial), domain=domain)


def _grid(config, method):
    selection = config["selection"]
    if method == "mt":
        return {"n_components": selection["n_components"], "ridge": selection["ridge"]}
    return {"ridge": selection["ridge"]}


def _select(config, data, domain, method, size, trial, stream=None):
    from ..models import select_model

    fixed = dict(config["mt_factors"]) if method == "mt" else {}
    options = beyond_options(config)
    if options["extra_features"]:
        fixed["extra_features"] = True
    if options["shrink_to_pooled"] and method == "mt":
        fixed["shrink_to_pooled"] = True
    return select_model(
        data, method, random_state=_rng(config, stream or f"{method}-fit", size, trial),
        grid=_grid(config, method), domain=domain, **fixed,
    )


def _evaluate(config, policy, domain, method, size, trial):
    from ..planning import evaluate

    evaluation = config["evaluation"]
    return evaluate(
        policy, n_episodes=evaluation["episodes"], max_steps=evaluation["max_steps"],
        random_state=_rng(config, method, size, trial), domain=domain,
    )


def _row(method, job, result, model, seconds, shared_seconds, q_function=None):
    returns = np.asarray(result["returns"], dtype=float)
    success = np.asarray(result["success"], dtype=bool)
    lengths = np.asarray(result["lengths"], dtype=float)
    return {
        "method": method,
        "size": job["size"],
        "trial": job["trial"],
        "value": float(np.mean(returns)),
        "value_std": float(np.std(returns)),
        "success": float(np.mean(result["success"])),
        "mean_length": float(np.mean(lengths)),
        "success_mean_length": float(np.mean(lengths[success])) if success.any() else None,
        "n_components": getattr(model, "n_components", None) if method == "mt" else None,
        "ridge": float(model.ridge) if model is not None and hasattr(model, "ridge") else None,
        "seconds": float(seconds),
        "shared_seconds": float(shared_seconds),
        "fqi_seconds": None if q_function is None else float(sum(h["seconds"] for h in q_function.history_)),
        "fqi_min_samples_leaf": None if q_function is None else int(q_function.min_samples_leaf_),
    }


def _trial(job, config, threads):
    """Data of one (size, trial), its Q-function, then every method on them."""
    from ..planning import GreedyQPolicy

    size, trial = job["size"], job["trial"]
    domain = _domain(config)
    start = time.perf_counter()
    data = _data(config, domain, "data", size, trial)
    # The Q-function of the trial, shared by every method: Fitted-Q on the
    # agent alone, from the learned no-interaction model of the agent
    # (footnote 5), which ST-factors and MT-factors estimate alike.
    agent_model = _select(config, data, domain, "st", size, trial, stream="st-fit")
    q_function = _fit_q(config, agent_model, domain, size, trial, threads)
    shared = time.perf_counter() - start
    rows = []
    for method in job["methods"]:
        start = time.perf_counter()
        if method == "plain-fqi":
            model = None
            policy = GreedyQPolicy(q_function, domain=domain)
        elif method == "true-model":
            model = None
            policy = _lookahead(config, domain, q_function, domain)
        else:
            model = agent_model if method == "st" else _select(config, data, domain, method, size, trial)
            policy = _lookahead(config, model, q_function, domain)
        result = _evaluate(config, policy, domain, method, size, trial)
        rows.append(_row(method, job, result, model, time.perf_counter() - start, shared, q_function))
    return rows, {}


def _fit_q(config, model, domain, size, trial, threads, stream="q"):
    """Fitted-Q with the configuration's settings on ``model``'s agent alone,
    seeded by ``(stream, size, trial)``."""
    from ..planning import FittedQ

    fq = config["fitted_q"]
    return FittedQ(
        n_samples=fq["n_samples"], n_iterations=fq["n_iterations"], n_estimators=fq["n_estimators"],
        min_samples_leaf=tuple(fq["min_samples_leaf"]), n_frozen_iterations=fq["n_frozen_iterations"],
        backend=fq["backend"], n_jobs=threads, random_state=_rng(config, stream, size, trial),
    ).fit(model, domain=domain)


def _lookahead(config, model, q_function, domain):
    from ..planning import LookaheadPolicy

    look, options = config["lookahead"], beyond_options(config)
    return LookaheadPolicy(model, q_function, depth=look["depth"], n_rollouts=look["n_rollouts"], domain=domain,
                           common_random_numbers=options["common_random_numbers"],
                           noise_scale=options["noise_scale"])


def _random(job, config):
    from ..planning import RandomPolicy

    domain = _domain(config)
    start = time.perf_counter()
    result = _evaluate(config, RandomPolicy(domain=domain), domain, "random", 0, job["trial"])
    return [_row("random", job, result, None, time.perf_counter() - start, 0.0)], {}


def _types(job, config):
    """One MT-factors selection for Figure 5: the co-assignment of the objects."""
    size, run = job["size"], job["trial"]
    domain = _domain(config)
    start = time.perf_counter()
    data = _data(config, domain, "types-data", size, run)
    model = _select(config, data, domain, "mt", size, run, stream="types-fit")
    row = {
        "method": "types", "size": size, "trial": run, "n_components": int(model.n_components),
        "ridge": float(model.ridge), "seconds": time.perf_counter() - start,
    }
    return [row], {"coassignment": np.asarray(model.coassignment_, dtype=float)}
