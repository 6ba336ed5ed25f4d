"""Binary framing between the host (NUC) and the STM32 thruster board; docs/protocol.md is the spec.

Frame (all multi-byte fields little-endian except the CRC, which is sent
most significant byte first)::

    offset  size  field
    0       2     sync         0xA5 0x5A
    2       1     version      PROTOCOL_VERSION (1)
    3       1     msg_type     0x01 command (host->MCU), 0x81 telemetry (MCU->host)
    4       2     seq          uint16 LE, sender's frame counter, wraps
    6       1     length       payload length N [bytes]
    7       N     payload
    7+N     2     crc          CRC-16/CCITT-FALSE over bytes 2 .. 6+N, big-endian

The CRC leaves out the sync bytes and covers everything else up to the CRC.
Sent MSB first, running the same CRC over bytes 2 .. 8+N (CRC included)
gives 0, which firmware may use instead of a compare.

:class:`Decoder` is the receiving half: a byte stream in, whole frames out,
resynchronising on garbage and dropping partial frames after an inter-byte
timeout. Time is passed in. No rospy, no pyserial here.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Dict, FrozenSet, Iterable, List, Optional, Tuple, Union

__all__ = [
    "Stm32Error",
    "ProtocolError",
    "SYNC",
    "PROTOCOL_VERSION",
    "SUPPORTED_VERSIONS",
    "MSG_COMMAND",
    "MSG_TELEMETRY",
    "HEADER_SIZE",
    "CRC_SIZE",
    "MAX_PAYLOAD",
    "COMMAND_FRAME_SIZE",
    "TELEMETRY_FRAME_SIZE",
    "FLAG_ARM",
    "FAULT_LINK_TIMEOUT",
    "FAULT_NOT_ARMED",
    "FAULT_UNDERVOLTAGE",
    "FAULT_PWM_CLAMPED",
    "FAULT_RX_ERROR",
    "FAULT_NAMES",
    "crc16_ccitt_false",
    "CommandFrame",
    "TelemetryFrame",
    "Frame",
    "encode",
    "decode_frame",
    "DecoderStats",
    "Decoder",
]


class Stm32Error(Exception):
    """Base class of every error raised by :mod:`usv_docking.stm32`."""


class ProtocolError(Stm32Error, ValueError):
    """A frame that cannot be encoded (field out of range) or decoded (bad sync/length/version/CRC)."""


SYNC = b"\xa5\x5a"
PROTOCOL_VERSION = 1
SUPPORTED_VERSIONS: FrozenSet[int] = frozenset({1})

MSG_COMMAND = 0x01
MSG_TELEMETRY = 0x81

_HEADER = struct.Struct("<2sBBHB")  # sync, version, msg_type, seq, length
HEADER_SIZE = _HEADER.size  # 7
CRC_SIZE = 2
#: Longest payload any version may carry; a longer length byte is a bad length.
MAX_PAYLOAD = 64

_COMMAND = struct.Struct("<HHB")  # pwm_left us, pwm_right us, flags
_TELEMETRY = struct.Struct("<HHHHHHIH")  # echo_seq, pwm_left, pwm_right, faults, wd_trips, rx_errors, uptime_ms, supply_mv

#: Payload length of each message type in version 1.
PAYLOAD_SIZES: Dict[int, int] = {MSG_COMMAND: _COMMAND.size, MSG_TELEMETRY: _TELEMETRY.size}
COMMAND_FRAME_SIZE = HEADER_SIZE + _COMMAND.size + CRC_SIZE  # 14
TELEMETRY_FRAME_SIZE = HEADER_SIZE + _TELEMETRY.size + CRC_SIZE  # 27

#: Command flags bit 0: thrust allowed. 0 means "neutral, disarmed". Bits 1-7 reserved (send 0).
FLAG_ARM = 0x01

FAULT_LINK_TIMEOUT = 1 << 0  #: no valid command for the watchdog period (also at boot): outputs neutral
FAULT_NOT_ARMED = 1 << 1  #: last valid command had arm = 0, or none since boot/watchdog trip
FAULT_UNDERVOLTAGE = 1 << 2  #: supply below the undervoltage threshold: outputs neutral
FAULT_PWM_CLAMPED = 1 << 3  #: the last setpoint was outside the MCU's own hard PWM limits and was clamped
FAULT_RX_ERROR = 1 << 4  #: at least one bad frame (CRC/length/version) since the previous telemetry

FAULT_NAMES: Dict[int, str] = {
    FAULT_LINK_TIMEOUT: "link_timeout",
    FAULT_NOT_ARMED: "not_armed",
    FAULT_UNDERVOLTAGE: "undervoltage",
    FAULT_PWM_CLAMPED: "pwm_clamped",
    FAULT_RX_ERROR: "rx_error",
}


def _make_crc_table() -> Tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _make_crc_table()


def crc16_ccitt_false(data: Union[bytes, bytearray, memoryview], crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0; check("123456789") = 0x29B1.

    ``crc`` lets a caller continue a running CRC over several pieces.
    """
    table = _CRC_TABLE
    for b in bytes(data):
        crc = ((crc << 8) & 0xFFFF) ^ table[((crc >> 8) ^ b) & 0xFF]
    return crc


def _u16(name: str, value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 0xFFFF:
        raise ProtocolError("%s must be an integer in [0, 65535], got %r" % (name, value))
    return value


def _u32(name: str, value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 0xFFFFFFFF:
        raise ProtocolError("%s must be an integer in [0, 2**32-1], got %r" % (name, value))
    return value


@dataclass(frozen=True)
class CommandFrame:
    """Host -> MCU: absolute PWM setpoints and the arm flag.

    Attributes:
        seq: host frame counter, uint16, wraps.
        pwm_left, pwm_right: pulse widths [us], uint16.
        arm: thrust allowed; False makes the MCU go (and stay) neutral.
    """

    seq: int
    pwm_left: int
    pwm_right: int
    arm: bool

    msg_type = MSG_COMMAND

    def payload(self) -> bytes:
        """The payload bytes (5)."""
        return _COMMAND.pack(_u16("pwm_left", self.pwm_left), _u16("pwm_right", self.pwm_right),
                             FLAG_ARM if self.arm else 0)

    @classmethod
    def from_payload(cls, seq: int, payload: bytes) -> "CommandFrame":
        """Parse a payload; reserved flag bits are ignored (forward compatible)."""
        left, right, flags = _COMMAND.unpack(payload)
        return cls(seq, left, right, bool(flags & FLAG_ARM))


@dataclass(frozen=True)
class TelemetryFrame:
    """MCU -> host: what the MCU is actually doing.

    Attributes:
        seq: MCU frame counter, uint16, wraps.
        echo_seq: seq of the last valid command received (0 before any).
        pwm_left, pwm_right: pulse widths applied to the ESCs now [us].
        faults: bitfield of ``FAULT_*``.
        watchdog_trips: times the watchdog went off since boot (uint16, wraps).
        rx_errors: bad frames received since boot (uint16, wraps).
        uptime_ms: time since MCU reset [ms] (uint32, wraps after 49.7 days).
        supply_mv: supply voltage [mV]; 0 = not measured.
    """

    seq: int
    echo_seq: int
    pwm_left: int
    pwm_right: int
    faults: int
    watchdog_trips: int
    rx_errors: int
    uptime_ms: int
    supply_mv: int = 0

    msg_type = MSG_TELEMETRY

    def payload(self) -> bytes:
        """The payload bytes (18)."""
        return _TELEMETRY.pack(
            _u16("echo_seq", self.echo_seq), _u16("pwm_left", self.pwm_left), _u16("pwm_right", self.pwm_right),
            _u16("faults", self.faults), _u16("watchdog_trips", self.watchdog_trips),
            _u16("rx_errors", self.rx_errors), _u32("uptime_ms", self.uptime_ms), _u16("supply_mv", self.supply_mv))

    @classmethod
    def from_payload(cls, seq: int, payload: bytes) -> "TelemetryFrame":
        """Parse a payload."""
        return cls(seq, *_TELEMETRY.unpack(payload))

    @property
    def armed(self) -> bool:
        """The MCU is passing setpoints through (no fault that forces neutral)."""
        return not (self.faults & (FAULT_NOT_ARMED | FAULT_LINK_TIMEOUT | FAULT_UNDERVOLTAGE))

    def fault_names(self) -> List[str]:
        """Names of the fault bits set, lowest bit first; unknown bits as ``bitN``."""
        names = []
        for bit in range(16):
            mask = 1 << bit
            if self.faults & mask:
                names.append(FAULT_NAMES.get(mask, "bit%d" % bit))
        return names


Frame = Union[CommandFrame, TelemetryFrame]
_FRAME_TYPES = {MSG_COMMAND: CommandFrame, MSG_TELEMETRY: TelemetryFrame}


def encode(frame: Frame, version: int = PROTOCOL_VERSION) -> bytes:
    """The full wire bytes of a frame (sync .. CRC). Raises :class:`ProtocolError` on out-of-range fields."""
    payload = frame.payload()
    header = _HEADER.pack(SYNC, version, frame.msg_type, _u16("seq", frame.seq), len(payload))
    crc = crc16_ccitt_false(header[2:] + payload)
    return header + payload + struct.pack(">H", crc)


def decode_frame(data: bytes) -> Frame:
    """Decode exactly one whole frame (strict: no leading/trailing bytes). Raises :class:`ProtocolError`."""
    data = bytes(data)
    if len(data) < HEADER_SIZE + CRC_SIZE:
        raise ProtocolError("frame too short: %d bytes" % len(data))
    sync, version, msg_type, seq, length = _HEADER.unpack_from(data)
    problem = _header_problem(sync, version, msg_type, length)
    if problem is not None:
        raise ProtocolError(problem[1])
    if len(data) != HEADER_SIZE + length + CRC_SIZE:
        raise ProtocolError("frame is %d bytes, header says %d" % (len(data), HEADER_SIZE + length + CRC_SIZE))
    body_end = HEADER_SIZE + length
    (crc,) = struct.unpack_from(">H", data, body_end)
    if crc16_ccitt_false(data[2:body_end]) != crc:
        raise ProtocolError("CRC mismatch")
    if msg_type not in _FRAME_TYPES:
        raise ProtocolError("unknown message type 0x%02X" % msg_type)
    return _FRAME_TYPES[msg_type].from_payload(seq, data[HEADER_SIZE:body_end])


def _header_problem(sync: bytes, version: int, msg_type: int, length: int) -> Optional[Tuple[str, str]]:
    """(counter name, message) of what is wrong with a header, or None if it may be a frame."""
    if sync != SYNC:
        return "resyncs", "bad sync %r" % (sync,)
    if version not in SUPPORTED_VERSIONS:
        return "version_errors", "unsupported protocol version %d" % version
    if length > MAX_PAYLOAD:
        return "length_errors", "payload length %d > %d" % (length, MAX_PAYLOAD)
    expected = PAYLOAD_SIZES.get(msg_type)
    if expected is not None and length != expected:
        return "length_errors", "type 0x%02X needs payload %d, header says %d" % (msg_type, expected, length)
    return None


@dataclass
class DecoderStats:
    """Counters of a :class:`Decoder` (all since construction or :meth:`Decoder.reset_stats`).

    Attributes:
        frames: frames decoded and returned.
        crc_errors: candidate frames whose CRC did not match.
        length_errors: headers with an impossible payload length.
        version_errors: headers with an unsupported protocol version.
        unknown_types: well-formed frames (CRC good) of a type this version does not know; skipped.
        unexpected_types: well-formed frames of a known type this decoder does not accept; skipped.
        resyncs: times the decoder lost sync and had to hunt for the next sync word.
        timeouts: partial frames dropped after the inter-byte timeout.
        bytes_in: bytes fed.
        bytes_discarded: bytes thrown away (garbage, rejected candidates, timed-out partials).
    """

    frames: int = 0
    crc_errors: int = 0
    length_errors: int = 0
    version_errors: int = 0
    unknown_types: int = 0
    unexpected_types: int = 0
    resyncs: int = 0
    timeouts: int = 0
    bytes_in: int = 0
    bytes_discarded: int = 0

    @property
    def rx_errors(self) -> int:
        """Everything that was wrong on the wire: CRC, length and version errors."""
        return self.crc_errors + self.length_errors + self.version_errors


class Decoder:
    """Streaming frame decoder: ``feed(bytes, now)`` returns the whole frames found so far.

    * Garbage before a sync word is skipped (one ``resyncs`` per hunt).
    * A header with a bad version or length, or a candidate with a bad CRC,
      is rejected and the search restarts one byte after its sync word, so a
      valid frame hidden behind a false sync is still found.
    * Bytes of a partial frame that sit longer than ``interbyte_timeout``
      [s] without the next byte are dropped (``timeouts``) before new bytes
      are appended: a frame torn by a cable glitch cannot swallow the start of
      the next one. :meth:`poll` applies the same rule without new bytes.

    Args:
        interbyte_timeout: largest gap between two bytes of one frame [s].
        accept: message types to return (e.g. ``{MSG_TELEMETRY}`` on the
            host); well-formed frames of other known types are counted in
            ``unexpected_types`` and skipped. ``None`` accepts all known types.
    """

    def __init__(self, interbyte_timeout: float = 0.05, accept: Optional[Iterable[int]] = None):
        if not (math.isfinite(interbyte_timeout) and interbyte_timeout > 0):
            raise ProtocolError("interbyte_timeout must be > 0, got %r" % (interbyte_timeout,))
        self.interbyte_timeout = float(interbyte_timeout)
        self.accept: Optional[FrozenSet[int]] = None if accept is None else frozenset(accept)
        self.stats = DecoderStats()
        self._buf = bytearray()
        self._last_rx: Optional[float] = None
        self._hunting = False

    @property
    def pending(self) -> int:
        """Bytes buffered (part of a frame not complete yet)."""
        return len(self._buf)

    def reset(self) -> None:
        """Drop buffered bytes (after a reconnect); counters are kept."""
        self._buf.clear()
        self._last_rx = None
        self._hunting = False

    def reset_stats(self) -> None:
        """Zero the counters."""
        self.stats = DecoderStats()

    def poll(self, now: float) -> None:
        """Drop a partial frame whose bytes have waited longer than the inter-byte timeout."""
        if not math.isfinite(now):
            raise ProtocolError("now is not finite: %r" % (now,))
        if self._buf and self._last_rx is not None and now - self._last_rx > self.interbyte_timeout:
            self.stats.timeouts += 1
            self.stats.bytes_discarded += len(self._buf)
            self._buf.clear()
            self._hunting = False

    def feed(self, data: Union[bytes, bytearray, memoryview], now: float) -> List[Frame]:
        """Add received bytes (received at time ``now`` [s]) and return every frame completed by them."""
        self.poll(now)
        if data:
            self._buf += data
            self._last_rx = now
            self.stats.bytes_in += len(data)
        frames: List[Frame] = []
        while True:
            frame, progressed = self._next()
            if frame is not None:
                frames.append(frame)
            if not progressed:
                return frames

    def _discard(self, n: int) -> None:
        if n <= 0:
            return
        del self._buf[:n]
        self.stats.bytes_discarded += n
        if not self._hunting:
            self.stats.resyncs += 1
            self._hunting = True

    def _next(self) -> Tuple[Optional[Frame], bool]:
        """Try to take one frame off the buffer: (frame or None, whether anything changed)."""
        buf = self._buf
        if not buf:
            return None, False
        i = buf.find(SYNC)
        if i < 0:
            # Keep a trailing first sync byte: its partner may be in the next read.
            keep = 1 if buf[-1] == SYNC[0] else 0
            n = len(buf) - keep
            self._discard(n)
            return None, False
        if i > 0:
            self._discard(i)
            return None, True
        if len(buf) < HEADER_SIZE:
            return None, False
        sync, version, msg_type, seq, length = _HEADER.unpack_from(buf)
        problem = _header_problem(bytes(sync), version, msg_type, length)
        if problem is not None:
            counter = problem[0]
            setattr(self.stats, counter, getattr(self.stats, counter) + 1)
            self._discard(1)
            return None, True
        total = HEADER_SIZE + length + CRC_SIZE
        if len(buf) < total:
            return None, False
        body_end = HEADER_SIZE + length
        crc = (buf[body_end] << 8) | buf[body_end + 1]
        if crc16_ccitt_false(bytes(buf[2:body_end])) != crc:
            self.stats.crc_errors += 1
            self._discard(1)
            return None, True
        payload = bytes(buf[HEADER_SIZE:body_end])
        del buf[:total]
        self._hunting = False
        cls = _FRAME_TYPES.get(msg_type)
        if cls is None:
            self.stats.unknown_types += 1
            return None, True
        if self.accept is not None and msg_type not in self.accept:
            self.stats.unexpected_types += 1
            return None, True
        self.stats.frames += 1
        return cls.from_payload(seq, payload), True
