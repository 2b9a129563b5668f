"""
The old home of ``replay``'s entry point, kept for console scripts installed before the move.

``replay`` is :mod:`diffdrive_ros.replay` now (``setup.py``: ``diffdrive_ros.replay.cli:main``);
a virtualenv installed earlier still runs ``diffdrive_ros.tools.replay:main``. Import nothing
else from here: remove this module once every install has been rebuilt.
"""

from diffdrive_ros.replay.cli import main

__all__ = ['main']
