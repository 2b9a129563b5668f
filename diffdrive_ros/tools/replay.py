"""
``replay BAG -o OUT``: run a bag's velocity commands through the simulated base, offline.

The command line of :mod:`diffdrive_ros.replay` (a command line, not a library: the work is
:func:`diffdrive_ros.replay.run.replay` and :func:`diffdrive_ros.replay.run.fleet_replay`).
The commands of one topic (``geometry_msgs/Twist`` or ``TwistStamped``) go through the core
that ``base_node`` steps live: the same parameters
(:data:`diffdrive_ros.params.base.BASE_PARAMS`, the node's YAML via ``--params-file``,
``-p name:=value``), limits, timeout, saturation, integrator and model. The
output is a rosbag2 MCAP bag with what the node publishes (:mod:`diffdrive_ros.replay.write`),
on the ticks of :mod:`diffdrive_ros.replay.timeline`.

A fleet: ``--topic`` given several times or as a glob (``'/robot*/cmd_vel'``), or a
``fleet_node`` parameter file (an entry for ``fleet_node``, or ``robots`` / ``initial_poses``
among the parameters), replays many robots at once as ``fleet_node`` runs them: with
``fleet_node`` parameters the robots are those of ``robots`` (topics
``<--namespace>/<robot>/cmd_vel``), each at its own start pose, seeded from its name relative
to ``--namespace``, as ``fleet_node`` does.

Commands the node would drop (a non-finite field, a velocity beyond
:data:`diffdrive_ros.core.limits.COMMAND_BOUND`) and records that do not decode are dropped
with a warning counting them; a stamp far from its receive time falls back to the receive time,
with a warning; commands in another encapsulation than CDR_LE (PL_CDR...) are refused by name.
A bag whose commands would need more than ``--max-ticks`` ticks (default
:data:`diffdrive_ros.replay.timeline.MAX_TICKS`, 2.3 days at 50 Hz) is refused with the span
and the largest gap named.

With a map (``--map FILE``, or a ``map`` in the parameters, as a node with that map was
started) the robots drive in its world as the node's do: bodies of ``footprint_radius`` that
stop at contact with the map and each other, a ``<ns>/scan`` per robot (the ``scan.*``
parameters), map -> odom on ``/tf``; the summary gives the contact count
(:mod:`diffdrive_ros.replay.world`). A map file that cannot be used, or a start pose inside an
obstacle, exits 2 with one line.

Equivalent on a ROS machine: ``ros2 bag play BAG --clock`` into ``base_node --ros-args -p
use_sim_time:=true`` while ``ros2 bag record /odom /joint_states /tf /cmd_vel``, in real time.

Many bags (``replay runs/ -o DIR``: directories, globs, list files, see
:mod:`diffdrive_ros.tools.batch`) are replayed one output bag per input into ``DIR``, in local
worker processes (``--jobs``) or on a Dask cluster (``--scheduler``), with a per-bag table; a
bag that fails is reported and the others are written (exit status 2 if any failed).
"""

import argparse
from functools import partial
from pathlib import Path
import sys
from typing import Any, Dict, List, Mapping, Optional, Sequence

from diffdrive_ros.bag.writer import COMPRESSIONS
from diffdrive_ros.params.base import BASE_PARAMS
from diffdrive_ros.params.files import (has_entry, load_parameters, load_params_file,
                                        parse_assignment)
from diffdrive_ros.params.fleet import FLEET_OWN_PARAMS, FLEET_PARAMS
from diffdrive_ros.params.imu import IMU_PARAMS
from diffdrive_ros.params.spec import ParameterError
from diffdrive_ros.params.world import WORLD_PARAMS
from diffdrive_ros.replay.commands import is_glob
from diffdrive_ros.replay.run import fleet_replay, PROG, PROGRESS_TICKS, replay, replay_item
from diffdrive_ros.replay.timeline import MAX_TICKS
from diffdrive_ros.tools import batch
from diffdrive_ros.tools.bag_cli import ArgumentParser, fail, run
from diffdrive_ros.world.mapfile import load_map, MapError

_FLEET_OWN = frozenset(spec.name for spec in FLEET_OWN_PARAMS)


def build_parser() -> ArgumentParser:
    """Return the command-line parser."""
    parser = ArgumentParser(
        prog=PROG, description='Replay the velocity commands of a rosbag2 MCAP bag through the '
        'simulated base (offline) and write odom, joint_states and /tf to a new bag.')
    parser.add_argument('bags', nargs='+', metavar='BAG',
                        help='input bag directory or .mcap file; or many: bags, directories '
                        'of bags, glob patterns, list files')
    parser.add_argument('-o', '--output', required=True,
                        help='output bag directory; for many bags, the directory that '
                        'receives one output bag per input, named as the input')
    parser.add_argument('--topic', action='append', metavar='TOPIC',
                        help='command topic, Twist or TwistStamped (default cmd_vel); for one '
                        "bag, a glob such as '/robot*/cmd_vel', or --topic given several "
                        'times, replays a fleet: <ns>/odom, <ns>/joint_states per robot and '
                        "one /tf; with fleet_node parameters, each robot's relative command "
                        'topic')
    parser.add_argument('--params-file', metavar='FILE',
                        help="base_node parameter YAML (entries for base_node or '/**'); or "
                        'a fleet_node one (an entry for fleet_node, or robots / '
                        'initial_poses), which replays the fleet it describes')
    parser.add_argument('-p', '--param', action='append', default=[], metavar='NAME:=VALUE',
                        help='override one parameter (repeatable)')
    parser.add_argument('--map', metavar='FILE',
                        help='map YAML (map_server format) to drive in: collisions, a scan per '
                        'robot, map -> odom, as a node given this map (default: the map '
                        'parameter, if any)')
    parser.add_argument('--namespace', default='/', metavar='NS',
                        help="the namespace fleet_node ran in (default /): a fleet's robots "
                        'are named, seeded and found relative to it')
    parser.add_argument('--overwrite', action='store_true', help='replace an existing output')
    parser.add_argument('--strict', action='store_true',
                        help='fail on a damaged input instead of keeping what is readable')
    parser.add_argument('--no-chunk-crc', dest='chunk_crc', action='store_false',
                        help='store 0 ("not computed") instead of a CRC-32 of every output '
                        'chunk: up to a quarter faster on large bags, no corruption check')
    parser.add_argument('--compression', choices=COMPRESSIONS, default='none',
                        help='output chunk compression (default none, as rosbag2)')
    parser.add_argument('--ground-truth', action='store_true', default=None,
                        help='always write /ground_truth (default: when slip, noise, a true '
                        'geometry or the dynamic model make it differ from odom)')
    batch.add_batch_arguments(parser, work='replay', progress_default=(
        f'on a terminal, for bags of {PROGRESS_TICKS} ticks or more'))
    parser.add_argument('--max-ticks', type=int, default=MAX_TICKS, metavar='N',
                        help=f'refuse a bag whose commands need more than N ticks (default '
                        f'{MAX_TICKS}: 2.3 days at 50 Hz; 0: no bound)')
    parser.add_argument('-q', '--quiet', action='store_true', help='print no summary')
    return parser


def fleet_parameters(params_file: Optional[str], assignments: Sequence[str]) -> bool:
    """
    Return True if the parameters are ``fleet_node``'s.

    They are when the file has an entry for ``fleet_node``, or a parameter only ``fleet_node``
    has (``robots``, ``initial_poses``) is in the file's ``/**`` entry or among the ``-p``.

    :raises ParameterError: if the file is missing or not parameter YAML.
    """
    names = {parse_assignment(text)[0] for text in assignments}
    if params_file is not None:
        if has_entry(params_file, 'fleet_node'):
            return True
        if not has_entry(params_file, 'base_node'):
            try:
                names |= set(load_params_file(params_file, 'fleet_node'))
            except ParameterError:
                pass  # no '/**' either: load_parameters names the problem
    return bool(names & _FLEET_OWN)


def main(argv: Optional[List[str]] = None) -> int:
    """Entry point of ``replay``; bad input exits 2 with one line."""
    return run(PROG, _main, argv)


def _main(argv: Optional[List[str]]) -> int:
    args = build_parser().parse_args(argv)
    if args.max_ticks < 0:
        fail(PROG, f'--max-ticks {args.max_ticks}: must be >= 0')
    try:
        fleet_params = fleet_parameters(args.params_file, args.param)
        if fleet_params:
            values = load_parameters(args.params_file, args.param, node_name='fleet_node',
                                     specs=FLEET_PARAMS)
        else:  # base_node's parameters: the base's, the world's, the IMU's
            values = load_parameters(args.params_file, args.param,
                                     specs=BASE_PARAMS + WORLD_PARAMS + IMU_PARAMS)
    except ParameterError as err:
        fail(PROG, str(err))
    map_file = args.map or values['map'] or None
    grid = None
    if map_file is not None:
        if values['map_topic'] and not args.map:
            fail(PROG, f"map_topic {values['map_topic']}: replay reads no topic; give the map "
                 'file with --map')
        try:
            grid = load_map(map_file, unknown_occupied=values['unknown_occupied'],
                            origin_yaw=values['map_origin_yaw'],
                            warn=lambda text: sys.stderr.write(f'{PROG}: warning: {text}\n'))
        except MapError as err:
            fail(PROG, str(err))
    # initial_pose is given when the file's entry or a -p names it (the node's rule)
    given = {parse_assignment(text)[0] for text in args.param}
    if args.params_file is not None and not fleet_params:
        given |= set(load_params_file(args.params_file, 'base_node'))
    world = {'grid': grid, 'map_source': map_file or '', 'poses_given': 'initial_pose' in given}
    topics = args.topic or ['cmd_vel']
    fleet = fleet_params or len(topics) > 1 or is_glob(topics[0])
    if not batch.single_bag(args.bags):
        if fleet:
            what = ('fleet_node parameters' if fleet_params
                    else f'--topic {" --topic ".join(topics)}')
            fail(PROG, f'{what}: a fleet replay takes one bag, got {len(args.bags)} inputs')
        args.topic = topics[0]
        return _main_many(args, values, world)
    try:
        if fleet:
            result = fleet_replay(args.bags[0], args.output, topics=topics, params=values,
                                  namespace=args.namespace, strict=args.strict,
                                  overwrite=args.overwrite, compression=args.compression,
                                  chunk_crc=args.chunk_crc, ground_truth=args.ground_truth,
                                  progress=args.progress, max_ticks=args.max_ticks, **world)
        else:
            result = replay(args.bags[0], args.output, topic=topics[0], params=values,
                            strict=args.strict, overwrite=args.overwrite,
                            compression=args.compression, chunk_crc=args.chunk_crc,
                            ground_truth=args.ground_truth,
                            progress=args.progress, max_ticks=args.max_ticks, **world)
    except ParameterError as err:
        fail(PROG, str(err))
    for text in result.warnings:  # after success: a failure prints its one error line only
        sys.stderr.write(f'{PROG}: warning: {text}\n')
    if not args.quiet:
        print(result.summary())
    return 0


def summary_table(outcomes: Sequence[Any]) -> str:
    """Return the per-bag table of a batch replay."""
    rows = []
    for o in outcomes:
        name = batch.bag_name(Path(o.item[0]))
        if not o.ok:
            rows.append([name, 'FAILED', '', '', '', '', '', '', '', o.error])
            continue
        r = o.value
        x, y, yaw = r.final_pose
        rows.append([name, 'ok', r.commands, r.ticks, f'{r.duration:.2f}', f'{r.distance:.3f}',
                     f'{x:.4f}', f'{y:.4f}', f'{yaw:.4f}', str(r.output)])
    return batch.format_table(['bag', 'status', 'commands', 'ticks', 'duration_s',
                               'distance_m', 'x_m', 'y_m', 'yaw_rad', 'output / error'], rows)


def _main_many(args: argparse.Namespace, values: Mapping[str, Any],
               world: Mapping[str, Any]) -> int:
    bags = batch.expand_inputs(args.bags)
    out_dir = batch.absolute(Path(args.output))  # workers may stand elsewhere
    names: Dict[str, Path] = {}
    for bag in bags:
        name = batch.bag_name(bag)
        if name in names:
            fail(PROG, f'{bag} and {names[name]} would both write {out_dir / name}: rename '
                 'one or replay them separately')
        names[name] = bag
    if out_dir.exists() and not out_dir.is_dir():
        fail(PROG, f'{out_dir}: not a directory (many bags need an output directory)')
    out_dir.mkdir(parents=True, exist_ok=True)
    items = [(str(bag), str(out_dir / batch.bag_name(bag))) for bag in bags]
    work = partial(replay_item, topic=args.topic, params=values, strict=args.strict,
                   overwrite=args.overwrite, compression=args.compression,
                   chunk_crc=args.chunk_crc, ground_truth=args.ground_truth, progress=False,
                   max_ticks=args.max_ticks, **world)
    outcomes = batch.run_batch(work, items, prog=PROG, jobs=args.jobs, scheduler=args.scheduler,
                               progress=args.progress)
    for o in outcomes:
        for text in (o.value.warnings if o.ok else []):
            sys.stderr.write(f'{PROG}: warning: {o.item[0]}: {text}\n')
    if not args.quiet:
        print(summary_table(outcomes))
    failed = [o for o in outcomes if not o.ok]
    if failed:
        fail(PROG, f'{len(failed)} of {len(outcomes)} bags failed (see the table); the others '
             f'were written to {out_dir}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
