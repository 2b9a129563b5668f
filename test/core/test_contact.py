"""Disc robots stopping at contact (diffdrive_ros.core.contact), against closed forms."""

import math
import warnings

from diffdrive_ros.core import jit
from diffdrive_ros.core.contact import BACKOFF, edge_mask, map_entry, move_discs
from diffdrive_ros.core.grid import clearance, Grid, square_distance
from diffdrive_ros.core.integrators import exact
from hypothesis import given, HealthCheck, settings
from hypothesis import strategies as st
import numpy as np
import pytest

RES = 0.05
R = 0.2


def room(origin=(-2.5, -2.0, 0.0)) -> Grid:
    """Build the room of maps/room.yaml: free inside [-2.45, 2.45] x [-1.95, 1.95]."""
    values = np.zeros((80, 100), dtype=np.int8)
    values[0, :] = values[-1, :] = 100
    values[:, 0] = values[:, -1] = 100
    return Grid(values, RES, origin)


def test_head_on_stop_is_exact_to_a_micrometre() -> None:
    """Driving at the +x wall (inner face 2.45): the centre stops at 2.25, clearance >= 0."""
    g = room()
    m = move_discs(g, [[2.1, 0.3, 0.0]], [[2.4, 0.3, 0.0]], R)
    assert m.contact.tolist() == [True]
    assert m.poses[0, 0] == pytest.approx(2.25, abs=1e-3)
    gap = clearance(g, m.poses[:, :2], R)[0]
    assert 0.0 <= gap <= BACKOFF + 1e-12
    assert m.fraction[0] == pytest.approx(0.5, abs=1e-5)


def test_oblique_and_corner_stops() -> None:
    """At 30 degrees into the wall, and diagonally into the corner (2.25, 1.75)."""
    g = room()
    c, s = math.cos(math.pi / 6), math.sin(math.pi / 6)
    start = np.array([2.0, 0.0])
    m = move_discs(g, [[*start, 0.0]], [[*(start + 0.5 * np.array([c, s])), 0.0]], R)
    # the centre meets x = 2.25 after 0.25 / cos 30 along the chord
    np.testing.assert_allclose(m.poses[0, :2], start + 0.25 / c * np.array([c, s]), atol=1e-5)
    m = move_discs(g, [[2.0, 1.5, 0.0]], [[2.5, 2.0, 0.0]], R)
    np.testing.assert_allclose(m.poses[0, :2], [2.25, 1.75], atol=1e-5)
    assert clearance(g, m.poses[:, :2], R)[0] >= 0.0


def test_a_wall_corner_cell_is_rounded() -> None:
    """A lone cell: a disc passing its corner diagonally stops at distance R from the corner."""
    values = np.zeros((40, 40), dtype=np.int8)
    values[20, 20] = 100  # the square [1.0, 1.05]^2
    g = Grid(values, RES)
    d = np.array([1.0, 1.0]) / math.sqrt(2)
    start = np.array([1.0, 1.0]) - 0.5 * d
    m = move_discs(g, [[*start, 0.0]], [[*(start + 0.45 * d), 0.0]], R)
    assert np.hypot(*(m.poses[0, :2] - [1.0, 1.0])) == pytest.approx(R, abs=1e-5)


def test_turning_in_place_sliding_and_backing_out_stay_free() -> None:
    """At contact: a turn, a slide along the wall and a retreat are all taken in full."""
    g = room()
    at = move_discs(g, [[2.1, 0.0, 0.0]], [[2.4, 0.0, 0.0]], R).poses
    for end in ([at[0, 0], at[0, 1], 2.0],  # turn in place
                [at[0, 0], at[0, 1] + 0.3, 1.0],  # slide along the wall
                [at[0, 0] - 0.3, at[0, 1], 0.0]):  # back out
        m = move_discs(g, at, [end], R)
        assert m.fraction.tolist() == [1.0] and m.contact.tolist() == [False]
        np.testing.assert_array_equal(m.poses[0], end)
    pushed = move_discs(g, at, [[at[0, 0] + 0.1, at[0, 1], 0.0]], R)
    assert pushed.contact.tolist() == [True] and pushed.poses[0, 0] <= at[0, 0]


def test_free_steps_keep_the_integrators_pose_bit_for_bit() -> None:
    """A step that touches nothing returns the integrator's end pose unchanged."""
    start = np.array([[0.0, 0.0, 0.3], [1.0, 1.0, -2.0]])
    end = exact(start, np.array([0.5, 0.2]), np.array([1.0, -0.4]), 0.02)
    m = move_discs(room(), start, end, R)
    np.testing.assert_array_equal(m.poses, end)
    assert m.contact.tolist() == [False, False]


def test_two_discs_head_on_stop_at_touching() -> None:
    """Two discs closing at equal speed meet in the middle, 2 R apart."""
    m = move_discs(None, [[0.0, 0.0, 0.0], [1.0, 0.0, math.pi]],
                   [[0.5, 0.0, 0.0], [0.5, 0.0, math.pi]], R)
    assert m.contact.tolist() == [True, True]
    np.testing.assert_allclose(m.poses[:, 0], [0.5 - R, 0.5 + R], atol=1e-5)
    assert m.poses[1, 0] - m.poses[0, 0] >= 2 * R


def test_a_disc_driving_into_a_standing_one() -> None:
    """The mover stops at contact; the standing robot is not in contact (it did not move)."""
    m = move_discs(None, [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]],
                   [[0.9, 0.0, 0.0], [1.0, 0.0, 0.0]], [0.2, 0.3])
    assert m.contact.tolist() == [True, False]
    assert m.poses[0, 0] == pytest.approx(0.5, abs=1e-5)
    m = move_discs(None, [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]],
                   [[0.9, 0.0, 0.0], [1.0, 0.0, 0.0]], [0.2, 0.3], each_other=False)
    assert m.contact.tolist() == [False, False]


def test_a_chain_never_overlaps() -> None:
    """Three discs pushed together: after the stops no pair overlaps."""
    start = np.array([[0.0, 0.0, 0.0], [0.45, 0.0, 0.0], [0.9, 0.0, 0.0]])
    end = start + [[0.3, 0.0, 0.0], [0.0, 0.0, 0.0], [-0.3, 0.0, 0.0]]
    m = move_discs(None, start, end, R)
    gaps = np.diff(m.poses[:, 0])
    assert np.all(gaps >= 2 * R - 1e-9)


def test_a_body_placed_in_a_wall_may_leave_but_not_go_deeper() -> None:
    """Overlap already at the start: moving out is free, moving deeper is refused."""
    g = room()
    inside = [[2.35, 0.0, 0.0]]  # 0.1 m into the +x wall
    assert move_discs(g, inside, [[2.2, 0.0, 0.0]], R).fraction.tolist() == [1.0]
    m = move_discs(g, inside, [[2.4, 0.0, 0.0]], R)
    assert m.fraction.tolist() == [0.0] and m.poses[0, 0] == 2.35


def test_map_entry_is_infinite_for_free_chords() -> None:
    """No contact ahead: +inf, and a standing robot never touches."""
    s = map_entry(room(), np.array([[0.0, 0.0], [1.0, 1.0]]),
                  np.array([[0.1, 0.0], [1.0, 1.0]]), np.array([R, R]))
    assert s.tolist() == [math.inf, math.inf]


@pytest.mark.slow
def test_fifty_robots_driving_at_random_never_overlap() -> None:
    """50 discs in a map with racks, random commands at 10 Hz: clearance >= -1e-9 throughout."""
    rng = np.random.default_rng(11)
    values = np.zeros((200, 300), dtype=np.int8)
    values[0, :] = values[-1, :] = values[:, 0] = values[:, -1] = 100
    for y in (40, 80, 120, 160):
        values[y:y + 10, 30:140] = 100
        values[y:y + 10, 170:280] = 100
    g = Grid(values, RES, (0.0, 0.0, 0.0))
    poses = []
    while len(poses) < 50:
        p = np.array([rng.uniform(0.3, 14.7), rng.uniform(0.3, 9.7), rng.uniform(-3, 3)])
        if clearance(g, p[None, :2], R)[0] > 0 and all(
                math.hypot(*(p[:2] - q[:2])) > 2 * R for q in poses):
            poses.append(p)
    pose = np.array(poses)
    contacts = 0
    for _ in range(400):
        v = rng.uniform(-0.5, 1.5, 50)
        w = rng.uniform(-2.0, 2.0, 50)
        m = move_discs(g, pose, exact(pose, v, w, 0.1), R)
        pose = m.poses
        contacts += int(m.contact.sum())
        assert np.all(clearance(g, pose[:, :2], R, reach=RES) >= -1e-9)
        d = np.hypot(*(pose[:, None, :2] - pose[None, :, :2]).transpose(2, 0, 1))
        np.fill_diagonal(d, np.inf)
        assert d.min() >= 2 * R - 1e-9
    assert contacts > 0


@pytest.mark.slow
def test_fifty_robots_for_a_minute_in_the_warehouse() -> None:
    """
    50 robots at random in maps/warehouse.yaml, one simulated minute of move_discs alone.

    The issue's ten minutes run through the whole fleet and world in
    ``test/core/test_world.py``; here the contact solver alone, with every tick checked.
    """
    from pathlib import Path

    from diffdrive_ros.world.mapfile import load_map

    g = load_map(Path(__file__).resolve().parents[2] / 'maps' / 'warehouse.yaml')
    rng = np.random.default_rng(12)
    poses = []
    while len(poses) < 50:
        p = np.array([rng.uniform(0.3, 29.7), rng.uniform(0.3, 19.7), rng.uniform(-3, 3)])
        if clearance(g, p[None, :2], R, reach=RES)[0] > 0 and all(
                math.hypot(*(p[:2] - q[:2])) > 2 * R for q in poses):
            poses.append(p)
    pose = np.array(poses)
    v = rng.uniform(0.2, 1.0, 50)
    w = np.zeros(50)
    contacts = 0
    for k in range(600):  # 10 Hz for 60 s; a new random command every 2 s
        if k % 20 == 0:
            v = rng.uniform(-0.3, 1.0, 50)
            w = rng.uniform(-1.5, 1.5, 50)
        m = move_discs(g, pose, exact(pose, v, w, 0.1), R)
        pose = m.poses
        contacts += int(m.contact.sum())
        assert np.all(clearance(g, pose[:, :2], R, reach=RES) >= -1e-9)
        d = np.hypot(*(pose[:, None, :2] - pose[None, :, :2]).transpose(2, 0, 1))
        np.fill_diagonal(d, np.inf)
        assert d.min() >= 2 * R - 1e-9
    assert contacts > 0


def test_testing_the_boundary_cells_only_gives_the_same_motion() -> None:
    """edges=edge_mask(...): thick obstacles lose their inner cells, the motion stays (1e-12)."""
    from diffdrive_ros.core.contact import edge_mask

    rng = np.random.default_rng(5)
    values = np.zeros((120, 160), dtype=np.int8)
    values[20:60, 30:90] = 100  # a thick block, and a few scattered cells
    values[rng.integers(0, 120, 200), rng.integers(0, 160, 200)] = 100
    g = Grid(values, RES, (0.0, 0.0, 0.3))
    edges = edge_mask(g.occupied)
    assert edges.sum() < 0.5 * g.occupied.sum()
    assert not edges[30:50, 40:80].any() and edges[20, 30:90].all()
    start = np.column_stack([rng.uniform(-1, 8, 400), rng.uniform(-1, 7, 400),
                             rng.uniform(-3, 3, 400)])
    end = start + np.column_stack([rng.uniform(-0.6, 0.6, (400, 2)), rng.uniform(-1, 1, 400)])
    plain = move_discs(g, start, end, R, each_other=False)
    fast = move_discs(g, start, end, R, each_other=False, edges=edges)
    np.testing.assert_allclose(fast.fraction, plain.fraction, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast.poses, plain.poses, rtol=0, atol=1e-12)
    assert 50 < int((plain.fraction < 1).sum())
    overlapping = clearance(g, start[:, :2], R) < 0  # placed in or at the cells: leave only
    assert overlapping.sum() > 20 and not np.all(plain.fraction[overlapping] == 0)


@pytest.mark.filterwarnings('error::RuntimeWarning')  # non-finite starts: no nan arithmetic
@pytest.mark.skipif(not jit.available('contact_jit'), reason='numba cannot be imported here')
@pytest.mark.parametrize('boundary', [False, True], ids=['all cells', 'edges'])
def test_numba_and_numpy_give_the_same_first_contact(boundary: bool) -> None:
    """contact_jit's kernel against map_entry's numpy path: equal, bit for bit, on every chord."""
    from diffdrive_ros.core.contact import edge_mask

    rng = np.random.default_rng(8)
    values = np.zeros((120, 160), dtype=np.int8)
    values[20:60, 30:90] = 100
    values[rng.integers(0, 120, 300), rng.integers(0, 160, 300)] = 100
    g = Grid(values, RES, (0.0, 0.0, 0.3))
    edges = edge_mask(g.occupied) if boundary else None
    n = 3000  # some start outside the grid, some inside the cells, some do not move
    start = np.column_stack([rng.uniform(-1, 8, n), rng.uniform(-1, 7, n)])
    step = rng.normal(0.0, 1.0, (n, 2)) * rng.choice([0.0, 0.01, 0.1, 0.6], (n, 1))
    radius = rng.uniform(0.02, 0.4, n)
    start[:3] = [[np.nan, 1.0], [2.0, np.inf], [3.0, 3.0]]
    numpy_s = map_entry(g, start, start + step, radius, edges, jit=False)
    numba_s = map_entry(g, start, start + step, radius, edges, jit=True)
    np.testing.assert_array_equal(numba_s, numpy_s)
    assert 300 < np.isfinite(numpy_s).sum() < n - 300  # contacts, free chords and overlaps
    assert (numpy_s == 0.0).sum() > 20


def test_turning_while_pressing_against_a_wall_is_free() -> None:
    """Against the +x wall, v = 0.1 m/s and w = 1 rad/s for 1 s at 50 Hz: the yaw reaches 1."""
    g = room()
    pose = move_discs(g, [[2.1, 0.0, 0.0]], [[2.4, 0.0, 0.0]], R).poses
    for _ in range(50):
        pose = move_discs(g, pose, exact(pose, np.array([0.1]), np.array([1.0]), 0.02), R).poses
        assert clearance(g, pose[:, :2], R)[0] >= 0.0
    assert pose[0, 2] == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize('order', [(0, 1, 2), (2, 1, 0), (1, 2, 0)], ids=str)
def test_a_queue_behind_a_wall_closes_up_to_a_micrometre(order: tuple) -> None:
    """Three robots at 1 m/s, 50 Hz, towards the +x wall: the wall cuts the first, all touch."""
    g = room()
    gap = 2 * R + 1e-3  # 1 mm between bodies; the first is 5 mm from the wall
    x = np.array([2.245, 2.245 - gap, 2.245 - 2 * gap])
    start = np.column_stack([x, np.zeros(3), np.zeros(3)])[list(order)]
    end = start + [0.02, 0.0, 0.0]
    m = move_discs(g, start, end, R)
    back = np.argsort(order)
    xs = m.poses[back, 0]
    assert 0.0 <= clearance(g, m.poses[back[:1], :2], R)[0] <= 1e-6 + 1e-12
    np.testing.assert_array_less(xs[1:] - xs[:-1], 0.0)
    assert np.all(np.abs(np.diff(xs)) - 2 * R <= 1e-6 + 1e-9)
    assert np.all(np.abs(np.diff(xs)) - 2 * R >= -1e-9)


def test_a_body_in_a_thin_wall_does_not_cross_it() -> None:
    """A disc 5 cm into a 5 cm wall, stepping to a clear place beyond it, stays put."""
    values = np.zeros((40, 60), dtype=np.int8)
    values[:, 20] = 100  # the wall x in [1.0, 1.05]
    g = Grid(values, RES)
    m = move_discs(g, [[0.85, 1.0, 0.0]], [[1.25, 1.0, 0.0]], R)
    assert m.poses[0, 0] <= 0.85 + 1e-12


def test_two_overlapping_discs_do_not_swap_sides() -> None:
    """Centres 0.3 m apart with radii 0.2: exchanging places is refused, they stay apart."""
    m = move_discs(None, [[0.0, 0.0, 0.0], [0.3, 0.0, 0.0]],
                   [[0.3, 0.0, 0.0], [0.0, 0.0, 0.0]], R)
    assert m.poses[1, 0] - m.poses[0, 0] >= 0.3 - 1e-12


# --- properties over random maps, fleets and steps (hypothesis) -------------------------------

SIDE = 40  # cells of the random maps: 2 m x 2 m at RES


def _segment_square(p: np.ndarray, q: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """
    Exact distance from the segments ``p q`` to the unit squares ``(i, j)`` (cells), by cases.

    0 where a segment meets a square (slab test); else the nearest of the two ends to the
    square and of the four corners to the segment (two disjoint convex sets are nearest at a
    vertex of one of them).
    """
    d = q - p
    with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
        t = []
        for k, lo in ((0, i), (1, j)):
            flat = d[..., k] == 0.0
            t1 = np.where(flat, -np.inf, (lo - p[..., k]) / d[..., k])
            t2 = np.where(flat, np.inf, (lo + 1.0 - p[..., k]) / d[..., k])
            inside = (p[..., k] >= lo) & (p[..., k] <= lo + 1.0)
            t.append((np.where(flat, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2)),
                      np.where(flat, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))))
    t_in = np.maximum(np.maximum(t[0][0], t[1][0]), 0.0)
    t_out = np.minimum(np.minimum(t[0][1], t[1][1]), 1.0)
    best = np.minimum(square_distance(p[..., 0], p[..., 1], i, j),
                      square_distance(q[..., 0], q[..., 1], i, j))
    dd = np.maximum((d * d).sum(axis=-1), 1e-300)
    for cx, cy in ((0, 0), (1, 0), (0, 1), (1, 1)):
        cx_, cy_ = i + cx - p[..., 0], j + cy - p[..., 1]
        u = np.clip((cx_ * d[..., 0] + cy_ * d[..., 1]) / dd, 0.0, 1.0)
        best = np.minimum(best, np.hypot(cx_ - u * d[..., 0], cy_ - u * d[..., 1]))
    return np.where(t_in <= t_out, 0.0, best)


def _path_clearance(g: Grid, p: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Clearance (m) of discs ``r`` swept along the segments ``p q`` (m) to every cell."""
    jj, ii = np.nonzero(g.occupied)
    if ii.size == 0:
        return np.full(p.shape[0], np.inf)
    a, b = g.to_cells(p)[:, None, :], g.to_cells(q)[:, None, :]
    d = _segment_square(a, b, ii[None, :].astype(float), jj[None, :].astype(float))
    return d.min(axis=1) * g.resolution - r


def _depth(g: Grid, p: np.ndarray) -> np.ndarray:
    """Return the distance (cells) from points (cells) to the nearest cell not occupied."""
    jj, ii = np.nonzero(~g.occupied)
    d = square_distance(p[:, 0, None], p[:, 1, None], ii[None, :].astype(float),
                        jj[None, :].astype(float)).min(axis=1, initial=np.inf)
    outside = np.maximum(np.minimum(np.minimum(p[:, 0], g.width - p[:, 0]),
                                    np.minimum(p[:, 1], g.height - p[:, 1])), 0.0)
    return np.minimum(d, outside)


def _check_buried(g: Grid, a: np.ndarray, b: np.ndarray) -> None:
    """Check a buried centre (m): never deeper along its path (sampled), once out never in."""
    ca, cb = g.to_cells(a), g.to_cells(b)
    pts = ca + np.linspace(0.0, 1.0, 401)[:, None] * (cb - ca)
    depth = _depth(g, pts)
    eps = 1e-9 / g.resolution
    assert np.all(depth <= depth[0] + 2.5 * eps)  # the pieces are grown by 2 TOLERANCE
    inside = g.occupied_at_cells(np.floor(pts[:, 0]), np.floor(pts[:, 1])) & (depth > eps)
    out = np.flatnonzero(~g.occupied_at_cells(np.floor(pts[:, 0]), np.floor(pts[:, 1])))
    if out.size:
        assert not inside[out[0]:].any()


def _pair_gap(a, d, s, i, j) -> float:
    """Return the exact least centre distance of robots i and j (each to its stop, one clock)."""
    ts = sorted({0.0, float(s[i]), float(s[j]), 1.0})

    def rel(t: float) -> np.ndarray:
        return (a[i] + min(t, s[i]) * d[i]) - (a[j] + min(t, s[j]) * d[j])

    best = math.inf
    for t0, t1 in zip(ts[:-1], ts[1:]):
        p, q = rel(t0), rel(t1)
        e = q - p
        ee = float(e @ e)
        u = 0.0 if ee == 0.0 else min(max(-float(p @ e) / ee, 0.0), 1.0)
        best = min(best, float(np.hypot(*(p + u * e))), float(np.hypot(*p)), float(np.hypot(*q)))
    return best


def _check_motion(g, start, end, radius, m) -> None:
    """Check the three rules (heading free, never deeper nor through, as far as allowed)."""
    n = start.shape[0]
    a, d = start[:, :2], end[:, :2] - start[:, :2]
    length = np.hypot(d[:, 0], d[:, 1])
    s = m.fraction
    assert np.all((s >= 0.0) & (s <= 1.0))
    np.testing.assert_array_equal(m.poses[:, 2], end[:, 2])  # the heading is never cut
    free = s == 1.0
    np.testing.assert_array_equal(m.poses[free], end[free])  # bit for bit
    np.testing.assert_array_equal(m.contact, (s < 1.0) & (length > 0.0))
    xy = m.poses[:, :2]
    if g is not None:
        c0 = clearance(g, a, radius, reach=2.0)
        swept = _path_clearance(g, a, xy, radius)
        buried = g.is_occupied(a)
        for k in np.flatnonzero(buried):
            _check_buried(g, a[k], xy[k])
        ok = ~buried
        assert np.all(swept[ok] >= np.minimum(c0[ok], 0.0) - 1e-9)  # never deeper, not through
    g0 = np.hypot(*(a[:, None] - a[None, :]).transpose(2, 0, 1))
    rr = radius[:, None] + radius[None, :]
    keep = np.where(g0 < rr - 1e-9, g0, rr)
    for i in range(n):
        for j in range(i + 1, n):
            assert _pair_gap(a, d, s, i, j) >= keep[i, j] - 1e-9
    # as far as allowed: 2 um past its stop, each cut robot would touch the map or a robot
    # (alone, or with the robot it met, both closing: they stop together, one clock)
    ahead = np.where(length > 0.0, np.minimum(s + 3e-6 / np.maximum(length, 1e-300), 1.0), s)
    for i in np.flatnonzero(s < 1.0):
        if length[i] < 1e-12 or g is not None and g.is_occupied(a[i:i + 1])[0]:
            continue  # buried, or too short a step to go 3 um further
        further = s.copy()
        further[i] = ahead[i]
        both = np.where(s < 1.0, ahead, s)
        blocked = any(min(_pair_gap(a, d, further, i, j),
                          _pair_gap(a, d, np.where(np.arange(n) == j, both, further), i, j))
                      < keep[i, j] + 1e-9 for j in range(n) if j != i)
        if g is not None:
            p = a[i:i + 1] + s[i] * d[i:i + 1]
            q = a[i:i + 1] + further[i] * d[i:i + 1]
            near = _path_clearance(g, p, q, radius[i:i + 1])[0]
            blocked |= bool(near < min(c0[i], 0.0) + 1e-9)
        assert blocked, f'robot {i} stopped at {s[i]} with nothing in its way'


@st.composite
def worlds(draw):
    """Draw a 2 m room with random blocks, and 1 to 6 discs (scattered, or a crowd) stepping."""
    values = np.zeros((SIDE, SIDE), dtype=np.int8)
    if draw(st.booleans()):
        values[0, :] = values[-1, :] = values[:, 0] = values[:, -1] = 100
    for _ in range(draw(st.integers(0, 3))):
        x, y = draw(st.integers(0, SIDE - 1)), draw(st.integers(0, SIDE - 1))
        w, h = draw(st.integers(1, 6)), draw(st.integers(1, 6))
        values[y:y + h, x:x + w] = 100
    grid = Grid(values, RES) if values.any() or draw(st.booleans()) else None
    n = draw(st.integers(1, 6))
    if draw(st.booleans()):  # a crowd: a row or a block of discs about touching
        r = draw(st.floats(0.05, 0.2))
        radius = np.full(n, r)
        pitch = 2 * r + draw(st.sampled_from([0.0, 1e-6, 1e-3, 0.01]))
        cols = draw(st.integers(1, n))
        x0, y0 = draw(st.floats(0.2, 1.0)), draw(st.floats(0.2, 1.0))
        jitter = st.floats(-2e-3, 2e-3)
        start = np.array([[x0 + pitch * (k % cols) + draw(jitter),
                           y0 + pitch * (k // cols) + draw(jitter), 0.0] for k in range(n)])
        heading = draw(st.floats(-math.pi, math.pi))
        speed = [draw(st.floats(0.0, 0.05)) for _ in range(n)]
        spread = draw(st.floats(0.0, 0.5))
        step = np.array([[v * math.cos(heading + spread * draw(st.floats(-1.0, 1.0))),
                          v * math.sin(heading + spread * draw(st.floats(-1.0, 1.0))),
                          draw(st.floats(-1.0, 1.0))] for v in speed])
        return grid, start, start + step, radius
    coord = st.floats(0.0, SIDE * RES, allow_nan=False)
    start = np.array([[draw(coord), draw(coord), draw(st.floats(-3.0, 3.0))]
                      for _ in range(n)])
    scale = draw(st.sampled_from([0.0, 1e-4, 0.02, 0.1, 0.5]))
    step = np.array([[draw(st.floats(-1.0, 1.0)) * scale, draw(st.floats(-1.0, 1.0)) * scale,
                      draw(st.floats(-1.0, 1.0))] for _ in range(n)])
    radius = np.array([draw(st.floats(0.05, 0.25)) for _ in range(n)])
    return grid, start, start + step, radius


@settings(max_examples=300, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(worlds(), st.booleans())
def test_random_worlds_keep_the_three_rules(world, compiled: bool) -> None:
    """Random maps, fleets and steps: free turns, never deeper or through, as far as allowed."""
    g, start, end, radius = world
    use_jit = compiled and jit.available('contact_jit')
    edges = None if g is None else edge_mask(g.occupied)
    m = move_discs(g, start, end, radius, edges=edges, jit=use_jit)
    _check_motion(g, start, end, radius, m)
    if g is not None:  # every cell or the boundary cells, either engine: the same motion
        other = move_discs(g, start, end, radius, jit=not use_jit and jit.available('contact_jit'))
        np.testing.assert_array_equal(other.fraction, m.fraction)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.permutations(range(5)), st.lists(st.floats(0.0, 5e-3), min_size=5, max_size=5),
       st.lists(st.floats(1e-3, 0.03), min_size=5, max_size=5), st.floats(-0.5, 0.5),
       st.floats(-0.3, 0.3))
def test_queues_behind_a_wall_close_up(order, gaps, steps, y, angle) -> None:
    """Five robots in a row driving at the +x wall, in any list order, at any speeds."""
    g = room()
    x = 2.25 - np.cumsum(np.array(gaps) + np.r_[0.0, np.full(4, 2 * R)])
    start = np.column_stack([x, np.full(5, y), np.zeros(5)])[list(order)]
    step = np.array(steps)[list(order)]
    end = start + np.column_stack([step * math.cos(angle), step * math.sin(angle), np.zeros(5)])
    m = move_discs(g, start, end, np.full(5, R))
    _check_motion(g, start, end, np.full(5, R), m)
    head = list(order).index(0)
    if m.fraction[head] < 1.0:  # the wall stopped the first: it is at the wall
        assert clearance(g, m.poses[head:head + 1, :2], R)[0] <= BACKOFF + 1e-9


ENGINES = [False] + ([True] if jit.available('contact_jit') else [])


@pytest.mark.parametrize('compiled', ENGINES, ids=lambda c: 'numba' if c else 'numpy')
def test_a_step_far_beyond_the_map_is_cut_at_the_wall_and_harms_no_other(compiled: bool) -> None:
    """
    A finite but absurd step (1e10 m, 1e19 m, from -1e5 m): the wall stops it, others go on.

    Failed before: numpy tried to allocate 1.46 TiB (a box of cells as long as the step), the
    compiled kernel overflowed its cell indices and crashed the process (SIGSEGV).
    """
    g = room()
    start = [[0.5, 0.0, 0.0], [0.0, 0.5, 0.0], [-1e5, -0.5, 0.0]]
    with warnings.catch_warnings():
        warnings.simplefilter('error')  # and no RuntimeWarning (overflow) either
        move_discs(g, [[1e300, 0.0, 0.0], start[1]], [[-1e300, 0.0, 0.0], start[1]], R,
                   jit=compiled)
    for far in (1e10, 1e19, 1e300):
        end = [[far, 0.0, 1.0], [0.3, 0.5, 0.0], [1e5, -0.5, 0.0]]
        m = move_discs(g, start, end, R, jit=compiled)
        np.testing.assert_allclose(m.poses[0], [2.25, 0.0, 1.0], atol=2 * BACKOFF)
        np.testing.assert_array_equal(m.poses[1], end[1])
        # from far outside, the chord meets the -x wall first: the body stops at its outer face
        np.testing.assert_allclose(m.poses[2, :2], [-2.5 - R, -0.5], atol=1e-5)


def test_one_long_step_does_not_widen_every_robots_box_of_cells() -> None:
    """
    200 robots and one 30 m step: numpy's boxes of cells stay small (peak below 64 MiB).

    Failed before: every robot got the long chord's box of cells (about 600 MiB at the peak).
    """
    import tracemalloc

    g = room()
    # along the +y wall, where the free field skips none of them
    start = np.column_stack([np.linspace(-2.2, 2.2, 200), np.full(200, 1.9), np.zeros(200)])
    end = start + [0.01, 0.0, 0.0]
    end[0, :2] = [30.0, 0.0]
    tracemalloc.start()
    try:
        m = move_discs(g, start, end, 0.0, each_other=False, jit=False)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 64 << 20
    assert m.poses[0, 0] == pytest.approx(2.45, abs=2 * BACKOFF)
    assert move_discs(g, start, end, 0.0, each_other=False, jit=False).fraction.tolist() == \
        m.fraction.tolist()


def _thick_wall() -> Grid:
    """Build a 2 m x 2 m map with a wall 10 cells (0.5 m) thick: x in [1.0, 1.5)."""
    values = np.zeros((40, 40), dtype=np.int8)
    values[:, 20:30] = 100
    return Grid(values, RES)


@pytest.mark.parametrize('compiled', ENGINES, ids=lambda c: 'numba' if c else 'numpy')
def test_a_centre_dropped_into_a_wall_gets_out_by_the_shallow_side(compiled: bool) -> None:
    """
    A new map puts a centre 2 cm into a 50 cm wall: it backs out west, never goes deeper.

    Failed before: a centre inside an occupied cell only turned, tick after tick, forever.
    """
    g = _thick_wall()
    start = [[1.02, 1.0, 0.0]] * 4
    end = [[0.9, 1.0, 0.5],  # out west: free to the face, then on
           [1.1, 1.0, 0.5],  # deeper east: refused
           [1.02, 1.3, 0.5],  # along the wall at its depth: free
           [0.99, 1.03, 0.5]]  # out and on, diagonally
    m = move_discs(g, start, end, R, each_other=False, jit=compiled)
    np.testing.assert_array_equal(m.poses[0], end[0])
    assert m.fraction[1] <= 1e-6 and m.poses[1, 2] == 0.5
    np.testing.assert_array_equal(m.poses[2], end[2])
    np.testing.assert_array_equal(m.poses[3], end[3])


@pytest.mark.parametrize('compiled', ENGINES, ids=lambda c: 'numba' if c else 'numpy')
def test_a_buried_centre_goes_no_deeper_and_crosses_no_wall(compiled: bool) -> None:
    """
    Its depth (distance to the nearest cell not occupied) never grows along the chord.

    Through the wall is refused where the middle is deeper than the start; leaving and driving
    into the next cell (an obstacle of its own) stops at that cell's face.
    """
    g = _thick_wall()
    m = move_discs(g, [[1.03, 1.0, 0.0]], [[1.6, 1.0, 0.0]], R, each_other=False, jit=compiled)
    assert m.poses[0, 0] <= 1.03 + 1e-6
    # 5 cells deep, a 1 cm step: no free cell within the step and 2 cells, it only turns
    m = move_discs(g, [[1.25, 1.0, 0.0]], [[1.24, 1.0, 0.5]], R, each_other=False, jit=compiled)
    assert m.poses[0].tolist() == [1.25, 1.0, 0.5]
    values = np.zeros((40, 40), dtype=np.int8)
    values[20, 20] = values[20, 23] = 100  # two lone cells: [1.0, 1.05) and [1.15, 1.2) in x
    g = Grid(values, RES)
    m = move_discs(g, [[1.04, 1.025, 0.0]], [[1.3, 1.025, 0.0]], R, each_other=False,
                   jit=compiled)
    assert m.poses[0, 0] == pytest.approx(1.15, abs=2 * BACKOFF)
    assert m.poses[0, 0] <= 1.15


def test_one_fast_robot_does_not_pair_every_robot_with_every_other() -> None:
    """
    3000 robots 1 m apart, one of them stepping 1e6 m: the candidates stay O(R) (peak < 16 MiB).

    Failed before: the sweep's window was the longest step for every robot, 4.5 million
    candidate pairs (about 2 s and 300 MiB); the pairs found are the same.
    """
    import tracemalloc

    from diffdrive_ros.core.contact import near_pairs

    side = np.arange(60.0)
    start = np.column_stack([np.repeat(side, 50), np.tile(side[:50], 60)])
    end = start + [0.01, 0.0]
    end[0] = [1e6, 0.5]
    radius = np.full(start.shape[0], 0.2)
    tracemalloc.start()
    try:
        i, j, keep = near_pairs(start, end, radius)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 16 << 20
    # the fast robot may meet any other (its step bounds it); no other two robots come near
    assert np.all(i == 0) and j.size == start.shape[0] - 1 and np.all(keep == 0.4)


def _all_pairs(start: np.ndarray, end: np.ndarray, radius: np.ndarray) -> tuple:
    """Every pair ``i < j`` of finite robots, one by one: the reference of the broad phase."""
    from diffdrive_ros.core.contact import TOLERANCE

    step = np.hypot(*(end - start).T)
    ok = np.isfinite(start).all(axis=1) & np.isfinite(step)
    n = start.shape[0]
    out = []
    for i0 in range(0, n, 256):  # rows of 256 robots against every later one
        i, j = np.nonzero(np.arange(i0, min(i0 + 256, n))[:, None] < np.arange(n)[None, :])
        i += i0
        keep = ok[i] & ok[j]
        i, j = i[keep], j[keep]
        gap = np.hypot(*(start[i] - start[j]).T)
        rr = radius[i] + radius[j]
        near = gap < rr + step[i] + step[j] + TOLERANCE
        out.append((i[near], j[near], np.where(gap < rr - TOLERANCE, gap, rr)[near]))
    return tuple(np.concatenate(part) for part in zip(*out))


def _fleets(seed: int, count: int = 240):
    """Seeded random fleets: scattered, dense clusters, overlapping, on a lattice, far apart."""
    rng = np.random.default_rng(seed)
    for k in range(count):
        n = int(rng.integers(2, 90))
        kind = k % 5
        if kind == 0:  # scattered over a room
            a = rng.uniform(0.0, 4.0, (n, 2))
        elif kind == 1:  # a dense cluster, many overlapping at the start
            a = rng.normal(1.0, 0.15, (n, 2))
        elif kind == 2:  # a lattice: columns and rows share a coordinate, some coincide
            a = np.round(rng.uniform(0.0, 4.0, (n, 2)) * 2.0) / 2.0
        elif kind == 3:  # two clusters a kilometre apart
            a = rng.uniform(-1e3, 1e3, (n, 2))
            a[:n // 2] = rng.uniform(0.0, 1.0, (n // 2, 2))
        else:  # at the map's edge and beyond it
            a = np.column_stack([rng.uniform(-0.3, 0.3, n), rng.uniform(0.0, SIDE * RES, n)])
        radius = rng.uniform(0.0, 0.3, n) if k % 3 else np.full(n, 0.27)
        b = a + rng.normal(0.0, [0.0, 1e-3, 0.012, 0.1, 1.0][k % 5 if k % 2 else 2], (n, 2))
        if k % 7 == 0:
            b[0] = [1e6, 0.5]  # one absurdly long step
        if k % 11 == 0 and n > 3:
            b[1], a[2] = [np.inf, 0.0], [np.nan, 0.0]  # non-finite: never paired
        yield a, b, radius


@pytest.mark.parametrize('compiled', ENGINES, ids=lambda c: 'numba' if c else 'numpy')
def test_the_broad_phase_lists_the_pairs_of_all_pairs(compiled: bool) -> None:
    """Random fleets (clusters, overlaps, radii, lattices, far apart): the pairs one by one."""
    from diffdrive_ros.core.contact import near_pairs

    for a, b, radius in _fleets(28):
        got, want = near_pairs(a, b, radius, compiled), _all_pairs(a, b, radius)
        for g, w in zip(got, want):
            np.testing.assert_array_equal(g, w)


@pytest.mark.parametrize('compiled', ENGINES, ids=lambda c: 'numba' if c else 'numpy')
def test_the_broad_phase_gives_the_contacts_of_all_pairs(compiled: bool, monkeypatch) -> None:
    """
    Random fleets on a map, some overlapping at the start: the motion of all pairs, bit for bit.

    The reference lists every pair (``i < j``) of the fleet with finite poses, each with the
    distance it keeps.
    """
    from diffdrive_ros.core import contact

    values = np.zeros((SIDE, SIDE), dtype=np.int8)
    values[0, :] = values[:, 0] = values[12:15, 10:30] = 100
    g = Grid(values, RES)
    rng = np.random.default_rng(7)
    for a, b, radius in _fleets(29, 60):
        heading = rng.uniform(-math.pi, math.pi, (a.shape[0], 1))
        start, end = np.column_stack([a, heading]), np.column_stack([b, heading + 0.01])
        got = move_discs(g, start, end, radius, jit=compiled)
        with monkeypatch.context() as patch:
            i, j = np.triu_indices(a.shape[0], 1)
            ok = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
            i, j = i[ok[i] & ok[j]], j[ok[i] & ok[j]]  # a robot with no finite pose stays
            gap = np.hypot(*(a[i] - a[j]).T)
            rr = radius[i] + radius[j]
            every = (i, j, np.where(gap < rr - contact.TOLERANCE, gap, rr))
            patch.setattr(contact, 'near_pairs', lambda *args: every)
            want = move_discs(g, start, end, radius, jit=compiled)
        np.testing.assert_array_equal(got.fraction, want.fraction)
        np.testing.assert_array_equal(got.poses, want.poses)


def test_a_lattice_fleet_is_not_paired_column_by_column() -> None:
    """
    4000 robots 1 m apart on a lattice: the broad phase's candidates stay O(R) (peak < 4 MiB).

    Failed before: the sweep along x paired every robot with its whole column (400 000
    candidates, a peak of 19 MiB, and 9 ms a step for 3000 robots); the pairs are the same.
    """
    import tracemalloc

    from diffdrive_ros.core.contact import near_pairs

    side = np.arange(100.0)
    start = np.column_stack([np.repeat(side[:40], 100), np.tile(side, 40)])
    start[::7, 1] += 0.65  # every seventh overlaps the one above it
    end = start + [0.01, 0.0]
    radius = np.full(start.shape[0], 0.2)
    tracemalloc.start()
    try:
        i, j, keep = near_pairs(start, end, radius)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 4 << 20
    want = _all_pairs(start, end, radius)
    for g, w in zip((i, j, keep), want):
        np.testing.assert_array_equal(g, w)
    assert i.size > 0


def _tested(monkeypatch) -> list:
    """Spy on the narrow phase against the map: the number of chords it is given, per call."""
    from diffdrive_ros.core import contact

    counts = []
    for name in ('_cells_entry', '_buried_exit'):
        real = getattr(contact, name)

        def spy(grid, a, *args, real=real):
            counts.append(a.shape[0])
            return real(grid, a, *args)
        monkeypatch.setattr(contact, name, spy)
    return counts


@pytest.mark.parametrize('compiled', ENGINES, ids=lambda c: 'numba' if c else 'numpy')
def test_only_bodies_that_can_reach_a_wall_this_step_are_tested(compiled: bool,
                                                                monkeypatch) -> None:
    """
    Bodies whose clearance to a straight wall exceeds their step by a cell skip the narrow phase.

    Along a wall the free field of the start cell is the clearance plus the radius, less under
    a cell, rounded up to whole cells. Failed before: a margin of one more cell sent the bodies
    1 to 2 cells beyond their step to the narrow phase (7 of these 60).
    """
    g = room()
    rng = np.random.default_rng(3)
    n = 60
    step = rng.uniform(0.0, 0.012, n)
    clear = step + rng.uniform(1.0, 8.0, n) * RES  # clearance to the +x wall's face, 2.45
    start = np.column_stack([2.45 - R - clear, rng.uniform(-1.0, 1.0, n), np.zeros(n)])
    heading = rng.uniform(-math.pi, math.pi, n)
    end = start + np.column_stack([step * np.cos(heading), step * np.sin(heading), np.ones(n)])
    counts = _tested(monkeypatch)
    m = move_discs(g, start, end, R, each_other=False, jit=compiled)
    assert sum(counts) == 0
    np.testing.assert_array_equal(m.poses, end)
    near = start.copy()
    near[:, 0] = 2.45 - R - step - 0.5 * RES  # within their step and half a cell: all tested
    move_discs(g, near, near + (end - start), R, each_other=False, jit=compiled)
    assert sum(counts) == n


@settings(max_examples=200, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(worlds(), st.booleans())
def test_skipping_the_far_bodies_gives_the_motion_of_testing_every_body(world, compiled) -> None:
    """Random worlds: the free-field skip changes nothing, bit for bit, either engine."""
    from diffdrive_ros.core import contact

    g, start, end, radius = world
    use_jit = compiled and jit.available('contact_jit')
    m = move_discs(g, start, end, radius, jit=use_jit)
    real = contact._far
    contact._far = lambda grid, a, reach, eps: np.zeros(a.shape[0], dtype=bool)
    try:
        every = move_discs(g, start, end, radius, jit=use_jit)
    finally:
        contact._far = real
    np.testing.assert_array_equal(m.fraction, every.fraction)
    np.testing.assert_array_equal(m.poses, every.poses)


def test_settling_the_robots_in_pairs_alone_gives_the_stops_of_the_whole_fleet() -> None:
    """Random fleets on a map: the fixed point over every robot, and over those in pairs."""
    from diffdrive_ros.core import contact

    values = np.zeros((SIDE, SIDE), dtype=np.int8)
    values[0, :] = values[:, 0] = values[12:15, 10:30] = 100
    g = Grid(values, RES)
    for a, b, radius in _fleets(30, 80):
        ok = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
        a, b, radius = a[ok], b[ok], radius[ok]
        start, end = np.column_stack([a, np.zeros(len(a))]), np.column_stack([b, np.ones(len(a))])
        got = move_discs(g, start, end, radius, jit=False)
        pairs = contact.near_pairs(a, b, radius)
        entry = map_entry(g, a, b, radius, jit=False)
        with np.errstate(over='ignore'):
            whole = contact._settle(a, b - a, np.hypot(*(b - a).T), entry, *pairs)
        np.testing.assert_array_equal(got.fraction, whole)


def test_standing_discs_give_each_disc_the_nearest_of_the_broad_phase() -> None:
    """Random fleets, in chunks of a few pairs: each disc's least gap of ``near_pairs``' pairs."""
    from diffdrive_ros.core.contact import near_pairs, StandingDiscs

    for a, _, radius in _fleets(31, 120):
        ok = np.isfinite(a).all(axis=1)
        a, radius = a[ok], radius[ok]
        n = a.shape[0]
        i, j, _ = near_pairs(a, a, radius)
        want_other = np.full(n, -1)
        want_gap = np.full(n, np.inf)
        for p, q in zip(np.r_[i, j].tolist(), np.r_[j, i].tolist()):
            g = math.hypot(*(a[p] - a[q])) - radius[p] - radius[q]
            if g < want_gap[p] or (g == want_gap[p] and q < want_other[p]):
                want_other[p], want_gap[p] = q, g
        for chunk in (1, 7, 1 << 18):
            rows = np.arange(n)[::-1]
            other, gap = StandingDiscs(a, radius).nearest(rows, chunk)
            np.testing.assert_array_equal(other, want_other[rows])
            np.testing.assert_allclose(gap, want_gap[rows], rtol=0, atol=1e-12)


def test_a_crowd_in_one_place_costs_its_pairs_that_can_meet_not_every_pair() -> None:
    """
    3000 robots crowded into one place each tick: the pairs stay ``O(N)``, the memory bounded.

    Discs of one radius never overlap (the start check refuses it, contact never goes deeper),
    so a hash cell of ``2 (r + step)`` holds a few of them: 3000 packed as tightly as they go
    (touching, hexagonally), all driven at the centre at 1 m/s on 50 Hz ticks, give about 3 N
    pairs. Points (radius 0) may stand at one place; they never meet, so they are not paired
    at all. Failed before for the points: 3000 of them at one pose listed 4.5 million pairs a
    tick.
    """
    import tracemalloc

    from diffdrive_ros.core.contact import near_pairs

    r, n = 0.27, 3000
    k = int(math.ceil(math.sqrt(n)))
    col, row = np.arange(n) % k, np.arange(n) // k
    a = np.column_stack([(col + 0.5 * (row % 2)) * 2 * r, row * math.sqrt(3.0) * r]) * (1 + 1e-9)
    to = a.mean(axis=0) - a
    b = a + 0.02 * to / np.maximum(np.hypot(*to.T), 1e-9)[:, None]
    radius = np.full(n, r)
    tracemalloc.start()
    try:
        i, _, _ = near_pairs(a, b, radius)
        packed = tracemalloc.get_traced_memory()[1]
        tracemalloc.reset_peak()
        points = np.zeros((n, 3))
        m = move_discs(None, points, points + [0.01, 0.0, 0.0], 0.0)
        stacked = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert i.size <= 3 * n and packed < 16 << 20
    assert stacked < 16 << 20 and np.all(m.fraction == 1.0)
