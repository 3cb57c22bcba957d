"""The collision monitor's logic, plain Python (no rclpy): scan points in, a
safe (v, omega) out.

ros-interfaces.md, section Collision monitor: between the policy and the base,
stop and slowdown polygons and an approach mode (time before collision), with
the parameter names of Nav2's collision_monitor; a stale scan stops the base.
``collision_monitor_node.py`` is the thin ROS adapter; ``bench --safety`` runs
this same class in-process on the simulated scan.

Semantics (Nav2's, for the action types implemented here):

- every polygon is a zone in the base frame (x forward, y left): ``polygon``
  (vertices) or ``circle`` (radius about the base centre);
- ``stop``: at least ``min_points`` scan points inside the zone -> (0, 0);
- ``slowdown``: at least ``min_points`` inside -> the command times
  ``slowdown_ratio``;
- ``approach``: the zone is the robot's footprint; it is moved along the
  command (a unicycle arc) in ``simulation_time_step`` steps up to
  ``time_before_collision``; if it holds ``min_points`` points at time t, the
  command is scaled by t / time_before_collision, so that at the scaled speed
  the collision is always ``time_before_collision`` away (the robot slows down
  as it approaches and never reaches the obstacle);
- several zones triggered: the most restrictive wins (the smallest scale;
  the first in ``polygons`` order on a tie);
- no scan yet, or the latest older than ``source_timeout``: stop.

Nav2 scales the whole command (v and omega alike).  One departure from Nav2,
on by default (``ignore_receding``): the base is a disc turning about its
centre, so only the forward speed v changes its distance to a point p, at the
rate -v * p_x / |p|, and turning never does.  So a zone acts only on points
the command brings closer (v * p_x > 0), and an action limits v only (omega
passes): turning in place and driving away from an obstacle are let through.
Without it a stop zone that holds a wall blocks every command, the way out
included, and the base is stuck for good (measured: the expert stalled against
walls and lost the target in 2 of 6 multi episodes; the shipped checkpoint,
which drives into walls, sat stopped in 87 % of its steps).
"""
from __future__ import annotations

import ast
import math
from dataclasses import dataclass, field

import numpy as np

ACTION_STOP = "stop"
ACTION_SLOWDOWN = "slowdown"
ACTION_APPROACH = "approach"
ACTION_NONE = "none"            # a zone that is only reported (Nav2's collision detector)
ACTION_TYPES = (ACTION_STOP, ACTION_SLOWDOWN, ACTION_APPROACH, ACTION_NONE)
SHAPE_TYPES = ("polygon", "circle")
# What the monitor reports when no zone acts (Nav2's state: DO_NOTHING).
ACTION_DO_NOTHING = "do_nothing"
# Reasons for a stop that no zone caused (the state's polygon field names them).
STALE_SCAN = "stale_scan"
NO_INPUT = "no_input"
# Nav2's defaults for the per-polygon parameters.
DEFAULT_MIN_POINTS = 4
DEFAULT_SLOWDOWN_RATIO = 0.5
DEFAULT_TIME_BEFORE_COLLISION_S = 2.0
DEFAULT_SIMULATION_TIME_STEP_S = 0.1
# The bridge's command watchdog (ros-interfaces.md): no input this long -> zero.
DEFAULT_CMD_VEL_IN_TIMEOUT_S = 0.5
# A 10 Hz scan missed for 5 periods is stale (Nav2's default is 2 s; a 1 m/s
# base drives 0.5 m in 0.5 s, past any of our zones).
DEFAULT_SOURCE_TIMEOUT_S = 0.5
# Approach: at most this many simulated steps (time_before_collision / step).
MAX_SIMULATION_STEPS = 1000
# Approach: points within the footprint's travel plus this are simulated (a margin for
# rounding only: a point beyond the travel is never inside, so the answer is the same).
NEAR_MARGIN_M = 1e-6
# The node name both ours and Nav2's collision monitor use: the YAML section.
NODE_NAME = "collision_monitor"
# The shipped parameter file, in uesf_bringup's config (share/ once installed).
PARAMS_FILE = "collision_monitor.yaml"


class CollisionMonitorConfigError(ValueError):
    """A bad polygon or monitor parameter; the message says how to fix it."""


def parse_points(text: str | list | tuple) -> tuple[tuple[float, float], ...]:
    """Nav2's ``points`` (Jazzy: a string "[[x, y], ...]"; older: a flat [x, y, ...])."""
    value = text
    if isinstance(text, str):
        try:
            value = ast.literal_eval(text.strip()) if text.strip() else []
        except (ValueError, SyntaxError):
            raise CollisionMonitorConfigError(
                f"points {text!r} is not a list like \"[[0.5, 0.3], [0.5, -0.3], [0.0, -0.3]]\"") \
                from None
    try:
        arr = np.asarray(value, dtype=float) if len(value) else np.zeros((0, 2))
    except (TypeError, ValueError):
        raise CollisionMonitorConfigError(
            f"points must be [[x, y], ...] pairs in metres, got {text!r}") from None
    if arr.ndim == 1 and arr.size % 2 == 0:
        arr = arr.reshape(-1, 2)                      # flat [x0, y0, x1, y1, ...]
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise CollisionMonitorConfigError(
            f"points must be [[x, y], ...] pairs in metres, got {text!r}")
    return tuple((float(x), float(y)) for x, y in arr)


@dataclass
class PolygonConfig:
    """One zone (Nav2: a polygon of ``polygons``), in the base frame."""

    name: str
    type: str = "polygon"                     # polygon | circle
    points: tuple = ()                        # polygon vertices ((x, y), ...), m
    radius: float = 0.0                       # circle radius about the base centre, m
    action_type: str = ACTION_STOP
    min_points: int = DEFAULT_MIN_POINTS
    slowdown_ratio: float = DEFAULT_SLOWDOWN_RATIO
    time_before_collision: float = DEFAULT_TIME_BEFORE_COLLISION_S
    simulation_time_step: float = DEFAULT_SIMULATION_TIME_STEP_S
    enabled: bool = True

    def __post_init__(self):
        where = f"polygon {self.name!r}"
        if not self.name:
            raise CollisionMonitorConfigError("a polygon needs a non-empty name")
        if self.type not in SHAPE_TYPES:
            raise CollisionMonitorConfigError(
                f"{where}: type must be one of {', '.join(SHAPE_TYPES)}, got {self.type!r}")
        if self.action_type not in ACTION_TYPES:
            raise CollisionMonitorConfigError(
                f"{where}: action_type must be one of {', '.join(ACTION_TYPES)}, got "
                f"{self.action_type!r} (Nav2's 'limit' is not implemented here)")
        if self.type == "polygon":
            self.points = parse_points(self.points)
            if len(self.points) < 3:
                raise CollisionMonitorConfigError(
                    f"{where}: a polygon needs at least 3 points [[x, y], ...], got "
                    f"{len(self.points)}")
            if not all(math.isfinite(c) for p in self.points for c in p):
                raise CollisionMonitorConfigError(f"{where}: points must be finite")
        elif not (math.isfinite(self.radius) and self.radius > 0.0):
            raise CollisionMonitorConfigError(
                f"{where}: a circle needs radius > 0 m, got {self.radius}")
        if int(self.min_points) != self.min_points or self.min_points < 1:
            raise CollisionMonitorConfigError(
                f"{where}: min_points must be an integer >= 1, got {self.min_points}")
        self.min_points = int(self.min_points)
        if not 0.0 <= self.slowdown_ratio <= 1.0:
            raise CollisionMonitorConfigError(
                f"{where}: slowdown_ratio must be in [0, 1], got {self.slowdown_ratio}")
        if not (math.isfinite(self.time_before_collision) and self.time_before_collision > 0.0):
            raise CollisionMonitorConfigError(
                f"{where}: time_before_collision must be > 0 s, got {self.time_before_collision}")
        if not 0.0 < self.simulation_time_step <= self.time_before_collision:
            raise CollisionMonitorConfigError(
                f"{where}: simulation_time_step must be in (0, time_before_collision="
                f"{self.time_before_collision}] s, got {self.simulation_time_step}")
        if self.time_before_collision / self.simulation_time_step > MAX_SIMULATION_STEPS:
            raise CollisionMonitorConfigError(
                f"{where}: time_before_collision / simulation_time_step is more than "
                f"{MAX_SIMULATION_STEPS} steps: raise simulation_time_step")

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(..., 2) points in the base frame -> (...) bool, inside the zone (even-odd rule)."""
        p = np.asarray(points, dtype=np.float64)
        if self.type == "circle":
            return np.einsum("...i,...i->...", p, p) <= self.radius ** 2
        v = np.asarray(self.points)                       # (M, 2)
        a, b = v, np.roll(v, -1, axis=0)                  # edges a -> b
        x, y = p[..., 0, None], p[..., 1, None]           # (..., 1)
        straddles = (a[:, 1] > y) != (b[:, 1] > y)        # (..., M)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_cross = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
        return (straddles & (x < x_cross)).sum(axis=-1) % 2 == 1

    def reach(self) -> float:
        """The farthest a point of the zone is from the base centre [m]."""
        if self.type == "circle":
            return float(self.radius)
        return max(math.hypot(x, y) for x, y in self.points)


@dataclass
class CollisionMonitorConfig:
    """The monitor: its zones (in ``polygons`` order) and timeouts."""

    polygons: tuple = ()
    source_timeout: float = DEFAULT_SOURCE_TIMEOUT_S
    cmd_vel_in_timeout: float = DEFAULT_CMD_VEL_IN_TIMEOUT_S
    ignore_receding: bool = True      # zones act only on points the command approaches

    def __post_init__(self):
        self.polygons = tuple(self.polygons)
        self.ignore_receding = bool(self.ignore_receding)
        if not self.polygons:
            raise CollisionMonitorConfigError(
                "polygons is empty: name at least one zone, e.g. polygons: [\"PolygonStop\"]")
        names = [p.name for p in self.polygons]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise CollisionMonitorConfigError(f"polygon names must be unique, repeated: {dupes}")
        for name in ("source_timeout", "cmd_vel_in_timeout"):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value > 0.0):
                raise CollisionMonitorConfigError(f"{name} must be > 0 s, got {value}")


@dataclass
class MonitorState:
    """What the monitor did with one command (published for diagnostics)."""

    action: str                 # stop | slowdown | approach | do_nothing
    polygon: str                # the acting zone, STALE_SCAN, NO_INPUT, or "" (none)
    scale: float                # factor applied to the command (0 = stop, 1 = unchanged)
    v: float                    # the command sent on
    omega: float
    points_in_zone: int = 0     # scan points inside the acting zone (at the collision time)

    def as_dict(self) -> dict:
        return {"action": self.action, "polygon": self.polygon, "scale": round(self.scale, 4),
                "v": self.v, "omega": self.omega, "points_in_zone": self.points_in_zone}


def points_from_scan(ranges, angle_min: float, angle_increment: float, range_min: float,
                     range_max: float, mount=(0.0, 0.0, 0.0)) -> np.ndarray:
    """LaserScan ranges -> (K, 2) obstacle points in the base frame.

    Only returns within [range_min, range_max] count (REP 117: inf, -inf and NaN
    are no obstacle point).  ``mount`` is the scan frame's planar pose in the
    base frame (x, y, yaw).
    """
    r = np.asarray(ranges, dtype=np.float64).reshape(-1)
    a = angle_min + angle_increment * np.arange(r.shape[0])
    ok = np.isfinite(r) & (r >= range_min) & (r <= range_max)
    r, a = r[ok], a[ok] + mount[2]
    return np.stack([mount[0] + r * np.cos(a), mount[1] + r * np.sin(a)], axis=1)


def unicycle_poses(v: float, omega: float, times: np.ndarray) -> np.ndarray:
    """(T, 3) poses (x, y, yaw) reached from the origin after ``times`` at constant (v, omega)."""
    t = np.asarray(times, dtype=np.float64)
    yaw = omega * t
    if abs(omega) < 1e-9:
        return np.stack([v * t, np.zeros_like(t), yaw], axis=1)
    rad = v / omega
    return np.stack([rad * np.sin(yaw), rad * (1.0 - np.cos(yaw)), yaw], axis=1)


@dataclass
class _ScanCache:
    """What ``process`` needs of one scan that no command changes (computed once per scan)."""

    points: np.ndarray                          # the (K, 2) array it was computed from
    norms: np.ndarray | None = None             # (K,) |p|
    # stop / slowdown zone name -> points inside it with p_x > 0, with p_x < 0, in all
    counts: dict = field(default_factory=dict)


@dataclass
class CollisionMonitor:
    """Keeps the latest scan points; ``process`` makes one command safe."""

    config: CollisionMonitorConfig
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))   # (K, 2) base frame
    scan_stamp: float | None = None          # seconds, the clock of ``process``'s ``now``
    _cache: _ScanCache | None = field(default=None, repr=False, compare=False)

    def update_scan(self, points: np.ndarray, stamp: float) -> None:
        """The latest scan's obstacle points (base frame) and its time stamp [s]."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        self.points = pts[np.isfinite(pts).all(axis=1)]
        self.scan_stamp = float(stamp)

    def _scan_cache(self) -> _ScanCache:
        # keyed on the array itself, so a new scan (or points set directly) starts afresh
        if self._cache is None or self._cache.points is not self.points:
            self._cache = _ScanCache(self.points)
        return self._cache

    def scan_stale(self, now: float) -> bool:
        return self.scan_stamp is None or now - self.scan_stamp > self.config.source_timeout

    def process(self, v: float, omega: float, now: float) -> MonitorState:
        """The command to send on for the input (v, omega) at time ``now`` [s]."""
        v, omega = float(v), float(omega)
        if not (math.isfinite(v) and math.isfinite(omega)):
            return MonitorState(ACTION_STOP, "", 0.0, 0.0, 0.0)
        if self.scan_stale(now):
            return MonitorState(ACTION_STOP, STALE_SCAN, 0.0, 0.0, 0.0)
        best = MonitorState(ACTION_DO_NOTHING, "", 1.0, v, omega)
        for poly in self.config.polygons:
            if not poly.enabled or poly.action_type == ACTION_NONE:
                continue
            scale, count = self._zone_scale(poly, v, omega)
            if scale < best.scale:
                # a disc base: only v brings it closer to anything (module docstring)
                w_out = omega if self.config.ignore_receding else omega * scale
                best = MonitorState(poly.action_type, poly.name, scale, v * scale, w_out, count)
                if scale == 0.0 and poly.action_type == ACTION_STOP:
                    break
        return best

    def zone_counts(self) -> dict[str, int]:
        """Scan points inside every enabled zone at the robot's current pose."""
        return {p.name: int(p.contains(self.points).sum()) for p in self.config.polygons
                if p.enabled}

    def _zone_count(self, poly: PolygonConfig, v: float) -> int:
        """Stop / slowdown: the scan points inside ``poly`` that count for forward speed ``v``.

        With ``ignore_receding`` those the command brings closer (v * p_x > 0: the points
        ahead for v > 0, behind for v < 0, none for v = 0), else all of them.  The zone
        is fixed in the base frame, so the three counts are computed once per scan.
        """
        cache = self._scan_cache()
        counts = cache.counts.get(poly.name)
        if counts is None:
            pts = cache.points
            inside = poly.contains(pts)
            counts = (int((inside & (pts[:, 0] > 0.0)).sum()),
                      int((inside & (pts[:, 0] < 0.0)).sum()), int(inside.sum()))
            cache.counts[poly.name] = counts
        if not self.config.ignore_receding:
            return counts[2]
        return counts[0] if v > 0.0 else counts[1] if v < 0.0 else 0

    def _zone_scale(self, poly: PolygonConfig, v: float, omega: float) -> tuple[float, int]:
        """(scale this zone asks for, points that triggered it); (1, 0) when it does not act."""
        if poly.action_type in (ACTION_STOP, ACTION_SLOWDOWN):
            count = self._zone_count(poly, v)
            if count < poly.min_points:
                return 1.0, 0
            return (0.0 if poly.action_type == ACTION_STOP else poly.slowdown_ratio), count
        # approach: the footprint along the command's arc, first time it holds min_points
        pts = self.points
        if self.config.ignore_receding:
            # a point already inside the footprint that the command moves away from
            # is no collision ahead (backing out of a corner)
            pts = pts[(pts[:, 0] * v > 0.0) | ~poly.contains(pts)]
        if (v == 0.0 and omega == 0.0) or len(pts) < poly.min_points:
            return 1.0, 0
        n = int(math.floor(poly.time_before_collision / poly.simulation_time_step + 1e-9))
        times = poly.simulation_time_step * np.arange(n + 1)            # (T,) from t = 0
        # The footprint's centre travels at most |v| t (an arc, its chord shorter), so no
        # point farther than that plus the footprint's reach is ever inside it: only the
        # near points are carried through the T poses (the same counts, far less work).
        reach = abs(v) * times[-1] + poly.reach() + NEAR_MARGIN_M
        pts = pts[np.einsum("ij,ij->i", pts, pts) <= reach * reach]
        if len(pts) < poly.min_points:
            return 1.0, 0
        poses = unicycle_poses(v, omega, times)                         # (T, 3)
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        d = pts[None, :, :] - poses[:, None, :2]                        # (T, K, 2)
        local = np.stack([c[:, None] * d[..., 0] + s[:, None] * d[..., 1],
                          -s[:, None] * d[..., 0] + c[:, None] * d[..., 1]], axis=-1)
        counts = poly.contains(local).sum(axis=1)                       # (T,)
        hits = np.flatnonzero(counts >= poly.min_points)
        if hits.size == 0:
            return 1.0, 0
        k = int(hits[0])
        return float(times[k] / poly.time_before_collision), int(counts[k])


def config_from_params(params: dict) -> CollisionMonitorConfig:
    """A ROS parameter dict (a params file's ``ros__parameters``, with polygons as nested
    mappings) -> CollisionMonitorConfig, with the node's defaults for what is missing."""
    polygons = []
    for name in params.get("polygons", []):
        zone = dict(params.get(name) or {})
        keys = ("type", "points", "radius", "action_type", "min_points", "slowdown_ratio",
                "time_before_collision", "simulation_time_step", "enabled")
        polygons.append(PolygonConfig(name=name, **{k: zone[k] for k in keys if k in zone}))
    kw = {k: params[k] for k in ("source_timeout", "cmd_vel_in_timeout", "ignore_receding")
          if k in params}
    return CollisionMonitorConfig(polygons=tuple(polygons), **kw)


def default_params_file():
    """The installed uesf_bringup share/config/collision_monitor.yaml, else the source tree's."""
    from pathlib import Path
    try:
        from ament_index_python.packages import get_package_share_directory
        path = Path(get_package_share_directory("uesf_bringup")) / "config" / PARAMS_FILE
        if path.is_file():
            return path
    except Exception:  # noqa: BLE001 - no ament index: fall back to the source tree
        pass
    return Path(__file__).resolve().parents[2] / "uesf_bringup" / "config" / PARAMS_FILE


def load_params_file(path=None) -> CollisionMonitorConfig:
    """CollisionMonitorConfig from a ROS 2 params file (its ``collision_monitor`` section)."""
    from pathlib import Path

    import yaml
    path = Path(path) if path is not None else default_params_file()
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise CollisionMonitorConfigError(f"cannot read {path}: {exc}") from None
    section = (data or {}).get(NODE_NAME, {}).get("ros__parameters")
    if not isinstance(section, dict):
        raise CollisionMonitorConfigError(
            f"{path} has no {NODE_NAME}: ros__parameters: section")
    return config_from_params(section)
