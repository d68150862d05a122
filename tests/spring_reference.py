"""An independent model of cables that go slack: tension-only springs, in NumPy (no derive/).

Each cable is a spring-damper of stiffness k that only pulls, T = max(0, k d + c d') for d = |o_i - a_i| - l_i > 0,
with c = 3 sqrt(k m_i) (overdamped, so an impact is inelastic).  Quadrotor i is a point mass with an attitude,
m o_i'' = f_i R_i e3 - m_i g e3 - T_i e_i and J_i W_i' = M_i - W_i x J_i W_i; the plate and ball move under the
cable forces T_i e_i at the attachment points (tests/reference.py's ball-plate model).  As k grows this converges
to the hybrid model of inextensible cables (docs/slack.md).  The controller is the generated one: it is not what
is being checked.
"""

from __future__ import annotations

import numpy as np
import reference as ref

E3 = np.array([0.0, 0.0, 1.0])


def pack(x_slack: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The spring state [x_bp (22), then per quadrotor o_i, v_i, R_i (9), W_i] from a hybrid state x_slack."""
    n = ref.n_quads_from_p(p)
    nx = ref.state_size(n)
    st, pr = ref.unpack_x(x_slack[:nx]), ref.unpack_p(p)
    rho, rho_dot = x_slack[nx:nx + n], x_slack[nx + n:nx + 2 * n]
    out = [x_slack[:22]]
    for i, q in enumerate(st.quads):
        a = st.o_p + st.R_p @ pr.xa[i]
        va = st.v_p + st.R_p @ np.cross(st.W_p, pr.xa[i])
        out += [a + rho[i] * q.q, va + rho_dot[i] * q.q + rho[i] * np.cross(q.w, q.q), q.R.reshape(-1), q.W]
    return np.concatenate(out)


def quad_states(y: np.ndarray, n: int):
    return [(y[22 + 18 * i:25 + 18 * i], y[25 + 18 * i:28 + 18 * i], y[28 + 18 * i:37 + 18 * i].reshape(3, 3),
             y[37 + 18 * i:40 + 18 * i]) for i in range(n)]


def rigid_view(y: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The controller's view (x in the contract's layout: q_i, w_i from the quadrotor positions) and distances."""
    n = ref.n_quads_from_p(p)
    bp, pr = ref.unpack_x_bp(y[:22]), ref.unpack_p(p)
    x, dist = [y[:22]], np.zeros(n)
    for i, (o, v, R, W) in enumerate(quad_states(y, n)):
        a = bp.o_p + bp.R_p @ pr.xa[i]
        va = bp.v_p + bp.R_p @ np.cross(bp.W_p, pr.xa[i])
        d = o - a
        dist[i] = np.linalg.norm(d)
        e = d / dist[i]
        rel = v - va
        x += [e, np.cross(e, rel) / dist[i], R.reshape(-1), W]
    return np.concatenate(x), dist


def rhs(y: np.ndarray, p: np.ndarray, u: np.ndarray, k_spring: float) -> np.ndarray:
    n = ref.n_quads_from_p(p)
    bp, pr = ref.unpack_x_bp(y[:22]), ref.unpack_p(p)
    f, M = ref.unpack_u(u)
    mu = np.zeros((n, 3))
    out = np.zeros_like(y)
    for i, (o, v, R, W) in enumerate(quad_states(y, n)):
        a = bp.o_p + bp.R_p @ pr.xa[i]
        va = bp.v_p + bp.R_p @ np.cross(bp.W_p, pr.xa[i])
        d = o - a
        dist = np.linalg.norm(d)
        e = d / dist
        stretch, rate = dist - pr.l[i], e @ (v - va)
        c = 3.0 * np.sqrt(k_spring * pr.m[i])
        T = max(0.0, k_spring * stretch + c * rate) if stretch > 0 else 0.0
        mu[i] = T * e
        acc = (f[i] * R @ E3 - T * e) / pr.m[i] - pr.g * E3
        J = pr.J[i]
        dW = np.linalg.solve(J, M[i] - np.cross(W, J @ W))
        s = 22 + 18 * i
        out[s:s + 3], out[s + 3:s + 6] = v, acc
        out[s + 6:s + 15] = (R @ ref.hat(W)).reshape(-1)
        out[s + 15:s + 18] = dW
    rdd, odd, dWp = ref.ball_plate_accel(y[:22], mu, p)
    out[0:3], out[3:6] = bp.v_p, odd
    out[6:15] = (bp.R_p @ ref.hat(bp.W_p)).reshape(-1)
    out[15:18], out[18:20], out[20:22] = dWp, bp.v_b, rdd
    return out
