"""Nonlinear MPC of the ball-plate system over the ideal-PFL model: the settings and the OCP.

Its model is ``cablesus.mpc.model`` (the generated functions that ``derive.mpc_model`` derives), its
solvers ``cablesus.mpc.rti`` (the real-time iteration the runtime runs) and ``cablesus.mpc.ipopt`` (the
converged baseline).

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
``cablesus.mpc.rti.tangent_maps``), not the 22 entries of x_bp.  The cost is Gauss-Newton least squares (QP Hessian
J^T J) plus a Levenberg-Marquardt proximal term on the input step (``lm_w``), without which the RTI
thrashes from the paper's initial state.  The sample step is three calls (``RTI``): a CasADi Function
that shifts, linearizes (a per-node SX function, compiled: ``cablesus.mpc.cache``) and assembles the QP,
the CasADi conic, and a CasADi Function that applies the step.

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

import dataclasses
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from cablesus.layout import layouts
from cablesus.layout.so3 import flat, hat, mat
from cablesus.mpc.model import generated, n_input, n_internal, null_basis, prediction_step, tensions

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


# ----------------------------------------------------------------------------- the OCP's pieces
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
    return ca.Function("mpc_tension_constraints", [x, w, p], [h], ["x_bp", "w", "p"], ["h"]), *path_bounds(n, settings)


def path_bounds(n: int, settings: MPCSettings) -> tuple[np.ndarray, np.ndarray]:
    """(lh, uh) of ``tension_constraints``' h: tension_min..tension_max, inside the cone, the clearance."""
    pairs = n * (n - 1) // 2
    lh = np.r_[np.full(n, settings.tension_min), np.zeros(n), np.full(pairs, settings.clearance)]
    uh = np.r_[np.full(n, settings.tension_max), np.full(n, np.inf), np.full(pairs, np.inf)]
    return lh, uh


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


def terminal_weight(n: int, s: MPCSettings, p_nominal: np.ndarray) -> np.ndarray:
    """P (15 x 15): the DARE cost-to-go, at hover, of the stage cost under ``prediction_step``.

    The linearization is taken in the 15 yaw-free local coordinates xi of ``terminal_error`` (yaw decouples
    to first order at hover: U1 = 0 there, and gravity is yaw-invariant), so (A, B) is stabilizable and
    (Q, A) detectable and the DARE is well posed.  Stage cost and P use the same weights: with
    ``terminal_scale`` = 1 the OCP approximates the infinite-horizon LQR near hover.  The DARE is solved
    once per machine for its inputs (``cablesus.mpc.cache.dare``).
    """
    from cablesus.mpc.cache import dare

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
    P = dare(A, B, Q, R, S)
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


def without_clearance(ocp: OCP) -> OCP:
    """The same OCP without the clearance bound (clearance 0): only a bound differs, every function is shared."""
    s = dataclasses.replace(ocp.settings, clearance=0.0)
    lh, uh = path_bounds(ocp.n, s)
    return dataclasses.replace(ocp, settings=s, lh=lh, uh=uh)


def default_parameters(n: int) -> np.ndarray:
    """The paper's p for n quadrotors: every parameter's declared default (the scenario loader's too)."""
    return np.asarray(layouts(n).p.defaults(), dtype=float)
