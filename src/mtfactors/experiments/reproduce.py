"""Reproduce the paper's experiment (Sec. 5.4): a grid of jobs, run anywhere, resumable.

The experiment is cut into independent **jobs** (see :mod:`mtfactors.experiments.jobs`):

- ``trial`` (size, trial): draw the trial's training data, learn the
  Q-function once on the agent alone, then select, fit and evaluate every
  learned method on that same data (MT-factors, ST-factors, Plain Fitted-Q,
  and the True-Model in the trial of ``true_model_size``). The Q-function is
  by far the most expensive step and every method of a trial uses the same
  one, so it is computed once per trial instead of once per method.
- ``random`` (trial): the random policy.
- ``types`` (run): one MT-factors model selection at ``types.size`` samples,
  keeping its co-assignment matrix (Figure 5).

Every random stream of a job is drawn from ``SeedSequence`` keyed by
``(seed, stream, size, trial)`` (:func:`job_seed`), never by the order in which
jobs run, so results are identical whatever the backend and the number of
workers. Each finished job is written atomically into ``DIR/jobs/`` by the
process that launched the run (workers only return results, so a remote Dask
cluster needs no shared file system); running the same command again loads
what is there and runs only what is missing. ``DIR/config.json`` records the
resolved configuration; a run into a directory made with another one refuses.
"""

from __future__ import annotations

import hashlib
import json
import numbers
import os
import platform
import sys
import time
import zlib
from datetime import datetime, timezone
from importlib import resources
from pathlib import Path

import numpy as np

from ..data import atomic_savez, atomic_write_text, load_npz

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

PRESETS = ("quick", "paper", "beyond", "tiny")
METHODS = ("mt", "st", "plain-fqi")
BASELINES = ("random", "true-model")
JOB_FORMAT = "mtfactors.reproduce-job"
JOB_FORMAT_VERSION = 1
CONFIG_FILE = "config.json"
JOBS_DIR = "jobs"


# --------------------------------------------------------------------- config
def load_preset(preset):
    """Read a preset: a name in :data:`PRESETS` (shipped with the package) or a
    path to a ``.toml`` file of the same shape. Returns the raw dict."""
    if not isinstance(preset, (str, os.PathLike)):
        raise TypeError(f"preset must be a preset name {PRESETS} or a path to a .toml file, got {type(preset).__name__}")
    if isinstance(preset, str) and preset in PRESETS:
        text = resources.files(__package__).joinpath("presets", f"{preset}.toml").read_text(encoding="utf-8")
        source = f"preset {preset!r}"
    else:
        path = Path(preset)
        if path.suffix != ".toml" or not path.is_file():
            raise ValueError(f"preset must be one of {', '.join(PRESETS)} or an existing .toml file, got {str(preset)!r}")
        text = path.read_text(encoding="utf-8")
        source = str(path)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ValueError(f"{source}: not valid TOML ({error})") from error


def _int(value, where, minimum):
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{where} must be an int, got {type(value).__name__} ({value!r})")
    if value < minimum:
        raise ValueError(f"{where} must be >= {minimum}, got {value}")
    return int(value)


def _positive_float(value, where):
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not np.isfinite(value) or value <= 0:
        raise ValueError(f"{where} must be a positive number, got {value!r}")
    return float(value)


def _int_list(value, where, minimum):
    if not isinstance(value, list) or not value:
        raise ValueError(f"{where} must be a non-empty list of ints, got {value!r}")
    values = [_int(v, f"{where}[{i}]", minimum) for i, v in enumerate(value)]
    if len(set(values)) != len(values):
        raise ValueError(f"{where} must not repeat values, got {values}")
    return sorted(values)


def _choices(value, where, allowed):
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ValueError(f"{where} must be a list of names from {list(allowed)}, got {value!r}")
    unknown = [v for v in value if v not in allowed]
    if unknown:
        raise ValueError(f"{where}: unknown {unknown}; expected names from {list(allowed)}")
    return [v for v in allowed if v in value]  # canonical order, no repeats


def _choice(value, where, allowed):
    if not isinstance(value, str) or value not in allowed:
        raise ValueError(f"{where} must be one of {list(allowed)}, got {value!r}")
    return value


# section -> key -> validator(value, where)
_SCHEMA = {
    "grid": {
        "sizes": lambda v, w: _int_list(v, w, 2),
        "trials": lambda v, w: _int(v, w, 1),
        "methods": lambda v, w: _choices(v, w, METHODS),
        "baselines": lambda v, w: _choices(v, w, BASELINES),
        "true_model_size": lambda v, w: _int(v, w, 2),
    },
    "evaluation": {
        "episodes": lambda v, w: _int(v, w, 1),
        "max_steps": lambda v, w: _int(v, w, 1),
    },
    "selection": {
        "n_components": lambda v, w: _int_list(v, w, 1),
        "ridge": lambda v, w: sorted((_positive_float(x, f"{w}[{i}]") for i, x in enumerate(_nonempty(v, w))), reverse=True),
    },
    "fitted_q": {
        "n_samples": lambda v, w: _int(v, w, 2),
        "n_iterations": lambda v, w: _int(v, w, 1),
        "n_estimators": lambda v, w: _int(v, w, 1),
        "min_samples_leaf": lambda v, w: _int_list(v, w, 1),
        "n_frozen_iterations": lambda v, w: _int(v, w, 0),
        "backend": lambda v, w: _choice(v, w, ("numba", "sklearn")),
    },
    "mt_factors": {
        "n_gibbs_samples": lambda v, w: _int(v, w, 1),
        "max_iter": lambda v, w: _int(v, w, 1),
        "n_init": lambda v, w: _int(v, w, 1),
    },
    "lookahead": {
        "depth": lambda v, w: _int(v, w, 1),
        "n_rollouts": lambda v, w: _int(v, w, 1),
    },
    "types": {
        "size": lambda v, w: _int(v, w, 2),
        "runs": lambda v, w: _int(v, w, 0),
    },
}


def _bool(value, where):
    if not isinstance(value, bool):
        raise TypeError(f"{where} must be true or false, got {type(value).__name__} ({value!r})")
    return value


def _nonnegative_float(value, where):
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not np.isfinite(value) or value < 0:
        raise ValueError(f"{where} must be a number >= 0, got {value!r}")
    return float(value)


# Options beyond the paper: key -> (validator, default = the paper). A preset
# may hold a [beyond] table with any of them; the resolved configuration has
# the section only when one differs from its default, so the paper's
# configuration, and the digest of its committed run, are the same with or
# without the table.
BEYOND = {
    # ST- and MT-factors (and the agent model of Fitted-Q): the domain's
    # per-factor extra features after the quadratic ones (FeatureMap).
    "extra_features": (_bool, False),
    # MT-factors only: the ridge prior of every type tuple centred on the
    # pooled model of its tuple length instead of 0 (ST-factors, a baseline
    # without sharing, keeps the paper's prior).
    "shrink_to_pooled": (_bool, False),
    # Every lookahead: the same noise for every action compared (variance reduction).
    "common_random_numbers": (_bool, False),
    # Every lookahead: the rollouts' noise times this (0: the model's mean).
    "noise_scale": (_nonnegative_float, 1.0),
}


def beyond_options(config):
    """The options beyond the paper of a resolved configuration, defaults filled in."""
    return {key: config.get("beyond", {}).get(key, default) for key, (_, default) in BEYOND.items()}


def _nonempty(value, where):
    if not isinstance(value, list) or not value:
        raise ValueError(f"{where} must be a non-empty list, got {value!r}")
    return value


def resolve_config(preset, *, sizes=None, trials=None, episodes=None, seed=None, domain=None):
    """The validated configuration of a run: a preset with the command line's
    overrides, plus the simulator's constants.

    Parameters
    ----------
    preset : str, path or dict
        A name in :data:`PRESETS`, a ``.toml`` path, or an already loaded dict.
    sizes : list of int, optional
    trials, episodes, seed : int, optional
        Override the preset's ``grid.sizes``, ``grid.trials``,
        ``evaluation.episodes`` and ``seed``.
    domain : LakeCrossing, optional
        The lake with the paper's constants by default; its ``to_config()``
        becomes part of the configuration.

    Returns
    -------
    dict
        JSON-ready; the same dict for the same inputs (lists sorted).
    """
    raw = load_preset(preset) if not isinstance(preset, dict) else json.loads(json.dumps(preset))
    if not isinstance(raw, dict):
        raise TypeError(f"preset must describe a table, got {type(raw).__name__}")
    overrides = {("grid", "sizes"): sizes, ("grid", "trials"): trials, ("evaluation", "episodes"): episodes}
    for (section, key), value in overrides.items():
        if value is not None:
            raw.setdefault(section, {})[key] = list(value) if key == "sizes" else value
    if seed is not None:
        raw["seed"] = seed
    unknown = sorted(set(raw) - set(_SCHEMA) - {"name", "seed", "beyond"})
    if unknown:
        raise ValueError(f"preset: unknown keys {unknown}; expected name, seed and sections "
                         f"{sorted(_SCHEMA)} (and optionally [beyond])")
    name = raw.get("name", "custom")
    if not isinstance(name, str):
        raise TypeError(f"preset: name must be a string, got {name!r}")
    config = {"name": name, "seed": _int(raw.get("seed", 0), "seed", 0)}
    for section, keys in _SCHEMA.items():
        table = raw.get(section)
        if not isinstance(table, dict):
            raise ValueError(f"preset: missing section [{section}] (keys {sorted(keys)})")
        missing = sorted(set(keys) - set(table))
        extra = sorted(set(table) - set(keys))
        if missing or extra:
            raise ValueError(f"preset [{section}]: missing keys {missing}, unknown keys {extra}; expected {sorted(keys)}")
        config[section] = {key: check(table[key], f"{section}.{key}") for key, check in keys.items()}
    beyond = raw.get("beyond", {})
    if not isinstance(beyond, dict):
        raise ValueError(f"preset: [beyond] must be a table of options {sorted(BEYOND)}, got {beyond!r}")
    extra = sorted(set(beyond) - set(BEYOND))
    if extra:
        raise ValueError(f"preset [beyond]: unknown keys {extra}; expected some of {sorted(BEYOND)}")
    options = {key: check(beyond[key], f"beyond.{key}") if key in beyond else default
               for key, (check, default) in BEYOND.items()}
    if any(options[key] != default for key, (_, default) in BEYOND.items()):
        config["beyond"] = options
    if not config["grid"]["methods"] and not config["grid"]["baselines"]:
        raise ValueError("preset: grid.methods and grid.baselines are both empty: nothing to run")
    if domain is None:
        from ..envs.lake import LakeCrossing

        domain = LakeCrossing()
    config["domain"] = domain.to_config()
    return json.loads(json.dumps(config))  # plain JSON types only


def config_digest(config):
    """A short stable digest of a configuration."""
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:16]


# ----------------------------------------------------------------------- jobs
def job_seed(seed, stream, size, trial):
    """The ``SeedSequence`` of one random stream of the experiment.

    Keyed by ``(seed, stream, size, trial)``; ``stream`` (a method name or a
    step such as ``"data"``) enters through its CRC-32, which, unlike
    ``hash()``, is the same in every process.
    """
    return np.random.SeedSequence([int(seed), zlib.crc32(stream.encode()), int(size), int(trial)])


def make_jobs(config):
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


def job_name(job):
    """File-name-safe name of a job, e.g. ``trial-s01000-t03``."""
    if job["kind"] == "random":
        return f"random-t{job['trial']:03d}"
    return f"{job['kind']}-s{job['size']:05d}-t{job['trial']:03d}"


# ---------------------------------------------------------------------- store
class RunDirectory:
    """The output directory of a run: its configuration and finished jobs.

    Parameters
    ----------
    path : str or path
    config : dict
        From :func:`resolve_config`.

    Raises
    ------
    ValueError
        When ``path`` holds a run of another configuration, or files that are
        not a run's.
    """

    def __init__(self, path, config):
        self.path = Path(path)
        self.config = config
        self.digest = config_digest(config)
        self.jobs_path = self.path / JOBS_DIR
        config_path = self.path / CONFIG_FILE
        if self.path.exists() and not self.path.is_dir():
            raise ValueError(f"--out {self.path}: exists and is not a directory")
        if config_path.exists():
            try:
                stored = json.loads(config_path.read_text(encoding="utf-8"))
                stored_config = stored["config"]
            except (OSError, ValueError, KeyError, TypeError) as error:
                raise ValueError(f"{config_path}: unreadable run configuration ({error}); use another --out") from error
            if stored_config != config:
                differences = ", ".join(_differences(stored_config, config)[:6])
                raise ValueError(
                    f"{self.path} holds a run with another configuration ({differences}); "
                    "use another --out, or the same preset and options as that run"
                )
            self.resumed = True
        else:
            if self.path.exists() and any(self.path.iterdir()):
                raise ValueError(f"--out {self.path}: not empty and not a reproduce run (no {CONFIG_FILE}); use a new directory")
            self.path.mkdir(parents=True, exist_ok=True)
            atomic_write_text(config_path, json.dumps(_config_record(config), indent=2) + "\n")
            self.resumed = False
        self.jobs_path.mkdir(exist_ok=True)

    def job_path(self, job):
        return self.jobs_path / f"{job_name(job)}.npz"

    def load(self, job):
        """The stored result of ``job``, or None when it has not finished."""
        path = self.job_path(job)
        if not path.exists():
            return None
        meta, arrays = load_npz(path, JOB_FORMAT, JOB_FORMAT_VERSION)
        if meta.get("job") != job or meta.get("config_digest") != self.digest:
            raise ValueError(f"{path}: result of another job or configuration; remove it to run the job again")
        return {"rows": meta["rows"], "seconds": meta["seconds"], "cpu_seconds": meta.get("cpu_seconds"),
                "arrays": arrays}

    def save(self, job, result):
        """Write a finished job atomically."""
        meta = {
            "format": JOB_FORMAT, "version": JOB_FORMAT_VERSION, "job": job, "config_digest": self.digest,
            "rows": result["rows"], "seconds": result["seconds"], "cpu_seconds": result.get("cpu_seconds"),
        }
        atomic_savez(self.job_path(job), meta, result.get("arrays", {}))


def _differences(old, new, prefix=""):
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for key in sorted(set(old) | set(new)):
            out += _differences(old.get(key), new.get(key), f"{prefix}{key}.")
        return out
    return [] if old == new else [f"{prefix[:-1]}: {json.dumps(old)} there, {json.dumps(new)} now"]


def _code_revision():
    """``git describe`` of the package's checkout (commit, ``-dirty`` with local
    changes), or None outside a git checkout."""
    import subprocess

    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty", "--abbrev=12"], capture_output=True,
                             text=True, timeout=10, cwd=Path(__file__).resolve().parent)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def _config_record(config):
    import importlib.metadata as metadata

    versions = {"python": platform.python_version()}
    for package in ("mtfactors", "numpy", "scipy", "scikit-learn", "numba", "dask", "distributed", "matplotlib"):
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = None
    return {
        "config": config,
        "seed": config["seed"],
        "versions": versions,
        "code": _code_revision(),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }


# -------------------------------------------------------------------- backends
def _execute(jobs, config, workers, scheduler):
    """Run ``jobs``; yield ``(job, result)`` as each finishes."""
    from .jobs import run_job

    if scheduler is not None:
        from distributed import Client, as_completed

        client = scheduler if isinstance(scheduler, Client) else Client(scheduler, timeout="30s")
        try:
            digest = config_digest(config)
            futures = {
                client.submit(run_job, job, config, 1, key=f"mtfactors-{job_name(job)}-{digest}", pure=False): job
                for job in jobs
            }
            try:
                for future in as_completed(futures):
                    yield futures[future], _result(futures[future], future.result)
            finally:
                client.cancel(list(futures))
        finally:
            if client is not scheduler:
                client.close()
    elif workers == 1:
        for job in jobs:
            yield job, _result(job, lambda: run_job(job, config, os.cpu_count() or 1))
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_die_with_parent)
        finished = False
        try:
            threads = max(1, (os.cpu_count() or 1) // workers)
            futures = {pool.submit(run_job, job, config, threads): job for job in jobs}
            for future in as_completed(futures):
                yield futures[future], _result(futures[future], future.result)
            finished = True
        finally:
            if not finished:  # interrupted or failed: stop the jobs in flight now
                for process in list(getattr(pool, "_processes", {}).values()):
                    process.terminate()
            pool.shutdown(wait=finished, cancel_futures=True)


class JobError(RuntimeError):
    """A job of the experiment failed (a bug, not a user error)."""


def _result(job, get):
    try:
        return get()
    except Exception as error:
        raise JobError(f"job {job_name(job)} failed: {type(error).__name__}: {error}") from error


def _die_with_parent():
    """In a local worker: end when the launching process ends, even by SIGKILL
    (Linux ``PR_SET_PDEATHSIG``; elsewhere a worker ends after its job)."""
    if sys.platform.startswith("linux"):
        import ctypes
        import signal

        try:
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG = 1
        except OSError:
            pass


def reproduce(config, out, *, workers=None, scheduler=None, quiet=False, stream=None):
    """Run (or finish) the experiment of ``config`` into ``out`` and write the report.

    Parameters
    ----------
    config : dict
        From :func:`resolve_config`.
    out : str or path
        The run directory; created if needed.
    workers : int, optional
        Local worker processes (1: in this process). By default the number of
        CPUs, at most the number of jobs left.
    scheduler : str or distributed.Client, optional
        Address of a running Dask scheduler (or a Client): run the jobs there.
        Exclusive with ``workers``.
    quiet : bool
        No progress bar and no line per job.
    stream : file, optional
        Where progress goes (stderr by default).

    Returns
    -------
    dict
        ``{"out", "jobs", "skipped", "ran", "seconds", "files"}``.
    """
    from tqdm.auto import tqdm

    from .report import write_report

    if scheduler is not None and workers is not None:
        raise ValueError("give either workers (local processes) or scheduler (a Dask cluster), not both")
    if workers is not None:
        workers = _int(workers, "workers", 1)
    stream = sys.stderr if stream is None else stream
    start = time.perf_counter()
    directory = RunDirectory(out, config)
    jobs = make_jobs(config)
    results = {}
    for job in jobs:
        stored = directory.load(job)
        if stored is not None:
            results[job_name(job)] = stored
    pending = [job for job in jobs if job_name(job) not in results]
    if workers is None and scheduler is None:
        workers = max(1, min(os.cpu_count() or 1, len(pending)))
    if not quiet:
        address = scheduler if isinstance(scheduler, str) else getattr(getattr(scheduler, "scheduler", None), "address", "")
        where = f"the Dask scheduler {address}" if scheduler is not None else (
            "this process" if workers == 1 else f"{workers} local processes")
        print(f"reproduce {config['name']} into {directory.path}: {len(jobs)} jobs, "
              f"{len(results)} already done, {len(pending)} to run on {where}", file=stream)
    bar = tqdm(total=len(jobs), initial=len(results), unit="job", desc="reproduce", file=stream,
               disable=quiet, dynamic_ncols=True)
    try:
        for job, result in _execute(pending, config, workers, scheduler):
            directory.save(job, result)
            results[job_name(job)] = result
            bar.update(1)
            if not quiet:
                bar.write(f"done {job_name(job)} in {result['seconds']:.1f} s: {_describe(result['rows'])}", file=stream)
    finally:
        bar.close()
    files = write_report(directory.path, config, [(job, results[job_name(job)]) for job in jobs])
    seconds = time.perf_counter() - start
    if not quiet:
        print(f"reproduce {config['name']}: finished in {seconds:.1f} s; report in {directory.path / 'report.md'}",
              file=stream)
    return {"out": str(directory.path), "jobs": len(jobs), "skipped": len(jobs) - len(pending),
            "ran": len(pending), "seconds": seconds, "files": files}


def _describe(rows):
    parts = []
    for row in rows:
        if row.get("value") is not None:
            parts.append(f"{row['method']} value {row['value']:.2f} success {row['success']:.0%}")
        elif row.get("n_components") is not None:
            parts.append(f"{row['method']} C={row['n_components']} lambda={row['ridge']:g}")
    return "; ".join(parts)
