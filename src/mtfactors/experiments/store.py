"""The run directory: the recorded configuration and the finished jobs, written atomically.

``DIR/config.json`` records the resolved configuration (with the package
versions, the code revision and the machine); a run into a directory made
with another configuration refuses. Each finished job is one ``.npz`` in
``DIR/jobs/`` (JSON metadata, never pickle); running again loads what is
there and runs only what is missing.
"""

from __future__ import annotations

import json
import os
import platform
from collections.abc import Mapping
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from .._validation import StrPath
from ..data import atomic_savez, atomic_write_text, load_npz
from .config import config_digest
from .grid import job_name

JOB_FORMAT = "mtfactors.reproduce-job"
JOB_FORMAT_VERSION = 1
CONFIG_FILE = "config.json"
JOBS_DIR = "jobs"


class RunDirectory:
    """The output directory of a run: its configuration and finished jobs.

    Parameters
    ----------
    path : str or path
    config : dict
        From :func:`~mtfactors.experiments.config.resolve_config`.

    Raises
    ------
    ValueError
        When ``path`` holds a run of another configuration, or files that are
        not a run's.
    """

    def __init__(self, path: StrPath, config: dict[str, Any]) -> None:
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
                raise ValueError(
                    f"--out {self.path}: not empty and not a reproduce run (no {CONFIG_FILE}); use a new directory"
                )
            self.path.mkdir(parents=True, exist_ok=True)
            atomic_write_text(config_path, json.dumps(_config_record(config), indent=2) + "\n")
            self.resumed = False
        self.jobs_path.mkdir(exist_ok=True)

    def job_path(self, job: Mapping[str, Any]) -> Path:
        return self.jobs_path / f"{job_name(job)}.npz"

    def load(self, job: Mapping[str, Any]) -> dict[str, Any] | None:
        """The stored result of ``job``, or None when it has not finished."""
        path = self.job_path(job)
        if not path.exists():
            return None
        meta, arrays = load_npz(path, JOB_FORMAT, JOB_FORMAT_VERSION)
        if meta.get("job") != job or meta.get("config_digest") != self.digest:
            raise ValueError(f"{path}: result of another job or configuration; remove it to run the job again")
        return {"rows": meta["rows"], "seconds": meta["seconds"], "cpu_seconds": meta.get("cpu_seconds"),
                "arrays": arrays}

    def save(self, job: Mapping[str, Any], result: Mapping[str, Any]) -> None:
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
