"""Perception pretraining: the tiny towers learn single frames from the simulator's free labels.

model.md ("Training on a CPU"): before the policy is cloned, the two towers
(DINOv3 + SigLIP, random init) are trained on single frames, not windows,
against the dense labels gen_data stores beside every frame
(uesf_sim_bridge.expert.labels): per patch of the aligned 8 x 8 grid, its class
(floor, wall, each furniture kind, person, ...), its depth, and for person
patches the person's attributes (gender, hair, top and bottom type and colour,
hat, glasses, backpack: what the instructions name).  The heads are linear on
each patch token, so the tokens themselves must carry the information.  With
--person-weight > 0 a per-person head is trained beside them: for each person
in the frame and each attribute, attention pooling over that person's patch
tokens and a linear layer (a leg patch cannot show a hat; the pooled read-out
may look at the head patch alone).  The heads are dropped afterwards, and the
towers are frozen and cached (feature_cache.py) for policy training.

    python -m uesf_policy_node.training.perception --data data/train --val data/val --out runs/perception \
        --head dual-td --time-limit 1800          # + --resume after an interruption

OUT is a full SeekFollow checkpoint (trained towers, random backbone and heads:
``train --init OUT --freeze-vision`` starts from it) plus
perception_heads.safetensors, perception.json (command, metrics, wall time,
encoder hash) and metrics.csv; OUT/last holds the optimizer state for --resume.

Plain torch; no rclpy.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..model.checkpoint import (
    RESUME_FIX,
    STATE_READ_ERRORS,
    CheckpointError,
    build_random_model,
    load_checkpoint,
    read_state_json,
    save_checkpoint,
)
from ..model.modeling_seekfollow import grid_pool
from ..model.preprocessing import FramePreprocessor
from ..training import dataset as ds

HEADS_FILE = "perception_heads.safetensors"
PERSON_PREFIX = "person."       # the person head's tensors in HEADS_FILE
REPORT_FILE = "perception.json"
METRICS_FILE = "metrics.csv"
STATE_DIR = "last"
# Attribute fields the heads predict on person patches (people.ATTRIBUTE_SPACE minus skin
# tone, which no instruction names).
ATTRIBUTE_FIELDS = ("gender", "body_size", "hair_color", "hair_style", "top_type", "top_color",
                    "bottom_type", "bottom_color", "hat", "glasses", "backpack")
IGNORE = -100            # F.cross_entropy's ignore_index
MAX_DEPTH_M = 12.0       # depth targets are clipped here (the far wall of the largest home)


@dataclass
class PerceptionConfig:
    """Pretraining hyper-parameters (ours: the paper pretrains nothing of this kind)."""

    lr: float = 1e-3
    batch: int = 32            # frames per step
    steps: int = 3000
    warmup: int = 100
    weight_decay: float = 0.01
    depth_weight: float = 0.5
    attribute_weight: float = 1.0
    person_weight: float = 0.0     # > 0: the per-person attribute head (PersonHeads) is trained too
    freeze_towers: bool = False    # train the heads only: a probe of what the towers already encode
    val_every: int = 250
    val_frames: int = 512
    seed: int = 0

    def __post_init__(self):
        if not self.lr > 0 or self.batch < 1 or self.steps < 1 or self.val_every < 1 or self.val_frames < 1:
            raise ValueError("need lr > 0 and batch, steps, val_every, val_frames >= 1")
        if not self.person_weight >= 0:
            raise ValueError("need person_weight >= 0")


class LabelSet:
    """Every labelled frame of some gen_data directories, with per-patch targets."""

    def __init__(self, directories):
        self.data = ds.ExpertDataset(directories)
        first = self.data.episodes[0].entry
        if not self.data.episodes[0].labels or "label_classes" not in first:
            raise ds.DatasetError(f"{self.data.directories[0]} has no simulator labels: regenerate it with "
                                  "gen_data (without --no-labels)")
        self.classes = list(first["label_classes"])
        self.space = {f: list(first["attribute_space"][f]) for f in ATTRIBUTE_FIELDS}
        self.frames = [(e, t) for e, ep in enumerate(self.data.episodes) for t in range(len(ep))]
        # per episode: (n_people, n_fields) value index of every person's attributes
        self.people = []
        for ep in self.data.episodes:
            if ep.entry.get("label_classes") != self.classes:
                raise ds.DatasetError(f"{ep.path}: other label classes than {self.data.episodes[0].path}: "
                                      "regenerate one of them")
            people = ep.entry["spec"]["people"]
            self.people.append(np.array([[self.space[f].index(str(p["attributes"][f])) for f in ATTRIBUTE_FIELDS]
                                         for p in people], dtype=np.int64).reshape(len(people), len(ATTRIBUTE_FIELDS)))
        self.max_people = max(len(t) for t in self.people)

    def __len__(self) -> int:
        return len(self.frames)

    def batch(self, items, max_people: int | None = None) -> dict[str, np.ndarray]:
        """Frames (N, H, W, 3) uint8 and targets: class (N, G, G), depth (N, G, G), attrs (N, F, G, G),
        person (N, G, G): the episode's index of the person each patch shows (-1: none), and
        person_attrs (N, K, F): each of the episode's people's attribute values (IGNORE past its people;
        K = max_people, default this set's largest episode)."""
        k = self.max_people if max_people is None else max_people
        frames, cls, depth, attrs, person, person_attrs = [], [], [], [], [], []
        for e, t in items:
            ep = self.data.episodes[e]
            frames.append(ep.frame(t))
            cls.append(ep.labels["patch_class"][t].astype(np.int64))
            depth.append(ep.labels["patch_depth"][t].astype(np.float32))
            who = ep.labels["patch_person"][t].astype(np.int64)                       # (G, G)
            table = self.people[e]
            a = np.where(who[None] >= 0, table[np.clip(who, 0, None)].transpose(2, 0, 1), IGNORE)
            attrs.append(a)
            person.append(who)
            if len(table) > k:
                raise ds.DatasetError(f"{ep.path}: {len(table)} people, more than the {k} the person head has")
            person_attrs.append(np.pad(table, ((0, k - len(table)), (0, 0)), constant_values=IGNORE))
        return {"frames": np.stack(frames), "class": np.stack(cls), "depth": np.stack(depth),
                "attrs": np.stack(attrs), "person": np.stack(person), "person_attrs": np.stack(person_attrs)}


class PerceptionHeads(nn.Module):
    """Linear heads on every patch token: class logits, log-depth, one logit set per attribute."""

    def __init__(self, channels: int, n_classes: int, attribute_sizes: list[int]):
        super().__init__()
        self.norm = nn.LayerNorm(channels)
        self.sizes = [n_classes, 1, *attribute_sizes]
        self.out = nn.Linear(channels, sum(self.sizes))

    def forward(self, tokens: torch.Tensor) -> list[torch.Tensor]:
        # tokens (N, P, C) -> [class (N, P, K), depth (N, P, 1), attr_i (N, P, V_i) ...]
        return list(self.out(self.norm(tokens)).split(self.sizes, dim=-1))


class PersonHeads(nn.Module):
    """One attribute read-out per person in the frame: for each field, attention pooling over that person's
    patch tokens (a learnt score per patch, softmax within the person's patches), then a linear layer.
    A patch-level head is asked for the hat on a leg patch; this one may look at the head patch alone."""

    def __init__(self, channels: int, attribute_sizes: list[int]):
        super().__init__()
        self.norm = nn.LayerNorm(channels)
        self.score = nn.Linear(channels, len(attribute_sizes))
        self.out = nn.ModuleList(nn.Linear(channels, v) for v in attribute_sizes)

    def forward(self, tokens: torch.Tensor, who: torch.Tensor, k: int) -> tuple[list[torch.Tensor], torch.Tensor]:
        """tokens (N, P, C), who (N, P): person index per patch (-1: none), k: people per frame ->
        per field logits (N, k, V_f), and present (N, k): the person has at least one patch."""
        x = self.norm(tokens)
        ids = torch.arange(k, device=who.device)
        mask = who[:, None, :] == ids[None, :, None]                            # (N, K, P)
        present = mask.any(-1)
        score = self.score(x).transpose(1, 2)[:, None]                          # (N, 1, F, P)
        score = score.masked_fill(~mask[:, :, None, :], float("-inf"))
        weights = torch.nan_to_num(score.softmax(-1), nan=0.0)                  # absent people: all -inf
        pooled = torch.einsum("nkfp,npc->nkfc", weights, x)
        return [head(pooled[:, :, i]) for i, head in enumerate(self.out)], present


def person_mask(who: torch.Tensor, cls: torch.Tensor, person_class: int) -> torch.Tensor:
    """(N, P) person index per patch where the patch is a person patch, else -1 (the patches the
    per-person votes and head read)."""
    return torch.where(cls == person_class, who, torch.full_like(who, -1))


def person_loss(logits: list[torch.Tensor], present: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Mean over fields of the cross-entropy over the people present (targets (N, K, F))."""
    t = targets.masked_fill(~present[..., None], IGNORE)
    if not (t[..., 0] != IGNORE).any():
        return torch.zeros((), device=targets.device)
    return sum(F.cross_entropy(lg.reshape(-1, lg.shape[-1]), t[..., i].reshape(-1), ignore_index=IGNORE)
               for i, lg in enumerate(logits)) / len(logits)


def losses(parts: list[torch.Tensor], batch: dict[str, torch.Tensor], cfg: PerceptionConfig) -> dict:
    cls_logits, depth, *attr_logits = parts
    n, p, _ = cls_logits.shape
    ce_cls = F.cross_entropy(cls_logits.reshape(n * p, -1), batch["class"].reshape(-1))
    target_depth = torch.log1p(batch["depth"].reshape(n, p).clamp(0, MAX_DEPTH_M))
    l_depth = F.smooth_l1_loss(depth[..., 0], target_depth)
    attrs = batch["attrs"].reshape(n, len(attr_logits), p)
    ce_attr = torch.zeros((), device=cls_logits.device)
    if (attrs[:, 0] != IGNORE).any():
        ce_attr = sum(F.cross_entropy(lg.reshape(n * p, -1), attrs[:, i].reshape(-1), ignore_index=IGNORE)
                      for i, lg in enumerate(attr_logits)) / len(attr_logits)
    loss = ce_cls + cfg.depth_weight * l_depth + cfg.attribute_weight * ce_attr
    return {"loss": loss, "ce_class": ce_cls.detach(), "l_depth": l_depth.detach(), "ce_attr": ce_attr.detach()}


def patch_tokens(model, dino_px: torch.Tensor, siglip_px: torch.Tensor) -> torch.Tensor:
    """(N, G*G, C): the aligned grid as tokens (the fine tokens when fine_tokens = G*G)."""
    grid = model.vision(dino_px, siglip_px)                 # (N, C, G, G)
    return grid_pool(grid, grid.shape[-1] * grid.shape[-2])


class PerceptionTrainer:
    def __init__(self, data, val, out, head: str = "dual-td", cfg: PerceptionConfig | None = None,
                 resume: bool = False, threads: int | None = None, command: str = "", init: str | None = None):
        self.cfg = cfg or PerceptionConfig()
        if threads:
            torch.set_num_threads(threads)
        self.out = Path(out)
        self.command = command
        self.train_set = LabelSet(data)
        same = val and [str(Path(v)) for v in val] == [str(Path(d)) for d in data]
        self.val_set = self.train_set if same else (LabelSet(val) if val else None)   # indexed once
        torch.manual_seed(self.cfg.seed)
        state_dir = self.out / STATE_DIR
        if resume and not (state_dir / "state.json").is_file() and \
                (state_dir.with_name(STATE_DIR + ".old") / "state.json").is_file():
            state_dir = state_dir.with_name(STATE_DIR + ".old")   # killed between the two renames
        if resume:
            if not (state_dir / "state.json").is_file():
                raise CheckpointError(f"--resume but {state_dir} holds no state: drop --resume")
            self.model, self.tokenizer, _ = load_checkpoint(state_dir, "cpu")
        elif init:
            self.model, self.tokenizer, _ = load_checkpoint(init, "cpu")
        else:
            self.model, self.tokenizer = build_random_model("tiny", head, seed=self.cfg.seed)
        self.pre = FramePreprocessor(self.model.config, "cpu")
        sizes = [len(self.train_set.space[f]) for f in ATTRIBUTE_FIELDS]
        self.heads = PerceptionHeads(self.model.vision.channels, len(self.train_set.classes), sizes)
        # people per frame the person head reads: the most any episode of either set holds
        self.max_people = max(self.train_set.max_people, self.val_set.max_people if self.val_set else 0)
        self.person_class = self.train_set.classes.index("person")
        from safetensors.torch import load_file
        where = Path(init) if init and not resume else state_dir
        heads_file = state_dir / HEADS_FILE if resume else (Path(init) / HEADS_FILE if init else None)
        self.state = {"step": 0, "seconds": 0.0, "best": None}
        if resume:
            self.state.update(read_state_json(state_dir / "state.json",
                                              {"step": "count", "seconds": "number", "best": "number?"}))
            if bool(self.state.get("freeze_towers", False)) != self.cfg.freeze_towers:
                raise ValueError(f"{state_dir} was trained {'with' if self.state.get('freeze_towers') else 'without'}"
                                 " --freeze-towers: resume it the same way")
        self.state["freeze_towers"] = self.cfg.freeze_towers
        try:   # truncated, bit-flipped, other heads or parameters: one CheckpointError naming the folder
            saved = load_file(str(heads_file)) if heads_file is not None and heads_file.is_file() else None
            # the person head is built when it is trained (person_weight > 0) or was trained before
            has_person = saved is not None and any(k.startswith(PERSON_PREFIX) for k in saved)
            self.person_heads = PersonHeads(self.model.vision.channels, sizes) \
                if self.cfg.person_weight > 0 or has_person else None
            if saved is not None:
                self.heads.load_state_dict({k: v for k, v in saved.items() if not k.startswith(PERSON_PREFIX)})
                if has_person:
                    self.person_heads.load_state_dict({k[len(PERSON_PREFIX):]: v for k, v in saved.items()
                                                       if k.startswith(PERSON_PREFIX)})
            self.model.vision.train()
            self.optimizer = torch.optim.AdamW(self._params(), lr=self.cfg.lr, weight_decay=self.cfg.weight_decay)
            if resume:
                opt = load_file(str(state_dir / "optimizer.safetensors"))
                self._load_optimizer(opt)
        except (*STATE_READ_ERRORS, RuntimeError) as e:
            raise CheckpointError(f"{where}: {HEADS_FILE} or optimizer.safetensors cannot be read "
                                  f"({type(e).__name__}: {(str(e).strip().splitlines() or [''])[0][:100]}): "
                                  f"{RESUME_FIX}") from None

    # -- optimizer state without pickle: moments by parameter position
    def _params(self):
        return ([] if self.cfg.freeze_towers else list(self.model.vision.parameters())) + \
            list(self.heads.parameters()) + \
            (list(self.person_heads.parameters()) if self.person_heads is not None else [])

    def _save_optimizer(self, path: Path) -> None:
        from safetensors.torch import save_file
        tensors = {}
        for i, p in enumerate(self._params()):
            st = self.optimizer.state.get(p, {})
            for key, value in st.items():
                tensors[f"{i}::{key}"] = (value if torch.is_tensor(value) else torch.tensor(float(value))).cpu()
        save_file(tensors, str(path))

    def _load_optimizer(self, tensors: dict) -> None:
        params = self._params()
        for key, value in tensors.items():
            i, name = key.split("::")
            self.optimizer.state[params[int(i)]][name] = value

    def lr(self, step: int) -> float:
        c = self.cfg
        if step < c.warmup:
            return c.lr * (step + 1) / c.warmup
        frac = min((step - c.warmup) / max(c.steps - c.warmup, 1), 1.0)
        return c.lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * frac)))

    def _tensors(self, b: dict) -> dict:
        dino, siglip = self.pre(b["frames"])
        return {"dino": dino, "siglip": siglip, "class": torch.from_numpy(b["class"]),
                "depth": torch.from_numpy(b["depth"]), "attrs": torch.from_numpy(b["attrs"]),
                "person": torch.from_numpy(b["person"]), "person_attrs": torch.from_numpy(b["person_attrs"])}

    def _person_who(self, b: dict) -> torch.Tensor:
        """(N, P) person index of each true person patch, else -1 (what the votes and the person head read)."""
        n = b["class"].shape[0]
        return person_mask(b["person"].reshape(n, -1), b["class"].reshape(n, -1), self.person_class)

    def _losses(self, tokens: torch.Tensor, b: dict) -> tuple[dict, list, tuple | None]:
        """The losses, the patch heads' outputs, and the person head's (logits, present) when it has one."""
        parts = self.heads(tokens)
        out = losses(parts, b, self.cfg)
        person = None
        if self.person_heads is not None:
            person = self.person_heads(tokens, self._person_who(b), self.max_people)
            ce_person = person_loss(*person, b["person_attrs"])
            out["loss"] = out["loss"] + self.cfg.person_weight * ce_person
            out["ce_person"] = ce_person.detach()
        return out, parts, person

    def step(self, items) -> dict:
        for g in self.optimizer.param_groups:
            g["lr"] = self.lr(self.state["step"])
        b = self._tensors(self.train_set.batch(items, self.max_people))
        with torch.set_grad_enabled(not self.cfg.freeze_towers):
            tokens = patch_tokens(self.model, b["dino"], b["siglip"])
        out, _, _ = self._losses(tokens, b)
        self.optimizer.zero_grad(set_to_none=True)
        out["loss"].backward()
        torch.nn.utils.clip_grad_norm_(self._params(), 1.0)
        self.optimizer.step()
        return {k: float(v.detach()) for k, v in out.items()}

    @torch.no_grad()
    def validate(self, per_person: bool = False) -> dict:
        """Patch-class accuracy, person-patch recall and precision, depth error (all patches, and the
        true person patches), attribute accuracy; with a person head, `person_head_acc_<field>` over each
        person and frame with a true person patch (`person_head_n` of them).  `per_person` adds
        `person_acc_<field>`: one vote per person and frame, the attribute heads' log-probabilities
        averaged over that person's true person patches (`person_votes`: the same persons and frames)."""
        self.model.vision.eval()
        rng = np.random.default_rng(1234)
        items = [self.val_set.frames[i] for i in
                 rng.choice(len(self.val_set), min(self.cfg.val_frames, len(self.val_set)), replace=False)]
        person = self.person_class
        tot = {"patches": 0, "correct": 0, "person_true": 0, "person_hit": 0, "person_pred": 0,
               "depth_abs": 0.0, "person_depth_abs": 0.0, "attr_n": 0, "attr_correct": np.zeros(len(ATTRIBUTE_FIELDS)),
               "loss": 0.0, "votes": 0, "vote_correct": np.zeros(len(ATTRIBUTE_FIELDS)),
               "head_n": 0, "head_correct": np.zeros(len(ATTRIBUTE_FIELDS))}
        for i in range(0, len(items), 64):
            raw = self.val_set.batch(items[i:i + 64], self.max_people)
            b = self._tensors(raw)
            tokens = patch_tokens(self.model, b["dino"], b["siglip"])
            out, parts, person_out = self._losses(tokens, b)
            tot["loss"] += float(out["loss"]) * len(b["class"])
            pred = parts[0].argmax(-1).reshape(b["class"].shape)
            tot["patches"] += pred.numel()
            tot["correct"] += int((pred == b["class"]).sum())
            tot["person_true"] += int((b["class"] == person).sum())
            tot["person_pred"] += int((pred == person).sum())
            tot["person_hit"] += int(((pred == person) & (b["class"] == person)).sum())
            depth = torch.expm1(parts[1][..., 0]).reshape(b["depth"].shape)
            err = (depth - b["depth"].clamp(0, MAX_DEPTH_M)).abs()
            tot["depth_abs"] += float(err.sum())
            tot["person_depth_abs"] += float(err[b["class"] == person].sum())  # the distance a follower needs
            n, p = parts[0].shape[:2]
            attrs = b["attrs"].reshape(n, len(ATTRIBUTE_FIELDS), p)
            valid = attrs[:, 0] != IGNORE
            tot["attr_n"] += int(valid.sum())
            for k, lg in enumerate(parts[2:]):
                tot["attr_correct"][k] += int(((lg.argmax(-1) == attrs[:, k]) & valid).sum())
            if per_person:
                self._person_votes(self._person_who(b), attrs, parts[2:], tot)
            if person_out is not None:
                logits, present = person_out
                tot["head_n"] += int(present.sum())
                for k, lg in enumerate(logits):
                    tot["head_correct"][k] += int(((lg.argmax(-1) == b["person_attrs"][..., k]) & present).sum())
        self.model.vision.train()
        n_frames = len(items)
        return {"val_loss": tot["loss"] / n_frames, "class_acc": tot["correct"] / tot["patches"],
                "person_recall": tot["person_hit"] / max(tot["person_true"], 1),
                "person_precision": tot["person_hit"] / max(tot["person_pred"], 1),
                "depth_mae_m": tot["depth_abs"] / tot["patches"],
                "person_depth_mae_m": (tot["person_depth_abs"] / tot["person_true"] if tot["person_true"]
                                       else float("nan")),
                **{f"acc_{f}": float(c) / max(tot["attr_n"], 1)
                   for f, c in zip(ATTRIBUTE_FIELDS, tot["attr_correct"])},
                **({"person_votes": tot["votes"],
                    **{f"person_acc_{f}": float(c) / max(tot["votes"], 1)
                       for f, c in zip(ATTRIBUTE_FIELDS, tot["vote_correct"])}} if per_person else {}),
                **({"person_head_n": tot["head_n"],
                    **{f"person_head_acc_{f}": float(c) / max(tot["head_n"], 1)
                       for f, c in zip(ATTRIBUTE_FIELDS, tot["head_correct"])}}
                   if self.person_heads is not None else {})}

    @staticmethod
    def _person_votes(who: torch.Tensor, attrs: torch.Tensor, attr_logits, tot: dict) -> None:
        """Per frame and person (who: (N, P), the person index of each true person patch, else -1;
        attrs: (N, F, P)): the mean log-probability over the person's patches against their values."""
        for j in range(who.shape[0]):
            for pid in torch.unique(who[j][who[j] >= 0]).tolist():
                mask = who[j] == pid
                target = attrs[j][:, mask][:, 0]                # the same person: one value per field
                for k, lg in enumerate(attr_logits):
                    tot["vote_correct"][k] += int(lg[j][mask].log_softmax(-1).mean(0).argmax()) == int(target[k])
                tot["votes"] += 1

    def _write(self, directory: Path, state: bool) -> None:
        from safetensors.torch import save_file
        directory.mkdir(parents=True, exist_ok=True)
        save_checkpoint(self.model, self.tokenizer, directory)
        heads = {k: v.contiguous() for k, v in self.heads.state_dict().items()}
        if self.person_heads is not None:
            heads.update({PERSON_PREFIX + k: v.contiguous() for k, v in self.person_heads.state_dict().items()})
        save_file(heads, str(directory / HEADS_FILE))
        if state:
            self._save_optimizer(directory / "optimizer.safetensors")
            (directory / "state.json").write_text(json.dumps(self.state) + "\n")

    def save_state(self) -> None:
        """OUT/last: written to last.tmp and swapped in; a kill between the renames leaves last.old,
        which --resume takes."""
        last = self.out / STATE_DIR
        tmp, old = last.with_name(STATE_DIR + ".tmp"), last.with_name(STATE_DIR + ".old")
        _rmtree(tmp)
        self._write(tmp, state=True)
        if last.exists():
            _rmtree(old)
            last.rename(old)
        tmp.rename(last)
        _rmtree(old)

    def save_result(self) -> None:
        """The checkpoint files in OUT, each replaced atomically (OUT/last and metrics.csv stay)."""
        import os
        tmp = self.out / ".result.tmp"
        _rmtree(tmp)
        self._write(tmp, state=False)
        for f in tmp.iterdir():
            os.replace(f, self.out / f.name)
        _rmtree(tmp)

    def fit(self, time_limit: float | None = None, progress: bool = True) -> dict:
        from tqdm import tqdm

        from ..training.feature_cache import encoder_hash
        self.out.mkdir(parents=True, exist_ok=True)
        rng = np.random.default_rng([self.cfg.seed, self.state["step"]])
        log = open(self.out / METRICS_FILE, "a", newline="")
        writer = None
        t_start, sec0 = time.time(), self.state["seconds"]
        last_val: dict = {}
        bar = tqdm(total=self.cfg.steps, initial=self.state["step"], desc="perception", unit="step",
                   disable=not progress)
        try:
            while self.state["step"] < self.cfg.steps:
                idx = rng.choice(len(self.train_set), self.cfg.batch, replace=False)
                m = self.step([self.train_set.frames[i] for i in idx])
                self.state["step"] += 1
                self.state["seconds"] = sec0 + time.time() - t_start
                bar.update(1)
                bar.set_postfix(loss=f"{m['loss']:.3f}", cls=f"{m['ce_class']:.3f}", attr=f"{m['ce_attr']:.3f}",
                                **({"person": f"{m['ce_person']:.3f}"} if "ce_person" in m else {}))
                at_end = self.state["step"] >= self.cfg.steps or \
                    (time_limit is not None and time.time() - t_start >= time_limit)
                if self.val_set is not None and (self.state["step"] % self.cfg.val_every == 0 or at_end):
                    last_val = self.validate()
                    row = {"step": self.state["step"], "seconds": round(self.state["seconds"], 1), **m, **last_val}
                    if writer is None:
                        writer = csv.DictWriter(log, fieldnames=list(row))
                        if log.tell() == 0:
                            writer.writeheader()
                    writer.writerow(row)
                    log.flush()
                    bar.write(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()}))
                    self.save_state()
                if at_end:
                    break
        finally:
            bar.close()
            log.close()
            self.save_state()
        self.save_result()
        report = {"command": self.command, "config": asdict(self.cfg), "state": self.state,
                  "train": self.train_set.data.summary(), "val": self.val_set.data.summary() if self.val_set else None,
                  "classes": self.train_set.classes, "attribute_fields": list(ATTRIBUTE_FIELDS),
                  "val_metrics": last_val, "encoder_hash": encoder_hash(self.model),
                  "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        (self.out / REPORT_FILE).write_text(json.dumps(report, indent=1) + "\n")
        return report


def _rmtree(path: Path) -> None:
    import shutil
    shutil.rmtree(path, ignore_errors=True)


def _eval_only(p: argparse.ArgumentParser, args) -> int:
    """`--eval-only`: the validation metrics of --init's towers and heads on --val, as one JSON line."""
    if not args.init or not args.val:
        p.error("--eval-only scores --init (a perception OUT) on --val: give both")
    if not (Path(args.init) / HEADS_FILE).is_file():
        print(f"perception: {args.init} has no {HEADS_FILE}: --eval-only needs a perception OUT", file=sys.stderr)
        return 2
    try:
        cfg = PerceptionConfig(val_frames=args.val_frames)
        # The label classes and attribute values come from --val (the heads' sizes must match them).
        trainer = PerceptionTrainer(args.val, args.val, "", args.head, cfg, threads=args.threads, init=args.init)
        metrics = trainer.validate(per_person=True)
    except (ValueError, CheckpointError, ds.DatasetError) as e:
        print(f"perception: {e}", file=sys.stderr)
        return 2
    print(json.dumps({"init": str(args.init), "val": [str(v) for v in args.val], "frames": cfg.val_frames,
                      **metrics}))
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="perception", description="Pretrain the tiny towers on single frames "
                                "against the simulator's labels.")
    p.add_argument("--data", nargs="+", default=None, help="gen_data directories with labels (to train on)")
    p.add_argument("--val", nargs="*", default=[], help="validation gen_data directories")
    p.add_argument("--out", default=None)
    p.add_argument("--head", default="dual-td", help="head of the checkpoint OUT becomes (single, dual-pa, dual-td)")
    p.add_argument("--steps", type=int, default=PerceptionConfig.steps)
    p.add_argument("--batch", type=int, default=PerceptionConfig.batch)
    p.add_argument("--lr", type=float, default=PerceptionConfig.lr)
    p.add_argument("--person-weight", type=float, default=PerceptionConfig.person_weight,
                   help="weight of the per-person attribute head's loss (0: no person head)")
    p.add_argument("--freeze-towers", action="store_true",
                   help="train the heads only, on the towers of --init (a probe of what they encode)")
    p.add_argument("--val-every", type=int, default=PerceptionConfig.val_every)
    p.add_argument("--time-limit", type=float, default=None, help="seconds for this run (state saved)")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--resume", action="store_true")
    p.add_argument("--init", default=None, help="start from a perception OUT's towers and heads (new optimizer)")
    p.add_argument("--eval-only", action="store_true",
                   help="score --init's towers and heads on --val (--val-frames frames) and print the metrics as "
                        "one JSON line; trains nothing and writes nothing (--out is not needed)")
    p.add_argument("--val-frames", type=int, default=PerceptionConfig.val_frames,
                   help="validation frames drawn (seeded) from --val")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    if args.eval_only:
        return _eval_only(p, args)
    if args.data is None or args.out is None:
        p.error("--data and --out are required (except with --eval-only)")
    try:
        cfg = PerceptionConfig(lr=args.lr, batch=args.batch, steps=args.steps, val_every=args.val_every,
                               person_weight=args.person_weight, freeze_towers=args.freeze_towers,
                               val_frames=args.val_frames)
        if args.resume and args.init:
            raise ValueError("--resume continues OUT/last; --init starts from another run: pick one")
        trainer = PerceptionTrainer(args.data, args.val, args.out, args.head, cfg, args.resume, args.threads,
                                    command=" ".join(sys.argv), init=args.init)
        report = trainer.fit(args.time_limit, progress=not args.no_progress)
    except (ValueError, CheckpointError, ds.DatasetError) as e:
        print(f"perception: {e}", file=sys.stderr)
        return 2
    print(json.dumps({"step": report["state"]["step"], **report["val_metrics"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
