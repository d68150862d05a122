"""The applied loads of the model: each force declared once, as data.

A ``Load`` is a force on one kind of body, given as a function of that body's
centre-of-mass velocity and the parameters; it acts at the body's centre of
mass, so its virtual work is ``F . vary(position)``.  ``derive.model`` adds the
work of every load in ``LOADS`` to the rigid plant, to the ball-plate
reduction (the plate's and the ball's loads: they enter N1 and N2, so the PFL
knows them) and to the slack plant; ``derive.plant`` adds the quadrotors'
loads to Newton's law for the cable tension, and ``derive.controller`` makes
each quadrotor's thrust cancel its own loads.  Adding a force is one entry
here and, if it has parameters, their declaration in ``cablesus.layout``
(docs/extending.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import sympy as sp

from derive.symbolic import Symbols

BODIES = ("plate", "ball", "quadrotor")
"""The bodies a load can act on; a quadrotor load acts on each quadrotor i = 0 .. N-1."""


@dataclass(frozen=True)
class Load:
    """``force(v, p, i)``: the force (inertial, 3) on the body whose centre of mass moves at ``v``;
    ``i`` is the quadrotor's index (None for the plate and the ball)."""

    name: str
    body: str
    force: Callable[[sp.Matrix, Symbols, int | None], sp.Matrix]
    doc: str

    def __post_init__(self) -> None:
        if self.body not in BODIES:
            raise ValueError(f"load {self.name!r}: body must be one of {BODIES}, not {self.body!r}")


SPEED_EPS = sp.Rational(1, 10**5)
"""m/s: the drag's speed is sqrt(|v_rel|^2 + SPEED_EPS^2), smooth at v_rel = 0 (the exact |v| v has no third
derivative there, which the command feedforward and the linearization take); the force differs from the
exact one by at most c2 SPEED_EPS^2 / 2 = 5e-11 c2 N."""


def aerodynamic_drag(coefficients: str) -> Callable[[sp.Matrix, Symbols, int | None], sp.Matrix]:
    """-(c1 + c2 |v_rel|) v_rel with v_rel = v - wind, the coefficients [c1, c2] in parameter field
    ``coefficients`` (``{i}`` is the quadrotor's index)."""

    def force(v: sp.Matrix, p: Symbols, i: int | None) -> sp.Matrix:
        c1, c2 = p[coefficients.format(i=i)]
        v_rel = v - p["wind"]
        return -(c1 + c2 * sp.sqrt(v_rel.dot(v_rel) + SPEED_EPS ** 2)) * v_rel

    return force


LOADS: tuple[Load, ...] = (
    Load("plate_drag", "plate", aerodynamic_drag("drag_p"), "aerodynamic drag of the plate in the wind"),
    Load("quadrotor_drag", "quadrotor", aerodynamic_drag("drag_{i}"), "aerodynamic drag of each quadrotor"),
)
"""Every applied load besides gravity (in the potential energy), the actuators and the cables.  The ball has
none: the plate shields it."""


def on(body: str) -> tuple[Load, ...]:
    """The loads acting on one kind of body."""
    return tuple(ld for ld in LOADS if ld.body == body)
