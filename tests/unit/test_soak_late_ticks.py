"""benchmarks/soak.py's late-tick split: a late command around a pause of the camera is the world's
(the bridge built the next episode), one while frames kept coming is the controller's."""
from __future__ import annotations

import pytest

from helpers import load_benchmark


def test_late_ticks_are_split_by_the_camera_around_them():
    soak = load_benchmark("soak")
    ticks = [0.0, 0.1, 0.2, 0.6, 0.7, 1.2]                       # two gaps over 150 ms
    frames = [0.05, 0.15, 0.55, 0.65, 0.75, 0.85, 0.95, 1.05, 1.15]  # a 400 ms pause, then every 100 ms
    (a0, ms0, cam0), (a1, ms1, cam1) = soak.late_gaps(ticks, frames)
    assert (a0, a1) == (0.2, 0.7) and ms0 == pytest.approx(400) and ms1 == pytest.approx(500)
    assert cam0 == pytest.approx(400) and cam1 == pytest.approx(100)
    stats = soak.gap_stats(ticks)
    assert stats["n"] == 5 and stats["over_150ms"] == 2 and stats["max"] == pytest.approx(500)


def test_a_late_tick_is_put_down_to_an_episode_start_only_near_one():
    soak = load_benchmark("soak")
    starts = [0.25, 5.0]
    assert soak.spans_episode_start(0.2, 0.6, starts)                 # inside
    assert soak.spans_episode_start(0.3, 0.6, [0.05])                 # just before (the event leads the frame)
    assert not soak.spans_episode_start(1.0, 1.4, starts)             # none near
    assert not soak.spans_episode_start(0.2, 0.6, [])


def test_a_late_tick_is_put_down_to_what_the_policy_node_reported_that_second():
    soak = load_benchmark("soak")
    diags = [(1.0, 0, 30.0), (2.0, 1, 140.0), (3.0, 1, 35.0), (4.0, 2, 40.0)]
    assert soak.diag_after(diags, 1.5) == (1, 140.0)      # the report after it covers (1.0, 2.0]
    assert soak.diag_after(diags, 3.5) == (1, 40.0)
    assert soak.diag_after(diags, 0.5) is None and soak.diag_after(diags, 4.5) is None
    assert soak.late_tick_cause(400.0, 100.0, (1, 30.0)) == "world paused"
    assert soak.late_tick_cause(120.0, 100.0, soak.diag_after(diags, 1.5)) == "slow step"
    assert soak.late_tick_cause(120.0, 100.0, soak.diag_after(diags, 3.5)) == "tick skipped"
    assert soak.late_tick_cause(120.0, 5.0, soak.diag_after(diags, 2.5)) == "delivered late"
    assert soak.late_tick_cause(120.0, 100.0, soak.diag_after(diags, 2.5)) == "unknown"
    # no period skipped, but a 35 ms step explains 130 ms and not 160 ms
    assert soak.late_tick_cause(120.0, 100.0, (0, 35.0), late_ms=130.0) == "slow step"
    assert soak.late_tick_cause(120.0, 100.0, (0, 35.0), late_ms=160.0) == "unknown"
    assert soak.late_tick_cause(120.0, 5.0, None) == "unknown"
