"""`ros2 run uesf_bringup record --out DIR [--topics ...] [--split-on-episode]`.

A thin rclpy adapter around sink.BagSink: it finds the publishers of the
episode topic set (topics.EPISODE_TOPICS, or --topics) on the graph, subscribes
to each with raw (undecoded) subscriptions whose QoS matches what the
publishers offer (as rosbag2 does: reliable only if every publisher is
reliable, transient local only if every publisher is), and hands the CDR bytes
to the sink's background writer.  SIGINT and SIGTERM close the bag(s)
properly; after SIGKILL see bag_recover.  A failed write (disk full, I/O
error) is logged when it happens; the recorder keeps running, counts every
later message as dropped, and exits with code 1 (2: bad arguments).

Bag timestamps are receive times on the node's clock (wall time, or /clock
with use_sim_time:=true).
"""
from __future__ import annotations

import argparse
import sys

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..topics import EPISODE_TOPIC, EPISODE_TOPICS, INSTRUCTION_TOPIC, default_qos_class, message_class
from .format import BagError, QosSpec
from .sink import DEFAULT_QUEUE_BYTES, BagSink
from .writer import FLUSH_INTERVAL_S

# How often the graph is polled for publishers of topics not yet subscribed.
DISCOVERY_PERIOD_S = 0.1
# Subscriber history depth: deep enough that a 30 Hz camera survives a short
# executor stall without DDS dropping samples before our callback runs.
SUBSCRIBER_DEPTH = 30
# Exit codes: bad arguments or output; the bag writer failed (messages missing from the bags).
EXIT_BAD_INPUT = 2
EXIT_WRITE_FAILED = 1


class Recorder(Node):
    def __init__(self, out: str | None = None, topics: list[str] | None = None,
                 split_on_episode: bool | None = None, meta: dict[str, str] | None = None,
                 compression: str | None = None):
        super().__init__("uesf_recorder")
        desc = ParameterDescriptor
        self.out = self.declare_parameter(
            "out", out or "", desc(description="bag directory to create (a folder of bags "
                                   "with split_on_episode)")).value
        self.topic_names = list(self.declare_parameter(
            "topics", topics or [t.name for t in EPISODE_TOPICS],
            desc(description="topics to record (default: the episode topic set)")).value)
        self.split = bool(self.declare_parameter(
            "split_on_episode", bool(split_on_episode),
            desc(description="a bag per episode: after an /uesf/episode end event, the next "
                             "instruction or start event opens a new bag")).value)
        queue_mb = self.declare_parameter(
            "queue_mb", DEFAULT_QUEUE_BYTES // 2**20,
            desc(description="memory for messages waiting to be written [MiB]; beyond it "
                             "messages are dropped and counted")).value
        flush_s = self.declare_parameter(
            "flush_interval_s", FLUSH_INTERVAL_S,
            desc(description="close the pending MCAP chunk at least this often [s] "
                             "(bounds what a SIGKILL loses)")).value
        compression = self.declare_parameter(
            "compression", compression or "none",
            desc(description="MCAP chunk compression: none or zstd (rendered frames shrink "
                             "~25x; costs CPU in the writer thread)")).value
        if not self.out:
            raise BagError("no output: give --out DIR (or the parameter out)")
        if not self.topic_names or any(not t.startswith("/") for t in self.topic_names):
            raise BagError(f"topics {self.topic_names}: give absolute topic names, e.g. /cmd_vel")
        if queue_mb < 1 or flush_s <= 0:
            raise BagError("queue_mb must be >= 1 and flush_interval_s > 0")
        self.sink = BagSink(self.out, split_on_episode=self.split, episode_topic=EPISODE_TOPIC,
                            instruction_topic=INSTRUCTION_TOPIC,
                            custom_data=meta or {}, max_queue_bytes=int(queue_mb) * 2**20,
                            flush_interval_s=float(flush_s), compression=str(compression),
                            on_error=self._on_writer_error)
        self._subs: dict[str, object] = {}
        self._warned: set[str] = set()
        self._timer = self.create_timer(DISCOVERY_PERIOD_S, self._discover)
        self.get_logger().info(
            f"recording {len(self.topic_names)} topics to {self.out}"
            f"{' (a bag per episode)' if self.split else ''}")

    # --- discovery ---------------------------------------------------------
    def _discover(self) -> None:
        for topic in self.topic_names:
            if topic in self._subs:
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            msgtype = infos[0].topic_type
            try:
                cls = message_class(msgtype)
            except LookupError as exc:
                if topic not in self._warned:
                    self._warned.add(topic)
                    self.get_logger().warning(f"not recording {topic}: {exc}")
                continue
            reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
            latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                          for i in infos)
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_LAST, depth=SUBSCRIBER_DEPTH,
                reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
            offered = [self._offered(topic, i) for i in infos]
            try:
                self.sink.add_topic(topic, msgtype, offered)
            except BagError as exc:
                self.get_logger().warning(f"not recording {topic}: {exc}")
                self._warned.add(topic)
                continue
            self._subs[topic] = self.create_subscription(
                cls, topic, self._callback_for(topic), qos, raw=True)
            self.get_logger().info(
                f"subscribed {topic} [{msgtype}] "
                f"{'reliable' if reliable else 'best_effort'}"
                f"{' transient_local' if latched else ''}")

    @staticmethod
    def _offered(topic: str, info) -> QosSpec:
        q = info.qos_profile
        rel = "reliable" if q.reliability == ReliabilityPolicy.RELIABLE else "best_effort"
        dur = "transient_local" if q.durability == DurabilityPolicy.TRANSIENT_LOCAL else "volatile"
        default = QosSpec.for_class(default_qos_class(topic))
        # Publishers' depth is not visible on the graph: use our class default.
        return QosSpec(rel, dur, default.depth)

    def _callback_for(self, topic: str):
        clock = self.get_clock()
        put = self.sink.put

        def _on_message(data: bytes) -> None:
            put(topic, clock.now().nanoseconds, data)
        return _on_message

    def _on_writer_error(self, line: str) -> None:
        # Called from the writer thread the moment a write fails.
        print(f"[record] error: {line}", file=sys.stderr, flush=True)

    def finish(self) -> bool:
        """Close the bag(s) and print one summary line (works after rclpy shutdown).

        False when the writer failed: some messages are not in the bags.
        """
        stats = self.sink.close()
        print(f"[record] closed {stats.line()}", file=sys.stderr, flush=True)
        return not stats.error


def _parse_meta(items: list[str]) -> dict[str, str]:
    meta = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise BagError(f"--meta {item!r}: write KEY=VALUE")
        meta[key] = value
    return meta


def main(args: list[str] | None = None) -> int:
    argv = sys.argv if args is None else args
    cli = rclpy.utilities.remove_ros_args(argv)[1:]
    ap = argparse.ArgumentParser(prog="record", description="Record the UESF episode topics "
                                 "into rosbag2 (MCAP) bags.")
    ap.add_argument("--out", help="bag directory to create (folder of bags with "
                    "--split-on-episode)")
    ap.add_argument("--topics", nargs="+", default=None, help="topics (default: episode set)")
    ap.add_argument("--split-on-episode", action="store_true", default=None,
                    help="a bag per episode (the next episode's instruction or start event "
                         "after an end event opens a new bag)")
    ap.add_argument("--compression", choices=("none", "zstd"), default=None,
                    help="MCAP chunk compression (default: the parameter, none)")
    ap.add_argument("--meta", action="append", default=[], metavar="KEY=VALUE",
                    help="custom_data entry stored in metadata.yaml (repeatable)")
    opts = ap.parse_args(cli)
    rclpy.init(args=argv)
    node = None
    code = 0
    try:
        node = Recorder(opts.out, opts.topics, opts.split_on_episode, _parse_meta(opts.meta),
                        opts.compression)
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        # rclpy's SIGINT/SIGTERM handler shuts the context down; landing while spin builds its
        # wait set, that surfaces as RCLError ("context is not valid") rather than
        # ExternalShutdownException (a narrow race, but a real one).  Only then is it a clean stop.
        if rclpy.ok():
            raise
    except BagError as exc:
        print(f"record: error: {exc}", file=sys.stderr)
        code = EXIT_BAD_INPUT
    finally:
        if node is not None:
            if not node.finish():
                code = code or EXIT_WRITE_FAILED
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
