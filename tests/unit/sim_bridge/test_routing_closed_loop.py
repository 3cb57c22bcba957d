"""benchmarks/routing_closed_loop.py: the router's accuracy, switch delay and false switches from
hand-made traces, and a real closed-loop trace of the shipped dual-td default (bench --trace
writes its router weight per step)."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from helpers import load_benchmark


def _write(path: Path, stages, p_follow) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=("step", "stage", "p_follow"))
        w.writeheader()
        for i, (z, p) in enumerate(zip(stages, p_follow)):
            w.writerow({"step": i, "stage": z, "p_follow": "" if p is None else p})


def test_accuracy_switch_delay_and_false_switches(tmp_path, capsys):
    rc = load_benchmark("routing_closed_loop")
    d = tmp_path / "dual-td-single"
    # found at step 3, the router follows from step 5 (delay 2); one false switch at step 1
    _write(d / "a.csv", [0, 0, 0, 1, 1, 1, 1], [0.1, 0.7, 0.2, 0.3, 0.4, 0.9, 0.8])
    # found at step 2, the router never switches
    _write(d / "b.csv", [0, 0, 1, 1], [0.1, 0.1, 0.2, 0.2])
    # never found
    _write(d / "c.csv", [0, 0, 0], [0.2, 0.2, 0.2])
    traces = [rc.read_trace(f) for f in sorted(d.glob("*.csv"))]
    s = rc.summarise(traces)
    assert (s["episodes"], s["steps"], s["found"]) == (3, 14, 2)
    assert s["switch_delay_median"] == 2 and (s["switched"], s["never_switched"]) == (1, 1)
    assert s["false_switch"] == pytest.approx(1 / 8)               # 8 seek steps, one above 0.5
    assert s["acc_seek"] == pytest.approx(7 / 8) and s["acc_follow"] == pytest.approx(2 / 6)
    lags, mean, count = rc.aligned_mean(traces, 2, 3)
    assert lags.tolist() == [-2, -1, 0, 1, 2] and count.tolist() == [2, 2, 2, 2, 1]
    assert mean[2] == pytest.approx((0.3 + 0.2) / 2)
    assert rc.main([str(d), "--png", str(tmp_path / "r.png")]) == 0
    out = capsys.readouterr().out
    assert "| dual-td-single | 3 | 2 | 0.64 / 0.88 / 0.33 | 0.12 | 2 (1 switched) | 1 |" in out
    assert (tmp_path / "r.png").stat().st_size > 1000
    # a single head's traces have no router weights: one clear error
    _write(tmp_path / "single" / "a.csv", [0, 1], [None, None])
    with pytest.raises(SystemExit) as exit_:
        rc.main([str(tmp_path / "single")])
    assert exit_.value.code == 2 and "no trace with router weights" in capsys.readouterr().err


def test_bench_trace_records_the_router_of_the_shipped_dual_td(tmp_path):
    from uesf_sim_bridge.cli.bench import main
    rc = load_benchmark("routing_closed_loop")
    out, trace = tmp_path / "d.json", tmp_path / "trace"
    assert main(["--split", "test", "--setting", "single", "--episodes", "1", "--policy", "default",
                 "--seek-budget", "15", "--follow-steps", "10", "--json", str(out), "--trace", str(trace),
                 "--no-progress"]) == 0
    ep = json.loads(out.read_text())["per_episode"][0]
    t = rc.read_trace(Path(ep["trace"]))
    assert t is not None and len(t["p_follow"]) == ep["steps"]
    assert ((t["p_follow"] >= 0) & (t["p_follow"] <= 1)).all() and t["p_follow"].std() > 0
    # the expert has no router: its trace's column is empty
    assert main(["--split", "test", "--setting", "single", "--episodes", "1", "--policy", "expert",
                 "--seek-budget", "5", "--follow-steps", "5", "--json", str(tmp_path / "e.json"),
                 "--trace", str(tmp_path / "etrace"), "--no-progress"]) == 0
    assert all(rc.read_trace(f) is None for f in (tmp_path / "etrace").glob("*.csv"))
