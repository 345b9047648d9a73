"""Quadratic features ``phi(x_h, a)`` of the Gaussian factor model (Sec. 5.2).

``z = (1, x_h, a)`` is the constant, the factors of the dependency tuple ``h``
(the factor itself first) and the action as its vector from the domain's
action table; ``phi`` is the upper triangle of ``z (x) z`` (all products
``z_i z_j`` with ``i <= j``), so ``B = len(z) (len(z) + 1) / 2``: 36, 91, 171
for ``|h| = 1, 2, 3`` with 5-dimensional factors and 2-dimensional actions.

Each entry of ``x`` and ``a`` is divided by a per-dimension scale before the
products (the lake: the range of each state entry). The paper uses raw ``z``;
scaling gives every coefficient the same footing under the ridge penalty
``lambda ||W||^2`` and keeps ``Phi^T Phi`` well conditioned (positions reach
200, so raw ``b^2`` would be 40,000 times larger than the constant).

Because ``z`` of a tuple's prefix ``h[:l]`` is a sub-vector of ``z`` of ``h``,
the features of the prefix are a subset of the columns of ``phi``
(:meth:`FeatureMap.prefix_columns`): a model of a shorter tuple can be scored
on statistics computed for the longer one.

Beyond the paper (off by default): ``extra`` appends, after the quadratic
columns, ``E`` features of each factor of the tuple and the action, given by
the domain (``domain.extra_features(x, actions)``, shape ``(..., E)``), in
the tuple's order: ``phi = (upper triangle of z z^T, e(x_h1, a), ...,
e(x_hL, a))``. They are per factor, so the prefix property still holds. The
lake's (:meth:`mtfactors.envs.LakeCrossing.extra_features`) make the boat's
action term, which divides by its speed, and the rotation of every velocity
linear in the features.

Also beyond the paper (off by default): features relative to the factor
itself, for worlds whose dynamics do not depend on where a factor is (a road,
an open plane). A domain declares ``position_entries``: numbers of a factor
that enter ``z`` only as each dependency member's value minus the factor's
own (the factor's own value is left out), and ``relative_entries``: numbers
that enter as the member's value minus the factor's own, the factor's own
value kept (a speed, whose difference is the closing speed). Then ``z = (1,
x_f / s without the positions, (x_g1 - x_f) / s on the relative entries and
x_g1 / s on the others, ..., a / s_a)``: the prefix property still holds,
and the features of a data set moved as a whole along the position entries
are unchanged.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import TYPE_CHECKING, Literal

import numpy as np
from numpy.typing import ArrayLike

from ._validation import as_float_array, check_int

if TYPE_CHECKING:
    from .domain import FactoredDomain


class FeatureMap:
    """``phi(x_h, a)`` for a domain's factor dimension and action table.

    Parameters
    ----------
    action_table : array of shape (n_actions, action_dim)
        Action vector of each action index.
    factor_dim : int
        Dimension ``D`` of every factor.
    state_scale : array of shape (factor_dim,), optional
        Divisor of each factor entry (default ones).
    action_scale : array of shape (action_dim,), optional
        Divisor of each action entry (default ones).
    extra : callable, optional
        ``extra(x, actions)``: raw factors of shape ``(..., factor_dim)`` and
        action indices broadcastable to ``(...)`` -> features of shape
        ``(..., n_extra)``, appended per factor of the tuple (beyond the paper;
        none by default).
    n_extra : int, default 0
        ``E``, the number of ``extra`` features per factor (required with ``extra``).
    position_entries : sequence of int, optional
        Numbers of a factor taken relative to the factor itself, the
        factor's own value left out of ``z`` (beyond the paper; none by default).
    relative_entries : sequence of int, optional
        Numbers of a factor taken relative to the factor itself, the
        factor's own value kept (beyond the paper; none by default). Disjoint
        from ``position_entries``.
    """

    def __init__(self, action_table: ArrayLike, factor_dim: int, state_scale: ArrayLike | None = None,
                 action_scale: ArrayLike | None = None,
                 extra: Callable[[np.ndarray, ArrayLike], ArrayLike] | None = None, n_extra: int = 0,
                 position_entries: ArrayLike | None = None, relative_entries: ArrayLike | None = None) -> None:
        action_table = as_float_array(action_table, "action_table")
        if action_table.ndim != 2 or action_table.shape[0] < 1:
            raise ValueError(f"action_table must have shape (n_actions, action_dim), got {action_table.shape}")
        self.action_table = action_table
        self.factor_dim = check_int(factor_dim, "factor_dim", minimum=1)
        self.action_dim = action_table.shape[1]
        self.state_scale = _scale(state_scale, self.factor_dim, "state_scale")
        self.action_scale = _scale(action_scale, self.action_dim, "action_scale")
        self._scaled_actions = action_table / self.action_scale
        if extra is not None and not callable(extra):
            raise TypeError(f"extra must be a callable extra(x, actions) or None, got {type(extra).__name__}")
        if isinstance(n_extra, bool) or not isinstance(n_extra, (int, np.integer)) or n_extra < 0:
            raise ValueError(f"n_extra must be a non-negative int, got {n_extra!r}")
        if (extra is None) != (int(n_extra) == 0):
            raise ValueError(f"extra and n_extra > 0 go together; got extra={extra!r}, n_extra={n_extra}")
        self.extra = extra
        self.n_extra = int(n_extra)
        self.position_entries = _entries(position_entries, self.factor_dim, "position_entries")
        self.relative_entries = _entries(relative_entries, self.factor_dim, "relative_entries")
        if np.intersect1d(self.position_entries, self.relative_entries).size:
            raise ValueError(f"position_entries and relative_entries must be disjoint, got "
                             f"{self.position_entries.tolist()} and {self.relative_entries.tolist()}")
        #: Every number taken relative to the factor's own, and the factor's own numbers kept in ``z``.
        self._relative = np.union1d(self.position_entries, self.relative_entries)
        self._own = np.setdiff1d(np.arange(self.factor_dim), self.position_entries)

    @property
    def plain(self) -> bool:
        """Whether ``z`` is the paper's (no number taken relative to the factor itself)."""
        return self._relative.size == 0

    @classmethod
    def for_domain(cls, domain: FactoredDomain, extra_features: bool = False) -> FeatureMap:
        """The feature map of a domain (its action table and scales, and its
        ``position_entries`` and ``relative_entries`` when it declares them).

        With ``extra_features`` (beyond the paper) the domain's
        ``extra_features(x, actions)`` and ``n_extra_features`` are appended
        per factor; a domain without them is refused.
        """
        extra, n_extra = None, 0
        if extra_features:
            extra = getattr(domain, "extra_features", None)
            n_extra = getattr(domain, "n_extra_features", 0)
            if not callable(extra) or not isinstance(n_extra, (int, np.integer)) or n_extra < 1:
                raise ValueError(
                    f"extra_features=True needs a domain with extra_features(x, actions) and n_extra_features >= 1; "
                    f"{type(domain).__name__} has none"
                )
        return cls(
            domain.action_table, domain.factor_dim,
            getattr(domain, "state_scale", None), getattr(domain, "action_scale", None), extra, int(n_extra),
            getattr(domain, "position_entries", None), getattr(domain, "relative_entries", None),
        )

    def _width(self, length: int) -> int:
        """The entries of ``z`` from the factors of a tuple of ``length`` (the factor's own positions left out)."""
        return length * self.factor_dim - self.position_entries.size

    def z_dim(self, length: int) -> int:
        """``len(z)`` for a dependency tuple of ``length`` factors."""
        return 1 + self._width(length) + self.action_dim

    def n_quadratic(self, length: int) -> int:
        """The number of quadratic features (the paper's ``B``) for ``length`` factors."""
        z = self.z_dim(length)
        return z * (z + 1) // 2

    def n_features(self, length: int) -> int:
        """``B``: the number of features for a tuple of ``length`` factors
        (the quadratic ones, then ``length * n_extra``)."""
        return self.n_quadratic(length) + length * self.n_extra

    def extras(self, x: ArrayLike, actions: ArrayLike) -> np.ndarray:
        """The ``extra`` features of every factor: x (..., factor_dim), actions
        broadcastable to (...) -> array of shape (..., n_extra) (empty without ``extra``)."""
        x = np.asarray(x, dtype=float)
        if self.extra is None:
            return np.zeros(x.shape[:-1] + (0,))
        out = np.asarray(self.extra(x, actions), dtype=float)
        if out.shape != x.shape[:-1] + (self.n_extra,):
            raise ValueError(f"extra(x, actions) must have shape {x.shape[:-1] + (self.n_extra,)}, got {out.shape}")
        return out

    def transform(self, x_h: np.ndarray, actions: ArrayLike, order: Literal["F", "C"] = "F") -> np.ndarray:
        """Features of a batch of rows.

        Parameters
        ----------
        x_h : array of shape (n_rows, length, factor_dim)
            The factors of each row's dependency tuple, the factor itself first.
        actions : int array of shape (n_rows,)
        order : {"F", "C"}, default "F"
            Memory layout of the result: column-major is fastest for the
            Gram matrices of fitting, row-major for gathering rows.

        Returns
        -------
        ndarray of shape (n_rows, n_features(length))
        """
        z = self.z(x_h, actions, order="F")
        n_rows, length = z.shape[0], x_h.shape[1]
        # Column-major throughout: every product is a contiguous column, and
        # the Gram matrices Phi^T Phi that follow are fast on tall arrays.
        width = z.shape[1]
        phi = np.empty((n_rows, self.n_features(length)), order="F")
        column = 0
        for i in range(width):  # row-major upper triangle: z_i z_j for j >= i
            for j in range(i, width):
                np.multiply(z[:, i], z[:, j], out=phi[:, column])
                column += 1
        if self.n_extra:
            actions = np.asarray(actions)
            phi[:, column:] = self.extras(x_h, actions[:, None]).reshape(n_rows, length * self.n_extra)
        return phi if order == "F" else np.ascontiguousarray(phi)

    @property
    def scaled_actions(self) -> np.ndarray:
        """The action table divided by ``action_scale``: shape (n_actions, action_dim), read-only."""
        view = self._scaled_actions.view()
        view.flags.writeable = False
        return view

    def z(self, x_h: np.ndarray, actions: ArrayLike, order: Literal["C", "F"] = "C") -> np.ndarray:
        """``z = (1, x_h / state_scale, a / action_scale)`` of every row.

        x_h : (n_rows, length, factor_dim), actions : (n_rows,) ->
        ndarray of shape (n_rows, z_dim(length)).
        """
        n_rows, length = x_h.shape[0], x_h.shape[1]
        z = np.empty((n_rows, self.z_dim(length)), order=order)
        z[:, 0] = 1.0
        width = self._width(length)
        if self.plain:
            z[:, 1 : 1 + width] = (x_h / self.state_scale).reshape(n_rows, -1)
        else:
            own = x_h[:, 0]
            z[:, 1 : 1 + self._own.size] = own[:, self._own] / self.state_scale[self._own]
            members = x_h[:, 1:].copy()
            members[:, :, self._relative] -= own[:, None, self._relative]
            z[:, 1 + self._own.size : 1 + width] = (members / self.state_scale).reshape(n_rows, -1)
        z[:, 1 + width :] = self._scaled_actions[actions]
        return z

    # Bounded (32 entries, so at most 32 maps kept alive) and keyed on the instance, which never changes after
    # __init__; callers only index with the (shared) result.
    @functools.lru_cache(maxsize=32)  # noqa: B019
    def prefix_columns(self, length: int, prefix_length: int) -> np.ndarray:
        """Columns of ``phi`` for ``length`` factors that form ``phi`` of the
        first ``prefix_length`` factors (in the prefix's own column order)."""
        if not 1 <= prefix_length <= length:
            raise ValueError(f"prefix_length must be in [1, {length}], got {prefix_length}")
        keep = np.r_[0 : 1 + self._width(prefix_length), 1 + self._width(length) : self.z_dim(length)]
        i, j = np.triu_indices(self.z_dim(length))
        position = {(a, b): column for column, (a, b) in enumerate(zip(i, j, strict=True))}
        ki, kj = np.triu_indices(keep.size)
        quadratic = [position[(keep[a], keep[b])] for a, b in zip(ki, kj, strict=True)]
        extra = self.n_quadratic(length) + np.arange(prefix_length * self.n_extra)
        return np.concatenate([np.array(quadratic, dtype=np.int64), extra.astype(np.int64)])


def _entries(entries: ArrayLike | None, size: int, name: str) -> np.ndarray:
    """Sorted distinct indices of a factor's numbers, checked (empty for None)."""
    if entries is None:
        return np.zeros(0, dtype=np.int64)
    array = np.asarray(entries)
    if array.ndim != 1 or (array.size and not np.issubdtype(array.dtype, np.integer)):
        raise TypeError(f"{name} must be a sequence of ints, got {entries!r}")
    if array.size and (array.min() < 0 or array.max() >= size or np.unique(array).size != array.size):
        raise ValueError(f"{name} must be distinct indices in [0, {size}), got {array.tolist()}")
    return np.sort(array.astype(np.int64))


def _scale(scale: ArrayLike | None, size: int, name: str) -> np.ndarray:
    if scale is None:
        return np.ones(size)
    scale = as_float_array(scale, name)
    if scale.shape != (size,) or not np.all(np.isfinite(scale)) or np.any(scale <= 0):
        raise ValueError(f"{name} must be {size} positive finite numbers, got {scale}")
    return scale
