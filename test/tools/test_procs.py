"""
procs: the demos' process supervision, with small Python children (no ROS).

Each child is ``python -c`` with its own SIGINT behaviour; the tests wait on the children's
exit, with the escalation's own timeouts as hang guards, never on a fixed sleep.
"""

import io
from pathlib import Path
import sys
import time
from typing import Dict

from diffdrive_ros.tools.procs import start, StepError, stop, Supervisor
import pytest

READY = 'import signal, sys, time\nprint("ready", flush=True)\n'
#: Children by behaviour on SIGINT: a clean stop, a failing stop, one that ignores SIGINT.
CHILDREN: Dict[str, str] = {
    'clean': READY + 'signal.signal(signal.SIGINT, lambda *a: sys.exit(0))\ntime.sleep(60)\n',
    'fails': READY + 'signal.signal(signal.SIGINT, lambda *a: sys.exit(3))\ntime.sleep(60)\n',
    'deaf': READY + 'signal.signal(signal.SIGINT, signal.SIG_IGN)\ntime.sleep(60)\n',
}


def _start(sup: Supervisor, name: str, kind: str, logs: Path) -> None:
    child = sup.start(name, [sys.executable, '-c', CHILDREN[kind]], {}, logs)
    deadline = time.monotonic() + 60  # a hang guard, not a timing assertion
    while 'ready' not in child.log.read_text():  # wait for its handler to be in place
        assert child.proc.poll() is None and time.monotonic() < deadline, child.log.read_text()
        time.sleep(0.01)  # poll interval


def test_exit_codes_in_order_the_recorder_first_and_a_failure_fails_the_stop(
        tmp_path: Path) -> None:
    """A child exiting 3 when stopped fails step "stop", naming it; the recorder stops first."""
    out = io.StringIO()
    sup = Supervisor(('start', 'stop'), out, prog='t')
    try:
        sup.begin('start', 'starting')
        _start(sup, 'node', 'fails', tmp_path)
        _start(sup, 'record', 'clean', tmp_path)
        sup.begin('stop', 'stopping')
        with pytest.raises(StepError) as err:
            sup.stop_checked()
    finally:
        sup.stop_all()
    assert err.value.step == 'stop' and str(err.value) == 'node exited with code 3'
    assert err.value.log == tmp_path / 'node.log'
    assert '  exit codes: record 0, node 3\n' in out.getvalue()


def test_the_supervisor_turns_a_failed_step_into_code_1(tmp_path: Path,
                                                        capsys: pytest.CaptureFixture) -> None:
    """Inside the block a StepError is one line on stderr and code 1; the children stop."""
    sup = Supervisor(('start', 'stop'), io.StringIO(), prog='t')
    with sup:
        _start(sup, 'a', 'clean', tmp_path)
        sup.begin('stop', 'stopping')
        sup.stop_checked()
        _start(sup, 'b', 'fails', tmp_path)
        sup.stop_checked()
    assert sup.code == 1
    assert 't: step "stop" failed: b exited with code 3' in capsys.readouterr().err
    assert all(c.proc.poll() is not None for c in sup.children)


def test_a_child_that_ignores_sigint_gets_sigterm(tmp_path: Path) -> None:
    """SIGINT, then SIGTERM after the timeout: the code says which signal ended it."""
    sup = Supervisor(('start',), io.StringIO())
    _start(sup, 'deaf', 'deaf', tmp_path)
    assert stop(sup.children[0], timeout=0.5) == -15


def test_a_child_that_exits_by_itself_fails_the_step_waiting(tmp_path: Path) -> None:
    """check() names the step and the child that exited, even with code 0."""
    child = start('quick', [sys.executable, '-c', 'pass'], {}, tmp_path)
    child.proc.wait(timeout=60)
    sup = Supervisor(('start',), io.StringIO())
    sup.children.append(child)
    with pytest.raises(StepError, match='quick exited with code 0'):
        sup.check()
