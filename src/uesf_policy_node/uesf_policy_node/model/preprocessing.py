"""Pre-processing outside the network: resize (cv2), scale, normalise per tower, move to the device."""
from __future__ import annotations

import cv2
import numpy as np
import torch

from ..model.configuration_seekfollow import SeekFollowConfig


def check_frame(frame: np.ndarray) -> None:
    """Raise ValueError unless `frame` is an H x W x 3 uint8 RGB image with H, W >= 1."""
    if not isinstance(frame, np.ndarray):
        raise ValueError(f"frame must be a numpy array, got {type(frame).__name__}")
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise ValueError(f"frame must be H x W x 3 RGB, got shape {frame.shape}: convert mono/RGBA/BGR first")
    if frame.dtype != np.uint8:
        raise ValueError(f"frame must be uint8, got {frame.dtype}")
    if frame.shape[0] < 1 or frame.shape[1] < 1:
        raise ValueError(f"frame has zero size {frame.shape}")


class FramePreprocessor:
    """uint8 RGB frame(s) of any size -> (dino_pixels, siglip_pixels), each (N, 3, S, S) float32.

    Resize with cv2 (INTER_AREA when shrinking, INTER_LINEAR when enlarging) to the
    checkpoint's square image_size; no crop, so the whole field of view is kept.
    """

    def __init__(self, config: SeekFollowConfig, device: str | torch.device = "cpu"):
        self.size = config.image_size
        self.device = torch.device(device)
        # (1, 3, 1, 1) statistics per tower, in [0, 1] pixel units.
        self.dino_mean = torch.tensor(config.dino_mean, device=self.device).view(1, 3, 1, 1)
        self.dino_std = torch.tensor(config.dino_std, device=self.device).view(1, 3, 1, 1)
        self.siglip_mean = torch.tensor(config.siglip_mean, device=self.device).view(1, 3, 1, 1)
        self.siglip_std = torch.tensor(config.siglip_std, device=self.device).view(1, 3, 1, 1)

    def resize(self, frame: np.ndarray) -> np.ndarray:
        """H x W x 3 uint8 -> S x S x 3 uint8."""
        check_frame(frame)
        frame = np.ascontiguousarray(frame)  # views such as frame[..., ::-1] (BGR -> RGB) have negative strides
        h, w = frame.shape[:2]
        if (h, w) == (self.size, self.size):
            return frame
        interp = cv2.INTER_AREA if h * w > self.size * self.size else cv2.INTER_LINEAR
        return cv2.resize(frame, (self.size, self.size), interpolation=interp)

    def to_unit(self, frames: list[np.ndarray] | np.ndarray) -> torch.Tensor:
        """Frame(s) -> (N, 3, S, S) float in [0, 1] on the device."""
        if isinstance(frames, np.ndarray) and frames.ndim == 3:
            frames = [frames]
        batch = np.stack([self.resize(f) for f in frames])  # (N, S, S, 3) uint8
        x = torch.from_numpy(batch).to(self.device).permute(0, 3, 1, 2)  # (N, 3, S, S)
        return x.to(torch.float32).div_(255.0)

    def normalise(self, unit: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, 3, S, S) in [0, 1] -> per-tower normalised (dino, siglip)."""
        return (unit - self.dino_mean) / self.dino_std, (unit - self.siglip_mean) / self.siglip_std

    def __call__(self, frames: list[np.ndarray] | np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        return self.normalise(self.to_unit(frames))
