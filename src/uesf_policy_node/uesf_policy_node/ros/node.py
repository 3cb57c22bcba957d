"""The SeekFollow-VLA policy node: ``ros2 run uesf_policy_node policy``.

A thin ROS 2 adapter around :class:`uesf_policy_node.runtime.PolicyRuntime`
(plain torch, no rclpy).  Messages in, a call, messages out:

- the camera callback only validates/converts a frame and keeps the latest one;
- a control timer at ``control_rate_hz`` feeds the newest frame (only when it is
  new) to ``PolicyRuntime.step`` and publishes /cmd_vel, /uesf/phase,
  /uesf/router_weights and /uesf/waypoints;
- a 1 Hz timer (steady clock) publishes /diagnostics.

The executor is single-threaded, so callbacks never overlap.  When a step
takes longer than the control period, rcl moves the timer's next call past
the missed periods (ticks are skipped, never queued); the node measures this
and reports it as ``skipped_ticks``.

Safety (ros-interfaces.md, section uesf_policy_node): no instruction or no
image for ``image_timeout_s`` -> zero velocity and phase ``idle``; bad images
are dropped with a throttled error; non-finite model output -> zero velocity
and an error; every command is clamped; on SIGINT/SIGTERM the last command
published is zero; a bad checkpoint or parameter ends start-up with one line
and exit code 2.  See docs/policy_node.md.
"""
from __future__ import annotations

import math
import statistics
import sys
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Path
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import Float32MultiArray, MultiArrayDimension, String

from uesf_policy_node.controller import clamp_command
from uesf_policy_node.conversions import BadImage, compressed_to_rgb, image_to_rgb, yaw_to_quaternion
from uesf_policy_node.model.configuration_seekfollow import SPEC_MAX_ANGULAR, SPEC_MAX_LINEAR, SPEC_MIN_LINEAR
from uesf_policy_node.ros.ros_main import EXIT_STARTUP_ERROR, ShutdownRequested, StartupError, run  # noqa: F401

NODE_NAME = "uesf_policy"
DIAG_STATUS_NAME = "uesf_policy"            # the DiagnosticStatus.name other tools look for

# QoS.  Camera: sensor data, best effort, depth 1 = only the newest frame waits
# while a step runs.  Instruction: latched (reliable + transient local, depth 1)
# so a node started after the publisher still gets the episode's instruction.
CAMERA_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                        reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)
INSTRUCTION_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
OUTPUT_DEPTH = 10                           # reliable, keep last 10 (the ROS default)

DIAG_PERIOD_S = 1.0                         # diagnostic_updater's customary 1 Hz
STATS_STEPS = 100                           # inference_ms_p50 over the last 100 model steps
RATE_TICKS = 50                             # achieved control rate over the last 50 ticks
LOG_THROTTLE_S = 2.0                        # at most one repeated warning/error per 2 s
STOP_ACK_TIMEOUT_S = 0.5                    # wait this long for subscribers to ack the zero


PHASE_IDLE = "idle"

# DiagnosticStatus levels as ints (the message constants are bytes).
DIAG_OK, DIAG_WARN, DIAG_ERROR = 0, 1, 2


# ---------------------------------------------------------------- settings
@dataclass
class PolicyNodeConfig:
    """The node's parameters, validated together (bad combinations -> StartupError)."""

    checkpoint: str
    device: str
    control_rate_hz: float
    window: int
    image_timeout_s: float
    max_linear: float
    max_angular: float
    stamped: bool
    frame_id: str
    compressed: bool

    def __post_init__(self):
        if self.device not in ("cpu", "cuda", "auto") and not self.device.startswith("cuda:"):
            raise StartupError(f"parameter device='{self.device}' is not one of cpu, cuda, cuda:N, auto; "
                               "pass -p device:=cpu (or auto)")
        if not self.frame_id.strip():
            raise StartupError("parameter frame_id is empty; it names the frame of /uesf/waypoints and "
                               "TwistStamped, pass -p frame_id:=base_link")
        period = 1.0 / self.control_rate_hz
        if self.image_timeout_s < period:
            raise StartupError(f"image_timeout_s={self.image_timeout_s} is shorter than one control period "
                               f"(1/control_rate_hz = {period:.3f} s), so every tick could time out; "
                               f"raise image_timeout_s to at least {period:.3f}")

    @property
    def period_s(self) -> float:
        return 1.0 / self.control_rate_hz


# Deprecated alias of PolicyNodeConfig, kept for one release (configuration classes are *Config).
NodeSettings = PolicyNodeConfig


# ---------------------------------------------------------------- the node
class PolicyNode(Node):
    """Camera + instruction in; cmd_vel, phase, router weights, waypoints, diagnostics out."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.settings: PolicyNodeConfig | None = None
        self._rt = None
        self._cmd_pub = None

    # -- start-up -----------------------------------------------------------
    def configure(self) -> None:
        """Declare parameters, load the checkpoint, create I/O.  Raises StartupError."""
        self.settings = self._declare_parameters()
        self._load_runtime()
        self._init_state()
        self._create_io()
        self._log_startup()

    def _declare(self, name: str, default, description: str, *, float_range=None, int_range=None,
                 constraints: str = ""):
        desc = ParameterDescriptor(name=name, description=description, read_only=True,
                                   additional_constraints=constraints)
        if float_range is not None:
            desc.floating_point_range = [FloatingPointRange(from_value=float(float_range[0]),
                                                            to_value=float(float_range[1]), step=0.0)]
        if int_range is not None:
            desc.integer_range = [IntegerRange(from_value=int_range[0], to_value=int_range[1], step=1)]
        if isinstance(default, float):
            self._promote_int_override(name)
        try:
            return self.declare_parameter(name, default, desc).value
        except ParameterException as exc:  # wrong type or out of range
            kind = type(default).__name__
            raise StartupError(f"parameter {name}: {exc} (expected {kind}"
                               f"{', e.g. ' + repr(float(default)) if kind == 'float' else ''}"
                               f"{'; ' + constraints if constraints else ''})") from None

    def _promote_int_override(self, name: str) -> None:
        """Let `-p control_rate_hz:=10` mean 10.0 for a float parameter.

        The command line and YAML files type `10` as an integer, and rclpy would
        refuse it for a double parameter; an integer is exact in a double, so it is
        promoted before the parameter is declared (range checks still apply).
        """
        override = self._parameter_overrides.get(name)
        if override is not None and override.type_ == Parameter.Type.INTEGER:
            self._parameter_overrides[name] = Parameter(name, Parameter.Type.DOUBLE, float(override.value))

    def _declare_parameters(self) -> PolicyNodeConfig:
        d = self._declare
        return PolicyNodeConfig(
            checkpoint=d("checkpoint", "", "Checkpoint directory (config.json, model.safetensors, "
                         "tokenizer files); empty = the shipped default checkpoint"),
            device=d("device", "cpu", "Torch device for the model", constraints="cpu, cuda, cuda:N or auto"),
            control_rate_hz=d("control_rate_hz", 10.0, "Control timer rate [Hz]; one camera frame per "
                              "tick enters the window (the checkpoint's dt is 1/rate)",
                              float_range=(0.5, 1000.0)),
            window=d("window", 32, "Frames in the policy window; must equal the checkpoint's window",
                     int_range=(1, 1024)),
            image_timeout_s=d("image_timeout_s", 0.5, "No new image for this long -> zero velocity and "
                              "phase idle [s]", float_range=(0.001, 60.0)),
            max_linear=d("max_linear", SPEC_MAX_LINEAR, "Largest forward speed published [m/s]; reverse "
                         f"is limited to min(max_linear, {-SPEC_MIN_LINEAR})",
                         float_range=(0.0, SPEC_MAX_LINEAR)),
            max_angular=d("max_angular", SPEC_MAX_ANGULAR, "Largest |angular speed| published [rad/s]",
                          float_range=(0.0, SPEC_MAX_ANGULAR)),
            stamped=d("stamped", False, "Publish geometry_msgs/TwistStamped on /cmd_vel instead of Twist "
                      "(ros2_control diff_drive_controller in Jazzy takes only TwistStamped)"),
            frame_id=d("frame_id", "base_link", "Frame of /uesf/waypoints and of TwistStamped headers"),
            compressed=d("compressed", False, "Subscribe to sensor_msgs/CompressedImage on "
                         "<camera topic>/compressed instead of sensor_msgs/Image"),
        )

    def _load_runtime(self) -> None:
        # Imported here, not at module level: torch + transformers take seconds to import,
        # and a bad parameter should be reported before paying for them.
        from uesf_policy_node.model.checkpoint import CheckpointError
        from uesf_policy_node.runtime import PolicyRuntime, resolve_device

        s = self.settings
        try:
            device = resolve_device(s.device)
        except ValueError as exc:
            raise StartupError(f"parameter device: {exc}") from None
        try:
            self._rt = PolicyRuntime.from_checkpoint(s.checkpoint or None, device=device)
        except CheckpointError as exc:
            raise StartupError(str(exc)) from None
        cfg = self._rt.config
        if s.window != cfg.window:
            raise StartupError(f"parameter window={s.window} does not match the checkpoint's window "
                               f"{cfg.window} ({self._rt.checkpoint_dir}); leave window at its default "
                               f"or pass -p window:={cfg.window}, or use a checkpoint built for {s.window}")
        # Limits: the runtime clamps to the checkpoint config's; the node clamps again to
        # its parameters (never wider than the checkpoint's).  Reverse speed is bounded
        # by max_linear too, so max_linear:=0 really means "never translate".
        self._max_linear = min(s.max_linear, cfg.max_linear)
        self._min_linear = max(cfg.min_linear, -s.max_linear)
        self._max_angular = min(s.max_angular, cfg.max_angular)

    def _init_state(self) -> None:
        self._instruction: str | None = None
        self._episode = 0
        self._frame = None                  # latest valid (H, W, 3) uint8 RGB view
        self._frame_seq = 0                 # increments per valid frame
        self._frame_time = None             # node-clock time the latest frame arrived
        self._used_seq = None               # seq of the frame last fed to the model
        self._last_result = None            # StepResult of the last model step (held between frames)
        self._phase = PHASE_IDLE
        self._idle_reason = "waiting for an instruction on /uesf/instruction"
        self._images_dropped = 0
        self._nonfinite_steps = 0
        self._step_errors = 0
        self._ticks = 0
        self._skipped_ticks = 0
        self._skipped_at_last_diag = 0
        self._errors_at_last_diag = 0
        self._last_tick_ns = None
        self._tick_times = deque(maxlen=RATE_TICKS)     # node-clock seconds
        self._inference_ms = deque(maxlen=STATS_STEPS)  # runtime-measured model time
        self._step_ms = deque(maxlen=STATS_STEPS)       # whole tick incl. publishing, steady clock
        self._step_ms_max_recent = 0.0                  # the longest tick since the last diagnostics

    def _create_io(self) -> None:
        s = self.settings
        if s.compressed:
            self._image_topic = "/camera/image_raw/compressed"
            self.create_subscription(CompressedImage, self._image_topic, self._on_compressed, CAMERA_QOS)
        else:
            self._image_topic = "/camera/image_raw"
            self.create_subscription(Image, self._image_topic, self._on_image, CAMERA_QOS)
        self.create_subscription(String, "/uesf/instruction", self._on_instruction, INSTRUCTION_QOS)
        self._cmd_pub = self.create_publisher(TwistStamped if s.stamped else Twist, "/cmd_vel", OUTPUT_DEPTH)
        self._phase_pub = self.create_publisher(String, "/uesf/phase", OUTPUT_DEPTH)
        self._router_pub = self.create_publisher(Float32MultiArray, "/uesf/router_weights", OUTPUT_DEPTH)
        self._path_pub = self.create_publisher(Path, "/uesf/waypoints", OUTPUT_DEPTH)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", OUTPUT_DEPTH)
        self._tick_timer = self.create_timer(s.period_s, self._on_tick)
        # Diagnostics on the steady clock: they keep coming while a sim clock is paused.
        self._diag_timer = self.create_timer(DIAG_PERIOD_S, self._publish_diagnostics,
                                             clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _log_startup(self) -> None:
        s, cfg, log = self.settings, self._rt.config, self.get_logger()
        log.info(f"checkpoint: {self._rt.checkpoint_dir}" + (" (shipped default)" if not s.checkpoint else ""))
        log.info(f"preset={cfg.preset} head={cfg.head} device={self._rt.device} window={cfg.window} "
                 f"history_stride={cfg.history_stride} "
                 f"waypoints={cfg.num_waypoints} dt={cfg.dt}")
        log.info(f"control {s.control_rate_hz:g} Hz, image timeout {s.image_timeout_s:g} s, limits "
                 f"v in [{self._min_linear:g}, {self._max_linear:g}] m/s, |omega| <= {self._max_angular:g} "
                 f"rad/s, cmd_vel {'TwistStamped' if s.stamped else 'Twist'}, frame {s.frame_id}")
        if abs(s.control_rate_hz * cfg.dt - 1.0) > 0.01:
            log.warning(f"control_rate_hz={s.control_rate_hz:g} but the checkpoint was trained at "
                        f"{1.0 / cfg.dt:g} Hz (dt={cfg.dt}); the window then spans a different time")
        if cfg.head == "single":
            log.info("single-head checkpoint: phase is 'unknown' and /uesf/router_weights is not published")
        if not cfg.trained:
            log.warning("*** UNTRAINED CHECKPOINT: random weights, the commands are meaningless. "
                        "Train one (ros2 run uesf_policy_node train) and pass -p checkpoint:=<dir> ***")
        log.info(f"uesf_policy ready: camera {self._image_topic}, instruction /uesf/instruction")

    # -- inputs -------------------------------------------------------------
    def _on_image(self, msg: Image) -> None:
        try:
            frame = image_to_rgb(msg.encoding, msg.height, msg.width, msg.step, msg.data)
        except BadImage as exc:
            self._drop_image(exc)
            return
        self._keep_frame(frame)

    def _on_compressed(self, msg: CompressedImage) -> None:
        try:
            frame = compressed_to_rgb(msg.data)
        except BadImage as exc:
            self._drop_image(exc)
            return
        self._keep_frame(frame)

    def _drop_image(self, exc: BadImage) -> None:
        self._images_dropped += 1
        self.get_logger().error(f"dropped image on {self._image_topic}: {exc} ({self._images_dropped} dropped "
                                "so far)", throttle_duration_sec=LOG_THROTTLE_S)

    def _keep_frame(self, frame: np.ndarray) -> None:
        self._frame = frame
        self._frame_seq += 1
        self._frame_time = self.get_clock().now()

    def _on_instruction(self, msg: String) -> None:
        text = msg.data.strip()
        if not text:
            self.get_logger().error("rejected empty instruction on /uesf/instruction: publish a non-empty "
                                    "instruction; the current episode is unchanged")
            return
        try:
            self._rt.reset(text)
        except ValueError as exc:
            self.get_logger().error(f"rejected instruction {text!r}: {exc}; the current episode is unchanged")
            return
        self._instruction = text
        self._episode += 1
        # Only a frame that arrives after the instruction enters the new window: the frame
        # held now may still show the previous episode's scene, and the first frame is
        # also the window's padding.  Until then the node is idle ("no model output yet").
        self._used_seq = self._frame_seq
        self._last_result = None
        self.get_logger().info(f"episode {self._episode}: new instruction {text!r} (window reset)")

    # -- control ------------------------------------------------------------
    def _on_tick(self) -> None:
        t0 = self.get_clock().now()
        wall0 = time.perf_counter()     # the step's own duration: the node clock may be sim time
        self._count_tick(t0)
        if self._instruction is None:
            self._go_idle("waiting for an instruction on /uesf/instruction")
            return
        if self._frame_time is None:
            self._go_idle(f"no image yet on {self._image_topic}")
            self.get_logger().warning(f"no image received yet on {self._image_topic}; holding zero velocity",
                                      throttle_duration_sec=LOG_THROTTLE_S)
            return
        # A negative age means sim time jumped back (the bridge restarts physics time per
        # episode, and frame 0 arrives just before its /clock): that frame is fresh.
        age = (t0 - self._frame_time).nanoseconds * 1e-9
        if age > self.settings.image_timeout_s:
            self._go_idle(f"no image for {age:.2f} s on {self._image_topic}")
            self.get_logger().warning(f"no image for {age:.2f} s (> image_timeout_s="
                                      f"{self.settings.image_timeout_s:g}) on {self._image_topic}; "
                                      "zero velocity, phase idle", throttle_duration_sec=LOG_THROTTLE_S)
            return
        if self._used_seq != self._frame_seq:
            self._used_seq = self._frame_seq
            frame = np.ascontiguousarray(self._frame)   # (H, W, 3) uint8 RGB
            try:
                result = self._rt.step(frame)
            except Exception as exc:  # a model failure must never leave the robot moving
                self._step_errors += 1
                self._last_result = None
                self._go_idle(f"model step failed: {exc}")
                self.get_logger().error(f"model step failed ({type(exc).__name__}: {exc}); zero velocity",
                                        throttle_duration_sec=LOG_THROTTLE_S)
                return
            self._last_result = result
            self._inference_ms.append(float(result.inference_ms))
        result = self._last_result      # no new frame: hold the last step's output
        if result is None:
            self._go_idle("no model output yet: waiting for the episode's first frame")
            return
        if not (result.finite and math.isfinite(result.v) and math.isfinite(result.omega)):
            self._nonfinite_steps += 1
            self._go_idle("non-finite model output")
            self.get_logger().error("non-finite model output (NaN/inf); publishing zero velocity "
                                    f"({self._nonfinite_steps} such ticks so far)",
                                    throttle_duration_sec=LOG_THROTTLE_S)
            return
        v, omega = clamp_command(result.v, result.omega, self._max_linear, self._max_angular,
                                 self._min_linear)
        self._publish_cmd(v, omega)
        self._publish_phase(result.phase)
        if result.router_weights is not None:
            self._publish_router(result.router_weights)
        self._publish_waypoints(result.waypoints)
        step_ms = (time.perf_counter() - wall0) * 1e3
        self._step_ms.append(step_ms)
        self._step_ms_max_recent = max(self._step_ms_max_recent, step_ms)

    def _count_tick(self, now) -> None:
        """Count this tick and the periods skipped since the previous one."""
        self._ticks += 1
        ns = now.nanoseconds
        if self._last_tick_ns is not None:
            elapsed = (ns - self._last_tick_ns) * 1e-9
            if elapsed < 0:             # sim time jumped back: restart the rate estimate
                self._tick_times.clear()
            self._skipped_ticks += max(0, round(elapsed / self.settings.period_s) - 1)
        self._last_tick_ns = ns
        self._tick_times.append(ns * 1e-9)

    def _go_idle(self, reason: str) -> None:
        self._idle_reason = reason
        self._publish_cmd(0.0, 0.0)
        self._publish_phase(PHASE_IDLE)

    # -- outputs ------------------------------------------------------------
    def _publish_cmd(self, v: float, omega: float) -> None:
        twist = Twist()
        twist.linear.x = v
        twist.angular.z = omega
        if self.settings.stamped:
            msg = TwistStamped()
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.header.frame_id = self.settings.frame_id
            msg.twist = twist
            self._cmd_pub.publish(msg)
        else:
            self._cmd_pub.publish(twist)

    def _publish_phase(self, phase: str) -> None:
        self._phase = phase
        self._phase_pub.publish(String(data=phase))

    def _publish_router(self, weights) -> None:
        msg = Float32MultiArray()
        msg.layout.dim = [MultiArrayDimension(label="p_seek,p_follow", size=2, stride=2)]
        msg.data = [float(weights[0]), float(weights[1])]
        self._router_pub.publish(msg)

    def _publish_waypoints(self, waypoints: np.ndarray) -> None:
        """(M, 3) x fwd [m], y left [m], theta ccw [rad] in the robot frame -> nav_msgs/Path."""
        path = Path()
        path.header.stamp = self.get_clock().now().to_msg()
        path.header.frame_id = self.settings.frame_id
        for x, y, theta in np.asarray(waypoints, dtype=float).reshape(-1, 3):
            pose = PoseStamped()
            pose.header = path.header
            pose.pose.position.x, pose.pose.position.y = float(x), float(y)
            q = yaw_to_quaternion(float(theta))
            (pose.pose.orientation.x, pose.pose.orientation.y,
             pose.pose.orientation.z, pose.pose.orientation.w) = q
            path.poses.append(pose)
        self._path_pub.publish(path)

    def _achieved_rate(self) -> float:
        t = self._tick_times
        return (len(t) - 1) / (t[-1] - t[0]) if len(t) >= 2 and t[-1] > t[0] else 0.0

    def _publish_diagnostics(self) -> None:
        cfg = self._rt.config
        skipped_recent = self._skipped_ticks - self._skipped_at_last_diag
        errors = self._nonfinite_steps + self._step_errors
        errors_recent = errors - self._errors_at_last_diag
        self._skipped_at_last_diag, self._errors_at_last_diag = self._skipped_ticks, errors
        level, problems = DIAG_OK, []
        if errors_recent:
            level = DIAG_ERROR
            problems.append(f"{errors_recent} ticks with non-finite output or a failed step")
        if skipped_recent:
            level = max(level, DIAG_WARN)
            problems.append(f"skipping ticks ({skipped_recent} in the last {DIAG_PERIOD_S:g} s): "
                            "steps take longer than the control period")
        if not cfg.trained:
            level = max(level, DIAG_WARN)
            problems.append("untrained checkpoint")
        if self._phase == PHASE_IDLE:
            problems.append(f"idle: {self._idle_reason}")
        last_ms = self._inference_ms[-1] if self._inference_ms else float("nan")
        p50 = statistics.median(self._inference_ms) if self._inference_ms else float("nan")
        step_p50 = statistics.median(self._step_ms) if self._step_ms else float("nan")
        step_max, self._step_ms_max_recent = self._step_ms_max_recent, 0.0
        values = {
            "inference_ms": f"{last_ms:.2f}",
            "inference_ms_p50": f"{p50:.2f}",
            "step_ms_p50": f"{step_p50:.2f}",
            "step_ms_max": f"{step_max:.2f}",
            "frames_in_window": str(self._rt.frames_in_window),
            "window": str(cfg.window),
            "history_stride": str(cfg.history_stride),
            "checkpoint": str(self._rt.checkpoint_dir),
            "preset": str(cfg.preset),
            "head": str(cfg.head),
            "trained": str(bool(cfg.trained)).lower(),
            "device": str(self._rt.device),
            "phase": self._phase,
            "episode": str(self._episode),
            "control_rate_hz": f"{self._achieved_rate():.2f}",
            "control_rate_hz_target": f"{self.settings.control_rate_hz:g}",
            "ticks": str(self._ticks),
            "skipped_ticks": str(self._skipped_ticks),
            "images_dropped": str(self._images_dropped),
            "nonfinite_steps": str(self._nonfinite_steps),
        }
        status = DiagnosticStatus(level=bytes([level]), name=DIAG_STATUS_NAME,
                                  message="; ".join(problems) or "ok",
                                  hardware_id=str(self._rt.device),
                                  values=[KeyValue(key=k, value=v) for k, v in values.items()])
        arr = DiagnosticArray(status=[status])
        arr.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(arr)

    def publish_stop(self) -> None:
        """Last words: zero velocity and phase idle, waiting briefly for the acks."""
        if self._cmd_pub is None:
            return
        self._tick_timer.cancel()
        self._go_idle("shutting down")
        try:
            self._cmd_pub.wait_for_all_acked(Duration(seconds=STOP_ACK_TIMEOUT_S))
        except Exception:  # noqa: BLE001 - best effort; the zero has been published
            pass
        self.get_logger().info("shutdown: published zero velocity")


# ---------------------------------------------------------------- entry point
def _configured_node() -> PolicyNode:
    node = PolicyNode()
    node.configure()
    return node


def main(args=None) -> int:
    return run(args, _configured_node, NODE_NAME)


if __name__ == "__main__":
    sys.exit(main())
