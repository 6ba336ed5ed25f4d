"""A seeded, bounded fuzzer of the UART framing: damaged frame streams and random bytes through one :class:`Decoder`.

What it checks (docs/protocol.md, "Receiving"):

* **Nothing never sent is accepted.** A continuous stream of random valid
  frames (commands and telemetry, 50/50, each type with its own running
  ``seq``) where every other frame is hit by one event: a lost byte, an
  inserted random byte, one flipped bit, or the whole frame sent twice. Every
  frame the decoder returns must be one that was sent, in order; anything
  else counts in ``accepted_never_sent`` (an ARM among them also in
  ``false_arms``). Random bytes, uniform and rich in 0x00 so that many short
  blocks reach the length and CRC checks, must give no frame at all.
* **Damage costs only the frame it hits.** The frame after each event is
  sent clean and must arrive (``clean_frames_lost`` = 0).
* **Duplicates are dropped.** Every frame sent twice must arrive once
  (``duplicates_delivered`` = 0, ``duplicates_dropped`` = ``duplicates_sent``).
* **Gaps are counted.** Each lost frame shows up as a skipped sequence number
  (``frames_missed`` = ``frames_lost``).

The counts depend only on the arguments (the seed included). Run from a shell
(``python -m usv_docking.stm32.fuzz``) it prints them as JSON with the run
time and exits 1 when any of the rules above is broken.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import time
from typing import Dict, List, Optional, Sequence

from usv_docking.stm32.protocol import CommandFrame, Decoder, Frame, TelemetryFrame, encode

__all__ = ["fuzz", "failures", "main"]

_BATCH = 2048  # events per chunk fed to the decoder
_CHUNK = 1 << 16  # random bytes per feed
_ZERO_RICH = bytes(0 if b < 16 else b for b in range(256))  # 1 byte in 16 becomes a delimiter


class _Sender:
    """Random valid frames, each type with its own consecutive ``seq``."""

    def __init__(self, rng: random.Random):
        self.rng = rng
        self.seq = {CommandFrame: rng.getrandbits(16), TelemetryFrame: rng.getrandbits(16)}

    def next(self, cls: Optional[type] = None) -> Frame:
        r = self.rng.getrandbits
        if cls is None:
            cls = CommandFrame if r(1) else TelemetryFrame
        seq = self.seq[cls]
        self.seq[cls] = (seq + 1) & 0xFFFF
        if cls is CommandFrame:
            return CommandFrame(seq, r(16), r(16), bool(r(1)))
        return TelemetryFrame(seq, r(16), r(16), r(16), r(16), r(16), r(16), r(32), r(16))


def _damage(kind: str, wire: bytes, rng: random.Random) -> bytes:
    n = len(wire)
    if kind == "lost":
        i = rng.randrange(n)
        return wire[:i] + wire[i + 1:]
    if kind == "inserted":
        i = rng.randrange(n + 1)
        return wire[:i] + bytes([rng.getrandbits(8)]) + wire[i:]
    if kind == "flip":
        bit = rng.randrange(8 * n)
        out = bytearray(wire)
        out[bit // 8] ^= 1 << (bit % 8)
        return bytes(out)
    return wire + wire  # "duplicate": sent twice in a row


def fuzz(seed: int = 0, lost_bytes: int = 1000000, inserted_bytes: int = 0, bit_flips: int = 0,
         duplicates: int = 0, random_bytes: int = 1000000) -> Dict[str, int]:
    """Run the fuzzer; returns its counts (see the module docstring for what each must be).

    Args:
        seed: seed of every random choice.
        lost_bytes, inserted_bytes, bit_flips, duplicates: how many events of
            each kind to put into the frame stream (in a random order).
        random_bytes: how many random bytes to feed a fresh decoder (half
            uniform, half with one byte in 16 set to 0x00).

    Returns:
        ``cases`` (events in the stream), the event counts, ``frames_sent``
        (distinct frames), ``frames_delivered``, ``frames_lost``,
        ``clean_frames_lost``, ``accepted_never_sent``, ``false_arms``,
        ``duplicates_sent``, ``duplicates_delivered``, ``duplicates_dropped``,
        ``gaps``, ``frames_missed``, ``rx_errors`` (the stream decoder's),
        ``random_bytes``, ``random_blocks_rejected``, ``random_accepted``.
    """
    rng = random.Random(seed)
    kinds: List[str] = (["lost"] * lost_bytes + ["inserted"] * inserted_bytes + ["flip"] * bit_flips
                        + ["duplicate"] * duplicates)
    rng.shuffle(kinds)
    sender = _Sender(rng)
    dec = Decoder(accept=None)
    counts = {"frames_sent": 0, "frames_delivered": 0, "frames_lost": 0, "clean_frames_lost": 0,
              "accepted_never_sent": 0, "false_arms": 0, "duplicates_delivered": 0}
    # Both types start and end clean, so every lost frame lies between two delivered ones of its type.
    head = [sender.next(CommandFrame), sender.next(TelemetryFrame)]
    _feed(dec, head, [True, True], b"".join(encode(f) for f in head), counts)
    for start in range(0, len(kinds), _BATCH):
        sent: List[Frame] = []
        clean: List[bool] = []
        wire = bytearray()
        for kind in kinds[start:start + _BATCH]:
            hit, after = sender.next(), sender.next()
            wire += _damage(kind, encode(hit), rng)
            wire += encode(after)
            sent += (hit, after)
            clean += (False, True)
        if start + _BATCH >= len(kinds):
            tail = [sender.next(CommandFrame), sender.next(TelemetryFrame)]
            for f in tail:
                wire += encode(f)
            sent += tail
            clean += (True, True)
        _feed(dec, sent, clean, bytes(wire), counts)
    s = dec.stats
    result = {
        "cases": len(kinds), "lost_bytes": lost_bytes, "inserted_bytes": inserted_bytes, "bit_flips": bit_flips,
        "duplicates_sent": duplicates,
    }
    result.update(counts)
    result.update(duplicates_dropped=s.duplicates, gaps=s.gaps, frames_missed=s.frames_missed,
                  rx_errors=s.rx_errors)
    noise = Decoder(accept=None)
    accepted = 0
    done = 0
    while done < random_bytes:
        n = min(_CHUNK, random_bytes - done)
        chunk = rng.getrandbits(8 * n).to_bytes(n, "little")
        if done >= random_bytes // 2:
            chunk = chunk.translate(_ZERO_RICH)
        accepted += len(noise.feed(chunk, 0.0))
        done += n
    result.update(random_bytes=random_bytes, random_blocks_rejected=noise.stats.rx_errors,
                  random_accepted=accepted)
    result["accepted_never_sent"] += accepted
    return result


def _feed(dec: Decoder, sent: Sequence[Frame], clean: Sequence[bool], wire: bytes, counts: Dict[str, int]) -> None:
    """Feed one chunk of the stream and match what comes out against what was sent, in order."""
    delivered = bytearray(len(sent))
    p = 0
    for f in dec.feed(wire, 0.0):
        # A UART does not reorder: the frame must be one of the next few sent.
        for k in range(p, min(p + 4, len(sent))):
            if sent[k] == f:
                delivered[k] = 1
                p = k + 1
                break
        else:
            if p > 0 and sent[p - 1] == f:
                counts["duplicates_delivered"] += 1
            else:
                counts["accepted_never_sent"] += 1
                if isinstance(f, CommandFrame) and f.arm:
                    counts["false_arms"] += 1
    got = sum(delivered)
    counts["frames_sent"] += len(sent)
    counts["frames_delivered"] += got
    counts["frames_lost"] += len(sent) - got
    counts["clean_frames_lost"] += sum(1 for d, c in zip(delivered, clean) if c and not d)


def failures(result: Dict[str, int]) -> List[str]:
    """The rules of the module docstring that ``result`` breaks (empty: all hold)."""
    out = []
    for key in ("accepted_never_sent", "false_arms", "duplicates_delivered", "clean_frames_lost"):
        if result[key]:
            out.append("%s = %d" % (key, result[key]))
    if result["duplicates_dropped"] != result["duplicates_sent"]:
        out.append("duplicates_dropped %d != duplicates_sent %d" % (result["duplicates_dropped"],
                                                                     result["duplicates_sent"]))
    if result["frames_missed"] != result["frames_lost"]:
        out.append("frames_missed %d != frames_lost %d" % (result["frames_missed"], result["frames_lost"]))
    return out


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Command line: run :func:`fuzz`, print its counts and run time as JSON; exit 1 if a rule is broken."""
    ap = argparse.ArgumentParser(prog="python -m usv_docking.stm32.fuzz", description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--lost-bytes", type=int, default=1000000, help="lost-byte events (default 10**6)")
    ap.add_argument("--inserted-bytes", type=int, default=100000, help="inserted-byte events (default 10**5)")
    ap.add_argument("--bit-flips", type=int, default=100000, help="bit-flip events (default 10**5)")
    ap.add_argument("--duplicates", type=int, default=100000, help="frames sent twice (default 10**5)")
    ap.add_argument("--random-bytes", type=int, default=1000000, help="random bytes (default 10**6)")
    args = ap.parse_args(argv)
    t0 = time.monotonic()
    result = fuzz(args.seed, args.lost_bytes, args.inserted_bytes, args.bit_flips, args.duplicates,
                  args.random_bytes)
    report: Dict[str, object] = dict(result)
    report["seconds"] = round(time.monotonic() - t0, 1)
    bad = failures(result)
    report["failures"] = bad
    print(json.dumps(report, indent=1))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
