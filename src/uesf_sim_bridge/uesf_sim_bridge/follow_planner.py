"""Sampling model-predictive control for the expert's following phase.

The privileged expert knows where every person will be (``World.predict_people``
is exact: copies of the walkers walk on, pauses and next routes included), so
following is planned, not reacted to: every control step, a few hundred
command sequences over the next ``horizon`` seconds are rolled out with the
unicycle model and scored against the spec's own following-step test, step by
step along the predicted target track:

- distance within the 1-3 m band (with margins), bearing within the +-30 deg
  cone, and an unblocked line of sight from the camera to the target on a
  "view grid" (walls and furniture taller than the camera-torso line);
- no person within the collision distance (hard) or near it (soft);
- no step inside the robot-inflated obstacles (walls and furniture stop the
  robot, which would make the rollout wrong).

The best sequence is applied for one step and kept, shifted, as the warm start
of the next step (receding horizon).  Samples are drawn from a seeded
generator, so an episode is deterministic.

Plain numpy; no rclpy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .metrics import COLLISION_DISTANCE_M, FACING_HALF_ANGLE_RAD, FOLLOW_MAX_M, FOLLOW_MIN_M

V_MIN, V_MAX = -0.3, 1.2
OMEGA_MAX = 2.0
VIEW_GRID_RESOLUTION_M = 0.05
VIEW_BLOCK_HEIGHT_M = 0.9      # furniture taller than this can hide a torso from the 1.1 m camera


@dataclass
class PlannerConfig:
    horizon_steps: int = 30          # 3 s at 10 Hz
    block_steps: int = 5             # random sequences change command every 0.5 s
    n_warm: int = 160                # perturbations of the previous plan
    n_law: int = 80                  # perturbations of the follow-law rollout
    sigma_v: float = 0.35            # m/s
    sigma_omega: float = 0.8         # rad/s
    discount: float = 0.97           # per-step weight of the future
    d_low: float = 1.25              # preferred band inside [1.0, 3.0] m
    d_high: float = 2.6
    d_pref: float = 1.8
    bearing_margin: float = math.radians(8.0)   # inside the +-30 deg cone
    los_weight: float = 3.0
    band_weight: float = 2.0
    bearing_weight: float = 2.0
    person_soft: float = 0.85        # m: penalised below this centre distance
    person_hard: float = COLLISION_DISTANCE_M + 0.12
    person_weight: float = 40.0
    collision_weight: float = 400.0
    wall_weight: float = 60.0
    smooth_weight: float = 0.05
    robot_radius: float = 0.25       # m: clearance below this (plus wall_margin) is penetration
    wall_margin: float = 0.0
    terminal_weight: float = 4.0     # per metre of geodesic beyond terminal_slack at the horizon
    terminal_slack: float = 2.2      # m
    n_path: int = 60                 # perturbations of the path-pursuit rollout
    lookahead: float = 0.4           # m, path pursuit
    final_weight: float = 10.0       # the episode's last following step counts this many steps
    follow_gain: float = 1.0         # the follow law: v = gain * (d - d_pref), omega = k * bearing
    k_omega: float = 3.0


def view_grid(apt, resolution: float = VIEW_GRID_RESOLUTION_M, block_height: float = VIEW_BLOCK_HEIGHT_M):
    """OccupancyGrid where walls, outside the rooms and furniture taller than
    ``block_height`` block the view (the planner's line-of-sight model)."""
    from .episodes import walls_grid
    from .grid import OccupancyGrid
    g = walls_grid(apt, resolution)
    free = g.free.copy()
    h, w = free.shape
    cx = g.origin[0] + (np.arange(w) + 0.5) * resolution
    cy = g.origin[1] + (np.arange(h) + 0.5) * resolution
    for f in apt.furniture:
        if not f.solid or f.height < block_height:
            continue
        x0, y0, x1, y1 = f.footprint
        free &= ~((cy[:, None] >= y0) & (cy[:, None] <= y1) & (cx[None, :] >= x0) & (cx[None, :] <= x1))
    return OccupancyGrid(free, g.origin, g.resolution)


def _lookup(grid, xy: np.ndarray) -> np.ndarray:
    """Free flags of grid cells under points xy (..., 2); outside the grid is blocked."""
    rows = np.floor((xy[..., 1] - grid.origin[1]) / grid.resolution).astype(np.int64)
    cols = np.floor((xy[..., 0] - grid.origin[0]) / grid.resolution).astype(np.int64)
    inside = (rows >= 0) & (cols >= 0) & (rows < grid.shape[0]) & (cols < grid.shape[1])
    out = np.zeros(rows.shape, dtype=bool)
    out[inside] = grid.free[rows[inside], cols[inside]]
    return out


def segments_visible(grid, a: np.ndarray, b: np.ndarray, samples: int = 64) -> np.ndarray:
    """(S,) True where the segment a[i]-b[i] crosses only free cells (a, b: (S, 2))."""
    t = np.linspace(0.0, 1.0, samples)[None, :, None]
    pts = a[:, None, :] + (b - a)[:, None, :] * t                 # (S, samples, 2)
    return _lookup(grid, pts).all(axis=1)


class FollowPlanner:
    """Receding-horizon sampling planner (see module doc) for one episode."""

    def __init__(self, view, robot_grid, clearance, clearance_grid, dt: float, camera_forward: float,
                 seed: int = 0, config: PlannerConfig | None = None):
        self.view = view
        self.robot_grid = robot_grid          # robot-radius inflated: geodesics, paths
        self.clearance = clearance            # (H, W) m from each cell to the nearest obstacle
        self.clearance_grid = clearance_grid  # the grid ``clearance`` is laid on
        self.dt = float(dt)
        self.cam_fwd = float(camera_forward)
        self.cfg = config or PlannerConfig()
        self.rng = np.random.default_rng(seed)
        self.plan: np.ndarray | None = None      # (H, 2) best sequence of the last step

    def reset(self) -> None:
        self.plan = None

    # ------------------------------------------------------------------ pieces
    def _rollout(self, pose, controls: np.ndarray):
        """(K, H, 3) poses after each step for controls (K, H, 2)."""
        dt = self.dt
        v, om = controls[..., 0], controls[..., 1]
        th = pose[2] + np.cumsum(om * dt, axis=1)
        th_mid = th - 0.5 * om * dt
        x = pose[0] + np.cumsum(v * np.cos(th_mid) * dt, axis=1)
        y = pose[1] + np.cumsum(v * np.sin(th_mid) * dt, axis=1)
        return np.stack([x, y, th], axis=-1)

    def _law(self, pose, target: np.ndarray) -> np.ndarray:
        """(H, 2) controls of the plain follow law against the predicted target track."""
        cfg = self.cfg
        x, y, th = pose
        out = np.empty((len(target), 2))
        prev = target[0]
        for k, p in enumerate(target):
            rel = p - (x, y)
            err = (math.atan2(rel[1], rel[0]) - th + math.pi) % (2 * math.pi) - math.pi
            speed = float(np.linalg.norm(p - prev)) / self.dt
            prev = p
            v = speed + cfg.follow_gain * (math.hypot(*rel) - cfg.d_pref)
            v = min(max(v, V_MIN), V_MAX) * max(0.0, 1.0 - abs(err) / math.radians(70.0))
            om = min(max(cfg.k_omega * err, -OMEGA_MAX), OMEGA_MAX)
            th += om * self.dt
            x += v * math.cos(th) * self.dt
            y += v * math.sin(th) * self.dt
            out[k] = (v, om)
        return out

    def _pursue(self, pose, path: np.ndarray, h: int) -> np.ndarray:
        """(h, 2) controls of pure pursuit along ``path`` (N, 2), slowing to stop
        d_pref short of its end."""
        cfg = self.cfg
        x, y, th = (float(v) for v in pose)
        out = np.empty((h, 2))
        a, d = path[:-1], np.diff(path, axis=0)                          # segments a + t d
        seg = np.linalg.norm(d, axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        s_here = 0.0
        for k in range(h):
            # arc length of the robot's projection on the path (never backwards)
            t = np.clip(((x - a[:, 0]) * d[:, 0] + (y - a[:, 1]) * d[:, 1]) / np.maximum(seg ** 2, 1e-12), 0, 1)
            gap = np.hypot(a[:, 0] + t * d[:, 0] - x, a[:, 1] + t * d[:, 1] - y)
            j = int(np.argmin(gap))
            s_here = max(s_here, float(cum[j] + t[j] * seg[j]))
            s_goal = min(s_here + cfg.lookahead, cum[-1])
            gx, gy = np.interp(s_goal, cum, path[:, 0]), np.interp(s_goal, cum, path[:, 1])
            err = (math.atan2(gy - y, gx - x) - th + math.pi) % (2 * math.pi) - math.pi
            left = cum[-1] - s_here
            v = min(V_MAX, max(0.0, cfg.follow_gain * (left - cfg.d_pref + 0.4)) + 0.2)
            v *= max(0.0, 1.0 - abs(err) / math.radians(70.0))
            om = min(max(cfg.k_omega * err, -OMEGA_MAX), OMEGA_MAX)
            th += om * self.dt
            x += v * math.cos(th) * self.dt
            y += v * math.sin(th) * self.dt
            out[k] = (v, om)
        return out

    def _perturb(self, centre: np.ndarray, n: int) -> np.ndarray:
        cfg = self.cfg
        h = len(centre)
        blocks = -(-h // cfg.block_steps)
        noise = self.rng.normal(size=(n, blocks, 2)) * (cfg.sigma_v, cfg.sigma_omega)
        noise = np.repeat(noise, cfg.block_steps, axis=1)[:, :h]
        return centre[None] + noise

    def _candidates(self, law: np.ndarray, pursue: np.ndarray | None) -> np.ndarray:
        cfg = self.cfg
        h = len(law)
        warm = law if self.plan is None or len(self.plan) != h else np.vstack([self.plan[1:], self.plan[-1:]])
        vs, oms = np.meshgrid(np.linspace(V_MIN, V_MAX, 6), np.linspace(-OMEGA_MAX, OMEGA_MAX, 9), indexing="ij")
        const = np.repeat(np.stack([vs.ravel(), oms.ravel()], axis=1)[:, None, :], h, axis=1)
        parts = [warm[None], law[None], self._perturb(warm, cfg.n_warm), self._perturb(law, cfg.n_law), const]
        if pursue is not None:
            parts += [pursue[None], self._perturb(pursue, cfg.n_path)]
        cands = np.concatenate(parts)
        cands[..., 0] = np.clip(cands[..., 0], V_MIN, V_MAX)
        cands[..., 1] = np.clip(cands[..., 1], -OMEGA_MAX, OMEGA_MAX)
        return cands

    def cost(self, pose, controls: np.ndarray, people: np.ndarray,
             field: np.ndarray | None = None, final: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(K,) total cost and (K, H) predicted following-step success of controls
        (K, H, 2) against people tracks (H, N, 2), the target first."""
        cfg = self.cfg
        k, h = controls.shape[:2]
        poses = self._rollout(pose, controls)                           # (K, H, 3)
        xy, th = poses[..., :2], poses[..., 2]
        target = people[:, 0]                                           # (H, 2)
        rel = target[None] - xy                                         # (K, H, 2)
        d = np.linalg.norm(rel, axis=-1)
        bear = np.abs((np.arctan2(rel[..., 1], rel[..., 0]) - th + np.pi) % (2 * np.pi) - np.pi)
        cam = xy + self.cam_fwd * np.stack([np.cos(th), np.sin(th)], axis=-1)
        vis = segments_visible(self.view, cam.reshape(-1, 2),
                               np.broadcast_to(target[None], (k, h, 2)).reshape(-1, 2)).reshape(k, h)
        ok = (d >= FOLLOW_MIN_M) & (d <= FOLLOW_MAX_M) & (bear <= FACING_HALF_ANGLE_RAD) & vis
        band = np.clip(cfg.d_low - d, 0, None) / 0.25 + np.clip(d - cfg.d_high, 0, None) / 0.4
        cone = np.clip(bear - (FACING_HALF_ANGLE_RAD - cfg.bearing_margin), 0, None) / cfg.bearing_margin
        step = (cfg.los_weight * ~vis + cfg.band_weight * np.minimum(band, 3.0)
                + cfg.bearing_weight * np.minimum(cone, 3.0) + 2.0 * ~ok
                + 0.1 * ((d - cfg.d_pref) / 1.0) ** 2)
        dp = np.linalg.norm(xy[:, :, None, :] - people[None], axis=-1)          # (K, H, N)
        soft = np.clip(cfg.person_soft - dp, 0, None) / (cfg.person_soft - cfg.person_hard)
        step = step + cfg.person_weight * (soft ** 2).sum(-1) \
            + cfg.collision_weight * (dp < cfg.person_hard).sum(-1)
        g = self.clearance_grid
        rows = np.clip(np.floor((xy[..., 1] - g.origin[1]) / g.resolution).astype(np.int64), 0, g.shape[0] - 1)
        cols = np.clip(np.floor((xy[..., 0] - g.origin[0]) / g.resolution).astype(np.int64), 0, g.shape[1] - 1)
        depth = np.clip(cfg.robot_radius + cfg.wall_margin - self.clearance[rows, cols], 0, None)
        step = step + cfg.wall_weight * depth / 0.1
        w = cfg.discount ** np.arange(h)
        if final is not None and 0 <= final < h:   # success is judged at the last following step
            w[final] += cfg.final_weight
            w[final + 1:] = 0.0
        total = (step * w[None]).sum(axis=1)
        if field is not None:       # terminal: geodesic from the end of the rollout to the target
            r = self.robot_grid
            er = np.clip(np.floor((xy[:, -1, 1] - r.origin[1]) / r.resolution).astype(np.int64), 0, r.shape[0] - 1)
            ec = np.clip(np.floor((xy[:, -1, 0] - r.origin[0]) / r.resolution).astype(np.int64), 0, r.shape[1] - 1)
            geo = np.minimum(field[er, ec], 50.0)
            total += cfg.terminal_weight * np.clip(geo - cfg.terminal_slack, 0, None)
        dv = np.diff(controls, axis=1)
        total += cfg.smooth_weight * ((dv[..., 0] / 0.3) ** 2 + (dv[..., 1] / 1.0) ** 2).sum(axis=1)
        return total, ok

    # ------------------------------------------------------------------ API
    def act(self, pose, people: np.ndarray, final: int | None = None) -> tuple[float, float, bool]:
        """(v, omega, hopeful) for the next step.  people: (H, N, 2) predicted tracks
        for the next H steps (target first); final: index into them of the episode's
        last following step, if known.  hopeful is False when no sampled sequence sees
        the target in the horizon (the caller may use another strategy)."""
        h = min(self.cfg.horizon_steps, len(people))
        people = people[:h]
        pose = np.asarray(pose, dtype=float)
        law = self._law(pose, people[:, 0])
        goal = people[-1, 0]
        field = self.robot_grid.distance_field(goal)
        path = self.robot_grid.shortest_path(pose[:2], goal)
        pursue = self._pursue(pose, path, h) if len(path) >= 2 else None
        cands = self._candidates(law, pursue)
        total, ok = self.cost(pose, cands, people, field, final)
        best = int(np.argmin(total))
        self.plan = cands[best].copy()
        return float(cands[best, 0, 0]), float(cands[best, 0, 1]), bool(ok.any())
