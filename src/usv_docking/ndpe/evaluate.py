"""NDPE evaluation (``ndpe_eval``): the paper's experiments as numbers and figures.

On a held-out dataset (scenes the model never saw)::

    ndpe_eval --checkpoint runs/ndpe/best.pt --data data/heldout --out runs/eval

writes

* ``per_sample.csv``: truth, estimate, position error [m], yaw error [deg],
  the paper's MSE (on labels normalised with the checkpoint's statistics),
  distance [m], speed [m/s], predicted standard deviations;
* ``summary.json`` / ``summary.md``: RMSE / MAE / median / p95 overall and at
  0-5 m, 5-10 m and beyond; regression slopes of the error against distance
  and speed; how well the MC-dropout covariance covers the errors;
* ``error_vs_distance.png`` and ``error_vs_speed.png``: per-sample MSE with
  its least-squares line and slope (the paper's distance / velocity figures).

The data-efficiency experiment (the paper trains on 400 ... 2000 pairs, with
and without augmentation, and compares losses)::

    ndpe_eval --data-efficiency --train-data data/train --augmented-data data/train_aug \\
              --data data/heldout --sizes 400,800,1200,1600,2000 --backbone vgg19 --out runs/eff

trains one model per (size, augmentation) on nested subsets of the original
images (with augmentation: plus the augmented copies of exactly those images)
and evaluates each on the held-out set: ``data_efficiency.json/.csv/.png``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import logging
import math
import os
import sys
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from usv_docking.ndpe.checkpoint import LabelStats, plain
from usv_docking.ndpe.infer import Estimator
from usv_docking.ndpe.preprocess import NdpeError, crop_resize, normalize
from usv_docking.ndpe.train import (
    Record,
    TrainConfig,
    add_recipe_arguments,
    dataset_fingerprint,
    default_cache_dir,
    fit,
    load_images,
    recipe_from_args,
    records_from_dataset_dirs,
    split_indices,
)
from usv_docking.ndpe.uncertainty import mahalanobis_sq, wrap_angles

__all__ = [
    "DISTANCE_BANDS",
    "predict_records",
    "per_sample",
    "summarize",
    "regression",
    "plot_error_vs",
    "write_report",
    "evaluate",
    "data_efficiency",
    "plot_data_efficiency",
    "main",
]

_log = logging.getLogger(__name__)

#: Distance bands [m) reported separately (the issue: 0-5 m and 5-10 m).
DISTANCE_BANDS: Tuple[Tuple[float, float], ...] = ((0.0, 5.0), (5.0, 10.0), (10.0, math.inf))
#: chi-square 95 % quantile with 3 degrees of freedom: an error inside the 95 % ellipsoid has d^2 below it.
CHI2_3_95 = 7.814727903251178

# The preprocessing this module uses (a test asserts it is the one object everywhere).
_PREPROCESS = (crop_resize, normalize)


def predict_records(
    est: Estimator,
    records: Sequence[Record],
    cache_dir: Optional[str] = None,
    batch_size: int = 32,
    progress: bool = True,
) -> Tuple[np.ndarray, np.ndarray]:
    """Estimates for every record: ``(pred (N, 3) [m, m, rad], cov (N, 3, 3))``, batched."""
    from tqdm import tqdm

    images = load_images(records, est.params, cache_dir, progress=progress)
    preds, covs = [], []
    for i in tqdm(range(0, len(records), batch_size), desc="evaluate", unit="batch", disable=not progress, leave=False):
        p, c = est.predict_prepared(np.ascontiguousarray(images[i : i + batch_size]))
        preds.append(p)
        covs.append(c)
    if not preds:
        return np.zeros((0, 3)), np.zeros((0, 3, 3))
    return np.concatenate(preds), np.concatenate(covs)


def per_sample(
    records: Sequence[Record], pred: np.ndarray, cov: np.ndarray, stats: LabelStats
) -> Dict[str, np.ndarray]:
    """Per-sample errors as columns (numpy arrays of length N).

    ``mse_norm`` is the paper's loss for one sample: the mean over (x, y, yaw)
    of the squared error on labels normalised with ``stats`` (yaw error wrapped).
    """
    truth = np.array([r.label for r in records], dtype=np.float64).reshape(-1, 3)
    err = pred - truth
    err[:, 2] = wrap_angles(err[:, 2])
    std = np.sqrt(np.maximum(np.diagonal(cov, axis1=1, axis2=2), 0.0))
    known = bool(np.any(cov))
    d2 = mahalanobis_sq(err, cov) if known and len(err) else np.full(len(err), np.nan)
    return {
        "key": np.array([r.key for r in records], dtype=object),
        "label_x": truth[:, 0],
        "label_y": truth[:, 1],
        "label_yaw": truth[:, 2],
        "pred_x": pred[:, 0],
        "pred_y": pred[:, 1],
        "pred_yaw": pred[:, 2],
        "pos_err_m": np.hypot(err[:, 0], err[:, 1]),
        "yaw_err_deg": np.degrees(np.abs(err[:, 2])),
        "mse_norm": ((err / np.asarray(stats.std)) ** 2).mean(axis=1),
        "distance_m": np.hypot(truth[:, 0], truth[:, 1]),
        "speed_mps": np.array([r.speed for r in records], dtype=np.float64),
        "std_x_m": std[:, 0],
        "std_y_m": std[:, 1],
        "std_yaw_deg": np.degrees(std[:, 2]),
        "mahalanobis_sq": d2,
        "augmented": np.array([bool(r.augmented) for r in records]),
    }


def regression(x: np.ndarray, y: np.ndarray) -> Optional[Dict[str, float]]:
    """Least-squares line ``y = slope * x + intercept`` over finite pairs; None if x does not vary."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if len(x) < 2 or float(np.ptp(x)) <= 0:
        return None
    slope, intercept = np.polyfit(x, y, 1)
    r = float(np.corrcoef(x, y)[0, 1]) if float(np.std(y)) > 0 else 0.0
    return {"slope": float(slope), "intercept": float(intercept), "r": r, "n": int(len(x))}


def _stats(v: np.ndarray) -> Dict[str, float]:
    v = np.asarray(v, dtype=np.float64)
    if len(v) == 0:
        return {"rmse": float("nan"), "mae": float("nan"), "median": float("nan"), "p95": float("nan")}
    return {
        "rmse": float(np.sqrt(np.mean(v**2))),
        "mae": float(np.mean(np.abs(v))),
        "median": float(np.median(v)),
        "p95": float(np.percentile(v, 95)),
    }


def _block(t: Dict[str, np.ndarray], sel: np.ndarray) -> Dict[str, Any]:
    pos, yaw = _stats(t["pos_err_m"][sel]), _stats(t["yaw_err_deg"][sel])
    return {
        "n": int(sel.sum()),
        "pos_rmse_m": pos["rmse"],
        "pos_mae_m": pos["mae"],
        "pos_median_m": pos["median"],
        "pos_p95_m": pos["p95"],
        "yaw_rmse_deg": yaw["rmse"],
        "yaw_mae_deg": yaw["mae"],
        "yaw_median_deg": yaw["median"],
        "yaw_p95_deg": yaw["p95"],
        "mse_norm": float(np.mean(t["mse_norm"][sel])) if sel.any() else float("nan"),
    }


def summarize(t: Dict[str, np.ndarray]) -> Dict[str, Any]:
    """Overall and per-distance-band metrics, error-vs-distance / speed regressions, uncertainty coverage."""
    n = len(t["pos_err_m"])
    all_ = np.ones(n, dtype=bool)
    out: Dict[str, Any] = {"overall": _block(t, all_), "bands": {}}
    for lo, hi in DISTANCE_BANDS:
        sel = (t["distance_m"] >= lo) & (t["distance_m"] < hi)
        name = "%g-%gm" % (lo, hi) if math.isfinite(hi) else ">%gm" % lo
        out["bands"][name] = _block(t, sel)
    out["vs_distance"] = {
        "mse_norm": regression(t["distance_m"], t["mse_norm"]),
        "pos_err_m": regression(t["distance_m"], t["pos_err_m"]),
    }
    out["vs_speed"] = {
        "mse_norm": regression(t["speed_mps"], t["mse_norm"]),
        "pos_err_m": regression(t["speed_mps"], t["pos_err_m"]),
    }
    d2 = t["mahalanobis_sq"]
    if n and np.all(np.isfinite(d2)):
        pos_std = np.hypot(t["std_x_m"], t["std_y_m"])
        corr = (
            float(np.corrcoef(pos_std, t["pos_err_m"])[0, 1])
            if n > 2 and np.std(pos_std) > 0 and np.std(t["pos_err_m"]) > 0
            else float("nan")
        )
        out["uncertainty"] = {
            "mean_pos_std_m": float(np.mean(pos_std)),
            "mean_yaw_std_deg": float(np.mean(t["std_yaw_deg"])),
            "mean_mahalanobis_sq": float(np.mean(d2)),
            "coverage_95": float(np.mean(d2 < CHI2_3_95)),
            "corr_pos_std_vs_err": corr,
        }
    else:
        out["uncertainty"] = None
    return out


def plot_error_vs(
    x: np.ndarray, t: Dict[str, np.ndarray], xlabel: str, path: str, title: str, xunit: str = "unit"
) -> Optional[str]:
    """Two panels: the paper's per-sample MSE and the position error against ``x``, each with its red regression line."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9.6, 4.0), dpi=110)
    FigureCanvasAgg(fig)
    for k, (col, ylabel) in enumerate((("mse_norm", "MSE (normalised labels)"), ("pos_err_m", "position error [m]"))):
        ax = fig.add_subplot(1, 2, k + 1)
        y = t[col]
        ok = np.isfinite(x) & np.isfinite(y)
        ax.scatter(x[ok], y[ok], s=6, alpha=0.5)
        fitted = regression(x, y)
        if fitted is not None:
            xs = np.array([np.min(x[ok]), np.max(x[ok])])
            ax.plot(
                xs,
                fitted["slope"] * xs + fitted["intercept"],
                "r-",
                label="slope %.3g per %s" % (fitted["slope"], xunit),
            )
            ax.legend()
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path)
    return path


def _write_table(t: Dict[str, np.ndarray], path: str) -> None:
    cols = list(t.keys())
    with open(path, "w", encoding="utf-8", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(cols)
        for i in range(len(t["key"])):
            w.writerow(
                [
                    t[c][i]
                    if isinstance(t[c][i], str)
                    else ("%.6g" % t[c][i] if isinstance(t[c][i], (float, np.floating)) else t[c][i])
                    for c in cols
                ]
            )


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return "%.4g" % v
    return str(v)


def write_report(summary: Dict[str, Any], out_dir: str) -> Tuple[str, str]:
    """``summary.json`` and ``summary.md`` in ``out_dir``; returns their paths."""
    os.makedirs(out_dir, exist_ok=True)
    jpath, mpath = os.path.join(out_dir, "summary.json"), os.path.join(out_dir, "summary.md")
    with open(jpath, "w", encoding="utf-8") as f:
        json.dump(plain(summary), f, indent=2, allow_nan=True)
    lines = [
        "# NDPE evaluation",
        "",
        "- model: `%s` (%s)" % (summary.get("model_id"), summary.get("arch")),
        "- held-out data: %s" % ", ".join(summary.get("data", [])),
        "",
    ]
    lines += [
        "| set | n | pos RMSE [m] | pos median [m] | pos p95 [m] | yaw RMSE [deg] | yaw median [deg] | MSE (norm.) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    rows = [("all", summary["overall"])] + list(summary["bands"].items())
    for name, b in rows:
        lines.append(
            "| %s | %d | %s | %s | %s | %s | %s | %s |"
            % (
                name,
                b["n"],
                _fmt(b["pos_rmse_m"]),
                _fmt(b["pos_median_m"]),
                _fmt(b["pos_p95_m"]),
                _fmt(b["yaw_rmse_deg"]),
                _fmt(b["yaw_median_deg"]),
                _fmt(b["mse_norm"]),
            )
        )
    lines.append("")
    for what, key in (("distance [m]", "vs_distance"), ("speed [m/s]", "vs_speed")):
        reg = summary[key]["mse_norm"]
        lines.append(
            "- MSE vs %s: slope %s (r %s)"
            % (what, _fmt(reg["slope"]) if reg else "n/a", _fmt(reg["r"]) if reg else "n/a")
        )
    u = summary.get("uncertainty")
    if u:
        lines.append(
            "- uncertainty: mean position std %.3g m, 95 %% ellipsoid covers %.1f %% of errors, corr(std, error) %s"
            % (u["mean_pos_std_m"], 100 * u["coverage_95"], _fmt(u["corr_pos_std_vs_err"]))
        )
    with open(mpath, "w", encoding="utf-8") as f:
        f.write("\n".join(lines) + "\n")
    return jpath, mpath


def evaluate(
    est: Estimator,
    records: Sequence[Record],
    out_dir: Optional[str] = None,
    data: Sequence[str] = (),
    cache_dir: Optional[str] = None,
    progress: bool = True,
) -> Dict[str, Any]:
    """Evaluate ``est`` on ``records``; with ``out_dir`` write the table, summary and figures there."""
    if not records:
        raise NdpeError("no held-out records to evaluate")
    pred, cov = predict_records(est, records, cache_dir, progress=progress)
    t = per_sample(records, pred, cov, est.labels)
    summary = summarize(t)
    summary.update(
        {
            "model_id": est.model_id,
            "arch": est.arch,
            "data": [os.path.abspath(d) for d in data],
            "dataset_fingerprint": dataset_fingerprint(records),
            "n": len(records),
            "mc_samples": est.mc_samples,
            "precision": est.precision,
            "head_precision": est.head_precision,
        }
    )
    train_fp = (est.checkpoint.get("dataset") or {}).get("fingerprint")
    summary["same_data_as_training"] = bool(train_fp and train_fp == summary["dataset_fingerprint"])
    if out_dir:
        os.makedirs(out_dir, exist_ok=True)
        _write_table(t, os.path.join(out_dir, "per_sample.csv"))
        write_report(summary, out_dir)
        plot_error_vs(
            t["distance_m"],
            t,
            "distance to the dock [m]",
            os.path.join(out_dir, "error_vs_distance.png"),
            "Error vs distance (%s)" % est.arch,
            "m",
        )
        plot_error_vs(
            t["speed_mps"],
            t,
            "boat speed [m/s]",
            os.path.join(out_dir, "error_vs_speed.png"),
            "Error vs speed (%s)" % est.arch,
            "m/s",
        )
        summary["files"] = sorted(os.listdir(out_dir))
    return summary


# ----------------------------------------------------------------------------
# Data efficiency.


def data_efficiency(
    pool: Sequence[Record],
    heldout: Sequence[Record],
    out_dir: str,
    sizes: Sequence[int] = (400, 800, 1200, 1600, 2000),
    augmented: Optional[Sequence[Record]] = None,
    config: Optional[TrainConfig] = None,
    cache_dir: Optional[str] = None,
    seed: int = 0,
    progress: bool = True,
) -> Dict[str, Any]:
    """Train on nested subsets of ``pool`` (originals), with and without their augmented copies; test on ``heldout``.

    :param sizes: numbers of original pairs; sizes above the pool are skipped (noted in the result).
    :param augmented: augmented rows (their ``group`` names the original); None: the no-augmentation curve only.
    :param config: training configuration per run (``write_files`` is forced off; the split inside
        each subset uses its ``val_fraction`` / ``seed``).
    :returns: ``{"runs": [...], "skipped_sizes": [...], ...}``; also written to
        ``data_efficiency.json`` / ``.csv`` / ``.png`` in ``out_dir``.
    """
    base = dataclasses.replace(config or TrainConfig(), write_files=False)
    originals = [r for r in pool if not r.augmented]
    aug = list(augmented or [])
    if not originals or not heldout:
        raise NdpeError("data efficiency needs original training records and held-out records")

    params = base.preprocess_params()
    combined = originals + aug
    images = load_images(combined, params, cache_dir, progress=progress)
    labels = np.array([r.label for r in combined], dtype=np.float64)
    held_images = load_images(list(heldout), params, cache_dir, progress=progress)
    perm = np.random.RandomState(seed).permutation(len(originals))
    aug_by_group: Dict[str, List[int]] = {}
    for j, r in enumerate(aug):
        aug_by_group.setdefault(r.group, []).append(len(originals) + j)
    runs: List[Dict[str, Any]] = []
    skipped = [int(n) for n in sizes if n > len(originals)]
    variants = [False, True] if aug else [False]
    for n in [int(s) for s in sizes if s <= len(originals)]:
        chosen = perm[:n]
        for with_aug in variants:
            idx = list(chosen)
            if with_aug:
                for i in chosen:
                    idx.extend(aug_by_group.get(originals[i].group, []))
            idx_arr = np.array(sorted(idx), dtype=np.int64)
            groups = [combined[i].group for i in idx_arr]
            tr, va = split_indices(len(idx_arr), base.val_fraction, base.seed, groups)
            result = fit(images, labels, idx_arr[tr], idx_arr[va], dataclasses.replace(base, progress=False))
            est = Estimator(
                result.model,
                result.labels,
                params,
                model_id="eff-%d-%s" % (n, "aug" if with_aug else "noaug"),
                precision="fp32",
                jit=False,
                mc_samples=0,
            )
            preds = [
                est.predict_prepared(np.ascontiguousarray(held_images[i : i + 64]))[0]
                for i in range(0, len(heldout), 64)
            ]
            t = per_sample(list(heldout), np.concatenate(preds), np.zeros((len(heldout), 3, 3)), result.labels)
            best = next((h for h in result.history if h["epoch"] == result.best_epoch), result.history[-1])
            run = {
                "size": n,
                "augmented": with_aug,
                "n_train_rows": int(len(tr)),
                "n_val_rows": int(len(va)),
                "best_epoch": result.best_epoch,
                "train_loss": float(best["train_loss"]),
                "val_loss": float(best["val_loss"]),
                "heldout_mse_norm": float(np.mean(t["mse_norm"])),
                "heldout_pos_rmse_m": float(np.sqrt(np.mean(t["pos_err_m"] ** 2))),
                "heldout_yaw_rmse_deg": float(np.sqrt(np.mean(t["yaw_err_deg"] ** 2))),
            }
            runs.append(run)
            if progress:
                _log.info("data efficiency: %s", run)
    out = {
        "runs": runs,
        "skipped_sizes": skipped,
        "pool_originals": len(originals),
        "pool_augmented": len(aug),
        "heldout": len(heldout),
        "train_config": dataclasses.asdict(base),
    }
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, "data_efficiency.json"), "w", encoding="utf-8") as f:
        json.dump(plain(out), f, indent=2, allow_nan=True)
    if runs:
        with open(os.path.join(out_dir, "data_efficiency.csv"), "w", encoding="utf-8", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(runs[0].keys()), lineterminator="\n")
            w.writeheader()
            w.writerows(runs)
        plot_data_efficiency(runs, os.path.join(out_dir, "data_efficiency.png"))
    return out


def plot_data_efficiency(runs: Sequence[Dict[str, Any]], path: str) -> str:
    """The paper's data-efficiency figure: training / validation / held-out MSE against training-set size."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9.6, 4.0), dpi=110)
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    for with_aug, style in ((False, "-"), (True, "--")):
        rs = sorted((r for r in runs if r["augmented"] == with_aug), key=lambda r: r["size"])
        if not rs:
            continue
        tag = "with aug." if with_aug else "no aug."
        n = [r["size"] for r in rs]
        ax1.plot(n, [r["train_loss"] for r in rs], "o" + style, label="train, %s" % tag)
        ax1.plot(n, [r["val_loss"] for r in rs], "s" + style, label="validation, %s" % tag)
        ax1.plot(n, [r["heldout_mse_norm"] for r in rs], "^" + style, label="held-out, %s" % tag)
        ax2.plot(n, [r["heldout_pos_rmse_m"] for r in rs], "^" + style, label="held-out, %s" % tag)
    ax1.set_yscale("log")
    ax1.set_xlabel("training pairs (originals)")
    ax1.set_ylabel("MSE (normalised labels)")
    ax2.set_xlabel("training pairs (originals)")
    ax2.set_ylabel("held-out position RMSE [m]")
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("NDPE data efficiency")
    fig.tight_layout()
    fig.savefig(path)
    return path


# ----------------------------------------------------------------------------
# CLI


def build_parser() -> argparse.ArgumentParser:
    """The ``ndpe_eval`` command line."""
    p = argparse.ArgumentParser(
        prog="ndpe_eval",
        description="Evaluate an NDPE checkpoint on held-out data, or run the data-efficiency experiment.",
    )
    p.add_argument("--data", nargs="+", required=True, help="held-out dataset folders (scenes the model never saw)")
    p.add_argument("--out", default="runs/ndpe_eval", help="output folder (default: %(default)s)")
    p.add_argument("--checkpoint", help="the model to evaluate (evaluation mode)")
    p.add_argument("--device", default="cpu", help="cpu | cuda | auto (default: %(default)s)")
    p.add_argument(
        "--precision",
        default="fp32",
        choices=["auto", "fp32", "bf16", "int8"],
        help="inference precision (default: %(default)s, the reference; int8 needs an ndpe_quantize'd checkpoint)",
    )
    p.add_argument("--mc-samples", type=int, help="MC-dropout passes (default: the checkpoint's; 0 = off)")
    p.add_argument("--cache-dir", help="preprocessed-image cache folder (default: none for evaluation)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    g = p.add_argument_group("data efficiency (--data-efficiency)")
    g.add_argument("--data-efficiency", action="store_true", help="train per size and evaluate each on --data")
    g.add_argument("--train-data", nargs="+", help="original (non-augmented) training dataset folders")
    g.add_argument(
        "--augmented-data", nargs="+", help="augmented copies of --train-data (adds the 'with augmentation' curve)"
    )
    g.add_argument(
        "--sizes", default="400,800,1200,1600,2000", help="comma-separated training-set sizes (default: %(default)s)"
    )
    add_recipe_arguments(g)
    return p


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``ndpe_eval``: exit 0 on success, 2 on a configuration / data / checkpoint error."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        heldout, issues = records_from_dataset_dirs(args.data)
        if issues:
            print(
                "ndpe_eval: %d dataset issue(s) in the held-out data (rows skipped); first: %s"
                % (len(issues), issues[0]),
                file=sys.stderr,
            )
        if args.data_efficiency:
            if not args.train_data:
                raise NdpeError("--data-efficiency needs --train-data")
            pool, _ = records_from_dataset_dirs(args.train_data)
            aug = records_from_dataset_dirs(args.augmented_data)[0] if args.augmented_data else None
            cfg = TrainConfig(device=args.device, **recipe_from_args(args))
            sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
            res = data_efficiency(
                pool,
                heldout,
                args.out,
                sizes,
                aug,
                cfg,
                args.cache_dir or default_cache_dir(),
                seed=args.seed,
                progress=not args.quiet,
            )
            for r in res["runs"]:
                print(
                    "ndpe_eval: size %5d %-8s val %.4g held-out mse %.4g pos %.3f m yaw %.2f deg"
                    % (
                        r["size"],
                        "aug" if r["augmented"] else "no-aug",
                        r["val_loss"],
                        r["heldout_mse_norm"],
                        r["heldout_pos_rmse_m"],
                        r["heldout_yaw_rmse_deg"],
                    )
                )
            if res["skipped_sizes"]:
                print(
                    "ndpe_eval: skipped sizes above the %d original pairs: %s"
                    % (res["pool_originals"], res["skipped_sizes"])
                )
            return 0
        if not args.checkpoint:
            raise NdpeError("give --checkpoint (evaluation) or --data-efficiency")
        est = Estimator.load(args.checkpoint, device=args.device, precision=args.precision, mc_samples=args.mc_samples)
        s = evaluate(est, heldout, args.out, args.data, args.cache_dir, progress=not args.quiet)
    except NdpeError as e:
        print("ndpe_eval: error: %s" % e, file=sys.stderr)
        return 2
    if s["same_data_as_training"]:
        print("ndpe_eval: warning: this is the model's own training data, not a held-out set", file=sys.stderr)
    o = s["overall"]
    print(
        "ndpe_eval: %s on %d pairs: pos RMSE %.3f m, yaw RMSE %.2f deg, MSE %.4g -> %s"
        % (s["model_id"], o["n"], o["pos_rmse_m"], o["yaw_rmse_deg"], o["mse_norm"], args.out)
    )
    return 0
