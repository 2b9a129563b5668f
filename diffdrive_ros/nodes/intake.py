"""
The one cmd_vel intake of ``base_node`` and ``fleet_node``: ``base_node`` is the case N = 1.

:class:`CommandIntake` owns, for one robot or N:

- the raw ``<robot>/cmd_vel`` subscriptions and following their type (``cmd_vel_type:
  auto`` looks at each robot's publishers about once a second, counted in ticks, and switches
  when only publishers of the other type remain; a fixed type says once, naming the robots,
  when a robot's cmd_vel has only publishers of another type, whose commands it never takes);
- looking at the same time at the publishers' QoS: one of the subscribed type that offers best
  effort is never received by the reliable subscription, and is named once (rclpy's QoS event
  handler said so for ``base_node``; the subscriptions have none, so nothing wakes the executor
  for it, and the fleet says it too);
- decoding, record by record, and the stamp policy
  (:func:`diffdrive_ros.messages.commands.decode_commands`, ROS-free): a bad record is refused
  for its own robot only, big- and little-endian CDR are both read, a stamp far from the node
  clock falls back to the receive time;
- the clock: the time since the last tick, and a backwards jump (a looped bag, a restarted
  simulator), which drops the step; a command received before the jump never drives again
  (the core's rule, :func:`diffdrive_ros.core.stamps.held_command_times`);
- the logging policy: the same words in both nodes, a report at most once per 5 s naming each
  robot concerned (:class:`diffdrive_ros.messages.commands.ProblemReport`).

The only difference is how messages are taken. ``base_node`` (``io=None``) subscribes on
itself and queues each record as it arrives, and at each tick first takes those still waiting
(one robot, one entity in the wait set).
``fleet_node`` subscribes on a hidden node that is never spun and drains every subscription
once per tick, so the executor is not woken per message, whatever N. Either way the records of
a tick are decoded together at the tick, and a command's receive time is the node clock when
it was taken: the middleware's receive time off sim time; under sim time the node clock at
arrival (``base_node``) or the tick's time (``fleet_node``, and ``base_node``'s records still
waiting at the tick), or at the first tick after a backwards jump the tick before it.
"""

import time
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple, Union

from diffdrive_ros.bag import cdr
from diffdrive_ros.core.text import peer_text
from diffdrive_ros.core.units import NS_PER_S
from diffdrive_ros.messages.commands import (
    command_refusal, decode_commands, ProblemReport, record_problem, stamp_problem)
from diffdrive_ros.messages.frames import robot_name
from diffdrive_ros.nodes.common import RELIABLE_10
from diffdrive_ros.nodes.entities import create_subscriptions
from geometry_msgs.msg import Twist, TwistStamped
import numpy as np
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import ReliabilityPolicy

TWIST_TYPE = 'geometry_msgs/msg/Twist'
TWIST_STAMPED_TYPE = 'geometry_msgs/msg/TwistStamped'
#: cmd_vel_type -> (message class, type name).
CMD_VEL_TYPES = {'twist': (Twist, TWIST_TYPE), 'twist_stamped': (TwistStamped, TWIST_STAMPED_TYPE)}
_THROTTLE_S = 5.0

#: ``apply(robots, v, omega, times_s) -> accepted``: hand commands, in order, to the core.
Apply = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]


class CommandIntake:
    """
    Take, decode, time and hand over the cmd_vel commands of ``robots``; report problems.

    :param node: the node whose clock and logger are used (and, with ``io=None``, which holds
        the subscriptions).
    :param robots: each robot's name relative to the node's namespace; ``['']`` for
        ``base_node`` (its topics are then ``cmd_vel``..., and it is not named in reports).
    :param cmd_vel_type: the parameter: ``auto``, ``twist`` or ``twist_stamped``.
    :param rate: the tick rate, Hz (auto polls each robot's publishers once per ``rate``
        ticks).
    :param apply: gives accepted commands to the simulator, returns which it took.
    :param io: a node that is never spun to hold the subscriptions, drained at each tick, or
        one such node per robot; None: subscribe on ``node`` and queue each record on arrival.
    """

    def __init__(self, node: Node, robots: Sequence[str], cmd_vel_type: str, rate: float,
                 apply: Apply, io: Union[None, Node, Sequence[Node]] = None) -> None:
        """Subscribe every robot's cmd_vel (Twist first when auto)."""
        self._node = node
        self._io = io
        self._owners: List[Node] = [node] * len(robots) if io is None \
            else [io] * len(robots) if isinstance(io, Node) else list(io)
        self._clock = node.get_clock()
        self._logger = node.get_logger()
        self.robots = list(robots)
        self._apply = apply
        n = len(self.robots)
        self.kinds = ['twist' if cmd_vel_type == 'auto' else cmd_vel_type] * n
        self.commands_handled = 0
        self._queued: Dict[str, Tuple[List[bytes], List[int], List[int]]] = {
            'twist': ([], [], []), 'twist_stamped': ([], [], [])}
        self._subs: List[Any] = [None] * n
        self._takes: List[Any] = [None] * n
        for i in range(n):
            self._subscribe(i, self.kinds[i])
        self._dropped = ProblemReport('cmd_vel dropped: ', '; keeping the last good command')
        self._stamps = ProblemReport('cmd_vel stamp not believed: ', '; using the receive time')
        # A fixed type: each robot's publishers are looked at until one of that type is seen,
        # or only others are (then it is said once): commands of another type are never taken.
        self._auto = cmd_vel_type == 'auto'
        self._unmatched = [not self._auto] * n
        self._types = ProblemReport(f'cmd_vel_type {cmd_vel_type}: ',
                                    '; no command of theirs is taken (cmd_vel_type auto follows '
                                    'the publishers)')
        self._qos = ProblemReport('cmd_vel QoS: ', '; none of their commands is received '
                                  '(publish cmd_vel reliable)')
        self._best_effort: List[frozenset] = [frozenset()] * n  # each robot's, seen last
        self._last_tick_ns: Optional[int] = None
        self._ticks = 0
        # auto: each robot's publishers are looked at once per second of ticks, the robots
        # spread over the ticks of that second (for N = 1: once a second).
        per_second = max(1, int(round(rate)))
        slots = np.arange(n) * per_second // max(n, 1)
        self._poll_slots = [np.flatnonzero(slots == s).tolist() for s in range(per_second)]
        for i in range(n if self._auto else 0):
            self._follow_type(i)

    # -- subscriptions -------------------------------------------------------------------------

    def _subscribe(self, i: int, kind: str) -> None:
        """(Re)subscribe robot i's cmd_vel, raw, as message type ``kind``."""
        owner = self._owners[i]
        if self._subs[i] is not None:
            owner.destroy_subscription(self._subs[i])
        msg_type = CMD_VEL_TYPES[kind][0]
        topic = robot_name(self.robots[i], 'cmd_vel')
        if self._io is None:
            def queue(data: bytes, info: Any, i: int = i, kind: str = kind) -> None:
                self._queue(kind, i, data, info.get('received_timestamp', 0)
                            if not self._clock.ros_time_is_active
                            else self._clock.now().nanoseconds)
            self._subs[i] = owner.create_subscription(
                msg_type, topic, queue, RELIABLE_10, raw=True,
                event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))
            self._takes[i] = (self._subs[i].handle.take_message, msg_type)
        else:
            self._subs[i] = create_subscriptions(owner, msg_type, [topic], RELIABLE_10)[0]
            self._takes[i] = (self._subs[i].handle.take_message, self._subs[i].msg_type)
        self.kinds[i] = kind

    def _follow_type(self, i: int) -> None:
        """Switch robot i's subscription when only publishers of the other type remain."""
        topic = self._subs[i].topic_name
        infos = self._owners[i].get_publishers_info_by_topic(topic)
        found = {info.topic_type for info in infos}
        current = CMD_VEL_TYPES[self.kinds[i]][1]
        other = 'twist_stamped' if self.kinds[i] == 'twist' else 'twist'
        if current not in found and CMD_VEL_TYPES[other][1] in found:
            self._logger.info(f'cmd_vel_type auto: publishers on {topic} are '
                              f'{CMD_VEL_TYPES[other][1]}; switching from {current}')
            self._subscribe(i, other)
        self._check_qos(i, infos)

    def _check_type(self, i: int) -> None:
        """Note robot i once (fixed type) if its cmd_vel has only publishers of other types."""
        infos = self._owners[i].get_publishers_info_by_topic(self._subs[i].topic_name)
        found = {info.topic_type for info in infos}
        if not found:
            return
        self._check_qos(i, infos)
        self._unmatched[i] = False
        if CMD_VEL_TYPES[self.kinds[i]][1] not in found:
            types = ', '.join(peer_text(t) for t in sorted(found))
            self._types.add(types, f'only publishers of {types} on cmd_vel', self.robots[i])

    def _check_qos(self, i: int, infos: Sequence[Any]) -> None:
        """Note, once each, robot i's publishers of its type that offer best effort."""
        kind = CMD_VEL_TYPES[self.kinds[i]][1]
        offering = {tuple(info.endpoint_gid): info for info in infos
                    if info.topic_type == kind
                    and info.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT}
        seen, self._best_effort[i] = self._best_effort[i], frozenset(offering)
        for gid in offering.keys() - seen:
            info = offering[gid]
            who = peer_text(info.node_namespace.rstrip('/') + '/' + info.node_name)
            self._qos.add(who, f'{who} publishes best effort, and cmd_vel is subscribed '
                          'reliable', self.robots[i])

    # -- taking --------------------------------------------------------------------------------

    def _queue(self, kind: str, i: int, data: bytes, received_ns: int) -> None:
        data_list, robots, received = self._queued[kind]
        data_list.append(data)
        robots.append(i)
        received.append(received_ns)
        self.commands_handled += 1

    def _drain(self, now_ns: int) -> None:
        """
        Take every record still waiting for every robot, at the tick.

        The fleet's hidden node's subscriptions hold all its records. ``base_node`` queues its
        records on arrival, but under ``use_sim_time`` the clock moves outside the executor
        (:class:`~diffdrive_ros.nodes.clock.ClockFollower`), and the executor runs a due timer
        before the subscriptions that were ready with it: the records still waiting are taken
        here, as the fleet's are (the same receipt, the same rule at a backwards jump).

        :param now_ns: the receipt of a record whose arrival is not known (under sim time,
            where records wait for the tick): the tick's time, or, at the first tick after a
            backwards jump, the tick before it (they may have arrived before the jump).
        """
        queued = self._queued
        sim_time = None  # asked once, when a record waits (a lock and a C call)
        for i, (take, msg_type) in enumerate(self._takes):
            got = take(msg_type, True)
            if got is None:
                continue
            if sim_time is None:
                sim_time = self._clock.ros_time_is_active
            data, robots, received = queued[self.kinds[i]]
            while got is not None:
                data.append(got[0])
                robots.append(i)
                received.append(now_ns if sim_time
                                else got[1].get('received_timestamp', 0) or now_ns)
                self.commands_handled += 1
                got = take(msg_type, True)

    # -- the tick ------------------------------------------------------------------------------

    def tick(self, now_ns: int) -> float:
        """
        Take this tick's commands and hand them over; return the time to step, s.

        Follows the cmd_vel types (auto), takes and decodes every waiting record, gives the
        usable commands to ``apply`` and reports what was refused. The time to step is the
        time since the previous tick: 0 on the first tick, and 0 with a warning when the clock
        went backwards (the node then re-anchors on the new time).

        :param now_ns: the tick's time on the node clock, ns.
        """
        self._ticks += 1
        slot = self._poll_slots[self._ticks % len(self._poll_slots)]
        if self._auto:  # (all were looked at on construction, slot 0 comes a second on)
            for i in slot:
                self._follow_type(i)
        elif any(self._unmatched):
            for i in slot:
                if self._unmatched[i]:
                    self._check_type(i)
        last = self._last_tick_ns
        jumped = last is not None and now_ns < last
        self._drain(last if jumped else now_ns)  # base_node: those still waiting
        for kind, (data, robots, received) in self._queued.items():
            if data and jumped:
                # received before the backwards jump: never drives (the core's rule,
                # stamps.held_command_times, which sees only their times, not their receipt)
                keep = [k for k, r in enumerate(received) if r <= now_ns]
                data[:] = [data[k] for k in keep]
                robots[:] = [robots[k] for k in keep]
                received[:] = [received[k] for k in keep]
            if data:
                self._take(kind == 'twist_stamped', data, robots, received, now_ns)
                data.clear()
                robots.clear()
                received.clear()
        self._report()
        self._last_tick_ns = now_ns
        if last is None or now_ns >= last:
            return 0.0 if last is None else (now_ns - last) / NS_PER_S
        self._logger.warning(
            f'clock jumped backwards by {(last - now_ns) / NS_PER_S:.3f} s; step dropped, '
            're-anchored on the new time', throttle_duration_sec=_THROTTLE_S)
        return 0.0

    def _take(self, stamped: bool, data: List[bytes], robots: List[int], received: List[int],
              now_ns: int) -> None:
        """Decode one batch and hand the usable commands over; note what was refused."""
        received_ns = np.array(received, dtype=np.int64)
        received_ns[received_ns <= 0] = now_ns
        cmds = decode_commands(data, robots, received_ns, stamped)
        usable = cmds.usable
        accepted = usable.copy()
        if usable.any():
            accepted[usable] = self._apply(cmds.robots[usable], cmds.v[usable],
                                           cmds.omega[usable], cmds.times_ns[usable] * 1e-9)
        if not accepted.all():
            for k in np.flatnonzero(~accepted).tolist():
                name = self.robots[int(cmds.robots[k])]
                if cmds.status[k] != cdr.DECODED:
                    words = record_problem(int(cmds.status[k]), int(cmds.kinds[k]),
                                           int(cmds.sizes[k]), stamped)
                    key = words if cmds.status[k] == cdr.ENCAPSULATION else str(cmds.status[k])
                else:
                    key = words = command_refusal(cmds.linear[k], cmds.angular[k])
                self._dropped.add(key, words, name)
        if cmds.replaced.any():
            for k in np.flatnonzero(cmds.replaced & accepted).tolist():
                key, words = stamp_problem(int(cmds.stamp_ns[k]), int(cmds.received_ns[k]))
                self._stamps.add(key, words, self.robots[int(cmds.robots[k])])

    def _report(self, flush: bool = False) -> None:
        """Log the reports that are due (at most one of each kind per 5 s; all if ``flush``)."""
        now = time.monotonic()
        for report in (self._dropped, self._stamps, self._types, self._qos):
            line = report.line(now, flush)
            if line is not None:
                self._logger.warning(line)

    def finish(self) -> None:
        """Log every problem noted since the last report (the node stops), throttled or not."""
        self._report(flush=True)
