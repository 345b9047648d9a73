"""Thread budgets for the numba kernels."""

from __future__ import annotations

import numba


class numba_threads:
    """Context that runs numba's parallel kernels on at most ``threads``
    threads (clipped to ``[1, NUMBA_NUM_THREADS]``) and restores the previous
    number on exit. Results of this package's kernels do not depend on it.
    """

    def __init__(self, threads):
        self.threads = max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS))

    def __enter__(self):
        self.saved = numba.get_num_threads()
        numba.set_num_threads(self.threads)
        return self

    def __exit__(self, *exc):
        numba.set_num_threads(self.saved)
