"""
``publish_clock``: the node owns ``/clock`` and runs on it at ``speed_factor`` x wall time.

The clock of ``nav2_loopback_sim``, for ``base_node`` and ``fleet_node`` alike (one
:class:`SimClock` each): a steady (wall) timer advances the simulated time by ``speed_factor``
times the wall time elapsed since its previous call, and publishes it on ``/clock``
(rosgraph_msgs/Clock, reliable, keep-last 10, which rclpy's best-effort ``/clock`` subscription
matches too). It does so every :data:`RESOLUTION_S` of simulated time, or every tick if the
node's ticks are shorter, and at most once per :data:`MIN_WALL_PERIOD_S` of wall time (beyond
that speed a tick spans several periods, and the simulator steps over the measured time, as it
always does). Simulated time starts at 0. Other nodes started with ``use_sim_time: true``
follow it as they follow any ``/clock``.

The node does not follow its own ``/clock`` through the middleware: it drives its own clock
directly, through an rclpy ``TimeSource`` that has no node (so it subscribes to nothing),
attached to the node's clock and fed the very message published. The node's timers, its
stamps and the intake's receive times are then on the simulated time exactly as under
``use_sim_time``, with no round trip and no waiting on itself. ``use_sim_time: true`` with
``publish_clock: true`` would make two clocks drive one: it is refused at start (one line,
exit 2, :func:`check_clock` in the node's cross checks) and at run time (the set is refused
with the same words). ``speed_factor`` may change at run time; the time already elapsed keeps
the old factor.

``use_sim_time: true``: the node follows ``/clock`` through :class:`ClockFollower`
(:func:`follow_clock`), not through rclpy's ``TimeSource`` subscription. rclpy subscribes
``/clock`` on the node itself, so every message woke the executor, which rebuilt its whole wait
set for it (twice a message, about 0.9 ms a wake here): 26 % of a core for a 50 Hz node
following a 500 Hz clock. The follower's subscription is not one of the node's entities, so the
executor never sees it: a thread of its own waits on it in a wait set of its own (rclpy's
``WaitSet.wait`` releases the GIL), takes each message raw, reads the ``builtin_interfaces/Time``
from the CDR and sets it as the node's ``TimeSource`` does for its subscription
(``clock_callback``: the time kept for a clock attached later, and the ROS time override of
every clock attached; :meth:`ClockFollower._apply`, which reads the source's private
``_last_time_set`` and ``_associated_clocks``, Jazzy's rclpy/time_source.py), and not again
for a time equal to the one set last (a jump of 0 wakes nothing). rcl then wakes the executor for
the node's timer only when it is due (the timer's time jump callback), about once per tick.
When the executor wakes for anything else it applies the waiting messages itself first
(:class:`_CatchUp`, which adds nothing to the wait set), so the node clock is never later than
it was when ``/clock`` was one of the executor's subscriptions.
Everything else is as before: the same QoS (best effort, keep-last 1), every message applied in
order (so a jump backwards is seen), a standing clock standing the timers, ``use_sim_time``
switched on and off at run time (the thread and its subscription come and go with it).
"""

import struct
import threading
import time
from typing import Any, List, Mapping, Optional, Tuple

from diffdrive_ros.bag.cdr import ENCAPSULATION_NAMES
from diffdrive_ros.core.units import NS_PER_S, STAMP_MAX_NS
from diffdrive_ros.nodes.common import RELIABLE_10
from diffdrive_ros.params.spec import ParameterError
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from rclpy.time_source import CLOCK_TOPIC, TimeSource, USE_SIM_TIME_NAME
from rclpy.waitable import NumberOfEntities, Waitable
from rosgraph_msgs.msg import Clock as ClockMessage

#: Simulated seconds per ``/clock`` message (``nav2_loopback_sim``'s resolution).
RESOLUTION_S = 0.01
#: The shortest wall period between two ``/clock`` messages (1 kHz at most).
MIN_WALL_PERIOD_S = 0.001
_CONFLICT = ('cannot be combined with use_sim_time: true (this node owns /clock; start the '
             'other nodes with use_sim_time: true to follow it)')


def check_clock(node: Node, values: Mapping[str, Any]) -> None:
    """
    Refuse ``publish_clock`` together with ``use_sim_time`` (a node's cross check).

    :param node: the node (its ``use_sim_time`` is read).
    :param values: its typed parameter values (``publish_clock``).
    :raises ParameterError: naming ``publish_clock`` and why.
    """
    if values['publish_clock'] and node.get_parameter('use_sim_time').value is True:
        raise ParameterError('publish_clock', True, _CONFLICT)


class SimClock:
    """
    The simulated time a node owns: advanced by a wall timer, published on ``/clock``.

    :param node: the node whose clock it drives (before the node creates its timers).
    :param speed_factor: simulated seconds per wall second, > 0.
    :param tick_period: the node's tick period, s (a message at least once per tick).
    """

    def __init__(self, node: Node, speed_factor: float, tick_period: float) -> None:
        """Put the node's clock on simulated time 0 and start the wall timer."""
        self._node = node
        self._source = TimeSource()
        self._source.ros_time_is_active = True  # no node attached: it subscribes to nothing
        self._source.attach_clock(node.get_clock())  # the node's clock now reads 0
        self._publisher = node.create_publisher(ClockMessage, '/clock', RELIABLE_10)
        self._message = ClockMessage()
        self._resolution = min(RESOLUTION_S, float(tick_period))
        self._wall = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer: Any = None
        self._last_wall_ns = time.monotonic_ns()
        self._speed = 1.0
        #: The simulated time, ns (the last value published).
        self.sim_ns = 0
        #: The ``/clock`` messages published so far.
        self.published = 0
        self.set_speed_factor(speed_factor)
        node.add_on_set_parameters_callback(self._refuse_sim_time)
        node.add_post_set_parameters_callback(self._follow_speed_factor)
        node.get_logger().info(
            f'publish_clock: this node owns /clock, {self._speed:g} x wall time from 0 '
            f'(a message per {self._resolution * 1e3:g} ms of simulated time)')

    @property
    def speed_factor(self) -> float:
        """Return the simulated seconds per wall second."""
        return self._speed

    def set_speed_factor(self, speed_factor: float) -> None:
        """
        Run at a new speed from now on; the time elapsed so far keeps the old one.

        :param speed_factor: simulated seconds per wall second, > 0.
        :raises ValueError: if it is not a positive finite number.
        """
        speed = float(speed_factor)
        if not (0.0 < speed < float('inf')):
            raise ValueError(f'speed_factor = {speed_factor!r} is invalid: must be > 0')
        self._elapse()
        self._speed = speed
        if self._timer is not None:
            self._node.destroy_timer(self._timer)
        period = max(self._resolution / speed, MIN_WALL_PERIOD_S)
        self._timer = self._node.create_timer(period, self._tick, clock=self._wall)

    def _elapse(self) -> None:
        """Add the wall time since the last call, times the speed, to the simulated time."""
        now = time.monotonic_ns()
        self.sim_ns += int(round((now - self._last_wall_ns) * self._speed))
        self._last_wall_ns = now

    def _tick(self) -> None:
        """Advance, set the node's clock, publish (the wall timer's callback)."""
        self._elapse()
        msg = self._message
        msg.clock.sec, msg.clock.nanosec = divmod(self.sim_ns, NS_PER_S)
        self._source.clock_callback(msg)
        self._publisher.publish(msg)
        self.published += 1

    def _refuse_sim_time(self, parameters: List[Parameter]) -> SetParametersResult:
        for param in parameters:
            if param.name == 'use_sim_time' and param.value is True:
                return SetParametersResult(successful=False,
                                           reason=str(ParameterError('publish_clock', True,
                                                                     _CONFLICT)))
        return SetParametersResult(successful=True)

    def _follow_speed_factor(self, parameters: List[Parameter]) -> None:
        for param in parameters:
            if param.name == 'speed_factor':
                self.set_speed_factor(param.value)


def own_clock(node: Node, values: Mapping[str, Any]) -> Optional[SimClock]:
    """
    Start the node's :class:`SimClock` if ``publish_clock`` is on (call before any timer).

    :param node: the node.
    :param values: its typed parameter values (``publish_clock``, ``speed_factor``,
        ``publish_rate``).
    :returns: the clock, or None with ``publish_clock: false`` (the node clock as it is).
    """
    if not values['publish_clock']:
        return None
    return SimClock(node, values['speed_factor'], 1.0 / values['publish_rate'])


#: rclpy's ``/clock`` QoS (``TimeSource._subscribe_to_clock_topic``).
CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
#: How often, s, the follower's thread looks whether its context was shut down under it.
_POLL_S = 0.5
_CLOCK_THROTTLE_S = 5.0


#: The encapsulation kinds whose body is ``int32 sec, uint32 nanosec`` at offset 4: plain CDR
#: (XCDR1) and plain CDR2 (XCDR2, a final struct of 4-byte fields is laid out alike), big and
#: little endian, all of which rclpy's typed subscription read.
_PLAIN_KINDS = (0x00, 0x01, 0x06, 0x07)


def clock_time(data: bytes) -> Optional[Tuple[int, int]]:
    """
    Read ``(sec, nanosec)`` from a ``rosgraph_msgs/Clock`` record (CDR, either byte order).

    :param data: the serialised message: a 4-byte encapsulation header, then ``int32 sec``,
        ``uint32 nanosec``.
    :returns: the two fields, or None if the record is too short or not plain CDR or CDR2.
    """
    if len(data) < 12 or data[0] != 0 or data[1] not in _PLAIN_KINDS:
        return None
    return struct.unpack_from('<iI' if data[1] & 1 else '>iI', data, 4)


def clock_refusal(data: bytes) -> str:
    """
    Say why a ``/clock`` record is not followed (:func:`clock_followed` refused it).

    :param data: the serialised message.
    :returns: what is wrong with it, one line.
    """
    if len(data) < 4:
        return f'a {len(data)}-byte record is not CDR (no encapsulation header)'
    kind = int.from_bytes(data[:2], 'big')
    if data[0] != 0 or data[1] not in _PLAIN_KINDS:
        name = ENCAPSULATION_NAMES.get(kind, f'0x{kind:04x}')
        return f'encapsulation {name} is not plain CDR (CDR_LE, CDR_BE, CDR2_LE or CDR2_BE)'
    if len(data) < 12:
        return f'a {len(data)}-byte record is too short for a time (12 bytes)'
    sec, nanosec = clock_time(data)
    if sec >= 0:
        return (f'sec = {sec}, nanosec = {nanosec} is past the last time a stamp holds '
                f'({STAMP_MAX_NS // NS_PER_S}.{STAMP_MAX_NS % NS_PER_S:09d} s)')
    return f'sec = {sec} is before time 0'


def clock_followed(fields: Optional[Tuple[int, int]]) -> bool:
    """
    Return whether a ``/clock`` time (:func:`clock_time`) is one the node can run on.

    Not before 0, and not past the last time a ``builtin_interfaces/Time`` holds
    (:data:`~diffdrive_ros.core.units.STAMP_MAX_NS`): ``nanosec`` is a uint32 and carries
    into the seconds (``sec = 2**31 - 1, nanosec = 4e9`` is 2147483651 s), and every stamp
    of a tick on such a time (odom, joint_states, tf, scan, imu) is beyond ``int32`` seconds.

    :param fields: ``(sec, nanosec)``, or None (not read).
    """
    return fields is not None and fields[0] >= 0 and \
        fields[0] * NS_PER_S + fields[1] <= STAMP_MAX_NS


class ClockFollower:
    """
    Follow ``/clock`` under ``use_sim_time`` without waking the node's executor per message.

    Takes over from the node's rclpy ``TimeSource`` the one thing that wakes the executor, its
    ``/clock`` subscription: the source is detached from the node (its subscription destroyed;
    it still switches the node's clock on and off at a ``use_sim_time`` set, and still sets
    it), and this object subscribes ``/clock`` while ROS time is active. The messages are
    applied by its thread, or by the executor as it builds a wait set, whichever comes first.

    :param node: the node (its ``TimeSource`` and clock).
    """

    def __init__(self, node: Node) -> None:
        """Detach rclpy's source from the node and follow ``/clock`` if sim time is on."""
        self._node = node
        # rclpy keeps the node's TimeSource private (rclpy/node.py, Node.__init__).
        self._source: TimeSource = node._time_source
        self._source.detach_node()  # destroys its /clock subscription, if any
        self._last: Optional[Tuple[int, int]] = None  # the (sec, nanosec) set last
        self._thread: Optional[threading.Thread] = None
        self._stop = False
        self._sub: Any = None
        self._guard: Any = None
        self._taking = threading.Lock()  # the thread and the executor take in turn, in order
        self._catch_up = _CatchUp(self, node.default_callback_group)
        #: The ``/clock`` messages applied so far.
        self.received = 0
        node.add_post_set_parameters_callback(self._follow_parameter)
        self._follow(self._source.ros_time_is_active)

    @property
    def following(self) -> bool:
        """Return whether ``/clock`` is followed now (``use_sim_time`` is on)."""
        return self._thread is not None

    def _follow_parameter(self, parameters: List[Parameter]) -> None:
        if any(param.name == USE_SIM_TIME_NAME for param in parameters):
            self._follow(self._source.ros_time_is_active)

    def _follow(self, on: bool) -> None:
        """Start or stop the subscription and its thread."""
        if on and self._thread is None:
            node = self._node
            with node.handle:
                self._sub = _rclpy.Subscription(node.handle, ClockMessage, CLOCK_TOPIC,
                                                CLOCK_QOS.get_c_qos_profile())
            self._guard = _rclpy.GuardCondition(node.context.handle)
            self._stop = False
            self._last = None  # anything may have set the clocks meanwhile
            self._thread = threading.Thread(target=self._run, name=f'{node.get_name()}_clock',
                                            daemon=True)
            self._thread.start()
            node.add_waitable(self._catch_up)
        elif not on and self._thread is not None:
            self._node.remove_waitable(self._catch_up)
            self._stop = True
            self._guard.trigger_guard_condition()
            self._thread.join()
            self._thread = None
            with self._taking:
                sub, self._sub = self._sub, None
            sub.destroy_when_not_in_use()
            self._guard.destroy_when_not_in_use()
            self._guard = None

    def _run(self) -> None:
        """Wait on ``/clock`` (and the stop guard), apply every message taken, in order."""
        context = self._node.context
        sub = self._sub
        wait_set = _rclpy.WaitSet(1, 1, 0, 0, 0, 0, context.handle)
        try:
            while not self._stop and context.ok():
                wait_set.clear_entities()
                wait_set.add_subscription(sub)
                wait_set.add_guard_condition(self._guard)
                wait_set.wait(int(_POLL_S * NS_PER_S))
                # one message a wake: at a clock's rate there is one, and a second take would
                # find none (keep-last 1); one more waiting makes the next wait return at once
                self.take(drain=False)
        finally:
            wait_set.destroy_when_not_in_use()

    def take(self, drain: bool = True) -> None:
        """
        Apply the ``/clock`` messages waiting, in order (the thread, or the executor).

        :param drain: take every message waiting (the executor's catch-up); False: one at
            most (the thread, which waits again at once if more are there).
        """
        with self._taking:
            sub = self._sub
            if sub is None or self._stop:
                return
            got = sub.take_message(ClockMessage, True)
            while got is not None:
                self._apply(got[0])
                got = sub.take_message(ClockMessage, True) if drain else None

    def _apply(self, data: bytes) -> None:
        """
        Set the node's clocks to a ``/clock`` record's time, as rclpy's ``clock_callback``.

        ``TimeSource.clock_callback`` (rclpy/time_source.py) without the message object: the
        same ``Time`` kept for a clock attached later and set on every clock attached. A time
        equal to the one set last is not set again: rcl's ``rcl_set_ros_time_override``
        (rcl/src/rcl/time.c) would store the same value and call no jump callback for a jump
        of 0 (a timer's needs 1 ns forward or back), so a standing clock costs only the take.
        """
        fields = clock_time(data)
        if not clock_followed(fields):
            self._node.get_logger().warning(
                f'/clock: ignored a message: {clock_refusal(data)}',
                throttle_duration_sec=_CLOCK_THROTTLE_S)
            return
        self.received += 1
        if fields == self._last:
            return
        self._last = fields
        time_set = Time(seconds=fields[0], nanoseconds=fields[1], clock_type=ClockType.ROS_TIME)
        source = self._source
        source._last_time_set = time_set
        for clock in tuple(source._associated_clocks):  # a copy: attach_clock may run meanwhile
            clock.set_ros_time_override(time_set)

    def destroy(self) -> None:
        """Stop the thread and destroy the subscription (before the node goes)."""
        self._follow(False)


class _CatchUp(Waitable):
    """
    Apply the waiting ``/clock`` messages whenever the executor wakes, for whatever reason.

    A waitable of the node that adds nothing to the wait set and is never ready: the executor
    calls :meth:`add_to_wait_set` as it builds each wait set, in its own thread. The follower's
    thread needs the GIL to apply a message, and a busy executor can hold it for up to the
    interpreter's switch interval (5 ms); so this makes the node's clock, as before, no later
    than the next wake of its executor: a node that follows ``/clock`` in the same process and
    executor (a test's rig) never sees the message first and ticks before this node's clock
    moved.
    """

    def __init__(self, follower: ClockFollower, callback_group: Any) -> None:
        super().__init__(callback_group)
        self._follower = follower

    def get_num_entities(self) -> NumberOfEntities:
        return NumberOfEntities()

    def add_to_wait_set(self, wait_set: Any) -> None:
        self._follower.take()

    def is_ready(self, wait_set: Any) -> bool:
        return False

    def take_data(self) -> None:
        return None

    async def execute(self, taken_data: Any) -> None:
        return None


def follow_clock(node: Node) -> ClockFollower:
    """
    Follow ``/clock`` under ``use_sim_time`` off the executor (:class:`ClockFollower`).

    Call it once in the node's constructor, and :meth:`ClockFollower.destroy` before the node
    is destroyed.

    :param node: the node.
    :returns: the follower.
    """
    return ClockFollower(node)
