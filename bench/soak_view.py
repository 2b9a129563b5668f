"""
Soak of the live view: ``fleet_node`` with 50 robots, a client that never reads, one that reads.

One run, one ``fleet_node`` (``--n`` robots at ``--rate`` Hz) and one ``view`` throughout, in
three phases after a ``--warmup``:

1. a client subscribed to every channel that reads everything (``--settle`` s);
2. a second client subscribed to every channel that never reads a byte after its subscription,
   beside the first (``--duration`` s, ten minutes by default);
3. the silent client gone, the reader still there (``--settle`` s).

The clients are raw WebSocket clients in this process (a socket, subprotocol
``foxglove.sdk.v1``, no ``Origin``, as a native app connects). Per phase: ``fleet_node``'s ticks
(counted from ``/robot1/odom`` by the probe of ``bench/view.py``, as a share of the nominal
rate), the view's RSS (``/proc/PID/status`` VmRSS, sampled every second: at the end of the
phase and its maximum) and CPU, and the messages the reader received per second. Then the view's
own lines: what it dropped for the silent client, and how many ``Error sending message`` lines
the SDK wrote (before the gate, closing 20 silent clients wrote 6,400).

    python bench/soak_view.py [--n 50] [--rate 50] [--duration 600] [--settle 30]
                              [--markdown docs/benchmarks.md] [--page docs/view.md]

``--page FILE`` writes the same block into FILE too (``docs/view.md``; the two are checked equal
by ``test/bench/test_docs_tables.py``). ``--duration 20 --settle 10`` is the short version that
``test/bench/test_soak_view.py`` runs.
"""

import argparse
import json
import os
from pathlib import Path
import re
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from typing import Dict, List, Optional, Tuple

import docs_tables  # bench/ is on the path when a bench script runs
from view import Counter, cpu_seconds, start_fleet  # bench/view.py

REPO = Path(__file__).resolve().parents[1]
KEY = 'dGhlIHNhbXBsZSBub25jZQ=='


def rss_kb(pid: int) -> int:
    """Return a process's resident set, kB (0 once it is gone)."""
    try:
        with open(f'/proc/{pid}/status') as handle:
            for line in handle:
                if line.startswith('VmRSS:'):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


class Client:
    """
    A raw Foxglove WebSocket client: subscribes to every channel, then reads or never reads.

    :param port: the view's port on 127.0.0.1.
    """

    def __init__(self, port: int) -> None:
        """Connect and upgrade; the server's first frames are read by :meth:`subscribe_all`."""
        self.sock = socket.create_connection(('127.0.0.1', port), timeout=30.0)
        self.sock.sendall(('GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\n'
                           f'Connection: Upgrade\r\nSec-WebSocket-Key: {KEY}\r\n'
                           'Sec-WebSocket-Version: 13\r\n'
                           'Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n').encode())
        self.buf = bytearray()
        while b'\r\n\r\n' not in self.buf:
            self._recv()
        head, _, rest = bytes(self.buf).partition(b'\r\n\r\n')
        if not head.startswith(b'HTTP/1.1 101'):
            raise RuntimeError(f'the view answered {head.splitlines()[0]!r}')
        self.buf = bytearray(rest)
        self.port = self.sock.getsockname()[1]
        self.at = 0
        self.bytes_in = 0
        self.channels: Dict[int, str] = {}
        self.messages = 0
        self.stop = threading.Event()

    def _recv(self) -> None:
        got = self.sock.recv(1 << 20)
        if not got:
            raise ConnectionError('the view closed the connection')
        self.buf += got

    def _frame(self, keep: bool = True) -> Tuple[int, bytes]:
        """
        Return the next frame's opcode and payload (frames from a server are not masked).

        :param keep: False: return only the payload's first byte (the reader counts frames).
        """
        while True:
            buf, at0 = self.buf, self.at
            size = len(buf) - at0
            if size >= 2:
                n, head = buf[at0 + 1] & 0x7F, 2
                if n == 126 and size >= 4:
                    n, head = struct.unpack_from('>H', buf, at0 + 2)[0], 4
                elif n == 127 and size >= 10:
                    n, head = struct.unpack_from('>Q', buf, at0 + 2)[0], 10
                if (n < 126 or head > 2) and size >= head + n:
                    start = at0 + head
                    payload = bytes(buf[start:start + (n if keep else min(n, 1))])
                    self.at = start + n
                    self.bytes_in += n
                    return buf[at0] & 0x0F, payload
            if self.at:
                del buf[:self.at]  # once per receive, not once per frame
                self.at = 0
            self._recv()

    def _send_text(self, text: str) -> None:
        data = text.encode()
        mask = os.urandom(4)
        n = len(data)
        head = bytes([0x81]) + (bytes([0x80 | n]) if n < 126 else
                                bytes([0x80 | 126]) + struct.pack('>H', n) if n < 65536 else
                                bytes([0x80 | 127]) + struct.pack('>Q', n))
        self.sock.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))

    def subscribe_all(self, quiet_s: float = 3.0, timeout: float = 60.0) -> int:
        """Read the advertisements until none came for ``quiet_s``; subscribe to them all."""
        end = time.monotonic() + timeout
        last = time.monotonic()
        self.sock.settimeout(0.5)
        while time.monotonic() < end and (not self.channels or
                                          time.monotonic() - last < quiet_s):
            try:
                opcode, payload = self._frame()
            except socket.timeout:
                continue
            if opcode == 0x1:
                event = json.loads(payload)
                if event.get('op') == 'advertise':
                    self.channels.update({c['id']: c['topic'] for c in event['channels']})
                    last = time.monotonic()
        self.sock.settimeout(30.0)
        self._send_text(json.dumps({'op': 'subscribe', 'subscriptions': [
            {'id': k, 'channelId': cid} for k, cid in enumerate(sorted(self.channels))]}))
        return len(self.channels)

    def read_forever(self) -> None:
        """Count the message data frames until :attr:`stop` (run in a thread)."""
        self.sock.settimeout(1.0)
        while not self.stop.is_set():
            try:
                opcode, first = self._frame(keep=False)
            except socket.timeout:
                continue
            except OSError:
                return
            if opcode == 0x2 and first == b'\x01':
                self.messages += 1

    def close(self) -> None:
        """Stop reading and close the socket (no closing handshake: a client that vanishes)."""
        self.stop.set()
        self.sock.close()


class Sampler:
    """The view's RSS every second, in a thread."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.samples: List[Tuple[float, int]] = []
        self.stop = threading.Event()
        threading.Thread(target=self._run, daemon=True).start()

    def _run(self) -> None:
        while not self.stop.is_set():
            self.samples.append((time.monotonic(), rss_kb(self.pid)))
            self.stop.wait(1.0)

    def between(self, t0: float, t1: float) -> List[int]:
        return [kb for t, kb in self.samples if t0 <= t <= t1]


def phase(name: str, seconds: float, pids: Dict[str, int], counter: Counter,
          reader: Client, sampler: Sampler) -> Dict[str, float]:
    """Measure one phase: ticks, the view's RSS and CPU, the reader's messages."""
    cpu0 = {k: cpu_seconds(p) for k, p in pids.items()}
    ticks0, msgs0, t0 = counter.count, reader.messages, time.monotonic()
    time.sleep(seconds)
    t1 = time.monotonic()
    wall = t1 - t0
    rss = sampler.between(t0, t1) or [rss_kb(pids['view'])]
    out = {f'{k} cpu': 100 * (cpu_seconds(p) - cpu0[k]) / wall for k, p in pids.items()}
    out.update(name=name, wall=wall, ticks=counter.count - ticks0,
               reader=(reader.messages - msgs0) / wall, rss_end=rss[-1] / 1024,
               rss_max=max(rss) / 1024)
    print(f'{name}: {json.dumps(out)}', flush=True)
    return out


def start_view(queue_mib: float) -> Tuple[subprocess.Popen, int, List[str]]:
    """Start a ``view`` on any free port; return it, its port and its stderr lines so far."""
    view = subprocess.Popen([sys.executable, '-m', 'diffdrive_ros.tools.view', '--port', '0',
                             '--client-queue-mib', f'{queue_mib:g}'],
                            stderr=subprocess.PIPE, text=True, stdout=subprocess.DEVNULL,
                            cwd=str(REPO))
    lines: List[str] = []
    port = 0
    for line in view.stderr:
        lines.append(line.rstrip('\n'))
        match = re.search(r'serving on ws://[0-9.]+:(\d+)', line)
        if match:
            port = int(match.group(1))
            break
    threading.Thread(target=lambda: [lines.append(s.rstrip('\n')) for s in view.stderr],
                     daemon=True).start()
    return view, port, lines


def soak(args: argparse.Namespace) -> Dict[str, object]:
    """Run the fleet, the view and the clients; return the phases and the view's lines."""
    names = [f'robot{k}' for k in range(1, args.n + 1)]
    children: List[subprocess.Popen] = []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            fleet, counter = start_fleet(Path(tmp), names, args.rate, children)
            view, port, lines = start_view(args.queue_mib)
            children.append(view)
            time.sleep(args.warmup)  # the view advertises every topic
            sampler = Sampler(view.pid)
            pids = {'fleet_node': fleet.pid, 'view': view.pid}
            rss_before = rss_kb(view.pid) / 1024
            reader = Client(port)
            channels = reader.subscribe_all()
            threading.Thread(target=reader.read_forever, daemon=True).start()
            rows = [phase('a client that reads', args.settle, pids, counter, reader, sampler)]
            silent = Client(port)
            silent.subscribe_all()  # and never reads again
            rows.append(phase('and a client that never reads', args.duration, pids, counter,
                              reader, sampler))
            silent.close()
            rows.append(phase('the silent client gone', args.settle, pids, counter, reader,
                              sampler))
            reader.close()
            time.sleep(1.0)  # the view's line on the reader leaving
            sampler.stop.set()
            counter.stop.set()
            alive = view.poll() is None
    finally:
        for child in reversed(children):
            if child.poll() is None:
                child.send_signal(signal.SIGINT)
                try:
                    child.wait(15)
                except subprocess.TimeoutExpired:
                    child.kill()
    t0 = sampler.samples[0][0]
    return {'rows': rows, 'channels': channels, 'rss_before': rss_before, 'alive': alive,
            'samples': [(round(t - t0, 1), kb) for t, kb in sampler.samples],
            'lines': lines, 'exit': view.returncode, 'reader_mb': reader.bytes_in / 1e6,
            'ports': {'reader': reader.port, 'silent': silent.port}}


def figures(result: Dict[str, object], args: argparse.Namespace) -> Dict[str, object]:
    """Return what the view's lines say (messages dropped per client, SDK errors), the ticks."""
    log = result['lines']
    dropped = {who: sum(int(m.group(1)) for m in (
        re.search(rf':{port} left; (\d+) messages', s) for s in log) if m)
        for who, port in result['ports'].items()}
    ticks = sum(r['ticks'] for r in result['rows'])
    wall = sum(r['wall'] for r in result['rows'])
    return {'dropped': dropped, 'errors': sum('Error sending message' in s for s in log),
            'ticks_share': ticks / (args.rate * wall), 'wall': wall,
            'tracebacks': sum('Traceback' in s for s in log)}


def summary(result: Dict[str, object], args: argparse.Namespace) -> str:
    """Return the Markdown table and the lines under it."""
    lines = ['| phase | s | fleet_node ticks | view RSS at the end | view RSS max | '
             'view % core | messages to the reader /s |',
             '| --- | --- | --- | --- | --- | --- | --- |']
    for r in result['rows']:
        share = 100 * r['ticks'] / (args.rate * r['wall'])
        lines.append(f"| {r['name']} | {r['wall']:.0f} | {share:.1f} % | "
                     f"{r['rss_end']:.0f} MB | {r['rss_max']:.0f} MB | {r['view cpu']:.0f} % | "
                     f"{r['reader']:.0f} |")
    f = figures(result, args)
    dropped = f['dropped']
    lines += ['', f'fleet_node with {args.n} robots at {args.rate:g} Hz and one view '
              f'(`--client-queue-mib {args.queue_mib:g}`) serving {result["channels"]} channels; '
              'both clients subscribed to every channel (raw sockets, no Origin). '
              f'fleet_node made {100 * f["ticks_share"]:.1f} % of its ticks over the '
              f"{f['wall']:.0f} s (counted from /robot1/odom); the view's RSS was "
              f'{result["rss_before"]:.0f} MB before the clients came. The view dropped '
              f'{dropped["silent"]} messages for the silent client and {dropped["reader"]} for '
              f'the reader (which read {result["reader_mb"]:.0f} MB); the SDK wrote '
              f'{f["errors"]} "Error sending message" lines; view alive at the end: '
              f'{"yes" if result["alive"] else "NO"}, exit code {result["exit"]}.']
    return '\n'.join(lines)


def main(argv: Optional[List[str]] = None) -> None:
    """Run the soak and print (and write) the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--n', type=int, default=50)
    parser.add_argument('--rate', type=float, default=50.0)
    parser.add_argument('--duration', type=float, default=600.0,
                        help='seconds with the silent client (default 600)')
    parser.add_argument('--settle', type=float, default=30.0,
                        help='seconds before the silent client comes and after it left')
    parser.add_argument('--warmup', type=float, default=10.0)
    parser.add_argument('--queue-mib', type=float, default=16.0,
                        help="the view's --client-queue-mib")
    parser.add_argument('--json', type=Path, metavar='FILE', default=None,
                        help='also write the figures as JSON')
    docs_tables.add_option(parser)
    parser.add_argument('--page', type=Path, metavar='FILE', default=None,
                        help='write the same block into FILE (docs/view.md) too')
    args = parser.parse_args(argv)
    run = docs_tables.start('soak_view', argv)
    from diffdrive_ros.tools.local_dds import claim_domain, pin_to_this_machine

    pin_to_this_machine(os.environ)
    lock = None
    if 'ROS_DOMAIN_ID' not in os.environ:
        domain, lock = claim_domain()
        os.environ['ROS_DOMAIN_ID'] = str(domain)
    result = soak(args)
    table = summary(result, args)
    print(table)
    if args.json:
        args.json.write_text(json.dumps({k: v for k, v in result.items() if k != 'lines'}
                                        | figures(result, args) | {'table': table}, indent=1))
    if args.markdown:
        run.write(args.markdown, table)
    if args.page:
        run.write(args.page, table)
    if lock is not None:
        lock.close()


if __name__ == '__main__':
    main()
