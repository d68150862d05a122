"""The predictive controller's thrust model (``[mpc] model = "thrust"``): the plan flies the cables itself.

The command model (cablesus/mpc/ocp.py) plans the plate's accelerations and leaves the cables to the paper's
inner loops, whose cable and attitude commands take four derivatives of the plan's command; a realistic
vehicle cannot follow those from a tilted start (docs/vehicles.md, stops 30-32).  Here the plan's model is the
whole translational system -- plate, ball, every cable's direction q_i and its rate w_i, and each quadrotor as
a point mass under its thrust vector F_i -- so the plan knows how fast a cable can turn, and the only loop
below it is the attitude loop (``closed_loop_thrust_signals``: u_i = F_i, du_i = dF_i/dt, ddu_i = 0 exact).
That is the design of Sun et al. 2025 and Li and Loianno 2023 (the cable directions and rates as prediction
states, each vehicle's thrust bound as a constraint), in this project's coordinates.

* **The plan's state**: [x_bp; q_0; w_0; ...; F] (``plan_state``); **its decision**: F's change over a node,
  at a constant rate (F is piecewise linear in time, so its attitude loop's feedforward is exact).
* **The model's rates** are the generated ``full_dynamics`` at a quadrotor attitude whose thrust axis is
  F_i / |F_i| and thrust |F_i| (the translational and cable rates depend on the thrust vector f_i R_i e3
  alone, derive/controller.py's module doc); each cable's tension is the generated ``cable_tension`` there.
  Nothing of the model is restated.
* **Path constraints** (every row one-sided, h >= lh, one slack per kind): each cable's tension within
  tension_min .. tension_max; each |F_i| within the rotors' collective range less ``thrust_headroom`` of it
  (kept for the attitude moments), and within ``tilt_max`` of the vertical; each cable within ``cone`` of
  e3; each pair of quadrotors at least the clearance apart.
* **Cost**: the command model's plate and ball terms, the cables' swing w_i and lean (q_i's horizontal part)
  and F_i, both about the rest state in the known wind (``equilibrium``), and F's rate.  The terminal cost is the
  stage's plate, ball and cable terms times ``TERMINAL_FACTOR``.

The OCP is the shared ``cablesus.mpc.ocp.OCP``, so the real-time iteration (``cablesus.mpc.rti``), its QP and
its compiled linearization are the command model's.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from cablesus.layout import Field, VectorLayout, layouts
from cablesus.layout.so3 import flat, mat
from cablesus.mpc.model import allocation_matrix, generated
from cablesus.mpc.ocp import OCP, REF_SIZE, MPCSettings, default_parameters

E3 = ca.DM([0, 0, 1])
TERMINAL_FACTOR = 10.0
"""The terminal cost's weights over the stage's (measured: the probe of docs/vehicles.md, stop 34)."""
NORM_EPS2 = 1e-9  # N^2: |F_i| smoothed (its Jacobian exists at 0), as the command model's |mu_i|


def thrust_vectors(n: int) -> Field:
    """F: the planned thrust vectors, in the plan's state and after the plant's in the integrated state."""
    return Field("F", (3 * n,), "N", "the planned thrust vectors F_i (inertial), stacked")


def plan_state(n: int) -> VectorLayout:
    """The plan's state: the ball-plate state, each cable's direction and rate, then the thrust vectors F."""
    lay = layouts(n)
    cables = [lay.x.field(name) for i in range(n) for name in (f"q_{i}", f"w_{i}")]
    return VectorLayout("x_thrust_plan", list(lay.x_bp.fields) + cables + [thrust_vectors(n)],
                        "the predictive controller's plan (thrust model): ball-plate state, cables, thrust vectors")


def command_slice(n: int) -> slice:
    """Where F is in the plan's state (last)."""
    X = plan_state(n)
    return X.slice("F")


def thrust_axis(F: ca.SX) -> ca.SX:
    """A rotation whose third column is F / |F| (the first column the e1 of the paper's attitude command): the
    attitude at which a quadrotor's thrust |F| e3 is the vector F."""
    b3 = F / ca.sqrt(ca.sumsqr(F) + NORM_EPS2)
    c1 = ca.DM([1, 0, 0]) - b3 * b3[0]
    b1 = c1 / ca.norm_2(c1)
    return ca.horzcat(b1, ca.cross(b3, b1), b3)


def full_state(n: int, s: ca.SX) -> tuple[ca.SX, ca.SX]:
    """(x, u) of the plant (``layouts(n).x``, ``.u``) for the plan's state s: each quadrotor at ``thrust_axis``
    of its F_i, at rest in rotation, thrust |F_i|, no moment."""
    lay, X = layouts(n), plan_state(n)
    F = s[X.slice("F")]
    values = {f.name: s[X.slice(f.name)] for f in X if f.name != "F"}
    inputs = []
    for i in lay.quadrotors():
        Fi = F[3 * i:3 * i + 3]
        values[f"R_{i}"], values[f"W_{i}"] = flat(thrust_axis(Fi)), ca.SX.zeros(3)
        inputs += [ca.sqrt(ca.sumsqr(Fi) + NORM_EPS2), ca.SX.zeros(3)]
    return ca.vertcat(*[values[f.name] for f in lay.x]), ca.vertcat(*inputs)


def model_rates(n: int) -> ca.Function:
    """``f(s, p) -> (sdot_front, tension)``: the rates of the plan's state before F (x_bp and the cables) under
    the thrust vectors F in s, and each cable's tension (N, positive taut), from the generated plant."""
    lay, X = layouts(n), plan_state(n)
    s, p = ca.SX.sym("s", X.size), ca.SX.sym("p", lay.p.size)
    x, u = full_state(n, s)
    xdot = generated(n, "full_dynamics")(x, u, p)
    front = [f.name for f in X if f.name != "F"]
    rate = ca.vertcat(*[xdot[lay.x.slice(name)] for name in front])
    tension = generated(n, "cable_tension")(x, u, p)
    return ca.Function("mpc_thrust_rates", [s, p], [rate, tension], ["s", "p"], ["sdot", "tension"])


def plan_step(n: int, dt: float, substeps: int = 2) -> ca.Function:
    """``F(s, d, p) -> s_next``: the plan's state over dt while F changes by d at a constant rate (F(t) = F +
    (t / dt) d exactly; the rest by ``substeps`` RK4 steps, each stage at its own F)."""
    X = plan_state(n)
    rates = model_rates(n)
    cs = command_slice(n)
    s, d, p = ca.SX.sym("s", X.size), ca.SX.sym("d", 3 * n), ca.SX.sym("p", rates.size1_in(1))
    h = dt / substeps

    def f(state):
        return ca.vertcat(rates(state, p)[0], d / dt)

    x = s
    for _ in range(substeps):
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    x = ca.vertcat(x[:cs.start], s[cs] + d)  # F exactly (RK4 integrates its constant rate exactly too)
    return ca.Function("mpc_thrust_step", [s, d, p], [ca.cse(x)], ["s", "d", "p"], ["s_next"])


def step_jacobian(n: int, dt: float) -> ca.Function:
    """``(A, B)(s, w, p)``: the sensitivities of ``plan_step`` over dt with the model's Jacobian J = d sdot/ds
    frozen at the node's midpoint (an Euler half step from its start, under its rate d / dt), A = I + X + X^2 / 2
    and B = (I + X / 2) G with X = dt J and G the rate's input map: the exponential of the frozen linear system to
    second order.  The exact derivatives of the RK4 step chain the Jacobians of its eight stages through dense
    products (1.8 million instructions: gcc fails on them); these take one sparse product.  Measured on 40
    random states (any plate attitude, W_p ~ N(0, 1) rad/s, cables within about 15 degrees of e3,
    tests/test_thrust_model.py): max |A - A_exact| is a median 7 % and at most 21 % of max |A|, for B 1.4 %
    and 3.6 %; frozen at the node's start instead, up to 54 %.  The RTI's gaps stay the exact step's, so a plan
    whose gaps close solves the exact dynamics; only the QP's Jacobian is inexact (an RTI with approximate
    sensitivities)."""
    X = plan_state(n)
    rates = model_rates(n)
    cs = command_slice(n)
    s, w, p = ca.SX.sym("s", X.size), ca.SX.sym("w", 3 * n + n_slacks()), ca.SX.sym("p", rates.size1_in(1))
    mid = s + dt / 2 * ca.vertcat(rates(s, p)[0], w[:3 * n] / dt)
    m = ca.SX.sym("m", X.size)
    jac = ca.Function("J", [m, p], [ca.jacobian(rates(m, p)[0], m)])
    J = ca.vertcat(jac(mid, p), ca.SX.zeros(3 * n, X.size)) * dt
    eye = ca.SX.eye(X.size)
    A = eye + J + ca.mtimes(J, J) / 2
    B = ca.horzcat((eye + J / 2)[:, cs], ca.SX.zeros(X.size, n_slacks()))
    return ca.Function("mpc_thrust_step_jac", [s, w, p], ca.cse([A, B]), ["x_plan", "w", "p"], ["A", "B"])


def hover_thrust(n: int, p: np.ndarray) -> np.ndarray:
    """Each quadrotor's thrust vector (3N) at hover with the plate level: its weight plus its cable's share of
    the plate's and the ball's weight (the minimum-norm static tensions)."""
    P = layouts(n).p.unpack(np.asarray(p, float))
    g = float(P["g"][0]) if np.ndim(P["g"]) else float(P["g"])
    A = allocation_matrix(n, p)
    load = (float(np.ravel(P["m_p"])[0]) + float(np.ravel(P["m_b"])[0])) * g
    lam = A.T @ np.linalg.solve(A @ A.T, np.r_[0.0, 0.0, load, 0.0, 0.0, 0.0])
    return np.concatenate([lam[3 * i:3 * i + 3] + float(np.ravel(P[f"m_{i}"])[0]) * g * np.r_[0, 0, 1]
                           for i in range(n)])


def equilibrium(n: int, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F_eq (3N), q_eq (3N)): the thrust vectors and cable directions that hold the plan's model at rest with
    the plate level and the ball at its centre in p's wind (its drag on every body), nearest to the hover
    share and the vertical (an ipopt solve of 6N unknowns, once per OCP).  In still air it is ``hover_thrust``
    with vertical cables; in a wind the cables lean and the thrusts lean against the drag, so a cost about it
    leaves no steady offset."""
    X, lay = plan_state(n), layouts(n)
    q, F = ca.SX.sym("q", 3 * n), ca.SX.sym("F", 3 * n)
    rest = {name: ca.DM(np.ravel(value)) for name, value in lay.x_bp.unpack(lay.x_bp.pack(
        o_p=np.zeros(3), v_p=np.zeros(3), R_p=np.eye(3), W_p=np.zeros(3), r_b=np.zeros(2), v_b=np.zeros(2))).items()}
    parts = []
    for f in X:
        if f.name == "F":
            parts.append(F)
        elif f.name.startswith("q_"):
            i = int(f.name[2:])
            parts.append(q[3 * i:3 * i + 3])
        elif f.name.startswith("w_"):
            parts.append(ca.SX.zeros(3))
        else:
            parts.append(rest[f.name])
    s = ca.vertcat(*parts)
    rate = model_rates(n)(s, ca.DM(p))[0]
    # every acceleration 0: the plate's and the ball's, and each cable's across it (its x, y: dw_i . q_i = 0 holds
    # by the model, so the third is not an equation of its own)
    accelerations = [rate[X.slice(name)] for name in ("v_p", "W_p", "v_b")]
    accelerations += [rate[X.slice(f"w_{i}")][:2] for i in range(n)]
    F_hover = hover_thrust(n, p)
    up = np.tile([0.0, 0.0, 1.0], n)
    g = ca.vertcat(*accelerations, *[ca.sumsqr(q[3 * i:3 * i + 3]) - 1 for i in range(n)])
    solver = ca.nlpsol("equilibrium", "ipopt", {"x": ca.vertcat(q, F), "g": g,
                                                "f": ca.sumsqr(F - F_hover) + ca.sumsqr(q - up)},
                       {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-12})
    sol = solver(x0=np.r_[up, F_hover], lbg=0.0, ubg=0.0)
    z = np.asarray(sol["x"]).ravel()
    if not solver.stats()["success"] or np.abs(np.asarray(sol["g"])).max() > 1e-8:
        raise ValueError("the thrust model has no rest state with the plate level in this wind")
    return z[3 * n:], z[:3 * n]


def thrust_range(n: int, p: np.ndarray, s: MPCSettings) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) per quadrotor of |F_i| the plan allows: with rotors the collective range 4 thrust_min_i ..
    4 thrust_max_i less ``thrust_headroom`` of it at each end; ideal actuators: 10 % of the hover thrust and up."""
    P = layouts(n).p.unpack(np.asarray(p, float))
    hover = np.linalg.norm(hover_thrust(n, p).reshape(n, 3), axis=1)
    if not s.thrust:
        return 0.1 * hover, np.full(n, np.inf)
    lo = np.array([4 * float(np.ravel(P[f"thrust_min_{i}"])[0]) for i in range(n)])
    hi = np.array([4 * float(np.ravel(P[f"thrust_max_{i}"])[0]) for i in range(n)])
    margin = s.thrust_headroom * (hi - lo)
    return lo + margin, hi - margin


def path_constraints(n: int, s: MPCSettings, p_nominal: np.ndarray) -> tuple[ca.Function, np.ndarray, dict]:
    """``h(s, w, p) -> h`` with its lower bounds lh (h >= lh, module doc) and where each kind's rows are:
    tensions (2N: t_i, -t_i), thrusts (3N: |F_i|, -|F_i|, F_i . e3 - cos(tilt_max) |F_i|), cones (N: q_i . e3 -
    cos(cone)), clearance (one per pair)."""
    lay, X = layouts(n), plan_state(n)
    P = lay.p
    nw = 3 * n + n_slacks()
    x, w, p = ca.SX.sym("s", X.size), ca.SX.sym("w", nw), ca.SX.sym("p", P.size)
    tension = model_rates(n)(x, p)[1]
    F = x[X.slice("F")]
    norms = [ca.sqrt(ca.sumsqr(F[3 * i:3 * i + 3]) + NORM_EPS2) for i in range(n)]
    ctilt = float(np.cos(np.radians(s.tilt_max)))
    tilt = [F[3 * i + 2] - ctilt * norms[i] for i in range(n)]
    cone = [x[X.slice(f"q_{i}")][2] - float(np.cos(np.radians(s.cone_deg))) for i in range(n)]
    R = mat(x[X.slice("R_p")])
    quad = [ca.mtimes(R, p[P.slice(f"x_{i}")]) + p[P.slice(f"l_{i}")] * x[X.slice(f"q_{i}")] for i in range(n)]
    pairs = [ca.sqrt(ca.sumsqr(quad[i] - quad[j]) + 1e-12) for i in range(n) for j in range(i + 1, n)]
    h = ca.vertcat(tension, -tension, *norms, *[-v for v in norms], *tilt, *cone, *pairs)
    lo, hi = thrust_range(n, p_nominal, s)
    npairs = len(pairs)
    lh = np.r_[np.full(n, s.tension_min), np.full(n, -s.tension_max), lo, -hi, np.zeros(n), np.zeros(n),
               np.full(npairs, s.clearance)]
    rows = {"tension": slice(0, 2 * n), "thrust": slice(2 * n, 5 * n), "cone": slice(5 * n, 6 * n),
            "clearance": slice(6 * n, 6 * n + npairs)}
    fn = ca.Function("mpc_thrust_path", [x, w, p], [ca.cse(h)], ["x_plan", "w", "p"], ["h"])
    return fn, lh, rows


def n_slacks() -> int:
    """One slack per kind of path constraint: tensions, thrusts, cones, clearance."""
    return 4


def slack_columns(rows: dict, nh: int) -> np.ndarray:
    """S (rows of h x 4): each slack relaxes its kind's rows by one of their units per unit (1 N, 1 N, 0.1 of
    cos, 0.1 m)."""
    S = np.zeros((nh, n_slacks()))
    for j, (kind, unit) in enumerate((("tension", 1.0), ("thrust", 1.0), ("cone", 0.1), ("clearance", 0.1))):
        S[rows[kind], j] = unit
    return S


def stage_residual(n: int, s: MPCSettings, rest: tuple[np.ndarray, np.ndarray]) -> ca.Function:
    """``r(s, w, ref) -> res``: the Gauss-Newton stage residual (|res|^2 / 2 per node): the command model's
    plate and ball terms (position, velocity, tilt, yaw, W_p, r_b, v_b), each cable's swing w_i and lean
    (q_i's x, y about the rest state's, ``equilibrium``), F about the rest state's and F's rate d / dt_node."""
    X = plan_state(n)
    x, w, ref = ca.SX.sym("s", X.size), ca.SX.sym("w", 3 * n + n_slacks()), ca.SX.sym("ref", REF_SIZE)
    return ca.Function("mpc_thrust_residual", [x, w, ref],
                       [ca.vertcat(_state_terms(n, s, x, ref, rest[1]), np.sqrt(s.w_F) * (x[X.slice("F")] - rest[0]),
                                   np.sqrt(s.w_dF) / s.dt_node * w[:3 * n])],
                       ["x_plan", "w", "ref"], ["res"])


def _state_terms(n: int, s: MPCSettings, x: ca.SX, ref: ca.SX, q_rest: np.ndarray) -> ca.SX:
    X = plan_state(n)
    R = mat(x[X.slice("R_p")])
    sq = np.sqrt
    cables = [v for i in range(n) for v in (sq(s.w_swing) * x[X.slice(f"w_{i}")],
                                            sq(s.w_lean) * (x[X.slice(f"q_{i}")][:2] - q_rest[3 * i:3 * i + 2]))]
    return ca.vertcat(sq(np.array(s.w_pos)) * (x[X.slice("o_p")] - ref[0:3]),
                      sq(np.array(s.w_vel)) * (x[X.slice("v_p")] - ref[3:6]),
                      sq(s.w_tilt) * (R[2, :].T - E3), sq(s.w_yaw) * (R[:, 0] - ca.DM([1, 0, 0])),
                      sq(s.w_W) * x[X.slice("W_p")], sq(s.w_rb) * x[X.slice("r_b")], sq(s.w_vb) * x[X.slice("v_b")],
                      *cables)


def terminal_residual(n: int, s: MPCSettings, q_rest: np.ndarray) -> ca.Function:
    """``t(s, ref) -> t``: the stage's state terms times sqrt(TERMINAL_FACTOR), and the upright term of the
    command model (``MPCSettings.w_upright``: the upside-down plate is no minimum)."""
    X = plan_state(n)
    x, ref = ca.SX.sym("s", X.size), ca.SX.sym("ref", REF_SIZE)
    R = mat(x[X.slice("R_p")])
    return ca.Function("mpc_thrust_terminal", [x, ref],
                       [ca.vertcat(np.sqrt(TERMINAL_FACTOR) * _state_terms(n, s, x, ref, q_rest),
                                   np.sqrt(s.w_upright) * (1 - R[2, 2]))], ["x_plan", "ref"], ["t"])


def tension_vectors(n: int) -> ca.Function:
    """``mu(front, F, p) -> mu (3N)``: each cable's force on the plate, t_i q_i, at the plan's state."""
    X = plan_state(n)
    cs = command_slice(n)
    front, F, p = ca.SX.sym("front", cs.start), ca.SX.sym("F", 3 * n), ca.SX.sym("p", layouts(n).p.size)
    s = ca.vertcat(front, F)
    t = model_rates(n)(s, p)[1]
    mu = ca.vertcat(*[t[i] * s[X.slice(f"q_{i}")] for i in range(n)])
    return ca.Function("mpc_thrust_tensions", [front, F, p], [mu], ["x_front", "c", "p"], ["mu"])


def planned_tensions(n: int, x: np.ndarray, F: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(records x 3N): each cable's force on the plate t_i q_i in the plan's model, at each record's plant state x
    (rows, ``layouts(n).x``) under the thrust vectors F in force there (rows): what the trajectory file's
    ``tension`` holds for a thrust plan (the attitude loops' tracking error is all that separates it from the
    actual tensions)."""
    lay, X = layouts(n), plan_state(n)
    x, F = np.atleast_2d(x), np.atleast_2d(F)
    front = np.hstack([x[:, lay.x.slice(f.name)] for f in X if f.name != "F"])
    if not len(front):
        return np.zeros((0, 3 * n))
    return np.asarray(tension_vectors(n).map(len(front))(front.T, F.T, p)).T


def build_ocp(n: int, settings: MPCSettings, p_nominal: np.ndarray | None = None) -> OCP:
    """The thrust model's OCP for n quadrotors (module doc), in the shared ``OCP``: its command is F, its
    decision w = [F's change over a node; slacks]."""
    s = settings
    lay = layouts(n)
    p_nominal = np.asarray(default_parameters(n) if p_nominal is None else p_nominal, float).reshape(-1)
    X = plan_state(n)
    h, lh, rows = path_constraints(n, s, p_nominal)
    F_hover = hover_thrust(n, p_nominal)
    rest = equilibrium(n, p_nominal)
    nc = 3 * n
    bound = 4 * float(max(np.abs(F_hover).max(), 1.0)) * np.ones(nc)
    if s.thrust:
        bound = np.full(nc, float(thrust_range(n, p_nominal, s)[1].max()))
    rate = s.dt_node * s.thrust_rate
    xs, w, ps = ca.SX.sym("s", X.size), ca.SX.sym("w", nc + n_slacks()), ca.SX.sym("p", lay.p.size)
    step = ca.Function("mpc_plan_step", [xs, w, ps], [plan_step(n, s.dt_node)(xs, w[:nc], ps)],
                       ["x_plan", "w", "p"], ["x_next"])
    return OCP(n, s, np.zeros((nc, 0)), np.eye(0), X, step, tension_vectors(n), h, lh,
               slack_columns(rows, lh.size), -bound, bound,
               np.r_[np.full(nc, -rate), np.zeros(n_slacks())], np.r_[np.full(nc, rate), np.full(n_slacks(), np.inf)],
               stage_residual(n, s, rest), terminal_residual(n, s, rest[1]), X.size, nc + n_slacks(), lay.p.size,
               command_slice(n), slice(0, 0), rows["clearance"], step_jacobian(n, s.dt_node))


def plan_start(n: int, x: np.ndarray, F: np.ndarray) -> np.ndarray:
    """The plan's state at the plant's state x (``layouts(n).x``) and the thrust vectors F in force."""
    lay, X = layouts(n), plan_state(n)
    x = np.asarray(x, float)
    return np.concatenate([x[lay.x.slice(f.name)] for f in X if f.name != "F"] + [np.asarray(F, float)])
