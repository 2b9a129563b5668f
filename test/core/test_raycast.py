"""Exact ray casting (diffdrive_ros.core.raycast) against closed forms and a brute marcher."""

import math
import os
from pathlib import Path
import subprocess
import sys

from diffdrive_ros.core import raycast
from diffdrive_ros.core.grid import Grid
from diffdrive_ros.core.raycast import (beam_angles, cast, disc_distances, grid_distances,
                                        jit_available, METHODS, sensor_poses, step_table,
                                        warm_up)
from diffdrive_ros.world.mapfile import load_map
import numpy as np
import pytest

MAPS = Path(__file__).resolve().parents[2] / 'maps'
# both engines: numpy (jit=False) and numba (jit=True, where numba imports)
ENGINES = [pytest.param(False, id='numpy'),
           pytest.param(True, id='numba', marks=pytest.mark.skipif(
               not jit_available(), reason='numba cannot be imported here'))]

RES = 0.05
HALF_W, HALF_H = 2.45, 1.95  # the free interior of the room, about map's origin


def room(origin=(-2.5, -2.0, 0.0)) -> Grid:
    """Build the room of maps/room.yaml: 100 x 80 cells, a one-cell wall on the border."""
    values = np.zeros((80, 100), dtype=np.int8)
    values[0, :] = values[-1, :] = 100
    values[:, 0] = values[:, -1] = 100
    return Grid(values, RES, origin)


def room_closed_form(x: float, y: float, phi: np.ndarray) -> np.ndarray:
    """Return the distance from (x, y) in the room to its walls along each angle."""
    c, s = np.cos(phi), np.sin(phi)
    with np.errstate(divide='ignore'):
        tx = np.where(c > 0, (HALF_W - x) / c, np.where(c < 0, (-HALF_W - x) / c, np.inf))
        ty = np.where(s > 0, (HALF_H - y) / s, np.where(s < 0, (-HALF_H - y) / s, np.inf))
    return np.minimum(tx, ty)


def _python(code: str, timeout: float) -> str:
    """Run ``code`` in a fresh interpreter; return what it printed (it must exit 0)."""
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=timeout)
    assert out.returncode == 0, out.stderr
    return out.stdout


FULL = beam_angles(-math.pi, math.pi - 2 * math.pi / 360, 2 * math.pi / 360)


@pytest.mark.parametrize('jit', ENGINES)
@pytest.mark.parametrize('method', METHODS)
@pytest.mark.slow
def test_centre_beams_hit_at_half_width_and_half_height(method: str, jit: bool) -> None:
    """From the centre: +x and -x at exactly 2.45 m, +y and -y at 1.95 m."""
    r = cast(room(), [[0.0, 0.0, 0.0]], [0.0, math.pi, math.pi / 2, -math.pi / 2], 12.0,
             method=method, jit=jit)
    np.testing.assert_allclose(r[0], [HALF_W, HALF_W, HALF_H, HALF_H], rtol=0, atol=1e-9)


@pytest.mark.parametrize('jit', ENGINES)
@pytest.mark.parametrize('method', METHODS)
@pytest.mark.slow
def test_oblique_beams_are_d_over_cos(method: str, jit: bool) -> None:
    """Every beam of a full scan, from the centre and off-centre, equals d / cos(theta)."""
    g = room()
    for x, y, theta in ((0.0, 0.0, 0.0), (1.3, -0.7, 0.4), (-2.0, 1.5, -2.9)):
        r = cast(g, [[x, y, theta]], FULL, 12.0, method=method, jit=jit)[0]
        np.testing.assert_allclose(r, room_closed_form(x, y, theta + FULL), rtol=0, atol=1e-9)


@pytest.mark.parametrize('jit', ENGINES)
@pytest.mark.slow
def test_the_room_map_file_has_closed_form_ranges(jit: bool) -> None:
    """maps/room.yaml as loaded: every beam from 200 poses equals the closed form to 1e-9 m."""
    g = load_map(MAPS / 'room.yaml')
    rng = np.random.default_rng(3)
    poses = np.column_stack([rng.uniform(-2.4, 2.4, 200), rng.uniform(-1.9, 1.9, 200),
                             rng.uniform(-math.pi, math.pi, 200)])
    for method in METHODS:
        r = cast(g, poses, FULL, 12.0, method=method, jit=jit)
        expected = np.array([room_closed_form(x, y, th + FULL) for x, y, th in poses])
        np.testing.assert_allclose(r, expected, rtol=0, atol=1e-9)


@pytest.mark.parametrize('jit', ENGINES)
def test_discs_in_the_room_closed_form(jit: bool) -> None:
    """Discs in the room: a beam meets the nearer of the disc's root and the wall, to 1e-9 m."""
    g = load_map(MAPS / 'room.yaml')
    rng = np.random.default_rng(4)
    centres = np.column_stack([rng.uniform(-2.0, 2.0, 12), rng.uniform(-1.5, 1.5, 12)])
    radii = rng.uniform(0.1, 0.3, 12)
    poses = np.column_stack([centres, rng.uniform(-math.pi, math.pi, 12)])
    r = cast(g, poses, FULL, 12.0, centres=centres, radii=radii, own=np.arange(12), jit=jit)
    for i, (x, y, th) in enumerate(poses):
        phi = th + FULL
        u = np.column_stack([np.cos(phi), np.sin(phi)])
        best = room_closed_form(x, y, phi)
        for k in range(12):
            if k == i:
                continue
            rel = centres[k] - (x, y)
            b = u @ rel
            disc = b * b - (rel @ rel - radii[k] ** 2)
            with np.errstate(invalid='ignore'):
                root = np.where(disc >= 0.0, b - np.sqrt(disc), np.inf)
            inside = rel @ rel <= radii[k] ** 2  # a sensor inside another disc sees 0
            best = np.minimum(best, 0.0 if inside else np.where(root >= 0.0, root, np.inf))
        np.testing.assert_allclose(r[i], best, rtol=0, atol=1e-9)
    assert np.any(r < np.array([room_closed_form(x, y, th + FULL) for x, y, th in poses]) - 0.1)


@pytest.mark.parametrize('yaw', [0.3, -1.2, math.pi / 2])
def test_closed_form_holds_with_the_origin_yaw(yaw: float) -> None:
    """The room turned by the origin's yaw: ranges measured in the turned frame are the same."""
    g = room(origin=(1.0, -3.0, 0.0))
    centre_cells = np.array([[50.0, 40.0]])
    turned = Grid(g.values, RES, (1.0, -3.0, yaw))
    centre = turned.to_map(centre_cells)[0]
    r = cast(turned, [[centre[0], centre[1], yaw + 0.2]], FULL, 12.0)[0]
    np.testing.assert_allclose(r, room_closed_form(0.0, 0.0, 0.2 + FULL), rtol=0, atol=1e-9)


def test_range_max_and_range_min_follow_rep_117() -> None:
    """Beyond range_max: +inf (or no_return); nearer than range_min: -inf."""
    g = room()
    r = cast(g, [[0.0, 0.0, 0.0]], [0.0, math.pi / 2], 2.0, 0.0)
    assert r[0, 0] == math.inf and r[0, 1] == pytest.approx(HALF_H, abs=1e-9)
    r = cast(g, [[0.0, 0.0, 0.0]], [0.0], 2.0, no_return=1.9)
    assert r[0, 0] == 1.9
    r = cast(g, [[2.4, 0.0, 0.0]], [0.0, math.pi], 12.0, 0.12)
    assert r[0, 0] == -math.inf and r[0, 1] == pytest.approx(4.85, abs=1e-9)
    r = cast(g, [[0.0, 0.0, 0.0]], [0.0], HALF_W)  # a return at exactly range_max counts
    assert r[0, 0] == pytest.approx(HALF_W, abs=1e-12)


def test_outside_the_map_and_leaving_it() -> None:
    """A ray from outside enters and hits the outer wall face; a ray away from it gets +inf."""
    g = room()
    r = cast(g, [[-4.0, 0.0, 0.0]], [0.0, math.pi], 12.0)
    np.testing.assert_allclose(r[0, 0], 1.5, atol=1e-9)  # the wall's outer face at x = -2.5
    assert r[0, 1] == math.inf
    open_values = np.zeros((10, 10), dtype=np.int8)
    assert np.all(cast(Grid(open_values, RES), [[0.2, 0.2, 0.0]], FULL, 12.0) == math.inf)


def test_inside_an_occupied_cell_is_a_zero_return() -> None:
    """A sensor inside a wall cell sees 0, below any range_min: -inf."""
    r = cast(room(), [[2.48, 0.0, 0.0]], [0.0, math.pi], 12.0, 0.0)
    assert r[0].tolist() == [0.0, 0.0]
    assert np.all(cast(room(), [[2.48, 0.0, 0.0]], [0.0], 12.0, 0.05) == -math.inf)


@pytest.mark.filterwarnings('ignore:invalid value:RuntimeWarning')  # 0 * inf placing a pose
@pytest.mark.parametrize('jit', ENGINES)
def test_a_pose_that_is_not_finite_has_no_return(jit: bool) -> None:
    """Poses with NaN or inf give +inf on every beam (and never read outside the table)."""
    poses = [[math.nan, 0.0, 0.0], [0.0, math.inf, 0.0], [0.0, 0.0, math.nan], [0.0, 0.0, 0.0]]
    r = cast(room(), poses, FULL, 12.0, jit=jit)
    assert np.all(r[:3] == math.inf) and np.all(np.isfinite(r[3]))


def test_unknown_cells_return_nothing_unless_occupied() -> None:
    """A row of -1 cells is seen through by default and is a wall with unknown_occupied."""
    values = np.zeros((20, 20), dtype=np.int8)
    values[:, 10] = -1
    for flag, expected in ((False, math.inf), (True, 0.5 - 0.2)):
        g = Grid(values, RES, unknown_occupied=flag)
        assert cast(g, [[0.2, 0.5, 0.0]], [0.0], 12.0)[0, 0] == pytest.approx(expected, abs=1e-9)


def test_corner_passes_hit_at_the_corner() -> None:
    """A beam exactly through the shared corner of two diagonal wall cells stops there."""
    values = np.zeros((10, 10), dtype=np.int8)
    values[6, 5] = values[5, 6] = 100  # corner shared at (6, 6) cells
    g = Grid(values, 1.0)
    for method in METHODS:
        r = cast(g, [[0.5, 0.5, math.pi / 4]], [0.0], 100.0, method=method)[0, 0]
        assert r == pytest.approx(math.hypot(5.5, 5.5), abs=1e-9)


def brute_force(g: Grid, pose, angle: float, range_max: float, step: float) -> float:
    """Return the first sample, every ``step`` metres, inside an occupied cell."""
    t = np.arange(0.0, range_max + step, step)
    phi = pose[2] + angle
    pts = np.column_stack([pose[0] + t * math.cos(phi), pose[1] + t * math.sin(phi)])
    occ = g.is_occupied(pts)
    return float(t[np.argmax(occ)]) if occ.any() else math.inf


@pytest.mark.parametrize('jit', ENGINES)
def test_random_maps_agree_with_a_brute_force_marcher(jit: bool) -> None:
    """Ranges on random maps (origin turned) are within one 1/100-cell step of a marcher."""
    rng = np.random.default_rng(7)
    for density in (0.01, 0.05, 0.2):
        values = np.where(rng.random((60, 80)) < density, 100, 0).astype(np.int8)
        g = Grid(values, RES, (-1.0, 0.5, 0.37))
        poses = np.column_stack([rng.uniform(-1.5, 4.0, 6), rng.uniform(-1.0, 4.0, 6),
                                 rng.uniform(-math.pi, math.pi, 6)])
        angles = rng.uniform(-math.pi, math.pi, 40)
        step = RES / 100
        for method in METHODS:
            r = cast(g, poses, angles, 3.0, method=method, jit=jit)
            for i in range(poses.shape[0]):
                for k in range(0, angles.size, 3):
                    b = brute_force(g, poses[i], angles[k], 3.0, step)
                    if math.isinf(b) or b > 3.0:
                        assert r[i, k] == math.inf or r[i, k] > 3.0 - step
                    else:
                        assert b - step - 1e-9 <= r[i, k] <= b + 1e-9, (method, i, k)


def test_marching_equals_traversal_bit_for_bit() -> None:
    """The free-field jumps change the number of steps, not one range."""
    rng = np.random.default_rng(8)
    values = np.where(rng.random((120, 150)) < 0.01, 100, 0).astype(np.int8)
    values[40:45, 20:120] = 100
    g = Grid(values, RES, (0.0, 0.0, 0.0))
    poses = np.column_stack([rng.uniform(0, 7.5, 30), rng.uniform(0, 6, 30),
                             rng.uniform(-3, 3, 30)])
    a = cast(g, poses, FULL, 12.0, method='march')
    b = cast(g, poses, FULL, 12.0, method='traverse')
    np.testing.assert_array_equal(a, b)


@pytest.mark.skipif(not jit_available(), reason='numba cannot be imported here')
@pytest.mark.slow
def test_numba_and_numpy_give_the_same_ranges() -> None:
    """Warehouse and random turned maps, both methods, with discs: the engines agree."""
    wh = load_map(MAPS / 'warehouse.yaml')
    rng = np.random.default_rng(9)
    values = np.where(rng.random((90, 70)) < 0.03, 100, 0).astype(np.int8)
    values[rng.random((90, 70)) < 0.05] = -1
    turned = Grid(values, 0.1, (2.0, -1.0, 0.7), unknown_occupied=True)
    for g in (wh, turned):
        lo = g.to_map(np.array([[0.0, 0.0]]))[0]
        hi = g.to_map(np.array([[g.width, g.height]]))[0]
        n = 60
        xy = rng.uniform(np.minimum(lo, hi) - 1.0, np.maximum(lo, hi) + 1.0, (n, 2))
        poses = np.column_stack([xy, rng.uniform(-math.pi, math.pi, n)])
        for method in METHODS:
            for centres in (None, xy[:30]):
                kw = {'method': method, 'centres': centres, 'radii': 0.25,
                      'own': None if centres is None else np.r_[np.arange(30), -np.ones(30)]}
                a = cast(g, poses, FULL, 12.0, 0.1, jit=False, **kw)
                b = cast(g, poses, FULL, 12.0, 0.1, jit=True, **kw)
                np.testing.assert_array_equal(np.isinf(a), np.isinf(b))
                finite = np.isfinite(a)
                assert finite.mean() > 0.3
                np.testing.assert_allclose(b[finite], a[finite], rtol=0, atol=1e-9)


@pytest.mark.skipif(not jit_available(), reason='numba cannot be imported here')
def test_discs_on_any_fan_of_beams_agree_with_numpy() -> None:
    """Beams that wrap past pi, a narrow fan, a turn and a half, and beams in no order."""
    rng = np.random.default_rng(10)
    centres = rng.uniform(-5.0, 5.0, (40, 2))
    radii = rng.uniform(0.05, 0.6, 40)
    poses = np.column_stack([centres[:20] + 0.01, rng.uniform(-9.0, 9.0, 20)])
    fans = [np.linspace(2.0, 4.5, 200), np.linspace(-0.05, 0.05, 31),
            np.linspace(-7.0, 2.5, 500), rng.uniform(-4.0, 4.0, 300)]
    seen = 0
    for angles in fans:
        kw = {'centres': centres, 'radii': radii, 'own': np.arange(20)}
        a = cast(None, poses, angles, 8.0, jit=False, **kw)
        b = cast(None, poses, angles, 8.0, jit=True, **kw)
        np.testing.assert_array_equal(np.isinf(a), np.isinf(b))
        np.testing.assert_allclose(b[np.isfinite(a)], a[np.isfinite(a)], rtol=0, atol=1e-9)
        seen += np.count_nonzero(np.isfinite(a))
    assert seen > 1000


def test_without_numba_the_numpy_engine_runs() -> None:
    """Where numba cannot be imported: jit=None runs numpy, jit=True says what is missing."""
    assert warm_up() == jit_available()
    code = '\n'.join([
        'import sys',
        "sys.modules['numba'] = None",
        'from diffdrive_ros.core.grid import Grid',
        'from diffdrive_ros.core.raycast import cast, jit_available, warm_up',
        'import numpy as np',
        'assert not jit_available() and not warm_up()',
        'v = np.zeros((10, 10), np.int8); v[:, 9] = 100',
        'assert abs(cast(Grid(v, 1.0), [[0.5, 0.5, 0.0]], [0.0], 20.0)[0, 0] - 8.5) < 1e-12',
        'try:',
        '    cast(Grid(v, 1.0), [[0.5, 0.5, 0.0]], [0.0], 20.0, jit=True)',
        'except RuntimeError as err:',
        '    print(err)',
    ])
    assert 'jit=True needs numba' in _python(code, 120)


def test_step_table_marks_hits_and_the_border() -> None:
    """255 for occupied cells, 254 on the one-cell border, the field elsewhere."""
    values = np.zeros((4, 5), dtype=np.int8)
    values[1, 1] = 100
    t = step_table(Grid(values, 1.0), 'march')
    assert t.shape == (6, 7) and t[2, 2] == 255 and t[0, 0] == 254 and t[3, 3] == 0
    assert t[4, 5] == 2  # cell (4, 3): sqrt((3 - 1)^2 + (2 - 1)^2) = 2.24 cells
    with pytest.raises(ValueError, match='method'):
        grid_distances(Grid(values, 1.0), np.zeros((1, 2)), np.ones((1, 2)), 1.0, 'cddt')
    with pytest.raises(ValueError, match='step_table of this grid'):  # never read out of bounds
        grid_distances(Grid(values, 1.0), np.zeros((1, 2)), np.ones((1, 2)), 1.0,
                       table=t[1:, :])


@pytest.mark.parametrize('jit', ENGINES)
def test_discs_closed_form_own_disc_and_tangent(jit: bool) -> None:
    """A disc ahead at distance d with radius r is hit at d - r; the own disc is left out."""
    centres = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, -2.0]])
    r = cast(None, [[0.0, 0.0, 0.0]], [0.0, -math.pi / 2, math.pi / 2], 12.0,
             centres=centres, radii=[0.2, 0.5, 0.3], own=[0], jit=jit)
    np.testing.assert_allclose(r[0], [2.5, 1.7, math.inf], atol=1e-12)
    # an oblique beam: |o + t u - c| = r solved by hand
    phi = math.atan2(0.3, 3.0)
    d = disc_distances(np.zeros((1, 2)), np.array([[[math.cos(phi), math.sin(phi)]]]),
                       [[3.0, 0.0]], 0.5, jit=jit)
    b = 3.0 * math.cos(phi)
    assert d[0, 0] == pytest.approx(b - math.sqrt(b * b - (9.0 - 0.25)), abs=1e-12)
    # a beam that grazes: tangent at y = 0.5 along x
    assert cast(None, [[0.0, 0.5, 0.0]], [0.0], 12.0, centres=[[3.0, 0.0]],
                radii=0.5, jit=jit)[0, 0] == pytest.approx(3.0, abs=1e-6)
    assert cast(None, [[0.0, 0.5 + 1e-9, 0.0]], [0.0], 12.0, centres=[[3.0, 0.0]],
                radii=0.5, jit=jit)[0, 0] == math.inf


def test_a_fleet_sees_each_other_and_the_walls() -> None:
    """Two robots face each other in the room; beyond them the wall."""
    g = room()
    bodies = np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, math.pi]])
    r = cast(g, bodies, [0.0, math.pi / 2], 12.0, centres=bodies[:, :2], radii=0.2,
             own=[0, 1])
    np.testing.assert_allclose(r, [[1.8, HALF_H], [1.8, HALF_H]], atol=1e-9)
    r = cast(g, bodies[:1], [0.0], 12.0, centres=bodies[1:, :2], radii=0.2)
    assert r[0, 0] == pytest.approx(1.8, abs=1e-9)


def test_beam_angles_and_refusals() -> None:
    """Beams from angle_min by the increment up to angle_max; bad configurations refused."""
    np.testing.assert_allclose(beam_angles(-1.0, 1.0, 0.5), [-1.0, -0.5, 0.0, 0.5, 1.0])
    assert beam_angles(0.0, 0.0, 0.1).tolist() == [0.0]
    assert FULL.size == 360
    with pytest.raises(ValueError, match='angle_max'):
        beam_angles(1.0, 0.5, 0.1)
    with pytest.raises(ValueError, match='angle_increment'):
        beam_angles(0.0, 1.0, 0.0)


def test_sensor_poses_from_a_mount() -> None:
    """A mount 0.1 m ahead and turned by pi/2 on a body at (1, 2) heading +y."""
    p = sensor_poses([[1.0, 2.0, math.pi / 2]], [0.1, 0.0, math.pi / 2])
    np.testing.assert_allclose(p, [[1.0, 2.1, math.pi]], atol=1e-12)


def test_cast_directions_by_the_angle_sum_equal_the_trig_form() -> None:
    """The beams' unit vectors (cos, sin of theta + a) by the angle sum: the same ranges."""
    grid = load_map(MAPS / 'warehouse.yaml')
    rng = np.random.default_rng(3)
    poses = np.column_stack([rng.uniform(1.0, 29.0, 200), rng.uniform(1.0, 19.0, 200),
                             rng.uniform(-math.pi, math.pi, 200)])
    angles = beam_angles(-math.pi, math.pi - 2 * math.pi / 64, 2 * math.pi / 64)
    phi = poses[:, 2, None] + angles[None, :]
    dirs = np.stack([np.cos(phi), np.sin(phi)], axis=-1).reshape(-1, 2)
    cells = grid_distances(grid, np.repeat(grid.to_cells(poses[:, :2]), angles.size, axis=0),
                           dirs, 12.0 / grid.resolution)
    expected = np.where(cells * grid.resolution > 12.0, np.inf, cells * grid.resolution)
    got = cast(grid, poses, angles, 12.0)
    np.testing.assert_array_equal(np.isinf(got), np.isinf(expected.reshape(got.shape)))
    finite = np.isfinite(got)
    np.testing.assert_allclose(got[finite], expected.reshape(got.shape)[finite], atol=1e-9)


def _discs_exact(origins, directions, centres, radii, own, reach, out):
    """Every disc on every beam, the kernels' arithmetic elementwise (no broad phase, no fan)."""
    out = out.copy()
    for r in range(origins.shape[0]):
        rx = centres[:, 0] - origins[r, 0]
        ry = centres[:, 1] - origins[r, 1]
        cc = (rx * rx + ry * ry) - radii * radii
        with np.errstate(invalid='ignore'):
            other = np.arange(centres.shape[0]) != own[r]
            use = other & ~(np.sqrt(rx * rx + ry * ry) - radii > reach)
            if np.any(other & (cc <= 0.0)):  # inside a disc, near or not
                out[r] = 0.0
                continue
            rx, ry, cc = rx[use], ry[use], cc[use]
            bb = directions[r, :, 0, None] * rx[None, :] + directions[r, :, 1, None] * ry[None, :]
            disc = bb * bb - cc[None, :]
            t = bb - np.sqrt(disc)
            t = np.where((disc >= 0.0) & (t >= 0.0), t, np.inf)
        out[r] = np.minimum(out[r], t.min(axis=1, initial=np.inf))
    return out


@pytest.mark.skipif(not jit_available(), reason='numba cannot be imported here')
@pytest.mark.parametrize('spread, reach', [(6.0, 12.0), (60.0, 12.0), (60.0, 3.0),
                                           (1e7, 12.0), (6.0, 0.0), (6.0, -0.1), (6.0, math.inf)])
def test_the_discs_broad_phase_gives_every_discs_ranges_bit_for_bit(spread, reach) -> None:
    """Buckets of near discs, the fan's exact indices and skipped beams change no bit."""
    from diffdrive_ros.core import raycast_jit
    rng = np.random.default_rng(int(spread) % 1000 + 7)
    k = 300
    centres = rng.uniform(-spread, spread, (k, 2))
    centres[5] = [np.nan, 1.0]
    centres[6] = [np.inf, 0.0]
    radii = rng.uniform(0.05, 0.6, k)
    origins = np.concatenate([centres[10:60] + rng.normal(0.0, 0.01, (50, 2)),
                              rng.uniform(-spread, spread, (30, 2)),
                              centres[60:61] + 0.01])  # the last inside disc 60, not its own
    own = np.concatenate([np.arange(10, 60), np.full(31, -1)]).astype(np.int64)
    yaw = rng.uniform(-4.0, 4.0, origins.shape[0])
    for angles in (FULL, np.linspace(-0.3, 1.2, 40)):
        phi = yaw[:, None] + angles[None, :]
        dirs = np.stack([np.cos(phi), np.sin(phi)], axis=-1)
        grid = np.where(rng.uniform(size=phi.shape) < 0.5, rng.uniform(0.0, 8.0, phi.shape),
                        np.inf)  # the grid's ranges, which a disc lowers or not
        want = _discs_exact(origins, dirs, centres, radii, own, reach, grid)
        got = grid.copy()
        raycast_jit.disc_distances_near(origins, yaw, angles, dirs, centres, radii, own, reach,
                                        got)
        np.testing.assert_array_equal(got, want)
        assert np.count_nonzero(got < grid) > (0 if spread > 100 or reach <= 0 else 50)


@pytest.mark.skipif(not jit_available(), reason='numba cannot be imported here')
@pytest.mark.parametrize('rays', [1, 2, 3, 5, 7, 360 * 9 + 1])
def test_rays_in_flight_leave_every_range_as_one_ray_at_a_time(rays) -> None:
    """The lanes of the compiled caster: any ray count, the numpy answer and the traversal's."""
    rng = np.random.default_rng(rays)
    values = np.where(rng.uniform(size=(90, 120)) < 0.04, 100, 0).astype(np.int8)
    values[rng.uniform(size=values.shape) < 0.02] = -1
    g = Grid(values, 0.05, (-1.0, -2.0, 0.0))
    origins = rng.uniform([-0.5, -0.5], [125.0, 95.0], (rays, 2))  # some outside the grid
    phi = rng.uniform(-4.0, 4.0, rays)
    directions = np.column_stack([np.cos(phi), np.sin(phi)])
    got = grid_distances(g, origins, directions, 80.0, 'march', jit=True)
    np.testing.assert_array_equal(got, grid_distances(g, origins, directions, 80.0, 'march',
                                                      jit=False))
    exact = grid_distances(g, origins, directions, 80.0, 'traverse', jit=True)
    np.testing.assert_array_equal(np.isinf(got), np.isinf(exact))
    hit = np.isfinite(exact)
    np.testing.assert_allclose(got[hit], exact[hit], rtol=0.0, atol=1e-12)
    assert rays < 100 or hit.mean() > 0.5


@pytest.mark.parametrize('spread, range_max', [(6.0, 8.0), (40.0, 8.0), (40.0, 0.5)])
def test_numpy_looks_at_the_near_discs_only_and_gives_the_same_scans(spread, range_max) -> None:
    """Above 64 discs numpy tries each sensor's near discs only: the scans of all discs."""
    rng = np.random.default_rng(int(spread * range_max))
    k = 200
    centres = rng.uniform(-spread, spread, (k, 2))
    centres[3] = [np.nan, 0.0]
    radii = rng.uniform(0.05, 0.6, k)
    poses = np.column_stack([np.concatenate([centres[10:40] + 0.01, centres[40:41] + 0.02,
                                             rng.uniform(-spread, spread, (9, 2))]),
                             rng.uniform(-4.0, 4.0, 40)])
    own = np.concatenate([np.arange(10, 40), np.full(10, -1)])  # poses[30] inside disc 40
    dirs = raycast._Beams(FULL).directions(poses[:, 2])  # cast's directions (the angle sum)
    every = disc_distances(poses[:, :2], dirs, centres, radii, own, jit=False)  # all K
    want = np.where(every > range_max, np.inf, every)
    want = np.where(every < 0.1, -np.inf, want)
    got = cast(None, poses, FULL, range_max, 0.1, centres=centres, radii=radii, own=own,
               jit=False)
    np.testing.assert_array_equal(got, want)
    assert np.all(got[30] == -np.inf) and np.count_nonzero(np.isfinite(got)) > 100


@pytest.mark.skipif(not jit_available(), reason='numba cannot be imported here')
def test_warm_up_compiles_what_a_fleets_scan_runs() -> None:
    """A fleet's first scan after warm_up loads nothing new (its centres are a column slice)."""
    from diffdrive_ros.core import raycast_jit
    from diffdrive_ros.core.world import ScanConfig, World
    warm_up()
    kernels = (raycast_jit.grid_distances, raycast_jit.disc_distances_near,
               raycast_jit.cast_share, raycast_jit.disc_buckets)
    known = [set(k.signatures) for k in kernels]
    world = World(Grid(np.zeros((40, 40), np.int8), 0.1), 0.2, 3, scan=ScanConfig())
    ranges = world.scan(np.array([[1.0, 1.0, 0.0], [2.0, 2.0, 0.5], [3.0, 1.0, 1.0]]))
    assert np.isfinite(ranges).any()
    assert [set(k.signatures) for k in kernels] == known


@pytest.mark.skipif(not jit_available(), reason='numba cannot be imported here')
def test_warm_up_compiles_what_base_node_and_fleet_node_scans_run() -> None:
    """
    After warm_up, no scan the nodes make compiles (or loads) a kernel signature.

    In a fresh process (the kernels' signatures are the process's): base_node (one robot, a
    map or none: no discs) and fleet_node (a map or none, seen by each other or not). Failed
    on s9-plan: the first scan of a robot with no discs compiled a second ``cast_share``,
    its empty radii writable where warm_up's (a broadcast radius) were read-only.
    """
    code = '\n'.join([
        'import numpy as np',
        'from diffdrive_ros.core import raycast, raycast_jit',
        'from diffdrive_ros.core.grid import Grid',
        'from diffdrive_ros.core.world import ScanConfig, World',
        'raycast.warm_up()',
        'ks = [getattr(raycast_jit, n) for n in dir(raycast_jit)',
        '      if hasattr(getattr(raycast_jit, n), "signatures")]',
        'known = [set(k.signatures) for k in ks]',
        'grid = Grid(np.zeros((40, 40), np.int8), 0.1)',
        'poses = np.array([[1.0, 1.0, 0.0], [2.0, 2.0, 0.5], [3.0, 1.0, 1.0]])',
        'for g, n, each in [(grid, 1, True), (None, 1, True), (grid, 3, True),',
        '                   (None, 3, True), (grid, 3, False)]:',
        '    World(g, 0.2, n, scan=ScanConfig(), each_other=each).scan(poses[:n])',
        'for k, old in zip(ks, known):',
        '    for sig in set(k.signatures) - old:',
        '        print("new", k.__name__, sig)',
    ])
    assert _python(code, 600) == ''


@pytest.mark.skipif(not jit_available(), reason='numba cannot be imported here')
@pytest.mark.parametrize('extra', [0, 70])
def test_a_disc_just_beyond_range_max_is_no_return_on_both_engines(extra: int) -> None:
    """``d - r`` one ulp above range_max, its root rounded to range_max: no return on both."""
    rng = np.random.default_rng(28)
    cases = []
    while len(cases) < 20:  # centres d one or a few ulps past range_max + r
        range_max, r = rng.uniform(0.5, 12.0), rng.uniform(0.05, 0.6)
        d = np.nextafter(range_max + r, np.inf)
        for _ in range(int(rng.integers(0, 3))):
            d = np.nextafter(d, np.inf)
        if d - r > range_max and d - math.sqrt(d * d - (d * d - r * r)) <= range_max:
            cases.append((range_max, r, float(d)))
    far = np.column_stack([np.full(extra, -50.0), np.linspace(-50.0, 50.0, extra)])
    for range_max, r, d in cases:
        kw = {'centres': np.vstack([[[d, 0.0]], far]), 'radii': r}
        got = [cast(None, [[0.0, 0.0, 0.0]], [0.0, 0.1], range_max, jit=j, **kw) for j in
               (True, False)]
        np.testing.assert_array_equal(got[0], got[1])
        assert got[1][0, 0] == math.inf  # the exact root, d - r, is beyond range_max


@pytest.mark.skipif(not jit_available(), reason='numba cannot be imported here')
@pytest.mark.parametrize('yaw, first', [(1e14, -math.pi), (0.0, 1e15), (1e16, 1e15)])
def test_discs_of_headings_and_beam_angles_far_from_zero_agree_with_numpy(yaw, first) -> None:
    """Headings of 1e14 rad, beams at 1e15 rad: the fans of the compiled discs lost the beams."""
    rng = np.random.default_rng(11)
    centres = rng.uniform(-5.0, 5.0, (100, 2))
    poses = np.column_stack([rng.uniform(-5.0, 5.0, (200, 2)), yaw + rng.uniform(0, 100, 200)])
    increment = max(2 * math.pi / 360, 4 * float(np.spacing(first)))
    angles = beam_angles(first, first + 359 * increment, increment)
    assert angles.size == 360 and np.all(np.diff(angles) > 0.0)
    got = [cast(None, poses, angles, 12.0, centres=centres, radii=0.3, jit=j) for j in (True,
                                                                                        False)]
    np.testing.assert_array_equal(got[0], got[1])
    assert np.count_nonzero(np.isfinite(got[1])) > 1000


@pytest.mark.parametrize('jit', ENGINES)
def test_an_own_index_per_sensor_or_a_value_error(jit: bool) -> None:
    """``own`` of the wrong length is refused on both engines (numba read past its end)."""
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    for angles in ([0.0, 0.1], [0.0]):
        with pytest.raises(ValueError, match='reshape'):
            cast(None, poses, angles, 5.0, centres=poses[:, :2], radii=0.2, own=[0], jit=jit)
    got = cast(None, poses, [0.0, 0.1], 5.0, centres=poses[:, :2], radii=0.2, own=[0, 1, 2],
               jit=jit)
    assert got[:, 0].tolist() == pytest.approx([0.8, 0.8, math.inf])


@pytest.mark.parametrize('jit', ENGINES)
@pytest.mark.parametrize('angles', [[-0.1, 0.0, 0.1], [0.0]])
def test_a_negative_or_nan_radius_is_refused(jit: bool, angles) -> None:
    """A disc of radius -0.5 m: numpy saw it at 2.5 m, numba's fans not at all; now refused."""
    for bad in (-0.5, math.nan):
        with pytest.raises(ValueError, match='radii'):
            cast(None, [[0.0, 0.0, 0.0]], angles, 5.0, centres=[[3.0, 0.0]], radii=bad,
                 jit=jit)
    with pytest.raises(ValueError, match='radii'):
        disc_distances(np.zeros((1, 2)), np.ones((1, 1, 2)), [[3.0, 0.0]], [-0.5], jit=jit)
    assert cast(None, [[0.0, 0.0, 0.0]], angles, 5.0, centres=[[3.0, 0.0]], radii=0.0,
                jit=jit)[0, angles.index(0.0)] == 3.0  # a point: seen on its bearing


def _fleet_case(n: int = 60, seed: int = 3):
    """Return the warehouse, ``n`` sensors at random poses and headings, and their discs."""
    grid = load_map(MAPS / 'warehouse.yaml')
    rng = np.random.default_rng(seed)
    lo = np.asarray(grid.origin[:2])
    hi = lo + [grid.width * grid.resolution, grid.height * grid.resolution]
    poses = np.column_stack([rng.uniform(lo[0], hi[0], n), rng.uniform(lo[1], hi[1], n),
                             rng.uniform(-4.0, 4.0, n)])
    return grid, poses, {'centres': poses[:, :2], 'radii': rng.uniform(0.1, 0.4, n),
                         'own': np.arange(n)}


@pytest.mark.skipif(not jit_available(), reason='numba cannot be imported here')
@pytest.mark.parametrize('chunk', [1, 4, 7, 1000])
def test_a_plan_shared_by_threads_gives_the_bits_of_one_cast(chunk: int) -> None:
    """
    Two threads share a plan from both ends, four from the front: every row, bit for bit.

    The rows any thread casts are those of the numpy engine to 1e-9 (the kernels' own test
    above) and those of one compiled call bit for bit, whatever the chunks; the chunks left
    when the threads stop (none here) are cast by finish.
    """
    import threading
    grid, poses, discs = _fleet_case()
    expected = cast(grid, poses, FULL, 12.0, 0.1, **discs, jit=True)
    assert np.allclose(expected, cast(grid, poses, FULL, 12.0, 0.1, **discs, jit=False),
                       atol=1e-9, rtol=0)
    for sides in ([0, 1], [0, 0, 0, 1], [1, 1]):
        job = raycast.plan(grid, poses, FULL, 12.0, 0.1, **discs, jit=True, chunk=chunk)
        assert job.threadable
        threads = [threading.Thread(target=job.share, args=(side,)) for side in sides]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert job._done.all()  # the threads cast every chunk
        job.finish()
        assert job.ranges().tobytes() == expected.tobytes()


def test_a_plan_not_shared_casts_everything_at_finish_and_refuses_misuse() -> None:
    """A finish alone is a cast; ranges before finish and a chunk below 1 are refused."""
    grid, poses, discs = _fleet_case(20)
    for jit in [False] + ([True] if jit_available() else []):
        job = raycast.plan(grid, poses, FULL, 12.0, 0.1, **discs, jit=jit)
        assert job.threadable is jit
        with pytest.raises(RuntimeError, match='before finish'):
            job.ranges()
        job.share(1)  # numpy: nothing; numba: the whole list from the back
        job.finish()
        job.finish()  # twice is harmless
        assert job.ranges().tobytes() == cast(grid, poses, FULL, 12.0, 0.1, **discs,
                                              jit=jit).tobytes()
    with pytest.raises(ValueError, match='chunk must be >= 1'):
        raycast.plan(grid, poses, FULL, 12.0, chunk=0)


@pytest.mark.skipif(not jit_available(), reason='numba cannot be imported here')
def test_discs_on_beams_not_increasing_make_a_plan_of_one_call() -> None:
    """Beams out of order: the compiled discs of any fan, in one call (not threadable)."""
    grid, poses, discs = _fleet_case(20)
    shuffled = FULL[np.random.default_rng(1).permutation(FULL.size)]
    job = raycast.plan(grid, poses, shuffled, 12.0, **discs, jit=True)
    assert not job.threadable
    job.finish()
    assert np.allclose(job.ranges(), cast(grid, poses, shuffled, 12.0, **discs, jit=False),
                       atol=1e-9, rtol=0)
    plane = raycast.plan(None, poses, FULL, 12.0, jit=True)  # no grid, no discs: all +inf
    plane.finish()
    assert np.isposinf(plane.ranges()).all()


# Two threads that both read chunk 0 unclaimed (the race cast_share allows), run as Python
# (NUMBA_DISABLE_JIT) so that the test can order their steps: thread A casts the chunk and
# lowers beam 0.0 to disc 0 (1.7 m); thread B writes the grid's range over it (its own cast
# of the chunk); A reads that and, before writing disc 1's root (3.7 m, hidden behind disc 0),
# waits until B has lowered the beam again and returned. Any order of these steps is one two
# compiled threads may take (each is one load or store), only far less often.
_TWO_CLAIMS = """
import threading
import numpy as np
from diffdrive_ros.core import raycast, raycast_jit
from diffdrive_ros.core.grid import Grid

grid = Grid(np.zeros((20, 100), np.int8), 0.1)
pose, beams = [[0.5, 0.5, 0.0]], [-0.1, 0.0, 0.1]
discs = {'centres': [[2.5, 0.5], [4.5, 0.5]], 'radii': 0.3}
want = raycast.cast(grid, pose, beams, 9.0, **discs)
job = raycast.plan(grid, pose, beams, 9.0, **discs)
ev = {k: threading.Event() for k in ('a1', 'reset', 'pending', 'b_done')}
names, both = {}, threading.Barrier(2)


class Claimed(np.ndarray):
    def __getitem__(self, key):
        value = super().__getitem__(key)
        if not names.get(('claim', names[threading.get_ident()])):
            names[('claim', names[threading.get_ident()])] = True
            both.wait(30.0)  # both read chunk 0 unclaimed
        return value


class Out(np.ndarray):
    def __setitem__(self, key, value):
        if not (isinstance(key, tuple) and key == (0, 1)):
            return super().__setitem__(key, value)
        me = names[threading.get_ident()]
        n = names[(me, 'writes')] = names.get((me, 'writes'), 0) + 1
        if me == 'A' and n == 3:
            ev['pending'].set()
            ev['b_done'].wait(30.0)
        elif me == 'B' and n == 1:
            ev['a1'].wait(30.0)
        elif me == 'B' and n == 2:
            ev['pending'].wait(30.0)
        super().__setitem__(key, value)
        if me == 'A' and n == 2:
            ev['a1'].set()
            ev['reset'].wait(30.0)
        elif me == 'B' and n == 1:
            ev['reset'].set()


job._claimed = job._claimed.view(Claimed)
job._out = job._out.view(Out)


def run(name, side, after):
    names[threading.get_ident()] = name
    try:
        job.share(side)
    finally:
        for e in after:
            ev[e].set()


threads = [threading.Thread(target=run, args=('A', raycast_jit.FRONT, ('a1', 'pending'))),
           threading.Thread(target=run, args=('B', raycast_jit.BACK, ('reset', 'b_done')))]
for t in threads:
    t.start()
for t in threads:
    t.join()
job._out = job._out.view(np.ndarray)
job.finish()
print(want.tolist(), job.ranges().tolist())
"""


@pytest.mark.skipif(not jit_available(), reason='numba cannot be imported here')
def test_a_chunk_two_threads_claim_at_once_still_gives_one_casts_ranges() -> None:
    """
    Two threads that cast one chunk at once leave its ranges as one cast does.

    cast_share lets two threads that read a chunk unclaimed at once both cast it. Failed on
    s9-plan: each lowered the rows of ``out`` in place to the discs, after writing the grid's
    ranges there, so one thread's grid range could undo the other's lowering, and a stale
    root be written last: beam 0.0 read 3.7 m, the disc hidden behind the one at 1.7 m.
    """
    env = {**os.environ, 'NUMBA_DISABLE_JIT': '1'}
    out = subprocess.run([sys.executable, '-c', _TWO_CLAIMS], capture_output=True, text=True,
                         timeout=300, env=env)
    assert out.returncode == 0, out.stderr
    want, got = out.stdout.strip().split('] [')
    assert got.strip('[]') == want.strip('[]')


@pytest.mark.parametrize('jit', ENGINES)
def test_a_plans_ranges_read_twice_are_the_same_and_chunk_is_checked_on_every_engine(
        jit: bool) -> None:
    """
    ranges() twice gives the same values; a chunk below 1 is refused by any plan.

    Failed on s9-plan: ranges applied REP 117 again to its own array, so a ``no_return``
    nearer than ``range_min`` (0 m) became ``-inf`` at the second read; and a numpy plan
    took ``chunk=0`` silently (only a compiled one refused it).
    """
    grid, poses, discs = _fleet_case(10)
    job = raycast.plan(grid, poses, FULL, 2.0, 0.5, **discs, no_return=0.0, jit=jit)
    job.finish()
    first = job.ranges().copy()
    assert (first == 0.0).any()  # no return here
    np.testing.assert_array_equal(job.ranges(), first)
    with pytest.raises(ValueError, match='chunk must be >= 1'):
        raycast.plan(grid, poses, FULL, 12.0, chunk=0, jit=jit)
