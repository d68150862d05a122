"""Running a batch of sweep runs: prepare each run's scenarios, integrate it, classify and summarize it."""

from __future__ import annotations

import copy
import time
from typing import Any

import numpy as np

from cablesus.layout import for_state
from cablesus.output.events import EventKind
from cablesus.output.readouts import regulation_errors, target_height
from cablesus.run import integrators
from cablesus.scenario import config
from cablesus.scenario.values import ScenarioError
from cablesus.sweep.keys import set_key
from cablesus.sweep.sampling import sample_table
from cablesus.sweep.spec import SweepSpec
from cablesus.sweep.status import RunStatus, failure_kind


def prepare(spec: SweepSpec, values: np.ndarray) -> tuple[config.Loaded, np.ndarray]:
    """The controller's scenario and the plant's parameters for one row of sampled values."""
    nominal, plant = copy.deepcopy(spec.base), copy.deepcopy(spec.base)
    for ax, v in zip(spec.axes, values):
        set_key(plant, ax.key, v)
        if ax.target == "both":
            set_key(nominal, ax.key, v)
    sc = config.from_document(nominal)
    if all(ax.target == "both" for ax in spec.axes):  # no mismatch: the plant is the controller's scenario
        return sc, sc.p
    return sc, config.from_document(plant).p


def _errors(x: np.ndarray, z_d: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The tolerances' errors: attitude [deg], |r_b| and |height error| of states (one row each)."""
    ang, rb, hz = regulation_errors(x, z_d)
    return ang, rb, np.abs(hz)


def run_one(spec: SweepSpec, sc: config.Loaded, p_plant: np.ndarray) -> dict[str, Any]:
    """Integrate one run with the simulator's runner (cablesus.run.segments) and summarize it (status, errors,
    tensions)."""
    from cablesus.model import loader
    from cablesus.run import segments, simulate

    t0 = time.perf_counter()
    if (sc.settings.cable_model == "slack" or sc.control.kind == "mpc" or sc.rotors
            or sc.settings.integrator not in integrators.COMPILED):
        return _run_one_simulated(spec, sc, p_plant, t0)
    mismatch = not np.array_equal(p_plant, sc.p)
    name = "closed_loop_mismatch_signals" if mismatch else "closed_loop_signals"
    inputs = (p_plant, sc.p, sc.k) if mismatch else (sc.p, sc.k)
    res = segments.run(segments.Loop(name, inputs, sc.layouts.x), sc.x0, sc.settings.driver(),
                       method=sc.settings.integrator, family=sc.family)
    f = loader.load(name, family=sc.family).map(len(res.t))
    out = f.call(dict(zip(["x", "p_plant", "p_nominal", "k"] if mismatch else ["x", "p", "k"], [res.x.T, *inputs])))
    T, min_mu = np.asarray(out["cable_tension"]), np.asarray(out["min_mu"]).ravel()
    x_end, z_d = res.x[-1], sc.z_d
    ang, rb, hz = _errors(res.x, z_d)
    tol = spec.tolerances
    outside = (ang > tol["attitude_deg"]) | (rb > tol["r_b"]) | (hz > tol["height"])
    settle = float(res.t[np.nonzero(outside)[0][-1]]) if outside.any() else 0.0
    kind = failure_kind(res.status)
    stop = simulate.stop_line(res, sc, sc.layouts.x)
    return {"x": x_end, "t": float(res.t[-1]), "k": sc.k, "min_T": float(T.min()), "max_T": float(T.max()),
            "min_mu": float(min_mu.min()), "settle": settle, "stop": stop, "kind": kind, "steps": res.n_accept,
            "t0": t0}


def _run_one_simulated(spec: SweepSpec, sc: config.Loaded, p_plant: np.ndarray, t0: float) -> dict[str, Any]:
    """A run through simulate.run: the slack-cable model (its time spent slack and its impacts too), the
    predictive controller (its final position error too) or rotors."""
    from cablesus.run import simulate

    if not np.array_equal(p_plant, sc.p):
        what = ("the slack cable model" if sc.settings.cable_model == "slack" else "the predictive controller"
                if sc.control.kind == "mpc" else "a team with [quadrotor.rotors]" if sc.rotors
                else f"simulation.integrator = {sc.settings.integrator!r}")
        raise ScenarioError("sweep.mismatch", f"{what} takes no model mismatch yet")
    traj = simulate.run(sc)
    T = traj.cables["cable_tension"] if traj.cables is not None else simulate.signals(traj, sc)["cable_tension"]
    z_d = sc.z_d
    ang, rb, hz = _errors(traj.x, z_d)
    tol = spec.tolerances
    outside = (ang > tol["attitude_deg"]) | (rb > tol["r_b"]) | (hz > tol["height"])
    pos = float("nan")
    if traj.reference is not None:
        err = np.linalg.norm(sc.layouts.x.unpack(traj.x)["o_p"] - traj.reference, axis=1)
        outside |= err > tol["position"]
        pos = float(err[-1])
    reason = traj.stop_reason if not traj.complete else ""
    kind = failure_kind(traj.status)
    out = {"x": traj.x[-1], "t": float(traj.t[-1]), "k": sc.k, "min_T": float(T.min()), "max_T": float(T.max()),
           "min_mu": float("nan"), "settle": float(traj.t[np.nonzero(outside)[0][-1]]) if outside.any() else 0.0,
           "stop": reason, "kind": kind, "steps": traj.n_accept, "t0": t0, "position_error": pos}
    if traj.cables is not None:
        slack_rows = ~traj.cables["cable_taut"].all(axis=1)
        dt = np.diff(traj.t, append=traj.t[-1])
        out.update(slack_time=float(dt[slack_rows].sum()), impacts=sum(e.kind == EventKind.IMPACT for e in traj.events))
    if sc.rotors:
        out["saturated_time"] = saturated_time(traj, sc)
    return out


def saturated_time(traj, sc: config.Loaded) -> float:
    """The seconds of a run with rotors during which some quadrotor's rotors saturate (``saturated``: the
    command is not the demand), each record standing for the interval up to the next."""
    from cablesus.run import simulate

    sat = simulate.signals(traj, sc)["saturated"].any(axis=1)
    dt = np.diff(traj.t, append=traj.t[-1])
    return float(dt[sat].sum())


def run_batch(spec_dict: dict[str, Any], run_ids: list[int], threads: int = 1) -> list[dict[str, Any]]:
    """Integrate the given runs, each with its own steps, on ``threads`` threads; one summary row each.

    The driver releases the GIL, so the threads run in parallel; a run's row
    does not depend on its batch or thread (Dask workers give the same rows).
    """
    from concurrent.futures import ThreadPoolExecutor

    spec = SweepSpec.from_dict(spec_dict)
    table = sample_table(spec)
    rows: dict[int, dict[str, Any]] = {}
    todo = []
    for rid in run_ids:
        row: dict[str, Any] = {"run_id": rid, **{a.column: float(table[rid, j]) for j, a in enumerate(spec.axes)}}
        try:
            sc, p_plant = prepare(spec, table[rid])
        except ScenarioError as exc:
            row.update(status=RunStatus.INVALID.value, message=str(exc))
        else:
            todo.append((rid, sc, p_plant))
        rows[rid] = row
    with ThreadPoolExecutor(max(1, min(threads, len(todo) or 1))) as pool:
        done = pool.map(lambda job: (job[0], run_one(spec, job[1], job[2])), todo)
        for rid, r in done:
            rows[rid].update(_summary(r, spec))
    return [rows[rid] for rid in run_ids]


def _summary(r: dict[str, Any], spec: SweepSpec) -> dict[str, Any]:
    lay = for_state(len(r["x"]))
    ang, rb, hz = (float(v) for v in _errors(r["x"], target_height(r["k"])))
    tol = spec.tolerances
    pos = r.get("position_error", float("nan"))  # the predictive controller holds a position: so must the run
    converged = ((not r["kind"]) and ang <= tol["attitude_deg"] and rb <= tol["r_b"] and hz <= tol["height"]
                 and not pos > tol["position"])
    pushing = r["min_T"] < 0  # a rigid cable pushed (the slack-cable model's tensions are never negative)
    if r["kind"]:
        status = RunStatus(r["kind"])
    elif not converged:
        status = RunStatus.NOT_CONVERGED
    else:
        status = RunStatus.PUSHING if pushing else RunStatus.CONVERGED
    return {"status": status.value, "converged": bool(converged), "pushing": bool(pushing), "t_end": r["t"],
            "final_attitude_deg": ang, "final_r_b": rb, "final_height_error": hz,
            "final_vx": float(r["x"][lay.x.slice("v_p")][0]), "final_vy": float(r["x"][lay.x.slice("v_p")][1]),
            "settle_time": r["settle"] if converged else float("nan"),
            "min_tension": r["min_T"], "max_tension": r["max_T"], "min_mu": r["min_mu"],
            "steps": r["steps"], "wall_s": time.perf_counter() - r["t0"], "message": r["stop"],
            "slack_time": r.get("slack_time", 0.0), "impacts": r.get("impacts", 0), "final_position_error": pos,
            "saturated_time": r.get("saturated_time", float("nan"))}
