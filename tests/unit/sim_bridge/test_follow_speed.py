"""benchmarks/follow_speed.py on a hand-made trace: only facing following steps count, binned
by distance, with the slope of v on the distance."""
from __future__ import annotations

import csv

import pytest

from helpers import load_benchmark

FIELDS = ("step", "stage", "facing", "target_distance_m", "v")


def test_speed_by_distance(tmp_path, capsys):
    fs = load_benchmark("follow_speed")
    # a driver with v = 1.5 (d - 1.6) while facing; a seek step and an unfaced step that break the law
    rows = [(0, 0, 1, 2.5, 0.0), (1, 1, 0, 2.5, 0.0)] + \
        [(i + 2, 1, 1, d, 1.5 * (d - 1.6)) for i, d in enumerate((1.7, 1.9, 2.0, 2.4, 2.8, 3.2))]
    with open(tmp_path / "a.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow(dict(zip(FIELDS, r)))
    r = fs.summarise(tmp_path)
    assert r["steps"] == 6 and r["slope"] == pytest.approx(1.5) and r["corr"] == pytest.approx(1.0)
    counts = [n for _, n in r["bins"]]
    assert counts == [0, 0, 1, 2, 1, 1, 1]                   # 1.8-2.2 holds 1.9 and 2.0
    assert r["bins"][3][0] == pytest.approx(1.5 * (1.95 - 1.6))
    assert fs.main([str(tmp_path)]) == 0 and "| 6 | 1.50 | 1.00 |" in capsys.readouterr().out
    assert fs.main([str(tmp_path / "none")]) == 2 and "no trace CSVs" in capsys.readouterr().err
