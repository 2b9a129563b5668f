"""Tests of core/noise.py: counter-based normals, one formula on ints and on arrays."""

from diffdrive_ros.core.noise import noise_key, noise_keys, normal_pair, normal_pairs
import numpy as np


def test_float_and_array_forms_agree() -> None:
    """normal_pair on Python ints equals normal_pairs on uint64 arrays, draw by draw."""
    key = noise_key(42)
    want = np.array([normal_pair(key, k) for k in range(500)])
    got = normal_pairs(np.uint64(key), np.arange(500))
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-15)
    many = normal_pairs(noise_keys([1, 2, 3]), 7)
    assert many.shape == (3, 2)
    np.testing.assert_allclose(many[1], normal_pair(noise_key(2), 7), atol=1e-15)


def test_standard_normal_and_independent() -> None:
    """Mean 0, variance 1, left/right, successive draws and seeds uncorrelated (5 sigma)."""
    n = 100_000
    z = normal_pairs(np.uint64(noise_key(3)), np.arange(n))
    other = normal_pairs(np.uint64(noise_key(4)), np.arange(n))
    bound = 5.0 / np.sqrt(n)
    assert np.all(np.abs(z.mean(axis=0)) < bound)
    assert np.all(np.abs(z.var(axis=0) - 1.0) < 5.0 * np.sqrt(2.0 / n))
    for a, b in ((z[:, 0], z[:, 1]), (z[:-1, 0], z[1:, 0]), (z[:, 0], other[:, 0])):
        assert abs(np.corrcoef(a, b)[0, 1]) < bound
    # tails as a normal's: P(|z| > 3) = 0.0027
    assert abs(np.mean(np.abs(z) > 3.0) - 0.0027) < 0.001


def test_streams_repeat_and_differ() -> None:
    """The same key and draw give the same pair; another seed gives another."""
    assert normal_pair(noise_key(9), 5) == normal_pair(noise_key(9), 5)
    assert normal_pair(noise_key(9), 5) != normal_pair(noise_key(10), 5)
    assert normal_pair(noise_key(9), 5) != normal_pair(noise_key(9), 6)
