"""Memory per rank of a training configuration, estimated without any weights.

    python -m uesf_policy_node.training.memory_plan --preset paper --head dual-td --batch 4 \\
        --strategy fsdp --ranks 8 --freeze-vision [--grad-checkpointing] [--json]
    python -m uesf_policy_node.training.memory_plan --sweep      # the table of docs/training.md

The model is built on the meta device (shapes only, nothing allocated), so the
open and paper presets plan on any CPU.  Every figure is an ESTIMATE, per rank,
of what `train` holds at its peak:

weights      fp32 master parameters (the trainer keeps fp32 and computes in bf16
             under autocast / FSDP mixed precision); FSDP shards them by ranks.
compute copies  bf16 copies of the weights a step computes with: DDP's autocast
             keeps one per matrix used in the forward (embedding lookups are not
             cast); FSDP holds the unsharded bf16 parameters of the unit running
             and the one prefetched, plus that unit's unsharded gradient (bf16 and
             its fp32 copy for the fp32 reduce-scatter).  None in fp32 on a CPU.
gradients    fp32, trainable parameters only (FSDP: sharded).  DDP is built with
             gradient_as_bucket_view, so its buckets are not a second copy.
optimizer    AdamW exp_avg + exp_avg_sq, fp32, trainable only (FSDP: sharded).
activations  what autograd keeps for the backward of one micro-batch (below),
             plus one layer's worth of transient gradients during the backward.
step temp    the optimiser step's temporaries: torch's foreach AdamW (the CUDA
             default) allocates one fp32 tensor the size of this rank's trainable
             parameters; on a CPU the per-parameter loop needs only the largest.
             It is taken as max(activations, step temp): the step runs after the
             backward has freed the activations.
overhead     CUDA only: 1 GiB (context, cuBLAS workspace) + 5 % allocator slack.

Activations are counted per layer and token from what autograd saves in the
transformers implementations used here (Qwen3DecoderLayer, DINOv3ViTLayer,
SiglipEncoderLayer, PyTorch SDPA, which saves no S x S attention matrix), in
bytes per token, for fp32 and for bf16 autocast (where norms run in fp32 and
every linear saves its own bf16 cast of its input).  D = width, I = MLP width,
Hq = heads x head_dim, Hkv = kv heads x head_dim:

    Qwen3 layer   fp32: 24 D + 16 Hq + 16 Hkv + 16 I    bf16: 22 D + 10 Hq + 10 Hkv + 8 I
    DINOv3 layer  fp32: 44 D + 8 I                       bf16: 30 D + 4 I
    SigLIP layer  fp32: 32 D + 8 I                       bf16: 24 D + 4 I

With gradient checkpointing (transformers' own, non-reentrant) a layer keeps
only its input (the residual stream: 2 D bytes per token in the bf16 backbone,
4 D in the towers, whose residual stream stays fp32) and one layer is
recomputed at a time in the backward.  Either way one layer's worth of
gradients is in flight in the backward (the largest layer; two with
checkpointing: the recomputed one and its gradients).  The backbone sees 188 visual tokens +
the instruction (`--text-tokens`, 40 by default) per window; trained towers see
every unique frame of a batch: ceil(batch / chunk_len) chunks x
(window - 1 + chunk_len) frames (at most batch x window), as the trainer's
ChunkBatchSampler builds them.  With --freeze-vision the towers never run.
"""
from __future__ import annotations

import argparse
import json
import math
import re
import sys
from dataclasses import asdict, dataclass

import torch

GIB = 1024 ** 3
STRATEGIES = ("ddp", "fsdp")
PRECISIONS = ("bf16", "fp32")
DEVICES = ("cuda", "cpu")
DEFAULT_TEXT_TOKENS = 40  # a fused instruction in Qwen3's tokenizer, EOS included (ours)
CUDA_CONTEXT_BYTES = 1 * GIB
CUDA_ALLOCATOR_SLACK = 0.05
# AdamW: exp_avg + exp_avg_sq in fp32.
ADAM_BYTES = 8
FP32, BF16 = 4, 2

# Activation bytes per token per layer: (D, Hq, Hkv, I) coefficients, see the module docstring.
_LAYER_COEFFS = {
    ("qwen3", "fp32"): (24, 16, 16, 16), ("qwen3", "bf16"): (22, 10, 10, 8),
    ("dino", "fp32"): (44, 0, 0, 8), ("dino", "bf16"): (30, 0, 0, 4),
    ("siglip", "fp32"): (32, 0, 0, 8), ("siglip", "bf16"): (24, 0, 0, 4),
}


@dataclass
class PlanConfig:
    """One training configuration to plan (the `train` options that change memory)."""

    preset: str = "paper"
    head: str = "dual-td"
    batch: int = 4  # windows per rank and micro-batch (train --batch)
    ranks: int = 1
    strategy: str = "ddp"
    freeze_vision: bool = False
    grad_checkpointing: bool = False
    grad_accum: int = 1
    precision: str = "bf16"  # bf16 autocast / FSDP mixed precision, or fp32
    device: str = "cuda"
    text_tokens: int = DEFAULT_TEXT_TOKENS
    chunk_len: int = 4  # windows per episode chunk (train --chunk-len)
    frames: int | None = None  # unique frames per micro-batch; None = from batch and chunk_len
    gpu_gb: float = 80.0  # the card's memory, for the "fits" verdict

    def __post_init__(self):
        if self.strategy not in STRATEGIES:
            raise ValueError(f"--strategy {self.strategy!r}: use one of {STRATEGIES}")
        if self.precision not in PRECISIONS or self.device not in DEVICES:
            raise ValueError(f"--precision must be one of {PRECISIONS}, --device one of {DEVICES}")
        if self.device == "cpu" and self.precision == "bf16":
            raise ValueError("on a CPU train runs in fp32: use --precision fp32 with --device cpu")
        if min(self.batch, self.ranks, self.grad_accum, self.chunk_len, self.text_tokens) < 1:
            raise ValueError("--batch, --ranks, --grad-accum, --chunk-len and --text-tokens must be >= 1")

    @property
    def global_batch(self) -> int:
        return self.batch * self.ranks * self.grad_accum


# --------------------------------------------------------------------------- the model on meta
def build_meta_model(preset: str, head: str):
    """SeekFollowVLA of a preset on the meta device: shapes and configs only, no memory."""
    from ..model.modeling_seekfollow import SeekFollowVLA
    from ..model.presets import make_config
    with torch.device("meta"):
        return SeekFollowVLA(make_config(preset, head))


def _group(name: str) -> str:
    """Parameter name -> its FSDP unit in trainer.py (towers, embedding, each decoder layer, the rest)."""
    m = re.match(r"backbone\.layers\.(\d+)\.", name)
    if m:
        return f"backbone.layers.{m.group(1)}"
    for prefix in ("vision.dino", "vision.siglip", "backbone.embed_tokens"):
        if name.startswith(prefix + "."):
            return prefix
    return "root"


def parameter_counts(model, freeze_vision: bool) -> dict:
    """Trainable / frozen counts, the counts per FSDP unit and the largest parameter."""
    units: dict[str, int] = {}
    trainable = frozen = embedding = largest = 0
    for name, p in model.named_parameters():
        n = p.numel()
        units[_group(name)] = units.get(_group(name), 0) + n
        largest = max(largest, n)
        if freeze_vision and name.startswith("vision."):
            frozen += n
        else:
            trainable += n
        if name.startswith("backbone.embed_tokens."):
            embedding += n
    vision = units.get("vision.dino", 0) + units.get("vision.siglip", 0)
    return {"total": trainable + frozen, "trainable": trainable, "frozen": frozen, "vision": vision,
            "embedding": embedding, "largest_param": largest, "units": units}


# --------------------------------------------------------------------------- activations
def layer_bytes_per_token(kind: str, precision: str, d: int, hq: int = 0, hkv: int = 0, inter: int = 0) -> int:
    """Bytes autograd keeps per token for one layer of `kind` (qwen3 | dino | siglip)."""
    cd, cq, ckv, ci = _LAYER_COEFFS[(kind, precision)]
    return cd * d + cq * hq + ckv * hkv + ci * inter


def frames_per_batch(batch: int, chunk_len: int, window: int) -> int:
    """Unique frames of a batch of `batch` windows cut in chunks of `chunk_len` consecutive steps."""
    chunks = math.ceil(batch / chunk_len)
    return min(chunks * (window - 1 + chunk_len), batch * window)


def _tower_dims(model) -> dict:
    cfg = model.config
    out = {}
    for kind, tower in (("dino", model.vision.dino), ("siglip", model.vision.siglip)):
        c = tower.config
        grid = cfg.image_size // c.patch_size
        prefix = 1 + int(getattr(c, "num_register_tokens", 0)) if kind == "dino" else 0
        out[kind] = {"d": c.hidden_size, "inter": c.intermediate_size, "layers": c.num_hidden_layers,
                     "grid": grid, "tokens": grid * grid + prefix}
    return out


def activation_bytes(model, pc: PlanConfig) -> dict:
    """Activations of one micro-batch on one rank: backbone, projector and heads, towers (if trained)."""
    cfg = model.config
    prec = pc.precision
    el = BF16 if prec == "bf16" else FP32
    q = model.backbone.config
    hd = getattr(q, "head_dim", None) or q.hidden_size // q.num_attention_heads
    d, hq, hkv = q.hidden_size, q.num_attention_heads * hd, q.num_key_value_heads * hd
    seq = cfg.num_visual_tokens + pc.text_tokens
    tokens = pc.batch * seq
    per_layer = layer_bytes_per_token("qwen3", prec, d, hq, hkv, q.intermediate_size) * tokens
    n_layers = q.num_hidden_layers
    if pc.grad_checkpointing:
        backbone = n_layers * el * d * tokens  # the layer inputs; + one layer recomputed (below)
    else:
        backbone = n_layers * per_layer
    # Final RMSNorm, the projector (C -> D -> D, on the 188 visual tokens) and the heads (B rows).
    c = model.vision.channels
    proj_per_token = (FP32 * c + 2 * FP32 * d) if prec == "fp32" else (BF16 * c + 2 * BF16 * d)
    extra = 2 * FP32 * d * tokens + proj_per_token * pc.batch * cfg.num_visual_tokens
    # Cached tokens fed in (freeze-vision) or the gathered window tokens: fine + coarse per window, fp32.
    window_inputs = FP32 * c * pc.batch * (cfg.fine_tokens + cfg.history * cfg.coarse_tokens)
    # The backward's transient: one layer's gradients in flight, and with checkpointing one layer
    # recomputed at a time (the largest of all checkpointed layers).
    layers = 2 if pc.grad_checkpointing else 1
    out = {"backbone": backbone, "projector_and_inputs": extra + window_inputs, "towers": 0,
           "frames": 0, "seq_len": seq, "transient": layers * per_layer}
    if pc.freeze_vision:
        return out
    frames = pc.frames or frames_per_batch(pc.batch, pc.chunk_len, cfg.window)
    towers, largest_layer = 0, per_layer
    for kind, t in _tower_dims(model).items():
        layer = layer_bytes_per_token(kind, prec, t["d"], inter=t["inter"]) * t["tokens"] * frames
        largest_layer = max(largest_layer, layer)
        if pc.grad_checkpointing:
            towers += t["layers"] * FP32 * t["d"] * t["tokens"] * frames
        else:
            towers += t["layers"] * layer
        # Saved pixels of the patch embedding (fp32, or its bf16 cast) and the final LayerNorm's input.
        towers += frames * (3 * cfg.image_size ** 2 * el + FP32 * t["d"] * t["tokens"])
        if t["grid"] != cfg.grid_size:  # the resampled grid's input, kept by adaptive pooling
            towers += frames * FP32 * t["d"] * t["grid"] ** 2
    towers += frames * FP32 * c * cfg.grid_size ** 2  # the concatenated grid, kept by GridPool
    out.update(towers=towers, frames=frames, transient=layers * largest_layer)
    return out


# --------------------------------------------------------------------------- the plan
def plan(pc: PlanConfig, model=None) -> dict:
    """Per-rank memory estimate (bytes) of `pc`; see the module docstring for every assumption."""
    model = model if model is not None else build_meta_model(pc.preset, pc.head)
    counts = parameter_counts(model, pc.freeze_vision)
    shard = pc.ranks if pc.strategy == "fsdp" else 1
    mixed = pc.precision == "bf16"
    weights = FP32 * counts["total"] / shard
    grads = FP32 * counts["trainable"] / shard
    optimizer = ADAM_BYTES * counts["trainable"] / shard
    if not mixed:
        copies = 0.0
    elif pc.strategy == "ddp":
        used = counts["total"] - counts["embedding"] - (counts["vision"] if pc.freeze_vision else 0)
        copies = BF16 * used
    else:
        units = {k: v for k, v in counts["units"].items()
                 if not (pc.freeze_vision and k.startswith("vision."))}
        unit = max(units.values())
        copies = 2 * BF16 * unit + (BF16 + FP32) * unit  # running + prefetched unit, its unsharded grads
    act = activation_bytes(model, pc)
    activations = act["backbone"] + act["projector_and_inputs"] + act["towers"] + act["transient"]
    step_temp = (FP32 * counts["trainable"] / shard) if pc.device == "cuda" else FP32 * counts["largest_param"]
    peak_dynamic = max(activations, step_temp)
    subtotal = weights + copies + grads + optimizer + peak_dynamic
    overhead = (CUDA_CONTEXT_BYTES + CUDA_ALLOCATOR_SLACK * subtotal) if pc.device == "cuda" else 0.0
    total = subtotal + overhead
    return {"config": asdict(pc) | {"global_batch": pc.global_batch},
            "parameters": {k: v for k, v in counts.items() if k != "units"},
            "fsdp_units": len(counts["units"]) if pc.strategy == "fsdp" else None,
            "seq_len": act["seq_len"], "frames_per_batch": act["frames"],
            "bytes": {"weights": weights, "compute_copies": copies, "gradients": grads, "optimizer": optimizer,
                      "activations": activations, "activations_backbone": act["backbone"],
                      "activations_towers": act["towers"],
                      "activations_other": act["projector_and_inputs"] + act["transient"],
                      "step_temp": step_temp, "overhead": overhead, "total": total,
                      "training_state": grads + optimizer + peak_dynamic},
            "fits": total <= pc.gpu_gb * 1e9 if pc.device == "cuda" else None}


def format_plan(p: dict) -> str:
    c, b, n = p["config"], p["bytes"], p["parameters"]
    lines = [f"memory plan (estimated, per rank): {c['preset']} {c['head']}, {c['strategy']} x {c['ranks']} "
             f"rank(s), batch {c['batch']} x accum {c['grad_accum']} = global batch {c['global_batch']}, "
             f"{c['precision']} on {c['device']}, towers {'frozen (cached)' if c['freeze_vision'] else 'trained'}, "
             f"grad checkpointing {'on' if c['grad_checkpointing'] else 'off'}",
             f"parameters: {n['total'] / 1e9:.3f} B ({n['trainable'] / 1e9:.3f} B trainable, "
             f"{n['frozen'] / 1e9:.3f} B frozen); sequence {p['seq_len']} tokens"
             + (f"; {p['frames_per_batch']} frames per micro-batch through the towers"
                if p["frames_per_batch"] else ""),
             f"{'':2}{'item':<26}{'GiB':>9}"]
    rows = [("weights (fp32 master)", "weights"), ("compute copies (bf16)", "compute_copies"),
            ("gradients (fp32)", "gradients"), ("AdamW state (2 x fp32)", "optimizer"),
            ("activations", "activations"), ("  backbone", "activations_backbone"),
            ("  towers", "activations_towers"), ("  projector, inputs, bwd", "activations_other"),
            ("optimizer step temp", "step_temp"), ("overhead (CUDA)", "overhead"), ("total", "total")]
    for label, key in rows:
        lines.append(f"{'':2}{label:<26}{b[key] / GIB:>9.2f}")
    if p["fits"] is not None:
        lines.append(f"fits a {c['gpu_gb']:g} GB card: {'yes' if p['fits'] else 'NO'}")
    return "\n".join(lines)


# --------------------------------------------------------------------------- the docs table
SWEEP: tuple[dict, ...] = (
    dict(preset="open", strategy="ddp", ranks=1, batch=22, freeze_vision=False, grad_checkpointing=False),
    dict(preset="open", strategy="ddp", ranks=1, batch=22, freeze_vision=False, grad_checkpointing=True),
    dict(preset="open", strategy="ddp", ranks=1, batch=22, freeze_vision=True, grad_checkpointing=False),
    dict(preset="open", strategy="ddp", ranks=8, batch=4, freeze_vision=False, grad_checkpointing=True),
    dict(preset="paper", strategy="ddp", ranks=1, batch=22, freeze_vision=False, grad_checkpointing=False),
    dict(preset="paper", strategy="ddp", ranks=1, batch=1, grad_accum=22, freeze_vision=True,
         grad_checkpointing=True),
    dict(preset="paper", strategy="fsdp", ranks=2, batch=11, freeze_vision=True, grad_checkpointing=False),
    dict(preset="paper", strategy="fsdp", ranks=2, batch=11, freeze_vision=True, grad_checkpointing=True),
    dict(preset="paper", strategy="fsdp", ranks=2, batch=11, freeze_vision=False, grad_checkpointing=True),
    dict(preset="paper", strategy="fsdp", ranks=2, batch=1, grad_accum=11, freeze_vision=False,
         grad_checkpointing=True),
    dict(preset="paper", strategy="fsdp", ranks=8, batch=4, freeze_vision=True, grad_checkpointing=False),
    dict(preset="paper", strategy="fsdp", ranks=8, batch=3, freeze_vision=False, grad_checkpointing=True),
    dict(preset="paper", strategy="fsdp", ranks=16, batch=2, freeze_vision=False, grad_checkpointing=True),
)


def sweep_table(head: str = "dual-td", gpu_gb: float = 80.0) -> str:
    """Markdown table of SWEEP (one meta model per preset).  GiB per rank; the total counts the larger of
    the activations and the optimiser step's temporaries (they never coexist) and the CUDA overhead."""
    models: dict[str, object] = {}
    out = ["| preset | strategy x ranks | batch x accum = global | towers | grad ckpt | weights+copies | "
           "grads+AdamW | activations | AdamW step temp | total / rank | fits 80 GB |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for row in SWEEP:
        pc = PlanConfig(head=head, gpu_gb=gpu_gb, **row)
        model = models.setdefault(pc.preset, build_meta_model(pc.preset, head))
        p = plan(pc, model)
        b = {k: v / GIB for k, v in p["bytes"].items()}
        out.append(f"| {pc.preset} | {pc.strategy} x {pc.ranks} | {pc.batch} x {pc.grad_accum} = "
                   f"{pc.global_batch} | {'frozen' if pc.freeze_vision else 'trained'} | "
                   f"{'on' if pc.grad_checkpointing else 'off'} | {b['weights'] + b['compute_copies']:.1f} | "
                   f"{b['gradients'] + b['optimizer']:.1f} | {b['activations']:.1f} | {b['step_temp']:.1f} | "
                   f"{b['total']:.1f} GiB | "
                   f"{'yes' if p['fits'] else 'no'} |")
    return "\n".join(out)


# --------------------------------------------------------------------------- CLI
def parse_args(argv=None) -> tuple[argparse.Namespace, PlanConfig | None]:
    from ..model.configuration_seekfollow import HEADS
    from ..model.presets import preset_names
    p = argparse.ArgumentParser(prog="memory_plan", description="Estimated memory per rank of a train "
                                "configuration (model built on the meta device: no weights, any CPU).")
    p.add_argument("--preset", choices=preset_names(), default="paper")
    p.add_argument("--head", choices=HEADS, default="dual-td")
    p.add_argument("--batch", type=int, default=4, help="windows per rank and micro-batch (train --batch)")
    p.add_argument("--ranks", type=int, default=1)
    p.add_argument("--strategy", choices=STRATEGIES, default="ddp")
    p.add_argument("--freeze-vision", action="store_true")
    p.add_argument("--grad-checkpointing", action="store_true")
    p.add_argument("--grad-accum", type=int, default=1)
    p.add_argument("--precision", choices=PRECISIONS, default=None, help="default: bf16 on cuda, fp32 on cpu")
    p.add_argument("--device", choices=DEVICES, default="cuda")
    p.add_argument("--text-tokens", type=int, default=DEFAULT_TEXT_TOKENS, help="instruction tokens per window")
    p.add_argument("--chunk-len", type=int, default=4)
    p.add_argument("--frames", type=int, default=None, help="unique frames per micro-batch (default: from "
                   "--batch and --chunk-len)")
    p.add_argument("--gpu-gb", type=float, default=80.0)
    p.add_argument("--json", action="store_true", help="print the plan as JSON")
    p.add_argument("--sweep", action="store_true", help="print the docs/training.md table and exit")
    a = p.parse_args(argv)
    if not (math.isfinite(a.gpu_gb) and a.gpu_gb > 0):
        p.error(f"--gpu-gb {a.gpu_gb}: give the card's memory, a finite number of GB > 0")
    if a.frames is not None and a.frames < 1:
        p.error(f"--frames {a.frames}: give 1 or more")
    if a.sweep:
        return a, None
    try:
        pc = PlanConfig(preset=a.preset, head=a.head, batch=a.batch, ranks=a.ranks, strategy=a.strategy,
                        freeze_vision=a.freeze_vision, grad_checkpointing=a.grad_checkpointing,
                        grad_accum=a.grad_accum, precision=a.precision or ("bf16" if a.device == "cuda" else "fp32"),
                        device=a.device, text_tokens=a.text_tokens, chunk_len=a.chunk_len, frames=a.frames,
                        gpu_gb=a.gpu_gb)
    except ValueError as e:
        p.error(str(e))
    return a, pc


def main(argv=None) -> int:
    a, pc = parse_args(argv)
    if pc is None:
        print(sweep_table(a.head, a.gpu_gb))
        return 0
    p = plan(pc)
    print(json.dumps(p, indent=1) if a.json else format_plan(p))
    return 0


if __name__ == "__main__":
    sys.exit(main())
