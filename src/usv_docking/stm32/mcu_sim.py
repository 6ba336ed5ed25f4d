"""A simulated STM32 thruster board on a pseudo-terminal, no ROS.

Two layers:

* :class:`McuLogic` is the firmware's state machine with time passed in:
  the rules of docs/protocol.md (neutral after boot until an armed frame,
  watchdog to neutral 200 ms after the last valid command, hard PWM limits,
  undervoltage) and the telemetry it reports. Tests drive it with a fake
  clock; a firmware engineer can read it as the reference behaviour.
* :class:`McuSim` puts that logic behind a pty pair: it opens
  ``os.openpty()``, sets the slave raw (``tty.setraw``), and the host opens
  the slave path with pyserial exactly as it would ``/dev/ttyUSB0``. It
  decodes commands, replies with telemetry to every valid command and every
  ``telemetry_period`` besides, and reports the applied PWM through
  :attr:`McuSim.applied_pwm` and an ``on_pwm`` callback (what the simulator
  node uses to drive its thrusters). :meth:`McuSim.start` runs it in a
  background thread. Damaged commands are counted in the telemetry's
  ``rx_errors``; repeated ones (same ``seq`` as the last) are dropped
  unanswered and counted in :attr:`McuSim.decoder_stats` ``.duplicates``.

Device path: each pty gets a new ``/dev/pts/N``, so a stable path is needed
for reconnects. Give ``link_path`` (e.g. ``/tmp/usv_docking/stm32``) and the
sim keeps a symlink there pointing at the current slave. :meth:`McuSim.unplug`
closes the pty and removes the symlink (the host sees the port vanish: EIO
on its open descriptor, ENOENT on reopen); :meth:`McuSim.replug` opens a
fresh pty and points the symlink at it (replaced atomically), so a host
reopening the same path finds the new port. The MCU logic keeps running
while unplugged, like a board whose USB-serial adapter was pulled.
"""

from __future__ import annotations

import errno
import math
import os
import select
import threading
import time
import tty
from dataclasses import dataclass
from typing import Callable, List, Optional, Tuple

from usv_docking.stm32.protocol import (
    FAULT_LINK_TIMEOUT,
    FAULT_NOT_ARMED,
    FAULT_PWM_CLAMPED,
    FAULT_RX_ERROR,
    FAULT_UNDERVOLTAGE,
    MSG_COMMAND,
    CommandFrame,
    Decoder,
    Stm32Error,
    TelemetryFrame,
    encode,
)

__all__ = ["McuSimError", "McuConfig", "McuLogic", "McuSim", "applied_mode"]


#: Mode values as in ThrustCommand.msg (and control.cascade.Mode).
MODE_STOP, MODE_MANUAL, MODE_AUTO = 0, 1, 2


def applied_mode(armed: bool, host_mode: Optional[int], host_age: float, timeout: float) -> int:
    """The mode actually in force at the thrusters, for the simulated board's ``applied`` topic.

    The MCU itself knows only armed or not (the wire carries no mode): disarmed is STOP whatever
    the host asked; armed, the thrust comes from the host's mode in its latest command, when one
    was heard within ``timeout`` seconds (``host_age``). An armed board with no such command (a
    host that publishes none) reports AUTO.
    """
    if not armed:
        return MODE_STOP
    if host_mode in (MODE_MANUAL, MODE_AUTO) and 0.0 <= host_age <= timeout:
        return int(host_mode)
    return MODE_AUTO


class McuSimError(Stm32Error):
    """The simulated MCU could not be set up (bad configuration, pty or symlink failure)."""


@dataclass(frozen=True)
class McuConfig:
    """Firmware constants of the simulated board.

    Attributes:
        watchdog_timeout: neutral when no valid command arrives for this long [s].
        telemetry_period: periodic telemetry interval besides the replies [s]; 0 disables.
        reply_to_commands: send one telemetry frame per valid command.
        pwm_neutral: neutral pulse width [us].
        pwm_min, pwm_max: the MCU's own hard limits [us]; setpoints are clamped into them.
        supply_mv: simulated supply voltage [mV].
        undervoltage_mv: below this supply the outputs go neutral [mV]; 0 disables.
        interbyte_timeout: decoder inter-byte timeout [s].
    """

    watchdog_timeout: float = 0.2
    telemetry_period: float = 0.02
    reply_to_commands: bool = True
    pwm_neutral: int = 1500
    pwm_min: int = 1100
    pwm_max: int = 1900
    supply_mv: int = 12000
    undervoltage_mv: int = 10500
    interbyte_timeout: float = 0.05

    def __post_init__(self) -> None:
        if not (math.isfinite(self.watchdog_timeout) and self.watchdog_timeout > 0):
            raise McuSimError("watchdog_timeout must be > 0, got %r" % (self.watchdog_timeout,))
        if not (math.isfinite(self.telemetry_period) and self.telemetry_period >= 0):
            raise McuSimError("telemetry_period must be >= 0, got %r" % (self.telemetry_period,))
        if not 0 <= self.pwm_min <= self.pwm_neutral <= self.pwm_max <= 0xFFFF:
            raise McuSimError("need 0 <= pwm_min <= pwm_neutral <= pwm_max <= 65535")


class McuLogic:
    """The firmware state machine; every method takes the MCU time ``now`` [s].

    Rules (docs/protocol.md, "Watchdog and arming"):

    1. After boot the outputs are neutral and ``not_armed`` and
       ``link_timeout`` are set.
    2. A valid command frame with arm = 1 applies its setpoints (clamped into
       [pwm_min, pwm_max], ``pwm_clamped`` when that changed them) and clears
       both faults; with arm = 0 the outputs go neutral and ``not_armed`` is set.
    3. When no valid command has arrived for ``watchdog_timeout``, the outputs
       go neutral, the board disarms (``not_armed`` and ``link_timeout``), and
       ``watchdog_trips`` counts up once per trip. Only a new armed frame
       brings thrust back. Invalid frames never feed the watchdog.
    4. Supply below ``undervoltage_mv`` forces neutral while it lasts.

    "Valid" means what :class:`~usv_docking.stm32.protocol.Decoder` returns:
    a frame that passed every check (COBS, length, CRC-32, version) and is
    not a repeat of the last sequence number. :meth:`on_command` takes only
    such frames, so ARM can come from an intact frame alone; a damaged or
    repeated one is dropped before it reaches this class (damaged ones are
    counted through :meth:`on_rx_errors`, repeats in the decoder's
    ``duplicates``).
    """

    def __init__(self, config: McuConfig, now: float):
        self.config = config
        self.reboot(now)

    def reboot(self, now: float) -> None:
        """Power-on reset: neutral, disarmed, counters zero."""
        n = self.config.pwm_neutral
        self._boot = now
        self.armed = False
        self.link_ok = False
        self.last_valid_rx: Optional[float] = None
        self.echo_seq = 0
        self.setpoint: Tuple[int, int] = (n, n)
        self.applied: Tuple[int, int] = (n, n)
        self.clamped = False
        self.watchdog_trips = 0
        self.rx_errors = 0
        self._rx_error_since_telemetry = False
        self.tx_seq = 0
        self.supply_mv = self.config.supply_mv

    def _clamp(self, pwm: int) -> int:
        c = self.config
        return min(max(pwm, c.pwm_min), c.pwm_max)

    def on_command(self, frame: CommandFrame, now: float) -> None:
        """Handle one valid command frame."""
        self.last_valid_rx = now
        self.link_ok = True
        self.echo_seq = frame.seq
        if frame.arm:
            left, right = self._clamp(frame.pwm_left), self._clamp(frame.pwm_right)
            self.clamped = (left, right) != (frame.pwm_left, frame.pwm_right)
            self.setpoint = (left, right)
            self.armed = True
        else:
            self.clamped = False
            self.armed = False
        self.tick(now)

    def on_rx_errors(self, count: int) -> None:
        """Count bad frames the decoder rejected."""
        if count > 0:
            self.rx_errors = (self.rx_errors + count) & 0xFFFF
            self._rx_error_since_telemetry = True

    def tick(self, now: float) -> Tuple[int, int]:
        """Run the watchdog and output stage; returns the applied (left, right) PWM [us]."""
        c = self.config
        if self.link_ok and (self.last_valid_rx is None or now - self.last_valid_rx >= c.watchdog_timeout):
            self.link_ok = False
            self.armed = False
            self.watchdog_trips = (self.watchdog_trips + 1) & 0xFFFF
        n = c.pwm_neutral
        undervolt = c.undervoltage_mv > 0 and self.supply_mv < c.undervoltage_mv
        if self.armed and self.link_ok and not undervolt:
            self.applied = self.setpoint
        else:
            self.applied = (n, n)
        return self.applied

    def faults(self) -> int:
        """The current fault bitfield."""
        f = 0
        if not self.link_ok:
            f |= FAULT_LINK_TIMEOUT
        if not self.armed:
            f |= FAULT_NOT_ARMED
        if self.config.undervoltage_mv > 0 and self.supply_mv < self.config.undervoltage_mv:
            f |= FAULT_UNDERVOLTAGE
        if self.clamped and self.armed:
            f |= FAULT_PWM_CLAMPED
        if self._rx_error_since_telemetry:
            f |= FAULT_RX_ERROR
        return f

    def telemetry(self, now: float) -> TelemetryFrame:
        """The next telemetry frame (advances the MCU's sequence number)."""
        frame = TelemetryFrame(
            seq=self.tx_seq, echo_seq=self.echo_seq, pwm_left=self.applied[0], pwm_right=self.applied[1],
            faults=self.faults(), watchdog_trips=self.watchdog_trips, rx_errors=self.rx_errors,
            uptime_ms=int(max(0.0, now - self._boot) * 1000.0) & 0xFFFFFFFF,
            supply_mv=max(0, min(0xFFFF, int(self.supply_mv))))
        self.tx_seq = (self.tx_seq + 1) & 0xFFFF
        self._rx_error_since_telemetry = False
        return frame


class McuSim:
    """The simulated board on a pty; see the module docstring for the device-path rules.

    Args:
        link_path: where to keep a symlink to the current pty slave; None
            publishes the bare ``/dev/pts/N`` (which changes on every replug).
        config: firmware constants.
        clock: time source [s] (monotonic by default).
        on_pwm: ``f(left_us, right_us, now)`` called (from the sim thread when
            started) whenever the applied PWM changes, and once at open.
        poll_interval: longest sleep of the background loop [s]; bounds how
            late the watchdog can act.
    """

    def __init__(self, link_path: Optional[str] = None, config: Optional[McuConfig] = None, *,
                 clock: Callable[[], float] = time.monotonic,
                 on_pwm: Optional[Callable[[int, int, float], None]] = None, poll_interval: float = 0.002):
        self.config = config if config is not None else McuConfig()
        self.link_path = link_path
        self._clock = clock
        self._on_pwm = on_pwm
        self.poll_interval = float(poll_interval)
        self.logic = McuLogic(self.config, clock())
        self._decoder = Decoder(self.config.interbyte_timeout, accept=(MSG_COMMAND,))
        self._lock = threading.RLock()
        self._master: Optional[int] = None
        self._slave: Optional[int] = None
        self.slave_name: Optional[str] = None
        self._last_tx = -math.inf
        self._last_applied: Optional[Tuple[int, int]] = None
        self._rx_errors_seen = 0
        self._thread: Optional[threading.Thread] = None
        self._stop = threading.Event()
        self.commands_received = 0
        self.telemetry_sent = 0
        self.telemetry_dropped = 0
        self.last_error = ""

    # -- device -------------------------------------------------------------------

    @property
    def device_path(self) -> str:
        """The path a host opens: the symlink if configured, else the slave name."""
        if self.link_path is not None:
            return self.link_path
        if self.slave_name is None:
            raise McuSimError("the simulated MCU is not plugged in")
        return self.slave_name

    @property
    def plugged(self) -> bool:
        """A pty is open."""
        return self._master is not None

    @property
    def decoder_stats(self):
        """The MCU-side decoder counters (:class:`~usv_docking.stm32.protocol.DecoderStats`)."""
        return self._decoder.stats

    def open(self) -> str:
        """Open a pty pair (if not open) and publish its path; returns :attr:`device_path`."""
        with self._lock:
            if self._master is None:
                try:
                    master, slave = os.openpty()
                except OSError as e:
                    raise McuSimError("openpty failed: %s" % e) from e
                # Raw: no echo of the host's bytes back to it, no line editing,
                # no CR/LF mangling of binary frames.
                tty.setraw(slave)
                os.set_blocking(master, False)
                self._master, self._slave = master, slave
                self.slave_name = os.ttyname(slave)
                self._decoder.reset()
                self._publish_link()
            path = self.device_path
        self._report_pwm(self._clock(), force=True)
        return path

    def _publish_link(self) -> None:
        if self.link_path is None or self.slave_name is None:
            return
        directory = os.path.dirname(self.link_path)
        if directory:
            os.makedirs(directory, exist_ok=True)
        tmp = "%s.tmp%d" % (self.link_path, os.getpid())
        try:
            if os.path.lexists(tmp):
                os.unlink(tmp)
            os.symlink(self.slave_name, tmp)
            os.replace(tmp, self.link_path)  # atomic: a host never sees a half-made link
        except OSError as e:
            raise McuSimError("cannot publish %s -> %s: %s" % (self.link_path, self.slave_name, e)) from e

    def _remove_link(self) -> None:
        if self.link_path is not None and os.path.islink(self.link_path):
            try:
                os.unlink(self.link_path)
            except FileNotFoundError:
                pass

    def unplug(self) -> None:
        """Close the pty and remove the symlink: to the host, the port has vanished."""
        with self._lock:
            self._remove_link()
            for fd in (self._master, self._slave):
                if fd is not None:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
            self._master = self._slave = None
            self.slave_name = None
            self._decoder.reset()

    def replug(self) -> str:
        """Unplug (if plugged) and open a fresh pty; returns the device path to reopen."""
        self.unplug()
        return self.open()

    def reboot(self) -> None:
        """Reset the MCU logic (power cycle): neutral, disarmed, uptime and counters zero."""
        with self._lock:
            self.logic.reboot(self._clock())
        self._report_pwm(self._clock())

    def set_supply_mv(self, mv: int) -> None:
        """Change the simulated supply voltage [mV] (for undervoltage tests)."""
        with self._lock:
            self.logic.supply_mv = int(mv)

    @property
    def applied_pwm(self) -> Tuple[int, int]:
        """(left, right) pulse widths the ESCs get now [us]."""
        return self.logic.applied

    # -- running -------------------------------------------------------------------

    def step(self, now: Optional[float] = None) -> None:
        """One firmware iteration: read and decode, act, run the watchdog, send telemetry."""
        now = self._clock() if now is None else float(now)
        with self._lock:
            replies: List[TelemetryFrame] = []
            data = self._read_available()
            if data:
                for frame in self._decoder.feed(data, now):
                    if isinstance(frame, CommandFrame):
                        self.commands_received += 1
                        self.logic.on_command(frame, now)
                        if self.config.reply_to_commands:
                            replies.append(self.logic.telemetry(now))
            else:
                self._decoder.poll(now)
            errors = self._decoder.stats.rx_errors
            self.logic.on_rx_errors(errors - self._rx_errors_seen)
            self._rx_errors_seen = errors
            self.logic.tick(now)
            period = self.config.telemetry_period
            if not replies and period > 0 and now - self._last_tx >= period:
                replies.append(self.logic.telemetry(now))
            for t in replies:
                self._write(encode(t), now)
        self._report_pwm(now)

    def _read_available(self) -> bytes:
        if self._master is None:
            return b""
        chunks = []
        while True:
            try:
                chunk = os.read(self._master, 4096)
            except BlockingIOError:
                break
            except OSError as e:
                # EIO: no slave descriptor open. Cannot happen while we hold
                # our own, but a closed pty must not kill the firmware loop.
                if e.errno != errno.EIO:
                    self.last_error = "pty read: %s" % e
                break
            if not chunk:
                break
            chunks.append(chunk)
        return b"".join(chunks)

    def _write(self, data: bytes, now: float) -> None:
        if self._master is None:
            self.telemetry_dropped += 1
            return
        try:
            n = os.write(self._master, data)
        except BlockingIOError:
            # Nobody is reading the slave and its buffer is full: a real UART
            # would just clock the bytes out into nothing.
            self.telemetry_dropped += 1
            return
        except OSError as e:
            self.last_error = "pty write: %s" % e
            self.telemetry_dropped += 1
            return
        if n != len(data):
            self.telemetry_dropped += 1
            return
        self._last_tx = now
        self.telemetry_sent += 1

    def _report_pwm(self, now: float, force: bool = False) -> None:
        applied = self.logic.applied
        if self._on_pwm is not None and (force or applied != self._last_applied):
            self._last_applied = applied
            self._on_pwm(applied[0], applied[1], now)
        else:
            self._last_applied = applied

    def _run(self) -> None:
        while not self._stop.is_set():
            master = self._master
            if master is not None:
                try:
                    select.select([master], [], [], self.poll_interval)
                except (OSError, ValueError):
                    # The fd was closed by unplug() under our feet; next loop sees None.
                    time.sleep(self.poll_interval)
            else:
                time.sleep(self.poll_interval)
            try:
                self.step()
            except Stm32Error as e:
                self.last_error = str(e)

    def start(self) -> str:
        """Open (if needed) and run the firmware loop in a daemon thread; returns :attr:`device_path`."""
        path = self.open()
        if self._thread is None or not self._thread.is_alive():
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="mcu_sim", daemon=True)
            self._thread.start()
        return path

    def stop(self) -> None:
        """Stop the loop thread and close the pty (removing the symlink)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self.unplug()

    def __enter__(self) -> "McuSim":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
