"""Shared helpers for the tests (importable because setup.cfg puts test/ on the path)."""

import importlib.util
import io
import os
from pathlib import Path
import struct
import subprocess
import sys
import sysconfig
import time
from types import ModuleType
from typing import Callable, List, MutableMapping, NamedTuple
import zlib

#: Seconds of tracking the session's shared demo run records (conftest's ``demo_run``).
DEMO_DURATION = 5.0
#: Install prefix of tf2_msgs as ``make tf2_msgs`` (tools/build_tf2_msgs.sh) builds it.
TF2_PREFIX = Path(sys.prefix) / 'tf2_msgs'
_TF2_PATHS = {
    'AMENT_PREFIX_PATH': TF2_PREFIX,
    'PYTHONPATH': TF2_PREFIX / 'lib' / f'python{sysconfig.get_python_version()}' / 'site-packages',
    'LD_LIBRARY_PATH': TF2_PREFIX / 'lib',
}


def with_tf2_msgs(env: MutableMapping[str, str]) -> MutableMapping[str, str]:
    """Put the built tf2_msgs first on its three search paths in ``env`` (once); return env."""
    for name, path in _TF2_PATHS.items():
        parts = [p for p in env.get(name, '').split(os.pathsep) if p]
        if str(path) not in parts:
            env[name] = os.pathsep.join([str(path), *parts])
    return env


def without_tf2_msgs(env: MutableMapping[str, str]) -> MutableMapping[str, str]:
    """Take the built tf2_msgs off its three search paths in ``env``; return env."""
    for name, path in _TF2_PATHS.items():
        parts = [p for p in env.get(name, '').split(os.pathsep) if p and p != str(path)]
        if parts:
            env[name] = os.pathsep.join(parts)
        else:
            env.pop(name, None)
    return env


def ros_env(tf2: bool = True) -> dict:
    """
    Return the environment for a subprocess: this session's domain and DDS pinning.

    :param tf2: keep the built tf2_msgs on the search paths (False: a machine without it).
    """
    env = dict(os.environ)
    env['PYTHONUNBUFFERED'] = '1'
    return env if tf2 else dict(without_tf2_msgs(env))


def spin_until(executor: object, predicate: Callable[[], bool], timeout: float = 10.0) -> bool:
    """
    Spin ``executor`` until ``predicate()`` holds or ``timeout`` seconds pass.

    The timeout is a guard against a hang, never an assertion about speed.

    :returns: the last value of ``predicate()``.
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        executor.spin_once(timeout_sec=0.02)
    return bool(predicate())


def publisher(node: object, topic: str) -> object:
    """
    Return ``node``'s publisher on ``topic`` (a relative name is resolved in its namespace).

    Through rclpy's public ``Node.publishers``, so a test can wait on its subscription count.
    """
    name = node.resolve_topic_name(topic)
    found = [pub for pub in node.publishers if pub.topic_name == name]
    assert found, f'{node.get_name()} has no publisher on {name}'
    return found[0]


def subscribes(node: object, topic: str) -> bool:
    """Return True if ``node`` has a subscription on ``topic`` (public ``Node.subscriptions``)."""
    name = node.resolve_topic_name(topic)
    return any(sub.topic_name == name for sub in node.subscriptions)


def drive_clock(executor: object, publisher: object, nodes: list, ns: int) -> None:
    """
    Publish ``/clock`` = ``ns`` until every node's clock reads it (sim time driven by a test).

    :param executor: spins the nodes.
    :param publisher: a ``rosgraph_msgs/Clock`` publisher on ``/clock``.
    :param nodes: the nodes under ``use_sim_time``.
    :param ns: the time, nanoseconds.
    """
    from rosgraph_msgs.msg import Clock

    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(ns, 1_000_000_000)

    def arrived() -> bool:
        if all(n.get_clock().now().nanoseconds == ns for n in nodes):
            return True
        publisher.publish(msg)
        return False
    assert spin_until(executor, arrived), f'/clock {ns} never reached {len(nodes)} node(s)'


class McapChunk(NamedTuple):
    """One chunk of an MCAP file: where it starts, where its records start, its messages."""

    offset: int
    data_offset: int
    count: int


def mcap_chunks(path: Path) -> List[McapChunk]:
    """
    List the chunks of an MCAP file in file order, read with the ``mcap`` library.

    Independent of the package's reader: offsets come from the summary's chunk indexes and the
    counts from the messages in each (uncompressed) chunk.

    :param path: the ``.mcap`` file (written with a summary, uncompressed chunks).
    """
    from mcap.opcode import Opcode
    from mcap.reader import make_reader

    MESSAGE_OPCODE = Opcode.MESSAGE

    data = Path(path).read_bytes()
    summary = make_reader(io.BytesIO(data)).get_summary()
    chunks = []
    for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        assert index.compression == '', 'mcap_chunks reads uncompressed chunks only'
        # opcode, record length, start, end, uncompressed size, CRC, compression, records length
        offset = index.chunk_start_offset + 1 + 8 + 8 + 8 + 8 + 4 + 4 + len(index.compression) + 8
        end, count, at = offset + index.uncompressed_size, 0, offset
        while at < end:  # the chunk's records: opcode (1 byte), length (uint64), body
            count += data[at] == MESSAGE_OPCODE
            at += 9 + struct.unpack_from('<Q', data, at + 1)[0]
        chunks.append(McapChunk(index.chunk_start_offset, offset, count))
    return chunks


def square_or_fail(x: int) -> int:
    """
    Batch work for the batch tests: ``x * x``, a ValueError for 3.

    It lives in an importable module (not a test module, which ``--import-mode=importlib``
    does not make importable by name), so a ``forkserver`` worker, which starts when some
    other test left a thread running, can unpickle it.
    """
    if x == 3:
        raise ValueError(f'item {x} is bad')
    return x * x


def read_stderr_until(proc: subprocess.Popen, text: str, timeout: float = 30.0) -> str:
    """
    Read a child's stderr lines until one contains ``text``; return what was read.

    The timeout is a hang guard only (checked between lines), never a timing assertion.
    """
    deadline = time.monotonic() + timeout
    seen = ''
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        seen += line
        if text in line:
            return seen
    raise AssertionError(f'{text!r} not seen; stderr so far:\n{seen}')


#: The variable :func:`failing_env` sets: ``<executable>:<when>``, when ``start`` or ``exit``.
FAIL_VARIABLE = 'DIFFDRIVE_ROS_TEST_FAIL'
_SITECUSTOMIZE = f'''"""Test hook: one executable fails, at start or at exit (helpers.py)."""
import atexit
import os
import sys

_name, _, _when = os.environ.get({FAIL_VARIABLE!r}, '').partition(':')
if _name and os.path.basename(sys.argv[0] if sys.argv else '') == _name:
    if _when == 'start':
        os._exit(3)
    atexit.register(os._exit, 3)
'''


def failing_env(tmp: Path, executable: str, when: str) -> dict:
    """
    Return :func:`ros_env` in which ``executable`` exits with code 3, at ``start`` or ``exit``.

    A ``sitecustomize`` module first on ``PYTHONPATH`` (every Python process imports it at
    start) checks the program name: at ``start`` it exits at once, at ``exit`` an ``atexit``
    hook turns the process's clean exit into code 3. Other processes are untouched.

    :param tmp: a directory for the hook.
    :param executable: the program's base name, e.g. ``fleet_node``.
    :param when: ``start`` or ``exit``.
    """
    (tmp / 'sitecustomize.py').write_text(_SITECUSTOMIZE)
    env = ros_env()
    env['PYTHONPATH'] = os.pathsep.join([str(tmp), *filter(None, [env.get('PYTHONPATH')])])
    env[FAIL_VARIABLE] = f'{executable}:{when}'
    return env


def png_claiming(width: int, height: int) -> bytes:
    """
    Return a PNG whose IHDR claims ``width x height`` grey pixels, with one tiny IDAT.

    :param width: the claimed width.
    :param height: the claimed height.
    :returns: the file's bytes (a decompression bomb's header, with no pixels behind it).
    """
    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack('>I', len(data)) + kind + data
                + struct.pack('>I', zlib.crc32(kind + data) & 0xffffffff))
    ihdr = struct.pack('>IIBBBBB', width, height, 8, 0, 0, 0, 0)
    return (b'\x89PNG\r\n\x1a\n' + chunk(b'IHDR', ihdr)
            + chunk(b'IDAT', zlib.compress(b'\0')) + chunk(b'IEND', b''))


def script_module(path: Path, name: str = '') -> ModuleType:
    """
    Import a script that is not in a package (``bench/NAME.py``, ``tools/NAME.py``) by its path.

    :param path: the script.
    :param name: the module's name (default: the file's stem).
    """
    spec = importlib.util.spec_from_file_location(name or path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def signalled_exit(argv: List[str], ready: str, sig: int, timeout: float = 30.0) -> tuple:
    """
    Start ``argv`` (ROS environment), send ``sig`` once ``ready`` is on its stderr, wait.

    The process is killed if it outlives ``timeout`` (a guard, not an assertion about speed).

    :returns: ``(returncode, stderr)``.
    """
    proc = subprocess.Popen(argv, env=ros_env(), stderr=subprocess.PIPE,
                            stdout=subprocess.DEVNULL, text=True)
    try:
        seen = read_stderr_until(proc, ready)
        proc.send_signal(sig)
        _, rest = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, seen + rest


def shelf_map(width: float = 160.0, height: float = 100.0, resolution: float = 0.05) -> object:
    """
    Build issue 28's floor: walls 0.1 m thick round it and rows of shelves, 1 m x 12 m.

    The shelves stand in rows 6 m apart (5 m aisles), 14 m apart along a row (2 m cross
    aisles), from 5 m off the walls; the map is centred on ``(0, 0)``.

    :param width: along x (m).
    :param height: along y (m).
    :param resolution: the cell edge (m).
    :returns: the :class:`diffdrive_ros.core.grid.Grid`.
    """
    import numpy as np
    from diffdrive_ros.core.grid import Grid

    w, h = int(round(width / resolution)), int(round(height / resolution))
    values = np.zeros((h, w), dtype=np.int8)
    wall = max(1, int(round(0.1 / resolution)))
    values[:wall, :] = values[-wall:, :] = values[:, :wall] = values[:, -wall:] = 100
    depth, length = int(round(1.0 / resolution)), int(round(12.0 / resolution))
    for y in np.arange(5.0, height - 5.0, 6.0):
        for x in np.arange(5.0, width - 5.0 - 12.0, 14.0):
            j, i = int(round(y / resolution)), int(round(x / resolution))
            values[j:j + depth, i:i + length] = 100
    return Grid(values, resolution, (-width / 2.0, -height / 2.0, 0.0))
