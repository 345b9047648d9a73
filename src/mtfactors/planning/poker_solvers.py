"""Exact solvers of the small poker games of :mod:`mtfactors.envs.poker_rules`: expected values, best responses,
exploitability and a CFR+ equilibrium, all by enumeration of the whole game tree.

A behaviour strategy of one seat is an array of shape ``(n_infosets, 3)``
(``n_infosets(game)``: 48 Kuhn, 432 Leduc), a row per information-set code
``(private_rank * 4 + public) * n_nodes + node`` and a column per action (0
fold, 1 check/call, 2 bet/raise). The rows of the seat's information sets
(``game.infoset_player == seat``) are distributions over the legal actions
(illegal entries 0). The other rows are ignored on input and 0 on output, so
one array holding the rows of both seats serves as either seat's strategy.

Everything is exact: every deal of ranks (``game.deal_probability``: 6 in
Kuhn, 24 in Leduc) and every history, weighted by its probability. The
trees are tiny (Kuhn 12 information sets, Leduc 288), so a pass over the
whole tree is a handful of numpy operations on arrays of deals x terminal
histories x depth (Leduc: 24 x 49 x 8).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .._validation import as_float_array, check_choice, check_int
from ..envs.poker_rules import PokerGame, n_infosets

__all__ = ["METHODS", "best_response", "cfr", "check_strategy", "exploitability", "expected_value",
           "uniform_strategy"]

#: The CFR variants of :func:`cfr`.
METHODS = ("cfr+", "cfr")
_N_ACTIONS = 3
#: How far a legal row of a strategy may sum from 1.
_ROW_TOLERANCE = 1e-6


@dataclass(frozen=True)
class _Tree:
    """The game tree unrolled over the deals, for vectorised passes.

    ``path_*[c, l]`` is the ``l``-th decision on the way to history code ``c``
    (root first), padded after the end with the dummy node ``n_nodes``
    (probability 1, player -1).
    """

    weights: np.ndarray  # (D,) deal probabilities
    infoset: np.ndarray  # (D, n_nodes + 1) the acting seat's information-set code at each node (the pad: 0)
    utility: np.ndarray  # (D, T) seat 0's chips at each terminal
    path_node: np.ndarray  # (C, L)
    path_action: np.ndarray  # (C, L)
    path_player: np.ndarray  # (C, L)
    regret_index: tuple[np.ndarray, ...]  # per seat: (D, K_i) flat (infoset * 3 + action) of its decisions
    regret_terminal: tuple[np.ndarray, ...]  # per seat: (K_i,) the terminal of each of its (terminal, depth) pairs
    regret_depth: tuple[np.ndarray, ...]  # per seat: (K_i,) the depth


@functools.lru_cache(maxsize=8)
def _tree(game: PokerGame) -> _Tree:
    n_nodes, n_codes = game.n_nodes, game.n_codes
    paths: list[list[tuple[int, int]]] = [[] for _ in range(n_codes)]
    for node in range(n_nodes):  # node codes are in topological order: a parent before its children
        for action in np.flatnonzero(game.node_legal[node]):
            paths[int(game.node_children[node, action])] = paths[node] + [(node, int(action))]
    depth = max(len(path) for path in paths)
    path_node = np.full((n_codes, depth), n_nodes, dtype=np.int64)
    path_action = np.zeros((n_codes, depth), dtype=np.int64)
    for code, path in enumerate(paths):
        for step, (parent, taken) in enumerate(path):
            path_node[code, step], path_action[code, step] = parent, taken
    players = np.r_[game.node_player, -1]
    path_player = players[path_node]

    private, public = game.deal_private, game.deal_public
    nodes = np.arange(n_nodes)
    own = private[:, game.node_player]  # (D, n_nodes) the acting seat's rank
    infoset = game.infosets(nodes[None, :], own, public[:, None] if game.name == "leduc" else None)
    infoset = np.concatenate([infoset, np.zeros((len(private), 1), dtype=np.int64)], axis=1)
    terminals = np.arange(n_nodes, n_codes)
    utility = game.payoff(terminals[None, :], private[:, None, :],
                          public[:, None] if game.name == "leduc" else None)

    index: list[np.ndarray] = []
    terminal_of: list[np.ndarray] = []
    depth_of: list[np.ndarray] = []
    for seat in (0, 1):
        t, depths = np.nonzero(path_player[n_nodes:] == seat)
        terminal_of.append(t)
        depth_of.append(depths)
        index.append(infoset[:, path_node[n_nodes + t, depths]] * _N_ACTIONS + path_action[n_nodes + t, depths])
    return _Tree(game.deal_probability, infoset, utility, path_node, path_action, path_player,
                 tuple(index), tuple(terminal_of), tuple(depth_of))


def _check_game(game: object) -> PokerGame:
    if not isinstance(game, PokerGame):
        raise TypeError(f"game must be a PokerGame, got {type(game).__name__}")
    return game


def _check_seat(seat: object) -> int:
    return check_int(seat, "seat", minimum=0, maximum=1)


def check_strategy(game: PokerGame, strategy: ArrayLike, seat: int, name: str = "strategy") -> np.ndarray:
    """A validated behaviour strategy of ``seat``: float64 of shape ``(n_infosets, 3)``, the other rows zeroed.

    Parameters
    ----------
    game : PokerGame
    strategy : array of shape (n_infosets, 3)
        Finite and non-negative everywhere; on the rows of ``seat``'s information sets 0 at the illegal
        actions and summing to 1 (within 1e-6). The other rows are ignored.
    seat : {0, 1}
    name : str
        The argument's name in the messages.

    Raises
    ------
    ValueError, TypeError
        Naming ``name``, the first offending information set and its history.
    """
    game = _check_game(game)
    seat = _check_seat(seat)
    array = as_float_array(strategy, name)
    shape = (n_infosets(game), _N_ACTIONS)
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape} (n_infosets, 3), got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {int(np.sum(~np.isfinite(array)))} NaN/inf entries")
    if np.any(array < 0):
        raise ValueError(f"{name} must be non-negative, got {float(array.min())}")
    mine = game.infoset_player == seat
    legal = game.infoset_legal
    bad = mine & np.any((array > 0) & ~legal, axis=1)
    if np.any(bad):
        code = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{name} must put 0 on illegal actions: information set {code} (history "
                         f"{game.node_history[game.infoset_node[code]]!r}) has {array[code].tolist()}")
    total = array.sum(axis=1)
    bad = mine & (np.abs(total - 1.0) > _ROW_TOLERANCE)
    if np.any(bad):
        code = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{name} must sum to 1 over the legal actions at seat {seat}'s information sets: "
                         f"information set {code} (history {game.node_history[game.infoset_node[code]]!r}) "
                         f"sums to {float(total[code])}")
    return np.where(mine[:, None], array, 0.0)


def uniform_strategy(game: PokerGame, seat: int) -> np.ndarray:
    """The strategy of ``seat`` that plays every legal action with the same probability.

    Returns
    -------
    ndarray of shape (n_infosets, 3)
    """
    game = _check_game(game)
    seat = _check_seat(seat)
    legal = game.infoset_legal & (game.infoset_player == seat)[:, None]
    count = legal.sum(axis=1, keepdims=True)
    return np.where(legal, 1.0 / np.maximum(count, 1), 0.0)


def _probabilities(game: PokerGame, tree: _Tree, strategies: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """``P[d, n, a]``: the probability of action ``a`` at node ``n`` in deal ``d`` (the pad node: 1)."""
    infoset = tree.infoset[:, :-1]
    seat = game.node_player[None, :, None]
    probs = np.where(seat == 0, strategies[0][infoset], strategies[1][infoset])
    return np.concatenate([probs, np.ones((probs.shape[0], 1, _N_ACTIONS))], axis=1)


def _reach(tree: _Tree, probs: np.ndarray, codes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The probabilities along the paths to ``codes`` (D, len(codes), L) and each seat's reach (D, len(codes))."""
    along = probs[:, tree.path_node[codes], tree.path_action[codes]]
    players = tree.path_player[codes]
    reach0 = np.prod(np.where(players == 0, along, 1.0), axis=-1)
    reach1 = np.prod(np.where(players == 1, along, 1.0), axis=-1)
    return along, reach0, reach1


def expected_value(game: PokerGame, strategy_0: ArrayLike, strategy_1: ArrayLike) -> float:
    """Seat 0's expected chips per hand when seat 0 plays ``strategy_0`` and seat 1 ``strategy_1``.

    Parameters
    ----------
    game : PokerGame
    strategy_0, strategy_1 : array of shape (n_infosets, 3)
        Behaviour strategies of seats 0 and 1 (:func:`check_strategy`).

    Returns
    -------
    float
        Over every deal and history, exactly; seat 1's value is the negative.
    """
    game = _check_game(game)
    strategies = (check_strategy(game, strategy_0, 0, "strategy_0"), check_strategy(game, strategy_1, 1, "strategy_1"))
    tree = _tree(game)
    _, reach0, reach1 = _reach(tree, _probabilities(game, tree, strategies), np.arange(game.n_nodes, game.n_codes))
    return float(np.sum(tree.weights[:, None] * reach0 * reach1 * tree.utility))


def best_response(game: PokerGame, seat: int, opponent_strategy: ArrayLike,
                  weights: ArrayLike | None = None) -> tuple[np.ndarray, float]:
    """A best response of ``seat`` to the other seat's strategy, by backward induction over its information sets.

    At each of the seat's information sets, from the last nodes up, the action of the largest
    counterfactual value: the sum over the deals and nodes in the set of the chance and opponent reach
    probabilities times the value of the action's subtree (itself under the best response below), i.e. the
    posterior over the opponent's card given what the seat has seen, unnormalised. Ties go to the lowest
    action; information sets the opponent never lets the seat reach get such a (first best) action too.

    Parameters
    ----------
    game : PokerGame
    seat : {0, 1}
        The responding seat.
    opponent_strategy : array of shape (n_infosets, 3) or (K, n_infosets, 3)
        The behaviour strategy of seat ``1 - seat``, or ``K`` of them: an opponent whose strategy is one of
        them, drawn once per hand with ``weights`` (a posterior over its type). The response is then the
        Bayesian one: at each information set the opponent's reach is the mixture's, so what the seat has
        seen of the hand updates the weights of the types too.
    weights : array of shape (K,), optional
        The mixture's weights (normalised); uniform by default.

    Returns
    -------
    strategy : ndarray of shape (n_infosets, 3)
        Deterministic: a 1 at the chosen action of every information set of ``seat``, 0 elsewhere.
    value : float
        ``seat``'s expected chips per hand with it (seat 1's are minus seat 0's).
    """
    game = _check_game(game)
    seat = _check_seat(seat)
    given = np.asarray(opponent_strategy, dtype=float)
    mixture = given if given.ndim == 3 else given[None]
    if weights is None:
        share = np.full(mixture.shape[0], 1.0 / mixture.shape[0])
    else:
        share = np.asarray(weights, dtype=float)
        if share.shape != (mixture.shape[0],) or not np.all(np.isfinite(share)) or share.min() < 0 or share.sum() <= 0:
            raise ValueError(f"weights must be {mixture.shape[0]} non-negative finite numbers (one per strategy) with "
                             f"a positive sum, got {np.asarray(weights)!r}")
        share = share / share.sum()
    tree = _tree(game)
    codes = np.arange(game.n_codes)
    opponent_reach = np.zeros((len(tree.weights), game.n_codes))
    for part, weight in zip(mixture, share, strict=True):
        other = check_strategy(game, part, 1 - seat, "opponent_strategy")
        # the responding seat's own probabilities are irrelevant to the opponent's reach: uniform will do
        strategies = (uniform_strategy(game, 0), other) if seat == 0 else (other, uniform_strategy(game, 1))
        _, reach0, reach1 = _reach(tree, _probabilities(game, tree, strategies), codes)
        opponent_reach += weight * (reach1 if seat == 0 else reach0)
    opponent_reach *= tree.weights[:, None]
    sign = 1.0 if seat == 0 else -1.0
    value = np.zeros((len(tree.weights), game.n_codes))
    value[:, game.n_nodes:] = opponent_reach[:, game.n_nodes:] * sign * tree.utility
    response = np.zeros((n_infosets(game), _N_ACTIONS))
    deals = np.arange(len(tree.weights))
    for node in range(game.n_nodes - 1, -1, -1):
        actions = np.flatnonzero(game.node_legal[node])
        below = value[:, game.node_children[node, actions]]  # (D, k)
        if game.node_player[node] != seat:
            value[:, node] = below.sum(axis=1)
            continue
        sets, inverse = np.unique(tree.infoset[:, node], return_inverse=True)
        totals = np.zeros((len(sets), len(actions)))
        np.add.at(totals, inverse, below)
        best = np.argmax(totals, axis=1)
        response[sets, actions[best]] = 1.0
        value[:, node] = below[deals, best[inverse]]
    return response, float(value[:, 0].sum())


def exploitability(game: PokerGame, strategy_0: ArrayLike, strategy_1: ArrayLike) -> float:
    """How much best responses gain against a strategy profile, per seat and hand.

    ``(BR value of seat 0 against strategy_1 + BR value of seat 1 against strategy_0) / 2``, each in the
    responder's own chips. The game's value ``v`` (seat 0's) cancels: the first term is at least ``v``, the
    second at least ``-v``, so the result is ``>= 0``, and 0 exactly at a Nash equilibrium (OpenSpiel's
    ``exploitability``, NashConv / 2).

    Parameters
    ----------
    game : PokerGame
    strategy_0, strategy_1 : array of shape (n_infosets, 3)

    Returns
    -------
    float
        Chips per hand.
    """
    game = _check_game(game)
    strategy_0 = check_strategy(game, strategy_0, 0, "strategy_0")
    strategy_1 = check_strategy(game, strategy_1, 1, "strategy_1")
    return 0.5 * (best_response(game, 0, strategy_1)[1] + best_response(game, 1, strategy_0)[1])


def _regret_matching(game: PokerGame, regrets: np.ndarray, seat: int) -> np.ndarray:
    """The strategy proportional to the positive regrets (uniform over the legal actions where none is positive)."""
    positive = np.maximum(regrets, 0.0)
    total = positive.sum(axis=1, keepdims=True)
    uniform = uniform_strategy(game, seat)
    return np.where(total > 0, positive / np.where(total > 0, total, 1.0), uniform)


def _counterfactual_values(game: PokerGame, tree: _Tree, probs: np.ndarray, seat: int) -> np.ndarray:
    """``cfv[I, a]`` of every information set of ``seat``: the sum over the deals and terminals below ``(I, a)`` of
    chance x opponent reach x the seat's own reach below ``(I, a)`` x its utility."""
    terminals = np.arange(game.n_nodes, game.n_codes)
    along, reach0, reach1 = _reach(tree, probs, terminals)
    own_steps = np.where(tree.path_player[terminals] == seat, along, 1.0)
    # the seat's own reach from below depth l to the terminal: the product over the depths after l
    suffix = np.cumprod(own_steps[..., ::-1], axis=-1)[..., ::-1]
    after = np.concatenate([suffix[..., 1:], np.ones(suffix.shape[:-1] + (1,))], axis=-1)
    sign = 1.0 if seat == 0 else -1.0
    base = tree.weights[:, None] * (reach1 if seat == 0 else reach0) * (sign * tree.utility)  # (D, T)
    t, level = tree.regret_terminal[seat], tree.regret_depth[seat]
    contributions = base[:, t] * after[:, t, level]
    size = n_infosets(game) * _N_ACTIONS
    return np.bincount(tree.regret_index[seat].ravel(), contributions.ravel(), minlength=size).reshape(-1, 3)


def _own_reach(game: PokerGame, tree: _Tree, probs: np.ndarray, seat: int) -> np.ndarray:
    """The seat's own reach probability of each of its information sets (the same for every deal in the set)."""
    nodes = np.flatnonzero(game.node_player == seat)
    _, reach0, reach1 = _reach(tree, probs, nodes)
    out = np.zeros(n_infosets(game))
    out[tree.infoset[:, nodes].ravel()] = (reach0 if seat == 0 else reach1).ravel()
    return out


def cfr(game: PokerGame, iterations: int, *, method: str = "cfr+") -> tuple[np.ndarray, np.ndarray]:
    """An approximate Nash equilibrium by counterfactual regret minimisation over the whole tree (no sampling).

    ``"cfr+"`` (the default; Tammelin 2014): regret matching+ (cumulative regrets clipped at 0), the seats
    updated in turn (seat 1 answers seat 0's new strategy), and the average strategy weighted linearly by
    the iteration (and by the seat's own reach). ``"cfr"``: vanilla CFR (Zinkevich et al. 2007), both
    seats at once, regret matching and the uniform average. Each iteration is a few vectorised passes over
    every deal and history.

    Parameters
    ----------
    game : PokerGame
    iterations : int
        At least 1. CFR+ reaches an exploitability below 1e-3 chips in Kuhn within 100 or so iterations,
        in Leduc within a few hundred (``tests/test_poker_solvers.py``).
    method : {"cfr+", "cfr"}, default "cfr+"

    Returns
    -------
    strategy_0, strategy_1 : ndarray of shape (n_infosets, 3)
        The average strategies of seats 0 and 1.
    """
    game = _check_game(game)
    iterations = check_int(iterations, "iterations", minimum=1)
    check_choice(method, "method", METHODS)
    tree = _tree(game)
    size = n_infosets(game)
    legal = [game.infoset_legal & (game.infoset_player == seat)[:, None] for seat in (0, 1)]
    regrets = [np.zeros((size, _N_ACTIONS)) for _ in (0, 1)]
    averages = [np.zeros((size, _N_ACTIONS)) for _ in (0, 1)]
    current = [uniform_strategy(game, 0), uniform_strategy(game, 1)]
    plus = method == "cfr+"
    for t in range(1, iterations + 1):
        weight = float(t) if plus else 1.0
        seats_updates: list[tuple[int, np.ndarray]] = []
        for seat in (0, 1):
            probs = _probabilities(game, tree, (current[0], current[1]))
            values = _counterfactual_values(game, tree, probs, seat)
            baseline = np.sum(current[seat] * values, axis=1, keepdims=True)
            instant = np.where(legal[seat], values - baseline, 0.0)
            averages[seat] += weight * _own_reach(game, tree, probs, seat)[:, None] * current[seat]
            if plus:
                regrets[seat] = np.maximum(regrets[seat] + instant, 0.0)
                current[seat] = _regret_matching(game, regrets[seat], seat)
            else:
                seats_updates.append((seat, instant))
        for seat, instant in seats_updates:  # vanilla: both seats' regrets from the same profile
            regrets[seat] += instant
            current[seat] = _regret_matching(game, regrets[seat], seat)
    out = []
    for seat in (0, 1):
        total = averages[seat].sum(axis=1, keepdims=True)
        out.append(np.where(total > 0, averages[seat] / np.where(total > 0, total, 1.0),
                            uniform_strategy(game, seat)))
    return out[0], out[1]
