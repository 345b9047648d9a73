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

import functools
from typing import Any

import numpy as np

from .._validation import check_int
from .poker_solvers import best_response, expected_value

__all__ = ["HiddenCardPosterior", "ResponsePolicy", "StrategyPolicy", "induced_strategy", "model_strategies", "respond",
           "true_strategy", "value_against"]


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
    opponent, partner = _check(domain, opponent, partner)
    return _infoset_states(domain, opponent, partner)


def _infoset_states(domain: Any, player: int, partner: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`infoset_states` for any ``player`` (the agent too); the partner's card is a card left in the deck."""
    from ..envs.poker import CARD, NODE, PUBLIC

    game = domain.game
    codes = np.flatnonzero(game.infoset_exists)
    seat = game.infoset_player[codes]
    seat_0 = np.where(seat == 0, player, partner)
    seat_1 = np.where(seat == 0, partner, player)
    states = domain.tables(seat_0, seat_1, np.random.default_rng(0))
    rows = np.arange(codes.size)
    for factor in (seat_0, seat_1):
        states[rows, factor, NODE] = game.infoset_node[codes]
        states[rows, factor, PUBLIC] = game.infoset_public[codes]
    rank = game.infoset_rank[codes]
    states[rows, player, CARD] = rank
    left = _ranks_left(game, rank, game.infoset_public[codes])
    states[rows, partner, CARD] = np.argmax(left > 0, axis=-1)  # the lowest rank left
    return codes, states


def _ranks_left(game: Any, rank: np.ndarray, public: np.ndarray) -> np.ndarray:
    """The copies of each rank left in the deck (..., 3) for a player holding ``rank`` with ``public`` shown (the
    public rank + 1, 0 for none): what the other player may hold."""
    ranks = np.arange(3)
    taken = (np.asarray(rank)[..., None] == ranks).astype(np.int64) + (np.asarray(public)[..., None] - 1 == ranks)
    return np.clip(game.deck_size // 3 - taken, 0, None)


def true_strategy(domain: Any, opponent: int, partner: int = 0) -> np.ndarray:
    """The opponent's true behaviour strategy facing ``partner``: shape (n_infosets, 3)."""
    opponent, partner = _check(domain, opponent, partner)
    return np.array(domain.strategies[opponent, domain.object_types[partner]])


def _type_tables(model: Any, domain: Any, opponent: int, partner: int) -> tuple[np.ndarray, np.ndarray]:
    """One strategy per distinct type of ``opponent`` among the model's stored type samples, and the index of each
    sample's: ``(strategies (K, n_infosets, 3), of_sample (n_type_samples,))``. The simulator itself (the
    True-Model) gives the opponent's true strategy."""
    if hasattr(model, "strategies") and hasattr(model, "game"):
        return true_strategy(model, opponent, partner)[None], np.zeros(1, dtype=np.int64)
    codes, states = infoset_states(domain, opponent, partner)
    actions = np.ones(codes.size, dtype=np.int64)  # the no-op: only the opponent acts
    assignments = getattr(model, "assignments_", None)
    if assignments is None:
        samples, of_sample = [None], np.zeros(1, dtype=np.int64)
    else:
        _, first, of_sample = np.unique(np.asarray(assignments)[:, opponent - 1], return_index=True,
                                        return_inverse=True)
        samples = first.tolist()
    n = domain.strategies.shape[2]
    out = np.zeros((len(samples), n, 3))
    for index, sample in enumerate(samples):
        proba = model.predict_proba(states, actions, type_sample=0 if sample is None else sample)
        table = proba[np.arange(codes.size), opponent, 0, :3]
        legal = domain.game.infoset_legal[codes]
        table = np.where(legal, table, 0.0)
        out[index, codes] = table / np.maximum(table.sum(-1, keepdims=True), 1e-300)
    return out, np.asarray(of_sample, dtype=np.int64).reshape(-1)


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
    strategies, of_sample = _type_tables(model, domain, opponent, partner)
    counts = np.bincount(of_sample, minlength=strategies.shape[0])
    return strategies, counts / counts.sum()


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


def induced_strategy(policy: Any, domain: Any, opponent: int, n_draws: int = 1,
                     random_state: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """The behaviour strategy a policy plays against ``opponent``: at each of the agent's information sets (from
    either seat), the frequencies of its actions over ``n_draws`` calls (each state its own Generator).

    For a policy that reads only the agent's view (its card, the public card, the betting, who the opponent is:
    a lookahead whose rollouts draw the hidden card, :class:`StrategyPolicy`), :func:`value_against` of this
    strategy is an unbiased estimate of the policy's chips per hand against the opponent's true strategy, with
    no noise of the deal or of the opponent's play: the value is a product of the agent's independent action
    frequencies along each history.

    Returns
    -------
    (seat 0's, seat 1's) strategies of shape (n_infosets, 3), as :func:`respond`'s
    """
    from .._validation import check_random_state

    opponent, _ = _check(domain, opponent, 0)
    n_draws = check_int(n_draws, "n_draws", minimum=1)
    rng = check_random_state(random_state)
    codes, states = _infoset_states(domain, 0, opponent)
    seeds = rng.integers(2**63 - 1, size=(n_draws, codes.size))
    counts = np.zeros((codes.size, 3))
    for draw in range(n_draws):
        actions = np.asarray(policy.act(states, [np.random.default_rng(int(seed)) for seed in seeds[draw]]))
        counts[np.arange(codes.size), actions] += 1.0
    out = np.zeros((domain.strategies.shape[2], 3))
    out[codes] = counts / n_draws
    player = domain.game.infoset_player[:, None]  # -1 where a code does not occur
    return np.where(player == 0, out, 0.0), np.where(player == 1, out, 0.0)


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

    def action_probabilities(self, states: np.ndarray) -> np.ndarray:
        """The agent's action distribution in each state, shape ``states.shape[:-2] + (3,)``: its strategy at its
        information set at its turn (uniform over the legal actions where the strategy gives them no weight),
        else the no-op. A stochastic policy a lookahead's rollouts can follow (``rollout_policy``)."""
        from .._validation import check_states
        from ..envs.poker import NODE, SEAT

        given = check_states(states, self.domain.n_factors, self.domain.factor_dim)
        flat = given.reshape(-1, self.domain.n_factors, self.domain.factor_dim)
        legal = self.domain.legal_actions(flat)
        agent = flat[:, 0]
        node = agent[:, NODE].astype(np.int64)
        mine = (legal[:, 0] | legal[:, 2]) & (node < self.domain.game.n_nodes)  # more than the no-op is legal
        out = np.zeros(legal.shape)
        out[:, 1] = 1.0
        if mine.any():
            infoset = self.domain.context_map.encode(agent[mine][:, None], np.ones(int(mine.sum()), dtype=np.int64))
            seat = agent[mine, SEAT].astype(np.int64)
            table = np.where(seat[:, None] == 0, self.strategies[0][infoset], self.strategies[1][infoset])
            table = np.where(legal[mine], table, 0.0)
            table = np.where(table.sum(-1, keepdims=True) > 0, table, legal[mine].astype(float))
            out[mine] = table / table.sum(-1, keepdims=True)
        return out.reshape(given.shape[:-2] + (3,))

    def act(self, states: np.ndarray, rngs: Any) -> np.ndarray:
        """Actions of shape (B,) for states (B, n_factors, 6); one uniform number per state from its Generator."""
        from .policies import check_state_batch, draw_actions, per_episode_rngs

        states = check_state_batch(states, self.domain)
        generators = per_episode_rngs(rngs, states.shape[0])
        if isinstance(generators, np.random.Generator):
            uniform = np.asarray(generators.random(states.shape[0]))
        else:
            uniform = np.array([rng.random() for rng in generators])
        return draw_actions(self.action_probabilities(states), uniform)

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


@functools.lru_cache(maxsize=8)
def _paths(game: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The betting path to every decision node: ``(nodes, actions, valid)`` of shape (n_nodes, L), the node of
    each earlier decision of the hand and the action taken there, root first (``valid`` False beyond the path)."""
    parent: dict[int, tuple[int, int] | None] = {0: None}
    frontier = [0]
    while frontier:
        node = frontier.pop()
        for action in range(3):
            child = int(game.node_children[node, action])
            if 0 <= child < game.n_nodes and child not in parent:
                parent[child] = (node, action)
                frontier.append(child)
    paths = []
    for node in range(game.n_nodes):
        steps = []
        step = parent.get(node)
        while step is not None:
            steps.append(step)
            step = parent.get(step[0])
        paths.append(steps[::-1])
    length = max(1, max(len(path) for path in paths))
    nodes = np.zeros((game.n_nodes, length), dtype=np.int64)
    actions = np.zeros((game.n_nodes, length), dtype=np.int64)
    valid = np.zeros((game.n_nodes, length), dtype=bool)
    for index, path in enumerate(paths):
        for j, (node, action) in enumerate(path):
            nodes[index, j], actions[index, j], valid[index, j] = node, action, True
    return nodes, actions, valid


class HiddenCardPosterior:
    """The posterior of the opponent's hidden card, jointly with the model's stored type sample, given what the
    agent has seen of the hand: what the lookahead's rollouts draw instead of reading the card
    (``LookaheadPolicy(..., hidden_posterior=HiddenCardPosterior(domain, model))``; ``hidden_entries``).

    For the agent seated against opponent ``o`` with its own card ``a``, the public card and the betting so far
    ``h``, stored type sample ``s`` and card ``c``::

        P(s, c | h) ∝ P(s) · P(c | a, public) · prod_j sigma_{o,s}(c, public_j, node_j)[action_j]

    ``P(s)`` uniform over the model's stored samples (the posterior given the training data), ``P(c | a,
    public)`` the copies of rank ``c`` left in the deck, and the product over the opponent's earlier decisions
    of the hand (its information set with card ``c``, the public card at that round, and its action there) of
    the model's strategy of the opponent in type sample ``s`` facing the agent. This is the Bayesian best
    response's posterior (:func:`respond`), so the lookahead and the exact response plan on the same belief.

    Parameters
    ----------
    domain : PopulationPoker
    model : fitted ST- or MT-factors, or the simulator (the True-Model: the opponents' true strategies)
    """

    def __init__(self, domain: Any, model: Any) -> None:
        if not hasattr(domain, "game") or not hasattr(domain, "strategies"):
            raise TypeError(f"domain must be a PopulationPoker, got {type(domain).__name__}")
        self.domain, self.model = domain, model
        self.n_type_samples = int(getattr(model, "n_type_samples", 1))
        n_infosets = domain.strategies.shape[2]
        tables = np.zeros((domain.n_factors, self.n_type_samples, n_infosets, 3))
        for opponent in range(1, domain.n_factors):
            strategies, of_sample = _type_tables(model, domain, opponent, 0)
            tables[opponent] = strategies[np.broadcast_to(of_sample, (self.n_type_samples,))]
        self.tables = tables  # (n_factors, n_type_samples, n_infosets, 3)

    def probabilities(self, states: np.ndarray) -> np.ndarray:
        """The joint posterior ``P(s, c | h)`` of each state: shape (B, n_type_samples, 3), summing to 1 over the
        last two axes; where the agent is not in a live hand, uniform over the samples and the prior over the
        cards. ``states`` of shape (B, n_factors, 6), the agent's view (the opponent's card is never read)."""
        from ..envs.poker import CARD, NODE, PARTNER, PUBLIC, SEAT

        game = self.domain.game
        agent = states[:, 0]
        opponent = np.maximum(agent[:, PARTNER].astype(np.int64) - 1, 0)
        node = agent[:, NODE].astype(np.int64)
        live = (agent[:, PARTNER] > 0) & (node < game.n_nodes)
        node = np.where(live, node, 0)
        public = agent[:, PUBLIC].astype(np.int64)
        left = _ranks_left(game, agent[:, CARD].astype(np.int64), public).astype(float)  # (B, 3)
        nodes, taken, valid = (array[node] for array in _paths(game))  # (B, L)
        theirs = valid & (game.node_player[nodes] != agent[:, SEAT, None].astype(np.int64))
        # the opponent's information set at each earlier decision with each card (the public card shown in round 2)
        infoset = game.infosets(nodes[..., None], np.arange(3), None if game.name == "kuhn"
                                else np.clip(public - 1, -1, 2)[:, None, None])  # (B, L, 3)
        samples = np.arange(self.n_type_samples)
        chance = self.tables[opponent[:, None, None, None], samples[None, :, None, None], infoset[:, None],
                             taken[:, None, :, None]]  # (B, S, L, 3)
        likelihood = np.where(theirs[:, None, :, None], chance, 1.0).prod(axis=2)  # (B, S, 3)
        joint = left[:, None, :] * np.where(live[:, None, None], likelihood, 1.0)
        total = joint.sum(axis=(1, 2), keepdims=True)
        prior = np.broadcast_to(left[:, None, :], joint.shape)
        joint = np.where(total > 0, joint, prior)  # a history the model gives probability 0: the prior
        return joint / joint.sum(axis=(1, 2), keepdims=True)

    def sample(self, states: np.ndarray, uniform: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """States with the opponent's card drawn from the posterior, and the type samples drawn with it.

        Parameters
        ----------
        states : array of shape (B, n_factors, 6)
        uniform : array of shape (B, ...) in [0, 1)
            One number per draw (the lookahead: (B, n_actions, n_rollouts)), by the inverse CDF.

        Returns
        -------
        states : ndarray of shape ``uniform.shape + (n_factors, 6)``
        type_sample : int ndarray of shape ``uniform.shape``, or None for a model without type samples
        """
        from ..envs.poker import CARD, PARTNER
        from .policies import draw_actions

        states = np.asarray(states, dtype=float)
        uniform = np.asarray(uniform, dtype=float)
        batch = states.shape[0]
        flat = self.probabilities(states).reshape(batch, -1)  # (B, S * 3)
        extra = uniform.ndim - 1
        index = draw_actions(flat.reshape((batch,) + (1,) * extra + flat.shape[1:]), uniform)
        out = np.array(np.broadcast_to(states.reshape((batch,) + (1,) * extra + states.shape[1:]),
                                       uniform.shape + states.shape[1:]))
        opponent = states[:, 0, PARTNER].astype(np.int64) - 1
        seated = opponent > 0
        rows = np.nonzero(np.broadcast_to(seated.reshape((batch,) + (1,) * extra), uniform.shape))
        out[rows + (opponent[rows[0]], np.full(rows[0].shape, CARD))] = index[rows] % 3
        type_sample = index // 3 if self.n_type_samples > 1 else None
        return out, type_sample

    def __repr__(self) -> str:
        return f"HiddenCardPosterior(model={type(self.model).__name__}, n_type_samples={self.n_type_samples})"
