"""The Gibbs sweeps of MT-factors' E-step (eq. 7) as a numba kernel, beside the numpy reference they are tested
against.

A sweep draws every object's type in turn from ``P(c_f | c_{-f}, data)``: the sum, over the groups of rows whose
type tuple contains ``f``, of the group's log-likelihood under the model its tuple would have with ``c_f = c``
(the effective tables of the E-step, one row per group and one column per model). The numpy reference loops over
the objects in Python (a few numpy calls each: its cost grows with the number of objects whatever the data);
:func:`gibbs_sweeps` runs the same loop compiled, on a flat layout of the groups built once per fit
(:func:`sweep_layout`), so that a sweep costs in proportion to the occurrences of the objects in the groups.
Both draw the same types from the same uniform numbers (``rng.random((K, F - 1))``, the numbers the reference's
``rng.random()`` calls draw, in the same order), and add the scores in the same order.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np


class SweepLayout(NamedTuple):
    """The groups of every tuple length in one flat layout (lengths in the blocks' order).

    Attributes
    ----------
    keys : int64 array of shape (G, L_max)
        Each group's tuple of objects (0 the agent), padded with 0.
    lengths : int64 array of shape (G,)
    strides : int64 array of shape (G, L_max)
        The type-tuple index's stride of each position (``C + 1`` to the power of the positions after it).
    table_offset : int64 array of shape (G,)
        Where each group's row of log-likelihoods begins in the flat table (:func:`flat_tables`).
    occurrence_start : int64 array of shape (F + 1,)
    occurrence_group, occurrence_position : int64 arrays
        The groups that contain object ``f`` and its position in each, at
        ``occurrence_start[f]:occurrence_start[f + 1]``, length by length in the blocks' order.
    """

    keys: np.ndarray
    lengths: np.ndarray
    strides: np.ndarray
    table_offset: np.ndarray
    occurrence_start: np.ndarray
    occurrence_group: np.ndarray
    occurrence_position: np.ndarray


def sweep_layout(keys: dict[int, np.ndarray], occurrences: dict[int, list[tuple[np.ndarray, np.ndarray]]],
                 strides: dict[int, np.ndarray], n_models: dict[int, int], n_factors: int) -> SweepLayout:
    """The flat layout of the blocks' groups (``keys[length]`` of shape (G_L, length)), their occurrences
    (``occurrences[length][f] = (groups, positions)``), the strides and the models per length."""
    lengths = list(keys)
    width = max(lengths, default=1)
    sizes = [keys[length].shape[0] for length in lengths]
    first = np.cumsum([0] + sizes)
    flat_keys = np.zeros((first[-1], width), dtype=np.int64)
    flat_strides = np.zeros((first[-1], width), dtype=np.int64)
    group_lengths = np.zeros(first[-1], dtype=np.int64)
    offsets = np.zeros(first[-1], dtype=np.int64)
    table_start = 0
    for index, length in enumerate(lengths):
        rows = slice(first[index], first[index + 1])
        flat_keys[rows, :length] = keys[length]
        flat_strides[rows, :length] = strides[length]
        group_lengths[rows] = length
        offsets[rows] = table_start + np.arange(sizes[index]) * n_models[length]
        table_start += sizes[index] * n_models[length]
    groups, positions, counts = [], [], np.zeros(n_factors, dtype=np.int64)
    for f in range(n_factors):
        for index, length in enumerate(lengths):
            group, position = occurrences[length][f]
            groups.append(first[index] + np.asarray(group, dtype=np.int64))
            positions.append(np.asarray(position, dtype=np.int64))
            counts[f] += len(group)
    return SweepLayout(flat_keys, group_lengths, flat_strides, offsets, np.r_[0, np.cumsum(counts)].astype(np.int64),
                       np.concatenate(groups).astype(np.int64) if groups else np.zeros(0, dtype=np.int64),
                       np.concatenate(positions).astype(np.int64) if positions else np.zeros(0, dtype=np.int64))


def flat_tables(tables: dict[int, np.ndarray]) -> np.ndarray:
    """The effective tables of every length (G_L, M_L), row after row, in the layout's order."""
    return np.concatenate([np.ascontiguousarray(table, dtype=np.float64).ravel() for table in tables.values()])


@numba.njit(cache=True, nogil=True)
def _sweeps(types, n_components, keys, lengths, strides, table_offset, occurrence_start, occurrence_group,
            occurrence_position, table, uniform):
    n_samples = uniform.shape[0]
    n_factors = types.shape[0]
    samples = np.empty((n_samples, n_factors), dtype=np.int64)
    score = np.empty(n_components)
    partial = np.empty(n_components)
    probability = np.empty(n_components)
    for k in range(n_samples):
        for f in range(1, n_factors):
            score[:] = 0.0
            current = -1
            first = True
            for o in range(occurrence_start[f], occurrence_start[f + 1]):
                g = occurrence_group[o]
                length = lengths[g]
                if length != current:  # a new length: the reference adds each length's sum to the score
                    if current != -1:
                        for c in range(n_components):
                            score[c] += partial[c]
                    current = length
                    first = True
                stride = strides[g, occurrence_position[o]]
                base = -types[f] * stride
                for j in range(length):
                    base += types[keys[g, j]] * strides[g, j]
                at = table_offset[g] + base
                for c in range(n_components):
                    value = table[at + stride * (c + 1)]
                    partial[c] = value if first else partial[c] + value
                first = False
            if current != -1:
                for c in range(n_components):
                    score[c] += partial[c]
            top = score.max()
            total = 0.0
            for c in range(n_components):
                probability[c] = np.exp(score[c] - top)
                total += probability[c]
            cumulative = 0.0
            chosen = n_components - 1
            for c in range(n_components):
                cumulative += probability[c] / total
                if cumulative >= uniform[k, f - 1]:
                    chosen = c
                    break
            types[f] = 1 + chosen
        samples[k] = types
    return samples


def gibbs_sweeps(types: np.ndarray, n_components: int, layout: SweepLayout, tables: dict[int, np.ndarray],
                 uniform: np.ndarray) -> np.ndarray:
    """``K`` Gibbs sweeps from ``types`` (F,) (the agent's 0 first, kept): the types after each, (K, F).

    ``uniform`` of shape (K, F - 1): the uniform number of each object's draw in each sweep.
    """
    return _sweeps(np.array(types, dtype=np.int64), int(n_components), layout.keys, layout.lengths,
                   layout.strides, layout.table_offset, layout.occurrence_start, layout.occurrence_group,
                   layout.occurrence_position, flat_tables(tables), np.ascontiguousarray(uniform, dtype=np.float64))


def gibbs_sweeps_reference(types: np.ndarray, n_components: int, keys: dict[int, np.ndarray],
                           occurrences: dict[int, list[tuple[np.ndarray, np.ndarray]]],
                           strides: dict[int, np.ndarray], tables: dict[int, np.ndarray],
                           uniform: np.ndarray) -> np.ndarray:
    """:func:`gibbs_sweeps` in numpy, object by object (the E-step's loop before the kernel)."""
    n_factors = types.size
    candidates = np.arange(1, n_components + 1)
    samples = np.empty((uniform.shape[0], n_factors), dtype=np.int64)
    types = np.array(types, dtype=np.int64)
    for k in range(uniform.shape[0]):
        for f in range(1, n_factors):
            score = np.zeros(n_components)
            for length in keys:
                group, position = occurrences[length][f]
                if group.size == 0:
                    continue
                stride = strides[length][position]
                base = types[keys[length][group]] @ strides[length] - types[f] * stride
                score += tables[length][group[:, None], base[:, None] + stride[:, None] * candidates].sum(0)
            probability = np.exp(score - score.max())
            probability /= probability.sum()
            types[f] = 1 + min(np.searchsorted(np.cumsum(probability), uniform[k, f - 1]), n_components - 1)
        samples[k] = types
    return samples
