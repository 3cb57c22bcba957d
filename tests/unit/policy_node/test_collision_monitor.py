"""The collision monitor's core without ROS: zones, approach, staleness, and the
monitor on real simulated scans of a real MuJoCo world."""
import math

import numpy as np
import pytest

from uesf_policy_node.collision_monitor import (
    ACTION_APPROACH,
    ACTION_DO_NOTHING,
    ACTION_SLOWDOWN,
    ACTION_STOP,
    STALE_SCAN,
    CollisionMonitor,
    CollisionMonitorConfig,
    CollisionMonitorConfigError,
    PolygonConfig,
    parse_points,
    points_from_scan,
    unicycle_poses,
)

STOP_BOX = "[[0.4, 0.25], [0.4, -0.25], [0.0, -0.25], [0.0, 0.25]]"
SLOW_BOX = "[[1.0, 0.3], [1.0, -0.3], [0.0, -0.3], [0.0, 0.3]]"


def wall_ahead(x: float, half_width: float = 1.0, n: int = 41) -> np.ndarray:
    """(n, 2) scan points of a wall across the robot's path at distance x."""
    return np.stack([np.full(n, x), np.linspace(-half_width, half_width, n)], axis=1)


def monitor(*polygons, **kw) -> CollisionMonitor:
    m = CollisionMonitor(CollisionMonitorConfig(polygons=polygons, **kw))
    m.update_scan(np.zeros((0, 2)), stamp=0.0)
    return m


def stop_zone(**kw):
    return PolygonConfig("PolygonStop", points=STOP_BOX, action_type="stop", min_points=3, **kw)


def slow_zone(**kw):
    return PolygonConfig("PolygonSlow", points=SLOW_BOX, action_type="slowdown", slowdown_ratio=0.3,
                         min_points=3, **kw)


def approach_zone(**kw):
    return PolygonConfig("FootprintApproach", type="circle", radius=0.3, action_type="approach",
                         time_before_collision=1.0, simulation_time_step=0.1, min_points=3, **kw)


# ------------------------------------------------------------------ zones
def test_points_parse_as_nav2_writes_them():
    assert parse_points(STOP_BOX) == ((0.4, 0.25), (0.4, -0.25), (0.0, -0.25), (0.0, 0.25))
    assert parse_points([0.4, 0.25, 0.4, -0.25, 0.0, 0.0]) == ((0.4, 0.25), (0.4, -0.25), (0.0, 0.0))
    with pytest.raises(CollisionMonitorConfigError, match=r"\[\[x, y\]"):
        parse_points("[[0.4, 0.25], [0.4]]")


def test_polygon_and_circle_contain_what_they_should():
    box, circle = stop_zone(), approach_zone()
    pts = np.array([[0.2, 0.0], [0.39, 0.24], [0.41, 0.0], [0.2, 0.3], [-0.1, 0.0]])
    assert box.contains(pts).tolist() == [True, True, False, False, False]
    assert circle.contains(pts).tolist() == [True, False, False, False, True]


def test_clear_path_leaves_the_command_alone():
    m = monitor(stop_zone(), slow_zone())
    m.update_scan(wall_ahead(3.0), stamp=0.0)
    st = m.process(0.8, 0.4, now=0.05)
    assert (st.action, st.polygon, st.v, st.omega) == (ACTION_DO_NOTHING, "", 0.8, 0.4)


def test_stop_zone_stops_and_slowdown_zone_scales_the_forward_speed():
    m = monitor(stop_zone(), slow_zone())
    m.update_scan(wall_ahead(0.7), stamp=0.0)
    st = m.process(0.8, 0.4, now=0.0)
    assert (st.action, st.polygon) == (ACTION_SLOWDOWN, "PolygonSlow")
    # a disc base: only v brings it closer, the turn passes (ignore_receding)
    assert (st.v, st.omega) == pytest.approx((0.24, 0.4))
    m.update_scan(wall_ahead(0.3), stamp=0.0)
    st = m.process(0.8, 0.4, now=0.0)
    assert (st.action, st.polygon, st.v, st.omega) == (ACTION_STOP, "PolygonStop", 0.0, 0.4)


def test_receding_and_turning_pass_a_stop_zone_unless_nav2s_rule_is_asked_for():
    m = monitor(stop_zone())
    m.update_scan(wall_ahead(0.3), stamp=0.0)
    assert m.process(-0.2, 0.5, now=0.0).action == ACTION_DO_NOTHING     # backing away
    assert m.process(0.0, 1.0, now=0.0).action == ACTION_DO_NOTHING      # turning in place
    nav2 = monitor(stop_zone(), slow_zone(), ignore_receding=False)
    nav2.update_scan(wall_ahead(0.3), stamp=0.0)
    for v, w in ((-0.2, 0.5), (0.0, 1.0), (0.8, 0.4)):
        st = nav2.process(v, w, now=0.0)
        assert (st.action, st.v, st.omega) == (ACTION_STOP, 0.0, 0.0)
    nav2.update_scan(wall_ahead(0.7), stamp=0.0)
    st = nav2.process(0.8, 0.4, now=0.0)
    assert (st.v, st.omega) == pytest.approx((0.24, 0.12))              # both scaled


def test_min_points_and_disabled_zones():
    m = monitor(stop_zone())
    m.update_scan(np.array([[0.2, 0.0], [0.2, 0.1]]), stamp=0.0)     # 2 points < min_points 3
    assert m.process(0.5, 0.0, now=0.0).action == ACTION_DO_NOTHING
    m = monitor(stop_zone(enabled=False))
    m.update_scan(wall_ahead(0.3), stamp=0.0)
    assert m.process(0.5, 0.0, now=0.0).action == ACTION_DO_NOTHING


# ------------------------------------------------------------------ approach
def test_unicycle_poses_follow_an_arc():
    p = unicycle_poses(1.0, math.pi / 2, np.array([0.0, 1.0]))
    # a quarter circle of radius 2/pi: ends at (r, r) facing +y
    r = 2 / math.pi
    assert p[1] == pytest.approx((r, r, math.pi / 2))
    assert unicycle_poses(0.5, 0.0, np.array([2.0]))[0] == pytest.approx((1.0, 0.0, 0.0))


def test_approach_keeps_the_collision_time_before_collision_away():
    m = monitor(approach_zone())
    m.update_scan(wall_ahead(0.75), stamp=0.0)
    # at 1 m/s the 0.3 m footprint holds 3 wall points (0.05 m apart) once its centre
    # passes 0.75 - 0.296 m: at the 0.5 s step -> half speed
    st = m.process(1.0, 0.0, now=0.0)
    assert (st.action, st.polygon) == (ACTION_APPROACH, "FootprintApproach")
    assert st.v == pytest.approx(0.5, abs=0.01)
    # at 0.4 m/s the wall is more than time_before_collision away: unchanged
    assert m.process(0.4, 0.0, now=0.0).action == ACTION_DO_NOTHING
    # turning in place cannot reach a wall with a round footprint
    assert m.process(0.0, 1.5, now=0.0).action == ACTION_DO_NOTHING
    # backing away from the wall is never slowed
    assert m.process(-0.3, 0.0, now=0.0).action == ACTION_DO_NOTHING


def test_approach_slows_the_robot_down_and_it_never_reaches_the_wall():
    """Closed loop: drive at a wall at 1 m/s for 5 s through the monitor."""
    m = monitor(approach_zone())
    x, dt = 0.0, 0.1
    speeds = []
    for k in range(50):
        m.update_scan(wall_ahead(2.0 - x), stamp=k * dt)
        st = m.process(1.0, 0.0, now=k * dt)
        speeds.append(st.v)
        x += st.v * dt
    # the robot (radius 0.25) never reaches the wall; min_points 3 lets the single
    # beam straight ahead sit a few cm inside the 0.3 m footprint
    assert 2.0 - x > 0.27
    assert speeds[0] == 1.0 and speeds[-1] < 0.1        # full speed far away, crawling at the end
    assert all(a >= b - 1e-9 for a, b in zip(speeds, speeds[1:]))


def test_the_most_restrictive_zone_wins():
    m = monitor(slow_zone(), approach_zone())
    m.update_scan(wall_ahead(0.45), stamp=0.0)
    st = m.process(1.0, 0.0, now=0.0)
    # slowdown asks 0.3, approach (collision after 0.2 s of 1.0 s) asks 0.2
    assert (st.action, st.polygon) == (ACTION_APPROACH, "FootprintApproach")
    assert st.scale == pytest.approx(0.2)


# ------------------------------------------------------------------ staleness, bad input
def test_no_scan_or_a_stale_scan_stops_the_base():
    m = CollisionMonitor(CollisionMonitorConfig(polygons=(stop_zone(),), source_timeout=0.5))
    st = m.process(0.5, 0.2, now=1.0)
    assert (st.action, st.polygon, st.v, st.omega) == (ACTION_STOP, STALE_SCAN, 0.0, 0.0)
    m.update_scan(wall_ahead(5.0), stamp=1.0)
    assert m.process(0.5, 0.2, now=1.4).action == ACTION_DO_NOTHING
    assert m.process(0.5, 0.2, now=1.6).polygon == STALE_SCAN


def test_non_finite_command_is_a_stop():
    m = monitor(stop_zone())
    st = m.process(float("nan"), 0.0, now=0.0)
    assert (st.action, st.v, st.omega) == (ACTION_STOP, 0.0, 0.0)


def test_scan_points_skip_no_returns_and_apply_the_mount():
    ranges = np.array([1.0, np.inf, np.nan, -np.inf, 0.01, 2.0], dtype=np.float32)
    pts = points_from_scan(ranges, -math.pi / 2, math.pi / 4, 0.05, 12.0, mount=(0.1, 0.0, 0.0))
    assert pts.shape == (2, 2)
    assert pts[0] == pytest.approx((0.1, -1.0))                # beam 0 points right
    assert pts[1] == pytest.approx((0.1 + 2.0 * math.cos(math.pi * 0.75), 2.0 * math.sin(math.pi * 0.75)))


@pytest.mark.parametrize("kwargs, words", [
    (dict(action_type="limit"), "action_type"),
    (dict(type="triangle"), "type must be one of"),
    (dict(points="[[0, 0], [1, 0]]"), "at least 3 points"),
    (dict(type="circle", radius=0.0), "radius > 0"),
    (dict(min_points=0), "min_points"),
    (dict(slowdown_ratio=1.5), "slowdown_ratio"),
    (dict(time_before_collision=0.0), "time_before_collision"),
    (dict(simulation_time_step=5.0), "simulation_time_step"),
])
def test_bad_polygon_says_what_to_fix(kwargs, words):
    base = dict(points=STOP_BOX)
    base.update(kwargs)
    with pytest.raises(CollisionMonitorConfigError, match=words):
        PolygonConfig("Z", **base)


def test_bad_monitor_config_says_what_to_fix():
    with pytest.raises(CollisionMonitorConfigError, match="polygons is empty"):
        CollisionMonitorConfig(polygons=())
    with pytest.raises(CollisionMonitorConfigError, match="unique"):
        CollisionMonitorConfig(polygons=(stop_zone(), stop_zone()))
    with pytest.raises(CollisionMonitorConfigError, match="source_timeout"):
        CollisionMonitorConfig(polygons=(stop_zone(),), source_timeout=0.0)


# ------------------------------------------------------------------ on real simulated scans
@pytest.mark.sim
def test_on_the_simulated_lidar_the_robot_never_runs_into_a_slower_person():
    """The world, its ray-cast lidar and the monitor in the loop: the robot is commanded
    at 1 m/s behind a person walking the same way at 0.6 m/s (people_step_aside off);
    through the monitor it slows to the person's pace and never touches them."""
    from helpers import box_room
    from uesf_sim_bridge.world.people import PersonAttributes
    from uesf_sim_bridge.world.scan import LaserScanner
    from uesf_sim_bridge.world.world import PersonSpec, World

    def run(with_monitor: bool):
        attrs = PersonAttributes(gender="woman", body_size="average", skin_tone="light",
                                 hair_color="brown", hair_style="long", top_type="hoodie",
                                 top_color="red", bottom_type="jeans", bottom_color="blue",
                                 hat=None, glasses=False, backpack=False)
        walker = PersonSpec(attrs, [(5.0, 4.0), (9.5, 4.0)], 0.6, pause_seed=3)
        w = World(box_room(), [walker], robot_start=(3.0, 4.0, 0.0), people_step_aside=False)
        scanner = LaserScanner(w)
        cfg = scanner.config
        m = CollisionMonitor(CollisionMonitorConfig(polygons=(stop_zone(), approach_zone())))
        touched, slowed = False, False
        for k in range(60):                               # 6 s commanded at 1 m/s
            v, omega = 1.0, 0.0
            if with_monitor:
                m.update_scan(points_from_scan(scanner.scan(), cfg.angle_min, cfg.angle_increment,
                                               cfg.range_min, cfg.range_max), stamp=k * w.dt)
                st = m.process(v, omega, now=k * w.dt)
                v, omega = st.v, st.omega
                slowed |= st.action in (ACTION_APPROACH, ACTION_STOP)
            w.step(v, omega)
            touched |= bool(w.person_contacts())
        return touched, slowed, w.robot_pose()[0], w.people_poses()[0, 0]

    touched, slowed, robot_x, person_x = run(with_monitor=True)
    assert slowed and not touched
    assert robot_x > 5.0 and robot_x < person_x - 0.3     # followed, and stayed behind
    touched, _, _, _ = run(with_monitor=False)
    assert touched                                        # the same command alone runs into her


def test_the_shipped_params_file_loads_without_ros():
    from uesf_policy_node.collision_monitor import load_params_file

    cfg = load_params_file()
    names = [p.name for p in cfg.polygons]
    assert names == ["PolygonStop", "PolygonSlow", "FootprintApproach"]
    kinds = {p.name: p.action_type for p in cfg.polygons}
    assert kinds == {"PolygonStop": "stop", "PolygonSlow": "slowdown",
                     "FootprintApproach": "approach"}
    assert cfg.source_timeout == 0.5 and cfg.ignore_receding
