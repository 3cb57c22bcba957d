"""What each of a student's limitations costs the distance-servo teacher in closed loop (prints
figures; not a test).

    python benchmarks/teacher_limits.py --variants none gain slow blind momentum --episodes 50

The follow-only benchmark (first N test episodes, single person) with
``teacher-servo-d`` changed in one way at a time, each a limitation measured in
a trained policy (docs/reports/2026-12-20-distance-servo-teacher.md):

- ``none``: the teacher as it is (the bench's ``--policy teacher-servo-d``);
- ``gain``: turn gain k_omega 3.0 -> 2.0 (a student turns at about 0.66 of the
  teacher's gain in view);
- ``slow``: every forward speed x 0.7 (a student's speed far behind the target);
- ``blind``: no memory once the target is out of view: stand and turn at
  1 rad/s towards the side it was last seen on (what a policy that has learnt
  nothing from its history can do);
- ``momentum``: out of view, repeat the last command given in view (what a
  policy that copies the motion its history shows does);
- ``camera``: ``TeacherConfig(regain="camera")``, a regain that never reads the
  target's position out of view (the last sighting carried on at its last seen
  velocity, then a turn towards where it was walking): what a policy with a
  perfect memory of its frames could do;
- ``direct``: ``camera`` with a straight line to the carried-on last sighting
  instead of the map path around the walls (a turn that the sighting's bearing
  alone explains).

Rendering is off (the teacher reads the simulator, not the frames), so the
figures do not depend on the machine's load; results are deterministic.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from uesf_sim_bridge.cli.bench import BenchConfig, ExpertPolicy, run_episode  # noqa: E402
from uesf_sim_bridge.expert import teacher as tm  # noqa: E402
from uesf_sim_bridge.task import episodes as ep  # noqa: E402
from uesf_sim_bridge.task import modes  # noqa: E402
from uesf_sim_bridge.task.metrics import EpisodeLimitsConfig, bearing, wilson_interval  # noqa: E402

VARIANTS = ("none", "gain", "slow", "blind", "momentum", "camera", "direct")
LOW_TURN_GAIN = 2.0       # rad/s per rad (the teacher's k_omega is 3.0)
SLOW_FACTOR = 0.7
BLIND_TURN_RAD_S = 1.0


class LimitedTeacher(tm.DistanceServoTeacher):
    """DistanceServoTeacher with one limitation (module doc)."""

    def __init__(self, world, spec, variant: str, **kwargs):
        config = tm.distance_servo_config()
        if variant == "gain":
            config.k_omega = LOW_TURN_GAIN
        if variant in ("camera", "direct"):
            kwargs["teacher_config"] = tm.TeacherConfig(regain="camera")
        super().__init__(world, spec, config=config, **kwargs)
        self.variant = variant
        if variant == "direct":      # the straight line to the goal, not the map path around the walls
            self._path = lambda pose, goal: np.array([pose[:2], goal], dtype=float)
        self._side = 1.0                  # the side the target was last seen on
        self._last_in_view = (0.0, 0.0)   # the last command given with the target in view

    def act(self) -> tuple[float, float]:
        v, omega = super().act()
        if self.variant == "slow" and v > 0.0:
            v *= SLOW_FACTOR
        elif self.variant == "blind":
            if self.visible:
                target = np.asarray(self.world.people_poses())[0]
                self._side = 1.0 if bearing(tuple(self.world.robot_pose()), target[:2]) >= 0.0 else -1.0
            else:
                v, omega = 0.0, BLIND_TURN_RAD_S * self._side
        elif self.variant == "momentum":
            if self.visible:
                self._last_in_view = (v, omega)
            else:
                v, omega = self._last_in_view
        return v, omega


class LimitedTeacherPolicy(ExpertPolicy):
    def __init__(self, variant: str):
        self.variant = variant
        self.name = f"teacher-servo-d/{variant}"

    def _make(self, world, spec, limits: EpisodeLimitsConfig):
        return LimitedTeacher(world, spec, self.variant, follow_steps=limits.follow_steps,
                              found_at=0 if limits.follow_only else None)


def run_variant(variant: str, episodes: int, start: int = 0) -> dict:
    from tqdm import tqdm
    limits = modes.limits_for("follow", EpisodeLimitsConfig())
    results = []
    for i in tqdm(range(start, start + episodes), desc=variant, unit="ep", file=sys.stderr):
        spec = modes.follow_variant(ep.generate_episode("test", "single", i))
        opts = BenchConfig(image_size=(32, 32), limits=limits)
        results.append(run_episode(spec, LimitedTeacherPolicy(variant), opts))
    k = sum(r["outcome"] == "success" for r in results)
    outcomes = {o: sum(r["outcome"] == o for r in results) for o in sorted({r["outcome"] for r in results})}
    return {"variant": variant, "episodes": episodes, "start": start, "tsr": k / episodes,
            "tsr_ci95": list(wilson_interval(k, episodes)), "cr": outcomes.get("collision", 0) / episodes,
            "outcomes": outcomes, "per_episode": results}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--variants", nargs="+", choices=VARIANTS, default=list(VARIANTS))
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--start", type=int, default=0)
    p.add_argument("--json", default="outputs/teacher_limits.json")
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error("--episodes must be >= 1")
    rows = []
    print("| variant | TSR [95% CI] | CR | outcomes | n |")
    print("| --- | --- | --- | --- | --- |")
    for variant in args.variants:
        r = run_variant(variant, args.episodes, args.start)
        rows.append(r)
        lo, hi = r["tsr_ci95"]
        outcomes = ", ".join(f"{n} {o}" for o, n in r["outcomes"].items())
        print(f"| {variant} | {r['tsr']:.2f} [{lo:.2f}, {hi:.2f}] | {r['cr']:.2f} | {outcomes} | {r['episodes']} |",
              flush=True)
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(rows, indent=1, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
