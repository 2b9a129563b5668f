"""
The one output path (nodes.outputs): the bytes equal rclpy's serialisation of base_node's messages.

Until issue 30, ``base_node`` filled ``Odometry``, ``JointState``, ``TFMessage`` and ground-truth
objects and published them through rclpy (``nodes/base_node.py`` at 011e99b, ``_build_messages``,
``_publish`` and ``_publish_truth``). :class:`Reference` is that code, kept here as the reference:
for every tick a node publishes, the messages it would have filled are serialised with
``rclpy.serialization.serialize_message`` and compared, byte for byte, with what a raw subscription
received, but for the alignment bytes (:func:`padding`), which rclpy's serialisation leaves unset
and the node writes as zeros; on a difference the fields are compared one by one, so the message
names the field. Every output is covered (odom, joint_states, ground_truth, /tf or tf with map ->
odom, scan, /tf_static), for both tf layouts, under a namespace, with a prefix, with and without a
world, and for a fleet, each of whose robots publishes what a base_node in its namespace would (a
test of the single base that covers the fleet too).
"""

import array
import copy
import math
from pathlib import Path
import time
from typing import Any, Dict, List, Optional, Tuple

from diffdrive_ros.core.base import StepOutput
from diffdrive_ros.core.fleet import robot_seed
from diffdrive_ros.core.imu import Imu, ImuConfig, STANDARD_GRAVITY
from diffdrive_ros.core.units import NS_PER_S
from diffdrive_ros.messages.fields import set_yaw, stamp_from_ns
from diffdrive_ros.messages.frames import MAP_FRAME, OutputFrames, scan_frame
from diffdrive_ros.nodes.base_node import BaseNode
from diffdrive_ros.nodes.fleet_node import FleetNode
from diffdrive_ros.params.imu import imu_config
from diffdrive_ros.params.spec import ParameterError
from geometry_msgs.msg import TransformStamped, Twist
from helpers import spin_until
from nav_msgs.msg import Odometry
import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Imu as ImuMsg, JointState, LaserScan

ROOM = str(Path(__file__).resolve().parents[2] / 'maps' / 'room.yaml')
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
pytestmark = pytest.mark.ros


class Reference:
    """
    base_node's messages as it filled them before issue 30 (rclpy objects, one robot).

    :param params: the node's parameter values.
    :param namespace: the robot's namespace.
    :param world: whether it drives in a world (map -> odom, ground truth in ``map``).
    :param tf_message: the TFMessage class (tf2_msgs).
    """

    def __init__(self, params: Dict[str, Any], namespace: str, world: bool,
                 tf_message: Any) -> None:
        """Fill every field that does not change per tick (``_build_messages``)."""
        frames = OutputFrames.from_params(params, namespace)
        self.odom_frame, self.base_frame = frames.odom_frame, frames.base_frame
        self.world = world
        self.odom = self._odometry(np.array(frames.pose_covariance),
                                   np.array(frames.twist_covariance))
        self.truth = self._odometry(np.zeros(36), np.zeros(36))
        if world:
            self.truth.header.frame_id = MAP_FRAME
        joints = JointState()
        joints.name = list(frames.joints)
        joints.position = array.array('d', [0.0, 0.0])
        joints.velocity = array.array('d', [0.0, 0.0])
        joints.effort = array.array('d', [0.0, 0.0])
        self.joints = joints
        transform = TransformStamped()
        transform.header.frame_id = self.odom_frame
        transform.child_frame_id = self.base_frame
        transform.transform.rotation.w = 1.0
        self.tf = tf_message(transforms=[transform])
        if world:
            map_odom = TransformStamped()
            map_odom.header.frame_id = MAP_FRAME
            map_odom.child_frame_id = self.odom_frame
            map_odom.transform.rotation.w = 1.0
            self.tf.transforms.append(map_odom)

    def _odometry(self, pose_cov: np.ndarray, twist_cov: np.ndarray) -> Odometry:
        msg = Odometry()
        msg.header.frame_id = self.odom_frame
        msg.child_frame_id = self.base_frame
        msg.pose.pose.orientation.w = 1.0
        msg.pose.covariance = pose_cov
        msg.twist.covariance = twist_cov
        return msg

    def messages(self, out: Any, now: int, m2o: Optional[np.ndarray]) -> Dict[str, bytes]:
        """Return the serialised odom, joint_states, tf and ground_truth of one tick (_publish)."""
        pose, angles = out.pose, out.wheel_angles
        odom = self.odom
        stamp_from_ns(odom.header.stamp, now)
        odom.pose.pose.position.x = pose[0]
        odom.pose.pose.position.y = pose[1]
        set_yaw(odom.pose.pose.orientation, pose[2])
        odom.twist.twist.linear.x = out.v
        odom.twist.twist.angular.z = out.omega
        joints = self.joints
        stamp_from_ns(joints.header.stamp, now)
        joints.position[0], joints.position[1] = angles[0], angles[1]
        joints.velocity[0], joints.velocity[1] = out.wheel_speeds[0], out.wheel_speeds[1]
        joints.effort[0], joints.effort[1] = out.wheel_efforts[0], out.wheel_efforts[1]
        transform = self.tf.transforms[0]
        stamp_from_ns(transform.header.stamp, now)
        transform.transform.translation.x = pose[0]
        transform.transform.translation.y = pose[1]
        set_yaw(transform.transform.rotation, pose[2])
        if self.world:
            map_odom = self.tf.transforms[1]
            map_odom.header.stamp = transform.header.stamp
            mx, my, myaw = m2o.tolist()
            map_odom.transform.translation.x = mx
            map_odom.transform.translation.y = my
            set_yaw(map_odom.transform.rotation, myaw)
        truth = self.truth
        stamp_from_ns(truth.header.stamp, now)
        truth.pose.pose.position.x = out.true_pose[0]
        truth.pose.pose.position.y = out.true_pose[1]
        set_yaw(truth.pose.pose.orientation, out.true_pose[2])
        truth.twist.twist.linear.x = out.true_v
        truth.twist.twist.angular.z = out.true_omega
        return {'odom': serialize_message(odom), 'joint_states': serialize_message(joints),
                'tf': serialize_message(self.tf), 'ground_truth': serialize_message(truth)}


def scan_message(frame: str, scan: Any, now: int, ranges: np.ndarray) -> bytes:
    """Return the serialised LaserScan of one robot's ranges, filled field by field."""
    msg = LaserScan()
    msg.header.frame_id = frame
    stamp_from_ns(msg.header.stamp, now)
    msg.angle_min = float(scan.angles[0])
    msg.angle_max = float(scan.angles[-1])
    msg.angle_increment = float(scan.angle_increment)
    msg.scan_time = 1.0 / scan.rate
    msg.range_min = float(scan.range_min)
    msg.range_max = float(scan.range_max)
    msg.ranges = array.array('f', np.asarray(ranges, dtype=np.float32).tobytes())
    return serialize_message(msg)


def _fields(msg: Any, prefix: str = '') -> Dict[str, Any]:
    """Return every leaf of a message, by path."""
    out: Dict[str, Any] = {}
    for name in msg.get_fields_and_field_types():
        value = getattr(msg, name)
        if hasattr(value, 'get_fields_and_field_types'):
            out.update(_fields(value, f'{prefix}{name}.'))
        elif isinstance(value, list) and value and hasattr(value[0],
                                                           'get_fields_and_field_types'):
            for k, item in enumerate(value):
                out.update(_fields(item, f'{prefix}{name}[{k}].'))
        else:
            out[prefix + name] = list(value) if not isinstance(value, (str, int, float)) \
                else value
    return out


_SIZES = {'boolean': 1, 'octet': 1, 'char': 1, 'int8': 1, 'uint8': 1, 'int16': 2,
          'uint16': 2, 'int32': 4, 'uint32': 4, 'float': 4, 'int64': 8, 'uint64': 8,
          'double': 8}


def padding(msg: Any) -> List[int]:
    """
    Return the offsets of the alignment bytes in ``msg``'s CDR (after the 4-byte header).

    rclpy's serialisation leaves those bytes as it finds them in its buffer (not always 0),
    so they are left out of the comparison; the node's must be zeros. Walked from the
    message's rosidl type description, independently of the encoder under test.
    """
    gaps: List[int] = []
    at = [0]

    def align(n: int) -> None:
        while at[0] % n:
            gaps.append(4 + at[0])
            at[0] += 1

    def walk(value: Any, slot: Any) -> None:
        kind = type(slot).__name__
        if kind == 'BasicType':
            size = _SIZES[slot.typename]
            align(size)
            at[0] += size
        elif kind == 'UnboundedString':
            align(4)
            at[0] += 4 + len(value.encode('utf-8')) + 1
        elif kind in ('UnboundedSequence', 'Array'):
            if kind == 'UnboundedSequence':
                align(4)
                at[0] += 4
            for item in value:
                walk(item, slot.value_type)
        else:
            for name, sub in zip(value.get_fields_and_field_types(), value.SLOT_TYPES):
                walk(getattr(value, name), sub)

    walk(msg, None)
    return gaps


def assert_same(got: bytes, expected: bytes, msg_type: Any, what: str) -> None:
    """Assert equal bytes but the alignment's, and zeros there; else name the fields."""
    gaps = padding(deserialize_message(expected, msg_type))
    pad = np.zeros(max(len(got), len(expected)), dtype=bool)
    pad[gaps] = True
    a, b = (np.frombuffer(data, dtype=np.uint8) for data in (got, expected))
    if a.size == b.size and np.array_equal(a[~pad], b[~pad]) and not a[pad].any():
        return
    fa, fb = (_fields(deserialize_message(data, msg_type)) for data in (got, expected))
    differ = {k: (fa.get(k), fb.get(k)) for k in sorted(set(fa) | set(fb))
              if fa.get(k) != fb.get(k)}
    raise AssertionError(f'{what}: {len(got)} bytes against {len(expected)}; fields that '
                         f'differ (got, expected): {differ or "none: the padding"}')


def _stamp(msg: Any) -> int:
    header = msg.transforms[0].header if hasattr(msg, 'transforms') else msg.header
    return header.stamp.sec * NS_PER_S + header.stamp.nanosec


class Recorder:
    """
    Record what a node's output path is handed at each tick, and what a probe receives raw.

    :param node: a BaseNode or FleetNode.
    :param probe: the probe node (raw subscriptions).
    :param topics: name -> (topic, message class, QoS) to subscribe raw.
    """

    def __init__(self, node: Any, probe: Any, topics: Dict[str, Tuple[str, Any, Any]]) -> None:
        """Wrap the node's publish and scan encoder; subscribe every topic raw."""
        self.ticks: Dict[int, Tuple[Any, Optional[np.ndarray]]] = {}
        self.scans: Dict[int, Dict[int, np.ndarray]] = {}  # stamp -> robot -> its ranges
        self.got: Dict[str, List[bytes]] = {name: [] for name in topics}
        publish = node.outputs.publish

        def recording(out: Any, now: int, recoveries: Any, m2o: Any = None) -> None:
            self.ticks[now] = (copy.deepcopy(out), None if m2o is None else m2o.copy())
            publish(out, now, recoveries, m2o)

        node.outputs.publish = recording
        if node.world is not None and node.world.world.scan_config is not None:
            encode = node.world._scans.encode

            def scans(stamp_ns: int, ranges: np.ndarray, robots: Any = None) -> Any:
                which = range(len(ranges)) if robots is None else np.asarray(robots).tolist()
                self.scans[stamp_ns] = dict(zip(which, ranges.copy()))
                return encode(stamp_ns, ranges, robots)

            node.world._scans.encode = scans
        for name, (topic, msg_type, qos) in topics.items():
            probe.create_subscription(msg_type, topic, self.got[name].append, qos, raw=True)

    def ready(self, count: int) -> bool:
        """Return whether every topic has received ``count`` messages (latched ones: one)."""
        return all(len(v) >= (1 if k.endswith('static') else count) for k, v in self.got.items())


BASE_CASES = {
    'plain': ('/', [], False, ('odom', 'base_link')),
    'namespace_tf_per_tree': ('/r0', [('tf_topic', 'tf')], False, ('r0/odom', 'r0/base_link')),
    'prefix_and_labels': ('/r0', [('tf_frame_prefix', 'site/~'), ('odom_frame_id', 'o'),
                                  ('left_wheel_joint', 'wl'), ('right_wheel_joint', 'wr'),
                                  ('pose_covariance_diagonal', [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
                                  ('tf_frame_prefix_enable', True)], False,
                          ('site/r0/o', 'site/r0/base_link')),
    'world': ('/r1', [('map', ROOM), ('initial_pose', [0.5, -0.5, 0.3])], True,
              ('r1/odom', 'r1/base_link')),
    'world_tf_per_tree_no_prefix': ('/r2', [('map', ROOM), ('tf_topic', 'tf'),
                                            ('tf_frame_prefix_enable', False),
                                            ('scan.beams', 90)], True, ('odom', 'base_link')),
}


def _topics(ns: str, tf_topic: str, tf2_msgs: Any, world: bool) -> Dict[str, Tuple]:
    root = ns.rstrip('/')
    topics = {'odom': (f'{root}/odom', Odometry, 100),
              'joint_states': (f'{root}/joint_states', JointState, 100),
              'ground_truth': (f'{root}/ground_truth', Odometry, 100),
              'tf': ('/tf' if tf_topic == '/tf' else f'{root}/tf', tf2_msgs.TFMessage,
                     QoSProfile(depth=100))}
    if world:
        topics['scan'] = (f'{root}/scan', LaserScan, 100)
        topics['static'] = ('/tf_static' if tf_topic == '/tf' else f'{root}/tf_static',
                            tf2_msgs.TFMessage, LATCHED)
    return topics


def _check(rec: Recorder, refs: Dict[str, Tuple[Reference, int]], scan: Any,
           scan_frames: Dict[str, str], tf2_msgs: Any) -> int:
    """Compare every message a robot's topics received with the reference; return the count."""
    types = {'odom': Odometry, 'joint_states': JointState, 'ground_truth': Odometry,
             'tf': tf2_msgs.TFMessage}
    checked = 0
    for key, received in rec.got.items():
        name, _, topic = key.rpartition(':')
        if topic in ('scan', 'static'):
            continue
        ref, i = refs[name]
        for data in received:
            now = _stamp(deserialize_message(data, types[topic]))
            out, m2o = rec.ticks[now]
            row = _robot(out, i)
            expected = ref.messages(row, now, None if m2o is None else m2o[i])
            assert_same(data, expected[topic], types[topic], f'{key} at {now} ns')
            checked += 1
    for key, received in rec.got.items():
        name, _, topic = key.rpartition(':')
        if topic != 'scan':
            continue
        _, i = refs[name]
        for data in received:
            now = _stamp(deserialize_message(data, LaserScan))
            assert_same(data, scan_message(scan_frames[name], scan, now, rec.scans[now][i]),
                        LaserScan, f'{key} at {now} ns')
            checked += 1
    return checked


def _robot(out: Any, i: int) -> Any:
    """Return robot i's row of a step output (a base's output as it is)."""
    if np.ndim(out.v) == 0:
        return out
    row = copy.copy(out)
    for field in ('pose', 'v', 'omega', 'wheel_angles', 'wheel_speeds', 'wheel_efforts',
                  'true_pose', 'true_v', 'true_omega'):
        setattr(row, field, getattr(out, field)[i])
    return row


def _static_reference(parents: List[str], children: List[str], mount: Any, stamp: Any,
                      tf2_msgs: Any) -> bytes:
    msg = tf2_msgs.TFMessage()
    for parent, child in zip(parents, children):
        t = TransformStamped()
        t.header.frame_id, t.child_frame_id = parent, child
        t.header.stamp = stamp
        t.transform.translation.x, t.transform.translation.y = float(mount[0]), float(mount[1])
        set_yaw(t.transform.rotation, float(mount[2]))
        msg.transforms.append(t)
    return serialize_message(msg)


@pytest.mark.parametrize('case', sorted(BASE_CASES))
def test_base_node_bytes_equal_rclpy_serialisation_of_its_old_messages(
        context: Any, executor: Any, tf2_msgs: Any, case: str) -> None:
    """Every output of base_node, byte for byte, is what its rclpy messages serialised to."""
    ns, overrides, world, frames = BASE_CASES[case]
    base = BaseNode(context=context, namespace=ns, parameter_overrides=[
        Parameter(name, value=value) for name, value in overrides])
    params = base.params
    probe = rclpy.create_node('outputs_probe', context=context)
    topics = _topics(ns, params['tf_topic'], tf2_msgs, world)
    rec = Recorder(base, probe, {f':{k}': v for k, v in topics.items()})
    pub = probe.create_publisher(Twist, f'{ns.rstrip("/")}/cmd_vel', 10)
    cmd = Twist()
    cmd.linear.x, cmd.angular.z = 0.4, 0.7
    executor.add_node(base)
    executor.add_node(probe)
    try:
        assert spin_until(executor, lambda: pub.publish(cmd) or rec.ready(15), timeout=30), \
            str({k: len(v) for k, v in rec.got.items()})
        ref = Reference(params, ns, world, tf2_msgs.TFMessage)
        assert (ref.odom_frame, ref.base_frame) == frames
        scan = base.world.world.scan_config if world else None
        checked = _check(rec, {'': (ref, 0)}, scan, {'': scan_frame(params, ns)}, tf2_msgs)
        assert checked >= 4 * 15 + (15 if world else 0)
        moved = [out.pose for out, _ in rec.ticks.values()]
        assert np.ptp(np.array(moved)[:, 2]) > 0  # the ticks compared were not all at rest
        if world:
            (static,) = rec.got[':static']
            parsed = deserialize_message(static, tf2_msgs.TFMessage)
            assert_same(static, _static_reference(
                [frames[1]], [scan_frame(params, ns)], scan.mount,
                parsed.transforms[0].header.stamp, tf2_msgs), tf2_msgs.TFMessage, 'tf_static')
    finally:
        executor.remove_node(base)
        executor.remove_node(probe)
        probe.destroy_node()
        base.destroy_node()


@pytest.mark.parametrize('tf_topic,world', [('/tf', False), ('tf', True), ('/tf', True)])
def test_each_fleet_robot_publishes_what_a_base_node_in_its_namespace_would(
        context: Any, executor: Any, tf2_msgs: Any, tf_topic: str, world: bool) -> None:
    """fleet_node's robot i: the bytes of base_node under /site/<robot>; one /tf of both."""
    robots = ['a', 'b']
    overrides = [('robots', robots), ('tf_topic', tf_topic),
                 ('initial_poses', [0.0, 0.0, 0.0, 1.0, -1.0, 0.5])]
    if world:
        overrides.append(('map', ROOM))
    fleet = FleetNode(context=context, namespace='/site', parameter_overrides=[
        Parameter(name, value=value) for name, value in overrides])
    params = fleet.params
    probe = rclpy.create_node('outputs_fleet_probe', context=context)
    topics: Dict[str, Tuple] = {}
    for r in robots:
        for key, value in _topics(f'/site/{r}', tf_topic, tf2_msgs, world).items():
            if key == 'tf' and tf_topic == '/tf' or key == 'static':
                continue
            topics[f'{r}:{key}'] = value
    tfs: List[bytes] = []
    if tf_topic == '/tf':
        probe.create_subscription(tf2_msgs.TFMessage, '/tf', tfs.append, QoSProfile(depth=100),
                                  raw=True)
    rec = Recorder(fleet, probe, topics)
    pubs = [probe.create_publisher(Twist, f'/site/{r}/cmd_vel', 10) for r in robots]
    cmds = [Twist(), Twist()]
    cmds[0].linear.x, cmds[0].angular.z = 0.3, 0.5
    cmds[1].linear.x, cmds[1].angular.z = -0.2, -0.4

    def drive() -> None:
        for pub, cmd in zip(pubs, cmds):
            pub.publish(cmd)

    executor.add_node(fleet)
    executor.add_node(probe)
    try:
        assert spin_until(executor, lambda: drive() or (rec.ready(10) and (
            tf_topic != '/tf' or len(tfs) >= 10)), timeout=60), \
            {k: len(v) for k, v in rec.got.items()}
        refs = {r: (Reference(params, f'/site/{r}', world, tf2_msgs.TFMessage), i)
                for i, r in enumerate(robots)}
        scan = fleet.world.world.scan_config if world else None
        frames = {r: scan_frame(params, f'/site/{r}') for r in robots}
        checked = _check(rec, refs, scan, frames, tf2_msgs)
        assert checked >= len(robots) * (3 + (tf_topic == 'tf') + world) * 10
        for data in tfs:  # one TFMessage: each robot's transforms, in order, as each base's
            msg = deserialize_message(data, tf2_msgs.TFMessage)
            now = _stamp(msg)
            out, m2o = rec.ticks[now]
            expected = tf2_msgs.TFMessage()
            for r, (ref, i) in refs.items():
                ref.messages(_robot(out, i), now, None if m2o is None else m2o[i])
                expected.transforms.extend(copy.deepcopy(ref.tf.transforms))
            assert_same(data, serialize_message(expected), tf2_msgs.TFMessage, f'/tf at {now}')
    finally:
        executor.remove_node(fleet)
        executor.remove_node(probe)
        probe.destroy_node()
        fleet.destroy_node()


def test_a_robot_whose_output_is_not_finite_is_left_out_of_the_one_tf_message(
        context: Any, executor: Any, tf2_msgs: Any, capfd: Any) -> None:
    """
    A non-finite output publishes nothing for its robot: no odom, and no transform in /tf.

    Before issue 30 the fleet's one TFMessage still carried that robot's NaN transform (tf2
    rejects the whole message's NaN transform with an error in every listener).
    """
    fleet = FleetNode(context=context, namespace='/site', parameter_overrides=[
        Parameter('robots', value=['a', 'b']),
        Parameter('initial_poses', value=[0.0, 0.0, 0.0, 1.0, -1.0, 0.5])])
    fleet._timer.cancel()  # the test publishes the ticks itself
    probe = rclpy.create_node('outputs_nan_probe', context=context)
    tfs: List[Any] = []
    odom: Dict[str, List[Any]] = {'a': [], 'b': []}
    probe.create_subscription(tf2_msgs.TFMessage, '/tf', tfs.append, QoSProfile(depth=100))
    for r in odom:
        probe.create_subscription(Odometry, f'/site/{r}/odom', odom[r].append, 100)
    executor.add_node(fleet)
    executor.add_node(probe)
    try:
        out = fleet.simulator.step(1.0, 0.02)
        now = NS_PER_S

        def tick() -> None:
            fleet.outputs.look_for_readers()
            fleet._publish(out, now)

        assert spin_until(executor, lambda: tick() or (odom['a'] and odom['b'] and tfs),
                          timeout=30)
        for _ in range(20):  # what the loop above sent arrives
            executor.spin_once(timeout_sec=0.01)
        bad = copy.deepcopy(out)
        bad.pose[1, 0] = float('nan')
        count_a, count_b, count_tf = len(odom['a']), len(odom['b']), len(tfs)
        for _ in range(3):
            fleet.outputs.look_for_readers()
            fleet._publish(bad, now + 1)
        assert spin_until(executor, lambda: len(tfs) >= count_tf + 3
                          and len(odom['a']) >= count_a + 3, timeout=30)
        for _ in range(20):
            executor.spin_once(timeout_sec=0.01)
        assert len(odom['b']) == count_b
        last = tfs[-1]
        assert [(t.header.frame_id, t.child_frame_id) for t in last.transforms] == [
            ('site/a/odom', 'site/a/base_link')]
        assert all(np.isfinite(t.transform.translation.x) for m in tfs for t in m.transforms)
        err = capfd.readouterr().err
        assert 'simulator produced a non-finite value for b; nothing published for them' in err
    finally:
        executor.remove_node(fleet)
        executor.remove_node(probe)
        probe.destroy_node()
        fleet.destroy_node()


# -- the IMU (issue 27 section 2) ----------------------------------------------------------------
#
# Each robot's ``imu`` bytes are compared with rclpy's serialisation of a ``sensor_msgs/Imu``
# filled field by field from :class:`diffdrive_ros.core.imu.Imu` stepped over the very step
# outputs the node published (recorded by Recorder), with the robot's own seed: so a base_node and
# a fleet_node robot of the same name and seed publish the same bytes; their fields are checked
# after rclpy deserialises them (frame prefixed, gyro z = true omega, +g on z, REP 145). The IMU's
# base -> imu_link goes on /tf_static without a world, and on <robot>/tf_static with
# ``tf_topic: tf``. These tests failed before the IMU existed (no ``imu.rate`` parameter, no
# ``imu`` topic).

NOISY = [('imu.rate', 25.0), ('imu.mount', [0.1, -0.05, 0.4]), ('imu.gyro_noise', 0.01),
         ('imu.gyro_bias', 0.02), ('imu.gyro_bias_walk', 0.001), ('imu.accel_noise', 0.1),
         ('imu.accel_bias', 0.05), ('imu.accel_bias_walk', 0.01)]


def reference(config: ImuConfig, seed: int, ticks: Dict[int, Any], i: int,
              frame: str) -> Dict[int, bytes]:
    """Return robot i's Imu messages, filled as rclpy objects, of the recorded ticks."""
    imu = Imu(config, [seed])
    out: Dict[int, bytes] = {}
    for now in sorted(ticks):
        row = _robot(ticks[now][0], i)
        got = imu.step(now, [row.true_pose], [row.true_v], [row.true_omega])
        if got is None:
            continue
        msg = ImuMsg()
        msg.header.frame_id = frame
        stamp_from_ns(msg.header.stamp, now)
        if config.orientation:
            set_yaw(msg.orientation, float(got.yaw[0]))
        else:
            msg.orientation.w = 1.0
            msg.orientation_covariance[0] = -1.0
        g, a = got.angular_velocity[0], got.linear_acceleration[0]
        msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = g.tolist()
        msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z = \
            a.tolist()
        for k in (0, 4, 8):
            msg.angular_velocity_covariance[k] = config.gyro_variance
            msg.linear_acceleration_covariance[k] = config.accel_variance
        out[now] = serialize_message(msg)
    return out


def _run(executor: Any, node: Any, topics: Dict[str, Any], cmd_topics: List[str],
         count: int = 8) -> Recorder:
    probe = rclpy.create_node('imu_probe', context=node.context)
    rec = Recorder(node, probe, topics)
    pubs = [probe.create_publisher(Twist, topic, 10) for topic in cmd_topics]
    cmd = Twist()
    cmd.linear.x, cmd.angular.z = 0.4, 0.7
    executor.add_node(node)
    executor.add_node(probe)
    try:
        assert spin_until(executor, lambda: [p.publish(cmd) for p in pubs] and rec.ready(count),
                          timeout=30), str({k: len(v) for k, v in rec.got.items()})
    finally:
        executor.remove_node(node)
        executor.remove_node(probe)
        probe.destroy_node()
    return rec


def _check_robot(rec: Recorder, key: str, config: ImuConfig, seed: int, i: int,
                 frame: str) -> None:
    """Every received message equals the reference bytes; its fields are the closed forms."""
    want = reference(config, seed, rec.ticks, i, frame)
    moving = 0
    for data in rec.got[key]:
        msg = deserialize_message(data, ImuMsg)
        now = _stamp(msg)
        assert_same(data, want[now], ImuMsg, f'{key} at {now} ns')
        assert msg.header.frame_id == frame
        row = _robot(rec.ticks[now][0], i)
        if not config.noisy:
            assert msg.angular_velocity.z == row.true_omega
            assert msg.linear_acceleration.z == STANDARD_GRAVITY
        if config.orientation:
            yaw = 2.0 * math.atan2(msg.orientation.z, msg.orientation.w)
            assert math.remainder(yaw - row.true_pose[2] - config.mount[2], 2 * math.pi) \
                == pytest.approx(0.0, abs=1e-12)
        else:  # unknown (sensor_msgs/Imu, REP 145)
            assert msg.orientation_covariance[0] == -1.0
        moving += abs(row.true_omega) > 0.1
    assert moving, 'the messages compared were all at rest'


def _static(rec: Recorder, key: str, tf2_msgs: Any, parent: str, child: str,
            mount: List[float]) -> None:
    """Assert that the latched TFMessages on ``key`` hold parent -> child at the mount."""
    found = [t for data in rec.got[key]
             for t in deserialize_message(data, tf2_msgs.TFMessage).transforms
             if t.child_frame_id == child]
    assert len(found) == 1, [t.child_frame_id for data in rec.got[key]
                             for t in deserialize_message(data, tf2_msgs.TFMessage).transforms]
    t = found[0]
    assert t.header.frame_id == parent
    assert (t.transform.translation.x, t.transform.translation.y) == pytest.approx(mount[:2])
    assert 2.0 * math.atan2(t.transform.rotation.z, t.transform.rotation.w) \
        == pytest.approx(mount[2])


@pytest.mark.parametrize('overrides', [
    [('imu.rate', 25.0)],
    [('imu.rate', 1000.0), ('imu.orientation', False), ('tf_topic', 'tf')],
    NOISY,
], ids=['exact', 'every_tick_no_orientation_tf_per_robot', 'noisy_offset'])
def test_base_node_publishes_imu_from_the_true_body(
        context: Any, executor: Any, tf2_msgs: Any, overrides: list) -> None:
    """base_node /site/a: imu bytes = the reference of robot a's seed; its tf_static frame."""
    seed = robot_seed(0, 'a')
    base = BaseNode(context=context, namespace='/site/a', parameter_overrides=[
        Parameter(name, value=value) for name, value in overrides + [('seed', seed),
                                                                     ('left_wheel_slip', 0.2)]])
    try:
        params = base.params
        static = '/tf_static' if params['tf_topic'] == '/tf' else '/site/a/tf_static'
        rec = _run(executor, base, {'imu': ('/site/a/imu', ImuMsg, 100),
                                    'static': (static, tf2_msgs.TFMessage, LATCHED)},
                   ['/site/a/cmd_vel'])
        config = imu_config(params)
        _check_robot(rec, 'imu', config, seed, 0, 'site/a/imu_link')
        _static(rec, 'static', tf2_msgs, 'site/a/base_link', 'site/a/imu_link',
                list(config.mount))
        # slip: the gyro reads the true yaw rate, odometry's omega is another
        out = rec.ticks[max(rec.ticks)][0]
        assert abs(out.true_omega - out.omega) > 0.05
    finally:
        base.destroy_node()


@pytest.mark.parametrize('tf_topic', ['/tf', 'tf'])
def test_each_fleet_robot_publishes_the_imu_a_base_node_of_its_name_would(
        context: Any, executor: Any, tf2_msgs: Any, tf_topic: str) -> None:
    """fleet_node /site, robots a and b: each's imu is the reference of its own seed."""
    robots = ['a', 'b']
    fleet = FleetNode(context=context, namespace='/site', parameter_overrides=[
        Parameter(name, value=value) for name, value in NOISY + [
            ('robots', robots), ('tf_topic', tf_topic),
            ('initial_poses', [0.0, 0.0, 0.0, 1.0, -1.0, 0.5])]])
    try:
        params = fleet.params
        topics = {f'{r}:imu': (f'/site/{r}/imu', ImuMsg, 100) for r in robots}
        if tf_topic == 'tf':
            topics.update({f'{r}:static': (f'/site/{r}/tf_static', tf2_msgs.TFMessage, LATCHED)
                           for r in robots})
        else:
            topics['all:static'] = ('/tf_static', tf2_msgs.TFMessage, LATCHED)
        rec = _run(executor, fleet, topics, [f'/site/{r}/cmd_vel' for r in robots])
        config = imu_config(params)
        for i, r in enumerate(robots):
            _check_robot(rec, f'{r}:imu', config, robot_seed(params['seed'], r), i,
                         f'site/{r}/imu_link')
            key = f'{r}:static' if tf_topic == 'tf' else 'all:static'
            _static(rec, key, tf2_msgs, f'site/{r}/base_link', f'site/{r}/imu_link',
                    list(config.mount))
    finally:
        fleet.destroy_node()


def test_no_imu_by_default(context: Any) -> None:
    """imu.rate 0 (the default): no imu writer and no IMU frame (the outputs as before)."""
    base = BaseNode(context=context)
    try:
        assert base.outputs.imu is None
        names = {name for name, _ in base.get_publisher_names_and_types_by_node(
            base.get_name(), base.get_namespace())}
        assert '/imu' not in names
        assert not np.any([n.endswith('tf_static') for n in names])
    finally:
        base.destroy_node()


def test_a_new_frame_prefix_relabels_the_imu_and_its_static_frame(
        context: Any, executor: Any, tf2_msgs: Any) -> None:
    """tf_frame_prefix changed at run time: imu's frame_id and base -> imu follow (as odom's)."""
    base = BaseNode(context=context, parameter_overrides=[Parameter('imu.rate', value=50.0)])
    probe = rclpy.create_node('imu_relabel_probe', context=context)
    frames: List[str] = []
    statics: List[Any] = []
    probe.create_subscription(ImuMsg, '/imu', lambda m: frames.append(m.header.frame_id), 100)
    executor.add_node(base)
    executor.add_node(probe)
    try:
        assert spin_until(executor, lambda: 'imu_link' in frames, timeout=30)
        base.set_parameters([Parameter('tf_frame_prefix', value='yard')])
        assert spin_until(executor, lambda: 'yard/imu_link' in frames, timeout=30)
        probe.create_subscription(tf2_msgs.TFMessage, '/tf_static', statics.append, LATCHED)
        assert spin_until(executor, lambda: bool(statics), timeout=30)
        (t,) = statics[-1].transforms
        assert (t.header.frame_id, t.child_frame_id) == ('yard/base_link', 'yard/imu_link')
    finally:
        executor.remove_node(base)
        executor.remove_node(probe)
        probe.destroy_node()
        base.destroy_node()


def test_a_recovery_from_a_non_finite_state_leaves_no_deceleration_spike_in_the_imu(
        context: Any, executor: Any) -> None:
    """
    The core puts a robot that went non-finite back at rest: the IMU forgets, as on a reset.

    Before, the sample after the recovery read dv/dt = -v / dt (-25 m/s^2 at 0.5 m/s and
    50 Hz) for a body that only the simulator's recovery stopped.
    """
    base = BaseNode(context=context, parameter_overrides=[Parameter('imu.rate', value=1000.0)])
    base._timer.cancel()  # the test publishes the ticks itself
    probe = rclpy.create_node('imu_recovery_probe', context=context)
    got: List[Any] = []
    probe.create_subscription(ImuMsg, '/imu', got.append, 100)
    executor.add_node(base)
    executor.add_node(probe)
    try:
        moving = copy.deepcopy(base.simulator.step(1.0, 0.02))
        moving.v = moving.true_v = 0.5
        now = [NS_PER_S]

        def tick(out: Any, recoveries: int) -> None:
            now[0] += NS_PER_S // 50
            base.outputs.look_for_readers()
            base.outputs.publish(out, now[0], recoveries)

        assert spin_until(executor, lambda: tick(moving, 0) or bool(got), timeout=30)
        rest = copy.deepcopy(moving)
        rest.v = rest.true_v = 0.0
        tick(rest, 1)  # recovered: back at the last finite pose, at rest
        stamp = now[0]
        assert spin_until(executor, lambda: any(_stamp(m) == stamp for m in got), timeout=30)
        (sample,) = [m for m in got if _stamp(m) == stamp]
        assert sample.linear_acceleration.x == 0.0
    finally:
        executor.remove_node(base)
        executor.remove_node(probe)
        probe.destroy_node()
        base.destroy_node()


@pytest.mark.parametrize('overrides', [
    [('imu.rate', 50.0)], [('footprint_frame_id', 'base_footprint')], [('map', ROOM)],
], ids=['imu', 'footprint', 'world'])
def test_the_latched_frames_and_initialpose_put_no_event_handler_in_the_wait_set(
        context: Any, overrides: list) -> None:
    """
    The static tf writers (and the world's initialpose reader) have no QoS event handlers.

    Issue 30: nothing in the executor's wait set that a tick could do without. Before, each
    /tf_static writer brought rclpy's two default handlers, and base_node's initialpose reader
    two more (four waitables with a map, two with the IMU or a footprint frame, none without).
    (``map_topic``'s reader keeps rclpy's: its incompatible-QoS warning tells a user whose
    map_server offers another durability why no map comes.)
    """
    base = BaseNode(context=context, parameter_overrides=[
        Parameter(name, value=value) for name, value in overrides])
    try:
        assert not list(base.waitables), [type(w).__name__ for w in base.waitables]
    finally:
        base.destroy_node()


@pytest.mark.parametrize('kind', ['base', 'fleet'])
def test_the_ready_line_says_the_imu_rate_published(
        context: Any, capfd: Any, kind: str) -> None:
    """
    imu.rate above publish_rate is published at publish_rate, and the ready line says so.

    As the scan's (nodes/world.py's describe). It failed before: the line named no IMU, and
    imu.rate 100 on 50 Hz ticks gave 50 Hz silently.
    """
    over = [Parameter('imu.rate', value=100.0), Parameter('publish_rate', value=50.0)]
    robots = [Parameter('robots', value=['a'])]
    node = BaseNode(context=context, parameter_overrides=over) if kind == 'base' else \
        FleetNode(context=context, parameter_overrides=over + robots)
    node.destroy_node()
    err = capfd.readouterr().err
    ready = [line for line in err.splitlines() if 'ready' in line]
    assert len(ready) == 1
    assert ready[0].endswith('; imu 50 Hz (imu.rate 100 Hz: one sample per tick at most)')


@pytest.mark.parametrize('which', ['base', 'fleet_one_tree', 'fleet_tree_per_robot'])
def test_map_to_odom_stays_when_the_odom_transform_is_off(
        context: Any, executor: Any, tf2_msgs: Any, which: str) -> None:
    """
    enable_odom_tf false (robot_localization's EKF owns odom -> base) keeps our map -> odom.

    docs/nav2.md, step 3 (``nav2.launch.py ekf:=true``, ``localization:=sim``): the base owns
    map -> odom, the EKF odom -> base_footprint (robot_localization's state estimation docs).
    Before, enable_odom_tf false dropped the whole TFMessage: no map -> odom from anyone, and
    Nav2's global costmap waited for a transform that never came. Each message is the
    reference TFMessage (rclpy's serialisation) of the recorded map -> odom, byte for byte.
    """
    if which == 'base':
        node = BaseNode(context=context, namespace='/r1', parameter_overrides=[
            Parameter('map', value=ROOM), Parameter('enable_odom_tf', value=False)])
        robots, tf_topics = [''], ['/tf']
    else:
        per_robot = which == 'fleet_tree_per_robot'
        node = FleetNode(context=context, namespace='/site', parameter_overrides=[
            Parameter('robots', value=['a', 'b']), Parameter('map', value=ROOM),
            Parameter('initial_poses', value=[0.0, 0.0, 0.0, 1.0, -1.0, 0.5]),
            Parameter('enable_odom_tf', value=False),
            Parameter('tf_topic', value='tf' if per_robot else '/tf')])
        robots = ['a', 'b']
        tf_topics = ['/site/a/tf', '/site/b/tf'] if per_robot else ['/tf']
    probe = rclpy.create_node('map_tf_probe', context=context)
    rec = Recorder(node, probe, {topic: (topic, tf2_msgs.TFMessage, QoSProfile(depth=100))
                                 for topic in tf_topics})
    executor.add_node(node)
    executor.add_node(probe)
    try:
        assert spin_until(executor, lambda: rec.ready(5), timeout=30), \
            {k: len(v) for k, v in rec.got.items()}
        ns = [node.get_namespace()] if which == 'base' else [f'/site/{r}' for r in robots]
        odoms = [OutputFrames.from_params(node.params, n).odom_frame for n in ns]
        for topic, received in rec.got.items():
            mine = range(len(robots)) if len(tf_topics) == 1 else [tf_topics.index(topic)]
            for data in received:
                now = _stamp(deserialize_message(data, tf2_msgs.TFMessage))
                m2o = rec.ticks[now][1]
                expected = tf2_msgs.TFMessage()
                for i in mine:
                    t = TransformStamped()
                    t.header.frame_id, t.child_frame_id = MAP_FRAME, odoms[i]
                    stamp_from_ns(t.header.stamp, now)
                    t.transform.translation.x, t.transform.translation.y = \
                        m2o[i, :2].tolist()
                    set_yaw(t.transform.rotation, float(m2o[i, 2]))
                    expected.transforms.append(t)
                assert_same(data, serialize_message(expected), tf2_msgs.TFMessage,
                            f'{topic} at {now}')
    finally:
        executor.remove_node(node)
        executor.remove_node(probe)
        probe.destroy_node()
        node.destroy_node()


def test_every_recovered_robot_is_named_though_the_report_is_throttled(
        context: Any, capfd: Any) -> None:
    """
    Robot a recovers, then b a tick later: b is named when the throttle next lets a line out.

    Before, the 5 s throttle of the one error line swallowed b's recovery for good (only a
    was ever named); now the robots not yet named are named at the first tick it allows.
    """
    fleet = FleetNode(context=context, namespace='/site', parameter_overrides=[
        Parameter('robots', value=['a', 'b']),
        Parameter('initial_poses', value=[0.0, 0.0, 0.0, 1.0, -1.0, 0.5])])
    fleet._timer.cancel()  # the test publishes the ticks itself
    try:
        out = fleet.simulator.step(1.0, 0.02)
        fleet.outputs.publish(out, NS_PER_S, np.array([1, 0]))
        fleet.outputs.publish(out, NS_PER_S + 1, np.array([1, 1]))  # b: within the throttle
        first = capfd.readouterr().err
        assert 'for a; reset' in first and 'for b' not in first, first
        seen = []
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not any('for b; reset' in e for e in seen):
            fleet.outputs.publish(out, NS_PER_S + 2, np.array([1, 1]))  # no new recovery
            seen.append(capfd.readouterr().err)
            time.sleep(0.05)  # the ticks' pace, not an assertion
        assert any('at t=1.000 s for b; reset' in e for e in seen), seen  # when it happened
    finally:
        fleet.destroy_node()


@pytest.mark.parametrize('name,value,words', [
    ('odom_frame_id', '', 'must name a frame'),
    ('base_frame_id', 'odom', "is the frame of odom_frame_id too ('odom')"),
    ('imu.frame_id', 'base_link', 'is base_frame_id too: the IMU needs a frame of its own'),
    ('scan.frame_id', 'base_link', "is the frame of base_frame_id too ('base_link')"),
    ('footprint_frame_id', 'odom', "is the frame of odom_frame_id too ('odom')"),
])
@pytest.mark.parametrize('which', ['base', 'fleet'])
def test_frames_that_cannot_form_a_tree_are_refused_in_one_line(
        context: Any, which: str, name: str, value: str, words: str) -> None:
    """
    An empty frame id, or a frame that is its own parent, is refused, at start and at run time.

    tf2 drops such a transform in every listener at every tick (TF_NO_FRAME_ID,
    TF_SELF_TRANSFORM; geometry2 tf2/src/buffer_core.cpp). Before, all were accepted.
    """
    common = [('imu.rate', 50.0), ('map', ROOM), ('tf_frame_prefix_enable', False)]
    cls, extra = (BaseNode, []) if which == 'base' else (FleetNode, [
        ('robots', ['a']), ('initial_poses', [0.0, 0.0, 0.0])])
    with pytest.raises(ParameterError, match=f"'{name}' = '{value}' is invalid: " + words
                       .replace('(', '\\(').replace(')', '\\)')):
        cls(context=context, parameter_overrides=[
            Parameter(k, value=v) for k, v in common + extra + [(name, value)]])
    if name in ('odom_frame_id', 'base_frame_id'):  # the two changeable at run time
        node = cls(context=context, parameter_overrides=[
            Parameter(k, value=v) for k, v in common + extra])
        try:
            result = node.set_parameters([Parameter(name, value=value)])[0]
            assert not result.successful and words in result.reason, result.reason
        finally:
            node.destroy_node()


@pytest.mark.parametrize('tf_topic', ['/tf', 'tf'])
def test_no_tf_message_is_encoded_until_a_reader_matches_its_writer(
        context: Any, executor: Any, tf2_msgs: Any, tf_topic: str) -> None:
    """
    The TFMessage of a tf writer no reader matches is neither encoded nor written.

    It is N robots' transforms (30 to 200 kB for 300 to 1000 robots in a world), and it went
    out at every tick with no reader (volatile: it reached no one). A reader that matches
    gets the next tick's, as before. Before, the encoder ran at every tick with no reader.
    """
    fleet = FleetNode(context=context, namespace='/site', parameter_overrides=[
        Parameter('robots', value=['a', 'b']), Parameter('tf_topic', value=tf_topic),
        Parameter('initial_poses', value=[0.0, 0.0, 0.0, 1.0, -1.0, 0.5])])
    fleet._timer.cancel()  # the test publishes the ticks itself
    encoder = fleet.outputs.encoder
    encoded: List[str] = []
    for name in ('transforms', 'robot_transforms'):
        def counted(*args: Any, name: str = name, real: Any = getattr(encoder, name)) -> Any:
            encoded.append(name)
            return real(*args)
        setattr(encoder, name, counted)
    probe = rclpy.create_node('tf_unread_probe', context=context)
    tfs: List[Any] = []
    try:
        out = fleet.simulator.step(1.0, 0.02)

        def tick() -> None:
            fleet.outputs.look_for_readers()
            fleet._publish(out, NS_PER_S)

        for _ in range(5):
            tick()
        assert encoded == []
        topic = tf_topic if tf_topic != 'tf' else '/site/b/tf'
        probe.create_subscription(tf2_msgs.TFMessage, topic, tfs.append, QoSProfile(depth=100))
        executor.add_node(probe)
        assert spin_until(executor, lambda: tick() or tfs, timeout=30)
        assert encoded
        assert {(t.header.frame_id, t.child_frame_id) for t in tfs[-1].transforms} == (
            {('site/b/odom', 'site/b/base_link')} if tf_topic == 'tf' else
            {('site/a/odom', 'site/a/base_link'), ('site/b/odom', 'site/b/base_link')})
    finally:
        executor.remove_node(probe)
        probe.destroy_node()
        fleet.destroy_node()


TWIN_CASES = {
    'plain': [], 'footprint': [('footprint_frame_id', 'base_footprint')],
    'prefix_tf_per_robot': [('tf_frame_prefix', 'site/~'), ('tf_topic', 'tf')],
    'odom_tf_off': [('enable_odom_tf', False)],
    'world_footprint': [('map', ROOM), ('footprint_frame_id', 'base_footprint')],
    'world_odom_tf_off': [('map', ROOM), ('enable_odom_tf', False)],
    'world_odom_tf_off_per_robot': [('map', ROOM), ('enable_odom_tf', False), ('tf_topic', 'tf')],
    'world_map_tf_off': [('map', ROOM), ('enable_map_tf', False)],
    'imu_world_per_robot': [('imu.rate', 100.0), ('map', ROOM), ('tf_topic', 'tf')],
    'long_labels': [('odom_frame_id', 'o' * 3000), ('left_wheel_joint', 'w' * 999)],
}


@pytest.mark.parametrize('case', sorted(TWIN_CASES))
def test_base_nodes_scalar_twin_writes_what_the_fleet_path_writes(context: Any,
                                                                  case: str) -> None:
    """
    ``NodeOutputs._publish_one`` (base_node's tick) and :meth:`NodeOutputs.publish` for N = 1.

    Two base_nodes of one configuration are handed the same 40 step outputs (non-finite and
    huge values among them, a recovery every 10 ticks, ground truth not finite now and then),
    one through the twin, one through the fleet's array path: every writer (odom,
    joint_states, ground_truth, tf, imu), every readers' rule and every layout the tests above
    check against rclpy write the same bytes in the same order. The writers are replaced by
    recorders and every writer is taken as read (the private hooks of the twin under test).
    """
    nodes = [BaseNode(context=context, namespace='/r9', parameter_overrides=[
        Parameter(name, value=value) for name, value in TWIN_CASES[case]]) for _ in range(2)]
    sent: List[List[Tuple[str, bytes]]] = [[], []]
    try:
        for j, node in enumerate(nodes):
            outputs = node.outputs
            for writers in ('_send_odom', '_send_joints', '_send_truth', '_send_tf',
                            '_send_imu'):
                if hasattr(outputs, writers):
                    setattr(outputs, writers, [
                        lambda data, w=writers, j=j: sent[j].append((w, data))
                        for _ in getattr(outputs, writers)])
            for read in ('_odom_read', '_joints_read', '_truth_wanted', '_imu_read',
                         '_tf_read'):
                getattr(outputs, read)[:] = True
        nodes[1].outputs._alone = False  # the fleet's path, N = 1
        rng = np.random.default_rng(30)
        m2o = None if nodes[0].world is None else np.array([[0.5, -0.2, 0.7]])
        odd = [0.3, float('nan'), float('inf'), 1e300]
        for k in range(40):
            now = 1_700_000_000 * NS_PER_S + k * 20_000_000 + (999_999_999 if k == 3 else 0)
            pose, true_pose = rng.normal(size=3), rng.normal(size=3)
            if k % 7 == 5:
                pose[k % 3] = odd[k % 4]
            if k % 9 == 4:
                true_pose[2] = float('nan')
            out = StepOutput(now * 1e-9, pose, float(rng.normal()), float(rng.normal()),
                             rng.normal(size=2), rng.normal(size=2), rng.normal(size=2),
                             true_pose, float(rng.normal()), float(rng.normal()), 0.0, 0.0)
            for node in nodes:
                node.outputs.publish(copy.deepcopy(out), now, k // 10, m2o)
        assert sent[0] == sent[1]
        kinds = {writer for writer, _ in sent[0]}
        assert {'_send_odom', '_send_joints', '_send_truth'} <= kinds, kinds
        assert ('_send_tf' in kinds) == (dict(TWIN_CASES[case]).get('enable_odom_tf', True)
                                         or m2o is not None)
    finally:
        for node in nodes:
            node.destroy_node()


@pytest.mark.parametrize('n, most', [(60, 2), (1000, 1), (20, 50)])
def test_beyond_asked_per_tick_each_robots_writers_are_asked_about_once_a_second(
        context: Any, n: int, most: int) -> None:
    """
    50 ticks at 50 Hz: up to ASKED_PER_TICK robots every tick, beyond that once or twice each.

    A count costs about 2 us a writer. Failed before: at least 50 robots were asked a tick
    whatever N (each of 60 robots about 42 times a second, each of 1000 every 0.4 s), as the
    docstring's "about once a second" did not say (bench/world.py, 1000 in the hall:
    0.30-0.34 ms of the tick's thread; 0.16 once a second).
    """
    from diffdrive_ros.nodes.outputs import ASKED_PER_TICK
    assert ASKED_PER_TICK == 50
    fleet = FleetNode(context=context, namespace='/asked', parameter_overrides=[
        Parameter('robots', value=[f'r{i}' for i in range(n)]),
        Parameter('publish_rate', value=50.0)])
    try:
        fleet._timer.cancel()
        asked = np.zeros(n, dtype=np.int64)
        outputs = fleet.outputs
        for i in range(n):
            def count(i: int = i) -> int:
                asked[i] += 1
                return 0
            outputs._counts[i] = (count, lambda: 0, lambda: 0)
        for _ in range(50):
            outputs.look_for_readers()
        assert asked.min() >= 1 and asked.max() <= most, (asked.min(), asked.max())
    finally:
        fleet.destroy_node()
