"""Replay's timeline (replay/timeline.py): the ticks run until the base is at rest again."""

from pathlib import Path

import numpy as np
import pytest
from replay_helpers import final_pose, odometry, run_replay, twist_bag


def test_the_ticks_wait_for_delayed_commands(tmp_path: Path,
                                             capsys: pytest.CaptureFixture) -> None:
    """
    Commands v = 1 m/s at 10 Hz from 0 to 9.9 s, timeout 0.505 s, delay 1 s: 10.42 m.

    Each command takes effect 1 s after its time: the base moves on the ticks from 1.00 s (the
    first command, held over the tick before) to 11.40 s (the last one's age is then 0.5 s),
    521 ticks of 0.02 s; the ticks must run past the bag's end at 9.9 s to see it stop.
    With linear_gain 0.5 the same ticks give half the distance.
    """
    times = np.arange(0, 100) * 0.1
    bag = twist_bag(tmp_path / 'in', times, np.ones(100), np.zeros(100))
    code, _, err = run_replay([str(bag), '-o', str(tmp_path / 'late'), '-p',
                               'cmd_vel_timeout:=0.505', '-p', 'cmd_vel_delay:=1.0'], capsys)
    assert code == 0, err
    assert final_pose(tmp_path / 'late')[0] == pytest.approx(521 * 0.02, abs=1e-9)
    odom = odometry(tmp_path / 'late')
    assert odom['v'][-1] == 0.0 and odom['x'][odom['v'] == 0.0][0] == 0.0
    code, _, err = run_replay([str(bag), '-o', str(tmp_path / 'half'), '-p',
                               'cmd_vel_timeout:=0.505', '-p', 'cmd_vel_delay:=1.0', '-p',
                               'linear_gain:=0.5'], capsys)
    assert code == 0, err
    assert final_pose(tmp_path / 'half')[0] == pytest.approx(0.5 * 521 * 0.02, abs=1e-9)
