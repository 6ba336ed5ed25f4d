"""Protocol: CRC-32 check value, COBS vectors, round trips, the doc's worked examples, decoder rules, damage."""

from __future__ import annotations

import binascii
import os
import re
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from usv_docking.stm32.protocol import (
    COMMAND_FRAME_SIZE,
    MAX_BLOCK,
    MSG_COMMAND,
    MSG_TELEMETRY,
    TELEMETRY_FRAME_SIZE,
    CommandFrame,
    Decoder,
    ProtocolError,
    TelemetryFrame,
    cobs_decode,
    cobs_encode,
    crc32,
    decode_frame,
    encode,
)

pytestmark = pytest.mark.py38

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

u16 = st.integers(0, 0xFFFF)
commands = st.builds(CommandFrame, u16, u16, u16, st.booleans())
telemetry = st.builds(TelemetryFrame, u16, u16, u16, u16, u16, u16, u16, st.integers(0, 0xFFFFFFFF), u16)
frames = st.one_of(commands, telemetry)


def _packet(wire: bytes) -> bytes:
    """The unstuffed packet of one encoded frame."""
    assert wire[0] == 0 and wire[-1] == 0
    return cobs_decode(wire[1:-1])


def _wire(packet: bytes) -> bytes:
    return b"\x00" + cobs_encode(packet) + b"\x00"


def _with_crc(body: bytes) -> bytes:
    return body + struct.pack("<I", crc32(body))


def test_crc_check_value():
    # The catalogued check value of CRC-32/ISO-HDLC, and the standard library agrees.
    assert crc32(b"123456789") == 0xCBF43926 == binascii.crc32(b"123456789")
    assert crc32(b"") == 0
    # Running CRC over pieces equals one pass.
    assert crc32(b"56789", crc32(b"1234")) == 0xCBF43926


def _bitwise_crc32(data: bytes) -> int:
    """The bitwise reference of docs/protocol.md, transcribed: the doc's C code must agree with zlib."""
    crc = 0xFFFFFFFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ 0xEDB88320 if crc & 1 else crc >> 1
    return crc ^ 0xFFFFFFFF


@given(st.binary(max_size=80))
def test_crc_equals_the_documented_bitwise_reference(data):
    assert crc32(data) == _bitwise_crc32(data)


# Cheshire and Baker's COBS, the examples as catalogued (e.g. on Wikipedia's COBS page).
COBS_VECTORS = [
    ("00", "01 01"),
    ("00 00", "01 01 01"),
    ("00 11 00", "01 02 11 01"),
    ("11 22 00 33", "03 11 22 02 33"),
    ("11 22 33 44", "05 11 22 33 44"),
    ("11 00 00 00", "02 11 01 01 01"),
    ("", "01"),
]


@pytest.mark.parametrize("raw,stuffed", COBS_VECTORS)
def test_cobs_vectors(raw, stuffed):
    assert cobs_encode(bytes.fromhex(raw)) == bytes.fromhex(stuffed)
    assert cobs_decode(bytes.fromhex(stuffed)) == bytes.fromhex(raw)


def test_cobs_long_runs():
    run = bytes(range(1, 255))  # 254 non-zero bytes
    assert cobs_encode(run) == b"\xff" + run
    assert cobs_encode(b"\x00" + run) == b"\x01\xff" + run
    assert cobs_encode(run + b"\xff") == b"\xff" + run + b"\x02\xff"
    assert cobs_encode(run + b"\x00") == b"\xff" + run + b"\x01\x01"
    with pytest.raises(ProtocolError):
        cobs_decode(b"\x05\x11\x22")  # code runs past the end
    with pytest.raises(ProtocolError):
        cobs_decode(b"\x03\x11\x00")  # a zero inside a block


@given(st.binary(max_size=600))
def test_cobs_round_trip_without_zeros(data):
    stuffed = cobs_encode(data)
    assert 0 not in stuffed
    assert len(stuffed) == len(data) + 1 + len(data) // 254
    assert cobs_decode(stuffed) == data


@given(frames)
def test_round_trip_and_crc_residue(frame):
    wire = encode(frame)
    assert wire[0] == 0 and wire[-1] == 0 and 0 not in wire[1:-1]
    assert len(wire) == (COMMAND_FRAME_SIZE if isinstance(frame, CommandFrame) else TELEMETRY_FRAME_SIZE)
    assert decode_frame(wire) == frame
    # CRC-32 sent little-endian: the CRC over the whole packet is the fixed residue.
    assert crc32(_packet(wire)) == 0x2144DF1C
    dec = Decoder()
    assert dec.feed(wire, 0.0) == [frame]


def test_command_byte_layout():
    wire = encode(CommandFrame(seq=0x0102, pwm_left=1600, pwm_right=1400, arm=True))
    pkt = _packet(wire)
    assert len(pkt) == 14
    assert pkt[0] == 2 and pkt[1] == MSG_COMMAND
    assert struct.unpack_from("<H", pkt, 2)[0] == 0x0102
    assert pkt[4] == 5
    assert struct.unpack_from("<HHB", pkt, 5) == (1600, 1400, 1)
    assert struct.unpack_from("<I", pkt, 10)[0] == crc32(pkt[:10])


def _doc_examples():
    with open(os.path.join(ROOT, "docs", "protocol.md")) as f:
        text = f.read()
    found = re.findall(r"<!-- example:(\w+) -->\s*```\w*\n(.*?)```", text, re.S)
    return {name: bytes.fromhex(body) for name, body in found}


def test_doc_worked_examples_match_the_encoder():
    ex = _doc_examples()
    assert set(ex) == {"command", "command_packet", "command_disarmed", "telemetry"}
    assert ex["command"] == encode(CommandFrame(0x0102, 1600, 1400, True))
    assert ex["command_packet"] == _packet(ex["command"])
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
    assert decode_frame(good) == CommandFrame(1, 1500, 1500, False)
    for bad in (good[:-1], good[1:], good + b"\x00", good[:5] + good[6:], good[:-2] + bytes([good[-2] ^ 1, 0]),
                encode(CommandFrame(1, 1500, 1500, False), version=1), b"\x00\x00"):
        with pytest.raises(ProtocolError):
            decode_frame(bad)


def test_issue_reproduction_a_lost_byte_cannot_splice_a_disarm_into_an_arm():
    # Issue 21: with CRC-16 and sync-word hunting this decoded as an ARM frame never sent.
    a = encode(CommandFrame(45626, 1172, 1617, False))
    b = encode(CommandFrame(15659, 1683, 1833, True))
    dec = Decoder()
    assert dec.feed(a[:11] + a[12:] + b, 0.0) == [decode_frame(b)]
    assert dec.stats.rx_errors == 1 and dec.stats.frames == 1


def test_decoder_resyncs_after_garbage_and_partial_frames():
    a = encode(TelemetryFrame(1, 1, 1500, 1500, 3, 0, 0, 1000, 0))
    b = encode(TelemetryFrame(2, 1, 1600, 1400, 0, 0, 0, 1020, 0))
    stream = b"\x00\xff\xa5garbage" + a[:9] + b + b"\x02\x81\x01" + a
    dec = Decoder()
    got = dec.feed(stream, 0.0)
    assert got == [decode_frame(b), decode_frame(a)]
    s = dec.stats
    assert s.frames == 2
    assert s.framing_errors + s.length_errors == 3  # the garbage, the torn a, the 3 stray bytes
    assert s.gaps == 1  # seq 2, then 1: the sender went backwards
    assert dec.pending == 0


def test_decoder_byte_by_byte_equals_one_chunk():
    wires = [encode(TelemetryFrame(i, i, 1500 + i, 1500 - i, 0, 0, 0, i, 0)) for i in range(5)]
    stream = b"junk".join(wires)
    dec = Decoder()
    out = []
    for i in range(len(stream)):
        out += dec.feed(stream[i:i + 1], i * 1e-4)
    assert out == [decode_frame(w) for w in wires]
    assert dec.stats.rx_errors == 4  # each "junk" is a block of its own


def test_decoder_inter_byte_timeout_drops_partial_frame():
    a = encode(TelemetryFrame(1, 1, 1500, 1500, 0, 0, 0, 0, 0))
    dec = Decoder(interbyte_timeout=0.05)
    assert dec.feed(a[:10], 0.0) == []
    assert dec.pending == 9  # the leading delimiter is not kept
    # The rest arrives 80 ms later: the torn frame is dropped, a following whole frame is kept.
    got = dec.feed(a[10:] + a, 0.08)
    assert got == [decode_frame(a)]
    assert dec.stats.timeouts == 1
    # poll() applies the timeout without new bytes
    dec.feed(a[:5], 1.0)
    dec.poll(1.01)
    assert dec.pending == 4
    dec.poll(1.2)
    assert dec.pending == 0 and dec.stats.timeouts == 2
    # A slow but steady stream (gaps below the timeout) is not dropped.
    slow = Decoder(interbyte_timeout=0.05)
    out = []
    for i, byte in enumerate(a):
        out += slow.feed(bytes([byte]), i * 0.04)
    assert out == [decode_frame(a)] and slow.stats.timeouts == 0


def test_decoder_rejects_bad_length_version_crc_and_filters_types():
    tel = TelemetryFrame(1, 1, 1500, 1500, 0, 0, 0, 0, 0)
    good = encode(tel)
    pkt = _packet(good)
    wrong_len = bytearray(pkt)
    wrong_len[4] = 17
    too_long = bytearray(pkt)
    too_long[4] = 200
    v1 = encode(tel, version=1)
    bad_crc = bytearray(pkt)
    bad_crc[-1] ^= 0xFF
    cmd = encode(CommandFrame(5, 1500, 1500, True))
    # An intact telemetry packet with a command-sized payload: the type's size decides.
    wrong_size = _wire(_with_crc(bytes([2, MSG_TELEMETRY, 0, 0, 5, 1, 2, 3, 4, 5])))
    # An unknown message type with a good CRC is skipped without an error.
    unknown = _wire(_with_crc(bytes([2, 0x42, 0, 0, 3, 9, 9, 9])))
    overrun = b"\x01" * (MAX_BLOCK + 40)
    bad_cobs = b"\x00\x09\x01\x02\x00"
    dec = Decoder(accept=(MSG_TELEMETRY,))
    got = dec.feed(_wire(bytes(wrong_len)) + _wire(bytes(too_long)) + v1 + _wire(bytes(bad_crc)) + cmd
                   + wrong_size + unknown + overrun + good + bad_cobs, 0.0)
    assert got == [tel]
    s = dec.stats
    assert s.length_errors == 3 and s.version_errors == 1 and s.crc_errors == 1
    assert s.overruns == 1 and s.framing_errors == 1
    assert s.unexpected_types == 1 and s.unknown_types == 1
    assert s.rx_errors == 7
    # An overrun fed in small pieces: dropped up to the next delimiter, the frame after it kept.
    dec = Decoder()
    stream = b"\x01" * 300 + good
    out = []
    for i in range(0, len(stream), 7):
        out += dec.feed(stream[i:i + 7], 0.0)
    assert out == [tel] and dec.stats.overruns == 1 and dec.stats.rx_errors == 1
    assert dec.stats.bytes_discarded == 300
    with pytest.raises(ProtocolError):
        Decoder(interbyte_timeout=0.0)


def test_duplicates_are_dropped_and_gaps_counted_per_type():
    dec = Decoder()

    def cmd(seq):
        return encode(CommandFrame(seq, 1500, 1500, False))

    def tel(seq):
        return encode(TelemetryFrame(seq, 0, 1500, 1500, 0, 0, 0, 0, 0))

    got = dec.feed(cmd(5) + cmd(5) + tel(5) + cmd(6) + tel(6) + cmd(9) + cmd(0xFFFF) + cmd(0) + cmd(0) + cmd(2),
                   0.0)
    assert [(type(f).__name__, f.seq) for f in got] == [
        ("CommandFrame", 5), ("TelemetryFrame", 5), ("CommandFrame", 6), ("TelemetryFrame", 6),
        ("CommandFrame", 9), ("CommandFrame", 0xFFFF), ("CommandFrame", 0), ("CommandFrame", 2)]
    s = dec.stats
    assert s.duplicates == 2
    # 6 -> 9 misses two; 9 -> 65535 is a jump backwards (a restarted sender): a gap, nothing
    # missed; 65535 -> 0 is the wrap, no gap; 0 -> 2 misses one.
    assert s.gaps == 3 and s.frames_missed == 3
    # reset() (a reconnect) forgets the last numbers: the same one is no duplicate.
    dec.reset()
    assert dec.feed(cmd(2), 0.0) == [CommandFrame(2, 1500, 1500, False)]
    assert s.duplicates == 2


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=0, max_size=400))
def test_random_bytes_are_never_accepted(data):
    assert Decoder().feed(data, 0.0) == []


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.sampled_from([MSG_COMMAND, MSG_TELEMETRY]), st.binary(min_size=4, max_size=40)),
                max_size=20))
def test_plausible_packets_with_a_wrong_crc_are_never_accepted(packets):
    # Right version, type and length byte, random payload and CRC: only the CRC-32 stands in the way.
    data = b"".join(_wire(bytes([2, t, 0, 0, len(body) - 4]) + body) for t, body in packets)
    assert Decoder().feed(data, 0.0) == []


def _flipped(wire: bytes, bit: int) -> bytes:
    out = bytearray(wire)
    out[bit // 8] ^= 1 << (bit % 8)
    return bytes(out)


DAMAGE_FRAMES = [
    CommandFrame(0x0102, 1600, 1400, True), CommandFrame(0, 1500, 1500, False),
    TelemetryFrame(0x0A0B, 0x0102, 1600, 1400, 0, 1, 0, 123456, 12000),
    # zeros and 0xFF in the packet: COBS code bytes all over the frame
    CommandFrame(0x0000, 0, 0xFF00, False), TelemetryFrame(0, 0, 0, 0, 0, 0, 0, 0, 0),
]


@pytest.mark.parametrize("frame", DAMAGE_FRAMES)
def test_every_single_bit_flip_is_rejected(frame):
    wire = encode(frame)
    for bit in range(len(wire) * 8):
        assert Decoder().feed(_flipped(wire, bit), 0.0) == [], bit


@pytest.mark.parametrize("frame", DAMAGE_FRAMES)
def test_every_single_byte_damage_costs_only_the_frame_it_hits(frame):
    # Between a good frame before and after: every lost byte, every inserted byte value at
    # every place, every flipped bit. Only frames that were sent come out, in order, and
    # the neighbours always do; the hit frame only if the damage left it intact.
    before = encode(CommandFrame(0x4242, 1500, 1500, False))
    after = encode(CommandFrame(0x4244, 1900, 1900, True))
    wire = encode(frame)
    damaged = [wire[:i] + wire[i + 1:] for i in range(len(wire))]
    damaged += [wire[:i] + bytes([v]) + wire[i:] for i in range(len(wire) + 1) for v in (0x00, 0x01, 0xFF, wire[i - 1])]
    damaged += [_flipped(wire, bit) for bit in range(len(wire) * 8)]
    for d in damaged:
        got = Decoder().feed(before + d + after, 0.0)
        sent = [decode_frame(before), frame, decode_frame(after)]
        assert got in (sent, [sent[0], sent[2]]), (d.hex(), got)


@settings(max_examples=200, deadline=None)
@given(frames, st.data())
def test_any_single_bit_corruption_is_never_accepted(frame, data):
    wire = encode(frame)
    bit = data.draw(st.integers(0, len(wire) * 8 - 1))
    dec = Decoder()
    # Inside a stream too: the corrupted frame is dropped and the next good one still decodes.
    nxt = encode(TelemetryFrame(7, 7, 1500, 1500, 0, 0, 0, 7, 0))
    assert dec.feed(_flipped(wire, bit) + nxt, 0.0) == [decode_frame(nxt)]
