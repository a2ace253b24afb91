"""The renderer in a child process (``sim.render_process``): same frames, clear errors."""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest

from pipeline_servo.geometry import euler_to_R
from pipeline_servo.sim.pipe_geometry import Pipeline
from pipeline_servo.sim.render_process import RenderProcess, RenderProcessError
from pipeline_servo.vision.camera import CameraModel
from pipeline_servo.vision.render import Renderer, SceneParams


def _args(seed: int = 3) -> tuple[CameraModel, SceneParams, Pipeline]:
    camera = CameraModel.default(width=96, height=72, hfov_deg=55.0,
                                 r_C=np.array([0.5, 0.0, 0.5]))
    return camera, SceneParams(floor="gravel", turbidity=0.4, seed=seed), Pipeline(radius=0.1)


def _poses(n: int) -> list[tuple[np.ndarray, np.ndarray, float]]:
    return [(np.array([0.05 * k, 0.3 - 0.04 * k, -1.7]),
             euler_to_R(0.01 * k, -0.02, 0.2 - 0.03 * k), k / 7.0) for k in range(n)]


@pytest.fixture
def proc():
    p = RenderProcess(*_args())
    yield p
    p.close()


def test_frames_are_those_of_the_in_process_renderer(proc):
    """Same images bit for bit and the same ground truth, in request order, also with several
    requests outstanding (the renderer's noise generator advances frame by frame)."""
    local = Renderer(*_args())
    poses = _poses(6)
    for p_B, R, t in poses[:2]:
        proc.submit(p_B, R, t)
    assert proc.pending == 2
    got = [proc.take(timeout_s=30.0) for _ in range(2)]
    for p_B, R, t in poses[2:]:
        proc.submit(p_B, R, t)
        got.append(proc.take(timeout_s=30.0))
    assert [f.stamp_s for f in got] == [t for _, _, t in poses]
    for frame, (p_B, R, t) in zip(got, poses, strict=True):
        ref = local.render(p_B, R, t)
        assert np.array_equal(frame.result.image, ref.image)
        assert frame.result.truth.in_view == ref.truth.in_view
        assert frame.render_s > 0.0
    assert proc.frames == 6 and proc.pending == 0


def test_another_seed_gives_other_frames(proc):
    """(The comparison above could not pass by accident: the child really uses its arguments.)"""
    other = Renderer(*_args(seed=4))
    p_B, R, t = _poses(1)[0]
    proc.submit(p_B, R, t)
    assert not np.array_equal(proc.take(timeout_s=30.0).result.image,
                              other.render(p_B, R, t).image)


def test_ready_never_blocks_and_take_needs_a_request(proc):
    assert not proc.ready()
    with pytest.raises(RenderProcessError, match="no frame pending"):
        proc.take(timeout_s=0.1)
    p_B, R, t = _poses(1)[0]
    proc.submit(p_B, R, t)
    proc.take(timeout_s=30.0)
    assert not proc.ready()


def test_a_renderer_error_is_reported_and_the_process_goes_on(proc):
    proc.submit(np.array([np.nan, 0.0, -1.7]), np.eye(3), 0.5)
    with pytest.raises(RenderProcessError, match=r"t = 0\.500 s: GeometryError: p_B"):
        proc.take(timeout_s=30.0)
    p_B, R, t = _poses(1)[0]
    proc.submit(p_B, R, t)
    assert proc.take(timeout_s=30.0).result.image.shape == (72, 96, 3)


def test_a_dead_child_is_an_error_not_a_hang(proc):
    os.kill(proc._proc.pid, signal.SIGKILL)
    proc._proc.join(10.0)
    with pytest.raises(RenderProcessError):
        p_B, R, t = _poses(1)[0]
        proc.submit(p_B, R, t)
        proc.take(timeout_s=5.0)


def test_a_renderer_that_cannot_be_built_fails_the_start():
    camera, scene, pipe = _args()
    with pytest.raises(RenderProcessError, match="renderer could not be built"):
        RenderProcess(camera, scene, pipe, renderer_kwargs={"min_visible_fraction": "x"})


def test_close_counts_undelivered_frames_and_ends_the_child():
    p = RenderProcess(*_args())
    for p_B, R, t in _poses(3):
        p.submit(p_B, R, t)
    assert p.close() == 3
    assert not p._proc.is_alive()
    assert p.close() == 0  # idempotent
    with pytest.raises(RenderProcessError, match="closed"):
        p.submit(*_poses(1)[0])


def test_the_child_ignores_sigint():
    """SIGINT reaches the whole process group (a terminal's Ctrl-C, sim_loop.sh): the child
    stays up for the parent to end it, instead of dying with a traceback mid-frame."""
    with RenderProcess(*_args()) as p:
        os.kill(p._proc.pid, signal.SIGINT)
        p_B, R, t = _poses(1)[0]
        p.submit(p_B, R, t)
        assert p.take(timeout_s=30.0).result.image.shape == (72, 96, 3)
        assert p._proc.is_alive()
