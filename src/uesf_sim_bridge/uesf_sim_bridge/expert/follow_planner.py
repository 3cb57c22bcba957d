"""Sampling model-predictive control for the expert's following phase.

The privileged expert knows where every person will be for any track the robot
drives (``World.people_forecast``: copies of the walkers walk on, pauses and next
routes included, and step aside for the robot as it will be), so following is
planned, not reacted to: every control step, a few hundred command sequences
over the next ``horizon`` seconds are rolled out with the unicycle model, the
people's answer to each is forecast, and each is scored against its own
forecast with the spec's own following-step test, step by step along the
predicted target track:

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

from ..task.metrics import COLLISION_DISTANCE_M, FACING_HALF_ANGLE_RAD, FOLLOW_MAX_M, FOLLOW_MIN_M
from ..world.grid import OccupancyGrid
from ..world.layout import walls_grid
from ..world.robot import OMEGA_MAX, V_MAX, V_MIN  # the spec's command limits

VIEW_GRID_RESOLUTION_M = 0.05
VIEW_BLOCK_HEIGHT_M = 0.9      # furniture taller than this can hide a torso from the 1.1 m camera


@dataclass
class PlannerConfig:
    horizon_steps: int = 40          # 4 s at 10 Hz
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
    los_samples: int = 40            # points per line-of-sight test (<= 0.09 m apart within 3.5 m)
    los_weight: float = 1.0          # extra cost of a hidden target over the worst visible step
    fail_weight: float = 2.0         # a step that fails the spec's following test
    shaping_cap: float = 6.0         # cap of the band + cone shaping
    band_weight: float = 2.0
    bearing_weight: float = 2.0
    person_soft: float = 0.8         # m: penalised below this centre distance
    person_hard: float = COLLISION_DISTANCE_M + 0.12
    person_weight: float = 8.0
    collision_weight: float = 400.0
    wall_weight: float = 60.0
    smooth_weight: float = 0.05
    robot_radius: float = 0.25       # m: clearance below this (plus wall_margin) is penetration
    wall_margin: float = 0.0
    terminal_weight: float = 4.0     # per metre of geodesic beyond terminal_slack at the horizon
    terminal_slack: float = 2.2      # m
    n_path: int = 60                 # perturbations of the path-pursuit rollout
    lookahead: float = 0.4           # m, path pursuit
    switch_steps: tuple = (4, 10)    # switch-law candidates: first command held this many steps
    view_steps: tuple = (5, 15, 39)   # viewpoint candidates: see the target at these future steps
    view_radii: tuple = (1.2, 1.6, 2.1)   # m, rings round the target searched for viewpoints
    final_weight: float = 10.0       # the episode's last following step counts this many steps
    follow_gain: float = 1.0         # the follow law: v = gain * (d - d_pref), omega = k * bearing
    k_omega: float = 3.0


def _lagged(cmd: np.ndarray, now: float, tau: float, dt: float) -> np.ndarray:
    """(K, H) mean rate over each step of a first-order servo (time constant tau) that
    starts at ``now`` and is commanded cmd (K, H), one value per step of dt."""
    if tau <= 0.0:
        return cmd
    decay = math.exp(-dt / tau)
    gain = tau / dt * (1.0 - decay)              # share of the start-of-step error left in the mean
    out = np.empty_like(cmd)
    u = np.full(cmd.shape[0], now)
    for k in range(cmd.shape[1]):
        c = cmd[:, k]
        out[:, k] = c + (u - c) * gain
        u = c + (u - c) * decay
    return out


def view_grid(apt, resolution: float = VIEW_GRID_RESOLUTION_M, block_height: float = VIEW_BLOCK_HEIGHT_M):
    """OccupancyGrid where walls, outside the rooms and furniture taller than
    ``block_height`` block the view (the planner's line-of-sight model)."""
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


def _clipped_cells(grid, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of the cells under points xy (..., 2), clipped onto the grid."""
    rows = np.clip(np.floor((xy[..., 1] - grid.origin[1]) / grid.resolution).astype(np.int64), 0, grid.shape[0] - 1)
    cols = np.clip(np.floor((xy[..., 0] - grid.origin[0]) / grid.resolution).astype(np.int64), 0, grid.shape[1] - 1)
    return rows, cols


def segments_visible(grid, a: np.ndarray, b: np.ndarray, samples: int = 64) -> np.ndarray:
    """(S,) True where the segment a[i]-b[i] crosses only free cells (a, b: (S, 2));
    a point outside the grid is blocked."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    t = np.linspace(0.0, 1.0, samples)[None, :]
    inv = 1.0 / grid.resolution
    # cell coordinates of the samples, shifted by one: row/col 0 and the last are a
    # blocked border, so clipping sends every outside point to a blocked cell
    fc = (a[:, :1] - grid.origin[0]) * inv + 1.0 + ((b[:, :1] - a[:, :1]) * inv) * t
    fr = (a[:, 1:] - grid.origin[1]) * inv + 1.0 + ((b[:, 1:] - a[:, 1:]) * inv) * t
    padded = _padded_free(grid)
    h, w = padded.shape
    rows = np.clip(np.floor(fr), 0, h - 1).astype(np.intp)
    cols = np.clip(np.floor(fc), 0, w - 1).astype(np.intp)
    return padded.ravel()[rows * w + cols].all(axis=1)


def _padded_free(grid) -> np.ndarray:
    """grid.free with a one-cell blocked border (cached on the grid)."""
    padded = getattr(grid, "_padded_free", None)
    if padded is None or padded.shape != (grid.shape[0] + 2, grid.shape[1] + 2):
        padded = np.zeros((grid.shape[0] + 2, grid.shape[1] + 2), dtype=bool)
        padded[1:-1, 1:-1] = grid.free
        grid._padded_free = padded
    return padded


class FollowPlanner:
    """Receding-horizon sampling planner (see module doc) for one episode."""

    def __init__(self, view, robot_grid, clearance, clearance_grid, dt: float, camera_forward: float,
                 seed: int = 0, config: PlannerConfig | None = None, servo_tau=(0.0, 0.0)):
        self.view = view
        self.robot_grid = robot_grid          # robot-radius inflated: geodesics, paths
        self.clearance = clearance            # (H, W) m from each cell to the nearest obstacle
        self.clearance_grid = clearance_grid  # the grid ``clearance`` is laid on
        self.dt = float(dt)
        self.cam_fwd = float(camera_forward)
        self.tau = (float(servo_tau[0]), float(servo_tau[1]))   # s: speed and yaw-rate lag (see _rollout)
        self.cfg = config or PlannerConfig()
        self.rng = np.random.default_rng(seed)
        self.plan: np.ndarray | None = None      # (H, 2) best sequence of the last step

    def reset(self) -> None:
        self.plan = None

    # ------------------------------------------------------------------ pieces
    def _rollout(self, pose, controls: np.ndarray, velocity=None):
        """(K, H, 3) poses after each step for controls (K, H, 2).  With ``velocity``
        (v, omega) now, the base's speed and yaw rate follow each command with the
        first-order lag of its velocity servos (robot.SERVO_TAU_*), as in the world;
        without, they take each command at once."""
        dt = self.dt
        v, om = controls[..., 0], controls[..., 1]
        if velocity is not None:
            v, om = _lagged(v, float(velocity[0]), self.tau[0], dt), _lagged(om, float(velocity[1]), self.tau[1], dt)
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
            x, y, th, out[k] = self._steer(x, y, th, min(max(v, V_MIN), V_MAX), err)
        return out

    def _steer(self, x: float, y: float, th: float, v: float, err: float):
        """One unicycle step of the feedback laws: omega = k * heading error, the speed
        scaled down towards zero at 70 deg of error.  Returns x, y, th, (v, omega)."""
        v *= max(0.0, 1.0 - abs(err) / math.radians(70.0))
        om = min(max(self.cfg.k_omega * err, -OMEGA_MAX), OMEGA_MAX)
        th += om * self.dt
        x += v * math.cos(th) * self.dt
        y += v * math.sin(th) * self.dt
        return x, y, th, (v, om)

    def _viewpoints(self, pose, target: np.ndarray, steps=None) -> list[np.ndarray]:
        """For each future step in ``steps`` (default ``view_steps``): the free point
        nearest to the robot, on rings of ``view_radii`` round the predicted target,
        that sees it."""
        cfg = self.cfg
        ang = np.linspace(-math.pi, math.pi, 24, endpoint=False)
        out = []
        for j in cfg.view_steps if steps is None else steps:
            t = target[min(j, len(target) - 1)]
            pts = np.concatenate([np.column_stack([t[0] + r * np.cos(ang), t[1] + r * np.sin(ang)])
                                  for r in cfg.view_radii])
            ok = self.robot_grid.free_at(pts)
            if not ok.any():
                continue
            pts = pts[ok]
            pts = pts[segments_visible(self.view, pts, np.broadcast_to(t, pts.shape).copy())]
            if len(pts):
                out.append(pts[int(np.argmin(np.hypot(pts[:, 0] - pose[0], pts[:, 1] - pose[1])))])
        return out

    def _pursue(self, pose, path: np.ndarray, h: int, face: np.ndarray | None = None) -> np.ndarray:
        """(h, 2) controls of pure pursuit along ``path`` (N, 2), slowing to stop
        d_pref short of its end; with ``face`` (h, 2), it drives to the end of the path
        and turns to face that track there."""
        cfg = self.cfg
        x, y, th = (float(v) for v in pose)
        out = np.empty((h, 2))
        # plain floats: paths have a handful of segments, so numpy's per-call cost dominates
        pts = [(float(p[0]), float(p[1])) for p in path]
        segs = []                                   # (ax, ay, dx, dy, length, arc length at a)
        arc = 0.0
        for (ax, ay), (bx, by) in zip(pts[:-1], pts[1:]):
            length = math.hypot(bx - ax, by - ay)
            segs.append((ax, ay, bx - ax, by - ay, length, arc))
            arc += length
        total = arc
        s_here = 0.0
        two_pi = 2 * math.pi
        for k in range(h):
            # arc length of the robot's projection on the path (never backwards)
            best, s_proj = math.inf, 0.0
            for ax, ay, dx, dy, length, arc0 in segs:
                t = ((x - ax) * dx + (y - ay) * dy) / max(length * length, 1e-12)
                t = 0.0 if t < 0.0 else 1.0 if t > 1.0 else t
                gap = math.hypot(ax + t * dx - x, ay + t * dy - y)
                if gap < best:
                    best, s_proj = gap, arc0 + t * length
            s_here = max(s_here, s_proj)
            s_goal = min(s_here + cfg.lookahead, total)
            gx, gy = pts[-1]
            for ax, ay, dx, dy, length, arc0 in segs:
                if s_goal <= arc0 + length:
                    f = (s_goal - arc0) / length if length > 0 else 0.0
                    gx, gy = ax + f * dx, ay + f * dy
                    break
            err = (math.atan2(gy - y, gx - x) - th + math.pi) % two_pi - math.pi
            left = total - s_here
            if face is None:
                v = min(V_MAX, max(0.0, cfg.follow_gain * (left - cfg.d_pref + 0.4)) + 0.2)
            else:
                v = min(V_MAX, 1.5 * left)
                if left < 0.15:   # there: face the target
                    err = (math.atan2(face[k, 1] - y, face[k, 0] - x) - th + math.pi) % two_pi - math.pi
                    v = 0.0
            x, y, th, out[k] = self._steer(x, y, th, v, err)
        return out

    def _switch_law(self, pose, target: np.ndarray) -> np.ndarray:
        """(K, H, 2): every (v, omega) of a coarse grid held for a few steps, then the
        follow law against the predicted target track (H, 2): turn-arounds, side steps."""
        cfg = self.cfg
        h = len(target)
        vs, oms, ns = np.meshgrid(np.linspace(V_MIN, V_MAX, 6), np.linspace(-OMEGA_MAX, OMEGA_MAX, 9),
                                  np.array(cfg.switch_steps), indexing="ij")
        v1, om1, n1 = vs.ravel(), oms.ravel(), ns.ravel()
        k = len(v1)
        x = np.full(k, float(pose[0]))
        y = np.full(k, float(pose[1]))
        th = np.full(k, float(pose[2]))
        out = np.empty((k, h, 2))
        speed = np.linalg.norm(np.diff(np.vstack([target[:1], target]), axis=0), axis=1) / self.dt
        for t in range(h):
            rel_x, rel_y = target[t, 0] - x, target[t, 1] - y
            err = (np.arctan2(rel_y, rel_x) - th + np.pi) % (2 * np.pi) - np.pi
            v = speed[t] + cfg.follow_gain * (np.hypot(rel_x, rel_y) - cfg.d_pref)
            v = np.clip(v, V_MIN, V_MAX) * np.clip(1.0 - np.abs(err) / math.radians(70.0), 0.0, 1.0)
            om = np.clip(cfg.k_omega * err, -OMEGA_MAX, OMEGA_MAX)
            first = t < n1
            v = np.where(first, v1, v)
            om = np.where(first, om1, om)
            th_mid = th + 0.5 * om * self.dt
            th = th + om * self.dt
            x = x + v * np.cos(th_mid) * self.dt
            y = y + v * np.sin(th_mid) * self.dt
            out[:, t, 0], out[:, t, 1] = v, om
        return out

    def _perturb(self, centre: np.ndarray, n: int) -> np.ndarray:
        cfg = self.cfg
        h = len(centre)
        blocks = -(-h // cfg.block_steps)
        noise = self.rng.normal(size=(n, blocks, 2)) * (cfg.sigma_v, cfg.sigma_omega)
        noise = np.repeat(noise, cfg.block_steps, axis=1)[:, :h]
        return centre[None] + noise

    def _candidates(self, law: np.ndarray, pursue: list, switch: np.ndarray) -> np.ndarray:
        cfg = self.cfg
        h = len(law)
        warm = law if self.plan is None or len(self.plan) != h else np.vstack([self.plan[1:], self.plan[-1:]])
        vs, oms = np.meshgrid(np.linspace(V_MIN, V_MAX, 6), np.linspace(-OMEGA_MAX, OMEGA_MAX, 9), indexing="ij")
        const = np.repeat(np.stack([vs.ravel(), oms.ravel()], axis=1)[:, None, :], h, axis=1)
        parts = [warm[None], law[None], self._perturb(warm, cfg.n_warm), self._perturb(law, cfg.n_law), const,
                 switch]
        for p in pursue:
            parts += [p[None], self._perturb(p, cfg.n_path // len(pursue))]
        cands = np.concatenate(parts)
        cands[..., 0] = np.clip(cands[..., 0], V_MIN, V_MAX)
        cands[..., 1] = np.clip(cands[..., 1], -OMEGA_MAX, OMEGA_MAX)
        return cands

    def cost(self, pose, controls: np.ndarray, people: np.ndarray,
             field: np.ndarray | None = None, final: int | None = None,
             forecast=None, velocity=None) -> tuple[np.ndarray, np.ndarray]:
        """(K,) total cost and (K, H) predicted following-step success of controls
        (K, H, 2) against people tracks (H, N, 2), the target first; with ``forecast``
        (people.PeopleForecast) the tracks are instead those the people walk while the
        robot drives each rollout (they step aside for it); velocity: (v, omega) of the
        base now (see _rollout)."""
        cfg = self.cfg
        k, h = controls.shape[:2]
        poses = self._rollout(pose, controls, velocity)                 # (K, H, 3)
        xy, th = poses[..., :2], poses[..., 2]
        if forecast is not None:
            people = forecast.positions(xy)                             # (K, H, N, 2)
        else:
            people = np.broadcast_to(people[None], (k,) + people.shape)
        target = people[:, :, 0]                                        # (K, H, 2)
        rel = target - xy                                               # (K, H, 2)
        d = np.linalg.norm(rel, axis=-1)
        bear = np.abs((np.arctan2(rel[..., 1], rel[..., 0]) - th + np.pi) % (2 * np.pi) - np.pi)
        cam = xy + self.cam_fwd * np.stack([np.cos(th), np.sin(th)], axis=-1)
        # line of sight only where it can decide the step (near the band and the cone);
        # elsewhere the step fails anyway and the shaping alone steers
        vis = np.ones((k, h), dtype=bool)
        need = (d <= FOLLOW_MAX_M + 0.3) & (bear <= FACING_HALF_ANGLE_RAD + 0.2)
        if need.any():
            vis[need] = segments_visible(self.view, cam[need], target[need],
                                         samples=cfg.los_samples)
        ok = (d >= FOLLOW_MIN_M) & (d <= FOLLOW_MAX_M) & (bear <= FACING_HALF_ANGLE_RAD) & vis
        band = np.clip(cfg.d_low - d, 0, None) / 0.25 + np.clip(d - cfg.d_high, 0, None) / 0.4
        cone = np.clip(bear - (FACING_HALF_ANGLE_RAD - cfg.bearing_margin), 0, None) / cfg.bearing_margin
        # a step that sees the target never costs more than one that does not
        shaped = np.minimum(cfg.band_weight * np.minimum(band, 3.0) + cfg.bearing_weight * np.minimum(cone, 3.0),
                            cfg.shaping_cap) + cfg.fail_weight * ~ok + 0.1 * np.minimum((d - cfg.d_pref) ** 2, 1.0)
        step = np.where(vis, shaped, cfg.shaping_cap + cfg.fail_weight + 0.1 + cfg.los_weight)
        dp = np.linalg.norm(xy[:, :, None, :] - people, axis=-1)                # (K, H, N)
        soft = np.clip(cfg.person_soft - dp, 0, None) / (cfg.person_soft - cfg.person_hard)
        step = step + cfg.person_weight * (soft ** 2).sum(-1) \
            + cfg.collision_weight * (dp < cfg.person_hard).sum(-1)
        rows, cols = _clipped_cells(self.clearance_grid, xy)
        depth = np.clip(cfg.robot_radius + cfg.wall_margin - self.clearance[rows, cols], 0, None)
        step = step + cfg.wall_weight * depth / 0.1
        w = cfg.discount ** np.arange(h)
        if final is not None and 0 <= final < h:   # success is judged at the last following step
            w[final] += cfg.final_weight
            w[final + 1:] = 0.0
        total = (step * w[None]).sum(axis=1)
        if field is not None:       # terminal: geodesic from the end of the rollout to the target
            er, ec = _clipped_cells(self.robot_grid, xy[:, -1])
            geo = np.minimum(field[er, ec], 50.0)
            total += cfg.terminal_weight * np.clip(geo - cfg.terminal_slack, 0, None)
        dv = np.diff(controls, axis=1)
        total += cfg.smooth_weight * ((dv[..., 0] / 0.3) ** 2 + (dv[..., 1] / 1.0) ** 2).sum(axis=1)
        return total, ok

    # ------------------------------------------------------------------ API
    def act(self, pose, people: np.ndarray, final: int | None = None,
            forecast=None, velocity=None) -> tuple[float, float, bool]:
        """(v, omega, hopeful) for the next step.  people: (H, N, 2) predicted tracks
        for the next H steps (target first) while the robot stands still; final: index
        into them of the episode's last following step, if known; forecast: the
        people.PeopleForecast they came from, to score every sampled sequence against
        the people's answer to it (see ``cost``); velocity: (v, omega) of the base now,
        to roll commands out with the servo lag.  hopeful is False when no sampled
        sequence sees the target in the horizon (the caller may use another strategy)."""
        h = min(self.cfg.horizon_steps, len(people))
        people = people[:h]
        pose = np.asarray(pose, dtype=float)
        law = self._law(pose, people[:, 0])
        goal = people[-1, 0]
        field = self.robot_grid.distance_field(goal)
        path = self.robot_grid.shortest_path(pose[:2], goal)
        pursue = [self._pursue(pose, path, h)] if len(path) >= 2 else []
        # the episode's last following step decides success: a viewpoint for it too
        steps = tuple(self.cfg.view_steps) + ((final,) if final is not None and 0 <= final < h else ())
        for vp in self._viewpoints(pose, people[:, 0], steps):
            vpath = self.robot_grid.shortest_path(pose[:2], vp, method="astar")
            if len(vpath) >= 2:
                pursue.append(self._pursue(pose, vpath, h, face=people[:, 0]))
        cands = self._candidates(law, pursue, self._switch_law(pose, people[:, 0]))
        total, ok = self.cost(pose, cands, people, field, final, forecast, velocity)
        best = int(np.argmin(total))
        self.plan = cands[best].copy()
        return float(cands[best, 0, 0]), float(cands[best, 0, 1]), bool(ok.any())
