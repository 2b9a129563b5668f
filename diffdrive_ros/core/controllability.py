"""
Controllability by the Lie bracket (lecture note §1.4), computed numerically.

The lecture note is Phayuth, *My Lecture Note: Mobile Robot*, 2023.

The note defines the bracket of two vector fields on the configuration q as::

    [p1, p2] = dp2/dq p1 - dp1/dq p2

and calls the drive controllable where ``det[p1, p2, [p1, p2]] != 0``. This module evaluates the
definition with a central-difference Jacobian of whatever fields it is given, rather than the
bracket the note prints, so the printed result (``[sin th, -cos th, 0]`` and det = 1 for the
differential drive of eq. 1.8) becomes something to check, not an input.

Accuracy: with step ``eps`` the central difference has truncation error ``eps**2 |f'''| / 6``
and rounding error about ``1e-16 |f| / eps``; the default ``eps = 1e-6`` keeps both near 1e-10
for fields of order one, so a determinant is good to about 1e-9.
"""

from typing import Callable, Tuple

import numpy as np

VectorField = Callable[[np.ndarray], np.ndarray]

#: Default central-difference step.
EPS = 1e-6


def _evaluate(field: VectorField, q: np.ndarray, n: int) -> np.ndarray:
    value = np.asarray(field(q), dtype=float)
    if value.shape != (n,):
        raise ValueError(f'vector field returned shape {value.shape}, expected ({n},) for a '
                         f'configuration of {n} coordinates')
    return value


def _configuration(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.ndim != 1 or q.size == 0 or not np.all(np.isfinite(q)):
        raise ValueError(f'q = {q.tolist()!r} is invalid: must be a non-empty 1-D array of '
                         'finite numbers')
    return q


def jacobian(field: VectorField, q: np.ndarray, eps: float = EPS) -> np.ndarray:
    """
    Compute the Jacobian ``d field / dq`` by central differences.

    :param field: maps a configuration ``(n,)`` to a vector ``(n,)``.
    :param q: the configuration ``(n,)``.
    :param eps: the difference step (> 0).
    :returns: ``(n, n)``, element ``[i, j] = d field_i / d q_j``.
    :raises ValueError: if q, eps or the field's output shape is invalid.
    """
    q = _configuration(q)
    if not (eps > 0.0 and np.isfinite(eps)):
        raise ValueError(f'eps = {eps!r} is invalid: must be a finite number > 0')
    n = q.size
    out = np.empty((n, n))
    for j in range(n):
        step = np.zeros(n)
        step[j] = eps
        out[:, j] = (_evaluate(field, q + step, n) - _evaluate(field, q - step, n)) / (2.0 * eps)
    return out


def lie_bracket(p1: VectorField, p2: VectorField, q: np.ndarray,
                eps: float = EPS) -> np.ndarray:
    """
    Compute the Lie bracket ``[p1, p2] = dp2/dq p1 - dp1/dq p2`` at q (§1.4), numerically.

    :param p1: the first field.
    :param p2: the second field.
    :param q: the configuration ``(n,)``.
    :param eps: the difference step.
    :returns: the bracket ``(n,)``.
    """
    q = _configuration(q)
    n = q.size
    return (jacobian(p2, q, eps) @ _evaluate(p1, q, n)
            - jacobian(p1, q, eps) @ _evaluate(p2, q, n))


def bracket_matrix(p1: VectorField, p2: VectorField, q: np.ndarray,
                   eps: float = EPS) -> np.ndarray:
    """
    Build the matrix with columns ``p1(q), p2(q), [p1, p2](q)`` (§1.4).

    :param p1: the first field.
    :param p2: the second field.
    :param q: the configuration; must have 3 coordinates.
    :param eps: the difference step.
    :returns: ``(3, 3)``.
    :raises ValueError: if q does not have 3 coordinates.
    """
    q = _configuration(q)
    if q.size != 3:
        raise ValueError(f'q has {q.size} coordinates: det[p1, p2, [p1, p2]] needs 3')
    return np.column_stack([_evaluate(p1, q, 3), _evaluate(p2, q, 3),
                            lie_bracket(p1, p2, q, eps)])


def bracket_determinant(p1: VectorField, p2: VectorField, q: np.ndarray,
                        eps: float = EPS) -> float:
    """
    Return ``det[p1, p2, [p1, p2]]`` at q; nonzero means controllable there (§1.4).

    :param p1: the first field.
    :param p2: the second field.
    :param q: the configuration ``(3,)``.
    :param eps: the difference step.
    """
    return float(np.linalg.det(bracket_matrix(p1, p2, q, eps)))


def is_controllable(p1: VectorField, p2: VectorField, q: np.ndarray, tol: float = 1e-6,
                    eps: float = EPS) -> bool:
    """
    Return whether ``|det[p1, p2, [p1, p2]]| > tol`` at q.

    :param p1: the first field.
    :param p2: the second field.
    :param q: the configuration ``(3,)``.
    :param tol: the threshold, well above the numerical error (~1e-9).
    :param eps: the difference step.
    """
    return abs(bracket_determinant(p1, p2, q, eps)) > tol


def diff_drive_fields() -> Tuple[VectorField, VectorField]:
    """
    Return the input vector fields of eq. 1.8 on ``q = [x, y, theta]``.

    :returns: ``(p1, p2)``: ``p1 = [cos theta, sin theta, 0]`` (drive, input v) and
        ``p2 = [0, 0, 1]`` (turn, input omega).
    """
    def p1(q: np.ndarray) -> np.ndarray:
        return np.array([np.cos(q[2]), np.sin(q[2]), 0.0])

    def p2(q: np.ndarray) -> np.ndarray:
        return np.array([0.0, 0.0, 1.0])

    return p1, p2
