"""
CDR (XCDR1, little endian) in bulk with numpy: many messages encoded or decoded at once.

ROS 2 serializes a message as a 4-byte encapsulation header (``00 01 00 00``, CDR little endian)
followed by its fields in order; a primitive of size n is aligned to n bytes counted from the end
of the header, strings are a ``uint32`` length (including the NUL), the bytes and a NUL, sequences
are a ``uint32`` count then their elements, fixed arrays their elements only.

One message at a time is ``rclpy.serialization``'s job; this module keeps only what it does
not do. :class:`FixedLayout` lays a message type out from its ``.msg`` definition in
:mod:`diffdrive_ros.bag.schema` (so types whose Python classes are not installed, such as
``tf2_msgs/msg/TFMessage``, can be written) and encodes many messages whose strings and array
lengths are fixed (Odometry, JointState, TFMessage) into one numpy array at once;
:func:`twist_records` (little-endian, as in bags) and :func:`twist_batch` (either byte order,
record by record, as live nodes take them) decode many Twist/TwistStamped records at once.
"""

import struct
from typing import Any, Dict, List, Mapping, NamedTuple, Optional, Sequence, Tuple

from diffdrive_ros.bag.schema import Field, full_type_name, parse_msg
import numpy as np

ENCAPSULATION_CDR_LE = b'\x00\x01\x00\x00'

_PRIMITIVES: Dict[str, Tuple[str, int]] = {
    'bool': ('?', 1), 'byte': ('B', 1), 'char': ('B', 1), 'int8': ('b', 1), 'uint8': ('B', 1),
    'int16': ('h', 2), 'uint16': ('H', 2), 'int32': ('i', 4), 'uint32': ('I', 4),
    'int64': ('q', 8), 'uint64': ('Q', 8), 'float32': ('f', 4), 'float64': ('d', 8),
}
_NUMPY_DTYPES = {
    'bool': '?', 'byte': 'u1', 'char': 'u1', 'int8': 'i1', 'uint8': 'u1', 'int16': '<i2',
    'uint16': '<u2', 'int32': '<i4', 'uint32': '<u4', 'int64': '<i8', 'uint64': '<u8',
    'float32': '<f4', 'float64': '<f8',
}


class CdrError(ValueError):
    """Data that cannot be encoded or decoded as the given message type."""


def _fields(type_name: str) -> Tuple[Field, ...]:
    fields = parse_msg(type_name)
    if not fields:
        return (Field('structure_needs_at_least_one_member', 'uint8'),)
    return fields


def _get(value: Any, name: str) -> Any:
    if isinstance(value, Mapping):
        return value.get(name)
    return getattr(value, name, None)


# --------------------------------------------------------------------------- encoder

class _Encoder:
    """Serializes into a bytearray; optionally records where each numeric leaf lands."""

    def __init__(self, leaves: Optional[Dict[str, Tuple[int, str, int]]] = None) -> None:
        self.buf = bytearray(ENCAPSULATION_CDR_LE)
        self.leaves = leaves

    def align(self, size: int) -> None:
        pad = -(len(self.buf) - 4) % size
        if pad:
            self.buf.extend(bytes(pad))

    def primitive(self, ptype: str, value: Any, path: str) -> None:
        if ptype in ('string', 'wstring'):
            self.string(value, path)
            return
        fmt, size = _PRIMITIVES[ptype]
        self.align(size)
        if self.leaves is not None:
            self.leaves[path] = (len(self.buf), _NUMPY_DTYPES[ptype], 1)
        try:
            self.buf.extend(struct.pack('<' + fmt, 0 if value is None else value))
        except struct.error as err:
            raise CdrError(f'{path}: cannot encode {value!r} as {ptype}: {err}') from err

    def string(self, value: Any, path: str) -> None:
        data = (value or '').encode('utf-8') if not isinstance(value, bytes) else value
        self.align(4)
        self.buf.extend(struct.pack('<I', len(data) + 1))
        self.buf.extend(data)
        self.buf.append(0)

    def primitive_array(self, ptype: str, values: Any, path: str) -> None:
        if ptype in ('string', 'wstring'):
            for i, v in enumerate(values):
                self.string(v, f'{path}[{i}]')
            return
        fmt, size = _PRIMITIVES[ptype]
        count = len(values)
        if count:
            self.align(size)
        if self.leaves is not None:
            self.leaves[path] = (len(self.buf), _NUMPY_DTYPES[ptype], count)
        if count:
            if isinstance(values, (bytes, bytearray)) and size == 1:
                self.buf.extend(values)
                return
            array = np.asarray(values, dtype=_NUMPY_DTYPES[ptype])
            self.buf.extend(array.tobytes())

    def message(self, type_name: str, value: Any, path: str) -> None:
        for f in _fields(type_name):
            fpath = f'{path}.{f.name}' if path else f.name
            v = _get(value, f.name) if value is not None else None
            if v is None and f.default is not None:
                v = _default_value(f)
            if f.array is None:
                if f.is_primitive:
                    self.primitive(f.type, v, fpath)
                else:
                    self.message(f.type, v, fpath)
                continue
            items = [] if v is None else v
            if f.array >= 0 and len(items) != f.array:
                if len(items) == 0 and v is None:
                    items = [None] * f.array if not f.is_primitive else [0] * f.array
                else:
                    raise CdrError(f'{fpath}: expected {f.array} elements, got {len(items)}')
            if f.array < 0:
                self.align(4)
                self.buf.extend(struct.pack('<I', len(items)))
            if f.is_primitive:
                if f.type in ('string', 'wstring') and v is None and f.array >= 0:
                    items = [''] * f.array
                self.primitive_array(f.type, items, fpath)
            else:
                for i, item in enumerate(items):
                    self.message(f.type, item, f'{fpath}[{i}]')


def _default_value(field: Field) -> Any:
    text = field.default.strip()
    try:
        if field.array is not None:
            items = [t.strip() for t in text.strip('[]').split(',') if t.strip()]
            return [_scalar_default(field.type, t) for t in items]
        return _scalar_default(field.type, text)
    except ValueError as err:
        raise CdrError(f"field '{field.name}': bad default value '{text}'") from err


def _scalar_default(ptype: str, text: str) -> Any:
    if ptype in ('string', 'wstring'):
        return text[1:-1] if len(text) >= 2 and text[0] == text[-1] and text[0] in '"\'' else text
    if ptype == 'bool':
        return text.lower() in ('true', '1')
    if ptype in ('float32', 'float64'):
        return float(text)
    return int(text, 0)


# --------------------------------------------------------------------------- fast paths

class FixedLayout:
    """
    The byte layout of a message type whose strings and array lengths are fixed.

    Built from a template value (dict): its strings and sequence lengths fix the layout, every
    numeric leaf is then at a known offset. :meth:`encode_many` writes N messages at once.
    Leaf paths are dotted (``pose.pose.position.x``, ``transforms[0].header.stamp.sec``); a
    sequence or fixed array of numbers is one leaf of several values (``position``).
    """

    def __init__(self, type_name: str, template: Any = None) -> None:
        leaves: Dict[str, Tuple[int, str, int]] = {}
        enc = _Encoder(leaves)
        self.type_name = full_type_name(type_name)
        enc.message(self.type_name, template, '')
        self.template = bytes(enc.buf)
        self.size = len(self.template)
        self.leaves = leaves

    def encode_many(self, count: int, columns: Mapping[str, Any]) -> np.ndarray:
        """
        Return ``count`` encoded messages as a ``(count, size)`` uint8 array.

        :param columns: leaf path -> scalar, ``(count,)`` array, or ``(count, k)`` array for a
            leaf of k values. Leaves not given keep the template's value.
        :raises CdrError: on an unknown leaf path or a column of the wrong shape.
        """
        records = np.empty((count, self.size), dtype=np.uint8)
        records[:] = np.frombuffer(self.template, dtype=np.uint8)
        for path, column in columns.items():
            if path not in self.leaves:
                raise CdrError(f"{self.type_name} has no numeric field '{path}'")
            offset, dtype, k = self.leaves[path]
            width = np.dtype(dtype).itemsize * k
            view = records[:, offset:offset + width].view(dtype)
            value = np.asarray(column, dtype=dtype)
            if k == 1 and value.ndim == 1:
                value = value[:, None]
            try:
                view[...] = value
            except ValueError as err:
                raise CdrError(f"'{path}': column of shape {value.shape} does not fit "
                               f'{count} messages of {k} values') from err
        return records


def gather(buf: np.ndarray, starts: np.ndarray, width: int) -> np.ndarray:
    """Return ``buf[s:s+width]`` for each start as an ``(n, width)`` uint8 array."""
    starts = np.asarray(starts, dtype=np.int64)
    n = len(starts)
    if n == 0:
        return np.empty((0, width), dtype=np.uint8)
    if n > 1:
        steps = np.diff(starts)
        if steps[0] >= width and np.all(steps == steps[0]):
            view = np.lib.stride_tricks.as_strided(
                buf[starts[0]:], shape=(n, width), strides=(int(steps[0]), 1), writeable=False)
            return np.array(view)
    return buf[starts[:, None] + np.arange(width)]


TWIST_SIZE = 4 + 48
#: Encapsulation kinds (second header byte): the two plain CDR ones parsed here, and those
#: refused by name.
CDR_BE = 0x00
CDR_LE = 0x01
#: (DDS-XTYPES 1.3, 7.6.3.1.2; Fast CDR's ``EncodingAlgorithmFlag``: PLAIN_CDR2 0x6,
#: DELIMIT_CDR2 0x8, PL_CDR2 0xa, the low bit little endian.)
ENCAPSULATION_NAMES = {0x00: 'CDR_BE', 0x01: 'CDR_LE', 0x02: 'PL_CDR_BE', 0x03: 'PL_CDR_LE',
                       0x06: 'CDR2_BE', 0x07: 'CDR2_LE', 0x08: 'D_CDR2_BE',
                       0x09: 'D_CDR2_LE', 0x0a: 'PL_CDR2_BE', 0x0b: 'PL_CDR2_LE'}


def encapsulation_kinds(buf: np.ndarray, starts: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """
    Return each record's encapsulation kind (``CDR_LE`` = 1), or -1 for a malformed header.

    A header is ``00 kk`` then two option bytes; a record shorter than 4 bytes has none.
    """
    starts = np.asarray(starts, dtype=np.int64)
    sizes = np.asarray(sizes, dtype=np.int64)
    kinds = np.full(len(starts), -1, dtype=np.int64)
    whole = sizes >= 4
    if np.all(whole):
        head = gather(buf, starts, 2)
        return np.where(head[:, 0] == 0, head[:, 1].astype(np.int64), -1)
    if np.any(whole):
        head = gather(buf, starts[whole], 2)
        kinds[whole] = np.where(head[:, 0] == 0, head[:, 1].astype(np.int64), -1)
    return kinds


def twist_records(buf: np.ndarray, starts: np.ndarray, sizes: np.ndarray, stamped: bool,
                  *, invalid: str = 'raise', kinds: Optional[np.ndarray] = None
                  ) -> Tuple[np.ndarray, np.ndarray, Optional[np.ndarray]]:
    """
    Decode many Twist or TwistStamped CDR_LE records held in ``buf`` at ``starts``.

    Little-endian only (what bags hold); :func:`twist_batch` also reads big-endian CDR and
    says of each record whether and why it was refused.

    :param buf: uint8 buffer holding the records.
    :param starts: offset of each record (its encapsulation header) in ``buf``; each record
        lies within ``buf``.
    :param sizes: byte size of each record.
    :param stamped: ``geometry_msgs/msg/TwistStamped`` (else ``Twist``).
    :param invalid: ``'raise'``: a record that is too short or not little-endian CDR is a
        :class:`CdrError`; ``'nan'``: it decodes to NaN velocities and a zero stamp.
    :param kinds: :func:`encapsulation_kinds` of the records, if the caller has them.
    :returns: ``(linear (n, 3), angular (n, 3), stamp_ns (n,) int64 or None)``.
    :raises CdrError: if a record is too short or not little-endian CDR (``invalid='raise'``).
    """
    batch = _twists(buf, starts, sizes, stamped, kinds, (CDR_LE,))
    if invalid == 'raise' and batch.status.any():
        first = int(batch.status[np.flatnonzero(batch.status)[0]])
        if first in (NO_HEADER, ENCAPSULATION):
            raise CdrError('a Twist record is not little-endian plain CDR (CDR_LE)')
        raise CdrError(f'a {"TwistStamped" if stamped else "Twist"} record is too short')
    return batch.linear, batch.angular, batch.stamp


#: :attr:`TwistBatch.status` of a record: decoded; no CDR header (fewer than 4 bytes, or a
#: first byte that is not 0); an encapsulation other than CDR_LE and CDR_BE; too short.
DECODED, NO_HEADER, ENCAPSULATION, TOO_SHORT = 0, 1, 2, 3


class TwistBatch(NamedTuple):
    """
    Many Twist or TwistStamped records decoded at once, with the status of each.

    :param linear: ``(n, 3)`` linear velocities, NaN where refused.
    :param angular: ``(n, 3)`` angular velocities, NaN where refused.
    :param stamp: ``(n,)`` int64 ``header.stamp`` in ns (TwistStamped), 0 where refused;
        ``None`` for Twist.
    :param status: ``(n,)`` int8, :data:`DECODED` or why the record was refused.
    :param kinds: ``(n,)`` :func:`encapsulation_kinds` of the records.
    """

    linear: np.ndarray
    angular: np.ndarray
    stamp: Optional[np.ndarray]
    status: np.ndarray
    kinds: np.ndarray


def twist_batch(buf: np.ndarray, starts: np.ndarray, sizes: np.ndarray, stamped: bool
                ) -> TwistBatch:
    """
    Decode many Twist or TwistStamped records, CDR little- or big-endian, record by record.

    What rclpy reads (plain CDR of either byte order) is read; a record that cannot be read
    is refused alone, its :attr:`TwistBatch.status` saying why, and the others decode. Every
    record is decoded by the same few numpy operations, whatever their number.

    :param buf: uint8 buffer holding the records.
    :param starts: offset of each record (its encapsulation header) in ``buf``; each record
        lies within ``buf``.
    :param sizes: byte size of each record.
    :param stamped: ``geometry_msgs/msg/TwistStamped`` (else ``Twist``).
    """
    return _twists(buf, starts, sizes, stamped, None, (CDR_LE, CDR_BE))


def _swap(raw: np.ndarray, rows: np.ndarray, width: int) -> np.ndarray:
    """Reverse the bytes of each ``width``-byte word of the rows ``rows`` of ``raw`` in place."""
    if rows.any():
        n, size = raw.shape
        words = raw.reshape(n, size // width, width)
        words[rows] = words[rows][:, :, ::-1]
    return raw


def _twists(buf: np.ndarray, starts: np.ndarray, sizes: np.ndarray, stamped: bool,
            kinds: Optional[np.ndarray], accept: Tuple[int, ...]) -> TwistBatch:
    """Decode the records of the encapsulations ``accept``; mark the others."""
    starts = np.asarray(starts, dtype=np.int64)
    sizes = np.asarray(sizes, dtype=np.int64)
    n = len(starts)
    if kinds is None:
        kinds = encapsulation_kinds(buf, starts, sizes)
    status = np.where(kinds < 0, NO_HEADER,
                      np.where(np.isin(kinds, accept), DECODED, ENCAPSULATION)).astype(np.int8)
    big = kinds == CDR_BE
    stamp = None
    body = np.full(n, 4, dtype=np.int64)
    if stamped:
        short = (status == DECODED) & (sizes < 4 + 16)
        status[short] = TOO_SHORT
        ok = status == DECODED
        head = np.zeros((n, 12), dtype=np.uint8)
        if ok.any():
            head[ok] = gather(buf, starts[ok] + 4, 12)
        _swap(head, big, 4)
        sec = head[:, 0:4].copy().view('<i4')[:, 0].astype(np.int64)
        nsec = head[:, 4:8].copy().view('<u4')[:, 0].astype(np.int64)
        strlen = head[:, 8:12].copy().view('<u4')[:, 0].astype(np.int64)
        body = 4 + ((12 + strlen + 7) & ~7)
        stamp = sec * 1_000_000_000 + nsec
    short = (status == DECODED) & (sizes < body + 48)
    status[short] = TOO_SHORT
    ok = status == DECODED
    if ok.all():
        raw = gather(buf, starts + body, 48)
    else:
        raw = np.zeros((n, 48), dtype=np.uint8)
        raw[ok] = gather(buf, starts[ok] + body[ok], 48)
    values = _swap(raw, big, 8).view('<f8').reshape(n, 6)
    if not ok.all():
        values = np.where(ok[:, None], values, np.nan)
    if stamp is not None:
        stamp = np.where(ok, stamp, 0)
    return TwistBatch(values[:, :3].copy(), values[:, 3:].copy(), stamp, status, kinds)


class ScatterLayout:
    """
    Many fixed-layout messages in one buffer, each numeric leaf written for all at once.

    The buffer holds N messages back to back, or one message with N repeated parts.
    Each leaf name maps to N byte offsets, one per message (or per repeated part), so a column
    of N values lands with one numpy assignment whatever the strings before it: robots named
    ``robot9`` and ``robot10`` have layouts of different lengths and still share one write.
    Build it with :meth:`concat` (N messages back to back, e.g. one per robot) or
    :meth:`repeated` (the parts of one message, e.g. the transforms of one ``TFMessage``).

    :param template: the buffer with every string and constant in place.
    :param leaves: leaf name -> ``(offsets (N,), numpy dtype, values per leaf k)``.
    :param starts: ``(M + 1,)`` message boundaries in the buffer.
    """

    def __init__(self, template: bytes, leaves: Mapping[str, Tuple[np.ndarray, str, int]],
                 starts: np.ndarray) -> None:
        self.template = np.frombuffer(template, dtype=np.uint8)
        self.starts = np.asarray(starts, dtype=np.int64)
        self._leaves = {}
        # A leaf of at most _PACKED values in all (a base's pose, a stamp) can be written with
        # struct, at a fraction of numpy's cost for so few values, the same bytes: encode does
        # so when every column given is such a leaf (one robot's odom, not a scan's ranges).
        self._packers: Dict[str, Tuple[List[Tuple[int, Any]], int]] = {}
        for name, (offsets, dtype, k) in leaves.items():
            dtype = np.dtype(dtype)
            width = dtype.itemsize * k
            offsets = np.asarray(offsets, dtype=np.int64)
            index = offsets[:, None] + np.arange(width)
            self._leaves[name] = (index, dtype, k)
            code = STRUCT_CODES.get((dtype.kind, dtype.itemsize))
            if code is not None and offsets.size * k <= _PACKED:
                self._packers[name] = ([(int(o), struct.Struct('<' + code * k))
                                        for o in offsets.tolist()], k)

    @classmethod
    def concat(cls, layouts: List[FixedLayout]) -> 'ScatterLayout':
        """
        Lay N messages of one type back to back; every leaf of the first must be in all.

        :param layouts: one :class:`FixedLayout` per message.
        :raises CdrError: if the layouts do not share their numeric leaves.
        """
        sizes = np.array([layout.size for layout in layouts], dtype=np.int64)
        starts = np.concatenate([[0], np.cumsum(sizes)])
        leaves = {}
        for path, (_, dtype, k) in layouts[0].leaves.items():
            try:
                offsets = [start + layout.leaves[path][0]
                           for start, layout in zip(starts.tolist(), layouts)]
            except KeyError:
                raise CdrError(f"layouts differ: '{path}' is not in all of them") from None
            leaves[path] = (np.array(offsets), dtype, k)
        return cls(b''.join(layout.template for layout in layouts), leaves, starts)

    @classmethod
    def repeated(cls, layout: FixedLayout, pattern: str, count: int) -> 'ScatterLayout':
        """
        Address the ``count`` repeated parts of one message, e.g. ``transforms[{}].``.

        :param layout: the message's layout (its template has ``count`` parts).
        :param pattern: the leaf prefix with ``{}`` for the part's index.
        :param count: the number of parts.
        :returns: leaves named by the part of the path after the prefix.
        """
        first = pattern.format(0)
        leaves = {}
        for path, (_, dtype, k) in layout.leaves.items():
            if path.startswith(first):
                rest = path[len(first):]
                offsets = [layout.leaves[pattern.format(i) + rest][0] for i in range(count)]
                leaves[rest] = (np.array(offsets), dtype, k)
        return cls(layout.template, leaves, np.array([0, layout.size]))

    def leaf(self, name: str) -> Tuple[np.ndarray, np.dtype, int]:
        """
        Return a leaf's ``(offsets (N,), dtype, values per leaf k)``.

        :param name: the leaf name.
        :raises CdrError: on an unknown leaf name.
        """
        try:
            index, dtype, k = self._leaves[name]
        except KeyError:
            raise CdrError(f"no numeric field '{name}' in this layout") from None
        return index[:, 0], dtype, k

    def encode(self, columns: Mapping[str, Any]) -> np.ndarray:
        """
        Return a copy of the template with the columns written in.

        :param columns: leaf name -> scalar, ``(N,)`` or ``(N, k)`` values.
        :raises CdrError: on an unknown leaf name.
        """
        packers = self._packers
        if all(name in packers for name in columns):
            try:
                return self._pack(columns)
            except (struct.error, OverflowError, ValueError, TypeError):
                pass  # a value struct will not take as numpy does (a float32 overflow): numpy
        buf = self.template.copy()
        for name, column in columns.items():
            self._write(buf, name, column)
        return buf

    def _write(self, buf: np.ndarray, name: str, column: Any) -> None:
        """Write one leaf's values into ``buf`` with numpy."""
        try:
            index, dtype, k = self._leaves[name]
        except KeyError:
            raise CdrError(f"no numeric field '{name}' in this layout") from None
        values = np.broadcast_to(np.asarray(column, dtype=dtype).reshape(-1, k),
                                 (index.shape[0], k))
        buf[index] = np.ascontiguousarray(values).view(np.uint8).reshape(index.shape)

    def _pack(self, columns: Mapping[str, Any]) -> np.ndarray:
        """Return what :meth:`encode` returns, the leaves packed with struct."""
        buf = bytearray(self.template.tobytes())
        packers = self._packers
        for name, column in columns.items():
            spots, k = packers[name]
            flat = column.ravel().tolist() if isinstance(column, np.ndarray) else \
                list(column) if isinstance(column, (list, tuple)) else [column]
            if len(flat) != len(spots) * k:
                if len(flat) != k:
                    raise ValueError("not the leaf's shape")
                flat = flat * len(spots)  # one value (or k) for every message, as numpy's
            for j, (offset, packer) in enumerate(spots):
                packer.pack_into(buf, offset, *flat[j * k:(j + 1) * k])
        return np.frombuffer(buf, dtype=np.uint8)


#: numpy (kind, itemsize) -> struct code, for :class:`ScatterLayout`'s packed leaves.
STRUCT_CODES = {('f', 4): 'f', ('f', 8): 'd', ('i', 1): 'b', ('i', 2): 'h', ('i', 4): 'i',
                ('i', 8): 'q', ('u', 1): 'B', ('u', 2): 'H', ('u', 4): 'I', ('u', 8): 'Q',
                ('b', 1): '?'}
#: The most values a leaf may hold in all to be packed with struct.
_PACKED = 8


# --------------------------------------------------------------------------- field reader

class Columns(NamedTuple):
    """
    Chosen fields of many records of one message type, decoded at once by :class:`FieldReader`.

    :param ok: ``(n,)`` bool, whether each record deserializes as the type (as rclpy would).
    :param values: field path -> ``(n,)`` array for a number, ``(n, m)`` array (zero beyond each
        record's length) for a sequence or fixed array of numbers, a list of ``n`` str for a
        string and of ``n`` tuples of str for strings; zero or empty where not ``ok``.
    :param counts: for sequences and arrays, field path -> ``(n,)`` element counts.
    """

    ok: np.ndarray
    values: Dict[str, Any]
    counts: Dict[str, np.ndarray]


_STRING_TYPES = ('string', 'wstring')


class FieldReader:
    """
    Decode chosen fields of many CDR_LE records of one message type at once, with numpy.

    The records are walked field by field in step: each field moves all the records' read
    positions at once (aligned as CDR aligns it, past the strings and sequences each record
    has). A record deserializes, as rclpy's Fast CDR does, when its header is ``00 01`` (CDR_LE)
    and every field lies within its bytes; as rclpy reads them, strings end at their first NUL
    and read as UTF-8 with invalid bytes replaced, and a ``bool`` byte other than 0 is true.
    Sequences of messages (``nav_msgs/Path``) are not handled: decode those with rclpy.

    :param type_name: the message type, e.g. ``nav_msgs/msg/Odometry``.
    :param paths: the fields to decode, dotted (``pose.pose.position.x``, ``name``); a field
        inside a fixed array of messages is indexed (``transforms[0].header.stamp.sec``).
    :raises CdrError: on a field the type does not have or that is not a number, string or a
        sequence of them, or a type holding a sequence of messages or a wstring.
    """

    def __init__(self, type_name: str, paths: Sequence[str]) -> None:
        self.type_name = full_type_name(type_name)
        self.paths = tuple(paths)
        self._ops: List[Tuple[str, Optional[str], int, int, Optional[str]]] = []
        self._program(self.type_name, '')
        have = {op[4] for op in self._ops if op[4] is not None}
        for path in self.paths:
            if path not in have:
                raise CdrError(f"{self.type_name} has no field '{path}' of numbers or strings")
        wanted = set(self.paths)
        self._ops = [op[:4] + ((op[4],) if op[4] in wanted else (None,)) for op in self._ops]

    def _program(self, type_name: str, prefix: str) -> None:
        """Flatten the type into ops ``(kind, primitive, size, count, path)`` in wire order."""
        for f in _fields(type_name):
            path = prefix + f.name
            if f.type == 'wstring':
                raise CdrError(f"{self.type_name}: '{path}' is a wstring, not read here")
            if not f.is_primitive:
                if f.array is None:
                    self._program(f.type, path + '.')
                elif f.array >= 0:
                    for i in range(f.array):
                        self._program(f.type, f'{path}[{i}].')
                else:
                    raise CdrError(f"{self.type_name}: '{path}' is a sequence of messages, "
                                   'not read here')
                continue
            size = 4 if f.type == 'string' else _PRIMITIVES[f.type][1]
            kind = 'one' if f.array is None else 'array' if f.array >= 0 else 'sequence'
            self._ops.append((kind, f.type, size, max(f.array or 0, 0), path))

    def read(self, buf: np.ndarray, starts: np.ndarray, sizes: np.ndarray) -> Columns:
        """
        Decode the records ``buf[starts[i]:starts[i] + sizes[i]]``.

        :param buf: uint8 buffer holding the records; each record lies within it.
        :param starts: offset of each record (its encapsulation header) in ``buf``.
        :param sizes: byte size of each record.
        """
        starts = np.asarray(starts, dtype=np.int64)
        sizes = np.asarray(sizes, dtype=np.int64)
        # Padded so that a position of a refused record (kept at 0) can always be read.
        padded = np.concatenate([np.asarray(buf, dtype=np.uint8).reshape(-1),
                                 np.zeros(8, dtype=np.uint8)])
        walk = _Walk(padded, starts + 4, starts + sizes,
                     encapsulation_kinds(padded, starts, sizes) == CDR_LE)
        values: Dict[str, Any] = {}
        counts: Dict[str, np.ndarray] = {}
        for kind, ptype, size, count, path in self._ops:
            if kind == 'one':
                got = walk.string(walk.ok) if ptype == 'string' else walk.number(
                    ptype, size, 1, walk.ok)
                if path is not None:
                    values[path] = got if ptype == 'string' else got[0][:, 0]
                continue
            n_items = walk.count(size) if kind == 'sequence' else count
            if ptype == 'string':
                got = walk.strings(np.broadcast_to(n_items, starts.shape))
            else:
                got = walk.number(ptype, size, n_items, walk.ok)
            if path is not None:
                values[path], counts[path] = got
        ok = walk.ok
        for path, value in values.items():
            if isinstance(value, np.ndarray):
                value[~ok] = 0
            else:
                values[path] = [v if k else type(v)() for v, k in zip(value, ok.tolist())]
        for path in counts:
            counts[path] = np.where(ok, counts[path], 0)
        return Columns(ok, values, counts)


class _Walk:
    """The read positions of many records, moved field by field (see :class:`FieldReader`)."""

    def __init__(self, buf: np.ndarray, origin: np.ndarray, end: np.ndarray,
                 ok: np.ndarray) -> None:
        self.buf = buf
        self.origin = origin  # alignment counts from the end of the 4-byte header
        self.end = end
        self.ok = ok.copy()
        self.pos = origin.copy()

    def _align(self, size: int, where: np.ndarray) -> None:
        if size > 1:
            rel = self.pos - self.origin
            self.pos = np.where(where, self.origin + ((rel + size - 1) & ~(size - 1)), self.pos)

    def _fits(self, nbytes: np.ndarray, where: np.ndarray) -> np.ndarray:
        """Refuse the records of ``where`` with fewer than ``nbytes`` left; return the rest."""
        self.ok &= ~where | (nbytes <= self.end - self.pos)
        return where & self.ok

    def _u32(self, where: np.ndarray) -> np.ndarray:
        """Read a uint32 at each position of ``where`` (0 elsewhere); advance past it."""
        self._align(4, where)
        where = self._fits(np.int64(4), where)
        at = np.where(where, self.pos, 0)
        value = gather(self.buf, at, 4).view('<u4')[:, 0].astype(np.int64)
        self.pos = np.where(where, self.pos + 4, self.pos)
        return np.where(where, value, 0)

    def count(self, size: int) -> np.ndarray:
        """Read a sequence's length; refuse records whose elements would not fit."""
        n = self._u32(self.ok)
        self._align(size, self.ok & (n > 0))
        self._fits(n * size, self.ok)
        return np.where(self.ok, n, 0)

    def number(self, ptype: str, size: int, count: Any, where: np.ndarray
               ) -> Tuple[np.ndarray, np.ndarray]:
        """Read ``count`` numbers at each position (an int or ``(n,)``); return them padded."""
        fixed = int(count) if np.ndim(count) == 0 else None  # a scalar or fixed array
        count = np.broadcast_to(np.asarray(count, dtype=np.int64), self.pos.shape)
        self._align(size, where & (count > 0))
        where = self._fits(count * size, where)
        width = fixed if fixed is not None else int(count[where].max()) if where.any() else 0
        dtype = np.dtype(_NUMPY_DTYPES[ptype])
        values = np.zeros((len(self.pos), width), dtype=dtype)
        if width:
            col = np.arange(width * size)
            inside = where[:, None] & (col < (count * size)[:, None])
            raw = self.buf[np.where(inside, self.pos[:, None] + col, 0)]
            raw[~inside] = 0
            if ptype == 'bool':  # any byte but 0 is true, as rclpy reads it
                values = raw != 0
            else:
                values = raw.view(dtype).reshape(len(self.pos), width)
        self.pos = np.where(where, self.pos + count * size, self.pos)
        return values, np.where(where, count, 0)

    def string(self, where: np.ndarray) -> List[str]:
        """Read one string at each position of ``where`` (``''`` elsewhere)."""
        length = self._u32(where)
        where = self._fits(length, where)
        texts = [''] * len(self.pos)
        cache: Dict[bytes, str] = {}
        for i in np.flatnonzero(where & (length > 0)).tolist():
            raw = self.buf[self.pos[i]:self.pos[i] + length[i]].tobytes()
            text = cache.get(raw)
            if text is None:
                text = cache[raw] = raw.split(b'\0', 1)[0].decode('utf-8', 'replace')
            texts[i] = text
        self.pos = np.where(where, self.pos + length, self.pos)
        return texts

    def strings(self, count: np.ndarray) -> Tuple[List[Tuple[str, ...]], np.ndarray]:
        """Read ``count`` strings at each record (a string takes 4 bytes at least)."""
        self._fits(count * 4, self.ok)
        count = np.where(self.ok, count, 0)
        columns = []
        for k in range(int(count.max()) if count.size else 0):
            columns.append(self.string(self.ok & (count > k)))
        rows = [tuple(col[i] for col in columns[:c]) for i, c in enumerate(count.tolist())]
        return rows, count
