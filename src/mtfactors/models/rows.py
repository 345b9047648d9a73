"""Rows and blocks: the unit of data of every factor model, and the preprocessing fits share.

A *row* is one factor ``f`` of one transition ``n``: its dependency tuple
``h = g_f(s_n)`` (``f`` first, padded with -1), the factors ``x_h``, the
action and the factor's next state ``x'_f``. Rows are handled in blocks of
equal tuple length ``L`` (a model's inputs differ in size between lengths);
a row whose tuple is empty (a dependency row starting with -1) has no learned
model and is in no block. What a factor family makes of a block's rows (the
Gaussian family's features and changes, the categorical family's contexts and
values) is the block's :attr:`RowBlock.data`, formed on first use.
"""

from __future__ import annotations

import contextlib
import functools
import json
import threading
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
from numpy.typing import ArrayLike

from ..data import Transitions

if TYPE_CHECKING:
    from .family import FactorFamily

_T = TypeVar("_T")


class RowBlock:
    """All rows whose dependency tuple has ``length`` factors.

    Attributes
    ----------
    length : int
    sample : int array (R,)   transition index n of each row
    factor : int array (R,)   factor f of each row
    keys : int array (R, length)   the tuple h (f first)
    x_h : array (R, length, D)    the factors of the tuple
    actions : int array (R,)
    next_states : array (R, D) or None (prediction)    ``x'_f`` of each row
    family : FactorFamily
    data
        The family's inputs and targets of the rows (:meth:`FactorFamily.row_data`), formed on first use.
    """

    def __init__(self, length: int, sample: np.ndarray, factor: np.ndarray, keys: np.ndarray, x_h: np.ndarray,
                 actions: np.ndarray, next_states: np.ndarray | None, family: FactorFamily) -> None:
        self.length, self.sample, self.factor, self.keys = length, sample, factor, keys
        self.x_h, self.actions, self.next_states, self.family = x_h, actions, next_states, family

    @property
    def n_rows(self) -> int:
        return self.sample.size

    @functools.cached_property
    def data(self) -> Any:
        return self.family.row_data(self)

    def statistics(self, group: np.ndarray, n_groups: int) -> Any:
        """The family's statistics of the rows of each group (leading axis ``n_groups``)."""
        return self.family.block_statistics(self, group, n_groups)


def build_blocks(family: FactorFamily, states: np.ndarray, actions: np.ndarray, dependency: np.ndarray,
                 next_states: np.ndarray | None = None, lengths: np.ndarray | None = None) -> dict[int, RowBlock]:
    """Split the rows of a batch into blocks by tuple length.

    Parameters
    ----------
    family : FactorFamily
    states : array (N, F, D)
    actions : int array (N,)
    dependency : int array (N, F, L_max), padded with -1
    next_states : array (N, F, D), optional
    lengths : int array (N, F), optional
        Use only the first ``lengths[n, f]`` entries of each tuple (the
        fallback of the models' ``_resolve``); by default the whole tuple.

    Returns
    -------
    dict {length: RowBlock} for the lengths >= 1 present; rows are factor-major
    (the rows of one factor together). Rows of length 0 (no learned model) are left out.
    """
    if lengths is None:
        lengths = tuple_lengths(dependency)
    blocks = {}
    n_factors = states.shape[1]
    # Gathers through flat row indices (np.take on one axis): the same values as fancy indexing, faster.
    flat_states = states.reshape(-1, states.shape[-1])
    flat_dependency = dependency.reshape(-1, dependency.shape[-1])
    for length in np.unique(lengths):
        length = int(length)
        if length == 0:
            continue
        factor, sample = np.nonzero((lengths == length).T)
        row = sample * n_factors + factor
        keys = np.take(flat_dependency[:, :length], row, axis=0)
        x_h = np.take(flat_states, sample[:, None] * n_factors + keys, axis=0)
        following = None if next_states is None else np.take(next_states.reshape(-1, next_states.shape[-1]), row,
                                                               axis=0)
        blocks[length] = RowBlock(length, sample, factor, keys, x_h, actions[sample], following, family)
    return blocks


def tuple_lengths(dependency: np.ndarray) -> np.ndarray:
    """The length of every dependency tuple: its entries before the first -1 (0 for a row without a model)."""
    dependency = np.asarray(dependency)
    alive = np.ones(dependency.shape[:-1], dtype=bool)
    length = np.zeros(dependency.shape[:-1], dtype=np.int64)
    for j in range(dependency.shape[-1]):  # a short last axis: a loop over it beats cumprod's int64 pass
        alive &= dependency[..., j] >= 0
        length += alive
    return length


_shared = threading.local()


@contextlib.contextmanager
def shared_preprocessing(store: dict | None = None) -> Iterator[None]:
    """Within the block, fits and scores on the same ``Transitions`` reuse the
    work that depends only on the data and the domain: the dependency tuples
    ``g_f(s)``, the row blocks and their features (the many fits of one
    :func:`~mtfactors.models.select_model`). The data must not change inside
    the block. Nested blocks share the outer one's store; ``store`` (from
    :func:`preprocessing_store` in another thread) joins that thread's.
    """
    outer = getattr(_shared, "store", None)
    _shared.store = store if store is not None else ({} if outer is None else outer)
    try:
        yield
    finally:
        _shared.store = outer


def preprocessing_store() -> dict | None:
    """The store of this thread's :func:`shared_preprocessing` block (None outside one): threads that work on
    the same data pass it to theirs."""
    return getattr(_shared, "store", None)


_store_lock = threading.Lock()


def reuse(transitions: Transitions, domain: object, tag: str, compute: Callable[[], _T]) -> _T:
    """``compute()``, or its result from an earlier call with the same data,
    domain and tag inside :func:`shared_preprocessing` (computed once when threads share the store)."""
    store = getattr(_shared, "store", None)
    if store is None:
        return compute()
    config = getattr(domain, "to_config", None)
    domain_key = json.dumps(config(), sort_keys=True) if callable(config) else id(domain)
    key = (id(transitions), domain_key, tag)
    with _store_lock:
        lock = store.setdefault(("lock",) + key, threading.Lock())
    with lock:
        if key not in store:
            store[key] = (transitions, compute())  # holding transitions keeps its id unique
    return store[key][1]


def encode_keys(keys: ArrayLike, base: int) -> np.ndarray:
    """Encode tuples of small non-negative ints as int64 (``sum k_j base^(L-1-j)``)."""
    keys = np.asarray(keys, dtype=np.int64)
    powers = base ** np.arange(keys.shape[-1] - 1, -1, -1, dtype=np.int64)
    return keys @ powers


def expand_groups(starts: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """Row indices ``starts[i] .. starts[i] + sizes[i] - 1`` for all i, concatenated."""
    total = int(sizes.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    offsets = np.repeat(starts - np.r_[0, np.cumsum(sizes)[:-1]], sizes)
    return np.arange(total) + offsets
