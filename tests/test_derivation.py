"""Independent reference (and two property checks): the derived equations against the printed ones, exactly.

Every check substitutes random *rational* points -- rotations from the Cayley
map, unit vectors from the inverse stereographic projection, w_i = q_i x r --
so the constraints hold exactly and "equal" means identically equal there,
with no tolerance.  A polynomial identity that holds at random rational
points of the manifold holds on it (with probability one); a typo shows up as
a non-zero residual.  Each erratum of docs/errata.md is proved here twice:
the printed form fails, the corrected form passes.
"""

from __future__ import annotations

import random
from functools import cache

import pytest
import sympy as sp

from cablesus.layout import N_QUAD
from derive import paper
from derive.model import ball_plate_system, full_system
from derive.structure import ball_plate_blocks
from derive.symbolic import E3, E_PLANE, hat

SEEDS = [1, 2, 3]


def _rat(rng: random.Random, lo: int = -9, hi: int = 9) -> sp.Rational:
    return sp.Rational(rng.randint(lo, hi), rng.randint(1, 7))


def cayley(rng: random.Random) -> sp.Matrix:
    a = hat(sp.Matrix([_rat(rng) for _ in range(3)]))
    return (sp.eye(3) - a).inv() * (sp.eye(3) + a)


def rational_unit(rng: random.Random) -> sp.Matrix:
    s, t = _rat(rng), _rat(rng)
    d = 1 + s ** 2 + t ** 2
    return sp.Matrix([2 * s / d, 2 * t / d, (1 - s ** 2 - t ** 2) / d])


def rational_spd(rng: random.Random) -> sp.Matrix:
    A = sp.Matrix(3, 3, [_rat(rng) for _ in range(9)])
    return A * A.T / 10 + sp.eye(3) / 50


def point(sysd, seed: int) -> dict[sp.Symbol, sp.Rational]:
    """Exact values for every state, parameter and input symbol of ``sysd``."""
    rng = random.Random(seed)
    x, p = sysd.x, sysd.p
    vals: dict[sp.Symbol, sp.Rational] = {}

    def put(block, value):
        vals.update(zip(block, sp.Matrix(value)))

    for name in ("o_p", "v_p", "W_p", "r_b", "v_b"):
        put(x[name], [_rat(rng) for _ in range(len(x[name]))])
    put(x["R_p"], cayley(rng))
    if "q_0" in x.fields:
        for i in range(N_QUAD):
            q = rational_unit(rng)
            put(x[f"q_{i}"], q)
            put(x[f"w_{i}"], hat(q) * sp.Matrix([_rat(rng) for _ in range(3)]))
            put(x[f"R_{i}"], cayley(rng))
            put(x[f"W_{i}"], [_rat(rng) for _ in range(3)])
    for name in ("m_p", "m_b", "g"):
        put(p[name], [sp.Rational(rng.randint(1, 20), rng.randint(1, 9))])
    put(p["J_p"], rational_spd(rng))
    for i in range(N_QUAD):
        put(p[f"m_{i}"], [sp.Rational(rng.randint(1, 20), rng.randint(1, 9))])
        put(p[f"l_{i}"], [sp.Rational(rng.randint(1, 20), rng.randint(1, 9))])
        put(p[f"J_{i}"], rational_spd(rng))
        put(p[f"x_{i}"], [_rat(rng), _rat(rng), 0])
    for name in p.layout.names:  # the paper's model: still air, no drag (tests/test_drag.py checks the drag)
        if name == "wind" or name.startswith("drag_"):
            put(p[name], [0] * len(p[name]))
    u = sysd.u
    if u is not None:
        for i in range(N_QUAD):
            put(u[f"f_{i}"], [sp.Rational(rng.randint(1, 40), 3)])
            put(u[f"M_{i}"], [_rat(rng) for _ in range(3)])
    for block in sysd.mu or []:
        put(block, [_rat(rng) for _ in range(3)])
    return vals


def at(m: sp.Matrix, vals: dict) -> sp.Matrix:
    return sp.Matrix(m).xreplace(vals)


@cache
def solved(seed: int) -> dict:
    """Exact accelerations of the derived full system at the point ``seed``."""
    s = full_system()
    vals = point(s, seed)
    unknowns = list(s.acc.all())
    rows = [e.xreplace(vals) for eq in s.equations.values() for e in eq]
    # the cable equations fix dot w_i up to its component along q_i, which the
    # invariant w_i . q_i = 0 sets to zero
    rows += [at(s.x[f"q_{i}"], vals).dot(s.acc.dw[i]) for i in range(N_QUAD)]
    A, b = sp.linear_eq_to_matrix(rows, unknowns)
    sol = (A.T * A).LUsolve(A.T * b)
    assert A * sol == b, "derived equations are inconsistent"
    return {**vals, **dict(zip(unknowns, sol))}


def zero(m: sp.Matrix) -> bool:
    return all(e == 0 for e in m)


# -- energies and D-operators ---------------------------------------------------

@pytest.mark.parametrize("seed", SEEDS)
def test_kinetic_energy_is_the_printed_one_on_the_manifold(seed):
    s = full_system()
    v = paper.vars_from(s)
    vals = point(s, seed)
    printed = v.m_p * v.do.dot(v.do) / 2 + (v.W.T * v.J_p * v.W)[0] / 2
    for i in range(N_QUAD):
        vi = v.do + v.R * hat(v.W) * v.x[i] + v.l[i] * hat(v.w[i]) * v.q[i]
        printed += v.m[i] * vi.dot(vi) / 2 + (v.Wi[i].T * v.J[i] * v.Wi[i])[0] / 2
    vb = v.do + v.R * hat(v.W) * E_PLANE * v.r + v.R * E_PLANE * v.dr
    printed += v.m_b * vb.dot(vb) / 2
    derived_T = s.system.on_velocities(sp.Matrix([s.T]))[0]
    assert derived_T.xreplace(vals) == printed.xreplace(vals)
    U_printed = (v.m_p * v.g * E3.dot(v.o)
                 + sum(v.m[i] * v.g * E3.dot(v.o + v.R * v.x[i] + v.l[i] * v.q[i]) for i in range(N_QUAD))
                 + v.m_b * v.g * E3.dot(v.o + v.R * E_PLANE * v.r))
    assert s.U.xreplace(vals) == U_printed.xreplace(vals)


@cache
def _derived_d_operators():
    s = full_system()
    return s.system.d_operators(s.T, s.U)


@pytest.mark.parametrize("seed", SEEDS)
def test_d_operators_match_printed(seed):
    s = full_system()
    vals = point(s, seed)
    d = _derived_d_operators()
    printed = paper.d_operators(paper.vars_from(s))
    pairs = {"D_do": d["o_p"][0], "D_o": d["o_p"][1], "D_dr": d["r_b"][0], "D_r": d["r_b"][1],
             "D_W": d["R_p"][0], "D_R": d["R_p"][1]}
    for i in range(N_QUAD):
        pairs.update({f"D_dq_{i}": d[f"q_{i}"][0], f"D_q_{i}": d[f"q_{i}"][1],
                      f"D_Wi_{i}": d[f"R_{i}"][0], f"D_Ri_{i}": d[f"R_{i}"][1]})
    for key, derived in pairs.items():
        assert at(derived, vals) == at(printed[key], vals), key


def test_erratum_D_Omega_p_mass():
    s = full_system()
    vals = point(s, 1)
    derived = _derived_d_operators()["R_p"][0]
    typo = paper.d_operators(paper.vars_from(s), fix=paper.ALL_ERRATA - {"D_Omega_p_mass"})["D_W"]
    assert at(derived, vals) != at(typo, vals)


# -- the equations of motion ------------------------------------------------------

def _residuals(eqs: dict, sol: dict) -> dict:
    return {k: at(v, sol) for k, v in eqs.items()}


@pytest.mark.parametrize("seed", SEEDS)
def test_euler_lagrange_5_to_9_hold(seed):
    sol = solved(seed)
    for key, res in _residuals(paper.eqs_5_9(paper.vars_from(full_system())), sol).items():
        assert zero(res), f"({key}) fails: {res.T}"


@pytest.mark.parametrize("seed", SEEDS)
def test_reduced_10_to_14_hold(seed):
    sol = solved(seed)
    for key, res in _residuals(paper.eqs_10_14(paper.vars_from(full_system())), sol).items():
        assert zero(res), f"({key}) fails: {res.T}"


def test_erratum_eq10_sum():
    sol = solved(1)
    typo = paper.eqs_10_14(paper.vars_from(full_system()), fix=paper.ALL_ERRATA - {"eq10_sum"})["10"]
    assert not zero(at(typo, sol))


@pytest.mark.parametrize("seed", SEEDS)
def test_tension_15_and_ball_plate_16_to_18(seed):
    """With mu_i from (15), the full system's motion satisfies the decoupled (16)-(18)."""
    s = full_system()
    sol = solved(seed)
    v = paper.vars_from(s)
    mu = [paper.tension_15(v, i) for i in range(N_QUAD)]
    for key, res in paper.eqs_16_18(v, mu).items():
        assert zero(at(res, sol)), f"({key}) fails"
    # and (15) is Newton's law along the cable: mu_i = T_i q_i with the
    # quadrotor's true acceleration d^2/dt^2 (o_p + R_p x_i + l_i q_i)
    for i in range(N_QUAD):
        o_i = s.kin.quad_position(i)
        accel = s.system.ddt(s.system.on_velocities(s.system.ddt(o_i)))
        q = v.q[i]
        force = v.u[i] - v.m[i] * v.g * E3 - v.m[i] * accel
        assert at(q * q.T * force, sol) == at(mu[i], sol)


@pytest.mark.parametrize("seed", SEEDS)
def test_erratum_quad_acceleration(seed):
    s = full_system()
    sol = solved(seed)
    v = paper.vars_from(s)
    for i in range(N_QUAD):
        true = at(s.system.ddt(s.system.on_velocities(s.system.ddt(s.kin.quad_position(i)))), sol)
        printed = at(paper.quad_acceleration(v, i, fix=paper.ALL_ERRATA - {"quad_acceleration"}), sol)
        corrected = at(paper.quad_acceleration(v, i), sol)
        assert corrected == true
        assert printed != true
        q = at(v.q[i], sol)
        assert q.dot(printed) == q.dot(true)  # which is all that (15) uses


# -- the ball-plate blocks -------------------------------------------------------------

@pytest.mark.parametrize("seed", SEEDS)
def test_ball_plate_blocks_match_printed(seed):
    b = ball_plate_blocks()
    vals = point(b.system, seed)
    printed = paper.blocks(paper.vars_from(b.system))
    for name in ("M11", "M12", "M22", "N1", "N2"):
        assert at(getattr(b, name), vals) == at(printed[name], vals), name
    assert at(b.M21, vals) == at(b.M12.T, vals)
    M_bp = sp.Matrix.vstack(sp.Matrix.hstack(b.M11, b.M12), sp.Matrix.hstack(b.M21, b.M22))
    assert at(M_bp, vals) == at(printed["M_bp"], vals)


def test_M_bp_is_the_kinetic_metric_and_positive_definite():
    """Property check, not an independent one: M_bp and the Hessian both come from the derived T (a
    1.01 error in the ball's kinetic energy passes it); test_kinetic_energy_is_the_printed_one_on_the_manifold
    and test_ball_plate_blocks_match_printed check T and M_bp against the paper."""
    s = ball_plate_system()
    b = ball_plate_blocks()
    vel = sp.Matrix.vstack(s.x["v_b"], s.x["v_p"], s.x["W_p"])
    metric = sp.hessian(s.T, vel)
    M_bp = sp.Matrix.vstack(sp.Matrix.hstack(b.M11, b.M12), sp.Matrix.hstack(b.M21, b.M22))
    for seed in SEEDS:
        vals = point(s, seed)
        Mv = at(M_bp, vals)
        assert Mv == at(metric, vals)
        assert Mv == Mv.T
        assert all(Mv[:k, :k].det() > 0 for k in range(1, 9))  # Sylvester


def test_erratum_N2_m_b():
    b = ball_plate_blocks()
    vals = point(b.system, 1)
    typo = paper.blocks(paper.vars_from(b.system), fix=paper.ALL_ERRATA - {"N2_m_b"})["N2"]
    assert at(b.N2, vals) != at(typo, vals)


def test_cable_forces_give_the_papers_wrench():
    b = ball_plate_blocks()
    s = b.system
    mu = s.mu
    F = sum(mu, sp.zeros(3, 1))
    tau = sum((hat(s.p[f"x_{i}"]) * s.x["R_p"].T * mu[i] for i in range(N_QUAD)), sp.zeros(3, 1))
    vals = point(s, 2)
    assert at(b.wrench, vals) == at(sp.Matrix.vstack(F, tau), vals)


@pytest.mark.parametrize("seed", SEEDS)
def test_reduced_mass_matrix_is_symmetric_positive_definite(seed):
    """The 8x8 matrix the generated code factors by L D L^T (cables eliminated)."""
    from derive.structure import full_structure

    st = full_structure()
    vals = point(st.system, seed)
    M = at(st.H, vals)
    for i in range(N_QUAD):
        M -= at(st.G[i], vals) * at(st.A[i], vals) / st.kappa[i].xreplace(vals)
    assert M == M.T
    assert all(M[:k, :k].det() > 0 for k in range(1, 9))
