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

    :param executable: its name.
    :param package: the package it is in, as ``Node(package=...)`` names it; None for one
        found on the ``PATH`` (``FindExecutable``).
    :param argument: the launch argument that asks for it (``description``).
    :param install: the Jazzy package that provides it.
    """

    executable: str
    package: Optional[str]
    argument: str
    install: str


#: What ``description:=true`` starts: robot_state_publisher, fed by xacro's URDF.
DESCRIPTION = (
    Needed('robot_state_publisher', 'robot_state_publisher', 'description',
           'ros-jazzy-robot-state-publisher'),
    Needed('xacro', None, 'description', 'ros-jazzy-xacro'),
)
#: What ``rviz:=true`` starts.
RVIZ = (Needed('rviz2', 'rviz2', 'rviz', 'ros-jazzy-rviz2'),)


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


def find(needed: Needed) -> Optional[str]:
    """Return where ``needed`` is (its package's lib folder, or the ``PATH``), or None."""
    if needed.package is None:
        return shutil.which(needed.executable)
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
        where = ('on the PATH' if n.package is None
                 else f'in lib/{n.package}/ under AMENT_PREFIX_PATH')
        parts.append(f'{n.executable} is not installed (not found {where}), which '
                     f'{n.argument}:=true '
                     f'needs: install {n.install} or launch with {n.argument}:=false')
    raise MissingExecutable(f'{launch_file}: nothing started: ' + '; '.join(parts))
