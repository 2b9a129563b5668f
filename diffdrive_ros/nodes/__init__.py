"""
Thin ROS 2 nodes: parameters, topics and timers; every computation is in the core.

A node's console script (``base_node``, ``ros2 run diffdrive_ros fleet_node``...) imports this
package first, and then for about a second rclpy, numpy and the node's module. A SIGINT or
SIGTERM in that second would end the process with a ``KeyboardInterrupt`` traceback (code -2)
or by the signal (-15). So when the process is one of :data:`NODE_EXECUTABLES`, this package
makes both signals a quiet exit with code 0 until
:func:`diffdrive_ros.nodes.common.run_node` installs its own handlers (which note the signal
and stop the spin between callbacks, the same code 0). Imported by anything else (a test, a
launch file, a tool), it installs nothing.
"""

import os
import signal
import sys
import threading
from typing import Any, NoReturn

#: The console scripts that run a node (``setup.py``; a test holds the two equal).
NODE_EXECUTABLES = frozenset({'base_node', 'fleet_node', 'wander_node', 'trajectory_node'})


def _quiet_exit(signum: int, frame: Any) -> NoReturn:
    raise SystemExit(0)  # no traceback, no death by signal: nothing has started yet


def quiet_start_up(argv0: str) -> bool:
    """
    Make SIGINT and SIGTERM a quiet exit (code 0) if ``argv0`` is a node's console script.

    :param argv0: the process's ``sys.argv[0]``.
    :returns: whether the handlers were installed.
    """
    if os.path.basename(argv0) not in NODE_EXECUTABLES \
            or threading.current_thread() is not threading.main_thread():
        return False
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _quiet_exit)
    return True


quiet_start_up(sys.argv[0] if sys.argv else '')
