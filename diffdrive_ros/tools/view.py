"""
``view [TOPIC...]``: watch the base, the fleet and the world live in Foxglove, without RViz.

A Foxglove WebSocket server (``foxglove-sdk``, in-process) on ``127.0.0.1:8765`` (``--host``,
``--port``) carries every topic of the package's nodes that it finds, each robot of a fleet and
topics that appear later, as the CDR bytes the nodes published with their ``ros2msg`` schemas
(:mod:`diffdrive_ros.view.bridge`); ``--bag BAG`` serves a recorded bag as a player instead
(:mod:`diffdrive_ros.view.player`). The robot description is published for the 3D panel without
robot_state_publisher (:mod:`diffdrive_ros.view.description`). Open
``foxglove/diffdrive.json`` (installed under ``share/diffdrive_ros/foxglove/``) as the layout.

Equivalent on a ROS machine: ``ros2 launch foxglove_bridge foxglove_bridge_launch.xml`` plus
robot_state_publisher.
"""

import errno
import ipaddress
import logging
import os
import signal
import sys
import threading
from typing import Any, Callable, List, Optional, Tuple

from diffdrive_ros.bag.reader import BagReader
from diffdrive_ros.tools.bag_cli import ArgumentParser, bag_warnings, fail, ros_node, run
from diffdrive_ros.view.bridge import Bridge
from diffdrive_ros.view.channels import Channels
from diffdrive_ros.view.description import DescriptionError, expand
from diffdrive_ros.view.gate import DEFAULT_ORIGINS, DEFAULT_QUEUE_BYTES, Gate, GateError
from diffdrive_ros.view.gate import normalize_origin
from diffdrive_ros.view.logs import escaped, Throttle
from diffdrive_ros.view.player import Player, speed_ok, SPEEDS
from diffdrive_ros.view.robots import Robots

PROG = 'view'
DEFAULT_HOST = '127.0.0.1'
DEFAULT_PORT = 8765
INSTALL = 'pip install foxglove-sdk==0.30.3'
#: Messages the SDK queues per client before it drops the oldest (its default is 1024): its only
#: client is the gate (:mod:`diffdrive_ros.view.gate`), which reads them at once and keeps each
#: real client's queue bounded in bytes (``--client-queue-mib``), so this holds a burst only.
BACKLOG = 256
MIB = 1024 * 1024
#: How much lower than the shell's the view's CPU priority is (``nice``): on a machine whose
#: cores the simulation needs, a client watching everything slows the view, not the fleet.
DEFAULT_NICE = 10
#: How long the server may take to stop (close its clients) at Ctrl-C, s.
STOP_S = 5.0


def build_parser() -> ArgumentParser:
    """Return the command-line parser."""
    parser = ArgumentParser(prog=PROG, description="Serve the package's topics (or a bag) to "
                            'Foxglove over its WebSocket protocol.')
    parser.add_argument('topics', nargs='*', metavar='TOPIC',
                        help='view only these topics (default: every topic of the package)')
    parser.add_argument('--host', default=DEFAULT_HOST,
                        help=f'address to listen on (default {DEFAULT_HOST}, this machine only)')
    parser.add_argument('--port', type=int, default=DEFAULT_PORT,
                        help=f'port to listen on (default {DEFAULT_PORT}; 0: any free port)')
    parser.add_argument('--allow-origin', action='append', default=[], metavar='ORIGIN',
                        help='also accept WebSocket clients from this web origin '
                        '(scheme://host[:port]; repeatable). Accepted always: clients that send '
                        'no Origin (native apps) and ' + ', '.join(DEFAULT_ORIGINS)
                        + '; any other page is refused (HTTP 403)')
    parser.add_argument('--client-queue-mib', type=float, default=DEFAULT_QUEUE_BYTES / MIB,
                        metavar='MIB',
                        help='how much may wait for a client that reads slowly before its '
                        'oldest messages are dropped (default '
                        f'{DEFAULT_QUEUE_BYTES / MIB:g} MiB)')
    parser.add_argument('--bag', metavar='BAG', help='serve this recorded bag as a player')
    parser.add_argument('--rate', type=float, default=1.0,
                        help=f'bag playback speed factor, {SPEEDS}')
    parser.add_argument('--loop', action='store_true', help='play the bag again and again')
    parser.add_argument('--params-file', metavar='YAML',
                        help='base_node parameter file for the robot description (wheel radius '
                        'and separation, frames; default config/base.yaml)')
    parser.add_argument('--no-description', action='store_true',
                        help='do not publish the robot description and wheel transforms (when '
                        'robot_state_publisher runs)')
    parser.add_argument('--poll-hz', type=float, default=50.0, metavar='HZ',
                        help='how often the ROS subscriptions are drained (default 50)')
    parser.add_argument('--nice', type=int, default=DEFAULT_NICE, metavar='N',
                        help='lower the view CPU priority by N, 0..19 (default '
                        f'{DEFAULT_NICE}: the simulation beside it wins the core; 0: as started)')
    return parser


def is_loopback(host: str) -> bool:
    """Whether ``host`` is an address of this machine only (``localhost`` counts)."""
    if host == 'localhost':
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def main(argv: Optional[List[str]] = None) -> int:
    """
    Entry point of ``view``: runs until Ctrl-C (SIGINT) or SIGTERM, then exits 0.

    SIGINT raises ``KeyboardInterrupt`` from the first line on, also where the process was
    started with SIGINT ignored (``view &`` from a script), as the nodes' own handlers do
    (:func:`diffdrive_ros.nodes.common.run_node`); an interrupt before the bridge spins is a
    clean stop too.
    """
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return run(PROG, _main, argv)
    except KeyboardInterrupt:
        return 0


def _import_foxglove() -> Any:
    try:
        import foxglove
        import foxglove.websocket  # noqa: F401
    except ImportError:
        fail(PROG, f'the view needs the foxglove-sdk package: {INSTALL}')
    return foxglove


def _main(argv: Optional[List[str]]) -> int:
    args = build_parser().parse_args(argv)
    if not 0 <= args.port <= 65535:
        fail(PROG, f'--port {args.port}: must be 0..65535')
    if not speed_ok(args.rate):
        fail(PROG, f'--rate {args.rate}: must be {SPEEDS}')
    if not args.poll_hz > 0.0:
        fail(PROG, f'--poll-hz {args.poll_hz}: must be > 0')
    if not 0 <= args.nice <= 19:
        fail(PROG, f'--nice {args.nice}: must be 0..19')
    if not 0.0 < args.client_queue_mib <= 65536.0:
        fail(PROG, f'--client-queue-mib {args.client_queue_mib}: must be > 0 and at most 65536')
    for origin in args.allow_origin:
        try:
            normalize_origin(origin)
        except GateError as err:
            fail(PROG, f'--allow-origin {err}')
    if args.nice:
        os.nice(args.nice)  # before any thread starts: the server's threads inherit it
    foxglove = _import_foxglove()
    try:
        urdf = None if args.no_description else expand('', args.params_file)
    except DescriptionError as err:
        fail(PROG, str(err))
    _quiet_sdk_logs(foxglove)
    channels = Channels(foxglove)
    robots = Robots(channels, urdf, warn=lambda line: _say(f'warning: {line}'))
    if args.bag:
        with bag_warnings(PROG), BagReader(args.bag) as bag:
            player = Player(bag, channels, robots, rate=args.rate, loop=args.loop,
                            report=lambda text: _say(f'warning: {text}'),
                            warn=_throttled(Throttle()))
            server, gate = _serve(foxglove, args, channels, player)
            return _play(player, server, gate)
    server, gate = _serve(foxglove, args, channels, None)
    try:
        return _bridge(args, channels, robots)
    finally:
        gate.stop()
        stop_server(server)


class _Listener:
    """The server's listener: subscriptions to the channels, playback control to the player."""

    def __init__(self, channels: Channels, player: Optional[Player]) -> None:
        self.on_subscribe = channels.on_subscribe
        self.on_unsubscribe = channels.on_unsubscribe
        self._player = player

    def on_playback_control_request(self, request: Any) -> Any:
        return self._player.control(request) if self._player is not None else None


def _serve(foxglove: Any, args: Any, channels: Channels,
           player: Optional[Player]) -> Tuple[Any, Gate]:
    """
    Start the server behind its gate, or exit 2 in one line if the port is taken.

    The server listens on a free port of 127.0.0.1 that only the gate connects to; the gate on
    ``--host``/``--port`` checks each client's Origin and bounds its queue in bytes
    (:mod:`diffdrive_ros.view.gate`: foxglove-sdk has no hook for either).
    """
    caps = [foxglove.websocket.Capability.Time] if player is not None else []
    try:
        server = foxglove.start_server(
            name=PROG, host='127.0.0.1', port=0, capabilities=caps,
            server_listener=_Listener(channels, player), supported_encodings=['cdr'],
            message_backlog_size=BACKLOG,
            playback_time_range=player.time_range if player is not None else None)
    except RuntimeError as err:
        text = str(err).replace('FoxgloveError: ', '')
        fail(PROG, f'cannot start the server on 127.0.0.1: {text}')
    gate = Gate(server.port, host=args.host, port=args.port,
                origins=list(DEFAULT_ORIGINS) + args.allow_origin,
                queue_bytes=int(args.client_queue_mib * MIB), say=_say)
    try:
        port = gate.start()
    except OSError as err:
        server.stop()
        if err.errno == errno.EADDRINUSE:
            fail(PROG, f'--port {args.port}: the port is in use on {args.host} (another view '
                       'or foxglove_bridge?); choose another with --port')
        fail(PROG, f'--host {args.host} --port {args.port}: cannot listen: '
                   f'{err.strerror or err}')
    if player is not None:
        player.server, player.foxglove = server, foxglove
    where = f'ws://{args.host}:{port}'
    if not is_loopback(args.host):
        _say(f'warning: listening on {args.host}:{port}, not only this machine: '
             'anyone who can reach it sees every topic it serves')
    _say(f'serving on {where} (Foxglove: Open connection > Foxglove WebSocket > {where})')
    return server, gate


def stop_server(server: Any, wait: float = STOP_S) -> bool:
    """
    Stop the server, waiting at most ``wait`` s; return whether it stopped.

    The SDK's ``stop()`` closes each client after what is queued for it: one that does not
    read (its socket full, a bag's 16 MB scans queued) held it, and Ctrl-C, forever. After
    ``wait`` the view says so in one line and exits all the same.
    """
    thread = threading.Thread(target=server.stop, daemon=True)
    thread.start()
    thread.join(wait)
    if thread.is_alive():
        _say(f'warning: the server did not stop within {wait:g} s (a client that does not '
             'read); exiting anyway')
        return False
    return True


def _say(text: str) -> None:
    sys.stderr.write(f'{PROG}: {text}\n')
    sys.stderr.flush()


def _throttled(throttle: Throttle) -> Callable[[str], None]:
    """Return ``warn(text)``: a warning line, held back in a flood (a client's requests)."""
    def warn(text: str) -> None:
        line = throttle.line(text)
        if line is not None:
            _say(f'warning: {line}')
    return warn


def _quiet_sdk_logs(foxglove: Any) -> None:
    """Show the SDK's warnings (a client's bad message, a dropped client) as one line each."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(f'{PROG}: foxglove: %(message)s'))
    handler.addFilter(Throttle())  # escaped, and a flood from one client held back
    logger = logging.getLogger('foxglove')
    logger.addHandler(handler)
    logger.propagate = False
    logger.setLevel(logging.WARNING)
    foxglove.set_log_level('WARNING')


def _play(player: Player, server: Any, gate: Gate) -> int:
    """
    Run the player's thread until Ctrl-C; exit 2 in one line if the thread dies.

    Message content cannot stop the player (:meth:`~diffdrive_ros.view.robots.Robots.feed`);
    anything else that ends its thread is an error exit, never a traceback and exit 0; but
    not an error raised once Ctrl-C has set ``stop`` (``broadcast_time`` meeting the server's
    ``stop()``: "Already mutably borrowed", exit 2).
    """
    stop = threading.Event()
    died: List[BaseException] = []

    def play() -> None:
        try:
            player.run(stop)
        except Exception as err:  # noqa: B902 (said in one line by the main thread)
            if not stop.is_set():  # after Ctrl-C, an SDK call can meet the server stopping
                died.append(err)

    thread = threading.Thread(target=play, daemon=True)
    try:
        thread.start()  # in the try: a Ctrl-C as soon as it runs stops it and the server too
        while thread.is_alive():
            thread.join(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        stop.set()
        if thread.ident is not None:
            thread.join(2.0)
        gate.stop()
        stop_server(server)
    if died:
        fail(PROG, f'the bag player stopped: {type(died[0]).__name__}: {escaped(str(died[0]))}')
    return 0


def _bridge(args: Any, channels: Channels, robots: Robots) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    with ros_node(PROG, 'view') as node:
        executor = SingleThreadedExecutor()
        io = rclpy.create_node('view_io', start_parameter_services=False)
        try:
            Bridge(node, io, channels, robots, named=args.topics or None,
                   poll_hz=args.poll_hz)
            executor.add_node(node)
            executor.spin()
        finally:
            executor.shutdown()
            io.destroy_node()
    return 0


if __name__ == '__main__':
    sys.exit(main())
