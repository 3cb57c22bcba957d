"""benchmarks/people_jumps.py on real MuJoCo episodes: with teacher-servo-r driving, the target
of test-single-0008 and -0009 jumped 0.4 and 0.8 m in one step before the walkers squeezed back
onto their routes (2026-12-21 teacher-horizon report); now no step is longer than walking
plus squeezing."""
from __future__ import annotations

import pytest

from helpers import load_benchmark
from uesf_sim_bridge.world.people.walker import SPEED_RANGE, SQUEEZE_SPEED

pytestmark = pytest.mark.sim


def test_no_person_jumps_where_they_did(capsys):
    pj = load_benchmark("people_jumps")
    bound = (SPEED_RANGE[1] + SQUEEZE_SPEED) * 0.1 + 1e-6        # one 0.1 s step
    assert pj.jumps("teacher-servo-r", 2, 150, bound, start=8) == []
    assert pj.main(["--episodes", "1", "--start", "8", "--steps", "20", "--over", "0.0"]) == 0
    out = capsys.readouterr().out
    assert "steps over 0.0 m in 1 follow-only episodes" in out and "test-single-0008 step 0 person 0" in out
