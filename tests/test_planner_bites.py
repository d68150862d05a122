"""The planner's warm start, its fallbacks' report and its cone (cablesus/mpc/planner.py, rti.py, ocp.py; issue 27).

Kinds of check: *independent reference* (the warm start against NumPy's linear interpolation of the previous
plan at the node times shifted by the time since it was planned; the cone's edge as the angle, in degrees, between
each desired tension and e3), *property* (the converged plan's binding tensions lie on the declared cone, never
beyond it) and *regression* (forced failures: every failed sample's exact status code, and exactly one MPC event
at its time carrying it, none for the samples that succeed).  Each test is a few seconds.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cablesus.mpc import planner
from cablesus.run import simulate
from cablesus.scenario import config

LEVEL = {"R_p": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], "W_p": [0.0, 0.0, 0.0],
         "r_b": [0.08, -0.05], "v_b": [0.0, 0.0], **{f"q_{i}": "commanded" for i in range(3)}}


def _doc(t_final: float = 0.3, target=(0.3, -0.2, 0.0), **mpc_keys) -> dict:
    doc = {"controller": {"kind": "mpc"}, "reference": {"position": list(target)}, "initial": dict(LEVEL),
           "simulation": {"t_final": t_final}}
    if mpc_keys:
        doc["mpc"] = mpc_keys
    return doc


def _rotation(axis, angle: float) -> np.ndarray:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _shifted(o, M: np.ndarray, shift: float, states: bool) -> np.ndarray:
    """NumPy's reading of the warm start: plan M at the node times (j + shift) dt_node, linear between its nodes;
    past the last node a state is extrapolated from the last two, a decision held.  The interpolated R_p is then
    taken one Newton step of the polar projection, R (3 I - R^T R) / 2, back towards SO(3)."""
    K = M.shape[1]
    nodes = np.arange(K, dtype=float)
    out = np.array([np.interp(nodes + shift, nodes, row) for row in M])  # np.interp holds past the last node
    if states:
        out[:, -1] = M[:, -1] + shift * (M[:, -1] - M[:, -2])
        sl = o.layout.slice("R_p")
        for k in range(K):
            R = out[sl, k].reshape(3, 3)
            out[sl, k] = (R @ (3 * np.eye(3) - R.T @ R) / 2).ravel()
    return out


# ----------------------------------------------------------------------------- fallbacks
FAILURES = {0: ("every step", 3), 3: ("with clearance", 4), 5: ("qp", 1), 6: ("non-finite", 2), 9: ("non-finite", 2),
            10: ("qp", 1), 12: ("with clearance", 4)}
"""Sample j: which real-time iterations are made to fail there, and the status that sample must report.  At the
first sample everything fails (no plan yet: the command is held, 3); later the QP with the clearance fails and
the one without succeeds (4), or both report the QP solver unconverged (1), or both return a non-finite step (2)."""


def test_every_forced_fallback_has_its_exact_status_and_one_event(monkeypatch):
    from cablesus.mpc import rti as rti_module

    sample, step, now = planner.Planner.sample, rti_module.RTI.step, {}

    def sampling(self, t, *args):
        now["j"] = round(t * self.sc.control.mpc.rate)
        return sample(self, t, *args)

    def failing(self, *args, **kwargs):
        r = step(self, *args, **kwargs)
        how = FAILURES.get(now["j"], (None,))[0]
        relaxed = self.ocp.settings.clearance == 0.0  # the planner's fallback QP: the same without the clearance
        if how in ("every step", "qp") or (how == "with clearance" and not relaxed):
            return dataclasses.replace(r, success=False)
        if how == "non-finite":
            return dataclasses.replace(r, w0=np.full_like(r.w0, np.nan))
        return r

    monkeypatch.setattr(planner.Planner, "sample", sampling)
    monkeypatch.setattr(rti_module.RTI, "step", failing)
    sc = config.from_document(_doc(t_final=0.3))
    traj = simulate.run(sc)
    assert traj.complete, traj.stop_reason
    log, rate = traj.mpc, sc.control.mpc.rate
    assert len(log.t) == 15 and np.array_equal(log.t, np.arange(15) / rate)
    want = np.zeros(len(log.t), int)
    for j, (_, code) in FAILURES.items():
        want[j] = code
    assert log.status.tolist() == want.tolist()  # every failure its own code, every other sample 0
    events = [e for e in traj.events if e.kind == "mpc"]
    for j, t in enumerate(log.t):
        at = [e for e in events if abs(e.t - t) <= 1e-12]
        if want[j]:  # exactly one event, at the sample's time, with its status
            assert len(at) == 1, (j, at)
            e = at[0]
            assert e.data["status"] == want[j] and e.data["t_sample"] == t, (j, e)
            assert planner.STATUS[want[j]] in e.message, e.message
        else:
            assert at == [], (j, at)
    assert len(events) == len(FAILURES)


# ----------------------------------------------------------------------------- the warm start
@pytest.fixture(scope="module")
def scenario():
    return config.from_document(_doc())


def _plan(o, rng) -> tuple[np.ndarray, np.ndarray]:
    """A previous plan whose every row moves from node to node: a plate turning about a tilted axis, the rest
    random."""
    K = o.settings.nodes
    X = rng.normal(size=(o.nx, K + 1))
    sl = o.layout.slice("R_p")
    for k in range(K + 1):
        X[sl, k] = _rotation([0.3, -0.5, 1.0], 0.4 + 0.15 * k + 0.02 * k * k).ravel()
    return X, rng.normal(size=(o.nw, K))


def test_rti_warm_start_is_the_previous_plan_shifted_by_one_sample(scenario):
    """RTI.prepare's X_guess and W_guess: the previous plan shifted by ts / dt_node nodes when RTI.step is not told
    the shift (a new sample), and by any given fraction of a node, against NumPy's interpolation."""
    from cablesus.mpc.rti import build_rti

    sc = scenario
    rti = build_rti(sc.n, planner.solver_settings(sc), sc.p, compile=False)  # prepare needs no compiled stage
    o = rti.ocp
    s = o.settings
    X, W = _plan(o, np.random.default_rng(27))
    ref = planner.reference_nodes(sc, s.dt_node * np.arange(s.nodes + 1))
    free = np.zeros(o.layout.tangent_size)
    for shift in (0.4, 0.0, 1.0):
        out = rti.prepare(X[:, 0], sc.p, ref, X, W, shift, free, 1.0)
        Xg, Wg = np.asarray(out[7]), np.asarray(out[8])
        assert np.abs(Xg - _shifted(o, X, shift, True)).max() <= 1e-12, shift
        assert np.abs(Wg - _shifted(o, W, shift, False)).max() <= 1e-12, shift
    # a new sample: RTI.step shifts by ts / dt_node (0.02 / 0.075) unless told otherwise
    prepare, seen = rti.prepare, []

    def recording(*args):
        out = prepare(*args)
        seen.append((float(args[5]), np.asarray(out[7]), np.asarray(out[8])))
        return out

    rti.prepare = recording
    rti.step(X[:, 0], sc.p, ref, X, W)
    (shift, Xg, Wg), = seen
    assert s.ts == 0.02 and s.dt_node == 0.075 and shift == pytest.approx(0.02 / 0.075, abs=1e-15)
    assert np.abs(Xg - _shifted(o, X, 0.02 / 0.075, True)).max() <= 1e-12
    assert np.abs(Wg - _shifted(o, W, 0.02 / 0.075, False)).max() <= 1e-12


def test_each_sample_warm_starts_from_the_last_plan_shifted_by_the_time_since(scenario, monkeypatch):
    """Through Planner.sample, at samples spaced unevenly: the RTI is handed the last plan itself and the shift
    (t - plan_t) / dt_node, plan_t that plan's start (one sample after its sample time), and its guess is that plan
    read at the node times (j + shift) dt_node."""
    sc = scenario
    pl = planner.Planner(sc)
    o, nv = pl.rti.ocp, pl.filter.nv
    x_bp = sc.x0[:sc.layouts.x_bp.size]
    prepare, seen = pl.rti.prepare, []

    def recording(*args):
        out = prepare(*args)
        seen.append((np.array(args[3]), float(args[5]), np.asarray(out[7]), np.asarray(out[8])))
        return out

    monkeypatch.setattr(pl.rti, "prepare", recording)
    assert pl.sample(0.0, x_bp, None)[3] == 0
    assert pl.plan_t == pytest.approx(pl.ts, abs=1e-15)
    times = [0.0, 0.02, 0.05, 0.06, 0.1]  # 0.02, 0.03, 0.01, 0.04 s apart: shifts 0.267, 0.4, 0.133, 0.533 nodes
    for before, t in zip(times, times[1:]):
        X, W, plan_t = pl.X.copy(), pl.W.copy(), pl.plan_t
        seen.clear()
        assert pl.sample(t, x_bp, pl.c[:nv].copy())[3] == 0
        (given, shift, Xg, Wg), = seen  # one real-time iteration a sample
        assert np.array_equal(given, X)
        assert shift == pytest.approx((t + pl.ts - plan_t) / pl.dt_node, abs=1e-12)
        assert shift == pytest.approx((t - before) / 0.075, abs=1e-12), (t, shift)
        assert np.abs(Xg - _shifted(o, X, shift, True)).max() <= 1e-12, t
        assert np.abs(Wg - _shifted(o, W, shift, False)).max() <= 1e-12, t
        assert pl.plan_t == pytest.approx(t + pl.ts, abs=1e-15)


# ----------------------------------------------------------------------------- the cone
CONE = 20.0  # degrees: a horizontal acceleration above g tan(20 deg) = 3.6 m/s^2 needs the tensions tilted past it


def _angles(o, X, p) -> np.ndarray:
    """Degrees between each desired tension and e3, on the plan's nodes 1 .. K-1 (node 0 is the state in force,
    node K has no path constraint)."""
    out = []
    for k in range(1, o.settings.nodes):
        mu = np.asarray(o.tensions(X[:o.command.start, k], X[o.command, k], p)).reshape(o.n, 3)
        out.append(np.degrees(np.arccos(mu[:, 2] / np.linalg.norm(mu, axis=1))))
    return np.array(out)


def test_a_plan_driven_against_the_cone_lies_on_its_edge():
    """[mpc] cone = 20 (degrees) and a reference 3 m sideways from a plate at rest: the converged plan (ipopt on
    the run's OCP, exact to 1e-8) tilts every tension it can to the cone's edge, at 20 degrees from e3 and never
    beyond; the run's real-time iteration, started there, stays on that plan and that edge."""
    from cablesus.mpc.ipopt import build_ipopt
    from cablesus.mpc.ocp import build_ocp
    from cablesus.mpc.rti import build_rti

    sc = config.from_document(_doc(target=(3.0, 0.0, 0.0), cone=CONE))
    s = planner.solver_settings(sc)
    assert s.cone_deg == CONE
    o = build_ocp(sc.n, s, sc.p)
    x_bp = sc.x0[:sc.layouts.x_bp.size]
    ref = planner.reference_nodes(sc, s.dt_node * np.arange(s.nodes + 1))
    X0, W0 = build_rti(sc.n, ocp=o, compile=False).initial_guess(x_bp)
    best = build_ipopt(o).solve(x_bp, sc.p, ref, X0, W0)
    assert best.success, best.status
    assert np.abs(best.W[o.nc:]).max() <= 1e-6  # no slack: the plan meets its constraints, the cone among them
    ang = _angles(o, best.X, sc.p)
    edge = np.abs(ang - CONE) <= 1e-4
    assert ang.max() <= CONE + 1e-4, ang.max()
    assert edge.sum() >= 30, (edge.sum(), ang)  # most of the first 12 nodes' 36 tensions: the cone binds
    assert edge[:8].all(), ang[:8]
    # the real-time iteration (the run's damping, each QP to 1e-9 as in tests/test_mpc.py's paper_rti: at the run's
    # 1e-4 it stops on its central path, off the fixed point in the flat directions) from the converged plan: a
    # fixed point of it, so it stays there
    tight = dataclasses.replace(s, qp_options={"hpipm": {f"res_{r}_max": 1e-9 for r in "gbdm"}})
    rti = build_rti(sc.n, tight, sc.p, compile=False)
    X, W, duals = best.X, best.W, None
    for _ in range(3):
        r = rti.step(x_bp, sc.p, ref, X, W, shift=0.0, duals=duals)
        X, W, duals = r.X, r.W, r.duals
    assert r.step_norm <= 1e-4 and np.abs(X - best.X).max() <= 1e-3, (r.step_norm, np.abs(X - best.X).max())
    ang = _angles(o, X, sc.p)
    assert ang.max() <= CONE + 1e-3 and (np.abs(ang[:8] - CONE) <= 1e-3).all(), ang[:8]
