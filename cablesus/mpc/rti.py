"""The real-time iteration (Diehl's RTI, as acados SQP-RTI) of the OCP of cablesus/mpc/ocp.py.

Each sample linearizes the OCP along the previous plan shifted by one sample,
solves the structured QP once (HPIPM) and takes the full step, in three calls:
a CasADi Function that shifts, linearizes and assembles the QP, the CasADi
conic, and a CasADi Function that applies the step (cablesus/mpc/ocp.py says why).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import casadi as ca
import numpy as np

from cablesus.layout import VectorLayout
from cablesus.layout.so3 import flat, hat, mat
from cablesus.mpc.ocp import DEFAULT_HPIPM, OCP, REF_SIZE, MPCSettings, build_ocp, first_node_bounds


def _reorthonormalize(Rflat):
    """One Newton step of the polar projection, R <- R (3 I - R^T R) / 2: the plan's R_p stays on SO(3)."""
    R = mat(Rflat)
    return flat(ca.mtimes(R, 3 * ca.DM.eye(3) - ca.mtimes(R.T, R)) / 2)


def _on_manifold(X: VectorLayout, M):
    """The columns of M (states of layout X) with every rotation re-orthonormalized and every direction
    normalized: an interpolated plan (``_shift``) leaves both by second order."""
    rows = []
    for f in X:
        block = M[X.slice(f.name), :]
        if f.kind == "rotation":
            block = ca.horzcat(*[_reorthonormalize(block[:, k]) for k in range(M.shape[1])])
        elif f.kind == "direction":
            block = ca.horzcat(*[block[:, k] / ca.norm_2(block[:, k]) for k in range(M.shape[1])])
        rows.append(block)
    return ca.vertcat(*rows)


def _shift(M, s, last_hold: bool):
    """Columns moved left by s (fraction of a node, 0 <= s <= 1) by linear interpolation; the last one
    extrapolated from its neighbour (states) or held (inputs)."""
    K = M.shape[1]
    nxt = ca.horzcat(M[:, 1:], M[:, K - 1] if last_hold else 2 * M[:, K - 1] - M[:, K - 2])
    return (1 - s) * M + s * nxt


# ----------------------------------------------------------------------------- RTI
RTI_PREPARE_INPUTS = ["x_hat", "p", "ref", "X", "W", "shift", "free", "damping"]
RTI_PREPARE_OUTPUTS = ["h", "g", "a", "lba", "uba", "lbx", "ubx", "X_guess", "W_guess"]
RTI_FINISH_INPUTS = ["x_hat", "p", "X_guess", "W_guess", "d"]
RTI_FINISH_OUTPUTS = ["w0", "mu0", "X_plan", "W_plan", "step_norm"]


@dataclass
class RTIStep:
    """What one real-time iteration returns (``RTI.step``)."""

    w0: np.ndarray
    """The command's rate on the first node."""
    mu0: np.ndarray
    """The desired tensions of the plan's first command (3N, inertial, cable i's force on the plate)."""
    X: np.ndarray
    W: np.ndarray
    """The new plan (nx x nodes+1, nw x nodes): pass it back next sample."""
    status: str
    """The QP solver's return status (HPIPM: 0 = converged, 1 = max iterations, 2/3 = NaN/inf)."""
    success: bool
    qp_iter: int
    step_norm: float
    """max |QP step|: how far this iteration moved the plan (repeated iterations converge when small)."""
    duals: tuple[np.ndarray, np.ndarray]
    """The QP's multipliers (lam_a, lam_x): pass them back with the plan next step (a warm start)."""


def tangent_maps(X: VectorLayout) -> tuple[ca.Function, ca.Function, ca.Function]:
    """The QP's local coordinates of the plan's state ``X`` (3 per rotation, as ``VectorLayout.tangent_size``).

    * ``plus(x_bar, d) -> x``: x_bar moved by d; R_p <- R_p exp(hat(d_R)) (Rodrigues, stays on SO(3)); a
      direction q <- exp(hat(d_q)) q (stays on S^2; d_q along q moves nothing);
    * ``minus(x, x_bar) -> d``: its inverse to first order; d_R = vee(R_bar^T R - R^T R_bar) / 2,
      d_q = q_bar x q;
    * ``basis(x_bar) -> E`` (size x tangent size): d plus(x_bar, d) / dd at d = 0.

    Planning in these coordinates removes the 6 directions of the 9 rotation entries that only leave
    SO(3) (its IPM iteration costs ~(nx + nu)^3 per node).
    """
    nt = X.tangent_size
    xb, xs, d = ca.SX.sym("x_bar", X.size), ca.SX.sym("x", X.size), ca.SX.sym("d", nt)
    plus, minus = [], []
    off = 0
    for f in X:
        sl = X.slice(f.name)
        if f.kind in ("rotation", "direction"):
            dth = d[off:off + 3]
            th = ca.sqrt(ca.sumsqr(dth) + 1e-24)
            K_ = hat(dth)
            expm = ca.SX.eye(3) + ca.sin(th) / th * K_ + (1 - ca.cos(th)) / th ** 2 * ca.mtimes(K_, K_)
            if f.kind == "direction":
                plus.append(ca.mtimes(expm, xb[sl]))
                minus.append(ca.cross(xb[sl], xs[sl]))
                off += 3
                continue
            Rb, R = mat(xb[sl]), mat(xs[sl])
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
        elif f.kind == "direction":
            lin.append(ca.cross(d[off:off + 3], xb[sl]))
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
    * ``finish(x_hat, p, X_guess, W_guess, d) -> (w0, mu0, X_plan, W_plan, step_norm)``: the full step
      (X_plan = X_guess (+) dX) and the first command's tensions; ``violation(X, W, p)`` measures a plan.

    Three calls, not one: CasADi 3.8.2 segfaults when the HPIPM conic is embedded in an MX Function
    (measured here, with and without x0/lam inputs), and calling it directly also gives its stats.
    The two model-heavy Functions are plain CasADi Functions (``.save``, codegen).  The per-node
    linearization ``stage``, most of the sample time otherwise, is compiled C (``cablesus.mpc.cache``:
    built once per machine, loaded from the private cache) unless ``compile=False``.

    An RTI holds no state between steps (the plan and the QP's duals are passed in and out of ``step``), so
    one serves every planner of the process, on any thread.
    """

    def __init__(self, ocp: OCP, compile: bool = True, stage: ca.Function | None = None) -> None:
        self.ocp = ocp
        plus, minus, basis = tangent_maps(ocp.layout)
        if stage is None:
            stage = stage_linearization(ocp, minus, basis)
            if compile:
                from cablesus.mpc.cache import compiled

                stage = compiled(stage)
        self.stage = stage
        self.prepare = qp_assembly(ocp, stage, minus, basis)
        self.qp = qp_solver(ocp, self.prepare)
        self.finish = step_application(ocp, plus)
        self.violation = plan_violation(ocp)
        self.na = self.prepare.size1_out("a")
        self.nv = self.prepare.size1_out("g")
        self._qp_lock = threading.Lock()

    def initial_guess(self, x_hat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A plan to start from: hold x_hat (``plan_start``), at rest."""
        K = self.ocp.settings.nodes
        x_hat = plan_start(self.ocp, x_hat)
        return np.tile(x_hat.reshape(-1, 1), (1, K + 1)), np.zeros((self.ocp.nw, K))

    def step(self, x_hat, p, ref, X, W, shift: float | None = None,
             duals: tuple[np.ndarray, np.ndarray] | None = None, free_command: bool = False,
             damping: float = 1.0) -> RTIStep:
        """One RTI from the previous plan (X, W) and the previous QP's ``duals`` (``RTIStep.duals``; None:
        zeros); shift defaults to ts / dt_node (a new sample).  ``x_hat``: the plan's state now (or x_bp,
        ``plan_start``); ``free_command``: the first command is the plan's to choose (within its bounds),
        not x_hat's (a start whose cables the plan sets); ``damping`` multiplies the Levenberg-Marquardt
        weights (the first sample's iterations from a guess start damped harder)."""
        s = self.ocp.settings
        sh = s.ts / s.dt_node if shift is None else shift
        lam_a, lam_x = (np.zeros(self.na), np.zeros(self.nv)) if duals is None else duals
        x_hat = plan_start(self.ocp, x_hat)
        free = np.zeros(self.ocp.layout.tangent_size)
        if free_command:
            free[-self.ocp.nc:] = 1.0
        H, g, A, lba, uba, lbx, ubx, Xg, Wg = self.prepare(x_hat, p, ref, X, W, sh, free, damping)
        # the duals warm-start the active-set / ADMM solvers; HPIPM's IPM ignores them.  The lock keeps the
        # stats read with the solve they belong to when planners on several threads share this QP solver.
        with self._qp_lock:
            try:
                sol = self.qp(h=H, g=g, a=A, lba=lba, uba=uba, lbx=lbx, ubx=ubx, lam_a0=lam_a, lam_x0=lam_x)
                st = self.qp.stats()
            except RuntimeError as exc:  # a QP CasADi refuses (non-finite data): a failed step, not a stop
                return RTIStep(np.full(self.ocp.nw, np.nan), np.full(3 * self.ocp.n, np.nan), np.array(Xg),
                               np.array(Wg), f"refused: {str(exc).splitlines()[-1]}", False, -1, np.inf,
                               (lam_a, lam_x))
        w0, mu0, Xn, Wn, sn = self.finish(x_hat, p, Xg, Wg, sol["x"])
        return RTIStep(np.array(w0).ravel(), np.array(mu0).ravel(), np.array(Xn), np.array(Wn),
                       str(st.get("return_status")),
                       bool(st.get("success")), int(st.get("iter_count", -1) or -1), float(sn),
                       (np.array(sol["lam_a"]).ravel(), np.array(sol["lam_x"]).ravel()))


def stage_linearization(o: OCP, minus: ca.Function, basis: ca.Function) -> ca.Function:
    """``mpc_stage_lin(x, w, x_next, ref, p) -> (A, B, b, C, D, h, H, g)``: one node's part of the QP, an SX
    Function mapped over the nodes.  A, B: the dynamics in the local coordinates, b = x_next (-) F(x, w);
    C, D, h: the path constraints and their Jacobians; H, g: the Gauss-Newton Hessian and gradient of the
    stage cost in (dx, dw).  It depends on the model, the path functions and the cost, not on any bound."""
    nx, nw = o.nx, o.nw
    x, w, xn, ref, p = (ca.SX.sym("x", nx), ca.SX.sym("w", nw), ca.SX.sym("xn", nx),
                        ca.SX.sym("ref", REF_SIZE), ca.SX.sym("p", o.np_))
    xs = ca.SX.sym("xs", nx)
    jm = ca.Function("jm", [xs, xn], [ca.jacobian(minus(xs, xn), xs)])
    E = basis(x)
    F = o.step(x, w, p)
    Fx, Fw = (ca.jacobian(F, x), ca.jacobian(F, w)) if o.step_jacobian is None else o.step_jacobian(x, w, p)
    Jm = jm(F, xn)
    hv = o.h(x, w, p)
    r = o.residual(x, w, ref)
    Jrx, Jrw = ca.mtimes(ca.jacobian(r, x), E), ca.jacobian(r, w)
    Hs = ca.blockcat([[ca.mtimes(Jrx.T, Jrx), ca.mtimes(Jrx.T, Jrw)],
                      [ca.mtimes(Jrw.T, Jrx), ca.mtimes(Jrw.T, Jrw)]])
    gs = ca.vertcat(ca.mtimes(Jrx.T, r), ca.mtimes(Jrw.T, r))
    return ca.Function(
        "mpc_stage_lin", [x, w, xn, ref, p],
        ca.cse([ca.densify(ca.mtimes(Jm, ca.mtimes(Fx, E))), ca.densify(ca.mtimes(Jm, Fw)), -minus(F, xn),
                ca.densify(ca.mtimes(ca.jacobian(hv, x), E)), ca.densify(ca.jacobian(hv, w)), hv,
                ca.densify(Hs), gs]),
        ["x", "w", "x_next", "ref", "p"], ["A", "B", "b", "C", "D", "h", "H", "g"])


def terminal_linearization(o: OCP, basis: ca.Function) -> ca.Function:
    """``mpc_terminal_lin(x, ref) -> (H, g)``: the Gauss-Newton Hessian and gradient of the terminal cost."""
    x, ref = ca.SX.sym("x", o.nx), ca.SX.sym("ref", REF_SIZE)
    t = o.terminal(x, ref)
    Jt = ca.mtimes(ca.jacobian(t, x), basis(x))
    return ca.Function("mpc_terminal_lin", [x, ref], [ca.densify(ca.mtimes(Jt.T, Jt)), ca.mtimes(Jt.T, t)],
                       ["x", "ref"], ["H", "g"])


def qp_assembly(o: OCP, stage: ca.Function, minus: ca.Function, basis: ca.Function) -> ca.Function:
    """``prepare`` (``RTI``): the previous plan shifted, the per-node ``stage`` mapped along it and the
    structured QP assembled, in HPIPM's [x0 u0 x1 u1 ...] / [gap0 con0 gap1 con1 ...] layout."""
    s = o.settings
    K, nx, nw, nh = s.nodes, o.nx, o.nw, o.h.size1_out(0)
    nt = basis.size2_out(0)
    term = terminal_linearization(o, basis)
    stages = stage.map(K, "serial")
    x_hat, p_in = ca.MX.sym("x_hat", nx), ca.MX.sym("p", o.np_)
    REF, Xp, Wp = ca.MX.sym("ref", REF_SIZE, K + 1), ca.MX.sym("X", nx, K + 1), ca.MX.sym("W", nw, K)
    sh, free, damping = ca.MX.sym("shift"), ca.MX.sym("free", nt), ca.MX.sym("damping")
    nv = (K + 1) * nt + K * nw
    cs, nb = o.command, nt - (o.command.stop - o.command.start)  # the command: the last entries, Euclidean
    Xg = _on_manifold(o.layout, _shift(Xp, sh, last_hold=False))
    Wg = _shift(Wp, sh, last_hold=True)
    A_, B_, b_, C_, D_, h_, H_, g_ = stages(Xg[:, :K], Wg, Xg[:, 1:], REF[:, :K], ca.repmat(p_in, 1, K))
    HN, gN = term(Xg[:, K], REF[:, K])
    As, Bs, Cs, Ds = (ca.horzsplit(M, M.shape[1] // K) for M in (A_, B_, C_, D_))
    # the slack (the decision's last entry): no least-squares term, its cost and its column added here
    lm_state = np.r_[np.full(nb, s.lm_x), np.full(nt - nb, s.lm_c)]
    nc, ns = o.nc, nw - o.nc
    lm = damping * ca.DM(np.diag(np.r_[lm_state, np.full(nc, s.lm_w), np.zeros(ns)])) \
        + ca.DM(np.diag(np.r_[np.zeros(nt + nc), np.full(ns, s.slack_quadratic)]))
    H = ca.diagcat(*[Hk + lm for Hk in ca.horzsplit(H_, nt + nw)], HN + damping * ca.DM(np.diag(lm_state)))
    g = ca.vertcat(*[g_[:, k] + ca.vertcat(ca.DM.zeros(nt + nc), s.slack_linear + s.slack_quadratic * Wg[nc:, k])
                     for k in range(K)], gN)
    sigma = ca.horzcat(ca.DM.zeros(nh, nc), ca.DM(o.sigma))
    lh, uh = ca.DM(np.clip(o.lh, -BIG, BIG)), BIG * ca.DM.ones(nh)  # a row bounded by no value: -BIG, as HPIPM needs
    fixed = ca.DM(np.clip(first_node_bounds(o, free=False), -BIG, BIG))
    chosen = free[nt - 1]  # the first command is the plan's: every bound on the first node
    rows, lba, uba, off = [], [], [], 0
    for k in range(K):
        right = nv - off - 2 * nt - nw
        rows.append(ca.horzcat(*([ca.MX(nt, off)] if off else []), As[k], Bs[k], -ca.MX.eye(nt),
                               *([ca.MX(nt, right)] if right else [])))
        rows.append(ca.horzcat(*([ca.MX(nh, off)] if off else []), Cs[k], Ds[k] + sigma,
                               ca.MX(nh, nv - off - nt - nw)))
        # A dx + B dw - dx' = x_bar' (-) F(x_bar, w_bar): the gap the step closes; h + sigma slack >= lh
        lo = lh if k else fixed + chosen * (lh - fixed)
        # (at most uh: a row the guess misses by more than BIG, as a diverging run's, is only as binding as BIG)
        lba += [b_[:, k], ca.fmin(lo - h_[:, k] - ca.mtimes(ca.DM(o.sigma), Wg[nc:, k]), uh)]
        uba += [b_[:, k], uh]
        off += nt + nw
    Aqp = ca.vertcat(*rows)
    d0 = minus(x_hat, Xg[:, 0])

    def state_box(k, cmin=o.cmin, cmax=o.cmax):  # the command's bounds on node k's step; the ball-plate state free
        return (ca.vertcat(-BIG * ca.DM.ones(nb), ca.DM(cmin) - Xg[cs, k]),
                ca.vertcat(BIG * ca.DM.ones(nb), ca.DM(cmax) - Xg[cs, k]))

    # node 0: x_hat, but where ``free`` the plan chooses (within the bounds, its plate accelerations within
    # first_accel of rest)
    first = np.r_[np.full(6, s.first_accel), np.full(nc - 6, np.inf)]
    lo0, hi0 = state_box(0, np.maximum(o.cmin, -first), np.minimum(o.cmax, first))
    lbx, ubx = [d0 + free * (lo0 - d0)], [d0 + free * (hi0 - d0)]
    for k in range(K):
        lo, hi = state_box(k + 1)
        lbx += [ca.DM(o.wmin) - Wg[:, k], lo]
        ubx += [ca.DM(o.wmax) - Wg[:, k], hi]
    return ca.Function("mpc_rti_prepare", [x_hat, p_in, REF, Xp, Wp, sh, free, damping],
                       [H, g, Aqp, ca.vertcat(*lba), ca.vertcat(*uba), ca.vertcat(*lbx), ca.vertcat(*ubx), Xg, Wg],
                       RTI_PREPARE_INPUTS, RTI_PREPARE_OUTPUTS)


def qp_solver(o: OCP, prepare: ca.Function) -> ca.Function:
    """The CasADi conic of the QP that ``prepare`` assembles (its sparsity), with ``_qp_options``."""
    s = o.settings
    nt = o.layout.tangent_size
    return ca.conic("mpc_qp", s.qp_solver, {"h": prepare.sparsity_out("h"), "a": prepare.sparsity_out("a")},
                    _qp_options(s, s.nodes, nt, o.nw, o.h.size1_out(0)))


def step_application(o: OCP, plus: ca.Function) -> ca.Function:
    """``finish`` (``RTI``): the full step applied to the guess, and the tensions of the first command."""
    K, nx, nw = o.settings.nodes, o.nx, o.nw
    nt = plus.size1_in("d")
    nv = (K + 1) * nt + K * nw
    x_hat, p_in = ca.MX.sym("x_hat", nx), ca.MX.sym("p", o.np_)
    Xg_in, Wg_in, d = ca.MX.sym("X_guess", nx, K + 1), ca.MX.sym("W_guess", nw, K), ca.MX.sym("d", nv)
    dX = ca.horzcat(*[d[k * (nt + nw):k * (nt + nw) + nt] for k in range(K + 1)])
    dW = ca.horzcat(*[d[k * (nt + nw) + nt:(k + 1) * (nt + nw)] for k in range(K)])
    Xn = plus.map(K + 1)(Xg_in, dX)
    Wn = Wg_in + dW
    mu0 = o.tensions(Xn[:o.command.start, 0], Xn[o.command, 0], p_in)
    return ca.Function("mpc_rti_finish", [x_hat, p_in, Xg_in, Wg_in, d], [Wn[:, 0], mu0, Xn, Wn, ca.mmax(ca.fabs(d))],
                       RTI_FINISH_INPUTS, RTI_FINISH_OUTPUTS)


def plan_violation(o: OCP) -> ca.Function:
    """``violation(X, W, p) -> v``: the largest violation of the *nonlinear* path constraints (without the
    slacks) and of the bounds along a plan (its first node's state is the one in force: only the rows of
    ``rate_rows`` count there).  A diagnostic (tools/mpc_probe.py): a sample does not need it."""
    K, nx, nw = o.settings.nodes, o.nx, o.nw
    X, W, p = ca.MX.sym("X", nx, K + 1), ca.MX.sym("W", nw, K), ca.MX.sym("p", o.np_)
    h = o.h.map(K, "serial")(X[:, :K], W, ca.repmat(p, 1, K))
    counts = np.ones((o.lh.size, K))
    counts[:, 0] = np.isfinite(first_node_bounds(o, free=False))
    C = X[o.command, 1:]
    viol = ca.vertcat(ca.vec(ca.DM(counts) * ca.fmax(0, ca.repmat(ca.DM(o.lh), 1, K) - h)),
                      ca.vec(ca.fmax(0, ca.repmat(ca.DM(o.wmin[:o.nc]), 1, K) - W[:o.nc, :])),
                      ca.vec(ca.fmax(0, W[:o.nc, :] - ca.repmat(ca.DM(o.wmax[:o.nc]), 1, K))),
                      ca.vec(ca.fmax(0, ca.repmat(ca.DM(o.cmin), 1, K) - C)),
                      ca.vec(ca.fmax(0, C - ca.repmat(ca.DM(o.cmax), 1, K))))
    return ca.Function("mpc_plan_violation", [X, W, p], [ca.mmax(viol)], ["X", "W", "p"], ["v"])


BIG = 1e8
"""Stands for an infinite bound in the QP (HPIPM's interface replaces inf by 1e8 anyway)."""


def plan_start(o: OCP, x_hat: np.ndarray) -> np.ndarray:
    """The plan's state: ``x_hat`` itself, or x_bp followed by the command at rest (c = 0: no acceleration,
    minimum-norm tensions)."""
    x_hat = np.asarray(x_hat, float).ravel()
    if x_hat.size == o.command.start:
        return np.concatenate([x_hat, np.zeros(o.nc)])
    if x_hat.size != o.nx:
        raise ValueError(f"the plan's state has {o.nx} entries (x_bp: {o.command.start}), got {x_hat.size}")
    return x_hat


def build_rti(n: int, settings: MPCSettings | None = None, p_nominal: np.ndarray | None = None,
              ocp: OCP | None = None, compile: bool = True, stage: ca.Function | None = None) -> RTI:
    """The real-time-iteration sample step for n quadrotors (see ``RTI``); ``stage``: the per-node
    linearization of an RTI whose OCP has the same model, path functions and cost, and differs at most in
    its bounds (it depends on nothing else), so that its compiled code serves both."""
    return RTI(ocp or build_ocp(n, settings, p_nominal), compile=compile, stage=stage)


def _qp_options(s: MPCSettings, K: int, nx: int, nw: int, nh: int) -> dict:
    """Options of the QP solver: HPIPM gets its OCP structure (no detection, no guessing)."""
    if s.qp_solver == "hpipm":
        base = {k: (dict(v) if isinstance(v, dict) else v) for k, v in DEFAULT_HPIPM.items()}
        base.update({"N": K, "nx": [nx] * (K + 1), "nu": [nw] * K + [0], "ng": [nh] * K + [0]})
    elif s.qp_solver == "osqp":
        # (CasADi 3.8 refuses OSQP's own warm_start: its warm_start_primal/dual start from the x0/lam inputs)
        base = {"osqp": {"verbose": False, "eps_abs": 1e-5, "eps_rel": 1e-5, "max_iter": 4000, "polish": False},
                "warm_start_primal": True, "warm_start_dual": True, "error_on_fail": False}
    elif s.qp_solver == "qrqp":
        base = {"print_iter": False, "print_header": False, "error_on_fail": False, "max_iter": 200}
    else:  # daqp and any other conic: their defaults
        base = {"error_on_fail": False}
    for k, v in s.qp_options.items():
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            base[k] = {**base[k], **v}
        else:
            base[k] = v
    return base
