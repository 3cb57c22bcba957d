"""benchmarks/regain_spells.py on a hand-made trace: the spells, their cause and the turn towards
the side the target was last seen on."""
from __future__ import annotations

import csv
from pathlib import Path

import pytest

from helpers import load_benchmark

FIELDS = ("step", "v", "omega", "target_bearing_deg", "line_of_sight")


def _write(path: Path, rows) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS)
        w.writeheader()
        for i, (v, omega, bearing, los) in enumerate(rows):
            w.writerow({"step": i, "v": v, "omega": omega, "target_bearing_deg": bearing, "line_of_sight": los})


def test_spells_regained_and_lost(tmp_path, capsys):
    rs = load_benchmark("regain_spells")
    # seen on the left (+20 deg), occluded for 3 steps turning left, seen, then off the cone for good
    _write(tmp_path / "a.csv", [(0.5, 0.0, 20, 1), (0.4, 0.5, 20, 0), (0.4, 0.5, 30, 0), (0.4, -0.5, 30, 0),
                                (0.5, 0.0, -10, 1), (0.2, 1.0, -60, 1), (0.2, 1.0, -70, 1)])
    with open(tmp_path / "a.csv", newline="") as fh:
        found = rs.spells(list(csv.DictReader(fh)))
    assert [(s["start"], s["length"], s["regained"], s["cause"]) for s in found] == \
        [(1, 3, True, "occluded"), (5, 2, False, "off_cone")]
    assert found[0]["toward"] == [0.5, 0.5, -0.5]          # left is the last-seen side
    assert found[1]["toward"] == [-1.0, -1.0]              # last seen at -10 deg: turning left is away
    r = rs.summarise(tmp_path)
    assert r["spells"] == 2 and r["regained"] == 0.5 and r["occluded"] == 1 and r["off_cone"] == 1
    assert r["toward_share"] == pytest.approx(2 / 5)
    assert rs.main([str(tmp_path)]) == 0 and "| 1 | 2.0 | 0.50 |" in capsys.readouterr().out
    assert rs.main([str(tmp_path / "none")]) == 2 and "no trace CSVs" in capsys.readouterr().err
