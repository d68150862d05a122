"""Independent, hand-written NumPy reference of the ball-on-plate / N-quadrotor model.

This file implements Section II of the paper (equations (10)-(14) for the full
model, (15) for the cable tensions, and (16)-(20) with M_bp, N1, N2 for the
ball-plate subsystem) directly from the printed equations, after checking each
of them against a Newton-Euler derivation:

* plate: rigid body (mass m_p, body inertia J_p) acted on by the cable forces
  mu_i = T_i q_i at the attachment points x_i and by the ball's normal force;
* ball: point mass m_b at o_b = o_p + R_p E r_b, constrained to the plate's
  plane, with no in-plane force (so only a force along R_p e3 acts on it);
* quadrotor i: point mass m_i at o_i = o_p + R_p x_i + l_i q_i, pulled by
  -mu_i along the rigid massless cable, thrust u_i = f_i R_i e3, gravity;
  attitude J_i dOmega_i + Omega_i x J_i Omega_i = M_i.

:func:`controller` implements Section III (partial feedback linearization,
tension allocation, parallel/perpendicular thrust (15), (32), quadrotor
attitude (34)-(35)) without the feedforward terms.

It shares no code with the symbolic derivation of the package; only NumPy is
used. The paper's quadrotors 1, 2, 3 are i = 0, 1, 2 here. The layout of
x, u and p is hard-coded below from the public interface table, for any number
N >= 3 of quadrotors (the paper has N = 3): len(x) = 22 + 18N, len(u) = 4N,
len(p) = 12 + 14N, quadrotor blocks repeating. Every function infers N from
the sizes of its arguments (:func:`n_quads_from_x`, :func:`n_quads_from_p`,
:func:`n_quads_from_u`) and checks that they agree.

Wind and drag: p may also have 17 + 16N entries, the paper's followed by wind
(3, inertial), drag_p (2: c1, c2 of the plate) and drag_i (2 per quadrotor).
Plate and quadrotors then feel D = -(c1 + c2 |v - wind|)(v - wind) at their
CoM (the ball none); the paper's size means no wind and no drag. The drag
enters :func:`full_dynamics`, :func:`cable_tension`, :func:`ball_plate_accel`
(plate drag) and :func:`slack_dynamics`; :func:`drag_power` is its power.
The controller (and :func:`ball_plate_blocks`) is the paper's and ignores it.

Slack cables: :func:`slack_dynamics` is an independent Newton-Euler model of
the hybrid plant in a given taut/slack mode, on x_slack = [x, rho, rho_dot].

The gains vector k has the interface's 12 entries, optionally followed by a
13th, ``k_int`` (internal tension, 0 or absent = the paper): the desired
tensions become lambda = A^+ [R_p^T F; tau] + k_int N_A d, see
:func:`internal_tension_direction` and :func:`internal_tensions`.

Rotors (issue 24, written from its shared specification, not from derive/): p of 17 + 21 N
entries carries five rotor entries per quadrotor after the drag's (:func:`rotor_params` reads them
by name through cablesus.layout, the one import from the package). :func:`mixer` and
:func:`demand_parts` are B and B^-1 of the X layout; :func:`allocate` is the exact (hard)
desaturation by priority, v3 of the specification (roll/pitch scaled only when their spread cannot
fit; the collective m* nearest f/4 at which they fit, e = |m* - f/4| its error; yaw the largest
that fits beside them with a collective within e of f/4; the collective moved as little as that
needs, the clamp; a demand that fits passes untouched); :func:`rotor_allocation` the team's;
:func:`motor_lag_rate` the first-order lag; :func:`closed_loop_rotors` and
:func:`closed_loop_slack_rotors` the plant driven by the wrench of the actual thrusts, on
rotor_state(x) = [x; rotor_thrust (4N)].

Typos of the printed equations that are corrected here (see the report in the
docstrings of the functions that use them):

* (10): the term ``- m_i l_i |omega_i|^2 q_i`` belongs inside the sum over i.
* N2, first block: ``2 R_p hat(Omega_p) E dot r_b`` lacks its factor m_b.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

E3 = np.array([0.0, 0.0, 1.0])
E_MAT = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])  # the paper's E (3x2)
N_QUAD = 3                # the paper's number of quadrotors (default sizes below)
NX, NU, NP = 76, 12, 54   # sizes for N = 3; see state_size / input_size / param_size


# ---------------------------------------------------------------------------
# sizes for N quadrotors (interface.md)
# ---------------------------------------------------------------------------
def state_size(n: int) -> int:
    """len(x) = 22 + 18 N."""
    return 22 + 18 * n


def input_size(n: int) -> int:
    """len(u) = 4 N."""
    return 4 * n


def param_size(n: int, drag: bool = False, rotors: bool = False) -> int:
    """len(p) = 12 + 14 N (the paper), 17 + 16 N with ``drag`` (wind and drag entries appended), or
    17 + 21 N with ``rotors`` (the five rotor entries of every quadrotor appended after those, issue 24)."""
    if rotors:
        return 17 + 21 * n
    return 17 + 16 * n if drag else 12 + 14 * n


P_SIZES = ((12, 14, "paper"), (17, 16, "drag"), (17, 21, "rotors"))
"""The sizes p can have, base + per N, in the order they are tried."""


def p_kind(p) -> tuple[int, str]:
    """(N, 'paper' | 'drag' | 'rotors') from len(p), trying :data:`P_SIZES` in order.

    12 + 14 N never equals either long size (even against odd). 17 + 16 a = 17 + 21 b
    first happens at a = 21, b = 16: a vector of 353 entries is read as N = 21 with drag
    (the rotor functions, given x, check that N agrees). Raises ValueError for any other size.
    """
    size = np.size(p)
    for base, per, kind in P_SIZES:
        n, r = divmod(size - base, per)
        if r == 0 and n >= 3:
            return n, kind
    raise ValueError(f"p has {size} entries: not 12 + 14 N, 17 + 16 N or 17 + 21 N with N >= 3")


def has_drag(p) -> bool:
    """True when p has the wind and drag entries (17 + 16 N, or 17 + 21 N with the rotors'), False
    for the paper's 12 + 14 N. Raises ValueError for any other size."""
    return p_kind(p)[1] != "paper"


def has_rotors(p) -> bool:
    """True when len(p) = 17 + 21 N: the rotor entries (:func:`rotor_params`) follow the drag's."""
    return p_kind(p)[1] == "rotors"


def _n_from(size: int, base: int, per: int, what: str) -> int:
    n, r = divmod(size - base, per)
    if r != 0 or n < 3:
        raise ValueError(f"{what} has {size} entries: not {base} + {per} N with N >= 3")
    return n


def n_quads_from_x(x) -> int:
    """N from len(x) = 22 + 18 N."""
    return _n_from(np.size(x), 22, 18, "x")


def n_quads_from_p(p) -> int:
    """N from len(p) = 12 + 14 N (no wind, no drag), 17 + 16 N (with them) or 17 + 21 N (and rotors)."""
    return p_kind(p)[0]


def n_quads_from_u(u) -> int:
    """N from len(u) = 4 N."""
    return _n_from(np.size(u), 0, 4, "u")


# ---------------------------------------------------------------------------
# small helpers
# ---------------------------------------------------------------------------
def hat(v: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix with hat(v) @ w == cross(v, w)."""
    v = np.asarray(v, dtype=float)
    return np.array([[0.0, -v[2], v[1]],
                     [v[2], 0.0, -v[0]],
                     [-v[1], v[0], 0.0]])


def vee(S: np.ndarray) -> np.ndarray:
    """Inverse of :func:`hat` (uses the skew-symmetric part of S)."""
    S = np.asarray(S, dtype=float)
    return 0.5 * np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]])


# ---------------------------------------------------------------------------
# unpacking (layout from interface.md)
# ---------------------------------------------------------------------------
class Quad(NamedTuple):
    """State of quadrotor i and its cable."""
    q: np.ndarray  # (3,) unit vector along the cable, plate -> quadrotor
    w: np.ndarray  # (3,) cable angular velocity, inertial, w . q = 0
    R: np.ndarray  # (3, 3) attitude, body -> inertial
    W: np.ndarray  # (3,) body angular velocity


class State(NamedTuple):
    """Unpacked state vector x (22 + 18 N)."""
    o_p: np.ndarray
    v_p: np.ndarray
    R_p: np.ndarray
    W_p: np.ndarray
    r_b: np.ndarray
    v_b: np.ndarray
    quads: tuple  # tuple of N Quad


class Params(NamedTuple):
    """Unpacked parameter vector p (12 + 14 N, or 17 + 16 N with wind and drag).

    ``wind``, ``drag_p`` and ``drag`` are None for the paper's size (no wind,
    no drag; :func:`pack_p` then writes 12 + 14 N entries) and arrays for the
    long size; :func:`aero` reads them with None meaning zero.
    """
    m_p: float
    m_b: float
    J_p: np.ndarray
    g: float
    m: np.ndarray   # (N,)
    J: np.ndarray   # (N, 3, 3)
    l: np.ndarray   # (N,)
    xa: np.ndarray  # (N, 3) attachment points x_i (rows), plate frame
    wind: np.ndarray | None = None    # (3,) constant inertial wind velocity, m/s
    drag_p: np.ndarray | None = None  # (2,) plate drag c1 (N s/m), c2 (N s^2/m^2)
    drag: np.ndarray | None = None    # (N, 2) quadrotor i drag c1, c2 (rows)


class BPState(NamedTuple):
    """Unpacked ball-plate state x_bp (first 22 entries of x)."""
    o_p: np.ndarray
    v_p: np.ndarray
    R_p: np.ndarray
    W_p: np.ndarray
    r_b: np.ndarray
    v_b: np.ndarray


def unpack_x_bp(x_bp: np.ndarray) -> BPState:
    """Split x_bp (at least 22 entries; only the first 22 are read)."""
    x_bp = np.asarray(x_bp, dtype=float)
    return BPState(o_p=x_bp[0:3], v_p=x_bp[3:6], R_p=x_bp[6:15].reshape(3, 3),
                   W_p=x_bp[15:18], r_b=x_bp[18:20], v_b=x_bp[20:22])


def unpack_x(x: np.ndarray) -> State:
    """Split x (22 + 18 N) into its named parts (R's are row by row)."""
    x = np.asarray(x, dtype=float)
    assert x.ndim == 1
    n = n_quads_from_x(x)
    bp = unpack_x_bp(x[:22])
    quads = []
    for i in range(n):
        s = 22 + 18 * i
        quads.append(Quad(q=x[s:s + 3], w=x[s + 3:s + 6],
                          R=x[s + 6:s + 15].reshape(3, 3), W=x[s + 15:s + 18]))
    return State(*bp, quads=tuple(quads))


def pack_x(st: State) -> np.ndarray:
    """Inverse of :func:`unpack_x`."""
    parts = [st.o_p, st.v_p, np.reshape(st.R_p, -1), st.W_p, st.r_b, st.v_b]
    for qd in st.quads:
        parts += [qd.q, qd.w, np.reshape(qd.R, -1), qd.W]
    out = np.concatenate([np.asarray(a, dtype=float).reshape(-1) for a in parts])
    assert out.shape == (state_size(len(st.quads)),)
    return out


def unpack_u(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (f (N,), M (N, 3)) with f_i = u[4i], M_i = u[4i+1:4i+4]."""
    u = np.asarray(u, dtype=float)
    assert u.ndim == 1
    n = n_quads_from_u(u)
    f = np.array([u[4 * i] for i in range(n)])
    M = np.array([u[4 * i + 1:4 * i + 4] for i in range(n)])
    return f, M


def pack_u(f: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Inverse of :func:`unpack_u`."""
    return np.concatenate([np.r_[f[i], M[i]] for i in range(len(f))])


def unpack_p(p: np.ndarray) -> Params:
    """Split p: m_p, m_b, J_p(9), g, then per quad m, J(9), l, x(3) (12 + 14 N entries);
    with 17 + 16 N entries these are followed by wind (3), drag_p (2: c1, c2 of the
    plate), then drag_i (2: c1, c2) for i = 0 .. N-1.

    With 17 + 21 N entries the rotor entries that follow are not read here
    (:func:`rotor_params` reads them), so :func:`pack_p` of the result has 17 + 16 N.

    The sizes never coincide, but one layout's vector with entries cut off can
    have another's size (an N = 4 paper vector less its last 3 entries is 65 =
    17 + 16 * 3): such a vector is read as N = 3 with wind and drag, not rejected.
    """
    p = np.asarray(p, dtype=float)
    assert p.ndim == 1
    n = n_quads_from_p(p)
    m = np.zeros(n)
    J = np.zeros((n, 3, 3))
    l = np.zeros(n)
    xa = np.zeros((n, 3))
    for i in range(n):
        s = 12 + 14 * i
        m[i] = p[s]
        J[i] = p[s + 1:s + 10].reshape(3, 3)
        l[i] = p[s + 10]
        xa[i] = p[s + 11:s + 14]
    wind = drag_p = drag = None
    if has_drag(p):
        s = 12 + 14 * n
        wind = p[s:s + 3].copy()
        drag_p = p[s + 3:s + 5].copy()
        drag = p[s + 5:s + 5 + 2 * n].reshape(n, 2).copy()
    return Params(m_p=float(p[0]), m_b=float(p[1]), J_p=p[2:11].reshape(3, 3),
                  g=float(p[11]), m=m, J=J, l=l, xa=xa, wind=wind, drag_p=drag_p, drag=drag)


def pack_p(pr: Params) -> np.ndarray:
    """Inverse of :func:`unpack_p`: 12 + 14 N entries when wind, drag_p and drag are all
    None, else 17 + 16 N (a None among them is written as zeros)."""
    n = len(pr.m)
    assert len(pr.J) == len(pr.l) == len(pr.xa) == n
    parts = [[pr.m_p, pr.m_b], np.reshape(pr.J_p, -1), [pr.g]]
    for i in range(n):
        parts += [[pr.m[i]], np.reshape(pr.J[i], -1), [pr.l[i]], pr.xa[i]]
    long = not (pr.wind is None and pr.drag_p is None and pr.drag is None)
    if long:
        wind, c_p, c = aero(pr)
        parts += [wind, c_p, np.reshape(c, -1)]
    out = np.concatenate([np.asarray(a, dtype=float).reshape(-1) for a in parts])
    assert out.shape == (param_size(n, drag=long),)
    return out


def aero(pr: Params) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(wind (3,), plate (c1, c2) (2,), quadrotors' (c1, c2) (N, 2)); zeros for None fields."""
    n = len(pr.m)
    wind = np.zeros(3) if pr.wind is None else np.asarray(pr.wind, dtype=float).reshape(3)
    c_p = np.zeros(2) if pr.drag_p is None else np.asarray(pr.drag_p, dtype=float).reshape(2)
    c = np.zeros((n, 2)) if pr.drag is None else np.asarray(pr.drag, dtype=float).reshape(n, 2)
    return wind, c_p, c


def with_drag(p: np.ndarray, wind=(0.0, 0.0, 0.0), drag_p=(0.0, 0.0), drag=None) -> np.ndarray:
    """p of the paper's size (12 + 14 N) -> the long size 17 + 16 N with the given wind (3),
    plate drag (2) and quadrotor drags (N x 2, default zeros). A long p is re-packed with
    the new values."""
    pr = unpack_p(p)
    n = len(pr.m)
    drag = np.zeros((n, 2)) if drag is None else np.asarray(drag, dtype=float).reshape(n, 2)
    return pack_p(pr._replace(wind=np.asarray(wind, dtype=float).reshape(3),
                              drag_p=np.asarray(drag_p, dtype=float).reshape(2), drag=drag))


def drag_force(v: np.ndarray, wind: np.ndarray, c: np.ndarray) -> np.ndarray:
    """D = -(c1 + c2 |v_rel|) v_rel with v_rel = v - wind (applied at the body's CoM)."""
    v_rel = np.asarray(v, dtype=float) - wind
    return -(c[0] + c[1] * np.linalg.norm(v_rel)) * v_rel


def thrust_vectors(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Inertial thrust vectors u_i = f_i R_i e3 (rows, shape (N, 3))."""
    st = unpack_x(x)
    f, _ = unpack_u(u)
    assert len(f) == len(st.quads), "x and u are for different N"
    return np.array([f[i] * st.quads[i].R @ E3 for i in range(len(f))])


def quad_velocities(x: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Rigid model: quadrotor CoM velocities (rows, (N, 3)),
    v_i = d/dt (o_p + R_p x_i + l_i q_i) = v_p + R_p (W_p x x_i) + l_i (w_i x q_i)."""
    st, pr = unpack_x(x), unpack_p(p)
    assert len(pr.m) == len(st.quads), "x and p are for different N"
    return np.array([st.v_p + st.R_p @ np.cross(st.W_p, pr.xa[i]) + pr.l[i] * np.cross(qd.w, qd.q)
                     for i, qd in enumerate(st.quads)])


def plate_drag(v_p: np.ndarray, pr: Params) -> np.ndarray:
    """Drag on the plate, D_p = -(c1 + c2 |v_p - wind|)(v_p - wind), at its CoM (no torque)."""
    wind, c_p, _ = aero(pr)
    return drag_force(v_p, wind, c_p)


def quad_drags(v_q: np.ndarray, pr: Params) -> np.ndarray:
    """Drag on the quadrotors (rows, (N, 3)) for CoM velocities v_q (rows), at their CoM."""
    wind, _, c = aero(pr)
    return np.array([drag_force(v_q[i], wind, c[i]) for i in range(len(c))])


def drag_forces(x: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rigid model: (D_p (3,), D (N, 3) rows D_i). The ball has no drag (shielded by the plate)."""
    st, pr = unpack_x(x), unpack_p(p)
    return plate_drag(st.v_p, pr), quad_drags(quad_velocities(x, p), pr)


def drag_power(x: np.ndarray, p: np.ndarray) -> float:
    """Power of the drag forces, D_p . v_p + sum_i D_i . v_i (<= 0 when wind = 0 and c >= 0).

    x is the rigid state (22 + 18 N) or the slack state x_slack (22 + 20 N: x, rho, rho_dot),
    told apart by N from p; for x_slack the quadrotor velocities are
    :func:`slack_quad_velocities`.
    """
    pr = unpack_p(p)
    n = len(pr.m)
    x = np.asarray(x, dtype=float)
    if x.shape == (state_size(n) + 2 * n,):
        v_q = slack_quad_velocities(x, p)
        v_p = x[3:6]
    else:
        v_q = quad_velocities(x, p)
        v_p = unpack_x(x).v_p
    D = quad_drags(v_q, pr)
    return float(plate_drag(v_p, pr) @ v_p + sum(D[i] @ v_q[i] for i in range(n)))


# ---------------------------------------------------------------------------
# full model, eqs. (10)-(14)
# ---------------------------------------------------------------------------
def _full_accelerations(x: np.ndarray, u: np.ndarray, p: np.ndarray):
    """Solve (10)-(12) for [ddot o_p, dot W_p, ddot r_b], then (13) and (14).

    Returns (ddot_o_p, dot_W_p, ddot_r_b, dot_w (N,3), dot_W_i (N,3)).

    Printed (10) has ``- m_i l_i |omega_i|^2 q_i`` outside the sum; it is the
    i-th term of a sum (projection along q_i of the centripetal acceleration
    -l_i |omega_i|^2 q_i of quadrotor i). Everything else in (10)-(14) agrees
    with the Newton-Euler derivation and is used as printed.

    Wind and drag (p of 17 + 16 N entries; zero for 12 + 14 N). Newton-Euler:
    quadrotor i, m_i a_i = u_i + D_i - m_i g e3 - T_i q_i, the drag D_i acting
    at its CoM like the thrust, so u_i -> u_i + D_i wherever u_i enters
    (10), (12) (through T_i q_i = q q^T (u_i + D_i - m_i g e3 - m_i a_i)) and
    (13); plate, m_p ddot o_p = sum T_i q_i - m_p g e3 + (ball's reaction) + D_p,
    so D_p is added to the right side of (10); it acts at the plate's CoM, so
    no torque in (12). The ball equation (11) is unchanged. D_i, D_p are
    functions of the state (:func:`drag_forces`), not of the accelerations.
    """
    st = unpack_x(x)
    pr = unpack_p(p)
    f, Mq = unpack_u(u)
    n = len(st.quads)
    assert len(pr.m) == n == len(f), "x, u and p are for different N"
    R, W = st.R_p, st.W_p
    Wh = hat(W)
    Wh2 = Wh @ Wh
    Er = E_MAT @ st.r_b
    Erh = hat(Er)
    Erd = E_MAT @ st.v_b
    g, m_b, m_p = pr.g, pr.m_b, pr.m_p
    D_p, D_q = drag_forces(x, p)
    uvec = thrust_vectors(x, u) + D_q  # thrust + drag: both act at quadrotor i's CoM

    A = np.zeros((8, 8))
    b = np.zeros(8)
    io, iW, ir = slice(0, 3), slice(3, 6), slice(6, 8)

    # ---- (10) plate translation ------------------------------------------
    # (m_p + sum m_i q q^T)(ddo + g e3) + sum m_i q q^T (R W^2 x_i - R hat(x_i) dW)
    # + m_b (ddo + R W^2 E r - R hat(Er) dW + 2 R W E dr + R E ddr + g e3)
    # - sum m_i l_i |w_i|^2 q_i = sum q q^T u_i
    A[io, io] += (m_p + m_b) * np.eye(3)
    A[io, iW] += -m_b * R @ Erh
    A[io, ir] += m_b * R @ E_MAT
    b[io] += -(m_p + m_b) * g * E3 - m_b * (R @ Wh2 @ Er + 2.0 * R @ Wh @ Erd) + D_p
    # ---- (11) ball ---------------------------------------------------------
    # m_b E^T (R^T ddo + W^2 E r - hat(Er) dW + 2 W E dr + E ddr + R^T g e3) = 0
    A[ir, io] += m_b * E_MAT.T @ R.T
    A[ir, iW] += -m_b * E_MAT.T @ Erh
    A[ir, ir] += m_b * E_MAT.T @ E_MAT
    b[ir] += -m_b * E_MAT.T @ (Wh2 @ Er + 2.0 * Wh @ Erd + g * R.T @ E3)
    # ---- (12) plate orientation ------------------------------------------
    # (J_p - sum m_i hat(x_i) R^T q q^T R hat(x_i)) dW + W x J_p W
    # + sum m_i hat(x_i) R^T q q^T (ddo + g e3 - l_i |w_i|^2 q_i)
    # + m_b hat(Er)(R^T ddo + W^2 E r - hat(Er) dW + 2 W E dr + E ddr + R^T g e3)
    # = sum hat(x_i) R^T q q^T (u_i - m_i R W^2 x_i)
    A[iW, iW] += pr.J_p - m_b * Erh @ Erh
    A[iW, io] += m_b * Erh @ R.T
    A[iW, ir] += m_b * Erh @ E_MAT
    b[iW] += -Wh @ pr.J_p @ W - m_b * Erh @ (Wh2 @ Er + 2.0 * Wh @ Erd + g * R.T @ E3)

    for i in range(n):
        qd = st.quads[i]
        q, w = qd.q, qd.w
        mi, li, xi = pr.m[i], pr.l[i], pr.xa[i]
        Q = np.outer(q, q)
        xh = hat(xi)
        w2 = float(w @ w)
        # (10), terms of the sums
        A[io, io] += mi * Q
        A[io, iW] += -mi * Q @ R @ xh
        b[io] += -mi * Q @ (g * E3) - mi * Q @ R @ Wh2 @ xi + mi * li * w2 * q + Q @ uvec[i]
        # (12), terms of the sums
        A[iW, iW] += -mi * xh @ R.T @ Q @ R @ xh
        A[iW, io] += mi * xh @ R.T @ Q
        b[iW] += (-mi * xh @ R.T @ Q @ (g * E3 - li * w2 * q)
                  + xh @ R.T @ Q @ (uvec[i] - mi * R @ Wh2 @ xi))

    z = np.linalg.solve(A, b)
    ddo, dW, ddr = z[io], z[iW], z[ir]

    dw = np.zeros((n, 3))
    dWq = np.zeros((n, 3))
    for i in range(n):
        qd = st.quads[i]
        q = qd.q
        mi, li, xi = pr.m[i], pr.l[i], pr.xa[i]
        qh = hat(q)
        # (13): m_i (hat(q) ddo + l_i dw + hat(q) R W^2 x_i - hat(q) R hat(x_i) dW)
        #       = hat(q) (u_i + D_i - m_i g e3);  component of dw along q is zero.
        rhs = qh @ (uvec[i] - mi * g * E3) - mi * qh @ (ddo + R @ Wh2 @ xi - R @ hat(xi) @ dW)
        dw[i] = rhs / (mi * li)
        # (14): J_i dW_i + W_i x J_i W_i = M_i
        Ji = pr.J[i]
        dWq[i] = np.linalg.solve(Ji, Mq[i] - np.cross(qd.W, Ji @ qd.W))
    return ddo, dW, ddr, dw, dWq


def full_dynamics(x: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
    """xdot (22 + 18 N) of the full model, eqs. (10)-(14) plus the kinematics (1)-(3).

    dot o_p = v_p, dot R = R hat(W) (row by row), dot q_i = w_i x q_i,
    dot r_b = v_b. With a long p, the wind and drag forces of
    :func:`_full_accelerations` are included.
    """
    st = unpack_x(x)
    ddo, dW, ddr, dw, dWq = _full_accelerations(x, u, p)
    quads = []
    for i in range(len(st.quads)):
        qd = st.quads[i]
        quads.append(Quad(q=np.cross(qd.w, qd.q), w=dw[i], R=qd.R @ hat(qd.W), W=dWq[i]))
    xdot = State(o_p=st.v_p, v_p=ddo, R_p=st.R_p @ hat(st.W_p), W_p=dW,
                 r_b=st.v_b, v_b=ddr, quads=tuple(quads))
    return pack_x(xdot)


# ---------------------------------------------------------------------------
# energy (Section II-A) and tension (15)
# ---------------------------------------------------------------------------
def energy(x: np.ndarray, p: np.ndarray) -> tuple[float, float]:
    """Kinetic and potential energy (T, U) as printed in Section II-A (drag does not change them:
    d/dt (T + U) = sum_i (u_i . v_i + M_i . W_i) + :func:`drag_power`)."""
    st = unpack_x(x)
    pr = unpack_p(p)
    assert len(pr.m) == len(st.quads), "x and p are for different N"
    R, W = st.R_p, st.W_p
    Wh = hat(W)
    Er = E_MAT @ st.r_b
    T = 0.5 * pr.m_p * st.v_p @ st.v_p + 0.5 * W @ pr.J_p @ W
    U = pr.m_p * pr.g * st.o_p[2]
    for i in range(len(st.quads)):
        qd = st.quads[i]
        vi = st.v_p + R @ Wh @ pr.xa[i] + pr.l[i] * hat(qd.w) @ qd.q
        T += 0.5 * pr.m[i] * vi @ vi + 0.5 * qd.W @ pr.J[i] @ qd.W
        oi = st.o_p + R @ pr.xa[i] + pr.l[i] * qd.q
        U += pr.m[i] * pr.g * oi[2]
    vb = st.v_p + R @ Wh @ Er + R @ E_MAT @ st.v_b
    T += 0.5 * pr.m_b * vb @ vb
    U += pr.m_b * pr.g * (st.o_p + R @ Er)[2]
    return float(T), float(U)


def cable_tension(x: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Scalar tensions T_i (N,) with mu_i = T_i q_i, from (15).

    mu_i = q q^T (u_i + D_i) - m_i q q^T (ddo + R W^2 x_i - R hat(x_i) dW + g e3 - l_i |w_i|^2 q_i),
    accelerations from :func:`full_dynamics`: Newton's law for quadrotor i,
    m_i a_i = u_i + D_i - m_i g e3 - T_i q_i, along q_i, with D_i its drag
    (:func:`drag_forces`, zero for the paper's p). Positive when the cable pulls
    the quadrotor towards the plate (taut).
    """
    st = unpack_x(x)
    pr = unpack_p(p)
    ddo, dW, _, _, _ = _full_accelerations(x, u, p)
    uvec = thrust_vectors(x, u) + drag_forces(x, p)[1]
    R, Wh = st.R_p, hat(st.W_p)
    n = len(st.quads)
    T = np.zeros(n)
    for i in range(n):
        q, w = st.quads[i].q, st.quads[i].w
        xi = pr.xa[i]
        acc_q = q @ (ddo + R @ Wh @ Wh @ xi - R @ hat(xi) @ dW + pr.g * E3) - pr.l[i] * (w @ w)
        T[i] = q @ uvec[i] - pr.m[i] * acc_q
    return T


# ---------------------------------------------------------------------------
# ball-plate subsystem, (16)-(20)
# ---------------------------------------------------------------------------
def ball_plate_blocks(x_bp: np.ndarray, p: np.ndarray):
    """(M11 2x2, M12 2x6, M22 6x6, N1 (2,), N2 (6,)) of (19)-(20).

    Acceleration vector ordered [ddot o_p; dot W_p]. N2's first block is
    (m_p + m_b) g e3 + m_b R W^2 E r + 2 m_b R W E dr (the printed form lacks
    the m_b on the Coriolis term).
    """
    s = unpack_x_bp(x_bp)
    pr = unpack_p(p)
    m_b, m_p, g = pr.m_b, pr.m_p, pr.g
    R, W = s.R_p, s.W_p
    Wh = hat(W)
    Er = E_MAT @ s.r_b
    Erh = hat(Er)
    Erd = E_MAT @ s.v_b
    M11 = m_b * np.eye(2)
    M12 = np.hstack([m_b * E_MAT.T @ R.T, -m_b * E_MAT.T @ Erh])
    M22 = np.block([[(m_p + m_b) * np.eye(3), -m_b * R @ Erh],
                    [m_b * Erh @ R.T, pr.J_p - m_b * Erh @ Erh]])
    N1 = m_b * E_MAT.T @ (Wh @ Wh @ Er + 2.0 * Wh @ Erd + g * R.T @ E3)
    N2 = np.concatenate([
        (m_p + m_b) * g * E3 + m_b * R @ Wh @ Wh @ Er + 2.0 * m_b * R @ Wh @ Erd,
        Wh @ pr.J_p @ W + m_b * Erh @ (Wh @ Wh @ Er + 2.0 * Wh @ Erd + g * R.T @ E3),
    ])
    return M11, M12, M22, N1, N2


def ball_plate_accel(x_bp: np.ndarray, mu: np.ndarray, p: np.ndarray):
    """Solve (19)-(20) (i.e. (16)-(18)) for given cable forces mu (Nx3, rows mu_i).

    F = sum mu_i, tau = sum hat(x_i) R_p^T mu_i. Returns
    (ddot r_b (2,), ddot o_p (3,), dot W_p (3,)).

    The plate's drag D_p (:func:`plate_drag`, from v_p in x_bp; zero for the
    paper's p) is an external force at the plate's CoM: it is added to F only
    (no torque). :func:`ball_plate_blocks` (used by the controller) stays the
    paper's, without drag.
    """
    s = unpack_x_bp(x_bp)
    pr = unpack_p(p)
    n = len(pr.m)
    mu = np.asarray(mu, dtype=float).reshape(n, 3)
    F = mu.sum(axis=0) + plate_drag(s.v_p, pr)
    tau = sum(hat(pr.xa[i]) @ s.R_p.T @ mu[i] for i in range(n))
    M11, M12, M22, N1, N2 = ball_plate_blocks(x_bp, p)
    M = np.block([[M11, M12], [M12.T, M22]])
    rhs = np.concatenate([-N1, np.concatenate([F, tau]) - N2])
    z = np.linalg.solve(M, rhs)
    return z[0:2], z[2:5], z[5:8]


# ---------------------------------------------------------------------------
# slack cables: the hybrid model in a given mode (taut_i = 1: rigid link, 0: slack)
# ---------------------------------------------------------------------------
def slack_state_size(n: int) -> int:
    """len(x_slack) = 22 + 20 N: x (22 + 18 N), then rho (N), then rho_dot (N)."""
    return 22 + 20 * n


def unpack_x_slack(x_slack: np.ndarray, p: np.ndarray) -> tuple[State, np.ndarray, np.ndarray]:
    """(State of x, rho (N,), rho_dot (N,)) of x_slack; N from p."""
    x_slack = np.asarray(x_slack, dtype=float)
    n = n_quads_from_p(p)
    nx = state_size(n)
    if x_slack.shape != (slack_state_size(n),):
        raise ValueError(f"x_slack has {np.size(x_slack)} entries, not 22 + 20 N = {slack_state_size(n)}")
    return unpack_x(x_slack[:nx]), x_slack[nx:nx + n].copy(), x_slack[nx + n:].copy()


def slack_quad_positions(x_slack: np.ndarray, p: np.ndarray) -> np.ndarray:
    """o_i = o_p + R_p x_i + rho_i q_i (rows, (N, 3))."""
    st, rho, _ = unpack_x_slack(x_slack, p)
    pr = unpack_p(p)
    return np.array([st.o_p + st.R_p @ pr.xa[i] + rho[i] * qd.q for i, qd in enumerate(st.quads)])


def slack_quad_velocities(x_slack: np.ndarray, p: np.ndarray) -> np.ndarray:
    """v_i = d/dt o_i = v_p + R_p (W_p x x_i) + rho_dot_i q_i + rho_i (w_i x q_i) (rows, (N, 3))."""
    st, rho, rho_dot = unpack_x_slack(x_slack, p)
    pr = unpack_p(p)
    return np.array([st.v_p + st.R_p @ np.cross(st.W_p, pr.xa[i]) + rho_dot[i] * qd.q
                     + rho[i] * np.cross(qd.w, qd.q) for i, qd in enumerate(st.quads)])


def slack_drag_forces(x_slack: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(D_p (3,), D (N, 3)) with the quadrotor velocities of :func:`slack_quad_velocities`."""
    pr = unpack_p(p)
    v_p = np.asarray(x_slack, dtype=float)[3:6]
    return plate_drag(v_p, pr), quad_drags(slack_quad_velocities(x_slack, p), pr)


def slack_energy(x_slack: np.ndarray, p: np.ndarray) -> tuple[float, float]:
    """Kinetic and potential energy (T, U) of the whole system with o_i, v_i of x_slack."""
    st, _, _ = unpack_x_slack(x_slack, p)
    pr = unpack_p(p)
    R, W = st.R_p, st.W_p
    Er = E_MAT @ st.r_b
    o_q, v_q = slack_quad_positions(x_slack, p), slack_quad_velocities(x_slack, p)
    v_b = st.v_p + R @ np.cross(W, Er) + R @ E_MAT @ st.v_b
    T = 0.5 * pr.m_p * st.v_p @ st.v_p + 0.5 * W @ pr.J_p @ W + 0.5 * pr.m_b * v_b @ v_b
    U = pr.g * (pr.m_p * st.o_p[2] + pr.m_b * (st.o_p + R @ Er)[2])
    for i, qd in enumerate(st.quads):
        T += 0.5 * pr.m[i] * v_q[i] @ v_q[i] + 0.5 * qd.W @ pr.J[i] @ qd.W
        U += pr.m[i] * pr.g * o_q[i][2]
    return float(T), float(U)


class SlackAccel(NamedTuple):
    """Accelerations of :func:`slack_accelerations` (all inertial unless said)."""
    ddo: np.ndarray       # (3,) plate CoM
    dW: np.ndarray        # (3,) plate body angular acceleration
    ddr: np.ndarray       # (2,) ball, plate frame
    a_q: np.ndarray       # (N, 3) quadrotor CoM accelerations
    dw: np.ndarray        # (N, 3) dot w_i
    rho_ddot: np.ndarray  # (N,)
    dWq: np.ndarray       # (N, 3) quadrotor body angular accelerations
    tension: np.ndarray   # (N,) T_i (0 for slack cables)
    normal: float         # ball's normal force along R_p e3 (on the ball)


def slack_accelerations(x_slack: np.ndarray, u: np.ndarray, p: np.ndarray, taut) -> SlackAccel:
    """Newton-Euler of the hybrid (slack-cable) model in the mode ``taut`` (N flags, 1 = taut).

    Bodies and forces (D = drag, :func:`slack_drag_forces`; the ball has none):

    * plate:  m_p ddo = -m_p g e3 + D_p + sum_taut T_j q_j - lam n,   n = R_p e3,
              J_p dW + W x J_p W = sum_taut x_j x (R_p^T T_j q_j) + (E r_b) x (-lam e3);
    * ball:   m_b a_b = -m_b g e3 + lam n (frictionless: only a normal force lam),
              a_b = ddo + R_p (W x (W x E r) + dW x E r + 2 W x E dr + E ddr);
    * quad i: m_i a_i = u_i + D_i - m_i g e3 - T_i q_i   (T_i = 0 when slack),
              J_i dW_i + W_i x J_i W_i = M_i;
    * taut cable j (rigid link, rho_ddot_j = 0): with the relative position
      r = o_j - a_j = rho q (a_j = o_p + R_p x_j the attachment point),
      r'' = (rho_ddot - rho |w|^2) q + 2 rho_dot (w x q) + rho (dw x q)   (w . q = 0),
      so along q: q . (a_j - a''_j) = -rho_j |w_j|^2, with
      a''_j = ddo + R_p (W x (W x x_j) + dW x x_j).

    The unknowns (ddo, dW, ddr, lam, a_j and T_j for the taut j) are solved
    from these 9 + 4 k linear equations (k taut cables). Slack quadrotors are
    free point masses, a_i = (u_i + D_i)/m_i - g e3. Then for every cable the
    relative acceleration r'' = a_i - a''_i gives, from the formula above,
    rho_ddot = q . r'' + rho |w|^2 (replaced by 0 for taut cables, where it
    holds by construction) and, taking q x (.) with dw . q = 0,
    dw = (q x r'' - 2 rho_dot w) / rho.  rho and rho_dot are the state's in
    every mode (rho = l, rho_dot = 0 for a consistent taut cable).
    """
    st, rho, rho_dot = unpack_x_slack(x_slack, p)
    pr = unpack_p(p)
    f, Mq = unpack_u(u)
    n = len(pr.m)
    assert len(f) == n, "x_slack, u and p are for different N"
    taut = np.asarray(taut, dtype=float).reshape(-1)
    assert taut.shape == (n,), "taut must have N entries"
    is_taut = taut > 0.5
    R, W = st.R_p, st.W_p
    Wh = hat(W)
    Er, Erd = E_MAT @ st.r_b, E_MAT @ st.v_b
    nvec = R @ E3
    g = pr.g
    D_p, D_q = slack_drag_forces(x_slack, p)
    F_q = np.array([f[i] * st.quads[i].R @ E3 for i in range(n)]) + D_q  # thrust + drag on quad i
    tight = [j for j in range(n) if is_taut[j]]
    k = len(tight)
    # unknown vector: [ddo 0:3, dW 3:6, ddr 6:8, lam 8, then per taut j: a_j (3), T_j (1)]
    nz = 9 + 4 * k
    A = np.zeros((nz, nz))
    b = np.zeros(nz)
    io, iW, ir, il = slice(0, 3), slice(3, 6), slice(6, 8), 8
    # plate translation (rows 0:3)
    A[0:3, io] = pr.m_p * np.eye(3)
    A[0:3, il] = nvec
    b[0:3] = -pr.m_p * g * E3 + D_p
    # plate rotation, body frame (rows 3:6)
    A[3:6, iW] = pr.J_p
    A[3:6, il] = np.cross(Er, E3)
    b[3:6] = -np.cross(W, pr.J_p @ W)
    # ball (rows 6:9), 3 components
    A[6:9, io] = pr.m_b * np.eye(3)
    A[6:9, iW] = -pr.m_b * R @ hat(Er)
    A[6:9, ir] = pr.m_b * R @ E_MAT
    A[6:9, il] = -nvec
    b[6:9] = -pr.m_b * g * E3 - pr.m_b * R @ (Wh @ Wh @ Er + 2.0 * Wh @ Erd)
    for c, j in enumerate(tight):
        q, w = st.quads[j].q, st.quads[j].w
        xj = pr.xa[j]
        ia = slice(9 + 4 * c, 12 + 4 * c)
        iT = 12 + 4 * c
        # cable force T_j q_j on the plate at x_j
        A[0:3, iT] = -q
        A[3:6, iT] = -np.cross(xj, R.T @ q)
        # quadrotor j (rows ia)
        A[ia, ia] = pr.m[j] * np.eye(3)
        A[ia, iT] = q
        b[ia] = F_q[j] - pr.m[j] * g * E3
        # rigid link along q_j (row iT): q . a_j - q . (ddo - R hat(x_j) dW) = q . R W^2 x_j - rho |w|^2
        A[iT, ia] = q
        A[iT, io] = -q
        A[iT, iW] = q @ R @ hat(xj)
        b[iT] = q @ R @ Wh @ Wh @ xj - rho[j] * (w @ w)
    z = np.linalg.solve(A, b)
    ddo, dW, ddr, lam = z[io], z[iW], z[ir], float(z[il])
    a_q = np.zeros((n, 3))
    T = np.zeros(n)
    for i in range(n):
        a_q[i] = F_q[i] / pr.m[i] - g * E3
    for c, j in enumerate(tight):
        a_q[j] = z[9 + 4 * c:12 + 4 * c]
        T[j] = z[12 + 4 * c]
    dw = np.zeros((n, 3))
    rdd = np.zeros(n)
    dWq = np.zeros((n, 3))
    for i in range(n):
        qd = st.quads[i]
        q, w = qd.q, qd.w
        a_att = ddo + R @ (Wh @ Wh @ pr.xa[i] + np.cross(dW, pr.xa[i]))
        r2 = a_q[i] - a_att
        rdd[i] = 0.0 if is_taut[i] else q @ r2 + rho[i] * (w @ w)
        dw[i] = (np.cross(q, r2) - 2.0 * rho_dot[i] * w) / rho[i]
        dWq[i] = np.linalg.solve(pr.J[i], Mq[i] - np.cross(qd.W, pr.J[i] @ qd.W))
    return SlackAccel(ddo=ddo, dW=dW, ddr=ddr, a_q=a_q, dw=dw, rho_ddot=rdd, dWq=dWq,
                      tension=T, normal=lam)


def slack_dynamics(x_slack: np.ndarray, u: np.ndarray, p: np.ndarray, taut) -> tuple[np.ndarray, np.ndarray]:
    """(xdot_slack (22 + 20 N), tension (N,)) of the hybrid model in mode ``taut``.

    x_slack = [x (22 + 18 N), rho (N), rho_dot (N)]; accelerations from
    :func:`slack_accelerations`; kinematics dot o_p = v_p, dot R = R hat(W),
    dot r_b = v_b, dot q_i = w_i x q_i, dot rho = rho_dot. The tension of a
    slack cable is 0; a taut cable's T_i is whatever the rigid link needs
    (it may come out negative: choosing the mode is the caller's business).
    With every cable taut and rho = l, rho_dot = 0 this is :func:`full_dynamics`.
    """
    st, rho, rho_dot = unpack_x_slack(x_slack, p)
    acc = slack_accelerations(x_slack, u, p, taut)
    quads = tuple(Quad(q=np.cross(qd.w, qd.q), w=acc.dw[i], R=qd.R @ hat(qd.W), W=acc.dWq[i])
                  for i, qd in enumerate(st.quads))
    xdot = State(o_p=st.v_p, v_p=acc.ddo, R_p=st.R_p @ hat(st.W_p), W_p=acc.dW,
                 r_b=st.v_b, v_b=acc.ddr, quads=quads)
    return np.concatenate([pack_x(xdot), rho_dot, acc.rho_ddot]), acc.tension


# ---------------------------------------------------------------------------
# controller, Section III (feedforward terms of (32), (35) set to zero)
# ---------------------------------------------------------------------------
# The pieces are module-level functions and :func:`controller` looks each one
# up at call time, so the tests can replace one of them by a deliberately
# broken variant and check that the closed-loop tests notice.
NK = 12  # gains k1 k2 k3 k4 k5 k6 k7 k8 kR kW eps z_d (interface.md)
NK_INT = 13  # ... optionally followed by k_int (internal tension; 0 = the paper)
NK_LEAD = 14  # ... and k_lead (the lead on the motors' lag, with rotors; 0 = none)
K_NAMES = ("k1", "k2", "k3", "k4", "k5", "k6", "k7", "k8", "kR", "kW", "eps", "z_d", "k_int", "k_lead")
E1 = np.array([1.0, 0.0, 0.0])


def unpack_k(k: np.ndarray) -> dict:
    """Gains vector (12, 13 or 14) -> dict of named gains (interface.md order).

    The 13th entry, k_int, is the internal-tension gain; it is 0.0 when k has
    only the interface's 12 entries (the paper's minimum-norm allocation).
    The 14th, k_lead, leads each motor on its lag (:func:`motor_drive`); 0.0 when absent.
    """
    k = np.asarray(k, dtype=float)
    assert k.shape in ((NK,), (NK_INT,), (NK_LEAD,)), k.shape
    out = {n: float(v) for n, v in zip(K_NAMES, k)}
    out.setdefault("k_int", 0.0)
    out.setdefault("k_lead", 0.0)
    return out


def pfl_inputs(x_bp: np.ndarray, p: np.ndarray, k: np.ndarray):
    """New inputs (U1, U2) of the partial feedback linearization, eqs. (21)-(22).

    eta = 1/2 vee(R_p - R_p^T) (gradient of Psi = 1/2 tr(I - R_p)),
    U2 = -k2 eta - k1 W_p,
    U1 = R_p e3 e3^T (-k5 v_p - k6 (o_p - z_d e3))
         + (1/m_b) R_p E (-N1 + M11 (k4 r_b + k3 v_b)).
    Returns (U1, U2, eta).
    """
    s = unpack_x_bp(x_bp)
    pr = unpack_p(p)
    g = unpack_k(k)
    R = s.R_p
    M11, _, _, N1, _ = ball_plate_blocks(x_bp, p)
    eta = 0.5 * vee(R - R.T)
    U2 = -g["k2"] * eta - g["k1"] * s.W_p
    h = -g["k5"] * s.v_p - g["k6"] * (s.o_p - g["z_d"] * E3)
    U1 = (R @ E3) * (E3 @ h) + (1.0 / pr.m_b) * R @ E_MAT @ (
        -N1 + M11 @ (g["k4"] * s.r_b + g["k3"] * s.v_b))
    return U1, U2, eta


def pfl_wrench(x_bp: np.ndarray, p: np.ndarray, U1: np.ndarray, U2: np.ndarray):
    """[F; tau] = N2 - M12^T M11^-1 N1 + (M22 - M12^T M11^-1 M12) [U1; U2]."""
    M11, M12, M22, N1, N2 = ball_plate_blocks(x_bp, p)
    M11inv = np.linalg.inv(M11)
    Ft = (N2 - M12.T @ M11inv @ N1
          + (M22 - M12.T @ M11inv @ M12) @ np.concatenate([U1, U2]))
    return Ft[0:3], Ft[3:6]


def allocation_matrix(xa: np.ndarray) -> np.ndarray:
    """A = [[I, ..., I], [hat(x_0), ..., hat(x_{N-1})]] (6 x 3N): A lambda =
    [sum lambda_i; sum hat(x_i) lambda_i] for plate-frame forces lambda_i."""
    xa = np.asarray(xa, dtype=float).reshape(-1, 3)
    return np.vstack([np.hstack([np.eye(3)] * len(xa)),
                      np.hstack([hat(xi) for xi in xa])])


def min_norm_lambda(xa: np.ndarray, b: np.ndarray) -> np.ndarray:
    """lambda = A^+ b (3N,), the minimum-norm solution of A lambda = b (b = [R_p^T F; tau]),
    with the SVD-based pseudo-inverse (any N; equals A^T (A A^T)^-1 b for full row rank A)."""
    return np.linalg.pinv(allocation_matrix(xa)) @ np.asarray(b, dtype=float)


def allocate_tensions(R_p: np.ndarray, xa: np.ndarray, F: np.ndarray,
                      tau: np.ndarray) -> np.ndarray:
    """Minimum-norm mu (Nx3, rows mu_i, inertial) with sum mu_i = F and
    sum hat(x_i) R_p^T mu_i = tau: lambda = A^+ [R_p^T F; tau] (the paper's
    A^T (A A^T)^-1 [R_p^T F; tau]), mu_i = R_p lambda_i."""
    lam = min_norm_lambda(xa, np.concatenate([R_p.T @ F, tau]))
    return np.array([R_p @ lam[3 * i:3 * i + 3] for i in range(len(lam) // 3)])


def null_space_projector(xa: np.ndarray) -> np.ndarray:
    """N_A = I - A^+ A (3N x 3N), the orthogonal projector onto the null space of A,
    computed as V_0 V_0^T from the right singular vectors V_0 of A with zero singular value."""
    A = allocation_matrix(xa)
    _, sv, Vt = np.linalg.svd(A, full_matrices=True)
    tol = max(A.shape) * np.finfo(float).eps * (sv[0] if sv.size else 0.0)
    rank = int(np.sum(sv > tol))
    V0 = Vt[rank:].T
    return V0 @ V0.T


def internal_tension_direction(p_or_xa) -> np.ndarray:
    """d (3N,), plate frame: d_i = unit vector of (x_i - c) with its z component set to 0,
    c = mean of the x_i (attachment points' centroid). A d_i whose in-plane part vanishes
    (|.| <= 1e-12) is 0. Accepts the parameter vector p (12 + 14N) or xa (N x 3)."""
    arr = np.asarray(p_or_xa, dtype=float)
    xa = unpack_p(arr).xa if arr.ndim == 1 else arr.reshape(-1, 3)
    c = xa.mean(axis=0)
    d = xa - c
    d[:, 2] = 0.0
    nrm = np.linalg.norm(d, axis=1)
    d = np.where(nrm[:, None] > 1e-12, d / np.where(nrm > 1e-12, nrm, 1.0)[:, None], 0.0)
    return d.reshape(-1)


def internal_lambda(xa: np.ndarray, k_int: float) -> np.ndarray:
    """The internal-tension part of lambda (3N, plate frame): k_int N_A d."""
    return float(k_int) * null_space_projector(xa) @ internal_tension_direction(xa)


def internal_tensions(R_p: np.ndarray, xa: np.ndarray, k_int: float) -> np.ndarray:
    """Inertial internal-tension increments (Nx3, rows R_p (k_int N_A d)_i), added to the
    minimum-norm mu of :func:`allocate_tensions`; they change neither sum mu_i nor
    sum hat(x_i) R_p^T mu_i."""
    lam = internal_lambda(xa, k_int)
    return np.array([R_p @ lam[3 * i:3 * i + 3] for i in range(len(lam) // 3)])


def parallel_thrust(q, w, mu_i, a_i, m_i, l_i) -> np.ndarray:
    """u_par = q q^T mu + m q q^T a - m l |w|^2 q (projection form of (15))."""
    Q = np.outer(q, q)
    return Q @ mu_i + m_i * Q @ a_i - m_i * l_i * float(w @ w) * q


def perpendicular_thrust(q, w, mu_i, a_i, m_i, l_i, k7, k8) -> np.ndarray:
    """u_perp of (32) without feedforward (omega_id = 0, dot omega_id = 0):
    q_id = mu/|mu|, e_q = hat(q_id) q, e_w = w,
    u_perp = -m hat(q)^2 a + m l hat(q) (k7 e_q + k8 e_w)."""
    q_d = mu_i / np.linalg.norm(mu_i)
    e_q = np.cross(q_d, q)
    e_w = np.asarray(w, dtype=float)
    qh = hat(q)
    return -m_i * qh @ qh @ a_i + m_i * l_i * qh @ (k7 * e_q + k8 * e_w)


def desired_attitude(b3: np.ndarray, b1: np.ndarray = E1) -> np.ndarray:
    """R_d = [c1, c2, b3], c1 = -hat(b3)^2 b1 / |.|, c2 = hat(b3) b1 / |.| (34)."""
    B = hat(b3)
    c1 = -B @ B @ b1
    c2 = B @ b1
    return np.column_stack([c1 / np.linalg.norm(c1), c2 / np.linalg.norm(c2), b3])


def quad_attitude_control(u_i, R_i, W_i, J_i, kR, kW, eps):
    """f_i, M_i of (34)-(35) with Omega_id = 0, dot Omega_id = 0.

    b3 = u/|u|, b1 = e1, e_R = 1/2 vee(R_d^T R - R^T R_d), e_W = W,
    f = |u|, M = -(kR/eps^2) e_R - (kW/eps) e_W + W x J W.
    Returns (f, M, e_R, e_W, R_d).
    """
    f = float(np.linalg.norm(u_i))
    R_d = desired_attitude(u_i / f, E1)
    e_R = 0.5 * vee(R_d.T @ R_i - R_i.T @ R_d)
    e_W = np.asarray(W_i, dtype=float).copy()
    M = -(kR / eps ** 2) * e_R - (kW / eps) * e_W + np.cross(W_i, J_i @ W_i)
    return f, M, e_R, e_W, R_d


def controller(x: np.ndarray, p: np.ndarray, k: np.ndarray, feedforward: bool = False) -> dict:
    """Section III controller: PFL -> allocation -> u_par, u_perp -> f_i, M_i.

    N (>= 3) is inferred from x (22 + 18N) and p (12 + 14N); k has 12 entries
    or 13 (k_int appended: mu = R_p (A^+ [R_p^T F; tau] + k_int N_A d)_i, see
    :func:`internal_tensions`; k_int = 0 or absent gives the paper's minimum-norm mu).

    Keys: U1, U2 (3), F, tau (3), mu (Nx3, rows mu_i, inertial), u_par, u_perp,
    thrust (Nx3, rows u_i = u_par_i + u_perp_i), f (N), M (Nx3), u (4N, plant
    input f_0 M_0 f_1 M_1 ...), e_R, e_W (Nx3); extras: eta (3), a (Nx3,
    rows a_i), R_d (Nx3x3, desired quadrotor attitudes), mu_min_norm (Nx3, the
    minimum-norm part of mu), mu_int (Nx3, its internal-tension part; zeros
    when k_int = 0).

    Only feedforward=False (omega_id, dot omega_id, Omega_id, dot Omega_id
    all zero) is implemented. p may have 17 + 16N entries: the wind and drag
    entries are ignored (the paper's controller; drag acts as a disturbance).
    """
    if feedforward:
        raise NotImplementedError("feedforward terms of (32) and (35) are not implemented")
    x = np.asarray(x, dtype=float)
    st = unpack_x(x)
    pr = unpack_p(p)
    g = unpack_k(k)
    n = len(st.quads)
    assert len(pr.m) == n, "x and p are for different N"
    R, Wh = st.R_p, hat(st.W_p)
    U1, U2, eta = pfl_inputs(x[:22], p, k)
    F, tau = pfl_wrench(x[:22], p, U1, U2)
    mu_mn = allocate_tensions(R, pr.xa, F, tau)
    if g["k_int"] != 0.0:
        mu_int = internal_tensions(R, pr.xa, g["k_int"])
        mu = mu_mn + mu_int
    else:  # the paper: exactly the minimum-norm tensions
        mu_int = np.zeros((n, 3))
        mu = mu_mn
    out = {nm: np.zeros((n, 3)) for nm in ("a", "u_par", "u_perp", "thrust", "M", "e_R", "e_W")}
    f = np.zeros(n)
    R_d = np.zeros((n, 3, 3))
    for i in range(n):
        qd = st.quads[i]
        xi, mi, li = pr.xa[i], pr.m[i], pr.l[i]
        a_i = U1 + R @ Wh @ Wh @ xi - R @ hat(xi) @ U2 + pr.g * E3
        up = parallel_thrust(qd.q, qd.w, mu[i], a_i, mi, li)
        un = perpendicular_thrust(qd.q, qd.w, mu[i], a_i, mi, li, g["k7"], g["k8"])
        ui = up + un
        fi, Mi, eRi, eWi, Rdi = quad_attitude_control(ui, qd.R, qd.W, pr.J[i],
                                                      g["kR"], g["kW"], g["eps"])
        out["a"][i], out["u_par"][i], out["u_perp"][i], out["thrust"][i] = a_i, up, un, ui
        out["M"][i], out["e_R"][i], out["e_W"][i] = Mi, eRi, eWi
        f[i], R_d[i] = fi, Rdi
    out.update(U1=U1, U2=U2, F=F, tau=tau, mu=mu, f=f, u=pack_u(f, out["M"]),
               eta=eta, R_d=R_d, mu_min_norm=mu_mn, mu_int=mu_int)
    return out


# ---------------------------------------------------------------------------
# rotors (issue 24): mixer, desaturation by priority, motor lag
# ---------------------------------------------------------------------------
# Written from the shared specification of the rotor model (issue 24), not from derive/.
# The stages are module-level functions that :func:`allocate` (and the team functions below)
# look up at call time, so the self-checks can replace one by a broken variant (a spin sign,
# yaw before roll/pitch, ...) and see their checks fail.
ROTOR_SPIN = np.array([1.0, -1.0, 1.0, -1.0])
"""s_j: rotor j's reaction moment about the body e3 is yaw_coefficient * s_j * f_j."""
ROTOR_FIELDS = ("rotor_arm", "thrust_min", "thrust_max", "yaw_coefficient", "time_constant")
"""The rotor entries of p, suffixed _i, five per quadrotor after every drag_i (quadrotor 0's five first)."""
N_ROTORS = 4


class Rotors(NamedTuple):
    """One quadrotor's rotor table (p's rotor_arm_i .. time_constant_i)."""
    arm: float              # m, rotor j at arm (cos(pi/4 + j pi/2), sin(pi/4 + j pi/2), 0), body frame
    thrust_min: float       # N per rotor
    thrust_max: float       # N per rotor
    yaw_coefficient: float  # m: yaw moment per newton of thrust
    time_constant: float    # s: first-order lag of each rotor's thrust; 0 = none


def rotor_params(p) -> tuple[Rotors, ...]:
    """The N rotor tables of p (17 + 21 N entries), read by name through cablesus.layout, the contract
    (the only part of this file that reads a layout instead of hard-coding it; :func:`with_rotors`
    writes them by hand, so the two agreeing checks the layout's order)."""
    from cablesus.layout import for_params

    n, kind = p_kind(p)
    if kind != "rotors":
        raise ValueError(f"p has {np.size(p)} entries: no rotor entries (17 + 21 N)")
    vals = for_params(np.size(p)).p.unpack(np.asarray(p, dtype=float))
    return tuple(Rotors(*(float(np.reshape(vals[f"{name}_{i}"], -1)[0]) for name in ROTOR_FIELDS))
                 for i in range(n))


def with_rotors(p: np.ndarray, rotors) -> np.ndarray:
    """p (12 + 14 N: zero wind and drag; or 17 + 16 N) followed by the N rotor tables, in the
    specification's order: the five entries of quadrotor 0 (:data:`ROTOR_FIELDS`), then quadrotor 1's, ..."""
    pr = unpack_p(p)
    n = len(pr.m)
    base = p if has_drag(p) else pack_p(pr._replace(wind=np.zeros(3), drag_p=np.zeros(2), drag=np.zeros((n, 2))))
    base = np.asarray(base, dtype=float)[:param_size(n, drag=True)]
    rotors = list(rotors)
    assert len(rotors) == n, "one rotor table per quadrotor"
    out = np.concatenate([base] + [np.array(tuple(r), dtype=float) for r in rotors])
    assert out.shape == (param_size(n, rotors=True),)
    return out


def rotor_positions(arm: float) -> np.ndarray:
    """r_j = arm (cos(pi/4 + j pi/2), sin(pi/4 + j pi/2), 0) (rows, (4, 3)), body frame: the X layout,
    rotor 0 front left of the body x axis ... rotor 3 front right, counter-clockwise seen from above."""
    ang = np.pi / 4 + np.arange(N_ROTORS) * np.pi / 2
    return float(arm) * np.column_stack([np.cos(ang), np.sin(ang), np.zeros(N_ROTORS)])


def mixer(rot: Rotors) -> np.ndarray:
    """B (4 x 4) with [f; M] = B [f_0 .. f_3]: column j is rotor j's wrench per newton, the force e3 and
    the moment r_j x e3 + c s_j e3 = (y_j, -x_j, c s_j) (thrust along the body e3 at r_j, plus the
    reaction moment of its spin)."""
    r = rotor_positions(rot.arm)
    cols = [np.r_[1.0, np.cross(r[j], E3) + rot.yaw_coefficient * ROTOR_SPIN[j] * E3] for j in range(N_ROTORS)]
    return np.column_stack(cols)


def rotor_wrench(thrusts: np.ndarray, rot: Rotors) -> tuple[float, np.ndarray]:
    """(f, M (3,)) of one quadrotor's four rotor thrusts."""
    w = mixer(rot) @ np.asarray(thrusts, dtype=float).reshape(N_ROTORS)
    return float(w[0]), w[1:4]


def demand_parts(f: float, M: np.ndarray, rot: Rotors) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(d_T, d_rp, d_y): B^-1 [f; 0; 0; 0], B^-1 [0; M1; M2; 0], B^-1 [0; 0; 0; M3] (each (4,)).

    B's rows (1), (y_j), (-x_j), (c s_j) are orthogonal, with squared norms 4, 2 a^2, 2 a^2 and
    4 c^2, so B^-1 = B^T diag(1/4, 1/(2 a^2), 1/(2 a^2), 1/(4 c^2)): written out per rotor,
    d_j = f/4 + (y_j M1 - x_j M2)/(2 a^2) + s_j M3/(4 c). (The self-checks verify B d = [f; M].)
    """
    M = np.asarray(M, dtype=float).reshape(3)
    r = rotor_positions(rot.arm)
    d_T = np.full(N_ROTORS, float(f) / 4.0)
    d_rp = (r[:, 1] * M[0] - r[:, 0] * M[1]) / (2.0 * rot.arm ** 2)
    d_y = ROTOR_SPIN * M[2] / (4.0 * rot.yaw_coefficient)
    return d_T, d_rp, d_y


def clamp(v, lo: float, hi: float):
    """min(max(v, lo), hi) (lo <= hi)."""
    return np.minimum(np.maximum(v, lo), hi)


def fit_roll_pitch(d_rp: np.ndarray, rot: Rotors) -> tuple[np.ndarray, float]:
    """Stage 1: roll and pitch first, scaled only when their spread w = max d_rp - min d_rp cannot fit
    the range W = hi - lo: k_rp = W / max(w, W) (1 when they fit). Returns (r = k_rp d_rp, k_rp)."""
    d_rp = np.asarray(d_rp, dtype=float)
    W = rot.thrust_max - rot.thrust_min
    k = W / max(float(np.max(d_rp) - np.min(d_rp)), W)
    return k * d_rp, k


def yaw_sets(d_y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(P, N): the rotors with d_y_j > 0 and d_y_j < 0 (boolean masks). With no yaw (M3 = 0) those of
    M3 = +0, the spin's; any choice would do, the yaw kept being min(0, ..) = 0."""
    d_y = np.asarray(d_y, dtype=float)
    if not d_y.any():
        d_y = ROTOR_SPIN
    return d_y > 0, d_y < 0


def collective_window(f: float, r: np.ndarray, rot: Rotors) -> tuple[float, float]:
    """Stage 2: the collective roll/pitch leave, m* = clamp(c, lo - min r, hi - max r) with c = f/4 (the
    nearest to c at which r fits; the bounds are ordered by stage 1), and its error e = |m* - c|: yaw may
    not take the final collective further than e from c. Returns (m*, e)."""
    c = float(f) / 4.0
    m_star = float(clamp(c, rot.thrust_min - float(np.min(r)), rot.thrust_max - float(np.max(r))))
    return m_star, abs(m_star - c)


def yaw_terms(r: np.ndarray, d_y: np.ndarray, rot: Rotors, c: float, e: float) -> tuple[float, float, float]:
    """The three bounds of stage 3 on the yaw force per rotor y' (beside y itself), each >= 0 by stages 1-2:

    * the spread, (W - (max_{j in P} r_j - min_{j in N} r_j)) / 2: adding y' raises P and lowers N, so the
      one pair that widens is P's largest against N's smallest (every other pair stays within r's <= W);
    * N rotors above lo at the lowest collective allowed: min_{j in N} (r_j + (c + e) - lo);
    * P rotors below hi at the highest allowed: min_{j in P} (hi - (c - e) - r_j).
    Together: some collective in [c - e, c + e] fits r + sign(d_y) y' exactly when y' is at most all three."""
    P, N = yaw_sets(d_y)
    r = np.asarray(r, dtype=float)
    lo, hi = rot.thrust_min, rot.thrust_max
    spread = (hi - lo - (float(np.max(r[P])) - float(np.min(r[N])))) / 2.0
    return spread, float(np.min(r[N])) + (c + e) - lo, hi - (c - e) - float(np.max(r[P]))


def yaw_room(r: np.ndarray, d_y: np.ndarray, rot: Rotors, c: float, e: float) -> float:
    """The largest yaw force per rotor that fits beside r with a collective in [c - e, c + e]: the least
    of :func:`yaw_terms`."""
    return min(yaw_terms(r, d_y, rot, c, e))


def fit_yaw(r: np.ndarray, d_y: np.ndarray, rot: Rotors, c: float, e: float) -> tuple[np.ndarray, float, float]:
    """Stage 3: yaw, scaled to what is left: y = |d_y_j| (the same for the four rotors),
    y_kept = min(y, :func:`yaw_room`) (the room is >= 0 by stages 1-2; the max(., 0) guards rounding only),
    v = r + sign(d_y) y_kept (no division: continuous where M3 -> 0). Returns (v, y, y_kept)."""
    d_y = np.asarray(d_y, dtype=float)
    y = float(np.max(np.abs(d_y)))
    kept = min(y, max(yaw_room(r, d_y, rot, c, e), 0.0))
    return np.asarray(r, dtype=float) + np.sign(d_y) * kept, y, kept


def fit_collective(f: float, v: np.ndarray, rot: Rotors) -> float:
    """Stage 4: the collective, m = clamp(f/4, lo - min v, hi - max v), the nearest to f/4 at which v fits
    (within e of f/4 by stage 3; the bounds are ordered, up to rounding, by stage 3)."""
    return float(clamp(float(f) / 4.0, rot.thrust_min - float(np.min(v)), rot.thrust_max - float(np.max(v))))


class Allocation(NamedTuple):
    """One quadrotor's allocation (:func:`allocate`)."""
    command: np.ndarray   # (4,) what the motors are asked for, in [lo, hi]
    demand: np.ndarray    # (4,) d = B^-1 [f; M]
    shortfall: float      # max_j |command_j - d_j|, N
    k_rp: float           # roll/pitch scale (1: whole), stage 1
    r: np.ndarray         # (4,) k_rp d_rp
    m_star: float         # N: the collective nearest f/4 at which r fits, stage 2
    e: float              # N: |m_star - f/4|, how far the final collective may be from f/4
    y: float              # |d_y_j|, N: the yaw demanded per rotor
    room: float           # N: yaw_room(r, c, e), the largest yaw per rotor that fits beside r (stage 3)
    y_kept: float         # min(y, room), stage 3
    k_y: float            # y_kept / y (1 with no yaw)
    v: np.ndarray         # (4,) r + sign(d_y) y_kept, the differential part
    collective: float     # m, stage 4
    margin: float         # N: the smallest gap between the two sides of any min, max or clamp (forces)
    gain_margin: float    # |W / w - 1| (k_rp written as min(1, W / w)), dimensionless


def _gaps(*pairs) -> float:
    return min((abs(float(a) - float(b)) for a, b in pairs), default=np.inf)


def _pairs(v) -> list:
    v = np.ravel(v)
    return [(v[i], v[j]) for i in range(len(v)) for j in range(i)]


def _clamp_gaps(x: float, lo: float, hi: float) -> list:
    return [(x, lo), (max(x, lo), hi), (lo, hi)]


def allocate(f: float, M: np.ndarray, rot: Rotors) -> Allocation:
    """The exact (hard) rule of the specification (v3) for one quadrotor's (f, M): the demand split into
    collective, roll/pitch and yaw, then :func:`fit_roll_pitch`, :func:`collective_window`,
    :func:`fit_yaw`, :func:`fit_collective` and the guard clamp command = clamp(m + v, lo, hi). A demand
    that fits passes untouched: its spread of roll/pitch is at most that of d (so k_rp = 1), the
    collective f/4 fits d's differential part whole (so y_kept = y) and f/4 lies between the final
    collective's bounds. Yaw never costs collective beyond what roll/pitch cost: |m - f/4| <= e.

    The margins say how far the point is from the rule's switches (where a smoothed rule differs most
    from it), for every min, max and clamp the gap between its two arguments (a min or max over a set:
    every pair of it): stage 1 the spread w against W and the max and min over d_rp; stage 2 the max
    and min over r and m*'s clamp (f/4 against its bounds L*, U*, and L* against U*); stage 3 the max
    over P and the min over N of r, every pair of the four arguments of y_kept's min (y and
    :func:`yaw_terms`), y against 0 (the sets' switch) and y_kept against 0 (a guard); stage 4 the max
    and min over v, the collective's clamp (f/4 against its bounds L, U, and L against U); the guard
    clamp (m + v_j against lo and hi). The kink of e = |m* - f/4| (at e = 0) is not a gap of its own: e
    reaches the command only through the N and P terms of y_kept's min, and where one of those is the
    least, stage 4's clamp has f/4 exactly e from its bound (L = f/4 + e, or U = f/4 - e), so e = 0
    there is that clamp's switch already. Every saturated command has a rotor on the guard clamp's
    switch (m is clamped to put one at lo or hi), so far from every switch means unsaturated."""
    d_T, d_rp, d_y = demand_parts(f, M, rot)
    d = d_T + d_rp + d_y
    lo, hi = rot.thrust_min, rot.thrust_max
    c = float(f) / 4.0
    r, k_rp = fit_roll_pitch(d_rp, rot)
    m_star, e = collective_window(f, r, rot)
    v, y, kept = fit_yaw(r, d_y, rot, c, e)
    m = fit_collective(f, v, rot)
    pre = m + v
    command = clamp(pre, lo, hi)
    P, N = yaw_sets(d_y)
    terms = yaw_terms(r, d_y, rot, c, e)
    room = yaw_room(r, d_y, rot, c, e)
    w = float(np.max(d_rp) - np.min(d_rp))
    Ls, Us = lo - float(np.min(r)), hi - float(np.max(r))
    L, U = lo - float(np.min(v)), hi - float(np.max(v))
    margin = _gaps((w, hi - lo), *_pairs(d_rp),
                   *_pairs(r), *_clamp_gaps(c, Ls, Us),
                   *_pairs(r[P]), *_pairs(r[N]), *_pairs([y, *terms]), (y, 0.0), (kept, 0.0),
                   *_pairs(v), *_clamp_gaps(c, L, U),
                   *((pre[j], lo) for j in range(N_ROTORS)), *((max(pre[j], lo), hi) for j in range(N_ROTORS)))
    gain_margin = _gaps(((hi - lo) / w if w > 0 else np.inf, 1.0))
    return Allocation(command=command, demand=d, shortfall=float(np.max(np.abs(command - d))), k_rp=k_rp, r=r,
                      m_star=m_star, e=e, y=y, room=room, y_kept=kept, k_y=kept / y if y > 0 else 1.0, v=v,
                      collective=m, margin=margin, gain_margin=gain_margin)


def rotor_allocation(u: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The team's (command (4N), demand (4N), shortfall (N)) for the controller's u = [f_0, M_0, f_1, ...]:
    :func:`allocate` per quadrotor, rotor j of quadrotor i at 4 i + j."""
    f, M = unpack_u(u)
    rots = rotor_params(p)
    assert len(rots) == len(f), "u and p are for different N"
    al = [allocate(f[i], M[i], rots[i]) for i in range(len(f))]
    return (np.concatenate([a.command for a in al]), np.concatenate([a.demand for a in al]),
            np.array([a.shortfall for a in al]))


def motor_drive(command: np.ndarray, thrust: np.ndarray, lead: float, lo: float, hi: float) -> np.ndarray:
    """What each motor is driven at: its command, or with the controller's lead k_lead > 0 the command plus
    k_lead times its excess over the rotor's thrust, clipped to the rotor's range [lo, hi]."""
    command, thrust = np.asarray(command, dtype=float), np.asarray(thrust, dtype=float)
    return np.clip(command + lead * (command - thrust), lo, hi) if lead > 0 else command


def motor_lag_rate(command: np.ndarray, thrust: np.ndarray, tau: float, lead: float = 0.0, lo: float = -np.inf,
                   hi: float = np.inf) -> np.ndarray:
    """d f_j/dt = (drive_j - f_j)/tau with drive = :func:`motor_drive` (the command without a lead); 0 with
    tau = 0 (no lag: the state is not moved)."""
    thrust = np.asarray(thrust, dtype=float)
    return (motor_drive(command, thrust, lead, lo, hi) - thrust) / tau if tau > 0 else np.zeros_like(thrust)


def applied_thrust(command: np.ndarray, thrust: np.ndarray, tau: float) -> np.ndarray:
    """The thrusts the plant feels: the actual ones (the state) with a lag, the commands without (tau = 0)."""
    return np.array(thrust if tau > 0 else command, dtype=float)


def team_wrench(thrusts: np.ndarray, p: np.ndarray) -> np.ndarray:
    """u (4N) = [f_0, M_0, f_1, ...] of the 4N rotor thrusts (quadrotor i's at 4 i .. 4 i + 3)."""
    rots = rotor_params(p)
    thrusts = np.asarray(thrusts, dtype=float).reshape(len(rots), N_ROTORS)
    fm = [rotor_wrench(thrusts[i], rots[i]) for i in range(len(rots))]
    return pack_u(np.array([w[0] for w in fm]), np.array([w[1] for w in fm]))


def split_rotor_state(x_r: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(base, rotor_thrust (4N)) of rotor_state(base, n): base is x (22 + 18 N) or x_slack (22 + 20 N)."""
    x_r = np.asarray(x_r, dtype=float)
    n = n_quads_from_p(p)
    nb = x_r.size - N_ROTORS * n
    if nb not in (state_size(n), slack_state_size(n)):
        raise ValueError(f"a rotor state of {x_r.size} entries is neither x nor x_slack and 4 N for N = {n}")
    return x_r[:nb].copy(), x_r[nb:].copy()


def _rotor_stage(base_x: np.ndarray, thrust: np.ndarray, p: np.ndarray, k: np.ndarray, u) -> dict:
    """The chain between the controller and the plant, shared by the rigid and the slack closed loops."""
    if u is None:  # the reference controller (no feedforward) on the rigid part of the state
        u = controller(base_x, p, k)["u"]
    u = np.asarray(u, dtype=float)
    command, demand, shortfall = rotor_allocation(u, p)
    rots = rotor_params(p)
    taus = [r.time_constant for r in rots]
    lead = unpack_k(k)["k_lead"]
    s = [slice(N_ROTORS * i, N_ROTORS * i + N_ROTORS) for i in range(len(taus))]
    applied = np.concatenate([applied_thrust(command[s[i]], thrust[s[i]], taus[i]) for i in range(len(taus))])
    rates = np.concatenate([motor_lag_rate(command[s[i]], thrust[s[i]], taus[i], lead, rots[i].thrust_min,
                                           rots[i].thrust_max) for i in range(len(taus))])
    return dict(u=u, rotor_command=command, demand=demand, shortfall=shortfall, rotor_thrust=applied,
                u_applied=team_wrench(applied, p), rotor_rate=rates)


def closed_loop_rotors(x_r: np.ndarray, p: np.ndarray, k: np.ndarray, u=None) -> dict:
    """The rotor closed loop on x_r = rotor_state(x, n) = [x (22 + 18 N); rotor_thrust (4N)], p with rotors.

    u is the controller's command (default: :func:`controller`'s, without feedforward, at x); it is
    mixed, desaturated and clipped (:func:`rotor_allocation`), the rotors lag toward the commands
    (:func:`motor_lag_rate`) and :func:`full_dynamics` is driven by the wrench of the applied thrusts.
    Keys: xdot (x's rate, then the rotor thrusts'), u, rotor_command, demand, shortfall, rotor_thrust
    (applied), u_applied, rotor_rate, cable_tension (with the applied wrench).
    """
    x, thrust = split_rotor_state(x_r, p)
    assert x.size == state_size(n_quads_from_p(p)), "closed_loop_rotors is on rotor_state(x)"
    out = _rotor_stage(x, thrust, p, k, u)
    out["xdot"] = np.concatenate([full_dynamics(x, out["u_applied"], p), out["rotor_rate"]])
    out["cable_tension"] = cable_tension(x, out["u_applied"], p)
    return out


def closed_loop_slack_rotors(x_r: np.ndarray, p: np.ndarray, k: np.ndarray, taut, u=None) -> dict:
    """As :func:`closed_loop_rotors` on rotor_state(x_slack) in the mode ``taut``: the plant is
    :func:`slack_dynamics`; the default u is the controller's at the rigid part x of x_slack.
    Keys as closed_loop_rotors', with tension (the slack model's) instead of cable_tension."""
    xs, thrust = split_rotor_state(x_r, p)
    n = n_quads_from_p(p)
    assert xs.size == slack_state_size(n), "closed_loop_slack_rotors is on rotor_state(x_slack)"
    out = _rotor_stage(xs[:state_size(n)], thrust, p, k, u)
    xdot, tension = slack_dynamics(xs, out["u_applied"], p, taut)
    out["xdot"] = np.concatenate([xdot, out["rotor_rate"]])
    out["tension"] = tension
    return out
