"""
Policies: any callable ``obs -> action`` named by a module path, or a saved numpy network.

ROS-free (numpy only): the training code (:mod:`.train`) writes the policies that
``policy_node`` loads, and neither needs rclpy. A policy is **batched**: it maps ``(N, D)``
observations (:func:`diffdrive_ros.learn.observation.observe`, one row per robot) to ``(N, 2)``
commands ``[v, omega]`` (m/s, rad/s), all robots in one call.

Two kinds, both loaded by :func:`load_policy`:

- a **module path** ``package.module:object`` (``object`` may be dotted, ``module:Class.attr``):
  the module is imported with :func:`importlib.import_module` and the object looked up with
  ``getattr``, never ``eval``; it must be callable. A class is not instantiated: name an
  instance, or a function. The object's optional ``observation`` attribute (an
  :class:`~diffdrive_ros.learn.observation.ObservationConfig`) says which observation it
  takes; without one the caller's is used (``policy_node``'s ``observation.*`` parameters).
- a **saved network**, a ``.npz`` file :meth:`MlpPolicy.save` writes: a linear policy (no hidden
  layer) or an MLP (``tanh`` hidden layers), whose output ``tanh`` is scaled into
  ``[action_low, action_high]``, with its :class:`ObservationConfig`. The file is read with
  ``allow_pickle=False``; every member's header is read and its shape bounded
  (:data:`MAX_LAYERS`, :data:`MAX_WIDTH`, :data:`MAX_BYTES`) before its data is allocated, so
  a hostile or broken file is refused with one line (:class:`PolicyError`), never a traceback
  or a huge allocation.

Any failure to load is a :class:`PolicyError` whose message is one line naming the policy and
what is wrong.
"""

import importlib
import json
import lzma
from pathlib import Path
import re
from typing import Any, Callable, Dict, List, Sequence, Union
import zipfile
import zlib

from diffdrive_ros.core.text import peer_text
from diffdrive_ros.learn.observation import observation_size, ObservationConfig
import numpy as np
from numpy.typing import ArrayLike

#: The ``format`` member of a saved policy.
FORMAT = 'diffdrive_ros.policy/1'
#: Most layers (weight matrices) a saved policy may have.
MAX_LAYERS = 8
#: Widest layer (inputs or outputs) a saved policy may have.
MAX_WIDTH = 4096
#: Most bytes of one member, and of all members together, of a saved policy.
MAX_BYTES = 64 * 1024 * 1024
#: Most members of a saved policy's archive.
MAX_MEMBERS = 4 * MAX_LAYERS + 8

#: ``package.module:object``: dotted Python identifiers each side of one colon.
_IDENT = r'[A-Za-z_][A-Za-z0-9_]*'
_MODULE_PATH = re.compile(rf'{_IDENT}(\.{_IDENT})*:{_IDENT}(\.{_IDENT})*')


class PolicyError(ValueError):
    """A policy that cannot be loaded or that misbehaves; the message is one line."""


#: A batched policy: ``(N, D)`` observations -> ``(N, 2)`` commands.
Policy = Callable[[np.ndarray], Any]


class MlpPolicy:
    """
    A linear policy or a small MLP, numpy only: ``tanh`` hidden layers, ``tanh`` output scaled.

    ``action = low + (tanh(z) + 1) / 2 (high - low)`` with ``z`` the last layer's output, so every
    command lies in ``[action_low, action_high]``. With no hidden layer it is linear in the
    observation (before the squashing).

    :param weights: the layers' ``(in, out)`` matrices, the first ``in`` = D, the last ``out`` = 2.
    :param biases: the layers' ``(out,)`` vectors.
    :param observation: the observation the policy takes.
    :param action_low: ``[v, omega]`` lowest command.
    :param action_high: ``[v, omega]`` highest command.
    :raises PolicyError: on shapes that do not chain, or that do not match the observation.
    """

    def __init__(self, weights: Sequence[ArrayLike], biases: Sequence[ArrayLike],
                 observation: ObservationConfig, action_low: ArrayLike,
                 action_high: ArrayLike) -> None:
        """Check the shapes and keep float64 copies."""
        self.weights = [np.array(w, dtype=float) for w in weights]
        self.biases = [np.array(b, dtype=float) for b in biases]
        self.observation = observation
        self.action_low = np.array(action_low, dtype=float).reshape(-1)
        self.action_high = np.array(action_high, dtype=float).reshape(-1)
        _check_layers(self.weights, self.biases, observation_size(observation))
        if self.action_low.shape != (2,) or self.action_high.shape != (2,) \
                or not (np.all(np.isfinite(self.action_low))
                        and np.all(np.isfinite(self.action_high))
                        and np.all(self.action_low < self.action_high)):
            raise PolicyError(f'action bounds {self.action_low.tolist()} .. '
                              f'{self.action_high.tolist()} are invalid: need 2 finite values '
                              'each, low < high')

    @property
    def sizes(self) -> List[int]:
        """Return the layer widths ``[D, h1, ..., 2]``."""
        return [self.weights[0].shape[0]] + [w.shape[1] for w in self.weights]

    @property
    def kind(self) -> str:
        """Return ``'linear'`` (no hidden layer) or ``'mlp'``."""
        return 'linear' if len(self.weights) == 1 else 'mlp'

    def __call__(self, obs: ArrayLike) -> np.ndarray:
        """
        Return the ``(N, 2)`` commands of ``(N, D)`` observations (a ``(D,)`` row gives ``(2,)``).

        :param obs: the observations.
        """
        x = np.asarray(obs, dtype=float)
        single = x.ndim == 1
        h = np.atleast_2d(x)
        last = len(self.weights) - 1
        for k, (w, b) in enumerate(zip(self.weights, self.biases)):
            h = np.tanh(h @ w + b)  # hidden layers and the output alike
            if k == last:
                break
        action = self.action_low + 0.5 * (h + 1.0) * (self.action_high - self.action_low)
        return action[0] if single else action

    # -- parameters as one vector (the training's search space) --------------------------------

    @staticmethod
    def parameter_count(sizes: Sequence[int]) -> int:
        """
        Return the number of weights and biases of a network of layer widths ``sizes``.

        :param sizes: ``[D, h1, ..., 2]``.
        """
        return sum(a * b + b for a, b in zip(sizes[:-1], sizes[1:]))

    @classmethod
    def from_vector(cls, theta: ArrayLike, sizes: Sequence[int], observation: ObservationConfig,
                    action_low: ArrayLike, action_high: ArrayLike) -> 'MlpPolicy':
        """
        Build a policy from the flat vector of its parameters (layer by layer, W then b).

        :param theta: ``(parameter_count(sizes),)`` values.
        :param sizes: the layer widths ``[D, h1, ..., 2]``.
        :param observation: the observation the policy takes.
        :param action_low: ``[v, omega]`` lowest command.
        :param action_high: ``[v, omega]`` highest command.
        """
        theta = np.asarray(theta, dtype=float).reshape(-1)
        if theta.size != cls.parameter_count(sizes):
            raise PolicyError(f'{theta.size} parameters for layers {list(sizes)}: need '
                              f'{cls.parameter_count(sizes)}')
        weights, biases, at = [], [], 0
        for a, b in zip(sizes[:-1], sizes[1:]):
            weights.append(theta[at:at + a * b].reshape(a, b))
            at += a * b
            biases.append(theta[at:at + b])
            at += b
        return cls(weights, biases, observation, action_low, action_high)

    def vector(self) -> np.ndarray:
        """Return the flat vector of the parameters (in the order of :meth:`from_vector`)."""
        return np.concatenate([np.concatenate([w.reshape(-1), b]) for w, b in
                               zip(self.weights, self.biases)])

    # -- files ---------------------------------------------------------------------------------

    def save(self, path: Union[str, Path]) -> Path:
        """
        Write the policy as an uncompressed ``.npz`` (:func:`load_policy` reads it back).

        :param path: the file (``.npz`` is appended by numpy if missing).
        :returns: the path written.
        """
        path = Path(path)
        if path.suffix != '.npz':
            path = path.with_name(path.name + '.npz')
        members: Dict[str, np.ndarray] = {
            'format': np.array(FORMAT),
            'observation': np.array(json.dumps(_observation_fields(self.observation))),
            'action_low': self.action_low, 'action_high': self.action_high,
            'layers': np.array(len(self.weights), dtype=np.int64)}
        for k, (w, b) in enumerate(zip(self.weights, self.biases)):
            members[f'W{k}'] = w
            members[f'b{k}'] = b
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, **members)
        return path


def _observation_fields(cfg: ObservationConfig) -> Dict[str, Any]:
    return {'beams': int(cfg.beams), 'range_max': float(cfg.range_max),
            'goal_scale': float(cfg.goal_scale), 'last_action': bool(cfg.last_action)}


def _check_layers(weights: Sequence[np.ndarray], biases: Sequence[np.ndarray],
                  inputs: int) -> None:
    """Refuse layers that do not chain from ``inputs`` to 2 outputs, or are not finite."""
    if not 1 <= len(weights) <= MAX_LAYERS or len(biases) != len(weights):
        raise PolicyError(f'{len(weights)} weight and {len(biases)} bias layers: need 1 to '
                          f'{MAX_LAYERS} of each, as many biases as weights')
    width = inputs
    for k, (w, b) in enumerate(zip(weights, biases)):
        if w.ndim != 2 or w.shape[0] != width or b.shape != (w.shape[1],):
            raise PolicyError(f'layer {k}: weights {w.shape} and bias {b.shape} do not follow '
                              f'a layer of width {width}')
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
            raise PolicyError(f'layer {k}: weights or bias not finite')
        width = w.shape[1]
    if width != 2:
        raise PolicyError(f'the last layer has {width} outputs: a policy gives 2 (v, omega)')


# -- loading ---------------------------------------------------------------------------------

def _read_member(archive: zipfile.ZipFile, info: zipfile.ZipInfo) -> np.ndarray:
    """Read one ``.npy`` member, its header checked and its size bounded before any data."""
    if info.file_size > MAX_BYTES:
        raise PolicyError(f'member {peer_text(info.filename)} is {info.file_size} bytes '
                          f'(at most {MAX_BYTES})')
    with archive.open(info) as fp:
        try:
            version = np.lib.format.read_magic(fp)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(fp)
            elif version in ((2, 0), (3, 0)):
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(fp)
            else:
                raise ValueError(f'.npy version {version}')
        except ValueError as err:
            raise PolicyError(f'member {peer_text(info.filename)} is not a .npy array '
                              f'({peer_text(_first_line(err))})') from None
        if dtype.hasobject or dtype.kind not in 'fiuUb' or dtype.fields is not None:
            raise PolicyError(f'member {peer_text(info.filename)} has dtype {dtype} '
                              '(numbers or text only)')
        if len(shape) > 2 or any(int(d) < 0 or int(d) > MAX_WIDTH for d in shape):
            raise PolicyError(f'member {peer_text(info.filename)} has shape {shape} (at most 2 '
                              f'dimensions of at most {MAX_WIDTH})')
        count = int(np.prod(shape, dtype=np.int64)) if shape else 1
        nbytes = count * dtype.itemsize
        if nbytes > info.file_size:
            raise PolicyError(f'member {peer_text(info.filename)} is shorter than its header '
                              f'says ({info.file_size} bytes for {nbytes})')
        data = fp.read(nbytes)
        if len(data) != nbytes:
            raise PolicyError(f'member {peer_text(info.filename)} is truncated')
    array = np.frombuffer(data, dtype=dtype, count=count)
    return array.reshape(shape, order='F' if fortran else 'C')


def _first_line(err: BaseException) -> str:
    text = ' '.join(str(err).split())
    return text or type(err).__name__


def _member(members: Dict[str, np.ndarray], name: str, path: Path) -> np.ndarray:
    if name not in members:
        raise PolicyError(f'{peer_text(path)}: no member {name!r} (not a policy this package '
                          'saved)')
    return members[name]


def load_saved_policy(path: Union[str, Path]) -> MlpPolicy:
    """
    Read a policy :meth:`MlpPolicy.save` wrote; refuse anything else with one line.

    :param path: the ``.npz`` file.
    :raises PolicyError: naming the file and what is wrong with it.
    """
    path = Path(path)
    try:
        archive = zipfile.ZipFile(path)
    except (OSError, zipfile.BadZipFile, ValueError) as err:
        raise PolicyError(f'{peer_text(path)}: cannot be read as a saved policy '
                          f'({peer_text(_first_line(err))})') from None
    try:
        with archive:
            infos = archive.infolist()
            if len(infos) > MAX_MEMBERS:
                raise PolicyError(f'{peer_text(path)}: {len(infos)} members (at most '
                                  f'{MAX_MEMBERS})')
            if sum(info.file_size for info in infos) > MAX_BYTES:
                raise PolicyError(f'{peer_text(path)}: more than {MAX_BYTES} bytes unpacked')
            members = {}
            for info in infos:
                name = info.filename[:-4] if info.filename.endswith('.npy') else info.filename
                try:
                    members[name] = _read_member(archive, info)
                except PolicyError as err:
                    raise PolicyError(f'{peer_text(path)}: {err}') from None
    except (OSError, zipfile.BadZipFile, EOFError, RuntimeError, zlib.error,
            lzma.LZMAError) as err:
        # a broken archive (bad CRC, truncated, encrypted, a corrupt deflate or lzma stream),
        # found while reading a member
        raise PolicyError(f'{peer_text(path)}: cannot be read as a saved policy '
                          f'({peer_text(_first_line(err))})') from None
    fmt = _member(members, 'format', path)
    if fmt.dtype.kind != 'U' or fmt.shape != () or str(fmt) != FORMAT:
        raise PolicyError(f'{peer_text(path)}: format {peer_text(fmt.tolist())} is not '
                          f'{FORMAT!r}')
    try:
        layers = int(_member(members, 'layers', path))
        text = str(_member(members, 'observation', path))
        try:
            fields = json.loads(text)
        except (ValueError, RecursionError) as err:  # RecursionError: deeply nested json
            raise ValueError(f'member observation is not JSON ({_first_line(err)})') from None
        if not isinstance(fields, dict) or set(fields) != set(_observation_fields(
                ObservationConfig())):
            raise ValueError('observation fields are not beams, range_max, goal_scale, '
                             'last_action')
        if not isinstance(fields['last_action'], bool):
            raise ValueError('last_action is not true or false')
        observation = ObservationConfig(**fields)
    except (TypeError, ValueError) as err:
        raise PolicyError(f'{peer_text(path)}: {peer_text(_first_line(err))}') from None
    if not 1 <= layers <= MAX_LAYERS:
        raise PolicyError(f'{peer_text(path)}: {layers} layers (1 to {MAX_LAYERS})')
    if observation.beams > MAX_WIDTH:
        raise PolicyError(f'{peer_text(path)}: {observation.beams} beams (at most {MAX_WIDTH})')
    weights = [_member(members, f'W{k}', path) for k in range(layers)]
    biases = [_member(members, f'b{k}', path) for k in range(layers)]
    for array in weights + biases:
        if array.dtype.kind != 'f':
            raise PolicyError(f'{peer_text(path)}: weights of dtype {array.dtype} (floats only)')
    bounds = [_member(members, name, path) for name in ('action_low', 'action_high')]
    for array in bounds:
        if array.dtype.kind not in 'fiu':
            raise PolicyError(f'{peer_text(path)}: action bounds of dtype {array.dtype} '
                              '(numbers only)')
    try:
        return MlpPolicy(weights, biases, observation, *bounds)
    except PolicyError as err:
        raise PolicyError(f'{peer_text(path)}: {err}') from None


def load_callable(path: str) -> Policy:
    """
    Import ``package.module:object`` and return the object, which must be callable.

    :param path: the module path.
    :raises PolicyError: one line: a malformed path, a module that cannot be imported (and
        why), a missing attribute or an object that is not callable.
    """
    if not _MODULE_PATH.fullmatch(path):
        raise PolicyError(f"policy '{peer_text(path)}' is neither a saved policy (.npz) nor a "
                          'module path package.module:object')
    module_name, _, attributes = path.partition(':')
    try:
        obj: Any = importlib.import_module(module_name)
    except Exception as err:  # noqa: B902 - any error of a user's module is one line
        # a console script (ros2 run) has its own directory on sys.path, not the working one
        hint = ('; is its directory on PYTHONPATH?' if isinstance(err, ModuleNotFoundError)
                and err.name == module_name.split('.')[0] else '')
        raise PolicyError(f"policy '{peer_text(path)}': module {module_name} cannot be "
                          f'imported ({type(err).__name__}: {peer_text(_first_line(err))})'
                          f'{hint}') from None
    for attribute in attributes.split('.'):
        if not hasattr(obj, attribute):
            raise PolicyError(f"policy '{peer_text(path)}': {attribute!r} not found")
        obj = getattr(obj, attribute)
    if isinstance(obj, type):
        raise PolicyError(f"policy '{peer_text(path)}' is a class: name an instance or a "
                          'function, obs -> action')
    if not callable(obj):
        raise PolicyError(f"policy '{peer_text(path)}' is not a callable obs -> action (it is "
                          f'a {type(obj).__name__})')
    return obj


def load_policy(spec: str) -> Policy:
    """
    Load a policy: a saved ``.npz`` file, or ``package.module:object``.

    :param spec: a path ending in ``.npz``, or a module path.
    :raises PolicyError: one line naming what is wrong.
    """
    if not spec:
        raise PolicyError('no policy given: name a saved policy (.npz) or package.module:object')
    if spec.endswith('.npz'):
        return load_saved_policy(spec)
    return load_callable(spec)


def policy_observation(policy: Policy, default: ObservationConfig) -> ObservationConfig:
    """
    Return the observation a policy takes: its own ``observation`` attribute, else ``default``.

    :param policy: the policy.
    :param default: the caller's configuration.
    :raises PolicyError: if the attribute is there but is not an :class:`ObservationConfig`,
        or has more than :data:`MAX_WIDTH` beams (as a saved policy may not).
    """
    own = getattr(policy, 'observation', None)
    if own is None:
        return default
    if not isinstance(own, ObservationConfig):
        raise PolicyError(f"the policy's observation attribute is a {type(own).__name__}, not "
                          'an ObservationConfig')
    if own.beams > MAX_WIDTH:
        raise PolicyError(f"the policy's observation has {own.beams} beams (at most "
                          f'{MAX_WIDTH})')
    return own


def act(policy: Policy, obs: np.ndarray) -> np.ndarray:
    """
    Call a policy on ``(N, D)`` observations; return its ``(N, 2)`` commands, checked.

    :param policy: the policy.
    :param obs: the observations.
    :raises PolicyError: one line: the policy raised, or returned something that is not N
        finite pairs.
    """
    n = obs.shape[0]
    try:
        out = policy(obs)
        action = np.asarray(out, dtype=float)
    except Exception as err:  # noqa: B902 - a user's policy: any error is one line
        raise PolicyError(f'the policy raised {type(err).__name__}: '
                          f'{peer_text(_first_line(err))}') from None
    if action.shape == (2,) and n == 1:
        action = action.reshape(1, 2)
    if action.shape != (n, 2):
        raise PolicyError(f'the policy returned shape {action.shape} for {n} observations: '
                          f'need ({n}, 2), [v, omega] per row')
    if not np.all(np.isfinite(action)):
        raise PolicyError('the policy returned a command that is not finite')
    return action


def random_policy(low: ArrayLike, high: ArrayLike, seed: int = 0) -> Policy:
    """
    Return a policy drawing commands uniformly in ``[low, high]`` (a baseline), seeded.

    :param low: ``[v, omega]`` lowest command.
    :param high: ``[v, omega]`` highest command.
    :param seed: the generator's seed.
    """
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(low, dtype=float), np.asarray(high, dtype=float)

    def policy(obs: np.ndarray) -> np.ndarray:
        return rng.uniform(lo, hi, size=(np.shape(obs)[0], 2))
    return policy


class StraightToGoal:
    """
    The heuristic baseline: turn toward the goal, drive when facing it; the scan is ignored.

    Reads the goal part of an observation (:mod:`.observation`: distance / goal_scale, cos and
    sin of the bearing) after ``beams`` scan values.

    :param observation: the observation's configuration.
    :param speed: the forward speed when facing the goal, m/s.
    :param turn_gain: omega = gain * bearing, clipped to ``max_turn``.
    :param max_turn: the largest turn rate, rad/s.
    """

    def __init__(self, observation: ObservationConfig, speed: float = 0.5,
                 turn_gain: float = 2.0, max_turn: float = 1.5) -> None:
        """Keep the gains."""
        self.observation = observation
        self.speed = float(speed)
        self.turn_gain = float(turn_gain)
        self.max_turn = float(max_turn)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Return the ``(N, 2)`` commands of ``(N, D)`` observations."""
        k = int(self.observation.beams)
        bearing = np.arctan2(obs[:, k + 2], obs[:, k + 1])
        omega = np.clip(self.turn_gain * bearing, -self.max_turn, self.max_turn)
        v = self.speed * np.clip(np.cos(bearing), 0.0, 1.0) ** 2
        return np.stack([v, omega], axis=-1)
