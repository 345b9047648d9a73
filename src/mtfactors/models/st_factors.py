"""ST-factors: one factor model per factor and dependency tuple (eq. 1, Sec. 5.3), of either factor family."""

from __future__ import annotations

from typing import Any

import numpy as np

from .base import FactoredModel, require_rows_alone
from .files import stored_array
from .rows import encode_keys, reuse


class STFactors(FactoredModel):
    """Single-task factored model: no sharing between factors.

    One model ``beta_{f,h}`` is fitted for every factor ``f`` and every
    dependency tuple ``h`` seen in the data: for real numbers the Gaussian
    ``(W, Sigma)`` by the ridge MAP (App. B with ``K = 1``), for categorical
    numbers the Dirichlet-smoothed table of the tuple's rows. A tuple never
    seen in the data falls back to the tuple without its farthest factor
    (``(f, f', f'')`` -> ``(f, f')`` -> ``(f)``), i.e. the model predicts as
    if the unknown interaction were absent; a factor never seen alone falls
    back to the pooled model (the Gaussian: of all factors alone; the
    categorical: of all rows, marginalised to a factor alone).

    Parameters
    ----------
    domain : LakeCrossing or compatible, optional
        Gives the dependency function, the action table and the feature
        scales; the paper's lake by default.
    ridge : float, default 0.1
        ``lambda`` of the prior ``log P(W) = -lambda ||W||^2``.
    covariance_prior : float or None, default None
        ``nu``: pseudo-rows of a prior on every covariance,
        ``Sigma = (RSS + nu Sigma_0) / (L + nu)`` with ``Sigma_0`` the
        covariance of the pooled model of all factors alone; None means
        ``D + 2`` (7 for the lake). 0 is the paper's ``Sigma = RSS / L``,
        which collapses to the floor for a model with fewer rows than
        features and then dominates every likelihood (see docs/models.md).
    covariance_floor : float, default 1e-6
        Added to the diagonal of every covariance.
    extra_features : bool, default False
        Beyond the paper: append the domain's per-factor features
        (``domain.extra_features``; see :class:`~mtfactors.features.FeatureMap`)
        to the quadratic ones. False is the paper.
    shrink_to_pooled : bool, default False
        Beyond the paper: the ridge prior of every model is centred on the
        pooled model of its tuple length (all rows of that length),
        ``-lambda ||W - W_0||^2``, instead of on 0; a tuple with few rows then
        predicts like the average tuple of its length. False is the paper.
    alpha : float, default 2.0
        The categorical family: the Dirichlet concentration of every model's
        prior (the Gaussian family ignores it, the categorical one ignores
        ``ridge`` and the covariance settings).
    prior : {"pooled", "uniform", "prefix"}, default "pooled"
        The categorical family: the centre of every model's prior, the
        smoothed table of all rows of its tuple length (the population's
        behaviour, a strong ST), uniform (the paper-like per-object
        estimator), or the factor's own model of the tuple's prefix (a
        hierarchical back-off: ``(f, g)`` shrinks toward ``(f,)``, which
        shrinks toward the pooled table).

    Attributes
    ----------
    family_ : GaussianFamily or CategoricalFamily
    parameters_ : dict {length: GaussianParameters or CategoricalParameters}
        One model per tuple seen (``keys_[length]``); at length 1 the last
        model is the pooled fallback.
    keys_ : dict {length: ndarray of shape (n_tuples, length)}
        The tuples that have a model, sorted by their code.
    n_rows_ : dict {length: ndarray of shape (n_tuples,)}
        Number of training rows behind each model.
    row_counts_ : dict {length: ndarray of shape (n_tuples,)}
        ``n_rows_`` as floats: the ``n`` of :meth:`uncertainty` (``kind="count"``).
    gram_ : dict {length: ndarray or SetGrams of shape (n_tuples, B, B)}
        The Gaussian family: each model's ``Phi^T Phi`` (its sufficient statistics' Gram matrix,
        kept from the fit; for a length with tuples of fewer rows than features a
        :class:`~mtfactors.gaussian.SetGrams`, which forms a tuple's matrix when indexed), for
        :meth:`uncertainty` (``kind="variance"``, which factors ``Phi^T Phi + lambda I`` on first
        use). Set by ``fit``; a model read from a file has none.
    fit_seconds_ : float
    """

    _kind = "st"

    def _fit_models(self, transitions):
        """One model per (factor, tuple) seen (called by ``fit``)."""
        domain = self._domain()
        family = self.family_

        def grouped():
            """Per length: the distinct tuples and their statistics (independent of the hyperparameters)."""
            _, blocks = self._rows(transitions)
            if family.needs_rows_alone:
                require_rows_alone(blocks)
            if not blocks:
                raise ValueError("transitions: no row has a learned model (every dependency tuple is empty)")
            out = {}
            for length in sorted(blocks):
                block = blocks[length]
                codes, first, group = np.unique(encode_keys(block.keys, domain.n_factors), return_index=True,
                                                return_inverse=True)
                out[length] = block.keys[first], family.set_statistics(block, group.ravel(), codes.size)
            return out

        self.parameters_, self.keys_, self.n_rows_ = {}, {}, {}
        grams = {}
        groups = reuse(transitions, domain, self._tag("st-groups"), grouped)
        by_length = ({length: stats.combine(np.ones((1, keys.shape[0]))) for length, (keys, stats) in groups.items()}
                     if family.needs_length_statistics else {})
        alone = groups[1][1].combine(np.ones((1, groups[1][0].shape[0]))) if 1 in groups else None
        pooled = family.fit_pooled(alone, by_length)
        for length, (keys, stats) in groups.items():  # sorted: a tuple's prefix is fitted before it
            prefix = self._prefix_models(keys, length) if family.uses_prefix and length > 1 else None
            self.parameters_[length] = family.fit(stats, length, prefix)
            self.keys_[length] = keys
            self.n_rows_[length] = stats.count.astype(np.int64)
            kept = family.uncertainty_statistics(stats)
            if "gram" in kept:
                grams[length] = kept["gram"]
        if 1 in self.parameters_:
            self.parameters_[1] = family.concatenate([self.parameters_[1], pooled])
        else:  # no factor alone in the data (the categorical family): the pooled model alone at length 1
            self.parameters_[1], self.keys_[1] = pooled, np.zeros((0, 1), dtype=np.int64)
            self.n_rows_[1] = np.zeros(0, dtype=np.int64)
        self._set_uncertainty_statistics(self.n_rows_, grams if grams else None)  # the statistics' own arrays
        self._codes = {length: encode_keys(keys, domain.n_factors) for length, keys in self.keys_.items()}

    def _prefix_models(self, keys, length):
        """The parameters of each tuple's prefix (its first ``length - 1`` factors): its own model when that tuple
        was seen, else a model without rows (the prior's centre)."""
        n_factors = self._domain().n_factors
        empty = self.family_.empty(keys.shape[0], length - 1)
        known = self.keys_.get(length - 1)
        if known is None or known.shape[0] == 0:
            return empty
        codes = encode_keys(known, n_factors)
        code = encode_keys(keys[:, :length - 1], n_factors)
        position = np.minimum(np.searchsorted(codes, code), codes.size - 1)
        found = codes[position] == code
        if not found.any():
            return empty
        return self.family_.with_fitted(empty, found, self.parameters_[length - 1][position[found]])

    def _model_index(self, keys, type_sample, length):
        codes = self._codes.get(length)
        if codes is None or codes.size == 0:
            return np.full(keys.shape[0], -1, dtype=np.int64)
        code = encode_keys(keys, self._domain().n_factors)
        position = np.minimum(np.searchsorted(codes, code), codes.size - 1)
        return np.where(codes[position] == code, position, -1)

    # ------------------------------------------------------------------ I/O
    def _hyperparameters(self):
        return self._common_hyperparameters()

    def _state_arrays(self):
        arrays = super()._state_arrays()
        for length, keys in self.keys_.items():
            arrays[f"keys_{length}"] = keys
            arrays[f"n_rows_{length}"] = self.n_rows_[length]
        return arrays

    def restore(self, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        super().restore(arrays, meta)
        n = self._domain().n_factors
        self.keys_, self.n_rows_ = {}, {}
        for length, params in self.parameters_.items():
            n_keys = params.n_models - (1 if length == 1 else 0)  # at length 1 the last model is the pooled one
            if n_keys < 0:
                raise ValueError("weights_1 must hold the pooled fallback model after the models of the tuples")
            keys = stored_array(arrays, f"keys_{length}", "int")
            if keys.shape != (n_keys, length):
                raise ValueError(f"keys_{length} do not match the parameters: expected shape ({n_keys}, {length}) "
                                 f"(one tuple per model of weights_{length}), got {keys.shape}")
            if keys.size and (keys.min() < 0 or keys.max() >= n):
                raise ValueError(f"keys_{length} must be factors in [0, {n - 1}], got {keys.min()}..{keys.max()}")
            n_rows = stored_array(arrays, f"n_rows_{length}", "int", (n_keys,))
            if n_rows.size and n_rows.min() < 0:
                raise ValueError(f"n_rows_{length} must be >= 0, got {n_rows.min()}")
            self.keys_[length], self.n_rows_[length] = keys, n_rows
        self._codes = {length: encode_keys(keys, n) for length, keys in self.keys_.items()}
        for length, codes in self._codes.items():
            if np.any(np.diff(codes) <= 0):
                raise ValueError(f"keys_{length} are not sorted and unique")
        # The row counts come back (the uncertainty's count form); the Gram matrices are not in the file.
        self.row_counts_ = {length: n_rows.astype(float) for length, n_rows in self.n_rows_.items()}

    def _summary(self):
        return {"n_models": {str(k): int(v.shape[0]) for k, v in self.keys_.items()}}
