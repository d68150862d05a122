"""Integrate the closed loop: compiled Lie-group steps, adaptive per chunk.

``rkmk4`` (the default) calls the generated ``rollout``: 50 RKMK4 steps of
the compiled closed loop in one C call, so no Python runs per step.  The
step size adapts *per chunk* by step doubling. Each chunk is integrated with
h and again with h/2. Their difference estimates the error of the finer run
(divided by 2^4 - 1); the finer run is kept when that is within rtol/atol,
and h then grows or shrinks by the usual 1/5-power rule.  The paper's
scenario needs ~1e-5 s steps in its first second and ~5e-3 s after, so a
fixed step would be either wrong early or slow late.

``rkmk4-fixed`` keeps h = simulation.dt (not capped by dt_max), except that
the last chunk's steps shrink so that it ends exactly at t_final.  ``dop853`` is the
high-accuracy adaptive reference: SciPy's DOP853 on the compiled closed loop.

A run stops cleanly, keeping everything so far, when the state stops being
finite, when a desired tension's norm falls under simulation.min_tension_command
(q_id = mu_i/|mu_i| is then undefined), or when the step size collapses.
Negative actual cable tensions do not stop it (the model's cables are rigid
links), but every interval where one occurs is reported.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import cache

import numpy as np

from cablesus import loader
from cablesus.config import Loaded
from cablesus.layout import N_QUAD, X

CHUNK = 50
DT_MIN = 1e-9


@dataclass
class Event:
    t: float
    kind: str
    message: str


@dataclass
class Trajectory:
    t: np.ndarray
    x: np.ndarray
    complete: bool
    stop_reason: str
    events: list[Event] = field(default_factory=list)
    wall_s: float = 0.0
    n_steps: int = 0
    chunks: list[tuple[float, float]] = field(default_factory=list)  # (t at chunk start, h) accepted


class Recorder:
    """Keeps the states at (about) every record_dt, plus the first and last."""

    def __init__(self, t0: float, x0: np.ndarray, record_dt: float) -> None:
        self.t, self.x = [t0], [x0]
        self.next_t = t0 + record_dt
        self.dt = record_dt

    def add(self, ts: np.ndarray, xs: np.ndarray) -> None:
        for j, t in enumerate(ts):
            if t >= self.next_t - 1e-12:
                self.t.append(float(t))
                self.x.append(xs[:, j].copy())
                self.next_t += self.dt * max(1, np.floor((t - self.next_t) / self.dt) + 1)

    def close(self, t: float, x: np.ndarray) -> None:
        if self.t[-1] != t:
            self.t.append(float(t))
            self.x.append(x.copy())

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array(self.t), np.array(self.x)


@cache
def _mapped_health(n: int):
    return loader.load("controller_health").map(n)


def _check(ts: np.ndarray, xs: np.ndarray, sc: Loaded) -> tuple[int, str] | None:
    """Index and cause of the first bad state in a chunk, if any."""
    finite = np.isfinite(xs).all(axis=0)
    if not finite.all():
        j = int(np.argmin(finite))
        return j, f"non-finite state at t = {ts[j]:.6g} s (diverged)"
    min_mu = np.asarray(_mapped_health(xs.shape[1])(xs, sc.p, sc.k)[0]).ravel()
    low = min_mu < sc.settings.min_tension_command
    if low.any():
        j = int(np.argmax(low))
        norms = np.asarray(loader.load("controller_health")(xs[:, j], sc.p, sc.k)[3]).ravel()
        cable = int(np.argmin(norms))
        return j, (f"singular tension command at t = {ts[j]:.6g} s: |mu_{cable}| = {norms[cable]:.3g} N "
                   f"< {sc.settings.min_tension_command:g} N, so q_{cable}d is undefined")
    return None


def _rkmk4(sc: Loaded, adaptive: bool, progress=None) -> Trajectory:
    rollout = loader.load("rollout")
    s = sc.settings
    t, x, h = 0.0, sc.x0.copy(), s.dt
    rec = Recorder(0.0, x, s.record_dt)
    n_steps, stop = 0, ""
    chunks: list[tuple[float, float]] = []
    t0 = time.perf_counter()
    while t < s.t_final - 1e-12 and not stop:
        h = min(h, s.dt_max, (s.t_final - t) / CHUNK) if adaptive else min(s.dt, (s.t_final - t) / CHUNK)
        if adaptive:
            coarse = np.asarray(rollout(x, sc.p, sc.k, h))
            half = np.asarray(rollout(x, sc.p, sc.k, h / 2))
            fine = np.hstack([half, np.asarray(rollout(half[:, -1], sc.p, sc.k, h / 2))])
            scale = s.atol + s.rtol * np.abs(fine[:, 1::2])
            diff = np.abs(coarse - fine[:, 1::2]) / scale
            err = float(np.nanmax(diff)) / 15.0 if np.isfinite(diff).all() else np.inf
            if not np.isfinite(fine).all() and h < 1e-6:
                # still non-finite at micro-steps: a divergence, not a step-size problem
                j = int(np.argmin(np.isfinite(fine).all(axis=0)))
                stop = f"non-finite state at t = {t + (h / 2) * (j + 1):.6g} s (diverged)"
                break
            if err > 1.0:
                h *= max(0.2, 0.9 * err ** -0.2) if np.isfinite(err) else 0.25
                if h < DT_MIN:
                    stop = f"step size collapsed below {DT_MIN:g} s at t = {t:.6g} s (diverged)"
                continue
            xs, ts = fine, t + (h / 2) * np.arange(1, 2 * CHUNK + 1)
            n_steps += 3 * CHUNK
            chunks.append((t, h / 2))
        else:
            xs = np.asarray(rollout(x, sc.p, sc.k, h))
            ts = t + h * np.arange(1, CHUNK + 1)
            n_steps += CHUNK
            err = 0.0
        bad = _check(ts, xs, sc)
        if bad is not None:
            j, stop = bad
            xs, ts = xs[:, :j], ts[:j]
        rec.add(ts, xs)
        if len(ts):
            t, x = float(ts[-1]), xs[:, -1]
        if progress is not None:
            progress(t)
        if adaptive and not stop:
            h *= min(2.0, 0.9 * err ** -0.2) if err > 0 else 2.0
    rec.close(t, x)
    tt, xx = rec.arrays()
    return Trajectory(tt, xx, not stop, stop or "reached t_final", wall_s=time.perf_counter() - t0, n_steps=n_steps,
                      chunks=chunks)


def _dop853(sc: Loaded, progress=None) -> Trajectory:
    from scipy.integrate import solve_ivp

    f = loader.load("closed_loop")
    s = sc.settings
    n = int(np.floor(s.t_final / s.record_dt * (1 - 1e-12)))
    grid = np.append(s.record_dt * np.arange(n + 1), s.t_final)
    grid = grid[np.concatenate([np.diff(grid) > 1e-12 * s.t_final, [True]])]

    def rhs(t, x):
        if progress is not None:
            progress(t)
        return np.asarray(f(x, sc.p, sc.k)).ravel()

    t0 = time.perf_counter()
    sol = solve_ivp(rhs, (0.0, s.t_final), sc.x0, method="DOP853", rtol=s.rtol, atol=s.atol, t_eval=grid)
    wall = time.perf_counter() - t0
    xs, ts = sol.y, sol.t
    stop = "" if sol.status == 0 else f"DOP853 stopped at t = {ts[-1] if len(ts) else 0:.6g} s: {sol.message}"
    bad = _check(ts[1:], xs[:, 1:], sc) if xs.shape[1] > 1 else None  # x0 was checked by run()
    if bad is not None:
        j, stop = bad
        xs, ts = xs[:, :j + 1], ts[:j + 1]
    return Trajectory(ts, xs.T, not stop, stop or "reached t_final", wall_s=wall, n_steps=sol.nfev)


def run(sc: Loaded, integrator: str | None = None, progress=None) -> Trajectory:
    integrator = integrator or sc.settings.integrator
    bad = _check(np.zeros(1), sc.x0[:, None], sc)
    if bad is not None:  # the same for every integrator: keep x0 as the only state
        traj = Trajectory(np.zeros(1), sc.x0[None, :].copy(), False, bad[1])
        traj.events = tension_events(traj, sc)
        return traj
    if integrator == "rkmk4":
        traj = _rkmk4(sc, adaptive=True, progress=progress)
    elif integrator == "rkmk4-fixed":
        traj = _rkmk4(sc, adaptive=False, progress=progress)
    elif integrator == "dop853":
        traj = _dop853(sc, progress=progress)
    else:
        raise ValueError(f"unknown integrator {integrator!r}")
    traj.events = tension_events(traj, sc)
    return traj


def signals(traj: Trajectory, sc: Loaded) -> dict[str, np.ndarray]:
    """Inputs, tensions and attitude errors along the recorded trajectory (compiled, batched)."""
    n = len(traj.t)
    if n == 0:
        return {"u": np.zeros((0, 12)), "tension": np.zeros((0, 9)), "thrust": np.zeros((0, 9)),
                "cable_tension": np.zeros((0, 3)), "e_R": np.zeros((0, 9)), "e_W": np.zeros((0, 9))}
    xs = traj.x.T
    u, thrust, mu = (np.asarray(v).T for v in loader.load("controller").map(n)(xs, sc.p, sc.k))
    health = loader.load("controller_health").map(n)(xs, sc.p, sc.k)
    e_R, e_W = (np.asarray(v).T for v in loader.load("attitude_errors").map(n)(xs, sc.p, sc.k))
    return {"u": u, "thrust": thrust, "tension": mu, "cable_tension": np.asarray(health[4]).T,
            "mu_norm": np.asarray(health[3]).T, "e_R": e_R, "e_W": e_W}


def tension_events(traj: Trajectory, sc: Loaded) -> list[Event]:
    """One event per interval in which an actual cable tension is negative."""
    if len(traj.t) == 0:
        return []
    T = signals(traj, sc)["cable_tension"]
    events = []
    for i in range(N_QUAD):
        neg = T[:, i] < 0
        j = 0
        while j < len(neg):
            if neg[j]:
                k = j
                while k + 1 < len(neg) and neg[k + 1]:
                    k += 1
                worst = j + int(np.argmin(T[j:k + 1, i]))
                events.append(Event(traj.t[j], "slack", (
                    f"cable {i} tension negative (a real cable would be slack) for t in "
                    f"[{traj.t[j]:.3f}, {traj.t[k]:.3f}] s, down to {T[worst, i]:.3g} N at t = {traj.t[worst]:.3f} s")))
                j = k + 1
            else:
                j += 1
    return sorted(events, key=lambda e: e.t)


def constraint_drift(x: np.ndarray) -> float:
    """Worst |R^T R - I|, ||q| - 1|, |w . q| over the recorded states."""
    if len(x) == 0:
        return 0.0
    xs = X.unpack(x)
    worst = 0.0
    for name in ["R_p"] + [f"R_{i}" for i in range(N_QUAD)]:
        R = xs[name]
        worst = max(worst, float(np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max()))
    for i in range(N_QUAD):
        q, w = xs[f"q_{i}"], xs[f"w_{i}"]
        worst = max(worst, float(np.abs(np.linalg.norm(q, axis=1) - 1).max()),
                    float(np.abs(np.einsum("ni,ni->n", q, w)).max()))
    return worst
