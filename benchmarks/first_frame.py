"""An episode start as the bridge makes it: build the world, render its first frame (prints figures; not a test).

    python benchmarks/first_frame.py                     # 8 test episodes at 640 x 480, shared GL context
    python benchmarks/first_frame.py --renderer own      # each world's renderer with its own context (as before)

Per episode: the bridge core's SimEpisode (generate the apartment, build and compile the
MuJoCo model, place robot and people) and its first frame, which creates the world's
renderer.  With ``--renderer own`` every renderer is a plain ``mujoco.Renderer`` with a GL
context of its own; by default they share the thread's one context (uesf_sim_bridge.world.gl).
The process's first frame creates the shared context and pays what every episode paid before.
"""
from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402

from uesf_sim_bridge.ros.bridge_core import SimEpisode  # noqa: E402
from uesf_sim_bridge.task import episodes as ep  # noqa: E402
from uesf_sim_bridge.world import world as world_mod  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=8)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--renderer", choices=("shared", "own"), default="shared")
    a = p.parse_args(argv)
    if a.renderer == "own":
        world_mod.make_renderer = lambda model, h, w: mujoco.Renderer(model, height=h, width=w)
    build, first = [], []
    for i in range(a.episodes):
        spec = ep.generate_episode("test", "single", i)
        t0 = time.perf_counter()
        episode = SimEpisode(spec, (a.height, a.width))
        t1 = time.perf_counter()
        episode.frame()
        t2 = time.perf_counter()
        episode.close()
        build.append((t1 - t0) * 1e3)
        first.append((t2 - t1) * 1e3)
    print(f"{a.renderer} GL context, {a.width} x {a.height}, {a.episodes} test episodes, load average "
          f"{os.getloadavg()[0]:.1f}")
    print("  build the world [ms]: " + " ".join(f"{x:.0f}" for x in build))
    print("  first frame [ms]:     " + " ".join(f"{x:.0f}" for x in first))
    if len(first) > 1:
        print(f"  first frame after the first episode: median {statistics.median(first[1:]):.0f} ms, "
              f"max {max(first[1:]):.0f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
