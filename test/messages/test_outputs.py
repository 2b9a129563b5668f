"""Tests of outputs.py: the base's messages as CDR records, for many ticks or many robots."""

from typing import Any

from diffdrive_ros.messages.outputs import EncodedRecords, FleetEncoder, MessageEncoder
from diffdrive_ros.params.base import BASE_PARAMS
from diffdrive_ros.params.spec import resolve
import numpy as np
import pytest
from rosbags.typesys import get_typestore, Stores


def test_encoded_records_equal_encode_many() -> None:
    """The on-demand odometry records are encode_many's bytes, also into a strided view."""
    encoder = MessageEncoder(resolve(BASE_PARAMS, {}))
    n = 50
    rng = np.random.default_rng(2)
    stamps = 1_700_000_000 * 10**9 + np.arange(n, dtype=np.int64) * 20_000_001
    pose, v, w = rng.normal(size=(n, 3)), rng.normal(size=n), rng.normal(size=n)
    eager = encoder.odometry(stamps, pose, v, w)
    lazy = encoder.odometry(stamps, pose, v, w, lazy=True)
    assert isinstance(lazy, EncodedRecords) and lazy.shape == eager.shape
    assert np.array_equal(lazy.array(), eager)
    wide = np.zeros((20, eager.shape[1] + 13), dtype=np.uint8)
    lazy.fill(slice(10, 30), wide[:, 5:5 + eager.shape[1]])
    assert np.array_equal(wide[:, 5:5 + eager.shape[1]], eager[10:30])
    assert not wide[:, :5].any() and not wide[:, 5 + eager.shape[1]:].any()


def test_fleet_records_equal_each_robot_encoded_alone() -> None:
    """Robot i's message in the fleet buffer is the one-base encoder's, names of any length."""
    params = resolve(BASE_PARAMS, {})
    names = ['/a', '/robot9', '/robot10', '/site1/robot100']
    fleet = FleetEncoder(params, names)
    rng = np.random.default_rng(4)
    pose, v, w = rng.normal(size=(4, 3)), rng.normal(size=4), rng.normal(size=4)
    angles, speeds, efforts = (rng.normal(size=(4, 2)) for _ in range(3))
    stamp = 1_700_000_123_456_789_012
    odom = fleet.split(fleet.odom, fleet.odometry(stamp, pose, v, w))
    truth = fleet.split(fleet.truth, fleet.odometry(stamp, pose, v, w, truth=True))
    joints = fleet.split(fleet.joints, fleet.joint_states(stamp, angles, speeds, efforts))
    assert fleet.pick(fleet.odom, fleet.odometry(stamp, pose, v, w), [3, 1]) == [odom[3], odom[1]]
    for i, ns in enumerate(names):
        one = MessageEncoder(params, ns)
        stamps = np.array([stamp])
        assert odom[i] == one.odometry(stamps, pose[i:i + 1], v[i:i + 1], w[i:i + 1]).tobytes()
        assert truth[i] == one.odometry(stamps, pose[i:i + 1], v[i:i + 1], w[i:i + 1],
                                        truth=True).tobytes()
        assert joints[i] == one.joint_states(stamps, angles[i:i + 1], speeds[i:i + 1],
                                             efforts[i:i + 1]).tobytes()
        # a tree per robot (tf_topic: tf): robot i's TFMessage is the one base's
        assert fleet.split(fleet.robot_tf, fleet.robot_transforms(stamp, pose))[i] \
            == one.transforms(stamps, pose[i:i + 1]).tobytes()
    # tf2_msgs is not installed here: rosbags' Jazzy type store decodes it
    tf = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(
        fleet.transforms(stamp, pose), 'tf2_msgs/msg/TFMessage').transforms
    assert [t.child_frame_id for t in tf] == ['a/base_link', 'robot9/base_link',
                                              'robot10/base_link', 'site1/robot100/base_link']
    assert [t.header.frame_id for t in tf][3] == 'site1/robot100/odom'
    np.testing.assert_array_equal([t.transform.translation.x for t in tf], pose[:, 0])
    assert {t.header.stamp.nanosec for t in tf} == {stamp % 10**9}
    np.testing.assert_allclose([t.transform.rotation.z for t in tf],
                               np.sin(pose[:, 2] / 2), rtol=0, atol=0)


def test_with_a_map_frame_tf_carries_map_to_odom_and_truth_is_in_map() -> None:
    """Fleet and one-base encoders: map -> odom after each odom -> base; ground truth in map."""
    from diffdrive_ros.core.world import ScanConfig
    from diffdrive_ros.messages.outputs import ScanEncoder

    store = get_typestore(Stores.ROS2_JAZZY)
    params = resolve(BASE_PARAMS, {})
    names = ['/a', '/robot10']
    fleet = FleetEncoder(params, names, 'map')
    pose = np.array([[1.0, 2.0, 0.5], [3.0, 4.0, -0.5]])
    m2o = np.array([[0.1, 0.2, 0.3], [-0.1, -0.2, -0.3]])
    tf = store.deserialize_cdr(fleet.transforms(7, pose, m2o), 'tf2_msgs/msg/TFMessage')
    assert [(t.header.frame_id, t.child_frame_id) for t in tf.transforms] == [
        ('a/odom', 'a/base_link'), ('map', 'a/odom'),
        ('robot10/odom', 'robot10/base_link'), ('map', 'robot10/odom')]
    assert [t.transform.translation.x for t in tf.transforms] == [1.0, 0.1, 3.0, -0.1]
    each = fleet.split(fleet.robot_tf, fleet.robot_transforms(7, pose, m2o))
    second = store.deserialize_cdr(each[1], 'tf2_msgs/msg/TFMessage').transforms
    assert [t.transform.translation.y for t in second] == [4.0, -0.2]
    truth = fleet.split(fleet.truth, fleet.odometry(7, pose, np.zeros(2), np.zeros(2), True))
    assert store.deserialize_cdr(truth[0], 'nav_msgs/msg/Odometry').header.frame_id == 'map'
    one = MessageEncoder(params, '/a', 'map')
    rec = one.transforms(np.array([7]), pose[:1], map_to_odom=m2o[:1])
    assert rec[0].tobytes() == store.serialize_cdr(
        store.deserialize_cdr(each[0], 'tf2_msgs/msg/TFMessage'), 'tf2_msgs/msg/TFMessage')
    scans = ScanEncoder(['a/base_scan'], ScanConfig(angle_min=-0.5, angle_max=0.5,
                                                    angle_increment=0.5, rate=5.0))
    (msg,) = scans.encode(3_000_000_001, np.array([[1.0, np.inf, 2.5]]))
    scan = store.deserialize_cdr(msg, 'sensor_msgs/msg/LaserScan')
    assert scan.header.frame_id == 'a/base_scan' and scan.header.stamp.sec == 3
    assert list(scan.ranges) == [1.0, np.inf, 2.5] and scan.angle_max == 0.5
    assert scan.scan_time == np.float32(0.2) and len(scan.intensities) == 0


def test_footprint_and_amcl_owned_map_to_odom_in_every_layout() -> None:
    """
    footprint_frame_id and enable_map_tf: false in the one tree, per robot, a fleet subset, replay.

    odom -> base_footprint (nav2_loopback_sim/loopback_simulator.py's layout), no map -> odom
    (nav2_amcl src/amcl_node.cpp broadcasts it), odometry's child base_footprint, truth in map.
    """
    store = get_typestore(Stores.ROS2_JAZZY)
    params = resolve(BASE_PARAMS, {'footprint_frame_id': 'base_footprint'})
    fleet = FleetEncoder(params, ['/a', '/robot10'], 'map', map_tf=False)
    pose = np.array([[1.0, 2.0, 0.5], [3.0, 4.0, -0.5]])
    m2o = np.array([[0.1, 0.2, 0.3], [-0.1, -0.2, -0.3]])

    def pairs(data: bytes) -> list:
        msg = store.deserialize_cdr(data, 'tf2_msgs/msg/TFMessage')
        return [(t.header.frame_id, t.child_frame_id, t.transform.translation.x)
                for t in msg.transforms]
    assert pairs(fleet.transforms(7, pose, m2o)) == [('a/odom', 'a/base_footprint', 1.0),
                                                     ('robot10/odom', 'robot10/base_footprint',
                                                      3.0)]
    each = fleet.split(fleet.robot_tf, fleet.robot_transforms(7, pose, m2o))
    assert pairs(each[1]) == [('robot10/odom', 'robot10/base_footprint', 3.0)]
    assert pairs(fleet.transforms_of([1], 7, pose, m2o)) == pairs(each[1])
    odom = fleet.split(fleet.odom, fleet.odometry(7, pose, np.zeros(2), np.zeros(2)))
    truth = fleet.split(fleet.truth, fleet.odometry(7, pose, np.zeros(2), np.zeros(2), True))
    o = store.deserialize_cdr(odom[0], 'nav_msgs/msg/Odometry')
    t = store.deserialize_cdr(truth[0], 'nav_msgs/msg/Odometry')
    assert (o.header.frame_id, o.child_frame_id) == ('a/odom', 'a/base_footprint')
    assert (t.header.frame_id, t.child_frame_id) == ('map', 'a/base_footprint')
    one = MessageEncoder(params, '/a', 'map', map_tf=False)
    rec = one.transforms(np.array([7]), pose[:1], map_to_odom=m2o[:1])
    assert pairs(rec[0].tobytes()) == pairs(each[0]) == [('a/odom', 'a/base_footprint', 1.0)]


def test_a_fleet_lays_each_message_out_once_per_shape_of_its_labels(monkeypatch) -> None:
    """
    300 robots with names of three lengths: a few dozen layouts built, not four per robot.

    Each robot's messages keep the one-base encoder's bytes (with and without a map frame).
    """
    from diffdrive_ros.bag import cdr

    built = []
    original = cdr.FixedLayout.__init__

    def counted(self, *args, **kwargs) -> None:
        built.append(1)
        original(self, *args, **kwargs)

    monkeypatch.setattr(cdr.FixedLayout, '__init__', counted)
    params = resolve(BASE_PARAMS, {})
    names = [f'/site/robot{i}' for i in range(1, 301)]
    rng = np.random.default_rng(5)
    pose, m2o, v, w = rng.normal(size=(300, 3)), rng.normal(size=(300, 3)), *rng.normal(
        size=(2, 300))
    angles, speeds, efforts = (rng.normal(size=(300, 2)) for _ in range(3))
    for map_frame in (None, 'map'):
        built.clear()
        fleet = FleetEncoder(params, names, map_frame)
        assert len(built) < 40, f'{len(built)} layouts built for 300 robots'
        odom = fleet.split(fleet.odom, fleet.odometry(5, pose, v, w))
        truth = fleet.split(fleet.truth, fleet.odometry(5, pose, v, w, truth=True))
        joints = fleet.split(fleet.joints, fleet.joint_states(5, angles, speeds, efforts))
        tf = fleet.split(fleet.robot_tf, fleet.robot_transforms(5, pose, m2o))
        for i in (0, 8, 9, 98, 99, 150, 299):
            one, at = MessageEncoder(params, names[i], map_frame), slice(i, i + 1)
            stamps = np.array([5])
            assert odom[i] == one.odometry(stamps, pose[at], v[at], w[at]).tobytes()
            assert truth[i] == one.odometry(stamps, pose[at], v[at], w[at], truth=True).tobytes()
            assert joints[i] == one.joint_states(stamps, angles[at], speeds[at],
                                                 efforts[at]).tobytes()
            assert tf[i] == one.transforms(stamps, pose[at],
                                           map_to_odom=m2o[at]).tobytes()


def test_scan_encoder_writes_the_robots_scanned_only_as_the_fleets_messages() -> None:
    """
    A staggered tick's scans: the messages of the robots given, in order, as rosbags reads them.

    Names of different lengths (``r9``, ``r10``), runs of consecutive robots and a wrap: each
    message equals that robot's in the encoding of the whole fleet, and deserializes to its
    frame, stamp and float32 ranges. Failed before: the encoder wrote every robot's scan.
    """
    from diffdrive_ros.core.world import ScanConfig
    from diffdrive_ros.messages.outputs import ScanEncoder

    store = get_typestore(Stores.ROS2_JAZZY)
    frames = [f'r{i}/base_scan' for i in range(14)]
    scans = ScanEncoder(frames, ScanConfig(angle_increment=0.1, angle_max=3.0))
    ranges = np.random.default_rng(3).uniform(0.05, 12.0, (14, 62))
    ranges[2, 5] = np.inf
    whole = scans.encode(1_700_000_000_123_456_789, ranges)
    for robots in ([0], [8, 9, 10, 11], [0, 1, 12, 13], [3, 7, 13]):
        got = scans.encode(1_700_000_000_123_456_789, ranges[robots], robots)
        assert got == [whole[i] for i in robots]
        for i, data in zip(robots, got):
            msg = store.deserialize_cdr(data, 'sensor_msgs/msg/LaserScan')
            assert msg.header.frame_id == frames[i]
            assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1_700_000_000, 123456789)
            np.testing.assert_array_equal(msg.ranges, ranges[i].astype(np.float32))
    assert scans.encode(0, ranges[:0], []) == []


def test_the_scalar_path_of_one_robot_is_the_fleet_paths_bytes() -> None:
    """
    The N = 1 twins of FleetEncoder (``*_one``, :class:`OnePacker`) give the array path's bytes.

    Every layout (odom, truth, joints, the one tree and a tree per robot, with and without a
    world, map -> odom ours or AMCL's, odom -> base ours or an EKF's), labels of odd lengths,
    random values and stamps up to and beyond int32 seconds (both paths then refuse alike).
    """
    rng = np.random.default_rng(30)
    layouts = [({}, '/r0'), ({'footprint_frame_id': 'base_footprint'}, '/'),
               ({'tf_frame_prefix': 'site/~', 'left_wheel_joint': 'l'}, '/a/bc')]
    checked = 0
    for overrides, namespace in layouts:
        params = resolve(BASE_PARAMS, overrides)
        for map_frame, map_tf in ((None, True), ('map', True), ('map', False)):
            enc = FleetEncoder(params, [namespace], map_frame, map_tf)
            for k in range(60):
                now = int(rng.integers(0, 2**31 * 10**9 if k % 10 else 2**63 - 1))
                pose, m2o = rng.normal(size=(2, 1, 3)) * 10.0 ** rng.integers(-3, 8)
                v, w = rng.normal(size=(2, 1))
                wheels = rng.normal(size=(3, 1, 2))

                def both(fleet: Any, one: Any) -> None:
                    try:
                        expected = fleet()
                    except (OverflowError, ValueError) as err:  # numpy's, as struct's
                        expected = type(err)
                    try:
                        got = one()
                    except (OverflowError, ValueError) as err:
                        got = type(err)
                    assert got == expected, (now, pose, k)
                both(lambda: enc.pick(enc.odom, enc.odometry(now, pose, v, w), [0])[0],
                     lambda: enc.odometry_one(now, pose[0].tolist(), float(v[0]), float(w[0])))
                both(lambda: enc.pick(enc.truth, enc.odometry(now, pose, v, w, truth=True),
                                      [0])[0],
                     lambda: enc.odometry_one(now, pose[0].tolist(), float(v[0]), float(w[0]),
                                              truth=True))
                both(lambda: enc.pick(enc.joints, enc.joint_states(now, *wheels), [0])[0],
                     lambda: enc.joint_states_one(now, *(a[0].tolist() for a in wheels)))
                for odom in (True, False) if enc.map_to_odom else (True,):
                    layout = enc.robot_tf if odom else enc.robot_map_tf
                    both(lambda: enc.transforms(now, pose, m2o, odom),
                         lambda: enc.transforms_one(now, pose[0].tolist(), m2o[0].tolist(),
                                                    odom))
                    both(lambda: enc.pick(layout, enc.robot_transforms(now, pose, m2o, odom),
                                          [0])[0],
                         lambda: enc.transforms_one(now, pose[0].tolist(), m2o[0].tolist(),
                                                    odom, per_robot=True))
                checked += 1
    assert checked == 3 * 3 * 60


@pytest.mark.parametrize('world', [None, 'map'])
def test_the_scalar_path_gives_the_fleet_paths_bytes_for_non_finite_and_huge_values(
        world: Any) -> None:
    """
    NaN, +-inf and huge values, in every field the twins write, give the array path's bytes.

    A yaw of +-inf has no sine (``math.sin`` raises where ``np.sin`` gives NaN): the twin must
    still give the NaN quaternion the fleet path writes, not raise.
    """
    params = resolve(BASE_PARAMS, {'footprint_frame_id': 'base_footprint'})
    enc = FleetEncoder(params, ['/r0'], world)
    values = [0.0, -0.0, float('nan'), float('inf'), -float('inf'), 1e308, -5e-324]
    now = 1_700_000_000 * 10**9 + 999_999_999
    for a in values:
        for b in values:
            pose, m2o = np.array([[a, b, b]]), np.array([[b, a, a]])
            one, w = pose[0].tolist(), [a, b]
            wheels = np.array([w])
            with np.errstate(invalid='ignore'):
                assert enc.odometry_one(now, one, a, b) == \
                    enc.odometry(now, pose, np.array([a]), np.array([b])).tobytes()
                assert enc.odometry_one(now, one, a, b, truth=True) == enc.odometry(
                    now, pose, np.array([a]), np.array([b]), truth=True).tobytes()
                assert enc.joint_states_one(now, w, w, w) == \
                    enc.joint_states(now, wheels, wheels, wheels).tobytes()
                for odom in (True, False) if world else (True,):
                    assert enc.transforms_one(now, one, m2o[0].tolist(), odom) == \
                        enc.transforms(now, pose, m2o, odom), (a, b, odom)
                    assert enc.transforms_one(now, one, m2o[0].tolist(), odom,
                                              per_robot=True) == \
                        enc.robot_transforms(now, pose, m2o, odom).tobytes(), (a, b, odom)


def test_the_scalar_path_refuses_a_fleet_of_more_than_one() -> None:
    """``*_one`` on a fleet's encoder is a ValueError naming N, not N messages of one pose."""
    enc = FleetEncoder(resolve(BASE_PARAMS, {}), ['/a', '/b'], 'map')
    for call in (lambda: enc.odometry_one(0, [0.0, 0.0, 0.0], 0.0, 0.0),
                 lambda: enc.odometry_one(0, [0.0, 0.0, float('inf')], 0.0, 0.0, truth=True),
                 lambda: enc.joint_states_one(0, [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]),
                 lambda: enc.transforms_one(0, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]),
                 lambda: enc.transforms_one(0, [0.0, 0.0, 0.0], [0.0, 0.0, float('inf')],
                                            odom=False, per_robot=True)):
        with pytest.raises(ValueError, match='2 robots, the scalar path is N = 1'):
            call()
