"""Tests of diffdrive_ros.core.controllability: the §1.4 Lie bracket, computed numerically."""

import math

from diffdrive_ros.core import controllability as ctl
import numpy as np
import pytest

P1, P2 = ctl.diff_drive_fields()
THETAS = np.linspace(-2 * math.pi, 2 * math.pi, 73)

# numerical-Jacobian tolerance: eps**2/6 truncation + 1e-16/eps rounding, eps = 1e-6 -> ~1e-10
TOL = 1e-8


@pytest.mark.parametrize('theta', THETAS)
def test_diff_drive_determinant_is_one(theta: float) -> None:
    """det[p1, p2, [p1, p2]] = 1 for every heading (§1.4), at arbitrary x, y."""
    q = np.array([3.7, -1.2, theta])
    assert ctl.bracket_determinant(P1, P2, q) == pytest.approx(1.0, abs=TOL)
    assert ctl.is_controllable(P1, P2, q)


def test_bracket_matches_the_printed_result() -> None:
    """The definition, evaluated numerically, gives the note's printed [sin th, -cos th, 0]."""
    for theta in THETAS:
        bracket = ctl.lie_bracket(P1, P2, np.array([0.0, 0.0, theta]))
        np.testing.assert_allclose(bracket, [math.sin(theta), -math.cos(theta), 0.0], atol=TOL)


def test_bracket_is_antisymmetric() -> None:
    """[p2, p1] = -[p1, p2], and [p, p] = 0."""
    q = np.array([0.1, 0.2, 0.7])
    np.testing.assert_allclose(ctl.lie_bracket(P2, P1, q), -ctl.lie_bracket(P1, P2, q), atol=TOL)
    np.testing.assert_allclose(ctl.lie_bracket(P1, P1, q), 0.0, atol=TOL)


def test_jacobian_of_a_known_field() -> None:
    """The central-difference Jacobian matches an analytic one."""
    def field(q: np.ndarray) -> np.ndarray:
        return np.array([q[0] * q[1], math.sin(q[2]) * q[0], q[1] ** 3])

    q = np.array([0.5, -2.0, 1.1])
    expected = np.array([[q[1], q[0], 0.0],
                         [math.sin(q[2]), 0.0, q[0] * math.cos(q[2])],
                         [0.0, 3 * q[1] ** 2, 0.0]])
    np.testing.assert_allclose(ctl.jacobian(field, q), expected, atol=1e-8)


def test_generic_bracket_of_linear_fields() -> None:
    """For linear fields A q and B q the bracket is (B A - A B) q, in any dimension."""
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(4, 4)), rng.normal(size=(4, 4))
    q = rng.normal(size=4)
    bracket = ctl.lie_bracket(lambda x: a @ x, lambda x: b @ x, q)
    np.testing.assert_allclose(bracket, (b @ a - a @ b) @ q, atol=1e-8)


@pytest.mark.parametrize('theta', [-2.0, 0.0, 0.4, 3.0])
def test_parallel_fields_are_not_controllable(theta: float) -> None:
    """Negative control: p1 and 2 p1 span one direction; their bracket is 0, det 0."""
    def twice(q: np.ndarray) -> np.ndarray:
        return 2.0 * P1(q)

    q = np.array([0.0, 0.0, theta])
    assert ctl.bracket_determinant(P1, twice, q) == pytest.approx(0.0, abs=TOL)
    assert not ctl.is_controllable(P1, twice, q)


def test_commuting_fields_are_not_controllable() -> None:
    """Negative control: two independent constant fields (a holonomic pair) have det 0."""
    def ex(q: np.ndarray) -> np.ndarray:
        return np.array([1.0, 0.0, 0.0])

    def ey(q: np.ndarray) -> np.ndarray:
        return np.array([0.0, 1.0, 0.0])

    assert ctl.bracket_determinant(ex, ey, np.array([1.0, 2.0, 3.0])) == 0.0


def test_bad_inputs_are_named() -> None:
    """Wrong dimensions, bad q or eps raise ValueError saying what is wrong."""
    with pytest.raises(ValueError, match='needs 3'):
        ctl.bracket_determinant(lambda q: q, lambda q: 2 * q, np.zeros(4))
    with pytest.raises(ValueError, match='q = '):
        ctl.lie_bracket(P1, P2, np.array([0.0, math.nan, 0.0]))
    with pytest.raises(ValueError, match='eps'):
        ctl.jacobian(P1, np.zeros(3), eps=0.0)
    with pytest.raises(ValueError, match='shape'):
        ctl.lie_bracket(P1, lambda q: np.zeros(2), np.zeros(3))
