"""
Tracking metrics from arrays: how far an odometry path is from a reference path.

Numpy only, no ROS. ``plot`` and ``demo`` decode a bag into arrays and hand them here.

Conventions:

- a path is an ``(M, 2)`` array of vertices joined by straight segments (a polyline, as a
  ``nav_msgs/Path`` gives it), optionally with the reference heading at each vertex;
- poses are ``(N, 3)`` arrays ``[x, y, yaw]`` (yaw in rad), as in :mod:`.integrators`;
- the cross-track error is the **signed** distance from a pose to its nearest point on the path,
  positive when the pose lies to the left of the path's direction of travel;
- the heading error is ``wrap(yaw - reference heading at that nearest point)``, the reference
  heading being the path's own heading there (interpolated vertex yaws when given, otherwise
  the segment's direction). With vertex yaws a path driven in reverse (eq. 1.12 with the minus
  sign) is judged against the heading the base should have, not its direction of travel.

A path that crosses itself (a figure-eight) has two branches near the crossing, and the nearest
point can jump to the other branch. When the poses' headings are known, :func:`project` keeps
to the branch whose heading agrees: among the local minima of the distance along the path it
picks the one minimising ``distance + heading_weight * |heading difference|``. Away from
crossings there is a single local minimum and the result is the plain nearest point.
"""

from dataclasses import dataclass
import math
from typing import Optional, Tuple

import numpy as np

from .geometry import pose_error, wrap_angle

#: Metres of distance one radian of heading mismatch is worth when choosing between branches.
DEFAULT_HEADING_WEIGHT = 0.25

# Largest (points x segments) block evaluated at once, to bound memory on long bags.
_BLOCK = 2_000_000


@dataclass
class Projection:
    """
    Where each pose meets the reference path.

    :param cross_track: signed distance to the path, m (positive: left of the path).
    :param heading_error: ``wrap(yaw - reference heading)``, rad; NaN where no yaw was given.
    :param point: the nearest point on the path, ``(N, 2)``.
    :param heading: the reference heading at that point, rad.
    :param segment: index of the segment the point lies on (into the de-duplicated path).
    :param arc_length: distance along the path from its first vertex to the point, m.
    """

    cross_track: np.ndarray
    heading_error: np.ndarray
    point: np.ndarray
    heading: np.ndarray
    segment: np.ndarray
    arc_length: np.ndarray


def _clean_path(path: np.ndarray, path_yaw: Optional[np.ndarray]
                ) -> Tuple[np.ndarray, Optional[np.ndarray]]:
    xy = np.asarray(path, dtype=float)
    if xy.ndim != 2 or xy.shape[1] < 2:
        raise ValueError(f'path must be an (M, 2) array of points, got shape {xy.shape}')
    xy = xy[:, :2]
    yaw = None if path_yaw is None else np.asarray(path_yaw, dtype=float).reshape(-1)
    if yaw is not None and yaw.shape[0] != xy.shape[0]:
        raise ValueError(f'path_yaw has {yaw.shape[0]} values for {xy.shape[0]} path points')
    finite = np.all(np.isfinite(xy), axis=1)
    if yaw is not None:
        finite &= np.isfinite(yaw)
    xy = xy[finite]
    yaw = None if yaw is None else yaw[finite]
    if xy.shape[0] > 1:  # drop repeated vertices: zero-length segments have no direction
        keep = np.concatenate(([True], np.any(np.diff(xy, axis=0) != 0.0, axis=1)))
        xy = xy[keep]
        yaw = None if yaw is None else yaw[keep]
    if xy.shape[0] < 2:
        raise ValueError('path needs at least 2 distinct finite points to define a segment')
    return xy, yaw


def project(poses: np.ndarray, path: np.ndarray, path_yaw: Optional[np.ndarray] = None, *,
            heading_weight: float = DEFAULT_HEADING_WEIGHT) -> Projection:
    """
    Project poses onto a reference polyline: nearest point, cross-track and heading error.

    :param poses: ``(N, 3)`` poses ``[x, y, yaw]``, or ``(N, 2)`` positions (then the heading
        error is NaN and branches are chosen by distance alone).
    :param path: ``(M, 2)`` reference vertices, M >= 2 distinct points.
    :param path_yaw: optional ``(M,)`` reference headings at the vertices; interpolated along
        each segment by the shorter way round. Default: each segment's direction.
    :param heading_weight: metres per radian of heading mismatch when choosing between local
        minima of the distance (branches of a self-crossing path); 0 gives the plain nearest
        point.
    :returns: a :class:`Projection` with one entry per pose.
    :raises ValueError: on a path with fewer than 2 distinct points or badly shaped input.
    """
    xy, yaw = _clean_path(path, path_yaw)
    p = np.asarray(poses, dtype=float)
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise ValueError(f'poses must be an (N, 3) or (N, 2) array, got shape {p.shape}')
    has_yaw = p.shape[1] == 3
    a = xy[:-1]                      # segment starts (S, 2)
    d = xy[1:] - a                   # segment vectors (S, 2)
    length2 = np.sum(d * d, axis=1)  # > 0 after de-duplication
    length = np.sqrt(length2)
    seg_dir = np.arctan2(d[:, 1], d[:, 0])
    if yaw is None:
        yaw0, dyaw = seg_dir, np.zeros_like(seg_dir)
    else:
        yaw0, dyaw = yaw[:-1], wrap_angle(yaw[1:] - yaw[:-1])
    cum = np.concatenate(([0.0], np.cumsum(length)))
    n = p.shape[0]
    segs = a.shape[0]
    best_seg = np.zeros(n, dtype=int)
    best_t = np.zeros(n)
    block = max(1, _BLOCK // segs)
    for start in range(0, n, block):
        q = p[start:start + block]
        rel = q[:, None, :2] - a[None, :, :]                     # (B, S, 2)
        t = np.clip(np.einsum('bsk,sk->bs', rel, d) / length2, 0.0, 1.0)
        foot = a[None] + t[..., None] * d[None]
        dist = np.hypot(q[:, None, 0] - foot[..., 0], q[:, None, 1] - foot[..., 1])
        if has_yaw and heading_weight > 0.0:
            # Local minima of the distance along the path: one per nearby branch.
            prev = np.concatenate((np.full((dist.shape[0], 1), np.inf), dist[:, :-1]), axis=1)
            nxt = np.concatenate((dist[:, 1:], np.full((dist.shape[0], 1), np.inf)), axis=1)
            local = (dist <= prev) & (dist <= nxt)
            ref = yaw0[None] + t * dyaw[None]
            mismatch = np.abs(wrap_angle(q[:, None, 2] - ref))
            score = np.where(local, dist + heading_weight * mismatch, np.inf)
            idx = np.argmin(score, axis=1)
        else:
            idx = np.argmin(dist, axis=1)
        rows = np.arange(q.shape[0])
        best_seg[start:start + q.shape[0]] = idx
        best_t[start:start + q.shape[0]] = t[rows, idx]
    point = a[best_seg] + best_t[:, None] * d[best_seg]
    rel = p[:, :2] - a[best_seg]
    cross = d[best_seg, 0] * rel[:, 1] - d[best_seg, 1] * rel[:, 0]
    dist = np.hypot(p[:, 0] - point[:, 0], p[:, 1] - point[:, 1])
    signed = np.where(cross < 0.0, -dist, dist)
    heading = wrap_angle(yaw0[best_seg] + best_t * dyaw[best_seg])
    herr = wrap_angle(p[:, 2] - heading) if has_yaw else np.full(n, np.nan)
    arc = cum[best_seg] + best_t * length[best_seg]
    return Projection(signed, herr, point, heading, best_seg, arc)


def cross_track_error(poses: np.ndarray, path: np.ndarray,
                      path_yaw: Optional[np.ndarray] = None) -> np.ndarray:
    """
    Signed distance from each pose to the reference polyline (positive: left of it).

    :param poses: ``(N, 3)`` poses or ``(N, 2)`` positions.
    :param path: ``(M, 2)`` reference vertices.
    :param path_yaw: optional reference headings at the vertices.
    :returns: ``(N,)`` cross-track errors, m.
    """
    return project(poses, path, path_yaw).cross_track


def heading_error(poses: np.ndarray, path: np.ndarray,
                  path_yaw: Optional[np.ndarray] = None) -> np.ndarray:
    """
    Heading error of each pose against the reference heading at its nearest path point.

    :param poses: ``(N, 3)`` poses.
    :param path: ``(M, 2)`` reference vertices.
    :param path_yaw: optional reference headings at the vertices.
    :returns: ``(N,)`` errors ``wrap(yaw - reference heading)``, rad.
    """
    return project(poses, path, path_yaw).heading_error


def rms(values: np.ndarray) -> float:
    """
    Root mean square of the finite values (NaN when there are none).

    :param values: any array.
    """
    v = np.asarray(values, dtype=float).reshape(-1)
    v = v[np.isfinite(v)]
    return float(np.sqrt(np.mean(v * v))) if v.size else math.nan


def max_abs(values: np.ndarray) -> float:
    """
    Largest absolute finite value (NaN when there are none).

    :param values: any array.
    """
    v = np.asarray(values, dtype=float).reshape(-1)
    v = v[np.isfinite(v)]
    return float(np.max(np.abs(v))) if v.size else math.nan


def interpolate_poses(t: np.ndarray, t_ref: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """
    Interpolate reference poses at times ``t`` linearly (yaw the shorter way round).

    Times outside ``[t_ref[0], t_ref[-1]]`` take the end values.

    :param t: query times, ``(N,)``.
    :param t_ref: increasing reference times, ``(K,)``, K >= 1.
    :param reference: ``(K, 3)`` poses at ``t_ref``.
    :returns: ``(N, 3)`` poses.
    :raises ValueError: if there are no reference poses.
    """
    tr = np.asarray(t_ref, dtype=float)
    ref = np.asarray(reference, dtype=float).reshape(-1, 3)
    if tr.size == 0 or ref.shape[0] != tr.size:
        raise ValueError('interpolate_poses needs as many reference times as poses (>= 1)')
    tq = np.asarray(t, dtype=float)
    yaw = np.unwrap(ref[:, 2])
    out = np.stack([np.interp(tq, tr, ref[:, 0]), np.interp(tq, tr, ref[:, 1]),
                    wrap_angle(np.interp(tq, tr, yaw))], axis=-1)
    return out


def hold(t: np.ndarray, t_src: np.ndarray, values: np.ndarray,
         initial: float = math.nan) -> np.ndarray:
    """
    Zero-order hold: at each time in ``t``, the latest source value at or before it.

    Commands act until the next one arrives, so this is how commanded and achieved values are
    put on one time base.

    :param t: query times, ``(N,)``.
    :param t_src: non-decreasing source times, ``(K,)``.
    :param values: ``(K, ...)`` source values.
    :param initial: the value before the first source time.
    :returns: ``(N, ...)`` held values.
    """
    ts = np.asarray(t_src, dtype=float)
    vals = np.asarray(values, dtype=float)
    tq = np.asarray(t, dtype=float)
    out = np.full(tq.shape + vals.shape[1:], float(initial))
    if ts.size:
        idx = np.searchsorted(ts, tq, side='right') - 1
        ok = idx >= 0
        out[ok] = vals[idx[ok]]
    return out


@dataclass
class TrackingMetrics:
    """
    Summary of how well an odometry path followed its reference.

    :param duration: time covered by the odometry, s.
    :param samples: number of odometry poses.
    :param rms_cross_track: RMS of the cross-track error, m.
    :param max_cross_track: largest absolute cross-track error, m.
    :param rms_heading: RMS heading error, rad.
    :param max_heading: largest absolute heading error, rad.
    :param final_position_error: distance of the last pose from the final reference, m.
    :param final_heading_error: heading error of the last pose against the final reference, rad.
    :param final_reference: what the final error is measured against: ``'reference_pose'``
        (the time-matched reference pose) or ``'path'`` (the nearest path point).
    """

    duration: float
    samples: int
    rms_cross_track: float
    max_cross_track: float
    rms_heading: float
    max_heading: float
    final_position_error: float
    final_heading_error: float
    final_reference: str


def tracking_metrics(t: np.ndarray, poses: np.ndarray, path: np.ndarray,
                     path_yaw: Optional[np.ndarray] = None, *,
                     final_reference: Optional[np.ndarray] = None,
                     heading_weight: float = DEFAULT_HEADING_WEIGHT) -> TrackingMetrics:
    """
    Cross-track, heading and final pose errors of an odometry path against a reference.

    :param t: ``(N,)`` odometry times, s.
    :param poses: ``(N, 3)`` odometry poses.
    :param path: ``(M, 2)`` reference polyline.
    :param path_yaw: optional ``(M,)`` reference headings at the vertices.
    :param final_reference: the reference pose ``[x, y, yaw]`` at the last odometry time, when
        known (e.g. from ``reference_pose``); otherwise the final error is against the nearest
        point of the path.
    :param heading_weight: see :func:`project`.
    :returns: the metrics.
    :raises ValueError: on empty poses or a degenerate path.
    """
    p = np.asarray(poses, dtype=float)
    tt = np.asarray(t, dtype=float)
    if p.ndim != 2 or p.shape[0] == 0 or p.shape[1] != 3:
        raise ValueError(f'poses must be a non-empty (N, 3) array, got shape {p.shape}')
    proj = project(p, path, path_yaw, heading_weight=heading_weight)
    if final_reference is not None:
        along, cross, head = pose_error(p[-1], np.asarray(final_reference, dtype=float))
        final_pos, final_head = float(np.hypot(along, cross)), float(head)
        source = 'reference_pose'
    else:
        final_pos = float(abs(proj.cross_track[-1]))
        final_head = float(proj.heading_error[-1])
        source = 'path'
    return TrackingMetrics(
        duration=float(tt[-1] - tt[0]) if tt.size else 0.0,
        samples=int(p.shape[0]),
        rms_cross_track=rms(proj.cross_track),
        max_cross_track=max_abs(proj.cross_track),
        rms_heading=rms(proj.heading_error),
        max_heading=max_abs(proj.heading_error),
        final_position_error=final_pos,
        final_heading_error=final_head,
        final_reference=source,
    )
