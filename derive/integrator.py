"""A fixed-step Lie-group integrator for the closed loop, generated and compiled.

``step(x, p, k, h)`` is one step of RKMK4, the Runge--Kutta--Munthe-Kaas
method of order 4, on R^n x SO(3)^4 x (S^2)^3:

* the rotations move by R <- R exp(hat(theta)), where theta is the body-side
  increment, with dexp^{-1}_{-theta}(W) = W + theta x W / 2 + theta x (theta x W) / 12;
* the cable directions move by q <- exp(hat(phi)) q, where phi is the spatial
  increment, with dexp^{-1}_{phi}(w) = w - phi x w / 2 + phi x (phi x w) / 12;
* every other entry is ordinary RK4.

Truncating dexp^{-1} after the double commutator keeps order 4.  exp is
Rodrigues' formula, so R stays on SO(3) and q on S^2 up to rounding.  The
cable velocity w_i is a vector state: after the step it is projected onto the
tangent plane of the new q_i, which changes it by O(h^5), so the order is kept.

``rollout(x, p, k, h)`` chains ``CHUNK`` steps with ``mapaccum`` and returns
every step's state (76 x CHUNK): the runtime calls it once per chunk, so no
Python runs per step.
"""

from __future__ import annotations

import casadi as ca

from cablesus.layout import N_QUAD, K, P, X

CHUNK = 50
ROTATIONS = ["R_p"] + [f"R_{i}" for i in range(N_QUAD)]
BODY_RATE = {"R_p": "W_p", **{f"R_{i}": f"W_{i}" for i in range(N_QUAD)}}
DIRECTIONS = [f"q_{i}" for i in range(N_QUAD)]
SPATIAL_RATE = {f"q_{i}": f"w_{i}" for i in range(N_QUAD)}


def _hat(v):
    return ca.vertcat(ca.horzcat(0, -v[2], v[1]), ca.horzcat(v[2], 0, -v[0]), ca.horzcat(-v[1], v[0], 0))


def expm_so3(theta: ca.MX) -> ca.MX:
    """Rodrigues: exp(hat(theta)), with the small-angle series where 1/|theta| would be unsafe."""
    t2 = ca.dot(theta, theta)
    t = ca.sqrt(t2)
    small = t2 < 1e-8
    a = ca.if_else(small, 1 - t2 / 6 + t2 * t2 / 120, ca.sin(t) / ca.if_else(small, 1, t))
    b = ca.if_else(small, 0.5 - t2 / 24 + t2 * t2 / 720, (1 - ca.cos(t)) / ca.if_else(small, 1, t2))
    S = _hat(theta)
    return ca.MX.eye(3) + a * S + b * ca.mtimes(S, S)


def _mat(v):
    return ca.reshape(v, 3, 3).T


def _flat(M):
    return ca.reshape(M.T, 9, 1)


def step_function(vector_field: ca.Function, name: str = "step", mismatch: bool = False) -> ca.Function:
    """One RKMK4 step of ``vector_field(x, p, k) -> xdot`` (or ``(x, p_plant, p, k)`` with ``mismatch``)."""
    x, p, k, h = ca.MX.sym("x", X.size), ca.MX.sym("p", P.size), ca.MX.sym("k", K.size), ca.MX.sym("h")
    p_plant = ca.MX.sym("p_plant", P.size)
    base = {f.name: x[X.slice(f.name)] for f in X}
    group = ROTATIONS + DIRECTIONS

    def point(incr: dict[str, ca.MX]) -> ca.MX:
        """The state reached from x by the increments (algebra for group entries)."""
        parts = {}
        for f in X:
            n = f.name
            if n in ROTATIONS:
                parts[n] = _flat(ca.mtimes(_mat(base[n]), expm_so3(incr[n])))
            elif n in DIRECTIONS:
                parts[n] = ca.mtimes(expm_so3(incr[n]), base[n])
            else:
                parts[n] = base[n] + incr[n]
        return ca.vertcat(*[parts[f.name] for f in X])

    def slope(incr: dict[str, ca.MX]) -> dict[str, ca.MX]:
        """d/dt of every increment at the state ``point(incr)``."""
        xdot = vector_field(point(incr), p_plant, p, k) if mismatch else vector_field(point(incr), p, k)
        xs = {f.name: xdot[X.slice(f.name)] for f in X}
        y = point(incr)
        ys = {f.name: y[X.slice(f.name)] for f in X}
        out = {}
        for f in X:
            n = f.name
            if n in ROTATIONS:
                W, th = ys[BODY_RATE[n]], incr[n]
                out[n] = W + ca.cross(th, W) / 2 + ca.cross(th, ca.cross(th, W)) / 12
            elif n in DIRECTIONS:
                w, ph = ys[SPATIAL_RATE[n]], incr[n]
                out[n] = w - ca.cross(ph, w) / 2 + ca.cross(ph, ca.cross(ph, w)) / 12
            else:
                out[n] = xs[n]
        return out

    zero = {f.name: ca.MX.zeros(3 if f.name in group else f.size) for f in X}
    k1 = slope(zero)
    k2 = slope({n: h / 2 * k1[n] for n in k1})
    k3 = slope({n: h / 2 * k2[n] for n in k2})
    k4 = slope({n: h * k3[n] for n in k3})
    total = {n: h / 6 * (k1[n] + 2 * k2[n] + 2 * k3[n] + k4[n]) for n in k1}
    y = point(total)
    ys = {f.name: y[X.slice(f.name)] for f in X}
    for qn, wn in SPATIAL_RATE.items():
        q = ys[qn] / ca.norm_2(ys[qn])  # Rodrigues keeps |q| = 1; this stops rounding drift
        ys[qn] = q
        ys[wn] = ys[wn] - ca.dot(ys[wn], q) * q
    x_next = ca.vertcat(*[ys[f.name] for f in X])
    if mismatch:
        return ca.Function(name, [x, p_plant, p, k, h], [x_next], ["x", "p_plant", "p_nominal", "k", "h"],
                           ["x_next"])
    return ca.Function(name, [x, p, k, h], [x_next], ["x", "p", "k", "h"], ["x_next"])


def integrator_functions(closed_loop: ca.Function, closed_loop_mismatch: ca.Function) -> dict[str, ca.Function]:
    step = step_function(closed_loop)
    x, p, k, h = ca.MX.sym("x", X.size), ca.MX.sym("p", P.size), ca.MX.sym("k", K.size), ca.MX.sym("h")
    acc = step.mapaccum("step_acc", CHUNK, [0], [0])
    rollout = ca.Function("rollout", [x, p, k, h], [acc(x, p, k, h)], ["x", "p", "k", "h"], ["X"])
    step_m = step_function(closed_loop_mismatch, "step_mismatch", mismatch=True)
    p_plant = ca.MX.sym("p_plant", P.size)
    acc_m = step_m.mapaccum("step_mismatch_acc", CHUNK, [0], [0])
    rollout_m = ca.Function("rollout_mismatch", [x, p_plant, p, k, h], [acc_m(x, p_plant, p, k, h)],
                            ["x", "p_plant", "p_nominal", "k", "h"], ["X"])
    return {"step": step, "rollout": rollout, "step_mismatch": step_m, "rollout_mismatch": rollout_m}
