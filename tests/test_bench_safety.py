"""bench --safety: the collision monitor's core in-process on the simulated lidar."""
import json

import pytest

from uesf_sim_bridge import bench

pytestmark = pytest.mark.sim
SHORT = ["--seek-budget", "40", "--follow-steps", "20", "--no-progress"]


def test_bench_random_with_the_monitor(tmp_path, capsys):
    """The random policy drives blindly; behind the monitor the same episodes run with the
    monitor acting on some steps, and the JSON says the run had it."""
    out = tmp_path / "safe.json"
    assert bench.main(["--setting", "multi", "--episodes", "2", "--policy", "random", "--safety",
                       "--json", str(out), *SHORT]) == 0
    data = json.loads(out.read_text())
    assert data["safety"] is True
    actions = data["monitor_actions"]
    assert sum(actions.values()) == sum(r["steps"] for r in data["per_episode"])
    assert set(actions) - {"do_nothing"}, actions          # it intervened somewhere
    assert "collision monitor actions" in capsys.readouterr().out
    plain = tmp_path / "plain.json"
    bench.main(["--setting", "multi", "--episodes", "2", "--policy", "random", "--json", str(plain),
                *SHORT])
    data_plain = json.loads(plain.read_text())
    assert data_plain["safety"] is False
    assert data_plain["episode_ids"] == data["episode_ids"]   # the same episodes, compared


def test_bench_safety_is_in_process_only():
    with pytest.raises(SystemExit):
        bench.main(["--episodes", "1", "--policy", "default", "--safety", "--ros", "--no-progress"])
