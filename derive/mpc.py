"""Nonlinear MPC of the ball-plate system over the ideal-PFL model: OCP pieces, an RTI solver, an ipopt baseline.

Why this shape
--------------
The inner loops (``derive.controller``) realize any desired plate acceleration
``U = [U1 (inertial, m/s^2); U2 (body, rad/s^2)]`` as long as the cables carry
the desired tensions mu_i.  So the prediction model is the *ideal-PFL* model

    ddot o_p = U1,  dot W_p = U2,  dot R_p = R_p hat(W_p),
    dot r_b = v_b,  ddot r_b = -M11^{-1} (N1 + M12 U),

whose only nonlinearity is the ball (through the plate's attitude and rates)
and the rotation.  The decision input per node is

    w = [U (6); z (3N - 6)],

z the coordinates of the internal (null-space) tensions: they change no wrench
on the plate, hence not the prediction, but they enter the tension limits,
which are what the MPC is really for.  The desired tensions match
``ControllerBuilder.pfl`` (module doc of ``derive.controller``):

    wrench = N2 - M12^T M11^{-1} N1 + (M22 - M12^T M11^{-1} M12) U,
    lam = A^T (A A^T)^{-1} [R_p^T F; tau] + N_A(p) B0 z,     mu_i = R_p lam_i,

with N_A = I - A^T (A A^T)^{-1} A.  ``B0`` is an orthonormal basis of null(A)
at the *nominal* parameters given to the builder; the projector ``N_A(p)``
keeps ``N_A(p) B0 z`` exactly in the null space for whatever ``p`` the function
is called with (so a changed p can never leak a wrench), while for the nominal
attachments it is B0 itself (3N - 6 inputs, no redundant directions).

Solver
------
Converged interior-point solves take seconds to tens of ms here and do not warm start, so the sample
step is a real-time iteration (Diehl's RTI, as acados SQP-RTI): each sample linearizes the OCP along
the previous plan shifted by one sample, solves the resulting structured QP once (HPIPM, Riccati-based
IPM, in the ``[x0 u0 x1 u1 ...]`` / ``[gap0 con0 gap1 con1 ...]`` layout its CasADi interface requires)
and takes the full step.  The QP's state steps are in 16 local coordinates (3 per rotation,
``tangent_maps``), not the 22 entries of x_bp.  The cost is Gauss-Newton least squares (QP Hessian
J^T J) plus a Levenberg-Marquardt proximal term on the input step (``lm_w``), without which the RTI
thrashes from the paper's initial state.  The sample step is three calls (``RTI``): a CasADi Function
that shifts, linearizes (JIT-compiled per-node SX function) and assembles the QP, the CasADi conic,
and a CasADi Function that applies the step.

Nodes and grids: the OCP has ``nodes`` intervals of ``dt_node`` (coarser than
the 20 ms sample is allowed); the warm start shifts the plan by ``shift`` node
fractions (ts / dt_node) with linear interpolation.

Terminal cost: the discrete LQR cost-to-go (DARE) of the linearization at
hover, in yaw-free local coordinates (position and velocity errors in the
plate's frame, tilt, W_p, ball), so the cost is invariant to the yaw the
plate happens to have (yaw is not regulated, only its rate).

Every function built here is a plain CasADi Function of documented inputs
(SX for the model pieces, MX for the assembled step) that ``.save`` and code
generation accept; the QP solver is a separate CasADi conic.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache

import casadi as ca
import numpy as np

from cablesus.layout import layouts
from derive.so3 import flat, hat, mat

E3 = ca.DM([0, 0, 1])


# ----------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class MPCSettings:
    """Every tunable of the OCP and its solver (SI units; weights are per node, on squared errors).

    Defaults are what ``tools/mpc_probe.py`` measured to meet the project's goals (see its report).
    """

    dt_node: float = 0.05
    """Length of one OCP interval (s).  Coarser than the 20 ms sample keeps the QP small."""
    nodes: int = 24
    """Number of OCP intervals: horizon = nodes * dt_node."""
    substeps: int = 1
    """RK4 steps per interval in the prediction."""
    ts: float = 0.02
    """Sample time of the controller (s): the warm start shifts by ts / dt_node nodes."""
    # path constraints
    tension_min: float = 0.5
    tension_max: float = 30.0
    cone_deg: float = 45.0
    """Half-angle of the cone about e3 each mu_i must lie in (quadrotors above the plate, apart)."""
    clearance: float = 0.0
    """Smallest distance (m) between any two quadrotors, placed at x_i + l_i mu_i / |mu_i| (0: none)."""
    U1_max: float = 8.0
    """|U1_j| bound (m/s^2): below g, so the commanded fall is never free fall; far above what the tasks need."""
    U2_max: float = 40.0
    """|U2_j| bound (rad/s^2): the plate's inertia is small, this keeps the attitude plan smooth."""
    z_max: float = 20.0
    """|z_j| bound (N) on the internal-tension coordinates."""
    # Gauss-Newton cost weights (diagonal, per node)
    w_pos: tuple[float, float, float] = (6.0, 6.0, 20.0)
    w_vel: tuple[float, float, float] = (1.0, 1.0, 2.0)
    w_tilt: float = 10.0
    w_yaw: float = 1.0
    """On R_p e1 - e1: the plate's yaw is held at 0 (the terminal cost leaves yaw out: it decouples at hover)."""
    w_W: float = 0.3
    w_rb: float = 30.0
    w_vb: float = 3.0
    w_U1: float = 0.05
    w_U2: float = 0.002
    w_z: float = 1e-3
    lm_x: float = 0.0
    """Levenberg-Marquardt weight on the QP's state step |dx|^2 (per node)."""
    lm_w: float = 5.0
    """Levenberg-Marquardt weight on the QP's input step |dw|^2: a proximal term that keeps one RTI
    from jumping further than its linearization holds (it vanishes at a converged plan, so it changes
    no fixed point).  Without it the GN-RTI thrashes (|step| ~ 20 per sample) from the paper's initial state
    and the applied tensions leave the cone for 0.8 s (measured; 5 keeps every applied mu_i within 45.1 deg)."""
    terminal_scale: float = 1.0
    """Multiplies the DARE cost-to-go (1 = the LQR cost of the same stage weights)."""
    # QP solver
    qp_solver: str = "hpipm"
    qp_options: dict = field(default_factory=dict)

    @property
    def horizon(self) -> float:
        return self.nodes * self.dt_node


DEFAULT_HPIPM = {"hpipm": {"mode": "speed_abs", "iter_max": 30}, "error_on_fail": False}
"""HPIPM's 'speed_abs' mode (absolute tolerances): 'speed', 'balance' and 'robust' hit 30-100 iterations
on the first QP from the paper's state without meeting their relative tolerances (measured), speed_abs
converges in 13; in closed loop 2-3 iterations (median), at most ~18."""


# ----------------------------------------------------------------------------- model pieces
def _ldl(A, b):
    from derive.to_casadi import ldl_solve

    return ldl_solve(A, b)


@cache
def ball_plate_blocks(n: int) -> ca.Function:
    """The derived ``ball_plate_blocks(x_bp, p) -> (M11, M12, M22, N1, N2)`` for n quadrotors.

    Read from the family's ``.casadi`` (generated/ for the paper's N = 3) when its input sizes match
    ``layouts(n)``; otherwise derived afresh (``derive.plant``, 10-20 s), so a grown parameter layout is
    never read through a stale file.
    """
    lay = layouts(n)
    try:
        from cablesus.family import family_dir

        path = family_dir(n) / "ball_plate_blocks.casadi"
        if path.exists():
            f = ca.Function.load(str(path))
            if f.is_a("SXFunction") and f.size1_in(0) == lay.x_bp.size and f.size1_in(1) == lay.p.size:
                return f
    except Exception:  # noqa: BLE001 -- any trouble with the cache: derive
        pass
    from derive.plant import plant_functions

    return plant_functions(n)["ball_plate_blocks"]


def n_internal(n: int) -> int:
    """Number of internal-tension coordinates z: dim null(A) = 3N - 6."""
    return 3 * n - 6


def n_input(n: int) -> int:
    """Size of the decision input w = [U (6); z (3N - 6)]."""
    return 6 + n_internal(n)


def allocation_matrix(n: int, p) -> ca.SX:
    """A = [I ... I; hat(x_0) ... hat(x_{N-1})] (6 x 3N), x_i the attachments (plate frame) read from p."""
    P = layouts(n).p
    top = ca.horzcat(*[ca.SX.eye(3)] * n)
    bottom = ca.horzcat(*[hat(p[P.slice(f"x_{i}")]) for i in range(n)])
    return ca.vertcat(top, bottom)


def null_basis(n: int, p_nominal: np.ndarray) -> np.ndarray:
    """Orthonormal basis (3N x (3N-6)) of null(A) at the nominal attachments (SVD)."""
    A = np.array(ca.Function("A", [s := ca.SX.sym("p", layouts(n).p.size)], [allocation_matrix(n, s)])(p_nominal))
    _, sv, Vt = np.linalg.svd(A)
    if sv[-1] < 1e-9 * sv[0]:
        raise ValueError("A A^T is singular: the attachments cannot hold the plate's attitude")
    return Vt[6:].T.copy()


def pfl_terms(n: int, x_bp, U, p, blocks: ca.Function | None = None) -> tuple:
    """(wrench, rddot) of the ideal PFL: wrench = c + S U on the plate, rddot the ball's acceleration."""
    M11, M12, M22, N1, N2 = (blocks or ball_plate_blocks(n))(x_bp, p)
    a = _ldl(M11, N1)
    Bm = _ldl(M11, M12)
    wrench = N2 - ca.mtimes(M12.T, a) + ca.mtimes(M22 - ca.mtimes(M12.T, Bm), U)
    rddot = -(a + ca.mtimes(Bm, U))
    return wrench, rddot


def _model_xdot(n: int, x, U, p, blocks: ca.Function | None = None):
    X = layouts(n).x_bp
    _, rddot = pfl_terms(n, x, U, p, blocks)
    parts = {"o_p": x[X.slice("v_p")], "v_p": U[:3],
             "R_p": flat(ca.mtimes(mat(x[X.slice("R_p")]), hat(x[X.slice("W_p")]))),
             "W_p": U[3:], "r_b": x[X.slice("v_b")], "v_b": rddot}
    return ca.vertcat(*[parts[name] for name in X.names])


PAIR_EPS2, NORM_EPS2 = 1e-12, 1e-9
"""m^2 and N^2: the smoothing of the pair distances and of |mu_i| (their Jacobians exist everywhere)."""


def model_functions(n: int, blocks: ca.Function) -> dict[str, ca.Function]:
    """The predictive controller's model functions of the generated family (docs/transport.md), from the
    derived ``ball_plate_blocks``; ``derive.generate`` writes them into generated/ (C unit ``mpc``).

    * ``mpc_prediction_step(x_bp, U, p, dt) -> x_next``: one RK4 step of dt of the ideal-PFL ball-plate
      model (ddot o_p = U1, dot W_p = U2, ddot r_b = -M11^{-1}(N1 + M12 U)), U held;
    * ``mpc_prediction_step_jac(x_bp, U, p, dt) -> A, B``: its Jacobians in x_bp (22 x 22) and U (22 x 6);
    * ``mpc_tensions(x_bp, U, lam_null, p) -> mu``: the desired tensions of the PFL (``ControllerBuilder.pfl``:
      minimum norm) plus lam_null (plate frame, 3N) projected on null(A(p)), inertial, 3N;
    * ``mpc_path_constraints(x_bp, U, lam_null, p, cos_cone) -> h``: per cable |mu_i|, then
      mu_i . e3 - cos_cone |mu_i| (>= 0 inside the cone), then for each pair i < j the distance of the
      quadrotors placed at x_i + l_i mu_i / |mu_i| (relative to o_p);
    * ``mpc_path_constraints_jac(...) -> H_x, H_U, H_lam``: its Jacobians.
    """
    lay = layouts(n)
    X, P = lay.x_bp, lay.p
    x, U, p = ca.SX.sym("x_bp", X.size), ca.SX.sym("U", 6), ca.SX.sym("p", P.size)
    lam_null, dt, cc = ca.SX.sym("lam_null", 3 * n), ca.SX.sym("dt"), ca.SX.sym("cos_cone")
    f = ca.Function("f", [x, U, p], [_model_xdot(n, x, U, p, blocks)])
    k1 = f(x, U, p)
    k2 = f(x + dt / 2 * k1, U, p)
    k3 = f(x + dt / 2 * k2, U, p)
    k4 = f(x + dt * k3, U, p)
    x_next = ca.cse(x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4))
    R = mat(x[X.slice("R_p")])
    wrench, _ = pfl_terms(n, x, U, p, blocks)
    A = allocation_matrix(n, p)
    AAt = ca.mtimes(A, A.T)
    lam = ca.mtimes(A.T, _ldl(AAt, ca.vertcat(ca.mtimes(R.T, wrench[:3]), wrench[3:])))
    lam = lam + lam_null - ca.mtimes(A.T, _ldl(AAt, ca.mtimes(A, lam_null)))
    mu = ca.vertcat(*[ca.mtimes(R, lam[3 * i:3 * i + 3]) for i in range(n)])
    norms = [ca.sqrt(ca.sumsqr(mu[3 * i:3 * i + 3]) + NORM_EPS2) for i in range(n)]
    cone = [mu[3 * i + 2] - cc * norms[i] for i in range(n)]
    quad = [ca.mtimes(R, p[P.slice(f"x_{i}")]) + p[P.slice(f"l_{i}")] * mu[3 * i:3 * i + 3] / norms[i]
            for i in range(n)]
    pairs = [ca.sqrt(ca.sumsqr(quad[i] - quad[j]) + PAIR_EPS2) for i in range(n) for j in range(i + 1, n)]
    h = ca.cse(ca.vertcat(*norms, *cone, *pairs))
    ins = [x, U, lam_null, p, cc]
    names = ["x_bp", "U", "lam_null", "p", "cos_cone"]
    return {
        "mpc_prediction_step": ca.Function("mpc_prediction_step", [x, U, p, dt], [x_next],
                                           ["x_bp", "U", "p", "dt"], ["x_next"]),
        "mpc_prediction_step_jac": ca.Function("mpc_prediction_step_jac", [x, U, p, dt],
                                               ca.cse([ca.densify(ca.jacobian(x_next, x)),
                                                       ca.densify(ca.jacobian(x_next, U))]),
                                               ["x_bp", "U", "p", "dt"], ["A", "B"]),
        "mpc_tensions": ca.Function("mpc_tensions", [x, U, lam_null, p], [ca.cse(mu)],
                                    ["x_bp", "U", "lam_null", "p"], ["mu"]),
        "mpc_path_constraints": ca.Function("mpc_path_constraints", ins, [h], names, ["h"]),
        "mpc_path_constraints_jac": ca.Function("mpc_path_constraints_jac", ins,
                                                ca.cse([ca.densify(ca.jacobian(h, v)) for v in (x, U, lam_null)]),
                                                names, ["H_x", "H_U", "H_lam"]),
    }


def generated(n: int, name: str) -> ca.Function:
    """One of ``model_functions``, as the generated family for n holds it (its ``.casadi``, an SX function)."""
    from cablesus import loader
    from cablesus.family import family_of

    return loader.load(name, "casadi", family=family_of(n))


def prediction_model(n: int) -> ca.Function:
    """``f(x_bp, w, p) -> xdot``: the ideal-PFL model (module doc); z (w[6:]) does not enter it."""
    lay = layouts(n)
    x, w, p = ca.SX.sym("x_bp", lay.x_bp.size), ca.SX.sym("w", n_input(n)), ca.SX.sym("p", lay.p.size)
    return ca.Function("mpc_model", [x, w, p], [ca.cse(_model_xdot(n, x, w[:6], p))], ["x_bp", "w", "p"], ["xdot"])


def prediction_step(n: int, dt: float, substeps: int = 1) -> ca.Function:
    """``F(x_bp, w, p) -> x_next``: ``substeps`` steps of the generated ``mpc_prediction_step`` over dt."""
    step = generated(n, "mpc_prediction_step")
    lay = layouts(n)
    x, w, p = ca.SX.sym("x_bp", lay.x_bp.size), ca.SX.sym("w", n_input(n)), ca.SX.sym("p", lay.p.size)
    xk = x
    for _ in range(substeps):
        xk = step(xk, w[:6], p, dt / substeps)
    return ca.Function("mpc_step", [x, w, p], [xk], ["x_bp", "w", "p"], ["x_next"])


def tensions(n: int, B0: np.ndarray) -> ca.Function:
    """``mu(x_bp, w, p) -> mu (3N)``: the generated ``mpc_tensions`` with lam_null = B0 z (z = w[6:]).

    Identical to ``ControllerBuilder.pfl`` for z = 0 (minimum-norm tensions).
    """
    lay = layouts(n)
    x, w, p = ca.SX.sym("x_bp", lay.x_bp.size), ca.SX.sym("w", n_input(n)), ca.SX.sym("p", lay.p.size)
    mu = generated(n, "mpc_tensions")(x, w[:6], ca.mtimes(ca.DM(B0), w[6:]), p)
    return ca.Function("mpc_tensions_of_w", [x, w, p], [mu], ["x_bp", "w", "p"], ["mu"])


def tension_constraints(n: int, B0: np.ndarray, settings: MPCSettings) -> tuple[ca.Function, np.ndarray, np.ndarray]:
    """``h(x_bp, w, p) -> h`` with bounds (lh, uh): lh <= h <= uh is the path constraint of every node.

    The generated ``mpc_path_constraints`` with lam_null = B0 z: |mu_i| in [tension_min, tension_max], each
    mu_i inside the cone of half-angle ``cone_deg`` about e3, and for every pair the distance of the
    quadrotors placed along the desired tensions >= ``clearance``.  Written in |mu| (not |mu|^2) the
    constraints are nearly linear in w.
    """
    lay = layouts(n)
    x, w, p = ca.SX.sym("x_bp", lay.x_bp.size), ca.SX.sym("w", n_input(n)), ca.SX.sym("p", lay.p.size)
    cth = float(np.cos(np.radians(settings.cone_deg)))
    h = generated(n, "mpc_path_constraints")(x, w[:6], ca.mtimes(ca.DM(B0), w[6:]), p, cth)
    pairs = n * (n - 1) // 2
    lh = np.r_[np.full(n, settings.tension_min), np.zeros(n), np.full(pairs, settings.clearance)]
    uh = np.r_[np.full(n, settings.tension_max), np.full(n, np.inf), np.full(pairs, np.inf)]
    return ca.Function("mpc_tension_constraints", [x, w, p], [h], ["x_bp", "w", "p"], ["h"]), lh, uh


def input_bounds(n: int, settings: MPCSettings) -> tuple[np.ndarray, np.ndarray]:
    """Box bounds on w = [U1; U2; z]."""
    ub = np.r_[np.full(3, settings.U1_max), np.full(3, settings.U2_max), np.full(n_internal(n), settings.z_max)]
    return -ub, ub


REF_SIZE = 9
"""A reference node is [o_ref (3), v_ref (3), a_ref (3)], inertial; a_ref is U1's feedforward."""


def stage_residual(n: int, s: MPCSettings) -> ca.Function:
    """``r(x_bp, w, ref) -> r``: the Gauss-Newton stage residual; the stage cost is |r|^2 / 2.

    Entries (each scaled by sqrt(weight)): o_p - o_ref, v_p - v_ref, R_p^T e3 - e3 (tilt, yaw-free),
    R_p e1 - e1 (the plate's first axis to e1: yaw held, with a cost 2 - 2 cos of that axis' angle, whose
    only minimum is 0), W_p, r_b, v_b, U1 - a_ref, U2, z.
    """
    lay = layouts(n)
    X = lay.x_bp
    x, w, ref = ca.SX.sym("x_bp", X.size), ca.SX.sym("w", n_input(n)), ca.SX.sym("ref", REF_SIZE)
    R = mat(x[X.slice("R_p")])
    sq = np.sqrt
    r = ca.vertcat(
        sq(np.array(s.w_pos)) * (x[X.slice("o_p")] - ref[0:3]),
        sq(np.array(s.w_vel)) * (x[X.slice("v_p")] - ref[3:6]),
        sq(s.w_tilt) * (R[2, :].T - E3),
        sq(s.w_yaw) * (R[:, 0] - ca.DM([1, 0, 0])),
        sq(s.w_W) * x[X.slice("W_p")],
        sq(s.w_rb) * x[X.slice("r_b")],
        sq(s.w_vb) * x[X.slice("v_b")],
        sq(s.w_U1) * (w[0:3] - ref[6:9]),
        sq(s.w_U2) * w[3:6],
        sq(s.w_z) * w[6:],
    )
    return ca.Function("mpc_stage_residual", [x, w, ref], [r], ["x_bp", "w", "ref"], ["r"])


def terminal_error(n: int) -> ca.Function:
    """``e(x_bp, ref) -> e (15)``: the yaw-free local error the DARE cost is written in.

    e = [R^T (o_p - o_ref), R^T (v_p - v_ref), tilt (R[2,1], -R[2,0]), W_p, r_b, v_b]: at yaw 0 and near
    hover it is the tangent coordinates; rotating position and velocity into the plate's frame makes the
    LQR cross terms (position <-> tilt <-> ball) valid at any yaw.
    """
    X = layouts(n).x_bp
    x, ref = ca.SX.sym("x_bp", X.size), ca.SX.sym("ref", REF_SIZE)
    R = mat(x[X.slice("R_p")])
    e = ca.vertcat(ca.mtimes(R.T, x[X.slice("o_p")] - ref[0:3]), ca.mtimes(R.T, x[X.slice("v_p")] - ref[3:6]),
                   R[2, 1], -R[2, 0], x[X.slice("W_p")], x[X.slice("r_b")], x[X.slice("v_b")])
    return ca.Function("mpc_terminal_error", [x, ref], [e], ["x_bp", "ref"], ["e"])


def hover_state(n: int) -> np.ndarray:
    X = layouts(n).x_bp
    return X.pack(o_p=np.zeros(3), v_p=np.zeros(3), R_p=np.eye(3), W_p=np.zeros(3), r_b=np.zeros(2),
                  v_b=np.zeros(2))


def terminal_weight(n: int, s: MPCSettings, p_nominal: np.ndarray) -> np.ndarray:
    """P (15 x 15): the DARE cost-to-go, at hover, of the stage cost under ``prediction_step``.

    The linearization is taken in the 15 yaw-free local coordinates xi of ``terminal_error`` (yaw decouples
    to first order at hover: U1 = 0 there, and gravity is yaw-invariant), so (A, B) is stabilizable and
    (Q, A) detectable and the DARE is well posed.  Stage cost and P use the same weights: with
    ``terminal_scale`` = 1 the OCP approximates the infinite-horizon LQR near hover.
    """
    from scipy.linalg import solve_discrete_are

    xi = ca.SX.sym("xi", 15)
    th = ca.vertcat(xi[6], xi[7], 0)
    x = ca.vertcat(xi[0:3], xi[3:6], flat(ca.SX.eye(3) + hat(th)), xi[8:11], xi[11:13], xi[13:15])
    w = ca.SX.sym("w", n_input(n))
    p = ca.DM(p_nominal)
    F = prediction_step(n, s.dt_node, s.substeps)
    e = terminal_error(n)
    r = stage_residual(n, s)
    ref0 = ca.DM.zeros(REF_SIZE)
    xn = F(x, w, p)
    en = e(xn, ref0)
    rr = r(x, w, ref0)
    lin = ca.Function("lin", [xi, w], [ca.jacobian(en, xi), ca.jacobian(en, w), ca.jacobian(rr, xi),
                                       ca.jacobian(rr, w)])
    A, B, Jx, Jw = (np.array(m) for m in lin(np.zeros(15), np.zeros(n_input(n))))
    Q, R, S = Jx.T @ Jx, Jw.T @ Jw, Jx.T @ Jw
    P = solve_discrete_are(A, B, Q, R, s=S)
    return 0.5 * (P + P.T)


# ----------------------------------------------------------------------------- the OCP (shared)
@dataclass
class OCP:
    """The discretized OCP's functions, sizes and bounds; ``build_rti`` and ``build_ipopt`` share it."""

    n: int
    settings: MPCSettings
    B0: np.ndarray
    P: np.ndarray
    step: ca.Function
    tensions: ca.Function
    h: ca.Function
    lh: np.ndarray
    uh: np.ndarray
    wmin: np.ndarray
    wmax: np.ndarray
    residual: ca.Function
    terminal: ca.Function
    """``t(x_bp, ref) -> L^T e`` with P = L L^T: terminal cost |t|^2 / 2 = e^T P e / 2."""
    nx: int
    nw: int
    np_: int


def build_ocp(n: int, settings: MPCSettings | None = None, p_nominal: np.ndarray | None = None) -> OCP:
    """Every function of the OCP for n quadrotors; ``p_nominal`` (default: the scenario's p for n) fixes
    the internal-tension basis B0 and the terminal weight (both computed numerically once, here)."""
    s = settings or MPCSettings()
    lay = layouts(n)
    if p_nominal is None:
        p_nominal = default_parameters(n)
    p_nominal = np.asarray(p_nominal, dtype=float).reshape(-1)
    if p_nominal.size != lay.p.size:
        raise ValueError(f"p has {lay.p.size} entries for N = {n}, got {p_nominal.size}")
    B0 = null_basis(n, p_nominal)
    h, lh, uh = tension_constraints(n, B0, s)
    wmin, wmax = input_bounds(n, s)
    P = s.terminal_scale * terminal_weight(n, s, p_nominal)
    L = np.linalg.cholesky(P + 1e-12 * np.eye(P.shape[0]))
    e = terminal_error(n)
    x, ref = ca.SX.sym("x_bp", lay.x_bp.size), ca.SX.sym("ref", REF_SIZE)
    terminal = ca.Function("mpc_terminal_residual", [x, ref], [ca.mtimes(ca.DM(L.T), e(x, ref))],
                           ["x_bp", "ref"], ["t"])
    return OCP(n, s, B0, P, prediction_step(n, s.dt_node, s.substeps), tensions(n, B0), h, lh, uh, wmin, wmax,
               stage_residual(n, s), terminal, lay.x_bp.size, n_input(n), lay.p.size)


def default_parameters(n: int) -> np.ndarray:
    """The paper's p for n quadrotors: the layout's declared defaults where it has them, else the scenario
    loader's (``config.load`` for n = 3, ``config.from_document`` with n default quadrotors otherwise)."""
    P = layouts(n).p
    if hasattr(P, "defaults"):
        try:
            return np.asarray(P.defaults(), dtype=float)
        except Exception:  # noqa: BLE001 -- a layout without every default: ask the loader
            pass
    from cablesus import config

    if n == 3:
        return config.load(None).p
    return config.from_document({"quadrotor": [{} for _ in range(n)]}).p


def _reorthonormalize(Rflat):
    """One Newton step of the polar projection, R <- R (3 I - R^T R) / 2: the plan's R_p stays on SO(3)."""
    R = mat(Rflat)
    return flat(ca.mtimes(R, 3 * ca.DM.eye(3) - ca.mtimes(R.T, R)) / 2)


def _shift(M, s, last_hold: bool):
    """Columns moved left by s (fraction of a node, 0 <= s <= 1) by linear interpolation; the last one
    extrapolated from its neighbour (states) or held (inputs)."""
    K = M.shape[1]
    nxt = ca.horzcat(M[:, 1:], M[:, K - 1] if last_hold else 2 * M[:, K - 1] - M[:, K - 2])
    return (1 - s) * M + s * nxt


# ----------------------------------------------------------------------------- RTI
RTI_PREPARE_INPUTS = ["x_hat", "p", "ref", "X", "W", "shift"]
RTI_PREPARE_OUTPUTS = ["h", "g", "a", "lba", "uba", "lbx", "ubx", "X_guess", "W_guess"]
RTI_FINISH_INPUTS = ["x_hat", "p", "X_guess", "W_guess", "d"]
RTI_FINISH_OUTPUTS = ["w0", "mu0", "X_plan", "W_plan", "step_norm", "max_viol"]


@dataclass
class RTIStep:
    """What one real-time iteration returns (``RTI.step``)."""

    w0: np.ndarray
    """[U (6); z (3N-6)] to apply now."""
    mu0: np.ndarray
    """The desired tensions w0 means at x_hat (3N, inertial, cable i's force on the plate)."""
    X: np.ndarray
    W: np.ndarray
    """The new plan (nx x nodes+1, nw x nodes): pass it back next sample."""
    lam_g: np.ndarray
    lam_x: np.ndarray
    """The QP's duals (warm start of the active-set / ADMM solvers; HPIPM's IPM ignores them)."""
    status: str
    """The QP solver's return status (HPIPM: 0 = converged, 1 = max iterations, 2/3 = NaN/inf)."""
    success: bool
    qp_iter: int
    step_norm: float
    """max |QP step|: how far this iteration moved the plan (repeated iterations converge when small)."""
    max_viol: float
    """Largest violation of the *nonlinear* path constraints and input bounds along the new plan."""


def tangent_maps(n: int) -> tuple[ca.Function, ca.Function, ca.Function]:
    """The QP's local coordinates of x_bp (16: 3 per rotation, as ``VectorLayout.tangent_size``).

    * ``plus(x_bar, d) -> x``: x_bar moved by d; R_p <- R_p exp(hat(d_R)) (Rodrigues, stays on SO(3));
    * ``minus(x, x_bar) -> d``: its inverse to first order; d_R = vee(R_bar^T R - R^T R_bar) / 2;
    * ``basis(x_bar) -> E`` (22 x 16): d plus(x_bar, d) / dd at d = 0.

    Planning in these coordinates removes the 6 directions of the 9 rotation entries that only leave
    SO(3): the QP has 16 states instead of 22 (its IPM iteration costs ~(nx + nu)^3 per node).
    """
    X = layouts(n).x_bp
    nt = X.tangent_size
    xb, xs, d = ca.SX.sym("x_bar", X.size), ca.SX.sym("x", X.size), ca.SX.sym("d", nt)
    plus, minus = [], []
    off = 0
    for f in X:
        sl = X.slice(f.name)
        if f.kind == "rotation":
            Rb, R = mat(xb[sl]), mat(xs[sl])
            dth = d[off:off + 3]
            th = ca.sqrt(ca.sumsqr(dth) + 1e-24)
            K_ = hat(dth)
            expm = ca.SX.eye(3) + ca.sin(th) / th * K_ + (1 - ca.cos(th)) / th ** 2 * ca.mtimes(K_, K_)
            plus.append(flat(ca.mtimes(Rb, expm)))
            S = ca.mtimes(Rb.T, R)
            minus.append(ca.vertcat(S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]) / 2)
            off += 3
        elif f.kind == "vector":
            plus.append(xb[sl] + d[off:off + f.size])
            minus.append(xs[sl] - xb[sl])
            off += f.size
        else:
            raise NotImplementedError(f"tangent map of a {f.kind} field")
    plus_f = ca.Function("mpc_plus", [xb, d], [ca.vertcat(*plus)], ["x_bar", "d"], ["x"])
    minus_f = ca.Function("mpc_minus", [xs, xb], [ca.vertcat(*minus)], ["x", "x_bar"], ["d"])
    # E from the first-order part of plus (the Rodrigues coefficients' derivatives vanish at d = 0)
    lin = []
    off = 0
    for f in X:
        sl = X.slice(f.name)
        if f.kind == "rotation":
            lin.append(flat(ca.mtimes(mat(xb[sl]), hat(d[off:off + 3]))))
            off += 3
        else:
            lin.append(d[off:off + f.size])
            off += f.size
    E = ca.jacobian(ca.vertcat(*lin), d)
    basis_f = ca.Function("mpc_tangent_basis", [xb], [ca.densify(E)], ["x_bar"], ["E"])
    return plus_f, minus_f, basis_f


class RTI:
    """The sample step: ``prepare`` (CasADi Function) -> QP (CasADi conic) -> ``finish`` (CasADi Function).

    * ``prepare(x_hat, p, ref, X, W, shift) -> (h, g, a, lba, uba, lbx, ubx, X_guess, W_guess)``: shift the
      previous plan by ``shift`` nodes (ts / dt_node for a new sample, 0 to iterate again at the same
      sample), linearize the dynamics, the path constraints and the Gauss-Newton residuals along it and
      assemble the structured QP in the step d = [dx0 dw0 dx1 dw1 ... dxN], dx in the 16 local
      coordinates of ``tangent_maps`` (dx0 = x_hat (-) X_guess[:, 0] by equal bounds);
    * ``qp(h, g, a, lba, uba, lbx, ubx, lam_a0, lam_x0) -> (x = d, lam_a, lam_x, cost)``;
    * ``finish(x_hat, p, X_guess, W_guess, d) -> (w0, mu0, X_plan, W_plan, step_norm, max_viol)``: the
      full step (X_plan = X_guess (+) dX), the tensions of w0 and the nonlinear violations.

    Three calls, not one: CasADi 3.8.2 segfaults when the HPIPM conic is embedded in an MX Function
    (measured here, with and without x0/lam inputs), and calling it directly also gives its stats.
    The two model-heavy Functions are plain CasADi Functions (``.save``, codegen); with
    ``jit=True`` the per-node linearization is compiled once by the system C compiler (CasADi's
    ``shell`` JIT), which is most of the sample time otherwise.
    """

    def __init__(self, ocp: OCP, jit: bool = True) -> None:
        self.ocp = o = ocp
        s = o.settings
        K, nx, nw, nh = s.nodes, o.nx, o.nw, o.h.size1_out(0)
        plus, minus, basis = tangent_maps(o.n)
        self.plus, self.minus, self.basis = plus, minus, basis
        nt = basis.size2_out(0)
        self.nt = nt
        jit_opts = ({"jit": True, "compiler": "shell", "jit_cleanup": True,
                     "jit_options": {"flags": ["-O2", "-march=native"], "verbose": False}} if jit else {})

        # per-node linearization, one SX function mapped over the nodes
        x, w, xn, ref, p = (ca.SX.sym("x", nx), ca.SX.sym("w", nw), ca.SX.sym("xn", nx),
                            ca.SX.sym("ref", REF_SIZE), ca.SX.sym("p", o.np_))
        xs = ca.SX.sym("xs", nx)
        jm = ca.Function("jm", [xs, xn], [ca.jacobian(minus(xs, xn), xs)])
        E = basis(x)
        F = o.step(x, w, p)
        Jm = jm(F, xn)
        hv = o.h(x, w, p)
        r = o.residual(x, w, ref)
        Jrx, Jrw = ca.mtimes(ca.jacobian(r, x), E), ca.jacobian(r, w)
        Hs = ca.blockcat([[ca.mtimes(Jrx.T, Jrx), ca.mtimes(Jrx.T, Jrw)],
                          [ca.mtimes(Jrw.T, Jrx), ca.mtimes(Jrw.T, Jrw)]])
        gs = ca.vertcat(ca.mtimes(Jrx.T, r), ca.mtimes(Jrw.T, r))
        self.stage = ca.Function(
            "mpc_stage_lin", [x, w, xn, ref, p],
            ca.cse([ca.densify(ca.mtimes(Jm, ca.mtimes(ca.jacobian(F, x), E))),
                    ca.densify(ca.mtimes(Jm, ca.jacobian(F, w))), -minus(F, xn),
                    ca.densify(ca.mtimes(ca.jacobian(hv, x), E)), ca.densify(ca.jacobian(hv, w)), hv,
                    ca.densify(Hs), gs]),
            ["x", "w", "x_next", "ref", "p"], ["A", "B", "b", "C", "D", "h", "H", "g"], jit_opts)
        t = o.terminal(x, ref)
        Jt = ca.mtimes(ca.jacobian(t, x), E)
        term = ca.Function("mpc_terminal_lin", [x, ref], [ca.densify(ca.mtimes(Jt.T, Jt)), ca.mtimes(Jt.T, t)],
                           ["x", "ref"], ["H", "g"])
        stages = self.stage.map(K, "serial")

        x_hat, p_in = ca.MX.sym("x_hat", nx), ca.MX.sym("p", o.np_)
        REF, Xp, Wp = ca.MX.sym("ref", REF_SIZE, K + 1), ca.MX.sym("X", nx, K + 1), ca.MX.sym("W", nw, K)
        sh = ca.MX.sym("shift")
        nv = (K + 1) * nt + K * nw
        self.nv, self.na = nv, K * (nt + nh)
        sR = layouts(o.n).x_bp.slice("R_p")
        Xg = _shift(Xp, sh, last_hold=False)
        Xg = ca.vertcat(Xg[:sR.start, :], ca.horzcat(*[_reorthonormalize(Xg[sR, k]) for k in range(K + 1)]),
                        Xg[sR.stop:, :])
        Wg = _shift(Wp, sh, last_hold=True)
        A_, B_, b_, C_, D_, h_, H_, g_ = stages(Xg[:, :K], Wg, Xg[:, 1:], REF[:, :K], ca.repmat(p_in, 1, K))
        HN, gN = term(Xg[:, K], REF[:, K])
        As, Bs, Cs, Ds = (ca.horzsplit(M, M.shape[1] // K) for M in (A_, B_, C_, D_))
        lm = ca.DM(np.diag(np.r_[np.full(nt, s.lm_x), np.full(nw, s.lm_w)]))
        H = ca.diagcat(*[Hk + lm for Hk in ca.horzsplit(H_, nt + nw)], HN + ca.DM(np.eye(nt) * s.lm_x))
        g = ca.vertcat(ca.vec(g_), gN)
        lh, uh = ca.DM(o.lh), ca.DM(np.where(np.isinf(o.uh), BIG, o.uh))
        rows, lba, uba, off = [], [], [], 0
        for k in range(K):
            right = nv - off - 2 * nt - nw
            rows.append(ca.horzcat(*([ca.MX(nt, off)] if off else []), As[k], Bs[k], -ca.MX.eye(nt),
                                   *([ca.MX(nt, right)] if right else [])))
            rows.append(ca.horzcat(*([ca.MX(nh, off)] if off else []), Cs[k], Ds[k], ca.MX(nh, nv - off - nt - nw)))
            # A dx + B dw - dx' = x_bar' (-) F(x_bar, w_bar): the gap the step closes
            lba += [b_[:, k], lh - h_[:, k]]
            uba += [b_[:, k], uh - h_[:, k]]
            off += nt + nw
        Aqp = ca.vertcat(*rows)
        d0 = minus(x_hat, Xg[:, 0])
        lbx, ubx = [d0], [d0]
        for k in range(K):
            lbx += [ca.DM(o.wmin) - Wg[:, k], -BIG * ca.DM.ones(nt)]
            ubx += [ca.DM(o.wmax) - Wg[:, k], BIG * ca.DM.ones(nt)]
        self.prepare = ca.Function("mpc_rti_prepare", [x_hat, p_in, REF, Xp, Wp, sh],
                                   [H, g, Aqp, ca.vertcat(*lba), ca.vertcat(*uba), ca.vertcat(*lbx),
                                    ca.vertcat(*ubx), Xg, Wg], RTI_PREPARE_INPUTS, RTI_PREPARE_OUTPUTS)
        self.qp = ca.conic("mpc_qp", s.qp_solver, {"h": H.sparsity(), "a": Aqp.sparsity()},
                           _qp_options(s, K, nt, nw, nh))

        Xg_in, Wg_in, d = ca.MX.sym("X_guess", nx, K + 1), ca.MX.sym("W_guess", nw, K), ca.MX.sym("d", nv)
        dX = ca.horzcat(*[d[k * (nt + nw):k * (nt + nw) + nt] for k in range(K + 1)])
        dW = ca.horzcat(*[d[k * (nt + nw) + nt:(k + 1) * (nt + nw)] for k in range(K)])
        Xn = plus.map(K + 1)(Xg_in, dX)
        Wn = Wg_in + dW
        w0 = Wn[:, 0]
        hv_new = o.h.map(K, "serial")(Xn[:, :K], Wn, ca.repmat(p_in, 1, K))
        viol = ca.vertcat(ca.vec(ca.fmax(0, ca.repmat(ca.DM(o.lh), 1, K) - hv_new)),
                          ca.vec(ca.fmax(0, hv_new - ca.repmat(uh, 1, K))),
                          ca.vec(ca.fmax(0, ca.repmat(ca.DM(o.wmin), 1, K) - Wn)),
                          ca.vec(ca.fmax(0, Wn - ca.repmat(ca.DM(o.wmax), 1, K))))
        self.finish = ca.Function("mpc_rti_finish", [x_hat, p_in, Xg_in, Wg_in, d],
                                  [w0, o.tensions(x_hat, w0, p_in), Xn, Wn, ca.mmax(ca.fabs(d)), ca.mmax(viol)],
                                  RTI_FINISH_INPUTS, RTI_FINISH_OUTPUTS)
        self.lam_g = np.zeros(self.na)
        self.lam_x = np.zeros(nv)

    def initial_guess(self, x_hat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A plan to start from: hold x_hat, w = 0 (zero accelerations, minimum-norm tensions)."""
        K = self.ocp.settings.nodes
        return np.tile(np.asarray(x_hat, float).reshape(-1, 1), (1, K + 1)), np.zeros((self.ocp.nw, K))

    def step(self, x_hat, p, ref, X, W, shift: float | None = None, lam_g=None, lam_x=None) -> RTIStep:
        """One RTI from the previous plan (X, W); shift defaults to ts / dt_node (a new sample)."""
        s = self.ocp.settings
        sh = s.ts / s.dt_node if shift is None else shift
        H, g, A, lba, uba, lbx, ubx, Xg, Wg = self.prepare(x_hat, p, ref, X, W, sh)
        sol = self.qp(h=H, g=g, a=A, lba=lba, uba=uba, lbx=lbx, ubx=ubx,
                      lam_a0=self.lam_g if lam_g is None else lam_g, lam_x0=self.lam_x if lam_x is None else lam_x)
        st = self.qp.stats()
        w0, mu0, Xn, Wn, sn, mv = self.finish(x_hat, p, Xg, Wg, sol["x"])
        self.lam_g, self.lam_x = sol["lam_a"], sol["lam_x"]
        return RTIStep(np.array(w0).ravel(), np.array(mu0).ravel(), np.array(Xn), np.array(Wn),
                       np.array(sol["lam_a"]).ravel(), np.array(sol["lam_x"]).ravel(), str(st.get("return_status")),
                       bool(st.get("success")), int(st.get("iter_count", -1) or -1), float(sn), float(mv))


BIG = 1e8
"""Stands for an infinite bound in the QP (HPIPM's interface replaces inf by 1e8 anyway)."""


def build_rti(n: int, settings: MPCSettings | None = None, p_nominal: np.ndarray | None = None,
              ocp: OCP | None = None, jit: bool = True) -> RTI:
    """The real-time-iteration sample step for n quadrotors (see ``RTI``)."""
    return RTI(ocp or build_ocp(n, settings, p_nominal), jit=jit)


def _qp_options(s: MPCSettings, K: int, nx: int, nw: int, nh: int) -> dict:
    """Options of the QP solver: HPIPM gets its OCP structure (no detection, no guessing)."""
    if s.qp_solver == "hpipm":
        base = {k: (dict(v) if isinstance(v, dict) else v) for k, v in DEFAULT_HPIPM.items()}
        base.update({"N": K, "nx": [nx] * (K + 1), "nu": [nw] * K + [0], "ng": [nh] * K + [0]})
    elif s.qp_solver == "osqp":
        base = {"osqp": {"verbose": False, "eps_abs": 1e-5, "eps_rel": 1e-5, "max_iter": 4000, "polish": False,
                         "warm_start": True}, "warm_start_primal": True, "warm_start_dual": True,
                "error_on_fail": False}
    elif s.qp_solver == "qrqp":
        base = {"print_iter": False, "print_header": False, "error_on_fail": False, "max_iter": 200}
    elif s.qp_solver == "daqp":
        base = {"error_on_fail": False}
    else:
        base = {"error_on_fail": False}
    for k, v in s.qp_options.items():
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            base[k] = {**base[k], **v}
        else:
            base[k] = v
    return base


# ----------------------------------------------------------------------------- ipopt baseline
@dataclass
class IpoptResult:
    X: np.ndarray
    W: np.ndarray
    cost: float
    success: bool
    status: str
    iterations: int


class IpoptBaseline:
    """The same OCP solved to convergence by ipopt (exact Hessian, MUMPS): the reference for plan quality.

    Variables in stage order [x0 w0 x1 w1 ... xN]; constraints per stage [x0 - x_hat (k = 0), gap, path].
    ``solve(x_hat, p, ref, X, W)`` starts from the plan (X, W) and returns an ``IpoptResult``.
    """

    def __init__(self, ocp: OCP, options: dict | None = None) -> None:
        self.ocp = ocp
        K, nx, nw = ocp.settings.nodes, ocp.nx, ocp.nw
        x_hat, p, REF = ca.MX.sym("x_hat", nx), ca.MX.sym("p", ocp.np_), ca.MX.sym("ref", REF_SIZE, K + 1)
        Xs = [ca.MX.sym(f"x{k}", nx) for k in range(K + 1)]
        Ws = [ca.MX.sym(f"w{k}", nw) for k in range(K)]
        v, g, lbg, ubg, J = [], [], [], [], 0
        for k in range(K):
            v += [Xs[k], Ws[k]]
            J += 0.5 * ca.sumsqr(ocp.residual(Xs[k], Ws[k], REF[:, k]))
            if k == 0:
                g.append(Xs[0] - x_hat)
                lbg.append(np.zeros(nx))
                ubg.append(np.zeros(nx))
            g.append(ocp.step(Xs[k], Ws[k], p) - Xs[k + 1])
            lbg.append(np.zeros(nx))
            ubg.append(np.zeros(nx))
            g.append(ocp.h(Xs[k], Ws[k], p))
            lbg.append(ocp.lh)
            ubg.append(ocp.uh)
        v.append(Xs[K])
        J += 0.5 * ca.sumsqr(ocp.terminal(Xs[K], REF[:, K]))
        opts = {"ipopt": {"print_level": 0, "tol": 1e-8, "max_iter": 500, "sb": "yes"}, "print_time": False}
        if options:
            opts.update(options)
        self.solver = ca.nlpsol("mpc_ipopt", "ipopt", {"x": ca.vertcat(*v), "p": ca.vertcat(x_hat, p, ca.vec(REF)),
                                                      "f": J, "g": ca.vertcat(*g)}, opts)
        self.lbg, self.ubg = np.concatenate(lbg), np.concatenate(ubg)
        self.lbx = np.concatenate([np.r_[np.full(nx, -np.inf), ocp.wmin] for _ in range(K)] + [np.full(nx, -np.inf)])
        self.ubx = np.concatenate([np.r_[np.full(nx, np.inf), ocp.wmax] for _ in range(K)] + [np.full(nx, np.inf)])

    def solve(self, x_hat, p, ref, X, W) -> IpoptResult:
        K, nx, nw = self.ocp.settings.nodes, self.ocp.nx, self.ocp.nw
        X, W = np.asarray(X, float), np.asarray(W, float)
        v0 = np.concatenate([np.r_[X[:, k], W[:, k]] for k in range(K)] + [X[:, K]])
        par = np.r_[np.asarray(x_hat, float).ravel(), np.asarray(p, float).ravel(),
                    np.asarray(ref, float).reshape(-1, order="F")]
        sol = self.solver(x0=v0, p=par, lbx=self.lbx, ubx=self.ubx, lbg=self.lbg, ubg=self.ubg)
        st = self.solver.stats()
        V = np.array(sol["x"]).ravel()
        Xo = np.column_stack([V[k * (nx + nw):k * (nx + nw) + nx] for k in range(K + 1)])
        Wo = np.column_stack([V[k * (nx + nw) + nx:(k + 1) * (nx + nw)] for k in range(K)])
        return IpoptResult(Xo, Wo, float(sol["f"]), bool(st["success"]), st["return_status"], int(st["iter_count"]))


def build_ipopt(ocp: OCP, options: dict | None = None) -> IpoptBaseline:
    """The converged-solve baseline on the same OCP (see ``IpoptBaseline``)."""
    return IpoptBaseline(ocp, options)
