"""gen_data on real MuJoCo expert rollouts: files, card, labels, stages, resume, determinism."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

pytestmark = pytest.mark.sim

# Short episodes keep the test fast: the expert still has to find the target
# (train-single-0000/0001 are found well within this budget with the current world).
SEEK_BUDGET = 150
FOLLOW_STEPS = 15
N_EPISODES = 2


def _gen_cmd(out) -> list[str]:
    return [sys.executable, "-m", "uesf_sim_bridge.cli.gen_data", "--split", "train", "--setting", "single",
            "--episodes", str(N_EPISODES), "--out", str(out), "--workers", "2", "--no-progress",
            "--seek-budget", str(SEEK_BUDGET), "--follow-steps", str(FOLLOW_STEPS)]


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("gen") / "train"
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.run(_gen_cmd(out), capture_output=True, text=True, timeout=240, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert f"{N_EPISODES} generated, 0 skipped" in proc.stdout
    return out


def _episodes(data_dir):
    from uesf_policy_node.training.dataset import ExpertDataset
    return ExpertDataset([data_dir])


def test_card_and_index_describe_the_files(data_dir):
    card = json.loads((data_dir / "dataset.json").read_text())
    index = json.loads((data_dir / "index.json").read_text())["episodes"]
    files = sorted((data_dir / "episodes").glob("*.npz"))
    assert card["episodes"] == len(index) == len(files) == N_EPISODES
    assert card["samples"] == sum(e["steps"] for e in index) > 0
    assert card["bytes"] == sum(f.stat().st_size for f in files)
    assert card["generation_seconds"] > 0 and card["runs"][-1]["workers"] == 2
    assert card["versions"]["episode_version"] >= 1 and card["versions"]["mujoco"]
    assert [e["episode_id"] for e in index] == ["train-single-0000", "train-single-0001"]
    # The instruction is the episode's own.
    from uesf_sim_bridge.task.episodes import generate_episode
    assert index[0]["instruction"] == generate_episode("train", "single", 0).instruction


def test_sample_shapes_and_mask(data_dir):
    dset = _episodes(data_dir)
    e = dset.episodes[0]
    n = len(e)
    s = dset.sample(0, n - 3)
    assert s["frames"].shape == (32, 128, 128, 3) and s["frames"].dtype == np.uint8
    assert s["waypoints"].shape == (10, 3) and s["waypoint_mask"].shape == (10,)
    # n frames, n + 1 poses: after step n - 3 three future poses remain (n - 2, n - 1, n).
    assert s["waypoint_mask"].tolist() == [True] * 3 + [False] * 7
    assert dset.sample(0, n - 1)["waypoint_mask"].tolist() == [True] + [False] * 9
    assert dset.sample(0, 0)["waypoint_mask"].all()
    assert np.all(e.waypoints[~e.waypoint_mask] == 0)
    assert len(dset) == sum(len(x) for x in dset.episodes)


def test_stage_switches_once_at_the_found_step(data_dir):
    dset = _episodes(data_dir)
    found = 0
    for e in dset.episodes:
        z = e.stages.astype(int)
        assert set(np.unique(z)) <= {0, 1}
        assert np.count_nonzero(np.diff(z)) <= 1 and z[0] == 0, "z_t must be 0...0 1...1"
        if e.entry["found_step"] is not None:
            found += 1
            # The evaluator's found step (an update after world.step) is the first state with z = 1.
            assert int(np.argmax(z)) == e.entry["found_step"]
        else:
            assert not z.any()
    assert found >= 1, "no generated episode reached the following phase: raise SEEK_BUDGET"


def test_waypoints_are_future_poses_in_the_robot_frame(data_dir):
    dset = _episodes(data_dir)
    e = dset.episodes[1]
    for t in (0, len(e) // 2, len(e) - 4):
        x0, y0, th0 = e.poses[t]
        for i in range(1, 11):
            if t + i >= len(e.poses):
                assert not e.waypoint_mask[t, i - 1]
                continue
            dx, dy = e.poses[t + i, 0] - x0, e.poses[t + i, 1] - y0
            fwd = dx * math.cos(th0) + dy * math.sin(th0)  # x forward
            left = -dx * math.sin(th0) + dy * math.cos(th0)  # y left
            dth = math.atan2(math.sin(e.poses[t + i, 2] - th0), math.cos(e.poses[t + i, 2] - th0))
            np.testing.assert_allclose(e.waypoints[t, i - 1], [fwd, left, dth], atol=1e-5)
    # The robot really moves: the labels are not all zero, and stay inside the tanh range after scaling.
    assert np.abs(e.waypoints[e.waypoint_mask]).max() > 0.1
    scale = np.array([1.5, 1.1, 2.5])
    assert np.abs(e.waypoints[e.waypoint_mask] / scale).max() < 1.0


def test_resume_skips_complete_episodes(data_dir):
    before = {p.name: p.stat().st_mtime_ns for p in (data_dir / "episodes").iterdir()}
    proc = subprocess.run(_gen_cmd(data_dir), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert f"0 generated, {N_EPISODES} skipped" in proc.stdout
    after = {p.name: p.stat().st_mtime_ns for p in (data_dir / "episodes").iterdir()}
    assert before == after
    card = json.loads((data_dir / "dataset.json").read_text())
    assert card["episodes"] == N_EPISODES and len(card["runs"]) == 2


def test_resume_refuses_data_of_other_simulator_code(data_dir, tmp_path):
    import shutil
    copy = tmp_path / "copy"
    shutil.copytree(data_dir, copy)
    meta = copy / "episodes" / "train-single-0000.json"
    entry = json.loads(meta.read_text())
    assert entry["code_digest"] == json.loads((data_dir / "dataset.json").read_text())["code_digests"][0]
    meta.write_text(json.dumps({**entry, "code_digest": "0" * 16}))
    proc = subprocess.run(_gen_cmd(copy), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "other simulator code" in proc.stderr and "--out" in proc.stderr


def test_digest_describes_the_code_loaded_not_the_files_now(data_dir, tmp_path, monkeypatch):
    """Entries record the digest of the sources the process imported; a worker that
    loaded other sources than the run started with refuses to work."""
    import pytest

    from uesf_sim_bridge.cli import gen_data
    entry = json.loads((data_dir / "episodes" / "train-single-0000.json").read_text())
    assert entry["code_digest"] == gen_data.loaded_code_digest()
    # the files on disk change while the process runs: what it records does not
    monkeypatch.setattr(gen_data, "SIM_SOURCES", gen_data.SIM_SOURCES + ("no_such_module.py",))
    assert gen_data.code_digest() != gen_data.loaded_code_digest()
    with pytest.raises(RuntimeError, match="changed after gen_data started"):
        gen_data.check_loaded_digest("0" * 16)
    # A worker process that imports the simulator after one of its sources changed refuses
    # the run's digest; one that imports the same sources accepts it.
    import shutil
    import subprocess
    import sys
    run_digest = gen_data.loaded_code_digest()
    worker = ("import sys; sys.path.insert(0, sys.argv[1]); from uesf_sim_bridge.cli import gen_data; "
              "assert gen_data.__file__.startswith(sys.argv[1]), gen_data.__file__; "
              "gen_data.check_loaded_digest(sys.argv[2])")
    pkg = gen_data.PACKAGE_DIR
    for changed in (False, True):
        root = tmp_path / f"changed_{changed}"
        shutil.copytree(pkg, root / "uesf_sim_bridge", ignore=shutil.ignore_patterns("__pycache__"))
        if changed:
            source = root / "uesf_sim_bridge" / gen_data.SIM_SOURCES[0]
            source.write_text(source.read_text() + "\n# edited while gen_data ran\n")
        res = subprocess.run([sys.executable, "-c", worker, str(root), run_digest],
                             capture_output=True, text=True, timeout=120)
        if changed:
            assert res.returncode != 0 and "changed after gen_data started" in res.stderr, res.stderr
        else:
            assert res.returncode == 0, res.stderr[-2000:]


def test_sim_sources_name_the_files_that_exist():
    """The code digest covers real files: a moved or split module is listed under its new
    path, and a listed package with every module in it."""
    from uesf_sim_bridge.cli import gen_data
    root = gen_data.PACKAGE_DIR
    assert [s for s in gen_data.SIM_SOURCES if not (root / s).is_file()] == []
    for init in (s for s in gen_data.SIM_SOURCES if s.endswith("/__init__.py")):
        modules = {p.relative_to(root).as_posix() for p in (root / init).parent.glob("*.py")}
        assert modules - set(gen_data.SIM_SOURCES) == set(), init
    # and every simulator module gen_data imports is listed (package __init__ files aside), so a
    # module split out of a listed one cannot drop out of the digest
    import subprocess
    import sys
    probe = ("import sys, pathlib; from uesf_sim_bridge.cli import gen_data as g; r = g.PACKAGE_DIR; "
             "print('\\n'.join(sorted({pathlib.Path(m.__file__).resolve().relative_to(r).as_posix() "
             "for m in list(sys.modules.values()) if getattr(m, '__file__', None) "
             "and pathlib.Path(m.__file__).resolve().is_relative_to(r)})))")
    res = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    loaded = {line for line in res.stdout.split() if not line.endswith("__init__.py")}
    assert loaded and loaded - set(gen_data.SIM_SOURCES) == set()


def test_rollout_is_deterministic(data_dir):
    from uesf_sim_bridge.cli.gen_data import GenDataConfig, rollout
    from uesf_sim_bridge.task.episodes import generate_episode
    rec = rollout(generate_episode("train", "single", 0),
                  GenDataConfig(out=str(data_dir), seek_budget=SEEK_BUDGET, follow_steps=FOLLOW_STEPS))
    stored = _episodes(data_dir).episodes[0]
    np.testing.assert_array_equal(rec.poses, stored.poses)
    np.testing.assert_array_equal(rec.stages, stored.stages)
    # PNG is lossless: the decoded frames are the rendered ones.
    for t in (0, len(stored) - 1):
        np.testing.assert_array_equal(rec.frames[t], stored.frame(t))


def test_bad_arguments_fail_with_a_message(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "uesf_sim_bridge.cli.gen_data", "--split", "train", "--setting",
                           "single", "--episodes", "1", "--out", str(tmp_path), "--image-size", "8"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--image-size" in proc.stderr


def test_a_dead_worker_ends_the_run_with_one_line_and_resume_makes_the_rest(tmp_path):
    """SIGKILL one pool worker mid-run: gen_data ends within a bounded time (it used to wait on
    imap_unordered forever) with one line and exit 2; the same command then completes the set."""
    import signal
    import subprocess
    import sys
    import time
    out = tmp_path / "d"
    cmd = [sys.executable, "-m", "uesf_sim_bridge.cli.gen_data", "--split", "train", "--setting", "single",
           "--episodes", "4", "--out", str(out), "--workers", "2", "--no-progress", "--seek-budget", "40",
           "--follow-steps", "10", "--no-labels"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    victim = None
    while time.monotonic() < deadline and victim is None and proc.poll() is None:
        kids = subprocess.run(["pgrep", "-P", str(proc.pid), "-f", "spawn_main"], capture_output=True, text=True)
        pids = [int(p) for p in kids.stdout.split()]
        if pids:
            victim = pids[0]
        time.sleep(0.1)
    assert victim is not None, "no worker process appeared"
    time.sleep(1.0)                                  # the worker has imported and started an episode
    import os
    os.kill(victim, signal.SIGKILL)
    _, err = proc.communicate(timeout=120)           # bounded: the run ends by itself
    if proc.returncode == 0:
        pytest.skip("the run finished before the worker was killed")
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("gen_data:")]
    assert proc.returncode == 2 and len(lines) == 1 and "worker process died" in lines[0], err
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    from uesf_policy_node.training import dataset as ds
    assert len(ds.ExpertDataset([out]).episodes) == 4
