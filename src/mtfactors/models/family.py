"""The factor-family seam: what the EM, the ST/MT bookkeeping, the planner and the files ask of a factor model.

A *factor family* is the form of ``P(x'_f | x_h, a)`` for one model (an ST
tuple or an MT type tuple): the paper's Gaussian (eq. 2,
:class:`~mtfactors.models.gaussian_family.GaussianFamily`) or its multinomial
model (a Dirichlet-smoothed table over discrete contexts,
:class:`~mtfactors.models.categorical.CategoricalFamily`). Everything else
(the analytic start, Hartigan's search, the Gibbs E-step, the fallback from a
tuple to its prefix and to the pooled model, model selection, sampling for the
lookahead, the files) works through the members below and never sees which
family it holds.

Statistics are additive over rows, factors and Gibbs samples, with a leading
axis of row sets (groups or models): ``stats[index]``, ``stats + other``,
``stats - other`` (counts clipped at 0), ``stats.combine(weights)``
(``weights (M, G) @ stats (G, ...)``), ``type(stats).concatenate(parts)``,
``stats.scatter(index, size)`` (a new leading axis of ``size`` row sets with
``stats[i]`` at ``index[i]``, zero elsewhere) and ``stats.count`` (rows per
set). Parameters are batched over a leading model axis: ``params[index]``,
``params.n_models``, ``type(params).concatenate(parts)``, ``params.problems()``.

:func:`entry_kinds` reads what a domain declares of its state numbers (its
``entry_kinds``; all real without it) and :func:`family_name` which family
follows from that (both kinds in one factor: the product of the two).
"""

from __future__ import annotations

import numbers
from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np

from .rows import RowBlock

#: The kind of a state number that a factor model learns as a real number (the Gaussian family).
REAL = "real"
#: The kind of a state number set by the domain's rules or by chance, never learned (``domain.complete``).
KNOWN = "known"
#: The first item of the kind ``("categorical", V)``: values ``0 .. V-1`` stored as floats.
CATEGORICAL = "categorical"


def entry_kinds(domain: Any) -> tuple[Any, ...]:
    """The kind of every number of a factor's state, checked: ``"real"``, ``("categorical", V)`` or ``"known"``.

    Parameters
    ----------
    domain : FactoredDomain
        Its optional ``entry_kinds``: one item per number of a factor
        (``factor_dim`` items). Without it every number is real (the lake, the beads).

    Returns
    -------
    tuple of length ``factor_dim``, with ``("categorical", V)`` as a tuple ``(str, int)``.

    Raises
    ------
    ValueError
        Naming the item that is not a kind, or a wrong length.
    """
    dim = int(domain.factor_dim)
    declared = getattr(domain, "entry_kinds", None)
    if declared is None:
        return (REAL,) * dim
    if isinstance(declared, (str, bytes)) or not hasattr(declared, "__len__") or len(declared) != dim:
        raise ValueError(f"domain.entry_kinds must have one kind per number of a factor ({dim}), got {declared!r}")
    out: list[Any] = []
    for index, kind in enumerate(declared):
        if kind in (REAL, KNOWN):
            out.append(kind)
            continue
        if (isinstance(kind, (tuple, list)) and len(kind) == 2 and kind[0] == CATEGORICAL
                and isinstance(kind[1], numbers.Integral) and not isinstance(kind[1], bool) and int(kind[1]) >= 2):
            out.append((CATEGORICAL, int(kind[1])))
            continue
        raise ValueError(f"domain.entry_kinds[{index}] must be 'real', 'known' or ('categorical', V) with V >= 2, "
                         f"got {kind!r}")
    return tuple(out)


def family_name(kinds: tuple[Any, ...]) -> str:
    """``"gaussian"`` for factors whose learned numbers are all real, ``"categorical"`` for all categorical,
    ``"product"`` for both (mixed factors: :mod:`~mtfactors.models.product`).

    Raises
    ------
    ValueError
        For factors that have no learned number.
    """
    real = any(kind == REAL for kind in kinds)
    categorical = any(isinstance(kind, tuple) for kind in kinds)
    if real and categorical:
        return "product"
    if categorical:
        return "categorical"
    if real:
        return "gaussian"
    raise ValueError(f"domain.entry_kinds declares no number to learn (all 'known'), got {kinds!r}")


class FactorFamily(Protocol):
    """What a factor family provides (one instance per fit, holding the fit's priors)."""

    #: ``"gaussian"`` or ``"categorical"``: recorded in model files.
    name: str
    #: Whether the pooled fallback is fitted on the rows of factors alone only (then data need such rows).
    needs_rows_alone: bool
    #: Whether :meth:`sample` leaves rows of length 0 as they are (else every row must have a model: a kernel over
    #: the whole grid, the Gaussian family's).
    samples_empty_rows: bool
    @property
    def uncertainty_needs(self) -> Mapping[str, str]:
        """The model attribute each form of the uncertainty needs beyond the parameters (set by a fit), if any."""
        ...

    @property
    def needs_length_statistics(self) -> bool:
        """Whether :meth:`fit_pooled` needs the statistics of all rows by tuple length."""
        ...

    def row_data(self, block: RowBlock) -> Any:
        """The inputs and targets of a block's rows (``data[index]`` selects rows)."""
        ...

    def block_statistics(self, block: RowBlock, group: np.ndarray, n_groups: int) -> Any:
        """Statistics of each group of a block's rows (without forming every row's inputs at once if costly)."""
        ...

    def set_statistics(self, block: RowBlock, group: np.ndarray, n_groups: int) -> Any:
        """Statistics of row sets that each get their own model (ST-factors' tuples): what :meth:`fit` takes and
        ``count``, ``combine`` and :meth:`uncertainty_statistics` read (the Gaussian family keeps a set of fewer
        rows than features as its rows)."""
        ...

    def statistics(self, data: Any, group: np.ndarray, n_groups: int, weight: np.ndarray | None = None) -> Any:
        """Statistics of each group of rows ``data`` (``group`` (R,) in [0, n_groups)), optionally weighted."""
        ...

    def prefers_rows(self, n_groups: int, n_rows: int, length: int) -> bool:
        """Whether the E-step should keep a block's rows rather than per-group statistics."""
        ...

    def prefix_data(self, data: Any, length: int, prefix_length: int) -> Any:
        """Rows of tuples of ``length`` as rows of their first ``prefix_length`` factors."""
        ...

    def prefix_statistics(self, stats: Any, length: int, prefix_length: int) -> Any:
        """Statistics of tuples of ``length`` as statistics of their first ``prefix_length`` factors."""
        ...

    def fit_pooled(self, alone: Any, by_length: Mapping[int, Any]) -> Any:
        """Fit the pooled fallback (one model of length 1) and set the priors of every later :meth:`fit`.

        ``alone``: statistics (one set) of the rows of factors alone, or None
        when there are none; ``by_length``: {length: statistics (one set) of
        all rows of that length}. Returns the pooled model's parameters.
        """
        ...

    @property
    def uses_prefix(self) -> bool:
        """Whether :meth:`fit` centres each model's prior on its prefix model (then the callers pass them)."""
        ...

    def fit(self, stats: Any, length: int, prefix: Any = None) -> Any:
        """MAP parameters of every row set in ``stats`` (each with rows), for tuples of ``length``; ``prefix``: the
        parameters of each set's prefix model (tuples of ``length - 1``), when :attr:`uses_prefix`."""
        ...

    def empty(self, n_models: int, length: int) -> Any:
        """Parameters of models without rows (placeholders, never used to score)."""
        ...

    def table(self, stats: Any, params: Any) -> np.ndarray:
        """Summed log-likelihood of every row set under every model: (G, M)."""
        ...

    def row_table(self, data: Any, params: Any) -> np.ndarray:
        """Log-likelihood of every row under every model: (R, M)."""
        ...

    def paired(self, stats: Any, params: Any) -> np.ndarray:
        """Summed log-likelihood of row set ``i`` under model ``i``: (M,)."""
        ...

    def row_log_density(self, data: Any, params: Any, model: np.ndarray) -> np.ndarray:
        """Log-likelihood of row ``i`` under its model ``model[i]``: (R,)."""
        ...

    def parameter_change(self, old: Any, new: Any) -> float:
        """Largest relative change between two fits of the same models (the EM's stopping rule)."""
        ...

    def with_fitted(self, empty: Any, fitted: np.ndarray, fit: Any) -> Any:
        """``empty`` parameters with the models at ``fitted`` (bool (M,)) replaced by ``fit``."""
        ...

    def concatenate(self, parts: list[Any]) -> Any:
        """The models of every part, in order."""
        ...

    def problems(self, params: Any) -> list[str]:
        """What makes parameters unusable (empty for usable ones)."""
        ...

    def sample(self, states: np.ndarray, actions: np.ndarray, dependency: np.ndarray, lengths: np.ndarray,
               model: np.ndarray, noise: np.ndarray, parameters: Mapping[int, Any]) -> np.ndarray:
        """Next states (N, F, D) of every row of length >= 1 from standard-normal ``noise`` (N, F, D), the
        learned numbers drawn and the others as in ``states`` (rows of length 0 only if ``samples_empty_rows``)."""
        ...

    def sample_alone(self, x: np.ndarray, actions: np.ndarray, params: Any, model: np.ndarray,
                     noise: np.ndarray) -> np.ndarray:
        """Next states (n, D) of factors alone ``x`` (n, 1, D) under ``model`` (n,) of length 1."""
        ...

    def mean_change(self, block: RowBlock, params: Any, model: np.ndarray) -> np.ndarray:
        """The mean of ``x'_f - x_f`` (R, D) of each row of ``block`` under ``model`` (R,)."""
        ...

    def uncertainty_statistics(self, stats: Any) -> dict[str, np.ndarray]:
        """What the uncertainty keeps of a final fit's statistics (beyond the row counts)."""
        ...

    def empty_uncertainty_statistics(self, length: int) -> dict[str, np.ndarray]:
        """:meth:`uncertainty_statistics` of a length without rows."""
        ...

    def row_uncertainty(self, kind: str, block: RowBlock, params: Any, model: np.ndarray,
                        inputs: dict[str, Any]) -> np.ndarray:
        """The uncertainty (``"count"`` or ``"variance"``) of each row under its model (-1: none)."""
        ...

    def check_data(self, transitions: Any, name: str = "transitions") -> None:
        """Refuse data the family cannot fit or score, naming the problem."""
        ...

    def check_states(self, states: np.ndarray, name: str = "states") -> None:
        """Refuse states (..., D) the family cannot take as inputs (the categorical: values out of range)."""
        ...

    def model_bytes(self, length: int) -> int:
        """Bytes of one model's parameters of tuple ``length`` (the memory checks)."""
        ...

    def to_arrays(self, parameters: Mapping[int, Any]) -> dict[str, np.ndarray]:
        """The arrays of a model file."""
        ...

    def from_arrays(self, arrays: Mapping[str, np.ndarray], lengths: list[int]) -> dict[int, Any]:
        """The parameters of a model file's arrays, checked (a ValueError names a bad array)."""
        ...
