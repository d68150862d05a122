"""Property (of the independent reference): tests/reference.py's controller gives the paper's closed loop.

The controller is put, at random states, on the manifold where the design
assumptions of Section III hold exactly:

* each cable lies along its desired tension, q_i = mu_i / |mu_i| (w_i random,
  perpendicular to q_i);
* each quadrotor's body z axis lies along its commanded thrust,
  R_i e3 = u_i / |u_i| (R_i = R_d,test Rz(theta_i), R_d,test built here by
  Gram-Schmidt, independently of the reference's R_d).

There the plant (reference.full_dynamics / cable_tension, checked against
Newton-Euler in test_reference_selfcheck.py) must produce the closed loop of
the paper:

    ddot o_p = U1, dot W_p = U2 = -k2 eta - k1 W_p,
    e3^T R_p^T ddot o_p = -k5 e3.v_p - k6 (e3.o_p - z_d),
    ddot r_b = -k4 r_b - k3 v_b + E^T hat(E r_b) dot W_p,
    T_i q_i = mu_i, T_i > 0, sum mu_i = F, sum hat(x_i) R_p^T mu_i = tau,
    dot w_i = -k7 e_q - k8 e_w = -k8 w_i (e_q = 0 here),
    J_i dot W_i = -(kR/eps^2) e_R - (kW/eps) W_i (paper (37); the W x J W
      in M_i cancels the gyroscopic term),
      with e_R = sin(theta_i) e3 for R_d^T R_i = Rz(theta_i).

eta and e_R are checked to be the gradients of their attitude error functions
by finite differences. The last group of tests replaces one piece of the
reference controller by a broken variant (sign errors, wrong allocation, ...)
and asserts that the corresponding check fails, so these tests can fail.
NumPy only.
"""
from __future__ import annotations

import numpy as np
import pytest
import reference as ref

E1 = np.array([1.0, 0.0, 0.0])
E3 = np.array([0.0, 0.0, 1.0])
E_MAT = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
SEEDS = list(range(60))
MUT_SEEDS = list(range(10))
TOL = 1e-9       # real controller: residuals are ~1e-14
MUT_TOL = 1e-6   # a broken controller must exceed this (smallest seen: ~1e-4)


# ---------------------------------------------------------------------------
# small independent helpers
# ---------------------------------------------------------------------------
def skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def expm_so3(v):
    """Rodrigues' formula for exp(hat(v))."""
    th = np.linalg.norm(v)
    K = skew(v)
    if th < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + np.sin(th) / th * K + (1 - np.cos(th)) / th ** 2 * K @ K


def rot_z(th):
    c, s = np.cos(th), np.sin(th)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def random_rotation(rng):
    Q, Rr = np.linalg.qr(rng.normal(size=(3, 3)))
    Q = Q @ np.diag(np.sign(np.diag(Rr)))
    if np.linalg.det(Q) < 0:
        Q[:, 0] = -Q[:, 0]
    return Q


def random_spd(rng, scale):
    A = rng.normal(size=(3, 3))
    return scale * (A @ A.T + 0.3 * np.eye(3))


def frame_with_z(b3):
    """A rotation with third column b3, first column in span(e1, b3) with a
    positive e1 component (Gram-Schmidt)."""
    c1 = E1 - (E1 @ b3) * b3
    c1 /= np.linalg.norm(c1)
    return np.column_stack([c1, np.cross(b3, c1), b3])


def rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b))) / max(1.0, float(np.max(np.abs(b))), float(np.max(np.abs(a))))


# ---------------------------------------------------------------------------
# random closed-loop problems on the design manifold
# ---------------------------------------------------------------------------
def random_params_gains(rng):
    m = rng.uniform(0.3, 2.0, size=3)
    J = np.array([random_spd(rng, 0.01) for _ in range(3)])
    l = rng.uniform(0.3, 2.0, size=3)
    # non-collinear attachment points in z = 0: jittered 120-degree spacing
    a0 = rng.uniform(0, 2 * np.pi)
    xa = np.zeros((3, 3))
    for i in range(3):
        ang = a0 + 2 * np.pi * i / 3 + rng.uniform(-0.6, 0.6)
        rad = rng.uniform(0.1, 0.6)
        xa[i] = [rad * np.cos(ang), rad * np.sin(ang), 0.0]
    pr = ref.Params(m_p=rng.uniform(0.3, 2.0), m_b=rng.uniform(0.05, 0.6),
                    J_p=random_spd(rng, 0.02), g=rng.uniform(5.0, 12.0),
                    m=m, J=J, l=l, xa=xa)
    k = np.concatenate([rng.uniform(0.5, 8.0, size=10),
                        [rng.uniform(0.05, 0.5), rng.uniform(-1.0, 2.0)]])
    return ref.pack_p(pr), k


def build_problem(seed):
    """(x, p, k, ctrl, theta) with q_i = mu_i/|mu_i| and R_i e3 = u_i/|u_i|.

    theta_i: the angle about b3 with R_i = frame_with_z(b3_i) Rz(theta_i).
    """
    rng = np.random.default_rng(1000 + seed)
    for _ in range(100):
        p, k = random_params_gains(rng)
        # 1. ball-plate part; quadrotor part arbitrary for now
        bp = ref.State(o_p=rng.normal(size=3), v_p=rng.normal(size=3),
                       R_p=random_rotation(rng), W_p=rng.normal(size=3),
                       r_b=rng.uniform(-0.4, 0.4, size=2), v_b=rng.normal(size=2),
                       quads=tuple(ref.Quad(q=E3, w=np.zeros(3), R=np.eye(3), W=np.zeros(3))
                                   for _ in range(3)))
        mu = ref.controller(ref.pack_x(bp), p, k)["mu"]
        nmu = np.linalg.norm(mu, axis=1)
        if nmu.min() < 0.05 * nmu.max():
            continue
        # 2. cables along mu_i, w_i perpendicular
        q = mu / nmu[:, None]
        w = np.array([np.cross(q[i], rng.normal(size=3)) for i in range(3)])
        quads = tuple(ref.Quad(q=q[i], w=w[i], R=np.eye(3), W=np.zeros(3)) for i in range(3))
        thrust = ref.controller(ref.pack_x(bp._replace(quads=quads)), p, k)["thrust"]
        b3 = thrust / np.linalg.norm(thrust, axis=1)[:, None]
        if np.min(np.linalg.norm(np.cross(b3, E1), axis=1)) < 0.2:
            continue
        # 3. quadrotor attitudes with R_i e3 = b3_i, arbitrary W_i
        theta = rng.uniform(-3.0, 3.0, size=3)
        quads = tuple(ref.Quad(q=q[i], w=w[i], R=frame_with_z(b3[i]) @ rot_z(theta[i]),
                               W=rng.normal(size=3)) for i in range(3))
        x = ref.pack_x(bp._replace(quads=quads))
        return x, p, k, ref.controller(x, p, k), theta
    raise RuntimeError("no admissible problem found")


def residuals(seed):
    """Relative residual of every closed-loop check at build_problem(seed)."""
    x, p, k, c, theta = build_problem(seed)
    st, pr = ref.unpack_x(x), ref.unpack_p(p)
    k1, k2, k3, k4, k5, k6, k7, k8, kR, kW, eps, z_d = k
    u = c["u"]
    xd = ref.unpack_x(ref.full_dynamics(x, u, p))
    T = ref.cable_tension(x, u, p)
    R = Rp = st.R_p
    ddo, dW, ddr = xd.v_p, xd.W_p, xd.v_b
    mu = c["mu"]
    res = {}
    # --- plate and ball closed loop ------------------------------------------
    res["ddo=U1"] = rel(ddo, c["U1"])
    res["dW=U2"] = rel(dW, c["U2"])
    eta = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    res["plate_attitude"] = rel(dW, -k2 * eta - k1 * st.W_p)
    res["height"] = rel(E3 @ Rp.T @ ddo, -k5 * st.v_p[2] - k6 * (st.o_p[2] - z_d))
    Er = E_MAT @ st.r_b
    res["ball"] = rel(ddr, -k4 * st.r_b - k3 * st.v_b + E_MAT.T @ np.cross(Er, dW))
    # --- tensions and allocation ------------------------------------------------
    res["tension"] = max(rel(T[i] * st.quads[i].q, mu[i]) for i in range(3))
    res["taut"] = 0.0 if np.all(T > 0) else 1.0
    res["F_sum"] = rel(mu.sum(0), c["F"])
    res["tau_sum"] = rel(sum(np.cross(pr.xa[i], Rp.T @ mu[i]) for i in range(3)), c["tau"])
    ddr_bp, ddo_bp, dW_bp = ref.ball_plate_accel(x[:22], mu, p)
    res["bp_accel"] = max(rel(ddo_bp, c["U1"]), rel(dW_bp, c["U2"]), rel(ddr_bp, ddr))
    # minimum norm: lambda = (R_p^T mu_i)_i is orthogonal to the null space of A
    A = np.block([[np.eye(3)] * 3, [skew(pr.xa[i]) for i in range(3)]])
    lam = np.concatenate([Rp.T @ mu[i] for i in range(3)])
    _, sv, Vt = np.linalg.svd(A)
    assert sv[-1] > 1e-6 * sv[0]  # full row rank
    res["min_norm"] = float(np.max(np.abs(Vt[6:] @ lam))) / max(1.0, np.max(np.abs(lam)))
    # --- cables ---------------------------------------------------------------
    res["dw"] = max(rel(xd.quads[i].w, -k8 * st.quads[i].w) for i in range(3))
    # (u_par || q, u_perp _|_ q, thrust = u_par + u_perp, f = |u_i|, f R_i e3 = u_i, the u layout and
    # e_W = W_i are not checked: reference.py builds them that way, so they could not fail; what they
    # are for is checked through the plant above, by "tension" and "dw")
    # --- quadrotors -------------------------------------------------------------
    res["e_R"] = max(rel(c["e_R"][i], np.sin(theta[i]) * E3) for i in range(3))
    res["dW_quad"] = max(
        rel(pr.J[i] @ xd.quads[i].W,
            -(kR / eps ** 2) * np.sin(theta[i]) * E3 - (kW / eps) * st.quads[i].W)
        for i in range(3))
    return res


# ---------------------------------------------------------------------------
# closed-loop tests at 60 random states
# ---------------------------------------------------------------------------
CHECKS = ["ddo=U1", "dW=U2", "plate_attitude", "height", "ball", "tension", "taut",
          "F_sum", "tau_sum", "bp_accel", "min_norm", "dw", "e_R", "dW_quad"]


@pytest.mark.parametrize("seed", SEEDS)
def test_closed_loop_on_design_manifold(seed):
    res = residuals(seed)
    assert set(res) == set(CHECKS)
    bad = {n: r for n, r in res.items() if not r < TOL}
    assert not bad, bad


@pytest.mark.parametrize("seed", SEEDS[:10])
def test_problem_construction(seed):
    """The built state is admissible and its pieces are what they claim."""
    x, p, k, c, theta = build_problem(seed)
    st = ref.unpack_x(x)
    for R in [st.R_p] + [qd.R for qd in st.quads]:
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1)
    for i, qd in enumerate(st.quads):
        assert np.isclose(qd.q @ qd.q, 1) and abs(qd.w @ qd.q) < 1e-12
        assert np.linalg.norm(qd.w) > 1e-3  # the dw check is not vacuous
        assert np.allclose(qd.q, c["mu"][i] / np.linalg.norm(c["mu"][i]))
        assert np.allclose(qd.R @ E3, c["thrust"][i] / np.linalg.norm(c["thrust"][i]))
    # mu depends only on the ball-plate state, the thrust not on R_i, W_i
    rng = np.random.default_rng(seed)
    quads2 = tuple(qd._replace(R=random_rotation(rng), W=rng.normal(size=3)) for qd in st.quads)
    c2 = ref.controller(ref.pack_x(st._replace(quads=quads2)), p, k)
    assert np.allclose(c2["thrust"], c["thrust"], atol=1e-12, rtol=0)
    quads3 = tuple(ref.Quad(q=E3, w=np.zeros(3), R=np.eye(3), W=np.zeros(3)) for _ in range(3))
    c3 = ref.controller(ref.pack_x(st._replace(quads=quads3)), p, k)
    for n in ("U1", "U2", "F", "tau", "mu"):
        assert np.array_equal(c3[n], c[n])


def test_output_shapes_and_feedforward_flag():
    x, p, k, c, _ = build_problem(0)
    shapes = {"U1": (3,), "U2": (3,), "F": (3,), "tau": (3,), "mu": (3, 3),
              "u_par": (3, 3), "u_perp": (3, 3), "thrust": (3, 3), "f": (3,),
              "M": (3, 3), "u": (12,), "e_R": (3, 3), "e_W": (3, 3)}
    for n, s in shapes.items():
        assert np.shape(c[n]) == s, n
    with pytest.raises(NotImplementedError):
        ref.controller(x, p, k, feedforward=True)


# ---------------------------------------------------------------------------
# eta and e_R are the gradients of their attitude error functions
# ---------------------------------------------------------------------------
def fd_gradient(Psi, R, h=1e-6):
    """d/dt Psi(R exp(t hat(e_j))) at t = 0, j = 0, 1, 2 (central differences)."""
    return np.array([(Psi(R @ expm_so3(h * e)) - Psi(R @ expm_so3(-h * e))) / (2 * h)
                     for e in np.eye(3)])


@pytest.mark.parametrize("seed", SEEDS[:10])
def test_eta_is_gradient_of_plate_error(seed):
    x, p, k, _, _ = build_problem(seed)
    st = ref.unpack_x(x)
    rng = np.random.default_rng(500 + seed)
    for R in (st.R_p, random_rotation(rng)):
        _, _, eta = ref.pfl_inputs(ref.pack_x(st._replace(R_p=R))[:22], p, k)
        grad = fd_gradient(lambda Q: 0.5 * np.trace(np.eye(3) - Q), R)
        assert np.allclose(eta, grad, atol=1e-8)


@pytest.mark.parametrize("seed", SEEDS[:10])
def test_e_R_is_gradient_and_R_d_is_the_paper_frame(seed):
    """At arbitrary quadrotor attitudes (not aligned with the thrust)."""
    x, p, k, _, _ = build_problem(seed)
    st = ref.unpack_x(x)
    rng = np.random.default_rng(700 + seed)
    quads = tuple(qd._replace(R=random_rotation(rng)) for qd in st.quads)
    c = ref.controller(ref.pack_x(st._replace(quads=quads)), p, k)
    for i in range(3):
        b3 = c["thrust"][i] / np.linalg.norm(c["thrust"][i])
        Rd = frame_with_z(b3)
        assert np.allclose(c["R_d"][i], Rd, atol=1e-12)
        grad = fd_gradient(lambda Q, Rd=Rd: 0.5 * np.trace(np.eye(3) - Rd.T @ Q), quads[i].R)
        assert np.allclose(c["e_R"][i], grad, atol=1e-8)


def test_hover_equilibrium():
    """Flat plate at z_d, at rest, ball at the centre, vertical cables: the
    controller holds everything still (zero accelerations)."""
    _, k = random_params_gains(np.random.default_rng(3))
    p, _ = random_params_gains(np.random.default_rng(4))
    pr = ref.unpack_p(p)
    quads = tuple(ref.Quad(q=E3, w=np.zeros(3), R=np.eye(3), W=np.zeros(3)) for _ in range(3))
    st = ref.State(o_p=np.array([0.3, -0.2, k[11]]), v_p=np.zeros(3), R_p=np.eye(3),
                   W_p=np.zeros(3), r_b=np.zeros(2), v_b=np.zeros(2), quads=quads)
    x = ref.pack_x(st)
    c = ref.controller(x, p, k)
    xd = ref.full_dynamics(x, c["u"], p)
    assert np.allclose(xd, 0, atol=1e-10)
    assert np.allclose(c["F"], (pr.m_p + pr.m_b) * pr.g * E3)
    assert np.allclose(c["mu"][:, :2], 0, atol=1e-12) and np.all(c["mu"][:, 2] > 0)
    assert np.allclose(c["f"], c["mu"][:, 2] + pr.m * pr.g)


# ---------------------------------------------------------------------------
# the checks catch broken controllers
# ---------------------------------------------------------------------------
def _with_gains(fn, idx, factor):
    def wrapped(x_bp, p, k):
        k = np.array(k, dtype=float)
        k[idx] *= factor
        return fn(x_bp, p, k)
    return wrapped


def _mut_no_schur(orig):
    def wrapped(x_bp, p, U1, U2):
        _, _, M22, _, N2 = ref.ball_plate_blocks(x_bp, p)
        Ft = N2 + M22 @ np.concatenate([U1, U2])
        return Ft[:3], Ft[3:]
    return wrapped


def _mut_alloc_Rp(orig):  # uses R_p F instead of R_p^T F
    return lambda R_p, xa, F, tau: orig(R_p, xa, R_p @ R_p @ F, tau)


def _mut_alloc_hat_sign(orig):  # hat(x_i) with the wrong sign
    return lambda R_p, xa, F, tau: orig(R_p, -xa, F, tau)


def _mut_alloc_swap(orig):  # attachment points of quadrotors 0, 1 swapped
    return lambda R_p, xa, F, tau: orig(R_p, xa[[1, 0, 2]], F, tau)


def _mut_par_centripetal(orig):  # centripetal term with the wrong sign
    def wrapped(q, w, mu_i, a_i, m_i, l_i):
        return orig(q, w, mu_i, a_i, m_i, l_i) + 2 * m_i * l_i * (w @ w) * q
    return wrapped


def _mut_par_no_mass(orig):  # forgets m_i q q^T a_i
    def wrapped(q, w, mu_i, a_i, m_i, l_i):
        return orig(q, w, mu_i, a_i, m_i, l_i) - m_i * np.outer(q, q) @ a_i
    return wrapped


def _mut_perp_sign(orig):
    return lambda q, w, mu_i, a_i, m_i, l_i, k7, k8: orig(q, w, mu_i, a_i, m_i, l_i, -k7, -k8)


def _mut_perp_no_a(orig):  # forgets -m hat(q)^2 a
    def wrapped(q, w, mu_i, a_i, m_i, l_i, k7, k8):
        return orig(q, w, mu_i, a_i, m_i, l_i, k7, k8) + m_i * skew(q) @ skew(q) @ a_i
    return wrapped


def _mut_Rd_rotated(orig):  # [c2, -c1, b3]: still in SO(3), wrong heading
    def wrapped(b3, b1=E1):
        Rd = orig(b3, b1)
        return np.column_stack([Rd[:, 1], -Rd[:, 0], Rd[:, 2]])
    return wrapped


def _mut_moment_sign(orig):
    return lambda u_i, R_i, W_i, J_i, kR, kW, eps: orig(u_i, R_i, W_i, J_i, -kR, kW, eps)


def _mut_gyro(orig):  # forgets W x J W
    def wrapped(u_i, R_i, W_i, J_i, kR, kW, eps):
        f, M, eR, eW, Rd = orig(u_i, R_i, W_i, J_i, kR, kW, eps)
        return f, M - np.cross(W_i, J_i @ W_i), eR, eW, Rd
    return wrapped


MUTANTS = {
    # name: (function in reference, mutant factory, checks expected to fail)
    "U1 height sign": ("pfl_inputs", lambda f: _with_gains(f, [4, 5], -1.0), ["height"]),
    "U1 ball sign": ("pfl_inputs", lambda f: _with_gains(f, [2, 3], -1.0), ["ball"]),
    "U2 sign": ("pfl_inputs", lambda f: _with_gains(f, [0, 1], -1.0), ["plate_attitude"]),
    "PFL without Schur complement": ("pfl_wrench", _mut_no_schur, ["ddo=U1", "bp_accel"]),
    "allocation R_p F": ("allocate_tensions", _mut_alloc_Rp, ["F_sum", "ddo=U1"]),
    "allocation hat sign": ("allocate_tensions", _mut_alloc_hat_sign, ["tau_sum", "dW=U2"]),
    "allocation swapped x_i": ("allocate_tensions", _mut_alloc_swap, ["tau_sum"]),
    "u_par centripetal sign": ("parallel_thrust", _mut_par_centripetal, ["tension"]),
    "u_par without m q q^T a": ("parallel_thrust", _mut_par_no_mass, ["tension"]),
    "u_perp gain sign": ("perpendicular_thrust", _mut_perp_sign, ["dw"]),
    "u_perp without -m hat(q)^2 a": ("perpendicular_thrust", _mut_perp_no_a, ["dw"]),
    "R_d heading": ("desired_attitude", _mut_Rd_rotated, ["e_R", "dW_quad"]),
    "moment sign": ("quad_attitude_control", _mut_moment_sign, ["dW_quad"]),
    "moment without W x J W": ("quad_attitude_control", _mut_gyro, ["dW_quad"]),
}


@pytest.mark.parametrize("name", list(MUTANTS))
def test_checks_detect_broken_controller(name, monkeypatch):
    attr, factory, expected = MUTANTS[name]
    monkeypatch.setattr(ref, attr, factory(getattr(ref, attr)))
    for seed in MUT_SEEDS:
        res = residuals(seed)
        for n in expected:
            assert res[n] > MUT_TOL, (name, seed, n, res[n])


def test_mutants_are_undone():
    """The monkeypatched mutants do not leak: the real controller still passes."""
    res = residuals(0)
    assert max(res.values()) < TOL
