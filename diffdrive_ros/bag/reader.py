"""
Read rosbag2 MCAP bags: a bag directory or a bare ``.mcap`` file.

Reads what ``ros2 bag record`` (Jazzy and older, v8 numeric or v9 QoS), ``rosbags``,
``mcap-ros2-support`` and :class:`~diffdrive_ros.bag.writer.BagWriter` write: uncompressed, zstd
and lz4 chunks, unchunked messages, and files without a summary section (a recorder that was
killed), which are read chunk by chunk with a warning that the bag was not closed.

Damage keeps everything readable: a truncated file keeps every record before the cut; a chunk
that fails its CRC or its size, does not decompress or names an unknown compression loses its
messages only; a message whose receive time lies outside its chunk's time range (or past 2^63
ns) is dropped; a damaged ``metadata.yaml`` is set aside for the ``.mcap`` files. Sizes read
from the file never size an allocation before the bytes exist (decompression goes piece by
piece, index offsets are checked unsigned). :attr:`BagReader.lost_messages` says how many
messages were lost, counted once per reader however many times it is read, and
``strict=True`` makes damage a :class:`~diffdrive_ros.bag.errors.BagCorruptError` instead.

:meth:`BagReader.read_twist` is the fast path for replay: it pulls the Twist / TwistStamped
records of one topic out of each chunk with numpy, without a Python object per message.
"""

from dataclasses import dataclass
import functools
import importlib
import mmap
from pathlib import Path
import struct
from typing import (
    Any, Dict, Iterable, Iterator, List, Mapping, NamedTuple, Optional, Sequence, Tuple, Union)
import warnings as warnings_mod
import zlib

from diffdrive_ros.bag import cdr
from diffdrive_ros.bag import schema as schema_mod
from diffdrive_ros.bag.errors import (
    BagCorruptError, BagError, BagNotFoundError, NotMcapError, UnknownMessageTypeError)
from diffdrive_ros.core.text import peer_text
import numpy as np
import yaml

MAGIC = b'\x89MCAP0\r\n'
_OPCODES = set(range(0x01, 0x10))
_FOOTER_SIZE = 1 + 8 + 8 + 8 + 4
_U16 = struct.Struct('<H')
_U32 = struct.Struct('<I')
_U64 = struct.Struct('<Q')
_REC = struct.Struct('<BQ')
_MSG = struct.Struct('<HIQQ')
TWIST_TYPES = ('geometry_msgs/msg/Twist', 'geometry_msgs/msg/TwistStamped')
_MAX_TIME = 2 ** 63 - 1  # ns; a time past it does not fit the int64 the tools use


class BagWarning(UserWarning):
    """A bag is readable but not as it should be (not closed, damaged and not strict)."""


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag."""

    name: str
    type: str  # noqa: A003
    count: int
    serialization_format: str
    qos: Tuple[dict, ...]
    type_hash: str
    definition: str


class BagMessage(NamedTuple):
    """One message: topic, type, receive and send times (ns) and the raw CDR bytes."""

    topic: str
    type: str  # noqa: A003
    log_time_ns: int
    publish_time_ns: int
    data: bytes


class TwistBatch(NamedTuple):
    """All Twist / TwistStamped messages of one topic as arrays (``n`` messages)."""

    log_time_ns: np.ndarray
    publish_time_ns: np.ndarray
    linear: np.ndarray
    angular: np.ndarray
    stamp_ns: Optional[np.ndarray]
    type: str  # noqa: A003


class RawBatch(NamedTuple):
    """All messages of some topics as arrays; message ``i`` is ``data[starts[i]:+sizes[i]]``."""

    log_time_ns: np.ndarray
    publish_time_ns: np.ndarray
    channel: np.ndarray
    data: np.ndarray
    starts: np.ndarray
    sizes: np.ndarray

    def message(self, i: int) -> bytes:
        """Return the bytes of message ``i``."""
        s = int(self.starts[i])
        return self.data[s:s + int(self.sizes[i])].tobytes()


class FieldBatch(NamedTuple):
    """
    Chosen fields of all messages of one topic, decoded at once (:meth:`BagReader.read_fields`).

    :param log_time_ns: ``(n,)`` receive times, in file order.
    :param publish_time_ns: ``(n,)`` send times.
    :param columns: the fields; ``columns.ok`` says which messages deserialize.
    :param type: the topic's message type.
    """

    log_time_ns: np.ndarray
    publish_time_ns: np.ndarray
    columns: cdr.Columns
    type: str  # noqa: A003


@dataclass
class _Chunk:
    offset: int
    start: int
    end: int
    uncompressed_size: int
    crc: int
    compression: str
    data_offset: int
    data_size: int
    count: Optional[int] = None
    indexes: Optional[Dict[int, Tuple[int, int]]] = None
    index_damaged: bool = False


@dataclass
class _Channel:
    cid: int
    topic: str
    schema_id: int
    encoding: str
    metadata: Dict[str, str]


def _string(buf: memoryview, pos: int) -> Tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    end = pos + 4 + n
    if end > len(buf):
        raise ValueError('string runs past the record')
    return bytes(buf[pos + 4:end]).decode('utf-8'), end


def _bytes(buf: memoryview, pos: int) -> Tuple[bytes, int]:
    (n,) = _U32.unpack_from(buf, pos)
    end = pos + 4 + n
    if end > len(buf):
        raise ValueError('byte array runs past the record')
    return bytes(buf[pos + 4:end]), end


def _string_map(buf: memoryview, pos: int) -> Tuple[Dict[str, str], int]:
    (n,) = _U32.unpack_from(buf, pos)
    end = pos + 4 + n
    pos += 4
    out = {}
    while pos < end:
        k, pos = _string(buf, pos)
        v, pos = _string(buf, pos)
        out[k] = v
    return out, end


class _File:
    """One MCAP file, memory-mapped, with its records located."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            self._handle = open(path, 'rb')
        except FileNotFoundError:
            raise BagNotFoundError(f'{path}: no such file') from None
        except OSError as err:
            raise BagError(f'{path}: cannot open: {err.strerror}') from err
        size = path.stat().st_size
        if size < len(MAGIC):
            self._handle.close()
            raise NotMcapError(f'{path}: not an MCAP file ({size} bytes, no MCAP magic)')
        self._mmap = mmap.mmap(self._handle.fileno(), 0, access=mmap.ACCESS_READ)
        self.buf = memoryview(self._mmap)
        if bytes(self.buf[:8]) != MAGIC:
            self.close()
            raise NotMcapError(f'{path}: not an MCAP file (bad magic)')
        self.schemas: Dict[int, Tuple[str, str, bytes]] = {}
        self.channels: Dict[int, _Channel] = {}
        self.items: List[Tuple[str, Any]] = []  # ('chunk', _Chunk) or ('message', offset)
        self.metadata: Dict[str, Dict[str, str]] = {}
        self.statistics: Optional[Dict[str, Any]] = None
        self.profile = ''
        self.damage: Optional[str] = None
        self.closed_cleanly = False
        self._scan()

    def close(self) -> None:
        try:
            self.buf.release()
            self._mmap.close()
        except BufferError:
            pass  # a caller still holds a view; the map goes with its last reference
        self._handle.close()

    def _scan(self) -> None:
        buf = self.buf
        size = len(buf)
        data_end = size
        tail = size - len(MAGIC) - _FOOTER_SIZE
        if (tail >= 8 and bytes(buf[size - 8:]) == MAGIC and buf[tail] == 0x02):
            summary_start, _ = struct.unpack_from('<QQ', buf, tail + 9)
            if 8 <= summary_start <= tail:
                self.closed_cleanly = True
                if summary_start:
                    data_end = summary_start
                    self._parse_records(summary_start, tail, summary=True)
        self._parse_records(8, data_end if self.closed_cleanly else size, summary=False)

    def _parse_records(self, pos: int, end: int, summary: bool) -> None:
        buf = self.buf
        last_chunk: Optional[_Chunk] = None
        while pos < end:
            if pos + 9 > end:
                self._damaged(pos, f'truncated at byte {pos} (incomplete record header)')
                return
            op, length = _REC.unpack_from(buf, pos)
            body = pos + 9
            if op not in _OPCODES:
                self._damaged(pos, f'corrupt at byte {pos} (unknown record opcode 0x{op:02x})')
                return
            if body + length > end:
                self._damaged(pos, f'truncated at byte {pos} (a record of {length} bytes '
                                   f'runs past the end of the file)')
                return
            rec = buf[body:body + length]
            try:
                if op == 0x01:
                    self.profile, _ = _string(rec, 0)
                elif op == 0x02 or (op == 0x0F and not summary):
                    return  # footer / data end
                elif op == 0x03:
                    self.read_schema(rec)
                elif op == 0x04:
                    self.read_channel(rec)
                elif op == 0x05 and not summary:
                    self.items.append(('message', pos))
                elif op == 0x06 and not summary:
                    last_chunk = self._chunk(pos, rec)
                    self.items.append(('chunk', last_chunk))
                elif op == 0x07 and not summary and last_chunk is not None:
                    cid, records_len = struct.unpack_from('<HI', rec, 0)
                    if records_len > length - 6:  # a damaged index: walk the chunk instead
                        last_chunk.indexes = {}
                        last_chunk.index_damaged = True
                        last_chunk.count = None
                    elif not last_chunk.index_damaged:
                        last_chunk.count = (last_chunk.count or 0) + records_len // 16
                        if last_chunk.indexes is None:
                            last_chunk.indexes = {}
                        last_chunk.indexes[cid] = (body + 6, records_len // 16)
                elif op == 0x0B and summary:
                    self._statistics(rec)
                elif op == 0x0C and not summary:
                    name, p = _string(rec, 0)
                    self.metadata[name], _ = _string_map(rec, p)
            except (ValueError, struct.error, UnicodeDecodeError) as err:
                self._damaged(pos, f'corrupt record at byte {pos}: {err}')
                return
            pos = body + length
        if not summary and not self.closed_cleanly:
            self.damage = self.damage or None

    def _damaged(self, pos: int, text: str) -> None:
        self.damage = f'{self.path}: {text}'
        self.damage_offset = pos

    def read_schema(self, rec: memoryview) -> None:
        """Add the Schema record ``rec`` (its body); raises ValueError if it is malformed."""
        (sid,) = _U16.unpack_from(rec, 0)
        name, p = _string(rec, 2)
        encoding, p = _string(rec, p)
        data, _ = _bytes(rec, p)
        self.schemas[sid] = (name, encoding, data)

    def read_channel(self, rec: memoryview) -> None:
        """Add the Channel record ``rec`` (its body); raises ValueError if it is malformed."""
        cid, sid = struct.unpack_from('<HH', rec, 0)
        topic, p = _string(rec, 4)
        encoding, p = _string(rec, p)
        meta, _ = _string_map(rec, p)
        self.channels[cid] = _Channel(cid, topic, sid, encoding, meta)

    def _chunk(self, pos: int, rec: memoryview) -> _Chunk:
        start, end, usize, crc = struct.unpack_from('<QQQI', rec, 0)
        compression, p = _string(rec, 28)
        (csize,) = _U64.unpack_from(rec, p)
        if p + 8 + csize > len(rec):
            raise ValueError('chunk data runs past the record')
        return _Chunk(pos, start, end, usize, crc, compression, pos + 9 + p + 8, csize)

    def _statistics(self, rec: memoryview) -> None:
        count, _, _, _, _, _, start, end = struct.unpack_from('<QHIIIIQQ', rec, 0)
        (n,) = _U32.unpack_from(rec, 42)
        per = {}
        for i in range(n // 10):
            cid, c = struct.unpack_from('<HQ', rec, 46 + 10 * i)
            per[cid] = c
        self.statistics = {'message_count': count, 'start': start, 'end': end, 'channels': per}

    def chunk_data(self, chunk: _Chunk) -> bytes:
        """Return a chunk's records, decompressed and checked; raises ValueError on damage."""
        raw = self.buf[chunk.data_offset:chunk.data_offset + chunk.data_size]
        if chunk.compression == '':
            data = bytes(raw)  # a copy: nothing handed out refers to the file map
        elif chunk.compression in ('zstd', 'lz4'):
            data = _decompress(chunk.compression, raw, chunk.uncompressed_size)
        else:
            raise ValueError(f"unsupported chunk compression '{chunk.compression}'")
        if len(data) != chunk.uncompressed_size:
            raise ValueError(f'chunk holds {len(data)} bytes, its header says '
                             f'{chunk.uncompressed_size}')
        if chunk.crc and zlib.crc32(data) != chunk.crc:
            raise ValueError('chunk CRC mismatch')
        return data


class BagReader:
    """
    Read a rosbag2 MCAP bag (a directory with ``metadata.yaml`` or a bare ``.mcap``).

    Use as a context manager::

        with BagReader('my_bag') as bag:
            for msg in bag.messages(topics=['/cmd_vel']):
                print(msg.log_time_ns, bag.decode(msg))

    :param path: bag directory or ``.mcap`` file.
    :param strict: make damage (truncation, a bad chunk) an error instead of a warning.
    :raises BagNotFoundError: if the path does not exist or holds no ``.mcap``.
    :raises NotMcapError: if a file is not MCAP.
    :raises BagCorruptError: on damage found while opening, in strict mode.
    """

    def __init__(self, path: Union[str, Path], *, strict: bool = False) -> None:
        self.path = Path(path)
        self.strict = strict
        self.metadata: Optional[dict] = None
        self.warnings: List[str] = []
        self.lost_messages = 0
        self._lost_unknown = False
        self._failed: set = set()  # damaged chunks and records counted already
        self._chunk_damage: Optional[str] = None
        self._files: List[_File] = []
        self._delivered = 0
        self._open()

    # ------------------------------------------------------------------ opening

    def _mcap_paths(self) -> List[Path]:
        path = self.path
        if not path.exists():
            raise BagNotFoundError(f'{path}: no such file or directory')
        if path.is_file():
            return [path]
        meta_path = path / 'metadata.yaml'
        if meta_path.is_file():
            self.metadata = self._read_metadata(meta_path)
        if self.metadata is not None:
            storage = self.metadata.get('storage_identifier', 'mcap')
            if storage != 'mcap':
                if not any(path.glob('*.mcap')):
                    raise NotMcapError(f"{path}: storage '{storage}' is not mcap")
                self._metadata_damage(f"{meta_path}: storage '{storage}' is not mcap, but the "
                                      'directory holds .mcap files; reading them')
            names = self.metadata.get('relative_file_paths') or []
            files = [path / n for n in names if Path(n).name == n]  # no paths outside the bag
            existing = [f for f in files if f.is_file()]
            if existing:
                return existing
        files = sorted(path.glob('*.mcap'))
        if not files:
            raise BagNotFoundError(f'{path}: no .mcap file in the bag directory')
        return files

    def _read_metadata(self, meta_path: Path) -> Optional[dict]:
        """
        Return the ``rosbag2_bagfile_information`` of ``metadata.yaml``, or None if damaged.

        A damaged file is a warning (the ``.mcap`` files hold what the tools need), or a
        :class:`BagCorruptError` in strict mode. Fields of the wrong type are dropped.
        """
        try:
            doc = schema_mod.load_yaml(meta_path.read_text(encoding='utf-8'))
            info = doc['rosbag2_bagfile_information']
            if not isinstance(info, dict):
                raise TypeError('rosbag2_bagfile_information is not a mapping')
        except (OSError, yaml.YAMLError, TypeError, KeyError, UnicodeDecodeError) as err:
            self._metadata_damage(
                f'{meta_path}: not a rosbag2 metadata file ({type(err).__name__}: '
                f'{str(err).splitlines()[0] if str(err) else "empty"}); reading the .mcap '
                'files of the directory')
            return None
        kinds = {'storage_identifier': str, 'relative_file_paths': list, 'version': int,
                 'message_count': int, 'topics_with_message_count': list}
        wrong = sorted(k for k, kind in kinds.items()
                       if k in info and (not isinstance(info[k], kind)
                                         or isinstance(info[k], bool)))
        paths = info.get('relative_file_paths')
        if isinstance(paths, list) and not all(isinstance(n, str) for n in paths):
            wrong.append('relative_file_paths')
        if isinstance(info.get('message_count'), int) and info['message_count'] < 0:
            wrong.append('message_count')
        if wrong:
            wrong = sorted(set(wrong))
            self._metadata_damage(f"{meta_path}: bad {', '.join(wrong)}; ignored")
            info = {k: v for k, v in info.items() if k not in wrong}
        return info

    def _metadata_damage(self, text: str) -> None:
        """Warn about a damaged metadata.yaml, or raise in strict mode."""
        if self.strict:
            raise BagCorruptError(text)
        self._warn(text)

    def _open(self) -> None:
        for p in self._mcap_paths():
            f = _File(p)
            self._files.append(f)
            if not f.closed_cleanly:
                self._warn(f'{p}: the bag was not closed (no summary section); reading the '
                           'chunks in sequence')
            if f.damage:
                if self.strict:
                    self.close()
                    raise BagCorruptError(f.damage)
                self._warn(f.damage)
        self._build_topics()

    def _warn(self, text: str) -> None:
        text = ' '.join(text.split())  # one line, whatever the error texts held
        self.warnings.append(text)
        warnings_mod.warn(text, BagWarning, stacklevel=3)

    def _build_topics(self) -> None:
        self._channel_topic: List[Dict[int, Tuple[str, str]]] = []
        topics: Dict[str, dict] = {}
        qos_by_topic = {}
        version = (self.metadata or {}).get('version', 9)
        if self.metadata:
            for entry in self.metadata.get('topics_with_message_count') or []:
                tm = entry.get('topic_metadata') if isinstance(entry, dict) else None
                if isinstance(tm, dict) and isinstance(tm.get('name'), str):
                    qos_by_topic[tm['name']] = tm.get('offered_qos_profiles')
        for f in self._files:
            table = {}
            counts = self._counts(f)
            for cid, ch in f.channels.items():
                name, enc, data = f.schemas.get(ch.schema_id, ('', '', b''))
                try:
                    msgtype = schema_mod.full_type_name(name) if name else ''
                except schema_mod.SchemaError:
                    msgtype = name
                table[cid] = (ch.topic, msgtype)
                info = topics.setdefault(ch.topic, {
                    'type': msgtype, 'count': 0, 'format': ch.encoding,
                    'qos': self._qos(f, ch, qos_by_topic.get(ch.topic), version),
                    'hash': ch.metadata.get('topic_type_hash', ''),
                    'definition': data.decode('utf-8', 'replace')})
                info['count'] += counts.get(cid, 0)
            self._channel_topic.append(table)
        self.topics: Dict[str, TopicInfo] = {
            name: TopicInfo(name, i['type'], i['count'], i['format'], tuple(i['qos']),
                            i['hash'], i['definition'])
            for name, i in topics.items()}

    def _qos(self, f: _File, ch: _Channel, from_yaml: Any, version: int) -> List[dict]:
        text = ch.metadata.get('offered_qos_profiles')
        try:
            if text:
                return schema_mod.parse_qos_profiles(text)
            return schema_mod.parse_qos_profiles(from_yaml)
        except (ValueError, TypeError, AttributeError, KeyError) as err:
            self._warn(f"{f.path}: topic '{peer_text(ch.topic)}': bad offered_qos_profiles "
                       f'({err}); '
                       'using the default')
            return []

    def _counts(self, f: _File) -> Dict[int, int]:
        if f.statistics is not None:
            return dict(f.statistics['channels'])
        counts: Dict[int, int] = {}
        for batch in self._iter_file_raw(f, None, count_only=True):
            for cid, n in zip(*np.unique(batch[0], return_counts=True)):
                counts[int(cid)] = counts.get(int(cid), 0) + int(n)
        return counts

    # ------------------------------------------------------------------ context manager

    def __enter__(self) -> 'BagReader':
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        """Release the files."""
        for f in self._files:
            f.close()
        self._files = []

    # ------------------------------------------------------------------ summary

    @property
    def mcap_paths(self) -> List[Path]:
        """Return the MCAP files of the bag."""
        return [f.path for f in self._files]

    @property
    def closed_cleanly(self) -> bool:
        """Whether every file has its summary section (the recorder finished)."""
        return all(f.closed_cleanly for f in self._files)

    @property
    def damage(self) -> Optional[str]:
        """Return the first damage found so far (file and problem), or ``None``."""
        for f in self._files:
            if f.damage:
                return f.damage
        return self._chunk_damage

    @property
    def message_count(self) -> int:
        """Return the number of messages (those readable, for a damaged bag)."""
        return sum(t.count for t in self.topics.values())

    def _time_range(self) -> Tuple[int, int]:
        starts, ends = [], []
        for f in self._files:
            if f.statistics is not None and f.statistics['message_count']:
                starts.append(f.statistics['start'])
                ends.append(f.statistics['end'])
            else:
                for kind, item in f.items:
                    if kind == 'chunk':
                        starts.append(item.start)
                        ends.append(item.end)
                    else:
                        (log,) = _U64.unpack_from(f.buf, item + 9 + 6)
                        starts.append(log)
                        ends.append(log)
        return (min(starts), max(ends)) if starts else (0, 0)

    @property
    def start_time_ns(self) -> int:
        """Return the earliest receive time (ns)."""
        return self._time_range()[0]

    @property
    def end_time_ns(self) -> int:
        """Return the latest receive time (ns)."""
        return self._time_range()[1]

    @property
    def duration_ns(self) -> int:
        """Return the end minus the start time (ns)."""
        start, end = self._time_range()
        return end - start

    def expected_message_count(self) -> Optional[int]:
        """Return the message count the writer recorded (statistics or metadata.yaml), if any."""
        total = 0
        for f in self._files:
            if f.statistics is None:
                if self.metadata and 'message_count' in self.metadata:
                    return int(self.metadata['message_count'])
                return None
            total += f.statistics['message_count']
        return total

    # ------------------------------------------------------------------ reading

    def _chunk_failed(self, f: _File, chunk: _Chunk, err: Exception) -> None:
        """Count a damaged chunk's messages as lost, once per reader whatever the passes."""
        key = (str(f.path), chunk.offset)
        if key in self._failed:
            return
        self._failed.add(key)
        text = f'{f.path}: damaged chunk at byte {chunk.offset}: {err}'
        if self.strict:
            raise BagCorruptError(text)
        if chunk.count is not None:
            self.lost_messages += chunk.count
        else:
            self._lost_unknown = True
        if self._chunk_damage is None:
            self._chunk_damage = text
        self._warn(text)

    def _bad_records(self, f: _File, where: int, count: int, why: str) -> None:
        """Count ``count`` messages of a chunk (or record) as lost, once per reader."""
        key = (str(f.path), where, why)
        if key in self._failed:
            return
        self._failed.add(key)
        text = f'{f.path}: {count} messages at byte {where} {why}; dropped as damaged'
        if self.strict:
            raise BagCorruptError(text)
        self.lost_messages += count
        if self._chunk_damage is None:
            self._chunk_damage = text
        self._warn(text)

    def _iter_file_raw(self, f: _File, wanted: Optional[set], count_only: bool = False
                       ) -> Iterator[Tuple[np.ndarray, ...]]:
        """
        Yield per-chunk arrays ``(channel, log, publish, buf, starts, sizes)``.

        Messages that contradict their chunk (a receive time outside the chunk's time range,
        a time past 2^63 ns, bytes past the chunk's end) are dropped and counted as lost.
        """
        for kind, item in f.items:
            if kind == 'message':
                op, length = _REC.unpack_from(f.buf, item)
                cid, _, log, pub = _MSG.unpack_from(f.buf, item + 9)
                if wanted is None or cid in wanted:
                    if log > _MAX_TIME or pub > _MAX_TIME:
                        if not count_only:
                            self._bad_records(f, item, 1, 'have a time past 2^63 ns')
                        continue
                    data = np.frombuffer(bytes(f.buf[item + 31:item + 9 + length]),
                                         dtype=np.uint8)
                    yield (np.array([cid]), np.array([log], dtype=np.int64),
                           np.array([pub], dtype=np.int64), data,
                           np.array([0]), np.array([length - 22]))
                continue
            if wanted is not None and item.count == 0:
                continue
            try:
                data = f.chunk_data(item)
                parsed = _chunk_messages(np.frombuffer(data, dtype=np.uint8), f, wanted, item)
            except (ValueError, struct.error) as err:
                if not count_only:
                    self._chunk_failed(f, item, err)
                continue
            if parsed is None:
                continue
            cids, log, pub, arr, starts, sizes = parsed
            bad = ((log < item.start) | (log > item.end) | (log > _MAX_TIME)
                   | (pub > _MAX_TIME) | (sizes < 0) | (starts + sizes > len(arr)))
            if np.any(bad):
                if not count_only:
                    self._bad_records(f, item.offset, int(np.count_nonzero(bad)),
                                      "have receive times outside their chunk's time range")
                keep = ~bad
                cids, log, pub, starts, sizes = (
                    cids[keep], log[keep], pub[keep], starts[keep], sizes[keep])
            # checked above: every time fits int64, so a view reinterprets it without a copy
            yield (cids.astype(np.int64, copy=False), log.view(np.int64), pub.view(np.int64),
                   arr, starts, sizes)

    def _resolve(self, topics: Optional[Iterable[str]]) -> Optional[set]:
        if topics is None:
            return None
        topics = list(topics)
        unknown = [t for t in topics if t not in self.topics]
        if unknown:
            have = peer_text(', '.join(sorted(self.topics)) or 'none', 2000)
            raise BagError(f"{self.path}: no topic {peer_text(', '.join(unknown))} "
                           f'(topics: {have})')
        return set(topics)

    def read_raw(self, topics: Optional[Iterable[str]] = None) -> RawBatch:
        """
        Return every message of ``topics`` (default all) as arrays, in file order.

        :raises BagError: on an unknown topic; :class:`BagCorruptError` on damage if strict.
        """
        names = self._resolve(topics)
        logs, pubs, chans, datas, starts, sizes = [], [], [], [], [], []
        base = 0
        for k, f in enumerate(self._files):
            wanted = None if names is None else {
                cid for cid, (t, _) in self._channel_topic[k].items() if t in names}
            for cid, log, pub, buf, st, sz in self._iter_file_raw(f, wanted):
                packed, new_starts = _pack(buf, st, sz)
                logs.append(log)
                pubs.append(pub)
                chans.append(cid + (k << 16))
                datas.append(packed)
                starts.append(new_starts + base)
                sizes.append(sz)
                base += len(packed)
        self._after_read(sum(len(x) for x in logs), names is None)

        def cat(parts: list, dtype: Any) -> np.ndarray:
            return np.concatenate(parts).astype(dtype) if parts else np.empty(0, dtype=dtype)

        return RawBatch(cat(logs, np.int64), cat(pubs, np.int64), cat(chans, np.int64),
                        cat(datas, np.uint8), cat(starts, np.int64), cat(sizes, np.int64))

    def read_twist(self, topic: str) -> TwistBatch:
        """
        Return all Twist or TwistStamped messages of ``topic`` as arrays (numpy fast path).

        :raises BagError: on an unknown topic or one whose type is not Twist / TwistStamped.
        """
        self._resolve([topic])
        msgtype = self.topics[topic].type
        if msgtype not in TWIST_TYPES:
            raise BagError(f"{self.path}: topic '{peer_text(topic)}' has type "
                           f'{peer_text(msgtype)}, not '
                           f"{' or '.join(TWIST_TYPES)}")
        stamped = msgtype.endswith('TwistStamped')
        parts = []
        total = 0
        for k, f in enumerate(self._files):
            wanted = {cid for cid, (t, _) in self._channel_topic[k].items() if t == topic}
            for _, log, pub, buf, st, sz in self._iter_file_raw(f, wanted):
                try:
                    lin, ang, stamp = cdr.twist_records(buf, st, sz, stamped)
                except cdr.CdrError as err:
                    raise BagCorruptError(f'{f.path}: topic {peer_text(topic)}: {err}') from err
                parts.append((log, pub, lin, ang, stamp))
                total += len(log)
        self._after_read(total, False)
        if not parts:
            e = np.empty(0, dtype=np.int64)
            return TwistBatch(e, e.copy(), np.empty((0, 3)), np.empty((0, 3)),
                              e.copy() if stamped else None, msgtype)
        return TwistBatch(
            np.concatenate([p[0] for p in parts]).astype(np.int64),
            np.concatenate([p[1] for p in parts]).astype(np.int64),
            np.concatenate([p[2] for p in parts]), np.concatenate([p[3] for p in parts]),
            np.concatenate([p[4] for p in parts]) if stamped else None, msgtype)

    def read_fields(self, fields: Mapping[str, Sequence[str]], *, refuse: bool = False
                    ) -> Dict[str, FieldBatch]:
        """
        Decode chosen fields of every message of some topics with numpy, in one pass.

        What :meth:`decode` gives field by field, without a Python object per message: for
        each topic, :class:`~diffdrive_ros.bag.cdr.FieldReader` over its type. A message that
        would not :meth:`decode` (not CDR_LE, too short, a length past its end, a message of
        another type on the topic) is marked in ``columns.ok``, or with ``refuse`` raised as
        :meth:`decode` raises it.

        :param fields: topic -> field paths of its type (``pose.pose.position.x``, ``name``).
        :param refuse: raise on the first message (of the first topic that has one) that does
            not deserialize, instead of marking it.
        :returns: topic -> its messages' fields.
        :raises BagError: on an unknown topic; :class:`BagCorruptError` on damage if strict,
            or on a message that does not deserialize if ``refuse``;
            :class:`UnknownMessageTypeError` if a topic's ``.msg`` definition is not installed.
        :raises cdr.CdrError: on a field the topic's type has not, or cannot be read so.
        """
        self._resolve(fields)
        readers = {}
        for topic, paths in fields.items():
            try:
                readers[topic] = cdr.FieldReader(self.topics[topic].type, paths)
            except schema_mod.SchemaError as err:
                raise UnknownMessageTypeError(
                    f"{self.path}: topic '{peer_text(topic)}': message type "
                    f"'{peer_text(self.topics[topic].type)}' "
                    f'is not installed ({err})') from err
        raw = self.read_raw(list(fields))
        table = {cid + (k << 16): pair for k, channels in enumerate(self._channel_topic)
                 for cid, pair in channels.items()}
        chans, which = np.unique(raw.channel, return_inverse=True)
        chans = chans.tolist()
        out = {}
        for topic, reader in readers.items():
            msgtype = self.topics[topic].type
            on = [i for i, c in enumerate(chans) if table[c][0] == topic]
            typed = [i for i in on if table[chans[i]][1] == msgtype]
            mine = np.flatnonzero(np.isin(which, on))
            columns = reader.read(raw.data, raw.starts[mine], raw.sizes[mine])
            columns.ok[~np.isin(which[mine], typed)] = False
            if refuse and not columns.ok.all():
                k = int(mine[np.argmin(columns.ok)])
                pair = table[chans[which[k]]]
                self.decode(BagMessage(pair[0], pair[1], int(raw.log_time_ns[k]),
                                       int(raw.publish_time_ns[k]), raw.message(k)))
                raise BagCorruptError(f"{self.path}: topic '{peer_text(topic)}': a message at "
                                      f'{int(raw.log_time_ns[k])} ns does not deserialize as '
                                      f'{peer_text(msgtype)}')
            out[topic] = FieldBatch(raw.log_time_ns[mine], raw.publish_time_ns[mine], columns,
                                    msgtype)
        return out

    def messages(self, topics: Optional[Iterable[str]] = None) -> Iterator[BagMessage]:
        """
        Yield the messages of ``topics`` (default all) in file order.

        :raises BagError: on an unknown topic; :class:`BagCorruptError` on damage if strict.
        """
        names = self._resolve(topics)
        delivered = 0
        for k, f in enumerate(self._files):
            table = self._channel_topic[k]
            wanted = None if names is None else {
                cid for cid, (t, _) in table.items() if t in names}
            for cids, log, pub, buf, st, sz in self._iter_file_raw(f, wanted):
                raw = buf.tobytes()
                for cid, lt, pt, s, n in zip(cids.tolist(), log.tolist(), pub.tolist(),
                                             st.tolist(), sz.tolist()):
                    topic, msgtype = table.get(cid, (f'<channel {cid}>', ''))
                    delivered += 1
                    yield BagMessage(topic, msgtype, lt, pt, raw[s:s + n])
        self._after_read(delivered, names is None)

    def _after_read(self, delivered: int, everything: bool) -> None:
        if everything:
            expected = self.expected_message_count()
            if expected is not None and expected > delivered:
                self.lost_messages = max(self.lost_messages, expected - delivered)

    # ------------------------------------------------------------------ decoding

    def decode(self, message: BagMessage) -> Any:
        """
        Deserialize a message into an instance of its installed rclpy message class.

        :raises UnknownMessageTypeError: if the type's Python class is not installed.
        :raises BagCorruptError: if the data does not deserialize as that type.
        """
        cls = message_class(message.type) if message.type else None
        if cls is None:
            raise UnknownMessageTypeError(
                f"{self.path}: topic '{peer_text(message.topic)}': message type "
                f"'{peer_text(message.type)}' is not "
                'installed')
        from rclpy.serialization import deserialize_message
        head = message.data[:4]
        if len(head) < 4 or head[0] != 0 or head[1] != cdr.CDR_LE:
            kind = cdr.ENCAPSULATION_NAMES.get(head[1], 'unknown') if len(head) >= 2 else 'none'
            raise BagCorruptError(
                f"{self.path}: topic '{peer_text(message.topic)}': a message at "
                f'{message.log_time_ns} ns '
                f"has encapsulation {bytes(head[:2]).hex() or 'none'} ({kind}); only CDR_LE "
                'is parsed')
        try:
            return deserialize_message(message.data, cls)
        except (RuntimeError, ValueError) as err:  # rclpy: RMWError, UnicodeDecodeError
            raise BagCorruptError(f"{self.path}: topic '{peer_text(message.topic)}': a message at "
                                  f'{message.log_time_ns} ns does not deserialize as '
                                  f'{peer_text(message.type)}') from err

    def report(self) -> Optional[str]:
        """Return a one-line account of lost messages after reading, or ``None``."""
        if not self.damage:
            return None
        if self._lost_unknown and not self.lost_messages:
            return f'{self.damage}; an unknown number of messages were lost'
        return f'{self.damage}; {self.lost_messages} messages lost'


@functools.lru_cache(maxsize=None)
def message_class(msgtype: str) -> Optional[type]:
    """
    Return the installed Python message class for ``pkg/msg/Type``, or ``None``.

    The lookup ``rosidl_runtime_py.utilities.get_message`` does (import ``pkg.msg``, take the
    class), which the PyPI wheels do not ship; a class without type support is ``None`` too.
    """
    try:
        pkg, ns, name = schema_mod.split_type_name(msgtype)
        cls = getattr(importlib.import_module(f'{pkg}.{ns}'), name)
        from rclpy.type_support import check_is_valid_msg_type
        check_is_valid_msg_type(cls)
    except (schema_mod.SchemaError, ImportError, AttributeError, RuntimeError):
        return None
    return cls


_PIECE = 1 << 20


def _decompress(compression: str, raw: memoryview, expected: int) -> bytes:
    """
    Decompress a chunk piece by piece, stopping past ``expected`` bytes.

    Memory grows with the data actually produced, never with a size field: a header that
    claims 2^63 bytes (the frame's or the chunk's) costs nothing until the bytes exist.
    """
    pieces: List[bytes] = []
    total = 0
    if compression == 'zstd':
        import zstandard
        try:
            reader = zstandard.ZstdDecompressor().stream_reader(bytes(raw),
                                                                read_across_frames=True)
            while total <= expected:
                piece = reader.read(_PIECE)
                if not piece:
                    break
                pieces.append(piece)
                total += len(piece)
        except zstandard.ZstdError as err:
            raise ValueError(f'zstd: {err}') from err
    else:
        import lz4.frame
        dec = lz4.frame.LZ4FrameDecompressor()
        data = bytes(raw)
        try:
            piece = dec.decompress(data, max_length=_PIECE)
            while True:
                pieces.append(piece)
                total += len(piece)
                if dec.eof or total > expected or (not piece and dec.needs_input):
                    break
                piece = dec.decompress(b'', max_length=_PIECE)
        except RuntimeError as err:
            raise ValueError(f'lz4: {err}') from err
    if total > expected:
        raise ValueError(f'chunk decompresses to more than the {expected} bytes its header says')
    return b''.join(pieces)


def _pack(buf: np.ndarray, starts: np.ndarray, sizes: np.ndarray
          ) -> Tuple[np.ndarray, np.ndarray]:
    """Copy the messages at ``starts`` into one packed buffer; return it and the new starts."""
    if len(starts) == 0:
        return np.empty(0, dtype=np.uint8), np.empty(0, dtype=np.int64)
    if np.all(sizes == sizes[0]):
        rows = cdr.gather(buf, starts, int(sizes[0]))
        return rows.reshape(-1), np.arange(len(starts), dtype=np.int64) * int(sizes[0])
    new_starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    packed = np.concatenate([buf[s:s + n] for s, n in zip(starts.tolist(), sizes.tolist())])
    return packed, new_starts


def _indexed_messages(arr: np.ndarray, f: _File, wanted: set, chunk: _Chunk
                      ) -> Optional[Tuple[np.ndarray, ...]]:
    """Locate the wanted channels' messages through the chunk's message indexes, or None."""
    n = len(arr)
    offsets = []
    for cid in wanted:
        if cid in chunk.indexes:
            start, count = chunk.indexes[cid]
            entries = np.frombuffer(f.buf[start:start + 16 * count], dtype='<u8')
            offsets.append(entries[1::2])
    if not offsets:
        e = np.empty(0, dtype=np.int64)
        return e, e.astype(np.uint64), e.astype(np.uint64), arr, e, e
    pos = np.sort(np.concatenate(offsets))
    if len(pos) == 0:
        e = np.empty(0, dtype=np.int64)
        return e, e.astype(np.uint64), e.astype(np.uint64), arr, e, e
    if n < 31 or pos[-1] > n - 31:  # compared as uint64: a huge offset cannot wrap
        return None
    pos = pos.astype(np.int64)
    hdr = cdr.gather(arr, pos, 31)
    length = hdr[:, 1:9].copy().view('<u8')[:, 0]
    cids = hdr[:, 9:11].copy().view('<u2')[:, 0].astype(np.int64)
    if (not np.all(hdr[:, 0] == 0x05) or np.any(length < 22) or np.any(length > n)
            or np.any(pos + 9 + length.astype(np.int64) > n)
            or not np.all(np.isin(cids, list(wanted)))):
        return None
    log = hdr[:, 15:23].copy().view('<u8')[:, 0]
    pub = hdr[:, 23:31].copy().view('<u8')[:, 0]
    return cids, log, pub, arr, pos + 31, length.astype(np.int64) - 22


def _chunk_messages(arr: np.ndarray, f: _File, wanted: Optional[set], chunk: _Chunk
                    ) -> Optional[Tuple[np.ndarray, ...]]:
    """
    Locate the Message records of a decompressed chunk.

    Fast paths: the chunk's message indexes give the wanted channels' record offsets, checked
    with numpy; or, after any leading schema/channel records, a run of equal-size messages is
    sliced with numpy. Otherwise the records are walked one by one.
    """
    if wanted is not None and chunk.indexes:
        found = _indexed_messages(arr, f, wanted, chunk)
        if found is not None:
            return found
    n = len(arr)
    pos = 0
    view = memoryview(arr)
    while pos + 9 <= n:
        op, length = _REC.unpack_from(view, pos)
        if op == 0x05:
            break
        if pos + 9 + length > n:
            raise ValueError(f'record at chunk byte {pos} runs past the chunk')
        if op == 0x03:
            f.read_schema(view[pos + 9:pos + 9 + length])
        elif op == 0x04:
            f.read_channel(view[pos + 9:pos + 9 + length])
        pos += 9 + length
    if pos >= n:
        return None
    (length,) = _U64.unpack_from(view, pos + 1)
    rec = 9 + length
    rest = n - pos
    if length >= 22 and rest % rec == 0:
        m = rest // rec
        heads = np.lib.stride_tricks.as_strided(arr[pos:], shape=(m, 31), strides=(rec, 1))
        if (np.all(heads[:, 0] == 0x05)
                and np.all(heads[:, 1:9].copy().view('<u8')[:, 0] == length)):
            hdr = np.ascontiguousarray(heads)
            cids = hdr[:, 9:11].view('<u2')[:, 0].astype(np.int64)
            log = hdr[:, 15:23].view('<u8')[:, 0].copy()
            pub = hdr[:, 23:31].view('<u8')[:, 0].copy()
            starts = pos + 31 + np.arange(m, dtype=np.int64) * rec
            sizes = np.full(m, length - 22, dtype=np.int64)
            if wanted is not None:
                keep = np.isin(cids, list(wanted))
                if not np.all(keep):
                    cids, log, pub, starts, sizes = (
                        cids[keep], log[keep], pub[keep], starts[keep], sizes[keep])
            return cids, log, pub, arr, starts, sizes
    cids_l, log_l, pub_l, st_l, sz_l = [], [], [], [], []
    unpack_rec = _REC.unpack_from
    unpack_msg = _MSG.unpack_from
    while pos + 9 <= n:
        op, length = unpack_rec(view, pos)
        end = pos + 9 + length
        if end > n:
            raise ValueError(f'record at chunk byte {pos} runs past the chunk')
        if op == 0x05:
            cid, _, log, pub = unpack_msg(view, pos + 9)
            if wanted is None or cid in wanted:
                cids_l.append(cid)
                log_l.append(log)
                pub_l.append(pub)
                st_l.append(pos + 31)
                sz_l.append(length - 22)
        elif op == 0x03:
            f.read_schema(view[pos + 9:end])
        elif op == 0x04:
            f.read_channel(view[pos + 9:end])
        pos = end
    if pos != n:
        raise ValueError(f'{n - pos} stray bytes at the end of the chunk')
    return (np.array(cids_l, dtype=np.int64), np.array(log_l, dtype=np.uint64),
            np.array(pub_l, dtype=np.uint64), arr, np.array(st_l, dtype=np.int64),
            np.array(sz_l, dtype=np.int64))
