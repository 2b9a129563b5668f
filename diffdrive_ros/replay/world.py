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
  replay, :meth:`diffdrive_ros.core.world.World.scan_due`: the first tick, then the first tick
  at or past each scan period), every robot in one :meth:`World.scan` call per scan tick, in
  tick order, so the seeded range noise draws what the live node draws.

The map itself is read by the command line (:mod:`diffdrive_ros.tools.replay`, with
:func:`diffdrive_ros.world.mapfile.load_map`): this library takes the
:class:`~diffdrive_ros.core.grid.Grid`.
"""

from typing import Any, Mapping, Optional, Sequence, Tuple

from diffdrive_ros.core.grid import Grid
from diffdrive_ros.core.world import World
from diffdrive_ros.params.fleet import placement_fix
from diffdrive_ros.params.world import scan_config
from diffdrive_ros.replay.commands import ReplayError
import numpy as np


def make_world(values: Mapping[str, Any], grid: Grid, names: Sequence[str],
               seeds: Sequence[int], poses: Any, source: str = 'the map',
               place: Optional[Tuple[float, float]] = None) -> World:
    """
    Build the world of a replay as the node builds it, and check the start poses.

    With ``place`` (no start poses given: the pitch and the smallest pitch of
    :func:`~diffdrive_ros.params.fleet.placement_pitch`) the robots are placed as the node
    places them (:meth:`World.place`: kept at ``poses`` if clear, else in free space, in
    :attr:`World.start_poses`).

    :param values: the node's typed parameter values (``footprint_radius``, ``scan.*``).
    :param grid: the map.
    :param names: the robots' names (``''``: the one robot of ``base_node``).
    :param seeds: each robot's noise seed.
    :param poses: ``(N, 3)`` start poses, in ``map``.
    :param source: what to call the map in errors (its file).
    :returns: the world, with no contact yet.
    :raises ReplayError: if a start pose puts a body inside an obstacle or another robot.
    :raises ParameterError: if the scan configuration is refused.
    """
    world = World(grid, values['footprint_radius'], len(names), scan_config(values),
                  list(seeds))
    if place is not None:
        try:
            poses = world.place(poses, *place)
        except ValueError as err:
            parameter = 'initial_pose' if list(names) == [''] else 'initial_poses'
            raise ReplayError(f'in map {source}: {err}: '
                              + placement_fix(parameter, len(names))) from None
    problems = world.start_problems(np.asarray(poses, dtype=float),
                                    [n or 'the robot' for n in names])
    if problems:
        more = f' (and {len(problems) - 1} more)' if len(problems) > 1 else ''
        raise ReplayError(f'in map {source}: {problems[0]}{more}')
    return world


def cast_scans(world: World, true_poses: Sequence[np.ndarray], ticks_ns: np.ndarray
               ) -> Tuple[np.ndarray, np.ndarray]:
    """
    Cast every robot's scans at the scan ticks, in tick order, from the true poses.

    :param world: the world the robots drove in (its scan schedule and noise streams advance
        from where the run left them: a world fresh from the simulation starts both).
    :param true_poses: per robot, the ``(T, 3)`` true pose of every tick.
    :param ticks_ns: the ``(T,)`` tick times, ns.
    :returns: ``(index, ranges)``: the scan ticks' indices ``(K,)`` and the ranges
        ``(N, K, B)``.
    """
    index = np.array([k for k, now in enumerate(np.asarray(ticks_ns).tolist())
                      if world.scan_due(now)], dtype=np.int64)
    poses = np.stack([np.asarray(p, dtype=float)[index] for p in true_poses])  # (N, K, 3)
    ranges = np.empty((poses.shape[0], index.size, world.beam_angles.size))
    for k in range(index.size):
        ranges[:, k] = world.scan(poses[:, k])
    return index, ranges
