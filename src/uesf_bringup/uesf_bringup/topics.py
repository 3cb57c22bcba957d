"""The episode topic set of the spec (../shared/spec/ros-interfaces.md), as data.

Plain Python (no rclpy): the recorder, the replayer, the replay check and the
tests all read the default topic names, message types and QoS classes from
here, so a renamed topic is changed in one place.

QoS classes (conventions: "QoS is chosen, not defaulted"):
- ``sensor``:   best effort, volatile, keep last ``SENSOR_DEPTH`` (camera).
- ``latched``:  reliable, transient local, keep last ``LATCHED_DEPTH``
                (instruction, episode events: a late subscriber still gets them).
- ``reliable``: reliable, volatile, keep last ``RELIABLE_DEPTH`` (everything else).
The recorder adapts its subscription to what the publishers on the graph offer
(as rosbag2 does); these classes are the fallback and what replay publishes with
when a bag carries no offered QoS.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass

# Keep-last depths.  Camera: a few frames is enough, a stale frame is useless.
SENSOR_DEPTH = 5
# Transient local: the bridge keeps ~10 episode events; 10 covers a late joiner.
LATCHED_DEPTH = 10
# Reliable volatile topics at <= 30 Hz: 50 messages = >1.5 s of slack.
RELIABLE_DEPTH = 50

QOS_CLASSES = ("sensor", "latched", "reliable")

CAMERA_TOPIC = "/camera/image_raw"
INSTRUCTION_TOPIC = "/uesf/instruction"
EPISODE_TOPIC = "/uesf/episode"
CMD_TOPIC = "/cmd_vel"
PHASE_TOPIC = "/uesf/phase"
ROUTER_TOPIC = "/uesf/router_weights"
WAYPOINTS_TOPIC = "/uesf/waypoints"
CLOCK_TOPIC = "/clock"
DIAGNOSTICS_TOPIC = "/diagnostics"


@dataclass(frozen=True)
class TopicSpec:
    """One topic of the episode set: default name, ROS type, QoS class."""

    name: str
    msgtype: str   # ROS 2 type name, 'pkg/msg/Type'
    qos: str       # one of QOS_CLASSES

    def __post_init__(self):
        if not self.name.startswith("/"):
            raise ValueError(f"topic {self.name!r} must be absolute (start with '/')")
        if self.msgtype.count("/") != 2 or "/msg/" not in self.msgtype:
            raise ValueError(f"type {self.msgtype!r} for {self.name} must read 'pkg/msg/Type'")
        if self.qos not in QOS_CLASSES:
            raise ValueError(f"QoS class {self.qos!r} for {self.name} must be one of {QOS_CLASSES}")


# The episode topic set (spec, section Bags: "every topic above").  /cmd_vel is
# Twist by default; the recorder takes the type the publisher actually offers
# (TwistStamped when the policy node runs with stamped:=true).
EPISODE_TOPICS: tuple[TopicSpec, ...] = (
    TopicSpec(CAMERA_TOPIC, "sensor_msgs/msg/Image", "sensor"),
    TopicSpec("/camera/camera_info", "sensor_msgs/msg/CameraInfo", "sensor"),
    TopicSpec(INSTRUCTION_TOPIC, "std_msgs/msg/String", "latched"),
    TopicSpec(CMD_TOPIC, "geometry_msgs/msg/Twist", "reliable"),
    TopicSpec(PHASE_TOPIC, "std_msgs/msg/String", "reliable"),
    TopicSpec(ROUTER_TOPIC, "std_msgs/msg/Float32MultiArray", "reliable"),
    TopicSpec(WAYPOINTS_TOPIC, "nav_msgs/msg/Path", "reliable"),
    TopicSpec("/odom", "nav_msgs/msg/Odometry", "reliable"),
    TopicSpec("/scan", "sensor_msgs/msg/LaserScan", "sensor"),
    TopicSpec("/tf", "tf2_msgs/msg/TFMessage", "reliable"),
    TopicSpec("/tf_static", "tf2_msgs/msg/TFMessage", "latched"),
    TopicSpec(CLOCK_TOPIC, "rosgraph_msgs/msg/Clock", "reliable"),
    TopicSpec("/uesf/ground_truth/robot", "geometry_msgs/msg/PoseStamped", "reliable"),
    TopicSpec("/uesf/ground_truth/people", "geometry_msgs/msg/PoseArray", "reliable"),
    TopicSpec(EPISODE_TOPIC, "std_msgs/msg/String", "latched"),
    TopicSpec(DIAGNOSTICS_TOPIC, "diagnostic_msgs/msg/DiagnosticArray", "reliable"),
)

# Topics whose latest message describes the current state rather than an event
# stream: replay publishes them transient local, like their publishers do.
LATCHED_TOPICS = frozenset(t.name for t in EPISODE_TOPICS if t.qos == "latched")


def topic_spec(name: str) -> TopicSpec | None:
    """The episode-set entry for a topic name, or None for a topic outside it."""
    for spec in EPISODE_TOPICS:
        if spec.name == name:
            return spec
    return None


def default_qos_class(name: str) -> str:
    """QoS class for any topic: the episode set's, else 'reliable'."""
    spec = topic_spec(name)
    return spec.qos if spec is not None else "reliable"


def message_class(msgtype: str):
    """Import the rclpy message class for 'pkg/msg/Type'.

    Raises LookupError with a one-line reason when the type cannot be imported
    (its package is not installed here), so callers can print it as is.
    """
    parts = msgtype.split("/")
    if len(parts) != 3 or parts[1] != "msg":
        raise LookupError(f"cannot decode type {msgtype!r}: expected 'pkg/msg/Type'")
    pkg, _, name = parts
    try:
        module = importlib.import_module(f"{pkg}.msg")
        return getattr(module, name)
    except (ImportError, AttributeError):
        raise LookupError(
            f"cannot decode type {msgtype!r}: the Python package {pkg!r} (or its type "
            f"{name}) is not installed; install ros-jazzy-{pkg.replace('_', '-')} or "
            f"leave the topic out with --topics") from None
