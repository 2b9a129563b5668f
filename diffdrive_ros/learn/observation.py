"""
The learning environments' observation: one function shared by the environments and policy_node.

Numpy only (no gymnasium, no ROS), so a node can build the very observation a policy was trained
on. Each row of :func:`observe` is, in this order (``D = observation_size(cfg)``):

=================  ======  =================================================================
part               width   what
=================  ======  =================================================================
scan               K       the scan down-sampled to ``beams`` = K: the minimum over each of K
                           equal sectors of the beams, clipped to ``range_max`` and divided by
                           it, so in ``[0, 1]`` (no return, ``+inf`` or NaN, reads 1.0; REP
                           117's ``-inf``, closer than ``range_min``, reads 0.0)
goal               3       ``[d / goal_scale, cos(bearing), sin(bearing)]`` of the goal in the
                           robot's frame (:func:`goal_in_frame`), ``d`` its distance; at
                           ``d = 0`` the bearing reads 0
twist              2       the measured ``[v, omega]`` (m/s, rad/s), as odometry reports them
last action        2       the previous command ``[v, omega]``, if ``last_action``
=================  ======  =================================================================

The interface is the one issue 29 agreed on, with one choice made here: the goal is encoded as
distance and bearing (3 numbers, not the raw 2) so that a policy sees the direction bounded
whatever the distance. :func:`observation_bounds` gives the box for a ``gymnasium.spaces.Box``.
"""

from dataclasses import dataclass
import math
from typing import Optional, Tuple

from diffdrive_ros.core.geometry import pose_error
import numpy as np
from numpy.typing import ArrayLike

GOAL_WIDTH = 3
TWIST_WIDTH = 2


@dataclass(frozen=True)
class ObservationConfig:
    """
    What the observation holds (see the module for the layout).

    :param beams: K, the number of sectors the scan is down-sampled to, >= 1.
    :param range_max: ranges are clipped to it and divided by it (m), > 0 and finite.
    :param goal_scale: the goal distance is divided by it (m), > 0 and finite.
    :param last_action: append the previous command ``[v, omega]``.
    :raises ValueError: naming the field that is out of range.
    """

    beams: int = 64
    range_max: float = 12.0
    goal_scale: float = 10.0
    last_action: bool = False

    def __post_init__(self) -> None:
        """Check the fields."""
        if isinstance(self.beams, bool) or int(self.beams) != self.beams or self.beams < 1:
            raise ValueError(f'beams = {self.beams!r} is invalid: must be an integer >= 1')
        for name in ('range_max', 'goal_scale'):
            value = getattr(self, name)
            if not (0.0 < value < math.inf):
                raise ValueError(f'{name} = {value!r} is invalid: must be finite and > 0')


def observation_size(cfg: ObservationConfig) -> int:
    """
    Return D, the width of an observation row.

    :param cfg: the observation's configuration.
    """
    return int(cfg.beams) + GOAL_WIDTH + TWIST_WIDTH + (2 if cfg.last_action else 0)


def observation_bounds(cfg: ObservationConfig) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return ``(low, high)``, each ``(D,)`` float32: what every row of :func:`observe` lies in.

    The scan is in ``[0, 1]``, the goal distance in ``[0, inf)``, the bearing's cosine and sine
    in ``[-1, 1]``, the twist and the last action unbounded (their limits are the base's).

    :param cfg: the observation's configuration.
    """
    k = int(cfg.beams)
    low = np.full(observation_size(cfg), -np.inf, dtype=np.float32)
    high = np.full(observation_size(cfg), np.inf, dtype=np.float32)
    low[:k], high[:k] = 0.0, 1.0
    low[k] = 0.0
    low[k + 1:k + 3], high[k + 1:k + 3] = -1.0, 1.0
    return low, high


def goal_in_frame(poses: ArrayLike, goals: ArrayLike) -> np.ndarray:
    """
    Return each goal seen from its robot: ``[ahead, left]`` in the robot's frame.

    This is the inverse of the rotation of the external kinematics (lecture note eqs. 1.8-1.9,
    Phayuth, *My Lecture Note: Mobile Robot*, 2023): ``R(theta)^T (g - p)``, computed by
    :func:`.core.geometry.pose_error`.

    :param poses: ``(N, 3)`` poses ``[x, y, theta]``.
    :param goals: ``(N, 2)`` goals ``[x, y]`` in the same frame.
    :returns: ``(N, 2)`` float64.
    """
    p = np.atleast_2d(np.asarray(poses, dtype=float))
    g = np.atleast_2d(np.asarray(goals, dtype=float))
    goal_poses = np.concatenate([g, np.zeros(g.shape[:-1] + (1,))], axis=-1)
    return pose_error(goal_poses, p)[..., :2]


def downsample(ranges: ArrayLike, beams: int, range_max: float) -> np.ndarray:
    """
    Return the scan as ``beams`` sectors in ``[0, 1]``: the nearest return of each, scaled.

    Sector j holds beams ``[floor(j B / K), floor((j + 1) B / K))`` (with fewer beams than
    sectors, a beam is repeated). NaN and ``+inf`` (no return) read ``range_max``, ``-inf``
    reads 0.

    :param ranges: ``(N, B)`` ranges (m).
    :param beams: K.
    :param range_max: the clip and the scale (m).
    :returns: ``(N, K)`` float64.
    """
    r = np.atleast_2d(np.asarray(ranges, dtype=float))
    r = np.fmax(np.fmin(r, range_max), 0.0)  # fmin takes range_max for NaN; -inf goes to 0
    b = r.shape[1]
    if b == 0:
        return np.ones((r.shape[0], beams))
    starts = (np.arange(beams) * b) // beams
    if b == beams:
        sectors = r
    else:
        sectors = np.minimum.reduceat(r, np.minimum(starts, b - 1), axis=1)
    return sectors / range_max


def observe(cfg: ObservationConfig, ranges: ArrayLike, goal_rel: ArrayLike, twist: ArrayLike,
            last_action: Optional[ArrayLike] = None) -> np.ndarray:
    """
    Return the observations of N robots, ``(N, D)`` float32 (the layout in the module).

    :param cfg: the observation's configuration.
    :param ranges: ``(N, B)`` scans (m); ``inf`` or NaN for no return.
    :param goal_rel: ``(N, 2)`` goals in each robot's frame (:func:`goal_in_frame`).
    :param twist: ``(N, 2)`` measured ``[v, omega]``.
    :param last_action: ``(N, 2)`` previous commands; zeros if ``None`` and ``cfg`` asks for it
        (ignored otherwise).
    :raises ValueError: if the row counts differ.
    """
    g = np.atleast_2d(np.asarray(goal_rel, dtype=float))
    tw = np.atleast_2d(np.asarray(twist, dtype=float))
    n = g.shape[0]
    k = int(cfg.beams)
    out = np.empty((n, observation_size(cfg)), dtype=np.float32)
    scan = downsample(ranges, k, cfg.range_max)
    if scan.shape[0] != n or tw.shape[0] != n:
        raise ValueError(f'observe: {scan.shape[0]} scans, {n} goals and {tw.shape[0]} twists '
                         'must be as many')
    out[:, :k] = scan
    d = np.hypot(g[:, 0], g[:, 1])
    safe = np.where(d > 0.0, d, 1.0)
    out[:, k] = d / cfg.goal_scale
    out[:, k + 1] = np.where(d > 0.0, g[:, 0] / safe, 1.0)
    out[:, k + 2] = np.where(d > 0.0, g[:, 1] / safe, 0.0)
    out[:, k + 3:k + 5] = tw[:, :2]
    if cfg.last_action:
        out[:, k + 5:k + 7] = 0.0 if last_action is None else np.atleast_2d(
            np.asarray(last_action, dtype=float))[:, :2]
    return out
