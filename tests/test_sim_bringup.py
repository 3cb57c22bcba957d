"""`ros2 run uesf_bringup sim`: the real bridge, policy node and recorder as
processes; outcomes and metrics printed, a bag per episode that replay_check
reproduces, the last command zero, no orphaned process, and a clean stop on
SIGINT."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from conftest import default_sigint
from uesf_bringup.bags import BagReader

# Short episodes: the test checks the plumbing, not the policy.
SEEK_BUDGET, FOLLOW_STEPS = 25, 10


def _world_available():
    try:
        import uesf_sim_bridge.task.episodes  # noqa: F401
        import uesf_sim_bridge.world.world  # noqa: F401
    except ImportError as exc:
        pytest.skip(f"the MuJoCo world is not importable yet ({exc})")


def _processes_with(token: str) -> list[int]:
    """PIDs whose environment carries our token: children that outlived sim."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            if token.encode() in (d / "environ").read_bytes():
                pids.append(int(d.name))
        except (OSError, PermissionError):
            continue
    return pids


def _sim(ros2_cmd, args, token, timeout=400):
    env = {**os.environ, "UESF_SIM_TEST_TOKEN": token}
    return subprocess.Popen([ros2_cmd, "run", "uesf_bringup", "sim", *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
                            start_new_session=True, preexec_fn=default_sigint)


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory):
    _world_available()
    import shutil
    ros2 = shutil.which("ros2")
    tmp = tmp_path_factory.mktemp("sim")
    token = uuid.uuid4().hex
    proc = _sim(ros2, ["--episodes", "test-single-0000", "--record", tmp / "bags",
                       "--seek-budget", SEEK_BUDGET, "--follow-steps", FOLLOW_STEPS,
                       "--log-dir", tmp / "logs"], token)
    out, _ = proc.communicate(timeout=400)
    return proc.returncode, out, tmp, token


@pytest.mark.ros
@pytest.mark.sim
@pytest.mark.slow
def test_sim_prints_outcome_and_metrics(sim_run):
    code, out, tmp, token = sim_run
    assert code == 0, out
    assert "episode test-single-0000 (1/1):" in out, out
    assert "1 episode(s): TSR" in out and "SPL" in out, out
    assert _processes_with(token) == [], "processes outlived sim"


@pytest.mark.ros
@pytest.mark.sim
@pytest.mark.slow
def test_sim_bag_closed_zero_last_and_replay_check(sim_run, ros2_cmd):
    code, out, tmp, _ = sim_run
    assert code == 0, out
    bag = tmp / "bags" / "test-single-0000"
    r = BagReader(bag)
    assert r.custom_data["episode_id"] == "test-single-0000"
    assert r.custom_data["recorder_dropped"] == "0"
    for topic in ("/camera/image_raw", "/uesf/instruction", "/cmd_vel", "/uesf/phase",
                  "/uesf/waypoints", "/odom", "/clock", "/uesf/ground_truth/robot",
                  "/uesf/ground_truth/people", "/uesf/episode"):
        assert r.counts.get(topic, 0) > 0, (topic, r.counts)
    cmds = [m.decode() for m in r.messages(["/cmd_vel"])]
    assert (cmds[-1].linear.x, cmds[-1].angular.z) == (0.0, 0.0)
    from uesf_bringup.bags.replay_check import check_bag
    report = check_bag(bag)
    assert report.ok, report.divergence.line()
    assert report.steps >= SEEK_BUDGET // 2, report


@pytest.mark.ros
@pytest.mark.sim
@pytest.mark.slow
def test_sim_sigint_stops_everything_and_closes_the_bag(tmp_path, ros2_cmd):
    _world_available()
    token = uuid.uuid4().hex
    # A seek budget far past the spec's 500 steps: the episode is still running when the SIGINT
    # comes, however fast or loaded the machine (at 500 steps a loaded run could end first).
    proc = _sim(ros2_cmd, ["--episodes", "test-single-0001", "--record", tmp_path / "bags",
                           "--log-dir", tmp_path / "logs", "--seek-budget", "5000"], token)
    deadline = time.monotonic() + 180
    # Wait on the bag itself (the children's logs are block-buffered into files, so a line can
    # appear only when the episode is over): frames are being recorded once it grows.
    while time.monotonic() < deadline and proc.poll() is None:
        sizes = [p.stat().st_size for p in (tmp_path / "bags").rglob("*.mcap")] \
            if (tmp_path / "bags").is_dir() else []
        if sizes and max(sizes) > 300_000:
            break
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGINT)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode != 0 and "interrupted" in out, out
    assert _processes_with(token) == [], out
    bags = list((tmp_path / "bags").iterdir())
    assert len(bags) == 1, bags
    r = BagReader(bags[0])                   # closed: metadata.yaml written
    assert r.counts["/camera/image_raw"] > 0
    cmds = [m.decode() for m in r.messages(["/cmd_vel"])]
    assert (cmds[-1].linear.x, cmds[-1].angular.z) == (0.0, 0.0)



@pytest.mark.ros
@pytest.mark.sim
@pytest.mark.slow
def test_sim_fails_the_episode_when_the_recorder_runs_out_of_disk(tmp_path, ros2_cmd, full_disk):
    """--record on a 512 KiB disk: the recorder's write fails mid-episode; sim stops at once,
    names the failure, exits non-zero, leaves no process, and the bag it kept opens."""
    _world_available()
    disk = full_disk("512k")
    token = uuid.uuid4().hex
    proc = _sim(ros2_cmd, ["--episodes", "test-single-0002", "--record", disk / "bags",
                           "--seek-budget", 200, "--follow-steps", 10,
                           "--log-dir", tmp_path / "logs"], token)
    out, _ = proc.communicate(timeout=400)
    assert proc.returncode == 1, out
    assert "the recorder failed" in out and "No space left on device" in out, out
    assert "1 episode(s): TSR" not in out, out      # no success summary for an unrecorded run
    assert _processes_with(token) == [], out
    (bag,) = (disk / "bags").iterdir()
    r = BagReader(bag)                               # closed after the failure
    assert r.message_count > 0 and "No space left" in r.custom_data["recorder_error"]
    assert "INCOMPLETE" in out, out


def test_demo_video_and_router_plot_from_a_shipped_bag(tmp_path):
    """What `make demo` leaves besides the bag, made from bags/single."""
    import cv2

    from uesf_bringup.sim import found_time, plot_router_weights, trace_from_bag, write_video
    bag = Path(__file__).resolve().parents[1] / "bags" / "single"
    tr = trace_from_bag(bag)
    assert tr.start["episode_id"] == "test-single-0000" and tr.end["event"] == "end"
    assert len(tr.frames) == len(tr.robot) > 0 and len(tr.router) > 0
    video = write_video(tr, tmp_path / "episode.mp4")
    cap = cv2.VideoCapture(str(video))
    n, shape = 0, None
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        n, shape = n + 1, frame.shape
    assert n == len(tr.frames)
    assert shape[1] > shape[0]                      # camera beside the map
    png = plot_router_weights(tr, tmp_path / "router.png")
    img = cv2.imread(str(png))
    assert img is not None and img.shape[0] > 100
    assert (found_time(tr) is None) == (not tr.end["metrics"]["found"])


# ------------------------------------------------------------- paths from inputs
def _episode_bag(path: Path, episode_id: str) -> Path:
    """A closed bag as the recorder leaves it: its start event names the episode."""
    import json as _json

    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from uesf_bringup.bags import BagSink, QosSpec
    sink = BagSink(path, split_on_episode=True)
    sink.add_topic("/uesf/episode", "std_msgs/msg/String", [QosSpec.for_class("latched")])
    ev = {"event": "start", "episode_id": episode_id}
    sink.put("/uesf/episode", 1, serialize_message(String(data=_json.dumps(ev))))
    assert sink.close().written == 1
    return path / "episode_000"


@pytest.mark.parametrize("eid", ["../escaped", "ABSOLUTE", "a/b", "..",
                                 "test-single-0001/../../x", "test-single-0001\n"])
def test_sim_names_bags_only_with_ids_of_the_grammar(tmp_path, eid):
    """The id in /uesf/episode comes from whoever publishes it: it never leaves the folder."""
    from uesf_bringup.sim import _name_bags
    outside = tmp_path / "outside" / "escaped"
    eid = str(outside) if eid == "ABSOLUTE" else eid     # an absolute path elsewhere
    folder = tmp_path / "bags"
    bag = _episode_bag(folder, eid)
    lines: list[str] = []
    assert _name_bags(folder, lines.append) == []
    assert bag.is_dir() and sorted(p.name for p in folder.iterdir()) == ["episode_000"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bags"] and not outside.exists()
    assert any("is not SPLIT-SETTING-INDEX" in ln for ln in lines), lines
    good = tmp_path / "good"
    _episode_bag(good, "test-single-0001")
    _name_bags(good, lines.append)
    assert sorted(p.name for p in good.iterdir()) == ["test-single-0001"]


def test_demo_refuses_a_folder_it_did_not_make(tmp_path):
    from uesf_bringup.sim import _clear_demo_out
    mine = tmp_path / "work"
    mine.mkdir()
    (mine / "thesis.tex").write_text("years of work")
    (mine / "bags").mkdir()
    res = subprocess.run([sys.executable, "-c", "import sys; from uesf_bringup.demo import main; "
                          f"sys.exit(main(['--out', {str(mine)!r}]))"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    err = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and "was not made by demo" in err[0] and "thesis.tex" in err[0], err
    assert (mine / "thesis.tex").read_text() == "years of work" and (mine / "bags").is_dir()
    # A previous demo's folder is cleared (only its own outputs), a new one is made.
    old = tmp_path / "old_demo"
    (old / "bags" / "test-single-0000").mkdir(parents=True)
    (old / "episode.mp4").write_bytes(b"x")
    _clear_demo_out(old)
    assert old.is_dir() and list(old.iterdir()) == []
    _clear_demo_out(tmp_path / "new" / "demo")
    assert (tmp_path / "new" / "demo").is_dir()
