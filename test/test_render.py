"""Renderer: exact ground truth against the silhouette, the silhouette drawn where the truth says,
determinism, scene validation, and the poses it refuses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline_servo.geometry import euler_to_R
from pipeline_servo.sim.pipe_geometry import Pipeline, silhouette
from pipeline_servo.vision.camera import CameraModel
from pipeline_servo.vision.render import Renderer, RenderError, SceneParams

FLAT = {"floor": "tiles", "grout_width": 0.0, "noise_sigma": 0.0, "coating_contrast": 0.0,
        "marine_growth": 0.0, "joint_spacing": 0.0, "turbidity": 0.0, "vignetting": 0.0,
        "pipe_color": (0.9, 0.9, 0.9), "shadows": False}


def _pose(height=1.0, lateral=0.0, roll=0.0, pitch=0.0, yaw=0.0, pipe=None):
    pipe = pipe or Pipeline()
    return np.array([0.2, lateral, pipe.radius - height]), euler_to_R(roll, pitch, yaw)


@pytest.fixture(scope="module")
def flat_renderer():
    return Renderer(CameraModel.default(), SceneParams(**FLAT), Pipeline())


@pytest.mark.parametrize("floor", ["sand", "gravel", "tiles"])
def test_image_format_and_determinism(floor):
    r = Renderer(scene=SceneParams(floor=floor, seed=3))
    p, R = _pose(1.2, 0.1, 0.05, -0.1, 0.3)
    a = r.render(p, R, stamp_s=1.0).image
    assert a.shape == (480, 640, 3) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, r.render(p, R, stamp_s=1.0).image)
    np.testing.assert_array_equal(a, Renderer(scene=SceneParams(floor=floor, seed=3)).render(
        p, R, stamp_s=1.0).image)
    b = r.render(p, R, stamp_s=1.5).image  # other noise
    assert np.any(a != b)
    assert 20 < float(a.mean()) < 230


@pytest.mark.parametrize(
    "pose",
    [(1.5, 0.0, 0, 0, 0), (2.5, 0.4, 0.1, -0.2, 0.7), (1.2, 0.55, -0.1, 0.2, -1.3),
     (4.0, 1.0, 0.2, 0.1, 1.0)],
)
def test_truth_lines_are_the_silhouette(pose):
    # body-frame heights; the camera sits 0.5 m below and 0.5 m ahead of B (r_C)
    pipe = Pipeline(slope=0.05)
    cam = CameraModel.default(r_C=(0.5, 0.0, 0.5))
    r = Renderer(cam, SceneParams(noise_sigma=0.0), pipe)
    p, R = _pose(*pose, pipe=pipe)
    t = r.render(p, R).truth
    c = p + R @ cam.r_C
    np.testing.assert_allclose(t.p_C, c)
    sil = silhouette(pipe, c, R)
    assert t.fully_in_view and t.borders_norm is not None and t.lines_norm is not None
    for i in range(2):
        y1, y2 = t.borders_norm[i]
        np.testing.assert_allclose([y1[2], y2[2]], 1.0)
        h = np.cross(cam.optical_to_camera(y1), cam.optical_to_camera(y2))
        h /= np.linalg.norm(h)
        assert abs(abs(float(h @ sil.h[i])) - 1.0) < 1e-9  # same plane as the exact border i
        np.testing.assert_allclose(t.lines_norm[i] @ y1, 0.0, atol=1e-12)
        # the end points lie on the image boundary (the visible chord)
        uv = cam.project_normalized(t.borders_norm[i])
        on_edge = (np.isclose(uv[:, 0], -0.5) | np.isclose(uv[:, 0], 639.5)
                   | np.isclose(uv[:, 1], -0.5) | np.isclose(uv[:, 1], 479.5))
        assert on_edge.all()
    # the axis is on the inside of both lines
    axis_dir = cam.camera_to_optical(R.T @ (np.array([c[0], 0.0, 0.0]) - c))
    assert np.all(t.lines_norm @ (axis_dir / axis_dir[2]) > 0)


def test_silhouette_is_drawn_at_the_truth_with_subpixel_accuracy(flat_renderer):
    # vertical pipe, camera looking straight down, uniform colours: the 50 % crossing of the
    # intensity across each border must lie on the true line
    for lateral in (0.0, 0.037, -0.061):
        p, R = _pose(1.0, lateral)
        res = flat_renderer.render(p, R)
        img = res.image[:, :, 1].astype(float)
        cam = flat_renderer.camera
        for m in res.truth.lines_norm:
            # vertical line: x = -m2/m0 in normalized coordinates
            u_true = cam.fx * (-m[2] / m[0]) + cam.cx
            inside = 1.0 if m[0] > 0 else -1.0  # m·p grows with x when m0 > 0
            row = img[200:280].mean(axis=0)
            u0 = round(u_true)
            a = row[u0 - 6:u0 - 3] if inside > 0 else row[u0 + 4:u0 + 7]
            b = row[u0 + 4:u0 + 7] if inside > 0 else row[u0 - 6:u0 - 3]
            lo, hi = float(np.mean(a)), float(np.mean(b))  # outside, inside
            assert abs(hi - lo) > 20
            mid = 0.5 * (lo + hi)
            xs = np.arange(u0 - 3, u0 + 4)
            vals = row[xs]
            s = np.sign(vals - mid)
            k = int(np.flatnonzero(s[:-1] != s[1:])[0])
            u_cross = xs[k] + (mid - vals[k]) / (vals[k + 1] - vals[k])
            assert abs(u_cross - u_true) < 0.35, (lateral, u_cross, u_true)


def test_no_pipe_and_partial_views():
    r = Renderer(scene=SceneParams(noise_sigma=0.0))
    p, R = _pose(1.0, 3.0)
    t = r.render(p, R).truth
    assert not t.in_view and not t.fully_in_view and t.borders_norm is None
    # one border in view only
    half = 1.0 * math.tan(math.radians(27.5))
    p, R = _pose(1.0, half + 0.02)
    t = r.render(p, R).truth
    assert t.in_view and not t.fully_in_view
    assert t.borders_visible.sum() == 1 and t.borders_norm is None


def test_truth_with_lens_distortion_round_trips():
    cam = CameraModel.default(D=(-0.2, 0.05, 0.001, 0.0, 0.0))
    r = Renderer(cam, SceneParams(noise_sigma=0.0))
    p, R = _pose(1.5, 0.1, 0.0, 0.1, 0.4)
    res = r.render(p, R)
    t = res.truth
    assert t.borders_px is not None
    np.testing.assert_allclose(cam.normalize(t.borders_px.reshape(-1, 2)),
                               t.borders_norm.reshape(-1, 3), atol=1e-8)
    assert res.image.shape == (480, 640, 3)


def test_options_change_the_image():
    p, R = _pose(1.2, 0.05, 0.0, 0.0, 0.2)
    base = Renderer(scene=SceneParams(noise_sigma=0.0)).render(p, R).image
    for kw in ({"jpeg_quality": 50}, {"motion_blur_px": 6.0, "motion_blur_angle_deg": 30.0},
               {"turbidity": 0.9}, {"floor": "gravel"}):
        img = Renderer(scene=SceneParams(noise_sigma=0.0, **kw)).render(p, R).image
        assert float(np.mean(np.abs(img.astype(int) - base))) > 0.5, kw
    murky = Renderer(scene=SceneParams(noise_sigma=0.0, turbidity=1.0)).render(p, R).image
    assert murky[:, :, 1].std() < 0.5 * base[:, :, 1].std()  # backscatter washes out contrast


def test_refused_poses():
    r = Renderer()
    with pytest.raises(RenderError):
        r.render(np.array([0.0, 0.5, 0.2]), np.eye(3))  # below the floor
    with pytest.raises(RenderError):
        r.render(np.array([0.0, 0.0, 0.0]), np.eye(3))  # inside the pipe
    with pytest.raises(RenderError):
        r.render(np.array([0.0, 0.0, -1.0]), np.full((3, 3), np.nan))


@pytest.mark.parametrize(
    "kw",
    [{"floor": "mud"}, {"turbidity": 1.5}, {"noise_sigma": -1.0}, {"jpeg_quality": 101},
     {"grid_step": 5}, {"pipe_color": (1.2, 0.0, 0.0)}, {"joint_spacing": 0.2},
     {"lamp_cone_deg": 5.0}],
)
def test_scene_validation(kw):
    with pytest.raises(RenderError):
        SceneParams(**kw)


# ---------------------------------------------------------------- fast path == reference path
# The renderer evaluates the pipe's lighting only at the coarse-grid samples it needs and
# upsamples only the image windows that show the pipe. The reference below is the plain path:
# every term on the whole grid, every map upsampled to the full image. The images must be equal
# to the last bit (committed sample bags and the detector benchmark depend on them).
def _reference_image(rd: Renderer, p_B, R, stamp_s: float) -> np.ndarray:
    import cv2

    from pipeline_servo.geometry import E2
    from pipeline_servo.vision import render as rmod

    cam, sc, pipe = rd.camera, rd.scene, rd.pipe
    R = np.asarray(R, float)
    c = np.asarray(p_B, float) + R @ cam.r_C
    n, r, u = pipe.floor_normal, pipe.radius, pipe.direction
    height = r - float(n @ c)
    truth = rd._truth(c, R, stamp_s)
    M = R @ cam.R_body_from_optical
    s, W, H, gw, gh = sc.grid_step, cam.width, cam.height, rd._gw, rd._gh
    d = rd._p @ M.T
    dlen = np.linalg.norm(d, axis=1)
    lamps_w = (c - R @ cam.r_C)[None, :] + rd._lamps @ R.T
    A_f, B = rd._floor_light(c, d, dlen, n, height, lamps_w, R[:, 2], E2, -n, u, r)
    everywhere = np.arange(d.shape[0])
    A_p, ns, nu, X_p = rd._pipe_light(everywhere, c, d, dlen, lamps_w, R[:, 2], E2, -n, r)
    if truth.lines_norm is not None:
        m = truth.lines_norm
        sd = (rd._p @ m.T) / np.hypot(m[:, 0] / cam.fx, m[:, 1] / cam.fy)[None, :]
    else:
        sd = np.full((d.shape[0], 2), -1e4)
    sd = np.clip(sd, -1e4, 1e4)
    inside_g = (sd[:, 0] > -2 * s) & (sd[:, 1] > -2 * s)
    lu = 1.5**2 / max(1, len(lamps_w))
    Af, Ap, Bv = (A_f * lu * rd._vig[:, None], A_p * lu * rd._vig[:, None],
                  B * rd._vig[:, None])
    gain = sc.exposure
    if sc.auto_exposure:
        cov_g = np.clip(sd[:, 0] + 0.5, 0, 1) * np.clip(sd[:, 1] + 0.5, 0, 1)
        est = ((1 - cov_g)[:, None] * Af * rd._floor_mean[None, :]
               + cov_g[:, None] * Ap * rd._pipe_mean[None, :] + Bv)
        gain = float(np.clip(sc.exposure_target / max(float(est.mean()), 1e-6), 0.02, 200.0))

    def up(a, dtype=np.uint8, k=255.0):
        g = np.clip(a * gain * k, 0, 255).astype(np.uint8) if dtype == np.uint8 else a
        g = g.astype(dtype).reshape(gh, gw, -1)
        return cv2.resize(g, (gw * s, gh * s), interpolation=cv2.INTER_LINEAR)[s:s + H, s:s + W]

    img = cv2.multiply(rd._floor_albedo(c, M, height, u, n), up(Af, k=128.0), scale=1 / 128)
    if inside_g.any():
        tex_x = ((X_p @ u - math.floor(float(c @ u) / rd._pipe_period) * rd._pipe_period)
                 / rmod._PIPE_DS_M + 0.5 * rd._pipe_tex.shape[1] - 0.5)
        tex_y = (np.arctan2(ns, nu) + math.pi) / (2 * math.pi) * rmod._PIPE_NTHETA - 0.5
        sd_up = up(sd, np.float32)
        maps = up(np.stack([tex_x, tex_y], axis=1), np.float32)
        Ap_full = up(Ap, k=128.0)
        for y0, y1, x0, x1 in rd._pipe_bands(inside_g.reshape(gh, gw)):
            w = (slice(y0, y1), slice(x0, x1))
            cov = np.clip(sd_up[w][:, :, 0] + 0.5, 0.0, 1.0)
            cov *= np.clip(sd_up[w][:, :, 1] + 0.5, 0.0, 1.0)
            alb = cv2.remap(rd._pipe_tex, np.ascontiguousarray(maps[w]), None, cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_REPLICATE)
            pimg = cv2.multiply(alb, Ap_full[w], scale=1 / 128)
            img[w] = cv2.blendLinear(img[w], pimg, 1.0 - cov, cov)
    img = cv2.add(img, up(Bv))
    if rd._blur_kernel is not None:
        img = cv2.filter2D(img, -1, rd._blur_kernel, borderType=cv2.BORDER_REFLECT)
    if rd._noise is not None:
        fr = np.random.default_rng([sc.seed & 0xFFFFFFFF, round(stamp_s * 1e6) & 0xFFFFFFFF])
        oy, ox = fr.integers(0, rd._noise_pad, 2)
        w = (slice(oy, oy + H), slice(ox, ox + W))
        img = cv2.subtract(cv2.add(img, rd._noise[0][w]), rd._noise[1][w])
    if sc.jpeg_quality:
        from pipeline_servo.vision.image_codec import decode_compressed, encode_compressed

        img = decode_compressed(*encode_compressed(img, "jpeg", quality=sc.jpeg_quality))
    return img


_FAST_SCENES = [
    {"floor": "sand"},
    {"floor": "gravel", "turbidity": 0.9, "noise_sigma": 8.0, "jpeg_quality": 70},
    {"floor": "tiles", "motion_blur_px": 5.0, "motion_blur_angle_deg": 30.0, "turbidity": 0.0},
    {"floor": "sand", "shadows": False, "auto_exposure": False, "exposure": 2.0, "grid_step": 4},
    {"floor": "tiles", "marine_growth": 0.0, "joint_spacing": 0.0, "grid_step": 16},
    {"floor": "sand", "grid_step": 2, "noise_sigma": 0.0},
]
_FAST_POSES = [(1.2, 0.1, 0.05, -0.1, 0.3), (1.5, 0.0, 0, 0, 0), (2.5, 0.4, 0.1, -0.2, 0.7),
               (0.6, 0.2, -0.2, 0.15, -1.3), (1.0, 3.0, 0, 0, 0), (1.0, 0.53, 0, 0, 0.1),
               (0.35, 0.0, 0.0, 0.3, 0.5)]


@pytest.mark.parametrize("size", [(640, 480), (320, 240), (320, 240, "distorted"), (200, 130)])
@pytest.mark.parametrize("scene", range(len(_FAST_SCENES)))
def test_fast_path_is_bit_identical_to_the_reference(size, scene):
    D = (-0.2, 0.05, 0.001, 0.0, 0.0) if "distorted" in size else (0.0,) * 5
    cam = CameraModel.default(width=size[0], height=size[1], D=D, r_C=(0.3, 0.0, 0.2))
    pipe = Pipeline(slope=0.05 * (scene % 2))
    rd = Renderer(cam, SceneParams(seed=5, **_FAST_SCENES[scene]), pipe)
    n_pipe = 0
    for k, pose in enumerate(_FAST_POSES):
        p, R = _pose(*pose, pipe=pipe)
        res = rd.render(p, R, stamp_s=0.3 * k)
        n_pipe += res.truth.in_view
        np.testing.assert_array_equal(res.image, _reference_image(rd, p, R, 0.3 * k))
    assert 0 < n_pipe < len(_FAST_POSES)  # frames with and without the pipe


@pytest.mark.parametrize("s", [2, 4, 8, 16])
def test_grid_crop_upsampling_equals_the_full_upsampling(s):
    import cv2

    rng = np.random.default_rng(s)
    cam = CameraModel.default(width=317, height=229)
    rd = Renderer(cam, SceneParams(grid_step=s, noise_sigma=0.0, floor="tiles"))
    gw, gh = rd._gw, rd._gh
    grids = [rng.integers(0, 256, (gh, gw, 3), dtype=np.uint8),
             (100 * rng.standard_normal((gh, gw, 2))).astype(np.float32)]
    for g in grids:
        full = cv2.resize(g, (gw * s, gh * s), interpolation=cv2.INTER_LINEAR)[s:, s:]
        for _ in range(40):
            y0, x0 = int(rng.integers(0, cam.height - 1)), int(rng.integers(0, cam.width - 1))
            y1, x1 = int(rng.integers(y0 + 1, cam.height + 1)), int(rng.integers(x0 + 1,
                                                                                 cam.width + 1))
            i0, i1, j0, j1 = rd._grid_crop((y0, y1, x0, x1))
            part = cv2.resize(g[i0:i1, j0:j1], ((j1 - j0) * s, (i1 - i0) * s),
                              interpolation=cv2.INTER_LINEAR)
            oy, ox = s - i0 * s, s - j0 * s
            np.testing.assert_array_equal(part[y0 + oy:y1 + oy, x0 + ox:x1 + ox],
                                          full[y0:y1, x0:x1])


def test_bench_render_writes_its_table(tmp_path):
    import json

    from pipeline_servo.tools import bench_render

    assert bench_render.main(["--frames", "2", "--sizes", "96x72", "--out", str(tmp_path)]) == 0
    rows = json.loads((tmp_path / "bench_render.json").read_text())["rows"]
    assert [r["size"] for r in rows] == ["96x72"] and rows[0]["frames"] == 6
    assert rows[0]["render_median_ms"] > 0 and rows[0]["ratio_median"] > 0
    assert "| 96x72 | 6 |" in (tmp_path / "bench_render.md").read_text()
    assert bench_render.main(["--sizes", "640by480"]) == 2
    assert bench_render.main(["--frames", "0"]) == 2


@pytest.mark.parametrize("D", [(0.0,) * 5, (-0.2, 0.05, 0.001, 0.0, 0.0)])
def test_truth_projection_is_the_camera_projection(D):
    cam = CameraModel.default(D=D)
    xy = np.random.default_rng(1).uniform(-0.8, 0.8, (500, 2))
    np.testing.assert_array_equal(Renderer(cam, SceneParams(floor="tiles"))._project(xy),
                                  cam.project_normalized(xy))


def _edge_offset(gray: np.ndarray, cam: CameraModel, m: np.ndarray, ends: np.ndarray) -> float:
    """Offset [px] of the steepest step across truth line ``m`` from the line (+ = inside).

    The profile across the line is averaged along the middle 80 % of its visible segment
    ``ends`` (normalized), sampled every 1/8 px; the steepest |gradient| within ±2.5 px is
    located by a parabola.
    """
    import cv2

    a, b = m[0] / cam.fx, m[1] / cam.fy
    s = math.hypot(a, b)
    nrm = np.array([a, b]) / s  # towards the inside (m·p > 0)
    seg = np.column_stack([cam.fx * ends[:, 0] + cam.cx, cam.fy * ends[:, 1] + cam.cy])
    t = np.linspace(0.1, 0.9, 60)
    along = seg[0][None, :] + t[:, None] * (seg[1] - seg[0])[None, :]
    offs = np.arange(-4.0, 4.0001, 0.125)
    P = along[None, :, :] + offs[:, None, None] * nrm[None, None, :]
    prof = cv2.remap(gray, P[..., 0].astype(np.float32), P[..., 1].astype(np.float32),
                     cv2.INTER_LINEAR).mean(axis=1)
    g = np.abs(np.gradient(prof, offs))
    idx = np.flatnonzero(np.abs(offs) <= 2.5)
    j = int(idx[np.argmax(g[idx])])
    y0, y1, y2 = g[j - 1], g[j], g[j + 1]
    den = y0 - 2 * y1 + y2
    return float(offs[j] + (0.5 * (y0 - y2) / den * 0.125 if den < 0 else 0.0))


@pytest.mark.parametrize("floor", ["gravel", "sand"])
def test_rim_is_at_the_truth_at_320_and_agrees_with_a_4x_render(floor):
    # the full scene (lit pipe with its dark rim, coating, joints, growth, textured floor): the
    # steepest step across each border of the 320x240 image lies on the truth line, as in the
    # 1280x960 image of the same pose area-averaged to 320x240 (the coarse lighting grid, the
    # per-window upsampling and the anti-aliasing put the rim where the silhouette is at every
    # size; the detector's 320x240 border errors are not the renderer's)
    import cv2

    sc = SceneParams(floor=floor, turbidity=0.1, noise_sigma=0.0, seed=3)
    poses = [(1.7, 0.15, 0.1, -0.05, 0.5), (1.2, -0.2, -0.15, 0.1, -0.9), (2.6, 0.3, 0.0, 0.2, 0.2)]
    small = CameraModel.default(320, 240)
    for h, lat, roll, pitch, yaw in poses:
        p, R = _pose(h, lat, roll, pitch, yaw)
        res = Renderer(small, sc, Pipeline()).render(p, R)
        big = Renderer(CameraModel.default(1280, 960), sc, Pipeline()).render(p, R).image
        down = cv2.resize(big, (320, 240), interpolation=cv2.INTER_AREA)
        t = res.truth
        assert t.fully_in_view and t.borders_norm is not None
        g_small, g_down = (cv2.cvtColor(im, cv2.COLOR_BGR2GRAY).astype(np.float32)
                           for im in (res.image, down))
        for i in range(2):
            off = _edge_offset(g_small, small, t.lines_norm[i], t.borders_norm[i])
            off_4x = _edge_offset(g_down, small, t.lines_norm[i], t.borders_norm[i])
            # measured: |off| <= 0.15 px, |off - off_4x| <= 0.02 px; the image shifted by half
            # a pixel (a pixel-centre slip) gives up to 0.9 px
            assert abs(off) < 0.25, (floor, h, i, off)
            assert abs(off_4x) < 0.25, (floor, h, i, off_4x)
            assert abs(off - off_4x) < 0.1, (floor, h, i, off, off_4x)
