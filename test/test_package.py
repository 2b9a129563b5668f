"""
Packaging: ament_python layout, versions, and a colcon build as `ros2 run` would use it.

The colcon check builds the package with colcon (from PyPI) into a temporary folder and checks
the layout that ``ros2 run diffdrive_ros <exe>`` relies on, then starts the built ``base_node``
with ``AMENT_PREFIX_PATH`` set to the install prefix and waits for odometry.
"""

import configparser
import os
from pathlib import Path
import re
import shutil
import signal
import subprocess
import sys
import xml.etree.ElementTree as ElementTree

from helpers import ros_env, spin_until
import pytest

REPO = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent


def _setup_py_text() -> str:
    return (REPO / 'setup.py').read_text()


def _console_scripts() -> list:
    return re.findall(r"'(\w+) = diffdrive_ros\.[\w.]+:main'", _setup_py_text())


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


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Build the package with colcon into a temporary folder; return the install prefix."""
    colcon = VENV_BIN / 'colcon'
    if not colcon.exists():
        pytest.fail(f'colcon is not installed in {VENV_BIN}: run make venv')
    work = tmp_path_factory.mktemp('colcon')
    src = work / 'src' / 'diffdrive_ros'
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(
        '.venv', '.git', 'out', 'build', 'install', 'log', '*.egg-info', '__pycache__',
        '.pytest_cache', '.hypothesis'))
    result = subprocess.run(
        [str(colcon), '--log-base', str(work / 'log'), 'build',
         '--base-paths', str(work / 'src'),
         '--build-base', str(work / 'build'), '--install-base', str(work / 'install')],
        cwd=work, env=ros_env(), capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    return work / 'install' / 'diffdrive_ros'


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
    assert (share / 'diffdrive_ros' / 'launch' / 'sim.launch.py').is_file()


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


def test_launch_file_names_shipped_executables_and_configs() -> None:
    """The launch file compiles and only names executables and configs that exist."""
    source = (REPO / 'launch' / 'sim.launch.py').read_text()
    compile(source, 'sim.launch.py', 'exec')
    for exe in re.findall(r"executable='(\w+)'", source):
        assert exe in _console_scripts()
    for cfg in re.findall(r"'(\w+\.yaml)'", source):
        assert (REPO / 'config' / cfg).is_file(), cfg
