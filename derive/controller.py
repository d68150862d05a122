"""Section III: the PFL controller, tension allocation, cable and attitude loops.

Built in CasADi SX on top of the derived plant functions (``derive.plant``):
the controller's model blocks are the derived M11, M12, M22, N1, N2, its PFL
terms and allocation are ``derive.allocation`` (shared with the predictive
controller's model), and its closed loops with the derived plants are
assembled in ``derive.closed_loop``, so nothing here re-states the plant.
Layers (docs/controller.md):

1. PFL: U2 = -k2 eta - k1 W_p, U1 as in (21) with the height error
   o_p - z_d e3; [F; tau] from the linearizing feedback.
   Written in the plate's frame (R_p^T U1, R_p^T F) on the derived ``plate_frame_blocks``.
2. Allocation: mu = diag(R_p) lam, lam = A^T (A A^T)^{-1} [R_p^T F; tau] + k_int N_A d:
   the paper's minimum-norm tensions, plus (k_int > 0) a pull along d, the
   attachments' outward in-plane directions from their centroid, projected
   on the null space of A (N_A = I - A^T (A A^T)^{-1} A), so the net force
   and torque on the plate do not change (docs/any_n.md).
3. u_par_i: (15) in projection form, u_par_i = q_i q_i^T (mu_i + m_i a_i)
   - m_i l_i |w_i|^2 q_i with a_i = U1 + R_p W^2 x_i - R_p x_i^ U2 + g e3.
4. u_perp_i: (32), cable direction tracking of q_id = mu_i / |mu_i|.
5. Attitude: R_id from b3 = u_i/|u_i|, b1 = e1; f_i = |u_i|; M_i from (35).

Command derivatives are exact directional derivatives (``jtimes``) along
documented vector fields:

* cable commands q_id(x_bp): along the *nominal* closed loop of the
  ball-plate system, N(x_bp) = [v_p; U1; R_p W^; U2; v_b; ddot r_b(U)], with
  ddot r_b = -M11^{-1}(N1 + M12 [U1; U2]) (ideal PFL).  It is the true
  derivative whenever the plate's accelerations are the PFL targets, i.e.
  when every actual cable tension is its mu_i.
* attitude commands u_i(x): along the plant itself, P(x) = full_dynamics(x,
  [f_i = |u_i(x)|, M_i = 0]).  The translational and cable rates depend on
  the thrust vectors f_i R_i e3 (state) and not on M_i, and u_i does not
  depend on W_i, so these are the true derivatives along the closed loop at
  every state: (36)-(37) hold exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import comb

import casadi as ca

from cablesus.layout import N_QUAD, command_size, layouts
from cablesus.layout.so3 import fields, hat, mat, vee
from derive.allocation import Allocation, allocation_matrix, ideal_rates, pfl_terms
from derive.plant import quadrotor_loads

E3 = ca.DM([0, 0, 1])
E1 = ca.DM([1, 0, 0])
E_PLANE = ca.DM([[1, 0], [0, 1], [0, 0]])


FILTER_ORDER = 5
"""Order of the command filter (a pole of that order at -omega): the attitude loop takes the fourth derivative
of the command (ddu), so the fifth is the first that may jump at a sample."""


@dataclass
class PFL:
    U1: ca.SX
    U2: ca.SX
    F: ca.SX
    tau: ca.SX
    mu: list[ca.SX]
    rddot: ca.SX  # ball acceleration under ideal PFL


class ControllerBuilder:
    """Symbolic controller for symbolic (x, p, k)."""

    def __init__(self, plant: dict[str, ca.Function], feedforward: bool = True, n: int = N_QUAD,
                 commanded: bool = False) -> None:
        """``commanded``: the outer law is replaced by an input ``v = [U1; U2; lam_null]`` (6 + 3N; the
        predictive controller's command, docs/transport.md): the desired plate accelerations and internal
        tensions (plate frame, projected on null(A) here, so they never change the wrench)."""
        self.plant, self.feedforward = plant, feedforward
        self.lay = lay = layouts(n)
        self.x, self.p, self.k = ca.SX.sym("x", lay.x.size), ca.SX.sym("p", lay.p.size), ca.SX.sym("k", lay.k.size)
        self.v = self.c = None
        self.command_inputs: list[tuple[str, ca.SX]] = []  # the command's state and drive, after (x, p, k)
        if commanded:
            # the command v passes through a critically damped filter of order FILTER_ORDER towards the plan's
            # target: c = [v; v'; ...; v^(order-1)] is a state, so v is C^(order-1); the loops differentiate
            # it four times (ddu), so every command derivative they take is continuous and exact
            m = command_size(n)
            self.c = ca.SX.sym("c", FILTER_ORDER * m)
            self.target, self.omega = ca.SX.sym("target", m), ca.SX.sym("omega")
            d = [self.c[j * m:(j + 1) * m] for j in range(FILTER_ORDER)]
            self.v = d[0]
            top = self.omega ** FILTER_ORDER * (self.target - d[0])
            for j in range(1, FILTER_ORDER):
                top = top - comb(FILTER_ORDER, j) * self.omega ** (FILTER_ORDER - j) * d[j]
            self.c_rate = ca.vertcat(*d[1:], top)
            self.command_inputs = [("c", self.c), ("target", self.target), ("omega", self.omega)]
        self.xs, self.ps, self.ks = fields(lay.x, self.x), fields(lay.p, self.p), fields(lay.k, self.k)

    # -- layers 1-2: a function of the ball-plate state only -------------------------
    def pfl(self, x_bp: ca.SX) -> PFL:
        """Layers 1-2 in the plate's frame: its acceleration and force as R_p^T U1 and R_p^T F, on the derived
        ``plate_frame_blocks`` (functions of body-frame quantities only), so that the four derivative levels
        the loops take never differentiate the R_p^T R_p = I products the inertial blocks carry
        (``closed_loop_signals`` 30,484 instructions against 40,065 for the same values, docs/controller.md)."""
        s, ps, ks = fields(self.lay.x_bp, x_bp), self.ps, self.ks
        R, W = mat(s["R_p"]), s["W_p"]
        blocks = self.plant["plate_frame_blocks"](x_bp, self.p)
        M11, N1 = blocks[0], blocks[3]
        eta = vee(R - R.T) / 2
        if self.v is None:
            U2 = -ks["k2"] * eta - ks["k1"] * W
            height = s["o_p"] - ks["z_d"] * E3
            U1_plate = (E3 * ca.dot(E3, -ks["k5"] * s["v_p"] - ks["k6"] * height)
                        + ca.mtimes(E_PLANE, -N1 + ca.mtimes(M11, ks["k4"] * s["r_b"] + ks["k3"] * s["v_b"]))
                        / ps["m_b"])
            U1 = ca.mtimes(R, U1_plate)
        else:
            U1, U2 = self.v[0:3], self.v[3:6]
            U1_plate = ca.mtimes(R.T, U1)
        wrench, rddot = pfl_terms(blocks, ca.vertcat(U1_plate, U2))
        alloc = Allocation(self.lay.n, self.p)
        lam = alloc.of_plate_wrench(wrench)
        d = self.spread_direction()
        lam = lam + ks["k_int"] * (d - alloc.range_part(d))
        if self.v is not None:
            extra = self.v[6:]
            lam = lam + extra - alloc.range_part(extra)
        return PFL(U1, U2, ca.mtimes(R, wrench[:3]), wrench[3:], alloc.inertial(R, lam), rddot)

    def _along(self, expr: ca.SX, state: ca.SX, rate: ca.SX) -> ca.SX:
        """d expr/dt along ``rate`` of ``state``, plus, for a commanded builder, along the command filter's
        own rate: one forward sweep along [rate; c_rate] of [state; c].  (Two sweeps, one per part, summed,
        cost 73,777 instructions in ``closed_loop_mpc_signals`` against 38,963, because the second sweep
        repeats the first's chain through every intermediate; the values agree to rounding, tested.)"""
        if self.c is None:
            return ca.jtimes(expr, state, rate)
        return ca.jtimes(expr, ca.vertcat(state, self.c), ca.vertcat(rate, self.c_rate))

    def spread_direction(self) -> ca.SX:
        """d: for each cable, the unit in-plane vector from the attachments' centroid to x_i (plate frame)."""
        xs = [self.ps[f"x_{i}"] for i in self.lay.quadrotors()]
        centre = sum(xs[1:], xs[0]) / self.lay.n
        out = []
        for xi in xs:
            v = ca.mtimes(ca.diag(ca.DM([1, 1, 0])), xi - centre)
            out.append(v / ca.sqrt(ca.dot(v, v) + 1e-12))  # an attachment at the centroid pulls nowhere
        return ca.vertcat(*out)

    def nominal_field(self, x_bp: ca.SX, law: PFL) -> ca.SX:
        """N(x_bp): the ball-plate system's rate under the ideal PFL of ``law`` (module doc)."""
        return ideal_rates(self.lay.x_bp, x_bp, law.U1, law.U2, law.rddot)

    # -- layers 3-4: thrust vectors, a function of (x_bp, q_i, w_i) ----------------------
    def thrusts(self) -> tuple[list[ca.SX], PFL, dict]:
        xs, ps, ks = self.xs, self.ps, self.ks
        x_bp = self.x[:self.lay.x_bp.size]
        law = self.pfl(x_bp)
        R, W = mat(xs["R_p"]), hat(xs["W_p"])
        nominal = self.nominal_field(x_bp, law)
        # each quadrotor's thrust cancels its own declared loads (derive.loads), so its cable sees the
        # paper's quadrotor: the tension (15) and the cable loop (32) hold as printed
        loads = quadrotor_loads(self.lay.n)
        D = loads(self.x, self.p) if loads is not None else None
        out, info = [], {"q_d": [], "w_d": [], "dw_d": [], "u_par": [], "u_perp": []}
        for i in self.lay.quadrotors():
            q, w = xs[f"q_{i}"], xs[f"w_{i}"]
            m, l, xi = ps[f"m_{i}"], ps[f"l_{i}"], ps[f"x_{i}"]
            mu = law.mu[i]
            a = law.U1 + ca.mtimes(R, ca.mtimes(W, ca.mtimes(W, xi))) - ca.mtimes(R, ca.mtimes(hat(xi), law.U2)) \
                + ps["g"] * E3
            u_par = q * ca.dot(q, mu + m * a) - m * l * ca.dot(w, w) * q
            q_d = mu / ca.norm_2(mu)
            if self.feedforward:
                dq_d = self._along(q_d, x_bp, nominal)
                ddq_d = self._along(dq_d, x_bp, nominal)
                w_d = ca.cross(q_d, dq_d)
                dw_d = ca.cross(q_d, ddq_d)
            else:
                w_d = dw_d = ca.SX.zeros(3)
            qh = hat(q)
            e_q = ca.cross(q_d, q)
            e_w = w + ca.mtimes(qh, ca.mtimes(qh, w_d))
            qdot = ca.cross(w, q)
            inner = (ks["k7"] * e_q + ks["k8"] * e_w + ca.dot(q, w_d) * qdot
                     + ca.mtimes(qh, ca.mtimes(qh, dw_d)))
            u_perp = -m * ca.mtimes(qh, ca.mtimes(qh, a)) + m * l * ca.mtimes(qh, inner)
            out.append(u_par + u_perp if D is None else u_par + u_perp - D[:, i])
            for key, val in (("q_d", q_d), ("w_d", w_d), ("dw_d", dw_d), ("u_par", u_par), ("u_perp", u_perp)):
                info[key].append(val)
        return out, law, info

    # -- layer 5: quadrotor attitude ---------------------------------------------------------
    @staticmethod
    def desired_attitude(u: ca.SX) -> ca.SX:
        b3 = u / ca.norm_2(u)
        B = hat(b3)
        c1 = -ca.mtimes(B, ca.mtimes(B, E1))
        c2 = ca.mtimes(B, E1)
        return ca.horzcat(c1 / ca.norm_2(c1), c2 / ca.norm_2(c2), b3)

    @classmethod
    def attitude_command(cls) -> ca.Function:
        """(u, du/dt, d2u/dt2) -> (R_d, Omega_d, dOmega_d/dt), by the chain rule through R_d(u)."""
        u, du, ddu = ca.SX.sym("u", 3), ca.SX.sym("du", 3), ca.SX.sym("ddu", 3)
        R_d = cls.desired_attitude(u)
        W_d = vee(ca.mtimes(R_d.T, ca.jtimes(R_d, u, du)))
        dW_d = ca.jtimes(W_d, ca.vertcat(u, du), ca.vertcat(du, ddu))
        return ca.Function("attitude_command", [u, du, ddu], [R_d, W_d, dW_d])

    def build(self) -> dict[str, ca.SX]:
        thrust, law, info = self.thrusts()
        u_stack = ca.vertcat(*thrust)
        f = [ca.norm_2(t) for t in thrust]
        if self.feedforward:
            # the plant's own rates with the commanded thrust magnitudes: exact
            # along the closed loop for everything u depends on (see module doc)
            inputs = ca.vertcat(*[ca.vertcat(f[i], ca.SX.zeros(3)) for i in self.lay.quadrotors()])
            field = self.plant["full_dynamics"](self.x, inputs, self.p)
            du = self._along(u_stack, self.x, field)
            ddu = self._along(du, self.x, field)
        else:
            du = ddu = ca.SX.zeros(u_stack.numel())
        u, e_R, e_W = self.attitude_loops(thrust, du, ddu, f)
        return {"u": u, "thrust": u_stack, "tension": ca.vertcat(*law.mu), "e_R": e_R,
                "e_W": e_W, "mu_norm": ca.vertcat(*[ca.norm_2(m) for m in law.mu]),
                "U1": law.U1, "U2": law.U2, "A": allocation_matrix(self.lay.n, self.p), "info": info, "du": du,
                "ddu": ddu}

    def attitude_loops(self, thrust: list[ca.SX], du: ca.SX, ddu: ca.SX, f: list[ca.SX] | None = None
                       ) -> tuple[ca.SX, ca.SX, ca.SX]:
        """Layer 5 for every quadrotor: u = [f_0; M_0; ...] tracking the thrust vectors ``thrust`` (u_i,
        inertial) with their time derivatives du, ddu (3N each; without feedforward W_d = dW_d = 0), and the
        stacked attitude errors e_R, e_W.  f_i = |u_i| (``f``: those norms, where the caller has them), M_i
        from (35)."""
        xs, ps, ks = self.xs, self.ps, self.ks
        f = f or [ca.norm_2(t) for t in thrust]
        controls, e_R_all, e_W_all = [], [], []
        command = self.attitude_command()
        for i in self.lay.quadrotors():
            u_i, du_i, ddu_i = thrust[i], du[3 * i:3 * i + 3], ddu[3 * i:3 * i + 3]
            R_d, W_d, dW_d = command(u_i, du_i, ddu_i)
            if not self.feedforward:
                W_d = dW_d = ca.SX.zeros(3)
            R, Wi, J = mat(xs[f"R_{i}"]), xs[f"W_{i}"], mat(ps[f"J_{i}"])
            RtRd = ca.mtimes(R.T, R_d)
            e_R = vee(ca.mtimes(R_d.T, R) - RtRd) / 2
            e_W = Wi - ca.mtimes(RtRd, W_d)
            eps = ks["eps"]
            M = (-ks["kR"] / eps ** 2 * e_R - ks["kW"] / eps * e_W + ca.cross(Wi, ca.mtimes(J, Wi))
                 - ca.mtimes(J, ca.mtimes(hat(Wi), ca.mtimes(RtRd, W_d)) - ca.mtimes(RtRd, dW_d)))
            controls += [f[i], M]
            e_R_all.append(e_R)
            e_W_all.append(e_W)
        return ca.vertcat(*controls), ca.vertcat(*e_R_all), ca.vertcat(*e_W_all)


class ThrustTracking:
    """The attitude loops alone, tracking thrust vectors the predictive controller plans (``[mpc] model =
    "thrust"``, docs/vehicles.md): the command c = [F_0; ...; F_{N-1}] (inertial, N) is a state that moves at
    the plan's rate ``F_rate``, held over a sample, so u_i = F_i, du_i = F_rate_i and ddu_i = 0 are exact and
    layer 5 (``ControllerBuilder.attitude_loops``, the paper's law with its feedforward) is all that runs:
    no PFL, no allocation, no cable loop -- the plan is the cable loop."""

    def __init__(self, plant: dict[str, ca.Function], n: int = N_QUAD) -> None:
        self.loops = ControllerBuilder(plant, feedforward=True, n=n)
        self.lay = self.loops.lay
        self.x, self.p, self.k = self.loops.x, self.loops.p, self.loops.k
        self.c = ca.SX.sym("c", 3 * n)
        self.F_rate = ca.SX.sym("F_rate", 3 * n)
        self.command_inputs = [("c", self.c), ("F_rate", self.F_rate)]
        self.c_rate = self.F_rate

    def build(self) -> dict[str, ca.SX]:
        n = self.lay.n
        thrust = [self.c[3 * i:3 * i + 3] for i in range(n)]
        u, e_R, e_W = self.loops.attitude_loops(thrust, self.F_rate, ca.SX.zeros(3 * n))
        return {"u": u, "thrust": self.c, "e_R": e_R, "e_W": e_W,
                "mu_norm": ca.vertcat(*[ca.norm_2(t) for t in thrust])}
