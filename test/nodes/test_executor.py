"""Tests of diffdrive_ros.nodes.executor: TickExecutor runs what rclpy's executor runs."""

import signal
import subprocess
import sys

from diffdrive_ros.nodes.executor import TickExecutor
from helpers import ros_env, signalled_exit, spin_until
import pytest
import rclpy
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from std_msgs.msg import String
from std_srvs.srv import Trigger


@pytest.fixture
def tick(context: object) -> object:
    """Give the test a TickExecutor on its private context."""
    ex = TickExecutor(context=context)
    try:
        yield ex
    finally:
        ex.shutdown()


@pytest.fixture
def node(context: object, tick: TickExecutor) -> object:
    """Give the test a node spun by ``tick``."""
    made = rclpy.create_node('tick_test', context=context)
    tick.add_node(made)
    try:
        yield made
    finally:
        made.destroy_node()


@pytest.mark.ros
def test_runs_a_timer(tick: TickExecutor, node: object) -> None:
    """A timer's callback runs again and again."""
    calls = []
    node.create_timer(0.001, lambda: calls.append(1))
    assert spin_until(tick, lambda: len(calls) >= 5)


@pytest.mark.ros
def test_runs_typed_raw_and_info_subscriptions(tick: TickExecutor, node: object) -> None:
    """Typed, raw and MessageInfo subscriptions each get what rclpy would give them."""
    typed, raw, info = [], [], []
    node.create_subscription(String, 'chat', typed.append, 10)
    node.create_subscription(String, 'chat', raw.append, 10, raw=True)
    node.create_subscription(String, 'chat', lambda msg, meta: info.append((msg, meta)), 10)
    pub = node.create_publisher(String, 'chat', 10)
    assert spin_until(tick, lambda: pub.get_subscription_count() == 3)
    pub.publish(String(data='hello'))
    assert spin_until(tick, lambda: typed and raw and info)
    assert typed[0].data == 'hello'
    assert isinstance(raw[0], bytes)
    assert deserialize_message(raw[0], String).data == 'hello'
    msg, meta = info[0]
    assert msg.data == 'hello'
    assert isinstance(meta, dict) and 'source_timestamp' in meta


@pytest.mark.ros
def test_serves_a_client_of_another_executor(context: object, tick: TickExecutor,
                                             node: object, executor: object) -> None:
    """A service spun by TickExecutor answers a client spun by rclpy's executor, and back."""
    node.create_service(Trigger, 'poke',
                        lambda req, resp: setattr(resp, 'message', 'poked') or resp)
    other = rclpy.create_node('tick_client', context=context)
    executor.add_node(other)
    try:
        client = other.create_client(Trigger, '/poke')
        assert spin_until(tick, lambda: client.service_is_ready())
        future = client.call_async(Trigger.Request())
        for _ in range(500):  # a hang guard
            if future.done():
                break
            tick.spin_once(timeout_sec=0.01)
            executor.spin_once(timeout_sec=0.01)
        assert future.result().message == 'poked'
        # and a client on TickExecutor's node: its future is completed by TickExecutor
        other.create_service(Trigger, 'echo',
                             lambda req, resp: setattr(resp, 'message', 'echoed') or resp)
        mine = node.create_client(Trigger, '/echo')
        assert spin_until(tick, lambda: mine.service_is_ready())
        answer = mine.call_async(Trigger.Request())
        for _ in range(500):
            if answer.done():
                break
            executor.spin_once(timeout_sec=0.01)
            tick.spin_once(timeout_sec=0.01)
        assert answer.result().message == 'echoed'
    finally:
        other.destroy_node()


@pytest.mark.ros
def test_parameter_services_answer_a_parameter_client(
        context: object, tick: TickExecutor, node: object) -> None:
    """The parameter services of rclpy, served by TickExecutor, set and get for a client."""
    node.declare_parameter('gain', 1.0)
    other = rclpy.create_node('tick_params', context=context)
    tick.add_node(other)
    try:
        client = AsyncParameterClient(other, 'tick_test')
        assert spin_until(tick, lambda: client.services_are_ready())
        done = client.set_parameters([Parameter('gain', value=2.5)])
        assert spin_until(tick, done.done)
        assert done.result().results[0].successful
        got = client.get_parameters(['gain'])
        assert spin_until(tick, got.done)
        assert got.result().values[0].double_value == 2.5
        assert node.get_parameter('gain').value == 2.5
        # rclpy's own helper, which spins until its future completes
        assert tick.spin_until_future_complete(client.get_parameters(['gain']), 10.0) is None
    finally:
        other.destroy_node()


@pytest.mark.ros
def test_runs_a_guard_condition(tick: TickExecutor, node: object) -> None:
    """A triggered guard condition's callback runs once per trigger."""
    calls = []
    guard = node.create_guard_condition(lambda: calls.append(1))
    spin_until(tick, lambda: False, timeout=0.05)  # the new guard is in the wait set
    guard.trigger()
    assert spin_until(tick, lambda: calls)
    spin_until(tick, lambda: False, timeout=0.1)
    assert calls == [1]


@pytest.mark.ros
def test_runs_a_qos_event_handler(tick: TickExecutor, node: object) -> None:
    """An incompatible-QoS event reaches the subscription's event callback."""
    events = []
    node.create_subscription(
        String, 'qos', lambda _: None,
        QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE),
        event_callbacks=SubscriptionEventCallbacks(incompatible_qos=events.append))
    node.create_publisher(String, 'qos',
                          QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    assert spin_until(tick, lambda: events)
    assert events[0].total_count >= 1


@pytest.mark.ros
def test_runs_an_async_callback(tick: TickExecutor, node: object) -> None:
    """A coroutine callback that awaits a future runs on as a task and ends."""
    future = rclpy.task.Future()
    steps = []

    async def waits() -> None:
        steps.append('start')
        steps.append(await future)

    node.create_timer(0.001, waits)
    assert spin_until(tick, lambda: steps)
    future.set_result('done')
    assert spin_until(tick, lambda: 'done' in steps)


@pytest.mark.ros
def test_entities_made_and_destroyed_while_spinning(tick: TickExecutor, node: object) -> None:
    """A timer made by a callback runs; one destroyed by a callback runs no more."""
    made, late = [], []

    def create() -> None:
        if not made:
            made.append(node.create_timer(0.001, lambda: late.append(1)))

    first = node.create_timer(0.001, create)
    assert spin_until(tick, lambda: len(late) >= 3)
    node.destroy_timer(first)
    node.destroy_timer(made[0])
    spin_until(tick, lambda: False, timeout=0.05)  # the rebuild drops them
    count = len(late)
    spin_until(tick, lambda: False, timeout=0.1)
    assert len(late) == count


@pytest.mark.ros
def test_a_callback_exception_propagates(tick: TickExecutor, node: object) -> None:
    """An exception in a callback comes out of spin_once, as from rclpy's executor."""
    def fail() -> None:
        raise ValueError('from the callback')

    node.create_timer(0.001, fail)
    with pytest.raises(ValueError, match='from the callback'):
        spin_until(tick, lambda: False, timeout=5.0)


@pytest.mark.ros
def test_nothing_is_rebuilt_while_nothing_changes(tick: TickExecutor, node: object) -> None:
    """Wakes reuse the entity lists; a new entity, a new node rebuild them once."""
    calls = []
    node.create_timer(0.001, lambda: calls.append(1))
    assert spin_until(tick, lambda: calls)
    before = tick.rebuilds
    assert spin_until(tick, lambda: len(calls) >= 50)
    assert tick.rebuilds == before
    node.create_timer(10.0, lambda: None)
    assert spin_until(tick, lambda: len(calls) >= 60)
    assert tick.rebuilds == before + 1


@pytest.mark.ros
def test_shutdown_ends_spin(context: object, tick: TickExecutor, node: object) -> None:
    """Executor shutdown, then context shutdown, end the spin."""
    node.create_timer(0.001, tick.shutdown)
    tick.spin()  # returns once shut down from the callback
    ex = TickExecutor(context=context)
    ex.add_node(node)
    node.create_timer(0.001, lambda: rclpy.try_shutdown(context=context))
    with pytest.raises(rclpy.executors.ExternalShutdownException):
        for _ in range(1000):  # a hang guard
            ex.spin_once(timeout_sec=0.01)
    ex.shutdown()


NODE_SCRIPT = """
import sys
from diffdrive_ros.nodes.common import main_exit
import rclpy

def build():
    node = rclpy.create_node('tick_main')
    node.create_timer(0.001, lambda: node.get_logger().info('tick_main spinning', once=True))
    return node

main_exit(build, sys.argv)
"""


@pytest.mark.ros
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_run_node_stops_on_a_signal(sig: int) -> None:
    """run_node, spinning a 1 kHz timer with TickExecutor, ends on a signal with code 0."""
    code, err = signalled_exit([sys.executable, '-c', NODE_SCRIPT], 'tick_main spinning', sig,
                               timeout=5)
    assert code == 0, err
    assert 'Traceback' not in err


SHUTDOWN_SCRIPT = """
import threading
from diffdrive_ros.nodes.executor import TickExecutor
import rclpy
from std_msgs.msg import String

rclpy.init()
for k in range(5):
    node = rclpy.create_node(f'tick_shutdown_{k}')
    ex = TickExecutor()
    ex.add_node(node)
    subs = [node.create_subscription(String, f'chat{j}', lambda _: None, 10) for j in range(20)]
    spinning = threading.Event()
    guard = node.create_guard_condition(spinning.set)
    ex.spin_once(timeout_sec=0.0)  # the lists are gathered, the guard is in the wait set
    thread = threading.Thread(target=ex.spin)  # waits with no timeout
    thread.start()
    guard.trigger()
    assert spinning.wait(10.0)
    for sub in subs:  # their handles are held by the wait in the other thread
        node.destroy_subscription(sub)
    ex.shutdown()
    thread.join()
    node.destroy_node()
rclpy.shutdown()
print('shut down cleanly')
"""


@pytest.mark.ros
def test_shutdown_from_another_thread_while_it_spins() -> None:
    """
    The usual rclpy pattern: spin in a thread, shut down from the main one, join.

    The held handles (of the destroyed subscriptions, the executor's own guard conditions) are
    released by the spinning thread once its wait has returned, never under the wait: that
    segfaulted or hung (a guard freed before it woke the wait) in most runs.
    """
    proc = subprocess.run([sys.executable, '-c', SHUTDOWN_SCRIPT], env=ros_env(),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert 'shut down cleanly' in proc.stdout
