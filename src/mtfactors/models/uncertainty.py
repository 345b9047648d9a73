"""The uncertainty of a fitted model about each row of a transition: the exploration bonus of the lookahead
(Sec. 6.2, beyond the paper; ``docs/models.md``, "Uncertainty").

:class:`UncertaintyMixin` gives ST- and MT-factors their ``uncertainty``;
the form of a row's uncertainty under its model is its factor family's
(``row_uncertainty``: the Gaussian's rows per model or ridge predictive
variance, the categorical's rows per context or Dirichlet variance).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .._threads import blas_controller
from .._validation import check_actions, check_states
from ..domain import UNCERTAINTY_KINDS
from .rows import build_blocks


class UncertaintyMixin:
    """``uncertainty`` of a fitted factored model (needs its ``family_``, ``parameters_``, ``_domain``,
    ``_model_index``, ``_distinct_type_samples``, ``_draw_type_sample`` and ``_check_fitted``)."""

    family_: Any
    parameters_: dict[int, Any]
    _check_fitted: Callable[[], None]
    _domain: Callable[[], Any]
    _draw_type_sample: Callable[..., np.ndarray]
    _model_index: Callable[..., np.ndarray]
    _distinct_type_samples: Callable[[], tuple[np.ndarray, np.ndarray]]

    def uncertainty(self, states: ArrayLike, actions: ArrayLike, *, kind: str = "count",
                    type_sample: ArrayLike | None = None) -> np.ndarray:
        """How uncertain the model is about each row of the transitions
        ``(states, actions)``: the exploration bonus of the lookahead (Sec. 6.2,
        beyond the paper; ``docs/models.md``, "Uncertainty").

        Row ``(n, f)`` is scored at its own dependency tuple ``h = g_f(s_n)``
        (not the prefix it may fall back to), under the model of ``h``: ST's
        model of the factor's tuple, MT's model of the type tuple ``c_h``
        under the type sample. A row without a learned model (an empty
        tuple) scores 0.

        * ``kind="count"``: ``1 / sqrt(n + 1)``, ``n`` the training rows
          behind that model (MT: rows per type sample, i.e. the statistics'
          weight ``1/K`` per row of each of the ``K`` samples of the last
          M-step; the categorical family: the rows behind the model *in the
          row's context*). In (0, 1].
        * ``kind="variance"``: the Gaussian family: the ridge regression's
          predictive variance ``phi^T (Phi^T Phi + lambda' I)^{-1} phi``,
          ``phi = phi(x_h, a)``, ``Phi^T Phi`` the model's training Gram
          matrix (MT: averaged over the ``K`` samples, the matrix
          ``fit_ridge`` solves with, which is App. B's
          ``Phi^T Phi + K lambda I`` over all samples divided by ``K``) and
          ``lambda'`` the fit's regulariser (``ridge``; its tiny jitter when
          ``ridge = 0``), in units of the noise variance. The categorical
          family: the Dirichlet posterior variance of the row's
          probabilities, ``sum_e (1 - sum_v theta_v^2) / (n_k + alpha + 1)``.

        A tuple without a model of its own (never in the data, for MT a type
        tuple without rows, for ST also a factor never seen alone, which is
        predicted by the pooled model) counts as ``n = 0``,
        ``Phi^T Phi = 0``: the count form gives 1, the variance
        ``|phi|^2 / lambda'`` (categorical: its prior's). Its interaction has
        no data, whatever its prediction falls back to.

        Parameters
        ----------
        states : array of shape (..., n_factors, D)
        actions : int array of shape (...)
        kind : {"count", "variance"}, default "count"
        type_sample : int array broadcastable to (...), optional
            The stored type sample ``zeta_k`` of each batch element; when
            omitted, the mean over the stored samples (each distinct one
            weighted by how often it was drawn). Models with one sample: 0.

        Returns
        -------
        ndarray of shape (..., n_factors), >= 0

        Raises
        ------
        ValueError
            For a model that is not fitted, a bad ``kind``, or a Gaussian
            model read from a file (the file holds neither the Gram matrices
            nor MT's row counts: refit it; ST-factors keeps its counts, so
            ``kind="count"`` works; a categorical model's file holds its
            counts, so both forms work).
        """
        self._check_fitted()
        if not isinstance(kind, str) or kind not in UNCERTAINTY_KINDS:
            raise ValueError(f"kind must be one of {', '.join(map(repr, UNCERTAINTY_KINDS))}, got {kind!r}")
        needed = self.family_.uncertainty_needs.get(kind)
        if needed is not None and not hasattr(self, needed):
            raise ValueError(
                f"{type(self).__name__}.uncertainty(kind={kind!r}) needs {needed}, computed by fit from the "
                "sufficient statistics, which a model read from a file does not hold: refit it on its data"
            )
        domain = self._domain()
        states = check_states(states, domain.n_factors, domain.factor_dim)
        batch_shape = states.shape[:-2]
        actions = check_actions(actions, domain.n_actions, batch_shape)
        self.family_.check_states(states)
        given = None if type_sample is None else self._draw_type_sample(type_sample, batch_shape, None).reshape(-1)
        flat = states.reshape(-1, *states.shape[-2:])
        out = np.zeros(flat.shape[:2])
        if flat.shape[0]:
            with blas_controller().limit(limits=1, user_api="blas"):  # many small solves: see single_threaded_blas
                self._uncertainty(flat, actions.reshape(-1), kind, given, out)
        return out.reshape(batch_shape + (domain.n_factors,))

    def _uncertainty(self, flat, flat_actions, kind, given, out):
        """:meth:`uncertainty` of a flat batch (N, F, D) into ``out`` (N, F)."""
        domain = self._domain()
        dependency = domain.dependency(flat)
        distinct, counts = self._distinct_type_samples()
        share = counts / counts.sum()
        # factor-major rows: ST's models of factors alone in order
        for length, block in build_blocks(self.family_, flat, flat_actions, dependency).items():
            sample = block.sample
            if given is not None:
                value = self._row_uncertainty(kind, length, self._model_index(block.keys, given[sample], length),
                                              block)
            else:  # the mean over the stored type samples
                value = np.zeros(sample.size)
                for k, weight in zip(distinct.tolist(), share.tolist(), strict=True):
                    model = self._model_index(block.keys, np.full(sample.size, k, dtype=np.int64), length)
                    value += weight * self._row_uncertainty(kind, length, model, block)
            out[sample, block.factor] = value

    def _row_uncertainty(self, kind, length, model, block):
        """:meth:`uncertainty` of the rows of one tuple length whose models are ``model`` (-1: none)."""
        inputs = {"count": getattr(self, "row_counts_", {}).get(length), "gram": getattr(self, "gram_", {}).get(length),
                  "cache": self.__dict__.setdefault("_variance_cache", {}).setdefault(length, {})}
        return self.family_.row_uncertainty(kind, block, self.parameters_.get(length), model, inputs)

    def _set_uncertainty_statistics(self, counts, grams):
        """Record what :meth:`uncertainty` needs of the final fit (called by the
        subclasses' fits): ``row_counts_`` and, for the Gaussian family, ``gram_``.

        counts : {length: (M,) rows behind each model}; grams : {length: (M, B, B)
        the models' ``Phi^T Phi``} or None, both indexed as :meth:`_model_index` (the
        pooled fallback excluded), from the statistics the fit solved with
        (kept, not copied).
        """
        self.row_counts_ = {length: np.array(count, dtype=float) for length, count in counts.items()}
        if grams is not None:
            self.gram_ = dict(grams)
        self._variance_cache = {}
