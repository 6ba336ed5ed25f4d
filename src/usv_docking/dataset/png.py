"""Lossless 8-bit grey PNG of the dataset's images: OpenCV's codec, and a check of a file without decoding it.

Encoding and decoding are OpenCV's (``cv2.imencode`` / ``cv2.imdecode``, libpng
inside), the codec training reads the same files with (``cv2.imread``).
Before a buffer reaches libpng, :func:`decode_png` walks its chunks (the
signature, every chunk's length and CRC, the IHDR, an IEND), so a truncated
or corrupted file is one :class:`~usv_docking.dataset.schema.DatasetError`
saying what is wrong, not a ``None`` from OpenCV and a libpng line on stderr.
:func:`check_png_file` reads only a file's header and tail (microseconds).
"""

from __future__ import annotations

import os
import struct
import zlib
from typing import Optional, Tuple

import cv2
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

#: zlib level of the logger's PNGs (0-9); 1 is OpenCV's fast setting, see :func:`encode_png`.
DEFAULT_PNG_LEVEL = 1

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_IEND_CHUNK = b"\x00\x00\x00\x00IEND\xaeB`\x82"  # length 0, tag, CRC-32 of b"IEND"
#: How far from the end of a PNG its IEND chunk may sit (other tools may append a few bytes).
_IEND_SEARCH = 1024
#: deflate expands at most ~1032:1, so more pixels than this many per byte of IDAT cannot be
#: there: such a header is refused before libpng allocates the image it claims.
_MAX_DEFLATE_RATIO = 1100


def encode_png(image: np.ndarray, level: int = DEFAULT_PNG_LEVEL) -> bytes:
    """Lossless 8-bit grey PNG of a 2-D uint8 array (``cv2.imencode``).

    ``level`` 1, the default, is OpenCV's speed setting (``imencode`` without
    parameters): zlib level 1 with the RLE strategy and every row Sub-filtered,
    the fastest of the settings tried and smaller than level 6 on camera
    images. Levels 0 and 2-9 are that zlib level with libpng's adaptive row
    filters. Deterministic: the same image and level give the same bytes
    (OpenCV 4.2, the boat's, and 4.10 write identical files).
    """
    img = np.asarray(image)
    if img.ndim != 2 or img.dtype != np.uint8:
        raise DatasetError("encode_png needs a 2-D uint8 image, got %s %s" % (img.dtype, img.shape))
    if img.shape[0] == 0 or img.shape[1] == 0:
        raise DatasetError("cannot encode an empty image")
    if isinstance(level, bool) or not isinstance(level, (int, np.integer)) or not 0 <= level <= 9:
        raise DatasetError("PNG level must be an integer 0-9, got %r" % (level,))
    params = [] if level == 1 else [cv2.IMWRITE_PNG_COMPRESSION, int(level)]
    ok, buf = cv2.imencode(".png", img, params)
    if not ok:
        raise DatasetError("cv2.imencode could not encode a %dx%d image" % (img.shape[1], img.shape[0]))
    return buf.tobytes()


def _walk_chunks(data: bytes) -> Tuple[int, int]:
    """(width, height) of an 8-bit grey, non-interlaced PNG whose chunks are whole; else :class:`DatasetError`."""
    if not data.startswith(_PNG_SIGNATURE):
        raise DatasetError("not a PNG file")
    pos, n = len(_PNG_SIGNATURE), len(data)
    ihdr: Optional[Tuple[int, ...]] = None
    idat_bytes = 0
    while True:
        if pos + 12 > n:
            raise DatasetError("truncated PNG (no IEND chunk)")
        length, tag = struct.unpack(">I4s", data[pos : pos + 8])
        end = pos + 8 + length
        if end + 4 > n:
            raise DatasetError("truncated PNG (chunk %r)" % tag)
        (crc,) = struct.unpack(">I", data[end : end + 4])
        if zlib.crc32(data[pos + 4 : end]) & 0xFFFFFFFF != crc:
            raise DatasetError("PNG chunk %r has a bad CRC" % tag)
        if tag == b"IHDR" and length == 13:
            ihdr = struct.unpack(">IIBBBBB", data[pos + 8 : end])
        elif tag == b"IDAT":
            idat_bytes += length
        elif tag == b"IEND":
            break
        pos = end + 4
    if ihdr is None:
        raise DatasetError("PNG has no IHDR chunk")
    w, h, depth, ctype, _comp, _filt, interlace = ihdr
    if depth != 8 or ctype != 0 or interlace != 0:
        raise DatasetError(
            "unsupported PNG: bit depth %d, colour type %d, interlace %d (want 8, 0, 0)" % (depth, ctype, interlace)
        )
    if w == 0 or h == 0 or h * (w + 1) > _MAX_DEFLATE_RATIO * idat_bytes:
        raise DatasetError("PNG says %dx%d, more than its %d bytes of image data can hold" % (w, h, idat_bytes))
    return w, h


def decode_png(data: bytes) -> np.ndarray:
    """Decode an 8-bit grey, non-interlaced PNG into a (height, width) uint8 array (``cv2.imdecode``).

    Checks every chunk's CRC first, so a truncated or corrupted file raises
    :class:`~usv_docking.dataset.schema.DatasetError`; so does any other PNG
    flavour (colour, 16-bit) and pixel data that does not inflate.
    """
    w, h = _walk_chunks(data)
    try:
        img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error as e:
        raise DatasetError("PNG does not decode: %s" % str(e).strip()) from e
    if img is None:
        raise DatasetError("PNG pixel data does not decode (libpng's reason is on stderr)")
    if img.dtype != np.uint8 or img.shape != (h, w):
        raise DatasetError("PNG decoded to %s %s, its header says %dx%d 8-bit grey" % (img.dtype, img.shape, w, h))
    return img


def read_png(path: str) -> np.ndarray:
    """:func:`decode_png` of a file."""
    with open(path, "rb") as f:
        return decode_png(f.read())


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

    A few ms per 848x800 image (:func:`decode_png`).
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

