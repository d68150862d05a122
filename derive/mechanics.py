"""The Lagrange--d'Alembert principle on R^n x SO(3) x S^2, by program.

A system is given by its kinetic energy T, potential energy U and virtual work
dW, each a SymPy expression in the configuration and velocity symbols.  Each
configuration variable has a kind that fixes its admissible variations and
hence its Euler--Lagrange operator (the D-operators of the paper):

* ``Euclidean`` (x, v = dx/dt), variation dx:
  ``d/dt D_v L - D_x L = Q_x``
* ``Rotation`` (R, Omega), ``dR = R hat(eta)``, ``dOmega = d/dt eta + Omega x eta``:
  ``d/dt D_Omega L + Omega x D_Omega L - D_R L = Q_eta``, with
  ``D_R L . eta = d/ds L(R (I + s hat(eta)))`` at s = 0
* ``Direction`` (q on S^2, dq/dt = w x q), ``dq = xi x q``:
  ``hat(q) (d/dt D_qdot L - D_q L) = Q_xi``

The generalized forces Q are the gradients of dW in the variation symbols,
where dW is written with ``vary``, the first variation of any configuration
expression (``vary(R x) = R hat(eta) x`` and so on).  Nothing about the
particular bodies is assumed here: the equations come out of T, U and dW alone.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import sympy as sp

from derive.symbolic import gradient, hat, vector_symbols


@dataclass
class Coordinate:
    name: str
    config: sp.Matrix
    velocity: sp.Matrix
    variation: sp.Matrix = field(init=False)

    def config_variation(self) -> dict[sp.Symbol, sp.Expr]:
        raise NotImplementedError

    def d_operators(self, L: sp.Expr, on_velocities: Callable[[sp.Matrix], sp.Matrix]
                    ) -> tuple[sp.Matrix, sp.Matrix]:
        """The paper's (D_velocity L, D_configuration L)."""
        raise NotImplementedError

    def euler_lagrange(self, L: sp.Expr, ddt: Callable[[sp.Matrix], sp.Matrix],
                       on_velocities: Callable[[sp.Matrix], sp.Matrix]) -> sp.Matrix:
        raise NotImplementedError


@dataclass
class Euclidean(Coordinate):
    def __post_init__(self) -> None:
        self.variation = vector_symbols(f"delta_{self.name}", len(self.config))

    def config_variation(self) -> dict[sp.Symbol, sp.Expr]:
        return dict(zip(self.config, self.variation))

    def d_operators(self, L, on_velocities):
        return (on_velocities(gradient(L, self.velocity)),
                on_velocities(gradient(L, self.config)))

    def euler_lagrange(self, L, ddt, on_velocities):
        D_v, D_x = self.d_operators(L, on_velocities)
        return ddt(D_v) - D_x


@dataclass
class Rotation(Coordinate):
    def __post_init__(self) -> None:
        self.variation = vector_symbols(f"eta_{self.name}", 3)

    def config_variation(self) -> dict[sp.Symbol, sp.Expr]:
        dR = self.config * hat(self.variation)
        return {self.config[j, k]: dR[j, k] for j in range(3) for k in range(3)}

    def d_operators(self, L, on_velocities):
        D_W = on_velocities(gradient(L, self.velocity))
        dL = sum(sp.diff(L, s) * d for s, d in self.config_variation().items())
        return D_W, on_velocities(gradient(dL, self.variation))

    def euler_lagrange(self, L, ddt, on_velocities):
        D_W, D_R = self.d_operators(L, on_velocities)
        return ddt(D_W) + hat(self.velocity) * D_W - D_R


@dataclass
class Direction(Coordinate):
    """q on S^2.  ``velocity`` holds stand-in symbols for dq/dt during the
    derivation; ``angular`` is the state's w, and dq/dt = w x q."""

    angular: sp.Matrix = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        self.variation = vector_symbols(f"xi_{self.name}", 3)

    def config_variation(self) -> dict[sp.Symbol, sp.Expr]:
        dq = hat(self.variation) * self.config
        return dict(zip(self.config, dq))

    def velocity_value(self) -> sp.Matrix:
        return hat(self.angular) * self.config

    def d_operators(self, L, on_velocities):
        return (on_velocities(gradient(L, self.velocity)),
                on_velocities(gradient(L, self.config)))

    def euler_lagrange(self, L, ddt, on_velocities):
        D_qd, D_q = self.d_operators(L, on_velocities)
        return hat(self.config) * (ddt(D_qd) - D_q)


class MechanicalSystem:
    """Collects coordinates and the time derivative of every state symbol."""

    def __init__(self, coordinates: list[Coordinate], rates: dict[sp.Symbol, sp.Expr]) -> None:
        self.coordinates = {c.name: c for c in coordinates}
        self.rates = rates
        self._rate_order = list(rates)
        self._velocity_subs: dict[sp.Symbol, sp.Expr] = {}
        self._variation: dict[sp.Symbol, sp.Expr] = {}
        for c in coordinates:
            self._variation.update(c.config_variation())
            if isinstance(c, Direction):
                self._velocity_subs.update(zip(c.velocity, c.velocity_value()))

    def on_velocities(self, m: sp.Matrix) -> sp.Matrix:
        """Replace derivation-only velocity symbols (dq/dt) by their state values."""
        return m.xreplace(self._velocity_subs) if self._velocity_subs else m

    def ddt(self, m: sp.Matrix) -> sp.Matrix:
        """Total time derivative along the state's rates (chain rule)."""
        m = sp.Matrix(m)
        out = sp.zeros(*m.shape)
        for idx in range(len(m)):
            e = m[idx]
            free = e.free_symbols
            out[idx] = sp.Add(*[sp.diff(e, s) * self.rates[s] for s in self._rate_order if s in free])
        return out

    def vary(self, m: sp.Matrix) -> sp.Matrix:
        """First variation of a configuration expression."""
        m = sp.Matrix(m)
        out = sp.zeros(*m.shape)
        for idx in range(len(m)):
            e = m[idx]
            out[idx] = sp.Add(*[sp.diff(e, s) * d for s, d in self._variation.items() if s in e.free_symbols])
        return out

    def equations(self, T: sp.Expr, U: sp.Expr, virtual_work: sp.Expr) -> dict[str, sp.Matrix]:
        """Residual ``EL(L) - Q`` of every coordinate; each must vanish."""
        L = T - U
        dW = virtual_work
        eqs = {}
        for name, c in self.coordinates.items():
            el = c.euler_lagrange(L, self.ddt, self.on_velocities)
            Q = self.on_velocities(gradient(dW, c.variation))  # a load may depend on the velocities
            eqs[name] = el - Q
        return eqs

    def d_operators(self, T: sp.Expr, U: sp.Expr) -> dict[str, tuple[sp.Matrix, sp.Matrix]]:
        L = T - U
        return {name: c.d_operators(L, self.on_velocities) for name, c in self.coordinates.items()}

    def generalized_forces(self, virtual_work: sp.Expr) -> dict[str, sp.Matrix]:
        dW = virtual_work
        return {name: self.on_velocities(gradient(dW, c.variation)) for name, c in self.coordinates.items()}
