"""
The IMU's parameters (``imu.``), declared once for ``base_node``, ``fleet_node`` and ``replay``.

``base_node`` declares :data:`IMU_PARAMS` after the world's, ``fleet_node`` through
:data:`.fleet.FLEET_PARAMS`, and ``replay`` resolves them as the nodes do, so the names are the
same for one base, a fleet and a bag. The IMU needs no world. :func:`imu_config` turns the values
into the core's :class:`~diffdrive_ros.core.imu.ImuConfig`. ROS-free.
"""

from typing import Any, Mapping, Optional, Tuple

from diffdrive_ros.core.imu import ImuConfig
from diffdrive_ros.core.limits import MOUNT_BOUND
from diffdrive_ros.params.spec import ParameterError, ParamSpec

#: The parameters of the IMU, the same in ``base_node``, ``fleet_node`` and ``replay``.
IMU_PARAMS: Tuple[ParamSpec, ...] = (
    ParamSpec('imu.rate', 0.0,
              'sensor_msgs/Imu rate on imu (per robot), from the true body; 0: no IMU. At '
              'most one per tick.', low=0.0, high=1000.0, read_only=True, unit='Hz'),
    ParamSpec('imu.frame_id', 'imu_link',
              'Frame of the IMU, prefixed like base_frame_id; base_frame_id -> it is '
              'published on /tf_static from imu.mount.', read_only=True),
    ParamSpec('imu.mount', [0.0, 0.0, 0.0],
              'Pose [x, y, yaw] of the IMU frame on base_link (an offset adds the lever-arm '
              'accelerations).', length=3, low=-MOUNT_BOUND, high=MOUNT_BOUND,
              read_only=True),
    ParamSpec('imu.orientation', True,
              'Publish the true yaw as orientation; false: unknown (orientation_covariance[0] '
              '= -1, REP 145).', read_only=True),
    ParamSpec('imu.gyro_noise', 0.0, 'White noise of each gyro axis (std per sample).',
              low=0.0, high=100.0, read_only=True, unit='rad/s'),
    ParamSpec('imu.gyro_bias', 0.0,
              "Std of each gyro axis's turn-on bias, drawn once per robot (seeded).",
              low=0.0, high=100.0, read_only=True, unit='rad/s'),
    ParamSpec('imu.gyro_bias_walk', 0.0,
              'Gyro bias random walk: its std after t seconds is this times sqrt(t).',
              low=0.0, high=100.0, read_only=True, unit='rad/s/sqrt(s)'),
    ParamSpec('imu.accel_noise', 0.0, 'White noise of each accelerometer axis (std per sample).',
              low=0.0, high=1000.0, read_only=True, unit='m/s^2'),
    ParamSpec('imu.accel_bias', 0.0,
              "Std of each accelerometer axis's turn-on bias, drawn once per robot (seeded).",
              low=0.0, high=1000.0, read_only=True, unit='m/s^2'),
    ParamSpec('imu.accel_bias_walk', 0.0,
              'Accelerometer bias random walk: its std after t seconds is this times sqrt(t).',
              low=0.0, high=1000.0, read_only=True, unit='m/s^2/sqrt(s)'),
)

#: The IMU's names (``replay`` resolves them from any values it is given).
IMU_NAMES = frozenset(spec.name for spec in IMU_PARAMS)


def check_imu_frame(values: Mapping[str, Any]) -> None:
    """
    Refuse an ``imu.frame_id`` tf2 rejects, or one the base's own frames already use.

    tf2's ``BufferCore::validateFrameId`` (ros2/geometry2, ``tf2/src/buffer_core.cpp``) rejects
    an empty frame id and one that starts with ``/``, and a transform whose child is its parent
    (base -> itself) or an ancestor (odom, the footprint) is refused or breaks the tree; the
    scan's frame is another child of the base at another mount (and a link of the robot
    description, ``urdf/diffdrive.urdf.xacro``, which would have two links of that name).

    :param values: the node's typed parameter values (the base's frames where given).
    :raises ParameterError: naming ``imu.frame_id``, its value and why.
    """
    frame = values['imu.frame_id']
    if not frame or frame.startswith('/') or frame != frame.strip():
        raise ParameterError('imu.frame_id', frame,
                             'must be a tf2 frame id: not empty, no leading / or spaces')
    for name in ('base_frame_id', 'footprint_frame_id', 'odom_frame_id', 'scan.frame_id'):
        if values.get(name) == frame:
            raise ParameterError('imu.frame_id', frame, f'is {name} too: the IMU needs a '
                                 'frame of its own (base_frame_id -> imu.frame_id)')


def imu_config(values: Mapping[str, Any]) -> Optional[ImuConfig]:
    """
    Build the IMU of the ``imu.`` values, or ``None`` for ``imu.rate: 0``.

    :param values: the node's typed parameter values.
    :returns: the core's IMU configuration.
    :raises ParameterError: naming what the core refuses.
    """
    if values['imu.rate'] <= 0.0:
        return None
    check_imu_frame(values)
    try:
        return ImuConfig(rate=values['imu.rate'], mount=tuple(values['imu.mount']),
                         orientation=values['imu.orientation'],
                         gyro_noise=values['imu.gyro_noise'], gyro_bias=values['imu.gyro_bias'],
                         gyro_bias_walk=values['imu.gyro_bias_walk'],
                         accel_noise=values['imu.accel_noise'],
                         accel_bias=values['imu.accel_bias'],
                         accel_bias_walk=values['imu.accel_bias_walk'])
    except ValueError as err:  # the core names its field: 'rate = 1e-300 is invalid: ...'
        field, _, rest = str(err).partition(' = ')
        name = f'imu.{field}'
        if name not in values or ' is invalid: ' not in rest:
            raise ParameterError('imu', '', str(err)) from None
        raise ParameterError(name, values[name], rest.split(' is invalid: ', 1)[1]) from None
