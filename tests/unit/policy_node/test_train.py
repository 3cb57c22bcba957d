"""train on a real (tiny) expert dataset: the loss falls, resume continues exactly, the output loads."""
from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from helpers import default_sigint, make_expert_episode
from uesf_policy_node.training import optim, train, trainer

# Small, fast runs: 1 CPU thread, batches of 8 windows (2 chunks of 4).
FAST = ["--threads", "1", "--batch", "8", "--chunk-len", "4", "--no-progress", "--log-every", "2"]


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    """One short real expert episode (MuJoCo)."""
    return make_expert_episode(tmp_path_factory, "train")


def _rows(out):
    with open(out / "metrics.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_training_reduces_the_loss_and_writes_a_trained_checkpoint(data_dir, tmp_path):
    from uesf_policy_node.runtime import PolicyRuntime
    out = tmp_path / "ckpt"
    assert train.main(["--head", "dual-td", "--data", str(data_dir), "--val", str(data_dir), "--out", str(out),
                       "--steps", "10", "--lr", "1e-3", "--warmup", "0", "--val-every", "10",
                       "--val-batches", "2", *FAST]) == 0
    rows = _rows(out)
    val = [r for r in rows if r["phase"] == "val"]
    assert [int(r["step"]) for r in val] == [0, 10]  # the untrained baseline, then the end
    assert float(val[-1]["loss"]) < float(val[0]["loss"]), val
    tr = [r for r in rows if r["phase"] == "train"]
    assert tr and all(r["l_wp"] and r["ce"] and r["router_acc"] and r["lr"] for r in tr)
    assert float(tr[0]["unique_frames"]) < 8 * 32  # frames shared between windows, encoded once
    meta = json.loads((out / "training.json").read_text())
    assert meta["state"]["best_step"] == 10 and meta["hparams"]["lr"] == 1e-3 and meta["head"] == "dual-td"
    base = meta["val_l_wp_baselines"]                # image-blind floors on the same val batches
    assert 0.0 < base["stage_mean"] <= base["mean"]
    rt = PolicyRuntime.from_checkpoint(out)
    assert rt.config.trained and rt.config.head == "dual-td"
    from uesf_policy_node.training.dataset import ExpertDataset
    e = ExpertDataset([data_dir]).episodes[0]
    rt.reset(e.instruction)
    res = rt.step(e.frame(0))
    assert res.finite and res.phase in ("seek", "follow")
    trace = trainer.routing_trace(out, data_dir, png=tmp_path / "routing.png")
    assert len(trace["p_seek"]) == len(trace["stage"]) == len(e)
    np.testing.assert_allclose(trace["p_seek"] + trace["p_follow"], 1.0, atol=1e-5)
    assert (tmp_path / "routing.png").stat().st_size > 1000


def _weights(directory):
    from safetensors.torch import load_file
    return load_file(str(directory / "model.safetensors"))


# The resume tests' runs: a single-head run of 4 steps, and the same run stopped after 2.
RESUME_ARGS = ["--head", "single", "--steps", "4", "--lr", "5e-4", "--warmup", "2", *FAST]


@pytest.fixture(scope="module")
def resume_runs(data_dir, tmp_path_factory):
    """(the uninterrupted 4-step run, the same run stopped after 2 steps): made once, read only;
    each test resumes its own copy of the stopped one."""
    root = tmp_path_factory.mktemp("resume")
    full, stopped = root / "full", root / "stopped"
    assert train.main([*RESUME_ARGS, "--data", str(data_dir), "--out", str(full)]) == 0
    assert train.main([*RESUME_ARGS, "--data", str(data_dir), "--out", str(stopped), "--stop-after", "2"]) == 0
    return full, stopped


def _resume_copy(resume_runs, data_dir, dest):
    import shutil
    shutil.copytree(resume_runs[1], dest)
    return [*RESUME_ARGS, "--data", str(data_dir), "--out", str(dest)]


def test_resume_continues_exactly_where_it_stopped(data_dir, resume_runs, tmp_path):
    full, split = resume_runs[0], tmp_path / "split"
    args = _resume_copy(resume_runs, data_dir, split)
    state = json.loads((split / "last" / "trainer_state.json").read_text())["state"]
    assert state["step"] == 2 and state["stopped"] == "stop_after"
    assert train.main([*args, "--resume"]) == 0
    state = json.loads((split / "last" / "trainer_state.json").read_text())["state"]
    assert state["step"] == 4 and state["stopped"] == "steps"
    steps = [int(r["step"]) for r in _rows(split)]
    assert steps == [2, 4]  # continues the step count, no repeated rows
    a, b = _weights(full / "last"), _weights(split / "last")
    for k in a:
        np.testing.assert_allclose(a[k].numpy(), b[k].numpy(), atol=1e-6, err_msg=k)
    assert all(r["router_acc"] == "" and r["ce"] == "" for r in _rows(split))  # single head: no router


@pytest.mark.parametrize("left", ["tmp_and_old", "old_only"])
def test_resume_after_a_kill_inside_the_state_swap(data_dir, resume_runs, tmp_path, left):
    """save_last writes last.tmp, moves last -> last.old, then last.tmp -> last: a kill between the
    two renames leaves no last/; --resume takes the newest complete state and goes on."""
    full, cut = resume_runs[0], tmp_path / "cut"
    args = _resume_copy(resume_runs, data_dir, cut)
    import shutil
    if left == "tmp_and_old":      # killed after the first rename: the new state complete in last.tmp
        shutil.copytree(cut / "last", cut / "last.tmp")
    (cut / "last").rename(cut / "last.old")
    rows_before = _rows(cut)
    assert train.main([*args, "--resume"]) == 0
    state = json.loads((cut / "last" / "trainer_state.json").read_text())["state"]
    assert state["step"] == 4 and not (cut / "last.old").exists() and not (cut / "last.tmp").exists()
    assert _rows(cut)[:len(rows_before)] == rows_before          # metrics.csv kept, then appended
    a, b = _weights(full / "last"), _weights(cut / "last")
    for k in a:
        np.testing.assert_allclose(a[k].numpy(), b[k].numpy(), atol=1e-6, err_msg=k)


def test_ctrl_c_saves_the_state_and_resume_continues(data_dir, tmp_path):
    """SIGINT in the middle of training: exit 130 with one line, the last state on disk, and the
    same command with --resume finishes the schedule."""
    import signal
    import time
    out = tmp_path / "ckpt"
    cmd = [sys.executable, "-m", "uesf_policy_node.training.train", "--head", "single", "--data", str(data_dir),
           "--out", str(out), "--steps", "100000", "--save-every", "100000", *FAST]   # still running at the SIGINT
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=default_sigint)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if (out / "metrics.csv").is_file() and len(_rows(out)) >= 2:
            break
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "interrupted at step" in err and "--resume" in err
    state = json.loads((out / "last" / "trainer_state.json").read_text())["state"]
    assert 4 <= state["step"] < 100000 and state["stopped"] == "interrupted"
    done = subprocess.run([*cmd[:cmd.index("--steps") + 1], str(state["step"] + 2), *FAST, "--resume"],
                          capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr
    assert json.loads((out / "last" / "trainer_state.json").read_text())["state"]["step"] == state["step"] + 2


def test_bad_input_is_one_line_error(tmp_path, capsys):
    assert train.main(["--head", "dual-pa", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "o"),
                       "--threads", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("train:") and "gen_data" in err and "\n" not in err
    with pytest.raises(SystemExit):
        train.main(["--head", "dual-pa", "--data", "x", "--out", "y", "--lr", "0"])
    with pytest.raises(SystemExit):   # one --data-repeat per --data directory
        train.main(["--head", "dual-pa", "--data", "x", "z", "--out", "y", "--data-repeat", "2"])
    assert "--data-repeat" in capsys.readouterr().err


def test_init_of_another_head_needs_convert_head(data_dir, tmp_path, capsys):
    """The head comparison's start (docs/training.md, "Comparing the heads"): a dual-td run is
    refused as --init of a single head in one line, and with --convert-head the single head
    trains from its trunk and follow head."""
    from uesf_policy_node.model.checkpoint import load_checkpoint
    src, dst = tmp_path / "td", tmp_path / "single"
    assert train.main(["--head", "dual-td", "--data", str(data_dir), "--out", str(src), "--steps", "2", *FAST]) == 0
    args = ["--head", "single", "--data", str(data_dir), "--out", str(dst), "--steps", "2", "--init", str(src / "last")]
    assert train.main([*args, *FAST]) == 2
    err = capsys.readouterr().err
    assert "has head dual-td, not single" in err and "--convert-head" in err and not dst.exists()
    assert train.main([*args, "--convert-head", *FAST]) == 0
    model, _, cfg = load_checkpoint(dst / "last")
    assert cfg.head == "single" and hasattr(model, "head") and not hasattr(model, "router")
    with pytest.raises(SystemExit) as exit_:
        train.main(["--head", "single", "--data", str(data_dir), "--out", str(tmp_path / "x"), "--convert-head", *FAST])
    assert exit_.value.code == 2 and "give --init too" in capsys.readouterr().err


def test_hparam_presets():
    assert optim.HPARAM_PRESETS["paper"].lr == 2e-5 and optim.HPARAM_PRESETS["paper"].batch == 22
    assert optim.HPARAM_PRESETS["paper"].val_every == 1000 and optim.HPARAM_PRESETS["paper"].max_epochs == 10
    hp = optim.HPARAM_PRESETS["tiny"]
    lrs = [optim.lr_at(s, 1000, hp) for s in range(1000)]
    assert max(lrs) == pytest.approx(hp.lr) and lrs[-1] < 0.2 * hp.lr and lrs[0] < lrs[hp.warmup]


def test_history_stride_trains_and_the_runtime_sees_the_windows_training_saw(data_dir, tmp_path, capsys):
    """model.md "History stride": --history-stride 2 is kept in the checkpoint; PolicyRuntime, fed
    the episode's frames one step at a time, builds the same windows as training (every 2nd frame,
    frame 0 repeated before the start) and so predicts the same waypoints."""
    import torch

    from uesf_policy_node.model.checkpoint import load_checkpoint
    from uesf_policy_node.runtime import PolicyRuntime
    from uesf_policy_node.training.batches import BatchMaker
    from uesf_policy_node.training.dataset import ExpertDataset
    out = tmp_path / "ckpt"
    assert train.main(["--head", "dual-td", "--data", str(data_dir), "--out", str(out), "--steps", "2",
                       "--history-stride", "2", *FAST]) == 0
    assert json.loads((out / "training.json").read_text())["history_stride"] == 2
    model, tok, cfg = load_checkpoint(out, "cpu")
    assert cfg.history_stride == 2 and cfg.memory_frames == 63
    data = ExpertDataset([data_dir], cfg.window, cfg.num_waypoints, cfg.history_stride)
    e = data.episodes[0]
    assert len(e) > cfg.memory_frames + 5, "the episode must outlast the window's span"
    with pytest.raises(ValueError, match="stride"):
        BatchMaker(ExpertDataset([data_dir]), tok, cfg, "cpu")   # a stride-1 dataset for a stride-2 model
    steps = [0, 1, 5, 40, cfg.memory_frames - 1, cfg.memory_frames + 4, len(e) - 1]
    model.eval()
    with torch.inference_mode():
        b, _ = BatchMaker(data, tok, cfg, "cpu")([(0, t) for t in steps])
        fine, coarse = model.encode_frames(b["dino"], b["siglip"])
        f, c = model.window_tokens(fine, coarse, b["frame_index"])
        train_wp = model.metric_waypoints(model.forward_tokens(f, c, b["input_ids"], b["attention_mask"])
                                          ["waypoints"]).numpy()
    rt = PolicyRuntime.from_checkpoint(out, num_threads=1)
    rt.reset(e.instruction)
    seen = {}
    for t in range(len(e)):
        res = rt.step(e.frame(t))
        seen[t] = (res.waypoints, rt.frames_in_window)
    for k, t in enumerate(steps):
        np.testing.assert_allclose(seen[t][0], train_wp[k], atol=2e-4, err_msg=f"step {t}")
        assert seen[t][1] == min(cfg.window, t // 2 + 1)
    assert data.window_indices(5).tolist() == [0] * 29 + [1, 3, 5]
    # resuming with another stride is refused in one line
    assert train.main(["--head", "dual-td", "--data", str(data_dir), "--out", str(out), "--steps", "3",
                       "--resume", "--history-stride", "3", *FAST]) == 2
    assert "history stride 2" in capsys.readouterr().err
