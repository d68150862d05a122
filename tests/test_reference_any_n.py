"""Property (of the independent reference): tests/reference.py for N > 3 quadrotors, and its internal tension.

tests/reference.py infers N from the sizes (len(x) = 22 + 18N, len(p) = 12 + 14N,
len(u) = 4N). For N = 4 and N = 6 with heterogeneous quadrotors (different
masses, inertias, cable lengths; attachment points partly off the plate plane)
this file checks, against Newton-Euler statements written here:

* layout and size inference;
* kinematics and tangency to the constraints;
* Newton's law for every quadrotor, the ball and the plate, total momentum,
  and full model vs ball-plate subsystem (as test_reference_selfcheck.py does for N = 3);
* energy balance dE/dt = sum_i (u_i . dot o_i + M_i . Omega_i), pointwise and
  integrated along a short RK4 trajectory of the reference dynamics;
* the minimum-norm allocation: it reproduces the commanded F and tau and
  equals the SVD pseudo-inverse solution built here;
* the internal-tension gain k_int (13th gain): lambda = A^+ b + k_int N_A d
  leaves the net force and torque unchanged (1e-12) while changing the tensions,
  and on the design manifold the plant still follows the plate/ball closed loop;
* k of length 13 with k_int = 0 gives exactly the length-12 results (N = 3 too).
NumPy only.
"""
from __future__ import annotations

import numpy as np
import pytest
import reference as ref
from helpers import (  # the N-generic helpers of the reference's self-checks
    accelerations,
    assert_momentum_balance,
    random_rotation,
    random_spd,
    random_unit,
    scale_of,
    supplied_power,
)

E1 = np.array([1.0, 0.0, 0.0])
E3 = np.array([0.0, 0.0, 1.0])
E_MAT = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
NS = [4, 6]
SEEDS = list(range(4))
CASES = [(n, s) for n in NS for s in SEEDS]


# ---------------------------------------------------------------------------
# independent helpers and random heterogeneous problems
# ---------------------------------------------------------------------------
def rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b))) / max(1.0, float(np.max(np.abs(b))), float(np.max(np.abs(a))))


def random_params(rng, n):
    """Heterogeneous quadrotors; attachment points around the plate (jittered spacing),
    every other one off the plate plane (z != 0)."""
    m = rng.uniform(0.3, 2.0, size=n)
    J = np.array([random_spd(rng, 0.01) for _ in range(n)])
    l = rng.uniform(0.3, 2.0, size=n)
    a0 = rng.uniform(0, 2 * np.pi)
    xa = np.zeros((n, 3))
    for i in range(n):
        ang = a0 + 2 * np.pi * i / n + rng.uniform(-0.4, 0.4) * (2 * np.pi / n) / 2
        rad = rng.uniform(0.1, 0.6)
        z = rng.choice([-1.0, 1.0]) * rng.uniform(0.02, 0.15) if i % 2 == 0 else 0.0
        xa[i] = [rad * np.cos(ang), rad * np.sin(ang), z]
    return ref.Params(m_p=rng.uniform(0.3, 2.0), m_b=rng.uniform(0.05, 0.6),
                      J_p=random_spd(rng, 0.02), g=rng.uniform(5.0, 12.0),
                      m=m, J=J, l=l, xa=xa)


def random_problem(n, seed):
    """Random (x, u, p) for N = n: R in SO(3), |q_i| = 1, w_i . q_i = 0."""
    rng = np.random.default_rng(10_000 * n + seed)
    pr = random_params(rng, n)
    quads = []
    for _ in range(n):
        q = random_unit(rng)
        quads.append(ref.Quad(q=q, w=np.cross(q, rng.normal(size=3)),
                              R=random_rotation(rng), W=rng.normal(size=3)))
    st = ref.State(o_p=rng.normal(size=3), v_p=rng.normal(size=3),
                   R_p=random_rotation(rng), W_p=rng.normal(size=3),
                   r_b=rng.uniform(-0.4, 0.4, size=2), v_b=rng.normal(size=2),
                   quads=tuple(quads))
    f = rng.uniform(1.0, 20.0, size=n)
    M = 0.2 * rng.normal(size=(n, 3))
    return ref.pack_x(st), ref.pack_u(f, M), ref.pack_p(pr)


def random_gains(rng, k_int=None):
    k = np.concatenate([rng.uniform(0.5, 8.0, size=10),
                        [rng.uniform(0.05, 0.5), rng.uniform(-1.0, 2.0)]])
    return k if k_int is None else np.r_[k, k_int]


def alloc_matrix(xa):
    """A (6 x 3N) built here: [sum lambda_i; sum x_i x lambda_i] = A lambda."""
    return np.vstack([np.hstack([np.eye(3)] * len(xa)), np.hstack([ref.hat(x) for x in xa])])


def svd_min_norm(A, b):
    """Minimum-norm solution of A lambda = b from a thin SVD (A full row rank)."""
    U, s, Vt = np.linalg.svd(A, full_matrices=False)
    assert s[-1] > 1e-6 * s[0]
    return Vt.T @ ((U.T @ b) / s)


def direction_here(xa):
    """d (3N) per the definition: (x_i - c) with z = 0, normalized, c = mean x_i."""
    c = xa.mean(axis=0)
    d = []
    for x in xa:
        v = np.array([x[0] - c[0], x[1] - c[1], 0.0])
        d.append(v / np.linalg.norm(v))
    return np.concatenate(d)


# ---------------------------------------------------------------------------
# problems are what they claim; layout and size inference
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("n", NS)
def test_problems_are_heterogeneous_and_off_plane(n):
    x, u, p = random_problem(n, 0)
    pr = ref.unpack_p(p)
    assert len(np.unique(pr.m)) == n and len(np.unique(pr.l)) == n
    assert len({tuple(J.reshape(-1)) for J in pr.J}) == n
    assert np.sum(np.abs(pr.xa[:, 2]) > 0.01) >= n // 2 and np.any(pr.xa[:, 2] == 0)
    assert np.linalg.matrix_rank(alloc_matrix(pr.xa)) == 6


@pytest.mark.parametrize("n", NS + [3])
def test_sizes_layout_and_roundtrip(n):
    x, u, p = random_problem(n, 1)
    assert x.shape == (22 + 18 * n,) and u.shape == (4 * n,) and p.shape == (12 + 14 * n,)
    assert ref.n_quads_from_x(x) == ref.n_quads_from_p(p) == ref.n_quads_from_u(u) == n
    assert (ref.state_size(n), ref.input_size(n), ref.param_size(n)) == (len(x), len(u), len(p))
    assert np.array_equal(ref.pack_x(ref.unpack_x(x)), x)
    assert np.array_equal(ref.pack_u(*ref.unpack_u(u)), u)
    assert np.array_equal(ref.pack_p(ref.unpack_p(p)), p)
    st, pr = ref.unpack_x(x), ref.unpack_p(p)
    j = n - 1  # last quadrotor block, offsets from interface.md
    assert np.array_equal(st.quads[j].q, x[22 + 18 * j:25 + 18 * j])
    assert np.array_equal(st.quads[j].R.reshape(-1), x[28 + 18 * j:37 + 18 * j])
    assert np.array_equal(st.quads[j].W, x[37 + 18 * j:40 + 18 * j])
    assert pr.m[j] == p[12 + 14 * j] and pr.l[j] == p[12 + 14 * j + 10]
    assert np.array_equal(pr.J[j].reshape(-1), p[13 + 14 * j:22 + 14 * j])
    assert np.array_equal(pr.xa[j], p[12 + 14 * j + 11:12 + 14 * j + 14])
    assert np.array_equal(ref.unpack_u(u)[1][j], u[4 * j + 1:4 * j + 4])
    assert ref.full_dynamics(x, u, p).shape == x.shape
    assert ref.cable_tension(x, u, p).shape == (n,)


def test_sizes_are_checked():
    x, u, p = random_problem(4, 0)
    for bad in (x[:-1], np.zeros(22 + 18 * 2)):
        with pytest.raises(ValueError):
            ref.unpack_x(bad)
    with pytest.raises(ValueError):
        ref.unpack_p(p[:-1])
    _, _, p6 = random_problem(6, 0)
    with pytest.raises(AssertionError):
        ref.full_dynamics(x, u, p6)


# ---------------------------------------------------------------------------
# plant: kinematics, Newton-Euler, momentum
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("n,seed", CASES)
def test_kinematics_and_constraints(n, seed):
    x, u, p = random_problem(n, seed)
    st = ref.unpack_x(x)
    xd = ref.unpack_x(ref.full_dynamics(x, u, p))
    assert np.allclose(xd.o_p, st.v_p) and np.allclose(xd.r_b, st.v_b)
    assert np.allclose(xd.R_p, st.R_p @ ref.hat(st.W_p))
    for qs, qd in zip(st.quads, xd.quads):
        assert np.allclose(qd.R, qs.R @ ref.hat(qs.W))
        assert np.allclose(qd.q, np.cross(qs.w, qs.q))
        assert abs(qs.q @ qd.q) < 1e-12
        assert abs(qd.w @ qs.q + qs.w @ qd.q) < 1e-10


@pytest.mark.parametrize("n,seed", CASES)
def test_full_matches_ball_plate(n, seed):
    x, u, p = random_problem(n, seed)
    st = ref.unpack_x(x)
    xd = ref.unpack_x(ref.full_dynamics(x, u, p))
    T = ref.cable_tension(x, u, p)
    mu = np.array([T[i] * st.quads[i].q for i in range(n)])
    ddr, ddo, dW = ref.ball_plate_accel(x[:22], mu, p)
    s = scale_of(ddr, ddo, dW)
    assert np.allclose(ddr, xd.v_b, atol=1e-10 * s, rtol=0)
    assert np.allclose(ddo, xd.v_p, atol=1e-10 * s, rtol=0)
    assert np.allclose(dW, xd.W_p, atol=1e-10 * s, rtol=0)


@pytest.mark.parametrize("n,seed", CASES)
def test_newton_euler(n, seed):
    """Every quadrotor (all three components), the ball (no in-plane force), the plate."""
    x, u, p = random_problem(n, seed)
    st, pr, xd, a_b, a_q = accelerations(x, u, p)
    T = ref.cable_tension(x, u, p)
    uvec = np.array([ref.unpack_u(u)[0][i] * st.quads[i].R @ E3 for i in range(n)])
    assert np.array_equal(uvec, ref.thrust_vectors(x, u))
    for i in range(n):
        lhs = pr.m[i] * a_q[i]
        rhs = uvec[i] - pr.m[i] * pr.g * E3 - T[i] * st.quads[i].q
        assert np.allclose(lhs, rhs, atol=1e-10 * scale_of(lhs, rhs, uvec), rtol=0), i
    R, W, dW = st.R_p, st.W_p, xd.W_p
    fb = pr.m_b * (a_b + pr.g * E3)
    s = scale_of(fb, T, a_q)
    assert np.allclose(E_MAT.T @ R.T @ fb, 0, atol=1e-10 * s)
    mu = np.array([T[i] * st.quads[i].q for i in range(n)])
    assert np.allclose(pr.m_p * (xd.v_p + pr.g * E3), mu.sum(0) - fb, atol=1e-10 * s, rtol=0)
    Er = E_MAT @ st.r_b
    lhs = pr.J_p @ dW + np.cross(W, pr.J_p @ W)
    rhs = sum(np.cross(pr.xa[i], R.T @ mu[i]) for i in range(n)) - np.cross(Er, R.T @ fb)
    assert np.allclose(lhs, rhs, atol=1e-10 * s, rtol=0)


@pytest.mark.parametrize("n,seed", CASES)
def test_momentum_balance(n, seed):
    assert_momentum_balance(*random_problem(n, seed))


def energy_here(x, p) -> float:
    """T + U of the whole system, written here from positions and velocities."""
    st, pr = ref.unpack_x(x), ref.unpack_p(p)
    R, W = st.R_p, st.W_p
    Er = E_MAT @ st.r_b
    vb = st.v_p + R @ np.cross(W, Er) + R @ E_MAT @ st.v_b
    E = 0.5 * pr.m_p * st.v_p @ st.v_p + 0.5 * W @ pr.J_p @ W + 0.5 * pr.m_b * vb @ vb
    E += pr.g * (pr.m_p * st.o_p[2] + pr.m_b * (st.o_p + R @ Er)[2])
    for i, qs in enumerate(st.quads):
        vi = st.v_p + R @ np.cross(W, pr.xa[i]) + pr.l[i] * np.cross(qs.w, qs.q)
        oi = st.o_p + R @ pr.xa[i] + pr.l[i] * qs.q
        E += 0.5 * pr.m[i] * vi @ vi + 0.5 * qs.W @ pr.J[i] @ qs.W + pr.m[i] * pr.g * oi[2]
    return float(E)


@pytest.mark.parametrize("n,seed", CASES)
def test_energy_matches_and_balances(n, seed):
    x, u, p = random_problem(n, seed)
    assert np.isclose(sum(ref.energy(x, p)), energy_here(x, p), rtol=1e-13, atol=1e-13)
    # analytic: dE/dt from the inertial accelerations equals the input power
    st, pr, xd, a_b, a_q = accelerations(x, u, p)
    R = st.R_p
    v_b = st.v_p + R @ ref.hat(st.W_p) @ E_MAT @ st.r_b + R @ E_MAT @ st.v_b
    dE = pr.m_p * st.v_p @ xd.v_p + st.W_p @ pr.J_p @ xd.W_p + pr.m_b * v_b @ a_b
    dE += pr.m_p * pr.g * st.v_p[2] + pr.m_b * pr.g * v_b[2]
    for i in range(n):
        qs, qd = st.quads[i], xd.quads[i]
        vi = st.v_p + R @ ref.hat(st.W_p) @ pr.xa[i] + pr.l[i] * np.cross(qs.w, qs.q)
        dE += pr.m[i] * vi @ a_q[i] + qs.W @ pr.J[i] @ qd.W + pr.m[i] * pr.g * vi[2]
    P = supplied_power(x, u, p)
    assert abs(dE - P) < 1e-9 * max(1.0, abs(P))
    # finite difference along the flow
    xdv = ref.full_dynamics(x, u, p)
    h = 1e-5 / max(1.0, np.linalg.norm(xdv))
    dE_fd = (sum(ref.energy(x + h * xdv, p)) - sum(ref.energy(x - h * xdv, p))) / (2 * h)
    assert abs(dE_fd - P) < 1e-6 * max(1.0, abs(P), abs(sum(ref.energy(x, p))))


@pytest.mark.parametrize("n,seed", [(n, s) for n in NS for s in SEEDS[:2]])
def test_energy_balance_along_trajectory(n, seed):
    """E(t) - E(0) = int_0^t P dt along 0.05 s of RK4 of reference.full_dynamics (constant u)."""
    x, u, p = random_problem(n, seed)
    x = x.copy()
    x[3:6] *= 0.3  # moderate speeds keep the RK4 error far below the tolerance
    E0 = sum(ref.energy(x, p))

    def rates(z):
        return np.r_[ref.full_dynamics(z[:-1], u, p), supplied_power(z[:-1], u, p)]

    z = np.r_[x, 0.0]
    dt = 1e-3
    for _ in range(50):
        a = rates(z)
        b = rates(z + dt / 2 * a)
        c = rates(z + dt / 2 * b)
        d = rates(z + dt * c)
        z = z + dt / 6 * (a + 2 * b + 2 * c + d)
    E1v = sum(ref.energy(z[:-1], p))
    work = z[-1]
    assert abs(work) > 1e-3  # the check is not vacuous
    assert abs(E1v - E0 - work) <= 1e-8 * max(1.0, abs(E0), abs(work)), (E1v - E0, work)


# ---------------------------------------------------------------------------
# minimum-norm allocation
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("n,seed", CASES)
def test_min_norm_allocation(n, seed):
    _, _, p = random_problem(n, seed)
    pr = ref.unpack_p(p)
    rng = np.random.default_rng(77 + seed)
    R = random_rotation(rng)
    F, tau = 10 * rng.normal(size=3), rng.normal(size=3)
    A = alloc_matrix(pr.xa)
    assert np.array_equal(ref.allocation_matrix(pr.xa), A)
    mu = ref.allocate_tensions(R, pr.xa, F, tau)
    assert mu.shape == (n, 3)
    s = scale_of(mu, F, tau)
    assert np.allclose(mu.sum(0), F, atol=1e-12 * s, rtol=0)
    assert np.allclose(sum(np.cross(pr.xa[i], R.T @ mu[i]) for i in range(n)), tau,
                       atol=1e-12 * s, rtol=0)
    b = np.r_[R.T @ F, tau]
    lam = np.concatenate([R.T @ m for m in mu])
    lam_svd = svd_min_norm(A, b)
    assert np.allclose(lam, lam_svd, atol=1e-12 * s, rtol=0)
    assert np.allclose(lam, np.linalg.lstsq(A, b, rcond=None)[0], atol=1e-12 * s, rtol=0)
    # minimum norm: orthogonal to the null space, shorter than any other solution
    _, _, Vt = np.linalg.svd(A)
    assert np.max(np.abs(Vt[6:] @ lam)) < 1e-12 * s
    other = lam + Vt[6:].T @ rng.normal(size=3 * n - 6)
    assert np.allclose(A @ other, b) and np.linalg.norm(other) > np.linalg.norm(lam)


@pytest.mark.parametrize("n,seed", CASES)
def test_controller_allocation(n, seed):
    """Inside the controller: mu reproduces F and tau and is the SVD min-norm solution."""
    x, _, p = random_problem(n, seed)
    k = random_gains(np.random.default_rng(seed))
    c = ref.controller(x, p, k)
    st, pr = ref.unpack_x(x), ref.unpack_p(p)
    R, mu = st.R_p, c["mu"]
    for key, shape in {"mu": (n, 3), "thrust": (n, 3), "f": (n,), "M": (n, 3), "u": (4 * n,),
                       "R_d": (n, 3, 3), "mu_int": (n, 3)}.items():
        assert np.shape(c[key]) == shape, key
    s = scale_of(mu, c["F"], c["tau"])
    assert np.allclose(mu.sum(0), c["F"], atol=1e-12 * s, rtol=0)
    assert np.allclose(sum(np.cross(pr.xa[i], R.T @ mu[i]) for i in range(n)), c["tau"],
                       atol=1e-12 * s, rtol=0)
    lam_svd = svd_min_norm(alloc_matrix(pr.xa), np.r_[R.T @ c["F"], c["tau"]])
    assert np.allclose(np.concatenate([R.T @ m for m in mu]), lam_svd, atol=1e-12 * s, rtol=0)
    assert np.array_equal(c["mu_int"], np.zeros((n, 3)))
    assert np.array_equal(c["u"], ref.pack_u(c["f"], c["M"]))


# ---------------------------------------------------------------------------
# internal tension (k_int, 13th gain)
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("n", NS + [3])
def test_internal_direction_and_projector(n):
    _, _, p = random_problem(n, 2)
    pr = ref.unpack_p(p)
    d = ref.internal_tension_direction(p)
    assert np.allclose(d, direction_here(pr.xa), atol=1e-15)
    assert np.array_equal(ref.internal_tension_direction(pr.xa), d)
    assert np.allclose(d.reshape(n, 3)[:, 2], 0) and np.allclose(np.linalg.norm(d.reshape(n, 3), axis=1), 1)
    A = alloc_matrix(pr.xa)
    NA = ref.null_space_projector(pr.xa)
    assert NA.shape == (3 * n, 3 * n)
    assert np.allclose(NA, np.eye(3 * n) - np.linalg.pinv(A) @ A, atol=1e-12)
    assert np.allclose(NA, NA.T, atol=1e-14) and np.allclose(NA @ NA, NA, atol=1e-12)
    assert np.allclose(A @ NA, 0, atol=1e-12)
    assert round(np.trace(NA)) == 3 * n - 6
    assert np.linalg.norm(NA @ d) > 0.1  # the direction is not removed by the projection


@pytest.mark.parametrize("n,seed", [(n, s) for n in NS + [3] for s in SEEDS])
def test_internal_tension_keeps_wrench_and_changes_tensions(n, seed):
    x, _, p = random_problem(n, seed)
    rng = np.random.default_rng(300 + seed)
    k = random_gains(rng)
    k_int = rng.uniform(0.5, 5.0)
    c0 = ref.controller(x, p, k)
    c = ref.controller(x, p, np.r_[k, k_int])
    st, pr = ref.unpack_x(x), ref.unpack_p(p)
    R, mu = st.R_p, c["mu"]
    for key in ("U1", "U2", "F", "tau", "mu_min_norm"):
        assert np.array_equal(c[key], c0[key]), key
    assert np.array_equal(c0["mu"], c0["mu_min_norm"])
    assert np.array_equal(mu, c["mu_min_norm"] + c["mu_int"])
    s = scale_of(mu, c["F"], c["tau"])
    assert np.allclose(mu.sum(0), c["F"], atol=1e-12 * s, rtol=0)
    assert np.allclose(sum(np.cross(pr.xa[i], R.T @ mu[i]) for i in range(n)), c["tau"],
                       atol=1e-12 * s, rtol=0)
    assert np.allclose(mu.sum(0), c0["mu"].sum(0), atol=1e-12 * s, rtol=0)
    # the tensions change, by R_p (k_int (I - A^+ A) d)_i computed here
    A = alloc_matrix(pr.xa)
    lam_int = k_int * (np.eye(3 * n) - np.linalg.pinv(A) @ A) @ direction_here(pr.xa)
    want = np.array([R @ lam_int[3 * i:3 * i + 3] for i in range(n)])
    assert np.allclose(c["mu_int"], want, atol=1e-12 * s, rtol=0)
    assert np.linalg.norm(c["mu_int"]) > 0.1 * k_int
    assert np.max(np.abs(mu - c0["mu"])) > 0.05 * k_int
    assert not np.allclose(np.linalg.norm(mu, axis=1), np.linalg.norm(c0["mu"], axis=1))
    # in the plate frame the change is in the null space of A, linear in k_int
    lam_d = np.concatenate([R.T @ (m - m0) for m, m0 in zip(mu, c0["mu"])])
    assert np.allclose(A @ lam_d, 0, atol=1e-12 * s)
    c2 = ref.controller(x, p, np.r_[k, 2 * k_int])
    assert np.allclose(c2["mu_int"], 2 * c["mu_int"], atol=1e-12 * s, rtol=0)


def frame_with_z(b3):
    c1 = E1 - (E1 @ b3) * b3
    c1 /= np.linalg.norm(c1)
    return np.column_stack([c1, np.cross(b3, c1), b3])


@pytest.mark.parametrize("n,seed", [(n, s) for n in NS for s in SEEDS[:3]])
@pytest.mark.parametrize("with_int", [False, True])
def test_closed_loop_on_design_manifold(n, seed, with_int):
    """Cables along mu_i and thrusts along R_i e3: the plant gives T_i q_i = mu_i,
    ddot o_p = U1 and dot W_p = U2, with or without internal tension."""
    rng = np.random.default_rng(5000 + 10 * n + seed)
    for _ in range(200):
        pr = random_params(rng, n)
        p = ref.pack_p(pr)
        k = random_gains(rng, rng.uniform(0.5, 3.0) if with_int else None)
        idle = tuple(ref.Quad(q=E3, w=np.zeros(3), R=np.eye(3), W=np.zeros(3)) for _ in range(n))
        bp = ref.State(o_p=rng.normal(size=3), v_p=rng.normal(size=3), R_p=random_rotation(rng),
                       W_p=rng.normal(size=3), r_b=rng.uniform(-0.4, 0.4, size=2),
                       v_b=rng.normal(size=2), quads=idle)
        mu = ref.controller(ref.pack_x(bp), p, k)["mu"]
        nmu = np.linalg.norm(mu, axis=1)
        if nmu.min() < 0.05 * nmu.max():
            continue
        q = mu / nmu[:, None]
        w = np.array([np.cross(q[i], rng.normal(size=3)) for i in range(n)])
        quads = tuple(ref.Quad(q=q[i], w=w[i], R=np.eye(3), W=np.zeros(3)) for i in range(n))
        thrust = ref.controller(ref.pack_x(bp._replace(quads=quads)), p, k)["thrust"]
        b3 = thrust / np.linalg.norm(thrust, axis=1)[:, None]
        if np.min(np.linalg.norm(np.cross(b3, E1), axis=1)) < 0.2:
            continue
        quads = tuple(ref.Quad(q=q[i], w=w[i], R=frame_with_z(b3[i]), W=rng.normal(size=3))
                      for i in range(n))
        break
    else:
        raise RuntimeError("no admissible problem found")
    x = ref.pack_x(bp._replace(quads=quads))
    c = ref.controller(x, p, k)
    assert np.array_equal(c["mu"], mu)
    xd = ref.unpack_x(ref.full_dynamics(x, c["u"], p))
    T = ref.cable_tension(x, c["u"], p)
    assert rel(xd.v_p, c["U1"]) < 1e-9 and rel(xd.W_p, c["U2"]) < 1e-9
    assert max(rel(T[i] * q[i], mu[i]) for i in range(n)) < 1e-9 and np.all(T > 0)
    k8 = k[7]
    assert max(rel(xd.quads[i].w, -k8 * w[i]) for i in range(n)) < 1e-9
    if with_int:
        assert np.linalg.norm(c["mu_int"]) > 1e-3


# ---------------------------------------------------------------------------
# k_int = 0 is the paper, bit for bit
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("n", [3] + NS)
def test_k13_with_zero_k_int_equals_k12(n):
    for seed in SEEDS:
        x, _, p = random_problem(n, seed)
        k = random_gains(np.random.default_rng(900 + seed))
        c12 = ref.controller(x, p, k)
        c13 = ref.controller(x, p, np.r_[k, 0.0])
        assert set(c12) == set(c13)
        for key in c12:
            assert np.array_equal(c12[key], c13[key]), key
        assert ref.unpack_k(k)["k_int"] == 0.0 and ref.unpack_k(np.r_[k, 0.0])["k_int"] == 0.0
        assert ref.pfl_inputs(x[:22], p, k)[0].tolist() == ref.pfl_inputs(x[:22], p, np.r_[k, 0.0])[0].tolist()


def test_gains_length_is_checked():
    x, _, p = random_problem(3, 0)
    k = random_gains(np.random.default_rng(0))
    with pytest.raises(AssertionError):
        ref.controller(x, p, np.r_[k, 0.0, 0.0, 0.0])
    with pytest.raises(AssertionError):
        ref.controller(x, p, k[:11])
