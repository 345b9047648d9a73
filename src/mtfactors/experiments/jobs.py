"""What one job of the experiment does (see :mod:`mtfactors.experiments.reproduce`), and its recipes.

:func:`run_job` is a pure function of ``(job, config)``: every random stream
comes from :func:`~mtfactors.experiments.grid.job_seed`, so a job gives
the same result in this process, in a local worker or on a Dask worker. It
returns plain data (rows of floats and small arrays) that the launching
process stores.

The steps of a trial are public recipes, each a function of the
configuration and the stream it draws from, so that a study can rerun part of
a trial exactly (``benchmarks/ablation.py``): :func:`trial_domain`,
:func:`trial_data`, :func:`select`, :func:`fit_q_function`,
:func:`evaluate_policy`; the estimators come from the configuration through
:func:`~mtfactors.experiments.config.model_template`,
:func:`~mtfactors.experiments.config.fitted_q_template` and
:func:`~mtfactors.experiments.config.lookahead_settings`, the policies from
:func:`mtfactors.planning.make_policy`.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..envs import domain_from_config
from .config import fitted_q_template, lookahead_settings, model_template, selection_grid, types_template
from .grid import job_seed

__all__ = ["evaluate_policy", "fit_q_function", "job_rng", "run_job", "select", "trial_data", "trial_domain"]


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


def trial_domain(config: Mapping[str, Any]) -> Any:
    """The domain of a resolved configuration, rebuilt from its recorded ``to_config()``."""
    return domain_from_config(config["domain"])


def job_rng(config: Mapping[str, Any], stream: str, size: int, trial: int) -> np.random.Generator:
    """The Generator of one random stream of a job (:func:`~mtfactors.experiments.grid.job_seed`)."""
    return np.random.default_rng(job_seed(config["seed"], stream, size, trial))


def trial_data(config: Mapping[str, Any], domain: Any, stream: str, size: int, trial: int) -> Any:
    """``size`` uniform transitions (the paper's training data) of the stream ``(stream, size, trial)``."""
    from ..data import collect_uniform

    return collect_uniform(size, random_state=job_rng(config, stream, size, trial), domain=domain)


def select(config: Mapping[str, Any], data: Any, domain: Any, method: str, size: int, trial: int,
           stream: str | None = None) -> Any:
    """MT- or ST-factors (``method``) selected by holdout over the configuration's grid and refitted on ``data``,
    from the stream ``(stream, size, trial)`` (by default ``"<method>-fit"``); with ``[beyond]
    select_types_without_extra_features`` MT-factors' holdout and types come from :func:`types_template`."""
    from ..models import select_model

    types_from = types_template(config, method)
    return select_model(data, model_template(config, method).set_params(domain=domain),
                        random_state=job_rng(config, stream or f"{method}-fit", size, trial),
                        grid=selection_grid(config, method),
                        types_from=None if types_from is None else types_from.set_params(domain=domain))


def fit_q_function(config: Mapping[str, Any], model: Any, domain: Any, size: int, trial: int, threads: int,
                   stream: str = "q") -> Any:
    """Fitted-Q with the configuration's settings on ``model``'s agent alone, from the stream
    ``(stream, size, trial)``, on ``threads`` threads."""
    from .._params import clone

    template = fitted_q_template(config)
    return clone(template, n_jobs=threads, random_state=job_rng(config, stream, size, trial)).fit(model, domain=domain)


def evaluate_policy(config: Mapping[str, Any], policy: Any, domain: Any, stream: str, size: int,
                    trial: int) -> dict[str, Any]:
    """The configuration's evaluation episodes of ``policy``, from the stream ``(stream, size, trial)`` (the
    method's name: every method of a trial meets the same episodes only where they share a stream)."""
    from ..planning import evaluate

    evaluation = config["evaluation"]
    return evaluate(policy, n_episodes=evaluation["episodes"], max_steps=evaluation["max_steps"],
                    random_state=job_rng(config, stream, size, trial), domain=domain)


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
    from ..planning import make_policy

    size, trial = job["size"], job["trial"]
    domain = trial_domain(config)
    start = time.perf_counter()
    data = trial_data(config, domain, "data", size, trial)
    # The Q-function of the trial, shared by every method: Fitted-Q on the
    # agent alone, from the learned no-interaction model of the agent
    # (footnote 5), which ST-factors and MT-factors estimate alike.
    agent_model = select(config, data, domain, "st", size, trial, stream="st-fit")
    q_function = fit_q_function(config, agent_model, domain, size, trial, threads)
    shared = time.perf_counter() - start
    lookahead = lookahead_settings(config)
    rows = []
    for method in job["methods"]:
        start = time.perf_counter()
        model = None
        if method in ("mt", "st"):
            model = agent_model if method == "st" else select(config, data, domain, method, size, trial)
        policy = make_policy(method, domain, model=model, q_function=q_function, lookahead=lookahead)
        result = evaluate_policy(config, policy, domain, method, size, trial)
        rows.append(_row(method, job, result, model, time.perf_counter() - start, shared, q_function))
    return rows, {}


def _random(job, config):
    from ..planning import make_policy

    domain = trial_domain(config)
    start = time.perf_counter()
    result = evaluate_policy(config, make_policy("random", domain), domain, "random", 0, job["trial"])
    return [_row("random", job, result, None, time.perf_counter() - start, 0.0)], {}


def _types(job, config):
    """One MT-factors selection for Figure 5: the co-assignment of the objects."""
    size, run = job["size"], job["trial"]
    domain = trial_domain(config)
    start = time.perf_counter()
    data = trial_data(config, domain, "types-data", size, run)
    model = select(config, data, domain, "mt", size, run, stream="types-fit")
    row = {
        "method": "types", "size": size, "trial": run, "n_components": int(model.n_components),
        "ridge": float(model.ridge), "seconds": time.perf_counter() - start,
    }
    return [row], {"coassignment": np.asarray(model.coassignment_, dtype=float)}
