"""Errors of the bag layer; each message names the file and what is wrong with it."""


class BagError(Exception):
    """Base class: a bag cannot be read or written."""


class BagNotFoundError(BagError):
    """The bag path does not exist or holds no MCAP file."""


class NotMcapError(BagError):
    """The file is not an MCAP file."""


class BagCorruptError(BagError):
    """The file is truncated or a chunk is damaged."""


class UnknownMessageTypeError(BagError):
    """A message type has no definition (neither in the bag nor installed)."""


class BagExistsError(BagError):
    """The output exists and overwriting was not asked for."""


class BagWriteError(BagError):
    """The output cannot be written (bad option, unknown topic, I/O error)."""
