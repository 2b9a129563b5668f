"""
``calibration_demo [--out DIR]``: miscalibrate a base, record a UMBmark run, calibrate, check.

Offline, with the same core as ``base_node`` (through ``replay``), no ROS graph:

1. the UMBmark commands (:func:`diffdrive_ros.core.calibration.umbmark_commands`: a square
   counter-clockwise, then clockwise) are written to ``DIR/commands``;
2. ``replay`` runs them on a body whose wheels differ from what the odometry believes: E_d =
   r_r / r_l = 1.02 about the nominal mean radius and a separation 3 % wider
   (``true_left_wheel_radius``, ``true_right_wheel_radius``, ``true_wheel_separation``), plus
   the noise asked for; the result, ``DIR/recorded``, has ``joint_states`` and ``ground_truth``
   as a real recording would;
3. ``calibrate`` fits the multipliers from ``DIR/recorded`` into ``DIR/fitted.yaml``;
4. the same commands are replayed with the fitted multipliers (``DIR/calibrated``), and the
   end-pose drift of the odometry from the ground truth is compared with the uncalibrated run;
5. ``DIR/calibration.png`` draws both runs and the drift over time.
"""

import argparse
from dataclasses import dataclass
import math
from pathlib import Path
import shutil
import sys
from typing import Any, Dict, List, Optional, Sequence, Union

from diffdrive_ros.bag.cdr import FixedLayout
from diffdrive_ros.bag.writer import BagWriter
from diffdrive_ros.core.calibration import calibrate, Calibration, PARAMETERS, \
    umbmark_commands, WINDOW
from diffdrive_ros.core.units import NS_PER_S
from diffdrive_ros.params.base import base_config, BASE_PARAMS
from diffdrive_ros.params.files import load_params_file
from diffdrive_ros.params.spec import resolve
from diffdrive_ros.replay.run import replay
from diffdrive_ros.tools import plot as plot_tool
from diffdrive_ros.tools.calibrate import load_run, params_yaml
import numpy as np

PROG = 'calibration_demo'
#: The believed geometry of the demo base.
BELIEVED = {'wheel_radius': 0.05, 'wheel_separation': 0.3}
#: UMBmark's E_d = r_r / r_l of the true body, and its separation against the believed one.
E_D = 1.02
SEPARATION_ERROR = 1.03
#: Start of the command bag, ns (an epoch-sized time, as a recording would have).
START_NS = 1_700_000_000 * NS_PER_S


def true_multipliers(e_d: float = E_D, separation: float = SEPARATION_ERROR,
                     slip: Sequence[float] = (0.0, 0.0)) -> np.ndarray:
    """
    Return the multipliers that make the odometry right: ``[m_l, m_r, m_s]``.

    The true radii keep the nominal mean, ``r_l = 2 r / (1 + E_d)``, ``r_r = E_d r_l``; slip (a
    constant fraction lost) makes the effective radius ``r_i (1 - slip_i)``.
    """
    m_l = 2.0 / (1.0 + e_d)
    return np.array([m_l * (1.0 - slip[0]), m_l * e_d * (1.0 - slip[1]), separation])


def body_params(e_d: float = E_D, separation: float = SEPARATION_ERROR, noise: float = 0.0,
                slip: Sequence[float] = (0.0, 0.0), seed: int = 0) -> Dict[str, Any]:
    """Return the replay parameters of the miscalibrated body (believed multipliers 1)."""
    r, sep = BELIEVED['wheel_radius'], BELIEVED['wheel_separation']
    m_l = 2.0 / (1.0 + e_d)
    return dict(BELIEVED, true_left_wheel_radius=r * m_l, true_right_wheel_radius=r * m_l * e_d,
                true_wheel_separation=sep * separation, encoder_noise_stddev=noise,
                left_wheel_slip=slip[0], right_wheel_slip=slip[1], seed=seed)


def write_commands(path: Path, times: np.ndarray, v: np.ndarray, omega: np.ndarray) -> Path:
    """Write Twist commands at ``times`` (s after :data:`START_NS`) on ``/cmd_vel``."""
    layout = FixedLayout('geometry_msgs/msg/Twist')
    log = START_NS + np.round(times * NS_PER_S).astype(np.int64)
    with BagWriter(path) as writer:
        writer.add_topic('/cmd_vel', 'geometry_msgs/msg/Twist')
        writer.write_many('/cmd_vel', layout.encode_many(len(times), {
            'linear.x': v, 'angular.z': omega}), log)
    return path


@dataclass
class Drift:
    """
    Odometry against ground truth over one replayed run.

    :param t: ``(N,)`` times, s from the start.
    :param odom: ``(N, 3)`` odometry poses.
    :param truth: ``(N, 3)`` ground-truth poses.
    """

    t: np.ndarray
    odom: np.ndarray
    truth: np.ndarray

    @property
    def error(self) -> np.ndarray:
        """Return the position error at every sample, m."""
        return np.hypot(*(self.odom[:, :2] - self.truth[:, :2]).T)

    @property
    def end(self) -> float:
        """Return the end-pose position error, m."""
        return float(self.error[-1])


def drift(bag: Path) -> Drift:
    """Read a replayed bag's ``odom`` and ``ground_truth`` (same ticks) as a :class:`Drift`."""
    series = plot_tool.load(str(bag), 'odom')
    truth = series.others['ground_truth']
    n = min(len(series.odom.t), len(truth.t))
    return Drift(series.odom.t[:n], series.odom.pose[:n], truth.pose[:n])


@dataclass
class DemoResult:
    """
    What the demo found.

    :param truth: the true multipliers.
    :param calibration: the fit.
    :param before: the uncalibrated run.
    :param after: the run with the fitted multipliers.
    :param params_file: the fitted parameter file.
    """

    truth: np.ndarray
    calibration: Calibration
    before: Drift
    after: Drift
    params_file: Path

    @classmethod
    def from_directory(cls, out: Path, slip: Sequence[float] = (0.0, 0.0)) -> 'DemoResult':
        """Re-read a finished demo: the recorded run refitted, the two runs' drift."""
        values = resolve(BASE_PARAMS, BELIEVED)
        cal = calibrate([load_run(out / 'recorded')], base_config(values).geometry,
                        method=values['integration_method'])
        return cls(true_multipliers(slip=slip), cal, drift(out / 'recorded'),
                   drift(out / 'calibrated'), out / 'fitted.yaml')

    @property
    def relative_error(self) -> np.ndarray:
        """Return ``(estimate - truth) / truth`` of the three multipliers."""
        return (self.calibration.multipliers - self.truth) / self.truth

    @property
    def drift_ratio(self) -> float:
        """Return the end-pose drift before over after."""
        return self.before.end / max(self.after.end, 1e-300)

    def lines(self) -> List[str]:
        """Return the summary the demo prints."""
        cal = self.calibration
        out = [f'{"parameter":<32}{"truth":>10}{"estimate":>12}{"1 sigma":>10}{"error":>10}']
        for name, t, est, sd, rel in zip(PARAMETERS, self.truth, cal.multipliers, cal.stddev,
                                         self.relative_error):
            out.append(f'{name:<32}{t:>10.6f}{est:>12.6f}{sd:>10.6f}{100 * rel:>9.4f}%')
        out.append(f'end-pose drift: uncalibrated {self.before.end:.4f} m, calibrated '
                   f'{self.after.end:.2e} m ({self.drift_ratio:.3g}x less)')
        return out


def run_demo(out: Path, *, noise: float = 0.0, slip: Sequence[float] = (0.0, 0.0),
             seed: int = 0, side: float = 1.0, window: float = WINDOW,
             figure: Union[Path, None, bool] = None) -> DemoResult:
    """
    Run steps 1-5 of the module docstring into ``out``.

    :param out: the output directory (replaced).
    :param noise: ``encoder_noise_stddev``, rad.
    :param slip: ``[left, right]`` wheel slip.
    :param seed: the noise seed.
    :param side: the square's side, m.
    :param window: the calibration window, s.
    :param figure: where to draw the figure (default ``out/calibration.png``); ``False``
        draws none, for callers that want the numbers only (the ``calibration_demo`` command
        always draws it: the figure is part of the demo).
    :returns: the numbers.
    """
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    times, v, omega = umbmark_commands(side=side)
    commands = write_commands(out / 'commands', times, v, omega)
    body = body_params(noise=noise, slip=slip, seed=seed)
    recorded = out / 'recorded'
    replay(str(commands), str(recorded), params=resolve(BASE_PARAMS, body), ground_truth=True)
    values = resolve(BASE_PARAMS, BELIEVED)
    geometry = base_config(values).geometry
    run = load_run(recorded)
    cal = calibrate([run], geometry, method=values['integration_method'], window=window)
    params_file = out / 'fitted.yaml'
    params_file.write_text(params_yaml(cal, values, [str(recorded)]), encoding='utf-8')
    fitted = load_params_file(str(params_file), 'base_node')
    calibrated = out / 'calibrated'
    replay(str(commands), str(calibrated), params=resolve(BASE_PARAMS, dict(body, **fitted)),
           ground_truth=True)
    result = DemoResult(true_multipliers(slip=slip), cal, drift(recorded), drift(calibrated),
                        params_file)
    if figure is not False:
        draw(result, figure or out / 'calibration.png')
    return result


def draw(result: DemoResult, path: Path) -> Path:
    """Draw both runs (odometry against ground truth) and the drift over time."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, (ax_b, ax_a, ax_err) = plt.subplots(1, 3, figsize=(15, 4.8))
    b, a = result.before, result.after
    for ax, run, title in ((ax_b, b, 'believed geometry (uncalibrated)'),
                           (ax_a, a, 'fitted multipliers (calibrated)')):
        ax.plot(run.truth[:, 0], run.truth[:, 1], color='tab:green', lw=2.5, alpha=0.6,
                label='ground truth')
        ax.plot(run.odom[:, 0], run.odom[:, 1], color='tab:blue', lw=1.0, ls='--',
                label='odometry')
        ax.plot(*run.truth[-1, :2], 'o', color='tab:green')
        ax.plot(*run.odom[-1, :2], 's', color='tab:blue', mfc='none')
        ax.set_aspect('equal', adjustable='datalim')
        ax.set_xlabel('x (m)')
        ax.set_ylabel('y (m)')
        ax.set_title(f'{title}\nend-pose drift {run.end:.2g} m', fontsize=10)
        ax.legend(fontsize=8, loc='lower left')
        ax.grid(True, alpha=0.3)
    floor = 1e-12
    ax_err.semilogy(b.t, np.maximum(b.error, floor), color='tab:red',
                    label=f'uncalibrated: end {b.end:.3f} m')
    ax_err.semilogy(a.t, np.maximum(a.error, floor), color='tab:blue',
                    label=f'calibrated: end {a.end:.1e} m')
    ax_err.set_xlabel('time (s)')
    ax_err.set_ylabel('|odometry - ground truth| (m)')
    rel = result.relative_error * 100
    ax_err.set_title('drift over the UMBmark run (ccw, then cw square)\nmultiplier errors '
                     + ', '.join(f'{x:+.3f} %' for x in rel), fontsize=10)
    ax_err.legend(fontsize=9)
    ax_err.grid(True, which='both', alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def main(argv: Optional[List[str]] = None) -> int:
    """Entry point of ``calibration_demo``."""
    parser = argparse.ArgumentParser(prog=PROG, description='Miscalibrate a simulated base, '
                                     'record a UMBmark run, calibrate it and check the drift.')
    parser.add_argument('--out', default='out/calibration', help='output directory '
                        '(replaced; default out/calibration)')
    parser.add_argument('--noise', type=float, default=0.0,
                        help='encoder_noise_stddev of the body, rad (default 0)')
    parser.add_argument('--slip', type=float, nargs=2, default=(0.0, 0.0),
                        metavar=('LEFT', 'RIGHT'), help='wheel slip of the body (default 0 0)')
    parser.add_argument('--seed', type=int, default=0, help='noise seed (default 0)')
    args = parser.parse_args(argv)
    result = run_demo(Path(args.out), noise=args.noise, slip=args.slip, seed=args.seed)
    for note in result.calibration.notes:
        print(f'{PROG}: warning: {note}', file=sys.stderr)
    print('\n'.join(result.lines()))
    print(f'wrote {result.params_file} and {Path(args.out) / "calibration.png"}')
    return 0 if math.isfinite(result.drift_ratio) else 1


if __name__ == '__main__':
    sys.exit(main())
