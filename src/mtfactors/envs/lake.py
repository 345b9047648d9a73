"""The lake crossing task of Simm et al. (2012), Sec. 5.1 and Table 1, batched.

A boat (factor 0) crosses a square lake full of floating objects. Every object
(the boat included) is a 5-dimensional factor ``x_f = (b, d, db, dd, nu)``:
position, velocity and rotation speed. Objects closer than ``radius`` interact:
each factor's next velocity is the weighted mean of the rotated velocities of
itself and of the (at most two, nearest first) factors that touch it, with
weights ``rho[type_f, type_f'] * inertia[type_f']`` normalised to sum to one.
The boat gets an extra action term. Every function works on any leading batch
shape ``(..., n_factors, 5)``. The hot path (:meth:`LakeCrossing.step`,
:meth:`LakeCrossing.expected_next`, :meth:`LakeCrossing.dependency`) is one
numba kernel over the batch (its speed: ``docs/benchmarks.md``); the kernels
and the same equations in plain numpy, the readable reference the tests hold
them to, are in :mod:`mtfactors.envs._kernels`
(:meth:`LakeCrossing.transition_with_noise_reference` and
:meth:`LakeCrossing._expected_next_reference` call the references).

Every constant of the paper's Table 1 and every choice the paper leaves open
is a field of :class:`LakeParams`; ``docs/lake.md`` gives the reason for each.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any, overload

import numpy as np
from numpy.typing import ArrayLike

from .._validation import (
    MAX_FACTORS,
    RandomState,
    check_actions,
    check_batch_shape,
    check_int,
    check_random_state,
    check_states,
)
from . import _kernels
from ._kernels import LakeConstants

_OBJECT_SHORE_RULES = ("none", "reflect")


#: Default off-diagonal interaction strength (calibrated, see docs/lake.md).
DEFAULT_RHO = 0.1
#: The paper's lake: its side and its number of objects (the density :meth:`LakeParams.with_density` keeps).
PAPER_SIZE, PAPER_OBJECTS = 200.0, 40


@dataclasses.dataclass(frozen=True)
class LakeParams:
    """Every constant of the lake crossing task.

    Paper values (Table 1, Sec. 5.1) are the defaults; the fields marked
    *open* are choices the paper does not make (see ``docs/lake.md``).

    Parameters
    ----------
    n_objects_per_type : tuple of int, default (10, 10, 10, 10)
        Number of floating objects of each type 1..T (paper: 10 of each of 4).
    inertia : tuple of float, default (0.05, 0.01, 0.04, 0.3, 0.6)
        Inertia ``I`` by type, type 0 being the boat (Table 1).
    rho : float or array of shape (T+1, T+1), default 0.1
        *Open.* Interaction strength ``rho[type_f, type_f']`` in [0, 1]; the
        diagonal must be 1 (``rho_{f,f} = 1``). A number ``r`` means ``r``
        between any two different types (inertia stays the only difference
        between the types, as the paper describes them). The default 0.1 is
        calibrated: with all ones a heavy object captures the boat and the
        True-Model falls far short of the paper's success rate; 0.1 is the
        largest strength of the sweep at which it reaches it (the measured
        rates: ``docs/lake.md``, "Calibration of rho"). Stored as the full
        matrix.
    radius : float, default 5.0
        Two factors interact when their distance is strictly below it (eq. 5).
    max_neighbours : int, default 2
        At most this many nearest factors affect a factor (Sec. 4.3: ``|c''| <= 3``).
    size : float, default 200.0
        The lake is ``[0, size]^2``.
    max_speed : float, default 5.0
        ``v_max``; velocity components are clipped to ``[-max_speed, max_speed]``.
    max_rotation : float, default pi/6
        Rotation speeds are clipped to ``[-max_rotation, max_rotation]``.
    actions : tuple of (float, float)
        The action table ``(a1, a2)``; the paper prints ``-pi/6`` twice, the
        fifth is read as ``+pi/6``.
    goal : (float, float), default (150, 200)
    goal_radius : float, default 15
    goal_reward : float, default 10
    shore_reward : float, default -1
    boat_start : tuple of 5 floats, default (20, 5, 0, 0.5, 0)
    noise_std : tuple of 5 floats, default (0.05, 0.05, 0.05, 0.05, 0.01)
        *Open.* Standard deviation of the Gaussian noise on each entry of the
        factor; all zeros turns noise off.
    object_shore : {"none", "reflect"}, default "none"
        *Open.* What an object does at the shore. "none": the paper's
        equations unchanged, objects float on past the shore (only the boat's
        episode ends there); "reflect": they bounce (position mirrored into
        the lake, that velocity component reversed). A bounce is a jump no
        Gaussian model with quadratic features can represent: with "reflect"
        the fitted noise std of the objects' positions and velocities grows
        several-fold (measured in ``docs/lake.md``), so "none" is the default.
    max_steps : int, default 200
        Episode length before truncation (Sec. 5.4).
    gamma : float, default 0.98
        Discount factor (Table 1).
    """

    n_objects_per_type: tuple = (10, 10, 10, 10)
    inertia: tuple = (0.05, 0.01, 0.04, 0.3, 0.6)
    rho: object = DEFAULT_RHO
    radius: float = 5.0
    max_neighbours: int = 2
    size: float = 200.0
    max_speed: float = 5.0
    max_rotation: float = math.pi / 6
    actions: tuple = (
        (0.0, 0.0),
        (2.0, 0.0),
        (5.0, 0.0),
        (1.0, -math.pi / 6),
        (1.0, math.pi / 6),
    )
    goal: tuple = (150.0, 200.0)
    goal_radius: float = 15.0
    goal_reward: float = 10.0
    shore_reward: float = -1.0
    boat_start: tuple = (20.0, 5.0, 0.0, 0.5, 0.0)
    noise_std: tuple = (0.05, 0.05, 0.05, 0.05, 0.01)
    object_shore: str = "none"
    max_steps: int = 200
    gamma: float = 0.98

    def __post_init__(self):
        def as_tuple(name, value, length=None):
            try:
                array = np.asarray(value, dtype=np.float64)
            except (TypeError, ValueError) as error:
                raise TypeError(f"LakeParams.{name} must be numbers, got {value!r}") from error
            if length is not None and array.shape != (length,):
                raise ValueError(f"LakeParams.{name} must have {length} entries, got shape {array.shape}")
            if not np.all(np.isfinite(array)):
                raise ValueError(f"LakeParams.{name} must be finite, got {value!r}")
            return array

        counts = np.asarray(self.n_objects_per_type)
        if counts.ndim != 1 or counts.size < 1 or not np.issubdtype(counts.dtype, np.integer) or np.any(counts < 0):
            raise ValueError(
                "LakeParams.n_objects_per_type must be non-negative ints, one per type, "
                f"got {self.n_objects_per_type!r}"
            )
        if 1 + int(counts.sum()) > MAX_FACTORS or counts.size >= MAX_FACTORS:
            raise ValueError(f"LakeParams.n_objects_per_type claims {int(counts.sum())} objects of {counts.size} "
                             f"types, more than the limit of {MAX_FACTORS} factors")
        n_types = counts.size + 1
        object.__setattr__(self, "n_objects_per_type", tuple(int(c) for c in counts))
        inertia = as_tuple("inertia", self.inertia, n_types)
        if np.any(inertia <= 0):
            raise ValueError(f"LakeParams.inertia must be > 0, got {self.inertia!r}")
        object.__setattr__(self, "inertia", tuple(float(v) for v in inertia))
        if isinstance(self.rho, (str, bytes, bool, np.bool_)):
            raise TypeError(f"LakeParams.rho must be a number or a matrix of numbers, got {self.rho!r}")
        rho = as_tuple("rho", self.rho)
        if rho.ndim == 0:
            if not 0 <= rho <= 1:
                raise ValueError(f"LakeParams.rho must lie in [0, 1], got {self.rho!r}")
            rho = np.where(np.eye(n_types, dtype=bool), 1.0, float(rho))
        if rho.shape != (n_types, n_types):
            raise ValueError(
                f"LakeParams.rho must be a number or have shape ({n_types}, {n_types}), got shape {rho.shape}"
            )
        if np.any(rho < 0) or np.any(rho > 1) or not np.allclose(np.diag(rho), 1.0):
            raise ValueError(f"LakeParams.rho must lie in [0, 1] with ones on the diagonal, got {rho.tolist()}")
        object.__setattr__(self, "rho", tuple(tuple(float(v) for v in row) for row in rho))
        for name in ("radius", "size", "max_speed", "max_rotation", "goal_radius"):
            value = float(getattr(self, name))
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"LakeParams.{name} must be > 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, value)
        check_int(self.max_neighbours, "LakeParams.max_neighbours", minimum=0)
        check_int(self.max_steps, "LakeParams.max_steps", minimum=1)
        actions = as_tuple("actions", self.actions)
        if actions.ndim != 2 or actions.shape[1] != 2 or actions.shape[0] < 1:
            raise ValueError(f"LakeParams.actions must have shape (n_actions, 2), got {actions.shape}")
        object.__setattr__(self, "actions", tuple(tuple(float(v) for v in row) for row in actions))
        object.__setattr__(self, "goal", tuple(float(v) for v in as_tuple("goal", self.goal, 2)))
        object.__setattr__(self, "boat_start", tuple(float(v) for v in as_tuple("boat_start", self.boat_start, 5)))
        noise = as_tuple("noise_std", self.noise_std)
        if noise.shape not in ((), (5,)):
            raise ValueError(f"LakeParams.noise_std must be one number or 5 entries, got shape {noise.shape}")
        noise = np.broadcast_to(noise, (5,))
        if np.any(noise < 0):
            raise ValueError(f"LakeParams.noise_std must be >= 0, got {self.noise_std!r}")
        object.__setattr__(self, "noise_std", tuple(float(v) for v in noise))
        if self.object_shore not in _OBJECT_SHORE_RULES:
            raise ValueError(f"LakeParams.object_shore must be one of {_OBJECT_SHORE_RULES}, got {self.object_shore!r}")
        gamma = float(self.gamma)
        if not 0 <= gamma < 1:
            raise ValueError(f"LakeParams.gamma must be in [0, 1), got {self.gamma!r}")
        object.__setattr__(self, "gamma", gamma)
        for name in ("goal_reward", "shore_reward"):
            object.__setattr__(self, name, float(getattr(self, name)))

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict of every field (``LakeParams(**d)`` rebuilds it)."""
        return {
            field.name: (list(map(list, value)) if isinstance(value, tuple) and value and isinstance(value[0], tuple)
                         else list(value) if isinstance(value, tuple) else value)
            for field in dataclasses.fields(self)
            for value in [getattr(self, field.name)]
        }

    @classmethod
    def with_density(cls, n_objects_per_type: Any, **fields: Any) -> LakeParams:
        """A lake of any number of objects at the paper's density: the side grows as the square root of the number
        of objects, ``size = 200 sqrt(n_objects / 40)`` (one object per 1,000 square units, as 40 on 200 x 200),
        while the boat's start, the goal and every other constant stay the paper's: the crossing is the paper's,
        in the lake's lower-left 200 x 200 corner, among objects as dense as there; only the top and right shores
        move away. ``(10, 10, 10, 10)`` gives the paper's lake exactly.

        Parameters
        ----------
        n_objects_per_type : tuple of int
        **fields
            Any other field of :class:`LakeParams` (not ``size``).
        """
        if "size" in fields:
            raise TypeError("LakeParams.with_density sets size from the number of objects; do not pass size")
        counts = cls(n_objects_per_type=n_objects_per_type).n_objects_per_type
        total = sum(counts)
        if total < 1:
            raise ValueError(f"LakeParams.with_density needs at least one object, got {n_objects_per_type!r}")
        return cls(n_objects_per_type=counts, size=PAPER_SIZE * math.sqrt(total / PAPER_OBJECTS), **fields)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> LakeParams:
        """Rebuild from :meth:`to_dict` output, rejecting unknown fields."""
        if not isinstance(values, dict):
            raise TypeError(f"LakeParams.from_dict expects a dict, got {type(values).__name__}")
        known = {field.name for field in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown LakeParams fields: {unknown}")
        return cls(**values)


class LakeCrossing:
    """The batched lake crossing simulator: a Domain and a TransitionModel.

    Parameters
    ----------
    params : LakeParams, optional
        The constants; the paper's by default.

    Attributes
    ----------
    n_factors : int
        ``1 + sum(params.n_objects_per_type)`` (41 in the paper).
    factor_dim : int
        5: ``(b, d, db, dd, nu)``.
    action_table : ndarray of shape (n_actions, 2)
        ``(a1, a2)`` of each action index.
    object_types : ndarray of shape (n_factors,)
        Ground-truth type of each factor: 0 for the boat, then the objects of
        type 1, 2, ... in blocks.
    max_dependencies : int
        Longest dependency tuple, ``1 + params.max_neighbours``.
    state_low, state_high : ndarray of shape (5,)
        Bounds of the state space of one factor (Sec. 5.1).
    bonus_weights : mapping {"count": 0.1, "variance": 0.02}
        The default weight ``beta`` of each form of the lookahead's
        exploration bonus (beyond the paper; ``LookaheadPolicy(bonus=...)``
        without ``bonus_beta``), in reward units per unit of uncertainty:
        set by one rule from the measured scale of the models' uncertainty
        on this lake (``benchmarks/bonus_weights.py``, ``docs/benchmarks.md``).
    """

    factor_dim = 5
    bonus_weights: Mapping[str, float] = MappingProxyType({"count": 0.1, "variance": 0.02})

    def __init__(self, params: LakeParams | None = None) -> None:
        if params is None:
            params = LakeParams()
        if not isinstance(params, LakeParams):
            raise TypeError(f"params must be a LakeParams, got {type(params).__name__}")
        self.params = params
        self.object_types = np.concatenate(
            [[0], np.repeat(np.arange(1, len(params.n_objects_per_type) + 1), params.n_objects_per_type)]
        ).astype(np.int64)
        self.n_factors = int(self.object_types.size)
        self.n_types = len(params.n_objects_per_type)
        self.action_table = np.asarray(params.actions, dtype=np.float64)
        self.n_actions = int(self.action_table.shape[0])
        self.max_dependencies = 1 + params.max_neighbours
        self.gamma = params.gamma
        self.max_steps = params.max_steps
        p = params
        self.state_low = np.array([0.0, 0.0, -p.max_speed, -p.max_speed, -p.max_rotation])
        self.state_high = np.array([p.size, p.size, p.max_speed, p.max_speed, p.max_rotation])
        # Scales that bring each entry of z = (1, x, a) to about [-1, 1] for the
        # features (see mtfactors.features).
        self.state_scale = np.array([p.size, p.size, p.max_speed, p.max_speed, p.max_rotation])
        self.action_scale: np.ndarray = np.maximum(np.abs(self.action_table).max(axis=0), 1e-12)
        inertia = np.asarray(p.inertia)[self.object_types]
        rho = np.asarray(p.rho)
        # What the kernel of the step and its references take, built once.
        self._constants = LakeConstants(
            # type_weight[t, t'] = rho[t, t'] * inertia[t'] (the unnormalised w of a type-t' factor on a type t one).
            type_weight=rho * np.asarray(p.inertia)[None, :],
            types=self.object_types,
            action_table=self.action_table,
            noise_std=np.asarray(p.noise_std),
            radius2=float(p.radius**2),
            max_neighbours=int(p.max_neighbours),
            boat_inertia=float(inertia[0]),
            max_speed=float(p.max_speed),
            max_rotation=float(p.max_rotation),
            size=float(p.size),
            reflect=p.object_shore == "reflect",
            use_grid=self.n_factors > _kernels.GRID_MIN_FACTORS,
        )

    # ------------------------------------------------------------------ config
    def to_config(self) -> dict[str, Any]:
        """JSON-ready description, rebuilt by :meth:`from_config`."""
        return {"domain": "lake", "params": self.params.to_dict()}

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> LakeCrossing:
        if not isinstance(config, dict) or config.get("domain") != "lake":
            raise ValueError(f"not a lake domain config: {json.dumps(config)[:200]}")
        return cls(LakeParams.from_dict(config["params"]))

    def __repr__(self):
        return f"LakeCrossing(n_factors={self.n_factors}, n_types={self.n_types})"

    # ------------------------------------------------------------- validation
    @overload
    def _check(self, states: ArrayLike) -> np.ndarray: ...

    @overload
    def _check(self, states: ArrayLike, actions: ArrayLike) -> tuple[np.ndarray, np.ndarray]: ...

    def _check(self, states: ArrayLike, actions: ArrayLike | None = None) -> Any:
        states = check_states(states, self.n_factors, self.factor_dim)
        if actions is None:
            return states
        return states, check_actions(actions, self.n_actions, states.shape[:-2])

    # ------------------------------------------------------------- structure
    def dependency(self, states: ArrayLike) -> np.ndarray:
        """The paper's ``g_f(s)`` for every factor (Sec. 3.2, eq. 5).

        Parameters
        ----------
        states : array of shape (..., n_factors, 5)

        Returns
        -------
        ndarray of int64, shape (..., n_factors, max_dependencies)
            Row ``f`` is ``f`` itself, then the at most ``max_neighbours``
            factors closer than ``radius``, nearest first, padded with -1.
            Exact distance ties go to the lower index.
        """
        return self._dependency(self._check(states))

    def _dependency(self, states):
        n = self.n_factors
        batch = states.shape[:-2]
        flat = np.ascontiguousarray(states.reshape((-1, n, self.factor_dim))[..., :2])
        out = _kernels.nearest_within(flat, self.params.radius**2, self.params.max_neighbours,
                                      self._constants.use_grid)
        return out.reshape(batch + (n, 1 + self.params.max_neighbours))

    # -------------------------------------------------------------- dynamics
    #: ``E`` of :meth:`extra_features`.
    n_extra_features = 6

    def extra_features(self, x: ArrayLike, actions: ArrayLike) -> np.ndarray:
        """Per-factor features that make the lake's mean step linear (beyond the paper).

        With ``v = (db, dd) / v_max``, ``u = v / |v|`` (0 at rest),
        ``R(nu)`` the rotation by the factor's rotation speed and ``(a1, a2)``
        the action vector divided by ``action_scale``, the features are
        ``(R(nu) v, a1 u, a2 |v|, (nu / nu_max) |v|)``: 6 numbers. With them
        appended to the quadratic features (``extra_features=True`` of
        ST-/MT-factors) the noise-free step of Sec. 5.1 is linear in the
        features for every factor, the boat's action term
        ``(a1 - |v|) I_0 v / |v|`` and ``(a2 - nu) |v| / v_max`` included: a
        model of one dependency tuple can represent it exactly (before the
        clipping of the noisy step); the quadratic features alone only
        approximate the division by the speed and the rotation.

        Parameters
        ----------
        x : array of shape (..., 5)
            Factors (any of them, the boat or objects).
        actions : int array broadcastable to ``x.shape[:-1]``

        Returns
        -------
        ndarray of shape (..., 6)
        """
        x = np.asarray(x, dtype=np.float64)
        if x.ndim < 1 or x.shape[-1] != self.factor_dim:
            raise ValueError(f"x must have shape (..., {self.factor_dim}), got {x.shape}")
        actions = np.asarray(actions)
        if not np.issubdtype(actions.dtype, np.integer):
            raise TypeError(f"actions must be integers, got dtype {actions.dtype}")
        if actions.size and (actions.min() < 0 or actions.max() >= self.n_actions):
            raise ValueError(f"actions must be in [0, {self.n_actions - 1}], got {actions.min()}..{actions.max()}")
        p = self.params
        a = self.action_table[actions] / self.action_scale
        raw_speed = np.hypot(x[..., 2], x[..., 3])
        moving = raw_speed > 1e-12
        safe = np.where(moving, raw_speed, 1.0)
        vx, vy, nu = x[..., 2] / p.max_speed, x[..., 3] / p.max_speed, x[..., 4]
        speed = raw_speed / p.max_speed
        cos, sin = np.cos(nu), np.sin(nu)
        out = np.empty(np.broadcast_shapes(x.shape[:-1], actions.shape) + (self.n_extra_features,))
        out[..., 0] = vx * cos - vy * sin
        out[..., 1] = vx * sin + vy * cos
        out[..., 2] = a[..., 0] * np.where(moving, x[..., 2] / safe, 0.0)
        out[..., 3] = a[..., 0] * np.where(moving, x[..., 3] / safe, 0.0)
        out[..., 4] = a[..., 1] * speed
        out[..., 5] = nu / p.max_rotation * speed
        return out

    def expected_next(self, states: ArrayLike, actions: ArrayLike) -> np.ndarray:
        """The noise-free next state of the paper's equations (Sec. 5.1).

        Positions advance by the current velocity; the velocity becomes the
        weighted mean of the rotated velocities of the factor and of the
        factors in its dependency tuple; the boat adds its action term. No
        noise, no shore rule, no clipping.

        Parameters
        ----------
        states : array of shape (..., n_factors, 5)
        actions : int array of shape (...)

        Returns
        -------
        ndarray of shape (..., n_factors, 5)
        """
        states, actions = self._check(states, actions)
        return self._transition(states, actions, None)

    def _expected_next_reference(self, states, actions, dependency, types=None):
        """Numpy reference of the paper's equations (readable, not the hot path):
        :func:`mtfactors.envs._kernels.expected_next_reference` with this lake's constants.

        :meth:`expected_next` and :meth:`step` run the numba kernel
        :func:`mtfactors.envs._kernels.transition`; the tests check it against
        this function and :meth:`transition_with_noise_reference`.
        ``types`` replaces the lake's factor types (the boat in an empty lake
        uses its first, ``[:1]``).
        """
        constants = self._constants if types is None else self._constants._replace(types=types)
        return _kernels.expected_next_reference(states, actions, dependency, constants)

    def step(self, states: ArrayLike, actions: ArrayLike, rng: RandomState) -> np.ndarray:
        """One noisy step of the true dynamics, then the shore rules.

        Parameters
        ----------
        states : array of shape (..., n_factors, 5)
        actions : int array of shape (...)
        rng : numpy.random.Generator or int
            Source of the noise; draws ``states.shape`` standard normals.

        Returns
        -------
        ndarray of shape (..., n_factors, 5)
            Velocities and rotation speeds are clipped to the state space;
            objects at the shore follow ``params.object_shore`` (float on, or
            bounce); the boat is left where it went (the shore ends the
            episode, see :meth:`terminal`).
        """
        states, actions = self._check(states, actions)
        rng = check_random_state(rng, "rng")
        noise = rng.standard_normal(states.shape)
        return self._transition(states, actions, noise)

    def transition_with_noise(self, states: ArrayLike, actions: ArrayLike, noise: ArrayLike, *,
                              type_sample: ArrayLike | None = None) -> np.ndarray:
        """:meth:`step` driven by pre-drawn standard-normal ``noise``.

        Parameters
        ----------
        states : array of shape (..., n_factors, 5)
        actions : int array of shape (...)
        noise : array of shape (..., n_factors, 5)
            Standard normal; scaled by each entry's noise standard deviation.
        type_sample : ignored
            For the interface of the learned models (the simulator has one
            set of types).

        Returns
        -------
        ndarray of shape (..., n_factors, 5), as :meth:`step`.
        """
        states, actions, noise = self._check_noisy_step(states, actions, noise)
        return self._transition(states, actions, noise)

    def transition_with_noise_reference(self, states: ArrayLike, actions: ArrayLike, noise: ArrayLike) -> np.ndarray:
        """The numpy reference of :meth:`transition_with_noise`: readable and slow, used by no step.

        The same inputs, checks and result as :meth:`transition_with_noise`
        (equal to about 1e-12), computed step by step in numpy by
        :func:`mtfactors.envs._kernels.transition_reference`: the dependency
        tuples, the paper's equations, the noise, the clipping and the shore
        rule. The tests hold the numba kernel to it; ``benchmarks/simulator.py``
        times it beside the kernel.

        Parameters
        ----------
        states : array of shape (..., n_factors, 5)
        actions : int array of shape (...)
        noise : array of shape (..., n_factors, 5)
            Standard normal.

        Returns
        -------
        ndarray of shape (..., n_factors, 5)
        """
        states, actions, noise = self._check_noisy_step(states, actions, noise)
        return _kernels.transition_reference(states, actions, noise, True, self._constants)

    def step_unchecked(self, states: np.ndarray, actions: np.ndarray,
                       noise: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`transition_with_noise`, :meth:`reward` and :meth:`terminal` of one step, without their checks.

        For wrappers that step batches they keep valid themselves, such as
        the Gymnasium environments (``mtfactors.envs.gym_env``): on a small
        batch the checks of the public methods, repeated at every step, cost
        a large share of the step (measured in ``docs/benchmarks.md``). The
        caller guarantees what those methods check: the inputs as below,
        finite, with actions in ``[0, n_actions)``. Other inputs give wrong
        results or a crash, not a clear error (only the shape of ``noise`` is
        checked).

        Parameters
        ----------
        states : float64 ndarray of shape (..., n_factors, 5)
        actions : int ndarray of shape (...)
        noise : float64 ndarray of shape (..., n_factors, 5)
            Standard normal.

        Returns
        -------
        next_states : ndarray of shape (..., n_factors, 5)
            As :meth:`transition_with_noise`.
        reward : ndarray of shape (...)
            As :meth:`reward`.
        terminal : bool ndarray of shape (...)
            As :meth:`terminal`.
        """
        next_states = self._transition(np.asarray(states, dtype=np.float64), actions, noise)
        at_goal, shore = self._goal_and_shore(next_states)  # once for both the reward and the end
        return next_states, self._reward_of(at_goal, shore), at_goal | shore

    def sample_next(self, states: ArrayLike, actions: ArrayLike, rng: RandomState, *,
                    type_sample: ArrayLike | None = None) -> np.ndarray:
        """TransitionModel interface: the simulator itself (True-Model)."""
        return self.step(states, actions, rng)

    n_type_samples = 1

    def _check_noisy_step(self, states, actions, noise):
        states, actions = self._check(states, actions)
        noise = check_states(noise, self.n_factors, self.factor_dim, "noise")
        if noise.shape != states.shape:
            raise ValueError(f"noise must have the shape of states {states.shape}, got {noise.shape}")
        return states, actions, noise

    def _transition(self, states, actions, noise):
        """Next state from valid states, actions and standard-normal ``noise``
        (same shape as ``states``): the numba kernel of :meth:`step`, with no
        check but of the shape of ``noise``. ``noise=None``: the noise-free
        step of :meth:`expected_next` (no clipping, no shore rule).

        The noise is an argument so that a caller can draw it from several
        generators (one per Gymnasium sub-environment) and still step the whole
        batch at once.
        """
        batch = states.shape[:-2]
        flat = np.ascontiguousarray(states.reshape((-1, self.n_factors, self.factor_dim)))
        flat_actions = np.ascontiguousarray(np.asarray(actions, dtype=np.int64).reshape(-1))
        with_noise = noise is not None
        if with_noise:
            noise = np.asarray(noise, dtype=np.float64)
            if noise.shape != states.shape:
                raise ValueError(f"noise must have the shape of states {states.shape}, got {noise.shape}")
            noise = np.ascontiguousarray(noise.reshape(flat.shape))
        else:
            noise = np.empty((0, 0, 0))
        out = _kernels.transition(flat, flat_actions, noise, with_noise, self._constants)
        return out.reshape(batch + (self.n_factors, self.factor_dim))

    # ------------------------------------------------------- the agent alone
    def sample_agent_alone(self, agent_states: ArrayLike, actions: ArrayLike, rng: RandomState) -> np.ndarray:
        """True dynamics of the boat in an empty lake (``g_0(s) = (0)``).

        Parameters
        ----------
        agent_states : array of shape (..., 5)
        actions : int array of shape (...)
        rng : numpy.random.Generator or int

        Returns
        -------
        ndarray of shape (..., 5): the boat's next state (clipped like
        :meth:`step`; no shore rule for the boat).
        """
        agent_states = check_states(np.asarray(agent_states)[..., None, :], 1, self.factor_dim, "agent_states")
        actions = check_actions(actions, self.n_actions, agent_states.shape[:-2])
        rng = check_random_state(rng, "rng")
        alone = np.zeros(agent_states.shape[:-2] + (1, 1 + self.params.max_neighbours), dtype=np.int64) - 1
        alone[..., 0] = 0
        out = self._expected_next_reference(agent_states, actions, alone, self._constants.types[:1])
        return self._add_noise_and_clip(out, rng.standard_normal(out.shape))[..., 0, :]

    def _add_noise_and_clip(self, out, noise):
        """``out + noise * noise_std`` with velocities and rotation speeds
        clipped to the state space, in place; returns ``out``."""
        return _kernels.add_noise_and_clip(out, noise, self._constants)

    def agent_reward(self, next_agent_states: ArrayLike) -> np.ndarray:
        """Reward from the boat's next state alone, shape (...) (the lake's
        reward depends on the boat only)."""
        return self._reward(_as_full(next_agent_states, self.factor_dim))

    def agent_terminal(self, next_agent_states: ArrayLike) -> np.ndarray:
        """Episode end from the boat's next state alone, shape (...)."""
        return self._terminal(_as_full(next_agent_states, self.factor_dim))

    # --------------------------------------------------------- reward / end
    def _goal_and_shore(self, next_states):
        boat = next_states[..., 0, :2]
        p = self.params
        at_goal = np.hypot(boat[..., 0] - p.goal[0], boat[..., 1] - p.goal[1]) <= p.goal_radius
        outside = np.any((boat < 0) | (boat > p.size), axis=-1)
        return at_goal, outside & ~at_goal

    def reward(self, states: ArrayLike, actions: ArrayLike, next_states: ArrayLike) -> np.ndarray:
        """Reward of each transition: ``goal_reward`` within ``goal_radius`` of
        the goal, ``shore_reward`` when the boat left the lake, else 0.

        ``states`` and ``actions`` are validated but unused (the reward depends
        on the next state only). Returns an array of shape (...).
        """
        states, actions = self._check(states, actions)
        next_states = check_states(next_states, self.n_factors, self.factor_dim, "next_states")
        if next_states.shape != states.shape:
            raise ValueError(f"next_states must have shape {states.shape}, got {next_states.shape}")
        return self._reward(next_states)

    def _reward(self, next_states):
        return self._reward_of(*self._goal_and_shore(next_states))

    def _reward_of(self, at_goal, shore):
        return np.where(at_goal, self.params.goal_reward, np.where(shore, self.params.shore_reward, 0.0))

    def terminal(self, next_states: ArrayLike) -> np.ndarray:
        """True where the boat reached the goal or the shore: shape (...)."""
        next_states = check_states(next_states, self.n_factors, self.factor_dim, "next_states")
        return self._terminal(next_states)

    def _terminal(self, next_states):
        at_goal, shore = self._goal_and_shore(next_states)
        return at_goal | shore

    def at_goal(self, next_states: ArrayLike) -> np.ndarray:
        """True where the boat is within ``goal_radius`` of the goal: shape (...)."""
        next_states = check_states(next_states, self.n_factors, self.factor_dim, "next_states")
        return self._goal_and_shore(next_states)[0]

    # -------------------------------------------------------------- samplers
    def sample_initial(self, rng: RandomState, batch_shape: tuple[int, ...] = ()) -> np.ndarray:
        """The paper's initial state: boat at ``boat_start``, objects uniform.

        Returns an array of shape ``batch_shape + (n_factors, 5)``.
        """
        states = self.sample_uniform(rng, batch_shape)
        states[..., 0, :] = self.params.boat_start
        return states

    def sample_uniform(self, rng: RandomState, batch_shape: tuple[int, ...] = ()) -> np.ndarray:
        """States uniform over the whole state space (every factor, every entry).

        Returns an array of shape ``batch_shape + (n_factors, 5)``.
        """
        rng = check_random_state(rng, "rng")
        batch_shape = check_batch_shape(batch_shape)
        unit = rng.random(batch_shape + (self.n_factors, self.factor_dim))
        return self.state_low + unit * (self.state_high - self.state_low)

    def sample_actions(self, rng: RandomState, batch_shape: tuple[int, ...] = ()) -> np.ndarray:
        """Action indices uniform over the action table: int array of ``batch_shape``."""
        rng = check_random_state(rng, "rng")
        return rng.integers(0, self.n_actions, size=check_batch_shape(batch_shape))


def _as_full(agent_states, factor_dim):
    """(..., D) boat states as (..., 1, D) factored states (reward helpers)."""
    return check_states(np.asarray(agent_states, dtype=float)[..., None, :], 1, factor_dim, "next_agent_states")
