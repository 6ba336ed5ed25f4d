"""SerialLink: a byte log replayed through a real pty opened with pyserial, and error paths with a fake port."""

from __future__ import annotations

import itertools
import math
import os
import threading
import time
import tty

import pytest
import serial

from usv_docking.stm32.link import LinkError, LinkState, SerialLink
from usv_docking.stm32.protocol import (
    COMMAND_FRAME_SIZE,
    CommandFrame,
    ProtocolError,
    TelemetryFrame,
    decode_frame,
    encode,
)

pytestmark = pytest.mark.py38  # every wait below has its own deadline: no pytest-timeout needed

DATA = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data")


def _read_log(path):
    """[(kind, bytes or pause seconds)] from the hex byte log."""
    chunks = []
    with open(path) as f:
        for line in f:
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            kind, _, rest = line.partition(" ")
            chunks.append((kind, float(rest) if kind == "pause" else bytes.fromhex(rest)))
    return chunks


def test_byte_log_replayed_through_a_pty_yields_exactly_the_valid_frames():
    chunks = _read_log(os.path.join(DATA, "stm32_bytelog.hex"))
    # What the log says must come out, built without the streaming decoder.
    expected, current = [], b""
    for kind, data in chunks:
        if kind == "valid":
            if current:
                expected.append(decode_frame(current))
            current = data
        elif kind == "cont":
            current += data
        elif kind != "pause" and current:
            expected.append(decode_frame(current))
            current = b""
    if current:
        expected.append(decode_frame(current))
    assert [f.seq for f in expected] == list(range(100, 107))

    master, slave = os.openpty()
    tty.setraw(slave)
    link = SerialLink(os.ttyname(slave), write_timeout=0.5, interbyte_timeout=0.3)  # roomy: a loaded CI box stalls threads
    try:
        assert link.open()
        done = threading.Event()

        def writer():
            for kind, data in chunks:
                if kind == "pause":
                    time.sleep(data)
                else:
                    os.write(master, data)
            done.set()

        th = threading.Thread(target=writer, daemon=True)
        th.start()
        got = []
        deadline = time.monotonic() + 10.0
        quiet_since = None
        while time.monotonic() < deadline:
            got += link.poll()
            if done.is_set():
                quiet_since = quiet_since or time.monotonic()
                if time.monotonic() - quiet_since > 1.0:  # let the trailing partial time out
                    break
            time.sleep(0.002)
        th.join(1.0)
        link.poll()
        assert got == expected
        s = link.stats
        assert s.frames_received == 7
        assert s.crc_errors >= 1  # the bit flip
        assert s.framing_errors + s.length_errors >= 3  # leading garbage, torn frame, boot text
        assert s.version_errors >= 1
        assert s.timeouts >= 2  # the paused partial and the trailing one
        assert (s.duplicates, s.gaps, s.frames_missed) == (0, 0, 0)  # seq 100 .. 106, none lost
        assert link.state is LinkState.CONNECTED
    finally:
        link.close()
        os.close(master)
        os.close(slave)


class FakePort:
    """Enough of serial.Serial for SerialLink: an rx buffer and switchable failures."""

    def __init__(self):
        self.rx = bytearray()
        self.tx = bytearray()
        self.fail_read = None
        self.fail_write = None
        self.closed = False

    def read(self, n):
        if self.fail_read is not None:
            raise self.fail_read
        data, self.rx[:] = bytes(self.rx[:n]), self.rx[n:]
        return data

    def write(self, data):
        if self.fail_write is not None:
            raise self.fail_write
        self.tx += data
        return len(data)

    def reset_input_buffer(self):
        self.rx.clear()

    def close(self):
        self.closed = True


class FakeFactory:
    def __init__(self):
        self.ports = []
        self.missing = False
        self.calls = []

    def __call__(self, port, baudrate, timeout, write_timeout):
        self.calls.append((port, baudrate, timeout, write_timeout))
        if self.missing:
            raise serial.SerialException("[Errno 2] could not open port %s" % port)
        p = FakePort()
        self.ports.append(p)
        return p


_TELEMETRY_SEQ = itertools.count(1000)


def _telemetry(echo, seq=None):
    """A telemetry frame echoing ``echo``; by default with the next MCU seq (a repeat would be dropped)."""
    seq = next(_TELEMETRY_SEQ) & 0xFFFF if seq is None else seq
    return encode(TelemetryFrame(seq, echo, 1500, 1500, 0, 0, 0, 0, 0))


def make_link(**kw):
    fac = FakeFactory()
    link = SerialLink("/dev/fake0", serial_factory=fac, reconnect_interval=0.5, clock=lambda: 0.0,
                      initial_seq=0, **kw)
    return link, fac


def test_open_failure_is_counted_and_retried_at_the_interval():
    link, fac = make_link()
    fac.missing = True
    assert link.send_command(1500, 1500, False, now=0.0) is None  # no exception
    assert link.state is LinkState.DISCONNECTED
    assert link.stats.open_failures == 1 and "could not open" in link.last_error
    link.poll(now=0.2)
    assert len(fac.calls) == 1  # not yet: reconnect_interval is 0.5 s
    fac.missing = False
    link.poll(now=0.6)
    assert link.connected and len(fac.calls) == 2
    assert fac.calls[-1] == ("/dev/fake0", 115200, 0, 0.02)
    assert link.stats.opens == 1 and link.stats.reconnects == 0


def test_freshness_needs_an_echo_of_this_connection_and_recent_telemetry():
    link, fac = make_link()
    assert link.open(now=0.0)
    port = fac.ports[-1]
    assert not link.telemetry_fresh(0.0, 0.2)
    port.rx += _telemetry(echo=77)  # echoes nothing we sent on this connection
    assert len(link.poll(now=0.01)) == 1
    assert not link.telemetry_fresh(0.01, 0.2)
    seq = link.send_command(1600, 1400, True, now=1.0)
    assert seq == 0
    assert decode_frame(bytes(port.tx)) == CommandFrame(0, 1600, 1400, True)
    port.rx += _telemetry(echo=seq)
    link.poll(now=1.004)
    assert link.telemetry_fresh(1.004, 0.2)
    assert link.stats.rtt_ms_last == pytest.approx(4.0)
    assert link.rtt_ms == [pytest.approx(4.0)]
    assert not link.telemetry_fresh(1.3, 0.2)  # telemetry got old
    # Periodic frames echoing the same seq keep it fresh without new RTT samples.
    port.rx += _telemetry(echo=seq, seq=1)
    link.poll(now=1.25)
    assert link.telemetry_fresh(1.3, 0.2) and len(link.rtt_ms) == 1
    assert link.stats.frames_sent == 1 and link.stats.frames_received == 3


@pytest.mark.parametrize("failure", ["read", "write", "timeout"])
def test_port_errors_disconnect_without_raising_and_reconnect(failure):
    link, fac = make_link()
    link.open(now=0.0)
    seq = link.send_command(1600, 1600, True, now=0.0)
    fac.ports[-1].rx += _telemetry(echo=seq)
    link.poll(now=0.005)
    assert link.telemetry_fresh(0.005, 0.2)
    port = fac.ports[-1]
    if failure == "read":
        port.fail_read = serial.SerialException("device reports readiness to read but returned no data")
        assert link.poll(now=0.02) == []
    elif failure == "write":
        port.fail_write = OSError(5, "Input/output error")
        assert link.send_command(1600, 1600, True, now=0.02) is None
    else:
        port.fail_write = serial.SerialTimeoutException("Write timeout")
        assert link.send_command(1600, 1600, True, now=0.02) is None
    assert link.state is LinkState.DISCONNECTED
    assert port.closed
    assert not link.telemetry_fresh(0.02, 10.0)
    assert link.stats.disconnects == 1
    # Reopened at the interval; still no thrust until a fresh echo on the new port.
    assert link.send_command(1600, 1600, True, now=0.3) is None
    seq2 = link.send_command(1600, 1600, True, now=0.6)
    assert seq2 is not None and link.connected
    assert link.stats.reconnects == 1
    assert not link.telemetry_fresh(0.6, 0.2)
    fac.ports[-1].rx += _telemetry(echo=seq)  # an echo of the old connection does not count
    link.poll(now=0.61)
    assert not link.telemetry_fresh(0.61, 0.2)
    fac.ports[-1].rx += _telemetry(echo=seq2)
    link.poll(now=0.62)
    assert link.telemetry_fresh(0.62, 0.2)


def test_open_flushes_stale_input_and_sequence_wraps():
    fac = FakeFactory()
    link = SerialLink("/dev/fake0", serial_factory=fac, initial_seq=0xFFFF)
    link.open(now=0.0)
    port = fac.ports[-1]
    assert link.send_command(1500, 1500, False, now=0.0) == 0xFFFF
    assert link.send_command(1500, 1500, False, now=0.0) == 0
    assert len(port.tx) == 2 * COMMAND_FRAME_SIZE
    # Bytes queued before the open are gone; the default first seq is random.
    stale = FakeFactory()
    real_call = stale.__call__

    def with_backlog(*args):
        p = real_call(*args)
        p.rx += _telemetry(echo=0)
        return p

    backlog = SerialLink("/dev/fake1", serial_factory=with_backlog)
    backlog.open(now=0.0)
    assert backlog.poll(now=0.0) == []
    seqs = set()
    for _ in range(8):
        fresh = SerialLink("/dev/x", serial_factory=FakeFactory())
        seqs.add(fresh.send_command(1500, 1500, False, now=0.0))
    assert None not in seqs and len(seqs) > 1


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf"), None, 70000, -1])
def test_bad_setpoints_raise_protocol_error_before_anything_happens(bad):
    link, fac = make_link()
    link.open(now=0.0)
    for left, right in ((bad, 1500), (1500, bad)):
        with pytest.raises(ProtocolError):
            link.send_command(left, right, True, now=0.0)
    assert fac.ports[-1].tx == bytearray() and link.stats.frames_sent == 0
    assert link.send_command(1500.0, 1500, False, now=0.0) == 0  # the sequence did not move
    assert decode_frame(bytes(fac.ports[-1].tx)) == CommandFrame(0, 1500, 1500, False)


def test_duplicate_telemetry_is_dropped_and_gaps_are_counted():
    link, fac = make_link()
    link.open(now=0.0)
    seq = link.send_command(1600, 1600, True, now=0.0)
    port = fac.ports[-1]
    port.rx += _telemetry(echo=seq, seq=10)
    assert len(link.poll(now=0.01)) == 1
    # The same frame again (a repeating adapter): dropped, so it cannot keep the link fresh.
    port.rx += _telemetry(echo=seq, seq=10)
    assert link.poll(now=0.15) == []
    assert link.latest_telemetry_time == 0.01 and not link.telemetry_fresh(0.25, 0.2)
    port.rx += _telemetry(echo=seq, seq=13)
    assert len(link.poll(now=0.3)) == 1
    s = link.stats
    assert (s.frames_received, s.duplicates, s.gaps, s.frames_missed) == (2, 1, 1, 2)
    # A reconnect is a new stream: the same number is not a duplicate there.
    link.close()
    link.open(now=1.0)
    fac.ports[-1].rx += _telemetry(echo=0, seq=13)
    assert len(link.poll(now=1.01)) == 1 and link.stats.duplicates == 1


def test_bad_construction_and_percentiles():
    with pytest.raises(LinkError):
        SerialLink("")
    with pytest.raises(LinkError):
        SerialLink("/dev/x", write_timeout=0.0)
    link, fac = make_link()
    assert math.isnan(link.rtt_percentile(50))
    link.open(now=0.0)
    for k in range(10):
        seq = link.send_command(1500, 1500, False, now=float(k))
        fac.ports[-1].rx += _telemetry(echo=seq)
        link.poll(now=k + (k + 1) / 1000.0)
    assert link.rtt_percentile(50) == pytest.approx(5.0)
    assert link.rtt_percentile(100) == pytest.approx(10.0)
    with link:
        pass
    assert link.state is LinkState.DISCONNECTED
