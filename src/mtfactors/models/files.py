"""The checks of a model file's fields: every array and table a loader reads goes through these.

The writer is :meth:`~mtfactors.models.base.FactoredModel.save`, the reader
:func:`~mtfactors.models.load_model`; a field that fails a check is refused
with a message that names it, so a loaded model either works or is refused at load.
"""

from __future__ import annotations

import numbers
from collections.abc import Mapping
from typing import Any

import numpy as np

MODEL_FORMAT = "mtfactors.model"
#: Version 2 records the factor family (``"family"``); version-1 files (no family: Gaussian) still load.
MODEL_VERSION = 2
#: The versions :func:`~mtfactors.models.load_model` reads.
READABLE_VERSIONS = (1, 2)

_KINDS = {"float": ("fiu", "real numbers"), "int": ("iu", "integers"), "bool": ("b", "booleans")}


def stored_array(arrays: Mapping[str, np.ndarray], name: str, kind: str,
                 shape: tuple[int | str, ...] | None = None) -> np.ndarray:
    """The array ``name`` of a model file, checked: present, of ``kind``
    ("float", "int" or "bool") and of ``shape`` (an int is an exact size, a
    str names a free size). Floats come back as float64, integers as int64.

    Raises
    ------
    ValueError
        Naming the array, what was expected and what was found.
    """
    if name not in arrays:
        raise ValueError(f"missing array {name!r}")
    array = arrays[name]
    kinds, described = _KINDS[kind]
    if array.dtype.kind not in kinds:
        raise ValueError(f"{name} must hold {described}, got dtype {array.dtype}")
    if shape is not None and (array.ndim != len(shape) or any(
            isinstance(size, int) and array.shape[axis] != size for axis, size in enumerate(shape))):
        shown = "(" + ", ".join(str(size) for size in shape) + ("," if len(shape) == 1 else "") + ")"
        raise ValueError(f"{name} must have shape {shown}, got {array.shape}")
    if kind == "float":
        return np.asarray(array, dtype=np.float64)
    return array.astype(np.int64) if kind == "int" else array


def stored_lengths(meta: dict[str, Any], max_length: int) -> list[int]:
    """The ``lengths`` table of a model file: distinct tuple lengths in
    ``[1, max_length]``, 1 among them (the factors alone and the pooled fallback).

    Raises
    ------
    ValueError
        Naming the field and what was found.
    """
    lengths = meta.get("lengths")
    shown = repr(lengths)[:80]
    if not isinstance(lengths, list) or not lengths:
        raise ValueError(f"lengths must be a non-empty list of tuple lengths, got {shown}")
    for length in lengths:
        if isinstance(length, bool) or not isinstance(length, numbers.Integral) or not 1 <= int(length) <= max_length:
            raise ValueError(f"lengths must be ints in [1, {max_length}] (the domain's longest tuple), got {shown}")
    if len(set(lengths)) != len(lengths):
        raise ValueError(f"lengths must be distinct, got {shown}")
    if 1 not in lengths:
        raise ValueError(f"lengths must include 1 (the factors alone and the pooled fallback), got {shown}")
    return [int(length) for length in lengths]
