"""PNG files of the pictures (stdlib zlib, no PIL) and Blender's pixel order."""
from __future__ import annotations

import struct
import zlib

import numpy as np


def write_png(path, rgba) -> None:
    """Write an (H, W, 4) or (H, W, 3) uint8 array (rows top to bottom) as a
    PNG with zlib and struct only."""
    img = np.ascontiguousarray(rgba, dtype=np.uint8)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise ValueError(f"expected (H, W, 3|4) uint8 image, got {img.shape}")
    h, w, ch = img.shape
    raw = np.zeros((h, w * ch + 1), dtype=np.uint8)   # filter byte 0 per row
    raw[:, 1:] = img.reshape(h, w * ch)

    def chunk(tag, data):
        return (struct.pack(">I", len(data)) + tag + data
                + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF))

    header = struct.pack(">IIBBBBB", w, h, 8, 6 if ch == 4 else 2, 0, 0, 0)
    data = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header)
            + chunk(b"IDAT", zlib.compress(raw.tobytes(), 6)) + chunk(b"IEND", b""))
    with open(path, "wb") as fh:
        fh.write(data)


def read_png(path) -> np.ndarray:
    """Read back a PNG written by ``write_png`` (8-bit RGB/RGBA, filter 0
    rows only); for tests and tools."""
    with open(path, "rb") as fh:
        data = fh.read()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError(f"{path}: not a PNG")
    pos, idat, header = 8, b"", None
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos:pos + 4])
        tag = data[pos + 4:pos + 8]
        body = data[pos + 8:pos + 8 + length]
        if tag == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif tag == b"IDAT":
            idat += body
        pos += 12 + length
    w, h, depth, colour_type = header[:4]
    ch = {6: 4, 2: 3}[colour_type]
    raw = np.frombuffer(zlib.decompress(idat), dtype=np.uint8).reshape(h, w * ch + 1)
    if np.any(raw[:, 0] != 0):
        raise ValueError(f"{path}: only unfiltered rows are supported")
    return raw[:, 1:].reshape(h, w, ch).copy()


def to_blender_pixels(rgba) -> np.ndarray:
    """Flat float32 array for ``bpy.types.Image.pixels.foreach_set``: Blender
    stores rows bottom to top, so the image is flipped vertically."""
    img = np.asarray(rgba)
    if img.dtype == np.uint8:
        img = img.astype(np.float32) / np.float32(255.0)
    return np.ascontiguousarray(img[::-1], dtype=np.float32).reshape(-1)
