"""Uploads of any format, mode and size become bounded RGB images; bad files fail with a message, never a crash."""

from __future__ import annotations

import io
import struct
import zlib

import numpy as np
import pytest
from PIL import Image

from spacetools.demo.images import UploadError, normalize_image


def _encode(image: Image.Image, fmt: str, **options) -> bytes:
    buffer = io.BytesIO()
    image.save(buffer, format=fmt, **options)
    return buffer.getvalue()


def _gradient(width: int, height: int) -> Image.Image:
    x = np.linspace(0, 255, width, dtype=np.float32)[None, :].repeat(height, 0)
    y = np.linspace(0, 255, height, dtype=np.float32)[:, None].repeat(width, 1)
    return Image.fromarray(np.stack([x, y, 255 - x], -1).astype(np.uint8))


@pytest.mark.parametrize("fmt, mode", [("PNG", "RGBA"), ("PNG", "LA"), ("PNG", "P"), ("PNG", "I;16"), ("PNG", "1"),
                                       ("JPEG", "CMYK"), ("JPEG", "L"), ("WEBP", "RGB"), ("GIF", "P"),
                                       ("BMP", "RGB"), ("TIFF", "RGB"), ("TIFF", "F")])
def test_every_format_and_mode_becomes_rgb(fmt, mode):
    source = _gradient(120, 80)
    if mode == "I;16":
        image = Image.fromarray(np.asarray(source.convert("L"), np.uint16) * 257)
    elif mode == "F":
        image = Image.fromarray(np.asarray(source.convert("L"), np.float32) / 255.0)
    else:
        image = source.convert(mode)
    result = normalize_image(_encode(image, fmt))
    assert result.mode == "RGB" and result.size == (120, 80)
    array = np.asarray(result)
    assert array.std() > 10  # the content survived (not a flat image)


def test_alpha_is_composited_on_white():
    image = Image.new("RGBA", (10, 10), (255, 0, 0, 0))
    image.putpixel((0, 0), (255, 0, 0, 255))
    result = np.asarray(normalize_image(_encode(image, "PNG")))
    assert tuple(result[0, 0]) == (255, 0, 0) and tuple(result[5, 5]) == (255, 255, 255)


def test_large_images_are_scaled_down_keeping_the_aspect_ratio():
    big = _encode(_gradient(4000, 1000), "JPEG", quality=80)
    result = normalize_image(big, max_side=768)
    assert result.size == (768, 192)
    small = normalize_image(_encode(_gradient(3, 2), "PNG"), max_side=768)
    assert small.size == (3, 2)  # never scaled up


def test_exif_orientation_is_applied():
    image = _gradient(60, 20)
    exif = Image.Exif()
    exif[0x0112] = 6  # rotate 90 degrees clockwise for display
    result = normalize_image(_encode(image, "JPEG", exif=exif.tobytes()))
    assert result.size == (20, 60)


def test_animated_gif_keeps_its_first_frame():
    frames = [Image.new("RGB", (16, 16), colour) for colour in ((255, 0, 0), (0, 0, 255))]
    data = _encode(frames[0], "GIF", save_all=True, append_images=frames[1:], duration=50, loop=0)
    result = np.asarray(normalize_image(data))
    assert result[8, 8, 0] > 200 and result[8, 8, 2] < 50


def _png_claiming(width: int, height: int) -> bytes:
    """A valid 1x1 PNG whose header claims ``width`` x ``height`` (a decompression bomb's signature)."""
    data = bytearray(_encode(Image.new("L", (1, 1)), "PNG"))
    start = data.index(b"IHDR")
    header = struct.pack(">II", width, height) + bytes(data[start + 12:start + 17])
    data[start + 4:start + 17] = header
    data[start + 17:start + 21] = struct.pack(">I", zlib.crc32(b"IHDR" + header) & 0xFFFFFFFF)
    return bytes(data)


@pytest.mark.parametrize("data, message", [
    (b"", "empty"),
    (b"GIF89a-but-not-really", "not an image"),
    (b"\x00" * 2048, "not an image"),
    (_png_claiming(30000, 30000), "too large"),
])
def test_bad_uploads_fail_with_a_message(data, message):
    with pytest.raises(UploadError, match=message):
        normalize_image(data)


def test_truncated_and_oversized_files_fail_with_a_message():
    jpeg = _encode(_gradient(200, 200), "JPEG")
    with pytest.raises(UploadError, match="could not be decoded"):
        normalize_image(jpeg[: len(jpeg) // 3])
    with pytest.raises(UploadError, match="at most 0 MiB"):
        normalize_image(jpeg, max_bytes=100)
    assert Image.MAX_IMAGE_PIXELS == 89478485  # the process-wide guard is restored afterwards
