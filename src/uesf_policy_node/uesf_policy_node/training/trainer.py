"""``Trainer``: behaviour cloning of SeekFollow-VLA (``TrainConfig``), its checkpoints and metrics.

One process or one torchrun rank (DDP or FSDP); OUT/ as train.py's docstring describes it.
``routing_trace``: a dual-head checkpoint's router weights over one recorded episode.

Over ~500 lines on purpose: nearly all of it is the one ``Trainer`` class, whose
set-up, step, validation, save and resume share its state and read as one piece;
the parts that stand alone (optimiser, batches, distributed start-up) are apart.
"""
from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import platform
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..model.checkpoint import (
    RESUME_FIX,
    STATE_READ_ERRORS,
    CheckpointError,
    build_random_model,
    check_state_fields,
    convert_head,
    load_checkpoint,
    read_state_json,
    save_checkpoint,
)
from ..model.configuration_seekfollow import HEADS, TOKEN_ORDERS
from ..model.modeling_seekfollow import SeekFollowVLA
from ..model.presets import preset_names
from ..training import dataset as ds
from .batches import (
    LOADER_PREFETCH,
    BatchLoader,
    BatchMaker,
    FeatureBatchMaker,
    LoaderBatchMaker,
    WindowBatchLoss,
    router_accuracy,
    waypoint_baselines,
)
from .distributed import init_distributed
from .optim import (
    HPARAM_PRESETS,
    OptimConfig,
    load_optimizer,
    lr_at,
    make_optimizer,
    named_optimizer_state,
    read_optimizer,
    write_optimizer,
)

LAST_DIR = "last"
METRICS_FILE = "metrics.csv"
TRAINING_FILE = "training.json"
OPTIMIZER_FILE = "optimizer.safetensors"
STATE_FILE = "trainer_state.json"
BEST_TMP_DIR = ".best.tmp"
# aux_*_acc: validation accuracy of the auxiliary heads (--aux-heads), blank otherwise, with
# the names aux_loss and memory_loss report; aux_patch_recall / _precision: the target-patch head's
# (--target-patch-weight), blank without it or without target patches
AUX_ACC_FIELDS = tuple(f"aux_{n}_acc" for n in SeekFollowVLA.AUX_NAMES + SeekFollowVLA.MEMORY_NAMES) \
    + SeekFollowVLA.PATCH_FIELDS
METRIC_FIELDS = ("step", "epoch", "phase", "loss", "l_wp", "ce", "router_acc", "lr", "val_loss",
                 "samples_per_s", "unique_frames", "wall_s") + AUX_ACC_FIELDS + ("paper_loss",)
# what picks the best checkpoint and counts patience: the validation mean of
#   paper: the paper's loss (model.md "Losses": L_wp, dual-td 10 L_wp + CE), our auxiliary terms left out
#   total: the loss trained on, auxiliary and memory terms included (the only rule before 2026-12-21)
SELECT_ON = ("paper", "total")
TRAINER_STATE_VERSION = 1
STRATEGIES = ("ddp", "fsdp")
# trainer_state.json's state fields (checkpoint.read_state_json kinds): a wrong type is refused at --resume.
STATE_KINDS = {"step": "count", "epoch": "count", "batch_in_epoch": "count", "best_val": "number?",
               "best_step": "count?", "bad_validations": "count", "stopped": "str?", "train_seconds": "number",
               "samples_seen": "count", "select_on": "str?", "kept": "str?"}


class _StateView:
    """What save_checkpoint reads of a model (its config and state_dict), for a gathered state."""

    def __init__(self, config, state: dict[str, torch.Tensor]):
        self.config, self._state = config, state

    def state_dict(self) -> dict[str, torch.Tensor]:
        return self._state


# --------------------------------------------------------------------------- config
@dataclass
class TrainConfig:
    preset: str
    head: str
    data: list[str]
    out: str
    val: list[str] = field(default_factory=list)
    data_repeat: list[int] | None = None  # per --data directory: times its windows appear per epoch
    hparams: str = "tiny"
    hp: OptimConfig | None = None
    steps: int | None = None  # total optimiser steps (default: max_epochs epochs)
    stop_after: int | None = None  # stop this run after N steps (resume later); for time slicing
    time_limit: float | None = None  # stop this run after this many seconds (a last state is saved)
    val_batches: int = 50  # validation batches (per evaluation, over all ranks)
    log_every: int = 10
    save_every: int = 200  # steps between saves of OUT/last (also at every validation)
    seed: int = 0
    device: str = "cpu"
    amp: str = "auto"  # auto: bf16 autocast on CUDA, none on CPU
    threads: int | None = None
    resume: bool = False
    init: str | None = None
    convert_head: bool = False  # with init of another head: convert it (checkpoint.convert_head)
    freeze_vision: bool = False  # towers frozen; windows read the feature caches (feature_cache.py)
    grad_accum: int | None = None  # micro-batches per optimiser step (None: 1, or from global_batch)
    global_batch: int | None = None  # windows per optimiser step over all ranks: picks grad_accum
    grad_checkpointing: bool = False  # transformers' own activation checkpointing (backbone, trained towers)
    strategy: str = "ddp"  # ddp | fsdp (torch.distributed.fsdp.fully_shard), under torchrun
    loader_workers: int = 0  # DataLoader worker processes making the batches (0: in this process)
    aux_heads: bool = False  # add the auxiliary target heads on E_T (needs data with simulator labels)
    aux_weight: float | None = None  # None: the checkpoint config's (0.2)
    grid_pos_embed: bool = False  # add the learnt 2-D position embedding of the visual tokens
    history_stride: int | None = None  # the window's history stride (None: the --init checkpoint's, else 1)
    token_noise: float = 0.0  # --freeze-vision: Gaussian noise on cached tokens (x channel std), training only
    token_dropout: float = 0.0  # --freeze-vision: share of cached tokens zeroed, training only
    history_dropout: float = 0.0  # --freeze-vision: share of windows whose history is the current frame repeated
    history_dropout_scope: str = "all"  # all | in-view: only windows whose current frame shows the target
    memory_bins: int | None = None  # add the memory head with this many sectors (None: the --init checkpoint's)
    memory_weight: float | None = None  # None: the checkpoint config's (0.5)
    token_order: str | None = None  # TOKEN_ORDERS (None: the --init checkpoint's, else visual_then_text)
    target_patch_weight: float | None = None  # > 0: add the target-patch head (None: the --init checkpoint's)
    outcomes: tuple[str, ...] | None = None  # train on the episodes that ended so only (None: all)
    hidden_repeat: int = 1  # windows whose current frame does not show the target appear this many times per epoch
    select_on: str = "paper"  # SELECT_ON: the validation figure that keeps the best checkpoint
    vision_from: str | None = None  # with --init: the towers from this checkpoint (a retrained encoder)
    dino_path: str | None = None
    siglip_path: str | None = None
    qwen3_path: str | None = None
    progress: bool = True
    command: str = ""

    def __post_init__(self):
        if self.preset not in preset_names():
            raise ValueError(f"--preset {self.preset!r} unknown: use one of {preset_names()}")
        if self.head not in HEADS:
            raise ValueError(f"--head {self.head!r} unknown: use one of {HEADS}")
        if not self.data:
            raise ValueError("--data: give at least one dataset directory (made by gen_data)")
        if self.data_repeat is not None and (len(self.data_repeat) != len(self.data)
                                             or min(self.data_repeat) < 1):
            raise ValueError(f"--data-repeat: one whole number >= 1 per --data directory ({len(self.data)}), "
                             f"got {self.data_repeat}")
        if self.steps is not None and self.steps < 1:
            raise ValueError("--steps must be >= 1")
        if self.stop_after is not None and self.stop_after < 1:
            raise ValueError("--stop-after must be >= 1")
        if self.amp not in ("auto", "bf16", "none"):
            raise ValueError(f"--amp {self.amp!r}: use auto, bf16 or none")
        if self.val_batches < 1 or self.log_every < 1 or self.save_every < 1:
            raise ValueError("--val-batches, --log-every and --save-every must be >= 1")
        if self.strategy not in STRATEGIES:
            raise ValueError(f"--strategy {self.strategy!r}: use one of {STRATEGIES}")
        if self.grad_accum is not None and self.grad_accum < 1:
            raise ValueError("--grad-accum must be >= 1")
        if self.global_batch is not None and self.global_batch < 1:
            raise ValueError("--global-batch must be >= 1")
        if self.loader_workers < 0:
            raise ValueError("--loader-workers must be >= 0 (0: batches made in the training process)")
        if self.resume and self.init:
            raise ValueError("--resume continues OUT/last; --init starts from another checkpoint: pick one")
        if self.convert_head and not self.init:
            raise ValueError("--convert-head converts the --init checkpoint's head: give --init too")


def resolve_grad_accum(batch: int, ranks: int, grad_accum: int | None, global_batch: int | None) -> int:
    """Micro-batches per step: --grad-accum, or --global-batch / (batch x ranks), which must divide."""
    if global_batch is None:
        return grad_accum or 1
    per_pass = batch * ranks
    if global_batch % per_pass:
        hint = (f"use a --batch that divides {global_batch // ranks}" if global_batch % ranks == 0
                else f"{global_batch} windows do not split evenly over {ranks} rank(s)")
        raise ValueError(f"--global-batch {global_batch} is not a multiple of --batch {batch} x {ranks} rank(s) = "
                         f"{per_pass}: {hint}")
    accum = global_batch // per_pass
    if grad_accum is not None and grad_accum != accum:
        raise ValueError(f"--grad-accum {grad_accum} contradicts --global-batch {global_batch} = --batch {batch} x "
                         f"{ranks} rank(s) x {accum}: give one of them")
    return accum


# --------------------------------------------------------------------------- trainer
class Trainer:
    def __init__(self, cfg: TrainConfig):
        self.cfg = cfg
        self.hp = cfg.hp or HPARAM_PRESETS[cfg.hparams]
        device = cfg.device
        if device.startswith("cuda") and not torch.cuda.is_available():
            raise ValueError(f"--device {device} but CUDA is not available: use --device cpu")
        if cfg.select_on not in SELECT_ON:
            raise ValueError(f"--select-on {cfg.select_on!r} must be one of {', '.join(SELECT_ON)}")
        self.dist = init_distributed(device)
        if cfg.strategy == "fsdp" and not self.dist.enabled:
            raise ValueError("--strategy fsdp shards the model over torchrun's ranks: launch with torchrun "
                             "--nproc_per_node N (one process has nothing to shard with)")
        if device.startswith("cuda"):
            device = f"cuda:{self.dist.local_rank}" if self.dist.enabled else device
        self.device = device
        if device == "cpu":
            torch.set_num_threads(cfg.threads or max(1, min(4, os.cpu_count() or 1)))
        self.amp = (cfg.amp == "bf16") or (cfg.amp == "auto" and device.startswith("cuda"))
        self.out = Path(cfg.out)
        self.last = self.out / LAST_DIR
        torch.manual_seed(cfg.seed + self.dist.rank)

        self.state = {"step": 0, "epoch": 0, "batch_in_epoch": 0, "best_val": None, "best_step": None,
                      "bad_validations": 0, "stopped": None, "train_seconds": 0.0, "samples_seen": 0,
                      "select_on": cfg.select_on, "kept": None}
        if cfg.resume and self.dist.main:
            self._recover_last()   # a kill inside save_last
        if cfg.resume and self.dist.enabled:
            import torch.distributed as dist
            dist.barrier()
        self.model, self.tokenizer = self._build_model()
        self.config = self.model.config
        self.model.to(self.device).train()
        if cfg.grad_checkpointing:
            self._enable_grad_checkpointing()

        self.train_set = ds.ExpertDataset(cfg.data, self.config.window, self.config.num_waypoints,
                                          self.config.history_stride, outcomes=cfg.outcomes)
        self.val_set = ds.ExpertDataset(cfg.val, self.config.window, self.config.num_waypoints,
                                        self.config.history_stride) if cfg.val \
            else None
        if cfg.hidden_repeat < 1 or int(cfg.hidden_repeat) != cfg.hidden_repeat:
            raise ValueError(f"--hidden-repeat {cfg.hidden_repeat} must be a whole number >= 1")
        for d in filter(None, (self.train_set, self.val_set)):
            if tuple(d.image_size) != (self.config.image_size, self.config.image_size):
                raise ds.DatasetError(f"data in {d.directories[0]} is {d.image_size[0]} px but the model takes "
                                      f"{self.config.image_size}: regenerate with gen_data --image-size "
                                      f"{self.config.image_size}")
            # the options that learn from (or sample by) the simulator's labels
            needs = [flag for flag, on in (("--aux-heads", self.config.aux_heads),
                                           ("--memory-bins", self.config.memory_bins),
                                           ("--target-patch-weight", self.config.target_patch_weight > 0),
                                           ("--hidden-repeat", d is self.train_set and cfg.hidden_repeat != 1)) if on]
            unlabelled = [e.path for e in d.episodes if "target_visible" not in e.labels]
            if needs and unlabelled:
                raise ds.DatasetError(f"{', '.join(needs)} need the simulator's labels, and {len(unlabelled)} "
                                      f"episodes in {d.directories[0]} have none (first: {unlabelled[0]}): "
                                      f"regenerate them with gen_data, or drop {' and '.join(needs)}")
        repeats = None if cfg.data_repeat is None else \
            [cfg.data_repeat[k] for k in self.train_set.directory_index]
        step_repeats = None if cfg.hidden_repeat == 1 else \
            [np.where(np.asarray(e.labels["target_visible"], dtype=bool), 1, int(cfg.hidden_repeat))
             for e in self.train_set.episodes]
        self.sampler = ds.ChunkBatchSampler(self.train_set.lengths, self.hp.batch, self.hp.chunk_len,
                                            self.hp.stride, cfg.seed, self.dist.rank, self.dist.world_size,
                                            repeats=repeats, step_repeats=step_repeats)
        self.grad_accum = resolve_grad_accum(self.hp.batch, self.dist.world_size, cfg.grad_accum, cfg.global_batch)
        self.global_batch = self.hp.batch * self.dist.world_size * self.grad_accum
        self.steps_per_epoch = len(self.sampler) // self.grad_accum
        if self.steps_per_epoch < 1:
            raise ds.DatasetError(f"{len(self.sampler)} batches per rank cannot fill one step of {self.grad_accum} "
                                  "accumulated batches: generate more episodes or lower --grad-accum")
        self.total_steps = cfg.steps or self.hp.max_epochs * self.steps_per_epoch
        if (cfg.token_noise or cfg.token_dropout or cfg.history_dropout) and not cfg.freeze_vision:
            raise ValueError("--token-noise, --token-dropout and --history-dropout act on the cached tokens: "
                             "add --freeze-vision")
        if cfg.freeze_vision:
            from ..training.feature_cache import encoder_hash
            for p in self.model.vision.parameters():
                p.requires_grad_(False)
            self.encoder = encoder_hash(self.model)
            maker = lambda d, train=False: FeatureBatchMaker(  # noqa: E731
                d, self.tokenizer, self.config, self.device, self.encoder, cfg.token_noise, cfg.token_dropout, train,
                cfg.history_dropout if train else 0.0, cfg.history_dropout_scope)
        else:
            self.encoder = None
            maker = lambda d, train=False: BatchMaker(d, self.tokenizer, self.config, self.device)  # noqa: E731
        self.make_train = maker(self.train_set, True)
        self.make_val = maker(self.val_set) if self.val_set \
            else None
        # --loader-workers: decoding and pre-processing in DataLoader workers.  Cached tokens (frozen
        # towers) need no decoding: FeatureBatchMaker stays in this process.
        self.loader_workers = 0 if cfg.freeze_vision else cfg.loader_workers
        self.loader: BatchLoader | None = None
        if self.loader_workers:
            makers = {"train": self.make_train, **({"val": self.make_val} if self.make_val else {})}
            self.loader = BatchLoader(makers, self.loader_workers, self.device, cfg.seed)
            self.make_train = LoaderBatchMaker(self.loader, "train")
            self.make_val = LoaderBatchMaker(self.loader, "val") if self.make_val else None

        self.loss_module = WindowBatchLoss(self.model)
        self.step_module: nn.Module = self.loss_module
        self.fsdp = self.dist.enabled and cfg.strategy == "fsdp"
        if self.fsdp:
            self._fully_shard()
        elif self.dist.enabled:
            from torch.nn.parallel import DistributedDataParallel as DDP
            ids = [self.dist.local_rank] if self.device.startswith("cuda") else None
            # DINOv3's mask_token is unused without masked pre-training: find_unused_parameters.
            # gradient_as_bucket_view: the gradients live in DDP's buckets, not in a second copy.
            self.step_module = DDP(self.loss_module, device_ids=ids, find_unused_parameters=True,
                                   gradient_as_bucket_view=True)
        self.optimizer, self.param_names = make_optimizer(self.model, self.hp)
        self._baselines: dict[str, float] | None = None
        if cfg.resume:
            self._load_last()

    # ---------------------------------------------------------------- model
    def _build_model(self):
        cfg = self.cfg
        if cfg.resume and (self.last / "model.safetensors").is_file():
            model, tok, config = load_checkpoint(self.last, "cpu")
            if config.head != cfg.head or config.preset != cfg.preset:
                raise CheckpointError(f"{self.last} is {config.preset} {config.head}, not {cfg.preset} {cfg.head}: "
                                      "resume with the same --preset/--head or use a new --out")
            if cfg.history_stride is not None and cfg.history_stride != config.history_stride:
                raise CheckpointError(f"{self.last} was trained with history stride {config.history_stride}, not "
                                      f"{cfg.history_stride}: resume with --history-stride {config.history_stride} "
                                      "or use a new --out")
            if cfg.token_order is not None and cfg.token_order != config.token_order:
                raise CheckpointError(f"{self.last} was trained with token order {config.token_order}, not "
                                      f"{cfg.token_order}: resume with --token-order {config.token_order} "
                                      "or use a new --out")
            return model, tok
        if cfg.resume:
            raise CheckpointError(f"--resume but {self.last} holds no state: drop --resume to start training")
        if cfg.vision_from and not cfg.init:
            raise ValueError("--vision-from replaces the towers of the --init checkpoint: give --init too")
        if cfg.init:
            model, tok, config = load_checkpoint(cfg.init, "cpu")
            if config.head != cfg.head:
                if not cfg.convert_head:
                    raise CheckpointError(f"--init {cfg.init} has head {config.head}, not {cfg.head}: add "
                                          f"--convert-head to start a {cfg.head} from its other weights")
                model = convert_head(model, cfg.head, seed=cfg.seed)
            if cfg.vision_from:
                _swap_vision(model, cfg.vision_from)
            return self._with_aux(model, tok)
        paths = {k: v for k, v in (("dino_path", cfg.dino_path), ("siglip_path", cfg.siglip_path),
                                   ("qwen3_path", cfg.qwen3_path)) if v}
        return self._with_aux(*build_random_model(cfg.preset, cfg.head, seed=cfg.seed, **paths))

    def _enable_grad_checkpointing(self) -> None:
        """The transformers models' own activation checkpointing, each decoder / ViT layer a unit
        (non-reentrant: no input needs requires_grad).  The towers only when they are trained."""
        kwargs = {"use_reentrant": False}
        self.model.backbone.gradient_checkpointing_enable(gradient_checkpointing_kwargs=kwargs)
        if not self.cfg.freeze_vision:
            self.model.vision.dino.gradient_checkpointing_enable(gradient_checkpointing_kwargs=kwargs)
            self.model.vision.siglip.gradient_checkpointing_enable(gradient_checkpointing_kwargs=kwargs)

    def _fully_shard(self) -> None:
        """FSDP (torch.distributed.fsdp.fully_shard): each decoder layer is a unit, the token embedding
        one, each tower (and, when trained, each of its layers) one, the rest (projector, heads, final
        norm) the root.  Frozen towers are sharded too and, never called, never gathered.  On CUDA the
        units compute in bf16 with fp32 gradient reduction (the sharded fp32 parameters are the master
        weights); on a CPU everything stays fp32."""
        import warnings

        from torch.distributed.fsdp import MixedPrecisionPolicy, fully_shard
        # The towers return views (last_hidden_state slices); nothing here modifies them in place,
        # which is what that warning is about.
        warnings.filterwarnings("ignore", message="FSDP2-wrapped module .* returned a view tensor")
        kw = {}
        if self.amp and self.device.startswith("cuda"):
            # Inputs stay as they are (the batch holds fp32 targets); autocast casts the compute.
            kw["mp_policy"] = MixedPrecisionPolicy(param_dtype=torch.bfloat16, reduce_dtype=torch.float32,
                                                   cast_forward_inputs=False)
        m = self.model
        if not self.cfg.freeze_vision:
            for layer in (*m.vision.dino.layer, *m.vision.siglip.vision_model.encoder.layers):
                fully_shard(layer, **kw)
        fully_shard(m.vision.dino, **kw)
        fully_shard(m.vision.siglip, **kw)
        fully_shard(m.backbone.embed_tokens, **kw)
        for layer in m.backbone.layers:
            fully_shard(layer, **kw)
        fully_shard(self.loss_module, **kw)

    def _full_state(self) -> dict[str, torch.Tensor] | None:
        """The whole model's state dict on rank 0's CPU (FSDP gathers it from every rank: all call this)."""
        if not self.fsdp:
            return self.model.state_dict()
        from torch.distributed.checkpoint.state_dict import StateDictOptions, get_model_state_dict
        state = get_model_state_dict(self.model, options=StateDictOptions(full_state_dict=True, cpu_offload=True))
        return state if self.dist.main else None

    def _full_optimizer_state(self) -> dict | None:
        """AdamW's state as {"state": {name: ...}, "param_groups": [... "params": [names]]}, gathered."""
        if not self.fsdp:
            return named_optimizer_state(self.optimizer, self.param_names)
        from torch.distributed.checkpoint.state_dict import StateDictOptions, get_optimizer_state_dict
        sd = get_optimizer_state_dict(self.model, self.optimizer,
                                      options=StateDictOptions(full_state_dict=True, cpu_offload=True))
        return sd if self.dist.main else None

    def _with_aux(self, model, tok):
        if self.cfg.history_stride is not None:
            if self.cfg.history_stride < 1:
                raise ValueError(f"--history-stride {self.cfg.history_stride} must be >= 1")
            model.config.history_stride = int(self.cfg.history_stride)
        if self.cfg.grid_pos_embed:
            torch.manual_seed(self.cfg.seed + 1)
            model.enable_grid_pos_embed()
        if self.cfg.aux_heads:
            torch.manual_seed(self.cfg.seed)
            model.enable_aux_heads()
            if self.cfg.aux_weight is not None:
                model.config.aux_weight = float(self.cfg.aux_weight)
        if self.cfg.memory_bins:
            torch.manual_seed(self.cfg.seed + 2)
            model.enable_memory_head(int(self.cfg.memory_bins))
        if self.cfg.memory_weight is not None:
            model.config.memory_weight = float(self.cfg.memory_weight)
        if self.cfg.token_order is not None:
            if self.cfg.token_order not in TOKEN_ORDERS:
                raise ValueError(f"--token-order {self.cfg.token_order!r} unknown: use one of {TOKEN_ORDERS}")
            model.config.token_order = self.cfg.token_order
        if self.cfg.target_patch_weight is not None:
            if not self.cfg.target_patch_weight >= 0:
                raise ValueError(f"--target-patch-weight {self.cfg.target_patch_weight} must be >= 0")
            model.config.target_patch_weight = float(self.cfg.target_patch_weight)
        if model.config.target_patch_weight > 0:
            if not hasattr(model, "target_patch_head"):
                torch.manual_seed(self.cfg.seed + 3)
            model.enable_target_patch_head()   # refuses an order whose patches have not seen the instruction
        elif hasattr(model, "target_patch_head"):   # switched off: the saved checkpoint must match its config
            del model.target_patch_head
        return model, tok

    def _load_last(self) -> None:
        path = self.last / STATE_FILE
        if not path.is_file():
            raise CheckpointError(f"{path} is missing: the last state is incomplete; start a new --out")
        saved = read_state_json(path, {})
        if saved.get("version") != TRAINER_STATE_VERSION:
            raise CheckpointError(f"{path} has version {saved.get('version')}, expected {TRAINER_STATE_VERSION}")
        if not isinstance(saved.get("state"), dict):
            raise CheckpointError(f"{path} has no \"state\" object: {RESUME_FIX}")
        check_state_fields(path, saved["state"], STATE_KINDS)
        # a state saved before --select-on existed picked its best on the total loss
        was = saved["state"].get("select_on") or "total"
        if was != self.cfg.select_on and saved["state"].get("best_val") is not None:
            raise CheckpointError(f"{path}: its best checkpoint was picked on the {was} validation loss, not the "
                                  f"{self.cfg.select_on} one: resume with --select-on {was} or use a new --out")
        self.state.update(saved["state"])
        self.state["select_on"] = self.cfg.select_on
        rng = self.last / "rng.safetensors"
        try:
            if self.fsdp:
                from torch.distributed.checkpoint.state_dict import StateDictOptions, set_optimizer_state_dict
                # strict=False: a parameter that never had a gradient (DINOv3's mask_token) has no AdamW state
                # to restore, exactly as in the optimiser that saved it.
                set_optimizer_state_dict(self.model, self.optimizer, read_optimizer(self.last / OPTIMIZER_FILE),
                                         options=StateDictOptions(full_state_dict=True, strict=False))
            else:
                load_optimizer(self.optimizer, self.param_names, self.last / OPTIMIZER_FILE)
            if rng.is_file():
                from safetensors.torch import load_file
                torch.set_rng_state(load_file(str(rng))["torch"])
        except CheckpointError:
            raise
        except (*STATE_READ_ERRORS, RuntimeError) as e:   # truncated, bit-flipped, other keys or shapes
            why = (str(e).strip().splitlines() or [""])[0][:100]
            raise CheckpointError(f"{self.last}: {OPTIMIZER_FILE} or {rng.name} cannot be read "
                                  f"({type(e).__name__}: {why}): {RESUME_FIX}") from None

    # ---------------------------------------------------------------- saving
    def _metadata(self) -> dict:
        hp = asdict(self.hp)
        return {"command": self.cfg.command, "preset": self.cfg.preset, "head": self.cfg.head,
                "hparams_preset": self.cfg.hparams, "hparams": hp, "steps_total": self.total_steps,
                "steps_per_epoch": self.steps_per_epoch, "world_size": self.dist.world_size,
                "grad_accum": self.grad_accum, "global_batch": self.global_batch,
                "grad_checkpointing": self.cfg.grad_checkpointing, "strategy": self.cfg.strategy,
                "loader_workers": self.loader_workers,
                "device": self.device, "amp_bf16": self.amp, "seed": self.cfg.seed,
                "freeze_vision": self.cfg.freeze_vision, "encoder_hash": self.encoder,
                "aux_heads": bool(self.config.aux_heads), "aux_weight": float(self.config.aux_weight),
                "grid_pos_embed": bool(self.config.grid_pos_embed),
                "history_stride": int(self.config.history_stride),
                "token_noise": self.cfg.token_noise, "token_dropout": self.cfg.token_dropout,
                "history_dropout": self.cfg.history_dropout, "history_dropout_scope": self.cfg.history_dropout_scope,
                "memory_bins": int(self.config.memory_bins), "memory_weight": float(self.config.memory_weight),
                "token_order": self.config.token_order,
                "target_patch_weight": float(self.config.target_patch_weight),
                "hidden_repeat": int(self.cfg.hidden_repeat), "select_on": self.cfg.select_on,
                "vision_from": self.cfg.vision_from,
                "data": {"train": self.train_set.summary(), "val": self.val_set.summary() if self.val_set else None,
                         "train_repeat": self.cfg.data_repeat},
                # val L_wp of predictors that ignore the images: a model that has learnt nothing but
                # the mean motion sits at "mean" (or "stage_mean" if it knows the stage)
                "val_l_wp_baselines": self.val_baselines(),
                "state": dict(self.state),
                "versions": {"torch": torch.__version__, "python": platform.python_version()},
                "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}

    def _save_model(self, directory: Path, state: dict[str, torch.Tensor]) -> None:
        self.model.config.trained = True
        save_checkpoint(_StateView(self.model.config, state), self.tokenizer, directory)

    def save_last(self) -> None:
        state, optim = self._full_state(), self._full_optimizer_state()  # collective under FSDP
        if not self.dist.main:
            return
        from safetensors.torch import save_file
        tmp = self.out / (LAST_DIR + ".tmp")
        tmp.mkdir(parents=True, exist_ok=True)
        self._save_model(tmp, state)
        write_optimizer(optim, tmp / OPTIMIZER_FILE)
        save_file({"torch": torch.get_rng_state()}, str(tmp / "rng.safetensors"))
        (tmp / STATE_FILE).write_text(json.dumps({"version": TRAINER_STATE_VERSION, "state": self.state},
                                                 indent=1) + "\n")
        # Swap in the complete new state (a kill mid-save leaves the previous one).
        old = self.out / (LAST_DIR + ".old")
        if self.last.exists():
            if old.exists():
                _rmtree(old)
            os.replace(self.last, old)
        os.replace(tmp, self.last)
        if old.exists():
            _rmtree(old)

    def save_best(self) -> None:
        """The best checkpoint's files, each written to OUT/.best.tmp and replaced into OUT (a kill
        mid-save keeps the previous best file by file; training.json goes last)."""
        state = self._full_state()  # collective under FSDP
        if self.dist.main:
            tmp = self.out / BEST_TMP_DIR
            _rmtree(tmp)
            self._save_model(tmp, state)
            (tmp / TRAINING_FILE).write_text(json.dumps(self._metadata(), indent=1) + "\n")
            names = sorted(p.name for p in tmp.iterdir() if p.name != TRAINING_FILE) + [TRAINING_FILE]
            for name in names:
                os.replace(tmp / name, self.out / name)
            _rmtree(tmp)

    def _recover_last(self) -> None:
        """After a kill inside save_last: OUT/last missing, the new state complete in last.tmp
        (its trainer_state.json is written last) or the previous one in last.old -> last."""
        if self.last.exists():
            return
        for candidate in (self.out / (LAST_DIR + ".tmp"), self.out / (LAST_DIR + ".old")):
            if (candidate / STATE_FILE).is_file() and (candidate / "model.safetensors").is_file():
                os.replace(candidate, self.last)
                return

    # ---------------------------------------------------------------- logging
    def _open_log(self):
        path = self.out / METRICS_FILE
        if self.cfg.resume and path.is_file():  # drop rows logged after the state we resume from
            try:
                with open(path, newline="", encoding="utf-8") as fh:
                    rows = [r for r in csv.DictReader(fh) if int(r["step"]) <= self.state["step"]]
            except (KeyError, ValueError, TypeError, csv.Error) as e:   # not our log, or damaged
                why = (str(e).splitlines() or [""])[0][:80]
                raise CheckpointError(f"{path} cannot be read ({type(e).__name__}: {why}): move it "
                                      "away to resume with a new log, or use a new --out") from None
            tmp = path.with_name(METRICS_FILE + ".tmp")   # rewritten aside and swapped: never truncated
            with open(tmp, "w", newline="") as fh:
                w = csv.DictWriter(fh, fieldnames=METRIC_FIELDS)
                w.writeheader()
                w.writerows(rows)
            os.replace(tmp, path)
            fh = open(path, "a", newline="")
            return fh, csv.DictWriter(fh, fieldnames=METRIC_FIELDS)
        fh = open(path, "w", newline="")
        writer = csv.DictWriter(fh, fieldnames=METRIC_FIELDS)
        writer.writeheader()
        fh.flush()
        return fh, writer

    # ---------------------------------------------------------------- steps
    def _autocast(self):
        if self.amp:
            return torch.autocast(device_type="cuda" if self.device.startswith("cuda") else "cpu",
                                  dtype=torch.bfloat16)
        return torch.autocast(device_type="cpu", enabled=False)

    def _forward(self, module, batch):
        with self._autocast():
            return module(batch)

    def _gradient_sync(self, enabled: bool):
        """DDP: no all-reduce on the micro-batches before the last of an accumulated step.  FSDP
        reduce-scatters every micro-batch: its gradients stay sharded, which is what it is for."""
        if enabled or not self.dist.enabled or self.fsdp:
            return contextlib.nullcontext()
        return self.step_module.no_sync()

    def train_step(self, micro_batches) -> dict:
        """One optimiser step over `micro_batches` (a list of batches of (episode, step) samples; a single
        batch may be given as is).  Each micro-batch's loss is weighted by its share of the step's windows
        (the ranks' gradients are averaged by DDP the same way), so batch b x accumulation a gives the
        gradient of one batch of b x a windows wherever the micro-batches' waypoint masks are full; the
        masked L_wp of a micro-batch is its own mean, as it is for a rank."""
        if micro_batches and isinstance(micro_batches[0], tuple):
            micro_batches = [micro_batches]
        lr = lr_at(self.state["step"], self.total_steps, self.hp)
        for g in self.optimizer.param_groups:
            g["lr"] = lr
        self.optimizer.zero_grad(set_to_none=True)  # before the forward: last step's gradients are freed
        windows = sum(len(m) for m in micro_batches)
        sums: dict[str, float] = {}
        correct = frames = 0.0
        for i, samples in enumerate(micro_batches):
            batch, n_frames = self.make_train(samples)
            with self._gradient_sync(i == len(micro_batches) - 1):
                loss, logits, loss_dict = self._forward(self.step_module, batch)
                if not torch.isfinite(loss):
                    raise FloatingPointError(f"non-finite loss at step {self.state['step']}: lower --lr (now "
                                             f"{lr:g}) or check the data")
                (loss * (len(samples) / windows)).backward()
            for k, v in loss_dict.items():
                sums[k] = sums.get(k, 0.0) + v * len(samples) / windows
            acc = router_accuracy(logits, batch["stage"])
            correct += acc * len(samples) / windows
            frames += n_frames / len(micro_batches)
        if self.hp.grad_clip:
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.hp.grad_clip)
        self.optimizer.step()
        return {**sums, "router_acc": correct, "lr": lr, "unique_frames": frames}

    def _val_batches(self) -> list[list[tuple[int, int]]]:
        sampler = ds.ChunkBatchSampler(self.val_set.lengths, self.hp.batch, self.hp.chunk_len, self.hp.stride,
                                       seed=12345, rank=0, world_size=1)
        return sampler.epoch(0)[:self.cfg.val_batches]

    def val_baselines(self) -> dict[str, float] | None:
        """Val L_wp of image-blind predictors on the validation batches (`waypoint_baselines`)."""
        if self.val_set is None:
            return None
        if self._baselines is None:
            samples = [s for b in self._val_batches() for s in b]
            self._baselines = waypoint_baselines(self.train_set, self.val_set, samples,
                                                 self.config.waypoint_scale)
        return self._baselines

    @torch.no_grad()
    def validate(self) -> dict:
        """Mean loss terms over the first val_batches batches of the val set (sharded over ranks)."""
        self.model.eval()
        every = self._val_batches()
        batches = every[self.dist.rank::self.dist.world_size]
        # loss, l_wp, ce, correct router, windows, then per auxiliary head: correct, windows with labels,
        # then the paper's loss
        sums = torch.zeros(6 + 2 * len(AUX_ACC_FIELDS), dtype=torch.float64)
        # Every forward of an FSDP model gathers parameters with all ranks: the ranks with fewer
        # batches run the first one again, uncounted, so that all make the same number of calls.
        pad = math.ceil(len(every) / self.dist.world_size) - len(batches) if self.fsdp else 0
        self.make_val.prefetch([every[0]] * pad + batches)
        for _ in range(pad):
            self._forward(self.loss_module, self.make_val(every[0])[0])
        for samples in batches:
            batch, _ = self.make_val(samples)
            _, logits, d = self._forward(self.loss_module, batch)
            n = len(samples)
            acc = router_accuracy(logits, batch["stage"])
            aux = [x for f in AUX_ACC_FIELDS for x in ((d[f] * n, n) if f in d else (0.0, 0))]
            sums += torch.tensor([d["loss"] * n, d["l_wp"] * n, d.get("ce", 0.0) * n,
                                  (acc if acc == acc else 0.0) * n, n, *aux, d["paper_loss"] * n],
                                 dtype=torch.float64)
        if self.dist.enabled:
            import torch.distributed as dist
            t = sums.to(self.device)
            dist.all_reduce(t)
            sums = t.cpu()
        self.model.train()
        n = max(float(sums[4]), 1.0)
        return {"loss": float(sums[0]) / n, "l_wp": float(sums[1]) / n, "paper_loss": float(sums[-1]) / n,
                "ce": float(sums[2]) / n if self.config.head == "dual-td" else float("nan"),
                "router_acc": float(sums[3]) / n if self.config.is_dual else float("nan"), "windows": int(n),
                **{f: float(sums[5 + 2 * i]) / float(sums[6 + 2 * i]) if sums[6 + 2 * i] > 0 else float("nan")
                   for i, f in enumerate(AUX_ACC_FIELDS)}}

    def _validation(self, writer, fh, wall0) -> bool:
        """Validate, keep the best checkpoint, count patience; True = stop early."""
        v = self.validate()
        st = self.state
        figure = v["paper_loss"] if self.cfg.select_on == "paper" else v["loss"]
        improved = st["best_val"] is None or figure < st["best_val"]
        if improved:
            st["best_val"], st["best_step"], st["bad_validations"] = figure, st["step"], 0
        else:
            st["bad_validations"] += 1
        if self.dist.main:
            writer.writerow(_row(st["step"], st["epoch"], "val", v, lr=float("nan"), val_loss=v["loss"],
                                 wall=time.time() - wall0))
            fh.flush()
        if improved and st["step"] > 0:
            st["kept"] = "best"
            self.save_best()
        return st["bad_validations"] >= self.hp.patience

    def fit(self) -> dict:
        from tqdm import tqdm
        cfg, st = self.cfg, self.state
        if self.dist.main:
            self.out.mkdir(parents=True, exist_ok=True)
        fh, writer = self._open_log() if self.dist.main else (None, None)
        wall0 = time.time() - st["train_seconds"]
        run_start = time.time()
        run_steps = 0
        if self.val_set is not None and st["step"] == 0 and st["best_val"] is None:
            self._validation(writer, fh, wall0)  # the untrained baseline, row at step 0
        if self.dist.main:
            print(f"train: global batch {self.global_batch} = {self.hp.batch} per rank x {self.dist.world_size} "
                  f"rank(s) x {self.grad_accum} accumulated", flush=True)
            if self.loader_workers:
                print(f"train: batches made by {self.loader_workers} loader worker process(es) per rank, "
                      f"{LOADER_PREFETCH} ahead each", flush=True)
            elif cfg.loader_workers:
                print("train: --loader-workers ignored with --freeze-vision (cached tokens need no decoding: "
                      "batches made in this process)", flush=True)
        bar = tqdm(total=self.total_steps, initial=st["step"], desc=f"train {cfg.preset}/{cfg.head}", unit="step",
                   disable=not (cfg.progress and self.dist.main))
        acc: dict[str, list] = {}
        t_log = time.time()
        n_log = 0
        stop = None
        try:
            while stop is None:
                if st["step"] >= self.total_steps:
                    stop = "steps"
                    break
                if st["epoch"] >= self.hp.max_epochs:
                    stop = "max_epochs"
                    break
                batches = self.sampler.epoch(st["epoch"])  # this rank's micro-batches
                a = self.grad_accum
                steps = [batches[i:i + a] for i in range(st["batch_in_epoch"], len(batches) - a + 1, a)]
                self.make_train.prefetch([b for group in steps for b in group])
                for group in steps:
                    m = self.train_step(group)
                    windows = sum(len(samples) for samples in group)
                    st["step"] += 1
                    st["batch_in_epoch"] += a
                    st["samples_seen"] += windows * self.dist.world_size
                    run_steps += 1
                    n_log += windows
                    for k, v in m.items():
                        acc.setdefault(k, []).append(v)
                    bar.update(1)
                    if st["step"] % cfg.log_every == 0 and self.dist.main:
                        rate = n_log * self.dist.world_size / max(time.time() - t_log, 1e-9)
                        mean = {k: float(np.nanmean(v)) if not all(x != x for x in v) else float("nan")
                                for k, v in acc.items()}
                        writer.writerow(_row(st["step"], st["epoch"], "train", mean, lr=m["lr"], val_loss=None,
                                             wall=time.time() - wall0, rate=rate, frames=mean["unique_frames"]))
                        fh.flush()
                        bar.set_postfix(loss=f"{mean['loss']:.4f}", l_wp=f"{mean['l_wp']:.4f}",
                                        sps=f"{rate:.1f}", best=st["best_val"])
                        acc, t_log, n_log = {}, time.time(), 0
                    st["train_seconds"] = time.time() - wall0
                    if self.val_set is not None and st["step"] % self.hp.val_every == 0:
                        if self._validation(writer, fh, wall0):
                            stop = "early_stopping"
                        self.save_last()
                    elif st["step"] % cfg.save_every == 0:
                        self.save_last()
                    if stop is None and st["step"] >= self.total_steps:
                        stop = "steps"
                    if stop is None and cfg.stop_after and run_steps >= cfg.stop_after:
                        stop = "stop_after"
                    if stop is None and cfg.time_limit and time.time() - run_start >= cfg.time_limit:
                        stop = "time_limit"
                    if stop is not None:
                        break
                else:
                    st["epoch"] += 1
                    st["batch_in_epoch"] = 0
        except BaseException:
            # Ctrl-C, SIGTERM-as-exception or an error: keep what was trained.  The state is the
            # one after the last complete step (at most the step in progress is done again).
            bar.close()
            if self.dist.main and not self.dist.enabled:   # a save is collective under torchrun
                st["train_seconds"] = time.time() - wall0
                st["stopped"] = "interrupted"
                self.save_last()
                print(f"train: interrupted at step {st['step']}: state saved in {self.last}; the same command "
                      "with --resume continues", file=sys.stderr, flush=True)
            if fh is not None:
                fh.close()
            if self.loader is not None:
                self.loader.close()
            raise
        bar.close()
        st["train_seconds"] = time.time() - wall0
        # time_limit also validates at the end and guarantees a checkpoint in OUT (a run that is
        # resumed later simply validates again); stop_after (time slicing in tests) does not.
        finished = stop in ("steps", "max_epochs", "early_stopping", "time_limit")
        st["stopped"] = stop
        if self.val_set is not None and finished and st["step"] % self.hp.val_every:
            self._validation(writer, fh, wall0)  # a final validation (may become the best)
        no_best = [not (self.out / "config.json").is_file()]
        if self.dist.enabled:  # rank 0's view of OUT decides (a save under FSDP needs every rank)
            import torch.distributed as dist
            dist.broadcast_object_list(no_best, src=0)
        if self.val_set is None or (finished and no_best[0]):
            # No validation data (or no validation beat the untrained baseline): the last weights.
            st["best_step"] = st["step"]
            st["kept"] = "last"
            self.save_best()
        self.save_last()
        if self.loader is not None:
            self.loader.close()
        if self.dist.main:
            if (self.out / "config.json").is_file():  # refresh the metadata with the final state
                meta = self._metadata()
                (self.out / TRAINING_FILE).write_text(json.dumps(meta, indent=1) + "\n")
            fh.close()
        if self.dist.enabled:
            import torch.distributed as dist
            dist.barrier()
            dist.destroy_process_group()
        return dict(st)


def routing_trace(checkpoint: str | Path, data: str | Path, episode_id: str | None = None,
                  png: str | Path | None = None) -> dict:
    """Router weights of a dual-head checkpoint over one recorded expert episode (open loop).

    The episode's frames go through PolicyRuntime step by step (the node's code);
    returns {"episode_id", "stage" (T,), "p_seek" (T,), "p_follow" (T,)} and, with
    `png`, plots them over time with the true stage (the paper's Fig. 3 layout).
    """
    from ..runtime import PolicyRuntime
    rt = PolicyRuntime.from_checkpoint(checkpoint)
    if not rt.config.is_dual:
        raise ValueError(f"{checkpoint} has a single head: routing needs dual-pa or dual-td")
    dset = ds.ExpertDataset([data], rt.config.window, history_stride=rt.config.history_stride)
    if episode_id is None:  # the first episode that reaches the following phase
        ep = next((e for e in dset.episodes if e.stages.any()), dset.episodes[0])
    else:
        ep = next((e for e in dset.episodes if e.episode_id == episode_id), None)
        if ep is None:
            raise ds.DatasetError(f"episode {episode_id} is not in {data}")
    rt.reset(ep.instruction)
    weights = np.array([rt.step(ep.frame(t)).router_weights for t in range(len(ep))])  # (T, 2)
    out = {"episode_id": ep.episode_id, "stage": ep.stages.astype(int), "p_seek": weights[:, 0],
           "p_follow": weights[:, 1]}
    if png is not None:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        t = np.arange(len(ep)) * rt.config.dt
        fig, ax = plt.subplots(figsize=(7, 2.6))
        ax.plot(t, out["p_seek"], label="p_seek")
        ax.plot(t, out["p_follow"], label="p_follow")
        ax.fill_between(t, 0, out["stage"], step="post", alpha=0.15, color="k", label="true stage z_t = 1")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("router weight")
        ax.set_ylim(-0.02, 1.02)
        ax.set_title(f"{Path(checkpoint).name} ({rt.config.head}) on {ep.episode_id}", fontsize=9)
        ax.legend(loc="center right", fontsize=8)
        fig.tight_layout()
        Path(png).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(png, dpi=110)
        plt.close(fig)
    return out


def _fmt(x) -> str:
    if x is None or (isinstance(x, float) and x != x):
        return ""
    return f"{x:.6g}" if isinstance(x, float) else str(x)


def _swap_vision(model, source: str) -> None:
    """The towers of checkpoint `source` into `model` (the projector, backbone and heads stay):
    a policy moved onto a retrained encoder.  Both must frame the image alike."""
    from ..training.feature_cache import encoder_settings
    other, _, oc = load_checkpoint(source, "cpu")
    mine, theirs = encoder_settings(model.config), encoder_settings(oc)
    differ = [k for k in mine if mine[k] != theirs[k]]
    if differ:
        raise CheckpointError(f"--vision-from {source}: its towers differ from the --init checkpoint's in "
                              f"{', '.join(differ)}: use a perception run of the same preset")
    model.vision.load_state_dict(other.vision.state_dict())


def _row(step, epoch, phase, m: dict, lr, val_loss, wall, rate=None, frames=None) -> dict:
    return {"step": step, "epoch": epoch, "phase": phase, "loss": _fmt(m.get("loss")), "l_wp": _fmt(m.get("l_wp")),
            "ce": _fmt(m.get("ce")), "router_acc": _fmt(m.get("router_acc")), "lr": _fmt(lr),
            "val_loss": _fmt(val_loss), "samples_per_s": _fmt(rate), "unique_frames": _fmt(frames),
            "wall_s": _fmt(round(wall, 1)), **{f: _fmt(m.get(f)) for f in AUX_ACC_FIELDS},
            "paper_loss": _fmt(m.get("paper_loss"))}


def _rmtree(path: Path) -> None:
    import shutil
    shutil.rmtree(path, ignore_errors=True)
