r"""Girona 500 thruster model: allocation, saturation and first-order lag (Sec. 5.2).

Five fixed thrusters (positions about the centre of buoyancy B, body FRD, directions unit):

=====  ===================  =============================  ================================
 idx    role                 position [m]                   direction
=====  ===================  =============================  ================================
 0      surge/yaw, port      ``(0, −l_h, 0)``               ``+e1``
 1      surge/yaw, stbd      ``(0, +l_h, 0)``               ``+e1``
 2      heave/pitch, bow     ``(+l_v, 0, 0)``               ``+e3``
 3      heave/pitch, stern   ``(−l_v, 0, 0)``               ``+e3``
 4      sway                 ``(0, 0, 0)``                  ``+e2``
=====  ===================  =============================  ================================

with ``l_h = 0.4`` m and ``l_v = 0.35`` m. Thruster ``i`` with thrust ``t_i`` [N] applies the
wrench ``b_i t_i``, ``b_i = [d_i; r_i × d_i]``; ``B = [b_0 … b_4]`` is the 6×5 configuration
matrix. Its roll row is zero: **no roll torque can be produced** (Γ_c1 ≡ 0, as on Girona 500).

Allocation: the pseudo-inverse of ``B`` restricted to the five actuated DOFs (surge, sway,
heave, pitch, yaw). For this layout the restricted 5×5 matrix is square and invertible, so every
achievable wrench (``Γ_1 = 0``, thrusts within limits) is reproduced exactly; a requested roll
torque is ignored (and counted). Saturation clips each thruster to ``±t_max`` (≈ 98 N at full
speed); the thrust then follows the saturated command through a first-order lag
``τ ṫ = t_cmd − t``, discretised exactly: ``t_{k+1} = t_cmd + (t_k − t_cmd) e^{−Δt/τ}``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline_servo.geometry import Vec3

N_THRUSTERS = 5
ACTUATED_DOFS = (0, 1, 2, 4, 5)
"""Wrench components ``(F_x, F_y, F_z, Γ_x, Γ_y, Γ_z)`` the thrusters can produce (no Γ_x)."""

ROLL_TORQUE_TOLERANCE = 1e-9
"""|Γ_c1| [N·m] above which an allocation request counts as asking for roll torque."""


SATURATION_TOLERANCE = 1e-6
"""Relative margin below ``max_thrust`` from which a command counts as saturated."""


class ThrusterError(ValueError):
    """Bad thruster configuration or command."""


def _arr(x: ArrayLike, n: int, name: str) -> NDArray[np.float64]:
    a = np.array(x, dtype=float).reshape(-1)
    if a.shape != (n,):
        raise ThrusterError(f"{name} must have {n} components, got shape {np.shape(x)}")
    if not np.isfinite(a).all():
        raise ThrusterError(f"{name} has non-finite components: {a}")
    return a


@dataclass(frozen=True)
class ThrusterConfig:
    """Geometry and limits of the Girona 500 thrusters.

    Attributes:
        lever_horizontal: ``l_h`` [m], lateral offset of the surge/yaw pair, range (0, 2].
        lever_vertical: ``l_v`` [m], longitudinal offset of the heave/pitch pair, range (0, 2].
        max_thrust: ``t_max`` [N] per thruster at full speed, range (0, 1000], default 98.
        time_constant: ``τ`` [s] of the first-order thrust lag, range [0, 5]; 0 = no lag.
    """

    lever_horizontal: float = 0.4
    lever_vertical: float = 0.35
    max_thrust: float = 98.0
    time_constant: float = 0.1

    def __post_init__(self) -> None:
        for name, lo, hi, lo_open in (
            ("lever_horizontal", 0.0, 2.0, True),
            ("lever_vertical", 0.0, 2.0, True),
            ("max_thrust", 0.0, 1000.0, True),
            ("time_constant", 0.0, 5.0, False),
        ):
            v = float(getattr(self, name))
            ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi
            if not ok:
                raise ThrusterError(f"{name}={v} outside {'(' if lo_open else '['}{lo}, {hi}]")
            object.__setattr__(self, name, v)

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> ThrusterConfig:
        """Build from a mapping with the field names; unknown keys raise :class:`ThrusterError`."""
        known = {"lever_horizontal", "lever_vertical", "max_thrust", "time_constant"}
        unknown = set(params) - known
        if unknown:
            raise ThrusterError(f"unknown thruster parameters: {sorted(unknown)}")
        return cls(**{k: float(v) for k, v in params.items()})

    @property
    def positions(self) -> NDArray[np.float64]:
        """(5, 3) thruster positions w.r.t. B, body FRD [m]."""
        lh, lv = self.lever_horizontal, self.lever_vertical
        return np.array([[0, -lh, 0], [0, lh, 0], [lv, 0, 0], [-lv, 0, 0], [0, 0, 0]], float)

    @property
    def directions(self) -> NDArray[np.float64]:
        """(5, 3) unit thrust directions, body FRD."""
        return np.array([[1, 0, 0], [1, 0, 0], [0, 0, 1], [0, 0, 1], [0, 1, 0]], float)

    # The two matrices below depend on the (frozen) fields only: computed once per config and
    # kept read-only (the simulator calls the allocation at every wrench and B at every step).
    @cached_property
    def B(self) -> NDArray[np.float64]:
        """(6, 5) configuration matrix: column ``i`` = ``[d_i; r_i × d_i]`` (read-only)."""
        d = self.directions
        B = np.vstack([d.T, np.cross(self.positions, d).T])
        B.setflags(write=False)
        return B

    @cached_property
    def allocation_matrix(self) -> NDArray[np.float64]:
        """(5, 6) map wrench → thrusts: the pseudo-inverse on the actuated rows, roll column 0.

        Read-only (computed once per configuration).
        """
        A = np.zeros((N_THRUSTERS, 6))
        A[:, list(ACTUATED_DOFS)] = np.linalg.pinv(self.B[list(ACTUATED_DOFS), :])
        A.setflags(write=False)
        return A


@dataclass(frozen=True)
class ThrusterState:
    """Actual thrusts and saturation bookkeeping (plant side).

    Attributes:
        thrust: (5,) actual thrusts [N].
        saturated: (5,) bool, which thrusters were clipped at the last :func:`step_thrusters`.
        saturated_steps: number of steps in which at least one thruster was clipped.
        saturation_counts: (5,) per thruster, number of steps it was clipped.
        roll_requests: number of steps whose command asked for a roll torque (not producible).
        steps: number of steps taken.
    """

    thrust: NDArray[np.float64] = field(default_factory=lambda: np.zeros(N_THRUSTERS))
    saturated: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(N_THRUSTERS, bool))
    saturated_steps: int = 0
    saturation_counts: NDArray[np.int64] = field(
        default_factory=lambda: np.zeros(N_THRUSTERS, np.int64)
    )
    roll_requests: int = 0
    steps: int = 0

    def __post_init__(self) -> None:
        t = _arr(self.thrust, N_THRUSTERS, "thrust")
        t.setflags(write=False)
        object.__setattr__(self, "thrust", t)
        s = np.array(self.saturated, dtype=bool).reshape(N_THRUSTERS)
        s.setflags(write=False)
        object.__setattr__(self, "saturated", s)
        c = np.array(self.saturation_counts, dtype=np.int64).reshape(N_THRUSTERS)
        c.setflags(write=False)
        object.__setattr__(self, "saturation_counts", c)

    @classmethod
    def _trusted(cls, thrust: NDArray[np.float64], saturated: NDArray[np.bool_],
                 saturated_steps: int, saturation_counts: NDArray[np.int64], roll_requests: int,
                 steps: int) -> ThrusterState:
        """A state from the arrays :func:`step_thrusters` has just computed.

        They are fresh, finite and of the right shapes and types: made read-only, not validated
        again (this is on the per-step path).
        """
        s = object.__new__(cls)
        for name, a in (("thrust", thrust), ("saturated", saturated),
                        ("saturation_counts", saturation_counts)):
            a.setflags(write=False)
            object.__setattr__(s, name, a)
        object.__setattr__(s, "saturated_steps", saturated_steps)
        object.__setattr__(s, "roll_requests", roll_requests)
        object.__setattr__(s, "steps", steps)
        return s


def allocate(config: ThrusterConfig, F_c: ArrayLike, Gamma_c: ArrayLike) -> NDArray[np.float64]:
    """Thrusts (5,) [N] that produce ``(F_c, Γ_c)`` on the actuated DOFs, *before* saturation.

    The roll torque ``Γ_c1`` cannot be produced and is ignored (see :func:`step_thrusters` for
    the count); everything else is reproduced exactly by ``B @ thrust``.
    """
    w = np.concatenate([_arr(F_c, 3, "F_c"), _arr(Gamma_c, 3, "Gamma_c")])
    return config.allocation_matrix @ w


def saturate(
    config: ThrusterConfig, thrust: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Clip each thrust to ``±max_thrust``; returns ``(clipped, flags)``.

    A thruster is flagged when its command is *at or beyond* the limit (within a relative
    ``SATURATION_TOLERANCE``): an upstream controller that already clips its wrench to the
    thrusters' capability sends commands exactly at the limit, and those are saturated too.
    """
    t = _arr(thrust, N_THRUSTERS, "thrust")
    flags = np.abs(t) >= config.max_thrust * (1.0 - SATURATION_TOLERANCE)
    return np.clip(t, -config.max_thrust, config.max_thrust), flags


def step_thrusters(
    config: ThrusterConfig,
    state: ThrusterState,
    command: ArrayLike,
    dt: float,
    roll_requested: bool = False,
) -> ThrusterState:
    """Advance the thrusts by ``dt`` [s] towards the saturated ``command`` (5,) [N].

    First-order lag, exact for a command held over the step:
    ``t ← t_sat + (t − t_sat) e^{−dt/τ}`` (``τ = 0``: ``t ← t_sat``). ``roll_requested`` (from
    :func:`wrench_request`) is only counted.
    """
    h = float(dt)
    if not (math.isfinite(h) and h > 0.0):
        raise ThrusterError(f"dt must be positive and finite, got {dt}")
    t_sat, flags = saturate(config, command)
    tau = config.time_constant
    a = 0.0 if tau == 0.0 else math.exp(-h / tau)
    thrust = t_sat + (np.asarray(state.thrust) - t_sat) * a
    any_sat = bool(flags.any())
    return ThrusterState._trusted(
        thrust=thrust,
        saturated=flags,
        saturated_steps=state.saturated_steps + int(any_sat),
        saturation_counts=np.asarray(state.saturation_counts) + flags.astype(np.int64),
        roll_requests=state.roll_requests + int(bool(roll_requested)),
        steps=state.steps + 1,
    )


def wrench_request(
    config: ThrusterConfig, F_c: ArrayLike, Gamma_c: ArrayLike
) -> tuple[NDArray[np.float64], bool]:
    """``(allocate(F_c, Γ_c), roll_requested)`` with ``roll_requested = |Γ_c1| > tolerance``."""
    G = _arr(Gamma_c, 3, "Gamma_c")
    return allocate(config, F_c, G), bool(abs(G[0]) > ROLL_TORQUE_TOLERANCE)


def applied_wrench(config: ThrusterConfig, thrust: ArrayLike) -> tuple[Vec3, Vec3]:
    """Force [N] and torque [N·m] at B (body FRD) of the thrusts (5,); ``Γ_1 ≡ 0``."""
    w = config.B @ _arr(thrust, N_THRUSTERS, "thrust")
    return w[:3].copy(), w[3:].copy()


def wrench_limits(config: ThrusterConfig) -> tuple[Vec3, Vec3]:
    """Largest producible ``|F_i|`` and ``|Γ_i|`` per axis, one axis at a time (others zero).

    For the default layout: ``F_max = (196, 98, 196)`` N, ``Γ_max = (0, 68.6, 78.4)`` N·m. Each
    value is ``t_max / max_i |A_{i,k}|`` with ``A`` the allocation matrix (the pure-axis request
    that first drives a thruster to its limit).
    """
    A = config.allocation_matrix
    col = np.max(np.abs(A), axis=0)
    lim = np.where(col > 0.0, config.max_thrust / np.where(col > 0.0, col, 1.0), 0.0)
    return lim[:3].copy(), lim[3:].copy()
