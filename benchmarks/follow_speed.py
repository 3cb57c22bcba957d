"""In-view speed by target distance in bench traces: does a driver speed up when it falls behind?
(prints figures; not a test).

    python benchmarks/follow_speed.py outputs/trace-teacher outputs/trace-q19

Each argument is a ``bench --trace DIR`` directory (one CSV per episode).  Over the following
phase's steps that face the target (the spec's facing: within +-30 deg, line of sight), per
directory:

- the mean commanded v in bins of the target distance (the step count in brackets);
- the least-squares slope of v on the distance (m/s per m) and their correlation.

The distance-servo teachers command 1.5 (d - 1.6) m/s; their slope over their own states is
about 0.7-0.8.  A learnt policy whose distance estimate is noisy regresses towards the mean
speed: its slope is lower, and a walking target pulls away from it.
"""
from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

EDGES_M = (1.0, 1.4, 1.8, 2.2, 2.6, 3.0)   # distance bins; the last one is open (> 3.0 m)


def facing_steps(rows: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """(distance m, v m/s) of the following-phase steps that face the target."""
    keep = [r for r in rows if r["stage"] == "1" and r["facing"] == "1"]
    return (np.array([float(r["target_distance_m"]) for r in keep]), np.array([float(r["v"]) for r in keep]))


def summarise(directory: Path) -> dict:
    files = sorted(directory.glob("*.csv"))
    if not files:
        raise FileNotFoundError(f"{directory}: no trace CSVs (write them with bench --trace {directory})")
    d, v = [], []
    for f in files:
        with open(f, newline="") as fh:
            a, b = facing_steps(list(csv.DictReader(fh)))
        d.append(a)
        v.append(b)
    d, v = np.concatenate(d), np.concatenate(v)
    bins = np.digitize(d, EDGES_M)              # 0: < 1.0 m, k: [EDGES_M[k-1], EDGES_M[k]), last: > 3.0
    nan = float("nan")
    table = [(float(v[bins == k].mean()) if (bins == k).any() else nan, int((bins == k).sum()))
             for k in range(len(EDGES_M) + 1)]
    several = d.size > 1 and np.ptp(d) > 0
    return {"directory": str(directory), "episodes": len(files), "steps": int(d.size), "bins": table,
            "slope": float(np.polyfit(d, v, 1)[0]) if several else nan,
            "corr": float(np.corrcoef(d, v)[0, 1]) if several and np.ptp(v) > 0 else nan}


def _labels() -> list[str]:
    e = EDGES_M
    return [f"< {e[0]:.1f}"] + [f"{a:.1f}-{b:.1f}" for a, b in zip(e, e[1:])] + [f"> {e[-1]:.1f}"]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("traces", nargs="+", type=Path, help="bench --trace directories")
    args = p.parse_args(argv)
    print("| trace | facing steps | slope of v on distance | corr | " + " | ".join(f"v at {b} m" for b in _labels())
          + " |")
    print("| --- " * (4 + len(EDGES_M) + 1) + "|")
    for d in args.traces:
        try:
            r = summarise(d)
        except (FileNotFoundError, KeyError, ValueError) as e:
            print(f"follow_speed: {d}: {e}", file=sys.stderr)
            return 2
        cells = " | ".join(f"{m:.2f} ({n})" if n else "-" for m, n in r["bins"])
        print(f"| {d} | {r['steps']} | {r['slope']:.2f} | {r['corr']:.2f} | {cells} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
