"""Host side of the STM32 UART link on pyserial: send commands, read telemetry, survive the port vanishing.

Rules:

* No exception from the port reaches the caller. Any open, read or write
  error (the USB adapter pulled, the pty's master closed, a write timeout)
  closes the port, moves :attr:`SerialLink.state` to DISCONNECTED, counts it,
  and later calls try to reopen the same path every ``reconnect_interval``.
* After every (re)connect no thrust is considered valid until *fresh*
  telemetry arrives: :meth:`SerialLink.telemetry_fresh` is False until the
  MCU has echoed a command sent on this connection, and again whenever the
  newest telemetry is older than ``max_age``. Bytes that were waiting in the
  port when it opened are flushed, so stale telemetry cannot pass as fresh.
* Only intact telemetry counts: the decoder drops damaged frames whole and
  drops a repeat of the last sequence number (``stats.duplicates``), so a
  repeated frame cannot keep telemetry fresh; skipped numbers are counted in
  ``stats.gaps`` and ``stats.frames_missed``.
* Time is passed in (``now`` [s]) or read from an injected ``clock``
  (default :func:`time.monotonic`); every ``now`` must come from that one
  clock. The serial link runs on wall time even in simulation: use the
  monotonic clock here and ROS time for message stamps.
* Not thread-safe: call :meth:`poll` and :meth:`send_command` from one
  thread (the node's control timer), ideally ``poll`` first each cycle.

Round-trip time is measured from :meth:`send_command` to the :meth:`poll`
that reads the telemetry echoing that sequence number, so it includes how
late the caller polls.
"""

from __future__ import annotations

import collections
import enum
import errno
import math
import random
import time
from dataclasses import dataclass
from typing import Any, Callable, Deque, List, Optional, Tuple

import serial

from usv_docking.stm32.protocol import (
    MSG_TELEMETRY,
    CommandFrame,
    Decoder,
    ProtocolError,
    Stm32Error,
    TelemetryFrame,
    encode,
)

__all__ = ["LinkError", "LinkState", "LinkStats", "SerialLink", "open_error_hint", "open_serial"]

#: The decoder counters that :attr:`SerialLink.stats` folds in, by the same names.
_DECODER_COUNTERS = ("framing_errors", "length_errors", "crc_errors", "version_errors", "overruns", "timeouts",
                     "duplicates", "gaps", "frames_missed")


class LinkError(Stm32Error):
    """A link misconfiguration (bad port name type, bad timeouts); raised at construction only."""


class LinkState(enum.Enum):
    """Connection state of a :class:`SerialLink`."""

    DISCONNECTED = "disconnected"
    CONNECTED = "connected"


@dataclass
class LinkStats:
    """Counters of a :class:`SerialLink`; decoder counters are summed over every connection.

    Attributes:
        frames_sent: command frames written.
        frames_received: telemetry frames decoded (duplicates not included).
        framing_errors, length_errors, crc_errors, version_errors, overruns,
        timeouts: bad or torn frames, from the decoder.
        duplicates, gaps, frames_missed: telemetry sequence numbers, from the decoder.
        opens: successful opens, first one included.
        reconnects: successful opens after a disconnect.
        open_failures: failed open attempts.
        disconnects: connections lost to an error (not counting :meth:`SerialLink.close`).
        write_errors, read_errors: the errors behind those disconnects.
        rtt_ms_last: last round-trip time [ms], NaN before the first.
    """

    frames_sent: int = 0
    frames_received: int = 0
    framing_errors: int = 0
    length_errors: int = 0
    crc_errors: int = 0
    version_errors: int = 0
    overruns: int = 0
    timeouts: int = 0
    duplicates: int = 0
    gaps: int = 0
    frames_missed: int = 0
    opens: int = 0
    reconnects: int = 0
    open_failures: int = 0
    disconnects: int = 0
    write_errors: int = 0
    read_errors: int = 0
    rtt_ms_last: float = float("nan")


def open_serial(port: str, baudrate: int, timeout: float, write_timeout: float) -> Any:
    """Open ``port`` with pyserial the way the link needs it: non-blocking reads, write timeout, exclusive."""
    return serial.Serial(port, baudrate, timeout=timeout, write_timeout=write_timeout, exclusive=True)


#: errno values of a failed open, by what the user has to do about them.
_MISSING = (errno.ENOENT, errno.ENODEV, errno.ENXIO, errno.ENOTDIR)
_PERMISSION = (errno.EACCES, errno.EPERM)
_BUSY = (errno.EBUSY, errno.EAGAIN, errno.EWOULDBLOCK)


def open_error_hint(port: str, exc: BaseException) -> Tuple[str, str]:
    """Why ``port`` did not open and what to do, as ``(kind, sentence)``; kind is missing, permission, busy or other.

    ``exc`` is what opening raised (pyserial's SerialException carries the OS errno; an
    exclusive lock held by another process is EAGAIN).
    """
    code = getattr(exc, "errno", None)
    text = str(exc)
    if code in _MISSING:
        return "missing", ("cannot open the STM32 port %s: no such device. Is the STM32's USB-serial adapter "
                           "plugged in and powered? `ls -l /dev/serial/by-id/` lists the adapters; give yours with "
                           "port:=/dev/serial/by-id/... or a udev rule's stable name (docs/commissioning.md, "
                           "\"Serial port\")" % port)
    if code in _PERMISSION:
        return "permission", ("cannot open the STM32 port %s: permission denied. Add this user to the dialout group "
                              "(`sudo usermod -aG dialout $USER`, then log out and in) or install the udev rule in "
                              "docs/commissioning.md, \"Serial port\"" % port)
    if code in _BUSY or "lock" in text.lower():
        return "busy", ("cannot open the STM32 port %s: it is busy, another process has it open (a second "
                        "controller_node, a serial console, ModemManager). `fuser -v %s` names it; stop it "
                        "(`sudo systemctl stop ModemManager` for ModemManager)" % (port, port))
    return "other", "cannot open the STM32 port %s: %s" % (port, text)


class SerialLink:
    """Command/telemetry link to the STM32 over a serial port (or the simulator's pty).

    Args:
        port: device path, e.g. ``/dev/ttyUSB0`` or the stm32_sim symlink.
        baudrate: UART speed [baud].
        write_timeout: pyserial write timeout [s]; a timeout is a link fault.
        reconnect_interval: wait between reopen attempts [s].
        interbyte_timeout: decoder inter-byte timeout [s].
        clock: time source used when a method's ``now`` is omitted [s].
        serial_factory: ``f(port, baudrate, timeout, write_timeout)`` returning
            an object with pyserial's ``read/write/close/reset_input_buffer``;
            tests inject fakes, the default is :func:`open_serial`.
        rtt_window: how many round-trip samples to keep for percentiles.
        initial_seq: first sequence number; None (default) picks a random one,
            so telemetry still queued from a previous host process cannot echo
            a number this process has just sent and pass as fresh.
    """

    def __init__(self, port: str, baudrate: int = 115200, *, write_timeout: float = 0.02,
                 reconnect_interval: float = 0.5, interbyte_timeout: float = 0.05,
                 clock: Callable[[], float] = time.monotonic,
                 serial_factory: Optional[Callable[..., Any]] = None, rtt_window: int = 2000,
                 initial_seq: Optional[int] = None):
        if not isinstance(port, str) or not port:
            raise LinkError("port must be a non-empty string, got %r" % (port,))
        for name, v in (("write_timeout", write_timeout), ("reconnect_interval", reconnect_interval)):
            if not (math.isfinite(v) and v > 0):
                raise LinkError("%s must be > 0, got %r" % (name, v))
        self.port = port
        self.baudrate = int(baudrate)
        self.write_timeout = float(write_timeout)
        self.reconnect_interval = float(reconnect_interval)
        self._clock = clock
        self._factory = serial_factory if serial_factory is not None else open_serial
        self._decoder = Decoder(interbyte_timeout, accept=(MSG_TELEMETRY,))
        self._ser: Any = None
        self._state = LinkState.DISCONNECTED
        self._next_attempt = -math.inf
        self._seq = random.SystemRandom().randrange(0x10000) if initial_seq is None else int(initial_seq) & 0xFFFF
        self._pending: "collections.OrderedDict[int, float]" = collections.OrderedDict()
        self._acked = False
        self._connected_since: Optional[float] = None
        self._stats = LinkStats()
        self._rtt: Deque[float] = collections.deque(maxlen=max(1, int(rtt_window)))
        self.latest_telemetry: Optional[TelemetryFrame] = None
        self.latest_telemetry_time: Optional[float] = None
        self.last_error = ""
        #: ``(kind, sentence)`` from :func:`open_error_hint` while the port fails to open, else None.
        self.open_problem: Optional[Tuple[str, str]] = None

    # -- state ---------------------------------------------------------------

    @property
    def state(self) -> LinkState:
        """CONNECTED or DISCONNECTED."""
        return self._state

    @property
    def connected(self) -> bool:
        """The port is open."""
        return self._state is LinkState.CONNECTED

    @property
    def stats(self) -> LinkStats:
        """A snapshot of the counters (decoder counters folded in)."""
        s = self._stats
        d = self._decoder.stats
        for name in _DECODER_COUNTERS:
            setattr(s, name, getattr(d, name))
        return LinkStats(**s.__dict__)

    @property
    def rtt_ms(self) -> List[float]:
        """The kept round-trip samples [ms], oldest first."""
        return list(self._rtt)

    def rtt_percentile(self, q: float) -> float:
        """The ``q``-th percentile (0..100, nearest rank) of the kept round-trip samples [ms]; NaN if none."""
        if not self._rtt:
            return float("nan")
        xs = sorted(self._rtt)
        k = min(len(xs) - 1, max(0, int(math.ceil(q / 100.0 * len(xs))) - 1))
        return xs[k]

    def telemetry_fresh(self, now: Optional[float] = None, max_age: float = 0.2) -> bool:
        """True when thrust may be trusted to reach the ESCs.

        Needs: the port open, the MCU having echoed a command sent on this
        connection, and the newest telemetry no older than ``max_age`` [s].
        """
        if not self.connected or not self._acked or self.latest_telemetry_time is None:
            return False
        now = self._now(now)
        return now - self.latest_telemetry_time <= max_age

    # -- opening and closing -------------------------------------------------------

    def _now(self, now: Optional[float]) -> float:
        return self._clock() if now is None else float(now)

    def open(self, now: Optional[float] = None) -> bool:
        """Try once to open the port now; True when connected. Never raises on port errors."""
        if self.connected:
            return True
        now = self._now(now)
        self._next_attempt = now + self.reconnect_interval
        try:
            ser = self._factory(self.port, self.baudrate, 0, self.write_timeout)
            try:
                # Telemetry that queued while nobody listened is stale by definition.
                ser.reset_input_buffer()
            except (OSError, ValueError, AttributeError):
                pass
        except (OSError, ValueError) as e:  # serial.SerialException is an OSError
            self._stats.open_failures += 1
            self.last_error = "open %s failed: %s" % (self.port, e)
            self.open_problem = open_error_hint(self.port, e)
            return False
        self._ser = ser
        self._state = LinkState.CONNECTED
        self._connected_since = now
        self._decoder.reset()
        self._pending.clear()
        self._acked = False
        if self._stats.opens > 0:
            self._stats.reconnects += 1
        self._stats.opens += 1
        self.last_error = ""
        self.open_problem = None
        return True

    def close(self) -> None:
        """Close the port (not counted as a fault). A later :meth:`poll` reopens it."""
        self._close_port()
        self._state = LinkState.DISCONNECTED
        self._acked = False

    def __enter__(self) -> "SerialLink":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _close_port(self) -> None:
        ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except (OSError, ValueError):
                pass  # it is gone either way

    def _fault(self, now: float, what: str, exc: BaseException) -> None:
        self._close_port()
        self._state = LinkState.DISCONNECTED
        self._acked = False
        self._stats.disconnects += 1
        self._next_attempt = now + self.reconnect_interval
        self.last_error = "%s on %s: %s" % (what, self.port, exc)

    def _maybe_reconnect(self, now: float) -> None:
        if not self.connected and now >= self._next_attempt:
            self.open(now)

    # -- traffic -----------------------------------------------------------------

    def send_command(self, pwm_left: int, pwm_right: int, arm: bool, now: Optional[float] = None) -> Optional[int]:
        """Send one command frame; returns its sequence number, or None when the port is not open.

        Port errors disconnect (see the module rules) and return None.
        Raises :class:`~usv_docking.stm32.protocol.ProtocolError` only for
        setpoints that are not finite numbers or do not fit uint16 (a caller
        bug, not a link fault), before anything else happens.
        """
        try:
            left, right = int(pwm_left), int(pwm_right)
        except (TypeError, ValueError, OverflowError) as e:  # NaN: ValueError, inf: OverflowError
            raise ProtocolError("PWM setpoints must be finite numbers, got %r, %r" % (pwm_left, pwm_right)) from e
        seq = self._seq
        data = encode(CommandFrame(seq, left, right, bool(arm)))
        now = self._now(now)
        self._maybe_reconnect(now)
        if not self.connected:
            return None
        try:
            n = self._ser.write(data)
        except (OSError, ValueError) as e:  # SerialTimeoutException is a SerialException
            self._stats.write_errors += 1
            self._fault(now, "write failed", e)
            return None
        if n is not None and n != len(data):
            self._stats.write_errors += 1
            self._fault(now, "short write", OSError("%s of %d bytes" % (n, len(data))))
            return None
        self._seq = (seq + 1) & 0xFFFF
        self._stats.frames_sent += 1
        self._pending[seq] = now
        while len(self._pending) > 256:
            self._pending.popitem(last=False)
        return seq

    def poll(self, now: Optional[float] = None, max_reads: int = 16) -> List[TelemetryFrame]:
        """Reconnect if due, read what the port has (without blocking), return new telemetry frames."""
        now = self._now(now)
        self._maybe_reconnect(now)
        frames: List[TelemetryFrame] = []
        if not self.connected:
            return frames
        for _ in range(max(1, max_reads)):
            try:
                data = self._ser.read(4096)
            except (OSError, ValueError) as e:
                self._stats.read_errors += 1
                self._fault(now, "read failed", e)
                return frames
            if not data:
                break
            for f in self._decoder.feed(data, now):
                if isinstance(f, TelemetryFrame):
                    self._on_telemetry(f, now)
                    frames.append(f)
        self._decoder.poll(now)
        return frames

    def _on_telemetry(self, f: TelemetryFrame, now: float) -> None:
        self._stats.frames_received += 1
        self.latest_telemetry = f
        self.latest_telemetry_time = now
        sent = self._pending.get(f.echo_seq)
        if sent is None:
            return  # a periodic frame echoing an already-acknowledged (or old) command
        rtt = (now - sent) * 1000.0
        self._stats.rtt_ms_last = rtt
        self._rtt.append(rtt)
        self._acked = True
        # The echo acknowledges this command and supersedes every older one.
        while self._pending:
            seq, _ = self._pending.popitem(last=False)
            if seq == f.echo_seq:
                break
