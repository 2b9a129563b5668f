"""
Fuzzer for the view: message content through its conversions, client frames through its server.

Two halves, each ``--cases`` cases, seeded (``--seed``):

* **message content**: a ``JointState`` or an ``Odometry``, written by this script's own CDR
  writer (not the view's), with one mutation, fed to
  :meth:`diffdrive_ros.view.robots.Robots.feed` while ``/tf`` and both tracks are watched, the one
  place every conversion of the view runs through (live and ``--bag`` alike). Mutations:
  ``stamp`` (sec and nanosec at and past their ranges), ``nonfinite`` (NaN, inf in the pose or
  the positions), ``long_string`` (frame ids and joint names up to 1 MB, with newlines and bad
  UTF-8), ``huge_array`` (up to 10^5 joints), ``wrong_length`` (a count that is not the number of
  elements: 0, too many, 2^32 - 1), ``truncate``, ``bitflip`` and ``header`` (the encapsulation
  bytes). A case passes when nothing escapes ``feed``, every message the view sends decodes with
  rclpy with ``nanosec < 1e9``, each warning is one line, and a good message fed after it is
  converted again, the error of each message dropped is a ``WireError`` (bad content; any other
  is a conversion's bug, as ``struct.error`` on the latest stamp was) and no message the view
  sends is longer than a full track with the longest names;
* **client frames**: the view (``view --bag SEED --loop --port 0``, a subprocess) is connected to
  at the address it prints (loopback only: the script refuses any other) over a WebSocket written
  by hand here, so that it can send what no library would: ``json`` (text that is not JSON, not an
  object, no ``op``), ``unknown_op``, ``subscribe`` (unknown, huge, negative or non-integer ids,
  10^4 subscriptions), ``binary`` (random binary messages, every opcode), ``playback`` (playback
  control with speeds inf, NaN, 0, -1 and seeks to 0 and 2^64 - 1, bad request ids),
  ``oversized`` (a frame declaring 2^63 - 1 bytes, or carrying up to 16 MB), ``bad_utf8``,
  ``bad_frame`` (unmasked, reserved bits and opcodes, a fragmented or long ping, a stray
  continuation), ``http`` (no handshake, garbage, a 64 KB header line, a wrong version) and
  ``abrupt`` (the connection cut mid-handshake or mid-frame, or reset). Each case ends with a
  ping: the connection was ``kept open`` (pong) or ``closed`` by the server. A case fails on a
  traceback, a line of stderr that is not one ``view: ...`` line or more than
  ``LINES_PER_CASE`` lines, a view that exits, a case
  that hangs (``--timeout``), or a health check that fails: every ``--check-every`` cases and at
  the end a new client gets ``serverInfo``, subscribes to ``/r1/odom`` and receives a message.

Memory: the view's RSS (``/proc/PID/status``) is sampled after every case, this process's own
(the content half) every 50; a half fails when its RSS grows more than ``--memory-mb`` over the
sample after its warm-up.

Run: ``.venv/bin/python bench/fuzz_view.py --cases 1000 [--seed 1] [--markdown
docs/hostile-input.md]``; ``test/bench/test_fuzz_view.py`` runs a few cases of both halves.
"""

import argparse
import base64
from dataclasses import dataclass, field
import json
import os
from pathlib import Path
import queue
import random
import re
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from typing import Callable, Dict, List, Optional, Sequence, Tuple

NS = 1_000_000_000
T0 = 1_700_000_000 * NS
CONTENT_KINDS = ('stamp', 'nonfinite', 'long_string', 'huge_array', 'wrong_length', 'truncate',
                 'bitflip', 'header')
FRAME_KINDS = ('json', 'unknown_op', 'subscribe', 'binary', 'playback', 'oversized', 'bad_utf8',
               'bad_frame', 'http', 'abrupt')
SOURCES = ('/r1/joint_states', '/r1/odom', '/r1/ground_truth')
WATCHED = {'/tf', '/r1/odom_path', '/r1/ground_truth_path'}
PROTOCOL = 'foxglove.sdk.v1'
#: The most stderr lines one client-frame case may cause (the view holds floods back).
LINES_PER_CASE = 250
LOOPBACK = ('127.0.0.1', 'localhost')
#: The longest frame id the view keeps, as docs/hostile-input.md states it (the fuzzer's own
#: figure, not ``wire.MAX_NAME_BYTES``: a bound raised in the code must fail here).
NAME_BYTES = 256


# --------------------------------------------------------------------------- a CDR writer

class Cdr:
    """Little- or big-endian XCDR1, alignment from after the 4-byte encapsulation header."""

    def __init__(self, big: bool = False) -> None:
        self.order = '>' if big else '<'
        self.out = bytearray(b'\x00\x00\x00\x00' if big else b'\x00\x01\x00\x00')

    def put(self, fmt: str, *values: object) -> 'Cdr':
        size = struct.calcsize('<' + fmt.lstrip('0123456789')[0])
        self.out += bytes(-(len(self.out) - 4) % size)
        self.out += struct.pack(self.order + fmt, *values)
        return self

    def string(self, text: bytes, length: Optional[int] = None) -> 'Cdr':
        self.put('I', len(text) + 1 if length is None else length)
        self.out += text + b'\0'
        return self

    def doubles(self, values: Sequence[float], count: Optional[int] = None) -> 'Cdr':
        self.put('I', len(values) if count is None else count)
        if values:
            self.put(f'{len(values)}d', *values)
        return self


def joint_state(sec: int = 1, nanosec: int = 0, frame: bytes = b'', names: Sequence[bytes] = (
        b'left_wheel_joint', b'right_wheel_joint'), positions: Sequence[float] = (0.5, -0.5),
        name_count: Optional[int] = None, position_count: Optional[int] = None,
        big: bool = False) -> bytes:
    """Return a ``sensor_msgs/msg/JointState``; a ``*_count`` overrides the count written."""
    w = Cdr(big).put('iI', sec, nanosec).string(frame)
    w.put('I', len(names) if name_count is None else name_count)
    for name in names:
        w.string(name)
    w.doubles(positions, position_count).doubles([]).doubles([])
    return bytes(w.out)


def odometry(sec: int = 1, nanosec: int = 0, frame: bytes = b'r1/odom',
             child: bytes = b'r1/base_link', pose: Sequence[float] = (1.0, 2.0, 0.0, 0, 0, 0, 1),
             frame_length: Optional[int] = None, big: bool = False) -> bytes:
    """Return a ``nav_msgs/msg/Odometry``; ``frame_length`` overrides the frame id's length."""
    w = Cdr(big).put('iI', sec, nanosec).string(frame, frame_length).string(child)
    w.put('7d', *pose).put('36d', *([0.0] * 36)).put('6d', *([0.0] * 6)).put('36d', *([0.0] * 36))
    return bytes(w.out)


# --------------------------------------------------------------------------- message content

STAMP_SECS = (0, 1, -1, 2 ** 31 - 1, -2 ** 31)
STAMP_NANOS = (0, 999_999_999, NS, 2 ** 32 - 1, 2 ** 31)
BAD_FLOATS = (float('nan'), float('inf'), -float('inf'))


def _text(rng: random.Random, size: int) -> bytes:
    pieces = [b'frame', b'\n[ERROR] FORGED', b'\xff\xfe', b'\x00', b'\xe2\x82', b'/r1/']
    out = bytearray()
    while len(out) < size:
        out += rng.choice(pieces)
    return bytes(out[:size])


def content_case(rng: random.Random, kind: str) -> Tuple[str, bytes, str]:
    """Return ``(source topic, CDR bytes, note)`` of one mutated message."""
    topic = rng.choice(SOURCES)
    joints = topic.endswith('joint_states')
    big = rng.random() < 0.2
    good = joint_state(big=big) if joints else odometry(big=big)
    if kind == 'stamp':
        sec, nanosec = rng.choice(STAMP_SECS), rng.choice(STAMP_NANOS)
        data = joint_state(sec, nanosec, big=big) if joints else odometry(sec, nanosec, big=big)
        return topic, data, f'sec {sec} nanosec {nanosec}'
    if kind == 'nonfinite':
        bad = rng.choice(BAD_FLOATS)
        if joints:
            return topic, joint_state(positions=(0.0, bad), big=big), f'position {bad}'
        pose = [0.0] * 6 + [1.0]
        pose[rng.randrange(7)] = bad
        return topic, odometry(pose=pose, big=big), f'pose {bad}'
    if kind == 'long_string':
        size = rng.choice((257, 4096, 200_000, 1_000_000))
        text = _text(rng, size)
        if joints:
            which = rng.choice(('frame', 'name'))
            if which == 'frame':
                return topic, joint_state(frame=text, big=big), f'frame id of {size} bytes'
            return topic, joint_state(names=(text, b'right_wheel_joint'), big=big), \
                f'joint name of {size} bytes'
        which = rng.choice(('frame', 'child'))
        data = odometry(frame=text, big=big) if which == 'frame' else odometry(child=text, big=big)
        return topic, data, f'{which} id of {size} bytes'
    if kind == 'huge_array':
        count = rng.choice((257, 10_000, 100_000))
        if not joints:
            topic = '/r1/joint_states'
        if rng.random() < 0.5:
            return topic, joint_state(names=[b'j%d' % i for i in range(count)], positions=[]), \
                f'{count} joint names'
        return topic, joint_state(names=[], positions=[0.1] * count), f'{count} positions'
    if kind == 'wrong_length':
        if not joints:
            size = rng.choice((0, 2, 2 ** 31, 2 ** 32 - 1))
            return topic, odometry(frame_length=size, big=big), f'frame id length {size}'
        count = rng.choice((0, 1, 3, 1000, 2 ** 32 - 1))
        if rng.random() < 0.5:
            return topic, joint_state(name_count=count, big=big), f'name count {count}'
        return topic, joint_state(position_count=count, big=big), f'position count {count}'
    data = bytearray(good)
    if kind == 'truncate':
        cut = rng.randrange(len(data))
        return topic, bytes(data[:cut]), f'cut at {cut} of {len(data)}'
    if kind == 'bitflip':
        flips = rng.randrange(1, 9)
        for _ in range(flips):
            data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
        return topic, bytes(data), f'{flips} bits'
    data[:4] = bytes(rng.randrange(256) for _ in range(4))
    return topic, bytes(data), f'header {bytes(data[:4]).hex()}'


class _Recorder:
    """What :class:`Robots` uses of the server's channels: everything watched, sends recorded."""

    def __init__(self) -> None:
        self.sent: List[Tuple[str, bytes]] = []

    def advertise(self, topic: str, msgtype: str, definition: str, latched: bool = False) -> bool:
        return True

    def log(self, topic: str, data: bytes, log_time: int) -> None:
        self.sent.append((topic, data))

    send = log

    def subscribed(self, topic: str) -> bool:
        return topic in WATCHED


@dataclass
class Case:
    """One case and what came of it."""

    half: str
    number: int
    kind: str
    note: str
    outcome: str = ''  # content: converted / dropped; frames: kept open / closed
    problems: List[str] = field(default_factory=list)
    seconds: float = 0.0
    lines: int = 0  # frames: the view's stderr lines during the case


def _rss_mb(pid: int) -> float:
    with open(f'/proc/{pid}/status') as handle:
        for line in handle:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024
    return 0.0


def _decodes(topic: str, data: bytes) -> Optional[str]:
    """Return what is wrong with one message the view sent, or None."""
    from rclpy.serialization import deserialize_message

    if topic == '/tf':
        from tf2_msgs.msg import TFMessage
        msg = deserialize_message(data, TFMessage)
        stamps = [t.header.stamp for t in msg.transforms]
    else:
        from nav_msgs.msg import Path
        msg = deserialize_message(data, Path)
        stamps = [msg.header.stamp] + [p.header.stamp for p in msg.poses]
    if any(s.nanosec >= NS for s in stamps):
        return f'{topic}: a stamp with nanosec >= 1e9'
    return None


def _most_sent() -> int:
    """Return the most bytes one message the view sends may hold (a full track, longest names)."""
    from diffdrive_ros.view.robots import PATH_POSES

    return 64 + NAME_BYTES + PATH_POSES * (8 + 4 + NAME_BYTES + 1 + 7 + 56)


class _Drops:
    """The robots' drop warnings, noting each error (the fuzzer looks at its type)."""

    def __init__(self, drops: Callable[[str, str, BaseException], None],
                 errors: List[BaseException]) -> None:
        self._drops, self._errors = drops, errors

    @property
    def dropped(self) -> int:
        return self._drops.dropped

    def __call__(self, channel: str, source: str, err: BaseException) -> None:
        self._errors.append(err)
        self._drops(channel, source, err)


class ContentFuzzer:
    """The robots' models of one robot, ``/r1``, fed the cases one after the other."""

    def __init__(self) -> None:
        from diffdrive_ros.view.description import expand
        from diffdrive_ros.view.robots import Robots

        self.channels = _Recorder()
        self.lines: List[str] = []
        self.robots = Robots(self.channels, expand(''), warn=self.lines.append)
        self.errors: List[BaseException] = []  # why each message was dropped
        self.robots.drops = _Drops(self.robots.drops, self.errors)
        self.robots.add('/r1', '/r1/joint_states', T0)
        self.robots.sources()
        self.good_stamp = 0

    def run(self, case: Case, topic: str, data: bytes) -> None:
        """Feed one case, then a good message of each source; note what went wrong."""
        from diffdrive_ros.view.wire import WireError

        robots, channels = self.robots, self.channels
        channels.sent.clear()
        before, lines, errors = robots.drops.dropped, len(self.lines), len(self.errors)
        try:
            robots.feed(topic, data, T0)
        except BaseException as err:  # noqa: B902 (the fuzzer's whole point)
            case.problems.append('raised ' + ''.join(
                traceback.format_exception_only(type(err), err)).strip()[:300])
            return
        case.outcome = 'dropped' if robots.drops.dropped > before else 'converted'
        for err in self.errors[errors:]:
            if not isinstance(err, WireError):  # bad content is a WireError; else a bug
                case.problems.append(f'the conversion raised {type(err).__name__}: '
                                     f'{str(err)[:200]}')
        for line in self.lines[lines:]:
            if '\n' in line or '\r' in line or len(line) > 500:
                case.problems.append(f'warning not one short line: {line[:120]!r}')
        self.good_stamp += 1
        for source in SOURCES:
            stamp = self.good_stamp * NS
            good = joint_state(stamp // NS) if source.endswith('states') else odometry(stamp // NS)
            robots.feed(source, good, T0)
        if robots.drops.dropped != before + (case.outcome == 'dropped'):
            case.problems.append('a good message after it was dropped')
        for sent_topic, sent in channels.sent:
            if len(sent) > _most_sent():
                case.problems.append(f'{sent_topic}: {len(sent)} bytes sent (the bounds give at '
                                     f'most {_most_sent()}): a size from content not bounded')
            try:
                wrong = _decodes(sent_topic, sent)
            except Exception as err:  # noqa: B902
                wrong = f'{sent_topic}: rclpy cannot decode what the view sent: {err}'
            if wrong:
                case.problems.append(wrong)
        if not any(t == '/tf' for t, _ in channels.sent):
            case.problems.append('no /tf after a good joint_states')


def run_content(cases: int, seed: int, memory_mb: float, log: Callable[[str], None]
                ) -> Tuple[List[Case], Dict[str, float]]:
    """Run the content half; return its cases and its memory figures."""
    fuzzer = ContentFuzzer()
    out: List[Case] = []
    base = peak = _rss_mb(os.getpid())
    for number in range(cases):
        rng = random.Random(f'content {seed} {number}')
        kind = CONTENT_KINDS[number % len(CONTENT_KINDS)]
        topic, data, note = content_case(rng, kind)
        case = Case('message content', number, kind, f'{topic}: {note}')
        start = time.monotonic()
        fuzzer.run(case, topic, data)
        case.seconds = time.monotonic() - start
        out.append(case)
        if number == min(cases // 2, 50):  # (cases - 1 left a short run no check at all)
            base = peak = _rss_mb(os.getpid())  # after every kind has run once
        if number % 50 == 0 or number == cases - 1:
            peak = max(peak, _rss_mb(os.getpid()))
            if peak - base > memory_mb:
                case.problems.append(f'RSS grew {peak - base:.0f} MB (more than {memory_mb})')
        if case.problems:
            log(f'content case {number} ({kind}: {case.note}): ' + '; '.join(case.problems))
    return out, {'base': base, 'peak': peak, 'end': _rss_mb(os.getpid()),
                 'warnings': len(fuzzer.lines)}


# --------------------------------------------------------------------------- the view's server

def seed_bag(path: Path, seconds: float = 20.0) -> Path:
    """Write the bag the view serves: one robot's odom and joint_states at 50 Hz."""
    from diffdrive_ros.bag import BagWriter

    with BagWriter(path) as w:
        w.add_topic('/r1/odom', 'nav_msgs/msg/Odometry')
        w.add_topic('/r1/joint_states', 'sensor_msgs/msg/JointState')
        for i in range(int(seconds * 50)):
            stamp = T0 + i * NS // 50
            sec, nanosec = divmod(stamp, NS)
            w.write('/r1/odom', odometry(sec, nanosec, pose=(i * 0.01, 0, 0, 0, 0, 0, 1)), stamp)
            w.write('/r1/joint_states', joint_state(sec, nanosec, positions=(i * 0.1, i * 0.1)),
                    stamp + 1)
    return path


class View:
    """``view --bag BAG --loop --port 0``, its stderr read by a thread."""

    def __init__(self, bag: Path, timeout: float) -> None:
        env = dict(os.environ)
        self.p = subprocess.Popen(
            [sys.executable, '-m', 'diffdrive_ros.tools.view', '--bag', str(bag), '--loop',
             '--port', '0'], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE, text=True, env=env)
        self.lines: List[str] = []
        self._q: 'queue.Queue[str]' = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()
        end = time.monotonic() + timeout
        self.host, self.port = '', 0
        while time.monotonic() < end and not self.port:
            self.poll(0.2)
            for line in self.lines:
                match = re.search(r'ws://([^\s/:]+|\[[^\]]+\]):(\d+)', line)
                if match:
                    self.host, self.port = match.group(1), int(match.group(2))
            if self.p.poll() is not None:
                break
        if not self.port:
            self.stop()
            raise RuntimeError(f'the view did not say where it serves: {self.lines[-5:]}')
        if self.host not in LOOPBACK:
            self.stop()
            raise RuntimeError(f'the view serves on {self.host}, not loopback: not fuzzed')
        self.host = '127.0.0.1'

    def _read(self) -> None:
        for line in self.p.stderr:
            self._q.put(line.rstrip('\n'))

    def poll(self, wait: float = 0.0) -> List[str]:
        """Collect the stderr lines written so far; return the new ones."""
        new = []
        try:
            new.append(self._q.get(timeout=wait) if wait else self._q.get_nowait())
            while True:
                new.append(self._q.get_nowait())
        except queue.Empty:
            pass
        self.lines += new
        return new

    def stop(self) -> Optional[int]:
        if self.p.poll() is None:
            self.p.send_signal(2)
            try:
                self.p.wait(20)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()
        self.poll(0.2)
        return self.p.returncode


def ws_frame(opcode: int, payload: bytes, fin: bool = True, mask: bool = True, rsv: int = 0,
             length: Optional[int] = None) -> bytes:
    """Return one WebSocket frame; ``length`` overrides the length written in its header."""
    n = len(payload) if length is None else length
    head = bytearray([(0x80 if fin else 0) | (rsv << 4) | opcode])
    bit = 0x80 if mask else 0
    if n < 126:
        head.append(bit | n)
    elif n < 65536:
        head += bytes([bit | 126]) + struct.pack('>H', n)
    else:
        head += bytes([bit | 127]) + struct.pack('>Q', n)
    if not mask:
        return bytes(head) + payload
    key = os.urandom(4)
    body = bytes(b ^ key[i % 4] for i, b in enumerate(payload)) if len(payload) < 4096 else \
        _mask_fast(payload, key)
    return bytes(head) + key + body


def _mask_fast(payload: bytes, key: bytes) -> bytes:
    n = len(payload)
    keys = int.from_bytes((key * (n // 4 + 1))[:n], 'little')
    return (int.from_bytes(payload, 'little') ^ keys).to_bytes(n, 'little')


def handshake_request(port: int, protocol: str = PROTOCOL, version: str = '13',
                      extra: str = '') -> bytes:
    """Return a WebSocket upgrade request (no Origin, as a native client sends it)."""
    key = base64.b64encode(os.urandom(16)).decode()
    return (f'GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n'
            f'Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n'
            f'Sec-WebSocket-Version: {version}\r\nSec-WebSocket-Protocol: {protocol}\r\n'
            f'{extra}\r\n').encode()


class Socket:
    """A client connection to the view, with a deadline on every read."""

    def __init__(self, port: int, timeout: float) -> None:
        self.s = socket.create_connection(('127.0.0.1', port), timeout=timeout)
        self.buf = b''

    def send(self, data: bytes) -> bool:
        try:
            self.s.sendall(data)
            return True
        except OSError:
            return False

    def _fill(self) -> bool:
        try:
            chunk = self.s.recv(65536)
        except (socket.timeout, OSError):
            return False
        if not chunk:
            return False
        self.buf += chunk
        return True

    def upgrade(self, port: int) -> Optional[str]:
        """Do the handshake; return the status line, or None if the server closed."""
        self.send(handshake_request(port))
        while b'\r\n\r\n' not in self.buf:
            if not self._fill():
                return None
        head, self.buf = self.buf.split(b'\r\n\r\n', 1)
        return head.split(b'\r\n', 1)[0].decode('latin-1')

    def frame(self) -> Optional[Tuple[int, bytes]]:
        """Return the server's next frame, unmasked; None on close, reset or timeout."""
        while True:
            if len(self.buf) >= 2:
                n, at = self.buf[1] & 0x7F, 2
                if n == 126 and len(self.buf) >= 4:
                    n, at = struct.unpack('>H', self.buf[2:4])[0], 4
                elif n == 127 and len(self.buf) >= 10:
                    n, at = struct.unpack('>Q', self.buf[2:10])[0], 10
                if n < 126 or at > 2:
                    if len(self.buf) >= at + n:
                        opcode, data = self.buf[0] & 0x0F, self.buf[at:at + n]
                        self.buf = self.buf[at + n:]
                        return opcode, data
            if not self._fill():
                return None

    def close(self, reset: bool = False) -> None:
        if reset:
            self.s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack('ii', 1, 0))
        try:
            self.s.close()
        except OSError:
            pass


def _json(obj: object) -> bytes:
    return ws_frame(1, json.dumps(obj).encode())


def _playback(rng: random.Random) -> Tuple[bytes, str]:
    speed = rng.choice((float('inf'), float('nan'), 0.0, -1.0, 1e38, 0.5, 1e-30))
    seek = rng.choice((None, 0, 2 ** 64 - 1, T0 - NS, T0 + 5 * NS, rng.randrange(2 ** 64)))
    request_id = rng.choice((b'r', b'', b'\xff\xfe', b'x' * 10_000))
    id_length = rng.choice((len(request_id), len(request_id), 2 ** 32 - 1))
    body = struct.pack('<BfBQI', rng.choice((0, 0, 1, 7)), speed, seek is not None, seek or 0,
                       id_length) + request_id
    return ws_frame(2, b'\x03' + body), f'speed {speed} seek {seek} id {len(request_id)} B'


def frame_case(rng: random.Random, kind: str, port: int) -> Tuple[List[Tuple[str, bytes]], str]:
    """
    Return the steps of one case and its note.

    A step is ``('upgrade', b'')`` (the handshake), ``('send', bytes)``, ``('probe', b'')`` (a
    ping; a pong means the connection was kept open), ``('close', b'')`` or ``('reset', b'')``.
    """
    up = [('upgrade', b'')]
    if kind == 'json':
        text = rng.choice((b'{', b'[]', b'null', b'"op"', b'{"x": 1}', b'{"op": 3}',
                           b'{"op": null, "op": "subscribe"}', b'1e999', b'{' * 10_000))
        return up + [('send', ws_frame(1, text)), ('probe', b'')], f'{text[:24]!r}'
    if kind == 'unknown_op':
        op = rng.choice(('x', '', 'advertise', 'getParameters', 'fetchAsset', 'serverInfo',
                         'subscribeConnectionGraph', 'setParameters', 'a' * 100_000))
        extra = rng.choice(({}, {'parameterNames': ['*'] * 1000}, {'id': -1}, {'uri': 'file:///'}))
        return up + [('send', _json({'op': op, **extra})), ('probe', b'')], f'op {op[:20]!r}'
    if kind == 'subscribe':
        ids = rng.choice((2 ** 32 - 1, 2 ** 64, -1, 1.5, 'x', None, 10 ** 30, 1))
        many = rng.choice((1, 1, 10_000))
        subs = [{'id': i, 'channelId': ids} for i in range(many)]
        if rng.random() < 0.3:
            subs = [{'id': ids, 'channelId': 1}] * many
        op = rng.choice(('subscribe', 'subscribe', 'unsubscribe'))
        body = {'op': op, 'subscriptions': subs} if op == 'subscribe' else \
            {'op': op, 'subscriptionIds': [ids] * many}
        return up + [('send', _json(body)), ('probe', b'')], f'{op} {many} x {ids!r}'
    if kind == 'binary':
        opcode = rng.randrange(256)
        payload = bytes([opcode]) + os.urandom(rng.choice((0, 1, 4, 13, 200, 5000)))
        return up + [('send', ws_frame(2, payload)), ('probe', b'')], \
            f'opcode {opcode}, {len(payload)} B'
    if kind == 'playback':
        data, note = _playback(rng)
        return up + [('send', data), ('probe', b'')], note
    if kind == 'oversized':
        if rng.random() < 0.5:
            declared = rng.choice((2 ** 63 - 1, 2 ** 40, 2 ** 31))
            return up + [('send', ws_frame(2, b'\x01' * 100, length=declared)), ('close', b'')], \
                f'declares {declared} B'
        size = rng.choice((1, 4, 16)) * 1024 * 1024
        opcode = rng.choice((1, 2))
        payload = (b'{"op":"x","d":"' + b'a' * size + b'"}') if opcode == 1 else b'\x01' * size
        return up + [('send', ws_frame(opcode, payload)), ('probe', b'')], \
            f'{size // 1048576} MB {"text" if opcode == 1 else "binary"}'
    if kind == 'bad_utf8':
        text = rng.choice((b'\xff', b'{"op":"subscribe\xc3"}', b'\xed\xa0\x80', b'\xc0\xaf'))
        return up + [('send', ws_frame(1, text)), ('probe', b'')], f'{text!r}'
    if kind == 'bad_frame':
        which = rng.choice(('unmasked', 'rsv', 'opcode', 'fragmented ping', 'long ping',
                            'continuation', 'close code', 'interleaved'))
        frames = {
            'unmasked': ws_frame(1, b'{"op":"x"}', mask=False),
            'rsv': ws_frame(1, b'{}', rsv=rng.randrange(1, 8)),
            'opcode': ws_frame(rng.choice((3, 4, 5, 6, 7, 11, 12, 15)), b'x'),
            'fragmented ping': ws_frame(9, b'x', fin=False),
            'long ping': ws_frame(9, b'p' * 200),
            'continuation': ws_frame(0, b'x'),
            'close code': ws_frame(8, struct.pack('>H', rng.choice((0, 999, 1005, 5000)))
                                   + b'\xff'),
            'interleaved': ws_frame(1, b'{"op"', fin=False) + ws_frame(2, b'\x01'),
        }
        return up + [('send', frames[which]), ('probe', b'')], which
    if kind == 'http':
        which = rng.choice(('garbage', 'long header', 'version', 'protocol', 'no key', 'post'))
        data = {
            'garbage': os.urandom(rng.choice((1, 100, 70_000))),
            'long header': handshake_request(port, extra='X-Long: ' + 'a' * 65536 + '\r\n'),
            'version': handshake_request(port, version=rng.choice(('8', '99', ''))),
            'protocol': handshake_request(port, protocol=rng.choice(('', 'x', 'a' * 5000))),
            'no key': b'GET / HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: '
                      b'Upgrade\r\n\r\n',
            'post': b'POST / HTTP/1.1\r\nContent-Length: 999999999\r\n\r\nabc',
        }[which]
        return [('send', data), ('probe', b'')], which
    which = rng.choice(('mid-handshake', 'mid-frame', 'reset', 'after subscribe'))
    if which == 'mid-handshake':
        request = handshake_request(port)
        return [('send', request[:rng.randrange(1, len(request))]), ('close', b'')], which
    if which == 'mid-frame':
        data = _json({'op': 'subscribe', 'subscriptions': [{'id': 1, 'channelId': 1}]})
        return up + [('send', data[:rng.randrange(1, len(data))]), ('close', b'')], which
    if which == 'reset':
        return up + [('reset', b'')], which
    return up + [('send', _json({'op': 'subscribe', 'subscriptions': [
        {'id': i, 'channelId': i} for i in range(1, 20)]})), ('reset', b'')], which


def _probe(sock: Socket, timeout: float) -> str:
    """Send a ping; return ``kept open`` on its pong, ``closed`` if the server closed."""
    if not sock.send(ws_frame(9, b'probe')):
        return 'closed'
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        got = sock.frame()
        if got is None:
            return 'closed'
        if got[0] == 10 and got[1] == b'probe':
            return 'kept open'
        if got[0] == 8:
            return 'closed'
    return 'no answer'


def health(port: int, timeout: float) -> Optional[str]:
    """Connect anew, get serverInfo, subscribe to /r1/odom, receive one: None, or why not."""
    try:
        sock = Socket(port, timeout)
    except OSError as err:
        return f'cannot connect: {err}'
    try:
        status = sock.upgrade(port)
        if status is None or ' 101 ' not in status + ' ':
            return f'handshake: {status}'
        # a fuzzed playback request may have paused the bag: play, as a viewer would
        sock.send(ws_frame(2, b'\x03' + struct.pack('<BfBQI', 0, 1.0, 0, 0, 1) + b'h'))
        odom, end = None, time.monotonic() + timeout
        info = False
        while time.monotonic() < end:
            got = sock.frame()
            if got is None:
                return 'closed, or nothing sent within the timeout'
            opcode, data = got
            if opcode == 1:
                msg = json.loads(data)
                info = info or msg.get('op') == 'serverInfo'
                for channel in msg.get('channels', []) if msg.get('op') == 'advertise' else []:
                    if channel['topic'] == '/r1/odom':
                        odom = channel['id']
                        sock.send(_json({'op': 'subscribe',
                                         'subscriptions': [{'id': 7, 'channelId': odom}]}))
            elif opcode == 2 and data[:1] == b'\x01' and data[1:5] == struct.pack('<I', 7):
                return None if info else 'a message before serverInfo'
        return 'no serverInfo' if not info else 'no /r1/odom message'
    except (OSError, ValueError) as err:
        return f'{type(err).__name__}: {err}'
    finally:
        sock.close()


def run_frames(cases: int, seed: int, memory_mb: float, timeout: float, check_every: int,
               work: Path, log: Callable[[str], None]) -> Tuple[List[Case], Dict[str, float]]:
    """Run the client-frame half against one view; return its cases and memory figures."""
    view = View(seed_bag(work / 'seed'), timeout)
    out: List[Case] = []
    checks = 0
    try:
        problem = health(view.port, timeout)
        if problem:
            raise RuntimeError(f'the view does not answer before any case: {problem}')
        base = peak = _rss_mb(view.p.pid)
        for number in range(cases):
            rng = random.Random(f'frames {seed} {number}')
            kind = FRAME_KINDS[number % len(FRAME_KINDS)]
            steps, note = frame_case(rng, kind, view.port)
            case = Case('client frames', number, kind, note)
            start = time.monotonic()
            try:
                case.outcome = _run_steps(steps, view.port, timeout)
            except OSError as err:
                case.problems.append(f'cannot connect: {err}')
            case.seconds = time.monotonic() - start
            if case.outcome == 'no answer':
                case.problems.append(f'no pong and no close in {timeout} s')
            if case.seconds > timeout * 3:
                case.problems.append(f'hung {case.seconds:.0f} s')
            if (number + 1) % check_every == 0 or number == cases - 1:
                problem = health(view.port, timeout)
                checks += 1
                if problem:
                    case.problems.append(f'health check: {problem}')
            new = view.poll()
            case.lines = len(new)
            if case.lines > LINES_PER_CASE:
                case.problems.append(f'{case.lines} stderr lines (more than {LINES_PER_CASE})')
            for line in new:
                if 'Traceback' in line or not line.startswith('view: '):
                    case.problems.append(f'stderr: {line[:200]!r}')
            if view.p.poll() is not None:
                case.problems.append(f'the view exited {view.p.returncode}')
            rss = _rss_mb(view.p.pid) if view.p.poll() is None else peak
            if number == min(cases // 2, 2 * len(FRAME_KINDS)):
                base = peak = rss  # after every kind has run (twice in a long run)
            peak = max(peak, rss)
            if peak - base > memory_mb:
                case.problems.append(f'view RSS grew {peak - base:.0f} MB (more than '
                                     f'{memory_mb})')
            out.append(case)
            if case.problems:
                log(f'frames case {number} ({kind}: {case.note}): ' + '; '.join(case.problems))
                if view.p.poll() is not None:
                    break
        end = _rss_mb(view.p.pid) if view.p.poll() is None else float('nan')
        lines = len(view.lines)
    finally:
        code = view.stop()
    if code not in (0, None) and out:
        out[-1].problems.append(f'the view exited {code} at SIGINT')
    return out, {'base': base, 'peak': peak, 'end': end, 'checks': checks, 'lines': lines}


def _run_steps(steps: List[Tuple[str, bytes]], port: int, timeout: float) -> str:
    sock = Socket(port, timeout)
    outcome = 'closed'
    try:
        for step, data in steps:
            if step == 'upgrade':
                status = sock.upgrade(port)
                if status is None or ' 101 ' not in status + ' ':
                    return 'closed'
            elif step == 'send':
                if not sock.send(data):
                    return 'closed'
            elif step == 'probe':
                outcome = _probe(sock, timeout)
            elif step == 'reset':
                sock.close(reset=True)
        return outcome
    finally:
        sock.close()


# --------------------------------------------------------------------------- the table

def table(cases: Sequence[Case], content_mem: Dict[str, float], frames_mem: Dict[str, float],
          seconds: float) -> str:
    """Return the Markdown table of outcomes per half and kind, and the memory figures."""
    lines = [f'{len(cases)} cases in {seconds:.0f} s', '',
             '| input | kind | cases | converted / kept open | dropped / closed | FAIL |',
             '| --- | --- | --- | --- | --- | --- |']
    for half, kinds, ok, refused in (('message content', CONTENT_KINDS, 'converted', 'dropped'),
                                     ('client frames', FRAME_KINDS, 'kept open', 'closed')):
        mine = [c for c in cases if c.half == half]
        for kind in kinds + ('all',):
            rows = [c for c in mine if kind in ('all', c.kind)]
            failed = sum(bool(c.problems) for c in rows)
            good = [c for c in rows if not c.problems]
            name = f'**{kind}**' if kind == 'all' else kind
            lines.append(f'| {half} | {name} | {len(rows)} | '
                         f'{sum(c.outcome == ok for c in good)} | '
                         f'{sum(c.outcome == refused for c in good)} | {failed} |')
    lines.append('')
    if content_mem:
        lines.append(f'message content: this process\'s RSS {content_mem["base"]:.0f} MB after '
                     f'the warm-up, at most {content_mem["peak"]:.0f} MB, '
                     f'{content_mem["end"]:.0f} MB at the end; '
                     f'{content_mem["warnings"]:.0f} throttled warning lines')
    if frames_mem:
        lines.append(f'client frames: the view\'s RSS {frames_mem["base"]:.0f} MB after the '
                     f'warm-up, at most {frames_mem["peak"]:.0f} MB, {frames_mem["end"]:.0f} MB '
                     f'at the end; {frames_mem["checks"]:.0f} health checks (a new client '
                     f'served); {frames_mem["lines"]:.0f} stderr lines')
    frames = [c for c in cases if c.half == 'client frames']
    if frames:
        loud = max(frames, key=lambda c: c.lines)
        lines.append(f'most stderr lines during one client-frame case: {loud.lines} (case '
                     f'{loud.number}, {loud.kind}: {loud.note[:40]})')
    for half in ('message content', 'client frames'):
        mine = [c for c in cases if c.half == half]
        if mine:
            slow = max(mine, key=lambda c: c.seconds)
            lines.append(f'slowest {half} case: {slow.seconds:.2f} s, case {slow.number} '
                         f'({slow.kind}: {slow.note[:60]})')
    return '\n'.join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run both halves and print their table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--cases', type=int, default=1000, help='cases per half')
    parser.add_argument('--seed', type=int, default=1)
    parser.add_argument('--memory-mb', type=float, default=200.0,
                        help='RSS growth over the warm-up that fails a half')
    parser.add_argument('--timeout', type=float, default=10.0,
                        help='seconds a read may wait (a guard against a hang)')
    parser.add_argument('--check-every', type=int, default=10,
                        help='a health check every N client-frame cases')
    parser.add_argument('--only', choices=('content', 'frames'), default=None)
    parser.add_argument('--dir', type=Path, default=None)
    # imported here: the test loads this file by path, without bench/ on the path
    import docs_tables
    docs_tables.add_option(parser)
    args = parser.parse_args(argv)
    run = docs_tables.start('fuzz_view', argv)

    def say(text: str) -> None:
        print(text, flush=True)

    work = Path(tempfile.mkdtemp(prefix='fuzz_view_', dir=args.dir))
    start = time.monotonic()
    try:
        cases: List[Case] = []
        content_mem: Dict[str, float] = {}
        frames_mem: Dict[str, float] = {}
        if args.only != 'frames':
            done, content_mem = run_content(args.cases, args.seed, args.memory_mb, say)
            cases += done
            say(f'... message content: {len(done)} cases, {time.monotonic() - start:.0f} s')
        if args.only != 'content':
            done, frames_mem = run_frames(args.cases, args.seed, args.memory_mb, args.timeout,
                                          args.check_every, work, say)
            cases += done
        text = table(cases, content_mem, frames_mem, time.monotonic() - start)
        print(text)
        if args.markdown:
            run.write(args.markdown, text)
        return 1 if any(c.problems for c in cases) else 0
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == '__main__':
    sys.exit(main())
