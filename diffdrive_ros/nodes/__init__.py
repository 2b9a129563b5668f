"""
Thin ROS 2 nodes: parameters, topics and timers; every computation is in the core.

A node's console script (``base_node``, ``ros2 run diffdrive_ros fleet_node``...) imports this
package first, and then for about a second rclpy, numpy and the node's module. A SIGINT or
SIGTERM in that second would end the process with a ``KeyboardInterrupt`` traceback (code -2)
or by the signal (-15). So when the process is one of :data:`NODE_EXECUTABLES`, this package
installs handlers that only note the signal in :data:`EARLY_SIGNALS` (an exception raised
into an import could be turned into an ``ImportError`` by a C extension's initialisation);
:func:`diffdrive_ros.nodes.common.run_node` takes the noted signals over with its own
handlers and ends the start-up at once, code 0, as for a later signal. Imported by anything
else (a test, a launch file, a tool), it installs nothing.
"""

import os
import signal
import sys
import threading
from typing import Any, List

#: The console scripts that run a node (``setup.py``; a test holds the two equal).
NODE_EXECUTABLES = frozenset({'base_node', 'fleet_node', 'wander_node', 'trajectory_node'})


#: The stop signals noted while a node's modules loaded (see above); run_node takes them.
EARLY_SIGNALS: List[int] = []


def _note(signum: int, frame: Any) -> None:
    EARLY_SIGNALS.append(signum)


def quiet_start_up(argv0: str) -> bool:
    """
    Note SIGINT and SIGTERM in :data:`EARLY_SIGNALS` if ``argv0`` is a node's console script.

    :param argv0: the process's ``sys.argv[0]``.
    :returns: whether the handlers were installed.
    """
    if os.path.basename(argv0) not in NODE_EXECUTABLES \
            or threading.current_thread() is not threading.main_thread():
        return False
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _note)
    return True


quiet_start_up(sys.argv[0] if sys.argv else '')
