"""A small object-factored task with discrete factor states: a dog herding sheep on a track, batched.

A dog (factor 0) walks along a track of ``n_cells`` cells among sheep of four
types; every factor has an integer position and a heading (left, stay,
right), and a sheep's next heading is drawn from a table that depends on its
type, its own heading and the heading of its nearest neighbour within
``radius`` (the dog included). The position follows from the new heading by
a known rule (:meth:`Herding.complete`), so only the heading, a categorical
entry, has to be learned; the four types differ only in how they react to a
neighbour. The dog's task: reach the last cell, paying for every bump into a
sheep of the dangerous type. :class:`Herding` is the whole domain.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.special import ndtr

from .._validation import (
    as_float_array,
    check_actions,
    check_batch_shape,
    check_discount,
    check_float,
    check_int,
    check_int_tuple,
    check_random_state,
    check_states,
    check_types_subset,
    config_fields,
)

__all__ = ["Herding"]

#: The index of the "alone" neighbour state of :attr:`Herding.transition_table` (after the headings 0, 1, 2).
ALONE = 3
#: The default probability that the dog's heading is "stay" whatever the action.
DEFAULT_SLIP = 0.1


def _transition_table(slip: float = DEFAULT_SLIP) -> np.ndarray:
    """The table ``P(h' | type, neighbour state, own h)`` of :class:`Herding`, with the dog's ``slip``.

    Parameters
    ----------
    slip : float, default 0.1
        The probability that the dog's next heading is 1 (stay) instead of its action's.

    Returns
    -------
    ndarray of shape (5, 4, 3, 3), read-only
        ``table[t, n, h, v]`` is ``P(h' = v)`` of a factor of type ``t`` with own heading ``h`` and
        neighbour state ``n``: the neighbour's heading 0, 1, 2, or 3 (:data:`ALONE`) without a neighbour.
        For the dog (type 0) ``n`` is the action index instead; its row ``n = 3`` (no such action) is
        the stay action's, so that every row is a distribution.
    """
    table = np.zeros((5, 4, 3, 3))
    eye = np.eye(3)
    # the dog: its action's heading with probability 1 - slip, else stay (surely stay when the action is stay)
    table[0, :3] = ((1.0 - slip) * eye + slip * eye[1])[:, None, :]
    table[0, ALONE] = table[0, 1]
    # keep one's own heading when alone (types 1 and 2): 0.6, the others 0.2
    keep_alone = 0.2 + 0.4 * eye  # [h, v]
    # type 1, the follower: the neighbour's heading n with 0.8, the others 0.1
    table[1, :3] = (0.1 + 0.7 * eye)[:, None, :]
    table[1, ALONE] = keep_alone
    # type 2, the contrarian: the opposite heading 2 - n with 0.8, the others 0.1
    table[2, :3] = (0.1 + 0.7 * eye[::-1])[:, None, :]
    table[2, ALONE] = keep_alone
    # type 3, the stubborn: its own heading with 0.9, the others 0.05, alone or not
    table[3] = 0.05 + 0.85 * eye
    # type 4, the wanderer: uniform alone; stay with 0.7, the others 0.15, with a neighbour
    table[4, :3] = 0.15 + 0.55 * eye[1]
    table[4, ALONE] = 1.0 / 3.0
    table.flags.writeable = False
    return table


class Herding:
    """
    Herding: a batched object-factored simulator with discrete factor states and a reaching task.

    ## Description

    A track of ``n_cells`` cells (40 by default). Factor 0 is the agent (a
    dog), the ``sum(n_objects_per_type)`` others are sheep of types 1 to 4 (5
    of each by default, in an order shuffled by ``shuffle_seed``;
    ``object_types`` holds them, 0 for the dog). Every factor has a position
    ``p`` and a heading ``h`` (0 left, 1 stay, 2 right). Factor ``g`` affects
    factor ``f`` when it is ``f``'s nearest other factor and
    ``|p_f - p_g| <= radius`` (``g_f(s) = (f, g)``, else ``(f,)``); the dog
    is never affected (``g_0(s) = (0,)``), but it affects the sheep near it.
    With ``n`` the neighbour's heading in ``s`` (or "alone")::

        h' ~ P(h' | type of f, n, h)       (the dog: its action instead of n)
        p' = clip(p + h' - 1, 0, n_cells - 1)

    | Type         | With a neighbour of heading ``n``        | Alone                                         |
    |--------------|------------------------------------------|-----------------------------------------------|
    | 0 dog        | (never has one)                          | ``h' = a`` w.p. ``1 - slip``, else 1 (stay)   |
    | 1 follower   | ``h' = n`` w.p. 0.8, each other 0.1      | ``h' = h`` w.p. 0.6, each other 0.2           |
    | 2 contrarian | ``h' = 2 - n`` w.p. 0.8, each other 0.1  | ``h' = h`` w.p. 0.6, each other 0.2           |
    | 3 stubborn   | ``h' = h`` w.p. 0.9, each other 0.05     | the same                                      |
    | 4 wanderer   | ``h' = 1`` w.p. 0.7, each other 0.15     | uniform, 1/3 each                             |

    (``a`` is the action's index, so ``h' = a`` is the intended heading; with ``a = 1`` the dog surely stays.)

    Types 1 and 2 differ only in their interactions: alone they are the
    same. ``transition_table`` holds the table (``table[t, n, h, v] = P(h' =
    v)``, ``n = 3`` alone), :meth:`next_heading_probabilities` gives it of
    every factor of a state. Type 2 is also the dangerous type of the
    reward (``dangerous_types``).

    The step is driven by standard-normal noise (:meth:`transition_with_noise`):
    ``h'`` is the inverse CDF of its distribution at ``ndtr(noise[..., 1])``,
    then ``p'`` is set by the rule (:meth:`complete`); ``noise[..., 0]`` is unused.

    ## Action Space

    3 discrete actions, indices into ``action_table`` (shape ``(3, 1)``), the dog's intended heading:

    | Num | a    | Meaning          |
    |-----|------|------------------|
    | 0   | -1   | walk left        |
    | 1   | 0    | stay             |
    | 2   | +1   | walk right       |

    ## State of a factor

    A state is an array of shape ``(..., n_factors, 2)`` of floats with
    integral values; each factor is:

    | Col | Observation                            | Kind (``entry_kinds``)  | ``state_low`` | ``state_high``       |
    |-----|----------------------------------------|-------------------------|---------------|----------------------|
    | 0   | position ``p``, a cell                 | known (set by the rule) | 0             | ``n_cells - 1`` (39) |
    | 1   | heading ``h``: 0 left, 1 stay, 2 right | categorical, 3 values   | 0             | 2                    |

    The dynamics refuse a heading outside ``{0, 1, 2}`` (a ``ValueError``
    naming the argument); positions are used as they are (and clipped by
    the rule).

    ## Rewards

    Of a transition ``(s, a, s')``, from ``s'`` (the terms add up):

    | Event (in ``s'``)                                               | Reward                         |
    |-----------------------------------------------------------------|--------------------------------|
    | the dog reached the last cell, ``p_0 = n_cells - 1``            | ``goal_reward`` (+10)          |
    | each sheep of a dangerous type on the dog's cell, ``p_g = p_0`` | ``bump_reward`` (-1)           |
    | every step                                                      | ``step_reward`` (-0.01)        |

    ``agent_reward`` is the first and last rows (the dog alone bumps into
    nobody). Discount ``gamma`` (0.95).

    ## Starting State

    The dog at ``(0, 1)`` (the first cell, standing); every sheep at a
    uniform cell of ``[min_start, n_cells - 1]`` (``min_start`` is 3 by
    default: no sheep on the dog's first cells) with a uniform heading.

    ## Episode End

    1. Termination: the dog reaches the last cell (``terminal``; ``at_goal`` is the success).
    2. Truncation: after ``max_steps`` (120) steps, the length
       :func:`~mtfactors.planning.evaluate` is meant to be given.

    Parameters
    ----------
    n_objects_per_type : tuple of int, default (5, 5, 5, 5)
        Sheep of type 1, 2, 3 and 4 (1 to 4 counts; the types beyond them are absent).
    n_cells : int, default 40
        The track's cells are ``0 .. n_cells - 1``; at least 2.
    radius : int, default 2
        Interaction distance in cells, inclusive; 0 means the same cell.
    slip : float, default 0.1
        Probability, in ``[0, 1]``, that the dog stays instead of following its action.
    shuffle_seed : int, default 0
        Seed of the order of the sheep types (not a source of the dynamics' randomness).
    min_start : int, default 3
        The sheep's first cell of the starting state, in ``[0, n_cells - 1]``.
    goal_reward, bump_reward, step_reward : float, default 10.0, -1.0, -0.01
    dangerous_types : tuple of int, optional
        The sheep types (in ``1 .. n_types``) whose bump costs ``bump_reward``;
        ``(2,)`` by default, ``()`` when there is only type 1.
    gamma : float, default 0.95
        Discount factor, in ``[0, 1)``.
    max_steps : int, default 120
        Episode length before truncation.

    Attributes
    ----------
    n_factors : int
        ``1 + sum(n_objects_per_type)``.
    factor_dim : int
        2: ``(p, h)``.
    entry_kinds : tuple
        ``("known", ("categorical", 3))``: the position is set by the rule (:meth:`complete`), the heading
        is a categorical entry of 3 values (class attribute).
    n_types : int
        Number of sheep types (4 by default).
    object_types : ndarray of int64, shape (n_factors,)
        True type of each factor, 0 for the dog.
    action_table : ndarray of shape (3, 1)
    n_actions : int
    max_dependencies : int
        2: the factor and its nearest neighbour.
    state_low, state_high, state_scale : ndarray of shape (2,)
    action_scale : ndarray of shape (1,)
    n_type_samples : int
        1: the simulator has one set of types (its ``type_sample`` is ignored).
    transition_table : ndarray of shape (5, 4, 3, 3)
        ``P(h' = v | type t, neighbour state n, own heading h)`` as ``[t, n, h, v]``, read-only; ``n`` is
        the neighbour's heading or 3 alone, the action for the dog (whose row 3, no action, repeats the stay
        action's). The class attribute has the default ``slip`` in the dog's row, an instance its own.
    bonus_weights : mapping {"count": 0.05, "variance": 1.0}
        The default weight ``beta`` of each form of the lookahead's
        exploration bonus (``LookaheadPolicy(bonus=...)`` without
        ``bonus_beta``), set by the lake's rule from the measured scale of the
        models' uncertainty here (``benchmarks/bonus_weights.py``).

    Every parameter is also an attribute of the same name (tuples for the sequences).

    Examples
    --------
    >>> from mtfactors.envs import Herding
    >>> herding = Herding()
    >>> s = herding.sample_initial(0, (4,))
    >>> s.shape, herding.step(s, [2, 2, 2, 2], 1).shape, herding.reward(s, [2, 2, 2, 2], s).shape
    ((4, 21, 2), (4, 21, 2), (4,))
    >>> herding.next_heading_probabilities(s, [2, 2, 2, 2])[0, 0]
    array([0. , 0.1, 0.9])
    """

    factor_dim = 2
    max_dependencies = 2
    n_actions = 3
    n_type_samples = 1
    entry_kinds: tuple[Any, ...] = ("known", ("categorical", 3))
    #: ``P(h' = v | type t, neighbour state n, own heading h)`` as ``[t, n, h, v]``, at the default slip.
    transition_table: np.ndarray = _transition_table(DEFAULT_SLIP)
    bonus_weights: Mapping[str, float] = MappingProxyType({"count": 0.05, "variance": 1.0})

    def __init__(self, n_objects_per_type: Sequence[int] = (5, 5, 5, 5), n_cells: int = 40, radius: int = 2,
                 slip: float = DEFAULT_SLIP, shuffle_seed: int = 0, *, min_start: int = 3, goal_reward: float = 10.0,
                 bump_reward: float = -1.0, step_reward: float = -0.01, dangerous_types: Sequence[int] | None = None,
                 gamma: float = 0.95, max_steps: int = 120) -> None:
        counts = check_int_tuple(n_objects_per_type, "n_objects_per_type")
        n_sheep_types = self.transition_table.shape[0] - 1
        if not 1 <= len(counts) <= n_sheep_types or any(n < 0 for n in counts) or sum(counts) < 1:
            raise ValueError(f"n_objects_per_type must be 1 to {n_sheep_types} non-negative ints with at least "
                             f"one object, got {n_objects_per_type!r}")
        self.n_objects_per_type = counts
        self.n_types = len(counts)
        self.n_cells = check_int(n_cells, "n_cells", minimum=2)
        self.radius = check_int(radius, "radius", minimum=0)
        self.slip = check_float(slip, "slip", minimum=0.0, maximum=1.0)
        self.shuffle_seed = check_int(shuffle_seed, "shuffle_seed", minimum=0)
        self.min_start = check_int(min_start, "min_start", minimum=0, maximum=self.n_cells - 1)
        self.goal_reward = check_float(goal_reward, "goal_reward")
        self.bump_reward = check_float(bump_reward, "bump_reward")
        self.step_reward = check_float(step_reward, "step_reward")
        self.dangerous_types = check_types_subset(dangerous_types, self.n_types, "dangerous_types", "sheep")
        self.gamma = check_discount(gamma)
        self.max_steps = check_int(max_steps, "max_steps", minimum=1)

        types = np.repeat(np.arange(1, self.n_types + 1), counts)
        # Interleave the types so that "the first quarter" is not type 1.
        types = np.random.default_rng(self.shuffle_seed).permutation(types)
        self.object_types = np.r_[0, types].astype(np.int64)
        self.n_factors = int(self.object_types.size)
        self.transition_table = _transition_table(self.slip)
        self.action_table = np.array([[-1.0], [0.0], [1.0]])
        self.state_low = np.array([0.0, 0.0])
        self.state_high = np.array([self.n_cells - 1.0, 2.0])
        self.state_scale = np.array([self.n_cells - 1.0, 2.0])
        self.action_scale = np.array([1.0])
        self._dangerous = np.isin(self.object_types, self.dangerous_types)

    # ------------------------------------------------------------------ config
    def to_config(self) -> dict[str, Any]:
        """JSON-ready description (``domain: "herding"``), rebuilt by :meth:`from_config`."""
        return {"domain": "herding", "n_objects_per_type": list(self.n_objects_per_type), "n_cells": self.n_cells,
                "radius": self.radius, "slip": self.slip, "shuffle_seed": self.shuffle_seed,
                "min_start": self.min_start, "goal_reward": self.goal_reward, "bump_reward": self.bump_reward,
                "step_reward": self.step_reward, "dangerous_types": list(self.dangerous_types),
                "gamma": self.gamma, "max_steps": self.max_steps}

    @classmethod
    def from_config(cls, config: Any) -> Herding:
        """The domain of a :meth:`to_config` dict.

        Raises
        ------
        ValueError
            If ``config`` is not a herding config or has unknown fields.
        """
        return cls(**config_fields(config, "herding", set(cls().to_config()) - {"domain"}))

    def __repr__(self):
        return f"Herding(n_factors={self.n_factors}, n_types={self.n_types}, n_cells={self.n_cells})"

    # ------------------------------------------------------------- structure
    def dependency(self, states: ArrayLike) -> np.ndarray:
        """``g_f(s)`` of every factor: itself, then its nearest other factor within ``radius`` (the dog: alone).

        Parameters
        ----------
        states : array of shape (..., n_factors, 2)

        Returns
        -------
        ndarray of int64, shape (..., n_factors, 2)
            Column 0 is the factor itself, column 1 its nearest other factor
            with ``|p_f - p_g| <= radius`` (exact ties to the lower index) or
            -1; row 0, the dog's, is always ``(0, -1)``.
        """
        return self._dependency(check_states(states, self.n_factors, self.factor_dim))

    def _dependency(self, states):
        """By the cells (:meth:`dependency_by_cells`) when every position is a cell of the track, else by all
        pairs (:meth:`dependency_by_pairs`, the reference)."""
        p = states[..., 0]
        if p.size and (np.all(p == np.round(p)) and p.min() >= 0 and p.max() < self.n_cells):
            return self.dependency_by_cells(states)
        return self.dependency_by_pairs(states)

    def dependency_by_pairs(self, states: np.ndarray) -> np.ndarray:
        """:meth:`dependency` from the distances of all pairs of factors (the reference): O(F^2) per state."""
        p = states[..., 0]
        # cells are small integers: float32 holds their differences exactly and halves the pairwise array
        exact = p.size == 0 or float(np.abs(p).max()) < 2.0**23
        p = p.astype(np.float32) if exact else p
        distance = np.abs(p[..., :, None] - p[..., None, :])
        distance[..., np.arange(self.n_factors), np.arange(self.n_factors)] = np.inf
        nearest = np.argmin(distance, axis=-1)  # argmin takes the lower index on ties
        close = np.take_along_axis(distance, nearest[..., None], -1)[..., 0] <= self.radius
        return self._rows_of(states, np.where(close, nearest, -1))

    def dependency_by_cells(self, states: np.ndarray) -> np.ndarray:
        """:meth:`dependency` of states whose positions are cells ``0 .. n_cells - 1``, from the lowest (and the
        second lowest) factor index on every cell: O(F radius + n_cells) per state, equal to
        :meth:`dependency_by_pairs` (the nearest other factor is the lowest index at the smallest distance
        ``d`` with any factor at ``p - d`` or ``p + d``)."""
        flat = states.reshape(-1, self.n_factors, self.factor_dim)
        n, f, cells = flat.shape[0], self.n_factors, self.n_cells
        p = flat[..., 0].astype(np.int64)
        row = np.repeat(np.arange(n), f)
        index = np.tile(np.arange(f), n)
        none = f  # "no factor on this cell"
        lowest = np.full((n, cells), none, dtype=np.int64)
        np.minimum.at(lowest, (row, p.ravel()), index)
        # the second lowest: the lowest of the others on the cell
        second = np.full((n, cells), none, dtype=np.int64)
        others = index != lowest[row, p.ravel()]
        np.minimum.at(second, (row[others], p.ravel()[others]), index[others])
        padded = np.full((n, cells + 2 * self.radius), none, dtype=np.int64)
        padded[:, self.radius:self.radius + cells] = lowest
        samples = np.arange(n)[:, None]
        own = lowest[samples, p]
        found = np.where(own == np.arange(f), second[samples, p], own)  # distance 0: another factor on the cell
        for d in range(1, self.radius + 1):
            left = padded[samples, p + self.radius - d]
            right = padded[samples, p + self.radius + d]
            found = np.where(found < none, found, np.minimum(left, right))
        nearest = np.where(found < none, found, -1)
        return self._rows_of(states, nearest.reshape(states.shape[:-1]))

    def _rows_of(self, states, nearest):
        """``g_f(s)`` of every factor from its nearest other factor within the radius (-1: none); the dog alone."""
        out = np.empty(states.shape[:-1] + (2,), dtype=np.int64)
        out[..., 0] = np.arange(self.n_factors)
        out[..., 1] = nearest
        out[..., 0, 1] = -1  # the dog is never affected by the sheep
        return out

    # -------------------------------------------------------------- dynamics
    def next_heading_probabilities(self, states: ArrayLike, actions: ArrayLike) -> np.ndarray:
        """The true distribution of every factor's next heading, ``P(h' = v)`` for ``v = 0, 1, 2``.

        Parameters
        ----------
        states : array of shape (..., n_factors, 2)
            Headings in ``{0, 1, 2}``.
        actions : int array of shape (...)

        Returns
        -------
        ndarray of shape (..., n_factors, 3)
            Rows of ``transition_table`` picked by each factor's type, neighbour state (the dog: the
            action) and own heading; each sums to 1.
        """
        current, action_index = self._check(states, actions)
        return self._probabilities(current, action_index, self._dependency(current)[..., 1], self.object_types)

    def _probabilities(self, states, actions, neighbour, types):
        """``P(h')`` of valid ``states`` (..., n, 2) whose factor ``i`` has type ``types[i]`` and neighbour
        ``neighbour[..., i]`` (-1: none); a factor of type 0 (the dog) reads the action instead."""
        heading = states[..., 1].astype(np.int64)
        has = neighbour >= 0
        other = np.take_along_axis(heading, np.where(has, neighbour, 0), axis=-1)
        state = np.where(has, other, ALONE)
        state = np.where(types == 0, actions[..., None], state)
        return self.transition_table[types, state, heading]

    def complete(self, states: ArrayLike, actions: ArrayLike, next_states: ArrayLike,
                 noise: ArrayLike | None = None) -> np.ndarray:
        """``next_states`` with the known entries set by the rule: ``p' = clip(p + h' - 1, 0, n_cells - 1)``.

        Works for any number of factors (all of them, or the dog alone): it reads no factor count.

        Parameters
        ----------
        states : array of shape (..., n, 2)
        actions : int array of shape (...)
            Validated, unused (the rule reads the new heading only).
        next_states : array of the shape of ``states``
            Its headings (column 1) in ``{0, 1, 2}``; its positions are replaced.
        noise : array, optional
            Unused: the rule of the position is noise-free (part of the signature for the models).

        Returns
        -------
        ndarray of the shape of ``states``
            A copy of ``next_states`` whose column 0 is ``clip(states[..., 0] + next_states[..., 1] - 1, 0,
            n_cells - 1)``.
        """
        current = self._check_factored(states, "states")
        following = self._check_factored(next_states, "next_states")
        if following.shape != current.shape:
            raise ValueError(f"next_states must have the shape of states {current.shape}, got {following.shape}")
        check_actions(actions, self.n_actions, current.shape[:-2])
        self._check_headings(following, "next_states")
        out = following.copy()
        out[..., 0] = np.clip(current[..., 0] + following[..., 1] - 1.0, 0.0, self.n_cells - 1.0)
        return out

    def step(self, states: ArrayLike, actions: ArrayLike, rng: Any) -> np.ndarray:
        """One random step of the true dynamics.

        Parameters
        ----------
        states : array of shape (..., n_factors, 2)
        actions : int array of shape (...)
        rng : numpy.random.Generator or int
            Draws ``states.shape`` standard normals (the ``noise`` of :meth:`transition_with_noise`).

        Returns
        -------
        ndarray of shape (..., n_factors, 2)
        """
        current, action_index = self._check(states, actions)
        rng = check_random_state(rng, "rng")
        return self.transition_with_noise(current, action_index, rng.standard_normal(current.shape))

    def transition_with_noise(self, states: ArrayLike, actions: ArrayLike, noise: ArrayLike, *,
                              type_sample: Any = None) -> np.ndarray:
        """:meth:`step` driven by pre-drawn standard-normal ``noise``.

        Parameters
        ----------
        states : array of shape (..., n_factors, 2)
        actions : int array of shape (...)
        noise : array of shape (..., n_factors, 2)
            Standard normal: ``h'`` is the inverse CDF of its distribution at ``ndtr(noise[..., 1])``
            (the smallest ``v`` with ``cumsum(p)[v] > u``, capped at the last value of positive
            probability); ``noise[..., 0]`` is unused.
        type_sample : ignored
            For the interface of the learned models.

        Returns
        -------
        ndarray of shape (..., n_factors, 2)
            The new headings, and the positions set by :meth:`complete`.
        """
        current, action_index = self._check(states, actions)
        drawn = check_states(noise, self.n_factors, self.factor_dim, "noise")
        if drawn.shape != current.shape:
            raise ValueError(f"noise must have the shape of states {current.shape}, got {drawn.shape}")
        probabilities = self._probabilities(current, action_index, self._dependency(current)[..., 1],
                                            self.object_types)
        following = current.copy()
        following[..., 1] = _inverse_cdf(probabilities, ndtr(drawn[..., 1]))
        return self.complete(current, action_index, following, drawn)

    def sample_next(self, states: ArrayLike, actions: ArrayLike, rng: Any, *, type_sample: Any = None) -> np.ndarray:
        """TransitionModel interface: the simulator itself (the True-Model); same as :meth:`step`."""
        return self.step(states, actions, rng)

    def sample_agent_alone(self, agent_states: ArrayLike, actions: ArrayLike, rng: Any) -> np.ndarray:
        """The dog's true dynamics (``g_0(s) = (0)`` always: the dog alone is the dog in any state).

        Parameters
        ----------
        agent_states : array of shape (..., 2)
            Headings in ``{0, 1, 2}``.
        actions : int array of shape (...)
        rng : numpy.random.Generator or int
            Draws ``agent_states.shape`` standard normals.

        Returns
        -------
        ndarray of shape (..., 2)
            Factor 0 of :meth:`step` (with the same noise).
        """
        agent = check_states(np.asarray(agent_states)[..., None, :], 1, self.factor_dim, "agent_states")
        self._check_headings(agent, "agent_states")
        actions = check_actions(actions, self.n_actions, agent.shape[:-2])
        rng = check_random_state(rng, "rng")
        noise = rng.standard_normal(agent.shape)
        alone = np.full(agent.shape[:-1], -1, dtype=np.int64)
        following = agent.copy()
        following[..., 1] = _inverse_cdf(self._probabilities(agent, actions, alone, self.object_types[:1]),
                                         ndtr(noise[..., 1]))
        return self.complete(agent, actions, following, noise)[..., 0, :]

    # ---------------------------------------------------------- reward / end
    def reward(self, states: ArrayLike, actions: ArrayLike, next_states: ArrayLike) -> np.ndarray:
        """Reward of each transition (the table of the class docstring).

        Parameters
        ----------
        states : array of shape (..., n_factors, 2)
            Validated, unused (the reward depends on ``next_states`` only).
        actions : int array of shape (...)
            Validated, unused.
        next_states : array of shape of ``states``

        Returns
        -------
        ndarray of shape (...)
        """
        current = check_states(states, self.n_factors, self.factor_dim)
        check_actions(actions, self.n_actions, current.shape[:-2])
        following = check_states(next_states, self.n_factors, self.factor_dim, "next_states")
        if following.shape != current.shape:
            raise ValueError(f"next_states must have shape {current.shape}, got {following.shape}")
        return self._agent_reward(following[..., 0, 0]) + self.bump_reward * self._bumps(following)

    def bumps(self, next_states: ArrayLike) -> np.ndarray:
        """How many sheep of a dangerous type are on the dog's cell (``p_g = p_0``): int64, shape (...).

        Parameters
        ----------
        next_states : array of shape (..., n_factors, 2)
        """
        return self._bumps(check_states(next_states, self.n_factors, self.factor_dim, "next_states"))

    def _bumps(self, states):
        p = states[..., 0]
        return np.sum((p[..., 1:] == p[..., :1]) & self._dangerous[1:], axis=-1).astype(np.int64)

    def terminal(self, next_states: ArrayLike) -> np.ndarray:
        """True where the dog reached the last cell: bool, shape (...) (the same as :meth:`at_goal`).

        Parameters
        ----------
        next_states : array of shape (..., n_factors, 2)
        """
        return self.at_goal(next_states)

    def at_goal(self, next_states: ArrayLike) -> np.ndarray:
        """True where the dog reached the last cell, ``p_0 >= n_cells - 1``: bool, shape (...).

        Parameters
        ----------
        next_states : array of shape (..., n_factors, 2)
        """
        following = check_states(next_states, self.n_factors, self.factor_dim, "next_states")
        return self._at_goal(following[..., 0, 0])

    def agent_reward(self, next_agent_states: ArrayLike) -> np.ndarray:
        """Reward of the dog alone (goal and step, no bump): shape (...).

        Parameters
        ----------
        next_agent_states : array of shape (..., 2)
        """
        return self._agent_reward(self._check_agent(next_agent_states)[..., 0])

    def agent_terminal(self, next_agent_states: ArrayLike) -> np.ndarray:
        """Episode end of the dog alone (the last cell reached): bool, shape (...).

        Parameters
        ----------
        next_agent_states : array of shape (..., 2)
        """
        return self._at_goal(self._check_agent(next_agent_states)[..., 0])

    def _agent_reward(self, position):
        return np.where(self._at_goal(position), self.goal_reward, 0.0) + self.step_reward

    def _at_goal(self, position):
        return position >= self.n_cells - 1

    # -------------------------------------------------------------- samplers
    def sample_initial(self, rng: Any, batch_shape: Any = ()) -> np.ndarray:
        """Initial states: the dog at ``(0, 1)``, the sheep at uniform cells of ``[min_start, n_cells - 1]``
        with uniform headings.

        Parameters
        ----------
        rng : numpy.random.Generator or int
        batch_shape : int or tuple of int, default ()

        Returns
        -------
        ndarray of shape ``batch_shape + (n_factors, 2)``
        """
        rng = check_random_state(rng, "rng")
        shape = check_batch_shape(batch_shape) + (self.n_factors, self.factor_dim)
        states = rng.integers([self.min_start, 0], [self.n_cells, 3], size=shape).astype(np.float64)
        states[..., 0, :] = (0.0, 1.0)
        return states

    def sample_uniform(self, rng: Any, batch_shape: Any = ()) -> np.ndarray:
        """States uniform over the grid: every position in ``0 .. n_cells - 1``, every heading in ``{0, 1, 2}``.

        Parameters
        ----------
        rng : numpy.random.Generator or int
        batch_shape : int or tuple of int, default ()

        Returns
        -------
        ndarray of shape ``batch_shape + (n_factors, 2)``, integral floats
        """
        rng = check_random_state(rng, "rng")
        shape = check_batch_shape(batch_shape) + (self.n_factors, self.factor_dim)
        return rng.integers(0, [self.n_cells, 3], size=shape).astype(np.float64)

    def sample_agent_states(self, rng: Any, n: int) -> np.ndarray:
        """States of the dog alone for Fitted-Q: a uniform cell of the track and a uniform heading.

        Parameters
        ----------
        rng : numpy.random.Generator or int
        n : int

        Returns
        -------
        ndarray of shape (n, 2), integral floats
        """
        rng = check_random_state(rng, "rng")
        n = check_int(n, "n", minimum=0)
        return rng.integers(0, [self.n_cells, 3], size=(n, 2)).astype(np.float64)

    def sample_actions(self, rng: Any, batch_shape: Any = ()) -> np.ndarray:
        """Action indices uniform over the action table: int array of shape ``batch_shape``."""
        rng = check_random_state(rng, "rng")
        return rng.integers(0, self.n_actions, size=check_batch_shape(batch_shape))

    # ------------------------------------------------------------- validation
    def _check(self, states, actions):
        states = check_states(states, self.n_factors, self.factor_dim)
        self._check_headings(states, "states")
        return states, check_actions(actions, self.n_actions, states.shape[:-2])

    def _check_agent(self, agent_states):
        return check_states(np.asarray(agent_states)[..., None, :], 1, self.factor_dim, "next_agent_states")[..., 0, :]

    def _check_factored(self, states, name):
        """``states`` as a finite float array of shape (..., n, 2), any ``n``."""
        array = as_float_array(states, name)
        if array.ndim < 2 or array.shape[-1] != self.factor_dim:
            raise ValueError(f"{name} must have shape (..., n_factors, {self.factor_dim}), got shape {array.shape}")
        if not np.all(np.isfinite(array)):
            raise ValueError(f"{name} must be finite, got {int(np.sum(~np.isfinite(array)))} NaN/inf entries")
        return array

    @staticmethod
    def _check_headings(states, name):
        heading = states[..., 1]
        bad = (heading != 0.0) & (heading != 1.0) & (heading != 2.0)
        if np.any(bad):
            raise ValueError(f"{name} must have headings (column 1) in {{0, 1, 2}}, got {heading[bad].ravel()[0]}")


def _inverse_cdf(probabilities, u):
    """The value ``v`` of each distribution (..., 3) at the uniform ``u`` (...): the smallest ``v`` with
    ``cumsum(p)[v] > u``, capped at the last value of positive probability (so that rounding in the cumulative
    sum, or ``u = 1``, never gives a value of probability 0)."""
    cdf = np.cumsum(probabilities, axis=-1)
    value = np.sum(cdf <= u[..., None], axis=-1)
    last = probabilities.shape[-1] - 1 - np.argmax(probabilities[..., ::-1] > 0.0, axis=-1)
    return np.minimum(value, last).astype(np.float64)

