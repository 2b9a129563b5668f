"""
ROS helpers shared by every node of the package.

Parameters come from :class:`diffdrive_ros.params.spec.ParamSpec` records, declared once in
:mod:`diffdrive_ros.params`. :class:`SpecNode` turns each spec into a ``ParameterDescriptor``
(description, ``FloatingPointRange``/``IntegerRange``, ``read_only``, the allowed values in
``additional_constraints``), validates each change once with :meth:`ParamSpec.validate` and the
node's cross checks (before rclpy's own descriptor checks, so a refusal carries the spec's
reason) and applies accepted changes in the post-set callback, the pattern of ros2/demos
``set_parameters_callback.py``. A bad override at start-up raises
:class:`~diffdrive_ros.params.spec.ParameterError`; :func:`run_node` turns it into one line on
stderr and exit code 2. At run time the same value is refused through the
``SetParametersResult`` with the same text.

Writing into messages (stamps, yaw), frame ids, covariances and CDR encoding live in the
ROS-free :mod:`diffdrive_ros.messages`, which ``replay`` shares.
"""

import math
import signal
import sys
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple, Union

from diffdrive_ros.core.text import peer_text
from diffdrive_ros.messages.frames import robot_name
from diffdrive_ros.nodes.console import EarlySignals
from diffdrive_ros.nodes.entities import drop_event_handlers
from diffdrive_ros.nodes.executor import TickExecutor
from diffdrive_ros.params.files import check_params_args
from diffdrive_ros.params.spec import format_value, ParameterError, ParamSpec, spec_map
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.exceptions import NameValidationException
from rclpy.executors import ExternalShutdownException
from rclpy.expand_topic_name import expand_topic_name
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.validate_full_topic_name import validate_full_topic_name
from rclpy.validate_namespace import validate_namespace

#: Reliable, keep-last 10: the QoS of every topic of the package's nodes.
RELIABLE_10 = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE)

#: QoS of ``/tf``: tf2_ros's TransformBroadcaster default (``QoSProfile(depth=100)``, the
#: DynamicBroadcasterQoS), which its listeners' DynamicListenerQoS matches.
TF_QOS = QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST,
                    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

_INT64_MIN = -2 ** 63
_INT64_MAX = 2 ** 63 - 1


def make_descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """
    Build the ``ParameterDescriptor`` of one spec.

    Numbers get a ``FloatingPointRange`` or ``IntegerRange`` when the spec has a bound and does
    not allow NaN (a range would refuse the NaN that means "unset"). Every descriptor carries
    the allowed values in words in ``additional_constraints``.

    :param spec: the parameter spec.
    :returns: the descriptor (its type follows from the default value when declared, or
        from the spec for an empty list default).
    """
    descriptor = ParameterDescriptor(
        name=spec.name,
        description=spec.description + (f' [{spec.unit}]' if spec.unit else ''),
        additional_constraints=spec.range_text(),
        read_only=spec.read_only,
        # An empty list has no ROS type to infer (rclpy would take it for a byte array): the
        # spec types and checks the value instead.
        dynamic_typing=isinstance(spec.default, list) and not spec.default,
    )
    bounded = spec.low is not None or spec.high is not None
    if bounded and spec.kind == 'float' and not spec.allow_nan:
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=-math.inf if spec.low is None else float(spec.low),
            to_value=math.inf if spec.high is None else float(spec.high),
            step=0.0)]
    elif bounded and spec.kind == 'int':
        descriptor.integer_range = [IntegerRange(
            from_value=_INT64_MIN if spec.low is None else int(spec.low),
            to_value=_INT64_MAX if spec.high is None else int(spec.high),
            step=0)]
    return descriptor


#: The names every robot of ``base_node`` and ``fleet_node`` has in its namespace.
ROBOT_TOPICS = ('cmd_vel', 'odom', 'joint_states', 'ground_truth', 'reset_odometry', 'tf',
                'tf_static', 'scan', 'initialpose')


def check_robot_names(node: Node, robots: Sequence[str], names: Sequence[str] = ROBOT_TOPICS,
                      parameter: str = 'robots') -> None:
    """
    Refuse a robot name that would give a topic or namespace name ROS refuses.

    Each ``<robot>/<name>`` is expanded in the node's namespace and checked as rcl checks it
    when the entity is created, with rclpy's own ``expand_topic_name``,
    ``validate_full_topic_name`` and ``validate_namespace`` (rclpy/rclpy/expand_topic_name.py,
    validate_full_topic_name.py, validate_namespace.py), so a name that is too long once
    expanded (a 250-character robot) is one line naming the parameter, not a traceback.

    :param node: the node (its name and namespace).
    :param robots: the robot names relative to the node's namespace (``''``: the node's own).
    :param names: the relative topic and service names each robot has.
    :param parameter: the parameter the names come from.
    :raises ParameterError: naming the robot, the expanded name and rcl's reason.
    """
    namespace = node.get_namespace()
    for robot in robots:
        full = namespace.rstrip('/') + '/' + robot if robot else namespace
        try:
            validate_namespace(full)
            for name in names:
                full = expand_topic_name(robot_name(robot, name), node.get_name(), namespace)
                validate_full_topic_name(full)
        except (NameValidationException, ValueError) as err:
            reason = str(err.args[0] if err.args else err).splitlines()[0].rstrip(':')
            # both ends: under a long namespace the robot's part is at the end
            shown = peer_text(full, None) if len(full) <= 120 else \
                f'{peer_text(full[:40], None)}...{peer_text(full[-70:], None)}'
            raise ParameterError(parameter, robot or namespace,
                                 f"gives the name '{shown}', which ROS refuses ({reason})"
                                 ) from None


def _ros_type_of(value: Any) -> Parameter.Type:
    return Parameter.Type.from_parameter_value(value)


class SpecNode(Node):
    """
    A ``Node`` whose parameters are declared from a sequence of :class:`ParamSpec`.

    After construction :attr:`params` maps every spec name to its typed, validated value.
    Subclasses override :meth:`check_parameters` for checks across parameters and
    :meth:`on_parameters_changed` to apply accepted run-time changes.

    Values of a compatible type are converted as :meth:`ParamSpec.coerce` does (an integer for a
    float parameter, ``[0, 0, 0]`` for a float list), both in overrides and at run time, so
    ``-p wheel_radius:=1`` works like ``wheel_radius: 1.0``.
    """

    def __init__(self, node_name: str, specs: Sequence[ParamSpec], **kwargs: Any) -> None:
        """
        Create the node and declare its parameters.

        :param node_name: the node's name.
        :param specs: the parameter specs to declare.
        :param kwargs: passed to ``rclpy.node.Node`` (``context``, ``namespace``,
            ``parameter_overrides``, ``cli_args``...).
        :raises ParameterError: if an override is invalid; the node is destroyed first.
        """
        super().__init__(node_name, **kwargs)
        for pub in self.publishers:  # rclpy's own /parameter_events: no event handlers
            drop_event_handlers(self, pub)
        self._specs: Dict[str, ParamSpec] = spec_map(specs)
        self.params: Dict[str, Any] = {}
        self._declaring = True
        self._probing = False
        self._validated: Optional[List[Parameter]] = None
        self._setting: frozenset = frozenset()  # the names of the change being checked
        self._set_at_run_time: set = set()  # the names of every change accepted since
        self.add_on_set_parameters_callback(self._on_set_parameters)
        try:
            for spec in specs:
                self.params[spec.name] = self._declare(spec)
            self.check_parameters(dict(self.params))
        except ParameterError:
            self.destroy_node()
            raise
        self._declaring = False
        self.add_post_set_parameters_callback(self._post_set_parameters)
        unknown = self.unknown_overrides()
        if unknown:
            self.get_logger().warning(
                'ignoring parameters this node does not have (a typo?): ' + ', '.join(unknown))

    def unknown_overrides(self) -> List[str]:
        """
        Return the names given by ``--params-file``/``-p`` that this node does not declare.

        rclpy drops them silently; the node warns once at start so a misspelt name is seen.
        Names rclpy itself uses (``use_sim_time``, ``qos_overrides.*``...) are not counted.
        """
        given = getattr(self, '_parameter_overrides', None) or {}
        return sorted(name for name in given
                      if not self.has_parameter(name) and not name.startswith('qos_overrides.'))

    def given(self, name: str, values: Mapping[str, Any]) -> bool:
        """
        Return True if parameter ``name`` was given: overridden, set, or not its default.

        Overridden at start, set at run time (in the change being checked, or accepted
        before), or a value other than its default.

        :param name: a spec name.
        :param values: the candidate values (those of :meth:`check_parameters`).
        """
        # rclpy (Jazzy) keeps the overrides in Node._parameter_overrides and offers no public
        # accessor (rclpy/node.py, Node.__init__); unknown_overrides reads them the same way.
        overrides = getattr(self, '_parameter_overrides', None) or {}
        return (name in overrides or name in self._setting or name in self._set_at_run_time
                or values[name] != self._specs[name].default)

    # -- hooks for subclasses ------------------------------------------------------------------

    def check_parameters(self, values: Mapping[str, Any]) -> None:
        """
        Check a complete candidate set of parameter values; override for cross checks.

        :param values: every spec name to its typed value, with the proposed changes applied.
        :raises ParameterError: if the combination is not allowed.
        """

    def on_parameters_changed(self, changed: Mapping[str, Any]) -> None:
        """
        Apply accepted changes; called after :attr:`params` is updated. Override it.

        :param changed: the changed spec names and their typed values.
        """

    # -- declaration ---------------------------------------------------------------------------

    def _declare(self, spec: ParamSpec) -> Any:
        default = list(spec.default) if isinstance(spec.default, list) else spec.default
        try:
            return self._typed(spec, self.declare_parameter(
                spec.name, default, make_descriptor(spec)).value)
        except (InvalidParameterTypeException, InvalidParameterValueException) as err:
            raw = self._probe_override(spec, default)
            if raw is None and isinstance(default, list):
                # rcl reads an empty YAML list ([]) as no value: it has no element type.
                raw = spec.validate([])  # a list of fixed length is refused here
                if raw == default:
                    return self._typed(spec, self.declare_parameter(
                        spec.name, default, make_descriptor(spec), ignore_override=True).value)
                raise ParameterError(spec.name, raw, 'is an empty list: give at least one value '
                                     f'(the default is {format_value(spec.default)})')
            typed = spec.validate(raw)  # raises ParameterError naming name, value and range
            if _ros_type_of(typed) != _ros_type_of(default):
                raise ParameterError(spec.name, raw, f'must be of type {spec.kind}') from None
            if isinstance(err, InvalidParameterValueException):
                # The spec accepts what rclpy refused: report rclpy's reason, one line.
                raise ParameterError(spec.name, raw, str(err)) from None
            # A compatible type (1 for 1.0): declare the converted value.
            return self._typed(spec, self.declare_parameter(
                spec.name, typed, make_descriptor(spec), ignore_override=True).value)

    def _probe_override(self, spec: ParamSpec, default: Any) -> Any:
        """Read the raw override that was refused, through a declaration that accepts anything."""
        self._probing = True
        try:
            value = self.declare_parameter(
                spec.name, default, ParameterDescriptor(dynamic_typing=True)).value
            self.undeclare_parameter(spec.name)
        finally:
            self._probing = False
        return list(value) if isinstance(value, (list, tuple)) or hasattr(value, 'typecode') \
            else value

    @staticmethod
    def _typed(spec: ParamSpec, value: Any) -> Any:
        return spec.coerce(value)

    # -- run-time changes ----------------------------------------------------------------------
    #
    # A change is validated once: set_parameters_atomically (which set_parameters and the
    # ~/set_parameters services call) validates it against the specs and the cross checks
    # before rclpy's own descriptor checks, so a refusal carries the spec's reason; the on-set
    # callback then accepts that very list without validating it again. Declarations (the
    # overrides at start) reach the on-set callback directly and are validated there.

    def _prepare(self, parameters: List[Parameter]) -> Tuple[List[Parameter], Optional[str]]:
        """Convert compatible types and validate against the specs; return (params, refusal)."""
        prepared = []
        candidate = dict(self.params)
        for param in parameters:
            spec = self._specs.get(param.name)
            if spec is None or param.type_ == Parameter.Type.NOT_SET or spec.read_only:
                prepared.append(param)  # rclpy refuses these with its own reason
                continue
            try:
                typed = spec.validate(param.value)
            except ParameterError as err:
                return parameters, str(err)
            candidate[param.name] = typed
            if _ros_type_of(typed) == _ros_type_of(spec.default):
                param = Parameter(param.name, value=typed)
            prepared.append(param)
        self._setting = frozenset(param.name for param in parameters)
        try:
            self.check_parameters(candidate)
        except ParameterError as err:
            return parameters, str(err)
        finally:
            self._setting = frozenset()
        return prepared, None

    def set_parameters(self, parameter_list: List[Parameter]) -> List[SetParametersResult]:
        """
        Set parameters one by one, refusing invalid values with the spec's reason.

        :param parameter_list: the parameters to set.
        :returns: one result per parameter.
        """
        results = []
        for param in parameter_list:
            results.append(self.set_parameters_atomically([param]))
        return results

    def set_parameters_atomically(self, parameter_list: List[Parameter]) -> SetParametersResult:
        """
        Set parameters all at once, refusing invalid values with the spec's reason.

        The ``~/set_parameters`` services call this, so ``ros2 param set`` sees the reason.

        :param parameter_list: the parameters to set.
        :returns: the aggregate result.
        """
        prepared, refusal = self._prepare(list(parameter_list))
        if refusal is not None:
            return SetParametersResult(successful=False, reason=refusal)
        self._validated = prepared
        try:
            return super().set_parameters_atomically(prepared)
        finally:
            self._validated = None

    def _on_set_parameters(self, parameters: List[Parameter]) -> SetParametersResult:
        """Validate declarations with the specs (on-set callback); nothing is applied here."""
        if self._probing or parameters is self._validated:
            return SetParametersResult(successful=True)  # validated by _prepare already
        candidate = dict(self.params)
        for param in parameters:
            spec = self._specs.get(param.name)
            if spec is None:
                continue
            try:
                candidate[param.name] = spec.validate(param.value)
            except ParameterError as err:
                return SetParametersResult(successful=False, reason=str(err))
        if not self._declaring:
            try:
                self.check_parameters(candidate)
            except ParameterError as err:
                return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

    def _post_set_parameters(self, parameters: List[Parameter]) -> None:
        """Store accepted values and hand them to :meth:`on_parameters_changed`."""
        changed = {}
        for param in parameters:
            spec = self._specs.get(param.name)
            if spec is not None:
                changed[param.name] = self._typed(spec, param.value)
        if changed:
            self._set_at_run_time.update(changed)
            self.params.update(changed)
            self.on_parameters_changed(changed)


# -- main() ------------------------------------------------------------------------------------

class ClientNode(SpecNode):
    """
    A node that drives robots through a hidden I/O node: ``wander_node`` and ``policy_node``.

    Its raw subscriptions and writers live on ``_<name>_io``, a node that is never spun (its
    takes are drained at each tick), so the spun node's wait set holds its timer alone. The
    subclass keeps its problem reports and says them in :meth:`_report`.
    """

    def _open_io(self) -> Node:
        """Create the hidden I/O node in this node's namespace; it is destroyed with this one."""
        name = f'_{self.get_name()}_io'
        self._io: Optional[Node] = Node(
            name, namespace=self.get_namespace(), context=self.context,
            cli_args=['--ros-args', '-r', f'__node:={name}'], start_parameter_services=False,
            enable_rosout=False)
        return self._io

    def robots_text(self, robots: Sequence[str]) -> str:
        """Return the ready line's robots: ``3 robots (r1..r3)``, ``1 robot (/ns)``."""
        n = len(robots)
        first = robots[0] or self.get_namespace()
        return f'{n} robot{"s" if n > 1 else ""} ({first}{".." + robots[-1] if n > 1 else ""})'

    def _report(self, flush: bool = False) -> None:
        """Log the problem reports that are due (all that are noted if ``flush``)."""

    def destroy_node(self) -> None:
        """Log the pending problem reports; destroy the hidden I/O node with this one."""
        self._report(flush=True)
        io = getattr(self, '_io', None)
        if io is not None:
            io.destroy_node()
            self._io = None
        super().destroy_node()


def run_node(node_factory: Callable[[], Union[Node, Sequence[Node]]],
             args: Optional[List[str]] = None, prog: Optional[str] = None,
             restore_signals: bool = True) -> int:
    """
    Run one node (or several, in one executor) until SIGINT/SIGTERM; return the exit code.

    The executor is :class:`~diffdrive_ros.nodes.executor.TickExecutor`, rclpy's
    ``SingleThreadedExecutor`` without its per-wake rebuild of the wait set.

    The Jazzy ``main()`` shape; a factory returning a list of nodes hosts them all alike.

    ``rclpy.init(args)``, create the executor and the node, spin; ``KeyboardInterrupt`` and
    ``ExternalShutdownException`` end the spin quietly; ``finally`` destroys the node and calls
    ``rclpy.try_shutdown()``. A :class:`ParameterError` while the node is created (a bad
    override) or a ROS argument error is written to stderr as one line; the code is then 2.

    SIGINT and SIGTERM are Python handlers that only note the signal (rclpy's own handlers are
    not installed: ``SignalHandlerOptions.NO``), so no ``KeyboardInterrupt`` lands in the middle
    of a callback or a finaliser, and the context is never shut down under a running callback:
    the spin looks at the noted signals between callbacks (at least every
    :data:`SIGNAL_POLL_S`), so the tick in progress completes and no further one starts, even
    when the timer is overdue all the time (an overloaded fleet); then the nodes are destroyed
    and the context shut down. A signal during start-up ends the start-up once the node is
    built (code 0); one while the modules load is noted by the console script
    (:mod:`diffdrive_ros.nodes.console`) and taken over here,
    code 0 too. Each ``--params-file`` is read first
    (:func:`diffdrive_ros.params.files.check_params_args`): a file rcl could not parse is one
    line naming it, code 2. The previous handlers are restored on return, unless
    ``restore_signals`` is False (the process is about to exit: a late signal is then only
    noted, see :func:`main_exit`).

    :param node_factory: builds the node, or a list of nodes (called after ``rclpy.init``).
    :param args: command line arguments (``sys.argv`` when None).
    :param prog: the program name for error lines (the basename of ``argv[0]`` when None).
    :returns: 0 on a clean shutdown, 2 on a bad parameter or argument.
    """
    argv = sys.argv if args is None else args
    name = prog or (argv[0].rsplit('/', 1)[-1] if argv else 'node')
    received: List[int] = []
    previous = {sig: signal.signal(sig, lambda signum, _: received.append(signum))
                for sig in _SHUTDOWN_SIGNALS}
    for handler in previous.values():  # noted while the modules loaded: stop at once
        if isinstance(handler, EarlySignals):
            received.extend(handler.noted)
            handler.noted.clear()
    nodes: List[Node] = []
    try:
        try:
            check_params_args(argv)  # one line naming a file rcl could not parse
            rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
        except ParameterError as err:
            sys.stderr.write(f'{name}: {err}\n')
            return 2
        except RuntimeError as err:  # rcl's argument parser (RCLError), e.g. a missing file
            sys.stderr.write(f'{name}: {_one_line(err)}\n')
            return 2
        executor = None
        try:
            if not received:  # a signal during rclpy.init: stop now
                executor = TickExecutor()  # rclpy's, without its per-wake rebuild
                built = node_factory()
                nodes = [built] if isinstance(built, Node) else list(built)
            if not received:
                for node in nodes:
                    executor.add_node(node)
                while not received:  # between callbacks only: a tick is never cut short
                    executor.spin_once(timeout_sec=SIGNAL_POLL_S)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except ParameterError as err:
            sys.stderr.write(f'{name}: {err}\n')
            return 2
        except NameValidationException as err:  # e.g. a namespace too long for the services
            sys.stderr.write(f'{name}: {_one_line(err)}\n')
            return 2
        except RuntimeError:
            if rclpy.ok():
                raise
            # The context was shut down under us (by another handler): a clean stop.
        finally:
            if executor is not None:
                executor.shutdown()
            for node in nodes:
                node.destroy_node()
            _try_shutdown()
        return 0
    finally:
        if restore_signals:
            for sig, handler in previous.items():
                signal.signal(sig, handler)


_SHUTDOWN_SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: The longest wait of the spin before it looks at the noted signals again, s.
SIGNAL_POLL_S = 0.1


def _try_shutdown() -> None:
    try:
        rclpy.try_shutdown()
    except RuntimeError:  # the signal handler's shutdown raced ours: already shut down
        if rclpy.ok():
            raise


def _one_line(err: BaseException) -> str:
    text = ' '.join(str(err).split())
    return text or type(err).__name__


def main_exit(node_factory: Callable[[], Node], args: Optional[List[str]] = None,
              prog: Optional[str] = None) -> None:
    """
    Run :func:`run_node` and exit the process with its code (the console scripts' ``main``).

    :func:`run_node`'s handlers stay in place when it returns, and the stop signals are then
    ignored while the interpreter tears down (which would reset a Python handler to the
    default), so a second Ctrl-C during shutdown, or a supervisor's repeated signal, never
    turns a clean stop into a ``KeyboardInterrupt`` or a death by signal (code -2). A
    supervisor that must stop a hung exit still has SIGKILL.

    :param node_factory: builds the node (or a list of nodes).
    :param args: command line arguments (``sys.argv`` when None).
    :param prog: the program name for error lines (the basename of ``argv[0]`` when None).
    """
    code = run_node(node_factory, args, prog=prog, restore_signals=False)
    for sig in _SHUTDOWN_SIGNALS:  # the interpreter's teardown would reset a handler to default
        signal.signal(sig, signal.SIG_IGN)
    sys.exit(code)
