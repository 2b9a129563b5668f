"""
The console scripts of the nodes (``setup.py``): stop signals are noted before the node loads.

A node's module imports rclpy, numpy and the package's layers, about a second. A SIGINT or
SIGTERM in that second would end the process with a ``KeyboardInterrupt`` traceback (code -2)
or by the signal (-15), and an exception raised into an import could be turned into an
``ImportError`` by a C extension's initialisation. So each console script here installs an
:class:`EarlySignals` handler, which only notes the signal, before it imports the node's
module; :func:`diffdrive_ros.nodes.common.run_node` takes the noted signals over with its own
handlers and ends the start-up at once, code 0, as for a later signal.

This module imports the standard library only, and installs nothing when imported: a test, a
launch file or a program that happens to share a node's name is left alone.
"""

import importlib
import signal
from typing import Any, Callable, List

#: The stop signals a node handles (run_node's own handlers take them over).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class EarlySignals:
    """A signal handler that only notes the signals it receives, in :attr:`noted`."""

    def __init__(self) -> None:
        """Create a handler with nothing noted."""
        self.noted: List[int] = []

    def __call__(self, signum: int, frame: Any) -> None:
        """Note ``signum``."""
        self.noted.append(signum)


def run(module: str) -> None:
    """
    Note stop signals, then import ``diffdrive_ros.nodes.<module>`` and run its ``main()``.

    :param module: the node's module in :mod:`diffdrive_ros.nodes`.
    """
    early = EarlySignals()
    for sig in STOP_SIGNALS:
        signal.signal(sig, early)
    importlib.import_module(f'diffdrive_ros.nodes.{module}').main()


def _script(module: str) -> Callable[[], None]:
    def main() -> None:
        run(module)
    main.__doc__ = f'Run ``{module}`` (the console script).'
    main.__name__ = main.__qualname__ = module
    return main


#: The console scripts, one per node (``setup.py``'s entry points name these).
base_node = _script('base_node')
fleet_node = _script('fleet_node')
wander_node = _script('wander_node')
trajectory_node = _script('trajectory_node')
policy_node = _script('policy_node')
