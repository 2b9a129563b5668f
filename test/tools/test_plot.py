"""``plot BAG``: figures from bags written with the package's writer, and from ``replay``."""

import math
from pathlib import Path
import subprocess
import sys

from diffdrive_ros.bag.writer import BagWriter
from diffdrive_ros.tools import plot
from geometry_msgs.msg import PoseStamped, Twist
from helpers import ros_env
import matplotlib.image
from nav_msgs.msg import Odometry, Path as PathMsg
import numpy as np
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'
RATE = 50.0
SPEED = 0.2
OFFSET = 0.1


def _yaw_quaternion(msg: object, yaw: float) -> None:
    msg.z = math.sin(yaw / 2.0)
    msg.w = math.cos(yaw / 2.0)


def _odom(x: float, y: float, yaw: float, v: float, omega: float) -> Odometry:
    m = Odometry()
    m.header.frame_id = 'odom'
    m.child_frame_id = 'base_link'
    m.pose.pose.position.x = x
    m.pose.pose.position.y = y
    _yaw_quaternion(m.pose.pose.orientation, yaw)
    m.twist.twist.linear.x = v
    m.twist.twist.angular.z = omega
    return m


def write_bag(path: Path, *, odom: bool = True, reference: bool = True, seconds: float = 4.0,
              omega: float = 0.0) -> Path:
    """
    Write a straight-line run: reference along +x, odometry 0.1 m to its left, at 0.2 m/s.

    Cross-track error is +0.1 m at every pose and the heading error 0, by construction.
    """
    n = int(seconds * RATE)
    t_ns = (np.arange(n) * 1e9 / RATE).astype(np.int64) + 1_000_000_000
    with BagWriter(path) as w:
        w.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist')
        w.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        if odom:
            w.add_topic('/odom', 'nav_msgs/msg/Odometry')
            w.add_topic('/ground_truth', 'nav_msgs/msg/Odometry')
        if reference:
            w.add_topic('/reference_path', 'nav_msgs/msg/Path')
            w.add_topic('/reference_pose', 'geometry_msgs/msg/PoseStamped')
            ref = PathMsg()
            ref.header.frame_id = 'odom'
            for x in np.linspace(-1.0, 2.0, 31):
                p = PoseStamped()
                p.pose.position.x = float(x)
                _yaw_quaternion(p.pose.orientation, 0.0)
                ref.poses.append(p)
            w.write('/reference_path', serialize_message(ref), int(t_ns[0]))
        for k, t in enumerate(t_ns):
            x = SPEED * k / RATE
            cmd = Twist()
            cmd.linear.x = SPEED
            cmd.angular.z = omega
            w.write('/cmd_vel', serialize_message(cmd), int(t))
            js = JointState()
            js.name = ['left_wheel_joint', 'right_wheel_joint']
            js.position = [x / 0.05, x / 0.05]
            js.velocity = [SPEED / 0.05, SPEED / 0.05 + 0.5]
            w.write('/joint_states', serialize_message(js), int(t))
            if odom:
                w.write('/odom', serialize_message(_odom(x, OFFSET, 0.0, SPEED, 0.0)), int(t))
                w.write('/ground_truth',
                        serialize_message(_odom(1.03 * x, OFFSET, 0.0, SPEED, 0.0)), int(t))
            if reference:
                rp = PoseStamped()
                rp.pose.position.x = x
                _yaw_quaternion(rp.pose.orientation, 0.0)
                w.write('/reference_pose', serialize_message(rp), int(t))
    return path


def assert_png(path: Path) -> None:
    """Check the file is a real PNG: signature, decodable, non-trivial size, not blank."""
    assert path.is_file(), path
    assert path.read_bytes()[:8] == PNG_SIGNATURE
    assert path.stat().st_size > 10_000
    image = matplotlib.image.imread(str(path))
    assert image.ndim == 3 and image.shape[0] > 300 and image.shape[1] > 300
    assert float(np.std(image[..., :3])) > 0.02


def run_plot(*args: str) -> subprocess.CompletedProcess:
    """Run the installed ``plot`` console script."""
    exe = Path(sys.executable).parent / 'plot'
    return subprocess.run([str(exe), *args], capture_output=True, text=True, env=ros_env(),
                          timeout=120)


def plot_main(capsys: pytest.CaptureFixture, *args: str) -> subprocess.CompletedProcess:
    """
    Run ``plot``'s ``main`` in process (what the console script runs, without its start-up).

    The console script itself is run by the tests above and below that check its output.
    """
    code = plot.main(list(args))
    out, err = capsys.readouterr()
    return subprocess.CompletedProcess(['plot', *args], code, out, err)


def replay_main(*args: str) -> int:
    """Run ``replay``'s ``main`` in process (its console script: test/tools/test_replay.py)."""
    from diffdrive_ros.tools import replay

    return replay.main(list(args))


@pytest.mark.slow
def test_full_bag_gives_both_figures_and_the_hand_computed_error(tmp_path: Path) -> None:
    """Odometry 0.1 m left of a straight reference: cross-track RMS and max 0.1000 m."""
    bag = write_bag(tmp_path / 'run')
    out = tmp_path / 'figs'
    result = run_plot(str(bag), '-o', str(out))
    assert result.returncode == 0, result.stderr
    assert 'cross-track    RMS 0.1000 m, max 0.1000 m' in result.stdout
    assert 'heading        RMS 0.00 deg' in result.stdout
    assert_png(out / 'trajectory.png')
    assert_png(out / 'tracking.png')


def test_series_holds_every_topic_and_the_metrics(tmp_path: Path) -> None:
    """The arrays: counts, the other odometry topic, commands and wheels; final error 0.1 m."""
    series = plot.load(str(write_bag(tmp_path / 'run')))
    n = int(4.0 * RATE)
    assert series.counts['odom'] == n and series.counts['cmd_vel'] == n
    assert series.counts['reference_path'] == 1
    assert list(series.others) == ['ground_truth']
    np.testing.assert_allclose(series.cmd[:, 0], SPEED)
    np.testing.assert_allclose(series.wheel_speeds[0], [SPEED / 0.05, SPEED / 0.05 + 0.5])
    m = plot.metrics(series)
    assert m.rms_cross_track == pytest.approx(OFFSET)
    assert m.max_cross_track == pytest.approx(OFFSET)
    # reference_pose is time-matched: the last odometry pose is exactly 0.1 m to its left.
    assert m.final_reference == 'reference_pose'
    assert m.final_position_error == pytest.approx(OFFSET)
    truth = plot.metrics(series, series.others['ground_truth'])
    assert truth.rms_cross_track == pytest.approx(OFFSET)


def test_decoded_messages_give_what_the_bulk_reader_gives(tmp_path: Path) -> None:
    """series_from_messages (rclpy objects, as fleet_demo passes them) equals load (numpy)."""
    from diffdrive_ros.bag.reader import BagReader

    bag = write_bag(tmp_path / 'run', omega=0.3)
    with BagReader(bag) as reader:
        rows = [(m.topic, m.type, m.log_time_ns, reader.decode(m)) for m in reader.messages()]
    by_objects = plot.series_from_messages(rows, source=str(bag))
    bulk = plot.load(str(bag))
    assert by_objects.counts == bulk.counts and list(bulk.others) == ['ground_truth']
    for a, b in ((by_objects.odom, bulk.odom), (by_objects.reference, bulk.reference),
                 (by_objects.others['ground_truth'], bulk.others['ground_truth'])):
        for k in ('t', 'pose', 'v', 'omega'):
            np.testing.assert_allclose(getattr(a, k), getattr(b, k), rtol=0, atol=1e-15)
    for k in ('path', 'path_yaw', 'cmd_t', 'cmd', 'wheel_t', 'wheel_speeds'):
        np.testing.assert_array_equal(getattr(by_objects, k), getattr(bulk, k))
    assert by_objects.wheel_efforts is None and bulk.wheel_efforts is None


def test_a_topic_the_figures_do_not_draw_is_not_decoded(tmp_path: Path) -> None:
    """A ``joint_states`` of a type not installed here is not read: the odometry still plots."""
    bag = tmp_path / 'custom'
    with BagWriter(bag) as w:
        w.add_topic('/odom', 'nav_msgs/msg/Odometry')
        w.add_topic('/joint_states', 'vendor_msgs/msg/Wheels', definition='float64 left\n',
                    type_hash='RIHS01_' + '0' * 64)
        for k in range(5):
            t = 1_000_000_000 + k * 20_000_000
            w.write('/odom', serialize_message(_odom(0.01 * k, 0.0, 0.0, 0.5, 0.0)), t)
            w.write('/joint_states', b'\x00\x01\x00\x00' + bytes(8), t)
    series = plot.load(str(bag))
    assert series.odom.t.size == 5 and series.wheel_t is None
    assert 'joint_states' not in series.counts


def test_ground_truth_as_the_odometry_topic(tmp_path: Path) -> None:
    """--topic chooses the judged track; the bag's /odom then becomes the comparison."""
    series = plot.load(str(write_bag(tmp_path / 'run')), 'ground_truth')
    assert series.odom_topic == 'ground_truth' and list(series.others) == ['odom']
    assert series.odom.pose[-1, 0] == pytest.approx(1.03 * SPEED * (4.0 * RATE - 1) / RATE)


@pytest.mark.slow
def test_bag_without_reference_path(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """No reference_path: both figures still drawn (no error panels), exit 0."""
    bag = write_bag(tmp_path / 'noref', reference=False)
    result = plot_main(capsys, str(bag), '-o', str(tmp_path / 'figs'))
    assert result.returncode == 0, result.stderr
    assert 'no reference_path' in result.stdout
    assert_png(tmp_path / 'figs' / 'trajectory.png')
    assert_png(tmp_path / 'figs' / 'tracking.png')
    assert plot.metrics(plot.load(str(bag))) is None


@pytest.mark.slow
def test_default_output_is_the_bag_directory(tmp_path: Path,
                                             capsys: pytest.CaptureFixture) -> None:
    """Without -o the figures land in the bag directory."""
    bag = write_bag(tmp_path / 'run', seconds=1.0)
    result = plot_main(capsys, str(bag))
    assert result.returncode == 0, result.stderr
    assert_png(bag / 'trajectory.png')


def test_bag_with_no_odometry_topic_is_one_clear_line(tmp_path: Path) -> None:
    """Exit 2, one line naming the file and listing the topics it has, no traceback."""
    bag = write_bag(tmp_path / 'cmds', odom=False, reference=False, seconds=1.0)
    result = run_plot(str(bag), '-o', str(tmp_path / 'figs'))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert str(bag) in lines[0] and "'/odom'" in lines[0]
    assert '/cmd_vel (geometry_msgs/msg/Twist)' in lines[0]
    assert '/joint_states (sensor_msgs/msg/JointState)' in lines[0]
    assert 'Traceback' not in result.stderr
    assert not (tmp_path / 'figs').exists()


@pytest.mark.slow
def test_wrong_topic_and_missing_bag_are_one_line_errors(tmp_path: Path) -> None:
    """--topic naming an absent topic, or a bag that does not exist: exit 2, one line."""
    bag = write_bag(tmp_path / 'run', seconds=1.0)
    result = run_plot(str(bag), '--topic', 'odometry/filtered')
    assert result.returncode == 2 and "'/odometry/filtered'" in result.stderr
    assert '/odom (nav_msgs/msg/Odometry)' in result.stderr
    result = run_plot(str(tmp_path / 'nope'))
    assert result.returncode == 2
    assert len(result.stderr.strip().splitlines()) == 1 and 'nope' in result.stderr
    assert 'Traceback' not in result.stderr


@pytest.mark.slow
def test_bag_from_replay(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """
    ``replay`` output (odom, joint_states, the input cmd_vel; no reference) plots.

    The commands are v = 0.2 m/s, omega = 0.5 rad/s for 4 s from rest at the origin; the
    odometry plot reads must lie on that circle (radius v / omega = 0.4 m, centre (0, 0.4));
    the default base has no acceleration limits, and trapezoidal odometry's chord error at
    50 Hz is far below the 1 mm tolerance.
    """
    commands = write_bag(tmp_path / 'cmds', odom=False, reference=False, omega=0.5)
    replayed = tmp_path / 'replayed'
    assert replay_main(str(commands), '-o', str(replayed), '-q') == 0
    result = plot_main(capsys, str(replayed), '-o', str(tmp_path / 'figs'))
    assert result.returncode == 0, result.stderr
    assert_png(tmp_path / 'figs' / 'trajectory.png')
    assert_png(tmp_path / 'figs' / 'tracking.png')
    series = plot.load(str(replayed))
    assert series.cmd is not None and series.wheel_speeds is not None
    assert series.wheel_efforts is None  # the kinematic model has no torques to draw
    radius = np.hypot(series.odom.pose[:, 0], series.odom.pose[:, 1] - SPEED / 0.5)
    np.testing.assert_allclose(radius, SPEED / 0.5, atol=1e-3)
    # It went round: at least 0.5 rad/s for the 4 s of commands.
    assert np.ptp(np.unwrap(series.odom.pose[:, 2])) >= 0.5 * 3.98 - 1e-6


@pytest.mark.slow
def test_dynamic_replay_draws_the_wheel_torques(tmp_path: Path) -> None:
    """A replay with ``model: dynamic`` carries JointState effort; plot reads and draws it."""
    commands = write_bag(tmp_path / 'cmds', odom=False, reference=False, omega=0.5)
    replayed = tmp_path / 'replayed'
    assert replay_main(str(commands), '-o', str(replayed), '-q', '-p', 'model:=dynamic',
                       '-p', 'max_wheel_torque:=0.5') == 0
    series = plot.load(str(replayed))
    assert series.wheel_efforts is not None
    # the step from rest saturates a wheel at the torque limit, then the torques fall back
    assert np.nanmax(np.abs(series.wheel_efforts)) == pytest.approx(0.5)
    assert abs(series.wheel_efforts[-1]).max() < 0.5
    plot.write_figures(series, tmp_path / 'figs')
    assert_png(tmp_path / 'figs' / 'tracking.png')


def _pixels_of(image: np.ndarray, color: str, tolerance: float = 0.06) -> int:
    """Count the pixels of a colour (matplotlib name), each channel within ``tolerance``."""
    import matplotlib.colors

    rgb = np.array(matplotlib.colors.to_rgb(color))
    return int(np.all(np.abs(image[..., :3] - rgb) <= tolerance, axis=-1).sum())


def test_a_track_that_coincides_with_the_primary_one_still_shows(tmp_path: Path) -> None:
    """
    Ground truth equal to the odometry (a replay without noise): both colours are seen.

    The primary track is drawn first, the others on top of it, thinner and dashed; before,
    the primary covered the others, and only the legend showed the ground truth's colour.
    """
    t = np.linspace(0.0, 6.0, 301)
    pose = np.stack([0.4 * np.sin(0.5 * t), 0.4 - 0.4 * np.cos(0.5 * t), 0.5 * t], axis=-1)
    track = plot.Track(t, pose, np.full_like(t, SPEED), np.full_like(t, 0.5))
    series = plot.Series('replayed', 'odom', track, {'ground_truth': track})
    image = matplotlib.image.imread(str(plot.plot_trajectory(series, tmp_path / 't.png')))
    primary = _pixels_of(image, plot.PRIMARY_COLOR)
    other = _pixels_of(image, plot.OTHER_COLORS[0])
    assert primary > 500, primary
    assert other > 0.2 * primary, (other, primary)


@pytest.mark.slow
def test_a_message_that_does_not_deserialize_is_skipped_and_counted(tmp_path: Path) -> None:
    """
    A JointState whose name count says 2^31 - 1: skipped and counted, the rest plotted.

    rosidl's C type support prints ``sequence size exceeds remaining buffer`` on stderr for
    it; plot holds that line back, as it states the loss itself.
    """
    bag = tmp_path / 'bad'
    good = serialize_message(JointState(name=['a'], position=[1.0]))
    broken = bytearray(good)
    at = broken.find(b'\x01\x00\x00\x00\x02\x00\x00\x00a\x00')
    broken[at:at + 4] = (2 ** 31 - 1).to_bytes(4, 'little')
    with BagWriter(bag) as w:
        w.add_topic('/odom', 'nav_msgs/msg/Odometry')
        w.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        for k in range(20):
            t = 1_000_000_000 + k * 20_000_000
            w.write('/odom', serialize_message(_odom(0.01 * k, 0.0, 0.0, 0.5, 0.0)), t)
            w.write('/joint_states', bytes(broken) if k == 7 else good, t)
    result = run_plot(str(bag), '--no-figures')
    assert result.returncode == 0, result.stderr
    assert result.stderr == (f'plot: warning: {bag}: 1 messages on /joint_states do not '
                             'deserialize; skipped\n')
    assert '/odom: 20 messages' in result.stdout
    assert not any(bag.glob('*.png'))
