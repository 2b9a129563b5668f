"""
Check that the executables a launch file would start are installed, before it starts any.

launch resolves each executable only when it reaches that action: ``launch_ros``'s ``Node``
looks for ``<prefix>/lib/<package>/<executable>`` under the package's prefix in the ament
index, ``FindExecutable`` searches the ``PATH``. A missing one is an exception half-way, after
the nodes before it have started, and those keep running without a parent. The launch files
call :func:`require` first: nothing starts unless everything asked for is there, and a missing
one is one line naming it and the argument that turns it off.
"""

from dataclasses import dataclass
import os
from pathlib import Path
import shutil
from typing import List, Optional, Sequence

from ament_index_python.packages import get_package_prefix, PackageNotFoundError


@dataclass(frozen=True)
class Needed:
    """
    One executable a launch argument asks for.

    :param executable: its name; with ``share``, a file under the package's share folder
        (``launch/navigation_launch.py``), as ``IncludeLaunchDescription`` finds it.
    :param package: the package it is in, as ``Node(package=...)`` names it; None for one
        found on the ``PATH`` (``FindExecutable``).
    :param argument: the launch argument that asks for it (``description``); None when the
        launch file cannot run without it (nav2.launch.py and nav2_bringup).
    :param install: the Jazzy package that provides it.
    :param share: look in ``share/<package>/`` rather than ``lib/<package>/``.
    """

    executable: str
    package: Optional[str]
    argument: Optional[str]
    install: str
    share: bool = False


#: What ``description:=true`` starts: robot_state_publisher, fed by xacro's URDF.
DESCRIPTION = (
    Needed('robot_state_publisher', 'robot_state_publisher', 'description',
           'ros-jazzy-robot-state-publisher'),
    Needed('xacro', None, 'description', 'ros-jazzy-xacro'),
)
#: What ``rviz:=true`` starts.
RVIZ = (Needed('rviz2', 'rviz2', 'rviz', 'ros-jazzy-rviz2'),)
#: What nav2.launch.py includes from Nav2 whatever its arguments: nav2_bringup's navigation
#: launch, the controller it starts first, and the lifecycle manager that brings it up.
NAV2 = (
    Needed('launch/navigation_launch.py', 'nav2_bringup', None, 'ros-jazzy-nav2-bringup', True),
    Needed('controller_server', 'nav2_controller', None, 'ros-jazzy-navigation2'),
    Needed('lifecycle_manager', 'nav2_lifecycle_manager', None, 'ros-jazzy-navigation2'),
)
#: What ``localization:=amcl`` adds: nav2_bringup's localization launch, map_server and AMCL.
AMCL = (
    Needed('launch/localization_launch.py', 'nav2_bringup', 'localization',
           'ros-jazzy-nav2-bringup', True),
    Needed('map_server', 'nav2_map_server', 'localization', 'ros-jazzy-navigation2'),
    Needed('amcl', 'nav2_amcl', 'localization', 'ros-jazzy-navigation2'),
)
#: What ``ekf:=true`` starts: robot_localization's EKF on odom and imu.
EKF = (Needed('ekf_node', 'robot_localization', 'ekf', 'ros-jazzy-robot-localization'),)


#: For an argument that is not true/false: the value that asks for a package and one without.
LAUNCH_VALUES = {'localization': ('amcl', 'sim')}


class MissingExecutable(RuntimeError):
    """An executable the launch arguments ask for is not installed; nothing was started."""


def package_executable(package: str, executable: str) -> Optional[Path]:
    """
    Find ``executable`` of ``package`` as ``launch_ros`` does, or return None.

    :param package: the package name, looked up in the ament index (``AMENT_PREFIX_PATH``).
    :param executable: the file under ``<prefix>/lib/<package>/``.
    """
    try:
        prefix = get_package_prefix(package)
    except (PackageNotFoundError, ValueError):
        return None
    path = Path(prefix) / 'lib' / package / executable
    return path if path.is_file() and os.access(path, os.X_OK) else None


def package_share_file(package: str, name: str) -> Optional[Path]:
    """
    Find the file ``name`` under ``package``'s share folder (ament index), or return None.

    :param package: the package name, looked up in the ament index (``AMENT_PREFIX_PATH``).
    :param name: the path under ``share/<package>/``, e.g. ``launch/navigation_launch.py``.
    """
    try:
        prefix = get_package_prefix(package)
    except (PackageNotFoundError, ValueError):
        return None
    path = Path(prefix) / 'share' / package / name
    return path if path.is_file() else None


def find(needed: Needed) -> Optional[str]:
    """Return where ``needed`` is (its package's lib folder, or the ``PATH``), or None."""
    if needed.package is None:
        return shutil.which(needed.executable)
    if needed.share:
        path = package_share_file(needed.package, needed.executable)
        return None if path is None else str(path)
    path = package_executable(needed.package, needed.executable)
    return None if path is None else str(path)


def require(launch_file: str, needed: Sequence[Needed]) -> None:
    """
    Raise unless every executable in ``needed`` is installed.

    :param launch_file: the launch file's name, for the message.
    :param needed: what the given arguments ask for.
    :raises MissingExecutable: one line naming each missing executable, the package that
        provides it and the argument that does without it (``description:=false``).
    """
    missing: List[Needed] = [n for n in needed if find(n) is None]
    if not missing:
        return
    parts = []
    for n in missing:
        if n.package is None:
            what, where = n.executable, 'on the PATH'
        elif n.share:
            what = n.package
            where = f'at share/{n.package}/{n.executable} under AMENT_PREFIX_PATH'
        else:
            what, where = n.executable, f'in lib/{n.package}/ under AMENT_PREFIX_PATH'
        if n.argument is None:
            parts.append(f'{what} is not installed (not found {where}), which '
                         f'{launch_file} needs: install {n.install}')
        else:
            value = LAUNCH_VALUES.get(n.argument, ('true', 'false'))
            parts.append(f'{what} is not installed (not found {where}), which '
                         f'{n.argument}:={value[0]} needs: install {n.install} or launch with '
                         f'{n.argument}:={value[1]}')
    raise MissingExecutable(f'{launch_file}: nothing started: ' + '; '.join(parts))
