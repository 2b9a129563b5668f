"""
rosbag2-compatible MCAP reading and writing; knows nothing of kinematics.

:class:`BagWriter` (in bulk, with numpy) and :class:`StreamWriter` (one message at a time, on
the ``mcap`` library's writer) write the layout ``ros2 bag record -s mcap`` writes in Jazzy,
:class:`BagReader` reads it (and bags from rosbags, mcap-ros2-support, killed recorders), and
:mod:`diffdrive_ros.bag.cdr` encodes and decodes CDR, including numpy bulk paths.

The names below are loaded on first use (PEP 562), so a node that needs only :mod:`.cdr` does
not import the reader, the writer and the ``mcap`` library at start.
"""

import importlib
from typing import Any

#: Public name -> the module of this package that defines it.
_HOMES = {
    **dict.fromkeys(('BagCorruptError', 'BagError', 'BagExistsError', 'BagNotFoundError',
                     'BagWriteError', 'NotMcapError', 'UnknownMessageTypeError'), 'errors'),
    **dict.fromkeys(('BagMessage', 'BagReader', 'BagWarning', 'message_class', 'RawBatch',
                     'TopicInfo', 'TwistBatch'), 'reader'),
    **dict.fromkeys(('BagWriter', 'StreamWriter'), 'writer'),
}

__all__ = sorted(_HOMES)


def __getattr__(name: str) -> Any:
    """Load a public name from its module on first use."""
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    value = getattr(importlib.import_module(f'{__name__}.{home}'), name)
    globals()[name] = value
    return value
