"""The predictive controller's model: the ideal-PFL prediction of the ball-plate system, and the tensions.

The inner loops realize any plate acceleration U = [U1; U2] while the cables
carry the desired tensions, so the prediction is the ideal-PFL model and the
tensions are the generated ``mpc_tensions`` with the internal (null-space)
coordinates z (derive/mpc.py says why this shape; docs/transport.md).
"""

from __future__ import annotations

from functools import cache

import casadi as ca
import numpy as np

from cablesus.layout import layouts
from derive.so3 import flat, hat, mat


def _ldl(A, b):
    from derive.to_casadi import ldl_solve

    return ldl_solve(A, b)


@cache
def ball_plate_blocks(n: int) -> ca.Function:
    """The derived ``ball_plate_blocks(x_bp, p) -> (M11, M12, M22, N1, N2)`` for n quadrotors.

    Read from the family's ``.casadi`` (generated/ for the paper's N = 3) when its input sizes match
    ``layouts(n)``; otherwise derived afresh (``derive.plant``, 10-20 s), so a grown parameter layout is
    never read through a stale file.
    """
    lay = layouts(n)
    try:
        from cablesus.family import family_dir

        path = family_dir(n) / "ball_plate_blocks.casadi"
        if path.exists():
            f = ca.Function.load(str(path))
            if f.is_a("SXFunction") and f.size1_in(0) == lay.x_bp.size and f.size1_in(1) == lay.p.size:
                return f
    except Exception:  # noqa: BLE001 -- any trouble with the cache: derive
        pass
    from derive.plant import plant_functions

    return plant_functions(n)["ball_plate_blocks"]


def n_internal(n: int) -> int:
    """Number of internal-tension coordinates z: dim null(A) = 3N - 6."""
    return 3 * n - 6


def n_input(n: int) -> int:
    """Size of the decision input w = [U (6); z (3N - 6)]."""
    return 6 + n_internal(n)


def allocation_matrix(n: int, p) -> ca.SX:
    """A = [I ... I; hat(x_0) ... hat(x_{N-1})] (6 x 3N), x_i the attachments (plate frame) read from p."""
    P = layouts(n).p
    top = ca.horzcat(*[ca.SX.eye(3)] * n)
    bottom = ca.horzcat(*[hat(p[P.slice(f"x_{i}")]) for i in range(n)])
    return ca.vertcat(top, bottom)


def null_basis(n: int, p_nominal: np.ndarray) -> np.ndarray:
    """Orthonormal basis (3N x (3N-6)) of null(A) at the nominal attachments (SVD)."""
    A = np.array(ca.Function("A", [s := ca.SX.sym("p", layouts(n).p.size)], [allocation_matrix(n, s)])(p_nominal))
    _, sv, Vt = np.linalg.svd(A)
    if sv[-1] < 1e-9 * sv[0]:
        raise ValueError("A A^T is singular: the attachments cannot hold the plate's attitude")
    return Vt[6:].T.copy()


def pfl_terms(n: int, x_bp, U, p, blocks: ca.Function | None = None) -> tuple:
    """(wrench, rddot) of the ideal PFL: wrench = c + S U on the plate, rddot the ball's acceleration."""
    M11, M12, M22, N1, N2 = (blocks or ball_plate_blocks(n))(x_bp, p)
    a = _ldl(M11, N1)
    Bm = _ldl(M11, M12)
    wrench = N2 - ca.mtimes(M12.T, a) + ca.mtimes(M22 - ca.mtimes(M12.T, Bm), U)
    rddot = -(a + ca.mtimes(Bm, U))
    return wrench, rddot


def _model_xdot(n: int, x, U, p, blocks: ca.Function | None = None):
    X = layouts(n).x_bp
    _, rddot = pfl_terms(n, x, U, p, blocks)
    parts = {"o_p": x[X.slice("v_p")], "v_p": U[:3],
             "R_p": flat(ca.mtimes(mat(x[X.slice("R_p")]), hat(x[X.slice("W_p")]))),
             "W_p": U[3:], "r_b": x[X.slice("v_b")], "v_b": rddot}
    return ca.vertcat(*[parts[name] for name in X.names])


PAIR_EPS2, NORM_EPS2 = 1e-12, 1e-9
"""m^2 and N^2: the smoothing of the pair distances and of |mu_i| (their Jacobians exist everywhere)."""


def model_functions(n: int, blocks: ca.Function) -> dict[str, ca.Function]:
    """The predictive controller's model functions of the generated family (docs/transport.md), from the
    derived ``ball_plate_blocks``; ``derive.generate`` writes them into generated/ (C unit ``mpc``).

    * ``mpc_prediction_step(x_bp, U, p, dt) -> x_next``: one RK4 step of dt of the ideal-PFL ball-plate
      model (ddot o_p = U1, dot W_p = U2, ddot r_b = -M11^{-1}(N1 + M12 U)), U held;
    * ``mpc_prediction_step_jac(x_bp, U, p, dt) -> A, B``: its Jacobians in x_bp (22 x 22) and U (22 x 6);
    * ``mpc_tensions(x_bp, U, lam_null, p) -> mu``: the desired tensions of the PFL (``ControllerBuilder.pfl``:
      minimum norm) plus lam_null (plate frame, 3N) projected on null(A(p)), inertial, 3N;
    * ``mpc_path_constraints(x_bp, U, lam_null, p, cos_cone) -> h``: per cable |mu_i|, then
      mu_i . e3 - cos_cone |mu_i| (>= 0 inside the cone), then for each pair i < j the distance of the
      quadrotors placed at x_i + l_i mu_i / |mu_i| (relative to o_p);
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
    wrench, _ = pfl_terms(n, x, U, p, blocks)
    A = allocation_matrix(n, p)
    AAt = ca.mtimes(A, A.T)
    lam = ca.mtimes(A.T, _ldl(AAt, ca.vertcat(ca.mtimes(R.T, wrench[:3]), wrench[3:])))
    lam = lam + lam_null - ca.mtimes(A.T, _ldl(AAt, ca.mtimes(A, lam_null)))
    mu = ca.vertcat(*[ca.mtimes(R, lam[3 * i:3 * i + 3]) for i in range(n)])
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


def generated(n: int, name: str) -> ca.Function:
    """One of ``model_functions``, as the generated family for n holds it (its ``.casadi``, an SX function)."""
    from cablesus import loader
    from cablesus.family import family_of

    return loader.load(name, "casadi", family=family_of(n))


def prediction_model(n: int) -> ca.Function:
    """``f(x_bp, w, p) -> xdot``: the ideal-PFL model (module doc); z (w[6:]) does not enter it."""
    lay = layouts(n)
    x, w, p = ca.SX.sym("x_bp", lay.x_bp.size), ca.SX.sym("w", n_input(n)), ca.SX.sym("p", lay.p.size)
    return ca.Function("mpc_model", [x, w, p], [ca.cse(_model_xdot(n, x, w[:6], p))], ["x_bp", "w", "p"], ["xdot"])


def prediction_step(n: int, dt: float, substeps: int = 1) -> ca.Function:
    """``F(x_bp, w, p) -> x_next``: ``substeps`` steps of the generated ``mpc_prediction_step`` over dt."""
    step = generated(n, "mpc_prediction_step")
    lay = layouts(n)
    x, w, p = ca.SX.sym("x_bp", lay.x_bp.size), ca.SX.sym("w", n_input(n)), ca.SX.sym("p", lay.p.size)
    xk = x
    for _ in range(substeps):
        xk = step(xk, w[:6], p, dt / substeps)
    return ca.Function("mpc_step", [x, w, p], [xk], ["x_bp", "w", "p"], ["x_next"])


def tensions(n: int, B0: np.ndarray) -> ca.Function:
    """``mu(x_bp, w, p) -> mu (3N)``: the generated ``mpc_tensions`` with lam_null = B0 z (z = w[6:]).

    Identical to ``ControllerBuilder.pfl`` for z = 0 (minimum-norm tensions).
    """
    lay = layouts(n)
    x, w, p = ca.SX.sym("x_bp", lay.x_bp.size), ca.SX.sym("w", n_input(n)), ca.SX.sym("p", lay.p.size)
    mu = generated(n, "mpc_tensions")(x, w[:6], ca.mtimes(ca.DM(B0), w[6:]), p)
    return ca.Function("mpc_tensions_of_w", [x, w, p], [mu], ["x_bp", "w", "p"], ["mu"])


def hover_state(n: int) -> np.ndarray:
    X = layouts(n).x_bp
    return X.pack(o_p=np.zeros(3), v_p=np.zeros(3), R_p=np.eye(3), W_p=np.zeros(3), r_b=np.zeros(2),
                  v_b=np.zeros(2))
