"""Thread budgets: the numba kernels' (:class:`numba_threads`) and BLAS's (:func:`single_threaded_blas`)."""

from __future__ import annotations

import contextlib
import functools
from typing import Any

import numba


class numba_threads:
    """Context that runs numba's parallel kernels on at most ``threads``
    threads (clipped to ``[1, NUMBA_NUM_THREADS]``) and restores the previous
    number on exit. Results of this package's kernels do not depend on it.
    """

    def __init__(self, threads: int) -> None:
        self.threads = max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS))  # type: ignore[attr-defined]  # numba.config sets it at import

    def __enter__(self) -> numba_threads:
        self.saved = numba.get_num_threads()
        numba.set_num_threads(self.threads)
        return self

    def __exit__(self, *exc: Any) -> None:
        numba.set_num_threads(self.saved)


def single_threaded_blas() -> contextlib.AbstractContextManager[Any]:
    """Context that limits BLAS to one thread.

    The models' linear algebra is many small products and solves (matrices
    of 36 to 171 rows), for which BLAS threads cost more than they give
    (measured in ``docs/models.md``, "Single-threaded BLAS"); parallelism
    belongs one level up, in the jobs of the experiment.
    """
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")


@functools.lru_cache(maxsize=1)
def blas_controller() -> Any:
    """A threadpoolctl controller made once (:func:`single_threaded_blas` looks for the BLAS libraries
    anew at every call, which is too slow for the lookahead's every step)."""
    import scipy.linalg  # noqa: F401  (its BLAS is loaded before the controller looks for libraries)
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()
