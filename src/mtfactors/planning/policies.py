"""Policies of the experiment (Sec. 5.3): Random and Plain Fitted-Q, and what every policy shares.

A policy here is any object with ``act(states, rngs) -> actions``
(:class:`mtfactors.domain.Policy`):

* ``states``: full factored states of shape ``(B, n_factors, D)``, one per
  running episode;
* ``rngs``: the policy's randomness, either one ``numpy.random.Generator``
  for the whole batch or a sequence of ``B`` Generators, one per episode.
  :func:`mtfactors.planning.evaluate` passes one per episode, so that an
  episode's actions depend on its own stream only and a batched evaluation
  equals episodes run one by one;
* returns int action indices of shape ``(B,)``.

A domain whose actions are not all legal in every state (a game) gives
``legal_actions(states)``: a bool array of shape ``states.shape[:-2] +
(n_actions,)``; every policy here then picks only legal actions
(:func:`legal_mask`). Without it every action is legal, and the policies are
exactly the paper's.

:class:`~mtfactors.planning.LookaheadPolicy` (the model-based policy and
True-Model) lives in :mod:`mtfactors.planning.lookahead`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, TypeAlias, TypeVar

import numpy as np
from numpy.typing import ArrayLike

from .._validation import check_random_state, check_states
from ..domain import PlanningDomain, QFunction
from ..envs import resolve_domain

#: A policy's randomness: one Generator for the batch, one per episode, or an int / None for a new Generator.
Rngs: TypeAlias = "np.random.Generator | Sequence[np.random.Generator] | int | None"

_T = TypeVar("_T")


class RandomPolicy:
    """Uniform random actions (the paper's Random baseline): uniform over the legal ones when the domain says
    which are (``legal_actions``).

    Parameters
    ----------
    domain : LakeCrossing, optional
        Gives ``n_actions``, ``n_factors`` and ``factor_dim``; the paper's lake
        by default.
    """

    def __init__(self, domain: PlanningDomain | None = None) -> None:
        self.domain = resolve_domain(domain, PlanningDomain)

    def act(self, states: ArrayLike, rngs: Rngs) -> np.ndarray:
        """One uniform (legal) action per state: int array of shape (B,)."""
        states = check_state_batch(states, self.domain)
        generators = per_episode_rngs(rngs, states.shape[0])
        legal = legal_mask(self.domain, states)
        if legal is not None:  # the k-th legal action, k uniform: one uniform number per state
            if isinstance(generators, np.random.Generator):
                uniform = np.asarray(generators.random(states.shape[0]))
            else:
                uniform = np.array([rng.random() for rng in generators])
            return draw_actions(legal / legal.sum(axis=-1, keepdims=True), uniform)
        if isinstance(generators, np.random.Generator):
            return generators.integers(0, self.domain.n_actions, size=states.shape[0])
        return np.array([rng.integers(0, self.domain.n_actions) for rng in generators], dtype=np.int64)

    def action_probabilities(self, states: ArrayLike) -> np.ndarray:
        """Uniform over the legal actions (all, without ``legal_actions``): shape ``states.shape[:-2] +
        (n_actions,)``. A rollout policy of :class:`~mtfactors.planning.LookaheadPolicy`."""
        states = np.asarray(states, dtype=float)
        legal = legal_mask(self.domain, states, require_one=False)
        shape = states.shape[:-2] + (self.domain.n_actions,)
        if legal is None:
            return np.full(shape, 1.0 / self.domain.n_actions)
        count = legal.sum(axis=-1, keepdims=True)
        return np.where(count > 0, legal / np.maximum(count, 1), 1.0 / self.domain.n_actions)

    def __repr__(self) -> str:
        return "RandomPolicy()"


class GreedyQPolicy:
    """Greedy on a Q-function of the agent factor: the paper's Plain Fitted-Q.

    The action is ``argmax_a Q(x_0, a)`` on the boat factor ``x_0`` alone
    (ties: the lowest index); the objects are ignored.

    Parameters
    ----------
    q_function : FittedQ (fitted)
        Anything with ``q_values(agent_states) -> (..., n_actions)``.
    domain : LakeCrossing, optional
    """

    def __init__(self, q_function: QFunction, domain: PlanningDomain | None = None) -> None:
        self.q_function = check_q_function(q_function)
        self.domain = resolve_domain(domain, PlanningDomain)

    def act(self, states: ArrayLike, rngs: Rngs = None) -> np.ndarray:
        """Greedy (legal) actions, shape (B,); ``rngs`` is accepted and unused."""
        states = check_state_batch(states, self.domain)
        q = self.q_function.q_values(states[:, 0, :])
        legal = legal_mask(self.domain, states)
        if legal is not None:
            q = np.where(legal, q, -np.inf)
        return q.argmax(axis=-1).astype(np.int64)

    def __repr__(self) -> str:
        return "GreedyQPolicy()"


class ZeroQ:
    """The Q-function that is 0 everywhere: the leaf value of a lookahead whose episodes end within its depth (a
    hand of a card game), where no Q-function of the agent alone has a meaning.

    Parameters
    ----------
    n_actions : int
    """

    def __init__(self, n_actions: int) -> None:
        from .._validation import check_int

        self.n_actions = check_int(n_actions, "n_actions", minimum=1)

    def q_values(self, agent_states: ArrayLike) -> np.ndarray:
        """Zeros of shape ``agent_states.shape[:-1] + (n_actions,)``."""
        return np.zeros(np.shape(agent_states)[:-1] + (self.n_actions,))

    def __repr__(self) -> str:
        return f"ZeroQ(n_actions={self.n_actions})"


# ----------------------------------------------------------------- helpers
def per_episode_rngs(rngs: Rngs, batch: int) -> np.random.Generator | list[np.random.Generator]:
    """Validate a policy's ``rngs``: a Generator, or a sequence of ``batch`` Generators.

    An int or None is turned into one Generator. Returns the Generator or a
    list of Generators.
    """
    if rngs is None or isinstance(rngs, (int, np.integer, np.random.Generator)):
        return check_random_state(rngs, "rngs")
    if isinstance(rngs, (str, bytes)):
        raise TypeError(f"rngs must be a numpy.random.Generator or a sequence of them, got {type(rngs).__name__}")
    try:
        generators = list(rngs)
    except TypeError:
        raise TypeError(
            f"rngs must be a numpy.random.Generator or a sequence of them, got {type(rngs).__name__}"
        ) from None
    if len(generators) != batch:
        raise ValueError(f"rngs must hold one Generator per state ({batch}), got {len(generators)}")
    for rng in generators:
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rngs must hold numpy.random.Generator objects, got {type(rng).__name__}")
    return generators


def legal_mask(domain: Any, states: np.ndarray, *, require_one: bool = True) -> np.ndarray | None:
    """The domain's ``legal_actions(states)`` checked (bool, shape ``states.shape[:-2] + (n_actions,)``), or None
    when the domain does not restrict the actions.

    Raises
    ------
    ValueError
        For a wrong shape, or (``require_one``) a state without a legal action.
    """
    method = getattr(domain, "legal_actions", None)
    if not callable(method):
        return None
    n_actions = int(domain.n_actions)
    legal = np.asarray(method(states))
    expected = np.shape(states)[:-2] + (n_actions,)
    if legal.shape != expected or legal.dtype != bool:
        raise ValueError(f"domain.legal_actions must return bools of shape {expected}, got {legal.dtype} of shape "
                         f"{legal.shape}")
    if require_one and not legal.any(axis=-1).all():
        raise ValueError("domain.legal_actions gives a state without a legal action")
    return legal


def draw_actions(probabilities: np.ndarray, uniform: np.ndarray) -> np.ndarray:
    """Actions drawn by the inverse CDF of ``probabilities`` (..., n_actions) at ``uniform`` (...) in [0, 1): the
    first action whose cumulative probability exceeds it (never one of probability 0)."""
    cumulative = np.cumsum(probabilities, axis=-1)
    action = (cumulative <= uniform[..., None] * cumulative[..., -1:]).sum(axis=-1)
    last = probabilities.shape[-1] - 1 - np.argmax(probabilities[..., ::-1] > 0, axis=-1)
    return np.minimum(action, last).astype(np.int64)


def check_q_function(q_function: _T) -> _T:
    if not callable(getattr(q_function, "q_values", None)):
        raise TypeError(
            f"q_function must provide q_values(agent_states) (a fitted FittedQ), got {type(q_function).__name__}"
        )
    return q_function


def check_state_batch(states: ArrayLike, domain: PlanningDomain) -> np.ndarray:
    """``states`` as a float array of shape ``(B, n_factors, D)`` of the domain, else a ValueError naming the shape."""
    states = check_states(states, domain.n_factors, domain.factor_dim)
    if states.ndim != 3:
        raise ValueError(
            f"states must have shape (B, {domain.n_factors}, {domain.factor_dim}), got shape {states.shape}"
        )
    return states
