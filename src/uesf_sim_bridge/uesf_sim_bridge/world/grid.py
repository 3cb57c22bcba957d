"""2-D occupancy grid with 8-connected geodesic distances (plain numpy, no scipy).

Cells are indexed (row, col) = (iy, ix); cell (0, 0) covers
[origin_x, origin_x + res) x [origin_y, origin_y + res).  ``free[iy, ix]`` is True
where a disc of the inflation radius fits (see ``Apartment.occupancy``).

Distances: shortest paths in the 8-connected cell graph (step cost 1 cell
orthogonally, sqrt(2) diagonally; a diagonal step may not squeeze between two
blocked orthogonal neighbours).  ``distance_field`` computes the exact graph
distances to one goal with vectorised *line sweeps* (``_Sweeper``): each pass
relaxes every straight run of free cells of one of the four line families
(rows, columns, both diagonals) in both senses at once, using a segmented
running minimum, and passes repeat until nothing changes.  An optimal path with
k straight pieces is found after at most k rounds, so an apartment needs 5-8
rounds (~10-20 ms on a 140 x 100 grid, 2-4x faster than a heapq Dijkstra).
``dijkstra_field`` is the plain heapq reference that the tests compare against.
``shortest_path(..., method='astar')`` answers one query with A* instead (a few
milliseconds for typical apartment queries) when the goal changes every call.
"""
from __future__ import annotations

import heapq
import math
from collections import OrderedDict

import numpy as np

SQRT2 = math.sqrt(2.0)
# Stand-in for "unreachable" inside the sweeps (in cells); any real distance is far below.
_INF_CELLS = 1.0e5
# Offset that keeps the segmented running minimum from leaking across blocked cells:
# larger than any (distance - step * index) spread inside one line, small enough that
# float64 keeps sub-millimetre precision with thousands of segments per line.
_SEGMENT_OFFSET = 4.0e5
# A round that improves no cell by more than this (cells) ends the sweeps (float round-off
# of the offsets is ~1e-9 cells).
_CONVERGED_CELLS = 1.0e-6
# Distance fields kept per grid (goal cells); the expert re-queries a few goals per step.
_FIELD_CACHE_SIZE = 16
# How far (metres) a query point off the free space is moved to the nearest free cell.
SNAP_RADIUS_M = 0.6
# The eight neighbours (d_row, d_col, cost in cells).
_NEIGHBOURS = tuple((dr, dc, SQRT2 if dr and dc else 1.0)
                    for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc)


def _edges_into(free: np.ndarray, dr: int, dc: int) -> np.ndarray:
    """(H, W) bool: the step from (r - dr, c - dc) into (r, c) is allowed (both free; a
    diagonal step also needs one of the two orthogonal cells it passes free)."""
    h, w = free.shape
    pad = np.zeros((h + 2, w + 2), dtype=bool)
    pad[1:-1, 1:-1] = free

    def at(oy, ox):   # free[r + oy, c + ox], False outside the grid
        return pad[1 + oy:1 + oy + h, 1 + ox:1 + ox + w]

    e = free & at(-dr, -dc)
    if dr and dc:
        e &= at(0, -dc) | at(-dr, 0)
    return e


class _Sweeper:
    """Exact 8-connected distance transform by repeated straight-line sweeps.

    The distances live in a padded buffer P of shape (H, W + 2H) with the grid at
    columns [H, H + W).  Each of the four line families (rows, columns, diagonals,
    anti-diagonals) is a strided *view* of P whose lines run along axis 1, so a
    sweep is a handful of whole-array numpy calls (no gather/scatter).  Along a
    line, ``d[k] = min_{k' <= k, same free run} d[k'] + step * (k - k')`` is a
    running minimum of ``d - step * k`` with a large offset per run (segment) so
    that nothing crosses a blocked cell; the same runs backwards.
    """

    def __init__(self, free: np.ndarray):
        h, w = free.shape
        self.h, self.w = h, w
        self.buf = np.full((h, w + 2 * h), _INF_CELLS)
        self.grid = self.buf[:, h:h + w]                      # (H, W) view of the grid cells
        self.families = []
        for dr, dc, step in ((0, 1, 1.0), (1, 0, 1.0), (1, 1, SQRT2), (1, -1, SQRT2)):
            ebuf = np.zeros(self.buf.shape, dtype=bool)
            ebuf[:, h:h + w] = _edges_into(free, dr, dc)
            # lines run along axis 1 for rows, along axis 0 (rows of the view) otherwise, so
            # every running minimum walks contiguous memory
            axis = 1 if dr == 0 else 0
            edge = self._view(ebuf, dr, dc)                   # edge k-1 -> k along `axis`
            n = edge.shape[axis]
            shape = [1, 1]
            shape[axis] = n
            k = (np.arange(n, dtype=np.float64) * step).reshape(shape)
            rev_src = np.flip(edge, axis)
            rev = np.zeros_like(edge)
            if axis == 1:
                rev[:, 1:] = rev_src[:, :-1]
            else:
                rev[1:] = rev_src[:-1]
            a_f = k + np.cumsum(~edge, axis=axis) * _SEGMENT_OFFSET   # ramp + run offset, forward
            a_b = k + np.cumsum(~rev, axis=axis) * _SEGMENT_OFFSET    # same, reversed order
            self.families.append((dr, dc, axis, a_f, a_b))

    def _view(self, arr: np.ndarray, dr: int, dc: int) -> np.ndarray:
        """The family (dr, dc) of ``arr`` (shaped like the buffer); lines run along axis 1
        for rows and along axis 0 for the others."""
        h, w = self.h, self.w
        s0, s1 = arr.strides
        if dr == 0:
            return arr[:, h:h + w]
        if dc == 0:
            return arr[:, h:h + w]
        if dc == 1:     # V[i, j] = arr[i, j + i]: column j of V is a diagonal
            return np.lib.stride_tricks.as_strided(arr, shape=(h, w + h), strides=(s0 + s1, s1))
        # V[i, j] = arr[i, h + j - i]: column j of V is an anti-diagonal
        return np.lib.stride_tricks.as_strided(arr[:, h:], shape=(h, w + h), strides=(s0 - s1, s1))

    def field(self, goal: tuple[int, int]) -> np.ndarray:
        """(H, W) distances in cells to ``goal`` (row, col); >= _INF_CELLS / 2 = unreachable."""
        self.buf.fill(_INF_CELLS)
        self.grid[goal] = 0.0
        views = [(self._view(self.buf, dr, dc), axis, a_f, a_b) for dr, dc, axis, a_f, a_b in self.families]
        while True:
            before = self.grid.copy()
            for g, axis, a_f, a_b in views:
                f = np.minimum.accumulate(g - a_f, axis=axis)
                f += a_f
                b = np.minimum.accumulate(np.flip(g, axis) - a_b, axis=axis)
                b += a_b
                np.minimum(f, np.flip(b, axis), out=f)
                np.minimum(g, f, out=g)
            if not np.any(before - self.grid > _CONVERGED_CELLS):
                return self.grid.copy()


class OccupancyGrid:
    """Free-space mask on a regular grid, with world <-> cell conversion and geodesics."""

    def __init__(self, free: np.ndarray, origin: tuple[float, float], resolution: float):
        free = np.asarray(free, dtype=bool)
        if free.ndim != 2 or free.size == 0:
            raise ValueError(f"free must be a non-empty 2-D bool array, got shape {free.shape}")
        if not resolution > 0:
            raise ValueError(f"resolution must be > 0 metres, got {resolution}")
        self.free = free                                # (H, W) bool
        self.origin = (float(origin[0]), float(origin[1]))
        self.resolution = float(resolution)
        self.shape = free.shape
        self._sweeper: _Sweeper | None = None
        self._labels: np.ndarray | None = None      # (H, W) int32 4-connected free regions
        self._free_list: list[bool] | None = None   # free.ravel() as a list (fast indexing)
        self._cache: OrderedDict[tuple[int, int], np.ndarray] = OrderedDict()

    # ----------------------------------------------------------------- coordinates
    def world_to_cell(self, x: float, y: float) -> tuple[int, int]:
        """(row, col) of the cell holding (x, y); may lie outside the grid."""
        return (int(math.floor((y - self.origin[1]) / self.resolution)),
                int(math.floor((x - self.origin[0]) / self.resolution)))

    def cell_to_world(self, row: int, col: int) -> tuple[float, float]:
        """Centre of cell (row, col) in metres."""
        return (self.origin[0] + (col + 0.5) * self.resolution,
                self.origin[1] + (row + 0.5) * self.resolution)

    def in_bounds(self, row: int, col: int) -> bool:
        return 0 <= row < self.shape[0] and 0 <= col < self.shape[1]

    def is_free(self, x: float, y: float) -> bool:
        r, c = self.world_to_cell(x, y)
        return self.in_bounds(r, c) and bool(self.free[r, c])

    def free_at(self, xy) -> np.ndarray:
        """Vectorised is_free: (...) bool for points xy (..., 2); outside the grid is blocked."""
        xy = np.asarray(xy, dtype=np.float64)
        rows = np.floor((xy[..., 1] - self.origin[1]) / self.resolution).astype(np.int64)
        cols = np.floor((xy[..., 0] - self.origin[0]) / self.resolution).astype(np.int64)
        inside = (rows >= 0) & (cols >= 0) & (rows < self.shape[0]) & (cols < self.shape[1])
        out = np.zeros(rows.shape, dtype=bool)
        out[inside] = self.free[rows[inside], cols[inside]]
        return out

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1) of the whole grid in metres."""
        h, w = self.shape
        return (self.origin[0], self.origin[1],
                self.origin[0] + w * self.resolution, self.origin[1] + h * self.resolution)

    def nearest_free_cell(self, x: float, y: float, radius: float = SNAP_RADIUS_M):
        """The free cell nearest to (x, y) within ``radius`` metres, or None."""
        r0, c0 = self.world_to_cell(x, y)
        if self.in_bounds(r0, c0) and self.free[r0, c0]:
            return r0, c0
        n = int(math.ceil(radius / self.resolution))
        rs = slice(max(r0 - n, 0), max(min(r0 + n + 1, self.shape[0]), 0))
        cs = slice(max(c0 - n, 0), max(min(c0 + n + 1, self.shape[1]), 0))
        sub = self.free[rs, cs]
        if not sub.any():
            return None
        rr, cc = np.nonzero(sub)
        rr = rr + rs.start
        cc = cc + cs.start
        cx = self.origin[0] + (cc + 0.5) * self.resolution
        cy = self.origin[1] + (rr + 0.5) * self.resolution
        d2 = (cx - x) ** 2 + (cy - y) ** 2
        k = int(np.argmin(d2))
        if d2[k] > (radius + self.resolution) ** 2:
            return None
        return int(rr[k]), int(cc[k])

    # ----------------------------------------------------------------- distances
    def distance_field(self, goal_xy) -> np.ndarray:
        """(H, W) float64 geodesic distance in metres from every cell to the goal's cell.

        inf where unreachable (and everywhere if the goal has no free cell within
        SNAP_RADIUS_M).  Cached by goal cell; do not modify the returned array.
        """
        cell = self.nearest_free_cell(float(goal_xy[0]), float(goal_xy[1]))
        if cell is None:
            return np.full(self.shape, np.inf)
        hit = self._cache.get(cell)
        if hit is not None:
            self._cache.move_to_end(cell)
            return hit
        if self._sweeper is None:
            self._sweeper = _Sweeper(self.free)
        cells = self._sweeper.field(cell)
        field = cells * self.resolution
        field[cells >= _INF_CELLS * 0.5] = np.inf
        field.setflags(write=False)
        self._cache[cell] = field
        if len(self._cache) > _FIELD_CACHE_SIZE:
            self._cache.popitem(last=False)
        return field

    def dijkstra_field(self, goal_xy) -> np.ndarray:
        """Reference implementation of ``distance_field`` (heapq Dijkstra; slow, for tests)."""
        h, w = self.shape
        out = np.full(self.shape, np.inf)
        cell = self.nearest_free_cell(float(goal_xy[0]), float(goal_xy[1]))
        if cell is None:
            return out
        out[cell] = 0.0
        heap = [(0.0, cell)]
        while heap:
            d, (r, c) = heapq.heappop(heap)
            if d > out[r, c]:
                continue
            for dr, dc, cost in _NEIGHBOURS:
                nr, nc = r + dr, c + dc
                if not (0 <= nr < h and 0 <= nc < w) or not self.free[nr, nc]:
                    continue
                if dr and dc and not (self.free[r + dr, c] or self.free[r, c + dc]):
                    continue
                nd = d + cost * self.resolution
                if nd < out[nr, nc] - 1e-12:
                    out[nr, nc] = nd
                    heapq.heappush(heap, (nd, (nr, nc)))
        return out

    def _component(self, cell) -> int:
        """Label of the free region holding ``cell``.  Reachability under the no-squeeze
        rule is exactly 4-connectivity (an allowed diagonal step passes a free orthogonal
        cell), so one cv2 labelling per grid answers "is b reachable from a" at once."""
        if self._labels is None:
            import cv2
            _, self._labels = cv2.connectedComponents(self.free.astype(np.uint8), connectivity=4)
        return int(self._labels[cell])

    def _astar(self, ca, cb) -> list[tuple[int, int]]:
        """Cells of one shortest 8-connected path ca -> cb (both free, connected)."""
        h, w = self.shape
        if self._free_list is None:
            self._free_list = self.free.ravel().tolist()
        free = self._free_list
        start, goal = ca[0] * w + ca[1], cb[0] * w + cb[1]
        gr, gc = cb
        k = SQRT2 - 2.0

        def octile(i):     # consistent heuristic: exact distance on an empty grid
            r, c = divmod(i, w)
            dr, dc = abs(r - gr), abs(c - gc)
            return dr + dc + k * (dr if dr < dc else dc)

        g = {start: 0.0}
        parent = {start: -1}
        heap = [(octile(start), 0.0, start)]
        closed = set()
        push, pop = heapq.heappush, heapq.heappop
        while heap:
            _, gi, i = pop(heap)
            if i == goal:
                break
            if i in closed:
                continue
            closed.add(i)
            r, c = divmod(i, w)
            for dr, dc, cost in _NEIGHBOURS:
                nr, nc = r + dr, c + dc
                if nr < 0 or nc < 0 or nr >= h or nc >= w:
                    continue
                j = nr * w + nc
                if not free[j] or (dr and dc and not (free[nr * w + c] or free[r * w + nc])):
                    continue
                ng = gi + cost
                if ng < g.get(j, math.inf):
                    g[j] = ng
                    parent[j] = i
                    push(heap, (ng + octile(j), ng, j))
        cells = []
        i = goal
        while i != -1:
            cells.append(divmod(i, w))
            i = parent[i]
        return cells[::-1]

    def _descend(self, ca, cb) -> list[tuple[int, int]]:
        """Cells from ca down the distance field of cb to cb (the default path method)."""
        field = self.distance_field(self.cell_to_world(*cb))
        cells = [ca]
        r, c = ca
        h, w = self.shape
        while (r, c) != cb:
            best, best_rc = field[r, c] - 1e-9, None
            for dr, dc, _cost in _NEIGHBOURS:
                nr, nc = r + dr, c + dc
                if not (0 <= nr < h and 0 <= nc < w) or not self.free[nr, nc]:
                    continue
                if dr and dc and not (self.free[r + dr, c] or self.free[r, c + dc]):
                    continue
                val = field[nr, nc]
                if val < best:
                    best, best_rc = val, (nr, nc)
            if best_rc is None:       # cannot happen on an exact field; be safe
                break
            r, c = best_rc
            cells.append((r, c))
        return cells

    def shortest_path(self, a_xy, b_xy, method: str = "field") -> np.ndarray:
        """(N, 2) world waypoints from a to b (first = a, last = b), smoothed by
        line-of-sight shortcuts; empty (0, 2) if either end has no free cell nearby
        or b is unreachable from a (answered at once from the region labels).

        method='field' (default): descend b's distance field (cached per goal cell; the
        answer is the same cached or not).  method='astar': A* with the octile
        heuristic, a few ms per query instead of a 12-25 ms field when the goal moves
        every call; the same optimal cell-path length, but ties between equally short
        cell paths may break differently, so the smoothed path can differ slightly."""
        if method not in ("field", "astar"):
            raise ValueError(f"shortest_path method must be 'field' or 'astar', got {method!r}")
        a = (float(a_xy[0]), float(a_xy[1]))
        b = (float(b_xy[0]), float(b_xy[1]))
        ca = self.nearest_free_cell(*a)
        cb = self.nearest_free_cell(*b)
        if ca is None or cb is None or self._component(ca) != self._component(cb):
            return np.zeros((0, 2))
        cells = self._astar(ca, cb) if method == "astar" else self._descend(ca, cb)
        pts = np.array([self.cell_to_world(r, c) for r, c in cells])
        pts[0] = a if self.is_free(*a) else pts[0]
        pts = np.vstack([pts, [b]]) if self.is_free(*b) else pts
        return self._smooth(pts)

    def _smooth(self, pts: np.ndarray) -> np.ndarray:
        """Greedy string pulling: keep a waypoint only where the straight line breaks."""
        if len(pts) <= 2:
            return pts
        out = [pts[0]]
        anchor = 0
        j = 1
        while j < len(pts) - 1:
            if self.line_of_sight(pts[anchor], pts[j + 1]):
                j += 1
                continue
            out.append(pts[j])
            anchor = j
            j += 1
        out.append(pts[-1])
        return np.array(out)

    def geodesic_distance(self, a_xy, b_xy, method: str = "field") -> float:
        """Length (m) of the smoothed shortest free-space path from a to b; inf if unreachable.

        Equals the straight-line distance when a sees b; never shorter than it.
        ``method`` as in ``shortest_path``."""
        path = self.shortest_path(a_xy, b_xy, method)
        if len(path) == 0:
            return math.inf
        length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
        # End points snapped onto free cells: add the snap offsets so the bound holds.
        length += math.dist(path[0], (a_xy[0], a_xy[1])) + math.dist(path[-1], (b_xy[0], b_xy[1]))
        return max(length, math.dist((a_xy[0], a_xy[1]), (b_xy[0], b_xy[1])))

    # ----------------------------------------------------------------- sampling / visibility
    def random_free_point(self, rng: np.random.Generator, room=None) -> tuple[float, float]:
        """A uniformly random free point (cell centre + jitter inside the cell).

        ``room``: a Room (uses ``room.rect``) or an (x0, y0, x1, y1) rectangle to sample in.
        Raises ValueError if there is no free cell there."""
        mask = self.free
        if room is not None:
            x0, y0, x1, y1 = getattr(room, "rect", room)
            h, w = self.shape
            cx = self.origin[0] + (np.arange(w) + 0.5) * self.resolution
            cy = self.origin[1] + (np.arange(h) + 0.5) * self.resolution
            inside = ((cy[:, None] > y0) & (cy[:, None] < y1) & (cx[None, :] > x0) & (cx[None, :] < x1))
            mask = mask & inside
        rr, cc = np.nonzero(mask)
        if len(rr) == 0:
            raise ValueError(f"no free cell in {'the grid' if room is None else room}: "
                             "use a smaller inflation radius or another room")
        k = int(rng.integers(len(rr)))
        x, y = self.cell_to_world(int(rr[k]), int(cc[k]))
        jitter = (rng.random(2) - 0.5) * 0.5 * self.resolution
        return (x + float(jitter[0]), y + float(jitter[1]))

    def line_of_sight(self, a_xy, b_xy) -> bool:
        """True if every grid sample on the segment a-b (every res/2) is free."""
        ax, ay = float(a_xy[0]), float(a_xy[1])
        bx, by = float(b_xy[0]), float(b_xy[1])
        n = max(int(math.ceil(math.hypot(bx - ax, by - ay) / (0.5 * self.resolution))), 1)
        t = np.linspace(0.0, 1.0, n + 1)
        xs = ax + (bx - ax) * t
        ys = ay + (by - ay) * t
        cols = np.floor((xs - self.origin[0]) / self.resolution).astype(np.int64)
        rows = np.floor((ys - self.origin[1]) / self.resolution).astype(np.int64)
        h, w = self.shape
        if rows.min() < 0 or cols.min() < 0 or rows.max() >= h or cols.max() >= w:
            return False
        return bool(self.free[rows, cols].all())
