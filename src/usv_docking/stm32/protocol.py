"""Binary framing between the host (NUC) and the STM32 thruster board; docs/protocol.md is the spec.

A frame is a *packet* (all multi-byte fields little-endian)::

    offset  size  field
    0       1     version      PROTOCOL_VERSION (2)
    1       1     msg_type     0x01 command (host->MCU), 0x81 telemetry (MCU->host)
    2       2     seq          uint16 LE, sender's frame counter, +1 per frame, wraps
    4       1     length       payload length N [bytes]
    5       N     payload
    5+N     4     crc          CRC-32 (ISO-HDLC, zlib.crc32) over bytes 0 .. 4+N, uint32 LE

COBS-stuffed (no 0x00 left in it) and sent between two 0x00 delimiters::

    0x00  COBS(packet)  0x00

A 0x00 on the wire can only be a delimiter, so a receiver cuts the stream
into blocks at every 0x00 and judges each block alone: a lost, inserted or
flipped byte spoils only the block it falls in, and the next delimiter puts
the receiver back in step. Two frames can never be spliced into one: a block
is accepted only if it unstuffs to exactly one packet whose length byte, type
size and CRC-32 all agree.

Rules of the receiver (:class:`Decoder`):

* A block is acted on only if every check passes; otherwise it is counted and
  dropped whole. Nothing in a damaged block, ARM included, reaches the caller.
* One frame per known type has a fixed size (14 and 27 packet bytes), and no
  sum or difference of them is within one byte of another, so one lost or
  inserted byte fails the length check without relying on the CRC.
* A frame with the same ``seq`` as the last one accepted of its type is a
  duplicate and is dropped; a jump is counted as a gap.

Time is passed in. No rospy, no pyserial here.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass
from typing import Dict, FrozenSet, Iterable, List, Optional, Tuple, Union

__all__ = [
    "Stm32Error",
    "ProtocolError",
    "DELIMITER",
    "PROTOCOL_VERSION",
    "SUPPORTED_VERSIONS",
    "MSG_COMMAND",
    "MSG_TELEMETRY",
    "HEADER_SIZE",
    "CRC_SIZE",
    "MAX_PAYLOAD",
    "MAX_PACKET",
    "MAX_BLOCK",
    "PAYLOAD_SIZES",
    "COMMAND_FRAME_SIZE",
    "TELEMETRY_FRAME_SIZE",
    "FLAG_ARM",
    "FAULT_LINK_TIMEOUT",
    "FAULT_NOT_ARMED",
    "FAULT_UNDERVOLTAGE",
    "FAULT_PWM_CLAMPED",
    "FAULT_RX_ERROR",
    "FAULT_NAMES",
    "crc32",
    "cobs_encode",
    "cobs_decode",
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
    """A frame that cannot be encoded (field out of range) or decoded (bad COBS/length/CRC/version)."""


#: The frame delimiter; COBS guarantees it occurs nowhere inside a frame.
DELIMITER = b"\x00"
PROTOCOL_VERSION = 2
SUPPORTED_VERSIONS: FrozenSet[int] = frozenset({2})

MSG_COMMAND = 0x01
MSG_TELEMETRY = 0x81

_HEADER = struct.Struct("<BBHB")  # version, msg_type, seq, length
HEADER_SIZE = _HEADER.size  # 5
_CRC = struct.Struct("<I")
CRC_SIZE = _CRC.size  # 4
#: Longest payload any version may carry; a longer length byte is a bad length.
MAX_PAYLOAD = 64
#: Longest packet (before stuffing) and longest stuffed block any version may send [bytes].
MAX_PACKET = HEADER_SIZE + MAX_PAYLOAD + CRC_SIZE  # 73
MAX_BLOCK = MAX_PACKET + 1  # COBS adds one byte per started 254 bytes: 74

_COMMAND = struct.Struct("<HHB")  # pwm_left us, pwm_right us, flags
_TELEMETRY = struct.Struct("<HHHHHHIH")  # echo_seq, pwm_left, pwm_right, faults, wd_trips, rx_errors, uptime_ms, supply_mv

#: Payload length of each message type in version 2.
PAYLOAD_SIZES: Dict[int, int] = {MSG_COMMAND: _COMMAND.size, MSG_TELEMETRY: _TELEMETRY.size}
#: Wire bytes of one frame, both delimiters included: 1 + (5 + N + 4 + 1) + 1.
COMMAND_FRAME_SIZE = HEADER_SIZE + _COMMAND.size + CRC_SIZE + 3  # 17
TELEMETRY_FRAME_SIZE = HEADER_SIZE + _TELEMETRY.size + CRC_SIZE + 3  # 30

#: Command flags bit 0: thrust allowed. 0 means "neutral, disarmed". Bits 1-7 reserved (send 0).
FLAG_ARM = 0x01

FAULT_LINK_TIMEOUT = 1 << 0  #: no valid command for the watchdog period (also at boot): outputs neutral
FAULT_NOT_ARMED = 1 << 1  #: last valid command had arm = 0, or none since boot/watchdog trip
FAULT_UNDERVOLTAGE = 1 << 2  #: supply below the undervoltage threshold: outputs neutral
FAULT_PWM_CLAMPED = 1 << 3  #: the last setpoint was outside the MCU's own hard PWM limits and was clamped
FAULT_RX_ERROR = 1 << 4  #: at least one bad frame (COBS/length/CRC/version) since the previous telemetry

FAULT_NAMES: Dict[int, str] = {
    FAULT_LINK_TIMEOUT: "link_timeout",
    FAULT_NOT_ARMED: "not_armed",
    FAULT_UNDERVOLTAGE: "undervoltage",
    FAULT_PWM_CLAMPED: "pwm_clamped",
    FAULT_RX_ERROR: "rx_error",
}

_BytesLike = Union[bytes, bytearray, memoryview]


def crc32(data: _BytesLike, crc: int = 0) -> int:
    """CRC-32/ISO-HDLC (zlib's, Ethernet's): poly 0x04C11DB7 reflected, init and xorout 0xFFFFFFFF.

    check("123456789") = 0xCBF43926. ``crc`` continues a running CRC over
    several pieces, as :func:`zlib.crc32` does.
    """
    return zlib.crc32(data, crc) & 0xFFFFFFFF


def cobs_encode(data: _BytesLike) -> bytes:
    """Consistent Overhead Byte Stuffing: ``data`` with every 0x00 removed, one byte longer per started 254.

    Standard COBS (Cheshire and Baker, 1999); the delimiters are not added here.
    """
    out = bytearray()
    parts = bytes(data).split(b"\x00")
    last = len(parts) - 1
    for k, part in enumerate(parts):
        while len(part) >= 0xFE:
            out.append(0xFF)  # 254 data bytes, no zero implied
            out += part[:0xFE]
            part = part[0xFE:]
            if not part and k == last:
                return bytes(out)
        out.append(len(part) + 1)
        out += part
    return bytes(out)


def cobs_decode(block: _BytesLike) -> bytes:
    """Undo :func:`cobs_encode`. Raises :class:`ProtocolError` on a zero byte or a code running past the end."""
    block = bytes(block)
    if 0 in block:
        raise ProtocolError("COBS block contains a zero byte")
    n = len(block)
    out = bytearray()
    i = 0
    while i < n:
        code = block[i]
        j = i + code
        if j > n:
            raise ProtocolError("COBS code %d at offset %d runs past the end of a %d-byte block" % (code, i, n))
        out += block[i + 1:j]
        i = j
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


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
        """Parse a payload that passed every frame check; reserved flag bits are ignored (forward compatible)."""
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

# The framing's safety argument (module docstring) needs the known packet sizes
# at least 2 apart, and no two of them plus a lost delimiter (a+b+1) within one
# byte of a third. A new message type must keep that; this fails at import if not.
_PACKET_SIZES = sorted(HEADER_SIZE + n + CRC_SIZE for n in PAYLOAD_SIZES.values())
assert all(b - a >= 2 for a, b in zip(_PACKET_SIZES, _PACKET_SIZES[1:]))
assert all(abs(a + b + 1 - c) >= 2 for a in _PACKET_SIZES for b in _PACKET_SIZES for c in _PACKET_SIZES)


def _packet(frame: Frame, version: int) -> bytes:
    payload = frame.payload()
    body = _HEADER.pack(version, frame.msg_type, _u16("seq", frame.seq), len(payload)) + payload
    return body + _CRC.pack(crc32(body))


def encode(frame: Frame, version: int = PROTOCOL_VERSION) -> bytes:
    """The full wire bytes of a frame (0x00, stuffed packet, 0x00). Raises :class:`ProtocolError` on out-of-range fields."""
    return b"\x00" + cobs_encode(_packet(frame, version)) + b"\x00"


def _check_packet(pkt: bytes) -> Optional[Tuple[str, str]]:
    """(counter name, message) of what is wrong with an unstuffed packet, or None if it is a good frame.

    A good frame of an unknown type gives None too; the caller skips it.
    """
    n = len(pkt)
    if n < HEADER_SIZE + CRC_SIZE:
        return "length_errors", "packet too short: %d bytes" % n
    if n > MAX_PACKET:
        return "length_errors", "packet too long: %d bytes > %d" % (n, MAX_PACKET)
    length = pkt[4]
    if length != n - HEADER_SIZE - CRC_SIZE:
        return "length_errors", "length byte says payload %d, packet holds %d" % (length, n - HEADER_SIZE - CRC_SIZE)
    (crc,) = _CRC.unpack_from(pkt, n - CRC_SIZE)
    if crc32(pkt[:n - CRC_SIZE]) != crc:
        return "crc_errors", "CRC mismatch"
    # Past the CRC: the bytes are what some sender sent; now judge whether we understand it.
    if pkt[0] not in SUPPORTED_VERSIONS:
        return "version_errors", "unsupported protocol version %d" % pkt[0]
    expected = PAYLOAD_SIZES.get(pkt[1])
    if expected is not None and length != expected:
        return "length_errors", "type 0x%02X needs payload %d, frame has %d" % (pkt[1], expected, length)
    return None


def decode_frame(data: _BytesLike) -> Frame:
    """Decode exactly one whole frame as :func:`encode` writes it (both delimiters). Raises :class:`ProtocolError`."""
    data = bytes(data)
    if len(data) < 3 or data[0] != 0 or data[-1] != 0:
        raise ProtocolError("a frame starts and ends with a 0x00 delimiter")
    pkt = cobs_decode(data[1:-1])  # raises on a zero inside
    problem = _check_packet(pkt)
    if problem is not None:
        raise ProtocolError(problem[1])
    cls = _FRAME_TYPES.get(pkt[1])
    if cls is None:
        raise ProtocolError("unknown message type 0x%02X" % pkt[1])
    seq = pkt[2] | (pkt[3] << 8)
    return cls.from_payload(seq, pkt[HEADER_SIZE:len(pkt) - CRC_SIZE])


@dataclass
class DecoderStats:
    """Counters of a :class:`Decoder` (all since construction or :meth:`Decoder.reset_stats`).

    Attributes:
        frames: frames decoded and returned.
        framing_errors: blocks that are not valid COBS.
        length_errors: packets too short, or whose length byte or type size does not match.
        crc_errors: packets whose CRC-32 did not match.
        version_errors: intact packets (CRC good) of an unsupported protocol version.
        overruns: times bytes ran past the longest possible block without a
            delimiter; the decoder then skips to the next delimiter.
        unknown_types: intact frames of a type this version does not know; skipped.
        unexpected_types: intact frames of a known type this decoder does not accept; skipped.
        duplicates: intact frames dropped because their seq equals the last accepted one of their type.
        gaps: accepted frames whose seq was not the previous one + 1 (frames lost, or the sender restarted).
        frames_missed: sequence numbers skipped over by forward gaps (< 32768); backward jumps add nothing.
        timeouts: partial blocks dropped after the inter-byte timeout.
        bytes_in: bytes fed.
        bytes_discarded: bytes thrown away (rejected blocks, overruns, timed-out partials); delimiters not counted.
    """

    frames: int = 0
    framing_errors: int = 0
    length_errors: int = 0
    crc_errors: int = 0
    version_errors: int = 0
    overruns: int = 0
    unknown_types: int = 0
    unexpected_types: int = 0
    duplicates: int = 0
    gaps: int = 0
    frames_missed: int = 0
    timeouts: int = 0
    bytes_in: int = 0
    bytes_discarded: int = 0

    @property
    def rx_errors(self) -> int:
        """Everything that was wrong on the wire: framing, length, CRC and version errors and overruns."""
        return self.framing_errors + self.length_errors + self.crc_errors + self.version_errors + self.overruns


class Decoder:
    """Streaming frame decoder: ``feed(bytes, now)`` returns the whole frames found so far.

    * The stream is cut at every 0x00 into blocks; each block is unstuffed and
      checked alone (COBS, length, CRC-32, version, type size) and, on any
      failure, counted and dropped whole. Empty blocks (two delimiters in a
      row, as between two frames) are ignored.
    * A block longer than :data:`MAX_BLOCK` is an overrun: its bytes and
      everything up to the next delimiter are dropped.
    * Of each accepted type, a frame with the same ``seq`` as the last one
      accepted is dropped (``duplicates``); any other jump but +1 counts in
      ``gaps``. :meth:`reset` forgets the last sequence numbers.
    * Bytes of a partial block that sit longer than ``interbyte_timeout``
      [s] without the next byte are dropped (``timeouts``) before new bytes
      are appended, and the next byte starts a new block: a frame torn by a
      sender's reset cannot swallow the start of the next one. :meth:`poll`
      applies the same rule without new bytes.
    * A fresh decoder (and one after :meth:`reset`) is in step: the first
      bytes fed start a block.

    Args:
        interbyte_timeout: largest gap between two bytes of one frame [s].
        accept: message types to return (e.g. ``{MSG_TELEMETRY}`` on the
            host); intact frames of other known types are counted in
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
        self._hunting = False  # after an overrun: drop bytes until the next delimiter
        self._last_seq: Dict[int, int] = {}

    @property
    def pending(self) -> int:
        """Bytes buffered (part of a block not terminated yet)."""
        return len(self._buf)

    def reset(self) -> None:
        """Drop buffered bytes and forget the last sequence numbers (after a reconnect); counters are kept."""
        self._buf.clear()
        self._last_rx = None
        self._hunting = False
        self._last_seq.clear()

    def reset_stats(self) -> None:
        """Zero the counters."""
        self.stats = DecoderStats()

    def poll(self, now: float) -> None:
        """Drop a partial block whose bytes have waited longer than the inter-byte timeout."""
        if not math.isfinite(now):
            raise ProtocolError("now is not finite: %r" % (now,))
        if self._last_rx is not None and now - self._last_rx > self.interbyte_timeout:
            if self._buf:
                self.stats.timeouts += 1
                self.stats.bytes_discarded += len(self._buf)
                self._buf.clear()
            # After a silence the next byte is most likely the start of a frame.
            self._hunting = False

    def feed(self, data: _BytesLike, now: float) -> List[Frame]:
        """Add received bytes (received at time ``now`` [s]) and return every frame completed by them."""
        self.poll(now)
        frames: List[Frame] = []
        if not data:
            return frames
        data = bytes(data)
        stats = self.stats
        stats.bytes_in += len(data)
        self._last_rx = now
        start = 0
        while True:
            end = data.find(0, start)
            if end < 0:
                self._append(data[start:])
                return frames
            if self._hunting:
                stats.bytes_discarded += end - start
                self._hunting = False
            elif self._buf:
                self._buf += data[start:end]
                block = bytes(self._buf)
                self._buf.clear()
                self._block(block, frames)
            elif end > start:
                self._block(data[start:end], frames)
            start = end + 1

    def _append(self, tail: bytes) -> None:
        """Keep the bytes of a block not terminated yet (or drop them while hunting)."""
        if self._hunting:
            self.stats.bytes_discarded += len(tail)
            return
        self._buf += tail
        if len(self._buf) > MAX_BLOCK:
            self.stats.overruns += 1
            self.stats.bytes_discarded += len(self._buf)
            self._buf.clear()
            self._hunting = True

    def _reject(self, counter: str, block: bytes) -> None:
        setattr(self.stats, counter, getattr(self.stats, counter) + 1)
        self.stats.bytes_discarded += len(block)

    def _block(self, block: bytes, frames: List[Frame]) -> None:
        """Judge one delimited, non-empty block; append the frame to ``frames`` if it is accepted."""
        if len(block) > MAX_BLOCK:
            self._reject("overruns", block)
            return
        try:
            pkt = cobs_decode(block)
        except ProtocolError:
            self._reject("framing_errors", block)
            return
        problem = _check_packet(pkt)
        if problem is not None:
            self._reject(problem[0], block)
            return
        stats = self.stats
        msg_type = pkt[1]
        cls = _FRAME_TYPES.get(msg_type)
        if cls is None:
            stats.unknown_types += 1
            return
        if self.accept is not None and msg_type not in self.accept:
            stats.unexpected_types += 1
            return
        seq = pkt[2] | (pkt[3] << 8)
        last = self._last_seq.get(msg_type)
        if last is not None:
            step = (seq - last) & 0xFFFF
            if step == 0:
                stats.duplicates += 1
                return
            if step != 1:
                stats.gaps += 1
                if step < 0x8000:
                    stats.frames_missed += step - 1
        self._last_seq[msg_type] = seq
        stats.frames += 1
        frames.append(cls.from_payload(seq, pkt[HEADER_SIZE:len(pkt) - CRC_SIZE]))
