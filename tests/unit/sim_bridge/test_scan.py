"""The simulated 2-D lidar: real MuJoCo ray casts in real worlds (a box room, a
generated apartment), against walls, furniture and people; never the robot."""
import math

import numpy as np
import pytest

from helpers import WALL_T, box_room
from uesf_sim_bridge.task.episodes import build_world, generate_episode
from uesf_sim_bridge.world.layout import Furniture, Part
from uesf_sim_bridge.world.people import PersonAttributes
from uesf_sim_bridge.world.scan import LaserScanConfig, LaserScanner
from uesf_sim_bridge.world.world import PersonSpec, World

pytestmark = pytest.mark.sim
T = WALL_T   # wall thickness of box_room
AHEAD, LEFT, BEHIND = 360, 540, 0     # beam indices of the default 720-beam fan


def _standing_person(x, y) -> PersonSpec:
    attrs = PersonAttributes(gender="man", body_size="average", skin_tone="medium", hair_color="black",
                             hair_style="short", top_type="hoodie", top_color="red",
                             bottom_type="jeans", bottom_color="blue", hat=None, glasses=False,
                             backpack=False)
    return PersonSpec(attrs, [(x, y)], 0.8, pause_seed=1)


def test_default_fan_is_the_issues_lidar():
    cfg = LaserScanConfig()
    assert cfg.num_beams == 720
    assert cfg.angle_increment == pytest.approx(math.radians(0.5))
    assert cfg.angle_min == pytest.approx(-math.pi)
    assert cfg.angle_max == pytest.approx(math.pi - math.radians(0.5))
    assert (cfg.range_min, cfg.range_max) == (0.05, 12.0)
    assert cfg.angles()[AHEAD] == pytest.approx(0.0)
    assert cfg.angles()[LEFT] == pytest.approx(math.pi / 2)


def test_walls_at_their_distance_in_every_direction_and_the_robot_is_not_seen():
    w = World(box_room(), [], robot_start=(3.0, 2.0, 0.0))
    r = LaserScanner(w).scan()
    assert r.dtype == np.float32 and r.shape == (720,)
    assert r[AHEAD] == pytest.approx(10 - T / 2 - 3.0, abs=1e-3)      # east wall
    assert r[LEFT] == pytest.approx(8 - T / 2 - 2.0, abs=1e-3)        # north wall
    assert r[BEHIND] == pytest.approx(3.0 - T / 2, abs=1e-3)          # west wall
    # the scanner sits inside the 0.25 m base: no beam stops on the robot's own body
    assert np.all(np.isfinite(r)) and r.min() > 1.0


def test_the_fan_turns_with_the_robot():
    w = World(box_room(), [], robot_start=(3.0, 2.0, math.pi / 2))     # facing north
    r = LaserScanner(w).scan()
    assert r[AHEAD] == pytest.approx(8 - T / 2 - 2.0, abs=1e-3)
    assert r[LEFT] == pytest.approx(3.0 - T / 2, abs=1e-3)            # west is now on the left


def test_a_person_and_furniture_block_the_beams():
    sofa = Furniture("sofa", 0, (6.0, 3.0, 7.0, 5.0), 0.8,
                     [Part("box", (6.5, 4.0, 0.4), (0.5, 1.0, 0.4), (0.3, 0.3, 0.6, 1.0))])
    w = World(box_room([sofa]), [_standing_person(3.0, 6.0)], robot_start=(3.0, 4.0, 0.0))
    r = LaserScanner(w).scan()
    assert r[AHEAD] == pytest.approx(6.0 - 3.0, abs=1e-3)             # the sofa's face, not the wall
    # the person's legs 2 m to the left: closer than the wall at 3.95 m, a little
    # nearer than the root (legs have a radius and stand apart)
    left = r[LEFT - 10:LEFT + 11]
    assert 1.7 < left.min() < 2.0
    w_empty = World(box_room([sofa]), [], robot_start=(3.0, 4.0, 0.0))
    assert LaserScanner(w_empty).scan()[LEFT] == pytest.approx(8 - T / 2 - 4.0, abs=1e-3)


def test_nothing_in_range_is_inf_and_a_nearer_limit_is_respected():
    w = World(box_room(), [], robot_start=(3.0, 2.0, 0.0))
    r = LaserScanner(w, LaserScanConfig(range_max=4.0)).scan()
    assert np.isposinf(r[AHEAD])                      # the east wall is 6.95 m away
    assert r[BEHIND] == pytest.approx(2.95, abs=1e-3)


def test_noise_and_dropouts_are_seeded():
    w = World(box_room(), [], robot_start=(3.0, 2.0, 0.0))
    exact = LaserScanner(w).scan()
    cfg = LaserScanConfig(range_noise_std=0.02, dropout_prob=0.1, seed=7)
    a, b = LaserScanner(w, cfg).scan(), LaserScanner(w, cfg).scan()
    np.testing.assert_array_equal(a, b)                # same seed, same scan
    c = LaserScanner(w, LaserScanConfig(range_noise_std=0.02, dropout_prob=0.1, seed=8)).scan()
    assert not np.array_equal(np.nan_to_num(a), np.nan_to_num(c))
    dropped = np.isnan(a)
    assert 0.05 < dropped.mean() < 0.15
    err = (a - exact)[~dropped]
    assert 0.015 < err.std() < 0.025 and abs(err.mean()) < 0.005


def test_a_generated_apartment_scan_sees_walls_and_furniture():
    spec = generate_episode("test", "multi", 0)
    w = build_world(spec)
    scanner = LaserScanner(w)
    r = scanner.scan()
    assert np.all(np.isfinite(r)) and r.min() > 0.25   # indoors every beam hits something
    hit = scanner.hit_geoms()
    names = {w.model.geom(int(g)).name for g in hit[hit >= 0]}
    assert any(n.startswith("apartment/wall") for n in names)
    assert any(n.endswith("_collider") for n in names)          # furniture
    assert not any(n.startswith("robot/") for n in names)


@pytest.mark.parametrize("kwargs, words", [
    (dict(range_min=0.0), "range_min"),
    (dict(range_min=5.0, range_max=4.0), "range_min < range_max"),
    (dict(angle_increment_deg=0.0), "angle_increment_deg"),
    (dict(angle_span_deg=400.0), "angle_span_deg"),
    (dict(dropout_prob=1.0), "dropout_prob"),
    (dict(range_noise_std=-0.1), "range_noise_std"),
    (dict(mount_height=0.0), "mount_height"),
    (dict(seed=-1), "seed"),
    (dict(range_max=float("nan")), "finite"),
])
def test_bad_config_says_what_to_fix(kwargs, words):
    with pytest.raises(ValueError, match=words):
        LaserScanConfig(**kwargs)
