"""`ros2 run uesf_policy_node collision_monitor`: the collision monitor between
the policy and the base (ros-interfaces.md, section Collision monitor).

A thin adapter around :class:`uesf_policy_node.collision_monitor.CollisionMonitor`
(plain Python): /scan -> obstacle points in the base frame; every command on
``cmd_vel_in_topic`` -> ``process`` -> one command on ``cmd_vel_out_topic``,
and the state (acting zone and action) on ``state_topic`` (std_msgs/String,
JSON) and /diagnostics.  Parameter names are Nav2's collision_monitor's, so
``config/collision_monitor.yaml`` serves both nodes.

Timing: every time is the node clock's (sim time with ``use_sim_time``), so a
lockstep run never sees a timeout while the simulation waits for the policy.
- One output command per input command (lockstep needs exactly one).
- No input for ``cmd_vel_in_timeout``: zero at the watchdog's rate until
  input returns (the monitor holds the base still; the policy may be dead).
- No scan, or a scan older than ``source_timeout``: zero (stale scan).
- Malformed scans are dropped with a throttled error; the previous scan ages.
- On SIGINT/SIGTERM the last command published is zero.

Latency (docs/safety.md, benchmarks/bench_monitor.py): the node spins on rclpy's
EventsExecutor by default (parameter ``executor``; the SingleThreadedExecutor where
rclpy has none, or on request), whose callbacks run in arrival order with far
less per-callback overhead; the scan subscription is created before the command
one, so the SingleThreadedExecutor too takes a new scan before a command that
arrived with it; zone counts are computed once per scan (CollisionMonitor).
"""
from __future__ import annotations

import json
import math
import sys

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Twist, TwistStamped
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import LaserScan
from std_msgs.msg import String

from uesf_policy_node.collision_monitor import (
    ACTION_STOP,
    ACTION_TYPES,
    DEFAULT_CMD_VEL_IN_TIMEOUT_S,
    DEFAULT_MIN_POINTS,
    DEFAULT_SIMULATION_TIME_STEP_S,
    DEFAULT_SLOWDOWN_RATIO,
    DEFAULT_SOURCE_TIMEOUT_S,
    DEFAULT_TIME_BEFORE_COLLISION_S,
    NO_INPUT,
    SHAPE_TYPES,
    CollisionMonitor,
    CollisionMonitorConfig,
    CollisionMonitorConfigError,
    MonitorState,
    PolygonConfig,
    points_from_scan,
)
from uesf_policy_node.ros.ros_main import EXECUTOR_EVENTS, EXECUTOR_KINDS, StartupError, run

try:  # a ROS 2 install's, or the workspace's src/tf2_msgs
    from tf2_msgs.msg import TFMessage
except ImportError:  # pragma: no cover - depends on the install
    TFMessage = None

NODE_NAME = "collision_monitor"             # Nav2's node name: one YAML section for both
DIAG_STATUS_NAME = "uesf_collision_monitor"
LOG_THROTTLE_S = 2.0
STOP_ACK_TIMEOUT_S = 0.5
DIAG_PERIOD_S = 1.0
# Watchdog period: checks the input timeout and holds zero at 10 Hz (the control rate).
WATCHDOG_PERIOD_S = 0.1
# A LaserScan with more beams than this is certainly corrupt (0.01 degree steps).
MAX_SCAN_BEAMS = 36_000
QOS_CMD = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                     reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
QOS_TF_STATIC = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Without a parameter file: one stop zone, the shipped file's PolygonStop (8 cm
# ahead of the 0.25 m base); config/collision_monitor.yaml has the full set
# (docs/safety.md).
DEFAULT_POLYGONS = ["PolygonStop"]
DEFAULT_POLYGON_POINTS = "[[0.33, 0.2], [0.33, -0.2], [0.0, -0.2], [0.0, 0.2]]"


class BadScan(ValueError):
    """A LaserScan that cannot be used; the reason says what is wrong."""


def scan_points(msg: LaserScan, mount):
    """A LaserScan -> (K, 2) points in the base frame; BadScan if malformed."""
    n = len(msg.ranges)
    if n == 0 or n > MAX_SCAN_BEAMS:
        raise BadScan(f"{n} ranges (expected 1..{MAX_SCAN_BEAMS})")
    for name in ("angle_min", "angle_increment", "range_min", "range_max"):
        if not math.isfinite(getattr(msg, name)):
            raise BadScan(f"{name} is {getattr(msg, name)}")
    if msg.angle_increment == 0.0:
        raise BadScan("angle_increment is 0")
    if not 0.0 <= msg.range_min < msg.range_max:
        raise BadScan(f"range_min {msg.range_min} / range_max {msg.range_max} (need 0 <= min < max)")
    return points_from_scan(msg.ranges, msg.angle_min, msg.angle_increment, msg.range_min,
                            msg.range_max, mount)


class CollisionMonitorNode(Node):
    """Makes every command on cmd_vel_in safe against the latest scan."""

    def __init__(self):
        super().__init__(NODE_NAME)
        self.monitor = CollisionMonitor(self._read_config())
        self._mounts: dict[str, tuple[float, float, float]] = {self.base_frame: (0.0, 0.0, 0.0)}
        self._warned_frames: set[str] = set()
        self._last_in: float | None = None
        self._holding = False
        self.last_state = MonitorState(ACTION_STOP, NO_INPUT, 0.0, 0.0, 0.0)
        self.processed = 0
        self.dropped_scans = 0

        cmd_type = TwistStamped if self.stamped else Twist
        self.cmd_pub = self.create_publisher(cmd_type, self.cmd_out_topic, QOS_CMD)
        self.state_pub = self.create_publisher(String, self.state_topic, QOS_CMD)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        # The scan subscription first: when a scan and a command are ready in the same wait,
        # the SingleThreadedExecutor runs callbacks in creation order, so the command is
        # judged against the new scan rather than answered on the old one.
        scan_sub = self.create_subscription(LaserScan, self.scan_topic, self._on_scan,
                                            qos_profile_sensor_data)
        cmd_sub = self.create_subscription(cmd_type, self.cmd_in_topic, self._on_cmd, QOS_CMD)
        # resolved names (after remapping), for the logs
        self.cmd_in_topic, self.cmd_out_topic = cmd_sub.topic_name, self.cmd_pub.topic_name
        self.scan_topic = scan_sub.topic_name
        if TFMessage is not None:
            self.create_subscription(TFMessage, "/tf_static", self._on_tf_static, QOS_TF_STATIC)
        self.watchdog = self.create_timer(WATCHDOG_PERIOD_S, self._on_watchdog)
        self.create_timer(DIAG_PERIOD_S, self._publish_diagnostics)
        zones = ", ".join(f"{p.name} ({p.type}, {p.action_type})" for p in self.monitor.config.polygons)
        self.get_logger().info(
            f"{self.cmd_in_topic} -> {self.cmd_out_topic} "
            f"({'TwistStamped' if self.stamped else 'Twist'}), scan {self.scan_topic}, zones: {zones}")

    # --- parameters ---------------------------------------------------------
    def _declare(self, name, default, description, float_range=None, int_range=None):
        desc = ParameterDescriptor(name=name, description=description, read_only=True)
        if float_range is not None:
            desc.floating_point_range = [FloatingPointRange(
                from_value=float(float_range[0]), to_value=float(float_range[1]), step=0.0)]
            override = self._parameter_overrides.get(name)
            if override is not None and override.type_ == Parameter.Type.INTEGER:
                self._parameter_overrides[name] = Parameter(name, Parameter.Type.DOUBLE,
                                                            float(override.value))
        if int_range is not None:
            desc.integer_range = [IntegerRange(from_value=int(int_range[0]),
                                               to_value=int(int_range[1]), step=1)]
        try:
            return self.declare_parameter(name, default, desc).value
        except ParameterException as exc:
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise StartupError(f"parameter {name}: {first}") from None

    def _read_config(self) -> CollisionMonitorConfig:
        d = self._declare
        self.base_frame = d("base_frame_id", "base_link", "robot base frame; zones are in it")
        self.cmd_in_topic = d("cmd_vel_in_topic", "cmd_vel_in", "the policy's commands (input)")
        self.cmd_out_topic = d("cmd_vel_out_topic", "cmd_vel", "safe commands to the base")
        self.state_topic = d("state_topic", "collision_monitor_state",
                             "std_msgs/String JSON: action, polygon, scale per command")
        self.stamped = d("enable_stamped_cmd_vel", False,
                         "geometry_msgs/TwistStamped in and out instead of Twist")
        self.executor_kind = d("executor", EXECUTOR_EVENTS,
                               f"rclpy executor: {', '.join(EXECUTOR_KINDS)} (events: rclpy's "
                               f"EventsExecutor where installed, else single_threaded)")
        if self.executor_kind not in EXECUTOR_KINDS:
            raise StartupError(f"executor must be one of {', '.join(EXECUTOR_KINDS)}, got "
                               f"{self.executor_kind!r}")
        source_timeout = d("source_timeout", DEFAULT_SOURCE_TIMEOUT_S,
                           "scan older than this [s] -> stop", float_range=(0.01, 60.0))
        cmd_timeout = d("cmd_vel_in_timeout", DEFAULT_CMD_VEL_IN_TIMEOUT_S,
                        "no input for this long [s] -> hold zero", float_range=(0.01, 60.0))
        ignore_receding = d("ignore_receding", True,
                            "zones act only on points the command brings closer (a disc base "
                            "turning in place or backing away is let through); false = Nav2's "
                            "rule, any point in a zone acts")
        sources = d("observation_sources", ["scan"], "data sources (type scan only)")
        if len(sources) != 1:
            raise StartupError(f"observation_sources must name exactly one scan source, got "
                               f"{list(sources)}")
        src = sources[0]
        kind = d(f"{src}.type", "scan", "source type (scan only here)")
        if kind != "scan":
            raise StartupError(f"{src}.type must be 'scan' (pointcloud and range sources are "
                               f"Nav2's only), got {kind!r}")
        self.scan_topic = d(f"{src}.topic", "/scan", "sensor_msgs/LaserScan topic")
        names = d("polygons", DEFAULT_POLYGONS, "zone names, in priority order on a tie")
        polygons = []
        for name in names:
            def p(key, default, description, **ranges):
                return d(f"{name}.{key}", default, description, **ranges)
            try:
                polygons.append(PolygonConfig(
                    name=name,
                    type=p("type", "polygon", f"zone shape: {', '.join(SHAPE_TYPES)}"),
                    points=p("points", DEFAULT_POLYGON_POINTS,
                             "polygon vertices in the base frame, \"[[x, y], ...]\" [m]"),
                    radius=p("radius", 0.3, "circle radius [m]", float_range=(0.0, 20.0)),
                    action_type=p("action_type", "stop", f"one of {', '.join(ACTION_TYPES)}"),
                    min_points=p("min_points", DEFAULT_MIN_POINTS,
                                 "scan points inside that trigger the action",
                                 int_range=(1, MAX_SCAN_BEAMS)),
                    slowdown_ratio=p("slowdown_ratio", DEFAULT_SLOWDOWN_RATIO,
                                     "slowdown: command factor", float_range=(0.0, 1.0)),
                    time_before_collision=p("time_before_collision",
                                            DEFAULT_TIME_BEFORE_COLLISION_S,
                                            "approach: keep a collision this far ahead [s]",
                                            float_range=(0.01, 60.0)),
                    simulation_time_step=p("simulation_time_step", DEFAULT_SIMULATION_TIME_STEP_S,
                                           "approach: simulation step [s]",
                                           float_range=(0.001, 60.0)),
                    enabled=p("enabled", True, "zone in use"),
                ))
            except CollisionMonitorConfigError as exc:
                raise StartupError(str(exc)) from None
        try:
            return CollisionMonitorConfig(polygons=tuple(polygons), source_timeout=source_timeout,
                                          cmd_vel_in_timeout=cmd_timeout,
                                          ignore_receding=ignore_receding)
        except CollisionMonitorConfigError as exc:
            raise StartupError(str(exc)) from None

    # --- helpers ------------------------------------------------------------
    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _publish(self, state: MonitorState, stamp=None) -> None:
        if self.stamped:
            msg = TwistStamped()
            msg.header.stamp = stamp if stamp is not None else self.get_clock().now().to_msg()
            msg.header.frame_id = self.base_frame
            twist = msg.twist
        else:
            msg = twist = Twist()
        twist.linear.x, twist.angular.z = float(state.v), float(state.omega)
        self.cmd_pub.publish(msg)
        if (state.action, state.polygon) != (self.last_state.action, self.last_state.polygon):
            self.get_logger().info(f"action {state.action}"
                                   + (f" ({state.polygon})" if state.polygon else ""))
        self.last_state = state
        self.state_pub.publish(String(data=json.dumps(state.as_dict(), sort_keys=True)))

    # --- callbacks ----------------------------------------------------------
    def _on_cmd(self, msg) -> None:
        twist = msg.twist if self.stamped else msg
        now = self._now()
        self._last_in, self._holding = now, False
        state = self.monitor.process(twist.linear.x, twist.angular.z, now)
        self.processed += 1
        self._publish(state, msg.header.stamp if self.stamped else None)

    def _on_scan(self, msg: LaserScan) -> None:
        frame = msg.header.frame_id or self.base_frame
        mount = self._mounts.get(frame)
        if mount is None:
            if TFMessage is not None:
                self.dropped_scans += 1
                self.get_logger().error(
                    f"no /tf_static transform {self.base_frame} -> {frame}: scan dropped",
                    throttle_duration_sec=LOG_THROTTLE_S)
                return
            mount = (0.0, 0.0, 0.0)
            if frame not in self._warned_frames:
                self._warned_frames.add(frame)
                self.get_logger().warn(f"tf2_msgs is not importable: taking scan frame {frame!r} "
                                       f"to coincide with {self.base_frame!r}")
        try:
            points = scan_points(msg, mount)
        except BadScan as exc:
            self.dropped_scans += 1
            self.get_logger().error(f"malformed scan on {self.scan_topic} dropped: {exc}",
                                    throttle_duration_sec=LOG_THROTTLE_S)
            return
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        self.monitor.update_scan(points, stamp if stamp > 0.0 else self._now())

    def _on_tf_static(self, msg) -> None:
        for tf in msg.transforms:
            if tf.header.frame_id != self.base_frame:
                continue
            q = tf.transform.rotation
            yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
            self._mounts[tf.child_frame_id] = (tf.transform.translation.x,
                                               tf.transform.translation.y, yaw)

    def _on_watchdog(self) -> None:
        now = self._now()
        if self._last_in is None or now - self._last_in < self.monitor.config.cmd_vel_in_timeout:
            return
        if not self._holding:
            self._holding = True
            self.get_logger().warn(
                f"no command on {self.cmd_in_topic} for "
                f"{self.monitor.config.cmd_vel_in_timeout:.2f} s: holding zero")
        self._publish(MonitorState(ACTION_STOP, NO_INPUT, 0.0, 0.0, 0.0))

    def _publish_diagnostics(self) -> None:
        st = self.last_state
        now = self._now()
        age = "none" if self.monitor.scan_stamp is None else f"{now - self.monitor.scan_stamp:.3f}"
        status = DiagnosticStatus(name=DIAG_STATUS_NAME, hardware_id=self.base_frame,
                                  level=DiagnosticStatus.OK if st.action != ACTION_STOP
                                  else DiagnosticStatus.WARN,
                                  message=st.action + (f" ({st.polygon})" if st.polygon else ""))
        values = {"action": st.action, "polygon": st.polygon, "scale": f"{st.scale:.3f}",
                  "scan_age_s": age, "scan_points": str(len(self.monitor.points)),
                  "processed": str(self.processed), "dropped_scans": str(self.dropped_scans)}
        values.update({f"points_in_{k}": str(v) for k, v in self.monitor.zone_counts().items()})
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        arr = DiagnosticArray(status=[status])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(arr)

    def publish_stop(self) -> None:
        """Last words: zero velocity, waiting briefly for the acks."""
        self.watchdog.cancel()
        self._publish(MonitorState(ACTION_STOP, "shutdown", 0.0, 0.0, 0.0))
        try:
            self.cmd_pub.wait_for_all_acked(Duration(seconds=STOP_ACK_TIMEOUT_S))
        except Exception:  # noqa: BLE001 - best effort; the zero has been published
            pass
        self.get_logger().info("shutdown: published zero velocity")


def main(args=None) -> int:
    return run(args, CollisionMonitorNode, NODE_NAME)


if __name__ == "__main__":
    sys.exit(main())
