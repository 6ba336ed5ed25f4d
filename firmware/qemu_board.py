"""The firmware's QEMU build on a pseudo-terminal, for the rostest and the bench (no ROS here).

QEMU's ``stm32vldiscovery`` (an STM32F100) runs ``build/firmware/qemu/usv_thruster.elf`` with
USART1 on a pty; a host opens that pty exactly like ``/dev/ttyUSB0``. QEMU also logs every
byte the firmware sends (the chardev's ``logfile``), so :class:`TelemetryTap` can read the
board's telemetry without taking a byte away from the host on the pty, like a logic analyser
clipped onto the TX line.

    board = QemuBoard(link_path="/tmp/fw/tty")
    board.start()            # builds if needed, boots QEMU, returns the pty path
    tap = TelemetryTap(board.log_path)
    ... tap.poll() -> [(time.monotonic(), TelemetryFrame), ...]
    board.stop()
"""

from __future__ import annotations

import ctypes
import os
import re
import shutil
import signal
import subprocess
import tempfile
import time
from typing import List, Optional, Tuple

from usv_docking.stm32.protocol import MSG_TELEMETRY, Decoder, TelemetryFrame

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "build", "firmware")
ELF = os.path.join(OUT, "qemu", "usv_thruster.elf")
QEMU = "qemu-system-arm"

__all__ = ["QemuBoardError", "qemu_available", "build", "QemuBoard", "TelemetryTap"]


class QemuBoardError(RuntimeError):
    """The firmware did not build, or QEMU did not start."""


def qemu_available() -> Optional[str]:
    """None when qemu-system-arm can run the stm32vldiscovery machine, else why not."""
    exe = shutil.which(QEMU)
    if exe is None:
        return "%s is not installed (tools/apt-packages.txt lists it; run make setup)" % QEMU
    r = subprocess.run([exe, "-machine", "help"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                       timeout=30)
    if "stm32vldiscovery" not in r.stdout:
        return "%s has no stm32vldiscovery machine (QEMU >= 6.2 needed)" % exe
    return None


def build() -> str:
    """``make -C firmware`` (incremental); returns the QEMU ELF's path."""
    r = subprocess.run(["make", "-s", "-C", os.path.join(ROOT, "firmware"), "O=" + OUT], stdout=subprocess.PIPE,
                       stderr=subprocess.STDOUT, text=True, timeout=300)
    if r.returncode != 0 or not os.path.exists(ELF):
        raise QemuBoardError("firmware build failed:\n%s" % r.stdout[-4000:])
    return ELF


def _die_with_parent() -> None:
    # QEMU goes when its starter goes, even on SIGKILL: no orphan keeps the pty.
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


class QemuBoard:
    """One QEMU process running the firmware, USART1 on a pty.

    Args:
        elf: the firmware image; None builds and uses build/firmware/qemu/usv_thruster.elf.
        link_path: keep a symlink to the pty here (a stable device path), or None.
        log_path: where QEMU logs the firmware's TX bytes; None: a temporary file.
    """

    def __init__(self, elf: Optional[str] = None, link_path: Optional[str] = None, log_path: Optional[str] = None):
        self.elf = elf
        self.link_path = link_path
        self._tmp = None
        if log_path is None:
            self._tmp = tempfile.mkdtemp(prefix="usv_fw_qemu_")
            log_path = os.path.join(self._tmp, "usart1_tx.log")
        self.log_path = log_path
        self.proc: Optional[subprocess.Popen] = None
        self.pty: Optional[str] = None
        self.started_at: Optional[float] = None

    def start(self, timeout: float = 20.0) -> str:
        """Boot QEMU; returns the pty path (or the symlink when ``link_path`` is set)."""
        why = qemu_available()
        if why:
            raise QemuBoardError(why)
        elf = self.elf or build()
        os.makedirs(os.path.dirname(os.path.abspath(self.log_path)), exist_ok=True)
        cmd = [QEMU, "-machine", "stm32vldiscovery", "-display", "none", "-monitor", "none",
               "-chardev", "pty,id=usart1,logfile=%s,logappend=off" % self.log_path,
               "-serial", "chardev:usart1", "-kernel", elf]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     preexec_fn=_die_with_parent)
        deadline = time.monotonic() + timeout
        line = ""
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            m = re.search(r"char device redirected to (/dev/pts/\d+)", line)
            if m:
                self.pty = m.group(1)
                break
            if not line and self.proc.poll() is not None:
                break
        if self.pty is None:
            self.stop()
            raise QemuBoardError("QEMU did not report its pty (last line: %r)" % line)
        self.started_at = time.monotonic()
        if self.link_path:
            os.makedirs(os.path.dirname(os.path.abspath(self.link_path)), exist_ok=True)
            tmp = self.link_path + ".tmp%d" % os.getpid()
            if os.path.lexists(tmp):
                os.unlink(tmp)
            os.symlink(self.pty, tmp)
            os.replace(tmp, self.link_path)
            return self.link_path
        return self.pty

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self) -> None:
        """Stop QEMU and remove the symlink."""
        if self.proc is not None:
            if self.proc.poll() is None:
                self.proc.terminate()
                try:
                    self.proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait(timeout=5)
            if self.proc.stdout:
                self.proc.stdout.close()
            self.proc = None
        if self.link_path and os.path.islink(self.link_path):
            os.unlink(self.link_path)

    def __enter__(self) -> "QemuBoard":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class TelemetryTap:
    """Decodes the firmware's telemetry from QEMU's TX log as it grows."""

    def __init__(self, log_path: str):
        self.log_path = log_path
        self.decoder = Decoder(accept=(MSG_TELEMETRY,))
        self._f = None

    def poll(self) -> List[Tuple[float, TelemetryFrame]]:
        """New telemetry since the last call, each with the time it was read [time.monotonic()]."""
        if self._f is None:
            try:
                self._f = open(self.log_path, "rb")  # noqa: SIM115 — kept open to tail it
            except FileNotFoundError:
                return []
        data = self._f.read()
        if not data:
            return []
        now = time.monotonic()
        return [(now, f) for f in self.decoder.feed(data, now) if isinstance(f, TelemetryFrame)]

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None
