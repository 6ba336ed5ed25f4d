"""Fuzz targets of the UART link: the framing decoder, and the simulated MCU's firmware loop.

``decoder`` runs :func:`usv_docking.stm32.fuzz.fuzz` (its rules, in its docstring,
become the bars).

``mcu_sim`` drives :meth:`McuSim.step <usv_docking.stm32.mcu_sim.McuSim.step>`
(decoder, firmware state machine, watchdog, telemetry) with a fake clock and
its pty replaced by a byte queue, so that what arrives when is exact. The
command stream mixes, in a seeded random order:

* ``intact`` commands (armed or not, even setpoints, some beyond the PWM
  limits), ``random_intact`` ones (any even uint16 setpoints);
* ``damaged`` commands: armed, with *odd* setpoints (so that any trace of one
  in the outputs is recognised), hit by a lost, inserted or overwritten byte,
  1-3 flipped bits or a cut; ``garbage`` bytes (some rich in 0x00);
* ``duplicate`` (the last intact command again), ``telemetry`` (an intact
  frame of the MCU's own type) and ``bad_version`` (intact, CRC good,
  version 1 or 3) frames;
* ``silence``: the clock runs one to five watchdog periods, with or without
  garbage;
* some events split in two feeds 10-20 ms apart (a frame across two reads).

Beside it runs a reference :class:`~usv_docking.stm32.mcu_sim.McuLogic` fed
only the intact, new command frames, at the step that completes each one.
Bars: no exception escapes ``step``; after every step the simulated MCU's
outputs, arming, link flag and watchdog trips equal the reference's; no odd
setpoint (a damaged frame's) is ever applied, reported through ``on_pwm`` or
sent in telemetry; outputs within the PWM limits; neutral and disarmed
whenever the last intact command is a watchdog period old; every intact
command received, every duplicate dropped; the MCU's telemetry always decodes.
"""

from __future__ import annotations

import random
from typing import Any, Dict, List, Optional, Tuple

from usv_docking.fuzz.core import Report
from usv_docking.stm32.fuzz import failures as decoder_failures
from usv_docking.stm32.fuzz import fuzz as decoder_fuzz
from usv_docking.stm32.mcu_sim import McuConfig, McuLogic, McuSim
from usv_docking.stm32.protocol import (
    MSG_TELEMETRY,
    CommandFrame,
    Decoder,
    TelemetryFrame,
    cobs_decode,
    cobs_encode,
    crc32,
    encode,
)

__all__ = ["fuzz_decoder", "fuzz_mcu_sim"]

_DECODER_SIZES: Dict[str, Dict[str, int]] = {
    "full": {"lost_bytes": 1000000, "inserted_bytes": 100000, "bit_flips": 100000, "duplicates": 100000,
             "random_bytes": 1000000},
    "smoke": {"lost_bytes": 6000, "inserted_bytes": 1500, "bit_flips": 1500, "duplicates": 1500,
              "random_bytes": 60000},
}


def fuzz_decoder(report: Report, size: str, seed: int) -> None:
    """The ``decoder`` target (module docstring)."""
    p = _DECODER_SIZES[size]
    r = decoder_fuzz(seed=seed, **p)
    report.cases = r["cases"] + r["random_bytes"]
    for k, v in r.items():
        report.count(k, v)
    report.zero("accepted_never_sent", "false_arms", "duplicates_delivered", "clean_frames_lost")
    report.bar("duplicates_dropped - duplicates_sent", r["duplicates_dropped"] - r["duplicates_sent"])
    report.bar("frames_missed - frames_lost", r["frames_missed"] - r["frames_lost"])
    report.bar("lost_bytes", r["lost_bytes"], ">=", p["lost_bytes"])
    report.bar("random_bytes", r["random_bytes"], ">=", p["random_bytes"])
    for why in decoder_failures(r):
        report.example(why)


# ---------------------------------------------------------------------------------------- mcu_sim

_MCU_EVENTS = {"full": 500000, "smoke": 6000}
#: (event, weight) of the command stream.
_EVENT_WEIGHTS = (("intact", 26), ("random_intact", 5), ("damaged", 25), ("garbage", 10), ("duplicate", 9),
                  ("telemetry", 5), ("bad_version", 5), ("silence", 6))
_DAMAGE = ("lost", "inserted", "overwritten", "flipped", "cut")
_ZERO_RICH = bytes(0 if b < 16 else b for b in range(256))


class _WiredMcu(McuSim):
    """The simulated MCU with its pty replaced by a byte queue (in) and a list (out): exact timing."""

    def __init__(self, config: McuConfig, clock_start: float, on_pwm: Any):
        super().__init__(None, config, clock=lambda: clock_start, on_pwm=on_pwm)
        self.rx = bytearray()
        self.tx: List[bytes] = []

    def _read_available(self) -> bytes:
        data, self.rx = bytes(self.rx), bytearray()
        return data

    def _write(self, data: bytes, now: float) -> None:
        self.tx.append(bytes(data))
        self._last_tx = now
        self.telemetry_sent += 1


def _damage(wire: bytes, rng: random.Random) -> Tuple[str, bytes]:
    """Damage the stuffed block between the frame's two delimiters (a lost or extra delimiter alone
    leaves the frame intact: its neighbours' delimiters frame it)."""
    kind = rng.choice(_DAMAGE)
    block = bytearray(wire[1:-1])
    n = len(block)
    if kind == "lost":
        del block[rng.randrange(n)]
    elif kind == "inserted":
        b = rng.getrandbits(8)  # a 0x00 at either end would only be one more delimiter
        block.insert(rng.randrange(1, n) if b == 0 else rng.randrange(n + 1), b)
    elif kind == "overwritten":
        i = rng.randrange(n)
        for j in range(i, min(n, i + rng.randint(1, 4))):
            block[j] ^= rng.randrange(1, 256)  # a different byte
    elif kind == "flipped":
        for bit in rng.sample(range(8 * n), rng.randint(1, 3)):
            block[bit // 8] ^= 1 << (bit % 8)
    else:  # cut: the start of the frame only, its end never sent (the next frame's delimiter ends it)
        return kind, b"\x00" + bytes(block[:rng.randrange(1, n)])
    return kind, b"\x00" + bytes(block) + b"\x00"


def _with_version(wire: bytes, version: int) -> bytes:
    """An intact frame of another protocol version: same packet, version byte changed, CRC recomputed."""
    pkt = bytearray(cobs_decode(wire.strip(b"\x00")))
    pkt[0] = version
    body = bytes(pkt[:-4])
    return b"\x00" + cobs_encode(body + crc32(body).to_bytes(4, "little")) + b"\x00"


def _setpoint(rng: random.Random, odd: bool) -> int:
    if odd:
        return rng.randrange(1101, 1900, 2)  # inside the limits: clamping cannot hide it
    return rng.randrange(900, 2101, 2)  # even; some beyond [1100, 1900]: clamped to even limits


def fuzz_mcu_sim(report: Report, size: str, seed: int) -> None:
    """The ``mcu_sim`` target (module docstring)."""
    rng = random.Random(seed)
    cfg = McuConfig()
    neutral = (cfg.pwm_neutral, cfg.pwm_neutral)
    reported: List[Tuple[int, int]] = []
    t = 100.0
    sim = _WiredMcu(cfg, t, on_pwm=lambda left, right, _now: reported.append((left, right)))
    ref = McuLogic(cfg, t)
    host = Decoder(accept=(MSG_TELEMETRY,))
    seq = rng.getrandbits(16)
    tel_seq = rng.getrandbits(16)
    last_intact: Optional[bytes] = None
    last_valid_t: Optional[float] = None
    events = [e for e, _ in _EVENT_WEIGHTS]
    weights = [w for _, w in _EVENT_WEIGHTS]
    intact_sent = 0

    def step(now: float, deliver: List[CommandFrame]) -> None:
        nonlocal last_valid_t
        try:
            sim.step(now)
        except Exception as e:  # noqa: BLE001 - the bar: nothing may escape the firmware loop
            report.count("exceptions")
            report.example("step at t=%.3f: %s: %s" % (now, type(e).__name__, e))
        for f in deliver:
            ref.on_command(f, now)
            last_valid_t = now
        ref.tick(now)
        lg = sim.logic
        if (lg.applied, lg.armed, lg.link_ok, lg.watchdog_trips) != (ref.applied, ref.armed, ref.link_ok,
                                                                      ref.watchdog_trips):
            report.count("state_mismatches")
            report.example("t=%.3f: MCU applied %s armed %s link %s trips %d, reference %s %s %s %d" % (
                now, lg.applied, lg.armed, lg.link_ok, lg.watchdog_trips, ref.applied, ref.armed, ref.link_ok,
                ref.watchdog_trips))
        if lg.armed and not ref.armed:
            report.count("armed_without_an_intact_frame")
        if lg.applied[0] % 2 or lg.applied[1] % 2:
            report.count("damaged_setpoint_applied")
        if not all(cfg.pwm_min <= v <= cfg.pwm_max for v in lg.applied):
            report.count("applied_beyond_limits")
        if (last_valid_t is None or now - last_valid_t >= cfg.watchdog_timeout) and (lg.applied != neutral
                                                                                      or lg.armed):
            report.count("not_neutral_after_watchdog")
        report.count("steps")

    for _ in range(_MCU_EVENTS[size]):
        event = rng.choices(events, weights)[0]
        report.cases += 1
        report.count("event_" + event)
        deliver: List[CommandFrame] = []
        wire = b""
        if event in ("intact", "random_intact"):
            if event == "intact":
                f = CommandFrame(seq, _setpoint(rng, False), _setpoint(rng, False), rng.random() < 0.8)
            else:
                f = CommandFrame(seq, rng.getrandbits(16) & ~1, rng.getrandbits(16) & ~1, rng.random() < 0.8)
            seq = (seq + 1) & 0xFFFF
            wire = last_intact = encode(f)
            deliver.append(f)
            intact_sent += 1
        elif event == "damaged":
            f = CommandFrame(seq, _setpoint(rng, True), _setpoint(rng, True), True)
            seq = (seq + 1) & 0xFFFF  # the host counted it as sent: the next intact one shows a gap
            kind, wire = _damage(encode(f), rng)
            report.count("damaged_" + kind)
        elif event == "garbage":
            n = rng.randint(1, 300)
            wire = rng.getrandbits(8 * n).to_bytes(n, "little")
            if rng.random() < 0.5:
                wire = wire.translate(_ZERO_RICH)
        elif event == "duplicate":
            if last_intact is None:
                continue
            wire = last_intact
            report.count("duplicates_sent")
        elif event == "telemetry":
            wire = encode(TelemetryFrame(tel_seq, *(rng.getrandbits(16) for _ in range(6)), rng.getrandbits(32),
                                         rng.getrandbits(16)))
            tel_seq = (tel_seq + 1) & 0xFFFF
        elif event == "bad_version":
            f = CommandFrame(seq, _setpoint(rng, True), _setpoint(rng, True), True)
            wire = _with_version(encode(f), rng.choice((1, 3)))
        else:  # silence: a watchdog period or more without an intact command
            quiet = cfg.watchdog_timeout * rng.uniform(1.0, 5.0)
            if rng.random() < 0.5:
                n = rng.randint(1, 200)
                sim.rx += rng.getrandbits(8 * n).to_bytes(n, "little")
                step(t + quiet / 2, [])
            t += quiet
            step(t, [])
            continue
        t += rng.choice((0.0, rng.uniform(0.0, 0.06)))
        if len(wire) > 2 and rng.random() < 0.1:  # across two reads, within the inter-byte timeout
            k = rng.randrange(1, len(wire) - 1)
            sim.rx += wire[:k]
            step(t, [])
            t += rng.uniform(0.01, 0.02)
            sim.rx += wire[k:]
        else:
            sim.rx += wire
        step(t, deliver)
        if len(sim.tx) > 64:
            _drain(sim, host, report, t)
    _drain(sim, host, report, t)

    st = sim.decoder_stats
    report.count("commands_received", sim.commands_received)
    report.count("intact_commands_sent", intact_sent)
    report.count("duplicates_dropped", st.duplicates)
    report.count("rx_errors", st.rx_errors)
    report.count("version_errors", st.version_errors)
    report.count("unexpected_types", st.unexpected_types)
    report.count("watchdog_trips", sim.logic.watchdog_trips)
    report.count("pwm_reports", len(reported))
    report.count("pwm_reports_odd", sum(1 for lr in reported if lr[0] % 2 or lr[1] % 2))
    report.zero("exceptions", "state_mismatches", "armed_without_an_intact_frame", "damaged_setpoint_applied",
                "applied_beyond_limits", "not_neutral_after_watchdog", "pwm_reports_odd", "telemetry_damaged",
                "telemetry_odd_setpoint")
    report.bar("commands_received - intact_commands_sent", sim.commands_received - intact_sent)
    report.bar("duplicates_dropped - duplicates_sent", st.duplicates - report.outcomes["duplicates_sent"])
    report.bar("watchdog_trips", sim.logic.watchdog_trips, ">=", 1)
    report.bar("telemetry_frames", report.outcomes["telemetry_frames"], ">=", 1)


def _drain(sim: _WiredMcu, host: Decoder, report: Report, now: float) -> None:
    """Decode what the MCU sent: every frame intact, no setpoint of a damaged command in it."""
    data = b"".join(sim.tx)
    sim.tx.clear()
    before = host.stats.rx_errors
    for f in host.feed(data, now):
        report.count("telemetry_frames")
        if isinstance(f, TelemetryFrame) and (f.pwm_left % 2 or f.pwm_right % 2):
            report.count("telemetry_odd_setpoint")
    report.count("telemetry_damaged", host.stats.rx_errors - before)
