"""Recording: uesf_bringup.bags (rosbags MCAP writer/reader), recovery of killed bags, and
the `record` node over real DDS (QoS matching, SIGINT/SIGTERM, split per episode)."""
from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from uesf_bringup.bags import BagError, BagReader, BagSink, BagWriter, QosSpec, recover_bag

PY = sys.executable


def _image(i: int, h: int = 48, w: int = 64):
    from sensor_msgs.msg import Image
    m = Image(height=h, width=w, encoding="rgb8", step=3 * w, data=bytes([i % 256]) * (h * w * 3))
    m.header.stamp.sec = i
    m.header.frame_id = "camera_optical"
    return m


def _string(text: str):
    from std_msgs.msg import String
    return String(data=text)


# ------------------------------------------------------------------ plain bags library
@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_bag_roundtrip_readable_by_rosbags_and_mcap(tmp_path, compression):
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import Image
    bag = tmp_path / "bag"
    w = BagWriter(bag, {"checkpoint_sha256": "deadbeef"}, compression=compression)
    w.add_topic("/camera/image_raw", "sensor_msgs/msg/Image", [QosSpec.for_class("sensor")])
    w.add_topic("/uesf/instruction", "std_msgs/msg/String", [QosSpec.for_class("latched")])
    w.write("/uesf/instruction", 1_000, serialize_message(_string("find the man")))
    for i in range(12):
        w.write("/camera/image_raw", 2_000 + i * 100_000_000, serialize_message(_image(i)))
    w.close()

    r = BagReader(bag)
    assert r.topics == {"/camera/image_raw": "sensor_msgs/msg/Image",
                        "/uesf/instruction": "std_msgs/msg/String"}
    assert r.counts["/camera/image_raw"] == 12
    assert r.custom_data["checkpoint_sha256"] == "deadbeef"
    assert r.qos["/uesf/instruction"][0].durability == "transient_local"
    assert r.qos["/camera/image_raw"][0].reliability == "best_effort"
    msgs = list(r.messages(["/camera/image_raw"]))
    assert [m.decode().header.stamp.sec for m in msgs] == list(range(12))
    # The stored bytes are rclpy CDR: rclpy itself deserialises them.
    back = deserialize_message(msgs[5].data, Image)
    assert back.width == 64 and bytes(back.data[:3]) == bytes([5, 5, 5])

    # Any MCAP reader opens it, with a summary (indexed, closed file).
    from mcap.reader import make_reader
    with open(bag / "bag.mcap", "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        datas = [msg.data for _, _, msg in reader.iter_messages(topics=["/camera/image_raw"])]
    assert summary.statistics.message_count == 13
    assert {c.topic for c in summary.channels.values()} == set(r.topics)
    assert {ci.compression for ci in summary.chunk_indexes} == \
        ({""} if compression == "none" else {"zstd"})
    assert datas == [m.data for m in msgs]
    meta = (bag / "metadata.yaml").read_text()
    assert "version: 9" in meta and "storage_identifier: mcap" in meta


def test_bad_paths_give_one_line_errors(tmp_path):
    with pytest.raises(BagError, match="does not exist"):
        BagReader(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match="not a rosbag2 directory"):
        BagReader(tmp_path / "empty")
    bag = tmp_path / "b"
    w = BagWriter(bag)
    w.add_topic("/a", "std_msgs/msg/String", [QosSpec()])
    from rclpy.serialization import serialize_message
    for i in range(200):
        w.write("/a", i, serialize_message(_string("x" * 5000)))
    w.close()
    # Truncate the closed file: summary and footer gone, metadata.yaml still there.
    f = bag / "b.mcap"
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    with pytest.raises(BagError, match="truncated or corrupt") as exc:
        r = BagReader(bag)
        list(r.messages())
    assert "\n" not in str(exc.value)
    with pytest.raises(BagError, match="exists already"):
        BagWriter(bag)


_KILLED_WRITER = r"""
import os, signal, sys, time
from rclpy.serialization import serialize_message
from std_msgs.msg import String
from uesf_bringup.bags import BagWriter, QosSpec
w = BagWriter(sys.argv[1], {"checkpoint_sha256": "cafe"}, flush_interval_s=0.2)
w.add_topic("/uesf/phase", "std_msgs/msg/String", [QosSpec()])
for i in range(int(sys.argv[2])):
    w.write("/uesf/phase", i * 100_000_000, serialize_message(String(data=f"seek {i}")))
time.sleep(0.3)
w.write("/uesf/phase", 10**10, serialize_message(String(data="last")))   # flush is due
print("written", flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_sigkilled_writer_leaves_a_recoverable_bag(tmp_path, ros2_cmd):
    bag = tmp_path / "killed"
    script = tmp_path / "writer.py"
    script.write_text(_KILLED_WRITER)
    proc = subprocess.run([PY, str(script), str(bag), "40"], capture_output=True, text=True)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    assert not (bag / "metadata.yaml").exists()
    with pytest.raises(BagError, match="bag_recover"):
        BagReader(bag)
    out = subprocess.run([ros2_cmd, "run", "uesf_bringup", "bag_recover", str(bag)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "truncated" in out.stdout
    r = BagReader(bag)
    texts = [m.decode().data for m in r.messages()]
    # Everything up to the last time-based flush survived the SIGKILL.
    assert texts[:40] == [f"seek {i}" for i in range(40)]
    assert r.custom_data["checkpoint_sha256"] == "cafe"
    assert (bag / "killed.mcap.damaged").exists()
    # Recovering a healthy bag into a new folder keeps every message.
    out2 = subprocess.run([ros2_cmd, "run", "uesf_bringup", "bag_recover", str(bag),
                           "--out", str(tmp_path / "copy")], capture_output=True, text=True)
    assert out2.returncode == 0 and "complete" in out2.stdout, out2.stdout + out2.stderr
    assert BagReader(tmp_path / "copy").message_count == r.message_count
    bad = subprocess.run([ros2_cmd, "run", "uesf_bringup", "bag_recover", str(tmp_path / "nope")],
                         capture_output=True, text=True)
    assert bad.returncode != 0 and len(bad.stderr.strip().splitlines()) == 1



def _chunked_bag(path: Path, compression: str, n_chunks: int = 6, per_chunk: int = 5) -> Path:
    """A closed bag of n_chunks chunks, frames numbered 0.. in order (header seconds)."""
    from rclpy.serialization import serialize_message
    w = BagWriter(path, {"checkpoint_sha256": "feed"}, compression=compression)
    w.add_topic("/camera/image_raw", "sensor_msgs/msg/Image", [QosSpec.for_class("sensor")])
    for c in range(n_chunks):
        for k in range(per_chunk):
            i = c * per_chunk + k
            w.write("/camera/image_raw", 1_000 + i, serialize_message(_image(i, 32, 32)))
        w.flush()
    w.close()
    return path / f"{path.name}.mcap"


def _chunk_spans(mcap_file: Path) -> list[tuple[int, int]]:
    from mcap.reader import make_reader
    with open(mcap_file, "rb") as fh:
        idx = make_reader(fh).get_summary().chunk_indexes
    return sorted((c.chunk_start_offset, c.chunk_length) for c in idx)


def test_recover_skips_a_chunk_damaged_mid_file_and_keeps_the_rest(tmp_path, ros2_cmd):
    # zstd chunks: damage is detected by decompression (rosbags writes no chunk CRC, so
    # damaged bytes inside an uncompressed chunk are indistinguishable from data).
    bag = tmp_path / "bag"
    mcap_file = _chunked_bag(bag, "zstd")
    start, length = _chunk_spans(mcap_file)[2]
    raw = bytearray(mcap_file.read_bytes())
    # Damage the compressed payload of chunk 2 (of 0..5), leave its record framing.
    mid = start + length // 2
    raw[mid:mid + 64] = bytes(range(64))
    mcap_file.write_bytes(bytes(raw))
    for args, where in (([str(bag), "--out", str(tmp_path / "copy")], tmp_path / "copy"),
                        ([str(bag)], bag)):
        res = subprocess.run([ros2_cmd, "run", "uesf_bringup", "bag_recover", *args],
                             capture_output=True, text=True, timeout=60)
        assert res.returncode == 0, res.stderr
        assert "1 of 6 chunks damaged and skipped" in res.stdout, res.stdout
        r = BagReader(where)
        stamps = [m.decode().header.stamp.sec for m in r.messages()]
        assert stamps == [i for i in range(30) if not 10 <= i < 15], stamps
        assert r.custom_data["checkpoint_sha256"] == "feed"
    # In place: the damaged original is kept, byte for byte.
    assert (bag / "bag.mcap.damaged").read_bytes() == bytes(raw)


def test_interrupted_in_place_recovery_can_be_rerun(tmp_path, monkeypatch):
    """The process dies at each rename, write and delete of an in-place recovery in turn;
    every rerun finishes with all messages, and the original is kept byte for byte."""
    reference = tmp_path / "reference"
    _chunked_bag(reference, "zstd")
    original = (reference / "reference.mcap").read_bytes()
    cut = original[: len(original) * 2 // 3]           # a killed recorder's file
    real = {"replace": Path.replace, "write_text": Path.write_text, "rmtree": shutil.rmtree}
    calls: dict[str, int] = {}
    die_at: dict[str, int] = {}

    def patched(name):
        def f(*a, **kw):
            calls[name] = calls.get(name, 0) + 1
            if die_at.get(name) == calls[name]:
                raise KeyboardInterrupt(f"killed at {name} #{calls[name]}")
            return real[name](*a, **kw)
        return f
    monkeypatch.setattr(Path, "replace", patched("replace"))
    monkeypatch.setattr(Path, "write_text", patched("write_text"))
    monkeypatch.setattr(shutil, "rmtree", patched("rmtree"))

    def fresh(name: str) -> Path:
        bag = tmp_path / name
        bag.mkdir()
        real["write_text"](bag / f"{name}.mcap", "")
        (bag / f"{name}.mcap").write_bytes(cut)
        real["write_text"](bag / "custom_data.json", '{"checkpoint_sha256": "feed"}')
        return bag

    clean = fresh("clean")
    calls.clear()
    expected = recover_bag(clean).messages
    total = dict(calls)
    assert expected > 0 and total["replace"] >= 3, total
    points = 0
    for name, n in total.items():
        for nth in range(1, n + 1):
            bag = fresh(f"{name}{nth}")
            calls.clear()
            die_at.clear()
            die_at[name] = nth
            with pytest.raises(KeyboardInterrupt):
                recover_bag(bag)
            die_at.clear()
            assert recover_bag(bag).messages == expected, (name, nth)   # the rerun
            r = BagReader(bag)
            assert r.message_count == expected and r.custom_data["checkpoint_sha256"] == "feed"
            assert (bag / f"{bag.name}.mcap.damaged").read_bytes() == cut, (name, nth)
            assert not bag.with_name(bag.name + ".recovering").exists()
            points += 1
    assert points == sum(total.values())


def test_recover_never_deletes_a_partial_output(tmp_path, full_disk):
    """Output on a disk that fills up: the error names it, and what was recovered is a bag."""
    src = tmp_path / "big"
    w = BagWriter(src, compression="none")
    w.add_topic("/camera/image_raw", "sensor_msgs/msg/Image", [QosSpec.for_class("sensor")])
    for i in range(80):                  # 80 x 49 KB = 3.9 MB
        w.write("/camera/image_raw", i, _noise_image(i))
    w.close()
    disk = full_disk("2m")
    with pytest.raises(BagError, match="No space left") as exc:
        recover_bag(src, disk / "out")
    assert "input is untouched" in str(exc.value) and "\n" not in str(exc.value)
    assert BagReader(src).message_count == 80
    stamps = _open_with_mcap(disk / "out" / "out.mcap")
    assert len(stamps) > 0 and stamps == list(range(len(stamps)))



_STREAMING_SINK = r"""
import sys, time
sys.path.insert(0, sys.argv[2])
from test_record import _noise_image
from uesf_bringup.bags import BagSink, QosSpec
sink = BagSink(sys.argv[1], flush_interval_s=0.2, compression="zstd")
sink.add_topic("/camera/image_raw", "sensor_msgs/msg/Image", [QosSpec.for_class("sensor")])
frames = [_noise_image(i) for i in range(400)]
for i, frame in enumerate(frames):        # 49 KB frames at ~100 Hz, 4.9 MB/s
    assert sink.put("/camera/image_raw", i, frame)
    with sink._cv:
        queued = sink._queued_bytes
    print(i, queued, flush=True)
    time.sleep(0.01)
time.sleep(60)
"""


def test_sigkill_mid_stream_loses_at_most_the_queue_and_one_chunk(tmp_path):
    """The recorder killed while frames stream in: every frame put before the last flushed
    chunk is in the recovered bag; the loss is at most what was queued plus one chunk
    (1 MiB) or one flush interval (0.2 s) of frames, as documented."""
    from pathlib import Path as _P
    script = tmp_path / "stream.py"
    script.write_text(_STREAMING_SINK)
    bag = tmp_path / "bag"
    proc = subprocess.Popen([PY, str(script), str(bag), str(_P(__file__).parent)],
                            stdout=subprocess.PIPE, text=True)
    last, queued = -1, 0
    for line in proc.stdout:
        last, queued = map(int, line.split())
        if last == 250:
            break
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    recover_bag(bag)
    stamps = [m.decode().header.stamp.sec for m in BagReader(bag).messages()]
    assert stamps == list(range(len(stamps)))            # a prefix, in order
    frame = len(_noise_image(0))
    bound = queued // frame + 2 ** 20 // frame + 1 + int(0.2 / 0.01) + 1
    lost = last + 1 - len(stamps)
    print(f"SIGKILL mid-stream: {lost} of {last + 1} frames lost (bound {bound}, queued {queued} B)")
    assert 0 <= lost <= bound, (lost, bound, queued)


def test_sink_splits_on_episode_end_and_counts_drops(tmp_path):
    from rclpy.serialization import serialize_message
    sink = BagSink(tmp_path / "eps", split_on_episode=True)
    sink.add_topic("/uesf/episode", "std_msgs/msg/String", [QosSpec.for_class("latched")])
    sink.add_topic("/uesf/phase", "std_msgs/msg/String", [QosSpec()])
    sink.add_topic("/uesf/instruction", "std_msgs/msg/String", [QosSpec.for_class("latched")])
    t = 0
    for ep in ("ep_a", "ep_b"):
        # The bridge's order: instruction, start event, the episode, end event,
        # and then the policy's tail (its zero command) before the next episode.
        sink.put("/uesf/instruction", t, serialize_message(_string(f"find {ep}")))
        for ev, n in (({"event": "start", "episode_id": ep}, 3), ({"event": "end"}, 1)):
            sink.put("/uesf/episode", t, serialize_message(_string(json.dumps(ev))))
            t += 1
            for _ in range(n):
                assert sink.put("/uesf/phase", t, serialize_message(_string("seek")))
                t += 1
    stats = sink.close()
    assert stats.dropped == 0 and stats.written == 14
    assert [Path(b).name for b in stats.bags] == ["episode_000", "episode_001"]
    for bag, ep in zip(stats.bags, ("ep_a", "ep_b")):
        r = BagReader(bag)
        assert r.custom_data["episode_id"] == ep
        assert r.counts == {"/uesf/episode": 2, "/uesf/phase": 4, "/uesf/instruction": 1}
        assert [m.decode().data for m in r.messages(["/uesf/instruction"])] == [f"find {ep}"]
    # A queue smaller than the burst drops (and counts) instead of blocking.
    tiny = BagSink(tmp_path / "tiny", max_queue_bytes=2**20)
    tiny.add_topic("/x", "std_msgs/msg/String", [QosSpec()])
    blob = serialize_message(_string("y" * 400_000))
    accepted = sum(tiny.put("/x", i, blob) for i in range(50))
    s = tiny.close()
    assert s.dropped == 50 - accepted and s.dropped > 0
    assert BagReader(tmp_path / "tiny").counts["/x"] == accepted


def _noise_image(i: int, side: int = 128) -> bytes:
    """A serialised rgb8 frame of incompressible bytes (fills a disk even with zstd)."""
    import os as _os

    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Image
    m = Image(height=side, width=side, encoding="rgb8", step=3 * side,
              data=_os.urandom(side * side * 3))
    m.header.stamp.sec = i
    return serialize_message(m)


def _open_with_mcap(mcap_file: Path) -> list[int]:
    """Header seconds of every camera message, read through the mcap library's summary."""
    from mcap.reader import make_reader
    with open(mcap_file, "rb") as fh:
        reader = make_reader(fh)
        assert reader.get_summary() is not None      # closed: summary and footer
        return [int.from_bytes(msg.data[4:8], "little")
                for _, _, msg in reader.iter_messages(topics=["/camera/image_raw"])]


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_sink_on_a_full_disk_fails_at_once_and_keeps_the_bag(tmp_path, full_disk, compression):
    disk = full_disk("2m")
    errors: list[str] = []
    sink = BagSink(disk / "bag", flush_interval_s=0.05, compression=compression,
                   on_error=errors.append)
    sink.add_topic("/camera/image_raw", "sensor_msgs/msg/Image", [QosSpec.for_class("sensor")])
    accepted = 0
    for i in range(120):                 # 120 x 49 KB = 5.9 MB into 2 MB
        if not sink.put("/camera/image_raw", i, _noise_image(i)):
            break
        accepted += 1
        time.sleep(0.01)
    deadline = time.monotonic() + 10
    while not errors and time.monotonic() < deadline:
        time.sleep(0.05)
    # Reported when it happened, not at close; put() says so from then on.
    assert sink.failed and len(errors) == 1 and "No space left" in errors[0], errors
    assert not sink.put("/camera/image_raw", 999, _noise_image(999))
    stats = sink.close()
    assert "No space left" in stats.error
    assert stats.received == stats.written + stats.dropped + stats.lost
    assert stats.dropped >= 1 and 0 < stats.written < accepted
    # The bag holds the first `written` frames in order and opens with any reader.
    stamps = _open_with_mcap(disk / "bag" / "bag.mcap")
    assert stamps == list(range(stats.written))
    r = BagReader(disk / "bag")
    assert r.counts["/camera/image_raw"] == stats.written
    assert "No space left" in r.custom_data["recorder_error"]


def test_sink_close_is_bounded_and_says_what_it_did(tmp_path):
    """A backlog that cannot drain in time is dropped and counted; the bag still closes."""
    sink = BagSink(tmp_path / "bag", compression="zstd", max_queue_bytes=64 * 2**20)
    sink.add_topic("/camera/image_raw", "sensor_msgs/msg/Image", [QosSpec.for_class("sensor")])
    blob = _noise_image(0, side=256)     # 196 KB
    assert sink.put("/camera/image_raw", 0, blob)
    deadline = time.monotonic() + 10
    while not (tmp_path / "bag").exists() and time.monotonic() < deadline:
        time.sleep(0.01)                 # the bag is open
    n = 1 + sum(sink.put("/camera/image_raw", i, blob) for i in range(1, 300))
    t0 = time.monotonic()
    stats = sink.close(drain_s=0.0, finish_s=10)   # no time to drain 59 MB
    assert time.monotonic() - t0 < 10.5
    assert "dropped" in stats.close_note and stats.error == ""
    assert stats.dropped > 0 and stats.written + stats.dropped == n
    assert BagReader(tmp_path / "bag").counts["/camera/image_raw"] == stats.written
    # Unhurried, the same backlog drains completely.
    sink2 = BagSink(tmp_path / "bag2", max_queue_bytes=64 * 2**20)
    sink2.add_topic("/camera/image_raw", "sensor_msgs/msg/Image", [QosSpec.for_class("sensor")])
    n2 = sum(sink2.put("/camera/image_raw", i, blob) for i in range(100))
    s2 = sink2.close()
    assert s2.written == n2 and s2.dropped == 0 and "drained" in s2.close_note


# ------------------------------------------------------------- record over DDS
def _publishers(node):
    from geometry_msgs.msg import Twist
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import Image
    from std_msgs.msg import String
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    events = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
    return {
        "cam": node.create_publisher(Image, "/camera/image_raw", qos_profile_sensor_data),
        "instr": node.create_publisher(String, "/uesf/instruction", latched),
        "episode": node.create_publisher(String, "/uesf/episode", events),
        "cmd": node.create_publisher(Twist, "/cmd_vel", 10),
    }


def _wait_subscribed(pubs, names, timeout=30.0):
    """Until each named publisher has matched a subscription (discovery done both ways)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if all(pubs[n].get_subscription_count() > 0 for n in names):
            return True
        time.sleep(0.05)
    return False


@pytest.mark.ros
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_record_node_matches_qos_and_closes_on_signal(rclpy_node, spawn, ros2_cmd, tmp_path, sig):
    from geometry_msgs.msg import Twist
    pubs = _publishers(rclpy_node)
    # Published before the recorder exists: only transient local delivers it.
    pubs["instr"].publish(_string("Find the tall woman in the kitchen and follow her."))
    bag = tmp_path / "rec"
    rec = spawn([ros2_cmd, "run", "uesf_bringup", "record", "--out", str(bag),
                 "--meta", "checkpoint_sha256=abc123"], "record")
    assert _wait_subscribed(pubs, ["cam", "instr", "cmd"]), rec.output()
    assert rec.wait_for("subscribed /uesf/instruction [std_msgs/msg/String] reliable "
                        "transient_local", 10), rec.output()
    assert rec.wait_for("subscribed /camera/image_raw [sensor_msgs/msg/Image] best_effort", 10)
    n = 20
    for i in range(n):
        pubs["cam"].publish(_image(i))
        pubs["cmd"].publish(Twist())
        time.sleep(0.03)
    time.sleep(0.5)
    assert rec.stop(sig) == 0, rec.output()
    assert "0 dropped" in rec.output()
    r = BagReader(bag)
    assert r.custom_data["checkpoint_sha256"] == "abc123"
    instr = [m.decode().data for m in r.messages(["/uesf/instruction"])]
    assert instr == ["Find the tall woman in the kitchen and follow her."]
    stamps = [m.decode().header.stamp.sec for m in r.messages(["/camera/image_raw"])]
    assert stamps == list(range(n))      # localhost best effort: none lost, in order
    assert r.counts["/cmd_vel"] == n
    assert r.qos["/camera/image_raw"][0].reliability == "best_effort"
    assert r.qos["/uesf/instruction"][0].durability == "transient_local"
    # metadata.yaml carries the same type hashes (RIHS01) the live publishers offer,
    # as `ros2 bag` on a Jazzy install checks.
    import yaml
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    hashes = {t["topic_metadata"]["name"]: t["topic_metadata"]["type_description_hash"]
              for t in meta["topics_with_message_count"]}
    for topic in ("/camera/image_raw", "/cmd_vel", "/uesf/instruction"):
        live = rclpy_node.get_publishers_info_by_topic(topic)[0].topic_type_hash
        assert hashes[topic] == str(live), topic


@pytest.mark.ros
def test_record_on_a_full_disk_logs_at_once_and_exits_nonzero(rclpy_node, spawn, ros2_cmd,
                                                              full_disk):
    """ENOSPC mid-run: logged when it happens, later frames counted as dropped, exit 1,
    and the bag up to the failure opens with the mcap library."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image
    disk = full_disk("2m")
    pub = rclpy_node.create_publisher(
        Image, "/camera/image_raw", QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE))
    rec = spawn([ros2_cmd, "run", "uesf_bringup", "record", "--out", str(disk / "rec"),
                 "--topics", "/camera/image_raw", "--ros-args", "-p", "flush_interval_s:=0.1"],
                "record")
    assert _wait_subscribed({"cam": pub}, ["cam"]), rec.output()
    assert rec.wait_for("subscribed /camera/image_raw", 10), rec.output()
    from rclpy.serialization import deserialize_message
    sent, failed_at = 0, None
    for i in range(200):                 # 200 x 49 KB = 9.8 MB into 2 MB
        pub.publish(deserialize_message(_noise_image(i), Image))
        sent += 1
        time.sleep(0.02)
        if failed_at is None and "bag writer failed" in rec.output():
            failed_at = sent
        if failed_at is not None and sent >= failed_at + 20:
            break
    assert failed_at is not None, rec.output()
    assert "No space left on device" in rec.output()
    time.sleep(0.5)
    code = rec.stop(signal.SIGINT)
    log = rec.output()
    assert code == 1, log
    import re
    m = re.search(r"(\d+) messages written, (\d+) dropped, (\d+) lost", log)
    assert m, log
    written, dropped, lost = map(int, m.groups())
    assert written > 0 and dropped >= 20 and written + dropped + lost == sent, log
    assert _open_with_mcap(disk / "rec" / "rec.mcap") == list(range(written))


@pytest.mark.ros
def test_record_split_and_sigkill_recovery(rclpy_node, spawn, ros2_cmd, tmp_path):
    pubs = _publishers(rclpy_node)
    out = tmp_path / "episodes"
    rec = spawn([ros2_cmd, "run", "uesf_bringup", "record", "--out", str(out),
                 "--split-on-episode", "--compression", "zstd",
                 "--topics", "/camera/image_raw", "/uesf/episode",
                 "--ros-args", "-p", "flush_interval_s:=0.2"], "record")
    assert _wait_subscribed(pubs, ["cam", "episode"]), rec.output()
    assert rec.wait_for("subscribed /camera/image_raw", 10)
    frame = 0
    for ep in ("ep_0", "ep_1", "ep_2"):
        pubs["episode"].publish(_string(json.dumps({"event": "start", "episode_id": ep})))
        time.sleep(0.1)
        for _ in range(5):
            pubs["cam"].publish(_image(frame))
            frame += 1
            time.sleep(0.03)
        time.sleep(0.2)
        if ep != "ep_2":            # the third episode is cut by the SIGKILL
            pubs["episode"].publish(_string(json.dumps({"event": "end", "outcome": "lost"})))
            time.sleep(0.3)
    time.sleep(0.6)                 # > flush_interval_s: ep_2's frames reach the disk
    rec.stop(signal.SIGKILL)
    bags = sorted(p.name for p in out.iterdir())
    assert bags == ["episode_000", "episode_001", "episode_002"], rec.output()
    for name, ep in (("episode_000", "ep_0"), ("episode_001", "ep_1")):
        r = BagReader(out / name)
        assert r.custom_data["episode_id"] == ep
        assert r.counts["/camera/image_raw"] == 5
    with pytest.raises(BagError, match="bag_recover"):
        BagReader(out / "episode_002")
    report = recover_bag(out / "episode_002")
    assert not report.had_footer
    r = BagReader(out / "episode_002")
    assert [m.decode().header.stamp.sec for m in r.messages(["/camera/image_raw"])] == \
        list(range(10, 15))


def test_bag_recover_ctrl_c_is_one_line_not_a_traceback(tmp_path, monkeypatch, capsys):
    """Ctrl-C during a recovery: one line saying the input is kept and how to finish, exit 130."""
    from uesf_bringup.bags import bag_recover

    def interrupted(*_a, **_k):
        raise KeyboardInterrupt

    monkeypatch.setattr(bag_recover, "recover_bag", interrupted)
    assert bag_recover.main([str(tmp_path / "some_bag")]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "interrupted" in err[0] and "again" in err[0]
