"""
Replay with a map: the world of a replay, its scan ticks and its scans.

``replay BAG --map FILE`` runs the commands through the same core as a live ``base_node`` or
``fleet_node`` given that ``map``: the robots' bodies are discs of ``footprint_radius`` that
stop at contact (:class:`diffdrive_ros.core.world.World`, inside the simulators' step), and
every robot gets a ``scan``, cast from the true poses of the ticks a live node scans at.

- :func:`make_world`: the :class:`~diffdrive_ros.core.world.World` the node builds from its
  parameters (``footprint_radius``, ``scan.*``, one seed per robot as the encoder noise), with
  the start poses checked as the node checks them;
- :func:`cast_scans`: the scans, at the ticks a node scans at (the one schedule of nodes and
  replay, :meth:`diffdrive_ros.core.world.World.scans_due`: staggered, each robot at its own
  phase of the period, at the first tick at or past each of its scan times), the robots due at
  a tick in one :meth:`World.scan` call, in tick order, so the seeded range noise draws what
  the live node draws.

The map itself is read by the command line (:mod:`diffdrive_ros.tools.replay`, with
:func:`diffdrive_ros.world.mapfile.load_map`): this library takes the
:class:`~diffdrive_ros.core.grid.Grid`.
"""

from typing import Any, List, Mapping, Optional, Sequence, Tuple

from diffdrive_ros.core.grid import Grid
from diffdrive_ros.core.world import scan_turns, World
from diffdrive_ros.params.fleet import placement_fix
from diffdrive_ros.params.world import scan_config
from diffdrive_ros.replay.commands import ReplayError
import numpy as np


def make_world(values: Mapping[str, Any], grid: Grid, names: Sequence[str],
               seeds: Sequence[int], poses: Any, source: str = 'the map',
               place: Optional[Tuple[float, float]] = None,
               fleet: Optional[Sequence[str]] = None) -> World:
    """
    Build the world of a replay as the node builds it, and check the start poses.

    With ``place`` (no start poses given: the pitch and the smallest pitch of
    :func:`~diffdrive_ros.params.fleet.placement_pitch`) the robots are placed as the node
    places them (:meth:`World.place`: kept at ``poses`` if clear, else in free space, in
    :attr:`World.start_poses`).

    :param values: the node's typed parameter values (``footprint_radius``, ``scan.*``,
        ``publish_rate``: the ticks of the scan schedule).
    :param grid: the map.
    :param names: the robots' names (``''``: the one robot of ``base_node``).
    :param seeds: each robot's noise seed.
    :param poses: ``(N, 3)`` start poses, in ``map``.
    :param source: what to call the map in errors (its file).
    :param place: the pitches to place the robots at, if no start poses were given.
    :param fleet: the whole fleet the robots are part of (a glob replay of some of its
        robots: their scans keep their live turns, :func:`scan_turns`); None: the robots.
    :returns: the world, with no contact yet.
    :raises ReplayError: if a start pose puts a body inside an obstacle or another robot.
    :raises ParameterError: if the scan configuration is refused.
    """
    world = World(grid, values['footprint_radius'], len(names), scan_config(values),
                  list(seeds), values.get('publish_rate'), scan_turns(names, fleet),
                  slots=None if fleet is None else len(fleet))
    if place is not None:
        try:
            poses = world.place(poses, *place)
        except ValueError as err:
            parameter = 'initial_pose' if list(names) == [''] else 'initial_poses'
            raise ReplayError(f'in map {source}: {err}: '
                              + placement_fix(parameter, len(names))) from None
    problem = world.start_refusal(np.asarray(poses, dtype=float),
                                  [n or 'the robot' for n in names])
    if problem is not None:
        raise ReplayError(f'in map {source}: {problem}')
    return world


def cast_scans(world: World, true_poses: Sequence[np.ndarray], ticks_ns: np.ndarray
               ) -> Tuple[List[np.ndarray], List[np.ndarray]]:
    """
    Cast every robot's scans at its scan ticks, in tick order, from the true poses.

    :param world: the world the robots drove in (its scan schedule and noise streams advance
        from where the run left them: a world fresh from the simulation starts both).
    :param true_poses: per robot, the ``(T, 3)`` true pose of every tick.
    :param ticks_ns: the ``(T,)`` tick times, ns.
    :returns: ``(index, ranges)``: per robot, the indices ``(K_i,)`` of its scan ticks and
        the ranges ``(K_i, B)``.
    """
    poses = np.stack([np.asarray(p, dtype=float) for p in true_poses], axis=1)  # (T, N, 3)
    count = poses.shape[1]
    index: List[List[int]] = [[] for _ in range(count)]
    rows: List[List[np.ndarray]] = [[] for _ in range(count)]
    for k, now in enumerate(np.asarray(ticks_ns).tolist()):
        due = world.scans_due(now)
        if due.size:
            for i, ranges in zip(due.tolist(), world.scan(poses[k], due)):
                index[i].append(k)
                rows[i].append(ranges)
    beams = world.beam_angles.size
    return ([np.array(ix, dtype=np.int64) for ix in index],
            [np.array(r) if r else np.zeros((0, beams)) for r in rows])
