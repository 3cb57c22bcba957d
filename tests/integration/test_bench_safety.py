"""bench --safety: the collision monitor's core in-process on the simulated lidar, and the same
episode through the real bridge, monitor and policy nodes over DDS (bench --ros --safety)."""
import json

import pytest

from uesf_sim_bridge.cli import bench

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


@pytest.mark.ros
def test_bench_safety_over_ros_gives_the_in_process_result(tmp_path):
    """The same episode behind the monitor: in-process (the core on scan.py's lidar) and
    through the real bridge, monitor and policy nodes in lockstep give the same metrics.
    test-multi-0001 with the shipped checkpoint: the monitor slows and stops it."""
    local, ros = tmp_path / "local.json", tmp_path / "ros.json"
    args = ["--setting", "multi", "--episodes", "1", "--start", "1", "--policy", "default",
            "--safety", *SHORT]
    assert bench.main([*args, "--json", str(local)]) == 0
    assert bench.main([*args, "--ros", "--json", str(ros)]) == 0
    data = json.loads(local.read_text())
    assert {"stop", "slowdown"} & set(data["monitor_actions"]), data["monitor_actions"]
    a, b = data["per_episode"][0], json.loads(ros.read_text())["per_episode"][0]
    assert {k: v for k, v in a.items() if k != "wall_s"} == \
        {k: v for k, v in b.items() if k != "wall_s"}
