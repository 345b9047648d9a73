"""Where the jobs run: in this process, in local worker processes, or on a Dask cluster.

Workers only compute and return results; the launching process writes them
(see :mod:`mtfactors.experiments.store`), so a remote cluster needs no shared
file system.
"""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Iterable, Iterator
from typing import TYPE_CHECKING, Any

from .config import config_digest
from .grid import job_name
from .jobs import run_job

if TYPE_CHECKING:
    from distributed import Client


def execute(jobs: Iterable[dict[str, Any]], config: dict[str, Any], workers: int | None,
            scheduler: str | Client | None) -> Iterator[tuple[dict[str, Any], dict[str, Any]]]:
    """Run ``jobs``; yield ``(job, result)`` as each finishes.

    ``scheduler`` (an address or a ``distributed.Client``) runs them on Dask;
    else ``workers`` local processes (1: in this process; None: one per CPU).
    A failing job raises :class:`JobError`.
    """
    if scheduler is None and workers is None:
        workers = os.cpu_count() or 1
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
            yield job, _result(job, functools.partial(run_job, job, config, os.cpu_count() or 1))
    else:
        import concurrent.futures
        import multiprocessing

        pool = concurrent.futures.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                                      initializer=_die_with_parent)
        finished = False
        try:
            assert workers is not None  # set above when there is no scheduler
            threads = max(1, (os.cpu_count() or 1) // workers)
            running = {pool.submit(run_job, job, config, threads): job for job in jobs}
            for done in concurrent.futures.as_completed(running):
                yield running[done], _result(running[done], done.result)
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
