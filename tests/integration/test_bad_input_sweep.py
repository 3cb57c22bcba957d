"""The bad-input sweep: every CLI that reads files or numbers, fed a corpus of bad
inputs (truncated, bit-flipped, empty, wrong type such as JSON where a bag or an .npz belongs,
JSON with wrong types, NaN, huge values, a missing path, a directory where a file belongs, a
file where a directory belongs), ends each with a short error naming what is wrong, no
traceback, and its documented exit code (2: bad input; docs/training.md, "Bad input: the sweep").

One parametrised test.  Each tool runs once as a real subprocess (``python -m ...``, the entry
point a user runs); its other cases call the same ``main(argv)`` in this process (a python start
that imports torch costs seconds on this machine).  The nodes' bad messages are swept elsewhere:
tests/unit/policy_node/test_policy_node_inputs.py (images, instructions, parameters),
tests/integration/test_bridge_node.py (episode files, parameters, commands),
tests/integration/test_ros2_run_tools.py (a bad checkpoint in the node).
"""
from __future__ import annotations

import importlib
import json
import os
import shutil
import subprocess
import sys
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from helpers import REPO

CKPT = REPO / "src" / "uesf_policy_node" / "uesf_policy_node" / "default_checkpoint"
BAG = REPO / "bags" / "single"
EPISODE_ID = "val-single-0000"


# --------------------------------------------------------------------------- the corpus
def _truncate(p: Path) -> None:
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])


def _flip(p: Path, pos: int | None = None) -> None:
    data = bytearray(p.read_bytes())
    pos = len(data) // 2 if pos is None else pos
    data[pos] ^= 0xFF
    p.write_bytes(bytes(data))


def _edit_json(p: Path, **changes) -> None:
    d = json.loads(p.read_text())
    d.update(changes)
    p.write_text(json.dumps(d))          # NaN is written as the JSON extension NaN


def _rewrite_npz(p: Path, **changes) -> None:
    with np.load(p, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(changes)
    with open(p, "wb") as fh:
        np.savez(fh, **arrays)


class Corpus:
    """Good inputs made once (a one-episode gen_data directory, a train and a perception run)
    and bad copies of them; ``c[name]`` is the path of one bad input."""

    def __init__(self, root: Path):
        self.root = root
        self.paths: dict[str, Path] = {}
        self.paths["missing"] = root / "does-not-exist"
        (root / "a-file.json").write_text(json.dumps({"not": "what was asked for"}))
        self.paths["file"] = root / "a-file.json"
        (root / "empty-dir").mkdir()
        self.paths["empty_dir"] = root / "empty-dir"
        (root / "binary.txt").write_bytes(b"\xff\xfe\x00 not utf-8 {description}\n")
        self.paths["binary"] = root / "binary.txt"
        (root / "empty.txt").write_bytes(b"")
        self.paths["empty"] = root / "empty.txt"
        self._data()
        self._checkpoints()
        self._bags()
        self._episode_files()
        self._bench_partials()

    def __getitem__(self, name: str) -> str:
        return str(self.paths[name])

    # -- gen_data directories
    def _data(self) -> None:
        from uesf_sim_bridge.cli.gen_data import main
        good = self.root / "data-good"
        assert main(["--split", "val", "--setting", "single", "--episodes", "1", "--out", str(good),
                     "--no-progress", "--seek-budget", "6", "--follow-steps", "4"]) == 0
        self.paths["data_good"] = good
        faults: dict[str, Callable[[Path, Path], None]] = {
            "npz_truncated": lambda npz, meta: _truncate(npz),
            "npz_bitflip": lambda npz, meta: _flip(npz),
            "npz_empty": lambda npz, meta: npz.write_bytes(b""),
            "npz_is_json": lambda npz, meta: npz.write_text(json.dumps({"frames": [1, 2]})),
            "npz_strings": lambda npz, meta: _rewrite_npz(npz, poses=np.full((7, 3), "x")),
            "npz_huge_offset": lambda npz, meta: _rewrite_npz(npz, frame_offsets=np.array(
                [0] * 6 + [2 ** 62], np.int64)),
            "entry_truncated": lambda npz, meta: _truncate(meta),
            "entry_bitflip": lambda npz, meta: _flip(meta),
            "entry_wrong_types": lambda npz, meta: _edit_json(meta, instruction=5, samples="many"),
            "entry_nan": lambda npz, meta: _edit_json(meta, image_size=[float("nan"), float("nan")]),
            "entry_huge": lambda npz, meta: _edit_json(meta, image_size=[10 ** 9, 10 ** 9]),
            "entry_list": lambda npz, meta: meta.write_text("[1, 2, 3]"),
        }
        for name, fault in faults.items():
            d = self.root / f"data-{name}"
            shutil.copytree(good, d)
            npz = d / "episodes" / f"{EPISODE_ID}.npz"
            fault(npz, npz.with_suffix(".json"))
            self.paths[f"data_{name}"] = d
            self.paths[f"data_{name}_file"] = npz.with_suffix("")     # the episode's .npz / .json, either

    # -- checkpoint directories
    def _checkpoints(self) -> None:
        def config(**kw):
            return lambda d: _edit_json(d / "config.json", **kw)
        faults = {
            "weights_truncated": lambda d: _truncate(d / "model.safetensors"),
            "weights_bitflip": lambda d: _flip(d / "model.safetensors", 20),     # inside the JSON header
            "weights_are_json": lambda d: (d / "model.safetensors").write_text("{}"),
            "config_wrong_type": config(image_size="big"),
            "config_nan": config(dt=float("nan")),
            "config_huge": config(image_size=10 ** 9),
            "config_list": lambda d: (d / "config.json").write_text("[1, 2]"),
            "tokenizer_truncated": lambda d: _truncate(d / "tokenizer.json"),
        }
        for name, fault in faults.items():
            d = self.root / f"ckpt-{name}"
            shutil.copytree(CKPT, d, ignore=shutil.ignore_patterns("MODEL_CARD.md"))
            fault(d)
            self.paths[f"ckpt_{name}"] = d

    # -- rosbag2 directories
    def _bags(self) -> None:
        from mcap.reader import make_reader
        mcap = BAG / "episode_000.mcap"
        with open(mcap, "rb") as fh:
            chunk = make_reader(fh).get_summary().chunk_indexes[1]
        # The zstd frame's magic number at the start of chunk 2's data (after the chunk record's
        # opcode, length, times, size, CRC, compression string and records length: 53 bytes).
        # rosbags writes no chunk CRC (0), so only damage zstd itself notices is detectable;
        # a flip in the middle of the compressed data may decode to wrong bytes unnoticed.
        inside_chunk = chunk.chunk_start_offset + 53

        def bag(name, fault):
            d = self.root / f"bag-{name}"
            shutil.copytree(BAG, d)
            fault(d, d / mcap.name)
            self.paths[f"bag_{name}"] = d
        bag("truncated", lambda d, m: _truncate(m))
        bag("bitflip", lambda d, m: _flip(m, inside_chunk))
        bag("mcap_is_json", lambda d, m: m.write_text(json.dumps({"topics": []})))
        bag("mcap_empty", lambda d, m: m.write_bytes(b""))
        bag("metadata_empty", lambda d, m: (d / "metadata.yaml").write_bytes(b""))
        bag("metadata_is_json", lambda d, m: (d / "metadata.yaml").write_text("[1, 2]"))

    # -- episode spec files (draw_apartment --episode)
    def _episode_files(self) -> None:
        from uesf_sim_bridge.task import episodes
        spec = episodes.generate_episode("test", "single", 0).to_dict()
        text = json.dumps(spec)
        files = {
            "truncated": text[: len(text) // 2],
            "wrong_types": json.dumps({**spec, "scene_seed": "x"}),
            "nan": json.dumps({**spec, "robot_start": [float("nan"), 0.0, 0.0]}),
            "huge": json.dumps({**spec, "robot_start": [1e6, 1e6, 0.0]}),
            "list": "[1, 2]",
        }
        for name, body in files.items():
            p = self.root / f"episode-{name}.json"
            p.write_text(body)
            self.paths[f"episode_{name}"] = p
        p = self.root / "episode-bitflip.json"
        p.write_bytes(text.encode())
        _flip(p, len(text) // 3)
        self.paths["episode_bitflip"] = p
        p = self.root / "episode-is-a-bag.json"
        p.write_bytes((BAG / "episode_000.mcap").read_bytes()[:4096])
        self.paths["episode_bag"] = p
        (self.root / "episode-dir.json").mkdir()
        self.paths["episode_dir"] = self.root / "episode-dir.json"

    # -- bench --json X --resume: X.partial.jsonl
    def _bench_partials(self) -> None:
        run = {"policy": "expert", "split": "test", "setting": "single", "mode": "seek-follow", "start": 0,
               "safety": False, "limits": [3, 2]}
        head = json.dumps({"run": run}) + "\n"
        bodies = {"list": head.encode() + b"[1, 2]\n",
                  "nan": head.encode() + b'{"episode_id": "test-single-0000", "success": NaN}\n',
                  "binary": b"\xff\xfe\x00\n",
                  "other_run": json.dumps({"run": {**run, "policy": "random"}}).encode() + b"\n"}
        for name, body in bodies.items():
            target = self.root / f"bench-{name}.json"
            Path(str(target) + ".partial.jsonl").write_bytes(body)
            self.paths[f"partial_{name}"] = target

    # -- saved training states (--resume)
    def runs(self) -> None:
        from uesf_policy_node.training import perception, train
        good = self.root / "run-train-good"
        assert train.main(["--head", "single", "--data", self["data_good"], "--out", str(good), "--batch", "2",
                           "--steps", "2", "--stop-after", "1", "--val-batches", "1", "--no-progress",
                           "--threads", "1"]) == 0
        state = json.loads((good / "last" / "trainer_state.json").read_text())
        faults = {
            "state_truncated": lambda d: _truncate(d / "last" / "trainer_state.json"),
            "state_list": lambda d: (d / "last" / "trainer_state.json").write_text("[1, 2]"),
            "state_wrong_type": lambda d: (d / "last" / "trainer_state.json").write_text(
                json.dumps({**state, "state": {**state["state"], "step": "one"}})),
            "state_nan": lambda d: (d / "last" / "trainer_state.json").write_text(
                json.dumps({**state, "state": {**state["state"], "train_seconds": float("nan")}})),
            "optimizer_truncated": lambda d: _truncate(d / "last" / "optimizer.safetensors"),
            "rng_is_json": lambda d: (d / "last" / "rng.safetensors").write_text("{}"),
            "metrics_no_step": lambda d: (d / "metrics.csv").write_text("a,b\n1,2\n"),
        }
        for name, fault in faults.items():
            d = self.root / f"run-train-{name}"
            shutil.copytree(good, d)
            fault(d)
            self.paths[f"train_{name}"] = d
        pgood = self.root / "run-perception-good"
        assert perception.main(["--data", self["data_good"], "--out", str(pgood), "--steps", "1", "--batch",
                                "2", "--val-every", "1", "--no-progress", "--threads", "1"]) == 0
        pfaults = {
            "state_wrong_type": lambda d: _edit_json(d / "last" / "state.json", step=[1]),
            "state_nan": lambda d: _edit_json(d / "last" / "state.json", seconds=float("nan")),
            "heads_truncated": lambda d: _truncate(d / "last" / "perception_heads.safetensors"),
            "init_heads_bitflip": lambda d: _flip(d / "perception_heads.safetensors", 20),
        }
        for name, fault in pfaults.items():
            d = self.root / f"run-perception-{name}"
            shutil.copytree(pgood, d)
            fault(d)
            self.paths[f"perception_{name}"] = d


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    c = Corpus(tmp_path_factory.mktemp("bad_inputs"))
    c.runs()
    return c


# --------------------------------------------------------------------------- the cases
@dataclass(frozen=True)
class Case:
    tool: str                            # the module whose main() runs
    bad: str                             # what is bad, as in the docs table
    argv: Callable[[Corpus, Path], list]  # (corpus, a fresh tmp dir) -> arguments
    names: Callable[[Corpus], str]       # what the error line must name (the offending file, the flag)
    rc: int = 2
    subprocess: bool = False             # run as `python -m tool` (one per tool), else main(argv) here
    stdout_has: str = ""                 # exit-0 cases: what the report must say

    @property
    def id(self) -> str:
        return f"{self.tool.split('.')[-1]}-{self.bad}" + ("-subprocess" if self.subprocess else "")


def _c(name):
    return lambda c: c[name]


def _data(tool_argv, fault, subprocess=False, tool="uesf_policy_node.training.train"):
    return Case(tool, f"data {fault}", lambda c, t: tool_argv(c, t, c[f"data_{fault}"]),
                _c(f"data_{fault}_file") if fault not in ("missing", "file", "empty_dir") else _c(fault),
                subprocess=subprocess)


_TRAIN = ["--head", "single", "--batch", "2", "--steps", "1", "--val-batches", "1", "--no-progress", "--threads", "1"]
_PERC = ["--steps", "1", "--batch", "2", "--val-every", "1", "--no-progress", "--threads", "1"]
_BENCH = ["--policy", "expert", "--episodes", "1", "--seek-budget", "3", "--follow-steps", "2", "--no-progress"]


def _train(c, t, data):
    return ["--data", data, "--out", str(t / "out"), *_TRAIN]


def _perception(c, t, data):
    return ["--data", data, "--out", str(t / "out"), *_PERC]


def _feature_cache(c, t, data):
    return ["--checkpoint", str(CKPT), "--data", data, "--no-progress"]


def _analysis(c, t, data):
    return ["--checkpoint", str(CKPT), "--train", c["data_good"], "--val", data]


DATA_FAULTS = ("npz_truncated", "npz_bitflip", "npz_empty", "npz_is_json", "npz_strings", "npz_huge_offset",
               "entry_truncated", "entry_bitflip", "entry_wrong_types", "entry_nan", "entry_huge", "entry_list")

CASES: list[Case] = [
    # ---- bag_recover: exit 0 is a recovery (truncated, a damaged chunk skipped); 2 nothing to recover
    Case("uesf_bringup.bags.bag_recover", "mcap is JSON", lambda c, t: [c["bag_mcap_is_json"], "--out", str(t / "o")],
         _c("bag_mcap_is_json"), subprocess=True),
    Case("uesf_bringup.bags.bag_recover", "mcap empty", lambda c, t: [c["bag_mcap_empty"], "--out", str(t / "o")],
         _c("bag_mcap_empty")),
    Case("uesf_bringup.bags.bag_recover", "JSON file", lambda c, t: [c["file"], "--out", str(t / "o")], _c("file")),
    Case("uesf_bringup.bags.bag_recover", "missing", lambda c, t: [c["missing"], "--out", str(t / "o")], _c("missing")),
    Case("uesf_bringup.bags.bag_recover", "dir without mcap", lambda c, t: [c["empty_dir"], "--out", str(t / "o")],
         _c("empty_dir")),
    Case("uesf_bringup.bags.bag_recover", "truncated", lambda c, t: [c["bag_truncated"], "--out", str(t / "o")],
         _c("bag_truncated"), rc=0, stdout_has="truncated ("),
    Case("uesf_bringup.bags.bag_recover", "bit-flipped chunk", lambda c, t: [c["bag_bitflip"], "--out", str(t / "o")],
         _c("bag_bitflip"), rc=0, stdout_has="chunks damaged and skipped"),
    # ---- replay_check (bags, then a checkpoint)
    Case("uesf_bringup.bags.replay_check", "mcap is JSON", lambda c, t: [c["bag_mcap_is_json"]], _c("bag_mcap_is_json"),
         subprocess=True),
    *[Case("uesf_bringup.bags.replay_check", bad, (lambda k: lambda c, t: [c[k]])(key), _c(key)) for bad, key in (
        ("truncated", "bag_truncated"), ("bit-flipped chunk", "bag_bitflip"), ("mcap empty", "bag_mcap_empty"),
        ("metadata empty", "bag_metadata_empty"), ("metadata is JSON", "bag_metadata_is_json"),
        ("missing", "missing"), ("JSON file", "file"), ("empty dir", "empty_dir"))],
    *[Case("uesf_bringup.bags.replay_check", f"checkpoint {f}",
           (lambda k: lambda c, t: [str(BAG), "--checkpoint", c[k]])(f"ckpt_{f}"), _c(f"ckpt_{f}"))
      for f in ("config_nan", "weights_truncated")],
    # ---- replay (publishes over DDS; a bad bag is refused before rclpy starts, a damaged chunk mid-play)
    Case("uesf_bringup.bags.replay", "truncated", lambda c, t: [c["bag_truncated"]], _c("bag_truncated"),
         subprocess=True),
    Case("uesf_bringup.bags.replay", "bit-flipped chunk",
         lambda c, t: [c["bag_bitflip"], "--delay", "0", "--rate", "50"], _c("bag_bitflip"), subprocess=True),
    *[Case("uesf_bringup.bags.replay", bad, (lambda k: lambda c, t: ["replay", c[k]])(key), _c(key)) for bad, key in (
        ("metadata empty", "bag_metadata_empty"), ("mcap is JSON", "bag_mcap_is_json"), ("JSON file", "file"),
        ("missing", "missing"))],
    # ---- bench
    Case("uesf_sim_bridge.cli.bench", "instructions not UTF-8", lambda c, t: [*_BENCH, "--instructions", c["binary"]],
         _c("binary"), subprocess=True),
    *[Case("uesf_sim_bridge.cli.bench", f"instructions {bad}",
           (lambda k: lambda c, t: [*_BENCH, "--instructions", c[k]])(key), _c(key))
      for bad, key in (("empty", "empty"), ("missing", "missing"), ("a directory", "empty_dir"), ("JSON", "file"))],
    *[Case("uesf_sim_bridge.cli.bench", f"checkpoint {f}", (lambda k: lambda c, t: [*_BENCH[2:], "--policy", c[k]])(
        f"ckpt_{f}"), _c(f"ckpt_{f}")) for f in ("config_nan", "config_wrong_type", "config_huge", "config_list",
                                                 "weights_truncated")],
    Case("uesf_sim_bridge.cli.bench", "--json a directory", lambda c, t: [*_BENCH, "--json", c["empty_dir"]],
         _c("empty_dir")),
    Case("uesf_sim_bridge.cli.bench", "--json below a file", lambda c, t: [*_BENCH, "--json", c["file"] + "/x.json"],
         _c("file")),
    Case("uesf_sim_bridge.cli.bench", "--video a file", lambda c, t: [*_BENCH, "--video", c["file"]], _c("file")),
    *[Case("uesf_sim_bridge.cli.bench", f"--resume partial {bad}",
           (lambda k: lambda c, t: [*_BENCH, "--json", c[k], "--resume"])(f"partial_{bad}"),
           (lambda k: lambda c: c[k] + ".partial.jsonl")(f"partial_{bad}")) for bad in ("list", "nan", "binary",
                                                                                           "other_run")],
    # ---- gen_data
    Case("uesf_sim_bridge.cli.gen_data", "--out holds a bad entry",
         lambda c, t: ["--split", "val", "--setting", "single", "--episodes", "1", "--out", c["data_entry_wrong_types"],
                       "--no-progress"], _c("data_entry_wrong_types_file"), subprocess=True),
    *[Case("uesf_sim_bridge.cli.gen_data", f"--out {bad}", (lambda k: lambda c, t: [
        "--split", "val", "--setting", "single", "--episodes", "1", "--out", c[k], "--no-progress"])(key),
        _c(f"{key}_file" if key.startswith("data") else key)) for bad, key in (
        ("a file", "file"), ("entry truncated", "data_entry_truncated"), ("entry not UTF-8", "data_entry_bitflip"),
        ("entry a list", "data_entry_list"))],
    *[Case("uesf_sim_bridge.cli.gen_data", f"--reindex {bad}", (lambda k: lambda c, t: ["--reindex", c[k]])(key),
           _c(f"{key}_file" if key.startswith("data") else key)) for bad, key in (
        ("entry wrong types", "data_entry_wrong_types"), ("entry NaN", "data_entry_nan"), ("missing", "missing"))],
    # ---- make_episodes
    Case("uesf_sim_bridge.cli.make_episodes", "--out a directory", lambda c, t: ["--n", "1", "--out", c["empty_dir"]],
         _c("empty_dir"), subprocess=True),
    Case("uesf_sim_bridge.cli.make_episodes", "--out below a file",
         lambda c, t: ["--n", "1", "--out", c["file"] + "/x.jsonl"], _c("file")),
    # ---- draw_apartment --episode FILE
    Case("uesf_sim_bridge.cli.draw_apartment", "episode huge start",
         lambda c, t: ["--episode", c["episode_huge"], "--out", str(t / "a.png")],
         _c("episode_huge"), subprocess=True),
    *[Case("uesf_sim_bridge.cli.draw_apartment", f"episode {bad}",
           (lambda k: lambda c, t: ["--episode", c[k], "--out", str(t / "a.png")])(f"episode_{bad}"),
           _c(f"episode_{bad}")) for bad in ("truncated", "bitflip", "wrong_types", "nan", "list", "bag", "dir")],
    Case("uesf_sim_bridge.cli.draw_apartment", "--out a directory", lambda c, t: ["--out", c["empty_dir"]],
         _c("empty_dir")),
    # ---- train
    _data(_train, "npz_truncated", subprocess=True),
    *[_data(_train, f) for f in DATA_FAULTS[1:] if f not in ("npz_empty", "entry_truncated", "entry_list")],
    *[Case("uesf_policy_node.training.train", f"data {f}", (lambda k: lambda c, t: _train(c, t, c[k]))(f), _c(f))
      for f in ("missing", "file", "empty_dir")],
    *[Case("uesf_policy_node.training.train", f"--init {f}", (lambda k: lambda c, t: [
        *_train(c, t, c["data_good"]), "--init", c[k]])(f"ckpt_{f}"), _c(f"ckpt_{f}"))
      for f in ("weights_truncated", "config_nan", "config_huge")],
    *[Case("uesf_policy_node.training.train", f"--resume {f}", (lambda k: lambda c, t: [
        "--data", c["data_good"], "--out", c[k], "--head", "single", "--batch", "2", "--steps", "2",
        "--val-batches", "1", "--no-progress", "--threads", "1", "--resume"])(f"train_{f}"), _c(f"train_{f}"))
      for f in ("state_truncated", "state_list", "state_wrong_type", "state_nan",
                                                   "optimizer_truncated", "rng_is_json", "metrics_no_step")],
    # ---- perception
    _data(_perception, "npz_bitflip", subprocess=True, tool="uesf_policy_node.training.perception"),
    _data(_perception, "entry_wrong_types", tool="uesf_policy_node.training.perception"),
    Case("uesf_policy_node.training.perception", "--init checkpoint config wrong type", lambda c, t: [
        *_perception(c, t, c["data_good"]), "--init", c["ckpt_config_wrong_type"]], _c("ckpt_config_wrong_type")),
    Case("uesf_policy_node.training.perception", "--init heads bit-flipped", lambda c, t: [
        *_perception(c, t, c["data_good"]), "--init", c["perception_init_heads_bitflip"]],
        _c("perception_init_heads_bitflip")),
    *[Case("uesf_policy_node.training.perception", f"--resume {f}", (lambda k: lambda c, t: [
        "--data", c["data_good"], "--out", c[k], "--steps", "2", "--batch", "2", "--val-every", "1", "--no-progress",
        "--threads", "1", "--resume"])(f"perception_{f}"), _c(f"perception_{f}"))
      for f in ("state_wrong_type", "state_nan", "heads_truncated")],
    # ---- feature_cache
    Case("uesf_policy_node.training.feature_cache", "checkpoint config NaN", lambda c, t: [
        "--checkpoint", c["ckpt_config_nan"], "--data", c["data_good"], "--no-progress"], _c("ckpt_config_nan"),
        subprocess=True),
    *[Case("uesf_policy_node.training.feature_cache", f"checkpoint {f}", (lambda k: lambda c, t: [
        "--checkpoint", c[k], "--data", c["data_good"], "--no-progress"])(f"ckpt_{f}"), _c(f"ckpt_{f}"))
      for f in ("weights_are_json", "weights_bitflip", "config_list", "tokenizer_truncated")],
    *[_data(_feature_cache, f, tool="uesf_policy_node.training.feature_cache") for f in
      ("npz_truncated", "npz_strings", "entry_bitflip", "entry_wrong_types", "entry_huge")],
    # ---- analysis
    _data(_analysis, "entry_wrong_types", subprocess=True, tool="uesf_policy_node.training.analysis"),
    *[_data(_analysis, f, tool="uesf_policy_node.training.analysis")
      for f in ("npz_empty", "entry_nan", "npz_is_json")],
    Case("uesf_policy_node.training.analysis", "checkpoint config huge", lambda c, t: [
        "--checkpoint", c["ckpt_config_huge"], "--train", c["data_good"], "--val", c["data_good"]],
        _c("ckpt_config_huge")),
    Case("uesf_policy_node.training.analysis", "--json a directory", lambda c, t: [
        "--checkpoint", str(CKPT), "--train", c["data_good"], "--val", c["data_good"], "--json", c["empty_dir"]],
        _c("empty_dir")),
    # ---- memory_plan (numbers only)
    Case("uesf_policy_node.training.memory_plan", "--gpu-gb NaN", lambda c, t: ["--gpu-gb", "nan"],
         lambda c: "--gpu-gb", subprocess=True),
    Case("uesf_policy_node.training.memory_plan", "--gpu-gb huge (inf)", lambda c, t: ["--gpu-gb", "1e400"],
         lambda c: "--gpu-gb"),
    Case("uesf_policy_node.training.memory_plan", "--frames negative", lambda c, t: ["--frames", "-5"],
         lambda c: "--frames"),
    # ---- record, camera_clip (ROS nodes: real subprocesses only; they start rclpy first)
    Case("uesf_bringup.bags.record", "--out an existing file", lambda c, t: ["--out", c["file"]], _c("file"),
         subprocess=True),
    Case("uesf_bringup.camera_clip", "--rate NaN", lambda c, t: ["--rate", "nan", "--no-wait"], lambda c: "--rate",
         subprocess=True),
    Case("uesf_bringup.camera_clip", "--seconds huge (inf)", lambda c, t: ["--seconds", "1e400", "--no-wait"],
         lambda c: "--seconds", subprocess=True),
    # ---- sim: a run that cannot start is `sim: error: ...` and exit 1 (docs/bags.md)
    Case("uesf_bringup.sim", "--config-dir a file", lambda c, t: [
        "--config-dir", c["file"], "--episodes", "test-single-0000", "--log-dir", str(t / "logs")], _c("file"), rc=1,
        subprocess=True),
]


def _error_lines(stderr: str) -> list[str]:
    """Non-empty stderr lines less argparse's usage block (usage: ... and its indented lines)."""
    out, in_usage = [], False
    for line in stderr.splitlines():
        if not line.strip():
            continue
        if line.startswith("usage:"):
            in_usage = True
            continue
        if in_usage and line.startswith(" "):
            continue
        in_usage = False
        out.append(line)
    return out


def _run_in_process(case: Case, argv: list[str], capsys) -> tuple[int, str, str]:
    main = importlib.import_module(case.tool).main
    tb = ""
    try:
        rc = main(argv)
    except SystemExit as exc:           # argparse, _exit_bad_input: what the interpreter would do
        rc = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        if isinstance(exc.code, str):
            print(exc.code, file=sys.stderr)
    except BaseException:               # what would reach the user as a traceback
        tb = traceback.format_exc()
        rc = 1
    out, err = capsys.readouterr()
    return rc, out, err + tb


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_ends_with_one_line_and_its_exit_code(case, corpus, tmp_path, capsys):
    argv = [str(a) for a in case.argv(corpus, tmp_path)]
    if case.subprocess:
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        res = subprocess.run([sys.executable, "-m", case.tool, *argv], capture_output=True, text=True,
                             timeout=180, env=env, cwd=tmp_path)
        rc, out, err = res.returncode, res.stdout, res.stderr
    else:                               # (replay's main takes sys.argv-like lists: the cases give argv[0])
        rc, out, err = _run_in_process(case, argv, capsys)
    assert "Traceback" not in err + out, f"{case.id}: a traceback reached the user:\n{err[-3000:]}"
    assert rc == case.rc, f"{case.id}: exit code {rc}, documented {case.rc}\n{err[-2000:]}"
    lines = _error_lines(err)
    if case.rc == 0:
        assert case.stdout_has in out, (case.id, out[-1000:])
        return
    assert 1 <= len(lines) <= 2, f"{case.id}: not a short error:\n{err[-2000:]}"
    assert case.names(corpus) in " ".join(lines), f"{case.id}: the error does not name {case.names(corpus)}: {lines}"


def test_every_tool_runs_once_as_its_real_entry_point():
    """At least one case per tool goes through `python -m tool` (the rest reuse main(argv))."""
    tools = {c.tool for c in CASES}
    assert tools == {c.tool for c in CASES if c.subprocess}, sorted(tools - {c.tool for c in CASES if c.subprocess})
