"""
rosbag2-compatible MCAP reading and writing; knows nothing of kinematics.

:class:`BagWriter` (in bulk, with numpy) and :class:`StreamWriter` (one message at a time, on
the ``mcap`` library's writer) write the layout ``ros2 bag record -s mcap`` writes in Jazzy,
:class:`BagReader` reads it (and bags from rosbags, mcap-ros2-support, killed recorders), and
:mod:`diffdrive_ros.bag.cdr` encodes and decodes CDR, including numpy bulk paths.
"""

from diffdrive_ros.bag.errors import (
    BagCorruptError, BagError, BagExistsError, BagNotFoundError, BagWriteError, NotMcapError,
    UnknownMessageTypeError)
from diffdrive_ros.bag.reader import (
    BagMessage, BagReader, BagWarning, message_class, RawBatch, TopicInfo, TwistBatch)
from diffdrive_ros.bag.writer import BagWriter, StreamWriter

__all__ = [
    'BagCorruptError', 'BagError', 'BagExistsError', 'BagMessage', 'BagNotFoundError',
    'BagReader', 'BagWarning', 'BagWriteError', 'BagWriter', 'NotMcapError', 'RawBatch',
    'StreamWriter', 'TopicInfo', 'TwistBatch', 'UnknownMessageTypeError', 'message_class',
]
