"""
The parameters of ``policy_node``, and the observation they configure.

ROS-free, like the rest of :mod:`diffdrive_ros.params`. :data:`POLICY_PARAMS` declares every
parameter once (the node declares them through :class:`diffdrive_ros.nodes.common.SpecNode`,
``docs/parameters.md`` shows the table :func:`~.tables.markdown_table` renders);
:func:`observation_fields` gives the fields of the
:class:`~diffdrive_ros.learn.observation.ObservationConfig` of the ``observation.*`` values
(used for a policy named by module path that does not carry its own; a saved policy carries
the one it was trained with); ``fleet.client_robots`` checks the robot list.
"""

from typing import Any, Dict, Mapping, Tuple

from diffdrive_ros.params.spec import ParamSpec

_PREFIX = 'observation.'

#: Parameters of ``policy_node``.
POLICY_PARAMS: Tuple[ParamSpec, ...] = (
    ParamSpec('policy', '',
              'The policy: a saved numpy policy (a path ending in .npz, as train writes it) or '
              'a Python callable obs -> action named package.module:object; required.',
              read_only=True),
    ParamSpec('robots', [''],
              "Robots to drive, each a namespace under the node's own (<name>/scan, "
              "<name>/odom and <name>/goal_pose in, <name>/cmd_vel out), as fleet_node's "
              "robots; [''] (the default): one robot, the node's own topics.", read_only=True),
    ParamSpec('cmd_vel_type', 'twist',
              'cmd_vel message type; a TwistStamped carries the stamp of the observation.',
              choices=('twist', 'twist_stamped'), read_only=True),
    ParamSpec('base_frame_id', 'base_link', 'Frame id of a TwistStamped cmd_vel.',
              read_only=True),
    ParamSpec('goal_tolerance', 0.3,
              'A goal nearer than this is reached: one zero command, then none until a new '
              'goal_pose.', low=1e-3, high=1000.0, unit='m'),
    ParamSpec('tf_topic', '/tf',
              "Where map -> odom is read, for goals in map: /tf, or tf (each robot's "
              '<name>/tf), as the base publishes it.', choices=('/tf', 'tf'), read_only=True),
    ParamSpec('poll_rate', 200.0,
              'How often (wall clock) the waiting scans, odometry and goals are taken; each '
              'robot acts once per scan, when the odometry of its stamp has come.',
              low=1.0, high=10000.0, read_only=True, unit='Hz'),
    ParamSpec('observation.beams', 64,
              'Scan sectors of the observation (a policy named by module path; a saved policy '
              'has its own observation).', low=1, high=4096, read_only=True),
    ParamSpec('observation.range_max', 12.0, 'Ranges are clipped to it and divided by it.',
              low=1e-3, high=1e6, read_only=True, unit='m'),
    ParamSpec('observation.goal_scale', 10.0, 'The goal distance is divided by it.',
              low=1e-3, high=1e6, read_only=True, unit='m'),
    ParamSpec('observation.last_action', False,
              'Append the previous command [v, omega] to the observation.', read_only=True),
)


def observation_fields(values: Mapping[str, Any]) -> Dict[str, Any]:
    """
    Return the fields of :class:`~diffdrive_ros.learn.observation.ObservationConfig` given.

    :param values: the ``observation.*`` values (typed).
    """
    return {name[len(_PREFIX):]: values[name] for name in values if name.startswith(_PREFIX)}
