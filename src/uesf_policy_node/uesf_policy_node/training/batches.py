"""Batches: (episode, step) samples -> model inputs, in this process or in DataLoader workers.

``WindowBatchLoss`` (the module DDP / FSDP wrap), ``BatchMaker`` (frames decoded and pre-processed),
``FeatureBatchMaker`` (the frozen towers' cached tokens), ``BatchLoader`` / ``LoaderBatchMaker``
(--loader-workers), the image-blind ``waypoint_baselines`` and ``router_accuracy``.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np
import torch
from torch import nn

from ..model.modeling_seekfollow import SeekFollowVLA, masked_waypoint_mse
from ..model.preprocessing import FramePreprocessor
from ..model.tokenization import encode_instruction
from ..training import dataset as ds

HISTORY_DROPOUT_SCOPES = ("all", "in-view")   # FeatureBatchMaker.still_windows
LOADER_PREFETCH = 2  # batches in flight per loader worker (--loader-workers; DataLoader's prefetch_factor)


# --------------------------------------------------------------------------- batches
class WindowBatchLoss(nn.Module):
    """One training forward: encode a batch's unique frames once, gather windows, the model's loss.

    This is the module DistributedDataParallel wraps (everything that uses parameters
    runs inside its forward).
    """

    def __init__(self, model: SeekFollowVLA):
        super().__init__()
        self.model = model
        self._logits: torch.Tensor | None = None
        if model.config.is_dual:
            model.router.register_forward_hook(self._keep_logits)

    def _keep_logits(self, module, inputs, output) -> None:
        self._logits = output

    def forward(self, batch: dict[str, torch.Tensor]):
        if "fine" not in batch:
            # dino, siglip (N, 3, S, S): the N unique frames of the batch; frame_index (B, T) into them.
            fine, coarse = self.model.encode_frames(batch["dino"], batch["siglip"])  # (N, 64, C), (N, 4, C)
            fine_b, coarse_b = self.model.window_tokens(fine, coarse, batch["frame_index"])  # (B, 64, C), ...
            batch = {**{k: v for k, v in batch.items() if k not in ("dino", "siglip", "frame_index")},
                     "fine": fine_b, "coarse": coarse_b}
        # else: cached tokens of frozen towers (FeatureBatchMaker), fine (B, 64, C), coarse (B, T-1, 4, C)
        self._logits = None
        loss, loss_dict = self.model(batch)
        logits = self._logits if self._logits is not None else torch.zeros(0, device=loss.device)
        return loss, logits.detach(), loss_dict


class BatchMaker:
    """Samples (episode, step) -> model inputs on the device (pre-processing as PolicyRuntime does).

    Two halves: `host` (CPU only: frames decoded, resized and, for a CPU device, normalised; what a
    loader worker runs, --loader-workers) and `to_device`; `maker(samples)` runs both here."""

    def __init__(self, dataset: ds.ExpertDataset, tokenizer, config, device: str):
        if (dataset.window, dataset.history_stride) != (config.window, config.history_stride):
            raise ValueError(f"the dataset builds windows of {dataset.window} frames at stride "
                             f"{dataset.history_stride}, the model takes {config.window} at stride "
                             f"{config.history_stride}: pass the config's window and history_stride to ExpertDataset")
        self.dataset = dataset
        self.pre = FramePreprocessor(config, device)
        self.host_pre = FramePreprocessor(config, "cpu")   # never touches the GPU (a worker may run it)
        self.device = device
        self.normalise_on_host = torch.device(device).type == "cpu"
        self.pad_id = int(config.pad_token_id)
        self.config = config
        # One token list per episode: the instruction exactly as PolicyRuntime.reset encodes it.
        self.ids = [encode_instruction(tokenizer, e.instruction, config.max_instruction_tokens,
                                       config.eos_token)[0].tolist() for e in dataset.episodes]

    def __call__(self, samples) -> tuple[dict, int]:
        return self.to_device(self.host(samples))

    def prefetch(self, batches) -> None:
        """The batches about to be asked for, in order: a BatchLoader makes them ahead; here, nothing."""

    def host(self, samples) -> tuple[dict, int]:
        """The batch on the CPU: the unique frames decoded and resized; normalised as well when the
        device is the CPU ("dino", "siglip" (N, 3, S, S) float32), else left uint8 ("pixels" (N, S, S, 3),
        a quarter of the bytes to copy) for to_device to normalise on the GPU, as in-process."""
        frames, index = ds.batch_frames(self.dataset, samples)  # (N, S, S, 3) uint8, (B, T)
        if self.normalise_on_host:
            dino, siglip = self.host_pre(frames)  # (N, 3, S, S) each
            pixels = {"dino": dino, "siglip": siglip}
        else:
            pixels = {"pixels": torch.from_numpy(np.stack([self.host_pre.resize(f) for f in frames]))}
        batch = {**pixels, "frame_index": torch.from_numpy(index), **self.targets(samples, "cpu")}
        return batch, len(frames)

    def to_device(self, made: tuple[dict, int]) -> tuple[dict, int]:
        batch, n_frames = made
        dev = self.device
        out = {k: v.to(dev, non_blocking=True) for k, v in batch.items() if k != "pixels"}
        if "pixels" in batch:  # (N, S, S, 3) uint8 -> [0, 1] -> per tower, on the device (FramePreprocessor)
            unit = batch["pixels"].to(dev, non_blocking=True).permute(0, 3, 1, 2).to(torch.float32).div_(255.0)
            out["dino"], out["siglip"] = self.pre.normalise(unit)
        return out, n_frames

    def text(self, samples, device: str | None = None) -> dict[str, torch.Tensor]:
        """input_ids and attention_mask (B, L), right-padded."""
        ids = [self.ids[ep] for ep, _ in samples]
        width = max(len(x) for x in ids)
        input_ids = torch.full((len(ids), width), self.pad_id, dtype=torch.long)
        attn = torch.zeros((len(ids), width), dtype=torch.long)
        for b, x in enumerate(ids):  # right padding: E_T is read at the last real token (EOS)
            input_ids[b, :len(x)] = torch.tensor(x)
            attn[b, :len(x)] = 1
        dev = device or self.device
        return {"input_ids": input_ids.to(dev), "attention_mask": attn.to(dev)}

    def targets(self, samples, device: str | None = None, still=None) -> dict[str, torch.Tensor]:
        """The instruction tokens, waypoints (B, M, 3) metric, mask (B, M), stage (B,) and, where the
        episodes hold simulator labels and the model has auxiliary or memory heads, the target labels
        (``still``: per sample, whether its history was replaced by the current frame)."""
        eps = self.dataset.episodes
        wp = np.stack([eps[ep].waypoints[t] for ep, t in samples])  # (B, M, 3) metric
        mask = np.stack([eps[ep].waypoint_mask[t] for ep, t in samples])  # (B, M)
        stage = np.asarray([eps[ep].stages[t] for ep, t in samples], dtype=np.int64)  # (B,)
        dev = device or self.device
        out = {**self.text(samples, dev), "waypoints": torch.from_numpy(wp).to(dev),
               "waypoint_mask": torch.from_numpy(mask).to(dev), "stage": torch.from_numpy(stage).to(dev)}
        labelled = all("target_visible" in eps[ep].labels for ep, _ in samples)
        if self.config.aux_heads and labelled:
            out.update({k: torch.from_numpy(v).to(dev) for k, v in aux_targets(eps, samples, self.config).items()})
        if self.config.target_patch_weight > 0 and labelled:
            out["target_patch"] = torch.from_numpy(target_patches(eps, samples, self.config)).to(dev)
        if self.config.memory_bins and labelled:
            span = (self.config.window - 1) * self.config.history_stride
            spans = [0 if s else span for s in (still or [False] * len(samples))]
            out.update({k: torch.from_numpy(v).to(dev)
                        for k, v in memory_targets(eps, samples, self.config, spans).items()})
        return out


def aux_targets(episodes, samples, config) -> dict[str, np.ndarray]:
    """Labels of the auxiliary heads (B,) int64: visible, bearing bin, distance bin; the bins are
    the last ("invalid") class when the target is not visible."""
    vis = np.array([bool(episodes[e].labels["target_visible"][t]) for e, t in samples])
    bear = np.array([float(episodes[e].labels["target_bearing"][t]) for e, t in samples])
    dist = np.array([float(episodes[e].labels["target_distance"][t]) for e, t in samples])
    nb = config.aux_bearing_bins
    half = math.radians(45.0)   # the camera's half field of view (task-and-metrics.md: 90 deg HFOV)
    b_bin = np.clip(((bear + half) / (2 * half) * nb).astype(np.int64), 0, nb - 1)
    d_bin = np.digitize(dist, config.aux_distance_edges).astype(np.int64)
    invalid_d = len(config.aux_distance_edges) + 1
    return {"target_visible": vis.astype(np.int64), "target_bearing_bin": np.where(vis, b_bin, nb),
            "target_distance_bin": np.where(vis, d_bin, invalid_d)}


def target_patches(episodes, samples, config) -> np.ndarray:
    """Labels of the target-patch head (B, fine_tokens) float32: 1 where the current frame's patch
    shows the target (the simulator's ``patch_person`` label is 0, the episode's first person), row-major
    like the fine tokens."""
    grids = [episodes[e].labels.get("patch_person") for e, _ in samples]
    missing = [episodes[e].path for (e, _), g in zip(samples, grids) if g is None]
    if missing:
        raise ds.DatasetError(f"{missing[0]} has no patch_person label, which the target-patch head learns "
                              "from: regenerate the data with gen_data (it stores the simulator's labels)")
    rows = np.stack([g[t] for g, (_, t) in zip(grids, samples)]).reshape(len(samples), -1)   # (B, G*G)
    if rows.shape[1] != config.fine_tokens:
        raise ds.DatasetError(f"the patch labels are a {math.isqrt(rows.shape[1])}^2 grid, the model's current "
                              f"frame has {config.fine_tokens} fine tokens: they must match")
    return (rows == 0).astype(np.float32)


NEVER_SEEN = np.iinfo(np.int64).max   # last_seen's age before the target's first sighting


def last_seen(episode) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where the camera last showed the target, per step, in the robot frame of that step: bearing
    (T,) [rad, left positive, in (-pi, pi]], distance (T,) [m] and age (T,) int64, the steps since
    that sighting (0: in view now; NEVER_SEEN before the first).  From the stored robot poses and the
    target's bearing and distance labels at the last step it was visible; the camera's small offset
    from the base is ignored.  Computed once per episode and kept on it."""
    cached = getattr(episode, "_last_seen", None)
    if cached is not None:
        return cached
    labels = episode.labels
    vis = np.asarray(labels["target_visible"], dtype=bool)
    steps = np.arange(len(vis))
    seen = np.maximum.accumulate(np.where(vis, steps, -1))       # (T,) last visible step <= t, -1 = none
    src = np.maximum(seen, 0)
    pose_s, pose_t = episode.poses[src], episode.poses[steps]     # (T, 3) robot x, y, yaw
    heading = pose_s[:, 2] + np.asarray(labels["target_bearing"], dtype=np.float64)[src]
    dist_s = np.asarray(labels["target_distance"], dtype=np.float64)[src]
    wx, wy = pose_s[:, 0] + dist_s * np.cos(heading), pose_s[:, 1] + dist_s * np.sin(heading)
    dx, dy = wx - pose_t[:, 0], wy - pose_t[:, 1]
    bear = np.arctan2(dy, dx) - pose_t[:, 2]
    bear = np.arctan2(np.sin(bear), np.cos(bear))
    age = np.where(seen >= 0, steps - seen, NEVER_SEEN)
    episode._last_seen = (bear, np.hypot(dx, dy), age)
    return episode._last_seen


def memory_targets(episodes, samples, config, spans) -> dict[str, np.ndarray]:
    """Labels of the memory head (B,) int64: the last-seen sector (config.memory_bins over 360 deg,
    sector 0 centred ahead, counter-clockwise) and distance bin; the last ("invalid") class when the
    target was not seen within the sample's span of steps (the window's history, 0 for a still one)."""
    nb = config.memory_bins
    rows = [tuple(a[t] for a in last_seen(episodes[e])) for e, t in samples]
    bear, dist, age = (np.array(c) for c in zip(*rows))
    valid = age <= np.asarray(spans)
    width = 2 * math.pi / nb
    sector = (np.floor((bear + width / 2) / width).astype(np.int64)) % nb
    d_bin = np.digitize(dist, config.aux_distance_edges).astype(np.int64)
    return {"memory_bearing_bin": np.where(valid, sector, nb),
            "memory_distance_bin": np.where(valid, d_bin, len(config.aux_distance_edges) + 1)}


class FeatureBatchMaker(BatchMaker):
    """Samples -> model inputs from the frozen towers' cached tokens (feature_cache.py): the towers
    never run.  Every episode's cache is loaded once (float16 in memory)."""

    def __init__(self, dataset: ds.ExpertDataset, tokenizer, config, device: str, encoder: str,
                 token_noise: float = 0.0, token_dropout: float = 0.0, training: bool = False,
                 history_dropout: float = 0.0, history_dropout_scope: str = "all"):
        super().__init__(dataset, tokenizer, config, device)
        self.token_noise, self.token_dropout, self.training = float(token_noise), float(token_dropout), training
        if not 0.0 <= history_dropout <= 1.0:
            raise ValueError(f"history dropout {history_dropout} must be in [0, 1]")
        self.history_dropout = float(history_dropout)
        if history_dropout_scope not in HISTORY_DROPOUT_SCOPES:
            raise ValueError(f"history dropout scope {history_dropout_scope!r} unknown: use one of "
                             f"{HISTORY_DROPOUT_SCOPES}")
        if history_dropout_scope == "in-view" and history_dropout > 0 and \
                not all("target_visible" in ep.labels for ep in dataset.episodes):
            raise ValueError("history dropout scope 'in-view' needs data with simulator labels (target_visible): "
                             "regenerate it with gen_data's labels")
        self.history_dropout_scope = history_dropout_scope
        from ..training.feature_cache import features_path, load_features
        self.fine, self.coarse = [], []
        for ep in dataset.episodes:
            directory = ep.path.parent.parent
            f, c = load_features(features_path(directory, ep.episode_id), encoder, len(ep))
            self.fine.append(f)
            self.coarse.append(c)

    def __call__(self, samples) -> tuple[dict, int]:
        window = self.dataset.window_indices
        still = self.still_windows(samples)
        fine = np.stack([self.fine[ep][t] for ep, t in samples])                              # (B, 64, C)
        coarse = np.stack([self.coarse[ep][np.full(self.dataset.window - 1, t) if s else window(t)[:-1]]
                           for (ep, t), s in zip(samples, still)])                           # (B, T-1, 4, C)
        dev = self.device
        fine_t = self.augment(torch.from_numpy(fine.astype(np.float32)).to(dev))
        coarse_t = self.augment(torch.from_numpy(coarse.astype(np.float32)).to(dev))
        batch = {"fine": fine_t, "coarse": coarse_t, **self.targets(samples, still=still)}
        return batch, 0

    def still_windows(self, samples) -> list[bool]:
        """History dropout (training batches only; ours, model.md's copycat trap): each window's
        history is, with probability ``history_dropout``, the current frame repeated, i.e. what
        the first step of an episode sees.  The model must then read the command from the current
        frame instead of continuing the motion its history shows.  Scope "in-view": only windows whose
        current frame shows the target (a hidden target's turn needs the history: where it went)."""
        n = len(samples)
        if not self.training or self.history_dropout <= 0:
            return [False] * n
        drop = (torch.rand(n) < self.history_dropout).tolist()
        if self.history_dropout_scope == "in-view":
            eps = self.dataset.episodes
            drop = [d and bool(eps[e].labels["target_visible"][t]) for d, (e, t) in zip(drop, samples)]
        return drop

    def augment(self, tokens: torch.Tensor) -> torch.Tensor:
        """Training-time token augmentation (ours; model.md is silent): Gaussian noise of
        ``token_noise`` times each channel's spread and whole tokens zeroed with probability
        ``token_dropout``.  With a few hundred scenes, cached tokens are otherwise memorised
        (train L_wp far below validation); off for validation batches."""
        if not self.training or (self.token_noise <= 0 and self.token_dropout <= 0):
            return tokens
        if self.token_noise > 0:
            tokens = tokens + self.token_noise * tokens.std(dim=tuple(range(tokens.dim() - 1)), keepdim=True) \
                * torch.randn_like(tokens)
        if self.token_dropout > 0:
            keep = torch.rand(tokens.shape[:-1] + (1,), device=tokens.device) >= self.token_dropout
            tokens = tokens * keep
        return tokens


class _LoaderFailure:
    """What a loader worker returns instead of a batch it could not make (a DatasetError's line)."""

    def __init__(self, message: str):
        self.message = message


class _BatchDataset(torch.utils.data.Dataset):
    """Index = (pass, one sampler batch [(episode, step), ...]) -> (the index, that whole batch made on
    the CPU by the pass's BatchMaker.host): one batch per index (DataLoader batch_size=None)."""

    def __init__(self, makers: dict[str, BatchMaker]):
        self.makers = makers

    def __getitem__(self, key):
        name, samples = key
        try:
            return key, self.makers[name].host(samples)
        except ds.DatasetError as e:  # a bad episode file: one line in the trainer, not a worker traceback
            return key, _LoaderFailure(str(e))


class _KeySampler(torch.utils.data.Sampler):
    """The indices of the pass in progress (set by BatchLoader before each pass)."""

    def __init__(self):
        self.keys: list = []

    def __iter__(self):
        return iter(self.keys)

    def __len__(self) -> int:
        return len(self.keys)


def _same_batch(key, samples) -> bool:
    return [tuple(s) for s in key] == [tuple(s) for s in samples]


def _identity(x):
    return x


def _loader_worker_init(_worker_id: int) -> None:
    """The workers are the parallelism: one torch (and OpenCV) thread each."""
    import cv2
    torch.set_num_threads(1)
    cv2.setNumThreads(1)


class BatchLoader:
    """--loader-workers N: a torch DataLoader whose N persistent worker processes make whole batches
    (BatchMaker.host: decode, resize, normalise) ahead of the training loop, LOADER_PREFETCH each.

    One DataLoader serves every pass (the rest of a training epoch, a validation): `prefetch(name,
    batches)` names a pass's batches in order and `next(name, samples)` returns the next one on the
    device, checked to be `samples`.  Switching passes (a validation inside an epoch) drops the batches
    in flight and the training pass restarts at the batch it had reached, so the batches and their
    order are exactly those of the in-process path (and of --resume).  The workers draw no random
    numbers and the DataLoader's seed comes from its own generator, so the training RNG stream is
    untouched."""

    def __init__(self, makers: dict[str, BatchMaker], workers: int, device: str, seed: int = 0):
        self.makers = makers
        self.workers = workers
        self._sampler = _KeySampler()
        self.loader = torch.utils.data.DataLoader(
            _BatchDataset(makers), batch_size=None, sampler=self._sampler, num_workers=workers,
            collate_fn=_identity, pin_memory=device.startswith("cuda"), persistent_workers=True,
            prefetch_factor=LOADER_PREFETCH, worker_init_fn=_loader_worker_init,
            generator=torch.Generator().manual_seed(seed))
        self._pending: dict[str, deque] = {}
        self._active: str | None = None
        self._it = None

    def prefetch(self, name: str, batches) -> None:
        self._pending[name] = deque(list(b) for b in batches)
        if self._active == name:
            self._active = None   # a new pass of the same name: start it afresh

    def next(self, name: str, samples) -> tuple[dict, int]:
        pending = self._pending.get(name)
        if not pending or not _same_batch(pending[0], samples):
            raise RuntimeError(f"BatchLoader: a {name} batch was asked for that prefetch did not announce next")
        if self._active != name:
            self._sampler.keys = [(name, b) for b in pending]
            self._it = iter(self.loader)
            self._active = name
        (_, made_for), made = next(self._it)
        pending.popleft()
        if isinstance(made, _LoaderFailure):
            raise ds.DatasetError(made.message)
        if not _same_batch(made_for, samples):
            raise RuntimeError(f"BatchLoader: the loader made another {name} batch than the one asked for")
        return self.makers[name].to_device(made)

    def close(self) -> None:
        """Stop the workers (also done when the loader is garbage-collected)."""
        self._it = None
        self._active = None
        it = getattr(self.loader, "_iterator", None)
        if it is not None:
            it._shutdown_workers()
            self.loader._iterator = None


class LoaderBatchMaker:
    """Trainer.make_train / make_val when a BatchLoader makes the batches; otherwise the BatchMaker's."""

    def __init__(self, loader: BatchLoader, name: str):
        self.loader, self.name, self.maker = loader, name, loader.makers[name]

    def __call__(self, samples) -> tuple[dict, int]:
        return self.loader.next(self.name, samples)

    def prefetch(self, batches) -> None:
        self.loader.prefetch(self.name, batches)

    def __getattr__(self, attr):
        return getattr(self.maker, attr)


def waypoint_baselines(train: ds.ExpertDataset, val: ds.ExpertDataset, samples, scale) -> dict[str, float]:
    """L_wp (the training loss, `masked_waypoint_mse`) on the val ``samples`` of two predictors
    that see no image, the floor a model must beat: "mean" = the mean training waypoints for
    every window; "stage_mean" = the mean training waypoints of the window's true stage."""
    samples = list(samples)
    eps = val.episodes
    target = torch.from_numpy(np.stack([eps[ep].waypoints[t] for ep, t in samples]).astype(np.float64))
    target = target / torch.tensor(scale, dtype=torch.float64)                                # (N, M, 3)
    mask = torch.from_numpy(np.stack([eps[ep].waypoint_mask[t] for ep, t in samples]))       # (N, M)
    stage = np.array([int(eps[ep].stages[t]) for ep, t in samples])
    by_stage = np.stack([ds.mean_waypoints(train, scale, z) for z in (0, 1)])               # (2, M, 3)
    preds = {"mean": np.broadcast_to(ds.mean_waypoints(train, scale), target.shape),
             "stage_mean": by_stage[stage]}
    return {name: float(masked_waypoint_mse(torch.from_numpy(np.ascontiguousarray(p)), target, mask))
            for name, p in preds.items()}


def router_accuracy(logits: torch.Tensor, stage: torch.Tensor) -> float:
    """Share of windows whose larger router weight names the true stage (NaN for a single head)."""
    if logits.numel() == 0:
        return float("nan")
    return float((logits.argmax(dim=-1) == stage).float().mean())
