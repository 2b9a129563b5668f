"""
The calibration demo end to end: a miscalibrated base, a UMBmark run, calibrate, check.

E_d = 1.02 and a separation 3 % off; the fit must find the true multipliers within 0.2 %, and
replaying the commands with them must cut the end-pose drift at least 20x. With encoder noise
and slip the estimate must degrade gracefully and its reported uncertainty cover the truth.
"""

from pathlib import Path

from diffdrive_ros.tools import calibration_demo as demo
import numpy as np
import pytest

pytestmark = pytest.mark.slow  # demo runs (about 8 s)


def test_noise_free_demo_recovers_the_multipliers_and_removes_the_drift(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """Within 0.2 % (to rounding, in fact), drift cut >= 20x, the figure drawn."""
    assert demo.main(['--out', str(tmp_path / 'demo')]) == 0
    out = capsys.readouterr().out
    result = demo.DemoResult.from_directory(tmp_path / 'demo')
    assert np.all(np.abs(result.relative_error) < 2e-3)
    assert np.all(np.abs(result.relative_error) < 1e-9)
    assert result.calibration.separation_identified
    assert result.before.end > 0.1
    assert result.drift_ratio >= 20.0
    assert (tmp_path / 'demo' / 'calibration.png').stat().st_size > 10_000
    assert (tmp_path / 'demo' / 'fitted.yaml').is_file()
    assert 'wheel_separation_multiplier' in out and 'x less' in out


@pytest.mark.parametrize('noise, slip, seed', [(0.002, (0.0, 0.0), 1),
                                               (0.002, (0.01, 0.02), 2),
                                               (0.005, (0.02, 0.0), 3)])
def test_noise_and_slip_degrade_gracefully_and_sigma_covers_the_truth(
        tmp_path: Path, noise: float, slip: tuple, seed: int) -> None:
    """
    Reading noise and slip: still within 0.2 %, within 3 sigma, drift still cut >= 20x.

    With slip the truth is the effective radius r (1 - slip) (the slip here is a constant
    fraction, which is a smaller wheel to the odometry).
    """
    result = demo.run_demo(tmp_path / 'demo', noise=noise, slip=slip, seed=seed, figure=False)
    assert not (tmp_path / 'demo' / 'calibration.png').exists()  # drawn in the test above
    cal = result.calibration
    err = cal.multipliers - result.truth
    assert np.all(np.abs(result.relative_error) < 2e-3), result.relative_error
    assert np.all(cal.stddev > 0)
    assert np.all(np.abs(err) < 3 * cal.stddev), err / cal.stddev
    assert result.drift_ratio >= 20.0, result.lines()
    np.testing.assert_allclose(demo.true_multipliers(slip=slip)[:2],
                               demo.true_multipliers()[:2] * (1 - np.array(slip)))
