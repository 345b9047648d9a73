"""Golden numbers of the Gaussian models on fixed seeds: the lake's and the beads' fits, log-likelihoods,
samples and uncertainties, recorded before the factor models were put behind one family interface.

``python tests/golden_models.py`` rewrites ``tests/data/golden_models.json`` (only to record a deliberate
change of the models' numbers; say why in the commit); ``tests/test_golden_models.py`` compares.
"""

from __future__ import annotations

import json
import sys
import warnings
from pathlib import Path

import numpy as np
from sklearn.exceptions import ConvergenceWarning

from mtfactors import collect_uniform
from mtfactors.envs import BeadsOnAWire, LakeCrossing
from mtfactors.models import MTFactors, STFactors

PATH = Path(__file__).parent / "data" / "golden_models.json"


def _summary(array) -> list[float]:
    """Order-sensitive summary of an array: its sum, its sum weighted by position, its first and last entry."""
    flat = np.asarray(array, dtype=float).ravel()
    if flat.size == 0:
        return [0.0, 0.0, 0.0, 0.0]
    weights = np.linspace(1.0, 2.0, flat.size)
    return [float(flat.sum()), float(flat @ weights), float(flat[0]), float(flat[-1])]


def compute() -> dict[str, list[float]]:
    """Every golden number, by name."""
    out: dict[str, list[float]] = {}
    cases = [("lake", LakeCrossing(), 300, 0), ("beads", BeadsOnAWire(), 300, 1)]
    for name, domain, n, seed in cases:
        train = collect_uniform(n, random_state=seed, domain=domain)
        test = collect_uniform(100, random_state=seed + 10, domain=domain)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            models = {
                "st": STFactors(domain, ridge=0.1).fit(train),
                "mt": MTFactors(domain, n_components=2, n_gibbs_samples=3, max_iter=5, n_init=2,
                                random_state=seed).fit(train),
            }
        states = domain.sample_uniform(np.random.default_rng(seed + 20), (8,))
        actions = np.random.default_rng(seed + 21).integers(domain.n_actions, size=8)
        for kind, model in models.items():
            key = f"{name}/{kind}"
            for length, params in sorted(model.parameters_.items()):
                out[f"{key}/weights_{length}"] = _summary(params.weights)
                out[f"{key}/covariance_{length}"] = _summary(params.covariance)
            out[f"{key}/log_likelihood"] = _summary(model.log_likelihood(test))
            out[f"{key}/row_log_likelihood"] = _summary(model.row_log_likelihood(test))
            out[f"{key}/sample_next"] = _summary(model.sample_next(states, actions, np.random.default_rng(5)))
            noise = np.random.default_rng(6).standard_normal(states.shape)
            out[f"{key}/transition_with_noise"] = _summary(model.transition_with_noise(states, actions, noise))
            out[f"{key}/predict_mean"] = _summary(model.predict_mean(states, actions))
            out[f"{key}/agent_alone"] = _summary(model.sample_agent_alone(states[:, 0], actions,
                                                                          np.random.default_rng(7)))
            for form in ("count", "variance"):
                out[f"{key}/uncertainty_{form}"] = _summary(model.uncertainty(states, actions, kind=form))
            if kind == "mt":
                out[f"{key}/assignments"] = _summary(model.assignments_)
                out[f"{key}/gibbs_log_likelihood"] = _summary(model.log_likelihood_)
                out[f"{key}/analytic_log_likelihood"] = _summary(model.analytic_log_likelihood_)
    return out


if __name__ == "__main__":
    PATH.write_text(json.dumps(compute(), indent=1, sort_keys=True) + "\n")
    print(f"wrote {PATH}", file=sys.stderr)
