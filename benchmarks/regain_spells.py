"""Out-of-view spells in bench traces: how often a driver regains the target, and how it turns
when the target goes out of view (prints figures; not a test).

    python benchmarks/regain_spells.py outputs/trace-teacher outputs/trace-q14

Each argument is a ``bench --trace DIR`` directory (one CSV per episode).  A spell starts at a
step whose target is out of the camera's view (no line of sight, or the bearing outside the
+-45 deg field of view) after a step that showed it, and ends at the next step that shows it
again ("regained") or with the episode.  Per directory:

- spells per episode, the share regained, the median length in steps;
- over each spell's first second (10 steps): the mean turn rate towards the side the target was
  last seen on (rad/s; positive = towards it) and its share of positive steps, the mean speed;
- what started the spells: occlusion (line of sight blocked) or leaving the field of view.

In a follow-only episode the target is occluded about three times (the distance-servo teacher:
153 spells in 50 episodes), so the share regained decides the episode.
"""
from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import numpy as np

HALF_FOV_DEG = 45.0     # the camera's half horizontal field of view (task-and-metrics.md: 90 deg)
FIRST_STEPS = 10        # one second at 10 Hz


def spells(rows: list[dict]) -> list[dict]:
    """The out-of-view spells of one trace (rows as csv.DictReader gives them)."""
    seen = [bool(int(r["line_of_sight"])) and abs(float(r["target_bearing_deg"])) <= HALF_FOV_DEG for r in rows]
    out, t = [], 1
    while t < len(rows):
        if seen[t - 1] and not seen[t]:
            side = math.copysign(1.0, float(rows[t - 1]["target_bearing_deg"]))
            end = t
            while end < len(rows) and not seen[end]:
                end += 1
            first = rows[t:min(end, t + FIRST_STEPS)]
            out.append({"start": t, "length": end - t, "regained": end < len(rows),
                        "cause": "occluded" if not int(rows[t]["line_of_sight"]) else "off_cone",
                        "toward": [float(r["omega"]) * side for r in first], "v": [float(r["v"]) for r in first]})
            t = end
        t += 1
    return out


def summarise(directory: Path) -> dict:
    files = sorted(directory.glob("*.csv"))
    if not files:
        raise FileNotFoundError(f"{directory}: no trace CSVs (write them with bench --trace {directory})")
    found = []
    for f in files:
        with open(f, newline="") as fh:
            found += spells(list(csv.DictReader(fh)))
    toward = np.array([x for s in found for x in s["toward"]])
    speed = np.array([x for s in found for x in s["v"]])
    nan = float("nan")
    return {"directory": str(directory), "episodes": len(files), "spells": len(found),
            "regained": float(np.mean([s["regained"] for s in found])) if found else nan,
            "median_length": float(np.median([s["length"] for s in found])) if found else nan,
            "toward_mean": float(toward.mean()) if toward.size else nan,
            "toward_share": float((toward > 0).mean()) if toward.size else nan,
            "v_mean": float(speed.mean()) if speed.size else nan,
            "occluded": sum(s["cause"] == "occluded" for s in found),
            "off_cone": sum(s["cause"] == "off_cone" for s in found)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("traces", nargs="+", type=Path, help="bench --trace directories")
    args = p.parse_args(argv)
    print("| trace | episodes | spells / ep | regained | median length | omega towards last seen, first 1 s "
          "(share > 0) | v, first 1 s | occluded / off cone |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for d in args.traces:
        try:
            r = summarise(d)
        except (FileNotFoundError, KeyError, ValueError) as e:
            print(f"regain_spells: {d}: {e}", file=sys.stderr)
            return 2
        print(f"| {d} | {r['episodes']} | {r['spells'] / r['episodes']:.1f} | {r['regained']:.2f} | "
              f"{r['median_length']:.0f} | {r['toward_mean']:+.2f} rad/s ({r['toward_share']:.2f}) | "
              f"{r['v_mean']:.2f} m/s | {r['occluded']} / {r['off_cone']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
