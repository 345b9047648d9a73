"""Where the jobs run: in this process, in local worker processes, or on a Dask cluster.

Workers only compute and return results; the launching process writes them
(see :mod:`mtfactors.experiments.store`), so a remote cluster needs no shared
file system, and a worker that dies leaves no file behind. Such a job runs again
(see :func:`execute`); jobs are deterministic, so the results are those of a
run without the fault.
"""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Callable, Generator, Iterable, Iterator
from typing import TYPE_CHECKING, Any

from .._rundir import config_digest
from .grid import job_name
from .jobs import run_job

if TYPE_CHECKING:
    from distributed import Client

#: times :func:`execute` resubmits a Dask job after the scheduler gave up on it (``KilledWorker``)
KILLED_RETRIES = 2


def execute(jobs: Iterable[dict[str, Any]], config: dict[str, Any], workers: int | None,
            scheduler: str | Client | None, *, killed_retries: int = KILLED_RETRIES,
            log: Callable[[str], object] | None = None,
            function: Callable[[dict[str, Any], dict[str, Any], int], dict[str, Any]] = run_job,
            name: Callable[[dict[str, Any]], str] = job_name,
            ) -> Generator[tuple[dict[str, Any], dict[str, Any]], None, None]:
    """Run ``jobs``; yield ``(job, result)`` as each finishes.

    ``function(job, config, threads)`` computes a job (the experiment's :func:`~mtfactors.experiments.jobs.run_job`
    by default; any module-level function of that signature, e.g. the studies' in ``benchmarks/``), ``name(job)``
    names it in messages and Dask keys.

    ``scheduler`` (an address or a ``distributed.Client``) runs them on Dask;
    else ``workers`` local processes (1: in this process; None: one per CPU).
    A failing job raises :class:`JobError`.

    On Dask, a job whose worker dies (killed, out of memory) is run again on
    another worker: by the scheduler itself up to its
    ``distributed.scheduler.allowed-failures`` (3 by default), then, when the
    scheduler gives up (``KilledWorker``), resubmitted here up to
    ``killed_retries`` more times, each announced through ``log``. With
    local processes a dying worker breaks the pool: the unfinished jobs run
    again on a new one, up to ``killed_retries`` times (each announced
    through ``log``), then :class:`JobError`. Jobs are deterministic, so a
    job run again gives the same result.
    """
    if scheduler is None and workers is None:
        workers = os.cpu_count() or 1
    if scheduler is not None:
        from distributed import Client

        client = scheduler if isinstance(scheduler, Client) else Client(scheduler, timeout="30s")
        try:
            yield from _on_dask(client, jobs, config, killed_retries, log, function, name)
        finally:
            if client is not scheduler:
                client.close()
    elif workers == 1:
        for job in jobs:
            yield job, _result(job, functools.partial(function, job, config, os.cpu_count() or 1), name)
    else:
        assert workers is not None  # set above when there is no scheduler
        yield from _on_local_pool(list(jobs), config, workers, killed_retries, log, function, name)


def _on_local_pool(jobs: list[dict[str, Any]], config: dict[str, Any], workers: int, killed_retries: int,
                   log: Callable[[str], object] | None, function: Callable[..., dict[str, Any]] = run_job,
                   name: Callable[[dict[str, Any]], str] = job_name
                   ) -> Iterator[tuple[dict[str, Any], dict[str, Any]]]:
    """``workers`` local processes. A worker that dies (killed, out of memory) breaks the whole pool
    (``BrokenProcessPool``: which job it ran is not known); the jobs not finished then run again on a new pool,
    up to ``killed_retries`` times."""
    import concurrent.futures
    import multiprocessing
    from concurrent.futures.process import BrokenProcessPool

    remaining = dict(enumerate(jobs))
    threads = max(1, (os.cpu_count() or 1) // workers)
    for attempt in range(killed_retries + 1):
        pool = concurrent.futures.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                                      initializer=_die_with_parent)
        finished, broken = False, None
        try:
            running = {pool.submit(function, job, config, threads): index for index, job in remaining.items()}
            for done in concurrent.futures.as_completed(running):
                try:
                    result = done.result()
                except BrokenProcessPool as error:
                    broken = error
                    break
                except Exception as error:
                    raise JobError(f"job {name(remaining[running[done]])} failed: {type(error).__name__}: "
                                   f"{error}") from error
                yield remaining.pop(running[done]), result
            if broken is not None:  # jobs that finished before the pool broke are kept
                for future, index in running.items():
                    if index in remaining and future.done() and not future.cancelled() and future.exception() is None:
                        yield remaining.pop(index), future.result()
            finished = True
        finally:
            if not finished:  # interrupted or failed: stop the jobs in flight now
                # concurrent.futures has no public way to stop running jobs (shutdown only cancels the queued
                # ones); its pool keeps its worker processes in ``_processes`` (tested in
                # tests/test_reproduce_faults.py, so that a Python without it is noticed), and without it the
                # jobs in flight run to their end before shutdown returns
                for process in list((getattr(pool, "_processes", None) or {}).values()):
                    process.terminate()
            pool.shutdown(wait=finished, cancel_futures=True)
        if broken is None:
            return
        if attempt == killed_retries:
            raise JobError(f"a worker process died (killed, or out of memory) {attempt + 1} times with "
                           f"{len(remaining)} jobs unfinished (the jobs finished before are kept: run the same "
                           "command again to resume)") from broken
        if log is not None:
            log(f"a worker process died (killed, or out of memory); running the {len(remaining)} unfinished "
                f"jobs again on new workers ({attempt + 1} of {killed_retries})")


class JobError(RuntimeError):
    """A job of the experiment failed (a bug, not a user error)."""


def _on_dask(client: Client, jobs: Iterable[dict[str, Any]], config: dict[str, Any], killed_retries: int,
             log: Callable[[str], object] | None, function: Callable[..., dict[str, Any]] = run_job,
             name: Callable[[dict[str, Any]], str] = job_name) -> Iterator[tuple[dict[str, Any], dict[str, Any]]]:
    from distributed import KilledWorker, as_completed

    digest = config_digest(config)

    def submit(job, attempt):
        retry = f"-retry{attempt}" if attempt else ""
        return client.submit(function, job, config, 1, key=f"mtfactors-{name(job)}-{digest}{retry}", pure=False)

    running = {submit(job, 0): (job, 0) for job in jobs}
    submitted = list(running)
    try:
        finished = as_completed(list(running))
        for future in finished:
            job, attempt = running.pop(future)
            try:
                result = future.result()
            except KilledWorker as error:
                if attempt >= killed_retries:
                    raise JobError(
                        f"job {name(job)} failed: the workers running it died {attempt + 1} times "
                        f"(killed, or out of memory: see the workers' logs); {error}") from error
                if log is not None:
                    log(f"job {name(job)}: its worker died (killed, or out of memory); "
                        f"running it again ({attempt + 1} of {killed_retries})")
                again = submit(job, attempt + 1)
                running[again] = (job, attempt + 1)
                submitted.append(again)
                finished.add(again)
                continue
            except Exception as error:
                raise JobError(f"job {name(job)} failed: {type(error).__name__}: {error}") from error
            yield job, result
    finally:
        client.cancel(submitted)


def _result(job, get, name=job_name):
    try:
        return get()
    except Exception as error:
        raise JobError(f"job {name(job)} failed: {type(error).__name__}: {error}") from error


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
