"""Lossless 8-bit grey PNG of the dataset's images: encode, decode, check a file without decoding it."""

from __future__ import annotations

import os
import struct
import zlib
from typing import List, Optional, Tuple

import numpy as np

from usv_docking.dataset.schema import DatasetError

__all__ = [
    "DEFAULT_PNG_LEVEL",
    "encode_png",
    "decode_png",
    "read_png",
    "check_png_file",
    "verify_png_file",
]

#: zlib level of the logger's PNGs: 1 costs ~9 ms per 848x800 image and is within 3 % of level 6's size.
DEFAULT_PNG_LEVEL = 1

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _png_chunk(tag: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + tag + body + struct.pack(">I", zlib.crc32(tag + body) & 0xFFFFFFFF)


def encode_png(image: np.ndarray, level: int = DEFAULT_PNG_LEVEL) -> bytes:
    """Lossless 8-bit grey PNG of a 2-D uint8 array.

    Each row gets the None, Sub or Up filter, whichever has the smallest sum of
    absolute residuals (libpng's heuristic without Average/Paeth, vectorised).
    Deterministic: the same image and level give the same bytes everywhere.
    """
    img = np.ascontiguousarray(image)
    if img.ndim != 2 or img.dtype != np.uint8:
        raise DatasetError("encode_png needs a 2-D uint8 image, got %s %s" % (img.dtype, img.shape))
    h, w = img.shape
    if h == 0 or w == 0:
        raise DatasetError("cannot encode an empty image")
    sub = np.empty_like(img)
    sub[:, 0] = img[:, 0]
    np.subtract(img[:, 1:], img[:, :-1], out=sub[:, 1:])  # uint8 arithmetic wraps mod 256, as PNG wants
    up = np.empty_like(img)
    up[0] = img[0]
    np.subtract(img[1:], img[:-1], out=up[1:])
    scores = np.stack([np.abs(a.view(np.int8).astype(np.int32)).sum(axis=1) for a in (img, sub, up)])
    ftype = np.argmin(scores, axis=0).astype(np.uint8)
    rows = np.empty((h, w + 1), dtype=np.uint8)
    rows[:, 0] = ftype
    sel = ftype[:, None]
    rows[:, 1:] = np.where(sel == 0, img, np.where(sel == 1, sub, up))
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    return b"".join(
        (
            _PNG_SIGNATURE,
            _png_chunk(b"IHDR", ihdr),
            _png_chunk(b"IDAT", zlib.compress(rows.tobytes(), level)),
            _png_chunk(b"IEND", b""),
        )
    )


def _unfilter_slow(ftype: int, line: np.ndarray, prev: np.ndarray) -> np.ndarray:
    # Average and Paeth depend on the reconstructed left neighbour: a per-pixel loop.
    # Our writer never emits them; this is for PNGs written by other tools.
    out = [0] * len(line)
    for x in range(len(line)):
        a = out[x - 1] if x > 0 else 0
        b = int(prev[x])
        if ftype == 3:
            pred = (a + b) // 2
        else:
            c = int(prev[x - 1]) if x > 0 else 0
            p = a + b - c
            pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
            pred = a if (pa <= pb and pa <= pc) else (b if pb <= pc else c)
        out[x] = (int(line[x]) + pred) & 0xFF
    return np.array(out, dtype=np.uint8)


def decode_png(data: bytes) -> np.ndarray:
    """Decode an 8-bit grey, non-interlaced PNG into a (height, width) uint8 array.

    Checks every chunk's CRC, so a truncated or corrupted file raises
    :class:`DatasetError`; so does any other PNG flavour (colour, 16-bit).
    """
    if not data.startswith(_PNG_SIGNATURE):
        raise DatasetError("not a PNG file")
    pos, n = len(_PNG_SIGNATURE), len(data)
    ihdr: Optional[Tuple[int, ...]] = None
    idat: List[bytes] = []
    while True:
        if pos + 12 > n:
            raise DatasetError("truncated PNG (no IEND chunk)")
        length, tag = struct.unpack(">I4s", data[pos : pos + 8])
        end = pos + 8 + length
        if end + 4 > n:
            raise DatasetError("truncated PNG (chunk %r)" % tag)
        body = data[pos + 8 : end]
        (crc,) = struct.unpack(">I", data[end : end + 4])
        if zlib.crc32(tag + body) & 0xFFFFFFFF != crc:
            raise DatasetError("PNG chunk %r has a bad CRC" % tag)
        pos = end + 4
        if tag == b"IHDR":
            ihdr = struct.unpack(">IIBBBBB", body)
        elif tag == b"IDAT":
            idat.append(body)
        elif tag == b"IEND":
            break
    if ihdr is None:
        raise DatasetError("PNG has no IHDR chunk")
    w, h, depth, ctype, _comp, _filt, interlace = ihdr
    if depth != 8 or ctype != 0 or interlace != 0:
        raise DatasetError(
            "unsupported PNG: bit depth %d, colour type %d, interlace %d (want 8, 0, 0)" % (depth, ctype, interlace)
        )
    try:
        raw = zlib.decompress(b"".join(idat))
    except zlib.error as e:
        raise DatasetError("PNG data does not decompress: %s" % e) from e
    if len(raw) != h * (w + 1):
        raise DatasetError("PNG data has %d bytes, expected %d" % (len(raw), h * (w + 1)))
    rows = np.frombuffer(raw, dtype=np.uint8).reshape(h, w + 1)
    out = np.empty((h, w), dtype=np.uint8)
    prev = np.zeros(w, dtype=np.uint8)
    for r in range(h):
        ftype, line = int(rows[r, 0]), rows[r, 1:]
        if ftype == 0:
            out[r] = line
        elif ftype == 1:
            out[r] = np.cumsum(line, dtype=np.uint8)  # wraps mod 256
        elif ftype == 2:
            np.add(line, prev, out=out[r])
        elif ftype in (3, 4):
            out[r] = _unfilter_slow(ftype, line, prev)
        else:
            raise DatasetError("PNG row %d has unknown filter type %d" % (r, ftype))
        prev = out[r]
    return out


def read_png(path: str) -> np.ndarray:
    """:func:`decode_png` of a file."""
    with open(path, "rb") as f:
        return decode_png(f.read())


_IEND_CHUNK = _png_chunk(b"IEND", b"")
#: How far from the end of a PNG its IEND chunk may sit (other tools may append a few bytes).
_IEND_SEARCH = 1024


def check_png_file(path: str, width: Optional[int] = None, height: Optional[int] = None) -> Optional[str]:
    """Why the PNG at ``path`` is unusable without decoding it, or None if it looks whole.

    Reads only its first 33 and last ~1 KiB bytes: not empty, the PNG
    signature, an IHDR chunk first with a good CRC saying 8-bit grey,
    non-interlaced and (when given) ``width`` x ``height`` [px], and an IEND
    chunk at the end (a file cut short has none). Catches a zero-byte,
    truncated or wrong-size image in microseconds; a corrupted middle needs
    :func:`verify_png_file`.
    """
    try:
        with open(path, "rb") as f:
            head = f.read(33)
            size = f.seek(0, os.SEEK_END)
            f.seek(max(len(head), size - _IEND_SEARCH))
            tail = f.read()
    except OSError as e:
        return "cannot read: %s" % (e.strerror or e)
    if size == 0:
        return "empty file"
    if not head.startswith(_PNG_SIGNATURE):
        return "not a PNG file"
    if len(head) < 33 or head[8:16] != struct.pack(">I", 13) + b"IHDR":
        return "truncated PNG (no IHDR chunk)"
    (crc,) = struct.unpack(">I", head[29:33])
    if zlib.crc32(head[12:29]) & 0xFFFFFFFF != crc:
        return "PNG chunk b'IHDR' has a bad CRC"
    w, h, depth, ctype, _comp, _filt, interlace = struct.unpack(">IIBBBBB", head[16:29])
    if depth != 8 or ctype != 0 or interlace != 0:
        return "unsupported PNG: bit depth %d, colour type %d, interlace %d (want 8, 0, 0)" % (depth, ctype, interlace)
    if width is not None and height is not None and (w, h) != (width, height):
        return "is %dx%d, meta.yaml says %dx%d" % (w, h, width, height)
    if _IEND_CHUNK not in tail:
        return "truncated PNG (no IEND chunk)"
    return None


def verify_png_file(path: str, width: Optional[int] = None, height: Optional[int] = None) -> Optional[str]:
    """:func:`check_png_file`, then decode it all (every chunk's CRC, the pixel data): why it is bad, or None.

    About 10-15 ms per 848x800 image with :func:`decode_png`; OpenCV's
    ``imdecode`` measured about as fast (11 against 14 ms on a busy host),
    not worth a dependency the boat's Python lacks.
    """
    why = check_png_file(path, width, height)
    if why is not None:
        return why
    try:
        img = read_png(path)
    except OSError as e:
        return "cannot read: %s" % (e.strerror or e)
    except DatasetError as e:
        return str(e)
    if width is not None and height is not None and img.shape != (height, width):
        return "is %dx%d, meta.yaml says %dx%d" % (img.shape[1], img.shape[0], width, height)
    return None

