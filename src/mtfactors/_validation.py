"""Input validation shared by every public entry point.

Every check raises ``ValueError`` or ``TypeError`` whose message names the
argument, what was expected and what was received, so that bad input never
surfaces as a traceback from deep inside numpy.
"""

from __future__ import annotations

import contextlib
import numbers
import os
import re
from collections.abc import Iterator, Mapping, Sequence
from typing import Any, TypeAlias

import numpy as np
from numpy.typing import ArrayLike

#: What every ``random_state`` (and ``rng``) argument accepts.
RandomState: TypeAlias = "np.random.Generator | int | None"
#: A file path.
StrPath: TypeAlias = "str | os.PathLike[str]"


def check_random_state(random_state: RandomState, name: str = "random_state") -> np.random.Generator:
    """Turn ``None``, an int or a ``numpy.random.Generator`` into a Generator.

    A Generator is returned as it is (not copied), so that a top-level call can
    make one Generator and pass it down.
    """
    if random_state is None:
        return np.random.default_rng()
    if isinstance(random_state, np.random.Generator):
        return random_state
    if isinstance(random_state, numbers.Integral) and not isinstance(random_state, bool):
        if random_state < 0:
            raise ValueError(f"{name} must be a non-negative int, got {random_state}")
        return np.random.default_rng(int(random_state))
    raise TypeError(
        f"{name} must be None, a non-negative int or a numpy.random.Generator, "
        f"got {type(random_state).__name__}"
    )


def check_int(value: object, name: str, *, minimum: int | None = None, maximum: int | None = None) -> int:
    """Check that ``value`` is an integer within ``[minimum, maximum]``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an int, got {type(value).__name__} ({value!r})")
    value = int(value)
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    if maximum is not None and value > maximum:
        raise ValueError(f"{name} must be <= {maximum}, got {value}")
    return value


def check_float(value: object, name: str, *, minimum: float | None = None, maximum: float | None = None,
                strict_minimum: bool = False) -> float:
    """Check that ``value`` is a finite real number within the given bounds."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} ({value!r})")
    value = float(value)
    if not np.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    if minimum is not None:
        if strict_minimum and value <= minimum:
            raise ValueError(f"{name} must be > {minimum}, got {value}")
        if not strict_minimum and value < minimum:
            raise ValueError(f"{name} must be >= {minimum}, got {value}")
    if maximum is not None and value > maximum:
        raise ValueError(f"{name} must be <= {maximum}, got {value}")
    return value


def check_bool(value: object, name: str) -> bool:
    """Check that ``value`` is ``True`` or ``False`` (a numpy bool too); returns a Python bool."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False, got {type(value).__name__} ({value!r})")
    return bool(value)


def check_choice(value: object, name: str, choices: Sequence[object]) -> Any:
    """Check that ``value`` is one of ``choices`` (compared with ``==``, types too: ``True`` is not ``1``)."""
    if not any(type(value) is type(choice) and value == choice for choice in choices):
        shown = ", ".join(repr(choice) for choice in choices)
        raise ValueError(f"{name} must be one of {shown}, got {value!r}")
    return value


def check_batch_shape(batch_shape: object, name: str = "batch_shape") -> tuple[int, ...]:
    """A batch shape (an int, or a sequence of non-negative ints) as a tuple; ``True`` and floats are refused."""
    if isinstance(batch_shape, numbers.Integral) and not isinstance(batch_shape, bool):
        batch_shape = (int(batch_shape),)
    if isinstance(batch_shape, (str, bytes)):
        raise TypeError(f"{name} must be an int or a tuple of ints, got {batch_shape!r}")
    try:
        shape = tuple(check_int(v, name) for v in batch_shape)  # type: ignore[attr-defined]
    except TypeError:
        raise TypeError(f"{name} must be an int or a tuple of ints, got {batch_shape!r}") from None
    if any(v < 0 for v in shape):
        raise ValueError(f"{name} must be non-negative, got {shape}")
    return shape


def as_float_array(value: ArrayLike, name: str) -> np.ndarray:
    """Convert to a float64 array, with a clear error for non-numeric input."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise TypeError(f"{name} must be an array of numbers, got {type(value).__name__}") from error
    return array


def check_states(states: ArrayLike, n_factors: int, factor_dim: int, name: str = "states") -> np.ndarray:
    """Check a batch of factored states of shape ``(..., n_factors, factor_dim)``.

    Returns the states as a float64 array.
    """
    array = as_float_array(states, name)
    if array.ndim < 2 or array.shape[-2:] != (n_factors, factor_dim):
        raise ValueError(
            f"{name} must have shape (..., {n_factors}, {factor_dim}), got shape {array.shape}"
        )
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {int(np.sum(~np.isfinite(array)))} NaN/inf entries")
    return array


def integer_array(values: ArrayLike, name: str, what: str) -> np.ndarray:
    """``values`` as an int64 array: integers, or floats that are whole numbers; else a TypeError saying ``name``
    must be ``what`` (e.g. "integer action indices")."""
    array = np.asarray(values)
    if array.dtype == object or not (np.issubdtype(array.dtype, np.integer) or np.issubdtype(array.dtype, np.floating)):
        raise TypeError(f"{name} must be {what}, got dtype {array.dtype}")
    if np.issubdtype(array.dtype, np.floating):
        if not np.all(np.isfinite(array)) or not np.all(array == np.round(array)):
            raise TypeError(f"{name} must be {what}, got non-integer values")
    return array.astype(np.int64)


def check_actions(actions: ArrayLike, n_actions: int, batch_shape: tuple[int, ...],
                  name: str = "actions") -> np.ndarray:
    """Check action indices: integers in ``[0, n_actions)`` of shape ``batch_shape``.

    Returns the actions as an int64 array of shape ``batch_shape``.
    """
    array = integer_array(actions, name, "integer action indices")
    if array.shape != tuple(batch_shape):
        raise ValueError(f"{name} must have shape {tuple(batch_shape)}, got shape {array.shape}")
    if array.size and (array.min() < 0 or array.max() >= n_actions):
        bad = array[(array < 0) | (array >= n_actions)].ravel()[0]
        raise ValueError(f"{name} must be in [0, {n_actions - 1}], got {bad}")
    return array


# ------------------------------------------------------------------ resources
#: Memory assumed when the machine's physical memory cannot be read (8 GiB).
FALLBACK_MEMORY_BYTES = 8 * 2**30
#: Most factors (agent and objects) a stored domain description may claim.
MAX_FACTORS = 10_000


def memory_limit() -> int:
    """Bytes of physical memory of this machine (:data:`FALLBACK_MEMORY_BYTES`
    when the platform does not tell)."""
    try:
        pages, page_size = os.sysconf("SC_PHYS_PAGES"), os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, OSError, ValueError):  # not a POSIX system, or the names are unknown
        return FALLBACK_MEMORY_BYTES
    if pages <= 0 or page_size <= 0:
        return FALLBACK_MEMORY_BYTES
    return int(pages) * int(page_size)


def format_bytes(n_bytes: float) -> str:
    """``n_bytes`` in binary units, e.g. ``"7.3 TiB"`` (for messages)."""
    value = float(n_bytes)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(value) < 1024 or unit == "PiB":
            return f"{value:.0f} {unit}" if unit == "B" else f"{value:.1f} {unit}"
        value /= 1024
    return f"{value:.1f} PiB"  # pragma: no cover  (the loop always returns)


def check_memory(n_bytes: int | float, what: str, hint: str = "") -> int:
    """Refuse work whose estimated memory exceeds this machine's memory, before allocating it.

    Parameters
    ----------
    n_bytes : int or float
        Estimated bytes (a Python int does not overflow, so compute it with Python ints).
    what : str
        What needs the memory, naming the argument (e.g. ``"collect_uniform: n_samples=10**12"``).
    hint : str, optional
        What to do instead, appended to the message.

    Returns
    -------
    int
        The limit in bytes (:func:`memory_limit`).

    Raises
    ------
    ValueError
        Naming ``what``, the estimate and the limit.
    """
    limit = memory_limit()
    if n_bytes > limit:
        raise ValueError(
            f"{what} would need about {format_bytes(n_bytes)} of memory (estimate), more than this machine's "
            f"{format_bytes(limit)}{'; ' + hint if hint else ''}"
        )
    return limit


def check_domain_config(config: object, source: str = "domain") -> None:
    """Refuse a stored domain description (``domain.to_config()``) that claims an absurd size.

    A file's description is checked before the domain is built from it: a
    domain allocates tables over its factors (the lake: every pair of
    factors and of types), so ``n_objects_per_type`` (at the top level or
    under ``"params"``) may claim at most :data:`MAX_FACTORS` factors and
    ``max_neighbours`` at most :data:`MAX_FACTORS` neighbours. Everything
    else is the domain's own ``from_config`` to check.

    Raises
    ------
    ValueError
        Naming ``source`` and the field.
    """
    if not isinstance(config, dict):
        return
    fields = dict(config)
    if isinstance(config.get("params"), dict):
        fields.update(config["params"])
    counts = fields.get("n_objects_per_type")
    if isinstance(counts, (list, tuple)):
        if len(counts) > MAX_FACTORS:
            raise ValueError(f"{source}: n_objects_per_type lists {len(counts)} types, more than the limit of "
                             f"{MAX_FACTORS}")
        numbers_only = [int(c) for c in counts if isinstance(c, numbers.Integral) and not isinstance(c, bool)]
        total = sum(c for c in numbers_only if c > 0)
        if total > MAX_FACTORS:
            raise ValueError(f"{source}: n_objects_per_type claims {total} objects, more than the limit of "
                             f"{MAX_FACTORS} factors a domain description may claim")
        n_factors, n_types = total + 1, len(counts) + 1
        check_memory(8 * 4 * (n_factors**2 + n_types**2), f"{source}: a domain of {n_factors} factors and "
                     f"{n_types} types (its tables over pairs of factors and of types)")
    neighbours = fields.get("max_neighbours")
    if isinstance(neighbours, numbers.Integral) and not isinstance(neighbours, bool) and int(neighbours) > MAX_FACTORS:
        raise ValueError(f"{source}: max_neighbours is {neighbours}, more than the limit of {MAX_FACTORS}")


@contextlib.contextmanager
def parameters_named(names: Mapping[str, str]) -> Iterator[None]:
    """Errors raised inside name the caller's words for a parameter: a ``ValueError`` or ``TypeError`` whose
    message starts with a key of ``names`` (``"n_samples must be >= 2, got 1"``) is raised again with that
    word replaced (``"--fqi-samples must be >= 2, got 1"``, ``"fitted_q.n_samples must be ..."``).

    The check itself stays where the parameter enters the library: this only translates its message for a
    command line or a preset file. Other errors pass unchanged.
    """
    try:
        yield
    except (ValueError, TypeError) as error:
        message = str(error)
        match = re.match(r"\w+", message)
        if match is None or match.group(0) not in names:
            raise
        kind = TypeError if isinstance(error, TypeError) else ValueError
        raise kind(names[match.group(0)] + message[match.end():]) from None


def config_fields(config: Any, domain: str, known: Any) -> dict[str, Any]:
    """The constructor arguments of a domain's ``to_config()`` dict, checked: it names ``domain`` and no field
    outside ``known``.

    Raises
    ------
    ValueError
        If ``config`` is not a ``domain`` config or has unknown fields (named, with the known ones).
    """
    if not isinstance(config, dict) or config.get("domain") != domain:
        raise ValueError(f"config must be a {domain} domain config ({{'domain': '{domain}', ...}}), got {config!r}")
    fields = {key: value for key, value in config.items() if key != "domain"}
    unknown = sorted(set(fields) - set(known))
    if unknown:
        raise ValueError(f"config has unknown fields {unknown}; known: {sorted(known)}")
    return fields


def check_int_tuple(value: Any, name: str) -> tuple[int, ...]:
    """``value`` as a tuple of ints, or a TypeError naming ``name``."""
    if isinstance(value, (str, bytes)) or isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be a sequence of ints, got {value!r}")
    try:
        items = tuple(value)
    except TypeError:
        raise TypeError(f"{name} must be a sequence of ints, got {type(value).__name__}") from None
    return tuple(check_int(item, name) for item in items)


def check_types_subset(value: Any, n_types: int, name: str, what: str) -> tuple[int, ...]:
    """A subset of the types ``1..n_types`` (sorted, distinct): ``value``, or ``(2,)`` when None and there are
    two types or more (``()`` with one). ``what`` names the objects ("object", "sheep") in the message."""
    if value is None:
        value = (2,) if n_types >= 2 else ()
    types = check_int_tuple(value, name)
    if any(not 1 <= t <= n_types for t in types):
        raise ValueError(f"{name} must be {what} types in 1..{n_types}, got {value!r}")
    return tuple(sorted(set(types)))


def check_discount(gamma: Any) -> float:
    """A discount factor in ``[0, 1)``."""
    gamma = check_float(gamma, "gamma", minimum=0.0)
    if gamma >= 1.0:
        raise ValueError(f"gamma must be < 1, got {gamma}")
    return gamma
