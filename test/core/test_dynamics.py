"""Tests of diffdrive_ros.core.dynamics: eqs. 2.13 (corrected), 2.14 and the plant."""

import math

from diffdrive_ros.core import dynamics
from diffdrive_ros.core.dynamics import Body, DynamicPlant, OVERSHOOT_BOUND
from diffdrive_ros.core.kinematics import inverse
from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

M, J, R, L = 10.0, 0.5, 0.05, 0.30
BODY = Body(mass=M, inertia=J, wheel_radius=R, wheel_separation=L)


def make_plant(max_wheel_torque: float = 2.0, wheel_friction: float = 0.0,
               **kwargs: float) -> DynamicPlant:
    """Build the plant with the test body."""
    return DynamicPlant(mass=M, inertia=J, wheel_radius=R, wheel_separation=L,
                        max_wheel_torque=max_wheel_torque, wheel_friction=wheel_friction,
                        **kwargs)


def run(plant: DynamicPlant, v_cmd: float, omega_cmd: float, duration: float, rate: float,
        pose=(0.0, 0.0, 0.0)):
    """Step the plant at ``rate`` for ``duration``; return times, the steps and the last pose."""
    n = int(round(duration * rate))
    dt = 1.0 / rate
    pose = np.array(pose, dtype=float)
    steps = []
    for _ in range(n):
        out = plant.step(pose, v_cmd, omega_cmd, dt)
        pose = out.pose
        steps.append(out)
    return dt * np.arange(1, n + 1), steps, pose


# --- eq. 2.13 (corrected) and eq. 2.14 ---------------------------------------------------------

def test_accelerations_use_corrected_rows() -> None:
    """Eq. 2.13 corrected: V_dot = (tau_r + tau_l)/(m r), omega_dot = l (tau_r - tau_l)/(2 J r)."""
    v_dot, omega_dot = dynamics.accelerations(1.5, 0.5, BODY)
    assert v_dot == pytest.approx(2.0 / (M * R), rel=1e-15)
    assert omega_dot == pytest.approx(L * 1.0 / (2 * J * R), rel=1e-15)
    # equal torques: no turning; opposite torques: no linear acceleration
    assert dynamics.accelerations(1.0, 1.0, BODY)[1] == 0.0
    assert dynamics.accelerations(1.0, -1.0, BODY)[0] == 0.0


finite = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False, allow_infinity=False)
positive = st.floats(min_value=1e-3, max_value=1e3, allow_nan=False, allow_infinity=False)


@settings(max_examples=300, deadline=None)
@given(v_dot=finite, omega_dot=finite, mass=positive, inertia=positive, radius=positive,
       separation=positive)
def test_eq_2_14_then_2_13_round_trip(v_dot: float, omega_dot: float, mass: float,
                                      inertia: float, radius: float, separation: float) -> None:
    """Torques from eq. 2.14 fed to eq. 2.13 (corrected) give back the accelerations."""
    body = Body(mass=mass, inertia=inertia, wheel_radius=radius, wheel_separation=separation)
    tau_r, tau_l = dynamics.torques(v_dot, omega_dot, body)
    v_back, omega_back = dynamics.accelerations(tau_r, tau_l, body)
    scale = abs(v_dot) + abs(omega_dot) * inertia * 2 / (mass * separation) + 1e-300
    assert abs(v_back - v_dot) <= 1e-12 * scale
    scale_w = abs(omega_dot) + abs(v_dot) * mass * separation / (2 * inertia) + 1e-300
    assert abs(omega_back - omega_dot) <= 1e-12 * scale_w


def test_torques_broadcast() -> None:
    """Eqs. 2.13 and 2.14 take arrays and broadcast."""
    tau_r, tau_l = dynamics.torques(np.array([1.0, -2.0, 0.0]), 3.0, BODY)
    assert tau_r.shape == (3,)
    v_dot, omega_dot = dynamics.accelerations(tau_r, tau_l, BODY)
    np.testing.assert_allclose(v_dot, [1.0, -2.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(omega_dot, 3.0, rtol=1e-12)


# --- open-loop integration ---------------------------------------------------------------------

def test_constant_torques_from_rest_match_closed_form() -> None:
    """Held torques from rest: v = (tau_r + tau_l) t/(m r), omega = l (tau_r - tau_l) t/(2 J r)."""
    tau_r, tau_l = 1.5, 0.5
    a = (tau_r + tau_l) / (M * R)                   # 4 m/s^2
    alpha = L * (tau_r - tau_l) / (2 * J * R)       # 6 rad/s^2
    plant = make_plant()
    pose = np.zeros(3)
    theta_unwrapped = 0.0
    travel = np.zeros(2)
    for k in range(1, 101):                         # 2 s at 50 Hz
        t = 0.02 * k
        out = plant.step_open_loop(pose, tau_l, tau_r, 0.02)
        pose = out.pose
        theta_unwrapped += out.wheel_travel @ np.array([-1.0, 1.0]) * R / L
        travel += out.wheel_travel
        assert out.v == pytest.approx(a * t, abs=1e-9)
        assert out.omega == pytest.approx(alpha * t, abs=1e-9)
        np.testing.assert_allclose(out.torques, [tau_l, tau_r], rtol=0, atol=1e-15)
        # heading and position have closed forms too: theta = alpha t^2/2,
        # x = (a/alpha) sin(theta), y = (a/alpha) (1 - cos(theta))
        theta = alpha * t * t / 2
        assert theta_unwrapped == pytest.approx(theta, abs=1e-9)
        assert pose[2] == pytest.approx(math.remainder(theta, 2 * math.pi), abs=1e-9)
        assert pose[0] == pytest.approx(a / alpha * math.sin(theta), abs=1e-9)
        assert pose[1] == pytest.approx(a / alpha * (1 - math.cos(theta)), abs=1e-9)
    distance = a * 2.0 ** 2 / 2
    np.testing.assert_allclose(travel, [(distance - L * theta / 2) / R,
                                        (distance + L * theta / 2) / R], rtol=1e-12)


def test_propagate_is_exact_for_velocities_and_vectorised() -> None:
    """propagate() over any single interval gives exact velocities and heading (friction off)."""
    t = np.array([0.0, 1e-3, 0.5, 3.0])
    pose = np.zeros((4, 3))
    new_pose, v, omega, dist, dth = dynamics.propagate(pose, 0.2, -0.1, 1.5, 0.5, t, BODY)
    a, alpha = 4.0, 6.0
    np.testing.assert_allclose(v, 0.2 + a * t, rtol=1e-14)
    np.testing.assert_allclose(omega, -0.1 + alpha * t, rtol=1e-14)
    np.testing.assert_allclose(dist, 0.2 * t + a * t * t / 2, rtol=1e-14)
    np.testing.assert_allclose(new_pose[:, 2], -0.1 * t + alpha * t * t / 2, rtol=1e-14)
    assert new_pose.shape == (4, 3)
    np.testing.assert_array_equal(new_pose[0], 0.0)


def test_torque_limit_applies_open_loop() -> None:
    """Open-loop torques beyond max_wheel_torque are clipped per wheel."""
    plant = make_plant(max_wheel_torque=1.0)
    out = plant.step_open_loop(np.zeros(3), -5.0, 0.5, 0.1)
    np.testing.assert_allclose(out.torques, [-1.0, 0.5], atol=1e-15)
    assert out.v == pytest.approx((0.5 - 1.0) / (M * R) * 0.1, abs=1e-12)


# --- friction (term P of eq. 2.1) --------------------------------------------------------------

def test_friction_free_run_decays_exponentially() -> None:
    """Zero motor torque with friction b: V and omega decay as exp(-k t), k_v = 2b/(m r^2)."""
    b = 0.02
    k_v = 2 * b / (M * R * R)                       # 1.6 /s
    k_w = b * L * L / (2 * J * R * R)               # 0.72 /s
    plant = make_plant(wheel_friction=b)
    plant.reset(v=1.0, omega=2.0)
    pose = np.zeros(3)
    heading = 0.0
    dist = 0.0
    for k in range(1, 151):                         # 3 s at 50 Hz
        t = 0.02 * k
        out = plant.step_open_loop(pose, 0.0, 0.0, 0.02)
        pose = out.pose
        dist += out.wheel_travel.mean() * R
        heading += (out.wheel_travel[1] - out.wheel_travel[0]) * R / L
        assert out.v == pytest.approx(math.exp(-k_v * t), rel=1e-12)
        assert out.omega == pytest.approx(2.0 * math.exp(-k_w * t), rel=1e-12)
        assert dist == pytest.approx(-math.expm1(-k_v * t) / k_v, rel=1e-12)
        assert heading == pytest.approx(-2.0 * math.expm1(-k_w * t) / k_w, rel=1e-12)


def test_friction_gives_terminal_velocity() -> None:
    """Constant torque with friction: V = V_inf (1 - exp(-k t)), V_inf = (tau_r + tau_l) r/(2b)."""
    b = 0.05
    k_v = 2 * b / (M * R * R)
    v_inf = 2.0 * R / (2 * b)                       # 1 m/s for 1 N m per wheel
    plant = make_plant(wheel_friction=b)
    pose = np.zeros(3)
    for k in range(1, 101):
        out = plant.step_open_loop(pose, 1.0, 1.0, 0.02)
        pose = out.pose
        assert out.v == pytest.approx(v_inf * -math.expm1(-k_v * 0.02 * k), rel=1e-12)
        assert out.omega == 0.0


def test_friction_torques_oppose_wheel_speed() -> None:
    """friction_torques is -b w with w from eq. 1.6."""
    body = Body(mass=M, inertia=J, wheel_radius=R, wheel_separation=L, wheel_friction=0.1)
    tau_r, tau_l = dynamics.friction_torques(1.0, 2.0, body)
    assert tau_r == pytest.approx(-0.1 * (1.0 + L) / R)
    assert tau_l == pytest.approx(-0.1 * (1.0 - L) / R)


# --- closed loop: the wheel-speed controller ---------------------------------------------------

def test_step_rises_at_torque_limited_rate() -> None:
    """A step in v saturates both wheels: V rises at exactly 2 tau_max/(m r) = 8 m/s^2."""
    plant = make_plant(max_wheel_torque=2.0)
    t, steps, _ = run(plant, 1.0, 0.0, 0.07, 1000.0)
    slope = 2 * 2.0 / (M * R)
    # saturated while cmd - V > 2 T tau_max/(m r) = 0.4, i.e. for t < 0.075 s
    v = np.array([s.v for s in steps])
    np.testing.assert_allclose(v, slope * t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.diff(v) / 1e-3, slope, rtol=1e-9)
    np.testing.assert_allclose([s.torques for s in steps], 2.0, rtol=0, atol=1e-12)
    assert all(s.omega == 0.0 for s in steps)


def test_step_with_friction_saturated_phase_matches_closed_form() -> None:
    """Saturated with friction b: V = (a/k)(1 - exp(-k t)), a = 2 tau_max/(m r), k = 2b/(m r^2)."""
    b = 0.05
    plant = make_plant(max_wheel_torque=2.0, wheel_friction=b)
    t, steps, _ = run(plant, 1.0, 0.0, 0.1, 1000.0)   # saturated until V = 0.75 (t = 0.1175 s)
    a, k = 2 * 2.0 / (M * R), 2 * b / (M * R * R)
    np.testing.assert_allclose([s.v for s in steps], a / k * -np.expm1(-k * t), atol=1e-9)


@pytest.mark.parametrize('wheel_friction', [0.0, 0.05])
@pytest.mark.parametrize('v_cmd,omega_cmd', [(1.0, 0.0), (-0.7, 0.0), (0.5, 2.0), (0.0, -3.0)])
def test_step_settles_without_overshoot(wheel_friction: float, v_cmd: float,
                                        omega_cmd: float) -> None:
    """The step response is monotone, never passes the command, and settles on it."""
    plant = make_plant(wheel_friction=wheel_friction)
    _, steps, _ = run(plant, v_cmd, omega_cmd, 2.0, 1000.0)
    for cmd, series in ((v_cmd, [s.v for s in steps]), (omega_cmd, [s.omega for s in steps])):
        err = (cmd - np.array(series)) * math.copysign(1.0, cmd)
        assert err.min() >= -OVERSHOOT_BOUND * abs(cmd)          # never beyond the command
        assert np.all(np.diff(err) <= OVERSHOOT_BOUND * abs(cmd) + 1e-15)  # monotone approach
        assert abs(err[-1]) <= 1e-9                               # settled after 2 s
    # settled means the wheel torque only holds friction: b w on each wheel
    w_r, w_l = (v_cmd + L * omega_cmd / 2) / R, (v_cmd - L * omega_cmd / 2) / R
    np.testing.assert_allclose(steps[-1].torques, [wheel_friction * w_l, wheel_friction * w_r],
                               atol=1e-7)


def time_to_90(max_wheel_torque: float) -> float:
    """Time for V to reach 90 % of a 1 m/s step."""
    plant = make_plant(max_wheel_torque=max_wheel_torque)
    t, steps, _ = run(plant, 1.0, 0.0, 0.5, 1000.0)
    v = np.array([s.v for s in steps])
    return float(t[np.argmax(v >= 0.9)])


def test_larger_torque_limit_is_faster() -> None:
    """Time to 90 %: saturated ramp then exp(-t/T); 0.144 s at 2 N m, 0.117 s at 4 N m."""
    tc = dynamics.VELOCITY_TIME_CONSTANT
    predicted = {}
    for tau in (2.0, 4.0):
        slope = 2 * tau / (M * R)
        knee = 2 * tc * tau / (M * R)               # error at which saturation ends
        predicted[tau] = (1.0 - knee) / slope + tc * math.log(knee / 0.1)
    t2, t4 = time_to_90(2.0), time_to_90(4.0)
    assert t4 < t2
    # the controller's discrete clock moves the crossing by at most a couple of substeps
    assert t2 == pytest.approx(predicted[2.0], abs=3e-3)
    assert t4 == pytest.approx(predicted[4.0], abs=3e-3)


def test_controller_is_eq_2_14_plus_friction_feed_forward() -> None:
    """control() equals eq. 2.14 on (cmd - state)/T minus the friction torque, clipped."""
    plant = make_plant(max_wheel_torque=0.3, wheel_friction=0.01)
    plant.reset(v=0.2, omega=-0.4)
    tc = plant.time_constant
    for v_cmd, omega_cmd in ((0.21, -0.41), (0.5, 1.0), (-3.0, 0.0)):
        tau_r, tau_l = dynamics.torques((v_cmd - 0.2) / tc, (omega_cmd + 0.4) / tc, plant.body)
        f_r, f_l = dynamics.friction_torques(0.2, -0.4, plant.body)
        expected = dynamics.clip_torques(tau_r - f_r, tau_l - f_l, 0.3)
        np.testing.assert_allclose(plant.control(v_cmd, omega_cmd), expected, rtol=1e-12)


def test_mean_torques_carry_the_impulse() -> None:
    """Friction-free, straight: (tau_l + tau_r)_mean dt = m r dV in every step (eq. 2.13)."""
    plant = make_plant()
    pose = np.zeros(3)
    v_prev = 0.0
    for v_cmd in (1.0, 1.0, 1.0, 1.0, 1.0, -0.5, -0.5, 0.0):
        out = plant.step(pose, v_cmd, 0.0, 0.0237)
        pose = out.pose
        assert out.torques.sum() * 0.0237 == pytest.approx(M * R * (out.v - v_prev), abs=1e-12)
        v_prev = out.v


# --- rate independence -------------------------------------------------------------------------

SCHEDULE = ((1.0, 1.0, 1.5), (1.0, -0.5, -2.0), (0.5, 0.3, 0.0))   # (duration, v, omega)


def final_state(rate: float):
    """Run SCHEDULE at ``rate``; return the state and total wheel travel."""
    plant = make_plant(max_wheel_torque=1.5, wheel_friction=0.02)
    pose = np.array([0.5, -1.0, 3.0])
    travel = np.zeros(2)
    for duration, v_cmd, omega_cmd in SCHEDULE:
        _, steps, pose = run(plant, v_cmd, omega_cmd, duration, rate, pose)
        travel += sum(s.wheel_travel for s in steps)
    return np.concatenate([pose, [plant.v, plant.omega], travel])


def test_rate_independence() -> None:
    """
    The same commands stepped at 30, 50, 250 Hz and 1 kHz end in the same state.

    The controller ticks on its own 1 ms clock and the motion between ticks is solved exactly,
    so only rounding (~1e-15 per piece) and Simpson's error on x, y (~1e-15 m per piece) can
    differ (measured: 3e-14), so 1e-10 is loose. A controller sampled once per call
    (substep = 1/rate) differs by 4e-2 to 6e-2 here.
    """
    reference = final_state(1000.0)
    assert np.linalg.norm(reference[:2] - [0.5, -1.0]) > 0.5   # it did move
    for rate in (30.0, 50.0, 250.0):
        np.testing.assert_allclose(final_state(rate), reference, rtol=0, atol=1e-10,
                                   err_msg=f'rate {rate} Hz')


def test_substep_remainder_is_carried() -> None:
    """Steps shorter than, or not a multiple of, the substep land on the same trajectory."""
    a, b = make_plant(), make_plant()
    pose_a = pose_b = np.zeros(3)
    for _ in range(40):                  # 40 x 0.25 ms
        pose_a = a.step(pose_a, 1.0, 1.0, 0.00025).pose
    for dt in (0.0037, 0.0063):          # 10 ms in two uneven pieces
        pose_b = b.step(pose_b, 1.0, 1.0, dt).pose
    np.testing.assert_allclose(pose_a, pose_b, atol=1e-13)
    assert a.v == pytest.approx(b.v, abs=1e-13)
    assert a.omega == pytest.approx(b.omega, abs=1e-13)


# --- edges and errors --------------------------------------------------------------------------

def test_non_positive_dt_changes_nothing() -> None:
    """A step with dt <= 0 keeps pose and twist and reports no wheel travel."""
    plant = make_plant()
    plant.reset(v=0.3, omega=0.1)
    for dt in (0.0, -0.1):
        out = plant.step(np.array([1.0, 2.0, 0.5]), 1.0, 0.0, dt)
        np.testing.assert_array_equal(out.pose, [1.0, 2.0, 0.5])
        np.testing.assert_array_equal(out.wheel_travel, 0.0)
        assert (out.v, out.omega) == (0.3, 0.1)


def test_pose_heading_is_wrapped() -> None:
    """The returned heading is in (-pi, pi]."""
    plant = make_plant()
    plant.reset(omega=3.0)
    pose = np.zeros(3)
    for _ in range(100):
        pose = plant.step(pose, 0.0, 3.0, 0.05).pose
        assert -math.pi < pose[2] <= math.pi


@pytest.mark.parametrize('name,value', [
    ('mass', 0.0), ('inertia', -1.0), ('wheel_radius', math.nan), ('wheel_separation', 0.0),
    ('max_wheel_torque', 0.0), ('wheel_friction', -0.1), ('substep', 0.0),
    ('time_constant', 1e-4)])
def test_bad_parameters_are_named(name: str, value: float) -> None:
    """A bad constructor value raises ValueError naming the parameter."""
    kwargs = {'mass': M, 'inertia': J, 'wheel_radius': R, 'wheel_separation': L,
              'max_wheel_torque': 2.0, 'wheel_friction': 0.0}
    kwargs[name] = value
    with pytest.raises(ValueError, match=name):
        DynamicPlant(**kwargs)


def test_bad_inputs_are_named() -> None:
    """Non-finite commands, dt, torques or pose raise ValueError naming them."""
    plant = make_plant()
    with pytest.raises(ValueError, match='v_cmd'):
        plant.step(np.zeros(3), math.nan, 0.0, 0.02)
    with pytest.raises(ValueError, match='dt'):
        plant.step(np.zeros(3), 0.0, 0.0, math.inf)
    with pytest.raises(ValueError, match='tau_left'):
        plant.step_open_loop(np.zeros(3), math.nan, 0.0, 0.02)
    with pytest.raises(ValueError, match='pose'):
        plant.step([0.0, math.nan, 0.0], 0.0, 0.0, 0.02)


UNEQUAL = Body(mass=M, inertia=J, wheel_radius=R, wheel_separation=L, wheel_friction=0.08,
               left_wheel_radius=0.047, right_wheel_radius=0.053)


def test_unequal_wheels_forward_and_inverse_dynamics_use_each_radius() -> None:
    """Eq. 2.13 with a force tau_i / r_i per wheel; eq. 2.14 is its exact inverse."""
    v_dot, w_dot = dynamics.accelerations(0.3, 0.1, UNEQUAL)
    f_r, f_l = 0.3 / 0.053, 0.1 / 0.047
    assert v_dot == pytest.approx((f_r + f_l) / M, rel=1e-14)
    assert w_dot == pytest.approx(L * (f_r - f_l) / (2 * J), rel=1e-14)
    tau_r, tau_l = dynamics.torques(v_dot, w_dot, UNEQUAL)
    assert (tau_r, tau_l) == (pytest.approx(0.3, rel=1e-12), pytest.approx(0.1, rel=1e-12))
    w_r, w_l = inverse(1.0, 2.0, UNEQUAL.geometry)      # eq. 1.6 with each radius
    assert (w_r, w_l) == (pytest.approx(1.3 / 0.053), pytest.approx(0.7 / 0.047))
    assert UNEQUAL.geometry.left_radius == 0.047 and UNEQUAL.geometry.right_radius == 0.053


def test_friction_modes_diagonalise_the_coupled_friction_matrix() -> None:
    """K = P diag(k) P^-1 with real rates >= 0; equal wheels need no modes (K diagonal)."""
    p, p_inv, rates = dynamics.friction_modes(UNEQUAL)
    k = UNEQUAL.friction_matrix
    assert k[0, 1] != 0.0 and k[1, 0] != 0.0   # unequal wheels couple V and omega
    np.testing.assert_allclose(p @ np.diag(rates) @ p_inv, k, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(p @ p_inv, np.eye(2), atol=1e-12)
    assert min(rates) > 0
    assert dynamics.friction_modes(Body(mass=M, inertia=J, wheel_radius=R,
                                        wheel_separation=L, wheel_friction=0.1)) is None
    equal = Body(mass=M, inertia=J, wheel_radius=R, wheel_separation=L, wheel_friction=0.1)
    np.testing.assert_allclose(equal.friction_matrix, np.diag([equal.k_v, equal.k_omega]))


def _rk4_reference(body: Body, tau_r: float, tau_l: float, state: np.ndarray, t: float,
                   n: int) -> np.ndarray:
    """Integrate [x, y, th, V, omega] with friction -b w_i per wheel by RK4 (n steps)."""
    def rate(s: np.ndarray) -> np.ndarray:
        w_r, w_l = inverse(s[3], s[4], body.geometry)
        b = body.wheel_friction
        v_dot, w_dot = dynamics.accelerations(tau_r - b * w_r, tau_l - b * w_l, body)
        return np.array([s[3] * math.cos(s[2]), s[3] * math.sin(s[2]), s[4], v_dot, w_dot])

    h = t / n
    s = state.astype(float)
    for _ in range(n):
        k1 = rate(s)
        k2 = rate(s + h / 2 * k1)
        k3 = rate(s + h / 2 * k2)
        k4 = rate(s + h * k3)
        s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return s


@pytest.mark.slow
def test_unequal_wheels_with_friction_match_a_fine_numerical_solution() -> None:
    """The modal closed form (open loop, 1 ms pieces) equals RK4 on the coupled equations."""
    plant = DynamicPlant(mass=M, inertia=J, wheel_radius=R, wheel_separation=L,
                         max_wheel_torque=5.0, wheel_friction=0.08, left_wheel_radius=0.047,
                         right_wheel_radius=0.053)
    plant.reset(0.8, -0.5)
    pose = np.zeros(3)
    heading = 0.0
    for _ in range(20):
        out = plant.step_open_loop(pose, 0.3, 0.7, 0.05)
        pose = out.pose
        heading += (out.wheel_travel[1] * 0.053 - out.wheel_travel[0] * 0.047) / L
    ref = _rk4_reference(UNEQUAL, 0.7, 0.3, np.array([0, 0, 0, 0.8, -0.5]), 1.0, 4000)
    assert (plant.v, plant.omega) == (pytest.approx(ref[3], abs=1e-12),
                                      pytest.approx(ref[4], abs=1e-12))
    np.testing.assert_allclose(pose[:2], ref[:2], atol=1e-10)
    assert heading == pytest.approx(ref[2], abs=1e-10)


@pytest.mark.parametrize('fleet', [False, True], ids=['plant', 'fleet'])
@pytest.mark.slow
def test_a_plant_holding_its_command_covers_a_long_step_in_one_exact_arc(
        fleet: bool) -> None:
    """
    At the controller's fixed point the rest of a step is one arc (the module's steady state).

    After settling on (0.5 m/s, 0.2 rad/s), a 60 s step (60,000 substeps) integrates at most
    two pieces, and lands where eqs. 1.1-1.3 with a constant twist put it.
    """
    plant = make_plant(wheel_friction=0.05)
    stepper = dynamics.DynamicFleetPlant(1, plant) if fleet else plant
    pose = np.array([[1.0, -2.0, 0.3]]) if fleet else np.array([1.0, -2.0, 0.3])
    cmd = (np.array([0.5]), np.array([0.2])) if fleet else (0.5, 0.2)
    for _ in range(100):  # 2 s: forty time constants
        pose = stepper.step(pose, *cmd, 0.02).pose
    before = stepper.pieces
    out = stepper.step(pose, *cmd, 60.0)
    assert stepper.pieces - before <= 2
    x, y, th = np.reshape(pose, 3)
    v, w = float(np.reshape(out.v, -1)[0]), float(np.reshape(out.omega, -1)[0])
    assert (v, w) == pytest.approx((0.5, 0.2), abs=1e-12)
    end = th + w * 60.0
    expect = [x + v / w * (math.sin(end) - math.sin(th)),
              y - v / w * (math.cos(end) - math.cos(th)),
              math.atan2(math.sin(end), math.cos(end))]
    assert np.reshape(out.pose, 3) == pytest.approx(expect, abs=1e-9)
    travel = np.reshape(out.wheel_travel, 2)
    assert travel == pytest.approx([(v - w * L / 2) * 60.0 / R, (v + w * L / 2) * 60.0 / R],
                                   rel=1e-12)
