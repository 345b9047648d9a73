"""A population of poker opponents (Sec. 6.1 of the paper): Kuhn poker or Leduc Hold'em against 40 opponents of
4 hidden styles, batched, as an object-factored domain.

The paper's own application: "modelling the strategy of opponents in games
where players adjust their policies depending on their opponent type".
Every opponent is an object whose next action is a discrete (categorical)
number of its factor; it depends on its own style and on its partner's
(the chatters' argument, ``P(x'_f | x_f, x_f', beta_{c_f, c_f'})``). The
cards, the pot and the betting are set by the rules (:mod:`mtfactors.envs.poker_rules`)
and by chance: known numbers, never learned. :class:`PopulationPoker` is
the whole domain; the exact solvers of the game are
:mod:`mtfactors.planning.poker_solvers`.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.special import ndtr

from .._validation import (
    check_actions,
    check_batch_shape,
    check_bool,
    check_choice,
    check_float,
    check_int,
    check_int_tuple,
    check_random_state,
    check_states,
    config_fields,
)
from .poker_rules import CALL, GAMES, PokerGame, n_infosets

__all__ = ["KuhnPopulation", "PokerContexts", "PopulationPoker", "STYLES", "equilibrium_strategy"]

#: The opponents' styles, in type order 1..4.
STYLES = ("rock", "maniac", "calling station", "near-equilibrium")
#: The numbers of a factor.
PARTNER, SEAT, CARD, PUBLIC, NODE, ACTION = range(6)


@functools.lru_cache(maxsize=4)
def equilibrium_strategy(game: str) -> np.ndarray:
    """An equilibrium of ``game`` by CFR (both seats' strategies in one array, every information set belonging
    to one seat), computed once per process; read-only."""
    from ..planning.poker_solvers import cfr

    seat_0, seat_1 = cfr(PokerGame(game), 300 if game == "leduc" else 200)
    out = np.asarray(seat_0 + seat_1, dtype=float)
    out.flags.writeable = False
    return out


class PokerContexts:
    """The context of an opponent's learned row: its information set (own card, public card, betting node).

    The partner contributes its type only (through the model's type tuple), not its numbers: the context is
    the same for a row alone and with its partner, and the prefix projection is the identity. A
    :class:`~mtfactors.models.ContextMap` in all but the base class (the domain's ``context_map``).
    """

    def __init__(self, game: PokerGame, n_actions: int = 3) -> None:
        self.game = game
        self.n_actions = int(n_actions)
        self.size = n_infosets(game)

    def n_contexts(self, length: int) -> int:
        return self.size

    def encode(self, x_h: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """The information-set code of the factor's view (x_h (R, length, D) -> (R,)); a factor that is not to
        act (there, only the actor has a row) is coded at node 0."""
        x = x_h[:, 0]
        node = x[:, NODE].astype(np.int64)
        node = np.where(node < self.game.n_nodes, node, 0)
        public = x[:, PUBLIC].astype(np.int64)  # public rank + 1, 0 for none
        return (x[:, CARD].astype(np.int64) * 4 + public) * self.game.n_nodes + node

    def project(self, length: int, prefix_length: int) -> np.ndarray:
        return np.arange(self.size)

    def describe(self) -> dict[str, Any]:
        return {"n_contexts": [self.size] * 3, "game": self.game.name}


class PopulationPoker:
    """
    A population of poker opponents: the agent plays one hand at a time against one of them.

    ## Description

    Factor 0 is the agent; factors ``1..F`` are opponents (``F = sum(n_objects_per_style)``, 10 of each of the
    4 styles by default, in an order shuffled by ``shuffle_seed``; ``object_types`` holds their styles 1..4).
    A state is one table: two seated players (the agent and an opponent, or two opponents whose hand is
    observed), their private cards, the public card once dealt, and the betting node. One step is one action
    at the table, the acting player's: the agent's action when it is to act (else its only legal action is the
    no-op, check/call), else the opponent's, drawn from its strategy. The hand ends at a fold or the showdown:
    the episode.

    | Style (type)          | Behaviour                                                                   |
    |-----------------------|-----------------------------------------------------------------------------|
    | 1 rock                | tight-passive: raises only strong hands, folds weak ones to a bet          |
    | 2 maniac              | bets and raises about 80% of the time, almost never folds                  |
    | 3 calling station     | checks and calls, rarely raises, rarely folds                               |
    | 4 near-equilibrium    | the game's equilibrium strategy (CFR), slightly flattened                   |

    *Partner effects* (``partner_effects=True``): a maniac bluffs more against a rock (its raise logit +1 with
    a weak hand), a rock folds more against a maniac (its fold logit +1); the agent counts as a neutral partner.
    *Individuals*: each opponent's table, per partner style and information set, is its style's drawn from a
    Dirichlet of concentration ``concentration`` (30) centred on it (seed ``individual_seed``): members of a
    style are similar, not equal.

    ## Action Space

    3 discrete actions: 0 fold, 1 check/call, 2 bet/raise (the game's, :mod:`~mtfactors.envs.poker_rules`).
    :meth:`legal_actions` gives the legal ones; an illegal action of the agent is taken as check/call (always
    legal), so that uniform data can be drawn. ``action_table`` is ``[[-1], [0], [1]]`` (for the Gaussian
    features only; unused here).

    ## State of a factor

    | Col | Number                                         | Kind (``entry_kinds``)            |
    |-----|------------------------------------------------|-----------------------------------|
    | 0   | partner + 1 (0: not seated)                    | known (matchmaking)               |
    | 1   | seat: 0 acts first, 1 second (0 if not seated) | known                             |
    | 2   | private card rank (J 0, Q 1, K 2)              | known (dealt); hidden from others |
    | 3   | public card rank + 1 (0: none yet)             | known (chance)                    |
    | 4   | betting node (a terminal code at the hand end) | known (rules)                     |
    | 5   | the factor's last action                       | categorical, 3 values (learned)   |

    ``hidden_entries = (2,)``: an opponent's card is not the agent's to see (policies must not read it; a
    lookahead draws it from :class:`~mtfactors.planning.opponents.HiddenCardPosterior`).
    ``g_f(s) = (f, partner)`` for the opponent to act; every other row has no learned model (-1): the rules
    and the agent's action move them (:meth:`complete`). The context of a learned row is the actor's
    information set (:class:`PokerContexts`).

    ## Rewards

    The agent's chips won at the end of the hand (antes included, zero-sum), 0 before; ``gamma`` 1.

    ## Starting State

    :meth:`sample_initial`: the agent against a uniform opponent, in a uniform seat, a fresh deal, at the
    first node.

    ## Episode End

    Termination: the hand ends (``terminal``); ``at_goal``: the agent won chips.

    Parameters
    ----------
    game : {"leduc", "kuhn"}, default "leduc"
    n_objects_per_style : tuple of int, default (10, 10, 10, 10)
    partner_effects : bool, default True
    concentration : float or None, default 30.0
        Of the individuals' Dirichlet around their style; None makes every member its style.
    individual_seed, shuffle_seed : int, default 0
    partner_in_rows : bool, default True
        ``g_f(s) = (f, partner)`` for the opponent to act (the models see its partner's type: the paper's
        chatters); False: ``(f,)``, a partner-agnostic model of each opponent (the comparison of E2b). The
        true strategies depend on the partner's style either way.
    max_steps : int
        The longest hand (Leduc 8 actions, Kuhn 3).
    """

    factor_dim = 6
    max_dependencies = 2
    n_actions = 3
    n_type_samples = 1
    gamma = 1.0
    entry_kinds: tuple[Any, ...] = ("known", "known", "known", "known", "known", ("categorical", 3))
    hidden_entries = (CARD,)
    #: The planner is the best response to a model of each opponent (``mtfactors.planning.make_policy``), not a
    #: lookahead on a Q-function of the agent alone.
    plays_opponents = True
    bonus_weights: Mapping[str, float] = MappingProxyType({"count": 0.05, "variance": 1.0})

    def __init__(self, game: str = "leduc", n_objects_per_style: Sequence[int] = (10, 10, 10, 10), *,
                 partner_effects: bool = True, concentration: float | None = 30.0, individual_seed: int = 0,
                 shuffle_seed: int = 0, partner_in_rows: bool = True) -> None:
        self.game_name = check_choice(game, "game", GAMES)
        counts = check_int_tuple(n_objects_per_style, "n_objects_per_style")
        if len(counts) != len(STYLES) or min(counts) < 0 or sum(counts) < 2:
            raise ValueError(f"n_objects_per_style must be {len(STYLES)} non-negative ints with at least two "
                             f"opponents, got {n_objects_per_style!r}")
        self.n_objects_per_style = counts
        self.partner_effects = check_bool(partner_effects, "partner_effects")
        self.partner_in_rows = check_bool(partner_in_rows, "partner_in_rows")
        self.concentration = (None if concentration is None
                              else check_float(concentration, "concentration", minimum=0.0, strict_minimum=True))
        self.individual_seed = check_int(individual_seed, "individual_seed", minimum=0)
        self.shuffle_seed = check_int(shuffle_seed, "shuffle_seed", minimum=0)
        self.game = PokerGame(self.game_name)
        self.max_steps = 3 if self.game_name == "kuhn" else 8
        types = np.random.default_rng(self.shuffle_seed).permutation(np.repeat(np.arange(1, 5), counts))
        self.object_types = np.r_[0, types].astype(np.int64)
        self.n_factors = int(self.object_types.size)
        self.n_types = len(STYLES)
        self.action_table = np.array([[-1.0], [0.0], [1.0]])
        self.state_scale = np.array([float(self.n_factors), 1.0, 2.0, 3.0, float(self.game.n_codes), 2.0])
        self.action_scale = np.array([1.0])
        self.state_low = np.zeros(self.factor_dim)
        self.state_high = self.state_scale.copy()
        self.context_map = PokerContexts(self.game)
        self.style_strategies = self._style_strategies()
        self.strategies = self._individuals()

    # ------------------------------------------------------------------ config
    def to_config(self) -> dict[str, Any]:
        """JSON-ready description (``domain: "poker"``), rebuilt by :meth:`from_config`."""
        return {"domain": "poker", "game": self.game_name, "n_objects_per_style": list(self.n_objects_per_style),
                "partner_effects": self.partner_effects, "concentration": self.concentration,
                "individual_seed": self.individual_seed, "shuffle_seed": self.shuffle_seed,
                "partner_in_rows": self.partner_in_rows}

    @classmethod
    def from_config(cls, config: Any) -> PopulationPoker:
        fields = config_fields(config, "poker", set(cls(game="kuhn").to_config()) - {"domain"})
        return cls(**fields)

    def __repr__(self) -> str:
        return f"PopulationPoker(game={self.game_name!r}, n_factors={self.n_factors})"

    # -------------------------------------------------------------- strategies
    def _style_strategies(self) -> np.ndarray:
        """``table[style, partner style, infoset, action]``: each style's strategy against each partner style
        (0: the agent, neutral), softmax of logits over the legal actions."""
        game = self.game
        n = n_infosets(game)
        legal = game.infoset_legal
        rank = game.infoset_rank.astype(float)
        public = game.infoset_public
        pair = (public > 0) & (public - 1 == game.infoset_rank)
        strength = np.where(pair, 1.0, rank / 2 * np.where(public > 0, 0.8, 1.0))
        facing = legal[:, 0]  # fold is legal: facing a bet
        logits = np.zeros((5, 5, n, 3))  # style (0 unused), partner style
        rock = np.stack([np.where(facing, 2.0 * (1 - strength) - 0.5, 0), 2 * strength - 0.5, 3 * strength - 2.5], -1)
        maniac = np.stack([np.full(n, -2.5), np.full(n, 0.2), np.full(n, 1.6)], -1)
        station = np.stack([np.where(facing, -1.0 - strength, 0), np.full(n, 1.8), np.full(n, -1.5)], -1)
        logits[1], logits[2], logits[3] = rock, maniac, station
        if self.partner_effects:
            weak = strength < 0.5
            logits[2, 1, :, 2] += np.where(weak, 1.0, 0.0)  # a maniac bluffs more against a rock
            logits[1, 2, :, 0] += np.where(facing, 1.0, 0.0)  # a rock folds more against a maniac
        out = np.zeros((5, 5, n, 3))
        for style in (1, 2, 3):
            masked = np.where(legal, logits[style], -np.inf)
            top = np.where(legal.any(-1, keepdims=True), masked.max(axis=-1, keepdims=True), 0.0)
            weights = np.exp(masked - top)
            total = weights.sum(-1, keepdims=True)
            out[style] = np.where(game.infoset_exists[:, None] & (total > 0), weights / np.where(total > 0, total, 1),
                                  0.0)
        equilibrium = equilibrium_strategy(self.game_name)  # every infoset belongs to one seat
        flattened = np.where(legal, 0.9 * equilibrium + 0.1 / np.maximum(legal.sum(-1, keepdims=True), 1), 0.0)
        out[4] = np.where(game.infoset_exists[:, None], flattened, 0.0)
        return out

    def _individuals(self) -> np.ndarray:
        """``table[factor, partner style, infoset, action]``: each opponent's own strategy (the agent's row is
        0). Its strategy against the agent is its style's drawn from a Dirichlet of ``concentration``; against
        another style, that same draw reweighted by the style's partner effect (``style[p] / style[agent]``), so
        that an individual's own deviations are the same against every partner, and without partner effects it
        plays every partner alike."""
        styles = self.style_strategies[self.object_types]  # (F+1, 5, n, 3)
        if self.concentration is None:
            out = styles.copy()
            out[0] = 0.0
            return out
        rng = np.random.default_rng(self.individual_seed)
        base = styles[:, 0]  # against the agent, the neutral partner
        alpha = self.concentration * base
        drawn = np.where(alpha > 0, rng.gamma(np.where(alpha > 0, alpha, 1.0)), 0.0)
        total = drawn.sum(-1, keepdims=True)
        own = np.where(total > 0, drawn / np.where(total > 0, total, 1.0), base)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(base[:, None] > 0, styles / base[:, None], 0.0)
        weighted = own[:, None] * ratio
        norm = weighted.sum(-1, keepdims=True)
        out = np.where(norm > 0, weighted / np.where(norm > 0, norm, 1.0), styles)
        out[0] = 0.0
        return out

    # --------------------------------------------------------------- structure
    def _table(self, states):
        """The seated players (seat 0's factor, seat 1's factor), the node, the actor's factor and seat."""
        partner = states[..., PARTNER].astype(np.int64) - 1  # (..., F)
        seat = states[..., SEAT].astype(np.int64)
        seated = partner >= 0
        index = np.arange(self.n_factors)
        first = np.where(seated & (seat == 0), index, self.n_factors).min(axis=-1)
        second = np.where(seated & (seat == 1), index, self.n_factors).min(axis=-1)
        node = np.take_along_axis(states[..., NODE], np.minimum(first, self.n_factors - 1)[..., None],
                                  -1)[..., 0].astype(np.int64)
        live = node < self.game.n_nodes
        actor_seat = np.where(live, self.game.node_player[np.where(live, node, 0)], -1)
        actor = np.where(actor_seat == 0, first, np.where(actor_seat == 1, second, -1))
        return first, second, node, actor, live

    def dependency(self, states: ArrayLike) -> np.ndarray:
        """``g_f(s)``: ``(f, partner)`` for the opponent to act, -1 rows for everyone else (shape
        ``(..., n_factors, 2)``)."""
        given = check_states(states, self.n_factors, self.factor_dim)
        states = given.reshape(-1, self.n_factors, self.factor_dim)
        _, _, _, actor, _ = self._table(states)
        out = np.full(states.shape[:-1] + (2,), -1, dtype=np.int64)
        acting = actor > 0
        rows = np.nonzero(acting)
        f = actor[acting]
        partner = states[rows + (f, np.full(f.shape, PARTNER))].astype(np.int64) - 1
        out[rows + (f, np.zeros_like(f))] = f
        if self.partner_in_rows:
            out[rows + (f, np.ones_like(f))] = partner
        return out.reshape(given.shape[:-1] + (2,))

    def with_newcomer(self, slot: int, source: PopulationPoker) -> PopulationPoker:
        """A copy of this population in which opponent ``slot`` is replaced by ``source``'s individual of that
        slot (its style and its strategies): a newcomer among the known opponents.

        Parameters
        ----------
        slot : int
            In ``1 .. n_factors - 1``.
        source : PopulationPoker
            Of the same game and number of opponents.
        """
        slot = check_int(slot, "slot", minimum=1, maximum=self.n_factors - 1)
        if not isinstance(source, PopulationPoker) or source.game_name != self.game_name or (
                source.n_factors != self.n_factors):
            raise ValueError(f"source must be a PopulationPoker of {self.game_name} with {self.n_factors} factors")
        copy = object.__new__(type(self))
        copy.__dict__.update(self.__dict__)
        copy.object_types = self.object_types.copy()
        copy.object_types[slot] = source.object_types[slot]
        copy.strategies = self.strategies.copy()
        copy.strategies[slot] = source.strategies[slot]
        return copy

    def legal_actions(self, states: ArrayLike) -> np.ndarray:
        """The agent's legal actions: the game's at its turn, else only the no-op (check/call)."""
        given = np.asarray(states, dtype=float)
        states = given.reshape(-1, self.n_factors, self.factor_dim)
        _, _, node, actor, live = self._table(states)
        out = np.zeros(states.shape[:-2] + (3,), dtype=bool)
        out[..., CALL] = True
        mine = live & (actor == 0)
        out[mine] = self.game.node_legal[node[mine]]
        return out.reshape(given.shape[:-2] + (3,))

    # ---------------------------------------------------------------- dynamics
    def action_probabilities(self, states: ArrayLike) -> np.ndarray:
        """The true distribution of the acting opponent's action (shape ``states.shape[:-2] + (3,)``; zeros where
        the agent is to act or the hand is over)."""
        given = check_states(states, self.n_factors, self.factor_dim)
        states = given.reshape(-1, self.n_factors, self.factor_dim)
        _, _, node, actor, live = self._table(states)
        out = np.zeros(states.shape[:-2] + (3,))
        acting = live & (actor > 0)
        if acting.any():
            rows = np.nonzero(acting)
            f = actor[acting]
            x = states[rows + (f,)]
            partner = x[:, PARTNER].astype(np.int64) - 1
            infoset = self.context_map.encode(x[:, None], np.zeros(f.size, dtype=np.int64))
            out[acting] = self.strategies[f, self.object_types[partner], infoset]
        return out.reshape(given.shape[:-2] + (3,))

    def complete(self, states: ArrayLike, actions: ArrayLike, next_states: ArrayLike,
                 noise: ArrayLike | None = None) -> np.ndarray:
        """The known numbers after the actor's action: the agent's action when it is to act (an illegal one as
        check/call), the betting node by the rules, the public card (Leduc, from ``noise[..., 0, 3]`` among the
        four cards left) when round 1 ends; then every seated player's node and public card.

        The learned number (an opponent's action, column 5) is read from ``next_states``.
        """
        given = check_states(states, self.n_factors, self.factor_dim)
        shape = given.shape
        states = given.reshape(-1, self.n_factors, self.factor_dim)
        following = np.array(next_states, dtype=float)
        if following.shape != shape:
            raise ValueError(f"next_states must have the shape of states {shape}, got {following.shape}")
        following = following.reshape(states.shape)
        action = check_actions(actions, self.n_actions, shape[:-2]).reshape(-1)
        if noise is not None:
            noise = np.asarray(noise, dtype=float).reshape(states.shape)
        first, second, node, actor, live = self._table(states)
        out = following
        if not live.any():
            return out.reshape(shape)
        rows = np.nonzero(live)
        at = actor[live]
        mine = at == 0
        node_live = node[live]
        agent_action = action[live]
        legal = self.game.node_legal[node_live, agent_action]
        agent_action = np.where(legal, agent_action, CALL)
        taken = np.where(mine, agent_action, following[rows + (at, np.full(at.shape, ACTION))].astype(np.int64))
        taken = np.where(self.game.node_legal[node_live, taken], taken, CALL)
        out[rows + (at, np.full(at.shape, ACTION))] = taken
        code, _ = self.game.step(node_live, taken)
        public = out[rows + (first[live], np.full(at.shape, PUBLIC))]
        if self.game_name == "leduc":
            to_round_2 = (self.game.node_round[node_live] == 0) & (code < self.game.n_nodes) & (
                self.game.node_round[np.minimum(code, self.game.n_nodes - 1)] == 1)
            if to_round_2.any():
                cards = np.stack([states[rows + (first[live], np.full(at.shape, CARD))],
                                  states[rows + (second[live], np.full(at.shape, CARD))]], -1).astype(np.int64)
                u = ndtr(np.zeros(at.shape) if noise is None else np.asarray(noise)[rows + (
                    np.zeros_like(at), np.full(at.shape, PUBLIC))])
                left = 2 - (cards[:, :, None] == np.arange(3)).sum(1)  # cards of each rank left (of 4)
                cumulative = np.cumsum(left, axis=-1) / left.sum(-1, keepdims=True)
                dealt = np.minimum((cumulative <= u[:, None]).sum(-1), 2)
                public = np.where(to_round_2, dealt + 1.0, public)
        for seat_factor in (first[live], second[live]):
            out[rows + (seat_factor, np.full(at.shape, NODE))] = code
            out[rows + (seat_factor, np.full(at.shape, PUBLIC))] = public
        return out.reshape(shape)

    def transition_with_noise(self, states: ArrayLike, actions: ArrayLike, noise: ArrayLike, *,
                              type_sample: Any = None) -> np.ndarray:
        """The true step from standard-normal ``noise``: the acting opponent's action by the inverse CDF of its
        strategy at ``Phi(noise[..., actor, 5])``, then :meth:`complete`."""
        states = check_states(states, self.n_factors, self.factor_dim)
        actions = check_actions(actions, self.n_actions, states.shape[:-2])
        noise = check_states(noise, self.n_factors, self.factor_dim, "noise")
        if noise.shape != states.shape:
            raise ValueError(f"noise must have the shape of states {states.shape}, got {noise.shape}")
        shape = states.shape
        states = states.reshape(-1, self.n_factors, self.factor_dim)
        noise = noise.reshape(states.shape)
        actions = actions.reshape(-1)
        probabilities = self.action_probabilities(states)
        _, _, _, actor, live = self._table(states)
        following = states.copy()
        acting = live & (actor > 0)
        if acting.any():
            rows = np.nonzero(acting)
            f = actor[acting]
            u = ndtr(noise[rows + (f, np.full(f.shape, ACTION))])
            p = probabilities[acting]
            drawn = np.minimum((np.cumsum(p, -1) <= u[:, None] * p.sum(-1, keepdims=True)).sum(-1), 2)
            following[rows + (f, np.full(f.shape, ACTION))] = drawn
        return self.complete(states, actions, following, noise).reshape(shape)

    def step(self, states: ArrayLike, actions: ArrayLike, rng: Any) -> np.ndarray:
        states = np.asarray(states, dtype=float)
        rng = check_random_state(rng, "rng")
        return self.transition_with_noise(states, actions, rng.standard_normal(states.shape))

    def sample_next(self, states: ArrayLike, actions: ArrayLike, rng: Any, *, type_sample: Any = None) -> np.ndarray:
        return self.step(states, actions, rng)

    # ---------------------------------------------------------------- rewards
    def _agent_won(self, given):
        states = given.reshape(-1, self.n_factors, self.factor_dim)
        first, second, node, _, live = self._table(states)
        out = np.zeros(states.shape[:-2])
        ended = ~live & (first < self.n_factors) & (second < self.n_factors)
        agent_seated = states[..., 0, PARTNER] > 0
        ended &= agent_seated
        if ended.any():
            rows = np.nonzero(ended)
            cards = np.stack([states[rows + (first[ended], np.full(first[ended].shape, CARD))],
                              states[rows + (second[ended], np.full(first[ended].shape, CARD))]], -1).astype(np.int64)
            public = states[rows + (first[ended], np.full(first[ended].shape, PUBLIC))].astype(np.int64) - 1
            won = self.game.payoff(node[ended], cards, None if self.game_name == "kuhn" else public)
            seat = states[rows + (np.zeros_like(first[ended]), np.full(first[ended].shape, SEAT))]
            out[ended] = np.where(seat == 0, won, -won)
        return out.reshape(given.shape[:-2])

    def reward(self, states: ArrayLike, actions: ArrayLike, next_states: ArrayLike) -> np.ndarray:
        """The agent's chips won when ``next_states`` ends its hand, else 0."""
        following = check_states(next_states, self.n_factors, self.factor_dim, "next_states")
        states = check_states(states, self.n_factors, self.factor_dim)
        was_live = self._table(states.reshape(-1, self.n_factors, self.factor_dim))[4].reshape(states.shape[:-2])
        return np.where(was_live, self._agent_won(following), 0.0)

    def terminal(self, next_states: ArrayLike) -> np.ndarray:
        """Whether the hand is over."""
        following = check_states(next_states, self.n_factors, self.factor_dim, "next_states")
        return ~self._table(following.reshape(-1, self.n_factors, self.factor_dim))[4].reshape(following.shape[:-2])

    def at_goal(self, next_states: ArrayLike) -> np.ndarray:
        """Whether the hand is over and the agent won chips."""
        following = check_states(next_states, self.n_factors, self.factor_dim, "next_states")
        return self.terminal(following) & (self._agent_won(following) > 0)

    def agent_reward(self, next_agent_states: ArrayLike) -> np.ndarray:
        """0: the agent alone wins nothing (a hand needs a partner)."""
        return np.zeros(np.shape(next_agent_states)[:-1])

    def agent_terminal(self, next_agent_states: ArrayLike) -> np.ndarray:
        return np.ones(np.shape(next_agent_states)[:-1], dtype=bool)

    def sample_agent_alone(self, agent_states: ArrayLike, actions: ArrayLike, rng: Any) -> np.ndarray:
        """The agent alone does not move (no table)."""
        return np.array(agent_states, dtype=float)

    # ---------------------------------------------------------------- samplers
    def tables(self, seat_0: ArrayLike, seat_1: ArrayLike, rng: Any) -> np.ndarray:
        """New hands at the first node: the factors ``seat_0`` and ``seat_1`` (int arrays of one shape, distinct)
        seated, a fresh deal, every other factor unseated.

        Returns
        -------
        ndarray of shape ``seat_0.shape + (n_factors, 6)``
        """
        rng = check_random_state(rng, "rng")
        first = np.asarray(seat_0, dtype=np.int64)
        second = np.asarray(seat_1, dtype=np.int64)
        if first.shape != second.shape or np.any(first == second) or first.size and (
                min(first.min(), second.min()) < 0 or max(first.max(), second.max()) >= self.n_factors):
            raise ValueError(f"seat_0 and seat_1 must be distinct factors in [0, {self.n_factors - 1}] of one shape")
        shape = first.shape
        states = np.zeros(shape + (self.n_factors, self.factor_dim))
        private, _ = self.game.deal(rng, shape)
        index = np.indices(shape)
        for seat, (me, other) in enumerate(((first, second), (second, first))):
            at = tuple(index) + (me,)
            states[at + (PARTNER,)] = other + 1
            states[at + (SEAT,)] = seat
            states[at + (CARD,)] = private[..., seat]
            states[at + (ACTION,)] = CALL
        return states

    def sample_initial(self, rng: Any, batch_shape: Any = ()) -> np.ndarray:
        """The agent against a uniform opponent, in a uniform seat, a fresh deal."""
        rng = check_random_state(rng, "rng")
        shape = check_batch_shape(batch_shape)
        opponent = rng.integers(1, self.n_factors, size=shape)
        agent_first = rng.random(shape) < 0.5
        return self.tables(np.where(agent_first, 0, opponent), np.where(agent_first, opponent, 0), rng)

    def sample_uniform(self, rng: Any, batch_shape: Any = ()) -> np.ndarray:
        """Reachable states for uniform data: a table (the agent and an opponent, or two opponents, each half of
        the time) played from the first node by uniform legal actions for a uniform number of steps."""
        rng = check_random_state(rng, "rng")
        shape = check_batch_shape(batch_shape)
        a = rng.integers(1, self.n_factors, size=shape)
        b = 1 + (a - 1 + rng.integers(1, self.n_factors - 1, size=shape)) % (self.n_factors - 1)
        with_agent = rng.random(shape) < 0.5
        swap = rng.random(shape) < 0.5
        first = np.where(with_agent, np.where(swap, 0, a), a)
        second = np.where(with_agent, np.where(swap, a, 0), b)
        states = self.tables(first, second, rng)
        steps = rng.integers(0, self.max_steps, size=shape)
        for t in range(self.max_steps):
            legal = self.legal_actions(states)
            actions = (rng.random(shape + (3,)) * legal).argmax(-1)
            moved = self.step(states, actions, rng)
            keep = (steps > t) & ~self.terminal(moved)
            states = np.where(keep[..., None, None], moved, states)
        return states

    def play_hands(self, hands_per_opponent: int, observed_per_opponent: int = 0,
                   random_state: Any = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Data of whole hands (the design of the experiments): every opponent plays ``hands_per_opponent`` hands
        against the agent (seats alternating, the agent uniform over its legal actions), and
        ``observed_per_opponent`` hands against another uniform opponent are watched. Every hand's cards are
        shown at its end (the states hold them): learning from hands whose folded cards stay unseen would need
        EM over the missing card.

        Returns
        -------
        states, actions, next_states
            Every step of every hand: arrays of shapes (N, n_factors, 6), (N,), (N, n_factors, 6); as
            ``mtfactors.Transitions(states, actions, next_states, object_types=domain.object_types,
            domain=domain.to_config())`` the models' data.
        """
        rng = check_random_state(random_state)
        k = check_int(hands_per_opponent, "hands_per_opponent", minimum=0)
        h = check_int(observed_per_opponent, "observed_per_opponent", minimum=0)
        opponents = np.arange(1, self.n_factors)
        mine = np.repeat(opponents, k)
        agent_first = np.tile(np.arange(k) % 2 == 0, opponents.size)
        watched = np.repeat(opponents, h)
        other = 1 + (watched - 1 + rng.integers(1, self.n_factors - 1, size=watched.size)) % (self.n_factors - 1)
        first = np.r_[np.where(agent_first, 0, mine), watched]
        second = np.r_[np.where(agent_first, mine, 0), other]
        if first.size == 0:
            raise ValueError("hands_per_opponent and observed_per_opponent give no hand")
        states, actions, following, _ = self.play_tables(first, second, rng)
        return states, actions, following

    def play_tables(self, seat_0: ArrayLike, seat_1: ArrayLike, random_state: Any = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One hand at each table (``seat_0[i]`` against ``seat_1[i]``, :meth:`tables`), played to its end, the
        agent uniform over its legal actions, all hands in one batch.

        Returns
        -------
        states, actions, next_states, hand
            Every step, step by step (the first steps of all hands, then the second ...); ``hand[i]`` is the
            table of step ``i``.
        """
        rng = check_random_state(random_state)
        states = self.tables(seat_0, seat_1, rng)
        parts = []
        live = np.ones(states.shape[0], dtype=bool)
        table = np.arange(states.shape[0])
        for _ in range(self.max_steps):
            if not live.any():
                break
            current = states[live]
            legal = self.legal_actions(current)
            actions = (rng.random(legal.shape) * legal).argmax(-1)
            following = self.step(current, actions, rng)
            parts.append((current, actions, following, table[live]))
            states[live] = following
            live[live] = ~self.terminal(following)
        joined = [np.concatenate([part[i] for part in parts]) for i in range(4)]
        return joined[0], joined[1], joined[2], joined[3]

    def sample_actions(self, rng: Any, batch_shape: Any = ()) -> np.ndarray:
        rng = check_random_state(rng, "rng")
        return rng.integers(0, self.n_actions, size=check_batch_shape(batch_shape))


class KuhnPopulation(PopulationPoker):
    """:class:`PopulationPoker` of Kuhn poker (``--domain kuhn``); its config is the poker domain's."""

    def __init__(self, n_objects_per_style: Sequence[int] = (10, 10, 10, 10), **kwargs: Any) -> None:
        super().__init__("kuhn", n_objects_per_style, **kwargs)
