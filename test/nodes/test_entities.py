"""nodes.entities: many per-robot entities, created and destroyed at a flat cost each."""

from pathlib import Path
from typing import Any

from diffdrive_ros.nodes.common import RELIABLE_10
from diffdrive_ros.nodes.entities import (
    create_publishers, create_subscriptions, destroy_entities, ignore_local_endpoints, IoNodes,
    participant_args, PROFILE_VARIABLES)
from geometry_msgs.msg import Twist
from helpers import spin_until
from nav_msgs.msg import Odometry
import pytest
import rclpy
from rclpy.serialization import serialize_message
from std_srvs.srv import Trigger


def test_the_profile_is_set_unless_one_is_named_already() -> None:
    """An empty environment gets the profile file; a profile of the user's own is kept."""
    env: dict = {}
    assert ignore_local_endpoints(env)
    text = Path(env['FASTRTPS_DEFAULT_PROFILES_FILE']).read_text()
    assert '<name>fastdds.ignore_local_endpoints</name>' in text
    assert ignore_local_endpoints(env)  # already named: ours (inherited)
    for name in PROFILE_VARIABLES:
        mine = {name: '/etc/my_profile.xml'}
        assert ignore_local_endpoints(mine) is False
        assert mine == {name: '/etc/my_profile.xml'}


def test_the_profile_keeps_the_participants_of_one_process_apart() -> None:
    """The profile also filters out the other participants of the process (IoNodes' parts)."""
    env: dict = {}
    ignore_local_endpoints(env)
    text = Path(env['FASTRTPS_DEFAULT_PROFILES_FILE']).read_text()
    assert '<ignoreParticipantFlags>FILTER_SAME_PROCESS</ignoreParticipantFlags>' in text


def test_participant_args_keep_the_remaps_and_the_enclave_only() -> None:
    """The hidden participants get the remaps (and enclave), never parameters or log options."""
    argv = ['fleet_node', '--ros-args', '--params-file', 'f.yaml', '-r', '__ns:=/site',
            '-p', 'robots:=[a]', '--remap', '/tf:=/fleet_tf', '--log-level', 'debug',
            '-e', '/enclave', '--', 'other', '--ros-args', '-r', 'a/odom:=a/odometry']
    assert participant_args(argv) == [
        'fleet_node', '--ros-args', '-r', '__ns:=/site', '--remap', '/tf:=/fleet_tf',
        '-e', '/enclave', '-r', 'a/odom:=a/odometry']
    assert participant_args(['fleet_node', 'x']) == ['fleet_node']
    assert participant_args(['fleet_node', '-r', 'not:=ros']) == ['fleet_node']


@pytest.mark.ros
def test_raw_subscriptions_take_and_destroy_leaves_nothing(context: Any) -> None:
    """Records are taken raw by hand; destroy_entities removes every entity, its own too."""
    io = rclpy.create_node('entities_io', namespace='/site', context=context,
                           start_parameter_services=False)
    other = rclpy.create_node('entities_other', context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(other)
    try:
        subs = create_subscriptions(io, Twist, ['r0/cmd_vel', 'r1/cmd_vel'], RELIABLE_10)
        pubs = create_publishers(io, Odometry, ['r0/odom', 'r1/odom'], RELIABLE_10)
        io.create_service(Trigger, 'r0/reset_odometry', lambda _, response: response)
        assert [s.topic_name for s in subs] == ['/site/r0/cmd_vel', '/site/r1/cmd_vel']
        assert [p.topic_name for p in pubs] == ['/site/r0/odom', '/site/r1/odom']
        assert all(not p.event_handlers for p in pubs + subs)
        sender = other.create_publisher(Twist, '/site/r1/cmd_vel', RELIABLE_10)
        assert spin_until(executor, lambda: sender.get_subscription_count() > 0)
        command = Twist()
        command.linear.x = 0.5
        sender.publish(command)
        got = []
        assert spin_until(executor, lambda: got.append(
            subs[1].handle.take_message(subs[1].msg_type, True)) or got[-1] is not None)
        assert got[-1][0] == serialize_message(command)
        destroy_entities(io)
        assert not [*io.subscriptions, *io.publishers, *io.services]
    finally:
        io.destroy_node()
        other.destroy_node()
        executor.shutdown()


@pytest.mark.ros
def test_destroy_entities_after_the_context_was_shut_down() -> None:
    """An external shutdown first (ExternalShutdownException in run_node): still no error."""
    own = rclpy.Context()
    rclpy.init(context=own)
    io = rclpy.create_node('entities_late', context=own, start_parameter_services=False)
    create_subscriptions(io, Twist, ['r0/cmd_vel'], RELIABLE_10)
    create_publishers(io, Odometry, ['r0/odom'], RELIABLE_10)
    io.create_service(Trigger, 'r0/reset_odometry', lambda _, response: response)
    rclpy.try_shutdown(context=own)
    destroy_entities(io)  # made a subscription on the dead context: RCLError
    assert not [*io.subscriptions, *io.publishers, *io.services]
    io.destroy_node()


@pytest.mark.ros
def test_io_nodes_keep_each_kind_of_each_part_on_a_participant_of_its_own(context: Any) -> None:
    """
    Five robots in parts of two: three writers' nodes, three readers', no services'.

    Fleets of up to SHARED_UP_TO robots keep one node on the context, as before.
    """
    small = IoNodes('small', '/', 5, context, ['prog'])  # up to SHARED_UP_TO robots
    assert [node.get_name() for node in small.nodes] == ['_small_io']
    assert small.of(4, 'readers') is small.of(0) and small.of(0).context is context
    small.destroy()
    io = IoNodes('fleet', '/site', 5, context, ['prog'], per_participant=2,
                 kinds=('writers', 'readers'), shared_up_to=0)
    try:
        assert [node.get_name() for node in io.nodes] == [
            '_fleet_out', '_fleet_out_1', '_fleet_out_2',
            '_fleet_in', '_fleet_in_1', '_fleet_in_2']
        assert [io.of(i).get_name() for i in range(5)] == [
            '_fleet_out', '_fleet_out', '_fleet_out_1', '_fleet_out_1', '_fleet_out_2']
        assert io.of(4, 'readers').get_name() == '_fleet_in_2'
        assert len({node.context for node in io.nodes} | {context}) == 7
        pub = create_publishers(io.of(4), Odometry, ['r4/odom'], RELIABLE_10)[0]
        assert pub.topic_name == '/site/r4/odom'
    finally:
        io.destroy()
    assert io.nodes == []
