"""`ros2 run uesf_policy_node train`: behaviour cloning of SeekFollow-VLA on expert episodes.

    train --preset tiny --head dual-td --data data/train --val data/val --out runs/tiny-dual-td
    train ... --resume                                  # continue from OUT/last
    torchrun --nproc_per_node 8 -m uesf_policy_node.training.train --preset open ... --dino-path ... (GPUs)

Losses are the model's own `forward(batch)` (model.md "Losses"): L_wp masked
MSE on scaled waypoints; dual-td adds beta_nav * L_wp + CE(router, z).

Batches (CPU-friendly, and the same on GPUs): a batch is a few chunks of
windows from the same episodes (dataset.ChunkBatchSampler); every frame the
batch needs is encoded ONCE with model.encode_frames and the windows gather
their fine / coarse tokens from it (model.window_tokens), instead of encoding
32 frames per window.  Gradients flow through the towers as usual.
--loader-workers N: N DataLoader worker processes decode and pre-process
those batches ahead of the step (BatchLoader; the same batches, in the same
order, as in-process).

Output directory OUT:
    OUT/config.json, model.safetensors, tokenizer.json   the BEST checkpoint (lowest validation loss;
                                                         "trained": true), loadable by PolicyRuntime
    OUT/training.json     training metadata (command, hyper-parameters, data, steps, best, throughput)
    OUT/metrics.csv       step, epoch, phase, loss, l_wp, ce, router_acc, lr, val_loss, samples/s, ...
    OUT/last/             the latest state for --resume: a checkpoint + optimizer.safetensors
                          (AdamW moments, no pickle) + trainer_state.json

Multi-GPU: launched by torchrun (RANK / WORLD_SIZE / LOCAL_RANK in the
environment), the same script uses DistributedDataParallel (--strategy ddp) or
FSDP's fully_shard (--strategy fsdp; checkpoints gathered into the same one
directory), bf16 autocast on CUDA, batches sharded across ranks, and rank 0
logs and saves.  --grad-accum / --global-batch (global batch = batch x ranks x
accumulation) and --grad-checkpointing; memory per rank: memory_plan.py.

Plain torch; no rclpy.
"""
from __future__ import annotations

import argparse
import os
import sys
from dataclasses import asdict

from ..model.checkpoint import CheckpointError
from ..model.configuration_seekfollow import HEADS, TOKEN_ORDERS
from ..model.presets import preset_names
from ..training import dataset as ds
from .optim import DEFAULT_HPARAMS_FOR, HPARAM_PRESETS, OptimConfig
from .trainer import SELECT_ON, STRATEGIES, TrainConfig, Trainer

# The CLI's surface: what parse_args returns and main runs.
__all__ = ["TrainConfig", "Trainer", "main", "parse_args"]


# --------------------------------------------------------------------------- CLI
def parse_args(argv=None) -> TrainConfig:
    p = argparse.ArgumentParser(prog="train", description="Train SeekFollow-VLA on gen_data expert episodes.")
    p.add_argument("--preset", choices=preset_names(), default="tiny", help="model preset")
    p.add_argument("--head", choices=HEADS, required=True)
    p.add_argument("--data", nargs="+", required=True, help="training dataset directories (gen_data --out)")
    p.add_argument("--val", nargs="+", default=[], help="validation dataset directories")
    p.add_argument("--data-repeat", nargs="+", type=int, default=None, metavar="N",
                   help="per --data directory: times its windows appear per epoch (default 1 each), e.g. to "
                        "weight on-policy rounds")
    p.add_argument("--out", required=True, help="output checkpoint directory")
    p.add_argument("--hparams", choices=sorted(HPARAM_PRESETS), default=None,
                   help="hyper-parameter preset (default: tiny for --preset tiny, paper otherwise)")
    p.add_argument("--steps", type=int, default=None, help="total optimiser steps (default: max epochs)")
    p.add_argument("--epochs", type=int, default=None, help="max epochs (preset: 10)")
    p.add_argument("--batch", type=int, default=None, help="windows per step and rank (preset: 22)")
    p.add_argument("--lr", type=float, default=None, help="peak learning rate (tiny: 5e-4, paper: 2e-5)")
    p.add_argument("--warmup", type=int, default=None)
    p.add_argument("--weight-decay", type=float, default=None)
    p.add_argument("--val-every", type=int, default=None, help="steps between validations")
    p.add_argument("--patience", type=int, default=None, help="validations without improvement before stopping")
    p.add_argument("--chunk-len", type=int, default=None, help="windows per episode chunk")
    p.add_argument("--stride", type=int, default=None, help="steps between the windows of a chunk")
    p.add_argument("--val-batches", type=int, default=50)
    p.add_argument("--log-every", type=int, default=10)
    p.add_argument("--save-every", type=int, default=200)
    p.add_argument("--stop-after", type=int, default=None, help="stop this run after N steps (resume later)")
    p.add_argument("--time-limit", type=float, default=None, help="stop this run after S seconds (resume later)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last")
    p.add_argument("--init", default=None, help="start from this checkpoint's weights")
    p.add_argument("--outcomes", nargs="+", default=None, metavar="OUTCOME", choices=ds.EPISODE_OUTCOMES,
                   help="train on the --data episodes that ended so only (index.json's outcome: success, "
                        "final_step_fail, lost, collision, not_found); the teacher's own episodes, not a "
                        "round's, where the student drove (default: all; --val keeps all)")
    p.add_argument("--convert-head", action="store_true",
                   help="with --init of another head: keep its towers, projector, backbone and auxiliary "
                        "heads, carry its action heads over to --head (dual-pa <-> dual-td keep all; to single "
                        "the follow head; from single both heads copy it, the router new)")
    p.add_argument("--freeze-vision", action="store_true",
                   help="freeze the towers and read the frames' cached tokens (run feature_cache first)")
    p.add_argument("--grad-accum", type=int, default=None,
                   help="micro-batches accumulated per optimiser step (default 1)")
    p.add_argument("--global-batch", type=int, default=None,
                   help="windows per optimiser step over all ranks = batch x ranks x accumulation (picks "
                        "--grad-accum for the ranks at hand)")
    p.add_argument("--strategy", choices=STRATEGIES, default="ddp",
                   help="under torchrun: ddp (replicated) or fsdp (fully_shard: weights, gradients and AdamW "
                        "state sharded over the ranks)")
    p.add_argument("--loader-workers", type=int, default=0,
                   help="DataLoader worker processes (per rank) that decode and pre-process the frames ahead "
                        "of the training step (default 0: in the training process; not used with "
                        "--freeze-vision)")
    p.add_argument("--grad-checkpointing", action="store_true",
                   help="activation checkpointing of the backbone's layers (and the towers' when trained)")
    p.add_argument("--aux-heads", action="store_true",
                   help="auxiliary target heads on E_T (visible, bearing, distance; needs labelled data)")
    p.add_argument("--aux-weight", type=float, default=None, help="weight of the auxiliary loss (default 0.2)")
    p.add_argument("--grid-pos-embed", action="store_true",
                   help="learnt 2-D position embedding added to the projected visual tokens (docs/model.md)")
    p.add_argument("--history-stride", type=int, default=None, metavar="S",
                   help="history frames every S-th frame: 31 x S x 0.1 s of memory (default: the --init "
                        "checkpoint's, else 1; docs/model.md)")
    p.add_argument("--token-noise", type=float, default=0.0,
                   help="--freeze-vision: Gaussian noise on the cached tokens, x each channel's std (training only)")
    p.add_argument("--token-dropout", type=float, default=0.0,
                   help="--freeze-vision: share of cached tokens zeroed per window (training only)")
    p.add_argument("--history-dropout", type=float, default=0.0, metavar="P",
                   help="--freeze-vision: share of training windows whose history is the current frame repeated "
                        "(against copying the past motion; docs/training.md)")
    p.add_argument("--history-dropout-scope", choices=("all", "in-view"), default="all",
                   help="which windows --history-dropout may still: all, or only those whose current frame shows "
                        "the target (a hidden target's turn needs the history)")
    p.add_argument("--memory-bins", type=int, default=None, metavar="N",
                   help="memory head on E_T: the target's last-seen sector (N over 360 deg) and distance, "
                        "needs labelled data (default: the --init checkpoint's, else none; docs/training.md)")
    p.add_argument("--memory-weight", type=float, default=None, help="weight of the memory loss (default 0.5)")
    p.add_argument("--token-order", choices=TOKEN_ORDERS, default=None,
                   help="the backbone's token order: visual_then_text (visual tokens, then the instruction) or "
                        "text_then_visual (the instruction first, so every patch sees it; E_T at the EOS after "
                        "the visual tokens). Default: the --init checkpoint's, else visual_then_text; docs/model.md")
    p.add_argument("--target-patch-weight", type=float, default=None, metavar="W",
                   help="target-patch head: per fine token of the current frame, 'this patch shows the target', "
                        "BCE with weight W; needs --token-order text_then_visual and labelled data (default: the "
                        "--init checkpoint's, else none; docs/training.md)")
    p.add_argument("--hidden-repeat", type=int, default=1, metavar="K",
                   help="training windows whose current frame does not show the target appear K times per epoch "
                        "(the regain is rare in the data and decides the episode; needs labelled data)")
    p.add_argument("--select-on", choices=SELECT_ON, default="paper",
                   help="the validation figure that keeps the best checkpoint and counts patience: paper = the "
                        "paper's loss (L_wp; dual-td 10 L_wp + CE), total = with the auxiliary and memory terms "
                        "(default paper)")
    p.add_argument("--vision-from", default=None, metavar="CKPT",
                   help="with --init: take the towers from this checkpoint (e.g. a longer perception run), "
                        "keep --init's projector, backbone and heads; cache the data with CKPT")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu", help="cpu | cuda (one GPU per rank under torchrun)")
    p.add_argument("--amp", choices=("auto", "bf16", "none"), default="auto")
    p.add_argument("--threads", type=int, default=None, help="CPU intra-op threads")
    p.add_argument("--dino-path", default=None, help="open/paper: local DINOv3 directory")
    p.add_argument("--siglip-path", default=None, help="open/paper: local SigLIP directory")
    p.add_argument("--qwen3-path", default=None, help="open/paper: local Qwen3 directory")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    hp_name = a.hparams or DEFAULT_HPARAMS_FOR.get(a.preset, "paper")
    over = {k: v for k, v in (("lr", a.lr), ("batch", a.batch), ("max_epochs", a.epochs), ("warmup", a.warmup),
                              ("weight_decay", a.weight_decay), ("val_every", a.val_every),
                              ("patience", a.patience), ("chunk_len", a.chunk_len), ("stride", a.stride))
            if v is not None}
    try:
        hp = OptimConfig(**{**asdict(HPARAM_PRESETS[hp_name]), **over})
        return TrainConfig(preset=a.preset, head=a.head, data=a.data, val=a.val, data_repeat=a.data_repeat,
                           out=a.out, hparams=hp_name, hp=hp,
                           steps=a.steps, stop_after=a.stop_after, time_limit=a.time_limit,
                           val_batches=a.val_batches, log_every=a.log_every, save_every=a.save_every, seed=a.seed,
                           device=a.device, amp=a.amp, threads=a.threads, resume=a.resume, init=a.init,
                           convert_head=a.convert_head,
                           freeze_vision=a.freeze_vision, aux_heads=a.aux_heads, aux_weight=a.aux_weight,
                           grid_pos_embed=a.grid_pos_embed, history_stride=a.history_stride,
                           token_noise=a.token_noise, token_dropout=a.token_dropout,
                           history_dropout=a.history_dropout, history_dropout_scope=a.history_dropout_scope,
                           memory_bins=a.memory_bins, memory_weight=a.memory_weight, hidden_repeat=a.hidden_repeat,
                           token_order=a.token_order, target_patch_weight=a.target_patch_weight,
                           outcomes=tuple(a.outcomes) if a.outcomes else None,
                           select_on=a.select_on, vision_from=a.vision_from,
                           grad_accum=a.grad_accum, global_batch=a.global_batch,
                           grad_checkpointing=a.grad_checkpointing, strategy=a.strategy,
                           loader_workers=a.loader_workers,
                           dino_path=a.dino_path, siglip_path=a.siglip_path, qwen3_path=a.qwen3_path,
                           progress=not a.no_progress,
                           command="train " + " ".join(argv if argv is not None else sys.argv[1:]))
    except ValueError as e:
        p.error(str(e))


def main(argv=None) -> int:
    cfg = parse_args(argv)
    try:
        trainer = Trainer(cfg)
        state = trainer.fit()
    except (ds.DatasetError, CheckpointError, FloatingPointError, ValueError) as e:
        print(f"train: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130   # the state was saved (Trainer.fit says where)
    if trainer.dist.main:
        if state.get("kept") == "last" and cfg.val:
            kept = (f"no validation beat step 0's ({cfg.select_on} loss {state['best_val']:.6g}), so OUT holds the "
                    f"last weights (step {state['best_step']})")
        elif cfg.val:
            kept = f"best val ({cfg.select_on} loss) {state['best_val']:.6g} at step {state['best_step']}"
        else:
            kept = "no validation: the last weights"
        print(f"train: stopped ({state['stopped']}) at step {state['step']} / {trainer.total_steps}, epoch "
              f"{state['epoch']}, {kept}, {state['train_seconds']:.0f} s; checkpoint {cfg.out}")
        base = trainer.val_baselines()
        if base is not None:
            print(f"train: image-blind val L_wp baselines on the same batches: mean waypoints {base['mean']:.4g}, "
                  f"per-stage mean {base['stage_mean']:.4g} (a model below these has learnt from the images)")
    return 0


def _exit(rc: int) -> None:
    """Leave with `rc`.  A rank under torchrun flushes its output and leaves with os._exit: after
    destroy_process_group, the interpreter's finalisation can hang now and then (gloo and autograd
    worker threads racing the GIL's teardown, pytorch/pytorch#75097), with every file already
    written, and torchrun then waits for that rank for ever.  Seen once in the suite (2 CPU ranks,
    a DDP resume): the run had printed its last line and saved, and torchrun waited 300 s."""
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    sys.exit(rc)


if __name__ == "__main__":
    _exit(main())
