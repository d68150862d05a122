"""The planner's prediction model at run time: the generated model functions of the family, wrapped for the OCP.

derive/mpc_model.py derives ``mpc_prediction_step``, ``mpc_tensions`` and ``mpc_path_constraints`` into the
generated family; here they are loaded (no derivation, no SymPy) and composed into the plan's model: the
ball-plate state followed by the command c = [U; z] the inner loops are given (U the plate's accelerations,
z the internal tensions' coordinates), which moves at the rate the plan chooses (cablesus/mpc/ocp.py says
why).  Every rate here is read off the generated functions themselves (the ball-plate state's rate is the
derivative of the generated RK4 step in its step length at 0), so nothing of the model is restated.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from cablesus.layout import layouts


def n_internal(n: int) -> int:
    """Number of internal-tension coordinates z: dim null(A) = 3N - 6."""
    return 3 * n - 6


def n_input(n: int) -> int:
    """Size of the decision input w = [U (6); z (3N - 6)]."""
    return 6 + n_internal(n)


def allocation_matrix(n: int, p: np.ndarray) -> np.ndarray:
    """A = [I ... I; hat(x_0) ... hat(x_{N-1})] (6 x 3N) at numbers p: the controller's allocation
    (derive/allocation.py), whose entries are p's attachment coordinates exactly."""
    P = layouts(n).p.unpack(np.asarray(p, dtype=float))
    top = np.hstack([np.eye(3)] * n)
    bottom = np.hstack([hat(P[f"x_{i}"]) for i in range(n)])
    return np.vstack([top, bottom])


def hat(a: np.ndarray) -> np.ndarray:
    """The skew matrix of a 3-vector at numbers: hat(a) b = a x b."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def null_basis(n: int, p_nominal: np.ndarray) -> np.ndarray:
    """Orthonormal basis (3N x (3N-6)) of null(A) at the nominal attachments (SVD)."""
    A = allocation_matrix(n, p_nominal)
    _, sv, Vt = np.linalg.svd(A)
    if sv[-1] < 1e-9 * sv[0]:
        raise ValueError("A A^T is singular: the attachments cannot hold the plate's attitude")
    return Vt[6:].T.copy()


def generated(n: int, name: str) -> ca.Function:
    """One of ``model_functions``, as the generated family for n holds it (its ``.casadi``, an SX function)."""
    from cablesus.model import loader
    from cablesus.model.family import family_of

    return loader.load(name, "casadi", family=family_of(n))


def model_rates(n: int) -> ca.Function:
    """``f(x_bp, U, p) -> xdot``: the ideal-PFL ball-plate model's rate, exactly: the generated RK4 step's
    derivative in its length dt at dt = 0 (the first stage of RK4 is the rate itself)."""
    step = generated(n, "mpc_prediction_step")
    lay = layouts(n)
    x, U, p, dt = ca.SX.sym("x_bp", lay.x_bp.size), ca.SX.sym("U", 6), ca.SX.sym("p", lay.p.size), ca.SX.sym("dt")
    rate = ca.substitute(ca.jacobian(step(x, U, p, dt), dt), dt, ca.SX(0))
    return ca.Function("mpc_model_rates", [x, U, p], [ca.cse(rate)], ["x_bp", "U", "p"], ["xdot"])


def command_step(n: int, dt: float, substeps: int = 1) -> ca.Function:
    """``F(x_plan, d, p) -> x_next``: the plan's state [x_bp; c] over dt when its command c = [U; z] changes
    by d (``n_input`` entries) at a constant rate: c(t) = c + (t / dt) d exactly, and x_bp by ``substeps``
    generated RK4 steps, each with U at the substep's midpoint (second order in the ramp, as RK4 is in the
    state)."""
    step = generated(n, "mpc_prediction_step")
    lay = layouts(n)
    nb, nc = lay.x_bp.size, n_input(n)
    x, d, p = ca.SX.sym("x_plan", nb + nc), ca.SX.sym("d", nc), ca.SX.sym("p", lay.p.size)
    xb, c = x[:nb], x[nb:]
    for j in range(substeps):
        xb = step(xb, c[:6] + (j + 0.5) / substeps * d[:6], p, dt / substeps)
    return ca.Function("mpc_command_step", [x, d, p], [ca.vertcat(xb, c + d)], ["x_plan", "d", "p"], ["x_next"])


def tension_rates(n: int, B0: np.ndarray) -> ca.Function:
    """``(mu, dmu)(x_bp, c, r, p)``: the desired tensions of the command c = [U; z] (``tensions``) and their
    time derivative while x_bp moves under the ideal PFL of U and c at the rate r: what the cable loop asks
    the cables to follow (3N each, inertial)."""
    lay = layouts(n)
    nc = n_input(n)
    x, c, r, p = ca.SX.sym("x_bp", lay.x_bp.size), ca.SX.sym("c", nc), ca.SX.sym("r", nc), ca.SX.sym("p", lay.p.size)
    mu = tensions(n, B0)(x, c, p)
    dmu = ca.jtimes(mu, ca.vertcat(x, c), ca.vertcat(model_rates(n)(x, c[:6], p), r))
    return ca.Function("mpc_tension_rates", [x, c, r, p], [mu, dmu], ["x_bp", "c", "r", "p"], ["mu", "dmu"])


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
