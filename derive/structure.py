"""Read the structure off the derived equations: what couples to what, linearly.

Every residual is affine in the accelerations; this module splits each into
its coefficient blocks and *checks* the pattern the solver relies on, so that
a change to the model that breaks the pattern fails the derivation instead of
producing a wrong solve:

* the plate and ball equations couple [ddot r_b; ddot o_p; dot W_p] with
  every cable's dot w_i but with no quadrotor's dot W_i;
* cable i's equation involves only its own dot w_i, with coefficient
  m_i l_i^2 (|q_i|^2 I - q_i q_i^T) -- the projector onto the plane normal to
  q_i -- so it fixes dot w_i explicitly once the plate's accelerations are
  known, and its remainder is normal to q_i (it is hat(q_i) times something);
* quadrotor i's attitude equation involves only its own dot W_i.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import sympy as sp

from cablesus.layout import N_QUAD
from derive.model import DerivedSystem, ball_plate_system, full_system
from derive.symbolic import at_zero, jacobian


class StructureError(AssertionError):
    pass


def affine_split(res: sp.Matrix, unknowns: sp.Matrix, blocks: list[sp.Matrix]) -> tuple[list[sp.Matrix], sp.Matrix]:
    """``res = sum_k C_k blocks_k + r0``; returns ([C_k], r0), checking affinity."""
    coeffs = [jacobian(res, b) for b in blocks]
    unknown_set = set(unknowns)
    for C in coeffs:
        if C.free_symbols & unknown_set:
            raise StructureError("a residual is not affine in the accelerations")
    return coeffs, at_zero(res, unknowns)


def _is_zero(m: sp.Matrix) -> bool:
    return all(sp.expand(e) == 0 for e in m)


@dataclass
class FullStructure:
    system: DerivedSystem
    H: sp.Matrix            # 8x8: plate/ball rows, [a_b; a_p; dW_p] columns
    G: list[sp.Matrix]      # 8x3 each: coupling of cable i's dot w_i into plate/ball rows
    r0: sp.Matrix           # 8: plate/ball residual at zero acceleration
    A: list[sp.Matrix]      # 3x8 each: cable i's coefficient of [a_b; a_p; dW_p]
    c: list[sp.Matrix]      # 3 each: cable i's residual at zero acceleration
    kappa: list[sp.Expr]    # m_i l_i^2
    Jq: list[sp.Matrix]     # 3x3: quadrotor i's coefficient of dot W_i
    d: list[sp.Matrix]      # 3: its residual at zero acceleration


@cache
def full_structure(n: int = N_QUAD) -> FullStructure:
    s = full_system(n)
    eq, acc, p, x = s.equations, s.acc, s.p, s.x
    unknowns = acc.all()
    z = acc.ball_plate
    plate_ball = sp.Matrix.vstack(eq["r_b"], eq["o_p"], eq["R_p"])
    coeffs, r0 = affine_split(plate_ball, unknowns, [z, *acc.dw, *acc.dW])
    H, G, GW = coeffs[0], coeffs[1:1 + n], coeffs[1 + n:]
    if not all(_is_zero(C) for C in GW):
        raise StructureError("plate/ball equations depend on a quadrotor's angular acceleration")

    A, c, kappa, Jq, d = [], [], [], [], []
    for i in range(n):
        q = x[f"q_{i}"]
        blocks = [z, *acc.dw, *acc.dW]
        coeffs, ci = affine_split(eq[f"q_{i}"], unknowns, blocks)
        Ai, Cw, CW = coeffs[0], coeffs[1:1 + n], coeffs[1 + n:]
        k_i = p.scalar(f"m_{i}") * p.scalar(f"l_{i}") ** 2
        projector = q.dot(q) * sp.eye(3) - q * q.T
        if not _is_zero(Cw[i] - k_i * projector):
            raise StructureError(f"cable {i}: coefficient of dot w_{i} is not m l^2 (|q|^2 I - q q^T)")
        if not all(_is_zero(C) for j, C in enumerate(Cw) if j != i) or not all(_is_zero(C) for C in CW):
            raise StructureError(f"cable {i} couples to another cable or to a quadrotor's attitude")
        A.append(Ai)
        c.append(ci)
        kappa.append(k_i)

        coeffs, di = affine_split(eq[f"R_{i}"], unknowns, [z, *acc.dw, *acc.dW])
        if not all(_is_zero(C) for j, C in enumerate(coeffs) if j != 1 + n + i):
            raise StructureError(f"quadrotor {i}'s attitude couples to the rest of the system")
        Jq.append(coeffs[1 + n + i])
        d.append(di)
    return FullStructure(s, H, G, r0, A, c, kappa, Jq, d)


@dataclass
class BallPlateBlocks:
    """The paper's (19)-(20): M11 r'' + M12 a + N1 = 0, M12^T r'' + M22 a + N2 = [F; tau]."""

    system: DerivedSystem
    M11: sp.Matrix
    M12: sp.Matrix
    M21: sp.Matrix  # must equal M12^T (checked in the tests)
    M22: sp.Matrix
    N1: sp.Matrix
    N2: sp.Matrix
    wrench: sp.Matrix  # generalized force of the mu_i on [o_p; R_p]: [F; tau]


@cache
def ball_plate_blocks(n: int = N_QUAD, symbolic_up: bool = False) -> BallPlateBlocks:
    """The blocks of (19)-(20); ``symbolic_up``: derived with gravity along -UP (derive.model)."""
    s = ball_plate_system(n, symbolic_up)
    eq, acc = s.equations, s.acc
    a = sp.Matrix.vstack(acc.a_p, acc.dW_p)
    unknowns = acc.ball_plate
    (M11, M12), N1 = affine_split(eq["r_b"], unknowns, [acc.a_b, a])
    plate = sp.Matrix.vstack(eq["o_p"], eq["R_p"])
    (M21, M22), N2_with_forces = affine_split(plate, unknowns, [acc.a_b, a])
    forces = s.system.generalized_forces(s.virtual_work)
    mu = sp.Matrix([m for block in s.mu for m in block])
    # the cables' part of the generalized force (the declared loads stay in N1 and N2)
    cable = {name: Q - at_zero(Q, mu) for name, Q in forces.items()}
    wrench = sp.Matrix.vstack(cable["o_p"], cable["R_p"])
    N2 = at_zero(N2_with_forces, mu)
    if not _is_zero(cable["r_b"]):
        raise StructureError("cable forces do work on the ball")
    return BallPlateBlocks(s, M11, M12, M21, M22, N1, N2, wrench)


@dataclass
class PlateFrameBlocks:
    """The blocks of (19)-(20) in the plate's frame at R_p = I (``plate_frame_blocks``): the plate's
    acceleration and force in its own frame, a = [R_p^T ddot o_p; dot W_p] and [R_p^T F; tau]."""

    system: DerivedSystem  # derived with the gravity direction UP as symbols
    M11: sp.Matrix
    M12: sp.Matrix
    M22: sp.Matrix
    N1: sp.Matrix
    N2: sp.Matrix


@cache
def plate_frame_blocks(n: int = N_QUAD) -> PlateFrameBlocks:
    """(19)-(20) with the plate's translation in its own frame: M12 T, T^T M22 T and T^T N2, T = diag(R_p, I).

    T, V and the virtual work do not change when the whole world turns (the plate, gravity's direction and
    the wind together), so these blocks at (R_p, v_p; e3, wind) are the blocks at (I, R_p^T v_p;
    R_p^T e3, R_p^T wind): they are the blocks derived with a symbolic gravity direction, at R_p = I.  No
    orthogonality has to be simplified away, and what the controller differentiates four times is a
    function of body-frame quantities only (docs/controller.md).  ``derive.plant.plate_frame_function``
    binds the rotated vectors and checks the identity numerically against ``ball_plate_blocks``.
    """
    b = ball_plate_blocks(n, symbolic_up=True)
    R = b.system.x["R_p"]
    at_identity = {R[i, j]: int(i == j) for i in range(3) for j in range(3)}
    M11, M12, M22, N1, N2 = (m.xreplace(at_identity) for m in (b.M11, b.M12, b.M22, b.N1, b.N2))
    return PlateFrameBlocks(b.system, M11, M12, M22, N1, N2)
