"""Transition data: the one type every learner consumes.

A :class:`Transitions` holds ``N`` transitions ``(s_n, a_n, s'_n)`` of a
factored domain (Sec. 3.3): ``states`` and ``next_states`` of shape
``(N, n_factors, factor_dim)``, ``actions`` of shape ``(N,)`` (indices into the
domain's action table) and, optionally, the ground-truth ``object_types`` of
the factors (for inspecting a fitted grouping). It saves to and loads from a
versioned ``.npz``; everything is validated on the way in.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any, SupportsInt

import numpy as np
from numpy.typing import ArrayLike

from ._io import atomic_savez, load_npz
from ._validation import (
    RandomState,
    StrPath,
    check_int,
    check_memory,
    check_random_state,
)
from .domain import CollectingDomain
from .envs import KNOWN_DOMAINS, domain_from_config, resolve_domain

if TYPE_CHECKING:
    import gymnasium

FORMAT = "mtfactors.transitions"
FORMAT_VERSION = 1


class Transitions:
    """A validated batch of transitions.

    Parameters
    ----------
    states : array of shape (n_samples, n_factors, factor_dim)
    actions : int array of shape (n_samples,)
    next_states : array of shape (n_samples, n_factors, factor_dim)
    object_types : int array of shape (n_factors,), optional
        Ground-truth type of each factor (0 for the agent), where known.
    n_actions : int, optional
        When given, actions must lie in ``[0, n_actions)``.
    domain : dict, optional
        JSON-ready description of the domain that made the data
        (``domain.to_config()``), saved along.

    Raises
    ------
    ValueError, TypeError
        Naming the field that is wrong.
    """

    def __init__(self, states: ArrayLike, actions: ArrayLike, next_states: ArrayLike,
                 object_types: ArrayLike | None = None, *, n_actions: int | None = None,
                 domain: dict[str, Any] | None = None) -> None:
        states = _float3d(states, "states")
        next_states = _float3d(next_states, "next_states")
        if next_states.shape != states.shape:
            raise ValueError(f"next_states must have the shape of states {states.shape}, got {next_states.shape}")
        actions = np.asarray(actions)
        if actions.dtype == bool or not np.issubdtype(actions.dtype, np.integer):
            raise TypeError(f"actions must be an integer array, got dtype {actions.dtype}")
        if actions.shape != (states.shape[0],):
            raise ValueError(f"actions must have shape ({states.shape[0]},), got {actions.shape}")
        actions = actions.astype(np.int64)
        if actions.size and actions.min() < 0:
            raise ValueError(f"actions must be >= 0, got {actions.min()}")
        if n_actions is not None:
            n_actions = check_int(n_actions, "n_actions", minimum=1)
            if actions.size and actions.max() >= n_actions:
                raise ValueError(f"actions must be in [0, {n_actions - 1}], got {actions.max()}")
        if object_types is not None:
            object_types = np.asarray(object_types)
            if object_types.dtype == bool or not np.issubdtype(object_types.dtype, np.integer):
                raise TypeError(f"object_types must be an integer array, got dtype {object_types.dtype}")
            if object_types.shape != (states.shape[1],):
                raise ValueError(f"object_types must have shape ({states.shape[1]},), got {object_types.shape}")
            object_types = object_types.astype(np.int64)
            if object_types.min() < 0:
                raise ValueError(f"object_types must be >= 0 (0 for the agent), got {object_types.min()}")
        if domain is not None and not isinstance(domain, dict):
            raise TypeError(f"domain must be a dict (domain.to_config()), got {type(domain).__name__}")
        self.states = states
        self.actions = actions
        self.next_states = next_states
        self.object_types = object_types
        self.n_actions = n_actions
        self.domain = domain

    # ----------------------------------------------------------------- shape
    @property
    def n_samples(self) -> int:
        return self.states.shape[0]

    @property
    def n_factors(self) -> int:
        return self.states.shape[1]

    @property
    def factor_dim(self) -> int:
        return self.states.shape[2]

    def __len__(self) -> int:
        return self.n_samples

    def __repr__(self) -> str:
        return (
            f"Transitions(n_samples={self.n_samples}, n_factors={self.n_factors}, "
            f"factor_dim={self.factor_dim})"
        )

    # ------------------------------------------------------------- slicing
    def subset(self, index: ArrayLike) -> Transitions:
        """The transitions at ``index`` (an int array or a boolean mask)."""
        index = np.asarray(index)
        if index.dtype == bool:
            if index.shape != (self.n_samples,):
                raise ValueError(f"a boolean index must have shape ({self.n_samples},), got {index.shape}")
        elif not np.issubdtype(index.dtype, np.integer):
            raise TypeError(f"index must be integers or booleans, got dtype {index.dtype}")
        elif index.size and (index.min() < -self.n_samples or index.max() >= self.n_samples):
            raise ValueError(f"index out of range for {self.n_samples} samples")
        return Transitions(
            self.states[index], self.actions[index], self.next_states[index], self.object_types,
            n_actions=self.n_actions, domain=self.domain,
        )

    def split(self, fraction: float, random_state: RandomState = None) -> tuple[Transitions, Transitions]:
        """Random holdout split: ``(first, second)`` with ``round(fraction * N)``
        transitions in the first part (the paper trains on 2/3, Sec. 4.3)."""
        if not 0 < fraction < 1:
            raise ValueError(f"fraction must be in (0, 1), got {fraction}")
        rng = check_random_state(random_state)
        order = rng.permutation(self.n_samples)
        cut = int(round(fraction * self.n_samples))
        if cut == 0 or cut == self.n_samples:
            raise ValueError(f"cannot split {self.n_samples} samples with fraction {fraction}: one part would be empty")
        return self.subset(np.sort(order[:cut])), self.subset(np.sort(order[cut:]))

    # ----------------------------------------------------------------- I/O
    def save(self, path: StrPath) -> None:
        """Write a versioned ``.npz`` atomically (temporary file, then rename)."""
        meta = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "n_actions": self.n_actions,
            "domain": self.domain,
        }
        arrays = {"states": self.states, "actions": self.actions, "next_states": self.next_states}
        if self.object_types is not None:
            arrays["object_types"] = self.object_types
        atomic_savez(path, meta, arrays)

    @classmethod
    def load(cls, path: StrPath) -> Transitions:
        """Read a file written by :meth:`save`, validating everything.

        Raises
        ------
        ValueError
            When the file is missing, not an ``.npz``, truncated, crafted
            (see :func:`load_npz`), of another format or version, its arrays
            are invalid, or its domain (one of
            :data:`~mtfactors.domain.KNOWN_DOMAINS`) is invalid or does not
            match the arrays.
        """
        meta, arrays = load_npz(path, FORMAT, FORMAT_VERSION)
        for name in ("states", "actions", "next_states"):
            if name not in arrays:
                raise ValueError(f"{path}: missing array {name!r}")
        try:
            transitions = cls(
                arrays["states"], arrays["actions"], arrays["next_states"], arrays.get("object_types"),
                n_actions=meta.get("n_actions"), domain=meta.get("domain"),
            )
        except (TypeError, ValueError) as error:
            raise ValueError(f"{path}: invalid transitions: {error}") from error
        _check_known_domain(path, transitions)
        return transitions

    @classmethod
    def concatenate(cls, parts: Iterable[Transitions]) -> Transitions:
        """Stack several Transitions of the same domain."""
        parts = list(parts)
        if not parts or not all(isinstance(p, Transitions) for p in parts):
            raise TypeError("concatenate expects a non-empty sequence of Transitions")
        return cls(
            np.concatenate([p.states for p in parts]),
            np.concatenate([p.actions for p in parts]),
            np.concatenate([p.next_states for p in parts]),
            parts[0].object_types, n_actions=parts[0].n_actions, domain=parts[0].domain,
        )


def _check_known_domain(path: StrPath, transitions: Transitions) -> None:
    """A file's domain of :data:`~mtfactors.domain.KNOWN_DOMAINS` must be valid and match the arrays."""
    config = transitions.domain
    if not isinstance(config, dict) or config.get("domain") not in KNOWN_DOMAINS:
        return  # no domain, or one only its author can rebuild
    domain = domain_from_config(config, source=f"{path}: domain")
    expected = (domain.n_factors, domain.factor_dim)
    if (transitions.n_factors, transitions.factor_dim) != expected:
        raise ValueError(
            f"{path}: invalid transitions: states have {transitions.n_factors} factors of dimension "
            f"{transitions.factor_dim}, the file's domain has {expected[0]} of dimension {expected[1]}"
        )
    if transitions.n_actions is not None and transitions.n_actions != domain.n_actions:
        raise ValueError(f"{path}: invalid transitions: n_actions is {transitions.n_actions}, the file's domain has "
                         f"{domain.n_actions} actions")
    if transitions.actions.max() >= domain.n_actions:
        raise ValueError(f"{path}: invalid transitions: actions must be in [0, {domain.n_actions - 1}] (the file's "
                         f"domain), got {transitions.actions.max()}")


def _float3d(value: ArrayLike, name: str) -> np.ndarray:
    if isinstance(value, np.ndarray) and value.dtype.kind not in "biuf":
        raise TypeError(f"{name} must be a real numeric array, got dtype {value.dtype}")
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise TypeError(f"{name} must be a numeric array, got {type(value).__name__}") from error
    if array.ndim != 3:
        raise ValueError(f"{name} must have shape (n_samples, n_factors, factor_dim), got shape {array.shape}")
    if array.shape[0] == 0:
        raise ValueError(f"{name} must hold at least one transition, got 0")
    if array.shape[1] == 0 or array.shape[2] == 0:
        raise ValueError(f"{name} must have at least one factor of dimension >= 1, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {int(np.sum(~np.isfinite(array)))} NaN/inf entries")
    return array


# ------------------------------------------------------------------ collect
def collect_uniform(n_samples: int, random_state: RandomState = None,
                    domain: CollectingDomain | None = None) -> Transitions:
    """The paper's training data (Sec. 5.4): non-episodic transitions from
    states uniform over the whole state space and uniform actions.

    Parameters
    ----------
    n_samples : int
    random_state : None, int or numpy.random.Generator
    domain : LakeCrossing, optional
        The lake with the paper's constants by default.

    Returns
    -------
    Transitions
        With ``object_types`` and the domain's config.

    Raises
    ------
    ValueError, TypeError
        For a bad ``n_samples`` or ``random_state``, and before any work
        when the transitions would not fit in the machine's memory.
    """
    n_samples = check_int(n_samples, "n_samples", minimum=1)
    rng = check_random_state(random_state)
    domain = resolve_domain(domain, CollectingDomain)
    n_factors, factor_dim = int(domain.n_factors), int(domain.factor_dim)
    max_length = int(getattr(domain, "max_dependencies", 3))
    # states and next states (float64), the actions and the dependency tuples (int64) the step computes
    n_bytes = 8 * n_samples * (2 * n_factors * factor_dim + 1 + n_factors * max_length)
    check_memory(n_bytes, f"collect_uniform: n_samples={n_samples} ({n_factors} factors of dimension {factor_dim})",
                 "collect fewer samples, or in parts (Transitions.concatenate)")
    states = domain.sample_uniform(rng, (n_samples,))
    actions = domain.sample_actions(rng, (n_samples,))
    next_states = domain.step(states, actions, rng)
    return Transitions(
        states, actions, next_states, domain.object_types,
        n_actions=domain.n_actions, domain=domain.to_config(),
    )


#: Scene steps of one part of :func:`collect_simulated` (each part from its own seed, so that a collection into
#: ``parts`` resumes exactly).
SIMULATED_PART = 400


def collect_simulated(n_samples: int, random_state: RandomState = None, domain: Any = None, *,
                      progress: bool = False, parts: StrPath | None = None) -> Transitions:
    """Transitions of a domain that runs its own simulator (``domain.simulate``, e.g.
    :class:`~mtfactors.envs.HighwayTraffic`): episodes of the domain's data policy.

    The steps are collected in parts of :data:`SIMULATED_PART` steps, each from its own seed drawn up front from
    ``random_state``: the same seed gives the same data, with or without ``parts``.

    Parameters
    ----------
    n_samples : int
        Transitions (scene steps).
    random_state : None, int or numpy.random.Generator
        Everything the collection draws.
    domain : object with ``simulate(n_samples, rng, progress=)`` returning ``(states, actions, next_states)``
    progress : bool, default False
        A progress bar of the parts on stderr.
    parts : path, optional
        A directory for the finished parts (``part-00000.npz``, ..., written atomically): a collection
        interrupted and started again with the same arguments keeps them and collects only the rest.

    Returns
    -------
    Transitions
        With the domain's ``object_types`` and config.

    Raises
    ------
    TypeError
        If ``domain`` has no ``simulate``; an ImportError of the domain when its simulator is not installed.
    ValueError
        If ``parts`` holds a part of another collection.
    """
    from pathlib import Path

    from ._progress import progress_bar

    n_samples = check_int(n_samples, "n_samples", minimum=1)
    rng = check_random_state(random_state)
    if not callable(getattr(domain, "simulate", None)):
        raise TypeError(f"domain must run its own simulator (a simulate(n_samples, rng, progress=) method), got "
                        f"{type(domain).__name__}; collect_uniform draws the data of a domain that steps any state")
    n_factors, factor_dim = int(domain.n_factors), int(domain.factor_dim)
    check_memory(8 * n_samples * (2 * n_factors * factor_dim + 1),
                 f"collect_simulated: n_samples={n_samples} ({n_factors} factors of dimension {factor_dim})",
                 "collect fewer samples, or in parts (Transitions.concatenate)")
    sizes = [min(SIMULATED_PART, n_samples - start) for start in range(0, n_samples, SIMULATED_PART)]
    seeds = rng.integers(2**63, size=len(sizes))
    config = domain.to_config()
    pieces = []
    bar = progress_bar(len(sizes), progress, "collect", "part")
    try:
        for index, (size, seed) in enumerate(zip(sizes, seeds, strict=True)):
            path = None if parts is None else Path(parts) / f"part-{index:05d}.npz"
            if path is not None and path.exists():
                meta, arrays = load_npz(path, "mtfactors.collect-part", 1)
                if meta.get("seed") != int(seed) or meta.get("size") != size or meta.get("domain") != config:
                    raise ValueError(f"{path} is a part of another collection (seed, size or domain differ); "
                                     "use another parts directory")
                piece = (arrays["states"], arrays["actions"], arrays["next_states"])
            else:
                piece = domain.simulate(size, np.random.default_rng(int(seed)))
                if path is not None:
                    atomic_savez(path, {"format": "mtfactors.collect-part", "version": 1, "seed": int(seed),
                                        "size": size, "domain": config},
                                 dict(zip(("states", "actions", "next_states"), piece, strict=True)))
            pieces.append(piece)
            bar.update(1)
    finally:
        bar.close()
    states, actions, next_states = (np.concatenate([piece[k] for piece in pieces]) for k in range(3))
    return Transitions(states, actions, next_states, getattr(domain, "object_types", None),
                       n_actions=domain.n_actions, domain=config)


def collect_episodes(env: gymnasium.Env, policy: Callable[[Any, np.random.Generator], SupportsInt] | None = None,
                     n_episodes: int = 1, random_state: RandomState = None) -> Transitions:
    """Episodic transitions from a Gymnasium environment.

    Parameters
    ----------
    env : gymnasium.Env
        Observations must be the factored state ``(n_factors, factor_dim)``.
    policy : callable ``policy(observation, rng) -> action``, optional
        Uniform random actions by default.
    n_episodes : int
    random_state : None, int or numpy.random.Generator
        Seeds each episode's ``reset`` and the policy.

    Returns
    -------
    Transitions

    Raises
    ------
    ValueError, TypeError
        For a bad argument, and before any episode when even one step per
        episode would not fit in the machine's memory.
    """
    n_episodes = check_int(n_episodes, "n_episodes", minimum=1)
    if policy is not None and not callable(policy):
        raise TypeError(f"policy must be callable(observation, rng) -> action, got {type(policy).__name__}")
    rng = check_random_state(random_state)
    shape = getattr(getattr(env, "observation_space", None), "shape", None)
    if shape:  # every episode has at least one step: its observation and the next one
        check_memory(16 * n_episodes * math.prod(int(size) for size in shape),
                     f"collect_episodes: n_episodes={n_episodes} (observations of shape {tuple(shape)})",
                     "collect fewer episodes, or in parts (Transitions.concatenate)")
    states, actions, next_states = [], [], []
    object_types = None
    for _ in range(n_episodes):
        observation, info = env.reset(seed=int(rng.integers(2**31)))
        object_types = info.get("object_types", object_types)
        done = False
        while not done:
            action = (int(rng.integers(env.action_space.n))  # type: ignore[attr-defined]  # Discrete, as documented
                      if policy is None else int(policy(observation, rng)))
            next_observation, _, terminated, truncated, _ = env.step(action)
            states.append(observation)
            actions.append(action)
            next_states.append(next_observation)
            observation = next_observation
            done = terminated or truncated
    unwrapped = getattr(env, "unwrapped", env)
    domain = getattr(unwrapped, "domain", None)
    return Transitions(
        np.asarray(states), np.asarray(actions, dtype=np.int64), np.asarray(next_states), object_types,
        n_actions=int(env.action_space.n),  # type: ignore[attr-defined]  # a Discrete action space
        domain=domain.to_config() if domain is not None else None,
    )

