"""World figures (prints figures; not a test).

    python benchmarks/bench_world.py                  # pinned to CPU core 0
    python benchmarks/bench_world.py --steps 300 --scenes 5 --people 6

Measures, on one core:
  * episode build time: generate_apartment + World (MjSpec attach + compile);
  * control steps per second WITHOUT rendering, WITH rendering at 128x128 (the
    policy input; goal >= 200/s) and at 640x480;
  * grid figures: a full distance field, and one shortest_path query (what the
    expert pays per step when it replans).
The robot drives a wandering command; people walk their routes.
"""
from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import numpy as np  # noqa: E402

from uesf_sim_bridge.world.layout import generate_apartment  # noqa: E402
from uesf_sim_bridge.world.people import sample_attributes  # noqa: E402
from uesf_sim_bridge.world.world import PEOPLE_CLEARANCE, PersonSpec, World  # noqa: E402

SCENE_SEED0 = 1000       # scenes measured: SCENE_SEED0 .. SCENE_SEED0 + scenes - 1


def make_world(seed: int, n_people: int, image_size=(128, 128), timings: dict | None = None) -> World:
    apt = generate_apartment(seed)
    t0 = time.perf_counter()
    grid = apt.occupancy(0.1, PEOPLE_CLEARANCE)
    rng = np.random.default_rng(seed)
    people = []
    for i in range(n_people):
        a, b = grid.random_free_point(rng), grid.random_free_point(rng)
        route = grid.shortest_path(a, b)
        if len(route) < 2:
            route = np.array([a, a])
        people.append(PersonSpec(sample_attributes(rng), route.tolist(), float(rng.uniform(0.6, 1.1)), i))
    robot_grid = apt.occupancy(0.1, 0.3)
    x, y = robot_grid.random_free_point(rng, apt.rooms[apt.hub])
    t1 = time.perf_counter()
    world = World(apt, people, robot_start=(x, y, float(rng.uniform(-math.pi, math.pi))), image_size=image_size)
    if timings is not None:
        timings.setdefault("routes", []).append(1000 * (t1 - t0))
        timings.setdefault("world", []).append(1000 * (time.perf_counter() - t1))
    return world


def rate(world: World, steps: int, size) -> tuple[float, float]:
    """(steps per wall-clock second, steps per CPU second of this process) for step +
    optional render at size (W, H).  The CPU figure is what a dedicated core gives; the
    wall figure drops when other processes share the core."""
    t, c = time.perf_counter(), time.process_time()
    for k in range(steps):
        world.step(0.8, 1.2 * math.sin(0.05 * k))
        if size is not None:
            world.render(*size)
    return steps / (time.perf_counter() - t), steps / max(time.process_time() - c, 1e-9)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=5, help="scenes to average over")
    ap.add_argument("--steps", type=int, default=500, help="control steps per scene and mode")
    ap.add_argument("--people", type=int, default=4, help="people per world (target + distractors)")
    ap.add_argument("--no-pin", action="store_true", help="do not pin the process to CPU core 0")
    args = ap.parse_args(argv)
    if not args.no_pin and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {0})
    print(f"bench_world: {args.scenes} scenes, {args.people} people, {args.steps} steps per mode, "
          f"cpu affinity {sorted(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else '?'}, "
          f"MUJOCO_GL={os.environ['MUJOCO_GL']}, load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cpus "
          "(figures drop when other processes share the core)")

    builds_apt, geoms, timings = [], [], {}
    modes = {"no render": None, "render 128x128": (128, 128), "render 640x480": (640, 480)}
    rates = {m: [] for m in modes}
    cpu_rates = {m: [] for m in modes}
    field_ms, path_ms = [], []
    for s in range(args.scenes):
        seed = SCENE_SEED0 + s
        t0 = time.perf_counter()
        generate_apartment(seed)
        t1 = time.perf_counter()
        world = make_world(seed, args.people, timings=timings)
        builds_apt.append(1000 * (t1 - t0))
        geoms.append(world.model.ngeom)
        world.render()      # GL context creation is a one-off per world, not a step cost
        world.render(640, 480)
        for name, size in modes.items():
            steps = args.steps if size != (640, 480) else max(args.steps // 5, 20)
            wall, cpu = rate(world, steps, size)
            rates[name].append(wall)
            cpu_rates[name].append(cpu)
        grid = world.robot_grid
        rng = np.random.default_rng(seed)
        for _ in range(20):
            a, b = grid.random_free_point(rng), grid.random_free_point(rng)
            grid._cache.clear()
            t = time.perf_counter()
            grid.distance_field(b)
            field_ms.append(1000 * (time.perf_counter() - t))
            t = time.perf_counter()
            grid.shortest_path(a, b, method="astar")    # one query, no field
            path_ms.append(1000 * (time.perf_counter() - t))
        world.close()

    med = statistics.median
    tw = timings["world"]
    print(f"episode build (median): generate_apartment {med(builds_apt):.1f} ms; World() = MjSpec "
          f"attach + compile + {args.people} avatars {med(tw):.1f} ms (max {max(tw):.1f}); "
          f"{med(geoms):.0f} geoms  [people routes for the bench: {med(timings['routes']):.1f} ms]")
    for name in modes:
        r, rc = rates[name], cpu_rates[name]
        print(f"control steps/s, {name:15s}: {med(r):7.1f} wall (min {min(r):.1f}, max {max(r):.1f}); "
              f"{med(rc):7.1f} per CPU-second (min {min(rc):.1f})")
    print(f"grid {grid.shape[1]}x{grid.shape[0]} cells: distance field {med(field_ms):.2f} ms, "
          f"one shortest_path(method='astar') query {med(path_ms):.2f} ms (median, "
          f"p90 {np.percentile(path_ms, 90):.2f} ms) between random free points")
    print(f"load average at the end: {os.getloadavg()[0]:.2f}")
    goal = 200.0
    ok_wall = med(rates["render 128x128"]) >= goal
    ok_cpu = med(cpu_rates["render 128x128"]) >= goal
    print(f"goal >= {goal:.0f} steps/s with rendering at 128 px on one core: "
          f"{'met' if ok_cpu else 'NOT met'} per CPU-second, {'met' if ok_wall else 'NOT met'} in wall-clock time")
    return 0


if __name__ == "__main__":
    sys.exit(main())
