"""A short soak of the whole stack (benchmarks/soak.py): bridge (realtime), policy
node, collision monitor and recorder as processes over real DDS.  The figures
(RSS growth, tick jitter) are printed by the benchmark; here: everything keeps
running, stops cleanly, and the bag holds every stamped message published."""
import json
import subprocess
import sys

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.sim, pytest.mark.slow]


def test_short_soak_records_everything_and_stops_cleanly(repo_root, tmp_path):
    out = tmp_path / "soak.json"
    proc = subprocess.run([sys.executable, str(repo_root / "benchmarks/soak.py"), "--minutes",
                           "0.25", "--warmup", "2", "--json", str(out), "--keep", str(tmp_path / "run")],
                          capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    res = json.loads(out.read_text())
    assert res["bag_opens"], res["bag_error"]
    assert res["exit_codes"] == {"bridge": 0, "policy": 0, "monitor": 0, "record": 0}
    for topic, c in res["recorded_vs_published"].items():
        # every stamp a second, independent subscriber received is in the bag (that
        # subscriber is the lower bound: a slow reader can lose KEEP_LAST samples)
        assert c["published"] > 0 and c["missing"] == 0, (topic, c)
        assert c["recorded"] >= c["published"], (topic, c)
    assert res["tick_ms"]["n"] > 0 and res["frame_ms"]["n"] > 0   # the policy drove through the monitor
    for late in res["late_ticks"]:                       # each late tick says whether the world ran
        assert late["ms"] > 150.0 and late["camera_gap_ms"] > 0
    assert res["rates_hz"]["/cmd_vel"] > 0
    assert all(len(points) >= 2 for points in res["rss_mb_series"].values())   # start and end at least
