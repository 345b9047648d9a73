"""Kuhn poker and Leduc Hold'em (Southey et al. 2005, "Bayes' Bluff"): the rules as tables and batched functions.

Two-player zero-sum poker games small enough to solve exactly; the machinery
of a population-of-opponents domain. :class:`PokerGame` holds the whole
betting tree of one game as arrays (the node table and the terminal table)
and the batched functions that walk it: :meth:`PokerGame.legal_actions`,
:meth:`PokerGame.step`, :meth:`PokerGame.payoff`, :meth:`PokerGame.deal` and
:meth:`PokerGame.infosets`. The exact solvers (equilibrium, best response,
exploitability) are :mod:`mtfactors.planning.poker_solvers`.

Encodings (other code relies on them):

* Actions: 0 fold, 1 check/call, 2 bet/raise (:data:`FOLD`, :data:`CALL`, :data:`RAISE`).
* Cards are ranks: J = 0, Q = 1, K = 2. A public card of -1 means none (not dealt yet, or Kuhn).
* Betting histories of a round are strings of ``c`` (check/call), ``b`` (bet), ``r`` (raise) and ``f`` (fold);
  a history of both rounds joins them with ``/`` (``"bc/cb"``).
* Node codes: Kuhn 0..3 for :data:`ROUND_NODES` ``["", "c", "b", "cb"]``; Leduc, round 1: ``i`` in 0..5 for
  ``["", "c", "b", "cb", "br", "cbr"]``, round 2: ``6 + 6 * h + i`` where ``h`` in 0..4 indexes the round-1
  history that continued, :data:`CONTINUATIONS` ``["cc", "bc", "cbc", "brc", "cbrc"]`` (36 nodes).
* Terminal codes follow the node codes: ``n_nodes, n_nodes + 1, ...``, in the order in which a scan of the
  nodes in code order, and of each node's actions 0, 1, 2, first reaches them (``terminal_history`` names
  them; :meth:`PokerGame.code` finds one).
* Information set code: ``(private_rank * 4 + public) * n_nodes + node``, ``public`` = public rank + 1 (0 at
  the round-1 nodes, where the public card is not shown yet, and in Kuhn). :func:`n_infosets` is the size of
  this code space (the rows of a strategy array); ``infoset_exists`` marks the codes that occur.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .._validation import RandomState, check_actions, check_batch_shape, check_choice, check_random_state, integer_array

__all__ = [
    "CALL",
    "CONTINUATIONS",
    "FOLD",
    "GAMES",
    "RAISE",
    "RANKS",
    "ROOT",
    "ROUND_NODES",
    "PokerGame",
    "n_infosets",
]

#: The games known by name.
GAMES = ("kuhn", "leduc")
#: The action indices.
FOLD, CALL, RAISE = 0, 1, 2
#: The rank names, index = rank.
RANKS = ("J", "Q", "K")
#: The decision histories of one betting round, in node-code order (Kuhn: the first 4).
ROUND_NODES = ("", "c", "b", "cb", "br", "cbr")
#: The round-1 histories of Leduc that continue to round 2, in the order of their index ``h``.
CONTINUATIONS = ("cc", "bc", "cbc", "brc", "cbrc")
#: The code of the first decision node of every hand.
ROOT = 0

_N_ACTIONS = 3
_N_PUBLIC = 4  # public rank + 1, 0 for none


def _readonly(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


def _check_int_array(values: ArrayLike, name: str, low: int, high: int, what: str) -> np.ndarray:
    """``values`` as an int64 array of integers in ``[low, high]`` (``what`` names the range in the message)."""
    array = integer_array(values, name, "an array of integer codes")
    if array.size and (array.min() < low or array.max() > high):
        bad = array[(array < low) | (array > high)].ravel()[0]
        raise ValueError(f"{name} must be {what} (in [{low}, {high}]), got {bad}")
    return array


def _broadcast(name_shapes: list[tuple[str, tuple[int, ...]]]) -> tuple[int, ...]:
    try:
        return np.broadcast_shapes(*(shape for _, shape in name_shapes))
    except ValueError:
        shown = ", ".join(f"{name} {shape}" for name, shape in name_shapes)
        raise ValueError(f"the shapes do not broadcast: {shown}") from None


@dataclass(frozen=True)
class PokerGame:
    """
    Kuhn poker or Leduc Hold'em, two players, as tables and batched functions.

    ## The rules

    Actions are 0 fold, 1 check/call, 2 bet/raise. Fold is legal only when
    facing a bet, bet/raise only while the round's bet count is below the cap.
    Seat 0 acts first in every round, then the seats alternate.

    | Game  | Deck             | Cards                                      | Ante | Bet sizes | Bets per round |
    |-------|------------------|--------------------------------------------|------|-----------|----------------|
    | Kuhn  | J, Q, K          | one private each                           | 1    | 1         | 1 (no raise)   |
    | Leduc | J, J, Q, Q, K, K | one private each, one public after round 1 | 1    | 2, then 4 | 2 (bet, raise) |

    A round ends when a check or call is not its first action (``cc``, ``bc``,
    ``cbc``, ``brc``, ``cbrc``: on to the next round, or the showdown after
    the last) or with a fold (``bf``, ``cbf``, ``brf``, ``cbrf``: the other
    seat takes the pot). At the showdown, in Leduc a private card of the
    public card's rank wins, else the higher rank; equal ranks split the pot.
    In Kuhn the higher card wins.

    ## The blinds variant (Leduc only, for the cross-check against rlcard)

    ``blinds=(1, 2)`` reproduces rlcard's ``leduc-holdem`` (rlcard 1.2,
    ``rlcard/games/leducholdem`` and the limit hold'em round it reuses), with
    seat 0 the small blind (rlcard draws which of its players that is, and
    that player acts first). What differs from the ante game:

    * No antes: seat 0 posts 1, seat 1 posts 2 (and 1 and 2 for the hands of :meth:`payoff`).
      Seat 0's first action therefore faces a bet: it folds, calls (1 chip, written ``c``) or raises by 2
      (to 4, written ``b``). The blinds count as no bet: two raises per round all the same (rlcard's
      ``allowed_raise_num = 2``); raises are by 2 in round 1 and by 4 in round 2, as in the ante game.
    * Fold is legal at every decision, also when a check is possible (rlcard offers it): hence the fold
      histories ``f`` and ``cf`` of either round, besides those of the ante game.
    * Round 2 starts with the seat after the last to act in round 1 (rlcard keeps its turn pointer): seat 0
      after ``cc``, ``bc``, ``cbrc``, seat 1 after ``cbc``, ``brc``.
    * rlcard reports payoffs in big blinds, chips / 2; :meth:`payoff` gives chips (divide by
      ``blinds[1]``).

    The histories, the node codes and the showdown are the ante game's.

    Parameters
    ----------
    name : {"kuhn", "leduc"}
    blinds : None or (1, 2), default None
        None: the ante game (the default, and what everything else studies); ``(1, 2)``: the blinds variant
        of Leduc above.

    Attributes
    ----------
    n_rounds : int
        1 (Kuhn) or 2 (Leduc).
    deck_size : int
        3 or 6 cards; card ``c`` has rank ``c`` (Kuhn) or ``c // 2`` (Leduc).
    n_nodes, n_terminals : int
        Decision nodes (4 or 36) and terminal histories (Kuhn 5, Leduc 49, the blinds variant 61).
    n_codes : int
        ``n_nodes + n_terminals``: a history code is a node code or a terminal code.
    node_round : ndarray of int64, shape (n_nodes,)
        The round of each node, 0 or 1.
    node_history : tuple of str
        The betting history of each node, both rounds (``"bc/cb"``).
    node_player : ndarray of int64, shape (n_nodes,)
        The seat to act.
    node_legal : ndarray of bool, shape (n_nodes, 3)
        The legal actions.
    node_children : ndarray of int64, shape (n_nodes, 3)
        The history code each action leads to, -1 if illegal: a node code (< ``n_nodes``) or a terminal code.
    node_contributions : ndarray of int64, shape (n_nodes, 2)
        Chips each seat has put in the pot (antes or blinds included) on reaching the node.
    node_bets : ndarray of int64, shape (n_nodes,)
        Bets and raises made so far in the node's round.
    terminal_history : tuple of str
        The history of each terminal code ``n_nodes + k`` (index ``k``).
    terminal_round : ndarray of int64, shape (n_terminals,)
    terminal_folder : ndarray of int64, shape (n_terminals,)
        The seat that folded, -1 at a showdown.
    terminal_contributions : ndarray of int64, shape (n_terminals, 2)
        Chips each seat put in the pot.
    infoset_exists : ndarray of bool, shape (n_infosets,)
        The information-set codes that occur (Kuhn 12, Leduc 288): public 0 at the round-1 nodes, 1..3 at
        the round-2 nodes.
    infoset_player, infoset_node, infoset_rank, infoset_public : ndarray of int64, shape (n_infosets,)
        Each code decoded (``infoset_public`` = public rank + 1); ``infoset_player`` is -1 where the code does
        not occur.
    infoset_legal : ndarray of bool, shape (n_infosets, 3)
        The legal actions at each code (all False where it does not occur).
    deal_private : ndarray of int64, shape (n_deals, 2)
    deal_public : ndarray of int64, shape (n_deals,)
    deal_probability : ndarray of float64, shape (n_deals,)
        Every distinct deal of ranks with its probability (Kuhn: the 6 ordered pairs, public -1; Leduc: the 24
        possible rank triples: 8/120 for three ranks, 4/120 for a pair and another).

    Every array is read-only.

    Examples
    --------
    >>> from mtfactors.envs.poker_rules import PokerGame
    >>> kuhn = PokerGame("kuhn")
    >>> kuhn.node_history, kuhn.terminal_history
    (('', 'c', 'b', 'cb'), ('cc', 'bf', 'bc', 'cbf', 'cbc'))
    >>> nodes, terminal = kuhn.step([0, 0], [1, 2])
    >>> nodes.tolist(), terminal.tolist()
    ([1, 2], [False, False])
    >>> kuhn.payoff(kuhn.code("cbc"), [2, 0]).item()
    2.0
    >>> leduc = PokerGame("leduc")
    >>> leduc.n_nodes, leduc.n_terminals, int(leduc.infoset_exists.sum())
    (36, 49, 288)
    """

    name: str
    blinds: tuple[int, int] | None = None

    n_rounds: int = field(init=False, repr=False, compare=False)
    deck_size: int = field(init=False, repr=False, compare=False)
    bet_sizes: tuple[int, ...] = field(init=False, repr=False, compare=False)
    max_bets: int = field(init=False, repr=False, compare=False)
    n_nodes: int = field(init=False, repr=False, compare=False)
    n_terminals: int = field(init=False, repr=False, compare=False)
    n_codes: int = field(init=False, repr=False, compare=False)
    node_round: np.ndarray = field(init=False, repr=False, compare=False)
    node_history: tuple[str, ...] = field(init=False, repr=False, compare=False)
    node_player: np.ndarray = field(init=False, repr=False, compare=False)
    node_legal: np.ndarray = field(init=False, repr=False, compare=False)
    node_children: np.ndarray = field(init=False, repr=False, compare=False)
    node_contributions: np.ndarray = field(init=False, repr=False, compare=False)
    node_bets: np.ndarray = field(init=False, repr=False, compare=False)
    terminal_history: tuple[str, ...] = field(init=False, repr=False, compare=False)
    terminal_round: np.ndarray = field(init=False, repr=False, compare=False)
    terminal_folder: np.ndarray = field(init=False, repr=False, compare=False)
    terminal_contributions: np.ndarray = field(init=False, repr=False, compare=False)
    infoset_exists: np.ndarray = field(init=False, repr=False, compare=False)
    infoset_player: np.ndarray = field(init=False, repr=False, compare=False)
    infoset_node: np.ndarray = field(init=False, repr=False, compare=False)
    infoset_rank: np.ndarray = field(init=False, repr=False, compare=False)
    infoset_public: np.ndarray = field(init=False, repr=False, compare=False)
    infoset_legal: np.ndarray = field(init=False, repr=False, compare=False)
    deal_private: np.ndarray = field(init=False, repr=False, compare=False)
    deal_public: np.ndarray = field(init=False, repr=False, compare=False)
    deal_probability: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str):
            raise TypeError(f"name must be a str, one of {GAMES}, got {type(self.name).__name__}")
        check_choice(self.name, "name", GAMES)
        blinds = self._check_blinds(self.blinds)
        kuhn = self.name == "kuhn"
        set_ = object.__setattr__
        set_(self, "blinds", blinds)
        set_(self, "n_rounds", 1 if kuhn else 2)
        set_(self, "deck_size", 3 if kuhn else 6)
        set_(self, "bet_sizes", (1,) if kuhn else (2, 4))
        set_(self, "max_bets", 1 if kuhn else 2)
        self._build_tree()
        self._build_infosets()
        self._build_deals()

    def _check_blinds(self, blinds: Any) -> tuple[int, int] | None:
        if blinds is None:
            return None
        if isinstance(blinds, (str, bytes)) or not hasattr(blinds, "__len__"):
            raise TypeError(f"blinds must be None or (1, 2), got {blinds!r}")
        items = tuple(blinds)
        if any(isinstance(v, bool) or not isinstance(v, numbers.Integral) for v in items):
            raise TypeError(f"blinds must be None or (1, 2), got {blinds!r}")
        if tuple(int(v) for v in items) != (1, 2):
            raise ValueError(f"blinds must be None or (1, 2) (rlcard's Leduc), got {blinds!r}")
        if self.name != "leduc":
            raise ValueError(f"blinds=(1, 2) is a variant of Leduc only, got name={self.name!r}")
        return (1, 2)

    # ------------------------------------------------------------------ build
    def _build_tree(self) -> None:
        """The node and terminal tables, from the rules of one round walked letter by letter."""
        blinds = self.blinds is not None
        start = (1, 2) if blinds else (1, 1)
        n_round_nodes = 6 if self.n_rounds == 2 else 4
        n_nodes = n_round_nodes * (1 + (len(CONTINUATIONS) if self.n_rounds == 2 else 0))
        rounds = np.zeros(n_nodes, dtype=np.int64)
        histories = [""] * n_nodes
        players = np.zeros(n_nodes, dtype=np.int64)
        legal = np.zeros((n_nodes, _N_ACTIONS), dtype=bool)
        contributions = np.zeros((n_nodes, 2), dtype=np.int64)
        bets = np.zeros(n_nodes, dtype=np.int64)
        # (kind, round-1 history, round-2 history, last mover) of each action's outcome, resolved to codes below
        outcomes: list[list[tuple[str, str, str, int, tuple[int, int]] | None]] = [
            [None] * _N_ACTIONS for _ in range(n_nodes)]

        def walk(round_index: int, first: int, begin: tuple[int, int], history: str) -> dict[str, Any]:
            """The state of a round after ``history`` (letters), from the round's first mover and contributions."""
            paid = list(begin)
            mover, count, last = first, 0, -1
            for position, letter in enumerate(history):
                if letter == "c":
                    paid[mover] = max(paid)
                    if position > 0:  # a check or call that is not the round's first action ends it
                        return {"end": "continue", "paid": tuple(paid), "last": mover}
                elif letter in "br":
                    paid[mover] = max(paid) + self.bet_sizes[round_index]
                    count += 1
                else:  # "f"
                    return {"end": "fold", "paid": tuple(paid), "last": mover}
                last, mover = mover, 1 - mover
            return {"end": None, "paid": tuple(paid), "mover": mover, "bets": count, "last": last}

        def letter_of(action: int, count: int) -> str:
            return "f" if action == FOLD else "c" if action == CALL else ("b" if count == 0 else "r")

        def round_nodes(round_index: int, first: int, begin: tuple[int, int], offset: int, prefix: str) -> None:
            for i, history in enumerate(ROUND_NODES[:n_round_nodes]):
                node = offset + i
                state = walk(round_index, first, begin, history)
                rounds[node] = round_index
                histories[node] = prefix + history
                players[node] = state["mover"]
                contributions[node] = state["paid"]
                bets[node] = state["bets"]
                facing = state["paid"][state["mover"]] < max(state["paid"])
                legal[node] = (facing or blinds, True, state["bets"] < self.max_bets)
                for action in np.flatnonzero(legal[node]):
                    after = history + letter_of(int(action), state["bets"])
                    result = walk(round_index, first, begin, after)
                    kind = "node" if result["end"] is None else result["end"]
                    outcomes[node][action] = (kind, prefix, after, result["last"], result["paid"])

        round_nodes(0, 0, start, 0, "")
        if self.n_rounds == 2:
            for h, continuation in enumerate(CONTINUATIONS):
                state = walk(0, 0, start, continuation)
                first = 1 - state["last"] if blinds else 0
                round_nodes(1, first, state["paid"], n_round_nodes * (1 + h), continuation + "/")

        children = np.full((n_nodes, _N_ACTIONS), -1, dtype=np.int64)
        terminal_history: list[str] = []
        terminal_round: list[int] = []
        terminal_folder: list[int] = []
        terminal_paid: list[tuple[int, int]] = []
        for node in range(n_nodes):
            for action in range(_N_ACTIONS):
                outcome = outcomes[node][action]
                if outcome is None:
                    continue
                kind, prefix, after, last, paid = outcome
                round_index = int(rounds[node])
                if kind == "node":
                    children[node, action] = self._node_code(prefix, after, n_round_nodes)
                elif kind == "continue" and round_index + 1 < self.n_rounds:
                    children[node, action] = n_round_nodes * (1 + CONTINUATIONS.index(after))
                else:
                    children[node, action] = n_nodes + len(terminal_history)
                    terminal_history.append(prefix + after)
                    terminal_round.append(round_index)
                    terminal_folder.append(last if kind == "fold" else -1)
                    terminal_paid.append(paid)

        set_ = object.__setattr__
        set_(self, "n_nodes", n_nodes)
        set_(self, "n_terminals", len(terminal_history))
        set_(self, "n_codes", n_nodes + len(terminal_history))
        set_(self, "node_round", _readonly(rounds))
        set_(self, "node_history", tuple(histories))
        set_(self, "node_player", _readonly(players))
        set_(self, "node_legal", _readonly(legal))
        set_(self, "node_children", _readonly(children))
        set_(self, "node_contributions", _readonly(contributions))
        set_(self, "node_bets", _readonly(bets))
        set_(self, "terminal_history", tuple(terminal_history))
        set_(self, "terminal_round", _readonly(np.array(terminal_round, dtype=np.int64)))
        set_(self, "terminal_folder", _readonly(np.array(terminal_folder, dtype=np.int64)))
        set_(self, "terminal_contributions", _readonly(np.array(terminal_paid, dtype=np.int64).reshape(-1, 2)))

    @staticmethod
    def _node_code(prefix: str, history: str, n_round_nodes: int) -> int:
        offset = 0 if not prefix else n_round_nodes * (1 + CONTINUATIONS.index(prefix[:-1]))
        return offset + ROUND_NODES.index(history)

    def _build_infosets(self) -> None:
        codes = np.arange(n_infosets(self))
        node = codes % self.n_nodes
        public = (codes // self.n_nodes) % _N_PUBLIC
        rank = codes // (_N_PUBLIC * self.n_nodes)
        exists = np.where(self.node_round[node] == 0, public == 0, public >= 1)
        set_ = object.__setattr__
        set_(self, "infoset_exists", _readonly(exists))
        set_(self, "infoset_player", _readonly(np.where(exists, self.node_player[node], -1)))
        set_(self, "infoset_node", _readonly(node))
        set_(self, "infoset_rank", _readonly(rank))
        set_(self, "infoset_public", _readonly(public))
        set_(self, "infoset_legal", _readonly(self.node_legal[node] & exists[:, None]))

    def _build_deals(self) -> None:
        cards = np.arange(self.deck_size)
        ranks = cards if self.name == "kuhn" else cards // 2
        n_cards = 3 if self.name == "leduc" else 2
        grid = np.stack(np.meshgrid(*([cards] * n_cards), indexing="ij"), -1).reshape(-1, n_cards)
        distinct = np.array([len(set(row)) == n_cards for row in grid.tolist()])
        rank_rows = ranks[grid[distinct]]
        unique, counts = np.unique(rank_rows, axis=0, return_counts=True)
        set_ = object.__setattr__
        set_(self, "deal_private", _readonly(unique[:, :2].copy()))
        set_(self, "deal_public", _readonly(unique[:, 2].copy() if n_cards == 3 else np.full(len(unique), -1)))
        set_(self, "deal_probability", _readonly(counts / counts.sum()))

    # ------------------------------------------------------------------ look-ups
    @property
    def n_infosets(self) -> int:
        """The size of the information-set code space, ``3 * 4 * n_nodes`` (48, 432): the rows of a strategy."""
        return n_infosets(self)

    @property
    def n_deals(self) -> int:
        """The number of distinct rank deals (6 or 24)."""
        return int(self.deal_probability.size)

    def code(self, history: str) -> int:
        """The history code (node or terminal) of a history string, e.g. ``"bc/cb"``.

        Raises
        ------
        ValueError
            If ``history`` is not a decision or terminal history of the game.
        """
        if not isinstance(history, str):
            raise TypeError(f"history must be a str, got {type(history).__name__}")
        if history in self.node_history:
            return self.node_history.index(history)
        if history in self.terminal_history:
            return self.n_nodes + self.terminal_history.index(history)
        raise ValueError(f"history must be a history of {self.name}, got {history!r}")

    def history(self, code: int) -> str:
        """The history string of a history code (node or terminal)."""
        code = int(_check_int_array(code, "code", 0, self.n_codes - 1, "a history code"))
        return self.node_history[code] if code < self.n_nodes else self.terminal_history[code - self.n_nodes]

    # ------------------------------------------------------------------ batched rules
    def check_nodes(self, nodes: ArrayLike, name: str = "nodes") -> np.ndarray:
        """``nodes`` as an int64 array of decision-node codes in ``[0, n_nodes)``, else a ValueError/TypeError."""
        return _check_int_array(nodes, name, 0, self.n_nodes - 1, "decision-node codes")

    def legal_actions(self, nodes: ArrayLike) -> np.ndarray:
        """The legal actions at decision nodes.

        Parameters
        ----------
        nodes : int array of shape (...)
            Decision-node codes.

        Returns
        -------
        ndarray of bool, shape (..., 3)
        """
        return self.node_legal[self.check_nodes(nodes)]

    def step(self, nodes: ArrayLike, actions: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """One action at each of a batch of decision nodes.

        Parameters
        ----------
        nodes : int array of shape (...)
            Decision-node codes.
        actions : int array of shape (...)
            Legal actions (0 fold, 1 check/call, 2 bet/raise).

        Returns
        -------
        next_codes : ndarray of int64, shape (...)
            The history code reached: a node code, or a terminal code ``>= n_nodes``.
        terminal : ndarray of bool, shape (...)
            ``next_codes >= n_nodes``.

        Raises
        ------
        ValueError
            If an action is illegal at its node (the first such is named).
        """
        node = self.check_nodes(nodes)
        action = check_actions(actions, _N_ACTIONS, node.shape)
        following = self.node_children[node, action]
        illegal = following < 0
        if np.any(illegal):
            where = np.argwhere(illegal)[0]
            bad_node = int(node[tuple(where)])
            raise ValueError(f"actions must be legal: action {int(action[tuple(where)])} is illegal at node "
                             f"{bad_node} ({self.node_history[bad_node]!r}), index {tuple(int(i) for i in where)}")
        return following, following >= self.n_nodes

    def check_cards(self, private_cards: ArrayLike, public_cards: ArrayLike | None = None, *,
                    allow_no_public: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Validated ranks: ``private_cards`` (..., 2) and ``public_cards`` (...), a legal deal of the game.

        ``public_cards`` may be None in Kuhn (it has none: -1); in Leduc it is required, -1 only where
        ``allow_no_public`` (not dealt yet). No rank may be held three times in Leduc, twice in Kuhn.

        Returns
        -------
        private : ndarray of int64, shape (..., 2)
        public : ndarray of int64, shape (...)
        """
        private = _check_int_array(private_cards, "private_cards", 0, 2, "ranks 0 (J), 1 (Q) or 2 (K)")
        if private.ndim < 1 or private.shape[-1] != 2:
            raise ValueError(f"private_cards must have shape (..., 2), got shape {private.shape}")
        if self.name == "kuhn":
            if public_cards is None:
                public = np.full(private.shape[:-1], -1, dtype=np.int64)
            else:
                public = _check_int_array(public_cards, "public_cards", -1, -1, "-1 in Kuhn (no public card)")
            if np.any(private[..., 0] == private[..., 1]):
                raise ValueError("private_cards must be two different ranks in Kuhn (a deck of one of each)")
            return private, public
        if public_cards is None:
            raise ValueError("public_cards must be given in Leduc (ranks 0..2, or -1 where not dealt yet)")
        public = _check_int_array(public_cards, "public_cards", -1, 2, "ranks 0..2 or -1 (not dealt yet)")
        if not allow_no_public and np.any(public < 0):
            raise ValueError("public_cards must be ranks 0..2 here, got -1 (not dealt)")
        shape = _broadcast([("private_cards", private.shape[:-1]), ("public_cards", public.shape)])
        if np.any(np.broadcast_to((private[..., 0] == private[..., 1]), shape)
                  & np.broadcast_to(private[..., 0] == public, shape)):
            raise ValueError("the cards must be a Leduc deal: no rank three times (two cards of each rank)")
        return private, public

    def showdown(self, private_cards: ArrayLike, public_cards: ArrayLike | None = None) -> np.ndarray:
        """Who wins a showdown: +1 seat 0, -1 seat 1, 0 a split.

        Parameters
        ----------
        private_cards : int array of shape (..., 2)
            The seats' ranks.
        public_cards : int array of shape (...), optional
            The public rank (Leduc; None in Kuhn).

        Returns
        -------
        ndarray of int64, shape (...) (the broadcast shape)
        """
        private, public = self.check_cards(private_cards, public_cards)
        return self._showdown(private, public)

    def _showdown(self, private: np.ndarray, public: np.ndarray) -> np.ndarray:
        mine, theirs = private[..., 0], private[..., 1]
        high = np.sign(mine - theirs)
        if self.name == "kuhn":
            return np.broadcast_to(high, np.broadcast_shapes(high.shape, public.shape)).astype(np.int64)
        pair0, pair1 = mine == public, theirs == public
        return np.where(pair0, 1, np.where(pair1, -1, high)).astype(np.int64)

    def payoff(self, terminals: ArrayLike, private_cards: ArrayLike,
               public_cards: ArrayLike | None = None) -> np.ndarray:
        """Seat 0's chips won at terminal histories (antes or blinds and bets included; seat 1 wins the negative).

        Parameters
        ----------
        terminals : int array of shape (...)
            Terminal codes (``n_nodes <= code < n_codes``).
        private_cards : int array of shape (..., 2)
            The seats' ranks.
        public_cards : int array of shape (...), optional
            The public rank; None in Kuhn. In Leduc -1 (not dealt) is allowed where the hand ended in round 1.

        The three shapes broadcast.

        Returns
        -------
        ndarray of float64, shape (...)
            At a fold, the folder loses what it put in; at a showdown the winner wins what the other put in
            (a split: half the difference, 0 here).
        """
        code = _check_int_array(terminals, "terminals", self.n_nodes, self.n_codes - 1, "terminal codes")
        private, public = self.check_cards(private_cards, public_cards, allow_no_public=True)
        shape = _broadcast([("terminals", code.shape), ("private_cards", private.shape[:-1]),
                            ("public_cards", public.shape)])
        index = code - self.n_nodes
        if self.name == "leduc":
            late = np.broadcast_to((self.terminal_round[index] > 0) | (self.terminal_folder[index] < 0), shape)
            if np.any(late & np.broadcast_to(public < 0, shape)):
                raise ValueError("public_cards must be a rank 0..2 at a showdown or in round 2, got -1")
        paid = self.terminal_contributions[index].astype(np.float64)
        folder = self.terminal_folder[index]
        winner = self._showdown(private, np.maximum(public, 0) if self.name == "leduc" else public)
        won = np.where(winner > 0, paid[..., 1], np.where(winner < 0, -paid[..., 0],
                                                          0.5 * (paid[..., 1] - paid[..., 0])))
        won = np.where(folder == 0, -paid[..., 0], np.where(folder == 1, paid[..., 1], won))
        return np.broadcast_to(won, shape).astype(np.float64)

    def infosets(self, nodes: ArrayLike, private_ranks: ArrayLike, public_cards: ArrayLike | None = None) -> np.ndarray:
        """Information-set codes ``(private_rank * 4 + public) * n_nodes + node``.

        Parameters
        ----------
        nodes : int array of shape (...)
            Decision-node codes.
        private_ranks : int array of shape (...)
            The rank of the seat whose view it is (normally the seat to act, ``node_player``).
        public_cards : int array of shape (...), optional
            The public rank, shown only at round-2 nodes (ignored at round-1 nodes, where -1 is allowed);
            None in Kuhn.

        Returns
        -------
        ndarray of int64, shape (...) (the broadcast shape)
        """
        node = self.check_nodes(nodes)
        rank = _check_int_array(private_ranks, "private_ranks", 0, 2, "ranks 0 (J), 1 (Q) or 2 (K)")
        if public_cards is None:
            if self.name == "leduc" and np.any(self.node_round[node] > 0):
                raise ValueError("public_cards must be given at round-2 nodes of Leduc")
            public = np.full((), -1, dtype=np.int64)
        else:
            low, high = (-1, -1) if self.name == "kuhn" else (-1, 2)
            public = _check_int_array(public_cards, "public_cards", low, high, "ranks 0..2 or -1 (none)")
        shape = _broadcast([("nodes", node.shape), ("private_ranks", rank.shape), ("public_cards", public.shape)])
        late = np.broadcast_to(self.node_round[node] > 0, shape)
        if np.any(late & np.broadcast_to(public < 0, shape)):
            raise ValueError("public_cards must be a rank 0..2 at round-2 nodes, got -1")
        shown = np.where(late, public + 1, 0)
        return ((rank * _N_PUBLIC + shown) * self.n_nodes + node).astype(np.int64)

    def deal(self, random_state: RandomState = None, batch_shape: Any = ()) -> tuple[np.ndarray, np.ndarray]:
        """Random deals, shuffling the deck for every hand.

        Parameters
        ----------
        random_state : None, int or numpy.random.Generator
            The source of randomness (one Generator for the call).
        batch_shape : int or tuple of int, default ()

        Returns
        -------
        private_cards : ndarray of int64, shape batch_shape + (2,)
            The seats' ranks.
        public_cards : ndarray of int64, shape batch_shape
            The public rank (the third card of the shuffled deck, shown in round 2), -1 in Kuhn.
        """
        rng = check_random_state(random_state)
        shape = check_batch_shape(batch_shape)
        order = np.argsort(rng.random(shape + (self.deck_size,)), axis=-1)
        if self.name == "kuhn":
            return order[..., :2].astype(np.int64), np.full(shape, -1, dtype=np.int64)
        ranks = (order[..., :3] // 2).astype(np.int64)
        return ranks[..., :2].copy(), ranks[..., 2].copy()


def n_infosets(game: PokerGame) -> int:
    """The size of the information-set code space of ``game``: ``3 ranks * 4 public values * n_nodes`` (Kuhn 48,
    Leduc 432), the rows of a behaviour strategy. The codes that occur are fewer (Kuhn 12, Leduc 288:
    ``game.infoset_exists``)."""
    if not isinstance(game, PokerGame):
        raise TypeError(f"game must be a PokerGame, got {type(game).__name__}")
    return len(RANKS) * _N_PUBLIC * game.n_nodes
