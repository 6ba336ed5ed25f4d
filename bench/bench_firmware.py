#!/usr/bin/env python3
"""Thruster-board firmware benchmark: the ARM build in QEMU behind controller_node's serial link.

* ``round_trip_ms_p50`` / ``round_trip_ms_p99``: command -> telemetry echoing it, measured by
  :class:`usv_docking.stm32.link.SerialLink` (controller_node's link class) on the QEMU pty,
  polled every 0.5 ms so the figure is the link's, not the poll period's; 50 Hz armed commands.
* ``watchdog_neutral_ms``: median over trials of the wall time from the last command written
  to the first telemetry read with neutral outputs; ``watchdog_neutral_fw_ms`` the same in
  the firmware's own clock (telemetry uptime), which does not see host scheduling.
* ``fuzz_bytes`` / ``fuzz_accepted_corrupt``: firmware/host/fw_fuzz.c on the host build of the
  decoder (10^6 stream bytes + 10^6 random bytes, seed 1).
* ``flash_bytes`` (text + data) / ``ram_bytes`` (data + bss, the 2 KB stack reservation
  included) of the STM32F103RC build, from arm-none-eabi-size.

QEMU runs on the host's clock: on a shared machine its timing includes the host's load
(``host_load_avg`` records it). Writes bench/results/firmware.json (or ``--output``); prints
one summary line last. ``make bench-firmware`` runs it.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time

from tqdm import tqdm

from usv_docking.stm32.link import SerialLink

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "firmware"))
from qemu_board import OUT, QemuBoard, build  # noqa: E402

F103_ELF = os.path.join(OUT, "f103rc", "usv_thruster.elf")
FUZZ = os.path.join(OUT, "host", "fw_fuzz")
NEUTRAL = 1500


def sizes(elf):
    out = subprocess.run(["arm-none-eabi-size", elf], check=True, stdout=subprocess.PIPE, text=True).stdout
    text, data, bss = (int(v) for v in out.splitlines()[1].split()[:3])
    return {"text": text, "data": data, "bss": bss, "flash_bytes": text + data, "ram_bytes": data + bss}


def fuzz(seed):
    subprocess.run(["make", "-s", "-C", os.path.join(ROOT, "firmware"), "host", "O=" + OUT], check=True)
    r = subprocess.run([FUZZ, "--seed", str(seed), "--stream-bytes", "1000000", "--random-bytes", "1000000"],
                       stdout=subprocess.PIPE, text=True, timeout=300)
    return json.loads(r.stdout)


def percentile(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, max(0, int(round(q / 100.0 * len(xs) + 0.5)) - 1))]


def wait_thrust(link, timeout):
    """Armed commands at 50 Hz until the firmware applies them (past its ESC arming hold)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        link.poll()
        link.send_command(1600, 1600, True)
        t = link.latest_telemetry
        if t is not None and t.pwm_left == 1600 and t.armed:
            return True
        time.sleep(0.02)
    return False


def round_trips(link, n):
    link.poll()
    before = len(link.rtt_ms)
    lost = 0
    for i in tqdm(range(n), desc="round trips", unit="cmd"):
        t0 = time.monotonic()
        seq = link.send_command(1550 + i % 100, 1650 - i % 100, True)
        got = False
        while time.monotonic() - t0 < 0.1:
            if any(f.echo_seq == seq for f in link.poll()):
                got = True
                break
            time.sleep(0.0005)
        lost += not got
        time.sleep(max(0.0, 0.02 - (time.monotonic() - t0)))
    return link.rtt_ms[before:], lost


def watchdog_trial(link):
    if not wait_thrust(link, 5.0):
        raise RuntimeError("no thrust before the watchdog trial")
    for _ in range(10):
        link.poll()
        link.send_command(1600, 1600, True)
        time.sleep(0.02)
    t_last = time.monotonic()
    seq = link.send_command(1600, 1600, True)
    reply_uptime = None  # the firmware's clock when it took the last command
    while time.monotonic() - t_last < 2.0:
        for f in link.poll():
            if f.echo_seq == seq and reply_uptime is None:
                reply_uptime = f.uptime_ms
            if f.pwm_left == NEUTRAL and reply_uptime is not None:
                return (time.monotonic() - t_last) * 1e3, f.uptime_ms - reply_uptime
        time.sleep(0.0005)
    raise RuntimeError("the firmware did not go neutral within 2 s")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--round-trips", type=int, default=1000)
    ap.add_argument("--watchdog-trials", type=int, default=7)
    ap.add_argument("--output", default=os.path.join(ROOT, "bench", "results", "firmware.json"))
    args = ap.parse_args(argv)

    build()
    size = sizes(F103_ELF)
    fz = fuzz(1)
    load0 = os.getloadavg()
    with QemuBoard() as board:
        link = SerialLink(board.pty, reconnect_interval=0.1, initial_seq=None)
        if not wait_thrust(link, 20.0):
            raise SystemExit("bench_firmware: the firmware in QEMU never applied a command")
        rtts, lost = round_trips(link, args.round_trips)
        wd = [watchdog_trial(link) for _ in tqdm(range(args.watchdog_trials), desc="watchdog", unit="trial")]
        stats = link.stats
        link.close()
    load1 = os.getloadavg()
    qemu_version = subprocess.run(["qemu-system-arm", "--version"], stdout=subprocess.PIPE, text=True).stdout
    result = {
        "round_trip_ms_p50": round(percentile(rtts, 50), 3),
        "round_trip_ms_p99": round(percentile(rtts, 99), 3),
        "round_trip_ms_max": round(max(rtts), 3),
        "round_trips": len(rtts),
        "round_trips_unanswered_100ms": lost,
        "watchdog_neutral_ms": round(statistics.median(w for w, _ in wd), 1),
        "watchdog_neutral_ms_trials": [round(w, 1) for w, _ in wd],
        "watchdog_neutral_fw_ms": statistics.median(f for _, f in wd),
        "watchdog_neutral_fw_ms_trials": [f for _, f in wd],
        "fuzz_bytes": fz["fuzz_bytes"],
        "fuzz_accepted_corrupt": fz["accepted_corrupt"],
        "fuzz": fz,
        "flash_bytes": size["flash_bytes"],
        "ram_bytes": size["ram_bytes"],
        "size_f103rc": size,
        "link_stats": {k: v for k, v in vars(stats).items() if isinstance(v, int)},
        "bench": "bench/bench_firmware.py",
        "machine": {"qemu": qemu_version.splitlines()[0], "board": "stm32vldiscovery (STM32F100 model)",
                    "host": platform.node(), "cpus": os.cpu_count(),
                    "host_load_avg": [round(load0[0], 2), round(load1[0], 2)]},
    }
    os.makedirs(os.path.dirname(args.output), exist_ok=True)
    with open(args.output, "w", encoding="utf-8") as f:
        json.dump(result, f, indent=2)
        f.write("\n")
    print("bench_firmware: round trip p50 %.2f ms p99 %.2f ms, watchdog -> neutral %.0f ms (firmware %d ms), "
          "fuzz %d bytes %d corrupt accepted, flash %d B, RAM %d B -> %s"
          % (result["round_trip_ms_p50"], result["round_trip_ms_p99"], result["watchdog_neutral_ms"],
             result["watchdog_neutral_fw_ms"], result["fuzz_bytes"], result["fuzz_accepted_corrupt"],
             result["flash_bytes"], result["ram_bytes"], os.path.relpath(args.output, ROOT)))


if __name__ == "__main__":
    main()
