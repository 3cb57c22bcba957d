"""Checkpoint directory: config.json + model.safetensors + tokenizer.json.  No pickle anywhere.

`ros2 run uesf_policy_node make_default_checkpoint [--out DIR] [--head dual-td] [--seed 0]`
writes the shipped default (tiny, random weights, "trained": false).
"""
from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
import sys
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from tokenizers import Tokenizer

from ..model.configuration_seekfollow import CHECKPOINT_FORMAT, CHECKPOINT_FORMAT_VERSION, HEADS, SeekFollowConfig
from ..model.modeling_seekfollow import SeekFollowVLA
from ..model.presets import make_config, preset_names
from ..model.tokenization import TOKENIZER_FILE, load_tokenizer, train_tiny_tokenizer

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
# The shipped default lives inside the package (setup.py installs it as package data).
DEFAULT_CHECKPOINT_DIR = Path(__file__).resolve().parents[1] / "default_checkpoint"
# The shipped default is committed to the repository, so it must stay small.
MAX_DEFAULT_BYTES = 25 * 1024 * 1024
FIX_DEFAULT = "run `ros2 run uesf_policy_node make_default_checkpoint`"


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used; the message is one line: what is wrong + how to fix it."""


def default_checkpoint_dir() -> Path:
    return DEFAULT_CHECKPOINT_DIR


# --------------------------------------------------------------------------- saved run state
# What reading a run's saved state (optimizer / RNG safetensors, the state JSON) raises when a file
# is truncated, bit-flipped or holds other keys: train and perception --resume turn each into one
# CheckpointError naming the file.
STATE_READ_ERRORS = (SafetensorError, OSError, ValueError, KeyError, TypeError, AttributeError, IndexError)
RESUME_FIX = "delete that state folder to start over, or use a new --out"


_KIND_TEXT = {"count": "an integer >= 0", "number": "a finite number", "str": "a string"}


def _kind_ok(value, kind: str) -> bool:
    if kind.endswith("?"):
        if value is None:
            return True
        kind = kind[:-1]
    if kind == "str":
        return isinstance(value, str)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    if kind == "count":
        return isinstance(value, int) and value >= 0
    return math.isfinite(value)            # "number"


def read_state_json(path: str | Path, kinds: dict[str, str]) -> dict:
    """The JSON object of a saved run state; each key of `kinds` that it holds checked
    ("count": integer >= 0, "number": finite, "str", a trailing "?" allows null).
    CheckpointError naming the file (and the field) when it cannot be used."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise CheckpointError(f"{path} cannot be read ({_first_line(e, 100)}): {RESUME_FIX}") from None
    if not isinstance(data, dict):
        raise CheckpointError(f"{path} must hold a JSON object, not {type(data).__name__}: {RESUME_FIX}")
    check_state_fields(path, data, kinds)
    return data


def check_state_fields(path: str | Path, data: dict, kinds: dict[str, str]) -> None:
    """CheckpointError naming `path` and the field when a key of `kinds` in `data` is of another kind."""
    for key, kind in kinds.items():
        if key in data and not _kind_ok(data[key], kind):
            raise CheckpointError(f"{path}: field {key!r} must be {_KIND_TEXT[kind.rstrip('?')]}"
                                  f"{' or null' if kind.endswith('?') else ''}, got "
                                  f"{json.dumps(data[key])[:40]}: {RESUME_FIX}")


def _fix_hint(directory: Path) -> str:
    if directory.resolve() == DEFAULT_CHECKPOINT_DIR:
        return FIX_DEFAULT
    return f"re-export it, or {FIX_DEFAULT} --out {directory}"


def save_checkpoint(model: SeekFollowVLA, tokenizer: Tokenizer, directory: str | Path,
                    dtype: torch.dtype = torch.float32) -> Path:
    """Write config.json, model.safetensors (in `dtype`) and tokenizer.json into `directory`."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    config = model.config
    d = config.to_dict()
    # The checkpoint carries every size, so it loads without the local pretrained dirs.
    d["dino_path"] = d["siglip_path"] = d["qwen3_path"] = None
    d["weights_dtype"] = str(dtype).replace("torch.", "")
    (directory / CONFIG_FILE).write_text(json.dumps(d, indent=2, sort_keys=True) + "\n")
    state = {k: v.detach().to("cpu", dtype).contiguous() for k, v in model.state_dict().items()}
    # One metadata key only: safetensors writes metadata in hash order, and a byte-stable file
    # lets a test check that the committed default is what the generator writes.
    save_file(state, str(directory / WEIGHTS_FILE),
              metadata={"format": f"{CHECKPOINT_FORMAT}/{CHECKPOINT_FORMAT_VERSION}"})
    tokenizer.save(str(directory / TOKENIZER_FILE))
    return directory


def load_config(directory: str | Path) -> SeekFollowConfig:
    directory = Path(directory)
    if not directory.is_dir():
        raise CheckpointError(f"checkpoint directory {directory} does not exist: pass an existing checkpoint "
                              f"directory, or {FIX_DEFAULT} --out {directory}")
    path = directory / CONFIG_FILE
    if not path.is_file():
        raise CheckpointError(f"{path} is missing (incomplete checkpoint): {_fix_hint(directory)}")
    try:
        d = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{path} is not valid JSON ({e.msg if hasattr(e, 'msg') else e}): "
                              f"{_fix_hint(directory)}") from None
    if not isinstance(d, dict):
        raise CheckpointError(f"{path} must hold a JSON object: {_fix_hint(directory)}")
    fmt, ver = d.get("format"), d.get("format_version")
    if fmt != CHECKPOINT_FORMAT or ver != CHECKPOINT_FORMAT_VERSION:
        raise CheckpointError(f"{path} has format {fmt!r} version {ver!r}, expected {CHECKPOINT_FORMAT!r} "
                              f"version {CHECKPOINT_FORMAT_VERSION}: {_fix_hint(directory)}")
    d.pop("weights_dtype", None)
    for f in dataclasses.fields(SeekFollowConfig):
        if f.name in d:
            want = _type_problem(f, d[f.name])
            if want:
                raise CheckpointError(f"{path}: field {f.name!r} must be {want}, got "
                                      f"{json.dumps(d[f.name])[:60]}: {_fix_hint(directory)}")
    try:
        return SeekFollowConfig.from_dict(d)
    except Exception as e:  # __post_init__ checks raise ValueError; anything else is a bad value too
        raise CheckpointError(f"{path} is invalid ({_first_line(e)}): {_fix_hint(directory)}") from None


def _first_line(exc: BaseException, limit: int = 160) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0][:limit] if text else ''}"


def _finite_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _type_problem(f: dataclasses.Field, value) -> str | None:
    """What a config.json value must be for field `f` (judged by its default), or None if it is fine."""
    default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
    if value is None:
        return None if "None" in str(f.type) else "set (not null)"
    if isinstance(default, bool):
        return None if isinstance(value, bool) else "true or false"
    if isinstance(default, int):
        return None if isinstance(value, int) and not isinstance(value, bool) else "an integer"
    if isinstance(default, float):
        return None if _finite_number(value) else "a finite number"
    if isinstance(default, str) or default is None:
        return None if isinstance(value, str) else "a string"
    if isinstance(default, tuple):
        ok = isinstance(value, list) and all(_finite_number(v) for v in value)
        return None if ok else "a list of finite numbers"
    if isinstance(default, dict):
        return None if isinstance(value, dict) else "a JSON object"
    return None


# The config fields each part of the model is built from, in build order (SeekFollowVLA.__init__).
_SUBMODEL_FIELDS = (("dino", "dino_config", "dino_path"), ("siglip", "siglip_config", "siglip_path"),
                    ("qwen3", "qwen3_config", "qwen3_path"))


def _blame_field(config: SeekFollowConfig) -> str:
    """The config.json field that stops the model from being built (best effort), for the message."""
    from ..model import modeling_seekfollow as modeling
    classes = {"dino": (modeling.DINOv3ViTModel, modeling.DINOv3ViTConfig),
               "siglip": (modeling.SiglipVisionModel, modeling.SiglipVisionConfig),
               "qwen3": (modeling.Qwen3Model, modeling.Qwen3Config)}
    for part, cfg_field, path_field in _SUBMODEL_FIELDS:
        path = getattr(config, path_field)
        try:
            if path:
                modeling.check_pretrained_dir(path)
            with torch.device("meta"):
                modeling._build_submodel(*classes[part], dict(getattr(config, cfg_field)), path)
        except Exception:
            return path_field if path else cfg_field
    return ""


def load_checkpoint(directory: str | Path | None = None,
                    device: str | torch.device = "cpu") -> tuple[SeekFollowVLA, Tokenizer, SeekFollowConfig]:
    """Load (model in eval mode on `device`, tokenizer, config); CheckpointError on any problem."""
    directory = DEFAULT_CHECKPOINT_DIR if directory is None else Path(directory)
    config = load_config(directory)
    weights, tok_path = directory / WEIGHTS_FILE, directory / TOKENIZER_FILE
    for path in (weights, tok_path):
        if not path.is_file():
            raise CheckpointError(f"{path} is missing (incomplete checkpoint): {_fix_hint(directory)}")
    try:
        tokenizer = load_tokenizer(directory)
    except Exception as e:  # tokenizers raises a bare Exception on a malformed file
        raise CheckpointError(f"{tok_path} cannot be read ({str(e).splitlines()[0][:120]}): "
                              f"{_fix_hint(directory)}") from None
    try:
        state = load_file(str(weights))
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"{weights} is not a readable safetensors file ({str(e).splitlines()[0][:120]}): "
                              f"{_fix_hint(directory)}") from None
    # Built on the meta device (no memory, no random init) for the checks, then materialised
    # on `device` and filled from the file: a 4B checkpoint costs one copy, not an init + a copy.
    # Any failure to build is a bad config.json: one line naming the field where it can.
    try:
        with torch.device("meta"):
            model = SeekFollowVLA(copy.deepcopy(config))
    except Exception as e:
        field_name = _blame_field(config)
        if field_name.endswith("_path"):
            raise CheckpointError(
                f"{directory / CONFIG_FILE}: field {field_name!r} names "
                f"{str(getattr(config, field_name))[:80]!r}, not a local pretrained model "
                "directory: set it to null (a checkpoint carries every size) or to that "
                "directory") from None
        where = f"field {field_name!r}" if field_name else "its values"
        raise CheckpointError(f"{directory / CONFIG_FILE}: the model cannot be built from {where} "
                              f"({_first_line(e, 100)}): {_fix_hint(directory)}") from None
    config = model.config
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        raise CheckpointError(f"{weights} does not match config.json ({len(missing)} missing tensors, e.g. "
                              f"{missing[:1]}, {len(unexpected)} unexpected, e.g. {unexpected[:1]}): "
                              f"{_fix_hint(directory)}")
    for name, tensor in expected.items():
        if tuple(state[name].shape) != tuple(tensor.shape):
            raise CheckpointError(f"{weights}: tensor {name} has shape {tuple(state[name].shape)} but config.json "
                                  f"implies {tuple(tensor.shape)}: {_fix_hint(directory)}")
    vocab = config.qwen3_config.get("vocab_size")
    if vocab is not None and tokenizer.get_vocab_size() > vocab:
        raise CheckpointError(f"{tok_path} has {tokenizer.get_vocab_size()} tokens but the backbone only "
                              f"{vocab}: use the tokenizer the checkpoint was trained with")
    if config.eos_token and tokenizer.token_to_id(config.eos_token) is None:
        raise CheckpointError(f"{tok_path} has no token {config.eos_token!r} (config eos_token): "
                              f"use the tokenizer the checkpoint was trained with")
    model.materialize(device)
    try:
        model.load_state_dict(state, strict=True)  # copies into float32 storage (bf16 files upcast)
    except Exception as e:  # e.g. a tensor whose dtype cannot be copied into float32
        raise CheckpointError(f"{weights} cannot be loaded into the model ({_first_line(e)}): "
                              f"{_fix_hint(directory)}") from None
    return model.eval(), tokenizer, config


# ---------------------------------------------------------------------------
def convert_head(model: SeekFollowVLA, head: str, seed: int = 0) -> SeekFollowVLA:
    """The same towers, projector, backbone and auxiliary heads under another action head, so
    that the three heads can be trained from one starting point (docs/training.md, "Comparing
    the heads").  dual-pa and dual-td have the same modules (seek_head, follow_head, router) and
    keep all of them; to single the follow head is carried (the one a follow-only run trains);
    from single both heads start as copies of its head and the router is new (seeded).
    """
    if head not in HEADS:
        raise ValueError(f"unknown head {head!r}: one of {', '.join(HEADS)}")
    src = model.config.head
    if head == src:
        return model
    config = copy.deepcopy(model.config)
    config.head = head
    torch.manual_seed(seed)
    new = SeekFollowVLA(config)
    state = dict(model.state_dict())
    if src != "single" and head == "single":
        state = {k: v for k, v in state.items() if not k.startswith(("seek_head.", "follow_head.", "router."))}
        state.update({"head." + k: v for k, v in model.follow_head.state_dict().items()})
    elif src == "single":
        state = {k: v for k, v in state.items() if not k.startswith("head.")}
        for name in ("seek_head", "follow_head"):
            state.update({f"{name}.{k}": v.clone() for k, v in model.head.state_dict().items()})
        state.update({"router." + k: v for k, v in new.router.state_dict().items()})
    new.load_state_dict(state, strict=True)
    return new.train(model.training)


# ---------------------------------------------------------------------------
def build_random_model(preset: str = "tiny", head: str = "dual-td", seed: int = 0,
                       **overrides) -> tuple[SeekFollowVLA, Tokenizer]:
    """A randomly initialised model (deterministic from `seed`) and its tokenizer.

    tiny: a fresh BPE tokenizer trained on template instructions.  open/paper: needs
    qwen3_path (tokenizer.json of the local Qwen3 dir).
    """
    config = make_config(preset, head, **overrides)
    if preset == "tiny":
        tokenizer = train_tiny_tokenizer(config.qwen3_config["vocab_size"], seed=seed)
    elif config.qwen3_path:
        tokenizer = load_tokenizer(config.qwen3_path)
    else:
        raise ValueError(f"preset {preset!r} needs qwen3_path (a local Qwen3 directory with tokenizer.json)")
    torch.manual_seed(seed)
    model = SeekFollowVLA(config).eval()
    return model, tokenizer


def make_default_checkpoint(out: str | Path = DEFAULT_CHECKPOINT_DIR, head: str = "dual-td",
                            seed: int = 0) -> Path:
    """Write the shipped default: tiny, random weights (seeded), config "trained": false."""
    model, tokenizer = build_random_model("tiny", head, seed)
    model.config.trained = False
    out = save_checkpoint(model, tokenizer, out)
    size = sum(p.stat().st_size for p in Path(out).iterdir() if p.is_file())
    if size > MAX_DEFAULT_BYTES:
        raise RuntimeError(f"default checkpoint is {size / 2**20:.1f} MB > 25 MB: shrink presets.TINY_*")
    return out


def make_default_main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="make_default_checkpoint",
                                     description="Write the tiny random-weight SeekFollow-VLA checkpoint "
                                                 "(marked untrained).")
    parser.add_argument("--out", type=Path, default=DEFAULT_CHECKPOINT_DIR, help="output directory")
    parser.add_argument("--head", choices=HEADS, default="dual-td")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    out = make_default_checkpoint(args.out, args.head, args.seed)
    size = sum(p.stat().st_size for p in out.iterdir() if p.is_file())
    print(f"wrote {out} (tiny {args.head}, seed {args.seed}, untrained, {size / 2**20:.1f} MB; "
          f"presets: {', '.join(preset_names())})")
    return 0


if __name__ == "__main__":
    sys.exit(make_default_main())
