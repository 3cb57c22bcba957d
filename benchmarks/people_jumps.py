"""People's per-step displacement while a simulator driver follows: steps beyond walking.

    python benchmarks/people_jumps.py [--driver teacher-servo-r] [--episodes 12] [--start 0] [--steps 200] [--over 0.2]

Runs the first N follow-only test episodes (single) with a driver of
``teacher.DRIVERS`` and prints every step where a person moved more than
--over metres in one control step (walking is at most 1.1 m/s, 0.11 m per
step), with the person's distance from the robot.  The 2026-12-21
teacher-horizon report found the sidestep rule's jumps (up to 0.8 m) this way.
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from uesf_sim_bridge.cli.bench import select_specs
from uesf_sim_bridge.expert.teacher import DRIVERS
from uesf_sim_bridge.task import episodes as ep
from uesf_sim_bridge.task import modes


def jumps(driver: str, episodes: int, steps: int, over: float,
          start: int = 0) -> list[tuple[str, int, int, float, float]]:
    """(episode id, step, person, displacement [m], distance from the robot [m]) of every jump."""
    out = []
    for spec in modes.specs_for("follow", select_specs("test", "single", episodes, start, None)):
        world = ep.build_world(spec, image_size=(32, 32))
        try:
            drv = DRIVERS[driver](world, spec, follow_steps=steps, found_at=0)
            prev = np.asarray(world.people_poses(), dtype=float)[:, :2].copy()
            for k in range(steps):
                world.step(*drv.act())
                now = np.asarray(world.people_poses(), dtype=float)[:, :2]
                moved = np.linalg.norm(now - prev, axis=1)
                robot = np.asarray(world.robot_pose()[:2], dtype=float)
                out += [(spec.episode_id, k, int(i), float(moved[i]), float(np.linalg.norm(now[i] - robot)))
                        for i in np.flatnonzero(moved > over)]
                prev = now.copy()
        finally:
            world.close()
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--driver", default="teacher-servo-r", choices=tuple(DRIVERS))
    p.add_argument("--episodes", type=int, default=12)
    p.add_argument("--start", type=int, default=0, help="first test episode index")
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--over", type=float, default=0.2, help="report steps longer than this [m]")
    a = p.parse_args(argv)
    found = jumps(a.driver, a.episodes, a.steps, a.over, a.start)
    print(f"{len(found)} steps over {a.over} m in {a.episodes} follow-only episodes driven by {a.driver}")
    for eid, k, i, d, r in found:
        print(f"  {eid} step {k} person {i}: {d:.2f} m, {r:.2f} m from the robot")
    return 0


if __name__ == "__main__":
    sys.exit(main())
