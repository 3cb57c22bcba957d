"""OccupancyGrid: geodesics against a heapq Dijkstra, known small cases, paths, visibility."""
import math

import numpy as np
import pytest

from uesf_sim_bridge.world.grid import OccupancyGrid


def _wall_grid():
    # 4 m x 3 m at 0.1 m, a wall at x = 2.0 with one gap at y in [2.5, 2.8)
    free = np.ones((30, 40), bool)
    free[:, 20] = False
    free[25:28, 20] = True
    return OccupancyGrid(free, (0.0, 0.0), 0.1)


def test_distance_field_equals_dijkstra_on_random_grids():
    rng = np.random.default_rng(1)
    for _ in range(8):
        g = OccupancyGrid(rng.random((25, 33)) > 0.3, (-1.0, 2.0), 0.2)
        goal = g.random_free_point(rng)
        a, b = g.distance_field(goal), g.dijkstra_field(goal)
        assert np.array_equal(np.isinf(a), np.isinf(b))
        m = np.isfinite(a)
        assert np.allclose(a[m], b[m], atol=1e-6)


def test_known_small_cases():
    g = OccupancyGrid(np.ones((5, 5), bool), (0.0, 0.0), 1.0)
    f = g.distance_field((0.5, 0.5))
    assert f[0, 4] == pytest.approx(4.0)             # straight along a row
    assert f[4, 4] == pytest.approx(4 * math.sqrt(2))  # diagonal
    assert f[2, 4] == pytest.approx(2 * math.sqrt(2) + 2)
    # no squeezing diagonally between two blocked cells
    free = np.ones((2, 2), bool)
    free[0, 1] = free[1, 0] = False
    g2 = OccupancyGrid(free, (0.0, 0.0), 1.0)
    assert math.isinf(g2.distance_field((0.5, 0.5))[1, 1])


def test_geodesic_goes_through_the_door_and_is_not_shorter_than_euclid():
    g = _wall_grid()
    a, b = (1.0, 0.5), (3.0, 0.5)
    d = g.geodesic_distance(a, b)
    direct = math.dist(a, b)
    via_gap = math.dist(a, (2.05, 2.65)) + math.dist((2.05, 2.65), b)
    assert d >= direct
    assert d == pytest.approx(via_gap, rel=0.05)
    path = g.shortest_path(a, b)
    assert np.allclose(path[0], a) and np.allclose(path[-1], b)
    assert all(g.line_of_sight(p, q) for p, q in zip(path[:-1], path[1:]))
    # visible pair: exactly the straight line
    assert g.geodesic_distance((0.5, 0.5), (1.5, 2.5)) == pytest.approx(math.dist((0.5, 0.5), (1.5, 2.5)))


def test_unreachable_and_blocked_queries():
    free = np.ones((10, 10), bool)
    free[:, 5] = False
    g = OccupancyGrid(free, (0.0, 0.0), 0.1)
    assert math.isinf(g.geodesic_distance((0.2, 0.5), (0.8, 0.5)))
    assert g.shortest_path((0.2, 0.5), (0.8, 0.5)).shape == (0, 2)
    assert not g.is_free(0.55, 0.5) and g.is_free(0.2, 0.5) and not g.is_free(-1.0, 0.5)


def test_line_of_sight_and_random_points():
    g = _wall_grid()
    assert g.line_of_sight((1.0, 1.0), (1.9, 1.5))
    assert not g.line_of_sight((1.0, 1.0), (3.0, 1.0))
    rng = np.random.default_rng(0)
    for _ in range(50):
        x, y = g.random_free_point(rng, room=(2.1, 0.0, 4.0, 3.0))
        assert g.is_free(x, y) and x > 2.1
    with pytest.raises(ValueError):
        g.random_free_point(rng, room=(2.0, 0.0, 2.05, 0.5))
    with pytest.raises(ValueError):
        OccupancyGrid(np.ones((3, 3), bool), (0, 0), 0.0)


def test_world_cell_round_trip():
    g = OccupancyGrid(np.ones((7, 9), bool), (-0.35, 1.2), 0.05)
    for r, c in [(0, 0), (3, 5), (6, 8)]:
        assert g.world_to_cell(*g.cell_to_world(r, c)) == (r, c)


def test_astar_paths_are_optimal_and_no_path_depends_on_the_cache():
    rng = np.random.default_rng(4)
    free = rng.random((30, 40)) > 0.25
    g = OccupancyGrid(free, (0.0, 0.0), 0.1)
    for _ in range(15):
        a, b = g.random_free_point(rng), g.random_free_point(rng)
        field = g.dijkstra_field(b)
        ca = g.nearest_free_cell(*a)
        path = g.shortest_path(a, b, method="astar")
        if not np.isfinite(field[ca]):
            assert path.shape == (0, 2) and g.shortest_path(a, b).shape == (0, 2)
            continue
        # the raw A* cell path has the optimal graph length
        cells = g._astar(ca, g.nearest_free_cell(*b))
        steps = np.diff(np.array(cells), axis=0)
        length = np.where(np.abs(steps).sum(axis=1) == 2, math.sqrt(2), 1.0).sum() * g.resolution
        assert length == pytest.approx(field[ca], abs=1e-9)
        # smoothing only shortens it, and the answer does not depend on cached fields
        assert g.geodesic_distance(a, b, method="astar") <= field[ca] + 0.2
        assert g.geodesic_distance(a, b) <= field[ca] + 0.2
        fresh = OccupancyGrid(free, (0.0, 0.0), 0.1)
        assert np.array_equal(fresh.shortest_path(a, b), g.shortest_path(a, b))   # cached field
        assert np.array_equal(g.shortest_path(a, b, method="astar"), path)
    with pytest.raises(ValueError, match="method"):
        g.shortest_path((0.5, 0.5), (1.0, 1.0), method="bfs")


def test_free_at_is_is_free_for_many_points():
    rng = np.random.default_rng(4)
    g = OccupancyGrid(rng.random((30, 40)) > 0.3, (-1.0, 2.0), 0.1)
    pts = np.column_stack([rng.uniform(-1.5, 3.5, 500), rng.uniform(1.5, 5.5, 500)])   # some outside
    flags = g.free_at(pts.reshape(25, 20, 2))
    assert flags.shape == (25, 20)
    assert flags.ravel().tolist() == [g.is_free(x, y) for x, y in pts]
