"""What every factored transition model shares (ST- and MT-factors), whatever its factor family.

A model assigns each row (:mod:`~mtfactors.models.rows`) one of its factor
models through :meth:`FactoredModel._model_index`; a row whose tuple has no
fitted model falls back to the tuple without its last (farthest) factor, down
to the factor alone, and finally to the *pooled* model (the last model of
length 1). A row with an empty tuple has no learned model: its factor's
learned numbers stay as they are and the domain's rules
(``domain.complete``) set the rest. The factor family
(:mod:`~mtfactors.models.family`: the paper's Gaussian for real numbers, its
multinomial model for categorical ones) follows from the domain's
``entry_kinds`` and is the only part that knows the form of a model.

The interface shared with the simulator (a ``TransitionModel``):
``sample_next(states, actions, rng, *, type_sample=None)``,
``sample_agent_alone(agent_states, actions, rng)``, ``n_type_samples``.
"""

from __future__ import annotations

import time
from typing import Any, TypeVar

import numpy as np
from numpy.typing import ArrayLike
from scipy.special import logsumexp

from .._io import atomic_savez
from .._params import Parameters, clone
from .._threads import single_threaded_blas
from .._validation import (
    RandomState,
    StrPath,
    check_actions,
    check_choice,
    check_float,
    check_int,
    check_memory,
    check_random_state,
    check_states,
)
from ..data import Transitions
from ..domain import FactoredDomain
from ..envs import resolve_domain
from ..features import FeatureMap
from ..gaussian import DEFAULT_COVARIANCE_FLOOR
from .categorical import PRIORS, CategoricalFamily, check_alpha
from .family import REAL, FactorFamily, entry_kinds, family_name
from .files import MODEL_FORMAT, MODEL_VERSION, stored_lengths
from .gaussian_family import GaussianFamily
from .product import ProductFamily
from .rows import RowBlock, build_blocks, reuse, tuple_lengths
from .uncertainty import UncertaintyMixin

__all__ = ["FactoredGaussianModel", "FactoredModel", "require_rows_alone"]

_Model = TypeVar("_Model", bound="FactoredModel")


class FactoredModel(UncertaintyMixin, Parameters):
    """Base of STFactors and MTFactors: prediction, scoring, sampling, I/O, for either factor family.

    Subclasses fit ``parameters_`` (dict length -> the family's parameters,
    whose last model at length 1 is the pooled fallback) and implement
    :meth:`_model_index`. The family is ``family_`` (set by ``fit`` and by
    loading): a :class:`~mtfactors.models.gaussian_family.GaussianFamily`
    for a domain of real numbers, a
    :class:`~mtfactors.models.categorical.CategoricalFamily` for one whose
    learned numbers are categorical.
    """

    _kind: str | None = None  # "st" or "mt", set by subclasses
    # Set by select_model on the model it returns (declared for the type checker only).
    selection_: list[dict[str, Any]]
    selected_: dict[str, Any]

    def __init__(self, domain: FactoredDomain | None = None, *, ridge: float = 0.1,
                 covariance_prior: float | None = None, covariance_floor: float = DEFAULT_COVARIANCE_FLOOR,
                 extra_features: bool = False, shrink_to_pooled: bool = False, alpha: float = 2.0,
                 prior: str = "pooled") -> None:
        self.domain = domain
        self.ridge = ridge
        self.covariance_prior = covariance_prior
        self.covariance_floor = covariance_floor
        self.extra_features = extra_features
        self.shrink_to_pooled = shrink_to_pooled
        self.alpha = alpha
        self.prior = prior

    # --------------------------------------------------------------- helpers
    def _domain(self):
        """The domain: ``domain``, or the paper's lake when it is None (kept
        privately: fitting never changes a constructor parameter)."""
        if self.domain is not None:
            return resolve_domain(self.domain, FactoredDomain)
        if getattr(self, "_default_lake", None) is None:
            self._default_lake = resolve_domain(None)
        return self._default_lake

    @property
    def family(self) -> str:
        """The factor family the domain's ``entry_kinds`` give: ``"gaussian"``, ``"categorical"`` or ``"product"``
        (both in one factor)."""
        return family_name(entry_kinds(self._domain()))

    def check_params(self, transitions: Transitions | None = None) -> dict[str, Any]:
        """Check every hyperparameter as :meth:`fit` does before it starts, without fitting.

        Parameters
        ----------
        transitions : Transitions, optional
            Also check these as :meth:`fit` would take them: their shapes and
            actions against the domain, their values (the Gaussian family: the
            scale of their features; the categorical: categories in range)
            and the memory of the fit.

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
        check_alpha(self.alpha)
        check_choice(self.prior, "prior", PRIORS)
        if self.family != "gaussian" and self.extra_features:
            raise ValueError("extra_features=True applies to factors of real numbers only (the Gaussian family); "
                             f"this domain's factors are {self.family}")

    @property
    def _prior_count(self):
        """``nu`` of the covariance prior: ``covariance_prior``, or ``D + 2`` when None."""
        if self.covariance_prior is None:
            return float(self._domain().factor_dim + 2)
        return float(self.covariance_prior)

    def _make_family(self) -> FactorFamily:
        """The factor family of a fit, from the domain's ``entry_kinds`` and the hyperparameters."""
        domain = self._domain()
        kinds = entry_kinds(domain)
        name = family_name(kinds)
        if name == "gaussian":
            return GaussianFamily(self.features_, float(self.ridge), float(self.covariance_floor), self._prior_count,
                                  bool(self.shrink_to_pooled))
        categorical = CategoricalFamily(kinds, int(domain.n_actions), float(self.alpha), str(self.prior),
                                        getattr(domain, "context_map", None))
        if name == "categorical":
            return categorical
        real = np.array([i for i, kind in enumerate(kinds) if kind == REAL], dtype=np.int64)
        prior_count = float(real.size + 2) if self.covariance_prior is None else float(self.covariance_prior)
        scale = getattr(domain, "state_scale", None)
        features = FeatureMap(domain.action_table, int(real.size), None if scale is None else np.asarray(scale)[real],
                              getattr(domain, "action_scale", None))  # of the real numbers only
        gaussian = GaussianFamily(features, float(self.ridge), float(self.covariance_floor), prior_count,
                                  bool(self.shrink_to_pooled), entries=real)
        return ProductFamily([gaussian, categorical])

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
        self.family_ = self._make_family()

    def fit(self: _Model, transitions: Transitions) -> _Model:
        """Validate, fit the models (:meth:`_fit_models` of the subclass) on
        single-threaded BLAS, record ``fit_seconds_``. Returns self.

        Raises
        ------
        ValueError, TypeError
            For bad hyperparameters or data, before any work: data of
            another domain, data the family cannot take (the Gaussian: states
            whose features would overflow float64; the categorical: values
            that are not categories), work beyond the machine's memory, and
            for the Gaussian family data in which no factor is ever alone;
            and when the fit gives non-finite or overflowing parameters (no
            such model is returned: the model is then not fitted).
        """
        start = time.perf_counter()
        transitions = self._check_fit_input(transitions)
        try:
            with single_threaded_blas():
                self._fit_models(transitions)
            for length, params in self.parameters_.items():
                bad = self.family_.problems(params)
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
        self.family_.check_data(transitions, name)
        self._check_resources(transitions, name)
        return transitions

    def _check_scale(self, transitions, name="transitions"):
        """Refuse data the family cannot score (see :meth:`FactorFamily.check_data`)."""
        self.family_.check_data(transitions, name)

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
        """``(dependency, blocks)``: the tuples ``g_f(s)`` and the row blocks
        (:func:`~mtfactors.models.rows.build_blocks`) of the data."""
        domain = self._domain()

        def compute():
            dependency = domain.dependency(transitions.states)
            return dependency, build_blocks(self.family_, transitions.states, transitions.actions, dependency,
                                            transitions.next_states)

        return reuse(transitions, domain, self._tag("rows"), compute)

    def _tag(self, name):
        """The :func:`~mtfactors.models.rows.reuse` tag of preprocessing that depends on the family's rows (blocks
        keep their family only for its rows, statistics and tables, which no hyperparameter changes)."""
        if self.family_.name != "gaussian":
            return f"{name}-{self.family_.name}"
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
        A row with an empty tuple keeps length 0 and model -1 (no learned model).
        """
        lengths = tuple_lengths(dependency)
        model = np.full(lengths.shape, -1, dtype=np.int64)
        pending = lengths > 0
        for length in range(int(lengths.max(initial=0)), 0, -1):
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
        self.family_.check_states(states)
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
            Standard normal. The Gaussian family: factor ``f`` of element
            ``n`` moves by its model's mean plus ``cholesky @ noise[n, f]``.
            The categorical family: each learned number is the inverse CDF of
            its model's probabilities at ``Phi(noise)`` (the mode at a noise
            of exactly 0); the noise of the domain's known numbers goes to
            ``domain.complete``.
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
        self.family_.check_states(states)
        type_sample = self._draw_type_sample(0 if type_sample is None else type_sample, batch_shape, None)
        return self._transition(states, actions, noise, type_sample)

    def predict_mean(self, states: ArrayLike, actions: ArrayLike) -> np.ndarray:
        """The mean next state of every factor: for a model with ``K`` type samples, the mean over them of the
        models' means (the mean of a one-step draw of :meth:`sample_next`), with its fallback for unseen tuples.
        The categorical family: the expected value of every learned number (not a category itself); the domain's
        known numbers as they are now (its rules apply to drawn values, not to means).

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
        self.family_.check_states(states)
        dependency = domain.dependency(states)
        n = states.shape[0]
        change = np.zeros_like(states)
        for k in range(self.n_type_samples):
            lengths, index = self._resolve(dependency, np.full(n, k))
            for length, block in build_blocks(self.family_, states, actions, dependency, lengths=lengths).items():
                rows = (block.sample, block.factor)
                change[rows] += self.family_.mean_change(block, self.parameters_[length], index[rows])
        return states + change / self.n_type_samples

    def predict_proba(self, states: ArrayLike, actions: ArrayLike, *,
                      type_sample: ArrayLike | None = None) -> np.ndarray:
        """The probability of every value of every categorical number of every factor's next state.

        Parameters
        ----------
        states : array of shape (..., n_factors, D)
        actions : int array of shape (...)
        type_sample : int array broadcastable to (...), optional
            The stored type sample of each batch element; when omitted, the mean over the stored samples (each
            distinct one weighted by how often it was drawn): the distribution of a one-step draw of
            :meth:`sample_next`.

        Returns
        -------
        ndarray of shape (..., n_factors, E, V)
            ``E`` the categorical numbers (in the order of ``entry_kinds``), ``V`` the most values of one of
            them (0 beyond a number's own); a row without a learned model gets 0 everywhere.

        Raises
        ------
        ValueError
            For a model whose factors have no categorical number (the Gaussian family).
        """
        self._check_fitted()
        family = self.family_
        categorical = getattr(family, "categorical_part", None)
        if categorical is None:
            raise ValueError(f"predict_proba needs categorical numbers; this model's family is {family.name!r}")
        domain = self._domain()
        states = check_states(states, domain.n_factors, domain.factor_dim)
        batch_shape = states.shape[:-2]
        actions = check_actions(actions, domain.n_actions, batch_shape)
        family.check_states(states)
        flat = states.reshape(-1, domain.n_factors, domain.factor_dim)
        flat_actions = actions.reshape(-1)
        n = int(flat.shape[0])
        dependency = domain.dependency(flat)
        if type_sample is None:
            distinct, counts = self._distinct_type_samples()
            samples, shares = distinct.tolist(), (counts / counts.sum()).tolist()
        else:
            given = self._draw_type_sample(type_sample, batch_shape, None).reshape(-1)
            samples, shares = [given], [1.0]
        sizes = categorical.sizes
        out = np.zeros((n, domain.n_factors, sizes.size, int(sizes.max())))
        index = self._categorical_index(categorical)
        for sample, share in zip(samples, shares, strict=True):
            lengths, model = self._resolve(dependency, np.broadcast_to(np.asarray(sample), (n,)))
            for length, block in build_blocks(family, flat, flat_actions, dependency, lengths=lengths).items():
                rows = (block.sample, block.factor)
                params = self.parameters_[length]
                theta = getattr(params, "parts", (params,))[index].theta[model[rows], categorical.contexts.encode(
                    block.x_h, block.actions)]
                for column, (offset, size) in enumerate(zip(categorical.offsets.tolist(), sizes.tolist(),
                                                            strict=True)):
                    out[rows + (column, slice(0, size))] += share * theta[:, offset:offset + size]
        return out.reshape(batch_shape + out.shape[1:])

    def _categorical_index(self, categorical):
        """The position of the categorical part among the family's parts (0 for the categorical family)."""
        parts = getattr(self.family_, "parts", (self.family_,))
        return next(i for i, part in enumerate(parts) if part is categorical)

    def _complete(self, states, actions, next_states, noise):
        """The domain's known numbers filled in by its rules (``domain.complete``), when it has any."""
        complete = getattr(self._domain(), "complete", None)
        if complete is None or "known" not in entry_kinds(self._domain()):
            return next_states
        return np.asarray(complete(states, actions, next_states, noise), dtype=float)

    def _transition(self, states, actions, noise, type_sample):
        domain = self._domain()
        flat = states.reshape((-1,) + states.shape[-2:])
        dependency = domain.dependency(flat)
        lengths, model = self._resolve(dependency, np.asarray(type_sample).reshape(-1))
        flat_actions = actions.reshape(-1)
        flat_noise = noise.reshape(flat.shape)
        without = (lengths == 0) & (not self.family_.samples_empty_rows)  # else the family leaves them alone
        if without.any():  # rows without a learned model: drawn as the pooled model's, then left as they are
            lengths, model = lengths.copy(), model.copy()
            lengths[without], model[without] = 1, self.parameters_[1].n_models - 1
            dependency = dependency.copy()
            dependency[without, 0] = np.nonzero(without)[1]
        out = self.family_.sample(flat, flat_actions, dependency, lengths, model, flat_noise, self.parameters_)
        if without.any():
            out[without] = flat[without]
        out = self._complete(flat, flat_actions, out, flat_noise)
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
        self.family_.check_states(agent, "agent_states")
        rng = check_random_state(rng, "rng")
        flat = agent.reshape(-1, 1, domain.factor_dim)
        keys = np.zeros((flat.shape[0], 1), dtype=np.int64)
        model = self._model_index(keys, np.zeros(flat.shape[0], dtype=np.int64), 1)
        model = np.where(model >= 0, model, self.parameters_[1].n_models - 1)
        noise = rng.standard_normal((flat.shape[0], domain.factor_dim))
        out = self.family_.sample_alone(flat, actions, self.parameters_[1], model, noise)
        out = self._complete(flat, actions, out[:, None, :], noise[:, None, :])[:, 0]
        return out.reshape(batch_shape + (domain.factor_dim,))

    def log_likelihood(self, transitions: Transitions) -> np.ndarray:
        """Log-likelihood of each transition under the model: shape (n_samples,).

        For a model with ``K`` type samples this is
        ``log (1/K) sum_k prod_f P(x'_{n,f} | s_n, a_n, zeta_k)``: the density
        (the Gaussian family) or probability (the categorical family, of the
        learned numbers) of a one-step draw of :meth:`sample_next`. Rows
        without a learned model and the domain's known numbers add nothing.
        Sum it for the total held-out log-likelihood.
        """
        self._check_fitted()
        transitions = self._check_transitions(transitions)
        self._check_scale(transitions)
        with single_threaded_blas():
            return self._log_likelihood(transitions)

    def _log_likelihood(self, transitions):
        n = transitions.n_samples
        # Row inputs once per row at its full tuple length; a row that falls
        # back to a prefix uses them as rows of the prefix.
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
        """Log-likelihood of every factor's next state (every row) under one stored type sample.

        Parameters
        ----------
        transitions : Transitions
        type_sample : int, default 0
            Which stored type sample ``zeta_k`` (``0 <= k < n_type_samples``).

        Returns
        -------
        ndarray of shape (n_samples, n_factors)
            Summed over the factors and averaged over the type samples (in
            probability), these give :meth:`log_likelihood`. 0 for a row
            without a learned model.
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
        """Yield ``(sample, factor, log-likelihood)`` arrays over the rows of
        ``transitions`` (each row with a learned model once, block by block)
        under the stored type sample ``type_sample``, with the fallback of :meth:`_resolve`."""
        n = transitions.n_samples
        dependency, blocks = self._rows(transitions)
        lengths, model = self._resolve(dependency, np.full(n, type_sample))
        for full_length, block in blocks.items():
            used = lengths[block.sample, block.factor]
            for length in np.unique(used):
                rows = used == length
                data = self.family_.prefix_data(block.data[rows], full_length, int(length))
                index = (block.sample[rows], block.factor[rows])
                yield (*index, self.family_.row_log_density(data, self.parameters_[int(length)], model[index]))

    def score(self, transitions: Transitions) -> float:
        """Mean log-likelihood per transition (scikit-learn's convention)."""
        return float(self.log_likelihood(transitions).mean())

    # ------------------------------------------------------------------ I/O
    def _state_arrays(self):
        """Learned arrays to save (subclasses add theirs)."""
        return self.family_.to_arrays(self.parameters_)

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
        family = meta.get("family", "gaussian")  # version 1 files hold Gaussian models
        if family != self.family_.name:
            raise ValueError(f"family: the file holds a {family!r} model, the domain's entry_kinds give a "
                             f"{self.family_.name!r} one")
        if family in ("categorical", "product"):
            stored = meta.get("contexts")
            expected = self.family_.contexts.describe()
            if stored != expected:
                raise ValueError(f"contexts: the file's context map {stored!r} does not match the domain's "
                                 f"{expected!r}")
        self.parameters_ = self.family_.from_arrays(arrays, stored_lengths(meta, self.max_length_))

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
            "family": self.family_.name,
            "hyperparameters": self._hyperparameters(),
            "lengths": sorted(int(k) for k in self.parameters_),
            "domain": domain.to_config(),
            "summary": self._summary(),
        }
        contexts = getattr(self.family_, "contexts", None)
        if contexts is not None:
            meta["contexts"] = contexts.describe()
        atomic_savez(path, meta, self._state_arrays())

    def _summary(self):
        return {}

    def _common_hyperparameters(self) -> dict[str, Any]:
        """The hyperparameters both ST and MT record in a file."""
        return {"ridge": float(self.ridge),
                "covariance_prior": None if self.covariance_prior is None else float(self.covariance_prior),
                "covariance_floor": float(self.covariance_floor), "extra_features": bool(self.extra_features),
                "shrink_to_pooled": bool(self.shrink_to_pooled), "alpha": float(self.alpha), "prior": str(self.prior)}


#: The name of the base before it held more than one factor family.
FactoredGaussianModel = FactoredModel


def require_rows_alone(blocks: dict[int, RowBlock], name: str = "transitions") -> None:
    """Refuse data without a row in which a factor is alone: the pooled
    fallback model is fitted on those rows."""
    if 1 not in blocks:
        raise ValueError(
            f"{name}: no factor is ever alone (every factor has a dependency in every transition), so the pooled "
            "fallback model of the factors alone cannot be fitted; use data in which factors are sometimes alone "
            "(a smaller interaction radius or more spread states)"
        )


