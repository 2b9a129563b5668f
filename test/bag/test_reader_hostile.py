"""BagReader on hostile input: fields set to absurd values, damaged metadata, repeated passes."""

from pathlib import Path
import struct
from typing import List, Tuple
import zlib

from diffdrive_ros.bag import BagCorruptError, BagReader, BagWarning, BagWriter
from geometry_msgs.msg import Twist
import numpy as np
import pytest
from rclpy.serialization import serialize_message
import yaml

N = 400


def _twist(vx: float) -> bytes:
    t = Twist()
    t.linear.x = vx
    return serialize_message(t)


def _bag(path: Path, *, chunk_crc: bool = True) -> Path:
    """N Twist commands 20 ms apart in chunks of about 40 messages."""
    records = np.stack([np.frombuffer(_twist(float(i)), np.uint8) for i in range(N)])
    with BagWriter(path, chunk_size=3000, chunk_crc=chunk_crc) as w:
        w.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist')
        w.write_many('/cmd_vel', records, 1_000 + 20_000_000 * np.arange(N))
    return path


def _records(data: bytes) -> List[Tuple[int, int, int]]:
    """Return the top-level records of an MCAP file: (offset, opcode, body length)."""
    out, pos = [], 8
    while pos + 9 <= len(data):
        op, length = struct.unpack_from('<BQ', data, pos)
        out.append((pos, op, length))
        if op == 0x02:  # footer
            break
        pos += 9 + length
    return out


def _mcap(bag: Path) -> Path:
    return next(bag.glob('*.mcap'))


def _read_all(bag: Path) -> list:
    with BagReader(bag) as reader:
        return [m.data for m in reader.messages(['/cmd_vel'])]


def test_message_index_offset_2_63_walks_the_chunk(tmp_path: Path) -> None:
    """
    A message-index offset of 2^63 - 1 (outside the chunk's CRC) is ignored, not trusted.

    Before: ``pos + 31`` wrapped in int64, the bound check passed and ``cdr.gather`` raised
    IndexError. The chunk itself is intact, so every message still reads (by walking it).
    """
    bag = _bag(tmp_path / 'idx')
    path = _mcap(bag)
    data = bytearray(path.read_bytes())
    index = next(pos for pos, op, _ in _records(bytes(data)) if op == 0x07)
    struct.pack_into('<Q', data, index + 9 + 6 + 8, 2 ** 63 - 1)  # first entry's offset
    path.write_bytes(bytes(data))
    with BagReader(bag) as reader:
        batch = reader.read_twist('/cmd_vel')
        assert batch.linear[:, 0].tolist() == [float(i) for i in range(N)]
        assert reader.lost_messages == 0


@pytest.mark.parametrize('text', [
    'rosbag2_bagfile_information:\n',            # truncated after the first line
    'rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mc',
    '',                                           # empty
    '\x00\x01garbage: [',                         # not YAML
])
def test_damaged_metadata_yaml_reads_the_mcap(tmp_path: Path, text: str) -> None:
    """
    A truncated or garbled metadata.yaml is a warning; the .mcap files are read.

    Before: ``AttributeError: 'NoneType' object has no attribute 'get'`` in ``_mcap_paths``.
    """
    bag = _bag(tmp_path / 'meta')
    (bag / 'metadata.yaml').write_text(text, encoding='latin-1')
    with pytest.warns(BagWarning, match='metadata.yaml'):
        reader = BagReader(bag)
    with reader:
        assert len(list(reader.messages())) == N
    with pytest.raises(BagCorruptError, match='metadata.yaml'):
        BagReader(bag, strict=True)


def test_metadata_fields_of_the_wrong_type_are_ignored(tmp_path: Path) -> None:
    """Wrong types, a path outside the bag and a negative count are named and dropped."""
    bag = _bag(tmp_path / 'types')
    meta = bag / 'metadata.yaml'
    doc = yaml.safe_load(meta.read_text())
    info = doc['rosbag2_bagfile_information']
    info.update(version='nine', message_count=-4, topics_with_message_count=[None, 'x'],
                relative_file_paths=['../../etc/passwd'])
    meta.write_text(yaml.safe_dump(doc))
    with pytest.warns(BagWarning, match='bad message_count, version; ignored'):
        reader = BagReader(bag)
    with reader:
        assert reader.mcap_paths == [_mcap(bag)]
        assert len(list(reader.messages())) == N


def test_lost_messages_counted_once_whatever_the_passes(tmp_path: Path) -> None:
    """
    Reading a damaged bag twice (``play --loop``) counts its loss once.

    Before: ``lost_messages += chunk.count`` ran on every pass.
    """
    bag = _bag(tmp_path / 'twice')
    path = _mcap(bag)
    data = bytearray(path.read_bytes())
    chunk = [pos for pos, op, _ in _records(bytes(data)) if op == 0x06][2]
    data[chunk + 9 + 40 + 50] ^= 0xFF  # inside the chunk's records: the CRC fails
    path.write_bytes(bytes(data))
    with pytest.warns(BagWarning, match='damaged chunk'):
        with BagReader(bag) as reader:
            first = len(list(reader.messages()))
            lost = reader.lost_messages
            second = len(list(reader.messages(['/cmd_vel'])))
            reader.read_raw()
            assert first == second == N - lost and lost > 0
            assert reader.lost_messages == lost
            assert reader.report().endswith(f'; {lost} messages lost')


def test_a_time_outside_its_chunk_is_damage(tmp_path: Path) -> None:
    """
    A message whose receive time left its chunk's range (a flipped bit, no CRC) is dropped.

    Before: it was delivered with a time 13 days away, and replay ran for millions of ticks.
    """
    bag = _bag(tmp_path / 'flip', chunk_crc=False)
    path = _mcap(bag)
    data = bytearray(path.read_bytes())
    chunk = [pos for pos, op, _ in _records(bytes(data)) if op == 0x06][1]
    (name_len,) = struct.unpack_from('<I', data, chunk + 9 + 28)
    first_message = chunk + 9 + 32 + name_len + 8
    log_at = first_message + 9 + 2 + 4
    (log,) = struct.unpack_from('<Q', data, log_at)
    struct.pack_into('<Q', data, log_at, log ^ (1 << 50))
    path.write_bytes(bytes(data))
    with pytest.warns(BagWarning, match="1 messages .* outside their chunk's time range"):
        with BagReader(bag) as reader:
            times = [m.log_time_ns for m in reader.messages()]
            assert reader.lost_messages == 1
    assert len(times) == N - 1 and max(times) < 1_000 + 20_000_000 * N


def test_time_past_2_63_is_damage(tmp_path: Path) -> None:
    """A receive time past 2^63 ns (CRC recomputed: well-formed) is dropped, not wrapped."""
    bag = _bag(tmp_path / 'far')
    path = _mcap(bag)
    data = bytearray(path.read_bytes())
    chunk = [pos for pos, op, _ in _records(bytes(data)) if op == 0x06][0]
    body = chunk + 9
    (name_len,) = struct.unpack_from('<I', data, body + 28)
    (size,) = struct.unpack_from('<Q', data, body + 32 + name_len)
    start = body + 32 + name_len + 8
    first = start
    while data[first] != 0x05:  # skip schema / channel records inside the chunk
        first += 9 + struct.unpack_from('<Q', data, first + 1)[0]
    struct.pack_into('<Q', data, first + 15, 2 ** 63 + 5)
    struct.pack_into('<Q', data, body + 8, 2 ** 64 - 1)  # the chunk's end time says so too
    struct.pack_into('<I', data, body + 24, zlib.crc32(bytes(data[start:start + size])))
    path.write_bytes(bytes(data))
    with pytest.warns(BagWarning, match='outside their chunk'):
        with BagReader(bag) as reader:
            times = [m.log_time_ns for m in reader.messages()]
    assert len(times) == N - 1 and min(times) >= 0


def test_zstd_chunk_claiming_2_63_bytes_fails_fast(tmp_path: Path) -> None:
    """A zstd chunk whose header claims 2^63 - 1 bytes decompresses what is there, then fails."""
    path = tmp_path / 'z'
    records = np.stack([np.frombuffer(_twist(float(i)), np.uint8) for i in range(N)])
    with BagWriter(path, chunk_size=3000, compression='zstd') as w:
        w.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist')
        w.write_many('/cmd_vel', records, 1_000 + 20_000_000 * np.arange(N))
    mcap = _mcap(path)
    data = bytearray(mcap.read_bytes())
    chunk = [pos for pos, op, _ in _records(bytes(data)) if op == 0x06][0]
    struct.pack_into('<Q', data, chunk + 9 + 16, 2 ** 63 - 1)
    mcap.write_bytes(bytes(data))
    with pytest.warns(BagWarning, match='damaged chunk .* holds .* its header says'):
        with BagReader(path) as reader:
            assert 0 < len(list(reader.messages())) < N


def test_decode_refuses_pl_cdr(tmp_path: Path) -> None:
    """A message with a PL_CDR encapsulation is refused by name, not decoded wrongly."""
    path = tmp_path / 'pl'
    with BagWriter(path) as w:
        w.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist')
        w.write('/cmd_vel', b'\x00\x03\x00\x00' + _twist(1.0)[4:], 1)
    with BagReader(path) as reader:
        with pytest.raises(BagCorruptError, match=r'encapsulation 0003 \(PL_CDR_LE\)'):
            reader.decode(next(reader.messages()))
