"""memory_plan: per-rank estimates from a meta-device model, checked against a real training step on this CPU."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from helpers import make_expert_episode
from uesf_policy_node.training import memory_plan as mp

# Runs in a fresh process: the trainer's own train_step on real data, peak resident memory measured.
_MEASURE = r"""
import json, re, sys
import torch
from uesf_policy_node.training import dataset as ds, memory_plan as mp
from uesf_policy_node.training.optim import OptimConfig
from uesf_policy_node.training.trainer import Trainer, TrainConfig

data, out, ckpt = sys.argv[1], sys.argv[2], sys.argv[3] == "1"
def status(key):
    return int(re.search(key + r":\s+(\d+) kB", open("/proc/self/status").read()).group(1)) * 1024
cfg = TrainConfig(preset="tiny", head="dual-td", data=[data], out=out, threads=1, progress=False,
                  hp=OptimConfig(lr=5e-4, batch=8, chunk_len=4, warmup=0),
                  **({"grad_checkpointing": True} if ckpt else {}))
trainer = Trainer(cfg)
samples = trainer.sampler.epoch(0)[0]
frames = len(ds.batch_frames(trainer.train_set, samples)[0])
text = max(len(x) for x in trainer.make_train.ids)
pc = mp.PlanConfig(preset="tiny", head="dual-td", batch=8, device="cpu", precision="fp32", text_tokens=text,
                   frames=frames, grad_checkpointing=ckpt)
planned = mp.plan(pc, trainer.model)["bytes"]
open("/proc/self/clear_refs", "w").write("5")  # reset the peak-RSS mark (VmHWM) to the current RSS
base = status("VmRSS")
for _ in range(2):  # step 2 runs with the AdamW state step 1 created
    trainer.train_step(samples)
print(json.dumps({"measured": status("VmHWM") - base, "planned": planned["training_state"], "frames": frames,
                  "activations": planned["activations"]}))
"""


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    """One short real expert episode (MuJoCo), as tests/unit/policy_node/test_train.py makes it."""
    return make_expert_episode(tmp_path_factory, "plan")


def _measure(data_dir, tmp_path, ckpt: bool) -> dict:
    # glibc serves every allocation of 64 KiB or more with its own mmap and unmaps it on free, so
    # the resident size follows the live tensors instead of glibc's retained heap.
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MALLOC_MMAP_THRESHOLD_": "65536", "MALLOC_TRIM_THRESHOLD_": "0"}
    proc = subprocess.run([sys.executable, "-c", _MEASURE, str(data_dir), str(tmp_path / "out"), str(int(ckpt))],
                          capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("ckpt", [False, True], ids=["plain", "grad-checkpointing"])
def test_tiny_estimate_matches_the_measured_peak(data_dir, tmp_path, ckpt):
    """The planner's training state (gradients + AdamW state + activations, i.e. everything a step adds to the
    weights already in memory) against the peak resident memory two real training steps add, measured.

    Why resident memory: torch has no CPU allocator statistics (tracemalloc sees no tensor storage), so the
    child process resets the kernel's peak-RSS mark (/proc/self/clear_refs, 5) after the model and data are
    loaded and reads VmHWM after the steps; glibc is told to mmap every allocation >= 64 KiB so that freed
    tensors leave the resident set at once.  The frames and instruction length of the real batch are given
    to the planner (the test checks the per-layer figures, not the frame-count formula)."""
    m = _measure(data_dir, tmp_path, ckpt)
    assert m["frames"] > 32  # two chunks of 4 windows: the towers see more than one window's frames
    assert abs(m["planned"] - m["measured"]) <= 0.25 * m["measured"], m


def test_paper_needs_fsdp_for_a_global_batch_of_22_on_80_gb():
    model = mp.build_meta_model("paper", "dual-td")
    assert all(p.is_meta for p in model.parameters())
    base = dict(preset="paper", head="dual-td", batch=11, freeze_vision=True)
    ddp = mp.plan(mp.PlanConfig(**base, ranks=2, strategy="ddp", grad_checkpointing=True), model)
    fsdp = mp.plan(mp.PlanConfig(**base, ranks=2, strategy="fsdp"), model)
    n = fsdp["parameters"]
    assert 4.7e9 < n["total"] < 4.9e9 and 0.7e9 < n["frozen"] < 0.75e9  # the towers, frozen
    assert fsdp["config"]["global_batch"] == 22 and fsdp["seq_len"] == 188 + mp.DEFAULT_TEXT_TOKENS
    assert ddp["fits"] is False and fsdp["fits"] is True
    # FSDP shards weights, gradients and optimiser state by the ranks; DDP replicates them.
    for key in ("weights", "gradients", "optimizer"):
        assert ddp["bytes"][key] == pytest.approx(2 * fsdp["bytes"][key])
    assert ddp["bytes"]["optimizer"] == pytest.approx(8 * n["trainable"])


def test_checkpointing_and_frozen_towers_cut_the_activations():
    model = mp.build_meta_model("open", "dual-td")
    act = {(fz, ck): mp.plan(mp.PlanConfig(preset="open", batch=22, freeze_vision=fz, grad_checkpointing=ck),
                             model)["bytes"]["activations"] for fz in (False, True) for ck in (False, True)}
    assert act[(False, True)] < act[(False, False)] / 4  # a layer keeps only its input
    assert act[(True, False)] < act[(False, True)]  # cached tokens: no tower activations at all
    trained = mp.plan(mp.PlanConfig(preset="open", batch=22), model)
    assert trained["frames_per_batch"] == 6 * (31 + 4)  # ceil(22 / 4) chunks of 4 consecutive windows
    assert trained["fits"] is False


def test_cli_table_and_json(capsys):
    assert mp.main(["--preset", "paper", "--head", "dual-td", "--batch", "4", "--strategy", "fsdp", "--ranks", "8",
                    "--freeze-vision"]) == 0
    text = capsys.readouterr().out
    assert "fsdp x 8 rank(s)" in text and "AdamW state" in text and "fits a 80 GB card: yes" in text
    assert mp.main(["--preset", "tiny", "--device", "cpu", "--batch", "2", "--json"]) == 0
    p = json.loads(capsys.readouterr().out)
    assert p["config"]["precision"] == "fp32" and p["bytes"]["overhead"] == 0 and p["fits"] is None
    with pytest.raises(SystemExit):
        mp.main(["--device", "cpu", "--precision", "bf16"])


def test_the_docs_table_is_the_planners_output(repo_root):
    """docs/training.md section 5 shows `memory_plan --sweep` as it is (regenerate it when the planner changes)."""
    docs = (repo_root / "docs" / "training.md").read_text()
    table = mp.sweep_table()
    assert table in docs, \
        "docs/training.md's table differs from `python -m uesf_policy_node.training.memory_plan --sweep`"
    rows = [r for r in table.splitlines()[2:]]
    assert any(r.startswith("| paper | fsdp") and "= 22 |" in r and r.endswith("| yes |") for r in rows)
    assert any(r.startswith("| open | ddp x 1 |") and r.endswith("| yes |") for r in rows)
