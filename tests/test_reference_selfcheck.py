"""Property (of the independent reference): tests/reference.py against Newton-Euler, momentum and energy laws.

The reference is checked against itself and against an independent
Newton-Euler statement of the same mechanics:

* full model (10)-(14) vs ball-plate subsystem (16)-(20) driven by the cable
  forces mu_i = T_i q_i from (15);
* Newton's law for every quadrotor (full 3-vector, not only along q_i), for
  the ball (no in-plane force) and Newton-Euler for the plate;
* energy balance dE/dt = sum_i (u_i . dot o_i + M_i . Omega_i);
* balance of total linear and angular momentum;
* M_bp equals the Hessian of the ball-plate kinetic energy;
* the flow is tangent to the constraints (SO(3), S^2, w . q = 0).
"""
from __future__ import annotations

import numpy as np
import pytest
import reference as ref
from helpers import (
    accelerations,
    assert_momentum_balance,
    random_rotation,
    random_spd,
    random_unit,
    scale_of,
    supplied_power,
)

E3 = np.array([0.0, 0.0, 1.0])
E_MAT = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
SEEDS = list(range(12))


# ---------------------------------------------------------------------------
# random admissible problems
# ---------------------------------------------------------------------------
def random_problem(seed: int):
    """Random (x, u, p) with R in SO(3), |q_i| = 1, w_i . q_i = 0, x_i in z = 0."""
    rng = np.random.default_rng(seed)
    m = rng.uniform(0.3, 2.0, size=3)
    J = np.array([random_spd(rng, 0.01) for _ in range(3)])
    l = rng.uniform(0.3, 2.0, size=3)
    xa = np.zeros((3, 3))
    for i in range(3):
        ang = rng.uniform(0, 2 * np.pi)
        rad = rng.uniform(0.1, 0.6)
        xa[i] = [rad * np.cos(ang), rad * np.sin(ang), 0.0]
    pr = ref.Params(m_p=rng.uniform(0.3, 2.0), m_b=rng.uniform(0.05, 0.6),
                    J_p=random_spd(rng, 0.02), g=rng.uniform(5.0, 12.0),
                    m=m, J=J, l=l, xa=xa)
    quads = []
    for i in range(3):
        q = random_unit(rng)
        w = np.cross(q, rng.normal(size=3))
        quads.append(ref.Quad(q=q, w=w, R=random_rotation(rng), W=rng.normal(size=3)))
    st = ref.State(o_p=rng.normal(size=3), v_p=rng.normal(size=3),
                   R_p=random_rotation(rng), W_p=rng.normal(size=3),
                   r_b=rng.uniform(-0.4, 0.4, size=2), v_b=rng.normal(size=2),
                   quads=tuple(quads))
    f = rng.uniform(1.0, 20.0, size=3)
    M = 0.2 * rng.normal(size=(3, 3))
    return ref.pack_x(st), ref.pack_u(f, M), ref.pack_p(pr)


# ---------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------
def test_hat_vee():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=3), rng.normal(size=3)
    assert np.allclose(ref.hat(a) @ b, np.cross(a, b))
    assert np.allclose(ref.vee(ref.hat(a)), a)
    assert np.allclose(ref.hat(a).T, -ref.hat(a))


@pytest.mark.parametrize("seed", SEEDS[:3])
def test_pack_roundtrip(seed):
    x, u, p = random_problem(seed)
    assert np.array_equal(ref.pack_x(ref.unpack_x(x)), x)
    assert np.array_equal(ref.pack_u(*ref.unpack_u(u)), u)
    assert np.array_equal(ref.pack_p(ref.unpack_p(p)), p)
    # layout spot checks against interface.md
    st, pr = ref.unpack_x(x), ref.unpack_p(p)
    assert np.array_equal(st.quads[2].R.reshape(-1), x[22 + 36 + 6:22 + 36 + 15])
    assert np.array_equal(st.quads[1].W, x[37 + 18:40 + 18])
    assert pr.m[1] == p[26] and pr.l[2] == p[12 + 28 + 10]
    assert np.array_equal(pr.xa[2], p[51:54])
    assert np.array_equal(ref.unpack_u(u)[1][2], u[9:12])


@pytest.mark.parametrize("seed", SEEDS)
def test_kinematics_and_constraints(seed):
    x, u, p = random_problem(seed)
    st = ref.unpack_x(x)
    xd = ref.unpack_x(ref.full_dynamics(x, u, p))
    assert np.allclose(xd.o_p, st.v_p) and np.allclose(xd.r_b, st.v_b)
    assert np.allclose(xd.R_p, st.R_p @ ref.hat(st.W_p))
    for qs, qd in zip(st.quads, xd.quads):
        assert np.allclose(qd.R, qs.R @ ref.hat(qs.W))
        assert np.allclose(qd.q, np.cross(qs.w, qs.q))
        # tangent to the constraints
        assert abs(qs.q @ qd.q) < 1e-12                       # d|q|^2/dt = 0
        assert abs(qd.w @ qs.q + qs.w @ qd.q) < 1e-10          # d(w.q)/dt = 0
        S = qs.R.T @ qd.R
        assert np.allclose(S + S.T, 0, atol=1e-12)
    S = st.R_p.T @ xd.R_p
    assert np.allclose(S + S.T, 0, atol=1e-12)


# ---------------------------------------------------------------------------
# full model vs ball-plate subsystem
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("seed", SEEDS)
def test_full_matches_ball_plate(seed):
    x, u, p = random_problem(seed)
    st = ref.unpack_x(x)
    xd = ref.unpack_x(ref.full_dynamics(x, u, p))
    T = ref.cable_tension(x, u, p)
    mu = np.array([T[i] * st.quads[i].q for i in range(3)])
    ddr, ddo, dW = ref.ball_plate_accel(x[:22], mu, p)
    s = scale_of(ddr, ddo, dW)
    assert np.allclose(ddr, xd.v_b, atol=1e-10 * s, rtol=0)
    assert np.allclose(ddo, xd.v_p, atol=1e-10 * s, rtol=0)
    assert np.allclose(dW, xd.W_p, atol=1e-10 * s, rtol=0)


@pytest.mark.parametrize("seed", SEEDS[:4])
def test_ball_plate_check_detects_n2_typo(seed):
    """The printed N2 (no m_b on 2 R W E dr) breaks the agreement above."""
    x, u, p = random_problem(seed)
    st, pr = ref.unpack_x(x), ref.unpack_p(p)
    xd = ref.unpack_x(ref.full_dynamics(x, u, p))
    T = ref.cable_tension(x, u, p)
    mu = np.array([T[i] * st.quads[i].q for i in range(3)])
    M11, M12, M22, N1, N2 = ref.ball_plate_blocks(x[:22], p)
    N2t = N2.copy()
    N2t[:3] += (1.0 - pr.m_b) * 2.0 * st.R_p @ ref.hat(st.W_p) @ E_MAT @ st.v_b
    F = mu.sum(0)
    tau = sum(ref.hat(pr.xa[i]) @ st.R_p.T @ mu[i] for i in range(3))
    M = np.block([[M11, M12], [M12.T, M22]])
    z = np.linalg.solve(M, np.concatenate([-N1, np.r_[F, tau] - N2t]))
    assert not np.allclose(z[2:5], xd.v_p, atol=1e-6)


# ---------------------------------------------------------------------------
# Newton-Euler residuals
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("seed", SEEDS)
def test_newton_euler_quadrotors(seed):
    """m_i a_i = u_i - m_i g e3 - T_i q_i (all three components)."""
    x, u, p = random_problem(seed)
    st, pr, xd, a_b, a_q = accelerations(x, u, p)
    T = ref.cable_tension(x, u, p)
    uvec = ref.thrust_vectors(x, u)
    for i in range(3):
        lhs = pr.m[i] * a_q[i]
        rhs = uvec[i] - pr.m[i] * pr.g * E3 - T[i] * st.quads[i].q
        assert np.allclose(lhs, rhs, atol=1e-10 * scale_of(lhs, rhs, uvec), rtol=0)
    # (J dW + W x J W = M is not checked here: it inverts reference.py's own solve for dW_i and
    # could not fail; test_quadrotor_angular_momentum checks the attitude law independently)


@pytest.mark.parametrize("seed", SEEDS[:6])
def test_quadrotor_angular_momentum(seed):
    """Euler's law in the inertial frame: L_i = R_i J_i W_i changes at the applied moment,
    L_i(t) - L_i(0) = int_0^t R_i M_i dt, along a short integration of (R_i, W_i) with
    reference.full_dynamics' rates; with M_i = 0 this is conservation of angular momentum, which
    fixes the sign of the gyroscopic term (kinetic energy and |J W| do not)."""
    x, u, p = random_problem(seed)
    pr = ref.unpack_p(p)
    for scale in (0.0, 1.0):
        f, M = ref.unpack_u(u)
        uu = ref.pack_u(f, scale * M)
        for i in range(3):
            s = 22 + 18 * i

            def rates(z, i=i, s=s, uu=uu, scale=scale, M=M):
                """d/dt of (R_i, W_i, int R_i M_i dt) from reference.full_dynamics at x with (R_i, W_i) = z."""
                xx = x.copy()
                xx[s + 6:s + 18] = z[:12]
                xd = ref.full_dynamics(xx, uu, p)
                R = z[:9].reshape(3, 3)
                return np.concatenate([xd[s + 6:s + 18], R @ (scale * M[i])])

            z = np.concatenate([x[s + 6:s + 18], np.zeros(3)])
            L0 = z[:9].reshape(3, 3) @ pr.J[i] @ z[9:12]
            dt = 2e-3
            for _ in range(25):  # 0.05 s of RK4: error about 5e-10 of |L|; a flipped W x J W gives 0.1
                a = rates(z)
                b = rates(z + dt / 2 * a)
                c = rates(z + dt / 2 * b)
                d = rates(z + dt * c)
                z = z + dt / 6 * (a + 2 * b + 2 * c + d)
            L = z[:9].reshape(3, 3) @ pr.J[i] @ z[9:12]
            change = np.linalg.norm(L - L0)
            assert np.linalg.norm(L - L0 - z[12:]) <= 1e-8 * np.linalg.norm(L0), (i, scale, change)


@pytest.mark.parametrize("seed", SEEDS)
def test_newton_euler_ball_and_plate(seed):
    x, u, p = random_problem(seed)
    st, pr, xd, a_b, a_q = accelerations(x, u, p)
    T = ref.cable_tension(x, u, p)
    R, W, dW = st.R_p, st.W_p, xd.W_p
    fb = pr.m_b * (a_b + pr.g * E3)            # force the plate exerts on the ball
    s = scale_of(fb, T, a_q)
    # ball: no in-plane force
    assert np.allclose(E_MAT.T @ R.T @ fb, 0, atol=1e-10 * s)
    mu = np.array([T[i] * st.quads[i].q for i in range(3)])
    # plate translation
    lhs = pr.m_p * (xd.v_p + pr.g * E3)
    assert np.allclose(lhs, mu.sum(0) - fb, atol=1e-10 * s, rtol=0)
    # plate rotation (body frame), ball contact point E r_b
    Er = E_MAT @ st.r_b
    lhs = pr.J_p @ dW + np.cross(W, pr.J_p @ W)
    rhs = sum(np.cross(pr.xa[i], R.T @ mu[i]) for i in range(3)) - np.cross(Er, R.T @ fb)
    assert np.allclose(lhs, rhs, atol=1e-10 * s, rtol=0)


@pytest.mark.parametrize("seed", SEEDS)
def test_momentum_balance(seed):
    """Total linear and angular momentum (about the inertial origin)."""
    assert_momentum_balance(*random_problem(seed))


# ---------------------------------------------------------------------------
# energy
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("seed", SEEDS)
def test_energy_balance_finite_difference(seed):
    x, u, p = random_problem(seed)
    xd = ref.full_dynamics(x, u, p)
    h = 1e-5 / max(1.0, np.linalg.norm(xd))
    Ep = sum(ref.energy(x + h * xd, p))
    Em = sum(ref.energy(x - h * xd, p))
    dE = (Ep - Em) / (2 * h)
    P = supplied_power(x, u, p)
    assert abs(dE - P) < 1e-6 * max(1.0, abs(P), abs(sum(ref.energy(x, p))))


@pytest.mark.parametrize("seed", SEEDS)
def test_energy_balance_analytic(seed):
    """dT/dt + dU/dt from the inertial accelerations equals the input power."""
    x, u, p = random_problem(seed)
    st, pr, xd, a_b, a_q = accelerations(x, u, p)
    R = st.R_p
    Wh = ref.hat(st.W_p)
    v_b = st.v_p + R @ Wh @ E_MAT @ st.r_b + R @ E_MAT @ st.v_b
    dE = pr.m_p * st.v_p @ xd.v_p + st.W_p @ pr.J_p @ xd.W_p + pr.m_b * v_b @ a_b
    dE += (pr.m_p + pr.m_b) * pr.g * st.v_p[2] + pr.m_b * pr.g * (v_b - st.v_p)[2]
    for i in range(3):
        qs, qd = st.quads[i], xd.quads[i]
        vi = st.v_p + R @ Wh @ pr.xa[i] + pr.l[i] * np.cross(qs.w, qs.q)
        dE += pr.m[i] * vi @ a_q[i] + qs.W @ pr.J[i] @ qd.W + pr.m[i] * pr.g * vi[2]
    P = supplied_power(x, u, p)
    assert abs(dE - P) < 1e-9 * max(1.0, abs(P))


def test_energy_terms_simple_case():
    """At rest, flat plate, hanging cables: T = 0 and U = sum m g z."""
    x, u, p = random_problem(0)
    st, pr = ref.unpack_x(x), ref.unpack_p(p)
    quads = tuple(ref.Quad(q=E3.copy(), w=np.zeros(3), R=np.eye(3), W=np.zeros(3))
                  for _ in range(3))
    st = ref.State(o_p=np.array([0.1, -0.2, 0.7]), v_p=np.zeros(3), R_p=np.eye(3),
                   W_p=np.zeros(3), r_b=np.array([0.1, 0.05]), v_b=np.zeros(2), quads=quads)
    T, U = ref.energy(ref.pack_x(st), p)
    Uexp = (pr.m_p + pr.m_b) * pr.g * 0.7 + sum(pr.m[i] * pr.g * (0.7 + pr.l[i]) for i in range(3))
    assert T == 0.0 and np.isclose(U, Uexp)


def test_static_hover_tensions():
    """Flat plate at rest, vertical cables, ball at the centre and thrusts that
    hold everything still: zero accelerations and the statically determined
    tensions."""
    _, _, p = random_problem(3)
    pr = ref.unpack_p(p)
    # equilateral attachments so that equal tensions balance the plate
    xa = np.array([[0.3 * np.cos(a), 0.3 * np.sin(a), 0.0]
                   for a in (0.0, 2 * np.pi / 3, 4 * np.pi / 3)])
    pr = pr._replace(xa=xa)
    p = ref.pack_p(pr)
    Tplate = (pr.m_p + pr.m_b) * pr.g / 3.0
    f = np.array([Tplate + pr.m[i] * pr.g for i in range(3)])
    quads = tuple(ref.Quad(q=E3.copy(), w=np.zeros(3), R=np.eye(3), W=np.zeros(3))
                  for _ in range(3))
    st = ref.State(o_p=np.zeros(3), v_p=np.zeros(3), R_p=np.eye(3), W_p=np.zeros(3),
                   r_b=np.zeros(2), v_b=np.zeros(2), quads=quads)
    x = ref.pack_x(st)
    u = ref.pack_u(f, np.zeros((3, 3)))
    assert np.allclose(ref.full_dynamics(x, u, p), 0, atol=1e-12)
    assert np.allclose(ref.cable_tension(x, u, p), Tplate)


# ---------------------------------------------------------------------------
# ball-plate blocks
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("seed", SEEDS[:6])
def test_mbp_is_hessian_of_kinetic_energy(seed):
    """M_bp is the metric of T_bp(dr, v, W) = 1/2 m_p|v|^2 + 1/2 W.J_p W
    + 1/2 m_b |v + R W x E r + R E dr|^2."""
    x, u, p = random_problem(seed)
    st, pr = ref.unpack_x(x), ref.unpack_p(p)
    R, Er = st.R_p, E_MAT @ st.r_b

    def Tbp(z):
        dr, v, W = z[0:2], z[2:5], z[5:8]
        vb = v + R @ np.cross(W, Er) + R @ E_MAT @ dr
        return 0.5 * pr.m_p * v @ v + 0.5 * W @ pr.J_p @ W + 0.5 * pr.m_b * vb @ vb

    H = np.zeros((8, 8))
    I8 = np.eye(8)
    for a in range(8):
        for b in range(8):  # exact for a quadratic form
            H[a, b] = Tbp(I8[a] + I8[b]) - Tbp(I8[a]) - Tbp(I8[b])
    M11, M12, M22, _, _ = ref.ball_plate_blocks(x[:22], p)
    M = np.block([[M11, M12], [M12.T, M22]])
    assert np.allclose(M, H, atol=1e-12)
    assert np.allclose(M, M.T) and np.all(np.linalg.eigvalsh(M) > 0)
    # M12^T in (20) equals the printed lower-left blocks of M_bp
    Erh = ref.hat(Er)
    assert np.allclose(M12.T, np.vstack([pr.m_b * R @ E_MAT, pr.m_b * Erh @ E_MAT]))


@pytest.mark.parametrize("seed", SEEDS[:6])
def test_ball_plate_newton_euler(seed):
    """ball_plate_accel with arbitrary mu satisfies Newton-Euler for ball and plate."""
    x, u, p = random_problem(seed)
    st, pr = ref.unpack_x(x), ref.unpack_p(p)
    rng = np.random.default_rng(100 + seed)
    mu = rng.normal(size=(3, 3)) * 5
    ddr, ddo, dW = ref.ball_plate_accel(x[:22], mu, p)
    R, W = st.R_p, st.W_p
    Wh = ref.hat(W)
    Er = E_MAT @ st.r_b
    a_b = ddo + R @ (Wh @ Wh @ Er + np.cross(dW, Er) + 2 * Wh @ E_MAT @ st.v_b + E_MAT @ ddr)
    fb = pr.m_b * (a_b + pr.g * E3)
    s = scale_of(fb, mu)
    assert np.allclose(E_MAT.T @ R.T @ fb, 0, atol=1e-10 * s)
    assert np.allclose(pr.m_p * (ddo + pr.g * E3), mu.sum(0) - fb, atol=1e-10 * s)
    lhs = pr.J_p @ dW + np.cross(W, pr.J_p @ W)
    rhs = sum(np.cross(pr.xa[i], R.T @ mu[i]) for i in range(3)) - np.cross(Er, R.T @ fb)
    assert np.allclose(lhs, rhs, atol=1e-10 * s)
