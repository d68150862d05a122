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
  right-hand side; ``mode_dynamics`` solves it (a QR factorization written out in SX).
* **Guards.**  A taut cable goes slack when its tension would turn negative;
  a slack one becomes taut when rho_i reaches l_i while growing.
* **Impact.**  When cables snap taut the velocities jump,
  v+ = v- - M^{-1} G^T lambda with G v+ = 0, where M is the kinetic energy's
  Hessian in the generalized velocities and G holds the rows rho_i' of the
  cables taut after the impact plus q_i . w_i (kept 0).  Cable impulses are
  internal, so momentum and angular momentum are conserved, and the kinetic
  energy cannot grow (an inelastic impact).

This module only derives; cablesus/run/hybrid.py runs the modes, events and
impacts (docs/slack.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import casadi as ca
import sympy as sp

from cablesus.layout import N_QUAD, Field, VectorLayout, layouts, slack_state, so3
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


def unknowns_layout(n: int) -> VectorLayout:
    """The mode system's unknowns z: the rate of each velocity field of x_slack (under the field's name), in
    the paper's ball-plate order first, then the cable tensions."""
    xl = slack_state(n)
    names = ["v_b", "v_p", "W_p", *[f"w_{i}" for i in range(n)], "rho_dot", *[f"W_{i}" for i in range(n)]]
    return VectorLayout("z", [Field(name, xl.field(name).shape, "-", f"d/dt {name}") for name in names]
                        + [Field("tension", (n,), "N", "cable tensions")], "unknowns of a mode")


def velocities_layout(n: int) -> VectorLayout:
    """nu, the generalized velocities of the impact map: x_slack's velocity fields."""
    xl = slack_state(n)
    names = ["v_p", "W_p", "v_b", *[f"w_{i}" for i in range(n)], "rho_dot", *[f"W_{i}" for i in range(n)]]
    return VectorLayout("nu", [xl.field(name) for name in names], "generalized velocities")


def _unknowns(s: SlackSystem) -> sp.Matrix:
    by_name = {**s.acc.by_velocity(), "rho_dot": s.ddrho, "tension": s.tension}
    return sp.Matrix.vstack(*[by_name[name] for name in unknowns_layout(s.n).names])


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


def mode_system_function(s: SlackSystem) -> ca.Function:
    """``slack_mode_system(x, u, p, taut) -> A, b``: the mode's linear system A z = b (``mode_residuals``) in
    the unknowns z of ``unknowns_layout``."""
    taut_sym = vector_symbols("taut", s.n)
    res = mode_residuals(s, taut_sym)
    z = _unknowns(s)
    A_sym = jacobian(res, z)
    b_sym = -res.xreplace({v: 0 for v in z})
    x, u, p, taut = _inputs(s.n)
    conv = _converter(s, x, u, p, taut_sym, taut)
    A, b = conv.matrix(A_sym), conv.matrix(b_sym)
    return ca.Function("slack_mode_system", [x, u, p, taut], ca.cse([A, b]), ["x", "u", "p", "taut"], ["A", "b"])


def mode_dynamics_function(mode_system: ca.Function, n: int) -> ca.Function:
    """``slack_dynamics(x, u, p, taut) -> xdot, tension``: the mode's system solved by a QR factorization
    written out in SX, xdot of x_slack by the layout's kinematics (``cablesus.layout.so3.state_rates``).

    Written out, the 32 x 32 solve is straight-line code: 23 k instructions in all against CasADi's sparse QR
    at run time (an MX ``LinsolQr``), which took 16.7-16.9 us per evaluation in a C loop, three times the whole
    controller's closed loop (docs/slack.md)."""
    x, u, p, taut = (ca.SX.sym(name, mode_system.sparsity_in(j)) for j, name in enumerate(("x", "u", "p", "taut")))
    A, b = mode_system(x, u, p, taut)
    sol = ca.solve(A, b)
    Z = unknowns_layout(n)
    z = {f.name: sol[Z.slice(f.name)] for f in Z}
    tension = z.pop("tension")
    xdot = so3.state_rates(slack_state(n), x, z)
    return ca.Function("slack_dynamics", [x, u, p, taut], ca.cse([xdot, tension]), ["x", "u", "p", "taut"],
                       ["xdot", "tension"])


@dataclass
class ImpactTerms:
    """The kinetic energy T on the velocities, nu (``velocities_layout``) and the SX converter bound to
    fresh inputs (x, p, taut): what the impact and the energy are built from."""

    conv: SympyToSX
    x: ca.SX
    p: ca.SX
    taut: ca.SX
    T: sp.Expr
    nu: sp.Matrix

    @classmethod
    def of(cls, s: SlackSystem) -> ImpactTerms:
        nu = sp.Matrix.vstack(*[s.x[name] for name in velocities_layout(s.n).names])
        T_vel = s.system.on_velocities(sp.Matrix([s.T]))[0]
        x, _, p, taut = _inputs(s.n)
        # the actuators do no work in an impact: u = 0
        conv = _converter(s, x, ca.SX.zeros(layouts(s.n).u.size), p, vector_symbols("taut", s.n), taut)
        return cls(conv, x, p, taut, T_vel, nu)


def impact_system_function(s: SlackSystem, t: ImpactTerms) -> ca.Function:
    """``slack_impact_system(x, p, taut) -> K, rhs, M, nu``: the KKT system of the impact (module doc) on
    the generalized velocities nu, M the kinetic energy's Hessian in them."""
    n, V = s.n, velocities_layout(s.n)
    conv, taut = t.conv, t.taut
    M = conv.matrix(sp.hessian(t.T, t.nu))
    nu_sx = conv.matrix(t.nu)
    G = ca.SX(2 * n, V.size)
    for i in range(n):
        G[i, V.slice("rho_dot").start + i] = taut[i]  # taut after the impact: rho_dot_i+ = 0
        for j in range(3):                              # every cable: q_i . w_i+ = 0
            G[n + i, V.slice(f"w_{i}").start + j] = conv.matrix(s.x[f"q_{i}"])[j]
    # slack rows carry a zero constraint: give them an identity in the multiplier block to keep KKT regular
    reg = ca.diag(ca.vertcat(1 - taut, ca.SX.zeros(n)))
    K = ca.blockcat([[M, G.T], [G, -reg]])
    rhs = ca.vertcat(ca.mtimes(M, nu_sx), ca.SX.zeros(2 * n))
    return ca.Function("slack_impact_system", [t.x, t.p, taut], ca.cse([K, rhs, M, nu_sx]), ["x", "p", "taut"],
                       ["K", "rhs", "M", "nu"])


def impact_function(impact_system: ca.Function, n: int) -> ca.Function:
    """``slack_impact(x, p, taut) -> x_plus, impulse``: the KKT system solved (sparse QR), nu+ written back
    into x_slack."""
    x, p, taut = (ca.MX.sym(name, impact_system.sparsity_in(j)) for j, name in enumerate(("x", "p", "taut")))
    K, rhs, _, _ = impact_system(x, p, taut)
    sol = ca.solve(K, rhs, "qr")
    V, xl = velocities_layout(n), slack_state(n)
    nu_plus, impulse = sol[:V.size], sol[V.size:V.size + n]
    pieces = []
    for f in xl:
        if f.name not in V:
            pieces.append(x[xl.slice(f.name)])
        elif f.name == "rho_dot":  # cable by cable, as the committed artifacts were generated
            start = V.slice(f.name).start
            pieces += [nu_plus[start + i:start + i + 1] for i in range(n)]
        else:
            pieces.append(nu_plus[V.slice(f.name)])
    return ca.Function("slack_impact", [x, p, taut], [ca.vertcat(*pieces), impulse], ["x", "p", "taut"],
                       ["x_plus", "impulse"])


def energy_function(s: SlackSystem, t: ImpactTerms) -> ca.Function:
    """``slack_energy(x, p) -> T, U``: the kinetic and potential energy of the slack-cable model."""
    return ca.Function("slack_energy", [t.x, t.p], ca.cse([t.conv(t.T), t.conv(s.U)]), ["x", "p"], ["T", "U"])


def slack_functions(n: int = N_QUAD) -> dict[str, ca.Function]:
    """``slack_mode_system``, ``slack_dynamics``, ``slack_impact`` and ``slack_energy`` for n quadrotors."""
    s = slack_system(n)
    mode_system = mode_system_function(s)
    terms = ImpactTerms.of(s)
    impact_system = impact_system_function(s, terms)
    return {"slack_mode_system": mode_system, "slack_dynamics": mode_dynamics_function(mode_system, n),
            "slack_impact": impact_function(impact_system, n), "slack_energy": energy_function(s, terms)}


def guards(x: ca.MX, tension: ca.MX, p: ca.MX, taut: ca.MX, n: int) -> ca.MX:
    """Per cable: the tension while taut (goes slack when it turns negative), l_i - rho_i while slack."""
    lay, xl = layouts(n), slack_state(n)
    lengths = ca.vertcat(*[p[lay.p.slice(f"l_{i}")] for i in range(n)])
    return taut * tension + (1 - taut) * (lengths - x[xl.slice("rho")])
