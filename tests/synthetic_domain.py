"""A second, synthetic factored domain for the tests: "beads on a wire".

Not the lake: 1 agent + 12 objects (F = 13), factor dimension D = 3, a
one-dimensional action table of 3 actions, dependency tuples of at most 2
factors (the factor and its nearest neighbour), two object types.

A factor is ``x = (p, v, u)``: a position on a wire ``p in [0, 60]``, a
velocity ``v in [-1, 1]`` and an internal state ``u in [-1, 1]``. Factor ``g``
affects ``f`` when ``|p_f - p_g| < radius`` (the nearest such one only).
With ``q_f`` the velocity effect of the neighbour (0 when alone)::

    p' = p + v
    v' = A[t_f] v + k[t_g] (v_g - v) + push * a        (push only for the agent)
    u' = B[t_f] u + c[t_f] + e[t_g] u_g                 (e only with a neighbour)

plus Gaussian noise of std ``noise_std`` on every entry. The types differ
clearly: type 1 keeps its velocity (A = 0.9) and drifts its internal state up
(B = 0.5, c = +0.4), type 2 reverses its velocity (A = -0.6) and pulls its
state down (B = -0.3, c = -0.3); as neighbours, type 1 couples weakly
(k = 0.1, e = 0.1) and type 2 strongly (k = 0.5, e = -0.4). The agent (type 0)
has A = 0.8, B = 0.2, c = 0, couples with k = 0.2, e = 0.0. Every next state
is linear in ``z = (1, x_h, a)``, so the quadratic Gaussian factor model
holds it exactly; nothing is clipped.

It gives what the learners need, with the interface of
:class:`mtfactors.envs.LakeCrossing`: ``dependency``, ``action_table``,
``n_factors``, ``factor_dim``, ``n_actions``, ``max_dependencies``,
``state_scale``, ``action_scale``, ``to_config``, ``object_types``, and the
samplers ``sample_uniform``, ``sample_actions``, ``step`` used by
:func:`mtfactors.collect_uniform`.
"""

from __future__ import annotations

import numpy as np

from mtfactors._validation import check_actions, check_random_state, check_states


class BeadsOnAWire:
    factor_dim = 3
    max_dependencies = 2

    A = np.array([0.8, 0.9, -0.6])  # velocity persistence by type (0 = agent)
    B = np.array([0.2, 0.5, -0.3])  # internal state persistence by type
    c = np.array([0.0, 0.4, -0.3])  # internal state drift by type
    k = np.array([0.2, 0.1, 0.5])  # velocity coupling as a neighbour, by type
    e = np.array([0.0, 0.1, -0.4])  # internal state coupling as a neighbour, by type

    def __init__(self, n_objects_per_type=(6, 6), length=60.0, radius=3.0, noise_std=0.05, push=0.3,
                 shuffle_seed=0):
        self.n_objects_per_type = tuple(int(n) for n in n_objects_per_type)
        types = np.repeat(np.arange(1, len(self.n_objects_per_type) + 1), self.n_objects_per_type)
        # Interleave the types so that "the first half" is not type 1.
        types = np.random.default_rng(shuffle_seed).permutation(types)
        self.object_types = np.r_[0, types].astype(np.int64)
        self.n_factors = int(self.object_types.size)
        self.length = float(length)
        self.radius = float(radius)
        self.noise_std = float(noise_std)
        self.push = float(push)
        self.shuffle_seed = int(shuffle_seed)
        self.action_table = np.array([[-1.0], [0.0], [1.0]])
        self.n_actions = 3
        self.state_low = np.array([0.0, -1.0, -1.0])
        self.state_high = np.array([self.length, 1.0, 1.0])
        self.state_scale = np.array([self.length, 1.0, 1.0])
        self.action_scale = np.array([1.0])

    def to_config(self):
        return {"domain": "beads", "n_objects_per_type": list(self.n_objects_per_type), "length": self.length,
                "radius": self.radius, "noise_std": self.noise_std, "push": self.push,
                "shuffle_seed": self.shuffle_seed}

    # ------------------------------------------------------------ structure
    def dependency(self, states):
        """``(..., F, 2)``: the factor itself, then its nearest neighbour
        within ``radius`` (ties to the lower index) or -1."""
        states = check_states(states, self.n_factors, self.factor_dim)
        p = states[..., 0]
        distance = np.abs(p[..., :, None] - p[..., None, :])
        distance[..., np.arange(self.n_factors), np.arange(self.n_factors)] = np.inf
        nearest = np.argmin(distance, axis=-1)  # argmin takes the lower index on ties
        close = np.take_along_axis(distance, nearest[..., None], -1)[..., 0] < self.radius
        out = np.full(states.shape[:-1] + (2,), -1, dtype=np.int64)
        out[..., 0] = np.arange(self.n_factors)
        out[..., 1] = np.where(close, nearest, -1)
        return out

    # ------------------------------------------------------------- dynamics
    def expected_next(self, states, actions):
        states = check_states(states, self.n_factors, self.factor_dim)
        actions = check_actions(actions, self.n_actions, states.shape[:-2])
        dependency = self.dependency(states)
        neighbour = dependency[..., 1]
        has = neighbour >= 0
        index = np.where(has, neighbour, 0)
        other = np.take_along_axis(states, index[..., None], axis=-2)  # (..., F, 3)
        t_self = self.object_types
        t_other = self.object_types[index]
        p, v, u = states[..., 0], states[..., 1], states[..., 2]
        out = np.empty_like(states)
        out[..., 0] = p + v
        out[..., 1] = self.A[t_self] * v + np.where(has, self.k[t_other] * (other[..., 1] - v), 0.0)
        out[..., 1][..., 0] += self.push * self.action_table[actions, 0]
        out[..., 2] = self.B[t_self] * u + self.c[t_self] + np.where(has, self.e[t_other] * other[..., 2], 0.0)
        return out

    def step(self, states, actions, rng):
        rng = check_random_state(rng, "rng")
        mean = self.expected_next(states, actions)
        return mean + self.noise_std * rng.standard_normal(mean.shape)

    def sample_next(self, states, actions, rng, *, type_sample=None):
        return self.step(states, actions, rng)

    n_type_samples = 1

    def sample_uniform(self, rng, batch_shape=()):
        rng = check_random_state(rng, "rng")
        batch_shape = (batch_shape,) if isinstance(batch_shape, int) else tuple(batch_shape)
        unit = rng.random(batch_shape + (self.n_factors, self.factor_dim))
        return self.state_low + unit * (self.state_high - self.state_low)

    def sample_actions(self, rng, batch_shape=()):
        rng = check_random_state(rng, "rng")
        batch_shape = (batch_shape,) if isinstance(batch_shape, int) else tuple(batch_shape)
        return rng.integers(0, self.n_actions, size=batch_shape)
