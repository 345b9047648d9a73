"""Policies of the experiment (Sec. 5.3): Random and Plain Fitted-Q.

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

:class:`~mtfactors.planning.LookaheadPolicy` (the model-based policy and
True-Model) lives in :mod:`mtfactors.planning.lookahead`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TypeAlias, TypeVar

import numpy as np
from numpy.typing import ArrayLike

from .._validation import check_random_state, check_states
from ..domain import PlanningDomain, QFunction
from ..envs import resolve_domain

#: A policy's randomness: one Generator for the batch, one per episode, or an int / None for a new Generator.
Rngs: TypeAlias = "np.random.Generator | Sequence[np.random.Generator] | int | None"

_T = TypeVar("_T")


class RandomPolicy:
    """Uniform random actions (the paper's Random baseline).

    Parameters
    ----------
    domain : LakeCrossing, optional
        Gives ``n_actions``, ``n_factors`` and ``factor_dim``; the paper's lake
        by default.
    """

    def __init__(self, domain: PlanningDomain | None = None) -> None:
        self.domain = resolve_domain(domain, PlanningDomain)

    def act(self, states: ArrayLike, rngs: Rngs) -> np.ndarray:
        """One uniform action per state: int array of shape (B,)."""
        states = check_state_batch(states, self.domain)
        generators = per_episode_rngs(rngs, states.shape[0])
        if isinstance(generators, np.random.Generator):
            return generators.integers(0, self.domain.n_actions, size=states.shape[0])
        return np.array([rng.integers(0, self.domain.n_actions) for rng in generators], dtype=np.int64)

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
        """Greedy actions, shape (B,); ``rngs`` is accepted and unused."""
        states = check_state_batch(states, self.domain)
        return self.q_function.q_values(states[:, 0, :]).argmax(axis=-1).astype(np.int64)

    def __repr__(self) -> str:
        return "GreedyQPolicy()"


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
