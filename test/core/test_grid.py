"""The occupancy grid of the core (diffdrive_ros.core.grid): placement, masks, free field."""

import math

from diffdrive_ros.core.grid import clearance, free_field, Grid, square_distance
from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest


def _brute_field(mask: np.ndarray, cap: int) -> np.ndarray:
    """Return every cell's distance to the occupied cells, as squares, floored and capped."""
    occ = np.argwhere(mask)
    rows, cols = np.mgrid[0:mask.shape[0], 0:mask.shape[1]]
    a = np.abs(cols[..., None] - occ[:, 1])
    b = np.abs(rows[..., None] - occ[:, 0])
    d = np.sqrt(np.maximum(a - 1, 0) ** 2 + np.maximum(b - 1, 0) ** 2).min(axis=-1)
    return np.minimum(np.floor(d + 1e-9), cap).astype(np.uint8)


def test_grid_refuses_bad_values_resolution_and_origin() -> None:
    """A 1-D array, a resolution <= 0 and an origin that is not three finite numbers."""
    with pytest.raises(ValueError, match='2-D'):
        Grid(np.zeros(4), 0.05)
    with pytest.raises(ValueError, match='resolution'):
        Grid(np.zeros((2, 2)), 0.0)
    with pytest.raises(ValueError, match='origin'):
        Grid(np.zeros((2, 2)), 0.05, (0.0, math.nan, 0.0))
    with pytest.raises(ValueError, match='origin'):
        Grid(np.zeros((2, 2)), 0.05, (0.0, 0.0))


def test_occupied_mask_threshold_and_unknown_flag() -> None:
    """Values >= occupied_at block; -1 is free by default and occupied with the flag."""
    values = np.array([[0, 59, 60, 100, -1]], dtype=np.int8)
    assert Grid(values, 1.0).occupied.tolist() == [[False, False, True, True, False]]
    assert Grid(values, 1.0, unknown_occupied=True).occupied.tolist() == [
        [False, False, True, True, True]]
    assert Grid(values, 1.0, occupied_at=100).occupied.tolist() == [
        [False, False, False, True, False]]


@settings(max_examples=100, deadline=None)
@given(st.floats(-10, 10), st.floats(-10, 10), st.floats(-math.pi, math.pi),
       st.floats(0.01, 1.0))
def test_to_cells_and_to_map_are_inverse(x: float, y: float, yaw: float, res: float) -> None:
    """Map -> grid -> map is the identity, and the origin is the corner of cell (0, 0)."""
    g = Grid(np.zeros((3, 4)), res, (x, y, yaw))
    pts = np.array([[x, y], [x + 1.0, y - 2.0], [0.3, 0.7]])
    np.testing.assert_allclose(g.to_map(g.to_cells(pts)), pts, atol=1e-9)
    np.testing.assert_allclose(g.to_cells([[x, y]]), [[0.0, 0.0]], atol=1e-12)
    # one cell along the grid's x is (cos yaw, sin yaw) * res in map
    np.testing.assert_allclose(g.to_map([[1.0, 0.0]]),
                               [[x + res * math.cos(yaw), y + res * math.sin(yaw)]], atol=1e-12)


def test_is_occupied_with_origin_yaw() -> None:
    """A grid turned by 90 degrees: its x runs along map y."""
    values = np.zeros((2, 3), dtype=np.int8)
    values[0, 2] = 100  # column 2, row 0
    g = Grid(values, 1.0, (1.0, 0.0, math.pi / 2))
    # cell (2, 0) covers grid [2, 3) x [0, 1): map x in (0, 1], y in [2, 3)
    assert g.is_occupied([[0.5, 2.5]]).tolist() == [True]
    assert g.is_occupied([[0.5, 1.5], [2.5, 0.5], [-5.0, -5.0]]).tolist() == [False] * 3


def test_free_field_equals_brute_force() -> None:
    """The capped separable transform equals the square-to-square distance, floored."""
    rng = np.random.default_rng(3)
    for density, cap in ((0.02, 64), (0.2, 64), (0.001, 5), (0.0, 64)):
        mask = rng.random((37, 53)) < density
        if not mask.any():
            assert np.all(free_field(mask, cap) == cap)
            continue
        np.testing.assert_array_equal(free_field(mask, cap), _brute_field(mask, cap))


def test_free_field_is_a_safe_radius() -> None:
    """No point of a cell is nearer to an occupied cell than the cell's field value."""
    rng = np.random.default_rng(4)
    mask = rng.random((30, 30)) < 0.03
    f = free_field(mask)
    occ = np.argwhere(mask)
    pts = rng.uniform(0, 30, size=(2000, 2))
    ci, cj = pts[:, 0].astype(int), pts[:, 1].astype(int)
    d = square_distance(pts[:, 0, None], pts[:, 1, None], occ[None, :, 1], occ[None, :, 0])
    assert np.all(d.min(axis=1) >= f[cj, ci])


def test_free_field_refuses_a_cap_beyond_int16() -> None:
    """The row pass runs in int16, so the cap stops at 126."""
    with pytest.raises(ValueError, match='cap'):
        free_field(np.zeros((2, 2), bool), 127)


def test_clearance_closed_forms() -> None:
    """A disc beside a wall cell, at a corner, overlapping, and with nothing in reach."""
    values = np.zeros((10, 10), dtype=np.int8)
    values[5, 5] = 100  # the square [0.5, 0.6] x [0.5, 0.6] at 0.1 m
    g = Grid(values, 0.1)
    got = clearance(g, [[0.3, 0.55], [0.4, 0.4], [0.55, 0.45], [0.05, 0.05]], 0.1, reach=0.3)
    np.testing.assert_allclose(got[:3], [0.2 - 0.1, math.hypot(0.1, 0.1) - 0.1, 0.05 - 0.1],
                               atol=1e-12)
    assert got[3] == math.inf


def test_field_bytes_is_three_bytes_per_cell() -> None:
    """values, mask and field: one byte each per cell once the field is built."""
    g = Grid(np.zeros((40, 50), dtype=np.int8), 0.05)
    assert g.field_bytes() == 2 * 2000
    assert g.free_field.dtype == np.uint8
    assert g.field_bytes() == 3 * 2000


def test_clearance_of_many_discs_on_a_fine_map_is_measured_in_groups() -> None:
    """
    Sixteen discs on a 2 mm map: each window is 1023^2 cells, measured one disc at a time.

    Before, all the windows were built at once (the maps review measured 447 MiB for four
    robots at 1 mm): about 300 MB here, where one disc at a time keeps under 60 MB. The
    values are those of the discs one by one.
    """
    import tracemalloc
    values = np.zeros((200, 200), dtype=np.int8)
    values[:, 120:] = 100  # a wall 0.24 m east of the origin, the rest free
    g = Grid(values, 0.002)
    xy = np.column_stack([np.linspace(0.05, 0.2, 16), np.linspace(0.05, 0.35, 16)])
    tracemalloc.start()
    try:
        got = clearance(g, xy, 0.02)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    alone = [float(clearance(g, p[None, :], 0.02)[0]) for p in xy]
    assert got.tolist() == alone
    assert got == pytest.approx(0.24 - xy[:, 0] - 0.02, abs=1e-12)
    assert peak < 60e6, peak
