"""Nonlinear MPC of the ball-plate system and its command: the settings and the OCP.

Its model is ``cablesus.mpc.model`` (the generated functions that ``derive.mpc_model`` derives), its
solvers ``cablesus.mpc.rti`` (the real-time iteration the runtime runs) and ``cablesus.mpc.ipopt`` (the
converged baseline).

Why this shape
--------------
The inner loops (``derive.controller``) realize any desired plate acceleration
``U = [U1 (inertial, m/s^2); U2 (body, rad/s^2)]`` as long as the cables carry
the desired tensions mu_i.  So the plate and ball follow the *ideal-PFL* model

    ddot o_p = U1,  dot W_p = U2,  dot R_p = R_p hat(W_p),
    dot r_b = v_b,  ddot r_b = -M11^{-1} (N1 + M12 U),

whose only nonlinearity is the ball (through the plate's attitude and rates)
and the rotation.  The inner loops are given the command

    c = [U (6); z (3N - 6)],

z the coordinates of the internal (null-space) tensions: they change no wrench
on the plate, hence not the ball-plate motion, but they set the cables'
directions.  The desired tensions match ``ControllerBuilder.pfl`` (module doc of
``derive.controller``):

    wrench = N2 - M12^T M11^{-1} N1 + (M22 - M12^T M11^{-1} M12) U,
    lam = A^T (A A^T)^{-1} [R_p^T F; tau] + N_A(p) B0 z,     mu_i = R_p lam_i,

with N_A = I - A^T (A A^T)^{-1} A.  ``B0`` is an orthonormal basis of null(A)
at the *nominal* parameters given to the builder; the projector ``N_A(p)``
keeps ``N_A(p) B0 z`` exactly in the null space for whatever ``p`` the function
is called with (so a changed p can never leak a wrench), while for the nominal
attachments it is B0 itself (3N - 6 inputs, no redundant directions).

**The command is a state of the plan, its change the decision** (d = c_{k+1} - c_k, at a constant rate
d / dt_node over the node; the change, not the rate, so the QP's variables are of the command's size): the
desired tensions are the cables' directions, and a cable turns only as fast as its loop and its
quadrotor can turn it.  A plan whose command could jump would ask the cables to jump (the paper's
start: cables 80 degrees off their commands; vertical cables under a tilted, spinning plate), so the
plan starts from the command the inner loops have now -- the one along the *actual* cables at the
first sample -- and bounds how fast each desired tension turns: each horizontal component of
d/dt (mu_i / |mu_i|) within +-cable_rate, d mu_i/dt along the ideal-PFL motion and the command's rate
(``cablesus.mpc.model.tension_rates``).  That is the cable directions and their rates in the plan
(Sun et al. 2025, Li and Loianno 2023) written in the coordinates the inner loops take: the tension
vectors mu_i = t_i q_i are functions of the plan's state, the plan's decision is how fast they move.

With rotors (``thrust``), each quadrotor's collective thrust, the force its rotors must make to carry
its cable's tension and accelerate with the attachment point, stays inside 4 thrust_min_i ..
4 thrust_max_i (Sun et al. 2025): |mu_i + m_i (a_i + g e3)|, a_i = U1 + R_p (W_p x (W_p x x_i) + U2 x x_i)
the acceleration of its attachment point (the cable's own swing, small where the cable-rate bound
holds, is left out).

Solver
------
Converged interior-point solves take seconds to tens of ms here and do not warm start, so the sample
step is a real-time iteration (Diehl's RTI, as acados SQP-RTI): each sample linearizes the OCP along
the previous plan shifted by one sample, solves the resulting structured QP once (HPIPM, Riccati-based
IPM, in the ``[x0 u0 x1 u1 ...]`` / ``[gap0 con0 gap1 con1 ...]`` layout its CasADi interface requires)
and takes the full step.  The QP's state steps are in local coordinates (3 per rotation,
``cablesus.mpc.rti.tangent_maps``).  The cost is Gauss-Newton least squares (QP Hessian
J^T J) plus a Levenberg-Marquardt proximal term on the input step (``lm_w``), without which the RTI
thrashes from the paper's initial state.  The sample step is three calls (``RTI``): a CasADi Function
that shifts, linearizes (a per-node SX function, compiled: ``cablesus.mpc.cache``) and assembles the QP,
the CasADi conic, and a CasADi Function that applies the step.

Nodes and grids: the OCP has ``nodes`` intervals of ``dt_node`` (coarser than
the 20 ms sample is allowed); the warm start shifts the plan by ``shift`` node
fractions (ts / dt_node) with linear interpolation.

Terminal cost: the discrete LQR cost-to-go (DARE) of the linearization at
hover, in yaw-free local coordinates (position and velocity errors in the
plate's frame, tilt, W_p, ball, the command), so the cost is invariant to the
yaw the plate happens to have (yaw is not regulated there, only its rate).

Every function built here is a plain CasADi Function of documented inputs
(SX for the model pieces, MX for the assembled step) that ``.save`` and code
generation accept; the QP solver is a separate CasADi conic.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from cablesus.layout import Field, VectorLayout, layouts
from cablesus.layout.so3 import flat, hat, mat
from cablesus.mpc.model import command_step, generated, n_input, n_internal, null_basis, tension_rates, tensions

E3 = ca.DM([0, 0, 1])


# ----------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class MPCSettings:
    """Every tunable of the OCP and its solver (SI units; weights are per node, on squared errors).

    Defaults are what ``tools/mpc_probe.py`` and ``tools/mpc_starts.py`` measured to meet the project's goals.
    """

    dt_node: float = 0.075
    """Length of one OCP interval (s).  Coarser than the 20 ms sample keeps the QP small."""
    nodes: int = 16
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
    cable_rate: float = 10.0
    """rad/s: how fast any desired tension may turn: each horizontal component of d/dt (mu_i / |mu_i|)."""
    thrust: bool = False
    """Bound each quadrotor's collective thrust by 4 thrust_min_i .. 4 thrust_max_i of p (the rotors')."""
    U1_max: float = 8.0
    """|U1_j| bound (m/s^2): below g, so the commanded fall is never free fall; far above what the tasks need."""
    U2_max: float = 40.0
    """|U2_j| bound (rad/s^2): the plate's inertia is small, this keeps the attitude plan smooth."""
    z_max: float = 20.0
    """|z_j| bound (N) on the internal-tension coordinates."""
    first_accel: float = math.inf
    """|U_j| bound (m/s^2, rad/s^2) on a free first command (``free_command``: the plan chooses it, every cable
    "commanded"): the team starts hovering at rest, so a first plate acceleration far from rest is one the plan
    reverses within the command filter's delay, and the filter's target steps by as much (docs/vehicles.md)."""
    U1_rate_max: float = 100.0
    """|dU1_j/dt| bound (m/s^3): the command's rates are bounded so the QP stays bounded; the cable rate
    is the bound that binds."""
    U2_rate_max: float = 1000.0
    """|dU2_j/dt| bound (rad/s^3)."""
    z_rate_max: float = 500.0
    """|dz_j/dt| bound (N/s)."""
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
    w_dU1: float = 1e-4
    """On the command's rates: how smooth the command is where no bound binds."""
    w_dU2: float = 1e-6
    w_dz: float = 1e-5
    lm_x: float = 0.0
    """Levenberg-Marquardt weight on the QP's step of the ball-plate state |dx|^2 (per node)."""
    lm_c: float = 0.0
    """Levenberg-Marquardt weight on the QP's step of the command (per node): a proximal term that keeps
    one RTI from jumping further than its linearization holds (it vanishes at a converged plan, so it
    changes no fixed point).  Without it the GN-RTI thrashes from the paper's initial state."""
    lm_w: float = 5.0
    """Levenberg-Marquardt weight on the QP's step of the decision, the command's change per node."""
    slack_linear: float = 1e3
    """Cost per unit of a node's slack (``slack_scale``): an exact penalty, so the constraints hold whenever
    they can, and a QP whose linearized constraints cannot all hold still has a solution (the plan's first
    node is the state in force, which may start outside them)."""
    slack_quadratic: float = 1e2
    """And per unit squared (a strictly convex QP)."""
    w_upright: float = 100.0
    """On 1 - (R_p^T e3 . e3) at the horizon's end: 0 and flat to second order at hover (the LQR cost-to-go
    is unchanged there), 2 upside down, where the cost-to-go's tilt coordinates (R[2,1], -R[2,0]) vanish and
    would make the upside-down plate a minimum of the terminal cost."""
    terminal_scale: float = 1.0
    """Multiplies the DARE cost-to-go (1 = the LQR cost of the same stage weights)."""
    # the thrust model (cablesus/mpc/thrust.py)
    model: str = "command"
    """The plan's model: "command" (this module: the ideal-PFL plate under a filtered command) or "thrust"."""
    tilt_max: float = 35.0
    """thrust: largest angle (deg) of each planned thrust vector from the vertical."""
    thrust_rate: float = 30.0
    """thrust: |dF_ij/dt| bound (N/s) on each entry of the planned thrust vectors."""
    thrust_headroom: float = 0.25
    """thrust, with rotors: the fraction of each quadrotor's collective range kept free at either end for its
    attitude moments."""
    w_F: float = 0.05
    """thrust: on F_i minus the rest state's (``cablesus.mpc.thrust.equilibrium``; in still air the hover share)."""
    w_dF: float = 1e-3
    """thrust: on F's rate."""
    w_swing: float = 0.5
    """thrust: on each cable's rate w_i."""
    w_lean: float = 2.0
    """thrust: on each cable's horizontal part (q_i's x, y) minus the rest state's (vertical in still air)."""
    # QP solver
    qp_solver: str = "hpipm"
    qp_options: dict = field(default_factory=dict)

    @property
    def horizon(self) -> float:
        return self.nodes * self.dt_node


QP_TOLERANCE = 1e-4
"""HPIPM's bound on each residual (stationarity, dynamics, inequalities, complementarity) at which the QP is
solved: one real-time iteration takes one QP's step and the next sample linearizes again, so 1e-4 in the
step's own units is plenty (measured: 4 interior-point iterations where 1e-8 takes 6-9)."""
DEFAULT_HPIPM = {"hpipm": {"mode": "speed_abs", "iter_max": 30, "res_g_max": QP_TOLERANCE,
                           "res_b_max": QP_TOLERANCE, "res_d_max": QP_TOLERANCE, "res_m_max": QP_TOLERANCE},
                 "error_on_fail": False}
"""HPIPM's 'speed_abs' mode (absolute tolerances): 'speed', 'balance' and 'robust' hit 30-100 iterations
on the first QP from the paper's state without meeting their relative tolerances (measured), speed_abs
converges in 13; in closed loop 2-3 iterations (median), at most ~18."""


# ----------------------------------------------------------------------------- the plan's state
def plan_state(n: int) -> VectorLayout:
    """The plan's state: the ball-plate state x_bp, then the command c = [U; z] (``cablesus.mpc.model``)."""
    return VectorLayout("x_plan", list(layouts(n).x_bp.fields) + [
        Field("U", (6,), "m/s^2, rad/s^2", "the command's plate accelerations [U1 (inertial); U2 (body)]"),
        Field("z", (n_internal(n),), "N", "the command's internal tensions, coordinates in the basis B0")],
        "the predictive controller's plan: the ball-plate state and the command")


def command_slice(n: int) -> slice:
    """Where the command c = [U; z] is in the plan's state (after x_bp)."""
    nb = layouts(n).x_bp.size
    return slice(nb, nb + n_input(n))


# ----------------------------------------------------------------------------- the OCP's pieces
def path_constraints(n: int, B0: np.ndarray, settings: MPCSettings) -> tuple[ca.Function, np.ndarray]:
    """``h(x_plan, w, p) -> h`` with lower bounds lh: h >= lh is the path constraint of every node, every row
    one-sided, so that a slack relaxes each kind (``slack_columns``; w = [d; slacks], the slacks not in h).

    The generated ``mpc_path_constraints`` of the command (lam_null = B0 z): |mu_i| >= tension_min and
    -|mu_i| >= -tension_max, each mu_i inside the cone of half-angle ``cone_deg`` about e3, and for every pair
    the distance of the quadrotors placed along the desired tensions >= ``clearance``; then per cable the
    horizontal components (x, y) of d/dt (mu_i / |mu_i|), each within +-cable_rate (linear in the command's
    change, smooth: inside the cone they bound the whole turn rate to within a factor 2); then, with
    ``thrust``, per quadrotor the collective thrust's margins to 4 thrust_max_i and from 4 thrust_min_i
    (module doc).  Written in norms (not squares) the constraints are nearly linear in the command.
    """
    lay = layouts(n)
    P = lay.p
    X = plan_state(n)
    nc = n_input(n)
    x, w, p = ca.SX.sym("x_plan", X.size), ca.SX.sym("w", nc + n_slacks(settings)), ca.SX.sym("p", P.size)
    xb, c = x[:lay.x_bp.size], x[command_slice(n)]
    cth = float(np.cos(np.radians(settings.cone_deg)))
    g_ = generated(n, "mpc_path_constraints")(xb, c[:6], ca.mtimes(ca.DM(B0), c[6:]), p, cth)
    h = [g_[:n], -g_[:n], g_[n:]]
    mu, dmu = tension_rates(n, B0)(xb, c, w[:nc] / settings.dt_node, p)
    eps2 = 1e-9  # N^2: the norms' smoothing (their Jacobians exist everywhere), as the generated ones'
    for i in range(n):
        m, dm = mu[3 * i:3 * i + 3], dmu[3 * i:3 * i + 3]
        m2 = ca.sumsqr(m) + eps2
        dq = (dm - m * ca.dot(m, dm) / m2) / ca.sqrt(m2)  # d/dt of mu_i / |mu_i|
        h += [dq[0], -dq[0], dq[1], -dq[1]]
    if settings.thrust:
        s = layouts(n).x_bp
        R, W = mat(xb[s.slice("R_p")]), xb[s.slice("W_p")]
        U1, U2 = c[0:3], c[3:6]
        g = p[P.slice("g")]
        hi, lo = [], []
        for i in range(n):
            xi, m_i = p[P.slice(f"x_{i}")], p[P.slice(f"m_{i}")]
            a = U1 + ca.mtimes(R, ca.cross(W, ca.cross(W, xi)) + ca.cross(U2, xi)) + g * E3
            f = ca.sqrt(ca.sumsqr(mu[3 * i:3 * i + 3] + m_i * a) + eps2)
            hi.append(4 * p[P.slice(f"thrust_max_{i}")] - f)
            lo.append(f - 4 * p[P.slice(f"thrust_min_{i}")])
        h += hi + lo
    fn = ca.Function("mpc_path", [x, w, p], [ca.cse(ca.vertcat(*h))], ["x_plan", "w", "p"], ["h"])
    return fn, path_bounds(n, settings)


def path_bounds(n: int, settings: MPCSettings) -> np.ndarray:
    """lh of ``path_constraints``' h (every row one-sided: h >= lh): tension_min, -tension_max, inside the
    cone, the clearance, -cable_rate, and with ``thrust`` the collective thrust's two margins (>= 0)."""
    pairs = n * (n - 1) // 2
    return np.r_[np.full(n, settings.tension_min), np.full(n, -settings.tension_max), np.zeros(n),
                 np.full(pairs, settings.clearance), np.full(4 * n, -settings.cable_rate),
                 np.zeros(2 * n * settings.thrust)]


def n_slacks(settings: MPCSettings) -> int:
    """One slack per kind of path constraint: the tensions and cones, the clearance, the cable rates, and with
    ``thrust`` the collective thrusts."""
    return 3 + settings.thrust


def slack_columns(n: int, settings: MPCSettings) -> np.ndarray:
    """S (rows of h x ``n_slacks``): h + S s >= lh, each slack relaxing its kind's rows by one of their units
    per unit (1 N of tension or cone margin, 0.1 m of clearance, 1 rad/s of cable rate, 1 N of thrust).  One
    slack per kind, not per node: a clearance the start violates by far relaxes no cable rate."""
    pairs = n * (n - 1) // 2
    sizes, units = [3 * n, pairs, 4 * n, 2 * n * settings.thrust], [1.0, 0.1, 1.0, 1.0]
    S = np.zeros((sum(sizes), n_slacks(settings)))
    row = 0
    for j, (size, unit) in enumerate(zip(sizes, units)):
        S[row:row + size, min(j, S.shape[1] - 1)] = unit
        row += size
    return S


def rate_rows(n: int) -> slice:
    """Where the cable-rate margins are in h (``path_constraints``): the rows that depend on the plan's
    decision at its first node, whose state (and command) is the one in force, and bind there."""
    start = 3 * n + n * (n - 1) // 2
    return slice(start, start + 4 * n)


def first_node_bounds(ocp: OCP, free: bool) -> np.ndarray:
    """lh on the first node: every bound when the plan chooses the first command (``free``), else only the
    rows of ``OCP.first_rows`` (the rest is the state in force, which the plan cannot change)."""
    if free:
        return ocp.lh
    lo = np.full(ocp.lh.size, -np.inf)
    rows = ocp.first_rows
    lo[rows] = ocp.lh[rows]
    return lo


def clearance_rows(n: int) -> slice:
    """Where the pair distances are in h (``path_constraints``)."""
    return slice(3 * n, 3 * n + n * (n - 1) // 2)


def command_bounds(n: int, settings: MPCSettings) -> tuple[np.ndarray, np.ndarray]:
    """Box bounds on the command c = [U1; U2; z] (a state of the plan, bounded on every node after the first)."""
    ub = np.r_[np.full(3, settings.U1_max), np.full(3, settings.U2_max), np.full(n_internal(n), settings.z_max)]
    return -ub, ub


def input_bounds(n: int, settings: MPCSettings) -> tuple[np.ndarray, np.ndarray]:
    """Box bounds on the plan's decision w = [d; slacks]: the command's change over a node d = [dU1; dU2; dz]
    (its rates' bounds times dt_node), and the slacks >= 0."""
    ub = settings.dt_node * np.r_[np.full(3, settings.U1_rate_max), np.full(3, settings.U2_rate_max),
                                  np.full(n_internal(n), settings.z_rate_max)]
    ns = n_slacks(settings)
    return np.r_[-ub, np.zeros(ns)], np.r_[ub, np.full(ns, np.inf)]


REF_SIZE = 9
"""A reference node is [o_ref (3), v_ref (3), a_ref (3)], inertial; a_ref is U1's feedforward."""


def stage_residual(n: int, s: MPCSettings) -> ca.Function:
    """``r(x_plan, w, ref) -> res``: the Gauss-Newton stage residual; the stage cost is |res|^2 / 2 (and the
    slack's, which is not a least-squares term, ``MPCSettings.slack_linear``, is added by the solvers).

    Entries (each scaled by sqrt(weight)): o_p - o_ref, v_p - v_ref, R_p^T e3 - e3 (tilt, yaw-free),
    R_p e1 - e1 (the plate's first axis to e1: yaw held, with a cost 2 - 2 cos of that axis' angle, whose
    only minimum is 0), W_p, r_b, v_b, U1 - a_ref, U2, z (the command), its rates d / dt_node.
    """
    X = plan_state(n)
    nc = n_input(n)
    x, w, ref = ca.SX.sym("x_plan", X.size), ca.SX.sym("w", nc + n_slacks(s)), ca.SX.sym("ref", REF_SIZE)
    R = mat(x[X.slice("R_p")])
    U, z = x[X.slice("U")], x[X.slice("z")]
    sq = np.sqrt
    res = ca.vertcat(
        sq(np.array(s.w_pos)) * (x[X.slice("o_p")] - ref[0:3]),
        sq(np.array(s.w_vel)) * (x[X.slice("v_p")] - ref[3:6]),
        sq(s.w_tilt) * (R[2, :].T - E3),
        sq(s.w_yaw) * (R[:, 0] - ca.DM([1, 0, 0])),
        sq(s.w_W) * x[X.slice("W_p")],
        sq(s.w_rb) * x[X.slice("r_b")],
        sq(s.w_vb) * x[X.slice("v_b")],
        sq(s.w_U1) * (U[0:3] - ref[6:9]),
        sq(s.w_U2) * U[3:6],
        sq(s.w_z) * z,
        sq(s.w_dU1) / s.dt_node * w[0:3],
        sq(s.w_dU2) / s.dt_node * w[3:6],
        sq(s.w_dz) / s.dt_node * w[6:nc],
    )
    return ca.Function("mpc_stage_residual", [x, w, ref], [res], ["x_plan", "w", "ref"], ["res"])


def terminal_error(n: int) -> ca.Function:
    """``e(x_plan, ref) -> e (15 + 3N - 6 + 6)``: the yaw-free local error the DARE cost is written in.

    e = [R^T (o_p - o_ref), R^T (v_p - v_ref), tilt (R[2,1], -R[2,0]), W_p, r_b, v_b, U1 - a_ref, U2, z]: at
    yaw 0 and near hover it is the tangent coordinates; rotating position and velocity into the plate's frame
    makes the LQR cross terms (position <-> tilt <-> ball) valid at any yaw.
    """
    X = plan_state(n)
    x, ref = ca.SX.sym("x_plan", X.size), ca.SX.sym("ref", REF_SIZE)
    R = mat(x[X.slice("R_p")])
    U = x[X.slice("U")]
    e = ca.vertcat(ca.mtimes(R.T, x[X.slice("o_p")] - ref[0:3]), ca.mtimes(R.T, x[X.slice("v_p")] - ref[3:6]),
                   R[2, 1], -R[2, 0], x[X.slice("W_p")], x[X.slice("r_b")], x[X.slice("v_b")],
                   U[0:3] - ref[6:9], U[3:6], x[X.slice("z")])
    return ca.Function("mpc_terminal_error", [x, ref], [e], ["x_plan", "ref"], ["e"])


def terminal_weight(n: int, s: MPCSettings, p_nominal: np.ndarray) -> np.ndarray:
    """P: the DARE cost-to-go, at hover, of the stage cost under the plan's step.

    The linearization is taken in the yaw-free local coordinates xi of ``terminal_error`` (yaw decouples
    to first order at hover: U1 = 0 there, and gravity is yaw-invariant), so (A, B) is stabilizable and
    (Q, A) detectable and the DARE is well posed.  Stage cost and P use the same weights: with
    ``terminal_scale`` = 1 the OCP approximates the infinite-horizon LQR near hover.  The DARE is solved
    once per machine for its inputs (``cablesus.mpc.cache.dare``).
    """
    from cablesus.mpc.cache import dare

    nc = n_input(n)
    ne = 15 + nc
    xi = ca.SX.sym("xi", ne)
    th = ca.vertcat(xi[6], xi[7], 0)
    x = ca.vertcat(xi[0:3], xi[3:6], flat(ca.SX.eye(3) + hat(th)), xi[8:11], xi[11:13], xi[13:15], xi[15:])
    w = ca.SX.sym("d", nc)
    p = ca.DM(p_nominal)
    F = command_step(n, s.dt_node, s.substeps)
    e = terminal_error(n)
    r = stage_residual(n, s)
    ref0 = ca.DM.zeros(REF_SIZE)
    xn = F(x, w, p)
    en = e(xn, ref0)
    rr = r(x, ca.vertcat(w, ca.DM.zeros(n_slacks(s))), ref0)
    lin = ca.Function("lin", [xi, w], [ca.jacobian(en, xi), ca.jacobian(en, w), ca.jacobian(rr, xi),
                                       ca.jacobian(rr, w)])
    A, B, Jx, Jw = (np.array(m) for m in lin(np.zeros(ne), np.zeros(nc)))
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
    layout: VectorLayout
    """The plan's state (``plan_state``)."""
    step: ca.Function
    tensions: ca.Function
    """``mu(x_bp, c, p)``: the desired tensions of the command c = [U; z]."""
    h: ca.Function
    lh: np.ndarray
    """h >= lh on every node (``path_constraints``), relaxed by sigma times the node's slacks."""
    sigma: np.ndarray
    """S of ``slack_columns``."""
    cmin: np.ndarray
    cmax: np.ndarray
    """Bounds on the command, the plan's state after x_bp (``command_bounds``)."""
    wmin: np.ndarray
    wmax: np.ndarray
    """Bounds on the decision w = [d; slack] (``input_bounds``)."""
    residual: ca.Function
    terminal: ca.Function
    """``t(x_plan, ref) -> [L^T e; sqrt(w_upright) (1 - R_p[2, 2])]`` with P = L L^T: terminal cost |t|^2 / 2
    = e^T P e / 2 + w_upright (1 - R_p[2, 2])^2 / 2."""
    nx: int
    nw: int
    np_: int
    command: slice
    """Where the command is in the plan's state: its last entries (Euclidean), bounded by cmin .. cmax."""
    first_rows: slice
    """The rows of h that bind on the first node, whose state is the one in force (``first_node_bounds``)."""
    clearance: slice
    """The rows of h that are the quadrotors' pair distances (``without_clearance``)."""
    step_jacobian: ca.Function | None = None
    """``(A, B)(x_plan, w, p)``: the QP's dynamics Jacobians of ``step`` in x_plan and w where they are not
    its exact derivatives (None: by AD of ``step``; cablesus.mpc.thrust says why it has its own)."""

    @property
    def nc(self) -> int:
        """Size of the command (and of its change d): the decision w is [d; slacks]."""
        return self.nw - self.sigma.shape[1]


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
    h, lh = path_constraints(n, B0, s)
    cmin, cmax = command_bounds(n, s)
    wmin, wmax = input_bounds(n, s)
    P = s.terminal_scale * terminal_weight(n, s, p_nominal)
    L = np.linalg.cholesky(P + 1e-12 * np.eye(P.shape[0]))
    e = terminal_error(n)
    X = plan_state(n)
    x, ref = ca.SX.sym("x_plan", X.size), ca.SX.sym("ref", REF_SIZE)
    R = mat(x[X.slice("R_p")])
    terminal = ca.Function("mpc_terminal_residual", [x, ref],
                           [ca.vertcat(ca.mtimes(ca.DM(L.T), e(x, ref)), np.sqrt(s.w_upright) * (1 - R[2, 2]))],
                           ["x_plan", "ref"], ["t"])
    nc, ns = n_input(n), n_slacks(s)
    xs, w, ps = ca.SX.sym("x_plan", X.size), ca.SX.sym("w", nc + ns), ca.SX.sym("p", lay.p.size)
    step = ca.Function("mpc_plan_step", [xs, w, ps], [command_step(n, s.dt_node, s.substeps)(xs, w[:nc], ps)],
                       ["x_plan", "w", "p"], ["x_next"])
    return OCP(n, s, B0, P, X, step, tensions(n, B0), h, lh, slack_columns(n, s), cmin, cmax,
               wmin, wmax, stage_residual(n, s), terminal, X.size, nc + ns, lay.p.size, command_slice(n),
               rate_rows(n), clearance_rows(n))


def without_clearance(ocp: OCP) -> OCP:
    """The same OCP without the clearance bound (clearance 0): only a bound differs, every function is shared."""
    s = dataclasses.replace(ocp.settings, clearance=0.0)
    lh = ocp.lh.copy()
    lh[ocp.clearance] = 0.0
    return dataclasses.replace(ocp, settings=s, lh=lh)


def default_parameters(n: int) -> np.ndarray:
    """The paper's p for n quadrotors: every parameter's declared default (the scenario loader's too)."""
    return np.asarray(layouts(n).p.defaults(), dtype=float)
