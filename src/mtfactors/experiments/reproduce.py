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

The driver here ties the parts together, each a module of its own:
:mod:`~mtfactors.experiments.config` (presets and the resolved configuration),
:mod:`~mtfactors.experiments.grid` (the jobs and their seeds: results are
identical whatever the backend and the number of workers),
:mod:`~mtfactors.experiments.store` (the run directory, resumable),
:mod:`~mtfactors.experiments.backends` (this process, local processes, Dask),
:mod:`~mtfactors.experiments.jobs` (what one job computes) and
:mod:`~mtfactors.experiments.report` (tables, tests, report.md) with
:mod:`~mtfactors.experiments.figures`.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from typing import TYPE_CHECKING, Any, TextIO

from .._io import plural, write_error
from .._validation import StrPath, check_int
from .backends import execute
from .grid import job_name, make_jobs
from .report import write_report
from .store import RunDirectory

if TYPE_CHECKING:
    from distributed import Client


def reproduce(config: dict[str, Any], out: StrPath, *, workers: int | None = None,
              scheduler: str | Client | None = None, quiet: bool = False,
              stream: TextIO | None = None, preset: StrPath | None = None) -> dict[str, Any]:
    """Run (or finish) the experiment of ``config`` into ``out`` and write the report.

    Parameters
    ----------
    config : dict
        From :func:`~mtfactors.experiments.config.resolve_config`.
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
    preset : str or path, optional
        The preset ``config`` was resolved from (a name or a file), recorded
        in a new run's ``config.json`` and named in ``report.md``.

    Returns
    -------
    dict
        ``{"out", "jobs", "skipped", "ran", "seconds", "files"}``.

    Raises
    ------
    mtfactors._rundir.RunLockedError
        (a ``ValueError``) When another run holds the lock of ``out``: one run
        at a time writes a directory, re-rendering a finished one included.
    OSError
        When a job's file or the report cannot be written (a full disk): one
        line naming the file; the jobs saved before are kept, and the same
        call again resumes.
    JobError
        When a job fails (a bug), or its Dask workers died too many times.

    Notes
    -----
    Each finished job is saved atomically (complete, or not at all) as soon
    as it finishes; a run stopped by a kill, a failed write or an error loses
    only the jobs in flight. See :mod:`~mtfactors.experiments.store`.
    """
    from tqdm.auto import tqdm

    if scheduler is not None and workers is not None:
        raise ValueError("give either workers (local processes) or scheduler (a Dask cluster), not both")
    if workers is not None:
        workers = check_int(workers, "workers", minimum=1)
    stream = sys.stderr if stream is None else stream
    start = time.perf_counter()
    source = None if preset is None else os.fspath(preset)
    with RunDirectory(out, config, lock=True, preset=source) as directory:  # one writer; released on any exit
        jobs = make_jobs(config)
        results = {}
        for job in jobs:
            stored = directory.load(job)
            if stored is not None:
                results[job_name(job)] = stored
        if directory.extended and not quiet:
            print(f"reproduce: {directory.path} extended to {plural(config['grid']['trials'], 'trial')} at sizes "
                  f"{config['grid']['sizes']}; its {plural(len(results), 'finished job')} kept", file=stream)
        for aside in directory.set_aside:
            print(f"reproduce: a damaged (unreadable) job file moved aside to {aside}; its job runs again",
                  file=stream)
        pending = [job for job in jobs if job_name(job) not in results]
        if workers is None and scheduler is None:
            workers = max(1, min(os.cpu_count() or 1, len(pending)))
        if not quiet:
            address = (scheduler if isinstance(scheduler, str)
                       else getattr(getattr(scheduler, "scheduler", None), "address", ""))
            where = f"the Dask scheduler {address}" if scheduler is not None else (
                "this process" if workers == 1 else f"{workers} local processes")
            print(f"reproduce {config['name']} into {directory.path}: {plural(len(jobs), 'job')}, "
                  f"{len(results)} already done, {len(pending)} to run on {where}", file=stream)
        bar = tqdm(total=len(jobs), initial=len(results), unit="job", desc="reproduce", file=stream,
                   disable=quiet, dynamic_ncols=True)
        try:
            # closing: the jobs still in flight stop before the lock is released, whatever ends the loop
            with contextlib.closing(execute(pending, config, workers, scheduler,
                                            log=lambda line: bar.write(line, file=stream))) as finished:
                for job, result in finished:
                    directory.save(job, result)
                    results[job_name(job)] = result
                    bar.update(1)
                    if not quiet:
                        bar.write(f"done {job_name(job)} in {result['seconds']:.1f} s: {_describe(result['rows'])}",
                                  file=stream)
        finally:
            bar.close()
        try:
            recorded = directory.preset if source is None else source
            files = write_report(directory.path, config, [(job, results[job_name(job)]) for job in jobs],
                                 preset=recorded)
        except OSError as error:
            raise write_error(error, f"{directory.path}: could not write the report",
                              "every job is saved; run the same command again to write it") from error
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
