"""Procedural apartments: room counts, reachability, recognisable furniture, colours, determinism."""
import numpy as np
import pytest

from uesf_sim_bridge.world.furniture import FOOTPRINT, PART_BUILDERS, Placer, furniture_parts
from uesf_sim_bridge.world.layout import (
    MAX_ROOMS,
    MIN_ROOMS,
    OPTIONAL_FURNITURE,
    REQUIRED_FURNITURE,
    ROOM_TYPES,
    generate_apartment,
)

SEEDS = range(0, 40)
ROBOT_RADIUS = 0.25


@pytest.fixture(scope="module")
def apartments():
    return [generate_apartment(s) for s in SEEDS]


def test_room_counts_and_types(apartments):
    counts = {len(a.rooms) for a in apartments}
    assert counts <= set(range(MIN_ROOMS, MAX_ROOMS + 1))
    assert len(counts) >= 4                        # the seed varies the size
    kinds = {r.kind for a in apartments for r in a.rooms}
    assert kinds == set(ROOM_TYPES)
    for n in (MIN_ROOMS, MAX_ROOMS):
        assert len(generate_apartment(5, n_rooms=n).rooms) == n
    with pytest.raises(ValueError):
        generate_apartment(0, n_rooms=9)


def test_every_room_reachable_on_the_inflated_grid(apartments):
    for a in apartments:
        g = a.occupancy(0.1, ROBOT_RADIUS)
        start = g.random_free_point(np.random.default_rng(0), a.rooms[a.hub])
        field = g.distance_field(start)
        for room in a.rooms:
            p = g.random_free_point(np.random.default_rng(1), room)
            assert np.isfinite(g.geodesic_distance(start, p)), (a.seed, room.kind)
            assert a.room_at(*p) is room
        # the walls are closed: nothing outside the apartment is reachable
        x0, y0, x1, y1 = a.bounds
        rr, cc = np.nonzero(np.isfinite(field))
        xs, ys = zip(*(g.cell_to_world(r, c) for r, c in zip(rr[::50], cc[::50])))
        assert min(xs) > x0 and max(xs) < x1 and min(ys) > y0 and max(ys) < y1


def test_recognisable_furniture_present(apartments):
    for a in apartments:
        for room in a.rooms:
            kinds = {f.kind for f in a.furniture_in(room)}
            assert set(REQUIRED_FURNITURE[room.kind]) <= kinds, (a.seed, room.kind, kinds)
            for f in a.furniture_in(room):
                x0, y0, x1, y1 = f.footprint
                assert a.room_at(0.5 * (x0 + x1), 0.5 * (y0 + y1)) is room
        # furniture is in the occupancy grid, walls too
        g = a.occupancy(0.1, 0.0)
        for f in a.furniture:
            if f.solid:
                x0, y0, x1, y1 = f.footprint
                assert not g.is_free(0.5 * (x0 + x1), 0.5 * (y0 + y1))
        for w in a.walls:
            x0, y0, x1, y1 = w.rect
            assert not g.is_free(0.5 * (x0 + x1), 0.5 * (y0 + y1))


def test_every_furniture_kind_has_a_footprint_and_a_builder():
    placeable = {k for kinds in (*REQUIRED_FURNITURE.values(), *OPTIONAL_FURNITURE.values()) for k in kinds}
    assert placeable <= FOOTPRINT.keys() == PART_BUILDERS.keys()
    rng = np.random.default_rng(0)
    for kind, (w, d, h) in FOOTPRINT.items():
        parts = furniture_parts(kind, Placer((0.0, 0.0), 0.0), w, d, h, rng)
        assert parts and all(p.shape in ("box", "cylinder", "sphere") and p.pos[2] > 0 for p in parts), kind
    with pytest.raises(ValueError, match="no parts defined"):
        furniture_parts("piano", Placer((0.0, 0.0), 0.0), 1.0, 1.0, 1.0, rng)


def test_doors_are_passable_gaps(apartments):
    for a in apartments[:10]:
        g = a.occupancy(0.1, 0.0)
        assert len(a.doors) >= len(a.rooms) - 1
        for d in a.doors:
            assert 0.85 <= d.width <= 1.05
            assert g.is_free(d.x, d.y)


def test_colours_differ_across_scenes_of_the_same_room_type(apartments):
    floors = {}
    for a in apartments:
        for r in a.rooms:
            floors.setdefault(r.kind, []).append(r.floor.rgb1)
    for kind, cols in floors.items():
        assert len(set(cols)) == len(cols) >= 2, kind
        spread = np.ptp(np.array(cols), axis=0).max()
        assert spread > 0.3, kind                     # not one colour per room type
    assert len({a.wall_rgb for a in apartments}) == len(apartments)
    assert len({r.floor.texture for a in apartments for r in a.rooms}) == 3


def test_deterministic():
    a, b = generate_apartment(11), generate_apartment(11)
    assert [(r.kind, r.rect, r.floor) for r in a.rooms] == [(r.kind, r.rect, r.floor) for r in b.rooms]
    assert [f.footprint for f in a.furniture] == [f.footprint for f in b.furniture]
    c = generate_apartment(12)
    assert [r.rect for r in a.rooms] != [r.rect for r in c.rooms]


def test_draw_apartment_png_and_topdown_overlays(tmp_path):
    from uesf_sim_bridge.cli.draw_apartment import main
    from uesf_sim_bridge.viz.draw import TARGET_RGB, draw_topdown
    out = tmp_path / "apt.png"
    assert main(["--seed", "3", "--out", str(out), "--size", "400"]) == 0
    import cv2
    img = cv2.imread(str(out))
    assert img is not None and max(img.shape[:2]) >= 390
    apt = generate_apartment(3)
    plain = draw_topdown(apt, size=300)
    x, y = apt.rooms[0].center
    over = draw_topdown(apt, robot_path=[(x - 1, y), (x, y)], people_xy=[(x + 1, y, 0.0)], target_index=0,
                        phase="seek", size=300)
    assert plain.shape == over.shape and plain.dtype == np.uint8
    red = (over[..., 0] == TARGET_RGB[0]) & (over[..., 1] == TARGET_RGB[1]) & (over[..., 2] == TARGET_RGB[2])
    assert red.sum() > 20 and not ((plain[..., 0] == TARGET_RGB[0]) & (plain[..., 1] == TARGET_RGB[1])
                                   & (plain[..., 2] == TARGET_RGB[2])).any()


def test_draw_apartment_command_draws_an_episode(tmp_path, capsys):
    from uesf_sim_bridge.cli.draw_apartment import main
    out = tmp_path / "ep.png"
    assert main(["--episode", "test/single/0", "--out", str(out), "--size", "300"]) == 0
    assert out.stat().st_size > 1000
    assert main(["--episode", "nonsense", "--out", str(tmp_path / "x.png")]) == 2
    assert "SPLIT/SETTING/INDEX" in capsys.readouterr().err
