"""Episode videos: the robot camera beside a top-down map (walls, people, target, path, phase).

    vid = EpisodeVideo(path, world)     # .mp4 (cv2 mp4v) or .gif (Pillow)
    vid.add(world.render(), phase="seek")
    vid.close()

The top-down map is ``draw.draw_topdown``; a world it cannot draw (a TypeError)
gets the occupancy grid drawn here (``TopDown``).

Plain Python (cv2, numpy, Pillow); no rclpy.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from .draw import draw_topdown

FPS = 10                       # the control rate: one video frame per step
MAP_PX = 256                   # height of the top-down panel [px]
PANEL_H = 256                  # both panels are scaled to this height
COLOR_FREE = (235, 235, 235)   # RGB
COLOR_WALL = (60, 60, 60)
COLOR_TARGET = (220, 30, 30)
COLOR_DISTRACTOR = (40, 90, 220)
COLOR_ROBOT = (20, 160, 60)
COLOR_PATH = (20, 160, 60)
PHASE_COLORS = {"seek": (230, 150, 0), "follow": (20, 160, 60)}


def _resize_h(img: np.ndarray, h: int) -> np.ndarray:
    w = max(1, int(round(img.shape[1] * h / img.shape[0])))
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_NEAREST)


class TopDown:
    """Draws the apartment grid with people, robot and its path (RGB uint8)."""

    def __init__(self, world):
        self.world = world
        apt = getattr(world, "apartment", None) or getattr(world, "apt")
        self.grid = apt.occupancy(resolution=0.05, inflate=0.0)
        base = np.where(self.grid.free[..., None], np.array(COLOR_FREE, np.uint8),
                        np.array(COLOR_WALL, np.uint8)).astype(np.uint8)   # (H, W, 3), row = y
        self.scale = MAP_PX / base.shape[0]
        self.base = _resize_h(base[::-1], MAP_PX)     # flip: +y up in the picture
        self.path: list[tuple[int, int]] = []

    def _px(self, x: float, y: float) -> tuple[int, int]:
        r, c = self.grid.world_to_cell(x, y)
        return (int(c * self.scale), int((self.grid.shape[0] - 1 - r) * self.scale))

    def draw(self) -> np.ndarray:
        img = self.base.copy()
        rx, ry, ryaw = self.world.robot_pose()
        self.path.append(self._px(rx, ry))
        if len(self.path) > 1:
            cv2.polylines(img, [np.array(self.path, np.int32)], False, COLOR_PATH, 1)
        for k, (px, py, _) in enumerate(np.asarray(self.world.people_poses())):
            color = COLOR_TARGET if k == 0 else COLOR_DISTRACTOR
            cv2.circle(img, self._px(px, py), max(3, int(0.25 / 0.05 * self.scale)), color, -1)
        c = self._px(rx, ry)
        cv2.circle(img, c, max(3, int(0.25 / 0.05 * self.scale)), COLOR_ROBOT, 2)
        tip = self._px(rx + 0.5 * np.cos(ryaw), ry + 0.5 * np.sin(ryaw))
        cv2.line(img, c, tip, COLOR_ROBOT, 2)
        return img


class EpisodeVideo:
    """Camera view | top-down map, one frame per control step, written on close()."""

    def __init__(self, path: str | Path, world):
        self.path = Path(path)
        if self.path.suffix.lower() not in (".mp4", ".gif"):
            raise ValueError(f"video path must end in .mp4 or .gif, got {self.path.name}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.world = world
        self._external = draw_topdown
        self._topdown = None
        self.frames: list[np.ndarray] = []

    def _map(self, phase: str = "") -> np.ndarray:
        if self._external is not None:
            try:
                return np.asarray(self._external(self.world, phase=phase or None), dtype=np.uint8)
            except TypeError:
                self._external = None
                self._topdown = TopDown(self.world)
        return self._topdown.draw()

    def add(self, camera_rgb: np.ndarray, phase: str = "") -> None:
        cam = _resize_h(np.asarray(camera_rgb, dtype=np.uint8), PANEL_H)
        top = _resize_h(self._map(phase)[..., :3], PANEL_H)
        frame = np.concatenate([cam, top], axis=1)
        if phase:
            color = PHASE_COLORS.get(phase, (255, 255, 255))
            cv2.putText(frame, phase, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, color, 2)
        self.frames.append(frame)

    def close(self) -> Path | None:
        if not self.frames:
            return None
        if self.path.suffix.lower() == ".gif":
            from PIL import Image
            imgs = [Image.fromarray(f) for f in self.frames]
            imgs[0].save(self.path, save_all=True, append_images=imgs[1:],
                         duration=int(1000 / FPS), loop=0)
        else:
            h, w = self.frames[0].shape[:2]
            out = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), FPS, (w, h))
            if not out.isOpened():
                raise RuntimeError(f"cannot open a video writer for {self.path}")
            for f in self.frames:
                out.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
            out.release()
        self.frames = []
        return self.path
