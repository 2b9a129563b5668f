"""
The view's gate with raw sockets: the Origin check, and each client's queue bounded in bytes.

A fake server stands for foxglove-sdk's: it answers the upgrade with 101 and then sends the
frames a test gives it (unmasked, as a server does), and records what reached it.
"""

import socket
import struct
import threading
import time
from typing import Callable, List, Optional, Tuple

from diffdrive_ros.view.gate import DEFAULT_ORIGINS, escape, Gate, GateError
from diffdrive_ros.view.gate import MAX_LOGGED_ORIGIN, MAX_REQUEST_BYTES, normalize_origin
import pytest

TIMEOUT = 30.0  # a guard against a hang, never a timing assertion
RESPONSE = (b'HTTP/1.1 101 Switching Protocols\r\nupgrade: websocket\r\nconnection: Upgrade\r\n'
            b'sec-websocket-protocol: foxglove.sdk.v1\r\n\r\n')


def frame(payload: bytes, opcode: int = 0x2, fin: bool = True) -> bytes:
    """Return one frame, unmasked as a server sends it (RFC 6455, 5.2)."""
    head = bytes([(0x80 if fin else 0) | opcode])
    n = len(payload)
    if n < 126:
        head += bytes([n])
    elif n < 65536:
        head += bytes([126]) + struct.pack('>H', n)
    else:
        head += bytes([127]) + struct.pack('>Q', n)
    return head + payload


def message_data(seq: int, size: int) -> bytes:
    """Return a Foxglove MessageData frame: opcode 1, channel 7, a stamp, ``seq``, padding."""
    return frame(b'\x01' + struct.pack('<IQI', 7, 0, seq) + bytes(max(0, size - 17)))


def parse(data: bytes) -> List[Tuple[int, bytes]]:
    """Split received bytes into (opcode, payload) of whole frames."""
    out, at = [], 0
    while at + 2 <= len(data):
        n, head = data[at + 1] & 0x7F, 2
        if n == 126:
            n, head = struct.unpack('>H', data[at + 2:at + 4])[0], 4
        elif n == 127:
            n, head = struct.unpack('>Q', data[at + 2:at + 10])[0], 10
        if at + head + n > len(data):
            break
        out.append((data[at] & 0x0F, data[at + head:at + head + n]))
        at += head + n
    return out


def wait_for(predicate: Callable[[], bool], timeout: float = TIMEOUT) -> bool:
    """Wait until ``predicate()`` holds (polled), or the guard runs out."""
    end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > end:
            return False
        time.sleep(0.01)
    return True


class FakeServer:
    """Stands for the SDK's server: answers 101, then sends ``frames``; records requests."""

    def __init__(self) -> None:
        self.sock = socket.socket()
        self.sock.bind(('127.0.0.1', 0))
        self.sock.listen()
        self.port = self.sock.getsockname()[1]
        self.requests: List[bytes] = []
        self.received = bytearray()
        self.frames: List[bytes] = []
        self.sent = threading.Event()
        self.conns: List[socket.socket] = []
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            self.conns.append(conn)
            threading.Thread(target=self._one, args=(conn,), daemon=True).start()

    def _one(self, conn: socket.socket) -> None:
        data = b''
        while b'\r\n\r\n' not in data:
            got = conn.recv(65536)
            if not got:
                return
            data += got
        head, _, rest = data.partition(b'\r\n\r\n')
        self.requests.append(head + b'\r\n\r\n')
        self.received += rest
        try:
            conn.sendall(RESPONSE)
            for f in self.frames:
                conn.sendall(f)
        except OSError:
            return
        self.sent.set()
        while True:
            try:
                got = conn.recv(65536)
            except OSError:
                return
            if not got:
                return
            self.received += got
            if got.startswith(b'\x88'):  # a close frame: the server closes, as the SDK does
                conn.close()
                return

    def close(self) -> None:
        self.sock.close()
        for conn in self.conns:
            conn.close()


@pytest.fixture
def server() -> FakeServer:
    """Give a fake server, closed at the end."""
    fake = FakeServer()
    yield fake
    fake.close()


class Said(list):
    """The gate's lines."""

    def __call__(self, line: str) -> None:
        self.append(line)


@pytest.fixture
def gate(server: FakeServer) -> Tuple[Gate, Said]:
    """Give a gate in front of the fake server on a free port, and the lines it says."""
    said = Said()
    g = Gate(server.port, port=0, say=said, queue_bytes=1024 * 1024)
    g.start()
    yield g, said
    g.stop()


def request(origin: Optional[str] = None, extra: str = '') -> bytes:
    """Return an upgrade request as a client sends it, with ``Origin: origin`` unless None."""
    lines = ['GET / HTTP/1.1', 'Host: 127.0.0.1', 'Upgrade: websocket', 'Connection: Upgrade',
             'Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==', 'Sec-WebSocket-Version: 13',
             'Sec-WebSocket-Protocol: foxglove.sdk.v1']
    if origin is not None:
        lines.append(f'Origin: {origin}')
    return ('\r\n'.join(lines) + '\r\n' + extra + '\r\n').encode('latin-1')


def connect(g: Gate, rcvbuf: int = 0) -> socket.socket:
    s = socket.socket()
    if rcvbuf:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    s.settimeout(TIMEOUT)
    s.connect(('127.0.0.1', g.port))
    return s


def read_all(s: socket.socket) -> bytes:
    """Read until the peer closes."""
    data = b''
    while True:
        got = s.recv(65536)
        if not got:
            return data
        data += got


def read_until(s: socket.socket, predicate: Callable[[bytes], bool]) -> bytes:
    data = bytearray()
    while not predicate(data):
        got = s.recv(65536)
        if not got:
            break
        data += got
    return bytes(data)


@pytest.mark.parametrize('origin', ['https://evil.example', 'http://localhost:3000', 'null',
                                    'https://app.foxglove.dev.evil.example',
                                    'https://APP.foxglove.dev:444'])
def test_another_origin_gets_403_one_line_and_never_reaches_the_server(
        gate: Tuple[Gate, Said], server: FakeServer, origin: str) -> None:
    """A page's origin that is not allowed: 403, one line naming it; the server sees nothing."""
    g, said = gate
    with connect(g) as s:
        s.sendall(request(origin))
        answer = read_all(s)
    assert answer.startswith(b'HTTP/1.1 403 Forbidden\r\n')
    assert server.requests == []
    assert len(said) == 1 and repr(origin)[1:-1] in said[0] and '403' in said[0]
    assert '--allow-origin' in said[0] and g.refused == 1


@pytest.mark.parametrize('origin', [None, 'https://app.foxglove.dev', 'file://',
                                    'http://localhost:8080', 'http://127.0.0.1:8080',
                                    'https://app.foxglove.dev/'])
def test_no_origin_foxglove_and_lichtblick_are_forwarded(
        gate: Tuple[Gate, Said], server: FakeServer, origin: Optional[str]) -> None:
    """Native clients (no Origin), Foxglove's web app and Lichtblick's origins get the server."""
    g, said = gate
    server.frames = [frame(b'{"op":"serverInfo"}', opcode=0x1)]
    with connect(g) as s:
        s.sendall(request(origin) + b'\x81\x80abcd')  # and a first (empty, masked) frame
        data = read_until(s, lambda d: b'serverInfo' in d)
        assert data.startswith(RESPONSE)
        assert parse(data[len(RESPONSE):]) == [(0x1, b'{"op":"serverInfo"}')]
        assert wait_for(lambda: bytes(server.received) == b'\x81\x80abcd')
    assert server.requests == [request(origin)]
    assert said == []


def test_an_added_origin_is_forwarded(server: FakeServer) -> None:
    """``origins`` (``--allow-origin``) adds to the defaults."""
    said = Said()
    g = Gate(server.port, origins=list(DEFAULT_ORIGINS) + ['http://localhost:5173'], say=said)
    g.start()
    try:
        for origin, status in [('http://localhost:5173', b'101'), ('http://localhost:5174',
                                                                   b'403')]:
            with connect(g) as s:
                s.sendall(request(origin))
                assert read_until(s, lambda d: b'\r\n\r\n' in d).split(b' ')[1] == status
    finally:
        g.stop()


def test_two_origin_headers_are_refused(gate: Tuple[Gate, Said], server: FakeServer) -> None:
    """An allowed origin beside another one is not taken on trust."""
    g, said = gate
    with connect(g) as s:
        s.sendall(request('https://app.foxglove.dev', 'Origin: https://evil.example\r\n'))
        assert read_all(s).startswith(b'HTTP/1.1 403')
    assert server.requests == [] and len(said) == 1 and '2 Origin headers' in said[0]


def test_the_logged_origin_is_escaped_and_cut(gate: Tuple[Gate, Said]) -> None:
    """Control characters cannot forge log lines; a long origin is cut."""
    g, said = gate
    origin = 'https://x\x1b[31m\r[ERROR] forged\x00' + 'a' * 5000
    with connect(g) as s:
        s.sendall(request(origin))
        assert read_all(s).startswith(b'HTTP/1.1 403')
    assert len(said) == 1
    assert said[0].isprintable() and '\\x1b' in said[0] and '\\r' in said[0]
    assert len(said[0]) < MAX_LOGGED_ORIGIN + 300 and 'cut at' in said[0]


def test_refusals_are_throttled_into_counts(gate: Tuple[Gate, Said]) -> None:
    """A page that retries in a loop does not flood the log: the lines carry counts."""
    g, said = gate
    for _ in range(20):
        with connect(g) as s:
            s.sendall(request('https://evil.example'))
            assert read_all(s).startswith(b'HTTP/1.1 403')
    assert g.refused == 20 and 1 <= len(said) < 20


def test_a_request_too_long_gets_431_and_a_silent_one_is_closed(server: FakeServer) -> None:
    """The upgrade request is bounded in size and in time; neither reaches the server."""
    g = Gate(server.port, say=Said(), request_timeout=0.5)
    g.start()
    try:
        with connect(g) as s:
            s.sendall(request(None, 'X-Pad: ' + 'a' * MAX_REQUEST_BYTES + '\r\n'))
            assert read_all(s).startswith(b'HTTP/1.1 431')
        with connect(g) as s:
            s.sendall(b'GET / HTTP/1.1\r\n')  # and never the rest
            assert read_all(s) == b''  # closed by the gate, not by this test's guard
    finally:
        g.stop()
    assert server.requests == []


def test_extensions_are_not_asked_of_the_server(gate: Tuple[Gate, Said],
                                                server: FakeServer) -> None:
    """permessage-deflate would hide the opcodes: the gate removes the offer."""
    g, _ = gate
    with connect(g) as s:
        s.sendall(request(None, 'Sec-WebSocket-Extensions: permessage-deflate\r\n'))
        read_until(s, lambda d: b'\r\n\r\n' in d)
    assert server.requests == [request(None)]


def test_a_client_that_never_reads_loses_its_oldest_messages_only(
        server: FakeServer) -> None:
    """
    100 MB of message data for a client that reads nothing: the queue stays within its bytes.

    Then the client reads: every text frame and control frame arrives, in order; the message
    data that arrives is the newest, in order, and the very last one is among it.
    """
    limit = 1024 * 1024
    size = 96 * 1024
    n = 1100
    frames = []
    for i in range(n):
        frames.append(message_data(i, size))
        if i % 100 == 0:
            frames.append(frame(f'{{"op":"advertise","i":{i}}}'.encode(), opcode=0x1))
            frames.append(frame(b'ping', opcode=0x9))
    server.frames = frames
    said = Said()
    g = Gate(server.port, say=said, queue_bytes=limit)
    g.start()
    try:
        s = connect(g, rcvbuf=4096)
        s.sendall(request())
        assert server.sent.wait(TIMEOUT)  # the server could send it all: the gate read it
        assert wait_for(lambda: g.dropped + g.queued_bytes > 0)
        peak = g.peak_bytes
        assert 0 < peak <= limit + size + 64
        data = read_until(s, lambda d: d.endswith(frames[-1]))  # the newest, message n - 1
        got = parse(data[len(RESPONSE):])
        texts = [p for op, p in got if op == 0x1]
        assert texts == [f'{{"op":"advertise","i":{i}}}'.encode() for i in range(0, n, 100)]
        assert sum(1 for op, _ in got if op == 0x9) == len(texts)
        seqs = [struct.unpack('<I', p[13:17])[0] for op, p in got if op == 0x2]
        assert seqs == sorted(seqs) and seqs[-1] == n - 1
        assert len(seqs) < n  # some were dropped: the oldest ones
        assert any('does not read in time' in line for line in said)
        s.close()
        assert wait_for(lambda: g.clients == 0)
        assert g.queued_bytes == 0
        assert sum('left;' in line for line in said) == 1 and len(said) == 2
    finally:
        g.stop()


def test_a_client_that_reads_loses_nothing(server: FakeServer) -> None:
    """Fragmented messages, control frames between fragments, and 20 MB: all arrive whole."""
    said = Said()
    g = Gate(server.port, say=said, queue_bytes=64 * 1024 * 1024)  # more than is sent
    g.start()
    frames = [frame(b'{"op":', opcode=0x1, fin=False), frame(b'ping', opcode=0x9),
              frame(b'"x"}', opcode=0x0)]
    frames += [message_data(i, 20_000) for i in range(1000)]
    frames += [frame(b'\x01\x00' + bytes(200), fin=False), frame(bytes(300), opcode=0x0)]
    frames += [frame(struct.pack('<HI', 1000, 0)[:2], opcode=0x8)]  # close
    server.frames = frames
    try:
        with connect(g) as s:
            s.sendall(request())
            data = read_until(s, lambda d: d.endswith(frames[-1]))  # the close frame
    finally:
        g.stop()
    # the ping between the fragments goes first: the gate sends whole messages
    assert data[len(RESPONSE):] == b''.join(frames[1:2] + frames[0:1] + frames[2:])
    assert g.dropped == 0 and said == []


def test_a_client_that_vanishes_is_closed_at_the_server_with_a_close_frame(
        gate: Tuple[Gate, Said], server: FakeServer) -> None:
    """
    Not by a socket closed under it: the SDK logged one error per message it still had queued.

    The gate sends a (masked) close frame, going away, and reads what the server still sends.
    """
    g, _ = gate
    with connect(g) as s:
        s.sendall(request())
        read_until(s, lambda d: d.startswith(RESPONSE))
    assert wait_for(lambda: len(server.received) >= 8)
    data = bytes(server.received)
    assert data[0] == 0x88 and data[1] == 0x82  # close, masked, two bytes of status
    assert bytes(b ^ data[2 + i % 4] for i, b in enumerate(data[6:8])) == struct.pack('>H', 1001)


def test_the_servers_refusal_reaches_the_client_whole(gate: Tuple[Gate, Said],
                                                      server: FakeServer) -> None:
    """A 400 of the server (the old subprotocol alone) reaches the client with its body."""
    g, _ = gate
    refusal = b'HTTP/1.1 400 Bad Request\r\ncontent-length: 12\r\n\r\nno protocol\n'

    def refuse(conn: socket.socket) -> None:
        conn.recv(65536)
        conn.sendall(refusal)
        conn.close()

    server._one = refuse
    with connect(g) as s:
        s.sendall(request())
        assert read_all(s) == refusal


def test_a_client_is_dropped_when_undroppable_frames_exceed_the_limit(
        server: FakeServer) -> None:
    """Text frames are never dropped: past the limit the client is disconnected, in one line."""
    server.frames = [frame(bytes(60_000), opcode=0x1) for _ in range(100)]
    said = Said()
    g = Gate(server.port, say=said, queue_bytes=256 * 1024)
    g.start()
    try:
        s = connect(g, rcvbuf=4096)
        s.sendall(request())
        assert wait_for(lambda: any('disconnected' in line for line in said))
        assert wait_for(lambda: g.clients == 0)
        s.close()
    finally:
        g.stop()
    assert len(said) == 1


def test_stopping_with_clients_connected_logs_nothing(
        server: FakeServer, caplog: pytest.LogCaptureFixture) -> None:
    """The view stopped (Ctrl-C) with clients connected: no asyncio traceback."""
    said = Said()
    g = Gate(server.port, say=said)
    g.start()
    clients = [connect(g) for _ in range(3)]
    for s in clients:
        s.sendall(request())
        read_until(s, lambda d: d.startswith(RESPONSE))
    assert wait_for(lambda: g.clients == 3)
    g.stop()
    for s in clients:
        s.close()
    assert [r for r in caplog.records if r.levelname == 'ERROR'] == [] and said == []


def test_the_port_in_use_is_an_os_error(server: FakeServer) -> None:
    """start() raises what the view turns into its one line."""
    with socket.socket() as taken:
        taken.bind(('127.0.0.1', 0))
        taken.listen()
        with pytest.raises(OSError):
            Gate(server.port, port=taken.getsockname()[1], say=Said()).start()


@pytest.mark.parametrize('text', ['evil.example', 'https://x/path', 'https://', '',
                                  'https://a b', 'ht tp://x'])
def test_a_bad_origin_option_is_refused(text: str) -> None:
    """``--allow-origin`` takes scheme://host[:port] only."""
    with pytest.raises(GateError):
        normalize_origin(text)


def test_escape() -> None:
    """One printable line, cut."""
    assert escape('a\nb') == "'a\\nb'"
    assert escape('x' * 10, limit=4) == "'xxxx' (cut at 4 of 10 characters)"


def test_one_undroppable_frame_larger_than_the_limit_reaches_a_reading_client(
        server: FakeServer) -> None:
    """A text frame bigger than the whole limit (a large advertise) is sent, not a disconnect."""
    big = frame(b'{' + bytes(300_000) + b'}', opcode=0x1)
    small = message_data(1, 100)
    server.frames = [big, small]
    said = Said()
    g = Gate(server.port, say=said, queue_bytes=64 * 1024)
    g.start()
    try:
        with connect(g) as s:
            s.sendall(request())
            data = read_until(s, lambda d: len(d) >= len(RESPONSE) + len(big) + len(small))
        assert [op for op, _ in parse(data[len(RESPONSE):])] == [0x1, 0x2]
    finally:
        g.stop()
    assert said == []


@pytest.mark.parametrize('name', ['Sec-WebSocket-Origin', 'sec-websocket-origin'])
def test_the_old_sec_websocket_origin_header_is_checked_too(
        gate: Tuple[Gate, Said], server: FakeServer, name: str) -> None:
    """Old browsers (hybi-08..10) send ``Sec-WebSocket-Origin``: a foreign one is refused."""
    g, said = gate
    with connect(g) as s:
        s.sendall(request(extra=f'{name}: https://evil.example\r\n'))
        assert read_all(s).startswith(b'HTTP/1.1 403')
    assert server.requests == [] and len(said) == 1


def test_pipelined_bytes_after_the_request_reach_the_server(
        gate: Tuple[Gate, Said], server: FakeServer) -> None:
    """Bytes sent in the same segment as the request (a first frame) are forwarded, not lost."""
    g, _ = gate
    tail = bytes([0x81, 0x80 | 5]) + b'\0\0\0\0' + b'hello'
    with connect(g) as s:
        s.sendall(request() + tail)
        read_until(s, lambda d: d.startswith(RESPONSE))
        assert wait_for(lambda: bytes(server.received).startswith(tail))


def test_connections_past_the_cap_are_closed_at_once(server: FakeServer) -> None:
    """Clients that open connections and send nothing cannot take every file descriptor."""
    said = Said()
    g = Gate(server.port, say=said, max_connections=8)
    g.start()
    socks = []
    try:
        socks = [connect(g) for _ in range(8)]
        assert wait_for(lambda: g.connections == 8)
        with connect(g) as extra:
            assert read_all(extra).startswith(b'HTTP/1.1 503')
        assert g.connections == 8
    finally:
        for s in socks:
            s.close()
        g.stop()
    assert len([line for line in said if 'connections' in line]) == 1


@pytest.mark.parametrize('head', [b'GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n',
                                  b'GET /favicon.ico HTTP/1.0\r\n\r\n',
                                  b'POST / HTTP/1.1\r\nHost: x\r\nContent-Length: 5\r\n\r\nhello'])
def test_a_request_that_is_no_upgrade_gets_426_saying_what_the_port_is(
        gate: Tuple[Gate, Said], server: FakeServer, head: bytes) -> None:
    """A browser that opens ``http://127.0.0.1:8765`` as a page is told what to do instead."""
    g, said = gate
    with connect(g) as s:
        s.sendall(head)
        answer = read_all(s)
    assert answer.startswith(b'HTTP/1.1 426') and b'Foxglove WebSocket' in answer
    assert server.requests == [] and said == []


def masked(payload: bytes, opcode: int = 0x1, fin: bool = True, length: int = -1) -> bytes:
    """Return one frame as a client sends it (masked), its header announcing ``length``."""
    n = len(payload) if length < 0 else length
    head = bytes([(0x80 if fin else 0) | opcode])
    if n < 126:
        head += bytes([0x80 | n])
    elif n < 65536:
        head += bytes([0x80 | 126]) + struct.pack('>H', n)
    else:
        head += bytes([0x80 | 127]) + struct.pack('>Q', n)
    return head + b'\0\0\0\0' + payload


@pytest.mark.parametrize('frames', [
    [masked(b'', opcode=0x2, length=2 * 1024 * 1024)],
    [masked(bytes(60_000), opcode=0x1, fin=False)]
    + [masked(bytes(60_000), opcode=0x0, fin=False) for _ in range(20)]])
def test_a_client_message_larger_than_the_limit_never_reaches_the_server(
        gate: Tuple[Gate, Said], server: FakeServer, frames: List[bytes]) -> None:
    """The SDK would hold up to 16 MiB of each client's message while it comes: 1 MiB is cut."""
    g, said = gate
    hello = masked(b'{"op":"unsubscribe","subscriptionIds":[]}')
    with connect(g) as s:
        s.sendall(request())
        read_until(s, lambda d: d.startswith(RESPONSE))
        s.sendall(hello)
        assert wait_for(lambda: bytes(server.received) == hello)
        try:
            for f in frames:
                s.sendall(f)
        except OSError:
            pass  # disconnected while it sent
        assert read_all(s) == b''
    assert wait_for(lambda: g.clients == 0)
    assert len(server.received) < len(hello) + 1024 * 1024 + 65536
    assert [line for line in said if 'more than the 1048576' in line] != []


def test_client_message_sizes_are_followed_across_any_split() -> None:
    """Headers and payloads split anywhere, control frames between fragments."""
    from diffdrive_ros.view.gate import _Sizes
    stream = (masked(bytes(200), fin=False) + masked(b'ab', opcode=0x9)
              + masked(bytes(70_000), opcode=0x0) + masked(bytes(10), opcode=0x2))
    for step in (1, 3, 7, 1000, len(stream)):
        sizes = _Sizes()
        most = max(sizes.feed(stream[k:k + step]) for k in range(0, len(stream), step))
        assert most == 70_200 and sizes.left == 0 and sizes.message == 0


def test_a_client_that_closes_and_half_closes_gets_the_servers_close_frame(
        gate: Tuple[Gate, Said], server: FakeServer) -> None:
    """A client may send its close frame and shut its side: the server's answer reaches it."""
    g, _ = gate
    answer = frame(struct.pack('>H', 1000), opcode=0x8)

    def echo_close(conn: socket.socket) -> None:
        data = b''
        while b'\x88' not in data.partition(b'\r\n\r\n')[2]:
            got = conn.recv(65536)
            if not got:
                return
            data += got
        conn.sendall(answer)
        conn.close()

    server._one = lambda conn: (conn.sendall(RESPONSE), echo_close(conn))
    with connect(g) as s:
        s.sendall(request())
        read_until(s, lambda d: d.startswith(RESPONSE))
        s.sendall(masked(struct.pack('>H', 1000), opcode=0x8))
        s.shutdown(socket.SHUT_WR)
        assert read_all(s) == answer
