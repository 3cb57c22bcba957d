"""`ros2 run uesf_sim_bridge draw_apartment`: a generated apartment or an episode as a top-down PNG.

    draw_apartment --seed 3 --out apt.png
    draw_apartment --episode test/single/0 --out ep.png       # or --episode FILE.json

With ``--episode`` the picture shows the episode's people at their route starts,
the robot's start pose and the instruction as a title.  An episode file is
validated as the bridge does at start-up.  Exit code 2 on a bad ``--episode``
or an ``--out`` that cannot be written.

Plain Python; no rclpy.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from ..task import episodes
from ..viz.draw import draw_apartment, with_title
from ..world.layout import generate_apartment


def _episode_overlays(ref: str):
    """(apartment, overlays, title) of an episode given as split/setting/index or a JSON file."""
    p = Path(ref)
    if p.suffix == ".json" and p.exists():
        try:   # validated as the bridge does at start-up: finite, in range, buildable
            spec = episodes.EpisodeSpec.from_json(p.read_text(encoding="utf-8"))
            episodes.validate_episode(spec)
        except (OSError, ValueError) as exc:   # EpisodeError, UnicodeDecodeError are ValueErrors
            raise ValueError(f"{p}: {exc}") from None
    else:
        parts = ref.split("/")
        if len(parts) != 3 or not parts[2].isdigit():
            raise ValueError(f"--episode must be SPLIT/SETTING/INDEX (e.g. test/single/0) or a .json file, got {ref!r}")
        spec = episodes.generate_episode(parts[0], parts[1], int(parts[2]))
    apt = generate_apartment(spec.scene_seed)
    people = np.array([[q.route[0][0], q.route[0][1]] for q in spec.people])
    x, y, yaw = spec.robot_start
    return apt, dict(people_xy=people, robot_path=[(x, y)], robot_yaw=yaw), spec.instruction


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="draw_apartment", description="Draw a generated apartment (top-down PNG).")
    ap.add_argument("--seed", type=int, default=0, help="scene seed (ignored with --episode)")
    ap.add_argument("--rooms", type=int, default=None, help="number of rooms, 3-8 (default: from the seed)")
    ap.add_argument("--episode", default=None, help="draw an episode's scene, people and robot start: "
                                                     "SPLIT/SETTING/INDEX or an episode JSON file")
    ap.add_argument("--size", type=int, default=900, help="longer side of the picture in pixels")
    ap.add_argument("--out", required=True, help="output PNG path")
    args = ap.parse_args(argv)
    if args.size < 100:
        ap.error("--size must be at least 100 px")
    try:
        if args.episode:
            apt, overlays, title = _episode_overlays(args.episode)
        else:
            apt, overlays, title = generate_apartment(args.seed, args.rooms), {}, None
    except ValueError as e:
        print(f"draw_apartment: {e}", file=sys.stderr)
        return 2
    img = draw_apartment(apt, size=args.size, **overlays)
    if title:
        img = with_title(img, title)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        ok = cv2.imwrite(str(out), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    except cv2.error:   # no writer for the name's extension (a directory, no .png)
        ok = False
    if not ok:
        print(f"draw_apartment: could not write {out} (use a .png path in a writable folder)", file=sys.stderr)
        return 2
    kinds = ", ".join(r.kind for r in apt.rooms)
    print(f"{out}: seed {apt.seed}, {len(apt.rooms)} rooms ({kinds}), {img.shape[1]}x{img.shape[0]} px")
    return 0


if __name__ == "__main__":
    sys.exit(main())
