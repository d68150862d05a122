"""The paper's system, Section II-A: energies, virtual work, equations of motion.

Two systems are built from the same kinematics:

* the full system -- plate, ball, N cables and N quadrotors (the paper's N = 3) -- on
  SO(3) x R^3 x R^2 x (S^2 x SO(3))^N, driven by the thrust vectors
  u_i = f_i R_i e3 and the moments M_i;
* the ball-plate subsystem, driven by the cable forces mu_i acting at the
  attachment points (the paper's decoupled system (16)-(18)).

Each is a ``MechanicalSystem`` whose residual equations come out of T, U and
the virtual work by ``derive.mechanics``; nothing here is an equation of motion.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache

import sympy as sp

from cablesus.layout import DIRECTION, N_QUAD, ROTATION, layouts
from derive import loads
from derive.mechanics import Coordinate, Direction, Euclidean, MechanicalSystem, Rotation
from derive.symbolic import E3, E_PLANE, Symbols, hat, vector_symbols


def _sym(J: sp.Matrix) -> sp.Matrix:
    # Only the symmetric part of an inertia enters 1/2 W^T J W.
    return (J + J.T) / 2


@dataclass
class Kinematics:
    """Positions and velocities of every body, from the state symbols."""

    x: Symbols
    p: Symbols
    qdot: list[sp.Matrix]  # derivation-only stand-ins for dq_i/dt
    up: sp.Matrix = field(default_factory=lambda: E3)  # against gravity, inertial (UP: as symbols)

    def ball_position(self) -> sp.Matrix:
        x = self.x
        return x["o_p"] + x["R_p"] * E_PLANE * x["r_b"]

    def ball_velocity(self) -> sp.Matrix:
        x = self.x
        R, W = x["R_p"], x["W_p"]
        return x["v_p"] + R * hat(W) * E_PLANE * x["r_b"] + R * E_PLANE * x["v_b"]

    def attachment_position(self, i: int) -> sp.Matrix:
        return self.x["o_p"] + self.x["R_p"] * self.p[f"x_{i}"]

    def quad_position(self, i: int) -> sp.Matrix:
        return self.attachment_position(i) + self.p.scalar(f"l_{i}") * self.x[f"q_{i}"]

    def quad_velocity(self, i: int) -> sp.Matrix:
        x, p = self.x, self.p
        return (x["v_p"] + x["R_p"] * hat(x["W_p"]) * p[f"x_{i}"]
                + p.scalar(f"l_{i}") * self.qdot[i])

    def body_point(self, body: str, i: int | None = None) -> tuple[sp.Matrix, sp.Matrix]:
        """A body's centre of mass and its inertial velocity (where its loads act)."""
        if body == "plate":
            return self.x["o_p"], self.x["v_p"]
        if body == "ball":
            return self.ball_position(), self.ball_velocity()
        return self.quad_position(i), self.quad_velocity(i)

    def load_forces(self, body: str, i: int | None = None) -> list[sp.Matrix]:
        """The force of every declared load on a body (derive.loads)."""
        v = self.body_point(body, i)[1]
        return [ld.force(v, self.p, i) for ld in loads.on(body)]

    # -- energies, term by term as printed in Section II-A ------------------
    # A point moving with inertial velocity a + R_p b (a inertial, b in the
    # plate frame) has 1/2 m |a + R_p b|^2 = 1/2 m (|a|^2 + 2 a.R_p b + |b|^2)
    # on SO(3).  We use the right-hand side: it is the same function on the
    # configuration manifold, and the Lagrange-d'Alembert equations only see T
    # there (every variation and every flow is tangent to SO(3)), while it
    # keeps R_p^T R_p products -- identities on SO(3) -- out of the equations.
    # tests/test_derivation.py checks it equals the printed T on SO(3).
    def _point_energy(self, m: sp.Expr, a: sp.Matrix, b: sp.Matrix) -> sp.Expr:
        return m * (a.dot(a) + 2 * a.dot(self.x["R_p"] * b) + b.dot(b)) / 2

    def plate_energy(self) -> tuple[sp.Expr, sp.Expr]:
        x, p = self.x, self.p
        g, m = p.scalar("g"), p.scalar("m_p")
        T = m * x["v_p"].dot(x["v_p"]) / 2 + (x["W_p"].T * _sym(p["J_p"]) * x["W_p"])[0] / 2
        return T, m * g * self.up.dot(x["o_p"])

    def ball_energy(self) -> tuple[sp.Expr, sp.Expr]:
        p = self.p
        g, m = p.scalar("g"), p.scalar("m_b")
        x = self.x
        body = hat(x["W_p"]) * E_PLANE * x["r_b"] + E_PLANE * x["v_b"]
        return self._point_energy(m, x["v_p"], body), m * g * self.up.dot(self.ball_position())

    def quad_energy(self, i: int) -> tuple[sp.Expr, sp.Expr]:
        x, p = self.x, self.p
        g, m = p.scalar("g"), p.scalar(f"m_{i}")
        Wi = x[f"W_{i}"]
        inertial = x["v_p"] + p.scalar(f"l_{i}") * self.qdot[i]
        T = (self._point_energy(m, inertial, hat(x["W_p"]) * p[f"x_{i}"])
             + (Wi.T * _sym(p[f"J_{i}"]) * Wi)[0] / 2)
        return T, m * g * self.up.dot(self.quad_position(i))


@dataclass
class Accelerations:
    """Symbols for the second-order unknowns, one block per velocity field."""

    a_p: sp.Matrix
    dW_p: sp.Matrix
    a_b: sp.Matrix
    dw: list[sp.Matrix]
    dW: list[sp.Matrix]

    @classmethod
    def make(cls, n: int) -> Accelerations:
        return cls(vector_symbols("a_p", 3), vector_symbols("dW_p", 3), vector_symbols("a_b", 2),
                   [vector_symbols(f"dw_{i}", 3) for i in range(n)],
                   [vector_symbols(f"dW_{i}", 3) for i in range(n)])

    def by_velocity(self) -> dict[str, sp.Matrix]:
        """Each acceleration block under the name of the velocity field it is the rate of."""
        out = {"v_p": self.a_p, "W_p": self.dW_p, "v_b": self.a_b}
        for i, (dw, dW) in enumerate(zip(self.dw, self.dW)):
            out[f"w_{i}"], out[f"W_{i}"] = dw, dW
        return out

    @property
    def ball_plate(self) -> sp.Matrix:
        """[ddot r_b; ddot o_p; dot W_p]: the order of the paper's M_bp."""
        return sp.Matrix.vstack(self.a_b, self.a_p, self.dW_p)

    def all(self) -> sp.Matrix:
        return sp.Matrix.vstack(self.ball_plate, *self.dw, *self.dW)


def coordinates(x: Symbols, qdot: list[sp.Matrix]) -> list[Coordinate]:
    """The configuration coordinates, read off the layout: each field with a rate field, by its kind
    (a direction's dq/dt is the derivation's stand-in qdot_i, later replaced by w_i x q_i)."""
    out: list[Coordinate] = []
    for fl in x.layout:
        if fl.kind == ROTATION:
            out.append(Rotation(fl.name, x[fl.name], x[fl.rate]))
        elif fl.kind == DIRECTION:
            out.append(Direction(fl.name, x[fl.name], qdot[x.layout.of_kind(DIRECTION).index(fl)], angular=x[fl.rate]))
        elif fl.rate is not None:
            out.append(Euclidean(fl.name, x[fl.name], x[fl.rate]))
    return out


def state_rates(x: Symbols, accelerations: dict[str, sp.Matrix]) -> dict[sp.Symbol, sp.Expr]:
    """d/dt of every state symbol, read off the layout's kinds (the SymPy twin of ``cablesus.layout.so3.state_rates``):
    R hat(W) for a rotation, w x q for a direction, the velocity for a coordinate, and
    ``accelerations[name]`` (the unknowns) for each velocity field."""
    rates: dict[sp.Symbol, sp.Expr] = {}
    for fl in x.layout:
        block = x[fl.name]
        if fl.kind == ROTATION:
            value = block * hat(x[fl.rate])
        elif fl.kind == DIRECTION:
            value = hat(x[fl.rate]) * block
        elif fl.rate is not None:
            value = x[fl.rate]
        else:
            value = accelerations[fl.name]
        rates.update(zip(block, value))
    return rates


@dataclass
class DerivedSystem:
    x: Symbols
    p: Symbols
    acc: Accelerations
    kin: Kinematics
    system: MechanicalSystem
    T: sp.Expr
    U: sp.Expr
    virtual_work: sp.Expr
    equations: dict[str, sp.Matrix]
    u: Symbols | None = None             # the full system's inputs
    mu: list[sp.Matrix] | None = None    # the ball-plate system's cable forces


@cache
def full_system(n: int = N_QUAD) -> DerivedSystem:
    """Plate, ball, n cables and n quadrotors: equations (5)-(9) in residual form."""
    lay = layouts(n)
    x, p, u = Symbols(lay.x), Symbols(lay.p), Symbols(lay.u)
    acc = Accelerations.make(n)
    qdot = [vector_symbols(f"qdot_{i}", 3) for i in range(n)]
    kin = Kinematics(x, p, qdot)

    coords = coordinates(x, qdot)
    system = MechanicalSystem(coords, state_rates(x, acc.by_velocity()))

    T, V = energies(kin, n)
    dW = actuator_work(kin, system, coords, u, n) + load_work(kin, system, n)
    return DerivedSystem(x, p, acc, kin, system, T, V, dW, system.equations(T, V, dW), u=u)


def energies(kin: Kinematics, n: int) -> tuple[sp.Expr, sp.Expr]:
    """T and U of plate, ball and n quadrotors (each body's terms as printed in Section II-A)."""
    parts = [kin.plate_energy(), kin.ball_energy()] + [kin.quad_energy(i) for i in range(n)]
    return sp.Add(*[t for t, _ in parts]), sp.Add(*[v for _, v in parts])


def actuator_work(kin: Kinematics, system: MechanicalSystem, coords: list, u: Symbols, n: int) -> sp.Expr:
    """Virtual work of the thrusts f_i R_i e3 (at the quadrotors) and the moments M_i."""
    eta = {c.name: c.variation for c in coords}
    dW = sp.Integer(0)
    for i in range(n):
        thrust = u.scalar(f"f_{i}") * kin.x[f"R_{i}"] * E3
        dW += thrust.dot(system.vary(kin.quad_position(i))) + u[f"M_{i}"].dot(eta[f"R_{i}"])
    return dW


def load_work(kin: Kinematics, system: MechanicalSystem, n: int, bodies=loads.BODIES) -> sp.Expr:
    """Virtual work of every declared load (derive.loads) on the given bodies, each at its centre of mass."""
    dW = sp.Integer(0)
    for body in bodies:
        for i in (range(n) if body == "quadrotor" else [None]):
            point = kin.body_point(body, i)[0]
            for force in kin.load_forces(body, i):
                dW += force.dot(system.vary(point))
    return dW


UP = vector_symbols("up", 3)
"""The direction against gravity as symbols (inertial; E3 on the plant): ``ball_plate_system(n, True)`` derives
with it, so that a rotation of the world can carry gravity with it (``derive.structure.plate_frame_blocks``)."""


@cache
def ball_plate_system(n: int = N_QUAD, symbolic_up: bool = False) -> DerivedSystem:
    """Plate and ball driven by the n cable forces mu_i: equations (16)-(18); gravity along -UP where
    ``symbolic_up``."""
    lay = layouts(n)
    x, p = Symbols(lay.x_bp), Symbols(lay.p)
    acc = Accelerations.make(n)
    kin = Kinematics(x, p, [], UP if symbolic_up else E3)
    coords = coordinates(x, [])
    system = MechanicalSystem(coords, state_rates(x, acc.by_velocity()))
    parts = [kin.plate_energy(), kin.ball_energy()]
    T = sp.Add(*[t for t, _ in parts])
    V = sp.Add(*[v for _, v in parts])
    mu = [vector_symbols(f"mu_{i}", 3) for i in range(n)]
    dW = (sp.Add(*[mu[i].dot(system.vary(kin.attachment_position(i))) for i in range(n)])
          + load_work(kin, system, n, ("plate", "ball")))
    return DerivedSystem(x, p, acc, kin, system, T, V, dW, system.equations(T, V, dW), mu=mu)
