r"""Dynamic inner loop: force and torque that make ``(V, Ω)`` track ``(V_r, Ω_r)`` (Prop. 2).

Notation (Sec. 2, body FRD, at the centre of buoyancy B): ``M``, ``D``, ``J`` are the blocks of
``M_T`` (Eq. 1) of the *controller's* model (a :class:`~pipeline_servo.model.VehicleModel`,
separate from the simulated truth), ``Ṽ = V − V_r``, ``Ω̃ = Ω − Ω_r``,
``Π_t = M V + DᵀΩ``, ``Π_r = J Ω + D V``, ``Π̃_t = M Ṽ + DᵀΩ̃``, ``Π̃_r = J Ω̃ + D Ṽ``.

Error dynamics (23), rebuilt from (5c)–(5d) with ``Π_t × V`` in (5d) (NOTES.md); the printed
text lost its tildes::

    M dṼ/dt + Dᵀ dΩ̃/dt = Π_t × Ω̃ + Π̃_t × Ω_r + F_gb + F̄_d + Δ_F + F_r + F_c                (23a)
    D dṼ/dt + J dΩ̃/dt  = Π_r × Ω̃ + Π_t × Ṽ + Π̃_r × Ω_r + Π̃_t × V_r
                         + Γ_g + Γ_d + Δ_Γ + Γ_r + Γ_c                                        (23b)

with the feed-forward terms (as printed after Eq. 23, ``Π_t × V`` version)::

    F_r = −M V̇_r − Dᵀ Ω̇_r + (M V_r + Dᵀ Ω_r) × Ω_r
    Γ_r = −J Ω̇_r − D V̇_r + (J Ω_r + D V_r) × Ω_r + (M V_r + Dᵀ Ω_r) × V_r

Control law (24) as implemented, every tilde restored::

    F_c = −K_V Ṽ − K_iV z_V − Π̃_t × Ω_r + Dᵀ (Ω̃ × Ω_r) + M (Ω̃ × V_r)
          − F_gb − F̃_dr − F_r
    Γ_c = −K_Ω Ω̃ − K_iΩ z_Ω − (J Ω̃) × Ω_r − (Dᵀ Ω̃) × V_r
          − Γ_g − Γ̃_dr − Γ_r

    F̃_dr = −(D_Vl + |V| D_Vq) V_r,     Γ̃_dr = −(D_Ωl + |Ω| D_Ωq) Ω_r                      (25)

``z_V = ∫ Ṽ dt``, ``z_Ω = ∫ Ω̃ dt``. Why these terms: with ``L = ½ W̃ᵀ M_T W̃`` (``W̃ = (Ṽ, Ω̃)``)
the terms ``Ṽᵀ(Π_t × Ω̃) + Ω̃ᵀ(Π_t × Ṽ)`` and ``Ω̃ᵀ(Π_r × Ω̃)`` vanish (skew), and the remaining
cross terms ``Ṽᵀ(Π̃_t × Ω_r) + Ω̃ᵀ(Π̃_r × Ω_r) + Ω̃ᵀ(Π̃_t × V_r)`` are exactly cancelled by the
four cross terms of (24) (using ``Ω̃ᵀ((DṼ) × Ω_r) = −ṼᵀDᵀ(Ω̃ × Ω_r)`` and
``Ω̃ᵀ((MṼ) × V_r) = −ṼᵀM(Ω̃ × V_r)``). With the exact model and ``Δ = 0``::

    dL/dt = −ṼᵀK_VṼ − Ω̃ᵀK_ΩΩ̃ − Ṽᵀ(D_Vl + |V| D_Vq)Ṽ − Ω̃ᵀ(D_Ωl + |Ω| D_Ωq)Ω̃ ≤ 0

and with constant ``Δ_F, Δ_Γ`` the integral terms ``½(z − K_i⁻¹Δ)ᵀK_i(z − K_i⁻¹Δ)`` of
``L_inner`` make the same identity hold (Prop. 2); the tests check both along random states.

Roll not actuated (``roll_actuated=False``, Girona 500, Sec. 5.2): the roll component of the
torque is set to zero, ``Γ_c1 ≡ 0``, after computing (24); the other five components are
unchanged and the roll integrator ``z_Ω1`` is not integrated. Roll is then left to the
restoring moment ``Γ_g1 = −m g z_G sin φ cos θ`` (``r_G = (0, 0, z_G)``, ``z_G > 0``) and roll
damping, and ``dL/dt`` above gains the term ``−Ω̃_1 Γ*_1`` (``Γ*_1`` = the roll torque (24)
would have asked for), so the inner-loop result becomes local. The paper points to
Krupinski et al. (2017, Sec. IV.A) for a dedicated adaptation; that text was not available to
this implementation, and no further modification is made.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline_servo.control.outer_loop import Reference
from pipeline_servo.geometry import Mat3, Vec3, cross, norm
from pipeline_servo.model import VehicleModel


class InnerLoopError(ValueError):
    """Invalid input to the inner loop (non-finite measurement, wrong shape, bad dt)."""


def _diag3(x: Any, name: str, positive: bool) -> tuple[float, float, float]:
    a = np.asarray(x, dtype=float).reshape(-1)
    if a.shape != (3,) or not np.isfinite(a).all():
        raise ValueError(f"{name} must be 3 finite numbers, got {x!r}")
    if positive and (a <= 0.0).any():
        raise ValueError(f"{name} must be positive, got {a.tolist()}")
    if (a < 0.0).any():
        raise ValueError(f"{name} must be non-negative, got {a.tolist()}")
    return (float(a[0]), float(a[1]), float(a[2]))


def _vec(x: ArrayLike, name: str) -> Vec3:
    if isinstance(x, np.ndarray) and x.shape == (3,) and x.dtype == np.float64:
        a0, a1, a2 = x.tolist()  # the common case, checked without numpy's per-call overhead
        if math.isfinite(a0) and math.isfinite(a1) and math.isfinite(a2):
            return x.copy()
    a = np.asarray(x, dtype=float).reshape(-1)
    if a.shape != (3,):
        raise InnerLoopError(f"{name} must have 3 components, got {a.size}")
    if not np.isfinite(a).all():
        raise InnerLoopError(f"{name} has non-finite components: {a}")
    return a.copy()


def _readonly(a: ArrayLike) -> NDArray[np.float64]:
    v = np.array(a, dtype=float).reshape(3)
    v.setflags(write=False)
    return v


@dataclass(frozen=True)
class InnerLoopGains:
    """Diagonal gains of Eq. (24); defaults are those of Sec. 5.1.

    Attributes:
        K_V: diagonal of ``K_V`` [N·s/m], positive.
        K_Omega: diagonal of ``K_Ω`` [N·m·s/rad], positive.
        K_iV: diagonal of ``K_iV`` [N/m], non-negative (0 = no integral action).
        K_iOmega: diagonal of ``K_iΩ`` [N·m/rad], non-negative.
        roll_actuated: false → ``Γ_c1 ≡ 0`` (roll left to the restoring moment).
    """

    K_V: tuple[float, float, float] = (330.8, 922.1, 960.0)
    K_Omega: tuple[float, float, float] = (351.8, 438.7, 280.0)
    K_iV: tuple[float, float, float] = (0.0, 0.0, 0.0)
    K_iOmega: tuple[float, float, float] = (0.0, 0.0, 0.0)
    roll_actuated: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "K_V", _diag3(self.K_V, "K_V", True))
        object.__setattr__(self, "K_Omega", _diag3(self.K_Omega, "K_Omega", True))
        object.__setattr__(self, "K_iV", _diag3(self.K_iV, "K_iV", False))
        object.__setattr__(self, "K_iOmega", _diag3(self.K_iOmega, "K_iOmega", False))
        object.__setattr__(self, "roll_actuated", bool(self.roll_actuated))

    @classmethod
    def from_params(
        cls, params: Mapping[str, Any], ignore: Collection[str] = ()
    ) -> InnerLoopGains:
        """Build from the contract's names ``K_V``, ``K_Omega``, ``K_iV``, ``K_iOmega``, ...

        ``roll_actuated`` too; keys in ``ignore`` are skipped, other unknown keys raise
        :class:`ValueError`.
        """
        names = {f.name for f in fields(cls)}
        unknown = set(params) - names - set(ignore)
        if unknown:
            raise ValueError(f"unknown inner-loop gain parameters: {sorted(unknown)}")
        return cls(**{k: v for k, v in params.items() if k in names})


@dataclass(frozen=True)
class InnerLoopState:
    """Integral states of Eq. (24): ``z_V = ∫Ṽ dt`` [m], ``z_Ω = ∫Ω̃ dt`` [rad] (body)."""

    z_V: Vec3 = field(default_factory=lambda: _readonly(np.zeros(3)))
    z_Omega: Vec3 = field(default_factory=lambda: _readonly(np.zeros(3)))

    def __post_init__(self) -> None:
        object.__setattr__(self, "z_V", _readonly(_vec(self.z_V, "z_V")))
        object.__setattr__(self, "z_Omega", _readonly(_vec(self.z_Omega, "z_Omega")))

    @classmethod
    def _trusted(cls, z_V: NDArray[np.float64], z_Omega: NDArray[np.float64]) -> InnerLoopState:
        """The state :meth:`InnerLoop.step` has just computed.

        Fresh float64 (3,) arrays from validated inputs, checked finite there: made read-only,
        not validated again (this is on the per-tick path).
        """
        s = object.__new__(cls)
        for name, a in (("z_V", z_V), ("z_Omega", z_Omega)):
            a.setflags(write=False)
            object.__setattr__(s, name, a)
        return s


@dataclass(frozen=True)
class Wrench:
    """Control force ``F_c`` [N] and torque ``Γ_c`` [N·m], body FRD, at the CoB."""

    F_c: Vec3
    Gamma_c: Vec3


@dataclass(frozen=True)
class _ModelTerms:
    """The model terms of the control law, computed once: ``M``, ``D``, ``J``.

    ``VehicleModel.M`` and ``.D`` are properties evaluated at every access; these are the same
    arrays (same arithmetic), kept for the controller's lifetime.
    """

    model: VehicleModel
    M: Mat3
    D: Mat3
    J: Mat3

    @classmethod
    def of(cls, model: VehicleModel) -> _ModelTerms:
        """The terms of ``model``."""
        return cls(model, model.M, model.D, model.J)


def _feedforward(t: _ModelTerms, ref: Reference) -> tuple[Vec3, Vec3]:
    M, D, J = t.M, t.D, t.J
    V_r, W_r = np.asarray(ref.V_r, float), np.asarray(ref.Omega_r, float)
    dV_r, dW_r = np.asarray(ref.dV_r, float), np.asarray(ref.dOmega_r, float)
    Pt_r = M @ V_r + D.T @ W_r
    Pr_r = J @ W_r + D @ V_r
    F_r = -M @ dV_r - D.T @ dW_r + cross(Pt_r, W_r)
    G_r = -J @ dW_r - D @ dV_r + cross(Pr_r, W_r) + cross(Pt_r, V_r)
    return F_r, G_r


def feedforward(model: VehicleModel, ref: Reference) -> tuple[Vec3, Vec3]:
    """``(F_r, Γ_r)`` of Eq. (23) (``Π_t × V_r`` in ``Γ_r``, NOTES.md)."""
    return _feedforward(_ModelTerms.of(model), ref)


def _wrench_components(
    terms: _ModelTerms,
    gains: InnerLoopGains,
    ref: Reference,
    V: ArrayLike,
    Omega: ArrayLike,
    g_b: ArrayLike,
    state: InnerLoopState,
) -> tuple[Vec3, Vec3, Vec3, Vec3]:
    """``(F_c, Γ_c)`` of Eq. (24) before the roll constraint, and ``(Ṽ, Ω̃)``."""
    model = terms.model
    Vv, Wv, gv = _vec(V, "V"), _vec(Omega, "Omega"), _vec(g_b, "g_b")
    V_r, W_r = _vec(ref.V_r, "V_r"), _vec(ref.Omega_r, "Omega_r")
    _vec(ref.dV_r, "dV_r")
    _vec(ref.dOmega_r, "dOmega_r")
    M, D, J = terms.M, terms.D, terms.J
    Vt, Wt = Vv - V_r, Wv - W_r
    Pt_t = M @ Vt + D.T @ Wt
    F_r, G_r = _feedforward(terms, ref)
    F_dr = -(model.D_Vl + norm(Vv) * model.D_Vq) @ V_r  # (25)
    G_dr = -(model.D_Omega_l + norm(Wv) * model.D_Omega_q) @ W_r
    F_c = (
        -np.asarray(gains.K_V) * Vt
        - np.asarray(gains.K_iV) * state.z_V
        - cross(Pt_t, W_r)
        + D.T @ cross(Wt, W_r)
        + M @ cross(Wt, V_r)
        - model.F_gb(gv)
        - F_dr
        - F_r
    )
    G_c = (
        -np.asarray(gains.K_Omega) * Wt
        - np.asarray(gains.K_iOmega) * state.z_Omega
        - cross(J @ Wt, W_r)
        - cross(D.T @ Wt, V_r)
        - model.Gamma_g(gv)
        - G_dr
        - G_r
    )
    return F_c, G_c, Vt, Wt


def inner_loop_wrench(
    model: VehicleModel,
    gains: InnerLoopGains,
    ref: Reference,
    V: ArrayLike,
    Omega: ArrayLike,
    g_b: ArrayLike,
    state: InnerLoopState,
) -> Wrench:
    """Control wrench of Eqs. (24)–(25), ``Γ_c1 ≡ 0`` when ``gains.roll_actuated`` is false.

    Args:
        model: the controller's model (``M``, ``D``, ``J``, damping, restoring terms).
        gains: Eq. (24) gains.
        ref: reference velocities and derivatives from an outer loop (body).
        V: measured linear velocity of B over ground [m/s] (DVL), body.
        Omega: measured angular velocity [rad/s] (gyro), body.
        g_b: gravity direction ``Rᵀe3`` in body (IMU), unit.
        state: integral states ``z_V``, ``z_Ω``.

    Raises:
        InnerLoopError: non-finite or wrongly shaped input.
    """
    F_c, G_c, _, _ = _wrench_components(_ModelTerms.of(model), gains, ref, V, Omega, g_b,
                                        state)
    if not gains.roll_actuated:
        G_c[0] = 0.0
    return Wrench(F_c=F_c, Gamma_c=G_c)


def _limits(x: ArrayLike | None, name: str) -> Vec3 | None:
    if x is None:
        return None
    a = np.asarray(x, dtype=float).reshape(-1)
    if a.shape != (3,) or np.isnan(a).any() or (a <= 0.0).any():
        raise ValueError(f"{name} must be 3 positive numbers (inf = no limit), got {x!r}")
    return a


class InnerLoop:
    """Discrete-time inner loop with saturation and anti-windup (pure, no ROS).

    ``step`` computes Eq. (24) with the current integral state, clips each component of
    ``F_c`` to ``[−F_max, F_max]`` and of ``Γ_c`` to ``[−Γ_max, Γ_max]`` (``None`` = no limit),
    and advances the integrals by forward Euler, ``z ← z + e dt`` (``e = Ṽ`` or ``Ω̃``), with
    *conditional integration*: the integrator of an axis is frozen when that axis is
    saturated and integrating would push it further into saturation (the integral term
    ``−K_i z`` moves the output by ``−K_i e dt``, i.e. further out when ``e · u < 0`` for the
    unsaturated output ``u``). The roll integrator is frozen when roll is not actuated.
    The object holds only the model, gains and limits; the integral state is passed in and
    returned (:class:`InnerLoopState`).
    """

    def __init__(
        self,
        model: VehicleModel,
        gains: InnerLoopGains,
        F_max: ArrayLike | None = None,
        Gamma_max: ArrayLike | None = None,
    ) -> None:
        self.model = model
        self._terms = _ModelTerms.of(model)
        self.gains = gains
        self.F_max = _limits(F_max, "F_max")
        self.Gamma_max = _limits(Gamma_max, "Gamma_max")

    def step(
        self,
        ref: Reference,
        V: ArrayLike,
        Omega: ArrayLike,
        g_b: ArrayLike,
        dt: float,
        state: InnerLoopState,
    ) -> tuple[Wrench, InnerLoopState]:
        """One control period of length ``dt`` [s]: (saturated wrench, next integral state).

        ``dt = 0`` gives the wrench without integrating (e.g. the first sample).

        Raises:
            InnerLoopError: non-finite input or ``dt`` negative / non-finite.
        """
        if not np.isfinite(dt) or dt < 0.0:
            raise InnerLoopError(f"dt must be finite and non-negative, got {dt}")
        F, G, Vt, Wt = _wrench_components(self._terms, self.gains, ref, V, Omega, g_b, state)
        if not self.gains.roll_actuated:
            G[0] = 0.0
        freeze_F = np.zeros(3, dtype=bool)
        freeze_G = np.zeros(3, dtype=bool)
        F_out, G_out = F.copy(), G.copy()
        if self.F_max is not None:
            sat = np.abs(F) > self.F_max
            freeze_F = sat & (Vt * F < 0.0)
            F_out = np.clip(F, -self.F_max, self.F_max)
        if self.Gamma_max is not None:
            sat = np.abs(G) > self.Gamma_max
            freeze_G = sat & (Wt * G < 0.0)
            G_out = np.clip(G, -self.Gamma_max, self.Gamma_max)
        if not self.gains.roll_actuated:
            freeze_G[0] = True
        z_V = state.z_V + np.where(freeze_F, 0.0, Vt * dt)
        z_W = state.z_Omega + np.where(freeze_G, 0.0, Wt * dt)
        if not (np.isfinite(z_V).all() and np.isfinite(z_W).all()):
            raise InnerLoopError(f"integral state became non-finite: {z_V}, {z_W}")
        return Wrench(F_c=F_out, Gamma_c=G_out), InnerLoopState._trusted(z_V, z_W)
