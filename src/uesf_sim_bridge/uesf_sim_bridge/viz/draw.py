"""Top-down pictures of apartments (cv2, RGB uint8); the `draw_apartment` command
(``cli/draw_apartment.py``) writes them to PNG files.

``draw_topdown`` is the map panel of the bench's --video: static layers (floors,
furniture, walls, doors, labels) are drawn once per apartment and size and
cached; each call only adds the robot path, people, target and phase.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from ..world.layout import Apartment

DEFAULT_SIZE = 480            # px, the longer side of the picture
MARGIN_PX = 12
WALL_RGB = (40, 40, 45)
DOOR_RGB = (230, 150, 40)
FURNITURE_RGB = (120, 110, 100)
DECOR_RGB = (200, 190, 175)   # rugs and other non-solid pieces
TARGET_RGB = (220, 30, 30)
DISTRACTOR_RGB = (40, 90, 220)
ROBOT_RGB = (20, 150, 60)
PHASE_RGB = {"seek": (200, 120, 0), "follow": (20, 150, 60), "unknown": (90, 90, 90), "idle": (90, 90, 90)}
PERSON_RADIUS_M = 0.25
ROBOT_RADIUS_M = 0.25
_BASE_CACHE: dict = {}
_BASE_CACHE_SIZE = 8


class _Frame:
    """World (x, y) metres <-> picture (col, row) pixels, +y up."""

    def __init__(self, apt: Apartment, size: int):
        x0, y0, x1, y1 = apt.bounds
        span = max(x1 - x0, y1 - y0)
        self.scale = (size - 2 * MARGIN_PX) / span         # px per metre
        self.x0, self.y0 = x0, y0
        self.w = int(math.ceil((x1 - x0) * self.scale)) + 2 * MARGIN_PX
        self.h = int(math.ceil((y1 - y0) * self.scale)) + 2 * MARGIN_PX

    def px(self, x: float, y: float) -> tuple[int, int]:
        return (int(round(MARGIN_PX + (x - self.x0) * self.scale)),
                int(round(self.h - MARGIN_PX - (y - self.y0) * self.scale)))

    def rect(self, img, r, rgb, thickness=-1):
        x0, y0, x1, y1 = r
        cv2.rectangle(img, self.px(x0, y1), self.px(x1, y0), rgb, thickness)


def _light(rgb, k=0.55):
    return tuple(int(255 * (k + (1 - k) * c)) for c in rgb)


def _text(img, s, org, scale, rgb=(20, 20, 20), centre=True):
    font = cv2.FONT_HERSHEY_SIMPLEX
    (tw, th), _ = cv2.getTextSize(s, font, scale, 1)
    x, y = (org[0] - tw // 2, org[1] + th // 2) if centre else org
    sub = img[max(y - th - 2, 0):y + 4, max(x - 2, 0):x + tw + 2]
    sub[:] = (0.5 * sub + 127).astype(np.uint8)          # lighten the label's background
    cv2.putText(img, s, (x, y), font, scale, rgb, 1, cv2.LINE_AA)


def _base(apt: Apartment, size: int, furniture_labels: bool) -> tuple[np.ndarray, _Frame]:
    key = (id(apt), apt.seed, size, furniture_labels)
    hit = _BASE_CACHE.get(key)
    if hit is not None and hit[2] is apt:
        return hit[0], hit[1]
    fr = _Frame(apt, size)
    img = np.full((fr.h, fr.w, 3), 255, np.uint8)
    for room in apt.rooms:
        fr.rect(img, room.rect, _light(room.floor.rgb1))
    for f in sorted(apt.furniture, key=lambda f: f.solid):     # rugs first, under the rest
        if not f.parts:
            continue
        fr.rect(img, f.footprint, FURNITURE_RGB if f.solid else DECOR_RGB)
        if f.solid:
            fr.rect(img, f.footprint, (60, 55, 50), 1)
    for w in apt.walls:
        fr.rect(img, w.rect, WALL_RGB)
    for d in apt.doors:
        h = d.width / 2
        a, b = ((d.x - h, d.y), (d.x + h, d.y)) if d.axis == "x" else ((d.x, d.y - h), (d.x, d.y + h))
        cv2.line(img, fr.px(*a), fr.px(*b), DOOR_RGB, max(2, int(0.06 * fr.scale)))
    scale = max(0.3, min(0.6, fr.scale / 70))
    if furniture_labels:
        for f in apt.furniture:
            if f.solid and f.parts:
                x0, y0, x1, y1 = f.footprint
                _text(img, f.kind, fr.px((x0 + x1) / 2, (y0 + y1) / 2), 0.7 * scale, (70, 40, 20))
    for room in apt.rooms:
        x0, y0, x1, y1 = room.rect
        _text(img, room.kind, fr.px((x0 + x1) / 2, y1 - 0.35 if room.index else (y0 + y1) / 2), scale)
    if len(_BASE_CACHE) >= _BASE_CACHE_SIZE:
        _BASE_CACHE.pop(next(iter(_BASE_CACHE)))
    _BASE_CACHE[key] = (img, fr, apt)
    return img, fr


def draw_topdown(world_or_apt, robot_path=None, people_xy=None, target_index: int = 0, phase: str | None = None,
                 size: int = DEFAULT_SIZE, robot_yaw: float | None = None, furniture_labels: bool = False
                 ) -> np.ndarray:
    """(H, W, 3) uint8 RGB map: rooms (labelled), furniture, walls, doors, and overlays.

    ``world_or_apt``: an Apartment, or a World (then the robot path, robot heading and
    people default to the world's).  ``robot_path``: (T, 2) xy; ``people_xy``: (N, 2)
    or (N, 3) with yaw; ``target_index``: which person is the target (red)."""
    apt = world_or_apt
    if not isinstance(world_or_apt, Apartment):
        world = world_or_apt
        apt = world.apartment
        if robot_path is None:
            robot_path = world.robot_path
        if people_xy is None:
            people_xy = world.people_poses()
        if robot_yaw is None:
            robot_yaw = world.robot_pose()[2]
    base, fr = _base(apt, int(size), furniture_labels)
    img = base.copy()
    if people_xy is not None:
        pts = np.asarray(people_xy, dtype=float).reshape(-1, np.asarray(people_xy).shape[-1] if len(people_xy) else 2)
        r = max(3, int(round(PERSON_RADIUS_M * fr.scale)))
        order = [i for i in range(len(pts)) if i != target_index] + ([target_index] if target_index < len(pts) else [])
        for i in order:
            p = pts[i]
            rgb = TARGET_RGB if i == target_index else DISTRACTOR_RGB
            c = fr.px(p[0], p[1])
            cv2.circle(img, c, r, rgb, -1, cv2.LINE_AA)
            if i == target_index:
                cv2.circle(img, c, r + 3, rgb, 1, cv2.LINE_AA)
            if pts.shape[1] >= 3:
                cv2.line(img, c, fr.px(p[0] + 0.45 * math.cos(p[2]), p[1] + 0.45 * math.sin(p[2])), rgb, 2)
    if robot_path is not None and len(robot_path):
        path = np.asarray(robot_path, dtype=float).reshape(-1, 2)
        pix = np.array([fr.px(x, y) for x, y in path], np.int32)
        if len(pix) > 1:
            cv2.polylines(img, [pix], False, ROBOT_RGB, 2, cv2.LINE_AA)
        c = tuple(int(v) for v in pix[-1])
        cv2.circle(img, c, max(3, int(round(ROBOT_RADIUS_M * fr.scale))), ROBOT_RGB, 2, cv2.LINE_AA)
        if robot_yaw is not None:
            x, y = path[-1]
            cv2.line(img, c, fr.px(x + 0.6 * math.cos(robot_yaw), y + 0.6 * math.sin(robot_yaw)), ROBOT_RGB, 2)
    if phase:
        _text(img, f"phase: {phase}", (MARGIN_PX, 2 * MARGIN_PX), 0.55, PHASE_RGB.get(phase, (20, 20, 20)),
              centre=False)
    return img


def draw_apartment(apt: Apartment, size: int = 900, **overlays) -> np.ndarray:
    """A labelled picture of an apartment (furniture named), RGB uint8."""
    return draw_topdown(apt, size=size, furniture_labels=True, **overlays)


def with_title(img: np.ndarray, title: str, max_chars: int = 140) -> np.ndarray:
    """``img`` below a white bar holding ``title`` (cut to ``max_chars``), RGB uint8."""
    bar = np.full((28, img.shape[1], 3), 255, np.uint8)
    _text(bar, title[:max_chars], (6, 18), 0.45, centre=False)
    return np.vstack([bar, img])
