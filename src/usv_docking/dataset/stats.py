"""Dataset statistics: pairs per scene, distance and speed distributions, as text and as box plots.

The paper's dataset figure shows box plots of the distance to the dock and
the boat's speed; its dataset has about 2 K pairs, distance 3.29 +- 2.01 m,
speed 0.24 +- 0.16 m/s. ``dataset_stats`` prints the same numbers for a
dataset folder (std is the population std, numpy's default ``ddof=0``) and
``--plot`` draws the figure (matplotlib, Agg backend, no display needed).

The numbers need only numpy; matplotlib is imported by :func:`plot_stats` alone.
"""

from __future__ import annotations

import argparse
import sys
from typing import Dict, List, NamedTuple, Optional, Sequence

import numpy as np

from usv_docking.dataset.store import DatasetError, LoadedDataset, load_dataset

__all__ = [
    "PAPER_PAIRS",
    "PAPER_DISTANCE",
    "PAPER_SPEED",
    "Distribution",
    "SceneStats",
    "DatasetStats",
    "describe",
    "compute_stats",
    "format_stats",
    "plot_stats",
    "stats_dict",
    "main",
]

#: The paper's dataset, for comparison: pairs, distance mean/std [m], speed mean/std [m/s].
PAPER_PAIRS = 2000
PAPER_DISTANCE = (3.29, 2.01)
PAPER_SPEED = (0.24, 0.16)


class Distribution(NamedTuple):
    """Summary of one sample: count, mean +- std (ddof=0), min, quartiles, max (units of the data)."""

    n: int
    mean: float
    std: float
    min: float
    q1: float
    median: float
    q3: float
    max: float

    def format(self, unit: str) -> str:
        """One line: ``mean +- std unit (min / q1 / median / q3 / max)``."""
        if self.n == 0:
            return "no data"
        return "%.3f +- %.3f %s  (min %.3f, q1 %.3f, median %.3f, q3 %.3f, max %.3f; n=%d)" % (
            self.mean,
            self.std,
            unit,
            self.min,
            self.q1,
            self.median,
            self.q3,
            self.max,
            self.n,
        )


def describe(values: Sequence[float]) -> Distribution:
    """The :class:`Distribution` of ``values`` (NaN everywhere when empty)."""
    a = np.asarray(values, dtype=np.float64).reshape(-1)
    if a.size == 0:
        nan = float("nan")
        return Distribution(0, nan, nan, nan, nan, nan, nan, nan)
    q1, med, q3 = np.percentile(a, [25.0, 50.0, 75.0])
    return Distribution(
        int(a.size), float(a.mean()), float(a.std()), float(a.min()), float(q1), float(med), float(q3), float(a.max())
    )


class SceneStats(NamedTuple):
    """Per-scene numbers."""

    name: str
    path: str
    pairs: int
    issues: int
    augmentation: str  #: "" for an original scene
    distance: Distribution
    speed: Distribution
    #: raw samples, kept for the box plots
    distances: np.ndarray
    speeds: np.ndarray


class DatasetStats(NamedTuple):
    """Numbers of a whole dataset."""

    scenes: List[SceneStats]
    pairs: int
    issues: int
    distance: Distribution
    speed: Distribution
    augmented_pairs: int


def compute_stats(dataset: LoadedDataset) -> DatasetStats:
    """Counts and distance / speed distributions of a loaded dataset (valid rows only)."""
    scenes: List[SceneStats] = []
    for s in dataset.scenes:
        d = s.column("distance").astype(np.float64) if len(s) else np.zeros(0)
        v = s.column("speed").astype(np.float64) if len(s) else np.zeros(0)
        aug = ""
        if s.meta is not None:
            info = s.meta.extra.get("augmentation")
            if isinstance(info, dict):
                aug = str(info.get("family", "augmented"))
        scenes.append(SceneStats(s.name, s.path, len(s), len(s.issues), aug, describe(d), describe(v), d, v))
    all_d = np.concatenate([s.distances for s in scenes]) if scenes else np.zeros(0)
    all_v = np.concatenate([s.speeds for s in scenes]) if scenes else np.zeros(0)
    return DatasetStats(
        scenes=scenes,
        pairs=int(all_d.size),
        issues=len(dataset.issues),
        distance=describe(all_d),
        speed=describe(all_v),
        augmented_pairs=sum(s.pairs for s in scenes if s.augmentation),
    )


def format_stats(stats: DatasetStats, paper: bool = True) -> str:
    """The statistics as a plain-text report (what ``dataset_stats`` prints)."""
    lines: List[str] = []
    width = max([len(s.name) for s in stats.scenes] + [5])
    lines.append(
        "%-*s  %7s  %6s  %-22s  %-18s  %s"
        % (width, "scene", "pairs", "issues", "distance [m]", "speed [m/s]", "augmentation")
    )
    for s in stats.scenes:
        dist = "%.2f +- %.2f" % (s.distance.mean, s.distance.std) if s.pairs else "-"
        spd = "%.2f +- %.2f" % (s.speed.mean, s.speed.std) if s.pairs else "-"
        lines.append(
            "%-*s  %7d  %6d  %-22s  %-18s  %s" % (width, s.name, s.pairs, s.issues, dist, spd, s.augmentation or "-")
        )
    lines.append("")
    lines.append(
        "scenes:   %d (%d pairs, of which %d augmented; %d issues)"
        % (len(stats.scenes), stats.pairs, stats.augmented_pairs, stats.issues)
    )
    lines.append("distance: " + stats.distance.format("m"))
    lines.append("speed:    " + stats.speed.format("m/s"))
    if paper:
        lines.append(
            "paper:    ~%d pairs, distance %.2f +- %.2f m, speed %.2f +- %.2f m/s"
            % (PAPER_PAIRS, PAPER_DISTANCE[0], PAPER_DISTANCE[1], PAPER_SPEED[0], PAPER_SPEED[1])
        )
    return "\n".join(lines) + "\n"


def plot_stats(stats: DatasetStats, path: str, per_scene: bool = True, title: Optional[str] = None) -> str:
    """Box plots of distance [m] and speed [m/s] (all pairs, and per scene) into a PNG; returns ``path``."""
    import matplotlib

    matplotlib.use("Agg")  # no display on the boat or in CI
    import matplotlib.pyplot as plt

    originals = [s for s in stats.scenes if s.pairs and not s.augmentation]
    shown = originals if per_scene and len(originals) <= 30 else []
    fig, axes = plt.subplots(1, 2, figsize=(max(6.0, 2.0 + 0.45 * (len(shown) + 1)) * 2, 4.5))
    panels = ((axes[0], "distances", "distance to the dock [m]"), (axes[1], "speeds", "speed [m/s]"))
    for ax, field, ylabel in panels:
        data: List[np.ndarray] = [np.concatenate([getattr(s, field) for s in stats.scenes if s.pairs] or [np.zeros(0)])]
        labels = ["all"]
        for s in shown:
            data.append(getattr(s, field))
            labels.append(s.name)
        data = [d if d.size else np.array([np.nan]) for d in data]
        ax.boxplot(data, showmeans=True)
        ax.set_xticks(range(1, len(labels) + 1))
        ax.set_xticklabels(labels, rotation=45 if len(labels) > 4 else 0, ha="right" if len(labels) > 4 else "center")
        ax.set_ylabel(ylabel)
        ax.grid(True, axis="y", alpha=0.3)
    fig.suptitle(title or "%d pairs in %d scenes" % (stats.pairs, len(stats.scenes)))
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def stats_dict(stats: DatasetStats) -> Dict[str, object]:
    """The numbers as a plain mapping (for JSON/YAML)."""
    return {
        "pairs": stats.pairs,
        "augmented_pairs": stats.augmented_pairs,
        "issues": stats.issues,
        "distance": stats.distance._asdict(),
        "speed": stats.speed._asdict(),
        "scenes": {
            s.name: {"pairs": s.pairs, "issues": s.issues, "distance": s.distance._asdict(), "speed": s.speed._asdict()}
            for s in stats.scenes
        },
    }


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``dataset_stats``: print counts and distributions of dataset folder(s); ``--plot`` writes the box plots."""
    parser = argparse.ArgumentParser(
        prog="dataset_stats", description="Counts and distance / speed distributions of docking datasets."
    )
    parser.add_argument("paths", nargs="+", help="dataset folders (of scene folders) or scene folders")
    parser.add_argument("--plot", metavar="PNG", help="write box plots of distance and speed to this PNG")
    parser.add_argument("--no-images", action="store_true", help="do not check that image files exist (faster)")
    parser.add_argument("--yaml", action="store_true", help="print the numbers as YAML instead of text")
    args = parser.parse_args(argv)
    try:
        loaded = load_dataset(args.paths, check_images=not args.no_images)
    except DatasetError as e:
        print("error: %s" % e, file=sys.stderr)
        return 2
    for issue in loaded.issues:
        print("issue: %s" % issue, file=sys.stderr)
    stats = compute_stats(loaded)
    if args.yaml:
        import yaml

        sys.stdout.write(yaml.safe_dump(stats_dict(stats), sort_keys=False))
    else:
        sys.stdout.write(format_stats(stats))
    if args.plot:
        plot_stats(stats, args.plot)
        print("plot: %s" % args.plot)
    return 0 if stats.pairs else 1
