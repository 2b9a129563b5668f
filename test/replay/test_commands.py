"""
Tests of the command intake of replay: one notes path and one stamp policy for one robot and N.

Regression (issue 16, point 2): fleet replay dropped absurd commands and wild stamps without a
word, while single replay warned. And replay now times stamped commands with the nodes' own
policy, :func:`diffdrive_ros.core.stamps.command_times`: a stamp far from its receive time
falls back to the receive time (it was dropped), and no command is later than its receipt.
"""

from pathlib import Path
from typing import List

from diffdrive_ros.bag.cdr import FixedLayout
from diffdrive_ros.bag.writer import BagWriter
import numpy as np
import pytest
from replay_helpers import NS, odometry, run_replay, START_NS, twist_bag

STAMPED = FixedLayout('geometry_msgs/msg/TwistStamped', {'header': {'frame_id': 'base_link'}})


def stamped_fleet_bag(path: Path, v2: np.ndarray, stamps2: np.ndarray) -> Path:
    """robot1 and robot2, 100 TwistStamped each at 50 Hz; robot2's velocities and stamps given."""
    log = START_NS + np.arange(100, dtype=np.int64) * 20_000_000
    with BagWriter(path) as writer:
        for name, v, stamps in (('robot1', np.full(100, 0.5), log), ('robot2', v2, stamps2)):
            topic = f'/{name}/cmd_vel'
            writer.add_topic(topic, 'geometry_msgs/msg/TwistStamped')
            writer.write_many(topic, STAMPED.encode_many(100, {
                'header.stamp.sec': stamps // NS, 'header.stamp.nanosec': stamps % NS,
                'twist.linear.x': v}), log)
    return path


def warnings_of(err: str) -> List[str]:
    """Return the warning lines of replay's stderr."""
    return [line for line in err.splitlines() if line.startswith('replay: warning: ')]


def test_fleet_warns_about_dropped_and_retimed_commands_naming_the_robot(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """robot2's 1e308 command and its wild stamp are reported as single replay reports them."""
    log = START_NS + np.arange(100, dtype=np.int64) * 20_000_000
    v2 = np.full(100, 0.5)
    v2[50] = 1e308
    stamps2 = log.copy()
    stamps2[70] += (1 << 17) * NS  # bit 17 of sec: 36 h ahead
    bag = stamped_fleet_bag(tmp_path / 'in', v2, stamps2)
    code, out, err = run_replay([str(bag), '-o', str(tmp_path / 'fleet'), '--topic',
                                 '/robot*/cmd_vel'], capsys)
    assert code == 0, err
    lines = warnings_of(err)
    assert len(lines) == 2, err
    assert "topic '/robot2/cmd_vel': 1 commands dropped as the node drops them" in lines[0]
    assert 'linear.x=1e+308 is beyond the bound' in lines[0]
    assert "topic '/robot2/cmd_vel': 1 commands take their receive time" in lines[1]
    assert 'robot1' not in err
    # the same lines as one robot replayed alone
    code, _, alone = run_replay([str(bag), '-o', str(tmp_path / 'alone'), '--topic',
                                 '/robot2/cmd_vel'], capsys)
    assert code == 0 and warnings_of(alone) == lines


def test_a_wild_stamp_takes_its_receive_time(tmp_path: Path,
                                             capsys: pytest.CaptureFixture) -> None:
    """
    A stamp 36 h from its receive time falls back to the receive time: obeyed then, with a note.

    The stamps are 1000 s behind the receive times (sim time recorded with wall-clock receive
    times); the wild command is the only one of 1.0 m/s, received at 5 s, so the base speeds up
    there and only there.
    """
    n = 500
    times = np.arange(n) * 0.02
    log = START_NS + np.round(times * NS).astype(np.int64)
    stamps = log - 1000 * NS
    stamps[250] += (1 << 17) * NS
    v = np.full(n, 0.5)
    v[250] = 1.0
    bag = twist_bag(tmp_path / 'in', times, v, np.zeros(n), stamped=True, stamps=stamps)
    code, out, err = run_replay([str(bag), '-o', str(tmp_path / 'out')], capsys)
    assert code == 0, err
    assert '1 commands take their receive time: their header.stamp is further from it' in err
    assert 'replayed 500 commands' in out
    odom = odometry(tmp_path / 'out')
    fast = odom['stamp'][np.isclose(odom['v'], 1.0)] - (START_NS - 1000 * NS)
    assert fast.tolist() == [250 * 20_000_000]
    assert len(odom['stamp']) < n + 100


def test_no_command_is_later_than_its_receipt(tmp_path: Path,
                                              capsys: pytest.CaptureFixture) -> None:
    """
    A stop stamped 0.5 s after it was received stops the base when received, as a node would.

    Commands of 0.5 m/s for 2 s (stamped with their receive times), then a stop received at
    2.0 s but stamped 2.5 s: the base stops at 2.0 s (x = 1.0 m, to a tick). Obeying the stamp
    ran the base until the 0.5 s timeout of the last 0.5 m/s command, 2.4 s (x = 1.2 m).
    """
    times = np.arange(21) * 0.1
    v = np.full(21, 0.5)
    v[20] = 0.0
    log = START_NS + np.round(times * NS).astype(np.int64)
    stamps = log.copy()
    stamps[20] += NS // 2
    bag = twist_bag(tmp_path / 'in', times, v, np.zeros(21), stamped=True, stamps=stamps)
    code, out, err = run_replay([str(bag), '-o', str(tmp_path / 'out')], capsys)
    assert code == 0, err
    odom = odometry(tmp_path / 'out')
    assert odom['x'][-1] == pytest.approx(1.0, abs=0.02)  # a tick (20 ms) of 0.5 m/s


@pytest.mark.slow
def test_sim_time_at_half_rate_recorded_with_wall_clock_receive_times(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """
    A sim-time stream played at half speed and recorded on the wall clock replays as its stamps.

    The receive times run twice as fast as the stamps (``play --rate 0.5``), 1000 s apart:
    moved onto the commands' clock by offset and rate, no stamp is ahead of its receipt, and the
    result equals that of the same stamps received on their own clock.
    """
    n = 300
    sim = np.arange(n) * 0.1
    v = np.where((sim % 6) < 3, 0.4, 0.0)
    w = np.where((sim % 4) < 2, 0.3, -0.2)
    stamps = START_NS + np.round(sim * NS).astype(np.int64)
    own = twist_bag(tmp_path / 'own', sim, v, w, stamped=True, stamps=stamps)
    wall = twist_bag(tmp_path / 'wall', 1000 + 2 * sim, v, w, stamped=True, stamps=stamps)
    for bag in (own, wall):
        code, _, err = run_replay([str(bag), '-o', str(tmp_path / f'{bag.name}_out')], capsys)
        assert code == 0 and 'warning' not in err, err
    a, b = odometry(tmp_path / 'own_out'), odometry(tmp_path / 'wall_out')
    np.testing.assert_array_equal(a['stamp'], b['stamp'])
    for key in ('x', 'y', 'yaw', 'v', 'omega'):
        np.testing.assert_array_equal(a[key], b[key])


def test_delivery_jitter_does_not_move_commands_before_their_stamps(tmp_path: Path) -> None:
    """
    A bag recorded from a live node: sim-time stamps, wall receive times 1-6 ms after them.

    Every command keeps its stamp. Mapping the receive times by the median offset put half of
    them before their stamps, and the never-later-than-receipt rule then took those commands
    up to a tick early: replay of such a bag missed the live run by 17 mm (seen in make test).
    """
    from diffdrive_ros.bag.reader import BagReader
    from diffdrive_ros.replay.commands import find_command_topic, read_commands

    rng = np.random.default_rng(4)
    n = 500
    stamps = 5 * NS + np.arange(n, dtype=np.int64) * 20_000_000  # sim time from 5 s
    latency = rng.uniform(1e6, 6e6, n).astype(np.int64)
    receipt = (stamps - 5 * NS + latency) * 1e-9  # s after START_NS: the wall clock
    bag = twist_bag(tmp_path / 'in', receipt, np.full(n, 0.5), np.zeros(n), stamped=True,
                    stamps=stamps)
    with BagReader(bag) as reader:
        cmds = read_commands(reader, find_command_topic(reader, 'cmd_vel'))
    assert not cmds.notes
    np.testing.assert_array_equal(cmds.time_ns, stamps)


@pytest.mark.parametrize('stamped', [False, True])
def test_a_command_received_before_a_backwards_clock_jump_never_drives(
        tmp_path: Path, capsys: pytest.CaptureFixture, stamped: bool) -> None:
    """
    A bag recorded on sim time over a jump back of 52 s: the pre-jump commands never drive.

    v = 1 for 1 s received at 52-53 s, then the clock jumps back and v = 0.3 for 1 s is received
    at 0-1 s (file order). Before the fix replay sorted both onto one timeline and the pre-jump
    commands drove 1.5 m from 52 s: x = 1.97 m instead of 0.45 m (0.3 m/s for 1 s and the
    0.5 s timeout). Now they are dropped with a note, as the nodes drop a command received
    before a backwards jump.
    """
    times = np.concatenate([52.0 + np.arange(51) * 0.02, np.arange(51) * 0.02])
    v = np.concatenate([np.full(51, 1.0), np.full(51, 0.3)])
    log = START_NS + np.round(times * NS).astype(np.int64)
    msgtype = 'geometry_msgs/msg/TwistStamped' if stamped else 'geometry_msgs/msg/Twist'
    layout = STAMPED if stamped else FixedLayout(msgtype)
    pre = 'twist.' if stamped else ''
    columns = {pre + 'linear.x': v, 'header.stamp.sec': log // NS,
               'header.stamp.nanosec': log % NS}
    records = layout.encode_many(102, {k: c for k, c in columns.items()
                                       if stamped or k.startswith('linear')})
    bag = tmp_path / 'in'
    with BagWriter(bag) as writer:  # one by one: file order is the order received
        writer.add_topic('/cmd_vel', msgtype)
        for k in range(102):
            writer.write('/cmd_vel', bytes(records[k]), int(log[k]))
    code, out, err = run_replay([str(bag), '-o', str(tmp_path / 'out')], capsys)
    assert code == 0, err
    lines = warnings_of(err)
    assert len(lines) == 1, err
    assert 'the receive times jump back by 53.000 s' in lines[0]
    assert 'the 51 commands received before it are dropped' in lines[0]
    odom = odometry(tmp_path / 'out')
    assert odom['x'][-1] == pytest.approx(0.3 * 1.5, abs=0.01)  # 1 s and the 0.5 s timeout
    assert odom['v'].max() == pytest.approx(0.3)
    # the timeline ends after the commands after the jump, not at the times before it (before:
    # 2701 ticks, to 54 s, the robot at rest where the live one drove at 1 m/s before the jump)
    assert (odom['stamp'][-1] - START_NS) / NS < 3.0
