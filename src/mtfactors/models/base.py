"""What every factored Gaussian transition model shares (ST- and MT-factors).

A *row* is one factor ``f`` of one transition ``n``: its dependency tuple
``h = g_f(s_n)`` (``f`` first, padded with -1), the features
``phi(x_h, a_n)`` and the change ``dx = x'_f - x_f``. Rows are handled in
blocks of equal tuple length ``L`` (features of different lengths differ in
size). A model assigns each row a Gaussian (eq. 2) through
:meth:`FactoredGaussianModel._model_index`; a row whose tuple has no fitted
model falls back to the tuple without its last (farthest) factor, down to the
factor alone, and finally to the *pooled* model fitted on every row in which a
factor is alone.

The interface shared with the simulator (a ``TransitionModel``):
``sample_next(states, actions, rng, *, type_sample=None)``,
``sample_agent_alone(agent_states, actions, rng)``, ``n_type_samples``.
"""

from __future__ import annotations

import contextlib
import functools
import json
import math
import numbers
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any, TypeVar, cast

import numpy as np
from numpy.typing import ArrayLike
from scipy.special import logsumexp

from .._io import atomic_savez
from .._params import Parameters, clone
from .._threads import blas_controller, single_threaded_blas
from .._validation import (
    RandomState,
    StrPath,
    check_actions,
    check_float,
    check_int,
    check_memory,
    check_random_state,
    check_states,
)
from ..data import Transitions
from ..domain import UNCERTAINTY_KINDS, FactoredDomain
from ..envs import resolve_domain
from ..features import FeatureMap
from ..gaussian import (
    DEFAULT_COVARIANCE_FLOOR,
    GaussianParameters,
    Statistics,
    fit_ridge,
    grouped_matmul,
    grouped_statistics,
    log_density_assigned,
    predictive_variance,
    sample_assigned,
    sample_factors,
    variance_factors,
)

MODEL_FORMAT = "mtfactors.model"
MODEL_VERSION = 1


#: Largest bound on a sum of squared features or changes that :meth:`FactoredGaussianModel.fit` accepts: the
#: statistics, their products in the ridge fit and the log-densities then stay far from float64's 1.8e308.
OVERFLOW_BOUND = 1e250

_T = TypeVar("_T")
_Model = TypeVar("_Model", bound="FactoredGaussianModel")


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
    dx : array (R, D) or None (prediction)
    phi : array (R, B)
        The features, formed on first use (column-major).
    """

    #: Rows whose features are formed at once by :meth:`statistics`.
    chunk_rows = 16384

    def __init__(self, length: int, sample: np.ndarray, factor: np.ndarray, keys: np.ndarray, x_h: np.ndarray,
                 actions: np.ndarray, dx: np.ndarray | None, features: FeatureMap) -> None:
        self.length, self.sample, self.factor, self.keys = length, sample, factor, keys
        self.x_h, self.actions, self.dx, self.features = x_h, actions, dx, features

    @property
    def n_rows(self) -> int:
        return self.sample.size

    @functools.cached_property
    def phi(self) -> np.ndarray:
        return self.features.transform(self.x_h, self.actions)

    def statistics(self, group: np.ndarray, n_groups: int) -> Statistics:
        """Statistics of the rows of each group, forming the features chunk
        by chunk (never all rows' features at once: the rows of factors
        alone are most of the data)."""
        dx = cast(np.ndarray, self.dx)  # the rows of training data (with next states): dx is set
        if "phi" in self.__dict__:
            return grouped_statistics(self.phi, dx, group, n_groups)
        order = None if np.all(group[1:] >= group[:-1]) else np.argsort(group, kind="stable")
        out = Statistics.zeros((n_groups,), self.features.n_features(self.length), dx.shape[1])
        for start in range(0, self.n_rows, self.chunk_rows):
            rows = slice(start, start + self.chunk_rows) if order is None else order[start:start + self.chunk_rows]
            phi = self.features.transform(self.x_h[rows], self.actions[rows])
            grouped_statistics(phi, dx[rows], group[rows], n_groups, out=out)
        return out


def build_blocks(features: FeatureMap, states: np.ndarray, actions: np.ndarray, dependency: np.ndarray,
                 next_states: np.ndarray | None = None, lengths: np.ndarray | None = None) -> dict[int, RowBlock]:
    """Split the rows of a batch into blocks by tuple length.

    Parameters
    ----------
    features : FeatureMap
    states : array (N, F, D)
    actions : int array (N,)
    dependency : int array (N, F, L_max), padded with -1
    next_states : array (N, F, D), optional
    lengths : int array (N, F), optional
        Use only the first ``lengths[n, f]`` entries of each tuple (the
        fallback of :meth:`FactoredGaussianModel._resolve`); by default the
        whole tuple.

    Returns
    -------
    dict {length: RowBlock} for the lengths present; rows are factor-major
    (the rows of one factor together).
    """
    if lengths is None:
        lengths = (dependency >= 0).sum(-1)
    blocks = {}
    for length in np.unique(lengths):
        length = int(length)
        factor, sample = np.nonzero((lengths == length).T)
        keys = dependency[sample, factor, :length]
        x_h = states[sample[:, None], keys]
        dx = None if next_states is None else next_states[sample, factor] - states[sample, factor]
        blocks[length] = RowBlock(length, sample, factor, keys, x_h, actions[sample], dx, features)
    return blocks


_shared = threading.local()


@contextlib.contextmanager
def shared_preprocessing() -> Iterator[None]:
    """Within the block, fits and scores on the same ``Transitions`` reuse the
    work that depends only on the data and the domain: the dependency tuples
    ``g_f(s)``, the row blocks and their features (the many fits of one
    :func:`~mtfactors.models.select_model`). The data must not change inside
    the block. Nested blocks share the outer one's store.
    """
    outer = getattr(_shared, "store", None)
    _shared.store = {} if outer is None else outer
    try:
        yield
    finally:
        _shared.store = outer


def reuse(transitions: Transitions, domain: object, tag: str, compute: Callable[[], _T]) -> _T:
    """``compute()``, or its result from an earlier call with the same data,
    domain and tag inside :func:`shared_preprocessing`."""
    store = getattr(_shared, "store", None)
    if store is None:
        return compute()
    config = getattr(domain, "to_config", None)
    domain_key = json.dumps(config(), sort_keys=True) if callable(config) else id(domain)
    key = (id(transitions), domain_key, tag)
    if key not in store:
        store[key] = (transitions, compute())  # holding transitions keeps its id unique
    return store[key][1]


class FactoredGaussianModel(Parameters):
    """Base of STFactors and MTFactors: prediction, scoring, sampling, I/O.

    Subclasses fit ``parameters_`` (dict length -> GaussianParameters whose
    last model at length 1 is the pooled fallback) and implement
    :meth:`_model_index`.
    """

    _kind: str | None = None  # "st" or "mt", set by subclasses
    # Set by select_model on the model it returns (declared for the type checker only).
    selection_: list[dict[str, Any]]
    selected_: dict[str, Any]

    def __init__(self, domain: FactoredDomain | None = None, *, ridge: float = 0.1,
                 covariance_prior: float | None = None, covariance_floor: float = DEFAULT_COVARIANCE_FLOOR,
                 extra_features: bool = False, shrink_to_pooled: bool = False) -> None:
        self.domain = domain
        self.ridge = ridge
        self.covariance_prior = covariance_prior
        self.covariance_floor = covariance_floor
        self.extra_features = extra_features
        self.shrink_to_pooled = shrink_to_pooled

    # --------------------------------------------------------------- helpers
    def _domain(self):
        """The domain: ``domain``, or the paper's lake when it is None (kept
        privately: fitting never changes a constructor parameter)."""
        if self.domain is not None:
            return resolve_domain(self.domain, FactoredDomain)
        if getattr(self, "_default_lake", None) is None:
            self._default_lake = resolve_domain(None)
        return self._default_lake

    def check_params(self, transitions: Transitions | None = None) -> dict[str, Any]:
        """Check every hyperparameter as :meth:`fit` does before it starts, without fitting.

        Parameters
        ----------
        transitions : Transitions, optional
            Also check these as :meth:`fit` would take them: their shapes and
            actions against the domain, the scale of their features and the
            memory of the fit.

        Returns
        -------
        dict
            The constructor arguments (:meth:`get_params`).

        Raises
        ------
        ValueError, TypeError
            Naming the parameter (or the data's problem).
        """
        if transitions is None:
            self._check_hyperparameters()
        else:
            clone(self)._check_fit_input(transitions)
        return self.get_params()

    def _check_hyperparameters(self):
        check_float(self.ridge, "ridge", minimum=0.0)
        check_float(self.covariance_floor, "covariance_floor", minimum=0.0, strict_minimum=True)
        if self.covariance_prior is not None:
            check_float(self.covariance_prior, "covariance_prior", minimum=0.0)
        for name in ("extra_features", "shrink_to_pooled"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise TypeError(f"{name} must be True or False, got {getattr(self, name)!r}")

    @property
    def _prior_count(self):
        """``nu`` of the covariance prior: ``covariance_prior``, or ``D + 2`` when None."""
        if self.covariance_prior is None:
            return float(self._domain().factor_dim + 2)
        return float(self.covariance_prior)

    def _fit_pooled(self, stats):
        """Fit the pooled model (every row of a factor alone, summed in
        ``stats`` of one model) with the paper's estimator; its covariance is
        the ``Sigma_0`` of the covariance prior of every other model."""
        pooled = fit_ridge(stats, self.ridge, self.covariance_floor)
        self._prior_covariance = pooled.covariance[0]
        return pooled

    def _set_prior_weights(self, pooled_by_length):
        """With ``shrink_to_pooled``: the centre ``W_0`` of every model's ridge
        prior is the ridge fit (toward 0) of all rows of its tuple length,
        ``pooled_by_length`` {length: Statistics of one model}; else 0 (the paper)."""
        self._prior_weights = {}
        if self.shrink_to_pooled:
            for stats in pooled_by_length.values():
                if stats.count[0] > 0:
                    self._prior_weights[stats.xtx.shape[-1]] = fit_ridge(stats, self.ridge).weights[0]

    def _fit(self, stats):
        """Ridge MAP (App. B) of every model in ``stats``, with the covariance
        prior (and, with ``shrink_to_pooled``, the ridge centred on the pooled
        model of the statistics' tuple length)."""
        prior = getattr(self, "_prior_weights", {}).get(stats.xtx.shape[-1])
        return fit_ridge(stats, self.ridge, self.covariance_floor, self._prior_count, self._prior_covariance, prior)

    def _check_transitions(self, transitions, name="transitions"):
        if not isinstance(transitions, Transitions):
            raise TypeError(f"{name} must be a mtfactors.Transitions, got {type(transitions).__name__}")
        domain = self._domain()
        if (transitions.n_factors, transitions.factor_dim) != (domain.n_factors, domain.factor_dim):
            raise ValueError(
                f"{name} have {transitions.n_factors} factors of dimension {transitions.factor_dim}, "
                f"the domain expects {domain.n_factors} of dimension {domain.factor_dim}"
            )
        if transitions.actions.max() >= domain.n_actions:
            raise ValueError(f"{name}.actions must be in [0, {domain.n_actions - 1}], got {transitions.actions.max()}")
        return transitions

    def _check_fitted(self):
        if not hasattr(self, "parameters_"):
            raise ValueError(f"this {type(self).__name__} is not fitted yet: call fit(transitions) first")

    def _prepare(self):
        domain = self._domain()
        self.features_ = FeatureMap.for_domain(domain, extra_features=bool(self.extra_features))
        self.max_length_ = int(getattr(domain, "max_dependencies", 3))

    def fit(self: _Model, transitions: Transitions) -> _Model:
        """Validate, fit the models (:meth:`_fit_models` of the subclass) on
        single-threaded BLAS, record ``fit_seconds_``. Returns self.

        Raises
        ------
        ValueError, TypeError
            For bad hyperparameters or data, before any work: data of
            another domain, states whose features would overflow float64,
            work beyond the machine's memory, data in which no factor is ever
            alone; and when the fit gives non-finite or overflowing
            parameters (no such model is returned: the model is then not
            fitted).
        """
        start = time.perf_counter()
        transitions = self._check_fit_input(transitions)
        try:
            with single_threaded_blas():
                self._fit_models(transitions)
            for length, params in self.parameters_.items():
                bad = params.problems()
                if bad:
                    raise ValueError(
                        f"transitions: the fit gave unusable parameters ({'; '.join(bad)}, models of tuple length "
                        f"{length}): the data are too extreme for float64; rescale the domain's state_scale or the "
                        "data"
                    )
        except np.linalg.LinAlgError as error:
            self.__dict__.pop("parameters_", None)
            raise ValueError(f"transitions: the fit failed numerically ({error}): the data are too extreme or "
                             "degenerate for float64; rescale the domain's state_scale or the data") from error
        except BaseException:
            self.__dict__.pop("parameters_", None)  # a fit that failed leaves no model: "not fitted yet"
            raise
        self.fit_seconds_ = time.perf_counter() - start
        return self

    def _check_fit_input(self, transitions, name="transitions"):
        """Everything :meth:`fit` checks before it starts (also used by ``select_model``
        for every grid point before the first fit); returns the transitions."""
        self._check_hyperparameters()
        transitions = self._check_transitions(transitions, name)
        self._prepare()
        self._check_scale(transitions, name)
        self._check_resources(transitions, name)
        return transitions

    def _check_scale(self, transitions, name="transitions"):
        """Refuse data whose features or state changes would overflow float64.

        Bounds, without forming them, the statistics of the fit: a feature is
        at most ``z_max^2`` with ``z_max`` the largest entry of
        ``z = (1, x / state_scale, a / action_scale)``, a change ``dx`` at most
        ``|x| + |x'|``, and a sum runs over ``n_samples * n_factors`` rows.
        """
        n_rows = transitions.n_samples * transitions.n_factors
        with np.errstate(over="ignore", invalid="ignore"):
            largest_state = np.abs(transitions.states).max(axis=(0, 1))
            z_max = float(max(1.0, (largest_state / self.features_.state_scale).max(),
                              np.abs(self.features_.scaled_actions).max()))
            dx_max = float((largest_state + np.abs(transitions.next_states).max(axis=(0, 1))).max())
        log_bound = math.log(OVERFLOW_BOUND)
        if not np.isfinite(z_max) or math.log(n_rows) + 4 * math.log(z_max) > log_bound:
            raise ValueError(
                f"{name}: states too large: their features overflow float64 (the largest |state / state_scale| "
                f"is {z_max:.3g}, over {n_rows} rows); rescale the domain's state_scale or the data"
            )
        if not np.isfinite(dx_max) or (dx_max > 0 and math.log(n_rows) + 2 * math.log(dx_max) > log_bound):
            raise ValueError(
                f"{name}: state changes too large: their squares overflow float64 (|next_state - state| up to "
                f"{dx_max:.3g}, over {n_rows} rows); rescale the data"
            )

    def _check_resources(self, transitions, name="transitions"):
        """Refuse a fit whose memory is surely beyond the machine: the rows'
        factors and changes (float64) and the dependency tuples (int64)."""
        n_rows = transitions.n_samples * transitions.n_factors
        d = transitions.factor_dim
        check_memory(8 * n_rows * (2 * d + self.max_length_),
                     f"{type(self).__name__}.fit: {name} of {transitions.n_samples} samples of {transitions.n_factors} "
                     f"factors", "fit on fewer samples")

    def _fit_models(self, transitions):
        raise NotImplementedError

    def _rows(self, transitions):
        """``(dependency, blocks)``: the tuples ``g_f(s)`` and :func:`build_blocks` of the data."""
        domain = self._domain()

        def compute():
            dependency = domain.dependency(transitions.states)
            return dependency, build_blocks(self.features_, transitions.states, transitions.actions, dependency,
                                            transitions.next_states)

        return reuse(transitions, domain, self._tag("rows"), compute)

    def _tag(self, name):
        """The :func:`reuse` tag of preprocessing that depends on the features."""
        return f"{name}-extra" if self.extra_features else name

    @property
    def n_type_samples(self) -> int:
        return 1

    def _distinct_type_samples(self):
        """Indices of the distinct type samples and how often each was drawn."""
        return np.zeros(1, dtype=np.int64), np.ones(1)

    # ------------------------------------------------------ model assignment
    def _model_index(self, keys, type_sample, length):
        """Model of each row of a block, -1 where no model is fitted.

        keys : (R, length) tuples; type_sample : (R,) type-sample index.
        """
        raise NotImplementedError

    def _resolve(self, dependency, type_sample):
        """Effective tuple length and model of every row, with the fallback.

        dependency : (N, F, L_max); type_sample : (N,) -> lengths (N, F), model (N, F).
        """
        lengths = (dependency >= 0).sum(-1)
        model = np.full(lengths.shape, -1, dtype=np.int64)
        pending = np.ones(lengths.shape, dtype=bool)
        for length in range(int(lengths.max()), 0, -1):
            sample, factor = np.nonzero(pending & (lengths == length))
            if sample.size == 0:
                continue
            index = self._model_index(dependency[sample, factor, :length], type_sample[sample], length)
            found = index >= 0
            model[sample[found], factor[found]] = index[found]
            pending[sample[found], factor[found]] = False
            if length > 1:
                lengths[sample[~found], factor[~found]] = length - 1
        # What is left has no model even alone: the pooled model (last at length 1).
        model[pending] = self.parameters_[1].n_models - 1
        return lengths, model

    def _draw_type_sample(self, type_sample, batch_shape, rng):
        if type_sample is None:
            return rng.integers(self.n_type_samples, size=batch_shape)
        type_sample = np.asarray(type_sample)
        if not np.issubdtype(type_sample.dtype, np.integer):
            raise TypeError(f"type_sample must be integers, got dtype {type_sample.dtype}")
        try:
            type_sample = np.broadcast_to(type_sample, batch_shape)
        except ValueError as error:
            raise ValueError(f"type_sample must broadcast to {batch_shape}, got shape {type_sample.shape}") from error
        if type_sample.size and (type_sample.min() < 0 or type_sample.max() >= self.n_type_samples):
            raise ValueError(f"type_sample must be in [0, {self.n_type_samples - 1}]")
        return type_sample

    # ------------------------------------------------------------ prediction
    def sample_next(self, states: ArrayLike, actions: ArrayLike, rng: RandomState, *,
                    type_sample: ArrayLike | None = None) -> np.ndarray:
        """Draw next states from the fitted model (end of Sec. 4.3).

        Parameters
        ----------
        states : array of shape (..., n_factors, D)
        actions : int array of shape (...)
        rng : numpy.random.Generator or int
        type_sample : int array broadcastable to (...), optional
            Which stored type sample ``zeta_k`` each batch element uses (keep
            it fixed along a rollout); drawn uniformly when omitted. Ignored
            by models with one sample.

        Returns
        -------
        ndarray of shape (..., n_factors, D)
        """
        self._check_fitted()
        domain = self._domain()
        states = check_states(states, domain.n_factors, domain.factor_dim)
        batch_shape = states.shape[:-2]
        actions = check_actions(actions, domain.n_actions, batch_shape)
        rng = check_random_state(rng, "rng")
        type_sample = self._draw_type_sample(type_sample, batch_shape, rng)
        noise = rng.standard_normal(states.shape)
        return self._transition(states, actions, noise, type_sample)

    def transition_with_noise(self, states: ArrayLike, actions: ArrayLike, noise: ArrayLike, *,
                              type_sample: ArrayLike | None = None) -> np.ndarray:
        """:meth:`sample_next` driven by pre-drawn standard-normal ``noise``.

        Parameters
        ----------
        states : array of shape (..., n_factors, D)
        actions : int array of shape (...)
        noise : array of shape (..., n_factors, D)
            Standard normal; factor ``f`` of element ``n`` moves by its
            model's mean plus ``cholesky @ noise[n, f]``.
        type_sample : int array broadcastable to (...), optional
            Type sample of each batch element; the first (0) when omitted.

        The lookahead policy draws each episode's noise from that episode's
        own Generator and calls this, so a batch of episodes decides exactly
        as the episodes one by one.
        """
        self._check_fitted()
        domain = self._domain()
        states = check_states(states, domain.n_factors, domain.factor_dim)
        batch_shape = states.shape[:-2]
        actions = check_actions(actions, domain.n_actions, batch_shape)
        noise = check_states(noise, domain.n_factors, domain.factor_dim, "noise")
        if noise.shape != states.shape:
            raise ValueError(f"noise must have the shape of states {states.shape}, got {noise.shape}")
        type_sample = self._draw_type_sample(0 if type_sample is None else type_sample, batch_shape, None)
        return self._transition(states, actions, noise, type_sample)

    def predict_mean(self, states: ArrayLike, actions: ArrayLike) -> np.ndarray:
        """The mean next state of every factor: for a model with ``K`` type samples, the mean over them of the
        Gaussian means (the mean of a one-step draw of :meth:`sample_next`), with its fallback for unseen tuples.

        Parameters
        ----------
        states : array of shape (n, n_factors, D)
        actions : int array of shape (n,)

        Returns
        -------
        ndarray of shape (n, n_factors, D)
        """
        self._check_fitted()
        domain = self._domain()
        states = check_states(states, domain.n_factors, domain.factor_dim)
        if states.ndim != 3:
            raise ValueError(f"states must have shape (n, {domain.n_factors}, {domain.factor_dim}), got "
                             f"{states.shape}")
        actions = check_actions(actions, domain.n_actions, states.shape[:1])
        dependency = domain.dependency(states)
        n = states.shape[0]
        change = np.zeros_like(states)
        for k in range(self.n_type_samples):
            lengths, index = self._resolve(dependency, np.full(n, k))
            for length, block in build_blocks(self.features_, states, actions, dependency, lengths=lengths).items():
                rows = (block.sample, block.factor)
                change[rows] += grouped_matmul(block.phi, index[rows], self.parameters_[length].weights)
        return states + change / self.n_type_samples

    def _transition(self, states, actions, noise, type_sample):
        domain = self._domain()
        flat = states.reshape((-1,) + states.shape[-2:])
        dependency = domain.dependency(flat)
        lengths, model = self._resolve(dependency, np.asarray(type_sample).reshape(-1))
        flat_actions = actions.reshape(-1)
        extras = self.features_.extras(flat, flat_actions[:, None]) if self.features_.n_extra else None
        out = sample_factors(flat, flat_actions, dependency, lengths, model, noise.reshape(flat.shape),
                             self.features_.state_scale, self.features_.scaled_actions, self.parameters_, extras)
        return out.reshape(states.shape)

    def sample_agent_alone(self, agent_states: ArrayLike, actions: ArrayLike, rng: RandomState) -> np.ndarray:
        """Draw the agent's next state from its no-interaction model ``g_0 = (0)``.

        agent_states : (..., D), actions : int (...) -> (..., D).
        """
        self._check_fitted()
        domain = self._domain()
        agent = check_states(np.asarray(agent_states, dtype=float)[..., None, :], 1, domain.factor_dim, "agent_states")
        batch_shape = agent.shape[:-2]
        actions = check_actions(actions, domain.n_actions, batch_shape).reshape(-1)
        rng = check_random_state(rng, "rng")
        flat = agent.reshape(-1, 1, domain.factor_dim)
        keys = np.zeros((flat.shape[0], 1), dtype=np.int64)
        model = self._model_index(keys, np.zeros(flat.shape[0], dtype=np.int64), 1)
        model = np.where(model >= 0, model, self.parameters_[1].n_models - 1)
        phi = self.features_.transform(flat, actions)
        noise = rng.standard_normal((flat.shape[0], domain.factor_dim))
        out = flat[:, 0] + sample_assigned(phi, self.parameters_[1], model, noise)
        return out.reshape(batch_shape + (domain.factor_dim,))

    # ----------------------------------------- uncertainty (beyond the paper)
    def uncertainty(self, states: ArrayLike, actions: ArrayLike, *, kind: str = "count",
                    type_sample: ArrayLike | None = None) -> np.ndarray:
        """How uncertain the model is about each row of the transitions
        ``(states, actions)``: the exploration bonus of the lookahead (Sec. 6.2,
        beyond the paper; ``docs/models.md``, "Uncertainty").

        Row ``(n, f)`` is scored at its own dependency tuple ``h = g_f(s_n)``
        (not the prefix it may fall back to), under the model of ``h``: ST's
        model of the factor's tuple, MT's model of the type tuple ``c_h``
        under the type sample.

        * ``kind="count"``: ``1 / sqrt(n + 1)``, ``n`` the training rows
          behind that model (MT: rows per type sample, i.e. the statistics'
          weight ``1/K`` per row of each of the ``K`` samples of the last
          M-step). In (0, 1].
        * ``kind="variance"``: the ridge regression's predictive variance
          ``phi^T (Phi^T Phi + lambda' I)^{-1} phi``, ``phi = phi(x_h, a)``,
          ``Phi^T Phi`` the model's training Gram matrix (MT: averaged over
          the ``K`` samples, the matrix ``fit_ridge`` solves with, which is
          App. B's ``Phi^T Phi + K lambda I`` over all samples divided by
          ``K``) and ``lambda'`` the fit's regulariser (``ridge``; its tiny
          jitter when ``ridge = 0``). In units of the noise variance.

        A tuple without a model of its own (never in the data, for MT a type
        tuple without rows, for ST also a factor never seen alone, which is
        predicted by the pooled model) counts as ``n = 0``,
        ``Phi^T Phi = 0``: the count form gives 1, the variance
        ``|phi|^2 / lambda'``. Its interaction has no data, whatever its
        prediction falls back to.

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
            For a model that is not fitted, a bad ``kind``, or a model read
            from a file (the file holds neither the Gram matrices nor MT's row
            counts: refit it; ST-factors keeps its counts, so
            ``kind="count"`` works).
        """
        self._check_fitted()
        if not isinstance(kind, str) or kind not in UNCERTAINTY_KINDS:
            raise ValueError(f"kind must be one of {', '.join(map(repr, UNCERTAINTY_KINDS))}, got {kind!r}")
        needed = "row_counts_" if kind == "count" else "gram_"
        if not hasattr(self, needed):
            raise ValueError(
                f"{type(self).__name__}.uncertainty(kind={kind!r}) needs {needed}, computed by fit from the "
                "sufficient statistics, which a model read from a file does not hold: refit it on its data"
            )
        domain = self._domain()
        states = check_states(states, domain.n_factors, domain.factor_dim)
        batch_shape = states.shape[:-2]
        actions = check_actions(actions, domain.n_actions, batch_shape)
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
        lengths = (dependency >= 0).sum(-1)
        distinct, counts = self._distinct_type_samples()
        share = counts / counts.sum()
        for length in np.unique(lengths).tolist():
            factor, sample = np.nonzero((lengths == length).T)  # factor-major: ST's models of factors alone in order
            keys = dependency[sample, factor, :length]
            phi = None
            if kind == "variance":
                phi = self.features_.transform(flat[sample[:, None], keys], flat_actions[sample])
            if given is not None:
                value = self._row_uncertainty(kind, length, self._model_index(keys, given[sample], length), phi)
            else:  # the mean over the stored type samples
                value = np.zeros(sample.size)
                for k, weight in zip(distinct.tolist(), share.tolist(), strict=True):
                    model = self._model_index(keys, np.full(sample.size, k, dtype=np.int64), length)
                    value += weight * self._row_uncertainty(kind, length, model, phi)
            out[sample, factor] = value

    def _row_uncertainty(self, kind, length, model, phi):
        """:meth:`uncertainty` of rows of one tuple length whose models are ``model`` (-1: none)."""
        if kind == "count":
            counts = self.row_counts_.get(length)
            n = np.zeros(model.shape) if counts is None or counts.size == 0 else np.where(
                model >= 0, counts[np.maximum(model, 0)], 0.0)
            return 1.0 / np.sqrt(n + 1.0)
        gram = self.gram_.get(length)
        if gram is None or gram.shape[0] == 0:
            return predictive_variance(phi, np.full_like(model, -1), np.zeros((0, 0, 0)), self._uncertainty_ridge)
        return predictive_variance(phi, model, self._variance_factors(length, model), self._uncertainty_ridge)

    def _variance_factors(self, length, model):
        """:func:`~mtfactors.gaussian.variance_factors` of the models of ``length``,
        each computed from ``gram_`` when a row first needs it (most fits
        never need them, and a lookahead meets few of ST's thousands of
        tuples), then kept. Returns the (M, B, B) array, valid at ``model``."""
        gram = self.gram_[length]
        cache = self.__dict__.setdefault("_variance_cache", {})
        if length not in cache:
            cache[length] = (np.empty(gram.shape), np.zeros(gram.shape[0], dtype=bool))  # pages used when written
        factors, ready = cache[length]
        needed = np.unique(model[model >= 0])
        missing = needed[~ready[needed]]
        if missing.size:  # under uncertainty's single-threaded BLAS; each model's factor alone, in any batch
            factors[missing] = variance_factors(gram[missing], self._uncertainty_ridge)
            ready[missing] = True
        return factors

    def _set_uncertainty_statistics(self, counts, grams):
        """Record what :meth:`uncertainty` needs of the final fit (called by the
        subclasses' fits): ``row_counts_`` and ``gram_``.

        counts : {length: (M,) rows behind each model}; grams : {length: (M, B, B)
        the models' ``Phi^T Phi``}, both indexed as :meth:`_model_index` (the
        pooled fallback excluded), from the statistics the fit solved with
        (kept, not copied).
        """
        self.row_counts_ = {length: np.array(count, dtype=float) for length, count in counts.items()}
        self.gram_ = dict(grams)
        self._uncertainty_ridge = float(self.ridge)  # the fit's, even if set_params changes it later
        self._variance_cache = {}

    def log_likelihood(self, transitions: Transitions) -> np.ndarray:
        """Log-density of each transition under the model: shape (n_samples,).

        For a model with ``K`` type samples this is
        ``log (1/K) sum_k prod_f P(x'_{n,f} | s_n, a_n, zeta_k)``: the density
        of a one-step draw of :meth:`sample_next`. Sum it for the total
        held-out log-likelihood.
        """
        self._check_fitted()
        transitions = self._check_transitions(transitions)
        self._check_scale(transitions)
        with single_threaded_blas():
            return self._log_likelihood(transitions)

    def _log_likelihood(self, transitions):
        n = transitions.n_samples
        # Features once per row at its full tuple length; a row that falls
        # back to a prefix uses a subset of their columns.
        distinct, counts = self._distinct_type_samples()
        per_sample = np.empty((distinct.size, n))
        for row, k in enumerate(distinct):
            total = np.zeros(n)
            for sample, _, density in self._row_log_densities(transitions, k):
                total += np.bincount(sample, weights=density, minlength=n)
            per_sample[row] = total
        # log (1/K) sum_k exp(ll_k), each distinct sample counted as often as drawn
        return logsumexp(per_sample, axis=0, b=(counts / counts.sum())[:, None])

    def row_log_likelihood(self, transitions: Transitions, type_sample: int = 0) -> np.ndarray:
        """Log-density of every factor's next state (every row) under one stored type sample.

        Parameters
        ----------
        transitions : Transitions
        type_sample : int, default 0
            Which stored type sample ``zeta_k`` (``0 <= k < n_type_samples``).

        Returns
        -------
        ndarray of shape (n_samples, n_factors)
            Summed over the factors and averaged over the type samples (in
            probability), these give :meth:`log_likelihood`.
        """
        self._check_fitted()
        transitions = self._check_transitions(transitions)
        self._check_scale(transitions)
        k = check_int(type_sample, "type_sample", minimum=0, maximum=self.n_type_samples - 1)
        out = np.zeros((transitions.n_samples, transitions.n_factors))
        with single_threaded_blas():
            for sample, factor, density in self._row_log_densities(transitions, k):
                out[sample, factor] = density
        return out

    def _row_log_densities(self, transitions, type_sample):
        """Yield ``(sample, factor, log-density)`` arrays over the rows of
        ``transitions`` (each row once, block by block) under the stored type
        sample ``type_sample``, with the fallback of :meth:`_resolve`."""
        n = transitions.n_samples
        dependency, blocks = self._rows(transitions)
        lengths, model = self._resolve(dependency, np.full(n, type_sample))
        for full_length, block in blocks.items():
            used = lengths[block.sample, block.factor]
            for length in np.unique(used):
                rows = used == length
                phi = block.phi[rows]
                if length < full_length:
                    phi = phi[:, self.features_.prefix_columns(full_length, int(length))]
                index = (block.sample[rows], block.factor[rows])
                yield (*index, log_density_assigned(phi, block.dx[rows], self.parameters_[int(length)], model[index]))

    def score(self, transitions: Transitions) -> float:
        """Mean log-likelihood per transition (scikit-learn's convention)."""
        return float(self.log_likelihood(transitions).mean())

    # ------------------------------------------------------------------ I/O
    def _state_arrays(self):
        """Learned arrays to save (subclasses add theirs)."""
        arrays = {}
        for length, params in self.parameters_.items():
            arrays[f"weights_{length}"] = params.weights
            arrays[f"covariance_{length}"] = params.covariance
        return arrays

    def restore(self, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        """Rebuild the fitted state from a model file's arrays and metadata (what
        :func:`~mtfactors.models.load_model` does after reading the file), checking
        every field against the others (the subclasses check theirs).

        Raises
        ------
        ValueError
            Naming the field, so that a loaded model either works or is refused at load.
        """
        self._check_hyperparameters()
        self._prepare()
        d = self.features_.factor_dim
        self.parameters_ = {}
        for length in stored_lengths(meta, self.max_length_):
            b = self.features_.n_features(length)
            weights = stored_array(arrays, f"weights_{length}", "float", ("n_models", b, d))
            n_models = weights.shape[0]
            if n_models < 1:
                raise ValueError(f"weights_{length} must hold at least one model, got shape {weights.shape}")
            covariance = stored_array(arrays, f"covariance_{length}", "float", (n_models, d, d))
            for name, array in ((f"weights_{length}", weights), (f"covariance_{length}", covariance)):
                if not np.all(np.isfinite(array)):
                    raise ValueError(f"{name} must be finite, got {int(np.sum(~np.isfinite(array)))} NaN/inf entries")
            asymmetry = np.abs(covariance - np.swapaxes(covariance, -1, -2)).max(axis=(-2, -1))
            scale = np.abs(covariance).max(axis=(-2, -1))
            asymmetric = asymmetry > 1e-6 * scale
            if np.any(asymmetric):
                raise ValueError(f"covariance_{length} must be symmetric, model {int(np.argmax(asymmetric))} is not")
            # A saved covariance is positive definite: refuse rather than repair a corrupt one.
            try:
                np.linalg.cholesky(covariance)
            except np.linalg.LinAlgError:
                raise ValueError(f"covariance_{length} must be positive definite, model "
                                 f"{_first_not_positive_definite(covariance)} is not") from None
            with np.errstate(over="ignore", divide="ignore", invalid="ignore"):  # an extreme one is refused below
                params = GaussianParameters.from_weights_and_covariance(weights, covariance)
            bad = params.problems()
            if bad:
                raise ValueError(f"weights_{length} / covariance_{length} are not usable: {'; '.join(bad)}")
            self.parameters_[length] = params

    def _hyperparameters(self):
        raise NotImplementedError

    def save(self, path: StrPath) -> None:
        """Write the fitted model as ``.npz`` with JSON metadata (no pickle)."""
        self._check_fitted()
        domain = self._domain()
        if not hasattr(domain, "to_config"):
            raise TypeError("the domain has no to_config(): it cannot be saved with the model")
        meta = {
            "format": MODEL_FORMAT,
            "version": MODEL_VERSION,
            "kind": self._kind,
            "hyperparameters": self._hyperparameters(),
            "lengths": sorted(int(k) for k in self.parameters_),
            "domain": domain.to_config(),
            "summary": self._summary(),
        }
        atomic_savez(path, meta, self._state_arrays())

    def _summary(self):
        return {}


_KINDS = {"float": ("fiu", "real numbers"), "int": ("iu", "integers"), "bool": ("b", "booleans")}


def stored_array(arrays: dict[str, np.ndarray], name: str, kind: str,
                 shape: tuple[int | str, ...] | None = None) -> np.ndarray:
    """The array ``name`` of a model file, checked: present, of ``kind``
    ("float", "int" or "bool") and of ``shape`` (an int is an exact size, a
    str names a free size). Floats come back as float64, integers as int64.

    Raises
    ------
    ValueError
        Naming the array, what was expected and what was found.
    """
    if name not in arrays:
        raise ValueError(f"missing array {name!r}")
    array = arrays[name]
    kinds, described = _KINDS[kind]
    if array.dtype.kind not in kinds:
        raise ValueError(f"{name} must hold {described}, got dtype {array.dtype}")
    if shape is not None and (array.ndim != len(shape) or any(
            isinstance(size, int) and array.shape[axis] != size for axis, size in enumerate(shape))):
        shown = "(" + ", ".join(str(size) for size in shape) + ("," if len(shape) == 1 else "") + ")"
        raise ValueError(f"{name} must have shape {shown}, got {array.shape}")
    if kind == "float":
        return np.asarray(array, dtype=np.float64)
    return array.astype(np.int64) if kind == "int" else array


def stored_lengths(meta: dict[str, Any], max_length: int) -> list[int]:
    """The ``lengths`` table of a model file: distinct tuple lengths in
    ``[1, max_length]``, 1 among them (the factors alone and the pooled fallback).

    Raises
    ------
    ValueError
        Naming the field and what was found.
    """
    lengths = meta.get("lengths")
    shown = repr(lengths)[:80]
    if not isinstance(lengths, list) or not lengths:
        raise ValueError(f"lengths must be a non-empty list of tuple lengths, got {shown}")
    for length in lengths:
        if isinstance(length, bool) or not isinstance(length, numbers.Integral) or not 1 <= int(length) <= max_length:
            raise ValueError(f"lengths must be ints in [1, {max_length}] (the domain's longest tuple), got {shown}")
    if len(set(lengths)) != len(lengths):
        raise ValueError(f"lengths must be distinct, got {shown}")
    if 1 not in lengths:
        raise ValueError(f"lengths must include 1 (the factors alone and the pooled fallback), got {shown}")
    return [int(length) for length in lengths]


def _first_not_positive_definite(covariance: np.ndarray) -> int:
    """Index of the first matrix of a stack that has no Cholesky factor."""
    for index, matrix in enumerate(covariance):
        try:
            np.linalg.cholesky(matrix)
        except np.linalg.LinAlgError:
            return index
    return -1  # pragma: no cover  (called when one of them failed)


def require_rows_alone(blocks: dict[int, RowBlock], name: str = "transitions") -> None:
    """Refuse data without a row in which a factor is alone: the pooled
    fallback model is fitted on those rows."""
    if 1 not in blocks:
        raise ValueError(
            f"{name}: no factor is ever alone (every factor has a dependency in every transition), so the pooled "
            "fallback model of the factors alone cannot be fitted; use data in which factors are sometimes alone "
            "(a smaller interaction radius or more spread states)"
        )


def encode_keys(keys: ArrayLike, base: int) -> np.ndarray:
    """Encode tuples of small non-negative ints as int64 (``sum k_j base^(L-1-j)``)."""
    keys = np.asarray(keys, dtype=np.int64)
    powers = base ** np.arange(keys.shape[-1] - 1, -1, -1, dtype=np.int64)
    return keys @ powers
