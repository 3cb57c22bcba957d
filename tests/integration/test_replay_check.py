"""Replay regression.  The shipped episode bags (bags/, recorded through the real
bridge, policy node and recorder) are replay-checked; bags/single is also played
over DDS into a fresh policy node while the real recorder records it, and
replay_check must reproduce that node exactly; a changed checkpoint must be
flagged with the first divergence; bad input gets one line."""
from __future__ import annotations

import bisect
import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import REPO
from uesf_bringup.bags import BagReader, BagWriter, QosSpec, checkpoint_hash

INSTRUCTION = "Find the woman with a green backpack in the kitchen and follow her."
SIZE = 128                 # the tiny checkpoint's input size
PERIOD_NS = 100_000_000    # 10 Hz camera = control rate
# Frames sit half a period off the control-tick grid so that no frame arrives
# at the same instant as a tick (that would make "which frame did the tick
# see" a race in any recording, not only here).
OFFSET_NS = PERIOD_NS // 2
FRAMES_BEFORE, GAP_FRAMES, FRAMES_AFTER = 25, 9, 15   # 0.9 s dropout > image_timeout_s


def _frame(i: int) -> np.ndarray:
    """A synthetic (SIZE, SIZE, 3) scene: floor, wall and a person-like blob moving."""
    img = np.zeros((SIZE, SIZE, 3), np.uint8)
    img[: SIZE // 2] = (180, 170, 150)
    img[SIZE // 2:] = (90, 70, 50)
    x = 10 + (3 * i) % (SIZE - 30)
    img[40:100, x:x + 14] = (200, 30, 40)
    img[28:40, x + 2:x + 12] = (230, 190, 160)
    return img


def make_camera_bag(path: Path) -> Path:
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Image
    from std_msgs.msg import String
    w = BagWriter(path)
    w.add_topic("/uesf/instruction", "std_msgs/msg/String", [QosSpec.for_class("latched")])
    w.add_topic("/camera/image_raw", "sensor_msgs/msg/Image", [QosSpec.for_class("sensor")])
    w.write("/uesf/instruction", OFFSET_NS, serialize_message(String(data=INSTRUCTION)))
    k = 0
    for i in range(FRAMES_BEFORE + GAP_FRAMES + FRAMES_AFTER):
        if FRAMES_BEFORE <= i < FRAMES_BEFORE + GAP_FRAMES:
            continue                                  # camera dropout
        m = Image(height=SIZE, width=SIZE, encoding="rgb8", step=3 * SIZE,
                  data=_frame(i).tobytes())
        m.header.stamp.sec, m.header.stamp.nanosec = divmod((i + 1) * PERIOD_NS + OFFSET_NS, 10**9)
        m.header.frame_id = "camera_optical"
        w.write("/camera/image_raw", (i + 1) * PERIOD_NS + OFFSET_NS, serialize_message(m))
        k += 1
    w.close()
    return path


def _ros2(*args):
    return [shutil.which("ros2"), *args]


def _start(args, log: Path):
    fh = open(log, "wb")
    return subprocess.Popen(args, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True), fh


def _stop(p, sig=signal.SIGINT, timeout=20):
    if p.poll() is None:
        os.killpg(p.pid, sig)
        try:
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(5)
    return p.returncode


def _wait_log(log: Path, text: str, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if text in log.read_text(errors="replace"):
            return True
        time.sleep(0.1)
    return False


SHIPPED = sorted(p for p in (REPO / "bags").glob("*") if (p / "metadata.yaml").exists())
SINGLE = REPO / "bags" / "single"


def _require_fresh(bag: Path) -> None:
    if not (bag / "metadata.yaml").exists():
        pytest.fail(f"{bag} is missing: bash bags/regenerate.sh (bags/README.md)")
    if BagReader(bag).custom_data.get("checkpoint_sha256") != checkpoint_hash(_default_ckpt()):
        pytest.fail(f"{bag.name} was recorded with another checkpoint than the shipped default: "
                    "regenerate bags/ (bash bags/regenerate.sh, bags/README.md)")


@pytest.fixture(scope="module")
def node_bag(tmp_path_factory):
    """bags/single played over DDS (camera, instruction and the bridge's recorded
    /clock, at half speed) into a fresh policy node (use_sim_time), whose outputs
    the real recorder records."""
    _require_fresh(SINGLE)
    tmp = tmp_path_factory.mktemp("replay_check")
    rec_bag = tmp / "again"
    logs = {n: tmp / f"{n}.log" for n in ("policy", "record")}
    policy, fp = _start(_ros2("run", "uesf_policy_node", "policy", "--ros-args",
                              "-p", "use_sim_time:=true"), logs["policy"])
    record, fr = _start(_ros2("run", "uesf_bringup", "record", "--out", str(rec_bag),
                              "--topics", "/camera/image_raw", "/uesf/instruction", "/clock",
                              "/cmd_vel", "/uesf/phase", "/uesf/router_weights",
                              "/uesf/waypoints",
                              "--meta", f"checkpoint_sha256={checkpoint_hash(_default_ckpt())}"),
                        logs["record"])
    try:
        assert _wait_log(logs["policy"], "uesf_policy ready", 120), logs["policy"].read_text()
        for topic in ("/cmd_vel", "/uesf/phase", "/uesf/router_weights", "/uesf/waypoints"):
            assert _wait_log(logs["record"], f"subscribed {topic} ", 60), logs["record"].read_text()
        replay = subprocess.run(_ros2("run", "uesf_bringup", "replay", str(SINGLE), "--topics",
                                      "/camera/image_raw", "/uesf/instruction", "/clock",
                                      "--rate", "0.5", "--wait-subscribers", "2",
                                      "--delay", "0.5"),
                                capture_output=True, text=True, timeout=300)
        assert replay.returncode == 0, replay.stderr
        time.sleep(1.0)
    finally:
        _stop(policy)
        rc = _stop(record)
        fp.close()
        fr.close()
    assert rc == 0, logs["record"].read_text()
    return rec_bag


def _default_ckpt() -> Path:
    import uesf_policy_node
    return Path(uesf_policy_node.__file__).parent / "default_checkpoint"


def _check(*args):
    return subprocess.run(_ros2("run", "uesf_bringup", "replay_check", *map(str, args)),
                          capture_output=True, text=True, timeout=300)


@pytest.mark.ros
@pytest.mark.slow
def test_bag_played_into_a_policy_node_is_reproduced(node_bag):
    out = _check(node_bag)
    assert out.returncode == 0, out.stdout + out.stderr + f"message counts: {BagReader(node_bag).counts}"
    assert "OK" in out.stdout and "note:" not in out.stdout
    steps = int(out.stdout.split(" model steps")[0].rsplit("(", 1)[1])
    frames = BagReader(SINGLE).counts["/camera/image_raw"]
    assert frames >= steps >= frames // 3, out.stdout   # a loaded CPU makes the node skip some

    phases = [m.decode().data for m in BagReader(node_bag).messages(["/uesf/phase"])]
    assert sum(p != "idle" for p in phases) > 10, phases
    # Commands need not equal the bag's own: which frame a tick sees depends on
    # whether the frame or the clock message arrives first (both replayed at
    # once); replay_check reproduces whatever the node did, exactly.


@pytest.mark.slow
def test_replay_check_flags_a_changed_model(tmp_path):
    from safetensors.torch import load_file, save_file
    _require_fresh(SINGLE)
    bag = SINGLE
    ckpt = tmp_path / "ckpt"
    shutil.copytree(_default_ckpt(), ckpt)
    weights = load_file(ckpt / "model.safetensors")
    # Perturb the last layer of every action head: a "model change".
    for name in weights:
        if name.endswith("bias") and "head" in name:
            weights[name] = weights[name] + 0.05
    save_file(weights, ckpt / "model.safetensors")
    out = _check(bag, "--checkpoint", ckpt)
    assert out.returncode == 1, out.stdout + out.stderr
    assert "first divergence at t=" in out.stdout and "expected" in out.stdout
    assert "note: the bag was recorded with checkpoint" in out.stdout


def test_replay_check_bad_inputs(tmp_path):
    cam = make_camera_bag(tmp_path / "camera")      # no /cmd_vel: no node ran
    for args, needle in (((cam,), "has no /cmd_vel"), ((tmp_path / "nope",), "does not exist"),
                         ((cam, "--tolerance", "-1"), "tolerance"),
                         ((SINGLE, "--checkpoint", tmp_path), "checkpoint")):
        out = _check(*args)
        assert out.returncode == 2, out.stdout + out.stderr
        lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and needle in lines[0], out.stderr


def test_shipped_bags_replay_check():
    assert {p.name for p in SHIPPED} >= {"single", "multi", "dropout"}, \
        "bags/ lacks its episode bags: bash bags/regenerate.sh"
    for bag in SHIPPED:
        meta = json.loads((bag / "custom_data.json").read_text())
        if meta.get("checkpoint_sha256") != checkpoint_hash(_default_ckpt()):
            pytest.fail(f"{bag.name} was recorded with another checkpoint than the shipped "
                        "default: regenerate bags/ (bash bags/regenerate.sh, bags/README.md)")
    from uesf_bringup.bags.replay_check import check_bag  # in-process: one torch start-up
    for bag in SHIPPED:
        report = check_bag(bag)
        assert report.ok, f"{bag.name}: {report.divergence.line()}"
        assert report.steps > 10 and not report.checkpoint_note, report
        if bag.name == "dropout":
            assert report.idle_ticks >= 5, report    # the dead camera made the node idle



def test_shipped_bags_carry_the_scan_and_the_transforms():
    """An independent reader (rosbags, the message definitions from the bag itself) finds /scan,
    /tf and /tf_static in every shipped bag, as ros-interfaces.md lists them, so RViz or Foxglove
    can place the camera, the base and the scan when the bag is played."""
    from rosbags.highlevel import AnyReader
    for bag in SHIPPED:
        with AnyReader([bag]) as reader:
            by_topic = {c.topic: c for c in reader.connections}
            assert {"/scan", "/tf", "/tf_static"} <= by_topic.keys(), f"{bag.name}: bash bags/regenerate.sh"
            steps = by_topic["/odom"].msgcount
            assert by_topic["/scan"].msgcount == steps and by_topic["/tf"].msgcount == steps, bag.name

            def first(topic):
                conn = by_topic[topic]
                _, _, raw = next(reader.messages(connections=[conn]))
                return reader.deserialize(raw, conn.msgtype)
            scan = first("/scan")
            assert scan.header.frame_id == "base_scan" and len(scan.ranges) == 720
            assert scan.angle_increment == pytest.approx(np.deg2rad(0.5))
            assert (scan.range_min, scan.range_max) == pytest.approx((0.05, 12.0))
            assert [(t.header.frame_id, t.child_frame_id) for t in first("/tf").transforms] == [("odom", "base_link")]
            static = {(t.header.frame_id, t.child_frame_id) for t in first("/tf_static").transforms}
            assert static == {("base_link", "camera_optical"), ("base_link", "base_scan")}, bag.name


def test_batched_check_equals_per_step_check(tmp_path):
    """replay_check's default (frames and windows in batches, DEFAULT_BATCH) gives the same
    verdict as --batch 1 (PolicyRuntime.step per frame, the node's own path) on every shipped
    bag, and on a changed model the same first divergence, with the same values within
    the tolerance."""
    from safetensors.torch import load_file, save_file

    from uesf_bringup.bags.replay_check import DEFAULT_BATCH, DEFAULT_TOL, check_bag
    assert DEFAULT_BATCH > 1
    for bag in SHIPPED:
        _require_fresh(bag)
        batched, per_step = check_bag(bag), check_bag(bag, batch=1)
        assert batched.ok and per_step.ok, (batched.divergence, per_step.divergence)
        for key in ("ticks", "steps", "idle_ticks", "episodes"):
            assert getattr(batched, key) == getattr(per_step, key), key
        assert max(batched.max_err.values()) <= 1e-5, batched.max_err
    ckpt = tmp_path / "ckpt"
    shutil.copytree(_default_ckpt(), ckpt)
    weights = load_file(ckpt / "model.safetensors")
    for name in weights:                      # the "model change" of the test above, smaller
        if name.endswith("bias") and "head" in name:
            weights[name] = weights[name] + 0.01
    save_file(weights, ckpt / "model.safetensors")
    reports = [check_bag(SINGLE, ckpt, batch=b) for b in (1, DEFAULT_BATCH, 7)]
    first = reports[0].divergence
    assert first is not None
    for r in reports[1:]:
        d = r.divergence
        assert d is not None, r
        assert (d.tick, d.topic, d.field, d.expected) == (first.tick, first.topic, first.field,
                                                          first.expected)
        assert abs(d.got - first.got) <= DEFAULT_TOL if isinstance(d.got, float) else d.got == first.got
        assert r.steps == reports[0].steps and r.ticks == reports[0].ticks


def _rerecord(src: Path, dst: Path, edit) -> Path:
    """src copied message by message into a new bag; edit(topic, k, t_ns) gives the k-th message
    of the topic a new receive time, or None to leave it out (what the recorder would have done)."""
    reader = BagReader(src)
    w = BagWriter(dst, custom_data=reader.custom_data)
    seen: dict[str, int] = {}
    for m in reader.messages():
        w.add_topic(m.topic, m.msgtype, [QosSpec.for_class("reliable")])
        k = seen[m.topic] = seen.get(m.topic, -1) + 1
        t = edit(m.topic, k, m.t_ns)
        if t is not None:
            w.write(m.topic, t, m.data)
    w.close()
    return dst


def test_replay_check_is_exact_under_recorder_stalls_and_late_subscriptions(tmp_path):
    """A recorder that stalls takes one topic's queue long before another's: bags/single with the
    first 3 /uesf/phase and /uesf/router_weights messages received (in order) three ticks after
    their /cmd_vel still checks exactly (equal counts are never trimmed by receive time).  A recorder
    that subscribed to /uesf/router_weights two ticks late leaves those ticks' weights
    unchecked, and a message lost mid-stream is a one-line BagError, not a false mismatch."""
    from uesf_bringup.bags import BagError
    from uesf_bringup.bags.replay_check import check_bag
    _require_fresh(SINGLE)

    times: dict[str, list[int]] = {}
    for m in BagReader(SINGLE).messages():
        times.setdefault(m.topic, []).append(m.t_ns)

    def stall(topic, k, t):      # the first 3 taken, in order, just before the 4th arrives
        if topic in ("/uesf/phase", "/uesf/router_weights") and k < 3:
            return times[topic][3] - (3 - k) * 1000
        return t

    r = check_bag(_rerecord(SINGLE, tmp_path / "stall", stall))
    assert r.ok and max(r.max_err.values()) <= 1e-5, (r.divergence, r.max_err)

    def late(topic, k, t):
        return None if topic == "/uesf/router_weights" and k < 2 else t

    full = check_bag(SINGLE)
    r = check_bag(_rerecord(SINGLE, tmp_path / "late", late))
    assert r.ok and (r.ticks, r.steps) == (full.ticks, full.steps), r.divergence

    def lost(topic, k, t):
        return None if topic == "/uesf/router_weights" and k == 20 else t

    with pytest.raises(BagError, match="lost messages"):
        check_bag(_rerecord(SINGLE, tmp_path / "lost", lost))


def test_replay_check_resolves_a_frame_the_lagging_node_took_after_its_clock(tmp_path, monkeypatch):
    """A node that lags takes, at its tick, a frame the recorder saw after that tick's /clock
    (what CI recorded twice, at ticks 10 and 13).  bags/single with one frame received just
    before its tick's outputs instead of just before the /clock: the timing alone then checks
    another frame and diverges; the check tries the frames the node could have had and
    reproduces every tick exactly, saying how many ticks it resolved that way."""
    from uesf_bringup.bags import replay_check as rc
    _require_fresh(SINGLE)
    cmd_times = [m.t_ns for m in BagReader(SINGLE).messages(["/cmd_vel"])]

    def late_frames(topic, k, t):
        if topic == "/camera/image_raw" and k == 20:
            return cmd_times[bisect.bisect_right(cmd_times, t)] - 1000   # just before the outputs
        return t

    bag = _rerecord(SINGLE, tmp_path / "race", late_frames)
    r = rc.check_bag(bag)
    assert r.ok and r.frame_races == 1 and max(r.max_err.values()) <= 1e-5, (r.divergence, r.frame_races)
    full = rc.check_bag(SINGLE)
    assert (r.ticks, r.steps) == (full.ticks, full.steps)
    monkeypatch.setattr(rc, "MAX_FRAME_RACES", 0)
    r = rc.check_bag(bag)
    assert not r.ok, "the timing alone should have checked another frame"


def test_checkpoint_hash_covers_the_model_files_only(tmp_path):
    """The hash bags store changes with the weights, config or tokenizer, not with a
    model card or training logs beside them."""
    import shutil

    from uesf_bringup.bags import CHECKPOINT_FILES
    from uesf_policy_node.model.checkpoint import CONFIG_FILE, WEIGHTS_FILE
    from uesf_policy_node.model.tokenization import TOKENIZER_FILE
    assert set(CHECKPOINT_FILES) == {CONFIG_FILE, WEIGHTS_FILE, TOKENIZER_FILE}
    ck = tmp_path / "ck"
    ck.mkdir()
    for name in CHECKPOINT_FILES:
        shutil.copy(_default_ckpt() / name, ck / name)
    h0 = checkpoint_hash(ck)
    (ck / "MODEL_CARD.md").write_text("# card\n")
    (ck / "training.json").write_text("{}")
    assert checkpoint_hash(ck) == h0
    cfg = ck / CONFIG_FILE
    cfg.write_text(cfg.read_text().replace('"dt"', '"dt" ', 1))
    assert checkpoint_hash(ck) != h0


@pytest.mark.parametrize("encoding,pixels", [
    ("rgb8", lambda rgb: rgb), ("bgr8", lambda rgb: rgb[..., ::-1]),
    ("rgba8", lambda rgb: np.dstack([rgb, np.full(rgb.shape[:2], 9, np.uint8)])),
    ("mono8", lambda rgb: rgb[..., :1]),
])
def test_recorded_frames_decode_as_the_policy_node_converts_them(encoding, pixels):
    """A frame read back from a bag reaches the runtime as the node's live conversion gives it
    (row padding dropped, channels reordered), contiguous; a frame the node drops is a BagError."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Image

    from uesf_bringup.bags import BagError, decode
    from uesf_bringup.bags.replay_check import image_to_rgb
    from uesf_policy_node.conversions import image_to_rgb as node_image_to_rgb

    src = np.ascontiguousarray(pixels(_frame(3)[:5, :7]))           # (5, 7, C)
    h, w, c = src.shape
    rows = np.pad(src.reshape(h, w * c), ((0, 0), (0, 2)), constant_values=77)   # 2 pad bytes a row
    msg = Image(height=h, width=w, encoding=encoding, step=rows.shape[1], data=rows.tobytes())
    img = decode("sensor_msgs/msg/Image", serialize_message(msg))
    out = image_to_rgb(img)
    live = node_image_to_rgb(msg.encoding, msg.height, msg.width, msg.step, msg.data)
    assert out.flags.c_contiguous and out.dtype == np.uint8 and out.shape == (h, w, 3)
    assert np.array_equal(out, live)
    expected = np.repeat(src, 3, axis=2) if encoding == "mono8" else _frame(3)[:5, :7]
    assert np.array_equal(out, expected)
    img.encoding = "yuv422"
    with pytest.raises(BagError, match="cannot be fed to the policy: unknown encoding"):
        image_to_rgb(img)
