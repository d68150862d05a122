"""What ``cablesus simulate`` says of a finished run: how it ended, where the plate is, the worst margins."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from cablesus.output.readouts import constraint_drift, regulation_errors, saturated_fraction
from cablesus.scenario.config import Loaded

if TYPE_CHECKING:
    from cablesus.run.simulate import Trajectory


def run_summary(traj: Trajectory, sig: dict[str, np.ndarray], sc: Loaded, wall: float) -> list[str]:
    """The summary lines: the stop, the final errors (attitude, ball, height), drift, tension, clearance,
    the rotors' saturation, the predictive controller's tracking and solve times, and the integration's
    speed."""
    if len(traj.t) == 0:
        return ["no state recorded"]
    xs = sc.layouts.x.unpack(traj.x[-1])
    ang, rb, hz = (float(v) for v in regulation_errors(traj.x[-1], sc.z_d))
    lines = [f"{'complete' if traj.complete else 'PARTIAL'}: {traj.stop_reason}; "
             f"t = {traj.t[-1]:.4g} s of {sc.settings.t_final:g} s",
             f"final: plate attitude error {ang:.3g} deg, |r_b| {rb:.3g} m, height error {hz:.3g} m, "
             f"horizontal velocity ({xs['v_p'][0]:.4g}, {xs['v_p'][1]:.4g}) m/s"]
    T = sig["cable_tension"]
    j, i = np.unravel_index(np.argmin(T), T.shape)
    lines.append(f"worst constraint drift {constraint_drift(traj.x):.2e}; min cable tension "
                 f"{T[j, i]:.4g} N (cable {i}, t = {traj.t[j]:.3f} s)")
    d = sig["min_quad_distance"]
    jd = int(np.argmin(d))
    lines.append(f"{sc.n} quadrotors; closest two {d[jd]:.3f} m apart (t = {traj.t[jd]:.3f} s; "
                 f"simulation.clearance = {sc.settings.clearance:g} m)")
    if "saturated" in sig:
        lines.append(rotor_line(traj.t, sig, sc))
    if traj.mpc is not None:
        err = np.linalg.norm(xs["o_p"] - traj.reference[-1])
        ms = traj.mpc.solve_time * 1e3
        lines.append(f"MPC: final position error {err:.3g} m (reference {np.round(traj.reference[-1], 4).tolist()}); "
                     f"{len(ms)} solves, median {np.median(ms):.2f} ms, "
                     f"99th percentile {np.percentile(ms, 99):.2f} ms; "
                     f"{int((traj.mpc.status != 0).sum())} failed (fallback)")
    simulated = traj.t[-1]
    lines.append(f"integration ({sc.settings.integrator}): {traj.wall_s:.3f} s wall, real-time factor "
                 f"{simulated / traj.wall_s if traj.wall_s > 0 else float('inf'):.3g}; whole run {wall:.2f} s")
    return lines


def rotor_line(t: np.ndarray, sig: dict[str, np.ndarray], sc: Loaded) -> str:
    """A run with rotors: how much of the time some quadrotor was saturated (and after the first second), the
    largest shortfall, and the thrusts' range against the rotors' bounds."""
    ps = sc.layouts.p.unpack(sc.p)
    lo = min(float(ps[f"thrust_min_{i}"][0]) for i in sc.layouts.quadrotors())
    hi = max(float(ps[f"thrust_max_{i}"][0]) for i in sc.layouts.quadrotors())
    f, short = sig["rotor_thrust"], sig["shortfall"]
    j, i = np.unravel_index(np.argmax(short), short.shape)
    later = f" ({100 * saturated_fraction(t, sig['saturated'], after=1.0):.3g} % after 1 s)" if t[-1] > 1 else ""
    return (f"rotors: saturated {100 * saturated_fraction(t, sig['saturated']):.3g} % of the time{later}; "
            "largest shortfall "
            f"{short[j, i]:.3g} N (quadrotor {i}, t = {t[j]:.3f} s); thrusts {f.min():.3g} to {f.max():.3g} N "
            f"(the rotors' range [{lo:g}, {hi:g}] N)")
