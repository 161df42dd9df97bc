"""Uploaded images made safe for the tools: any format Pillow reads, any size, any mode, to a bounded RGB image.

Decoding happens once, here, with Pillow's decompression-bomb guard on and the byte size capped; the EXIF
orientation is applied (phone photos), alpha is composited on white, 16-bit and palette images are converted,
animated files keep their first frame, and the longer side is scaled down to ``max_side``. Every failure is an
:class:`UploadError` whose message says what was wrong, for the page to show.
"""

from __future__ import annotations

import io
import logging
import warnings
from typing import Any

__all__ = ["DEFAULT_MAX_BYTES", "DEFAULT_MAX_SIDE", "UploadError", "normalize_image", "to_png_bytes"]

logger = logging.getLogger(__name__)

#: Longest image side after normalisation (the tools and policies work at a few hundred pixels).
DEFAULT_MAX_SIDE = 768
#: Largest upload accepted, in bytes.
DEFAULT_MAX_BYTES = 25 * 1024 * 1024
#: Largest decoded image accepted, in pixels (Pillow's bomb guard raises above twice its own limit).
MAX_DECODED_PIXELS = 80_000_000


class UploadError(ValueError):
    """An upload that cannot be turned into an image; the message is meant for the user."""


def _to_rgb(image: Any) -> Any:
    """``image`` as 8-bit RGB: alpha over white, 16-bit / float greyscale rescaled, CMYK / palette converted."""
    from PIL import Image

    if image.mode in ("RGBA", "LA", "PA") or (image.mode == "P" and "transparency" in image.info):
        rgba = image.convert("RGBA")
        background = Image.new("RGB", rgba.size, (255, 255, 255))
        background.paste(rgba, mask=rgba.getchannel("A"))
        return background
    if image.mode in ("I;16", "I;16B", "I;16L", "I", "F"):
        import numpy as np

        array = np.asarray(image, dtype=np.float64)
        low, high = float(np.nanmin(array)), float(np.nanmax(array))
        scaled = np.zeros_like(array) if high <= low else (array - low) / (high - low) * 255.0
        return Image.fromarray(np.nan_to_num(scaled).astype(np.uint8)).convert("RGB")
    return image.convert("RGB") if image.mode != "RGB" else image


def normalize_image(data: bytes, max_side: int = DEFAULT_MAX_SIDE, max_bytes: int = DEFAULT_MAX_BYTES) -> Any:
    """Decode ``data`` (PNG, JPEG, WebP, GIF, BMP, TIFF, ...) to an RGB PIL image whose longer side is <= ``max_side``.

    >>> from PIL import Image
    >>> buffer = io.BytesIO(); Image.new("RGBA", (2000, 500), (255, 0, 0, 128)).save(buffer, "PNG")
    >>> image = normalize_image(buffer.getvalue(), max_side=400)
    >>> image.mode, image.size
    ('RGB', (400, 100))
    >>> normalize_image(b"not an image")
    Traceback (most recent call last):
    ...
    spacetools.demo.images.UploadError: the file is not an image Pillow can read (12 bytes)
    """
    from PIL import Image, ImageOps

    if not data:
        raise UploadError("the upload is empty")
    if len(data) > max_bytes:
        raise UploadError(f"the upload is {len(data) / 2**20:.1f} MiB; at most {max_bytes / 2**20:.0f} MiB")
    previous = Image.MAX_IMAGE_PIXELS
    Image.MAX_IMAGE_PIXELS = MAX_DECODED_PIXELS // 2  # Pillow raises above twice this, warns above it
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            image = Image.open(io.BytesIO(data))
            image.seek(0)  # first frame of an animation
            image.load()
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as error:
        raise UploadError(f"the image is too large to decode safely ({error})") from None
    except Image.UnidentifiedImageError:
        raise UploadError(f"the file is not an image Pillow can read ({len(data)} bytes)") from None
    except Exception as error:  # noqa: BLE001 (Pillow raises many types for truncated or corrupt files)
        raise UploadError(f"the image could not be decoded: {type(error).__name__}: {error}") from None
    finally:
        Image.MAX_IMAGE_PIXELS = previous
    try:
        image = ImageOps.exif_transpose(image)
    except Exception as error:  # noqa: BLE001 (a broken EXIF block leaves the image as it is)
        logger.debug("EXIF orientation ignored: %s", error)
    image = _to_rgb(image)
    if min(image.size) < 1:
        raise UploadError(f"the image has no pixels ({image.size[0]}x{image.size[1]})")
    scale = max_side / max(image.size)
    if scale < 1:
        size = (max(1, round(image.size[0] * scale)), max(1, round(image.size[1] * scale)))
        image = image.resize(size, Image.Resampling.LANCZOS)
    return image


def to_png_bytes(image: Any) -> bytes:
    """The PNG encoding of a PIL image (what the demo stores and serves)."""
    buffer = io.BytesIO()
    image.save(buffer, format="PNG")
    return buffer.getvalue()
