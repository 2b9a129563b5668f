"""
``record -o OUT TOPIC...``: record topics into a rosbag2-compatible MCAP bag.

Subscribes raw (the serialized bytes are stored, never deserialised), discovering each topic's
type from the graph and waiting for topics that do not exist yet. Every message is stored with
its receive time (MCAP ``log_time``) and send time (``publish_time``, the source timestamp).
Ctrl-C or SIGTERM finishes the file and ``metadata.yaml``. The file is written in place and a
chunk is flushed to disk at least every ``--flush-interval`` seconds, so a SIGKILL leaves a file
whose messages up to the last flushed chunk are readable (with a warning that it was not closed).

Equivalent on a ROS machine: ``ros2 bag record -s mcap -o OUT TOPIC...``.
"""

import sys
import time
from typing import Dict, List, Optional

from diffdrive_ros.bag.errors import BagError, UnknownMessageTypeError
from diffdrive_ros.bag.qos import subscription_qos
from diffdrive_ros.bag.reader import message_class
from diffdrive_ros.bag.writer import COMPRESSIONS, StreamWriter
from diffdrive_ros.core.text import peer_text
from diffdrive_ros.tools.bag_cli import ArgumentParser, fail, ros_node, run

PROG = 'record'


def build_parser() -> ArgumentParser:
    """Return the command-line parser."""
    parser = ArgumentParser(prog=PROG, description='Record topics into a rosbag2 MCAP bag.')
    parser.add_argument('topics', nargs='+', metavar='TOPIC', help='topics to record')
    parser.add_argument('-o', '--output', required=True, help='output bag directory')
    parser.add_argument('--overwrite', action='store_true', help='replace an existing output')
    parser.add_argument('--compression', choices=COMPRESSIONS, default='none',
                        help='chunk compression (default none, as rosbag2)')
    parser.add_argument('--chunk-size', type=int, default=256 * 1024, metavar='BYTES',
                        help='chunk size in bytes')
    parser.add_argument('--flush-interval', type=float, default=1.0, metavar='SEC',
                        help='write the open chunk to disk at least this often')
    return parser


def qos_to_dict(qos: object) -> dict:
    """Return an rclpy QoS profile as a rosbag2 v9 offered-QoS dict."""
    def duration(d: object) -> dict:
        ns = d.nanoseconds
        return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}

    return {
        'history': qos.history.name.lower(),
        'depth': int(qos.depth),
        'reliability': qos.reliability.name.lower(),
        'durability': qos.durability.name.lower(),
        'deadline': duration(qos.deadline),
        'lifespan': duration(qos.lifespan),
        'liveliness': qos.liveliness.name.lower(),
        'liveliness_lease_duration': duration(qos.liveliness_lease_duration),
        'avoid_ros_namespace_conventions': bool(qos.avoid_ros_namespace_conventions),
    }


def main(argv: Optional[List[str]] = None) -> int:
    """Entry point of ``record``."""
    return run(PROG, _main, argv)


def _main(argv: Optional[List[str]]) -> int:
    args = build_parser().parse_args(argv)
    if args.chunk_size < 1:
        fail(PROG, f'--chunk-size {args.chunk_size}: must be positive')
    if not args.flush_interval > 0.0:
        fail(PROG, f'--flush-interval {args.flush_interval}: must be > 0')
    topics = [t if t.startswith('/') else '/' + t for t in args.topics]
    writer = StreamWriter(args.output, compression=args.compression,
                          chunk_size=args.chunk_size, overwrite=args.overwrite)
    try:
        status = _record(writer, topics, args.flush_interval)
    except BagError:
        writer.abort(remove=True)  # bad input: leave no partial output
        raise
    except BaseException:
        writer.close()
        raise
    writer.close()
    return status


class _Recorder:
    """The recording node's state: pending topics, subscriptions and the writer."""

    def __init__(self, node: object, writer: StreamWriter, topics: List[str]) -> None:
        self.node = node
        self.writer = writer
        self.pending = list(topics)
        self.subs: Dict[str, object] = {}
        self.error: Optional[str] = None

    def discover(self) -> None:
        if not self.pending:
            return
        types = dict(self.node.get_topic_names_and_types())
        for topic in list(self.pending):
            if topic not in types or not types[topic]:
                continue
            msgtype = types[topic][0]
            cls = message_class(msgtype)
            if cls is None:
                self.error = (f"topic '{peer_text(topic)}': unknown message type "
                              f"'{peer_text(msgtype)}' "
                              '(not installed)')
                raise UnknownMessageTypeError(self.error)
            infos = self.node.get_publishers_info_by_topic(topic)
            offered = [qos_to_dict(i.qos_profile) for i in infos]
            qos = subscription_qos(infos)  # a loaded machine stalls it without losing messages
            self.writer.add_topic(topic, msgtype, qos=offered or None)
            self.subs[topic] = self.node.create_subscription(
                cls, topic, self._callback(topic), qos, raw=True)
            self.pending.remove(topic)
            self.node.get_logger().info(f'recording {topic} ({peer_text(msgtype)})')

    def _callback(self, topic: str):
        writer = self.writer

        def on_message(data: bytes, info: dict) -> None:
            received = info.get('received_timestamp') or time.time_ns()
            sent = info.get('source_timestamp') or received
            writer.write(topic, data, received, sent)

        return on_message


def _record(writer: StreamWriter, topics: List[str], flush_interval: float) -> int:
    from rclpy.executors import SingleThreadedExecutor

    with ros_node(PROG, 'record') as node:
        executor = SingleThreadedExecutor()  # before the first log line: see nodes.common
        try:
            recorder = _Recorder(node, writer, topics)
            node.create_timer(0.1, recorder.discover)
            node.create_timer(flush_interval, writer.flush)
            node.get_logger().info(
                f'recording to {writer.path}; waiting for {", ".join(topics)}')
            executor.add_node(node)
            executor.spin()
        finally:
            executor.shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
