"""The planner, one sample at a time: its solver for a scenario, the plan, the warm start and the fallbacks.

The plan's state is the ball-plate state followed by the command the inner loops are given
(cablesus/mpc/ocp.py), so every plan starts from the command in force: at the first sample the one whose
desired tensions lie along the *actual* cables (``cable_command``), later the command filter's own value
one sample ahead, which the planner predicts exactly (``CommandFilter``).  The filter's target is the
plan's command one filter delay ahead, so the filter's output follows the plan.  The filter starts bumpless
(``bumpless_start``): its derivatives ask the vehicles, as they are at t = 0, for no tilt and no turn.

A failed sample never stops the run silently.  Its status is recorded
(``STATUS``) and the command falls back: to the same step without the
clearance constraint, else to the last successful plan at the node nearest
to now while that plan lasts, else to the command in force, held.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from cablesus.mpc.model import allocation_matrix
from cablesus.scenario.config import Loaded
from cablesus.scenario.initial import align_attitudes, align_cables

REST = 1e-6
"""The command filter is at rest when every derivative, over omega^j, is below this (in the command's units)."""
FIRST_DAMPING = (10.0,) * 5 + (3.0,) * 5 + (1.0,) * 5
"""The first sample's RTI iterations of each problem (no plan to warm-start from), each with its factor on
the Levenberg-Marquardt weights: from a guess, short steps first."""
CLEARANCE_MARGIN = 0.05  # m: the plan keeps the quadrotors this much further apart than simulation.clearance

STATUS = {0: "solved", 1: "the QP solver did not converge: the last plan, shifted, is applied",
          2: "the QP solver returned a non-finite step: the last plan, shifted, is applied",
          3: "no plan left to fall back on: the command in force is held",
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
    """The OCP's settings for a scenario's [mpc] table (the rest are ``MPCSettings``' defaults); with rotors
    the plan bounds each quadrotor's collective thrust by its rotors'."""
    from cablesus.mpc.ocp import MPCSettings

    m = sc.control.mpc
    return MPCSettings(dt_node=m.horizon / m.nodes, nodes=m.nodes, ts=1.0 / m.rate, tension_min=m.tension_min,
                       tension_max=m.tension_max, cone_deg=m.cone, cable_rate=m.cable_rate,
                       clearance=sc.settings.clearance + CLEARANCE_MARGIN, thrust=sc.rotors,
                       U1_rate_max=m.accel_rate, U2_rate_max=m.angular_accel_rate, z_rate_max=m.tension_rate,
                       w_W=m.spin_weight, first_accel=m.first_accel, model=m.model, tilt_max=m.tilt_max,
                       thrust_rate=m.thrust_rate, thrust_headroom=m.thrust_headroom)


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
    if settings.model == "thrust":
        from cablesus.mpc.thrust import build_ocp

        return RTI(build_ocp(sc.n, settings, sc.p)), None
    rti = build_rti(sc.n, settings, sc.p)
    if sc.control.mpc.solver != "ipopt":
        return rti, None
    from cablesus.mpc.ipopt import build_ipopt

    return rti, build_ipopt(rti.ocp)


def reference_nodes(sc: Loaded, times: np.ndarray) -> np.ndarray:
    """The OCP's reference at ``times``: 9 x len(times), [o_ref; v_ref; a_ref] (cablesus.mpc.ocp.REF_SIZE)."""
    pos, vel, acc = sc.control.reference.at(times)
    return np.vstack([pos.T, vel.T, acc.T])


class CommandFilter:
    """The generated closed loop's command filter over one sample, exactly: c' = F c + G target is linear and
    acts on every entry of the command alike, so its state one sample ahead is Phi c + Gamma target (the target
    held), or, with ``[mpc] target_steps`` = m > 1, m steps of Phi_m c + Gamma_m target_i along the target's ramp.

    F and G are read off the generated ``c_rate`` (one entry's chain, at unit states); Phi and Gamma are the
    transition of [c; target] (target held) over a sample or a step, by RK4 on 2^10 substeps (a linear system:
    the 4th-order Taylor polynomial of each substep, to rounding)."""

    def __init__(self, sc: Loaded) -> None:
        from cablesus.layout import command_size
        from cablesus.model import loader

        self.order, self.nv = filter_order(sc), command_size(sc.n)
        signals = loader.load("closed_loop_mpc_signals", family=sc.family)
        omega = sc.control.mpc.command_bandwidth
        m = self.order + 1  # the chain of entry 0 and its target
        M = np.zeros((m, m))
        for j in range(m):
            c, target = np.zeros(self.order * self.nv), np.zeros(self.nv)
            if j < self.order:
                c[j * self.nv] = 1.0
            else:
                target[0] = 1.0
            rate = np.asarray(signals.call({"x": sc.x0, "p": sc.p, "k": sc.k, "c": c, "target": target,
                                            "omega": omega})["c_rate"]).ravel()
            M[:self.order, j] = rate[::self.nv][:self.order]
        self.steps = sc.control.mpc.target_steps
        self.Phi, self.Gamma = self._transition(M, sc.control.mpc.rate * self.steps)
        self.first_move = sc.control.mpc.first_move
        self.delay = self.order / omega
        """The filter's delay (s) to a slow target: its output follows target(t - order / omega)."""

    def _transition(self, M: np.ndarray, rate: float) -> tuple[np.ndarray, np.ndarray]:
        """(Phi, Gamma): the filter's transition over 1 / ``rate`` seconds with its target held."""
        m = M.shape[0]
        h = M / 2 ** 10 / rate
        T = np.eye(m) + h @ (np.eye(m) + h / 2 @ (np.eye(m) + h / 3 @ (np.eye(m) + h / 4)))
        for _ in range(10):
            T = T @ T
        return T[:self.order, :self.order], T[:self.order, self.order]

    def ramp(self, start: np.ndarray, end: np.ndarray) -> np.ndarray:
        """The targets of a sample's steps (``target_steps`` x nv): from ``start`` (the last sample's) to ``end``
        in equal steps, ``end`` last; one step, ``end`` held."""
        frac = np.arange(1, self.steps) / self.steps
        return np.vstack([start[None, :] + frac[:, None] * (end - start)[None, :], end[None, :]])

    def reach(self, c: np.ndarray, target: np.ndarray, first: bool = False) -> np.ndarray:
        """``target``, but within ``[mpc] first_move`` of the filter's output at the plan's ``first`` move or when
        the filter is at rest (every derivative 0).  From rest, a jump of the target is a jump of the command's
        fifth derivative alone, omega^5 (target - v), on states that are all 0: the driver's first step, judged on
        that derivative against the absolute tolerance, collapses below 1e-9 s for a jump of about 3 (measured).
        The first move is bounded too when the filter starts in motion (``bumpless_start``): it is a jump from
        the command the vehicles were started on.  Later, once the filter moves, its derivatives set that
        step's scale, and the target is the plan's."""
        C = c.reshape(self.order, self.nv)
        scale = (self.order / self.delay) ** np.arange(self.order)  # omega^j: each derivative in the command's units
        if not first and np.abs(C[1:] / scale[1:, None]).max() > REST:
            return target
        e = target - C[0]
        size = np.linalg.norm(e)
        return target if size <= self.first_move else C[0] + e * (self.first_move / size)

    def ahead(self, c: np.ndarray, target: np.ndarray, start: np.ndarray | None = None) -> np.ndarray:
        """The filter's state one sample after c, its target ramped from ``start`` to ``target`` in the sample's
        steps (``ramp``; None: held at ``target``)."""
        C = c.reshape(self.order, self.nv)
        for step in self.ramp(target if start is None else start, target):
            C = self.Phi @ C + np.outer(self.Gamma, step)
        return C.ravel()


class Planner:
    """One sample at a time: the plan, its warm start (the plan and each QP's duals), the command filter's
    state as the plan sees it, and the fallbacks."""

    def __init__(self, sc: Loaded) -> None:
        self.sc = sc
        self.rti, self.ipopt = solver(sc)
        self.relaxed = solver(sc, relaxed=True)[0]
        self.duals: dict = {self.rti: None, self.relaxed: None}  # the last QP's, per RTI (RTIStep.duals)
        o = self.rti.ocp
        s = o.settings
        self.ts, self.dt_node, self.K = 1.0 / sc.control.mpc.rate, s.dt_node, s.nodes
        self.X = self.W = None
        self.plan_t = self.t_plan = math.nan  # when the last good plan starts, when this sample's does
        self.moved = False  # whether a plan's first move has been held (``_hold``)
        self.filter = CommandFilter(sc)
        self.c = self.held = None  # the filter's state at this sample as predicted, and the target it holds
        self.step_targets = None  # this sample's targets, one per step (CommandFilter.ramp)
        # the target leads the plan by the filter's delay, less half a step (a target is held over one); a
        # ramp's last step ends the sample, so its target is the plan's there
        self.lead = max(0.0, self.filter.delay - self.ts / (2 * self.filter.steps))
        from cablesus.mpc.model import prediction_step

        self.ahead = prediction_step(sc.n, self.ts, 2)

    def target(self, command: np.ndarray) -> np.ndarray:
        """v = [U1; U2; lam_null] for the generated closed loop, from the plan's command c = [U; z]."""
        return np.concatenate([command[:6], self.rti.ocp.B0 @ command[6:]])

    def command(self, v: np.ndarray) -> np.ndarray:
        """The plan's command c = [U; z] of v (its null-space part in B0's coordinates)."""
        return np.concatenate([v[:6], self.rti.ocp.B0.T @ v[6:]])

    def planned(self, X: np.ndarray, after: float) -> np.ndarray:
        """The command of plan X ``after`` seconds into it (linear between nodes, held after the last)."""
        o = self.rti.ocp
        s = min(max(after / self.dt_node, 0.0), float(self.K))
        k = min(int(s), self.K - 1)
        return (1 - (s - k)) * X[o.command, k] + (s - k) * X[o.command, k + 1]

    def rollout(self, x_plan: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The first plan's guess: the prediction model under the paper's attitude law (U2 = -k2 eta -
        k1 W_p, eta = vee(R_p - R_p^T) / 2) and a PD law on the position about the reference (the paper's
        height gains k5, k6), the command moving to it as fast as its bounds allow, and the internal
        tensions to 0.  A straight line from a tilted, spinning plate (the paper's start) lets the first
        Gauss-Newton steps level it the long way round, through the upside-down plate; this rollout
        levels it the short way."""
        o = self.rti.ocp
        lay, k = self.sc.layouts.x_bp, self.sc.layouts.k.unpack(self.sc.k)
        k1, k2, k5, k6 = (float(k[name][0]) for name in ("k1", "k2", "k5", "k6"))
        X = np.empty((o.nx, self.K + 1))
        W = np.zeros((o.nw, self.K))
        X[:, 0] = x_plan
        for j in range(self.K):
            s = lay.unpack(X[:lay.size, j])
            R = s["R_p"]
            eta = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
            U2 = -k2 * eta - k1 * s["W_p"]
            U1 = ref[6:9, j] - k5 * (s["v_p"] - ref[3:6, j]) - k6 * (s["o_p"] - ref[0:3, j])
            goal = np.clip(np.concatenate([U1, U2, np.zeros(o.nc - 6)]), o.cmin, o.cmax)
            W[:o.nc, j] = np.clip(goal - X[o.command, j], o.wmin[:o.nc], o.wmax[:o.nc])
            X[:, j + 1] = np.asarray(o.step(X[:, j], W[:, j], self.sc.p)).ravel()
        return X, W

    def _step(self, rti, x_plan, ref, X, W, shift: float, free: bool = False, damping: float = 1.0):
        """One real-time iteration of ``rti`` from the plan (X, W), warm-started at its last duals."""
        r = rti.step(x_plan, self.sc.p, ref, X, W, shift=shift, duals=self.duals[rti], free_command=free,
                     damping=damping)
        self.duals[rti] = r.duals
        return r

    def _iterate(self, rti, x_plan, ref, X, W, shift, damping, free: bool):
        """One real-time iteration from (X, W) per entry of ``damping`` (its Levenberg-Marquardt factor); stops
        at the first failure. (step, X, W)."""
        r = None
        for factor in damping:
            r = self._step(rti, x_plan, ref, X, W, shift, free, factor)
            shift = 0.0
            if not r.success or not np.isfinite(r.w0).all():
                break
            X, W = r.X, r.W
        return r, X, W

    def start(self, x_bp: np.ndarray) -> tuple[np.ndarray, bool]:
        """The first sample's command and whether the plan may choose it: the command along the actual
        cables of the scenario's initial state (``cable_command``) with the tensions of the first guess's
        command along them; free when every cable starts "commanded" (the plan sets them)."""
        sc, o = self.sc, self.rti.ocp
        free = len(sc.commanded[0]) == sc.n
        lay = sc.layouts
        x = np.concatenate([x_bp, sc.x0[lay.x_bp.size:lay.x.size]])
        ref = reference_nodes(sc, np.zeros(1))
        X, _ = self.rollout(np.concatenate([x_bp, np.zeros(o.nc)]), np.repeat(ref, self.K + 1, axis=1))
        mu = np.asarray(o.tensions(x_bp, X[o.command, 1], sc.p)).reshape(sc.n, 3)
        return cable_command(sc, x, mu), free

    def sample(self, t: float, x_bp: np.ndarray, v_now: np.ndarray | None) -> tuple[np.ndarray, float, int, int]:
        """(target, solve seconds, QP iterations, status) for the filter over the next sample.

        The plan starts at the next sample: from the ball-plate state predicted one sample ahead under
        the command now in force (the ideal-PFL model), with the command the filter will have there, and
        the reference from t + ts on.  ``v_now``: the filter's command now (None at the first sample, whose
        target is the command along the actual cables: the filter holds it over the first sample)."""
        p, o = self.sc.p, self.rti.ocp
        start = time.perf_counter()
        first = self.X is None and self.c is None
        free = False
        if first:
            v0, free = self.start(x_bp)
            self.c, self.held = np.concatenate([v0, np.zeros((self.filter.order - 1) * v0.size)]), v0
        elif v_now is not None:
            self.c[:v_now.size] = v_now  # the driver's value (the prediction's, to the integrator's tolerance)
        c_next = self.filter.ahead(self.c, self.held)
        v_mid = 0.5 * (self.c[:self.filter.nv] + c_next[:self.filter.nv])
        x_ahead = np.asarray(self.ahead(x_bp, np.concatenate([v_mid[:6], np.zeros(o.nc - 6)]), p)).ravel()
        x_plan = np.concatenate([x_ahead, self.command(c_next[:self.filter.nv])])
        t = t + self.ts
        self.t_plan = t
        ref = reference_nodes(self.sc, t + self.dt_node * np.arange(self.K + 1))
        if self.X is None:
            # the first sample: iterate the relaxed problem (no clearance, which a start such as the paper's
            # vertical plate violates by far) from the paper's own law rolled out, then the full one
            _, X, W = self._iterate(self.relaxed, x_plan, ref, *self.rollout(x_plan, ref), 0.0, FIRST_DAMPING, free)
            _, X, W = self._iterate(self.rti, x_plan, ref, X, W, 0.0, FIRST_DAMPING, free)
            shift = 0.0
        else:
            X, W, shift = self.X, self.W, (t - self.plan_t) / self.dt_node
        if self.ipopt is not None:
            res = self.ipopt.solve(x_plan, p, ref, X, W)
            ok, iters, w0, Xn, Wn = res.success, res.iterations, res.W[:, 0], res.X, res.W
            status = 0 if ok else 1
        else:
            r = self._step(self.rti, x_plan, ref, X, W, shift, free)
            ok, iters, w0, Xn, Wn, status = r.success, r.qp_iter, r.w0, r.X, r.W, 0
            if not (ok and np.isfinite(r.w0).all()):  # the same step without the clearance constraint
                r = self._step(self.relaxed, x_plan, ref, X, W, shift, free)
                ok, iters, w0, Xn, Wn, status = r.success, iters + r.qp_iter, r.w0, r.X, r.W, 4
        elapsed = time.perf_counter() - start
        finite = np.isfinite(w0).all() and np.isfinite(Xn).all() and np.isfinite(Wn).all()
        if ok and finite:
            self.X, self.W, self.plan_t = Xn, Wn, t
            if first:  # the filter starts on the plan's first command and holds it over the first sample (the
                # driver's start adds the bumpless derivatives: Planner.begin)
                target = self.target(Xn[o.command, 0])
                self.c = np.concatenate([target, np.zeros((self.filter.order - 1) * target.size)])
                self.held = target  # the command in force from the start: no ramp from a guess never applied
            else:
                target = self.target(self.planned(Xn, self.lead))
            return self._hold(target, opening=first), elapsed, iters, status
        status = 1 if finite else 2
        if self.X is not None and t - self.plan_t < self.K * self.dt_node:  # the last good plan, now
            return self._hold(self.target(self.planned(self.X, t - self.plan_t + self.lead))), elapsed, iters, status
        return self._hold(self.c[:self.filter.nv].copy()), elapsed, iters, 3

    def begin(self, x: np.ndarray, v0: np.ndarray) -> np.ndarray:
        """The command filter's state at the first sample: v0 with the second and third derivatives that make
        the inner loops' start bumpless for the vehicles as they are (``bumpless_start``), the first and fourth
        0; and the planner's prediction of the filter one sample ahead from it."""
        c0 = bumpless_start(self.sc, x, v0, self.filter.order)
        self.c = self.filter.ahead(c0, self.held)
        return c0

    def _hold(self, target: np.ndarray, opening: bool = False) -> np.ndarray:
        """``target`` held over the next sample, within the filter's reach (``CommandFilter.reach``): the
        filter's state there as the planner predicts it.  ``opening``: the first sample's own plan, which holds
        the command in force (the move after it is the first move)."""
        start = target
        if self.X is not None and self.held is not None and self.c is not None:
            target = self.filter.reach(self.c, target, first=not self.moved)
            self.moved = self.moved or not opening
            start = self.held
            self.c = self.filter.ahead(self.c, target, start)
        self.held, self.step_targets = target, self.filter.ramp(start, target)
        return target


BUMPLESS_WEIGHT = 30.0
"""rad/s: what the third derivative's match of the quadrotors' rates trades against its size.  Each unit of
the filter's third derivative over omega^3 costs as much as this much attitude-rate error left at t = 0
(measured on issue 24's starts: at 100 one violent start stalls at 0.38 s, with no weight the grid's vertical
plate asks up to 0.9 omega^3 and the driver's step collapses at t = 0 on five of its starts; 30 keeps both)."""


def bumpless_start(sc: Loaded, x: np.ndarray, v0: np.ndarray, order: int) -> np.ndarray:
    """The command filter's state [v0; 0; v0''; v0'''; 0] at the rigid state x: the derivatives chosen so that
    the inner loops ask the quadrotors, as they are at t = 0, for no jump.

    The inner loops' thrust command u_i depends on the command's second derivative (through the cable loop's
    feedforward of q_id'') and the desired attitude rate on its third, each affinely given the lower ones.
    A filter at rest asks a hovering (level) quadrotor under a tilted, spinning plate to tilt and turn at once,
    up to 90 degrees and 2e3 rad/s away (issue 24's violent starts: every one fell within 0.1 s).  So:

    * v0'' is the least-norm second derivative with every u_i along its quadrotor's actual thrust axis R_i e3
      (no tilt asked; 0 when the quadrotors start along their commands);
    * v0''' the third derivative that brings the attitude-rate error e_W toward 0, weighted against its size
      (``BUMPLESS_WEIGHT``): the rates that need derivatives larger than the filter carries smoothly are left.

    The first derivative stays 0 (the desired tensions held on the cables as they turn took the paper's start
    into chattering cables within 5 ms, measured) and the fourth too (M = 0 made the driver's step collapse on
    the grid's vertical plate).  Each level is evaluated on the generated ``closed_loop_mpc_signals``: unit
    columns of an affine map are exact."""
    from cablesus.model import loader

    lay, n, nv = sc.layouts, sc.n, v0.size
    signals = loader.load("closed_loop_mpc_signals", family=sc.family)
    omega = sc.control.mpc.command_bandwidth
    vals = lay.x.unpack(x)
    across = [np.linalg.svd(vals[f"R_{i}"][:, 2].reshape(1, 3))[2][1:] for i in range(n)]  # 2 x 3 each
    C = np.zeros((order, nv))
    C[0] = v0

    def residual(level: int) -> np.ndarray:
        out = signals.call({"x": x, "p": sc.p, "k": sc.k, "c": C.ravel(), "target": v0, "omega": omega})
        if level == 2:
            u = np.asarray(out["thrust"]).reshape(n, 3)
            return np.concatenate([across[i] @ u[i] for i in range(n)])
        return np.asarray(out["e_W"]).ravel()

    for level, weight in ((2, 0.0), (3, BUMPLESS_WEIGHT))[:max(0, order - 2)]:  # a filter of order 5 has both
        r0 = residual(level)
        J = np.empty((r0.size, nv))
        for j in range(nv):
            C[level, j] = 1.0
            J[:, j] = residual(level) - r0
            C[level, j] = 0.0
        A = J * omega ** level  # in units of omega^level: the filter's own scale for this derivative
        y = np.linalg.lstsq(np.vstack([A, weight * np.eye(nv)]), np.concatenate([-r0, np.zeros(nv)]), rcond=None)[0]
        C[level] = y * omega ** level
    return C.ravel()


def cable_command(sc: Loaded, x: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """The command v = [U; lam_null] whose desired tensions lie along the cables q_i of the rigid state x,
    with mu_i's tension along each (at least tension_min): any tensions are some command, since the wrench
    (U) and the null space (lam_null) span all of them.  So the inner loops are asked for no cable error."""
    from cablesus.model import loader

    lay, n = sc.layouts, sc.n
    vals = lay.x.unpack(x)
    q = np.array([vals[f"q_{i}"] for i in range(n)])
    T = np.maximum(np.einsum("ij,ij->i", q, mu), sc.control.mpc.tension_min)
    R = vals["R_p"]
    lam = np.concatenate([R.T @ (T[i] * q[i]) for i in range(n)])  # tensions along the cables, plate frame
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
    return np.concatenate([U, lam_null])


def initial_command(sc: Loaded, x: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(x0, v0): the initial state with every "commanded" cable and quadrotor attitude set from the predictive
    controller's own commands, and the command the filter starts on (``bumpless_start`` adds its derivatives).

    Cables set "commanded" start along the first target's tensions.  Then v0 is the command whose desired
    tensions lie along the *actual* cables (``cable_command``), with the target's tension along each: the
    first sample's target is that command itself (``Planner.sample``), so v0 is the target, and the inner
    loops start with no cable error whatever the cables' directions."""
    from cablesus.layout import command_size
    from cablesus.model import loader

    lay, n, nv, order = sc.layouts, sc.n, command_size(sc.n), filter_order(sc)
    signals = loader.load("closed_loop_mpc_signals", family=sc.family)
    omega = sc.control.mpc.command_bandwidth

    def evaluate(x_: np.ndarray, v: np.ndarray) -> dict:
        """The signals with the filter at rest at v."""
        c = np.concatenate([v, np.zeros(order * nv - v.size)])
        return {k: np.asarray(val).ravel() for k, val in
                signals.call({"x": x_, "p": sc.p, "k": sc.k, "c": c, "target": v[:nv], "omega": omega}).items()}

    vals = lay.x.unpack(x)
    cables, attitudes = sc.commanded
    mu_plan = evaluate(x, target)["tension"].reshape(n, 3)
    align_cables(vals, mu_plan, cables)
    x = lay.x.pack(vals)
    v0 = cable_command(sc, x, mu_plan)
    align_attitudes(vals, evaluate(x, v0)["thrust"].reshape(n, 3), attitudes)
    return lay.x.pack(vals), v0
