"""An episode's bag as plain arrays, and the demo's pictures drawn from it.

    tr = trace_from_bag("outputs/demo/bags/test-single-0000")
    write_video(tr, Path("episode.mp4"))            # camera beside a top-down map
    plot_router_weights(tr, Path("router_weights.png"))   # p_seek, p_follow; the paper's Fig. 3

``trace_from_bag`` reads the camera frames, the ground-truth poses of the robot and
the people, the router weights, the phase and the episode's start and end events
from a bag that ``sim --record`` (or ``record``) wrote.  The video's map is drawn
by ``uesf_sim_bridge.viz.video`` from the episode's apartment, regenerated from its
id; the true stage z_t of the plot is seek until the end event's found step,
follow after.  No rclpy.
"""
from __future__ import annotations

import bisect
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .bags import BagReader
from .bags.replay_check import image_to_rgb

__all__ = ["EpisodeTrace", "found_time", "plot_router_weights", "trace_from_bag", "write_video"]


@dataclass
class EpisodeTrace:
    """One recorded episode, from its bag (plain arrays)."""

    frames: list = field(default_factory=list)          # (H, W, 3) uint8 RGB per camera frame
    frame_t: list = field(default_factory=list)         # sim time of each frame [s]
    robot: list = field(default_factory=list)           # (t, x, y, yaw) per step
    people: list = field(default_factory=list)          # (t, (N, 3) x, y, yaw) per step
    router: list = field(default_factory=list)          # (t, p_seek, p_follow) per tick
    phase: list = field(default_factory=list)           # (t, phase) per tick
    start: dict = field(default_factory=dict)           # /uesf/episode start event
    end: dict = field(default_factory=dict)             # /uesf/episode end event


def trace_from_bag(bag_path) -> EpisodeTrace:
    tr = EpisodeTrace()
    clock = 0.0

    def stamp(h):
        return h.stamp.sec + h.stamp.nanosec * 1e-9

    with BagReader(bag_path) as r:
        for m in r.messages():
            if m.topic == "/clock":
                c = m.decode().clock
                clock = c.sec + c.nanosec * 1e-9
            elif m.topic == "/camera/image_raw":
                img = m.decode()
                tr.frames.append(image_to_rgb(img))
                tr.frame_t.append(stamp(img.header))
            elif m.topic == "/uesf/ground_truth/robot":
                ps = m.decode()
                q = ps.pose.orientation
                yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
                tr.robot.append((stamp(ps.header), ps.pose.position.x, ps.pose.position.y, yaw))
            elif m.topic == "/uesf/ground_truth/people":
                pa = m.decode()
                arr = [(p.position.x, p.position.y,
                        math.atan2(2 * (p.orientation.w * p.orientation.z),
                                   1 - 2 * p.orientation.z ** 2)) for p in pa.poses]
                tr.people.append((stamp(pa.header), arr))
            elif m.topic == "/uesf/router_weights":
                d = list(m.decode().data)
                if len(d) >= 2:
                    tr.router.append((clock, float(d[0]), float(d[1])))
            elif m.topic == "/uesf/phase":
                tr.phase.append((clock, m.decode().data))
            elif m.topic == "/uesf/episode":
                try:
                    ev = json.loads(m.decode().data)
                except json.JSONDecodeError:
                    continue
                if isinstance(ev, dict) and ev.get("event") in ("start", "end"):
                    setattr(tr, ev["event"], ev)
    return tr


def found_time(tr: EpisodeTrace) -> float | None:
    """Sim time at which the true stage z_t switched to follow (None: never found)."""
    step = (tr.end.get("metrics") or {}).get("found_step")
    if step is None or not tr.robot:
        return None
    return tr.robot[min(int(step), len(tr.robot) - 1)][0]


def plot_router_weights(tr: EpisodeTrace, png: Path) -> Path:
    """p_seek and p_follow over time with the true stage marked (paper Fig. 3)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8, 3.2), dpi=120)
    if tr.router:
        t = [x[0] for x in tr.router]
        ax.plot(t, [x[1] for x in tr.router], label="p_seek", color="tab:orange")
        ax.plot(t, [x[2] for x in tr.router], label="p_follow", color="tab:green")
    else:
        ax.text(0.5, 0.5, "no router weights (single-head checkpoint)", ha="center",
                transform=ax.transAxes)
    t_end = max([x[0] for x in tr.robot] + [x[0] for x in tr.router] + [0.0])
    tf = found_time(tr)
    if tf is not None:
        ax.axvspan(tf, t_end, color="tab:green", alpha=0.12, label="true stage: follow")
        ax.axvline(tf, color="k", ls="--", lw=1)
    ax.axvspan(min([x[0] for x in tr.robot] + [0.0]), tf if tf is not None else t_end,
               color="tab:orange", alpha=0.08, label="true stage: seek")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("router weight")
    ax.set_title(f"{tr.start.get('episode_id', '')}: {tr.end.get('outcome', '')}")
    ax.legend(loc="center right", fontsize=8)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png)
    plt.close(fig)
    return png


class _TraceWorld:
    """What video.EpisodeVideo reads from a world, served from a bag's ground truth."""

    def __init__(self, apartment):
        self.apartment = apartment
        self._robot = (0.0, 0.0, 0.0)
        self._people = np.zeros((0, 3))
        self._path: list[tuple[float, float]] = []

    def set(self, robot, people) -> None:
        self._robot, self._people = robot, np.asarray(people, dtype=float).reshape(-1, 3)
        if not self._path or self._path[-1] != tuple(robot[:2]):
            self._path.append(tuple(robot[:2]))

    @property
    def robot_path(self) -> np.ndarray:
        return np.asarray(self._path, dtype=float).reshape(-1, 2)        # (T, 2) xy

    def robot_pose(self):
        return self._robot

    def people_poses(self):
        return self._people


def write_video(tr: EpisodeTrace, path: Path) -> Path | None:
    """Camera beside a top-down map, one video frame per camera frame."""
    # imported here: the episode's world code brings in MuJoCo, which only the video needs
    from uesf_sim_bridge.task.episodes import generate_episode, parse_episode_id
    from uesf_sim_bridge.viz.video import EpisodeVideo
    from uesf_sim_bridge.world.layout import generate_apartment
    spec = generate_episode(*parse_episode_id(tr.start["episode_id"]))
    world = _TraceWorld(generate_apartment(spec.scene_seed))
    video = EpisodeVideo(path, world)
    robot_t = [x[0] for x in tr.robot]
    people_t = [x[0] for x in tr.people]
    phase_t = [x[0] for x in tr.phase]
    for frame, t in zip(tr.frames, tr.frame_t):
        i = max(0, bisect.bisect_right(robot_t, t + 1e-6) - 1)
        j = max(0, bisect.bisect_right(people_t, t + 1e-6) - 1)
        k = bisect.bisect_right(phase_t, t + 1e-6)
        if tr.robot:
            world.set(tuple(tr.robot[i][1:]), tr.people[j][1] if tr.people else [])
        video.add(frame, phase=tr.phase[k][1] if k < len(tr.phase) else "")
    return video.close()
