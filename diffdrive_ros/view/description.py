"""
The robot description for the viewer, and the wheels' transforms from ``joint_states`` (ROS-free).

robot_state_publisher is not on PyPI, so the view does its two jobs itself, for the viewer only:
it publishes the expanded ``urdf/diffdrive.urdf.xacro`` (with each robot's frame prefix, as
``sim.launch.py`` runs xacro) on ``<robot>/robot_description``, the fixed joints (the caster)
once on ``/tf_static``, and, for every ``joint_states`` message, the transform of each moving
joint (parent link -> wheel link: the joint origin, then the rotation by the joint's position
about its axis) on ``/tf``. With ``odom -> base_link`` from ``base_node``'s ``/tf``, the 3D panel
then has every link's frame and draws the model with its wheels turning.
"""

from dataclasses import dataclass
import math
import os
from pathlib import Path
import struct
import sys
from typing import Dict, List, Optional, Sequence, Tuple
import xml.etree.ElementTree as ElementTree

from diffdrive_ros.bag.cdr import FixedLayout
from diffdrive_ros.view.wire import stamp_fields

PACKAGE = 'diffdrive_ros'
XACRO = 'diffdrive.urdf.xacro'
TF_MESSAGE = 'tf2_msgs/msg/TFMessage'
STRING = 'std_msgs/msg/String'
Quaternion = Tuple[float, float, float, float]


class DescriptionError(ValueError):
    """The robot description cannot be found, expanded or read."""


def shipped_file(folder: str, name: str) -> Path:
    """
    Find a file the package ships: the source tree (editable install), then ``share/``.

    :param folder: ``urdf``, ``config`` or ``foxglove``.
    :param name: the file name.
    :raises DescriptionError: if no candidate holds it.
    """
    candidates = [Path(__file__).resolve().parents[2] / folder / name]
    for prefix in [sys.prefix] + os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            candidates.append(Path(prefix) / 'share' / PACKAGE / folder / name)
    for path in candidates:
        if path.is_file():
            return path
    raise DescriptionError(f'{folder}/{name} not found in '
                           + ', '.join(str(p.parent) for p in candidates))


def expand(prefix: str = '', params_file: Optional[str] = None) -> str:
    """
    Return the URDF text: the package's xacro expanded with ``prefix`` and ``params_file``.

    :param prefix: put before every link name (``r1/`` for the robot under ``/r1``).
    :param params_file: a ``base_node`` parameter file (wheel radius and separation, frames);
        None: the xacro's default, ``config/base.yaml``.
    :raises DescriptionError: if xacro is missing or the expansion fails.
    """
    try:
        import xacro
    except ImportError as err:
        raise DescriptionError('the robot description needs xacro (pip install xacro), '
                               'or run with --no-description') from err
    mappings = {'prefix': prefix}
    if params_file is not None:
        if not Path(params_file).is_file():
            raise DescriptionError(f'{params_file}: no such parameter file')
        mappings['params_file'] = str(Path(params_file).resolve())
    try:
        return xacro.process_file(str(shipped_file('urdf', XACRO)), mappings=mappings).toxml()
    except Exception as err:  # noqa: B902 (xacro raises XacroException, YAML and key errors)
        raise DescriptionError(f'{XACRO}: expansion failed: {err}') from err


@dataclass(frozen=True)
class Joint:
    """One joint of a URDF: its type, links, origin (xyz, rpy) and axis."""

    name: str
    type: str  # noqa: A003
    parent: str
    child: str
    xyz: Tuple[float, float, float]
    rpy: Tuple[float, float, float]
    axis: Tuple[float, float, float]


def _floats(text: Optional[str], default: Tuple[float, float, float]
            ) -> Tuple[float, float, float]:
    if not text:
        return default
    values = tuple(float(v) for v in text.split())
    if len(values) != 3:
        raise DescriptionError(f"'{text}': expected three numbers")
    return values  # type: ignore[return-value]


def parse_joints(urdf: str) -> List[Joint]:
    """
    Return the joints of a URDF text.

    :raises DescriptionError: if the text is not a URDF with well-formed joints.
    """
    try:
        root = ElementTree.fromstring(urdf)
    except ElementTree.ParseError as err:
        raise DescriptionError(f'robot description is not XML: {err}') from err
    joints = []
    for j in root.iter('joint'):
        parent, child = j.find('parent'), j.find('child')
        if parent is None or child is None:
            raise DescriptionError(f"joint '{j.get('name')}' lacks its parent or child link")
        origin, axis = j.find('origin'), j.find('axis')
        joints.append(Joint(
            j.get('name', ''), j.get('type', 'fixed'), parent.get('link', ''),
            child.get('link', ''),
            _floats(origin.get('xyz') if origin is not None else None, (0.0, 0.0, 0.0)),
            _floats(origin.get('rpy') if origin is not None else None, (0.0, 0.0, 0.0)),
            _floats(axis.get('xyz') if axis is not None else None, (1.0, 0.0, 0.0))))
    return joints


def rpy_quaternion(roll: float, pitch: float, yaw: float) -> Quaternion:
    """Return the quaternion (x, y, z, w) of fixed-axis roll, pitch, yaw (URDF's ``rpy``)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def axis_angle_quaternion(axis: Sequence[float], angle: float) -> Quaternion:
    """Return the quaternion (x, y, z, w) of a rotation by ``angle`` about ``axis``."""
    norm = math.sqrt(sum(a * a for a in axis)) or 1.0
    s = math.sin(angle / 2) / norm
    return (axis[0] * s, axis[1] * s, axis[2] * s, math.cos(angle / 2))


def multiply(a: Quaternion, b: Quaternion) -> Quaternion:
    """Return the Hamilton product ``a b`` of two quaternions (x, y, z, w): b, then a."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


MOVING = ('continuous', 'revolute')


class JointTransforms:
    """
    One robot's joint transforms as ``tf2_msgs/msg/TFMessage`` CDR, as robot_state_publisher.

    :param urdf: the robot's URDF text (links already prefixed).
    """

    def __init__(self, urdf: str) -> None:
        """Read the joints; lay out the two messages (fixed joints, moving joints)."""
        joints = parse_joints(urdf)
        self.fixed = [j for j in joints if j.type == 'fixed']
        self.moving = [j for j in joints if j.type in MOVING]
        self._fixed_layout = _layout(self.fixed)
        self._moving_layout = _layout(self.moving)
        # The moving message at angle 0, and where each call writes: the stamps, the rotations.
        self._moving_template = _encode(self._moving_layout, self.moving, 0,
                                        [0.0] * len(self.moving))
        leaves = self._moving_layout.leaves
        self._stamp_at = [leaves[f'transforms[{i}].header.stamp.sec'][0]
                          for i in range(len(self.moving))]
        self._rotation_at = [leaves[f'transforms[{i}].transform.rotation.x'][0]
                             for i in range(len(self.moving))]
        self._origins = [rpy_quaternion(*j.rpy) for j in self.moving]

    @property
    def joint_names(self) -> List[str]:
        """Return the moving joints' names, in message order."""
        return [j.name for j in self.moving]

    def static(self, stamp_ns: int) -> Optional[bytes]:
        """Return the fixed joints' transforms (for ``/tf_static``), or None if there are none."""
        if not self.fixed:
            return None
        return _encode(self._fixed_layout, self.fixed, stamp_ns, [0.0] * len(self.fixed))

    def moving_transforms(self, stamp_ns: int, positions: Dict[str, float]) -> Optional[bytes]:
        """
        Return the moving joints' transforms at ``positions`` (for ``/tf``), or None.

        :param stamp_ns: the ``joint_states`` stamp, ns.
        :param positions: joint name -> position, rad; a joint missing from it is left out of
            nothing: it is drawn at 0.
        """
        if not self.moving:
            return None
        out = bytearray(self._moving_template)  # one copy, then only the changing fields
        sec, nanosec = stamp_fields(stamp_ns)
        for j, origin, stamp_at, rotation_at in zip(self.moving, self._origins, self._stamp_at,
                                                    self._rotation_at):
            q = multiply(origin, axis_angle_quaternion(j.axis, positions.get(j.name, 0.0)))
            struct.pack_into('<iI', out, stamp_at, sec, nanosec)
            struct.pack_into('<4d', out, rotation_at, *q)
        return bytes(out)


def _layout(joints: Sequence[Joint]) -> FixedLayout:
    return FixedLayout(TF_MESSAGE, {'transforms': [
        {'header': {'frame_id': j.parent}, 'child_frame_id': j.child,
         'transform': {'rotation': {'w': 1.0}}} for j in joints]})


def _encode(layout: FixedLayout, joints: Sequence[Joint], stamp_ns: int,
            angles: Sequence[float]) -> bytes:
    columns = {}
    for i, (j, angle) in enumerate(zip(joints, angles)):
        q = rpy_quaternion(*j.rpy)
        if j.type in MOVING:
            q = multiply(q, axis_angle_quaternion(j.axis, angle))
        t = f'transforms[{i}].'
        columns[t + 'header.stamp.sec'], columns[t + 'header.stamp.nanosec'] = \
            stamp_fields(stamp_ns)
        for name, value in zip('xyz', j.xyz):
            columns[f'{t}transform.translation.{name}'] = value
        for name, value in zip('xyzw', q):
            columns[f'{t}transform.rotation.{name}'] = value
    return layout.encode_many(1, columns)[0].tobytes()


def string_message(text: str) -> bytes:
    """Return ``std_msgs/msg/String`` CDR holding ``text``."""
    return FixedLayout(STRING, {'data': text}).template
