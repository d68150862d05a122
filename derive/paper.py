"""The paper's *printed* equations, transcribed as they stand -- typos included.

This module is what the derivation is checked against, never what it is built
from.  Each function returns residuals (left-hand side minus right-hand side)
of the printed equations, in the same SymPy symbols as ``derive.model``.  A
transcribed typo is applied unless its erratum id is in ``fix``; the ids are
the headings of ``docs/errata.md`` and the tests show, for each, that the
printed form contradicts the derivation and the corrected form agrees with it.

Paper numbering: (5)-(9) the Euler-Lagrange equations, (10)-(14) with the
cable accelerations eliminated, (15) the cable tension, (16)-(18) the
ball-plate system, (19)-(20) its block form with M_bp, N1, N2.
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from derive.symbolic import E3, hat
from derive.symbolic import E_PLANE as E

ALL_ERRATA = frozenset({"D_Omega_p_mass", "eq10_sum", "N2_m_b", "quad_acceleration"})


@dataclass
class Vars:
    """The paper's symbols for one system (index i = 0, 1, 2 for quadrotors 1, 2, 3)."""

    o: sp.Matrix
    do: sp.Matrix
    R: sp.Matrix
    W: sp.Matrix
    r: sp.Matrix
    dr: sp.Matrix
    m_p: sp.Expr
    m_b: sp.Expr
    J_p: sp.Matrix
    g: sp.Expr
    q: list[sp.Matrix]
    w: list[sp.Matrix]
    qdot: list[sp.Matrix]
    Ri: list[sp.Matrix]
    Wi: list[sp.Matrix]
    m: list[sp.Expr]
    J: list[sp.Matrix]
    l: list[sp.Expr]
    x: list[sp.Matrix]
    u: list[sp.Matrix]          # thrust vectors u_i = f_i R_i e3
    M: list[sp.Matrix]
    ddo: sp.Matrix
    dW: sp.Matrix
    ddr: sp.Matrix
    dw: list[sp.Matrix]
    dWi: list[sp.Matrix]

    @property
    def n(self) -> int:
        return len(self.q)


def _fixed(fix: frozenset[str] | set[str], erratum: str) -> bool:
    if erratum not in ALL_ERRATA:
        raise KeyError(erratum)
    return erratum in fix


def Er(v: Vars) -> sp.Matrix:
    return hat(E * v.r)


def d_operators(v: Vars, fix=ALL_ERRATA) -> dict[str, sp.Matrix]:
    """The printed partial derivatives of L, before (5)-(9)."""
    R, W, do, I = v.R, v.W, v.do, range(v.n)
    ball_v = do + R * hat(W) * E * v.r + R * E * v.dr
    mass_in_D_W = v.m_b if _fixed(fix, "D_Omega_p_mass") else v.m_p
    out = {
        "D_do": v.m_p * do + sum((v.m[i] * (do + R * hat(W) * v.x[i] + v.l[i] * hat(v.w[i]) * v.q[i])
                                  for i in I), sp.zeros(3, 1)) + v.m_b * ball_v,
        "D_o": -v.m_p * v.g * E3 - sum((v.m[i] * v.g * E3 for i in I), sp.zeros(3, 1)) - v.m_b * v.g * E3,
        "D_dr": v.m_b * E.T * R.T * ball_v,
        "D_r": -v.m_b * E.T * hat(W) * R.T * ball_v - v.m_b * v.g * E.T * R.T * E3,
        "D_W": (v.J_p - v.m_b * Er(v) ** 2 - sum((v.m[i] * hat(v.x[i]) ** 2 for i in I), sp.zeros(3, 3))) * W
        + sum((v.m[i] * hat(v.x[i]) * R.T * (do + v.l[i] * v.qdot[i]) for i in I), sp.zeros(3, 1))
        + mass_in_D_W * Er(v) * R.T * (do + R * E * v.dr),
        "D_R": sum((v.m[i] * (hat(hat(W) * v.x[i]) * R.T * (do + v.l[i] * v.qdot[i])
                              - v.g * hat(v.x[i]) * R.T * E3) for i in I), sp.zeros(3, 1))
        + v.m_b * (hat(hat(W) * E * v.r) * R.T * (do + R * E * v.dr) - v.g * Er(v) * R.T * E3)
        + v.m_b * hat(E * v.dr) * R.T * (do + R * hat(W) * E * v.r),
    }
    for i in I:
        out[f"D_dq_{i}"] = v.m[i] * (v.l[i] * do + v.l[i] ** 2 * v.qdot[i] + v.l[i] * R * hat(W) * v.x[i])
        out[f"D_q_{i}"] = -v.m[i] * v.g * v.l[i] * E3
        out[f"D_Wi_{i}"] = v.J[i] * v.Wi[i]
        out[f"D_Ri_{i}"] = sp.zeros(3, 1)
    return out


def _ball_bracket(v: Vars) -> sp.Matrix:
    """R^T ddot o + W^2 E r - [Er]^ dW + 2 W^ E dr + E ddr + R^T g e3 (body frame)."""
    W = hat(v.W)
    return (v.R.T * v.ddo + W ** 2 * E * v.r - Er(v) * v.dW + 2 * W * E * v.dr + E * v.ddr
            + v.R.T * v.g * E3)


def _ball_inertial(v: Vars) -> sp.Matrix:
    """ddot o + R W^2 E r - R [Er]^ dW + 2 R W^ E dr + R E ddr + g e3."""
    R, W = v.R, hat(v.W)
    return (v.ddo + R * W ** 2 * E * v.r - R * Er(v) * v.dW + 2 * R * W * E * v.dr + R * E * v.ddr
            + v.g * E3)


def eqs_5_9(v: Vars, fix=ALL_ERRATA) -> dict[str, sp.Matrix]:
    R, W, I = v.R, hat(v.W), range(v.n)
    m_tot = v.m_p + sum(v.m) + v.m_b
    Jx = v.J_p - v.m_b * Er(v) ** 2 - sum((v.m[i] * hat(v.x[i]) ** 2 for i in I), sp.zeros(3, 3))

    def cable(i):  # -l_i (q^ dw - w^2 q)
        return -v.l[i] * (hat(v.q[i]) * v.dw[i] - hat(v.w[i]) ** 2 * v.q[i])

    out = {
        "5": m_tot * v.ddo
        + sum((v.m[i] * (R * W ** 2 * v.x[i] - R * hat(v.x[i]) * v.dW + cable(i)) for i in I), sp.zeros(3, 1))
        + v.m_b * (R * W ** 2 * E * v.r - R * Er(v) * v.dW + 2 * R * W * E * v.dr + R * E * v.ddr)
        + m_tot * v.g * E3 - sum(v.u, sp.zeros(3, 1)),
        "6": v.m_b * E.T * _ball_bracket(v),
        "7": Jx * v.dW + W * Jx * v.W
        + sum((v.m[i] * hat(v.x[i]) * R.T * cable(i) for i in I), sp.zeros(3, 1))
        + v.m_b * Er(v) * (R.T * v.ddo + 2 * W * E * v.dr + E * v.ddr)
        + sum((v.m[i] * hat(v.x[i]) * R.T * v.ddo for i in I), sp.zeros(3, 1))
        - sum((hat(v.x[i]) * R.T * (v.u[i] - v.m[i] * v.g * E3) for i in I), sp.zeros(3, 1))
        + v.m_b * v.g * Er(v) * R.T * E3,
    }
    for i in I:
        out[f"8_{i}"] = tether(v, i)
        out[f"9_{i}"] = v.J[i] * v.dWi[i] + hat(v.Wi[i]) * v.J[i] * v.Wi[i] - v.M[i]
    return out


def tether(v: Vars, i: int) -> sp.Matrix:
    """(8) = (13): m_i (q^ ddo + l dw + q^ R W^2 x - q^ R x^ dW) = q^ (u - m g e3)."""
    R, W, q = v.R, hat(v.W), hat(v.q[i])
    return (v.m[i] * (q * v.ddo + v.l[i] * v.dw[i] + q * R * W ** 2 * v.x[i] - q * R * hat(v.x[i]) * v.dW)
            - q * (v.u[i] - v.m[i] * v.g * E3))


def eqs_10_14(v: Vars, fix=ALL_ERRATA) -> dict[str, sp.Matrix]:
    R, W, I = v.R, hat(v.W), range(v.n)
    P = [v.q[i] * v.q[i].T for i in I]
    w2 = [v.w[i].dot(v.w[i]) for i in I]
    centripetal = [v.m[i] * v.l[i] * w2[i] * v.q[i] for i in I]
    # Printed: "- m_i l_i ||w||_i^2 q_i" stands outside the sum; read literally it
    # is the last quadrotor's term alone (the free index i of the final summand).
    centripetal_term = sum(centripetal, sp.zeros(3, 1)) if _fixed(fix, "eq10_sum") else centripetal[-1]
    out = {
        "10": (v.m_p * sp.eye(3) + sum((v.m[i] * P[i] for i in I), sp.zeros(3, 3))) * (v.ddo + v.g * E3)
        + sum((v.m[i] * P[i] * (R * W ** 2 * v.x[i] - R * hat(v.x[i]) * v.dW) for i in I), sp.zeros(3, 1))
        + v.m_b * _ball_inertial(v) - centripetal_term
        - sum((P[i] * v.u[i] for i in I), sp.zeros(3, 1)),
        "11": v.m_b * E.T * _ball_bracket(v),
        "12": (v.J_p - sum((v.m[i] * hat(v.x[i]) * R.T * P[i] * R * hat(v.x[i]) for i in I), sp.zeros(3, 3)))
        * v.dW + W * v.J_p * v.W
        + sum((v.m[i] * hat(v.x[i]) * R.T * P[i] * (v.ddo + v.g * E3 - v.l[i] * w2[i] * v.q[i]) for i in I),
              sp.zeros(3, 1))
        + v.m_b * Er(v) * _ball_bracket(v)
        - sum((hat(v.x[i]) * R.T * P[i] * (v.u[i] - v.m[i] * R * W ** 2 * v.x[i]) for i in I), sp.zeros(3, 1)),
    }
    for i in I:
        out[f"13_{i}"] = tether(v, i)
        out[f"14_{i}"] = v.J[i] * v.dWi[i] + hat(v.Wi[i]) * v.J[i] * v.Wi[i] - v.M[i]
    return out


def quad_acceleration(v: Vars, i: int, fix=ALL_ERRATA) -> sp.Matrix:
    """The line under (15): 'the acceleration of the i-th quadrotor'."""
    R, W = v.R, hat(v.W)
    a = v.ddo + R * W ** 2 * v.x[i] - R * hat(v.x[i]) * v.dW - v.l[i] * v.w[i].dot(v.w[i]) * v.q[i]
    if _fixed(fix, "quad_acceleration"):
        a = a - v.l[i] * hat(v.q[i]) * v.dw[i]
    return a


def tension_15(v: Vars, i: int) -> sp.Matrix:
    """(15): mu_i = u_par_i - q q^T m (ddo + R W^2 x - R x^ dW + g e3 - l |w|^2 q)."""
    R, W, q = v.R, hat(v.W), v.q[i]
    u_par = q * q.T * v.u[i]
    return u_par - q * q.T * v.m[i] * (v.ddo + R * W ** 2 * v.x[i] - R * hat(v.x[i]) * v.dW + v.g * E3
                                       - v.l[i] * v.w[i].dot(v.w[i]) * q)


def eqs_16_18(v: Vars, mu: list[sp.Matrix]) -> dict[str, sp.Matrix]:
    R, W = v.R, hat(v.W)
    return {
        "16": v.m_b * E.T * _ball_bracket(v),
        "17": v.m_p * (v.ddo + v.g * E3) + v.m_b * _ball_inertial(v) - sum(mu, sp.zeros(3, 1)),
        "18": v.J_p * v.dW + W * v.J_p * v.W + v.m_b * Er(v) * _ball_bracket(v)
        - sum((hat(v.x[i]) * R.T * mu[i] for i in range(len(mu))), sp.zeros(3, 1)),
    }


def blocks(v: Vars, fix=ALL_ERRATA) -> dict[str, sp.Matrix]:
    """M_bp and the blocks M11, M12, M22, N1, N2 of (19)-(20)."""
    R, W, mb = v.R, hat(v.W), v.m_b
    M11 = mb * sp.eye(2)
    M12 = sp.Matrix.hstack(mb * E.T * R.T, -mb * E.T * Er(v))
    M22 = sp.Matrix.vstack(sp.Matrix.hstack((v.m_p + mb) * sp.eye(3), -mb * R * Er(v)),
                           sp.Matrix.hstack(mb * Er(v) * R.T, v.J_p - mb * Er(v) ** 2))
    M_bp = sp.Matrix.vstack(
        sp.Matrix.hstack(mb * sp.eye(2), mb * E.T * R.T, -mb * E.T * Er(v)),
        sp.Matrix.hstack(mb * R * E, (v.m_p + mb) * sp.eye(3), -mb * R * Er(v)),
        sp.Matrix.hstack(mb * Er(v) * E, mb * Er(v) * R.T, v.J_p - mb * Er(v) ** 2))
    N1 = mb * E.T * (W ** 2 * E * v.r + 2 * W * E * v.dr + R.T * v.g * E3)
    coriolis = 2 * R * W * E * v.dr
    if _fixed(fix, "N2_m_b"):
        coriolis = mb * coriolis
    N2 = sp.Matrix.vstack(v.m_p * v.g * E3 + mb * R * W ** 2 * E * v.r + coriolis + mb * v.g * E3,
                          W * v.J_p * v.W + mb * Er(v) * (W ** 2 * E * v.r + 2 * W * E * v.dr + R.T * v.g * E3))
    return {"M_bp": M_bp, "M11": M11, "M12": M12, "M22": M22, "N1": N1, "N2": N2}


def vars_from(sysd, mu: list[sp.Matrix] | None = None) -> Vars:
    """The paper's symbols bound to a ``derive.model`` system's symbols."""
    x, p, acc = sysd.x, sysd.p, sysd.acc
    n = len(acc.dw) if "q_0" in x.fields else 0
    n_attach = 3
    u = sysd.u
    return Vars(
        o=x["o_p"], do=x["v_p"], R=x["R_p"], W=x["W_p"], r=x["r_b"], dr=x["v_b"],
        m_p=p.scalar("m_p"), m_b=p.scalar("m_b"), J_p=p["J_p"], g=p.scalar("g"),
        q=[x[f"q_{i}"] for i in range(n)], w=[x[f"w_{i}"] for i in range(n)],
        qdot=[hat(x[f"w_{i}"]) * x[f"q_{i}"] for i in range(n)],
        Ri=[x[f"R_{i}"] for i in range(n)], Wi=[x[f"W_{i}"] for i in range(n)],
        m=[p.scalar(f"m_{i}") for i in range(n_attach)], J=[p[f"J_{i}"] for i in range(n_attach)],
        l=[p.scalar(f"l_{i}") for i in range(n_attach)], x=[p[f"x_{i}"] for i in range(n_attach)],
        u=[u.scalar(f"f_{i}") * x[f"R_{i}"] * E3 for i in range(n)] if u is not None else [],
        M=[u[f"M_{i}"] for i in range(n)] if u is not None else [],
        ddo=acc.a_p, dW=acc.dW_p, ddr=acc.a_b, dw=acc.dw[:n], dWi=acc.dW[:n],
    )
