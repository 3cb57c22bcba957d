"""The policy node's pure helpers (no DDS): image conversion, settings, and the demo clip scene."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from uesf_bringup.camera_clip import CorridorScene, parse_size
from uesf_policy_node.conversions import MAX_IMAGE_SIDE, BadImage, compressed_to_rgb, image_to_rgb, yaw_to_quaternion
from uesf_policy_node.ros.node import PolicyNodeConfig, StartupError

RNG = np.random.default_rng(0)
RGB = RNG.integers(0, 256, size=(5, 7, 3), dtype=np.uint8)      # (H, W, 3)


def raw(pixels: np.ndarray, pad: int = 0) -> tuple[int, int, int, bytes]:
    """(height, width, step, data) of a row-major image with `pad` bytes after each row."""
    h, w = pixels.shape[:2]
    rows = pixels.reshape(h, -1)
    rows = np.pad(rows, ((0, 0), (0, pad)), constant_values=77)
    return h, w, rows.shape[1], rows.tobytes()


@pytest.mark.parametrize("pad", [0, 3])
def test_each_encoding_becomes_the_same_rgb(pad):
    h, w, step, data = raw(RGB, pad)
    assert np.array_equal(image_to_rgb("rgb8", h, w, step, data), RGB)
    h, w, step, data = raw(np.ascontiguousarray(RGB[..., ::-1]), pad)
    assert np.array_equal(image_to_rgb("bgr8", h, w, step, data), RGB)
    rgba = np.dstack([RGB, np.full(RGB.shape[:2], 9, np.uint8)])
    h, w, step, data = raw(rgba, pad)
    assert np.array_equal(image_to_rgb("rgba8", h, w, step, data), RGB)
    gray = RGB[..., 0].copy()
    h, w, step, data = raw(gray, pad)
    out = image_to_rgb("mono8", h, w, step, data)
    assert out.shape == (5, 7, 3) and all(np.array_equal(out[..., c], gray) for c in range(3))


@pytest.mark.parametrize("args,reason", [
    (("yuv422", 5, 7, 14, bytes(70)), "unknown encoding"),
    (("rgb8", 0, 7, 21, b""), "zero-size"),
    (("rgb8", 5, 0, 0, b""), "zero-size"),
    (("rgb8", 5, 7, 21, bytes(104)), "data length"),
    (("rgb8", 5, 7, 21, bytes(106)), "data length"),
    (("rgb8", 5, 7, 20, bytes(100)), "step"),
    (("mono8", 1, MAX_IMAGE_SIDE + 1, MAX_IMAGE_SIDE + 1, b""), "exceeds"),
    (("rgb8", 4096, 8000, 24000, b""), "bytes exceeds"),                # 98 MB claimed
])
def test_bad_images_are_rejected_with_a_reason(args, reason):
    with pytest.raises(BadImage, match=reason):
        image_to_rgb(*args)


def test_compressed_round_trip_and_garbage():
    smooth = cv2.resize(RGB, (64, 48), interpolation=cv2.INTER_LINEAR)
    ok, png = cv2.imencode(".png", smooth[..., ::-1])
    assert ok
    assert np.array_equal(compressed_to_rgb(png.tobytes()), smooth)
    with pytest.raises(BadImage, match="not decoded"):
        compressed_to_rgb(b"\x89PNG not really")
    with pytest.raises(BadImage, match="empty"):
        compressed_to_rgb(b"")


_DECODE_PEAK = """
import resource, sys
from uesf_policy_node.conversions import BadImage, compressed_to_rgb
data = open(sys.argv[1], "rb").read()
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
try:
    compressed_to_rgb(data)
    print("decoded")
except BadImage as exc:
    print("dropped:", exc)
print((resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) // 1024)
"""


@pytest.mark.parametrize("kind,side", [("png", 16000), ("png", 6000), ("jpeg", 20000)])
def test_a_decompression_bomb_is_dropped_before_decoding(tmp_path, kind, side):
    """A ~30 KB PNG of 16000^2 px (1.4 GB decoded by cv2.imdecode) or a JPEG whose SOF claims
    20000^2 px: refused from the header in a fresh process whose peak memory grows < 50 MB.
    6000^2 (each side allowed, 36 M px) is over the pixel budget."""
    import subprocess
    import sys

    from helpers import jpeg_bomb, png_bomb
    f = tmp_path / f"bomb.{kind}"
    f.write_bytes(png_bomb(side) if kind == "png" else jpeg_bomb(side))
    res = subprocess.run([sys.executable, "-c", _DECODE_PEAK, str(f)], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    verdict, grew_mb = res.stdout.strip().splitlines()
    assert verdict.startswith("dropped:") and "not decoded" in verdict, verdict
    assert int(grew_mb) < 50, (verdict, grew_mb)
    # A real frame within the limits still decodes.
    ok, png = cv2.imencode(".png", np.zeros((480, 640, 3), np.uint8))
    assert compressed_to_rgb(png.tobytes()).shape == (480, 640, 3)


def test_yaw_to_quaternion():
    for yaw in (0.0, 0.5, -2.0, math.pi):
        x, y, z, w = yaw_to_quaternion(yaw)
        assert x == y == 0.0 and abs(z * z + w * w - 1) < 1e-12
        assert abs(math.atan2(2 * w * z, 1 - 2 * z * z) - math.atan2(math.sin(yaw), math.cos(yaw))) < 1e-9


def settings(**over) -> PolicyNodeConfig:
    base = dict(checkpoint="", device="cpu", control_rate_hz=10.0, window=32, image_timeout_s=0.5,
                max_linear=1.2, max_angular=2.0, stamped=False, frame_id="base_link", compressed=False)
    return PolicyNodeConfig(**{**base, **over})


def test_settings_reject_bad_combinations_with_a_fix():
    assert settings().period_s == pytest.approx(0.1)
    with pytest.raises(StartupError, match="raise image_timeout_s"):
        settings(image_timeout_s=0.05)
    with pytest.raises(StartupError, match="frame_id:=base_link"):
        settings(frame_id=" ")
    with pytest.raises(StartupError, match="device:=cpu"):
        settings(device="gpu")
    assert settings(device="cuda:1").device == "cuda:1"


def test_clip_scene_shows_a_person_after_a_third():
    scene = CorridorScene(320, 240, seconds=6.0)
    before, after = scene.render(1.0), scene.render(5.0)
    assert before.shape == (240, 320, 3) and before.dtype == np.uint8

    def red(img):  # pixels of the figure's top colour
        return int(np.sum((img[..., 0] > 180) & (img[..., 1] < 60) & (img[..., 2] < 60)))

    assert red(before) == 0 and red(after) > 0.005 * 320 * 240
    assert not np.array_equal(scene.render(0.0), scene.render(0.5))   # the floor moves
    assert parse_size("640x480") == (640, 480)
