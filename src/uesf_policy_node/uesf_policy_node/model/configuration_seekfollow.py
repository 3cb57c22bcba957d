"""SeekFollow-VLA configuration (lerobot ACT style: a dataclass, validated in __post_init__).

Every number the model, the runtime and the controller need lives here, and the
whole dataclass is written to a checkpoint's config.json, so a checkpoint fully
describes how to build, feed and drive its model.  See docs/model.md.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

# Checkpoint format tag and version written to config.json; a loader refuses others.
CHECKPOINT_FORMAT = "seekfollow-vla"
CHECKPOINT_FORMAT_VERSION = 1

PRESETS = ("tiny", "open", "paper", "custom")
HEADS = ("single", "dual-pa", "dual-td")
# We pad the start of an episode by repeating the first frame (model.md allows
# "repeat" or "mask"); a trainer may still mask history via `history_mask`.
PADDING_MODES = ("repeat_first",)
# Token order fed to Qwen3 (model.md: "document the token order you choose"); E_T is read at the
# instruction's EOS in both.
# - visual_then_text: all visual tokens (oldest history frame first, the current frame's 64 fine
#   tokens last), then the instruction tokens and its EOS.
# - text_then_visual: the instruction's tokens, then all visual tokens in the same order, then the
#   instruction's EOS.  Under causal attention every visual token then sees the instruction, so a
#   patch's hidden state can say whether it shows the person the instruction describes.
TOKEN_ORDERS = ("visual_then_text", "text_then_visual")

# ImageNet statistics (DINOv3's processor) and SigLIP's (0.5, 0.5, 0.5) ones.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
SIGLIP_MEAN = (0.5, 0.5, 0.5)
SIGLIP_STD = (0.5, 0.5, 0.5)

# Waypoint scales (x [m], y [m], theta [rad]).  The expert's horizon is
# M * dt = 1 s at v <= 1.2 m/s and |omega| <= 2 rad/s, so over 1 s:
#   x  <= 1.2 m (straight ahead), >= -0.3 m (reversing),
#   |y| <= max over arcs of (v/w)(1 - cos(w t)) = 0.6 * (1 - cos 2) ~= 0.85 m,
#   |theta| <= 2 rad.
# Dividing by 1.5 / 1.1 / 2.5 puts every expert target inside +-0.8 of the tanh
# range, where tanh still has a useful gradient (>= 0.36) and is not saturated.
DEFAULT_WAYPOINT_SCALE = (1.5, 1.1, 2.5)

# Spec limits (task-and-metrics.md): v in [-0.3, 1.2] m/s, |omega| <= 2 rad/s.
SPEC_MAX_LINEAR = 1.2
SPEC_MIN_LINEAR = -0.3
SPEC_MAX_ANGULAR = 2.0


def _is_square(n: int) -> bool:
    r = int(round(math.sqrt(n)))
    return r * r == n


@dataclass
class SeekFollowConfig:
    """Configuration of a SeekFollow-VLA policy (model + window + controller)."""

    # --- identity -----------------------------------------------------------
    preset: str = "tiny"  # tiny | open | paper | custom
    head: str = "dual-td"  # single | dual-pa | dual-td
    trained: bool = False  # False for random weights (the shipped default until training)

    # --- input --------------------------------------------------------------
    image_size: int = 128  # square input of both towers [px]
    dino_mean: tuple[float, float, float] = IMAGENET_MEAN
    dino_std: tuple[float, float, float] = IMAGENET_STD
    siglip_mean: tuple[float, float, float] = SIGLIP_MEAN
    siglip_std: tuple[float, float, float] = SIGLIP_STD
    window: int = 32  # frames in the window: window - 1 history + the current one
    # model.md "History stride": the history frames are every history_stride-th frame before the
    # current one, (window - 1) * history_stride * dt seconds of memory; 1 = the paper's window.
    history_stride: int = 1
    padding: str = "repeat_first"
    token_order: str = "visual_then_text"
    max_instruction_tokens: int = 64  # longer instructions are truncated
    eos_token: str | None = "[EOS]"  # appended to the instruction; E_T is read there

    # --- vision tokens ------------------------------------------------------
    grid_size: int = 8  # H_p = W_p of the aligned patch grid
    fine_tokens: int = 64  # GridPool size of the current frame (a square)
    coarse_tokens: int = 4  # GridPool size of each history frame (a square)

    # --- heads --------------------------------------------------------------
    num_waypoints: int = 10  # M
    action_dim: int = 3  # x, y, theta
    head_hidden: int = 256  # ActionHead hidden width
    router_hidden: int = 128  # router MLP hidden width
    dt: float = 0.1  # time between waypoints [s] (= the control period)
    waypoint_scale: tuple[float, float, float] = DEFAULT_WAYPOINT_SCALE
    beta_nav: float = 10.0  # dual-td: L = beta_nav * L_wp + CE(g, z)
    # Auxiliary heads on E_T (model.md "Training on a CPU"; TrackVLA++'s polar target token):
    # target visible now, its bearing bin and distance bin, each with an "invalid" class when
    # it is not visible.  Added to the loss with their own weight; never used at run time.
    aux_heads: bool = False
    aux_weight: float = 0.2
    aux_bearing_bins: int = 5  # equal bins over the camera's +-45 deg field of view
    aux_distance_edges: tuple[float, ...] = (1.0, 2.0, 3.0, 4.5)  # m: bins below, between and above
    # Memory head on E_T (ours): where the camera last showed the target, in the robot frame now, as a
    # sector of memory_bins equal sectors over 360 deg (sector 0 centred straight ahead, counted
    # counter-clockwise) and a distance bin (aux_distance_edges), each with an "invalid" class when the
    # target has not been in view within the window's span.  0 = no memory head.  Training only.
    memory_bins: int = 0
    memory_weight: float = 0.5
    # A learnt 2-D position embedding added to the projected visual tokens: one vector per cell of the
    # current frame's fine grid and one per cell of the coarse grid (shared by the history frames).  The
    # spec is silent on positions beyond the backbone's RoPE over the flattened sequence; without this,
    # the tiny backbone did not bring the target's place in the grid to E_T (docs/results.md).
    grid_pos_embed: bool = False
    # Target-patch head (ours, training only): a linear map from the backbone's hidden state at each
    # of the current frame's fine tokens to "this patch shows the target" (the simulator's per-patch
    # person label), binary cross-entropy added with this weight.  0 = no head.  Needs
    # token_order "text_then_visual": otherwise the patches have not seen the instruction.
    target_patch_weight: float = 0.0

    # --- controller (controller.py) -----------------------------------------
    ctrl_lookahead: int = 5  # 1-based waypoint index the controller steers to
    max_linear: float = SPEC_MAX_LINEAR
    min_linear: float = SPEC_MIN_LINEAR
    max_angular: float = SPEC_MAX_ANGULAR

    # --- sub-models ---------------------------------------------------------
    # transformers config dicts (DINOv3ViTConfig / SiglipVisionConfig / Qwen3Config
    # keyword arguments).  With a *_path set, the config and the weights come from
    # that LOCAL directory (from_pretrained(..., local_files_only=True)).
    dino_config: dict[str, Any] = field(default_factory=dict)
    siglip_config: dict[str, Any] = field(default_factory=dict)
    qwen3_config: dict[str, Any] = field(default_factory=dict)
    dino_path: str | None = None
    siglip_path: str | None = None
    qwen3_path: str | None = None
    pad_token_id: int = 0

    # --- format -------------------------------------------------------------
    format: str = CHECKPOINT_FORMAT
    format_version: int = CHECKPOINT_FORMAT_VERSION

    def __post_init__(self) -> None:
        # JSON gives lists; keep tuples inside.
        for name in ("dino_mean", "dino_std", "siglip_mean", "siglip_std", "waypoint_scale"):
            value = getattr(self, name)
            if not isinstance(value, (list, tuple)) or len(value) != 3:
                raise ValueError(f"{name} must be 3 numbers, got {value!r}: give one value per RGB channel "
                                 "(or x, y, theta for waypoint_scale)")
            setattr(self, name, tuple(float(v) for v in value))
        if self.preset not in PRESETS:
            raise ValueError(f"preset {self.preset!r} unknown: use one of {PRESETS}")
        if self.head not in HEADS:
            raise ValueError(f"head {self.head!r} unknown: use one of {HEADS}")
        if self.padding not in PADDING_MODES:
            raise ValueError(f"padding {self.padding!r} unknown: use one of {PADDING_MODES}")
        if self.token_order not in TOKEN_ORDERS:
            raise ValueError(f"token_order {self.token_order!r} unknown: use one of {TOKEN_ORDERS}")
        if self.format != CHECKPOINT_FORMAT or self.format_version != CHECKPOINT_FORMAT_VERSION:
            raise ValueError(f"format {self.format!r} v{self.format_version} is not {CHECKPOINT_FORMAT!r} "
                             f"v{CHECKPOINT_FORMAT_VERSION}: re-export the checkpoint with this version")
        if self.image_size < 16:
            raise ValueError(f"image_size={self.image_size} too small: use >= 16 px (one DINOv3 patch)")
        if self.window < 1:
            raise ValueError(f"window={self.window} must be >= 1 (32 = 31 history frames + the current one)")
        if isinstance(self.history_stride, bool) or not isinstance(self.history_stride, int) \
                or self.history_stride < 1:
            raise ValueError(f"history_stride={self.history_stride!r} must be a whole number >= 1 "
                             "(1 = the most recent frames, s = every s-th frame)")
        for name in ("fine_tokens", "coarse_tokens"):
            n = getattr(self, name)
            if n < 1 or not _is_square(n):
                raise ValueError(f"{name}={n} must be a positive square (GridPool pools to sqrt(n) x sqrt(n))")
            if int(math.isqrt(n)) > self.grid_size:
                raise ValueError(f"{name}={n} needs a grid of at least {math.isqrt(n)}x{math.isqrt(n)}, "
                                 f"grid_size is {self.grid_size}: raise image_size or lower {name}")
        if self.num_waypoints < 1 or self.action_dim != 3:
            raise ValueError("num_waypoints must be >= 1 and action_dim must be 3 (x, y, theta)")
        self.aux_distance_edges = tuple(float(v) for v in self.aux_distance_edges)
        if self.aux_bearing_bins < 1 or not self.aux_weight >= 0 or \
                list(self.aux_distance_edges) != sorted(self.aux_distance_edges):
            raise ValueError("aux_bearing_bins must be >= 1, aux_weight >= 0 and aux_distance_edges increasing")
        if not self.target_patch_weight >= 0:
            raise ValueError(f"target_patch_weight={self.target_patch_weight!r} must be >= 0 "
                             "(0 = no target-patch head)")
        if self.target_patch_weight > 0 and self.token_order != "text_then_visual":
            raise ValueError("target_patch_weight > 0 needs token_order 'text_then_visual': with the visual tokens "
                             f"first ({self.token_order!r}) no patch has seen the instruction")
        if isinstance(self.memory_bins, bool) or not isinstance(self.memory_bins, int) or self.memory_bins < 0 \
                or not self.memory_weight >= 0:
            raise ValueError(f"memory_bins={self.memory_bins!r} must be a whole number >= 0 (0 = no memory head) "
                             f"and memory_weight={self.memory_weight!r} >= 0")
        if any(s <= 0 for s in self.waypoint_scale):
            raise ValueError(f"waypoint_scale {self.waypoint_scale} must be positive")
        if not (self.dt > 0):
            raise ValueError(f"dt={self.dt} must be > 0 s")
        if not 1 <= self.ctrl_lookahead <= self.num_waypoints:
            raise ValueError(f"ctrl_lookahead={self.ctrl_lookahead} must be in 1..num_waypoints="
                             f"{self.num_waypoints}")
        if not (self.min_linear <= 0.0 <= self.max_linear and self.max_angular >= 0.0):
            raise ValueError(f"controller limits need min_linear <= 0 <= max_linear and max_angular >= 0, got "
                             f"[{self.min_linear}, {self.max_linear}], {self.max_angular}")
        if self.head_hidden < 1 or self.router_hidden < 1 or self.max_instruction_tokens < 1:
            raise ValueError("head_hidden, router_hidden and max_instruction_tokens must be >= 1")
        if not self.qwen3_config and not self.qwen3_path:
            raise ValueError("no backbone: give qwen3_config (a Qwen3Config dict) or qwen3_path (a local dir); "
                             "presets.make_config('tiny') fills both towers and the backbone")
        if not self.dino_config and not self.dino_path:
            raise ValueError("no DINOv3 tower: give dino_config or dino_path (see presets.py)")
        if not self.siglip_config and not self.siglip_path:
            raise ValueError("no SigLIP tower: give siglip_config or siglip_path (see presets.py)")

    # ------------------------------------------------------------------------
    @property
    def history(self) -> int:
        """Number of history frames (window - 1 = 31)."""
        return self.window - 1

    @property
    def memory_frames(self) -> int:
        """Frames the window spans, the current one included: (window - 1) * history_stride + 1."""
        return (self.window - 1) * self.history_stride + 1

    @property
    def num_visual_tokens(self) -> int:
        """(window - 1) * coarse_tokens + fine_tokens = 31 * 4 + 64 = 188."""
        return self.history * self.coarse_tokens + self.fine_tokens

    @property
    def is_dual(self) -> bool:
        return self.head != "single"

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        for k, v in d.items():
            if isinstance(v, tuple):
                d[k] = list(v)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "SeekFollowConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown config keys {unknown}: the checkpoint was written by another version; "
                             "re-export it or remove those keys")
        return cls(**d)


def window_indices(t: int, window: int = 32, stride: int = 1) -> np.ndarray:
    """Frame indices of the window ending at step t, oldest first: (window,) int64.

    The history is every ``stride``-th frame before t (model.md "History stride"):
    t - (window - 1) * stride, ..., t - stride, t.  Padded at the episode start by
    repeating frame 0: an index before the first frame is frame 0.  Training
    (dataset.py) and PolicyRuntime's frame cache both build their windows with it.
    With stride 1 and n = t + 1 < window frames seen, the window is (window - n) copies
    of frame 0 followed by frames 0..t.
    """
    if t < 0 or window < 1 or stride < 1:
        raise ValueError(f"need t >= 0, window >= 1 and stride >= 1, got t={t}, window={window}, stride={stride}")
    return np.clip(t - stride * np.arange(window - 1, -1, -1, dtype=np.int64), 0, None)
