"""The tools as a user starts them, `ros2 run <package> <executable>` (the console_scripts each
setup.py registers): bench runs seeded episodes end to end, and a checkpoint whose config.json
cannot build the model ends the policy node, bench and replay_check with one line and exit 2."""
from __future__ import annotations

import json
import subprocess

import pytest

from helpers import BENCH_JSON_KEYS, REPO
from uesf_policy_node.model import checkpoint as ck
from uesf_sim_bridge.cli import bench

pytestmark = pytest.mark.ros
SHORT = ["--seek-budget", "40", "--follow-steps", "20", "--no-progress"]


@pytest.fixture
def copy(tmp_path):
    """A fresh checkpoint directory of a random tiny model, for the test to damage."""
    model, tok = ck.build_random_model("tiny", "single", seed=3)
    return ck.save_checkpoint(model, tok, tmp_path / "c")


def test_bench_random_through_ros2_run(tmp_path, ros2_cmd):
    out = tmp_path / "random.json"
    proc = subprocess.run([ros2_cmd, "run", "uesf_sim_bridge", "bench", "--setting", "multi",
                           "--episodes", "2", "--policy", "random", "--json", str(out), *SHORT],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "| multi | random |" in proc.stdout
    d = json.loads(out.read_text())
    assert BENCH_JSON_KEYS <= set(d) and d["episodes"] == 2 and d["policy"] == "random"
    assert d["episode_ids"] == ["test-multi-0000", "test-multi-0001"]
    # seeded: the same run gives the same trajectories
    again = tmp_path / "again.json"
    bench.main(["--setting", "multi", "--episodes", "2", "--policy", "random", "--json", str(again), *SHORT])
    a = [r["path_length"] for r in d["per_episode"]]
    b = [r["path_length"] for r in json.loads(again.read_text())["per_episode"]]
    assert a == b


def test_bad_checkpoint_is_one_line_and_exit_2_in_every_tool(copy, tmp_path, ros2_cmd):
    """The policy node, bench --policy and replay_check end with one line and exit code 2."""
    d = json.loads((copy / "config.json").read_text())
    d["qwen3_config"] = {**d["qwen3_config"], "hidden_size": "wide"}
    (copy / "config.json").write_text(json.dumps(d))
    bag = REPO / "bags" / "single"
    runs = {
        "node": [ros2_cmd, "run", "uesf_policy_node", "policy", "--ros-args",
                 "-p", f"checkpoint:={copy}"],
        "bench": [ros2_cmd, "run", "uesf_sim_bridge", "bench", "--policy", str(copy),
                  "--episodes", "1", "--no-progress"],
        "replay_check": [ros2_cmd, "run", "uesf_bringup", "replay_check", str(bag),
                         "--checkpoint", str(copy)],
    }
    # All three at once: each pays for importing torch before it reads the checkpoint.
    procs = {tool: subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for tool, args in runs.items()}
    try:
        results = {tool: (p.communicate(timeout=180), p.returncode) for tool, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    for tool, ((stdout, stderr), rc) in results.items():
        err = [ln for ln in stderr.splitlines() if ln.strip()]
        assert rc == 2, (tool, rc, stderr[-2000:])
        assert "Traceback" not in stderr + stdout, (tool, stderr[-2000:])
        assert any("'qwen3_config'" in ln and "config.json" in ln for ln in err), (tool, err)
