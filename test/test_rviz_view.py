"""
``tools/rviz_view.py`` (the picture of docs/launch.md): URDF forward kinematics and drawing.

The forward kinematics is checked against closed forms (wheel centre at the base pose plus the
joint origin, rotated about the joint axis by the joint angle); ``draw`` runs on a bag that
``replay`` writes (``/tf`` and ``joint_states``, as a recorded run has them).
"""

import importlib.util
import math
from pathlib import Path
import subprocess
import sys

from diffdrive_ros.bag import BagWriter
from geometry_msgs.msg import Twist
from helpers import ros_env
import numpy as np
import pytest
from rclpy.serialization import serialize_message

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / 'tools' / 'rviz_view.py'
NS = 1_000_000_000


@pytest.fixture(scope='module')
def view() -> object:
    """Load tools/rviz_view.py as a module (it is a script, not part of the package)."""
    spec = importlib.util.spec_from_file_location('rviz_view', SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_forward_kinematics_of_the_wheels(view: object) -> None:
    """Wheel frame = base pose * (0, +-l/2, r) * rotation about +y by the joint angle."""
    robot = view.describe()
    x, y, yaw, q = 1.0, -2.0, 0.7, 1.3
    poses = view.link_transforms(robot, view._yaw_pose(x, y, yaw),
                                 {'left_wheel_joint': q, 'right_wheel_joint': -q})
    for link, side, angle in (('left_wheel_link', 1, q), ('right_wheel_link', -1, -q)):
        pose = poses[link]
        offset = np.array([0.0, side * 0.15, 0.05])
        rot = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0],
                        [0, 0, 1]])
        assert np.allclose(pose[:3, 3], [x, y, 0.0] + rot @ offset)
        spin = np.array([[math.cos(angle), 0, math.sin(angle)], [0, 1, 0],
                         [-math.sin(angle), 0, math.cos(angle)]])
        assert np.allclose(pose[:3, :3], rot @ spin)
    assert np.allclose(poses['caster_link'][:3, 3],
                       [x, y, 0] + np.array([[math.cos(yaw), -math.sin(yaw), 0],
                                             [math.sin(yaw), math.cos(yaw), 0],
                                             [0, 0, 1]]) @ [-0.175, 0, 0.025])


@pytest.mark.slow  # replay and matplotlib in subprocesses
def test_draw_a_replayed_run(tmp_path: Path, tf2_msgs: object) -> None:
    """Draw from replay's output (/tf, joint_states): a PNG, and a line saying what it drew."""
    with BagWriter(tmp_path / 'in') as bag:
        bag.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist')
        cmd = Twist()
        cmd.linear.x, cmd.angular.z = 0.3, 0.4
        for i in range(30):
            bag.write('/cmd_vel', serialize_message(cmd), 100 * NS + i * NS // 10)
    bin_dir = Path(sys.executable).parent
    subprocess.run([str(bin_dir / 'replay'), str(tmp_path / 'in'), '-o', str(tmp_path / 'out'),
                    '-q'], env=ros_env(), check=True, timeout=120)
    png = tmp_path / 'view.png'
    result = subprocess.run([sys.executable, str(SCRIPT), 'draw', str(tmp_path / 'out'),
                             '-o', str(png), '--snapshots', '4'], env=ros_env(),
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    ticks = int(result.stdout.split(' /tf ticks')[0].rsplit(' ', 1)[1])
    # base_link, the two wheels, the caster, the laser (base_scan) and the IMU (imu_link)
    assert '6 links' in result.stdout and '4 snapshots' in result.stdout and ticks > 100
