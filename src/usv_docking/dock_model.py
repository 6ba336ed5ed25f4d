"""The dock as a model: blocks on a grid, its docking area, and the keypoints an estimator finds.

``config/dock.yaml`` holds the values (:func:`load_dock_model`); everything that
needs the dock's shape reads this one model: the simulator draws and collides
with it, the keypoint labeller projects its corners into the fisheye image, the
keypoint estimator fits the dock's pose to them.

Dock frame D (DESIGN.md): the pose ``base_link`` has when the boat sits docked.
x points INTO the dock, y left, z up, origin at the water line in the centre of
the docking area. The grid's row ``i`` runs along +x of D (row 0 is the open
side), column ``j`` from +y (j = 0) to -y; ``#`` is a block, ``.`` open water.
For the paper's U (5 x 5 cells of 0.5 m, 16 blocks):

* the docking area spans x in [-0.75, 0.75], y in [-0.75, 0.75], open at x = -0.75;
* the back wall is two blocks deep: x in [0.75, 1.75], y in [-1.25, 1.25];
* the two arms are one block wide: y in [0.75, 1.25] and [-1.25, -0.75].

**Keypoints** are the corners of the blocks' outline (the union of the cells,
seen from above), each at the top (z = freeboard) and at the water line
(z = 0): 8 outline corners, 16 keypoints for the U. They are found from the
grid, so another dock gets its own. :meth:`DockModel.keypoint_visibility` says
which of them a camera sees: in front of the lens, inside its image circle and
on the sensor, and not hidden behind a block.

Pure numpy and PyYAML: no rospy, no cv2, nothing from the simulator.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from typing import List, Optional, Sequence, Tuple

import numpy as np
import yaml

from usv_docking.errors import ConfigurationError

__all__ = ["DockModel", "DockModelError", "PAPER_GRID", "load_dock_model", "default_dock_path"]

#: The paper's dock: 16 blocks in a U around a 3 x 3 docking area, open at row 0.
PAPER_GRID = ("#...#", "#...#", "#...#", "#####", "#####")


class DockModelError(ConfigurationError):
    """A dock model file that cannot be used (missing key, bad grid, bad value)."""


def default_dock_path() -> str:
    """``config/dock.yaml`` of this package (source checkout or catkin install)."""
    here = os.path.dirname(os.path.abspath(__file__))
    for up in ("../..", "../../.."):
        p = os.path.normpath(os.path.join(here, up, "config", "dock.yaml"))
        if os.path.exists(p):
            return p
    return os.path.normpath(os.path.join(here, "../..", "config", "dock.yaml"))


@dataclasses.dataclass(frozen=True)
class DockModel:
    """Geometry of the dock in its own frame D (see the module docstring).

    :param block_size: edge of one cubic block [m].
    :param freeboard: height of the blocks' tops above the water line [m].
    :param grid: rows of ``#`` (block) and ``.`` (open), row 0 at the open side (default: the paper's U).
    :param frame: tf name of D.
    """

    block_size: float
    freeboard: float
    grid: Tuple[str, ...] = PAPER_GRID
    frame: str = "dock"

    def __post_init__(self):
        if not (0.0 < float(self.block_size) < 10.0) or not (0.0 < float(self.freeboard) < 10.0):
            raise DockModelError("block_size and freeboard must be in (0, 10) m, got %r, %r"
                                 % (self.block_size, self.freeboard))
        rows = tuple(str(r) for r in self.grid)
        if not rows or len({len(r) for r in rows}) != 1 or any(set(r) - {"#", "."} for r in rows):
            raise DockModelError("grid must be equal-length rows of '#' and '.', got %r" % (self.grid,))
        if "#" not in "".join(rows) or "." not in "".join(rows):
            raise DockModelError("grid needs blocks ('#') and a docking area ('.')")
        object.__setattr__(self, "grid", rows)

    # ------------------------------------------------------------------ cells

    def occupancy(self) -> np.ndarray:
        """(rows, cols) bool grid, [i, j] with i along +x (0 = opening) and j from +y to -y."""
        return np.array([[c == "#" for c in row] for row in self.grid])

    def _cells(self) -> List[Tuple[int, int]]:
        return [(i, j) for i, row in enumerate(self.grid) for j, c in enumerate(row) if c == "#"]

    def _origin(self) -> Tuple[float, float]:
        """(i, j) cell coordinates of D's origin: the centre of the open cells' bounding box."""
        free = ~self.occupancy()
        ii, jj = np.nonzero(free)
        return (ii.min() + ii.max()) / 2.0, (jj.min() + jj.max()) / 2.0

    def _cell_centre(self, i: float, j: float) -> Tuple[float, float]:
        i0, j0 = self._origin()
        s = self.block_size
        return (i - i0) * s, (j0 - j) * s

    def block_centres(self) -> np.ndarray:
        """Centres (N, 2) [m] of the blocks in D (x, y), at the water line."""
        return np.array([self._cell_centre(i, j) for i, j in self._cells()])

    def footprint(self) -> Tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) [m] of the whole dock in D."""
        c = self.block_centres()
        h = self.block_size / 2.0
        return float(c[:, 0].min() - h), float(c[:, 0].max() + h), float(c[:, 1].min() - h), float(c[:, 1].max() + h)

    def docking_area(self) -> Tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) [m] of the free docking area in D."""
        free = ~self.occupancy()
        ii, jj = np.nonzero(free)
        h = self.block_size / 2.0
        x0, y0 = self._cell_centre(ii.min(), jj.max())
        x1, y1 = self._cell_centre(ii.max(), jj.min())
        return float(x0 - h), float(x1 + h), float(y0 - h), float(y1 + h)

    def contact_rectangles(self) -> List[Tuple[float, float, float, float]]:
        """The blocks merged into axis-aligned rectangles (x_min, x_max, y_min, y_max) in D.

        Same union as the squares, but without internal edges between
        neighbouring blocks, on which a hull sliding along a wall would catch.
        Greedy: extend each free cell along +x, then across columns.
        """
        occ = self.occupancy()
        used = np.zeros_like(occ)
        rects = []
        s = self.block_size
        n_i, n_j = occ.shape
        for j in range(n_j):
            for i in range(n_i):
                if not occ[i, j] or used[i, j]:
                    continue
                i1 = i
                while i1 + 1 < n_i and occ[i1 + 1, j] and not used[i1 + 1, j]:
                    i1 += 1
                j1 = j
                while j1 + 1 < n_j and all(occ[k, j1 + 1] and not used[k, j1 + 1] for k in range(i, i1 + 1)):
                    j1 += 1
                used[i:i1 + 1, j:j1 + 1] = True
                x0, y0 = self._cell_centre(i, j)
                x1, y1 = self._cell_centre(i1, j1)
                rects.append((min(x0, x1) - s / 2, max(x0, x1) + s / 2, min(y0, y1) - s / 2, max(y0, y1) + s / 2))
        return rects

    def exposed_faces(self) -> List[Tuple[int, str]]:
        """(block index, side) of every block face not shared with a neighbour.

        Sides: ``"+x"``, ``"-x"``, ``"+y"``, ``"-y"``, ``"top"``. Shared faces can
        never be seen, so the renderer skips them.
        """
        occ = self.occupancy()
        n_i, n_j = occ.shape
        faces = []
        for b, (i, j) in enumerate(self._cells()):
            # +x of D is +i, +y of D is -j.
            for side, (di, dj) in (("+x", (1, 0)), ("-x", (-1, 0)), ("+y", (0, -1)), ("-y", (0, 1))):
                ni, nj = i + di, j + dj
                if not (0 <= ni < n_i and 0 <= nj < n_j and occ[ni, nj]):
                    faces.append((b, side))
            faces.append((b, "top"))
        return faces

    # -------------------------------------------------------------- keypoints

    def outline_corners(self) -> np.ndarray:
        """Corners (M, 2) [m] in D of the blocks' outline seen from above, in grid order."""
        occ = np.pad(self.occupancy(), 1)
        out = []
        # Grid vertex (a, b) sits between cells (a-1..a, b-1..b) of the padded grid.
        for a in range(1, occ.shape[0]):
            for b in range(1, occ.shape[1]):
                q = occ[a - 1:a + 1, b - 1:b + 1]
                n = int(q.sum())
                diagonal = n == 2 and q[0, 0] == q[1, 1]
                if n in (1, 3) or diagonal:
                    x, y = self._cell_centre(a - 1.5, b - 1.5)
                    out.append((x, y))
        return np.array(out)

    def keypoints(self) -> np.ndarray:
        """Keypoints (K, 3) [m] in D: every outline corner at the top, then every one at the water line."""
        c = self.outline_corners()
        top = np.column_stack([c, np.full(len(c), self.freeboard)])
        water = np.column_stack([c, np.zeros(len(c))])
        return np.concatenate([top, water])

    def keypoint_names(self) -> List[str]:
        """One name per keypoint: ``c<i>_top`` / ``c<i>_water``."""
        n = len(self.outline_corners())
        return ["c%d_top" % i for i in range(n)] + ["c%d_water" % i for i in range(n)]

    def boxes(self, shrink: float = 0.0) -> np.ndarray:
        """The blocks above the water as boxes (B, 2, 3) [[min xyz], [max xyz]] in D, ``shrink`` [m] inside."""
        r = np.array(self.contact_rectangles())
        lo = np.column_stack([r[:, 0] + shrink, r[:, 2] + shrink, np.full(len(r), shrink)])
        hi = np.column_stack([r[:, 1] - shrink, r[:, 3] - shrink, np.full(len(r), self.freeboard - shrink)])
        return np.stack([lo, hi], axis=1)

    def keypoint_visibility(self, camera, optical_T_dock, points: Optional[np.ndarray] = None) -> np.ndarray:
        """Which keypoints (K,) the camera sees: in view (:meth:`FisheyeCamera.in_view`) and not behind a block.

        :param camera: a :class:`usv_docking.fisheye.FisheyeCamera`.
        :param optical_T_dock: the dock in the camera's optical frame (``R`` (3, 3), ``t`` (3,)).
        :param points: the keypoints in the optical frame, if already computed.
        """
        R, t = np.asarray(optical_T_dock.R, dtype=float), np.asarray(optical_T_dock.t, dtype=float)
        kp = self.keypoints()
        p_opt = kp @ R.T + t if points is None else np.asarray(points, dtype=float)
        seen = camera.in_view(p_opt)
        # Occlusion: the segment camera -> keypoint, in D, against every block box (slab test).
        cam_d = -R.T @ t  # the camera's centre in D
        d = kp - cam_d
        boxes = self.boxes(shrink=2e-3)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d[:, None, :]
            t0 = (boxes[None, :, 0, :] - cam_d) * inv
            t1 = (boxes[None, :, 1, :] - cam_d) * inv
        tmin = np.nan_to_num(np.minimum(t0, t1), nan=-np.inf)
        tmax = np.nan_to_num(np.maximum(t0, t1), nan=np.inf)
        near = tmin.max(axis=2)
        far = tmax.min(axis=2)
        hit = (near <= far) & (far > 0.0) & (near < 1.0 - 1e-6)
        return seen & ~hit.any(axis=1)


def dock_model_from_dict(d, source: str = "dock.yaml") -> DockModel:
    """Validate a parsed dock.yaml (unknown keys are refused)."""
    if not isinstance(d, dict):
        raise DockModelError("%s: expected a mapping, got %s" % (source, type(d).__name__))
    keys = {"frame", "block_size", "freeboard", "grid"}
    unknown = set(d) - keys
    missing = {"block_size", "freeboard", "grid"} - set(d)
    if unknown or missing:
        raise DockModelError("%s: %s" % (source, "; ".join(
            (["unknown key(s) %s" % ", ".join(sorted(unknown))] if unknown else [])
            + (["missing key(s) %s" % ", ".join(sorted(missing))] if missing else []))))
    grid: Sequence[str] = d["grid"]
    if not isinstance(grid, (list, tuple)):
        raise DockModelError("%s: grid must be a list of rows" % source)
    try:
        return DockModel(float(d["block_size"]), float(d["freeboard"]), tuple(grid), str(d.get("frame", "dock")))
    except (TypeError, ValueError) as e:
        raise DockModelError("%s: %s" % (source, e)) from e


@functools.lru_cache(maxsize=8)
def load_dock_model(path: Optional[str] = None) -> DockModel:
    """Load and validate ``config/dock.yaml`` (the shipped one when ``path`` is None)."""
    path = path or default_dock_path()
    try:
        with open(path, "rb") as f:
            d = yaml.safe_load(f.read().decode("utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as e:
        raise DockModelError("cannot read dock model %s: %s" % (path, e)) from e
    return dock_model_from_dict(d, path)
