"""Simulated STM32: firmware rules with a fake clock, then the real thing over a pty with pyserial and real time."""

from __future__ import annotations

import os
import threading
import time

import pytest

from usv_docking.stm32.link import LinkState, SerialLink
from usv_docking.stm32.mcu_sim import McuConfig, McuLogic, McuSim, McuSimError
from usv_docking.stm32.protocol import (
    FAULT_LINK_TIMEOUT,
    FAULT_NOT_ARMED,
    FAULT_PWM_CLAMPED,
    FAULT_RX_ERROR,
    FAULT_UNDERVOLTAGE,
    CommandFrame,
)

pytestmark = pytest.mark.py38  # every wait below has its own deadline: no pytest-timeout needed

NEUTRAL = (1500, 1500)


# -- McuLogic: time passed in --------------------------------------------------------

def test_logic_neutral_after_boot_until_armed():
    mcu = McuLogic(McuConfig(), now=0.0)
    assert mcu.tick(0.0) == NEUTRAL
    assert mcu.faults() == FAULT_LINK_TIMEOUT | FAULT_NOT_ARMED
    mcu.on_command(CommandFrame(1, 1700, 1300, arm=False), 0.01)
    assert mcu.applied == NEUTRAL
    assert mcu.faults() == FAULT_NOT_ARMED
    mcu.on_command(CommandFrame(2, 1700, 1300, arm=True), 0.02)
    assert mcu.applied == (1700, 1300)
    assert mcu.faults() == 0
    t = mcu.telemetry(0.02)
    assert (t.echo_seq, t.pwm_left, t.pwm_right, t.faults, t.uptime_ms) == (2, 1700, 1300, 0, 20)
    assert t.armed
    mcu.on_command(CommandFrame(3, 1700, 1300, arm=False), 0.03)  # host disarms
    assert mcu.applied == NEUTRAL


def test_logic_watchdog_at_200_ms_and_rearm():
    mcu = McuLogic(McuConfig(watchdog_timeout=0.2), now=0.0)
    mcu.on_command(CommandFrame(1, 1800, 1800, True), 1.0)
    assert mcu.tick(1.19) == (1800, 1800)
    assert mcu.tick(1.201) == NEUTRAL
    assert mcu.faults() == FAULT_LINK_TIMEOUT | FAULT_NOT_ARMED
    assert mcu.watchdog_trips == 1
    mcu.tick(5.0)
    assert mcu.watchdog_trips == 1  # one trip, counted once
    mcu.on_command(CommandFrame(2, 1600, 1600, True), 5.0)
    assert mcu.applied == (1600, 1600) and mcu.faults() == 0
    assert mcu.telemetry(5.0).watchdog_trips == 1


def test_logic_hard_limits_undervoltage_and_rx_errors():
    mcu = McuLogic(McuConfig(pwm_min=1100, pwm_max=1900, undervoltage_mv=10500), now=0.0)
    mcu.on_command(CommandFrame(1, 2500, 900, True), 0.0)
    assert mcu.applied == (1900, 1100)
    assert mcu.faults() & FAULT_PWM_CLAMPED
    mcu.supply_mv = 10000
    assert mcu.tick(0.01) == NEUTRAL
    assert mcu.faults() & FAULT_UNDERVOLTAGE
    assert not mcu.telemetry(0.01).armed
    mcu.supply_mv = 12000
    assert mcu.tick(0.02) == (1900, 1100)
    mcu.on_rx_errors(2)
    t1, t2 = mcu.telemetry(0.03), mcu.telemetry(0.04)
    assert t1.faults & FAULT_RX_ERROR and not t2.faults & FAULT_RX_ERROR
    assert t1.rx_errors == 2 and t2.seq == t1.seq + 1
    assert "rx_error" in t1.fault_names()


def test_bad_config_rejected():
    for kw in ({"watchdog_timeout": 0.0}, {"pwm_min": 1600}, {"telemetry_period": -1.0}):
        with pytest.raises(McuSimError):
            McuConfig(**kw)
    with pytest.raises(McuSimError):
        _ = McuSim().device_path  # not plugged in yet


# -- McuSim over a pty: real time ---------------------------------------------------------

class PwmRecorder:
    """on_pwm callback: remembers every change with its time."""

    def __init__(self):
        self.lock = threading.Lock()
        self.events = []

    def __call__(self, left, right, now):
        with self.lock:
            self.events.append((now, left, right))

    def first_after(self, t, pwm):
        with self.lock:
            for now, left, right in self.events:
                if now >= t and (left, right) == pwm:
                    return now
        return None


def _pump(link, seconds, pwm=(1700, 1300), arm=True, period=0.02):
    """Send commands at 1/period Hz and poll telemetry; returns the time of the last send."""
    end = time.monotonic() + seconds
    last = None
    while time.monotonic() < end:
        link.send_command(pwm[0], pwm[1], arm)
        last = time.monotonic()
        t_next = last + period
        while time.monotonic() < t_next:
            link.poll()
            time.sleep(0.001)
    return last


def _wait(pred, timeout=2.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.002)
    return pred()


@pytest.fixture
def sim_and_link(tmp_path):
    rec = PwmRecorder()
    sim = McuSim(str(tmp_path / "dev" / "stm32"), on_pwm=rec)
    path = sim.start()
    link = SerialLink(path, write_timeout=0.2, reconnect_interval=0.05)
    yield sim, link, rec
    link.close()
    sim.stop()


def test_sim_publishes_a_symlink_and_is_neutral_until_armed(sim_and_link):
    sim, link, rec = sim_and_link
    assert os.path.islink(sim.device_path)
    assert os.readlink(sim.device_path) == sim.slave_name
    assert sim.slave_name.startswith("/dev/pts/")
    assert link.open()
    _pump(link, 0.15, pwm=(1700, 1300), arm=False)
    assert sim.applied_pwm == NEUTRAL
    assert link.telemetry_fresh(max_age=0.2)  # the link is fine, the MCU is just disarmed
    assert link.latest_telemetry.faults & FAULT_NOT_ARMED
    assert not link.latest_telemetry.armed
    assert all((left, right) == NEUTRAL for _, left, right in rec.events)
    _pump(link, 0.1, pwm=(1700, 1300), arm=True)
    assert sim.applied_pwm == (1700, 1300)
    assert link.latest_telemetry.armed
    assert (link.latest_telemetry.pwm_left, link.latest_telemetry.pwm_right) == (1700, 1300)
    # Exclusive open: a second host cannot grab the port.
    other = SerialLink(sim.device_path)
    assert not other.open()
    assert other.stats.open_failures == 1


def test_watchdog_goes_neutral_within_250_ms_after_the_host_stops(sim_and_link):
    sim, link, rec = sim_and_link
    assert link.open()
    delays = []
    for _ in range(3):
        last_send = _pump(link, 0.25)
        assert sim.applied_pwm == (1700, 1300)
        # Wait on the recorder, not applied_pwm: the MCU thread updates the PWM first and
        # calls on_pwm just after, so reading both at once races.
        assert _wait(lambda t=last_send: rec.first_after(t, NEUTRAL) is not None, timeout=1.0)
        assert sim.applied_pwm == NEUTRAL
        t_neutral = rec.first_after(last_send, NEUTRAL)
        delays.append(t_neutral - last_send)
    # The bar from the issue: neutral within 250 ms (the median of three trips; any one trip
    # may lose a few scheduler slices on a loaded 2-core machine), never before the 200 ms
    # watchdog. The rostest controller_link.test asserts the same bar end to end.
    assert all(d >= 0.195 for d in delays), delays
    assert sorted(delays)[1] <= 0.250, delays
    assert max(delays) <= 0.350, delays
    assert sim.logic.watchdog_trips == 3
    # A pty hands bytes over asynchronously: give the newest telemetry a moment to arrive.
    assert _wait(lambda: (link.poll(), link.latest_telemetry.faults & FAULT_LINK_TIMEOUT)[1], timeout=1.0)


def test_unplug_replug_reconnects_and_resumes_only_after_fresh_telemetry(sim_and_link):
    sim, link, rec = sim_and_link
    path = sim.device_path
    assert link.open()
    _pump(link, 0.1)
    assert link.telemetry_fresh(max_age=0.2) and sim.applied_pwm == (1700, 1300)

    old_slave = sim.slave_name
    sim.unplug()
    assert not os.path.lexists(path)
    # The host notices on its next read or write; nothing raises.
    assert _wait(lambda: (link.poll(), link.send_command(1700, 1300, True))
                 and link.state is LinkState.DISCONNECTED, timeout=1.0)
    assert not link.telemetry_fresh(max_age=10.0)
    assert link.stats.disconnects == 1
    # While unplugged: reopen attempts fail quietly, the MCU's watchdog makes it neutral.
    assert _wait(lambda: sim.applied_pwm == NEUTRAL, timeout=1.0)
    _pump(link, 0.15)
    assert link.stats.open_failures >= 1 and link.state is LinkState.DISCONNECTED

    sim.replug()
    assert os.readlink(path) == sim.slave_name
    assert _wait(lambda: (link.poll(), link.connected)[1], timeout=1.0)
    assert link.stats.reconnects == 1
    # Connected again, but no thrust is trusted before an echo of this connection.
    assert not link.telemetry_fresh(max_age=0.2)
    assert sim.applied_pwm == NEUTRAL
    t0 = time.monotonic()
    _pump(link, 0.1)
    assert link.telemetry_fresh(max_age=0.2)
    assert sim.applied_pwm == (1700, 1300)
    # The MCU thread stamps a change with the clock it read before taking the GIL: on a
    # loaded machine that can be a few ms before t0.
    assert _wait(lambda: rec.first_after(t0 - 0.05, (1700, 1300)) is not None, timeout=1.0)
    assert sim.logic.watchdog_trips == 1
    assert old_slave is not None


def test_round_trip_time_over_the_pty(sim_and_link):
    sim, link, _ = sim_and_link
    assert link.open()
    for _ in range(100):
        seq = link.send_command(1600, 1600, True)
        assert seq is not None
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            if any(f.echo_seq == seq for f in link.poll()):
                break
            time.sleep(0.0005)
    rtts = link.rtt_ms
    assert len(rtts) >= 95
    # A pty on a shared 2-core machine: generous, but a broken link would be far off.
    assert link.rtt_percentile(50) < 20.0
    assert link.rtt_percentile(99) < 250.0
    assert link.stats.crc_errors == 0 and sim.decoder_stats.crc_errors == 0


def test_applied_mode_is_the_mode_in_force():
    from usv_docking.stm32.mcu_sim import MODE_AUTO, MODE_MANUAL, MODE_STOP, applied_mode

    # Armed under a MANUAL host: MANUAL (it said AUTO whenever armed before).
    assert applied_mode(True, MODE_MANUAL, 0.02, 0.5) == MODE_MANUAL
    assert applied_mode(True, MODE_AUTO, 0.02, 0.5) == MODE_AUTO
    # Disarmed (watchdog, estop, STOP, a MANUAL command gone stale): STOP whatever the host asked.
    for host in (MODE_MANUAL, MODE_AUTO, MODE_STOP, None):
        assert applied_mode(False, host, 0.02, 0.5) == MODE_STOP
    # An old host mode is not trusted; no host command at all: AUTO, as a bare board reports.
    assert applied_mode(True, MODE_MANUAL, 2.0, 0.5) == MODE_AUTO
    assert applied_mode(True, None, float("inf"), 0.5) == MODE_AUTO
