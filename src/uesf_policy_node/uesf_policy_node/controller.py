"""Waypoints -> (v, omega): ONE conversion, shared by the ROS node and the in-process sim runner.

Constant-twist inversion on a look-ahead waypoint k (1-based, config.ctrl_lookahead):
a unicycle driving (v, omega) for T = k * dt from the origin ends at heading
theta_k = omega * T and at chord length d = 2 (v / omega) sin(theta_k / 2).  So

    omega = theta_k / T
    v     = sign(x_k) * d / T * (theta_k / 2) / sin(theta_k / 2)     (-> d / T as theta_k -> 0)

with d = sqrt(x_k^2 + y_k^2).  For the expert's own constant command this returns
that command exactly.  Then `clamp_command` limits v to [min_linear, max_linear]
and |omega| to max_angular; any non-finite value gives (0, 0).
"""
from __future__ import annotations

import math

import numpy as np

from .model.configuration_seekfollow import SPEC_MAX_ANGULAR, SPEC_MAX_LINEAR, SPEC_MIN_LINEAR

# Below this |theta_k| [rad] the arc factor (theta/2)/sin(theta/2) is taken as 1 (its error < 1e-7).
_SMALL_ANGLE = 1e-3


def clamp_command(v: float, omega: float, max_linear: float = SPEC_MAX_LINEAR,
                  max_angular: float = SPEC_MAX_ANGULAR, min_linear: float = SPEC_MIN_LINEAR) -> tuple[float, float]:
    """Clamp v to [min_linear, max_linear] and omega to [-max_angular, max_angular]; non-finite -> (0, 0)."""
    v, omega = float(v), float(omega)
    if not (math.isfinite(v) and math.isfinite(omega)):
        return 0.0, 0.0
    return min(max(v, min_linear), max_linear), min(max(omega, -max_angular), max_angular)


def conversion_kwargs(config) -> dict:
    """The controller settings a checkpoint config (SeekFollowConfig) carries, as keyword arguments
    of waypoints_to_velocity: what the node's runtime converts the policy's waypoints with."""
    return {"dt": config.dt, "lookahead": config.ctrl_lookahead, "max_linear": config.max_linear,
            "max_angular": config.max_angular, "min_linear": config.min_linear}


def waypoints_to_velocity(waypoints: np.ndarray, dt: float = 0.1, lookahead: int = 5,
                          max_linear: float = SPEC_MAX_LINEAR, max_angular: float = SPEC_MAX_ANGULAR,
                          min_linear: float = SPEC_MIN_LINEAR) -> tuple[float, float]:
    """(M, 3) metric waypoints (x fwd [m], y left [m], theta ccw [rad]) -> clamped (v [m/s], omega [rad/s])."""
    w = np.asarray(waypoints, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] != 3 or w.shape[0] < 1:
        raise ValueError(f"waypoints must be (M, 3), got {w.shape}")
    k = min(max(int(lookahead), 1), w.shape[0])
    x, y, theta = w[k - 1]
    if not np.all(np.isfinite(w[k - 1])):
        return 0.0, 0.0
    t = k * dt
    d = math.hypot(x, y)
    arc = 1.0 if abs(theta) < _SMALL_ANGLE else (theta / 2.0) / math.sin(theta / 2.0)
    v = math.copysign(d / t * arc, x) if d > 0 else 0.0
    omega = theta / t
    return clamp_command(v, omega, max_linear, max_angular, min_linear)
