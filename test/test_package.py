"""
Packaging: ament_python layout, versions, and a colcon build as `ros2 run` would use it.

The colcon check builds the package with colcon (from PyPI) into a temporary folder (the
session's ``colcon_install`` fixture, see conftest) and checks the layout that ``ros2 run
diffdrive_ros <exe>`` and ``ros2 launch`` rely on (launch, urdf, rviz, config), then starts
the built ``base_node`` with ``AMENT_PREFIX_PATH`` set to the install prefix and waits for
odometry. The launch files themselves are checked in ``test_launch.py``.
"""

import configparser
import os
from pathlib import Path
import re
import signal
import subprocess
import sys
import xml.etree.ElementTree as ElementTree

from helpers import ros_env, spin_until
import pytest

REPO = Path(__file__).resolve().parents[1]


def _setup_py_text() -> str:
    return (REPO / 'setup.py').read_text()


def _console_scripts() -> list:
    return re.findall(r"'(\w+) = diffdrive_ros\.[\w.]+:\w+'", _setup_py_text())


def test_versions_agree() -> None:
    """setup.py, package.xml and diffdrive_ros.__version__ carry one version."""
    import diffdrive_ros

    xml_version = ElementTree.parse(REPO / 'package.xml').getroot().findtext('version')
    setup_version = re.search(r"version='([^']+)'", _setup_py_text()).group(1)
    assert xml_version == setup_version == diffdrive_ros.__version__


def test_package_xml_is_ament_python_format_3() -> None:
    """package.xml is format 3 with the ament_python build type and rclpy as a run depend."""
    root = ElementTree.parse(REPO / 'package.xml').getroot()
    assert root.get('format') == '3'
    assert root.findtext('name') == 'diffdrive_ros'
    assert root.find('export').findtext('build_type') == 'ament_python'
    run_depends = {e.text for e in root.findall('exec_depend')}
    assert {'rclpy', 'geometry_msgs', 'nav_msgs', 'sensor_msgs', 'std_srvs'} <= run_depends
    assert {'launch', 'launch_ros', 'robot_state_publisher', 'xacro', 'rviz2', 'tf2_msgs'} \
        <= run_depends  # what the launch files start, and /tf


def test_setup_cfg_puts_scripts_where_ros2_run_looks() -> None:
    """setup.cfg sends scripts to lib/diffdrive_ros, where ros2 run looks them up."""
    cfg = configparser.ConfigParser()
    cfg.read(REPO / 'setup.cfg')
    assert cfg['develop']['script_dir'] == '$base/lib/diffdrive_ros'
    assert cfg['install']['install_scripts'] == '$base/lib/diffdrive_ros'


def test_layout_files_exist() -> None:
    """The ament index marker, py.typed and the config folder are in the source tree."""
    assert (REPO / 'resource' / 'diffdrive_ros').is_file()
    assert (REPO / 'diffdrive_ros' / 'py.typed').is_file()
    assert list((REPO / 'config').glob('*.yaml')), 'no parameter files in config/'


@pytest.mark.slow
def test_colcon_layout(colcon_install: Path) -> None:
    """Colcon lays out every executable, the ament index marker, package.xml and configs."""
    lib = colcon_install / 'lib' / 'diffdrive_ros'
    for exe in _console_scripts():
        assert (lib / exe).is_file(), f'lib/diffdrive_ros/{exe} missing'
        assert os.access(lib / exe, os.X_OK)
    share = colcon_install / 'share'
    assert (share / 'ament_index' / 'resource_index' / 'packages' / 'diffdrive_ros').is_file()
    assert (share / 'diffdrive_ros' / 'package.xml').is_file()
    shipped = {p.name for p in (REPO / 'config').glob('*.yaml')}
    installed = {p.name for p in (share / 'diffdrive_ros' / 'config').glob('*.yaml')}
    assert shipped and shipped == installed
    for folder, pattern in (('launch', '*.launch.py'), ('urdf', '*.xacro'), ('rviz', '*.rviz')):
        shipped = {p.name for p in (REPO / folder).glob(pattern)}
        installed = {p.name for p in (share / 'diffdrive_ros' / folder).glob(pattern)}
        assert shipped and shipped == installed, folder
    assert (share / 'diffdrive_ros' / 'launch' / 'sim.launch.py').is_file()
    assert (share / 'diffdrive_ros' / 'urdf' / 'diffdrive.urdf.xacro').is_file()
    assert (share / 'diffdrive_ros' / 'rviz' / 'diffdrive.rviz').is_file()


@pytest.mark.slow
@pytest.mark.ros
def test_colcon_built_base_node_publishes_odometry(colcon_install: Path, context: object,
                                                   executor: object) -> None:
    """The built lib/diffdrive_ros/base_node starts from the install prefix and publishes odom."""
    import rclpy
    from nav_msgs.msg import Odometry

    env = ros_env()
    env['AMENT_PREFIX_PATH'] = os.pathsep.join([str(colcon_install), sys.prefix])
    site = next((colcon_install / 'lib').glob('python3*/site-packages'))
    env['PYTHONPATH'] = os.pathsep.join([str(site), env.get('PYTHONPATH', '')])
    probe = subprocess.run(
        [sys.executable, '-c', 'import diffdrive_ros, ament_index_python as a;'
         "print(diffdrive_ros.__file__); print(a.get_package_prefix('diffdrive_ros'))"],
        env=env, cwd=colcon_install, capture_output=True, text=True, timeout=60)
    assert probe.returncode == 0, probe.stderr
    module_file, prefix = probe.stdout.split()
    assert module_file.startswith(str(site)), 'the built copy was not the one imported'
    assert Path(prefix) == colcon_install

    node = rclpy.create_node('colcon_probe', context=context)
    got = []
    node.create_subscription(Odometry, 'odom', got.append, 10)
    executor.add_node(node)
    proc = subprocess.Popen([str(colcon_install / 'lib' / 'diffdrive_ros' / 'base_node')],
                            env=env, cwd=colcon_install, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert spin_until(executor, lambda: len(got) >= 3, timeout=30.0), \
            'no odometry from the colcon-built base_node'
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
        node.destroy_node()
    assert proc.returncode == 0, err
    assert 'Traceback' not in err
    assert got[-1].header.frame_id == 'odom'


def test_package_xml_declares_the_optional_engines_rosdep_can_install() -> None:
    """
    The numba of rosdep (python3-numba) is declared: colcon users get the compiled kernels.

    The package imports it only where it is there (core/jit.py) and runs on numpy without it;
    failed before: package.xml did not name it, so `rosdep install` left the fast engines out.
    """
    root = ElementTree.parse(REPO / 'package.xml').getroot()
    depends = {e.text for e in root.findall('exec_depend')}
    assert 'python3-numba' in depends
    jit = (REPO / 'diffdrive_ros' / 'core' / 'jit.py').read_text()
    assert 'import numba' in jit and 'except ImportError' in jit
