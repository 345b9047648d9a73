"""A small object-factored task: beads on a wire, batched (a second :class:`~mtfactors.domain.Domain` beside the lake).

An agent bead (factor 0) slides along a wire among ``n_objects`` other beads
of two types; a bead's velocity and internal state are pulled by its nearest
neighbour within ``radius``, with a strength that depends on the neighbour's
type. Every next state is linear in ``z = (1, x_h, a)``, so ST- and
MT-factors can represent the true dynamics exactly, and MT-factors can
recover the two types. The agent's task: reach the right end of the wire,
paying for every step next to a bead of the dangerous type.
``docs/own-domain.md`` walks through it; :class:`BeadsOnAWire` is the whole
domain.

Optionally (``BeadsOnAWire(mood=True)``; off by default) every bead also
carries a discrete mood in ``{0, 1}``, a fourth number drawn from a table
that depends on its type, its own mood and its neighbour's: a factor of
real and categorical numbers.
"""

from __future__ import annotations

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
    check_discount,
    check_float,
    check_int,
    check_int_tuple,
    check_random_state,
    check_states,
    check_types_subset,
    config_fields,
)

__all__ = ["BeadsOnAWire"]

#: The index of the "alone" neighbour state of :attr:`BeadsOnAWire.mood_table` (after the moods 0 and 1).
MOOD_ALONE = 2


def _mood_table() -> np.ndarray:
    """The table ``P(m' = 1 | type, neighbour state, own m)`` of :class:`BeadsOnAWire` (``mood=True``).

    Returns
    -------
    ndarray of shape (3, 3, 2), read-only
        ``table[t, n, m]`` is ``P(m' = 1)`` of a bead of type ``t`` with own mood ``m`` and neighbour
        state ``n``: the neighbour's mood 0 or 1, or 2 (:data:`MOOD_ALONE`) without a neighbour.
    """
    table = np.array([
        # own m:  0    1
        [[0.1, 0.9],    # type 0, the agent: keeps its own mood with 0.9, whatever its neighbour: n = 0
         [0.1, 0.9],    # n = 1
         [0.1, 0.9]],   # alone
        [[0.1, 0.1],    # type 1, the conformist: the neighbour's mood with 0.9: n = 0
         [0.9, 0.9],    # n = 1
         [0.2, 0.8]],   # alone: keeps its own mood with 0.8
        [[0.9, 0.9],    # type 2, the contrarian: the opposite of the neighbour's mood with 0.9: n = 0
         [0.1, 0.1],    # n = 1
         [0.8, 0.2]],   # alone: flips its own mood with 0.8
    ])
    table.flags.writeable = False
    return table


class BeadsOnAWire:
    """
    Beads on a wire: a batched object-factored simulator with a reaching task.

    ## Description

    ``1 + sum(n_objects_per_type)`` beads (13 by default) slide along a wire;
    bead 0 is the agent, the others are objects of type 1 or 2 (6 of each by
    default, in an order shuffled by ``shuffle_seed``; ``object_types`` holds
    them, 0 for the agent). Bead ``g`` affects bead ``f`` when it is ``f``'s
    nearest bead and ``|p_f - p_g| < radius`` (``g_f(s) = (f, g)``, else
    ``(f,)``). With ``t_f`` the type of ``f``, ``t_g`` the type of its
    neighbour and ``a`` the action's push (agent only)::

        p' = p + v
        v' = A[t_f] v + k[t_g] (v_g - v) + push * a
        u' = B[t_f] u + c[t_f] + e[t_g] u_g

    (the ``k`` and ``e`` terms only with a neighbour) plus Gaussian noise of
    standard deviation ``noise_std`` on every entry; nothing is clipped.

    | Type    | A    | B    | c    | k   | e    | Behaviour                               |
    |---------|------|------|------|-----|------|-----------------------------------------|
    | 0 agent | 0.8  | 0.2  | 0    | 0.2 | 0    | pushed by the action                    |
    | 1       | 0.9  | 0.5  | +0.4 | 0.1 | 0.1  | keeps its velocity, couples weakly      |
    | 2       | -0.6 | -0.3 | -0.3 | 0.5 | -0.4 | reverses its velocity, couples strongly |

    A type-2 neighbour drags the agent's velocity halfway to its own (about
    0 after a few reversals): next to one, the agent at full push moves about
    0.43 per step instead of 1.5 alone. Two type-2 beads that are each
    other's neighbours push their velocities apart (the mode ``v_f = -v_g``
    has the factor -1.6): they oscillate more and more until they separate,
    and an agent caught next to them is shaken back and forth. Type 2 is also
    the dangerous type of the reward (``dangerous_types``).

    ## Mood (optional, off by default)

    With ``mood=True`` every factor has a fourth number, a mood ``m`` in
    ``{0, 1}`` (stored as 0.0 / 1.0), and ``entry_kinds`` is ``("real",
    "real", "real", ("categorical", 2))``. The mood does not enter the
    equations above (``p, v, u`` are the same numbers, driven by
    ``noise[..., :3]``); with ``n`` the neighbour's mood in ``s`` (the same
    neighbour ``g_f(s)``), the next mood is drawn from
    ``P(m' = 1 | t_f, n, m)``:

    | Type         | With a neighbour of mood ``n``    | Alone                         |
    |--------------|-----------------------------------|-------------------------------|
    | 0 agent      | ``m' = m`` w.p. 0.9               | ``m' = m`` w.p. 0.9           |
    | 1 conformist | ``m' = n`` w.p. 0.9               | ``m' = m`` w.p. 0.8           |
    | 2 contrarian | ``m' = 1 - n`` w.p. 0.9           | ``m' = 1 - m`` w.p. 0.8       |

    ``mood_table`` holds it (``mood_table[t, n, m] = P(m' = 1)``, ``n = 2``
    alone), :meth:`mood_probabilities` gives it of every factor of a state.
    The step is driven by standard-normal noise (:meth:`transition_with_noise`):
    ``m'`` is the inverse CDF of its Bernoulli at ``ndtr(noise[..., 3])``, 0
    when ``ndtr(noise[..., 3]) < P(m' = 0)``, else 1. The dynamics refuse a
    mood outside ``{0, 1}`` (a ``ValueError`` naming the argument). Rewards
    and the episode end read the agent's position only, as without the mood.
    Without it (the default) the domain is exactly the one of three numbers:
    no ``entry_kinds``, no ``"mood"`` in :meth:`to_config`.

    ## Action Space

    3 discrete actions, indices into ``action_table`` (shape ``(3, 1)``):

    | Num | a    | Meaning                              |
    |-----|------|--------------------------------------|
    | 0   | -1   | push left (``v' += -push``)          |
    | 1   | 0    | coast                                |
    | 2   | +1   | push right (``v' += +push``)         |

    ## State of a factor

    A state is an array of shape ``(..., n_factors, factor_dim)`` (``factor_dim``
    3, or 4 with the mood); each factor is:

    | Col | Observation                      | ``state_low`` | ``state_high`` |
    |-----|----------------------------------|---------------|----------------|
    | 0   | position ``p``                   | 0             | ``length`` (60)|
    | 1   | velocity ``v``                   | -1            | 1              |
    | 2   | internal state ``u``             | -1            | 1              |
    | 3   | mood ``m`` (only ``mood=True``)  | 0             | 1              |

    The bounds are those of the uniform training data (``sample_uniform``)
    and of the agent states of Fitted-Q; the dynamics are not bounded (the
    agent reaches ``v = 1.5`` at full push, objects drift off the wire).

    ## Rewards

    Of a transition ``(s, a, s')``, from ``s'`` (the terms add up):

    | Event (in ``s'``)                                               | Reward                         |
    |-----------------------------------------------------------------|--------------------------------|
    | the agent reached the goal, ``p_0 >= goal``                     | ``goal_reward`` (+10)          |
    | the agent fell off the left end, ``p_0 < 0``                    | ``fall_reward`` (-1)           |
    | a bead of a dangerous type within ``radius`` of the agent       | ``touch_reward`` (-0.05)       |
    | otherwise                                                       | 0                              |

    ``agent_reward`` is the first two rows (the agent alone touches nobody).
    Discount ``gamma`` (0.98).

    ## Starting State

    The agent at ``(start, 0, 0)`` (``start`` is 30 by default, the middle of the wire);
    every object uniform over ``[state_low, state_high]``. With the mood, the
    agent's mood is 0 and every object's uniform in ``{0, 1}``.

    ## Episode End

    1. Termination: the agent reaches the goal or falls off the left end
       (``terminal``; ``at_goal`` is the success).
    2. Truncation: after ``max_steps`` (150) steps, the length
       :func:`~mtfactors.planning.evaluate` is meant to be given.

    Parameters
    ----------
    n_objects_per_type : tuple of int, default (6, 6)
        Objects of type 1 and (optionally) type 2.
    length : float, default 60.0
        The wire is ``[0, length]``.
    radius : float, default 3.0
        Interaction (and touch) distance, strict.
    noise_std : float, default 0.05
        Standard deviation of the noise on every entry; 0 turns it off.
    push : float, default 0.3
        Velocity change of the agent per unit of action.
    shuffle_seed : int, default 0
        Seed of the order of the object types (not a source of the dynamics' randomness).
    start : float, optional
        The agent's initial position, in ``[0, goal)``; ``length / 2`` by default.
    goal : float, optional
        The goal position, in ``(0, length]``; ``length`` by default.
    goal_reward, fall_reward, touch_reward : float, default 10.0, -1.0, -0.05
    dangerous_types : tuple of int, optional
        The object types (in ``1 .. n_types``) whose touch costs ``touch_reward``;
        ``(2,)`` by default, ``()`` when there is only type 1.
    gamma : float, default 0.98
        Discount factor, in ``[0, 1)``.
    max_steps : int, default 150
        Episode length before truncation.
    mood : bool, default False
        Whether every factor has the discrete mood (the section "Mood" above).

    Attributes
    ----------
    n_factors : int
        ``1 + sum(n_objects_per_type)``.
    factor_dim : int
        3: ``(p, v, u)``; 4, ``(p, v, u, m)``, with the mood (an instance attribute then).
    entry_kinds : tuple
        Only with the mood (an instance attribute): ``("real", "real", "real", ("categorical", 2))``.
        Without it the domain has no ``entry_kinds`` (every number real).
    n_types : int
        Number of object types (2 by default).
    object_types : ndarray of int64, shape (n_factors,)
        True type of each factor, 0 for the agent.
    action_table : ndarray of shape (3, 1)
    n_actions : int
    max_dependencies : int
        2: the factor and its nearest neighbour.
    state_low, state_high, state_scale : ndarray of shape (factor_dim,)
        With the mood, their 4th entries are 0, 1 and 1.
    action_scale : ndarray of shape (1,)
    n_type_samples : int
        1: the simulator has one set of types (its ``type_sample`` is ignored).
    A, B, c, k, e : ndarray of shape (3,)
        The constants of the equations by type (class attributes).
    mood_table : ndarray of shape (3, 3, 2)
        ``P(m' = 1 | type t, neighbour state n, own mood m)`` as ``[t, n, m]``, read-only; ``n`` is the
        neighbour's mood or 2 alone (class attribute, read with ``mood=True`` only).
    bonus_weights : mapping {"count": 0.5, "variance": 1.0}
        The default weight ``beta`` of each form of the lookahead's
        exploration bonus (``LookaheadPolicy(bonus=...)`` without
        ``bonus_beta``), set by the lake's rule from the measured scale of the
        models' uncertainty here (``benchmarks/bonus_weights.py``).

    Every parameter is also an attribute of the same name (``start`` and
    ``goal`` with their defaults resolved, tuples for the sequences).

    Examples
    --------
    >>> from mtfactors.envs import BeadsOnAWire
    >>> beads = BeadsOnAWire()
    >>> s = beads.sample_initial(0, (4,))
    >>> s.shape, beads.step(s, [2, 2, 2, 2], 1).shape, beads.reward(s, [2, 2, 2, 2], s).shape
    ((4, 13, 3), (4, 13, 3), (4,))
    >>> moody = BeadsOnAWire(mood=True)
    >>> s = moody.sample_initial(0, (4,))
    >>> s.shape, moody.step(s, [2, 2, 2, 2], 1).shape, moody.entry_kinds
    ((4, 13, 4), (4, 13, 4), ('real', 'real', 'real', ('categorical', 2)))
    >>> float(moody.mood_probabilities(s, [2, 2, 2, 2])[0, 0])  # the agent, of mood 0: keeps it w.p. 0.9
    0.1
    """

    factor_dim = 3
    max_dependencies = 2
    n_actions = 3
    n_type_samples = 1

    #: Velocity persistence by type (0 = agent).
    A = np.array([0.8, 0.9, -0.6])
    #: Internal-state persistence by type.
    B = np.array([0.2, 0.5, -0.3])
    #: Internal-state drift by type.
    c = np.array([0.0, 0.4, -0.3])
    #: Velocity coupling as a neighbour, by type.
    k = np.array([0.2, 0.1, 0.5])
    #: Internal-state coupling as a neighbour, by type.
    e = np.array([0.0, 0.1, -0.4])
    #: ``P(m' = 1 | type t, neighbour state n, own mood m)`` as ``[t, n, m]`` (``n = 2``: alone); ``mood=True``.
    mood_table: np.ndarray = _mood_table()
    bonus_weights: Mapping[str, float] = MappingProxyType({"count": 0.5, "variance": 1.0})

    def __init__(self, n_objects_per_type: Sequence[int] = (6, 6), length: float = 60.0, radius: float = 3.0,
                 noise_std: float = 0.05, push: float = 0.3, shuffle_seed: int = 0, *, start: float | None = None,
                 goal: float | None = None, goal_reward: float = 10.0, fall_reward: float = -1.0,
                 touch_reward: float = -0.05, dangerous_types: Sequence[int] | None = None, gamma: float = 0.98,
                 max_steps: int = 150, mood: bool = False) -> None:
        counts = check_int_tuple(n_objects_per_type, "n_objects_per_type")
        if not 1 <= len(counts) <= self.A.size - 1 or any(n < 0 for n in counts) or sum(counts) < 1:
            raise ValueError(f"n_objects_per_type must be 1 or {self.A.size - 1} non-negative ints with at least "
                             f"one object, got {n_objects_per_type!r}")
        self.n_objects_per_type = counts
        self.n_types = len(counts)
        self.length = check_float(length, "length", minimum=0.0, strict_minimum=True)
        self.radius = check_float(radius, "radius", minimum=0.0, strict_minimum=True)
        self.noise_std = check_float(noise_std, "noise_std", minimum=0.0)
        self.push = check_float(push, "push")
        self.shuffle_seed = check_int(shuffle_seed, "shuffle_seed", minimum=0)
        self.goal = self.length if goal is None else check_float(goal, "goal", minimum=0.0, strict_minimum=True,
                                                                 maximum=self.length)
        self.start = self.length / 2 if start is None else check_float(start, "start", minimum=0.0)
        if self.start >= self.goal:
            raise ValueError(f"start must be < goal ({self.goal}), got {self.start}")
        self.goal_reward = check_float(goal_reward, "goal_reward")
        self.fall_reward = check_float(fall_reward, "fall_reward")
        self.touch_reward = check_float(touch_reward, "touch_reward")
        self.dangerous_types = check_types_subset(dangerous_types, self.n_types, "dangerous_types", "object")
        self.gamma = check_discount(gamma)
        self.max_steps = check_int(max_steps, "max_steps", minimum=1)
        self.mood = check_bool(mood, "mood")

        types = np.repeat(np.arange(1, self.n_types + 1), counts)
        # Interleave the types so that "the first half" is not type 1.
        types = np.random.default_rng(self.shuffle_seed).permutation(types)
        self.object_types = np.r_[0, types].astype(np.int64)
        self.n_factors = int(self.object_types.size)
        self.action_table = np.array([[-1.0], [0.0], [1.0]])
        self.state_low = np.array([0.0, -1.0, -1.0])
        self.state_high = np.array([self.length, 1.0, 1.0])
        self.state_scale = np.array([self.length, 1.0, 1.0])
        self.action_scale = np.array([1.0])
        self._dangerous = np.isin(self.object_types, self.dangerous_types)
        if self.mood:  # instance attributes: without the mood the domain is exactly the one of three numbers
            self.factor_dim = 4
            self.entry_kinds = ("real", "real", "real", ("categorical", 2))
            self.state_low = np.r_[self.state_low, 0.0]
            self.state_high = np.r_[self.state_high, 1.0]
            self.state_scale = np.r_[self.state_scale, 1.0]

    # ------------------------------------------------------------------ config
    def to_config(self) -> dict[str, Any]:
        """JSON-ready description (``domain: "beads"``), rebuilt by :meth:`from_config`; ``"mood": True`` only
        with the mood (the descriptions of the default domain are those written before it existed)."""
        return {"domain": "beads", "n_objects_per_type": list(self.n_objects_per_type), "length": self.length,
                "radius": self.radius, "noise_std": self.noise_std, "push": self.push,
                "shuffle_seed": self.shuffle_seed, "start": self.start, "goal": self.goal,
                "goal_reward": self.goal_reward, "fall_reward": self.fall_reward,
                "touch_reward": self.touch_reward, "dangerous_types": list(self.dangerous_types),
                "gamma": self.gamma, "max_steps": self.max_steps, **({"mood": True} if self.mood else {})}

    @classmethod
    def from_config(cls, config: Any) -> BeadsOnAWire:
        """The domain of a :meth:`to_config` dict.

        Raises
        ------
        ValueError
            If ``config`` is not a beads config or has unknown fields.
        """
        return cls(**config_fields(config, "beads", set(cls(mood=True).to_config()) - {"domain"}))

    def __repr__(self):
        mood = ", mood=True" if self.mood else ""
        return f"BeadsOnAWire(n_factors={self.n_factors}, n_types={self.n_types}{mood})"

    # ------------------------------------------------------------- structure
    def dependency(self, states: ArrayLike) -> np.ndarray:
        """``g_f(s)`` of every factor: itself, then its nearest bead within ``radius``.

        Parameters
        ----------
        states : array of shape (..., n_factors, factor_dim)

        Returns
        -------
        ndarray of int64, shape (..., n_factors, 2)
            Column 0 is the factor itself, column 1 its nearest other bead
            closer than ``radius`` (exact ties to the lower index) or -1.
        """
        return self._dependency(check_states(states, self.n_factors, self.factor_dim))

    def _dependency(self, states):
        p = states[..., 0]
        distance = np.abs(p[..., :, None] - p[..., None, :])
        distance[..., np.arange(self.n_factors), np.arange(self.n_factors)] = np.inf
        nearest = np.argmin(distance, axis=-1)  # argmin takes the lower index on ties
        close = np.take_along_axis(distance, nearest[..., None], -1)[..., 0] < self.radius
        out = np.full(states.shape[:-1] + (2,), -1, dtype=np.int64)
        out[..., 0] = np.arange(self.n_factors)
        out[..., 1] = np.where(close, nearest, -1)
        return out

    # -------------------------------------------------------------- dynamics
    def expected_next(self, states: ArrayLike, actions: ArrayLike) -> np.ndarray:
        """The noise-free next state (the equations of the class docstring); with the mood, the expected next
        mood ``P(m' = 1)`` in column 3 (a probability, not a mood).

        Parameters
        ----------
        states : array of shape (..., n_factors, factor_dim)
        actions : int array of shape (...)

        Returns
        -------
        ndarray of shape (..., n_factors, factor_dim)
        """
        current, action_index = self._check(states, actions)
        neighbour = self._dependency(current)[..., 1]
        if not self.mood:
            return self._mean(current, action_index, neighbour, self.object_types)
        out = np.empty_like(current)
        out[..., :3] = self._mean(current[..., :3], action_index, neighbour, self.object_types)
        out[..., 3] = self._mood_probabilities(current, neighbour, self.object_types)
        return out

    def mood_probabilities(self, states: ArrayLike, actions: ArrayLike) -> np.ndarray:
        """The true probability of every factor's next mood being 1, ``P(m' = 1)`` (``mood=True`` only).

        Parameters
        ----------
        states : array of shape (..., n_factors, 4)
            Moods (column 3) in ``{0, 1}``.
        actions : int array of shape (...)
            Validated, unused (the agent's mood does not depend on the action).

        Returns
        -------
        ndarray of shape (..., n_factors)
            Entries of ``mood_table`` picked by each factor's type, neighbour state and own mood.

        Raises
        ------
        ValueError
            If the domain has no mood (``mood=False``).
        """
        if not self.mood:
            raise ValueError("mood_probabilities needs a domain with the mood, BeadsOnAWire(mood=True); this one "
                             "has mood=False")
        current, _ = self._check(states, actions)
        return self._mood_probabilities(current, self._dependency(current)[..., 1], self.object_types)

    def _mood_probabilities(self, states, neighbour, types):
        """``P(m' = 1)`` of valid ``states`` (..., n, 4) whose factor ``i`` has type ``types[i]`` and neighbour
        ``neighbour[..., i]`` (-1: none)."""
        own = states[..., 3].astype(np.int64)
        has = neighbour >= 0
        other = np.take_along_axis(own, np.where(has, neighbour, 0), axis=-1)
        return self.mood_table[types, np.where(has, other, MOOD_ALONE), own]

    def _mean(self, states, actions, neighbour, types):
        """Noise-free step of valid ``states`` (..., n, 3) (the real numbers) whose factor ``i`` has type ``types[i]``
        and neighbour ``neighbour[..., i]`` (-1: none); factor 0 is the agent."""
        has = neighbour >= 0
        index = np.where(has, neighbour, 0)
        other = np.take_along_axis(states, index[..., None], axis=-2)  # (..., n, 3)
        t_other = types[index]
        p, v, u = states[..., 0], states[..., 1], states[..., 2]
        out = np.empty_like(states)
        out[..., 0] = p + v
        out[..., 1] = self.A[types] * v + np.where(has, self.k[t_other] * (other[..., 1] - v), 0.0)
        out[..., 1][..., 0] += self.push * self.action_table[actions, 0]
        out[..., 2] = self.B[types] * u + self.c[types] + np.where(has, self.e[t_other] * other[..., 2], 0.0)
        return out

    def step(self, states: ArrayLike, actions: ArrayLike, rng: Any) -> np.ndarray:
        """One noisy step of the true dynamics.

        Parameters
        ----------
        states : array of shape (..., n_factors, factor_dim)
        actions : int array of shape (...)
        rng : numpy.random.Generator or int
            Draws ``states.shape`` standard normals (the ``noise`` of :meth:`transition_with_noise`).

        Returns
        -------
        ndarray of shape (..., n_factors, factor_dim)
        """
        rng = check_random_state(rng, "rng")
        if self.mood:
            current, action_index = self._check(states, actions)
            return self._transition(current, action_index, rng.standard_normal(current.shape))
        mean = self.expected_next(states, actions)
        return mean + self.noise_std * rng.standard_normal(mean.shape)

    def transition_with_noise(self, states: ArrayLike, actions: ArrayLike, noise: ArrayLike, *,
                              type_sample: Any = None) -> np.ndarray:
        """:meth:`step` driven by pre-drawn standard-normal ``noise``.

        Parameters
        ----------
        states : array of shape (..., n_factors, factor_dim)
        actions : int array of shape (...)
        noise : array of shape (..., n_factors, factor_dim)
            Standard normal: columns 0-2 scaled by ``noise_std``; with the mood, ``m'`` is the inverse CDF of
            its Bernoulli at ``ndtr(noise[..., 3])``: 0 when it is ``< P(m' = 0)``, else 1.
        type_sample : ignored
            For the interface of the learned models.

        Returns
        -------
        ndarray of shape (..., n_factors, factor_dim)
            ``expected_next(states, actions) + noise_std * noise`` (the real numbers), then the new moods.
        """
        current, action_index = self._check(states, actions)
        drawn = check_states(noise, self.n_factors, self.factor_dim, "noise")
        if drawn.shape != current.shape:
            raise ValueError(f"noise must have the shape of states {current.shape}, got {drawn.shape}")
        return self._transition(current, action_index, drawn)

    def _transition(self, states, actions, noise):
        """:meth:`transition_with_noise` of valid arguments."""
        neighbour = self._dependency(states)[..., 1]
        if not self.mood:
            mean = self._mean(states, actions, neighbour, self.object_types)
            return mean + self.noise_std * noise
        out = np.empty_like(states)
        mean = self._mean(states[..., :3], actions, neighbour, self.object_types)
        out[..., :3] = mean + self.noise_std * noise[..., :3]
        out[..., 3] = _bernoulli(self._mood_probabilities(states, neighbour, self.object_types), ndtr(noise[..., 3]))
        return out

    def sample_next(self, states: ArrayLike, actions: ArrayLike, rng: Any, *, type_sample: Any = None) -> np.ndarray:
        """TransitionModel interface: the simulator itself (the True-Model); same as :meth:`step`."""
        return self.step(states, actions, rng)

    def sample_agent_alone(self, agent_states: ArrayLike, actions: ArrayLike, rng: Any) -> np.ndarray:
        """The agent's true dynamics with no bead within ``radius`` (``g_0(s) = (0)``).

        Parameters
        ----------
        agent_states : array of shape (..., factor_dim)
        actions : int array of shape (...)
        rng : numpy.random.Generator or int
            Draws ``agent_states.shape`` standard normals.

        Returns
        -------
        ndarray of shape (..., factor_dim)
            ``(p + v, 0.8 v + push a, 0.2 u)`` plus noise: factor 0 of :meth:`step` when it has no neighbour;
            with the mood, ``m'`` keeps ``m`` with probability 0.9.
        """
        agent = check_states(np.asarray(agent_states)[..., None, :], 1, self.factor_dim, "agent_states")
        actions = check_actions(actions, self.n_actions, agent.shape[:-2])
        rng = check_random_state(rng, "rng")
        alone = np.full(agent.shape[:-1], -1, dtype=np.int64)
        if not self.mood:
            mean = self._mean(agent, actions, alone, self.object_types[:1])[..., 0, :]
            return mean + self.noise_std * rng.standard_normal(mean.shape)
        self._check_moods(agent, "agent_states")
        noise = rng.standard_normal(agent.shape)
        types = self.object_types[:1]
        out = np.empty_like(agent)
        out[..., :3] = self._mean(agent[..., :3], actions, alone, types) + self.noise_std * noise[..., :3]
        out[..., 3] = _bernoulli(self._mood_probabilities(agent, alone, types), ndtr(noise[..., 3]))
        return out[..., 0, :]

    # ---------------------------------------------------------- reward / end
    def reward(self, states: ArrayLike, actions: ArrayLike, next_states: ArrayLike) -> np.ndarray:
        """Reward of each transition (the table of the class docstring).

        Parameters
        ----------
        states : array of shape (..., n_factors, factor_dim)
            Validated, unused (the reward depends on ``next_states`` only).
        actions : int array of shape (...)
            Validated, unused.
        next_states : array of shape of ``states``

        Returns
        -------
        ndarray of shape (...)
        """
        current, _ = self._check(states, actions)
        following = check_states(next_states, self.n_factors, self.factor_dim, "next_states")
        if following.shape != current.shape:
            raise ValueError(f"next_states must have shape {current.shape}, got {following.shape}")
        return self._agent_reward(following[..., 0, 0]) + np.where(self._touching(following), self.touch_reward, 0.0)

    def touching(self, next_states: ArrayLike) -> np.ndarray:
        """Whether a bead of a dangerous type lies within ``radius`` of the agent (bool), shape (...).

        Parameters
        ----------
        next_states : array of shape (..., n_factors, factor_dim)
        """
        return self._touching(check_states(next_states, self.n_factors, self.factor_dim, "next_states"))

    def _touching(self, states):
        p = states[..., 0]
        close = np.abs(p[..., 1:] - p[..., :1]) < self.radius
        return np.any(close & self._dangerous[1:], axis=-1)

    def terminal(self, next_states: ArrayLike) -> np.ndarray:
        """True where the agent reached the goal or fell off the left end: bool, shape (...).

        Parameters
        ----------
        next_states : array of shape (..., n_factors, factor_dim)
        """
        following = check_states(next_states, self.n_factors, self.factor_dim, "next_states")
        return self._agent_terminal(following[..., 0, 0])

    def at_goal(self, next_states: ArrayLike) -> np.ndarray:
        """True where the agent reached the goal, ``p_0 >= goal``: bool, shape (...).

        Parameters
        ----------
        next_states : array of shape (..., n_factors, factor_dim)
        """
        following = check_states(next_states, self.n_factors, self.factor_dim, "next_states")
        return following[..., 0, 0] >= self.goal

    def agent_reward(self, next_agent_states: ArrayLike) -> np.ndarray:
        """Reward of the agent alone (goal and fall, no touch): shape (...).

        Parameters
        ----------
        next_agent_states : array of shape (..., factor_dim)
        """
        return self._agent_reward(self._check_agent(next_agent_states)[..., 0])

    def agent_terminal(self, next_agent_states: ArrayLike) -> np.ndarray:
        """Episode end of the agent alone (goal or fall): bool, shape (...).

        Parameters
        ----------
        next_agent_states : array of shape (..., factor_dim)
        """
        return self._agent_terminal(self._check_agent(next_agent_states)[..., 0])

    def _agent_reward(self, position):
        return np.where(position >= self.goal, self.goal_reward, np.where(position < 0.0, self.fall_reward, 0.0))

    def _agent_terminal(self, position):
        return (position >= self.goal) | (position < 0.0)

    # -------------------------------------------------------------- samplers
    def sample_initial(self, rng: Any, batch_shape: Any = ()) -> np.ndarray:
        """Initial states: the agent at ``(start, 0, 0)`` (with the mood ``(start, 0, 0, 0)``), the objects
        uniform (:meth:`sample_uniform`).

        Parameters
        ----------
        rng : numpy.random.Generator or int
        batch_shape : int or tuple of int, default ()

        Returns
        -------
        ndarray of shape ``batch_shape + (n_factors, factor_dim)``
        """
        states = self.sample_uniform(rng, batch_shape)
        states[..., 0, :] = (self.start,) + (0.0,) * (self.factor_dim - 1)
        return states

    def sample_uniform(self, rng: Any, batch_shape: Any = ()) -> np.ndarray:
        """States uniform over ``[state_low, state_high]`` (every factor, every real entry); with the mood,
        every mood uniform in ``{0, 1}``.

        The real numbers are drawn first, as without the mood (the same ``rng`` gives the same ``p, v, u``),
        then the moods.

        Parameters
        ----------
        rng : numpy.random.Generator or int
        batch_shape : int or tuple of int, default ()

        Returns
        -------
        ndarray of shape ``batch_shape + (n_factors, factor_dim)``
        """
        rng = check_random_state(rng, "rng")
        shape = check_batch_shape(batch_shape) + (self.n_factors,)
        if not self.mood:
            unit = rng.random(shape + (self.factor_dim,))
            return self.state_low + unit * (self.state_high - self.state_low)
        unit = rng.random(shape + (3,))
        out = np.empty(shape + (self.factor_dim,))
        out[..., :3] = self.state_low[:3] + unit * (self.state_high[:3] - self.state_low[:3])
        out[..., 3] = rng.integers(0, 2, size=shape)
        return out

    def sample_actions(self, rng: Any, batch_shape: Any = ()) -> np.ndarray:
        """Action indices uniform over the action table: int array of shape ``batch_shape``."""
        rng = check_random_state(rng, "rng")
        return rng.integers(0, self.n_actions, size=check_batch_shape(batch_shape))

    # ------------------------------------------------------------- validation
    def _check(self, states, actions):
        states = check_states(states, self.n_factors, self.factor_dim)
        if self.mood:
            self._check_moods(states, "states")
        return states, check_actions(actions, self.n_actions, states.shape[:-2])

    @staticmethod
    def _check_moods(states, name):
        mood = states[..., 3]
        bad = (mood != 0.0) & (mood != 1.0)
        if np.any(bad):
            raise ValueError(f"{name} must have moods (column 3) in {{0, 1}}, got {mood[bad].ravel()[0]}")

    def _check_agent(self, agent_states):
        return check_states(np.asarray(agent_states)[..., None, :], 1, self.factor_dim, "next_agent_states")[..., 0, :]


def _bernoulli(probability, u):
    """The value of each Bernoulli of ``P(1) = probability`` at the uniform ``u`` (the inverse CDF, 0 first): 0
    when ``u < P(0)``, else 1; never a value of probability 0 (``u = 1`` with ``P(1) = 0`` gives 0). Floats."""
    return ((u >= 1.0 - probability) & (probability > 0.0)).astype(np.float64)

