"""Property (of the independent reference): wind, drag and slack cables in tests/reference.py.

The physics is restated here, in NumPy, from the contract alone (not from
tests/reference.py's helpers): p of 17 + 16 N entries appends wind (3),
drag_p (2) and drag_i (2 per quadrotor); a body with CoM velocity v feels
D = -(c1 + c2 |v - wind|)(v - wind) at its CoM; the ball has none. Checks:

* sizes, offsets and round trips of the long p; the old size still works;
* old-size p gives the same results as a long p with zero drag (any wind);
* the rigid model: total linear and angular momentum rates equal the
  external forces (gravity, thrusts, drag) and their torques (plus moments);
  Newton's law along q_i gives the tension; energy rate = thrust power +
  moment power + drag power; the plate subsystem with the plate's drag;
* the slack model in mixed modes: the same momentum and energy laws, the
  free quadrotors' Newton's law, tangency (dw . q = 0), and all taut
  (rho = l) equal to the rigid model;
* deliberately broken drag terms (monkeypatched) are caught by these checks.
"""
from __future__ import annotations

import numpy as np
import pytest
import reference as ref
import samples

E3 = np.array([0.0, 0.0, 1.0])
E_MAT = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
NS = [3, 4]
CASES = [(n, s) for n in NS for s in range(4)]
TOL = 1e-10


# ---------------------------------------------------------------------------
# problems and the contract's physics, restated here
# ---------------------------------------------------------------------------
def paper_p(p: np.ndarray, n: int) -> np.ndarray:
    """The paper's 12 + 14 N entries of p (whatever size samples.py returns)."""
    return np.asarray(p, dtype=float)[:12 + 14 * n]


def long_p(p0: np.ndarray, wind, c_p, c) -> np.ndarray:
    """Append wind (3), plate drag (2), quadrotor drags (N x 2) to a paper-size p."""
    return np.concatenate([p0, np.ravel(wind), np.ravel(c_p), np.ravel(c)])


def problem(n: int, seed: int, wind_scale: float = 1.0):
    """(x, u, p0, p): samples' random problem, p with random wind and drag."""
    x, u, p = samples.problem(seed, planar=seed % 2 == 0, n=n)
    p0 = paper_p(p, n)
    rng = np.random.default_rng(1000 + seed)
    p_long = long_p(p0, wind_scale * rng.normal(size=3), rng.uniform(0.1, 1.5, 2),
                    rng.uniform(0.1, 1.5, (n, 2)))
    return x, u, p0, p_long


def split_p(p: np.ndarray, n: int):
    """(m_p, m_b, J_p, g, m, J, l, xa, wind, c_p, c) straight from the contract's offsets."""
    m = np.array([p[12 + 14 * i] for i in range(n)])
    J = np.array([p[13 + 14 * i:22 + 14 * i].reshape(3, 3) for i in range(n)])
    l = np.array([p[22 + 14 * i] for i in range(n)])
    xa = np.array([p[23 + 14 * i:26 + 14 * i] for i in range(n)])
    s = 12 + 14 * n
    if len(p) == s:
        wind, c_p, c = np.zeros(3), np.zeros(2), np.zeros((n, 2))
    else:
        wind, c_p, c = p[s:s + 3], p[s + 3:s + 5], p[s + 5:s + 5 + 2 * n].reshape(n, 2)
    return p[0], p[1], p[2:11].reshape(3, 3), p[11], m, J, l, xa, wind, c_p, c


def drag(v, wind, c):
    vr = v - wind
    return -(c[0] + c[1] * np.linalg.norm(vr)) * vr


def slack_state(x: np.ndarray, p: np.ndarray, n: int, taut, seed: int) -> np.ndarray:
    """x_slack: rho = l, rho_dot = 0 for taut cables; shorter rho, random rho_dot for slack ones."""
    rng = np.random.default_rng(2000 + seed)
    l = split_p(p, n)[6]
    taut = np.asarray(taut, dtype=bool)
    rho = np.where(taut, l, l * rng.uniform(0.5, 0.95, n))
    rho_dot = np.where(taut, 0.0, rng.normal(size=n))
    return np.concatenate([x, rho, rho_dot])


def kinematics(xs: np.ndarray, xsd: np.ndarray, p: np.ndarray, n: int):
    """Positions, velocities, accelerations of plate, ball, quadrotors from x_slack and its
    time derivative (the contract's layout; rigid model: rho = l, rho_dot = 0)."""
    m_p, m_b, J_p, g, m, J, l, xa, wind, c_p, c = split_p(p, n)
    o_p, v_p, R, W = xs[0:3], xs[3:6], xs[6:15].reshape(3, 3), xs[15:18]
    r, dr = E_MAT @ xs[18:20], E_MAT @ xs[20:22]
    a_p, dW, ddr = xsd[3:6], xsd[15:18], E_MAT @ xsd[20:22]
    nx = 22 + 18 * n
    rho, rho_dot = xs[nx:nx + n], xs[nx + n:nx + 2 * n]
    rho_ddot = xsd[nx + n:nx + 2 * n]
    o_b = o_p + R @ r
    v_b = v_p + R @ (np.cross(W, r) + dr)
    a_b = a_p + R @ (np.cross(W, np.cross(W, r)) + np.cross(dW, r) + 2 * np.cross(W, dr) + ddr)
    o_q, v_q, a_q = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    for i in range(n):
        s = 22 + 18 * i
        q, w, dw = xs[s:s + 3], xs[s + 3:s + 6], xsd[s + 3:s + 6]
        wq = np.cross(w, q)
        o_q[i] = o_p + R @ xa[i] + rho[i] * q
        v_q[i] = v_p + R @ np.cross(W, xa[i]) + rho_dot[i] * q + rho[i] * wq
        # d^2/dt^2 (rho q) with dot q = w x q
        rel = rho_ddot[i] * q + 2 * rho_dot[i] * wq + rho[i] * (np.cross(dw, q) + np.cross(w, wq))
        a_q[i] = a_p + R @ (np.cross(W, np.cross(W, xa[i])) + np.cross(dW, xa[i])) + rel
    return dict(o_p=o_p, v_p=v_p, a_p=a_p, R=R, W=W, dW=dW, o_b=o_b, v_b=v_b, a_b=a_b,
                o_q=o_q, v_q=v_q, a_q=a_q)


def as_slack(x: np.ndarray, p: np.ndarray, n: int) -> np.ndarray:
    return np.concatenate([x, split_p(p, n)[6], np.zeros(n)])


def external(k: dict, u: np.ndarray, p: np.ndarray, n: int):
    """(thrusts (N,3), moments (N,3), D_p, D (N,3)) at the state of kinematics k."""
    m_p, m_b, J_p, g, m, J, l, xa, wind, c_p, c = split_p(p, n)
    return (np.array([u[4 * i] * k["Rq"][i] @ E3 for i in range(n)]),
            np.array([u[4 * i + 1:4 * i + 4] for i in range(n)]),
            drag(k["v_p"], wind, c_p),
            np.array([drag(k["v_q"][i], wind, c[i]) for i in range(n)]))


def full_kin(xs, xsd, p, n):
    k = kinematics(xs, xsd, p, n)
    k["Rq"] = [xs[28 + 18 * i:37 + 18 * i].reshape(3, 3) for i in range(n)]
    k["Wq"] = [xs[37 + 18 * i:40 + 18 * i] for i in range(n)]
    k["dWq"] = [xsd[37 + 18 * i:40 + 18 * i] for i in range(n)]
    return k


def scale_of(*arrs) -> float:
    return max(1.0, max(float(np.max(np.abs(a))) for a in arrs))


def momentum_residuals(xs, xsd, u, p, n) -> tuple[float, float]:
    """Relative residuals of dP/dt = F_ext and dH/dt = tau_ext (about the inertial origin)."""
    m_p, m_b, J_p, g, m, J, l, xa, wind, c_p, c = split_p(p, n)
    k = full_kin(xs, xsd, p, n)
    th, Mq, D_p, D = external(k, u, p, n)
    mtot = m_p + m_b + m.sum()
    dP = m_p * k["a_p"] + m_b * k["a_b"] + sum(m[i] * k["a_q"][i] for i in range(n))
    F = th.sum(0) + D_p + D.sum(0) - mtot * g * E3
    R, W, dW = k["R"], k["W"], k["dW"]
    dH = (m_p * np.cross(k["o_p"], k["a_p"]) + m_b * np.cross(k["o_b"], k["a_b"])
          + R @ (J_p @ dW + np.cross(W, J_p @ W)))
    tau = np.cross(k["o_p"], D_p - m_p * g * E3) + np.cross(k["o_b"], -m_b * g * E3)
    for i in range(n):
        Ri, Wi = k["Rq"][i], k["Wq"][i]
        dH = dH + m[i] * np.cross(k["o_q"][i], k["a_q"][i]) + Ri @ (J[i] @ k["dWq"][i] + np.cross(Wi, J[i] @ Wi))
        tau = tau + np.cross(k["o_q"][i], th[i] + D[i] - m[i] * g * E3) + Ri @ Mq[i]
    eP = float(np.max(np.abs(dP - F))) / scale_of(dP, F)
    eH = float(np.max(np.abs(dH - tau))) / (scale_of(dH, tau) * scale_of(k["o_p"], k["o_q"]))
    return eP, eH


def energy_here(xs, p, n) -> float:
    """T + U from the contract's kinematics (x_slack layout)."""
    m_p, m_b, J_p, g, m, J, l, xa, wind, c_p, c = split_p(p, n)
    k = kinematics(xs, np.zeros_like(xs), p, n)
    E = 0.5 * m_p * k["v_p"] @ k["v_p"] + 0.5 * k["W"] @ J_p @ k["W"] + 0.5 * m_b * k["v_b"] @ k["v_b"]
    E += g * (m_p * k["o_p"][2] + m_b * k["o_b"][2])
    for i in range(n):
        Wi = xs[37 + 18 * i:40 + 18 * i]
        E += 0.5 * m[i] * k["v_q"][i] @ k["v_q"][i] + 0.5 * Wi @ J[i] @ Wi + g * m[i] * k["o_q"][i][2]
    return float(E)


def power_here(xs, xsd, u, p, n) -> tuple[float, float]:
    """(thrust + moment power, drag power) at x_slack."""
    k = full_kin(xs, xsd, p, n)
    th, Mq, D_p, D = external(k, u, p, n)
    P_in = sum(th[i] @ k["v_q"][i] + Mq[i] @ k["Wq"][i] for i in range(n))
    P_d = D_p @ k["v_p"] + sum(D[i] @ k["v_q"][i] for i in range(n))
    return float(P_in), float(P_d)


def energy_residual(xs, xsd, u, p, n, energy_fn) -> float:
    h = 1e-6 / max(1.0, float(np.linalg.norm(xsd)))
    dE = (energy_fn(xs + h * xsd) - energy_fn(xs - h * xsd)) / (2 * h)
    P_in, P_d = power_here(xs, xsd, u, p, n)
    return abs(dE - P_in - P_d) / max(1.0, abs(P_in), abs(P_d), abs(energy_fn(xs)))


def mixed_modes(n: int):
    """A few taut/slack patterns (at least one of each), and the all-slack one."""
    return [np.r_[1, 0, np.ones(n - 2)], np.r_[0, 1, 0, np.ones(n - 3)],
            np.r_[np.zeros(n - 1), 1], np.zeros(n)]


# ---------------------------------------------------------------------------
# sizes and the parameter layout
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("n", NS + [6])
def test_long_p_layout(n):
    x, u, p0, p = problem(n, 0)
    assert len(p0) == ref.param_size(n) == 12 + 14 * n
    assert len(p) == ref.param_size(n, drag=True) == 17 + 16 * n
    assert ref.n_quads_from_p(p) == ref.n_quads_from_p(p0) == n
    assert ref.has_drag(p) and not ref.has_drag(p0)
    pr, pr0 = ref.unpack_p(p), ref.unpack_p(p0)
    assert pr0.wind is None and pr0.drag_p is None and pr0.drag is None
    assert np.array_equal(ref.pack_p(pr), p) and np.array_equal(ref.pack_p(pr0), p0)
    s = 12 + 14 * n
    assert np.array_equal(pr.wind, p[s:s + 3]) and np.array_equal(pr.drag_p, p[s + 3:s + 5])
    for i in range(n):
        assert np.array_equal(pr.drag[i], p[s + 5 + 2 * i:s + 7 + 2 * i])
    for f in ("m", "J", "l", "xa"):  # every earlier offset unchanged
        assert np.array_equal(getattr(pr, f), getattr(pr0, f))
    assert (pr.m_p, pr.m_b, pr.g) == (pr0.m_p, pr0.m_b, pr0.g)
    wind, c_p, c = split_p(p, n)[8:]
    assert np.array_equal(ref.with_drag(p0, wind, c_p, c), p)
    # p[:-2], not p[:-1]: for N = 4 that is 80 entries, a valid N = 3 p with the rotor entries (17 + 21 N)
    for bad in (p[:-2], p0[:-1], np.zeros(17 + 16 * 2)):
        with pytest.raises(ValueError):
            ref.unpack_p(bad)


# ---------------------------------------------------------------------------
# old size == long size with zero drag
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("n,seed", CASES[::2])
def test_old_size_equals_zero_drag(n, seed):
    x, u, p0, _ = problem(n, seed)
    rng = np.random.default_rng(seed)
    # zero drag coefficients: the wind is irrelevant
    for pz in (long_p(p0, np.zeros(3), np.zeros(2), np.zeros((n, 2))),
               long_p(p0, rng.normal(size=3), np.zeros(2), np.zeros((n, 2)))):
        assert np.array_equal(ref.full_dynamics(x, u, pz), ref.full_dynamics(x, u, p0))
        assert np.array_equal(ref.cable_tension(x, u, pz), ref.cable_tension(x, u, p0))
        assert ref.energy(x, pz) == ref.energy(x, p0)
        mu = rng.normal(size=(n, 3))
        for a, b in zip(ref.ball_plate_accel(x[:22], mu, pz), ref.ball_plate_accel(x[:22], mu, p0)):
            assert np.array_equal(a, b)
        assert ref.drag_power(x, pz) == 0.0
        for taut in mixed_modes(n) + [np.ones(n)]:
            xs = slack_state(x, p0, n, taut, seed)
            for a, b in zip(ref.slack_dynamics(xs, u, pz, taut), ref.slack_dynamics(xs, u, p0, taut)):
                assert np.array_equal(a, b)


# ---------------------------------------------------------------------------
# rigid model with wind and drag
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("n,seed", CASES)
def test_drag_forces_and_power(n, seed):
    x, u, p0, p = problem(n, seed)
    m_p, m_b, J_p, g, m, J, l, xa, wind, c_p, c = split_p(p, n)
    xd = ref.full_dynamics(x, u, p)
    k = kinematics(as_slack(x, p, n), np.r_[xd, np.zeros(2 * n)], p, n)
    # the velocities of the contract, and d/dt of the positions along xdot (kinematics only)
    h = 1e-6
    o_plus = kinematics(as_slack(x + h * xd, p, n), np.zeros(22 + 20 * n), p, n)["o_q"]
    o_minus = kinematics(as_slack(x - h * xd, p, n), np.zeros(22 + 20 * n), p, n)["o_q"]
    assert np.allclose((o_plus - o_minus) / (2 * h), k["v_q"], atol=1e-7 * scale_of(k["v_q"]))
    assert np.allclose(ref.quad_velocities(x, p), k["v_q"], atol=1e-13 * scale_of(k["v_q"]))
    D_p, D = ref.drag_forces(x, p)
    assert np.allclose(D_p, drag(k["v_p"], wind, c_p), rtol=0, atol=1e-13 * scale_of(D_p))
    for i in range(n):
        assert np.allclose(D[i], drag(k["v_q"][i], wind, c[i]), rtol=0, atol=1e-13 * scale_of(D))
    P_d = power_here(as_slack(x, p, n), np.r_[xd, np.zeros(2 * n)], u, p, n)[1]
    assert abs(ref.drag_power(x, p) - P_d) < 1e-12 * max(1.0, abs(P_d))
    # without wind the drag only dissipates
    p_calm = long_p(p0, np.zeros(3), c_p, c)
    assert ref.drag_power(x, p_calm) < 0.0


@pytest.mark.parametrize("n,seed", CASES)
def test_rigid_momentum_with_drag(n, seed):
    x, u, p0, p = problem(n, seed)
    xs = as_slack(x, p, n)
    xsd = np.r_[ref.full_dynamics(x, u, p), np.zeros(2 * n)]
    eP, eH = momentum_residuals(xs, xsd, u, p, n)
    assert eP < TOL and eH < TOL


@pytest.mark.parametrize("n,seed", CASES)
def test_rigid_newton_quadrotors_and_tension(n, seed):
    """m_i a_i = u_i + D_i - m_i g e3 - T_i q_i as a full 3-vector, T_i from cable_tension."""
    x, u, p0, p = problem(n, seed)
    m, g = split_p(p, n)[4], split_p(p, n)[3]
    xs = as_slack(x, p, n)
    xsd = np.r_[ref.full_dynamics(x, u, p), np.zeros(2 * n)]
    k = full_kin(xs, xsd, p, n)
    th, _, _, D = external(k, u, p, n)
    T = ref.cable_tension(x, u, p)
    for i in range(n):
        q = x[22 + 18 * i:25 + 18 * i]
        lhs = m[i] * k["a_q"][i]
        rhs = th[i] + D[i] - m[i] * g * E3 - T[i] * q
        assert np.allclose(lhs, rhs, rtol=0, atol=TOL * scale_of(lhs, rhs))


@pytest.mark.parametrize("n,seed", CASES)
def test_rigid_energy_rate_with_drag(n, seed):
    x, u, p0, p = problem(n, seed)
    xd = ref.full_dynamics(x, u, p)
    xs, xsd = as_slack(x, p, n), np.r_[xd, np.zeros(2 * n)]
    assert energy_residual(xs, xsd, u, p, n, lambda y: energy_here(y, p, n)) < 1e-6
    assert energy_residual(xs, xsd, u, p, n, lambda y: sum(ref.energy(y[:22 + 18 * n], p))) < 1e-6
    assert abs(sum(ref.energy(x, p)) - energy_here(xs, p, n)) < 1e-12 * max(1.0, abs(energy_here(xs, p, n)))


@pytest.mark.parametrize("n,seed", CASES[::2])
def test_plate_subsystem_with_plate_drag(n, seed):
    """full_dynamics == ball_plate_accel driven by mu_i = T_i q_i (plate drag included)."""
    x, u, p0, p = problem(n, seed)
    xd = ref.full_dynamics(x, u, p)
    T = ref.cable_tension(x, u, p)
    mu = np.array([T[i] * x[22 + 18 * i:25 + 18 * i] for i in range(n)])
    rdd, odd, dWp = ref.ball_plate_accel(x[:22], mu, p)
    s = scale_of(xd[:22])
    assert np.allclose(odd, xd[3:6], atol=TOL * s) and np.allclose(dWp, xd[15:18], atol=TOL * s)
    assert np.allclose(rdd, xd[20:22], atol=TOL * s)


def test_controller_ignores_drag_entries():
    """The controller is the paper's: a long p gives the same commands as its paper part."""
    n = 3
    x, u, p0, p = problem(n, 0)
    k = np.array([2.0, 3.0, 1.0, 1.5, 2.0, 3.0, 4.0, 3.0, 5.0, 2.0, 0.2, 0.5])
    a, b = ref.controller(x, p, k), ref.controller(x, p0, k)
    assert np.array_equal(a["u"], b["u"])


# ---------------------------------------------------------------------------
# slack model
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("n,seed", CASES)
def test_slack_all_taut_is_rigid(n, seed):
    x, u, p0, p = problem(n, seed)
    for pp in (p0, p):
        xsd, T = ref.slack_dynamics(as_slack(x, pp, n), u, pp, np.ones(n))
        xd = ref.full_dynamics(x, u, pp)
        assert np.allclose(xsd[:len(x)], xd, rtol=0, atol=TOL * scale_of(xd))
        assert np.array_equal(xsd[len(x):], np.zeros(2 * n))
        Tf = ref.cable_tension(x, u, pp)
        assert np.allclose(T, Tf, rtol=0, atol=TOL * scale_of(Tf))


@pytest.mark.parametrize("n,seed", CASES)
def test_slack_mixed_momentum_newton_tangency(n, seed):
    x, u, p0, p = problem(n, seed)
    m_p, m_b, J_p, g, m, J, l, xa, wind, c_p, c = split_p(p, n)
    for taut in mixed_modes(n):
        xs = slack_state(x, p, n, taut, seed)
        xsd, T = ref.slack_dynamics(xs, u, p, taut)
        assert xsd.shape == (22 + 20 * n,) and T.shape == (n,)
        eP, eH = momentum_residuals(xs, xsd, u, p, n)
        assert eP < TOL and eH < TOL, (taut, eP, eH)
        k = full_kin(xs, xsd, p, n)
        th, _, _, D = external(k, u, p, n)
        nx = 22 + 18 * n
        assert np.array_equal(xsd[nx:nx + n], xs[nx + n:])  # dot rho = rho_dot
        for i in range(n):
            q, w = xs[22 + 18 * i:25 + 18 * i], xs[25 + 18 * i:28 + 18 * i]
            dq, dw = xsd[22 + 18 * i:25 + 18 * i], xsd[25 + 18 * i:28 + 18 * i]
            assert np.allclose(dq, np.cross(w, q), atol=1e-14 * scale_of(w))
            assert abs(dw @ q) < TOL * scale_of(dw)  # w . q stays 0
            lhs = m[i] * k["a_q"][i]
            rhs = th[i] + D[i] - m[i] * g * E3 - T[i] * q
            assert np.allclose(lhs, rhs, rtol=0, atol=TOL * scale_of(lhs, rhs))
            if taut[i]:
                assert xsd[nx + n + i] == 0.0
            else:
                assert T[i] == 0.0
                # a free point mass: its acceleration does not depend on the other bodies
                assert np.allclose(k["a_q"][i], (th[i] + D[i]) / m[i] - g * E3, atol=TOL * scale_of(lhs))


@pytest.mark.parametrize("n,seed", CASES)
def test_slack_mixed_energy_rate(n, seed):
    x, u, p0, p = problem(n, seed)
    for taut in mixed_modes(n):
        xs = slack_state(x, p, n, taut, seed)
        xsd, _ = ref.slack_dynamics(xs, u, p, taut)
        assert energy_residual(xs, xsd, u, p, n, lambda y: energy_here(y, p, n)) < 1e-6
        assert abs(sum(ref.slack_energy(xs, p)) - energy_here(xs, p, n)) < 1e-12 * max(1.0, abs(energy_here(xs, p, n)))
        P_d = power_here(xs, xsd, u, p, n)[1]
        assert abs(ref.drag_power(xs, p) - P_d) < 1e-12 * max(1.0, abs(P_d))
        D_p, D = ref.slack_drag_forces(xs, p)
        assert np.allclose(ref.slack_quad_velocities(xs, p), kinematics(xs, xsd, p, n)["v_q"], atol=1e-13)


# ---------------------------------------------------------------------------
# the checks can fail: deliberately broken drag in the reference
# ---------------------------------------------------------------------------
def _broken_quad_drags(v_q, pr):
    return 0.5 * _ORIG["quad_drags"](v_q, pr)


def _broken_plate_drag(v_p, pr):
    return -_ORIG["plate_drag"](v_p, pr)


def _broken_drag_force(v, wind, c):  # wind added instead of subtracted
    return _ORIG["drag_force"](v, -np.asarray(wind), c)


_ORIG = {"quad_drags": ref.quad_drags, "plate_drag": ref.plate_drag, "drag_force": ref.drag_force}
MUTANTS = [("quad_drags", _broken_quad_drags), ("plate_drag", _broken_plate_drag),
           ("drag_force", _broken_drag_force)]


@pytest.mark.parametrize("name,broken", MUTANTS)
def test_checks_catch_broken_drag(monkeypatch, name, broken):
    n = 3
    x, u, p0, p = problem(n, 1)
    monkeypatch.setattr(ref, name, broken)
    xs = as_slack(x, p, n)
    xsd = np.r_[ref.full_dynamics(x, u, p), np.zeros(2 * n)]
    eP, _ = momentum_residuals(xs, xsd, u, p, n)
    assert eP > 1e-4
    assert energy_residual(xs, xsd, u, p, n, lambda y: energy_here(y, p, n)) > 1e-4
    taut = mixed_modes(n)[0]
    xs = slack_state(x, p, n, taut, 1)
    eP, _ = momentum_residuals(xs, ref.slack_dynamics(xs, u, p, taut)[0], u, p, n)
    assert eP > 1e-4


def test_checks_catch_missing_coriolis(monkeypatch):
    """dw without its -2 rho_dot w / rho term (a plausible slip) breaks the momentum check."""
    n = 3
    x, u, p0, p = problem(n, 2)
    taut = mixed_modes(n)[0]
    xs = slack_state(x, p, n, taut, 2)
    xsd, _ = ref.slack_dynamics(xs, u, p, taut)
    nx = 22 + 18 * n
    bad = xsd.copy()
    for i in range(n):
        w = xs[25 + 18 * i:28 + 18 * i]
        bad[25 + 18 * i:28 + 18 * i] += 2.0 * xs[nx + n + i] * w / xs[nx + i]
    assert momentum_residuals(xs, xsd, u, p, n)[0] < TOL
    assert momentum_residuals(xs, bad, u, p, n)[0] > 1e-4
