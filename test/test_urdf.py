"""
The robot description: ``urdf/diffdrive.urdf.xacro`` through xacro, parsed by urdf_parser_py.

Every check compares the URDF with what ``base_node`` itself declares and publishes when it is
started with the same parameter file: the wheel joints are the ``joint_states`` names, the
root link is the odometry's child frame (prefixed under a namespace as the node prefixes it),
wheel radius and separation are the node's ``wheel_radius`` and ``wheel_separation``, and the
wheel speeds that the node publishes, turned about the URDF's joint axes, roll the base at the
twist that ``odom`` reports (FK, eq. 1.5). The inertial is ``mass`` and ``inertia`` (eq. 2.3).
"""

from pathlib import Path
import subprocess
import sys
from typing import Any, Dict, List, Optional

from diffdrive_ros.nodes.base_node import BaseNode
from geometry_msgs.msg import Twist
from helpers import spin_until
from nav_msgs.msg import Odometry
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState
from urdf_parser_py.urdf import URDF
import xacro

REPO = Path(__file__).resolve().parents[1]
XACRO_FILE = REPO / 'urdf' / 'diffdrive.urdf.xacro'
NS = 1_000_000_000
pytestmark = pytest.mark.ros  # starts base_node in-process


def describe(**args: str) -> URDF:
    """Run xacro with ``args`` (as ``name:=value``) and parse the URDF."""
    doc = xacro.process_file(str(XACRO_FILE), mappings=dict(args))
    return URDF.from_xml_string(doc.toxml())


def _wheels(robot: URDF) -> List[Any]:
    return [j for j in robot.joints if j.type == 'continuous']


def _stamp(msg: Any) -> int:
    return msg.header.stamp.sec * NS + msg.header.stamp.nanosec


class LiveBase:
    """base_node started from a parameter file (as --params-file), with odom and joint_states."""

    def __init__(self, params_file: Path, namespace: Optional[str] = None) -> None:
        """Start the node on a context of its own; subscribe to its outputs."""
        args = ['--ros-args', '--params-file', str(params_file)]
        if namespace:
            args += ['-r', f'__ns:={namespace}']
        self.context = rclpy.Context()
        rclpy.init(args=args, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.node = BaseNode(context=self.context)
        self.io = rclpy.create_node('urdf_probe', context=self.context,
                                    namespace=namespace or '')
        self.odom: Dict[int, Odometry] = {}
        self.joints: Dict[int, JointState] = {}
        self.io.create_subscription(Odometry, 'odom',
                                    lambda m: self.odom.__setitem__(_stamp(m), m), 50)
        self.io.create_subscription(JointState, 'joint_states',
                                    lambda m: self.joints.__setitem__(_stamp(m), m), 50)
        self.cmd = self.io.create_publisher(Twist, 'cmd_vel', 10)
        for n in (self.node, self.io):
            self.executor.add_node(n)

    def drive(self, v: float, omega: float, ticks: int = 20) -> int:
        """Command (v, omega) until ``ticks`` stamps carry both odom and joint_states."""
        assert spin_until(self.executor, lambda: self.cmd.get_subscription_count() >= 1)
        msg = Twist()
        msg.linear.x, msg.angular.z = v, omega

        def enough() -> bool:
            self.cmd.publish(msg)
            return len(set(self.odom) & set(self.joints)) >= ticks
        assert spin_until(self.executor, enough, timeout=30.0), 'no odom / joint_states'
        return ticks

    def close(self) -> None:
        """Destroy the nodes and shut the context down."""
        self.executor.shutdown()
        self.io.destroy_node()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def live() -> Any:
    """Start LiveBases; close them afterwards."""
    bases: List[LiveBase] = []

    def make(params_file: Path, namespace: Optional[str] = None) -> LiveBase:
        bases.append(LiveBase(params_file, namespace))
        return bases[-1]
    yield make
    for base in bases:
        base.close()


@pytest.mark.parametrize('config, namespace, prefix', [
    ('base.yaml', None, ''),
    ('base.yaml', '/robot1', 'robot1/'),
    ('dynamic.yaml', None, ''),
    ('dynamic.yaml', '/fleet/r2', 'fleet/r2/'),
    ('demo.yaml', None, ''),  # parameters under base_node, not /**
])
def test_description_matches_what_the_node_declares_and_publishes(
        live: Any, config: str, namespace: Optional[str], prefix: str) -> None:
    """Joint names, axes, radius, separation, root frame, FK of the published wheel speeds."""
    params_file = REPO / 'config' / config
    robot = describe(params_file=str(params_file), prefix=prefix)
    base = live(params_file, namespace)
    declared = base.node.params
    base.drive(0.3, 0.6)

    stamp = max(set(base.odom) & set(base.joints))
    odom, joints = base.odom[stamp], base.joints[stamp]
    assert robot.get_root() == odom.child_frame_id == prefix + declared['base_frame_id']
    assert all(link.name.startswith(prefix) for link in robot.links)

    wheels = _wheels(robot)
    assert [j.name for j in wheels] == list(joints.name) \
        == [declared['left_wheel_joint'], declared['right_wheel_joint']]
    for j in wheels:
        assert j.parent == robot.get_root()
        assert j.axis == [0.0, 1.0, 0.0]
        assert robot.link_map[j.child].collision.geometry.radius == declared['wheel_radius']
        assert j.origin.xyz[2] == declared['wheel_radius']  # the wheel touches the ground
    left, right = (np.array(j.origin.xyz) for j in wheels)
    assert np.linalg.norm(left - right) == pytest.approx(declared['wheel_separation'])
    assert left[1] > 0 > right[1] and left[0] == right[0] == 0.0  # left on +y, axle at x = 0

    # Roll each wheel at its published speed about its URDF axis: the contact point moves
    # by omega_i * axis x (contact - centre) relative to the body, so the body moves the other
    # way. Their mean and difference are v and omega (eq. 1.5).
    radius = declared['wheel_radius']
    speeds = []
    for j, rate in zip(wheels, joints.velocity):
        contact = np.array([0.0, 0.0, -radius])
        speeds.append(-np.cross(rate * np.array(j.axis), contact)[0])
    v = (speeds[0] + speeds[1]) / 2
    omega = (speeds[1] - speeds[0]) / (left[1] - right[1])
    assert abs(odom.twist.twist.linear.x) > 0.01 and abs(odom.twist.twist.angular.z) > 0.01
    assert v == pytest.approx(odom.twist.twist.linear.x, rel=1e-9, abs=1e-12)
    assert omega == pytest.approx(odom.twist.twist.angular.z, rel=1e-9, abs=1e-12)

    inertial = robot.link_map[robot.get_root()].inertial
    assert inertial.mass == declared['mass']
    assert inertial.inertia.izz == declared['inertia']


def test_inertia_is_physically_valid() -> None:
    """Positive principal moments obeying the triangle inequality (eq. 2.3's J as izz)."""
    for mass, inertia in (('10', '0.5'), ('1', '0.001'), ('200', '40')):
        tensor = describe(mass=mass, inertia=inertia).link_map['base_link'].inertial.inertia
        ixx, iyy, izz = tensor.ixx, tensor.iyy, tensor.izz
        assert min(ixx, iyy, izz) > 0
        assert ixx + iyy >= izz and ixx + izz >= iyy and iyy + izz >= ixx


def test_arguments_override_the_parameter_file() -> None:
    """Each dimension and name argument wins over config/base.yaml; the caster touches ground."""
    robot = describe(wheel_radius='0.1', wheel_separation='0.5', mass='3', inertia='0.2',
                     left_wheel_joint='wl', right_wheel_joint='wr', base_frame_id='chassis',
                     caster_radius='0.04', base_length='0.6')
    assert [j.name for j in _wheels(robot)] == ['wl', 'wr']
    assert robot.get_root() == 'chassis'
    left, right = _wheels(robot)
    assert left.origin.xyz == [0.0, 0.25, 0.1] and right.origin.xyz == [0.0, -0.25, 0.1]
    assert robot.link_map[left.child].visual.geometry.radius == 0.1
    assert robot.link_map['chassis'].inertial.mass == 3.0
    (caster,) = [j for j in robot.joints if j.name == 'caster_joint']
    assert robot.link_map[caster.child].collision.geometry.radius == 0.04
    assert caster.origin.xyz[2] == 0.04 and caster.origin.xyz[0] == pytest.approx(-0.26)


def test_the_laser_link_is_where_the_nodes_put_base_scan() -> None:
    """scan.mount [x, y, yaw] and scan.frame_id give the fixed joint base -> laser, z = 0."""
    robot = describe(prefix='r1/', scan_mount='0.1 -0.05 0.5', scan_frame_id='laser')
    (joint,) = [j for j in robot.joints if j.name == 'scan_joint']
    assert (joint.parent, joint.child, joint.type) == ('r1/base_link', 'r1/laser', 'fixed')
    assert joint.origin.xyz == [0.1, -0.05, 0.0] and joint.origin.rpy == [0.0, 0.0, 0.5]
    (default,) = [j for j in describe().joints if j.name == 'scan_joint']
    assert default.child == 'base_scan' and default.origin.xyz == [0.0, 0.0, 0.0]


def test_base_footprint_is_the_root_only_with_footprint_frame_id(tmp_path: Path) -> None:
    """
    footprint_frame_id gives base_footprint -> base_link, fixed, identity; none: no such link.

    REP 105 as TurtleBot3 and nav2_loopback_sim lay it out (base_frame_id base_footprint in
    navigation2 nav2_loopback_sim/loopback_simulator.py; robot_base_frame base_footprint for
    AMCL in nav2_bringup params/nav2_params.yaml). From a parameter file as from an argument.
    """
    robot = describe(prefix='r1/', footprint_frame_id='base_footprint')
    assert robot.get_root() == 'r1/base_footprint'
    (joint,) = [j for j in robot.joints if j.name == 'footprint_joint']
    assert (joint.parent, joint.child, joint.type) == ('r1/base_footprint', 'r1/base_link',
                                                       'fixed')
    assert joint.origin.xyz == [0.0, 0.0, 0.0] and joint.origin.rpy == [0.0, 0.0, 0.0]
    params = tmp_path / 'nav2.yaml'
    params.write_text('base_node:\n  ros__parameters:\n    footprint_frame_id: base_footprint\n')
    assert describe(params_file=str(params)).get_root() == 'base_footprint'
    default = describe()
    assert default.get_root() == 'base_link'
    assert 'base_footprint' not in default.link_map


def test_the_imu_link_is_where_the_nodes_put_imu_link() -> None:
    """imu.mount and imu.frame_id give the fixed joint base -> imu, z = 0 (failed before: none)."""
    robot = describe(prefix='r1/', imu_mount='0.12 -0.05 0.4', imu_frame_id='gyro')
    (joint,) = [j for j in robot.joints if j.name == 'imu_joint']
    assert (joint.parent, joint.child, joint.type) == ('r1/base_link', 'r1/gyro', 'fixed')
    assert joint.origin.xyz == [0.12, -0.05, 0.0] and joint.origin.rpy == [0.0, 0.0, 0.4]
    (default,) = [j for j in describe().joints if j.name == 'imu_joint']
    assert default.child == 'imu_link' and default.origin.xyz == [0.0, 0.0, 0.0]


def test_xacro_command_line_as_the_launch_file_runs_it() -> None:
    """The xacro executable (what sim.launch.py's Command runs) gives the same description."""
    xacro_exe = Path(sys.executable).parent / 'xacro'
    out = subprocess.run([str(xacro_exe), str(XACRO_FILE), 'prefix:=robot1/'],
                         capture_output=True, text=True, timeout=60, check=True).stdout
    robot = URDF.from_xml_string(out)
    assert robot.get_root() == 'robot1/base_link'
    assert sorted(link.name for link in robot.links) == [
        'robot1/base_link', 'robot1/base_scan', 'robot1/caster_link', 'robot1/imu_link',
        'robot1/left_wheel_link', 'robot1/right_wheel_link']
    api = describe(prefix='robot1/')
    assert robot.to_xml_string() == api.to_xml_string()
