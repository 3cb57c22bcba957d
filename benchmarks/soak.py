"""Soak run of the whole stack: bridge (realtime) + policy node + collision monitor + recorder.

    source ros2_ws/install/setup.bash
    python benchmarks/soak.py [--minutes 30] [--warmup 60] [--json out.json] [--keep DIR]

The sim --safety graph (policy -> /cmd_vel_in -> collision_monitor -> /cmd_vel ->
bridge) runs for --minutes of wall time with the recorder on camera, scan,
commands, odometry and clock.  Printed (never asserted; the figures the issue
names):
- RSS of each process (its whole process group) at start and end, and growth.  "Start" is
  taken --warmup seconds after the first camera frame, not at launch: the bridge builds its
  first world and GL context (about 110 MB at 640 x 480) only when the first episode starts,
  and the first episodes' allocations settle; RSS is also sampled every minute
  (rss_mb_series) and the growth over the second half reported, which tells a leak (it
  keeps growing) from a plateau;
- control tick jitter: intervals between the policy's commands (/cmd_vel_in),
  p50 / p99 / max (goal: no tick later than 150 ms), the camera's intervals beside
  them, and each late tick with the longest camera interval around it: over
  150 ms too, the world stood still (the node's timer runs on sim time), under it
  the controller itself was late; and whether an episode started in it (the bridge
  builds the next episode's world and renders its first frame between two ticks); and
  the cause that the policy node's own /diagnostics and the next interval tell
  (`late_tick_cause`: world paused, slow step, tick skipped, delivered late, unknown);
- camera, scan and command rates;
- messages recorded vs published: per stamped topic, the stamps this script
  received after the bag's first one against the bag's count, and how many of
  them the bag lacks (goal: none).  This script's own reliable subscriber is a
  lower bound of what was published: under load a slow reader can lose samples
  of the publishers' KEEP_LAST history, the recorder then holding more;
- whether the bag opens afterwards.
tests/integration/test_soak.py runs a short version.
"""
from __future__ import annotations

import argparse
import bisect
import json
import os
import shutil
import signal
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

from uesf_sim_bridge.ros.procs import ChildProcess

os.environ.setdefault("ROS_DOMAIN_ID", str(10 + os.getpid() % 90))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("MUJOCO_GL", "egl")

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "src/uesf_bringup/config"
READY_TIMEOUT_S = 180.0          # model load on a busy 2-core CPU
WARMUP_S = 60.0                  # after the first camera frame: RSS "at start" is taken here
SAMPLE_S = 60.0                  # RSS sampling period
STOP_TIMEOUT_S = 20.0
# Recorded topics; the stamped ones are compared stamp by stamp.
STAMPED_TOPICS = ("/camera/image_raw", "/scan")
RECORD_TOPICS = (*STAMPED_TOPICS, "/cmd_vel", "/cmd_vel_in", "/odom", "/clock")
PAGE_KB = 1                       # VmRSS is reported in kB
LATE_MS = 150.0                   # the bound on a control tick
EPISODE_START_SLACK_S = 0.3       # an episode start this close to a late tick is taken as its cause
PERIOD_MS = 100.0                 # the control period (policy.yaml's control_rate_hz 10)
BUNCHED_MS = 50.0                 # a command this soon after a late one was published on time behind it
POLICY_DIAG = "uesf_policy"       # the policy node's DiagnosticStatus name (uesf_policy_node.ros.node)


def percentile(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(round(q / 100.0 * (len(s) - 1))))] if s else float("nan")


def gap_stats(times: list[float], late_ms: float = LATE_MS) -> dict:
    """p50 / p99 / max of the intervals between arrival times [s], in ms, and how many exceed late_ms."""
    gaps = [(b - a) * 1e3 for a, b in zip(times, times[1:])]
    return {"p50": statistics.median(gaps) if gaps else float("nan"), "p99": percentile(gaps, 99),
            "max": max(gaps) if gaps else float("nan"), f"over_{late_ms:.0f}ms": sum(1 for g in gaps if g > late_ms),
            "n": len(gaps)}


def late_gaps(ticks: list[float], frames: list[float], late_ms: float = LATE_MS) -> list[tuple[float, float, float]]:
    """(start [s], length [ms], the longest camera interval overlapping it [ms]) of every tick interval
    over late_ms.  When that camera interval is over late_ms too, the world stood still (the bridge
    builds the next episode's world; sim time and the node's timer wait): the command followed the
    frames.  When it is not, frames kept coming and the controller itself was late."""
    out = []
    for a, b in zip(ticks, ticks[1:]):
        if (b - a) * 1e3 <= late_ms:
            continue
        lo, hi = max(0, bisect.bisect_right(frames, a) - 1), min(len(frames), bisect.bisect_left(frames, b) + 1)
        around = frames[lo:hi]
        longest = max(((y - x) * 1e3 for x, y in zip(around, around[1:])), default=float("nan"))
        out.append((a, (b - a) * 1e3, longest))
    return out


def diag_after(diags: list[tuple[float, int, float]], t: float) -> tuple[int, float] | None:
    """The policy node's report on the second that holds time t: diags are (arrival [s], skipped_ticks,
    step_ms_max since the previous report), in order.  -> (ticks it skipped in that second, its longest
    step in it [ms]) from the first report after t; None without one (or without the one before)."""
    i = bisect.bisect_left([d[0] for d in diags], t)
    if i == 0 or i >= len(diags):
        return None
    return diags[i][1] - diags[i - 1][1], diags[i][2]


def late_tick_cause(camera_gap_ms: float, next_ms: float | None, diag: tuple[int, float] | None,
                    late_ms: float = LATE_MS + PERIOD_MS) -> str:
    """Why a command interval was late, from what the soak sees:
    - "world paused": the camera paused as long (the bridge built a world; sim time stood still);
    - "slow step": the node skipped a period and one of its steps that second took over a period, or
      it skipped none and its longest step that second is at least the interval's lateness
      (late_ms, the interval, minus one period);
    - "tick skipped": the node skipped a period with no step that long (its sim-time timer saw the
      clock move two periods at once);
    - "delivered late": the node skipped nothing and the next command came right behind this one
      (published on time, delivered in a bunch);
    - "unknown": none of these (e.g. no diagnostics around it)."""
    if camera_gap_ms > LATE_MS:
        return "world paused"
    if diag is not None and diag[0] > 0:
        return "slow step" if diag[1] > PERIOD_MS else "tick skipped"
    if diag is not None and diag[1] >= late_ms - PERIOD_MS:
        return "slow step"      # a step that long holds the one-threaded executor: the tick fires late
    if diag is not None and next_ms is not None and next_ms < BUNCHED_MS:
        return "delivered late"
    return "unknown"


def spans_episode_start(a: float, b: float, starts: list[float], slack_s: float = EPISODE_START_SLACK_S) -> bool:
    """Whether an episode start event arrived within the interval [a, b] (widened by slack_s: the
    event is published before the new episode's first frame, and DDS delivers it a little apart)."""
    i = bisect.bisect_left(starts, a - slack_s)
    return i < len(starts) and starts[i] <= b + slack_s


def group_rss_mb(pgid: int) -> float:
    """Resident memory of every process in a process group [MB]."""
    total_kb = 0
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            if int(stat.rsplit(")", 1)[1].split()[2]) != pgid:      # field 5: pgrp
                continue
            for line in (d / "status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total_kb += int(line.split()[1]) * PAGE_KB
        except (OSError, ValueError, IndexError):
            continue
    return total_kb / 1024.0


def child(name: str, args: list[str], log: Path) -> ChildProcess:
    """A child in its own process group (its RSS is the group's), stopped with the group."""
    return ChildProcess(args, log, name=name, signal_group=True, stop_timeout_s=STOP_TIMEOUT_S)


class Listener:
    """Our own reliable subscribers: stamps, arrival times and counts."""

    def __init__(self):
        import rclpy
        from geometry_msgs.msg import Twist
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Image, LaserScan
        from std_msgs.msg import String

        rclpy.init()
        self.rclpy = rclpy
        self.node = rclpy.create_node("uesf_soak")
        self.lock = threading.Lock()
        self.stamps = {t: [] for t in STAMPED_TOPICS}
        self.arrivals: dict[str, list[float]] = {t: [] for t in ("/cmd_vel", "/cmd_vel_in",
                                                                 *STAMPED_TOPICS)}
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        for topic, typ in (("/camera/image_raw", Image), ("/scan", LaserScan),
                           ("/cmd_vel", Twist), ("/cmd_vel_in", Twist)):
            self.node.create_subscription(typ, topic, self._keep(topic), qos)
        # episode starts (/uesf/episode "start" events): a late tick that spans one is the bridge
        # building the next episode, not the loop of a running one
        self.episode_starts: list[float] = []
        self.node.create_subscription(String, "/uesf/episode", self._episode_event,
                                      QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                                                 durability=DurabilityPolicy.TRANSIENT_LOCAL))
        # the policy node's own report each second: its skipped ticks and its longest step
        from diagnostic_msgs.msg import DiagnosticArray
        self.diags: list[tuple[float, int, float]] = []
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._diagnostics, qos)
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.node)
        self.thread = threading.Thread(target=self.ex.spin, daemon=True)
        self.thread.start()

    def _keep(self, topic):
        def cb(msg):
            now = time.monotonic()
            with self.lock:
                self.arrivals[topic].append(now)
                if topic in self.stamps:
                    self.stamps[topic].append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
        return cb

    def _diagnostics(self, msg):
        now = time.monotonic()
        for status in msg.status:
            if status.name != POLICY_DIAG:
                continue
            v = {kv.key: kv.value for kv in status.values}
            try:
                row = (now, int(v["skipped_ticks"]), float(v.get("step_ms_max", "nan")))
            except (KeyError, ValueError):
                continue
            with self.lock:
                self.diags.append(row)

    def _episode_event(self, msg):
        now = time.monotonic()
        try:
            started = json.loads(msg.data).get("event") == "start"
        except (ValueError, AttributeError):
            return
        if started:
            with self.lock:
                self.episode_starts.append(now)

    def close(self):
        self.ex.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown()


def bag_stamps(bag_dir: Path) -> tuple[dict, dict]:
    """({stamped topic: [header stamps]}, {topic: count}) of the recorded bag."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Image, LaserScan

    from uesf_bringup.bags import BagReader

    reader = BagReader(bag_dir)
    types = {"/camera/image_raw": Image, "/scan": LaserScan}
    stamps = {t: [] for t in STAMPED_TOPICS}
    for m in reader.messages(STAMPED_TOPICS):
        h = deserialize_message(m.data, types[m.topic]).header.stamp
        stamps[m.topic].append(h.sec * 10**9 + h.nanosec)
    return stamps, dict(reader.counts)


def _check_alive(children: dict[str, ChildProcess]) -> None:
    dead = [n for n, c in children.items() if c.popen.poll() is not None]
    if dead:
        raise SystemExit(f"soak: {', '.join(dead)} exited early:\n"
                         + "\n".join(children[n].output()[-2000:] for n in dead))


def _second_half_growth(points: list[tuple[float, float]]) -> float:
    """RSS at the end minus RSS at the sample nearest the middle of the window [MB]."""
    mid = points[-1][0] / 2.0
    at_mid = min(points, key=lambda p: abs(p[0] - mid))[1]
    return points[-1][1] - at_mid


def run(minutes: float, work: Path, warmup_s: float = WARMUP_S) -> dict:
    ros2 = shutil.which("ros2")
    if ros2 is None:
        raise SystemExit("soak: `ros2` is not on PATH: source ros2_ws/install/setup.bash first")
    bag = work / "bag"
    listener = Listener()
    children: dict[str, ChildProcess] = {}
    try:
        children["record"] = child("record", [ros2, "run", "uesf_bringup", "record", "--out",
                                              str(bag), "--topics", *RECORD_TOPICS, "--ros-args",
                                              "--params-file", str(CONFIG / "record.yaml")],
                                   work / "record.log")
        if not children["record"].wait_for("recording", 60):
            raise SystemExit(f"soak: the recorder did not start:\n{children['record'].output()}")
        children["monitor"] = child("monitor", [
            ros2, "run", "uesf_policy_node", "collision_monitor", "--ros-args", "--params-file",
            str(CONFIG / "collision_monitor.yaml"), "-p", "use_sim_time:=true",
            "-p", "cmd_vel_in_topic:=/cmd_vel_in"], work / "monitor.log")
        children["policy"] = child("policy", [
            ros2, "run", "uesf_policy_node", "policy", "--ros-args", "--params-file",
            str(CONFIG / "policy.yaml"), "-r", "/cmd_vel:=/cmd_vel_in"], work / "policy.log")
        if not children["policy"].wait_for("uesf_policy ready", READY_TIMEOUT_S):
            raise SystemExit(f"soak: the policy did not start:\n{children['policy'].output()}")
        episodes = int(minutes * 60 / 30) + 2          # generous: episodes end early too
        children["bridge"] = child("bridge", [
            ros2, "run", "uesf_sim_bridge", "bridge", "--ros-args", "-p", "mode:=realtime",
            "-p", "exit_on_done:=false", "-p", f"num_episodes:={episodes}"], work / "bridge.log")
        first_frame_by = time.monotonic() + READY_TIMEOUT_S
        while not listener.arrivals["/camera/image_raw"]:
            if time.monotonic() > first_frame_by:
                raise SystemExit(f"soak: no camera frame within {READY_TIMEOUT_S:.0f} s:\n"
                                 f"{children['bridge'].output()[-2000:]}")
            _check_alive(children)
            time.sleep(0.5)
        time.sleep(warmup_s)
        t_start = time.monotonic()
        rss_start = {n: group_rss_mb(c.popen.pid) for n, c in children.items()}
        series = {n: [(0.0, v)] for n, v in rss_start.items()}
        end, next_sample = t_start + minutes * 60.0, t_start + SAMPLE_S
        while time.monotonic() < end:
            _check_alive(children)
            if time.monotonic() >= next_sample:
                next_sample += SAMPLE_S
                for n, c in children.items():
                    series[n].append(((time.monotonic() - t_start) / 60.0, group_rss_mb(c.popen.pid)))
            time.sleep(1.0)
        t_end = time.monotonic()
        rss_end = {n: group_rss_mb(c.popen.pid) for n, c in children.items()}
        for n, v in rss_end.items():
            series[n].append(((t_end - t_start) / 60.0, v))
        codes = {}
        for name in ("bridge", "policy", "monitor"):       # publishers first, recorder last
            codes[name] = children[name].stop()
        time.sleep(1.0)
        codes["record"] = children["record"].stop()
    finally:
        for c in children.values():
            if c.popen.poll() is None:
                c.stop(signal.SIGKILL)
        listener.close()

    with listener.lock:
        arrivals = {k: list(v) for k, v in listener.arrivals.items()}
        ours = {k: list(v) for k, v in listener.stamps.items()}
        starts = list(listener.episode_starts)
        diags = list(listener.diags)
    window = t_end - t_start
    ticks = [t for t in arrivals["/cmd_vel_in"] if t_start <= t <= t_end]
    frames = [t for t in arrivals["/camera/image_raw"] if t_start <= t <= t_end]
    rates = {k: sum(1 for t in v if t_start <= t <= t_end) / window for k, v in arrivals.items()}
    try:
        recorded, counts = bag_stamps(bag)
        bag_ok, bag_error = True, ""
    except Exception as exc:  # noqa: BLE001 - reported, not raised: it is a figure
        recorded, counts, bag_ok, bag_error = {t: [] for t in STAMPED_TOPICS}, {}, False, str(exc)
    compare = {}
    for topic in STAMPED_TOPICS:
        rec = recorded[topic]
        first = min(rec) if rec else 0
        published = [s for s in ours[topic] if s >= first]
        compare[topic] = {"published": len(published), "recorded": len(rec),
                          "missing": len(set(published) - set(rec))}
    return {
        "minutes": window / 60.0,
        "rss_mb_start": rss_start, "rss_mb_end": rss_end,
        "rss_mb_growth": {n: rss_end[n] - rss_start[n] for n in rss_start},
        "rss_mb_growth_second_half": {n: _second_half_growth(series[n]) for n in series},
        "rss_mb_series": series, "warmup_s": warmup_s,
        "tick_ms": gap_stats(ticks),
        "frame_ms": gap_stats(frames),
        "late_ticks": [_late_tick(a, ms, cam, t_start, ticks, starts, diags)
                       for a, ms, cam in late_gaps(ticks, frames)],
        "episode_starts": sum(1 for t in starts if t_start <= t <= t_end),
        "rates_hz": rates, "recorded_vs_published": compare, "bag_counts": counts,
        "bag_opens": bag_ok, "bag_error": bag_error, "exit_codes": codes,
        "load_average": os.getloadavg()[0],
    }


def _late_tick(a: float, ms: float, cam: float, t_start: float, ticks: list[float], starts: list[float],
               diags: list[tuple[float, int, float]]) -> dict:
    b = a + ms / 1e3
    i = bisect.bisect_left(ticks, b)
    next_ms = (ticks[i + 1] - ticks[i]) * 1e3 if i + 1 < len(ticks) else None
    diag = diag_after(diags, b)
    return {"at_s": a - t_start, "ms": ms, "camera_gap_ms": cam,
            "episode_start": spans_episode_start(a, b, starts), "next_ms": next_ms,
            "policy_skipped": None if diag is None else diag[0],
            "policy_step_ms_max": None if diag is None else diag[1],
            "cause": late_tick_cause(cam, next_ms, diag, ms)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=30.0, help="wall minutes of the soak")
    p.add_argument("--warmup", type=float, default=WARMUP_S,
                   help="seconds after the first camera frame before RSS 'at start' is taken")
    p.add_argument("--json", help="write the figures here")
    p.add_argument("--keep", type=Path, help="keep logs and the bag in this folder")
    a = p.parse_args(argv)
    if a.keep:
        a.keep.mkdir(parents=True, exist_ok=True)
        out = run(a.minutes, a.keep, a.warmup)
    else:
        with tempfile.TemporaryDirectory(prefix="uesf_soak_") as tmp:
            out = run(a.minutes, Path(tmp), a.warmup)
    print(f"soak {out['minutes']:.1f} min after {out['warmup_s']:.0f} s of warm-up (load average "
          f"{out['load_average']:.1f}, 2-core CPU)")
    for n in out["rss_mb_start"]:
        print(f"  RSS {n:8s} {out['rss_mb_start'][n]:7.1f} -> {out['rss_mb_end'][n]:7.1f} MB "
              f"({out['rss_mb_growth'][n]:+.1f}; second half {out['rss_mb_growth_second_half'][n]:+.1f})")
    t = out["tick_ms"]
    print(f"  control ticks (policy commands): p50 {t['p50']:.1f} ms  p99 {t['p99']:.1f} ms  "
          f"max {t['max']:.1f} ms  over 150 ms: {t['over_150ms']} of {t['n']}")
    f = out["frame_ms"]
    print(f"  camera frames (bridge): p50 {f['p50']:.1f} ms  p99 {f['p99']:.1f} ms  "
          f"max {f['max']:.1f} ms  over 150 ms: {f['over_150ms']} of {f['n']}")
    late = out["late_ticks"]
    paused = [g for g in late if g["camera_gap_ms"] > LATE_MS]
    print(f"  late ticks: {len(paused)} with a camera gap over 150 ms around them (the world stood still), "
          f"{len(late) - len(paused)} while frames kept coming (the controller's)")
    inside = [g for g in late if not g["episode_start"]]
    print(f"  late ticks at one of the {out['episode_starts']} episode starts: {len(late) - len(inside)} (the bridge "
          "sends the new instruction one period before the first frame); inside episodes: "
          f"{len(inside)}, max {max((g['ms'] for g in inside), default=0.0):.1f} ms")
    causes = {}
    for g in late:
        causes[g["cause"]] = causes.get(g["cause"], 0) + 1
    print("  late ticks by cause: " + (", ".join(f"{k} {v}" for k, v in sorted(causes.items())) or "none"))
    for g in inside:
        print(f"    inside an episode at {g['at_s']:.1f} s: {g['ms']:.1f} ms, camera {g['camera_gap_ms']:.1f} ms, "
              f"next {g['next_ms'] if g['next_ms'] is None else round(g['next_ms'], 1)} ms, policy skipped "
              f"{g['policy_skipped']}, longest step {g['policy_step_ms_max']} ms: {g['cause']}")
    print("  rates: " + ", ".join(f"{k} {v:.2f} Hz" for k, v in out["rates_hz"].items()))
    for topic, c in out["recorded_vs_published"].items():
        print(f"  {topic}: recorded {c['recorded']} / published {c['published']} "
              f"(missing {c['missing']})")
    print(f"  bag opens: {out['bag_opens']} {out['bag_error']}  exit codes: {out['exit_codes']}")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
