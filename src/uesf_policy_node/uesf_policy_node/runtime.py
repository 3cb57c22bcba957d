"""PolicyRuntime: the stateful policy (window + frame cache + model + controller), plain torch, no rclpy.

    rt = PolicyRuntime.from_checkpoint(None)      # shipped default
    rt.reset("Find the man in the red jacket in the kitchen and follow him.")
    result = rt.step(frame)                       # H x W x 3 uint8 RGB, once per control step

Each frame is encoded ONCE when it enters the window; its fine (64) and coarse (4)
tokens are cached in a deque of `window` entries, so a step runs the vision
towers on one frame only.  At the start of an episode the window is padded by
repeating the first frame (model.md "Inputs").

Offline (replay_check knows every frame of a bag in advance) the same steps run
in batches:

    tokens = rt.encode_frames(frames)             # vision towers, batched: one cache entry per frame
    results = rt.steps_from_tokens(tokens)        # == [rt.step(f) for f in frames], backbone batched

A live caller (the ROS node) cannot see the future and uses step().
"""
from __future__ import annotations

import collections
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from .controller import conversion_kwargs, waypoints_to_velocity
from .model.checkpoint import DEFAULT_CHECKPOINT_DIR, CheckpointError, load_checkpoint
from .model.configuration_seekfollow import SeekFollowConfig, window_indices
from .model.modeling_seekfollow import FOLLOW, SEEK, SeekFollowVLA
from .model.preprocessing import FramePreprocessor
from .model.tokenization import encode_instruction

__all__ = ["PolicyRuntime", "StepResult", "CheckpointError", "resolve_device", "OFFLINE_BATCH"]

# Intra-op CPU threads the runtime sets (None = leave torch's default).  Measured on
# the 2-core dev machine with other processes busy: tiny step p50 8 ms with 1 thread,
# ~800 ms with 2 (OpenMP threads spin-wait for a core).  A batch-1 step of the tiny
# model gains little from more threads anyway; pass num_threads to change it.
CPU_THREADS = 1
# Frames per vision batch and windows per backbone batch of the offline path
# (encode_frames / steps_from_tokens).  Tiny preset, 1 thread, this 2-core CPU
# (shared): vision 12 ms a frame alone, 4.9-6 ms a frame in batches of 8-64;
# backbone 5-7 ms a window alone, 2.4-2.5 ms a window in batches of 8-16 with
# the last-position-only last layer.
OFFLINE_BATCH = 16


@dataclass
class StepResult:
    v: float  # [m/s], clamped to the config limits; 0 when the output is non-finite
    omega: float  # [rad/s], clamped; 0 when the output is non-finite
    waypoints: np.ndarray  # (M, 3) float: x fwd [m], y left [m], theta ccw [rad] in the robot frame at t
    phase: str  # 'seek' | 'follow' | 'unknown' (single head)
    router_weights: tuple[float, float] | None  # (p_seek, p_follow); None for a single head
    finite: bool  # False when the model produced NaN / inf (then v = omega = 0)
    inference_ms: float  # wall time of this step (pre-processing + model + controller)


def resolve_device(device: str) -> str:
    """'cpu' | 'cuda' | 'cuda:N' | 'auto' (cuda when available) -> a torch device string."""
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device {device!r} requested but CUDA is not available: use device 'cpu' or 'auto'")
    if not (device == "cpu" or device.startswith("cuda")):
        raise ValueError(f"device {device!r} unknown: use cpu, cuda or auto")
    return device


class PolicyRuntime:
    """Window + cached frame tokens + model + controller.  Not thread-safe: call from one thread."""

    def __init__(self, model: SeekFollowVLA, tokenizer, config: SeekFollowConfig,
                 checkpoint_dir: str | Path | None = None, device: str = "cpu", cache_frames: bool = True,
                 num_threads: int | None = CPU_THREADS):
        self.device = resolve_device(device)
        if self.device == "cpu" and num_threads:
            # Process-wide torch setting.  See CPU_THREADS: more intra-op threads than free cores
            # makes a batch-1 step up to 100x slower on a loaded 2-core machine.
            torch.set_num_threads(num_threads)
        self.model = model.to(self.device).eval()
        self.tokenizer = tokenizer
        self.config = config
        self.checkpoint_dir = Path(checkpoint_dir) if checkpoint_dir is not None else None
        # cache_frames=False re-encodes the whole window every step (benchmark / equivalence check only).
        self.cache_frames = cache_frames
        self.preprocess = FramePreprocessor(config, self.device)
        # Each entry: (fine (1, 64, C), coarse (1, 4, C)) when caching, else (dino, siglip) pixels (1, 3, S, S).
        # It keeps every frame the window spans, (window - 1) * history_stride + 1; the window takes
        # every history_stride-th of them, newest first (model.md "History stride").
        self._window: collections.deque = collections.deque(maxlen=config.memory_frames)
        self._input_ids: torch.Tensor | None = None  # (1, L)
        self.instruction: str | None = None

    @classmethod
    def from_checkpoint(cls, path: str | Path | None = None, device: str = "cpu",
                        cache_frames: bool = True, num_threads: int | None = CPU_THREADS) -> "PolicyRuntime":
        """Load a checkpoint directory (None = the shipped default); CheckpointError when unusable."""
        directory = DEFAULT_CHECKPOINT_DIR if path is None or str(path) == "" else Path(path)
        dev = resolve_device(device)
        model, tokenizer, config = load_checkpoint(directory, dev)
        return cls(model, tokenizer, config, directory, dev, cache_frames, num_threads)

    # ------------------------------------------------------------------
    @property
    def frames_in_window(self) -> int:
        """Real frames in the window (0..window); padding is not counted."""
        n = len(self._window)
        return min(self.config.window, (n - 1) // self.config.history_stride + 1) if n else 0

    def reset(self, instruction: str) -> None:
        """Start a new episode: tokenise the instruction once, clear the window."""
        ids = encode_instruction(self.tokenizer, instruction, self.config.max_instruction_tokens,
                                 self.config.eos_token)  # ValueError on empty
        self._input_ids = ids.to(self.device)
        self.instruction = instruction.strip()
        self._window.clear()

    @torch.inference_mode()
    def step(self, frame: np.ndarray) -> StepResult:
        """Push one RGB frame (H x W x 3 uint8) into the window, run the model, convert to (v, omega)."""
        if self._input_ids is None:
            raise RuntimeError("no instruction: call reset(instruction) before step()")
        t0 = time.perf_counter()
        dino_px, siglip_px = self.preprocess(frame)  # (1, 3, S, S) each; ValueError on a bad frame
        if self.cache_frames:
            self._window.append(self.model.encode_frames(dino_px, siglip_px))  # encoded once
            fine, coarse = self._window_tokens()
        else:
            self._window.append((dino_px, siglip_px))
            fine, coarse = self._encode_whole_window()
        out = self.model.forward_tokens(fine, coarse, self._input_ids)
        result = self._postprocess(out)
        result.inference_ms = (time.perf_counter() - t0) * 1e3
        return result

    # ------------------------------------------------------------------ offline (all frames known)
    @torch.inference_mode()
    def encode_frames(self, frames: Sequence[np.ndarray],
                      batch_size: int = OFFLINE_BATCH) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Encode frames ahead of time, `batch_size` at a time; the window is not touched.

        Returns one entry per frame, (fine (1, 64, C), coarse (1, 4, C)): what step() caches
        for that frame.  Feed them, in order, to steps_from_tokens.
        """
        if not self.cache_frames:
            raise RuntimeError("encode_frames needs a runtime with cache_frames=True")
        entries: list[tuple[torch.Tensor, torch.Tensor]] = []
        for i in range(0, len(frames), max(1, batch_size)):
            dino_px, siglip_px = self.preprocess(list(frames[i:i + max(1, batch_size)]))  # (n, 3, S, S)
            fine, coarse = self.model.encode_frames(dino_px, siglip_px)  # (n, 64, C), (n, 4, C)
            entries += [(fine[j:j + 1], coarse[j:j + 1]) for j in range(fine.shape[0])]
        return entries

    @torch.inference_mode()
    def steps_from_tokens(self, tokens: Sequence[tuple[torch.Tensor, torch.Tensor]],
                          batch_size: int = OFFLINE_BATCH) -> list[StepResult]:
        """Same as step() on each frame in turn, given the frames' encode_frames() entries.

        Pushes every entry into the window, oldest first, and returns one StepResult per entry;
        the backbone and heads run over up to `batch_size` windows at once, the backbone's last
        layer at the last position only (SeekFollowVLA.forward_tokens last_only).  Afterwards the
        window holds what the same step() calls would have left.  inference_ms is each
        step's share of its batch's wall time (vision not included: see encode_frames).
        """
        if self._input_ids is None:
            raise RuntimeError("no instruction: call reset(instruction) before steps_from_tokens()")
        if not self.cache_frames:
            raise RuntimeError("steps_from_tokens needs a runtime with cache_frames=True")
        results: list[StepResult] = []
        size = max(1, batch_size)
        for i in range(0, len(tokens), size):
            t0 = time.perf_counter()
            fines, coarses = [], []
            for entry in tokens[i:i + size]:
                self._window.append(entry)
                fine, coarse = self._window_tokens()  # (1, 64, C), (1, 31, 4, C)
                fines.append(fine)
                coarses.append(coarse)
            n = len(fines)
            out = self.model.forward_tokens(torch.cat(fines), torch.cat(coarses),
                                            self._input_ids.expand(n, -1), last_only=True)
            batch = [self._postprocess(out, j) for j in range(n)]
            per_step_ms = (time.perf_counter() - t0) * 1e3 / n
            for r in batch:
                r.inference_ms = per_step_ms
            results += batch
        return results

    # ------------------------------------------------------------------
    def _padded(self) -> list:
        """Window entries oldest first: every history_stride-th kept frame back from the newest,
        padded at the front by repeating the first frame.  The kept frames are the episode's last
        memory_frames, so window_indices of the newest is the training side's window."""
        entries = self._window
        return [entries[i] for i in window_indices(len(entries) - 1, self.config.window,
                                                   self.config.history_stride)]

    def _window_tokens(self) -> tuple[torch.Tensor, torch.Tensor]:
        entries = self._padded()
        fine = entries[-1][0]  # (1, 64, C)
        coarse = torch.stack([c[0] for _, c in entries[:-1]], dim=0).unsqueeze(0)  # (1, 31, 4, C)
        return fine, coarse

    def _encode_whole_window(self) -> tuple[torch.Tensor, torch.Tensor]:
        entries = self._padded()
        dino = torch.cat([d for d, _ in entries])  # (32, 3, S, S)
        siglip = torch.cat([s for _, s in entries])
        fine, coarse = self.model.encode_frames(dino, siglip)  # (32, 64, C), (32, 4, C)
        return fine[-1:], coarse[:-1].unsqueeze(0)

    def _postprocess(self, out: dict, row: int = 0) -> StepResult:
        """Row `row` of a model output batch -> StepResult."""
        cfg = self.config
        wp = self.model.metric_waypoints(out["waypoints"][row:row + 1])[0].float().cpu().numpy().astype(
            np.float64)  # (M, 3)
        alpha = out["alpha"]
        router = None
        phase = "unknown"
        finite = bool(np.all(np.isfinite(wp)))
        if alpha is not None:
            a = alpha[row].float().cpu().numpy()
            finite = finite and bool(np.all(np.isfinite(a)))
            router = (float(a[SEEK]), float(a[FOLLOW]))
            if finite:
                phase = "seek" if a[SEEK] >= a[FOLLOW] else "follow"
        if finite:
            v, omega = waypoints_to_velocity(wp, **conversion_kwargs(cfg))
        else:
            v, omega = 0.0, 0.0
        return StepResult(v=v, omega=omega, waypoints=wp, phase=phase, router_weights=router, finite=finite,
                          inference_ms=0.0)
