"""
Counter-based Gaussian encoder noise: the same numbers for one base, a fleet or a whole bag.

A numpy ``Generator`` holds state, so N robots would need N generators stepped one by one. Here
the k-th pair of normals of a base is a pure function of its seed and k: SplitMix64 (Steele,
Lea and Flood, *Fast splittable pseudorandom number generators*, OOPSLA 2014), whose n-th output
from state ``s`` is ``mix64(s + n * GAMMA)``, gives two uniforms per pair, and the Box-Muller
transform turns them into two independent standard normals (left and right wheel). One formula
runs on Python ints for the live tick of one base and on ``uint64`` arrays for a fleet (one
element per robot) or a bag (one element per tick), so all three draw identical noise.
"""

import math
from typing import Any, Callable, NamedTuple, Tuple

import numpy as np
from numpy.typing import ArrayLike

_MASK = 2 ** 64 - 1
_GAMMA = 0x9E3779B97F4A7C15  # SplitMix64's increment, 2**64 / golden ratio, odd
_TWO_PI = 2.0 * math.pi
_ULP = 2.0 ** -53


class _Ops(NamedTuple):
    log: Callable[[Any], Any]
    sqrt: Callable[[Any], Any]
    cos: Callable[[Any], Any]
    sin: Callable[[Any], Any]


_FLOAT_OPS = _Ops(math.log, math.sqrt, math.cos, math.sin)
_NUMPY_OPS = _Ops(np.log, np.sqrt, np.cos, np.sin)


def _mix64(z: Any) -> Any:
    """SplitMix64's output function on a Python int or a ``uint64`` array (wrapping)."""
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK
    return z ^ (z >> 31)


def _uniform(z: Any) -> Any:
    """Map the top 53 bits of a 64-bit word to a float in (0, 1]."""
    return ((z >> 11) + 1) * _ULP


def _normals(ops: _Ops, key: Any, draw: Any) -> Tuple[Any, Any]:
    """Box-Muller on outputs ``2 draw + 1`` and ``2 draw + 2`` of the stream ``key``."""
    n = 2 * draw
    u1 = _uniform(_mix64((key + (n + 1) * _GAMMA) & _MASK))
    u2 = _uniform(_mix64((key + (n + 2) * _GAMMA) & _MASK))
    radius = ops.sqrt(-2.0 * ops.log(u1))
    angle = _TWO_PI * u2
    return radius * ops.cos(angle), radius * ops.sin(angle)


def noise_key(seed: int) -> int:
    """
    Return the stream key of a seed (its first SplitMix64 output), a Python int.

    :param seed: any integer (``seed`` parameter values are 0 to 2**31 - 1).
    """
    return int(_mix64((int(seed) * _GAMMA) & _MASK))


def noise_keys(seeds: ArrayLike) -> np.ndarray:
    """
    Return :func:`noise_key` of many seeds as a ``uint64`` array.

    :param seeds: integers, any shape.
    """
    return np.array([noise_key(s) for s in np.ravel(seeds).tolist()],
                    dtype=np.uint64).reshape(np.shape(seeds))


def normal_pair(key: int, draw: int) -> Tuple[float, float]:
    """
    Return draw number ``draw`` of stream ``key``: two standard normals ``(left, right)``.

    :param key: from :func:`noise_key`.
    :param draw: 0 for the first pair after (re-)seeding, then 1, 2...
    """
    return _normals(_FLOAT_OPS, key, int(draw))


def normal_pairs(keys: ArrayLike, draws: ArrayLike) -> np.ndarray:
    """
    Return :func:`normal_pair` elementwise over arrays as shape ``(..., 2)``: [left, right].

    :param keys: ``uint64`` stream keys (one per robot, or one for a whole bag).
    :param draws: draw numbers (non-negative integers); broadcast against ``keys``.
    """
    keys = np.asarray(keys, dtype=np.uint64)
    draws = np.asarray(draws, dtype=np.uint64)
    with np.errstate(over='ignore'):
        left, right = _normals(_NUMPY_OPS, keys, draws)
    return np.stack(np.broadcast_arrays(left, right), axis=-1)
