"""The ROS-free half of the command intake (diffdrive_ros.messages.commands)."""

import struct

from diffdrive_ros.bag import cdr
from diffdrive_ros.core.units import NS_PER_S
from diffdrive_ros.messages.commands import (
    command_refusal, decode_commands, ProblemReport, record_problem, stamp_problem)
import numpy as np

T = 100 * NS_PER_S


def _twist(v: float, omega: float, big: bool = False, y: float = 0.0) -> bytes:
    order = '>' if big else '<'
    head = b'\x00\x00\x00\x00' if big else b'\x00\x01\x00\x00'
    return head + struct.pack(order + '6d', v, y, 0.0, 0.0, 0.0, omega)


def _stamped(v: float, stamp_ns: int) -> bytes:
    sec, nsec = divmod(stamp_ns, NS_PER_S)
    return (b'\x00\x01\x00\x00' + struct.pack('<iII', sec, nsec, 1) + b'\x00' + bytes(3)
            + struct.pack('<6d', v, 0.0, 0.0, 0.0, 0.0, 0.0))


def test_a_batch_of_robots_is_decoded_record_by_record() -> None:
    """One bad record makes one unusable command; both byte orders are read."""
    records = [_twist(0.5, 0.1), b'\x00\x01', _twist(-0.25, 2.0, big=True),
               _twist(0.5, 0.0, y=float('nan'))]
    cmds = decode_commands(records, [0, 1, 2, 3], [T, T, T, T], stamped=False)
    assert cmds.usable.tolist() == [True, False, True, False]
    assert cmds.status.tolist() == [cdr.DECODED, cdr.NO_HEADER, cdr.DECODED, cdr.DECODED]
    assert cmds.v[[0, 2]].tolist() == [0.5, -0.25] and cmds.omega[[0, 2]].tolist() == [0.1, 2.0]
    assert cmds.times_ns.tolist() == [T] * 4 and not cmds.replaced.any()
    assert cmds.sizes.tolist() == [52, 2, 52, 52]


def test_stamps_follow_the_one_policy() -> None:
    """A believed stamp is the time; an hour ahead falls back to the receive time, flagged."""
    cmds = decode_commands([_stamped(0.1, T - NS_PER_S // 2), _stamped(0.1, T + 3600 * NS_PER_S),
                            _stamped(0.1, 0)], [0, 0, 1], [T, T, T], stamped=True)
    assert cmds.times_ns.tolist() == [T - NS_PER_S // 2, T, T]
    assert cmds.replaced.tolist() == [False, True, False]
    assert stamp_problem(int(cmds.stamp_ns[1]), T) == (
        'ahead of', 'header.stamp 3600 s ahead of the node clock (more than 1 s)')


def test_problem_words() -> None:
    """Each refusal says what is wrong in the words both nodes log."""
    assert record_problem(cdr.NO_HEADER, -1, 2, False) \
        == 'a 2-byte record is not CDR (no encapsulation header)'
    assert record_problem(cdr.ENCAPSULATION, 0x03, 52, False) \
        == 'encapsulation PL_CDR_LE is not plain CDR (CDR_LE or CDR_BE)'
    assert record_problem(cdr.TOO_SHORT, 1, 30, True) \
        == 'a 30-byte record is too short for a TwistStamped'
    assert command_refusal([1e308, 0, 0], [0, 0, 0]) \
        == 'linear.x=1e+308 is beyond the bound of 10000'
    assert command_refusal([0.0, np.nan, 0], [0, 0, 0.0]).startswith('non-finite field (')


def test_a_report_comes_at_once_then_at_most_once_per_window() -> None:
    """Problems noted within the window are kept and named in the next report, sorted."""
    report = ProblemReport('cmd_vel dropped: ', '; keeping the last good command', every_s=5.0)
    assert report.line(0.0) is None  # nothing noted
    report.add('2', 'a 2-byte record is not CDR', 'r1')
    report.add('2', 'a 3-byte record is not CDR', 'r0')
    assert report.line(10.0) == ('cmd_vel dropped: a 2-byte record is not CDR for r0, r1; '
                                 'keeping the last good command')
    report.add('x', 'linear.x=1e+308 is beyond the bound of 10000', 'r2')
    assert report.line(12.0) is None  # within 5 s of the last report: kept for later
    report.add('2', 'a 2-byte record is not CDR', 'r0')
    assert report.line(15.0) == ('cmd_vel dropped: linear.x=1e+308 is beyond the bound of '
                                 '10000 for r2; a 2-byte record is not CDR for r0; keeping '
                                 'the last good command')
    report.add('x', 'non-finite field (linear.x=nan)', '')  # base_node's one robot: unnamed
    assert report.line(30.0) == 'cmd_vel dropped: non-finite field (linear.x=nan); keeping ' \
        'the last good command'


def test_a_flush_reports_what_the_window_still_holds() -> None:
    """Within every_s of a report nothing is due, but a flush (the node stops) says it."""
    report = ProblemReport('scan refused: ', '; stopped')
    report.add('k', 'bad angles', 'r1')
    assert report.line(0.0) == 'scan refused: bad angles for r1; stopped'
    report.add('k', 'bad angles', 'r2')
    assert report.line(1.0) is None
    assert report.line(1.0, flush=True) == 'scan refused: bad angles for r2; stopped'
    assert report.line(2.0, flush=True) is None
