"""Odometry calibration (core): alignment, windows, recovery, identifiability, uncertainty."""

import math

from diffdrive_ros.core.base import BaseConfig, simulate
from diffdrive_ros.core.calibration import (
    calibrate, CalibrationError, dead_reckon, estimate_offset, make_run, PARAMETERS,
    umbmark_commands, window_bounds)
from diffdrive_ros.core.integrators import integrate
from diffdrive_ros.core.kinematics import Geometry
import numpy as np
import pytest

BELIEVED = Geometry(0.05, 0.3)
R_L, R_R, SEP = 0.05 * 2 / 2.02, 0.05 * 2 / 2.02 * 1.02, 0.3 * 1.03   # E_d = 1.02, l +3 %
TRUTH = np.array([R_L / 0.05, R_R / 0.05, 1.03])
DT = 0.02


def recorded(times, v, omega, *, noise: float = 0.0, seed: int = 0,
             method: str = 'trapezoidal', name: str = 'run'):
    """Simulate the miscalibrated body on commands; return the run (encoders + truth)."""
    cfg = BaseConfig(BELIEVED, cmd_vel_timeout=0.0, true_left_wheel_radius=R_L,
                     true_right_wheel_radius=R_R, true_wheel_separation=SEP,
                     encoder_noise_stddev=noise, seed=seed, integration_method=method)
    ticks = np.arange(0.0, times[-1] + 1.0, DT)
    out = simulate(cfg, times, v, omega, ticks)
    return make_run(name, ticks, out['wheel_angles'], ticks, out['true_pose'])


def umbmark(**kwargs):
    """Record the UMBmark run (a 1 m square ccw, then cw)."""
    return recorded(*umbmark_commands(), **kwargs)


def test_umbmark_commands_close_the_square_with_the_believed_geometry() -> None:
    """Each square of commands turns 4 x 90 degrees and ends where it started, both ways."""
    t, v, w = umbmark_commands(side=1.0, speed=0.5, turn_rate=1.0, rate=1000.0)
    dt = np.diff(t, append=t[-1] + 1e-3)
    pose = integrate('exact', [0, 0, 0], v, w, dt)
    half = len(t) // 2
    np.testing.assert_allclose(pose[-1], [0, 0, 0], atol=5e-3)
    assert np.max(pose[:half, 0]) == pytest.approx(1.0, abs=2e-3)
    assert np.sum(w * dt) == pytest.approx(0.0, abs=5e-3)       # ccw then cw: net zero
    assert np.sum(np.abs(w) * dt) == pytest.approx(4 * math.pi, abs=5e-3)


def test_make_run_interpolates_angles_at_the_reference_times() -> None:
    """Encoder angles are linear-interpolated onto reference stamps; outside ones dropped."""
    enc_t = np.arange(0.0, 2.01, 0.1)
    enc = np.column_stack([2 * enc_t, 3 * enc_t])
    ref_t = np.arange(-0.05, 2.2, 0.05)
    ref = np.zeros((ref_t.size, 3))
    ref[3, 0] = np.nan                        # a bad sample is dropped
    run = make_run('r', enc_t, enc, ref_t, ref)
    assert run.t[0] >= 0.0 and run.t[-1] <= 2.0 + 1e-12
    inside = int(np.sum((ref_t >= enc_t[0]) & (ref_t <= enc_t[-1])))
    assert np.isfinite(run.reference).all() and run.t.size == inside - 1
    np.testing.assert_allclose(run.angles, np.column_stack([2 * run.t, 3 * run.t]), atol=1e-12)
    with pytest.raises(CalibrationError, match='only 3 reference poses'):
        make_run('short', enc_t, enc, ref_t[:5], ref[:5])


def test_windows_share_no_sample_and_cover_the_run() -> None:
    """Consecutive windows of >= the length, one sample apart; a short tail joins the last."""
    t = np.arange(0, 1001) * 0.01
    bounds = window_bounds(t, 2.0)
    assert bounds[0][0] == 0 and bounds[-1][1] == 1000
    for (a, b), (c, _) in zip(bounds, bounds[1:]):
        assert c == b + 1 and t[b] - t[a] >= 2.0 - 1e-9
    assert all(b > a for a, b in bounds)


@pytest.mark.parametrize('method', ['euler', 'trapezoidal', 'exact'])
def test_umbmark_recovers_the_true_multipliers_exactly(method: str) -> None:
    """Noise-free: the fit finds E_d and the separation to rounding, whatever the integrator."""
    cal = calibrate([umbmark(method=method)], BELIEVED, method=method)
    assert cal.separation_identified and not cal.notes
    np.testing.assert_allclose(cal.multipliers, TRUTH, rtol=1e-9)
    fit = cal.runs[0]
    assert fit.drift_before > 0.1 and fit.drift_after < 1e-9
    assert fit.rms_after < 1e-9 < fit.rms_before


def test_dead_reckon_with_the_true_geometry_is_the_reference() -> None:
    """Re-integrating the encoders with the true geometry reproduces ground truth."""
    run = umbmark()
    poses = dead_reckon(run, Geometry(0.05, 0.3, *TRUTH), 'trapezoidal')
    np.testing.assert_allclose(poses[:, :2], run.reference[:, :2], atol=1e-9)


def _straight():
    return recorded(np.array([0.0, 8.0, 16.0]), np.array([0.4, -0.4, 0.0]), np.zeros(3),
                    name='straight')


def _circle():
    return recorded(np.array([0.0, 15.0]), np.array([0.3, 0.0]), np.array([0.5, 0.0]),
                    name='circle')


@pytest.mark.parametrize('make', [_straight, _circle])
def test_one_wheel_ratio_cannot_see_the_separation(make) -> None:
    """Straight runs (or one circle) are flagged; the separation is kept, the radii fitted."""
    cal = calibrate([make()], BELIEVED)
    assert not cal.separation_identified
    assert cal.multipliers[2] == 1.0 and cal.stddev[2] == 0.0
    assert 'not identifiable' in cal.notes[0] and 'wheel_separation_multiplier' in cal.notes[0]
    assert cal.singular_ratio < 1e-3


def test_runs_that_each_miss_the_separation_identify_it_jointly() -> None:
    """A straight run and one circle, each blind to l alone, fix all three together."""
    cal = calibrate([_straight(), _circle()], BELIEVED)
    assert cal.separation_identified
    np.testing.assert_allclose(cal.multipliers, TRUTH, rtol=1e-9)
    assert [f.name for f in cal.runs] == ['straight', 'circle']


def test_degenerate_and_short_runs_are_refused() -> None:
    """No motion, and too few windows for three parameters, are errors naming the problem."""
    still = recorded(np.array([0.0]), np.array([0.0]), np.array([0.0]))
    with pytest.raises(CalibrationError, match='did not turn'):
        calibrate([still], BELIEVED)
    with pytest.raises(CalibrationError, match='too short'):
        calibrate([umbmark()], BELIEVED, window=100.0)
    with pytest.raises(ValueError, match='window'):
        calibrate([umbmark()], BELIEVED, window=0.0)
    with pytest.raises(ValueError, match='integration method'):
        calibrate([umbmark()], BELIEVED, method='rk4')


@pytest.mark.slow
def test_encoder_noise_degrades_gracefully_and_the_uncertainty_covers_the_truth() -> None:
    """
    With 2 mrad reading noise the estimates stay within 0.2 % and within 3 sigma of the truth.

    Over 12 seeds the normalised errors (estimate - truth) / sigma have an RMS near 1 (between
    0.5 and 1.6): the reported sigma is neither far too small nor uselessly large.
    """
    z = []
    for seed in range(12):
        cal = calibrate([umbmark(noise=0.002, seed=seed)], BELIEVED)
        assert cal.separation_identified
        err = cal.multipliers - TRUTH
        assert np.all(np.abs(err / TRUTH) < 2e-3), (seed, err)
        assert np.all(np.abs(err) < 3 * cal.stddev), (seed, err / cal.stddev)
        z.extend(err / cal.stddev)
    assert 0.5 < float(np.sqrt(np.mean(np.square(z)))) < 1.6
    louder = calibrate([umbmark(noise=0.01, seed=1)], BELIEVED)
    assert np.all(louder.stddev > cal.stddev)       # more noise: honestly less certain


def test_parameter_names_are_the_base_node_multipliers() -> None:
    """The estimates are named as base_node's parameters, in the order returned."""
    assert PARAMETERS == ('left_wheel_radius_multiplier', 'right_wheel_radius_multiplier',
                          'wheel_separation_multiplier')


def _in_units(run, scale: float):
    """Return the same run with every length times ``scale`` (another unit, a bigger robot)."""
    from diffdrive_ros.core.calibration import Run

    ref = run.reference.copy()
    ref[:, :2] *= scale
    return Run(run.name, run.t, run.angles, ref)


@pytest.mark.parametrize('make', [umbmark, _straight, _circle])
def test_the_identifiability_verdict_does_not_depend_on_units(make) -> None:
    """
    The same run in km, m, mm (and a robot 10 x larger): the same verdict and estimates.

    The threshold is applied to the whitened Jacobian, whose residuals are in units of the
    encoder reading noise whatever the length unit; the raw one mixes lengths and radians.
    """
    run = make()
    results = []
    for scale in (1e-3, 1.0, 10.0, 1e3):
        geometry = Geometry(0.05 * scale, 0.3 * scale)
        results.append(calibrate([_in_units(run, scale)], geometry))
    verdicts = [cal.separation_identified for cal in results]
    assert verdicts == [make is umbmark] * 4, verdicts
    for cal in results[1:]:
        if cal.separation_identified:     # (else the ratio is rounding, ~1e-9)
            assert cal.singular_ratio == pytest.approx(results[0].singular_ratio, rel=1e-6)
        np.testing.assert_allclose(cal.multipliers, results[0].multipliers, rtol=1e-9)


def test_a_known_clock_offset_is_undone_exactly() -> None:
    """Encoder stamps 50 ms late: given the offset the fit is exact; estimated, within 0.5 ms."""
    cfg = BaseConfig(BELIEVED, cmd_vel_timeout=0.0, true_left_wheel_radius=R_L,
                     true_right_wheel_radius=R_R, true_wheel_separation=SEP)
    times, v, omega = umbmark_commands()
    ticks = np.arange(0.0, times[-1] + 1.0, DT)
    out = simulate(cfg, times, v, omega, ticks)
    for offset in (0.05, -0.2):
        args = (ticks + offset, out['wheel_angles'], ticks, out['true_pose'])
        cal = calibrate([make_run('late', *args, offset=offset)], BELIEVED)
        np.testing.assert_allclose(cal.multipliers, TRUTH, rtol=1e-9)
        assert cal.runs[0].offset == offset
        assert estimate_offset(*args) == pytest.approx(offset, abs=5e-4)
        assert make_run('late', *args, offset=None).offset == pytest.approx(offset, abs=5e-4)


#: The body of the unmodelled test: the true radii and separation, and slip on both wheels.
SLIP_L, SLIP_R = 0.01, 0.02
#: What the fit should find: the effective radii r (1 - slip), the true separation.
EFFECTIVE = np.array([R_L * (1 - SLIP_L) / 0.05, R_R * (1 - SLIP_R) / 0.05, 1.03])


def unmodelled(offset: float, seed: int = 0):
    """
    Record a UMBmark run the fit does not model: streams as two real drivers would record them.

    The dynamic plant (eqs. 2.13-2.14, torque-limited, integrated in closed form, not by the
    fit's integrator), slip of 1 % and 2 %, 2 mrad encoder reading noise (:mod:`.noise`),
    ticks 100 Hz with +-3 ms jitter; the encoder stamps 2 ms (1 sigma) jittered and ``offset``
    late; the reference every other tick (50 Hz), its stamps jittered by 2 ms.
    """
    rng = np.random.default_rng(seed)
    times, v, omega = umbmark_commands()
    cfg = BaseConfig(BELIEVED, cmd_vel_timeout=0.0, model='dynamic', max_wheel_torque=5.0,
                     true_left_wheel_radius=R_L, true_right_wheel_radius=R_R,
                     true_wheel_separation=SEP, left_wheel_slip=SLIP_L,
                     right_wheel_slip=SLIP_R, encoder_noise_stddev=0.002, seed=seed)
    ticks = np.arange(0.0, times[-1] + 1.0, 0.01)
    ticks = np.sort(ticks + rng.uniform(-0.003, 0.003, ticks.size))
    out = simulate(cfg, times, v, omega, ticks)
    ref = np.arange(0, ticks.size, 2)
    return (ticks + offset + rng.normal(0.0, 0.002, ticks.size), out['wheel_angles'],
            ticks[ref] + rng.normal(0.0, 0.002, ref.size), out['true_pose'][ref])


@pytest.mark.slow
def test_data_the_fit_does_not_model_leave_a_small_bias_once_the_offset_is_estimated(
        capsys: pytest.CaptureFixture) -> None:
    """
    Dynamic plant, slip, noise, jittered stamps, encoders 50 ms late: the bias, printed.

    Ignored, the 50 ms offset biases the radii by about 1 % (a limit of a fit that trusts the
    stamps); estimated (to within 5 ms), it leaves less than 0.2 %, within 3 sigma. Over 8
    seeds (numbers in the report of issue 16) the mean bias was below 0.03 %, against a spread
    of 0.03-0.08 %. The test prints one seed's numbers (``pytest -s``).
    """
    lines = []
    data = unmodelled(0.05)
    for label, offset in (('offset ignored', 0.0), ('offset estimated', None)):
        run = make_run('unmodelled', *data, offset=offset)
        cal = calibrate([run], BELIEVED)
        bias = (cal.multipliers - EFFECTIVE) / EFFECTIVE
        lines.append(f'{label:17s} offset {run.offset * 1e3:6.2f} ms; bias % '
                     + ' '.join(f'{b:+.3f}' for b in 100 * bias) + '; bias / sigma '
                     + ' '.join(f'{z:+.2f}' for z in (cal.multipliers - EFFECTIVE) / cal.stddev))
        if offset is None:
            assert run.offset == pytest.approx(0.05, abs=5e-3)
            assert np.all(np.abs(bias) < 2e-3), bias
            assert np.all(np.abs(cal.multipliers - EFFECTIVE) < 3 * cal.stddev)
            assert cal.separation_identified
        else:
            assert np.max(np.abs(bias[:2])) > 5e-3, bias    # the limit, when it is ignored
    with capsys.disabled():
        print('\nunmodelled UMBmark run, truth [m_l, m_r, m_s] = '
              + ' '.join(f'{x:.5f}' for x in EFFECTIVE) + '\n' + '\n'.join(lines))
