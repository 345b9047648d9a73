"""The contract: what the library asks of a domain, a transition model, a Q-function and a policy.

A *domain* is an object-factored task: ``n_factors`` factors (the agent is
factor 0) of ``factor_dim`` numbers each, a table of discrete actions, the
dependency function ``g_f`` of the paper (Sec. 3.2) and, for planning, the
reward and the episode end. Each entry point needs only part of it, so the
interface is split into small :class:`typing.Protocol` classes by who uses
them; :class:`Domain` is all of them, and :class:`~mtfactors.envs.LakeCrossing`
(the paper's lake) is one:

========================  ==========================================  ============================================
protocol                  members                                     used by
========================  ==========================================  ============================================
:class:`FactoredDomain`   sizes, ``action_table``, scales,             ``STFactors``, ``MTFactors``, ``FeatureMap``
                          ``dependency``
:class:`CollectingDomain` + samplers, ``step``, ``object_types``,      :func:`~mtfactors.data.collect_uniform`
                          ``to_config``
:class:`AgentDomain`      bounds, ``gamma``, agent reward and end      :class:`~mtfactors.planning.FittedQ`
:class:`PlanningDomain`   sizes, ``gamma``, ``reward``, ``terminal``   the policies
:class:`EvaluationDomain` + ``sample_initial``,                        :func:`~mtfactors.planning.evaluate`
                          ``transition_with_noise``, ``at_goal``
========================  ==========================================  ============================================

A *transition model* (:class:`TransitionModel`) samples next states on any
leading batch shape (all the lookahead needs); a :class:`NoiseDrivenModel`
also steps from given noise (for common random numbers and a noise scale);
:class:`AgentModel` is what Fitted-Q needs (the agent alone) and
:class:`FittedModel` what a learned model is: all of these and the held-out
log-likelihood of the model selection. The simulator, ST-factors and
MT-factors are noise-driven agent models (the simulator is the True-Model);
ST- and MT-factors are fitted models and (beyond the paper) an
:class:`UncertainModel`, whose ``uncertainty`` drives the lookahead's
exploration bonus.

Optional members of a :class:`FactoredDomain` whose factors are not all
real numbers (``docs/discrete.md``): ``entry_kinds``, the kind of each number
of a factor (``"real"``, ``("categorical", V)`` for values ``0..V-1`` stored
as floats, or ``"known"``: set by the domain's rules or by chance, never
learned; without it every number is real), which picks the models' factor
family (Gaussian, categorical or their product); ``complete(states, actions,
next_states, noise)``, which fills the known numbers in after a model has
drawn the learned ones (any number of factors on the factor axis, the agent
alone too); ``context_map``, a coarser context of the categorical models
(a :class:`mtfactors.models.ContextMap`). A dependency row that is all -1
has no learned model in that state. An :class:`AgentDomain` whose agent
states are discrete gives ``sample_agent_states(rng, n)`` (states of shape
``(n, factor_dim)``), which Fitted-Q draws its agent-alone states from
instead of the uniform box ``[state_low, state_high]``. A :class:`PlanningDomain`
whose actions are not all legal in every state (a game) gives
``legal_actions(states)``, a bool array of shape ``states.shape[:-2] +
(n_actions,)``: the policies of :mod:`mtfactors.planning` then pick legal
actions only. ``hidden_entries`` (a tuple of a factor's numbers) declares
what the agent may not see of the other factors (a poker opponent's card),
and a lookahead on it needs a ``hidden_posterior``: an object whose
``sample(states, uniform)`` returns the states with the hidden entries drawn
from the model's posterior given the agent's view (shape ``uniform.shape +
(n_factors, D)``, one draw per uniform number) and the type samples drawn
with them (or None);
a domain with ``plays_opponents = True`` (the poker population) is planned
by the best response to the model of each opponent, not by a lookahead on a
Q-function of the agent alone (:func:`mtfactors.planning.make_policy`).

Optional members (beyond the paper): ``extra_features(x, actions)`` and
``n_extra_features`` on a :class:`FactoredDomain`, used by the models when
``extra_features=True`` (see :class:`~mtfactors.features.FeatureMap`);
``position_entries`` and ``relative_entries`` (sequences of a factor's
numbers) on a :class:`FactoredDomain` whose dynamics do not depend on where a
factor is: the features take those numbers of every dependency member
relative to the modelled factor's own, and leave the factor's own
``position_entries`` out (:class:`~mtfactors.features.FeatureMap`; a domain
without them has the paper's features); ``simulate(n_samples, rng, progress=)``
on a domain that runs its own simulator rather than stepping any batch of
states (highway-env's traffic): ``(states, actions, next_states)`` of its data
policy, which :func:`mtfactors.data.collect_simulated` and ``mtfactors
collect`` use; ``bonus_weights``, a mapping from each form of the lookahead's exploration
bonus (``"count"``, ``"variance"``) to its default weight in the domain's
reward units (:class:`~mtfactors.planning.LookaheadSettings`; without it a
bonus needs its ``bonus_beta``); ``max_steps``, the episode length of the
online agent.

The planner's side: a :class:`QFunction` (``q_values``; a fitted
:class:`~mtfactors.planning.FittedQ` is one) and a :class:`Policy` (``act``;
what :func:`~mtfactors.planning.evaluate` runs).

:func:`check_provides` names every member a value lacks. This module imports
no implementation: :func:`mtfactors.envs.resolve_domain` (None gives the
paper's lake) and :func:`mtfactors.envs.domain_from_config` (a known domain
rebuilt from a file's config) live with the domains.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Protocol, TypeAlias

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:  # for the annotations only: the contract imports no implementation at run time
    from .data import Transitions

#: The forms of :meth:`UncertainModel.uncertainty` (``kind``), which are the forms of the lookahead's
#: exploration bonus (``LookaheadSettings(bonus=...)``).
UNCERTAINTY_KINDS = ("count", "variance")

#: What a model's ``rng`` argument accepts: a Generator, or an int / None for a new one.
RandomState: TypeAlias = "np.random.Generator | int | None"

__all__ = [
    "AgentDomain", "AgentModel", "CollectingDomain", "Domain", "EvaluationDomain", "FactoredDomain", "FittedModel",
    "NoiseDrivenModel", "PlanningDomain", "Policy", "QFunction", "TransitionModel", "UNCERTAINTY_KINDS",
    "UncertainModel", "check_provides", "protocol_members",
]


class FactoredDomain(Protocol):
    """What the learners see: sizes, the action table, the scales and ``g_f``.

    Attributes
    ----------
    n_factors : int
        Number of factors, the agent first.
    factor_dim : int
        Numbers per factor.
    n_actions : int
        Number of discrete actions.
    max_dependencies : int
        Longest dependency tuple (the factor itself included).
    action_table : ndarray of shape (n_actions, action_dim)
        The continuous action of each action index.
    state_scale : ndarray of shape (factor_dim,)
        Positive scale of each state number for the features.
    action_scale : ndarray of shape (action_dim,)
        Positive scale of each action number for the features.
    """

    n_factors: int
    factor_dim: int
    n_actions: int
    max_dependencies: int
    action_table: np.ndarray
    state_scale: np.ndarray
    action_scale: np.ndarray

    def dependency(self, states: ArrayLike) -> np.ndarray:
        """``g_f(s)`` of every factor: int array of shape ``states.shape[:-1] + (max_dependencies,)``,
        row ``f`` starting with ``f`` itself, padded with -1."""
        ...


class CollectingDomain(FactoredDomain, Protocol):
    """What drawing training data needs (the paper's uniform data, Sec. 5.3)."""

    object_types: np.ndarray

    def sample_uniform(self, rng: np.random.Generator, batch_shape: tuple[int, ...] = ()) -> np.ndarray:
        """States drawn uniformly: shape ``batch_shape + (n_factors, factor_dim)``."""
        ...

    def sample_actions(self, rng: np.random.Generator, batch_shape: tuple[int, ...] = ()) -> np.ndarray:
        """Action indices drawn uniformly: int array of shape ``batch_shape``."""
        ...

    def step(self, states: ArrayLike, actions: ArrayLike, rng: np.random.Generator) -> np.ndarray:
        """The true next states, shape of ``states``."""
        ...

    def to_config(self) -> dict[str, Any]:
        """A JSON-ready description stored with the data."""
        ...


class AgentDomain(Protocol):
    """What Fitted-Q needs: the agent's bounds, the discount and its reward and episode end alone."""

    n_actions: int
    gamma: float
    state_low: np.ndarray
    state_high: np.ndarray

    def agent_reward(self, next_agent_states: ArrayLike) -> np.ndarray:
        """Reward of the agent alone, shape ``next_agent_states.shape[:-1]``."""
        ...

    def agent_terminal(self, next_agent_states: ArrayLike) -> np.ndarray:
        """Episode end of the agent alone (bool), shape ``next_agent_states.shape[:-1]``."""
        ...


class PlanningDomain(Protocol):
    """What a policy needs: sizes, the discount, the reward and the episode end."""

    n_factors: int
    factor_dim: int
    n_actions: int
    gamma: float

    def reward(self, states: ArrayLike, actions: ArrayLike, next_states: ArrayLike) -> np.ndarray:
        """Reward of each transition, shape ``states.shape[:-2]``."""
        ...

    def terminal(self, next_states: ArrayLike) -> np.ndarray:
        """Whether the episode ends in each next state (bool), shape ``next_states.shape[:-2]``."""
        ...


class EvaluationDomain(PlanningDomain, Protocol):
    """What running episodes needs: the initial state and the true step from given noise."""

    def sample_initial(self, rng: np.random.Generator, batch_shape: tuple[int, ...] = ()) -> np.ndarray:
        """Initial states, shape ``batch_shape + (n_factors, factor_dim)``."""
        ...

    def transition_with_noise(self, states: ArrayLike, actions: ArrayLike, noise: ArrayLike, *,
                              type_sample: int | None = None) -> np.ndarray:
        """The true step from standard-normal ``noise`` of the shape of ``states``."""
        ...

    def at_goal(self, next_states: ArrayLike) -> np.ndarray:
        """Whether each next state is a success (bool), shape ``next_states.shape[:-2]``."""
        ...


class Domain(CollectingDomain, AgentDomain, EvaluationDomain, Protocol):
    """Everything the library can use of a domain (:class:`~mtfactors.envs.LakeCrossing` is one)."""


class TransitionModel(Protocol):
    """What the lookahead needs of a model at least: next states drawn on any leading batch shape.

    Optional: ``n_type_samples``, the number of posterior draws of the latent
    types the model holds (1 when absent); ``type_sample`` picks one.
    """

    def sample_next(self, states: ArrayLike, actions: ArrayLike, rng: RandomState, *,
                    type_sample: ArrayLike | None = None) -> np.ndarray:
        """Next states drawn from the model, shape of ``states``."""
        ...


class NoiseDrivenModel(TransitionModel, Protocol):
    """A model whose step can be driven by given noise (common random numbers, a noise scale).

    The simulator, ST-factors and MT-factors are all one.
    """

    @property
    def n_type_samples(self) -> int:
        """The number of stored draws of the latent types (1 for a model without latent types)."""
        ...

    def transition_with_noise(self, states: ArrayLike, actions: ArrayLike, noise: ArrayLike, *,
                              type_sample: ArrayLike | None = None) -> np.ndarray:
        """The model's step from pre-drawn standard-normal ``noise`` of the shape of ``states``."""
        ...


class UncertainModel(TransitionModel, Protocol):
    """A model that says how uncertain it is about the rows of a transition (optional, beyond the paper).

    What the lookahead's exploration bonus needs (``LookaheadPolicy(..., bonus=...)``);
    ST- and MT-factors are one, the simulator is not.
    """

    def uncertainty(self, states: ArrayLike, actions: ArrayLike, *, kind: str = "count",
                    type_sample: ArrayLike | None = None) -> np.ndarray:
        """Non-negative uncertainty of every factor's row of each transition, shape
        ``states.shape[:-2] + (n_factors,)``; ``kind`` "count" or "variance"."""
        ...


class AgentModel(Protocol):
    """What Fitted-Q needs of a model: the agent's next state without interactions."""

    def sample_agent_alone(self, agent_states: ArrayLike, actions: ArrayLike, rng: RandomState) -> np.ndarray:
        """Next agent states, shape of ``agent_states`` (..., factor_dim)."""
        ...


class FittedModel(NoiseDrivenModel, AgentModel, Protocol):
    """A learned model (ST- or MT-factors): a transition model with a held-out log-likelihood."""

    def log_likelihood(self, transitions: Transitions) -> np.ndarray:
        """Log-density of each transition's next state under the model, shape ``(n_samples,)``."""
        ...


class QFunction(Protocol):
    """What the policies need of a Q-function (a fitted :class:`~mtfactors.planning.FittedQ` is one)."""

    def q_values(self, agent_states: ArrayLike) -> np.ndarray:
        """``Q(s, a)`` of every action: shape ``agent_states.shape[:-1] + (n_actions,)``."""
        ...


class Policy(Protocol):
    """What :func:`~mtfactors.planning.evaluate` runs: ``act(states, rngs) -> actions``.

    ``states`` are full factored states of shape ``(B, n_factors, D)``, one per
    running episode; ``rngs`` one ``numpy.random.Generator`` per episode;
    the result is int action indices of shape ``(B,)``.
    """

    def act(self, states: np.ndarray, rngs: Sequence[np.random.Generator]) -> ArrayLike:
        """Int action indices of shape ``(B,)`` for the states ``(B, n_factors, D)``, one Generator per state."""
        ...


_PROTOCOL_INTERNALS = frozenset(vars(Protocol)) | {"__annotations__", "__dict__", "__weakref__", "__doc__",
                                                   "__module__", "__qualname__", "__init__", "__parameters__",
                                                   "__protocol_attrs__", "__non_callable_proto_members__"}


@functools.cache
def protocol_members(protocol: type) -> tuple[str, ...]:
    """The public members (attributes and methods) a protocol asks for, its bases' included, sorted."""
    names = set()
    for klass in protocol.__mro__:
        if klass in (Protocol, object) or not getattr(klass, "_is_protocol", False):
            continue
        names.update(klass.__dict__.get("__annotations__", {}))
        names.update(name for name in klass.__dict__ if name not in _PROTOCOL_INTERNALS)
    return tuple(sorted(name for name in names if not name.startswith("_")))


def check_provides(value: Any, protocol: type, name: str) -> Any:
    """``value`` if it has every member of ``protocol``, else a TypeError naming the missing ones.

    Parameters
    ----------
    value : object
    protocol : type
        One of this module's protocols.
    name : str
        The argument's name, for the message.
    """
    missing = [member for member in protocol_members(protocol) if not hasattr(value, member)]
    if missing:
        listed = ", ".join(repr(member) for member in missing)
        raise TypeError(
            f"{name} must provide {listed} (mtfactors.domain.{protocol.__name__}; LakeCrossing is one), "
            f"got {type(value).__name__} without them"
        )
    return value
