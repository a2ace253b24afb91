r"""Image-based outer loop: reference velocities from the image features (Eqs. 14a, 15, 22).

With ``U`` and ``q`` from the image (Eq. 6), ``g_b = Rᵀe3`` from the IMU and ``Ω`` from the gyro:

* Eq. (14a):  ``Ω_r = k_u e1 × U − k_ω e1 (e2ᵀ Rᵀe3)``
* Eq. (9):    ``δ1 = q − π_U q*``,  ``δ̄1 = (δ1_2, δ1_3)``
* Eq. (15):   ``d/dt δ̄2 = K1 δ̄1 − K2 δ̄2``   (``K1``, ``K2`` diagonal, positive)
* Eq. (22):   ``V_r = μ(|U_1|) (e1 × [0; δ̄2] + v_r e1) − Ω_r × r_C``,
  ``μ(x) = ε + (1 − ε) x^{2n}``; with ``use_mu=False`` ``μ ≡ 1``, i.e. Eq. (14b).
  Note ``e1 × [0; δ̄2] = (0, −δ̄2_2, δ̄2_1)``.

Sign of the camera-offset term (deviation from the printed Eqs. 11b, 14b, 22, which show
``+ Ω_r × r_C``): the paper's own kinematics (Sec. 2.1) are ``p = p_C − R r_C`` and
``V = V_C − Ω × r_C``, and the proof of Lemma 2 states that the term is there so that the
*camera* moves with ``V_C = U × δ1 + v_r U``. That needs ``V_r = V_Cr − Ω_r × r_C``; with the
printed ``+`` sign the camera would move with ``V_Cr + 2 Ω_r × r_C``. The term vanishes with
``Ω_r`` (and ``r_C = 0`` in Sec. 5.1), so the stability analysis is the same either way.

The derivatives needed by the inner loop (Eqs. 23–24) are analytic, no numerical
differentiation: with ``U̇ = −Ω × U`` (Eq. 7) and ``ġ_b = −Ω × g_b`` (from Ṙ = RΩ_×, Eq. 3b),

* ``Ω̇_r = k_u e1 × U̇ − k_ω e1 (e2ᵀ ġ_b)``
* ``μ̇ = μ'(|U_1|) d|U_1|/dt = 2n (1 − ε) U_1^{2n−1} U̇_1`` (``x^{2n}`` is even, so ``|·|`` is
  smooth here)
* ``V̇_r = μ̇ (e1 × [0; δ̄2] + v_r e1) + μ e1 × [0; d/dt δ̄2] − Ω̇_r × r_C``

where ``d/dt δ̄2`` is Eq. (15) evaluated with the current ``δ̄1``. All vectors are in body FRD
(C ∥ B); velocities in m/s and rad/s.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline_servo.control.features import FeatureError, delta1
from pipeline_servo.geometry import E1, E2, Vec3, cross, norm

Vec2 = NDArray[np.float64]
"""Shape (2,)."""


def _tuple(x: Any, n: int, name: str) -> tuple[float, ...]:
    a = np.asarray(x, dtype=float).reshape(-1)
    if a.shape != (n,):
        raise ValueError(f"{name} must have {n} components, got {a.size}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} has non-finite components")
    return tuple(float(v) for v in a)


@dataclass(frozen=True)
class OuterLoopParams:
    """Gains and set-points of the outer loop; defaults are those of Sec. 5.1.

    Attributes:
        k_u: yaw/pitch alignment gain of Eq. (14a) [1/s], ``> 0``.
        k_omega: roll gain ``k_ω`` of Eq. (14a) [1/s], ``≥ 0``.
        K1: diagonal of ``K1`` in Eq. (15) [1/s], both ``> 0`` (vertical, lateral).
        K2: diagonal of ``K2`` in Eq. (15) [1/s], both ``> 0``.
        q_star: desired centroid ``q*`` in C, ``0 < |q*| < 2`` (Remark 1).
        v_r: reference speed along the pipeline [m/s], finite (any sign).
        r_C: camera position in B [m] (Sec. 2.1).
        mu_epsilon: ``ε`` of ``μ`` (Eq. 22), in (0, 1).
        mu_n: ``n`` of ``μ`` (Eq. 22), integer ``≥ 1``.
        use_mu: Eq. (22) when true, Eq. (14b) (``μ ≡ 1``) when false.
    """

    k_u: float = 6.0
    k_omega: float = 0.5
    K1: tuple[float, float] = (41.36, 3.31)
    K2: tuple[float, float] = (3.8, 5.0)
    q_star: tuple[float, float, float] = (0.0, 1.9901, 0.0)
    v_r: float = 1.0
    r_C: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mu_epsilon: float = 0.05
    mu_n: int = 5
    use_mu: bool = field(default=True)

    def __post_init__(self) -> None:
        for name, n in (("K1", 2), ("K2", 2), ("q_star", 3), ("r_C", 3)):
            object.__setattr__(self, name, _tuple(getattr(self, name), n, name))
        for name in ("k_u", "k_omega", "v_r", "mu_epsilon"):
            v = float(getattr(self, name))
            if not np.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v}")
            object.__setattr__(self, name, v)
        if self.k_u <= 0.0:
            raise ValueError(f"k_u must be > 0, got {self.k_u}")
        if self.k_omega < 0.0:
            raise ValueError(f"k_omega must be >= 0, got {self.k_omega}")
        if min(self.K1) <= 0.0 or min(self.K2) <= 0.0:
            raise ValueError(f"K1 and K2 must be positive, got {self.K1}, {self.K2}")
        nq = float(np.linalg.norm(self.q_star))
        if not 0.0 < nq < 2.0:
            raise ValueError(f"|q_star| must lie in (0, 2) (Remark 1), got {nq}")
        if not 0.0 < self.mu_epsilon < 1.0:
            raise ValueError(f"mu_epsilon must lie in (0, 1), got {self.mu_epsilon}")
        if int(self.mu_n) != self.mu_n or int(self.mu_n) < 1:
            raise ValueError(f"mu_n must be an integer >= 1, got {self.mu_n}")
        object.__setattr__(self, "mu_n", int(self.mu_n))
        object.__setattr__(self, "use_mu", bool(self.use_mu))

    @classmethod
    def from_params(
        cls, params: Mapping[str, Any], ignore: Collection[str] = ()
    ) -> OuterLoopParams:
        """Build from the contract's parameter names; missing keys keep their defaults.

        Keys listed in ``ignore`` (e.g. ``controller``, ``pipeline_direction``, which belong to
        the node) are skipped; any other unknown key raises :class:`ValueError`.
        """
        names = {f.name for f in fields(cls)}
        unknown = set(params) - names - set(ignore)
        if unknown:
            raise ValueError(f"unknown outer-loop parameters: {sorted(unknown)}")
        return cls(**{k: v for k, v in params.items() if k in names})

    def as_params(self) -> dict[str, Any]:
        """Inverse of :meth:`from_params` (lists for vectors)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out


@dataclass(frozen=True)
class Reference:
    """Output of an outer loop: reference velocities and their time derivatives (body FRD).

    Attributes:
        V_r: (3,) reference linear velocity of B [m/s].
        Omega_r: (3,) reference angular velocity [rad/s].
        dV_r: (3,) ``dV_r/dt`` [m/s²].
        dOmega_r: (3,) ``dΩ_r/dt`` [rad/s²].
        delta1: (3,) visual error ``δ1`` (Eq. 9) used for this reference.
        mu: ``μ(|U_1|)`` of Eq. (22) (1 for Eq. 14b).
        delta2_bar_dot: (2,) ``d/dt δ̄2`` of Eq. (15); the caller integrates it
            (:func:`step_delta2`).
    """

    V_r: Vec3
    Omega_r: Vec3
    dV_r: Vec3
    dOmega_r: Vec3
    delta1: Vec3 = field(default_factory=lambda: np.zeros(3))
    mu: float = 1.0
    delta2_bar_dot: Vec2 = field(default_factory=lambda: np.zeros(2))

    @classmethod
    def zero(cls) -> Reference:
        """All-zero reference: hold still (failsafe)."""
        z = np.zeros(3)
        return cls(V_r=z.copy(), Omega_r=z.copy(), dV_r=z.copy(), dOmega_r=z.copy())


def mu_function(x: float, epsilon: float, n: int) -> tuple[float, float]:
    """``μ(x) = ε + (1 − ε) x^{2n}`` and ``μ'(x) = 2n (1 − ε) x^{2n−1}`` (Eq. 22)."""
    return epsilon + (1.0 - epsilon) * x ** (2 * n), 2 * n * (1.0 - epsilon) * x ** (2 * n - 1)


def _vec(x: ArrayLike, n: int, name: str) -> NDArray[np.float64]:
    if isinstance(x, np.ndarray) and x.shape == (n,) and x.dtype == np.float64:
        v = x.tolist()  # the common case, checked without numpy's per-call overhead
        if all(map(math.isfinite, v)):
            return x.copy()
    a = np.asarray(x, dtype=float).reshape(-1)
    if a.shape != (n,):
        raise FeatureError(f"{name} must have {n} components, got {a.size}")
    if not np.isfinite(a).all():
        raise FeatureError(f"{name} has non-finite components")
    return a.copy()


def delta2_dot(params: OuterLoopParams, delta2_bar: ArrayLike, delta1_vec: ArrayLike) -> Vec2:
    """Right-hand side of Eq. (15): ``K1 δ̄1 − K2 δ̄2`` with ``δ̄1 = (δ1_2, δ1_3)``."""
    d2 = _vec(delta2_bar, 2, "delta2_bar")
    d1 = _vec(delta1_vec, 3, "delta1")
    return np.asarray(params.K1) * d1[1:] - np.asarray(params.K2) * d2


def compute_reference(
    params: OuterLoopParams,
    U: ArrayLike,
    q: ArrayLike,
    g_b: ArrayLike,
    Omega: ArrayLike,
    delta2_bar: ArrayLike,
) -> Reference:
    """Reference velocities of Eqs. (14a), (22) (or 14b) and their analytic derivatives.

    Args:
        params: gains and set-points.
        U: (3,) unit pipeline direction in C (Eq. 6).
        q: (3,) centroid ``h_1 + h_2`` in C.
        g_b: (3,) gravity direction ``Rᵀe3`` in B (IMU), normalised here.
        Omega: (3,) measured angular velocity of B [rad/s] (gyro), used for ``U̇`` and ``ġ_b``.
        delta2_bar: (2,) current state ``δ̄2`` of Eq. (15).

    Raises:
        FeatureError: non-finite or wrongly shaped input, ``|U|`` or ``|g_b|`` (near) zero.
    """
    Uv = _vec(U, 3, "U")
    nU = norm(Uv)
    gv = _vec(g_b, 3, "g_b")
    ng = norm(gv)
    if nU < 1e-9 or ng < 1e-9:
        raise FeatureError("U and g_b must be non-zero")
    Uv, gv = Uv / nU, gv / ng
    qv = _vec(q, 3, "q")
    w = _vec(Omega, 3, "Omega")
    d2 = _vec(delta2_bar, 2, "delta2_bar")
    r_C = np.asarray(params.r_C)

    d1 = delta1(qv, Uv, params.q_star)
    d2dot = delta2_dot(params, d2, d1)

    U_dot = -cross(w, Uv)  # Eq. (7)
    g_dot = -cross(w, gv)  # d(Rᵀe3)/dt
    Omega_r = params.k_u * cross(E1, Uv) - params.k_omega * E1 * float(E2 @ gv)  # (14a)
    dOmega_r = params.k_u * cross(E1, U_dot) - params.k_omega * E1 * float(E2 @ g_dot)

    if params.use_mu:
        mu, dmu_dx = mu_function(float(Uv[0]), params.mu_epsilon, params.mu_n)
        mu_dot = dmu_dx * float(U_dot[0])  # even power: μ(|U1|) = μ(U1)
    else:
        mu, mu_dot = 1.0, 0.0
    lateral = np.array([0.0, -d2[1], d2[0]])  # e1 × [0; δ̄2]
    lateral_dot = np.array([0.0, -d2dot[1], d2dot[0]])
    base = lateral + params.v_r * E1
    V_r = mu * base - cross(Omega_r, r_C)  # (22) / (14b); sign: see module docstring
    dV_r = mu_dot * base + mu * lateral_dot - cross(dOmega_r, r_C)
    return Reference(
        V_r=V_r,
        Omega_r=Omega_r,
        dV_r=dV_r,
        dOmega_r=dOmega_r,
        delta1=d1,
        mu=float(mu),
        delta2_bar_dot=d2dot,
    )


def step_delta2(
    params: OuterLoopParams, delta2_bar: ArrayLike, delta1_vec: ArrayLike, dt: float
) -> Vec2:
    """Advance ``δ̄2`` of Eq. (15) by ``dt`` [s] with ``δ̄1`` held constant over the step.

    Exact solution of the diagonal linear system (stable for any ``dt ≥ 0``)::

        δ̄2(t+dt) = e^{−K2 dt} δ̄2(t) + K2⁻¹ (I − e^{−K2 dt}) K1 δ̄1
    """
    if not np.isfinite(dt) or dt < 0.0:
        raise ValueError(f"dt must be finite and non-negative, got {dt}")
    d2 = _vec(delta2_bar, 2, "delta2_bar")
    d1 = _vec(delta1_vec, 3, "delta1")[1:]
    k1, k2 = np.asarray(params.K1), np.asarray(params.K2)
    a = np.exp(-k2 * float(dt))
    return a * d2 + (1.0 - a) / k2 * k1 * d1


def hold_reference(v_r: float = 0.0) -> Reference:
    """Failsafe reference: no rotation, forward speed ``v_r`` (0 = stop and hold)."""
    z = np.zeros(3)
    return Reference(V_r=float(v_r) * E1, Omega_r=z.copy(), dV_r=z.copy(), dOmega_r=z.copy())
