"""
Frame ids, joint names and covariances of the base's outputs, shared by the node and replay.

``base_node`` (live) and ``replay`` (offline) must label their messages identically, so both
take them from :class:`OutputFrames`. This module imports nothing from ROS.
"""

from dataclasses import dataclass
from typing import Any, List, Mapping, Optional, Sequence, Tuple


#: The map frame of a world: one for a base or a whole fleet, never prefixed (REP 105).
MAP_FRAME = 'map'


def sensor_frame(params: Mapping[str, Any], namespace: str, name: str, default: str) -> str:
    """
    Return a sensor's frame: ``<name>.frame_id`` (or ``default``), prefixed like ``base_link``.

    :param params: the node's parameter values.
    :param namespace: the robot's namespace, which the prefix falls back to.
    :param name: the sensor's parameter prefix (``scan``, ``imu``).
    :param default: its frame when the parameter is not among ``params``.
    """
    prefix = resolve_frame_prefix(params['tf_frame_prefix'], namespace,
                                  params['tf_frame_prefix_enable'])
    return prefix + params.get(f'{name}.frame_id', default)


def scan_frame(params: Mapping[str, Any], namespace: str = '/') -> str:
    """Return the frame of a robot's LaserScan (``scan.frame_id``, default ``base_scan``)."""
    return sensor_frame(params, namespace, 'scan', 'base_scan')


def imu_frame(params: Mapping[str, Any], namespace: str = '/') -> str:
    """Return the frame of a robot's Imu (``imu.frame_id``, default ``imu_link``)."""
    return sensor_frame(params, namespace, 'imu', 'imu_link')


def frame_problem(params: Mapping[str, Any], namespace: str = '/',
                  sensors: Sequence[str] = ()) -> Optional[Tuple[str, str]]:
    """
    Return ``(parameter, reason)`` if the output frames cannot form a tree, else None.

    tf2 drops every transform whose frame ids are empty (TF_NO_FRAME_ID, TF_NO_CHILD_FRAME_ID)
    or equal (TF_SELF_TRANSFORM), and says so in every listener at every tick: the odometry,
    body and footprint frames must be given and distinct, and so must each sensor's frame
    from the body's.

    :param params: the node's parameter values.
    :param namespace: a robot's namespace (the prefix falls back to it).
    :param sensors: the sensors on (``'imu'``, ``'scan'``): their ``<sensor>.frame_id``.
    """
    names = ['odom_frame_id', 'base_frame_id'] + (
        ['footprint_frame_id'] if params.get('footprint_frame_id') else [])
    names += [f'{sensor}.frame_id' for sensor in sensors]
    for name in names:
        if not str(params.get(name, 'x')).strip('/'):
            return name, 'must name a frame (tf2 drops a transform with an empty frame id)'
    frames = OutputFrames.from_params(params, namespace)
    ours = {'odom_frame_id': frames.odom_frame, 'base_frame_id': frames.base_frame,
            'footprint_frame_id': frames.footprint_frame,
            'imu.frame_id': imu_frame(params, namespace) if 'imu' in sensors else '',
            'scan.frame_id': scan_frame(params, namespace) if 'scan' in sensors else ''}
    seen: dict = {}
    for name in names:
        if ours[name] in seen:
            return name, (f'is the frame of {seen[ours[name]]} too ({ours[name]!r}): tf2 '
                          'drops a transform from a frame to itself')
        seen[ours[name]] = name
    return None


def resolve_frame_prefix(tf_frame_prefix: str, namespace: str, enable: bool = True) -> str:
    """
    Resolve the prefix for frame ids as diff_drive_controller (Jazzy) does.

    Disabled: no prefix. Enabled: ``tf_frame_prefix``, or the node namespace when it is empty;
    a ``~`` in it stands for the namespace; the result never starts with ``/`` and ends with
    ``/`` unless it is empty. So namespace ``/robot1`` gives ``robot1/`` and ``/`` gives ``''``.

    :param tf_frame_prefix: the parameter value.
    :param namespace: the node's namespace (``Node.get_namespace()``).
    :param enable: the ``tf_frame_prefix_enable`` parameter.
    :returns: the prefix to put before ``odom_frame_id`` and ``base_frame_id``.
    """
    if not enable:
        return ''
    prefix = tf_frame_prefix or namespace
    prefix = prefix.replace('~', namespace.strip('/'))
    prefix = prefix.strip('/')
    return prefix + '/' if prefix else ''


def push_namespace(current: str, namespace: str) -> str:
    """
    Return the namespace launch_ros's ``PushRosNamespace(namespace)`` gives in ``current``.

    A relative ``namespace`` is appended to ``current``, an absolute one replaces it; trailing
    slashes go; the root is ``/``. Launch files use it with :func:`resolve_frame_prefix` to
    prefix frames as the nodes they start will.

    :param current: the enclosing namespace (launch's ``ros_namespace``, ``''`` at the top).
    :param namespace: the pushed namespace.
    :returns: the resulting absolute namespace.
    """
    if not namespace.startswith('/'):
        namespace = current.rstrip('/') + '/' + namespace
    return namespace.rstrip('/') or '/'


def robot_name(robot: str, name: str) -> str:
    """
    Return the name of a robot's topic or service: the one naming rule of both nodes.

    Every robot's topics and its ``reset_odometry`` service are relative names in the robot's
    namespace: ``<robot>/<name>`` in ``fleet_node``, and plain ``<name>`` in ``base_node``,
    the robot ``''`` whose namespace is the node's. So ``base_node`` under ``/r0`` and robot
    ``r0`` of a ``fleet_node`` under ``/`` both have ``/r0/cmd_vel`` and
    ``/r0/reset_odometry``.

    :param robot: the robot's name relative to the node's namespace (``''``: the node's own).
    :param name: a relative topic or service name, e.g. ``cmd_vel``.
    """
    return f'{robot}/{name}' if robot else name


def shared_frames(frames: Sequence['OutputFrames']) -> List[str]:
    """
    Return the frame ids that more than one robot of ``frames`` would publish, sorted.

    Two robots whose transforms share a tf tree need distinct frames: the same ``odom`` or
    ``base_link`` for two of them is one frame pulled two ways.

    :param frames: each robot's labels.
    """
    seen: dict = {}
    for i, f in enumerate(frames):
        for frame in {f.odom_frame, f.base_frame, f.child_frame}:
            seen.setdefault(frame, set()).add(i)
    return sorted(frame for frame, robots in seen.items() if len(robots) > 1)


def covariance(diagonal: Sequence[float]) -> Tuple[float, ...]:
    """
    Return the row-major 6x6 covariance with ``diagonal`` on its diagonal, as 36 floats.

    :param diagonal: 6 variances (x, y, z, roll, pitch, yaw or their rates).
    """
    cov = [0.0] * 36
    for i, value in enumerate(diagonal):
        cov[7 * i] = float(value)
    return tuple(cov)


@dataclass(frozen=True)
class OutputFrames:
    """
    How the base labels ``odom``, ``ground_truth``, ``joint_states``, ``/tf`` and ``/tf_static``.

    Two layouts (REP 105): without a footprint frame, ``odom -> base_link`` on ``/tf`` and
    ``base_link`` the odometry's child (the package's own); with one, as nav2_loopback_sim and
    TurtleBot3 lay it out (Nav2's default parameters name ``base_footprint``), ``odom ->
    base_footprint`` on ``/tf``, ``base_footprint`` the odometry's child, and ``base_footprint
    -> base_link`` (the identity: base_link is on the ground) on ``/tf_static``
    (:meth:`static_pairs`).

    :param odom_frame: ``header.frame_id`` of the odometry and parent of the transform.
    :param base_frame: the body, ``base_link``: parent of the sensors' frames; the odometry's
        child without a footprint frame.
    :param joints: wheel joint names, ``(left, right)``, in JointState order.
    :param pose_covariance: 36 floats for ``odom`` (``ground_truth`` carries zeros).
    :param twist_covariance: 36 floats for ``odom``.
    :param footprint_frame: ``''`` (none), or the footprint frame (``base_footprint``,
        prefixed): the odometry's child and the parent of ``base_frame``.
    """

    odom_frame: str
    base_frame: str
    joints: Tuple[str, str]
    pose_covariance: Tuple[float, ...]
    twist_covariance: Tuple[float, ...]
    footprint_frame: str = ''

    @property
    def child_frame(self) -> str:
        """Return the odometry's ``child_frame_id``, the child of odom on ``/tf``."""
        return self.footprint_frame or self.base_frame

    def static_pairs(self) -> List[Tuple[str, str]]:
        """Return the fixed transforms ``(parent, child)`` of the layout (identity poses)."""
        if self.footprint_frame:
            return [(self.footprint_frame, self.base_frame)]
        return []

    @classmethod
    def from_params(cls, params: Mapping[str, Any], namespace: str = '/') -> 'OutputFrames':
        """
        Build the labels from base parameters (names as in :data:`params.BASE_PARAMS`).

        :param params: the base parameter values.
        :param namespace: the node namespace, which the frame prefix falls back to.
        """
        prefix = resolve_frame_prefix(params['tf_frame_prefix'], namespace,
                                      params['tf_frame_prefix_enable'])
        footprint = params.get('footprint_frame_id', '')
        return cls(odom_frame=prefix + params['odom_frame_id'],
                   base_frame=prefix + params['base_frame_id'],
                   joints=(params['left_wheel_joint'], params['right_wheel_joint']),
                   pose_covariance=covariance(params['pose_covariance_diagonal']),
                   twist_covariance=covariance(params['twist_covariance_diagonal']),
                   footprint_frame=prefix + footprint if footprint else '')
