"""
Benchmark: feedforward of every shape, vectorised against a per-sample Python loop (not a test).

For each shape, :func:`tracking.feedforward_table` (the reference pose plus eqs. 1.12-1.13, in
cache-sized blocks) evaluates ``--samples`` times (default 1,000,000) in one call. The same
formulas, written with ``math`` on Python floats (the spline: bisection in the arc-length
table, Newton's method on the Gauss-Legendre arc length with the table's quartic ``|p_q|^2``, as
the core does), then run one sample
at a time for ``--loop`` samples (default 10,000). Both give the reference pose, the heading and
``(v, omega)``; the loop's results are checked against the vectorised ones. Each side is timed
``--repeat`` times (default 3) and the best kept, the machine being shared. Printed: time per
sample of each and their ratio; the target is a ratio >= 50.

Run: ``.venv/bin/python bench/feedforward.py [--samples 1000000] [--loop 10000]``.
"""

import argparse
import bisect
import math
import time
from typing import Callable, List, Tuple

from diffdrive_ros.core import trajectories as tr
from diffdrive_ros.core.tracking import feedforward_table, OMEGA_LIMIT, SPEED_EPS
import docs_tables  # bench/ is on the path when a bench script runs
import numpy as np

Row = Tuple[float, ...]


def _line(shape: tr.Line) -> Callable[[float], Row]:
    c, s, v = math.cos(shape.heading), math.sin(shape.heading), shape.speed

    def f(tau: float) -> Row:
        d = v * tau
        return (shape.start[0] + c * d, shape.start[1] + s * d, v * c, v * s, 0.0, 0.0,
                v * c, v * s)
    return f


def _circle(shape: tr.Circle) -> Callable[[float], Row]:
    rate, r, w2 = shape.sign * shape.angular_rate, shape.radius, shape.angular_rate ** 2

    def f(tau: float) -> Row:
        phi = shape.start_angle + rate * tau
        c, s = math.cos(phi), math.sin(phi)
        dx, dy = -r * rate * s, r * rate * c
        return (shape.centre[0] + r * c, shape.centre[1] + r * s, dx, dy, -r * w2 * c,
                -r * w2 * s, dx, dy)
    return f


def _eight(shape: tr.FigureEight) -> Callable[[float], Row]:
    a, w = shape.size, 2.0 * math.pi / shape.period

    def f(tau: float) -> Row:
        phi = w * tau
        s1, c1, s2, c2 = math.sin(phi), math.cos(phi), math.sin(2 * phi), math.cos(2 * phi)
        dx, dy = a * w * c1, a * w * c2
        return a * s1, 0.5 * a * s2, dx, dy, -a * w * w * s1, -2 * a * w * w * s2, dx, dy
    return f


def _sine(shape: tr.Sine) -> Callable[[float], Row]:
    k, u, amp = 2.0 * math.pi / shape.wavelength, shape.speed, shape.amplitude

    def f(tau: float) -> Row:
        ph = k * u * tau
        s, c = math.sin(ph), math.cos(ph)
        dy = amp * k * u * c
        return u * tau, amp * s, u, dy, 0.0, -amp * k * k * u * u * s, u, dy
    return f


def _spline(shape: tr.Waypoints) -> Callable[[float], Row]:
    table_s = shape._table_s.tolist()
    lut = shape._lut.T.tolist()  # per table interval: s_j, -r_j, h - r_j, |p_q|, quartic, p
    gl4 = list(zip(tr._GL4_X.tolist(), tr._GL4_W.tolist()))
    v, ta, total, length = shape.cruise_speed, shape.ramp_time, shape.lap_time, shape.length
    last = len(table_s) - 2

    def ramp(t: float) -> Row:
        x = math.pi * t / ta
        return (v * (t / 2 - ta * math.sin(x) / (2 * math.pi)), v * (1 - math.cos(x)) / 2,
                v * math.pi * math.sin(x) / (2 * ta))

    def f(tau: float) -> Row:
        tau = min(max(tau, 0.0), total)
        if tau < ta:
            s, ds, dds = ramp(tau)
        elif tau > total - ta:
            s, ds, dds = ramp(total - tau)
            s, dds = length - s, -dds
        else:
            s, ds, dds = v * ta / 2 + v * (tau - ta), v, 0.0
        s = min(max(s, 0.0), length)
        j = min(max(bisect.bisect_right(table_s, s) - 1, 0), last)
        s_j, lo, hi, speed0, q0, q1, q2, q3, q4, ax, ay, bx, by, cx, cy, dx, dy = lut[j]
        rest = s - s_j

        def speed(u: float) -> float:
            return math.sqrt(q0 + u * (q1 + u * (q2 + u * (q3 + u * q4))))

        u = min(rest / speed0, hi)
        for _ in range(2):
            arc = sum(w * speed(u * x) for x, w in gl4) * u
            u = min(max(u - (arc - rest) / speed(u), lo), hi)
        x, y = ax + u * (bx + u * (cx + u * dx)), ay + u * (by + u * (cy + u * dy))
        px, py = bx + u * (2 * cx + 3 * u * dx), by + u * (2 * cy + 3 * u * dy)
        pxx, pyy = 2 * cx + 6 * u * dx, 2 * cy + 6 * u * dy
        norm = math.sqrt(px * px + py * py)
        dq = ds / norm
        ddq = (dds - dq * dq * (px * pxx + py * pyy) / norm) / norm
        return (x, y, px * dq, py * dq, pxx * dq * dq + px * ddq, pyy * dq * dq + py * ddq,
                px, py)
    return f


def scalar_sampler(traj: tr.Trajectory) -> Callable[[float], Row]:
    """
    Build the per-sample version of ``traj.sample`` + ``feedforward`` with ``math`` only.

    :param traj: the trajectory (offset and loop handled here as in the core).
    :returns: ``f(t) -> (x, y, heading, v, omega)``.
    """
    shape = traj.shape
    local = {tr.Line: _line, tr.Circle: _circle, tr.FigureEight: _eight, tr.Sine: _sine,
             tr.Waypoints: _spline}[type(shape)](shape)
    x0, y0, yaw = traj.offset
    c, s = math.cos(yaw), math.sin(yaw)
    lap, eps2 = shape.lap_time, SPEED_EPS * SPEED_EPS
    wrap = shape.closed or not shape.continues

    def f(t: float) -> Row:
        tau = t - traj.start_time
        moving = tau >= 0.0
        tau = max(tau, 0.0)
        if traj.loop:
            if wrap:
                tau = tau % lap
        else:
            moving = moving and tau <= lap
            tau = min(tau, lap)
        x, y, dx, dy, ddx, ddy, tx, ty = local(tau)
        heading = math.atan2(s * tx + c * ty, c * tx - s * ty)
        if not moving:
            dx = dy = ddx = ddy = 0.0
        vx, vy = c * dx - s * dy, s * dx + c * dy
        ax, ay = c * ddx - s * ddy, s * ddx + c * ddy
        speed2 = vx * vx + vy * vy
        v = math.sqrt(speed2) * (-1.0 if traj.reverse else 1.0)
        omega = (vx * ay - vy * ax) / max(speed2, eps2)
        omega = min(max(omega, -OMEGA_LIMIT), OMEGA_LIMIT)
        if traj.reverse:
            heading += math.pi
        return x0 + c * x - s * y, y0 + s * x + c * y, heading, v, omega
    return f


def main(argv: List[str] = None) -> int:
    """Run the benchmark and print one line per shape."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--samples', type=int, default=1_000_000)
    parser.add_argument('--loop', type=int, default=10_000)
    parser.add_argument('--repeat', type=int, default=3)
    docs_tables.add_option(parser)
    args = parser.parse_args(argv)
    run = docs_tables.start('feedforward', argv)
    cases = [
        tr.Trajectory(tr.Line(), loop=True, offset=(0.1, 0.2, 0.3)),
        tr.Trajectory(tr.Circle(), loop=True, offset=(0.1, 0.2, 0.3)),
        tr.Trajectory(tr.FigureEight(), loop=True, offset=(0.1, 0.2, 0.3)),
        tr.Trajectory(tr.Sine(), loop=True, offset=(0.1, 0.2, 0.3)),
        tr.Trajectory(tr.Waypoints([[0, 0], [1, 0], [2, 1], [3, 1], [3, 3], [0, 2]]),
                      loop=True, offset=(0.1, 0.2, 0.3)),
    ]
    print(f'{"shape":<14}{"vectorised":>14}{"python loop":>14}{"ratio":>9}   max |diff|')
    lines = ['| shape | vectorised ns/sample | Python loop ns/sample | ratio | max abs diff |',
             '| --- | --- | --- | --- | --- |']
    worst = math.inf
    for traj in cases:
        t = np.linspace(-1.0, 3.0 * traj.lap_time, args.samples)
        f = scalar_sampler(traj)
        idx = np.linspace(0, args.samples - 1, args.loop).astype(int)
        times = t[idx].tolist()
        vec = loop = math.inf
        buffer = np.empty((5, t.size))  # the result buffer, reused: first-touch is not the work
        for _ in range(args.repeat):  # best of --repeat: the machine is shared
            start = time.perf_counter()
            rows = feedforward_table(traj, t, out=buffer)
            vec = min(vec, (time.perf_counter() - start) / args.samples)
            start = time.perf_counter()
            out = [f(ti) for ti in times]
            loop = min(loop, (time.perf_counter() - start) / args.loop)
        diff = np.array(out) - rows[idx]
        diff[:, 2] = np.abs(np.remainder(diff[:, 2] + math.pi, 2 * math.pi) - math.pi)
        ratio = loop / vec
        worst = min(worst, ratio)
        print(f'{traj.name:<14}{vec * 1e9:>11.1f} ns{loop * 1e9:>11.1f} ns{ratio:>8.1f}x'
              f'   {np.abs(diff).max():.1e}')
        lines.append(f'| {traj.name} | {vec * 1e9:.1f} | {loop * 1e9:.1f} | {ratio:.1f}x | '
                     f'{np.abs(diff).max():.1e} |')
    print(f'smallest ratio {worst:.1f}x (target >= 50x)')
    lines += ['', f'{args.samples:,} samples vectorised, {args.loop:,} through the loop, best '
              f'of {args.repeat}; smallest ratio {worst:.1f}x (target >= 50x).']
    if args.markdown:
        run.write(args.markdown, '\n'.join(lines))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
