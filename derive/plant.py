"""CasADi functions of the plant: full_dynamics, cable_tension, energy, ball_plate_blocks.

The accelerations are solved with the structure that ``derive.structure``
checked, never with one big symbolic inverse:

1. cable i's equation gives ``dot w_i = -(A_i z + c_i) / (m_i l_i^2)``, affine
   in the plate/ball accelerations ``z = [ddot r_b; ddot o_p; dot W_p]``;
2. substituted into the plate and ball equations this leaves the 8x8 system
   ``(H - sum_i G_i A_i / kappa_i) z = -(r0 - sum_i G_i c_i / kappa_i)``,
   whose matrix is the ball-plate metric plus each quadrotor's mass seen
   along its cable -- symmetric positive definite -- solved by L D L^T;
3. each quadrotor's attitude equation is solved on its own (3x3, L D L^T).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import sympy as sp
from scipy.spatial.transform import Rotation

from cablesus.layout import N_QUAD, layouts
from cablesus.layout.so3 import fields, mat, state_rates
from derive import loads
from derive.model import UP
from derive.structure import StructureError, full_structure, plate_frame_blocks
from derive.structure import ball_plate_blocks as bp_blocks
from derive.to_casadi import SympyToSX, ldl_solve


def _inputs(*layouts):
    syms = [ca.SX.sym(l.name, l.size) for l in layouts]
    return syms


def _bind(conv: SympyToSX, flat: sp.Matrix, sx: ca.SX) -> None:
    conv.bind({s: sx[j] for j, s in enumerate(flat)})


class Plant:
    """Builds every plant function once, sharing the solved accelerations."""

    def __init__(self, n: int = N_QUAD) -> None:
        st = full_structure(n)
        s = st.system
        self.lay = lay = layouts(n)
        self.x, self.u, self.p = _inputs(lay.x, lay.u, lay.p)
        conv = SympyToSX({})
        _bind(conv, s.x.flat, self.x)
        _bind(conv, s.u.flat, self.u)
        _bind(conv, s.p.flat, self.p)
        self.conv, self.sym, self.structure = conv, s, st

        H, r0 = conv.matrix(st.H.applyfunc(sp.expand)), conv.matrix(st.r0)
        lhs, rhs = H, -r0
        dw_affine = []
        for i in lay.quadrotors():
            G, A, c = conv.matrix(st.G[i]), conv.matrix(st.A[i]), conv.matrix(st.c[i])
            kinv = 1 / conv(st.kappa[i])
            lhs = lhs - kinv * ca.mtimes(G, A)
            rhs = rhs + kinv * ca.mtimes(G, c)
            dw_affine.append((A, c, kinv))
        z = ldl_solve(lhs, rhs)
        self.z = z
        self.dw = [-(kinv * (ca.mtimes(A, z) + c)) for A, c, kinv in dw_affine]
        self.dW = [ldl_solve(conv.matrix(st.Jq[i]), -conv.matrix(st.d[i])) for i in lay.quadrotors()]

        acc = s.acc
        conv.bind({sym: z[j] for j, sym in enumerate(acc.ball_plate)})
        for i in lay.quadrotors():
            conv.bind({sym: self.dw[i][j] for j, sym in enumerate(acc.dw[i])})
            conv.bind({sym: self.dW[i][j] for j, sym in enumerate(acc.dW[i])})

    def xdot(self) -> ca.SX:
        z, lay = self.z, self.lay
        acc = {"v_p": z[2:5], "W_p": z[5:8], "v_b": z[0:2]}
        for i in lay.quadrotors():
            acc[f"w_{i}"], acc[f"W_{i}"] = self.dw[i], self.dW[i]
        return state_rates(lay.x, self.x, acc)

    def cable_tension(self) -> ca.SX:
        """Tension from Newton's law on quadrotor i as a point mass, with its declared loads D_i (derive.loads):
        m_i ddot o_i = u_i + D_i - m_i g e3 - T_i q_i, so T_i = q_i . (u_i + D_i - m_i g e3 - m_i ddot o_i)."""
        s, conv = self.sym, self.conv
        out = []
        for i in self.lay.quadrotors():
            o_i = s.kin.quad_position(i)
            accel = s.system.ddt(s.system.on_velocities(s.system.ddt(o_i)))
            q = s.x[f"q_{i}"]
            m, g = s.p.scalar(f"m_{i}"), s.p.scalar("g")
            thrust = s.u.scalar(f"f_{i}") * s.x[f"R_{i}"] * sp.Matrix([0, 0, 1])
            force = thrust - m * g * sp.Matrix([0, 0, 1]) - m * accel
            for load in s.kin.load_forces("quadrotor", i):
                force += s.system.on_velocities(load)
            out.append(conv(q.dot(force)))
        return ca.vertcat(*out)

    def energy(self) -> tuple[ca.SX, ca.SX]:
        s = self.sym
        return self.conv(s.system.on_velocities(sp.Matrix([s.T]))[0]), self.conv(s.U)


def quadrotor_loads(n: int = N_QUAD) -> ca.Function | None:
    """(x, p) -> the summed declared loads on each quadrotor (3 x N, column i for quadrotor i), or None
    when no load acts on a quadrotor: what the controller's thrusts cancel (derive.controller)."""
    s = full_structure(n).system
    if not loads.on("quadrotor"):
        return None
    x, p = _inputs(layouts(n).x, layouts(n).p)
    conv = SympyToSX({})
    _bind(conv, s.x.flat, x)
    _bind(conv, s.p.flat, p)
    cols = [conv.matrix(s.system.on_velocities(sp.Matrix.hstack(*s.kin.load_forces("quadrotor", i))
                                               * sp.ones(len(loads.on("quadrotor")), 1)))
            for i in range(n)]
    return ca.Function("quadrotor_loads", [x, p], [ca.horzcat(*cols)], ["x", "p"], ["D"])


def ball_plate_function(n: int = N_QUAD) -> tuple[list[ca.SX], list[ca.SX]]:
    b = bp_blocks(n)
    x_bp, p = _inputs(layouts(n).x_bp, layouts(n).p)
    conv = SympyToSX({})
    _bind(conv, b.system.x.flat, x_bp)
    _bind(conv, b.system.p.flat, p)
    # expanded, these small polynomials share more terms (fewer instructions, measured)
    outs = [conv.matrix(m.applyfunc(sp.expand)) for m in (b.M11, b.M12, b.M22, b.N1, b.N2)]
    return [x_bp, p], outs


def ball_plate_blocks(n: int = N_QUAD) -> ca.Function:
    """``ball_plate_blocks(x_bp, p) -> (M11, M12, M22, N1, N2)``, derived alone (no full plant)."""
    ins, outs = ball_plate_function(n)
    return ca.Function("ball_plate_blocks", ins, ca.cse(outs), ["x_bp", "p"], ["M11", "M12", "M22", "N1", "N2"])


def plate_frame_function(n: int = N_QUAD) -> ca.Function:
    """``plate_frame_blocks(x_bp, p) -> (M11, M12, M22, N1, N2)``: the blocks of (19)-(20) with the plate's
    acceleration and force in its own frame (``derive.structure.plate_frame_blocks``): the derived blocks at
    R_p = I, on R_p^T v_p, R_p^T e3 and R_p^T wind.  Checked against ``ball_plate_blocks`` at random states
    (M12 T, T^T M22 T, T^T N2 with T = diag(R_p, I)) before it is returned: a model whose blocks are not
    invariant under a rotation of the world (a load fixed in the inertial frame) fails the derivation."""
    b = plate_frame_blocks(n)
    lay = layouts(n)
    x_bp, p = _inputs(lay.x_bp, lay.p)
    xs, ps = fields(lay.x_bp, x_bp), fields(lay.p, p)
    R = mat(xs["R_p"])
    body = {"o_p": ca.mtimes(R.T, xs["o_p"]), "v_p": ca.mtimes(R.T, xs["v_p"])}
    conv = SympyToSX({})
    for f in lay.x_bp:
        if f.name != "R_p":  # R_p = I in these blocks: an R_p symbol left would fail to convert
            _bind(conv, b.system.x[f.name].reshape(f.size, 1), body.get(f.name, xs[f.name]))
    _bind(conv, b.system.p.flat, p)
    _bind(conv, b.system.p["wind"], ca.mtimes(R.T, ps["wind"]))
    _bind(conv, UP, R[2, :].T)  # R_p^T e3
    outs = [conv.matrix(m.applyfunc(sp.expand)) for m in (b.M11, b.M12, b.M22, b.N1, b.N2)]
    fn = ca.Function("plate_frame_blocks", [x_bp, p], ca.cse(outs), ["x_bp", "p"], ["M11", "M12", "M22", "N1", "N2"])
    check_plate_frame(fn, ball_plate_blocks(n), lay)
    return fn


def check_plate_frame(fn: ca.Function, inertial: ca.Function, lay) -> None:
    """Raises StructureError unless ``fn`` gives, at three random states on SO(3), the blocks of ``inertial``
    (``ball_plate_blocks``) turned into the plate's frame, to 1e-12."""
    rng = np.random.default_rng(2)
    for _ in range(3):
        x_bp, p = rng.normal(size=lay.x_bp.size), rng.uniform(0.1, 1.0, lay.p.size)
        R = Rotation.random(random_state=rng).as_matrix()
        x_bp[lay.x_bp.slice("R_p")] = R.reshape(-1)
        T = np.block([[R, np.zeros((3, 3))], [np.zeros((3, 3)), np.eye(3)]])
        M11, M12, M22, N1, N2 = (np.array(v) for v in inertial(x_bp, p))
        want = [M11, M12 @ T, T.T @ M22 @ T, N1, T.T @ N2]
        for name, got, ref in zip(fn.name_out(), fn(x_bp, p), want):
            err = np.max(np.abs(np.array(got) - ref)) / max(1.0, np.max(np.abs(ref)))
            if not err < 1e-12:
                raise StructureError(f"{fn.name()}: {name} is not the rotated {name} (relative error {err:.1e})")


def plant_functions(n: int = N_QUAD) -> dict[str, ca.Function]:
    """Every plant function of the interface for n quadrotors, as SX functions after CSE."""
    pl = Plant(n)
    x, u, p = pl.x, pl.u, pl.p
    T, V = pl.energy()
    fns = {
        "full_dynamics": ca.Function("full_dynamics", [x, u, p], [ca.cse(pl.xdot())],
                                     ["x", "u", "p"], ["xdot"]),
        "cable_tension": ca.Function("cable_tension", [x, u, p], [ca.cse(pl.cable_tension())],
                                     ["x", "u", "p"], ["tension"]),
        "energy": ca.Function("energy", [x, p], ca.cse([T, V]), ["x", "p"], ["T", "U"]),
    }
    fns["ball_plate_blocks"] = ball_plate_blocks(n)
    fns["plate_frame_blocks"] = plate_frame_function(n)
    return fns
