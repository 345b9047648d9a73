"""The job store of ``reproduce``: the recorded configuration and the finished jobs, written atomically.

``DIR/config.json`` records the resolved configuration (with the package
versions, the code revision and the machine); a run into a directory made
with another configuration refuses (:func:`mtfactors._rundir.open_run_directory`,
which also holds the lock and cleans up). Each finished job is one ``.npz`` in
``DIR/jobs/`` (JSON metadata, never pickle); running again loads what is
there and runs only what is missing.

What a run can rely on:

- **Atomic jobs.** A job's file is written to a temporary file beside its
  final name, flushed to the disk (``fsync``) and renamed: ``DIR/jobs/`` holds
  only complete job files. A failed write (a full disk, a quota, an I/O error)
  removes its temporary file and raises an ``OSError`` naming the file; the jobs
  finished before are kept and the same command again resumes.
- **One writer.** ``RunDirectory(..., lock=True)`` (what ``reproduce`` does)
  holds an exclusive lock on ``DIR/.lock`` until :meth:`RunDirectory.close`
  (or the end of its ``with`` block, or of the process): a second writer of the
  same directory refuses at once with :class:`~mtfactors._rundir.RunLockedError`
  naming the holder's pid. Readers (``lock=False``) take no lock.
- **Resume.** The writer removes the temporary files a killed run left. A
  damaged job file (truncated, or failing the zip archive's checksums: harm
  done after it was written) is moved aside to ``NAME.npz.corrupt`` and its
  job runs again (listed in :attr:`RunDirectory.set_aside`); an intact file
  that is not this job's (another job, configuration or format version) is
  refused. A reader (``lock=False``) refuses a damaged file too.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

from .._io import atomic_savez, is_damaged, load_npz, move_aside, write_error
from .._rundir import RunLock, config_changes, config_digest, open_run_directory
from .._validation import StrPath
from .grid import job_name

JOB_FORMAT = "mtfactors.reproduce-job"
JOB_FORMAT_VERSION = 1
JOBS_DIR = "jobs"
#: What :func:`~mtfactors._rundir.open_run_directory`'s messages call a run of ``reproduce``.
KIND = "reproduce run"


class RunDirectory:
    """The output directory of a run: its configuration and finished jobs.

    Parameters
    ----------
    path : str or path
    config : dict
        From :func:`~mtfactors.experiments.config.resolve_config`.
    lock : bool
        Hold the directory's exclusive lock until :meth:`close` (a context
        manager closes on exit): what a writer does. Without it the directory
        is only read, apart from creating it and its ``config.json`` when new.
        A writer extends a finished run to a configuration with more trials or
        more sizes (:func:`extends`): its job files stay, the new jobs are run.
    preset : str, optional
        Where the configuration came from (a preset's name or file), recorded
        in a new ``config.json``.

    Raises
    ------
    ValueError
        When ``path`` holds a run of another kind or another configuration
        (:class:`~mtfactors._rundir.OtherConfigurationError`), or files that
        are not a run's; :class:`RunLockedError` (a ``ValueError``) when
        ``lock`` and another process holds the lock.
    """

    def __init__(self, path: StrPath, config: dict[str, Any], *, lock: bool = False,
                 preset: str | None = None) -> None:
        self._lock: RunLock | None = None
        self.path = Path(path)
        self.config = config
        self.digest = config_digest(config)
        self.jobs_path = self.path / JOBS_DIR
        #: job files found damaged and moved aside by :meth:`load` (their jobs run again)
        self.set_aside: list[Path] = []
        state = open_run_directory(self.path, config, kind=KIND, lock=lock, subdirectories=(JOBS_DIR,),
                                   extends=extends, record=None if preset is None else {"preset": preset})
        self._lock, self.resumed, self.extended = state.lock, state.resumed, state.extended
        #: the preset the run was started from, as its config.json records it (None when it records none)
        self.preset: str | None = state.record.get("preset") if isinstance(state.record.get("preset"), str) else None
        #: the configuration digests whose job files belong to this run (one per extension)
        self.digests = state.digests

    @property
    def locked(self) -> bool:
        """Whether this object holds the directory's lock."""
        return self._lock is not None

    def close(self) -> None:
        """Release the lock (if held); the object can still read."""
        lock, self._lock = getattr(self, "_lock", None), None
        if lock is not None:
            lock.release()

    def __enter__(self) -> RunDirectory:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # pragma: no cover - at interpreter shutdown
            pass

    def job_path(self, job: Mapping[str, Any]) -> Path:
        return self.jobs_path / f"{job_name(job)}.npz"

    def load(self, job: Mapping[str, Any]) -> dict[str, Any] | None:
        """The stored result of ``job``, or None when it has not finished.

        A damaged (unreadable) job file is moved aside and None returned when
        this object holds the lock; without the lock it is refused.
        """
        path = self.job_path(job)
        if not path.exists():
            return None
        try:
            meta, arrays = load_npz(path, JOB_FORMAT, JOB_FORMAT_VERSION)
        except ValueError as error:
            if not is_damaged(path):
                raise
            if self._lock is None:
                raise ValueError(f"{error}; a damaged job file: reproduce with the same --out moves it aside "
                                 "and runs its job again") from error
            self.set_aside.append(move_aside(path))
            return None
        if meta.get("job") != job or meta.get("config_digest") not in self.digests:
            raise ValueError(f"{path}: result of another job or configuration; remove it to run the job again")
        return {"rows": meta["rows"], "seconds": meta["seconds"], "cpu_seconds": meta.get("cpu_seconds"),
                "arrays": arrays}

    def save(self, job: Mapping[str, Any], result: Mapping[str, Any]) -> None:
        """Write a finished job atomically and durably (all of it, or nothing).

        Raises
        ------
        OSError
            Naming the file (and "disk full" for a full disk or quota) when
            the write fails; no partial file is left.
        """
        path = self.job_path(job)
        meta = {
            "format": JOB_FORMAT, "version": JOB_FORMAT_VERSION, "job": job, "config_digest": self.digest,
            "rows": result["rows"], "seconds": result["seconds"], "cpu_seconds": result.get("cpu_seconds"),
        }
        try:
            atomic_savez(path, meta, result.get("arrays", {}), durable=True)
        except OSError as error:
            raise write_error(error, f"{path}: could not save the result of job {job_name(job)}",
                              "no partial file is left and the jobs finished before are kept; "
                              "run the same command again to resume") from error


#: The settings a finished run can be extended in: (section, key) -> whether the new value extends the stored one.
EXTENSIBLE: dict[tuple[str, str], Callable[[Any, Any], bool]] = {
    ("grid", "trials"): lambda there, now: isinstance(there, int) and isinstance(now, int) and now >= there,
    ("grid", "sizes"): lambda there, now: set(there) <= set(now),
}


def extends(stored: Mapping[str, Any], config: Mapping[str, Any]) -> bool:
    """Whether ``config`` is ``stored`` with more trials, more sizes, or both, and nothing else changed: every
    job of ``stored`` is a job of ``config`` with the same result (each job is seeded by its own size and trial),
    so its file stays valid."""
    changes = config_changes(stored, config)
    for setting, there, now in changes:
        section, _, key = setting.partition(".")
        rule = EXTENSIBLE.get((section, key))
        if rule is None or not rule(there, now):
            return False
    return bool(changes)
