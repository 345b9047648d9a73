"""The run directory of ``mtfactors learn``: its configuration, one file per finished round, the lock.

A run with ``out`` (:meth:`mtfactors.online.OnlineAgent.run`) is a resumable
directory, opened as ``reproduce``'s are (:func:`mtfactors._rundir.open_run_directory`):

* ``config.json``: the configuration (everything that changes the results,
  but the number of rounds: a run can be extended), written at the start;
  a directory of another configuration is refused with the differences;
* ``rounds/round-XXX.npz``: each finished round, written atomically (a
  temporary file, then a rename) as soon as it ends: the round's gathered
  transitions (the data so far is rounds ``0..r`` concatenated) and its
  record (JSON metadata; never pickle). Running again loads the finished
  rounds and runs the rest; a damaged round file is moved aside to
  ``.corrupt`` and its round runs again;
* ``curve.csv``, ``curve.png``, ``report.md``: rewritten (atomically) after
  every round (:mod:`mtfactors.online.report`);
* ``.lock``: held while a run writes the directory; a second run refuses.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .._io import atomic_savez, load_npz, move_aside
from .._rundir import CONFIG_FILE, RunLock, config_digest, open_run_directory
from .._validation import StrPath
from ..data import Transitions
from ..envs import domain_from_config

__all__ = ["CURVE_COLUMNS", "FORMAT_VERSION", "KIND", "ROUND_FORMAT", "RUN_FORMAT", "RoundStore", "load_run"]

RUN_FORMAT = "mtfactors.online-run"
ROUND_FORMAT = "mtfactors.online-round"
#: The version of the run's configuration (``config.json``) and of its round files.
FORMAT_VERSION = 2
ROUNDS_DIR = "rounds"
#: What :func:`~mtfactors._rundir.open_run_directory`'s messages call a run of ``learn``.
KIND = "learn run"
#: The columns of ``curve.csv``, in order (every round record has them).
CURVE_COLUMNS = (
    "round", "steps", "episodes", "value", "value_std", "success", "mean_length",
    "gathered_steps", "gathered_episodes", "gather_value", "gather_success",
    "model", "n_components", "ridge", "converged", "types_ari", "fqi_min_samples_leaf", "q_start",
    "seconds", "fit_seconds", "fqi_seconds", "evaluate_seconds", "gather_seconds",
)


class RoundStore:
    """``out`` of a learn run, held for writing: its ``config.json``, the round files and the lock.

    Parameters
    ----------
    path : str or path
    config : dict
        The run's configuration (:meth:`~mtfactors.online.OnlineAgent.check_params`).

    Raises
    ------
    ValueError
        When ``path`` is a file, a non-empty directory of no run, a run of
        another configuration, or locked by another run.
    """

    def __init__(self, path: StrPath, config: dict[str, Any]) -> None:
        self.path = Path(path)
        self.config = config
        self.rounds_path = self.path / ROUNDS_DIR
        self.digest = config_digest(config)
        _refuse_other_versions(self.path)
        self._lock: RunLock | None
        self._lock = open_run_directory(self.path, config, kind=KIND, lock=True, subdirectories=(ROUNDS_DIR,)).lock

    def close(self) -> None:
        """Release the lock."""
        lock, self._lock = self._lock, None
        if lock is not None:
            lock.release()

    def round_path(self, round_index: int) -> Path:
        return self.rounds_path / f"round-{round_index:03d}.npz"

    def load_rounds(self, rounds: int, domain: Any) -> list[tuple[dict[str, Any], Transitions]]:
        """The finished rounds ``0, 1, ...`` (up to ``rounds``) in order, up to the first missing or damaged one.

        A damaged (unreadable) round file is moved aside to ``.corrupt``; the
        rounds after it are run again (they depend on its data).
        """
        return _read_rounds(self.path, self.config, domain, rounds, set_aside=True)

    def save_round(self, round_index: int, record: dict[str, Any], part: Transitions,
                   arrays: Mapping[str, np.ndarray]) -> None:
        """Write a finished round atomically: its record, its gathered transitions and ``arrays``."""
        meta = {"format": ROUND_FORMAT, "version": FORMAT_VERSION, "config_digest": self.digest,
                "round": round_index, "record": record}
        atomic_savez(self.round_path(round_index), meta, {"states": part.states, "actions": part.actions,
                                                          "next_states": part.next_states, **arrays})


def load_run(path: StrPath) -> dict[str, Any]:
    """Read a run directory (no lock needed): ``{"config", "records", "transitions"}``.

    ``transitions`` are every transition of the finished rounds, in order
    (None when no round is finished); only the domains
    :func:`~mtfactors.envs.domain_from_config` rebuilds (the lake, the beads)
    can be read without their domain object.

    Raises
    ------
    ValueError
        When ``path`` is not a learn run, or a round file is damaged or not this run's.
    """
    path = Path(path)
    config_path = path / CONFIG_FILE
    try:
        config = json.loads(config_path.read_text(encoding="utf-8"))["config"]
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise ValueError(f"{config_path}: not a {KIND} ({error})") from error
    if not isinstance(config, dict) or config.get("format") != RUN_FORMAT:
        found = config.get("format") if isinstance(config, dict) else None
        raise ValueError(f"{config_path}: not a {KIND} (format {found!r})")
    domain = domain_from_config(config["domain"], source=str(config_path))
    loaded = _read_rounds(path, config, domain, None, set_aside=False)
    return {"config": config, "records": [record for record, _ in loaded],
            "transitions": Transitions.concatenate([part for _, part in loaded]) if loaded else None}


def _read_rounds(path, config, domain, rounds, *, set_aside):
    """The round files ``0, 1, ...`` of the run at ``path`` (up to ``rounds``, or all), checked against the run.

    A damaged one ends the list: moved aside with ``set_aside`` (a writer), else refused."""
    digest = config_digest(config)
    loaded: list[tuple[dict[str, Any], Transitions]] = []
    steps, round_index = 0, 0
    while rounds is None or round_index <= rounds:
        round_path = path / ROUNDS_DIR / f"round-{round_index:03d}.npz"
        if not round_path.exists():
            break
        try:
            meta, arrays = load_npz(round_path, ROUND_FORMAT, FORMAT_VERSION)
        except ValueError:
            if not set_aside:
                raise
            move_aside(round_path)
            break
        record, part = _check_round(round_path, meta, arrays, digest, round_index, steps, domain, config)
        loaded.append((record, part))
        steps += part.n_samples
        round_index += 1
    return loaded


def _check_round(path, meta, arrays, digest, round_index, steps, domain, config):
    """A round file's record and transitions, checked against the run."""
    if meta.get("config_digest") != digest or meta.get("round") != round_index:
        raise ValueError(f"{path}: round {meta.get('round')!r} of another run (configuration digest "
                         f"{meta.get('config_digest')!r}, this run's {digest}); remove it to run the round again")
    record = meta.get("record")
    missing = [name for name in CURVE_COLUMNS + ("steps_after",) if not isinstance(record, dict) or name not in record]
    if missing:
        raise ValueError(f"{path}: invalid round record (missing {', '.join(missing[:5])})")
    for name in ("states", "actions", "next_states"):
        if name not in arrays:
            raise ValueError(f"{path}: missing array {name!r}")
    try:
        part = Transitions(arrays["states"], arrays["actions"], arrays["next_states"],
                           getattr(domain, "object_types", None), n_actions=int(domain.n_actions),
                           domain=config["domain"] if isinstance(config["domain"], dict) else None)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{path}: invalid transitions: {error}") from error
    if (part.n_factors, part.factor_dim) != (int(domain.n_factors), int(domain.factor_dim)):
        raise ValueError(f"{path}: states of {part.n_factors} factors of dimension {part.factor_dim}, the domain has "
                         f"{domain.n_factors} of dimension {domain.factor_dim}")
    if record["steps"] != steps or record["steps_after"] != steps + part.n_samples:
        raise ValueError(f"{path}: the record says {record['steps']} steps before the round and "
                         f"{record['steps_after']} after, the round files hold {steps} and {steps + part.n_samples}")
    return record, part


def _refuse_other_versions(path):
    """A run directory made by another version of the run format is refused with that reason (not as a run of
    another configuration)."""
    try:
        stored = json.loads((path / CONFIG_FILE).read_text(encoding="utf-8"))["config"]
    except (OSError, ValueError, KeyError, TypeError):
        return  # no run there, or unreadable: open_run_directory says which
    if isinstance(stored, dict) and stored.get("format") == RUN_FORMAT and stored.get("version") != FORMAT_VERSION:
        raise ValueError(f"{path}: a {KIND} of format version {stored.get('version')!r}, written by another version "
                         f"of mtfactors (this one writes version {FORMAT_VERSION}); write to another directory")
