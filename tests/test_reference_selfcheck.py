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
* the rotors (issue 24): each rotor's wrench as specified, B B^-1 = I, the desaturation's
  priorities (v3 of the rule) by brute force (the collective yields to yaw no more than roll/pitch
  made it), every demand that fits passed untouched, its continuity, the motor lag's exponential,
  the rotor closed loop's ideal limit; broken variants (a spin sign, yaw before roll/pitch, v1's
  order, v2's rule, a yaw room too small or too large, ...) are caught.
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
    yaw_all_or_nothing,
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


# ---------------------------------------------------------------------------
# rotors (issue 24): mixer, desaturation by priority, motor lag
# ---------------------------------------------------------------------------
# Each check is a function of the reference (looked up at call time) that returns what is wrong
# with it, so the mutation tests at the end can replace one piece of the reference by a broken
# variant and see the check that is meant for it fail.
ROTOR_SEEDS = list(range(400))
SPIN = np.array([1.0, -1.0, 1.0, -1.0])


def random_rotors(rng, tau=None) -> ref.Rotors:
    lo = rng.choice([0.0, rng.uniform(0.0, 1.0)])
    return ref.Rotors(arm=rng.uniform(0.1, 0.3), thrust_min=lo, thrust_max=lo + rng.uniform(1.0, 8.0),
                      yaw_coefficient=rng.uniform(0.005, 0.03),
                      time_constant=rng.uniform(0.01, 0.1) if tau is None else tau)


def random_demand(rng, rot):
    """(f, M) whose per-rotor demand has its collective in [lo - S/3, hi + S/3] (S = hi - lo), its
    roll/pitch and yaw parts of a size drawn from small (nothing saturates) to twice S."""
    S = rot.thrust_max - rot.thrust_min
    c = rng.uniform(rot.thrust_min - S / 3, rot.thrust_max + S / 3)
    alpha, beta = rng.choice([0.05, 0.3, 0.6, 1.0]) * S * rng.normal(size=2)
    y = rng.choice([0.02, 0.2, 0.5, 1.0]) * S * rng.normal()
    wrench = ref.mixer(rot) @ (c + np.array([alpha, beta, -alpha, -beta]) + y * SPIN)
    return float(wrench[0]), wrench[1:4]


def rotor_case(seed: int):
    rng = np.random.default_rng(5000 + seed)
    rot = random_rotors(rng)
    f, M = random_demand(rng, rot)
    return f, M, rot


def _fits(v, rot, tol=1e-12):
    S = max(1.0, rot.thrust_max)
    return bool(np.all(v >= rot.thrust_min - tol * S) and np.all(v <= rot.thrust_max + tol * S))


def check_single_rotor_wrenches() -> float:
    """Each rotor alone, from the specification written out by hand (not from the reference's
    geometry): rotor j at a (cos(pi/4 + j pi/2), sin(..), 0) = a/sqrt2 (+-1, +-1, 0) pushing 1 N
    along the body e3 gives f = 1, M = r_j x e3 + c s_j e3, s = (+1, -1, +1, -1)."""
    worst = 0.0
    for seed in range(5):
        rot = random_rotors(np.random.default_rng(seed))
        h, c = rot.arm / np.sqrt(2.0), rot.yaw_coefficient
        by_hand = [(1, h, -h, c), (1, h, h, -c), (1, -h, h, c), (1, -h, -h, -c)]  # (f, y_j, -x_j, c s_j)
        for j in range(4):
            f, M = ref.rotor_wrench(np.eye(4)[j], rot)
            worst = max(worst, float(np.abs(np.r_[f, M] - by_hand[j]).max()))
    return worst


def check_mixer_inverse() -> float:
    """B (B^-1 w) = w for each part of the demand: the collective, roll/pitch and yaw parts land on
    their own entries of the wrench only; and B^-1 is B's inverse (np.linalg.inv)."""
    worst = 0.0
    for seed in ROTOR_SEEDS[:50]:
        f, M, rot = rotor_case(seed)
        B = ref.mixer(rot)
        d_T, d_rp, d_y = ref.demand_parts(f, M, rot)
        want = [np.r_[f, 0, 0, 0], np.r_[0, M[0], M[1], 0], np.r_[0, 0, 0, M[2]]]
        for part, w in zip((d_T, d_rp, d_y), want):
            worst = max(worst, float(np.abs(B @ part - w).max()) / max(1.0, np.abs(w).max()))
        d = np.linalg.solve(B, np.r_[f, M])
        worst = max(worst, float(np.abs(d - (d_T + d_rp + d_y)).max()) / max(1.0, np.abs(d).max()))
    return worst


def _spread(v) -> float:
    return float(np.max(v) - np.min(v))


PRIORITIES = ("range", "wrench", "roll/pitch scaled", "collective kept", "yaw fits", "yaw largest",
              "collective least")
"""The keys priority_violations' messages start with (the mutation tests count them per key)."""


def collective_error(r, c: float, rot, grid) -> float:
    """By brute force: the distance from c to the nearest collective of ``grid`` at which c' + r fits
    [lo, hi] (np.inf if none does)."""
    S = max(1.0, rot.thrust_max)
    cand = grid[:, None] + np.asarray(r)[None, :]
    ok = grid[np.all((cand >= rot.thrust_min - 1e-12 * S) & (cand <= rot.thrust_max + 1e-12 * S), axis=1)]
    return float(np.min(np.abs(ok - c))) if ok.size else np.inf


def largest_yaw_scan(r, sign, y: float, c: float, e: float, rot, count: int = 4001) -> float:
    """By brute force over the collectives m' in [c - e, c + e] (a scan of ``count``, both ends in it): the
    largest yaw y' in [0, y] for which m' + r + sign y' fits [lo, hi], -1 if none does. At each m' the yaw
    that fits is an interval, rotor by rotor (a P rotor needs lo <= m' + r_j + y' <= hi, an N rotor
    lo <= m' + r_j - y' <= hi): its upper end if it is not empty. A scan only misses yaw, so a value above
    the rule's y_kept proves the rule wrong."""
    lo, hi = rot.thrust_min, rot.thrust_max
    S = max(1.0, hi)
    m = np.linspace(c - e, c + e, count)[:, None] if e > 0 else np.array([[c]])
    base = m + np.asarray(r)[None, :]
    up = np.where(sign > 0, hi - base, base - lo)        # the yaw a rotor allows before leaving the range
    down = np.where(sign > 0, lo - base, base - hi)      # the yaw it needs to enter it
    top = np.minimum(np.min(up, axis=1), y)
    bottom = np.maximum(np.max(down, axis=1), 0.0)
    ok = top >= bottom - 1e-12 * S
    return float(np.max(top[ok])) if ok.any() else -1.0


def largest_yaw_lp(r, sign, y: float, c: float, e: float, rot) -> float:
    """The same maximum, exactly, as a linear program in (m', y') (scipy's HiGHS): maximise y' subject to
    c - e <= m' <= c + e, 0 <= y' <= y, lo <= m' + r_j + sign_j y' <= hi."""
    from scipy.optimize import linprog

    lo, hi = rot.thrust_min, rot.thrust_max
    A = np.column_stack([np.ones(4), sign])
    res = linprog([0.0, -1.0], A_ub=np.vstack([A, -A]), b_ub=np.r_[hi - np.asarray(r), np.asarray(r) - lo],
                  bounds=[(c - e, c + e), (0.0, y)], method="highs")
    assert res.status == 0, res.message
    return float(res.x[1])


def priority_violations() -> list[str]:
    """The priorities of the specification (v3), each stated as what the command must achieve and checked
    by brute force where it can be (not by restating the rule); every message starts with its key:

    * range: every command in [lo, hi];
    * wrench: the command's thrust is 4 m, its roll and pitch k_rp times the demanded ones, its yaw k_y
      times (so the command is m + k_rp d_rp + k_y d_y: nothing but the three scales and the collective);
    * roll/pitch scaled: k_rp < 1 exactly when their spread w > W = hi - lo, and then by the least
      (k_rp w = W: 1e-7 more does not fit), so yaw never costs roll/pitch anything;
    * collective kept: e, the distance from f/4 to the collectives at which r = k_rp d_rp fits (the
      interval [lo - min r, hi - max r], and a scan of 20001 collectives to the scan's step), is the
      rule's e, and the final collective m is within e of f/4: yaw costs the collective no more than
      roll/pitch did;
    * yaw fits: the command's spread is at most W;
    * yaw largest: no larger yaw fits beside r with a collective within e of f/4: a scan of 4001 such
      collectives, each with the largest yaw that fits at it, finds none above y_kept, and a linear
      program over (collective, yaw) finds y_kept's maximum (so the yaw is not cut more than needed);
    * collective least: of the collectives c at which c + (command - m) fits [lo, hi] (a scan of 20001),
      m is the nearest to f/4 (so m = f/4 where f/4 fits).
    """
    bad = []
    for seed in ROTOR_SEEDS:
        f, M, rot = rotor_case(seed)
        lo, hi = rot.thrust_min, rot.thrust_max
        W, S = hi - lo, max(1.0, hi)
        c = f / 4
        al = ref.allocate(f, M, rot)
        tag = f"seed {seed}"
        if not _fits(al.command, rot):
            bad.append(f"range: {tag}: command outside [lo, hi]")
        fp, Mp = ref.rotor_wrench(al.command, rot)
        tol = 1e-9 * max(1.0, np.abs(M).max(), abs(f))
        if abs(fp - 4 * al.collective) > tol:
            bad.append(f"wrench: {tag}: thrust {fp} is not 4 m")
        if np.abs(Mp[:2] - al.k_rp * M[:2]).max() > tol or abs(Mp[2] - al.k_y * M[2]) > tol:
            bad.append(f"wrench: {tag}: the moments are not k_rp M1, k_rp M2, k_y M3")
        _, d_rp, d_y = ref.demand_parts(f, M, rot)
        w = _spread(d_rp)
        if (al.k_rp < 1.0) != (w > W) or (al.k_rp < 1.0 and (al.k_rp + 1e-7) * w <= W):
            bad.append(f"roll/pitch scaled: {tag}: k_rp {al.k_rp} with a spread {w} in a range {W}")
        r = al.k_rp * d_rp
        span = np.abs(al.command - al.collective).max() + W + abs(c)
        grid = np.linspace(lo - span, hi + span, 20001)
        step = grid[1] - grid[0]
        e = max(lo - float(r.min()) - c, c - hi + float(r.max()), 0.0)  # c's distance to where r fits
        if abs(collective_error(r, c, rot, grid) - e) > step or abs(e - al.e) > 1e-12 * S:
            bad.append(f"collective kept: {tag}: e {al.e}, the scan finds {collective_error(r, c, rot, grid)}")
        if abs(al.collective - c) > e + 1e-12 * S:
            bad.append(f"collective kept: {tag}: moved {al.collective - c}, roll/pitch alone cost {e}")
        if _spread(r + al.k_y * d_y) > W + 1e-12 * S:
            bad.append(f"yaw fits: {tag}: yaw scale {al.k_y} widens the spread past {W}")
        sign = np.sign(d_y) if d_y.any() else SPIN
        y = float(np.abs(d_y).max())
        scan = largest_yaw_scan(r, sign, y, c, e, rot)
        lp = largest_yaw_lp(r, sign, y, c, e, rot)
        if scan > al.y_kept + 1e-9 * S:
            bad.append(f"yaw largest: {tag}: y_kept {al.y_kept}, but {scan} fits with a collective within e")
        if abs(lp - al.y_kept) > 1e-7 * S:
            bad.append(f"yaw largest: {tag}: y_kept {al.y_kept}, the linear program's {lp}")
        v = al.command - al.collective
        cand = grid[:, None] + v[None, :]
        ok = grid[np.all((cand >= lo - 1e-12 * S) & (cand <= hi + 1e-12 * S), axis=1)]
        if ok.size:
            nearest = ok[np.argmin(np.abs(ok - c))]
            if abs(al.collective - c) > abs(nearest - c) + step:
                bad.append(f"collective least: {tag}: moved {al.collective - c}, {nearest - c} would do")
    return bad


def fitting_demand(rng, rot):
    """(f, M, d): a demand d drawn in the box [lo, hi]^4 (every demand that fits is one), each entry on
    a face of the box with probability 1/4; (f; M) = B d."""
    lo, hi = rot.thrust_min, rot.thrust_max
    d = rng.uniform(lo, hi, 4)
    face = rng.uniform(size=4) < 0.25
    d[face] = rng.choice([lo, hi], size=int(face.sum()))
    w = ref.mixer(rot) @ d
    return float(w[0]), w[1:4], d


V1_COUNTEREXAMPLE = (ref.Rotors(arm=0.17, thrust_min=0.0, thrust_max=5.0, yaw_coefficient=0.016, time_constant=0.03),
                     np.array([2.1, 0.5, 0.1, 0.5]))
"""d in [0, 5]: v1 of the rule fitted its roll/pitch part with the collective first (rotor 2 at -0.2 N),
raising the collective by 0.2 N and commanding d + 0.2 (found by this reference)."""


def check_fitting_untouched(n_cases: int = 2000) -> tuple[int, int, float]:
    """Every demand that fits passes untouched (command = demand, shortfall 0): the v1 counterexample
    and n_cases demands of :func:`fitting_demand`. Returns (how many, how many of them v1's order
    would have changed (their collective plus roll/pitch part leaves [lo, hi]), the largest
    |command - demand| / max(1, hi))."""
    rng = np.random.default_rng(8100)
    rot0, d0 = V1_COUNTEREXAMPLE
    w0 = ref.mixer(rot0) @ d0
    cases = [(float(w0[0]), w0[1:4], d0, rot0)]
    for _ in range(n_cases):
        rot = random_rotors(rng)
        cases.append((*fitting_demand(rng, rot), rot))
    v1_changed, worst = 0, 0.0
    for f, M, d, rot in cases:
        d_T, d_rp, _ = ref.demand_parts(f, M, rot)
        v1_changed += not _fits(d_T + d_rp, rot, 0.0)
        al = ref.allocate(f, M, rot)
        scale = max(1.0, rot.thrust_max)
        worst = max(worst, float(np.abs(al.command - d).max()) / scale, al.shortfall / scale)
    return len(cases), v1_changed, worst


def continuity_ratio(n_paths: int = 40, steps: int = 1000) -> tuple[float, int]:
    """The rule along straight lines in (f, M) crossing its switches: the largest
    |delta command|_inf / bound over the steps, and how many steps changed branch.

    The bound is the exact rule's Lipschitz bound (derived by hand, stage by stage, for sup-norm
    changes e_T of f/4, e_rp of d_rp, e_y of d_y (signed: crossing M3 = 0 counts)): w moves by
    <= 2 e_rp, so r_j = d_rp_j W / max(w, W) by <= e_rp + 2 e_rp |d_rp_j| / max(w, W) <= 3 e_rp
    (|d_rp_j| <= w, the d_rp_j summing to 0); m* - f/4 = clamp(0, L* - f/4, U* - f/4) and so e by
    <= e_T + 3 e_rp; the spread term by <= 3 e_rp (half of P's max against N's min), the N and P terms
    by <= 3 e_rp + e_T + (e_T + 3 e_rp) = 2 e_T + 6 e_rp, so the room by <= 2 e_T + 6 e_rp; the signed
    yaw sign(d_y_j) min(y, room) = clamp(d_y_j, -room, room) by <= e_y + 2 e_T + 6 e_rp (across M3 = 0,
    where P and N swap, by <= |d_y| before + after = e_y), so v by <= e_v = 9 e_rp + e_y + 2 e_T;
    m = clamp(f/4, lo - min v, hi - max v) by <= max(e_T, e_v) = e_v; the command m + v (its clamp
    1-Lipschitz) by <= 2 e_v. A continuous rule has ratio <= 1; a jump gives the ratio of the jump to a
    step's bound, large."""
    worst, switches = 0.0, 0
    for path in range(n_paths):
        rng = np.random.default_rng(9000 + path)
        rot = random_rotors(rng)
        (f0, M0), (f1, M1) = random_demand(rng, rot), random_demand(rng, rot)
        prev = None
        for s in np.linspace(0.0, 1.0, steps + 1):
            f, M = f0 + s * (f1 - f0), M0 + s * (M1 - M0)
            al = ref.allocate(f, M, rot)
            d_T, d_rp, d_y = ref.demand_parts(f, M, rot)
            room = (al.y, *ref.yaw_terms(al.r, d_y, rot, f / 4, al.e))
            branch = (al.k_rp < 1.0, al.e > 0, int(np.argmin(room)), int(np.sign(al.collective - f / 4)),
                      bool(M[2] > 0))
            if prev is not None:
                e_T, e_rp = abs(d_T[0] - prev[1][0]), float(np.abs(d_rp - prev[2]).max())
                e_y = float(np.abs(d_y - prev[3]).max())
                bound = 2 * (9 * e_rp + e_y + 2 * e_T) + 1e-12
                worst = max(worst, float(np.abs(al.command - prev[0]).max()) / bound)
                switches += branch != prev[4]
            prev = (al.command, d_T, d_rp, d_y, branch)
    return worst, switches
def check_motor_lag() -> float:
    """The lag integrated with a constant command (RK4, 400 steps over 3 tau) against
    f(t) = c + (f(0) - c) exp(-t/tau); with tau = 0 the rate is 0 and the plant feels the command."""
    worst = 0.0
    rng = np.random.default_rng(7)
    for _ in range(5):
        tau = rng.uniform(0.01, 0.1)
        c, f = rng.uniform(0, 5, 4), rng.uniform(0, 5, 4)
        f0, dt = f.copy(), 3 * tau / 400
        for _ in range(400):
            k1 = ref.motor_lag_rate(c, f, tau)
            k2 = ref.motor_lag_rate(c, f + dt / 2 * k1, tau)
            k3 = ref.motor_lag_rate(c, f + dt / 2 * k2, tau)
            k4 = ref.motor_lag_rate(c, f + dt * k3, tau)
            f = f + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        worst = max(worst, float(np.abs(f - (c + (f0 - c) * np.exp(-3.0))).max()))
        worst = max(worst, float(np.abs(ref.motor_lag_rate(c, f0, 0.0)).max()),
                    float(np.abs(ref.applied_thrust(c, f0, 0.0) - c).max()),
                    float(np.abs(ref.applied_thrust(c, f0, tau) - f0).max()))
    return worst


def test_rotor_wrenches_are_the_specified_ones():
    assert check_single_rotor_wrenches() < 1e-15


def test_rotor_moments_are_r_cross_f():
    """Roll and pitch of any four thrusts are sum_j r_j x (f_j e3) (the cross product, numerically)."""
    rng = np.random.default_rng(3)
    for _ in range(10):
        rot = random_rotors(rng)
        th = rng.uniform(0, 5, 4)
        r = ref.rotor_positions(rot.arm)
        _, M = ref.rotor_wrench(th, rot)
        assert np.allclose(M[:2], sum(np.cross(r[j], th[j] * E3) for j in range(4))[:2], atol=1e-14)
        assert np.allclose(np.linalg.norm(r, axis=1), rot.arm) and np.allclose(r[:, 2], 0)


def test_mixer_inverse_is_exact():
    assert check_mixer_inverse() < 1e-13


def test_rotor_params_read_through_the_layout():
    """with_rotors writes the tables in the specification's order by hand; rotor_params reads them by
    name through cablesus.layout: the two agree, so the layout's order is the specification's."""
    rng = np.random.default_rng(11)
    for n in (3, 4):
        _, _, p0 = helpers_problem(rng, n)
        rots = [random_rotors(rng) for _ in range(n)]
        p = ref.with_rotors(p0, rots)
        assert ref.has_rotors(p) and ref.has_drag(p) and len(p) == 17 + 21 * n
        assert ref.rotor_params(p) == tuple(rots)
        assert np.array_equal(ref.pack_p(ref.unpack_p(p)), ref.with_drag(p0))  # the plant's part unchanged


def helpers_problem(rng, n):
    from samples import problem as sample_problem

    x, u, p = sample_problem(int(rng.integers(1 << 30)), n=n)
    return x, u, ref.pack_p(ref.unpack_p(p))[:17 + 16 * n]


def test_priorities_hold():
    assert priority_violations() == []


def test_demands_that_fit_pass_untouched():
    """Every demand that fits passes untouched, including those v1's order changed (a few hundred) and v1's
    counterexample itself."""
    count, v1_changed, worst = check_fitting_untouched()
    assert count > 2000 and v1_changed >= 200 and worst < 1e-12, (count, v1_changed, worst)


def test_the_v1_counterexample_passes_untouched():
    """d = (2.1, 0.5, 0.1, 0.5) N in [0, 5]: its roll/pitch part with the collective alone would take
    rotor 2 to -0.2 N, which v1 answered by raising the collective 0.2 N; v3 lets the yaw use the
    collective window that opens (e = 0.2 N about f/4), and d itself fits at f/4, so nothing moves."""
    rot, d = V1_COUNTEREXAMPLE
    w = ref.mixer(rot) @ d
    al = ref.allocate(w[0], w[1:], rot)
    d_T, d_rp, _ = ref.demand_parts(w[0], w[1:], rot)
    assert (d_T + d_rp).min() < -0.19  # what v1 fitted first
    assert np.allclose(al.demand, d, atol=1e-14)
    assert np.abs(al.command - d).max() < 1e-14 and al.shortfall < 1e-14
    assert al.k_rp == 1.0 and al.k_y == 1.0 and al.collective == w[0] / 4
    assert abs(al.e - 0.2) < 1e-12  # the window v3's yaw may use, and does not need to


DEFAULT_ROTORS = ref.Rotors(arm=0.17, thrust_min=0.0, thrust_max=5.0, yaw_coefficient=0.016, time_constant=0.03)


def _allocate_d(d, rot=DEFAULT_ROTORS) -> ref.Allocation:
    w = ref.mixer(rot) @ np.asarray(d, dtype=float)
    return ref.allocate(w[0], w[1:], rot)


def test_yaw_uses_only_the_collective_window_roll_pitch_opened():
    """Roll alone spanning twice the range (d_rp = (W, 0, -W, 0), scaled to W: r = (2.5, 0, -2.5, 0) on
    [0, 5]) fixes the collective r fits at, m* = 2.5, and a yaw of 2 N per rotor (P = {0, 2}) would lower
    it. Asked for f/4 = 1.5 N (e = 1 N): yaw may take the collective down to 0.5 N; the spread allows W/4
    = 1.25 N of yaw at a collective of 1.25 N, within e: command (5, 0, 0, 0). Asked for f/4 = 2.5 N
    (e = 0): rotor 0 already at hi and the collective may not drop, so no yaw: (5, 2.5, 0, 2.5), the
    thrust of 10 N kept (v2 kept W/4 of yaw there and dropped the thrust to 5 N)."""
    W = 5.0
    low = _allocate_d(1.5 + np.array([W, 0.0, -W, 0.0]) + 2.0 * SPIN)
    assert low.k_rp == 0.5 and abs(low.m_star - 2.5) < 1e-12 and abs(low.e - 1.0) < 1e-12
    assert abs(low.y_kept - W / 4) < 1e-12 and abs(low.collective - 1.25) < 1e-12
    assert np.allclose(low.command, [5.0, 0.0, 0.0, 0.0], atol=1e-12)
    mid = _allocate_d(2.5 + np.array([W, 0.0, -W, 0.0]) + 2.0 * SPIN)
    assert mid.k_rp == 0.5 and mid.e < 1e-12 and mid.y_kept < 1e-12 and abs(mid.collective - 2.5) < 1e-12
    assert np.allclose(mid.command, [5.0, 2.5, 0.0, 2.5], atol=1e-12)


def test_the_thrust_is_kept_before_yaw():
    """v2's example: d = (6, 4, 6, 4) N on [0, 5] (f/4 = 5 = hi, a yaw of 1 N per rotor). v2 fitted the yaw
    first and gave (5, 3, 5, 3), 4 N of thrust lost to keep the yaw; v3: r = 0, m* = 5, e = 0, so
    y_kept = min(1, 2.5, 5, 0) = 0: command (5, 5, 5, 5), the thrust kept, the yaw dropped. With hi = 5.5
    the P rotors have 0.5 N left: half the yaw, the thrust still 20 N: (5.5, 4.5, 5.5, 4.5)."""
    al = _allocate_d([6.0, 4.0, 6.0, 4.0])
    assert al.e < 1e-12 and al.y_kept < 1e-12 and abs(al.collective - 5.0) < 1e-12
    assert np.allclose(al.command, [5.0, 5.0, 5.0, 5.0], atol=1e-12)
    assert abs(ref.rotor_wrench(al.command, DEFAULT_ROTORS)[0] - 20.0) < 1e-12
    wider = _allocate_d([6.0, 4.0, 6.0, 4.0], DEFAULT_ROTORS._replace(thrust_max=5.5))
    assert abs(wider.y_kept - 0.5) < 1e-12 and abs(wider.k_y - 0.5) < 1e-12
    assert np.allclose(wider.command, [5.5, 4.5, 5.5, 4.5], atol=1e-12)


def test_commands_stay_in_range_for_wild_demands():
    rng = np.random.default_rng(21)
    for _ in range(300):
        rot = random_rotors(rng)
        f = rng.uniform(-50, 100)
        M = rng.normal(size=3) * rng.choice([0.01, 1.0, 100.0])
        al = ref.allocate(f, M, rot)
        assert _fits(al.command, rot) and 0.0 <= al.k_rp <= 1.0 and 0.0 <= al.k_y <= 1.0


def test_rule_is_continuous_across_its_switches():
    worst, switches = continuity_ratio()
    assert switches >= 100 and worst <= 1.0, (worst, switches)


def test_motor_lag_is_first_order():
    assert check_motor_lag() < 1e-9


def test_team_allocation_is_per_quadrotor():
    """rotor_allocation: quadrotor i's four commands at 4 i .. 4 i + 3, from its own u entries and table."""
    rng = np.random.default_rng(13)
    _, _, p0 = helpers_problem(rng, 4)
    rots = [random_rotors(rng) for _ in range(4)]
    p = ref.with_rotors(p0, rots)
    fM = [random_demand(rng, r) for r in rots]
    u = ref.pack_u(np.array([a for a, _ in fM]), np.array([b for _, b in fM]))
    command, demand, shortfall = ref.rotor_allocation(u, p)
    for i, (f, M) in enumerate(fM):
        al = ref.allocate(f, M, rots[i])
        assert np.array_equal(command[4 * i:4 * i + 4], al.command)
        assert np.array_equal(demand[4 * i:4 * i + 4], al.demand) and shortfall[i] == al.shortfall
    assert np.allclose(ref.team_wrench(demand, p), u, atol=1e-12)


@pytest.mark.parametrize("seed", SEEDS[:6])
def test_rotor_closed_loop_is_transparent_when_nothing_saturates(seed):
    """Rotors that cannot saturate (range +-1e4 N) and no lag: the rotor closed loop is the plant under the
    controller's own wrench, to rounding; with a lag and the rotors at their commands, the same and no
    rotor moves; the plant feels only the actual thrusts (a different u moves the rotors, not the plant)."""
    x, _, p0 = random_problem(seed)
    rng = np.random.default_rng(seed)
    k = np.r_[rng.uniform(0.5, 6.0, 8), rng.uniform(0.5, 5.0), rng.uniform(0.5, 3.0), rng.uniform(0.05, 0.5),
              rng.uniform(-1, 2)]
    wide = [ref.Rotors(0.17, -1e4, 1e4, 0.016, 0.0) for _ in range(3)]
    p = ref.with_rotors(p0, wide)
    u = ref.controller(x, p0, k)["u"]
    out = ref.closed_loop_rotors(np.r_[x, np.zeros(12)], p, k)
    want = ref.full_dynamics(x, u, p0)
    assert np.abs(out["xdot"][:76] - want).max() <= 1e-9 * scale_of(want) and not out["xdot"][76:].any()
    assert np.abs(out["u_applied"] - u).max() <= 1e-9 * scale_of(u)
    lag = ref.with_rotors(p0, [r._replace(time_constant=0.05) for r in wide])
    x_r = np.r_[x, out["rotor_command"]]
    out = ref.closed_loop_rotors(x_r, lag, k)
    assert np.abs(out["xdot"][:76] - want).max() <= 1e-9 * scale_of(want)
    assert np.abs(out["xdot"][76:]).max() <= 1e-12 * scale_of(out["rotor_command"]) / 0.05
    other = ref.closed_loop_rotors(x_r, lag, k, u=1.1 * u)
    assert np.array_equal(other["xdot"][:76], out["xdot"][:76])
    assert np.allclose(other["xdot"][76:], (other["rotor_command"] - out["rotor_command"]) / 0.05, atol=1e-9)


@pytest.mark.parametrize("seed", SEEDS[:4])
def test_slack_rotor_closed_loop_all_taut_is_the_rigid_one(seed):
    x, _, p0 = random_problem(seed)
    rng = np.random.default_rng(seed)
    k = np.r_[rng.uniform(0.5, 6.0, 8), 1.0, 1.0, 0.2, 0.0]
    rots = [random_rotors(rng) for _ in range(3)]
    p = ref.with_rotors(p0, rots)
    thrust = rng.uniform(0, 5, 12)
    rigid = ref.closed_loop_rotors(np.r_[x, thrust], p, k)
    pr = ref.unpack_p(p)
    slack = ref.closed_loop_slack_rotors(np.r_[x, pr.l, np.zeros(3), thrust], p, k, np.ones(3))
    xd = slack["xdot"]
    assert np.abs(xd[:76] - rigid["xdot"][:76]).max() <= 1e-9 * scale_of(rigid["xdot"])
    assert np.array_equal(xd[82:], rigid["xdot"][76:]) and not xd[76:82].any()
    assert np.allclose(slack["tension"], rigid["cable_tension"], rtol=1e-9, atol=1e-9)


# -- the checks above fail on broken variants of the reference -----------------------------------
def _alloc(f, M, rot, k_rp, k_y, v, m) -> ref.Allocation:
    """An Allocation of a broken rule (its margins unset) from its scales, differential part and collective."""
    d_T, d_rp, d_y = ref.demand_parts(f, M, rot)
    d = d_T + d_rp + d_y
    command = ref.clamp(m + v, rot.thrust_min, rot.thrust_max)
    y = float(np.abs(d_y).max())
    return ref.Allocation(command=command, demand=d, shortfall=float(np.abs(command - d).max()), k_rp=k_rp,
                          r=k_rp * d_rp, m_star=np.nan, e=np.nan, y=y, room=np.nan, y_kept=k_y * y, k_y=k_y, v=v,
                          collective=m, margin=0.0, gain_margin=0.0)


def _largest(fits) -> float:
    """The largest k in [0, 1] with fits(k) (fits monotone, fits(0) true), by bisection."""
    if fits(1.0):
        return 1.0
    a, b = 0.0, 1.0
    for _ in range(60):
        a, b = ((a + b) / 2, b) if fits((a + b) / 2) else (a, (a + b) / 2)
    return a


def _yaw_first(f, M, rot):
    """Yaw fitted first (whole, as far as the range allows), then roll/pitch scaled into the spread left."""
    _, d_rp, d_y = ref.demand_parts(f, M, rot)
    W = rot.thrust_max - rot.thrust_min
    k_y = min(1.0, W / max(_spread(d_y), 1e-300))
    k_rp = _largest(lambda k: _spread(k_y * d_y + k * d_rp) <= W)
    v = k_rp * d_rp + k_y * d_y
    return _alloc(f, M, rot, k_rp, k_y, v, ref.fit_collective(f, v, rot))


def _one_scale(f, M, rot):
    """Roll/pitch and yaw scaled together (one gain for the whole differential part, a naive mixer)."""
    _, d_rp, d_y = ref.demand_parts(f, M, rot)
    k = min(1.0, (rot.thrust_max - rot.thrust_min) / max(_spread(d_rp + d_y), 1e-300))
    v = k * (d_rp + d_y)
    return _alloc(f, M, rot, k, k, v, ref.fit_collective(f, v, rot))


def _v1(f, M, rot):
    """v1 of the rule: the collective clamped, roll/pitch fitted with it by moving it, yaw into the room left."""
    _, d_rp, d_y = ref.demand_parts(f, M, rot)
    lo, hi = rot.thrust_min, rot.thrust_max
    a, b = d_rp.min(), d_rp.max()
    k_rp = (hi - lo) / max(b - a, hi - lo)
    m = float(ref.clamp(float(ref.clamp(f / 4, lo, hi)), lo - k_rp * a, hi - k_rp * b))
    u = m + k_rp * d_rp
    room = np.where(d_y > 0, hi - u, u - lo)
    k_y = min([1.0] + [max(room[j], 0.0) / abs(d_y[j]) for j in range(4) if d_y[j] != 0])
    return _alloc(f, M, rot, k_rp, k_y, k_rp * d_rp + k_y * d_y, m)


def _yaw_window_scaled(scale: float):
    """The yaw fitted with a collective window of scale * e about f/4 instead of e (0: none, 2: twice)."""
    def broken(orig):
        return lambda r, d_y, rot, c, e: orig(r, d_y, rot, c, scale * e)
    return broken


def _v2_collective_gives_way() -> bool:
    """v2's answer on its own example: d = (6, 4, 6, 4) N on [0, 5] commanded (5, 3, 5, 3)."""
    return bool(np.allclose(_allocate_d([6.0, 4.0, 6.0, 4.0]).command, [5.0, 3.0, 5.0, 3.0], atol=1e-9))


def _collective_to_the_middle(orig):
    """Where the collective must move, moved to the middle of [lo - min v, hi - max v] instead of its nearest end."""
    def fit_collective(f, v, rot):
        m = orig(f, v, rot)
        return m if m == f / 4 else (rot.thrust_min + rot.thrust_max - float(np.min(v)) - float(np.max(v))) / 2
    return fit_collective


def _half_roll_pitch_inverse(orig):
    def wrapped(f, M, rot):
        d_T, d_rp, d_y = orig(f, M, rot)
        return d_T, 0.5 * d_rp, d_y  # 1/(4 a^2) for 1/(2 a^2)
    return wrapped


def _violations(key: str) -> int:
    assert key in PRIORITIES
    return sum(v.startswith(key + ":") for v in priority_violations())


ROTOR_MUTANTS = {
    # name: (attribute of reference, its broken value (a factory of the original), the check that must fail)
    "spin signs flipped": ("ROTOR_SPIN", lambda orig: -orig, lambda: check_single_rotor_wrenches() > 1e-3),
    "B^-1 roll/pitch halved": ("demand_parts", _half_roll_pitch_inverse, lambda: check_mixer_inverse() > 1e-3),
    "yaw before roll/pitch": ("allocate", lambda orig: _yaw_first, lambda: _violations("roll/pitch scaled") > 10),
    "one scale for roll/pitch and yaw": ("allocate", lambda orig: _one_scale,
                                         lambda: _violations("roll/pitch scaled") > 10),
    "v1: roll/pitch fitted with the collective before yaw": (
        "allocate", lambda orig: _v1, lambda: check_fitting_untouched(300)[2] > 1e-2),
    "v2: the yaw room from the spread alone (the collective gives way)": (
        "yaw_room", lambda orig: lambda r, d_y, rot, c, e: ref.yaw_terms(r, d_y, rot, c, e)[0],
        lambda: _violations("collective kept") > 10 and _v2_collective_gives_way()),
    "yaw room from the whole spread of r": ("yaw_room", lambda orig: lambda r, d_y, rot, c, e: min(
        (rot.thrust_max - rot.thrust_min - _spread(r)) / 2, *ref.yaw_terms(r, d_y, rot, c, e)[1:]),
        lambda: _violations("yaw largest") > 10),
    "yaw room ignoring roll/pitch": ("yaw_room", lambda orig: lambda r, d_y, rot, c, e: (
        rot.thrust_max - rot.thrust_min) / 2, lambda: _violations("yaw fits") > 10),
    "yaw without the collective's window (e = 0)": ("fit_yaw", _yaw_window_scaled(0.0),
                                                    lambda: _violations("yaw largest") > 10),
    "yaw with twice the collective's window": ("fit_yaw", _yaw_window_scaled(2.0),
                                               lambda: _violations("collective kept") > 10),
    "collective to the middle of its bounds": ("fit_collective", _collective_to_the_middle,
                                               lambda: _violations("collective least") > 10),
    "collective clamped to [lo, hi] only": ("fit_collective", lambda orig: lambda f, v, rot: float(
        ref.clamp(f / 4, rot.thrust_min, rot.thrust_max)), lambda: _violations("wrench") > 10),
    "yaw all or nothing": ("fit_yaw", yaw_all_or_nothing, lambda: continuity_ratio(10)[0] > 10),
    "lag toward the wrong side": ("motor_lag_rate", lambda orig: lambda c, f, tau: -orig(c, f, tau),
                                  lambda: check_motor_lag() > 1e-3),
}


@pytest.mark.parametrize("name", list(ROTOR_MUTANTS))
def test_rotor_checks_detect_broken_reference(name, monkeypatch):
    attr, broken, fails = ROTOR_MUTANTS[name]
    monkeypatch.setattr(ref, attr, broken(getattr(ref, attr)))
    assert fails(), name
