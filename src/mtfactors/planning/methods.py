"""The paper's five methods as policies (Sec. 5.3-5.4), by name: what a trial of the experiment and
``mtfactors evaluate`` run.

========================  ==========================================================
method                    policy
========================  ==========================================================
``"mt"``, ``"st"``        the lookahead with the learned MT- or ST-factors model
``"true-model"``          the lookahead with the simulator itself (the domain)
``"plain-fqi"``           greedy on the Q-function of the agent alone (Plain Fitted-Q)
``"random"``              uniform random actions
========================  ==========================================================

A domain of opponents to play (``plays_opponents``: the poker population of
Sec. 6.1) has no Q-function of the agent alone: there ``"mt"`` and ``"st"``
are the best response to the learned model of each opponent and
``"true-model"`` the best response to its true strategy
(:class:`~mtfactors.planning.opponents.ResponsePolicy`); ``"plain-fqi"`` does not exist.
"""

from __future__ import annotations

from typing import cast

from ..domain import Domain, Policy, QFunction, TransitionModel
from .lookahead import LookaheadSettings
from .policies import GreedyQPolicy, RandomPolicy

__all__ = ["POLICIES", "make_policy"]

#: The methods, in the paper's order.
POLICIES = ("mt", "st", "plain-fqi", "true-model", "random")


def make_policy(method: str, domain: Domain, *, model: TransitionModel | None = None,
                q_function: QFunction | None = None, lookahead: LookaheadSettings | None = None) -> Policy:
    """The policy of ``method`` on ``domain``.

    Parameters
    ----------
    method : {"mt", "st", "plain-fqi", "true-model", "random"}
    domain : Domain
        The task; the True-Model's lookahead model.
    model : TransitionModel, optional
        The learned model of ``"mt"`` / ``"st"``.
    q_function : QFunction, optional
        The Q-function of the agent alone (every method but ``"random"``).
    lookahead : LookaheadSettings, optional
        The lookahead of ``"mt"``, ``"st"`` and ``"true-model"`` (the paper's by default).

    Raises
    ------
    ValueError
        For an unknown method, or one whose model or Q-function is missing.
    """
    if method not in POLICIES:
        raise ValueError(f"method must be one of {POLICIES}, got {method!r}")
    if method == "random":
        return RandomPolicy(domain)
    if getattr(domain, "plays_opponents", False):
        from .opponents import ResponsePolicy

        if method == "plain-fqi":
            raise ValueError("method 'plain-fqi' needs a Q-function of the agent alone, which a domain of opponents "
                             "to play has not; use 'mt', 'st', 'true-model' or 'random'")
        if method == "true-model":
            return ResponsePolicy(domain)
        if model is None:
            raise ValueError(f"method {method!r} needs its learned model")
        return ResponsePolicy(domain, model)
    if q_function is None:
        raise ValueError(f"method {method!r} needs a q_function")
    if method == "plain-fqi":
        return GreedyQPolicy(q_function, domain=domain)
    if method == "true-model":
        model = cast(TransitionModel, domain)  # the simulator is its own model (the True-Model)
    if model is None:
        raise ValueError(f"method {method!r} needs its learned model")
    return (LookaheadSettings() if lookahead is None else lookahead).build(model, q_function, domain)
