"""The rules of Kuhn poker and Leduc Hold'em (``mtfactors.envs.poker_rules``) against their statement: Kuhn's
tree by hand, the pots, Leduc's 36 nodes, the showdown, batched against one by one, zero-sum payoffs, the deal,
the information-set codes, the refusals, and the blinds variant against rlcard's ``leduc-holdem``, hand by hand.

rlcard is a test dependency (the ``test`` extra): its absence fails the cross-check rather than skipping it.
"""

from __future__ import annotations

import dataclasses
import doctest
import itertools
import time

import numpy as np
import pytest
import rlcard
from scipy.stats import chisquare

import mtfactors.envs.poker_rules
from mtfactors.envs.poker_rules import (
    CALL,
    CONTINUATIONS,
    FOLD,
    RAISE,
    ROOT,
    ROUND_NODES,
    PokerGame,
    n_infosets,
)

KUHN = PokerGame("kuhn")
LEDUC = PokerGame("leduc")
BLINDS = PokerGame("leduc", blinds=(1, 2))
GAMES = (KUHN, LEDUC, BLINDS)


# ---------------------------------------------------------------------- the rules as stated, one history at a time
def spec_outcome(game, history):
    """Walk a full history string (rounds joined by ``/``) by the rules as the brief states them.

    Returns ``("node", player, legal (3,), paid)``, ``("fold", folder, None, paid)`` or
    ``("showdown", -1, None, paid)``; raises AssertionError on an illegal letter.
    """
    kuhn = game.name == "kuhn"
    blinds = game.blinds is not None
    bet_sizes, cap = ((1,), 1) if kuhn else ((2, 4), 2)
    paid = [1, 2] if blinds else [1, 1]
    rounds = history.split("/")
    first, last_mover = 0, None
    for r, letters in enumerate(rounds):
        if r > 0 and blinds:
            first = 1 - last_mover  # rlcard: the seat after the last to act
        mover, bets = first, 0
        for position, letter in enumerate(letters + "?"):
            facing = paid[mover] < max(paid)
            legal = np.array([facing or blinds, True, bets < cap])
            if letter == "?":
                assert position == len(letters)
                if r != len(rounds) - 1:
                    raise AssertionError(f"round {r} of {history!r} did not end")
                return "node", mover, legal, tuple(paid)
            action = {"f": FOLD, "c": CALL, "b": RAISE, "r": RAISE}[letter]
            assert legal[action], (history, letter)
            assert letter != "b" or bets == 0
            assert letter != "r" or bets > 0
            if letter == "f":
                assert r == len(rounds) - 1 and position == len(letters) - 1
                return "fold", mover, None, tuple(paid)
            if letter == "c":
                paid[mover] = max(paid)
                if position > 0:
                    last_mover = mover
                    assert position == len(letters) - 1, history
                    if r == game.n_rounds - 1:
                        return "showdown", -1, None, tuple(paid)
                    break
            else:
                paid[mover] = max(paid) + bet_sizes[r]
                bets += 1
            last_mover, mover = mover, 1 - mover
        else:  # pragma: no cover  (the "?" sentinel always returns or breaks)
            raise AssertionError(history)
    raise AssertionError(f"{history!r} continues past the last round")


def letter(action, bets):
    return "f" if action == FOLD else "c" if action == CALL else ("b" if bets == 0 else "r")


def spec_winner(game, mine, theirs, public):
    """+1, -1, 0 from seat 0's view."""
    if game.name == "leduc":
        if mine == public:
            return 1
        if theirs == public:
            return -1
    return int(np.sign(mine - theirs))


def rank_deals(game):
    """Every rank deal (private0, private1, public) a deck allows (public -1 in Kuhn)."""
    if game.name == "kuhn":
        return [(a, b, -1) for a, b in itertools.permutations(range(3), 2)]
    return [d for d in itertools.product(range(3), repeat=3) if not d[0] == d[1] == d[2]]


# ---------------------------------------------------------------------- Kuhn by hand
def test_kuhn_every_node_by_hand():
    g = KUHN
    assert (g.n_nodes, g.n_terminals, g.n_codes, g.n_rounds) == (4, 5, 9, 1)
    assert g.node_history == ("", "c", "b", "cb")
    assert g.node_player.tolist() == [0, 1, 1, 0]
    assert g.node_legal.tolist() == [[False, True, True], [False, True, True], [True, True, False],
                                     [True, True, False]]
    children = {g.node_history[n]: [g.history(int(c)) if c >= 0 else None for c in g.node_children[n]]
                for n in range(4)}
    assert children == {"": [None, "c", "b"], "c": [None, "cc", "cb"], "b": ["bf", "bc", None],
                        "cb": ["cbf", "cbc", None]}
    assert g.node_contributions.tolist() == [[1, 1], [1, 1], [2, 1], [1, 2]]
    assert g.terminal_history == ("cc", "bf", "bc", "cbf", "cbc")
    assert g.terminal_folder.tolist() == [-1, 1, -1, 0, -1]
    assert g.terminal_contributions.tolist() == [[1, 1], [2, 1], [2, 2], [1, 2], [2, 2]]
    # seat 0's chips with K against J, and with J against K
    assert [g.payoff(g.code(h), [2, 0]).item() for h in g.terminal_history] == [1, 1, 2, -1, 2]
    assert [g.payoff(g.code(h), [0, 2]).item() for h in g.terminal_history] == [-1, 1, -2, -1, -2]


# ---------------------------------------------------------------------- Leduc's nodes and the pots
def test_leducs_36_nodes_follow_the_code_layout():
    for g in (LEDUC, BLINDS):
        assert g.n_nodes == 36
        for i, history in enumerate(ROUND_NODES):
            assert g.node_history[i] == history and g.node_round[i] == 0
            for h, continuation in enumerate(CONTINUATIONS):
                node = 6 + 6 * h + i
                assert g.node_history[node] == continuation + "/" + history and g.node_round[node] == 1
                assert g.code(continuation + "/" + history) == node
        # the continuing round-1 histories lead to the first node of their round 2
        for h, continuation in enumerate(CONTINUATIONS):
            parent = g.code(continuation[:-1])
            assert g.node_children[parent, CALL] == 6 + 6 * h
    assert LEDUC.n_terminals == 4 + 5 * 9 and BLINDS.n_terminals == 6 + 5 * 11
    assert LEDUC.terminal_history[:4] == ("bf", "cbf", "brf", "cbrf")
    assert LEDUC.node_player.tolist() == [0, 1, 1, 0, 0, 1] * 6  # seat 0 opens every round
    assert LEDUC.node_legal[:6].tolist() == [[False, True, True], [False, True, True], [True, True, True],
                                             [True, True, True], [True, True, False], [True, True, False]]


@pytest.mark.parametrize("game", GAMES, ids=lambda g: f"{g.name}-{g.blinds}")
def test_every_node_and_terminal_agrees_with_the_rules_as_stated(game):
    seen_terminals = set()
    for node in range(game.n_nodes):
        kind, player, legal, paid = spec_outcome(game, game.node_history[node])
        assert kind == "node"
        assert game.node_player[node] == player
        assert game.node_legal[node].tolist() == legal.tolist()
        assert tuple(game.node_contributions[node]) == paid
        round_letters = game.node_history[node].rpartition("/")[2]
        bets = sum(c in "br" for c in round_letters)
        assert game.node_bets[node] == bets
        for action in range(3):
            child = int(game.node_children[node, action])
            if not legal[action]:
                assert child == -1
                continue
            history = game.node_history[node] + letter(action, bets)
            if action == CALL and round_letters and game.node_round[node] < game.n_rounds - 1:
                history += "/"  # a check or call that is not the round's first action: on to the next round
            outcome = spec_outcome(game, history)
            assert game.history(child) == history
            if outcome[0] == "node":
                assert child < game.n_nodes
            else:
                assert child >= game.n_nodes
                k = child - game.n_nodes
                seen_terminals.add(k)
                assert game.terminal_folder[k] == (outcome[1] if outcome[0] == "fold" else -1)
                assert tuple(game.terminal_contributions[k]) == outcome[3]
    assert seen_terminals == set(range(game.n_terminals))  # every terminal is a child of a node


def test_leduc_pots_by_hand():
    g = LEDUC
    pots = {"bf": (3, 1), "cbrf": (5, 3), "cc/cc": (1, 1), "bc/bc": (7, 7), "cbrc/cbrc": (13, 13),
            "brc/cbrf": (13, 9), "cc/brf": (5, 9)}
    for history, paid in pots.items():
        assert tuple(g.terminal_contributions[g.code(history) - g.n_nodes]) == paid, history
    assert g.node_contributions[g.code("cbrc/cbr")].tolist() == [13, 9]
    b = BLINDS
    pots = {"f": (1, 2), "cf": (2, 2), "bc/cc": (4, 4), "cbrc/cbrc": (14, 14), "cbc/cbrf": (8, 12)}
    for history, paid in pots.items():
        assert tuple(b.terminal_contributions[b.code(history) - b.n_nodes]) == paid, history
    # the largest pot a hand can reach: 13 each with antes, 14 each with blinds
    assert LEDUC.terminal_contributions.max() == 13 and BLINDS.terminal_contributions.max() == 14


def test_the_blinds_variant_differs_only_where_stated():
    assert [BLINDS.node_player[6 + 6 * h] for h in range(5)] == [0, 0, 1, 1, 0]  # after cc, bc, cbc, brc, cbrc
    assert BLINDS.node_legal[:, FOLD].all()  # rlcard offers fold everywhere
    assert BLINDS.node_contributions[ROOT].tolist() == [1, 2]
    assert BLINDS.node_bets.tolist() == LEDUC.node_bets.tolist()
    assert BLINDS.node_legal[:, RAISE].tolist() == LEDUC.node_legal[:, RAISE].tolist()
    assert BLINDS.node_history == LEDUC.node_history
    # at a showdown the blinds game's pot is the ante game's plus a chip from each seat
    for k, history in enumerate(LEDUC.terminal_history):
        if LEDUC.terminal_folder[k] < 0:
            other = BLINDS.code(history) - BLINDS.n_nodes
            assert (BLINDS.terminal_contributions[other] == LEDUC.terminal_contributions[k] + 1).all()


# ---------------------------------------------------------------------- the showdown and the payoffs
def test_the_showdown_pairs_beat_high_cards_and_equal_ranks_split():
    J, Q, K = 0, 1, 2
    assert LEDUC.showdown([J, K], Q).item() == -1  # high card
    assert LEDUC.showdown([J, K], J).item() == 1  # a pair of jacks beats a king
    assert LEDUC.showdown([K, J], J).item() == -1
    assert LEDUC.showdown([Q, Q], K).item() == 0  # equal ranks split
    assert LEDUC.showdown([Q, Q], J).item() == 0
    assert KUHN.showdown([Q, J]).item() == 1 and KUHN.showdown([J, K]).item() == -1
    for game in (KUHN, LEDUC):
        deals = np.array(rank_deals(game))
        public = deals[:, 2] if game.name == "leduc" else None
        got = game.showdown(deals[:, :2], public)
        assert got.tolist() == [spec_winner(game, *d) for d in deals.tolist()]
    # a split pot at the showdown gives nothing
    split = LEDUC.payoff(LEDUC.code("cbrc/cbrc"), [Q, Q], K)
    assert split.item() == 0.0


@pytest.mark.parametrize("game", GAMES, ids=lambda g: f"{g.name}-{g.blinds}")
def test_payoffs_are_zero_sum_and_agree_with_the_rules(game):
    deals = np.array(rank_deals(game))
    terminals = np.arange(game.n_nodes, game.n_codes)
    public = deals[:, None, 2] if game.name == "leduc" else None
    won = game.payoff(terminals[None, :], deals[:, None, :2], public)
    assert won.shape == (len(deals), game.n_terminals) and won.dtype == np.float64
    for i, (a, b, p) in enumerate(deals.tolist()):
        for k, code in enumerate(terminals):
            paid = game.terminal_contributions[k]
            pot = paid.sum()
            folder = game.terminal_folder[k]
            winner = spec_winner(game, a, b, p) if folder < 0 else (1 if folder == 1 else -1)
            share0 = pot if winner == 1 else 0 if winner == -1 else pot / 2
            share1 = pot - share0
            seat0, seat1 = share0 - paid[0], share1 - paid[1]
            assert seat0 + seat1 == 0  # zero-sum: the pot is shared out, nothing made or lost
            assert won[i, k] == seat0, (game.history(int(code)), a, b, p)
    # swapping the cards negates the showdowns (equal contributions there)
    showdowns = terminals[game.terminal_folder < 0]
    swapped = deals[:, [1, 0]]
    np.testing.assert_array_equal(
        game.payoff(showdowns[None, :], deals[:, None, :2], public),
        -game.payoff(showdowns[None, :], swapped[:, None, :], public))


def test_a_fold_in_round_one_needs_no_public_card():
    assert LEDUC.payoff(LEDUC.code("bf"), [0, 2], -1).item() == 1.0
    assert BLINDS.payoff(BLINDS.code("f"), [2, 2], -1).item() == -1.0
    with pytest.raises(ValueError, match="public_cards"):
        LEDUC.payoff(LEDUC.code("bc/cc"), [0, 2], -1)
    with pytest.raises(ValueError, match="public_cards"):
        LEDUC.payoff(LEDUC.code("bf"), [0, 2])


# ---------------------------------------------------------------------- batched against one by one
@pytest.mark.parametrize("game", GAMES, ids=lambda g: f"{g.name}-{g.blinds}")
def test_legal_actions_and_step_batched_equal_one_by_one(game):
    rng = np.random.default_rng(3)
    nodes = rng.integers(0, game.n_nodes, size=(4, 25))
    legal = game.legal_actions(nodes)
    assert legal.shape == (4, 25, 3) and legal.dtype == bool
    # a random legal action at every node
    scores = np.where(legal, rng.random(legal.shape), -1.0)
    actions = scores.argmax(axis=-1)
    following, terminal = game.step(nodes, actions)
    assert following.shape == terminal.shape == (4, 25)
    for index in np.ndindex(nodes.shape):
        node, action = int(nodes[index]), int(actions[index])
        assert game.legal_actions(node).tolist() == legal[index].tolist()
        one, done = game.step(node, action)
        assert one.shape == () and one.item() == following[index] and done.item() == terminal[index]
        assert one.item() == game.node_children[node, action]
    np.testing.assert_array_equal(terminal, following >= game.n_nodes)
    assert game.step(np.zeros((0, 3), dtype=int), np.zeros((0, 3), dtype=int))[0].shape == (0, 3)


@pytest.mark.parametrize("game", GAMES, ids=lambda g: f"{g.name}-{g.blinds}")
def test_random_hands_played_in_batch_end_at_terminals_within_the_depth(game):
    rng = np.random.default_rng(0)
    codes = np.zeros(5000, dtype=np.int64)
    for _ in range(4 * game.n_rounds):
        active = codes < game.n_nodes
        if not active.any():
            break
        legal = game.legal_actions(codes[active])
        actions = np.where(legal, rng.random(legal.shape), -1.0).argmax(axis=-1)
        codes[active] = game.step(codes[active], actions)[0]
    assert (codes >= game.n_nodes).all()
    assert set(codes.tolist()) == set(range(game.n_nodes, game.n_codes))  # every terminal reached


# ---------------------------------------------------------------------- deals and information sets
@pytest.mark.parametrize("game", (KUHN, LEDUC), ids=lambda g: g.name)
def test_the_deal_matches_its_table(game):
    private, public = game.deal(0, (60_000,))
    assert private.shape == (60_000, 2) and public.shape == (60_000,)
    assert private.dtype == public.dtype == np.int64
    if game.name == "kuhn":
        assert (public == -1).all() and (private[:, 0] != private[:, 1]).all()
        rows = np.c_[private, public]
    else:
        assert not np.any((private[:, 0] == private[:, 1]) & (private[:, 0] == public))
        rows = np.c_[private, public]
    table = np.c_[game.deal_private, game.deal_public]
    index = {tuple(row): i for i, row in enumerate(table.tolist())}
    counts = np.bincount([index[tuple(r)] for r in rows.tolist()], minlength=len(table))
    assert chisquare(counts, 60_000 * game.deal_probability).pvalue > 1e-3
    assert game.deal_probability.sum() == pytest.approx(1.0)
    same = game.deal(np.random.default_rng(5), (2, 3))
    again = game.deal(5, (2, 3))
    np.testing.assert_array_equal(same[0], again[0])
    assert same[0].shape == (2, 3, 2) and game.deal(1)[0].shape == (2,)


def test_the_deal_table_by_hand():
    assert KUHN.n_deals == 6 and np.allclose(KUHN.deal_probability, 1 / 6)
    assert LEDUC.n_deals == 24
    probability = {tuple(r): p for r, p in zip(np.c_[LEDUC.deal_private, LEDUC.deal_public].tolist(),
                                               LEDUC.deal_probability, strict=True)}
    assert probability[(0, 1, 2)] == pytest.approx(8 / 120)
    assert probability[(0, 0, 2)] == pytest.approx(4 / 120)
    assert probability[(0, 2, 0)] == pytest.approx(4 / 120)
    assert (1, 1, 1) not in probability


def test_the_information_set_codes():
    assert n_infosets(KUHN) == KUHN.n_infosets == 48 and n_infosets(LEDUC) == 432
    assert int(KUHN.infoset_exists.sum()) == 12 and int(LEDUC.infoset_exists.sum()) == 288
    assert int(BLINDS.infoset_exists.sum()) == 288
    for seat in (0, 1):
        assert int((LEDUC.infoset_player == seat).sum()) == 144
        assert int((KUHN.infoset_player == seat).sum()) == 6
    # the formula, batched
    nodes = np.arange(36)
    codes = LEDUC.infosets(nodes, 2, 1)
    expected = [(2 * 4 + (2 if LEDUC.node_round[n] else 0)) * 36 + n for n in nodes]
    assert codes.tolist() == expected
    assert LEDUC.infosets(LEDUC.code("b"), 1, -1).item() == (1 * 4 + 0) * 36 + 2  # the public card not shown yet
    assert KUHN.infosets(3, 0).item() == 3 and KUHN.infosets(1, 2).item() == 2 * 4 * 4 + 1
    for g in (KUHN, LEDUC):
        codes = np.flatnonzero(g.infoset_exists)
        back = g.infosets(g.infoset_node[codes], g.infoset_rank[codes],
                          g.infoset_public[codes] - 1 if g.name == "leduc" else None)
        np.testing.assert_array_equal(back, codes)
        np.testing.assert_array_equal(g.infoset_legal[codes], g.node_legal[g.infoset_node[codes]])
        assert not g.infoset_legal[~g.infoset_exists].any()
    with pytest.raises(ValueError, match="public_cards"):
        LEDUC.infosets(LEDUC.code("cc/"), 0, -1)


# ---------------------------------------------------------------------- the object and the refusals
def test_the_game_is_a_frozen_hashable_value_with_read_only_tables():
    assert PokerGame("leduc") == LEDUC and hash(PokerGame("leduc")) == hash(LEDUC) and LEDUC != BLINDS
    assert PokerGame("leduc", blinds=[1, 2]).blinds == (1, 2)
    with pytest.raises(dataclasses.FrozenInstanceError):
        LEDUC.name = "kuhn"  # type: ignore[misc]
    for array in (LEDUC.node_children, LEDUC.node_legal, LEDUC.terminal_contributions, LEDUC.deal_probability,
                  LEDUC.infoset_legal):
        with pytest.raises(ValueError):
            array[0] = 0
    assert repr(LEDUC) == "PokerGame(name='leduc', blinds=None)"


def test_bad_arguments_are_refused_naming_them():
    with pytest.raises(ValueError, match="name"):
        PokerGame("holdem")
    with pytest.raises(TypeError, match="name"):
        PokerGame(3)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="blinds"):
        PokerGame("kuhn", blinds=(1, 2))
    with pytest.raises(ValueError, match="blinds"):
        PokerGame("leduc", blinds=(2, 4))
    with pytest.raises(TypeError, match="blinds"):
        PokerGame("leduc", blinds="12")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="blinds"):
        PokerGame("leduc", blinds=(1.0, 2.0))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="nodes"):
        LEDUC.legal_actions([0, 36])
    with pytest.raises(TypeError, match="nodes"):
        LEDUC.legal_actions([0.5])
    with pytest.raises(ValueError, match="nodes"):
        KUHN.step(KUHN.n_nodes, 1)  # a terminal code is not a decision node
    with pytest.raises(ValueError, match=r"actions must be legal.*node 0 \(''\)"):
        LEDUC.step([2, 0], [0, 0])  # fold is legal at "b", not at the root
    with pytest.raises(ValueError, match=r"actions must be legal.*node 2 \('b'\)"):
        KUHN.step([0, 2], [2, 2])  # no raise in Kuhn
    with pytest.raises(ValueError, match="actions"):
        LEDUC.step([0, 1], [1])
    with pytest.raises(ValueError, match="actions"):
        LEDUC.step(0, 3)
    with pytest.raises(ValueError, match="terminals"):
        LEDUC.payoff(0, [0, 1], 2)
    with pytest.raises(ValueError, match="private_cards"):
        LEDUC.payoff(LEDUC.code("bf"), [0, 3], 2)
    with pytest.raises(ValueError, match="private_cards"):
        LEDUC.payoff(LEDUC.code("bf"), [0, 1, 2], 2)
    with pytest.raises(ValueError, match="private_cards"):
        KUHN.payoff(KUHN.code("cc"), [1, 1])
    with pytest.raises(ValueError, match="public_cards"):
        KUHN.payoff(KUHN.code("cc"), [1, 2], 0)
    with pytest.raises(ValueError, match="Leduc deal"):
        LEDUC.showdown([1, 1], 1)
    with pytest.raises(ValueError, match="shapes"):
        LEDUC.payoff([LEDUC.n_nodes] * 3, [[0, 1]] * 2, 2)
    with pytest.raises(ValueError, match="history"):
        LEDUC.code("cr")
    with pytest.raises(ValueError, match="batch_shape"):
        LEDUC.deal(0, (-1,))
    with pytest.raises(TypeError, match="random_state"):
        LEDUC.deal("seed")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="game"):
        n_infosets("leduc")  # type: ignore[arg-type]


def test_the_docstring_examples_run():
    failures, _ = doctest.testmod(mtfactors.envs.poker_rules, verbose=False)
    assert failures == 0


# ---------------------------------------------------------------------- the blinds variant against rlcard
RLCARD_ACTIONS = {"fold": FOLD, "check": CALL, "call": CALL, "raise": RAISE}
RANK_OF = {"J": 0, "Q": 1, "K": 2}
MAX_DECISIONS = 8


def play_rlcard(n_hands, seed):
    """``n_hands`` hands of rlcard's ``leduc-holdem`` with uniformly random legal actions, recorded in our seats
    (seat 0 is rlcard's first to act, the small blind) and our action indices."""
    env = rlcard.make("leduc-holdem", config={"seed": seed})
    rng = np.random.default_rng(seed)
    legal = np.zeros((n_hands, MAX_DECISIONS, 3), dtype=bool)
    actions = np.full((n_hands, MAX_DECISIONS), -1, dtype=np.int64)
    seats = np.full((n_hands, MAX_DECISIONS), -1, dtype=np.int64)
    chips = np.zeros((n_hands, MAX_DECISIONS, 2), dtype=np.int64)
    lengths = np.zeros(n_hands, dtype=np.int64)
    private = np.zeros((n_hands, 2), dtype=np.int64)
    public = np.full(n_hands, -1, dtype=np.int64)
    payoffs = np.zeros((n_hands, 2))
    for hand in range(n_hands):
        _, first = env.reset()
        order = (first, 1 - first)
        game = env.game
        k = 0
        while not env.is_over():
            names = game.get_legal_actions()
            for name in names:
                legal[hand, k, RLCARD_ACTIONS[name]] = True
            seats[hand, k] = order.index(game.game_pointer)
            chips[hand, k] = [game.players[p].in_chips for p in order]
            chosen = names[int(rng.integers(len(names)))]
            actions[hand, k] = RLCARD_ACTIONS[chosen]
            env.step(chosen, raw_action=True)
            k += 1
        lengths[hand] = k
        private[hand] = [RANK_OF[game.players[p].hand.rank] for p in order]
        if game.public_card is not None:
            public[hand] = RANK_OF[game.public_card.rank]
        payoffs[hand] = np.asarray(env.get_payoffs())[list(order)]
    return legal, actions, seats, chips, lengths, private, public, payoffs


@pytest.mark.parametrize("seed", [0, 1])
def test_the_blinds_variant_replays_rlcards_leduc_hand_by_hand(seed):
    start = time.perf_counter()
    n_hands = 10_000
    legal, actions, seats, chips, lengths, private, public, payoffs = play_rlcard(n_hands, seed)
    game = BLINDS
    assert lengths.max() <= MAX_DECISIONS
    codes = np.full(n_hands, ROOT, dtype=np.int64)
    visited = {ROOT}
    for k in range(MAX_DECISIONS):
        active = k < lengths
        nodes = codes[active]
        assert (nodes < game.n_nodes).all()  # rlcard still plays: so do we
        np.testing.assert_array_equal(game.legal_actions(nodes), legal[active, k])
        np.testing.assert_array_equal(game.node_player[nodes], seats[active, k])
        np.testing.assert_array_equal(game.node_contributions[nodes], chips[active, k])
        codes[active], _ = game.step(nodes, actions[active, k])
        visited.update(codes[active].tolist())
    assert (codes >= game.n_nodes).all()  # rlcard's hands are over: ours too
    assert visited == set(range(game.n_codes))  # every node and terminal history came up
    # rlcard deals the public card only when round 1 ends without a fold
    round_two = game.terminal_round[codes - game.n_nodes] > 0
    assert ((public >= 0) == (round_two | (game.terminal_folder[codes - game.n_nodes] < 0))).all()
    won = game.payoff(codes, private, public)
    big_blind = game.blinds[1] if game.blinds else 1
    np.testing.assert_array_equal(won / big_blind, payoffs[:, 0])  # rlcard's payoffs are in big blinds
    np.testing.assert_array_equal(payoffs[:, 0], -payoffs[:, 1])
    folded_at_once = codes == game.code("f")
    assert folded_at_once.any() and (payoffs[folded_at_once, 0] == -0.5).all()
    assert time.perf_counter() - start < 20.0
