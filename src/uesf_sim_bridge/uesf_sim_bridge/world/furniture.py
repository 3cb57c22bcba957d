"""Furniture geometry: each kind's footprint and the primitives that draw it.

Plain data (no MuJoCo), used by ``layout`` (which places the items) and rendered by
``world.build_apartment_spec``.  ``PART_BUILDERS`` maps every kind of ``FOOTPRINT`` to a
small builder; a builder works in the local frame of a ``Placer`` (x along the wall, y
into the room, the item's back at y = 0) and lists its parts in a fixed order.  The
colours it draws come from the layout's generator, so ``generate_apartment(seed)``
stays deterministic only while each builder draws in the same order.
"""
from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass

import numpy as np

# Footprint against the wall: (width along the wall, depth into the room, height), m.
FOOTPRINT = {
    "sofa": (2.0, 0.9, 0.85), "tv": (1.6, 0.45, 1.45), "armchair": (0.85, 0.85, 0.85),
    "plant": (0.45, 0.45, 1.2), "bookshelf": (0.9, 0.35, 1.8), "counter": (2.4, 0.6, 0.95),
    "fridge": (0.75, 0.7, 1.85), "bed": (1.6, 2.1, 1.0), "nightstand": (0.5, 0.45, 0.75),
    "wardrobe": (1.2, 0.6, 2.0), "toilet": (0.45, 0.7, 0.8), "tub": (1.7, 0.8, 0.55),
    "sink": (0.6, 0.45, 1.6), "desk": (1.4, 0.7, 1.2), "office chair": (0.55, 0.55, 1.0),
    "sideboard": (1.4, 0.45, 0.8), "bench": (1.0, 0.4, 0.45), "coat rack": (0.45, 0.45, 1.8),
    "shoe cabinet": (0.9, 0.35, 0.9), "dining table": (1.5, 0.9, 0.75),
}

# Wood-like and neutral tones for furniture bodies (RGB 0-1); accents are random hues.
WOODS = ((0.55, 0.38, 0.22), (0.70, 0.55, 0.38), (0.35, 0.24, 0.15), (0.82, 0.72, 0.56),
         (0.90, 0.90, 0.88), (0.25, 0.25, 0.27), (0.60, 0.60, 0.62))


@dataclass
class Part:
    """One visual primitive of a piece of furniture, in world coordinates."""
    shape: str                          # 'box' | 'cylinder' | 'sphere'
    pos: tuple[float, float, float]     # centre, m
    size: tuple[float, float, float]    # box half-sizes / (radius, half-height, 0) / (radius, 0, 0)
    rgba: tuple[float, float, float, float]
    yaw: float = 0.0                    # rad about z


# ---------------------------------------------------------------------- colours (floors and walls too)
def hsv(h: float, s: float, v: float) -> tuple[float, float, float]:
    return tuple(float(c) for c in colorsys.hsv_to_rgb(h % 1.0, s, v))


def random_colour(rng, s=(0.15, 0.7), v=(0.35, 0.95)) -> tuple[float, float, float]:
    return hsv(rng.random(), rng.uniform(*s), rng.uniform(*v))


def to_rgba(rgb, a=1.0) -> tuple[float, float, float, float]:
    return (float(rgb[0]), float(rgb[1]), float(rgb[2]), a)


# ---------------------------------------------------------------------- furniture parts
class Placer:
    """Maps an item's local frame (x along the wall, y into the room, back at y = 0)
    to world coordinates for one wall of a room."""

    def __init__(self, anchor, theta):
        self.ax, self.ay = anchor
        self.theta = theta
        self.c, self.s = round(math.cos(theta)), round(math.sin(theta))

    def xy(self, lx, ly):
        return (self.ax + self.c * lx - self.s * ly, self.ay + self.s * lx + self.c * ly)

    def rect(self, lx0, ly0, lx1, ly1):
        (x0, y0), (x1, y1) = self.xy(lx0, ly0), self.xy(lx1, ly1)
        return (min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1))

    def box(self, lx, ly, z, hx, hy, hz, rgba):
        return Part("box", (*self.xy(lx, ly), z), (hx, hy, hz), rgba, self.theta)

    def cyl(self, lx, ly, z, r, hz, rgba):
        return Part("cylinder", (*self.xy(lx, ly), z), (r, hz, 0.0), rgba, self.theta)

    def sphere(self, lx, ly, z, r, rgba):
        return Part("sphere", (*self.xy(lx, ly), z), (r, 0.0, 0.0), rgba, 0.0)


# Fixed colours of fittings (sheets, screens, handles).
WHITE = to_rgba((0.93, 0.93, 0.92))
DARK = to_rgba((0.08, 0.08, 0.1))
METAL = to_rgba((0.72, 0.74, 0.76))


@dataclass(frozen=True)
class _Item:
    """What a part builder gets: the item's placer, its size (m; local x in
    [-w/2, w/2], y in [0, d], z up), its two drawn colours and the layout's generator
    (builders that draw more colours draw them in the order their parts are listed)."""
    p: Placer
    w: float
    d: float
    h: float
    body: tuple[float, float, float, float]     # a wood or neutral tone (WOODS)
    accent: tuple[float, float, float, float]   # a random hue
    rng: np.random.Generator

    @property
    def hw(self) -> float:
        return 0.5 * self.w

    @property
    def hd(self) -> float:
        return 0.5 * self.d


def _bed(it: _Item) -> list[Part]:
    p, w, hw, hd = it.p, it.w, it.hw, it.hd
    return [p.box(0, hd, 0.17, hw, hd, 0.17, it.body),
            p.box(0, hd + 0.05, 0.42, hw - 0.04, hd - 0.07, 0.09, WHITE),
            p.box(0, hd + 0.3, 0.52, hw - 0.02, hd - 0.3, 0.03, it.accent),
            p.box(0, 0.05, 0.5, hw, 0.05, 0.5, it.body),
            *(p.box(sx * w / 1.6, 0.3, 0.56, 0.3, 0.14, 0.06, WHITE) for sx in (-0.38, 0.38))]   # pillows


def _nightstand(it: _Item) -> list[Part]:
    p, hw, hd = it.p, it.hw, it.hd
    return [p.box(0, hd, 0.27, hw, hd, 0.27, it.body),
            p.cyl(0, hd, 0.6, 0.05, 0.06, METAL),
            p.cyl(0, hd, 0.7, 0.13, 0.06, to_rgba((0.95, 0.9, 0.75)))]                       # lamp


def _wardrobe(it: _Item) -> list[Part]:
    p, d, h, hw, hd = it.p, it.d, it.h, it.hw, it.hd
    return [p.box(0, hd, h / 2, hw, hd, h / 2, it.body),
            p.box(0, d + 0.005, h / 2, 0.01, 0.005, h / 2 - 0.05, DARK),
            p.box(-0.08, d + 0.01, 1.0, 0.015, 0.01, 0.12, METAL),
            p.box(0.08, d + 0.01, 1.0, 0.015, 0.01, 0.12, METAL)]


def _sofa(it: _Item) -> list[Part]:
    p, w, hw, hd, accent = it.p, it.w, it.hw, it.hd, it.accent
    cushion = to_rgba(np.clip(np.array(accent[:3]) * 1.15, 0, 1))
    return [p.box(0, hd, 0.22, hw, hd, 0.22, accent),
            p.box(0, 0.13, 0.55, hw, 0.13, 0.3, accent),
            p.box(-hw + 0.11, hd, 0.34, 0.11, hd, 0.34, accent),
            p.box(hw - 0.11, hd, 0.34, 0.11, hd, 0.34, accent),
            *(p.box(sx * (w - 0.3) / 1.0 * 0.5, hd + 0.05, 0.48, (w - 0.3) / 4 - 0.02, hd - 0.12, 0.05, cushion)
              for sx in (-0.45, 0.45))]


def _tv(it: _Item) -> list[Part]:
    p, hw, hd = it.p, it.hw, it.hd
    return [p.box(0, hd, 0.25, hw, hd, 0.25, it.body),
            p.box(0, 0.12, 1.0, 0.72, 0.03, 0.42, DARK),
            p.box(0, 0.155, 1.0, 0.68, 0.005, 0.38, to_rgba((0.12, 0.2, 0.35))),             # screen
            p.box(0, 0.12, 0.54, 0.04, 0.03, 0.05, DARK)]


def _armchair(it: _Item) -> list[Part]:
    p, hw, hd, accent = it.p, it.hw, it.hd, it.accent
    return [p.box(0, hd, 0.22, hw, hd, 0.22, accent),
            p.box(0, 0.12, 0.55, hw, 0.12, 0.3, accent),
            p.box(-hw + 0.09, hd, 0.33, 0.09, hd, 0.33, accent),
            p.box(hw - 0.09, hd, 0.33, 0.09, hd, 0.33, accent)]


def _plant(it: _Item) -> list[Part]:
    p, hd, rng = it.p, it.hd, it.rng
    pot = to_rgba(random_colour(rng, s=(0.3, 0.7), v=(0.3, 0.7)))
    leaves = to_rgba(hsv(rng.uniform(0.22, 0.4), 0.7, rng.uniform(0.3, 0.6)))
    return [p.cyl(0, hd, 0.2, 0.17, 0.2, pot),
            p.sphere(0, hd, 0.75, 0.3, leaves)]


BOOKSHELF_ROWS = 4   # rows of books, 0.42 m apart from 0.25 m up


def _bookshelf(it: _Item) -> list[Part]:
    p, d, h, hw, hd, rng = it.p, it.d, it.h, it.hw, it.hd, it.rng
    return [p.box(0, hd, h / 2, hw, hd, h / 2, it.body),
            *(p.box(0, d - 0.02, 0.25 + k * 0.42, hw - 0.05, 0.02, 0.15,
                    to_rgba(random_colour(rng, s=(0.4, 0.9), v=(0.3, 0.9)))) for k in range(BOOKSHELF_ROWS))]


def _counter(it: _Item) -> list[Part]:
    p, hw, hd, body = it.p, it.hw, it.hd, it.body
    top = to_rgba(random_colour(it.rng, s=(0.0, 0.3), v=(0.2, 0.95)))
    return [p.box(0, hd, 0.44, hw, hd - 0.02, 0.44, body),
            p.box(0, hd, 0.91, hw, hd, 0.03, top),
            p.box(hw * 0.45, hd, 0.945, 0.28, 0.24, 0.005, DARK),                            # hob
            *(p.cyl(hw * 0.45 + bx, hd + by, 0.952, 0.07, 0.004, METAL)
              for bx in (-0.12, 0.12) for by in (-0.1, 0.1)),
            p.box(-hw * 0.45, hd, 0.935, 0.25, 0.2, 0.012, METAL),                           # sink
            p.box(0, 0.02, 1.5, hw, 0.02, 0.35, body)]                                       # upper cabinets


def _fridge(it: _Item) -> list[Part]:
    p, d, h, hw, hd = it.p, it.d, it.h, it.hw, it.hd
    shell = WHITE if it.rng.random() < 0.6 else METAL
    return [p.box(0, hd, h / 2, hw, hd, h / 2, shell),
            p.box(0, d + 0.003, 1.2, hw - 0.02, 0.003, 0.01, DARK),
            p.box(hw - 0.08, d + 0.02, 1.45, 0.015, 0.02, 0.2, DARK),
            p.box(hw - 0.08, d + 0.02, 0.8, 0.015, 0.02, 0.15, DARK)]


def _toilet(it: _Item) -> list[Part]:
    p = it.p
    return [p.box(0, 0.1, 0.6, 0.2, 0.1, 0.2, WHITE),
            p.cyl(0, 0.45, 0.2, 0.19, 0.2, WHITE),
            p.cyl(0, 0.45, 0.41, 0.2, 0.015, to_rgba((0.85, 0.85, 0.85)))]


def _tub(it: _Item) -> list[Part]:
    p, hw, hd = it.p, it.hw, it.hd
    return [p.box(0, hd, 0.27, hw, hd, 0.27, WHITE),
            p.box(0, hd, 0.5, hw - 0.08, hd - 0.08, 0.05, to_rgba((0.55, 0.75, 0.85))),       # water
            p.cyl(hw - 0.15, 0.06, 0.8, 0.025, 0.12, METAL)]


def _sink(it: _Item) -> list[Part]:
    p, hw, hd = it.p, it.hw, it.hd
    return [p.box(0, hd, 0.4, hw, hd, 0.4, it.body),
            p.box(0, hd, 0.83, hw - 0.05, hd - 0.05, 0.03, WHITE),
            p.box(0, 0.02, 1.35, hw - 0.05, 0.01, 0.25, to_rgba((0.75, 0.85, 0.9)))]          # mirror


def _desk(it: _Item) -> list[Part]:
    p, hw, hd, body = it.p, it.hw, it.hd, it.body
    return [p.box(0, hd, 0.73, hw, hd, 0.025, body),
            *(p.box(sx * (hw - 0.03), hd, 0.36, 0.025, hd - 0.03, 0.36, body) for sx in (-1, 1)),
            p.box(0, 0.2, 0.8, 0.1, 0.06, 0.02, DARK),                                       # monitor foot
            p.box(0, 0.2, 0.9, 0.02, 0.02, 0.1, DARK),
            p.box(0, 0.22, 1.05, 0.32, 0.02, 0.18, DARK),
            p.box(0, 0.245, 1.05, 0.3, 0.004, 0.16, to_rgba((0.2, 0.35, 0.6))),
            p.box(0, hd + 0.1, 0.765, 0.22, 0.07, 0.01, to_rgba((0.2, 0.2, 0.22)))]           # keyboard


def _office_chair(it: _Item) -> list[Part]:
    p, d, hd, accent = it.p, it.d, it.hd, it.accent
    return [p.cyl(0, hd, 0.03, 0.25, 0.03, DARK),
            p.cyl(0, hd, 0.25, 0.03, 0.2, METAL),
            p.box(0, hd, 0.47, 0.23, 0.23, 0.04, accent),
            p.box(0, d - 0.05, 0.78, 0.22, 0.03, 0.24, accent)]


def _cabinet(it: _Item) -> list[Part]:
    """A sideboard or a shoe cabinet: a box with an accent front."""
    p, d, h, hw, hd = it.p, it.d, it.h, it.hw, it.hd
    return [p.box(0, hd, h / 2, hw, hd, h / 2, it.body),
            p.box(0, d + 0.004, h / 2, hw - 0.04, 0.004, h / 2 - 0.05, it.accent)]


def _bench(it: _Item) -> list[Part]:
    p, hw, hd, body = it.p, it.hw, it.hd, it.body
    return [p.box(0, hd, 0.42, hw, hd, 0.03, body),
            p.box(-hw + 0.05, hd, 0.2, 0.03, hd - 0.02, 0.2, body),
            p.box(hw - 0.05, hd, 0.2, 0.03, hd - 0.02, 0.2, body)]


def _coat_rack(it: _Item) -> list[Part]:
    p, hd = it.p, it.hd
    return [p.cyl(0, hd, 0.02, 0.2, 0.02, DARK),
            p.cyl(0, hd, 0.9, 0.025, 0.9, it.body),
            p.box(0.1, hd, 1.55, 0.16, 0.12, 0.28, it.accent)]                               # a hanging coat


def _dining_table(it: _Item) -> list[Part]:
    """The table alone; ``_Builder.place_dining_table`` adds the chairs (``chair_parts``)."""
    p, hw, hd, body = it.p, it.hw, it.hd, it.body
    return [p.box(0, hd, 0.73, hw, hd, 0.03, body),
            *(p.box(sx * (hw - 0.06), hd + sy * (hd - 0.06), 0.35, 0.03, 0.03, 0.35, body)
              for sx in (-1, 1) for sy in (-1, 1)),
            p.box(0, hd, 0.765, 0.25, 0.25, 0.005, WHITE)]


# Furniture kind -> builder of its visual parts; exactly the kinds of FOOTPRINT.
PART_BUILDERS = {
    "bed": _bed, "nightstand": _nightstand, "wardrobe": _wardrobe, "sofa": _sofa, "tv": _tv,
    "armchair": _armchair, "plant": _plant, "bookshelf": _bookshelf, "counter": _counter, "fridge": _fridge,
    "toilet": _toilet, "tub": _tub, "sink": _sink, "desk": _desk, "office chair": _office_chair,
    "sideboard": _cabinet, "shoe cabinet": _cabinet, "bench": _bench, "coat rack": _coat_rack,
    "dining table": _dining_table,
}


def furniture_parts(kind: str, p: Placer, w: float, d: float, h: float, rng) -> list[Part]:
    """Primitives for one item; local x in [-w/2, w/2], y in [0, d].  Every kind draws its
    body and accent colours first (in that order), then whatever its builder draws."""
    body = to_rgba(WOODS[int(rng.integers(len(WOODS)))])
    accent = to_rgba(random_colour(rng, s=(0.4, 0.9), v=(0.4, 0.9)))
    build = PART_BUILDERS.get(kind)
    if build is None:
        raise ValueError(f"no parts defined for furniture kind {kind!r}")
    return build(_Item(p, w, d, h, body, accent, rng))


def chair_parts(p: Placer, cx: float, cy: float, facing: int, rgb) -> list[Part]:
    """A dining chair centred at local (cx, cy), backrest on the side away from the table."""
    col = to_rgba(rgb)
    back_y = cy - facing * 0.2
    return [p.box(cx, cy, 0.45, 0.21, 0.21, 0.025, col),
            p.box(cx, back_y, 0.72, 0.2, 0.025, 0.25, col),
            p.box(cx, cy, 0.22, 0.18, 0.18, 0.22, to_rgba(np.array(rgb) * 0.7))]
