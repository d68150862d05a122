"""The slack-cable plant of derive/slack.py: its modes, its impact map and its derivation.

Kinds of check: *independent reference* (the all-taut mode against the rigid
model; momentum, angular momentum and energy of the whole system computed
here in NumPy from the contract's layout, not from derive/) and *property*
(the impact map: momenta kept, kinetic energy not raised, the constraint met).
"""

from __future__ import annotations

import numpy as np
import pytest
import reference as ref
import samples

from cablesus.layout import layouts, slack_state
from cablesus.model import loader

E3 = np.array([0.0, 0.0, 1.0])


@pytest.fixture(scope="module", params=[3, 4])
def slack(request):
    from derive.slack import slack_functions

    return request.param, slack_functions(request.param)


def _problem(n: int, seed: int, slack_rho: bool):
    rng = np.random.default_rng(100 + seed)
    x, u, p = samples.problem(seed, planar=seed % 2 == 0, n=n)
    pr = ref.unpack_p(p)
    rho = pr.l * (rng.uniform(0.6, 0.95, n) if slack_rho else 1.0)
    rho_dot = rng.normal(size=n) if slack_rho else np.zeros(n)
    return np.concatenate([x, rho, rho_dot]), u, p


def _split(xs: np.ndarray, n: int):
    lay = layouts(n)
    return ref.unpack_x(xs[:lay.x.size]), xs[lay.x.size:lay.x.size + n], xs[lay.x.size + n:]


def _bodies(xs: np.ndarray, p: np.ndarray, n: int):
    """(mass, position, velocity) of plate, ball and quadrotors, and the spin angular momenta (inertial)."""
    st, rho, rho_dot = _split(xs, n)
    pr = ref.unpack_p(p)
    R, W = st.R_p, st.W_p
    rb3, vb3 = np.r_[st.r_b, 0.0], np.r_[st.v_b, 0.0]
    out = [(pr.m_p, st.o_p, st.v_p),
           (pr.m_b, st.o_p + R @ rb3, st.v_p + R @ (np.cross(W, rb3) + vb3))]
    spins = [R @ pr.J_p @ W]
    for i, qd in enumerate(st.quads):
        att, v_att = st.o_p + R @ pr.xa[i], st.v_p + R @ np.cross(W, pr.xa[i])
        out.append((pr.m[i], att + rho[i] * qd.q, v_att + rho_dot[i] * qd.q + rho[i] * np.cross(qd.w, qd.q)))
        spins.append(qd.R @ pr.J[i] @ qd.W)
    return out, spins


def _momenta(xs, p, n):
    bodies, spins = _bodies(xs, p, n)
    P = sum(m * v for m, _, v in bodies)
    L = sum(m * np.cross(r, v) for m, r, v in bodies) + sum(spins)
    E = sum(0.5 * m * v @ v for m, _, v in bodies)
    return P, L, E


def _ddt(fn, xs, xdot, h=1e-6):
    return (np.asarray(fn(xs + h * xdot)) - np.asarray(fn(xs - h * xdot))) / (2 * h)


def test_all_taut_is_the_rigid_model(slack):
    n, f = slack
    fam = None if n == 3 else __import__("cablesus.model.family", fromlist=["family_dir"]).family_dir(n)
    fd, ct = loader.load("full_dynamics", family=fam), loader.load("cable_tension", family=fam)
    nx = layouts(n).x.size
    for seed in range(4):
        xs, u, p = _problem(n, seed, slack_rho=False)
        xdot, T = (np.asarray(v).ravel() for v in f["slack_dynamics"](xs, u, p, np.ones(n)))
        want = np.asarray(fd(xs[:nx], u, p)).ravel()
        assert np.abs(xdot[:nx] - want).max() <= 1e-12 * max(1.0, np.abs(want).max())
        assert np.abs(xdot[nx:]).max() <= 1e-12  # rho stays l, rho' stays 0
        assert np.allclose(T, np.asarray(ct(xs[:nx], u, p)).ravel(), rtol=1e-12, atol=1e-11)


@pytest.mark.parametrize("seed", range(4))
def test_newton_euler_for_the_whole_system_in_every_mode(slack, seed):
    """dP/dt = thrusts + gravity and dL/dt = their torques + the moments, whatever the active set:
    a cable's tension is internal."""
    n, f = slack
    xs, u, p = _problem(n, seed, slack_rho=True)
    pr = ref.unpack_p(p)
    fth, M = ref.unpack_u(u)
    taut = np.array([(seed >> i) & 1 for i in range(n)], dtype=float)
    xdot = np.asarray(f["slack_dynamics"](xs, u, p, taut)[0]).ravel()
    st, rho, _ = _split(xs, n)
    dP = _ddt(lambda y: _momenta(y, p, n)[0], xs, xdot)
    dL = _ddt(lambda y: _momenta(y, p, n)[1], xs, xdot)
    bodies, _ = _bodies(xs, p, n)
    forces = [-pr.m_p * pr.g * E3, -pr.m_b * pr.g * E3] + [
        fth[i] * st.quads[i].R @ E3 - pr.m[i] * pr.g * E3 for i in range(n)]
    F = sum(forces)
    tau = sum(np.cross(r, Fi) for (_, r, _), Fi in zip(bodies, forces)) + sum(
        st.quads[i].R @ M[i] for i in range(n))
    scale = max(1.0, np.abs(F).max(), np.abs(tau).max())
    assert np.abs(dP - F).max() <= 1e-6 * scale
    assert np.abs(dL - tau).max() <= 1e-6 * scale


@pytest.mark.parametrize("seed", range(3))
def test_energy_balances_in_every_mode(slack, seed):
    """d/dt (T + U) = power of thrusts and moments: the cable does no work (taut: rho' = 0; slack: T = 0)."""
    n, f = slack
    xs, u, p = _problem(n, seed, slack_rho=True)
    taut = np.array([(seed + i) % 2 for i in range(n)], dtype=float)
    xs[layouts(n).x.size + n:][taut == 1] = 0.0  # a taut cable has rho' = 0
    pr = ref.unpack_p(p)
    xs[layouts(n).x.size:layouts(n).x.size + n][taut == 1] = pr.l[taut == 1]
    xdot = np.asarray(f["slack_dynamics"](xs, u, p, taut)[0]).ravel()

    def energy(y):
        T, U = (float(v) for v in f["slack_energy"](y, p))
        return T + U

    # the energy function against one written here (kinetic + gravity), then its rate against the power
    bodies, _ = _bodies(xs, p, n)
    st, _, _ = _split(xs, n)
    E_here = _momenta(xs, p, n)[2] + 0.5 * st.W_p @ pr.J_p @ st.W_p + sum(
        0.5 * q.W @ pr.J[i] @ q.W for i, q in enumerate(st.quads)) + sum(m * pr.g * r[2] for m, r, _ in bodies)
    assert energy(xs) == pytest.approx(E_here, rel=1e-12)
    fth, M = ref.unpack_u(u)
    power = sum(fth[i] * (st.quads[i].R @ E3) @ bodies[2 + i][2] + M[i] @ st.quads[i].W for i in range(n))
    assert _ddt(energy, xs, xdot) == pytest.approx(power, rel=1e-6, abs=1e-6)


@pytest.mark.parametrize("seed", range(4))
def test_impact_keeps_momenta_and_loses_energy(slack, seed):
    n, f = slack
    xs, _, p = _problem(n, seed, slack_rho=False)
    nx = layouts(n).x.size
    rng = np.random.default_rng(seed)
    xs[nx + n:] = rng.uniform(0.1, 1.0, n)  # every cable at l and separating: all snap taut
    P0, L0, _ = _momenta(xs, p, n)
    T0 = float(f["slack_energy"](xs, p)[0])
    x_plus, impulse = (np.asarray(v).ravel() for v in f["slack_impact"](xs, p, np.ones(n)))
    P1, L1, _ = _momenta(x_plus, p, n)
    scale = max(1.0, np.abs(P0).max(), np.abs(L0).max())
    assert np.abs(P1 - P0).max() <= 1e-10 * scale and np.abs(L1 - L0).max() <= 1e-10 * scale
    assert float(f["slack_energy"](x_plus, p)[0]) <= T0 + 1e-12
    assert np.abs(x_plus[nx + n:]).max() <= 1e-12  # rho' = 0 after
    st, _, _ = _split(x_plus, n)
    assert max(abs(q.w @ q.q) for q in st.quads) <= 1e-12
    pos = slice(0, layouts(n).x.slice("v_p").start)
    assert np.array_equal(x_plus[pos], xs[pos]) and np.array_equal(x_plus[nx:nx + n], xs[nx:nx + n])
    assert impulse.shape == (n,)


def test_a_slack_cable_gets_no_impulse(slack):
    n, f = slack
    xs, _, p = _problem(n, 1, slack_rho=False)
    nx = layouts(n).x.size
    xs[nx + n:] = 0.5
    taut = np.ones(n)
    taut[0] = 0.0
    x_plus, impulse = (np.asarray(v).ravel() for v in f["slack_impact"](xs, p, taut))
    assert impulse[0] == 0.0 and abs(x_plus[nx + n]) > 1e-3  # cable 0 keeps separating, no constraint
    assert np.abs(x_plus[nx + n + 1:]).max() <= 1e-12


def test_slack_state_layout():
    for n in (3, 4):
        xl = slack_state(n)
        assert xl.size == layouts(n).x.size + 2 * n
        assert xl.names[-2:] == ("rho", "rho_dot")
