"""
The view's gate: an Origin check and a byte-bounded queue per client, in front of the server.

``foxglove-sdk`` 0.30.3's ``start_server`` has no hook on the WebSocket handshake (no Origin
check, no callback that sees the headers), and its per-client backlog counts messages, not bytes
(a ``nav_msgs/Path`` of the view reaches 96 KB, so 16,384 of them are 1.5 GB for one client that
never reads). So the view listens here instead, on the public port, and the server listens on an
ephemeral port of 127.0.0.1 that only this gate connects to. For each client the gate:

* reads the HTTP upgrade request (at most :data:`MAX_REQUEST_BYTES`, within
  :data:`REQUEST_TIMEOUT_S`) and checks its ``Origin`` header: no ``Origin`` (a native client:
  a browser always sends one; the drafts' ``Sec-WebSocket-Origin`` counts as one) or one of
  :data:`DEFAULT_ORIGINS` and the added ones is forwarded to the server; any other is answered
  ``403 Forbidden`` and logged in one line (the origin escaped and cut to
  :data:`MAX_LOGGED_ORIGIN` characters), and the server never sees it;
* then forwards the client's bytes to the server untouched, and reads the server's promptly,
  whatever the client does: the WebSocket frames the server sends are not masked (RFC 6455,
  5.1), so their boundaries are read from their headers. They wait for the client in a queue of
  at most ``queue_bytes``; when a client falls behind, its oldest *message data* (a binary
  message whose first byte is the Foxglove opcode 1, ``MessageData``) is dropped first. Text
  frames (server info, advertisements, status), the other binary messages and control frames
  are never dropped; a client whose queue holds more than ``queue_bytes`` of those besides the
  newest is disconnected (so one larger than the limit still reaches a client that reads). Each
  client that loses messages gets one line when it starts and one when it leaves, with the
  count. The queue is freed when the client leaves.

The gate asks the server for no WebSocket extension (``Sec-WebSocket-Extensions`` is removed from
the request), so no frame is compressed and the opcode of every message can be read.

At most ``max_connections`` (:data:`MAX_CONNECTIONS`) are open at once; a connection past them
is answered ``503`` and closed (one line until there are fewer), so clients that connect and
never send cannot take the process's file descriptors.

It imports nothing from ROS or from foxglove and runs its own asyncio loop in a thread.
"""

import asyncio
import collections
import ctypes
import ctypes.util
import os
import struct
import threading
import time
from typing import Callable, Deque, Iterable, List, Optional, Set, Tuple

#: The origins accepted besides a request with none: Foxglove's web app; Lichtblick's and
#: Foxglove's desktop apps, Electron windows loaded from ``file://`` URLs (lichtblick
#: ``desktop/main/StudioWindow.ts``: "In production, the app is served from file:// URLs"); and
#: Lichtblick's web build as its Docker image serves it (lichtblick ``Dockerfile``: ``caddy
#: file-server --listen :8080``) on this machine.
DEFAULT_ORIGINS = ('https://app.foxglove.dev', 'file://', 'http://localhost:8080',
                   'http://127.0.0.1:8080')
#: Bytes a client's queue holds before its oldest message data is dropped (``--client-queue-mib``).
DEFAULT_QUEUE_BYTES = 16 * 1024 * 1024
#: The upgrade request's size limit (request line and headers); a longer one gets 431.
MAX_REQUEST_BYTES = 16 * 1024
#: How long a client may take to send its upgrade request before it is disconnected.
REQUEST_TIMEOUT_S = 10.0
#: How much of a refused origin is written into the log line.
MAX_LOGGED_ORIGIN = 120
#: Refusals logged per second at most; the others are counted into the next line.
REFUSALS_PER_S = 1.0
#: How long the server may take to answer the gate's close frame when a client has gone.
GOODBYE_S = 2.0
#: The headers that carry a browser's origin: ``Origin`` (RFC 6455, 4.1), and
#: ``Sec-WebSocket-Origin``, which the drafts hybi-07 to hybi-10 had browsers send instead.
ORIGIN_HEADERS = (b'origin', b'sec-websocket-origin')
#: Connections open at once (clients and requests still coming) past which a new one gets 503:
#: each takes a file descriptor or two of the view's process, whose other parts need them too.
MAX_CONNECTIONS = 256
#: The body of the answer to a request that is no WebSocket upgrade (a browser opened the URL).
NOT_A_PAGE = ('This is the diffdrive_ros view, a Foxglove WebSocket server, not a web page: in '
              'Foxglove or Lichtblick choose Open connection > Foxglove WebSocket and enter '
              'this address as ws://.\n')
#: The largest message a client may send (its frames' lengths added up): a client of the view
#: sends ``subscribe`` and ``unsubscribe`` (about 30 bytes a channel) and playback controls; the
#: SDK takes up to 16 MiB and holds it all while it comes, for each client.
MAX_CLIENT_MESSAGE = 1024 * 1024
#: The Foxglove WebSocket protocol's binary opcode of a channel's message (``MessageData``).
MESSAGE_DATA = 0x01
_READ = 256 * 1024
_WRITE = 256 * 1024
_CLOSE, _PING, _PONG = 0x8, 0x9, 0xA

Say = Callable[[str], None]


class GateError(Exception):
    """An option of the gate that is not valid (the text names it)."""


def normalize_origin(origin: str) -> str:
    """
    Return ``origin`` as it is compared: lower case, without a trailing ``/``.

    :raises GateError: when it is not ``scheme://host[:port]`` (or ``file://``, or ``*``: any).
    """
    text = origin.strip().lower().rstrip('/') if origin.strip() != 'file://' else 'file://'
    if text == '*' or text == 'file://':
        return text
    scheme, sep, rest = text.partition('://')
    if (not sep or not scheme.isascii() or not scheme.replace('-', '').replace('+', '').isalnum()
            or not rest or any(c in rest for c in '/?#@ \t') or not rest.isprintable()):
        raise GateError(f'{escape(origin)}: not an origin (scheme://host[:port], e.g. '
                        'http://localhost:8080; file://; or * for any)')
    return text


def escape(text: str, limit: int = MAX_LOGGED_ORIGIN) -> str:
    """Return ``text`` printable on one line (``repr`` escapes), cut to ``limit`` characters."""
    cut = text[:limit]
    out = cut.encode('unicode_escape').decode('ascii').replace("'", "\\'")
    return f"'{out}'" + (f' (cut at {limit} of {len(text)} characters)' if len(text) > limit
                         else '')


def parse_request(head: bytes) -> Tuple[List[bytes], Optional[List[str]]]:
    r"""
    Split an upgrade request's head into lines; return them and its ``Origin`` values.

    :param head: the request line and headers, through the blank line.
    :returns: the lines (without ``\\r\\n``) and the values of every ``Origin`` (and old
        ``Sec-WebSocket-Origin``) header, or None for the values when there is none.
    """
    lines = head.split(b'\r\n')
    while lines and not lines[-1]:
        lines.pop()
    origins = [line.split(b':', 1)[1].strip().decode('latin-1') for line in lines[1:]
               if b':' in line and line.split(b':', 1)[0].strip().lower() in ORIGIN_HEADERS]
    return lines, origins or None


class _Queue:
    """One client's frames waiting to be sent; message data dropped oldest first past a limit."""

    def __init__(self, limit: int) -> None:
        self.limit = limit
        # [data, droppable] in the order they are sent; a dropped one is emptied in place (and
        # the emptied ones swept out when they are the majority), so a drop costs O(1)
        self.items: Deque[list] = collections.deque()
        self._droppable: Deque[list] = collections.deque()
        self._empty = 0
        self.bytes = 0
        self.fixed = 0  # bytes of the frames that are never dropped
        self._newest_fixed: list = [None, False]
        self.dropped = 0
        self.peak = 0
        self.closing = False
        self.cut = False  # disconnected for what it let wait: nothing more is sent
        self.wake = asyncio.Event()

    def put(self, data: bytes, droppable: bool) -> bool:
        """Queue one message (its frames); return False when the client must go."""
        item = [data, droppable]
        self.items.append(item)
        self.bytes += len(data)
        if droppable:
            self._droppable.append(item)
        else:
            self.fixed += len(data)
        while self.bytes > self.limit and len(self._droppable) > 1:  # the newest stays
            old = self._droppable.popleft()
            if old[0] is None:
                continue  # sent already
            self.bytes -= len(old[0])
            old[0] = None
            self.dropped += 1
            self._empty += 1
        if self._empty > 1024 and 2 * self._empty > len(self.items):
            self.items = collections.deque(i for i in self.items if i[0] is not None)
            self._empty = 0
        self.peak = max(self.peak, self.bytes)
        self.wake.set()
        # the newest undroppable frame stays too (one larger than the limit reaches a client
        # that reads); the client goes when those before it exceed the limit
        if not droppable:
            self._newest_fixed = item
        newest = self._newest_fixed[0]
        return self.fixed - (len(newest) if newest is not None else 0) <= self.limit

    def take(self, most: int) -> bytes:
        """Return the oldest queued frames, about ``most`` bytes of them joined."""
        parts = []
        size = 0
        items = self.items
        while items and size < most:
            item = items.popleft()
            data = item[0]
            if data is None:
                self._empty -= 1
                continue
            item[0] = None  # sent: no longer to drop
            parts.append(data)
            size += len(data)
            if not item[1]:
                self.fixed -= len(data)
        while self._droppable and self._droppable[0][0] is None:
            self._droppable.popleft()
        self.bytes -= size
        if not items:
            self.wake.clear()
        return b''.join(parts)

    def clear(self) -> None:
        """Free what waits (the client left)."""
        self.items.clear()
        self._droppable.clear()
        self.bytes = self.fixed = 0


class _Sizes:
    """Follow a client's frames (masked, RFC 6455 5.2) through its bytes: each message's size."""

    def __init__(self) -> None:
        self.head = bytearray()  # the current frame's header, while it is incomplete
        self.left = 0  # payload bytes of the current frame still to come
        self.message = 0  # bytes of the current data message so far (its frames' lengths)
        self.closed = False  # the client sent a close frame

    def feed(self, data: bytes) -> int:
        """Return the largest size a message or frame announced in ``data`` has reached."""
        most = 0
        at, end = 0, len(data)
        while at < end:
            if self.left:
                step = min(self.left, end - at)
                self.left -= step
                at += step
                continue
            take = min(14 - len(self.head), end - at)
            head = self.head + data[at:at + take]
            need = 2
            if len(head) >= 2:
                n = head[1] & 0x7F
                need += (2 if n == 126 else 8 if n == 127 else 0) + (4 if head[1] & 0x80 else 0)
            if len(head) < need:
                self.head = head
                at += take
                continue
            n = head[1] & 0x7F
            length = (int.from_bytes(head[2:4], 'big') if n == 126 else
                      int.from_bytes(head[2:10], 'big') if n == 127 else n)
            at += need - len(self.head)
            self.head = bytearray()
            self.left = length
            if head[0] & 0x0F < 0x8:  # a data frame: it adds to its message
                self.message = length + (self.message if head[0] & 0x0F == 0 else 0)
                most = max(most, self.message)
                if head[0] & 0x80:
                    self.message = 0
            else:
                most = max(most, length)
                self.closed = self.closed or head[0] & 0x0F == _CLOSE
        return most


class _Frames:
    """Cut the server's byte stream into WebSocket messages (with any control frames apart)."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self.partial: List[bytes] = []
        self.partial_droppable = False

    def feed(self, data: bytes) -> Iterable[Tuple[bytes, bool]]:
        """Yield each complete message (or control frame) and whether it may be dropped."""
        buf = self.buf
        buf += data
        start = 0
        end = len(buf)
        while end - start >= 2:
            b0, b1 = buf[start], buf[start + 1]
            length = b1 & 0x7F
            at = start + 2
            if length == 126:
                if end - at < 2:
                    break
                length = int.from_bytes(buf[at:at + 2], 'big')
                at += 2
            elif length == 127:
                if end - at < 8:
                    break
                length = int.from_bytes(buf[at:at + 8], 'big')
                at += 8
            mask = None
            if b1 & 0x80:
                if end - at < 4:
                    break
                mask = buf[at:at + 4]
                at += 4
            if end - at < length:
                break
            frame = bytes(buf[start:at + length])
            opcode, fin = b0 & 0x0F, bool(b0 & 0x80)
            first = buf[at] ^ (mask[0] if mask else 0) if length else -1
            start = at + length
            if opcode >= 0x8:  # control frames stand alone, also between fragments
                yield frame, False
                continue
            if opcode != 0:  # the first frame of a message
                self.partial = []
                self.partial_droppable = opcode == 0x2 and first == MESSAGE_DATA
            self.partial.append(frame)
            if fin:
                message = self.partial[0] if len(self.partial) == 1 else b''.join(self.partial)
                self.partial = []
                yield message, self.partial_droppable
        del buf[:start]


class Gate:
    """
    The public port of the view; each client allowed in is forwarded to the server.

    :param upstream_port: the server's port on 127.0.0.1.
    :param host: the address to listen on.
    :param port: the port to listen on (0: any free port; :attr:`port` after :meth:`start`).
    :param origins: the origins accepted besides none (:data:`DEFAULT_ORIGINS` and the added
        ones, any form :func:`normalize_origin` takes).
    :param queue_bytes: each client's queue limit, bytes.
    :param say: where the gate's lines go (one call per line).
    :param request_timeout: how long a client may take to send its upgrade request, s.
    :param max_connections: connections open at once past which a new one is answered 503 and
        closed (:data:`MAX_CONNECTIONS`).
    """

    def __init__(self, upstream_port: int, *, host: str = '127.0.0.1', port: int = 0,
                 origins: Iterable[str] = DEFAULT_ORIGINS,
                 queue_bytes: int = DEFAULT_QUEUE_BYTES, say: Say = print,
                 request_timeout: float = REQUEST_TIMEOUT_S,
                 max_connections: int = MAX_CONNECTIONS) -> None:
        """Check the options; nothing listens before :meth:`start`."""
        if queue_bytes < 1:
            raise GateError(f'queue limit {queue_bytes}: must be at least 1 byte')
        self.upstream_port = upstream_port
        self.host = host
        self.port = port
        self.origins: Set[str] = {normalize_origin(o) for o in origins}
        self.queue_bytes = queue_bytes
        self.say = say
        self.request_timeout = request_timeout
        self.max_connections = max_connections
        self.connections = 0
        self._full_said = False
        self.refused = 0
        self.dropped = 0
        self.peak_bytes = 0
        self._queues: Set[_Queue] = set()
        self._refusals_unsaid = 0
        self._last_refusal_said = -1e9
        self._loop: Optional[asyncio.AbstractEventLoop] = None
        self._server: Optional[asyncio.AbstractServer] = None
        self._thread: Optional[threading.Thread] = None

    # ------------------------------------------------------------------ life cycle

    def start(self) -> int:
        """
        Listen, in a thread of its own; return the port.

        :raises OSError: when the address cannot be listened on (the port is taken).
        """
        loop = asyncio.new_event_loop()
        self._loop = loop
        self._thread = threading.Thread(target=loop.run_forever, name='view-gate', daemon=True)
        self._thread.start()
        future = asyncio.run_coroutine_threadsafe(self._listen(), loop)
        try:
            future.result()
        except BaseException:
            self.stop()
            raise
        return self.port

    async def _listen(self) -> None:
        self._server = await asyncio.start_server(
            self._client, self.host, self.port, limit=MAX_REQUEST_BYTES, reuse_address=True)
        self.port = self._server.sockets[0].getsockname()[1]

    def stop(self) -> None:
        """Stop listening and disconnect every client."""
        loop, self._loop = self._loop, None
        if loop is None:
            return

        async def close() -> None:
            if self._server is not None:
                self._server.close()
            tasks = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
            for task in tasks:
                task.cancel()
            await asyncio.wait(tasks, timeout=2.0) if tasks else None

        try:
            asyncio.run_coroutine_threadsafe(close(), loop).result(5.0)
        except (TimeoutError, RuntimeError, asyncio.CancelledError):
            pass
        loop.call_soon_threadsafe(loop.stop)
        if self._thread is not None:
            self._thread.join(5.0)
            if not self._thread.is_alive():
                loop.close()

    @property
    def clients(self) -> int:
        """Return how many clients are connected through the gate now."""
        return len(self._queues)

    @property
    def queued_bytes(self) -> int:
        """Return the bytes waiting in all the clients' queues now."""
        return sum(q.bytes for q in list(self._queues))

    # ------------------------------------------------------------------ one client

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """
        Serve one client until it or the server goes, or the gate stops.

        Its task must not end cancelled: Python 3.11's ``start_server`` logs a traceback for a
        client task that does (``task.exception()`` in its done callback).
        """
        if self.connections >= self.max_connections:
            if not self._full_said:
                self._full_said = True
                self.say(f'refused a client from {_peer(writer)}: {self.connections} connections '
                         'are open already (HTTP 503; said once until there are fewer)')
            await _answer(writer, 503, 'Service Unavailable')
            return
        self.connections += 1
        try:
            await self._serve(reader, writer)
        except asyncio.CancelledError:
            writer.close()
        finally:
            self.connections -= 1
            if self.connections < self.max_connections:
                self._full_said = False

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        peer = _peer(writer)
        try:
            head = await asyncio.wait_for(reader.readuntil(b'\r\n\r\n'), self.request_timeout)
        except (asyncio.LimitOverrunError, ValueError):
            await _answer(writer, 431, 'Request Header Fields Too Large')
            return
        except (asyncio.IncompleteReadError, asyncio.TimeoutError, ConnectionError):
            writer.close()
            return
        lines, origins = parse_request(head)
        if origins is not None and not self._allowed(origins):
            self._refuse(origins, peer)
            await _answer(writer, 403, 'Forbidden')
            return
        if not _upgrade(lines):
            # a browser opened the port as a page: say what it is (the server closes without a
            # word, and names the gate's socket in its log line, not the client)
            await _answer(writer, 426, 'Upgrade Required', NOT_A_PAGE)
            return
        try:
            up_reader, up_writer = await asyncio.open_connection(
                '127.0.0.1', self.upstream_port, limit=MAX_REQUEST_BYTES)
        except OSError:
            await _answer(writer, 503, 'Service Unavailable')
            return
        kept = [line for line in lines
                if line.split(b':', 1)[0].strip().lower() != b'sec-websocket-extensions']
        up_writer.write(b'\r\n'.join(kept) + b'\r\n\r\n')
        queue = _Queue(self.queue_bytes)
        self._queues.add(queue)
        sizes = _Sizes()
        tasks = [asyncio.ensure_future(self._upward(reader, up_writer, peer, sizes)),
                 asyncio.ensure_future(self._downward(up_reader, queue, peer)),
                 asyncio.ensure_future(_send(queue, writer))]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            if tasks[0].done() and sizes.closed and not tasks[1].done() \
                    and not tasks[2].done():
                # the client sent its close frame and half-closed: the server answers and ends
                await asyncio.wait(tasks[1:], timeout=GOODBYE_S,
                                   return_when=asyncio.FIRST_COMPLETED)
            if (not tasks[0].done() or sizes.closed) and tasks[1].done() \
                    and not tasks[2].done() and not queue.cut:
                # the server ended: what it sent last (its close frame) still reaches the client
                queue.closing = True
                queue.wake.set()
                await asyncio.wait([tasks[2]], timeout=2.0)
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            writer.close()
            if not up_reader.at_eof():
                await _goodbye(up_reader, up_writer)
            up_writer.close()
            self._queues.discard(queue)
            self.dropped += queue.dropped
            if queue.dropped:
                self.say(f'client {peer} left; {queue.dropped} messages it did not read in time '
                         'were dropped')
            queue.clear()
            _trim_heap(queue.peak)

    def _allowed(self, origins: List[str]) -> bool:
        if '*' in self.origins:
            return True
        return len(origins) == 1 and normalize_key(origins[0]) in self.origins

    def _refuse(self, origins: List[str], peer: str) -> None:
        self.refused += 1
        now = time.monotonic()
        if now - self._last_refusal_said < 1.0 / REFUSALS_PER_S:
            self._refusals_unsaid += 1
            return
        more = (f' (and {self._refusals_unsaid} more refused since the last line)'
                if self._refusals_unsaid else '')
        self._last_refusal_said, self._refusals_unsaid = now, 0
        shown = escape(origins[0]) if len(origins) == 1 else f'{len(origins)} Origin headers'
        self.say(f'refused a client from {peer}: Origin {shown} is not allowed (HTTP 403; '
                 f'allow it with --allow-origin){more}')

    async def _upward(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                      peer: str, sizes: '_Sizes') -> None:
        """Forward the client's bytes to the server as they come, its messages bounded."""
        while True:
            data = await reader.read(_READ)
            if not data:
                return
            size = sizes.feed(data)
            if size > MAX_CLIENT_MESSAGE:
                self.say(f'client {peer} disconnected: it sent a message of {size} bytes, more '
                         f'than the {MAX_CLIENT_MESSAGE} a client of the view needs')
                return
            writer.write(data)
            await writer.drain()

    async def _downward(self, reader: asyncio.StreamReader, queue: _Queue, peer: str) -> None:
        """Queue the server's bytes for the client: its response, then frame by frame."""
        try:
            head = await reader.readuntil(b'\r\n\r\n')
        except (asyncio.IncompleteReadError, asyncio.LimitOverrunError, ValueError):
            return
        queue.put(head, False)
        if not head.startswith(b'HTTP/1.1 101'):  # a refusal: its body too, as it comes
            while True:
                data = await reader.read(_READ)
                if not data or not queue.put(data, False):
                    return
        frames = _Frames()
        said = False
        while True:
            data = await reader.read(_READ)
            if not data:
                return
            for message, droppable in frames.feed(data):
                if not queue.put(message, droppable):
                    self.say(f'client {peer} disconnected: it did not read, and more than '
                             f'{self.queue_bytes} bytes that cannot be dropped waited for it')
                    queue.closing = queue.cut = True
                    return
            self.peak_bytes = max(self.peak_bytes, queue.peak)
            if queue.dropped and not said:
                said = True
                self.say(f'client {peer} does not read in time: its oldest messages are '
                         f'dropped (queue limit {self.queue_bytes} bytes)')


def normalize_key(origin: str) -> str:
    """Return a received origin as :attr:`Gate.origins` holds them (lower case, no ``/``)."""
    text = origin.strip().lower()
    return text if text == 'file://' else text.rstrip('/')


async def _goodbye(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    """
    Close the connection to the server as a client does: a close frame, then read to its end.

    A socket closed under the server while it still sends makes it log one ``Error sending
    message`` per message it had queued for the client; a close frame makes it stop and close.
    """
    mask = os.urandom(4)
    body = struct.pack('>H', 1001)  # going away
    writer.write(bytes([0x80 | _CLOSE, 0x80 | len(body)]) + mask
                 + bytes(b ^ mask[i % 4] for i, b in enumerate(body)))
    try:
        await asyncio.wait_for(_read_to_end(reader), GOODBYE_S)
    except (asyncio.TimeoutError, ConnectionError):
        pass


async def _read_to_end(reader: asyncio.StreamReader) -> None:
    while await reader.read(_READ):
        pass


async def _send(queue: _Queue, writer: asyncio.StreamWriter) -> None:
    """Send the queue to the client as fast as it reads."""
    while True:
        if not queue.items:
            if queue.closing:
                return
            await queue.wake.wait()
            continue
        writer.write(queue.take(_WRITE))
        await writer.drain()


def _upgrade(lines: List[bytes]) -> bool:
    """Return whether a request asks for a WebSocket (an ``Upgrade`` header naming it)."""
    for line in lines[1:]:
        name, sep, value = line.partition(b':')
        if sep and name.strip().lower() == b'upgrade' and b'websocket' in value.lower():
            return True
    return False


async def _answer(writer: asyncio.StreamWriter, status: int, reason: str,
                  text: str = '') -> None:
    """Answer a request that is not forwarded (``text`` after the status line), and close."""
    body = f'{status} {reason}\n{text}'.encode()
    upgrade = 'Upgrade: websocket\r\n' if status == 426 else ''
    writer.write(f'HTTP/1.1 {status} {reason}\r\nContent-Type: text/plain\r\n{upgrade}'
                 f'Content-Length: {len(body)}\r\nConnection: close\r\n\r\n'.encode() + body)
    try:
        await asyncio.wait_for(writer.drain(), 2.0)
    except (ConnectionError, asyncio.TimeoutError):
        pass
    writer.close()


def _peer(writer: asyncio.StreamWriter) -> str:
    name = writer.get_extra_info('peername')
    return f'{name[0]}:{name[1]}' if isinstance(name, tuple) and len(name) >= 2 else '?'


_LIBC = ctypes.util.find_library('c')


def _trim_heap(peak: int) -> None:
    """Give a large queue's memory back to the system (glibc keeps freed heap otherwise)."""
    if peak < 1024 * 1024 or _LIBC is None:
        return
    try:
        ctypes.CDLL(_LIBC).malloc_trim(0)
    except (OSError, AttributeError):
        pass
