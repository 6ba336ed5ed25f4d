"""Build the firmware's portable core with the host compiler and load it through ctypes (test helper).

``make -C firmware host`` builds ``build/firmware/host/libfwcore.so`` (the core plus the flat
shim firmware/host/fwhost.c) and ``fw_fuzz``; make rebuilds only what changed.
"""

from __future__ import annotations

import ctypes
import os
import subprocess

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
OUT = os.path.join(ROOT, "build", "firmware")
LIB = os.path.join(OUT, "host", "libfwcore.so")
FUZZ = os.path.join(OUT, "host", "fw_fuzz")

DECODER_COUNTERS = ("frames", "framing_errors", "length_errors", "crc_errors", "version_errors", "overruns",
                    "unknown_types", "unexpected_types", "duplicates", "gaps", "frames_missed", "timeouts",
                    "bytes_in", "bytes_discarded")
TELEMETRY_FIELDS = ("seq", "echo_seq", "pwm_left", "pwm_right", "faults", "watchdog_trips", "rx_errors",
                    "uptime_ms", "supply_mv")
ACCEPT_COMMAND, ACCEPT_TELEMETRY = 0x01, 0x02

_u8p = ctypes.POINTER(ctypes.c_uint8)
_u32p = ctypes.POINTER(ctypes.c_uint32)
_U32 = ctypes.c_uint32
_SIGS = {
    "fwh_crc32": (_U32, [_u8p, _U32]),
    "fwh_cobs_encode": (_U32, [_u8p, _U32, _u8p]),
    "fwh_cobs_decode": (ctypes.c_int32, [_u8p, _U32, _u8p]),
    "fwh_encode_command": (_U32, [_U32, _U32, _U32, _U32, _U32, _u8p]),
    "fwh_encode_telemetry": (_U32, [_u32p, _U32, _u8p]),
    "fwh_decoder_new": (ctypes.c_void_p, [_U32, _U32]),
    "fwh_decoder_free": (None, [ctypes.c_void_p]),
    "fwh_decoder_reset": (None, [ctypes.c_void_p]),
    "fwh_decoder_poll": (None, [ctypes.c_void_p, _U32]),
    "fwh_decoder_pending": (_U32, [ctypes.c_void_p]),
    "fwh_decoder_feed": (_U32, [ctypes.c_void_p, _u8p, _U32, _U32, _u32p, _U32]),
    "fwh_decoder_stats": (None, [ctypes.c_void_p, _u32p]),
    "fwh_stats_rx_errors": (_U32, [ctypes.c_void_p]),
    "fwh_thruster_new": (ctypes.c_void_p, [_u32p, _U32, ctypes.POINTER(ctypes.c_int32)]),
    "fwh_thruster_free": (None, [ctypes.c_void_p]),
    "fwh_thruster_command": (None, [ctypes.c_void_p, _U32, _U32, _U32, _U32, _U32]),
    "fwh_thruster_rx_errors": (None, [ctypes.c_void_p, _U32]),
    "fwh_thruster_supply": (None, [ctypes.c_void_p, _U32]),
    "fwh_thruster_faults": (_U32, [ctypes.c_void_p]),
    "fwh_thruster_tick": (_U32, [ctypes.c_void_p, _U32]),
    "fwh_thruster_telemetry": (None, [ctypes.c_void_p, _U32, _u32p]),
}


def build_host() -> None:
    """Build the host library and the fuzz binary (raises CalledProcessError with make's output)."""
    subprocess.run(["make", "-s", "-C", os.path.join(ROOT, "firmware"), "host", "O=" + OUT], check=True,
                   stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _buf(data: bytes):
    return (ctypes.c_uint8 * max(1, len(data))).from_buffer_copy(data or b"\0")


class Core:
    """The C core: codec functions, and factories of decoders and thruster logics."""

    def __init__(self, path: str = LIB):
        self.lib = ctypes.CDLL(path)
        for name, (res, args) in _SIGS.items():
            fn = getattr(self.lib, name)
            fn.restype, fn.argtypes = res, args

    def crc32(self, data: bytes) -> int:
        return self.lib.fwh_crc32(_buf(data), len(data))

    def cobs_encode(self, data: bytes) -> bytes:
        out = (ctypes.c_uint8 * (len(data) + 2 + len(data) // 254))()
        n = self.lib.fwh_cobs_encode(_buf(data), len(data), out)
        return bytes(out[:n])

    def cobs_decode(self, block: bytes):
        out = (ctypes.c_uint8 * max(1, len(block)))()
        n = self.lib.fwh_cobs_decode(_buf(block), len(block), out)
        return None if n < 0 else bytes(out[:n])

    def encode_command(self, seq, left, right, flags, version=2) -> bytes:
        out = (ctypes.c_uint8 * 17)()
        n = self.lib.fwh_encode_command(seq, left, right, flags, version, out)
        return bytes(out[:n])

    def encode_telemetry(self, fields, version=2) -> bytes:
        out = (ctypes.c_uint8 * 30)()
        n = self.lib.fwh_encode_telemetry((ctypes.c_uint32 * 9)(*fields), version, out)
        return bytes(out[:n])

    def decoder(self, interbyte_timeout_ms=50, accept=ACCEPT_COMMAND | ACCEPT_TELEMETRY) -> "CDecoder":
        return CDecoder(self, interbyte_timeout_ms, accept)

    def thruster(self, config=None, now_ms=0) -> "CThruster":
        return CThruster(self, config, now_ms)


class CDecoder:
    """The C streaming decoder; ``feed`` returns ("command", seq, left, right, flags) or ("telemetry", *fields)."""

    def __init__(self, core: Core, interbyte_timeout_ms: int, accept: int):
        self.lib = core.lib
        self.h = self.lib.fwh_decoder_new(interbyte_timeout_ms, accept)

    def __del__(self):
        if getattr(self, "h", None):
            self.lib.fwh_decoder_free(self.h)
            self.h = None

    def feed(self, data: bytes, now_ms: int = 0):
        cap = len(data) // 3 + 1
        out = (ctypes.c_uint32 * (10 * cap))()
        n = self.lib.fwh_decoder_feed(self.h, _buf(data), len(data), now_ms, out, cap)
        frames = []
        for i in range(min(n, cap)):
            w = list(out[10 * i:10 * i + 10])
            if w[0] == 0x01:
                frames.append(("command",) + tuple(w[1:5]))
            else:
                frames.append(("telemetry",) + tuple(w[1:10]))
        return frames

    def poll(self, now_ms: int) -> None:
        self.lib.fwh_decoder_poll(self.h, now_ms)

    def reset(self) -> None:
        self.lib.fwh_decoder_reset(self.h)

    @property
    def pending(self) -> int:
        return self.lib.fwh_decoder_pending(self.h)

    @property
    def stats(self) -> dict:
        out = (ctypes.c_uint32 * 14)()
        self.lib.fwh_decoder_stats(self.h, out)
        return dict(zip(DECODER_COUNTERS, out))

    @property
    def rx_errors(self) -> int:
        return self.lib.fwh_stats_rx_errors(self.h)


class CThruster:
    """The C thruster logic. config: (neutral, min, max, watchdog_ms, undervoltage_mv, esc_arm_ms) or None."""

    def __init__(self, core: Core, config, now_ms: int):
        self.lib = core.lib
        rc = ctypes.c_int32(0)
        cfg = None if config is None else (ctypes.c_uint32 * 6)(*config)
        self.h = self.lib.fwh_thruster_new(cfg, now_ms, ctypes.byref(rc))
        self.init_rc = rc.value

    def __del__(self):
        if getattr(self, "h", None):
            self.lib.fwh_thruster_free(self.h)
            self.h = None

    def command(self, seq, left, right, arm, now_ms, flags_extra=0):
        self.lib.fwh_thruster_command(self.h, seq, left, right, (1 if arm else 0) | flags_extra, now_ms)

    def rx_errors(self, count):
        self.lib.fwh_thruster_rx_errors(self.h, count)

    def supply(self, mv):
        self.lib.fwh_thruster_supply(self.h, mv)

    def tick(self, now_ms):
        v = self.lib.fwh_thruster_tick(self.h, now_ms)
        return v & 0xFFFF, v >> 16

    @property
    def faults(self) -> int:
        return self.lib.fwh_thruster_faults(self.h)

    def telemetry(self, now_ms) -> dict:
        out = (ctypes.c_uint32 * 9)()
        self.lib.fwh_thruster_telemetry(self.h, now_ms, out)
        return dict(zip(TELEMETRY_FIELDS, out))
