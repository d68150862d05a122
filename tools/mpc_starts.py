"""Run the predictive controller from issue 24's starts and count the holds (docs/vehicles.md, "The planner from
anywhere").

Kinds of start (``kind``), each with its own seeds (the plate's tilt about a random horizontal axis, a random
yaw, a random spin, the ball at a random bearing; the team hovering with every cable vertical and still, each
quadrotor level and at rest, or with ``--quads commanded`` along its command, the attitude the controller would
ask of it):

* ``practical``: tilt 10-60 deg, spin up to 1.5 rad/s, the ball within 0.12 m;
* ``violent``:   tilt 45-100 deg, spin 1-2.5 rad/s, the ball 0.2-1.2 m out;
* ``paper``:     the paper's printed start (its cables q_1 = q_2, 80 deg off their commands), one run;
* ``grid``:      docs/sweeps/mpc_ball_grid.toml's 25 ball starts (the paper's plate, cables "commanded").

A hold (issue 24): at t_final |r_b| <= 0.01 m, the plate's attitude <= 1 deg (its whole rotation, yaw
included), |o_p - o_d| <= 0.05 m, |v_p| <= 0.02 m/s, and the run complete.

Usage: ``.venv/bin/python tools/mpc_starts.py practical [--cable slack|rigid] [--quads level|commanded]
[--t-final 12] [--seeds 0-11] [--scenario base.toml] [--model command|thrust]`` (``--scenario``: a scenario whose
tables the starts override, e.g. a realistic team's; ``--model``: its [mpc] model).
Prints one line per run and the count, with the solve times (wall, ms) of every sample but the first.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cablesus.layout import rotation_angle_deg  # noqa: E402
from cablesus.run import simulate  # noqa: E402
from cablesus.scenario.config import from_document  # noqa: E402
from cablesus.scenario.values import read_toml  # noqa: E402

RANGES = {"practical": ((10, 60), (0.0, 1.5), (0.0, 0.12)), "violent": ((45, 100), (1.0, 2.5), (0.2, 1.2))}
"""kind -> (tilt deg, spin rad/s, ball m), each drawn uniformly."""
SEED_BASE = {"practical": 24, "violent": 1024}
HOLD = {"r_b": 0.01, "attitude_deg": 1.0, "position": 0.05, "speed": 0.02}


def rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


QUADS = ("level", "commanded")
"""How the hovering team's quadrotors start: level and at rest (R_i = I, W_i = 0: a team that hovers), or
each along its command (R_i "commanded", e_R = 0: a state the controller prepared)."""


def random_start(kind: str, seed: int, n: int, quads: str = "level") -> tuple[dict, str]:
    """The [initial] table of one start (its quadrotors as ``quads`` says, one of ``QUADS``), and a line
    describing it."""
    if quads not in QUADS:
        raise ValueError(f"quads must be one of {QUADS}, not {quads!r}")
    rng = np.random.default_rng(SEED_BASE[kind] + seed)
    (t0, t1), (w0, w1), (b0, b1) = RANGES[kind]
    tilt, azimuth, yaw = np.radians(rng.uniform(t0, t1)), rng.uniform(0, 2 * np.pi), rng.uniform(-np.pi, np.pi)
    R = rotation([np.cos(azimuth), np.sin(azimuth), 0.0], tilt) @ rotation([0.0, 0.0, 1.0], yaw)
    spin = rng.normal(size=3)
    spin *= rng.uniform(w0, w1) / np.linalg.norm(spin)
    bearing = rng.uniform(0, 2 * np.pi)
    ball = rng.uniform(b0, b1) * np.array([np.cos(bearing), np.sin(bearing)])
    initial = {"R_p": R.tolist(), "W_p": spin.tolist(), "r_b": ball.tolist(), "v_b": [0.0, 0.0]}
    for i in range(n):
        initial[f"q_{i}"], initial[f"w_{i}"] = [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]
        if quads == "level":
            initial[f"R_{i}"], initial[f"W_{i}"] = np.eye(3).tolist(), [0.0, 0.0, 0.0]
    return initial, (f"tilt {np.degrees(tilt):5.1f} deg, spin {np.linalg.norm(spin):4.2f} rad/s, "
                     f"ball {np.linalg.norm(ball):4.2f} m")


def starts(kind: str, seeds: range, n: int, quads: str = "level") -> list[tuple[dict, str]]:
    if kind == "paper":
        return [({}, "the paper's printed start")]
    if kind == "grid":
        g = np.linspace(-1.0, 1.0, 5)
        grid = [({**{f"q_{i}": "commanded" for i in range(n)}, "r_b": [float(a), float(b)]},
                 f"r_b(0) = ({a:+.1f}, {b:+.1f}) m") for a in g for b in g]
        return [grid[j] for j in seeds if j < len(grid)]
    return [random_start(kind, j, n, quads) for j in seeds]


def document(base: dict, initial: dict, cable: str, t_final: float) -> dict:
    doc = {key: (dict(val) if isinstance(val, dict) else val) for key, val in base.items()}
    doc.setdefault("controller", {"kind": "mpc"})
    doc.setdefault("reference", {"position": [0.0, 0.0, 0.0]})
    doc["initial"] = {**doc.get("initial", {}), **initial}
    doc["simulation"] = {**doc.get("simulation", {}), "t_final": t_final, "cable_model": cable}
    return doc


def held(traj: simulate.Trajectory, sc) -> tuple[bool, dict[str, float]]:
    """Whether the run holds (``HOLD``) at its end, and the four figures."""
    v = sc.layouts.x.unpack(traj.x[-1])
    ref = sc.control.reference.at(traj.t[-1])[0][0]
    figures = {"r_b": float(np.linalg.norm(v["r_b"])), "attitude_deg": float(rotation_angle_deg(v["R_p"])),
               "position": float(np.linalg.norm(v["o_p"] - ref)), "speed": float(np.linalg.norm(v["v_p"]))}
    return traj.complete and all(figures[k] <= HOLD[k] for k in HOLD), figures


def saturated_after(traj: simulate.Trajectory, sc, after: float = 1.0) -> float:
    """The percentage of the time after ``after`` seconds in which any quadrotor's rotors saturate (the records'
    intervals weighted by their length)."""
    t = traj.t
    sat = simulate.signals(traj, sc)["saturated"].any(axis=1)
    dt = np.diff(t, append=t[-1])
    late = t >= after
    total = dt[late].sum()
    return float(100.0 * (dt * sat)[late].sum() / total) if total > 0 else 0.0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("kind", choices=["practical", "violent", "paper", "grid"])
    ap.add_argument("--cable", default="slack", choices=["slack", "rigid"])
    ap.add_argument("--quads", default="level", choices=QUADS,
                    help="the hovering team's quadrotors: level and at rest (default), or along their commands; "
                         "practical and violent only (the paper's start and the grid keep their own)")
    ap.add_argument("--t-final", type=float, default=None, help="default: 12 s (20 s for the paper's, 8 for the grid)")
    ap.add_argument("--seeds", default=None, help="a-b (default: 0-11; the grid 0-24)")
    ap.add_argument("--scenario", default=None, help="a base scenario (its tables, the start's [initial] on top)")
    ap.add_argument("--model", default=None, choices=["command", "thrust"],
                    help="the plan's model ([mpc] model; default: the scenario's)")
    args = ap.parse_args(argv)
    base = read_toml(args.scenario) if args.scenario else {}
    if args.model:
        base["mpc"] = {**base.get("mpc", {}), "model": args.model}
    n = len(base.get("quadrotor", [])) or 3
    lo, hi = (int(s) for s in (args.seeds or ("0-24" if args.kind == "grid" else "0-11")).split("-"))
    t_final = args.t_final or {"paper": 20.0, "grid": 8.0}.get(args.kind, 12.0)
    count, solves, runs = 0, [], starts(args.kind, range(lo, hi + 1), n, args.quads)
    for j, (initial, what) in enumerate(runs):
        sc = from_document(document(base, initial, args.cable, t_final))
        t0 = time.perf_counter()
        traj = simulate.run(sc)
        ok, f = held(traj, sc)
        count += ok
        ms = traj.mpc.solve_time[1:] * 1e3
        solves.append(ms)
        sat = f"; saturated {saturated_after(traj, sc):.1f} % of the time after 1 s" if sc.rotors else ""
        median = f"{np.median(ms):.2f} ms" if ms.size else "-"
        print(f"{j:2d} {what}: {'held' if ok else 'not held'}; {traj.stop_reason}; |r_b| {f['r_b']:.2g} m, "
              f"attitude {f['attitude_deg']:.2g} deg, |o_p - o_d| {f['position']:.2g} m, |v_p| {f['speed']:.2g} m/s; "
              f"{time.perf_counter() - t0:.1f} s wall, solve median {median}{sat}", flush=True)
    ms = np.concatenate(solves) if solves else np.zeros(0)
    if not ms.size:  # no run, or every run stopped before its second sample
        print(f"{args.kind}, {args.cable} cables, {t_final:g} s: held {count}/{len(runs)}; no solves after a first")
        return 0
    print(f"{args.kind}, {args.cable} cables, {t_final:g} s: held {count}/{len(runs)}; solves (all samples but "
          f"each run's first) median {np.median(ms):.2f} ms, 99th percentile {np.percentile(ms, 99):.2f} ms, "
          f"max {ms.max():.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
