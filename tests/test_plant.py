"""Independent reference and property: the generated plant against tests/reference.py, and physics of itself."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import reference as ref
import samples

from cablesus.layout import N_QUAD, P, U, X
from cablesus.model import artifacts, loader

N_RANDOM = 200


def rel_err(a, b) -> float:
    a, b = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


@pytest.fixture(scope="module", params=["compiled", "casadi"])
def fns(request):
    return {name: loader.load(name, request.param) for name in artifacts.function_names()}


def _problems():
    # half of them with attachment points off the plate's plane: the
    # derivation assumes nothing about x_i
    return [samples.problem(seed, planar=seed % 2 == 0) for seed in range(N_RANDOM)]


def test_full_dynamics_matches_reference(fns):
    worst = max(rel_err(fns["full_dynamics"](x, u, p), ref.full_dynamics(x, u, p)) for x, u, p in _problems())
    assert worst <= 1e-10, worst


def test_cable_tension_matches_reference(fns):
    worst = max(rel_err(fns["cable_tension"](x, u, p), ref.cable_tension(x, u, p)) for x, u, p in _problems())
    assert worst <= 1e-10, worst


def test_energy_matches_reference(fns):
    for x, _, p in _problems():
        T, V = fns["energy"](x, p)
        T_ref, V_ref = ref.energy(x, p)
        assert rel_err(T, T_ref) <= 1e-12 and rel_err(V, V_ref) <= 1e-12


def test_ball_plate_blocks_match_reference(fns):
    worst = 0.0
    for x, _, p in _problems():
        got = fns["ball_plate_blocks"](x[:22], p)
        for g, r in zip(got, ref.ball_plate_blocks(x[:22], p)):
            worst = max(worst, rel_err(g, np.reshape(r, g.shape)))
    assert worst <= 1e-10, worst


def test_plate_frame_blocks_are_the_reference_blocks_turned_into_the_plate_frame(fns):
    """``plate_frame_blocks`` (derived at R_p = I on the rotated velocity, gravity and wind) against the reference's
    inertial blocks turned by T = diag(R_p, I): M11, M12 T, T^T M22 T, N1, T^T N2, in a wind with drag (the
    reference's blocks are the paper's, without it: its plate drag D_p joins N2 as -[D_p; 0])."""
    worst = 0.0
    rng = np.random.default_rng(11)
    for x, _, p in _problems():
        vals = P.unpack(p)
        vals["wind"] = rng.normal(scale=3.0, size=3)
        vals["drag_p"] = rng.uniform(0.0, 0.5, size=2)
        p = P.pack(vals)
        R = X.unpack(x)["R_p"]
        T = np.block([[R, np.zeros((3, 3))], [np.zeros((3, 3)), np.eye(3)]])
        M11, M12, M22, N1, N2 = (np.asarray(m, float) for m in ref.ball_plate_blocks(x[:22], p))
        N2 = N2 - np.concatenate([ref.plate_drag(X.unpack(x)["v_p"], ref.unpack_p(p)), np.zeros(3)])
        want = [M11, M12.reshape(2, 6) @ T, T.T @ M22.reshape(6, 6) @ T, N1, T.T @ N2]
        for g, r in zip(fns["plate_frame_blocks"](x[:22], p), want):
            worst = max(worst, rel_err(g, np.reshape(r, g.shape)))
    assert worst <= 1e-10, worst


def test_the_plate_frame_check_refuses_blocks_not_in_the_plate_frame():
    """The derivation's own check (``derive.plant.check_plate_frame``) fails on blocks that were not turned: the
    inertial blocks themselves, and plate-frame blocks whose wind stayed inertial."""
    from cablesus.layout import layouts
    from derive.plant import ball_plate_blocks, check_plate_frame, plate_frame_function
    from derive.structure import StructureError

    lay = layouts(N_QUAD)
    inertial = ball_plate_blocks(N_QUAD)
    with pytest.raises(StructureError, match="is not the rotated"):
        check_plate_frame(inertial, inertial, lay)
    good = plate_frame_function(N_QUAD)
    x_bp, pp = ca.SX.sym("x_bp", lay.x_bp.size), ca.SX.sym("p", lay.p.size)
    R = ca.reshape(x_bp[lay.x_bp.slice("R_p")], 3, 3).T
    wind = pp[lay.p.slice("wind")]
    unturned = ca.vertcat(pp[:lay.p.slice("wind").start], ca.mtimes(R, wind), pp[lay.p.slice("wind").stop:])
    wrong = ca.Function("wrong", [x_bp, pp], good(x_bp, unturned), ["x_bp", "p"], good.name_out())  # wind unturned
    with pytest.raises(StructureError, match="N2 is not the rotated N2"):
        check_plate_frame(wrong, inertial, lay)
    check_plate_frame(good, inertial, lay)


def test_backends_agree():
    for x, u, p in _problems()[:20]:
        a = loader.load("full_dynamics", "compiled")(x, u, p)
        b = loader.load("full_dynamics", "casadi")(x, u, p)
        assert rel_err(a, b) <= 1e-13


def _power(x, u, p) -> float:
    """sum_i u_i . dot o_i + M_i . Omega_i: the rate of work of the inputs."""
    xs, us, ps = X.unpack(x), U.unpack(u), P.unpack(p)
    R, W = xs["R_p"], xs["W_p"]
    total = 0.0
    for i in range(N_QUAD):
        thrust = us[f"f_{i}"][0] * xs[f"R_{i}"][:, 2]
        vel = (xs["v_p"] + R @ np.cross(W, ps[f"x_{i}"])
               + ps[f"l_{i}"][0] * np.cross(xs[f"w_{i}"], xs[f"q_{i}"]))
        total += thrust @ vel + us[f"M_{i}"] @ xs[f"W_{i}"]
    return total


def _energy_gradient() -> ca.Function:
    # AD needs the serialized (SX) function; the compiled one has no derivatives
    xs, ps = ca.MX.sym("x", X.size), ca.MX.sym("p", P.size)
    T, V = loader.load("energy", "casadi")(xs, ps)
    return ca.Function("grad_E", [xs, ps], [ca.gradient(T + V, xs)])


def test_energy_balance():
    """dE/dt along full_dynamics (by AD of the generated energy) equals the input power.

    Property check, not an independent one: energy and field both come from the derived T, so a
    model error in T (the ball's kinetic energy scaled by 1.01) passes it; test_energy_matches_reference
    and test_full_dynamics_matches_reference are the checks against an independent model."""
    grad, fd = _energy_gradient(), loader.load("full_dynamics")
    for x, u, p in _problems()[:100]:
        xdot = np.asarray(fd(x, u, p)).ravel()
        dE = float(np.asarray(grad(x, p)).ravel() @ xdot)
        power = _power(x, u, p)
        scale = np.max(np.abs(np.asarray(grad(x, p)).ravel() * xdot)) + abs(power)
        assert abs(dE - power) <= 1e-11 * scale, (dE, power)


def test_energy_conserved_without_inputs():
    """With f_i = 0, M_i = 0 the system is conservative: dE/dt = 0 (property check, as above)."""
    grad, fd = _energy_gradient(), loader.load("full_dynamics")
    for x, _, p in _problems()[:50]:
        terms = np.asarray(grad(x, p)).ravel() * np.asarray(fd(x, np.zeros(U.size), p)).ravel()
        assert abs(terms.sum()) <= 1e-11 * np.abs(terms).max()


def test_derivative_is_tangent_to_the_constraints():
    fd = loader.load("full_dynamics")
    for x, u, p in _problems():
        xs = X.unpack(x)
        xd = X.unpack(np.asarray(fd(x, u, p)).ravel())
        for R in ("R_p", *[f"R_{i}" for i in range(N_QUAD)]):
            skew = xs[R].T @ xd[R]  # R^T dot R must be skew
            assert np.max(np.abs(skew + skew.T)) <= 1e-12
        for i in range(N_QUAD):
            q, w = xs[f"q_{i}"], xs[f"w_{i}"]
            assert abs(q @ xd[f"q_{i}"]) <= 1e-13 * (1 + np.linalg.norm(w))
            d_wq = xd[f"w_{i}"] @ q + w @ xd[f"q_{i}"]
            assert abs(d_wq) <= 1e-12 * (1 + np.linalg.norm(xd[f"w_{i}"]))


def test_full_system_reduces_to_ball_plate_blocks():
    """The plate and ball accelerations of full_dynamics satisfy (19)-(20) with
    F, tau made of the actual cable tensions: the decoupling is exact."""
    fd, ct, bp = loader.load("full_dynamics"), loader.load("cable_tension"), loader.load("ball_plate_blocks")
    for x, u, p in _problems()[:50]:
        xs, ps = X.unpack(x), P.unpack(p)
        xd = X.unpack(np.asarray(fd(x, u, p)).ravel())
        T = np.asarray(ct(x, u, p)).ravel()
        mu = [T[i] * xs[f"q_{i}"] for i in range(N_QUAD)]
        F = sum(mu)
        tau = sum(np.cross(ps[f"x_{i}"], xs["R_p"].T @ mu[i]) for i in range(N_QUAD))
        M11, M12, M22, N1, N2 = (np.asarray(m) for m in bp(x[:22], p))
        a = np.concatenate([xd["v_p"], xd["W_p"]])
        r = xd["v_b"]
        assert np.max(np.abs(M11 @ r + M12 @ a + N1.ravel())) <= 1e-10 * (1 + np.abs(N1).max())
        wrench = np.concatenate([F, tau])
        assert np.max(np.abs(M12.T @ r + M22 @ a + N2.ravel() - wrench)) <= 1e-10 * (1 + np.abs(wrench).max())


def test_ball_plate_metric_symmetric_positive_definite():
    bp = loader.load("ball_plate_blocks")
    for x, _, p in _problems()[:100]:
        M11, M12, M22, _, _ = (np.asarray(m) for m in bp(x[:22], p))
        M = np.block([[M11, M12], [M12.T, M22]])
        assert np.allclose(M11, P.unpack(p)["m_b"][0] * np.eye(2), rtol=1e-14, atol=1e-15)
        assert np.linalg.eigvalsh(M).min() > 0


def test_hover_equilibrium():
    """Level plate, ball centred, vertical cables, each thrust carrying its share:
    nothing accelerates and each cable carries its share of the plate and ball."""
    p = samples.params(np.random.default_rng(5))
    ps = P.unpack(p)
    vals = {n: np.zeros(X.field(n).shape) for n in X.names}
    vals["R_p"] = np.eye(3)
    share = (ps["m_p"][0] + ps["m_b"][0]) * ps["g"][0]
    # a static equilibrium needs the cable forces to balance the plate's torque
    xa = np.array([ps[f"x_{i}"][:2] for i in range(N_QUAD)]).T  # 2x3
    A = np.vstack([np.ones(3), xa])
    tensions = np.linalg.solve(A, [share, 0.0, 0.0])
    f = np.zeros(U.size)
    for i in range(N_QUAD):
        vals[f"q_{i}"] = np.array([0.0, 0.0, 1.0])
        vals[f"R_{i}"] = np.eye(3)
        f[U.slice(f"f_{i}")] = tensions[i] + ps[f"m_{i}"][0] * ps["g"][0]
    x = X.pack(vals)
    xdot = np.asarray(loader.load("full_dynamics")(x, f, p)).ravel()
    assert np.max(np.abs(xdot)) <= 1e-12
    assert rel_err(loader.load("cable_tension")(x, f, p), tensions) <= 1e-12
