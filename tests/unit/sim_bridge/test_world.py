"""The MuJoCo world: driving, walls, people walking and touching, rendering, rays."""
import math

import numpy as np
import pytest

from uesf_sim_bridge.world import robot as robot_mod
from uesf_sim_bridge.world.layout import Apartment, FloorStyle, Room, Wall, generate_apartment
from uesf_sim_bridge.world.people import COLOR_RGB, SIDESTEP_MAX, SPEED_RANGE, PersonAttributes
from uesf_sim_bridge.world.world import CAMERA_FLAGS_OFF, DT, PersonSpec, World

pytestmark = pytest.mark.sim
T = 0.1   # wall thickness


def _box_apartment(inner_wall=True) -> Apartment:
    """One 10 m x 8 m grey room with white walls, and a wall at x = 6 from y = 0 to 5."""
    floor = FloorStyle("flat", (0.5, 0.5, 0.5), (0.5, 0.5, 0.5), 1.0)
    walls = [Wall((-T / 2, -T / 2, 10 + T / 2, T / 2)), Wall((-T / 2, 8 - T / 2, 10 + T / 2, 8 + T / 2)),
             Wall((-T / 2, -T / 2, T / 2, 8 + T / 2)), Wall((10 - T / 2, -T / 2, 10 + T / 2, 8 + T / 2))]
    if inner_wall:
        walls.append(Wall((6 - T / 2, 0, 6 + T / 2, 5)))
    return Apartment(0, [Room("living room", (0, 0, 10, 8), floor, 0)], walls, [], [], (0.9, 0.9, 0.9), hub=0)


def _person(top="red", **kw):
    base = dict(gender="man", body_size="average", skin_tone="medium", hair_color="black",
                hair_style="short", top_type="hoodie", top_color=top, bottom_type="jeans",
                bottom_color="blue", hat=None, glasses=False, backpack=False)
    base.update(kw)
    return PersonAttributes(**base)


def _red_pixels(img):
    r, g, b = (img[..., k].astype(int) for k in range(3))
    return int(((r > 80) & (r > 2 * g) & (r > 2 * b)).sum())


def test_drives_forward_and_turns():
    w = World(_box_apartment(), [], robot_start=(1.0, 7.0, 0.0))
    v = 0.8
    for _ in range(int(1.0 / DT)):
        w.step(v, 0.0)
    x, y, yaw = w.robot_pose()
    assert x - 1.0 == pytest.approx(v * 1.0, abs=0.08)
    assert abs(y - 7.0) < 0.01 and abs(yaw) < 0.01
    assert w.robot_velocity()[0] == pytest.approx(v, abs=0.02)
    for _ in range(int(1.0 / DT)):
        w.step(0.0, 1.0)
    assert w.robot_pose()[2] == pytest.approx(1.0, abs=0.08)
    assert w.path_length == pytest.approx(x - 1.0, abs=0.05)
    w.step(5.0, -9.0)
    assert w.last_command == (robot_mod.V_MAX, -robot_mod.OMEGA_MAX)
    w.step(float("nan"), 1.0)
    assert w.last_command == (0.0, 0.0)


def test_wall_stops_the_robot():
    w = World(_box_apartment(), [], robot_start=(8.0, 2.0, 0.0))
    for _ in range(40):       # 4 s at full speed towards the wall at x = 10
        w.step(robot_mod.V_MAX, 0.0)
    x = w.robot_pose()[0]
    assert x < 10 - T / 2 - robot_mod.RADIUS + 0.03
    assert x > 9.0            # it did drive up to the wall
    # and furniture from a generated apartment stops it too (collision boxes)
    apt = generate_apartment(4)
    f = next(f for f in apt.furniture if f.solid and f.kind in ("bed", "sofa", "tub", "counter"))
    x0, y0, x1, y1 = f.footprint
    cy = 0.5 * (y0 + y1)
    grid = apt.occupancy(0.1, robot_mod.RADIUS + 0.05)
    start = next(((x0 - d, cy, 0.0) for d in np.arange(0.4, 2.5, 0.1) if grid.is_free(x0 - d, cy)), None)
    if start is None:
        start = next((x1 + d, cy, math.pi) for d in np.arange(0.4, 2.5, 0.1) if grid.is_free(x1 + d, cy))
    w2 = World(apt, [], robot_start=start)
    for _ in range(40):
        w2.step(1.0, 0.0)
    xr = w2.robot_pose()[0]
    assert (xr < x0 - robot_mod.RADIUS + 0.03) if start[2] == 0.0 else (xr > x1 + robot_mod.RADIUS - 0.03)


def test_person_walks_at_its_speed_and_swings_limbs_and_keeps_walking():
    speed = 0.9
    spec = PersonSpec(_person(), [(1.0, 6.5), (5.0, 6.5)], speed, pause_seed=3)
    w = World(_box_apartment(), [spec], robot_start=(9.0, 1.0, 0.0))
    prev = w.people_poses()[0, :2].copy()
    shin = w.model.geom("person0/shin_l").id
    rel = []
    speeds = []
    for _ in range(250):
        w.step(0.0, 0.0)
        cur = w.people_poses()[0, :2].copy()
        if w.people_moving()[0]:
            speeds.append(np.linalg.norm(cur - prev) / DT)
        prev = cur
        rel.append(w.data.geom_xpos[shin, 0] - cur[0])
    sp = np.array(speeds)
    straight = sp[sp > 0.5 * speed]              # corners can shorten one step
    assert len(straight) > 100
    assert np.median(straight) == pytest.approx(speed, abs=1e-6)
    assert SPEED_RANGE[0] <= np.median(straight) <= SPEED_RANGE[1]
    assert np.ptp(rel) > 0.15                    # the shin swings back and forth (m)
    assert w.people_done[0]                      # finished the 4 m route ...
    rest = w.remaining_routes()[0]
    assert np.allclose(rest[0], w.people_poses()[0, :2]) and rest.shape[1] == 2
    assert w.people_speeds()[0] == speed and w.people_pause_left()[0] >= 0.0
    assert len(straight) * DT * speed > 8.0      # ... and kept walking new ones
    assert abs(w.people_poses()[0, 2]) <= math.pi + 1e-9


def test_contact_with_a_person_is_detected():
    # people_step_aside=False: the person walks its route into the robot
    spec = PersonSpec(_person(), [(2.0, 7.0), (4.5, 7.0)], 0.8, pause_seed=1)
    w = World(_box_apartment(), [spec], robot_start=(4.0, 7.0, 0.0), people_step_aside=False)
    touched = False
    for _ in range(80):       # 2 m to walk at 0.8 m/s, plus any pause
        w.step(0.0, 0.0)
        touched |= 0 in w.person_contacts()
    assert touched
    far = World(_box_apartment(), [PersonSpec(_person(), [(1.0, 1.0), (3.0, 1.0)], 0.8, 1)],
                robot_start=(8.0, 7.0, 0.0))
    for _ in range(20):
        far.step(0.0, 0.0)
        assert far.person_contacts() == set()


def test_a_person_walking_into_the_robot_is_detected_but_does_not_shove_it():
    # the robot stands against the east wall; a person walks east straight through it
    w = World(_box_apartment(), [PersonSpec(_person(), [(8.0, 4.0), (11.0, 4.0)], 1.1, 5)],
              robot_start=(9.7, 4.0, 0.0), people_step_aside=False)
    touched = 0
    for _ in range(40):
        w.step(0.0, 0.0)
        touched += 0 in w.person_contacts()
        x, y, _ = w.robot_pose()
        assert abs(x - 9.7) < 0.01 and abs(y - 4.0) < 0.01
    assert touched >= 3


def test_render_shape_content_and_a_person_in_view():
    # the person stands 2 m in front of the camera (a one-point route: standing still)
    with_p = World(_box_apartment(), [PersonSpec(_person("red"), [(4.0, 7.0)], 0.8, 0)],
                   robot_start=(2.0, 7.0, 0.0))
    without = World(_box_apartment(), [PersonSpec(_person("red"), [(1.0, 1.0)], 0.8, 0)],
                    robot_start=(2.0, 7.0, 0.0))
    a, b = with_p.render(), without.render()
    assert a.shape == (128, 128, 3) and a.dtype == np.uint8
    assert b.std() > 5                           # not blank: walls, floor, ceiling differ
    assert _red_pixels(a) > 150 and _red_pixels(b) == 0
    big = with_p.render(640, 480)
    assert big.shape == (480, 640, 3) and _red_pixels(big) > 150 * 18
    # a green top shows green, not red
    green = World(_box_apartment(), [PersonSpec(_person("green"), [(4.0, 7.0)], 0.8, 0)],
                  robot_start=(2.0, 7.0, 0.0)).render()
    assert _red_pixels(green) == 0
    g = green.astype(int)
    assert ((g[..., 1] > 1.5 * g[..., 0]) & (g[..., 1] > 1.5 * g[..., 2])).sum() > 150
    assert COLOR_RGB["red"][0] > 0.5


def test_line_of_sight_and_camera_pose():
    w = World(_box_apartment(), [PersonSpec(_person(), [(4.0, 7.0)], 0.8, 0)], robot_start=(2.0, 7.0, 0.0))
    assert not w.line_of_sight((4.0, 2.0, 1.0), (8.0, 2.0, 1.0))    # the inner wall
    assert w.line_of_sight((4.0, 6.0, 1.0), (8.0, 6.0, 1.0))        # past its end
    assert w.line_of_sight((2.5, 7.0, 1.1), (6.0, 7.0, 1.1))        # a person is not an obstacle
    pos, rot = w.camera_pose()
    assert pos == pytest.approx([2.0 + robot_mod.CAMERA_FORWARD, 7.0, robot_mod.CAMERA_HEIGHT], abs=1e-6)
    assert -rot[:, 2] == pytest.approx([1.0, 0.0, 0.0], abs=1e-6)   # looking along +x
    tp = w.torso_points()
    assert tp.shape == (1, 3) and 0.9 < tp[0, 2] < 1.4


def test_generated_world_is_deterministic():
    apt = generate_apartment(9)
    grid = apt.occupancy(0.1, 0.3)
    rng = np.random.default_rng(2)
    starts = [grid.random_free_point(rng) for _ in range(3)]
    goals = [grid.random_free_point(rng) for _ in range(3)]
    people = [PersonSpec(_person(c), grid.shortest_path(s, g).tolist(), 0.7 + 0.1 * i, i)
              for i, (c, s, g) in enumerate(zip(("red", "blue", "yellow"), starts, goals))]
    start = (*grid.random_free_point(rng), 0.3)
    runs = []
    for _ in range(2):
        w = World(apt, people, robot_start=start)
        for k in range(30):
            w.step(0.6, 0.4 * math.sin(k / 5))
        runs.append((w.robot_pose(), w.people_poses(), w.render()))
    assert runs[0][0] == runs[1][0]
    assert np.array_equal(runs[0][1], runs[1][1])
    assert np.array_equal(runs[0][2], runs[1][2])
    assert runs[0][2].std() > 5


def test_a_dropped_world_is_freed_at_once():
    import weakref
    w = World(_box_apartment(), [PersonSpec(_person(), [(1.0, 1.0), (3.0, 1.0)], 0.8, 0)],
              robot_start=(5.0, 5.0, 0.0))
    w.render()
    ref = weakref.ref(w)
    del w                       # no reference cycle: freed (with its GL context) right away
    assert ref() is None


def test_worlds_share_one_gl_context_and_render_what_mujoco_renderer_renders():
    """world/gl.py: every world's renderer draws on the thread's one EGL context; frames, labels and
    depth are mujoco.Renderer's, bit for bit, however the renderers' draws interleave (each binds its
    own framebuffer), and closing one world leaves the others drawing."""
    import mujoco

    from uesf_sim_bridge.world import gl
    if not gl.shares_contexts():
        pytest.skip("MUJOCO_GL is not egl: each renderer keeps its own context")
    worlds = [World(_box_apartment(), [PersonSpec(_person(top), [(4.0, 7.0)], 0.8, 0)], robot_start=(2.0, 7.0, 0.0))
              for top in ("red", "green")]
    refs = []
    for w in worlds:                                   # what each world shows, from renderers of their own
        cam = mujoco.Renderer(w.model, height=128, width=128)
        for flag in CAMERA_FLAGS_OFF:
            cam.scene.flags[flag] = 0
        cam.update_scene(w.data, camera=w._cam, scene_option=w._vopt)
        lab = mujoco.Renderer(w.model, height=128, width=128)
        lab.update_scene(w.data, camera=w._cam, scene_option=w._vopt)
        lab.enable_segmentation_rendering()
        seg = lab.render()
        lab.disable_segmentation_rendering()
        lab.enable_depth_rendering()
        refs.append((cam.render(), np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1),
                     lab.render().astype(np.float32)))
        cam.close()
        lab.close()
    for k in (0, 1, 1, 0, 0, 1):                        # interleaved: frame, labels, the other world's, ...
        frame, (geom, depth) = worlds[k].render(), worlds[k].render_labels()
        np.testing.assert_array_equal(frame, refs[k][0])
        np.testing.assert_array_equal(geom, refs[k][1])
        np.testing.assert_array_equal(depth, refs[k][2])
    renderers = [r for w in worlds for r in w._renderers.values()]
    assert all(isinstance(r, gl.SharedContextRenderer) for r in renderers) and len(renderers) == 4
    assert len({id(r._gl_context) for r in renderers}) == 1
    assert _red_pixels(refs[0][0]) > 150 and _red_pixels(refs[1][0]) == 0 and (refs[0][1] >= 0).any()
    worlds[0].close()
    np.testing.assert_array_equal(worlds[1].render(), refs[1][0])      # the shared context lives on
    third = World(_box_apartment(), [PersonSpec(_person("red"), [(4.0, 7.0)], 0.8, 0)], robot_start=(2.0, 7.0, 0.0))
    np.testing.assert_array_equal(third.render(), refs[0][0])
    np.testing.assert_array_equal(worlds[1].render_labels()[0], refs[1][1])


@pytest.mark.parametrize("step_aside, command", [(True, (0.0, 0.0)), (False, (0.3, 0.2))])
def test_people_forecast_is_exact_and_leaves_the_world_untouched(step_aside, command):
    # Two walkers with pauses and new routes (the world replans when a route ends); the second
    # walks down x = 8 past the robot at (8.6, 3.0).  With people stepping aside the forecast
    # assumes the robot stays where it is: exact for a standing robot; without, for any robot.
    specs = [PersonSpec(_person(), [(1.0, 6.5), (5.0, 6.5)], 0.9, pause_seed=3),
             PersonSpec(_person(top="blue"), [(8.0, 6.0), (8.0, 2.0)], 0.7, pause_seed=11)]
    w = World(_box_apartment(), specs, robot_start=(8.6, 3.0, 0.0), people_step_aside=step_aside)
    w.step(0.0, 0.0)
    before = w.people_poses().copy()
    forecast = w.predict_people(300)
    assert forecast.shape == (300, 2, 2)
    np.testing.assert_array_equal(w.people_poses(), before)   # predicting moved nobody
    actual = []
    for _ in range(300):
        w.step(*command)
        actual.append(w.people_poses()[:, :2].copy())
    np.testing.assert_array_equal(np.array(actual), forecast)
    assert w.people_done.all()                                # the forecast covered new routes
    assert w.predict_people(0).shape == (0, 2, 2)
    with pytest.raises(ValueError, match="steps"):
        w.predict_people(-1)


def test_people_forecast_for_a_moving_robot_is_exact():
    # The robot drives north into a walker coming south down x = 8: the walker steps aside
    # for the robot as it moves.  The forecast given the robot's own track (its positions
    # after each step) matches the world exactly; the standing-robot forecast does not.
    specs = [PersonSpec(_person(), [(8.0, 6.5), (8.0, 1.0)], 0.9, pause_seed=3),
             PersonSpec(_person(top="blue"), [(1.0, 6.5), (5.0, 6.5)], 0.7, pause_seed=11)]
    w = World(_box_apartment(), specs, robot_start=(8.3, 1.5, math.pi / 2))
    w.step(0.0, 0.0)
    fc = w.people_forecast(60)
    standing = fc.positions()
    robot, actual = [], []
    for k in range(60):
        w.step(0.3, 0.15 if k > 30 else 0.0)
        robot.append(w.robot_pose()[:2])
        actual.append(w.people_poses()[:, :2].copy())
    actual = np.array(actual)
    predicted = fc.positions(np.array(robot)[None])
    assert predicted.shape == (1, 60, 2, 2)
    np.testing.assert_allclose(predicted[0], actual, atol=1e-9)
    assert np.abs(standing - actual).max() > 0.1                 # the robot's motion mattered
    route_gap = np.abs(actual[:, 0, 0] - 8.0).max()
    assert route_gap > 0.3                                        # the walker did step aside
    with pytest.raises(ValueError, match="robot_tracks"):
        fc.positions(np.zeros((1, 61, 2)))
    np.testing.assert_array_equal(fc.positions(np.array(robot)[None, :10])[0], actual[:10])


def _pass_a_standing_robot(step_aside: bool, robot_xy=(4.0, 4.0)):
    """A person walks east along y = 4 through where the robot stands: closest centre distance
    and whether they touched."""
    w = World(_box_apartment(inner_wall=False), [PersonSpec(_person(), [(1.0, 4.0), (9.5, 4.0)], 1.0, 5)],
              robot_start=(*robot_xy, 0.0), people_step_aside=step_aside)
    closest, touched, poses = np.inf, False, []
    for _ in range(85):
        w.step(0.0, 0.0)
        p = w.people_poses()[0]
        poses.append(p.copy())
        closest = min(closest, float(np.hypot(p[0] - robot_xy[0], p[1] - robot_xy[1])))
        touched |= 0 in w.person_contacts()
    return closest, touched, np.array(poses), w


def test_people_step_aside_for_the_robot_and_walk_on():
    closest, touched, poses, w = _pass_a_standing_robot(True)
    # passed clear of it: collision is 0.5 m, avatars' geoms touch the base from 0.53-0.64 m,
    # and the expert's planner keeps 0.62 m from anyone
    assert not touched and closest > 0.7
    assert np.all(poses[:, 1] <= 4.0 + 1e-9)       # dead ahead: to the person's right (south)
    assert 4.0 - poses[:, 1].min() <= SIDESTEP_MAX + 1e-9   # at most SIDESTEP_MAX off the route
    after = poses[poses[:, 0] > 8.0]               # walked on and drifted back onto the route
    assert len(after) and np.all(np.abs(after[:, 1] - 4.0) < 0.05)
    assert w.people_moving()[0] or w.people_done[0]
    # the same walk without stepping aside goes through the robot
    closest, touched, _, _ = _pass_a_standing_robot(False)
    assert touched and closest < 0.5


def test_people_step_aside_only_into_free_space():
    # along the south wall the person's right (south) has no room: it never stands where the
    # world's people grid is not free (and, with no room, walks on along its route)
    w = World(_box_apartment(inner_wall=False), [PersonSpec(_person(), [(1.0, 0.4), (9.5, 0.4)], 1.0, 5)],
              robot_start=(4.0, 0.4, 0.0))
    grid = w.occupancy(0.3)
    ys = []
    for _ in range(85):
        w.step(0.0, 0.0)
        x, y, _ = w.people_poses()[0]
        assert grid.is_free(x, y)
        ys.append(y)
    assert min(ys) > 0.4 - SIDESTEP_MAX + 0.2       # the wall stopped the sidestep short


def test_a_walker_whose_offset_runs_into_an_obstacle_squeezes_back_and_never_jumps():
    # Stepped aside 0.75 m, the route now passes an obstacle on that side: the offset shrinks by at
    # most SQUEEZE_SPEED * dt per step (before, it fell to half or none at once: up to 0.8 m in one
    # step, into a robot beside the walker).
    from uesf_sim_bridge.world.people.walker import SQUEEZE_SPEED, sidestep_offsets
    dt, offset = 0.1, np.array([[0.0, -SIDESTEP_MAX]])
    blocked = lambda pts: np.abs(np.asarray(pts)[:, 1] - 4.0) < 0.2   # noqa: E731 - only near the route is free
    sizes = []
    for k in range(12):
        base = np.array([[2.0 + 0.1 * k, 4.0]])
        offset = sidestep_offsets(offset, base + offset, base, np.zeros(1), None, dt, blocked)
        sizes.append(float(np.hypot(*offset[0])))
    steps = -np.diff([SIDESTEP_MAX, *sizes])
    assert np.all(steps <= SQUEEZE_SPEED * dt + 1e-9) and np.all(steps > 0)   # back towards the route, smoothly
    assert sizes[-1] < 0.2                                                      # and onto it


def test_planner_rollouts_with_the_servo_lag_track_the_simulated_base():
    # The follow planner rolls commands out with the base's first-order velocity lag
    # (robot.SERVO_TAU_*): in open floor its positions stay within a few cm of the
    # world's over 1.2 s of swerving at speed; the instant unicycle is further off.
    from uesf_sim_bridge.expert.follow_planner import FollowPlanner
    w = World(_box_apartment(inner_wall=False), [], robot_start=(2.0, 4.0, 0.0))
    lag = FollowPlanner(None, None, None, None, DT, robot_mod.CAMERA_FORWARD,
                        servo_tau=(robot_mod.SERVO_TAU_LINEAR, robot_mod.SERVO_TAU_YAW))
    instant = FollowPlanner(None, None, None, None, DT, robot_mod.CAMERA_FORWARD)
    cmds = np.array([(0.6, 0.0)] * 3 + [(1.2, 1.8)] * 3 + [(1.2, -1.8)] * 3 + [(0.3, 0.5)] * 3)
    for _ in range(3):
        w.step(0.0, 0.0)
    pose, vel = np.array(w.robot_pose()), w.robot_velocity()
    actual = []
    for c in cmds:
        w.step(*c)
        actual.append(w.robot_pose()[:2])
    actual = np.array(actual)
    err_lag = np.linalg.norm(lag._rollout(pose, cmds[None], vel)[0, :, :2] - actual, axis=1)
    err_instant = np.linalg.norm(instant._rollout(pose, cmds[None])[0, :, :2] - actual, axis=1)
    assert err_lag.max() < 0.04
    assert err_instant.max() > 2 * err_lag.max()
