"""``sim_gallery``: render a labelled grid of fisheye views of one scene from chosen poses.

Like the paper's figure of six sample images: each tile is what the bow
camera sees with the dock at relative pose ``dT = B_T_D`` (x forward [m],
y left [m], yaw [deg]), the label the data logger would record for it.

Example::

    sim_gallery --seed 7 --output gallery.png
    sim_gallery --poses "1.2,0,0; 4,1,20; 8,-2,-40" --cols 3 --scale 0.5
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from typing import List, Optional, Sequence

import cv2
import numpy as np
from tqdm import tqdm

from usv_docking.geometry import Pose2D
from usv_docking.sim.camera import CameraMount, FisheyeCamera
from usv_docking.sim.config import SimConfigError, load_boat_config, load_world_config
from usv_docking.sim.dynamics import WaveMotion
from usv_docking.sim.render import Renderer
from usv_docking.sim.world import Scene

__all__ = ["DEFAULT_POSES", "parse_poses", "boat_pose_for", "render_gallery", "main"]

#: Six views in the spirit of the paper's sample figure: dT = (x [m], y [m], yaw [deg]).
DEFAULT_POSES = "1.0,0,0; 2.5,0,0; 4,1,25; 6,-2,-30; 9,0,10; 3,2.5,70"

_LABEL_H = 28  # [px] label strip above each tile


def parse_poses(text: str) -> List[Pose2D]:
    """Parse ``"x,y,yaw_deg; x,y,yaw_deg; ..."`` into relative poses dT (yaw in rad)."""
    poses = []
    for i, item in enumerate(p for p in text.split(";") if p.strip()):
        try:
            x, y, yaw = (float(v) for v in item.split(","))
        except ValueError as e:
            raise ValueError("pose %d %r: expected x,y,yaw_deg" % (i + 1, item.strip())) from e
        poses.append(Pose2D.make(x, y, math.radians(yaw)))
    if not poses:
        raise ValueError("no poses given")
    return poses


def boat_pose_for(dock_pose: Pose2D, relative: Pose2D) -> Pose2D:
    """base_link pose ``W_T_B`` for which the dock appears at ``relative`` = ``B_T_D``."""
    return dock_pose.compose(relative.inverse())


def _label(rel: Pose2D) -> str:
    return "dT x=%.1f m  y=%.1f m  yaw=%.0f deg" % (rel.x, rel.y, math.degrees(rel.yaw))


def render_gallery(scene: Scene, renderer: Renderer, poses: Sequence[Pose2D], cols: int = 3, scale: float = 0.5,
                   t: float = 0.0, waves: Optional[WaveMotion] = None, progress: bool = True) -> np.ndarray:
    """The gallery image (uint8, mono): one labelled tile per relative pose, ``cols`` per row."""
    if cols < 1 or not 0.05 <= scale <= 1.0:
        raise ValueError("need cols >= 1 and 0.05 <= scale <= 1")
    cam = renderer.camera
    tw, th = int(round(cam.width * scale)), int(round(cam.height * scale))
    rows = int(math.ceil(len(poses) / cols))
    grid = np.full((rows * (th + _LABEL_H), cols * tw), 255, np.uint8)
    for k, rel in enumerate(tqdm(poses, desc="rendering", unit="view", disable=not progress)):
        roll, pitch, heave = waves.attitude(t) if waves is not None else (0.0, 0.0, 0.0)
        img = renderer.render(boat_pose_for(scene.dock_pose, rel), t, roll, pitch, heave)
        tile = cv2.resize(img, (tw, th), interpolation=cv2.INTER_AREA)
        r, c = divmod(k, cols)
        y0, x0 = r * (th + _LABEL_H), c * tw
        grid[y0 + _LABEL_H:y0 + _LABEL_H + th, x0:x0 + tw] = tile
        text = "%d: %s" % (k + 1, _label(rel))
        font_scale = 0.5
        # Shrink the label until it fits its tile, so it never runs into the next one.
        while font_scale > 0.2 and cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, font_scale, 1)[0][0] > tw - 8:
            font_scale -= 0.05
        cv2.putText(grid, text, (x0 + 4, y0 + _LABEL_H - 9), cv2.FONT_HERSHEY_SIMPLEX, font_scale, 0, 1, cv2.LINE_AA)
    return grid


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sim_gallery",
        description="Render a labelled PNG grid of simulated T265 fisheye views of one seeded scene, "
                    "each from a relative dock pose dT = B_T_D (the data logger's label).")
    p.add_argument("--seed", type=int, default=0, help="scene seed (look, shoreline, dock yaw) [default: 0]")
    p.add_argument("--poses", default=DEFAULT_POSES,
                   help='relative poses "x,y,yaw_deg; ..." of the dock seen from base_link '
                        '(x forward m, y left m) [default: six sample views]')
    p.add_argument("--output", "-o", default="sim_gallery.png", help="PNG to write [default: sim_gallery.png]")
    p.add_argument("--cols", type=int, default=3, help="tiles per row [default: 3]")
    p.add_argument("--scale", type=float, default=0.5, help="tile size relative to 848x800 [default: 0.5]")
    p.add_argument("--time", type=float, default=0.0, help="simulated time [s] for the water texture [default: 0]")
    p.add_argument("--waves", action="store_true", help="apply the wave roll/pitch/heave at --time")
    p.add_argument("--boat-config", default=None, help="sim_boat.yaml [default: the package's]")
    p.add_argument("--world-config", default=None, help="sim_world.yaml [default: the package's]")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def main(argv: Optional[Sequence[str]] = None) -> int:
    """CLI entry point; returns the exit status (0 ok, 2 bad arguments or configuration)."""
    args = _parser().parse_args(argv)
    try:
        poses = parse_poses(args.poses)
        boat = load_boat_config(args.boat_config)
        world = load_world_config(args.world_config)
    except (ValueError, SimConfigError) as e:
        print("sim_gallery: %s" % e, file=sys.stderr)
        return 2
    scene = Scene.random(args.seed, world)
    renderer = Renderer(scene, FisheyeCamera.from_params(boat.camera), CameraMount.from_params(boat.camera),
                        world.render)
    waves = WaveMotion(world.waves, args.seed) if args.waves else None
    try:
        grid = render_gallery(scene, renderer, poses, args.cols, args.scale, args.time, waves, not args.quiet)
    except ValueError as e:
        print("sim_gallery: %s" % e, file=sys.stderr)
        return 2
    out_dir = os.path.dirname(os.path.abspath(args.output))
    os.makedirs(out_dir, exist_ok=True)
    if not cv2.imwrite(args.output, grid):
        print("sim_gallery: could not write %s" % args.output, file=sys.stderr)
        return 1
    print("sim_gallery: %d views of scene %d -> %s" % (len(poses), args.seed, args.output))
    return 0
