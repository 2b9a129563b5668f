"""
Several trajectory nodes in one process and one executor: one controller per robot of a fleet.

``python -m diffdrive_ros.nodes.trajectory_group NAMESPACE... --ros-args --params-file FILE``
creates one :class:`~diffdrive_ros.nodes.trajectory_node.TrajectoryNode` named
``trajectory_node`` in each namespace (``/robot1``, ``/robot2``...) and spins them all in one
executor, with :func:`~diffdrive_ros.nodes.common.run_node`'s start-up and shutdown (a signal
at any moment gives exit code 0; a bad parameter one line and code 2). Each node takes its
parameters from the file's section of its full name (``/robot1/trajectory_node:``), as rcl
matches a parameter file to a node; a ``/**:`` section applies to every one of them.

``demo --fleet`` starts it as its controllers process: N controllers cost one process, not N.
"""

import argparse
import sys
from typing import List, Optional

from diffdrive_ros.nodes.common import main_exit
from diffdrive_ros.nodes.trajectory_node import TrajectoryNode
from diffdrive_ros.params.spec import ParameterError
from rclpy.utilities import remove_ros_args

PROG = 'trajectory_group'


def _namespaces(argv: List[str]) -> List[str]:
    """Return the namespaces given before ``--ros-args``; exit 2 with one line if none."""
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.strip().splitlines()[0])
    parser.add_argument('namespaces', nargs='+', metavar='NAMESPACE',
                        help='one trajectory_node in each (e.g. /robot1 /robot2)')
    args = parser.parse_args(remove_ros_args(argv)[1:])
    return ['/' + ns.strip('/') for ns in args.namespaces]


def build(namespaces: List[str]) -> List[TrajectoryNode]:
    """
    Create one trajectory node per namespace; on a bad parameter destroy those made so far.

    :param namespaces: absolute namespaces, one node each.
    :returns: the nodes.
    :raises ParameterError: naming the parameter (and the node's namespace).
    """
    nodes: List[TrajectoryNode] = []
    try:
        for namespace in namespaces:
            nodes.append(TrajectoryNode(namespace=namespace))
    except ParameterError as err:
        for node in nodes:
            node.destroy_node()
        raise ParameterError(err.name, err.value, f'{err.reason} (in {namespace})') from None
    return nodes


def main(args: Optional[List[str]] = None) -> None:
    """Run the group until SIGINT/SIGTERM; exit 2 with one line on a bad argument."""
    argv = sys.argv if args is None else args
    namespaces = _namespaces(argv)
    main_exit(lambda: build(namespaces), argv, prog=PROG)


if __name__ == '__main__':
    main()
