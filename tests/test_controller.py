"""Independent reference and property: the closed loop of Section III.

Independent: the plant, mu_i, the no-feedforward loop and the feedforward rates against tests/reference.py.
Property: the PFL identity, the error dynamics (36)-(37), the attitude-command derivatives, the predictive
controller's command derivatives in one forward sweep against two summed, and the controller in the plate's frame
against the paper's law in the inertial frame.
"""

from __future__ import annotations

from functools import cache

import casadi as ca
import numpy as np
import pytest
import reference as ref
import samples
from helpers import gains

from cablesus.layout import N_QUAD, X_BP, K, P, X
from cablesus.model import loader

E_PLANE = np.array([[1.0, 0], [0, 1], [0, 0]])


def hat(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def vee(S):
    return np.array([S[2, 1], S[0, 2], S[1, 0]])


def attitude_with_axis(b3: np.ndarray) -> np.ndarray:
    """The paper's R_id for b1 = e1: any rotation with third column b3 would do."""
    b3 = b3 / np.linalg.norm(b3)
    c1 = -hat(b3) @ hat(b3) @ np.array([1.0, 0, 0])
    c2 = hat(b3) @ np.array([1.0, 0, 0])
    return np.column_stack([c1 / np.linalg.norm(c1), c2 / np.linalg.norm(c2), b3])


def problem(seed: int, aero: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(1000 + seed)
    x, _, p = samples.state(rng), None, samples.params(rng)
    k = gains(rng)
    if aero:  # the same problem in a wind, with drag on the plate and on every quadrotor
        p = _with_aero(p, rng)
    return x, p, k


def _with_aero(p: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    vals = P.unpack(p)
    vals["wind"] = rng.normal(scale=3.0, size=3)
    for name in vals:
        if name.startswith("drag_"):
            vals[name] = rng.uniform(0.0, 0.3, 2)
    return P.pack(vals)


def aligned(seed: int, aero: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A state with every cable along its mu_i and every thrust axis along u_i."""
    x, p, k = problem(seed, aero)
    ctrl = loader.load("controller")
    mu = np.asarray(ctrl(x, p, k)[2]).reshape(N_QUAD, 3)  # depends on x_bp only
    vals = X.unpack(x)
    rng = np.random.default_rng(seed)
    for i in range(N_QUAD):
        q = mu[i] / np.linalg.norm(mu[i])
        vals[f"q_{i}"] = q
        vals[f"w_{i}"] = np.cross(q, rng.normal(size=3))
    x = X.pack(vals)
    thrust = np.asarray(ctrl(x, p, k)[1]).reshape(N_QUAD, 3)  # depends on x_bp, q_i, w_i
    for i in range(N_QUAD):
        vals[f"R_{i}"] = attitude_with_axis(thrust[i])
    return X.pack(vals), p, k


def rel(a, b) -> float:
    a, b = np.ravel(np.asarray(a, float)), np.ravel(np.asarray(b, float))
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-12))


@cache
def symbolic():
    """The controller's intermediate signals as SX functions of (x, p, k)."""
    from derive.controller import ControllerBuilder

    plant = {n: loader.load(n, "casadi") for n in ("plate_frame_blocks", "full_dynamics", "cable_tension")}
    b = ControllerBuilder(plant, feedforward=True)
    g = b.build()
    x, p, k = b.x, b.p, b.k
    law = b.pfl(x[:X_BP.size])
    nominal = ca.vertcat(b.nominal_field(x[:X_BP.size], law), ca.SX.zeros(X.size - X_BP.size))
    inputs = ca.vertcat(*[ca.vertcat(ca.norm_2(g["thrust"][3 * i:3 * i + 3]), ca.SX.zeros(3))
                          for i in range(N_QUAD)])
    plant_field = plant["full_dynamics"](x, inputs, p)
    info = g["info"]
    qd = ca.vertcat(*info["q_d"])
    xdot = plant["full_dynamics"](x, g["u"], p)
    out = {
        "U1": law.U1, "U2": law.U2, "q_d": qd,
        "w_d": ca.vertcat(*info["w_d"]), "dw_d": ca.vertcat(*info["dw_d"]), "nominal": nominal,
        "u": g["thrust"], "du": g["du"], "ddu": g["ddu"], "plant_field": plant_field,
        "e_R": g["e_R"], "e_W": g["e_W"],
        "de_R": ca.jtimes(g["e_R"], x, xdot), "de_W": ca.jtimes(g["e_W"], x, xdot),
    }
    command = b.attitude_command()
    Rd, Wd = [], []
    for i in range(N_QUAD):
        s = slice(3 * i, 3 * i + 3)
        R_d, W_d, _ = command(g["thrust"][s], g["du"][s], g["ddu"][s])
        Rd.append(ca.reshape(R_d.T, 9, 1))
        Wd.append(W_d)
    out["R_d"], out["W_d"] = ca.vertcat(*Rd), ca.vertcat(*Wd)
    return {name: ca.Function(name, [x, p, k], [expr]) for name, expr in out.items()}


@cache
def commanded_sweeps():
    """The predictive controller's command derivatives two ways, as SX functions of (x, p, k, c, target, omega):
    the builder's (one forward sweep along [x; c], ``ControllerBuilder._along``) and, written out here, one
    sweep along the plant (or the nominal ball-plate flow) plus one along the command filter, summed: the way
    they were generated before stop 32 (73,777 instructions against 38,963 then; 30,709 in the plate's frame)."""
    from derive.controller import ControllerBuilder

    plant = {n: loader.load(n, "casadi") for n in ("plate_frame_blocks", "full_dynamics", "cable_tension")}
    b = ControllerBuilder(plant, feedforward=True, commanded=True)
    g = b.build()
    x, c, cr = b.x, b.c, b.c_rate
    x_bp = x[:X_BP.size]

    def apart(expr, state, rate):
        return ca.jtimes(expr, state, rate) + ca.jtimes(expr, c, cr)

    nominal = b.nominal_field(x_bp, b.pfl(x_bp))
    q_d = ca.vertcat(*g["info"]["q_d"])
    dq = apart(q_d, x_bp, nominal)
    ddq = apart(dq, x_bp, nominal)
    inputs = ca.vertcat(*[ca.vertcat(ca.norm_2(g["thrust"][3 * i:3 * i + 3]), ca.SX.zeros(3)) for i in range(N_QUAD)])
    field = plant["full_dynamics"](x, inputs, b.p)
    du = apart(g["thrust"], x, field)
    ddu = apart(du, x, field)
    w_d, dw_d = ([ca.cross(q_d[3 * i:3 * i + 3], v[3 * i:3 * i + 3]) for i in range(N_QUAD)] for v in (dq, ddq))
    joint = [ca.vertcat(*g["info"]["w_d"]), ca.vertcat(*g["info"]["dw_d"]), g["du"], g["ddu"]]
    ins = [x, b.p, b.k, c, b.target, b.omega]
    return ca.Function("joint", ins, joint), ca.Function("apart", ins, [ca.vertcat(*w_d), ca.vertcat(*dw_d), du, ddu])


@pytest.mark.parametrize("seed", range(6))
def test_the_commanded_derivatives_are_the_sum_of_the_separate_sweeps(seed):
    """The predictive controller's w_d, dw_d, du and ddu, taken in one forward sweep along [x; c], equal the sum of
    a sweep along the state and one along the command filter (issue 26: the same values to 1e-12), at a random
    state, command filter in motion and target."""
    from cablesus.layout import command_size
    from derive.controller import FILTER_ORDER

    x, p, k = problem(seed)
    rng = np.random.default_rng(seed)
    omega = rng.uniform(10.0, 60.0)
    nv = command_size(N_QUAD)
    c = (rng.normal(size=(FILTER_ORDER, nv)) * (0.2 * omega ** np.arange(FILTER_ORDER))[:, None]).ravel()
    target = rng.normal(size=nv)
    joint, apart = commanded_sweeps()
    for name, got, want in zip(("w_d", "dw_d", "du", "ddu"), joint(x, p, k, c, target, omega),
                               apart(x, p, k, c, target, omega)):
        got, want = np.asarray(got).ravel(), np.asarray(want).ravel()
        assert np.isfinite(want).all() and np.abs(want).max() > 0, name
        assert np.abs(got - want).max() <= 1e-12 * np.abs(want).max(), name


@cache
def inertial_law():
    """The controller's u, du and ddu built two ways, as SX functions of (x, p, k): the builder's (layers 1-2 in
    the plate's frame, on ``plate_frame_blocks``) and, written out here, the way they were generated before:
    the paper's U1 and F in the inertial frame on ``ball_plate_blocks``, the allocation of [R_p^T F; tau]
    (40,065 instructions in ``closed_loop_signals`` against 30,484)."""
    from cablesus.layout.so3 import fields, mat, vee
    from derive.allocation import Allocation, pfl_terms
    from derive.controller import E3, E_PLANE, PFL, ControllerBuilder

    names = ("plate_frame_blocks", "ball_plate_blocks", "full_dynamics", "cable_tension")
    plant = {n: loader.load(n, "casadi") for n in names}

    def pfl(self, x_bp):
        s, ps, ks = fields(self.lay.x_bp, x_bp), self.ps, self.ks
        R, W = mat(s["R_p"]), s["W_p"]
        blocks = plant["ball_plate_blocks"](x_bp, self.p)
        M11, N1 = blocks[0], blocks[3]
        U2 = -ks["k2"] * vee(R - R.T) / 2 - ks["k1"] * W
        height = s["o_p"] - ks["z_d"] * E3
        U1 = (ca.mtimes(R, E3) * ca.dot(E3, -ks["k5"] * s["v_p"] - ks["k6"] * height)
              + ca.mtimes(R, ca.mtimes(E_PLANE, -N1 + ca.mtimes(M11, ks["k4"] * s["r_b"] + ks["k3"] * s["v_b"])))
              / ps["m_b"])
        wrench, rddot = pfl_terms(blocks, ca.vertcat(U1, U2))
        alloc = Allocation(self.lay.n, self.p)
        d = self.spread_direction()
        lam = alloc.minimum_norm(R, wrench) + ks["k_int"] * (d - alloc.range_part(d))
        return PFL(U1, U2, wrench[:3], wrench[3:], alloc.inertial(R, lam), rddot)

    out = []
    for law in (None, pfl):
        b = ControllerBuilder(plant, feedforward=True)
        if law is not None:
            b.pfl = law.__get__(b)
        g = b.build()
        out.append(ca.Function("u", [b.x, b.p, b.k], [g["thrust"], g["du"], g["ddu"], g["u"]]))
    return out


@pytest.mark.parametrize("aero", [False, True], ids=["still air", "wind and drag"])
@pytest.mark.parametrize("seed", range(4))
def test_the_plate_frame_law_is_the_inertial_law(seed, aero):
    """u, du, ddu and (f_i, M_i) of the controller on ``plate_frame_blocks`` equal those of the paper's law
    written in the inertial frame on ``ball_plate_blocks`` (issue 26: the same values to 1e-12 per block), at a
    random state, in still air and in a wind with drag (the wind turns into the plate's frame with it)."""
    x, p, k = problem(seed, aero)
    built, inertial = inertial_law()
    for name, got, want in zip(("u", "du", "ddu", "f, M"), built(x, p, k), inertial(x, p, k)):
        got, want = np.asarray(got).ravel(), np.asarray(want).ravel()
        assert np.isfinite(want).all() and np.abs(want).max() > 0, name
        assert np.abs(got - want).max() <= 1e-12 * np.abs(want).max(), name


def ev(name, x, p, k) -> np.ndarray:
    return np.asarray(symbolic()[name](x, p, k)).ravel()


# -- PFL identity -----------------------------------------------------------------------

@pytest.mark.parametrize("aero", [False, True], ids=["still air", "wind and drag"])
@pytest.mark.parametrize("seed", range(20))
def test_pfl_identity(seed, aero):
    """Cables along mu_i, thrust axes along u_i: the plant does exactly what PFL asks, in still air and
    under wind and drag (the PFL knows the plate's drag, each thrust cancels its quadrotor's)."""
    x, p, k = aligned(seed, aero)
    xs, ks = X.unpack(x), K.unpack(k)
    xd = X.unpack(np.asarray(loader.load("closed_loop")(x, p, k)).ravel())
    U1, U2 = ev("U1", x, p, k), ev("U2", x, p, k)
    assert rel(xd["v_p"], U1) <= 1e-9
    assert rel(xd["W_p"], U2) <= 1e-9
    r, v = xs["r_b"], xs["v_b"]
    ball = -ks["k4"] * r - ks["k3"] * v + E_PLANE.T @ hat(E_PLANE @ r) @ U2
    assert rel(xd["v_b"], ball) <= 1e-9
    # actual cable tensions are the desired ones
    u = np.asarray(loader.load("controller")(x, p, k)[0]).ravel()
    mu = np.asarray(loader.load("controller")(x, p, k)[2]).reshape(N_QUAD, 3)
    T = np.asarray(loader.load("cable_tension")(x, u, p)).ravel()
    for i in range(N_QUAD):
        assert rel(T[i] * xs[f"q_{i}"], mu[i]) <= 1e-9
    # each cable follows (33) (here e_q = 0)
    w_d, dw_d = ev("w_d", x, p, k).reshape(3, 3), ev("dw_d", x, p, k).reshape(3, 3)
    for i in range(N_QUAD):
        q, w = xs[f"q_{i}"], xs[f"w_{i}"]
        e_w = w + hat(q) @ hat(q) @ w_d[i]
        expect = -ks["k8"] * e_w - (q @ w_d[i]) * np.cross(w, q) - hat(q) @ hat(q) @ dw_d[i]
        assert rel(xd[f"w_{i}"], expect) <= 1e-9


# -- attitude error dynamics (36)-(37) ------------------------------------------------------

@pytest.mark.parametrize("seed", range(10))
def test_attitude_error_dynamics(seed):
    """d/dt e_R, e_W along closed_loop (AD) equal (36)-(37) at *every* state: the attitude
    commands are differentiated along the plant's own field."""
    x, p, k = problem(seed)
    xs, ps, ks = X.unpack(x), P.unpack(p), K.unpack(k)
    e_R, e_W = ev("e_R", x, p, k).reshape(3, 3), ev("e_W", x, p, k).reshape(3, 3)
    de_R, de_W = ev("de_R", x, p, k).reshape(3, 3), ev("de_W", x, p, k).reshape(3, 3)
    R_d = ev("R_d", x, p, k).reshape(3, 3, 3)
    for i in range(N_QUAD):
        R = xs[f"R_{i}"]
        RtRd = R.T @ R_d[i]
        expect_R = 0.5 * (np.trace(RtRd) * np.eye(3) - RtRd) @ e_W[i]
        J = ps[f"J_{i}"]
        eps = ks["eps"][0]
        expect_W = np.linalg.solve(J, -ks["kR"] * e_R[i] / eps ** 2 - ks["kW"] * e_W[i] / eps)
        assert rel(de_R[i], expect_R) <= 1e-9
        assert rel(de_W[i], expect_W) <= 1e-9


# -- command derivatives against central differences --------------------------------------

def _central(name, x, p, k, field, h):
    return (ev(name, x + h * field, p, k) - ev(name, x - h * field, p, k)) / (2 * h)


def _reference_ball_plate_field(p, k):
    """The design closed loop of the ball-plate subsystem, from tests/reference.py (not from derive/):
    ddot o_p = U1, dot W_p = U2, ddot r_b = -k4 r_b - k3 v_b + E^T hat(E r_b) U2."""
    ks = K.unpack(k)

    def field(x_bp):
        s = ref.unpack_x_bp(x_bp)
        U1, U2, _ = ref.pfl_inputs(x_bp, p, k)
        ddr = -ks["k4"] * s.r_b - ks["k3"] * s.v_b + E_PLANE.T @ hat(E_PLANE @ s.r_b) @ U2
        return np.concatenate([s.v_p, U1, (s.R_p @ hat(s.W_p)).ravel(), U2, s.v_b, ddr])
    return field


def _along_flow(x, field, h, n_sub=8):
    """x with x_bp moved along ``field`` to t = -2h, -h, 0, h, 2h (RK4, n_sub substeps per h)."""
    def advance(z, dt):
        for _ in range(n_sub):
            a = field(z)
            b = field(z + dt / (2 * n_sub) * a)
            c = field(z + dt / (2 * n_sub) * b)
            d = field(z + dt / n_sub * c)
            z = z + dt / (6 * n_sub) * (a + 2 * b + 2 * c + d)
        return z
    zs = {0: x[:X_BP.size].copy()}
    for sgn in (1, -1):
        zs[sgn] = advance(zs[0], sgn * h)
        zs[2 * sgn] = advance(zs[sgn], sgn * h)
    return [np.concatenate([zs[j], x[X_BP.size:]]) for j in (-2, -1, 0, 1, 2)]


def _d_dt(values, h):
    """Five-point derivative at the middle of values at t = -2h .. 2h (error O(h^4))."""
    vm2, vm1, _, vp1, vp2 = values
    return (vm2 - 8 * vm1 + 8 * vp1 - vp2) / (12 * h)


@pytest.mark.parametrize("seed", range(8))
def test_cable_command_derivatives(seed):
    """The feedforward omega_id, dot omega_id of (32) are the rates of q_id = mu_i/|mu_i| along the
    design ball-plate motion: dot q_id = omega_id x q_id, omega_id . q_id = 0, and dot omega_id is
    the rate of omega_id.  The motion is integrated here from tests/reference.py's PFL inputs and
    mu_i is the generated controller's: nothing is differentiated by CasADi on expressions built here."""
    x, p, k = problem(seed)
    field = _reference_ball_plate_field(p, k)
    h = 1e-3 / max(1.0, np.max(np.abs(field(x[:X_BP.size]))))
    xs = _along_flow(x, field, h)
    ctrl = loader.load("controller")
    q_d = [(lambda mu: mu / np.linalg.norm(mu, axis=1, keepdims=True))(np.asarray(ctrl(xt, p, k)[2]).reshape(3, 3))
           for xt in xs]
    w_d = [ev("w_d", xt, p, k).reshape(3, 3) for xt in xs]
    dw_d = ev("dw_d", x, p, k).reshape(3, 3)
    dq = _d_dt(q_d, h)
    assert rel(np.cross(w_d[2], q_d[2]), dq) <= 1e-8
    assert np.abs(np.sum(w_d[2] * q_d[2], axis=1)).max() <= 1e-12 * max(1.0, np.abs(w_d[2]).max())
    assert rel(dw_d, _d_dt(w_d, h)) <= 1e-8


@pytest.mark.parametrize("seed", range(8))
def test_attitude_command_derivatives(seed):
    x, p, k = problem(seed)
    F = ev("plant_field", x, p, k)
    h = 1e-5 / max(1.0, np.max(np.abs(F)))
    assert rel(ev("du", x, p, k), _central("u", x, p, k, F, h)) <= 1e-6
    assert rel(ev("ddu", x, p, k), _central("du", x, p, k, F, h)) <= 1e-6
    dRd = _central("R_d", x, p, k, F, h).reshape(3, 3, 3)
    R_d = ev("R_d", x, p, k).reshape(3, 3, 3)
    W_d = ev("W_d", x, p, k).reshape(3, 3)
    for i in range(N_QUAD):
        assert rel(W_d[i], vee(R_d[i].T @ dRd[i])) <= 1e-6


def test_plant_field_is_the_closed_loop_where_u_depends():
    """The attitude-command field equals closed_loop on every component except W_i."""
    for seed in range(5):
        x, p, k = problem(seed)
        F = X.unpack(ev("plant_field", x, p, k))
        xd = X.unpack(np.asarray(loader.load("closed_loop")(x, p, k)).ravel())
        for name in X.names:
            if not name.startswith("W_") or name == "W_p":
                assert rel(F[name], xd[name]) <= 1e-12, name


# -- the generated functions agree with each other and with the reference -------------------

@pytest.mark.parametrize("seed", range(30))
def test_closed_loop_is_the_reference_plant_under_the_controller(seed):
    """closed_loop against tests/reference.py's plant driven by the generated controller's u (not against
    full_dynamics: closed_loop is defined as full_dynamics of controller, so that comparison restates it)."""
    x, p, k = problem(seed)
    u = np.asarray(loader.load("controller")(x, p, k)[0]).ravel()
    assert rel(loader.load("closed_loop")(x, p, k), ref.full_dynamics(x, u, p)) <= 1e-10


@pytest.mark.parametrize("seed", range(30))
def test_tension_and_parallel_thrust_match_reference(seed):
    x, p, k = problem(seed)
    _, thrust, mu = loader.load("controller")(x, p, k)
    want = ref.controller(x, p, k)
    assert rel(np.asarray(mu).reshape(3, 3), want["mu"]) <= 1e-10
    xs = X.unpack(x)
    th = np.asarray(thrust).reshape(3, 3)
    for i in range(N_QUAD):
        q = xs[f"q_{i}"]
        assert rel(np.outer(q, q) @ th[i], want["u_par"][i]) <= 1e-10


@pytest.mark.parametrize("seed", range(30))
def test_no_feedforward_matches_reference(seed):
    """closed_loop_no_feedforward against the reference controller with the derivative terms zero."""
    x, p, k = problem(seed)
    want = ref.controller(x, p, k)
    assert rel(loader.load("closed_loop_no_feedforward")(x, p, k), ref.full_dynamics(x, want["u"], p)) <= 1e-10


# -- validity -------------------------------------------------------------------------------

def test_health_reports_singular_commands_and_pushing():
    x, p, k = aligned(0)
    health = loader.load("controller_health")
    min_mu, cond, min_T, mu_norm, tension = (np.asarray(v).ravel() for v in health(x, p, k))
    mu = np.asarray(loader.load("controller")(x, p, k)[2]).reshape(3, 3)
    assert np.allclose(mu_norm, np.linalg.norm(mu, axis=1)) and min_mu[0] == mu_norm.min()
    assert min_T[0] == tension.min() and np.allclose(tension, np.linalg.norm(mu, axis=1), rtol=1e-9)
    # collinear attachment points: A A^T singular, reported as a huge condition number
    ps = P.unpack(p)
    ps["x_2"] = 0.5 * (ps["x_0"] + ps["x_1"])
    cond_bad = np.asarray(health(x, P.pack(ps), k)[1]).ravel()[0]
    assert cond[0] < 1e4 and (not np.isfinite(cond_bad) or cond_bad > 1e12)


def test_health_detects_negative_tension():
    """Vertical cables, level plate, and a target far below: the allocation asks the cables to
    push, and the actual tensions under the controller go negative (a real cable goes slack)."""
    _, p, k = problem(3)
    ps = P.unpack(p)
    for i in range(N_QUAD):  # the plate's centre inside the attachment triangle
        ps[f"x_{i}"] = 0.3 * np.array([np.cos(2 * np.pi * i / 3), np.sin(2 * np.pi * i / 3), 0.0])
    p = P.pack(ps)
    vals = {n: np.zeros(X.field(n).shape) for n in X.names}
    vals["R_p"] = np.eye(3)
    for i in range(N_QUAD):
        vals[f"q_{i}"] = np.array([0.0, 0, 1])
        vals[f"R_{i}"] = np.eye(3)
    ks = K.unpack(k)
    for z_d, sign in ((-50.0, -1), (0.0, 1)):
        ks["z_d"], ks["k6"] = np.array([z_d]), np.array([20.0])
        kk = K.pack(ks)
        thrust = np.asarray(loader.load("controller")(X.pack(vals), p, kk)[1]).reshape(N_QUAD, 3)
        for i in range(N_QUAD):  # thrust realized exactly (quadrotors flipped if need be)
            vals[f"R_{i}"] = attitude_with_axis(thrust[i])
        min_T = np.asarray(loader.load("controller_health")(X.pack(vals), p, kk)[2]).ravel()[0]
        assert np.sign(min_T) == sign


@pytest.mark.parametrize("seed", range(5))
def test_erratum_e_omega(seed):
    """On the desired motion (q_i = q_id, w_i = w_id) the corrected e_w = w + q^2 w_d vanishes;
    the printed e_w = w + q^ w_d does not, so it cannot be a tracking error."""
    x, p, k = aligned(seed)
    w_d = ev("w_d", x, p, k).reshape(3, 3)
    q_d = ev("q_d", x, p, k).reshape(3, 3)
    for i in range(N_QUAD):
        q, w = q_d[i], w_d[i]
        assert abs(q @ w) < 1e-12  # w_d is a cable angular velocity: normal to q_d
        assert np.linalg.norm(w + hat(q) @ hat(q) @ w) <= 1e-12 * (1 + np.linalg.norm(w))
        assert np.linalg.norm(w + hat(q) @ w) > 0.5 * np.linalg.norm(w)
