"""`ros2 run uesf_sim_bridge bridge`: the MuJoCo UESF world as a ROS 2 robot.

A thin adapter: parameters -> BridgeConfig, /cmd_vel -> SimEpisode.step,
simulation state -> standard messages (conversions.py).  The logic (episode
selection, watchdog, lockstep handshake, metrics) lives in bridge_core.py and
is plain Python.  See docs/bridge.md for topics, QoS, frames and the modes.

One module (~620 lines) on purpose: it is the one BridgeNode class, whose
parameter declarations (each with its range and description), publishers and
the realtime and lockstep callbacks share the node's state; split, one node's
callbacks would be spread over files that import each other.
"""
from __future__ import annotations

import gc
import hashlib
import os
import sys
import tempfile
import time
from pathlib import Path

import rclpy
from geometry_msgs.msg import PoseArray, PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import CameraInfo, Image, LaserScan
from std_msgs.msg import String

from ..task.metrics import FOLLOW_STEPS, SEEK_BUDGET
from ..world.robot import CAMERA_FORWARD, CAMERA_HEIGHT, HFOV_DEG
from ..world.scan import SCAN_PERIOD_S, LaserScanConfig
from ..world.world import MAX_RENDER_SIZE
from . import conversions as conv
from .bridge_core import (
    DEFAULT_CMD_TIMEOUT_S,
    DEFAULT_IMAGE_HEIGHT,
    DEFAULT_IMAGE_WIDTH,
    DEFAULT_INSTRUCTION_SETTLE_S,
    DEFAULT_LOCKSTEP_TIMEOUT_S,
    DEFAULT_POLICY_TIMEOUT_S,
    BridgeConfig,
    BridgeConfigError,
    CommandWatchdog,
    EpisodeSelectionError,
    LockstepGate,
    SimEpisode,
    release_freed_memory,
    select_episodes,
)

try:  # a ROS 2 install's, or the workspace's src/tf2_msgs (built by scripts/setup.sh)
    from geometry_msgs.msg import TransformStamped
    from tf2_msgs.msg import TFMessage
except ImportError:  # pragma: no cover - depends on the install
    TFMessage = None

NODE_NAME = "uesf_sim_bridge"
# Fast DDS participant profile the bridge loads unless the environment names
# one.  Why: Fast DDS's default shared-memory segment is 512 KiB, so a 640x480
# rgb8 frame (900 KiB) leaves shared memory for fragmented UDP, and a
# best-effort (sensor-data) subscriber such as the policy node then loses most
# frames; in lockstep that stalls the handshake.  A 16 MiB segment carries
# frames up to 1280x960 through shared memory; UDPv4 stays on for other hosts.
# The writer's segment is what counts: subscribers need no profile.
FASTDDS_PROFILE_XML = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>uesf_bridge_shm</transport_id>
      <type>SHM</type>
      <segment_size>16777216</segment_size>
      <maxMessageSize>8388608</maxMessageSize>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>uesf_bridge_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="uesf_bridge" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>uesf_bridge_shm</transport_id>
        <transport_id>uesf_bridge_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
"""
FASTDDS_PROFILE_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
# Lockstep: how often the wall-clock guard checks peers / timeouts [s].
GUARD_PERIOD_S = 0.02
# Lockstep: wall seconds to wait for a policy (a /cmd_vel publisher and a camera
# subscriber) before the first frame; afterwards it starts anyway and warns.
PEER_WAIT_WARN_S = 10.0
# Throttle for repeated log lines (non-finite commands, re-publishes) [s].
LOG_THROTTLE_S = 2.0
# Exit codes: bad parameter or episode file (at start-up); the run stopped early (policy gone).
EXIT_BAD_INPUT = 2
EXIT_RUN_FAILED = 1

# QoS, chosen per topic (docs/bridge.md).  The camera publisher is reliable so
# that both a sensor-data (best effort) subscriber and a reliable recorder match.
QOS_CAMERA = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
QOS_STATE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
QOS_CLOCK = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
QOS_INSTRUCTION = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Depth 10: a late subscriber still gets the last few start/end events.
QOS_EPISODE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
# /tf_static: latched, as tf2_ros's static broadcaster offers it.
QOS_TF_STATIC = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)
QOS_CMD = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)


# Topic-name parameters and their defaults (ros-interfaces.md); /clock and /tf
# keep their fixed names (every ROS 2 tool expects them there).
TOPIC_DEFAULTS = {
    "image_topic": "/camera/image_raw",
    "camera_info_topic": "/camera/camera_info",
    "odom_topic": "/odom",
    "instruction_topic": "/uesf/instruction",
    "gt_robot_topic": "/uesf/ground_truth/robot",
    "gt_people_topic": "/uesf/ground_truth/people",
    "episode_topic": "/uesf/episode",
    "cmd_vel_topic": "/cmd_vel",
    "scan_topic": "/scan",
}


class StartupError(Exception):
    """Start-up cannot go on; the message is the one line the user sees."""


def _float_range(lo: float, hi: float) -> list[FloatingPointRange]:
    return [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]


def _int_range(lo: int, hi: int) -> list[IntegerRange]:
    return [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]


class BridgeNode(Node):
    """Publishes camera, odom, clock, ground truth and episode events; drives the robot."""

    def __init__(self):
        super().__init__(NODE_NAME)
        self.cfg = self._read_parameters()
        try:
            self.specs = select_episodes(self.cfg)
        except EpisodeSelectionError as exc:
            raise StartupError(str(exc)) from None
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)

        t = self.topics
        self.pub_image = self.create_publisher(Image, t["image_topic"], QOS_CAMERA)
        self.pub_info = self.create_publisher(CameraInfo, t["camera_info_topic"], QOS_CAMERA)
        self.pub_odom = self.create_publisher(Odometry, t["odom_topic"], QOS_STATE)
        self.pub_clock = self.create_publisher(ClockMsg, "/clock", QOS_CLOCK)
        self.pub_instruction = self.create_publisher(String, t["instruction_topic"],
                                                     QOS_INSTRUCTION)
        self.pub_gt_robot = self.create_publisher(PoseStamped, t["gt_robot_topic"], QOS_STATE)
        self.pub_gt_people = self.create_publisher(PoseArray, t["gt_people_topic"], QOS_STATE)
        self.pub_episode = self.create_publisher(String, t["episode_topic"], QOS_EPISODE)
        # Reliable like the camera: both a sensor-data subscriber and a recorder match.
        self.pub_scan = self.create_publisher(LaserScan, t["scan_topic"], QOS_CAMERA)
        self.pub_tf = None
        if TFMessage is not None:
            self.pub_tf = self.create_publisher(TFMessage, "/tf", QOS_STATE)
            self.pub_tf_static = self.create_publisher(TFMessage, "/tf_static", QOS_TF_STATIC)
            self.pub_tf_static.publish(TFMessage(transforms=self._static_mounts()))
        else:
            self.get_logger().info(
                "tf2_msgs is not importable: /tf is skipped; /odom carries the same "
                f"{self.odom_frame} -> {self.base_frame} transform")

        cmd_topic = t["cmd_vel_topic"]
        self._cmd_topic = cmd_topic
        self.sub_cmd = self.create_subscription(
            TwistStamped if self.stamped else Twist, cmd_topic, self._on_cmd, QOS_CMD)

        self.watchdog = CommandWatchdog(self.cfg.cmd_timeout_s)
        self.gate = LockstepGate(self.cfg.lockstep_timeout_s, self.cfg.policy_timeout_s)
        self.failure = ""               # why the run stopped early ('' = it did not)
        self.sim_time_ns = 0            # physics time over the whole run (monotonic)
        self.episode: SimEpisode | None = None
        self.next_index = 0
        self.finished = False           # all episodes ran and their end events went out
        self.results: list[dict] = []
        self._frame = None              # latest rendered frame (H, W, 3) uint8
        self._prev_pose = None
        self._lockstep_phase = "wait_peers"   # wait_peers -> settle -> running
        self._phase_since = 0.0
        self._peer_warned = False

        self.get_logger().info(
            f"mode {self.cfg.mode}, {len(self.specs)} episode(s) "
            f"[{', '.join(s.episode_id for s in self.specs[:5])}"
            f"{', ...' if len(self.specs) > 5 else ''}], "
            f"camera {self.cfg.image_width}x{self.cfg.image_height}, "
            f"cmd_vel {'TwistStamped' if self.stamped else 'Twist'} on {cmd_topic}")
        if self.cfg.mode == "realtime":
            self._start_next_episode()
            # The control period is the world's physics step (0.1 s), scaled.
            period = self.episode.dt / self.cfg.real_time_factor
            self.timer = self.create_timer(period, self._realtime_tick, clock=self._steady)
        else:
            self._phase_since = self._now()
            self.timer = self.create_timer(GUARD_PERIOD_S, self._lockstep_guard,
                                           clock=self._steady)

    # --- parameters ---------------------------------------------------------
    def _declare(self, name, default, description, **ranges):
        # `-p real_time_factor:=2` (or `2` in YAML) is typed as an integer; an integer
        # is exact in a double, so it is promoted instead of refused.
        override = self._parameter_overrides.get(name)
        if isinstance(default, float) and override is not None \
                and override.type_ == Parameter.Type.INTEGER:
            self._parameter_overrides[name] = Parameter(name, Parameter.Type.DOUBLE,
                                                        float(override.value))
        return self.declare_parameter(
            name, default, ParameterDescriptor(description=description, **ranges)).value

    def _read_parameters(self) -> BridgeConfig:
        try:
            return self._read_parameters_unchecked()
        except ParameterException as exc:
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise StartupError(f"bad parameter: {first}") from None

    def _read_parameters_unchecked(self) -> BridgeConfig:
        d = self._declare
        self.topics = {name: d(name, default, f"topic name ({default} by default)")
                       for name, default in TOPIC_DEFAULTS.items()}
        self.stamped = d("stamped", False,
                         "subscribe to geometry_msgs/TwistStamped on /cmd_vel instead of Twist")
        self.camera_frame = d("camera_frame", "camera_optical",
                              "frame_id of images and camera_info (ROS optical convention)")
        self.odom_frame = d("odom_frame", "odom", "odometry frame (robot pose at episode start)")
        self.base_frame = d("base_frame", "base_link", "robot base frame (child of odom)")
        self.world_frame = d("world_frame", "world", "frame of the ground-truth poses")
        self.scan_frame = d("scan_frame", "base_scan", "frame_id of /scan (the lidar mount)")
        try:
            self.scan_config = LaserScanConfig(
                range_noise_std=d("scan_range_noise_std", 0.0,
                                  "Gaussian noise added to every /scan return [m]",
                                  floating_point_range=_float_range(0.0, 1.0)),
                dropout_prob=d("scan_dropout_prob", 0.0,
                               "probability that a /scan beam is dropped (NaN)",
                               floating_point_range=_float_range(0.0, 0.99)),
                seed=d("scan_seed", 0, "seed of the /scan noise and dropouts",
                       integer_range=_int_range(0, 2**31 - 1)))
        except ValueError as exc:
            raise StartupError(f"bad parameter: {exc}") from None
        episode_ids = self.declare_parameter(
            "episode_ids", "", ParameterDescriptor(
                description="episode ids to run, in order (as EpisodeSpec.episode_id prints "
                            "them): a string array, or one string with comma-separated ids",
                dynamic_typing=True)).value
        if isinstance(episode_ids, str):
            episode_ids = [e for e in episode_ids.split(",")]
        elif not isinstance(episode_ids, (list, tuple)) or \
                not all(isinstance(e, str) for e in episode_ids):
            raise StartupError("bad parameter: episode_ids must be a string array or a "
                               "comma-separated string of episode ids")
        try:
            return BridgeConfig(
                mode=d("mode", "realtime",
                       "realtime: physics paced by the wall clock; lockstep: one control step "
                       "per command answering the latest image (deterministic)"),
                real_time_factor=d("real_time_factor", 1.0,
                                   "realtime: simulated seconds per wall second",
                                   floating_point_range=_float_range(0.01, 100.0)),
                cmd_timeout_s=d("cmd_timeout_s", DEFAULT_CMD_TIMEOUT_S,
                                "realtime: no command for this long (wall s) -> the robot stops",
                                floating_point_range=_float_range(0.01, 60.0)),
                lockstep_timeout_s=d("lockstep_timeout_s", DEFAULT_LOCKSTEP_TIMEOUT_S,
                                     "lockstep: re-publish the latest image after this many "
                                     "wall seconds without a command",
                                     floating_point_range=_float_range(0.05, 600.0)),
                policy_timeout_s=d("policy_timeout_s", DEFAULT_POLICY_TIMEOUT_S,
                                   "lockstep: no command for the latest image for this many "
                                   "wall seconds -> the policy is gone: the episode ends with an "
                                   "error event and the bridge exits with code 1",
                                   floating_point_range=_float_range(0.1, 3600.0)),
                instruction_settle_s=d("instruction_settle_s", DEFAULT_INSTRUCTION_SETTLE_S,
                                       "lockstep: wall seconds between an episode's instruction "
                                       "and its first image",
                                       floating_point_range=_float_range(0.0, 10.0)),
                split=d("split", "test", "episode split: train, val or test"),
                setting=d("setting", "single", "episode setting: single or multi"),
                episode_index=d("episode_index", 0, "first generated episode index",
                                integer_range=_int_range(0, 10_000_000)),
                episode_ids=tuple(episode_ids),
                episode_file=d("episode_file", "",
                               "JSONL (one EpisodeSpec per line) or JSON list of EpisodeSpecs; "
                               "overrides split/setting/episode_index"),
                num_episodes=d("num_episodes", 1, "number of generated episodes to run",
                               integer_range=_int_range(1, 100_000)),
                seek_budget=d("seek_budget", SEEK_BUDGET,
                              "seek budget S_max in steps (the spec's 500; lower only for tests)",
                              integer_range=_int_range(1, 100_000)),
                follow_steps=d("follow_steps", FOLLOW_STEPS,
                               "following steps F after found (the spec's 200; lower only for "
                               "tests)", integer_range=_int_range(1, 100_000)),
                exit_on_done=d("exit_on_done", True,
                               "exit after the last episode's end event (else idle)"),
                image_width=d("image_width", DEFAULT_IMAGE_WIDTH, "camera width [px]",
                              integer_range=_int_range(1, 2 * MAX_RENDER_SIZE[1])),
                image_height=d("image_height", DEFAULT_IMAGE_HEIGHT, "camera height [px]",
                               integer_range=_int_range(1, 2 * MAX_RENDER_SIZE[0])),
            )
        except BridgeConfigError as exc:
            raise StartupError(f"bad parameter: {exc}") from None

    # --- helpers ------------------------------------------------------------
    def _now(self) -> float:
        """Wall-clock seconds (steady)."""
        return self._steady.now().nanoseconds / conv.NS_PER_S

    @property
    def hfov_deg(self) -> float:
        """The simulated camera's horizontal field of view [deg] (the robot's, 90)."""
        return float(HFOV_DEG)

    def destroy_node(self):
        if self.episode is not None:
            self.episode.close()
        super().destroy_node()

    # --- episodes -----------------------------------------------------------
    def _start_next_episode(self) -> bool:
        """Build the next episode and announce it; False when none is left."""
        if self.next_index >= len(self.specs):
            return False
        spec = self.specs[self.next_index]
        t0 = time.monotonic()
        # the last episode's world is gone by now: collect its reference cycles and hand its heap
        # pages back before the next world is built on top of them (bridge_core.release_freed_memory)
        gc.collect()
        release_freed_memory()
        self.episode = SimEpisode(spec, (self.cfg.image_height, self.cfg.image_width),
                                  seek_budget=self.cfg.seek_budget,
                                  follow_steps=self.cfg.follow_steps,
                                  number=self.next_index, total=len(self.specs),
                                  scan_config=self.scan_config)
        self.next_index += 1
        if self.sim_time_ns == 0:
            # Start the clock one control period after zero: a use_sim_time node reads
            # 0 until its first /clock and its timers first fire one period after
            # creation, so the policy's first tick coincides with the first frame.
            self.sim_time_ns = self.episode.dt_ns
        self._prev_pose = self.episode.start_pose
        self.pub_instruction.publish(String(data=spec.instruction))
        self.pub_episode.publish(conv.episode_event_msg(self.episode.start_event()))
        self.get_logger().info(
            f"episode {self.episode.number + 1}/{self.episode.total} {spec.episode_id} started "
            f"(built in {time.monotonic() - t0:.2f} s): {spec.instruction}")
        return True

    def _end_episode(self) -> None:
        ep = self.episode
        event = ep.end_event()
        self.results.append(event["metrics"])
        self.pub_episode.publish(conv.episode_event_msg(event))
        self.get_logger().info(
            f"episode {ep.number + 1}/{ep.total} {ep.spec.episode_id} ended: {event['outcome']} "
            f"after {ep.steps} steps")
        ep.close()
        self.episode = None
        self._frame = None

    def _policy_gone(self) -> None:
        """No command for policy_timeout_s: end the episode with an error event, stop the run."""
        ep = self.episode
        self.failure = (f"no command for the image at t={self.sim_time_ns / conv.NS_PER_S:.1f} s "
                        f"within policy_timeout_s={self.cfg.policy_timeout_s:g} s "
                        f"({self.gate.republished} re-publish(es)): the policy is gone")
        self.get_logger().error(f"lockstep: {self.failure}; ending episode {ep.spec.episode_id} "
                                "with an error event and exiting")
        event = ep.error_event(self.failure)
        self.results.append(event["metrics"])
        self.pub_episode.publish(conv.episode_event_msg(event))
        ep.close()
        self.episode = None
        self.finished = True

    def _finish(self) -> None:
        self.finished = True
        self.get_logger().info(
            f"all {len(self.specs)} episode(s) done"
            + ("; exiting" if self.cfg.exit_on_done else "; idling (exit_on_done is false)"))

    # --- publishing ---------------------------------------------------------
    def _publish_camera(self, with_clock: bool = True) -> None:
        """The latest frame and its camera_info (and the clock) at the current sim time."""
        h, w = self._frame.shape[:2]
        self.pub_image.publish(conv.image_msg(self._frame, self.sim_time_ns, self.camera_frame))
        self.pub_info.publish(conv.camera_info_msg(w, h, self.hfov_deg, self.sim_time_ns,
                                                   self.camera_frame))
        if with_clock:
            self.pub_clock.publish(conv.clock_msg(self.sim_time_ns))

    def _static_mounts(self) -> list:
        """base_link -> camera optical frame and base_link -> base_scan (for /tf_static)."""
        sc = self.scan_config
        return [conv.static_transform_msg(self.base_frame, self.camera_frame,
                                          (CAMERA_FORWARD, 0.0, CAMERA_HEIGHT),
                                          conv.OPTICAL_FROM_BASE_QUAT),
                conv.static_transform_msg(self.base_frame, self.scan_frame,
                                          (sc.mount_x, 0.0, sc.mount_height), (0.0, 0.0, 0.0, 1.0))]

    def _publish_scan(self) -> None:
        sc = self.scan_config
        self.pub_scan.publish(conv.laser_scan_msg(
            self.episode.scan(), sc.angle_min, sc.angle_increment, sc.range_min, sc.range_max,
            SCAN_PERIOD_S, self.sim_time_ns, self.scan_frame))

    def _publish_state(self) -> None:
        """Odometry, /tf, /scan and ground truth of the current state."""
        ep, t = self.episode, self.sim_time_ns
        pose = tuple(float(v) for v in ep.world.robot_pose())
        twist = conv.body_twist(self._prev_pose, pose, ep.dt) if self._prev_pose != pose \
            else (0.0, 0.0, 0.0)
        self._prev_pose = pose
        odom_pose = conv.relative_pose(ep.start_pose, pose)
        self.pub_odom.publish(conv.odometry_msg(odom_pose, twist, t, self.odom_frame,
                                                self.base_frame))
        if self.pub_tf is not None:
            tf = TransformStamped()
            tf.header.stamp = conv.stamp_from_ns(t)
            tf.header.frame_id = self.odom_frame
            tf.child_frame_id = self.base_frame
            tf.transform.translation.x, tf.transform.translation.y = odom_pose[0], odom_pose[1]
            tf.transform.rotation = conv.yaw_to_quaternion(odom_pose[2])
            self.pub_tf.publish(TFMessage(transforms=[tf]))
        self._publish_scan()
        self.pub_gt_robot.publish(conv.pose_stamped_msg(pose, t, self.world_frame))
        self.pub_gt_people.publish(conv.pose_array_msg(ep.world.people_poses(), t,
                                                       self.world_frame))


    # --- commands -----------------------------------------------------------
    def _on_cmd(self, msg) -> None:
        v, omega, finite = conv.command_from_msg(msg)
        if not finite:
            self.get_logger().error(
                f"non-finite command on {self._cmd_topic} (v={v}, omega={omega}): "
                "treated as stop", throttle_duration_sec=LOG_THROTTLE_S)
            v, omega = 0.0, 0.0
        if self.cfg.mode == "realtime":
            self.watchdog.update(v, omega, self._now())
            return
        stamp = conv.ns_from_stamp(msg.header.stamp) if isinstance(msg, TwistStamped) else None
        if self.episode is None or self._lockstep_phase != "running" or not self.gate.offer(stamp):
            return
        if self._step(v, omega):
            # The next episode (if any) was announced; its first frame follows after
            # instruction_settle_s, from the guard timer.
            self._lockstep_phase, self._phase_since = "settle", self._now()
            return
        self._publish_observation()

    def _publish_observation(self) -> None:
        """Frame k, its state, then the clock, so a use_sim_time policy's tick at t_k
        finds frame k already received (both modes use this order)."""
        self._frame = self.episode.frame()             # (H, W, 3) uint8 RGB
        self._publish_camera(with_clock=False)
        self._publish_state()
        self.gate.published(self.sim_time_ns, self._now())
        self.pub_clock.publish(conv.clock_msg(self.sim_time_ns))

    def _step(self, v: float, omega: float) -> bool:
        """One control step of the current episode; True when it ended.

        An ended episode publishes its end event and the next one (if any) is
        built and announced; ``finished`` is set after the last.
        """
        ep = self.episode
        done = ep.step(v, omega)
        self.sim_time_ns += ep.dt_ns
        if not done:
            return False
        del ep          # nothing here may hold the ended world when the next one is built
        self._end_episode()
        if not self._start_next_episode():
            self._finish()
        return True

    # --- realtime -----------------------------------------------------------
    def _realtime_tick(self) -> None:
        if self.episode is None:
            return
        if self._frame is None:           # first tick of an episode: show step 0
            self._publish_observation()
            return
        now = self._now()
        if self.watchdog.just_expired(now) and self.watchdog.last_time is not None:
            self.get_logger().warn(
                f"no command on {self._cmd_topic} for {self.cfg.cmd_timeout_s:.2f} s: "
                "stopping the robot")
        v, omega = self.watchdog.command(now)
        if self._step(v, omega):
            self._frame = None            # the next tick shows the new episode's step 0
            return
        self._publish_observation()

    # --- lockstep -----------------------------------------------------------
    def _peers_ready(self) -> bool:
        return (self.count_publishers(self._cmd_topic) > 0
                and self.pub_image.get_subscription_count() > 0)

    def _lockstep_guard(self) -> None:
        """Wall-clock side of lockstep: wait for a policy, pace episode starts, re-publish."""
        if self.finished:
            return
        now = self._now()
        if self._lockstep_phase == "wait_peers":
            if not self._peers_ready():
                if not self._peer_warned and now - self._phase_since > PEER_WAIT_WARN_S:
                    self._peer_warned = True
                    self.get_logger().warn(
                        f"lockstep: still no /cmd_vel publisher or camera subscriber after "
                        f"{PEER_WAIT_WARN_S:.0f} s; waiting for the policy node")
                return
            self._start_next_episode()
            self._lockstep_phase, self._phase_since = "settle", now
            return
        if self._lockstep_phase == "settle":
            if now - self._phase_since < self.cfg.instruction_settle_s or self.episode is None:
                return
            self._lockstep_phase = "running"
            self._publish_observation()
            return
        if self.gate.policy_gone(now):
            self._policy_gone()
            return
        if self.gate.due_republish(now):
            self.get_logger().warn(
                f"lockstep: no command for the image at t={self.sim_time_ns / conv.NS_PER_S:.1f} s "
                f"within {self.cfg.lockstep_timeout_s:.1f} s; re-publishing it "
                f"({self.gate.republished} re-publish(es) so far)",
                throttle_duration_sec=LOG_THROTTLE_S)
            self._publish_camera()


def use_bridge_fastdds_profile() -> str | None:
    """Point Fast DDS at FASTDDS_PROFILE_XML unless a profile or another RMW is configured.

    Must run before rclpy.init (Fast DDS reads the variable when the first
    participant is created).  The profile is written once per content to the
    temporary directory.  Returns its path, or None when not used.
    """
    if os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") != "rmw_fastrtps_cpp":
        return None
    if any(os.environ.get(v) for v in FASTDDS_PROFILE_VARS):
        return None
    digest = hashlib.sha256(FASTDDS_PROFILE_XML.encode()).hexdigest()[:12]
    path = Path(tempfile.gettempdir()) / f"uesf_bridge_fastdds_{digest}.xml"
    try:
        if not path.is_file() or path.read_text() != FASTDDS_PROFILE_XML:
            tmp = path.with_suffix(f".{os.getpid()}.tmp")
            tmp.write_text(FASTDDS_PROFILE_XML)
            tmp.replace(path)                   # atomic: parallel bridges never read half a file
    except OSError:
        return None                             # no writable temp dir: Fast DDS defaults
    os.environ[FASTDDS_PROFILE_VARS[0]] = str(path)
    return str(path)


def main(args=None) -> int:
    profile = use_bridge_fastdds_profile()
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = BridgeNode()
        if profile:
            node.get_logger().info(f"Fast DDS profile {profile} (16 MiB shared-memory segment "
                                   "for large frames)")
        while rclpy.ok() and not (node.finished and (node.cfg.exit_on_done or node.failure)):
            rclpy.spin_once(node, timeout_sec=0.1)
        if node.finished:
            # Let transient-local end events reach late subscribers before exit.
            deadline = time.monotonic() + 0.5
            while rclpy.ok() and time.monotonic() < deadline:
                rclpy.spin_once(node, timeout_sec=0.05)
        if node.failure:
            code = EXIT_RUN_FAILED
    except StartupError as exc:
        print(f"[{NODE_NAME}] error: {exc}", file=sys.stderr, flush=True)
        code = EXIT_BAD_INPUT
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # rclpy's SIGINT/SIGTERM handler shuts the context down; landing while spin_once
        # builds its wait set, that surfaces as RCLError ("context is not valid") rather
        # than ExternalShutdownException.  Only then is it a clean shutdown.
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
