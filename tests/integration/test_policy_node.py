"""`ros2 run uesf_policy_node policy` as a real process, over real DDS.

The node runs the shipped default checkpoint (or one derived from it).  The
test side is an rclpy node in this process that streams camera frames, publishes
instructions and records everything the policy node publishes.

To keep the file's runtime modest, one node process serves the ordered checks
of the first section (module fixture `policy`), ending with SIGTERM; the other
sections start their own process (stamped + compressed + SIGINT; start-up
errors; a NaN checkpoint at a rate the model cannot keep).
"""
from __future__ import annotations

import math
import shutil
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import Proc

pytestmark = pytest.mark.ros

# The test camera: small frames (the node resizes anyway), a little faster than
# the control rate like a real camera, a moving pattern so that frames differ.
CAMERA_HZ = 15.0
CAMERA_SIZE = (160, 120)                 # (W, H)
# Limits far inside the spec's, so that any moving model hits the clamp.
MAX_LINEAR, MAX_ANGULAR = 0.02, 0.01
CONTROL_HZ = 10.0
READY_TIMEOUT_S = 180.0                  # model load on a busy 2-core CPU
ACTIVE_PHASES = {"seek", "follow", "unknown"}
EPS = 1e-6
INSTRUCTION = "Find the tall woman in a red hoodie in the kitchen and follow her."


# ------------------------------------------------------------------ messages
def rgb_frame(k: int, w: int = CAMERA_SIZE[0], h: int = CAMERA_SIZE[1]) -> np.ndarray:
    """(H, W, 3) uint8: a colour gradient that shifts with the frame index k."""
    x = np.linspace(0, 255, w, dtype=np.float32)[None, :]
    y = np.linspace(0, 255, h, dtype=np.float32)[:, None]
    r = np.broadcast_to((x + 7 * k) % 256, (h, w))
    g = np.broadcast_to((y + 3 * k) % 256, (h, w))
    b = np.full((h, w), (40 * k) % 256, np.float32)
    return np.stack([r, g, b], axis=2).astype(np.uint8)


def image_msg(pixels: np.ndarray, encoding: str, step: int | None = None, data: bytes | None = None):
    from sensor_msgs.msg import Image

    h, w = pixels.shape[:2]
    channels = 1 if pixels.ndim == 2 else pixels.shape[2]
    msg = Image(height=h, width=w, encoding=encoding, is_bigendian=0)
    msg.step = step if step is not None else w * channels
    if data is None:
        rows = pixels.reshape(h, w * channels)
        if msg.step > w * channels:                       # row padding
            rows = np.pad(rows, ((0, 0), (0, msg.step - w * channels)))
        data = rows.tobytes()
    msg.data = data
    msg.header.frame_id = "camera_optical"
    return msg


def rgb_msg(k: int):
    return image_msg(rgb_frame(k), "rgb8")


def jpeg_msg(k: int):
    import cv2
    from sensor_msgs.msg import CompressedImage

    ok, buf = cv2.imencode(".jpg", rgb_frame(k)[..., ::-1])
    assert ok
    msg = CompressedImage(format="rgb8; jpeg compressed bgr8")
    msg.data = buf.tobytes()
    return msg


def diag_values(arr) -> tuple[int, dict] | None:
    """(level, {key: value}) of the uesf_policy status in a DiagnosticArray."""
    for st in arr.status:
        if st.name == "uesf_policy":
            return st.level[0] if isinstance(st.level, bytes) else int(st.level), \
                {kv.key: kv.value for kv in st.values}
    return None


# ------------------------------------------------------------------ test side
class Bus:
    """The test side of the conversation: publishers, recorders and a camera thread."""

    def __init__(self, node, stamped: bool = False):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import Twist, TwistStamped
        from nav_msgs.msg import Path as PathMsg
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
        from sensor_msgs.msg import CompressedImage, Image
        from std_msgs.msg import Float32MultiArray, String

        self.node = node
        self._lock = threading.Lock()
        self.msgs: dict[str, list] = {k: [] for k in ("cmd", "phase", "router", "path", "diag")}
        for key, typ, topic in (("cmd", TwistStamped if stamped else Twist, "/cmd_vel"),
                                ("phase", String, "/uesf/phase"),
                                ("router", Float32MultiArray, "/uesf/router_weights"),
                                ("path", PathMsg, "/uesf/waypoints"),
                                ("diag", DiagnosticArray, "/diagnostics")):
            node.create_subscription(typ, topic, self._recorder(key), 50)
        self.image_pub = node.create_publisher(Image, "/camera/image_raw", qos_profile_sensor_data)
        self.jpeg_pub = node.create_publisher(CompressedImage, "/camera/image_raw/compressed",
                                              qos_profile_sensor_data)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.instruction_pub = node.create_publisher(String, "/uesf/instruction", latched)
        self._String = String
        self.camera = None                     # callable(k) -> message, or None = camera off
        self.camera_pub = self.image_pub
        self.frames_sent = 0
        self._stop = threading.Event()
        self._executor = SingleThreadedExecutor(context=node.context)
        self._executor.add_node(node)
        self._threads = [threading.Thread(target=self._executor.spin, daemon=True),
                         threading.Thread(target=self._camera_loop, daemon=True)]
        for t in self._threads:
            t.start()

    def _recorder(self, key):
        def record(msg):
            with self._lock:
                self.msgs[key].append((time.monotonic(), msg))
        return record

    def _camera_loop(self):
        k = 0
        while not self._stop.wait(1.0 / CAMERA_HZ):
            make, pub = self.camera, self.camera_pub
            if make is not None:
                pub.publish(make(k))
                self.frames_sent += 1
                k += 1

    def instruct(self, text: str) -> None:
        self.instruction_pub.publish(self._String(data=text))

    def since(self, key: str, t0: float) -> list:
        with self._lock:
            return [m for t, m in self.msgs[key] if t >= t0]

    def last(self, key: str):
        with self._lock:
            return self.msgs[key][-1][1] if self.msgs[key] else None

    def wait_for(self, key: str, pred, timeout: float, t0: float | None = None):
        """The first message on `key` after t0 (default: now) for which pred(msg) is true."""
        t0 = time.monotonic() if t0 is None else t0
        deadline = time.monotonic() + timeout
        seen = 0
        while time.monotonic() < deadline:
            with self._lock:
                new = [m for t, m in self.msgs[key] if t >= t0][seen:]
            for m in new:
                if pred(m):
                    return m
            seen += len(new)
            time.sleep(0.05)
        return None

    def wait_diag(self, pred, timeout: float = 5.0):
        """The next uesf_policy diagnostics (level, values) satisfying pred(level, values)."""
        msg = self.wait_for("diag", lambda m: diag_values(m) is not None and pred(*diag_values(m)), timeout)
        return diag_values(msg) if msg is not None else None

    def wait_active(self, timeout: float = 60.0) -> bool:
        return self.wait_for("phase", lambda m: m.data in ACTIVE_PHASES, timeout) is not None

    def close(self):
        self._stop.set()
        self._executor.shutdown()
        for t in self._threads:
            t.join(5)


def make_bus_node():
    import os

    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    return ctx, rclpy.create_node(f"uesf_policy_test_{os.getpid()}_{time.monotonic_ns() % 10**6}", context=ctx)


def close_bus_node(ctx, node):
    import rclpy

    node.destroy_node()
    rclpy.try_shutdown(context=ctx)


def policy_cmd(ros2_cmd: str, **params) -> list[str]:
    args = [ros2_cmd, "run", "uesf_policy_node", "policy", "--ros-args"]
    for k, v in params.items():
        args += ["-p", f"{k}:={str(v).lower() if isinstance(v, bool) else v}"]
    return args


def start_policy(ros2_cmd, log: Path, **params) -> Proc:
    proc = Proc(policy_cmd(ros2_cmd, **params), log)
    if not proc.wait_for("uesf_policy ready", READY_TIMEOUT_S):
        out = proc.output()
        proc.stop()
        pytest.fail(f"policy node did not start:\n{out}")
    return proc


def stop_and_last_cmd(bus: Bus, proc: Proc, sig) -> tuple[int, object, str]:
    """Signal the node; (exit code, last /cmd_vel received, its whole log)."""
    rc = proc.stop(sig)
    time.sleep(0.5)                        # let the final messages arrive
    return rc, bus.last("cmd"), proc.output()


def is_zero(twist) -> bool:
    return all(getattr(twist.linear, a) == 0.0 and getattr(twist.angular, a) == 0.0 for a in "xyz")


@pytest.fixture(scope="module")
def checkpoint_config():
    """The shipped default checkpoint's config, read through the real runtime."""
    import torch

    torch.set_num_threads(1)
    from uesf_policy_node.runtime import PolicyRuntime

    rt = PolicyRuntime.from_checkpoint(None, device="cpu")
    return rt.config, rt.checkpoint_dir


# ======================================================= one process, many checks
@pytest.fixture(scope="module")
def bus():
    ctx, node = make_bus_node()
    b = Bus(node)
    yield b
    b.close()
    close_bus_node(ctx, node)


@pytest.fixture(scope="module")
def policy(bus, ros2_cmd, tmp_path_factory):
    bus.camera = rgb_msg
    proc = start_policy(ros2_cmd, tmp_path_factory.mktemp("policy") / "policy.log",
                        max_linear=MAX_LINEAR, max_angular=MAX_ANGULAR, control_rate_hz=CONTROL_HZ)
    yield proc
    proc.stop()


def test_no_instruction_means_idle_and_zero(bus, policy):
    time.sleep(0.5)
    t0 = time.monotonic()
    time.sleep(1.5)
    cmds, phases = bus.since("cmd", t0), bus.since("phase", t0)
    assert len(cmds) >= 5, f"only {len(cmds)} /cmd_vel in 1.5 s without an instruction"
    assert all(is_zero(c) for c in cmds)
    assert {p.data for p in phases} == {"idle"}


def test_empty_instruction_is_rejected(bus, policy):
    bus.instruct("   ")
    assert policy.wait_for("rejected empty instruction", 10), policy.output()
    t0 = time.monotonic()
    time.sleep(1.0)
    assert {p.data for p in bus.since("phase", t0)} == {"idle"}
    assert all(is_zero(c) for c in bus.since("cmd", t0))


def test_instruction_drives_the_model_within_limits(bus, policy, checkpoint_config):
    cfg, _ = checkpoint_config
    bus.instruct(INSTRUCTION)
    assert bus.wait_active(60), "no active phase after the instruction:\n" + policy.output()
    assert "episode 1" in policy.output()
    t0 = time.monotonic()
    time.sleep(3.0)
    t1 = time.monotonic()
    cmds = bus.since("cmd", t0)
    rate = len(cmds) / (t1 - t0)
    assert 0.5 * CONTROL_HZ <= rate <= 1.3 * CONTROL_HZ, f"/cmd_vel at {rate:.1f} Hz"
    for c in cmds:
        assert -MAX_LINEAR - EPS <= c.linear.x <= MAX_LINEAR + EPS
        assert abs(c.angular.z) <= MAX_ANGULAR + EPS
        assert c.linear.y == c.linear.z == c.angular.x == c.angular.y == 0.0
    assert any(not is_zero(c) for c in cmds), "the model never moved the robot"
    assert any(abs(c.linear.x) == MAX_LINEAR or abs(c.angular.z) == MAX_ANGULAR for c in cmds), \
        "no command at a limit: the clamp was never exercised"

    phases = {p.data for p in bus.since("phase", t0)}
    expected = {"unknown"} if cfg.head == "single" else {"seek", "follow"}
    assert phases and phases <= expected, phases

    routers = bus.since("router", t0)
    if cfg.head == "single":
        assert not routers
    else:
        assert len(routers) >= 10
        for r in routers:
            assert len(r.data) == 2
            assert abs(sum(r.data) - 1.0) < 1e-4 and min(r.data) >= 0.0

    paths = bus.since("path", t0)
    assert len(paths) >= 10
    for p in paths:
        assert p.header.frame_id == "base_link"
        assert len(p.poses) == cfg.num_waypoints
        for ps in p.poses:
            q = ps.pose.orientation
            assert q.x == q.y == 0.0 and abs(q.z ** 2 + q.w ** 2 - 1.0) < 1e-6
            assert math.isfinite(ps.pose.position.x) and math.isfinite(ps.pose.position.y)
    xs = [[ps.pose.position.x for ps in p.poses] for p in paths]
    assert np.ptp(np.asarray(xs)) > 0, "waypoints never change"


def test_diagnostics(bus, policy, checkpoint_config):
    cfg, ckpt_dir = checkpoint_config
    got = bus.wait_diag(lambda level, v: v.get("phase") in ACTIVE_PHASES, timeout=5)
    assert got is not None, "no /diagnostics with status uesf_policy"
    level, v = got
    for key in ("inference_ms", "inference_ms_p50", "frames_in_window", "checkpoint", "device", "phase",
                "skipped_ticks", "control_rate_hz", "trained", "step_ms_p50", "step_ms_max"):
        assert key in v, f"missing diagnostics key {key}: {sorted(v)}"
    assert Path(v["checkpoint"]).resolve() == Path(ckpt_dir).resolve()
    assert v["device"] == "cpu"
    assert v["trained"] == str(bool(cfg.trained)).lower()
    assert float(v["inference_ms"]) > 0 and float(v["inference_ms_p50"]) > 0
    # tick times on the steady clock (ticks without a new frame only republish, so the median may sit
    # below the model's): the longest tick of the second holds a model step
    assert float(v["step_ms_p50"]) > 0 and float(v["step_ms_max"]) >= float(v["step_ms_p50"]) * 0.5
    assert 1 <= int(v["frames_in_window"]) <= cfg.window
    assert 0.5 * CONTROL_HZ <= float(v["control_rate_hz"]) <= 1.3 * CONTROL_HZ
    if not cfg.trained:
        assert level >= 1, "an untrained checkpoint must report WARN"
    # (an untrained checkpoint's WARN is checked in test_stamped_compressed_and_sigint)


def test_new_instruction_resets_the_window(bus, policy):
    before = bus.wait_diag(lambda level, v: int(v["frames_in_window"]) >= 20, timeout=10)
    assert before is not None, "frames_in_window never reached 20"
    episode = int(before[1]["episode"])
    bus.instruct("Follow the short man with a blue cap.")
    after = bus.wait_diag(lambda level, v: int(v["episode"]) == episode + 1, timeout=5)
    assert after is not None, policy.output()
    assert int(after[1]["frames_in_window"]) < int(before[1]["frames_in_window"])
    assert f"episode {episode + 1}" in policy.output()


@pytest.mark.parametrize("encoding,size,step_pad", [
    ("bgr8", (320, 240), 0), ("mono8", (64, 48), 0), ("rgba8", (100, 75), 0), ("rgb8", (90, 60), 6)])
def test_other_encodings_and_sizes(bus, policy, encoding, size, step_pad):
    import cv2

    def make(k):
        rgb = rgb_frame(k, *size)
        px = {"bgr8": rgb[..., ::-1], "mono8": cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY),
              "rgba8": np.dstack([rgb, np.full(rgb.shape[:2], 255, np.uint8)]), "rgb8": rgb}[encoding]
        ch = 1 if px.ndim == 2 else px.shape[2]
        return image_msg(np.ascontiguousarray(px), encoding, step=size[0] * ch + step_pad)

    dropped_before = int(bus.wait_diag(lambda level, v: True)[1]["images_dropped"])
    bus.camera = make
    time.sleep(0.7)                       # longer than image_timeout_s: dropped frames would show
    t0 = time.monotonic()
    time.sleep(0.6)
    phases = {p.data for p in bus.since("phase", t0)}
    assert phases and phases <= ACTIVE_PHASES, phases    # phases came, and all were active
    assert int(bus.wait_diag(lambda level, v: True)[1]["images_dropped"]) == dropped_before
    bus.camera = rgb_msg


def test_bad_images_are_dropped_and_the_node_keeps_running(bus, policy):
    w, h = CAMERA_SIZE
    good = rgb_frame(0)
    bad = [
        lambda k: image_msg(good, "yuv422"),                                       # unknown encoding
        lambda k: image_msg(good, "rgb8", data=good.tobytes()[:-10]),              # short data
        lambda k: image_msg(good, "rgb8", data=good.tobytes() + b"\0" * 30),       # long data
        lambda k: image_msg(np.zeros((0, 0, 3), np.uint8), "rgb8", data=b""),       # zero size
        lambda k: image_msg(good, "rgb8", step=w * 3 * 2, data=good.tobytes()),    # step*height != len
        lambda k: image_msg(good, "rgb8", step=w * 3 - 3, data=good.tobytes()[:(w * 3 - 3) * h]),  # step < w*3
        lambda k: image_msg(np.zeros((1, 9000, 3), np.uint8), "rgb8"),             # 9000 px wide
    ]
    dropped_before = int(bus.wait_diag(lambda level, v: True)[1]["images_dropped"])
    sent_before = bus.frames_sent
    bus.camera = lambda k: bad[k % len(bad)](k)
    time.sleep(1.5)
    bus.camera = None
    n_bad = bus.frames_sent - sent_before
    time.sleep(0.2)
    assert policy.popen.poll() is None, "the node died on a bad image:\n" + policy.output()
    assert "dropped image" in policy.output()
    t0 = time.monotonic()
    time.sleep(1.0)
    assert len(bus.since("cmd", t0)) >= 5, "the node stopped publishing"
    assert all(is_zero(c) for c in bus.since("cmd", t0))
    dropped = int(bus.wait_diag(lambda level, v: True)[1]["images_dropped"]) - dropped_before
    assert dropped >= min(n_bad, len(bad)), (dropped, n_bad)
    bus.camera = rgb_msg
    assert bus.wait_active(10), "no recovery after bad images"


def test_image_timeout_stops_the_robot(bus, policy):
    assert bus.wait_active(10)
    bus.camera = None
    time.sleep(0.8)                        # > image_timeout_s (0.5 s) + one period
    t0 = time.monotonic()
    time.sleep(1.0)
    cmds = bus.since("cmd", t0)
    assert len(cmds) >= 5 and all(is_zero(c) for c in cmds)
    assert {p.data for p in bus.since("phase", t0)} == {"idle"}
    assert "no image for" in policy.output()
    bus.camera = rgb_msg
    assert bus.wait_active(10), "no recovery after the camera came back"


def test_sigterm_last_command_is_zero(bus, policy):
    assert bus.wait_for("cmd", lambda c: not is_zero(c), 10) is not None
    rc, last, out = stop_and_last_cmd(bus, policy, signal.SIGTERM)
    assert rc == 0, out
    assert last is not None and is_zero(last)
    assert bus.last("phase").data == "idle"
    assert "Traceback" not in out and "published zero velocity" in out


# ======================================================= stamped + compressed + SIGINT
def _peak_rss_mb(pid: int) -> int:
    """The process's peak resident memory (VmHWM) in MB."""
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) // 1024
    raise AssertionError(f"no VmHWM for pid {pid}")


def test_stamped_compressed_and_sigint(ros2_cmd, tmp_path, checkpoint_config, image_bombs):
    """Also: an untrained checkpoint (make_default_checkpoint's placeholder) is announced
    at start-up and keeps the diagnostics at WARN."""
    from uesf_policy_node.model.checkpoint import make_default_checkpoint
    cfg, _ = checkpoint_config
    untrained = make_default_checkpoint(tmp_path / "untrained", seed=0)
    ctx, node = make_bus_node()
    bus = Bus(node, stamped=True)
    try:
        bus.camera_pub, bus.camera = bus.jpeg_pub, jpeg_msg
        bus.instruct(INSTRUCTION)
        proc = start_policy(ros2_cmd, tmp_path / "policy.log", stamped=True, compressed=True,
                            frame_id="test_base", checkpoint=str(untrained))
        assert bus.wait_active(60), proc.output()
        assert "UNTRAINED CHECKPOINT" in proc.output()
        diag = bus.wait_diag(lambda level, v: v.get("trained") == "false", timeout=5)
        assert diag is not None and diag[0] >= 1, "an untrained checkpoint must report WARN"
        t0 = time.monotonic()
        time.sleep(1.5)
        cmds = bus.since("cmd", t0)
        assert len(cmds) >= 5
        for c in cmds:
            assert c.header.frame_id == "test_base"
            assert c.header.stamp.sec > 0
        assert any(not is_zero(c.twist) for c in cmds)
        paths = bus.since("path", t0)
        assert paths and all(p.header.frame_id == "test_base" and len(p.poses) == cfg.num_waypoints
                             for p in paths)
        # Undecodable bytes are dropped, the node carries on.
        from sensor_msgs.msg import CompressedImage
        bus.camera = lambda k: CompressedImage(format="jpeg", data=b"\xff\xd8 not a jpeg")
        assert proc.wait_for("not decoded", 10), proc.output()
        bus.camera = jpeg_msg
        assert bus.wait_active(10)
        # Decompression bombs (a 30 KB PNG of 16000^2 px, 1.4 GB decoded; a JPEG whose
        # header claims 20000^2): dropped from the header, memory stays flat, node runs on.
        hwm_before = _peak_rss_mb(proc.popen.pid)
        sent = bus.frames_sent
        bus.camera = lambda k: CompressedImage(format="png" if k % 2 else "jpeg",
                                               data=image_bombs["png" if k % 2 else "jpeg"])
        assert proc.wait_for("decompression bomb", 10), proc.output()
        time.sleep(1.0)
        assert bus.frames_sent - sent >= 4
        assert proc.popen.poll() is None, proc.output()
        assert _peak_rss_mb(proc.popen.pid) - hwm_before < 100, "a bomb was decoded"
        bus.camera = jpeg_msg
        assert bus.wait_active(10)
        assert bus.wait_for("cmd", lambda c: not is_zero(c.twist), 10) is not None
        rc, last, out = stop_and_last_cmd(bus, proc, signal.SIGINT)
        assert rc == 0, out
        assert last is not None and is_zero(last.twist) and last.header.frame_id == "test_base"
        assert "Traceback" not in out
    finally:
        bus.close()
        close_bus_node(ctx, node)


# ======================================================= start-up errors
def test_bad_checkpoints_and_parameters_exit_with_one_line(ros2_cmd, tmp_path, checkpoint_config):
    _, default_dir = checkpoint_config
    empty = tmp_path / "empty"
    empty.mkdir()
    garbage = tmp_path / "garbage"
    shutil.copytree(default_dir, garbage)
    (garbage / "config.json").write_text("{ this is not json")
    no_weights = tmp_path / "no_weights"
    shutil.copytree(default_dir, no_weights)
    (no_weights / "model.safetensors").unlink()
    cases = {
        "missing": dict(checkpoint=str(tmp_path / "does_not_exist")),
        "empty": dict(checkpoint=str(empty)),
        "garbage": dict(checkpoint=str(garbage)),
        "no_weights": dict(checkpoint=str(no_weights)),
        "window": dict(window=16),
        "timeout": dict(image_timeout_s=0.01),
        "device": dict(device="tpu"),
        "wrong_type": dict(control_rate_hz="fast"),
        "out_of_range": dict(max_linear=5.0),
    }
    # All at once: each one pays for importing torch, so this is the cheap way.
    procs = {name: Proc(policy_cmd(ros2_cmd, **p), tmp_path / f"{name}.log") for name, p in cases.items()}
    outputs = {}
    for name, proc in procs.items():
        proc.popen.wait(READY_TIMEOUT_S)
        rc = proc.stop()
        outputs[name] = out = proc.output()
        lines = [line for line in out.splitlines() if line.strip()]
        assert rc != 0, f"{name}: exit code 0\n{out}"
        assert "Traceback" not in out, f"{name}:\n{out}"
        assert len(lines) == 1, f"{name}: expected one line, got:\n{out}"
        assert "start-up failed" in lines[0]
    assert str(tmp_path / "does_not_exist") in outputs["missing"]
    assert "config.json" in outputs["empty"] and "config.json" in outputs["garbage"]
    assert "model.safetensors" in outputs["no_weights"]
    assert "window=16" in outputs["window"] and "window:=32" in outputs["window"]
    assert "image_timeout_s" in outputs["timeout"]
    assert "device" in outputs["device"]
    assert "control_rate_hz" in outputs["wrong_type"] and "10.0" in outputs["wrong_type"]
    assert "max_linear" in outputs["out_of_range"] and "range" in outputs["out_of_range"]
    print("\n".join(f"{k}: {v.strip()}" for k, v in outputs.items()))


# ======================================================= non-finite output, skipped ticks
def nan_checkpoint(default_dir: Path, dest: Path) -> Path:
    """A copy of the default checkpoint whose floating-point weights are all NaN."""
    from safetensors import safe_open
    from safetensors.numpy import save_file

    shutil.copytree(default_dir, dest)
    src = dest / "model.safetensors"
    with safe_open(str(src), framework="numpy") as f:
        meta = f.metadata()
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    for k, t in tensors.items():
        if np.issubdtype(t.dtype, np.floating):
            tensors[k] = np.full_like(t, np.nan)
    save_file(tensors, str(src), metadata=meta)
    return dest


def test_nonfinite_output_gives_zero_and_slow_steps_skip_ticks(ros2_cmd, tmp_path, checkpoint_config):
    _, default_dir = checkpoint_config
    ckpt = nan_checkpoint(Path(default_dir), tmp_path / "nan_ckpt")
    rate = 1000     # period 1 ms: far shorter than one model step; an int (-p x:=1000) is taken as a double
    ctx, node = make_bus_node()
    bus = Bus(node)
    try:
        bus.camera = rgb_msg
        bus.instruct(INSTRUCTION)
        proc = start_policy(ros2_cmd, tmp_path / "policy.log", checkpoint=str(ckpt), control_rate_hz=rate)
        assert proc.wait_for("non-finite model output", 30), proc.output()
        t0 = time.monotonic()
        time.sleep(1.5)
        cmds = bus.since("cmd", t0)
        assert cmds and all(is_zero(c) for c in cmds)
        assert not bus.since("path", t0) and not bus.since("router", t0)
        level, v = bus.wait_diag(lambda level, v: int(v["nonfinite_steps"]) > 0, timeout=5)
        assert level == 2, "non-finite output must report ERROR"
        assert float(v["inference_ms_p50"]) > 1000.0 / rate, v   # the premise: steps overrun
        assert int(v["skipped_ticks"]) > 0, v
        assert float(v["control_rate_hz"]) < rate
        rc, last, out = stop_and_last_cmd(bus, proc, signal.SIGINT)
        assert rc == 0 and is_zero(last), out
    finally:
        bus.close()
        close_bus_node(ctx, node)


# ======================================================= use_sim_time: one command per clock step
def test_sim_time_one_command_per_clock_step(ros2_cmd, tmp_path):
    """With use_sim_time the control timer follows /clock: one step of 1/rate -> one command,
    stamped with the simulated time (what the bridge's lockstep mode relies on)."""
    from rosgraph_msgs.msg import Clock

    ctx, node = make_bus_node()
    bus = Bus(node, stamped=True)
    clock_pub = node.create_publisher(Clock, "/clock", 10)

    def tick(t: float, k: int) -> None:
        msg = rgb_msg(k)
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(t), int(round((t % 1) * 1e9))
        bus.image_pub.publish(msg)
        clock = Clock()
        clock.clock = msg.header.stamp
        clock_pub.publish(clock)

    try:
        bus.instruct(INSTRUCTION)
        proc = start_policy(ros2_cmd, tmp_path / "policy.log", use_sim_time=True, stamped=True)
        t, k = 100.0, 0
        while bus.wait_for("phase", lambda m: m.data in ACTIVE_PHASES, 0.3) is None:  # discovery
            k += 1
            t += 1.0 / CONTROL_HZ
            tick(t, k)
            assert k < 200, "no active phase under sim time:\n" + proc.output()
        time.sleep(0.3)
        counts, stamps = [], []
        for _ in range(15):
            k += 1
            t = round(t + 1.0 / CONTROL_HZ, 6)
            t0 = time.monotonic()
            tick(t, k)
            bus.wait_for("cmd", lambda c: True, 3.0, t0=t0)
            time.sleep(0.15)                          # a second command would arrive by now
            cmds = bus.since("cmd", t0)
            counts.append(len(cmds))
            stamps += [c.header.stamp.sec + c.header.stamp.nanosec * 1e-9 for c in cmds]
        assert counts == [1] * len(counts), counts
        assert all(abs(s - round(s, 1)) < 1e-6 and 100.0 < s <= t + 1e-6 for s in stamps), stamps
        assert stamps == sorted(stamps)
        rc, last, out = stop_and_last_cmd(bus, proc, signal.SIGINT)
        assert rc == 0 and is_zero(last.twist), out
    finally:
        bus.close()
        close_bus_node(ctx, node)
