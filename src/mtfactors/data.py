"""Transition data: the one type every learner consumes.

A :class:`Transitions` holds ``N`` transitions ``(s_n, a_n, s'_n)`` of a
factored domain (Sec. 3.3): ``states`` and ``next_states`` of shape
``(N, n_factors, factor_dim)``, ``actions`` of shape ``(N,)`` (indices into the
domain's action table) and, optionally, the ground-truth ``object_types`` of
the factors (for inspecting a fitted grouping). It saves to and loads from a
versioned ``.npz``; everything is validated on the way in.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import zipfile
import zlib
from collections.abc import Callable, Iterable, Mapping
from typing import IO, TYPE_CHECKING, Any, SupportsInt

import numpy as np
from numpy.typing import ArrayLike

from ._validation import (
    RandomState,
    StrPath,
    check_domain_config,
    check_int,
    check_memory,
    check_random_state,
    format_bytes,
)
from .domain import KNOWN_DOMAINS, CollectingDomain, domain_from_config, resolve_domain

if TYPE_CHECKING:
    import gymnasium

FORMAT = "mtfactors.transitions"
FORMAT_VERSION = 1

#: Longest JSON metadata (characters) a file may hold.
MAX_META_CHARS = 10_000_000
#: Deepest nesting of lists and objects in a file's JSON metadata.
MAX_META_DEPTH = 64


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


# ---------------------------------------------------------------- npz helpers
def atomic_savez(path: StrPath, meta: dict[str, Any], arrays: Mapping[str, ArrayLike]) -> None:
    """Save ``arrays`` and the JSON ``meta`` into one ``.npz``, atomically.

    The JSON is stored as the array ``__meta__`` (a unicode scalar), so the file
    never needs pickle to read.
    """
    path = os.fspath(path)
    if not path.endswith(".npz"):
        raise ValueError(f"path must end with .npz, got {path!r}")
    payload: dict[str, Any] = {"__meta__": np.array(json.dumps(meta))}  # Any: else mypy matches it to allow_pickle
    for name, array in arrays.items():
        if name == "__meta__":
            raise ValueError("'__meta__' is reserved")
        payload[name] = np.asarray(array)
    atomic_write(path, lambda handle: np.savez(handle, **payload), binary=True)


def atomic_write_text(path: StrPath, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` through a temporary file in the same
    directory and a rename, creating the directory if needed."""
    atomic_write(os.fspath(path), lambda handle: handle.write(text), binary=False)


def atomic_write(path: StrPath, write: Callable[[IO[Any]], object], binary: bool = True) -> None:
    """Call ``write(handle)`` on a temporary file beside ``path``, then rename
    it to ``path``; on any error the temporary file is removed."""
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=directory, suffix=os.path.splitext(path)[1] + ".tmp")
    try:
        with (os.fdopen(fd, "wb") if binary else os.fdopen(fd, "w", encoding="utf-8")) as handle:
            write(handle)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file the usual mode
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _umask() -> int:
    """The process umask (read by setting and restoring it)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def load_npz(path: StrPath, expected_format: str,
             expected_version: int) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read an ``.npz`` written by :func:`atomic_savez` and check its format.

    Every member's ``.npy`` header is read and checked before any array is:
    a member must be an array (never pickle: no object dtype), of a shape
    whose bytes the member holds and the machine's memory can take; the JSON
    metadata is at most :data:`MAX_META_CHARS` characters and
    :data:`MAX_META_DEPTH` levels deep, and a domain description in it may
    not claim an absurd size (:func:`~mtfactors._validation.check_domain_config`).

    Returns ``(meta, arrays)``. Raises ``ValueError`` with the path for a
    missing, corrupt, foreign, newer or oversized file; never unpickles and
    never allocates what a header claims before checking it.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise ValueError(f"{path}: no such file")
    try:
        with zipfile.ZipFile(path) as archive:
            arrays = _read_arrays(path, archive)
    except _Refused as error:
        raise ValueError(str(error)) from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, zlib.error, NotImplementedError,
            RuntimeError) as error:  # RuntimeError: an encrypted member; NotImplementedError: unknown compression
        raise ValueError(f"{path}: not a readable .npz file ({error})") from error
    if "__meta__" not in arrays:
        raise ValueError(f"{path}: not an mtfactors file (no metadata); expected {expected_format}")
    meta = _parse_meta(path, arrays.pop("__meta__"))
    if not isinstance(meta, dict) or meta.get("format") != expected_format:
        found = meta.get("format") if isinstance(meta, dict) else None
        raise ValueError(f"{path}: expected a {expected_format} file, got {found!r}")
    version = meta.get("version")
    if not isinstance(version, int) or isinstance(version, bool) or version < 1 or version > expected_version:
        raise ValueError(
            f"{path}: unsupported {expected_format} version {version!r} (this mtfactors reads up to {expected_version})"
        )
    check_domain_config(meta.get("domain"), f"{path}: domain")
    return meta, arrays


class _Refused(ValueError):
    """A refusal of :func:`load_npz` whose message is final (it names the file)."""


def _read_arrays(path: str, archive: zipfile.ZipFile) -> dict[str, np.ndarray]:
    """Check every member's header, then read the arrays (as ``numpy.load`` does)."""
    members = []
    total = 0
    seen = set()
    for info in archive.infolist():
        name = info.filename
        if not name.endswith(".npy"):
            raise _Refused(f"{path}: not a readable .npz file: member {name!r} is not a .npy array")
        if name in seen:
            raise _Refused(f"{path}: not a readable .npz file: member {name!r} appears twice")
        seen.add(name)
        with archive.open(info) as handle:
            dtype, shape = _read_header(path, name, handle)
            header_size = handle.tell()
        count = math.prod(shape)
        n_bytes = count * dtype.itemsize
        held = info.file_size - header_size
        if info.compress_type == zipfile.ZIP_STORED:
            held = min(held, info.compress_size - header_size)
        if n_bytes > held:
            raise _Refused(
                f"{path}: not a readable .npz file: {name} claims shape {shape} of {dtype} "
                f"({format_bytes(n_bytes)}) but holds only {max(held, 0)} bytes of data"
            )
        if dtype.itemsize == 0 and count > 0:
            raise _Refused(f"{path}: not a readable .npz file: {name} has dtype {dtype} of size 0 with shape {shape}")
        if name == "__meta__.npy" and n_bytes > 4 * MAX_META_CHARS:
            raise _Refused(f"{path}: metadata too large: {format_bytes(n_bytes)}, more than the limit of "
                           f"{MAX_META_CHARS} characters")
        total += count * max(dtype.itemsize, 8)  # as read, and as float64 / int64 once validated
        members.append((name[:-4], info))
    try:
        check_memory(total, f"{path}: the arrays of the file", "this is not a file to load on this machine")
    except ValueError as error:
        raise _Refused(str(error)) from None
    arrays = {}
    for key, info in members:
        with archive.open(info) as handle:
            arrays[key] = np.lib.format.read_array(handle, allow_pickle=False)
    return arrays


def _read_header(path: str, name: str, handle: IO[bytes]) -> tuple[np.dtype, tuple[int, ...]]:
    """The dtype and shape of a ``.npy`` member, read from its header alone."""
    try:
        version = np.lib.format.read_magic(handle)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(handle)
        elif version == (2, 0):
            shape, _, dtype = np.lib.format.read_array_header_2_0(handle)
        else:
            raise ValueError(f"unsupported .npy format version {version}")
    except (ValueError, EOFError, SyntaxError, RecursionError, MemoryError, OverflowError) as error:
        raise _Refused(f"{path}: not a readable .npz file: {name} has a malformed .npy header ({error})") from None
    if dtype.hasobject:
        raise _Refused(f"{path}: not a readable .npz file: {name} has dtype object, which only pickle could read "
                       "(refused)")
    if any(size < 0 for size in shape):
        raise _Refused(f"{path}: not a readable .npz file: {name} has a negative shape {shape}")
    return dtype, tuple(int(size) for size in shape)


def _parse_meta(path: str, array: np.ndarray) -> Any:
    """The JSON of a file's ``__meta__`` array, refusing an oversized or deeply nested one."""
    if array.dtype.kind != "U" or array.shape != ():
        raise ValueError(f"{path}: corrupt metadata (expected a JSON string, got an array of dtype {array.dtype} "
                         f"and shape {array.shape})")
    text = str(array)
    if len(text) > MAX_META_CHARS:
        raise ValueError(f"{path}: metadata too large: {len(text)} characters, more than the limit of "
                         f"{MAX_META_CHARS}")
    try:
        meta = json.loads(text)
    except RecursionError:
        raise ValueError(f"{path}: corrupt metadata (JSON nested too deeply; the limit is {MAX_META_DEPTH} "
                         "levels)") from None
    except ValueError as error:  # JSONDecodeError, and integers of more digits than Python converts
        raise ValueError(f"{path}: corrupt metadata ({error})") from error
    if _json_depth(meta) > MAX_META_DEPTH:
        raise ValueError(f"{path}: corrupt metadata (JSON nested more than {MAX_META_DEPTH} levels deep)")
    return meta


def _json_depth(value: Any) -> int:
    """Deepest nesting of lists and dicts in parsed JSON (without recursion)."""
    deepest = 0
    stack = [(value, 1)]
    while stack:
        item, depth = stack.pop()
        children = item.values() if isinstance(item, dict) else item if isinstance(item, list) else None
        if children is None:
            continue
        deepest = max(deepest, depth)
        if depth <= MAX_META_DEPTH:  # deeper than the limit is enough to know
            stack.extend((child, depth + 1) for child in children)
    return deepest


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

