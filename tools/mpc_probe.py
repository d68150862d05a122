"""Measure the RTI MPC of ``cablesus.mpc.ocp`` in closed loop and its solve times; compare with ipopt.

The plant is the plan's own model (what the inner loops realize when the cables carry the desired tensions:
the ideal-PFL ball-plate system and its command, which moves at the rate the plan chose for its first node),
integrated by RK4 at 1 ms; the MPC samples at 50 Hz.  Runs:

* hold3:     N = 3, the paper's initial ball-plate state (plate vertical, spinning, ball 1.4 m off), held
             at the origin for 20 s;
* transport: N = 3, from hover at rest, a minimum-jerk move of (5, 2, 0) m in 8 s, then hold (12 s);
* hold4:     N = 4, the same initial state as hold3, 20 s;
* ipopt:     the converged baseline on the same OCP, at the initial state (cold) and along the transport
             (warm started from the RTI plan), with the RTI plan's cost for comparison.

Usage: ``.venv/bin/python tools/mpc_probe.py [--runs hold3,transport,hold4,ipopt,osqp] [--nodes K]
[--dt-node DT] [--t-hold 20]``.  Prints one table; every time is wall time on this machine.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cablesus.layout import layouts  # noqa: E402
from cablesus.mpc import ipopt as mpc_ipopt  # noqa: E402
from cablesus.mpc import model as mpc_model  # noqa: E402
from cablesus.mpc import ocp as mpc  # noqa: E402
from cablesus.mpc import rti as mpc_rti  # noqa: E402

TS = 0.02


def paper_initial(n: int) -> np.ndarray:
    """The paper's ball-plate initial state (cablesus.scenario.initial.INITIAL), plate at the origin."""
    from cablesus.scenario.initial import INITIAL

    return layouts(n).x_bp.pack(o_p=np.zeros(3), v_p=np.zeros(3), R_p=np.array(INITIAL["R_p"], float),
                                W_p=INITIAL["W_p"], r_b=INITIAL["r_b"], v_b=INITIAL["v_b"])


def min_jerk(t: np.ndarray, goal: np.ndarray, T: float) -> np.ndarray:
    """[o; v; a] (9 x len(t)) of the minimum-jerk move from 0 to goal in T, held after."""
    s = np.clip(np.asarray(t, float) / T, 0, 1)
    pos = 10 * s**3 - 15 * s**4 + 6 * s**5
    vel = (30 * s**2 - 60 * s**3 + 30 * s**4) / T
    acc = (60 * s - 180 * s**2 + 120 * s**3) / T**2
    inside = (np.asarray(t) < T) & (np.asarray(t) >= 0)
    vel, acc = vel * inside, acc * inside
    g = np.asarray(goal, float).reshape(3, 1)
    return np.vstack([g * pos, g * vel, g * acc])


def reorthonormalize(x: np.ndarray, n: int) -> np.ndarray:
    sl = layouts(n).x_bp.slice("R_p")
    U, _, Vt = np.linalg.svd(x[sl].reshape(3, 3))
    x = x.copy()
    x[sl] = (U @ Vt).reshape(-1)
    return x


def tilt_deg(x: np.ndarray, n: int) -> float:
    R = x[layouts(n).x_bp.slice("R_p")].reshape(3, 3)
    return float(np.degrees(np.arccos(np.clip(R[2, 2], -1, 1))))


def closed_loop(name: str, n: int, x0: np.ndarray, ref_of_t, t_end: float, settings: mpc.MPCSettings,
                init: str = "rti", rti: mpc_rti.RTI | None = None) -> dict:
    p = mpc.default_parameters(n)
    if rti is None:
        t = time.perf_counter()
        rti = mpc_rti.build_rti(n, settings, p)
        build = time.perf_counter() - t
    else:
        build = 0.0
    s = rti.ocp.settings
    K = s.nodes
    plant = mpc_model.command_step(n, TS, substeps=int(round(TS / 1e-3)))  # RK4 at 1 ms, the command ramping
    lay = layouts(n).x_bp
    node_t = np.arange(K + 1) * s.dt_node
    X, W = rti.initial_guess(x0)
    x = X[:, 0].copy()  # the plan's state: x_bp and the command (at rest: c = 0)
    nc = rti.ocp.nc
    duals = None  # the QP's multipliers, passed from each RTI to the next (the OSQP run's warm start)
    t_init = time.perf_counter()
    if init == "ipopt":
        res = mpc_ipopt.build_ipopt(rti.ocp).solve(x, p, ref_of_t(node_t), X, W)
        X, W = res.X, res.W
    else:
        for _ in range(5):  # a few iterations at the first sample, not timed as samples
            r = rti.step(x, p, ref_of_t(node_t), X, W, shift=0.0, duals=duals)
            X, W, duals = r.X, r.W, r.duals
    t_init = time.perf_counter() - t_init
    steps = int(round(t_end / TS))
    times, iters, fails, viol, rb_max, mu_min, mu_max, cone_max = [], [], 0, 0.0, 0.0, np.inf, 0.0, 0.0
    bad_samples, last_bad = 0, np.nan
    shift = 0.0  # the first sample reuses the initial plan as it is
    log = []
    for k in range(steps):
        t = k * TS
        ref = ref_of_t(t + node_t)
        t0 = time.perf_counter()
        r = rti.step(x, p, ref, X, W, shift=shift, duals=duals)
        duals = r.duals
        times.append(time.perf_counter() - t0)
        shift = TS / s.dt_node
        iters.append(r.qp_iter)
        if not r.success or not np.all(np.isfinite(r.w0)):
            fails += 1
        if not np.all(np.isfinite(r.w0)):
            break
        X, W = r.X, r.W
        viol = max(viol, float(rti.violation(r.X, r.W, p)))
        mu = np.asarray(rti.ocp.tensions(x[:lay.size], r.X[rti.ocp.command, 0], p)).reshape(n, 3)
        nm = np.linalg.norm(mu, axis=1)
        mu_min, mu_max = min(mu_min, nm.min()), max(mu_max, nm.max())
        cone_now = float(np.degrees(np.arccos(np.clip(mu[:, 2] / nm, -1, 1))).max())
        cone_max = max(cone_max, cone_now)
        bad = (cone_now > s.cone_deg + 0.5 or nm.min() < s.tension_min - 0.05 or nm.max() > s.tension_max + 0.05)
        if bad:
            bad_samples += 1
            last_bad = t
        x = reorthonormalize(np.array(plant(x, r.w0[:nc] * TS / s.dt_node, p)).ravel(), n)
        rb_max = max(rb_max, float(np.linalg.norm(x[lay.slice("r_b")])))
        log.append((t + TS, x.copy()))
    tf = steps * TS
    ref_f = ref_of_t(np.array([tf]))[:, 0]
    ms = np.array(times) * 1e3
    return {
        "run": name, "n": n, "nodes": K, "dt_node": s.dt_node, "qp": s.qp_solver, "build_s": build,
        "init_s": t_init, "samples": len(times), "median_ms": float(np.median(ms)),
        "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max()), "qp_iter_med": float(np.median(iters)),
        "qp_iter_max": int(max(iters)), "qp_fail": fails, "max_viol": viol, "mu_min": mu_min, "mu_max": mu_max,
        "cone_max_deg": cone_max, "bad_mu_samples": bad_samples, "last_bad_t": last_bad,
        "rb_max_after_1s": max((float(np.linalg.norm(xx[lay.slice("r_b")])) for tt, xx in log if tt >= 1.0),
                               default=np.nan),
        "rb_max": rb_max, "final_rb": float(np.linalg.norm(x[lay.slice("r_b")])), "final_tilt_deg": tilt_deg(x, n),
        "final_pos_err": float(np.linalg.norm(x[lay.slice("o_p")] - ref_f[0:3])),
        "final_speed": float(np.linalg.norm(x[lay.slice("v_p")])), "t_end": tf, "log": log, "rti": rti,
    }


def plan_cost(ocp: mpc.OCP, p, ref, X, W) -> float:
    K = ocp.settings.nodes
    J = sum(0.5 * float(ca.sumsqr(ocp.residual(X[:, k], W[:, k], ref[:, k]))) for k in range(K))
    return J + 0.5 * float(ca.sumsqr(ocp.terminal(X[:, K], ref[:, K])))


def plan_defect(ocp: mpc.OCP, p, X, W) -> float:
    K = ocp.settings.nodes
    return max(float(np.abs(np.array(ocp.step(X[:, k], W[:, k], p)).ravel() - X[:, k + 1]).max()) for k in range(K))


def ipopt_compare(settings: mpc.MPCSettings, transport_run: dict | None) -> list[dict]:
    n = 3
    p = mpc.default_parameters(n)
    ocp = mpc.build_ocp(n, settings, p)
    ip = mpc_ipopt.build_ipopt(ocp)
    rti = mpc_rti.build_rti(n, ocp=ocp)
    K = settings.nodes
    out = []
    # cold, at the paper's initial state
    x0 = paper_initial(n)
    X, W = rti.initial_guess(x0)
    ref = np.zeros((mpc.REF_SIZE, K + 1))
    t = time.perf_counter()
    res = ip.solve(x0, p, ref, X, W)
    out.append({"case": "initial state, cold", "ipopt_ms": (time.perf_counter() - t) * 1e3, "iters": res.iterations,
                "status": res.status, "ipopt_cost": res.cost, "rti_cost": np.nan})
    # warm, along the transport: from the RTI plan at that sample
    if transport_run is not None:
        node_t = np.arange(K + 1) * settings.dt_node
        goal = np.array([5.0, 2.0, 0.0])
        for tt in (2.0, 4.0, 6.0):
            idx = int(round(tt / TS)) - 1
            x = transport_run["log"][idx][1]
            ref = min_jerk(tt + node_t, goal, 8.0)
            Xg, Wg = rti.initial_guess(x)
            r = duals = None
            for _ in range(30):  # RTI iterated to convergence at this state gives the plan it tracks
                r = rti.step(x, p, ref, Xg, Wg, shift=0.0, duals=duals)
                Xg, Wg, duals = r.X, r.W, r.duals
            rti_cost = plan_cost(ocp, p, ref, Xg, Wg)
            t = time.perf_counter()
            res = ip.solve(x, p, ref, Xg, Wg)
            ms = (time.perf_counter() - t) * 1e3
            t = time.perf_counter()
            res_cold = ip.solve(x, p, ref, *rti.initial_guess(x))
            ms_cold = (time.perf_counter() - t) * 1e3
            out.append({"case": f"transport t={tt:g}s, warm (RTI plan)", "ipopt_ms": ms, "iters": res.iterations,
                        "status": res.status, "ipopt_cost": res.cost, "rti_cost": rti_cost,
                        "rti_step_norm": r.step_norm, "rti_defect": plan_defect(ocp, p, Xg, Wg)})
            out.append({"case": f"transport t={tt:g}s, cold", "ipopt_ms": ms_cold, "iters": res_cold.iterations,
                        "status": res_cold.status, "ipopt_cost": res_cold.cost, "rti_cost": np.nan})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default="hold3,transport,hold4,ipopt")
    ap.add_argument("--nodes", type=int, default=mpc.MPCSettings.nodes)
    ap.add_argument("--dt-node", type=float, default=mpc.MPCSettings.dt_node)
    ap.add_argument("--t-hold", type=float, default=20.0)
    ap.add_argument("--t-transport", type=float, default=12.0)
    ap.add_argument("--init", default="rti", choices=["rti", "ipopt"])
    ap.add_argument("--lm-w", type=float, default=mpc.MPCSettings.lm_w)
    ap.add_argument("--lm-x", type=float, default=mpc.MPCSettings.lm_x)
    args = ap.parse_args(argv)
    runs = args.runs.split(",")
    s = mpc.MPCSettings(nodes=args.nodes, dt_node=args.dt_node, lm_w=args.lm_w, lm_x=args.lm_x)
    print(f"settings: nodes={s.nodes} dt_node={s.dt_node} horizon={s.horizon:.2f}s lm_w={s.lm_w} lm_x={s.lm_x} "
          f"qp={s.qp_solver} "
          f"{mpc.DEFAULT_HPIPM['hpipm']}", flush=True)
    results, transport = [], None
    zero = lambda t: np.zeros((mpc.REF_SIZE, np.size(t)))  # noqa: E731
    goal = np.array([5.0, 2.0, 0.0])
    if "hold3" in runs:
        results.append(closed_loop("hold N=3", 3, paper_initial(3), zero, args.t_hold, s, args.init))
    if "transport" in runs or "ipopt" in runs:
        transport = closed_loop("transport N=3", 3, mpc_model.hover_state(3), lambda t: min_jerk(t, goal, 8.0),
                                args.t_transport, s, args.init)
        results.append(transport)
    if "osqp" in runs:
        so = replace(s, qp_solver="osqp")
        results.append(closed_loop("transport N=3 osqp", 3, mpc_model.hover_state(3), lambda t: min_jerk(t, goal, 8.0),
                                   4.0, so, args.init))
    if "hold4" in runs:
        results.append(closed_loop("hold N=4", 4, paper_initial(4), zero, args.t_hold, s, args.init))
    cols = ["run", "qp", "samples", "median_ms", "p99_ms", "max_ms", "qp_iter_med", "qp_iter_max", "qp_fail",
            "max_viol", "mu_min", "mu_max", "cone_max_deg", "bad_mu_samples", "last_bad_t", "rb_max", "rb_max_after_1s",
            "final_rb",
            "final_tilt_deg", "final_pos_err", "final_speed", "build_s", "init_s"]
    print("\nclosed loop (plant = the plan's model, RK4 1 ms; MPC at 50 Hz, the command ramping)")
    for r in results:
        print("  " + "  ".join(f"{c}={_fmt(r[c])}" for c in cols))
    if "ipopt" in runs:
        print("\nipopt baseline on the same OCP (converged, tol 1e-8)")
        for row in ipopt_compare(s, transport):
            print("  " + "  ".join(f"{k}={_fmt(v)}" for k, v in row.items()))
    return 0


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


if __name__ == "__main__":
    raise SystemExit(main())
