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
    the proximal term of the run's RTI vanishes at a converged plan, so both have the same fixed points), each
    QP solved to 1e-9."""
    import dataclasses

    from cablesus.mpc import planner
    from cablesus.mpc.rti import build_rti

    sc = config.from_document(_doc())
    # each QP to 1e-9: at the run's QP_TOLERANCE (1e-4) an interior-point QP stops on its central path, whose
    # fixed point is off the exact one in the flat directions (the internal tensions, by about 0.2 N; measured)
    qp = {"hpipm": {f"res_{r}_max": 1e-9 for r in "gbdm"}}
    tight = dataclasses.replace(planner.solver_settings(sc), qp_options=qp)
    damped = build_rti(sc.n, tight, sc.p)
    undamped = build_rti(sc.n, dataclasses.replace(tight, lm_w=0.0), sc.p, stage=damped.stage)
    return sc, damped, undamped


def _converge(rti, sc, x_bp, X, W, iterations: int = 40):
    from cablesus.mpc.planner import reference_nodes

    ref = reference_nodes(sc, rti.ocp.settings.dt_node * np.arange(rti.ocp.settings.nodes + 1))
    duals = None
    for _ in range(iterations):
        r = rti.step(x_bp, sc.p, ref, X, W, shift=0.0, duals=duals)
        X, W, duals = r.X, r.W, r.duals
    return r


def test_plan_meets_its_constraints_and_warm_equals_cold(paper_rti):
    from cablesus.mpc.ocp import first_node_bounds

    sc, damped, rti = paper_rti
    x_bp = sc.x0[:sc.layouts.x_bp.size]
    cold = _converge(rti, sc, x_bp, *rti.initial_guess(x_bp))
    assert cold.step_norm < 1e-9 and np.isfinite(cold.X).all()
    o = rti.ocp
    for k in range(o.settings.nodes):
        h = np.asarray(o.h(cold.X[:, k], cold.W[:, k], sc.p)).ravel()
        lh = first_node_bounds(o, free=False) if k == 0 else o.lh  # the first node's state is the given one
        assert (h >= lh - 1e-6).all(), k  # without the slacks, which a feasible plan leaves at 0
        assert (cold.W[o.nc:, k] <= 1e-6).all()
        assert (cold.W[:, k] >= o.wmin - 1e-9).all() and (cold.W[:, k] <= o.wmax + 1e-9).all()
        if k:
            c = cold.X[o.command, k]
            assert (c >= o.cmin - 1e-9).all() and (c <= o.cmax + 1e-9).all()
    # warm-started from the cold solution, perturbed: back to the same plan
    warm = _converge(rti, sc, x_bp, cold.X, cold.W + 1e-3, iterations=20)
    assert np.abs(warm.W - cold.W).max() <= 1e-6 and np.abs(warm.X - cold.X).max() <= 1e-6
    # the run's damped RTI, warm-started at that plan, stays on it
    held = _converge(damped, sc, x_bp, cold.X, cold.W, iterations=3)
    assert np.abs(held.X - cold.X).max() <= 1e-6 and np.abs(held.W - cold.W).max() <= 1e-6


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


def test_a_failed_sample_falls_back_and_is_reported(monkeypatch):
    """Every third real-time iteration after the first sample's 30 reported as failed (the QP solver's own word,
    its success flag): the run goes on, every failure is an event and a nonzero mpc_status.  (The plan's path
    constraints are soft, so an infeasible bound no longer makes a QP fail: its slacks take it.)"""
    import dataclasses

    from cablesus.mpc import rti as rti_module

    step, calls = rti_module.RTI.step, []

    def failing(self, *args, **kwargs):
        r = step(self, *args, **kwargs)
        calls.append(None)
        return dataclasses.replace(r, success=False) if len(calls) > 30 and len(calls) % 3 == 0 else r

    monkeypatch.setattr(rti_module.RTI, "step", failing)
    sc = config.from_document(_doc(t_final=0.2))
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


def test_with_rotors_the_plan_bounds_each_collective_thrust():
    """[quadrotor.rotors]: the plan's path constraints gain, per quadrotor, 4 thrust_max_i - |f_i| and
    |f_i| - 4 thrust_min_i, f_i = mu_i + m_i (a_i + g e3) with a_i its attachment point's acceleration (NumPy
    here, from the generated tensions); without rotors there are no such rows and the bounds are the old ones."""
    import dataclasses

    from cablesus.mpc import ocp as mpc_ocp
    from cablesus.mpc import planner

    rotors = {"arm": 0.17, "thrust_min": 0.3, "thrust_max": 5.0, "yaw_coefficient": 0.016, "time_constant": 0.03}
    doc = {**_doc(), "quadrotor": [{"rotors": rotors} for _ in range(3)]}
    sc, ideal = config.from_document(doc), config.from_document(_doc())
    s = planner.solver_settings(sc)
    assert s.thrust and not planner.solver_settings(ideal).thrust
    assert s == dataclasses.replace(planner.solver_settings(ideal), thrust=True)
    n, lay = sc.n, sc.layouts
    from cablesus.mpc.model import null_basis

    B0 = null_basis(n, sc.p)
    h, lh = mpc_ocp.path_constraints(n, B0, s)
    h0, lh0 = mpc_ocp.path_constraints(n, B0, dataclasses.replace(s, thrust=False))
    assert lh.size == lh0.size + 2 * n and np.array_equal(lh[:lh0.size], lh0) and (lh[lh0.size:] == 0).all()
    rng = np.random.default_rng(7)
    x_bp = samples.problem(31, n=n)[0][:lay.x_bp.size]
    c = rng.normal(size=3 * n)
    w = np.r_[rng.normal(size=3 * n), np.zeros(mpc_ocp.n_slacks(s))]
    x = np.r_[x_bp, c]
    got = np.asarray(h(x, w, sc.p)).ravel()
    w0 = w[:3 * n + mpc_ocp.n_slacks(dataclasses.replace(s, thrust=False))]  # one slack less
    assert np.allclose(got[:lh0.size], np.asarray(h0(x, w0, sc.p)).ravel(), rtol=0, atol=1e-12)
    mu = np.asarray(mpc_ocp.tensions(n, B0)(x_bp, c, sc.p)).reshape(n, 3)
    P, X = lay.p.unpack(sc.p), lay.x_bp.unpack(x_bp)
    R, W, U1, U2 = X["R_p"], X["W_p"], c[:3], c[3:6]
    for i in range(n):
        xi = P[f"x_{i}"]
        a = U1 + R @ (np.cross(W, np.cross(W, xi)) + np.cross(U2, xi)) + P["g"] * np.array([0.0, 0.0, 1.0])
        f = np.linalg.norm(mu[i] + P[f"m_{i}"] * a)
        assert abs(got[lh0.size + i] - (4 * 5.0 - f)) <= 1e-9 * (1 + f)
        assert abs(got[lh0.size + n + i] - (f - 4 * 0.3)) <= 1e-9 * (1 + f)
