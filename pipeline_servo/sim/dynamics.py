r"""Rigid body in a fluid: the plant of the simulations (Sec. 2.2, Eqs. 1–4, Table 1).

State (:class:`PlantState`): position ``p`` of the centre of buoyancy B in the world frame
(NED) [m], attitude ``R`` (body FRD → world), body velocity over ground ``V`` [m/s] and angular
velocity ``Ω`` [rad/s], both in B.

The current ``v_f`` is a constant world vector [m/s]; in B it reads ``V_f = Rᵀ v_f`` and the
velocity relative to the fluid is ``V_h = V − V_f``. The momentum equations are Kirchhoff's
equations on ``W_h = [V_h; Ω]`` (Eqs. 2, 3c, 3d, with the translational momentum in the last
term of (3d), see the reading notes of the paper)::

    Π_th = M V_h + Dᵀ Ω,          Π_rh = J Ω + D V_h                                     (2)
    d/dt Π_th = Π_th × Ω + F_c + F_gb + F_d(V_h)                                          (3c)
    d/dt Π_rh = Π_rh × Ω + Π_th × V_h + Γ_c + Γ_g + Γ_d(Ω)                                 (3d)

Since ``M_T`` (Eq. 1) is constant, ``M_T [V̇_h; Ω̇] = rhs`` and, because ``Ṙ = R Ω_×``,

    d/dt V_f = Ṙᵀ v_f = (R Ω_×)ᵀ v_f = −Ω_× Rᵀ v_f = −Ω × V_f,    so    V̇ = V̇_h − Ω × V_f.

The disturbance terms ``Δ_F``, ``Δ_Γ`` of Eq. (5) are therefore *not* modelled: they arise from
this true model whenever ``v_f ≠ 0``. Restoring terms: ``F_gb = (m g − F_b) Rᵀe3`` with
``F_b = 1.047 m g`` (positively buoyant: ``F_gb`` points up, ≈ 73.8 N for Table 1) and
``Γ_g = m g r_G × Rᵀe3``. Damping (Eq. 4) acts on ``V_h`` and ``Ω``.

Integration: fixed-step classical RK4 in its Runge–Kutta–Munthe-Kaas form on SO(3) × R⁹ — the
attitude is advanced as ``R exp(θ_×)`` with ``θ`` integrated by RK4 from
``θ̇ = dexp⁻¹_{−θ}(Ω) ≈ Ω + ½ θ × Ω + (1/12) θ × (θ × Ω)`` (enough terms for order 4), so ``R``
stays a rotation up to rounding; one Newton step of the polar decomposition removes the rounding
drift after every step. The wrench ``(F_c, Γ_c)`` is held constant over a step (zero-order hold,
as a digital controller applies it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline_servo.geometry import Mat3, Vec3
from pipeline_servo.model import VehicleModel

Vec6 = NDArray[np.float64]
"""Shape (6,)."""

STATE_SIZE = 18
"""Length of the flat state ``[p (3), R row-major (9), V (3), Ω (3)]``."""

MAX_STEP = 0.1
"""Largest accepted integration step [s]; the plant's fastest poles are a few rad/s."""


class DynamicsError(ValueError):
    """Bad input to the plant (wrong shapes, non-finite values, non-positive step)."""


def _vec3(x: ArrayLike, name: str) -> Vec3:
    v = np.array(x, dtype=float).reshape(-1)
    if v.shape != (3,):
        raise DynamicsError(f"{name} must have 3 components, got shape {np.shape(x)}")
    if not np.isfinite(v).all():
        raise DynamicsError(f"{name} has non-finite components: {v}")
    return v


def _readonly(a: NDArray[np.float64]) -> NDArray[np.float64]:
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class PlantState:
    """True state of the simulated vehicle (never shared with a controller).

    Attributes:
        p: (3,) position of B (centre of buoyancy) in the world frame, NED [m].
        R: (3, 3) attitude, body FRD → world NED (``x_A = R x_B``).
        V: (3,) velocity of B over ground, body FRD [m/s].
        Omega: (3,) angular velocity of B w.r.t. the world, body FRD [rad/s].

    The arrays are read-only copies. ``R`` must be a rotation to within ``1e-6``.
    """

    p: Vec3 = field(default_factory=lambda: np.zeros(3))
    R: Mat3 = field(default_factory=lambda: np.eye(3))
    V: Vec3 = field(default_factory=lambda: np.zeros(3))
    Omega: Vec3 = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        for name in ("p", "V", "Omega"):
            object.__setattr__(self, name, _readonly(_vec3(getattr(self, name), name)))
        R = np.array(self.R, dtype=float)
        if R.shape != (3, 3) or not np.isfinite(R).all():
            raise DynamicsError(f"R must be a finite (3, 3) matrix, got shape {R.shape}")
        err = float(np.max(np.abs(R.T @ R - np.eye(3))))
        if err > 1e-6 or np.linalg.det(R) < 0.0:
            raise DynamicsError(f"R is not a rotation matrix (|RᵀR − I|max = {err:.3g})")
        object.__setattr__(self, "R", _readonly(R))

    @classmethod
    def _trusted(cls, x: Tup) -> PlantState:
        """State from a flat ``[p, R row-major, V, Ω]`` of finite floats, ``R`` a rotation.

        No checks (the caller guarantees both): the integrator's fast path.
        """
        a = np.array(x, dtype=float)
        a.setflags(write=False)
        st = object.__new__(cls)
        object.__setattr__(st, "p", a[0:3])
        object.__setattr__(st, "R", a[3:12].reshape(3, 3))
        object.__setattr__(st, "V", a[12:15])
        object.__setattr__(st, "Omega", a[15:18])
        return st

    def as_vector(self) -> NDArray[np.float64]:
        """The flat state ``[p, R row-major, V, Ω]``, shape (18,)."""
        return np.concatenate([self.p, self.R.reshape(-1), self.V, self.Omega])

    @classmethod
    def from_vector(cls, x: ArrayLike) -> PlantState:
        """Inverse of :meth:`as_vector`."""
        a = np.asarray(x, dtype=float).reshape(-1)
        if a.shape != (STATE_SIZE,):
            raise DynamicsError(f"flat plant state must have {STATE_SIZE} entries, got {a.size}")
        return cls(p=a[0:3], R=a[3:12].reshape(3, 3), V=a[12:15], Omega=a[15:18])

    @property
    def g_b(self) -> Vec3:
        """``Rᵀ e3``: gravity direction in B (what the IMU's attitude gives)."""
        return self.R[2, :].copy()


@dataclass(frozen=True)
class StateDerivative:
    """Time derivative of a :class:`PlantState` (Eqs. 3a–3d).

    Attributes:
        p_dot: ``ṗ = R V`` [m/s, world].
        R_dot: ``Ṙ = R Ω_×`` [1/s].
        V_dot: ``V̇ = V̇_h − Ω × V_f`` [m/s², body].
        Omega_dot: ``Ω̇`` [rad/s², body].
    """

    p_dot: Vec3
    R_dot: Mat3
    V_dot: Vec3
    Omega_dot: Vec3


# --------------------------------------------------------------------------- fast kernel
# The integrator works on tuples of Python floats: for 3- and 6-vectors this is several times
# faster than numpy's per-call overhead (measured ≈ 4×). R is a row-major 9-tuple.
Tup = tuple[float, ...]


def _mv6(m: Tup, x: Tup) -> Tup:
    """``m @ x`` for a row-major 6×6 ``m``."""
    x0, x1, x2, x3, x4, x5 = x
    return tuple(
        m[k] * x0 + m[k + 1] * x1 + m[k + 2] * x2 + m[k + 3] * x3 + m[k + 4] * x4 + m[k + 5] * x5
        for k in (0, 6, 12, 18, 24, 30)
    )


def _mm3(a: Tup, b: Tup) -> Tup:
    """``a @ b`` for row-major 3×3 matrices."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = b
    return (
        a0 * b0 + a1 * b3 + a2 * b6, a0 * b1 + a1 * b4 + a2 * b7, a0 * b2 + a1 * b5 + a2 * b8,
        a3 * b0 + a4 * b3 + a5 * b6, a3 * b1 + a4 * b4 + a5 * b7, a3 * b2 + a4 * b5 + a5 * b8,
        a6 * b0 + a7 * b3 + a8 * b6, a6 * b1 + a7 * b4 + a8 * b7, a6 * b2 + a7 * b5 + a8 * b8,
    )


def _mv3(a: Tup, x: float, y: float, z: float) -> Tup:
    """``a @ (x, y, z)`` for a row-major 3×3 ``a``."""
    return (
        a[0] * x + a[1] * y + a[2] * z,
        a[3] * x + a[4] * y + a[5] * z,
        a[6] * x + a[7] * y + a[8] * z,
    )


def _exp3(x: float, y: float, z: float) -> Tup:
    """Rodrigues' formula ``exp(w_×) = I + a w_× + b w_×²`` for ``w = (x, y, z)``."""
    th2 = x * x + y * y + z * z
    if th2 < 1e-16:
        a, b = 1.0, 0.5
    else:
        th = math.sqrt(th2)
        a = math.sin(th) / th
        b = (1.0 - math.cos(th)) / th2
    xx, yy, zz, xy, xz, yz = x * x, y * y, z * z, x * y, x * z, y * z
    # w_×² = w wᵀ − |w|² I
    return (
        1.0 - b * (yy + zz), -a * z + b * xy, a * y + b * xz,
        a * z + b * xy, 1.0 - b * (xx + zz), -a * x + b * yz,
        -a * y + b * xz, a * x + b * yz, 1.0 - b * (xx + yy),
    )


def _dexpinv(th: Tup, w: Tup) -> Tup:
    """``θ̇ = dexp⁻¹_{−θ}(w) ≈ w + ½ θ × w + (1/12) θ × (θ × w)`` (enough for order 4).

    For ``R(t) = R₀ exp(θ(t)_×)`` and ``Ṙ = R w_×`` (body angular velocity, right
    trivialisation) the bracket of odd order changes sign w.r.t. the usual left form.
    """
    t0, t1, t2 = th
    w0, w1, w2 = w
    c0, c1, c2 = t1 * w2 - t2 * w1, t2 * w0 - t0 * w2, t0 * w1 - t1 * w0
    d0, d1, d2 = t1 * c2 - t2 * c1, t2 * c0 - t0 * c2, t0 * c1 - t1 * c0
    k = 1.0 / 12.0
    return (w0 + 0.5 * c0 + k * d0, w1 + 0.5 * c1 + k * d1, w2 + 0.5 * c2 + k * d2)


@dataclass(frozen=True)
class PlantConstants:
    """A :class:`VehicleModel` flattened to Python floats for the fast integrator.

    ``M_T`` and ``M_T⁻¹`` are row-major 36-tuples, the damping diagonals 6-tuples
    ``(D_V…, D_Ω…)``; ``rest`` is ``m g − F_b`` [N] and ``mg_rG = m g r_G`` [N·m].
    Non-diagonal damping matrices are rejected (Table 1's are diagonal).
    """

    M_T: Tup
    M_T_inv: Tup
    d_lin: Tup
    d_quad: Tup
    rest: float
    mg_rG: Tup

    @classmethod
    def from_model(cls, model: VehicleModel) -> PlantConstants:
        """Precompute ``M_T``, ``M_T⁻¹`` (Eq. 1) and the restoring and damping coefficients."""
        for name in ("D_Vl", "D_Vq", "D_Omega_l", "D_Omega_q"):
            Dm = np.asarray(getattr(model, name))
            if (Dm - np.diag(np.diag(Dm)) != 0.0).any():
                raise DynamicsError(f"{name} must be diagonal for the plant integrator")
        M_T = np.array(model.M_T)

        def diag6(a: str, b: str) -> Tup:
            return tuple(float(v) for v in np.r_[np.diag(getattr(model, a)),
                                                  np.diag(getattr(model, b))])

        return cls(
            M_T=tuple(float(v) for v in M_T.reshape(-1)),
            M_T_inv=tuple(float(v) for v in np.linalg.inv(M_T).reshape(-1)),
            d_lin=diag6("D_Vl", "D_Omega_l"),
            d_quad=diag6("D_Vq", "D_Omega_q"),
            rest=float(model.weight_minus_buoyancy),
            mg_rG=tuple(float(v) for v in model.mass * model.g * np.asarray(model.r_G)),
        )


def _acc(c: PlantConstants, R: Tup, V: Tup, W: Tup, FG: Tup, vf: Tup | None) -> Tup:
    """``(V̇, Ω̇)`` from Eqs. (3c)–(3d): ``M_T [V̇_h; Ω̇] = rhs``, ``V̇ = V̇_h − Ω × V_f``.

    ``R`` row-major 9-tuple, ``V``/``W`` = V, Ω, ``FG`` = (F_c, Γ_c), ``vf`` world current or
    ``None``. Returns the 6-tuple ``(V̇, Ω̇)``.
    """
    g0, g1, g2 = R[6], R[7], R[8]  # Rᵀ e3 = third row of R
    w0, w1, w2 = W
    if vf is None:
        v0, v1, v2 = V
    else:  # V_h = V − Rᵀ v_f
        f0 = R[0] * vf[0] + R[3] * vf[1] + R[6] * vf[2]
        f1 = R[1] * vf[0] + R[4] * vf[1] + R[7] * vf[2]
        f2 = R[2] * vf[0] + R[5] * vf[1] + R[8] * vf[2]
        v0, v1, v2 = V[0] - f0, V[1] - f1, V[2] - f2
    # momenta (Eq. 2): [Π_th; Π_rh] = M_T W_h
    p0, p1, p2, r0, r1, r2 = _mv6(c.M_T, (v0, v1, v2, w0, w1, w2))
    nv = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    nw = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    dl, dq, k = c.d_lin, c.d_quad, c.rest
    a, b, e = c.mg_rG
    rhs = (
        # Π_th × Ω + F_c + F_gb + F_d(V_h)                                              (3c)
        p1 * w2 - p2 * w1 + FG[0] + k * g0 - (dl[0] + nv * dq[0]) * v0,
        p2 * w0 - p0 * w2 + FG[1] + k * g1 - (dl[1] + nv * dq[1]) * v1,
        p0 * w1 - p1 * w0 + FG[2] + k * g2 - (dl[2] + nv * dq[2]) * v2,
        # Π_rh × Ω + Π_th × V_h + Γ_c + m g r_G × Rᵀe3 + Γ_d(Ω)                          (3d)
        r1 * w2 - r2 * w1 + p1 * v2 - p2 * v1 + FG[3] + b * g2 - e * g1 - (dl[3] + nw * dq[3]) * w0,
        r2 * w0 - r0 * w2 + p2 * v0 - p0 * v2 + FG[4] + e * g0 - a * g2 - (dl[4] + nw * dq[4]) * w1,
        r0 * w1 - r1 * w0 + p0 * v1 - p1 * v0 + FG[5] + a * g1 - b * g0 - (dl[5] + nw * dq[5]) * w2,
    )
    dv0, dv1, dv2, dw0, dw1, dw2 = _mv6(c.M_T_inv, rhs)
    if vf is not None:  # V̇ = V̇_h + d/dt(Rᵀ v_f) = V̇_h − Ω × V_f
        dv0 -= w1 * f2 - w2 * f1
        dv1 -= w2 * f0 - w0 * f2
        dv2 -= w0 * f1 - w1 * f0
    return (dv0, dv1, dv2, dw0, dw1, dw2)


def rk4_step_tuples(
    c: PlantConstants,
    p: Tup,
    R: Tup,
    V: Tup,
    W: Tup,
    FG: Tup,
    dt: float,
    vf: Tup | None = None,
) -> tuple[Tup, Tup, Tup, Tup]:
    """One RKMK4 step on float tuples (no validation): the fast path of :func:`step`.

    ``p``, ``V``, ``W`` = Ω are 3-tuples, ``R`` a row-major 9-tuple, ``FG`` = (F_c, Γ_c) held
    constant over the step, ``vf`` the world current or ``None``. Returns ``(p, R, V, Ω)``.
    """
    h2 = 0.5 * dt
    # stage 1 (θ = 0, dexp⁻¹_0 = identity)
    k1 = _acc(c, R, V, W, FG, vf)
    pd1 = _mv3(R, *V)
    t1 = W
    # stage 2
    th = (h2 * t1[0], h2 * t1[1], h2 * t1[2])
    R2 = _mm3(R, _exp3(*th))
    V2 = (V[0] + h2 * k1[0], V[1] + h2 * k1[1], V[2] + h2 * k1[2])
    W2 = (W[0] + h2 * k1[3], W[1] + h2 * k1[4], W[2] + h2 * k1[5])
    k2 = _acc(c, R2, V2, W2, FG, vf)
    pd2 = _mv3(R2, *V2)
    t2 = _dexpinv(th, W2)
    # stage 3
    th = (h2 * t2[0], h2 * t2[1], h2 * t2[2])
    R3 = _mm3(R, _exp3(*th))
    V3 = (V[0] + h2 * k2[0], V[1] + h2 * k2[1], V[2] + h2 * k2[2])
    W3 = (W[0] + h2 * k2[3], W[1] + h2 * k2[4], W[2] + h2 * k2[5])
    k3 = _acc(c, R3, V3, W3, FG, vf)
    pd3 = _mv3(R3, *V3)
    t3 = _dexpinv(th, W3)
    # stage 4
    th = (dt * t3[0], dt * t3[1], dt * t3[2])
    R4 = _mm3(R, _exp3(*th))
    V4 = (V[0] + dt * k3[0], V[1] + dt * k3[1], V[2] + dt * k3[2])
    W4 = (W[0] + dt * k3[3], W[1] + dt * k3[4], W[2] + dt * k3[5])
    k4 = _acc(c, R4, V4, W4, FG, vf)
    pd4 = _mv3(R4, *V4)
    t4 = _dexpinv(th, W4)
    s = dt / 6.0
    p_n = tuple(p[i] + s * (pd1[i] + 2.0 * pd2[i] + 2.0 * pd3[i] + pd4[i]) for i in range(3))
    V_n = tuple(V[i] + s * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) for i in range(3))
    W_n = tuple(
        W[i] + s * (k1[i + 3] + 2.0 * k2[i + 3] + 2.0 * k3[i + 3] + k4[i + 3]) for i in range(3)
    )
    Rn = _mm3(R, _exp3(*(s * (t1[i] + 2.0 * t2[i] + 2.0 * t3[i] + t4[i]) for i in range(3))))
    # one Newton step of the polar decomposition, R (3 I − RᵀR) / 2: removes rounding drift
    RT = (Rn[0], Rn[3], Rn[6], Rn[1], Rn[4], Rn[7], Rn[2], Rn[5], Rn[8])
    E = _mm3(RT, Rn)
    N = tuple((1.5 if i in (0, 4, 8) else 0.0) - 0.5 * E[i] for i in range(9))
    return p_n, _mm3(Rn, N), V_n, W_n


def _tup(a: ArrayLike) -> Tup:
    return tuple(np.asarray(a, dtype=float).reshape(-1).tolist())


def _finite_tup3(x: ArrayLike, name: str) -> Tup:
    """``_tup(_vec3(x, name))`` with a fast path for a float64 array of shape (3,)."""
    if isinstance(x, np.ndarray) and x.shape == (3,) and x.dtype == np.float64:
        t = tuple(x.tolist())
        if math.isfinite(t[0]) and math.isfinite(t[1]) and math.isfinite(t[2]):
            return t
    return _tup(_vec3(x, name))


def _current(v_f_world: ArrayLike) -> Tup | None:
    v = _finite_tup3(v_f_world, "v_f_world")
    return None if v == (0.0, 0.0, 0.0) else v


def _check_dt(dt: float) -> float:
    d = float(dt)
    if not (math.isfinite(d) and 0.0 < d <= MAX_STEP):
        raise DynamicsError(f"dt must lie in (0, {MAX_STEP}] s, got {dt}")
    return d


def derivatives(
    model: VehicleModel,
    state: PlantState,
    F_c: ArrayLike,
    Gamma_c: ArrayLike,
    v_f_world: ArrayLike = (0.0, 0.0, 0.0),
    constants: PlantConstants | None = None,
) -> StateDerivative:
    """Right-hand side of Eqs. (3a)–(3d) at ``state``.

    Args:
        model: the true vehicle (Table 1 by default).
        state: the plant state.
        F_c: control force [N, body, at B].
        Gamma_c: control torque [N·m, body, about B].
        v_f_world: constant current ``v_f`` [m/s, world NED].
        constants: optional :class:`PlantConstants` of ``model`` (speed only).
    """
    c = constants if constants is not None else PlantConstants.from_model(model)
    FG = _tup(_vec3(F_c, "F_c")) + _tup(_vec3(Gamma_c, "Gamma_c"))
    acc = np.array(
        _acc(c, _tup(state.R), _tup(state.V), _tup(state.Omega), FG, _current(v_f_world))
    )
    R = np.array(state.R)
    x, y, z = state.Omega
    Om_x = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return StateDerivative(p_dot=R @ state.V, R_dot=R @ Om_x, V_dot=acc[:3], Omega_dot=acc[3:])


def step(
    model: VehicleModel,
    state: PlantState,
    F_c: ArrayLike,
    Gamma_c: ArrayLike,
    dt: float,
    v_f_world: ArrayLike = (0.0, 0.0, 0.0),
    constants: PlantConstants | None = None,
) -> PlantState:
    """Advance ``state`` by ``dt`` [s] with the wrench held constant (RKMK4 on SO(3)).

    Raises :class:`DynamicsError` on bad input or when the result is not finite (the plant
    diverged); the input state is never modified.
    """
    c = constants if constants is not None else PlantConstants.from_model(model)
    h = _check_dt(dt)
    FG = _finite_tup3(F_c, "F_c") + _finite_tup3(Gamma_c, "Gamma_c")
    p, R, V, W = rk4_step_tuples(
        c, tuple(state.p.tolist()), tuple(state.R.reshape(-1).tolist()),
        tuple(state.V.tolist()), tuple(state.Omega.tolist()), FG, h, _current(v_f_world),
    )
    x = p + R + V + W
    if not all(map(math.isfinite, x)):
        raise DynamicsError("the plant state became non-finite (divergence)")
    # The result is a rotation to rounding by construction (R exp(θ_×), then one Newton step of
    # the polar decomposition), so the state is built without re-checking RᵀR = I.
    return PlantState._trusted(x)


def kinetic_energy(
    model: VehicleModel, state: PlantState, v_f_world: ArrayLike = (0.0, 0.0, 0.0)
) -> float:
    """Kinetic energy of the body–fluid system ``E_T = ½ W_hᵀ M_T W_h`` [J] (Eq. 1).

    ``W_h = [V − Rᵀ v_f; Ω]`` uses the velocity relative to the fluid.
    """
    V_h = np.asarray(state.V) - np.asarray(state.R).T @ _vec3(v_f_world, "v_f_world")
    W = np.concatenate([V_h, state.Omega])
    return 0.5 * float(W @ model.M_T @ W)


def potential_energy(model: VehicleModel, state: PlantState) -> float:
    """Potential of the restoring terms [J]: ``−(m g − F_b) e3ᵀp − m g e3ᵀ R r_G``.

    Its rate is ``−F_gbᵀ V − Γ_gᵀ Ω`` (NED: ``z`` grows downwards), so in still water without
    damping and control ``kinetic_energy + potential_energy`` is conserved.
    """
    return -model.weight_minus_buoyancy * float(state.p[2]) - model.mass * model.g * float(
        (state.R @ model.r_G)[2]
    )
