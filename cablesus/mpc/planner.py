"""The planner, one sample at a time: its solver for a scenario, the plan, the warm start and the fallbacks.

A failed sample never stops the run silently.  Its status is recorded
(``STATUS``) and the command falls back: to the same step without the
clearance constraint, else to the last successful plan at the node nearest
to now while that plan lasts, else to hover (U = 0, no internal tension).
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from cablesus.mpc.model import allocation_matrix
from cablesus.scenario.config import Loaded
from cablesus.scenario.initial import align_attitudes, align_cables

FIRST_ITERATIONS = 15  # RTI iterations of each problem at the first sample (no plan to warm-start from)
CLEARANCE_MARGIN = 0.05  # m: the plan keeps the quadrotors this much further apart than simulation.clearance

STATUS = {0: "solved", 1: "the QP solver did not converge: the last plan, shifted, is applied",
          2: "the QP solver returned a non-finite step: the last plan, shifted, is applied",
          3: "no plan left to fall back on: hover (U = 0, no internal tension) is applied",
          4: "the QP with the clearance constraint failed: the plan without it is applied"}
"""``mpc_status`` codes of the trajectory file: 0 a solve that succeeded, one nonzero code per failure."""


def filter_order(sc: Loaded) -> int:
    """The order of the generated closed loop's command filter (derive.controller.FILTER_ORDER), read off
    the size of its state: x = [x; v; v'; ...]."""
    from cablesus.layout import command_size
    from cablesus.model import loader

    size = loader.load("closed_loop_mpc_signals", family=sc.family).size1_in("c")
    return size // command_size(sc.n)


def solver_settings(sc: Loaded):
    """The OCP's settings for a scenario's [mpc] table (the rest are ``MPCSettings``' defaults)."""
    from cablesus.mpc.ocp import MPCSettings

    m = sc.control.mpc
    return MPCSettings(dt_node=m.horizon / m.nodes, nodes=m.nodes, ts=1.0 / m.rate, tension_min=m.tension_min,
                       tension_max=m.tension_max, cone_deg=m.cone,
                       clearance=sc.settings.clearance + CLEARANCE_MARGIN)


_BUILT: dict[tuple, tuple] = {}
_BUILDING = threading.RLock()


def solver(sc: Loaded, relaxed: bool = False):
    """The RTI (and, for ``solver = "ipopt"``, the converged baseline) for this scenario, built once per
    process for each model (N, settings, nominal p, solver kind) and shared by every planner of it, on any
    thread: a sweep builds it once.  ``relaxed``: the same OCP without the clearance constraint (the first
    sample's start, and the fallback of status 4)."""
    settings = solver_settings(sc)
    key = (sc.n, repr(settings), sc.p.tobytes(), sc.control.mpc.solver, relaxed)
    with _BUILDING:
        if key not in _BUILT:
            _BUILT[key] = _build(sc, settings, relaxed)
    return _BUILT[key]


def _build(sc: Loaded, settings, relaxed: bool) -> tuple:
    from cablesus.mpc.rti import RTI, build_rti

    if relaxed:  # a bound less: the full one's OCP and compiled linearization serve it
        from cablesus.mpc.ocp import without_clearance

        full = solver(sc)[0]
        return RTI(without_clearance(full.ocp), stage=full.stage), None
    rti = build_rti(sc.n, settings, sc.p)
    if sc.control.mpc.solver != "ipopt":
        return rti, None
    from cablesus.mpc.ipopt import build_ipopt

    return rti, build_ipopt(rti.ocp)


def reference_nodes(sc: Loaded, times: np.ndarray) -> np.ndarray:
    """The OCP's reference at ``times``: 9 x len(times), [o_ref; v_ref; a_ref] (cablesus.mpc.ocp.REF_SIZE)."""
    pos, vel, acc = sc.control.reference.at(times)
    return np.vstack([pos.T, vel.T, acc.T])


class Planner:
    """One sample at a time: the plan, its warm start (the plan and each QP's duals) and the fallbacks."""

    def __init__(self, sc: Loaded) -> None:
        self.sc = sc
        self.rti, self.ipopt = solver(sc)
        self.relaxed = solver(sc, relaxed=True)[0]
        self.duals: dict = {self.rti: None, self.relaxed: None}  # the last QP's, per RTI (RTIStep.duals)
        s = self.rti.ocp.settings
        self.ts, self.dt_node, self.K = 1.0 / sc.control.mpc.rate, s.dt_node, s.nodes
        self.X = self.W = None
        self.plan_t = math.nan  # when the last good plan starts
        from cablesus.mpc.model import prediction_step

        self.ahead = prediction_step(sc.n, self.ts, 2)

    def target(self, w: np.ndarray) -> np.ndarray:
        """v = [U1; U2; lam_null] for the generated closed loop, from the OCP's input w = [U; z]."""
        return np.concatenate([w[:6], self.rti.ocp.B0 @ w[6:]])

    def rollout(self, x_bp: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The first plan's guess: the prediction model under the paper's attitude law (U2 = -k2 eta -
        k1 W_p, eta = vee(R_p - R_p^T) / 2) and a PD law on the position about the reference (the paper's
        height gains k5, k6), within the input bounds. A straight line from a tilted, spinning plate
        (the paper's start) lets the first Gauss-Newton steps level it the long way round, through the
        upside-down plate; this rollout levels it the short way."""
        o = self.rti.ocp
        lay, k = self.sc.layouts.x_bp, self.sc.layouts.k.unpack(self.sc.k)
        k1, k2, k5, k6 = (float(k[name][0]) for name in ("k1", "k2", "k5", "k6"))
        X = np.empty((o.nx, self.K + 1))
        W = np.zeros((o.nw, self.K))
        X[:, 0] = x_bp
        for j in range(self.K):
            s = lay.unpack(X[:, j])
            R = s["R_p"]
            eta = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
            U2 = -k2 * eta - k1 * s["W_p"]
            U1 = ref[6:9, j] - k5 * (s["v_p"] - ref[3:6, j]) - k6 * (s["o_p"] - ref[0:3, j])
            W[:6, j] = np.clip(np.concatenate([U1, U2]), o.wmin[:6], o.wmax[:6])
            X[:, j + 1] = np.asarray(o.step(X[:, j], W[:, j], self.sc.p)).ravel()
        return X, W

    def _step(self, rti, x_bp, ref, X, W, shift: float):
        """One real-time iteration of ``rti`` from the plan (X, W), warm-started at its last duals."""
        r = rti.step(x_bp, self.sc.p, ref, X, W, shift=shift, duals=self.duals[rti])
        self.duals[rti] = r.duals
        return r

    def _iterate(self, rti, x_bp, ref, X, W, shift, times: int):
        """``times`` real-time iterations from (X, W); stops at the first failure. (step, X, W)."""
        r = None
        for _ in range(times):
            r = self._step(rti, x_bp, ref, X, W, shift)
            shift = 0.0
            if not r.success or not np.isfinite(r.w0).all():
                break
            X, W = r.X, r.W
        return r, X, W

    def sample(self, t: float, x_bp: np.ndarray, v_now: np.ndarray | None) -> tuple[np.ndarray, float, int, int]:
        """(target, solve seconds, QP iterations, status) for the plan that starts at the next sample.

        The command filter moves towards the plan from the next sample on, so the plan starts there:
        from the state predicted one sample ahead under the command now in force (the ideal-PFL model),
        with the reference from t + ts on."""
        p = self.sc.p
        start = time.perf_counter()
        if v_now is not None:
            w_now = np.concatenate([v_now[:6], np.zeros(self.rti.ocp.nw - 6)])
            x_bp = np.asarray(self.ahead(x_bp, w_now, p)).ravel()
        t = t + self.ts
        ref = reference_nodes(self.sc, t + self.dt_node * np.arange(self.K + 1))
        if self.X is None:
            # the first sample: iterate the relaxed problem (no clearance, which a start such as the paper's
            # vertical plate violates by far) from the paper's own law rolled out, then the full one
            _, X, W = self._iterate(self.relaxed, x_bp, ref, *self.rollout(x_bp, ref), 0.0, FIRST_ITERATIONS)
            _, X, W = self._iterate(self.rti, x_bp, ref, X, W, 0.0, FIRST_ITERATIONS)
            shift = 0.0
        else:
            X, W, shift = self.X, self.W, (t - self.plan_t) / self.dt_node
        if self.ipopt is not None:
            res = self.ipopt.solve(x_bp, p, ref, X, W)
            ok, iters, w0, Xn, Wn = res.success, res.iterations, res.W[:, 0], res.X, res.W
            status = 0 if ok else 1
        else:
            r = self._step(self.rti, x_bp, ref, X, W, shift)
            ok, iters, w0, Xn, Wn, status = r.success, r.qp_iter, r.w0, r.X, r.W, 0
            if not (ok and np.isfinite(r.w0).all()):  # the same step without the clearance constraint
                r = self._step(self.relaxed, x_bp, ref, X, W, shift)
                ok, iters, w0, Xn, Wn, status = r.success, iters + r.qp_iter, r.w0, r.X, r.W, 4
        elapsed = time.perf_counter() - start
        finite = np.isfinite(w0).all() and np.isfinite(Xn).all() and np.isfinite(Wn).all()
        if ok and finite:
            self.X, self.W, self.plan_t = Xn, Wn, t
            return self.target(w0), elapsed, iters, status
        status = 1 if finite else 2
        if self.W is not None:  # the last good plan, at the node nearest to now
            node = int(round((t - self.plan_t) / self.dt_node))
            if node < self.K:
                return self.target(self.W[:, node]), elapsed, iters, status
        return np.zeros(6 + 3 * self.sc.n), elapsed, iters, 3


def initial_command(sc: Loaded, x: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(x0, v0): where the command filter starts (at rest), and the initial state with every "commanded" cable and
    quadrotor attitude set from the predictive controller's own commands.

    Cables set "commanded" start along the first plan's tensions.  Then v0 is the command whose desired
    tensions lie along the *actual* cables, with the plan's tension along each (at least tension_min):
    any tensions are some command, since the wrench (U) and the null space (lam_null) span all of them.
    So the inner loops start with no cable error, and the filter turns the cables to the plan smoothly
    instead of the paper's step (its literal state has cables 80 deg off their commands)."""
    from cablesus.layout import command_size
    from cablesus.model import loader

    lay, n, nv, order = sc.layouts, sc.n, command_size(sc.n), filter_order(sc)
    signals = loader.load("closed_loop_mpc_signals", family=sc.family)
    omega = sc.control.mpc.command_bandwidth

    def evaluate(x_: np.ndarray, v: np.ndarray) -> dict:
        """The signals with the filter at [v; 0...] (v may carry the first derivative too)."""
        c = np.concatenate([v, np.zeros(order * nv - v.size)])
        return {k: np.asarray(val).ravel() for k, val in
                signals.call({"x": x_, "p": sc.p, "k": sc.k, "c": c, "target": v[:nv], "omega": omega}).items()}

    vals = lay.x.unpack(x)
    cables, attitudes = sc.commanded
    mu_plan = evaluate(x, target)["tension"].reshape(n, 3)
    align_cables(vals, mu_plan, cables)
    x = lay.x.pack(vals)
    # tensions along the actual cables -> lam (plate frame) -> wrench -> U, and lam's null-space part
    q = np.array([vals[f"q_{i}"] for i in range(n)])
    T = np.maximum(np.einsum("ij,ij->i", q, mu_plan), sc.control.mpc.tension_min)
    R = vals["R_p"]
    lam = np.concatenate([R.T @ (T[i] * q[i]) for i in range(n)])
    A = allocation_matrix(n, sc.p)
    wrench_body = A @ lam
    M11, M12, M22, N1, N2 = (np.asarray(m) for m in
                             loader.load("ball_plate_blocks", family=sc.family)(x[:lay.x_bp.size], sc.p))
    N1, N2 = N1.ravel(), N2.ravel()
    S = M22 - M12.T @ np.linalg.solve(M11, M12)
    c0 = N2 - M12.T @ np.linalg.solve(M11, N1)
    wrench = np.concatenate([R @ wrench_body[:3], wrench_body[3:]])
    U = np.linalg.solve(S, wrench - c0)
    lam_null = lam - A.T @ np.linalg.solve(A @ A.T, A @ lam)
    v0 = np.concatenate([U, lam_null])
    align_attitudes(vals, evaluate(x, v0)["thrust"].reshape(n, 3), attitudes)
    return lay.x.pack(vals), v0
