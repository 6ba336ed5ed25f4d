"""Renders the T265 fisheye1 image (mono8, 848 x 800) of a :class:`~usv_docking.sim.world.Scene`.

How one frame is made (all per-scene work is done once, in the constructor):

1. **Sky, shoreline and water colour** depend only on the viewing direction, so
   they are baked into one equirectangular panorama (azimuth x elevation,
   -90..+90 deg): sky gradient, sun and clouds above the horizon, the
   shoreline silhouettes (hills, tree lines, buildings) on it, and below it the
   water: its own grey plus the blurred mirror image of everything above,
   weighted by the Fresnel reflectance, plus the sun's glitter path. Per frame,
   the viewing direction of every 4th pixel (a precomputed ray table in the
   optical frame, rotated by the camera attitude) gives panorama coordinates;
   they are upsampled bilinearly to full resolution and the panorama is
   sampled with ``cv2.remap``. Shore and sky are far away, so ignoring the
   camera's translation for them is exact to well under a pixel.
2. **The moving water surface** is a function of the world point where each
   ray meets the water plane and of time: at half resolution each ray is
   intersected with z = 0, two layers of a tileable wave texture drifting in
   different directions are sampled there (``cv2.remap`` with wrap-around),
   faded with distance (which also hides aliasing), and added on.
3. **The dock**: each exposed cube face (shared faces skipped) is clipped to
   the half-space in front of the lens, its edges subdivided every
   ``edge_step`` rad so the fisheye curves them correctly, projected with the
   exact model and filled (anti-aliased, 1/16 px precision) back to front,
   cube by cube, after the faces turned away are culled. Faces are shaded by
   their normal against the sun; outlines are drawn darker so the cubes read
   as cubes. The water is opaque and the camera is above it, so the water
   line needs no test: faces start at z = 0. The dock's mirror image is drawn
   on the water first (blended with the water's grey by Fresnel).
4. Lens vignetting, the dark outside the lens's image circle, and sensor noise (a precomputed noise bank, picked per
   frame from the time) finish the frame.

The same polygons give :meth:`Renderer.dock_mask`, the exact pixels of the dock.
Deterministic: the same scene, pose and time give the same bytes.
"""

from __future__ import annotations

import math
from typing import List, Optional, Tuple

import cv2
import numpy as np

from usv_docking.geometry import Pose2D, Transform3D
from usv_docking.sim.camera import CameraMount, FisheyeCamera, base_transform
from usv_docking.sim.config import RenderParams
from usv_docking.sim.world import Scene

__all__ = ["Renderer"]

TWO_PI = 2.0 * math.pi
_SHIFT = 4  # fillPoly sub-pixel bits: coordinates in 1/16 px
_NEAR = 1e-3  # [m] faces are clipped to z >= this in the optical frame
_MAX_WATER_RANGE = 60.0  # [m] beyond this the wave texture has faded to nothing
_NOISE_BANK = 4

_SIDE_NORMALS = {"+x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0), "+y": (0.0, 1.0, 0.0), "-y": (0.0, -1.0, 0.0),
                 "top": (0.0, 0.0, 1.0)}


class Renderer:
    """Renders mono8 fisheye frames of one scene; build once, call :meth:`render` per frame.

    ``camera`` and ``mount`` are the intrinsics and the mount on base_link the
    frames are rendered with (publish ``camera.camera_info()`` alongside).
    """

    def __init__(self, scene: Scene, camera: FisheyeCamera, mount: CameraMount, params: RenderParams):
        self.scene = scene
        self.camera = camera
        self.mount = mount
        self.params = params
        W, H = camera.width, camera.height
        for step in (params.map_grid_step, params.water_grid_step):
            if W % step or H % step:
                raise ValueError("grid step %d must divide the %dx%d image" % (step, W, H))
        self._rng_seed = int(scene.seed)
        n = params.wave_texture_size
        if n & (n - 1):
            raise ValueError("wave_texture_size must be a power of two, got %d" % n)
        self.panorama = _build_panorama(scene, params)
        Wp = params.panorama_width
        # Half a turn of wrap-around padding on each side: every azimuth the
        # view can reach is inside the array, so remap never takes its slow
        # border path.
        self._pano_padded = np.ascontiguousarray(
            np.concatenate([self.panorama[:, -Wp // 2:], self.panorama, self.panorama[:, :Wp // 2]], axis=1))
        self._pano_scale = (Wp / TWO_PI, params.panorama_height / math.pi)
        self._pano_offset = Wp // 2
        #: [rad] rotates the whole background (sky, sun, shore, glitter) about the vertical: 0 in the
        #: simulator; the dataset generator's --randomize-background draws one per frame so that
        #: a model cannot read the boat's heading off the shoreline and must look at the dock.
        self.background_yaw_offset = 0.0
        self.wave_texture = _build_wave_texture(scene, params)
        self._wave_layers = _wave_layers(scene, params)
        # Ray tables in the optical frame: the coarse one with a one-cell margin
        # so the upsampled maps are interpolated, not clamped, at the border.
        s = params.map_grid_step
        self._map_rays = camera.ray_lut(s, margin=1).reshape(-1, 3)
        self._map_shape = (H // s + 2, W // s + 2)
        self._big = (np.empty((H + 2 * s, W + 2 * s), np.float32), np.empty((H + 2 * s, W + 2 * s), np.float32))
        self._mapx = np.empty((H, W), np.float32)
        self._mapy = np.empty((H, W), np.float32)
        sw = params.water_grid_step
        wr = camera.ray_lut(sw)
        self._water_shape = wr.shape[:2]
        self._water_rays = np.ascontiguousarray(wr.reshape(-1, 1, 3))
        self._vignette = self._build_vignette()
        self._noise = self._build_noise()
        self._faces, self._normals, self._face_block, self._face_gray = self._build_dock()
        self._block_centres = np.concatenate(
            [scene.block_centres_world(), np.full((len(scene.dock.block_centres()), 1), scene.dock.freeboard / 2.0)],
            axis=1)
        self._water_gray = float(np.clip(scene.water_gray * scene.brightness, 0, 255))
        self._r0 = params.water_reflectance_normal

    # ------------------------------------------------------------ per scene

    def _build_vignette(self) -> np.ndarray:
        cam = self.camera
        th = cam.theta(cam.ray_lut(1).reshape(-1, 3)).reshape(cam.height, cam.width)
        th_max = cam.diagonal_fov() / 2.0
        v = 1.0 - self.params.vignetting * (np.minimum(th, th_max) / th_max) ** 4
        # The lens's image circle: dark beyond its field of view, with a one-pixel soft edge.
        edge = np.clip((cam.theta_max - th) * cam.fx + 0.5, 0.0, 1.0)
        return np.clip(v * edge * 255.0 + 0.5, 0, 255).astype(np.uint8)

    def _build_noise(self) -> Optional[np.ndarray]:
        if self.params.noise_std <= 0.0:
            return None
        rng = np.random.default_rng(np.random.SeedSequence([self._rng_seed, 0x0015E]))
        H, W = self.camera.height, self.camera.width
        n = rng.normal(128.0, self.params.noise_std, (_NOISE_BANK, H + 32, W + 32))
        return np.clip(n + 0.5, 0, 255).astype(np.uint8)

    def _build_dock(self):
        sc = self.scene
        lay = sc.dock
        h = lay.block_size / 2.0
        fb = lay.freeboard
        centres = lay.block_centres()
        faces, normals, blocks = [], [], []
        for b, side in lay.exposed_faces():
            cx, cy = centres[b]
            if side == "top":
                q = [(cx + h, cy + h, fb), (cx - h, cy + h, fb), (cx - h, cy - h, fb), (cx + h, cy - h, fb)]
            else:
                nx, ny, _ = _SIDE_NORMALS[side]
                # Face centre, then the horizontal edge direction along the face.
                fx, fy = cx + nx * h, cy + ny * h
                ex, ey = -ny * h, nx * h
                q = [(fx - ex, fy - ey, 0.0), (fx + ex, fy + ey, 0.0), (fx + ex, fy + ey, fb), (fx - ex, fy - ey, fb)]
            faces.append(q)
            normals.append(_SIDE_NORMALS[side])
            blocks.append(b)
        faces = np.array(faces, dtype=float)  # (F, 4, 3) in D
        normals = np.array(normals, dtype=float)
        p = sc.dock_pose
        c, s = math.cos(p.yaw), math.sin(p.yaw)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        faces_w = faces @ R.T + np.array([p.x, p.y, 0.0])
        normals_w = normals @ R.T
        sun = sc.sun_direction()
        amb = self.params.dock_ambient
        lit = np.clip(normals_w @ sun, 0.0, None)
        # Ambient from the sky: more on the top faces, which see all of it.
        shade = amb * (0.75 + 0.25 * normals_w[:, 2]) + (1.0 - amb) * lit
        gray = np.clip(sc.dock_gray * sc.brightness * shade, 0, 255)
        return faces_w, normals_w, np.array(blocks), gray

    # -------------------------------------------------------------- per frame

    def render(self, pose: Pose2D, t: float = 0.0, roll: float = 0.0, pitch: float = 0.0, heave: float = 0.0,
               draw_dock: bool = True) -> np.ndarray:
        """The mono8 image (H, W) uint8 seen from base_link at ``pose`` in W at time ``t`` [s].

        ``roll``, ``pitch`` [rad] and ``heave`` [m] are the wave motion of the
        hull (see :class:`~usv_docking.sim.dynamics.WaveMotion`).
        """
        return self.render_transform(base_transform(pose, roll, pitch, heave), t, draw_dock)

    def render_transform(self, world_T_base: Transform3D, t: float = 0.0, draw_dock: bool = True) -> np.ndarray:
        """As :meth:`render`, from a full 3-D ``W_T_B``."""
        T = self.mount.world_T_optical(world_T_base)
        img, coarse_dz = self._background(T)
        if draw_dock and self.params.dock_reflection:
            self._draw_dock(img, T, mirror=True)
        self._add_waves(img, T, t, coarse_dz)
        if draw_dock:
            self._draw_dock(img, T, mirror=False)
        img = cv2.multiply(img, self._vignette, scale=1.0 / 255.0)
        if self._noise is not None:
            rng = np.random.default_rng([self._rng_seed, int(round(t * 1e6)) & 0xFFFFFFFFFFFF])
            k, dy, dx = (int(v) for v in rng.integers(0, [_NOISE_BANK, 32, 32]))
            H, W = img.shape
            img = cv2.addWeighted(img, 1.0, self._noise[k, dy:dy + H, dx:dx + W], 1.0, -128.0)
        return img

    def dock_mask(self, pose: Pose2D, roll: float = 0.0, pitch: float = 0.0, heave: float = 0.0) -> np.ndarray:
        """Bool (H, W): the pixels the dock covers in :meth:`render` from the same pose."""
        T = self.mount.world_T_optical(base_transform(pose, roll, pitch, heave))
        mask = np.zeros((self.camera.height, self.camera.width), np.uint8)
        for poly, _, _ in self._dock_polygons(T, mirror=False):
            cv2.fillPoly(mask, [poly], 255, cv2.LINE_8, _SHIFT)
        return mask > 0

    def _background(self, T: Transform3D) -> Tuple[np.ndarray, np.ndarray]:
        """Sky, shore and water colour from the panorama; also the coarse grid's ray z (world)."""
        R = T.R.astype(np.float32)
        d = self._map_rays @ R.T  # world directions of the coarse grid
        yaw_cam = math.atan2(T.R[1, 2], T.R[0, 2]) % TWO_PI  # heading of the optical axis
        c, s = math.cos(yaw_cam), math.sin(yaw_cam)
        # Azimuth relative to the optical axis heading is continuous over the
        # whole view (the seam is behind the camera); BORDER_WRAP does the rest.
        az = np.arctan2(-s * d[:, 0] + c * d[:, 1], c * d[:, 0] + s * d[:, 1]) + (
            (yaw_cam + self.background_yaw_offset) % TWO_PI)
        el = np.arcsin(np.clip(d[:, 2], -1.0, 1.0))
        sx, sy = self._pano_scale
        gx = (az * sx + (self._pano_offset - 0.5)).astype(np.float32).reshape(self._map_shape)
        gy = ((math.pi / 2 - el) * sy - 0.5).astype(np.float32).reshape(self._map_shape)
        H, W = self.camera.height, self.camera.width
        st = self.params.map_grid_step
        bx, by = self._big
        cv2.resize(gx, (W + 2 * st, H + 2 * st), dst=bx, interpolation=cv2.INTER_LINEAR)
        cv2.resize(gy, (W + 2 * st, H + 2 * st), dst=by, interpolation=cv2.INTER_LINEAR)
        np.copyto(self._mapx, bx[st:st + H, st:st + W])
        np.copyto(self._mapy, by[st:st + H, st:st + W])
        img = cv2.remap(self._pano_padded, self._mapx, self._mapy, cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
        return img, d[:, 2].reshape(self._map_shape)

    def _add_waves(self, img: np.ndarray, T: Transform3D, t: float, coarse_dz: np.ndarray) -> None:
        """Add the moving wave texture where the rays meet the water (in place)."""
        p = self.params
        h = float(T.t[2])
        if p.wave_contrast <= 0.0 or h <= 0.0:
            return  # no texture, or the camera is at/below the water line
        rows = self._water_rows(h, coarse_dz)
        if rows is None:
            return  # no water in view within range
        r0, r1 = rows
        hw = self._water_shape[1]
        d = cv2.transform(self._water_rays[r0 * hw:r1 * hw], T.R).reshape(r1 - r0, hw, 3)
        dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
        # Range to the water along each (unit) ray, capped where the texture
        # has faded to nothing; rays above the horizon get the cap too, so
        # their amplitude is ~0 without a mask.
        rng = np.divide(-h, np.minimum(dz, -h / _MAX_WATER_RANGE))
        amp = np.exp(rng * np.float32(-1.0 / p.wave_fade_distance))
        amp *= np.float32(p.wave_contrast)
        px = rng * dx  # world intersection relative to the camera [m]
        py = rng * dy
        n = p.wave_texture_size
        k = n / p.wave_tile_size
        cam_x, cam_y = float(T.t[0]), float(T.t[1])
        total = None
        for (a11, a12, a21, a22), (vx, vy), w in self._wave_layers:
            # Texture coordinates: rotated/scaled world coordinates drifting with
            # time. The constant part is reduced modulo the texture here, the
            # per-pixel part after fixed-point conversion (power-of-two size,
            # so a bit mask wraps it): remap then never needs its slow border path.
            ax, ay = cam_x - vx * t, cam_y - vy * t
            bx = ((a11 * ax + a12 * ay) * k) % n
            by = ((a21 * ax + a22 * ay) * k) % n
            mx = cv2.addWeighted(px, a11 * k, py, a12 * k, bx)
            my = cv2.addWeighted(px, a21 * k, py, a22 * k, by)
            ixy, frac = cv2.convertMaps(mx, my, cv2.CV_16SC2)
            np.bitwise_and(ixy, n - 1, out=ixy)
            layer = cv2.remap(self.wave_texture, ixy, frac, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
            total = layer * np.float32(w) if total is None else cv2.scaleAdd(layer, w, total)
        total = cv2.multiply(total, amp)
        mod = cv2.addWeighted(total, 1.0, total, 0.0, 128.0, dtype=cv2.CV_8U)
        sw = self.params.water_grid_step
        band = img[r0 * sw:r1 * sw]
        full = cv2.resize(mod, (band.shape[1], band.shape[0]), interpolation=cv2.INTER_LINEAR)
        cv2.addWeighted(band, 1.0, full, 1.0, -128.0, dst=band)

    def _water_rows(self, h: float, coarse_dz: np.ndarray) -> Optional[Tuple[int, int]]:
        """Rows [r0, r1) of the water grid that can see the water within range (None: none).

        From the coarse grid's ray elevations, one coarse cell of slack each
        side; rows outside get no wave texture (its amplitude there is ~0).
        """
        near = np.nonzero((coarse_dz < -h / _MAX_WATER_RANGE).any(axis=1))[0]
        if len(near) == 0:
            return None
        st, sw = self.params.map_grid_step, self.params.water_grid_step
        # Coarse row j (margin 1) is centred on full-resolution row (j - 1) * st + (st - 1) / 2.
        first = max(0, (int(near[0]) - 2) * st)
        last = min(self.camera.height, (int(near[-1]) + 1) * st)
        r0, r1 = first // sw, -(-last // sw)
        return (r0, r1) if r1 > r0 else None

    def _draw_dock(self, img: np.ndarray, T: Transform3D, mirror: bool) -> None:
        seam = 1.0 - self.params.seam_darkening
        for poly, gray, _ in self._dock_polygons(T, mirror):
            cv2.fillPoly(img, [poly], float(gray), cv2.LINE_AA, _SHIFT)
            if not mirror and seam < 1.0:
                cv2.polylines(img, [poly], True, float(gray * seam), 1, cv2.LINE_AA, _SHIFT)

    def _dock_polygons(self, T: Transform3D, mirror: bool) -> List[Tuple[np.ndarray, float, int]]:
        """(fixed-point polygon, grey, block) for each visible face, back to front."""
        faces, normals = self._faces, self._normals
        centres = self._block_centres
        if mirror:
            faces = faces * np.array([1.0, 1.0, -1.0])
            normals = normals * np.array([1.0, 1.0, -1.0])
            centres = centres * np.array([1.0, 1.0, -1.0])
        cam = T.t
        # Back-face culling: keep faces whose outside the camera is on.
        facing = np.einsum("fj,fj->f", normals, cam - faces[:, 0, :]) > 1e-9
        if not np.any(facing):
            return []
        idx = np.nonzero(facing)[0]
        dist = np.linalg.norm(centres[self._face_block[idx]] - cam, axis=1)
        idx = idx[np.argsort(-dist, kind="stable")]
        pts_c = ((faces[idx].reshape(-1, 3) - cam) @ T.R).reshape(len(idx), 4, 3)  # optical frame
        step = self.params.edge_step
        # Faces wholly in front of the lens, the usual case, are subdivided and
        # projected together, with one point count per edge for all of them;
        # faces that cross the lens plane are clipped and done one by one.
        front = np.all(pts_c[:, :, 2] >= _NEAR, axis=1)
        polys3: List[Optional[np.ndarray]] = [None] * len(idx)
        if np.any(front):
            q = pts_c[front]
            u = q / np.linalg.norm(q, axis=2, keepdims=True)
            cosang = np.einsum("fij,fij->fi", u, np.roll(u, -1, axis=1))
            m = int(max(1, np.ceil(np.arccos(np.clip(cosang, -1.0, 1.0)).max() / step)))
            s = (np.arange(m) / m)[None, None, :, None]
            dense = q[:, :, None, :] + s * (np.roll(q, -1, axis=1) - q)[:, :, None, :]
            px = self.camera.project(dense.reshape(-1, 3)).reshape(len(q), 4 * m, 2)
            for n, pf in zip(np.nonzero(front)[0], px):
                polys3[n] = pf
        out = []
        water = self._water_gray
        for n, f in enumerate(idx):
            px = polys3[n]
            if px is None:
                poly3 = _clip_near(pts_c[n])
                if poly3 is None:
                    continue
                px = self.camera.project(_subdivide(poly3, step))
            if not np.all(np.isfinite(px)):
                continue
            gray = float(self._face_gray[f])
            if mirror:
                # Fresnel reflectance at the grazing angle of the reflected view.
                c3 = pts_c[n].mean(axis=0)
                dirw = T.R @ (c3 / np.linalg.norm(c3))
                refl = self._r0 + (1.0 - self._r0) * (1.0 - min(1.0, abs(float(dirw[2])))) ** 5
                gray = (1.0 - refl) * water + refl * gray
            poly = np.round(px * (1 << _SHIFT)).astype(np.int32)
            out.append((poly, gray, int(self._face_block[f])))
        return out


def _clip_near(poly: np.ndarray) -> Optional[np.ndarray]:
    """Sutherland-Hodgman clip of a 3-D polygon (N, 3) to z >= _NEAR; None if nothing is left."""
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        ina, inb = a[2] >= _NEAR, b[2] >= _NEAR
        if ina:
            out.append(a)
        if ina != inb:
            s = (_NEAR - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.array(out) if len(out) >= 3 else None


def _subdivide(poly: np.ndarray, step: float) -> np.ndarray:
    """Points along each edge of a 3-D polygon, at most ``step`` rad apart as seen from the origin."""
    n = len(poly)
    nxt = np.roll(poly, -1, axis=0)
    ua = poly / np.linalg.norm(poly, axis=1, keepdims=True)
    ub = nxt / np.linalg.norm(nxt, axis=1, keepdims=True)
    ang = np.arccos(np.clip(np.einsum("ij,ij->i", ua, ub), -1.0, 1.0))
    counts = np.maximum(1, np.ceil(ang / step).astype(int))
    parts = []
    for i in range(n):
        s = (np.arange(counts[i]) / counts[i])[:, None]
        parts.append(poly[i] + s * (nxt[i] - poly[i]))
    return np.concatenate(parts, axis=0)


def _wave_layers(scene: Scene, p: RenderParams):
    """Two texture layers: (rotation/scale 2x2, drift velocity (vx, vy) [m/s], weight)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(scene.seed), 0x3A7E]))
    a0 = float(rng.uniform(-math.pi, math.pi))
    out = []
    for k, (scale, dang, speed, w) in enumerate(((1.0, 0.0, 1.0, 0.75), (1.618, 1.1, 0.7, 0.55))):
        ang = a0 + dang
        c, s = math.cos(ang), math.sin(ang)
        out.append(((scale * c, scale * s, -scale * s, scale * c),
                    (p.wave_speed * speed * math.cos(a0 + 0.4 * k), p.wave_speed * speed * math.sin(a0 + 0.4 * k)),
                    w))
    return out


def _build_wave_texture(scene: Scene, p: RenderParams) -> np.ndarray:
    """Tileable wave-slope texture (n, n) float32, unit std, band-limited to the wavelength range."""
    n = p.wave_texture_size
    rng = np.random.default_rng(np.random.SeedSequence([int(scene.seed), 0x3AE]))
    k = np.fft.fftfreq(n, d=p.wave_tile_size / n)  # cycles per metre
    kx, ky = np.meshgrid(k, k)
    kk = np.hypot(kx, ky)
    lo, hi = 1.0 / p.wave_wavelength[1], 1.0 / p.wave_wavelength[0]
    band = ((kk >= lo) & (kk <= hi)).astype(float) / np.maximum(kk, 1e-9)
    spec = band * (rng.normal(size=(n, n)) + 1j * rng.normal(size=(n, n)))
    # The slope along x (not the height) modulates the reflected brightness.
    field = np.real(np.fft.ifft2(spec * 1j * kx))
    field = field / max(float(field.std()), 1e-12)
    return field.astype(np.float32)


def _build_panorama(scene: Scene, p: RenderParams) -> np.ndarray:
    """The direction-only part of the view: sky, shoreline and water colour (Hp, Wp) uint8.

    Column j is world azimuth (j + 0.5) * 2 pi / Wp (CCW from +x), row i is
    elevation pi/2 - (i + 0.5) * pi / Hp (row 0 = zenith).
    """
    Wp, Hp = p.panorama_width, p.panorama_height
    if Hp % 2:
        raise ValueError("panorama_height must be even")
    rng = np.random.default_rng(np.random.SeedSequence([int(scene.seed), 0x9A40]))
    az = (np.arange(Wp) + 0.5) * TWO_PI / Wp
    half = Hp // 2
    el_up = math.pi / 2 - (np.arange(half) + 0.5) * math.pi / Hp  # upper half: el > 0, row 0 at the zenith
    se = np.sin(el_up)[:, None]
    ce = np.cos(el_up)[:, None]
    # Sky: horizon-to-zenith gradient, sun glow and disc, clouds.
    sky = scene.sky_zenith_gray + (scene.sky_horizon_gray - scene.sky_zenith_gray) * (1.0 - se) ** 2.5
    sky = np.broadcast_to(sky, (half, Wp)).copy()
    cos_g = se * math.sin(scene.sun_elevation) + ce * math.cos(scene.sun_elevation) * np.cos(az - scene.sun_azimuth)
    gamma = np.arccos(np.clip(cos_g, -1.0, 1.0))
    sky += 60.0 * np.exp(-gamma / 0.25) + 40.0 * np.exp(-gamma / 0.04)
    sky[gamma < 0.02] = 255.0
    clouds = _periodic_noise(rng, (half, Wp), (8, 24)) + 0.5 * _periodic_noise(rng, (half, Wp), (20, 64))
    sky += scene.cloudiness * 45.0 * clouds * (0.3 + 0.7 * ce)
    # Shoreline: heights [rad] and grey per column.
    height, gray = _shore_profile(scene, rng, az)
    texture = _periodic_noise(rng, (half, Wp), (64, 1024)) * 10.0
    haze = float(rng.uniform(0.05, 0.35))
    shore = (1.0 - haze) * (gray[None, :] + texture) + haze * scene.sky_horizon_gray
    land = el_up[:, None] < height[None, :]
    upper = np.where(land, shore, sky)
    # Soften the silhouette by a fraction of a texel (it is far away and hazy).
    upper = cv2.GaussianBlur(upper.astype(np.float32), (3, 3), 0.6)
    # Water: its own grey plus the blurred mirror image of the upper half.
    blur_rows = max(0.5, p.reflection_blur * Hp / math.pi)
    mirror = cv2.GaussianBlur(upper[::-1], (0, 0), sigmaX=max(0.5, blur_rows / 3.0), sigmaY=blur_rows,
                              borderType=cv2.BORDER_REFLECT)
    el_dn = -el_up[::-1]  # lower half, row 0 just below the horizon
    sdn = np.sin(-el_dn)[:, None]
    r0 = p.water_reflectance_normal
    fres = r0 + (1.0 - r0) * (1.0 - sdn) ** 5
    water = fres * mirror + (1.0 - fres) * scene.water_gray
    # Sun glitter path: around the mirrored sun, stretched vertically.
    daz = np.angle(np.exp(1j * (az - scene.sun_azimuth)))
    del_ = el_dn[:, None] + scene.sun_elevation
    water += 70.0 * math.cos(scene.sun_elevation) * np.exp(-(daz[None, :] / 0.06) ** 2 - (del_ / 0.2) ** 2)
    pano = np.concatenate([upper, water], axis=0) * scene.brightness
    return np.clip(pano + 0.5, 0, 255).astype(np.uint8)


def _periodic_noise(rng: np.random.Generator, shape: Tuple[int, int], coarse: Tuple[int, int]) -> np.ndarray:
    """Smooth noise (rows, cols) in about [-1, 1], periodic along columns (azimuth)."""
    h, w = shape
    ch, cw = coarse
    pad = 2
    g = rng.uniform(-1.0, 1.0, (ch, cw)).astype(np.float32)
    g = np.concatenate([g[:, -pad:], g, g[:, :pad]], axis=1)
    cell = w / cw
    big_w = int(round(cell * (cw + 2 * pad)))
    big = cv2.resize(g, (big_w, h), interpolation=cv2.INTER_CUBIC)
    off = int(round(cell * pad))
    return big[:, off:off + w]


def _shore_profile(scene: Scene, rng: np.random.Generator, az: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Silhouette height [rad] and grey of the shore for each panorama column."""
    n = len(az)
    rolling = 1.0 + 0.4 * _periodic_noise(rng, (1, n), (1, 24))[0]
    base = scene.shore_height * rolling
    height = base.copy()
    gray = np.full(n, scene.shore_gray)
    fine = _periodic_noise(rng, (1, n), (1, min(n // 2, 1024)))[0]
    for f in sorted(scene.shore_features, key=lambda f: f.kind != "hill"):
        d = np.angle(np.exp(1j * (az - f.azimuth)))  # wrapped azimuth offset
        if f.kind == "hill":
            h = base + f.height * np.exp(-0.5 * (d / max(f.width, 1e-6)) ** 2)
            sel = h > height
        elif f.kind == "trees":
            inside = np.abs(d) < f.width / 2.0
            edge = np.clip((f.width / 2.0 - np.abs(d)) / max(0.15 * f.width, 1e-6), 0.0, 1.0)
            h = height + f.height * edge * (0.75 + 0.25 * fine)
            sel = inside
        else:
            sel = np.abs(d) < f.width / 2.0
            h = base + f.height
            sel = sel & (h > height)
        height = np.where(sel, h, height)
        gray = np.where(sel, f.gray, gray)
    for start, width in scene.open_water:
        d = np.mod(az - start, TWO_PI)
        height = np.where(d < width, 0.0, height)
    return height, gray
