"""`ros2 run uesf_sim_bridge bridge` as a real process, over real DDS, real MuJoCo.

The test side is an rclpy node in this process (fixture ``rclpy_node``) that
plays the policy: it answers images with commands and records what the bridge
publishes.  Episodes are shortened with ``seek_budget`` so each run takes a few
seconds; images are small.
"""
from __future__ import annotations

import json
import math
import signal
import time

import numpy as np
import pytest

pytestmark = [pytest.mark.ros, pytest.mark.sim]

DT_NS = 100_000_000                 # the world's control period (0.1 s)
START_TIMEOUT_S = 90.0              # MuJoCo import + world build on a busy 2-core CPU
SMALL = (64, 48)                    # (W, H) test camera
SPLIT, SETTING = "test", "multi"
# The base's velocity servos settle within a few steps: |wz| below this = stopped
# (the test turns at 1 rad/s).
STOPPED_RAD_S = 0.02


# ------------------------------------------------------------------ helpers
class Recorder:
    """Subscribes the test node to the bridge's topics and keeps every message."""

    def __init__(self, node, stamped: bool = False):
        from geometry_msgs.msg import PoseArray, PoseStamped, Twist, TwistStamped
        from nav_msgs.msg import Odometry
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import CameraInfo, Image
        from std_msgs.msg import String

        self.node = node
        self.msgs: dict[str, list] = {k: [] for k in
                                      ("image", "info", "odom", "clock", "robot", "people",
                                       "instruction", "episode")}
        self.wall: dict[str, list] = {k: [] for k in self.msgs}
        latched = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)

        def keep(key):
            def cb(msg):
                self.msgs[key].append(msg)
                self.wall[key].append(time.monotonic())
                if key == "image" and self.on_image is not None:
                    self.on_image(msg)
            return cb

        self.on_image = None
        # The policy node's QoS for the camera: sensor data (best effort).
        node.create_subscription(Image, "/camera/image_raw", keep("image"), qos_profile_sensor_data)
        node.create_subscription(CameraInfo, "/camera/camera_info", keep("info"), 10)
        node.create_subscription(Odometry, "/odom", keep("odom"), 10)
        node.create_subscription(Clock, "/clock", keep("clock"), 10)
        node.create_subscription(PoseStamped, "/uesf/ground_truth/robot", keep("robot"), 10)
        node.create_subscription(PoseArray, "/uesf/ground_truth/people", keep("people"), 10)
        node.create_subscription(String, "/uesf/instruction", keep("instruction"), latched)
        node.create_subscription(String, "/uesf/episode", keep("episode"), latched)
        self.cmd_type = TwistStamped if stamped else Twist
        self.cmd_pub = node.create_publisher(self.cmd_type, "/cmd_vel", 10)

    def spin_until(self, pred, timeout: float, proc=None) -> bool:
        from rclpy.executors import SingleThreadedExecutor

        ex = SingleThreadedExecutor(context=self.node.context)
        ex.add_node(self.node)
        try:
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                if pred():
                    return True
                if proc is not None and proc.popen.poll() is not None and not pred():
                    ex.spin_once(timeout_sec=0.1)    # drain what is in flight
                    return pred()
                ex.spin_once(timeout_sec=0.02)
            return pred()
        finally:
            ex.remove_node(self.node)
            ex.shutdown()

    def spin_for(self, seconds: float) -> None:
        self.spin_until(lambda: False, seconds)

    def send(self, v: float, omega: float, stamp=None) -> None:
        from geometry_msgs.msg import TwistStamped

        msg = self.cmd_type()
        twist = msg.twist if isinstance(msg, TwistStamped) else msg
        twist.linear.x, twist.angular.z = float(v), float(omega)
        if stamp is not None:
            msg.header.stamp = stamp
        self.cmd_pub.publish(msg)

    def events(self, kind: str | None = None) -> list[dict]:
        out = [json.loads(m.data) for m in self.msgs["episode"]]
        return [e for e in out if kind is None or e["event"] == kind]


def stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def start_bridge(spawn, ros2_cmd, name: str, **params):
    args = [ros2_cmd, "run", "uesf_sim_bridge", "bridge", "--ros-args"]
    for k, v in params.items():
        text = ("true" if v else "false") if isinstance(v, bool) else str(v)
        args += ["-p", f"{k}:={text}"]
    return spawn(args, name)


def yaw_of(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


# ------------------------------------------------------------------ lockstep
def test_lockstep_run_publishes_everything_and_steps_once_per_command(rclpy_node, spawn, ros2_cmd):
    """Two short multi-person episodes in lockstep, answered with TwistStamped."""
    from uesf_sim_bridge.task.episodes import build_world, generate_episode

    seek_budget = 6
    rec = Recorder(rclpy_node, stamped=True)
    proc = start_bridge(spawn, ros2_cmd, "bridge_lockstep", mode="lockstep", stamped=True,
                        split=SPLIT, setting=SETTING, episode_index=3, num_episodes=2,
                        seek_budget=seek_budget, image_width=SMALL[0], image_height=SMALL[1],
                        lockstep_timeout_s=30.0)
    assert rec.spin_until(lambda: rec.msgs["image"], START_TIMEOUT_S, proc), proc.output()

    # --- first frame: encoding, size, frame, intrinsics -----------------------------
    img = rec.msgs["image"][0]
    assert (img.encoding, img.width, img.height, img.step) == ("rgb8", SMALL[0], SMALL[1],
                                                               3 * SMALL[0])
    assert img.header.frame_id == "camera_optical" and len(img.data) == SMALL[0] * SMALL[1] * 3
    assert rec.spin_until(lambda: rec.msgs["info"] and rec.msgs["robot"] and rec.msgs["people"],
                          10.0, proc)
    info = rec.msgs["info"][0]
    hfov = 2.0 * math.degrees(math.atan2(info.width / 2.0, info.k[0]))
    assert hfov == pytest.approx(90.0, abs=1e-6) and info.k[4] == pytest.approx(info.k[0])
    assert info.header.frame_id == "camera_optical" and (info.width, info.height) == SMALL

    # --- ground truth at step 0 equals a world built here from the same spec ----------
    spec = generate_episode(SPLIT, SETTING, 3)
    world = build_world(spec, image_size=(SMALL[1], SMALL[0]))
    people = rec.msgs["people"][0]
    expect = np.asarray(world.people_poses(), dtype=float)            # (N, 3), 0 = target
    assert people.header.frame_id == "world" and len(people.poses) == len(expect) >= 3
    got = np.array([[p.position.x, p.position.y, yaw_of(p.orientation)] for p in people.poses])
    np.testing.assert_allclose(got[:, :2], expect[:, :2], atol=1e-6)   # target first
    robot = rec.msgs["robot"][0].pose
    np.testing.assert_allclose([robot.position.x, robot.position.y, yaw_of(robot.orientation)],
                               world.robot_pose(), atol=1e-6)

    # --- the handshake: nothing moves without a command; one command = one step -------
    rec.spin_for(0.6)
    assert len(rec.msgs["image"]) == 1, "lockstep must not step without a command"
    stale = img.header.stamp.__class__(sec=0, nanosec=1)               # older than frame 0
    rec.send(0.0, 1.0, stamp=stale)
    rec.spin_for(0.6)
    assert len(rec.msgs["image"]) == 1, "a command stamped for an older frame was applied"
    for k in range(1, 4):
        rec.send(0.0, 1.0, stamp=rec.msgs["image"][-1].header.stamp)
        assert rec.spin_until(lambda: len(rec.msgs["image"]) == k + 1, 20.0, proc)
        rec.spin_for(0.3)
        assert len(rec.msgs["image"]) == k + 1, "one command advanced more than one step"
    stamps = [stamp_ns(m.header.stamp) for m in rec.msgs["image"]]
    assert np.all(np.diff(stamps) == DT_NS), stamps
    clocks = [stamp_ns(m.clock) for m in rec.msgs["clock"]]
    assert clocks[-1] == stamps[-1] and clocks == sorted(clocks)
    assert rec.spin_until(lambda: len(rec.msgs["odom"]) >= 4, 5.0, proc)
    odom = rec.msgs["odom"][-1]
    assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "base_link")
    assert stamp_ns(odom.header.stamp) == stamps[-1]
    # The same three commands applied to the in-process world give the same motion.
    start_yaw = world.robot_pose()[2]
    poses = []
    for _ in range(3):
        world.step(0.0, 1.0)
        poses.append(world.robot_pose())
    turned = math.remainder(poses[-1][2] - start_yaw, 2 * math.pi)
    assert turned > 0.15                                                 # it really turned
    assert yaw_of(odom.pose.pose.orientation) == pytest.approx(turned, abs=1e-6)
    expect_wz = math.remainder(poses[-1][2] - poses[-2][2], 2 * math.pi) / 0.1
    assert odom.twist.twist.angular.z == pytest.approx(expect_wz, abs=1e-4)
    gt = rec.msgs["robot"][-1].pose
    np.testing.assert_allclose([gt.position.x, gt.position.y], poses[-1][:2], atol=1e-6)

    # --- a late subscriber still gets the latched instruction ------------------------
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String
    late: list[str] = []
    rclpy_node.create_subscription(
        String, "/uesf/instruction", lambda m: late.append(m.data),
        QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                   durability=DurabilityPolicy.TRANSIENT_LOCAL))
    assert rec.spin_until(lambda: late, 10.0, proc)
    assert late == [spec.instruction]

    # --- play on to the end of both episodes ----------------------------------------
    rec.on_image = lambda m: rec.send(0.0, 0.0, stamp=m.header.stamp)
    rec.send(0.0, 0.0, stamp=rec.msgs["image"][-1].header.stamp)
    assert rec.spin_until(lambda: len(rec.events("end")) == 2, 60.0, proc), proc.output()
    starts, ends = rec.events("start"), rec.events("end")
    ids = [generate_episode(SPLIT, SETTING, i).episode_id for i in (3, 4)]
    assert [e["episode_id"] for e in starts] == ids and [e["episode_id"] for e in ends] == ids
    assert starts[0]["instruction"] == spec.instruction
    assert starts[0]["split"] == SPLIT and starts[0]["setting"] == SETTING and "seed" in starts[0]
    for end in ends:
        m = end["metrics"]
        assert end["outcome"] == m["outcome"] == "not_found"            # 6 steps cannot find
        assert m["steps"] == seek_budget and m["found"] is False and m["spl"] == 0.0
        assert {"success", "follow_collision", "seek_collision_steps", "path_length"} <= set(m)
    # Time never runs backwards across the episode boundary.
    all_stamps = [stamp_ns(m.header.stamp) for m in rec.msgs["image"]]
    assert all_stamps == sorted(all_stamps)
    assert rec.msgs["instruction"][-1].data == generate_episode(SPLIT, SETTING, 4).instruction
    proc.popen.wait(30)
    assert proc.popen.returncode == 0, proc.output()    # exit_on_done
    assert "Traceback" not in proc.output()


# ------------------------------------------------------------------ realtime
def test_realtime_watchdog_and_nonfinite_stop(rclpy_node, spawn, ros2_cmd):
    """Twist in realtime: turning while commanded, stopped 0.5 s after the last
    command, and a stream of NaN commands is a stream of stops."""
    rec = Recorder(rclpy_node, stamped=False)
    proc = start_bridge(spawn, ros2_cmd, "bridge_realtime", mode="realtime", split=SPLIT,
                        setting="single", episode_index=0, image_width=SMALL[0],
                        image_height=SMALL[1])
    assert rec.spin_until(lambda: len(rec.msgs["odom"]) >= 3, START_TIMEOUT_S, proc), proc.output()

    def drive(omega: float, seconds: float) -> float:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            rec.send(0.0, omega)
            rec.spin_for(0.1)
        return time.monotonic()

    def wz_between(t0: float, t1: float) -> list[float]:
        return [m.twist.twist.angular.z for m, w in zip(rec.msgs["odom"], rec.wall["odom"])
                if t0 <= w <= t1]

    t_start = time.monotonic()
    last_cmd = drive(1.0, 1.5)
    rec.spin_for(1.2)
    moving = wz_between(t_start + 0.6, last_cmd)
    assert moving and all(w == pytest.approx(1.0, abs=0.05) for w in moving), moving
    # Still commanded for most of the 0.5 s after the last command ...
    assert any(abs(w - 1.0) < 0.05 for w in wz_between(last_cmd + 0.05, last_cmd + 0.35))
    # ... and stopped once the watchdog fired (0.5 s + one tick + delivery).
    stopped = wz_between(last_cmd + 0.8, last_cmd + 1.2)
    assert stopped and all(abs(w) < STOPPED_RAD_S for w in stopped), stopped
    assert "no command on /cmd_vel for 0.50 s" in proc.output()

    # NaN commands keep the watchdog fed but must stop the robot at once.
    drive(1.0, 0.8)
    nan_start = time.monotonic()
    drive(float("nan"), 1.0)
    after_nan = wz_between(nan_start + 0.3, nan_start + 1.0)
    assert after_nan and all(abs(w) < STOPPED_RAD_S for w in after_nan), after_nan
    assert proc.wait_for("non-finite command", 5.0), proc.output()

    # Clock and odometry advance at the wall rate; SIGTERM ends it cleanly.
    clocks = [stamp_ns(m.clock) for m in rec.msgs["clock"]]
    assert clocks == sorted(clocks) and clocks[-1] - clocks[0] >= 30 * DT_NS
    assert proc.stop(signal.SIGTERM) == 0, proc.output()
    assert "Traceback" not in proc.output()


# ------------------------------------------------------------------ start-up errors
def _one_line_error(spawn, ros2_cmd, name, **params) -> str:
    proc = start_bridge(spawn, ros2_cmd, name, **params)
    proc.popen.wait(START_TIMEOUT_S)
    out = proc.output()
    assert proc.popen.returncode not in (0, None), out
    assert "Traceback" not in out, out
    errors = [line for line in out.splitlines() if "error" in line.lower()]
    assert len(errors) == 1, out
    return errors[0]


def test_unknown_episode_id_is_one_line(spawn, ros2_cmd):
    line = _one_line_error(spawn, ros2_cmd, "bad_id", episode_ids="no-such-episode")
    assert "unknown episode id 'no-such-episode'" in line


def test_malformed_episode_file_is_one_line(spawn, ros2_cmd, tmp_path):
    from uesf_sim_bridge.task.episodes import generate_episode

    good = generate_episode(SPLIT, "single", 0).to_json().replace("\n", " ")
    bad = tmp_path / "episodes.jsonl"
    bad.write_text(good + "\n{not json\n")
    line = _one_line_error(spawn, ros2_cmd, "bad_file", episode_file=str(bad))
    assert "line 2 is not valid JSON" in line and str(bad) in line
    missing = _one_line_error(spawn, ros2_cmd, "missing_file",
                              episode_file=str(tmp_path / "nope.jsonl"))
    assert "does not exist" in missing



def test_episode_file_with_a_bad_later_episode_is_refused_at_start_up(rclpy_node, spawn,
                                                                       ros2_cmd, tmp_path):
    """A NaN start in the second episode stops the bridge before the first one runs
    (it used to load, run episode 1 and crash when episode 2 was built)."""
    from uesf_sim_bridge.task.episodes import generate_episode
    rec = Recorder(rclpy_node)
    good = generate_episode(SPLIT, "single", 0).to_dict()
    bad = json.loads(json.dumps(good))
    bad["robot_start"][1] = float("nan")
    f = tmp_path / "episodes.jsonl"
    f.write_text(json.dumps(good) + "\n" + json.dumps(bad) + "\n")
    proc = start_bridge(spawn, ros2_cmd, "bad_later", mode="lockstep", episode_file=str(f),
                        image_width=SMALL[0], image_height=SMALL[1])
    assert proc.popen.wait(START_TIMEOUT_S) == 2, proc.output()
    out = proc.output()
    errors = [line for line in out.splitlines() if "error" in line.lower()]
    assert len(errors) == 1 and "line 2" in errors[0] and "robot_start" in errors[0], out
    rec.spin_for(0.5)
    assert rec.msgs["image"] == [] and rec.events() == []


def test_lockstep_policy_gone_ends_the_episode_with_an_error_and_exits_1(rclpy_node, spawn,
                                                                          ros2_cmd):
    """The policy answers three frames and disappears: after policy_timeout_s the episode
    ends with an error event (outcome aborted) and the bridge exits with code 1."""
    from geometry_msgs.msg import Twist
    rec = Recorder(rclpy_node)
    proc = start_bridge(spawn, ros2_cmd, "bridge_gone", mode="lockstep", split=SPLIT,
                        setting="single", seek_budget=50, lockstep_timeout_s=0.3,
                        policy_timeout_s=2.0, image_width=SMALL[0], image_height=SMALL[1])
    assert rec.spin_until(lambda: rec.msgs["image"], START_TIMEOUT_S, proc), proc.output()
    for k in range(3):
        n = len(rec.msgs["image"])
        rec.send(0.2, 0.0)
        assert rec.spin_until(lambda: len(rec.msgs["image"]) > n, 10.0, proc), proc.output()
    rclpy_node.destroy_publisher(rec.cmd_pub)          # the policy is gone from the graph
    rec.cmd_pub = rclpy_node.create_publisher(Twist, "/uesf/unused", 10)
    t0 = time.monotonic()
    assert rec.spin_until(lambda: rec.events("end"), 30.0, proc), proc.output()
    waited = time.monotonic() - t0
    (end,) = rec.events("end")
    assert end["outcome"] == "aborted" and "policy is gone" in end["error"], end
    assert end["metrics"]["success"] in (0, False), end
    assert waited >= 1.0, waited                       # not at the first re-publish (0.3 s)
    assert proc.popen.wait(30) == 1, proc.output()
    assert "Traceback" not in proc.output()


def test_lockstep_640x480_reaches_a_best_effort_subscriber(rclpy_node, spawn, ros2_cmd):
    """Robot-size frames (900 KiB) over a sensor-data subscription, lockstep, no losses:
    the bridge's Fast DDS profile keeps them in shared memory (docs/bridge.md)."""
    steps = 15
    rec = Recorder(rclpy_node, stamped=False)
    rec.on_image = lambda m: rec.send(0.2, 0.0)
    proc = start_bridge(spawn, ros2_cmd, "bridge_vga", mode="lockstep", split=SPLIT,
                        setting="single", image_width=640, image_height=480,
                        seek_budget=steps, lockstep_timeout_s=3)   # an int for a double: promoted
    assert rec.spin_until(lambda: rec.events("end"), START_TIMEOUT_S, proc), proc.output()
    images = rec.msgs["image"]
    assert len(images) == steps and {(m.width, m.height) for m in images} == {(640, 480)}
    assert rec.events("end")[0]["metrics"]["steps"] == steps
    assert "re-publishing" not in proc.output(), proc.output()


def test_lockstep_expert_over_dds_reaches_follow_and_matches_in_process(rclpy_node, spawn,
                                                                          ros2_cmd):
    """The privileged expert drives the bridge over DDS: the test keeps its own copy of
    the world in step (lockstep is deterministic), asks the expert on the copy and
    sends its command.  The episode is found and followed, and the end event's
    metrics equal those of an evaluator on the copy."""
    from uesf_sim_bridge.expert.expert import Expert
    from uesf_sim_bridge.task.episodes import build_world, generate_episode
    from uesf_sim_bridge.task.metrics import EpisodeEvaluator, EpisodeLimitsConfig

    index, follow_steps = 2, 10
    spec = generate_episode(SPLIT, "single", index)
    copy = build_world(spec, image_size=(SMALL[1], SMALL[0]))
    expert = Expert(copy, spec)
    evaluator = EpisodeEvaluator(spec, copy, limits=EpisodeLimitsConfig(follow_steps=follow_steps))
    rec = Recorder(rclpy_node, stamped=False)

    shown = []                                  # copy's pose at each frame the bridge showed

    def answer(_img):
        if evaluator.done:
            return
        shown.append(copy.robot_pose())
        v, omega = expert.act()
        rec.send(v, omega)
        copy.step(v, omega)
        evaluator.update()

    rec.on_image = answer
    proc = start_bridge(spawn, ros2_cmd, "bridge_expert", mode="lockstep", split=SPLIT,
                        setting="single", episode_index=index, follow_steps=follow_steps,
                        image_width=SMALL[0], image_height=SMALL[1])
    assert rec.spin_until(lambda: rec.events("end"), START_TIMEOUT_S, proc), proc.output()
    end = rec.events("end")[0]
    expect = evaluator.result()
    assert end["outcome"] == "success" and expect["outcome"] == "success"
    assert end["metrics"] == expect
    assert end["metrics"]["found_step"] is not None and end["metrics"]["follow_successes"] > 0
    # Ground truth followed the same trajectory, frame by frame.
    gt = np.array([[m.pose.position.x, m.pose.position.y] for m in rec.msgs["robot"]])
    assert len(gt) == len(shown) == end["metrics"]["steps"]
    np.testing.assert_allclose(gt, np.asarray(shown)[:, :2], atol=1e-6)


def test_realtime_episode_sequence_then_idle(rclpy_node, spawn, ros2_cmd):
    """Realtime, two 2-second episodes back to back, then idling (exit_on_done false)."""
    seek_budget = 20
    rec = Recorder(rclpy_node)
    proc = start_bridge(spawn, ros2_cmd, "bridge_idle", mode="realtime", split=SPLIT,
                        setting="single", episode_index=5, num_episodes=2,
                        seek_budget=seek_budget, exit_on_done=False, image_width=SMALL[0],
                        image_height=SMALL[1])
    assert rec.spin_until(lambda: len(rec.events("end")) == 2, START_TIMEOUT_S, proc), \
        proc.output()
    rec.spin_for(1.0)
    assert proc.popen.poll() is None, "exit_on_done:=false must keep the node up"
    assert [e["event"] for e in rec.events()] == ["start", "end", "start", "end"]
    assert all(e["metrics"]["steps"] == seek_budget for e in rec.events("end"))
    # Each episode shows frames 0 .. seek_budget-1 and the clock goes on: episode 1 at
    # t = 1..20 dt, episode 2 at t = 21..40 dt.  Realtime does not wait for
    # subscribers, so the frames sent before this subscription matched are gone (under
    # load discovery took ~2.7 s, into episode 2): what arrives must be consecutive
    # control steps that carry on past episode 1's clock and end at 40 dt.
    stamps = [stamp_ns(m.header.stamp) for m in rec.msgs["image"]]
    assert stamps == sorted(set(stamps)), stamps
    second = [t for t in stamps if t > seek_budget * DT_NS]
    assert second, stamps
    assert second == list(range(second[0], 2 * seek_budget * DT_NS + 1, DT_NS)), stamps
    assert "idling" in proc.output()
    assert proc.stop() == 0


def test_lockstep_republishes_the_frame_when_no_command_comes(rclpy_node, spawn, ros2_cmd):
    """Deadlock guard: without an answer the same frame (same stamp) comes again, and
    a re-publish never advances physics."""
    rec = Recorder(rclpy_node)
    proc = start_bridge(spawn, ros2_cmd, "bridge_guard", mode="lockstep", split=SPLIT,
                        setting="single", seek_budget=5, lockstep_timeout_s=0.4,
                        image_width=SMALL[0], image_height=SMALL[1])
    assert rec.spin_until(lambda: rec.msgs["image"], START_TIMEOUT_S, proc), proc.output()
    rec.spin_for(1.5)
    stamps = {stamp_ns(m.header.stamp) for m in rec.msgs["image"]}
    assert len(rec.msgs["image"]) >= 3 and len(stamps) == 1, len(rec.msgs["image"])
    assert "re-publishing it" in proc.output()
    n = len(rec.msgs["image"])
    rec.send(0.0, 0.5)
    assert rec.spin_until(lambda: len(rec.msgs["image"]) > n, 10.0, proc)
    assert stamp_ns(rec.msgs["image"][n].header.stamp) == stamps.pop() + DT_NS
