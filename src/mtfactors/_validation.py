"""Input validation shared by every public entry point.

Every check raises ``ValueError`` or ``TypeError`` whose message names the
argument, what was expected and what was received, so that bad input never
surfaces as a traceback from deep inside numpy.
"""

from __future__ import annotations

import numbers
import os
from typing import TypeAlias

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


def check_actions(actions: ArrayLike, n_actions: int, batch_shape: tuple[int, ...],
                  name: str = "actions") -> np.ndarray:
    """Check action indices: integers in ``[0, n_actions)`` of shape ``batch_shape``.

    Returns the actions as an int64 array of shape ``batch_shape``.
    """
    array = np.asarray(actions)
    if array.dtype == object or not (
        np.issubdtype(array.dtype, np.integer) or np.issubdtype(array.dtype, np.floating)
    ):
        raise TypeError(f"{name} must be integer action indices, got dtype {array.dtype}")
    if np.issubdtype(array.dtype, np.floating):
        if not np.all(np.isfinite(array)) or not np.all(array == np.round(array)):
            raise TypeError(f"{name} must be integer action indices, got non-integer values")
    array = array.astype(np.int64)
    if array.shape != tuple(batch_shape):
        raise ValueError(f"{name} must have shape {tuple(batch_shape)}, got shape {array.shape}")
    if array.size and (array.min() < 0 or array.max() >= n_actions):
        bad = array[(array < 0) | (array >= n_actions)].ravel()[0]
        raise ValueError(f"{name} must be in [0, {n_actions - 1}], got {bad}")
    return array
