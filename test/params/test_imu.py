"""
Tests of diffdrive_ros.params.imu and config/ekf.yaml (issue 27 section 2).

Each failed before params/imu.py and config/ekf.yaml existed (ImportError, missing file).
"""

from pathlib import Path

from diffdrive_ros.core.imu import ImuConfig, STANDARD_GRAVITY
from diffdrive_ros.params.base import BASE_PARAMS
from diffdrive_ros.params.files import load_parameters
from diffdrive_ros.params.fleet import FLEET_PARAMS
from diffdrive_ros.params.imu import imu_config, IMU_PARAMS
from diffdrive_ros.params.spec import resolve, spec_map
from diffdrive_ros.params.world import WORLD_PARAMS
import pytest
import yaml

EKF = Path(__file__).resolve().parents[2] / 'config' / 'ekf.yaml'
#: robot_localization's order of the 15 state variables (its params/ekf.yaml template).
STATE = ('x', 'y', 'z', 'roll', 'pitch', 'yaw', 'vx', 'vy', 'vz', 'vroll', 'vpitch', 'vyaw',
         'ax', 'ay', 'az')


def test_the_imu_is_off_by_default_and_noise_free() -> None:
    """imu.rate 0: no IMU; every noise term 0 by default (as the scan's)."""
    values = resolve(IMU_PARAMS, {})
    assert imu_config(values) is None
    cfg = imu_config({**values, 'imu.rate': 50.0})
    assert cfg == ImuConfig(rate=50.0) and not cfg.noisy


def test_every_field_of_the_config_comes_from_its_parameter() -> None:
    """Each ImuConfig field but gravity has the parameter imu.<field> (one place per fact)."""
    names = {spec.name for spec in IMU_PARAMS}
    fields = set(ImuConfig.__dataclass_fields__) - {'gravity'}
    assert {f'imu.{f}' for f in fields} <= names
    values = resolve(IMU_PARAMS, {'imu.rate': 20.0, 'imu.mount': [0.1, 0.2, 0.3],
                                  'imu.orientation': False, 'imu.gyro_noise': 0.1,
                                  'imu.gyro_bias': 0.2, 'imu.gyro_bias_walk': 0.3,
                                  'imu.accel_noise': 0.4, 'imu.accel_bias': 0.5,
                                  'imu.accel_bias_walk': 0.6})
    cfg = imu_config(values)
    for f in fields:
        want = values[f'imu.{f}']
        assert getattr(cfg, f) == (tuple(want) if isinstance(want, list) else want), f


def test_both_nodes_and_replay_declare_the_same_imu_parameters() -> None:
    """fleet_node has every imu.* spec (base_node and replay take IMU_PARAMS too)."""
    fleet = spec_map(FLEET_PARAMS)
    assert all(fleet[spec.name] is spec for spec in IMU_PARAMS)
    assert not {spec.name for spec in IMU_PARAMS} & {spec.name for spec in BASE_PARAMS}


def test_ekf_yaml_base_section_turns_the_imu_on_and_the_odom_tf_off() -> None:
    """config/ekf.yaml's base_node section: the IMU publishes, the EKF owns odom -> base."""
    values = load_parameters(str(EKF), specs=BASE_PARAMS + WORLD_PARAMS + IMU_PARAMS)
    assert values['enable_odom_tf'] is False
    cfg = imu_config(values)
    assert cfg is not None and cfg.rate > 0


def test_ekf_yaml_fuses_odom_vx_vyaw_and_imu_vyaw_ax_in_the_base_frames() -> None:
    """
    robot_localization's section: odom (vx, vyaw) and imu (vyaw, ax) on the base's topics.

    Checked against robot_localization's ekf.yaml template (cra-ros-pkg, jazzy-devel):
    the 15-vector order, world_frame odom for continuous data, gravity removed from an IMU
    that reports it (+g on z, REP 145).
    """
    ekf = yaml.safe_load(EKF.read_text())['ekf_filter_node']['ros__parameters']
    base = resolve(BASE_PARAMS, {})

    def fused(key: str) -> set:
        flags = ekf[key]
        assert len(flags) == 15
        return {name for name, on in zip(STATE, flags) if on}
    assert fused('odom0_config') == {'vx', 'vyaw'}
    assert fused('imu0_config') == {'vyaw', 'ax'}
    assert ekf['odom0'] == 'odom' and ekf['imu0'] == 'imu'
    assert ekf['odom_frame'] == ekf['world_frame'] == base['odom_frame_id']
    assert ekf['base_link_frame'] == base['base_frame_id']
    assert ekf['two_d_mode'] is True and ekf['publish_tf'] is True
    assert ekf['imu0_remove_gravitational_acceleration'] is True
    assert ekf['gravitational_acceleration'] == pytest.approx(STANDARD_GRAVITY)


@pytest.mark.parametrize('frame, why', [('', 'not empty'), ('/imu_link', 'leading /'),
                                        (' imu_link', 'spaces'), ('base_link', 'base_frame_id'),
                                        ('odom', 'odom_frame_id'),
                                        ('base_footprint', 'footprint_frame_id'),
                                        ('base_scan', 'scan.frame_id')])
def test_a_frame_tf2_rejects_or_the_base_uses_is_refused_in_one_line(
        frame: str, why: str) -> None:
    """
    imu.frame_id empty, with a leading slash, or a frame of the base: one line naming it.

    tf2's BufferCore::validateFrameId (ros2/geometry2 tf2/src/buffer_core.cpp) rejects empty
    ids and ids starting with '/', and base_link -> base_link is a self transform; the scan's
    frame would get two mounts. It failed before: every one was accepted, and the base latched
    base_link -> '' (or -> itself, or base_scan at the IMU's mount).
    """
    values = resolve(BASE_PARAMS + WORLD_PARAMS + IMU_PARAMS,
                     {'imu.rate': 50.0, 'imu.frame_id': frame,
                      'footprint_frame_id': 'base_footprint'})
    with pytest.raises(ValueError, match=why) as err:
        imu_config(values)
    assert str(err.value).startswith("parameter 'imu.frame_id' = ")
    assert '\n' not in str(err.value)
    assert imu_config({**values, 'imu.frame_id': 'imu_link'}) is not None


def test_a_value_the_core_refuses_is_named_as_its_parameter() -> None:
    """
    imu.rate 1e-300 passes the spec's [0, 1000] but not the core: the line names imu.rate.

    It failed before: the line read ``parameter 'imu' = '' is invalid: rate = ...``, naming
    a parameter that does not exist.
    """
    values = resolve(IMU_PARAMS, {'imu.rate': 1e-300})
    with pytest.raises(ValueError) as err:
        imu_config(values)
    assert str(err.value) == ("parameter 'imu.rate' = 1e-300 is invalid: must be >= 1e-09 Hz "
                              '(and finite)')


def test_ekf_yaml_fuses_ax_only_from_an_imu_at_the_centre() -> None:
    """
    The accelerometer's x is base_link's dv/dt only at the centre; y (v omega) is left out.

    robot_localization's motion model has no centripetal term (cra-ros-pkg/robot_localization
    issue 494: a fused lateral acceleration pulls the estimate into the turn), and it rotates
    the IMU's acceleration into base_link without lever-arm terms (core.imu: an offset x adds
    -omega^2 x to ax). A review guard: it passes on main.
    """
    ekf = yaml.safe_load(EKF.read_text())['ekf_filter_node']['ros__parameters']
    values = load_parameters(str(EKF), specs=BASE_PARAMS + WORLD_PARAMS + IMU_PARAMS)
    flags = dict(zip(STATE, ekf['imu0_config']))
    assert flags['ax'] and not flags['ay'] and not flags['az']
    assert list(values['imu.mount'][:2]) == [0.0, 0.0]


@pytest.mark.parametrize('name', ['imu.mount', 'scan.mount'])
def test_a_mount_beyond_the_bound_is_refused_in_one_line(name: str) -> None:
    """
    A sensor 1e308 m from the base: refused, naming the parameter (MOUNT_BOUND, 100 m).

    It failed before: the mount was taken, every IMU sample came out non-finite and was
    dropped without a word (the scan's transform was latched at 1e308 m).
    """
    from diffdrive_ros.params.spec import ParameterError

    with pytest.raises(ParameterError) as err:
        resolve(WORLD_PARAMS + IMU_PARAMS, {name: [1e308, 0.0, 0.0]})
    assert str(err.value).startswith(f"parameter '{name}' = ") and '\n' not in str(err.value)
    assert resolve(WORLD_PARAMS + IMU_PARAMS, {name: [0.3, -0.2, 3.0]})[name] == [0.3, -0.2, 3.0]
