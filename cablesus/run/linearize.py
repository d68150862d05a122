"""Linearization at the hover equilibrium of a scenario.

The equilibrium is built like this:
- the plate is level at z_d, at rest, with the ball at its centre;
- each cable lies along its equilibrium tension mu_i, which the controller
  computes from the ball-plate state alone;
- each quadrotor's thrust axis lies along its equilibrium thrust (R_i = R_id).

A and B are the exact AD Jacobians (`full_dynamics_jac`, `closed_loop_jac`)
in the embedding coordinates of x (``layout.x.size`` of them: 76 for the
paper's N = 3).  The embedding carries directions off the constraint
manifold, and those directions show up as spurious zero eigenvalues: the
symmetric parts of the R's, and the radial parts of q_i and w_i.  The
closed-loop eigenvalues are therefore those of T^T A T, where T is an
orthonormal basis (``tangent_basis``: x's size by the manifold's dimension,
76 x 46 for N = 3) of the manifold's tangent space at the
equilibrium.  The perturbations it spans are these:
- R <- R exp(theta^) for each rotation;
- q_i and w_i within the plane normal to q_i;
- free perturbations of every vector state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cablesus.layout import DIRECTION, ROTATION, for_state
from cablesus.model import loader
from cablesus.scenario.config import Loaded
from cablesus.scenario.initial import commanded_attitudes
from cablesus.scenario.values import ScenarioError


@dataclass
class Linearization:
    x: np.ndarray
    u: np.ndarray
    residual: float          # |closed_loop(x)|: how exactly x is an equilibrium
    A: np.ndarray            # open loop d xdot / d x
    B: np.ndarray            # open loop d xdot / d u
    A_cl: np.ndarray         # closed loop d xdot / d x
    T: np.ndarray            # tangent basis
    eig: np.ndarray          # eigenvalues of T^T A_cl T, sorted by real part


def hover_state(sc: Loaded) -> np.ndarray:
    X = sc.layouts.x
    vals = {f.name: np.eye(3) if f.kind == ROTATION else np.zeros(f.shape) for f in X}
    vals["o_p"] = np.array([0.0, 0.0, sc.z_d])
    for f in X.of_kind(DIRECTION):
        vals[f.name] = np.array([0.0, 0.0, 1.0])
    x = X.pack(vals)
    mu = np.asarray(loader.load("controller", family=sc.family)(x, sc.p, sc.k)[2]).reshape(sc.n, 3)
    for i in sc.layouts.quadrotors():
        vals[f"q_{i}"] = mu[i] / np.linalg.norm(mu[i])
    return commanded_attitudes(X.pack(vals), sc.p, sc.k, family=sc.family)


def _normal_basis(q: np.ndarray) -> np.ndarray:
    """Two orthonormal vectors spanning the plane normal to q."""
    a = np.eye(3)[int(np.argmin(np.abs(q)))]
    b1 = np.cross(q, a)
    b1 /= np.linalg.norm(b1)
    return np.column_stack([b1, np.cross(q, b1)])


def tangent_basis(x: np.ndarray) -> np.ndarray:
    """Orthonormal basis of the tangent space at x, from the layout's kinds (rates of directions: normal to q)."""
    X = for_state(len(x)).x
    xs = X.unpack(x)
    rate_of = {f.rate: f.name for f in X.of_kind(DIRECTION)}
    cols: list[np.ndarray] = []

    def put(name: str, vectors: np.ndarray) -> None:
        s = X.slice(name)
        for v in vectors.T:
            col = np.zeros(X.size)
            col[s] = v
            cols.append(col)

    hats = [np.array([[0, 0, 0], [0, 0, -1], [0, 1, 0]]), np.array([[0, 0, 1], [0, 0, 0], [-1, 0, 0]]),
            np.array([[0, -1, 0], [1, 0, 0], [0, 0, 0]])]
    for f in X:
        n = f.name
        if f.kind == ROTATION:
            R = xs[n]
            put(n, np.column_stack([(R @ H).reshape(-1) / np.sqrt(2) for H in hats]))
        elif f.kind == DIRECTION:
            put(n, _normal_basis(xs[n]))
        elif n in rate_of:  # w . q = 0: the rate of a direction lives in q's normal plane too
            put(n, _normal_basis(xs[rate_of[n]]))
        else:
            put(n, np.eye(f.size))
    return np.column_stack(cols)


def linearize(sc: Loaded) -> Linearization:
    """The hover equilibrium's A, B and closed-loop eigenvalues (module doc), of the ideal actuators only: the
    rotor closed loops have no generated Jacobian, so a scenario with [quadrotor.rotors] is refused."""
    if sc.rotors:
        raise ScenarioError("quadrotor[*].rotors", "linearize takes the ideal actuators only (the rotor closed "
                                                   "loops have no Jacobian yet): remove the [quadrotor.rotors] "
                                                   "tables to linearize without them")
    x = hover_state(sc)
    fam = sc.family
    u = np.asarray(loader.load("controller", family=fam)(x, sc.p, sc.k)[0]).ravel()
    residual = float(np.abs(np.asarray(loader.load("closed_loop", family=fam)(x, sc.p, sc.k))).max())
    A, B = (np.asarray(m) for m in loader.load("full_dynamics_jac", family=fam)(x, u, sc.p))
    A_cl = np.asarray(loader.load("closed_loop_jac", family=fam)(x, sc.p, sc.k))
    T = tangent_basis(x)
    eig = np.linalg.eigvals(T.T @ A_cl @ T)
    return Linearization(x, u, residual, A, B, A_cl, T, eig[np.lexsort((eig.imag, eig.real))])


MARGINAL = 1e-9
"""An eigenvalue with |lambda| <= MARGINAL max|lambda| is marginal (the free x-y position and velocity); the
report prints it as 1e-9."""


def report(lin: Linearization, sc: Loaded, name: str) -> list[str]:
    """What ``cablesus linearize`` prints: the equilibrium, the sizes, every closed-loop eigenvalue, the verdict."""
    scale = np.abs(lin.eig).max()
    marginal = np.abs(lin.eig) <= MARGINAL * scale
    lines = [f"hover equilibrium of {name}: plate level at z_d = {sc.z_d:g} m, "
             f"ball centred, cables along the equilibrium tensions (|closed_loop(x)| = {lin.residual:.1e})",
             f"open loop: A {lin.A.shape[0]}x{lin.A.shape[1]}, B {lin.B.shape[0]}x{lin.B.shape[1]} "
             f"(embedding coordinates); closed loop on the {lin.T.shape[1]}-dimensional tangent space:"]
    lines += [f"  {lam.real:+.6g}" + (f" {lam.imag:+.6g}j" if abs(lam.imag) > 1e-12 * scale else "")
              for lam in lin.eig]
    lines.append(f"{int(marginal.sum())} marginal eigenvalues (|lambda| <= 1e-9 max|lambda|): the plate's "
                 f"x-y position and velocity, which the controller leaves free; all others have Re < 0"
                 if (lin.eig[~marginal].real < 0).all() else
                 "WARNING: an eigenvalue off the marginal set has Re >= 0")
    return lines


def npz_bytes(lin: Linearization, sc: Loaded) -> bytes:
    """The ``.npz`` of ``cablesus linearize --out``: x, u, A, B, A_cl, T, eig and the scenario as TOML."""
    import io

    buf = io.BytesIO()
    np.savez(buf, x=lin.x, u=lin.u, A=lin.A, B=lin.B, A_cl=lin.A_cl, T=lin.T, eig=lin.eig,
             scenario=np.array(sc.toml()))
    return buf.getvalue()
