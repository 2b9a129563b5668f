"""
What ``policy_node`` does between its topics and the policy, ROS-free: :class:`PolicyDriver`.

The node takes each robot's scans, odometry, goals and map -> odom transforms off its topics and
hands them here; :meth:`PolicyDriver.commands` says which robots have a new observation and gives
all of their commands from **one** policy call. So a test drives the node's whole logic with
arrays, and the node holds no computation.

The rules:

- **Which observation.** A robot acts once per scan. A scan is used with the odometry of the
  same stamp (``fleet_node`` and ``base_node`` publish both at the tick, from one step), so a
  scan waits until an odometry message at least as new has come; then the one of its stamp is
  used, or the newest before it (a base whose odometry and scans are not on one tick). This is
  the environments' step: the observation of tick k, the command taken at tick k + 1.
- **The goal.** A ``geometry_msgs/PoseStamped`` in the robot's odometry frame (the odometry's
  ``header.frame_id``, e.g. ``robot1/odom``) or in ``map``. A ``map`` goal needs the robot's
  ``map -> odom`` (``/tf``; the identity is not assumed): until one is known the robot waits.
  Any other frame is refused with one line (the node has no tf tree to look it up in); only the
  position is used. The observation holds the goal in the robot's frame,
  :func:`.observation.goal_in_frame` of the odometry pose and the goal in the odometry frame.
- **Waiting**: a robot with a goal whose scans go unused for want of odometry, or of
  ``map -> odom`` for a goal in ``map``, is named by :meth:`PolicyDriver.waiting` (the node
  logs it, throttled) after :data:`WAITING_SCANS` scans.
- **No goal**: the robot gets no command (its base stops by its own ``cmd_vel_timeout``).
  **A goal reached** (nearer than ``goal_tolerance``): one zero command, then none until a new
  goal, as the environments end an episode there.
- **A backwards clock jump** (``use_sim_time``: a looped bag, a restarted simulator): an
  odometry message older than the newest drops the odometry and the waiting scan from before
  it; the scans after it are used on the new time (a scan older than the last one used is
  dropped until then).
- **Bad input** (a scan of no beams, non-finite poses or goals) is refused by the caller with
  one line; a policy that raises or returns a bad shape is a :class:`.policy.PolicyError`, and
  every robot of that call gets a zero command instead. A robot whose observation is not
  finite (a finite goal or pose past float32's range) gets a zero command and is not passed
  to the policy, so one robot's input never stops the others.
"""

from collections import deque
import math
from typing import Deque, List, NamedTuple, Optional, Tuple

from diffdrive_ros.core.world import compose, invert
from diffdrive_ros.learn.observation import goal_in_frame, ObservationConfig, observe
from diffdrive_ros.learn.policy import act, Policy, PolicyError
import numpy as np

#: The frame of a goal given in the map.
MAP_FRAME = 'map'
#: Odometry messages kept per robot to pair with a scan of the same stamp.
ODOM_HISTORY = 16
#: Scans a robot with a goal leaves unused before :meth:`PolicyDriver.waiting` names it.
WAITING_SCANS = 10


class Commands(NamedTuple):
    """
    One call's commands.

    :param robots: ``(M,)`` indices of the robots to command.
    :param v: ``(M,)`` linear velocities, m/s.
    :param omega: ``(M,)`` angular velocities, rad/s.
    :param stamps_ns: ``(M,)`` the observations' stamps, ns (a TwistStamped's stamp).
    :param reached: ``(M,)`` True where the goal was reached (the command is zero).
    :param error: a policy's failure, or observations that are not finite, one line, or None.
    :param failed: ``(M,)`` True where ``error`` applies (the command is zero).
    """

    robots: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    stamps_ns: np.ndarray
    reached: np.ndarray
    error: Optional[str]
    failed: np.ndarray


class _Robot:
    """One robot's latest inputs."""

    def __init__(self) -> None:
        self.odom: Deque[Tuple[int, np.ndarray, np.ndarray]] = deque(maxlen=ODOM_HISTORY)
        self.odom_frame: Optional[str] = None
        self.scan: Optional[Tuple[int, np.ndarray]] = None  # waiting to be used
        self.acted_ns = -1  # the stamp of the last scan used
        self.goal: Optional[Tuple[str, np.ndarray]] = None
        self.map_to_odom: Optional[np.ndarray] = None
        self.last_action = np.zeros(2)
        self.unused = 0  # scans replaced before they were used, since the last one used


class PolicyDriver:
    """
    Pair scans with odometry, put goals in the robot's frame, call the policy for all robots.

    :param count: the number of robots.
    :param policy: the batched policy, ``(M, D)`` -> ``(M, 2)``.
    :param observation: the observation the policy takes.
    :param goal_tolerance: a goal nearer than this is reached, m.
    """

    def __init__(self, count: int, policy: Policy, observation: ObservationConfig,
                 goal_tolerance: float) -> None:
        """Start with no inputs."""
        self.policy = policy
        self.observation = observation
        self.goal_tolerance = float(goal_tolerance)
        self._robots = [_Robot() for _ in range(int(count))]

    # -- inputs --------------------------------------------------------------------------------

    def take_odometry(self, i: int, stamp_ns: int, frame: str, pose: np.ndarray,
                      twist: np.ndarray) -> None:
        """
        Note robot i's odometry.

        :param i: the robot.
        :param stamp_ns: its stamp.
        :param frame: its ``header.frame_id``: the odometry frame goals may be given in.
        :param pose: ``[x, y, yaw]`` in that frame.
        :param twist: measured ``[v, omega]``.
        """
        robot = self._robots[i]
        if robot.odom and stamp_ns < robot.odom[-1][0]:
            # the clock went back: nothing from before the jump is paired or waited for
            robot.odom.clear()
            robot.acted_ns = -1
            robot.scan = None
        robot.odom.append((int(stamp_ns), np.asarray(pose, dtype=float),
                           np.asarray(twist, dtype=float)))
        robot.odom_frame = frame

    def take_scan(self, i: int, stamp_ns: int, ranges: np.ndarray) -> None:
        """
        Note robot i's scan; it is used once, with the odometry of its stamp.

        :param i: the robot.
        :param stamp_ns: its stamp.
        :param ranges: ``(B,)`` ranges, m (B >= 1).
        """
        robot = self._robots[i]
        if stamp_ns > robot.acted_ns:
            if robot.scan is not None and robot.goal is not None:
                robot.unused += 1
            robot.scan = (int(stamp_ns), np.asarray(ranges, dtype=float))

    def goal_problem(self, i: int, frame: str) -> Optional[str]:
        """
        Say why a goal in ``frame`` cannot be used for robot i, or None if it can.

        :param i: the robot.
        :param frame: the goal's ``header.frame_id``.
        """
        robot = self._robots[i]
        if frame == MAP_FRAME or (robot.odom_frame is not None and frame == robot.odom_frame):
            return None
        if robot.odom_frame is None:
            return (f"frame '{frame}' is not '{MAP_FRAME}', and no odometry came yet to tell "
                    'the odometry frame')
        return f"frame '{frame}' is neither '{MAP_FRAME}' nor '{robot.odom_frame}'"

    def set_goal(self, i: int, frame: str, xy: np.ndarray) -> None:
        """
        Give robot i a goal (the caller checked it with :meth:`goal_problem`).

        :param i: the robot.
        :param frame: ``map`` or the robot's odometry frame.
        :param xy: the goal's position in that frame.
        """
        self._robots[i].goal = (frame, np.asarray(xy, dtype=float)[:2].copy())

    def set_map_to_odom(self, i: int, transform: np.ndarray) -> None:
        """
        Note robot i's ``map -> odom`` ``[x, y, yaw]`` (for goals in ``map``).

        :param i: the robot.
        :param transform: the transform.
        """
        self._robots[i].map_to_odom = np.asarray(transform, dtype=float)

    def odom_frame(self, i: int) -> Optional[str]:
        """Return robot i's odometry frame (its odometry's ``header.frame_id``), once known."""
        return self._robots[i].odom_frame

    def has_goal(self, i: int) -> bool:
        """Return True if robot i has a goal not yet reached."""
        return self._robots[i].goal is not None

    def waiting(self) -> List[Tuple[int, str]]:
        """
        Return ``(robot, why)`` of each robot kept from its goal by a missing input.

        A robot with a goal that left :data:`WAITING_SCANS` scans unused for want of its
        odometry or, for a goal in ``map``, of its ``map -> odom`` (a wrong topic, a base that
        publishes no tf): what would otherwise be silence.
        """
        out = []
        for i, robot in enumerate(self._robots):
            if robot.goal is None or robot.unused < WAITING_SCANS:
                continue
            if not robot.odom:
                out.append((i, 'no odometry came'))
            elif robot.goal[0] == MAP_FRAME != robot.odom_frame and robot.map_to_odom is None:
                out.append((i, f"no {MAP_FRAME} -> '{robot.odom_frame}' came"))
        return out

    # -- the call ------------------------------------------------------------------------------

    def _ready(self, robot: _Robot) -> Optional[Tuple[int, np.ndarray, np.ndarray, np.ndarray,
                                                      np.ndarray]]:
        """Return (stamp, ranges, pose, twist, goal in odom) if the robot can act now."""
        if robot.scan is None or robot.goal is None or not robot.odom:
            return None
        stamp, ranges = robot.scan
        if robot.odom[-1][0] < stamp:
            return None  # the odometry of this tick is still to come
        before = [o for o in robot.odom if o[0] <= stamp]
        if not before:
            return None
        same = [o for o in before if o[0] == stamp]
        _, pose, twist = same[-1] if same else before[-1]
        frame, goal = robot.goal
        if frame == MAP_FRAME and frame != robot.odom_frame:
            if robot.map_to_odom is None:
                return None
            goal = compose(invert(robot.map_to_odom), np.append(goal, 0.0))[:2]
        return stamp, ranges, pose, twist, goal

    def commands(self) -> Commands:
        """
        Return the commands of every robot with a new observation, from one policy call.

        Each scan is used once: a robot is commanded again when its next scan (and odometry)
        come.
        """
        rows = []
        for i, robot in enumerate(self._robots):
            got = self._ready(robot)
            if got is not None:
                rows.append((i,) + got)
                robot.acted_ns = got[0]
                robot.scan = None
                robot.unused = 0
        empty = np.zeros(0)
        if not rows:
            return Commands(np.zeros(0, dtype=np.int64), empty, empty,
                            np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool), None,
                            np.zeros(0, dtype=bool))
        robots = np.array([r[0] for r in rows], dtype=np.int64)
        stamps = np.array([r[1] for r in rows], dtype=np.int64)
        poses = np.array([r[3] for r in rows])
        twists = np.array([r[4] for r in rows])
        goals = np.array([r[5] for r in rows])
        goal_rel = goal_in_frame(poses, goals)
        reached = np.hypot(goal_rel[:, 0], goal_rel[:, 1]) < self.goal_tolerance
        action = np.zeros((len(rows), 2))
        error = None
        failed = np.zeros(len(rows), dtype=bool)
        acting = np.flatnonzero(~reached)
        if acting.size:
            last = np.array([self._robots[i].last_action for i in robots[acting]])
            with np.errstate(over='ignore', invalid='ignore'):  # found just below, one line
                obs = self._observe([rows[k][2] for k in acting.tolist()], goal_rel[acting],
                                    twists[acting], last)
            finite = np.isfinite(obs).all(axis=1)  # a goal or pose past float32's range
            if not finite.all():
                failed[acting[~finite]] = True
                error = 'an observation is not finite (a goal or pose too far away)'
                acting, obs = acting[finite], obs[finite]
        if acting.size:
            try:
                action[acting] = act(self.policy, obs)
            except PolicyError as err:
                error = str(err)
                failed[acting] = True
        for k, i in enumerate(robots.tolist()):
            self._robots[i].last_action = action[k].copy()
            if reached[k]:
                self._robots[i].goal = None
        return Commands(robots, action[:, 0].copy(), action[:, 1].copy(), stamps, reached, error,
                        failed)

    def _observe(self, scans: List[np.ndarray], goal_rel: np.ndarray, twists: np.ndarray,
                 last: np.ndarray) -> np.ndarray:
        """Build the observations, one :func:`observe` call per scan width (one for a fleet)."""
        widths = np.array([s.size for s in scans])
        obs = None
        for width in np.unique(widths).tolist():
            sel = np.flatnonzero(widths == width)
            part = observe(self.observation, np.stack([scans[k] for k in sel.tolist()]),
                           goal_rel[sel], twists[sel], last[sel])
            if obs is None:
                obs = np.empty((len(scans), part.shape[1]), dtype=part.dtype)
            obs[sel] = part
        return obs


def finite_goal(xy: Tuple[float, float]) -> bool:
    """Return True if a goal's position is finite."""
    return all(math.isfinite(v) for v in xy)
