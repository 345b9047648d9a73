"""Playing a population of poker opponents with a learned model: the model's strategy of an opponent, the exact
(Bayesian) best response to it, and its value against the opponent's true strategy.

The planner of :class:`~mtfactors.envs.poker.PopulationPoker`: a fitted ST- or MT-factors model gives, at every
information set of an opponent facing a partner (the agent by default), the distribution of its action
(``predict_proba``); MT-factors one per type the opponent may be (its stored type samples, weighted by how
often each type was drawn). The best response to that mixture (:func:`~mtfactors.planning.poker_solvers.best_response`)
is Bayes' Bluff's Bayesian best response: at each of the agent's information sets the posterior over the
opponent's type and hidden card follows from what the agent has seen of the hand. Its value against the
opponent's *true* strategy is exact (every deal and history enumerated), so no evaluation noise enters the
comparisons of models.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._validation import check_int
from .poker_solvers import best_response, expected_value

__all__ = ["ResponsePolicy", "StrategyPolicy", "model_strategies", "respond", "true_strategy", "value_against"]


def _check(domain: Any, opponent: Any, partner: Any) -> tuple[int, int]:
    if not hasattr(domain, "game") or not hasattr(domain, "strategies"):
        raise TypeError(f"domain must be a PopulationPoker, got {type(domain).__name__}")
    opponent = check_int(opponent, "opponent", minimum=1, maximum=domain.n_factors - 1)
    partner = check_int(partner, "partner", minimum=0, maximum=domain.n_factors - 1)
    if partner == opponent:
        raise ValueError(f"partner must be another factor than opponent ({opponent})")
    return opponent, partner


def infoset_states(domain: Any, opponent: int, partner: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A state at every information set of ``opponent`` facing ``partner``: the opponent seated where the set's
    player sits, to act at its node, with its card and the public card. Returns ``(codes, states)``: the
    information-set codes (n,) and the states (n, n_factors, 6)."""
    from ..envs.poker import CARD, NODE, PUBLIC

    opponent, partner = _check(domain, opponent, partner)
    game = domain.game
    codes = np.flatnonzero(game.infoset_exists)
    seat = game.infoset_player[codes]
    seat_0 = np.where(seat == 0, opponent, partner)
    seat_1 = np.where(seat == 0, partner, opponent)
    states = domain.tables(seat_0, seat_1, np.random.default_rng(0))
    rows = np.arange(codes.size)
    for factor in (seat_0, seat_1):
        states[rows, factor, NODE] = game.infoset_node[codes]
        states[rows, factor, PUBLIC] = game.infoset_public[codes]
    states[rows, opponent, CARD] = game.infoset_rank[codes]
    return codes, states


def true_strategy(domain: Any, opponent: int, partner: int = 0) -> np.ndarray:
    """The opponent's true behaviour strategy facing ``partner``: shape (n_infosets, 3)."""
    opponent, partner = _check(domain, opponent, partner)
    return np.array(domain.strategies[opponent, domain.object_types[partner]])


def model_strategies(model: Any, domain: Any, opponent: int, partner: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The strategies a fitted model gives ``opponent`` facing ``partner``, and their weights.

    Returns
    -------
    strategies : ndarray of shape (K, n_infosets, 3)
        One per type the opponent has among the model's stored type samples (MT-factors), or one (ST-factors).
    weights : ndarray of shape (K,)
        How often each was drawn (summing to 1).
    """
    opponent, partner = _check(domain, opponent, partner)
    codes, states = infoset_states(domain, opponent, partner)
    actions = np.ones(codes.size, dtype=np.int64)  # the no-op: only the opponent acts
    assignments = getattr(model, "assignments_", None)
    if assignments is None:
        samples, weights = [None], np.ones(1)
    else:
        types, first, counts = np.unique(np.asarray(assignments)[:, opponent - 1], return_index=True,
                                         return_counts=True)
        samples, weights = first.tolist(), counts / counts.sum()
    n = domain.strategies.shape[2]
    out = np.zeros((len(samples), n, 3))
    for index, sample in enumerate(samples):
        proba = model.predict_proba(states, actions, type_sample=0 if sample is None else sample)
        table = proba[np.arange(codes.size), opponent, 0, :3]
        legal = domain.game.infoset_legal[codes]
        table = np.where(legal, table, 0.0)
        out[index, codes] = table / np.maximum(table.sum(-1, keepdims=True), 1e-300)
    return out, np.asarray(weights, dtype=float)


def respond(domain: Any, strategies: np.ndarray, weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The agent's best responses to an opponent of these strategies, from either seat: (seat 0's, seat 1's)."""
    game = domain.game
    return best_response(game, 0, strategies, weights)[0], best_response(game, 1, strategies, weights)[0]


def value_against(domain: Any, agent: tuple[np.ndarray, np.ndarray], opponent: int, partner: int = 0) -> float:
    """The agent's exact chips per hand against ``opponent``'s true strategy, the seats alternating (the mean of
    its value from seat 0 and from seat 1)."""
    truth = true_strategy(domain, opponent, partner)
    game = domain.game
    return 0.5 * (expected_value(game, agent[0], truth) - expected_value(game, truth, agent[1]))


class StrategyPolicy:
    """The agent playing behaviour strategies at a poker table (a :class:`~mtfactors.domain.Policy`): at its
    turn, the action drawn from its strategy at its information set (its card, the public card, the node);
    otherwise the no-op. It reads the agent's own numbers only, never the opponent's card (``hidden_entries``).

    Parameters
    ----------
    domain : PopulationPoker
    strategies : pair of arrays of shape (n_infosets, 3)
        The agent's strategy when it sits at seat 0 and at seat 1 (e.g. :func:`respond`'s).
    """

    def __init__(self, domain: Any, strategies: tuple[np.ndarray, np.ndarray]) -> None:
        if not hasattr(domain, "game") or not hasattr(domain, "context_map"):
            raise TypeError(f"domain must be a PopulationPoker, got {type(domain).__name__}")
        self.domain = domain
        tables = [np.asarray(table, dtype=float) for table in strategies]
        shape = (domain.strategies.shape[2], 3)
        if len(tables) != 2 or any(table.shape != shape for table in tables):
            raise ValueError(f"strategies must be two arrays of shape {shape} (the agent at seat 0, at seat 1)")
        self.strategies = tables

    def act(self, states: np.ndarray, rngs: Any) -> np.ndarray:
        """Actions of shape (B,) for states (B, n_factors, 6); one uniform number per state from its Generator."""
        from ..envs.poker import NODE, SEAT
        from .policies import check_state_batch, draw_actions, per_episode_rngs

        states = check_state_batch(states, self.domain)
        generators = per_episode_rngs(rngs, states.shape[0])
        if isinstance(generators, np.random.Generator):
            uniform = np.asarray(generators.random(states.shape[0]))
        else:
            uniform = np.array([rng.random() for rng in generators])
        legal = self.domain.legal_actions(states)
        agent = states[:, 0]
        node = agent[:, NODE].astype(np.int64)
        mine = legal[:, 0] | legal[:, 2]  # the agent's turn: more than the no-op is legal
        mine &= node < self.domain.game.n_nodes
        out = np.full(states.shape[0], 1, dtype=np.int64)
        if mine.any():
            infoset = self.domain.context_map.encode(agent[mine][:, None], np.ones(int(mine.sum()), dtype=np.int64))
            seat = agent[mine, SEAT].astype(np.int64)
            table = np.where(seat[:, None] == 0, self.strategies[0][infoset], self.strategies[1][infoset])
            table = np.where(legal[mine], table, 0.0)
            table = np.where(table.sum(-1, keepdims=True) > 0, table, legal[mine].astype(float))
            out[mine] = draw_actions(table, uniform[mine])
        return out

    def __repr__(self) -> str:
        return "StrategyPolicy()"


class ResponsePolicy:
    """The agent's best response to a model of every opponent, looked up by the opponent at its table: the planner
    of ``mtfactors evaluate`` on a population of opponents (``make_policy``).

    Parameters
    ----------
    domain : PopulationPoker
    model : fitted ST- or MT-factors, optional
        The learned model; None: the best response to each opponent's true strategy (the True-Model).
    """

    def __init__(self, domain: Any, model: Any = None) -> None:
        if not hasattr(domain, "game") or not hasattr(domain, "strategies"):
            raise TypeError(f"domain must be a PopulationPoker, got {type(domain).__name__}")
        self.domain, self.model = domain, model
        self.responses: dict[int, StrategyPolicy] = {}
        for opponent in range(1, domain.n_factors):
            if model is None:
                response = respond(domain, true_strategy(domain, opponent)[None])
            else:
                response = respond(domain, *model_strategies(model, domain, opponent))
            self.responses[opponent] = StrategyPolicy(domain, response)

    def act(self, states: np.ndarray, rngs: Any) -> np.ndarray:
        """Actions of shape (B,): each state's by the response to the opponent at the agent's table."""
        from ..envs.poker import PARTNER
        from .policies import check_state_batch, per_episode_rngs

        states = check_state_batch(states, self.domain)
        generators = per_episode_rngs(rngs, states.shape[0])
        partner = states[:, 0, PARTNER].astype(np.int64) - 1
        out = np.full(states.shape[0], 1, dtype=np.int64)
        for opponent in np.unique(partner[partner > 0]).tolist():
            rows = np.flatnonzero(partner == opponent)
            streams = generators if isinstance(generators, np.random.Generator) else [generators[i] for i in rows]
            out[rows] = self.responses[opponent].act(states[rows], streams)
        return out

    def __repr__(self) -> str:
        return f"ResponsePolicy(model={type(self.model).__name__ if self.model is not None else 'the true strategies'})"
