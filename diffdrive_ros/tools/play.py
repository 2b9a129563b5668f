"""
``play BAG``: publish a bag's messages on their topics, for machines without ``ros2 bag``.

Messages are published as the serialized bytes stored in the bag (no deserialisation), at the
bag's pace scaled by ``--rate``, with the QoS the recorder saw offered (or reliable, volatile,
keep-last 10). ``--clock [HZ]`` publishes ``/clock`` from the bag time so nodes with
``use_sim_time`` follow the bag. Topics whose message type is not installed are skipped with a
warning, unless asked for with ``--topics`` (then it is an error).

Equivalent on a ROS machine: ``ros2 bag play BAG --rate R --loop --topics ... --remap a:=b
--clock HZ --start-offset S``.
"""

import sys
import time
from typing import Any, Dict, Iterable, Iterator, List, Optional, Tuple

from diffdrive_ros.bag.errors import UnknownMessageTypeError
from diffdrive_ros.bag.reader import BagMessage, BagReader, message_class
from diffdrive_ros.core.text import peer_text
from diffdrive_ros.tools.bag_cli import (
    ArgumentParser, bag_warnings, fail, parse_remaps, ros_node, run)

PROG = 'play'
DEFAULT_CLOCK_HZ = 40.0


def build_parser() -> ArgumentParser:
    """Return the command-line parser."""
    parser = ArgumentParser(prog=PROG, description='Publish the messages of a rosbag2 MCAP bag.')
    parser.add_argument('bag', help='bag directory or .mcap file')
    parser.add_argument('--rate', type=float, default=1.0, help='playback speed factor')
    parser.add_argument('--loop', action='store_true', help='play again and again')
    parser.add_argument('--topics', nargs='+', metavar='TOPIC', help='play only these topics')
    parser.add_argument('--remap', nargs='+', metavar='FROM:=TO', default=[],
                        help='publish topic FROM as TO')
    parser.add_argument('--clock', nargs='?', type=float, const=DEFAULT_CLOCK_HZ, default=None,
                        metavar='HZ', help=f'publish /clock at HZ (default {DEFAULT_CLOCK_HZ})')
    parser.add_argument('--start-offset', type=float, default=0.0, metavar='SEC',
                        help='start this many seconds into the bag')
    parser.add_argument('--delay', type=float, default=0.5, metavar='SEC',
                        help='wait before the first message, for subscribers to connect')
    parser.add_argument('--wait-for-subscribers', action='store_true',
                        help='before playing, wait until every topic has a subscriber')
    parser.add_argument('--default-qos', action='store_true',
                        help='ignore the recorded QoS, publish reliable depth 10')
    parser.add_argument('--dry-run', action='store_true',
                        help='read the bag as playing would, publish nothing, print what would '
                        'be played (and what is lost to damage)')
    return parser


def qos_from_profiles(profiles: List[dict]) -> object:
    """Return the rclpy QoS to offer for recorded profiles (reliable depth-10 default)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    qos = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    if not profiles:
        return qos
    # As rosbag2 does: all alike -> that profile; else the default.
    first = profiles[0]
    if any((p['reliability'], p['durability']) != (first['reliability'], first['durability'])
           for p in profiles):
        return qos
    if first['reliability'] == 'best_effort':
        qos.reliability = ReliabilityPolicy.BEST_EFFORT
    if first['durability'] == 'transient_local':
        qos.durability = DurabilityPolicy.TRANSIENT_LOCAL
    return qos


def main(argv: Optional[List[str]] = None) -> int:
    """Entry point of ``play``."""
    return run(PROG, _main, argv)


def _main(argv: Optional[List[str]]) -> int:
    args = build_parser().parse_args(argv)
    if not args.rate > 0.0:
        fail(PROG, f'--rate {args.rate}: must be > 0')
    if args.clock is not None and not args.clock > 0.0:
        fail(PROG, f'--clock {args.clock}: must be > 0')
    if args.start_offset < 0.0:
        fail(PROG, f'--start-offset {args.start_offset}: must be >= 0')
    remaps = parse_remaps(PROG, args.remap)
    with bag_warnings(PROG), BagReader(args.bag) as bag:
        chosen = choose_topics(bag, args.bag, args.topics)
        if args.dry_run:
            return _dry_run(bag, args, chosen)
        return _play(bag, args, chosen, remaps)


def choose_topics(bag: BagReader, name: str, topics: Optional[List[str]]) -> Dict[str, type]:
    """
    Return the topics to play and their message classes.

    Topics whose type is not installed are skipped with a warning, unless asked for.

    :param bag: the open bag.
    :param name: the bag as given on the command line, for messages.
    :param topics: the ``--topics`` asked for, or None for all.
    :raises UnknownMessageTypeError: if an asked-for topic's type is not installed.
    """
    if topics:
        missing = [t for t in topics if t not in bag.topics]
        if missing:
            fail(PROG, f"{name}: no topic {peer_text(', '.join(missing))} (topics: "
                       f"{peer_text(', '.join(sorted(bag.topics)) or 'none', 2000)})")
    chosen: Dict[str, type] = {}
    for topic in topics or sorted(bag.topics):
        cls = message_class(bag.topics[topic].type)
        if cls is None:
            if topics:
                raise UnknownMessageTypeError(
                    f"{name}: unknown message type '{peer_text(bag.topics[topic].type)}' on topic "
                    f"'{peer_text(topic)}' (not installed)")
            sys.stderr.write(f"{PROG}: warning: skipping '{peer_text(topic)}': message type "
                             f"'{peer_text(bag.topics[topic].type)}' is not installed\n")
            continue
        chosen[topic] = cls
    return chosen


def schedule(bag: BagReader, topics: List[str], start_ns: int, rate: float
             ) -> Iterator[Tuple[float, BagMessage]]:
    """
    Yield ``(due, message)`` for the messages to play in log-time order, ``due`` in s.

    A bag's file order need not be its time order (a writer may write one topic after
    another, and several files of a split bag may overlap), so the chosen topics' messages
    are read, then sorted by log time; messages with the same time keep their file order.
    This holds them in memory: play the topics you need (``--topics``) of a very large bag.

    :param start_ns: the bag time playing starts at; earlier messages are skipped.
    :param rate: the playback speed factor.
    """
    chosen = [msg for msg in bag.messages(topics) if msg.log_time_ns >= start_ns]
    chosen.sort(key=lambda msg: msg.log_time_ns)
    for msg in chosen:
        yield (msg.log_time_ns - start_ns) * 1e-9 / rate, msg


def _dry_run(bag: BagReader, args: Any, chosen: Dict[str, type]) -> int:
    start = bag.start_time_ns + int(args.start_offset * 1e9)
    count, last = 0, 0.0
    for due, _ in schedule(bag, list(chosen), start, args.rate):
        count += 1
        last = max(last, due)
    print(f'would play {count} messages on {len(chosen)} topics from {args.bag} over '
          f'{last:.1f} s at rate {args.rate:g}')
    report = bag.report()
    if report:
        sys.stderr.write(f'{PROG}: warning: {report}\n')
    return 0


def _play(bag: BagReader, args: object, chosen: Dict[str, type], remaps: Dict[str, str]) -> int:
    import rclpy

    with ros_node(PROG, 'play') as node:
        from rosgraph_msgs.msg import Clock
        pubs = {}
        for name, cls in chosen.items():
            qos = qos_from_profiles([] if args.default_qos else list(bag.topics[name].qos))
            pubs[name] = node.create_publisher(cls, remaps.get(name, name), qos)
        clock_pub = node.create_publisher(Clock, '/clock', 10) if args.clock else None
        total = sum(bag.topics[n].count for n in chosen)
        node.get_logger().info(
            f'playing {total} messages on {len(chosen)} topics from {args.bag}, '
            f'{bag.duration_ns * 1e-9:.1f} s at rate {args.rate}')
        if args.wait_for_subscribers:
            node.get_logger().info('waiting for a subscriber on every topic')
            while rclpy.ok() and not all(p.get_subscription_count() for p in pubs.values()):
                time.sleep(0.05)
        time.sleep(max(0.0, args.delay))
        start = bag.start_time_ns + int(args.start_offset * 1e9)
        while True:
            _play_once(bag, args, pubs, clock_pub, Clock, start)
            if not args.loop or not rclpy.ok():
                break
        _wait_for_acks(node, pubs.values())
        report = bag.report()
        if report:
            node.get_logger().warning(report)
    return 0


def _wait_for_acks(node: Any, publishers: Iterable[Any], timeout: float = 2.0) -> None:
    """
    Give reliable subscribers the last messages before the process exits.

    A publisher that exits right after its last ``publish`` can take unsent samples with it.

    :param node: the node, for the log.
    :param publishers: the topic publishers.
    :param timeout: how long to wait for each, s.
    """
    from rclpy.duration import Duration

    for pub in publishers:
        if not pub.wait_for_all_acked(Duration(seconds=timeout)):
            node.get_logger().warning(f'{pub.topic_name}: not every subscriber acknowledged '
                                      f'the last messages within {timeout:g} s')


def _play_once(bag: BagReader, args: object, pubs: dict, clock_pub: object, clock_type: type,
               start: int) -> None:
    from builtin_interfaces.msg import Time

    wall0 = time.monotonic()
    period = 1.0 / args.clock if args.clock else None
    next_clock = wall0

    end = bag.end_time_ns

    def bag_now(now: float) -> int:
        return min(end, start + int((now - wall0) * args.rate * 1e9))

    def publish_clock(t_ns: int) -> None:
        clock_pub.publish(clock_type(clock=Time(sec=t_ns // 1_000_000_000,
                                                nanosec=t_ns % 1_000_000_000)))

    if clock_pub is not None:
        publish_clock(start)
        next_clock += period
    for offset, msg in schedule(bag, list(pubs), start, args.rate):
        due = wall0 + offset
        while True:
            now = time.monotonic()
            if clock_pub is not None and now >= next_clock:
                publish_clock(bag_now(now))
                next_clock += period
                continue
            if now >= due:
                break
            wake = due if clock_pub is None else min(due, next_clock)
            time.sleep(max(0.0, wake - now))
        pubs[msg.topic].publish(msg.data)
    if clock_pub is not None:
        publish_clock(end)


if __name__ == '__main__':
    sys.exit(main())
