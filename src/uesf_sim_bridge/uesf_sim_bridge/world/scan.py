"""A simulated 2-D lidar: one horizontal fan of MuJoCo ray casts from the robot.

ros-interfaces.md: /scan is a sensor_msgs/LaserScan in frame ``base_scan``, 10
Hz, 360 degrees, from ray casts against walls, furniture and people.  This
module is the plain-Python part (no rclpy): the bridge publishes what
``LaserScanner.scan`` returns, and ``bench --safety`` feeds the same ranges to
the collision monitor in-process, so both see identical scans.

Conventions (REP 117 for LaserScan ranges):
- beam k points at ``angle_min + k * angle_increment`` in ``base_scan``,
  counter-clockwise from the robot's forward axis (x), so beam 0 looks backwards
  and the beam at index ``num_beams // 2`` looks straight ahead;
- nothing within ``range_max``: +inf; a hit closer than ``range_min``: -inf;
  a dropped ray (``dropout_prob``): NaN.

What the rays hit: walls (geom group 0), people (group 2) and the furniture's
collision boxes (group 3), i.e. exactly what the robot can collide with
(world.py); never the robot's own geoms (its body is excluded).  The boxes
are the furniture's solid footprints, so a table reads as its footprint, not
as four legs: the robot cannot pass under a table in this world either.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass

# Headless rendering: must be chosen before mujoco is first imported.
os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

import mujoco  # noqa: E402
import numpy as np

# Geom groups the beams see (world.py): walls 0, people 2, furniture collision boxes 3.
# Not 1 (furniture visuals: inside the boxes), not 4 (the robot).
SCAN_GEOM_GROUPS = np.array([1, 0, 1, 1, 0, 0], dtype=np.uint8)
# Robot body whose geoms the beams never hit (the robot's own base and mast).
ROBOT_BODY = "robot/base"
# 360 degrees (ros-interfaces.md: /scan) in 0.5 degree steps, 0.05-12 m (a typical indoor 2-D lidar).
DEFAULT_ANGLE_INCREMENT_DEG = 0.5
DEFAULT_RANGE_MIN_M = 0.05
DEFAULT_RANGE_MAX_M = 12.0
# 0.2 m above the floor: below every table top and seat (0.4 m and up) and at shin
# height of every avatar, so beams hit legs and the furniture boxes; inside the
# base's 0.31 m height, where a real robot's lidar sits in a slot.
DEFAULT_MOUNT_HEIGHT_M = 0.20
# At the base centre: base_link -> base_scan is a pure lift, scan angles are base angles.
DEFAULT_MOUNT_X_M = 0.0
# Scan period of the 10 Hz lidar (one per 0.1 s control step of the world).
SCAN_PERIOD_S = 0.1
# Highest beam count accepted (0.01 degree steps over 360 degrees).
MAX_BEAMS = 36_000


@dataclass
class LaserScanConfig:
    """The simulated lidar: beam fan, range limits, mount and imperfections."""

    # --- beams ---
    angle_min_deg: float = -180.0                 # first beam, ccw from forward
    angle_span_deg: float = 360.0                 # the fan covers [min, min + span)
    angle_increment_deg: float = DEFAULT_ANGLE_INCREMENT_DEG
    # --- ranges ---
    range_min: float = DEFAULT_RANGE_MIN_M        # m
    range_max: float = DEFAULT_RANGE_MAX_M        # m
    # --- mount in base_link ---
    mount_x: float = DEFAULT_MOUNT_X_M            # m ahead of the base centre
    mount_height: float = DEFAULT_MOUNT_HEIGHT_M  # m above the floor
    # --- imperfections (off by default; seeded so a run is repeatable) ---
    range_noise_std: float = 0.0                  # m, Gaussian noise added to each hit
    dropout_prob: float = 0.0                     # probability that a beam returns NaN
    seed: int = 0

    def __post_init__(self):
        for name in ("angle_min_deg", "angle_span_deg", "angle_increment_deg", "range_min",
                     "range_max", "mount_x", "mount_height", "range_noise_std", "dropout_prob"):
            value = float(getattr(self, name))
            if not math.isfinite(value):
                raise ValueError(f"LaserScanConfig.{name} must be finite, got {value}")
            setattr(self, name, value)
        if not 0.0 < self.angle_span_deg <= 360.0:
            raise ValueError(f"LaserScanConfig.angle_span_deg must be in (0, 360], got "
                             f"{self.angle_span_deg}")
        if not 0.0 < self.angle_increment_deg <= self.angle_span_deg:
            raise ValueError(f"LaserScanConfig.angle_increment_deg must be in (0, angle_span_deg="
                             f"{self.angle_span_deg}], got {self.angle_increment_deg}")
        if self.num_beams > MAX_BEAMS:
            raise ValueError(f"LaserScanConfig gives {self.num_beams} beams (at most {MAX_BEAMS}): "
                             "raise angle_increment_deg")
        if not 0.0 < self.range_min < self.range_max:
            raise ValueError(f"LaserScanConfig needs 0 < range_min < range_max, got "
                             f"{self.range_min} and {self.range_max}")
        if self.mount_height <= 0.0:
            raise ValueError(f"LaserScanConfig.mount_height must be > 0 m (above the floor), got "
                             f"{self.mount_height}")
        if self.range_noise_std < 0.0:
            raise ValueError(f"LaserScanConfig.range_noise_std must be >= 0 m, got "
                             f"{self.range_noise_std}")
        if not 0.0 <= self.dropout_prob < 1.0:
            raise ValueError(f"LaserScanConfig.dropout_prob must be in [0, 1), got "
                             f"{self.dropout_prob}")
        if int(self.seed) != self.seed or self.seed < 0:
            raise ValueError(f"LaserScanConfig.seed must be a non-negative integer, got {self.seed}")
        self.seed = int(self.seed)

    @property
    def num_beams(self) -> int:
        # round() first: 360 / 0.5 is 720 exactly, but spans like 270 / 0.3 are not.
        return max(1, int(math.floor(round(self.angle_span_deg / self.angle_increment_deg, 9))))

    @property
    def angle_min(self) -> float:
        """rad, LaserScan.angle_min."""
        return math.radians(self.angle_min_deg)

    @property
    def angle_increment(self) -> float:
        """rad, LaserScan.angle_increment."""
        return math.radians(self.angle_increment_deg)

    @property
    def angle_max(self) -> float:
        """rad, LaserScan.angle_max: the last beam's angle (inclusive, as REP 117 has it)."""
        return self.angle_min + (self.num_beams - 1) * self.angle_increment

    def angles(self) -> np.ndarray:
        """(N,) float64 beam angles in base_scan, rad."""
        return self.angle_min + np.arange(self.num_beams) * self.angle_increment


class LaserScanner:
    """Casts the configured fan in a World (``scan``) and applies the imperfections.

    One scanner per world (it keeps the world's robot body id and its own
    seeded generator, so a run with noise is repeatable).
    """

    def __init__(self, world, config: LaserScanConfig | None = None):
        self.config = config or LaserScanConfig()
        self.model = world.model
        self._world = world
        self._robot_body = self.model.body(ROBOT_BODY).id
        angles = self.config.angles()
        self._local_dirs = np.stack([np.cos(angles), np.sin(angles)], axis=1)   # (N, 2) base_scan
        n = self.config.num_beams
        self._vec = np.zeros((n, 3), dtype=np.float64)                          # world directions
        self._geomid = np.zeros(n, dtype=np.int32)
        self._dist = np.zeros(n, dtype=np.float64)
        self._rng = np.random.default_rng(self.config.seed)

    def origin_and_yaw(self) -> tuple[np.ndarray, float]:
        """(3,) world position of base_scan and the robot's heading (rad)."""
        x, y, yaw = self._world.robot_pose()
        c, s = math.cos(yaw), math.sin(yaw)
        mx = self.config.mount_x
        return np.array([x + c * mx, y + s * mx, self.config.mount_height]), yaw

    def true_ranges(self) -> np.ndarray:
        """(N,) float64 exact distances to the first hit, +inf where none within range_max."""
        cfg = self.config
        origin, yaw = self.origin_and_yaw()
        c, s = math.cos(yaw), math.sin(yaw)
        lx, ly = self._local_dirs[:, 0], self._local_dirs[:, 1]
        self._vec[:, 0] = c * lx - s * ly
        self._vec[:, 1] = s * lx + c * ly
        mujoco.mj_multiRay(self.model, self._world.data, origin, self._vec.reshape(-1),
                           SCAN_GEOM_GROUPS, 1, self._robot_body, self._geomid, self._dist,
                           cfg.num_beams, cfg.range_max)
        dist = self._dist.copy()
        dist[(self._geomid < 0) | (dist < 0.0) | (dist > cfg.range_max)] = np.inf
        return dist

    def scan(self) -> np.ndarray:
        """(N,) float32 LaserScan.ranges of the world's current state (REP 117 codes)."""
        cfg = self.config
        r = self.true_ranges()
        hit = np.isfinite(r)
        if cfg.range_noise_std > 0.0:
            r[hit] += self._rng.normal(0.0, cfg.range_noise_std, int(hit.sum()))
        if cfg.dropout_prob > 0.0:
            r[self._rng.random(r.shape[0]) < cfg.dropout_prob] = np.nan
        r[hit & (r < cfg.range_min)] = -np.inf
        r[hit & (r > cfg.range_max)] = np.inf     # noise pushed a hit past the maximum
        return r.astype(np.float32)

    def hit_geoms(self) -> np.ndarray:
        """(N,) int32 geom id each beam of the last cast stopped on (-1: none in range)."""
        return self._geomid.copy()
