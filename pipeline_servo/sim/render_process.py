"""The camera renderer in a child process, so that rendering runs beside the simulation loop.

Pure Python (``multiprocessing``), no ROS. :class:`RenderProcess` builds a
:class:`pipeline_servo.vision.render.Renderer` from the same ``(camera, scene, pipe)`` in a child
process (``spawn``: a fresh interpreter, nothing of the parent's ROS/DDS threads is inherited)
and renders the poses it is sent there, in the order they were sent. Because the renderer is
deterministic for its seed and sees the same sequence of calls, the images are identical to those
of an in-process renderer (``test/test_render_process.py`` checks it).

The simulator's lockstep loop submits the pose of step ``t_k`` when a frame is due and publishes
the image once it is back, at the latest before it waits for that image's borders; with a camera
latency the detector's work and the rendering both overlap the control ticks in between.

Protocol (a duplex :func:`multiprocessing.Pipe`): the parent sends ``(p_B, R, stamp_s)``, the
child answers ``("ok", RenderResult, render_s)`` or ``("error", message, 0.0)`` for each request,
in order; ``None`` ends the child. The child ignores SIGINT (the whole process group gets it from
a terminal or ``sim_loop.sh``): it ends when the parent closes the pipe or dies (EOF), so it
never outlives the parent.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["RenderProcess", "RenderProcessError", "RenderedFrame"]

START_TIMEOUT_S = 60.0
"""Longest wait for the child to build its renderer (an import of numpy and OpenCV) [s]."""


class RenderProcessError(RuntimeError):
    """The render process failed: its renderer raised, it died, or it did not answer in time."""


@dataclass(frozen=True)
class RenderedFrame:
    """One frame back from the child.

    Attributes:
        stamp_s: the stamp it was requested for [s].
        result: the :class:`pipeline_servo.vision.render.RenderResult` (image and ground truth).
        render_s: wall time the child spent rendering it [s].
    """

    stamp_s: float
    result: Any
    render_s: float


def _child_main(conn: Any, camera: Any, scene: Any, pipe: Any, kwargs: dict[str, Any]) -> None:
    """Entry point of the child: build the renderer, then answer requests until ``None``/EOF."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # a child inherits the signal mask of the thread that spawned it: whatever a parent
    # blocks, SIGTERM must still end this process
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        from pipeline_servo.vision.render import Renderer

        renderer = Renderer(camera, scene, pipe, **kwargs)
    except Exception as e:  # reported to the parent, which raises RenderProcessError
        conn.send(("error", f"renderer could not be built: {type(e).__name__}: {e}", 0.0))
        return
    conn.send(("ready", None, 0.0))
    while True:
        try:
            request = conn.recv()
        except (EOFError, OSError):  # the parent closed the pipe or died
            return
        if request is None:
            return
        p_B, R, stamp_s = request
        t0 = time.perf_counter()
        try:
            result = renderer.render(p_B, R, stamp_s)
        except Exception as e:
            answer: tuple[str, Any, float] = ("error", f"{type(e).__name__}: {e}", 0.0)
        else:
            answer = ("ok", result, time.perf_counter() - t0)
        try:
            conn.send(answer)
        except (BrokenPipeError, OSError):
            return


class RenderProcess:
    """A :class:`~pipeline_servo.vision.render.Renderer` in a child process (see the module doc).

    Args:
        camera, scene, pipe: the renderer's arguments (small picklable dataclasses).
        renderer_kwargs: further keyword arguments of ``Renderer``.
        start_timeout_s: longest wait for the child's renderer to be built [s].

    Raises:
        RenderProcessError: the child could not be started or could not build its renderer.
    """

    def __init__(self, camera: Any, scene: Any, pipe: Any,
                 renderer_kwargs: dict[str, Any] | None = None,
                 start_timeout_s: float = START_TIMEOUT_S) -> None:
        ctx = mp.get_context("spawn")
        self._conn, child_conn = ctx.Pipe(duplex=True)
        self._proc = ctx.Process(target=_child_main, name="pipeline_servo-render",
                                 args=(child_conn, camera, scene, pipe,
                                       dict(renderer_kwargs or {})), daemon=True)
        self._pending: deque[float] = deque()
        self._closed = False
        self._proc.start()
        child_conn.close()
        self.render_s = 0.0
        """Wall time the child spent rendering the frames received so far [s]."""
        self.frames = 0
        """Frames received back."""
        if not self._conn.poll(start_timeout_s):
            self.close()
            raise RenderProcessError(f"render process not ready after {start_timeout_s} s")
        kind, message, _ = self._receive()
        if kind != "ready":
            self.close()
            raise RenderProcessError(str(message))

    # ------------------------------------------------------------------ requests
    @property
    def pending(self) -> int:
        """Frames submitted and not yet taken with :meth:`take`."""
        return len(self._pending)

    def submit(self, p_B: ArrayLike, R: ArrayLike, stamp_s: float) -> None:
        """Ask for the frame of the vehicle pose ``(p_B, R)`` (world NED) at ``stamp_s`` [s]."""
        if self._closed:
            raise RenderProcessError("render process is closed")
        request = (np.array(p_B, dtype=float), np.array(R, dtype=float), float(stamp_s))
        try:
            self._conn.send(request)
        except (BrokenPipeError, OSError) as e:
            raise RenderProcessError(f"render process gone: {e}") from e
        self._pending.append(float(stamp_s))

    def ready(self) -> bool:
        """Whether the oldest pending frame is back (never blocks)."""
        return bool(self._pending) and not self._closed and self._conn.poll(0.0)

    def take(self, timeout_s: float | None = None) -> RenderedFrame:
        """The oldest pending frame, waiting at most ``timeout_s`` (``None``: until it comes).

        Raises:
            RenderProcessError: nothing pending, the renderer raised, the child died, or the
                timeout passed.
        """
        if not self._pending:
            raise RenderProcessError("no frame pending")
        if not self._conn.poll(timeout_s):
            alive = self._proc.is_alive()
            raise RenderProcessError(
                f"no frame from the render process after {timeout_s} s"
                + ("" if alive else f" (it exited with status {self._proc.exitcode})"))
        kind, payload, render_s = self._receive()
        stamp_s = self._pending.popleft()
        if kind != "ok":
            raise RenderProcessError(f"renderer failed at t = {stamp_s:.3f} s: {payload}")
        self.frames += 1
        self.render_s += render_s
        return RenderedFrame(stamp_s=stamp_s, result=payload, render_s=render_s)

    def _receive(self) -> tuple[str, Any, float]:
        try:
            return self._conn.recv()
        except (EOFError, OSError) as e:
            raise RenderProcessError(
                f"render process gone (exit status {self._proc.exitcode}): {e!r}") from e

    # ------------------------------------------------------------------ lifetime
    def close(self, timeout_s: float = 2.0) -> int:
        """End the child (idempotent); returns the number of frames it never delivered."""
        dropped = len(self._pending)
        if self._closed:
            return 0
        self._closed = True
        try:
            self._conn.send(None)
            # the child answers every request before it reads the None: take those answers, or
            # it would block on a full pipe
            for _ in range(dropped):
                if not self._conn.poll(timeout_s):
                    break
                self._conn.recv()
        except (BrokenPipeError, EOFError, OSError):
            pass
        self._pending.clear()
        self._conn.close()
        self._proc.join(timeout_s)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(timeout_s)
        return dropped

    def __enter__(self) -> RenderProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
