"""`ros2 run uesf_bringup replay BAG [--rate R] [--clock] [--topics ...] [--loop]`.

Publishes a bag's messages (raw CDR, never decoded) with their recorded timing
scaled by --rate, so a policy node can be fed from a bag exactly as from a
camera.  The camera topics go out with sensor-data QoS (best effort), the
instruction and episode events transient local, every other topic with the QoS
its original publisher offered (stored in the bag), else the class of topics.py.

--clock publishes /clock from the bag's time (the recorded /clock topic is then
not replayed, so there is one time source).  --policy-inputs replays only what
a policy node consumes (camera, camera_info, instruction), so the node's own
outputs are not duplicated by the recorded ones.

Bad input ends with ONE line on stderr and exit code 2: a missing path, a
truncated or corrupt bag, a bag without the camera topic, a type that cannot be
decoded here.
"""
from __future__ import annotations

import argparse
import sys
import time

from ..topics import CAMERA_TOPIC, CLOCK_TOPIC, INSTRUCTION_TOPIC, default_qos_class, message_class
from .format import BagError, QosSpec
from .reader import BagReader

# What a policy node subscribes to (--policy-inputs).
POLICY_INPUTS = (CAMERA_TOPIC, "/camera/camera_info", "/camera/image_raw/compressed",
                 INSTRUCTION_TOPIC)
# /clock while waiting between messages, as ros2 bag play does (its default 40 Hz).
CLOCK_PERIOD_S = 0.025
# Default wait after creating the publishers, so subscribers discover them
# before the first (possibly best-effort) message goes out.
DEFAULT_DELAY_S = 1.0
# Longest wait for --wait-subscribers before playing anyway [s].
WAIT_TIMEOUT_S = 30.0


def _qos_profile(spec: QosSpec):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=spec.depth,
        reliability=(ReliabilityPolicy.BEST_EFFORT if spec.reliability == "best_effort"
                     else ReliabilityPolicy.RELIABLE),
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if spec.durability == "transient_local"
                    else DurabilityPolicy.VOLATILE))


def select_topics(bag: BagReader, topics: list[str] | None, policy_inputs: bool,
                  clock: bool, camera_topic: str) -> list[str]:
    """The bag topics to replay; BagError when the bag cannot serve the request."""
    if camera_topic not in bag.topics:
        raise BagError(f"bag {bag.path} has no camera topic {camera_topic} (it has: "
                       f"{', '.join(sorted(bag.topics)) or 'nothing'}); give --camera-topic")
    if topics:
        missing = [t for t in topics if t not in bag.topics]
        if missing:
            raise BagError(f"bag {bag.path} has no topic {', '.join(missing)} (it has: "
                           f"{', '.join(sorted(bag.topics))})")
        chosen = list(topics)
    elif policy_inputs:
        chosen = [t for t in POLICY_INPUTS if t in bag.topics]
    else:
        chosen = list(bag.topics)
    if clock:
        chosen = [t for t in chosen if t != CLOCK_TOPIC]
    return chosen


def _wait_matched(pub, n: int) -> None:
    """Block until `pub` has matched n subscriptions (DDS endpoint discovery done)."""
    deadline = time.monotonic() + WAIT_TIMEOUT_S
    while pub is not None and pub.get_subscription_count() < n:
        if time.monotonic() > deadline:
            print(f"[replay] only {pub.get_subscription_count()} of {n} subscribers matched "
                  f"{pub.topic_name} after {WAIT_TIMEOUT_S:g} s; playing anyway",
                  file=sys.stderr)
            return
        time.sleep(0.05)


def _publishers(node, bag: BagReader, chosen: list[str], explicit: bool):
    pubs = {}
    for topic in chosen:
        try:
            cls = message_class(bag.topics[topic])
        except LookupError as exc:
            if explicit:
                raise BagError(f"{topic}: {exc}") from None
            print(f"[replay] skipping {topic}: {exc}", file=sys.stderr)
            continue
        offered = bag.qos.get(topic) or [QosSpec.for_class(default_qos_class(topic))]
        spec = offered[0]
        if default_qos_class(topic) == "sensor":
            # Camera topics: sensor-data QoS, as a camera driver publishes them.
            spec = QosSpec.for_class("sensor")
        # Replay keeps the latched class's depth so a late joiner gets the history.
        if default_qos_class(topic) == "latched":
            spec = QosSpec("reliable", "transient_local", max(spec.depth,
                                                              QosSpec.for_class("latched").depth))
        pubs[topic] = node.create_publisher(cls, topic, _qos_profile(spec))
    return pubs


def play(node, bag: BagReader, pubs: dict, *, rate: float, clock: bool, loop: bool,
         ok) -> int:
    """Publish the bag's messages in time; returns the number published."""
    from rosgraph_msgs.msg import Clock
    clock_pub = node.create_publisher(Clock, CLOCK_TOPIC, 10) if clock else None

    def publish_clock(t_ns: int) -> None:
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(int(t_ns), 10**9)
        clock_pub.publish(msg)

    published = 0
    while ok():
        start_wall = time.monotonic()
        t0 = None
        for m in bag.messages(list(pubs)):
            if not ok():
                break
            if t0 is None:
                t0 = m.t_ns
            due = start_wall + (m.t_ns - t0) / 1e9 / rate
            while ok():
                wait = due - time.monotonic()
                if wait <= 0:
                    break
                if clock_pub is not None:
                    publish_clock(t0 + (time.monotonic() - start_wall) * rate * 1e9)
                time.sleep(min(wait, CLOCK_PERIOD_S if clock_pub is not None else wait))
            if clock_pub is not None:
                publish_clock(m.t_ns)
            pubs[m.topic].publish(m.data)
            published += 1
        if not loop:
            break
    return published


def main(args: list[str] | None = None) -> int:
    import rclpy
    argv = sys.argv if args is None else args
    cli = rclpy.utilities.remove_ros_args(argv)[1:]
    ap = argparse.ArgumentParser(prog="replay", description="Publish a bag's messages with "
                                 "their recorded timing.")
    ap.add_argument("bag", help="rosbag2 directory")
    ap.add_argument("--rate", type=float, default=1.0, help="time scale (2 = twice as fast)")
    ap.add_argument("--clock", action="store_true", help="publish /clock from the bag time")
    ap.add_argument("--topics", nargs="+", default=None, help="replay only these topics")
    ap.add_argument("--policy-inputs", action="store_true",
                    help="replay only the policy node's inputs (camera, instruction)")
    ap.add_argument("--loop", action="store_true", help="start over at the end")
    ap.add_argument("--camera-topic", default=CAMERA_TOPIC,
                    help=f"the camera topic the bag must hold (default {CAMERA_TOPIC})")
    ap.add_argument("--delay", type=float, default=DEFAULT_DELAY_S,
                    help="seconds to wait for subscribers before the first message")
    ap.add_argument("--wait-subscribers", type=int, default=0, metavar="N",
                    help="first wait (up to WAIT_TIMEOUT_S) until N subscribers matched the camera "
                         "publisher, then --delay")
    opts = ap.parse_args(cli)
    if not opts.rate > 0:
        print(f"replay: error: --rate {opts.rate}: give a rate > 0", file=sys.stderr)
        return 2
    try:
        bag = BagReader(opts.bag)
        chosen = select_topics(bag, opts.topics, opts.policy_inputs, opts.clock, opts.camera_topic)
    except BagError as exc:
        print(f"replay: error: {exc}", file=sys.stderr)
        return 2

    rclpy.init(args=argv)
    node = rclpy.create_node("uesf_replay")
    from rclpy._rclpy_pybind11 import RCLError
    from rclpy.executors import ExternalShutdownException
    code = 0
    try:
        pubs = _publishers(node, bag, chosen, explicit=bool(opts.topics))
        node.get_logger().info(
            f"replaying {bag.path} ({bag.duration_ns / 1e9:.1f} s, {bag.message_count} "
            f"messages) at rate {opts.rate}: {', '.join(pubs)}")
        if opts.wait_subscribers > 0:
            _wait_matched(pubs.get(opts.camera_topic), opts.wait_subscribers)
        time.sleep(max(0.0, opts.delay))
        t = time.monotonic()
        n = play(node, bag, pubs, rate=opts.rate, clock=opts.clock, loop=opts.loop,
                 ok=lambda: rclpy.ok())
        # Give reliable subscribers time to take the last samples.
        time.sleep(0.3)
        print(f"[replay] published {n} messages in {time.monotonic() - t:.2f} s",
              file=sys.stderr, flush=True)
    except BagError as exc:
        print(f"replay: error: {exc}", file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException, RCLError):
        pass   # SIGINT / SIGTERM: the context is shut down, stop publishing
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        bag.close()
    return code


if __name__ == "__main__":
    sys.exit(main())
