"""Helpers the test modules share (plain functions and classes; the fixtures are in conftest.py).

tests/ is on sys.path (pytest.ini `pythonpath`), so every test module, in unit/ or
integration/, imports these as `from helpers import ...`.
"""
from __future__ import annotations

import os
from pathlib import Path

from uesf_sim_bridge.ros.procs import ChildProcess
from uesf_sim_bridge.world.layout import Apartment, FloorStyle, Room, Wall

REPO = Path(__file__).resolve().parents[1]

# Keys every `bench --json` summary has (unit/sim_bridge/test_bench.py, integration/test_ros2_run_tools.py).
BENCH_JSON_KEYS = {"tsr", "cr", "fr", "spl", "episodes", "seek_collisions", "tsr_ci95", "per_episode",
                   "episode_ids", "checkpoint", "policy"}

# --------------------------------------------------------------------------- child processes
def default_sigint() -> None:
    """preexec_fn for children a test stops with SIGINT: a run started as a background job of a
    non-interactive shell inherits SIGINT ignored (POSIX), and so would every child."""
    import signal
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class Proc(ChildProcess):
    """procs.ChildProcess (the project's one child-process helper) with its combined output
    in `log` and `env` over this process's environment: stop() sends SIGINT, then SIGKILL after
    15 s, and a child of a run that ignores SIGINT (a background job) gets it at its default."""

    def __init__(self, args: list[str], log: Path, env: dict | None = None):
        super().__init__(args, log, env={**os.environ, **(env or {})})


# --------------------------------------------------------------------------- decompression bombs
def png_bomb(side: int = 16000) -> bytes:
    """A valid 1-bit PNG of side x side black pixels: ~30 KB that decode to side^2 * 3 bytes
    of BGR (768 MB at 16000) in cv2.imdecode(IMREAD_COLOR)."""
    import struct
    import zlib

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))
    z = zlib.compressobj(9)
    row = b"\x00" + bytes((side + 7) // 8)          # filter 0, then the packed bits
    idat = b"".join(z.compress(row) for _ in range(side)) + z.flush()
    ihdr = struct.pack(">IIBBBBB", side, side, 1, 0, 0, 0, 0)   # 1 bit, greyscale
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def jpeg_bomb(side: int = 20000) -> bytes:
    """A 16x16 JPEG whose frame header (SOF0) claims side x side: libjpeg allocates for that."""
    import cv2
    import numpy as np
    ok, buf = cv2.imencode(".jpg", np.zeros((16, 16, 3), np.uint8))
    data = bytearray(buf.tobytes())
    sof = data.index(b"\xff\xc0")
    data[sof + 5:sof + 9] = side.to_bytes(2, "big") + side.to_bytes(2, "big")
    return bytes(data)


# --------------------------------------------------------------------------- worlds and data
WALL_T = 0.1    # m: box_room's wall thickness


def box_room(furniture=()) -> Apartment:
    """One 10 m x 8 m room (wall centre lines at x = 0, 10 and y = 0, 8), walls WALL_T thick."""
    t = WALL_T
    floor = FloorStyle("flat", (0.5, 0.5, 0.5), (0.5, 0.5, 0.5), 1.0)
    walls = [Wall((-t / 2, -t / 2, 10 + t / 2, t / 2)), Wall((-t / 2, 8 - t / 2, 10 + t / 2, 8 + t / 2)),
             Wall((-t / 2, -t / 2, t / 2, 8 + t / 2)), Wall((10 - t / 2, -t / 2, 10 + t / 2, 8 + t / 2))]
    return Apartment(0, [Room("living room", (0, 0, 10, 8), floor, 0)], walls, [], list(furniture),
                     (0.9, 0.9, 0.9), hub=0)


_EXPERT_EPISODE: Path | None = None   # the one generated per test process (make_expert_episode)


def make_expert_episode(tmp_path_factory, name: str):
    """One short real expert episode (MuJoCo) in a fresh gen_data directory: the training
    tests' data.  Generated once per test process (deterministic: the same episode every
    time) and copied for each caller, so nothing one module writes beside it reaches another."""
    import shutil

    from uesf_sim_bridge.cli.gen_data import main
    global _EXPERT_EPISODE
    if _EXPERT_EPISODE is None:
        source = tmp_path_factory.mktemp("expert_episode") / "data"
        assert main(["--split", "train", "--setting", "single", "--episodes", "1", "--out", str(source),
                     "--no-progress", "--seek-budget", "70", "--follow-steps", "15"]) == 0
        _EXPERT_EPISODE = source
    out = tmp_path_factory.mktemp(name) / "data"
    shutil.copytree(_EXPERT_EPISODE, out)
    return out


def load_benchmark(name: str):
    """benchmarks/NAME.py as a module (the benchmarks are scripts, not a package)."""
    import importlib.util
    path = Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
