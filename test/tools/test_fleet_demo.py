"""``demo --fleet``'s picture (``fleet.png``), drawn from made-up series: no ROS, no bag."""

from itertools import combinations
import math

from diffdrive_ros.tools import fleet_demo, plot
import matplotlib.colors
import numpy as np
import pytest


def _series(count: int) -> dict:
    """Each robot on its circle of the demo's layout, its reference beside it."""
    out = {}
    a = np.linspace(0.0, 2.0 * math.pi, 200)
    for name, (x, y, _) in zip(fleet_demo.names(count), fleet_demo.start_poses(count)):
        cx, cy = x, y + fleet_demo.START_OFFSET + fleet_demo.RADIUS
        pose = np.stack([cx + fleet_demo.RADIUS * np.sin(a),
                         cy - fleet_demo.RADIUS * np.cos(a), a], axis=-1)
        track = plot.Track(a, pose, np.full_like(a, 0.2), np.full_like(a, 0.4))
        out[name] = plot.Series(name, 'odom', track, path=pose[:, :2])
    return out


def test_the_legend_covers_no_path_and_every_robot_has_a_colour_of_its_own() -> None:
    """
    Twelve robots (make demo-fleet): the legend is outside the axes; colours far apart.

    Before, the legend sat inside the axes' upper right, over robot12's circle, and the
    colours came from viridis, whose neighbours differ by about a tenth of the RGB range.
    """
    series = _series(12)
    fig = fleet_demo.figure(series)
    try:
        fig.canvas.draw()
        ax = fig.axes[0]
        legend = fig.legends[0].get_window_extent()
        assert not legend.overlaps(ax.get_window_extent())
        lines = [line for line in ax.get_lines() if line.get_label() in series]
        assert len(lines) == 12
        styles = [(matplotlib.colors.to_rgb(line.get_color()), line.get_linestyle())
                  for line in lines]
        gaps = [math.dist(a, b) for (a, sa), (b, sb) in combinations(styles, 2) if sa == sb]
        assert min(gaps) > 0.25, min(gaps)
    finally:
        plot.pyplot().close(fig)


def test_robots_past_the_palette_get_the_next_line_style() -> None:
    """Robot k and robot k + 12 share a colour, never a colour and a style (up to 48)."""
    looks = [fleet_demo.robot_style(i) for i in range(48)]
    assert len(set(looks)) == 48


@pytest.mark.parametrize('count', [1, 12, 13, 40, 100])
def test_the_legend_and_the_labels_are_inside_the_picture_whatever_the_fleet(count: int) -> None:
    """
    1 to 100 robots: legend, axis labels and ticks within the figure; the axes keep their room.

    Before, 40 robots' two-column legend ran off the figure's right edge and the y labels off
    its left; 100 robots left the axes a sixth of the width.
    """
    fig = fleet_demo.figure(_series(count))
    try:
        fig.canvas.draw()
        ax = fig.axes[0]
        renderer = fig.canvas.get_renderer()
        page = fig.bbox.padded(4.0)  # a label a pixel or two past the edge still reads
        legend = fig.legends[0].get_window_extent(renderer)
        for box in (legend, ax.get_tightbbox(renderer)):
            assert page.containsx(box.x0) and page.containsx(box.x1), (box, page)
            assert page.containsy(box.y0) and page.containsy(box.y1), (box, page)
        assert not legend.overlaps(ax.get_window_extent())
        assert ax.get_window_extent().width > 0.5 * fig.bbox.width
        assert len(fig.legends[0].get_texts()) == min(count, fleet_demo.LEGEND_ROBOTS)
        assert ax.get_title().startswith('1 robot,' if count == 1 else f'{count} robots,')
    finally:
        plot.pyplot().close(fig)


def test_no_robot_is_drawn_in_the_references_grey() -> None:
    """Every robot's colour is far from the references' grey (tab:gray was 0.18 from it)."""
    grey = matplotlib.colors.to_rgb(fleet_demo.REFERENCE_COLOR)
    for i in range(48):
        color, _ = fleet_demo.robot_style(i)
        assert math.dist(matplotlib.colors.to_rgb(color), grey) > 0.2, (i, color)
