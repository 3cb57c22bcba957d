"""Frozen-tower feature caches: every frame of a dataset encoded once.

model.md ("Frozen vision"): with the towers frozen, each frame's fine (64) and
coarse (4) tokens are cached once per dataset, a file per episode beside its
frames, tagged with the encoder's hash; a cache made by another encoder is
refused.  Training then never runs the towers.

    DIR/episodes/<id>.features.npz   fine (T, 64, C) float16, coarse (T, 4, C) float16,
                                     encoder_hash (16 hex, a 0-d unicode array)

    python -m uesf_policy_node.training.feature_cache --checkpoint runs/perception --data data/train data/val

The encoder hash covers the towers' weights, their sub-model configs, the input
size, the normalisation and the token counts: anything that changes a token.
Resumable: episodes whose cache already carries the hash are skipped.

Plain torch + numpy; no rclpy.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from ..training import dataset as ds

FEATURES_SUFFIX = ".features.npz"
CACHE_DTYPE = np.float16   # halves the cache; the tokens' spread is far inside float16's range
ENCODE_BATCH = 64          # frames per forward of the towers


def encoder_settings(cfg) -> dict:
    """The config fields that, with the towers' weights, decide a frame's tokens."""
    return {"dino": cfg.dino_config, "siglip": cfg.siglip_config, "image_size": cfg.image_size,
            "dino_mean": cfg.dino_mean, "dino_std": cfg.dino_std, "siglip_mean": cfg.siglip_mean,
            "siglip_std": cfg.siglip_std, "grid": cfg.grid_size, "fine": cfg.fine_tokens,
            "coarse": cfg.coarse_tokens}


def encoder_hash(model) -> str:
    """sha256 (16 hex) of everything that decides a frame's tokens."""
    h = hashlib.sha256()
    h.update(json.dumps(encoder_settings(model.config), sort_keys=True, default=str).encode())
    for name, tensor in sorted(model.vision.state_dict().items()):
        h.update(name.encode())
        h.update(tensor.detach().to("cpu", torch.float32).contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def features_path(directory: str | Path, episode_id: str) -> Path:
    npz, _ = ds.episode_paths(directory, episode_id)
    return npz.with_name(npz.name[:-len(".npz")] + FEATURES_SUFFIX)


def read_hash(path: Path) -> str | None:
    """The encoder hash of a cache file; None when the file is missing or unreadable."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return str(z["encoder_hash"])
    except (OSError, ValueError, KeyError):
        return None


def load_features(path: Path, expected_hash: str, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """(fine (T, n_f, C), coarse (T, n_c, C)) float16 of one episode; DatasetError when the
    cache is missing, of another encoder, or of another length."""
    if not path.is_file():
        raise ds.DatasetError(f"{path} is missing: run `python -m uesf_policy_node.training.feature_cache --checkpoint "
                              f"CKPT --data {path.parent.parent}` with the checkpoint you train from")
    try:
        with np.load(path, allow_pickle=False) as z:
            got = str(z["encoder_hash"])
            fine, coarse = z["fine"], z["coarse"]
    except (OSError, ValueError, KeyError) as e:
        raise ds.DatasetError(f"{path} cannot be read ({e}): delete it and run feature_cache again") from None
    if got != expected_hash:
        raise ds.DatasetError(f"{path} was made by encoder {got}, the model's towers are {expected_hash}: "
                              "run feature_cache again with the checkpoint you train from")
    if len(fine) != steps or len(coarse) != steps:
        raise ds.DatasetError(f"{path} holds {len(fine)} frames, the episode {steps}: delete it and run "
                              "feature_cache again")
    return fine, coarse


@torch.inference_mode()
def encode_episode(model, pre, episode: ds.EpisodeData, batch: int = ENCODE_BATCH):
    """(fine (T, n_f, C), coarse (T, n_c, C)) float16 numpy of every frame of ``episode``."""
    fines, coarses = [], []
    for i in range(0, len(episode), batch):
        frames = episode.frames(range(i, min(i + batch, len(episode))))
        fine, coarse = model.encode_frames(*pre(frames))
        fines.append(fine.float().cpu().numpy().astype(CACHE_DTYPE))
        coarses.append(coarse.float().cpu().numpy().astype(CACHE_DTYPE))
    return np.concatenate(fines), np.concatenate(coarses)


def cache_directory(model, directory: str | Path, progress: bool = True) -> dict:
    """Encode every complete episode of one gen_data directory not yet cached with this encoder."""
    from tqdm import tqdm

    from ..model.preprocessing import FramePreprocessor
    directory = Path(directory)
    tag = encoder_hash(model)
    pre = FramePreprocessor(model.config, next(model.parameters()).device)
    entries = ds.scan_entries(directory)
    if not entries:
        raise ds.DatasetError(f"{directory} holds no complete episode: run gen_data --out {directory} first")
    done = skipped = frames = 0
    t0 = time.time()
    for entry in tqdm(entries, desc=f"cache {directory}", unit="ep", disable=not progress):
        path = features_path(directory, entry["episode_id"])
        if read_hash(path) == tag:
            skipped += 1
            continue
        npz, _ = ds.episode_paths(directory, entry["episode_id"])
        fine, coarse = encode_episode(model, pre, ds.EpisodeData(npz, entry))
        tmp = path.with_name(path.name + f".tmp{os.getpid()}")
        with open(tmp, "wb") as fh:
            np.savez(fh, fine=fine, coarse=coarse, encoder_hash=np.array(tag))
        os.replace(tmp, path)
        done += 1
        frames += len(fine)
    return {"directory": str(directory), "encoder_hash": tag, "encoded": done, "skipped": skipped,
            "frames": frames, "seconds": round(time.time() - t0, 1)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="feature_cache", description="Encode every frame of gen_data directories "
                                "once with a checkpoint's (frozen) towers.")
    p.add_argument("--checkpoint", required=True, help="checkpoint whose towers encode (e.g. runs/perception)")
    p.add_argument("--data", nargs="+", required=True, help="gen_data directories")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    from ..model.checkpoint import CheckpointError, load_checkpoint
    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        model, _, _ = load_checkpoint(args.checkpoint, "cpu")
        model.eval()
        for d in args.data:
            print(json.dumps(cache_directory(model, d, progress=not args.no_progress)))
    except (CheckpointError, ds.DatasetError) as e:
        print(f"feature_cache: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
