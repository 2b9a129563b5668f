"""
``calibrate``: bags in, multipliers out, as a parameter file replay and base_node read.

The bags are made offline: commands written with the package's writer, replayed through a
miscalibrated body (E_d = 1.02, separation +3 %) with ``--ground-truth``, exactly as the
calibration demo does.
"""

from pathlib import Path
import shutil
from typing import List, Tuple

from diffdrive_ros.bag.cdr import FixedLayout
from diffdrive_ros.bag.reader import BagReader
from diffdrive_ros.bag.writer import BagWriter
from diffdrive_ros.core.calibration import umbmark_commands
from diffdrive_ros.params.base import BASE_PARAMS
from diffdrive_ros.params.files import load_parameters
from diffdrive_ros.params.spec import resolve
from diffdrive_ros.replay.run import replay
from diffdrive_ros.tools import calibrate as tool
from diffdrive_ros.tools.calibration_demo import body_params, true_multipliers, write_commands
import numpy as np
import pytest

TRUTH = true_multipliers()
NAMES = ('left_wheel_radius_multiplier', 'right_wheel_radius_multiplier',
         'wheel_separation_multiplier')


def record(directory: Path, name: str, times, v, omega, **body) -> Path:
    """Replay commands on the miscalibrated body; return the bag with joint_states and truth."""
    commands = write_commands(directory / f'{name}_commands', np.asarray(times, float),
                              np.asarray(v, float), np.asarray(omega, float))
    out = directory / name
    replay(str(commands), str(out), params=resolve(BASE_PARAMS, body_params(**body)),
           ground_truth=True)
    shutil.rmtree(commands)
    return out


@pytest.fixture(scope='module')
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """UMBmark, straight, circle and a standing-still run, 20 Hz commands."""
    d = tmp_path_factory.mktemp('calibrate')
    t = np.arange(0.0, 16.0, 0.05)
    return {
        'umbmark': record(d, 'umbmark', *umbmark_commands()),
        'straight': record(d, 'straight', t, np.where(t < 8, 0.4, -0.4), 0 * t),
        'circle': record(d, 'circle', t, 0.3 + 0 * t, 0.5 + 0 * t),
        'still': record(d, 'still', t, 0 * t, 0 * t),
        'short': record(d, 'short', t[:3], 0.4 + 0 * t[:3], 0 * t[:3]),
    }


def run_cli(args: List[str], capsys: pytest.CaptureFixture) -> Tuple[int, str, str]:
    """Run calibrate in-process; return (exit code, stdout, stderr)."""
    try:
        code = tool.main(args)
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def fitted(path: Path) -> np.ndarray:
    """Read a written parameter file as replay does; return the three multipliers."""
    values = load_parameters(str(path))
    return np.array([values[n] for n in NAMES])


@pytest.mark.slow
def test_recovers_the_multipliers_into_a_params_file(
        bags: dict, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """The written file is base_node parameters (replay reads it) with the true multipliers."""
    out = tmp_path / 'fitted.yaml'
    code, text, err = run_cli([str(bags['umbmark']), '-o', str(out)], capsys)
    assert code == 0, err
    np.testing.assert_allclose(fitted(out), TRUTH, rtol=1e-8)
    body = out.read_text()
    assert '/**/base_node:' in body and 'ros__parameters:' in body and '+-' in body
    assert 'wheel_separation_multiplier: 1.03' in text and 'umbmark' in text
    assert err == ''
    replayed = tmp_path / 'replayed'
    from diffdrive_ros.tools import replay as replay_tool
    assert replay_tool.main([str(bags['umbmark']), '-o', str(replayed), '--params-file',
                             str(out), '-q']) == 0


def _as_pose_stamped(src: Path, dst: Path, msgtype: str) -> Path:
    """Copy joint_states raw and re-encode ground_truth as motion capture on /mocap."""
    with BagReader(src) as bag:
        joints = list(bag.messages(['/joint_states']))
        truth = [(m.log_time_ns, bag.decode(m)) for m in bag.messages(['/ground_truth'])]

    def get(msg, *names):
        for n in names:
            msg = msg[n] if isinstance(msg, dict) else getattr(msg, n)
        return msg
    n = len(truth)
    stamps = np.array([t for t, _ in truth], dtype=np.int64)
    pose = 'pose.pose.' if msgtype.endswith('WithCovarianceStamped') else 'pose.'
    columns = {'header.stamp.sec': stamps // 10**9, 'header.stamp.nanosec': stamps % 10**9}
    for field in ('position.x', 'position.y', 'orientation.z', 'orientation.w'):
        columns[pose + field] = np.array(
            [get(m, 'pose', 'pose', *field.split('.')) for _, m in truth], dtype=float)
    layout = FixedLayout(msgtype, {'header': {'frame_id': 'mocap'}})
    with BagWriter(dst) as writer:
        writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        writer.add_topic('/mocap', msgtype)
        writer.write_many('/joint_states', [m.data for m in joints],
                          [m.log_time_ns for m in joints])
        writer.write_many('/mocap', layout.encode_many(n, columns), stamps)
    return dst


@pytest.mark.parametrize('msgtype', ['geometry_msgs/msg/PoseStamped',
                                     'geometry_msgs/msg/PoseWithCovarianceStamped'])
@pytest.mark.slow
def test_motion_capture_poses_are_a_reference(bags: dict, tmp_path: Path, msgtype: str,
                                              capsys: pytest.CaptureFixture) -> None:
    """Motion capture (PoseStamped, PoseWithCovarianceStamped) gives the same estimate."""
    bag = _as_pose_stamped(bags['umbmark'], tmp_path / 'mocap_bag', msgtype)
    out = tmp_path / 'fitted.yaml'
    code, _, err = run_cli([str(bag), '--reference', 'mocap', '-o', str(out)], capsys)
    assert code == 0, err
    np.testing.assert_allclose(fitted(out), TRUTH, rtol=1e-8)


@pytest.mark.slow
def test_straight_runs_say_the_separation_is_not_identifiable(
        bags: dict, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """A warning line, the separation kept from the params file, the radii still fitted."""
    out = tmp_path / 'fitted.yaml'
    code, text, err = run_cli([str(bags['straight']), '-o', str(out)], capsys)
    assert code == 0
    assert err.count('\n') == 1 and 'calibrate: warning: the wheel separation is not ' \
        'identifiable' in err
    values = fitted(out)
    assert values[2] == 1.0
    np.testing.assert_allclose(values[:2], TRUTH[:2], rtol=1e-3)
    assert 'not identifiable' in text and 'not identifiable' in out.read_text()


@pytest.mark.slow
def test_many_bags_fit_one_set_jointly(bags: dict, tmp_path: Path,
                                       capsys: pytest.CaptureFixture) -> None:
    """Straight and circle runs, each blind to the separation, fix it together."""
    out = tmp_path / 'fitted.yaml'
    code, text, err = run_cli([str(bags['straight']), str(bags['circle']), '-o', str(out),
                               '-j', '2'], capsys)
    assert code == 0 and 'not identifiable' not in err
    np.testing.assert_allclose(fitted(out), TRUTH, rtol=1e-8)
    assert 'straight' in text and 'circle' in text and 'fitted 2 bag(s)' in text


@pytest.mark.slow
def test_local_processes_and_dask_agree_and_a_bad_bag_fails_alone(
        bags: dict, tmp_path: Path, capsys: pytest.CaptureFixture, dask_scheduler: str) -> None:
    """-j 1, -j 2 and a Dask cluster write the same file; the broken bag is reported, exit 2."""
    broken = tmp_path / 'in' / 'broken'
    broken.mkdir(parents=True)
    (broken / 'broken_0.mcap').write_bytes(b'\x89MCAP0\r\n' + b'\x00' * 40)
    for name in ('straight', 'circle', 'umbmark'):
        shutil.copytree(bags[name], tmp_path / 'in' / name)
    texts = []
    for extra in (['-j', '1'], ['-j', '2'], ['--scheduler', dask_scheduler]):
        out = tmp_path / f'fitted{len(texts)}.yaml'
        code, text, err = run_cli([str(tmp_path / 'in'), '-o', str(out)] + extra, capsys)
        assert code == 2
        assert err.strip().splitlines()[-1] == ('calibrate: error: 1 of 4 bags failed (see '
                                                'the table); the fit used the other 3')
        assert [line.split()[:2] for line in text.splitlines()[2:6]] == [
            ['broken', 'FAILED'], ['circle', 'ok'], ['straight', 'ok'], ['umbmark', 'ok']]
        texts.append(out.read_text())
        np.testing.assert_allclose(fitted(out), TRUTH, rtol=1e-8)
    assert texts[0] == texts[1] == texts[2]


@pytest.mark.parametrize('case, args, message', [
    ('no joint states', ['{commands}'], "no joint state topic '/joint_states'"),
    ('no reference', ['{umbmark}', '--reference', 'mocap'],
     "no reference pose topic '/mocap' (topics of that kind: /odom"),
    ('wrong type', ['{umbmark}', '--reference', 'joint_states'], 'has type sensor_msgs'),
    ('too short', ['{short}'], 'too short'),
    ('no motion', ['{still}'], 'did not turn'),
    ('missing bag', ['{missing}'], 'no such file'),
    ('bad window', ['{umbmark}', '--window', '0'], '--window 0'),
    ('bad offset', ['{umbmark}', '--time-offset', 'soon'], "--time-offset soon: must be 'auto'"),
    ('bad parameter', ['{umbmark}', '-p', 'wheel_radius:=-1'], "'wheel_radius' = -1"),
])
def test_bad_input_exits_2_with_one_line(bags: dict, tmp_path: Path,
                                         capsys: pytest.CaptureFixture, case: str,
                                         args: List[str], message: str) -> None:
    """Each problem is one line naming it, status 2, no traceback, no output file."""
    commands = write_commands(tmp_path / 'commands', np.arange(0, 3, 0.05), np.ones(60),
                              np.zeros(60))
    paths = dict(bags, commands=commands, missing=tmp_path / 'nowhere')
    out = tmp_path / 'fitted.yaml'
    code, _, err = run_cli([a.format(**paths) for a in args] + ['-o', str(out)], capsys)
    assert code == 2, case
    assert err.count('\n') == 1 and err.startswith('calibrate: error: '), err
    assert message in err, err
    assert not out.exists()


@pytest.mark.slow
def test_a_namespaced_robot(bags: dict, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """--namespace /robot1 reads /robot1/joint_states and /robot1/ground_truth."""
    src = bags['umbmark']
    dst = tmp_path / 'robot1_bag'
    with BagReader(src) as bag, BagWriter(dst) as writer:
        for name in ('/joint_states', '/ground_truth'):
            info = bag.topics[name]
            writer.add_topic('/robot1' + name, info.type)
            msgs = list(bag.messages([name]))
            writer.write_many('/robot1' + name, [m.data for m in msgs],
                              [m.log_time_ns for m in msgs])
    out = tmp_path / 'fitted.yaml'
    code, _, err = run_cli([str(dst), '--namespace', '/robot1', '-o', str(out)], capsys)
    assert code == 0, err
    np.testing.assert_allclose(fitted(out), TRUTH, rtol=1e-8)
    code, _, err = run_cli([str(dst)], capsys)
    assert code == 2 and "no joint state topic '/joint_states'" in err


def _with_second_publisher(src: Path, dst: Path, names: List[str]) -> Path:
    """Copy the bag; another publisher's JointState precedes every third one, same stamp."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    with BagReader(src) as bag, BagWriter(dst) as writer:
        msgs = {name: list(bag.messages([name])) for name in ('/joint_states', '/ground_truth')}
        for name in msgs:
            writer.add_topic(name, bag.topics[name].type)
        writer.write_many('/ground_truth', [m.data for m in msgs['/ground_truth']],
                          [m.log_time_ns for m in msgs['/ground_truth']])
        rows = []
        for k, m in enumerate(msgs['/joint_states']):
            if k % 3 == 1:   # the other publisher, on the same (sim) clock tick, first
                other = JointState(name=names, position=[7.0 + k, -3.0 * k, 0.5][:len(names)])
                other.header.stamp = bag.decode(m).header.stamp
                rows.append((m.log_time_ns, serialize_message(other)))
            rows.append((m.log_time_ns, m.data))
        writer.write_many('/joint_states', [d for _, d in rows], [t for t, _ in rows])
    return dst


@pytest.mark.parametrize('names', [['caster_joint', 'arm_joint', 'lift_joint'],
                                   ['arm_joint', 'caster_joint']])
@pytest.mark.slow
def test_a_second_joint_state_publisher_is_left_out_by_name(
        bags: dict, tmp_path: Path, capsys: pytest.CaptureFixture, names: List[str]) -> None:
    """Another publisher's joints are not read as wheels: one warning line, the true fit."""
    bag = _with_second_publisher(bags['umbmark'], tmp_path / 'two_publishers', names)
    out = tmp_path / 'fitted.yaml'
    code, _, err = run_cli([str(bag), '-o', str(out)], capsys)
    assert code == 0, err
    np.testing.assert_allclose(fitted(out), TRUTH, rtol=1e-8)
    assert err.count('\n') == 1, err
    assert err.startswith('calibrate: warning: ') and 'another publisher' in err
    assert str(names) in err and 'left_wheel_joint' in err


@pytest.mark.slow
def test_two_publishers_of_the_wheels_are_refused(
        bags: dict, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """A second set that also names the wheels (in another order) is one error, exit 2."""
    bag = _with_second_publisher(bags['umbmark'], tmp_path / 'two_wheel_publishers',
                                 ['right_wheel_joint', 'left_wheel_joint'])
    code, _, err = run_cli([str(bag)], capsys)
    assert code == 2
    assert err.count('\n') == 1 and err.startswith('calibrate: error: '), err
    assert 'two publishers of the wheel angles' in err


def _joint_states_late(src: Path, dst: Path, late_ns: int) -> Path:
    """Copy the bag with every joint state stamped ``late_ns`` later (another clock)."""
    from rclpy.serialization import serialize_message

    with BagReader(src) as bag, BagWriter(dst) as writer:
        for name in ('/joint_states', '/ground_truth'):
            writer.add_topic(name, bag.topics[name].type)
            msgs = list(bag.messages([name]))
            data = [m.data for m in msgs]
            if name == '/joint_states':
                data = []
                for m in msgs:
                    msg = bag.decode(m)
                    ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec + late_ns
                    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 10**9)
                    data.append(serialize_message(msg))
            writer.write_many(name, data, [m.log_time_ns for m in msgs])
    return dst


@pytest.mark.slow
def test_a_clock_offset_is_given_or_estimated(bags: dict, tmp_path: Path,
                                              capsys: pytest.CaptureFixture) -> None:
    """Joint states 50 ms late: --time-offset 0.05 undoes it; auto finds it (offset_ms)."""
    bag = _joint_states_late(bags['umbmark'], tmp_path / 'late', 50_000_000)
    out = tmp_path / 'fitted.yaml'
    code, text, err = run_cli([str(bag), '--time-offset', '0.05', '-o', str(out)], capsys)
    assert code == 0, err
    np.testing.assert_allclose(fitted(out), TRUTH, rtol=1e-6)     # float stamps: ~1e-8
    code, text, err = run_cli([str(bag), '--time-offset', 'auto', '-o', str(out)], capsys)
    assert code == 0, err
    np.testing.assert_allclose(fitted(out), TRUTH, rtol=1e-4)
    header, _, row = text.splitlines()[:3]
    assert float(row.split()[header.split().index('offset_ms')]) == pytest.approx(50.0, abs=0.5)
    code, text, err = run_cli([str(bag), '-o', str(out)], capsys)     # one clock assumed
    assert code == 0 and np.max(np.abs(fitted(out) / TRUTH - 1)) > 1e-3
