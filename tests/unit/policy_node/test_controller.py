"""Controller: waypoints -> (v, omega) by constant-twist inversion, then clamping."""
from __future__ import annotations

import math

import numpy as np
import pytest

from uesf_policy_node.controller import clamp_command, waypoints_to_velocity
from uesf_policy_node.model.presets import make_config


def unicycle_waypoints(v: float, omega: float, m: int = 10, dt: float = 0.1) -> np.ndarray:
    """Exact poses of a constant (v, omega) drive at t = i * dt, i = 1..m, in the start frame."""
    out = []
    for i in range(1, m + 1):
        t = i * dt
        th = omega * t
        if abs(omega) < 1e-12:
            x, y = v * t, 0.0
        else:
            x, y = v / omega * math.sin(th), v / omega * (1 - math.cos(th))
        out.append((x, y, th))
    return np.array(out)


@pytest.mark.parametrize("v,omega", [(0.8, 0.5), (1.1, -1.5), (0.3, 1.9), (1.0, 0.0), (-0.2, 0.4), (0.0, 1.0)])
@pytest.mark.parametrize("lookahead", [1, 5, 10])
def test_recovers_constant_twist(v, omega, lookahead):
    got = waypoints_to_velocity(unicycle_waypoints(v, omega), dt=0.1, lookahead=lookahead)
    assert got == pytest.approx((v, omega), abs=1e-6)


def test_straight_turn_in_place_and_reverse():
    wp = np.zeros((10, 3))
    wp[4] = (0.5, 0.0, 0.0)  # 0.5 m in 0.5 s
    assert waypoints_to_velocity(wp, 0.1, 5) == pytest.approx((1.0, 0.0))
    wp[4] = (0.0, 0.0, 0.5)  # turn in place by 0.5 rad in 0.5 s
    assert waypoints_to_velocity(wp, 0.1, 5) == pytest.approx((0.0, 1.0))
    wp[4] = (-0.1, 0.0, 0.0)  # backwards 0.2 m/s
    assert waypoints_to_velocity(wp, 0.1, 5) == pytest.approx((-0.2, 0.0))


def test_limits_are_applied():
    wp = np.zeros((10, 3))
    wp[4] = (3.0, 0.0, 0.0)  # 6 m/s
    assert waypoints_to_velocity(wp, 0.1, 5) == pytest.approx((1.2, 0.0))
    wp[4] = (-1.0, 0.0, 0.0)
    assert waypoints_to_velocity(wp, 0.1, 5) == pytest.approx((-0.3, 0.0))
    wp[4] = (0.0, 0.0, -2.0)  # -4 rad/s
    assert waypoints_to_velocity(wp, 0.1, 5) == pytest.approx((0.0, -2.0))
    # The node may lower the limits.
    wp[4] = (0.5, 0.0, 1.0)
    v, w = waypoints_to_velocity(wp, 0.1, 5, max_linear=0.5, max_angular=0.7)
    assert v == pytest.approx(0.5) and w == pytest.approx(0.7)


def test_clamp_command_cases():
    assert clamp_command(2.0, 3.0, 1.2, 2.0) == (1.2, 2.0)
    assert clamp_command(-1.0, -3.0, 1.2, 2.0) == (-0.3, -2.0)
    assert clamp_command(-1.0, 0.0, 1.2, 2.0, min_linear=-0.1) == (-0.1, 0.0)
    assert clamp_command(0.4, -0.5, 1.2, 2.0) == (0.4, -0.5)
    for bad in (float("nan"), float("inf"), -float("inf")):
        assert clamp_command(bad, 0.5, 1.2, 2.0) == (0.0, 0.0)
        assert clamp_command(0.5, bad, 1.2, 2.0) == (0.0, 0.0)


def test_non_finite_or_malformed_waypoints():
    wp = unicycle_waypoints(0.5, 0.2)
    wp[4, 1] = np.nan
    assert waypoints_to_velocity(wp, 0.1, 5) == (0.0, 0.0)
    with pytest.raises(ValueError):
        waypoints_to_velocity(np.zeros((10, 2)), 0.1, 5)
    with pytest.raises(ValueError):
        waypoints_to_velocity(np.zeros((0, 3)), 0.1, 5)


def test_lookahead_selects_the_waypoint():
    wp = unicycle_waypoints(0.5, 0.0)
    wp[2] = (0.9, 0.0, 0.0)  # waypoint 3 says 3 m/s, waypoint 5 says 0.5 m/s
    assert waypoints_to_velocity(wp, 0.1, 3)[0] == pytest.approx(1.2)
    assert waypoints_to_velocity(wp, 0.1, 5)[0] == pytest.approx(0.5)


def test_config_carries_controller_constants():
    cfg = make_config("tiny")
    assert (cfg.min_linear, cfg.max_linear, cfg.max_angular) == (-0.3, 1.2, 2.0)
    assert 1 <= cfg.ctrl_lookahead <= cfg.num_waypoints
    # The waypoint scales cover the expert's 1 s of motion at the limits (tanh range).
    for v, w in ((1.2, 0.0), (1.2, 2.0), (1.2, -2.0), (0.6, 2.0), (-0.3, 0.0)):
        wp = unicycle_waypoints(v, w)
        assert np.all(np.abs(wp) / np.array(cfg.waypoint_scale) <= 0.8 + 1e-9)
    with pytest.raises(ValueError, match="ctrl_lookahead"):
        make_config("tiny", ctrl_lookahead=11)


def test_the_simulated_robot_clamps_with_the_same_function():
    """World.step clamps with clamp_command at the robot's limits, which are the spec's defaults."""
    from uesf_sim_bridge.world import robot

    limits = (robot.V_MAX, robot.OMEGA_MAX, robot.V_MIN)
    for v, omega in ((2.0, 3.0), (-1.0, -3.0), (0.4, -0.5), (1.2, 2.0), (-0.3, -2.0)):
        assert clamp_command(v, omega, *limits) == clamp_command(v, omega)
    assert clamp_command(5.0, -9.0, *limits) == (1.2, -2.0)
    assert clamp_command(float("nan"), 1.0, *limits) == (0.0, 0.0)       # a stop, not a clamp
    assert clamp_command(0.5, float("-inf"), *limits) == (0.0, 0.0)
