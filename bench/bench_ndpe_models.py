#!/usr/bin/env python3
"""Model-only CPU benchmark of the NDPE backbones, side by side in one run.

Per backbone (random weights: speed does not depend on their values), single
image, batch 1, ``torch.set_num_threads(--threads)`` (default 2, the node's
setting):

* latency of the bare model under each inference optimisation, cumulatively:
  ``eager_fp32`` (no_grad, NCHW) -> ``inference_mode`` -> ``channels_last`` ->
  ``jit_freeze`` (TorchScript trace + freeze); and the bf16 routes
  ``bf16_autocast`` (fp32 weights, autocast) and ``bf16_weights`` (weights
  cast once) with and without ``jit_freeze``;
* the rollout path as the node runs it, :class:`~usv_docking.ndpe.infer.Estimator`
  (``precision=auto``, jit): ``estimator`` without uncertainty,
  ``estimator_mc16`` with 16 MC-dropout passes, both on a 224x224 uint8 crop, and
  ``predict_848x800`` = ``Estimator.predict`` on a raw T265-sized mono8
  image (preprocessing included) with MC on; also the same in fp32 for a CPU
  without native bf16 (the boat's NUC);
* the relative error of the bf16 backbone features against fp32;
* peak RSS of a fresh process that loads and runs the rollout Estimator.

Each backbone runs in its own subprocess (so peak RSS is its own). Timings:
``--warmup`` calls, then ``--repeats`` rounds of ``--iters`` calls; each round
gives a p50 and a p99 (with few calls p99 is close to the maximum) and the
JSON reports the median over rounds, because the 2 cores are shared with
other work. Output: ``bench/results/ndpe_models.json``; one summary line last.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from typing import Any, Callable, Dict, List, Tuple

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, os.path.join(ROOT, "src"))

DEFAULT_BACKBONES = "vgg19,resnet_lite,mobilenet_lite,vgg19_narrow"


def _percentile(v: List[float], q: float) -> float:
    s = sorted(v)
    k = min(len(s) - 1, max(0, int(round(q / 100.0 * (len(s) - 1)))))
    return s[k]


def _median(v: List[float]) -> float:
    return _percentile(v, 50)


def time_fn(fn: Callable[[], Any], warmup: int, repeats: int, iters: int) -> Dict[str, float]:
    """Median over ``repeats`` rounds of the per-round p50 / p99 latency [ms] of ``fn``."""
    for _ in range(warmup):
        fn()
    p50s, p99s = [], []
    for _ in range(repeats):
        ts = []
        for _ in range(iters):
            t0 = time.perf_counter()
            fn()
            ts.append((time.perf_counter() - t0) * 1e3)
        p50s.append(_percentile(ts, 50))
        p99s.append(_percentile(ts, 99))
    p50 = _median(p50s)
    return {
        # the least-disturbed round: what the code does on an idle CPU (the median is what it does here)
        "best_round_p50_ms": round(min(p50s), 3),
        "p50_ms": round(p50, 3),
        "p99_ms": round(_median(p99s), 3),
        "hz": round(1000.0 / p50, 2),
        "rounds_p50_ms": [round(v, 3) for v in p50s],
    }


def time_interleaved(
    fns: List[Callable[[], Any]], warmup: int, repeats: int, iters: int
) -> Tuple[List[Dict[str, Any]], List[float]]:
    """:func:`time_fn` for several functions called in turn; also the per-call ``fns[1] - fns[0]`` [ms]."""
    for _ in range(warmup):
        for f in fns:
            f()
    rounds: List[List[List[float]]] = []
    diffs: List[float] = []
    for _ in range(repeats):
        ts: List[List[float]] = [[] for _ in fns]
        for _ in range(iters):
            for k, f in enumerate(fns):
                t0 = time.perf_counter()
                f()
                ts[k].append((time.perf_counter() - t0) * 1e3)
            diffs.append(ts[1][-1] - ts[0][-1])
        rounds.append(ts)
    out = []
    for k in range(len(fns)):
        p50s = [_percentile(rd[k], 50) for rd in rounds]
        p99s = [_percentile(rd[k], 99) for rd in rounds]
        p50 = _median(p50s)
        out.append(
            {
                "best_round_p50_ms": round(min(p50s), 3),
                "p50_ms": round(p50, 3),
                "p99_ms": round(_median(p99s), 3),
                "hz": round(1000.0 / p50, 2),
                "rounds_p50_ms": [round(v, 3) for v in p50s],
            }
        )
    return out, diffs


def count_macs(model: Any, size: int) -> float:
    """Multiply-accumulates of one forward [GMAC] (conv and linear layers)."""
    import torch
    import torch.nn as nn

    total = [0]

    def hook(m: Any, inp: Any, out: Any) -> None:
        if isinstance(m, nn.Conv2d):
            total[0] += out.numel() * (m.in_channels // m.groups) * m.kernel_size[0] * m.kernel_size[1]
        elif isinstance(m, nn.Linear):
            total[0] += m.in_features * m.out_features * out.shape[0]

    hs = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, (nn.Conv2d, nn.Linear))]
    with torch.no_grad():
        model(torch.zeros(1, 1, size, size))
    for h in hs:
        h.remove()
    return total[0] / 1e9


def worker(name: str, args: argparse.Namespace) -> Dict[str, Any]:
    """Measure one backbone (runs in its own process)."""
    import numpy as np
    import torch

    from usv_docking.ndpe.checkpoint import LabelStats
    from usv_docking.ndpe.infer import Estimator, _Backbone, cpu_has_native_bf16
    from usv_docking.ndpe.model import build_model, count_parameters
    from usv_docking.ndpe.preprocess import PreprocessParams

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    heavy = name == "vgg19"
    iters = args.iters_heavy if heavy else args.iters
    w, r = args.warmup, args.repeats
    s = args.size
    res: Dict[str, Any] = {"name": name}
    model = build_model(name).eval()
    res["params_m"] = round(count_parameters(model) / 1e6, 3)
    res["gmac"] = round(count_macs(model, s), 3)
    x = torch.randn(1, 1, s, s)
    xc = x.contiguous(memory_format=torch.channels_last)
    v: Dict[str, Any] = {}

    def run(m: Any, inp: Any, mode: str = "inference") -> Callable[[], Any]:
        def f() -> Any:
            if mode == "no_grad":
                with torch.no_grad():
                    return m(inp)
            if mode == "autocast":
                with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
                    return m(inp)
            with torch.inference_mode():
                return m(inp)

        return f

    v["eager_fp32"] = time_fn(run(model, x, "no_grad"), w, r, iters)
    v["inference_mode"] = time_fn(run(model, x), w, r, iters)
    mcl = build_model(name).eval().to(memory_format=torch.channels_last)
    v["channels_last"] = time_fn(run(mcl, xc), w, r, iters)
    with torch.no_grad():
        frozen = torch.jit.freeze(torch.jit.trace(mcl, xc))
    v["jit_freeze"] = time_fn(run(frozen, xc), w, r, iters)
    del frozen
    bf16 = cpu_has_native_bf16()
    res["native_bf16"] = bf16
    v["bf16_autocast"] = time_fn(run(mcl, xc, "autocast"), w, r, iters)
    mb = build_model(name).eval().to(dtype=torch.bfloat16, memory_format=torch.channels_last)
    mb.load_state_dict({k: t.to(torch.bfloat16) if t.is_floating_point() else t for k, t in mcl.state_dict().items()})
    xb = xc.to(torch.bfloat16)
    v["bf16_weights"] = time_fn(run(mb, xb), w, r, iters)
    with torch.no_grad():
        frozen_b = torch.jit.freeze(torch.jit.trace(mb, xb))
    v["bf16_weights_jit_freeze"] = time_fn(run(frozen_b, xb), w, r, iters)
    del frozen_b
    # bf16 accuracy: relative error of the backbone features (meaningful even with random weights).
    with torch.inference_mode():
        imgs = torch.rand(4, 1, s, s).contiguous(memory_format=torch.channels_last)
        f32 = _Backbone(mcl)(imgs)
        f16 = _Backbone(mb)(imgs.to(torch.bfloat16)).float()
        res["bf16_feature_rel_err"] = round(float((f16 - f32).norm() / f32.norm()), 5)
    del mb, xb
    res["variants"] = v

    # The rollout path: Estimator, as the node builds it.
    stats = LabelStats((3.3, 0.0, 0.0), (2.0, 1.0, 0.5))
    params = PreprocessParams(size=s)
    crop = np.random.RandomState(0).randint(0, 255, (s, s)).astype(np.uint8)
    raw = np.random.RandomState(1).randint(0, 255, (800, 848)).astype(np.uint8)
    rollout: Dict[str, Any] = {}
    mc_cost: Dict[str, float] = {}
    for prec in ["auto", "fp32"]:
        est0 = Estimator(build_model(name), stats, params, precision=prec, jit=True, mc_samples=0)
        est16 = Estimator(build_model(name), stats, params, precision=prec, jit=True, mc_samples=args.mc_samples)
        tag = "" if prec == "auto" else "_fp32"
        names = ["estimator" + tag, "estimator_mc%d%s" % (args.mc_samples, tag), "predict_848x800" + tag]
        fns = [
            lambda e=est0: e.predict_prepared(crop),
            lambda e=est16: e.predict_prepared(crop),
            lambda e=est16: e.predict(raw),
        ]
        # Interleaved: the three see the same interference, so their differences mean something.
        stats_, diffs = time_interleaved(fns, w, r, iters)
        for n_, st_ in zip(names, stats_):
            rollout[n_] = dict(st_, precision=est16.precision)
        rollout["predict_848x800" + tag]["mc_samples"] = args.mc_samples
        mc_cost[prec] = round(_median(diffs), 3)
        del est0, est16, fns
    res["rollout"] = rollout
    # median over calls of (MC call - plain call), measured back to back
    res["mc_cost_ms"] = mc_cost["auto"]
    res["mc_cost_ms_fp32"] = mc_cost["fp32"]
    return res


def rss_worker(name: str, args: argparse.Namespace) -> Dict[str, Any]:
    """Peak RSS [MB] of a process that builds the rollout Estimator and runs it on 848x800 frames."""
    import numpy as np
    import torch

    from usv_docking.ndpe.checkpoint import LabelStats
    from usv_docking.ndpe.infer import Estimator
    from usv_docking.ndpe.model import build_model
    from usv_docking.ndpe.preprocess import PreprocessParams

    torch.set_num_threads(args.threads)
    est = Estimator(
        build_model(name),
        LabelStats((3.3, 0.0, 0.0), (2.0, 1.0, 0.5)),
        PreprocessParams(size=args.size),
        mc_samples=args.mc_samples,
    )
    raw = np.random.RandomState(1).randint(0, 255, (800, 848)).astype(np.uint8)
    for _ in range(10):
        est.predict(raw)
    return {
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1),
        "precision": est.precision,
    }


def _spawn(mode: str, name: str, argv: List[str]) -> Dict[str, Any]:
    cmd = [sys.executable, os.path.abspath(__file__), mode, name] + argv
    env = dict(os.environ, PYTHONPATH=os.path.join(ROOT, "src") + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = subprocess.run(cmd, capture_output=True, env=env, check=False)
    if out.returncode != 0:
        raise RuntimeError("%s %s failed:\n%s" % (mode, name, out.stderr.decode("utf-8", "replace")[-3000:]))
    return json.loads(out.stdout.decode("utf-8").strip().splitlines()[-1])


def choose_light(results: Dict[str, Dict[str, Any]], budget_ms: float) -> str:
    """The light backbone: of those whose fp32 rollout with MC (a CPU without bf16) fits ``budget_ms``,
    the one with the most compute (GMAC) as the capacity proxy; else the fastest.

    Uses each timing's least-disturbed round, so a burst of other work on the
    shared cores during one backbone's turn does not decide the choice.
    """
    key = "predict_848x800_fp32"
    light = {k: v for k, v in results.items() if k != "vgg19"}
    fits = {k: v for k, v in light.items() if v["rollout"][key]["best_round_p50_ms"] <= budget_ms}
    if fits:
        return max(fits, key=lambda k: fits[k]["gmac"])
    return min(light, key=lambda k: light[k]["rollout"][key]["best_round_p50_ms"])


ROWS = [
    ("eager fp32, no_grad, NCHW", "variants", "eager_fp32"),
    ("+ inference_mode", "variants", "inference_mode"),
    ("+ channels-last", "variants", "channels_last"),
    ("+ jit.freeze (fp32)", "variants", "jit_freeze"),
    ("bf16 autocast (fp32 weights)", "variants", "bf16_autocast"),
    ("bf16 weights, channels-last", "variants", "bf16_weights"),
    ("bf16 weights + jit.freeze", "variants", "bf16_weights_jit_freeze"),
    ("Estimator, no uncertainty, 224 crop", "rollout", "estimator"),
    ("Estimator, MC 16, 224 crop", "rollout", "estimator_mc16"),
    ("**rollout: predict() on 848x800, MC 16, precision auto**", "rollout", "predict_848x800"),
    ("rollout in fp32 (a CPU without bf16)", "rollout", "predict_848x800_fp32"),
]


def markdown_table(doc: Dict[str, Any]) -> str:
    """The JSON as a Markdown table: p50 ms (least-disturbed round's p50) per variant and backbone."""
    names = list(doc["backbones"])
    lines = ["| ms per image, p50 (best round) | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for label, group, key in ROWS:
        cells = []
        for n in names:
            v = doc["backbones"][n].get(group, {}).get(key)
            cells.append("-" if v is None else "%.3g (%.3g)" % (v["p50_ms"], v["best_round_p50_ms"]))
        lines.append("| %s | %s |" % (label, " | ".join(cells)))
    b = doc["backbones"]
    lines.append(
        "| rollout rate [Hz], median / best round | "
        + " | ".join(
            "%.3g / %.3g"
            % (
                b[n]["rollout"]["predict_848x800"]["hz"],
                1000.0 / b[n]["rollout"]["predict_848x800"]["best_round_p50_ms"],
            )
            for n in names
        )
        + " |"
    )
    lines.append(
        "| fp32 rollout rate [Hz], median / best round | "
        + " | ".join(
            "%.3g / %.3g"
            % (
                b[n]["rollout"]["predict_848x800_fp32"]["hz"],
                1000.0 / b[n]["rollout"]["predict_848x800_fp32"]["best_round_p50_ms"],
            )
            for n in names
        )
        + " |"
    )
    lines.append(
        "| MC-16 cost [ms], paired, bf16 / fp32 | "
        + " | ".join("%.2g / %.2g" % (b[n]["mc_cost_ms"], b[n]["mc_cost_ms_fp32"]) for n in names)
        + " |"
    )
    lines.append("| peak RSS, rollout process [MB] | " + " | ".join("%.0f" % b[n]["peak_rss_mb"] for n in names) + " |")
    lines.append(
        "| bf16 vs fp32 features, rel. L2 | "
        + " | ".join("%.1f %%" % (100 * b[n]["bf16_feature_rel_err"]) for n in names)
        + " |"
    )
    lines.append(
        "| parameters [M] / GMAC | "
        + " | ".join("%.3g / %.3g" % (b[n]["params_m"], b[n]["gmac"]) for n in names)
        + " |"
    )
    return "\n".join(lines)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--backbones", default=DEFAULT_BACKBONES)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--size", type=int, default=224)
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--iters", type=int, default=40, help="calls per round, light backbones")
    p.add_argument("--iters-heavy", type=int, default=12, help="calls per round, vgg19")
    p.add_argument("--mc-samples", type=int, default=16)
    p.add_argument(
        "--budget-ms", type=float, default=11.0, help="model budget for the light backbone: a third of a 30 Hz frame"
    )
    p.add_argument("--out", default=os.path.join(HERE, "results", "ndpe_models.json"))
    if len(sys.argv) > 2 and sys.argv[1] in ("--worker", "--rss-worker"):
        mode, name = sys.argv[1], sys.argv[2]
        args = p.parse_args(sys.argv[3:])
        print(json.dumps(worker(name, args) if mode == "--worker" else rss_worker(name, args)))
        return 0
    p.add_argument("--table", metavar="JSON", help="print an existing result file as a Markdown table and exit")
    args = p.parse_args()
    if args.table:
        with open(args.table, encoding="utf-8") as f:
            print(markdown_table(json.load(f)))
        return 0
    fwd = [
        "--threads",
        str(args.threads),
        "--size",
        str(args.size),
        "--warmup",
        str(args.warmup),
        "--repeats",
        str(args.repeats),
    ]
    fwd += ["--iters", str(args.iters), "--iters-heavy", str(args.iters_heavy), "--mc-samples", str(args.mc_samples)]
    results: Dict[str, Dict[str, Any]] = {}
    t0 = time.monotonic()
    for name in [b.strip() for b in args.backbones.split(",") if b.strip()]:
        print("bench_ndpe_models: %s ..." % name, file=sys.stderr, flush=True)
        res = _spawn("--worker", name, fwd)
        res.update(_spawn("--rss-worker", name, fwd))
        results[name] = res
    import torch

    chosen = choose_light(results, args.budget_ms) if len(results) > 1 and "vgg19" in results else None
    doc = {
        "benchmark": "ndpe_models (model only, random weights, batch 1)",
        "threads": args.threads,
        "input": "1x1x%dx%d" % (args.size, args.size),
        "method": "warm-up %d, then %d rounds of N calls (vgg19 %d, others %d); p50/p99 per round, median over rounds"
        % (args.warmup, args.repeats, args.iters_heavy, args.iters),
        "cpu": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "torch": str(torch.__version__),
        "mc_samples": args.mc_samples,
        "budget_ms": args.budget_ms,
        "chosen_light": chosen,
        "wall_s": round(time.monotonic() - t0, 1),
        "backbones": results,
    }
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w", encoding="utf-8") as f:
        json.dump(doc, f, indent=2)
    parts = []
    for name, r in results.items():
        ro = r["rollout"]
        parts.append(
            "%s %.1f Hz (p50 %.1f ms p99 %.1f ms %s+jit, mc%d +%.2f ms; fp32 %.1f Hz; %.0f MB)"
            % (
                name,
                ro["predict_848x800"]["hz"],
                ro["predict_848x800"]["p50_ms"],
                ro["predict_848x800"]["p99_ms"],
                ro["predict_848x800"]["precision"],
                args.mc_samples,
                r["mc_cost_ms"],
                ro["predict_848x800_fp32"]["hz"],
                r["peak_rss_mb"],
            )
        )
    print(
        "ndpe_models [%d threads, predict() on 848x800 incl. preprocessing, MC on]: %s | light: %s -> %s"
        % (args.threads, "; ".join(parts), chosen, os.path.relpath(args.out, ROOT))
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
