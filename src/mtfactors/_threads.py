"""Thread budgets for the numba kernels."""

from __future__ import annotations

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
