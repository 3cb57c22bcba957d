"""Procedural apartments: rooms, walls with doors, furniture, per-scene materials.

Plain data (no MuJoCo); each furniture kind's size and primitives are in
``furniture``.  ``world.World`` turns an ``Apartment`` into MjSpec geoms,
``viz.draw`` into a top-down picture, ``occupancy()`` and ``walls_grid()`` into an
``OccupancyGrid``.

Floor plan (our choice; the paper uses HM3D scans): a hub room (a hallway or a
living room) runs along x; the other rooms sit in a row above it and a row below
it, each with a door into the hub, and neighbouring rooms of a row are sometimes
joined by a second door.  Every room is therefore reachable.  Furniture stands
against the walls (the dining table stands in the middle) and keeps clear of the
doors; a layout whose rooms are not all reachable on the robot-inflated grid,
or whose room lacks its defining furniture, is rejected and redrawn from the
next sub-seed, so ``generate_apartment(seed)`` is deterministic.

One module (~540 lines) on purpose: the plan's data classes (Door, Wall,
Furniture, Room, Apartment) and the generator that fills them (``_Builder``) are
read together, every field being set in one place of the builder; what each
furniture kind is made of is already apart, in ``furniture``.
"""
from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass, field

import numpy as np

from .furniture import FOOTPRINT, Part, Placer, chair_parts, furniture_parts, hsv, random_colour, to_rgba
from .grid import OccupancyGrid

ROOM_TYPES = ("living room", "kitchen", "bedroom", "bathroom", "office", "dining room", "hallway")

WALL_THICKNESS = 0.1   # m, wall boxes are centred on the room boundaries
WALL_HEIGHT = 2.5      # m
DOOR_WIDTH = (0.9, 1.0)  # m, range of door gap widths
DOOR_CORNER_MARGIN = 0.25  # m between a door gap and the nearest wall corner
DOOR_KEEPOUT = 1.1     # m in front of a door (both sides) kept free of furniture
FURNITURE_GAP = 0.08   # m minimum gap between two pieces of furniture
MIN_ROOMS, MAX_ROOMS = 3, 8
# Robot radius used to validate that every room is reachable (the robot of robot.py).
VALIDATION_RADIUS = 0.27
VALIDATION_RESOLUTION = 0.1
MAX_ATTEMPTS = 40      # sub-seeds tried before giving up (never reached in practice)

# Room footprints (metres): (min, max) of the extent along the row, per type.
ROOM_WIDTH = {
    "living room": (4.0, 5.5), "kitchen": (2.8, 4.0), "bedroom": (3.2, 4.4),
    "bathroom": (2.4, 3.0), "office": (2.8, 3.8), "dining room": (3.4, 4.4),
    "hallway": (3.0, 4.0),
}
ROW_DEPTH = (3.3, 4.5)          # depth of a row of rooms (perpendicular to the hub)
HUB_DEPTH = {"hallway": (1.7, 2.2), "living room": (3.8, 4.8)}
SIDE_DOOR_PROB = 0.3            # chance of an extra door between neighbours in a row

# Furniture that makes each room type recognisable (required) and extras (optional).
REQUIRED_FURNITURE = {
    "living room": ("sofa", "tv"),
    "kitchen": ("counter", "fridge"),
    "bedroom": ("bed", "nightstand"),
    "bathroom": ("toilet", "tub"),
    "office": ("desk", "office chair"),
    "dining room": ("dining table",),
    "hallway": (),
}
OPTIONAL_FURNITURE = {
    "living room": ("armchair", "plant", "bookshelf"),
    "kitchen": ("plant",),
    "bedroom": ("wardrobe", "plant"),
    "bathroom": ("sink",),
    "office": ("bookshelf", "plant"),
    "dining room": ("sideboard", "plant"),
    "hallway": ("bench", "coat rack", "shoe cabinet", "plant"),
}
FLOOR_TEXTURES = ("checker", "gradient", "flat")


@dataclass
class Door:
    x: float          # centre of the gap, m
    y: float
    width: float      # m
    axis: str         # 'x': the gap runs along x (in a wall of constant y); 'y' likewise
    rooms: tuple[int, int]  # indices into Apartment.rooms


@dataclass
class Wall:
    rect: tuple[float, float, float, float]   # (x0, y0, x1, y1) footprint, m
    height: float = WALL_HEIGHT


@dataclass
class Furniture:
    kind: str
    room: int                                  # index into Apartment.rooms
    footprint: tuple[float, float, float, float]  # (x0, y0, x1, y1) collision box, m
    height: float
    parts: list[Part] = field(default_factory=list)
    solid: bool = True                         # False: decoration only (rug), no collision
    wall: int = -1                             # wall it stands against (0 S, 1 E, 2 N, 3 W; -1 none)
    along: float = 0.0                         # position of its centre along that wall, m
    width: float = 0.0                         # extent along that wall, m


@dataclass
class FloorStyle:
    texture: str                               # one of FLOOR_TEXTURES
    rgb1: tuple[float, float, float]
    rgb2: tuple[float, float, float]
    repeat: float                              # texture repeats per metre


@dataclass
class Room:
    kind: str
    rect: tuple[float, float, float, float]    # (x0, y0, x1, y1) wall centre lines, m
    floor: FloorStyle | None = None
    index: int = 0

    @property
    def center(self) -> tuple[float, float]:
        x0, y0, x1, y1 = self.rect
        return (0.5 * (x0 + x1), 0.5 * (y0 + y1))

    @property
    def interior(self) -> tuple[float, float, float, float]:
        h = 0.5 * WALL_THICKNESS
        x0, y0, x1, y1 = self.rect
        return (x0 + h, y0 + h, x1 - h, y1 - h)

    @property
    def area(self) -> float:
        x0, y0, x1, y1 = self.interior
        return (x1 - x0) * (y1 - y0)

    def contains(self, x: float, y: float) -> bool:
        x0, y0, x1, y1 = self.rect
        return x0 <= x < x1 and y0 <= y < y1


@dataclass
class Apartment:
    seed: int
    rooms: list[Room]
    walls: list[Wall]
    doors: list[Door]
    furniture: list[Furniture]
    wall_rgb: tuple[float, float, float]
    hub: int                                   # index of the hub room
    attempt: int = 0                           # sub-seed that passed validation

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        xs = [r.rect[0] for r in self.rooms] + [r.rect[2] for r in self.rooms]
        ys = [r.rect[1] for r in self.rooms] + [r.rect[3] for r in self.rooms]
        h = WALL_THICKNESS
        return (min(xs) - h, min(ys) - h, max(xs) + h, max(ys) + h)

    def room_at(self, x: float, y: float) -> Room | None:
        for r in self.rooms:
            if r.contains(x, y):
                return r
        return None

    def rooms_of_kind(self, kind: str) -> list[Room]:
        return [r for r in self.rooms if r.kind == kind]

    def furniture_in(self, room: Room | int) -> list[Furniture]:
        i = room if isinstance(room, int) else room.index
        return [f for f in self.furniture if f.room == i]

    def occupancy(self, resolution: float = 0.1, inflate: float = 0.0) -> OccupancyGrid:
        """Walls + solid furniture rasterised (a cell is blocked if it overlaps one),
        dilated by a disc of radius ``inflate`` m; outside the rooms is blocked."""
        import cv2

        if not resolution > 0:
            raise ValueError(f"resolution must be > 0 m, got {resolution}")
        if inflate < 0:
            raise ValueError(f"inflate must be >= 0 m (a radius), got {inflate}")
        bx0, by0, bx1, by1 = self.bounds
        margin = 2 * resolution
        ox, oy = bx0 - margin, by0 - margin
        w = int(math.ceil((bx1 + margin - ox) / resolution))
        h = int(math.ceil((by1 + margin - oy) / resolution))
        blocked = np.ones((h, w), dtype=np.uint8)

        def cells(rect, overlap: bool):
            x0, y0, x1, y1 = rect
            eps = 1e-9
            if overlap:   # every cell touching the rectangle
                c0 = math.floor((x0 - ox) / resolution + eps)
                c1 = math.ceil((x1 - ox) / resolution - eps)
                r0 = math.floor((y0 - oy) / resolution + eps)
                r1 = math.ceil((y1 - oy) / resolution - eps)
            else:         # cells whose centre lies inside
                c0 = math.ceil((x0 - ox) / resolution - 0.5)
                c1 = math.floor((x1 - ox) / resolution - 0.5) + 1
                r0 = math.ceil((y0 - oy) / resolution - 0.5)
                r1 = math.floor((y1 - oy) / resolution - 0.5) + 1
            return slice(max(r0, 0), max(r1, 0)), slice(max(c0, 0), max(c1, 0))

        for room in self.rooms:
            blocked[cells(room.rect, overlap=False)] = 0
        for wall in self.walls:
            blocked[cells(wall.rect, overlap=True)] = 1
        for f in self.furniture:
            if f.solid:
                blocked[cells(f.footprint, overlap=True)] = 1
        if inflate > 0:
            r = int(math.ceil(inflate / resolution - 1e-9))
            k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
            blocked = cv2.dilate(blocked, k)
        return OccupancyGrid(blocked == 0, (ox, oy), resolution)


# ---------------------------------------------------------------------- walls-only grid
WALL_LOS_RESOLUTION_M = 0.05   # walls-only grid for the step-0 line-of-sight test


def walls_grid(apt, resolution: float = WALL_LOS_RESOLUTION_M):
    """OccupancyGrid where only walls (and outside the rooms) block: furniture may be low,
    so only walls are trusted to hide the target at step 0."""
    x0, y0, x1, y1 = apt.bounds
    w = int(math.ceil((x1 - x0) / resolution)) + 1
    h = int(math.ceil((y1 - y0) / resolution)) + 1
    cx = x0 + (np.arange(w) + 0.5) * resolution                # (W,) cell centres
    cy = y0 + (np.arange(h) + 0.5) * resolution                # (H,)
    free = np.zeros((h, w), dtype=bool)
    for room in apt.rooms:
        rx0, ry0, rx1, ry1 = room.rect
        free |= ((cy[:, None] >= ry0) & (cy[:, None] < ry1) & (cx[None, :] >= rx0) & (cx[None, :] < rx1))
    half = 0.5 * resolution   # a cell touching a wall box is blocked
    for wall in apt.walls:
        wx0, wy0, wx1, wy1 = wall.rect
        free &= ~((cy[:, None] + half > wy0) & (cy[:, None] - half < wy1)
                  & (cx[None, :] + half > wx0) & (cx[None, :] - half < wx1))
    return OccupancyGrid(free, (x0, y0), resolution)


# ---------------------------------------------------------------------- floors
def _floor_style(rng) -> FloorStyle:
    tex = FLOOR_TEXTURES[int(rng.integers(len(FLOOR_TEXTURES)))]
    c1 = random_colour(rng, s=(0.05, 0.6), v=(0.3, 0.9))
    # second colour: same hue family, different brightness, or a free hue for checkers
    h, s, v = colorsys.rgb_to_hsv(*c1)
    c2 = hsv(h + rng.uniform(-0.08, 0.08), s * rng.uniform(0.5, 1.2),
              max(0.1, min(1.0, v + rng.choice([-1, 1]) * rng.uniform(0.15, 0.35))))
    return FloorStyle(tex, c1, c2, float(rng.uniform(0.7, 2.5)))


# ---------------------------------------------------------------------- generation
def _overlap(a, b, gap=0.0) -> bool:
    return a[0] < b[2] + gap and b[0] < a[2] + gap and a[1] < b[3] + gap and b[1] < a[3] + gap


def _within(inner, outer) -> bool:
    return inner[0] >= outer[0] - 1e-9 and inner[1] >= outer[1] - 1e-9 and \
        inner[2] <= outer[2] + 1e-9 and inner[3] <= outer[3] + 1e-9


class _Builder:
    def __init__(self, seed: int, attempt: int, n_rooms: int | None):
        self.rng = np.random.default_rng([seed, attempt])
        self.seed, self.attempt = seed, attempt
        rng = self.rng
        self.n = int(rng.integers(MIN_ROOMS, MAX_ROOMS + 1)) if n_rooms is None else n_rooms
        self.rooms: list[Room] = []
        self.doors: list[Door] = []
        self.furniture: list[Furniture] = []
        self.keepout: list[tuple] = []

    # -- plan ------------------------------------------------------------
    def plan(self):
        rng = self.rng
        hub_kind = "hallway" if rng.random() < 0.5 else "living room"
        side_pool = [k for k in ROOM_TYPES if k not in (hub_kind, "hallway")]
        rng.shuffle(side_pool)
        k = self.n - 1
        side = list(side_pool[:k])
        extras = ["bedroom", "office", "bedroom", "bathroom"]
        while len(side) < k:
            side.append(extras[len(side) - len(side_pool)])
        rng.shuffle(side)
        top, bottom = side[: (k + 1) // 2], side[(k + 1) // 2:]
        hub_d = float(rng.uniform(*HUB_DEPTH[hub_kind]))
        depth_top = float(rng.uniform(*ROW_DEPTH))
        depth_bot = float(rng.uniform(*ROW_DEPTH))
        widths_top = [float(rng.uniform(*ROOM_WIDTH[t])) for t in top]
        widths_bot = [float(rng.uniform(*ROOM_WIDTH[t])) for t in bottom]
        length = max(sum(widths_top), sum(widths_bot), 4.0)
        for ws in (widths_top, widths_bot):        # stretch the last room so rows line up
            if ws:
                ws[-1] += length - sum(ws)
        def q(v):                                  # keep walls on a 5 cm lattice
            return round(round(v / 0.05) * 0.05, 3)
        hub = Room(hub_kind, (0.0, 0.0, q(length), q(hub_d)), _floor_style(rng), 0)
        self.rooms.append(hub)
        y_top0, y_top1 = hub.rect[3], q(hub.rect[3] + depth_top)
        y_bot0, y_bot1 = q(-depth_bot), 0.0
        self.rows = {"top": [], "bottom": []}
        for name, kinds, ws, (ya, yb) in (("top", top, widths_top, (y_top0, y_top1)),
                                         ("bottom", bottom, widths_bot, (y_bot0, y_bot1))):
            x = 0.0
            for i, (kind, wdt) in enumerate(zip(kinds, ws)):
                x1 = hub.rect[2] if i == len(kinds) - 1 else q(x + wdt)
                room = Room(kind, (x, ya, x1, yb), _floor_style(rng), len(self.rooms))
                self.rooms.append(room)
                self.rows[name].append(room.index)
                x = x1
        self.wall_rgb = random_colour(rng, s=(0.0, 0.35), v=(0.55, 0.95))

    def _door_pos(self, a, b) -> float:
        dw = float(self.rng.uniform(*DOOR_WIDTH))
        lo, hi = a + DOOR_CORNER_MARGIN + dw / 2, b - DOOR_CORNER_MARGIN - dw / 2
        if hi < lo:
            return 0.5 * (a + b), dw
        return float(self.rng.uniform(lo, hi)), dw

    def place_doors(self):
        hub = self.rooms[0]
        for name, wall_y in (("top", hub.rect[3]), ("bottom", hub.rect[1])):
            for i in self.rows[name]:
                r = self.rooms[i]
                x, dw = self._door_pos(r.rect[0], r.rect[2])
                self.doors.append(Door(x, wall_y, dw, "x", (0, i)))
            row = self.rows[name]
            for a, b in zip(row[:-1], row[1:]):
                if self.rng.random() < SIDE_DOOR_PROB:
                    ra = self.rooms[a]
                    y, dw = self._door_pos(ra.rect[1], ra.rect[3])
                    self.doors.append(Door(ra.rect[2], y, dw, "y", (a, b)))
        for d in self.doors:
            k = DOOR_KEEPOUT
            if d.axis == "x":
                self.keepout.append((d.x - d.width / 2 - 0.15, d.y - k, d.x + d.width / 2 + 0.15, d.y + k))
            else:
                self.keepout.append((d.x - k, d.y - d.width / 2 - 0.15, d.x + k, d.y + d.width / 2 + 0.15))

    def walls(self) -> list[Wall]:
        t = WALL_THICKNESS
        hub = self.rooms[0]
        x0, x1 = hub.rect[0], hub.rect[2]
        ys = [r.rect[1] for r in self.rooms] + [r.rect[3] for r in self.rooms]
        y0, y1 = min(ys), max(ys)
        lines = []   # (axis, const, a, b): axis 'x' = wall along x at y = const
        lines += [("x", y0, x0, x1), ("x", y1, x0, x1), ("y", x0, y0, y1), ("y", x1, y0, y1)]
        lines += [("x", hub.rect[3], x0, x1), ("x", hub.rect[1], x0, x1)]
        for name in ("top", "bottom"):
            for i in self.rows[name][:-1]:
                r = self.rooms[i]
                lines.append(("y", r.rect[2], r.rect[1], r.rect[3]))
        out = []
        for axis, c, a, b in lines:
            gaps = sorted((d.x if axis == "x" else d.y, d.width) for d in self.doors
                          if d.axis == axis and abs((d.y if axis == "x" else d.x) - c) < 1e-6
                          and a < (d.x if axis == "x" else d.y) < b)
            pieces, start = [], a - t / 2
            for centre, wdt in gaps:
                pieces.append((start, centre - wdt / 2))
                start = centre + wdt / 2
            pieces.append((start, b + t / 2))
            for s, e in pieces:
                if e - s < 1e-6:
                    continue
                rect = (s, c - t / 2, e, c + t / 2) if axis == "x" else (c - t / 2, s, c + t / 2, e)
                out.append(Wall(rect))
        return out

    # -- furniture ----------------------------------------------------------
    def _free_spot(self, room: Room, rect) -> bool:
        if not _within(rect, room.interior):
            return False
        if any(_overlap(rect, k) for k in self.keepout):
            return False
        return not any(_overlap(rect, f.footprint, FURNITURE_GAP) for f in self.furniture if f.solid)

    def _wall_placers(self, room: Room):
        """(placer factory, wall length) per wall; placer(s) puts an item's centre at s."""
        x0, y0, x1, y1 = room.interior
        return [
            (lambda s: Placer((x0 + s, y0), 0.0), x1 - x0),             # south wall, faces +y
            (lambda s: Placer((x1, y0 + s), math.pi / 2), y1 - y0),     # east wall, faces -x
            (lambda s: Placer((x1 - s, y1), math.pi), x1 - x0),         # north wall, faces -y
            (lambda s: Placer((x0, y1 - s), 3 * math.pi / 2), y1 - y0),  # west wall, faces +x
        ]

    def place_against_wall(self, room: Room, kind: str, tries: int = 30, near=None,
                           on_wall: int | None = None) -> Furniture | None:
        rng = self.rng
        w, d, h = FOOTPRINT[kind]
        if kind == "counter":   # counters run along most of a wall
            w = float(rng.uniform(1.6, 2.8))
        walls = self._wall_placers(room)
        for _ in range(tries):
            if near is not None:       # beside another item on the same wall
                wi, s0, half = near
                s = s0 + float(rng.choice([-1, 1])) * (half + w / 2 + 0.05)
            else:
                wi = int(rng.integers(4)) if on_wall is None else on_wall
                s = float(rng.uniform(w / 2, max(w / 2, walls[wi][1] - w / 2)))
            mk, length = walls[wi]
            if not (w / 2 <= s <= length - w / 2):
                continue
            p = mk(s)
            rect = p.rect(-w / 2, 0.0, w / 2, d)
            if not self._free_spot(room, rect):
                continue
            f = Furniture(kind, room.index, rect, h, furniture_parts(kind, p, w, d, h, rng), wall=wi, along=s, width=w)
            self.furniture.append(f)
            return f
        return None

    def place_dining_table(self, room: Room) -> Furniture | None:
        rng = self.rng
        w, d, h = FOOTPRINT["dining table"]
        cx, cy = room.center
        cx += float(rng.uniform(-0.2, 0.2))
        cy += float(rng.uniform(-0.2, 0.2))
        rot = bool(rng.random() < 0.5) and room.interior[3] - room.interior[1] > room.interior[2] - room.interior[0]
        p = Placer((cx, cy - d / 2) if not rot else (cx + d / 2, cy), 0.0 if not rot else math.pi / 2)
        chairs_rgb = random_colour(rng, s=(0.2, 0.8), v=(0.3, 0.85))
        # footprint includes the chairs (0.45 m each side)
        rect = p.rect(-w / 2 - 0.05, -0.45, w / 2 + 0.05, d + 0.45)
        if not self._free_spot(room, rect):
            return None
        parts = furniture_parts("dining table", p, w, d, h, rng)
        for cxl in (-0.38, 0.38):
            parts += chair_parts(p, cxl, -0.25, 1, chairs_rgb)
            parts += chair_parts(p, cxl, d + 0.25, -1, chairs_rgb)
        f = Furniture("dining table", room.index, rect, h, parts)
        self.furniture.append(f)
        # the chairs are part of the same collision footprint; listed for recognisers
        self.furniture.append(Furniture("chairs", room.index, rect, 0.95, [], solid=False))
        return f

    def furnish(self) -> bool:
        rng = self.rng
        for room in self.rooms:
            # a rug in living rooms and bedrooms (decoration: no collision, not in the grid)
            for kind in REQUIRED_FURNITURE[room.kind]:
                if kind == "dining table":
                    ok = self.place_dining_table(room) is not None
                elif kind == "nightstand":
                    bed = next(f for f in self.furniture if f.room == room.index and f.kind == "bed")
                    ok = self.place_against_wall(room, kind, near=(bed.wall, bed.along, bed.width / 2)) is not None
                    if not ok:
                        ok = self.place_against_wall(room, kind) is not None
                elif kind == "tv":     # facing the sofa if the opposite wall has room
                    sofa = next(f for f in self.furniture if f.room == room.index and f.kind == "sofa")
                    ok = (self.place_against_wall(room, kind, tries=15, on_wall=(sofa.wall + 2) % 4) is not None
                          or self.place_against_wall(room, kind) is not None)
                elif kind == "office chair":
                    desk = next(f for f in self.furniture if f.room == room.index and f.kind == "desk")
                    ok = self._place_desk_chair(room, desk)
                else:
                    ok = self.place_against_wall(room, kind) is not None
                if not ok:
                    return False
            opts = list(OPTIONAL_FURNITURE[room.kind])
            rng.shuffle(opts)
            n_opt = int(rng.integers(1 if room.kind == "hallway" else 0, len(opts) + 1))
            for kind in opts[:n_opt]:
                self.place_against_wall(room, kind, tries=10)
            if room.kind in ("living room", "bedroom", "office") and rng.random() < 0.7:
                self._add_rug(room)
        return True

    def _place_desk_chair(self, room, desk) -> bool:
        walls = self._wall_placers(room)
        mk, _ = walls[desk.wall]
        p = mk(desk.along)
        w, d, h = FOOTPRINT["office chair"]
        dd = FOOTPRINT["desk"][1]
        rect = p.rect(-w / 2, dd + 0.1, w / 2, dd + 0.1 + d)
        if not self._free_spot(room, rect):
            return False
        # turn the backrest to the far side (the chair faces the desk)
        flipped = Placer(p.xy(0.0, dd + 0.1 + d), p.theta + math.pi)
        local_parts = furniture_parts("office chair", flipped, w, d, h, self.rng)
        self.furniture.append(Furniture("office chair", room.index, rect, h, local_parts))
        return True

    def _add_rug(self, room):
        rng = self.rng
        x0, y0, x1, y1 = room.interior
        cx, cy = room.center
        hx = min(1.2, 0.3 * (x1 - x0))
        hy = min(0.9, 0.3 * (y1 - y0))
        rgba = to_rgba(random_colour(rng, s=(0.3, 0.8), v=(0.3, 0.8)))
        self.furniture.append(Furniture("rug", room.index, (cx - hx, cy - hy, cx + hx, cy + hy), 0.01,
                                        [Part("box", (cx, cy, 0.004), (hx, hy, 0.004), rgba)], solid=False))


def _validate(apt: Apartment) -> bool:
    grid = apt.occupancy(VALIDATION_RESOLUTION, VALIDATION_RADIUS)
    hub = apt.rooms[apt.hub]
    try:
        start = grid.random_free_point(np.random.default_rng(0), hub)
    except ValueError:
        return False
    field = grid.distance_field(start)
    h, w = grid.shape
    cx = grid.origin[0] + (np.arange(w) + 0.5) * grid.resolution
    cy = grid.origin[1] + (np.arange(h) + 0.5) * grid.resolution
    for room in apt.rooms:
        x0, y0, x1, y1 = room.interior
        inside = (cy[:, None] > y0) & (cy[:, None] < y1) & (cx[None, :] > x0) & (cx[None, :] < x1)
        reach = np.isfinite(field) & inside
        # at least 1.5 m^2 of the room reachable, and most of its free space
        if reach.sum() * grid.resolution ** 2 < 1.5:
            return False
        if reach.sum() < 0.9 * (grid.free & inside).sum():
            return False
    return True


def generate_apartment(seed: int, n_rooms: int | None = None) -> Apartment:
    """A deterministic apartment of ``n_rooms`` (3..8; None = drawn from the seed) rooms."""
    if n_rooms is not None and not (MIN_ROOMS <= int(n_rooms) <= MAX_ROOMS):
        raise ValueError(f"n_rooms must be in [{MIN_ROOMS}, {MAX_ROOMS}] or None, got {n_rooms}")
    seed = int(seed)
    if seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed}")
    first_n = None                               # the room count drawn at attempt 0
    for attempt in range(MAX_ATTEMPTS):
        b = _Builder(seed, attempt, None if n_rooms is None else int(n_rooms))
        if first_n is None:
            first_n = b.n
        elif n_rooms is None:                    # keep the room count of the seed
            b.n = first_n
        b.plan()
        b.place_doors()
        if not b.furnish():
            continue
        apt = Apartment(seed, b.rooms, b.walls(), b.doors, b.furniture, b.wall_rgb, hub=0, attempt=attempt)
        if _validate(apt):
            return apt
    raise RuntimeError(f"no valid apartment for seed {seed} after {MAX_ATTEMPTS} attempts "
                       "(a bug in layout.py: please report the seed)")
