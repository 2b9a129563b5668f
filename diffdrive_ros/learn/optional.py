"""
The learning environments' optional dependencies: gymnasium and pettingzoo, as foxglove-sdk is.

Nothing else of the package needs them; without them, importing an environment raises
:class:`MissingDependency`, whose message is the one line to act on (and a command line prints
that line and exits 2, with no traceback).
"""

import importlib
from types import ModuleType

#: What to run to get them (requirements.txt pins the versions tested).
INSTALL = 'pip install gymnasium pettingzoo'


class MissingDependency(ImportError):
    """An optional dependency of :mod:`diffdrive_ros.learn` is not installed."""


def require(name: str) -> ModuleType:
    """
    Import an optional module, or raise :class:`MissingDependency` saying how to install it.

    :param name: ``gymnasium`` or ``pettingzoo`` (or one of their modules).
    :raises MissingDependency: ``the learning environments need gymnasium: pip install ...``.
    """
    try:
        return importlib.import_module(name)
    except ImportError:
        top = name.split('.')[0]
        raise MissingDependency(f'the learning environments need {top}: {INSTALL}') from None
