"""The predictive controller (cablesus/mpc/: the OCP, its model and solvers, the closed loop; docs/transport.md).

Kinds of check: *independent reference* (the prediction model against the generated ball-plate blocks,
solved here in NumPy), *property* (the PFL identity of the commanded closed loop, the plan's
constraints, warm = cold), *regression* (short closed-loop runs that hold and move the plate, N = 3 and
4, rigid and slack cables; the fallback when the plan is infeasible) and *contract* (trajectory keys).
"""

from __future__ import annotations

import numpy as np
import pytest
import samples
from helpers import central_differences

from cablesus.layout import command_size, layouts
from cablesus.model import loader
from cablesus.model.family import family_of
from cablesus.mpc import closed_loop as mpc
from cablesus.run import simulate
from cablesus.scenario import config

LEVEL = {"R_p": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], "W_p": [0.0, 0.0, 0.0],
         "r_b": [0.08, -0.05], "v_b": [0.0, 0.0]}


def _doc(n: int = 3, model: str = "rigid", t_final: float = 2.0, target=(0.3, -0.2, 0.0), **mpc_keys) -> dict:
    initial = {**LEVEL, **{f"q_{i}": "commanded" for i in range(n)}}
    doc = {"controller": {"kind": "mpc"}, "reference": {"position": list(target)}, "initial": initial,
           "simulation": {"t_final": t_final, "cable_model": model}}
    if n != 3:
        doc["quadrotor"] = [{} for _ in range(n)]
    if mpc_keys:
        doc["mpc"] = mpc_keys
    return doc


@pytest.mark.parametrize("n", [3, 4])
@pytest.mark.parametrize("seed", range(3))
def test_prediction_model_is_the_ideal_pfl_of_the_generated_blocks(n, seed):
    from cablesus.mpc.model import n_input
    from derive.mpc_model import prediction_model

    x, _, p = samples.problem(seed, n=n, aero=seed == 2)
    lay = layouts(n)
    x_bp = x[:lay.x_bp.size]
    w = np.random.default_rng(seed).normal(size=n_input(n))
    got = lay.x_bp.unpack(np.asarray(prediction_model(n)(x_bp, w, p)).ravel())
    M11, M12, _, N1, _ = (np.asarray(m) for m in loader.load("ball_plate_blocks", family=family_of(n))(x_bp, p))
    s = lay.x_bp.unpack(x_bp)
    U = w[:6]
    want_rb = -np.linalg.solve(M11, N1.ravel() + M12 @ U)
    W = s["W_p"]
    hatW = np.array([[0, -W[2], W[1]], [W[2], 0, -W[0]], [-W[1], W[0], 0]])
    for name, want in (("o_p", s["v_p"]), ("v_p", U[:3]), ("R_p", s["R_p"] @ hatW), ("W_p", U[3:]),
                       ("r_b", s["v_b"]), ("v_b", want_rb)):
        assert np.abs(got[name] - want).max() <= 1e-12 * (1 + np.abs(want).max()), name


@pytest.mark.parametrize("n", [3, 4])
@pytest.mark.parametrize("seed", range(4))
def test_commanded_pfl_identity(n, seed):
    """Cables along mu_i and thrust axes along their commands: the plate accelerates at the command's U."""
    x, _, p = samples.problem(10 + seed, n=n, aero=seed % 2 == 1)
    rng = np.random.default_rng(seed)
    m = command_size(n)
    c = np.concatenate([rng.normal(size=m), rng.normal(size=4 * m)])  # the filter anywhere: v and its rates
    target = rng.normal(size=m)
    f = loader.load("closed_loop_mpc_signals", family=family_of(n))
    lay = layouts(n).x
    vals = lay.unpack(x)
    call = lambda: {k: np.asarray(v).ravel() for k, v in f.call(  # noqa: E731
        {"x": lay.pack(vals), "p": p, "k": config.load(None).k, "c": c, "target": target, "omega": 50.0}).items()}
    mu = call()["tension"].reshape(n, 3)
    for i in range(n):
        vals[f"q_{i}"] = mu[i] / np.linalg.norm(mu[i])
        vals[f"w_{i}"] = np.cross(vals[f"q_{i}"], rng.normal(size=3))
    thrust = call()["thrust"].reshape(n, 3)
    e1 = np.array([1.0, 0.0, 0.0])
    for i in range(n):
        b3 = thrust[i] / np.linalg.norm(thrust[i])
        c1, c2 = e1 - b3 * (b3 @ e1), np.cross(b3, e1)
        vals[f"R_{i}"] = np.column_stack([c1 / np.linalg.norm(c1), c2 / np.linalg.norm(c2), b3])
    xd = lay.unpack(call()["xdot"])
    U = c[:6]
    assert np.abs(xd["v_p"] - U[:3]).max() <= 1e-8 * (1 + np.abs(U).max())
    assert np.abs(xd["W_p"] - U[3:]).max() <= 1e-8 * (1 + np.abs(U).max())
    T = call()["cable_tension"]
    for i in range(n):
        assert np.abs(T[i] * vals[f"q_{i}"] - mu[i]).max() <= 1e-8 * (1 + np.abs(mu).max())


@pytest.fixture(scope="module")
def paper_rti():
    """The run's RTI and its undamped twin (lm_w = 0: plain Gauss-Newton, which converges at a fixed state;
    the proximal term of the run's RTI vanishes at a converged plan, so both have the same fixed points)."""
    import dataclasses

    from cablesus.mpc import planner
    from cablesus.mpc.rti import build_rti

    sc = config.from_document(_doc())
    undamped = build_rti(sc.n, dataclasses.replace(planner.solver_settings(sc), lm_w=0.0), sc.p)
    return sc, planner.solver(sc)[0], undamped


def _converge(rti, sc, x_bp, X, W, iterations: int = 40):
    from cablesus.mpc.planner import reference_nodes

    ref = reference_nodes(sc, rti.ocp.settings.dt_node * np.arange(rti.ocp.settings.nodes + 1))
    duals = None
    for _ in range(iterations):
        r = rti.step(x_bp, sc.p, ref, X, W, shift=0.0, duals=duals)
        X, W, duals = r.X, r.W, r.duals
    return r


def test_plan_meets_its_constraints_and_warm_equals_cold(paper_rti):
    sc, damped, rti = paper_rti
    x_bp = sc.x0[:sc.layouts.x_bp.size]
    cold = _converge(rti, sc, x_bp, *rti.initial_guess(x_bp))
    assert cold.success and cold.step_norm < 1e-9
    s = rti.ocp.settings
    for k in range(s.nodes):
        h = np.asarray(rti.ocp.h(cold.X[:, k], cold.W[:, k], sc.p)).ravel()
        assert (h >= rti.ocp.lh - 1e-6).all() and (h <= rti.ocp.uh + 1e-6).all(), k
        assert (cold.W[:, k] >= rti.ocp.wmin - 1e-9).all() and (cold.W[:, k] <= rti.ocp.wmax + 1e-9).all()
    # warm-started from the cold solution, perturbed: back to the same plan
    warm = _converge(rti, sc, x_bp, cold.X, cold.W + 1e-3, iterations=20)
    assert np.abs(warm.W - cold.W).max() <= 1e-6 and np.abs(warm.X - cold.X).max() <= 1e-6
    # the run's damped RTI, warm-started at that plan, stays on it
    held = _converge(damped, sc, x_bp, cold.X, cold.W, iterations=3)
    # (to HPIPM's tolerance: the internal tensions z carry a weight of 1e-3, a nearly flat direction of
    # the QP, so they agree to 1e-3 N while the states agree to 1e-5; measured 1.3e-4 and 3.5e-6)
    assert np.abs(held.X - cold.X).max() <= 1e-5 and np.abs(held.W - cold.W).max() <= 1e-3


@pytest.mark.parametrize("n, model", [(3, "rigid"), (3, "slack"), (4, "rigid"), (4, "slack")])
def test_short_closed_loop_moves_and_holds(n, model):
    sc = config.from_document(_doc(n, model, t_final=4.0))
    traj = simulate.run(sc)
    assert traj.complete, traj.stop_reason
    xs = sc.layouts.x.unpack(traj.x)
    err = np.linalg.norm(xs["o_p"] - traj.reference, axis=1)
    assert err[0] > 0.3 and err[-1] < 0.05, err[-1]
    assert np.linalg.norm(xs["r_b"][-1]) < 0.02
    assert (traj.mpc.status == 0).all()
    sig = simulate.signals(traj, sc)
    late = traj.t > 1.0
    assert sig["cable_tension"][late].min() >= sc.control.mpc.tension_min - 0.1
    if model == "slack":
        assert sig["cable_taut"][late].all()


def test_an_infeasible_plan_falls_back_and_is_reported():
    """tension_min far above what hovering needs: the QP cannot be met; the run goes on, every failure is an
    event and a nonzero mpc_status."""
    sc = config.from_document(_doc(t_final=0.2, tension_min=25.0))
    traj = simulate.run(sc)
    assert (traj.mpc.status != 0).any()
    assert set(np.unique(traj.mpc.status)) <= set(mpc.STATUS)
    failures = [e for e in traj.events if e.kind == "mpc"]
    assert len(failures) == int((traj.mpc.status != 0).sum())
    failed = traj.mpc.status != 0  # each event carries its sample's time and status code
    assert [(e.data["t_sample"], e.data["status"]) for e in failures] == list(zip(traj.mpc.t[failed].tolist(),
                                                                                  traj.mpc.status[failed].tolist()))


def test_trajectory_file_keys_and_plots(tmp_path):
    from cablesus import cli

    path = tmp_path / "hold.toml"
    import tomlkit

    path.write_text(tomlkit.dumps(_doc(t_final=0.3)))
    out = tmp_path / "run.npz"
    assert cli.main(["simulate", str(path), "--out", str(out), "--plots", str(tmp_path / "plots"), "--quiet"]) == 0
    for name in ("plate_position_tracking", "mpc_solve_time", "cable_tensions"):
        assert (tmp_path / "plots" / f"{name}.png").stat().st_size > 10_000, name
    data = np.load(out)
    n = len(data["t"])
    assert data["reference"].shape == (n, 3)
    m = len(data["mpc_t"])
    assert m == 15 and data["mpc_solve_time"].shape == (m,) and data["mpc_iterations"].dtype.kind == "i"
    assert data["mpc_status"].dtype.kind == "i" and (data["mpc_status"] == 0).all()
    assert np.allclose(data["mpc_t"], np.arange(m) / 50.0)


@pytest.mark.parametrize("n", [3, 4])
def test_generated_model_functions(n):
    """The generated MPC model functions: the tensions are the reference's PFL allocation plus the projected
    internal part, and the generated Jacobians equal central differences of the generated functions."""
    import reference as ref

    from cablesus.mpc.model import generated

    x, _, p = samples.problem(20 + n, n=n)
    lay = layouts(n)
    x_bp = x[:lay.x_bp.size]
    rng = np.random.default_rng(n)
    U, lam = rng.normal(size=6), rng.normal(size=3 * n)
    mu = np.asarray(generated(n, "mpc_tensions")(x_bp, U, lam, p)).reshape(n, 3)
    F, tau = ref.pfl_wrench(x_bp, p, U[:3], U[3:])
    R, xa = ref.unpack_x_bp(x_bp).R_p, ref.unpack_p(p).xa
    lam_null = ref.null_space_projector(xa) @ lam
    want = ref.allocate_tensions(R, xa, F, tau) + np.array([R @ lam_null[3 * i:3 * i + 3] for i in range(n)])
    assert np.abs(mu - want).max() <= 1e-10 * (1 + np.abs(want).max())
    step, jac = generated(n, "mpc_prediction_step"), generated(n, "mpc_prediction_step_jac")
    A, B = (np.asarray(m) for m in jac(x_bp, U, p, 0.05))
    assert np.abs(A - central_differences(lambda z: step(z, U, p, 0.05), x_bp)).max() <= 1e-6 * (1 + np.abs(A).max())
    assert np.abs(B - central_differences(lambda z: step(x_bp, z, p, 0.05), U)).max() <= 1e-6 * (1 + np.abs(B).max())
    h, hj = generated(n, "mpc_path_constraints"), generated(n, "mpc_path_constraints_jac")
    Hx, HU, Hl = (np.asarray(m) for m in hj(x_bp, U, lam, p, 0.7))
    for got, fn, at in ((Hx, lambda z: h(z, U, lam, p, 0.7), x_bp), (HU, lambda z: h(x_bp, z, lam, p, 0.7), U),
                        (Hl, lambda z: h(x_bp, U, z, p, 0.7), lam)):
        assert np.abs(got - central_differences(fn, at)).max() <= 1e-6 * (1 + np.abs(got).max())
    hv = np.asarray(h(x_bp, U, lam, p, 0.7)).ravel()
    assert np.allclose(hv[:n], np.linalg.norm(mu, axis=1), atol=1e-9)
    assert hv.size == 2 * n + n * (n - 1) // 2
