"""
One parity test over the config: every :class:`BaseConfig` field, honoured alike three ways.

The single base steps :class:`BaseSimulator` (``base_node``), replay runs :func:`simulate` on a
whole command sequence, and the fleet steps :class:`FleetSimulator` (``fleet_node``) or runs
:func:`simulate_fleet` (fleet replay). They are copies kept for speed, so this test holds them
equal. It is keyed on ``dataclasses.fields(BaseConfig)``: each field has a variant value (and
the setting that makes it matter, such as the dynamic model for ``mass``); a run with the
variant must differ from the run without it (the field is exercised), and the four runs must
agree to 1e-12. A new field without a variant here fails :func:`test_every_field_has_a_variant`.
The fields of the velocity response are run in the dynamic model as well.
"""

from dataclasses import fields, replace
from typing import Any, Dict, Mapping

from diffdrive_ros.core.base import BaseConfig, BaseSimulator, OUTPUT_KEYS, simulate
from diffdrive_ros.core.fleet import FleetSimulator, simulate_fleet
from diffdrive_ros.core.kinematics import Geometry
from diffdrive_ros.core.limits import Limits
import numpy as np
import pytest

BASE = BaseConfig(Geometry(0.05, 0.3), cmd_vel_timeout=0.3)

#: field -> (its variant value, the other fields that make it matter)
VARIANTS: Dict[str, tuple] = {
    'geometry': (Geometry(0.05, 0.3, 1.02, 0.98, 1.03), {}),
    'max_wheel_speed': (12.0, {}),
    'linear': (Limits(0.6, 0.8, 1.5), {}),
    'angular': (Limits(1.0, 1.5, 3.0), {}),
    'integration_method': ('euler', {}),
    'cmd_vel_timeout': (0.1, {}),
    'initial_pose': ((1.0, -2.0, 0.7), {}),
    'model': ('dynamic', {}),
    'mass': (25.0, {'model': 'dynamic'}),
    'inertia': (2.0, {'model': 'dynamic'}),
    'max_wheel_torque': (0.4, {'model': 'dynamic'}),
    'wheel_friction': (0.05, {'model': 'dynamic'}),
    'velocity_time_constant': (0.3, {'model': 'dynamic'}),
    'left_wheel_slip': (0.1, {}),
    'right_wheel_slip': (0.15, {}),
    'encoder_noise_stddev': (0.01, {}),
    'true_wheel_radius': (0.052, {}),
    'true_wheel_separation': (0.33, {}),
    'seed': (7, {'encoder_noise_stddev': 0.01}),
    'true_left_wheel_radius': (0.047, {}),
    'true_right_wheel_radius': (0.053, {}),
    'cmd_vel_delay': (0.15, {}),
    'linear_deadband': (0.4, {}),
    'angular_deadband': (1.0, {}),
    'linear_gain': (0.7, {}),
    'angular_gain': (1.4, {}),
}
#: The velocity response applies to both models: its fields again, in the dynamic one.
RESPONSE = ('cmd_vel_delay', 'linear_deadband', 'angular_deadband', 'linear_gain',
            'angular_gain')


def _commands() -> tuple:
    """Irregular commands with a gap longer than either timeout, and irregular ticks."""
    rng = np.random.default_rng(11)
    times = np.sort(np.concatenate([rng.uniform(0.0, 0.5, 20), rng.uniform(0.9, 1.2, 10)]))
    v = rng.uniform(-0.9, 1.2, times.size)
    w = rng.uniform(-2.5, 2.5, times.size)
    ticks = np.cumsum(np.concatenate([[0.0], rng.uniform(0.01, 0.03, 60)]))
    return times, v, w, ticks


def _stepped(sim: Any, times: np.ndarray, v: np.ndarray, w: np.ndarray, ticks: np.ndarray,
             fleet: bool) -> Dict[str, np.ndarray]:
    """Drive a live simulator as a node does: the commands up to each tick, then the tick."""
    outs, j, prev = [], 0, ticks[0]
    for t in ticks.tolist():
        while j < times.size and times[j] <= t:
            if fleet:
                sim.set_commands([0], [v[j]], [w[j]], [times[j]])
            else:
                sim.set_command(v[j], w[j], times[j])
            j += 1
        outs.append(sim.step(t, t - prev))
        prev = t
    return {key: np.array([np.asarray(getattr(o, key), dtype=float).reshape(-1)
                           for o in outs]).squeeze() for key in OUTPUT_KEYS}


def _four_ways(config: BaseConfig) -> Mapping[str, Dict[str, np.ndarray]]:
    times, v, w, ticks = _commands()
    pose, seed = [config.initial_pose], [config.seed]
    return {
        'BaseSimulator': _stepped(BaseSimulator(config), times, v, w, ticks, fleet=False),
        'simulate': simulate(config, times, v, w, ticks),
        'FleetSimulator': _stepped(FleetSimulator(config, pose, seed), times, v, w, ticks,
                                   fleet=True),
        'simulate_fleet': simulate_fleet(config, pose, seed, [(times, v, w)], ticks)[0],
    }


def _flat(run: Mapping[str, np.ndarray]) -> np.ndarray:
    return np.concatenate([np.asarray(run[key], dtype=float).reshape(-1)
                           for key in OUTPUT_KEYS])


def test_every_field_has_a_variant() -> None:
    """The table is keyed on the dataclass: a field added to BaseConfig must be added here."""
    assert sorted(VARIANTS) == sorted(f.name for f in fields(BaseConfig))


@pytest.mark.parametrize('name, model', [(name, 'kinematic') for name in sorted(VARIANTS)]
                         + [(name, 'dynamic') for name in RESPONSE])
@pytest.mark.slow
def test_field_is_honoured_alike_by_base_replay_and_fleet(name: str, model: str) -> None:
    """The variant changes the run (exercised) and the four implementations agree to 1e-12."""
    value, context = VARIANTS[name]
    plain = replace(BASE, **context, **({'model': model} if model == 'dynamic' else {}))
    varied = replace(plain, **{name: value})
    runs = _four_ways(varied)
    reference = _flat(runs['BaseSimulator'])
    assert np.all(np.isfinite(reference))
    for how, run in runs.items():
        np.testing.assert_allclose(_flat(run), reference, rtol=0, atol=1e-12,
                                   err_msg=f'{name}: {how} differs from BaseSimulator')
    times, v, w, ticks = _commands()
    without = _flat(_stepped(BaseSimulator(plain), times, v, w, ticks, fleet=False))
    assert np.max(np.abs(reference - without)) > 1e-6, f'{name} = {value!r} changed nothing'
