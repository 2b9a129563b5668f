"""
The velocity response (core/response.py): command delay, deadbands and gains, in closed form.

Every case is run four ways, as the parity test does: :class:`BaseSimulator` stepped as
``base_node`` steps it, :func:`simulate` (replay), :class:`FleetSimulator` (``fleet_node``) and
:func:`simulate_fleet` (fleet replay). The geometry and the times are binary fractions
(r = 1/16 m, l = 1/4 m, ticks of 1/64 s), so the closed forms hold exactly.
"""

from dataclasses import replace
from typing import Any, Dict, Sequence

from diffdrive_ros.core.base import BaseConfig, BaseSimulator, OUTPUT_KEYS, simulate
from diffdrive_ros.core.fleet import FleetSimulator, simulate_fleet
from diffdrive_ros.core.kinematics import Geometry
from diffdrive_ros.core.limits import Limits
from diffdrive_ros.core.response import CommandDelay, deadband_gain, deadband_gain_float
from diffdrive_ros.params.base import base_config, BASE_PARAMS
from diffdrive_ros.params.spec import ParameterError, resolve
import numpy as np
import pytest

GEOM = Geometry(wheel_radius=1 / 16, wheel_separation=1 / 4)
DT = 1 / 64
CFG = BaseConfig(GEOM, integration_method='euler', cmd_vel_timeout=0.0)
WAYS = ('BaseSimulator', 'simulate', 'FleetSimulator', 'simulate_fleet')


def _ticks(seconds: float) -> np.ndarray:
    return np.arange(int(round(seconds / DT)) + 1) * DT


def _stepped(sim: Any, times: Sequence[float], v: Sequence[float], w: Sequence[float],
             ticks: np.ndarray, fleet: bool) -> Dict[str, np.ndarray]:
    """Give the commands up to each tick, then step (as the nodes do)."""
    outs, j, prev = [], 0, ticks[0]
    for t in ticks.tolist():
        while j < len(times) and times[j] <= t:
            if fleet:
                sim.set_commands([0], [v[j]], [w[j]], [times[j]])
            else:
                assert sim.set_command(v[j], w[j], times[j])
            j += 1
        outs.append(sim.step(t, t - prev))
        prev = t
    return {key: np.array([np.asarray(getattr(o, key), dtype=float).reshape(-1)
                           for o in outs]).squeeze() for key in OUTPUT_KEYS}


def run(config: BaseConfig, times: Sequence[float], v: Sequence[float], w: Sequence[float],
        ticks: np.ndarray, way: str) -> Dict[str, np.ndarray]:
    """Run the commands one of the four ways; return the outputs per tick."""
    times, v, w = (np.asarray(a, dtype=float) for a in (times, v, w))
    pose, seed = [config.initial_pose], [config.seed]
    if way == 'BaseSimulator':
        return _stepped(BaseSimulator(config), times, v, w, ticks, fleet=False)
    if way == 'simulate':
        return simulate(config, times, v, w, ticks)
    if way == 'FleetSimulator':
        return _stepped(FleetSimulator(config, pose, seed), times, v, w, ticks, fleet=True)
    return simulate_fleet(config, pose, seed, [(times, v, w)], ticks)[0]


# -- the delay -------------------------------------------------------------------------------


@pytest.mark.parametrize('way', WAYS)
def test_a_delayed_command_moves_the_base_from_its_time_plus_the_delay(way: str) -> None:
    """Command v = 0.5 at t = 0, delay 1/8: x = 0 before the tick at 1/8, then v (t - 1/8 + dt)."""
    ticks = _ticks(0.5)
    out = run(replace(CFG, cmd_vel_delay=0.125), [0.0], [0.5], [0.0], ticks, way)
    x = out['pose'][:, 0]
    expected = np.where(ticks >= 0.125, 0.5 * (ticks - 0.125 + DT), 0.0)
    np.testing.assert_array_equal(x, expected)
    np.testing.assert_array_equal(out['v'], np.where(ticks >= 0.125, 0.5, 0.0))


@pytest.mark.parametrize('way', WAYS)
def test_the_timeout_counts_from_when_the_command_takes_effect(way: str) -> None:
    """Delay 1/8, timeout 1/4: the base moves on the ticks 1/8..3/8, 17 ticks of dt."""
    cfg = replace(CFG, cmd_vel_delay=0.125, cmd_vel_timeout=0.25)
    out = run(cfg, [0.0], [0.5], [0.0], _ticks(1.0), way)
    assert out['pose'][-1, 0] == 0.5 * 17 * DT
    moving = np.flatnonzero(out['v'] != 0.0)
    assert out['stamp'][moving[0]] == 0.125 and out['stamp'][moving[-1]] == 0.375


@pytest.mark.parametrize('way', WAYS)
def test_a_delay_shifts_every_command_by_the_delay(way: str) -> None:
    """Irregular commands with the delay equal the same commands given the delay later."""
    rng = np.random.default_rng(3)
    times = np.sort(rng.uniform(0.0, 1.0, 40))
    v, w = rng.uniform(-1, 1, 40), rng.uniform(-2, 2, 40)
    ticks = np.cumsum(np.concatenate([[0.0], rng.uniform(0.01, 0.03, 80)]))
    cfg = BaseConfig(GEOM, cmd_vel_timeout=0.2, linear=Limits(0.8, 2.0, 3.0))
    delayed = run(replace(cfg, cmd_vel_delay=0.3), times, v, w, ticks, way)
    shifted = simulate(cfg, times + 0.3, v, w, ticks)
    for key in OUTPUT_KEYS:
        np.testing.assert_allclose(delayed[key], shifted[key], rtol=0, atol=1e-12, err_msg=key)


def test_waiting_commands_take_the_delay_in_force_at_each_tick() -> None:
    """A delay changed while commands wait applies to them; set to 0, they all apply at once."""
    sim = BaseSimulator(replace(CFG, cmd_vel_delay=1.0))
    sim.set_command(0.5, 0.0, 0.0)
    sim.step(0.0, 0.0)
    assert sim.step(DT, DT).v == 0.0
    sim.reconfigure(replace(CFG, cmd_vel_delay=0.0))
    assert sim.step(2 * DT, DT).v == 0.5


def test_the_queue_gives_the_last_due_command_of_each_robot_and_keeps_the_rest() -> None:
    """Due: time + delay <= now; the last given per robot wins; later ones keep waiting."""
    queue = CommandDelay()
    queue.push([0, 1, 0], [0.1, 0.2, 0.3], [0.0, 0.0, 0.0], [0.0, 0.0, 0.5])
    queue.push([0], [0.4], [1.0], [0.25])
    assert queue.pop_due(0.25, 0.5) is None  # nothing is due before t = 0 + 0.5
    robots, v, _, effective = queue.pop_due(0.75, 0.5)
    assert robots.tolist() == [0, 1] and v.tolist() == [0.4, 0.2]
    assert effective.tolist() == [0.75, 0.5]
    assert len(queue) == 1  # robot 0's command of t = 0.5 waits until 1.0
    robots, v, _, _ = queue.pop_due(1.0, 0.5)
    assert robots.tolist() == [0] and v.tolist() == [0.3] and len(queue) == 0


def test_fleet_robots_keep_their_own_delayed_commands() -> None:
    """Two robots, commands at different times: each starts moving at its own time + delay."""
    cfg = replace(CFG, cmd_vel_delay=0.125)
    ticks = _ticks(0.5)
    out = simulate_fleet(cfg, [[0, 0, 0], [0, 1, 0]], [0, 1],
                         [([0.0], [0.5], [0.0]), ([0.25], [-0.25], [0.0])], ticks)
    np.testing.assert_array_equal(out[0]['v'], np.where(ticks >= 0.125, 0.5, 0.0))
    np.testing.assert_array_equal(out[1]['v'], np.where(ticks >= 0.375, -0.25, 0.0))


# -- deadbands -------------------------------------------------------------------------------


@pytest.mark.parametrize('way', WAYS)
def test_commands_inside_the_deadbands_do_not_move_the_base(way: str) -> None:
    """|v| < linear_deadband and |omega| < angular_deadband: at rest; the command is kept."""
    cfg = replace(CFG, linear_deadband=0.125, angular_deadband=0.5)
    ticks = _ticks(0.25)
    out = run(cfg, [0.0, 0.125], [0.1, -0.1], [0.25, -0.4], ticks, way)
    assert np.all(out['pose'] == 0.0) and np.all(out['wheel_speeds'] == 0.0)
    assert out['cmd_v'][-1] == -0.1 and out['cmd_omega'][-1] == -0.4


@pytest.mark.parametrize('way', WAYS)
def test_a_command_on_the_deadband_edge_moves(way: str) -> None:
    """|v| = deadband is outside it (below it stops): the base drives; omega alone stays 0."""
    cfg = replace(CFG, linear_deadband=0.125, angular_deadband=0.5)
    out = run(cfg, [0.0], [-0.125], [0.25], _ticks(0.25), way)
    assert out['v'][-1] == -0.125 and out['omega'][-1] == 0.0
    assert out['pose'][-1, 0] == -0.125 * 0.25 and out['pose'][-1, 2] == 0.0


@pytest.mark.parametrize('way', WAYS)
def test_the_deadband_applies_to_the_rate_limited_command(way: str) -> None:
    """Ramp 1 m/s^2 to 0.5 m/s, deadband 1/8: the wheels start when the ramp reaches 1/8."""
    cfg = replace(CFG, linear=Limits(max_acceleration=1.0), linear_deadband=0.125)
    ticks = _ticks(0.5)
    out = run(cfg, [0.0], [0.5], [0.0], ticks, way)
    ramp = np.minimum(np.arange(ticks.size) * DT, 0.5)
    np.testing.assert_array_equal(out['cmd_v'], ramp)
    np.testing.assert_array_equal(out['v'], np.where(ramp >= 0.125, ramp, 0.0))
    assert out['pose'][-1, 0] == np.sum(np.where(ramp >= 0.125, ramp, 0.0) * DT)


# -- gains -----------------------------------------------------------------------------------


@pytest.mark.parametrize('way', WAYS)
def test_gains_scale_the_achieved_twist_and_the_odometry(way: str) -> None:
    """linear_gain 1/2, angular_gain 2: v = 0.25 and omega = 1 for a command (0.5, 0.5)."""
    cfg = replace(CFG, linear_gain=0.5, angular_gain=2.0, integration_method='exact')
    ticks = _ticks(1.0)
    out = run(cfg, [0.0], [0.5], [0.5], ticks, way)
    assert out['v'][-1] == 0.25 and out['omega'][-1] == 1.0
    assert out['true_v'][-1] == 0.25 and out['true_omega'][-1] == 1.0
    assert out['cmd_v'][-1] == 0.5 and out['cmd_omega'][-1] == 0.5
    # one second on the arc of radius 1/4: x = R sin(1), y = R (1 - cos(1))
    np.testing.assert_allclose(out['pose'][-1], [0.25 * np.sin(1.0), 0.25 * (1 - np.cos(1.0)),
                                                 1.0], rtol=0, atol=1e-12)


@pytest.mark.parametrize('way', WAYS)
def test_the_wheel_speed_limit_applies_after_the_gain(way: str) -> None:
    """Gain 2 on v = 0.5 asks 16 rad/s of the wheels; max_wheel_speed 8 leaves v = 0.5."""
    cfg = replace(CFG, linear_gain=2.0, max_wheel_speed=8.0)
    out = run(cfg, [0.0], [0.5], [0.0], _ticks(0.25), way)
    assert out['v'][-1] == 0.5 and np.all(out['wheel_speeds'][-1] == 8.0)


# -- the dynamic model -----------------------------------------------------------------------


@pytest.mark.parametrize('way', WAYS)
@pytest.mark.slow
def test_the_dynamic_model_tracks_the_response(way: str) -> None:
    """Dynamic: the plant settles on gain x command, stays at rest inside the deadband, waits."""
    dyn = replace(CFG, model='dynamic', max_wheel_torque=50.0, velocity_time_constant=0.05)
    ticks = _ticks(2.0)
    gained = run(replace(dyn, linear_gain=0.5), [0.0], [0.5], [0.0], ticks, way)
    assert gained['true_v'][-1] == pytest.approx(0.25, abs=1e-6)
    banded = run(replace(dyn, linear_deadband=0.6), [0.0], [0.5], [0.0], ticks, way)
    assert np.all(banded['true_pose'] == 0.0)
    delayed = run(replace(dyn, cmd_vel_delay=0.5), [0.0], [0.5], [0.0], ticks, way)
    assert np.all(delayed['true_v'][ticks < 0.5] == 0.0) and delayed['true_v'][-1] > 0.49


# -- the functions and the config ------------------------------------------------------------


def test_deadband_gain_float_and_array_forms_agree_and_the_defaults_are_the_identity() -> None:
    """The float and array forms give the same bits; deadband 0 and gain 1 change nothing."""
    rng = np.random.default_rng(5)
    values = np.concatenate([rng.normal(0, 1, 200), [0.0, -0.0, 0.3, -0.3, 1e4]])
    for band, gain in ((0.3, 0.7), (0.0, 1.0), (1.0, 0.0)):
        array = deadband_gain(values, band, gain)
        floats = [deadband_gain_float(x, band, gain) for x in values.tolist()]
        assert array.tolist() == floats
    assert deadband_gain(values, 0.0, 1.0).tobytes() == values.tobytes()


def test_the_defaults_are_no_response() -> None:
    """The parameters' defaults are the config's: delay 0, deadbands 0, gains 1."""
    cfg = base_config(resolve(BASE_PARAMS, {}))
    assert (cfg.cmd_vel_delay, cfg.linear_deadband, cfg.angular_deadband, cfg.linear_gain,
            cfg.angular_gain) == (0.0, 0.0, 0.0, 1.0, 1.0)
    plain = BaseConfig(GEOM)
    assert (plain.cmd_vel_delay, plain.linear_deadband, plain.angular_deadband,
            plain.linear_gain, plain.angular_gain) == (0.0, 0.0, 0.0, 1.0, 1.0)


@pytest.mark.parametrize('name', ['cmd_vel_delay', 'linear_deadband', 'angular_deadband',
                                  'linear_gain', 'angular_gain'])
def test_negative_or_non_finite_values_are_refused(name: str) -> None:
    """The core names the field; the parameter refuses it with its range."""
    for bad in (-0.1, float('inf'), float('nan')):
        with pytest.raises(ValueError, match=name):
            replace(CFG, **{name: bad})
    with pytest.raises(ParameterError, match=rf"'{name}' = -1.0 is invalid: must be \[0, "):
        resolve(BASE_PARAMS, {name: -1.0})
