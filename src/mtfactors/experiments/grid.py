"""The grid of jobs of a configuration, their names and their random streams.

Every random stream of a job is drawn from ``SeedSequence`` keyed by
``(seed, stream, size, trial)`` (:func:`job_seed`), never by the order in
which jobs run, so results are identical whatever the backend and the number
of workers.
"""

from __future__ import annotations

import zlib
from collections.abc import Mapping
from typing import Any

import numpy as np


def job_seed(seed: int, stream: str, size: int, trial: int) -> np.random.SeedSequence:
    """The ``SeedSequence`` of one random stream of the experiment.

    Keyed by ``(seed, stream, size, trial)``; ``stream`` (a method name or a
    step such as ``"data"``) enters through its CRC-32, which, unlike
    ``hash()``, is the same in every process.
    """
    return np.random.SeedSequence([int(seed), zlib.crc32(stream.encode()), int(size), int(trial)])


def make_jobs(config: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The list of jobs of a configuration, longest first.

    ``trial`` jobs at every size of ``grid.sizes`` carry the learned methods;
    the trial at ``grid.true_model_size`` also carries the True-Model (a
    ``trial`` job with only the True-Model when that size is not in the grid).
    """
    grid = config["grid"]
    trials = range(grid["trials"])
    sizes = list(grid["sizes"])
    true_model = "true-model" in grid["baselines"]
    if true_model and grid["true_model_size"] not in sizes:
        sizes.append(grid["true_model_size"])
    jobs = []
    for size in sorted(sizes, reverse=True):
        methods = list(grid["methods"]) if size in grid["sizes"] else []
        if true_model and size == grid["true_model_size"]:
            methods.append("true-model")
        if methods:
            jobs += [{"kind": "trial", "size": size, "trial": t, "methods": methods} for t in trials]
    if "mt" in grid["methods"]:
        jobs += [{"kind": "types", "size": config["types"]["size"], "trial": r} for r in range(config["types"]["runs"])]
    if "random" in grid["baselines"]:
        jobs += [{"kind": "random", "size": 0, "trial": t} for t in trials]
    return jobs


def job_name(job: Mapping[str, Any]) -> str:
    """File-name-safe name of a job, e.g. ``trial-s01000-t03``."""
    if job["kind"] == "random":
        return f"random-t{job['trial']:03d}"
    return f"{job['kind']}-s{job['size']:05d}-t{job['trial']:03d}"
