"""Rendered, auto-labelled frames for the keypoint estimator: images, dock keypoints, poses, conditions.

Each frame is one simulator render from a boat pose drawn around the dock,
with its label computed exactly as the logger would from ΔT + the dock model +
the camera's calibration, here from the renderer's own 3-D camera pose (so
wave roll and pitch are in the label):

* ``image``: the frame, resized to ``scale`` of 848 x 800 (``cv2.INTER_AREA``), uint8;
* ``keypoints``: (K, 2) pixel positions in that image of :meth:`DockModel.keypoints`;
* ``visible``: (K,) whether each is seen (in the image circle, on the sensor, not behind a block);
* ``pose``: ΔT = B_T_D, (x, y, yaw) [m, m, rad];
* ``lens``: (fx, fy, cx, cy, k1..k4, fov) of the full-resolution camera, per scene;
* ``condition``: one of :data:`CONDITIONS`, applied to the frame.

Scenes are seeded (``Scene.random(seed)``) and each scene gets its own lens,
drawn around the T265 factory calibration (``jitter_lens``), so a model meets a
different unit's lens on the boat. :func:`generate` writes one ``.npz`` per call;
``heldout_seeds`` and ``train_seeds`` never overlap (see ``docs/ndpe.md``).

Conditions (the "harder world"), applied per frame to the rendered image:
``clear``, ``low_sun`` (sun 2-9 deg up, glare), ``fog``, ``rain``, ``dark``
(under-exposed, gain noise), ``bright`` (over-exposed), ``occlusion`` (blobs
over part of the view: spray, a passing object), ``dark_dock`` (a dark dock on
brighter water), ``no_dock`` (the dock not drawn: the estimator must say "not
visible"), and ``away`` (the dock behind the camera).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Dict, List, Optional, Sequence

import cv2
import numpy as np

from usv_docking.dataset.keypoint_frames import CONDITIONS, fingerprint
from usv_docking.dock_model import DockModel, load_dock_model
from usv_docking.fisheye import T265_CALIBRATION, FisheyeCamera
from usv_docking.geometry import Pose2D
from usv_docking.sim.camera import CameraMount, base_transform
from usv_docking.sim.config import load_boat_config, load_world_config
from usv_docking.sim.render import Renderer
from usv_docking.sim.world import Scene

__all__ = ["CONDITIONS", "fingerprint", "FrameSpec", "jitter_lens", "render_scene", "generate", "TRAIN_SEED_BASE",
           "HELDOUT_SEED_BASE", "DEV_SEED_BASE", "scene_seeds"]

#: Probability of each condition in a generated set (the order of CONDITIONS; none is ``recorded``).
CONDITION_WEIGHTS = (0.34, 0.07, 0.07, 0.07, 0.06, 0.06, 0.07, 0.06, 0.10, 0.10, 0.0)

#: Scene seeds: training draws from 100000 up, the development (validation) set from
#: 200000 up, the held-out set from 900000 up; no range can reach another.
TRAIN_SEED_BASE = 100000
DEV_SEED_BASE = 200000
HELDOUT_SEED_BASE = 900000


def scene_seeds(split: str, n: int) -> List[int]:
    """The first ``n`` scene seeds of a split (``train``, ``dev``, ``heldout``)."""
    base = {"train": TRAIN_SEED_BASE, "dev": DEV_SEED_BASE, "heldout": HELDOUT_SEED_BASE}[split]
    if n > 99999:
        raise ValueError("at most 99999 scenes per split")
    return [base + i for i in range(int(n))]


def jitter_lens(rng: np.random.Generator, spread: float = 1.0) -> FisheyeCamera:
    """A T265-like lens: the factory calibration with unit-to-unit spread (``spread`` 0 = the factory one)."""
    c = T265_CALIBRATION
    s = float(spread)
    k = np.array(c["distortion"]) * (1.0 + s * rng.normal(0.0, 0.08, 4))
    for _ in range(20):
        try:
            return FisheyeCamera(c["width"], c["height"], c["fx"] * (1 + s * rng.normal(0, 0.02)),
                                 c["fy"] * (1 + s * rng.normal(0, 0.02)), c["cx"] + s * rng.normal(0, 4.0),
                                 c["cy"] + s * rng.normal(0, 4.0), tuple(k),
                                 fov=math.radians(c["fov_deg"] + s * rng.uniform(-4.0, 4.0)))
        except ValueError:  # a draw that is not monotonic: draw again
            k = np.array(c["distortion"]) * (1.0 + s * rng.normal(0.0, 0.08, 4))
    return FisheyeCamera.t265()


@dataclasses.dataclass(frozen=True)
class FrameSpec:
    """Where frames are taken from: distance to the dock origin [m], bearing off the dock's axis, aim."""

    min_distance: float = 0.3
    max_distance: float = 12.0
    near_weight: float = 1.6   # distance = lo + (hi - lo) * u**near_weight: more frames near the dock
    max_bearing: float = math.radians(80.0)   # boat position within +- this of the opening's axis
    max_aim: float = math.radians(70.0)       # heading within +- this of pointing at the dock
    roll_pitch: float = math.radians(3.0)     # wave roll and pitch, uniform +- this
    heave: float = 0.02                       # [m]


def _sample_pose(rng: np.random.Generator, spec: FrameSpec, away: bool) -> Pose2D:
    """B_T_D sampled as the boat's pose in D, inverted."""
    u = rng.uniform()
    d = spec.min_distance + (spec.max_distance - spec.min_distance) * u ** spec.near_weight
    b = rng.uniform(-spec.max_bearing, spec.max_bearing)
    # The boat at distance d from D's origin on the open side (-x), bearing b off the axis.
    bx, by = -d * math.cos(b), d * math.sin(b)
    to_dock = math.atan2(-by, -bx)
    if d < 1.0:  # in or at the mouth: mostly facing in
        yaw = to_dock * (d / 1.0) + rng.normal(0.0, 0.25)
    else:
        yaw = to_dock + rng.uniform(-spec.max_aim, spec.max_aim)
    if away:
        yaw = to_dock + math.pi + rng.uniform(-0.6, 0.6)
    dock_T_base = Pose2D.make(bx, by, yaw)
    return dock_T_base.inverse()


def _apply_condition(img: np.ndarray, cond: str, rng: np.random.Generator, circle: np.ndarray,
                     scale: float) -> np.ndarray:
    """The condition's look on the (resized) frame; sizes in full-resolution pixels times ``scale``."""
    H, W = img.shape
    f = img.astype(np.float32)
    s = float(scale)
    if cond == "fog":
        a = rng.uniform(0.35, 0.75)
        field = cv2.resize(rng.uniform(0.6, 1.0, (6, 6)).astype(np.float32), (W, H), interpolation=cv2.INTER_CUBIC)
        f = f * (1 - a * field) + rng.uniform(170, 235) * a * field
    elif cond == "rain":
        layer = np.zeros((H, W), np.float32)
        n = int(rng.integers(150, 500) * s * s * 2)
        ang = rng.uniform(-0.4, 0.4)
        ln = rng.uniform(8, 30) * s
        xs, ys = rng.uniform(0, W, n), rng.uniform(0, H, n)
        for x, y in zip(xs, ys):
            cv2.line(layer, (int(x), int(y)), (int(x + ln * math.sin(ang)), int(y + ln * math.cos(ang))), 1.0, 1)
        layer = cv2.GaussianBlur(layer, (3, 3), 0)
        f = f * (1 - 0.5 * layer) + 220.0 * 0.5 * layer
        f = cv2.GaussianBlur(f, (0, 0), rng.uniform(0.5, 1.2) * max(s, 0.5))
    elif cond == "dark":
        f = f * rng.uniform(0.25, 0.5) + rng.normal(0, rng.uniform(3, 8), (H, W))
    elif cond == "bright":
        f = f * rng.uniform(1.4, 2.0) + rng.uniform(0, 30)
    elif cond == "low_sun":
        cx, cy = rng.uniform(0.1 * W, 0.9 * W), rng.uniform(0.2 * H, 0.55 * H)
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
        r2 = ((xx - cx) ** 2 + (yy - cy) ** 2) / ((rng.uniform(40, 160) * s) ** 2)
        glare = np.exp(-r2) * rng.uniform(120, 255) + np.exp(-r2 / 12.0) * rng.uniform(20, 70)
        # a glitter path below the sun
        band = np.exp(-((xx - cx) ** 2) / ((rng.uniform(15, 60) * s) ** 2)) * (yy > cy) * rng.uniform(0, 90)
        f = f + glare + band * rng.uniform(0.5, 1.0, (H, W)).astype(np.float32)
    elif cond == "occlusion":
        mask = np.zeros((H, W), np.uint8)
        for _ in range(int(rng.integers(1, 4))):
            c = (int(rng.uniform(0, W)), int(rng.uniform(0, H)))
            ax = (int(rng.uniform(20, 160) * s), int(rng.uniform(20, 120) * s))
            cv2.ellipse(mask, c, ax, rng.uniform(0, 180), 0, 360, 255, -1)
        val = rng.uniform(10, 240)
        f = np.where(mask > 0, val + rng.normal(0, 6, (H, W)), f)
    return np.clip(f * circle + 0.5, 0, 255).astype(np.uint8)


def render_scene(seed: int, n_frames: int, scale: float = 0.5, spec: FrameSpec = FrameSpec(),
                 dock: Optional[DockModel] = None, lens_spread: float = 1.0,
                 conditions: Sequence[str] = CONDITIONS, weights: Sequence[float] = CONDITION_WEIGHTS
                 ) -> Dict[str, np.ndarray]:
    """``n_frames`` labelled frames of scene ``seed`` (arrays stacked along axis 0)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xD0C4]))
    boat, world = load_boat_config(), load_world_config()
    dock = dock if dock is not None else load_dock_model()
    lens = jitter_lens(rng, lens_spread)
    mount = CameraMount.from_params(boat.camera)
    w = np.asarray(weights, dtype=float)
    conds = [conditions[i] for i in rng.choice(len(conditions), n_frames, p=w / w.sum())]
    dark_dock = "dark_dock" in conds
    scene = Scene.random(int(seed), world, dock_pose=Pose2D(0.0, 0.0, 0.0), dock=dock)
    if rng.uniform() < 0.3:  # low-sun scenes: glare on the water
        scene = dataclasses.replace(scene, sun_elevation=float(rng.uniform(0.03, 0.16)))
    renderer = Renderer(scene, lens, mount, world.render)
    dark_renderer = None
    if dark_dock:
        dark_renderer = Renderer(dataclasses.replace(scene, dock_gray=float(rng.uniform(20, 70)),
                                                     water_gray=float(rng.uniform(90, 140))), lens, mount, world.render)
    small = lens.scaled(scale)
    circle = np.clip((small.theta_max - small.theta(small.ray_lut(1).reshape(-1, 3))) * small.fx + 0.5, 0.0, 1.0)
    circle = circle.reshape(small.height, small.width).astype(np.float32)
    kp_d = dock.keypoints()
    out: Dict[str, List] = {k: [] for k in ("image", "keypoints", "visible", "pose", "condition")}
    for i in range(n_frames):
        cond = conds[i]
        rel = _sample_pose(rng, spec, away=(cond == "away"))   # B_T_D
        base_in_dock = rel.inverse()
        roll, pitch = rng.uniform(-spec.roll_pitch, spec.roll_pitch, 2)
        heave = rng.uniform(-spec.heave, spec.heave)
        world_T_base = base_transform(base_in_dock, roll, pitch, heave)   # W = D here
        t = float(rng.uniform(0, 1000))
        r = dark_renderer if cond == "dark_dock" else renderer
        img = r.render_transform(world_T_base, t, draw_dock=(cond != "no_dock"))
        T = mount.world_T_optical(world_T_base)   # D_T_O
        opt_T_dock = T.inverse()
        p_opt = kp_d @ opt_T_dock.R.T + opt_T_dock.t
        vis = dock.keypoint_visibility(lens, opt_T_dock, p_opt)
        if cond == "no_dock":
            vis[:] = False
        px = small.project(p_opt)
        px = np.where(np.isfinite(px), px, -1.0)
        small_img = cv2.resize(img, (small.width, small.height), interpolation=cv2.INTER_AREA)
        if cond not in ("clear", "dark_dock", "no_dock", "away"):
            small_img = _apply_condition(small_img, cond, rng, circle, scale)
        out["image"].append(small_img)
        out["keypoints"].append(px.astype(np.float32))
        out["visible"].append(vis)
        out["pose"].append(np.array(rel, dtype=np.float64))
        out["condition"].append(CONDITIONS.index(cond))
    res = {k: np.stack(v) if k != "condition" else np.array(v, np.int8) for k, v in out.items()}
    lens_row = np.array([lens.fx, lens.fy, lens.cx, lens.cy, *lens.distortion, 2 * lens.theta_max])
    res["lens"] = np.tile(lens_row, (n_frames, 1))
    res["scene"] = np.full(n_frames, int(seed), np.int64)
    return res


def _concat(parts: List[Dict[str, np.ndarray]]) -> Dict[str, np.ndarray]:
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _worker(args):
    seed, n, scale, spread = args
    return render_scene(seed, n, scale, lens_spread=spread)


def generate(path: str, seeds: Sequence[int], frames_per_scene: int, scale: float = 0.5, workers: int = 1,
             lens_spread: float = 1.0, progress: bool = True) -> Dict[str, np.ndarray]:
    """Render every scene in ``seeds`` and write one compressed ``.npz`` at ``path``."""
    from tqdm import tqdm  # heavy optional import, only for the CLI's progress bar

    jobs = [(int(s), int(frames_per_scene), float(scale), float(lens_spread)) for s in seeds]
    parts = []
    if workers > 1:
        import multiprocessing as mp

        with mp.get_context("fork").Pool(workers) as pool:
            for p in tqdm(pool.imap(_worker, jobs), total=len(jobs), disable=not progress, mininterval=2.0,
                          desc="scenes"):
                parts.append(p)
    else:
        for j in tqdm(jobs, disable=not progress, mininterval=2.0, desc="scenes"):
            parts.append(_worker(j))
    data = _concat(parts)
    data["frames_per_scene"] = np.array(int(frames_per_scene))
    data["scale"] = np.array(float(scale))
    np.savez(path, **data)
    return data


#: The named frame sets: (seed split, scenes, frames per scene, image scale). ``heldout`` is the
#: fixed held-out set of ``make bench-ndpe``; nothing is ever trained or tuned on it. Training
#: frames are stored at the network's input size; dev and held-out at the camera's full 848 x 800,
#: so they are scored through exactly what the node runs.
SETS = {
    "train": ("train", 240, 60, 0.5),
    "dev": ("dev", 72, 40, 1.0),
    "heldout": ("heldout", 56, 50, 1.0),
}


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``ndpe_keypoint_data NAME OUT.npz``: render a named frame set (train, dev, heldout)."""
    import argparse

    ap = argparse.ArgumentParser(prog="ndpe_keypoint_data", description=__doc__.splitlines()[0])
    ap.add_argument("name", choices=sorted(SETS), help="which set (its seeds are fixed; see docs/ndpe.md)")
    ap.add_argument("out", help="output .npz")
    ap.add_argument("--scenes", type=int, help="number of scenes (default: the set's)")
    ap.add_argument("--first-scene", type=int, default=0, help="start at this scene of the set (for chunks)")
    ap.add_argument("--frames-per-scene", type=int, help="default: the set's")
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args(argv)
    split, n, fps, scale = SETS[a.name]
    n = a.scenes or n
    seeds = scene_seeds(split, a.first_scene + n)[a.first_scene:]
    data = generate(a.out, seeds, a.frames_per_scene or fps, scale=scale, workers=a.workers)
    print("ndpe_keypoint_data: %s: %d frames from %d scenes (seeds %d-%d), fingerprint %s -> %s"
          % (a.name, len(data["image"]), len(seeds), seeds[0], seeds[-1], fingerprint(data), a.out))
    return 0
