"""Simulation state <-> standard ROS 2 messages, for the bridge node.

Pure functions over message types only: nothing here imports rclpy, so the
conversions are unit-tested without a ROS graph.

Frames (see docs/bridge.md):

- ``world``: the apartment frame the world and metrics use (x, y metres, yaw
  counter-clockwise about +z).  Ground truth is published in it.
- ``odom``: the robot's pose at the start of the episode.  ``odom -> base_link``
  is the robot pose relative to its start pose; /odom carries it.
- ``base_link``: x forward, y left, z up (REP 103).
- ``camera_optical``: the ROS optical convention (REP 103 "_optical"): z forward,
  x right, y down.  A MuJoCo camera looks along its local -z with +y up, so the
  MuJoCo camera frame is turned into the optical frame by a rotation of 180
  degrees about its x axis: (x, y, z)_optical = (x, -y, -z)_mujoco.  Relative to
  base_link the optical frame is the usual fixed rotation
  ``OPTICAL_FROM_BASE_QUAT`` (x, y, z, w) = (-0.5, 0.5, -0.5, 0.5): optical z =
  base x, optical x = -base y, optical y = -base z.

Time: physics time in integer nanoseconds (``sim_time_ns``) so stamps are exact
multiples of the control period and never drift from float rounding.
"""
from __future__ import annotations

import json
import math
from typing import Any, Iterable, Mapping

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, PoseArray, PoseStamped, Quaternion, TransformStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, LaserScan
from std_msgs.msg import String

from uesf_policy_node.conversions import yaw_to_quaternion as heading_quaternion

from ..task.metrics import wrap_angle

NS_PER_S = 1_000_000_000

# Rotation of the ROS optical frame in base_link (x, y, z, w): the standard
# "z forward, x right, y down" optical frame of a forward-looking camera.
OPTICAL_FROM_BASE_QUAT = (-0.5, 0.5, -0.5, 0.5)

# Rotation that takes a vector from the MuJoCo camera frame (looks along -z,
# +y up) to the ROS optical frame (looks along +z, +y down): 180 deg about x.
OPTICAL_FROM_MUJOCO_CAMERA = np.diag([1.0, -1.0, -1.0])

# Pinhole model without distortion (the simulated camera is ideal).
DISTORTION_MODEL = "plumb_bob"

# rgb8 has 3 channels of one byte each.
RGB8_CHANNELS = 3


def stamp_from_ns(sim_time_ns: int) -> Time:
    """Integer nanoseconds -> builtin_interfaces/Time."""
    if sim_time_ns < 0:
        raise ValueError(f"sim time must be >= 0 ns, got {sim_time_ns}")
    sec, nanosec = divmod(int(sim_time_ns), NS_PER_S)
    return Time(sec=sec, nanosec=nanosec)


def ns_from_stamp(stamp: Time) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def clock_msg(sim_time_ns: int) -> Clock:
    return Clock(clock=stamp_from_ns(sim_time_ns))


def yaw_to_quaternion(yaw: float) -> Quaternion:
    """Planar heading (rad, ccw about +z) -> unit quaternion message."""
    x, y, z, w = heading_quaternion(float(yaw))
    return Quaternion(x=x, y=y, z=z, w=w)


def quaternion_to_yaw(q: Quaternion) -> float:
    """Unit quaternion -> heading about +z (rad, in (-pi, pi])."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def image_msg(frame: np.ndarray, sim_time_ns: int, frame_id: str) -> Image:
    """(H, W, 3) uint8 RGB -> sensor_msgs/Image rgb8 (row-major, no padding)."""
    if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8 or frame.ndim != 3 \
            or frame.shape[2] != RGB8_CHANNELS or frame.shape[0] == 0 or frame.shape[1] == 0:
        shape = getattr(frame, "shape", None)
        dtype = getattr(frame, "dtype", type(frame).__name__)
        raise ValueError(f"expected an (H, W, 3) uint8 RGB frame, got shape {shape} dtype {dtype}")
    h, w = frame.shape[:2]
    msg = Image()
    msg.header.stamp = stamp_from_ns(sim_time_ns)
    msg.header.frame_id = frame_id
    msg.height = h
    msg.width = w
    msg.encoding = "rgb8"
    msg.is_bigendian = 0
    msg.step = w * RGB8_CHANNELS
    msg.data = np.ascontiguousarray(frame).tobytes()
    return msg


def intrinsics(width: int, height: int, hfov_deg: float) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) of an ideal pinhole camera with square pixels.

    fx = (W / 2) / tan(HFOV / 2); fy = fx (square pixels, so the vertical field
    of view follows from the aspect ratio).  The principal point is the image
    centre in the OpenCV/ROS convention where pixel centres sit at integer
    coordinates: cx = (W - 1) / 2, cy = (H - 1) / 2.
    """
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    if not 0.0 < hfov_deg < 180.0:
        raise ValueError(f"horizontal field of view must be in (0, 180) degrees, got {hfov_deg}")
    fx = 0.5 * width / math.tan(math.radians(hfov_deg) / 2.0)
    return fx, fx, (width - 1) / 2.0, (height - 1) / 2.0


def camera_info_msg(width: int, height: int, hfov_deg: float, sim_time_ns: int,
                    frame_id: str) -> CameraInfo:
    """sensor_msgs/CameraInfo of the ideal simulated camera (no distortion)."""
    fx, fy, cx, cy = intrinsics(width, height, hfov_deg)
    msg = CameraInfo()
    msg.header.stamp = stamp_from_ns(sim_time_ns)
    msg.header.frame_id = frame_id
    msg.width = int(width)
    msg.height = int(height)
    msg.distortion_model = DISTORTION_MODEL
    msg.d = [0.0] * 5
    msg.k = [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return msg


def pose_msg(x: float, y: float, yaw: float, z: float = 0.0) -> Pose:
    p = Pose()
    p.position.x, p.position.y, p.position.z = float(x), float(y), float(z)
    p.orientation = yaw_to_quaternion(yaw)
    return p


def pose_stamped_msg(pose_xyyaw: Iterable[float], sim_time_ns: int, frame_id: str) -> PoseStamped:
    x, y, yaw = (float(v) for v in pose_xyyaw)
    msg = PoseStamped()
    msg.header.stamp = stamp_from_ns(sim_time_ns)
    msg.header.frame_id = frame_id
    msg.pose = pose_msg(x, y, yaw)
    return msg


def pose_array_msg(poses: np.ndarray, sim_time_ns: int, frame_id: str) -> PoseArray:
    """(N, 3) x, y, yaw rows -> geometry_msgs/PoseArray (row order kept: 0 = target)."""
    arr = np.asarray(poses, dtype=float).reshape(-1, 3)  # (N, 3)
    msg = PoseArray()
    msg.header.stamp = stamp_from_ns(sim_time_ns)
    msg.header.frame_id = frame_id
    msg.poses = [pose_msg(x, y, yaw) for x, y, yaw in arr]
    return msg


def relative_pose(origin: Iterable[float], pose: Iterable[float]) -> tuple[float, float, float]:
    """``pose`` (world x, y, yaw) expressed in the frame of ``origin`` (world x, y, yaw)."""
    ox, oy, oyaw = (float(v) for v in origin)
    x, y, yaw = (float(v) for v in pose)
    dx, dy = x - ox, y - oy
    c, s = math.cos(oyaw), math.sin(oyaw)
    return c * dx + s * dy, -s * dx + c * dy, wrap_angle(yaw - oyaw)


def body_twist(prev: Iterable[float], cur: Iterable[float], dt: float) -> tuple[float, float, float]:
    """Measured (vx, vy, wz) in base_link from two world poses ``dt`` apart.

    The displacement is rotated into the body frame at the mid-point heading,
    which is exact for a constant-curvature arc's chord direction.  This is the
    velocity the robot actually achieved (walls stop it), not the command.
    """
    if dt <= 0.0:
        raise ValueError(f"dt must be > 0, got {dt}")
    px, py, pyaw = (float(v) for v in prev)
    x, y, yaw = (float(v) for v in cur)
    dyaw = wrap_angle(yaw - pyaw)
    mid = pyaw + 0.5 * dyaw
    dx, dy = x - px, y - py
    c, s = math.cos(mid), math.sin(mid)
    return (c * dx + s * dy) / dt, (-s * dx + c * dy) / dt, dyaw / dt


def odometry_msg(odom_pose: Iterable[float], twist_body: Iterable[float], sim_time_ns: int,
                 odom_frame: str, base_frame: str) -> Odometry:
    """nav_msgs/Odometry: pose of base_link in odom, twist in base_link (child frame)."""
    vx, vy, wz = (float(v) for v in twist_body)
    msg = Odometry()
    msg.header.stamp = stamp_from_ns(sim_time_ns)
    msg.header.frame_id = odom_frame
    msg.child_frame_id = base_frame
    msg.pose.pose = pose_msg(*odom_pose)
    msg.twist.twist.linear.x = vx
    msg.twist.twist.linear.y = vy
    msg.twist.twist.angular.z = wz
    # Simulated odometry is exact: zero covariance (ROS: 0 = known exactly).
    return msg


def laser_scan_msg(ranges: np.ndarray, angle_min: float, angle_increment: float,
                   range_min: float, range_max: float, scan_time: float, sim_time_ns: int,
                   frame_id: str) -> LaserScan:
    """(N,) ranges (REP 117: +inf no return, -inf too close, NaN invalid) -> LaserScan.

    All beams of a simulated scan are cast at the same instant: time_increment 0.
    """
    r = np.asarray(ranges, dtype=np.float32).reshape(-1)
    msg = LaserScan()
    msg.header.stamp = stamp_from_ns(sim_time_ns)
    msg.header.frame_id = frame_id
    msg.angle_min = float(angle_min)
    msg.angle_increment = float(angle_increment)
    msg.angle_max = float(angle_min + (len(r) - 1) * angle_increment)
    msg.time_increment = 0.0
    msg.scan_time = float(scan_time)
    msg.range_min = float(range_min)
    msg.range_max = float(range_max)
    msg.ranges = r.tolist()
    return msg


def static_transform_msg(parent: str, child: str, xyz: Iterable[float],
                         quat_xyzw: Iterable[float], sim_time_ns: int = 0) -> TransformStamped:
    """A fixed mount (for /tf_static): ``child`` at ``xyz`` in ``parent``, rotation (x, y, z, w)."""
    msg = TransformStamped()
    msg.header.stamp = stamp_from_ns(sim_time_ns)
    msg.header.frame_id = parent
    msg.child_frame_id = child
    t = msg.transform.translation
    t.x, t.y, t.z = (float(v) for v in xyz)
    q = msg.transform.rotation
    q.x, q.y, q.z, q.w = (float(v) for v in quat_xyzw)
    return msg


def command_from_msg(msg: Twist | TwistStamped) -> tuple[float, float, bool]:
    """Twist or TwistStamped -> (v, omega, finite).

    A differential-drive base uses linear.x and angular.z only.  ``finite`` is
    False when either value is NaN or infinite; the caller treats that as stop.
    """
    twist = msg.twist if isinstance(msg, TwistStamped) else msg
    v, omega = float(twist.linear.x), float(twist.angular.z)
    return v, omega, math.isfinite(v) and math.isfinite(omega)


def json_safe(value: Any) -> Any:
    """Numpy scalars/arrays, tuples, sets and non-finite floats -> plain JSON values.

    Non-finite floats become None (JSON has no NaN/inf; a strict parser rejects them).
    """
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, np.generic):
        return json_safe(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (bool, int, str)) or value is None:
        return value
    return str(value)


def episode_event_msg(event: Mapping[str, Any]) -> String:
    """An episode event dict -> std_msgs/String holding strict JSON."""
    if "event" not in event:
        raise ValueError("an episode event needs an 'event' key ('start' or 'end')")
    return String(data=json.dumps(json_safe(event), sort_keys=True, allow_nan=False))


def parse_episode_event(msg: String) -> dict:
    """std_msgs/String from /uesf/episode -> dict (ValueError if it is not an event)."""
    try:
        event = json.loads(msg.data)
    except json.JSONDecodeError as exc:
        raise ValueError(f"/uesf/episode message is not JSON: {exc}") from None
    if not isinstance(event, dict) or "event" not in event:
        raise ValueError("/uesf/episode message is not an event object with an 'event' key")
    return event
