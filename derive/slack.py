"""Cables that can go slack: the plant with a radial coordinate per cable.

Quadrotor i sits at its attachment point plus rho_i q_i, with rho_i a free
Euclidean coordinate and q_i on S^2 as before.  The cable is the unilateral
constraint rho_i <= l_i, its tension T_i >= 0 the multiplier of rho_i = l_i:
the cable pulls the quadrotor towards the plate and the plate towards the
quadrotor, so its virtual work is -T_i delta rho_i.  Everything comes out of
T, U and the virtual work by ``derive.mechanics``, as for the rigid model.

* **Mode dynamics.**  For an active set ``taut`` (1: taut, 0: slack), the
  accelerations and the tensions solve one linear system: the residuals, the
  tangency q_i . dw_i = 0 (w_i stays normal to q_i), and per cable either
  rho_i'' = 0 (taut) or T_i = 0 (slack).  ``mode_system`` gives its matrix and
  right-hand side; ``mode_dynamics`` solves it (CasADi's sparse QR).
* **Guards.**  A taut cable goes slack when its tension would turn negative;
  a slack one becomes taut when rho_i reaches l_i while growing.
* **Impact.**  When cables snap taut the velocities jump,
  v+ = v- - M^{-1} G^T lambda with G v+ = 0, where M is the kinetic energy's
  Hessian in the generalized velocities and G holds the rows rho_i' of the
  cables taut after the impact plus q_i . w_i (kept 0).  Cable impulses are
  internal, so momentum and angular momentum are conserved, and the kinetic
  energy cannot grow (an inelastic impact).

This module only derives; cablesus/hybrid.py runs the modes, events and
impacts (docs/slack.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import casadi as ca
import sympy as sp

from cablesus.layout import N_QUAD, layouts, slack_state
from derive import so3
from derive.mechanics import MechanicalSystem
from derive.model import Accelerations, Kinematics, actuator_work, coordinates, energies, load_work, state_rates
from derive.symbolic import E3, Symbols, hat, jacobian, vector_symbols
from derive.to_casadi import SympyToSX


class SlackKinematics(Kinematics):
    """Quadrotor i at distance rho_i (a coordinate) instead of l_i along q_i."""

    def quad_position(self, i: int) -> sp.Matrix:
        return self.attachment_position(i) + self.x["rho"][i] * self.x[f"q_{i}"]

    def quad_velocity(self, i: int) -> sp.Matrix:
        x, p = self.x, self.p
        return (x["v_p"] + x["R_p"] * hat(x["W_p"]) * p[f"x_{i}"] + x["rho_dot"][i] * x[f"q_{i}"]
                + x["rho"][i] * self.qdot[i])

    def quad_energy(self, i: int) -> tuple[sp.Expr, sp.Expr]:
        x, p = self.x, self.p
        g, m = p.scalar("g"), p.scalar(f"m_{i}")
        Wi = x[f"W_{i}"]
        inertial = x["v_p"] + x["rho_dot"][i] * x[f"q_{i}"] + x["rho"][i] * self.qdot[i]
        J = (p[f"J_{i}"] + p[f"J_{i}"].T) / 2
        T = self._point_energy(m, inertial, hat(x["W_p"]) * p[f"x_{i}"]) + (Wi.T * J * Wi)[0] / 2
        return T, m * g * E3.dot(self.quad_position(i))


@dataclass
class SlackSystem:
    n: int
    x: Symbols
    p: Symbols
    u: Symbols
    acc: Accelerations
    ddrho: sp.Matrix
    tension: sp.Matrix
    kin: SlackKinematics
    system: MechanicalSystem
    T: sp.Expr
    U: sp.Expr
    equations: dict[str, sp.Matrix]


@cache
def slack_system(n: int = N_QUAD) -> SlackSystem:
    lay = layouts(n)
    x, p, u = Symbols(slack_state(n)), Symbols(lay.p), Symbols(lay.u)
    acc = Accelerations.make(n)
    ddrho, tension = vector_symbols("ddrho", n), vector_symbols("T", n)
    qdot = [vector_symbols(f"qdot_{i}", 3) for i in range(n)]
    kin = SlackKinematics(x, p, qdot)
    coords = coordinates(x, qdot)
    system = MechanicalSystem(coords, state_rates(x, {**acc.by_velocity(), "rho_dot": ddrho}))
    T, V = energies(kin, n)
    eta = {c.name: c.variation for c in coords}
    dW = (actuator_work(kin, system, coords, u, n) + load_work(kin, system, n)
          - tension.dot(eta["rho"]))
    return SlackSystem(n, x, p, u, acc, ddrho, tension, kin, system, T, V, system.equations(T, V, dW))


def _unknowns(s: SlackSystem) -> sp.Matrix:
    return sp.Matrix.vstack(s.acc.ball_plate, *s.acc.dw, s.ddrho, *s.acc.dW, s.tension)


def mode_residuals(s: SlackSystem, taut: sp.Matrix) -> sp.Matrix:
    """Every equation of the mode with active set ``taut``, affine in the unknowns."""
    eq = s.equations
    rows = [eq["r_b"], eq["o_p"], eq["R_p"]]
    for i in range(s.n):
        q = s.x[f"q_{i}"]
        # hat(q) E = 0 fixes E's part normal to q; q . dw_i = 0 adds the missing row (w_i stays normal to q_i)
        rows.append(eq[f"q_{i}"] + q * q.dot(s.acc.dw[i]))
    rows.append(eq["rho"])
    rows += [eq[f"R_{i}"] for i in range(s.n)]
    rows += [sp.Matrix([taut[i] * s.ddrho[i] + (1 - taut[i]) * s.tension[i]]) for i in range(s.n)]
    return sp.Matrix.vstack(*rows)


def _inputs(n: int):
    lay = layouts(n)
    return (ca.SX.sym("x", slack_state(n).size), ca.SX.sym("u", lay.u.size), ca.SX.sym("p", lay.p.size),
            ca.SX.sym("taut", n))


def _converter(s: SlackSystem, x, u, p, taut_sym: sp.Matrix, taut) -> SympyToSX:
    conv = SympyToSX({})
    for flat, sx in ((s.x.flat, x), (s.u.flat, u), (s.p.flat, p), (taut_sym, taut)):
        conv.bind({sym: sx[j] for j, sym in enumerate(flat)})
    return conv


def slack_functions(n: int = N_QUAD) -> dict[str, ca.Function]:
    """``slack_mode_system``, ``slack_dynamics``, ``slack_impact`` and ``slack_energy`` for n quadrotors."""
    s = slack_system(n)
    taut_sym = vector_symbols("taut", n)
    res = mode_residuals(s, taut_sym)
    z = _unknowns(s)
    A_sym = jacobian(res, z)
    b_sym = -res.xreplace({v: 0 for v in z})
    x, u, p, taut = _inputs(n)
    conv = _converter(s, x, u, p, taut_sym, taut)
    A, b = conv.matrix(A_sym), conv.matrix(b_sym)
    mode_system = ca.Function("slack_mode_system", [x, u, p, taut], ca.cse([A, b]), ["x", "u", "p", "taut"],
                              ["A", "b"])

    # the solved mode: xdot of x_slack and the tensions
    xm, um, pm, tm = (ca.MX.sym(name, v.sparsity()) for name, v in zip(("x", "u", "p", "taut"), (x, u, p, taut)))
    Am, bm = mode_system(xm, um, pm, tm)
    sol = ca.solve(Am, bm, "qr")
    xl = slack_state(n)
    k = {"a_b": 2, "a_p": 3, "dW_p": 3}
    off = 0
    part: dict[str, ca.MX] = {}
    for name, size in k.items():
        part[name] = sol[off:off + size]
        off += size
    dw = [sol[off + 3 * i: off + 3 * i + 3] for i in range(n)]
    off += 3 * n
    ddrho = sol[off:off + n]
    off += n
    dW = [sol[off + 3 * i: off + 3 * i + 3] for i in range(n)]
    off += 3 * n
    tension = sol[off:off + n]
    acc = {"v_p": part["a_p"], "W_p": part["dW_p"], "v_b": part["a_b"], "rho_dot": ddrho}
    for i in range(n):
        acc[f"w_{i}"], acc[f"W_{i}"] = dw[i], dW[i]
    xdot = so3.state_rates(xl, xm, acc)
    dynamics = ca.Function("slack_dynamics", [xm, um, pm, tm], [xdot, tension], ["x", "u", "p", "taut"],
                           ["xdot", "tension"])

    # the impact map on the generalized velocities nu = [v_p, W_p, v_b, w_i, rho_dot_i, W_i]
    X = s.x
    nu_blocks = [X["v_p"], X["W_p"], X["v_b"], *[X[f"w_{i}"] for i in range(n)],
                 *[sp.Matrix([X["rho_dot"][i]]) for i in range(n)], *[X[f"W_{i}"] for i in range(n)]]
    nu = sp.Matrix.vstack(*nu_blocks)
    T_vel = s.system.on_velocities(sp.Matrix([s.T]))[0]
    M_sym = sp.hessian(T_vel, nu)
    xs, _, ps, ts = _inputs(n)
    conv = _converter(s, xs, ca.SX.zeros(layouts(n).u.size), ps, taut_sym, ts)
    M = conv.matrix(M_sym)
    nu_sx = conv.matrix(nu)
    n_nu = nu.rows
    rho_rows = [8 + 3 * n + i for i in range(n)]
    w_rows = [8 + 3 * i for i in range(n)]
    G = ca.SX(2 * n, n_nu)
    for i in range(n):
        G[i, rho_rows[i]] = ts[i]          # taut after the impact: rho_dot_i+ = 0
        for j in range(3):                 # every cable: q_i . w_i+ = 0
            G[n + i, w_rows[i] + j] = conv.matrix(X[f"q_{i}"])[j]
    # slack rows carry a zero constraint: give them an identity in the multiplier block to keep KKT regular
    reg = ca.diag(ca.vertcat(1 - ts, ca.SX.zeros(n)))
    K = ca.blockcat([[M, G.T], [G, -reg]])
    rhs = ca.vertcat(ca.mtimes(M, nu_sx), ca.SX.zeros(2 * n))
    impact_fn = ca.Function("slack_impact_system", [xs, ps, ts], ca.cse([K, rhs, M, nu_sx]),
                            ["x", "p", "taut"], ["K", "rhs", "M", "nu"])
    xm2, pm2, tm2 = (ca.MX.sym(name, v.sparsity()) for name, v in zip(("x", "p", "taut"), (xs, ps, ts)))
    Km, rm, _, _ = impact_fn(xm2, pm2, tm2)
    solk = ca.solve(Km, rm, "qr")
    nu_plus, lam = solk[:n_nu], solk[n_nu:n_nu + n]
    # write nu+ back into the state
    x_plus = xm2
    slices = [xl.slice("v_p"), xl.slice("W_p"), xl.slice("v_b"), *[xl.slice(f"w_{i}") for i in range(n)],
              *[slice(xl.slice("rho_dot").start + i, xl.slice("rho_dot").start + i + 1) for i in range(n)],
              *[xl.slice(f"W_{i}") for i in range(n)]]
    pieces, cursor, ordered = [], 0, sorted(zip(slices, range(len(slices))), key=lambda t: t[0].start)
    offsets = []
    acc_off = 0
    for blk in nu_blocks:
        offsets.append(acc_off)
        acc_off += blk.rows
    for sl, j in ordered:
        if sl.start > cursor:
            pieces.append(x_plus[cursor:sl.start])
        pieces.append(nu_plus[offsets[j]:offsets[j] + (sl.stop - sl.start)])
        cursor = sl.stop
    if cursor < xl.size:
        pieces.append(x_plus[cursor:xl.size])
    x_new = ca.vertcat(*pieces)
    impact = ca.Function("slack_impact", [xm2, pm2, tm2], [x_new, lam], ["x", "p", "taut"], ["x_plus", "impulse"])

    T_sx, U_sx = conv(T_vel), conv(s.U)
    energy = ca.Function("slack_energy", [xs, ps], ca.cse([T_sx, U_sx]), ["x", "p"], ["T", "U"])
    return {"slack_mode_system": mode_system, "slack_dynamics": dynamics, "slack_impact": impact,
            "slack_energy": energy}


def guards(x: ca.MX, tension: ca.MX, p: ca.MX, taut: ca.MX, n: int) -> ca.MX:
    """Per cable: the tension while taut (goes slack when it turns negative), l_i - rho_i while slack."""
    lay, xl = layouts(n), slack_state(n)
    lengths = ca.vertcat(*[p[lay.p.slice(f"l_{i}")] for i in range(n)])
    return taut * tension + (1 - taut) * (lengths - x[xl.slice("rho")])



def closed_loop_slack(slack: dict[str, ca.Function], signals: ca.Function, n: int = N_QUAD,
                      name: str = "closed_loop_slack") -> ca.Function:
    """The closed loop of ``signals`` (it reads q_i, w_i of x) on the slack-cable plant.

    closed_loop_slack(x_slack, p, k, taut) -> xdot (of x_slack), tension (0 while slack), guard, min_mu.
    guard_i is the tension while taut and l_i - rho_i while slack: an event is a guard turning negative.
    A commanded body (``closed_loop_mpc_signals``) takes the commanded state x = [x_slack; c] and the
    command filter's ``target`` and ``omega`` as its last inputs: xdot = [xdot_slack; c_rate].
    """
    nx, ns = layouts(n).x.size, slack_state(n).size
    commanded = "c" in signals.name_in()
    nc = signals.sparsity_in("c").nnz() if commanded else 0
    x, p = ca.MX.sym("x", ns + nc), ca.MX.sym("p", layouts(n).p.size)
    k, taut = ca.MX.sym("k", signals.sparsity_in(2)), ca.MX.sym("taut", n)
    extra = [ca.MX.sym("target", signals.sparsity_in("target")), ca.MX.sym("omega")] if commanded else []
    command = {"c": x[ns:], "target": extra[0], "omega": extra[1]} if commanded else {}
    out = signals.call({"x": x[:nx], "p": p, "k": k, **command})
    xdot, tension = slack["slack_dynamics"](x[:ns], out["u"], p, taut)
    tension = taut * tension  # exactly 0 while slack
    if commanded:
        xdot = ca.vertcat(xdot, out["c_rate"])
    return ca.Function(name, [x, p, k, taut, *extra], [xdot, tension, guards(x[:ns], tension, p, taut, n),
                                                      out["min_mu"]],
                       ["x", "p", "k", "taut", *(["target", "omega"] if commanded else [])],
                       ["xdot", "tension", "guard", "min_mu"])
