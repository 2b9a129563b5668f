"""
Reference trajectories ``x(t), y(t)`` with analytic first and second time derivatives.

The inverse-kinematics problem of §1.3 asks for a smooth reference whose velocity and
acceleration are defined; eqs. 1.12-1.13 (:mod:`.tracking`) turn them into ``v(t)`` and
``omega(t)``. Every shape here gives ``x, y``, ``x', y'`` and ``x'', y''`` in closed form (the
spline by the chain rule through its arc-length parametrisation, never by finite differences),
vectorised over arrays of times.

Shapes, each in its own *shape frame*, as a function of the lap time ``tau``:

* :class:`Line`: ``p = start + speed tau (cos h, sin h)``, one lap is ``length / speed``.
* :class:`Circle`: ``p = c + R (cos phi, sin phi)``, ``phi = phi0 + d Omega tau`` with
  ``d = +1`` counter-clockwise, ``-1`` clockwise; ``v = R Omega``, ``omega = d Omega``.
* :class:`FigureEight`: the lemniscate of Gerono, ``x = a sin(w tau)``,
  ``y = a sin(w tau) cos(w tau)``, ``w = 2 pi / T``. It starts at the crossing point (the
  origin) heading 45 degrees, and its path speed ``a w sqrt(cos^2(w tau) + cos^2(2 w tau))``
  never vanishes (its minimum is ``a w sqrt(7) / 4``, where ``cos^2(w tau) = 3/8``).
* :class:`Sine`: ``x = u tau``, ``y = A sin(2 pi x / lambda)``; ``u`` is the forward (x) speed,
  one lap is one wavelength.
* :class:`Waypoints`: a natural cubic spline (C2, zero curvature at both ends) through the
  points, its knots placed at arc length, and the arc-length function ``s(q)`` of the spline
  parameter ``q`` integrated numerically (Gauss-Legendre) once at construction. It is driven by a
  time scaling ``s(t)``: speed rises as ``V (1 - cos(pi t / t_a)) / 2`` over the ramp time
  ``t_a``, cruises at ``V`` and falls symmetrically to rest at the end, so ``s, s', s''`` are
  continuous. ``q(s)`` is found by Newton's method on the exact arc-length integral, and
  ``p' = p_q q'``, ``p'' = p_qq q'^2 + p_q q''`` with ``q' = s' / |p_q|``,
  ``q'' = (s'' - q'^2 (p_q . p_qq) / |p_q|) / |p_q|``.

:class:`Trajectory` places a shape in the world: a rigid ``offset`` pose ``[x, y, yaw]`` (the
shape frame's pose in the output frame), a ``start_time``, ``loop`` and ``reverse``:

* before ``start_time`` the reference rests at its first point; run once (``loop=False``), it
  rests at its last point after one lap. At rest the derivatives are zero.
* ``loop=True``: circle and figure-eight repeat their closed lap, line and sine simply continue
  (their formula holds for any ``tau >= 0``), and waypoints start the lap again from the first
  point (a jump unless the path is closed, i.e. its last point is its first).
* ``reverse=True`` drives the same ``x(t), y(t)`` backwards: the body faces away from the
  direction of travel, so ``v < 0`` (the minus sign of eq. 1.12) and the heading is the
  tangent plus pi; ``omega`` (eq. 1.13) is unchanged.

The reference heading is ``atan2(y', x')`` (plus pi in reverse). Where the speed is zero (at
rest, or as the spline starts and stops) it is the direction of the shape's geometric tangent
at that point (``p_q`` for the spline, the lap-time derivative for the others), which is the
limit of ``atan2(y', x')`` and is never zero for these shapes.
"""

from dataclasses import dataclass
import math
from typing import Optional, Sequence, Tuple

import numpy as np
from numpy.typing import ArrayLike

_TWO_PI = 2.0 * math.pi

#: Gauss-Legendre nodes and weights on [0, 1], for arc-length integrals of the spline.
_GL_X, _GL_W = np.polynomial.legendre.leggauss(10)
_GL_X = (_GL_X + 1.0) / 2.0
_GL_W = _GL_W / 2.0
_GL4_X, _GL4_W = np.polynomial.legendre.leggauss(4)
_GL4_X = (_GL4_X + 1.0) / 2.0
_GL4_W = _GL4_W / 2.0
#: ``x_k^m`` (k: the nodes, then 1; m = 0..4), evaluates the quartic ``|p_q|^2`` at ``x_k u``.
_GL4_POWERS = np.append(_GL4_X, 1.0)[:, None] ** np.arange(5)

Arrays = Tuple[np.ndarray, ...]

#: Block size (samples) of :meth:`Trajectory.sample` on long arrays.
BLOCK = 16384


def _sincos(phi: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return ``sin(phi), cos(phi)`` from one tangent of the half angle.

    ``t = tan(phi / 2)``, ``sin = 2 t / (1 + t^2)``, ``cos = (1 - t^2) / (1 + t^2)``: numpy
    2 vectorises float64 ``tan`` (SIMD) but not ``sin``/``cos``, so on such a build this is about
    six times faster than ``np.sin`` plus ``np.cos`` (4.6 against 28 ns a sample here). The
    results are within 2.3e-16 (one unit in the last place of 1) of ``math.sin``/``math.cos``
    (checked for ``|phi|`` up to 1e100). ``t`` stays finite: ``phi / 2`` is never exactly an odd
    multiple of pi/2 in floating point.

    :param phi: angles (rad), an array.
    :returns: ``(sin(phi), cos(phi))``, new arrays.
    """
    t = np.multiply(phi, 0.5)
    np.tan(t, out=t)
    t2 = t * t
    d = t2 + 1.0
    np.subtract(1.0, t2, out=t2)
    t2 /= d
    t += t
    t /= d
    return t, t2


@dataclass(frozen=True)
class Sample:
    """
    A reference sampled at times ``t`` (every field has the shape of ``t``).

    :param t: the times (s).
    :param x: position x (m).
    :param y: position y (m).
    :param dx: x' (m/s).
    :param dy: y' (m/s).
    :param ddx: x'' (m/s^2).
    :param ddy: y'' (m/s^2).
    :param heading: the reference heading theta_r (rad, wrapped to (-pi, pi]): the tangent
        ``atan2(y', x')``, plus pi when reversing, defined also where the speed is zero.
    :param direction: +1 driving forwards, -1 in reverse (the sign of eq. 1.12).
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    dx: np.ndarray
    dy: np.ndarray
    ddx: np.ndarray
    ddy: np.ndarray
    heading: np.ndarray
    direction: float

    @property
    def pose(self) -> np.ndarray:
        """Return the reference poses ``[x, y, theta_r]``, shape ``t.shape + (3,)``."""
        return np.stack(np.broadcast_arrays(self.x, self.y, self.heading), axis=-1)

    @property
    def speed(self) -> np.ndarray:
        """Return the path speed ``sqrt(x'^2 + y'^2)`` (m/s), the magnitude in eq. 1.12."""
        return np.hypot(self.dx, self.dy)


class Shape:
    """
    A path in its own frame, as a function of lap time ``tau`` (s).

    Subclasses set :attr:`lap_time` (s), :attr:`closed` (the lap ends where it starts, with the
    same velocity) and :attr:`continues` (the formula holds for every ``tau >= 0``), and
    implement :meth:`evaluate`.
    """

    name = 'shape'
    #: samples per block on long arrays (:meth:`Trajectory.sample`, feedforward tables).
    block = BLOCK
    lap_time: float = math.inf
    closed = False
    continues = False

    def evaluate(self, tau: np.ndarray) -> Arrays:
        """
        Evaluate the shape.

        :param tau: lap times (s), an array.
        :returns: ``x, y, x', y', x'', y'', tx, ty`` where ``(tx, ty)`` is a nonzero tangent
            direction (used for the heading where the speed is zero): arrays, or two floats
            when it is the same everywhere.
        """
        raise NotImplementedError


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f'{name} = {value!r} is invalid: must be a finite number > 0')
    return value


def _finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f'{name} = {value!r} is invalid: must be a finite number')
    return value


def _point(name: str, value: Sequence[float]) -> Tuple[float, float]:
    if len(value) != 2:
        raise ValueError(f'{name} = {list(value)!r} is invalid: must be 2 numbers [x, y]')
    return _finite(name, value[0]), _finite(name, value[1])


class Line(Shape):
    """A straight line from ``start`` along ``heading`` at constant ``speed`` for ``length``."""

    name = 'line'
    continues = True

    def __init__(self, start: Sequence[float] = (0.0, 0.0), heading: float = 0.0,
                 speed: float = 0.2, length: float = 2.0) -> None:
        """
        Build the line.

        :param start: first point ``[x, y]`` (m).
        :param heading: direction of travel (rad).
        :param speed: path speed (m/s), > 0.
        :param length: length of one lap (m), > 0; with loop the line simply goes on.
        :raises ValueError: on a non-finite or out-of-range value.
        """
        self.start = _point('line.start', start)
        self.heading = _finite('line.heading', heading)
        self.speed = _positive('line.speed', speed)
        self.length = _positive('line.length', length)
        self.lap_time = self.length / self.speed

    def evaluate(self, tau: np.ndarray) -> Arrays:
        """Evaluate the line (see :meth:`Shape.evaluate`)."""
        c, s = math.cos(self.heading), math.sin(self.heading)
        d = self.speed * tau
        zero = np.zeros_like(tau)
        vx, vy = self.speed * c, self.speed * s
        return (self.start[0] + c * d, self.start[1] + s * d, np.full_like(tau, vx),
                np.full_like(tau, vy), zero, zero, vx, vy)


class Circle(Shape):
    """A circle about ``centre`` of ``radius``, at ``angular_rate``, ccw or cw."""

    name = 'circle'
    closed = True
    continues = True

    def __init__(self, centre: Sequence[float] = (0.0, 1.0), radius: float = 1.0,
                 angular_rate: float = 0.2, direction: str = 'ccw',
                 start_angle: float = -math.pi / 2.0) -> None:
        """
        Build the circle.

        :param centre: centre ``[x, y]`` (m).
        :param radius: R (m), > 0.
        :param angular_rate: Omega (rad/s), > 0; the robot's yaw rate is +-Omega.
        :param direction: ``'ccw'`` (omega = +Omega) or ``'cw'`` (omega = -Omega).
        :param start_angle: polar angle of the first point about the centre (rad); the
            default with centre ``[0, R]`` starts at the origin heading +x (ccw).
        :raises ValueError: on a non-finite or out-of-range value.
        """
        self.centre = _point('circle.centre', centre)
        self.radius = _positive('circle.radius', radius)
        self.angular_rate = _positive('circle.angular_rate', angular_rate)
        if direction not in ('ccw', 'cw'):
            raise ValueError(f'circle.direction = {direction!r} is invalid: must be ccw or cw')
        self.sign = 1.0 if direction == 'ccw' else -1.0
        self.start_angle = _finite('circle.start_angle', start_angle)
        self.lap_time = _TWO_PI / self.angular_rate

    def evaluate(self, tau: np.ndarray) -> Arrays:
        """Evaluate the circle (see :meth:`Shape.evaluate`)."""
        rate = self.sign * self.angular_rate
        s, c = _sincos(self.start_angle + rate * tau)
        r = self.radius
        dx, dy = -r * rate * s, r * rate * c
        w2 = self.angular_rate ** 2
        return (self.centre[0] + r * c, self.centre[1] + r * s, dx, dy,
                -r * w2 * c, -r * w2 * s, dx, dy)


class FigureEight(Shape):
    """The lemniscate of Gerono ``x = a sin(w t)``, ``y = a sin(w t) cos(w t)``."""

    name = 'figure_eight'
    closed = True
    continues = True

    def __init__(self, size: float = 1.0, period: float = 30.0) -> None:
        """
        Build the figure-eight.

        :param size: a (m), > 0: the lobes span ``x`` in ``[-a, a]``, ``y`` in ``[-a/2, a/2]``.
        :param period: T (s), > 0, one full eight.
        :raises ValueError: on a non-finite or out-of-range value.
        """
        self.size = _positive('figure_eight.size', size)
        self.period = _positive('figure_eight.period', period)
        self.lap_time = self.period

    def evaluate(self, tau: np.ndarray) -> Arrays:
        """Evaluate the figure-eight (see :meth:`Shape.evaluate`)."""
        a, w = self.size, _TWO_PI / self.period
        s1, c1 = _sincos(w * tau)
        s2, c2 = 2.0 * s1 * c1, c1 * c1 - s1 * s1
        dx, dy = a * w * c1, a * w * c2
        return (a * s1, 0.5 * a * s2, dx, dy,
                -a * w * w * s1, -2.0 * a * w * w * s2, dx, dy)


class Sine(Shape):
    """A sine wave ``y = A sin(2 pi x / lambda)`` travelled at forward speed ``u = x'``."""

    name = 'sine'
    continues = True

    def __init__(self, amplitude: float = 0.5, wavelength: float = 4.0,
                 speed: float = 0.2) -> None:
        """
        Build the sine.

        :param amplitude: A (m), >= 0.
        :param wavelength: lambda (m), > 0; one lap is one wavelength.
        :param speed: forward speed u = x' (m/s), > 0.
        :raises ValueError: on a non-finite or out-of-range value.
        """
        self.amplitude = _finite('sine.amplitude', amplitude)
        if self.amplitude < 0.0:
            raise ValueError(f'sine.amplitude = {amplitude!r} is invalid: must be >= 0')
        self.wavelength = _positive('sine.wavelength', wavelength)
        self.speed = _positive('sine.speed', speed)
        self.lap_time = self.wavelength / self.speed

    def evaluate(self, tau: np.ndarray) -> Arrays:
        """Evaluate the sine (see :meth:`Shape.evaluate`)."""
        k = _TWO_PI / self.wavelength
        u, amp = self.speed, self.amplitude
        s, c = _sincos(k * u * tau)
        dx = np.full_like(tau, u)
        dy = amp * k * u * c
        return (u * tau, amp * s, dx, dy, np.zeros_like(tau), -amp * k * k * u * u * s, dx, dy)


def _natural_spline(knots: np.ndarray, values: np.ndarray) -> np.ndarray:
    """
    Natural cubic spline coefficients, one row ``[a, b, c, d]`` per segment and column.

    On segment i, ``S(q) = a + b r + c r^2 + d r^3`` with ``r = q - knots[i]``; the second
    derivatives ``M`` solve the usual tridiagonal system with ``M_0 = M_n = 0``.

    :param knots: increasing knots, shape (n+1,).
    :param values: values at the knots, shape (n+1, k).
    :returns: coefficients, shape (n, 4, k).
    """
    h = np.diff(knots)
    n = len(h)
    m = np.zeros_like(values)
    if n >= 2:
        slopes = np.diff(values, axis=0) / h[:, None]
        rhs = 6.0 * (slopes[1:] - slopes[:-1])
        diag = 2.0 * (h[:-1] + h[1:])
        off = h[1:-1]
        # Thomas algorithm for the (n-1) x (n-1) symmetric tridiagonal system.
        cp = np.zeros(n - 1)
        dp = np.zeros_like(rhs)
        cp[0] = off[0] / diag[0] if n > 2 else 0.0
        dp[0] = rhs[0] / diag[0]
        for i in range(1, n - 1):
            denom = diag[i] - off[i - 1] * cp[i - 1]
            cp[i] = off[i] / denom if i < n - 2 else 0.0
            dp[i] = (rhs[i] - off[i - 1] * dp[i - 1]) / denom
        inner = np.zeros_like(rhs)
        inner[-1] = dp[-1]
        for i in range(n - 3, -1, -1):
            inner[i] = dp[i] - cp[i] * inner[i + 1]
        m[1:-1] = inner
    a = values[:-1]
    b = np.diff(values, axis=0) / h[:, None] - h[:, None] * (2.0 * m[:-1] + m[1:]) / 6.0
    c = m[:-1] / 2.0
    d = np.diff(m, axis=0) / (6.0 * h[:, None])
    return np.stack([a, b, c, d], axis=1)


class Waypoints(Shape):
    """A C2 natural cubic spline through points, at constant speed with smooth start and stop."""

    name = 'waypoints'

    def __init__(self, points: ArrayLike, speed: float = 0.2, ramp_time: float = 2.0) -> None:
        """
        Build the spline and its time scaling.

        Consecutive repeated points are dropped.

        :param points: the waypoints, shape (n, 2), n >= 2 distinct consecutive points (m).
        :param speed: cruise path speed V (m/s), > 0 (lowered if the path is too short to
            reach it within the two ramps).
        :param ramp_time: t_a (s), > 0: time from rest to cruise speed, and back.
        :raises ValueError: on fewer than 2 points, a wrong shape or non-finite values.
        """
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ValueError(f'waypoints.points has shape {pts.shape}: must be (n, 2)')
        if not np.all(np.isfinite(pts)):
            raise ValueError('waypoints.points contains non-finite numbers')
        keep = np.ones(len(pts), dtype=bool)
        keep[1:] = np.any(np.diff(pts, axis=0) != 0.0, axis=1)
        pts = pts[keep]
        if len(pts) < 2:
            raise ValueError(
                f'waypoints.points has {len(pts)} distinct point(s): at least 2 are needed')
        self.speed = _positive('waypoints.speed', speed)
        self.ramp_time = _positive('waypoints.ramp_time', ramp_time)
        self.points = pts
        self.closed = bool(np.all(pts[0] == pts[-1]))
        # Knots at chord length, then twice at the spline's own arc length, so |p_q| ~ 1.
        knots = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
        for _ in range(3):
            self._knots = knots
            self._coef = _natural_spline(knots, pts)
            seg = self._segment_lengths()
            knots = np.concatenate([[0.0], np.cumsum(seg)])
        self._cum = np.concatenate([[0.0], np.cumsum(seg)])
        self.length = float(self._cum[-1])
        # A table of arc length against q, 32 steps a segment: Newton's method starts at the
        # table point below s and integrates |p_q| from there with 4 Gauss-Legendre nodes.
        steps = np.linspace(0.0, 1.0, 33)[:-1]
        h = np.diff(self._knots)
        self._table_seg = np.append(np.repeat(np.arange(len(h)), len(steps)), len(h) - 1)
        self._table_r = np.append(np.tile(steps, len(h)) * h[self._table_seg[:-1]], h[-1])
        self._table_s = self._cum[self._table_seg] + self._partial_length(
            self._table_seg, self._table_r)
        self._table_s[-1] = self.length
        self._table_speed = self._speed(self._table_seg, self._table_r)
        # Per table interval j, the spline re-expanded about r_j in u = r - r_j (one row per
        # coefficient, all gathered by one fancy index): s_j, the bounds -r_j and h - r_j of u,
        # |p_q(r_j)|, the quartic |p_q|^2 = q0 + q1 u + ... + q4 u^4, then per coordinate
        # A, B, C, d with p = A + u (B + u (C + u d)) (so p_q = B + u (2C + 3 u d)).
        seg, r0 = self._table_seg[:-1], self._table_r[:-1]
        _, b, c, d = (self._coef[seg, i] for i in range(4))
        p0, pq0, pqq0 = self._poly(seg, r0)
        big_c, big_d = pqq0, 3.0 * d  # p_q(r_j + u) = pq0 + u (big_c + u big_d)
        quartic = [np.sum(pq0 * pq0, axis=1), 2.0 * np.sum(pq0 * big_c, axis=1),
                   np.sum(big_c * big_c, axis=1) + 2.0 * np.sum(pq0 * big_d, axis=1),
                   2.0 * np.sum(big_c * big_d, axis=1), np.sum(big_d * big_d, axis=1)]
        self._lut = np.ascontiguousarray(np.vstack([
            self._table_s[:-1], -r0, h[seg] - r0, self._table_speed[:-1], *quartic,
            p0.T, pq0.T, (0.5 * pqq0).T, d.T]))
        self.cruise_speed = min(self.speed, self.length / self.ramp_time)
        self.lap_time = self.length / self.cruise_speed + self.ramp_time

    # -- the spline in its parameter q ---------------------------------------------------------

    def _poly(self, seg: np.ndarray, r: np.ndarray) -> Arrays:
        """Return p, p_q, p_qq on segments ``seg`` at local parameter ``r`` (each (..., 2))."""
        a, b, c, d = (self._coef[seg, i] for i in range(4))
        r = r[..., None]
        p = a + r * (b + r * (c + r * d))
        dp = b + r * (2.0 * c + 3.0 * r * d)
        ddp = 2.0 * c + 6.0 * r * d
        return p, dp, ddp

    def _speed(self, seg: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Return ``|p_q|`` on segments ``seg`` at local parameter ``r``."""
        b, c, d = self._coef[seg, 1], self._coef[seg, 2], self._coef[seg, 3]
        r = r[..., None]
        dp = b + r * (2.0 * c + 3.0 * r * d)
        return np.hypot(dp[..., 0], dp[..., 1])

    def _partial_length(self, seg: np.ndarray, r: np.ndarray, start: ArrayLike = 0.0,
                        nodes: np.ndarray = _GL_X, weights: np.ndarray = _GL_W) -> np.ndarray:
        """Arc length on segment ``seg`` from local parameter ``start`` to ``r``."""
        span = r - start
        at = np.asarray(start)[..., None] + span[..., None] * nodes
        return span * np.sum(self._speed(seg[..., None], at) * weights, axis=-1)

    def _segment_lengths(self) -> np.ndarray:
        seg = np.arange(len(self._knots) - 1)
        return self._partial_length(seg, np.diff(self._knots))

    def locate(self, s: ArrayLike) -> Tuple[np.ndarray, np.ndarray]:
        """
        Invert the arc length: segment index and local parameter of arc length ``s``.

        Newton's method on ``s_j + integral_{r_j}^{r} |p_q| - s = 0`` from the table point
        ``(r_j, s_j)`` just below ``s`` (at most 1/32 of a segment away), the integral by
        4-point Gauss-Legendre; two iterations reach rounding level. It works in
        ``u = r - r_j`` with ``|p_q|^2`` expanded as a quartic in ``u`` per table interval.

        :param s: arc lengths in ``[0, length]`` (m).
        :returns: ``(segment, r)``.
        """
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        shape = s.shape
        j, u, _ = self._locate(s.ravel())
        return self._table_seg[j].reshape(shape), (self._table_r[j] + u).reshape(shape)

    def _locate(self, s: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Do :meth:`locate` on 1-D ``s`` already in range.

        :returns: the table index ``j``, ``u = r - r_j`` and the gathered table rows.
        """
        j = np.searchsorted(self._table_s, s, side='right')
        j -= 1
        np.clip(j, 0, self._lut.shape[1] - 1, out=j)
        rows = np.empty((len(self._lut), s.size))  # C order: each row contiguous
        np.take(self._lut, j, axis=1, out=rows, mode='clip')  # j is in range: no check
        s_j, lo, hi, speed0, q0, q1, q2, q3, q4 = rows[:9]
        rest = np.subtract(s, s_j)
        # |p_q|^2 at the four Gauss-Legendre nodes x_k u and at u itself, all at once: rows of
        # _GL4_POWERS @ (q_m u^m)_m, m = 0..4; then one square root of the (5, n) array.
        quartic = rows[4:9]
        powers = np.empty((5, s.size))
        powers[0] = 1.0
        terms = np.empty_like(powers)
        u = powers[1]  # u^1, updated in place
        np.divide(rest, speed0, u)
        np.minimum(u, hi, out=u)
        for _ in range(2):
            np.multiply(u, u, powers[2])
            np.multiply(powers[2], u, powers[3])
            np.multiply(powers[3], u, powers[4])
            np.multiply(quartic, powers, terms)
            speed = np.matmul(_GL4_POWERS, terms)
            np.sqrt(speed, speed)
            arc = np.matmul(_GL4_W, speed[:4])  # the integral from r_j to r_j + u, over u
            np.multiply(arc, u, arc)
            np.subtract(arc, rest, arc)
            np.divide(arc, speed[4], arc)
            np.subtract(u, arc, u)
            np.maximum(u, lo, out=u)
            np.minimum(u, hi, out=u)
        return j, u, rows

    # -- the time scaling s(t) -----------------------------------------------------------------

    def scaling(self, tau: ArrayLike) -> Arrays:
        """
        Return ``s, s', s''`` of the smooth start-cruise-stop time scaling at lap time ``tau``.

        The ramp formula is evaluated only where ``tau`` is in a ramp.

        :param tau: lap times in ``[0, lap_time]`` (s).
        """
        tau = np.clip(np.asarray(tau, dtype=float), 0.0, self.lap_time)
        shape = tau.shape
        tau = tau.ravel()
        v, ta, total = self.cruise_speed, self.ramp_time, self.lap_time
        s = np.subtract(tau, ta)
        s *= v
        s += v * ta / 2.0
        ds = np.full_like(tau, v)
        dds = np.zeros_like(tau)
        ramp = np.flatnonzero((tau < ta) | (tau > total - ta))
        if ramp.size:
            t = tau[ramp]
            up = t < ta
            t = np.where(up, t, total - t)  # the time from rest (up: since the start)
            sin, cos = _sincos(np.pi * t / ta)
            s_ramp = v * (t / 2.0 - ta * sin / _TWO_PI)
            s[ramp] = np.where(up, s_ramp, self.length - s_ramp)
            ds[ramp] = v * (1.0 - cos) / 2.0
            dds_ramp = v * np.pi * sin / (2.0 * ta)
            dds[ramp] = np.where(up, dds_ramp, -dds_ramp)
        return s.reshape(shape), ds.reshape(shape), dds.reshape(shape)

    def evaluate(self, tau: np.ndarray) -> Arrays:
        """Evaluate the spline along the time scaling (see :meth:`Shape.evaluate`)."""
        s, ds, dds = self.scaling(tau)
        shape = s.shape
        s = np.clip(s.ravel(), 0.0, self.length)
        _, u, rows = self._locate(s)
        big_a, big_b, big_c, d = rows[9:11], rows[11:13], rows[13:15], rows[15:17]
        # x and y together, rows of (2, n): p = A + u (B + u (C + u d)), p_q = B + u (2C + 3 u d),
        # p_qq = 2C + 6 u d.
        p = big_c + u * d
        p *= u
        p += big_b
        p *= u
        p += big_a
        c2 = big_c + big_c
        pq = (3.0 * u) * d
        pq += c2
        pq *= u
        pq += big_b
        pqq = (6.0 * u) * d
        pqq += c2
        qx, qy = pq
        norm = np.sqrt(qx * qx + qy * qy)
        dq = ds.ravel() / norm
        dq2 = dq * dq
        ddq = (dds.ravel() - dq2 * (qx * pqq[0] + qy * pqq[1]) / norm) / norm
        vel = pq * dq
        acc = pqq * dq2
        acc += pq * ddq
        out = (p[0], p[1], vel[0], vel[1], acc[0], acc[1], qx, qy)
        return tuple(o.reshape(shape) for o in out)

    def evaluate_q(self, q: ArrayLike) -> Arrays:
        """
        Evaluate the spline at its own parameter q (for tests: knots and continuity).

        :param q: spline parameters in ``[0, knots[-1]]``.
        :returns: ``p, p_q, p_qq``, each shape ``q.shape + (2,)``.
        """
        q = np.asarray(q, dtype=float)
        seg = np.clip(np.searchsorted(self._knots, q, side='right') - 1, 0,
                      len(self._knots) - 2)
        return self._poly(seg, q - self._knots[seg])

    @property
    def knots(self) -> np.ndarray:
        """Return the arc length of the spline at each waypoint (m)."""
        return self._knots.copy()


class Trajectory:
    """A shape placed in the output frame and in time: offset, start time, loop, reverse."""

    def __init__(self, shape: Shape, *, offset: Sequence[float] = (0.0, 0.0, 0.0),
                 start_time: float = 0.0, loop: bool = False, reverse: bool = False) -> None:
        """
        Place a shape.

        :param shape: the path in its own frame.
        :param offset: pose ``[x, y, yaw]`` of the shape frame in the output frame.
        :param start_time: when the lap begins (s, on the caller's clock).
        :param loop: repeat (or continue) instead of stopping after one lap.
        :param reverse: drive backwards along the same path (``v < 0``, heading + pi).
        :raises ValueError: on a non-finite offset or start time.
        """
        if len(offset) != 3:
            raise ValueError(f'offset = {list(offset)!r} is invalid: must be [x, y, yaw]')
        self.shape = shape
        self.offset = tuple(_finite('offset', o) for o in offset)
        self.start_time = _finite('start_time', start_time)
        self.loop = bool(loop)
        self.reverse = bool(reverse)

    @property
    def name(self) -> str:
        """Return the shape's name."""
        return self.shape.name

    @property
    def lap_time(self) -> float:
        """Return the duration of one lap (s)."""
        return self.shape.lap_time

    @property
    def end_time(self) -> float:
        """Return when the reference comes to rest (s); inf when looping."""
        return math.inf if self.loop else self.start_time + self.lap_time

    def restarted(self, start_time: float) -> 'Trajectory':
        """
        Return the same trajectory starting at another time.

        :param start_time: the new start (s).
        """
        return Trajectory(self.shape, offset=self.offset, start_time=start_time,
                          loop=self.loop, reverse=self.reverse)

    def lap_times(self, t: ArrayLike) -> Tuple[np.ndarray, np.ndarray]:
        """
        Map times to lap times.

        :param t: times (s).
        :returns: ``(tau, moving)``: the lap time to evaluate and whether the reference moves.
        """
        tau = np.subtract(np.asarray(t, dtype=float), self.start_time)
        lap = self.shape.lap_time
        moving = tau >= 0.0
        np.maximum(tau, 0.0, out=tau)
        if self.loop:
            if self.shape.closed or not self.shape.continues:
                # tau - lap floor(tau / lap), in [0, lap]: cheaper than remainder.
                laps = tau / lap
                np.floor(laps, out=laps)
                laps *= lap
                tau -= laps
        else:
            moving &= tau <= lap
            np.minimum(tau, lap, out=tau)
        return tau, moving

    def sample(self, t: ArrayLike) -> Sample:
        """
        Sample the reference.

        Long arrays are evaluated in blocks of ``shape.block`` samples, which keeps the
        temporaries in cache; the result is the same as one call.

        :param t: times (s), scalar or array.
        :returns: positions, velocities, accelerations and headings at ``t``.
        """
        t = np.asarray(t, dtype=float)
        flat = t.ravel()
        block = self.shape.block
        if flat.size <= block:
            fields = self._sample_flat(flat)
        else:
            fields = np.empty((7, flat.size))
            for i in range(0, flat.size, block):
                fields[:, i:i + block] = self._sample_flat(flat[i:i + block])
        x, y, dx, dy, ddx, ddy, heading = (f.reshape(t.shape) for f in fields)
        return Sample(t=t, x=x, y=y, dx=dx, dy=dy, ddx=ddx, ddy=ddy, heading=heading,
                      direction=-1.0 if self.reverse else 1.0)

    def _sample_flat(self, t: np.ndarray) -> Tuple[np.ndarray, ...]:
        """Evaluate one block of times (1-D): ``x, y, x', y', x'', y'', heading``."""
        x, y, dx, dy, ddx, ddy, heading = self.sample_shape_frame(t)
        yaw = self.offset[2]
        if yaw != 0.0:
            c, s = math.cos(yaw), math.sin(yaw)
            dx, dy = c * dx - s * dy, s * dx + c * dy
            ddx, ddy = c * ddx - s * ddy, s * ddx + c * ddy
        return x, y, dx, dy, ddx, ddy, heading

    def sample_shape_frame(self, t: np.ndarray,
                           out: Optional[np.ndarray] = None) -> Tuple[np.ndarray, ...]:
        """
        Evaluate 1-D times with the derivatives left in the shape frame.

        Positions and heading are in the output frame, ``x', y', x'', y''`` in the shape frame
        (turned by ``-yaw`` from :meth:`sample`'s). Speed and eq. 1.13 do not change under a
        rotation, so this is all :func:`.tracking.feedforward_table` needs.

        :param t: times (s), 1-D.
        :param out: optional array of shape ``(3, len(t))`` that receives ``x, y, heading``.
        :returns: ``x, y, x', y', x'', y'', heading`` (the first two and the last are the rows
            of ``out`` when it is given).
        """
        tau, moving = self.lap_times(t)
        x, y, dx, dy, ddx, ddy, tx, ty = self.shape.evaluate(tau)
        x0, y0, yaw = self.offset
        if out is None:
            out = np.empty((3, tau.size))
        px, py, heading = out
        if yaw != 0.0:
            c, s = math.cos(yaw), math.sin(yaw)
            # (x, y) and the tangent turned by yaw, with one scratch array.
            tmp = np.multiply(y, s)
            np.multiply(x, c, out=px)
            px -= tmp
            np.multiply(y, c, out=tmp)
            np.multiply(x, s, out=py)
            py += tmp
            px += x0
            py += y0
        else:
            np.add(x, x0, out=px)
            np.add(y, y0, out=py)
        if isinstance(tx, float):  # a constant tangent: one heading for all
            heading[...] = self._heading(np.array([tx]), np.array([ty]))[0]
        else:
            heading = self._heading(tx, ty, heading)
        if not moving.all():
            gate = moving.astype(float)
            dx, dy, ddx, ddy = dx * gate, dy * gate, ddx * gate, ddy * gate
        return px, py, dx, dy, ddx, ddy, heading

    def _heading(self, tx: np.ndarray, ty: np.ndarray,
                 out: Optional[np.ndarray] = None) -> np.ndarray:
        """Return the heading of shape-frame tangents (turned by yaw, plus pi in reverse)."""
        yaw = self.offset[2]
        if yaw != 0.0:
            c, s = math.cos(yaw), math.sin(yaw)
            rtx = np.multiply(tx, c)
            tmp = np.multiply(ty, s)
            rtx -= tmp
            rty = np.multiply(tx, s)
            np.multiply(ty, c, out=tmp)
            rty += tmp
        else:
            rtx, rty = tx, np.copy(ty)  # ty may be dy itself
        # atan2 of the tangent, turned by pi in reverse; "+ 0.0" turns -0.0 into +0.0 so the
        # result stays in (-pi, pi].
        if self.reverse:
            rty = np.negative(rty, out=rty)
            rtx = -rtx
        rty += 0.0
        return np.arctan2(rty, rtx, out=out)

    def path(self, count: int = 500) -> np.ndarray:
        """
        Return ``count`` poses evenly spaced in time over one lap (for a nav_msgs/Path).

        :param count: number of poses, >= 2.
        :returns: poses ``[x, y, theta_r]``, shape (count, 3).
        """
        count = max(int(count), 2)
        times = self.start_time + np.linspace(0.0, self.lap_time, count)
        plain = Trajectory(self.shape, offset=self.offset, start_time=self.start_time,
                           loop=False, reverse=self.reverse)
        return plain.sample(times).pose
