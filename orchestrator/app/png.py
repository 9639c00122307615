"""PNG files from rendered pixels, written faster than the plotting library writes them.

matplotlib hands its pixels to Pillow, whose PNG encoder chooses one of PNG's five filters for
every row by trying all five (there is no option to choose): that choice was a fifth of the
instructions of drawing `hopper run`'s four figures (valgrind), about a tenth of their time.
`encode` filters every row with Up (each byte less the byte above it: a plot's rows are mostly
like the row above), a single vectorised subtraction. The file has the same pixels, alpha
included, and is about as large (benchmarks in the README)."""
from __future__ import annotations

import struct
import zlib

import numpy as np

SIGNATURE = b"\x89PNG\r\n\x1a\n"
UP = 2
"""PNG filter type 2: each byte is sent as its difference from the byte above it (mod 256)."""


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def encode(rgba, dpi: float | None = None, text: dict | None = None, level: int = 1) -> bytes:
    """The PNG file (8-bit RGBA) of an (height, width, 4) uint8 image. `dpi`: the resolution
    it records (a pHYs chunk, in pixels per metre as PNG has it); `text`: tEXt chunks (Latin-1
    keys and values); `level`: zlib's compression level."""
    rgba = np.asarray(rgba)
    if rgba.dtype != np.uint8 or rgba.ndim != 3 or rgba.shape[2] != 4 or 0 in rgba.shape:
        raise ValueError("png.encode: an image of shape (height, width, 4) and dtype uint8 expected, "
                         "not %s of %s" % (rgba.shape, rgba.dtype))
    height, width, _ = rgba.shape
    pixels = np.ascontiguousarray(rgba).reshape(height, 4 * width)
    rows = np.empty((height, 1 + 4 * width), np.uint8)   # each row: its filter type, then its bytes
    rows[:, 0] = UP
    rows[0, 1:] = pixels[0]   # above the first row, PNG counts zeros
    np.subtract(pixels[1:], pixels[:-1], out=rows[1:, 1:])
    parts = [SIGNATURE, _chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 6, 0, 0, 0))]
    if dpi:
        per_metre = int(round(dpi / 0.0254))
        parts.append(_chunk(b"pHYs", struct.pack(">IIB", per_metre, per_metre, 1)))
    for key, value in (text or {}).items():
        parts.append(_chunk(b"tEXt", key.encode("latin-1") + b"\0" + value.encode("latin-1")))
    parts.append(_chunk(b"IDAT", zlib.compress(rows, level)))
    parts.append(_chunk(b"IEND", b""))
    return b"".join(parts)
