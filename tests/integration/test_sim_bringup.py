"""`ros2 run uesf_bringup sim`: the real bridge, policy node and recorder as
processes; outcomes and metrics printed, a bag per episode that replay_check
reproduces, the last command zero, no orphaned process, and a clean stop on
SIGINT.  (What sim and demo make without starting nodes: tests/unit/bringup/test_sim_outputs.py.)"""
from __future__ import annotations

import os
import signal
import subprocess
import time
import uuid
from pathlib import Path

import pytest

from helpers import default_sigint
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
