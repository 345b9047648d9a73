"""Motorway traffic from highway-env as a factored domain: vehicles whose driver types are hidden.

A domain nobody here wrote: the vehicles of `highway-env <https://github.com/Farama-Foundation/HighwayEnv>`_'s
``highway-v0`` (Farama; installed by the optional extra, ``pip install "mtfactors[highway]"``) are the objects,
the controlled ego vehicle is the agent (factor 0). :class:`HighwayTraffic` describes the factors (what
fitting, scoring and sampling need; it imports nothing of highway-env), and :meth:`HighwayTraffic.simulate` runs
the simulator (``mtfactors.data.collect_simulated(n, seed, domain=HighwayTraffic())`` gives the
transitions). The driver types (:data:`DRIVER_TYPES`) and the process noise were fixed from the simulator's own
parameters before any study ran (``docs/highway.md``).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .._validation import check_float, check_int, check_random_state, check_states, config_fields

__all__ = ["DRIVER_TYPES", "HighwayTraffic"]

#: The driver types, each highway-env's ``IDMVehicle`` (IDM car following, MOBIL lane changes) with these class
#: parameters; every other parameter is IDMVehicle's (``COMFORT_ACC_MIN`` -5, ``DELTA`` 4, ``LANE_CHANGE_DELAY``
#: 1 s). ``target_speed`` (m/s) is the type's, not drawn per vehicle. Against IDMVehicle's defaults
#: (``TIME_WANTED`` 1.5 s, ``COMFORT_ACC_MAX`` 3 m/s^2, ``DISTANCE_WANTED`` 10 m, ``LANE_CHANGE_MIN_ACC_GAIN`` 0.2,
#: ``POLITENESS`` 0, a target speed of the initial speed, 21-24 m/s): *cautious* drives at 20 m/s with a 2.5 s
#: headway, accelerates at half the rate and changes lanes only for a gain of 1 m/s^2 with politeness 0.5;
#: *normal* is IDMVehicle at 25 m/s; *hasty* drives at 30 m/s (the road's limit) with a 0.8 s headway and 7 m
#: of standstill gap, accelerates at 1.5 times the rate and changes lanes for a gain of 0.05 m/s^2.
DRIVER_TYPES: Mapping[str, Mapping[str, float]] = MappingProxyType({
    "cautious": MappingProxyType({"target_speed": 20.0, "TIME_WANTED": 2.5, "COMFORT_ACC_MAX": 1.5,
                                  "DISTANCE_WANTED": 10.0, "LANE_CHANGE_MIN_ACC_GAIN": 1.0, "POLITENESS": 0.5}),
    "normal": MappingProxyType({"target_speed": 25.0, "TIME_WANTED": 1.5, "COMFORT_ACC_MAX": 3.0,
                                "DISTANCE_WANTED": 10.0, "LANE_CHANGE_MIN_ACC_GAIN": 0.2, "POLITENESS": 0.0}),
    "hasty": MappingProxyType({"target_speed": 30.0, "TIME_WANTED": 0.8, "COMFORT_ACC_MAX": 4.5,
                               "DISTANCE_WANTED": 7.0, "LANE_CHANGE_MIN_ACC_GAIN": 0.05, "POLITENESS": 0.0}),
})
#: The ego's meta-actions of highway-env's ``DiscreteMetaAction`` (0 lane left, 1 idle, 2 lane right, 3 faster,
#: 4 slower) as vectors (lane change, speed change).
ACTION_TABLE = np.array([[-1.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
_LANE_LEFT, _IDLE, _LANE_RIGHT, _FASTER, _SLOWER = range(5)
#: Lane width of highway-env's straight road (m): lane ``i`` is centred at ``y = 4 i``.
LANE_WIDTH = 4.0
_INSTALL = 'highway-env is not installed: pip install "mtfactors[highway]" (or pip install highway-env)'


@functools.lru_cache(maxsize=1)
def _driver_classes() -> tuple[tuple[str, type], ...]:
    try:
        from highway_env.vehicle.behavior import IDMVehicle
    except ImportError as error:
        raise ImportError(_INSTALL) from error
    return tuple((name, type(f"{name.capitalize()}Driver", (IDMVehicle,),
                             {key: value for key, value in params.items() if key != "target_speed"}))
                 for name, params in DRIVER_TYPES.items())


class HighwayTraffic:
    """
    Motorway traffic (highway-env's ``highway-v0``) with vehicles of hidden driver types.

    ## Description

    The ego vehicle (factor 0, highway-env's ``MDPVehicle``) drives among
    ``3 * n_per_type`` other vehicles on a straight road of ``n_lanes`` lanes.
    Vehicle ``f`` (slot ``f`` of highway-env's road, placed in order at each
    reset) has the driver type ``1 + (f - 1) % 3`` in every episode (1
    cautious, 2 normal, 3 hasty, :data:`DRIVER_TYPES`; ``object_types``): the
    objects are the slots, as the paper's objects are the same in all data.
    Each step is 1 s of highway-env (15 sub-steps of its own integration: IDM
    car following and MOBIL lane changes, deterministic); after it the adapter
    adds process noise (``speed_noise`` m/s to every other vehicle's speed,
    ``lateral_noise`` m to its lateral position, from the collection's
    Generator), which feeds back into the simulation.

    ## Observation (a factor)

    | Num | Number | Unit | Scale |
    |-----|--------|------|-------|
    | 0 | x, along the road | m | 100 |
    | 1 | y, across (lane i at 4 i) | m | 4 |
    | 2 | speed | m/s | 10 |
    | 3 | heading | rad | 0.1 |

    ``position_entries = (0,)`` and ``relative_entries = (1, 2)``: the
    features take a member's x, y and speed relative to the modelled vehicle's
    (gap, lateral offset, closing speed) and leave its own x out (the road is
    the same everywhere; ``mtfactors.features``).

    ## Dependency

    ``g_f(s) = (f, the nearest vehicle ahead of f in f's lane within
    radius)``, or ``(f,)``: a vehicle is in the lane of ``f`` when its ``y`` is
    within 2.5 m of the centre of ``f``'s lane (``4 round(y_f / 4)``), as
    highway-env's ``neighbour_vehicles`` counts it.

    ## Actions (the ego)

    | Num | Action | Vector (lane, speed) |
    |-----|--------|----------------------|
    | 0 | lane left | (-1, 0) |
    | 1 | idle | (0, 0) |
    | 2 | lane right | (1, 0) |
    | 3 | faster | (0, 1) |
    | 4 | slower | (0, -1) |

    The data's ego policy (:meth:`simulate`): uniform among the actions a
    safety filter allows (slower when the gap ahead is under ``15 + 1.2 v``
    m; faster only above ``30 + 1.5 v`` m; a lane change only into a lane with
    no vehicle within 25 m of the ego along the road).

    ## Episodes

    ``episode_steps`` steps from a reset (highway-env's seed from the
    collection's Generator), or fewer when the ego crashes (the crash step is
    kept). The domain has no reward or task here: it is for fitting and
    inspecting models, not for the planner.

    Parameters
    ----------
    n_per_type : int, default 4
        Vehicles of each driver type (``n_factors = 1 + 3 n_per_type``).
    n_lanes : int, default 3
    speed_noise : float, default 0.2
        Standard deviation (m/s) of the noise added to every other vehicle's speed after each step.
    lateral_noise : float, default 0.05
        Standard deviation (m) of the noise added to its lateral position.
    radius : float, default 150.0
        The farthest leader (m) a vehicle depends on.
    episode_steps : int, default 40
        Steps (s) of an episode.

    Attributes
    ----------
    n_factors, factor_dim (4), n_actions (5), action_table, action_scale, state_scale, max_dependencies (2),
    position_entries, relative_entries, object_types (int array of shape (n_factors,), 0 for the ego)
    """

    factor_dim = 4
    n_actions = 5
    max_dependencies = 2
    position_entries = (0,)
    relative_entries = (1, 2)
    state_scale = np.array([100.0, 4.0, 10.0, 0.1])
    action_scale = np.ones(2)
    n_type_samples = 1

    def __init__(self, n_per_type: int = 4, n_lanes: int = 3, speed_noise: float = 0.2, lateral_noise: float = 0.05,
                 radius: float = 150.0, episode_steps: int = 40) -> None:
        self.n_per_type = check_int(n_per_type, "n_per_type", minimum=1)
        self.n_lanes = check_int(n_lanes, "n_lanes", minimum=1)
        self.speed_noise = check_float(speed_noise, "speed_noise", minimum=0.0)
        self.lateral_noise = check_float(lateral_noise, "lateral_noise", minimum=0.0)
        self.radius = check_float(radius, "radius", minimum=0.0)
        if self.radius <= 0:
            raise ValueError(f"radius must be > 0, got {radius}")
        self.episode_steps = check_int(episode_steps, "episode_steps", minimum=1)
        self.n_factors = 1 + len(DRIVER_TYPES) * self.n_per_type
        self.object_types = np.r_[0, 1 + np.arange(self.n_factors - 1) % len(DRIVER_TYPES)].astype(np.int64)
        self.action_table = ACTION_TABLE.copy()

    # ------------------------------------------------------------------ config
    def to_config(self) -> dict[str, Any]:
        """JSON-ready description (``domain: "highway"``), rebuilt by :meth:`from_config`."""
        return {"domain": "highway", "n_per_type": self.n_per_type, "n_lanes": self.n_lanes,
                "speed_noise": self.speed_noise, "lateral_noise": self.lateral_noise, "radius": self.radius,
                "episode_steps": self.episode_steps}

    @classmethod
    def from_config(cls, config: Any) -> HighwayTraffic:
        """The domain of a :meth:`to_config` dict (a ValueError names an unknown field)."""
        return cls(**config_fields(config, "highway", ("n_per_type", "n_lanes", "speed_noise", "lateral_noise",
                                                      "radius", "episode_steps")))

    # -------------------------------------------------------------- dependency
    def dependency(self, states: ArrayLike) -> np.ndarray:
        """``g_f(s)`` of every vehicle: itself, then its nearest leader in its lane within ``radius`` or -1.

        Parameters
        ----------
        states : array of shape (..., n_factors, 4)

        Returns
        -------
        ndarray of int64, shape (..., n_factors, 2)
        """
        states = check_states(states, self.n_factors, self.factor_dim)
        x, y = states[..., 0], states[..., 1]
        centre = LANE_WIDTH * np.round(y / LANE_WIDTH)
        ahead = x[..., None, :] - x[..., :, None]  # [f, g] = x_g - x_f
        near = (np.abs(y[..., None, :] - centre[..., :, None]) <= 2.5) & (ahead > 0) & (ahead < self.radius)
        near[..., np.arange(self.n_factors), np.arange(self.n_factors)] = False
        gap = np.where(near, ahead, np.inf)
        leader = np.where(np.isfinite(gap.min(axis=-1)), gap.argmin(axis=-1), -1)
        own = np.broadcast_to(np.arange(self.n_factors), leader.shape)
        return np.stack([own, leader], axis=-1).astype(np.int64)

    # --------------------------------------------------------------- collection
    def simulate(self, n_samples: int, random_state: Any = None, *,
                 progress: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Steps of the real simulator: episodes of the ego's safe random policy, ``n_samples`` steps
        (:func:`mtfactors.data.collect_simulated` makes them a ``Transitions``).

        Parameters
        ----------
        n_samples : int
            Scene steps (each a transition of all ``n_factors`` vehicles).
        random_state : None, int or numpy.random.Generator
            Draws every episode's highway-env seed, the ego's actions and the process noise: the same seed,
            the same data.
        progress : bool, default False
            A progress bar of the steps on stderr.

        Returns
        -------
        states, next_states : ndarray of shape (n_samples, n_factors, 4)
        actions : int array of shape (n_samples,)
            In the order collected (episodes one after the other).

        Raises
        ------
        ImportError
            Without highway-env (the message says how to install it).
        """
        from .._progress import progress_bar

        n_samples = check_int(n_samples, "n_samples", minimum=1)
        rng = check_random_state(random_state)
        env = self._make_env()
        states = np.empty((n_samples, self.n_factors, self.factor_dim))
        next_states = np.empty_like(states)
        actions = np.empty(n_samples, dtype=np.int64)
        bar = progress_bar(n_samples, progress, "highway", "step")
        done = 0
        try:
            while done < n_samples:
                road = self._reset(env, int(rng.integers(2**31)))
                for _ in range(self.episode_steps):
                    if done == n_samples:
                        break
                    states[done] = self.read_states(road)
                    actions[done] = self._ego_action(states[done], rng)
                    _, _, terminated, truncated, _ = env.step(int(actions[done]))
                    self._add_noise(road, rng)
                    next_states[done] = self.read_states(road)
                    done += 1
                    bar.update(1)
                    if terminated or truncated or road.vehicles[0].crashed:
                        break
        finally:
            bar.close()
            env.close()
        return states, actions, next_states

    def read_states(self, road: Any) -> np.ndarray:
        """Every vehicle's factor ``(x, y, speed, heading)`` of a highway-env road: shape (n_factors, 4)."""
        return np.array([[v.position[0], v.position[1], v.speed, v.heading] for v in road.vehicles[:self.n_factors]])

    @staticmethod
    def driver_classes() -> dict[str, type]:
        """The highway-env vehicle class of each driver type (``IDMVehicle`` subclasses with
        :data:`DRIVER_TYPES`' parameters; made once per process)."""
        return dict(_driver_classes())

    def _make_env(self):
        try:
            import gymnasium as gym
            import highway_env  # noqa: F401  (registers the environments)
        except ImportError as error:
            raise ImportError(_INSTALL) from error
        config = {"vehicles_count": self.n_factors - 1, "lanes_count": self.n_lanes,
                  "duration": self.episode_steps, "policy_frequency": 1, "simulation_frequency": 15,
                  "controlled_vehicles": 1}
        return gym.make("highway-v0", config=config)

    def _reset(self, env, seed):
        """Reset highway-env and give every other vehicle its slot's driver type (its position, lane and speed
        as highway-env placed it); returns the road."""
        env.reset(seed=seed)
        road = env.unwrapped.road
        if len(road.vehicles) < self.n_factors:
            raise RuntimeError(f"highway-env placed {len(road.vehicles)} vehicles, {self.n_factors} expected")
        classes = list(self.driver_classes().values())
        targets = [params["target_speed"] for params in DRIVER_TYPES.values()]
        for f in range(1, self.n_factors):
            kind = int(self.object_types[f]) - 1
            vehicle = classes[kind].create_from(road.vehicles[f])
            vehicle.target_speed = targets[kind]
            road.vehicles[f] = vehicle
        return road

    def _add_noise(self, road, rng):
        """The process noise of one step on every vehicle but the ego (in place)."""
        others = road.vehicles[1:self.n_factors]
        speed = rng.normal(0.0, 1.0, len(others)) * self.speed_noise
        lateral = rng.normal(0.0, 1.0, len(others)) * self.lateral_noise
        for vehicle, dv, dy in zip(others, speed, lateral, strict=True):
            vehicle.speed = float(vehicle.speed + dv)
            vehicle.position = np.array([vehicle.position[0], vehicle.position[1] + dy])

    def _ego_action(self, state, rng):
        """The data's ego action: uniform among the safe ones (see the class docstring)."""
        x, y, speed = state[0, 0], state[0, 1], state[0, 2]
        lane = int(np.round(y / LANE_WIDTH))
        lanes = np.round(state[1:, 1] / LANE_WIDTH).astype(int)
        along = state[1:, 0] - x
        ahead = along[(lanes == lane) & (along > 0)]
        gap = ahead.min() if ahead.size else np.inf
        if gap < 15.0 + 1.2 * speed:
            return _SLOWER
        allowed = [_IDLE, _SLOWER]
        if gap > 30.0 + 1.5 * speed:
            allowed.append(_FASTER)
        for action, target in ((_LANE_LEFT, lane - 1), (_LANE_RIGHT, lane + 1)):
            if 0 <= target < self.n_lanes and not np.any((lanes == target) & (np.abs(along) < 25.0)):
                allowed.append(action)
        return int(allowed[int(rng.integers(len(allowed)))])
