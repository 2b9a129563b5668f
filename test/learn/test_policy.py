"""Policies: module paths, saved networks read back, hostile files refused with one line."""

import io
import json
from pathlib import Path
import zipfile

from diffdrive_ros.learn.observation import observation_size, ObservationConfig
from diffdrive_ros.learn.policy import (
    act, load_policy, MAX_WIDTH, MlpPolicy, policy_observation, PolicyError, StraightToGoal)
import numpy as np
import pytest

CFG = ObservationConfig(beams=8)
D = observation_size(CFG)
LOW, HIGH = [-0.2, -1.0], [0.5, 1.0]


def _mlp(sizes=(D, 6, 2), seed=0) -> MlpPolicy:
    rng = np.random.default_rng(seed)
    theta = rng.normal(size=MlpPolicy.parameter_count(sizes))
    return MlpPolicy.from_vector(theta, sizes, CFG, LOW, HIGH)


@pytest.mark.parametrize('sizes', [(D, 2), (D, 6, 2), (D, 4, 4, 2)])
def test_saved_policy_reads_back_the_same_actions(tmp_path: Path, sizes) -> None:
    policy = _mlp(sizes)
    obs = np.random.default_rng(1).uniform(0, 1, size=(5, D)).astype(np.float32)
    path = policy.save(tmp_path / 'p')
    loaded = load_policy(str(path))
    assert loaded.observation == CFG and loaded.sizes == list(sizes)
    np.testing.assert_array_equal(loaded(obs), policy(obs))
    a = policy(obs)
    assert np.all(a >= LOW) and np.all(a <= HIGH) and a.shape == (5, 2)
    np.testing.assert_allclose(policy(obs[0]), a[0], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(MlpPolicy.from_vector(policy.vector(), sizes, CFG, LOW,
                                                        HIGH)(obs), a)


def test_module_path_policy() -> None:
    policy = load_policy('policy_examples:slow_forward')
    assert act(policy, np.zeros((3, D))).tolist() == [[0.1, 0.0]] * 3


@pytest.mark.parametrize('spec, words', [
    ('', 'no policy given'),
    ('not a path', 'neither a saved policy'),
    ('no_such_module_xyz:f', 'cannot be imported'),
    # failed before: ros2 run's console script has no cwd on sys.path, and nothing said so
    ('no_such_module_xyz:f', 'PYTHONPATH'),
    ('policy_examples:missing', "'missing' not found"),
    ('policy_examples:NOT_CALLABLE', 'not a callable'),
    ('policy_examples:Constant', 'is a class'),
    ('nowhere/p.npz', 'cannot be read as a saved policy'),
])
def test_bad_policy_is_one_line(spec: str, words: str) -> None:
    with pytest.raises(PolicyError) as err:
        load_policy(spec)
    assert words in str(err.value) and '\n' not in str(err.value)


def _write_npz(path: Path, members: dict) -> Path:
    buf = io.BytesIO()
    np.savez(buf, **members)
    path.write_bytes(buf.getvalue())
    return path


def _members(policy: MlpPolicy) -> dict:
    out = {'format': np.array('diffdrive_ros.policy/1'),
           'observation': np.array(json.dumps({'beams': 8, 'range_max': 12.0,
                                               'goal_scale': 10.0, 'last_action': False})),
           'action_low': np.array(LOW), 'action_high': np.array(HIGH),
           'layers': np.array(len(policy.weights))}
    for k, (w, b) in enumerate(zip(policy.weights, policy.biases)):
        out[f'W{k}'], out[f'b{k}'] = w, b
    return out


def _huge_header(tmp_path: Path) -> Path:
    """Write a member whose header claims a (4096**2)-float array, with 16 bytes behind it."""
    path = tmp_path / 'huge.npz'
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {'descr': '<f8', 'fortran_order': False,
                                                  'shape': (MAX_WIDTH, MAX_WIDTH)})
    with zipfile.ZipFile(path, 'w') as z:
        z.writestr('W0.npy', header.getvalue() + b'\0' * 16)
    return path


@pytest.mark.parametrize('change, words', [
    (lambda m: m.pop('W0'), "no member 'W0'"),
    (lambda m: m.update(format=np.array('other/1')), 'is not'),
    (lambda m: m.update(layers=np.array(99)), 'layers'),
    (lambda m: m.update(W0=np.zeros((D + 1, 6))), 'do not follow'),
    (lambda m: m.update(W0=np.full((D, 6), np.nan)), 'not finite'),
    (lambda m: m.update(observation=np.array('{"beams": 0}')), 'observation fields'),
    (lambda m: m.update(W0=np.zeros((5, 5, 5))), 'shape'),
    (lambda m: m.update(W0=np.zeros((D, 6), dtype=complex)), 'dtype'),
])
def test_bad_saved_policy_is_refused_with_one_line(tmp_path: Path, change, words) -> None:
    members = _members(_mlp())
    change(members)
    path = _write_npz(tmp_path / 'bad.npz', members)
    with pytest.raises(PolicyError) as err:
        load_policy(str(path))
    assert words in str(err.value) and '\n' not in str(err.value), str(err.value)


def test_a_header_claiming_a_huge_array_is_refused_before_allocating(tmp_path: Path) -> None:
    with pytest.raises(PolicyError, match='shorter than its header'):
        load_policy(str(_huge_header(tmp_path)))
    (tmp_path / 'junk.npz').write_bytes(b'PK\x03\x04 not a zip')
    with pytest.raises(PolicyError, match='cannot be read'):
        load_policy(str(tmp_path / 'junk.npz'))


def test_pickled_member_is_refused(tmp_path: Path) -> None:
    members = _members(_mlp())
    members['W0'] = np.array([object()], dtype=object)
    path = tmp_path / 'pickle.npz'
    buf = io.BytesIO()
    np.savez(buf, **members)
    path.write_bytes(buf.getvalue())
    with pytest.raises(PolicyError, match='dtype'):
        load_policy(str(path))


def test_act_checks_what_a_policy_returns() -> None:
    with pytest.raises(PolicyError, match=r'shape \(3,\)'):
        act(lambda obs: np.zeros(3), np.zeros((2, D)))
    with pytest.raises(PolicyError, match='raised ZeroDivisionError'):
        act(lambda obs: 1 / 0, np.zeros((2, D)))
    with pytest.raises(PolicyError, match='not finite'):
        act(lambda obs: np.full((2, 2), np.nan), np.zeros((2, D)))


def test_straight_to_goal_turns_toward_the_goal() -> None:
    from diffdrive_ros.learn.observation import observe
    obs = observe(CFG, np.ones((2, 8)), [[1.0, 1.0], [1.0, -1.0]], np.zeros((2, 2)))
    a = StraightToGoal(CFG)(obs)
    assert a[0, 1] > 0 > a[1, 1] and np.all(a[:, 0] > 0)


@pytest.mark.parametrize('change, words', [
    (lambda m: m.update(action_low=np.array(['ab', 'cd'])), 'action bounds'),
    (lambda m: m.update(observation=np.array('[' * 100_000)), 'observation'),
])
def test_text_bounds_and_deep_json_are_one_line(tmp_path: Path, change, words) -> None:
    """Failed before: a ValueError (float of text) and a RecursionError (json) escaped."""
    members = _members(_mlp())
    change(members)
    path = _write_npz(tmp_path / 'bad.npz', members)
    with pytest.raises(PolicyError) as err:
        load_policy(str(path))
    assert words in str(err.value) and '\n' not in str(err.value), str(err.value)


@pytest.mark.parametrize('compression', [zipfile.ZIP_DEFLATED, zipfile.ZIP_LZMA,
                                         zipfile.ZIP_BZIP2])
def test_a_corrupt_compressed_member_is_one_line(tmp_path: Path, compression) -> None:
    """Failed before: zlib.error and lzma.LZMAError escaped (not OSError nor BadZipFile)."""
    path = tmp_path / 'corrupt.npz'
    with zipfile.ZipFile(path, 'w', compression=compression) as z:
        for name, value in _members(_mlp()).items():
            buf = io.BytesIO()
            np.save(buf, value)
            z.writestr(name + '.npy', buf.getvalue())
    with zipfile.ZipFile(path) as z:
        info = z.infolist()[0]
        data_at = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
        size = info.compress_size
    data = bytearray(path.read_bytes())
    for at in range(data_at + 2, data_at + size - 1, 3):
        data[at] ^= 0x5A
    path.write_bytes(bytes(data))
    with pytest.raises(PolicyError) as err:
        load_policy(str(path))
    assert 'cannot be read' in str(err.value) and '\n' not in str(err.value), str(err.value)


def test_a_callables_observation_is_bounded_as_a_saved_policys() -> None:
    """
    A callable's own observation is bounded in beams.

    Failed before: a module path's observation of 10**8 beams was taken, and policy_node's
    first observation allocated 10**8 floats per robot (a MemoryError in the timer).
    """
    policy = StraightToGoal(ObservationConfig(beams=10 ** 8))
    with pytest.raises(PolicyError, match='beams'):
        policy_observation(policy, CFG)
    assert policy_observation(StraightToGoal(CFG), ObservationConfig()) == CFG
