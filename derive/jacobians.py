"""Jacobians for MPC and estimation: full_dynamics_jac and closed_loop_jac.

``full_dynamics_jac`` is CasADi's sparse symbolic Jacobian of the plant (30k
instructions).  The closed loop's symbolic Jacobian would be ~800k
instructions, so ``closed_loop_jac`` is built column by column instead: the
forward-mode derivative of ``closed_loop`` (one directional derivative,
~114k instructions) mapped over the unit seeds of x (x.size of them: 76 for N = 3).  Both are exact AD.
They are shipped serialized: the C units carry only the functions that the
runtime calls compiled, which keeps their first-use (quick) build short.
"""

from __future__ import annotations

import casadi as ca

from cablesus.layout import N_QUAD, layouts


def jacobian_functions(full_dynamics: ca.Function, closed_loop: ca.Function, n: int = N_QUAD
                       ) -> dict[str, ca.Function]:
    lay = layouts(n)
    X, U, P, K = lay.x, lay.u, lay.p, lay.k
    x, u, p = ca.SX.sym("x", X.size), ca.SX.sym("u", U.size), ca.SX.sym("p", P.size)
    xdot = full_dynamics(x, u, p)
    fd_jac = ca.Function("full_dynamics_jac", [x, u, p], ca.cse([ca.jacobian(xdot, x), ca.jacobian(xdot, u)]),
                         ["x", "u", "p"], ["A", "B"])
    xm, pm, km = ca.MX.sym("x", X.size), ca.MX.sym("p", P.size), ca.MX.sym("k", K.size)
    fwd = closed_loop.forward(1)
    columns = fwd.map(X.size, "serial")(xm, pm, km, closed_loop(xm, pm, km), ca.DM.eye(X.size),
                                        ca.DM.zeros(P.size, X.size), ca.DM.zeros(K.size, X.size))
    cl_jac = ca.Function("closed_loop_jac", [xm, pm, km], [columns], ["x", "p", "k"], ["A"])
    return {"full_dynamics_jac": fd_jac, "closed_loop_jac": cl_jac}
