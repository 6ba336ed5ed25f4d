"""Protocol: CRC check value, round trips, the doc's worked examples, decoder resync/timeouts, property tests."""

from __future__ import annotations

import os
import re
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from usv_docking.stm32.protocol import (
    COMMAND_FRAME_SIZE,
    MSG_COMMAND,
    MSG_TELEMETRY,
    SYNC,
    TELEMETRY_FRAME_SIZE,
    CommandFrame,
    Decoder,
    ProtocolError,
    TelemetryFrame,
    crc16_ccitt_false,
    decode_frame,
    encode,
)

pytestmark = pytest.mark.py38

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

u16 = st.integers(0, 0xFFFF)
commands = st.builds(CommandFrame, u16, u16, u16, st.booleans())
telemetry = st.builds(TelemetryFrame, u16, u16, u16, u16, u16, u16, u16, st.integers(0, 0xFFFFFFFF), u16)
frames = st.one_of(commands, telemetry)


def test_crc_check_value():
    assert crc16_ccitt_false(b"123456789") == 0x29B1
    assert crc16_ccitt_false(b"") == 0xFFFF
    # Running CRC over pieces equals one pass.
    assert crc16_ccitt_false(b"56789", crc16_ccitt_false(b"1234")) == 0x29B1


def _bitwise_crc(data: bytes) -> int:
    crc = 0xFFFF
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


@given(st.binary(max_size=80))
def test_table_crc_equals_bitwise_reference(data):
    assert crc16_ccitt_false(data) == _bitwise_crc(data)


@given(frames)
def test_round_trip_and_zero_residue(frame):
    wire = encode(frame)
    assert wire[:2] == SYNC
    assert len(wire) == (COMMAND_FRAME_SIZE if isinstance(frame, CommandFrame) else TELEMETRY_FRAME_SIZE)
    assert decode_frame(wire) == frame
    assert crc16_ccitt_false(wire[2:]) == 0  # CRC sent MSB first: residue 0
    dec = Decoder()
    assert dec.feed(wire, 0.0) == [frame]


def test_command_byte_layout():
    wire = encode(CommandFrame(seq=0x0102, pwm_left=1600, pwm_right=1400, arm=True))
    assert wire[2] == 1 and wire[3] == MSG_COMMAND
    assert struct.unpack_from("<H", wire, 4)[0] == 0x0102
    assert wire[6] == 5
    assert struct.unpack_from("<HHB", wire, 7) == (1600, 1400, 1)
    assert struct.unpack_from(">H", wire, 12)[0] == crc16_ccitt_false(wire[2:12])


def _doc_examples():
    with open(os.path.join(ROOT, "docs", "protocol.md")) as f:
        text = f.read()
    found = re.findall(r"<!-- example:(\w+) -->\s*```\w*\n(.*?)```", text, re.S)
    return {name: bytes.fromhex(body) for name, body in found}


def test_doc_worked_examples_match_the_encoder():
    ex = _doc_examples()
    assert set(ex) == {"command", "command_disarmed", "telemetry"}
    assert ex["command"] == encode(CommandFrame(0x0102, 1600, 1400, True))
    assert ex["command_disarmed"] == encode(CommandFrame(0x0103, 1500, 1500, False))
    assert ex["telemetry"] == encode(TelemetryFrame(seq=0x0A0B, echo_seq=0x0102, pwm_left=1600, pwm_right=1400,
                                                    faults=0, watchdog_trips=1, rx_errors=0, uptime_ms=123456,
                                                    supply_mv=12000))


@pytest.mark.parametrize("frame", [
    CommandFrame(0, 70000, 1500, True), CommandFrame(-1, 1500, 1500, True), CommandFrame(0, 1500.5, 1500, True),
    TelemetryFrame(0, 0, 0, 0, 0, 0, 0, 2 ** 32, 0),
])
def test_encode_rejects_out_of_range(frame):
    with pytest.raises(ProtocolError):
        encode(frame)


def test_decode_frame_rejects():
    good = encode(CommandFrame(1, 1500, 1500, False))
    for bad in (good[:-1], good + b"\x00", b"\x00" + good[1:], good[:-1] + bytes([good[-1] ^ 1]),
                encode(CommandFrame(1, 1500, 1500, False), version=2)):
        with pytest.raises(ProtocolError):
            decode_frame(bad)


def test_decoder_resyncs_after_garbage_and_partial_frames():
    a = encode(TelemetryFrame(1, 1, 1500, 1500, 3, 0, 0, 1000, 0))
    b = encode(TelemetryFrame(2, 1, 1600, 1400, 0, 0, 0, 1020, 0))
    stream = b"\x00\xff\xa5garbage" + a[:9] + b + b"\xa5\x5a\x01" + a
    dec = Decoder()
    got = dec.feed(stream, 0.0)
    assert got == [decode_frame(b), decode_frame(a)]
    s = dec.stats
    assert s.frames == 2
    assert s.resyncs >= 2
    assert s.crc_errors + s.length_errors >= 1
    assert dec.pending == 0


def test_decoder_byte_by_byte_equals_one_chunk():
    wires = [encode(TelemetryFrame(i, i, 1500 + i, 1500 - i, 0, 0, 0, i, 0)) for i in range(5)]
    stream = b"junk".join(wires)
    dec = Decoder()
    out = []
    for i in range(len(stream)):
        out += dec.feed(stream[i:i + 1], i * 1e-4)
    assert out == [decode_frame(w) for w in wires]


def test_decoder_inter_byte_timeout_drops_partial_frame():
    a = encode(TelemetryFrame(1, 1, 1500, 1500, 0, 0, 0, 0, 0))
    dec = Decoder(interbyte_timeout=0.05)
    assert dec.feed(a[:10], 0.0) == []
    assert dec.pending == 10
    # The rest arrives 80 ms later: the torn frame is dropped, a following whole frame is kept.
    got = dec.feed(a[10:] + a, 0.08)
    assert got == [decode_frame(a)]
    assert dec.stats.timeouts == 1
    # poll() applies the timeout without new bytes
    dec.feed(a[:5], 1.0)
    dec.poll(1.01)
    assert dec.pending == 5
    dec.poll(1.2)
    assert dec.pending == 0 and dec.stats.timeouts == 2
    # A slow but steady stream (gaps below the timeout) is not dropped.
    slow = Decoder(interbyte_timeout=0.05)
    out = []
    for i, byte in enumerate(a):
        out += slow.feed(bytes([byte]), i * 0.04)
    assert out == [decode_frame(a)] and slow.stats.timeouts == 0


def test_decoder_rejects_bad_length_version_crc_and_filters_types():
    good = encode(TelemetryFrame(1, 1, 1500, 1500, 0, 0, 0, 0, 0))
    wrong_len = bytearray(good)
    wrong_len[6] = 17
    too_long = bytearray(good)
    too_long[6] = 200
    v2 = encode(TelemetryFrame(1, 1, 1500, 1500, 0, 0, 0, 0, 0), version=2)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    cmd = encode(CommandFrame(5, 1500, 1500, True))
    # An unknown message type with a good CRC is skipped without a resync.
    body = bytes([1, 0x42, 0, 0, 3, 9, 9, 9])
    unknown = SYNC + body + struct.pack(">H", crc16_ccitt_false(body))
    dec = Decoder(accept=(MSG_TELEMETRY,))
    got = dec.feed(bytes(wrong_len) + bytes(too_long) + v2 + bytes(bad_crc) + cmd + unknown + good, 0.0)
    assert got == [decode_frame(good)]
    s = dec.stats
    assert s.length_errors == 2 and s.version_errors == 1 and s.crc_errors == 1
    assert s.unexpected_types == 1 and s.unknown_types == 1
    assert s.rx_errors == 4
    with pytest.raises(ProtocolError):
        Decoder(interbyte_timeout=0.0)


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=0, max_size=400))
def test_random_bytes_are_never_accepted(data):
    assert Decoder().feed(data, 0.0) == []


@settings(max_examples=200, deadline=None)
@given(st.lists(st.binary(max_size=40), max_size=20))
def test_random_chunks_with_sync_words_are_never_accepted(chunks):
    # Salt the noise with sync words and plausible headers so candidates reach the CRC check.
    data = b"".join(SYNC + b"\x01\x81" + c for c in chunks)
    assert Decoder().feed(data, 0.0) == []


def _flipped(wire: bytes, bit: int) -> bytes:
    out = bytearray(wire)
    out[bit // 8] ^= 1 << (bit % 8)
    return bytes(out)


@pytest.mark.parametrize("frame", [
    CommandFrame(0x0102, 1600, 1400, True), CommandFrame(0, 1500, 1500, False),
    TelemetryFrame(0x0A0B, 0x0102, 1600, 1400, 0, 1, 0, 123456, 12000),
    # payload bytes that look like a sync word: A5 5A inside the frame
    CommandFrame(0x5AA5, 0x5AA5, 0xA55A, True),
])
def test_every_single_bit_flip_is_rejected(frame):
    wire = encode(frame)
    for bit in range(len(wire) * 8):
        assert Decoder().feed(_flipped(wire, bit), 0.0) == [], bit


@settings(max_examples=200, deadline=None)
@given(frames, st.data())
def test_any_single_bit_corruption_is_never_accepted(frame, data):
    wire = encode(frame)
    bit = data.draw(st.integers(0, len(wire) * 8 - 1))
    dec = Decoder()
    # Inside a stream too: the corrupted frame is dropped and the next good one still decodes.
    nxt = encode(TelemetryFrame(7, 7, 1500, 1500, 0, 0, 0, 7, 0))
    assert dec.feed(_flipped(wire, bit) + nxt, 0.0) == [decode_frame(nxt)]
