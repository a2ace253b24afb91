"""Inner loop (Prop. 2, Eqs. 23–25): Lyapunov identity along the true dynamics, closed loop."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline_servo.control.inner_loop import (
    InnerLoop,
    InnerLoopError,
    InnerLoopGains,
    InnerLoopState,
    Wrench,
    feedforward,
    inner_loop_wrench,
)
from pipeline_servo.control.outer_loop import Reference
from pipeline_servo.geometry import E3, euler_to_R
from pipeline_servo.model import VehicleModel
from pipeline_servo.sim import dynamics

TRUE = VehicleModel()
RNG = np.random.default_rng(20240601)


ZERO = np.zeros(3)
ZERO.setflags(write=False)


def accelerations(model, V, W, g_b, F_c, G_c, Delta_F=ZERO, Delta_G=ZERO):
    """(V̇, Ω̇) of Eqs. (5c)–(5d) (Π_t × V in 5d), constant body disturbances Δ."""
    Pt, Pr = model.momenta(V, W)
    rhs_t = np.cross(Pt, W) + F_c + model.F_gb(g_b) + model.F_d(V) + Delta_F
    rhs_r = np.cross(Pr, W) + np.cross(Pt, V) + G_c + model.Gamma_g(g_b) + model.Gamma_d(W)
    rhs_r = rhs_r + Delta_G
    acc = np.linalg.solve(model.M_T, np.concatenate([rhs_t, rhs_r]))
    return acc[:3], acc[3:]


def random_case(rng, scale=1.0):
    V = rng.normal(size=3) * scale
    W = rng.normal(size=3) * 0.5 * scale
    R = euler_to_R(*rng.uniform(-0.8, 0.8, size=3))
    ref = Reference(
        V_r=rng.normal(size=3) * scale,
        Omega_r=rng.normal(size=3) * 0.5 * scale,
        dV_r=rng.normal(size=3) * scale,
        dOmega_r=rng.normal(size=3) * scale,
    )
    return V, W, R.T @ E3, ref


def test_local_dynamics_agree_with_the_simulator():
    """The test's Eqs. (5c)–(5d) are the simulator's Eqs. (3c)–(3d) without current."""
    for _ in range(5):
        V, W, _, _ = random_case(RNG)
        R = euler_to_R(*RNG.uniform(-0.8, 0.8, size=3))
        F, G = RNG.normal(size=3) * 50, RNG.normal(size=3) * 20
        st = dynamics.PlantState(p=np.zeros(3), R=R, V=V, Omega=W)
        d = dynamics.derivatives(TRUE, st, F, G)
        dV, dW = accelerations(TRUE, V, W, R.T @ E3, F, G)
        np.testing.assert_allclose(d.V_dot, dV, atol=1e-9)
        np.testing.assert_allclose(d.Omega_dot, dW, atol=1e-9)


def _dL(model, gains, ref, V, W, g_b, state, Delta_F=ZERO, Delta_G=ZERO, wrench=None):
    """dL_inner/dt along the true dynamics, and the closed form of Prop. 2."""
    w = wrench or inner_loop_wrench(model, gains, ref, V, W, g_b, state)
    dV, dW = accelerations(TRUE, V, W, g_b, w.F_c, w.Gamma_c, Delta_F, Delta_G)
    Vt, Wt = V - ref.V_r, W - ref.Omega_r
    Wtil = np.concatenate([Vt, Wt])
    dWtil = np.concatenate([dV - ref.dV_r, dW - ref.dOmega_r])
    dL = Wtil @ TRUE.M_T @ dWtil
    KiV, KiW = np.asarray(gains.K_iV), np.asarray(gains.K_iOmega)
    if np.any(KiV > 0):  # ½ (z − K_i⁻¹Δ)ᵀ K_i (z − K_i⁻¹Δ), ż = error
        dL += (KiV * state.z_V - Delta_F) @ Vt
    if np.any(KiW > 0):
        dL += (KiW * state.z_Omega - Delta_G) @ Wt
    closed = (
        -Vt @ (np.asarray(gains.K_V) * Vt)
        - Wt @ (np.asarray(gains.K_Omega) * Wt)
        - Vt @ (TRUE.D_Vl + np.linalg.norm(V) * TRUE.D_Vq) @ Vt
        - Wt @ (TRUE.D_Omega_l + np.linalg.norm(W) * TRUE.D_Omega_q) @ Wt
    )
    return dL, closed, w


@pytest.mark.parametrize("seed", range(12))
def test_lyapunov_derivative_exact_model(seed):
    rng = np.random.default_rng(seed)
    V, W, g_b, ref = random_case(rng, scale=1.0 + seed / 4)
    gains = InnerLoopGains()
    dL, closed, _ = _dL(TRUE, gains, ref, V, W, g_b, InnerLoopState())
    assert dL == pytest.approx(closed, rel=1e-9, abs=1e-9)
    assert dL <= 0.0


@pytest.mark.parametrize("seed", range(8))
def test_lyapunov_derivative_with_integrals_and_constant_disturbance(seed):
    rng = np.random.default_rng(100 + seed)
    V, W, g_b, ref = random_case(rng)
    gains = InnerLoopGains(K_iV=(30.0, 90.0, 100.0), K_iOmega=(35.0, 40.0, 30.0))
    state = InnerLoopState(z_V=rng.normal(size=3), z_Omega=rng.normal(size=3))
    dF, dG = rng.normal(size=3) * 40, rng.normal(size=3) * 10
    dL, closed, _ = _dL(TRUE, gains, ref, V, W, g_b, state, dF, dG)
    assert dL == pytest.approx(closed, rel=1e-9, abs=1e-9)


def test_each_cross_term_matters():
    """Dropping any one term of (24) breaks the identity (the test would catch a lost tilde)."""
    V, W, g_b, ref = random_case(np.random.default_rng(7))
    gains = InnerLoopGains()
    M, D, J = TRUE.M, TRUE.D, TRUE.J
    w = inner_loop_wrench(TRUE, gains, ref, V, W, g_b, InnerLoopState())
    Vt, Wt = V - ref.V_r, W - ref.Omega_r
    terms_F = [
        -np.cross(M @ Vt + D.T @ Wt, ref.Omega_r),
        D.T @ np.cross(Wt, ref.Omega_r),
        M @ np.cross(Wt, ref.V_r),
    ]
    terms_G = [-np.cross(J @ Wt, ref.Omega_r), -np.cross(D.T @ Wt, ref.V_r)]
    for t in terms_F:
        bad = Wrench(F_c=w.F_c - t, Gamma_c=w.Gamma_c)
        dL, closed, _ = _dL(TRUE, gains, ref, V, W, g_b, InnerLoopState(), wrench=bad)
        assert abs(dL - closed) > 1e-3
    for t in terms_G:
        bad = Wrench(F_c=w.F_c, Gamma_c=w.Gamma_c - t)
        dL, closed, _ = _dL(TRUE, gains, ref, V, W, g_b, InnerLoopState(), wrench=bad)
        assert abs(dL - closed) > 1e-3


def test_hover_at_rest_pushes_down_0_047_mg():
    """At rest, level, no reference: F_c = −F_gb = +0.047 m g e3 (down in FRD), Γ_c = −Γ_g = 0."""
    z = np.zeros(3)
    w = inner_loop_wrench(TRUE, InnerLoopGains(), Reference.zero(), z, z, E3, InnerLoopState())
    np.testing.assert_allclose(w.F_c, [0.0, 0.0, 0.047 * 160.0 * 9.81], atol=1e-9)
    np.testing.assert_allclose(w.Gamma_c, 0.0, atol=1e-12)
    # pitched: the restoring torque is compensated
    g_b = euler_to_R(0.0, 0.2, 0.0).T @ E3
    w = inner_loop_wrench(TRUE, InnerLoopGains(), Reference.zero(), z, z, g_b, InnerLoopState())
    np.testing.assert_allclose(w.Gamma_c, -160.0 * 9.81 * np.cross([0, 0, 0.15], g_b), atol=1e-9)


def test_feedforward_closed_form():
    """Steady turn: V_r = v e1, Ω_r = w e3, no accelerations, diagonal model (D = 0)."""
    model = VehicleModel().diagonal_without_damping()
    v, w = 0.8, 0.3
    ref = Reference(V_r=np.array([v, 0, 0]), Omega_r=np.array([0, 0, w]), dV_r=np.zeros(3),
                    dOmega_r=np.zeros(3))
    F_r, G_r = feedforward(model, ref)
    m11, m22 = model.M[0, 0], model.M[1, 1]
    np.testing.assert_allclose(F_r, [0.0, -m11 * v * w, 0.0], atol=1e-12)  # (M V_r) × Ω_r
    np.testing.assert_allclose(G_r, 0.0, atol=1e-12)  # J Ω_r ∥ Ω_r, M V_r ∥ V_r
    assert m22 > 0


def test_roll_not_actuated():
    V, W, g_b, ref = random_case(np.random.default_rng(3))
    full = inner_loop_wrench(TRUE, InnerLoopGains(), ref, V, W, g_b, InnerLoopState())
    gains = InnerLoopGains(roll_actuated=False, K_iOmega=(1.0, 1.0, 1.0))
    st = InnerLoopState(z_Omega=(0.5, 0.1, 0.2))
    part = inner_loop_wrench(TRUE, gains, ref, V, W, g_b, st)
    assert part.Gamma_c[0] == 0.0
    np.testing.assert_allclose(part.F_c, full.F_c, atol=1e-12)
    np.testing.assert_allclose(part.Gamma_c[1:], full.Gamma_c[1:] - np.array([0.1, 0.2]))
    # the Lyapunov derivative differs by exactly −Ω̃1 Γ*1
    g0 = InnerLoopGains(roll_actuated=False)
    dL, closed, _ = _dL(TRUE, g0, ref, V, W, g_b, InnerLoopState())
    assert dL == pytest.approx(closed - (W - ref.Omega_r)[0] * full.Gamma_c[0], rel=1e-9)
    loop = InnerLoop(TRUE, gains)
    w, nst = loop.step(ref, V, W, g_b, 0.1, st)
    assert w.Gamma_c[0] == 0.0 and nst.z_Omega[0] == st.z_Omega[0]


def _closed_loop(gains, ref_fn, t_end, dt, Delta_F, Delta_G, loop=None, V0=None, W0=None):
    """RK4 of the true model + attitude (ġ_b = −Ω × g_b) with the inner loop at rate 1/dt."""
    loop = loop or InnerLoop(TRUE, gains)
    V = np.zeros(3) if V0 is None else np.asarray(V0, float)
    W = np.zeros(3) if W0 is None else np.asarray(W0, float)
    g = euler_to_R(0.1, -0.05, 0.0).T @ E3
    st = InnerLoopState()
    t = 0.0
    hist = []
    while t < t_end - 1e-9:
        ref = ref_fn(t)
        w, st = loop.step(ref, V, W, g, dt, st)

        def f(x, wr=w):
            v, om, gg = x[:3], x[3:6], x[6:]
            a, b = accelerations(TRUE, v, om, gg, wr.F_c, wr.Gamma_c, Delta_F, Delta_G)
            return np.concatenate([a, b, -np.cross(om, gg)])

        x = np.concatenate([V, W, g])
        k1 = f(x)
        k2 = f(x + dt / 2 * k1)
        k3 = f(x + dt / 2 * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        V, W, g = x[:3], x[3:6], x[6:] / np.linalg.norm(x[6:])
        t += dt
        hist.append((t, V - ref_fn(t).V_r, W - ref_fn(t).Omega_r, w))
    return hist, st


def _ref_const(t):
    return Reference(V_r=np.array([1.0, 0.0, 0.0]), Omega_r=np.zeros(3), dV_r=np.zeros(3),
                     dOmega_r=np.zeros(3))


def _ref_varying(t):
    """A bounded reference with analytic derivatives."""
    V_r = np.array([0.8 + 0.2 * np.sin(0.5 * t), 0.1 * np.cos(0.3 * t), 0.05 * np.sin(0.7 * t)])
    dV_r = np.array([0.1 * np.cos(0.5 * t), -0.03 * np.sin(0.3 * t), 0.035 * np.cos(0.7 * t)])
    W_r = np.array([0.0, 0.05 * np.sin(0.4 * t), 0.1 * np.cos(0.2 * t)])
    dW_r = np.array([0.0, 0.02 * np.cos(0.4 * t), -0.02 * np.sin(0.2 * t)])
    return Reference(V_r=V_r, Omega_r=W_r, dV_r=dV_r, dOmega_r=dW_r)


@pytest.mark.parametrize("ref_fn", [_ref_const, _ref_varying])
def test_integral_action_rejects_constant_disturbance(ref_fn):
    """Prop. 2: with K_i > 0 and constant Δ, (Ṽ, Ω̃) → 0 and z → K_i⁻¹ Δ."""
    K_V, K_W = np.array([330.8, 922.1, 960.0]), np.array([351.8, 438.7, 280.0])
    gains = InnerLoopGains(K_V=K_V, K_Omega=K_W, K_iV=K_V, K_iOmega=K_W)
    dF, dG = np.array([30.0, -20.0, 15.0]), np.array([5.0, -4.0, 6.0])
    dt = 0.02
    hist, st = _closed_loop(gains, ref_fn, 25.0, dt, dF, dG)
    _, Vt, Wt, _ = hist[-1]
    # constant reference: exact; varying one: the zero-order hold of the wrench over dt leaves
    # an O(dt) residual (the continuous-time result of Prop. 2 has none)
    tol = 1e-5 if ref_fn is _ref_const else 0.05 * dt
    assert np.linalg.norm(Vt) < tol and np.linalg.norm(Wt) < tol
    if ref_fn is _ref_const:  # the integrals hold the disturbance: K_i z = Δ (to 0.05 N)
        np.testing.assert_allclose(K_V * st.z_V, dF, atol=0.05)
        np.testing.assert_allclose(K_W * st.z_Omega, dG, atol=0.05)
    # without the integral action a steady error remains
    hist0, _ = _closed_loop(InnerLoopGains(K_V=K_V, K_Omega=K_W), ref_fn, 25.0, 0.02, dF, dG)
    _, Vt0, _, _ = hist0[-1]
    assert np.linalg.norm(Vt0) > 1e-2


def test_exact_model_tracks_time_varying_reference_without_integral():
    """Exact model, no disturbance: errors decay to the O(dt) residual of the sampled loop."""
    finals = []
    for dt in (0.02, 0.01):
        hist, _ = _closed_loop(InnerLoopGains(), _ref_varying, 12.0, dt, ZERO, ZERO,
                               V0=(0.3, 0.2, -0.1), W0=(0.1, -0.1, 0.2))
        errs = np.array([np.linalg.norm(np.r_[v, w]) for _, v, w, _ in hist])
        assert errs[0] > 0.1
        finals.append(errs[-int(2.0 / dt):].max())
    assert finals[0] < 0.05 * 0.02
    assert finals[1] < 0.7 * finals[0]  # halves with dt: a sampling effect, not a model error


def test_inner_loop_gains_and_the_papers_poles():
    """Sec. 5.1 says K_V, K_Ω place "two triple poles −2 and −4" of the linearised loop (24).

    Linearised at V_r = Ω_r = 0, v_f = 0 the loop is M_T Ẇ = −diag(K_V, K_Ω) W (restoring
    terms compensated, linear damping ≈ 1 kg/s negligible), poles = eig(−M_T⁻¹ K). What is
    true: with the diagonal of M_T only, K_Ω/J_ii = 4.00, 3.99, 4.00 and K_V/M_ii = 1.84, 1.92,
    2.00; with the full M_T the coupling spreads them to about −1.7 … −4.7.
    """
    K = np.diag(np.r_[InnerLoopGains().K_V, InnerLoopGains().K_Omega])
    lam = np.sort(np.linalg.eigvals(-np.linalg.solve(TRUE.M_T, K)).real)
    print("inner-loop poles with the exact M_T:", np.round(lam, 3))
    lam_diag = np.sort(-np.diag(K) / np.diag(TRUE.M_T))
    print("with diagonal M_T only:", np.round(lam_diag, 3))
    np.testing.assert_allclose(lam_diag[:3], -4.0, atol=0.015)
    np.testing.assert_allclose(lam_diag[3:], [-2.0, -1.921, -1.838], atol=0.001)
    assert np.all(lam < 0) and lam.min() > -5.0 and lam.max() < -1.7


def test_anti_windup_freezes_the_saturated_axis():
    gains = InnerLoopGains(K_iV=(50.0, 50.0, 50.0), K_iOmega=(10.0, 10.0, 10.0))
    loop = InnerLoop(TRUE, gains, F_max=(20.0, 1e6, 1e6), Gamma_max=(1e6, 1e6, 1e6))
    ref = _ref_const(0.0)
    V = np.array([0.0, 0.0, 0.0])  # Ṽ1 = −1: F1 wants +330 N > 20 N limit
    st = InnerLoopState()
    w, st1 = loop.step(ref, V, np.zeros(3), E3, 0.1, st)
    assert w.F_c[0] == pytest.approx(20.0)
    assert st1.z_V[0] == 0.0  # integrating −1 would push F1 further up: frozen
    np.testing.assert_allclose(st1.z_V[1:], 0.0)
    # saturated the other way by a wound-up integral: integrating Ṽ1 = −1 unwinds it, allowed
    w2, st2 = loop.step(ref, V, np.zeros(3), E3, 0.1, InnerLoopState(z_V=(10.0, 0.0, 0.0)))
    assert w2.F_c[0] == pytest.approx(-20.0)
    assert st2.z_V[0] == pytest.approx(10.0 - 0.1)
    # and a wound-up integral on the same side stays frozen
    w3, st3 = loop.step(ref, np.array([3.0, 0, 0]), np.zeros(3), E3, 0.1,
                        InnerLoopState(z_V=(-10.0, 0.0, 0.0)))
    assert w3.F_c[0] == pytest.approx(-20.0) and st3.z_V[0] == -10.0
    # unsaturated axes integrate
    loop_free = InnerLoop(TRUE, gains)
    _, st4 = loop_free.step(ref, V, np.zeros(3), E3, 0.1, st)
    assert st4.z_V[0] == pytest.approx(-0.1)


class _WindupLoop(InnerLoop):
    """Clipping without anti-windup (integrators always run), for comparison."""

    def step(self, ref, V, Omega, g_b, dt, state):
        w = inner_loop_wrench(self.model, self.gains, ref, V, Omega, g_b, state)
        F = np.clip(w.F_c, -self.F_max, self.F_max)
        G = np.clip(w.Gamma_c, -self.Gamma_max, self.Gamma_max)
        nst = InnerLoopState(z_V=state.z_V + (V - ref.V_r) * dt,
                             z_Omega=state.z_Omega + (Omega - ref.Omega_r) * dt)
        return Wrench(F_c=F, Gamma_c=G), nst


def test_saturated_closed_loop_recovers_without_windup():
    """A large step with tight limits: conditional integration cuts the windup overshoot."""
    K_V, K_W = np.array([330.8, 922.1, 960.0]), np.array([351.8, 438.7, 280.0])
    gains = InnerLoopGains(K_V=K_V, K_Omega=K_W, K_iV=K_V, K_iOmega=K_W)
    limits = dict(F_max=(120.0, 200.0, 200.0), Gamma_max=(60.0, 60.0, 60.0))
    out = {}
    for name, cls in (("anti_windup", InnerLoop), ("windup", _WindupLoop)):
        hist, _ = _closed_loop(gains, _ref_const, 20.0, 0.02, ZERO, ZERO,
                               loop=cls(TRUE, gains, **limits), V0=(-1.0, 0.0, 0.0))
        surge = np.array([v[0] for _, v, _, _ in hist])
        F1 = np.array([w.F_c[0] for _, _, _, w in hist])
        assert np.all(np.abs(F1) <= 120.0 + 1e-9) and np.any(np.abs(F1) >= 120.0 - 1e-9)
        out[name] = surge
    print("surge overshoot after a 2 m/s step [m/s]: anti-windup "
          f"{out['anti_windup'].max():.3f}, windup {out['windup'].max():.3f}")
    assert out["anti_windup"].max() < 0.5 * out["windup"].max()
    assert abs(out["anti_windup"][-1]) < 1e-3


def test_bad_input():
    loop = InnerLoop(TRUE, InnerLoopGains())
    ref = _ref_const(0.0)
    with pytest.raises(InnerLoopError):
        loop.step(ref, [np.nan, 0, 0], np.zeros(3), E3, 0.1, InnerLoopState())
    with pytest.raises(InnerLoopError):
        loop.step(ref, np.zeros(3), np.zeros(3), E3, -0.1, InnerLoopState())
    with pytest.raises(InnerLoopError, match="integral state became non-finite"), \
            np.errstate(over="ignore", invalid="ignore"):
        loop.step(ref, np.array([1e300, 0.0, 0.0]), np.zeros(3), E3, 1e300, InnerLoopState())
    # the integral state the step returns is read-only, as a validated one is
    _, st = loop.step(ref, np.array([0.1, 0.0, 0.0]), np.zeros(3), E3, 0.1, InnerLoopState())
    with pytest.raises(ValueError):
        st.z_V[0] = 1.0
    with pytest.raises(InnerLoopError):
        inner_loop_wrench(TRUE, InnerLoopGains(), ref, np.zeros(2), np.zeros(3), E3,
                          InnerLoopState())
    for bad in ({"K_V": [1, 2]}, {"K_V": [0, 1, 1]}, {"K_iV": [-1, 0, 0]}, {"nope": 1}):
        with pytest.raises(ValueError):
            InnerLoopGains.from_params(bad)
    with pytest.raises(ValueError):
        InnerLoop(TRUE, InnerLoopGains(), F_max=(1.0, -1.0, 1.0))
    g = InnerLoopGains.from_params({"K_iV": [1, 2, 3], "roll_actuated": False, "r_C": [0, 0, 0]},
                                   ignore={"r_C"})
    assert g.K_iV == (1.0, 2.0, 3.0) and g.roll_actuated is False


def test_state_is_not_mutated():
    loop = InnerLoop(TRUE, InnerLoopGains(K_iV=(1, 1, 1)))
    st = InnerLoopState()
    V = np.array([0.5, 0.0, 0.0])
    _, st1 = loop.step(_ref_const(0.0), V, np.zeros(3), E3, 0.1, st)
    np.testing.assert_array_equal(st.z_V, 0.0)
    np.testing.assert_array_equal(V, [0.5, 0.0, 0.0])
    assert st1.z_V[0] == pytest.approx(-0.05)


def test_simplified_controller_model_with_integral_action_of_sec_5_2():
    """Sec. 5.2: the controller uses the diagonal model without damping, K_i = 0.1 K; on the
    Table 1 plant the steady mismatch (drag, coupling) is absorbed by the integrals."""
    K_V, K_W = np.array([145.4, 418.5, 480.0]), np.array([96.9, 124.7, 70.0])
    gains = InnerLoopGains(K_V=K_V, K_Omega=K_W, K_iV=0.1 * K_V, K_iOmega=0.1 * K_W)
    loop = InnerLoop(TRUE.diagonal_without_damping(), gains)

    def ref_pool(t):
        return Reference(V_r=np.array([0.15, 0.0, 0.0]), Omega_r=np.zeros(3), dV_r=np.zeros(3),
                         dOmega_r=np.zeros(3))

    hist, st = _closed_loop(gains, ref_pool, 90.0, 0.05, ZERO, ZERO, loop=loop)
    _, Vt, Wt, w = hist[-1]
    assert np.linalg.norm(Vt) < 2e-3 and np.linalg.norm(Wt) < 2e-3
    # the integral carries the surge drag the model neglects: −(D_Vl + |V| D_Vq) V at 0.15 m/s
    drag = (1.0 + 0.15 * 30.0) * 0.15
    assert 0.1 * K_V[0] * st.z_V[0] == pytest.approx(-drag, rel=0.05)
    assert np.all(np.isfinite(w.F_c))
