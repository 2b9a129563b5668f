"""
Mutation fuzzer for everything that reads bags: ``replay``, ``plot`` and ``play``'s reader.

Seeds are valid bags from three writers (this package's :class:`~diffdrive_ros.bag.BagWriter`
through ``replay``, rosbags' rosbag2 writer, mcap-ros2-support's writer), with Twist and
TwistStamped commands and odometry, uncompressed and zstd / lz4. Each case copies one seed and
applies one seeded mutation:

* ``bitflip``: one to eight bits flipped anywhere in the ``.mcap``;
* ``truncate``: the file cut at an arbitrary offset;
* ``huge``: a length or count field (record, chunk, string, sequence, index) replaced with
  2^32 + k, 2^63 - 1 or three times the file size (as far as its width allows);
* ``zero`` / ``duplicate``: a span zeroed, or copied over another place;
* ``metadata``: ``metadata.yaml`` truncated, bit-flipped, given wrong value types, or removed;
* ``compression``: a chunk whose compression name is unknown;
* ``timestamp``: a message, chunk or statistics time with a high bit flipped (chunk CRCs are
  recomputed, so the absurd time is well-formed), so that the bag spans centuries.

Every case runs through ``replay`` (its ``main``, in process), ``plot`` (``main``, figures for
every ``--figures-every``-th case, ``--no-figures`` otherwise) and ``play``'s reader (``main``
with ``--dry-run``). A case passes when each tool ends with exit 0 (and states the loss when
the reader found damage) or exit 2 with one line on stderr naming the file, with no traceback, no
exception escaping, no other warning, no output left under the final name or as a temporary,
no memory growth beyond ``--memory-mb`` (address space is capped, so an allocation sized by a
length field fails), and within ``2 x intact + 1 s`` (reported; the test suite only guards
against hangs, as no test asserts timing on the shared machine).

Run: ``.venv/bin/python bench/fuzz_bags.py --cases 10000 [--seed 1] [--commands 1000]
[--dir D]``; prints a table of outcomes and the slowest cases. ``test/bag/test_fuzz.py`` runs
160 cases of the same engine.
"""

import argparse
import contextlib
from dataclasses import dataclass, field
import io
import json
import os
from pathlib import Path
import resource
import shutil
import struct
import sys
import tempfile
import time
import traceback
from typing import Callable, Dict, List, Optional, Sequence, Tuple
import warnings
import zlib

import numpy as np
import yaml

NS = 1_000_000_000
T0 = 1_700_000_000 * NS
COMMANDS = 1000
RATE_HZ = 50
TOOLS = ('replay', 'plot', 'play')
KINDS = ('bitflip', 'truncate', 'huge', 'zero', 'duplicate', 'metadata', 'compression',
         'timestamp')


# --------------------------------------------------------------------------- seeds

@dataclass
class Seed:
    """A valid bag and its MCAP file."""

    name: str
    path: Path
    mcap: Path


def _commands(n: int, stamped: bool) -> Tuple[np.ndarray, Dict[str, np.ndarray]]:
    rng = np.random.default_rng(3)
    log = T0 + np.arange(n, dtype=np.int64) * (NS // RATE_HZ)
    columns = {}
    prefix = 'twist.' if stamped else ''
    columns[prefix + 'linear.x'] = rng.uniform(-0.5, 1.0, n)
    columns[prefix + 'angular.z'] = rng.uniform(-1.0, 1.0, n)
    if stamped:
        columns['header.stamp.sec'] = log // NS
        columns['header.stamp.nanosec'] = log % NS
    return log, columns


def _replayed(work: Path, name: str, stamped: bool, commands: int) -> Path:
    """Write ``commands`` commands at 50 Hz and replay them: cmd_vel, odom, joints, /tf."""
    from diffdrive_ros.bag.cdr import FixedLayout
    from diffdrive_ros.bag.writer import BagWriter
    from diffdrive_ros.replay import run as replay

    msgtype = 'geometry_msgs/msg/TwistStamped' if stamped else 'geometry_msgs/msg/Twist'
    log, columns = _commands(commands, stamped)
    layout = FixedLayout(msgtype, {'header': {'frame_id': 'base_link'}} if stamped else None)
    source = work / f'{name}_cmd'
    with BagWriter(source) as writer:
        writer.add_topic('/cmd_vel', msgtype)
        writer.write_many('/cmd_vel', layout.encode_many(commands, columns), log)
    out = work / f'{name}_replayed'
    replay.replay(str(source), str(out))
    shutil.rmtree(source)
    return out


def _ours(work: Path, name: str, stamped: bool, compression: str, commands: int,
          chunk_crc: bool = True) -> Seed:
    """Rewrite a replay output with BagWriter in 16 KiB chunks (a recording's many chunks)."""
    from diffdrive_ros.bag.reader import BagReader
    from diffdrive_ros.bag.writer import BagWriter

    source = _replayed(work, name, stamped, commands)
    out = work / name
    writer = BagWriter(out, chunk_size=16 * 1024, compression=compression, chunk_crc=chunk_crc)
    with BagReader(source) as bag, writer:
        items = []
        for topic, info in bag.topics.items():
            writer.add_topic(topic, info.type, qos=list(info.qos), definition=info.definition,
                             type_hash=info.type_hash)
            raw = bag.read_raw([topic])
            items.append((topic, [raw.message(i) for i in range(len(raw.sizes))],
                          raw.log_time_ns, raw.publish_time_ns))
        writer.write_batch(items)
    shutil.rmtree(source)
    return Seed(name, out, next(out.glob('*.mcap')))


def _rosbags(work: Path, commands: int) -> Seed:
    """Copy a replay output's cmd_vel and odom raw with rosbags' writer (1 MiB chunks)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import get_typestore, Stores

    from diffdrive_ros.bag.reader import BagReader

    store = get_typestore(Stores.ROS2_JAZZY)
    source = _replayed(work, 'rosbags', False, commands)
    out = work / 'rosbags_twist'
    with BagReader(source) as bag, Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {}
        for name, info in bag.topics.items():
            if name in ('/cmd_vel', '/odom'):
                conns[name] = w.add_connection(name, info.type, typestore=store)
        for msg in bag.messages(list(conns)):
            w.write(conns[msg.topic], msg.log_time_ns, msg.data)
    shutil.rmtree(source)
    return Seed('rosbags_twist', out, next(out.glob('*.mcap')))


def _mcap_ros2(work: Path, source: Seed) -> Seed:
    """Decode a TwistStamped seed and write it again with mcap-ros2-support (lz4 chunks)."""
    from mcap.writer import CompressionType
    from mcap_ros2.writer import Writer
    from rosbags.typesys import get_typestore, Stores

    from diffdrive_ros.bag.reader import BagReader

    store = get_typestore(Stores.ROS2_JAZZY)
    out = work / 'mcap_ros2_stamped_lz4.mcap'

    def plain(value: object) -> object:
        if hasattr(value, '__dataclass_fields__'):
            return {k: plain(getattr(value, k)) for k in value.__dataclass_fields__}
        if isinstance(value, np.ndarray):
            return value.tolist()
        if isinstance(value, list):
            return [plain(v) for v in value]
        return value

    with BagReader(source.path) as bag, open(out, 'wb') as handle:
        writer = Writer(handle, chunk_size=16 * 1024, compression=CompressionType.LZ4)
        schemas = {}
        for name in ('/cmd_vel', '/odom'):
            info = bag.topics[name]
            schemas[name] = writer.register_msgdef(info.type, info.definition)
        for msg in bag.messages(list(schemas)):
            value = plain(store.deserialize_cdr(msg.data, msg.type))
            writer.write_message(msg.topic, schemas[msg.topic], value, log_time=msg.log_time_ns,
                                 publish_time=msg.publish_time_ns)
        writer.finish()
    return Seed('mcap_ros2_stamped_lz4', out, out)


def build_seeds(work: Path, commands: int = COMMANDS, crcless: bool = False) -> List[Seed]:
    """
    Write the seed bags into ``work``.

    :param commands: commands in each seed (50 Hz; odometry and the rest follow); the rosbags
        seed has eight times as many, as rosbags writes 1 MiB chunks and a seed needs several.
    :param crcless: add a fifth seed without chunk CRCs (as ``replay --no-chunk-crc`` writes),
        so that damage inside chunks reaches the decoders instead of failing the CRC.
    """
    ours = _ours(work, 'ours_twist', False, 'none', commands)
    stamped = _ours(work, 'ours_stamped_zstd', True, 'zstd', commands)
    seeds = [ours, stamped, _rosbags(work, 8 * commands), _mcap_ros2(work, stamped)]
    if crcless:
        seeds.append(_ours(work, 'ours_stamped_nocrc', True, 'none', commands, chunk_crc=False))
    return seeds


# --------------------------------------------------------------------------- structure

@dataclass
class Fields:
    """Offsets of the fields a mutation aims at: ``(offset, width)`` lists."""

    lengths: List[Tuple[int, int]] = field(default_factory=list)
    times: List[Tuple[int, int]] = field(default_factory=list)
    chunks: List[Tuple[int, int, str]] = field(default_factory=list)  # record offset, len, name
    payloads: List[Tuple[int, int]] = field(default_factory=list)  # CDR data (offset, size)


def scan(data: bytes) -> Fields:
    """Locate length, count and time fields of an MCAP file (inside uncompressed chunks too)."""
    out = Fields()
    _scan_records(data, 8, len(data), out, top=True)
    return out


def _scan_records(data: bytes, pos: int, end: int, out: Fields, top: bool) -> None:
    while pos + 9 <= end:
        op, length = struct.unpack_from('<BQ', data, pos)
        body = pos + 9
        if op == 0 or op > 0x0F or body + length > end:
            return
        out.lengths.append((pos + 1, 8))
        if op == 0x06 and length >= 40:  # chunk
            out.times += [(body, 8), (body + 8, 8)]
            out.lengths.append((body + 16, 8))  # uncompressed size
            (name_len,) = struct.unpack_from('<I', data, body + 28)
            out.lengths.append((body + 28, 4))
            name = data[body + 32:body + 32 + name_len].decode('latin-1')
            out.lengths.append((body + 32 + name_len, 8))
            out.chunks.append((pos, length, name))
            if name == '':
                start = body + 32 + name_len + 8
                _scan_records(data, start, body + length, out, top=False)
        elif op == 0x05 and length >= 22:  # message
            out.times += [(body + 6, 8), (body + 14, 8)]
            out.payloads.append((body + 22, length - 22))
        elif op in (0x03, 0x04) and length >= 8:
            out.lengths.append((body + 2 if op == 0x03 else body + 4, 4))
        elif op == 0x07 and length >= 6:  # message index
            out.lengths.append((body + 2, 4))
            (records,) = struct.unpack_from('<I', data, body + 2)
            for k in range(min(records // 16, 4)):
                out.lengths.append((body + 6 + 16 * k + 8, 8))
                out.times.append((body + 6 + 16 * k, 8))
        elif op == 0x0B and length >= 46:  # statistics
            out.lengths.append((body, 8))
            out.times += [(body + 26, 8), (body + 34, 8)]
            out.lengths.append((body + 42, 4))
        elif op == 0x08 and length >= 40:  # chunk index
            out.times += [(body, 8), (body + 8, 8)]
            out.lengths += [(body + 16, 8), (body + 24, 8)]
        pos = body + length


def _fix_chunk_crcs(data: bytearray) -> None:
    """Recompute the CRC of every uncompressed chunk (so a mutated time is well-formed)."""
    pos = 8
    while pos + 9 <= len(data):
        op, length = struct.unpack_from('<BQ', data, pos)
        body = pos + 9
        if op == 0 or op > 0x0F or body + length > len(data):
            return
        if op == 0x06 and length >= 40:
            (name_len,) = struct.unpack_from('<I', data, body + 28)
            if name_len == 0:
                (size,) = struct.unpack_from('<Q', data, body + 32)
                start = body + 40
                (crc,) = struct.unpack_from('<I', data, body + 24)
                if crc:
                    struct.pack_into('<I', data, body + 24,
                                     zlib.crc32(bytes(data[start:start + size])))
        pos = body + length


# --------------------------------------------------------------------------- mutations

def _huge_values(size: int, width: int, rng: np.random.Generator) -> int:
    choices = [2 ** 32 + int(rng.integers(0, 64)), 2 ** 63 - 1, 3 * size]
    value = int(choices[int(rng.integers(0, len(choices)))])
    limit = 2 ** (8 * width) - 1
    return value if value <= limit else min(3 * size, limit) if rng.random() < 0.5 else limit


def mutate(seed: Seed, target: Path, kind: str, rng: np.random.Generator) -> str:
    """Copy ``seed`` to ``target`` and apply one mutation of ``kind``; return what was done."""
    if seed.path.is_dir():
        shutil.copytree(seed.path, target)
        mcap = target / seed.mcap.name
    else:
        target.mkdir()
        mcap = target / seed.mcap.name
        shutil.copy(seed.mcap, mcap)
    data = bytearray(mcap.read_bytes())
    size = len(data)
    note = ''
    if kind == 'bitflip':
        count = int(rng.integers(1, 9))
        for _ in range(count):
            at = int(rng.integers(0, size))
            data[at] ^= 1 << int(rng.integers(0, 8))
        note = f'{count} bits'
    elif kind == 'truncate':
        at = int(rng.integers(0, size))
        del data[at:]
        note = f'at {at} of {size}'
    elif kind == 'huge':
        fields = scan(bytes(data))
        pool = fields.lengths + [(o + 4 + 4 * int(rng.integers(0, max(1, n // 4 - 1))), 4)
                                 for o, n in fields.payloads[:50] if n >= 12]
        at, width = pool[int(rng.integers(0, len(pool)))]
        value = _huge_values(size, width, rng)
        data[at:at + width] = value.to_bytes(width, 'little')
        note = f'{width}-byte field at {at} = {value}'
    elif kind == 'zero':
        at = int(rng.integers(0, size))
        n = int(rng.integers(1, min(4096, size - at) + 1))
        data[at:at + n] = bytes(n)
        note = f'{n} bytes at {at}'
    elif kind == 'duplicate':
        a = int(rng.integers(0, size))
        n = int(rng.integers(1, min(4096, size - a) + 1))
        b = int(rng.integers(0, size))
        if rng.random() < 0.5:
            data[b:b + n] = data[a:a + n]
            note = f'{n} bytes from {a} over {b}'
        else:
            data[b:b] = data[a:a + n]
            note = f'{n} bytes from {a} inserted at {b}'
    elif kind == 'compression':
        chunks = scan(bytes(data)).chunks
        pos, length, name = chunks[int(rng.integers(0, len(chunks)))]
        body = pos + 9
        if name:
            new = (name[:-1] + '9').encode()
            data[body + 32:body + 32 + len(new)] = new
        else:
            new = b'brotli'
            struct.pack_into('<Q', data, pos + 1, length + len(new))
            struct.pack_into('<I', data, body + 28, len(new))
            data[body + 32:body + 32] = new
        note = f"chunk at {pos}: '{name}' -> '{new.decode()}'"
    elif kind == 'timestamp':
        fields = scan(bytes(data))
        at, _ = fields.times[int(rng.integers(0, len(fields.times)))]
        bit = int(rng.integers(40, 64))
        (value,) = struct.unpack_from('<Q', data, at)
        struct.pack_into('<Q', data, at, value ^ (1 << bit))
        _fix_chunk_crcs(data)
        note = f'time at {at}: bit {bit}'
    elif kind == 'metadata':
        note = _mutate_metadata(target, rng)
    else:
        raise ValueError(kind)
    mcap.write_bytes(bytes(data))
    return note


def _mutate_metadata(target: Path, rng: np.random.Generator) -> str:
    meta = target / 'metadata.yaml'
    if not meta.exists():  # a bare .mcap: damage the file instead
        mcap = next(target.glob('*.mcap'))
        data = bytearray(mcap.read_bytes())
        at = int(rng.integers(0, len(data)))
        data[at] ^= 0x10
        mcap.write_bytes(bytes(data))
        return f'(no metadata.yaml) bit at {at}'
    text = meta.read_bytes()
    how = int(rng.integers(0, 5))
    if how == 0:
        at = int(rng.integers(0, len(text)))
        meta.write_bytes(text[:at])
        return f'metadata.yaml truncated at {at}'
    if how == 1:
        data = bytearray(text)
        for _ in range(int(rng.integers(1, 5))):
            data[int(rng.integers(0, len(data)))] ^= 1 << int(rng.integers(0, 8))
        meta.write_bytes(bytes(data))
        return 'metadata.yaml bit flips'
    if how == 2:
        meta.unlink()
        return 'metadata.yaml removed'
    if how == 3:
        meta.write_bytes(bytes(rng.integers(0, 256, int(rng.integers(1, 400)), dtype=np.uint8)))
        return 'metadata.yaml garbage'
    doc = yaml.safe_load(text)
    info = doc['rosbag2_bagfile_information']
    keys = sorted(info)
    key = keys[int(rng.integers(0, len(keys)))]
    values = [None, 'x', [], {}, 2 ** 63 - 1, -1, ['../../x.mcap'], [{'a': None}], 3.5]
    info[key] = values[int(rng.integers(0, len(values)))]
    meta.write_text(yaml.safe_dump(doc))
    return f'metadata.yaml {key} = {info[key]!r}'


# --------------------------------------------------------------------------- running

@dataclass
class Run:
    """One tool on one case."""

    tool: str
    code: Optional[int]
    stdout: str
    stderr: str
    seconds: float
    error: Optional[str] = None  # a traceback, when an exception escaped
    warned: List[str] = field(default_factory=list)  # warnings not printed by the tool


def run_tool(tool: str, bag: Path, out: Path, figures: bool) -> Run:
    """Run one tool in process; capture its output, exit code, exceptions and warnings."""
    from diffdrive_ros.tools import replay
    from diffdrive_ros.tools import play, plot

    if tool == 'replay':
        argv = [str(bag), '-o', str(out), '-q']
        main: Callable[[List[str]], int] = replay.main
    elif tool == 'plot':
        argv = [str(bag), '-o', str(out)] + ([] if figures else ['--no-figures'])
        main = plot.main
    else:
        argv = [str(bag), '--dry-run']
        main = play.main
    stdout, stderr = io.StringIO(), io.StringIO()
    error = None
    code: Optional[int] = None
    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
            try:
                code = main(argv)
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else 1
            except BaseException:  # noqa: B902 - the fuzzer reports anything that escapes
                error = traceback.format_exc()
    seconds = time.perf_counter() - start
    warned = [f'{w.category.__name__}: {w.message}' for w in caught]
    return Run(tool, code, stdout.getvalue(), stderr.getvalue(), seconds, error, warned)


def check(run: Run, case_dir: Path, out: Path, damaged: bool) -> List[str]:
    """Return what is wrong with a run (empty: it passed)."""
    problems = []
    if run.error is not None:
        problems.append('exception: ' + run.error.strip().splitlines()[-1])
    if 'Traceback' in run.stderr or 'Traceback' in run.stdout:
        problems.append('traceback printed')
    if run.warned:
        problems.append('warning not handled: ' + run.warned[0])
    if run.code == 2:
        lines = run.stderr.strip().splitlines()
        if len(lines) != 1:
            problems.append(f'exit 2 with {len(lines)} stderr lines')
        elif case_dir.name not in lines[0] and 'error' not in lines[0]:
            problems.append('exit 2 without naming the file: ' + lines[0])
        if run.tool == 'replay' and out.exists():
            problems.append('exit 2 left an output')
    elif run.code == 0:
        if damaged and run.tool != 'plot' and 'warning' not in run.stderr:
            problems.append('damage found by the reader but no warning printed')
    elif run.error is None:
        problems.append(f'exit {run.code}')
    leftovers = [p.name for p in out.parent.iterdir() if '.partial' in p.name]
    if out.is_dir():
        leftovers += [p.name for p in out.iterdir() if '.partial' in p.name]
    if leftovers:
        problems.append('temporary left: ' + ', '.join(leftovers))
    return problems


#: The topics each tool reads (play: those whose type is installed here).
READS = {'replay': ('/cmd_vel',), 'plot': ('/cmd_vel', '/odom', '/joint_states'),
         'play': ('/cmd_vel', '/odom', '/joint_states', '/ground_truth')}


class ReaderDamage:
    """
    Whether the reader (not strict) finds damage reading what a tool reads, for one bag.

    One reader answers for every tool: the tools' topics are nested (:data:`READS`), and
    reading more topics of an open reader finds what a fresh reader reading them all finds.
    """

    def __init__(self, bag: Path) -> None:
        self.bag = bag
        self.reader = None
        self.read: set = set()
        self.broken = False

    def __call__(self, tool: str) -> bool:
        """Return whether the reader finds damage reading ``READS[tool]``."""
        with warnings.catch_warnings():
            warnings.simplefilter('ignore')
            try:
                from diffdrive_ros.bag.reader import BagReader

                if self.broken:
                    return True
                if self.reader is None:
                    self.reader = BagReader(self.bag)
                more = [t for t in READS[tool] if t in self.reader.topics and t not in self.read]
                self.reader.read_raw(more)  # what messages() reads, in bulk
                self.read.update(more)
                return self.reader.damage is not None or bool(self.reader.warnings)
            except Exception:  # noqa: B902 - a tool then fails or refuses the bag; checked there
                self.broken = True
                return True

    def close(self) -> None:
        """Close the reader."""
        if self.reader is not None:
            self.reader.close()


@dataclass
class Case:
    """A mutated bag and how each tool did on it."""

    number: int
    seed: str
    kind: str
    note: str
    runs: List[Run]
    problems: List[str]
    memory_mb: float

    def outcome(self, tool: str) -> str:
        """Return ``exit 0``, ``exit 2`` or ``FAIL`` for one tool."""
        run = next(r for r in self.runs if r.tool == tool)
        if any(p.startswith(tool + ':') for p in self.problems):
            return 'FAIL'
        return f'exit {run.code}'


def _max_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_case(number: int, seeds: Sequence[Seed], work: Path, master_seed: int,
             intact: Dict[Tuple[str, str], float], figures_every: int = 10,
             hang_factor: Optional[float] = None) -> Case:
    """
    Build and run case ``number`` (repeatable: its mutation depends on the seeds only).

    :param intact: ``(seed, tool) -> seconds`` on the intact bags, for the time limit.
    :param hang_factor: when given, the time limit is ``hang_factor * (2 x intact + 1 s)``
        (the test suite's hang guard); else exactly ``2 x intact + 1 s``.
    """
    rng = np.random.default_rng([master_seed, number])
    seed = seeds[number % len(seeds)]
    kind = KINDS[(number // len(seeds)) % len(KINDS)]
    case_dir = work / f'case{number:05d}'
    note = mutate(seed, case_dir, kind, rng)
    bag = case_dir if seed.path.is_dir() else case_dir / seed.mcap.name
    rss0 = _max_rss_mb()
    runs, problems = [], []
    damage = ReaderDamage(bag)
    for tool in TOOLS:
        out = work / f'out{number:05d}_{tool}'
        figures = tool == 'plot' and number % figures_every == 0
        run = run_tool(tool, bag, out, figures=figures)
        runs.append(run)
        limit = 2 * intact[(seed.name, tool + ('+figures' if figures else ''))] + 1.0
        if hang_factor is not None:
            limit *= hang_factor
        found = check(run, case_dir, out, run.code == 0 and damage(tool))
        if run.seconds > limit:
            # The machine is shared: time the case again, and the intact seed now, under the
            # load of the moment; the limit is 2 x the intact time measured then, plus 1 s.
            shutil.rmtree(out, ignore_errors=True)
            again = run_tool(tool, bag, out, figures=figures)
            run.seconds = min(run.seconds, again.seconds)
            shutil.rmtree(out, ignore_errors=True)
            now = run_tool(tool, seed.path, out, figures=figures).seconds
            limit = max(limit, (2 * now + 1.0) * (hang_factor or 1.0))
            if run.seconds > limit:
                found.append(f'{run.seconds:.2f} s > {limit:.2f} s (twice; intact now '
                             f'{now:.2f} s)')
        problems += [f'{tool}: {p}' for p in found]
        shutil.rmtree(out, ignore_errors=True)
    damage.close()
    shutil.rmtree(case_dir, ignore_errors=True)
    return Case(number, seed.name, kind, note, runs, problems, _max_rss_mb() - rss0)


def intact_times(seeds: Sequence[Seed], work: Path, repeat: int = 3
                 ) -> Dict[Tuple[str, str], float]:
    """
    Best of ``repeat`` in-process runs of each tool on each intact seed (after a warm-up run).

    Keys are ``(seed, tool)``, with tool ``plot+figures`` for plot drawing its figures.
    """
    times = {}
    for seed in seeds:
        for tool in TOOLS + ('plot+figures',):
            best = float('inf')
            for k in range(repeat + 1):
                out = work / f'intact_{seed.name}_{tool}_{k}'
                run = run_tool(tool.split('+')[0], seed.path, out, figures='+' in tool)
                if run.code != 0 or run.error:
                    raise RuntimeError(f'{tool} fails on the intact seed {seed.name}: '
                                       f'{run.error or run.stderr}')
                if k:
                    best = min(best, run.seconds)
                shutil.rmtree(out, ignore_errors=True)
            times[(seed.name, tool)] = best
    return times


@contextlib.contextmanager
def address_space_cap(extra_mb: int):
    """Cap this process's address space at its current size plus ``extra_mb``."""
    with open('/proc/self/statm') as handle:
        pages = int(handle.read().split()[0])
    current = pages * os.sysconf('SC_PAGE_SIZE')
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    resource.setrlimit(resource.RLIMIT_AS, (current + extra_mb * 2 ** 20, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


# --------------------------------------------------------------------------- report

def case_record(case: Case) -> dict:
    """Return a case as JSON-able data (for ``--json`` and ``--merge``)."""
    return {'number': case.number, 'seed': case.seed, 'kind': case.kind, 'note': case.note,
            'problems': case.problems, 'memory_mb': case.memory_mb,
            'runs': [{'tool': r.tool, 'code': r.code, 'seconds': r.seconds} for r in case.runs]}


def case_from_record(data: dict) -> Case:
    """Rebuild a :class:`Case` (without the tools' output) from :func:`case_record` data."""
    runs = [Run(r['tool'], r['code'], '', '', r['seconds']) for r in data['runs']]
    return Case(data['number'], data['seed'], data['kind'], data['note'], runs,
                data['problems'], data['memory_mb'])


def table(cases: Sequence[Case], seconds: float) -> str:
    """Return the Markdown table of outcomes per tool and mutation kind, and the slowest."""
    lines = [f'{len(cases)} cases in {seconds:.0f} s', '',
             '| mutation | cases | ' + ' | '.join(f'{t}: exit 0 / exit 2 / FAIL' for t in TOOLS)
             + ' |', '| --- | --- |' + ' --- |' * len(TOOLS)]
    for kind in KINDS + ('all',):
        mine = [c for c in cases if kind in ('all', c.kind)]
        cells = []
        for tool in TOOLS:
            outcomes = [c.outcome(tool) for c in mine]
            cells.append(f"{outcomes.count('exit 0')} / {outcomes.count('exit 2')} / "
                         f"{outcomes.count('FAIL')}")
        name = f'**{kind}**' if kind == 'all' else kind
        lines.append(f'| {name} | {len(mine)} | ' + ' | '.join(cells) + ' |')
    slow = sorted(((r.seconds, c, r) for c in cases for r in c.runs), key=lambda x: -x[0])[:3]
    lines.append('')
    for secs, c, r in slow:
        lines.append(f'slowest: {secs:.2f} s, {r.tool} on case {c.number} ({c.seed}, {c.kind}: '
                     f'{c.note}), exit {r.code}')
    grown = max(cases, key=lambda c: c.memory_mb)
    lines.append(f'largest peak-RSS growth in a case: {grown.memory_mb:.0f} MB (case '
                 f'{grown.number})')
    return '\n'.join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the long fuzz campaign and print its table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--cases', type=int, default=10000)
    parser.add_argument('--seed', type=int, default=1)
    parser.add_argument('--start', type=int, default=0, help='first case number')
    parser.add_argument('--dir', type=Path, default=None)
    parser.add_argument('--figures-every', type=int, default=20)
    parser.add_argument('--memory-mb', type=int, default=3000)
    parser.add_argument('--commands', type=int, default=COMMANDS,
                        help='commands per seed bag (50 Hz; the rosbags seed has 8x)')
    parser.add_argument('--crcless', action='store_true',
                        help='add a seed without chunk CRCs (damage reaches the decoders)')
    parser.add_argument('--json', type=Path, default=None, help='also write every case here')
    parser.add_argument('--merge', type=Path, nargs='+', default=None,
                        help='print the table of earlier --json files instead of running')
    # imported here: test/bag/test_fuzz.py loads this file by path, without bench/ on the path
    import docs_tables
    docs_tables.add_option(parser)
    args = parser.parse_args(argv)
    if args.merge and args.markdown:
        parser.error('--markdown writes the table of a run (its date, commit, load), '
                     'not of --merge')
    run = docs_tables.start('fuzz_bags', argv)
    if args.merge:
        docs = [json.loads(p.read_text()) for p in args.merge]
        cases = [case_from_record(c) for d in docs for c in d['cases']]
        print(table(sorted(cases, key=lambda c: c.number), max(d['seconds'] for d in docs)))
        return 1 if any(c.problems for c in cases) else 0
    os.environ.setdefault('MPLBACKEND', 'Agg')
    work = Path(tempfile.mkdtemp(prefix='fuzz_bags_', dir=args.dir))
    try:
        (work / 'seeds').mkdir()
        seeds = build_seeds(work / 'seeds', args.commands, args.crcless)
        intact = intact_times(seeds, work)
        print('intact (best of 3): ' + ', '.join(
            f'{s}/{t} {v:.3f} s' for (s, t), v in sorted(intact.items())))
        cases = []
        start = time.monotonic()
        with address_space_cap(args.memory_mb):
            for number in range(args.start, args.start + args.cases):
                case = run_case(number, seeds, work, args.seed, intact, args.figures_every)
                cases.append(case)
                if case.problems:
                    print(f'case {number} ({case.seed}, {case.kind}: {case.note}): '
                          + '; '.join(case.problems), flush=True)
                if len(cases) % 500 == 0:
                    print(f'... {len(cases)} cases, {time.monotonic() - start:.0f} s',
                          flush=True)
        elapsed = time.monotonic() - start
        if args.json is not None:
            args.json.write_text(json.dumps({'seconds': elapsed, 'load': os.getloadavg(),
                                             'cases': [case_record(c) for c in cases]}))
        print(table(cases, elapsed))
        if args.markdown:
            run.write(args.markdown, table(cases, elapsed))
        return 1 if any(c.problems for c in cases) else 0
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == '__main__':
    sys.exit(main())
