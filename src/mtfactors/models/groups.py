"""The rows of one tuple length grouped by factor tuple: what MT-factors' E- and M-steps work on.

All rows of a group (one factor tuple ``h``) share the model under every
assignment of types, so the E-step needs per-group log-likelihood tables
``(G, M)`` only. A block keeps its family's per-group statistics (blocks of
large groups, such as the factors alone), or its rows sorted by group
(blocks of many small groups, where statistics would be larger than the
rows), as the family prefers.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse

from .family import FactorFamily
from .rows import RowBlock, encode_keys, expand_groups


class GroupBlock:
    """The rows of one tuple length, grouped by factor tuple.

    Attributes
    ----------
    length : int
    keys : (G, length) int      the factor tuple of each group
    sizes : (G,) int            rows per group
    rows_mode : bool
    stats : the family's statistics (G, ...) or None      (statistics mode)
    rows : the family's row data, sorted by group, or None (rows mode)
    starts : (G,) int           first row of each group (rows mode; empty otherwise)
    """

    def __init__(self, block: RowBlock, n_factors: int, family: FactorFamily) -> None:
        self.length = block.length
        self.family = family
        codes, first, group = np.unique(encode_keys(block.keys, n_factors), return_index=True, return_inverse=True)
        group = group.ravel()
        self.keys = block.keys[first]
        self.sizes = np.bincount(group, minlength=codes.size)
        self.rows_mode = family.prefers_rows(codes.size, block.n_rows, block.length)
        self.rows: Any = None
        self.stats: Any = None
        self.starts = np.zeros(0, dtype=np.int64)
        if self.rows_mode:
            self.rows = block.data[np.argsort(group, kind="stable")]
            self.starts = np.r_[0, np.cumsum(self.sizes)[:-1]]
        else:
            self.stats = block.statistics(group, codes.size)

    @property
    def n_groups(self) -> int:
        return self.keys.shape[0]

    def group_statistics(self, mask: np.ndarray | None = None) -> Any:
        """Statistics of the groups in ``mask`` (all by default)."""
        mask = np.ones(self.n_groups, dtype=bool) if mask is None else mask
        if not self.rows_mode:
            return self.stats[mask]
        index = np.flatnonzero(mask)
        rows = expand_groups(self.starts[index], self.sizes[index])
        group = np.repeat(np.arange(index.size), self.sizes[index])
        return self.family.statistics(self.rows[rows], group, index.size)

    def log_likelihood(self, params: Any, prefix_length: int | None = None,
                       groups: np.ndarray | None = None) -> np.ndarray:
        """Summed log-likelihood of each group under each model: (G, M).

        With ``prefix_length``, the rows are scored as rows of the first
        ``prefix_length`` factors of their tuple (the fallback). With
        ``groups`` (int array), only those groups, in that order: (len(groups), M).
        """
        prefix = self.length if prefix_length is None else prefix_length
        if self.rows_mode:
            data, starts = self.rows, self.starts
            if groups is not None:
                data = self.rows[expand_groups(self.starts[groups], self.sizes[groups])]
                starts = np.r_[0, np.cumsum(self.sizes[groups])[:-1]].astype(np.int64)
            rows = self.family.row_table(self.family.prefix_data(data, self.length, prefix), params)
            if not rows.shape[0]:
                return np.zeros((0 if groups is None else len(groups), params.n_models))
            return np.add.reduceat(rows, starts, axis=0)
        stats = self.stats if groups is None else self.stats[groups]
        return self.family.table(self.family.prefix_statistics(stats, self.length, prefix), params)

    def model_statistics(self, group: np.ndarray, model: np.ndarray, weight: np.ndarray, n_models: int) -> Any:
        """Statistics of every model from weighted (group, model) pairs."""
        if self.rows_mode:
            row_model = np.repeat(model, self.sizes[group])
            row_weight = np.repeat(weight, self.sizes[group])
            if group.size == self.n_groups and np.array_equal(group, np.arange(self.n_groups)):
                data = self.rows  # every group once, in order (the type samples agree): the rows as they are
            else:
                data = self.rows[expand_groups(self.starts[group], self.sizes[group])]
            return self.family.statistics(data, row_model, n_models, row_weight)
        matrix = scipy.sparse.csr_matrix((weight, (model, group)), shape=(n_models, self.n_groups))
        return self.stats.combine(matrix)
