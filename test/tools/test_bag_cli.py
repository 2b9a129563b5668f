"""bag_cli: one-line errors with exit 2, one-line bag warnings, the Jazzy main() shape."""

import warnings

from diffdrive_ros.bag.reader import BagWarning
from diffdrive_ros.tools import bag_cli
import pytest


def test_fail_prints_one_line_and_exits_2(capsys: pytest.CaptureFixture) -> None:
    """A message with newlines (a YAML error text) still prints as one line."""
    with pytest.raises(SystemExit) as exc:
        bag_cli.fail('tool', 'bad.yaml: not YAML\n  in "<unicode string>", line 1')
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err == 'tool: error: bad.yaml: not YAML in "<unicode string>", line 1\n'


def test_bag_warnings_one_line_each_once_and_only_on_success(
        capsys: pytest.CaptureFixture) -> None:
    """Bag warnings print as ``prog: warning: text`` once each; a failing body prints none."""
    with bag_cli.bag_warnings('tool'):
        warnings.warn('a.mcap: damaged chunk', BagWarning)
        warnings.warn('a.mcap: damaged chunk', BagWarning)
    assert capsys.readouterr().err == 'tool: warning: a.mcap: damaged chunk\n'
    with pytest.raises(ValueError):
        with bag_cli.bag_warnings('tool'):
            warnings.warn('b.mcap: not closed', BagWarning)
            raise ValueError('boom')
    assert capsys.readouterr().err == ''


@pytest.mark.ros
def test_ros_node_ends_quietly_when_a_signal_shut_rclpy_down() -> None:
    """
    A signal shutting rclpy down under the executor raises RCLError: the body ends quietly.

    Seen once in the demo's record, which then exited 1 with a traceback. With rclpy still up,
    a RuntimeError is a real error and is raised.
    """
    import rclpy

    with bag_cli.ros_node('tool', 'quiet'):
        rclpy.shutdown()
        raise RuntimeError('failed to initialize wait set: the given context is not valid')
    with pytest.raises(RuntimeError, match='real'):
        with bag_cli.ros_node('tool', 'loud'):
            raise RuntimeError('real')
