"""
Write rosbag2-compatible MCAP bags (the layout ``ros2 bag record -s mcap`` produces in Jazzy).

A bag is a directory ``<dir>`` holding ``<dir>_0.mcap`` and ``metadata.yaml`` (version 9). The
MCAP file has profile ``ros2``; each message type is a ``ros2msg`` schema holding the full
definition text; each topic is a ``cdr`` channel whose metadata holds ``offered_qos_profiles``
and ``topic_type_hash``; messages carry the receive time as ``log_time`` and the send time as
``publish_time``; a ``rosbag2`` metadata record holds ``serialized_metadata``.

The records themselves are those of the ``mcap`` library; chunks of many messages are built with
numpy (:meth:`BagWriter.write_many`, :meth:`BagWriter.write_batch`), which is what makes
offline replay fast.

By default the bag is written under a temporary name next to the output and renamed when it is
closed, so a crash never leaves a half-written bag under the final name.
"""

from dataclasses import dataclass
import os
from pathlib import Path
import queue
import shutil
import struct
import threading
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union
import zlib

from diffdrive_ros.bag import schema as schema_mod
from diffdrive_ros.bag.errors import BagError, BagExistsError, BagWriteError
from diffdrive_ros.bag.records import Records
from mcap.data_stream import RecordBuilder
from mcap.records import (
    Channel, ChunkIndex, DataEnd, Footer, Header, Metadata, MetadataIndex, Schema,
    Statistics, SummaryOffset)
import numpy as np

MAGIC = b'\x89MCAP0\r\n'
PROFILE = 'ros2'
LIBRARY = 'diffdrive_ros'
METADATA_VERSION = 9
COMPRESSIONS = ('none', 'zstd', 'lz4')
DEFAULT_CHUNK_SIZE = 1024 * 1024
#: Chunks built and waiting for the I/O thread (``io_thread=True``) at most.
IO_QUEUE_CHUNKS = 8

_OP_MESSAGE = 0x05
_OP_CHUNK = 0x06
_OP_MESSAGE_INDEX = 0x07
_INDEX_HEAD = 1 + 8 + 2 + 4  # opcode, length, channel, records length
_INDEX_HEAD_STRUCT = struct.Struct('<BQHI')
_CHUNK_HEAD = struct.Struct('<BQQQQII')  # opcode, length, start, end, size, CRC, name length
_MESSAGE_HEADER = 1 + 8 + 2 + 4 + 8 + 8  # opcode, length, channel, sequence, log, publish
_HEADER_DTYPE = np.dtype([('op', 'u1'), ('length', '<u8'), ('channel', '<u2'),
                          ('sequence', '<u4'), ('log_time', '<u8'), ('publish_time', '<u8')])
_MSG_HEAD = struct.Struct('<BQHIQQ')


Data = Union[np.ndarray, Records, Sequence[bytes]]


@dataclass
class _Topic:
    name: str
    type: str  # noqa: A003
    channel_id: int
    qos: List[dict]
    type_hash: str
    count: int = 0


def _compressor(compression: str):
    if compression == 'zstd':
        import zstandard
        ctx = zstandard.ZstdCompressor(level=3)
        return 'zstd', ctx.compress
    if compression == 'lz4':
        import lz4.frame
        return 'lz4', lz4.frame.compress
    return '', None


class _BagOutput:
    """
    What both writers share: the output directory, the topics and ``metadata.yaml``.

    :param path: output bag directory.
    :param compression: ``'none'``, ``'zstd'`` or ``'lz4'``.
    :param chunk_size: target uncompressed chunk size in bytes.
    :param overwrite: replace an existing output (else :class:`BagExistsError`).
    :param atomic: write under a temporary name and rename at ``close``.
    :param ros_distro: the ``ros_distro`` recorded in the metadata.
    """

    def __init__(self, path: Union[str, Path], *, compression: str, chunk_size: int,
                 overwrite: bool, atomic: bool, ros_distro: str) -> None:
        self.path = Path(path)
        if compression not in COMPRESSIONS:
            raise BagWriteError(f"{self.path}: compression '{compression}' is not one of "
                                f"{', '.join(COMPRESSIONS)}")
        if int(chunk_size) < 1:
            raise BagWriteError(f'{self.path}: chunk size {chunk_size} must be positive')
        if self.path.exists() and not overwrite:
            raise BagExistsError(f'{self.path}: output exists (use --overwrite to replace it)')
        if not self.path.parent.is_dir():
            raise BagWriteError(f'{self.path}: parent directory {self.path.parent} does not exist')
        self.compression = compression
        self.chunk_size = int(chunk_size)
        self.overwrite = overwrite
        self.atomic = atomic
        self.ros_distro = ros_distro
        self.file_name = f'{self.path.name}_0.mcap'
        if atomic:
            self._dir = self.path.parent / f'.{self.path.name}.partial-{os.getpid()}'
            if self._dir.exists():
                shutil.rmtree(self._dir)
        else:
            if self.path.exists():
                _remove(self.path)
            self._dir = self.path
        self._topics: Dict[str, _Topic] = {}
        self._start = 2 ** 64 - 1
        self._end = 0
        self._count = 0
        self._closed = False
        try:
            self._dir.mkdir()
            self._stream = open(self._dir / self.file_name, 'wb')
        except OSError as err:
            raise BagWriteError(f'{self.path}: cannot create output: {err}') from err

    def __enter__(self) -> '_BagOutput':
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def close(self) -> None:
        """Finish the bag (the writers say how)."""
        raise NotImplementedError

    @property
    def mcap_path(self) -> Path:
        """Return the path of the MCAP file being written (the temporary one until closed)."""
        return self._dir / self.file_name

    @property
    def topics(self) -> Dict[str, str]:
        """Topic name -> message type of the topics added so far."""
        return {name: t.type for name, t in self._topics.items()}

    def _prepare_topic(self, topic: str, msgtype: str, qos: Optional[Sequence[dict]],
                       definition: Optional[str], type_hash: Optional[str]
                       ) -> Tuple[str, str, str, List[dict]]:
        """Return the full type name, definition, type hash and QoS profiles of a new topic."""
        self._check_open()
        if topic in self._topics:
            raise BagWriteError(f"{self.path}: topic '{topic}' added twice")
        try:
            msgtype = schema_mod.full_type_name(msgtype)
            if definition is None:
                definition = schema_mod.message_definition(msgtype)
            if type_hash is None:
                type_hash = schema_mod.type_hash(msgtype)
            profiles = [schema_mod.qos_profile()] if qos is None else [
                schema_mod.normalize_qos(p) for p in qos]
        except (schema_mod.SchemaError, ValueError) as err:
            raise BagWriteError(f"{self.path}: topic '{topic}': {err}") from err
        return msgtype, definition, type_hash, profiles

    def _topic(self, topic: str) -> _Topic:
        try:
            return self._topics[topic]
        except KeyError:
            raise BagWriteError(f"{self.path}: topic '{topic}' was not added") from None

    def _check_open(self) -> None:
        if self._closed:
            raise BagWriteError(f'{self.path}: writer is closed')

    def _times(self, topic: str, log_time_ns: int, publish_time_ns: Optional[int]
               ) -> Tuple[int, int]:
        log_time_ns = int(log_time_ns)
        publish = log_time_ns if publish_time_ns is None else int(publish_time_ns)
        if log_time_ns < 0 or publish < 0:
            raise BagWriteError(f"{self.path}: topic '{topic}': negative timestamp")
        return log_time_ns, publish

    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: Optional[int] = None, sequence: int = 0) -> None:
        """
        Write one serialized (CDR) message.

        :param log_time_ns: receive time (MCAP ``log_time``), nanoseconds.
        :param publish_time_ns: send time (MCAP ``publish_time``); default the receive time.
        """
        self._check_open()
        t = self._topic(topic)
        log_time_ns, publish = self._times(topic, log_time_ns, publish_time_ns)
        self._write_one(t, bytes(data), log_time_ns, publish, int(sequence))

    def _write_one(self, t: _Topic, data: bytes, log_time_ns: int, publish: int,
                   sequence: int) -> None:
        raise NotImplementedError  # pragma: no cover - each writer stores its own way

    def metadata(self) -> dict:
        """Return the ``rosbag2_bagfile_information`` mapping (metadata.yaml v9)."""
        start = self._start if self._count else 0
        duration = max(0, self._end - self._start) if self._count else 0
        return {
            'version': METADATA_VERSION,
            'storage_identifier': 'mcap',
            'duration': {'nanoseconds': int(duration)},
            'starting_time': {'nanoseconds_since_epoch': int(start)},
            'message_count': int(self._count),
            'topics_with_message_count': [
                {
                    'topic_metadata': {
                        'name': t.name,
                        'type': t.type,
                        'serialization_format': 'cdr',
                        'offered_qos_profiles': t.qos,
                        'type_description_hash': t.type_hash,
                    },
                    'message_count': int(t.count),
                }
                for t in self._topics.values()
            ],
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [self.file_name],
            'files': [{
                'path': self.file_name,
                'starting_time': {'nanoseconds_since_epoch': int(start)},
                'duration': {'nanoseconds': int(duration)},
                'message_count': int(self._count),
            }],
            'custom_data': None,
            'ros_distro': self.ros_distro,
        }

    def _move_into_place(self, info: dict) -> None:
        """Close the MCAP file, write ``metadata.yaml`` and rename the bag to its final name."""
        self._stream.close()
        self._closed = True
        with open(self._dir / 'metadata.yaml', 'w', encoding='utf-8') as handle:
            schema_mod.dump_yaml({'rosbag2_bagfile_information': info}, handle)
        if self.atomic:
            if self.path.exists():
                if not self.overwrite:
                    shutil.rmtree(self._dir, ignore_errors=True)
                    raise BagExistsError(f'{self.path}: output appeared while writing')
                _remove(self.path)
            os.replace(self._dir, self.path)

    def abort(self, *, remove: bool = False) -> None:
        """
        Stop writing and remove the temporary output.

        :param remove: also remove an in-place (``atomic=False``) output, which is otherwise
            kept as it is (readable up to its last chunk).
        """
        if not self._closed:
            self._closed = True
            try:
                self._stream.close()
            except OSError:
                pass
        if (self.atomic or remove) and self._dir.exists():
            shutil.rmtree(self._dir, ignore_errors=True)


class BagWriter(_BagOutput):
    """
    Write a rosbag2 (MCAP) bag directory.

    Use as a context manager: on a clean exit the bag is finished (summary, ``metadata.yaml``)
    and moved to its final name; on an exception the temporary output is removed.

    :param path: output bag directory.
    :param compression: chunk compression, ``'none'`` (rosbag2's default), ``'zstd'`` or
        ``'lz4'``.
    :param chunk_size: target uncompressed chunk size in bytes.
    :param overwrite: replace an existing output (else :class:`BagExistsError`).
    :param atomic: write under a temporary name and rename at :meth:`close` (default). With
        ``False`` the file is written in place, as a recorder must, so that a killed process
        still leaves the data it flushed.
    :param ros_distro: the ``ros_distro`` recorded in the metadata.
    :param chunk_crc: store each chunk's CRC-32 (rosbag2's default). ``False`` stores 0, which
        MCAP defines as "not computed" (readers then skip the check); it saves a pass over
        the data, e.g. for bags that can be regenerated.
    :param io_thread: hand finished chunks (CRC, compression, file writes) to a background
        thread, so that the caller builds the next ones meanwhile (bulk writers such as
        ``replay``); at most :data:`IO_QUEUE_CHUNKS` wait. An error there is raised by the
        next write, :meth:`flush` or :meth:`close`.
    :raises BagExistsError: if the output exists and ``overwrite`` is false.
    :raises BagWriteError: on a bad option or when the output cannot be created.
    """

    def __init__(self, path: Union[str, Path], *, compression: str = 'none',
                 chunk_size: int = DEFAULT_CHUNK_SIZE, overwrite: bool = False,
                 atomic: bool = True, ros_distro: str = 'jazzy',
                 chunk_crc: bool = True, io_thread: bool = False) -> None:
        super().__init__(path, compression=compression, chunk_size=chunk_size,
                         overwrite=overwrite, atomic=atomic, ros_distro=ros_distro)
        self.chunk_crc = bool(chunk_crc)
        self._compression_name, self._compress = _compressor(compression)
        self._schemas: Dict[str, Schema] = {}
        self._channels: List[Channel] = []
        self._chunk_indexes: List[ChunkIndex] = []
        self._pending: List[Tuple[_Topic, bytes, int, int, int]] = []
        self._pending_bytes = 0
        self._scratch: Optional[np.ndarray] = None
        self._io_queue: Optional[queue.Queue] = None
        self._io_free: 'queue.SimpleQueue[np.ndarray]' = queue.SimpleQueue()
        self._io_error: Optional[BaseException] = None
        self._io_stop = False
        self._builder = RecordBuilder()
        self._stream.write(MAGIC)
        Header(profile=PROFILE, library=LIBRARY).write(self._builder)
        self._flush_records()
        if io_thread:
            self._io_queue = queue.Queue(maxsize=IO_QUEUE_CHUNKS)
            self._io = threading.Thread(target=self._io_loop, name=f'BagWriter {self.path}',
                                        daemon=True)
            self._io.start()

    # ------------------------------------------------------------------ topics

    def add_topic(self, topic: str, msgtype: str, *, qos: Optional[Sequence[dict]] = None,
                  definition: Optional[str] = None, type_hash: Optional[str] = None) -> int:
        """
        Add a topic (MCAP schema and channel); returns its channel id.

        :param topic: topic name.
        :param msgtype: message type ``pkg/msg/Type``.
        :param qos: offered QoS profiles (v8 or v9 dicts); default one reliable, volatile,
            keep-last-10 profile.
        :param definition: schema text; default built from the installed ``.msg`` files.
        :param type_hash: ``RIHS01_...``; default read or computed from the definitions.
        :raises BagWriteError: on a duplicate topic, a type with no definition, or bad QoS.
        """
        msgtype, definition, type_hash, profiles = self._prepare_topic(
            topic, msgtype, qos, definition, type_hash)
        if msgtype not in self._schemas:
            sch = Schema(id=len(self._schemas) + 1, name=msgtype, encoding='ros2msg',
                         data=definition.encode('utf-8'))
            self._schemas[msgtype] = sch
            sch.write(self._builder)
        channel = Channel(id=len(self._channels), topic=topic, message_encoding='cdr',
                          schema_id=self._schemas[msgtype].id,
                          metadata=_channel_metadata(profiles, type_hash))
        self._channels.append(channel)
        channel.write(self._builder)
        self._flush_records()
        self._topics[topic] = _Topic(topic, msgtype, channel.id, profiles, type_hash)
        return channel.id

    # ------------------------------------------------------------------ single messages

    def _write_one(self, t: _Topic, data: bytes, log_time_ns: int, publish: int,
                   sequence: int) -> None:
        self._pending.append((t, data, log_time_ns, publish, sequence))
        self._pending_bytes += _MESSAGE_HEADER + len(data)
        if self._pending_bytes >= self.chunk_size:
            self._finish_chunk()

    # ------------------------------------------------------------------ bulk

    def write_many(self, topic: str, data: Data, log_times_ns: Any,
                   publish_times_ns: Any = None) -> None:
        """
        Write many serialized messages of one topic at once.

        :param data: a ``(n, size)`` uint8 array of equal-size records (e.g. from
            :meth:`diffdrive_ros.bag.cdr.FixedLayout.encode_many`), :class:`Records`, or a
            sequence of bytes.
        :param log_times_ns: ``(n,)`` receive times.
        :param publish_times_ns: ``(n,)`` send times; default the receive times.
        """
        self.write_batch([(topic, data, log_times_ns, publish_times_ns)])

    def write_batch(self, items: Sequence[Tuple[str, Data, Any, Any]]) -> None:
        """
        Write messages of several topics at once, interleaved by receive time.

        Messages with equal receive times keep the order of ``items`` then their own order,
        so the file stays in time order (as rosbag2 plays it).

        :param items: ``(topic, data, log_times_ns, publish_times_ns or None)`` tuples, with
            ``data`` as in :meth:`write_many`.
        :raises BagWriteError: on an unknown topic or mismatched lengths.
        """
        self._check_open()
        prepared = []
        for topic, data, log, pub in items:
            t = self._topic(topic)
            log = np.asarray(log, dtype=np.int64).reshape(-1)
            pub = log if pub is None else np.asarray(pub, dtype=np.int64).reshape(-1)
            if (len(log) and log.min() < 0) or (len(pub) and pub.min() < 0):
                raise BagWriteError(f"{self.path}: topic '{topic}': negative timestamp")
            records = _as_records(data)
            if records is None:  # unequal sizes: the per-message path
                if len(data) != len(log) or len(pub) != len(log):
                    raise BagWriteError(f"{self.path}: topic '{topic}': {len(data)} messages, "
                                        f'{len(log)} log times, {len(pub)} publish times')
                prepared.append((t, None, list(data), log, pub))
                continue
            if len(records) != len(log) or len(pub) != len(log):
                raise BagWriteError(f"{self.path}: topic '{topic}': {len(records)} messages, "
                                    f'{len(log)} log times, {len(pub)} publish times')
            prepared.append((t, records, None, log, pub))
        if any(p[1] is None for p in prepared):
            self._write_batch_slow([(t, r.array() if isinstance(r, Records) else r, b, lg, pb)
                                    for t, r, b, lg, pb in prepared])
            return
        if not prepared or sum(len(p[3]) for p in prepared) == 0:
            return
        self._finish_chunk()
        self._write_batch_fast(prepared)

    def _write_batch_slow(self, prepared: list) -> None:
        merged = []
        for k, (t, records, blobs, log, pub) in enumerate(prepared):
            rows = blobs if blobs is not None else [r.tobytes() for r in records]
            merged.extend((int(log[i]), k, i, t, rows[i], int(pub[i]))
                          for i in range(len(rows)))
        merged.sort(key=lambda m: (m[0], m[1], m[2]))
        self._finish_chunk()
        self._write_varied([(t, data, log, pub, 0) for log, _, _, t, data, pub in merged])

    def _write_varied(self, messages: Sequence[Tuple[_Topic, bytes, int, int, int]]) -> None:
        """
        Write messages of any sizes in the order given, in chunks of about ``chunk_size``.

        :param messages: ``(topic, data, log time, publish time, sequence)`` tuples.
        """
        n = len(messages)
        if n == 0:
            return
        sizes = np.fromiter((len(m[1]) for m in messages), dtype=np.int64, count=n)
        rec = _MESSAGE_HEADER + sizes
        ends = np.cumsum(rec)
        payload = np.frombuffer(b''.join(m[1] for m in messages), dtype=np.uint8)
        pay_end = np.cumsum(sizes)
        head = np.empty(n, dtype=_HEADER_DTYPE)
        head['op'] = _OP_MESSAGE
        head['length'] = 22 + sizes
        head['channel'] = [m[0].channel_id for m in messages]
        head['sequence'] = [m[4] for m in messages]
        head['log_time'] = [m[2] for m in messages]
        head['publish_time'] = [m[3] for m in messages]
        topics = {m[0].channel_id: m[0] for m in messages}
        span = np.arange(_MESSAGE_HEADER, dtype=np.int64)
        a = 0
        while a < n:
            base = int(ends[a - 1]) if a else 0
            b = min(n, max(a + 1, int(np.searchsorted(ends, base + self.chunk_size)) + 1))
            size = int(ends[b - 1]) - base
            dest = ends[a:b] - rec[a:b] - base
            cids = head['channel'][a:b].astype(np.int64)
            log = head['log_time'][a:b].astype(np.int64)
            channels = np.unique(cids)
            counts = [int(np.count_nonzero(cids == c)) for c in channels]
            at, buf = self._chunk_buffer(size, counts)
            data = buf[at:at + size]
            is_head = np.zeros(size, dtype=bool)
            is_head[(dest[:, None] + span).ravel()] = True
            data[is_head] = head[a:b].view(np.uint8)
            data[~is_head] = payload[(int(pay_end[a - 1]) if a else 0):int(pay_end[b - 1])]
            index = {}
            for c, count in zip(channels.tolist(), counts):
                mine = cids == c
                index[c] = (log[mine], dest[mine])
                topics[c].count += count
            self._count += b - a
            self._submit(buf, at, size, index, int(log.min()), int(log.max()))
            a = b

    def _write_batch_fast(self, prepared: list) -> None:
        logs = np.concatenate([p[3] for p in prepared])
        owner = np.concatenate([np.full(len(p[3]), k, dtype=np.int64)
                                for k, p in enumerate(prepared)])
        local = np.concatenate([np.arange(len(p[3]), dtype=np.int64) for p in prepared])
        sizes = np.array([_MESSAGE_HEADER + p[1].shape[1] for p in prepared], dtype=np.int64)
        order = np.lexsort((owner, logs)) if len(prepared) > 1 else np.argsort(
            logs, kind='stable')
        rec_size = sizes[owner[order]]
        ends = np.cumsum(rec_size)
        # a topic whose times do not decrease keeps its own order, so each chunk holds a
        # contiguous run of its records (sliced, not gathered)
        in_order = [len(p[3]) < 2 or bool(np.all(p[3][1:] >= p[3][:-1])) for p in prepared]
        prepared = [(t, r.array(), b, lg, pb) if isinstance(r, Records) and not ok else
                    (t, r, b, lg, pb) for (t, r, b, lg, pb), ok in zip(prepared, in_order)]
        # Split into chunks of about chunk_size bytes.
        n = len(order)
        cuts = [0]
        target = self.chunk_size
        while cuts[-1] < n:
            base = ends[cuts[-1] - 1] if cuts[-1] else 0
            nxt = int(np.searchsorted(ends, base + target, side='left')) + 1
            period = len(prepared)
            if period > 1 and nxt - nxt % period > cuts[-1]:
                nxt -= nxt % period  # keep a regular interleave within the chunk
            cuts.append(min(max(nxt, cuts[-1] + 1), n))
        # where each topic's messages land: merged position -> byte offset in the batch
        at = ends - rec_size
        merged = np.empty(n, dtype=np.int64)
        merged[order] = np.arange(n, dtype=np.int64)
        first = np.concatenate([[0], np.cumsum([len(p[3]) for p in prepared])])
        positions = [merged[first[k]:first[k + 1]] for k in range(len(prepared))]
        bounds = [np.searchsorted(positions[k], cuts) if in_order[k] else None
                  for k in range(len(prepared))]
        for c, (a, b) in enumerate(zip(cuts[:-1], cuts[1:])):
            base = ends[a - 1] if a else 0
            size = int(ends[b - 1] - base)
            own = None
            parts = []
            for k, (t, records, _, log, pub) in enumerate(prepared):
                if in_order[k]:
                    lo, hi = int(bounds[k][c]), int(bounds[k][c + 1])
                    if lo == hi:
                        continue
                    rows = slice(lo, hi)
                    dest = at[positions[k][lo:hi]] - base
                else:
                    if own is None:
                        sel = order[a:b]
                        own = owner[sel]
                    mine = own == k
                    if not np.any(mine):
                        continue
                    rows = local[sel[mine]]
                    dest = at[a:b][mine] - base
                parts.append((t, records, rows, log[rows], pub[rows], dest))
            parts.sort(key=lambda part: part[0].channel_id)
            head, buf = self._chunk_buffer(size, [len(part[5]) for part in parts])
            data = buf[head:head + size]
            index: Dict[int, Any] = {}
            start, end = 2 ** 64 - 1, 0
            for t, records, rows, log, pub, dest in parts:
                _put_messages(data, dest, t.channel_id, records, rows, log, pub)
                index[t.channel_id] = (log, dest)
                t.count += len(dest)
                self._count += len(dest)
                start, end = min(start, int(log.min())), max(end, int(log.max()))
            self._submit(buf, head, size, index, start, end)

    # ------------------------------------------------------------------ chunks

    def _chunk_buffer(self, size: int, counts: Sequence[int]) -> Tuple[int, np.ndarray]:
        """
        Return ``(head, buffer)`` for a chunk of ``size`` data bytes and its message indexes.

        The chunk's data goes at ``buffer[head:head + size]``. Uncompressed, the record header
        comes before it and the message index records (``counts`` messages per channel) after
        it, so the chunk is written with one call. The buffer is reused from chunk to chunk.
        """
        if self._compress:
            head, total = 0, size
        else:
            head = _chunk_head_size('')
            total = head + size + sum(_INDEX_HEAD + 16 * c for c in counts)
        if self._io_queue is not None:  # the I/O thread hands written buffers back
            try:
                self._scratch = self._io_free.get_nowait()
            except queue.Empty:
                self._scratch = None
        if self._scratch is None or len(self._scratch) < total:
            self._scratch = np.empty(max(total, 2 * self.chunk_size + 4096), dtype=np.uint8)
        return head, self._scratch[:total]

    def _finish_chunk(self) -> None:
        """Write the messages of :meth:`write` waiting for a chunk."""
        pending, self._pending, self._pending_bytes = self._pending, [], 0
        self._write_varied(pending)

    def _submit(self, buf: np.ndarray, head: int, size: int,
                index: Dict[int, Tuple[np.ndarray, np.ndarray]], start: int, end: int) -> None:
        """Write a chunk now, or queue it for the I/O thread."""
        if self._io_queue is None:
            self._write_chunk(buf, head, size, index, start, end)
            return
        self._raise_io_error()
        self._io_queue.put((buf, head, size, index, start, end))
        self._scratch = None  # the buffer belongs to the I/O thread until written

    def _io_loop(self) -> None:
        while True:
            item = self._io_queue.get()
            try:
                if item is None:
                    return
                if self._io_error is None and not self._io_stop:
                    self._write_chunk(*item)
                self._io_free.put(item[0].base if item[0].base is not None else item[0])
            except Exception as err:  # handed to the caller's thread
                self._io_error = err
            finally:
                self._io_queue.task_done()

    def _drain(self) -> None:
        """Wait until the I/O thread has written every queued chunk."""
        if self._io_queue is not None:
            self._io_queue.join()
            self._raise_io_error()

    def _raise_io_error(self) -> None:
        if self._io_error is not None:
            err, self._io_error = self._io_error, None
            self._io_stop = True
            raise err

    def _stop_io(self) -> None:
        if self._io_queue is not None:
            self._io_queue.put(None)
            self._io.join()
            self._io_queue = None

    def _write_chunk(self, buf: np.ndarray, head: int, size: int,
                     index: Dict[int, Tuple[np.ndarray, np.ndarray]], start: int,
                     end: int) -> None:
        """
        Write a Chunk record and its MessageIndex records.

        :param buf: from :meth:`_chunk_buffer`, the chunk's records at ``head:head + size``.
        :param index: channel id -> (log times, offsets in the chunk) of its messages, in
            ascending channel id order.
        """
        view = memoryview(buf)
        data = view[head:head + size]
        crc = zlib.crc32(data) if self.chunk_crc else 0
        chunk_start = self._stream.tell()
        if self._compress:
            compressed = self._compress(data)
            csize = len(compressed)
            self._stream.write(_chunk_head(self._compression_name, start, end, size, crc,
                                           csize))
            self._stream.write(compressed)
            pos = 0
            tail = np.empty(sum(_INDEX_HEAD + 16 * len(e[0]) for e in index.values()),
                            dtype=np.uint8)
        else:
            csize = size
            buf[:head] = np.frombuffer(_chunk_head('', start, end, size, crc, csize),
                                       dtype=np.uint8)
            pos = head + size
            tail = buf
        chunk_end = chunk_start + _chunk_head_size(self._compression_name) + csize
        offsets = {}
        first = pos
        for cid, (log, dest) in index.items():
            n = len(log)
            offsets[cid] = chunk_end + pos - first
            tail[pos:pos + _INDEX_HEAD] = np.frombuffer(
                _INDEX_HEAD_STRUCT.pack(_OP_MESSAGE_INDEX, 6 + 16 * n, cid, 16 * n),
                dtype=np.uint8)
            entries = tail[pos + _INDEX_HEAD:pos + _INDEX_HEAD + 16 * n].view('<u8')
            entries = entries.reshape(n, 2)
            entries[:, 0] = log
            entries[:, 1] = dest
            pos += _INDEX_HEAD + 16 * n
        self._stream.write(view if not self._compress else memoryview(tail))
        index_length = pos - first
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=start, message_end_time=end, chunk_start_offset=chunk_start,
            chunk_length=chunk_end - chunk_start, message_index_offsets=offsets,
            message_index_length=index_length,
            compression=self._compression_name, compressed_size=csize,
            uncompressed_size=size))
        self._start = min(self._start, start)
        self._end = max(self._end, end)

    def flush(self) -> None:
        """Write the chunk in progress and flush the file, so the data survives a kill."""
        self._check_open()
        self._finish_chunk()
        self._drain()
        self._stream.flush()

    def _flush_records(self) -> None:
        self._drain()
        self._stream.write(self._builder.end())

    # ------------------------------------------------------------------ finishing

    def close(self) -> None:
        """Finish the MCAP file and ``metadata.yaml`` and move the bag to its final name."""
        if self._closed:
            return
        try:
            self._finish_chunk()
            self._drain()
            self._stop_io()
        except BaseException:
            self.abort()
            raise
        info = self.metadata()
        serialized = schema_mod.dump_yaml(info)
        meta_start = self._stream.tell()
        Metadata(name='rosbag2', metadata={'serialized_metadata': serialized}).write(
            self._builder)
        self._flush_records()
        meta_length = self._stream.tell() - meta_start
        DataEnd(data_section_crc=0).write(self._builder)
        self._flush_records()
        self._write_summary(meta_start, meta_length)
        self._move_into_place(info)

    def _write_summary(self, meta_start: int, meta_length: int) -> None:
        summary_start = self._stream.tell()
        groups = []
        b = self._builder

        def group(opcode: int, records: list) -> None:
            if not records:
                return
            start = summary_start + b.count
            for r in records:
                r.write(b)
            groups.append(SummaryOffset(group_opcode=opcode, group_start=start,
                                        group_length=summary_start + b.count - start))

        group(0x03, list(self._schemas.values()))
        group(0x04, self._channels)
        group(0x0B, [Statistics(
            message_count=self._count, schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=0, metadata_count=1,
            chunk_count=len(self._chunk_indexes),
            message_start_time=self._start if self._count else 0,
            message_end_time=self._end if self._count else 0,
            channel_message_counts={t.channel_id: t.count for t in self._topics.values()})])
        group(0x08, self._chunk_indexes)
        group(0x0D, [MetadataIndex(offset=meta_start, length=meta_length, name='rosbag2')])
        offsets_start = summary_start + b.count
        for g in groups:
            g.write(b)
        Footer(summary_start=summary_start, summary_offset_start=offsets_start,
               summary_crc=0).write(b)
        self._flush_records()
        self._stream.write(MAGIC)

    def abort(self, *, remove: bool = False) -> None:
        """
        Stop writing and remove the temporary output.

        :param remove: also remove an in-place (``atomic=False``) output, which is otherwise
            kept as it is (readable up to its last chunk).
        """
        if not self._closed:
            self._io_stop = True
            self._stop_io()
        super().abort(remove=remove)


class StreamWriter(_BagOutput):
    """
    Write a rosbag2 (MCAP) bag one message at a time, as a recorder does.

    The MCAP records, chunks, indexes and summary are those of the ``mcap`` library's
    :class:`mcap.writer.Writer`; this class adds the rosbag2 layout (the directory,
    ``ros2msg`` schemas, channel QoS and type hashes, the ``rosbag2`` metadata record and
    ``metadata.yaml``). The file is written in place by default, so that a killed process
    still leaves every chunk it flushed.

    :param path: output bag directory.
    :param compression: chunk compression, ``'none'``, ``'zstd'`` or ``'lz4'``.
    :param chunk_size: target uncompressed chunk size in bytes.
    :param overwrite: replace an existing output (else :class:`BagExistsError`).
    :param atomic: write under a temporary name and rename at :meth:`close` (default False).
    :param ros_distro: the ``ros_distro`` recorded in the metadata.
    :raises BagExistsError: if the output exists and ``overwrite`` is false.
    :raises BagWriteError: on a bad option or when the output cannot be created.
    """

    def __init__(self, path: Union[str, Path], *, compression: str = 'none',
                 chunk_size: int = DEFAULT_CHUNK_SIZE, overwrite: bool = False,
                 atomic: bool = False, ros_distro: str = 'jazzy') -> None:
        from mcap.writer import CompressionType, Writer

        super().__init__(path, compression=compression, chunk_size=chunk_size,
                         overwrite=overwrite, atomic=atomic, ros_distro=ros_distro)
        kind = {'none': CompressionType.NONE, 'zstd': CompressionType.ZSTD,
                'lz4': CompressionType.LZ4}[compression]
        self._mcap = Writer(self._stream, chunk_size=self.chunk_size, compression=kind)
        self._mcap.start(profile=PROFILE, library=LIBRARY)
        self._schema_ids: Dict[str, int] = {}

    def add_topic(self, topic: str, msgtype: str, *, qos: Optional[Sequence[dict]] = None,
                  definition: Optional[str] = None, type_hash: Optional[str] = None) -> int:
        """Add a topic, as :meth:`BagWriter.add_topic`; returns its channel id."""
        msgtype, definition, type_hash, profiles = self._prepare_topic(
            topic, msgtype, qos, definition, type_hash)
        if msgtype not in self._schema_ids:
            self._schema_ids[msgtype] = self._mcap.register_schema(
                msgtype, 'ros2msg', definition.encode('utf-8'))
        cid = self._mcap.register_channel(topic, 'cdr', self._schema_ids[msgtype],
                                          _channel_metadata(profiles, type_hash))
        self._topics[topic] = _Topic(topic, msgtype, cid, profiles, type_hash)
        return cid

    def _write_one(self, t: _Topic, data: bytes, log_time_ns: int, publish: int,
                   sequence: int) -> None:
        self._mcap.add_message(t.channel_id, log_time_ns, data, publish, sequence)
        t.count += 1
        self._count += 1
        self._start = min(self._start, log_time_ns)
        self._end = max(self._end, log_time_ns)

    def flush(self) -> None:
        """Write the chunk in progress and flush the file, so the data survives a kill."""
        self._check_open()
        self._mcap.flush()

    def close(self) -> None:
        """Finish the MCAP file and ``metadata.yaml`` (and rename, if atomic)."""
        if self._closed:
            return
        info = self.metadata()
        try:
            self._mcap.add_metadata('rosbag2',
                                    {'serialized_metadata': schema_mod.dump_yaml(info)})
            self._mcap.finish()
        except BaseException:
            self.abort()
            raise
        self._move_into_place(info)


def _channel_metadata(profiles: List[dict], type_hash: str) -> Dict[str, str]:
    """Return a rosbag2 channel's metadata: offered QoS profiles and type hash."""
    return {'offered_qos_profiles': schema_mod.dump_qos_profiles(profiles),
            'topic_type_hash': type_hash}


def _put_messages(data: np.ndarray, dest: np.ndarray, channel_id: int,
                  records: Union[np.ndarray, Records], rows: Any, log: np.ndarray,
                  pub: np.ndarray) -> None:
    """
    Write MCAP Message records (opcode, length, header, data) into a chunk at ``dest``.

    Equally spaced records (one topic among others ticking at the same rate, or a topic
    alone) are copied through one strided view; others are scattered byte by byte.
    ``records[rows]`` are the messages (``rows`` a slice if ``records`` is :class:`Records`).
    """
    n, size = len(log), records.shape[1]
    width = _MESSAGE_HEADER + size
    head = np.empty(n, dtype=_HEADER_DTYPE)
    head['op'] = _OP_MESSAGE
    head['length'] = 22 + size
    head['channel'] = channel_id
    head['sequence'] = 0
    head['log_time'] = log
    head['publish_time'] = pub
    head_bytes = head.view(np.uint8).reshape(n, _MESSAGE_HEADER)
    step = int(dest[1] - dest[0]) if n > 1 else width
    if n == 1 or (step >= width and bool(np.all(np.diff(dest) == step))):
        view = np.lib.stride_tricks.as_strided(data[int(dest[0]):], shape=(n, width),
                                               strides=(step, 1))
        view[:, :_MESSAGE_HEADER] = head_bytes
        if isinstance(records, Records):
            records.fill(rows, view[:, _MESSAGE_HEADER:])
        else:
            view[:, _MESSAGE_HEADER:] = records[rows]
        return
    if isinstance(records, Records):
        block = np.empty((n, size), dtype=np.uint8)
        records.fill(rows, block)
    else:
        block = records[rows]
    kind = np.int32 if len(data) < 2 ** 31 else np.int64
    at = dest.astype(kind)[:, None] + np.arange(_MESSAGE_HEADER, dtype=kind)
    data[at] = head_bytes
    at = dest.astype(kind)[:, None] + np.arange(_MESSAGE_HEADER, width, dtype=kind)
    data[at] = block


def _chunk_head_size(compression: str) -> int:
    """Return the bytes of a Chunk record before its data."""
    return 9 + 8 + 8 + 8 + 4 + 4 + len(compression) + 8


def _chunk_head(compression: str, start: int, end: int, size: int, crc: int,
                csize: int) -> bytes:
    """Return a Chunk record up to its data (opcode, length, times, sizes, CRC, compression)."""
    name = compression.encode('ascii')
    length = _chunk_head_size(compression) - 9 + csize
    return (_CHUNK_HEAD.pack(_OP_CHUNK, length, start, end, size, crc, len(name)) + name
            + struct.pack('<Q', csize))


def _as_records(data: Data) -> Optional[Union[np.ndarray, Records]]:
    if isinstance(data, Records):
        return data
    if isinstance(data, np.ndarray):
        if data.dtype != np.uint8 or data.ndim != 2:
            raise BagWriteError(f'records must be a (n, size) uint8 array, got {data.dtype} '
                                f'{data.shape}')
        return data
    if len(data) == 0:
        return np.empty((0, 0), dtype=np.uint8)
    size = len(data[0])
    if all(len(d) == size for d in data):
        return np.frombuffer(b''.join(data), dtype=np.uint8).reshape(len(data), size)
    return None


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink()


__all__ = ['BagWriter', 'Records', 'StreamWriter', 'BagError', 'BagExistsError', 'BagWriteError',
           'COMPRESSIONS']
