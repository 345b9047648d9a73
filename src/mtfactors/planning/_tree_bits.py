"""Bit-level helpers of the extremely randomised trees, each beside its plain-numpy reference.

The builder (:mod:`mtfactors.planning._tree_build`) compares int32 keys
instead of float32 inputs, draws its thresholds from its own random stream,
and :func:`mtfactors.planning.trees.locality_order` sorts rows along a
Z-order curve; this module holds those three, and for each kernel the
reference the tests (``tests/test_kernels_trees.py``) hold it to:

* **float keys** (:func:`float_to_key`, :func:`key_to_float`,
  :func:`float32_at_most`, :func:`float32_below`): numpy's bit views and
  ``np.nextafter`` (:func:`float_keys`, which the builder also uses to convert
  its inputs, :func:`keys_to_floats`, :func:`float32_at_most_reference`);
* **the random stream** (:func:`next_uniform`, SplitMix64):
  :func:`splitmix64_reference`;
* **the Z-order** (:func:`morton_codes`): :func:`morton_codes_reference`.
"""

from __future__ import annotations

import numba
import numpy as np
from llvmlite import ir as llvm_ir
from numba.extending import intrinsic


# ---------------------------------------------------------------- float keys
def float_keys(x):
    """int32 keys that order like the float32 values (``-0.0`` taken as ``+0.0``).

    The builder compares and takes minima and maxima of keys: integer
    reductions vectorise, float ones do not (NaN rules). Inputs must not be NaN.
    The numpy reference of :func:`float_to_key`.

    Parameters
    ----------
    x : array of any shape (used as float32)

    Returns
    -------
    int32 array of the same shape
    """
    bits = (np.asarray(x, dtype=np.float32) + np.float32(0.0)).view(np.int32)
    return np.where(bits >= 0, bits, bits ^ np.int32(0x7FFFFFFF)).astype(np.int32)


def keys_to_floats(keys):
    """The float32 values of int32 keys (inverse of :func:`float_keys`): the reference of :func:`key_to_float`.

    Parameters
    ----------
    keys : int32 array of any shape

    Returns
    -------
    float32 array of the same shape
    """
    keys = np.asarray(keys, dtype=np.int32)
    return np.where(keys >= 0, keys, keys ^ np.int32(0x7FFFFFFF)).astype(np.int32).view(np.float32)


def float32_at_most_reference(t):
    """The largest float32 ``<= t`` for float64 ``t`` (array of any shape): the reference of :func:`float32_at_most`."""
    t = np.asarray(t, dtype=np.float64)
    t32 = t.astype(np.float32)
    return np.where(t32.astype(np.float64) > t, np.nextafter(t32, np.float32(-np.inf)), t32).astype(np.float32)


@numba.njit(inline="always")
def float32_at_most(t):
    """The largest float32 that is ``<= t`` (float64)."""
    t32 = np.float32(t)
    if np.float64(t32) > t:
        t32 = float32_below(t32)
    return t32


@numba.njit(inline="always")
def float32_below(value):
    """The largest float32 below a finite float32 (reference ``np.nextafter`` towards -inf, without the libm call)."""
    bits = _bits_of_float32(value)
    if value > 0:
        return _float32_of_bits(bits - np.int32(1))
    if value < 0:
        return _float32_of_bits(bits + np.int32(1))
    return _float32_of_bits(np.int32(-2147483647))  # -0x7FFFFFFF: the negative smallest subnormal


@intrinsic
def _bits_of_float32(typingctx, value):
    """The bits of a float32 as an int32 (no conversion)."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], llvm_ir.IntType(32))

    return numba.types.int32(numba.types.float32), codegen


@intrinsic
def _float32_of_bits(typingctx, bits):
    """The float32 whose bits an int32 holds."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], llvm_ir.FloatType())

    return numba.types.float32(numba.types.int32), codegen


@numba.njit(inline="always")
def key_to_float(key):
    """The float32 of one int32 key (inverse of :func:`float_keys`; reference :func:`keys_to_floats`)."""
    return _float32_of_bits(key if key >= 0 else key ^ np.int32(0x7FFFFFFF))


@numba.njit(inline="always")
def float_to_key(value):
    """The int32 key of one float32 (reference :func:`float_keys`)."""
    bits = _bits_of_float32(value + np.float32(0.0))
    return bits if bits >= 0 else bits ^ np.int32(0x7FFFFFFF)


# ---------------------------------------------------------------- random stream
@numba.njit(inline="always")
def next_uniform(state):
    """SplitMix64 (Steele, Lea and Flood 2014): advance ``state[0]``, return a double in [0, 1)."""
    z = state[0] + np.uint64(0x9E3779B97F4A7C15)
    state[0] = z
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    return np.float64(z >> np.uint64(11)) * (1.0 / 9007199254740992.0)


def splitmix64_reference(seeds, n):
    """The first ``n`` doubles of the SplitMix64 stream of each seed (the reference of :func:`next_uniform`).

    Parameters
    ----------
    seeds : uint64 array of shape (m,)
    n : int

    Returns
    -------
    float64 array of shape (m, n), in [0, 1)
    """
    state = np.array(seeds, dtype=np.uint64).reshape(-1)
    out = np.empty((state.size, n))
    for i in range(n):
        state += np.uint64(0x9E3779B97F4A7C15)
        z = (state ^ (state >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
        out[:, i] = (z >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)
    return out


# ---------------------------------------------------------------- Z-order
@numba.njit(cache=True)
def morton_codes(x, low, scale, bits):
    """Interleave the ``bits``-bit quantised features of each row into one code."""
    n, n_features = x.shape
    codes = np.zeros(n, dtype=np.uint64)
    top = (1 << bits) - 1
    one = np.uint64(1)
    for i in range(n):
        code = np.uint64(0)
        for k in range(n_features):
            q = np.uint64(min(max(np.int64((x[i, k] - low[k]) * scale[k]), 0), top))
            for b in range(bits):
                code |= ((q >> np.uint64(b)) & one) << np.uint64(b * n_features + k)
        codes[i] = code
    return codes


def morton_codes_reference(x, low, scale, bits):
    """:func:`morton_codes` in vectorised numpy.

    Parameters
    ----------
    x : float64 array of shape (n, n_features)
    low, scale : float64 arrays of shape (n_features,)
        Each feature is quantised as ``(x - low) * scale``, clipped to ``[0, 2**bits - 1]``.
    bits : int
        Bits per feature, with ``bits * n_features <= 64``.

    Returns
    -------
    uint64 array of shape (n,)
    """
    n, n_features = x.shape
    quantised = np.clip(((x - low) * scale).astype(np.int64), 0, (1 << bits) - 1).astype(np.uint64)
    codes = np.zeros(n, dtype=np.uint64)
    for b in range(bits):
        for k in range(n_features):
            codes |= ((quantised[:, k] >> np.uint64(b)) & np.uint64(1)) << np.uint64(b * n_features + k)
    return codes
