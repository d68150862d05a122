"""The predictive controller's model: the ideal-PFL prediction of the ball-plate system, and the tensions.

The inner loops realize any plate acceleration U = [U1; U2] while the cables
carry the desired tensions, so the prediction is the ideal-PFL model and the
tensions are the generated ``mpc_tensions`` with the internal (null-space)
coordinates z (cablesus/mpc/ocp.py says why this shape; docs/transport.md).
The PFL terms, the allocation and the ideal-PFL rates are the controller's own
(derive/allocation.py).  The tensions carry no ``k_int`` pull: the predictive
controller refuses ``gains.k_int > 0`` (cablesus.scenario.config).
"""

from __future__ import annotations

import casadi as ca

from cablesus.layout import layouts
from cablesus.layout.so3 import mat
from derive.allocation import Allocation, ideal_rates, pfl_terms


def _model_xdot(n: int, x, U, p, blocks: ca.Function):
    _, rddot = pfl_terms(blocks(x, p), U)
    return ideal_rates(layouts(n).x_bp, x, U[:3], U[3:], rddot)


PAIR_EPS2, NORM_EPS2 = 1e-12, 1e-9
"""m^2 and N^2: the smoothing of the pair distances and of |mu_i| (their Jacobians exist everywhere)."""


def model_functions(n: int, blocks: ca.Function) -> dict[str, ca.Function]:
    """The predictive controller's model functions of the generated family (docs/transport.md), from the
    derived ``ball_plate_blocks``; ``derive.generate`` writes them into generated/ (C unit ``mpc``).

    * ``mpc_prediction_step(x_bp, U, p, dt) -> x_next``: one RK4 step of dt of the ideal-PFL ball-plate
      model (ddot o_p = U1, dot W_p = U2, ddot r_b = -M11^{-1}(N1 + M12 U)), U held;
    * ``mpc_prediction_step_jac(x_bp, U, p, dt) -> A, B``: its Jacobians in x_bp (22 x 22) and U (22 x 6);
    * ``mpc_tensions(x_bp, U, lam_null, p) -> mu``: the desired tensions of the PFL (``ControllerBuilder.pfl``:
      minimum norm, no k_int pull) plus lam_null (plate frame, 3N) projected on null(A(p)), inertial, 3N;
    * ``mpc_path_constraints(x_bp, U, lam_null, p, cos_cone) -> h``: per cable |mu_i|, then
      mu_i . e3 - cos_cone |mu_i| (>= 0 inside the cone), then for each pair i < j the distance of the
      quadrotors placed at R_p x_i + l_i mu_i / |mu_i| (relative to o_p);
    * ``mpc_path_constraints_jac(...) -> H_x, H_U, H_lam``: its Jacobians.
    """
    lay = layouts(n)
    X, P = lay.x_bp, lay.p
    x, U, p = ca.SX.sym("x_bp", X.size), ca.SX.sym("U", 6), ca.SX.sym("p", P.size)
    lam_null, dt, cc = ca.SX.sym("lam_null", 3 * n), ca.SX.sym("dt"), ca.SX.sym("cos_cone")
    f = ca.Function("f", [x, U, p], [_model_xdot(n, x, U, p, blocks)])
    k1 = f(x, U, p)
    k2 = f(x + dt / 2 * k1, U, p)
    k3 = f(x + dt / 2 * k2, U, p)
    k4 = f(x + dt * k3, U, p)
    x_next = ca.cse(x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4))
    R = mat(x[X.slice("R_p")])
    wrench, _ = pfl_terms(blocks(x, p), U)
    alloc = Allocation(n, p)
    lam = alloc.minimum_norm(R, wrench)
    lam = lam + lam_null - alloc.range_part(lam_null)  # summed as ControllerBuilder.pfl adds its command's
    mu = ca.vertcat(*alloc.inertial(R, lam))
    norms = [ca.sqrt(ca.sumsqr(mu[3 * i:3 * i + 3]) + NORM_EPS2) for i in range(n)]
    cone = [mu[3 * i + 2] - cc * norms[i] for i in range(n)]
    quad = [ca.mtimes(R, p[P.slice(f"x_{i}")]) + p[P.slice(f"l_{i}")] * mu[3 * i:3 * i + 3] / norms[i]
            for i in range(n)]
    pairs = [ca.sqrt(ca.sumsqr(quad[i] - quad[j]) + PAIR_EPS2) for i in range(n) for j in range(i + 1, n)]
    h = ca.cse(ca.vertcat(*norms, *cone, *pairs))
    ins = [x, U, lam_null, p, cc]
    names = ["x_bp", "U", "lam_null", "p", "cos_cone"]
    return {
        "mpc_prediction_step": ca.Function("mpc_prediction_step", [x, U, p, dt], [x_next],
                                           ["x_bp", "U", "p", "dt"], ["x_next"]),
        "mpc_prediction_step_jac": ca.Function("mpc_prediction_step_jac", [x, U, p, dt],
                                               ca.cse([ca.densify(ca.jacobian(x_next, x)),
                                                       ca.densify(ca.jacobian(x_next, U))]),
                                               ["x_bp", "U", "p", "dt"], ["A", "B"]),
        "mpc_tensions": ca.Function("mpc_tensions", [x, U, lam_null, p], [ca.cse(mu)],
                                    ["x_bp", "U", "lam_null", "p"], ["mu"]),
        "mpc_path_constraints": ca.Function("mpc_path_constraints", ins, [h], names, ["h"]),
        "mpc_path_constraints_jac": ca.Function("mpc_path_constraints_jac", ins,
                                                ca.cse([ca.densify(ca.jacobian(h, v)) for v in (x, U, lam_null)]),
                                                names, ["H_x", "H_U", "H_lam"]),
    }


def prediction_model(n: int, blocks: ca.Function | None = None) -> ca.Function:
    """``f(x_bp, w, p) -> xdot``: the ideal-PFL model (module doc), w = [U (6); z (3N - 6)]; z does not enter it.

    ``blocks``: the derived ``ball_plate_blocks`` (default: derived here, ``derive.plant``)."""
    from derive.plant import ball_plate_blocks

    lay = layouts(n)
    x, w, p = ca.SX.sym("x_bp", lay.x_bp.size), ca.SX.sym("w", 3 * n), ca.SX.sym("p", lay.p.size)
    xdot = _model_xdot(n, x, w[:6], p, blocks or ball_plate_blocks(n))
    return ca.Function("mpc_model", [x, w, p], [ca.cse(xdot)], ["x_bp", "w", "p"], ["xdot"])
