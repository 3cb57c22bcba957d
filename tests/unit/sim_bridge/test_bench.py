"""bench CLI: expert, random and the shipped checkpoint on short episodes; JSON, video, errors."""
from __future__ import annotations

import json
import subprocess

import cv2
import pytest

from helpers import BENCH_JSON_KEYS
from uesf_sim_bridge.cli import bench

SHORT = ["--seek-budget", "40", "--follow-steps", "20", "--no-progress"]


def test_bench_expert_json(tmp_path, capsys):
    out = tmp_path / "expert.json"
    assert bench.main(["--split", "test", "--setting", "single", "--episodes", "1", "--start", "1",
                       "--policy", "expert", "--json", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "| single | expert |" in printed
    d = json.loads(out.read_text())
    assert BENCH_JSON_KEYS <= set(d) and d["episodes"] == 1 and d["episode_ids"] == ["test-single-0001"]
    assert d["policy"] == "expert" and len(d["per_episode"]) == 1
    assert d["per_episode"][0]["success"] and d["tsr"] == 1.0


def test_bench_default_checkpoint_with_instructions_and_video(tmp_path):
    phr = tmp_path / "phr.txt"
    phr.write_text("Please locate {description} and stay close to {pronoun}.\n")
    out, vids = tmp_path / "default.json", tmp_path / "vid"
    assert bench.main(["--episodes", "1", "--policy", "default", "--instructions", str(phr),
                       "--video", str(vids), "--json", str(out), *SHORT]) == 0
    d = json.loads(out.read_text())
    ep0 = d["per_episode"][0]
    assert ep0["instruction"].startswith("Please locate the ")
    assert d["checkpoint"] and d["policy"] == "default"
    cap = cv2.VideoCapture(ep0["video"])
    assert cap.isOpened() and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == ep0["steps"]


def test_bench_bad_input_errors(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        bench.main(["--episodes", "1", "--policy", str(tmp_path / "nope"), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert exc.value.code == 2 and len(err) == 1 and "is not expert" in err[0], err
    with pytest.raises(SystemExit, match="checkpoint policies only"):
        bench.main(["--episodes", "1", "--policy", "expert", "--ros", "--no-progress"])


def test_bench_json_survives_a_kill_and_resume_continues(tmp_path):
    """Results are written as episodes finish; after a SIGKILL, --resume runs only the missing
    episodes and the merged JSON equals an uninterrupted run's."""
    import json
    import signal
    import sys
    import time
    args = [sys.executable, "-m", "uesf_sim_bridge.cli.bench", "--split", "test", "--setting", "single",
            "--episodes", "3", "--policy", "random", "--seek-budget", "40", "--no-progress"]
    clean = tmp_path / "clean.json"
    assert subprocess.run(args + ["--json", str(clean)], capture_output=True).returncode == 0
    cut = tmp_path / "cut.json"
    partial = tmp_path / "cut.json.partial.jsonl"
    proc = subprocess.Popen(args + ["--json", str(cut)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if partial.is_file() and len(partial.read_text().splitlines()) >= 2:   # the run line + 1 episode
            proc.send_signal(signal.SIGKILL)
            break
        time.sleep(0.05)
    proc.wait()
    if proc.returncode == 0:
        pytest.skip("the run finished before it could be killed")
    assert not cut.exists()
    done_before = len(partial.read_text().splitlines()) - 1
    res = subprocess.run(args + ["--json", str(cut), "--resume"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert f"{done_before} episode(s) already" in res.stdout
    a, b = json.loads(clean.read_text()), json.loads(cut.read_text())
    strip = lambda rs: [{k: v for k, v in r.items() if k != "wall_s"} for r in rs]  # noqa: E731
    assert strip(a["per_episode"]) == strip(b["per_episode"]) and not partial.exists()
    # a partial file of another run is refused, not merged
    other = subprocess.run(args[:-3] + ["--policy", "expert", "--seek-budget", "40", "--no-progress",
                                        "--json", str(tmp_path / "x.json")], capture_output=True)
    assert other.returncode == 0
    (tmp_path / "y.json.partial.jsonl").write_text(json.dumps({"run": {"policy": "expert"}}) + "\n")
    bad = subprocess.run(args + ["--json", str(tmp_path / "y.json"), "--resume"], capture_output=True, text=True)
    assert bad.returncode != 0 and "another run" in bad.stderr
