"""Border detector: accuracy on a fixed set of rendered frames, no false pipes, distractors,
tracking through loss and re-acquisition, the output contract, and every bad input."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from pipeline_servo.control.features import features_from_borders
from pipeline_servo.geometry import euler_to_R
from pipeline_servo.sim.pipe_geometry import Pipeline
from pipeline_servo.tools.bench_detector import border_errors
from pipeline_servo.vision.camera import CameraModel
from pipeline_servo.vision.detector import (
    Detection,
    DetectorInputError,
    DetectorParams,
    LineDetector,
    UnusableImageError,
    draw_debug,
    projection,
)
from pipeline_servo.vision.detector.projection import detect_projection
from pipeline_servo.vision.render import Renderer, SceneParams

CAM = CameraModel.default()
PIPE = Pipeline()

# (height above floor, lateral, roll, pitch, yaw) — fixed frames with the pipe fully in view
POSES = [
    (1.0, 0.0, 0.0, 0.0, 0.0),
    (1.5, 0.2, 0.1, -0.1, 0.5),
    (0.7, -0.1, -0.2, 0.15, -1.2),
    (2.5, 0.2, 0.05, 0.2, 1.3),
    (3.0, -0.7, 0.15, -0.15, -0.4),
    (2.0, 0.0, 0.0, 0.3, 0.1),
]
SCENES = {
    "sand_clear": SceneParams(floor="sand", turbidity=0.1, seed=11),
    "gravel_moderate": SceneParams(floor="gravel", turbidity=0.35, seed=12),
    "tiles_jpeg": SceneParams(floor="tiles", turbidity=0.2, jpeg_quality=75, noise_sigma=3.0,
                              seed=13),
}


def _pose(h, y, roll, pitch, yaw):
    return np.array([0.3 * h, y, PIPE.radius - h]), euler_to_R(roll, pitch, yaw)


@pytest.fixture(scope="module")
def renderers():
    return {k: Renderer(CAM, s, PIPE) for k, s in SCENES.items()}


@pytest.fixture(scope="module")
def fixed_results(renderers):
    out = []
    for name, r in renderers.items():
        for k, pose in enumerate(POSES):
            res = r.render(*_pose(*pose), stamp_s=0.1 * k)
            assert res.truth.fully_in_view, (name, pose)
            det = LineDetector(DetectorParams(tracking=False), CAM).detect(res.image)
            out.append((name, pose, res, det))
    return out


def test_detects_every_fixed_frame_accurately(fixed_results):
    angles, offsets, dq, dU = [], [], [], []
    for name, pose, res, det in fixed_results:
        assert det.borders is not None, (name, pose, det.status)
        a, o = border_errors(det, res.truth, CAM)
        angles += a
        offsets += o
        f = features_from_borders(det.borders, CAM.R_body_from_optical)
        sil = res.truth.silhouette
        dq.append(float(np.linalg.norm(f.q - sil.q)))
        dU.append(math.degrees(math.acos(min(1.0, abs(float(f.U @ sil.U))))))
    # regression thresholds (issue targets: median angle 0.2 deg, median offset 0.5 px,
    # p95 offset 2 px, median U 1 deg); the detector does much better on these frames
    assert np.median(angles) < 0.05 and max(angles) < 0.6
    assert np.median(offsets) < 0.25 and np.percentile(offsets, 95) < 0.6 and max(offsets) < 1.5
    assert np.median(dU) < 0.5 and max(dU) < 2.0
    assert np.median(dq) < 2e-3


def test_output_contract(fixed_results):
    for _, _, _, det in fixed_results:
        assert det.borders.shape == (2, 2, 3) and det.borders_px.shape == (2, 2, 2)
        np.testing.assert_array_equal(det.borders[:, :, 2], 1.0)
        assert np.all(np.isfinite(det.borders))
        for b in det.borders_px:
            assert np.hypot(*(b[1] - b[0])) >= DetectorParams().min_border_length_px
        assert 0.5 <= det.confidence <= 1.0 and det.status == "detected"
        # the points are where the image says (distorted pixels = projection of the normalized)
        np.testing.assert_allclose(CAM.project_normalized(det.borders.reshape(-1, 3)),
                                   det.borders_px.reshape(-1, 2), atol=1e-9)


@pytest.mark.parametrize("floor", ["sand", "gravel", "tiles"])
@pytest.mark.parametrize("pose", [(1.0, 2.0, 0.0, 0.0, 0.0), (2.5, -5.0, 0.1, 0.1, 0.8),
                                  (0.6, 1.2, -0.2, 0.0, -0.5), (3.5, 7.0, 0.0, -0.2, 1.4)])
def test_no_pipe_no_detection(floor, pose):
    r = Renderer(CAM, SceneParams(floor=floor, turbidity=0.2, seed=5), PIPE)
    res = r.render(*_pose(*pose))
    assert not res.truth.in_view
    det = LineDetector(DetectorParams(tracking=False), CAM).detect(res.image)
    assert det.borders is None and det.confidence == 0.0
    assert det.status in ("no_pipe", "single_border")


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2, 0.2, -0.35])
@pytest.mark.parametrize("height", [0.8, 1.6, 2.6])
def test_tiles_distractors_pick_the_pipe(yaw, height):
    # yaw 0 / 90 deg: the pipe is parallel to the grout lines
    r = Renderer(CAM, SceneParams(floor="tiles", turbidity=0.15, seed=7), PIPE)
    res = r.render(*_pose(height, 0.05, 0.0, 0.0, yaw))
    det = LineDetector(DetectorParams(tracking=False), CAM).detect(res.image)
    assert det.borders is not None, det.status
    _, off = border_errors(det, res.truth, CAM)
    assert max(off) < 1.0


def test_tracking_through_loss_and_reacquisition():
    r = Renderer(CAM, SceneParams(floor="sand", turbidity=0.2, seed=9), PIPE)
    det = LineDetector(DetectorParams(), CAM)
    half = math.tan(math.radians(27.5))
    h = 1.2
    # sweep sideways at 4 cm a frame: pipe in view, leaving, out of view, coming back
    far = h * half + 0.15
    lateral = np.concatenate([np.arange(0.0, far, 0.04), np.arange(far, -0.1, -0.04)])
    statuses = []
    for k, y in enumerate(lateral):
        t = k / 7.0
        res = r.render(np.array([0.25 * t, y, PIPE.radius - h]),
                       euler_to_R(0.03 * math.sin(t), 0.02, 0.1 * math.sin(0.5 * t)), t)
        d = det.detect(res.image)
        statuses.append(d.status)
        if not res.truth.in_view:
            assert d.borders is None, (k, d.status)
        elif res.truth.fully_in_view:
            assert d.borders is not None, (k, d.status)
            _, off = border_errors(d, res.truth, CAM)
            assert max(off) < 1.0, (k, off)
    assert "tracked" in statuses[:6]  # the tracker is used while the pipe is in view
    assert statuses[-1] in ("tracked", "detected")  # and the pipe is found again


def test_one_border_only_is_not_a_detection():
    half = math.tan(math.radians(27.5))
    h = 1.0
    r = Renderer(CAM, SceneParams(floor="sand", turbidity=0.1, seed=4), PIPE)
    res = r.render(*_pose(h, h * half + 0.03, 0.0, 0.0, 0.0))
    assert res.truth.borders_visible.sum() == 1
    det = LineDetector(DetectorParams(tracking=False), CAM).detect(res.image)
    assert det.borders is None
    assert det.status == "single_border" and det.single_border.shape == (2, 3)


def test_lens_distortion():
    cam = CameraModel.default(D=(-0.18, 0.04, 0.0005, -0.0005, 0.0))
    r = Renderer(cam, SceneParams(floor="sand", turbidity=0.1, seed=2), PIPE)
    res = r.render(*_pose(1.4, 0.15, 0.05, -0.1, 0.6))
    det = LineDetector(DetectorParams(tracking=False), cam).detect(res.image)
    assert det.borders is not None
    _, off = border_errors(det, res.truth, cam)
    assert max(off) < 1.0


@pytest.mark.parametrize(
    ("image", "reason"),
    [
        (np.zeros((0, 640, 3), np.uint8), "empty"),
        (np.zeros((480, 640, 3), np.float32), "dtype"),
        (np.zeros((480, 640, 2), np.uint8), "shape"),
        (np.zeros((2, 480, 640, 3), np.uint8), "shape"),
        (np.full((240, 320), 100, np.uint8), "size_mismatch"),
        ([[1, 2], [3, 4]], "type"),
    ],
)
def test_malformed_input_raises(image, reason):
    with pytest.raises(DetectorInputError) as e:
        LineDetector(camera=CAM).detect(image)
    assert e.value.reason == reason
    assert not isinstance(e.value, UnusableImageError)


def _noise(seed=0):
    return np.random.default_rng(seed).integers(0, 256, (480, 640, 3), dtype=np.uint8)


@pytest.mark.parametrize(
    ("image", "reason"),
    [
        (np.zeros((480, 640, 3), np.uint8), "black"),
        (np.full((480, 640), 255, np.uint8), "white"),
        (np.full((480, 640, 3), 128, np.uint8), "constant"),
        (_noise(), "noise"),
        (np.clip(np.random.default_rng(1).normal(128, 10, (480, 640)), 0, 255).astype(np.uint8),
         "noise"),
    ],
)
def test_unusable_images_raise_and_reset_the_tracker(image, reason):
    r = Renderer(CAM, SceneParams(seed=1), PIPE)
    det = LineDetector(DetectorParams(), CAM)
    assert det.detect(r.render(*_pose(1.0, 0.0, 0, 0, 0)).image).borders is not None
    with pytest.raises(UnusableImageError) as e:
        det.detect(image)
    assert e.value.reason == reason
    nxt = det.detect(r.render(*_pose(1.0, 0.0, 0, 0, 0), stamp_s=0.2).image)
    assert nxt.status == "detected"  # a full search, not "tracked": the track was dropped
    assert det.counters[f"unusable_{reason}"] == 1


def test_params_metadata_and_validation():
    ranges = DetectorParams.field_ranges()
    p = DetectorParams()
    assert set(ranges) == set(p.as_params())
    for name, (lo, hi, doc) in ranges.items():
        assert doc
        v = getattr(p, name)
        if lo is None:
            assert isinstance(v, bool)
        else:
            for x in (v if isinstance(v, tuple) else (v,)):
                assert lo <= x <= hi, name
    assert DetectorParams.from_params(p.as_params()) == p
    q = DetectorParams.from_params({"min_support": 0.7, "side_window_px": [2.0, 8.0]})
    assert q.min_support == 0.7 and q.side_window_px == (2.0, 8.0)
    with pytest.raises(ValueError):
        DetectorParams.from_params({"min_suport": 0.7})
    with pytest.raises(ValueError):
        DetectorParams(min_support=1.5)
    with pytest.raises(ValueError):
        DetectorParams(n_stations=10.5)
    with pytest.raises(ValueError):
        DetectorParams(tracking=1)
    with pytest.raises(ValueError):
        DetectorParams(min_width_px=100.0, max_width_px=50.0)


def test_draw_debug_marks_the_borders_in_red(fixed_results):
    _, _, res, det = fixed_results[0]
    before = res.image.copy()
    out = draw_debug(res.image, det, CAM)
    np.testing.assert_array_equal(res.image, before)
    assert out.shape == res.image.shape
    for b in det.borders_px:
        mid = np.round(b.mean(axis=0)).astype(int)
        px = out[mid[1], mid[0]].astype(int)
        assert px[2] > 200 and px[0] < 80 and px[1] < 80
    gray = cv2.cvtColor(res.image, cv2.COLOR_BGR2GRAY)
    none = draw_debug(gray, Detection(None, 0.0, None, "no_pipe"))
    assert none.shape == (480, 640, 3)
    with pytest.raises(DetectorInputError):
        draw_debug(np.zeros((0, 0), np.uint8), det)


# gravel in moderately turbid water, no JPEG: the grey step of a border is a few DN and changes
# sign along it (bright and dark stones); (height, lateral, roll, pitch, yaw in deg)
GRAVEL_POSES = [
    (1.07, 0.45, -17, 19, -76), (1.71, -0.42, -11, -18, -61), (1.28, -0.28, -15, -3, 21),
    (0.76, 0.27, 17, -4, 49), (3.46, 0.48, 10, -15, -30), (0.84, -0.22, -15, 18, -8),
    (3.52, -0.53, -4, 3, -9), (2.59, -0.82, -1, 7, 55), (3.43, 0.36, -4, -18, 29),
    (3.22, 0.76, -6, 19, -27), (1.88, 0.01, 14, -17, -26), (2.88, 0.57, 15, -17, -56),
    (3.47, -0.39, -9, 7, 52),
]


@pytest.fixture(scope="module")
def gravel_moderate_frames():
    r = Renderer(CAM, SceneParams(floor="gravel", turbidity=0.35, noise_sigma=2.0, seed=22), PIPE)
    out = []
    for k, (h, y, roll, pitch, yaw) in enumerate(GRAVEL_POSES):
        R = euler_to_R(*np.radians([roll, pitch, yaw]))
        res = r.render(np.array([0.37 * h, y, PIPE.radius - h]), R, stamp_s=0.1 * k)
        assert res.truth.fully_in_view, k
        out.append(res)
    return out


def test_gravel_moderate_turbidity_detection_rate(gravel_moderate_frames):
    # issue target: >= 99 % detection in moderately turbid water; 12 of 13 here (the grey
    # search alone finds 7)
    n_det, offsets = 0, []
    for res in gravel_moderate_frames:
        det = LineDetector(DetectorParams(tracking=False), CAM).detect(res.image)
        if det.borders is not None:
            n_det += 1
            offsets += border_errors(det, res.truth, CAM)[1]
    assert n_det >= 12, n_det
    assert np.median(offsets) < 0.3 and max(offsets) < 1.0


def test_colour_fallback_needs_colour_and_the_pipe_polarity(gravel_moderate_frames):
    grey_only = DetectorParams(tracking=False, colour_fallback=False)
    wrong_pol = DetectorParams(tracking=False, colour_polarity=-1)
    n_colour = 0
    for res in gravel_moderate_frames:
        grey = cv2.cvtColor(res.image, cv2.COLOR_BGR2GRAY)
        d_mono = LineDetector(DetectorParams(tracking=False), CAM)
        d_grey = LineDetector(grey_only, CAM).detect(res.image)
        # a mono8 image has no colour: same answer as the grey search on the colour image
        assert (d_mono.detect(grey).borders is None) == (d_grey.borders is None)
        assert "colour" not in d_mono.counters
        if d_grey.borders is None:
            d = LineDetector(DetectorParams(tracking=False), CAM)
            n_colour += d.detect(res.image).borders is not None and d.counters.get("colour") == 1
            # the pipe is redder than the floor: requiring it bluer finds nothing
            assert LineDetector(wrong_pol, CAM).detect(res.image).borders is None
    assert n_colour >= 5


def test_tracking_keeps_the_colour_channel(gravel_moderate_frames):
    r = Renderer(CAM, SceneParams(floor="gravel", turbidity=0.35, noise_sigma=2.0, seed=22), PIPE)
    det = LineDetector(DetectorParams(), CAM)
    h, y, roll, pitch, yaw = GRAVEL_POSES[4]  # found on the colour channel only
    statuses = []
    for k in range(8):
        t = k / 7.0
        R = euler_to_R(*np.radians([roll, pitch, yaw + 2.0 * t]))
        res = r.render(np.array([0.37 * h + 0.3 * t, y, PIPE.radius - h]), R, stamp_s=t)
        d = det.detect(res.image)
        statuses.append(d.status)
        assert d.borders is not None, (k, d.status)
        assert max(border_errors(d, res.truth, CAM)[1]) < 1.0, k
    assert statuses[0] == "detected" and statuses[1:].count("tracked") >= 6
    assert det.counters.get("colour", 0) >= 1


def test_no_border_invented_on_gravel_while_the_pipe_is_out_of_view():
    # the sideways excursion of the pipe_lost sample run, rendered directly along its reference
    # path (320x240, gravel, JPEG 80): chance alignments of stone edges once gave pairs there
    from pipeline_servo.tools.make_sample_bags import RUNS, camera_model_for, intrinsics_for
    from pipeline_servo.vision.image_codec import decode_compressed, encode_compressed

    run = next(r for r in RUNS if r.name == "pipe_lost")
    cam = camera_model_for(intrinsics_for(run.width, run.height, run.distortion))
    r = Renderer(cam, SceneParams(**run.scene), PIPE)
    det = LineDetector(DetectorParams(), cam)
    n_out, statuses = 0, []
    for k in range(35, 95):  # 5.0 s to 13.4 s at 7 Hz: leaving, out of view, coming back
        t = k / 7.0
        ref = run.path(t)
        res = r.render(ref.p, euler_to_R(0.0, 0.0, ref.yaw), t)
        image = decode_compressed(*encode_compressed(res.image, "jpeg", run.jpeg_quality))
        d = det.detect(image)
        statuses.append(d.status)
        if not res.truth.in_view:
            n_out += 1
            assert d.borders is None, (k, d.status, d.confidence)
    assert n_out >= 28  # about 4 s without the pipe
    # the ordinary single-frame tests still see the pipe before it leaves and after it is back
    assert {"detected", "tracked"} & set(statuses[:5])
    assert {"detected", "tracked"} & set(statuses[-5:])


def test_grey_step_sign_test_keeps_the_pipes(fixed_results):
    # grey search only (no colour fallback), on the fixed frames: the step-sign test keeps
    # every pipe the grey search finds accurately without it
    grey = DetectorParams(tracking=False, colour_fallback=False)
    off = dataclasses.replace(grey, grey_step_consistency=0.0)
    for name, pose, res, _ in fixed_results:
        d_new = LineDetector(grey, CAM).detect(res.image)
        d_old = LineDetector(off, CAM).detect(res.image)
        if d_old.borders is not None and max(border_errors(d_old, res.truth, CAM)[1]) < 1.0:
            assert d_new.borders is not None, (name, pose)


# the detector before the image-size scaling and the band-profile tests (same code path)
UNSCALED_NO_BAND = {"pixel_scale_width": 0, "band_min_salience": 0.0,
                    "band_max_overshoot": 10.0, "band_max_roughness": 10.0}


def _pipe_lost_frames(ks):
    from pipeline_servo.tools.make_sample_bags import RUNS, camera_model_for, intrinsics_for
    from pipeline_servo.vision.image_codec import decode_compressed, encode_compressed

    run = next(r for r in RUNS if r.name == "pipe_lost")
    cam = camera_model_for(intrinsics_for(run.width, run.height, run.distortion))
    r = Renderer(cam, SceneParams(**run.scene), PIPE)
    out = []
    for k in ks:
        t = k / 7.0
        ref = run.path(t)
        res = r.render(ref.p, euler_to_R(0.0, 0.0, ref.yaw), t)
        out.append((decode_compressed(*encode_compressed(res.image, "jpeg", run.jpeg_quality)),
                    res.truth))
    return cam, out


def test_borders_are_the_true_ones_on_gravel_at_320x240():
    # the pipe_lost run before and after its excursion (320x240, gravel, growth, field joints,
    # JPEG 80), one tracking detector: a detection with a border more than 1.5 px (3 px at
    # 640 px width) off the truth is a wrong detection. With the side windows not scaled to the
    # image size they measured the lit inside's shading next to the dark rim, and a true border
    # was paired with a line of stones or a growth edge: 32 of 62 detections wrong here.
    cam, frames = _pipe_lost_frames(list(range(0, 35)) + list(range(95, 126)))
    results = {}
    for name, kw in (("new", {}), ("old", UNSCALED_NO_BAND)):
        det = LineDetector(DetectorParams.from_params(kw), cam)
        n_full = n_ok = n_wrong = 0
        for image, truth in frames:
            d = det.detect(image)
            if not truth.fully_in_view:
                continue
            n_full += 1
            if d.borders is not None:
                wrong = max(border_errors(d, truth, cam)[1]) > 1.5
                n_wrong += wrong
                n_ok += not wrong
        results[name] = (n_full, n_ok, n_wrong)
    n_full, n_ok, n_wrong = results["new"]
    assert n_full >= 60
    assert n_ok >= 0.75 * n_full, results  # the old detector: 30 of 66
    assert n_wrong <= 0.15 * n_full, results
    # the old behaviour really was worse on the same frames (the test can fail)
    assert results["old"][2] > 2 * n_wrong, results


def test_pixel_scaling_is_the_identity_at_640(fixed_results):
    # the scaled distances are given at 640 px width: there the detector is unchanged
    off = DetectorParams(tracking=False, pixel_scale_width=0)
    for name, pose, res, det in fixed_results:
        d = LineDetector(off, CAM).detect(res.image)
        assert d.status == det.status, (name, pose)
        np.testing.assert_allclose(d.borders, det.borders, atol=1e-12)


def test_band_tests_keep_the_pipes(fixed_results, gravel_moderate_frames):
    # checking every pair on its band profile (band_check_confidence 1) keeps every pipe found
    # accurately without the band tests, on the fixed frames and on gravel in turbid water
    always = DetectorParams(tracking=False, band_check_confidence=1.0)
    never = DetectorParams.from_params({"tracking": False, "band_min_salience": 0.0,
                                        "band_max_overshoot": 10.0, "band_max_roughness": 10.0})
    frames = [res for _, _, res, _ in fixed_results] + list(gravel_moderate_frames)
    n_kept = 0
    for res in frames:
        d_off = LineDetector(never, CAM).detect(res.image)
        if d_off.borders is None or max(border_errors(d_off, res.truth, CAM)[1]) >= 1.0:
            continue
        d_on = LineDetector(always, CAM).detect(res.image)
        assert d_on.borders is not None, res.truth.stamp_s
        assert max(border_errors(d_on, res.truth, CAM)[1]) < 1.0
        n_kept += 1
    assert n_kept >= 25


def _bench_frames(ks, cam, n=1500, seed=1):
    """Frames ``ks`` of the detector benchmark's grid (``sample_frames(n)``, ``seed``), rendered."""
    from pipeline_servo.tools import bench_detector as bench

    frames = bench.sample_frames(n, np.random.default_rng(seed))
    keys = []  # the benchmark makes one renderer per scene key, seeded in order of appearance
    for fr in frames:
        if (fr.floor, fr.water, fr.imaging) not in keys:
            keys.append((fr.floor, fr.water, fr.imaging))
    out = []
    for k in ks:
        fr = frames[k]
        key = (fr.floor, fr.water, fr.imaging)
        noise, jpeg = bench.IMAGING[fr.imaging]
        r = Renderer(cam, SceneParams(floor=fr.floor, turbidity=bench.TURBIDITY[fr.water],
                                      noise_sigma=noise, jpeg_quality=jpeg,
                                      seed=seed + keys.index(key)), PIPE)
        p_B, R = bench.pose_of(fr, PIPE)
        out.append(r.render(p_B, R, stamp_s=0.1 * k))
    return out


# tiled floor, clear water, no pipe in view, 320x240 (benchmark frames): pairs of grout-line
# edges, confidence 0.8-1.0, above the gate of the other band tests
TILE_GROUT_PAIR_FRAMES = (99, 295, 395, 874, 1108, 1437)


def test_no_pipe_invented_between_tile_grout_lines_at_320x240(fixed_results):
    cam = CameraModel.default(320, 240)
    frames = _bench_frames(TILE_GROUT_PAIR_FRAMES, cam)
    assert not any(res.truth.in_view for res in frames)
    n_false = {}
    for name, kw in (("new", {}), ("no_texture", {"band_max_inside_texture": 100.0}),
                     ("no_overshoot", {"band_max_overshoot_confident": 10.0})):
        p = DetectorParams.from_params({**kw, "tracking": False})
        n_false[name] = sum(LineDetector(p, cam).detect(res.image).borders is not None
                            for res in frames)
    assert n_false["new"] == 0, n_false
    # each test is needed: without it, grout-line pairs are reported (the test can fail)
    assert n_false["no_texture"] >= 3, n_false
    assert n_false["no_overshoot"] >= 2, n_false
    # and neither loses a pipe of the fixed frames found accurately without them
    off = DetectorParams(tracking=False, band_max_inside_texture=100.0,
                         band_max_overshoot_confident=10.0)
    for name, pose, res, det in fixed_results:
        d_off = LineDetector(off, CAM).detect(res.image)
        if d_off.borders is not None and max(border_errors(d_off, res.truth, CAM)[1]) < 1.0:
            assert det.borders is not None, (name, pose)
            assert max(border_errors(det, res.truth, CAM)[1]) < 1.0, (name, pose)


def _wrong_detections(frames, cam, overrides, max_px_at_640=3.0):
    """Number of wrong detections (tracking off, ``overrides`` of the defaults) on ``frames``.

    Wrong: a pair where the truth has not both borders visible, or a border more than
    ``max_px_at_640`` px (at 640 px width) off the truth.
    """
    p = DetectorParams.from_params({**overrides, "tracking": False})
    limit = max_px_at_640 * cam.width / 640.0
    n = 0
    for res in frames:
        d = LineDetector(p, cam).detect(res.image)
        if d.borders is not None:
            n += (res.truth.borders_norm is None
                  or max(border_errors(d, res.truth, cam)[1]) > limit)
    return n


def _assert_no_wrong_but_without(frames, cam, old_overrides, min_old_wrong):
    """No wrong detection on ``frames`` with the defaults, but at least ``min_old_wrong`` with
    ``old_overrides`` (the test can fail: the parameter it is about does the work)."""
    n_wrong = {"new": _wrong_detections(frames, cam, {}),
               "old": _wrong_detections(frames, cam, old_overrides)}
    assert n_wrong["new"] == 0, n_wrong
    assert n_wrong["old"] >= min_old_wrong, n_wrong


def _assert_found_only_with_defaults(frames, cam, old_overrides):
    """Every one of ``frames`` correct with the defaults, none with ``old_overrides`` (the
    test can fail: the parameters it switches off do the work)."""
    found = {"new": _correct_at(frames, cam, {}), "old": _correct_at(frames, cam, old_overrides)}
    assert found == {"new": len(frames), "old": 0}, found


def test_a_border_is_not_paired_with_its_shadow_edge():
    # sand, moderate turbidity, pipe partly in view at 1.1 and 1.3 m (benchmark frames, 640x480):
    # the visible border paired with the soft edge of the pipe's shadow on the floor
    frames = _bench_frames((206, 1301), CAM)
    assert all(res.truth.in_view for res in frames)
    # (grey_pair_min_sharpness, stricter on the grey channel, and pair_max_axis_tilt_deg,
    # which rejects one of these pairs too, are off too for "old")
    _assert_no_wrong_but_without(frames, CAM, {"pair_min_sharpness": 0.0,
                                               "grey_pair_min_sharpness": 0.0,
                                               "pair_max_axis_tilt_deg": 90.0}, 2)


def test_a_border_is_not_paired_with_a_grout_line():
    # tiled floor, pipe in view (benchmark frames, 640x480): a pipe border (or its shadow's
    # edge) paired with the sharp, weak side of a grout line. The per-border overshoot test
    # (band_max_overshoot_confident) rejects most of these pairs too, so both are off for "old",
    # and so are the two mixed-polarity tests, which reject two of them
    frames = _bench_frames((91, 271, 518, 1169), CAM)
    assert all(res.truth.in_view for res in frames)
    # (pair_colour_min_interior rejects some of these pairs too, the pipe's colour beyond a
    # border: off for "old")
    # (band_max_outer_return rejects some of these pairs too, the next tile beyond a grout
    # line's side: off for "old")
    _assert_no_wrong_but_without(frames, CAM, {"thin_partner_sharpness": 10.0,
                                               "band_max_overshoot_confident": 10.0,
                                               "mixed_polarity_min_step_ratio": 0.0,
                                               "mixed_polarity_max_sharpness": 10.0,
                                               "pair_colour_min_interior": -255.0,
                                               "band_max_outer_return": 10.0}, 3)


def test_a_border_is_not_paired_with_an_edge_inside_the_pipe_at_320x240():
    # gravel, sand and tiles at 320x240 (benchmark frames): a true border paired with a
    # growth-patch or shading edge inside the pipe, the pipe's other border just outside the
    # pair (and, frame 273, a band of stones without a pipe)
    cam = CameraModel.default(320, 240)
    frames = _bench_frames((15, 23, 48, 270, 273, 658), cam)
    # (pair_max_axis_tilt_deg rejects one of these pairs too: off for "old")
    # (band_max_outer_return rejects some of these pairs too, the next tile beyond a grout
    # line's side: off for "old")
    _assert_no_wrong_but_without(frames, cam, {"band_min_outer_salience": 0.0,
                                               "pair_max_axis_tilt_deg": 90.0,
                                               "band_max_outer_return": 10.0}, 4)


# far, faint pipes (2.2-3.9 m, 34-59 px wide at 640x480; benchmark frames): gravel and sand in
# moderately turbid water, tiles in murky water; the Canny/Hough searches find no pair
FAINT_FAR_PIPE_FRAMES = (70, 156, 510, 548, 705, 1051, 1229, 870, 1154, 1321)


def test_projection_search_finds_faint_far_pipes():
    frames = _bench_frames(FAINT_FAR_PIPE_FRAMES, CAM)
    assert all(res.truth.fully_in_view for res in frames)
    found = {"new": 0, "off": 0, "colour_opponent": 0}
    variants = {"new": {}, "off": {"projection_search": False},
                # the first version: projections of the colour-opponent channel (without
                # proj_full_support_snr, later: with it that channel's 4-SNR pairs give a
                # wrong one)
                "colour_opponent": {"proj_weights": [-1.0, -1.0, 2.0], "proj_min_snr": 4.0,
                                    "proj_full_support_snr": 0.0}}
    for res in frames:
        for name, kw in variants.items():
            det = LineDetector(DetectorParams.from_params({**kw, "tracking": False}), CAM)
            d = det.detect(res.image)
            if d.borders is not None:
                assert max(border_errors(d, res.truth, CAM)[1]) < 3.0, (name, res.truth.stamp_s)
                found[name] += 1
                assert name == "off" or det.counters.get("projection") == 1
    assert found["new"] >= 9, found
    # without the projection search nothing, with the colour-opponent channel much less (the
    # test can fail)
    assert found["off"] == 0 and found["colour_opponent"] <= 3, found


def _correct_detections(frames, overrides: dict, name: str) -> int:
    """Frames (640x480, tracking off) detected with ``overrides``; every detection within 3 px."""
    p = DetectorParams.from_params({**overrides, "tracking": False})
    n = 0
    for res in frames:
        d = LineDetector(p, CAM).detect(res.image)
        if d.borders is not None:
            assert max(border_errors(d, res.truth, CAM)[1]) < 3.0, (name, res.truth.stamp_s)
            n += 1
    return n


def test_projection_pairs_need_only_a_weak_interior_contrast():
    # far pipes on gravel in moderately turbid water (benchmark frames, 640x480): in the
    # minus-blue channel the lit centre of the pipe is near the floor's level, so the colour
    # channel's interior test (0.8 of the border steps) rejected these correct projection pairs
    frames = _bench_frames((219, 483, 647, 671, 896, 1416), CAM)
    assert all(res.truth.fully_in_view for res in frames)
    # (colour_interior_along off for "old": with it the colour search finds frame 647's pipe;
    # so is proj_linear_pass: with the old interior test its second pass pairs frame 219's
    # pipe with a border 3 px or more off)
    found = {name: _correct_detections(frames, kw, name)
             for name, kw in (("new", {}), ("old", {"proj_interior_ratio": 0.8,
                                                    "proj_interior_across": False,
                                                    "colour_interior_along": 0.5,
                                                    "proj_linear_pass": False}))}
    assert found["new"] >= 5 and found["old"] <= 1, found  # the test can fail


def test_projection_search_snr_threshold_finds_fainter_pipes():
    # far pipes on gravel and sand in moderately turbid water (benchmark frames, 640x480) whose
    # weaker projection step is 5-6 robust spreads: found with proj_min_snr 5, not with 6
    frames = _bench_frames((162, 752, 882, 1241), CAM)
    assert all(res.truth.fully_in_view for res in frames)
    found = {name: _correct_detections(frames, kw, name)
             # (flattening the light cone's shading lowers the noise these steps are measured
             # against, so proj_min_snr 6 finds them too: off for "old", as before it; so is
             # proj_faint_pair_snr, which keeps weaker pairs than proj_min_snr)
             for name, kw in (("new", {}), ("old", {"proj_min_snr": 6.0,
                                                    "proj_flatten_px": 0.0,
                                                    "proj_faint_pair_snr": 0.0}))}
    assert found["new"] >= 3 and found["old"] == 0, found  # the test can fail


def test_projection_borders_need_only_a_far_pipes_contrast():
    # far pipes at 3.6-3.9 m on gravel and sand in moderately turbid water (benchmark seeds 1
    # and 4, 640x480): a border differs from the floor by only 4-5 DN in the minus-blue
    # channel; with min_step_contrast (5 DN) as the projection borders' contrast floor it
    # failed the per-line test (seed 1 frame 853, seed 4 frame 1108) or its pair's confidence
    # stayed under min_confidence (seed 4 frame 672)
    frames = _bench_frames((853,), CAM, seed=1) + _bench_frames((672, 1108), CAM, seed=4)
    assert all(res.truth.fully_in_view for res in frames)
    # (proj_full_support_snr finds one of these pipes too: off for "old")
    found = {name: _correct_detections(frames, kw, name)
             for name, kw in (("new", {}), ("old", {"proj_min_step_contrast": 5.0,
                                                    "proj_full_support_snr": 0.0}))}
    assert found == {"new": 3, "old": 0}, found  # the test can fail


def test_a_strong_projection_border_must_be_found_along_the_whole_line():
    # close pipes (0.8-1.6 m, benchmark frames at 640x480, seed 2: murky water, seed 4:
    # moderate), the Canny/Hough searches pair nothing: a projection pair with a border of
    # 20-70 DN found at only 6-8 of its 12 stations (the edge of a growth patch inside the
    # pipe, or a border that leaves the image), the pair 3-80 px off the truth. A faint far
    # pipe's border loses stations to the floor's texture; a strong one is found wherever it
    # exists (wrong before, 4 of 4)
    frames = _bench_frames((285, 685, 1317), CAM, seed=2) + _bench_frames((1395,), CAM, seed=4)
    assert all(res.truth.in_view for res in frames)
    # (flattening the light cone's shading finds frame 1395's pipe, and so does the Canny/Hough
    # search when a shorter shadow edge is no thin-line twin: both off for "old", as before;
    # so is colour_interior_along, with which the colour search finds frame 1395's pipe)
    _assert_no_wrong_but_without(frames, CAM, {"proj_strong_step": 255.0,
                                               "proj_flatten_px": 0.0,
                                               "thin_line_twin_support_ratio": 0.0,
                                               "colour_interior_along": 0.5}, 4)


def test_projection_noise_is_the_floors_not_the_light_cones():
    # far pipes at 3.7-4.0 m on gravel and sand in moderately turbid water, two near the
    # image's edge (benchmark seeds 1 and 4, 640x480): without flattening the light cone's
    # shading (proj_flatten_px 0) it dominated the robust spread the projection steps are
    # measured against, and each pipe's weaker border stood at 4.5-4.8 spreads, under
    # proj_min_snr; flattened, at 5.4-5.7
    frames = _bench_frames((60, 856), CAM, seed=1) + _bench_frames((75,), CAM, seed=4)
    assert all(res.truth.fully_in_view for res in frames)
    # (unflattened, at 4.5-4.8 spreads they are faint pairs, proj_faint_pair_snr: off for "old")
    found = {name: _correct_detections(frames, kw, name)
             for name, kw in (("new", {}), ("old", {"proj_flatten_px": 0.0,
                                                    "proj_faint_pair_snr": 0.0}))}
    assert found == {"new": 3, "old": 0}, found  # the test can fail


def test_a_projection_border_is_supported_by_its_projection_snr():
    # far pipes at 3.9-4.0 m on gravel in moderately turbid water (benchmark seed 2, 640x480):
    # the strip-refined borders lie within 2 px of the truth, but the 12 stations found a
    # 4-8 DN border at only 3-5 of them (support 0.25-0.42: the per-line test or the pair's
    # confidence failed); the pairs stood at 5.0 and 6.6 robust spreads in the projections
    frames = _bench_frames((181, 485), CAM, seed=2)
    assert all(res.truth.fully_in_view for res in frames)
    found = {name: _correct_detections(frames, kw, name)
             for name, kw in (("new", {}), ("old", {"proj_full_support_snr": 0.0}))}
    assert found == {"new": 2, "old": 0}, found  # the test can fail


def test_a_border_supported_by_its_projection_keeps_the_strip_line():
    # pipes at 2.1-2.7 m in murky water on sand and tiles (benchmark seeds 1 and 4, 640x480)
    # whose borders pass only on their projection SNR (proj_full_support_snr): refitted on the
    # few stations that found the soft edge, one border drifted 3-4.5 px off
    frames = _bench_frames((460,), CAM, seed=1) + _bench_frames((594, 904), CAM, seed=4)
    assert all(res.truth.in_view for res in frames)
    _assert_no_wrong_but_without(frames, CAM, {"proj_weak_border_strip_line": False}, 3)


def test_a_faint_far_border_is_measured_with_a_faint_gradient():
    # far pipes at 3.9-4.0 m on gravel in moderately turbid water (benchmark seed 3, 640x480):
    # the pair stands at 5.5-6 robust spreads in the projections and its strip lines lie within
    # 1.5 px of the truth, but one 5-7 DN border's smoothed gradient (at most step / 5 DN/px)
    # reached proj_edge_min_gradient (1 DN/px) at only 2 of its 12 stations: no measurement,
    # no pipe. Measured again with proj_faint_min_gradient (0.7 DN/px), it has 9-10
    frames = _bench_frames((755, 1247), CAM, seed=3)
    assert all(res.truth.fully_in_view for res in frames)
    _assert_found_only_with_defaults(frames, CAM, {"proj_faint_min_gradient": 0.0})


def test_a_strong_projection_pair_gets_no_faint_border():
    # gravel, moderately turbid water, pipe fully in view at 1.9 m (benchmark seed 2, 640x480,
    # frame 1322): a projection pair of the pipe's 31 DN border and a 10 DN edge inside the
    # pipe that the stations missed. Measured with proj_faint_min_gradient it passed (57 px
    # off); a pair with a border of proj_strong_step (20 DN) or more is a close pipe, not a
    # far one whose borders are both faint, and is not measured so
    frames = _bench_frames((1322,), CAM, seed=2)
    assert frames[0].truth.fully_in_view
    _assert_no_wrong_but_without(frames, CAM, {"proj_strong_step": 255.0}, 1)


def test_a_far_pipe_just_under_proj_min_snr_is_found_as_a_faint_pair():
    # far pipes at 3.5-4.0 m on gravel and sand in moderately turbid water (benchmark seeds 1,
    # 2 and 5, 640x480): the weaker border stands at 4.6-4.9 robust spreads in the
    # projections, under proj_min_snr (5); the band is 9-10 level px wide. As a faint pair
    # (proj_faint_pair_snr 4.5, measured on the strip lines) each is found within 1.6 px
    frames = (_bench_frames((1173, 1394), CAM, seed=1) + _bench_frames((552,), CAM, seed=2)
              + _bench_frames((43, 1343), CAM, seed=5))
    assert all(res.truth.fully_in_view for res in frames)
    # (the second projection pass, proj_linear_pass, finds some of them too: off for "old")
    _assert_found_only_with_defaults(frames, CAM, {"proj_faint_pair_snr": 0.0,
                                                   "proj_linear_pass": False})


def test_a_faint_pair_needs_a_band_wide_enough_and_its_strip_lines():
    # proj_min_snr 4.5 for every pair made these wrong (benchmark frames, 640x480): bands of
    # 4-6 level px inside a close pipe in murky water (seed 4 frame 1166) and between stones
    # beside a close pipe in clear water (seed 6 frame 485), a far border refitted 3.4 px off
    # (seed 1 frame 1173) and a murky pipe's borders 2.3-3.5 px off (seed 1 frame 16). A
    # faint pair needs a band over 4 proj_step_px and is measured on its strip lines
    frames = (_bench_frames((16, 1173), CAM, seed=1) + _bench_frames((1166,), CAM, seed=4)
              + _bench_frames((485,), CAM, seed=6))
    assert all(res.truth.in_view for res in frames)
    _assert_no_wrong_but_without(frames, CAM, {"proj_faint_pair_snr": 0.0,
                                               "proj_min_snr": 4.5}, 4)


def test_projection_search_is_off_at_320x240():
    # gravel in moderately turbid water at 320x240 (benchmark frames): there the colour
    # channel's borders are located only to 2-5 px, and the projection search (if run) reports
    # wrong borders
    cam = CameraModel.default(320, 240)
    frames = _bench_frames((548, 635, 741, 1126), cam)
    assert all(res.truth.in_view for res in frames)
    # (proj_strong_step rejects one of these pairs too: off for "old")
    _assert_no_wrong_but_without(frames, cam, {"proj_min_image_width": 0,
                                               "proj_strong_step": 255.0}, 3)


def test_projection_search_invents_no_pipe_on_no_pipe_frames():
    # every no-pipe frame of the fixed tests' scenes at 640x480, projection search forced on
    # every frame (also where the Canny/Hough search would find no pair anyway)
    for floor in ("sand", "gravel", "tiles"):
        for turb in (0.1, 0.35):
            r = Renderer(CAM, SceneParams(floor=floor, turbidity=turb, noise_sigma=3.0,
                                          jpeg_quality=75, seed=31), PIPE)
            for k, (h, y, yaw) in enumerate([(3.5, 12.0, 0.3), (2.5, -8.0, 1.2)]):
                res = r.render(*_pose(h, y, 0.05, -0.05, yaw), stamp_s=0.1 * k)
                assert not res.truth.in_view
                det = LineDetector(DetectorParams(tracking=False), CAM)
                _, grey_small = det._check(res.image)
                fr = det._frame_of(det._use_colour(res.image, det.params.proj_weights),
                                   "colour", grey_small)
                assert detect_projection(fr) is None, (floor, turb, k)


def test_polished_borders_are_closer_to_the_rim_at_320x240():
    # 40 benchmark frames at 320x240 (gravel and sand, clear and moderate water, 0.8-3 m, the
    # pipe near the image centre; single frames): the fine re-measurement of a detection's two
    # borders (profiles every 0.5 px, tolerance and search window at 640 px scale) halves the
    # offset error; 1 px profiles let the dark rim, field joints and growth a few px inside
    # pull a border off the rim (measured: median 0.32 -> 0.17 px, p90 0.94 -> 0.64 px at
    # 640 px width, 4 -> 3 wrong of 25 detections)
    from pipeline_servo.tools import bench_detector as bench

    frames = bench.sample_frames(1500, np.random.default_rng(1))
    ks = [k for k, f in enumerate(frames)
          if f.pipe_expected and f.floor in ("gravel", "sand") and f.water != "murky"
          and 0.8 < f.height < 3.0 and abs(f.lateral) < 0.26 * f.height][:40]
    cam = CameraModel.default(320, 240)
    results = {}
    for name, kw in (("polished", {}), ("not", {"polish_borders": False})):
        p = DetectorParams.from_params({**kw, "tracking": False})
        offs, n_det, n_wrong = [], 0, 0
        for res in _bench_frames(ks, cam):
            if not res.truth.fully_in_view:
                continue
            d = LineDetector(p, cam).detect(res.image)
            if d.borders is None:
                continue
            e = [2.0 * o for o in border_errors(d, res.truth, cam)[1]]  # px at 640 px width
            n_det += 1
            n_wrong += max(e) > 3.0
            offs += e
        results[name] = (n_det, n_wrong, float(np.median(offs)), float(np.percentile(offs, 90)))
    new, old = results["polished"], results["not"]
    assert new[0] >= 20 and new[0] >= old[0] - 1, results
    assert new[1] <= old[1], results
    assert new[2] < 0.7 * old[2] and new[3] < 0.8 * old[3], results


def test_polish_is_off_at_640(fixed_results):
    # the polish only runs below pixel_scale_width: at 640x480 the detections are unchanged
    off = DetectorParams(tracking=False, polish_borders=False)
    for name, pose, res, det in fixed_results:
        d = LineDetector(off, CAM).detect(res.image)
        assert d.status == det.status, (name, pose)
        if det.borders is not None:
            np.testing.assert_array_equal(d.borders, det.borders)


def test_a_sharp_border_beside_a_soft_shadow_edge_is_no_thin_line_side():
    # close pipes on gravel (benchmark frames, 640x480, 1.2 and 1.4 m): a sharp border has the
    # soft edge of the pipe's shadow (or shading) 5-12 px beside it, with the opposite step,
    # which made it the side of a "thin line"; both sides of a real thin line are blurred alike
    # (the Canny/Hough searches only: the projection search may find a pipe they lost)
    frames = _bench_frames((130, 1262), CAM)
    assert all(res.truth.fully_in_view for res in frames)
    off = {"projection_search": False}
    # (thin_line_twin_support_ratio keeps these borders too, their shadow edges are shorter:
    # off for "old")
    old = {"thin_line_twin_sharpness_ratio": 0.0, "thin_line_twin_support_ratio": 0.0}
    found = {name: _correct_detections(frames, {**off, **kw}, name)
             for name, kw in (("new", {}), ("old", old))}
    assert found["new"] == 2 and found["old"] == 0, found  # the test can fail


def test_colour_steps_keep_grey_pairs_whose_grey_step_flips_on_gravel():
    # close pipes on gravel (benchmark frames, 640x480, 0.8 and 0.9 m): one border's grey step
    # flips sign along it (the pipe is between bright and dark stones), so the grey step-sign
    # test rejected the true pair; in the colour-opponent channel the step keeps its sign
    frames = _bench_frames((387, 846), CAM)
    assert all(res.truth.fully_in_view for res in frames)
    # (their grey steps also change sign in few long runs, so grey_step_max_sign_changes
    # keeps them too: off for "old")
    old = {"colour_step_consistency": 2.0, "grey_step_max_sign_changes": -1}
    found = {name: _correct_detections(frames, kw, name)
             for name, kw in (("new", {}), ("old", old))}
    assert found["new"] == 2 and found["old"] == 0, found  # the test can fail
    # a line crossing a true border at a few degrees (its grey step flips where it leaves the
    # border) has the pipe on one side of its colour side windows; the colour steps are taken
    # next to the edge, where they flip too (sand, clear water, 320x240)
    cam = CameraModel.default(320, 240)
    assert _wrong_detections(_bench_frames((695,), cam), cam, {}) == 0


def test_strip_polish_straightens_borders_that_leave_the_rim():
    # close pipes on gravel (benchmark frames, 640x480, 1.1 and 2.4 m): a field joint and
    # growth patches at one border, where the pipe's step fades, let the refined Hough line
    # follow the border along part of its length and leave it by 5-9 px at one end (wrong
    # detections); the strip projection along the whole border finds the straight border
    frames = _bench_frames((1066, 1159), CAM)
    assert all(res.truth.fully_in_view for res in frames)
    found = _correct_detections(frames, {}, "new")
    assert found == 2, found
    # (segment_polish and inlier_polish, after it, re-locate these two borders too: off for
    # "old")
    assert _wrong_detections(frames, CAM, {"strip_polish": False, "segment_polish": 0,
                                           "inlier_polish": False}) == 2  # the test can fail
    # the same at 320x240 (gravel, clear and moderate water, 1.8-3.6 m)
    cam = CameraModel.default(320, 240)
    _assert_no_wrong_but_without(_bench_frames((647, 664, 943), cam), cam,
                                 {"strip_polish": False}, 3)


def test_strip_polish_takes_the_stronger_step_at_a_slightly_lower_support():
    # benchmark frames at 640x480: a mid-range pipe on gravel (moderate water, 1.8 m, seed 2),
    # one on tiles (murky water, 2.2 m, seed 9) and one on gravel partly in view (clear water,
    # 2.6 m, seed 10): the refined Hough line of one border crosses the true border at 1-2
    # degrees (one end 1.5-4.3 px, the other 5.0-13 px off): its stations find edge points of
    # the border along one part and of stones or tile edges beside it along the other, as
    # many as the true border's stations. The strip projection puts it on the border (within
    # 0.8 px) with a larger step (11.8 vs 10.8, 19.7 vs 11.9, 34.9 vs 32.4 DN) at a support
    # 0.00-0.02 lower, which the strict "larger support" rule of strip_polish refused
    frames = (_bench_frames((606,), CAM, seed=2) + _bench_frames((716,), CAM, seed=9)
              + _bench_frames((1117,), CAM, seed=10))
    assert [res.truth.fully_in_view for res in frames] == [True, True, False]
    _assert_found_only_with_defaults(frames, CAM, {"strip_polish_support_slack": 0.0})
    assert _wrong_detections(frames, CAM, {"strip_polish_support_slack": 0.0}) == 3
    # 640 px width and above only: at 320x240 the strip line of a close pipe's border (gravel,
    # moderate water, 0.9 m, seed 3) moved onto its dark rim, 4 px off (6.5 px at 640), with a
    # larger step (38.6 vs 32.5 DN) at a support 0.04 lower
    cam = CameraModel.default(320, 240)
    assert _correct_at(_bench_frames((1077,), cam, seed=3), cam, {}) == 1


def test_segment_polish_relocates_borders_along_growth_and_field_joints():
    # close and mid-range pipes (benchmark frames, 640x480, moderate water: sand 0.84-0.92 m
    # seeds 9, 10, 13, the last partly in view; seed 1 frame 666, which colour_partner also
    # fixes, is in test_either_round_8_rule_fixes_a_border_beside_growth): bright green
    # growth patches or a light field joint touch one border's silhouette over part of its
    # length, where the floor-to-pipe step has the other sign; the stations followed the
    # growth's inner edge and strip_polish's signed projection averaged the step to about
    # zero there, so the border was refined 1.1-2.3 deg tilted, 4.6-8.9 px off (wrong
    # detections). The strip projection cut into segments, each step of its own sign, finds
    # the silhouette (then within 0.1-0.9 px)
    frames = (_bench_frames((322,), CAM, seed=9) + _bench_frames((178,), CAM, seed=10)
              + _bench_frames((495,), CAM, seed=13))
    assert [res.truth.fully_in_view for res in frames] == [True, True, False]
    # (inlier_polish, after it, re-locates these borders too: off for "old")
    _assert_found_only_with_defaults(frames, CAM, {"segment_polish": 0, "inlier_polish": False})
    assert _wrong_detections(frames, CAM, {"segment_polish": 0,
                                           "inlier_polish": False}) == 3  # the test can fail


def test_either_round_8_rule_fixes_a_border_beside_growth():
    # seed 1 frame 666 (gravel, moderate water, 0.84 m, 640x480): the border along growth
    # was refined 8.9 px off (a wrong detection). colour_partner pairs the true partner,
    # which failed a grey per-line test (within 0.1 px), and segment_polish alone
    # re-locates the wrong border (within 1.8 px): correct with either, wrong without both
    frames = _bench_frames((666,), CAM, seed=1)
    assert frames[0].truth.fully_in_view
    for off in ({"segment_polish": 0}, {"colour_partner": False}):
        assert _wrong_detections(frames, CAM, off) == 0, off
    _assert_found_only_with_defaults(frames, CAM, {"segment_polish": 0, "colour_partner": False})
    assert _wrong_detections(frames, CAM, {"segment_polish": 0, "colour_partner": False}) == 1


def test_inlier_polish_relocates_a_border_refined_across_growth_or_stones():
    # gravel, clear and moderately turbid water, pipes fully in view at 1.3-1.9 m (benchmark
    # 640x480: seed 2 frame 1428, seed 8 frame 115, seed 11 frame 191): one border was
    # refined through the silhouette over part of its length and along the edges of growth
    # patches inside the pipe or of stones beside it over the rest, 1.0-2.2 deg tilted and
    # 4.4-9.6 px off (wrong detections); strip_polish and segment_polish kept it. The line
    # with the most stations' edge points within 0.5 px, of those within 3 deg and 8 px of
    # it, is the silhouette (8-18 more of 40 stations), measured then within 0.3 px
    frames = (_bench_frames((1428,), CAM, seed=2) + _bench_frames((115,), CAM, seed=8)
              + _bench_frames((191,), CAM, seed=11))
    assert all(res.truth.fully_in_view for res in frames)
    _assert_found_only_with_defaults(frames, CAM, {"inlier_polish": False})
    assert _wrong_detections(frames, CAM, {"inlier_polish": False}) == 3  # the test can fail


def test_an_inlier_polished_border_needs_only_the_colour_partner_limits():
    # sand, moderately turbid water, pipes fully in view at 1.0 and 2.4 m (benchmark 640x480,
    # seed 20 frame 1352, seed 4 frame 819): a border refined 1.9-2.1 deg across the
    # silhouette (4.1-6.8 px off, wrong); inlier_polish finds the silhouette (18-25 more of
    # 40 stations), but beside bright growth its step fraction is 0.21 and its sharpness
    # 1.27 (frame 1352), and the lit pipe inside is as bright as the sand (far-window ratio
    # 0.24, frame 819): within the colour_partner_* limits, not the per-line tests' own
    frames = _bench_frames((1352,), CAM, seed=20) + _bench_frames((819,), CAM, seed=4)
    assert all(res.truth.fully_in_view for res in frames)
    _assert_found_only_with_defaults(frames, CAM, {"inlier_polish_partner_limits": False})
    assert _wrong_detections(frames, CAM, {"inlier_polish_partner_limits": False}) == 2


def test_segment_polish_keeps_a_border_its_stations_do_not_confirm():
    # pipes partly in view at 0.56 and 0.85 m (benchmark frames, 640x480, gravel in clear
    # water seed 7, sand in murky water seed 10): one border is short (110-140 px of inlier
    # span, across an image corner); its segments are short, and the best segmented
    # projection follows the soft shading of the pipe's lit side beside it (ratio 1.14-1.26).
    # Measured, that line turns 1.3-1.6 deg away from the projection's (the re-located
    # borders of pipes fully in view: 0.1-0.6 deg) and would lie 7.7-8.7 px off. (Seed 10's
    # pair comes from the colour fallback with colour_partner off, as before round 8; with it
    # on, from a colour-verified grey pair whose borders segment_polish leaves in place.)
    frames = _bench_frames((914,), CAM, seed=7) + _bench_frames((266,), CAM, seed=10)
    assert all(res.truth.in_view and not res.truth.fully_in_view for res in frames)
    # (inlier_polish, after it, re-locates one of these borders again: off for "old")
    _assert_no_wrong_but_without(frames, CAM, {"segment_polish_max_turn_deg": 90.0,
                                                "colour_partner": False,
                                                "inlier_polish": False}, 2)


def test_projection_borders_keep_the_strip_line_when_it_is_better_supported():
    # far pipes on gravel in moderately turbid water (benchmark frames, 640x480, 3.3 and
    # 3.9 m): the refit of a strip-refined border on 12 long-averaged profiles drifts by 2-4
    # px (the edge points of a faint border scatter) and fails the support or confidence
    # tests; the strip line itself passes them with a larger support
    frames = _bench_frames((1223, 1311), CAM)
    assert all(res.truth.fully_in_view for res in frames)
    found = {name: _correct_detections(frames, kw, name)
             # (with proj_min_step_contrast the refit finds frame 1223's pipe 3.2 px off: 5 DN
             # for "old", as before it)
             # (proj_full_support_snr finds frame 1223's pipe 3.2 px off with the refit too:
             # off for "old")
             for name, kw in (("new", {}), ("old", {"proj_keep_strip_line": False,
                                                    "proj_min_step_contrast": 5.0,
                                                    "proj_full_support_snr": 0.0}))}
    assert found["new"] == 2 and found["old"] == 0, found  # the test can fail
    # a projection pair too narrow for the band tests (two lines 11-15 px apart inside a pipe
    # that is partly in view, gravel, 640x480) is not accepted: it passed them untested
    frames = _bench_frames((269,), CAM)
    assert frames[0].truth.in_view and not frames[0].truth.fully_in_view
    assert _wrong_detections(frames, CAM, {}) == 0


def test_projection_border_found_at_few_stations_counts_its_projected_length(monkeypatch):
    # far pipes on gravel in moderately turbid water (benchmark frames, 640x480, 3.3-4.0 m,
    # seeds 1, 15 and 2): one border's inlier edge points cluster at 3-4 adjacent stations of
    # 12, where the light cone lights the floor most (a 41-52 px inlier span, under
    # min_border_length_px), while the projection found its step along the whole chord
    # (support raised by proj_full_support_snr). proj_support_length credits it with that
    # length; such a border is strip-refined again from its partner's direction
    frames = (_bench_frames((697,), CAM, seed=1) + _bench_frames((144,), CAM, seed=15)
              + _bench_frames((436,), CAM, seed=2))
    assert all(res.truth.fully_in_view for res in frames)
    # (the second projection pass, proj_linear_pass, finds some of them too: off for "old")
    _assert_found_only_with_defaults(frames, CAM, {"proj_support_length": False,
                                                   "proj_linear_pass": False})
    # seed 2 frame 436: the coarse projection's angle was 3 deg off; the short border kept
    # it (strip_refine turns at most proj_angle_step_deg) and lay 6.7 px off. Refined again
    # from the partner's direction it lies within 2 px (the test can fail)
    # a close pipe at the image's edge (tiles, murky water, 2.0 m, seed 18): its partner, 4.4
    # deg off, found at 4 of 12 stations, is no direction to refine the short border from
    frames = frames + _bench_frames((700,), CAM, seed=18)
    assert _wrong_detections(frames, CAM, {}) == 0
    monkeypatch.setattr(projection, "refine_along", lambda fr, m, ref, snr: m)
    assert _wrong_detections(frames[2:3], CAM, {}) == 1


def test_a_short_projection_border_beside_a_wide_band_is_no_far_border():
    # a murky pipe at 0.83 m partly in view, one border visible (sand, benchmark frame of
    # seed 19, 640x480; found after round 9 was measured on that seed): the projection paired
    # the visible border with a short line 122 px away, and proj_support_length credited it
    # its projected length. A far pipe's pair is narrow (the gains: 36-61 px), so the credit
    # stops at proj_support_length_max_width_px
    frames = _bench_frames((1318,), CAM, seed=19)
    assert frames[0].truth.in_view and frames[0].truth.borders_norm is None
    _assert_no_wrong_but_without(frames, CAM, {"proj_support_length_max_width_px": 0.0}, 1)


def test_projection_interior_is_taken_across_the_band():
    # a far pipe on gravel in moderately turbid water (benchmark frame, 640x480, 3.7 m) with
    # large growth patches along its centre line: the centre line alone is at the floor's
    # level in the minus-blue channel, the band at 1/4, 1/2 and 3/4 of its width is not
    frames = _bench_frames((230,), CAM)
    assert frames[0].truth.fully_in_view
    # (the second projection pass, proj_linear_pass, finds it too: off for "old")
    found = {name: _correct_detections(frames, kw, name)
             for name, kw in (("new", {}), ("old", {"proj_interior_across": False,
                                                    "proj_linear_pass": False}))}
    assert found == {"new": 1, "old": 0}, found  # the test can fail


def test_projection_pair_is_rejected_when_the_pipe_continues_beyond_a_border():
    # a pipe partly in view in a corner (sand, clear water, benchmark frame, 640x480): with the
    # projections on the finer pyramid level (proj_width_px 320) its visible border is paired
    # with the edge of a growth patch inside it, and beyond the patch lies the pipe again, at
    # the band's level in the band profile (0.8 of the way from the outside level to it)
    wide = {"proj_width_px": 320}
    frames = _bench_frames((1021,), CAM)
    assert frames[0].truth.in_view and not frames[0].truth.fully_in_view
    n_wrong = {"new": _wrong_detections(frames, CAM, wide),
               "old": _wrong_detections(frames, CAM, {**wide, "proj_max_outer_return": 10.0})}
    assert n_wrong == {"new": 0, "old": 1}, n_wrong  # the test can fail
    # beyond a true pipe's borders the floor stays at its level (about 0): a far pipe on
    # gravel in moderately turbid water (3.8 m, borders 5 and 8 DN) and a pipe in murky water
    # (1.6 m) that this level finds are kept
    frames = _bench_frames((856, 951), CAM)
    assert all(res.truth.fully_in_view for res in frames)
    assert _correct_detections(frames, wide, "new") == 2


def test_a_close_pipe_border_is_not_paired_with_a_grout_line_beside_it():
    # tiled floor, pipe fully in view at 0.8-1.0 m (benchmark seed 2, 640x480): the pipe's
    # border paired with a grout line parallel to it just outside the pipe (confidence 1.0,
    # above the band-test gate). The grout line's side overshoots in the band profile and is
    # sharp; the pipe's border (its soft dark rim) is not, which kept the pair when the
    # overshoot test needed both borders sharp (wrong before, 5 of 5; verified with the
    # detector of the commit before this test)
    frames = _bench_frames((331, 622, 1168, 1195, 1321), CAM, seed=2)
    assert all(res.truth.fully_in_view for res in frames)
    # (pair_colour_min_interior rejects some of these pairs too, the pipe's colour beyond a
    # border: off for "old")
    _assert_no_wrong_but_without(frames, CAM, {"band_max_overshoot_confident": 10.0,
                                               "pair_colour_min_interior": -255.0}, 4)


@pytest.mark.parametrize("seed, ks", [(8, (616,)), (11, (1161,))])
def test_a_pipe_border_is_not_paired_with_a_grout_line_the_next_tile_lies_beyond(seed, ks):
    # tiled floor, clear water, pipe fully in view at 0.7 m (benchmark seeds 8 and 11,
    # 640x480): the pipe's border paired with a grout line's side at 200-600 px (confidence
    # 1.0; every other test passed it). Beyond the grout line the band profile returns to the
    # tile's level inside the band (0.76-0.85 of the way), and the band is tile, no more
    # coloured than the floor beyond (-57 and -54 DN); the pipe's own pair is found instead
    frames = _bench_frames(ks, CAM, seed=seed)
    assert all(res.truth.fully_in_view for res in frames)
    _assert_found_only_with_defaults(frames, CAM, {"band_max_outer_return": 10.0})


@pytest.mark.parametrize("seed, ks", [(3, (207, 724)), (4, (409, 843))])
def test_two_grout_line_sides_around_one_tile_with_the_tiles_beyond_are_no_pair(seed, ks):
    # tiled floor, clear and moderately turbid water, the pipe partly or not in view at
    # 0.7-0.8 m (benchmark seeds 3 and 4, 640x480): the sides of two grout lines around one
    # tile made a pair of confidence 1.0 (wrong or false before, 2 of 2 per seed); beyond
    # each grout line lies the next tile (returns 0.82-1.11), and the band is tile
    frames = _bench_frames(ks, CAM, seed=seed)
    _assert_no_wrong_but_without(frames, CAM, {"band_max_outer_return": 10.0}, 2)


@pytest.mark.parametrize("seed, k, old", [(12, 265, {"band_outer_return_max": 100.0}),
                                          (9, 447, {"band_outer_return_colour": 255.0})])
def test_a_pipe_on_gravel_whose_floor_returns_beyond_a_border_is_kept(seed, k, old):
    # gravel, pipe fully in view at 0.6 and 0.9 m (benchmark seeds 12 and 9, 640x480): beyond
    # a border the band profile returns to or past the band's level (a dark shadow or stone
    # row beside the pipe, lit stones beyond): 2.5 of the way, past the band's level (seed 12,
    # band colour contrast -39 DN: not counted, band_outer_return_max), 0.95 with the
    # red-brown pipe inside (seed 9, 10.9 DN: band_outer_return_colour); without either
    # limit the pair is rejected (seed 12: one border left) or a wrong pair found (seed 9)
    frames = _bench_frames((k,), CAM, seed=seed)
    assert frames[0].truth.fully_in_view
    _assert_found_only_with_defaults(frames, CAM, old)


@pytest.mark.parametrize("seed, ks", [(2, (475,)), (3, (453,))])
def test_a_projection_pair_contradicting_the_grey_border_is_anchored_on_it(seed, ks):
    # gravel, moderately turbid and murky water, pipe fully in view at 2.6 m along the image's
    # left edge and at 1.5 m (benchmark seeds 2 and 3, 640x480): the grey search found one
    # border alone, 0.1 and 1.2 px from the truth; the projection search's pair had a border
    # tilted 1.2-1.6 deg (wrong before: 4.6/5.6 and 0.3/8.0 px), up to 3.8 and 7.1 px from the
    # grey border. Anchored on the grey border, with its partner strip-refined again, both
    # pairs are correct (proj_anchor_min_px)
    frames = _bench_frames(ks, CAM, seed=seed)
    assert all(res.truth.fully_in_view for res in frames)
    _assert_found_only_with_defaults(frames, CAM, {"proj_anchor_max_px": 0.0})


def test_a_projection_pair_contradicting_the_grey_border_is_rejected_when_anchoring_fails():
    # gravel, clear water, pipe in view (benchmark seed 9, 640x480, frame 952): the grey
    # search's single border is 0.6 px from the truth, the projection pair 25 and 78 px off
    # (its nearer border 17 px from the grey one, 7.9 deg). Anchored on the grey border, the
    # partner fails the pair tests: no detection instead of a wrong one
    frames = _bench_frames((952,), CAM, seed=9)
    _assert_no_wrong_but_without(frames, CAM, {"proj_anchor_max_px": 0.0}, 1)


def test_no_pipe_invented_on_one_tile_at_320x240_seed_2():
    # tiled floor, clear water, no pipe in view (benchmark seed 2, 320x240): one tile between
    # the sides of two grout lines (confidence 0.84-1.0), one of them the sharp side that
    # overshoots, the other softer (false detections before, 3 of 3)
    cam = CameraModel.default(320, 240)
    frames = _bench_frames((410, 700, 1079), cam, seed=2)
    assert not any(res.truth.in_view for res in frames)
    _assert_no_wrong_but_without(frames, cam, {"band_max_overshoot_confident": 10.0}, 2)


@pytest.mark.parametrize("width, ks", [(640, (12, 972)), (320, (923, 1342))])
def test_a_mixed_polarity_pair_must_be_salient(width, ks):
    # benchmark seed 2: a confident pair whose band is brighter than one side and darker than
    # the other, with a stronger step inside it: two grout-line sides around a tile under the
    # light cone's fall-off (640: frame 12, no pipe in view), a pipe border paired with an
    # edge beyond the pipe (gravel, murky; tiles, moderate, pipe partly in view)
    cam = CameraModel.default(width, width * 3 // 4)
    frames = _bench_frames(ks, cam, seed=2)
    # (mixed_polarity_max_sharpness rejects one of the 320x240 pairs too: off for "old")
    # (pair_colour_min_interior rejects some of these pairs too, the pipe's colour beyond a
    # border: off for "old")
    # (band_max_outer_return rejects some of these pairs too, the next tile beyond a grout
    # line's side: off for "old")
    _assert_no_wrong_but_without(frames, cam, {"band_check_mixed_polarity": False,
                                               "mixed_polarity_max_sharpness": 10.0,
                                               "pair_colour_min_interior": -255.0,
                                               "band_max_outer_return": 10.0}, 2)


def test_no_pipe_invented_between_grout_lines_on_the_colour_channel():
    # tiled floor, clear water, no pipe in view, 2.9 m (benchmark seed 2, 640x480): the
    # colour-fallback pair of two grout-line sides several tiles apart, grout lines inside the
    # band as deep as outside it (texture inside 0.88 and 0.98 of the border step, under
    # band_max_inside_texture; false detections before, 2 of 2)
    frames = _bench_frames((700, 1117), CAM, seed=2)
    assert not any(res.truth.in_view for res in frames)
    _assert_no_wrong_but_without(frames, CAM, {"colour_max_inside_texture": 100.0}, 2)


@pytest.mark.parametrize("width, seed, ks", [(640, 1, (1064, 1458)), (320, 2, (126, 152, 243))])
def test_a_grey_border_is_not_paired_with_a_soft_shadow_edge(width, seed, ks):
    # pipe in view at 0.9-1.2 m on sand, gravel and tiles (benchmark frames): a grey pair of a
    # border and the soft edge of the pipe's shadow or of shading (sharpness 0.15-0.19, above
    # pair_min_sharpness, below grey_pair_min_sharpness)
    cam = CameraModel.default(width, width * 3 // 4)
    frames = _bench_frames(ks, cam, seed=seed)
    assert all(res.truth.in_view for res in frames)
    # (pair_max_axis_tilt_deg rejects one of the 320x240 pairs too: off for "old")
    # (pair_colour_min_interior rejects some of these pairs too, the pipe's colour beyond a
    # border: off for "old")
    _assert_no_wrong_but_without(frames, cam, {"grey_pair_min_sharpness": 0.0,
                                               "pair_max_axis_tilt_deg": 90.0,
                                               "pair_colour_min_interior": -255.0}, len(ks))


@pytest.mark.parametrize("width, seed, ks", [(320, 3, (148, 969, 1184, 1394)), (640, 2, (801,))])
def test_a_border_is_not_paired_with_a_faint_floor_edge_beside_the_pipe(width, seed, ks):
    # tiled floor, pipe in view (benchmark seed 3, 320x240, 2.9-3.8 m; seed 2, 640x480, 0.6 m):
    # the pipe's border paired with the near side of a grout line beside it. The band is the
    # floor between them, brighter than the pipe and darker than the floor beyond the grout
    # line (mixed polarity), and the grout edge's step is 0.16-0.25 of the border's; at
    # 320x240 the grout line is too blurred for thin_partner_sharpness (wrong before, 5 of 5).
    # mixed_polarity_max_sharpness rejects the pairs whose grout edge is sharp too, so it is
    # off for "old" as well
    cam = CameraModel.default(width, width * 3 // 4)
    frames = _bench_frames(ks, cam, seed=seed)
    assert all(res.truth.in_view for res in frames)
    # (pair_colour_min_interior rejects some of these pairs too, the pipe's colour beyond a
    # border, and partner_direct's lines change frame 801's candidates: off for "old")
    _assert_no_wrong_but_without(frames, cam, {"mixed_polarity_min_step_ratio": 0.0,
                                               "mixed_polarity_max_sharpness": 10.0,
                                               "pair_colour_min_interior": -255.0,
                                               "partner_direct": 0}, len(ks))


@pytest.mark.parametrize("width, seed, ks", [(640, 3, (486, 1088, 1309)), (320, 3, (4, 42, 708)),
                                             (320, 2, (789,))])
def test_a_mixed_polarity_pair_has_no_border_as_sharp_as_a_grout_line(width, seed, ks):
    # tiled floor (benchmark seeds 3 and 2): confident pairs whose band is brighter than one
    # side and darker than the other, one border the side of a grout line (0.71-1.18 sharp):
    # a close pipe's only border in view paired with a grout line, two grout-line sides a
    # tile apart with the pipe partly in view (seed 3, 640x480: 0.7-0.8 m; 320x240), one tile
    # with no pipe in view (seed 2, 320x240, false before). A pipe's mixed-polarity pairs are
    # those at the light cone's edge in turbid water, blurred (wrong or false before, 7 of 7)
    cam = CameraModel.default(width, width * 3 // 4)
    frames = _bench_frames(ks, cam, seed=seed)
    # (pair_colour_min_interior rejects some of these pairs too, the pipe's colour beyond a
    # border: off for "old")
    # (band_max_outer_return rejects some of these pairs too, the next tile beyond a grout
    # line's side: off for "old")
    _assert_no_wrong_but_without(frames, cam, {"mixed_polarity_max_sharpness": 10.0,
                                               "pair_colour_min_interior": -255.0,
                                               "band_max_outer_return": 10.0}, len(ks))


@pytest.mark.parametrize("width, ks", [(320, (194, 429, 625, 1011, 1318)), (640, (184, 350))])
def test_the_borders_of_a_pair_converge_no_faster_than_a_pipe(width, ks):
    # gravel and sand (benchmark seed 3): a pipe border paired with a line a few degrees off
    # it (a Hough line across the other border, a chain of stones), the pair's lines meeting
    # as a pipe's borders would if its axis were tilted 35-67° out of the image plane; the
    # camera's tilt over the floor is at most 28° in the benchmark (wrong before, 7 of 7)
    cam = CameraModel.default(width, width * 3 // 4)
    frames = _bench_frames(ks, cam, seed=3)
    assert all(res.truth.in_view for res in frames)
    # (pair_colour_min_interior rejects some of these pairs too, the pipe's colour beyond a
    # border: off for "old")
    _assert_no_wrong_but_without(frames, cam, {"pair_max_axis_tilt_deg": 90.0,
                                               "pair_colour_min_interior": -255.0}, len(ks))


def test_axis_tilt_of_two_lines():
    # parallel lines: no tilt; lines meeting at f from the principal point: 45°
    cam = CameraModel.default(640, 480)
    from pipeline_servo.vision.detector.lines import axis_tilt_deg

    horiz = np.array([0.0, 1.0, -cam.cy])  # v = cy
    assert axis_tilt_deg(cam, horiz, np.array([0.0, 1.0, -cam.cy - 50.0])) == 0.0
    X = np.array([cam.cx + cam.fx, cam.cy, 1.0])  # the vanishing point, f to the right
    other = np.cross(X, np.array([cam.cx, cam.cy + 40.0, 1.0]))
    assert axis_tilt_deg(cam, horiz, other / np.linalg.norm(other[:2])) == pytest.approx(45.0)


def _correct_at(frames, cam, overrides, max_px_at_640=3.0):
    """Frames with a detection whose borders are both within ``max_px_at_640`` of the truth."""
    p = DetectorParams.from_params({**overrides, "tracking": False})
    limit = max_px_at_640 * cam.width / 640.0
    n = 0
    for res in frames:
        d = LineDetector(p, cam).detect(res.image)
        n += (d.borders is not None and res.truth.borders_norm is not None
              and max(border_errors(d, res.truth, cam)[1]) <= limit)
    return n


@pytest.mark.parametrize("width, seed, ks", [(640, 4, (9, 1118, 1310)), (640, 3, (770,)),
                                             (320, 1, (0, 397)), (320, 4, (101,))])
def test_a_pipe_border_with_the_pipe_colour_inside_is_no_thin_line_side(width, seed, ks):
    # gravel, clear and moderately turbid water, pipe fully in view at 0.9-1.9 m (benchmark
    # seeds 1, 3, 4): the pipe's lit side against a bright floor is a weak step as sharp as
    # a grout line's side, and its dark rim (or its shadow beside it) overshoots in the band
    # profile, so thin_partner_sharpness or band_max_overshoot_confident rejected the true
    # pair (one border found, or a wrong pair instead: seed 4 frame 1310). In the
    # colour-opponent channel both borders have the red-brown pipe inside (correct before:
    # 0 of 7)
    cam = CameraModel.default(width, width * 3 // 4)
    frames = _bench_frames(ks, cam, seed=seed)
    assert all(res.truth.fully_in_view for res in frames)
    _assert_found_only_with_defaults(frames, cam, {"colour_vetoes_thin_line": False})
    # mono input: no colour, the rules apply as before
    mono = [dataclasses.replace(res, image=cv2.cvtColor(res.image, cv2.COLOR_BGR2GRAY))
            for res in frames]
    assert _correct_at(mono, cam, {}) == _correct_at(mono, cam, {"colour_vetoes_thin_line": False})


def test_two_grout_line_sides_are_not_a_coloured_pair():
    # tiled floor, pipe partly in view (benchmark seed 2, 640x480, 0.9 m): the sides of two
    # parallel grout lines, a tile apart. A dark grout line is less cyan than the tiles, so
    # both borders' colour-opponent steps point into the band as a pipe's would; but the
    # band's centre is the tile, bluer than the floor beyond a border, which
    # thin_line_colour_min_interior rejects (wrong without it)
    frames = _bench_frames((1213,), CAM, seed=2)
    assert frames[0].truth.in_view and not frames[0].truth.fully_in_view
    # (band_max_outer_return rejects some of these pairs too, the next tile beyond a grout
    # line's side: off for "old")
    _assert_no_wrong_but_without(frames, CAM, {"thin_line_colour_min_interior": -255.0,
                                               "band_max_outer_return": 10.0}, 1)


@pytest.mark.parametrize("width, ks", [(640, (28, 1375)), (320, (80, 155, 983))])
def test_a_grey_pair_with_the_pipe_colour_beyond_a_border_is_rejected(width, ks):
    # tiled floor and gravel (benchmark seed 2): a close pipe's border paired with a grout
    # line or a line of stones beside the pipe, confidence 0.5-1.0 (640x480: 0.9 m, tiles;
    # 320x240), and a tile with no pipe in view (320x240, frame 983). The band is floor:
    # in the colour-opponent channel its centre is 60-155 DN less red than the floor beyond
    # one border, where the pipe is (wrong or false before, 5 of 5)
    cam = CameraModel.default(width, width * 3 // 4)
    frames = _bench_frames(ks, cam, seed=2)
    # (partner_direct's lines change frame 28's candidates so that its wrong pair is not
    # chosen either: off for "old")
    # (band_max_outer_return rejects some of these pairs too, the next tile beyond a grout
    # line's side: off for "old")
    _assert_no_wrong_but_without(frames, cam, {"pair_colour_min_interior": -255.0,
                                               "partner_direct": 0,
                                               "band_max_outer_return": 10.0}, len(ks))


@pytest.mark.parametrize("seed, ks", [(2, (322,)), (4, (929, 1395))])
def test_a_shorter_edge_beside_a_border_is_no_thin_line_twin(seed, ks):
    # gravel, clear and moderately turbid water, pipe fully in view at 1.0-1.6 m (benchmark
    # seeds 2 and 4, 640x480): an opposite-polarity edge 3-6 px beside a true border (the
    # outer edge of the pipe's shadow, stones) with 0.38-0.55 of its support made the border
    # a thin line's side, and the pipe was lost or paired wrongly (correct before: 0 of 3)
    frames = _bench_frames(ks, CAM, seed=seed)
    assert all(res.truth.fully_in_view for res in frames)
    # (the projection search on the flattened image finds frame 1395's pipe too, and so does
    # the colour search with colour_interior_along: both off for "old")
    _assert_found_only_with_defaults(frames, CAM, {"thin_line_twin_support_ratio": 0.0,
                                                   "proj_flatten_px": 0.0,
                                                   "colour_interior_along": 0.5})


def test_a_faint_second_border_the_screen_ranked_out_is_measured_in_the_partner_search():
    # gravel, clear water, pipe fully in view at 1.4 m (benchmark seed 4, 640x480, frame
    # 131): one border is strong; the other is faint (10 DN) but runs the pipe's length.
    # The screen ranks it after eight shorter, stronger texture lines, so the grey search
    # found one border only and the projection search a pair 3.4 px off (wrong before).
    # partner_direct measures it anyway: both borders within 1 px. (Without it,
    # proj_anchor_min_px anchors that projection pair on the grey border and corrects it
    # too: off for "old")
    frames = _bench_frames((131,), CAM, seed=4)
    assert frames[0].truth.fully_in_view
    _assert_found_only_with_defaults(frames, CAM, {"partner_direct": 0,
                                                   "proj_anchor_max_px": 0.0})


def test_a_short_line_beside_the_pipe_is_no_direct_partner():
    # gravel, moderately turbid water, pipe fully in view at 0.9 m (benchmark seed 4,
    # 640x480, frame 528): the lines partner_direct measures include two edges 5 px outside
    # the weak border with 0.42-0.45 support against the strong border's 1.0; paired with
    # it they made a wrong detection. partner_direct_support_ratio drops them (the two
    # borders of a pipe in view run the same length)
    frames = _bench_frames((528,), CAM, seed=4)
    assert frames[0].truth.fully_in_view
    # (grey_step_max_sign_changes now keeps the true pair, ranked before the wrong one, and
    # segment_polish and inlier_polish re-locate the wrong partner onto the border: all off
    # for "old")
    _assert_no_wrong_but_without(frames, CAM, {"partner_direct_support_ratio": 0.0,
                                               "grey_step_max_sign_changes": -1,
                                               "segment_polish": 0,
                                               "inlier_polish": False}, 1)


def test_the_colour_fallback_measures_no_direct_partner():
    # sand, murky water, 2.0 m (benchmark seed 3, 320x240, frame 599): the colour fallback's
    # first border is weak (0.5 support) and partner_direct's lines on the sand were as long;
    # measured on the colour channel they made a pair 34-40 px off. partner_direct runs on
    # the grey channel only, and at 640 px width and more (this frame fails if it runs on
    # the colour channel at 320x240)
    cam = CameraModel.default(320, 240)
    frames = _bench_frames((599,), cam, seed=3)
    assert _wrong_detections(frames, cam, {}) == 0


def test_a_close_dark_pipe_with_a_faint_border_on_shaded_gravel_is_kept_by_its_smooth_band():
    # gravel, moderately turbid water, pipe fully in view at 0.55 m (benchmark seed 5,
    # 640x480, frame 1220): a close dark pipe between lit gravel (114 DN step) and gravel in
    # the light cone's shade (13 DN), so its band is darker than one side and brighter than
    # the other and its faint border failed mixed_polarity_min_step_ratio (0.12 < 0.27): one
    # border found. The band hides the gravel: its Weber texture is 0.45 of the floor's
    # beyond the borders (bands of floor: 0.67 or more), and mixed_polarity_smooth_band
    # keeps the pair: both borders within 3 px
    frames = _bench_frames((1220,), CAM, seed=5)
    assert frames[0].truth.fully_in_view
    _assert_found_only_with_defaults(frames, CAM, {"mixed_polarity_smooth_band": 0.0})


def test_the_smooth_band_rule_is_off_at_320x240():
    # gravel, murky water (benchmark seed 3, 320x240, frame 531): at 320x240
    # mixed_polarity_smooth_band kept a pair with a border 13 px off (smoothness 0.43), so it
    # runs at 640 px width and more only (a compromise, as partner_direct's)
    cam = CameraModel.default(320, 240)
    frames = _bench_frames((531,), cam, seed=3)
    assert _wrong_detections(frames, cam, {}) == 0


def test_the_other_border_of_a_pipe_along_the_image_edge_is_measured():
    # gravel, clear and moderately turbid water, pipes fully in view at 1.5-1.6 m along the
    # image's left edge (benchmark seed 3 frame 437, seed 5 frame 336, 640x480): the other
    # border runs 9-22 px from the edge, within the reach of the far windows (about 25 px),
    # so the measurement dropped it whatever its step and only one border was found.
    # partner_edge measures the partner search's Hough lines there with the side windows
    # only: both borders within 3 px
    frames = _bench_frames((437,), CAM, seed=3) + _bench_frames((336,), CAM, seed=5)
    assert all(res.truth.fully_in_view for res in frames)
    _assert_found_only_with_defaults(frames, CAM, {"partner_edge": False})


@pytest.mark.parametrize("seed, ks", [(4, (528,)), (8, (915,)), (10, (292, 414))])
def test_a_grey_step_flipping_in_long_runs_is_a_pipe_border(seed, ks):
    # gravel, clear and moderately turbid water, close pipes fully in view at 0.6-0.9 m
    # (benchmark seeds 4, 8 and 10, 640x480): a field joint or a growth patch along one
    # border, or bright gravel beside part of it, so its grey step changes sign along it
    # (grey_step_consistency 0.02-0.36) and, under the growth and at the joint, so does its
    # colour-opponent step (colour_step_consistency fails): one border found. Along 32
    # stations its step changes sign 1-4 times (long runs: the coating, the joint, the
    # patch); grey_step_max_sign_changes keeps the pair: both borders within 1 px
    frames = _bench_frames(ks, CAM, seed=seed)
    assert all(res.truth.fully_in_view for res in frames)
    _assert_found_only_with_defaults(frames, CAM, {"grey_step_max_sign_changes": -1})


def test_a_line_crossing_the_border_is_not_kept_by_its_step_runs():
    # gravel, moderately turbid water, close pipes fully in view at 0.8 and 1.05 m
    # (benchmark seed 10, 640x480, frames 456 and 981): a line crossing the pipe's border
    # at 2-4 degrees, from a growth patch's edge inside the pipe to the floor beyond, changes
    # its step sign 2-3 times too (where it crosses), but has edge points along part of its
    # length only (support 0.40-0.45); grey_step_runs_min_support rejects it (wrong pairs,
    # 20 and 35 px off, without it)
    frames = _bench_frames((456, 981), CAM, seed=10)
    assert all(res.truth.fully_in_view for res in frames)
    # (inlier_polish re-locates one of these wrong borders: off for "old")
    _assert_no_wrong_but_without(frames, CAM, {"grey_step_runs_min_support": 0.0,
                                               "inlier_polish": False}, 2)


def test_a_coloured_pair_is_not_rejected_by_its_dark_rim_in_the_band_profile():
    # gravel, moderately turbid and murky water, pipes fully in view at 2.0 and 0.95 m
    # (benchmark seed 9, 640x480, frames 823 and 1191): the pair's weaker border is a faint
    # grey step (3-8 DN) whose dark rim overshoots (5.2 steps) or leaves the band profile
    # rough at that step's scale (1.8-2.0), above band_max_overshoot or band_max_roughness,
    # so the true pair (confidence under band_check_confidence) was rejected: one border
    # found. In the colour-opponent channel both borders' steps point into the band and its
    # centre is as red as the pipe: colour_vetoes_band_overshoot keeps it (both within 0.4 px)
    frames = _bench_frames((823, 1191), CAM, seed=9)
    assert all(res.truth.fully_in_view for res in frames)
    _assert_found_only_with_defaults(frames, CAM, {"colour_vetoes_band_overshoot": False})


def test_the_colour_veto_of_the_band_overshoot_is_off_at_320x240():
    # gravel, clear and moderately turbid water (benchmark seeds 3 and 5, 320x240, frames
    # 509 and 795): at 320x240 colour_vetoes_band_overshoot kept wrong pairs (6 new wrong or
    # false detections on seeds 1-11), so it runs at 640 px width and more only
    cam = CameraModel.default(320, 240)
    frames = _bench_frames((509,), cam, seed=3) + _bench_frames((795,), cam, seed=5)
    assert _wrong_detections(frames, cam, {}) == 0


def test_a_line_along_growth_inside_the_pipe_is_not_kept_by_its_step_runs():
    # tiled floor, clear water, pipe partly in view (benchmark seed 12, 640x480, frame 980):
    # a line along the edges of growth patches inside the pipe flips its step at each patch
    # (4 times, in long runs), but the pipe lies beyond it: the band is no more coloured
    # than beyond it (0 DN), and grey_step_runs_min_colour rejects the pair (wrong without)
    frames = _bench_frames((980,), CAM, seed=12)
    assert frames[0].truth.in_view and not frames[0].truth.fully_in_view
    _assert_no_wrong_but_without(frames, CAM, {"grey_step_runs_min_colour": -255.0}, 1)


@pytest.mark.parametrize("seed, ks", [(9, (936,)), (10, (734,)), (12, (936,))])
def test_a_colour_verified_partner_may_fail_a_grey_per_line_test(seed, ks):
    # gravel and tiles, clear and moderately turbid water, close pipes fully in view at
    # 0.8-1.1 m (benchmark seeds 9, 10 and 12, 640x480; seed 1 frame 666, which
    # segment_polish also fixes: test_either_round_8_rule_fixes_a_border_beside_growth): the
    # other border was refined within 0.3 px but failed one grey per-line test: the
    # far-window step (the lit pipe 12-20 px inside as bright as the floor beyond: ratio
    # 0.13-0.20), or the sharpness and step fraction (the dark rim: 1.27-1.86 and
    # 0.25-0.27), so one border was found. The band between the two has the
    # pipe's colour (colour steps into it along both borders, 34-113 DN more coloured than
    # the floor beyond): colour_partner pairs it
    frames = _bench_frames(ks, CAM, seed=seed)
    assert all(res.truth.fully_in_view for res in frames)
    _assert_found_only_with_defaults(frames, CAM, {"colour_partner": False})


def test_two_grout_line_sides_are_no_colour_verified_pair():
    # tiled floor, moderately turbid water, pipe partly in view at 0.57 m (benchmark seed 7,
    # 640x480, frame 684): the two sides of different grout lines around a tile, one failing
    # the far-window test (ratio 0.075: a thin line's side), pass coloured_pair's lenient
    # colour test (-4 DN); colour_partner_min_far_ratio and colour_partner_min_colour each
    # reject the pair (wrong without both)
    frames = _bench_frames((684,), CAM, seed=7)
    assert frames[0].truth.in_view
    _assert_no_wrong_but_without(frames, CAM, {"colour_partner_min_far_ratio": 0.0,
                                               "colour_partner_min_colour": -10.0}, 1)


def test_of_two_refinements_of_one_border_with_equal_support_the_passing_one_is_kept():
    # gravel, moderately turbid water, pipe fully in view at 1.2 m (benchmark seed 7,
    # 640x480, frame 495): two Hough lines refined onto the faint other border, support 0.97
    # both; the first measured failed the step and sharpness tests (4.5 DN, 1.53), the other
    # passed (5.9 DN, 1.09), and dedupe kept the first: one border found
    frames = _bench_frames((495,), CAM, seed=7)
    assert frames[0].truth.fully_in_view
    _assert_found_only_with_defaults(frames, CAM, {"dedupe_prefer_ok": False})


def test_a_colour_verified_direct_partner_may_be_shorter():
    # gravel, moderately turbid water, pipe fully in view at 1.45 m (benchmark seed 8,
    # 640x480, frame 309): the partner search's direct line on the other border has 0.68 of
    # the good border's support (partner_direct_support_ratio 0.7: dropped); the pair has
    # the pipe's colour between its borders (25 DN), colour_partner_support_ratio keeps it
    frames = _bench_frames((309,), CAM, seed=8)
    assert frames[0].truth.fully_in_view
    _assert_found_only_with_defaults(frames, CAM, {"colour_partner_support_ratio": 1.0})


def test_a_colour_verified_partner_runs_as_long_as_the_border():
    # gravel, clear water, pipe partly in view in the image's corner at 1.4 m (benchmark seed
    # 8, 640x480, frame 590): growth along the lower border; the line along the coating's edge
    # inside it (5-9 px off) fails the sharpness test (1.36) and its band is the pipe's colour,
    # but it has 0.53 of the other border's support: a colour-verified partner needs
    # partner_direct_support_ratio of it too, as a direct partner line (wrong without)
    frames = _bench_frames((590,), CAM, seed=8)
    assert frames[0].truth.in_view
    _assert_no_wrong_but_without(frames, CAM, {"partner_direct_support_ratio": 0.5}, 1)


def test_a_close_pipe_with_growth_on_its_centre_line_keeps_its_colour_pair():
    # gravel, moderately turbid and clear water, pipe fully in view at 0.9 m (benchmark seed
    # 18, 640x480, frames 472 and 1367): the grey search found one border; the colour
    # fallback found both (support 0.72-0.97, 0.1-0.3 px from the truth), but growth patches
    # and a field joint cover the centre line over more than half the pipe's length, no more
    # red than the floor: the centre reached colour_interior_ratio at 37 and 44 % of the
    # stations (median test: rejected, one border). colour_interior_along keeps the pair
    frames = _bench_frames((472, 1367), CAM, seed=18)
    assert all(res.truth.fully_in_view for res in frames)
    _assert_found_only_with_defaults(frames, CAM, {"colour_interior_along": 0.5})


def test_a_gravel_band_coloured_in_places_is_no_colour_pair():
    # gravel, moderately turbid water, no pipe / pipe in view elsewhere (benchmark seed 18,
    # 640x480, frames 626 and 1042): colour pairs between chains of stone edges whose centre
    # reaches colour_interior_ratio at 36 and 35 % of the stations, as a close pipe's with
    # growth on it; their borders are shorter (support 0.53 and 0.47):
    # colour_interior_along_support keeps the median test for them (false and wrong without)
    frames = _bench_frames((626, 1042), CAM, seed=18)
    _assert_no_wrong_but_without(frames, CAM, {"colour_interior_along_support": 0.0}, 2)


def test_a_far_pipe_at_the_light_cones_edge_is_found_with_the_shading_as_a_local_plane():
    # far pipes at 3.85 and 4.0 m on gravel in moderately turbid water, near the image's edge
    # (benchmark seed 6 frame 703, seed 19 frame 565, 640x480): the light cone's shading
    # rises steeply towards the image's edge, and its Gaussian-weighted mean (proj_flatten_px)
    # lags behind it there: the residual ramp adds to the inner border's step and takes from
    # the outer one's (2.5 and 5.4 robust spreads, the inner 5.9 and 6.3; frame 565's pair
    # ranked first, its outer border 3.3 DN under proj_min_step_contrast), and nothing was
    # found (no_pipe). With the shading as the local plane (proj_linear_pass) the outer
    # borders stand at 4.6 and 8.6 spreads, measured on the channel flattened alike
    frames = _bench_frames((703,), CAM, seed=6) + _bench_frames((565,), CAM, seed=19)
    assert all(res.truth.fully_in_view for res in frames)
    _assert_found_only_with_defaults(frames, CAM, {"proj_linear_pass": False})


@pytest.mark.parametrize("seed, ks, old", [(4, (352, 979), {"proj_linear_min_width_px": 0.0}),
                                           (1, (640,), {"proj_linear_max_width_px": 0.0})])
def test_the_linear_projection_pass_pairs_only_a_far_pipes_width(seed, ks, old):
    # the second projection pass (proj_linear_pass) on frames where nothing else was found
    # (benchmark, 640x480): gravel at 0.65-0.8 m with no pipe in view (seed 4 frames 352 and
    # 979), a false pair 17.6-18.5 px wide between chains of stones; a close pipe at 1.5 m in
    # murky water (seed 1 frame 640), a pair 88 px wide with a border on a field joint,
    # 12.5 px off. A far pipe (the pass's task) is 26-48 px wide
    frames = _bench_frames(ks, CAM, seed=seed)
    _assert_no_wrong_but_without(frames, CAM, old, len(ks))
