"""Fast renderer of a downward camera over a pipeline on the sea or pool floor, with ground truth.

Scene (world frame A, NED; ``CONTRACT.md``):

* the pipeline: a cylinder of radius ``pipe.radius`` (0.1 m) whose axis passes through the origin
  with direction ``u = (cos β, 0, sin β)`` (:class:`~pipeline_servo.sim.pipe_geometry.Pipeline`);
* the floor: the plane ``n·X = r`` tangent to the cylinder below it (``n = pipe.floor_normal``,
  pointing down), textured as sand, gravel or pool tiles with grout lines;
* the vehicle's lamps (body-frame positions, pointing along +z_B) with a smooth cone fall-off,
  inverse-square law, Lambert + a weak specular lobe on the pipe, the pipe's shadow on the floor;
  ambient light from the surface with occlusion near the pipe;
* water: per-channel attenuation ``exp(−c (d_lamp + d_cam))`` and backscatter
  ``B∞ (1 − exp(−c d_cam))``, both growing with ``turbidity``; sensor noise, vignetting, optional
  motion blur and JPEG compression.

Exact ground truth: the pipe's silhouette is bounded by the two tangent planes through the camera
centre (:func:`~pipeline_servo.sim.pipe_geometry.silhouette`); a ray lies inside the silhouette iff
it lies on the axis side of both planes. The renderer draws the silhouette from exactly these
planes (anti-aliased with the pixel-exact signed distance to each line), so the ground-truth lines
are the lines of the image, not an approximation of them.

Speed: everything smooth (lighting, attenuation, texture coordinates on the pipe, signed distances)
is evaluated on a coarse grid (every ``grid_step`` pixels) and interpolated bilinearly by
``cv2.resize``, which is exact for the signed distances (linear in the pixel coordinates without
distortion). The pipe's terms are evaluated only at the grid samples that some image window showing
the pipe interpolates from (or that the pipe covers, for the auto exposure), and those windows are
upsampled from a crop of the grid — the same samples and weights as a full-size upsampling, so the
image is the same to the last bit. The floor texture is applied by one ``cv2.warpPerspective``
(the floor → image map is a homography) from a precomputed mip level, the pipe texture by one
``cv2.remap`` per window; composition uses OpenCV's saturating uint8 arithmetic. About 7–10 ms a
640×480 frame and 3 ms a 320×240 frame on one core (thread CPU time, about 3× and 5× a plain
``cv2.remap`` + ``GaussianBlur`` of the same size; ``python -m pipeline_servo.tools.bench_render``);
a lens with distortion costs more (the floor goes through a per-pixel remap instead of a
homography).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline_servo.geometry import E2, GeometryError, Mat3, Vec3, as_vec3
from pipeline_servo.sim.pipe_geometry import Pipeline, Silhouette, silhouette
from pipeline_servo.vision.camera import CameraModel, box_interval
from pipeline_servo.vision.image_codec import decode_compressed, encode_compressed

FloorKind = Literal["sand", "gravel", "tiles"]

_TEX_BASE_M = 0.002  # floor texel at mip level 0 [m]
_TILE_TEXELS = 512  # floor base tile size [texels] = 1.024 m
_ATLAS_TEXELS = 2048  # floor atlas per mip level [texels]
_PIPE_DS_M = 0.005  # pipe texture texel along the axis [m]
_PIPE_NTHETA = 256  # pipe texture texels around the circumference


class RenderError(ValueError):
    """A pose or scene the renderer cannot draw (camera below the floor or inside the pipe)."""


@dataclass(frozen=True)
class SceneParams:
    """Look of the scene; every field a documented knob with its range.

    Attributes:
        floor: floor texture, ``"sand"`` | ``"gravel"`` | ``"tiles"`` (pool tiles, grout lines).
        tile_size: pool tile edge [m], (0.05, 1.0]; the base texture spans 1.024 m, so tile sizes
            dividing it (0.128, 0.256, 0.512) repeat seamlessly; others are rounded to a divisor.
        grout_width: grout line width [m], [0, 0.03].
        floor_albedo: brightness scale of the floor texture, (0, 2].
        pipe_color: pipe coating colour (B, G, R) in [0, 1].
        coating_contrast: relative amplitude of the coating's mottling, [0, 0.5].
        joint_spacing: distance between field joints [m], [0.5, 20] (0 = none).
        joint_width: width of a field joint band [m], [0, 1].
        joint_color: field joint colour (B, G, R) in [0, 1].
        marine_growth: fraction of the pipe surface covered by growth patches, [0, 1].
        turbidity: 0 = clear … 1 = murky; attenuation ``c = 0.08 + 1.2 turbidity`` [1/m] (green,
            red ×1.8, blue ×1.1) and backscatter strength ∝ turbidity.
        water_color: backscatter colour (B, G, R) in [0, 1].
        ambient: surface (ambient) light relative to the lamps, [0, 2].
        lamps_B: lamp positions in B [m] (each pointing along +z_B).
        lamp_cone_deg: half-angle of the lamp cones [deg], [10, 89].
        shadows: draw the pipe's shadows from the lamps.
        vignetting: relative darkening at the image corner, [0, 0.8].
        noise_sigma: Gaussian sensor noise [DN of 8 bits], [0, 30].
        motion_blur_px: length of a linear motion blur [px], [0, 30] (0 = off).
        motion_blur_angle_deg: direction of the blur in the image [deg].
        jpeg_quality: 0 = no compression, else the JPEG quality [1, 100] of a round trip.
        auto_exposure: scale the exposure so that the image mean is ``exposure_target``.
        exposure_target: mean intensity aimed at by the auto exposure, (0, 1).
        exposure: fixed exposure gain when ``auto_exposure`` is off, (0, 100].
        grid_step: pixels between samples of the smooth terms, {2, 4, 8, 16}.
        seed: seed of the textures and of the noise (with the stamp): same seed + stamp = same
            image.
    """

    floor: FloorKind = "sand"
    tile_size: float = 0.256
    grout_width: float = 0.008
    floor_albedo: float = 1.0
    pipe_color: tuple[float, float, float] = (0.12, 0.22, 0.35)
    coating_contrast: float = 0.12
    joint_spacing: float = 3.0
    joint_width: float = 0.25
    joint_color: tuple[float, float, float] = (0.40, 0.42, 0.42)
    marine_growth: float = 0.15
    turbidity: float = 0.2
    water_color: tuple[float, float, float] = (0.55, 0.45, 0.15)
    ambient: float = 0.5
    lamps_B: tuple[tuple[float, float, float], ...] = ((0.3, -0.3, 0.3), (0.3, 0.3, 0.3))
    lamp_cone_deg: float = 60.0
    shadows: bool = True
    vignetting: float = 0.25
    noise_sigma: float = 2.0
    motion_blur_px: float = 0.0
    motion_blur_angle_deg: float = 0.0
    jpeg_quality: int = 0
    auto_exposure: bool = True
    exposure_target: float = 0.42
    exposure: float = 1.0
    grid_step: int = 8
    seed: int = 0

    def __post_init__(self) -> None:
        def rng(name: str, lo: float, hi: float) -> None:
            v = getattr(self, name)
            if not (np.isfinite(v) and lo <= v <= hi):
                raise RenderError(f"SceneParams.{name} = {v} outside [{lo}, {hi}]")

        if self.floor not in ("sand", "gravel", "tiles"):
            raise RenderError(f"floor must be sand, gravel or tiles, got {self.floor!r}")
        rng("tile_size", 0.05, 1.0)
        rng("grout_width", 0.0, 0.03)
        rng("floor_albedo", 1e-3, 2.0)
        rng("coating_contrast", 0.0, 0.5)
        rng("joint_spacing", 0.0, 20.0)
        rng("joint_width", 0.0, 1.0)
        rng("marine_growth", 0.0, 1.0)
        rng("turbidity", 0.0, 1.0)
        rng("ambient", 0.0, 2.0)
        rng("lamp_cone_deg", 10.0, 89.0)
        rng("vignetting", 0.0, 0.8)
        rng("noise_sigma", 0.0, 30.0)
        rng("motion_blur_px", 0.0, 30.0)
        rng("exposure_target", 0.01, 0.99)
        rng("exposure", 1e-3, 100.0)
        if 0.0 < self.joint_spacing < 0.5:
            raise RenderError("joint_spacing must be 0 (none) or >= 0.5 m")
        if not (self.jpeg_quality == 0 or 1 <= self.jpeg_quality <= 100):
            raise RenderError(f"jpeg_quality must be 0 or in [1, 100], got {self.jpeg_quality}")
        if self.grid_step not in (2, 4, 8, 16):
            raise RenderError(f"grid_step must be 2, 4, 8 or 16, got {self.grid_step}")
        for name in ("pipe_color", "joint_color", "water_color"):
            c = np.asarray(getattr(self, name), dtype=float)
            if c.shape != (3,) or np.any(~np.isfinite(c)) or np.any(c < 0) or np.any(c > 1):
                raise RenderError(f"SceneParams.{name} must be 3 numbers in [0, 1]")
        lamps = np.asarray(self.lamps_B, dtype=float).reshape(-1, 3)
        if not np.all(np.isfinite(lamps)):
            raise RenderError("lamp positions must be finite")


@dataclass(frozen=True)
class GroundTruth:
    """Exact borders of the rendered frame.

    Attributes:
        in_view: some part of the pipe is in the image.
        fully_in_view: both borders cross the image over at least ``min_visible_fraction`` of the
            image's smaller side, also when the image is shrunk by ``fully_in_view_margin_px``
            on every side, and the vanishing point of the pipe is outside the image.
        borders_visible: (2,) whether each border crosses the image.
        visible_length_px: (2,) length of the visible part of each border [px].
        lines_norm: (2, 3) homogeneous lines ``m_i·(x, y, 1) = 0`` of the borders in normalized
            undistorted optical coordinates, oriented so that the pipe is where ``m_i·p > 0``
            for both; ``None`` when the camera is inside the pipe.
        borders_norm: (2, 2, 3) end points (z = 1) of the visible segment of each border, when
            both are visible; else ``None``.
        borders_px: (2, 2, 2) the same end points in (distorted) pixels, or ``None``.
        width_px: apparent pipe width [px] across the image centre along the normal of border 0
            (``nan`` when not both visible).
        silhouette: the exact silhouette in the camera frame C (``P``, ``U``, ``h``, ``q``).
        p_C: camera centre in the world frame [m].
        stamp_s: the frame's time stamp [s].
    """

    in_view: bool
    fully_in_view: bool
    borders_visible: NDArray[np.bool_]
    visible_length_px: NDArray[np.float64]
    lines_norm: NDArray[np.float64] | None
    borders_norm: NDArray[np.float64] | None
    borders_px: NDArray[np.float64] | None
    width_px: float
    silhouette: Silhouette | None
    p_C: Vec3
    stamp_s: float = 0.0


@dataclass(frozen=True)
class RenderResult:
    """A rendered BGR uint8 image ``(H, W, 3)`` and its :class:`GroundTruth`."""

    image: NDArray[np.uint8]
    truth: GroundTruth


# ---------------------------------------------------------------------------- textures
def _periodic_noise(rng: np.random.Generator, size: int, cells: int) -> NDArray[np.float32]:
    """Smooth periodic noise ``(size, size)``, unit variance, from a ``cells²`` random grid.

    The grid is tiled 3 × 3 and upsampled by ``size / cells``; the centre tile of the result is
    exactly periodic because ``cv2.resize`` is an affine resampling.
    """
    g = rng.standard_normal((cells, cells)).astype(np.float32)
    up = cv2.resize(np.tile(g, (3, 3)), (3 * size, 3 * size), interpolation=cv2.INTER_CUBIC)
    out = up[size : 2 * size, size : 2 * size]
    return out / (np.std(out) + 1e-6)


def _fractal(rng: np.random.Generator, size: int, octaves: tuple[int, ...]) -> NDArray[np.float32]:
    acc = np.zeros((size, size), np.float32)
    amp = 1.0
    for cells in octaves:
        acc += amp * _periodic_noise(rng, size, cells)
        amp *= 0.55
    return acc / (np.std(acc) + 1e-6)


def _floor_tile(scene: SceneParams, rng: np.random.Generator) -> NDArray[np.float32]:
    """Base floor tile ``(512, 512, 3)`` BGR float32 in [0, 1], periodic, 2 mm a texel."""
    n = _TILE_TEXELS
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float32)
    if scene.floor == "sand":
        base = np.array([0.50, 0.66, 0.74], np.float32)
        lum = 0.10 * _fractal(rng, n, (4, 8, 32, 128))
        warp = 0.6 * _periodic_noise(rng, n, 4)
        ripples = np.sin(2 * np.pi * (5 * yy / n + 1 * xx / n) + warp)
        lum += 0.06 * ripples + 0.05 * rng.standard_normal((n, n)).astype(np.float32)
        tex = base[None, None, :] * (1.0 + lum[..., None])
    elif scene.floor == "gravel":
        tex = np.empty((n, n, 3), np.float32)
        tex[:] = np.array([0.30, 0.34, 0.36], np.float32)
        canvas = np.zeros((3 * n, 3 * n, 3), np.float32)
        canvas[:] = tex[0, 0]
        for _ in range(1400):
            cx, cy = rng.uniform(0, n, 2)
            ax, ay = rng.uniform(4, 14, 2)
            ang = rng.uniform(0, 180)
            g = rng.uniform(0.36, 0.58)
            tint = ((0.85, 1.0), (0.9, 1.05), (0.95, 1.15))
            col = tuple(g * rng.uniform(lo, hi) for lo, hi in tint)
            for ox in (0, n, 2 * n):
                for oy in (0, n, 2 * n):
                    cv2.ellipse(canvas, (int(cx + ox), int(cy + oy)), (int(ax), int(ay)), ang,
                                0, 360, col, -1, cv2.LINE_AA)
        canvas = cv2.GaussianBlur(canvas, (0, 0), 0.8)
        tex = canvas[n : 2 * n, n : 2 * n].copy()
        tex *= 1.0 + 0.06 * rng.standard_normal((n, n, 1)).astype(np.float32)
    else:  # tiles
        ntiles = max(1, round(n * _TEX_BASE_M / scene.tile_size))
        while n % ntiles:
            ntiles += 1
        period = n // ntiles
        grout = max(0.0, scene.grout_width / _TEX_BASE_M)
        tex = np.empty((n, n, 3), np.float32)
        base = np.array([0.85, 0.80, 0.62], np.float32)
        var = rng.uniform(-0.05, 0.05, (ntiles, ntiles)).astype(np.float32)
        tex[:] = base * (1.0 + np.kron(var, np.ones((period, period), np.float32)))[..., None]
        tex *= 1.0 + 0.02 * rng.standard_normal((n, n, 1)).astype(np.float32)
        # anti-aliased grout lines: distance to the nearest tile boundary
        dx = np.abs(((xx + 0.5) % period) - 0.0)
        dx = np.minimum(dx, period - dx)
        dy = np.abs(((yy + 0.5) % period) - 0.0)
        dy = np.minimum(dy, period - dy)
        d = np.minimum(dx, dy)
        g = np.clip(grout / 2.0 + 0.5 - d, 0.0, 1.0)[..., None]
        tex = tex * (1.0 - g) + g * np.array([0.32, 0.33, 0.30], np.float32)
    tex = tex * scene.floor_albedo
    return np.clip(tex, 0.0, 1.0).astype(np.float32)


def _pipe_texture(scene: SceneParams, rng: np.random.Generator) -> tuple[NDArray[np.uint8], float]:
    """Pipe texture ``(256, n_s, 3)`` uint8 (rows = angle, cols = axis) and its length [m]."""
    period = scene.joint_spacing if scene.joint_spacing > 0 else 3.0
    n_per = max(64, round(period / _PIPE_DS_M))
    reps = max(2, math.ceil(12.0 / period))
    n_s = n_per * reps
    nt = _PIPE_NTHETA
    col = np.array(scene.pipe_color, np.float32)
    mott = np.tile(_fractal(rng, 256, (4, 16, 64)), (1, n_s // 256 + 1))[:nt, :n_s]
    tex = col[None, None, :] * (1.0 + scene.coating_contrast * mott[..., None])
    s = (np.arange(n_s, dtype=np.float32) + 0.5) * _PIPE_DS_M
    if scene.joint_spacing > 0 and scene.joint_width > 0:
        ph = np.mod(s, period)
        dj = np.minimum(ph, period - ph)
        band = np.clip((0.5 * scene.joint_width - dj) / _PIPE_DS_M + 0.5, 0.0, 1.0)
        jc = np.array(scene.joint_color, np.float32)
        tex = tex * (1 - band[None, :, None]) + band[None, :, None] * jc * (
            1.0 + 0.05 * mott[..., None])
    if scene.marine_growth > 0:
        g = _fractal(rng, 256, (8, 32))
        g = np.tile(g, (1, n_s // 256 + 1))[:nt, :n_s]
        thr = np.quantile(g, 1.0 - scene.marine_growth)
        m = np.clip((g - thr) * 4.0, 0.0, 1.0)[..., None]
        growth = np.array([0.18, 0.38, 0.30], np.float32) * (1.0 + 0.3 * g[..., None])
        tex = tex * (1 - m) + m * growth
    return (np.clip(tex, 0, 1) * 255.0 + 0.5).astype(np.uint8), n_s * _PIPE_DS_M


def _exp_outer(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """``exp(a_i b_k)`` ``(len(a), len(b))``, computed in place in one new array."""
    out = np.multiply.outer(a, b)
    return np.exp(out, out=out)


# ---------------------------------------------------------------------------- renderer
@dataclass
class _Frame:
    """Per-frame intermediate geometry (internal)."""

    M: Mat3
    c: Vec3
    sil: Silhouette | None
    m_opt: NDArray[np.float64] | None
    lines_px_scale: NDArray[np.float64] | None
    extras: dict[str, float] = field(default_factory=dict)


class Renderer:
    """Renders :class:`RenderResult` frames of ``pipe`` seen by ``camera`` in ``scene``.

    ``render(p_B, R, stamp_s)``: ``p_B`` world NED position of B [m], ``R`` body → world; the
    camera centre is ``p_C = p_B + R r_C`` and its optical axes are ``R R_body_from_optical``.
    Deterministic: the textures depend on ``scene.seed``; the noise on ``(seed, stamp_s)``.
    """

    def __init__(
        self,
        camera: CameraModel | None = None,
        scene: SceneParams | None = None,
        pipe: Pipeline | None = None,
        min_visible_fraction: float = 0.4,
        fully_in_view_margin_px: float = 16.0,
    ) -> None:
        self.camera = camera if camera is not None else CameraModel.default()
        self.scene = scene if scene is not None else SceneParams()
        self.pipe = pipe if pipe is not None else Pipeline()
        self.min_visible_fraction = float(min_visible_fraction)
        self.fully_in_view_margin_px = float(fully_in_view_margin_px)
        cam, sc = self.camera, self.scene
        W, H, s = cam.width, cam.height, sc.grid_step
        # coarse grid (one sample margin all round) of undistorted normalized ray directions
        self._gw = -(-W // s) + 2
        self._gh = -(-H // s) + 2
        us = (np.arange(self._gw) - 1) * s + (s - 1) / 2.0
        vs = (np.arange(self._gh) - 1) * s + (s - 1) / 2.0
        uu, vv = np.meshgrid(us, vs)
        xy = cam.normalize(np.column_stack([uu.ravel(), vv.ravel()]))
        self._p = xy  # (Ng, 3), z = 1
        self._uv_grid = np.column_stack([uu.ravel(), vv.ravel()])
        # vignetting (cos^4-like, relative) on the grid
        r2 = ((uu - cam.cx) ** 2 + (vv - cam.cy) ** 2) / (cam.cx**2 + cam.cy**2)
        self._vig = (1.0 - sc.vignetting * np.clip(r2, 0, 1.5)).ravel()
        self._up_size = (self._gw * s, self._gh * s)
        self._crop = (s, s)  # offset of the image inside the upsampled grid
        rng = np.random.default_rng(sc.seed)
        base = _floor_tile(sc, rng)
        self._floor_levels: list[NDArray[np.uint8]] = []
        lvl = base
        for _ in range(6):
            reps = _ATLAS_TEXELS // lvl.shape[0]
            atlas = np.tile((np.clip(lvl, 0, 1) * 255 + 0.5).astype(np.uint8), (reps, reps, 1))
            self._floor_levels.append(atlas)
            lvl = cv2.resize(lvl, (lvl.shape[1] // 2, lvl.shape[0] // 2),
                             interpolation=cv2.INTER_AREA)
        self._floor_mean = base.reshape(-1, 3).mean(axis=0)
        self._pipe_tex, self._pipe_len = _pipe_texture(sc, rng)
        self._pipe_mean = self._pipe_tex.reshape(-1, 3).mean(axis=0) / 255.0
        self._pipe_period = sc.joint_spacing if sc.joint_spacing > 0 else 3.0
        # noise pool (int16), sliced at a random offset each frame
        self._noise_pad = 61
        if sc.noise_sigma > 0:
            nz = np.round(rng.standard_normal((H + self._noise_pad, W + self._noise_pad, 3))
                          * sc.noise_sigma)
            nz = np.clip(nz, -255, 255)
            # positive and negative parts as uint8: two saturating uint8 ops are cheaper than int16
            self._noise: tuple[NDArray[np.uint8], NDArray[np.uint8]] | None = (
                np.maximum(nz, 0).astype(np.uint8), np.maximum(-nz, 0).astype(np.uint8))
        else:
            self._noise = None
        # water
        c0 = 0.08 + 1.2 * sc.turbidity
        self._c_water = c0 * np.array([1.1, 1.0, 1.8])  # B, G, R attenuation [1/m]
        self._neg_c_water = -self._c_water  # exp(-(d c)) == exp(d (-c)): negation is exact
        self._b_inf = np.asarray(sc.water_color) * (0.05 + 1.2 * sc.turbidity)
        self._lamps = np.asarray(sc.lamps_B, dtype=float).reshape(-1, 3)
        self._cos_cone = math.cos(math.radians(sc.lamp_cone_deg))
        # lamp units: normalise so that the floor 1.5 m below the lamps sees ~1
        self._lamp_unit = 1.5**2 / max(1, len(self._lamps))
        self._distorted = cam.has_distortion
        self._Kinv = np.linalg.inv(cam.K)
        if sc.motion_blur_px > 0:
            L = max(1, math.ceil(sc.motion_blur_px))
            k = np.zeros((2 * L + 1, 2 * L + 1), np.float32)
            a = math.radians(sc.motion_blur_angle_deg)
            for t in np.linspace(-sc.motion_blur_px / 2, sc.motion_blur_px / 2, 4 * L + 1):
                k[round(L + t * math.sin(a)), round(L + t * math.cos(a))] += 1.0
            self._blur_kernel: NDArray[np.float32] | None = k / k.sum()
        else:
            self._blur_kernel = None

    # ------------------------------------------------------------------ truth
    def ground_truth(self, p_B: ArrayLike, R: ArrayLike, stamp_s: float = 0.0) -> GroundTruth:
        """Exact borders for the pose (no image), see :class:`GroundTruth`."""
        Rm = np.asarray(R, dtype=float).reshape(3, 3)
        c = as_vec3(p_B, "p_B") + Rm @ self.camera.r_C
        return self._truth(c, Rm, float(stamp_s))

    def _truth(self, c: Vec3, Rm: Mat3, stamp_s: float) -> GroundTruth:
        cam = self.camera
        M = Rm @ cam.R_body_from_optical
        try:
            sil = silhouette(self.pipe, c, Rm)
        except GeometryError:
            return GroundTruth(True, False, np.zeros(2, bool), np.zeros(2), None, None, None,
                               math.nan, None, c, stamp_s)
        normals = sil.tangent_points_world / self.pipe.radius
        m_opt = -(normals @ M)  # rows: M^T (-n_i)
        vis = np.zeros(2, bool)
        length = np.zeros(2)
        ends_n = np.zeros((2, 2, 3))
        ends_px = np.zeros((2, 2, 2))
        for i in range(2):
            seg = self._clip_line(m_opt[i], m_opt[1 - i])
            if seg is not None:
                vis[i] = True
                ends_n[i, :, :2] = seg
                ends_n[i, :, 2] = 1.0
                ends_px[i] = self._project(seg)
                length[i] = float(np.linalg.norm(ends_px[i, 1] - ends_px[i, 0]))
        # vanishing point of the pipe direction in the image?
        U_opt = M.T @ self.pipe.direction
        vp_in = False
        if abs(U_opt[2]) > 1e-9:
            vp = U_opt[:2] / U_opt[2]
            uvp = self._project(vp[None, :])[0]
            vp_in = bool(-0.5 <= uvp[0] <= cam.width - 0.5 and -0.5 <= uvp[1] <= cam.height - 0.5)
        in_view = bool(vis.any()) or self._inside_covers_centre(m_opt)
        min_len = self.min_visible_fraction * min(cam.width, cam.height)
        fully = bool(vis.all() and np.all(length >= min_len) and not vp_in)
        if fully and self.fully_in_view_margin_px > 0:
            for i in range(2):
                seg = self._clip_line(m_opt[i], m_opt[1 - i], self.fully_in_view_margin_px)
                if seg is None:
                    fully = False
                    break
                px = self._project(seg)
                fully &= bool(np.linalg.norm(px[1] - px[0]) >= min_len)
        width = math.nan
        if vis.all():
            # width across the image centre along border 0's normal, in pixels (undistorted)
            l0 = m_opt[0] / np.hypot(m_opt[0, 0], m_opt[0, 1])
            l1 = m_opt[1] / np.hypot(m_opt[1, 0], m_opt[1, 1])
            mid = ends_n[:, :, :2].mean(axis=(0, 1))
            d0 = l0[:2] @ mid + l0[2]
            d1 = l1[:2] @ mid + l1[2]
            width = float(abs(d0 + d1) * cam.fx)
        both = bool(vis.all())
        return GroundTruth(
            in_view=in_view,
            fully_in_view=fully,
            borders_visible=vis,
            visible_length_px=length,
            lines_norm=m_opt,
            borders_norm=ends_n if both else None,
            borders_px=ends_px if both else None,
            width_px=width,
            silhouette=sil,
            p_C=c,
            stamp_s=stamp_s,
        )

    def _project(self, xy: NDArray[np.float64]) -> NDArray[np.float64]:
        """:meth:`CameraModel.project_normalized`, without its generic path for a pinhole lens."""
        if self._distorted:
            return self.camera.project_normalized(xy)
        cam = self.camera
        return np.stack([cam.fx * xy[:, 0] + cam.cx, cam.fy * xy[:, 1] + cam.cy], axis=1)

    def _inside_covers_centre(self, m_opt: NDArray[np.float64]) -> bool:
        p = np.array([0.0, 0.0, 1.0])
        return bool(np.all(m_opt @ p > 0))

    def _clip_line(
        self, m: NDArray[np.float64], other: NDArray[np.float64], inset: float = 0.0
    ) -> NDArray[np.float64] | None:
        """Visible segment ``(2, 2)`` (normalized) of line ``m·p = 0`` on the pipe's side.

        ``inset`` [px] shrinks the image rectangle (used for :attr:`GroundTruth.fully_in_view`).
        """
        cam = self.camera
        n2 = math.hypot(m[0], m[1])
        if n2 < 1e-12:
            return None
        nrm = m[:2] / n2
        p0 = -m[2] / n2 * nrm  # closest point to the principal ray
        w = np.array([-nrm[1], nrm[0]])
        if not self._distorted:
            # Liang-Barsky in pixels: u = cx + fx x, v = cy + fy y along p0 + lam w
            span = box_interval((
                (cam.cx + cam.fx * p0[0], cam.fx * w[0], -0.5 + inset, cam.width - 0.5 - inset),
                (cam.cy + cam.fy * p0[1], cam.fy * w[1], -0.5 + inset, cam.height - 0.5 - inset),
            ))
            if span is None:
                return None
            lo, hi = span
            # the pipe's half of the line: other . (p0 + lam w, 1) >= 0
            g0 = float(other[:2] @ p0 + other[2])
            g1 = float(other[:2] @ w)
            if abs(g1) < 1e-15:
                if g0 < 0:
                    return None
            elif g1 > 0:
                lo = max(lo, -g0 / g1)
            else:
                hi = min(hi, -g0 / g1)
            if not hi > lo:
                return None
            return np.array([p0 + lo * w, p0 + hi * w])
        half = math.hypot(cam.width, cam.height) / min(cam.fx, cam.fy)
        lam = np.linspace(-2.0 * half, 2.0 * half, 801)
        pts = p0[None, :] + lam[:, None] * w[None, :]
        P3 = np.column_stack([pts, np.ones(len(lam))])
        on_side = P3 @ other >= -1e-12  # the pipe's half of the line (beyond the vanishing point)
        uv = cam.project_normalized(pts)
        lo_u, hi_u = -0.5 + inset, cam.width - 0.5 - inset
        lo_v, hi_v = -0.5 + inset, cam.height - 0.5 - inset
        inside = (
            on_side
            & (uv[:, 0] >= lo_u) & (uv[:, 0] <= hi_u)
            & (uv[:, 1] >= lo_v) & (uv[:, 1] <= hi_v)
        )
        idx = np.flatnonzero(inside)
        if idx.size < 2:
            return None
        # refine the two ends by bisection between an inside and an outside sample
        ends = []
        for k, step in ((idx[0], -1), (idx[-1], 1)):
            a, b = lam[k], lam[k + step] if 0 <= k + step < lam.size else lam[k]
            for _ in range(16):
                mid = 0.5 * (a + b)
                q = p0 + mid * w
                uvq = cam.project_normalized(q[None, :])[0]
                ok = (
                    (np.append(q, 1.0) @ other >= -1e-12)
                    and lo_u <= uvq[0] <= hi_u
                    and lo_v <= uvq[1] <= hi_v
                )
                a, b = (mid, b) if ok else (a, mid)
            ends.append(p0 + a * w)
        return np.array(ends)

    # ------------------------------------------------------------------ image
    def render(self, p_B: ArrayLike, R: ArrayLike, stamp_s: float = 0.0) -> RenderResult:
        """Render the frame seen from body pose ``(p_B, R)``; see the module docstring.

        Raises :class:`RenderError` when the camera is below the floor or inside the pipe.
        """
        cam, sc, pipe = self.camera, self.scene, self.pipe
        Rm = np.asarray(R, dtype=float).reshape(3, 3)
        if not np.all(np.isfinite(Rm)):
            raise RenderError("R has non-finite entries")
        c = as_vec3(p_B, "p_B") + Rm @ cam.r_C
        n = pipe.floor_normal
        r = pipe.radius
        u = pipe.direction
        height = r - float(n @ c)  # camera height above the floor
        if height <= 1e-3:
            raise RenderError(f"camera is {height:.3g} m above the floor (must be above it)")
        if pipe.distance_to_axis(c) <= r * 1.001:
            raise RenderError("camera is inside the pipe")
        truth = self._truth(c, Rm, float(stamp_s))
        M = Rm @ cam.R_body_from_optical  # world <- optical
        s = sc.grid_step
        W, H = cam.width, cam.height
        gw, gh = self._gw, self._gh
        d = self._p @ M.T  # (Ng, 3) world ray directions (not unit), p = (x, y, 1)
        dlen = np.linalg.norm(d, axis=1)
        e_up = -n
        e_side = E2
        lamps_w = (c - Rm @ cam.r_C)[None, :] + self._lamps @ Rm.T
        axis_w = Rm[:, 2]  # lamp axis (+z_B) in world
        A_f, B = self._floor_light(c, d, dlen, n, height, lamps_w, axis_w, e_side, e_up, u, r)
        # ---- signed distances [px] to the two borders (inside > 0)
        if truth.lines_norm is not None:
            m_opt = truth.lines_norm
            scale = np.hypot(m_opt[:, 0] / cam.fx, m_opt[:, 1] / cam.fy)
            sd = (self._p @ m_opt.T) / scale[None, :]
        else:
            sd = np.full((d.shape[0], 2), -1e4)
        sd = np.clip(sd, -1e4, 1e4)
        inside_g = (sd[:, 0] > -2 * s) & (sd[:, 1] > -2 * s)
        pipe_visible = bool(np.any(inside_g))
        # ---- where the pipe's terms are needed: the grid samples under the image windows that
        # composite the pipe (with the support of the bilinear upsampling) and, for the auto
        # exposure, every sample the pipe covers in part; elsewhere they are never read
        bands = self._pipe_bands(inside_g.reshape(gh, gw)) if pipe_visible else []
        crops = [self._grid_crop(b) for b in bands]
        cov_g = None
        if sc.auto_exposure:
            cov_g = np.clip(sd[:, 0] + 0.5, 0, 1) * np.clip(sd[:, 1] + 0.5, 0, 1)
        need = np.zeros((gh, gw), bool)
        for i0, i1, j0, j1 in crops:
            need[i0:i1, j0:j1] = True
        need = need.ravel()
        if cov_g is not None:
            need |= cov_g > 0
        idx = np.flatnonzero(need)
        # ---- exposure
        vig = self._vig
        Af = A_f * self._lamp_unit * vig[:, None]
        Bv = B * vig[:, None]
        if idx.size:
            A_p, ns, nu, X_p = self._pipe_light(idx, c, d, dlen, lamps_w, axis_w, e_side, e_up, r)
            Ap = A_p * self._lamp_unit * vig[idx, None]
        if cov_g is not None:
            est = (1 - cov_g)[:, None] * Af * self._floor_mean[None, :]
            if idx.size:
                est[idx] += cov_g[idx, None] * Ap * self._pipe_mean[None, :]
            est += Bv
            gain = sc.exposure_target / max(float(est.mean()), 1e-6)
            gain = float(np.clip(gain, 0.02, 200.0))
        else:
            gain = sc.exposure
        # multipliers as uint8 with 128 = gain 1, backscatter as uint8 DN
        Af_u8 = np.clip(Af * gain * 128.0, 0, 255).astype(np.uint8).reshape(gh, gw, 3)
        B_u8 = np.clip(Bv * gain * 255.0, 0, 255).astype(np.uint8).reshape(gh, gw, 3)
        size = self._up_size
        ox, oy = self._crop
        crop = (slice(oy, oy + H), slice(ox, ox + W))
        Af_full = cv2.resize(Af_u8, size, interpolation=cv2.INTER_LINEAR)[crop]
        B_full = cv2.resize(B_u8, size, interpolation=cv2.INTER_LINEAR)[crop]
        # ---- floor albedo by a homography from the right mip level
        floor_img = self._floor_albedo(c, M, height, u, n)
        img = cv2.multiply(floor_img, Af_full, scale=1.0 / 128.0)
        if bands:
            Ap_u8 = np.zeros((gh * gw, 3), np.uint8)
            Ap_u8[idx] = np.clip(Ap * gain * 128.0, 0, 255).astype(np.uint8)
            Ap_u8 = Ap_u8.reshape(gh, gw, 3)
            theta = np.arctan2(ns, nu)  # 0 on top
            s_ax = X_p @ u
            s0 = math.floor(float(c @ u) / self._pipe_period) * self._pipe_period
            tex_x = (s_ax - s0) / _PIPE_DS_M + 0.5 * self._pipe_tex.shape[1] - 0.5
            tex_y = (theta + math.pi) / (2 * math.pi) * _PIPE_NTHETA - 0.5
            tx2 = np.zeros((gh * gw, 2), np.float32)
            tx2[idx] = np.stack([tex_x, tex_y], axis=1).astype(np.float32)
            tx2 = tx2.reshape(gh, gw, 2)
            sd2 = sd.astype(np.float32).reshape(gh, gw, 2)
            for (y0, y1, x0, x1), (i0, i1, j0, j1) in zip(bands, crops, strict=True):
                # the window of the full-size bilinear upsampling, from the grid crop only
                # (exactly the same samples and weights: the scale is the integer grid_step)
                up = ((j1 - j0) * s, (i1 - i0) * s)
                win = (slice(y0 + oy - i0 * s, y1 + oy - i0 * s),
                       slice(x0 + ox - j0 * s, x1 + ox - j0 * s))
                sdw = cv2.resize(sd2[i0:i1, j0:j1], up, interpolation=cv2.INTER_LINEAR)[win]
                mw = cv2.resize(tx2[i0:i1, j0:j1], up, interpolation=cv2.INTER_LINEAR)[win]
                apw = cv2.resize(Ap_u8[i0:i1, j0:j1], up, interpolation=cv2.INTER_LINEAR)[win]
                cov = np.clip(sdw[:, :, 0] + 0.5, 0.0, 1.0)
                cov *= np.clip(sdw[:, :, 1] + 0.5, 0.0, 1.0)
                alb = cv2.remap(self._pipe_tex, mw, None, cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REPLICATE)
                pimg = cv2.multiply(alb, apw, scale=1.0 / 128.0)
                img[y0:y1, x0:x1] = cv2.blendLinear(img[y0:y1, x0:x1], pimg, 1.0 - cov, cov)
        img = cv2.add(img, B_full)
        if self._blur_kernel is not None:
            img = cv2.filter2D(img, -1, self._blur_kernel, borderType=cv2.BORDER_REFLECT)
        if self._noise is not None:
            key = round(float(stamp_s) * 1e6) & 0xFFFFFFFF
            fr = np.random.default_rng([sc.seed & 0xFFFFFFFF, key])
            oy_, ox_ = fr.integers(0, self._noise_pad, 2)
            win = (slice(oy_, oy_ + H), slice(ox_, ox_ + W))
            img = cv2.subtract(cv2.add(img, self._noise[0][win]), self._noise[1][win])
        if sc.jpeg_quality:
            fmt, data = encode_compressed(img, "jpeg", quality=sc.jpeg_quality)
            img = decode_compressed(fmt, data)
        return RenderResult(image=np.ascontiguousarray(img), truth=truth)

    def _floor_light(
        self, c: Vec3, d: NDArray[np.float64], dlen: NDArray[np.float64], n: Vec3, height: float,
        lamps_w: NDArray[np.float64], axis_w: Vec3, e_side: Vec3, e_up: Vec3, u: Vec3, r: float,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Floor lighting ``A_f`` and backscatter ``B`` (each ``(Ng, 3)``) on the coarse grid.

        ``A_f = (Σ_lamps g_L e^{−c d_L} + ambient · occlusion) e^{−c d_cam}`` (0 where the ray
        misses the floor), ``g_L`` = cone × Lambert / d_L² × shadow; ``B = B∞ (1 − e^{−c d_cam})``.
        """
        sc = self.scene
        ncw = self._neg_c_water
        nd = d @ n
        hit_f = nd > 1e-6
        t_f = np.where(hit_f, height / np.where(hit_f, nd, 1.0), 1e3)
        X_f = c[None, :] + t_f[:, None] * d
        range_f = np.minimum(t_f * dlen, 1e3)
        xs, xu = X_f @ e_side, X_f @ e_up  # floor point in the pipe's cross-section
        atten_lamp_f = np.zeros((d.shape[0], 3))
        neg_axis = -axis_w
        for L in lamps_w:
            v = L[None, :] - X_f
            dist = np.linalg.norm(v, axis=1)
            vn = v / dist[:, None]
            cos_i = np.clip(vn @ e_up, 0.0, 1.0)
            spot = self._spot(vn @ neg_axis)
            g = spot * cos_i / (dist * dist)
            if sc.shadows:
                g = g * self._shadow(xs, xu, L, e_side, e_up, r)
            atten_lamp_f += g[:, None] * _exp_outer(dist, ncw)
        # ambient with occlusion by the pipe near its contact line
        dax = np.hypot(xs, xu)
        ao = 1.0 - 0.6 * np.clip(r / np.maximum(dax, r), 0, 1) ** 2
        amb_f = sc.ambient * ao
        T_cam_f = _exp_outer(range_f, ncw)  # (Ng, 3)
        A_f = (atten_lamp_f + amb_f[:, None]) * T_cam_f
        A_f[~hit_f] = 0.0
        B = self._b_inf[None, :] * (1.0 - T_cam_f)
        return A_f, B

    def _pipe_light(
        self, idx: NDArray[np.intp], c: Vec3, d: NDArray[np.float64], dlen: NDArray[np.float64],
        lamps_w: NDArray[np.float64], axis_w: Vec3, e_side: Vec3, e_up: Vec3, r: float,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64],
               NDArray[np.float64]]:
        """Pipe lighting ``A_p`` ``(k, 3)`` at grid samples ``idx``, with ``ns``, ``nu``, ``X_p``.

        ``ns``, ``nu``: the surface normal's components in the pipe's cross-section; ``X_p``
        ``(k, 3)``: the surface point hit [m, world].

        Ray–cylinder intersection in the cross-section (clamped to the tangent for misses),
        Lambert + a Blinn specular lobe (exponent 30) per lamp, ambient brighter on the top.
        """
        sc = self.scene
        ncw = self._neg_c_water
        cs, cu = float(c @ e_side), float(c @ e_up)
        ds_, du_ = (d @ e_side)[idx], (d @ e_up)[idx]
        d = d[idx]
        a = ds_ * ds_ + du_ * du_
        a = np.maximum(a, 1e-12)
        b = cs * ds_ + cu * du_
        cc = cs * cs + cu * cu - r * r
        disc = np.maximum(b * b - a * cc, 0.0)
        t_p = np.maximum((-b - np.sqrt(disc)) / a, 1e-6)
        ps = cs + t_p * ds_
        pu = cu + t_p * du_
        pn = np.maximum(np.hypot(ps, pu), 1e-9)
        ns, nu = ps / pn, pu / pn
        X_p = c[None, :] + t_p[:, None] * d
        N_p = ns[:, None] * e_side[None, :] + nu[:, None] * e_up[None, :]
        range_p = t_p * dlen[idx]
        view = (c[None, :] - X_p) / range_p[:, None]
        atten_lamp_p = np.zeros((idx.size, 3))
        neg_axis = -axis_w
        for L in lamps_w:
            v = L[None, :] - X_p
            dist = np.linalg.norm(v, axis=1)
            vn = v / dist[:, None]
            cos_i = np.clip(np.sum(vn * N_p, axis=1), 0.0, 1.0)
            spot = self._spot(vn @ neg_axis)
            hv = vn + view
            hv /= np.maximum(np.linalg.norm(hv, axis=1), 1e-9)[:, None]
            spec = 0.25 * np.clip(np.sum(hv * N_p, axis=1), 0.0, 1.0) ** 30 * (cos_i > 0)
            g = spot * (cos_i + spec) / (dist * dist)
            atten_lamp_p += g[:, None] * _exp_outer(dist, ncw)
        amb_p = sc.ambient * (0.55 + 0.45 * nu)
        A_p = (atten_lamp_p + amb_p[:, None]) * _exp_outer(range_p, ncw)
        return A_p, ns, nu, X_p

    def _grid_crop(self, band: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
        """Grid rows/cols ``(i0, i1, j0, j1)`` read when upsampling image window ``band``.

        ``band = (y0, y1, x0, x1)`` in image pixels.

        The upsampled pixel ``X`` (image pixel + the one-sample margin ``grid_step``) interpolates
        between grid samples ``⌊(X − s/2) / s⌋`` and the next one (clamped at the grid's edge).
        """
        s = self.scene.grid_step
        y0, y1, x0, x1 = band
        ox, oy = self._crop
        i0 = max(0, (y0 + oy - s // 2) // s)
        i1 = min(self._gh, (y1 - 1 + oy - s // 2) // s + 2)
        j0 = max(0, (x0 + ox - s // 2) // s)
        j1 = min(self._gw, (x1 - 1 + ox - s // 2) // s + 2)
        return i0, i1, j0, j1

    def _pipe_bands(
        self, ins: NDArray[np.bool_], rows: int = 48
    ) -> list[tuple[int, int, int, int]]:
        """Image windows ``(y0, y1, x0, x1)`` (bands of ``rows`` rows) that contain the pipe.

        ``ins`` is the coarse-grid mask of samples within two grid steps of the silhouette.
        """
        cam, s = self.camera, self.scene.grid_step
        out = []
        for y0 in range(0, cam.height, rows):
            y1 = min(cam.height, y0 + rows)
            j0 = max(0, (y0 // s) + 1 - 2)
            j1 = min(ins.shape[0], (y1 // s) + 1 + 3)
            cols = np.flatnonzero(ins[j0:j1].any(axis=0))
            if cols.size == 0:
                continue
            x0 = max(0, (int(cols[0]) - 2) * s)
            x1 = min(cam.width, (int(cols[-1]) + 1) * s)
            if x1 > x0:
                out.append((y0, y1, x0, x1))
        return out

    def _spot(self, cos_a: NDArray[np.float64]) -> NDArray[np.float64]:
        """Smooth lamp cone: 1 on the axis, 0 beyond the cone half-angle."""
        x = np.clip((cos_a - self._cos_cone) / (1.0 - self._cos_cone), 0.0, 1.0)
        return x * x * (3.0 - 2.0 * x)

    @staticmethod
    def _shadow(
        xs: NDArray[np.float64], xu: NDArray[np.float64], L: Vec3, e_side: Vec3, e_up: Vec3,
        r: float,
    ) -> NDArray[np.float64]:
        """Soft shadow factor of the pipe on floor points ``(xs, xu)`` lit by lamp ``L``.

        ``xs``, ``xu``: the points' components along ``e_side`` and ``e_up`` (cross-section).
        """
        ls, lu = float(L @ e_side), float(L @ e_up)
        vs, vu = ls - xs, lu - xu
        vv = np.maximum(vs * vs + vu * vu, 1e-12)
        t = np.clip(-(xs * vs + xu * vu) / vv, 0.0, 1.0)
        dmin = np.hypot(xs + t * vs, xu + t * vu)
        # penumbra grows with the distance from the occluder to the floor point
        pen = 0.01 + 0.08 * t * np.sqrt(vv)
        x = np.clip((dmin - r) / pen + 0.5, 0.0, 1.0)
        return 0.25 + 0.75 * x * x * (3.0 - 2.0 * x)

    def _floor_albedo(
        self, c: Vec3, M: Mat3, height: float, u: Vec3, n: Vec3
    ) -> NDArray[np.uint8]:
        """Floor texture warped into the image (uint8 BGR), mip level from the pixel footprint."""
        cam = self.camera
        # the floor point seen at the image centre (or the nadir when the centre misses the floor)
        dc = M[:, 2]
        ndc = float(n @ dc)
        X_c = c + (height / ndc) * dc if ndc > 0.2 else c + height * n
        rng_c = float(np.linalg.norm(X_c - c))
        foot = rng_c / cam.fx  # [m] a pixel at the image centre
        level = min(max(math.ceil(math.log2(max(foot, 1e-9) / _TEX_BASE_M) - 0.2), 0),
                    len(self._floor_levels) - 1)
        texel = _TEX_BASE_M * 2**level
        atlas = self._floor_levels[level]
        side = E2
        nM = M.T @ n
        uM = M.T @ u
        sM = M.T @ side
        # homogeneous floor coordinates (a, b, 1) ∝ G p for p = (x, y, 1)
        k = height  # r - n.c
        G = np.stack([float(u @ c) * nM + k * uM, float(side @ c) * nM + k * sM, nM])
        # texel origin: whole texture periods, so that the view centre is near the atlas centre
        tile_m = _TILE_TEXELS * _TEX_BASE_M
        a0 = math.floor(float(u @ X_c) / tile_m + 0.5) * tile_m
        b0 = math.floor(float(side @ X_c) / tile_m + 0.5) * tile_m
        half = 0.5 * atlas.shape[0]
        T = np.array([[1.0 / texel, 0.0, half - a0 / texel - 0.5],
                      [0.0, 1.0 / texel, half - b0 / texel - 0.5],
                      [0.0, 0.0, 1.0]])
        Hm = T @ G @ self._Kinv  # texel (col = a, row = b) <- pixel
        if self._distorted:
            uv = self._full_pixel_rays()
            q = uv @ (T @ G).T
            wq = np.where(np.abs(q[:, 2]) < 1e-12, 1e-12, q[:, 2])
            mx = (q[:, 0] / wq).astype(np.float32).reshape(cam.height, cam.width)
            my = (q[:, 1] / wq).astype(np.float32).reshape(cam.height, cam.width)
            return cv2.remap(atlas, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return cv2.warpPerspective(
            atlas, Hm, (cam.width, cam.height),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE,
        )

    def _full_pixel_rays(self) -> NDArray[np.float64]:
        if not hasattr(self, "_full_rays"):
            cam = self.camera
            uu, vv = np.meshgrid(np.arange(cam.width, dtype=float), np.arange(cam.height,
                                                                                dtype=float))
            self._full_rays = cam.normalize(np.column_stack([uu.ravel(), vv.ravel()]))
        return self._full_rays
