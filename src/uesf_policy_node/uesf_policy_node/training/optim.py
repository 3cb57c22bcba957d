"""Optimisation: the hyper-parameter presets, the learning-rate schedule, AdamW and its state on disk.

``OptimConfig`` / ``HPARAM_PRESETS`` (tiny, paper), ``lr_at`` (warm-up then cosine decay),
``make_optimizer`` and the optimizer state as safetensors, keyed by parameter name (no pickle).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from ..model.checkpoint import CheckpointError


# --------------------------------------------------------------------------- hyper-parameters
@dataclass
class OptimConfig:
    """Optimisation hyper-parameters (a preset; every field can be overridden on the command line)."""

    lr: float
    batch: int = 22  # windows per optimiser step (per rank under DDP)
    max_epochs: int = 10  # paper: at most 10 epochs
    val_every: int = 1000  # paper: validation every 1000 steps
    patience: int = 3  # early stopping: validations without improvement before stopping
    warmup: int = 100  # linear warm-up steps, then cosine decay to min_lr_ratio * lr
    min_lr_ratio: float = 0.1
    weight_decay: float = 0.0
    grad_clip: float = 1.0  # max global gradient norm (0 = off)
    chunk_len: int = 4  # windows per chunk of one episode (a batch of 22 mixes 5-6 moments)
    stride: int = 1  # steps between windows of a chunk

    def __post_init__(self):
        if not self.lr > 0:
            raise ValueError(f"lr={self.lr} must be > 0 (tiny: 5e-4; paper: 2e-5)")
        if self.batch < 1 or self.max_epochs < 1 or self.val_every < 1 or self.patience < 1:
            raise ValueError("batch, max_epochs, val_every and patience must be >= 1")
        if self.warmup < 0 or not 0 <= self.min_lr_ratio <= 1 or self.weight_decay < 0 or self.grad_clip < 0:
            raise ValueError("need warmup >= 0, 0 <= min_lr_ratio <= 1, weight_decay >= 0, grad_clip >= 0")
        if self.chunk_len < 1 or self.stride < 1:
            raise ValueError("chunk_len and stride must be >= 1")


# Deprecated alias of OptimConfig, kept for one release (configuration classes are *Config).
HParams = OptimConfig


# "paper": the paper's values (Sec. 5.1: lr 2e-5, batch 22, validation every 1000
# steps, <= 10 epochs, early stopping).  The paper fine-tunes pretrained towers and
# Qwen3; "tiny" trains a 2.6 M model from random initialisation on a CPU, which
# needs a much higher learning rate and more frequent validation (a few thousand
# steps in total).  Patience, warm-up, decay, clipping and chunking are our choices.
HPARAM_PRESETS: dict[str, OptimConfig] = {
    "paper": OptimConfig(lr=2e-5, batch=22, max_epochs=10, val_every=1000, patience=3, warmup=500,
                         min_lr_ratio=0.1, weight_decay=0.0, grad_clip=1.0),
    # tiny: consecutive windows (stride 1) share the most frames, the CPU's bottleneck: chunks of 4
    # need ~9.3 frame encodings per window (measured) instead of 22 for lone windows.  Longer chunks are
    # cheaper still (3.8 per window at 11) but a batch of 2 chunks holds 2 moments of 2 episodes,
    # nearly always of one stage: measured on 2 episodes (docs/training.md), chunks of 11 left the
    # loss at the mean predictor's after 6 epochs, lone windows reached a 5x lower loss in 100 steps.
    "tiny": OptimConfig(lr=5e-4, batch=22, max_epochs=10, val_every=200, patience=5, warmup=100,
                        min_lr_ratio=0.1, weight_decay=0.01, grad_clip=1.0, chunk_len=4, stride=1),
}
# Model preset -> default hyper-parameter preset.
DEFAULT_HPARAMS_FOR = {"tiny": "tiny", "open": "paper", "paper": "paper"}


def lr_at(step: int, total: int, hp: OptimConfig) -> float:
    """Linear warm-up to hp.lr, then cosine decay to hp.min_lr_ratio * hp.lr at `total`."""
    if hp.warmup and step < hp.warmup:
        return hp.lr * (step + 1) / hp.warmup
    span = max(total - hp.warmup, 1)
    frac = min(max(step - hp.warmup, 0) / span, 1.0)
    return hp.lr * (hp.min_lr_ratio + (1 - hp.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * frac)))


# --------------------------------------------------------------------------- optimizer state (no pickle)
def make_optimizer(model: nn.Module, hp: OptimConfig) -> tuple[torch.optim.Optimizer, list[str]]:
    """AdamW; weight decay on matrices only.  Returns it and the parameter names in optimizer order."""
    decay, no_decay = [], []
    for name, p in model.named_parameters():
        if p.requires_grad:
            (decay if p.ndim >= 2 else no_decay).append((name, p))
    groups = [{"params": [p for _, p in decay], "weight_decay": hp.weight_decay},
              {"params": [p for _, p in no_decay], "weight_decay": 0.0}]
    names = [n for n, _ in decay] + [n for n, _ in no_decay]
    return torch.optim.AdamW(groups, lr=hp.lr, betas=(0.9, 0.999), eps=1e-8), names


def named_optimizer_state(opt: torch.optim.Optimizer, names: list[str]) -> dict:
    """opt.state_dict() keyed by parameter name instead of position (the form torch.distributed.checkpoint
    gives for FSDP): {"state": {name: {...}}, "param_groups": [{..., "params": [names]}]}."""
    sd = opt.state_dict()
    return {"state": {names[i]: st for i, st in sd["state"].items()},
            "param_groups": [{k: v for k, v in g.items() if k != "params"} | {"params": [names[i] for i in g["params"]]}
                             for g in sd["param_groups"]]}


def save_optimizer(opt: torch.optim.Optimizer, names: list[str], path: Path) -> None:
    """AdamW state -> safetensors (moments, step counts) + the group settings in its metadata."""
    write_optimizer(named_optimizer_state(opt, names), path)


def write_optimizer(sd: dict, path: Path) -> None:
    """A name-keyed AdamW state ({"state": {name: {...}}, "param_groups": [... names]}) -> the file format
    of `save_optimizer` (one for every strategy)."""
    from safetensors.torch import save_file
    tensors = {}
    for name, st in sd["state"].items():
        for key, value in st.items():
            t = value if torch.is_tensor(value) else torch.tensor(float(value))
            tensors[f"{name}::{key}"] = t.detach().to("cpu").contiguous()
    save_file(tensors, str(path), metadata={"param_groups": json.dumps(sd["param_groups"])})


def read_optimizer(path: Path) -> dict:
    """The file of `write_optimizer` / `save_optimizer` -> the name-keyed AdamW state."""
    from safetensors import safe_open
    from safetensors.torch import load_file
    with safe_open(str(path), framework="pt") as fh:
        groups = json.loads(fh.metadata()["param_groups"])
    state: dict[str, dict] = {}
    for key, t in load_file(str(path)).items():
        name, field_name = key.rsplit("::", 1)
        state.setdefault(name, {})[field_name] = t
    return {"state": state, "param_groups": groups}


def load_optimizer(opt: torch.optim.Optimizer, names: list[str], path: Path) -> None:
    from safetensors import safe_open
    from safetensors.torch import load_file
    tensors = load_file(str(path))
    with safe_open(str(path), framework="pt") as fh:
        groups = json.loads(fh.metadata()["param_groups"])
    index = {n: i for i, n in enumerate(names)}
    saved = [n for g in groups for n in g["params"]]
    if saved != names:
        raise CheckpointError(f"{path} was written for other parameters ({len(saved)} vs {len(names)}): resume "
                              "with the same --preset / --head, or start a new --out")
    state: dict[int, dict] = {}
    for key, t in tensors.items():
        name, field_name = key.rsplit("::", 1)
        state.setdefault(index[name], {})[field_name] = t
    param_groups = [{**{k: v for k, v in g.items() if k != "params"}, "params": [index[n] for n in g["params"]]}
                    for g in groups]
    opt.load_state_dict({"state": state, "param_groups": param_groups})
