"""The policy node's message-field conversions, as plain numpy (no rclpy, no message types).

- ``image_to_rgb``: sensor_msgs/Image fields -> (H, W, 3) uint8 RGB, the one
  raw-image conversion; the node feeds its camera messages through it and
  ``uesf_bringup.bags.replay_check`` its recorded frames, so a replayed frame reaches
  the runtime exactly as a live one did;
- ``compressed_size`` / ``compressed_to_rgb``: sensor_msgs/CompressedImage data
  -> RGB, with the size read from the header before anything is decoded;
- ``yaw_to_quaternion``: a planar heading -> (x, y, z, w), from which the node's
  waypoint poses and the bridge's Quaternion messages are built.
"""
from __future__ import annotations

import math

import numpy as np

# Images.  Channels per accepted raw encoding (ros-interfaces.md).
ENCODING_CHANNELS = {"rgb8": 3, "bgr8": 3, "mono8": 1, "rgba8": 4}
MAX_IMAGE_SIDE = 8192                       # px; a larger side is certainly a corrupt header
MAX_IMAGE_BYTES = 64 * 1024 * 1024          # 64 MiB; bounds what one frame may cost us
# Pixels a compressed frame may decode to (RGB at MAX_IMAGE_BYTES): checked in its
# header before decoding, so a small PNG/JPEG claiming a huge size is never expanded.
MAX_IMAGE_PIXELS = MAX_IMAGE_BYTES // 3


class BadImage(ValueError):
    """A camera message that cannot be used; the reason says what is wrong."""


def image_to_rgb(encoding: str, height: int, width: int, step: int, data) -> np.ndarray:
    """sensor_msgs/Image fields -> (H, W, 3) uint8 RGB view (may be non-contiguous).

    Raises BadImage for an unknown encoding, a zero or huge size, or a data
    length that does not match ``step * height``.
    """
    channels = ENCODING_CHANNELS.get(encoding)
    if channels is None:
        raise BadImage(f"unknown encoding '{encoding}' (accepted: {', '.join(ENCODING_CHANNELS)})")
    if height <= 0 or width <= 0:
        raise BadImage(f"zero-size image {width}x{height}")
    if height > MAX_IMAGE_SIDE or width > MAX_IMAGE_SIDE:
        raise BadImage(f"image {width}x{height} exceeds {MAX_IMAGE_SIDE} px per side")
    if step < width * channels:
        raise BadImage(f"step {step} < width*channels = {width * channels} for {encoding}")
    if step * height > MAX_IMAGE_BYTES:
        raise BadImage(f"image of {step * height} bytes exceeds {MAX_IMAGE_BYTES} bytes")
    if len(data) != step * height:
        raise BadImage(f"data length {len(data)} != step*height = {step}*{height} = {step * height}")
    rows = np.frombuffer(data, dtype=np.uint8).reshape(height, step)      # (H, step)
    pixels = rows[:, :width * channels].reshape(height, width, channels)  # (H, W, C)
    if encoding == "rgb8":
        return pixels
    if encoding == "bgr8":
        return pixels[..., ::-1]
    if encoding == "rgba8":
        return pixels[..., :3]
    return np.repeat(pixels, 3, axis=2)                                    # mono8 -> (H, W, 3)


def compressed_size(data) -> tuple[int, int, str]:
    """(width, height, format) from a compressed image's header (PNG IHDR, JPEG SOF, ...),
    read by Pillow without decoding any pixel; BadImage if no known format parses."""
    import io

    from PIL import Image as PILImage
    from PIL import UnidentifiedImageError

    try:
        with PILImage.open(io.BytesIO(bytes(data))) as im:   # lazy: the header only
            width, height = im.size
            return int(width), int(height), str(im.format)
    except PILImage.DecompressionBombError:      # header claims > 2 * Pillow's MAX_IMAGE_PIXELS
        raise BadImage(f"compressed image header claims over {2 * PILImage.MAX_IMAGE_PIXELS} px "
                       "(a decompression bomb); not decoded") from None
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError, EOFError) as exc:
        raise BadImage(f"compressed image header not readable ({type(exc).__name__}); "
                       "not decoded") from None


def compressed_to_rgb(data) -> np.ndarray:
    """sensor_msgs/CompressedImage data (JPEG, PNG, ...) -> (H, W, 3) uint8 RGB.

    The size in the header is checked before decoding: the decoder's output
    is then bounded by MAX_IMAGE_PIXELS whatever the compressed size.
    """
    import cv2  # only the compressed mode needs OpenCV

    if len(data) == 0:
        raise BadImage("empty compressed image")
    if len(data) > MAX_IMAGE_BYTES:
        raise BadImage(f"compressed image of {len(data)} bytes exceeds {MAX_IMAGE_BYTES} bytes")
    w, h, fmt = compressed_size(data)
    if w <= 0 or h <= 0:
        raise BadImage(f"zero-size {fmt} image {w}x{h}")
    if h > MAX_IMAGE_SIDE or w > MAX_IMAGE_SIDE or w * h > MAX_IMAGE_PIXELS:
        raise BadImage(f"{fmt} header says {w}x{h} px: over {MAX_IMAGE_SIDE} px per side or "
                       f"{MAX_IMAGE_PIXELS} px; not decoded")
    bgr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)  # (H, W, 3) BGR
    if bgr is None or bgr.size == 0:
        raise BadImage("compressed image could not be decoded (cv2.imdecode failed)")
    h, w = bgr.shape[:2]
    if h > MAX_IMAGE_SIDE or w > MAX_IMAGE_SIDE:
        raise BadImage(f"image {w}x{h} exceeds {MAX_IMAGE_SIDE} px per side")
    return bgr[..., ::-1]


def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """Planar heading -> (x, y, z, w) quaternion about +z."""
    return 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)
