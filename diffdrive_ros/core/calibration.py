"""
Odometry calibration: wheel radii and separation from encoder angles and reference poses.

The odometry of ``base_node`` is eq. 1.5 with the *believed* geometry (nominal radius r and
separation l times the multipliers ``m_l``, ``m_r``, ``m_s``) on the encoder increments,
integrated with eq. 1.10, eq. 1.11 or the exact arc. Given a run's wheel angles and a reference
pose stream (ground truth, motion capture), :func:`calibrate` finds the multipliers whose
re-integrated odometry comes closest to the reference:

0. the encoder angles are interpolated at the reference times, shifted by the clocks'
   offset when there is one (**Clocks** below);
1. the run is cut into consecutive **windows** of ``window`` seconds (one sample apart, so two
   windows share no encoder reading and their errors are independent);
2. in each window the odometry starts at the reference pose and integrates the encoder
   increments, eq. 1.5 per step (``ds = (r_r dphi_r + r_l dphi_l) / 2``,
   ``dtheta = (r_r dphi_r - r_l dphi_l) / l``) with the chosen integrator;
3. the residual of a window is its end-pose error ``[dx, dy, dyaw]``, whitened by the error
   covariance that independent reading noise on the encoders would give it (its shape,
   :meth:`_Problem.noise_shape`, follows from the path to first order; its scale is estimated):
   generalised least squares, so a heading error and the lateral error it causes are not
   counted twice, and a window that turns on the spot is weighed as it deserves;
4. Gauss-Newton minimises the sum of squares over all windows of all runs (many bags are one
   joint problem), with a numerical Jacobian, twice (the noise shape is re-evaluated at the
   first estimate); the covariance of the estimate is ``s^2 (J^T J)^-1`` with ``s^2`` the
   whitened residual variance per degree of freedom (an estimate of the reading variance).
   The uncertainty is right when encoder noise is what spoils the odometry; other errors
   (reference noise, random slip) scale it but do not have its shape.

**What it follows.** The least-squares odometry calibration of G. Antonelli, S. Chiaverini and
G. Fusco, *A calibration method for odometry of mobile robots based on the least-squares
technique: theory and experimental validation*, IEEE Transactions on Robotics 21(5), 2005,
which estimates the same three quantities (there as ``r_r / b``, ``r_l / b``, ``r_r``, ``r_l``)
from the poses reached by runs with known start. It differs in three ways: Antonelli et al.
solve two *linear* least-squares problems (heading first, then position given the heading) on
whole runs with the Euler rule, where this solves one joint nonlinear problem on windows with
the integrator the odometry really uses; the windows make one long run many independent
observations, weighted by a noise model, and give the uncertainty from the data; and it takes
any path, not only their test trajectories. The classic alternative, UMBmark (J. Borenstein and
L. Feng, *Measurement and correction of systematic odometry errors in mobile robots*, IEEE
Transactions on Robotics and Automation 12(6), 1996), drives a 4 m square clockwise and
counter-clockwise and corrects E_d (the wheel diameter ratio) and E_b (the wheelbase) in closed
form from the centroids of the return-position errors. Its square both ways is the run the demo
drives; its correction formulas assume that path and small errors, which the fit here does not.

**Identifiability.** The model depends on the wheel increments only through eq. 1.5. When every
window turns its wheels in one ratio (straight driving, or one constant circle), the data see
two combinations of the three parameters only (the mean radius and the ratio
``(r_r - r_l) / l``, for straight runs), so the separation cannot be told from the radius
difference. The fit detects this from the *whitened* Jacobian at the believed multipliers
(smallest singular value against the largest, :data:`IDENTIFIABLE_RATIO`) and then keeps the
separation at its believed value, fits the radii alone and says so
(:attr:`Calibration.separation_identified`). Whitened means: the residuals of step 3, each
window's ``[dx, dy, dyaw]`` times the Cholesky factor of its inverse noise shape, so every
residual is in units of the encoder reading noise (radians of reading), whatever the length
unit of the run; the parameters are multipliers, dimensionless. The squared singular values
are then those of the Fisher information ``J^T Sigma^-1 J`` of the estimate (up to the reading
variance), whose rank is the test of local identifiability (T. J. Rothenberg, *Identification
in parametric models*, Econometrica 39(3), 1971), and their ratio is the inverse condition
number of the scaled problem (D. A. Belsley, E. Kuh and R. E. Welsch, *Regression
Diagnostics*, Wiley 1980, ch. 3: scale before judging collinearity). The raw Jacobian would mix
metres and radians: the same run in kilometres would weigh only its headings, which do not see
the overall scale, and be called unidentifiable.

**Clocks.** The encoder angles are matched to each reference pose at the same stamp. When
the two streams are stamped by different clocks (motion capture on another machine, a driver
that stamps on receipt) a reference pose at ``t`` belongs with the encoder reading stamped
``t + offset``: give the offset, or let :func:`estimate_offset` find it (``make_run(...,
offset=None)``). An offset that is ignored biases the fit: 50 ms gave about 1 % on the radii
in the test on the dynamic plant (``test_calibration.py``), where the estimate leaves less than
0.1 %. Other things the fit does not model (the dynamic plant's own integration, stamp jitter,
slip that varies) are left in the residuals; they inflate ``s^2`` and so the reported sigma,
but they are not in its shape.

**Slip** as this package simulates it (a constant fraction of the rim motion lost) is exactly a
smaller radius, so the radii found are the *effective* ones, ``r (1 - slip)``: the values that
make the odometry right.

numpy only, no ROS.
"""

from dataclasses import dataclass, field
import math
from typing import List, Optional, Sequence, Tuple

from diffdrive_ros.core.geometry import wrap_angle
from diffdrive_ros.core.integrators import integrate, INTEGRATORS
from diffdrive_ros.core.kinematics import Geometry
import numpy as np
from numpy.typing import ArrayLike

#: Names of the three estimated parameters, in order (the base_node parameter names).
PARAMETERS = ('left_wheel_radius_multiplier', 'right_wheel_radius_multiplier',
              'wheel_separation_multiplier')
#: Default window length, s.
WINDOW = 2.0
#: Below this ratio of the smallest to the largest singular value of the whitened Jacobian
#: (residuals in reading-noise units, parameters as multipliers) a direction of the parameters
#: is taken as not seen by the data.
IDENTIFIABLE_RATIO = 1e-3
#: Fewest windows over all runs (3 residuals each, for 3 parameters and their uncertainty).
MIN_WINDOWS = 2
#: Fewest reference samples a run must have.
MIN_SAMPLES = 10
#: Largest time offset between the encoder and reference stamps searched for, s.
MAX_OFFSET = 0.5
#: Step of the reference increments the offset estimate compares, s.
OFFSET_STEP = 0.1
_STEP = 1e-6       # central-difference step on the multipliers
_STILL = 2e-5      # rad: wheels that turned less did not move (1 um of rim at r = 5 cm)
_ITERATIONS = 20
_TOLERANCE = 1e-12


class CalibrationError(ValueError):
    """Data that cannot be calibrated from; the message names the run and the problem."""


@dataclass(frozen=True)
class Run:
    """
    One run, resampled onto the reference times.

    :param name: the run's name (its bag), for messages.
    :param t: ``(N,)`` times, s, strictly increasing.
    :param angles: ``(N, 2)`` encoder angles ``[left, right]``, rad, at ``t``.
    :param reference: ``(N, 3)`` reference poses ``[x, y, yaw]`` at ``t``.
    :param offset: how much later the encoder stamps are than the reference stamps of the
        same instant, s (the angles were taken at encoder time ``t + offset``).
    """

    name: str
    t: np.ndarray
    angles: np.ndarray
    reference: np.ndarray
    offset: float = 0.0

    @property
    def duration(self) -> float:
        """Return the time the run spans, s."""
        return float(self.t[-1] - self.t[0])

    @property
    def distance(self) -> float:
        """Return the reference path length, m."""
        steps = np.diff(self.reference[:, :2], axis=0)
        return float(np.sum(np.hypot(steps[:, 0], steps[:, 1])))

    @property
    def turned(self) -> float:
        """Return the total absolute heading change of the reference, rad."""
        return float(np.sum(np.abs(wrap_angle(np.diff(self.reference[:, 2])))))


def make_run(name: str, encoder_t: ArrayLike, encoder_angles: ArrayLike, reference_t: ArrayLike,
             reference_pose: ArrayLike, *, offset: Optional[float] = 0.0) -> Run:
    """
    Align encoder readings with reference poses: angles interpolated at the reference times.

    Samples with a non-finite value are dropped, both streams are sorted by time (repeated
    times keep their first sample), and only reference samples inside the encoder record are
    kept (linear interpolation of the accumulated angles; exact when the two streams share
    stamps, as ``joint_states`` and ``ground_truth`` do). A reference pose stamped ``t`` is
    matched with the encoder angles at encoder time ``t + offset``: the two clocks may differ
    (motion capture on another machine, a driver that stamps on receipt).

    :param name: the run's name, for messages.
    :param encoder_t: ``(M,)`` joint state times, s.
    :param encoder_angles: ``(M, 2)`` wheel angles ``[left, right]``, rad (accumulated).
    :param reference_t: ``(N,)`` reference pose times, s.
    :param reference_pose: ``(N, 3)`` reference poses ``[x, y, yaw]``.
    :param offset: how much later the encoder stamps are than the reference's, s; None
        estimates it (:func:`estimate_offset`, within :data:`MAX_OFFSET`).
    :returns: the run.
    :raises CalibrationError: if fewer than :data:`MIN_SAMPLES` aligned samples remain.
    """
    et, ea = _clean(encoder_t, encoder_angles, 2)
    rt, rp = _clean(reference_t, reference_pose, 3)
    if et.size < 2:
        raise CalibrationError(f'{name}: {et.size} usable joint states; need at least 2')
    if offset is None:
        offset = estimate_offset(et, ea, rt, rp, name=name)
    elif not math.isfinite(offset):
        raise ValueError(f'offset = {offset!r} is invalid: must be finite')
    inside = (rt + offset >= et[0]) & (rt + offset <= et[-1])
    rt, rp = rt[inside], rp[inside]
    if rt.size < MIN_SAMPLES:
        raise CalibrationError(
            f'{name}: only {rt.size} reference poses fall within the joint states '
            f'({et[0]:.3f} s to {et[-1]:.3f} s); need at least {MIN_SAMPLES}: too short a run '
            'or the two topics do not overlap in time')
    at = rt + offset
    angles = np.column_stack([np.interp(at, et, ea[:, 0]), np.interp(at, et, ea[:, 1])])
    return Run(name, rt, angles, rp, float(offset))


def estimate_offset(encoder_t: np.ndarray, encoder_angles: np.ndarray, reference_t: np.ndarray,
                    reference_pose: np.ndarray, *, name: str = 'run',
                    limit: float = MAX_OFFSET) -> float:
    """
    Estimate how much later the encoder stamps are than the reference stamps (clean streams).

    For a trial offset d the reference is cut into steps of :data:`OFFSET_STEP` seconds, and
    its heading change and its advance along the mid heading over each step are regressed,
    each by linear least squares, on the two wheels' angle changes over the same step shifted
    by d. Eq. 1.5 makes both exactly linear in the wheel increments, with coefficients that
    are the unknown geometry (``r_r / l``, ``r_l / l``, ``r_r / 2``, ``r_l / 2``), so no
    geometry is assumed; the cost is the unexplained fraction of each, summed. It is searched
    over ``[-limit, limit]`` on a grid (5 ms, then 1 ms around the best) and refined by a
    parabola through the best three points. This is time-delay estimation by maximising the
    fit between two records of the same motion, as cross-correlation does (C. H. Knapp and
    G. C. Carter, *The generalized correlation method for estimation of time delay*, IEEE
    Transactions on Acoustics, Speech and Signal Processing 24(4), 1976), with the regression
    in place of a fixed gain. It needs changes of speed (starts, stops, turns): a run at one
    constant twist does not show its offset. The offset is then held fixed in the fit, so its
    own uncertainty (a few ms with ms stamp jitter) is not in the multipliers' sigma.

    :param encoder_t: ``(M,)`` increasing encoder times, s.
    :param encoder_angles: ``(M, 2)`` accumulated angles ``[left, right]``, rad.
    :param reference_t: ``(N,)`` increasing reference times, s.
    :param reference_pose: ``(N, 3)`` reference poses.
    :param name: the run's name, for messages.
    :param limit: the largest offset searched, s.
    :returns: the offset, s.
    :raises CalibrationError: if the streams overlap too little to estimate it.
    """
    lo, hi = encoder_t[0] + limit, encoder_t[-1] - limit
    grid_t = np.arange(max(lo, reference_t[0]), min(hi, reference_t[-1]), OFFSET_STEP)
    if grid_t.size < MIN_SAMPLES:
        raise CalibrationError(f'{name}: too short an overlap of the joint states and the '
                               f'reference to estimate their time offset (+-{limit:g} s)')
    pose = np.column_stack([np.interp(grid_t, reference_t, reference_pose[:, 0]),
                            np.interp(grid_t, reference_t, reference_pose[:, 1]),
                            np.interp(grid_t, reference_t, np.unwrap(reference_pose[:, 2]))])
    d_pose = np.diff(pose, axis=0)
    mid = pose[:-1, 2] + d_pose[:, 2] / 2.0
    targets = np.column_stack([d_pose[:, 2],
                               d_pose[:, 0] * np.cos(mid) + d_pose[:, 1] * np.sin(mid)])
    scale = np.sum(targets ** 2, axis=0)
    if not np.all(scale > 0):
        raise CalibrationError(f'{name}: the reference does not move and turn, so the time '
                               'offset of the joint states cannot be estimated')

    def cost(d: float) -> float:
        at = grid_t + d
        inc = np.diff(np.column_stack([np.interp(at, encoder_t, encoder_angles[:, 0]),
                                       np.interp(at, encoder_t, encoder_angles[:, 1])]),
                      axis=0)
        coef, *_ = np.linalg.lstsq(inc, targets, rcond=None)
        return float(np.sum(np.sum((targets - inc @ coef) ** 2, axis=0) / scale))

    coarse = np.linspace(-limit, limit, 2 * int(round(limit / 5e-3)) + 1)   # 5 ms apart
    best = float(coarse[int(np.argmin([cost(d) for d in coarse]))])
    fine = np.clip(best + np.arange(-5, 6) * 1e-3, -limit, limit)        # 1 ms apart
    costs = np.array([cost(d) for d in fine])
    k = int(np.argmin(costs))
    if 0 < k < fine.size - 1:
        c0, c1, c2 = costs[k - 1:k + 2]
        curve = c0 - 2.0 * c1 + c2
        if curve > 0:
            return float(fine[k] + 0.5e-3 * (c0 - c2) / curve)
    return float(fine[k])


def _clean(t: ArrayLike, values: ArrayLike, width: int) -> Tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t, dtype=float).reshape(-1)
    values = np.asarray(values, dtype=float).reshape(-1, width)
    if values.shape[0] != t.size:
        raise ValueError(f'{t.size} times but {values.shape[0]} samples')
    keep = np.isfinite(t) & np.all(np.isfinite(values), axis=1)
    t, values = t[keep], values[keep]
    order = np.argsort(t, kind='stable')
    t, values = t[order], values[order]
    first = np.concatenate(([True], np.diff(t) > 0)) if t.size else np.zeros(0, dtype=bool)
    return t[first], values[first]


def window_bounds(t: np.ndarray, window: float) -> List[Tuple[int, int]]:
    """
    Cut sample times into consecutive windows of at least ``window`` seconds.

    Window k spans samples ``a_k..b_k`` and the next starts at ``b_k + 1``, so no two windows
    share a sample. A last piece shorter than half a window joins the previous one.

    :param t: ``(N,)`` increasing times, s.
    :param window: the window length, s (> 0).
    :returns: ``(a, b)`` index pairs, ``b > a``.
    """
    bounds: List[Tuple[int, int]] = []
    a, n = 0, t.size
    while a < n - 1:
        b = int(np.searchsorted(t, t[a] + window, side='left'))
        b = min(max(b, a + 1), n - 1)
        bounds.append((a, b))
        a = b + 1
    if len(bounds) > 1 and t[bounds[-1][1]] - t[bounds[-1][0]] < window / 2:
        last = bounds.pop()
        bounds[-1] = (bounds[-1][0], last[1])
    return bounds


def _step_fn(method: str):
    try:
        return INTEGRATORS[method]
    except KeyError:
        raise ValueError(f"integration method '{method}' is invalid: must be one of "
                         + ', '.join(INTEGRATORS)) from None


class _Problem:
    """The windows of all runs as flat arrays; :meth:`residuals` is the fit's function."""

    def __init__(self, runs: Sequence[Run], geometry: Geometry, method: str,
                 window: float) -> None:
        self.step = _step_fn(method)
        self.radius = geometry.wheel_radius
        self.separation = geometry.wheel_separation
        self.whiten: Optional[np.ndarray] = None
        dphi, owner, starts, ends, firsts, per_run = [], [], [], [], [], []
        count = 0
        offset = 0
        for run in runs:
            mine = 0
            for a, b in window_bounds(run.t, window):
                if b <= a:
                    continue
                dphi.append(np.diff(run.angles[a:b + 1], axis=0))
                owner.append(np.full(b - a, count))
                starts.append(run.reference[a])
                ends.append(run.reference[b])
                firsts.append(offset)
                offset += b - a
                count += 1
                mine += 1
            per_run.append(mine)
        if not count:
            raise CalibrationError('no window with motion: every run is too short')
        self.dphi = np.concatenate(dphi)
        self.owner = np.concatenate(owner)
        self.starts = np.array(starts)
        self.ends = np.array(ends)
        self.firsts = np.array(firsts)
        self.windows = count
        self.per_run = per_run

    def _steps(self, p: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return per-step ``ds``, ``dtheta`` and the position increments ``(K, 2)`` at ``p``."""
        r_l, r_r = self.radius * p[0], self.radius * p[1]
        sep = self.separation * p[2]
        rim_l, rim_r = r_l * self.dphi[:, 0], r_r * self.dphi[:, 1]
        ds = (rim_r + rim_l) / 2.0                 # eq. 1.4 / 1.5
        dth = (rim_r - rim_l) / sep                # eq. 1.2 / 1.5
        csum = np.concatenate(([0.0], np.cumsum(dth)))
        heading = self.starts[self.owner, 2] + csum[:-1] - csum[self.firsts][self.owner]
        poses = np.column_stack([np.zeros_like(heading), np.zeros_like(heading), heading])
        inc = self.step(poses, ds, dth, 1.0)       # v dt = ds, omega dt = dtheta
        return ds, dth, inc

    def end_poses(self, p: np.ndarray) -> np.ndarray:
        """Return ``(W, 3)`` odometry poses at the window ends for multipliers ``p``."""
        ds, dth, inc = self._steps(p)
        out = np.empty((self.windows, 3))
        out[:, 0] = self.starts[:, 0] + np.add.reduceat(inc[:, 0], self.firsts)
        out[:, 1] = self.starts[:, 1] + np.add.reduceat(inc[:, 1], self.firsts)
        out[:, 2] = self.starts[:, 2] + np.add.reduceat(dth, self.firsts)
        return out

    def errors(self, p: np.ndarray) -> np.ndarray:
        """Return ``(W, 3)`` window end-pose errors ``[dx, dy, dyaw]`` (m, m, rad)."""
        e = self.end_poses(p) - self.ends
        e[:, 2] = wrap_angle(e[:, 2])
        return e

    def noise_shape(self, p: np.ndarray) -> np.ndarray:
        """
        Return ``(W, 3, 3)``: each window's end-pose error covariance per unit reading variance.

        The first-order effect of an error e on one encoder reading: with ``A_j = r_i u_j / 2``
        and ``B_j = s_i r_i ds_j u_j' / (2 l)`` for step j (``u_j`` its direction at the mid
        heading, ``u_j'`` that turned by 90 degrees, ``s_i`` +1 right, -1 left), a reading
        between steps j-1 and j moves the end by ``(A_{j-1} + B_{j-1}) - A_j + B_j``; the
        window's first reading also turns the rest of the window about its first step (by
        ``-s_i r_i e / l``) and its last one the end heading (by ``s_i r_i e / l``). Summed over
        the window's readings of both wheels, as independent errors.
        """
        r_l, r_r = self.radius * p[0], self.radius * p[1]
        sep = self.separation * p[2]
        ds, dth, inc = self._steps(p)
        heading = self._mid_heading(dth)
        u = np.column_stack([np.cos(heading), np.sin(heading)])
        u_perp = np.column_stack([-u[:, 1], u[:, 0]])
        first = np.zeros(ds.size, dtype=bool)
        first[self.firsts] = True
        last = np.zeros(ds.size, dtype=bool)
        last[np.concatenate((self.firsts[1:], [ds.size])) - 1] = True
        ends = self.end_poses(p)
        after_first = self.starts[:, :2] + inc[self.firsts, :2]
        chord = ends[:, :2] - after_first
        chord_perp = np.column_stack([-chord[:, 1], chord[:, 0]])
        shape = np.zeros((self.windows, 3, 3))
        for r, sign in ((r_l, -1.0), (r_r, 1.0)):
            a = r / 2.0 * u
            b = sign * r / (2.0 * sep) * ds[:, None] * u_perp
            pp, qq = a + b, b - a
            inner = np.zeros_like(pp)
            inner[1:] = pp[:-1] + qq[1:]
            inner[first] = 0.0
            outer = np.einsum('ki,kj->kij', inner, inner)
            shape[:, :2, :2] += np.add.reduceat(outer, self.firsts, axis=0)
            start = np.zeros((self.windows, 3))
            start[:, :2] = -pp[first] - sign * r / sep * chord_perp
            start[:, 2] = -sign * r / sep
            end = np.zeros((self.windows, 3))
            end[:, :2] = pp[last]
            end[:, 2] = sign * r / sep
            shape += np.einsum('wi,wj->wij', start, start) + np.einsum('wi,wj->wij', end, end)
        floor = 1e-12 * np.diag([r_l * r_l, r_l * r_l, (r_l / sep) ** 2])
        return shape + floor

    def _mid_heading(self, dth: np.ndarray) -> np.ndarray:
        csum = np.concatenate(([0.0], np.cumsum(dth)))
        before = self.starts[self.owner, 2] + csum[:-1] - csum[self.firsts][self.owner]
        return before + dth / 2.0

    def set_weights(self, p: np.ndarray) -> None:
        """Whiten each window's residual by its noise shape at ``p`` (generalised LS)."""
        inv = np.linalg.inv(self.noise_shape(p))
        self.whiten = np.transpose(np.linalg.cholesky(inv), (0, 2, 1))

    def residuals(self, p: np.ndarray) -> np.ndarray:
        """Return the whitened residual vector (3 W,)."""
        e = self.errors(p)
        if self.whiten is not None:
            e = np.einsum('wij,wj->wi', self.whiten, e)
        return e.reshape(-1)

    def jacobian(self, p: np.ndarray, free: Sequence[int]) -> np.ndarray:
        cols = []
        for i in free:
            hi, lo = p.copy(), p.copy()
            hi[i] += _STEP
            lo[i] -= _STEP
            cols.append((self.residuals(hi) - self.residuals(lo)) / (2 * _STEP))
        return np.column_stack(cols)


@dataclass
class RunFit:
    """
    How well one run fits, before and after calibration.

    :param name: the run's name.
    :param samples: reference samples used.
    :param duration: time spanned, s.
    :param distance: reference path length, m.
    :param turned: total absolute heading change, rad.
    :param windows: windows cut from it.
    :param rms_before: RMS window end-position error with the believed multipliers, m.
    :param rms_after: the same with the fitted multipliers, m.
    :param drift_before: end-pose position error of the whole run dead-reckoned from its first
        reference pose with the believed multipliers, m.
    :param drift_after: the same with the fitted multipliers, m.
    :param offset: the time offset of its encoder stamps used (:attr:`Run.offset`), s.
    """

    name: str
    samples: int
    duration: float
    distance: float
    turned: float
    windows: int
    rms_before: float
    rms_after: float
    drift_before: float
    drift_after: float
    offset: float = 0.0


@dataclass
class Calibration:
    """
    The result of :func:`calibrate`.

    :param believed: the believed multipliers ``[m_l, m_r, m_s]`` (the start of the fit).
    :param multipliers: the estimates ``[m_l, m_r, m_s]`` (names in :data:`PARAMETERS`).
    :param stddev: their standard deviations (1 sigma); 0 for a parameter held fixed.
    :param covariance: ``(3, 3)`` covariance of the estimates.
    :param separation_identified: False when the data could not see the separation, which
        then kept its believed value.
    :param windows: windows fitted, over all runs.
    :param residual_rms: RMS of the whitened residuals after the fit, rad of encoder reading
        (an estimate of the reading noise).
    :param singular_ratio: smallest / largest singular value of the full whitened Jacobian
        at the believed multipliers (the identifiability test).
    :param runs: per-run figures.
    :param notes: what the user should know (e.g. why the separation was not fitted).
    """

    believed: np.ndarray
    multipliers: np.ndarray
    stddev: np.ndarray
    covariance: np.ndarray
    separation_identified: bool
    windows: int
    residual_rms: float
    singular_ratio: float
    runs: List[RunFit] = field(default_factory=list)
    notes: List[str] = field(default_factory=list)


def dead_reckon(run: Run, geometry: Geometry, method: str) -> np.ndarray:
    """
    Integrate a run's encoder angles from its first reference pose (eq. 1.5 + integrator).

    :param run: the run.
    :param geometry: the geometry whose effective radii and separation are used.
    :param method: ``'euler'``, ``'trapezoidal'`` or ``'exact'``.
    :returns: ``(N, 3)`` poses at the run's times (row 0 the start pose).
    """
    d = np.diff(run.angles, axis=0)
    rim_l, rim_r = geometry.left_radius * d[:, 0], geometry.right_radius * d[:, 1]
    ds, dth = (rim_r + rim_l) / 2.0, (rim_r - rim_l) / geometry.separation
    poses = integrate(method, run.reference[0], ds, dth, 1.0)
    return np.vstack([run.reference[0], poses])


def _with(geometry: Geometry, p: np.ndarray) -> Geometry:
    return Geometry(geometry.wheel_radius, geometry.wheel_separation, float(p[0]), float(p[1]),
                    float(p[2]))


def _gauss_newton(problem: _Problem, p0: np.ndarray, free: Sequence[int]) -> np.ndarray:
    p = p0.copy()
    cost = float(np.sum(problem.residuals(p) ** 2))
    for _ in range(_ITERATIONS):
        jac = problem.jacobian(p, free)
        res = problem.residuals(p)
        delta, *_ = np.linalg.lstsq(jac, -res, rcond=None)
        step = 1.0
        while step > 1e-6:
            trial = p.copy()
            trial[list(free)] += step * delta
            if np.all(trial > 0):
                new_cost = float(np.sum(problem.residuals(trial) ** 2))
                if new_cost <= cost:
                    break
            step /= 2.0
        else:
            break
        p, old = trial, cost
        cost = new_cost
        if np.max(np.abs(step * delta)) < _TOLERANCE or old - cost <= _TOLERANCE * old:
            break
    return p


def calibrate(runs: Sequence[Run], geometry: Geometry, *, method: str = 'trapezoidal',
              window: float = WINDOW) -> Calibration:
    """
    Estimate ``[m_l, m_r, m_s]`` jointly over runs (module docstring: method and caveats).

    :param runs: the runs (one per bag), each from :func:`make_run`.
    :param geometry: the believed geometry: nominal radius and separation and the multipliers
        the odometry used (the start of the fit, and the separation kept when it cannot be
        identified).
    :param method: the odometry integrator, as ``integration_method``.
    :param window: the window length, s (> 0).
    :returns: the estimates with their uncertainty and per-run figures.
    :raises CalibrationError: if the runs carry no motion (the wheels did not turn), or too
        few windows for the parameters.
    :raises ValueError: on an unknown method or a window that is not > 0.
    """
    _step_fn(method)
    if not (window > 0 and math.isfinite(window)):
        raise ValueError(f'window = {window!r} is invalid: must be > 0 s')
    if not runs:
        raise CalibrationError('no runs to calibrate from')
    problem = _Problem(runs, geometry, method, window)
    believed = np.array([geometry.left_radius_multiplier, geometry.right_radius_multiplier,
                         geometry.separation_multiplier])
    if np.max(np.abs(problem.dphi).sum(axis=0)) < _STILL:
        raise CalibrationError('degenerate run: the wheels did not turn (no motion to '
                               'calibrate from)')
    problem.set_weights(believed)
    full = problem.jacobian(believed, (0, 1, 2))   # whitened: in reading-noise units
    sv = np.linalg.svd(full, compute_uv=False)
    ratio = float(sv[-1] / sv[0]) if sv[0] > 0 else 0.0
    identified = ratio >= IDENTIFIABLE_RATIO
    free = (0, 1, 2) if identified else (0, 1)
    n_res = 3 * problem.windows
    if problem.windows < MIN_WINDOWS:
        raise CalibrationError(
            f'too short: {problem.windows} window of {window:g} s; the fit needs at least '
            f'{MIN_WINDOWS} (to estimate its own uncertainty): record a longer run or use a '
            'shorter --window')
    notes: List[str] = []
    if not identified:
        notes.append(
            'the wheel separation is not identifiable from these runs (the wheels turned in '
            'one ratio only, e.g. straight driving or one constant circle): '
            f'wheel_separation_multiplier kept at {believed[2]:.6g} and only the radii fitted; '
            'drive turns both ways (a UMBmark square clockwise and counter-clockwise, or a '
            'figure-eight) to calibrate it')
    p = _gauss_newton(problem, believed, free)
    problem.set_weights(p)               # the noise shape at the estimate, and refit
    p = _gauss_newton(problem, p, free)
    jac = problem.jacobian(p, free)
    res = problem.residuals(p)
    dof = n_res - len(free)
    s2 = float(res @ res) / dof
    cov = np.zeros((3, 3))
    sub = s2 * np.linalg.pinv(jac.T @ jac)
    idx = np.array(free)
    cov[np.ix_(idx, idx)] = sub
    before = problem.errors(believed)
    after = problem.errors(p)
    fits = []
    start = 0
    fitted_geometry = _with(geometry, p)
    for run, count in zip(runs, problem.per_run):
        sel = slice(start, start + count)
        start += count

        def rms(e: np.ndarray) -> float:
            return float(np.sqrt(np.mean(np.sum(e[:, :2] ** 2, axis=1)))) if len(e) else 0.0

        def drift(g: Geometry) -> float:
            end = dead_reckon(run, g, method)[-1]
            return float(math.hypot(*(end[:2] - run.reference[-1, :2])))

        fits.append(RunFit(run.name, run.t.size, run.duration, run.distance, run.turned, count,
                           rms(before[sel]), rms(after[sel]), drift(geometry),
                           drift(fitted_geometry), run.offset))
    return Calibration(believed, p, np.sqrt(np.diag(cov)), cov, identified, problem.windows,
                       float(np.sqrt(np.mean(res ** 2))), ratio, fits, notes)


def umbmark_commands(*, side: float = 1.0, speed: float = 0.4, turn_rate: float = 1.0,
                     directions: Sequence[int] = (1, -1), rate: float = 20.0,
                     pause: float = 1.0) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return the UMBmark run of Borenstein and Feng (1996) as velocity commands.

    Squares, turning on the spot.
    Each direction (+1 counter-clockwise, -1 clockwise) drives one square: four times
    ``side / speed`` seconds straight, then a quarter turn at ``turn_rate`` (the commands only
    know the believed geometry: a miscalibrated base does not close the square). A pause at
    rest follows every square.

    :param side: side length, m (UMBmark uses 4 m).
    :param speed: forward speed, m/s.
    :param turn_rate: |omega| of the turns, rad/s.
    :param directions: the squares, in order.
    :param rate: command rate, Hz.
    :param pause: rest after each square, s.
    :returns: ``(times, v, omega)``, commands every ``1 / rate`` s from 0.
    """
    segments: List[Tuple[float, float, float]] = []   # (duration, v, omega)
    for d in directions:
        for _ in range(4):
            segments.append((side / speed, speed, 0.0))
            segments.append(((math.pi / 2) / turn_rate, 0.0, math.copysign(turn_rate, d)))
        segments.append((pause, 0.0, 0.0))
    ends = np.cumsum([s[0] for s in segments])
    times = np.arange(0.0, ends[-1], 1.0 / rate)
    which = np.minimum(np.searchsorted(ends, times, side='right'), len(segments) - 1)
    v = np.array([s[1] for s in segments])[which]
    omega = np.array([s[2] for s in segments])[which]
    return times, v, omega
