"""Wind and aerodynamic drag, declared once (derive/loads.py, cablesus/layout/) and reaching every model.

Kinds of check: *independent reference* (the rigid and the slack plant against the Newton-Euler model of
tests/reference.py, which shares no code with derive/), *property* (the energy balance with the drag's
power), *regression* (the paper's scenario in a 3 m/s wind converges like the paper's) and *contract*
(the keys are swept, a mismatch sweep can hide the drag from the controller, bad values get one line).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import reference as ref
import samples

from cablesus import sweep
from cablesus.layout import layouts, slack_state
from cablesus.model import loader
from cablesus.model.family import family_of
from cablesus.run import simulate
from cablesus.scenario import config, values

WINDY = {"wind": [3.0, 0.0, 0.0], "plate": {"drag": [0.05, 0.02]},
         "quadrotor": [{"drag": [0.1, 0.03]}, {"drag": [0.08, 0.0]}, {"drag": [0.0, 0.05]}]}


def _rel(got, want) -> float:
    got, want = np.ravel(got), np.ravel(want)
    return float(np.abs(got - want).max() / (1.0 + np.abs(want).max()))


@pytest.mark.parametrize("n", [3, 4])
@pytest.mark.parametrize("seed", range(4))
def test_rigid_plant_with_wind_and_drag_is_newton_euler(n, seed):
    x, u, p = samples.problem(seed, planar=seed % 2 == 0, n=n, aero=True)
    fam = family_of(n)
    assert _rel(loader.load("full_dynamics", family=fam)(x, u, p), ref.full_dynamics(x, u, p)) <= 1e-10
    assert _rel(loader.load("cable_tension", family=fam)(x, u, p), ref.cable_tension(x, u, p)) <= 1e-10
    # the drag is really there: the same state in still air moves otherwise
    still = layouts(n).p.pack({**layouts(n).p.unpack(p), "wind": np.zeros(3),
                               **{f"drag_{i}": np.zeros(2) for i in range(n)}, "drag_p": np.zeros(2)})
    assert _rel(loader.load("full_dynamics", family=fam)(x, u, still), ref.full_dynamics(x, u, p)) > 1e-4


def _slack_problem(n: int, seed: int):
    rng = np.random.default_rng(500 + seed)
    x, u, p = samples.problem(seed, planar=seed % 2 == 0, n=n, aero=True)
    taut = rng.integers(0, 2, n).astype(float)
    taut[seed % n] = 1.0 - taut[seed % n] if taut.all() or not taut.any() else taut[seed % n]  # a mixed mode
    l = ref.unpack_p(p).l
    rho = np.where(taut > 0, l, l * rng.uniform(0.6, 0.95, n))
    rho_dot = np.where(taut > 0, 0.0, rng.normal(size=n))
    return np.concatenate([x, rho, rho_dot]), u, p, taut


@pytest.mark.parametrize("n", [3, 4])
@pytest.mark.parametrize("seed", range(4))
def test_slack_plant_with_wind_and_drag_is_newton_euler(n, seed):
    xs, u, p, taut = _slack_problem(n, seed)
    xdot, tension = (np.asarray(v).ravel() for v in loader.load("slack_dynamics", family=family_of(n))(xs, u, p, taut))
    want_xdot, want_tension = ref.slack_dynamics(xs, u, p, taut)
    assert _rel(xdot, want_xdot) <= 1e-10
    assert _rel(np.ravel(tension) * taut, np.ravel(want_tension) * taut) <= 1e-10


@pytest.mark.parametrize("n", [3, 4])
@pytest.mark.parametrize("seed", range(3))
def test_energy_balance_includes_the_drag_power(n, seed):
    """d/dt (T + U) = thrust power + moment power + drag power, along the generated plant."""
    x, u, p = samples.problem(seed, n=n, aero=True)
    fam = family_of(n)
    energy, dynamics = loader.load("energy", "casadi", family=fam), loader.load("full_dynamics", family=fam)
    X = ca.MX.sym("x", x.size)
    T, U = energy(X, p)
    grad = ca.Function("grad", [X], [ca.gradient(T + U, X)])
    rate = float(np.asarray(grad(x)).ravel() @ np.asarray(dynamics(x, u, p)).ravel())
    f, M = ref.unpack_u(u)
    st = ref.unpack_x(x)
    thrust = ref.thrust_vectors(x, u)
    v_quad = ref.quad_velocities(x, p)
    supplied = sum(thrust[i] @ v_quad[i] + M[i] @ st.quads[i].W for i in range(n))
    drag = ref.drag_power(x, p)
    assert abs(drag) > 1e-3  # the check has something to see
    assert abs(rate - (supplied + drag)) <= 1e-9 * (1 + abs(supplied) + abs(drag))


def test_paper_scenario_in_a_3_m_s_wind_converges_like_the_papers():
    """Ball, attitude and height converge as in still air: the PFL carries the plate's drag, each thrust its
    quadrotor's (the plate still drifts downwind in x-y: nothing holds its position)."""
    sc = config.from_document({**WINDY, "simulation": {"t_final": 20.0}})
    traj = simulate.run(sc)
    xs = sc.layouts.x.unpack(traj.x)
    assert traj.complete, traj.stop_reason
    R = xs["R_p"][-1]
    assert np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))) < 1e-3
    assert np.linalg.norm(xs["r_b"][-1]) < 1e-5
    assert abs(xs["o_p"][-1, 2] - sc.k[sc.layouts.k.slice("z_d")][0]) < 1e-5
    still = simulate.run(config.from_document({"simulation": {"t_final": 20.0}}))
    assert np.abs(traj.x[-1] - still.x[-1]).max() > 1e-3  # the wind changed the run


@pytest.mark.parametrize("key, entry", [("wind[0]", ("wind", 0)), ("wind[2]", ("wind", 2)),
                                        ("plate.drag[1]", ("drag_p", 1)),
                                        ("quadrotor[2].drag[0]", ("drag_2", 0))])
def test_wind_and_drag_keys_are_swept_into_their_entry(key, entry):
    doc = config.default_document()
    sweep.set_key(doc, key, 0.25)
    p = config.from_document(doc).p
    P = layouts(3).p
    changed = np.flatnonzero(p != config.load(None).p)
    assert changed.tolist() == [P.slice(entry[0]).start + entry[1]]


def test_a_mismatch_sweep_hides_the_drag_from_the_controller(tmp_path):
    """[[sweep.mismatch]] on a wind key changes the plant only: the controller keeps zero wind."""
    path = tmp_path / "windy.toml"
    path.write_text('[sweep]\nmethod = "grid"\nt_final = 0.2\n'
                    '[[sweep.mismatch]]\nkey = "wind[0]"\nvalues = [0.0, 5.0]\n'
                    '[[sweep.mismatch]]\nkey = "plate.drag[0]"\nvalues = [0.2]\n')
    spec = sweep.load_spec(path)
    sc, p_plant = sweep.prepare(spec, np.array([5.0, 0.2]))
    P = layouts(3).p
    assert sc.p[P.slice("wind")].tolist() == [0.0, 0.0, 0.0]
    assert p_plant[P.slice("wind")].tolist() == [5.0, 0.0, 0.0] and p_plant[P.slice("drag_p")][0] == 0.2


@pytest.mark.parametrize("doc, key, reason", [
    ({"plate": {"drag": [-0.1, 0.0]}}, "plate.drag", ">= 0"),
    ({"quadrotor": [{}, {"drag": [0.0, -1.0]}, {}]}, "quadrotor[1].drag", ">= 0"),
    ({"wind": [1.0, 2.0]}, "wind", "shape"),
    ({"wind": 3.0}, "wind", "shape"),
    ({"wind": [1.0, float("inf"), 0.0]}, "wind", "finite"),
    ({"wind": [float("nan"), 0.0, 0.0]}, "wind", "finite"),
])
def test_bad_wind_and_drag_get_one_line(doc, key, reason):
    with pytest.raises(values.ScenarioError) as info:
        config.from_document(doc)
    assert info.value.key == key and reason in info.value.reason and "\n" not in str(info.value)


def test_slack_layout_and_plant_agree_on_sizes():
    for n in (3, 4):
        f = loader.load("slack_dynamics", family=family_of(n))
        # p: the paper's entries, wind and drag, the rotors
        assert f.size1_in(0) == slack_state(n).size and f.size1_in(2) == layouts(n).p.size == 17 + 21 * n
