"""The exact poker solvers (``mtfactors.planning.poker_solvers``): expected values against a Monte Carlo of
random hands and a naive recursion over the cards, best responses against every pure strategy (Kuhn) and every
one-information-set deviation (Leduc), and CFR+ to the known equilibria (Kuhn's value -1/18, Leduc's about
-0.0856) within an exploitability of 1e-3 chips."""

from __future__ import annotations

import itertools
import time

import numpy as np
import pytest

from mtfactors.envs.poker_rules import PokerGame
from mtfactors.planning.poker_solvers import (
    best_response,
    cfr,
    check_strategy,
    expected_value,
    exploitability,
    uniform_strategy,
)

KUHN = PokerGame("kuhn")
LEDUC = PokerGame("leduc")
#: Seat 0's value of Kuhn poker.
KUHN_VALUE = -1.0 / 18.0
#: Seat 0's value of Leduc as measured here (CFR+, 20,000 iterations: exploitability 3e-6, the best responses
#: bracket it in [-0.0856095, -0.0856037]); OpenSpiel's is about -0.0856.
LEDUC_VALUE = -0.085606
#: CFR+ iterations the tests run (the equilibrium within 1e-3 chips).
KUHN_ITERATIONS, LEDUC_ITERATIONS = 200, 600


def random_strategy(game, seat, rng, sparsity=0.3):
    """A random behaviour strategy of ``seat``: Dirichlet over the legal actions, some actions never played."""
    legal = game.infoset_legal & (game.infoset_player == seat)[:, None]
    weights = rng.gamma(1.0, size=legal.shape) * (rng.random(legal.shape) > sparsity)
    weights = np.where(legal, weights, 0.0)
    empty = legal.any(axis=1) & (weights.sum(axis=1) == 0)
    weights[empty] = legal[empty]  # a row that lost every action plays uniformly
    total = weights.sum(axis=1, keepdims=True)
    return np.where(total > 0, weights / np.where(total > 0, total, 1.0), 0.0)


# ---------------------------------------------------------------------- references
def naive_value(game, strategy_0, strategy_1):
    """Seat 0's expected chips by a plain recursion over every ordering of the deck's cards and every history,
    with the ante rules written out here (not read from the game's tables)."""
    kuhn = game.name == "kuhn"
    deck = [0, 1, 2] if kuhn else [0, 0, 1, 1, 2, 2]
    bet_sizes, cap = ((1,), 1) if kuhn else ((2, 4), 2)
    strategies = (strategy_0, strategy_1)

    def winner(cards, public):
        if not kuhn and cards[0] == public:
            return 1
        if not kuhn and cards[1] == public:
            return -1
        return int(np.sign(cards[0] - cards[1]))

    def walk(cards, public, done, letters, paid, bets):
        mover = len(letters) % 2  # seat 0 opens every round
        rnd = len(done)
        facing = paid[mover] < max(paid)
        history = "/".join(done + [letters])
        node = game.code(history)
        shown = public + 1 if rnd > 0 else 0
        infoset = (cards[mover] * 4 + shown) * game.n_nodes + node
        total = 0.0
        for action, name in enumerate("fcb"):
            if (action == 0 and not facing) or (action == 2 and bets >= cap):
                continue
            p = strategies[mover][infoset, action]
            if p == 0.0:
                continue
            if name == "f":
                value = -paid[0] if mover == 0 else paid[1]
            elif name == "c":
                new = list(paid)
                new[mover] = max(paid)
                if letters == "":
                    value = walk(cards, public, done, "c", new, bets)
                elif rnd == game.n_rounds - 1:
                    w = winner(cards, public)
                    value = new[1] if w > 0 else -new[0] if w < 0 else 0.0
                else:
                    value = walk(cards, public, done + [letters + "c"], "", new, 0)
            else:
                new = list(paid)
                new[mover] = max(paid) + bet_sizes[rnd]
                value = walk(cards, public, done, letters + ("b" if bets == 0 else "r"), new, bets + 1)
            total += p * value
        return total

    orders = list(itertools.permutations(range(len(deck)), 2 if kuhn else 3))
    value = 0.0
    for order in orders:
        cards = [deck[order[0]], deck[order[1]]]
        public = -1 if kuhn else deck[order[2]]
        value += walk(cards, public, [], "", [1, 1], 0) / len(orders)
    return value


def monte_carlo_value(game, strategy_0, strategy_1, n_hands, seed):
    """Seat 0's mean chips over ``n_hands`` random hands played in batch (deal, sample, step, payoff), with the
    standard error."""
    rng = np.random.default_rng(seed)
    private, public = game.deal(rng, (n_hands,))
    strategies = np.stack([strategy_0, strategy_1])
    codes = np.zeros(n_hands, dtype=np.int64)
    while (codes < game.n_nodes).any():
        active = np.flatnonzero(codes < game.n_nodes)
        nodes = codes[active]
        seat = game.node_player[nodes]
        infoset = game.infosets(nodes, private[active, seat], public[active] if game.name == "leduc" else None)
        probs = strategies[seat, infoset]
        actions = (rng.random(len(active))[:, None] > np.cumsum(probs, axis=1)).sum(axis=1)
        actions = np.minimum(actions, 2)
        codes[active] = game.step(nodes, actions)[0]
    won = game.payoff(codes, private, public if game.name == "leduc" else None)
    return won.mean(), won.std() / np.sqrt(n_hands)


# ---------------------------------------------------------------------- expected values
@pytest.mark.parametrize("game", (KUHN, LEDUC), ids=lambda g: g.name)
def test_expected_value_equals_a_naive_recursion_over_the_cards(game):
    rng = np.random.default_rng(0)
    pairs = [(uniform_strategy(game, 0), uniform_strategy(game, 1))]
    pairs += [(random_strategy(game, 0, rng), random_strategy(game, 1, rng)) for _ in range(3)]
    for strategy_0, strategy_1 in pairs:
        assert expected_value(game, strategy_0, strategy_1) == pytest.approx(
            naive_value(game, strategy_0, strategy_1), abs=1e-12)


def test_expected_values_of_the_uniform_strategies():
    # uniform against uniform, by hand for Kuhn: 1/8; the exploitabilities are OpenSpiel's (NashConv / 2)
    assert expected_value(KUHN, uniform_strategy(KUHN, 0), uniform_strategy(KUHN, 1)) == pytest.approx(0.125)
    assert exploitability(KUHN, uniform_strategy(KUHN, 0), uniform_strategy(KUHN, 1)) == pytest.approx(11 / 24)
    assert exploitability(LEDUC, uniform_strategy(LEDUC, 0), uniform_strategy(LEDUC, 1)) == pytest.approx(
        4.747222222222222 / 2)


@pytest.mark.parametrize("game", (KUHN, LEDUC), ids=lambda g: g.name)
def test_expected_value_agrees_with_a_monte_carlo_of_random_hands(game):
    rng = np.random.default_rng(1)
    strategy_0, strategy_1 = random_strategy(game, 0, rng), random_strategy(game, 1, rng)
    mean, error = monte_carlo_value(game, strategy_0, strategy_1, 200_000, seed=2)
    exact = expected_value(game, strategy_0, strategy_1)
    assert abs(mean - exact) < 4.5 * error, (mean, exact, error)


def test_one_array_holding_both_seats_serves_both():
    rng = np.random.default_rng(4)
    s0, s1 = random_strategy(LEDUC, 0, rng), random_strategy(LEDUC, 1, rng)
    both = s0 + s1
    assert expected_value(LEDUC, both, both) == pytest.approx(expected_value(LEDUC, s0, s1), abs=1e-15)
    np.testing.assert_array_equal(check_strategy(LEDUC, both, 0), s0)


# ---------------------------------------------------------------------- best responses
def pure_strategies(game, seat):
    """Every deterministic behaviour strategy of ``seat``."""
    codes = np.flatnonzero(game.infoset_player == seat)
    choices = [np.flatnonzero(game.infoset_legal[c]) for c in codes]
    for picks in itertools.product(*choices):
        strategy = np.zeros((game.n_infosets, 3))
        strategy[codes, picks] = 1.0
        yield strategy


@pytest.mark.parametrize("seat", [0, 1])
def test_kuhn_best_response_is_the_best_pure_strategy(seat):
    rng = np.random.default_rng(5)
    pures = list(pure_strategies(KUHN, seat))
    assert len(pures) == 2**6
    for _ in range(5):
        opponent = random_strategy(KUHN, 1 - seat, rng)
        sign = 1.0 if seat == 0 else -1.0
        values = [sign * (expected_value(KUHN, p, opponent) if seat == 0 else expected_value(KUHN, opponent, p))
                  for p in pures]
        response, value = best_response(KUHN, seat, opponent)
        assert value == pytest.approx(max(values), abs=1e-12)
        assert any(np.array_equal(response, p) for p in pures)  # deterministic, only the seat's rows


@pytest.mark.parametrize("seat", [0, 1])
def test_leduc_best_response_gains_nothing_from_any_single_deviation(seat):
    rng = np.random.default_rng(6)
    opponent = random_strategy(LEDUC, 1 - seat, rng)
    response, value = best_response(LEDUC, seat, opponent)
    sign = 1.0 if seat == 0 else -1.0

    def value_of(strategy):
        pair = (strategy, opponent) if seat == 0 else (opponent, strategy)
        return sign * expected_value(LEDUC, *pair)

    assert value == pytest.approx(value_of(response), abs=1e-12)
    check_strategy(LEDUC, response, seat)
    mine = np.flatnonzero(LEDUC.infoset_player == seat)
    assert set(np.unique(response[mine]).tolist()) == {0.0, 1.0}
    assert not response[LEDUC.infoset_player != seat].any()
    deviations = 0
    for code in mine:
        for action in np.flatnonzero(LEDUC.infoset_legal[code] & (response[code] == 0)):
            deviant = response.copy()
            deviant[code] = 0.0
            deviant[code, action] = 1.0
            assert value_of(deviant) <= value + 1e-12, (code, action)
            deviations += 1
    assert deviations > 144
    # and it beats the uniform and the random strategies of its seat
    assert value >= value_of(uniform_strategy(LEDUC, seat)) and value >= value_of(random_strategy(LEDUC, seat, rng))


# ---------------------------------------------------------------------- CFR
def test_cfr_plus_solves_kuhn():
    start = time.perf_counter()
    strategy_0, strategy_1 = cfr(KUHN, KUHN_ITERATIONS)
    seconds = time.perf_counter() - start
    assert expected_value(KUHN, strategy_0, strategy_1) == pytest.approx(KUHN_VALUE, abs=1e-3)
    assert exploitability(KUHN, strategy_0, strategy_1) <= 1e-3
    check_strategy(KUHN, strategy_0, 0)
    check_strategy(KUHN, strategy_1, 1)
    # the family of Kuhn equilibria: seat 0 bets J with alpha in [0, 1/3], K with 3 alpha, never Q
    alpha = strategy_0[KUHN.infosets(0, 0), 2]
    assert -0.02 <= alpha <= 1 / 3 + 0.02
    assert strategy_0[KUHN.infosets(0, 2), 2] == pytest.approx(3 * alpha, abs=0.05)
    assert strategy_0[KUHN.infosets(0, 1), 2] < 0.02
    assert seconds < 5.0


def test_cfr_plus_solves_leduc_within_seconds():
    start = time.perf_counter()
    strategy_0, strategy_1 = cfr(LEDUC, LEDUC_ITERATIONS)
    seconds = time.perf_counter() - start
    gap = exploitability(LEDUC, strategy_0, strategy_1)
    assert gap <= 1e-3
    value = expected_value(LEDUC, strategy_0, strategy_1)
    assert value == pytest.approx(LEDUC_VALUE, abs=1e-3)
    # the best responses bracket the game's value
    assert best_response(LEDUC, 0, strategy_1)[1] >= LEDUC_VALUE - 1e-5
    assert -best_response(LEDUC, 1, strategy_0)[1] <= LEDUC_VALUE + 1e-5
    assert not strategy_0[LEDUC.infoset_player != 0].any() and not strategy_1[LEDUC.infoset_player != 1].any()
    assert seconds < 10.0


def test_vanilla_cfr_converges_too_and_more_iterations_help():
    gaps = [exploitability(KUHN, *cfr(KUHN, n, method="cfr")) for n in (10, 100, 1000)]
    assert gaps[0] > gaps[1] > gaps[2] and gaps[2] < 0.01
    assert exploitability(KUHN, *cfr(KUHN, 1000)) < gaps[2]  # CFR+ is faster
    # Leduc, 600 iterations: 0.054 (the average weighted by the seat's own reach; unweighted it would be 0.108)
    assert exploitability(LEDUC, *cfr(LEDUC, 600, method="cfr")) < 0.07


def test_the_blinds_variant_is_solved_by_the_same_machinery():
    game = PokerGame("leduc", blinds=(1, 2))
    strategy_0, strategy_1 = cfr(game, LEDUC_ITERATIONS)
    assert exploitability(game, strategy_0, strategy_1) <= 2e-3


# ---------------------------------------------------------------------- refusals
def test_bad_strategies_and_arguments_are_refused_naming_them():
    good = uniform_strategy(LEDUC, 0)
    other = uniform_strategy(LEDUC, 1)
    with pytest.raises(ValueError, match="strategy_0 must have shape"):
        expected_value(LEDUC, good[:10], other)
    bad = good.copy()
    bad[0] = [0.0, 0.5, 0.6]
    with pytest.raises(ValueError, match="strategy_0 must sum to 1"):
        expected_value(LEDUC, bad, other)
    bad = good.copy()
    bad[0] = [0.5, 0.5, 0.0]  # fold at the root, where it is illegal
    with pytest.raises(ValueError, match="strategy_0 must put 0 on illegal actions.*''"):
        expected_value(LEDUC, bad, other)
    bad = good.copy()
    bad[0] = [0.0, -0.5, 1.5]
    with pytest.raises(ValueError, match="strategy_0 must be non-negative"):
        expected_value(LEDUC, bad, other)
    bad = good.copy()
    bad[1, 1] = np.nan
    with pytest.raises(ValueError, match="strategy_0 must be finite"):
        expected_value(LEDUC, bad, other)
    with pytest.raises(ValueError, match="strategy_1 must sum to 1"):
        expected_value(LEDUC, good, good)  # seat 0's strategy is no strategy of seat 1
    with pytest.raises(TypeError, match="strategy_1"):
        expected_value(LEDUC, good, "uniform")
    with pytest.raises(ValueError, match="opponent_strategy"):
        best_response(LEDUC, 0, good)
    with pytest.raises(ValueError, match="seat"):
        best_response(LEDUC, 2, other)
    with pytest.raises(TypeError, match="seat"):
        best_response(LEDUC, True, other)
    with pytest.raises(TypeError, match="game"):
        cfr("leduc", 10)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="iterations"):
        cfr(KUHN, 0)
    with pytest.raises(TypeError, match="iterations"):
        cfr(KUHN, 10.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="method"):
        cfr(KUHN, 10, method="mccfr")


def test_the_best_response_to_a_mixture_is_the_bayesian_one():
    from mtfactors.envs.poker_rules import PokerGame
    from mtfactors.planning.poker_solvers import best_response, cfr, expected_value, uniform_strategy

    game = PokerGame("leduc")
    rng = np.random.default_rng(0)
    legal = game.infoset_legal
    raw = rng.random((3,) + legal.shape) * legal
    strategies = raw / np.where(raw.sum(-1, keepdims=True) > 0, raw.sum(-1, keepdims=True), 1)
    weights = np.array([0.5, 0.3, 0.2])
    response, value = best_response(game, 0, strategies, weights)
    # its value is the weighted value against each strategy, and no single strategy's best response beats it
    against = [expected_value(game, response, s) for s in strategies]
    assert abs(value - float(np.dot(weights, against))) < 1e-9
    for s in strategies:
        other = best_response(game, 0, s)[0]
        assert np.dot(weights, [expected_value(game, other, t) for t in strategies]) <= value + 1e-9
    # one strategy of weight 1 is the plain best response
    single = best_response(game, 1, strategies[0])
    np.testing.assert_array_equal(best_response(game, 1, strategies[:1], [1.0])[0], single[0])
    with pytest.raises(ValueError, match="weights must be 3 non-negative"):
        best_response(game, 0, strategies, [1.0, -1.0, 0.0])
    assert uniform_strategy(game, 0).shape == legal.shape and cfr(game, 1)[0].shape == legal.shape
