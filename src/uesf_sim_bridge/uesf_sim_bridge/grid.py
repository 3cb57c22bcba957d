"""2-D occupancy grid with 8-connected geodesic distances (plain numpy, no scipy).

Cells are indexed (row, col) = (iy, ix); cell (0, 0) covers
[origin_x, origin_x + res) x [origin_y, origin_y + res).  ``free[iy, ix]`` is True
where a disc of the inflation radius fits (see ``Apartment.occupancy``).

Distances: shortest paths in the 8-connected cell graph (step cost 1 cell
orthogonally, sqrt(2) diagonally; a diagonal step may not squeeze between two
blocked orthogonal neighbours).  ``distance_field`` computes the exact graph
distances to one goal with vectorised *line sweeps*: each pass relaxes every
straight run of free cells of one of the four line families (rows, columns,
both diagonals) in both senses at once, using a segmented running minimum, and
passes repeat until nothing changes.  An optimal path with k straight pieces is
found after at most k rounds, so an apartment needs only a handful of rounds
(a few milliseconds) where a Python Dijkstra takes ~100 ms.  ``dijkstra_field``
is the plain heapq reference that the tests compare against.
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


class _LineFamily:
    """One family of parallel lines (e.g. all rows) laid out as a 2-D index array.

    ``idx[l, k]`` is the flat cell index of the k-th cell on line l (or the
    sentinel ``n_cells`` for padding); the sweep relaxes along axis 1.
    """

    def __init__(self, idx: np.ndarray, edge_ok: np.ndarray, step: float):
        self.idx = idx                      # (L, K) int64 flat indices, sentinel = n_cells
        self.step = step                    # cost of one step along the line, cells
        k = np.arange(idx.shape[1], dtype=np.float64)
        self.ramp = step * k[None, :]       # (1, K)
        # Segment ids: a new segment starts wherever the edge (k-1 -> k) is not traversable.
        seg_f = np.cumsum(~edge_ok, axis=1).astype(np.float64)          # forward sense
        rev_ok = edge_ok[:, ::-1]
        # Backward sense: edge (k -> k-1) equals forward edge at k; in reversed order the
        # edge into reversed position r comes from the forward edge at K - r.
        rev_edge = np.ones_like(rev_ok)
        rev_edge[:, 1:] = rev_ok[:, :-1]
        rev_edge[:, 0] = False
        seg_b = np.cumsum(~rev_edge, axis=1).astype(np.float64)
        self.off_f = seg_f * _SEGMENT_OFFSET
        self.off_b = seg_b * _SEGMENT_OFFSET

    def relax(self, dflat: np.ndarray) -> None:
        g = dflat[self.idx]                                          # (L, K)
        # forward: d[k] = min_{k' <= k, same segment} d[k'] + step * (k - k')
        f = np.minimum.accumulate(g - self.ramp - self.off_f, axis=1) + self.ramp + self.off_f
        gb = g[:, ::-1]
        b = np.minimum.accumulate(gb - self.ramp - self.off_b, axis=1) + self.ramp + self.off_b
        best = np.minimum(g, np.minimum(f, b[:, ::-1]))
        dflat[self.idx] = best   # padding cells all map to the sentinel, which stays blocked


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
        self._families: list[_LineFamily] | None = None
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
    def _build_families(self) -> list[_LineFamily]:
        h, w = self.shape
        n = h * w
        free_pad = np.append(self.free.ravel(), False)      # sentinel n is blocked
        flat = np.arange(n, dtype=np.int64).reshape(h, w)
        fams = []
        # rows (step along +col) and columns (step along +row)
        for idx in (flat, flat.T):
            ok = free_pad[idx]
            edge = np.zeros_like(ok)
            edge[:, 1:] = ok[:, 1:] & ok[:, :-1]
            fams.append(_LineFamily(np.ascontiguousarray(idx), edge, 1.0))
        # diagonals: (r, c) -> (r+1, c+1) lines are constant c - r; anti: (r+1, c-1), c + r
        rows = np.arange(h)[:, None]
        cols = np.arange(w)[None, :]
        for anti in (False, True):
            key = (cols + rows) if anti else (cols - rows + (h - 1))
            n_lines = h + w - 1
            idx = np.full((n_lines, h), n, dtype=np.int64)
            idx[key, np.broadcast_to(rows, (h, w))] = flat       # position along line = row
            ok = free_pad[idx]
            edge = np.zeros_like(ok)
            edge[:, 1:] = ok[:, 1:] & ok[:, :-1]
            # no squeezing between two blocked orthogonal neighbours: a step from cell p = (r, c)
            # to (r+1, c+dc) needs (r+1, c) = p + w or (r, c+dc) = p + dc free (both lie in
            # the grid whenever both ends do; otherwise the edge is already off)
            prev, nxt = idx[:, :-1], idx[:, 1:]
            both = (prev < n) & (nxt < n)
            dc = -1 if anti else 1
            side_a = np.where(both, prev + w, n)
            side_b = np.where(both, prev + dc, n)
            edge[:, 1:] &= free_pad[side_a] | free_pad[side_b]
            fams.append(_LineFamily(idx, edge, SQRT2))
        return fams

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
        if self._families is None:
            self._families = self._build_families()
        h, w = self.shape
        dflat = np.full(h * w + 1, _INF_CELLS)
        dflat[cell[0] * w + cell[1]] = 0.0
        blocked = np.append(~self.free.ravel(), True)
        while True:
            before = dflat.copy()
            for fam in self._families:
                fam.relax(dflat)
                dflat[blocked] = _INF_CELLS
            if not np.any(before - dflat > _CONVERGED_CELLS):
                break
        field = dflat[:-1].reshape(h, w) * self.resolution
        field[dflat[:-1].reshape(h, w) >= _INF_CELLS * 0.5] = np.inf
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

    def shortest_path(self, a_xy, b_xy) -> np.ndarray:
        """(N, 2) world waypoints from a to b (first = a, last = b), smoothed by
        line-of-sight shortcuts; empty (0, 2) if either end has no free cell nearby
        or b is unreachable from a."""
        a = (float(a_xy[0]), float(a_xy[1]))
        b = (float(b_xy[0]), float(b_xy[1]))
        ca = self.nearest_free_cell(*a)
        cb = self.nearest_free_cell(*b)
        if ca is None or cb is None:
            return np.zeros((0, 2))
        field = self.distance_field(b)
        if not np.isfinite(field[ca]):
            return np.zeros((0, 2))
        cells = [ca]
        r, c = ca
        h, w = self.shape
        res = self.resolution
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

    def geodesic_distance(self, a_xy, b_xy) -> float:
        """Length (m) of the smoothed shortest free-space path from a to b; inf if unreachable.

        Equals the straight-line distance when a sees b; never shorter than it."""
        path = self.shortest_path(a_xy, b_xy)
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
