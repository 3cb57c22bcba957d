"""A short synthetic camera clip over DDS: ``ros2 run uesf_bringup camera_clip``.

    ros2 run uesf_bringup camera_clip [--rate 30] [--seconds 6] [--size 640x480]
        [--instruction TEXT] [--compressed] [--no-wait]

Publishes an honest synthetic scene, drawn with OpenCV (no simulator, no
recorded data): the camera drives slowly down a corridor, and after a third of
the clip a person-like figure in a red top and dark trousers walks in from the
right and stops in the middle, swinging its legs.  Frames go to
/camera/image_raw (sensor_msgs/Image rgb8) or, with --compressed, JPEG to
/camera/image_raw/compressed; the instruction goes once to /uesf/instruction
(reliable, transient local, depth 1, so a policy that starts later still gets it).

This is the interim input of ``make demo`` and of benchmarks/bench_node_rate.py
until the MuJoCo bridge drives the policy.
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import cv2
import numpy as np

DEFAULT_INSTRUCTION = "Find the person in the red hoodie in the hallway and follow them."
DEFAULT_RATE_HZ = 30.0
DEFAULT_SECONDS = 6.0
DEFAULT_SIZE = (640, 480)               # (W, H), a robot-like camera
WAIT_SUBSCRIBER_S = 10.0                # --wait: how long to wait for a camera subscriber
JPEG_QUALITY = 90

# Scene (all fractions of the image size so any --size looks the same).
VANISH = (0.5, 0.42)                    # vanishing point (x, y)
FAR_HALF = (0.12, 0.10)                 # half size of the corridor's far end (x, y)
STRIPE_PERIOD_S = 1.0                   # floor stripes pass by once a second (the camera drives)
N_STRIPES = 6
PERSON_APPEARS = 1.0 / 3.0              # fraction of the clip at which the person enters
PERSON_WALK_S = 1.5                     # time to walk from the right edge to the middle
STEP_HZ = 1.8                           # leg swing frequency while walking
# RGB colours.
CEILING, FLOOR, FLOOR_STRIPE = (200, 205, 215), (150, 120, 90), (120, 95, 70)
WALL_LEFT, WALL_RIGHT, FAR_WALL, DOOR = (190, 180, 150), (175, 165, 140), (120, 130, 150), (90, 60, 40)
SKIN, HAIR, TOP, TROUSERS, SHOES = (205, 160, 130), (60, 40, 25), (200, 30, 35), (35, 35, 45), (20, 20, 20)


class CorridorScene:
    """Renders frame t of the clip: (H, W, 3) uint8 RGB.  Plain numpy + OpenCV."""

    def __init__(self, width: int, height: int, seconds: float):
        if width < 16 or height < 16:
            raise ValueError(f"--size {width}x{height} is too small: use at least 16x16")
        if seconds <= 0:
            raise ValueError(f"--seconds {seconds} must be > 0")
        self.w, self.h, self.seconds = width, height, seconds
        self.vx, self.vy = VANISH[0] * width, VANISH[1] * height
        fx, fy = FAR_HALF[0] * width, FAR_HALF[1] * height
        # Far end of the corridor: a rectangle around the vanishing point.
        self.far = np.array([[self.vx - fx, self.vy - fy], [self.vx + fx, self.vy - fy],
                             [self.vx + fx, self.vy + fy], [self.vx - fx, self.vy + fy]])
        self.near = np.array([[0, 0], [width, 0], [width, height], [0, height]], float)

    def _lerp_quad(self, a: float) -> np.ndarray:
        """The corridor cross-section at depth fraction a (0 = near frame edge, 1 = far end)."""
        return (1 - a) * self.near + a * self.far

    @staticmethod
    def _poly(img, pts, color) -> None:
        cv2.fillPoly(img, [np.round(pts).astype(np.int32)], color)

    def render(self, t: float) -> np.ndarray:
        img = np.empty((self.h, self.w, 3), np.uint8)
        n, f = self.near, self.far
        self._poly(img, [n[0], n[1], f[1], f[0]], CEILING)
        self._poly(img, [n[3], n[2], f[2], f[3]], FLOOR)
        self._poly(img, [n[0], f[0], f[3], n[3]], WALL_LEFT)
        self._poly(img, [n[1], f[1], f[2], n[2]], WALL_RIGHT)
        self._poly(img, f, FAR_WALL)
        # Floor stripes moving towards the camera: depth a = 1 / (1 + z), z decreasing with time.
        for i in range(N_STRIPES):
            z = (i + 1 - (t / STRIPE_PERIOD_S) % 1.0) * 1.5
            a0, a1 = 1 / (1 + z), 1 / (1 + z + 0.4)
            q0, q1 = self._lerp_quad(1 - a0), self._lerp_quad(1 - a1)
            self._poly(img, [q0[3], q0[2], q1[2], q1[3]], FLOOR_STRIPE)
        # A door on each wall, half way down.
        for side in (0, 1):
            q0, q1 = self._lerp_quad(0.55), self._lerp_quad(0.7)
            top, bot = (0, 3) if side == 0 else (1, 2)
            p0t, p0b = q0[top] + 0.35 * (q0[bot] - q0[top]), q0[bot]
            p1t, p1b = q1[top] + 0.35 * (q1[bot] - q1[top]), q1[bot]
            self._poly(img, [p0t, p1t, p1b, p0b], DOOR)
        self._draw_person(img, t)
        return img

    def _draw_person(self, img, t: float) -> None:
        t_in = t - PERSON_APPEARS * self.seconds
        if t_in < 0:
            return
        walk = min(t_in / PERSON_WALK_S, 1.0)                     # 0 at the right edge -> 1 in the middle
        cx = self.w * (1.05 - 0.55 * walk)
        feet_y = self.h * 0.78
        size = self.h * 0.45                                      # figure height [px]
        swing = math.sin(2 * math.pi * STEP_HZ * t_in) * 0.35 if walk < 1.0 else 0.0
        u = size / 8.0                                            # one "head unit"
        hip = np.array([cx, feet_y - 4 * u])
        for sgn in (-1, 1):                                       # legs, swinging opposite ways
            ang = sgn * swing
            foot = hip + 4 * u * np.array([math.sin(ang), math.cos(ang)])
            cv2.line(img, tuple(np.round(hip + [sgn * 0.4 * u, 0]).astype(int)),
                     tuple(np.round(foot).astype(int)), TROUSERS, max(1, int(0.7 * u)))
            cv2.circle(img, tuple(np.round(foot).astype(int)), max(1, int(0.4 * u)), SHOES, -1)
        x0, x1 = int(cx - 1.0 * u), int(cx + 1.0 * u)
        cv2.rectangle(img, (x0, int(feet_y - 7 * u)), (x1, int(hip[1])), TOP, -1)   # torso
        for sgn in (-1, 1):                                       # arms, swinging against the legs
            shoulder = np.array([cx + sgn * 1.1 * u, feet_y - 6.8 * u])
            hand = shoulder + 2.6 * u * np.array([math.sin(-sgn * swing), math.cos(swing)])
            cv2.line(img, tuple(np.round(shoulder).astype(int)), tuple(np.round(hand).astype(int)),
                     TOP, max(1, int(0.45 * u)))
        head = (int(cx), int(feet_y - 7.6 * u))
        cv2.circle(img, head, max(1, int(0.6 * u)), SKIN, -1)
        cv2.ellipse(img, head, (max(1, int(0.62 * u)), max(1, int(0.4 * u))), 0, 180, 360, HAIR, -1)


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size {text!r}: expected WIDTHxHEIGHT, e.g. 640x480") from None
    if not (16 <= w <= 8192 and 16 <= h <= 8192):
        raise argparse.ArgumentTypeError(f"--size {text!r}: each side must be 16..8192 px")
    return w, h


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ros2 run uesf_bringup camera_clip",
                                description="Publish a short synthetic corridor clip and an instruction.")
    p.add_argument("--rate", type=float, default=DEFAULT_RATE_HZ, help="frames per second (default 30)")
    p.add_argument("--seconds", type=float, default=DEFAULT_SECONDS, help="clip length [s] (default 6)")
    p.add_argument("--size", type=parse_size, default=DEFAULT_SIZE, help="WIDTHxHEIGHT (default 640x480)")
    p.add_argument("--instruction", default=DEFAULT_INSTRUCTION, help="text sent to /uesf/instruction")
    p.add_argument("--compressed", action="store_true",
                   help="publish JPEG sensor_msgs/CompressedImage on /camera/image_raw/compressed")
    p.add_argument("--no-wait", dest="wait", action="store_false",
                   help=f"start at once instead of waiting up to {WAIT_SUBSCRIBER_S:g} s for a camera subscriber")
    return p


def run_clip(opts: argparse.Namespace) -> int:
    """Publish the clip; 0 when it was sent in full."""
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import CompressedImage, Image
    from std_msgs.msg import String

    for flag, value in (("--rate", opts.rate), ("--seconds", opts.seconds)):
        if not (math.isfinite(value) and value > 0):      # NaN, inf, <= 0: one line, not a traceback
            print(f"camera_clip: {flag} {value} must be a finite number > 0", file=sys.stderr)
            return 2
    scene = CorridorScene(*opts.size, opts.seconds)
    node = rclpy.create_node("uesf_camera_clip")
    log = node.get_logger()
    topic = "/camera/image_raw/compressed" if opts.compressed else "/camera/image_raw"
    cam_pub = node.create_publisher(CompressedImage if opts.compressed else Image, topic, qos_profile_sensor_data)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    instr_pub = node.create_publisher(String, "/uesf/instruction", latched)
    try:
        if opts.wait:
            deadline = time.monotonic() + WAIT_SUBSCRIBER_S
            while cam_pub.get_subscription_count() == 0 and time.monotonic() < deadline:
                rclpy.spin_once(node, timeout_sec=0.1)
            if cam_pub.get_subscription_count() == 0:
                log.warning(f"no subscriber on {topic} after {WAIT_SUBSCRIBER_S:g} s; publishing anyway")
        instr_pub.publish(String(data=opts.instruction))
        log.info(f"instruction: {opts.instruction!r}")
        n_frames = max(1, int(round(opts.seconds * opts.rate)))
        log.info(f"publishing {n_frames} frames {opts.size[0]}x{opts.size[1]} at {opts.rate:g} Hz on {topic}")
        t_start = time.monotonic()
        for k in range(n_frames):
            # Absolute schedule: frame k is due at t_start + k / rate (no drift).
            delay = t_start + k / opts.rate - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            rgb = scene.render(k / opts.rate)                      # (H, W, 3) uint8 RGB
            stamp = node.get_clock().now().to_msg()
            if opts.compressed:
                ok, buf = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
                msg = CompressedImage(format="rgb8; jpeg compressed bgr8", data=buf.tobytes())
            else:
                msg = Image(height=rgb.shape[0], width=rgb.shape[1], encoding="rgb8", is_bigendian=0,
                            step=rgb.shape[1] * 3, data=rgb.tobytes())
            msg.header.stamp, msg.header.frame_id = stamp, "camera_optical"
            cam_pub.publish(msg)
        elapsed = time.monotonic() - t_start
        log.info(f"clip done: {n_frames} frames in {elapsed:.2f} s ({(n_frames - 1) / max(elapsed, 1e-9):.1f} Hz)")
        return 0
    finally:
        node.destroy_node()


def main(argv: list[str] | None = None) -> int:
    import rclpy
    from rclpy._rclpy_pybind11 import RCLError
    from rclpy.executors import ExternalShutdownException
    from rclpy.utilities import remove_ros_args

    argv = sys.argv if argv is None else argv
    opts = build_parser().parse_args(remove_ros_args(argv)[1:])
    rclpy.init(args=argv)
    try:
        return run_clip(opts)
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130
    except RCLError:   # the signal handler's shutdown landing while spin builds its wait set
        if rclpy.ok():
            raise
        return 130
    finally:
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
