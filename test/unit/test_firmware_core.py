"""The firmware's C core (host build through ctypes) against docs/protocol.md and the Python reference.

* CRC-32 and COBS of the C side match zlib and protocol.py;
* the C encoder writes the doc's worked examples byte for byte, and every frame either side
  encodes, over every message type and the whole range of each field, decodes to the same
  fields on the other side;
* the C streaming decoder returns the same frames and counters as protocol.Decoder on damaged
  streams, byte-wise or in chunks;
* the C thruster logic follows the MCU rules (boot, arming, watchdog, limits, undervoltage, the
  ESC arming hold) and reports what McuLogic reports for the same random event sequences.
"""

from __future__ import annotations

import os
import random
import re
import zlib

import pytest
from firmware_host import ACCEPT_COMMAND, ACCEPT_TELEMETRY, TELEMETRY_FIELDS, Core, build_host

from usv_docking.stm32.mcu_sim import McuConfig, McuLogic
from usv_docking.stm32.protocol import (
    FAULT_LINK_TIMEOUT,
    FAULT_NOT_ARMED,
    FAULT_PWM_CLAMPED,
    FAULT_RX_ERROR,
    FAULT_UNDERVOLTAGE,
    MSG_COMMAND,
    CommandFrame,
    Decoder,
    TelemetryFrame,
    cobs_encode,
    crc32,
    decode_frame,
    encode,
)

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
NO_HOLD = (1500, 1100, 1900, 200, 10500, 0)  # the default config without the ESC arming hold


@pytest.fixture(scope="module")
def core():
    build_host()
    return Core()


def _py_fields(f: TelemetryFrame):
    return tuple(getattr(f, k) for k in TELEMETRY_FIELDS)


def _py_tuple(f):
    if isinstance(f, CommandFrame):
        return ("command", f.seq, f.pwm_left, f.pwm_right, 1 if f.arm else 0)
    return ("telemetry",) + _py_fields(f)


# -- CRC and COBS -------------------------------------------------------------------


def test_crc32_check_value_and_random_buffers_match_zlib(core):
    assert core.crc32(b"123456789") == 0xCBF43926
    assert core.crc32(b"") == 0
    rng = random.Random(1)
    for n in list(range(80)) + [255, 1000]:
        data = bytes(rng.getrandbits(8) for _ in range(n))
        assert core.crc32(data) == zlib.crc32(data) == crc32(data)


def test_cobs_matches_protocol_py_and_round_trips(core):
    rng = random.Random(2)
    for n in range(300):
        zero_rich = rng.random() < 0.5
        data = bytes(0 if zero_rich and rng.random() < 0.3 else rng.getrandbits(8) for _ in range(n))
        stuffed = core.cobs_encode(data)
        assert 0 not in stuffed
        assert core.cobs_decode(stuffed) == data
        assert core.cobs_decode(cobs_encode(data)) == data
        if not (data.endswith(b"\x01" * 254) or re.search(rb"[^\x00]{254}$", data)):
            assert stuffed == cobs_encode(data), n  # docs/protocol.md: they differ only after a 254-byte tail run


def test_cobs_decode_refuses_codes_past_the_end_and_zeros(core):
    assert core.cobs_decode(b"\x05\x01\x02") is None
    assert core.cobs_decode(b"\x03\x00\x01") is None
    assert core.cobs_decode(b"\x00") is None
    assert core.cobs_decode(b"\x01") == b""
    assert core.cobs_decode(b"\x01\x01") == b"\x00"


# -- the encoder --------------------------------------------------------------------------


def _doc_examples():
    with open(os.path.join(ROOT, "docs", "protocol.md"), encoding="utf-8") as f:
        text = f.read()
    found = re.findall(r"<!-- example:(\w+) -->\s*```\w*\n(.*?)```", text, re.S)
    return {name: bytes.fromhex(body.replace("\n", " ")) for name, body in found}


def test_c_encoder_writes_the_docs_worked_examples(core):
    ex = _doc_examples()
    assert core.encode_command(258, 1600, 1400, 1) == ex["command"]
    assert core.encode_command(259, 1500, 1500, 0) == ex["command_disarmed"]
    assert core.encode_telemetry((2571, 258, 1600, 1400, 0, 1, 0, 123456, 12000)) == ex["telemetry"]


def _edge_u16(rng):
    return rng.choice([0, 1, 0xFF, 0x100, 0x7FFF, 0x8000, 0xFFFE, 0xFFFF, rng.getrandbits(16)])


def test_every_command_python_encodes_the_c_decoder_reads_and_back(core):
    rng = random.Random(3)
    dec = core.decoder(accept=ACCEPT_COMMAND)
    for _ in range(3000):
        seq, left, right, arm = _edge_u16(rng), _edge_u16(rng), _edge_u16(rng), rng.random() < 0.5
        wire = encode(CommandFrame(seq, left, right, arm))
        dec.reset()  # every frame judged alone, so edge seqs cannot count as duplicates
        assert dec.feed(wire) == [("command", seq, left, right, 1 if arm else 0)]
        c_wire = core.encode_command(seq, left, right, 1 if arm else 0)
        assert c_wire == wire
        assert decode_frame(c_wire) == CommandFrame(seq, left, right, arm)
    assert dec.stats["frames"] == 3000 and dec.rx_errors == 0


def test_reserved_flag_bits_reach_the_logic_but_do_not_arm(core):
    dec = core.decoder(accept=ACCEPT_COMMAND)
    (frame,) = dec.feed(core.encode_command(7, 1600, 1600, 0xFE))
    assert frame == ("command", 7, 1600, 1600, 0xFE)
    t = core.thruster(NO_HOLD)
    t.command(7, 1600, 1600, False, 0, flags_extra=0xFE)
    assert t.tick(1) == (1500, 1500) and t.faults & FAULT_NOT_ARMED


def test_every_telemetry_frame_round_trips_both_ways(core):
    rng = random.Random(4)
    dec = core.decoder(accept=ACCEPT_TELEMETRY)
    for _ in range(3000):
        fields = [_edge_u16(rng) for _ in range(7)]
        fields += [rng.choice([0, 1, 0xFFFFFFFF, 0x80000000, rng.getrandbits(32)]), _edge_u16(rng)]
        py = TelemetryFrame(*fields)
        wire = encode(py)
        dec.reset()
        assert dec.feed(wire) == [("telemetry",) + tuple(fields)]
        c_wire = core.encode_telemetry(fields)
        assert c_wire == wire
        assert decode_frame(c_wire) == py


def test_another_version_is_a_version_error_not_a_frame(core):
    dec = core.decoder()
    assert dec.feed(core.encode_command(1, 1600, 1600, 1, version=3)) == []
    assert dec.feed(encode(CommandFrame(2, 1600, 1600, True), version=1)) == []
    assert dec.stats["version_errors"] == 2


# -- the decoder against protocol.Decoder --------------------------------------------------


def _damaged_stream(rng, n_frames):
    out = bytearray()
    seq = {0: rng.getrandbits(16), 1: rng.getrandbits(16)}
    for _ in range(n_frames):
        kind = rng.getrandbits(1)
        s = seq[kind]
        seq[kind] = (s + (1 if rng.random() < 0.9 else rng.randrange(2, 50))) & 0xFFFF
        if kind == 0:
            wire = bytearray(encode(CommandFrame(s, rng.getrandbits(16), rng.getrandbits(16), rng.random() < 0.5)))
        else:
            wire = bytearray(encode(TelemetryFrame(s, *(rng.getrandbits(16) for _ in range(6)), rng.getrandbits(32),
                                                   rng.getrandbits(16))))
        ev = rng.randrange(8)
        if ev == 0:
            del wire[rng.randrange(len(wire))]
        elif ev == 1:
            wire.insert(rng.randrange(len(wire) + 1), rng.getrandbits(8))
        elif ev == 2:
            wire[rng.randrange(len(wire))] ^= 1 << rng.randrange(8)
        elif ev == 3:
            wire = wire[:rng.randrange(1, len(wire))]
        elif ev == 4:
            wire = bytearray([0]) + bytes(rng.randrange(1, 256) for _ in range(rng.randrange(70, 200))) + wire
        elif ev == 5:
            wire = wire + wire
        out += wire
    return bytes(out)


@pytest.mark.parametrize("accept", [ACCEPT_COMMAND | ACCEPT_TELEMETRY, ACCEPT_COMMAND])
def test_decoder_returns_what_protocol_py_returns_on_damaged_streams(core, accept):
    rng = random.Random(5 + accept)
    stream = _damaged_stream(rng, 2000)
    py = Decoder(0.05, accept=None if accept == 3 else (MSG_COMMAND,))
    c_bytewise = core.decoder(50, accept)
    c_chunked = core.decoder(50, accept)
    py_frames, c1, c2 = [], [], []
    i = 0
    while i < len(stream):
        n = rng.randrange(1, 64)
        chunk = stream[i:i + n]
        i += n
        py_frames += [_py_tuple(f) for f in py.feed(chunk, 0.0)]
        c2 += c_chunked.feed(chunk, 0)
        for b in chunk:
            c1 += c_bytewise.feed(bytes([b]), 0)
    assert len(py_frames) > 500
    assert c1 == py_frames
    assert c2 == py_frames
    want = {k: v for k, v in vars(py.stats).items()}
    for got in (c_bytewise.stats, c_chunked.stats):
        for name in want:
            # bytes_discarded: protocol.py counts an overrun's bytes per feed() chunk, the C decoder
            # per byte; the counts of everything that was judged are the same.
            if name != "bytes_discarded":
                assert got[name] == want[name], name
    assert c_bytewise.rx_errors == py.stats.rx_errors > 0


def test_random_bytes_give_no_frame(core):
    rng = random.Random(6)
    dec = core.decoder()
    data = bytes(0 if b < 16 else b for b in (rng.getrandbits(8) for _ in range(200000)))
    assert dec.feed(data) == []
    assert dec.rx_errors > 1000


def test_a_partial_block_times_out_and_the_next_frame_arrives(core):
    dec = core.decoder(50, ACCEPT_COMMAND)
    wire = encode(CommandFrame(10, 1600, 1600, True))
    assert dec.feed(wire[:9], now_ms=0) == []
    assert dec.pending == 8
    dec.poll(51)
    assert dec.pending == 0 and dec.stats["timeouts"] == 1
    # Without the silence the torn start and the tail would be one bad block; after it the tail is
    # judged alone (rejected), and the next whole frame gets through.
    assert dec.feed(wire[9:], now_ms=52) == []
    assert dec.feed(encode(CommandFrame(11, 1700, 1700, True)), now_ms=53) == [("command", 11, 1700, 1700, 1)]
    assert dec.feed(wire[:9], now_ms=100) == []
    assert dec.feed(wire[9:], now_ms=150) == [("command", 10, 1600, 1600, 1)]  # 50 ms is still in time


def test_an_overrun_drops_everything_up_to_the_next_delimiter(core):
    dec = core.decoder()
    good = encode(CommandFrame(3, 1600, 1600, True))
    assert dec.feed(b"\x00" + b"\x01" * 80 + good[1:]) == []  # good's bytes are inside the overrun
    assert dec.stats["overruns"] == 1
    assert dec.feed(good) == [("command", 3, 1600, 1600, 1)]


def test_duplicates_dropped_gaps_counted_reset_forgets(core):
    dec = core.decoder()
    a, b = encode(CommandFrame(100, 1600, 1600, True)), encode(CommandFrame(105, 1600, 1600, True))
    assert len(dec.feed(a + a + b)) == 2
    s = dec.stats
    assert (s["duplicates"], s["gaps"], s["frames_missed"]) == (1, 1, 4)
    dec.reset()
    assert len(dec.feed(b)) == 1


# -- the thruster logic --------------------------------------------------------------------


def test_boot_is_neutral_disarmed_with_link_timeout(core):
    t = core.thruster()
    assert t.tick(0) == (1500, 1500)
    assert t.faults & (FAULT_LINK_TIMEOUT | FAULT_NOT_ARMED) == FAULT_LINK_TIMEOUT | FAULT_NOT_ARMED
    tel = t.telemetry(5)
    assert (tel["pwm_left"], tel["pwm_right"], tel["echo_seq"], tel["uptime_ms"]) == (1500, 1500, 0, 5)


def test_esc_arming_hold_keeps_neutral_for_the_first_two_seconds(core):
    t = core.thruster()  # defaults: esc_arm_ms 2000
    for now in range(0, 2000, 20):
        t.command(now, 1700, 1700, True, now)
        assert t.tick(now) == (1500, 1500), now
        assert t.faults & FAULT_NOT_ARMED
    t.command(5000, 1700, 1700, True, 2000)
    assert t.tick(2000) == (1700, 1700)
    assert t.faults == 0


def test_armed_command_applies_and_clamps_into_the_hard_limits(core):
    t = core.thruster(NO_HOLD)
    t.command(1, 1600, 1400, True, 0)
    assert t.tick(1) == (1600, 1400) and t.faults == 0
    t.command(2, 2500, 0, True, 10)
    assert t.tick(11) == (1900, 1100)
    assert t.faults == FAULT_PWM_CLAMPED
    t.command(3, 1500, 1500, False, 20)
    assert t.tick(21) == (1500, 1500)
    assert t.faults == FAULT_NOT_ARMED  # disarmed: the clamp flag goes with it


def test_watchdog_goes_neutral_200ms_after_the_last_good_command_once(core):
    t = core.thruster(NO_HOLD)
    t.command(1, 1700, 1700, True, 1000)
    assert t.tick(1199) == (1700, 1700)
    t.rx_errors(5)  # bad frames never feed the watchdog
    assert t.tick(1200) == (1500, 1500)
    assert t.faults & (FAULT_LINK_TIMEOUT | FAULT_NOT_ARMED) == FAULT_LINK_TIMEOUT | FAULT_NOT_ARMED
    for now in range(1200, 3000, 7):
        assert t.tick(now) == (1500, 1500)
    tel = t.telemetry(3000)
    assert tel["watchdog_trips"] == 1 and tel["rx_errors"] == 5 and tel["faults"] & FAULT_RX_ERROR
    assert not t.telemetry(3001)["faults"] & FAULT_RX_ERROR  # cleared by the telemetry that reported it
    t.command(2, 1650, 1650, False, 3010)  # link back, still disarmed
    assert t.tick(3011) == (1500, 1500)
    t.command(3, 1650, 1650, True, 3020)
    assert t.tick(3021) == (1650, 1650)


def test_watchdog_across_the_32_bit_millisecond_wrap(core):
    t = core.thruster(NO_HOLD, now_ms=0xFFFFFF00)
    t.command(1, 1700, 1700, True, 0xFFFFFFF0)
    assert t.tick(0x00000010) == (1700, 1700)  # 32 ms later, past the wrap
    assert t.tick(0xFFFFFFF0 + 200 - 2**32) == (1500, 1500)


def test_undervoltage_forces_neutral_while_it_lasts_and_zero_means_not_measured(core):
    t = core.thruster(NO_HOLD)
    t.supply(12000)
    t.command(1, 1700, 1700, True, 0)
    assert t.tick(1) == (1700, 1700)
    t.supply(10000)
    assert t.tick(2) == (1500, 1500) and t.faults & FAULT_UNDERVOLTAGE
    t.supply(11000)
    assert t.tick(3) == (1700, 1700)
    t.supply(0)  # docs/protocol.md: 0 = not measured
    assert t.tick(4) == (1700, 1700) and not t.faults & FAULT_UNDERVOLTAGE


def test_an_inconsistent_config_falls_back_to_the_defaults(core):
    t = core.thruster((1500, 1600, 1400, 200, 0, 0))
    assert t.init_rc == -1
    t.command(1, 1000, 2000, True, 5000)
    assert t.tick(5001) == (1100, 1900)


def test_c_logic_reports_what_mculogic_reports_for_random_event_sequences(core):
    rng = random.Random(7)
    for trial in range(20):
        py = McuLogic(McuConfig(supply_mv=12000), now=0.0)
        c = core.thruster(NO_HOLD)
        c.supply(12000)
        now = last_command = 0
        seq = rng.getrandbits(16)
        for _ in range(400):
            now += rng.choice([1, 5, 20, 20, 20, 50, 150, 199, 201, 400])
            if now - last_command == 200:
                now += 1  # McuLogic's float seconds cannot say which side of exactly 200 ms this is
            ev = rng.random()
            if ev < 0.6:
                seq = (seq + 1) & 0xFFFF
                left, right = rng.randrange(900, 2100), rng.randrange(900, 2100)
                arm = rng.random() < 0.8
                py.on_command(CommandFrame(seq, left, right, arm), now / 1000.0)
                c.command(seq, left, right, arm, now)
                last_command = now
            elif ev < 0.7:
                n = rng.randrange(1, 4)
                py.on_rx_errors(n)
                c.rx_errors(n)
            elif ev < 0.75:
                mv = rng.choice([9000, 10400, 10500, 12000])
                py.supply_mv = mv
                c.supply(mv)
            assert c.tick(now) == py.tick(now / 1000.0), (trial, now)
            if rng.random() < 0.5:
                frame = py.telemetry(now / 1000.0)
                want = {k: getattr(frame, k) for k in TELEMETRY_FIELDS}
                got = c.telemetry(now)
                assert abs(got.pop("uptime_ms") - want.pop("uptime_ms")) <= 1  # McuLogic truncates float ms
                assert got == want, (trial, now)
