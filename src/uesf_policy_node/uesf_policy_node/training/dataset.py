"""Expert dataset on disk: one compressed file per episode, windows rebuilt at read time.

Layout of a dataset directory (written by `ros2 run uesf_sim_bridge gen_data`):

    DIR/dataset.json              dataset card (episodes, samples, bytes, seconds, seeds, versions)
    DIR/index.json                one entry per complete episode (id, steps, instruction, outcome, ...)
    DIR/episodes/<id>.npz         frames (compressed, concatenated), poses, actions, stages,
                                  waypoints, waypoint mask -- numpy arrays only (allow_pickle=False)
    DIR/episodes/<id>.json        the episode's index entry; written LAST, so its presence marks
                                  the episode complete (resume skips it)

A sample is one control step t of an episode (task-and-metrics.md, "Expert and
samples"): the 32-frame window ending at frame t (31 history + current, padded
at the episode start by repeating frame 0, exactly like PolicyRuntime), the
instruction, the M = 10 expert waypoints (metric, robot frame at t) with their
validity mask, and the stage z_t.  Frames are stored once per episode; a window
is a list of frame indices into it (`window_indices`), never 32 stored copies.

Plain numpy + OpenCV; no torch, no rclpy, no simulator imports (the trainer
reads datasets without MuJoCo).
"""
from __future__ import annotations

import json
import math
import os
import re
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import cv2
import numpy as np

from ..model.configuration_seekfollow import window_indices  # the runtime's window rule, shared

# Format tag and version of the on-disk episode files; a reader refuses others.
DATASET_FORMAT = "uesf-expert-episodes"
DATASET_FORMAT_VERSION = 1
EPISODES_SUBDIR = "episodes"
INDEX_FILE = "index.json"
CARD_FILE = "dataset.json"
# Frame codecs: PNG is lossless (the trainer sees exactly what the runtime would
# see); JPEG is ~4x smaller with small colour errors.
CODECS = ("png", "jpeg")
DEFAULT_CODEC = "png"
DEFAULT_JPEG_QUALITY = 95
PNG_COMPRESSION = 3  # cv2.IMWRITE_PNG_COMPRESSION 0..9: 3 is ~as small as 9 on renders, much faster
# Arrays every episode file holds (name -> dtype); see EpisodeRecord for shapes.
EPISODE_ARRAYS = {"frame_data": np.uint8, "frame_offsets": np.int64, "poses": np.float64,
                  "actions": np.float32, "stages": np.uint8, "waypoints": np.float32,
                  "waypoint_mask": np.bool_}
# Optional per-frame simulator labels (uesf_sim_bridge.expert.labels), stored as "label_<name>"
# arrays with T rows; an episode without them is still a complete episode.
LABEL_PREFIX = "label_"
# A dataset episode id: an episode id (split-setting-index) with an optional mode suffix; checked
# before an id from an index entry becomes a file name (nothing outside episodes/ is ever read).
# -follow: follow-only mode; -dN: on-policy round N (gen_data --driver), e.g. train-single-0007-follow-d1
DATASET_ID_RE = re.compile(r"(train|val|test)-(single|multi)-[0-9]{4,}(-follow)?(-d[0-9]{1,3}|-dart)?")
STAGES = (0, 1)  # z_t: seek, follow
# What np.load raises on a truncated, empty or bit-flipped .npz.
_NPZ_ERRORS = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error)


class DatasetError(ValueError):
    """A dataset directory or episode file that cannot be used; the message says how to fix it."""


# --------------------------------------------------------------------------- frames
def encode_frames(frames: np.ndarray, codec: str = DEFAULT_CODEC,
                  quality: int = DEFAULT_JPEG_QUALITY) -> tuple[np.ndarray, np.ndarray]:
    """(T, H, W, 3) uint8 RGB -> (data (bytes,) uint8 concatenated images, offsets (T + 1,) int64)."""
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"frames must be (T, H, W, 3) uint8 RGB, got {frames.shape} {frames.dtype}")
    if codec not in CODECS:
        raise ValueError(f"codec {codec!r} unknown: use one of {CODECS}")
    ext, params = (".png", [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION]) if codec == "png" else \
        (".jpg", [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    chunks, offsets = [], [0]
    for f in frames:
        ok, buf = cv2.imencode(ext, np.ascontiguousarray(f[..., ::-1]), params)  # OpenCV wants BGR
        if not ok:
            raise RuntimeError(f"OpenCV could not encode a {f.shape} frame as {codec}")
        chunks.append(buf.reshape(-1))
        offsets.append(offsets[-1] + buf.size)
    data = np.concatenate(chunks) if chunks else np.zeros(0, np.uint8)
    return data.astype(np.uint8, copy=False), np.asarray(offsets, dtype=np.int64)


def decode_frame(data: np.ndarray, offsets: np.ndarray, i: int) -> np.ndarray:
    """Frame i -> (H, W, 3) uint8 RGB."""
    try:
        img = cv2.imdecode(data[offsets[i]:offsets[i + 1]], cv2.IMREAD_COLOR)
    except cv2.error:
        img = None
    if img is None:
        raise DatasetError(f"frame {i} does not decode: the episode file is corrupt; delete it and re-run "
                           "gen_data (it regenerates missing episodes)")
    return np.ascontiguousarray(img[..., ::-1])


# --------------------------------------------------------------------------- windows
# --------------------------------------------------------------------------- episodes
@dataclass
class EpisodeRecord:
    """One expert rollout, T control steps (T frames, T + 1 poses).

    frames (T, H, W, 3) uint8 RGB: the camera at step t, before the action.
    poses (T + 1, 3): robot x, y, yaw at every state (the last is after the final step).
    actions (T, 2): the expert's (v, omega) at step t.  stages (T,) uint8: z_t.
    waypoints (T, M, 3) metric robot frame at t; waypoint_mask (T, M) bool (False past the end).
    meta: JSON-able episode facts (episode_id, instruction, outcome, ...).
    """

    frames: np.ndarray
    poses: np.ndarray
    actions: np.ndarray
    stages: np.ndarray
    waypoints: np.ndarray
    waypoint_mask: np.ndarray
    meta: dict = field(default_factory=dict)
    labels: dict = field(default_factory=dict)   # name -> (T, ...) simulator labels (optional)

    def __post_init__(self):
        t = len(self.frames)
        for name, arr in self.labels.items():
            if len(np.shape(arr)) == 0 or np.shape(arr)[0] != t:
                raise ValueError(f"label {name!r} must have {t} rows (one per frame), got {np.shape(arr)}")
        shapes = {"poses": (t + 1, 3), "actions": (t, 2), "stages": (t,)}
        for name, shape in shapes.items():
            if tuple(np.shape(getattr(self, name))) != shape:
                raise ValueError(f"{name} must have shape {shape} for {t} frames, got "
                                 f"{np.shape(getattr(self, name))}")
        if np.shape(self.waypoints)[:1] != (t,) or np.shape(self.waypoint_mask) != np.shape(self.waypoints)[:2]:
            raise ValueError(f"waypoints must be (T={t}, M, 3) with a (T, M) mask, got "
                             f"{np.shape(self.waypoints)} / {np.shape(self.waypoint_mask)}")
        for key in ("episode_id", "instruction"):
            if not self.meta.get(key):
                raise ValueError(f"meta needs {key!r}")


def episodes_dir(directory: str | Path) -> Path:
    return Path(directory) / EPISODES_SUBDIR


def check_episode_id(episode_id) -> str:
    """The id if it is a dataset episode id (DATASET_ID_RE); DatasetError otherwise."""
    if not isinstance(episode_id, str) or DATASET_ID_RE.fullmatch(episode_id) is None:
        raise DatasetError(f"episode id {episode_id!r} is not SPLIT-SETTING-NNNN[-follow][-dN|-dart]: the index "
                           "entry is corrupt or was not written by gen_data; delete it and re-run gen_data")
    return episode_id


def episode_paths(directory: str | Path, episode_id: str) -> tuple[Path, Path]:
    check_episode_id(episode_id)
    base = episodes_dir(directory)
    return base / f"{episode_id}.npz", base / f"{episode_id}.json"


def episode_complete(directory: str | Path, episode_id: str) -> bool:
    """True when both files exist (the .json is written last, so a killed writer leaves none)."""
    npz, meta = episode_paths(directory, episode_id)
    return npz.is_file() and meta.is_file()


def _atomic_write_bytes(path: Path, write) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    with open(tmp, "wb") as fh:
        write(fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def save_episode(directory: str | Path, record: EpisodeRecord, codec: str = DEFAULT_CODEC,
                 quality: int = DEFAULT_JPEG_QUALITY) -> dict:
    """Write episodes/<id>.npz then episodes/<id>.json (atomically each); returns the index entry."""
    npz_path, meta_path = episode_paths(directory, record.meta["episode_id"])
    npz_path.parent.mkdir(parents=True, exist_ok=True)
    data, offsets = encode_frames(record.frames, codec, quality)
    arrays = {"frame_data": data, "frame_offsets": offsets, "poses": record.poses, "actions": record.actions,
              "stages": record.stages, "waypoints": record.waypoints, "waypoint_mask": record.waypoint_mask}
    arrays = {k: np.asarray(v, dtype=EPISODE_ARRAYS[k]) for k, v in arrays.items()}
    arrays.update({LABEL_PREFIX + k: np.asarray(v) for k, v in record.labels.items()})
    # Frames are already compressed; savez (not savez_compressed) avoids deflating them again.
    _atomic_write_bytes(npz_path, lambda fh: np.savez(fh, **arrays))
    h, w = record.frames.shape[1:3]
    entry = {"format": DATASET_FORMAT, "format_version": DATASET_FORMAT_VERSION, **record.meta,
             "steps": int(len(record.frames)), "samples": int(len(record.frames)),
             "num_waypoints": int(record.waypoints.shape[1]), "image_size": [int(h), int(w)],
             "codec": codec, "jpeg_quality": int(quality) if codec == "jpeg" else None,
             "bytes": int(npz_path.stat().st_size),
             "follow_samples": int(np.count_nonzero(record.stages)),
             "labels": sorted(record.labels)}
    _atomic_write_bytes(meta_path, lambda fh: fh.write((json.dumps(entry, indent=1) + "\n").encode()))
    return entry


def read_entry(path: Path) -> dict:
    try:
        entry = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:   # ValueError: not JSON, or bytes that are not UTF-8
        raise DatasetError(f"{path} cannot be read ({e}): delete it and re-run gen_data") from None
    if not isinstance(entry, dict):
        raise DatasetError(f"{path} must hold a JSON object (an index entry), not {type(entry).__name__}: "
                           "delete it and re-run gen_data")
    if entry.get("format") != DATASET_FORMAT or entry.get("format_version") != DATASET_FORMAT_VERSION:
        raise DatasetError(f"{path} has format {entry.get('format')!r} v{entry.get('format_version')!r}, "
                           f"this code reads {DATASET_FORMAT!r} v{DATASET_FORMAT_VERSION}: regenerate the "
                           "dataset with gen_data")
    return entry


def _count(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


# The index entry fields the trainer and gen_data's card read: (test, what it must be).
_ENTRY_FIELDS = {
    "instruction": (lambda v: isinstance(v, str) and bool(v.strip()), "a non-empty string"),
    "image_size": (lambda v: isinstance(v, list) and len(v) == 2 and all(_count(x) and x > 0 for x in v),
                   "[height, width] in pixels"),
    **{k: (lambda v: isinstance(v, str), "a string") for k in ("split", "setting", "outcome", "codec")},
    "success": (lambda v: isinstance(v, bool), "true or false"),
    **{k: (_count, "a count (integer >= 0)") for k in ("steps", "samples", "follow_samples", "bytes")},
    "seconds": (lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0,
                "a finite number of seconds"),
}


def _check_entry(meta: Path, entry: dict) -> None:
    """DatasetError naming the file and the field when an entry field is missing or of a wrong
    type (found when the dataset is opened, not when a batch or the card needs it)."""
    for key, (ok, what) in _ENTRY_FIELDS.items():
        if key not in entry:
            raise DatasetError(f"{meta} has no {key!r}: delete it and re-run gen_data")
        if not ok(entry[key]):
            raise DatasetError(f"{meta}: {key!r} must be {what}, got {json.dumps(entry[key])[:60]}: "
                               "delete it and re-run gen_data")


def scan_entries(directory: str | Path) -> list[dict]:
    """Index entries of every complete episode in `directory`, sorted by episode id."""
    base = episodes_dir(directory)
    if not base.is_dir():
        return []
    out = []
    for meta in sorted(base.glob("*.json")):
        if meta.with_suffix(".npz").is_file():
            entry = read_entry(meta)
            eid = check_episode_id(entry.get("episode_id"))
            if eid != meta.stem:
                raise DatasetError(f"{meta} names episode {eid!r}, not its file name: delete it and re-run gen_data")
            _check_entry(meta, entry)
            out.append(entry)
    return out


class EpisodeData:
    """One episode file, arrays in memory (frames stay compressed; decoded on demand)."""

    def __init__(self, npz_path: str | Path, entry: dict):
        self.path = Path(npz_path)
        self.entry = entry
        try:
            with np.load(self.path, allow_pickle=False) as z:  # never unpickle anything
                arrays = {k: z[k] for k in EPISODE_ARRAYS}
                labels = {k[len(LABEL_PREFIX):]: z[k] for k in z.files if k.startswith(LABEL_PREFIX)}
        except _NPZ_ERRORS as e:
            raise DatasetError(f"{self.path} cannot be read ({type(e).__name__}: {e}): delete it (and its .json) "
                               "and re-run gen_data") from None
        self.frame_data = arrays["frame_data"]
        self.frame_offsets = arrays["frame_offsets"]
        self.poses = arrays["poses"]  # (T + 1, 3)
        self.actions = arrays["actions"]  # (T, 2)
        self.stages = arrays["stages"]  # (T,)
        self.waypoints = arrays["waypoints"]  # (T, M, 3) metric
        self.waypoint_mask = arrays["waypoint_mask"]  # (T, M)
        self.labels = labels  # name -> (T, ...) simulator labels; {} for data made without them
        if len(self.frame_offsets) != len(self.stages) + 1 or len(self.waypoints) != len(self.stages) \
                or any(len(v) != len(self.stages) for v in labels.values()):
            raise DatasetError(f"{self.path}: array lengths disagree (corrupt file): delete it and re-run "
                               "gen_data")
        self._check()

    def _check(self) -> None:
        """Every array readable as the trainer will read it (fails at load, not hours into training)."""
        fix = "delete it (and its .json) and re-run gen_data"
        for name, want in EPISODE_ARRAYS.items():      # numbers, as written (no strings, no objects)
            got = getattr(self, name).dtype
            if got.kind not in "biuf":
                raise DatasetError(f"{self.path}: array {name!r} holds {got}, not {np.dtype(want)}: {fix}")
        off = self.frame_offsets
        if len(off) < 2 or off[0] != 0 or off[-1] != len(self.frame_data) or np.any(np.diff(off) <= 0):
            raise DatasetError(f"{self.path}: frame_offsets do not index frame_data (corrupt file): {fix}")
        bad = ~np.isin(self.stages, STAGES)
        if bad.any():
            raise DatasetError(f"{self.path}: stage {int(self.stages[bad][0])} at step {int(np.flatnonzero(bad)[0])} "
                               f"is not 0 (seek) or 1 (follow): {fix}")
        if len(self.poses) != len(self.stages) + 1 or not np.isfinite(self.poses).all():
            raise DatasetError(f"{self.path}: poses are not T + 1 finite (x, y, yaw) rows: {fix}")
        valid = self.waypoint_mask.astype(bool)
        if self.waypoints.ndim != 3 or self.waypoints.shape[2] != 3 or \
                not np.isfinite(self.waypoints[valid]).all():
            raise DatasetError(f"{self.path}: waypoints are not finite (T, M, 3): {fix}")
        for i in sorted({0, len(self.stages) // 2, len(self.stages) - 1}):   # the codec decodes at all
            size = list(self.frame(i).shape[:2])
            if size != list(self.entry["image_size"]):
                raise DatasetError(f"{self.path}: frame {i} is {size[1]}x{size[0]} px, the index entry says "
                                   f"image_size {self.entry['image_size']}: {fix}")

    @property
    def episode_id(self) -> str:
        return self.entry["episode_id"]

    @property
    def instruction(self) -> str:
        return self.entry["instruction"]

    def __len__(self) -> int:
        return len(self.stages)

    def frame(self, i: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB of step i."""
        try:
            return decode_frame(self.frame_data, self.frame_offsets, int(i))
        except DatasetError as e:
            raise DatasetError(f"{self.path}: {e}") from None

    def frames(self, indices: Iterable[int]) -> np.ndarray:
        """(n, H, W, 3) uint8 RGB."""
        return np.stack([self.frame(i) for i in indices])


# The episode outcomes gen_data records (uesf_sim_bridge.task.metrics), for --outcomes.
EPISODE_OUTCOMES = ("success", "final_step_fail", "lost", "collision", "not_found", "aborted")


class ExpertDataset:
    """All complete episodes of one or more dataset directories; sample = (episode index, step t)."""

    def __init__(self, directories: Sequence[str | Path], window: int = 32, num_waypoints: int | None = None,
                 history_stride: int = 1, outcomes: Sequence[str] | None = None):
        if isinstance(directories, (str, Path)):
            directories = [directories]
        self.directories = [Path(d) for d in directories]
        self.window = int(window)
        self.history_stride = int(history_stride)  # the checkpoint config's (model.md "History stride")
        if self.window < 1 or self.history_stride < 1:
            raise ValueError(f"window={window} and history_stride={history_stride} must be >= 1")
        if outcomes is not None:
            unknown = sorted(set(outcomes) - set(EPISODE_OUTCOMES))
            if unknown or not outcomes:
                raise ValueError(f"outcomes {unknown or list(outcomes)}: give one or more of "
                                 f"{', '.join(EPISODE_OUTCOMES)}")
        self.outcomes = None if outcomes is None else tuple(outcomes)
        self.dropped = 0                       # complete episodes left out by ``outcomes``
        self.episodes: list[EpisodeData] = []
        self.directory_index: list[int] = []   # per episode: which of ``directories`` holds it
        for k, d in enumerate(self.directories):
            if not d.is_dir():
                raise DatasetError(f"dataset directory {d} does not exist: create it with "
                                   f"`ros2 run uesf_sim_bridge gen_data --out {d} ...`")
            entries = scan_entries(d)
            if not entries:
                raise DatasetError(f"{d} holds no complete episode: run `ros2 run uesf_sim_bridge gen_data "
                                   f"--out {d} ...` first")
            if self.outcomes is not None:
                kept = [e for e in entries if e.get("outcome") in self.outcomes]
                self.dropped += len(entries) - len(kept)
                if not kept:
                    raise DatasetError(f"{d}: none of its {len(entries)} episodes ended in "
                                       f"{' or '.join(self.outcomes)}")
                entries = kept
            for entry in entries:
                npz, _ = episode_paths(d, entry["episode_id"])
                self.episodes.append(EpisodeData(npz, entry))
                self.directory_index.append(k)
        ids = [e.episode_id for e in self.episodes]
        if len(set(ids)) != len(ids):
            raise DatasetError("the same episode appears in two dataset directories: pass each once")
        if num_waypoints is not None:
            bad = [e.episode_id for e in self.episodes if e.waypoints.shape[1] != num_waypoints]
            if bad:
                raise DatasetError(f"episodes {bad[:3]} have {self.episodes[0].waypoints.shape[1]} waypoints, the "
                                   f"model wants {num_waypoints}: regenerate the data")
        sizes = {tuple(e.entry["image_size"]) for e in self.episodes}
        if len(sizes) != 1:
            raise DatasetError(f"episodes of several image sizes {sorted(sizes)}: use one gen_data --image-size")
        self.image_size = sizes.pop()

    def __len__(self) -> int:
        return sum(len(e) for e in self.episodes)

    @property
    def lengths(self) -> list[int]:
        return [len(e) for e in self.episodes]

    def window_indices(self, t: int) -> np.ndarray:
        """window_indices(t) with this dataset's window and history stride: (window,) int64."""
        return window_indices(t, self.window, self.history_stride)

    def sample(self, ep: int, t: int) -> dict:
        """One sample as numpy: window frames (32, H, W, 3), instruction, waypoints (M, 3), mask (M,), stage."""
        e = self.episodes[ep]
        if not 0 <= t < len(e):
            raise IndexError(f"step {t} outside episode {e.episode_id} ({len(e)} steps)")
        idx = self.window_indices(t)
        return {"frames": e.frames(idx), "frame_index": idx, "instruction": e.instruction,
                "waypoints": e.waypoints[t], "waypoint_mask": e.waypoint_mask[t], "stage": int(e.stages[t]),
                "episode_id": e.episode_id, "t": int(t)}

    def summary(self) -> dict:
        n = len(self)
        follow = sum(int(np.count_nonzero(e.stages)) for e in self.episodes)
        out = {"episodes": len(self.episodes), "samples": n, "follow_fraction": follow / max(n, 1),
               "directories": [str(d) for d in self.directories]}
        if self.outcomes is not None:
            out.update(outcomes=list(self.outcomes), dropped_episodes=self.dropped)
        return out


# --------------------------------------------------------------------------- batching
@dataclass
class ChunkBatchSampler:
    """Epoch batches of windows grouped in chunks of steps of the same episode.

    Each episode's steps are split by residue modulo `stride` into runs
    r, r + stride, r + 2 stride, ... cut into chunks of `chunk_len`; the chunks of
    all episodes are shuffled (seeded by (seed, epoch)), concatenated and cut into
    batches of `batch_size`.  Every sample appears exactly once per epoch, or
    ``repeats[episode]`` times when given (the remainder that does not fill a last
    batch is dropped; a repeat's chunks are shuffled like any other), and the windows of a
    chunk share most of their frames, so a trainer encodes each frame once per
    batch.  With several ranks each takes every world_size-th batch (equal counts).
    """

    lengths: Sequence[int]
    batch_size: int = 22
    chunk_len: int = 11
    stride: int = 2
    seed: int = 0
    rank: int = 0
    world_size: int = 1
    repeats: Sequence[int] | None = None   # per episode: times its windows appear per epoch (None: once)
    step_repeats: Sequence[Sequence[int]] | None = None   # per episode, per step: a further factor (None: 1)

    def __post_init__(self):
        if self.batch_size < 1 or self.chunk_len < 1 or self.stride < 1:
            raise ValueError("batch_size, chunk_len and stride must be >= 1")
        if self.repeats is not None:
            if len(self.repeats) != len(self.lengths):
                raise ValueError(f"{len(self.repeats)} repeats for {len(self.lengths)} episodes: give one each")
            if any(int(r) != r or r < 1 for r in self.repeats):
                raise ValueError(f"repeats must be whole numbers >= 1, got {sorted(set(self.repeats))}")
        if self.step_repeats is not None:
            if [len(r) for r in self.step_repeats] != list(self.lengths):
                raise ValueError("step_repeats must hold one whole number per step of every episode")
            if any(int(r) != r or r < 1 for rs in self.step_repeats for r in rs):
                raise ValueError("step_repeats must be whole numbers >= 1")
        if not 0 <= self.rank < self.world_size:
            raise ValueError(f"rank {self.rank} outside world_size {self.world_size}")
        if self._samples() < self.batch_size * self.world_size:
            raise ValueError(f"{sum(self.lengths)} samples cannot fill one batch of {self.batch_size} per rank "
                             f"on {self.world_size} rank(s): generate more episodes or lower --batch")

    def _repeat(self, ep: int) -> int:
        return 1 if self.repeats is None else int(self.repeats[ep])

    def _samples(self) -> int:
        return sum(len(chunk) * times for chunk, times in self._chunk_times())

    def _chunk_times(self):
        """(chunk of steps of one episode, times it appears per epoch), in episode order."""
        for ep, n in enumerate(self.lengths):
            for r in range(min(self.stride, n)):
                steps = list(range(r, n, self.stride))
                for i in range(0, len(steps), self.chunk_len):
                    chunk = steps[i:i + self.chunk_len]
                    times = self._repeat(ep) * (1 if self.step_repeats is None else
                                                max(int(self.step_repeats[ep][t]) for t in chunk))
                    yield [(ep, t) for t in chunk], times

    def chunks(self) -> list[list[tuple[int, int]]]:
        return [list(chunk) for chunk, times in self._chunk_times() for _ in range(times)]

    def epoch(self, epoch: int) -> list[list[tuple[int, int]]]:
        """This rank's batches of epoch `epoch`, each a list of (episode, step)."""
        chunks = self.chunks()
        order = np.random.default_rng([self.seed, epoch]).permutation(len(chunks))
        stream = [s for i in order for s in chunks[i]]
        n_batches = len(stream) // self.batch_size
        n_batches -= n_batches % self.world_size
        batches = [stream[i * self.batch_size:(i + 1) * self.batch_size] for i in range(n_batches)]
        return batches[self.rank::self.world_size]

    def __len__(self) -> int:
        n = self._samples() // self.batch_size
        return (n - n % self.world_size) // self.world_size


def batch_frames(dataset: ExpertDataset, samples: Sequence[tuple[int, int]]):
    """The unique frames a batch of windows needs, each once.

    Returns (frames (N, H, W, 3) uint8, frame_index (B, window) int64 into them).
    """
    keys: dict[tuple[int, int], int] = {}
    index = np.zeros((len(samples), dataset.window), dtype=np.int64)
    for b, (ep, t) in enumerate(samples):
        for j, f in enumerate(dataset.window_indices(t)):
            index[b, j] = keys.setdefault((ep, int(f)), len(keys))
    frames = [None] * len(keys)
    for (ep, f), k in keys.items():
        frames[k] = dataset.episodes[ep].frame(f)
    return np.stack(frames), index


def mean_waypoints(dataset: ExpertDataset, scale: Sequence[float], stage: int | None = None) -> np.ndarray:
    """(M, 3) mean of the valid waypoint entries (in tanh units: waypoints / ``scale``) over
    every window of ``dataset``, or over its windows of one ``stage``; 0 where none is valid."""
    sc = np.asarray(scale, dtype=np.float64)
    m_wp = dataset.episodes[0].waypoints.shape[1]
    num, den = np.zeros((m_wp, 3)), np.zeros((m_wp, 1))
    for e in dataset.episodes:
        keep = e.waypoint_mask.astype(bool)                                   # (T, M)
        if stage is not None:
            keep = keep & (e.stages == stage)[:, None]
        num += np.where(keep[..., None], np.nan_to_num(e.waypoints / sc), 0.0).sum(0)
        den += keep.sum(0)[:, None]
    return num / np.maximum(den, 1)


def encoding_saving(n_unique: int, n_windows: int, window: int = 32) -> float:
    """How many times fewer frame encodings a batch needs than encoding every window whole."""
    return n_windows * window / max(n_unique, 1) if n_unique else math.inf
