"""
``view``: a real Foxglove client (``@foxglove/ws-protocol`` under node) against the live bridge.

The client is test/js/client.js; its npm packages are installed (``npm ci``) when missing. Without
node or npm the tests fail in one line: they never skip.
"""

import base64
import fcntl
import hashlib
import json
import os
from pathlib import Path
import queue
import re
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from typing import Callable, Dict, Iterator, List, Optional

from diffdrive_ros.bag import BagWriter
from helpers import ros_env
from nav_msgs.msg import Odometry
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

BIN = Path(sys.executable).parent  # the venv's console scripts (not on PATH in CI)
REPO = Path(__file__).resolve().parents[2]
JS = REPO / 'test' / 'js'
VIEW = [sys.executable, '-m', 'diffdrive_ros.tools.view']
TIMEOUT = 60.0  # a guard against a hang on a loaded machine, never a timing assertion
NS = 1_000_000_000
pytestmark = pytest.mark.ros


@pytest.fixture(scope='module')
def node_client() -> Path:
    """Return the client script, its npm packages installed; fail in one line without node."""
    for tool in ('node', 'npm'):
        if shutil.which(tool) is None:
            pytest.fail(f'{tool} is not installed: the view tests need node 20 and npm '
                        '(the Foxglove client @foxglove/ws-protocol runs on node)', pytrace=False)
    # One npm ci at a time: pytest-xdist workers run this fixture side by side, and two
    # installs into one node_modules break each other (ENOTEMPTY). npm writes
    # node_modules/.package-lock.json last, so an install cut short is done again.
    lock = Path(tempfile.gettempdir()) / (
        'diffdrive_ros_npm_' + hashlib.sha1(str(JS).encode()).hexdigest()[:12] + '.lock')
    with open(lock, 'w') as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        if not (JS / 'node_modules' / '.package-lock.json').is_file():
            sys.stderr.write('test_view: installing the test client (npm ci --omit=dev in '
                             'test/js)\n')
            done = subprocess.run(['npm', 'ci', '--omit=dev', '--no-audit', '--no-fund'],
                                  cwd=JS, capture_output=True, text=True, timeout=600)
            if done.returncode != 0:
                pytest.fail(f'npm ci in {JS} failed: {done.stderr.strip().splitlines()[-1:]}',
                            pytrace=False)
    return JS / 'client.js'


class Lines:
    """A process's output lines, read by a thread, waited on by condition."""

    def __init__(self, stream: object) -> None:
        self.lines: List[str] = []
        self._q: 'queue.Queue[str]' = queue.Queue()
        threading.Thread(target=self._read, args=(stream,), daemon=True).start()

    def _read(self, stream: object) -> None:
        for line in stream:
            self._q.put(line.rstrip('\n'))

    def wait(self, predicate: Callable[[List[str]], bool], timeout: float = TIMEOUT) -> bool:
        end = time.monotonic() + timeout
        while not predicate(self.lines):
            try:
                self.lines.append(self._q.get(timeout=max(0.0, min(0.2, end - time.monotonic()))))
                while not self._q.empty():  # every line waiting, then one look
                    self.lines.append(self._q.get_nowait())
            except queue.Empty:
                if time.monotonic() > end:
                    return False
        return True


class Proc:
    """A child process with its stdout and stderr lines."""

    def __init__(self, args: List[str], env: Optional[dict] = None) -> None:
        self.p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  text=True, env=env or ros_env(), cwd=REPO)
        self.out = Lines(self.p.stdout)
        self.err = Lines(self.p.stderr)

    def stop(self) -> int:
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
            try:
                self.p.wait(20)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()
        return self.p.returncode


class View(Proc):
    """``view --port 0``; :attr:`url` once it listens."""

    def __init__(self, *args: str) -> None:
        super().__init__(VIEW + ['--port', '0', *args])
        assert self.err.wait(lambda ls: any('serving on ws://' in s for s in ls)), self.err.lines
        line = next(s for s in self.err.lines if 'serving on ws://' in s)
        self.url = re.search(r'ws://[0-9.]+:\d+', line).group(0)
        self.port = int(self.url.rsplit(':', 1)[1])


class Client(Proc):
    """The node client; :attr:`events` are its JSON lines."""

    def __init__(self, script: Path, url: str, *args: str) -> None:
        super().__init__(['node', str(script), url, *args])
        self._events: List[dict] = []
        self._by_topic: Dict[str, List[bytes]] = {}

    @property
    def events(self) -> List[dict]:
        """Return the events so far (each line parsed once)."""
        for line in self.out.lines[len(self._events):]:
            event = json.loads(line)
            self._events.append(event)
            if event['event'] == 'message':
                self._by_topic.setdefault(event['topic'], []).append(
                    base64.b64decode(event['data']))
        return self._events

    def wait(self, predicate: Callable[[List[dict]], bool]) -> bool:
        return self.out.wait(lambda _: predicate(self.events))

    def advertised(self) -> Dict[str, dict]:
        return {e['topic']: e for e in self.events if e['event'] == 'advertise'}

    def messages(self, topic: str) -> List[bytes]:
        self.events  # noqa: B018 (parses the new lines)
        return self._by_topic.get(topic, [])


@pytest.fixture
def procs() -> Iterator[List[Proc]]:
    """Give the test a list of processes, stopped at its end (last started first)."""
    started: List[Proc] = []
    yield started
    for p in reversed(started):
        p.stop()


def _tf_children(data: bytes) -> List[str]:
    from tf2_msgs.msg import TFMessage
    return [t.child_frame_id for t in deserialize_message(data, TFMessage).transforms]


@pytest.mark.slow
def test_a_real_client_receives_odom_and_tf_as_the_node_published(
        node_client: Path, procs: List[Proc], context: object, executor: object) -> None:
    """The odom and /tf of a live base_node reach the client byte for byte, as published."""
    import rclpy
    from tf2_msgs.msg import TFMessage

    probe = rclpy.create_node('view_probe', context=context)
    published: Dict[str, set] = {'/odom': set(), '/tf': set()}
    probe.create_subscription(Odometry, '/odom', lambda d: published['/odom'].add(d), 100,
                              raw=True)
    probe.create_subscription(TFMessage, '/tf', lambda d: published['/tf'].add(d), 100,
                              raw=True)
    executor.add_node(probe)
    stop = threading.Event()
    spinner = threading.Thread(target=lambda: [executor.spin_once(0.05) for _ in iter(
        stop.is_set, True)], daemon=True)
    spinner.start()
    try:
        procs.append(Proc([str(BIN / 'base_node')]))
        view = View()
        procs.append(view)
        client = Client(node_client, view.url, '--subscribe', '/odom', '--subscribe', '/tf')
        procs.append(client)

        def enough(_: List[dict]) -> bool:
            odom = sum(1 for m in client.messages('/odom') if m in published['/odom'])
            tf = sum(1 for m in client.messages('/tf') if m in published['/tf'])
            return odom >= 20 and tf >= 20

        assert client.wait(enough), (client.events[-5:], view.err.lines[-5:])
    finally:
        stop.set()
        spinner.join()
    ads = client.advertised()
    assert ads['/odom']['schemaName'] == 'nav_msgs/msg/Odometry'
    assert ads['/odom']['schemaEncoding'] == 'ros2msg' and ads['/odom']['encoding'] == 'cdr'
    odom = [m for m in client.messages('/odom') if m in published['/odom']]
    for data in odom:
        msg = deserialize_message(data, Odometry)
        assert msg.header.frame_id == 'odom' and msg.child_frame_id == 'base_link'
    # /tf carries the node's odom -> base_link, unchanged, and the view's wheel transforms.
    node_tf = [m for m in client.messages('/tf') if m in published['/tf']]
    assert all(_tf_children(m) == ['base_link'] for m in node_tf)
    # Every odom message the client got is one the node published, with the same content.
    by_stamp = {}
    for data in published['/odom']:
        msg = deserialize_message(data, Odometry)
        by_stamp[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = msg
    for data in odom:
        msg = deserialize_message(data, Odometry)
        assert by_stamp[(msg.header.stamp.sec, msg.header.stamp.nanosec)] == msg


@pytest.mark.slow
def test_absurd_messages_from_the_graph_are_dropped_and_the_view_goes_on(
        node_client: Path, procs: List[Proc], context: object, executor: object) -> None:
    """
    Absurd stamps and a 200 KB frame id from the graph (issue 26): the view keeps serving.

    JointState and Odometry stamped sec 2**31 - 1, nanosec 2**32 - 1, and an Odometry with a
    200 KB frame id, while /tf and the track are watched.
    """
    import rclpy

    node = rclpy.create_node('view_hostile', context=context)
    js_pub = node.create_publisher(JointState, '/hostile/joint_states', 10)
    odom_pub = node.create_publisher(Odometry, '/hostile/odom', 10)
    sent = [0]

    def publish() -> None:
        i = sent[0] = sent[0] + 1
        js, odom = JointState(), Odometry()
        js.name, js.position = ['left_wheel_joint', 'right_wheel_joint'], [0.1 * i, 0.0]
        odom.header.frame_id, odom.pose.pose.orientation.w = 'hostile/odom', 1.0
        for msg in (js, odom):
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(i * NS // 20, NS)
            if i % 4 == 0:
                msg.header.stamp.sec, msg.header.stamp.nanosec = 2 ** 31 - 1, 2 ** 32 - 1
        if i % 4 == 1:  # after the absurd stamp has cleared the track: it is read
            odom.header.frame_id = 'x' * 200_000
        js_pub.publish(js)
        odom_pub.publish(odom)

    node.create_timer(0.05, publish)
    executor.add_node(node)
    stop = threading.Event()
    spinner = threading.Thread(target=lambda: [executor.spin_once(0.05) for _ in iter(
        stop.is_set, True)], daemon=True)
    spinner.start()
    try:
        view = View()
        procs.append(view)
        client = Client(node_client, view.url, '--subscribe', '/tf', '--subscribe',
                        '/hostile/odom_path')
        procs.append(client)
        assert client.wait(lambda _: len(client.messages('/tf')) >= 40
                           and len(client.messages('/hostile/odom_path')) >= 4
                           or view.p.poll() is not None), view.err.lines[-5:]
        assert view.p.poll() is None, view.err.lines[-5:]  # it ended with a struct.error
        assert view.err.wait(lambda ls: any(
            '/hostile/odom_path: dropped a message of /hostile/odom' in s for s in ls))
    finally:
        stop.set()
        spinner.join()
    assert not any('Traceback' in s for s in view.err.lines), view.err.lines
    latest = [m for m in client.messages('/tf') if struct.pack('<iI', 2 ** 31 - 1, NS - 1) in m]
    assert latest  # the absurd stamp is drawn at the latest time a stamp holds


@pytest.mark.slow
def test_the_model_draws_without_robot_state_publisher(node_client: Path,
                                                       procs: List[Proc]) -> None:
    """The URDF, the caster on /tf_static and wheel transforms that follow joint_states."""
    from diffdrive_ros.view.description import JointTransforms
    from std_msgs.msg import String
    from tf2_msgs.msg import TFMessage

    procs.append(Proc([str(BIN / 'base_node')]))
    view = View()
    procs.append(view)
    client = Client(node_client, view.url, *[a for t in (
        '/tf', '/tf_static', '/robot_description', '/joint_states') for a in ('--subscribe', t)])
    procs.append(client)

    def wheels(_: List[dict]) -> bool:
        return (any(b'left_wheel_link' in m for m in client.messages('/tf'))
                and bool(client.messages('/tf_static'))
                and bool(client.messages('/robot_description'))
                and len(client.messages('/joint_states')) >= 5)

    assert client.wait(wheels), (view.err.lines[-5:], {
        t: len(client.messages(t)) for t in client.advertised()},
        [e for e in client.events if e['event'] not in ('message', 'advertise')])
    urdf = deserialize_message(client.messages('/robot_description')[0], String).data
    assert '<robot' in urdf and 'left_wheel_link' in urdf
    assert _tf_children(client.messages('/tf_static')[0]) == [
        'caster_link', 'base_scan', 'imu_link']
    # A wheel transform is the joint origin turned by the joint_states position (same stamp).
    joints = JointTransforms(urdf)
    states = {}
    for data in client.messages('/joint_states'):
        js = deserialize_message(data, JointState)
        states[(js.header.stamp.sec, js.header.stamp.nanosec)] = dict(zip(js.name, js.position))
    checked = 0
    for data in client.messages('/tf'):
        msg = deserialize_message(data, TFMessage)
        if [t.child_frame_id for t in msg.transforms] != ['left_wheel_link', 'right_wheel_link']:
            continue
        stamp = msg.transforms[0].header.stamp
        if (stamp.sec, stamp.nanosec) in states:
            expected = joints.moving_transforms(stamp.sec * NS + stamp.nanosec,
                                                states[(stamp.sec, stamp.nanosec)])
            assert deserialize_message(expected, TFMessage) == msg
            checked += 1
    assert checked > 0


@pytest.mark.slow
def test_a_fleet_shows_every_robot_and_a_late_robot_is_advertised(
        node_client: Path, procs: List[Proc]) -> None:
    """Three robots of a fleet_node, then a base_node under /late: all their channels."""
    procs.append(Proc([str(BIN / 'fleet_node'), '--ros-args', '-p', 'robots:=[r1, r2, r3]']))
    view = View()
    procs.append(view)
    client = Client(node_client, view.url)
    procs.append(client)
    per_robot = ('odom', 'ground_truth', 'joint_states', 'robot_description')

    def has(names: List[str]) -> Callable[[List[dict]], bool]:
        return lambda _: set(names) <= set(client.advertised())

    fleet = [f'/{r}/{t}' for r in ('r1', 'r2', 'r3') for t in per_robot] + ['/tf', '/tf_static']
    assert client.wait(has(fleet)), sorted(client.advertised())
    assert not any(t.startswith('/late/') for t in client.advertised())
    procs.append(Proc([str(BIN / 'base_node'), '--ros-args', '-r', '__ns:=/late']))
    assert client.wait(has([f'/late/{t}' for t in per_robot])), sorted(client.advertised())


def test_port_in_use_is_one_line_and_exit_2() -> None:
    """A port another server holds: exit 2, one line naming the port."""
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        s.listen()
        port = s.getsockname()[1]
        done = subprocess.run(VIEW + ['--port', str(port)], capture_output=True, text=True,
                              env=ros_env(), timeout=120)
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines() == [
        f'view: error: --port {port}: the port is in use on 127.0.0.1 (another view or '
        'foxglove_bridge?); choose another with --port']


def test_without_foxglove_sdk_it_says_how_to_install() -> None:
    """foxglove-sdk is optional: without it, one line with the pip command, exit 2."""
    code = ('import sys; sys.modules["foxglove"] = None; '
            'from diffdrive_ros.tools.view import main; sys.exit(main([]))')
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          env=ros_env(), timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        'view: error: the view needs the foxglove-sdk package: pip install foxglove-sdk==0.30.3']


def _odom_bag(path: Path, n: int = 400) -> Path:
    with BagWriter(path, chunk_size=4096) as w:
        w.add_topic('/odom', 'nav_msgs/msg/Odometry')
        for i in range(n):
            msg = Odometry()
            msg.header.stamp.sec, msg.pose.pose.position.x = i, float(i)
            w.write('/odom', serialize_message(msg), 1_700_000_000 * NS + i * 5_000_000)
    return path


@pytest.mark.slow
def test_a_damaged_bag_plays_what_is_readable_and_says_what_was_lost(
        node_client: Path, procs: List[Proc], tmp_path: Path) -> None:
    """A bag cut in half: the client gets the first messages in order, stderr the loss."""
    bag = _odom_bag(tmp_path / 'cut')
    mcap = next(bag.glob('*.mcap'))
    data = mcap.read_bytes()
    mcap.write_bytes(data[:len(data) // 2])
    view = View('--bag', str(bag), '--rate', '4')
    procs.append(view)
    client = Client(node_client, view.url, '--subscribe', '/odom')
    procs.append(client)
    assert view.err.wait(lambda ls: any('messages lost' in s for s in ls)), view.err.lines
    lost = [s for s in view.err.lines if 'messages lost' in s]
    assert len(lost) == 1 and lost[0].startswith('view: warning: ') and 'cut_0.mcap' in lost[0]
    count = int(re.search(r'(\d+) messages lost', lost[0]).group(1))
    assert 0 < count < 400
    assert client.wait(lambda _: len(client.messages('/odom')) >= 400 - count)
    got = [deserialize_message(m, Odometry).pose.pose.position.x
           for m in client.messages('/odom')]
    assert got == [float(i) for i in range(400 - count)]  # every readable one, in order


@pytest.mark.slow
def test_a_client_sending_garbage_is_dropped_and_the_others_go_on(
        node_client: Path, procs: List[Proc]) -> None:
    """Bytes that are no WebSocket frame: that client is disconnected; server and others go on."""
    procs.append(Proc([str(BIN / 'base_node')]))
    view = View()
    procs.append(view)
    good = Client(node_client, view.url, '--subscribe', '/odom')
    procs.append(good)
    assert good.wait(lambda _: len(good.messages('/odom')) >= 5)
    chatty = Client(node_client, view.url, '--garbage-text')  # well framed, not the protocol
    procs.append(chatty)
    assert chatty.wait(lambda es: any(e['event'] == 'status' for e in es))
    bad = Client(node_client, view.url, '--garbage-after-open')
    procs.append(bad)
    assert bad.wait(lambda es: any(e['event'] == 'close' for e in es)), bad.events
    before = len(good.messages('/odom'))
    assert good.wait(lambda _: len(good.messages('/odom')) >= before + 20)
    assert view.p.poll() is None
    late = Client(node_client, view.url, '--subscribe', '/odom')
    procs.append(late)
    assert late.wait(lambda _: len(late.messages('/odom')) >= 5)
    assert view.err.wait(lambda ls: any('Invalid message' in s for s in ls)
                         and any('protocol error' in s.lower() for s in ls)), view.err.lines
    assert all('\n' not in s and 'Traceback' not in s for s in view.err.lines)


def _absurd_bag(path: Path, n: int = 200) -> Path:
    """/odom and /joint_states; message 100 of each stamped sec 2**31 - 1, nanosec 2**32 - 1."""
    with BagWriter(path) as w:
        w.add_topic('/odom', 'nav_msgs/msg/Odometry')
        w.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        for i in range(n):
            odom, js = Odometry(), JointState()
            odom.header.frame_id, odom.pose.pose.orientation.w = 'odom', 1.0
            odom.pose.pose.position.x = float(i)
            js.name, js.position = ['left_wheel_joint', 'right_wheel_joint'], [0.1 * i, 0.0]
            for msg in (odom, js):
                if i == 100:
                    msg.header.stamp.sec, msg.header.stamp.nanosec = 2 ** 31 - 1, 2 ** 32 - 1
                else:
                    msg.header.stamp.sec = i
            log = 1_700_000_000 * NS + i * 20_000_000
            w.write('/odom', serialize_message(odom), log)
            w.write('/joint_states', serialize_message(js), log + 1)
    return path


@pytest.mark.slow
def test_one_absurd_stamp_does_not_stop_the_bag_player(
        node_client: Path, procs: List[Proc], tmp_path: Path) -> None:
    """Issue 26: the stamp that ended the player (struct.error, exit 0); the rest plays on."""
    view = View('--bag', str(_absurd_bag(tmp_path / 'absurd')), '--rate', '4')
    procs.append(view)
    client = Client(node_client, view.url, '--subscribe', '/tf', '--subscribe', '/odom_path',
                    '--subscribe', '/odom')
    procs.append(client)
    assert client.wait(lambda _: len(client.messages('/odom')) >= 200
                       or view.p.poll() is not None), view.err.lines
    assert view.p.poll() is None, view.err.lines  # it ended with exit 0
    assert len(client.messages('/odom')) == 200 and len(client.messages('/tf')) >= 100
    assert view.stop() == 0
    assert not any('Traceback' in s or 'struct.error' in s for s in view.err.lines), \
        view.err.lines


class _DyingPlayer:
    def run(self, stop: threading.Event) -> None:
        raise RuntimeError('broken\nreader')


class _Server:
    def stop(self) -> None:
        self.stopped = True


def test_a_player_thread_that_dies_is_an_error_exit_in_one_line(
        capsys: pytest.CaptureFixture) -> None:
    """Whatever ends the player's thread: exit 2, one line, no traceback (it was exit 0)."""
    from diffdrive_ros.tools import view

    server, gate = _Server(), _Server()
    with pytest.raises(SystemExit) as exited:
        view._play(_DyingPlayer(), server, gate)
    assert exited.value.code == 2 and server.stopped and gate.stopped
    assert capsys.readouterr().err.splitlines() == [
        r'view: error: the bag player stopped: RuntimeError: broken\nreader']


class _RacingPlayer:
    """Ctrl-C, then an SDK call that raced the server's ``stop()`` (as ``broadcast_time`` did)."""

    def run(self, stop: threading.Event) -> None:
        signal.raise_signal(signal.SIGINT)
        assert stop.wait(TIMEOUT)
        raise RuntimeError('Already mutably borrowed')


def test_an_error_of_the_player_after_ctrl_c_is_no_error_exit(
        capsys: pytest.CaptureFixture) -> None:
    """At Ctrl-C the player's last call could meet the server stopping: that was exit 2."""
    from diffdrive_ros.tools import view

    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        assert view._play(_RacingPlayer(), _Server(), _Server()) == 0
    finally:
        signal.signal(signal.SIGINT, previous)
    assert capsys.readouterr().err == ''


def _listening(port: int) -> List[str]:
    """Return the local addresses listening on ``port`` (from /proc/net/tcp and tcp6)."""
    found = []
    for name in ('tcp', 'tcp6'):
        path = Path('/proc/net') / name
        if not path.exists():
            continue
        for row in path.read_text().splitlines()[1:]:
            cols = row.split()
            addr, state = cols[1], cols[3]
            if state == '0A' and int(addr.rsplit(':', 1)[1], 16) == port:
                found.append(addr.rsplit(':', 1)[0])
    return found


@pytest.mark.slow
def test_only_loopback_by_default(procs: List[Proc]) -> None:
    """The default listens on 127.0.0.1 alone; another --host is said in a warning line."""
    view = View()
    procs.append(view)
    assert _listening(view.port) == ['0100007F']  # 127.0.0.1, little-endian hex
    assert not any('warning' in s for s in view.err.lines)
    wide = View('--host', '0.0.0.0')
    procs.append(wide)
    assert _listening(wide.port) == ['00000000']
    assert any(s.startswith('view: warning: listening on 0.0.0.0:') and 'anyone' in s
               for s in wide.err.lines)


@pytest.mark.parametrize('args, needle', [
    (['--port', '70000'], '--port 70000: must be 0..65535'),
    (['--rate', '0', '--bag', 'x'], '--rate 0.0: must be finite and > 0'),
    (['--rate', 'inf', '--bag', 'x'], '--rate inf: must be finite and > 0'),
    (['--rate', 'nan', '--bag', 'x'], '--rate nan: must be finite and > 0'),
    (['--rate', '1e300', '--bag', 'x'], '--rate 1e+300: must be finite and > 0, at most 100'),
    (['--bag', '/nonexistent/bag'], '/nonexistent/bag'),
    (['--params-file', '/nonexistent.yaml'], '/nonexistent.yaml: no such parameter file'),
    (['--nice', '20'], '--nice 20: must be 0..19'),
    (['--allow-origin', 'evil.example'], "--allow-origin 'evil.example': not an origin"),
    (['--allow-origin', 'https://x/page'], "--allow-origin 'https://x/page': not an origin"),
    (['--client-queue-mib', '0'], '--client-queue-mib 0.0: must be > 0'),
])
@pytest.mark.slow
def test_bad_arguments_are_one_line_and_exit_2(args: List[str], needle: str) -> None:
    """Each bad argument: one line naming it, exit 2."""
    done = subprocess.run(VIEW + args, capture_output=True, text=True, env=ros_env(),
                          timeout=120)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('view: error: ') and needle in lines[0]


def _niceness(pid: int) -> int:
    with open(f'/proc/{pid}/stat') as handle:
        return int(handle.read().rsplit(')', 1)[1].split()[16])


def test_the_view_yields_the_cpu_to_the_simulation(procs: List[Proc]) -> None:
    """By default the view runs 10 nicer than it was started, so the fleet wins a busy core."""
    view = View()
    procs.append(view)
    assert _niceness(view.p.pid) == min(_niceness(os.getpid()) + 10, 19)
    plain = View('--nice', '0')
    procs.append(plain)
    assert _niceness(plain.p.pid) == _niceness(os.getpid())


def _handshake(port: int, origin: Optional[str]) -> bytes:
    """Return the answer to an upgrade with ``Origin: origin`` (through serverInfo, or 403)."""
    lines = ['GET / HTTP/1.1', f'Host: 127.0.0.1:{port}', 'Upgrade: websocket',
             'Connection: Upgrade', 'Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==',
             'Sec-WebSocket-Version: 13', 'Sec-WebSocket-Protocol: foxglove.sdk.v1']
    lines += [f'Origin: {origin}'] if origin is not None else []
    with socket.create_connection(('127.0.0.1', port), timeout=TIMEOUT) as s:
        s.sendall(('\r\n'.join(lines) + '\r\n\r\n').encode())
        data = b''
        while not (data.startswith(b'HTTP/1.1 403') and data.endswith(b'\n')) \
                and b'serverInfo' not in data:
            got = s.recv(65536)
            if not got:
                break
            data += got
    return data


def test_a_web_page_of_another_origin_is_refused(procs: List[Proc]) -> None:
    """
    Any page open in a browser could read every topic: an Origin not allowed gets 403.

    Native clients (no Origin), Foxglove's web app and an origin given with ``--allow-origin``
    get the server; a refusal is one line naming the origin.
    """
    view = View('--allow-origin', 'http://localhost:5173')
    procs.append(view)
    for origin in (None, 'https://app.foxglove.dev', 'http://localhost:5173'):
        answer = _handshake(view.port, origin)
        assert answer.startswith(b'HTTP/1.1 101') and b'"op":"serverInfo"' in answer, origin
    assert _handshake(view.port, 'https://evil.example').startswith(b'HTTP/1.1 403 Forbidden')
    assert view.err.wait(lambda ls: any('refused' in s for s in ls))
    refused = [s for s in view.err.lines if 'refused' in s]
    assert len(refused) == 1 and "Origin 'https://evil.example' is not allowed" in refused[0]
    assert refused[0].startswith('view: ')


def test_the_client_offers_the_sdk_subprotocol(node_client: Path, procs: List[Proc]) -> None:
    """The SDK server speaks foxglove.sdk.v1 (the library's own name is refused with 400)."""
    view = View()
    procs.append(view)
    client = Client(node_client, view.url)
    procs.append(client)
    assert client.wait(lambda es: any(e['event'] == 'open' for e in es))
    assert client.events[0] == {'event': 'open', 'protocol': 'foxglove.sdk.v1'}


@pytest.mark.slow
@pytest.mark.parametrize('wait', [0.0, 2.0], ids=['at once', 'bridge running'])
def test_sigint_stops_the_view_even_when_started_with_sigint_ignored(wait: float) -> None:
    """``view &`` from a script inherits SIGINT ignored: Ctrl-C still stops it, exit 0."""
    p = subprocess.Popen(VIEW + ['--port', '0'], stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE, text=True, env=ros_env(),
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        err = Lines(p.stderr)
        assert err.wait(lambda ls: any('serving on ws://' in s for s in ls)), err.lines
        time.sleep(wait)
        p.send_signal(signal.SIGINT)
        assert p.wait(TIMEOUT) == 0, err.lines
        assert not any('Traceback' in s for s in err.lines), err.lines
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()


def _scan_bag(path: Path, size: int = 16 * 1024 * 1024) -> Path:
    """/scan of ``size`` bytes of ranges at 0 and 1 s (a 4,194,304-range LaserScan)."""
    from sensor_msgs.msg import LaserScan

    msg = LaserScan()
    msg.header.frame_id, msg.ranges = 'laser', [1.0] * (size // 4)
    data = serialize_message(msg)
    with BagWriter(path) as w:
        w.add_topic('/scan', 'sensor_msgs/msg/LaserScan')
        for i in range(2):
            w.write('/scan', data, 1_700_000_000 * NS + i * NS)
    return path


def _silent_client(port: int) -> socket.socket:
    """Connect over a raw WebSocket, subscribe to every channel, read a message and a half."""
    sock = socket.create_connection(('127.0.0.1', port), timeout=TIMEOUT)
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall(f'GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n'
                 f'Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: '
                 '13\r\nSec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n'.encode())
    buf = b''

    def take(n: int) -> bytes:
        nonlocal buf
        while len(buf) < n:
            chunk = sock.recv(65536)
            assert chunk, 'the view closed the connection'
            buf += chunk
        out, buf = buf[:n], buf[n:]
        return out

    while b'\r\n\r\n' not in buf:
        buf += sock.recv(65536)
    buf = buf.split(b'\r\n\r\n', 1)[1]
    while True:
        head = take(2)
        n = head[1] & 0x7F
        n = struct.unpack('>H', take(2))[0] if n == 126 else \
            struct.unpack('>Q', take(8))[0] if n == 127 else n
        data = take(n)
        if head[0] & 0x0F == 2 and data[:1] == b'\x01':
            take(len(buf) + 65536)  # the next message is on its way: from now on nothing is read
            return sock
        if head[0] & 0x0F == 1 and json.loads(data).get('op') == 'advertise':
            subs = [{'id': c['id'], 'channelId': c['id']} for c in json.loads(data)['channels']]
            body = json.dumps({'op': 'subscribe', 'subscriptions': subs}).encode()
            mask = os.urandom(4)
            sock.sendall(bytes([0x81, 0x80 | 126]) + struct.pack('>H', len(body)) + mask
                         + bytes(b ^ mask[i % 4] for i, b in enumerate(body)))


@pytest.mark.slow
def test_ctrl_c_stops_the_view_while_a_client_does_not_read(
        procs: List[Proc], tmp_path: Path) -> None:
    """
    A client that stopped reading 16 MB scans held the SDK's ``stop()``, and Ctrl-C, forever.

    Now the gate drains the SDK's clients whatever a client of the gate does, and the server
    gets at most ``STOP_S`` (then one line); exit 0 either way.
    """
    view = View('--bag', str(_scan_bag(tmp_path / 'scans')), '--loop')
    procs.append(view)
    sock = _silent_client(view.port)
    try:
        view.p.send_signal(signal.SIGINT)
        try:
            code = view.p.wait(TIMEOUT)
        except subprocess.TimeoutExpired:
            code = None
        # behind the gate the SDK's clients read at once, so it stops well within STOP_S;
        # without the gate the line 'did not stop within' says why the exit waited
        assert code == 0, (code, view.err.lines)
        assert not any('Traceback' in line for line in view.err.lines), view.err.lines
    finally:
        sock.close()
