"""Helpers shared by several test modules (kept here, so that no test module imports another).

* ``ROOT``, ``GENERATED``, ``EXAMPLES``: the repository's folders;
* ``central_differences``: a Jacobian by central differences (the MPC and linearization tests);
* ``gains``: random controller gains, packed by the layout (the controller, N-generic and sweep tests);
* the N-generic helpers of the reference's self-checks: random rotations, SPD matrices and unit vectors
  (tests/samples.py's, under the names the checks use), the inertial accelerations of every body, the
  momentum balance and the supplied power, written against tests/reference.py only (test_reference_selfcheck
  for N = 3, test_reference_any_n for N > 3).

NumPy and tests/reference.py (and cablesus.layout for ``gains``).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import reference as ref
from samples import rotation as random_rotation  # noqa: F401 (one implementation of each, in samples)
from samples import spd as random_spd  # noqa: F401
from samples import unit as random_unit  # noqa: F401

from cablesus.layout import K

ROOT = Path(__file__).resolve().parent.parent
"""The repository."""
GENERATED = ROOT / "generated"
EXAMPLES = ROOT / "examples" / "scenarios"

E3 = np.array([0.0, 0.0, 1.0])
E_MAT = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])


def central_differences(f, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """The Jacobian of f at x by central differences of step h, one column per entry of x."""
    cols = [(np.asarray(f(x + h * e)).ravel() - np.asarray(f(x - h * e)).ravel()) / (2 * h) for e in np.eye(x.size)]
    return np.column_stack(cols)


def gains(rng: np.random.Generator) -> np.ndarray:
    vals = {f"k{j}": rng.uniform(0.5, 6.0) for j in range(1, 9)}
    vals.update(kR=rng.uniform(0.5, 5.0), kW=rng.uniform(0.5, 3.0), eps=rng.uniform(0.05, 0.5),
                z_d=rng.uniform(-1, 2), k_int=0.0, k_lead=0.0)
    return K.pack(vals)


def accelerations(x, u, p):
    """Inertial accelerations of plate, ball and quadrotors from full_dynamics."""
    st = ref.unpack_x(x)
    pr = ref.unpack_p(p)
    xd = ref.unpack_x(ref.full_dynamics(x, u, p))
    R, W, dW = st.R_p, st.W_p, xd.W_p
    Wh = ref.hat(W)
    ddo = xd.v_p
    Er, Erd, Erdd = E_MAT @ st.r_b, E_MAT @ st.v_b, E_MAT @ xd.v_b
    a_b = ddo + R @ (Wh @ Wh @ Er + np.cross(dW, Er) + 2 * Wh @ Erd + Erdd)
    a_q = []
    for i in range(len(st.quads)):
        q, w, dw = st.quads[i].q, st.quads[i].w, xd.quads[i].w
        ddq = np.cross(dw, q) + np.cross(w, np.cross(w, q))
        xi = pr.xa[i]
        a_q.append(ddo + R @ (Wh @ Wh @ xi + np.cross(dW, xi)) + pr.l[i] * ddq)
    return st, pr, xd, a_b, np.array(a_q)


def scale_of(*arrs) -> float:
    return max(1.0, max(float(np.max(np.abs(a))) for a in arrs))


def assert_momentum_balance(x, u, p) -> None:
    """dP/dt = external forces and dH/dt = their torques plus the moments, for any N (reference only)."""
    st, pr, xd, a_b, a_q = accelerations(x, u, p)
    n = len(st.quads)
    uvec = ref.thrust_vectors(x, u)
    _, Mq = ref.unpack_u(u)
    R = st.R_p
    o_b = st.o_p + R @ E_MAT @ st.r_b
    o_q = [st.o_p + R @ pr.xa[i] + pr.l[i] * st.quads[i].q for i in range(n)]
    mtot = pr.m_p + pr.m_b + pr.m.sum()
    dP = pr.m_p * xd.v_p + pr.m_b * a_b + sum(pr.m[i] * a_q[i] for i in range(n))
    F_ext = uvec.sum(0) - mtot * pr.g * E3
    s = scale_of(dP, F_ext)
    assert np.allclose(dP, F_ext, atol=1e-10 * s, rtol=0)
    # angular momentum: sum m o x a + d/dt(R J W) for plate and quadrotors
    dH = pr.m_p * np.cross(st.o_p, xd.v_p) + pr.m_b * np.cross(o_b, a_b)
    dH = dH + R @ (pr.J_p @ xd.W_p + np.cross(st.W_p, pr.J_p @ st.W_p))
    tau_ext = np.cross(st.o_p, -pr.m_p * pr.g * E3) + np.cross(o_b, -pr.m_b * pr.g * E3)
    for i in range(n):
        qs, qd = st.quads[i], xd.quads[i]
        dH = dH + pr.m[i] * np.cross(o_q[i], a_q[i])
        dH = dH + qs.R @ (pr.J[i] @ qd.W + np.cross(qs.W, pr.J[i] @ qs.W))
        tau_ext = tau_ext + np.cross(o_q[i], uvec[i] - pr.m[i] * pr.g * E3) + qs.R @ Mq[i]
    s = scale_of(dH, tau_ext) * scale_of(x[:3], *o_q)
    assert np.allclose(dH, tau_ext, atol=1e-10 * s, rtol=0)


def supplied_power(x, u, p) -> float:
    st, pr = ref.unpack_x(x), ref.unpack_p(p)
    uvec = ref.thrust_vectors(x, u)
    _, Mq = ref.unpack_u(u)
    P = 0.0
    for i, qs in enumerate(st.quads):
        vi = st.v_p + st.R_p @ np.cross(st.W_p, pr.xa[i]) + pr.l[i] * np.cross(qs.w, qs.q)
        P += uvec[i] @ vi + Mq[i] @ qs.W
    return P


def yaw_all_or_nothing(orig):
    """A broken variant of tests/reference.py's ``fit_yaw`` (for the mutation checks): yaw kept whole or not
    at all, instead of as far as the room allows."""
    def fit_yaw(r, d_y, rot, c, e):
        _, y, kept = orig(r, d_y, rot, c, e)
        keep = y if kept >= y else 0.0
        return np.asarray(r) + np.sign(d_y) * keep, y, keep
    return fit_yaw
