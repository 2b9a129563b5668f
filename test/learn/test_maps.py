"""The learning maps: generated rooms and corridors, the atlas of several maps, free places."""

import math

from diffdrive_ros.core.world import World
from diffdrive_ros.learn.maps import Atlas, FREE, OCCUPIED, rooms_and_corridors
from diffdrive_ros.world.mapfile import load_map
from learn_helpers import ROOM
import numpy as np
import pytest


def _components(free: np.ndarray) -> int:
    """Count the 4-connected components of a boolean mask (flood fill, numpy only)."""
    label = np.zeros(free.shape, dtype=np.int64)
    count = 0
    for j, i in zip(*np.nonzero(free)):
        if label[j, i]:
            continue
        count += 1
        stack = [(j, i)]
        label[j, i] = count
        while stack:
            y, x = stack.pop()
            for ny, nx in ((y + 1, x), (y - 1, x), (y, x + 1), (y, x - 1)):
                if 0 <= ny < free.shape[0] and 0 <= nx < free.shape[1] and free[ny, nx] \
                        and not label[ny, nx]:
                    label[ny, nx] = count
                    stack.append((ny, nx))
    return count


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_generated_maps_are_seeded_walled_and_connected(seed: int) -> None:
    """Same seed same map; other seed other map; a closed outer wall; one free region."""
    g = rooms_and_corridors(seed, width=8.0, height=6.0, resolution=0.1, room_size=(1.5, 3.0))
    np.testing.assert_array_equal(g.values, rooms_and_corridors(
        seed, width=8.0, height=6.0, resolution=0.1, room_size=(1.5, 3.0)).values)
    assert not np.array_equal(g.values, rooms_and_corridors(
        seed + 10, width=8.0, height=6.0, resolution=0.1, room_size=(1.5, 3.0)).values)
    assert set(np.unique(g.values).tolist()) == {FREE, OCCUPIED}
    v = g.values
    assert (v[0] == OCCUPIED).all() and (v[-1] == OCCUPIED).all()
    assert (v[:, 0] == OCCUPIED).all() and (v[:, -1] == OCCUPIED).all()
    assert _components(v == FREE) == 1
    assert (g.width, g.height) == (80, 60)


def test_rooms_that_do_not_fit_are_refused() -> None:
    """A room larger than the map is refused in one line naming room_size."""
    with pytest.raises(ValueError, match='room_size'):
        rooms_and_corridors(0, width=4.0, height=4.0, room_size=(3.0, 5.0))


def test_one_map_is_its_own_atlas_in_its_own_frame() -> None:
    """A single map is used as is: the same grid object, poses in its map frame."""
    room = load_map(ROOM)
    atlas = Atlas([room], 0.27, 13.0)
    assert atlas.grid is room
    np.testing.assert_array_equal(atlas.to_atlas, [[0.0, 0.0, 0.0]])
    np.testing.assert_allclose(atlas.bounds[0], [[-2.5, -2.0], [2.5, 2.0]])


def test_samples_are_free_seeded_and_within_the_goal_distance() -> None:
    """Starts and goals clear of the walls by the radius, distance in range, from the seed."""
    room = load_map(ROOM)
    atlas = Atlas([room], 0.27, 13.0)
    world = World(room, 0.27)
    draws = [atlas.sample(np.random.default_rng(s), None, (1.0, 3.0)) for s in range(50)]
    for _, start, goal in draws:
        assert world.clearances(start[None])[0] >= 0.27 - 1e-9
        assert world.clearances(np.array([[goal[0], goal[1], 0.0]]))[0] >= 0.27 - 1e-9
        assert 1.0 <= math.dist(start[:2], goal) <= 3.0
    again = atlas.sample(np.random.default_rng(7), None, (1.0, 3.0))
    np.testing.assert_array_equal(again[1], draws[7][1])


def test_tiles_are_farther_apart_than_the_reach_and_map_back() -> None:
    """Two maps: no tile within ``reach`` of another; to_map inverts the placement."""
    a = rooms_and_corridors(0)
    room = load_map(ROOM)
    atlas = Atlas([a, room], 0.27, 13.0)
    (lo0, hi0), (lo1, hi1) = atlas.bounds
    gap = max(lo1[0] - hi0[0], lo1[1] - hi0[1], lo0[0] - hi1[0], lo0[1] - hi1[1])
    assert gap >= 13.0
    poses = np.array([[0.5, 0.25, 0.3], [-1.0, 1.5, -2.0]])
    inside = np.array([[0.5, 0.25, 0.3], [-1.0 + 2.5, 1.5 + 2.0, -2.0]])  # room: origin -2.5, -2
    atlas_poses = np.stack([atlas.to_atlas[0] + [0.5, 0.25, 0.3], atlas.to_atlas[1]
                            + [-1.0, 1.5, -2.0]])
    np.testing.assert_allclose(atlas.to_map(np.array([0, 1]), atlas_poses), poses, atol=1e-12)
    # the room's cell (i, j) sits at the tile's corner plus (i, j) cells
    cells = atlas.grid.to_cells(atlas_poses[1:, :2]) - atlas.grid.to_cells(atlas.bounds[1, :1])
    np.testing.assert_allclose(cells * room.resolution, inside[1:, :2], atol=1e-9)
    with pytest.raises(ValueError, match='resolution'):
        Atlas([a, rooms_and_corridors(0, resolution=0.1)], 0.27, 13.0)


def test_one_map_with_an_origin_yaw_is_off_beyond_its_rotated_rectangle() -> None:
    """A point in the yawed map's axis-aligned bounds but outside the map itself is off it."""
    from diffdrive_ros.core.grid import Grid
    grid = Grid(np.zeros((20, 100), dtype=np.int8), 0.1, (0.0, 0.0, math.pi / 4))  # 10 x 2 m
    atlas = Atlas([grid], 0.1, 1.0)
    inside = grid.to_map(np.array([[50.0, 10.0]]))  # the map's middle
    outside = grid.to_map(np.array([[50.0, 60.0]]))  # 4 m off its long side
    lo, hi = atlas.bounds[0]
    assert np.all(outside >= lo) and np.all(outside <= hi)  # within the axis-aligned bounds
    tiles = np.zeros(2, dtype=np.int64)
    assert atlas.off_map(tiles, np.concatenate([inside, outside])).tolist() == [False, True]


def test_an_atlas_beyond_its_cell_bound_is_one_line_before_any_allocation() -> None:
    """scan.range_max 10 km (a valid node value) spaces 9 tiles 200,000 cells apart: refused."""
    maps = [rooms_and_corridors(k) for k in range(9)]
    with pytest.raises(ValueError, match='scan.range_max') as err:
        Atlas(maps, 0.27, 1e4 + 1.54)
    assert '\n' not in str(err.value)


def test_maps_of_different_occupancy_rules_are_refused() -> None:
    """The atlas has one rule: a second map whose unknown cells block is not silently freed."""
    from diffdrive_ros.core.grid import Grid
    values = rooms_and_corridors(0).values
    known, unknown = Grid(values, 0.05), Grid(values, 0.05, unknown_occupied=True)
    with pytest.raises(ValueError, match='occupancy rule'):
        Atlas([known, unknown], 0.27, 14.0)


@pytest.mark.parametrize('kwargs, name', [
    ({'resolution': 0.0}, 'resolution'), ({'resolution': math.nan}, 'resolution'),
    ({'width': -5.0}, 'width'), ({'rooms': (5, 2)}, 'rooms'), ({'boxes': 10 ** 9}, 'boxes'),
    ({'width': 1e4, 'height': 1e4}, 'cells'), ({'corridor': math.inf}, 'corridor')])
def test_a_bad_generator_argument_is_one_line_before_any_work(kwargs, name) -> None:
    """A resolution of 0 raised ZeroDivisionError; boxes 10**9 looped; 10 km squared: 40 GB."""
    with pytest.raises(ValueError, match=name) as err:
        rooms_and_corridors(0, **kwargs)
    assert '\n' not in str(err.value)


@pytest.mark.parametrize('seed', [12, 25])
def test_boxes_never_close_a_corridor_to_a_body_narrower_than_it(seed: int) -> None:
    """A 0.8 m body (radius 0.4, corridors 1.2 m): two boxes at a corridor's mouth cut it off."""
    from learn_helpers import places_connected
    assert places_connected(rooms_and_corridors(seed), 0.4)
