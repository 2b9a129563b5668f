"""
Messages that :class:`.writer.BagWriter` asks for chunk by chunk, rather than holds in an array.

Kept apart from the writer (and the ``mcap`` library it imports) so that the encoders of the
nodes (:mod:`diffdrive_ros.messages.outputs`) can subclass it without loading the writer.
"""

import abc

import numpy as np


class Records(abc.ABC):
    """
    Equal-size serialized messages written on demand, straight into the chunk being built.

    Accepted wherever :meth:`BagWriter.write_many` and :meth:`BagWriter.write_batch` take a
    ``(n, size)`` array: the writer asks for the rows of each chunk in turn, so the records are
    never held in an array of their own and copied.

    :param count: number of messages.
    :param size: bytes of each message.
    """

    def __init__(self, count: int, size: int) -> None:
        """Record the shape."""
        self.shape = (int(count), int(size))

    def __len__(self) -> int:
        """Return the number of messages."""
        return self.shape[0]

    @abc.abstractmethod
    def fill(self, rows: slice, out: np.ndarray) -> None:
        """
        Write messages ``rows`` into ``out``.

        :param rows: a slice of message numbers (step 1).
        :param out: a ``(len(rows), size)`` uint8 array, possibly with a row stride larger
            than ``size`` (a view into the chunk).
        """

    def array(self) -> np.ndarray:
        """Return all the messages as a ``(n, size)`` uint8 array."""
        out = np.empty(self.shape, dtype=np.uint8)
        self.fill(slice(0, self.shape[0]), out)
        return out
