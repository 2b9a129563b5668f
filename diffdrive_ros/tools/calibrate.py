"""
``calibrate BAG... [-o params.yaml]``: odometry multipliers from recorded runs.

Reads from each bag the encoder record (``sensor_msgs/JointState`` on ``joint_states``: the
wheel angles, by the joint names of the believed parameters) and a reference pose stream
(``--reference``, default ``ground_truth``: any ``nav_msgs/Odometry``,
``geometry_msgs/PoseStamped`` or ``geometry_msgs/PoseWithCovarianceStamped`` topic, such as
motion capture), and the believed geometry from ``--params-file`` / ``-p`` (as ``replay`` and
``base_node`` read it). :func:`diffdrive_ros.core.calibration.calibrate` fits
``left_wheel_radius_multiplier``, ``right_wheel_radius_multiplier`` and
``wheel_separation_multiplier`` jointly over all bags, and ``-o`` writes them as a ``base_node``
parameter file (``/**/base_node: ros__parameters:``) for ``--params-file``, with the
uncertainties as comments.

Times are the messages' ``header.stamp`` (the receive time where a stamp is zero); when the
joint states and the reference are stamped by different clocks, ``--time-offset S`` says by how
much the joint states are later, and ``--time-offset auto`` estimates it per bag (the
``offset_ms`` column). The wheel angles are taken by joint name from every JointState message:
the messages of another publisher on the topic (other joints) are left out with one warning,
and two joint sets that both carry the wheels are refused. Many bags
(directories, globs, list files: :mod:`diffdrive_ros.tools.batch`) are read in parallel, in
local processes (``--jobs``) or on a Dask cluster (``--scheduler``); a bag that cannot be read
is reported in the table and left out of the fit, and the exit status is then 2.
"""

from functools import partial
import math
import os
from pathlib import Path
import sys
from typing import Any, List, Mapping, Optional, Sequence, Tuple
import warnings

from diffdrive_ros.bag.errors import BagError
from diffdrive_ros.bag.reader import BagReader, BagWarning, FieldBatch
from diffdrive_ros.core.calibration import (
    calibrate, Calibration, CalibrationError, make_run, MAX_OFFSET, PARAMETERS, Run, WINDOW)
from diffdrive_ros.core.geometry import quaternion_to_yaw
from diffdrive_ros.params.base import base_config
from diffdrive_ros.params.files import load_parameters
from diffdrive_ros.params.spec import ParameterError
from diffdrive_ros.tools import batch
from diffdrive_ros.tools.bag_cli import ArgumentParser, fail, run
import numpy as np

PROG = 'calibrate'
JOINT_STATE_TYPE = 'sensor_msgs/msg/JointState'
#: Reference message types and where their pose is.
POSE_TYPES = {
    'nav_msgs/msg/Odometry': 'pose.pose',
    'geometry_msgs/msg/PoseStamped': 'pose',
    'geometry_msgs/msg/PoseWithCovarianceStamped': 'pose.pose',
}


def _get(msg: Any, path: str) -> Any:
    """Follow a dotted field path through a decoded message (a dict or a message object)."""
    for name in path.split('.'):
        msg = msg[name] if isinstance(msg, Mapping) else getattr(msg, name)
    return msg


def _stamp(msg: Any, log_time_ns: int) -> float:
    sec, nsec = int(_get(msg, 'header.stamp.sec')), int(_get(msg, 'header.stamp.nanosec'))
    return sec + nsec * 1e-9 if (sec or nsec) else log_time_ns * 1e-9


def _topic(bag: BagReader, name: str, types: Sequence[str], what: str, option: str,
           namespace: str = '/') -> str:
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    candidates = [name] if name.startswith('/') else [f'{ns}/{name}'] + ([] if ns else [name])
    for candidate in candidates:
        info = bag.topics.get(candidate)
        if info is not None:
            if info.type not in types:
                raise CalibrationError(
                    f"{bag.path}: {what} topic '{info.name}' has type {info.type}, not "
                    + ' or '.join(types))
            return info.name
    have = [f'{t.name} ({t.type})' for t in bag.topics.values() if t.type in types]
    listed = ', '.join(have) or 'none'
    raise CalibrationError(f"{bag.path}: no {what} topic '{candidates[0]}' (topics of that "
                           f'kind: {listed}); choose one with {option}')


class JointStateWarning(UserWarning):
    """Joint state messages left out of a run (another joint set on the topic)."""


def _wheel_names(sets: Sequence[Tuple[str, ...]], joints: Tuple[str, str],
                 bag: Path) -> Tuple[str, str]:
    """
    Pick the wheel joints' names among the joint sets seen on the topic.

    The configured names where any message carries both; otherwise the one ``left`` and one
    ``right`` name of a set, when every set that has such a pair names the same two joints.
    """
    if any(joints[0] in s and joints[1] in s for s in sets):
        return joints
    guesses = set()
    for names in sets:
        low = [n.lower() for n in names]
        left = [n for n, k in zip(names, low) if 'left' in k]
        right = [n for n, k in zip(names, low) if 'right' in k]
        if len(left) == 1 and len(right) == 1:
            guesses.add((left[0], right[0]))
    if len(guesses) == 1:
        return guesses.pop()
    listed = '; '.join(str(list(s)) for s in sets[:4]) + (' ...' if len(sets) > 4 else '')
    raise CalibrationError(f'{bag}: joint_states names {listed} have no {joints[0]} and '
                           f'{joints[1]} (set left_wheel_joint / right_wheel_joint)')


def load_run(bag_path: Path, *, joint_topic: str = 'joint_states',
             reference_topic: str = 'ground_truth',
             joints: Tuple[str, str] = ('left_wheel_joint', 'right_wheel_joint'),
             namespace: str = '/', offset: Optional[float] = 0.0) -> Run:
    """
    Read one bag's wheel angles and reference poses into a :class:`~.calibration.Run`.

    :param bag_path: the bag.
    :param joint_topic: the JointState topic.
    :param reference_topic: the reference pose topic.
    :param joints: the left and right wheel joint names.
    :param namespace: the namespace relative topic names resolve in (``/robot1``).
    :param offset: how much later the joint state stamps are than the reference's, s; None
        estimates it (:func:`~.calibration.estimate_offset`).
    :returns: the run.
    :raises BagError: if the bag cannot be read.
    :raises CalibrationError: if a topic is missing or has the wrong type, or the run is too
        short.
    """
    with BagReader(bag_path) as bag:
        jt = _topic(bag, joint_topic, (JOINT_STATE_TYPE,), 'joint state', '--joint-states',
                    namespace)
        rt = _topic(bag, reference_topic, tuple(POSE_TYPES), 'reference pose', '--reference',
                    namespace)
        pose = POSE_TYPES[bag.topics[rt].type] + '.'
        got = bag.read_fields({jt: _STAMP + ('name', 'position'),
                               rt: _STAMP + tuple(pose + f for f in _POSE)}, refuse=True)
    joint, reference = got[jt], got[rt]
    enc_t, enc = _wheel_angles(_stamps(joint), joint.columns.values['name'],
                               joint.columns.values['position'],
                               joint.columns.counts['position'], joints, bag_path, jt)
    if not enc_t.size:
        raise CalibrationError(f"{bag_path}: no wheel angles on '{jt}'")
    if not reference.log_time_ns.size:
        raise CalibrationError(f"{bag_path}: no reference poses on '{rt}'")
    v = reference.columns.values
    ref = np.column_stack([v[pose + 'position.x'], v[pose + 'position.y'],
                           quaternion_to_yaw(*(v[pose + 'orientation.' + k] for k in 'xyzw'))])
    return make_run(str(bag_path), enc_t, enc, _stamps(reference), ref, offset=offset)


#: The fields :func:`load_run` reads: the header stamp, and a reference's pose.
_STAMP = ('header.stamp.sec', 'header.stamp.nanosec')
_POSE = ('position.x', 'position.y', 'orientation.x', 'orientation.y', 'orientation.z',
         'orientation.w')


def _stamps(batch: FieldBatch) -> np.ndarray:
    """Return the header stamps in s, or the receive times where a stamp is zero."""
    sec = batch.columns.values[_STAMP[0]].astype(np.int64)
    nsec = batch.columns.values[_STAMP[1]].astype(np.int64)
    return np.where((sec != 0) | (nsec != 0), sec + nsec * 1e-9, batch.log_time_ns * 1e-9)


def _wheel_angles(stamps: np.ndarray, names: Sequence[Tuple[str, ...]], positions: np.ndarray,
                  counts: np.ndarray, joints: Tuple[str, str], bag: Path,
                  topic: str) -> Tuple[np.ndarray, np.ndarray]:
    """
    Take the wheel angles out of joint state messages, by name in each message.

    Two publishers on one topic (the base's wheels and, say, an arm or a caster) send
    different joint sets: each message's columns are found from its own names, and the
    messages of a set without both wheels are left out, with one :class:`JointStateWarning`
    naming those sets. Two different sets that both carry the wheels are two sources of the
    same angles, which cannot be told apart: refused.

    :param stamps: ``(n,)`` the messages' times, s.
    :param names: each message's joint names.
    :param positions: ``(n, m)`` each message's positions, the first ``counts`` of a row.
    :param counts: ``(n,)`` how many positions each message has.
    :returns: ``(k,)`` times and ``(k, 2)`` angles ``[left, right]`` of the wheels' messages.
    :raises CalibrationError: if no set names the wheels, or two sets do.
    """
    sets = list(dict.fromkeys(names))
    if not sets:
        return np.empty(0), np.empty((0, 2))
    left, right = _wheel_names(sets, joints, bag)
    wheels = [s for s in sets if left in s and right in s]
    if len(wheels) > 1:
        raise CalibrationError(
            f"{bag}: '{topic}' has two publishers of the wheel angles, joint sets "
            f'{list(wheels[0])} and {list(wheels[1])}: record only the joint states of the base')
    columns = [wheels[0].index(left), wheels[0].index(right)]
    mine = np.array([n == wheels[0] for n in names], dtype=bool)
    keep = mine & (counts > max(columns))
    enc = positions[keep][:, columns].astype(float)
    others = [s for s in sets if s != wheels[0]]
    if others:
        listed = ', '.join(str(list(s)) for s in others[:3]) + (' ...' if others[3:] else '')
        count = int(np.count_nonzero(~mine))
        warnings.warn(JointStateWarning(
            f"{bag}: left out {count} message(s) on '{topic}' of another publisher, joints "
            f'{listed}; the wheels {left} and {right} are read from {list(wheels[0])} only'))
    return stamps[keep], enc


def read_bag(bag_path: Path, **options: Any) -> Tuple[Run, List[str]]:
    """
    :func:`load_run` for batch work: the run and the bag's warnings (damage kept readable).

    :param bag_path: the bag.
    :param options: :func:`load_run`'s keyword options.
    :returns: the run and the warning lines.
    """
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always', BagWarning)
        warnings.simplefilter('always', JointStateWarning)
        run = load_run(bag_path, **options)
    return run, [str(w.message) for w in caught
                 if issubclass(w.category, (BagWarning, JointStateWarning))]


# --------------------------------------------------------------------------- output

def params_yaml(cal: Calibration, values: Mapping[str, Any], sources: Sequence[str]) -> str:
    """
    Return the fitted multipliers as a ``base_node`` parameter file.

    :param cal: the calibration.
    :param values: the believed parameters (their nominal radius and separation are kept).
    :param sources: the bags fitted, named in a comment.
    :returns: YAML text for ``--params-file``.
    """
    lines = [f'# written by calibrate from {len(sources)} bag(s), {cal.windows} windows: '
             + ', '.join(Path(s).name for s in sources[:10])
             + (' ...' if len(sources) > 10 else ''),
             '# estimate +- 1 sigma (believed before):']
    for name, est, sd, old in zip(PARAMETERS, cal.multipliers, cal.stddev, cal.believed):
        kept = '' if sd > 0 or name != PARAMETERS[2] or cal.separation_identified \
            else ' (not identifiable from these runs: kept)'
        lines.append(f'#   {name}: {est:.6f} +- {sd:.6f} (was {old:.6f}){kept}')
    lines += ['/**/base_node:', '  ros__parameters:',
              f"    wheel_radius: {float(values['wheel_radius'])!r}",
              f"    wheel_separation: {float(values['wheel_separation'])!r}"]
    for name, est in zip(PARAMETERS, cal.multipliers):
        lines.append(f'    {name}: {float(est)!r}')
    return '\n'.join(lines) + '\n'


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f'.{path.name}.tmp-{os.getpid()}')
    try:
        tmp.write_text(text, encoding='utf-8')
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise BagError(f'{path}: cannot be written ({err.strerror})') from err


def summary_table(outcomes: Sequence[batch.Outcome], cal: Optional[Calibration]) -> str:
    """Return the per-bag table: what each bag gave and its drift before and after the fit."""
    fits = {f.name: f for f in (cal.runs if cal else [])}
    rows = []
    for o in outcomes:
        name = batch.bag_name(Path(o.item))
        if not o.ok:
            rows.append([name, 'FAILED', '', '', '', '', '', '', '', '', o.error])
            continue
        f = fits.get(str(o.item))
        if f is None:
            rows.append([name, 'read', o.value.t.size, '', '', '', '', '', '', '', ''])
            continue
        rows.append([name, 'ok', f.samples, f'{f.duration:.1f}', f'{f.distance:.2f}',
                     f'{math.degrees(f.turned):.0f}', f.windows, f'{f.offset * 1e3:.1f}',
                     f'{f.drift_before:.4f}', f'{f.drift_after:.4f}', ''])
    return batch.format_table(['bag', 'status', 'samples', 'duration_s', 'distance_m',
                               'turned_deg', 'windows', 'offset_ms', 'drift_before_m',
                               'drift_after_m', 'error'], rows)


def estimate_lines(cal: Calibration) -> List[str]:
    """Return the estimates, one line each, with 1-sigma uncertainties."""
    out = []
    for name, est, sd, old in zip(PARAMETERS, cal.multipliers, cal.stddev, cal.believed):
        if sd == 0 and name == PARAMETERS[2] and not cal.separation_identified:
            out.append(f'{name}: {est:.6f} (not identifiable: kept from the params file)')
        else:
            out.append(f'{name}: {est:.6f} +- {sd:.6f} (1 sigma; believed {old:.6f})')
    return out


# --------------------------------------------------------------------------- CLI

def build_parser() -> ArgumentParser:
    """Return the command-line parser."""
    parser = ArgumentParser(
        prog=PROG, description='Estimate the wheel radius and separation multipliers of '
        'base_node from bags with joint_states and a reference pose topic, by least squares.')
    parser.add_argument('bags', nargs='+', metavar='BAG',
                        help='bags, directories of bags, glob patterns or list files')
    parser.add_argument('-o', '--output', metavar='PARAMS_YAML',
                        help='write the fitted multipliers as a base_node parameter file')
    parser.add_argument('--params-file', metavar='FILE',
                        help='the believed base_node parameters (radius, separation, '
                        'multipliers, integration_method, joint names)')
    parser.add_argument('-p', '--param', action='append', default=[], metavar='NAME:=VALUE',
                        help='override one believed base_node parameter (repeatable)')
    parser.add_argument('--reference', default='ground_truth', metavar='TOPIC',
                        help='reference pose topic: nav_msgs/Odometry, PoseStamped or '
                        'PoseWithCovarianceStamped (default ground_truth)')
    parser.add_argument('--joint-states', default='joint_states', metavar='TOPIC',
                        help='wheel encoder topic, sensor_msgs/JointState (default '
                        'joint_states)')
    parser.add_argument('--namespace', default='/', metavar='NS',
                        help='namespace of the robot: relative topic names resolve in it, '
                        'e.g. /robot1 reads /robot1/joint_states (default /)')
    parser.add_argument('--time-offset', default='0', metavar='S|auto',
                        help='how much later the joint state stamps are than the reference '
                        "stamps, s; 'auto' estimates it per bag (within "
                        f'+-{MAX_OFFSET:g} s; default 0: one clock)')
    parser.add_argument('--window', type=float, default=WINDOW, metavar='S',
                        help=f'window length of the pose errors, s (default {WINDOW:g})')
    batch.add_batch_arguments(parser, work='calibrate', progress_default='on a terminal')
    parser.add_argument('-q', '--quiet', action='store_true', help='print no table')
    return parser


def _time_offset(text: str) -> Optional[float]:
    """Parse ``--time-offset``: seconds, or ``auto`` (None: estimate)."""
    if text.strip().lower() == 'auto':
        return None
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        fail(PROG, f"--time-offset {text}: must be 'auto' or a number of seconds")
    return value


def main(argv: Optional[List[str]] = None) -> int:
    """Entry point of ``calibrate``; bad input exits 2 with one line."""
    return run(PROG, _main, argv)


def _main(argv: Optional[List[str]]) -> int:
    args = build_parser().parse_args(argv)
    try:
        values = load_parameters(args.params_file, args.param)
    except ParameterError as err:
        fail(PROG, str(err))
    if not (args.window > 0 and math.isfinite(args.window)):
        fail(PROG, f'--window {args.window}: must be > 0 s')
    try:
        geometry = base_config(values).geometry
    except ParameterError as err:
        fail(PROG, str(err))
    offset = _time_offset(args.time_offset)
    bags = batch.expand_inputs(args.bags)
    work = partial(read_bag, joint_topic=args.joint_states, reference_topic=args.reference,
                   joints=(values['left_wheel_joint'], values['right_wheel_joint']),
                   namespace=args.namespace, offset=offset)
    outcomes = batch.run_batch(work, bags, prog=PROG, jobs=args.jobs, scheduler=args.scheduler,
                               progress=args.progress)
    for o in outcomes:
        if o.ok:
            o.value, notes = o.value
            for text in notes:
                sys.stderr.write(f'{PROG}: warning: {text}\n')
    good = [o for o in outcomes if o.ok]
    failed = [o for o in outcomes if not o.ok]
    if not good:
        if len(outcomes) == 1:
            fail(PROG, outcomes[0].error or '')
        if not args.quiet:
            print(summary_table(outcomes, None))
        fail(PROG, f'all {len(outcomes)} bags failed (see the table)')
    try:
        cal = calibrate([o.value for o in good], geometry,
                        method=values['integration_method'], window=args.window)
    except CalibrationError as err:
        if not args.quiet and len(outcomes) > 1:
            print(summary_table(outcomes, None))
        names = ', '.join(str(o.item) for o in good[:3]) + (' ...' if len(good) > 3 else '')
        fail(PROG, f'{names}: {err}')
    for note in cal.notes:
        sys.stderr.write(f'{PROG}: warning: {note}\n')
    if not args.quiet:
        print(summary_table(outcomes, cal))
        print(f'fitted {len(good)} bag(s), {cal.windows} windows of {args.window:g} s, '
              f'residual rms {cal.residual_rms:.3g} rad of reading:')
        for line in estimate_lines(cal):
            print('  ' + line)
    if args.output:
        _write_atomic(Path(args.output), params_yaml(cal, values, [str(o.item) for o in good]))
        if not args.quiet:
            print(f'wrote {args.output}')
    if failed:
        fail(PROG, f'{len(failed)} of {len(outcomes)} bags failed (see the table); the fit '
             f'used the other {len(good)}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
