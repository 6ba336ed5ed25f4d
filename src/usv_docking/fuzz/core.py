"""The fuzz suite's frame: a :class:`Report` per target run, its :class:`Bar` rules, the registry and the CLI."""

from __future__ import annotations

import argparse
import collections
import datetime
import importlib
import json
import os
import sys
import time
from typing import Any, Callable, Counter, Dict, List, NamedTuple, Optional, Sequence

from usv_docking.hostinfo import machine_description

__all__ = ["SIZES", "TARGETS", "Bar", "Report", "run_target", "failures", "main"]

#: ``full``: the size the committed results use (at most ~2 min per target on 2 busy cores);
#: ``smoke``: a few seconds per target, for the unit test.
SIZES = ("full", "smoke")

#: Target name -> "module:function"; each function is ``f(report, size, seed)`` and fills the report.
TARGETS: Dict[str, str] = collections.OrderedDict([
    ("decoder", "usv_docking.fuzz.link:fuzz_decoder"),
    ("mcu_sim", "usv_docking.fuzz.link:fuzz_mcu_sim"),
    ("dataset", "usv_docking.fuzz.dataset:fuzz_dataset"),
    ("checkpoint", "usv_docking.fuzz.checkpoint:fuzz_checkpoint"),
    ("filter", "usv_docking.fuzz.pbvs:fuzz_filter"),
])

#: Examples of what went wrong kept per report (the counts keep the rest).
MAX_EXAMPLES = 8

_OPS: Dict[str, Callable[[float, float], bool]] = {
    "==": lambda a, b: a == b, "<=": lambda a, b: a <= b, ">=": lambda a, b: a >= b}


class Bar(NamedTuple):
    """One rule over a report's counts: ``value op bound`` (``op`` one of ``==``, ``<=``, ``>=``)."""

    name: str
    value: float
    op: str
    bound: float

    @property
    def ok(self) -> bool:
        """The rule holds."""
        return _OPS[self.op](self.value, self.bound)

    def to_dict(self) -> Dict[str, Any]:
        """For the JSON: name, value, ``want`` (e.g. ``"== 0"``) and ``pass``."""
        return {"name": self.name, "value": self.value, "want": "%s %s" % (self.op, _fmt(self.bound)),
                "pass": self.ok}


def _fmt(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else repr(float(v))


class Report:
    """What one run of one target found: cases tried, every outcome counted, examples, the bars.

    :param target: the target's name; :param size: ``full`` or ``smoke``; :param seed: its seed.
    """

    def __init__(self, target: str, size: str, seed: int):
        self.target = target
        self.size = size
        self.seed = int(seed)
        self.cases = 0
        self.outcomes: Counter[str] = collections.Counter()
        self.examples: List[str] = []
        self.bars: List[Bar] = []
        self.seconds = 0.0  # wall time
        self.cpu_seconds = 0.0  # this process's CPU time: the machine is shared, this is what the run cost

    def count(self, outcome: str, n: int = 1) -> None:
        """Add ``n`` to the count of ``outcome``."""
        self.outcomes[outcome] += int(n)

    def example(self, text: str) -> None:
        """Keep ``text`` (what went wrong, with its case) if fewer than :data:`MAX_EXAMPLES` are kept."""
        if len(self.examples) < MAX_EXAMPLES:
            self.examples.append(text[:500])

    def bar(self, name: str, value: float, op: str = "==", bound: float = 0) -> None:
        """Add the rule ``value op bound``, named ``name``."""
        if op not in _OPS:
            raise ValueError("bar op must be one of %s, got %r" % (", ".join(_OPS), op))
        self.bars.append(Bar(name, value, op, bound))

    def zero(self, *outcomes: str) -> None:
        """One bar per outcome: it never happened."""
        for o in outcomes:
            self.bar(o, self.outcomes[o], "==", 0)

    @property
    def passed(self) -> bool:
        """Every bar holds (and there is at least one)."""
        return bool(self.bars) and all(b.ok for b in self.bars)

    def failed_bars(self) -> List[Bar]:
        """The bars that do not hold."""
        return [b for b in self.bars if not b.ok]

    def to_dict(self) -> Dict[str, Any]:
        """The JSON record of this run."""
        return {"size": self.size, "seed": self.seed, "cases": self.cases,
                "outcomes": dict(sorted(self.outcomes.items())), "seconds": round(self.seconds, 1),
                "cpu_seconds": round(self.cpu_seconds, 1), "bars": [b.to_dict() for b in self.bars],
                "pass": self.passed, "examples": list(self.examples), "date": _now()}


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def run_target(name: str, size: str = "full", seed: int = 0) -> Report:
    """Run target ``name`` (:data:`TARGETS`) at ``size`` with ``seed``; returns its report (timed)."""
    if name not in TARGETS:
        raise ValueError("unknown fuzz target %r (known: %s)" % (name, ", ".join(TARGETS)))
    if size not in SIZES:
        raise ValueError("size must be one of %s, got %r" % (", ".join(SIZES), size))
    module, func = TARGETS[name].split(":")
    fn = getattr(importlib.import_module(module), func)
    report = Report(name, size, seed)
    t0, c0 = time.monotonic(), time.process_time()
    fn(report, size, seed)
    report.seconds = time.monotonic() - t0
    report.cpu_seconds = time.process_time() - c0
    return report


def failures(reports: Sequence[Report]) -> List[str]:
    """``target: bar value (want ...)`` for every bar that fails."""
    return ["%s: %s = %s (want %s %s)" % (r.target, b.name, _fmt(b.value), b.op, _fmt(b.bound))
            for r in reports for b in r.failed_bars()]


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``python -m usv_docking.fuzz``: run the targets, print a line each, write the JSON; 1 if a bar fails."""
    ap = argparse.ArgumentParser(prog="python -m usv_docking.fuzz",
                                 description="Seeded, bounded fuzz targets of every input boundary (issue 21).")
    ap.add_argument("--smoke", action="store_true", help="a few seconds per target instead of the full size")
    ap.add_argument("--targets", nargs="+", choices=list(TARGETS), default=list(TARGETS), metavar="TARGET",
                    help="targets to run (default: all: %s)" % " ".join(TARGETS))
    ap.add_argument("--seed", type=int, default=0, help="seed of every random choice [%(default)s]")
    ap.add_argument("--output", "-o", help="write the results as JSON here (e.g. bench/results/fuzz.json)")
    ap.add_argument("--merge", action="store_true",
                    help="keep the results of the targets not run that --output already holds (same size and seed)")
    args = ap.parse_args(argv)
    size = "smoke" if args.smoke else "full"
    kept: Dict[str, Any] = {}
    if args.merge and args.output and os.path.isfile(args.output):
        with open(args.output, encoding="utf-8") as f:
            old = json.load(f)
        if (old.get("size"), old.get("seed")) != (size, args.seed):
            ap.error("--merge: %s holds size %s seed %s, not %s seed %d"
                     % (args.output, old.get("size"), old.get("seed"), size, args.seed))
        kept = {k: v for k, v in old.get("targets", {}).items() if k not in args.targets}
    reports = []
    for name in args.targets:
        r = run_target(name, size, args.seed)
        reports.append(r)
        bad = r.failed_bars()
        print("fuzz %-10s %9d cases  %2d/%d bars pass  %6.1f s (%.1f s CPU)%s" % (
            name, r.cases, len(r.bars) - len(bad), len(r.bars), r.seconds, r.cpu_seconds,
            "" if not bad else "  FAILED: " + ", ".join("%s = %s" % (b.name, _fmt(b.value)) for b in bad)))
        sys.stdout.flush()
    broken = failures(reports)
    broken += ["%s: %s = %s (want %s)" % (name, b["name"], b["value"], b["want"])
               for name, t in kept.items() for b in t.get("bars", []) if not b.get("pass")]
    if args.output:
        targets = dict(kept)
        targets.update((r.target, r.to_dict()) for r in reports)
        doc = {"tool": "python -m usv_docking.fuzz", "size": size, "seed": args.seed, "date": _now(),
               "host": machine_description(), "pass": not broken, "failures": broken,
               "targets": {k: targets[k] for k in TARGETS if k in targets}}
        d = os.path.dirname(os.path.abspath(args.output))
        os.makedirs(d, exist_ok=True)
        with open(args.output, "w", encoding="utf-8") as f:
            json.dump(doc, f, indent=1)
            f.write("\n")
    print("fuzz: %s (%d targets, %d bars failing)%s" % (
        "PASS" if not broken else "FAIL", len(reports), len(broken),
        "; results in %s" % args.output if args.output else ""))
    return 1 if broken else 0
