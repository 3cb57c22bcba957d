"""Free labels from the simulator, per camera frame, for perception pretraining.

model.md ("Training on a CPU"): the tiny towers are first trained on single
frames against dense labels the MuJoCo world gives for free.  Per frame, on the
policy's patch grid (8 x 8 patches of 16 x 16 px at 128 px):

* ``patch_class`` (G, G) uint8: the majority class of the patch's pixels
  (CLASS_NAMES: void, floor, wall, ceiling, each furniture kind, person), except
  that a patch a person covers by PERSON_MIN_FRACTION is a person patch;
* ``patch_person`` (G, G) int8: for person patches the index of the person who
  covers most of it (0 = the target, the episode's people order), else -1; the
  person's attributes (people.ATTRIBUTE_SPACE) come from the episode spec;
* ``patch_depth`` (G, G) float16: mean depth [m] along the optical axis;
* ``target_visible`` bool, ``target_bearing`` [rad, left positive] and
  ``target_distance`` [m] of the target's torso centre from the camera
  (visible = inside the HFOV, unblocked, within teacher.TeacherConfig.see_range).

Plain Python + numpy; no rclpy.
"""
from __future__ import annotations

import math

import numpy as np

from ..task.metrics import bearing, observe
from ..world.furniture import FOOTPRINT
from .teacher import TeacherConfig, in_camera_view

GRID = 8  # patches per side: the tiny preset's 8 x 8 aligned grid
FURNITURE_KINDS = tuple(sorted({*FOOTPRINT, "dining table", "rug"}))
CLASS_NAMES = ("void", "floor", "wall", "ceiling", *FURNITURE_KINDS, "person")
CLASS_INDEX = {name: i for i, name in enumerate(CLASS_NAMES)}
PERSON_CLASS = CLASS_INDEX["person"]
PERSON_MIN_FRACTION = 0.2   # share of a patch's pixels that makes it a person patch
FRAME_LABELS = ("patch_class", "patch_person", "patch_depth", "target_visible", "target_bearing",
                "target_distance")


def _geom_tables(world) -> tuple[np.ndarray, np.ndarray]:
    """(ngeom,) class index and (ngeom,) person index (-1 = none) of every geom, by name."""
    m = world.model
    cls = np.zeros(m.ngeom, dtype=np.int64)
    person = np.full(m.ngeom, -1, dtype=np.int64)
    furniture = world.apartment.furniture
    for g in range(m.ngeom):
        name = m.geom(g).name
        if name.startswith("person"):
            i = int(name[len("person"):].split("/", 1)[0])
            cls[g], person[g] = PERSON_CLASS, i
        elif name.startswith("apartment/floor"):
            cls[g] = CLASS_INDEX["floor"]
        elif name.startswith("apartment/wall"):
            cls[g] = CLASS_INDEX["wall"]
        elif name == "apartment/ceiling":
            cls[g] = CLASS_INDEX["ceiling"]
        elif name.startswith("apartment/f"):
            idx = name[len("apartment/f"):].split("_", 1)[0]
            if idx.isdigit() and int(idx) < len(furniture):
                cls[g] = CLASS_INDEX.get(furniture[int(idx)].kind, 0)
    return cls, person


class FrameLabeler:
    """Labels of the frame ``world.render()`` shows now (call right after it)."""

    def __init__(self, world, grid: int = GRID, see_range: float = TeacherConfig.see_range):
        self.world = world
        self.grid = int(grid)
        self.see_range = float(see_range)
        self._cls, self._person = _geom_tables(world)
        h, w = world.image_size
        if h % self.grid or w % self.grid:
            raise ValueError(f"image {w}x{h} does not split into {self.grid}x{self.grid} patches")
        rows = np.arange(h)[:, None] * self.grid // h
        cols = np.arange(w)[None, :] * self.grid // w
        self._patch = (rows * self.grid + cols).ravel()             # (H*W,) patch index of each pixel
        self._n_people = max(1, len(world.people_poses()))

    def __call__(self) -> dict[str, np.ndarray]:
        geom, depth = self.world.render_labels()
        g = geom.ravel()
        seen = g >= 0
        cls = np.where(seen, self._cls[np.clip(g, 0, None)], 0)                  # (H*W,)
        per = np.where(seen, self._person[np.clip(g, 0, None)], -1)
        n_cls, n_patch = len(CLASS_NAMES), self.grid * self.grid
        counts = np.bincount(self._patch * n_cls + cls, minlength=n_patch * n_cls).reshape(n_patch, n_cls)
        patch_class = counts.argmax(axis=1)
        # People are thin at following distance (~14 px of a 16 px patch at 2 m): a patch is a
        # person patch once PERSON_MIN_FRACTION of it shows one, whatever fills the rest.
        person_px = counts[:, PERSON_CLASS]
        patch_class[person_px >= PERSON_MIN_FRACTION * counts.sum(axis=1)] = PERSON_CLASS
        pc = np.bincount(self._patch[per >= 0] * self._n_people + per[per >= 0],
                         minlength=n_patch * self._n_people).reshape(n_patch, self._n_people)
        patch_person = np.where(patch_class == PERSON_CLASS, pc.argmax(axis=1), -1)
        d = np.bincount(self._patch, weights=depth.ravel(), minlength=n_patch) / \
            np.bincount(self._patch, minlength=n_patch)
        pose = self.world.robot_pose()
        obs = observe(self.world)
        torso = obs.target_torso
        cam = self.world.camera_pose()[0]
        cam_pose = (float(cam[0]), float(cam[1]), float(pose[2]))
        shape = (self.grid, self.grid)
        return {"patch_class": patch_class.reshape(shape).astype(np.uint8),
                "patch_person": patch_person.reshape(shape).astype(np.int8),
                "patch_depth": d.reshape(shape).astype(np.float16),
                "target_visible": np.bool_(in_camera_view(self.world, pose, torso, obs.line_of_sight,
                                                          self.see_range)),
                "target_bearing": np.float32(bearing(cam_pose, torso[:2])),
                "target_distance": np.float32(math.hypot(torso[0] - cam_pose[0], torso[1] - cam_pose[1]))}


def stack_labels(per_frame: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Per-frame label dicts -> one (T, ...) array per label."""
    return {k: np.stack([f[k] for f in per_frame]) for k in FRAME_LABELS} if per_frame else {}
