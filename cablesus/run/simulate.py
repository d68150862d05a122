"""Simulate the closed loop: the compiled Lie-group integrator, or SciPy's DOP853 as a reference.

``lie-dop853`` (the default) and ``rkmk4-fixed`` run in the one compiled
driver of :mod:`cablesus.run.integrate` (docs/integration.md): Dormand--Prince
8(5,3), resp. classical RK4 with h = simulation.dt, in Runge--Kutta--Munthe-Kaas
form on the generated ``closed_loop_signals``, with no Python per step.
``dop853`` is SciPy's ``solve_ivp(method="DOP853")`` on the compiled
``closed_loop``: the reference that a user would otherwise write, and the
fallback when there is no C compiler.

With ``[quadrotor.rotors]`` every run goes through the rotor closed loops (cablesus.run.rotors) on
the state followed by the rotors' thrusts, which the trajectory keeps (``rotor_thrust``) beside x.

A run stops cleanly, keeping everything so far, when the state stops being
finite, when a desired tension's norm falls under simulation.min_tension_command
(q_id = mu_i/|mu_i| is then undefined), when the step size collapses, when a
speed or rate passes simulation.max_speed / max_rate (it has diverged), or
when it stalls (fewer simulated seconds per attempt than
simulation.max_steps_per_second allows).  Negative actual cable tensions do
not stop it (the model's cables are rigid links), but every interval where
one occurs is reported.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from cablesus.driver_contract import Status
from cablesus.layout import VectorLayout, slack_state
from cablesus.model import loader
from cablesus.output.events import (
    Event,
    EventKind,
    clearance_intervals,
    pushing_intervals,
    saturation_intervals,
    slack_intervals,
)
from cablesus.output.readouts import min_quad_distance
from cablesus.run import integrate, integrators, rotors, segments
from cablesus.scenario.config import Loaded
from cablesus.scenario.settings import Settings


@dataclass
class Trajectory:
    """A run's records and how it ended; ``stop_reason`` is the one line ("reached t_final" when complete)."""

    t: np.ndarray
    x: np.ndarray
    stop_reason: str
    events: list[Event] = field(default_factory=list)
    wall_s: float = 0.0
    n_eval: int = 0       # closed-loop evaluations
    n_accept: int = 0     # accepted steps (SciPy: its steps)
    n_reject: int = 0
    cables: dict[str, np.ndarray] | None = None  # slack-cable model: cable_taut, distance, cable_tension per record
    status: Status = Status.DONE  # how the run ended
    mpc: object | None = None  # cablesus.mpc.closed_loop.MPCRun of a predictive-control run
    reference: np.ndarray | None = None  # (n, 3) the plate's reference position at each record (mpc)
    rotor_thrust: np.ndarray | None = None  # (n, 4N) the rotors' thrust state per record ([quadrotor.rotors])
    _signals: tuple | None = field(default=None, repr=False)  # (key, signals): run() and the CLI both need them

    @property
    def complete(self) -> bool:
        """Whether the run reached t_final (its status is DONE)."""
        return self.status == Status.DONE


def singular_message(t: float, x: np.ndarray, sc: Loaded) -> str:
    """The one line for a singular command at state x."""
    norms = np.asarray(loader.load("controller_health", family=sc.family)(x, sc.p, sc.k)[3]).ravel()
    cable = int(np.argmin(norms))
    return (f"singular tension command at t = {t:.6g} s: |mu_{cable}| = {norms[cable]:.3g} N "
            f"< {sc.settings.min_tension_command:g} N, so q_{cable}d is undefined")


def stop_message(res: integrate.Result, s: Settings, layout: VectorLayout) -> str:
    """One line for each way the driver stops (the singular case needs the model: see singular_message)."""
    if res.status == Status.NONFINITE:
        return f"diverged: non-finite state at t = {res.stop_t:.6g} s"
    if res.status == Status.COLLAPSE:
        return f"diverged: step size collapsed below {integrate.DT_MIN:g} s at t = {res.stop_t:.6g} s"
    if res.status == Status.STALLED:
        return (f"stalled at t = {res.stop_t:.6g} s: {integrate.STALL_WINDOW} attempts advanced t by less "
                f"than {integrate.STALL_WINDOW / s.max_steps_per_second:.3g} s "
                f"(simulation.max_steps_per_second = {s.max_steps_per_second:g})")
    if res.status == Status.BOUND:
        name = layout.entry_names()[res.stop_index]
        fld = next(f for f in layout if layout.slice(f.name).start <= res.stop_index < layout.slice(f.name).stop)
        key, lim = ("simulation.max_speed", s.max_speed) if fld.unit == "m/s" else ("simulation.max_rate",
                                                                                    s.max_rate)
        return (f"diverged at t = {res.stop_t:.6g} s: {name} = {res.stop_value:.3g} {fld.unit} is beyond "
                f"{key} = {lim:g}")
    if res.status == Status.FAILED:
        return f"the generated function failed to evaluate at t = {res.stop_t:.6g} s"
    return ""


def stop_line(res: integrate.Result, sc: Loaded, layout: VectorLayout) -> str:
    """The one line for how a run stopped ("" when it reached t_final); ``layout`` that of ``res.x``."""
    if res.status == Status.SINGULAR:
        return singular_message(res.stop_t, res.stop_x[:sc.layouts.x.size], sc)
    if res.status == Status.CHATTERING:
        from cablesus.run import hybrid

        return (f"chattering at t = {res.stop_t:.6g} s: more than {hybrid.CHATTER_EVENTS} cable events within "
                f"{hybrid.CHATTER_WINDOW:g} s")
    return stop_message(res, sc.settings, layout)


def _trajectory(res: integrate.Result, sc: Loaded, layout: VectorLayout, **more) -> Trajectory:
    """The trajectory of a compiled run (its records of x: the rigid state, the first entries of x_slack; with
    rotors, ``layout`` is rotor_state(base) and the rotors' thrusts are kept too)."""
    stop = stop_line(res, sc, layout)
    if sc.rotors:
        more["rotor_thrust"] = res.x[:, layout.slice("rotor_thrust")]
    return Trajectory(res.t, res.x[:, :sc.layouts.x.size], stop or "reached t_final", wall_s=res.wall_s,
                      status=res.status, n_eval=res.n_eval, n_accept=res.n_accept, n_reject=res.n_reject, **more)


def _cables(res: integrate.Result, sc: Loaded, tension: np.ndarray) -> dict[str, np.ndarray]:
    """The slack-cable model's records: taut, distance, tension per record."""
    return {"cable_taut": res.mode.astype(bool), "distance": res.x[:, slack_state(sc.n).slice("rho")],
            "cable_tension": tension}


def _impacts(res: integrate.Result, kinds: tuple[EventKind, ...] = (EventKind.IMPACT,)) -> list[Event]:
    # the releases are not reported one by one: the slack intervals are, from the records (slack_events)
    return [e for e in res.events if e.kind in kinds]


def rotor_start(sc: Loaded, x: np.ndarray) -> np.ndarray:
    """The rotors' thrusts at t = 0 under the paper's controller: each at its command for u at the rigid state x
    (the slack model's controller reads the same entries)."""
    u = np.asarray(loader.load("controller", family=sc.family)(x[:sc.layouts.x.size], sc.p, sc.k)[0]).ravel()
    return rotors.start(u, sc.p, sc.family)


def _with_rotors(sc: Loaded, x0: np.ndarray) -> np.ndarray:
    """x0 of the state the run integrates: with rotors, followed by the rotors' thrusts at their commands."""
    return np.concatenate([x0, rotor_start(sc, x0)]) if sc.rotors else x0


def _compiled(sc: Loaded, method: str, progress=None) -> Trajectory:
    layout = rotors.state(sc.layouts.x, sc.n, sc.rotors)
    loop = segments.Loop(rotors.loop("closed_loop_signals", sc.rotors), (sc.p, sc.k), layout)
    res = segments.run(loop, _with_rotors(sc, sc.x0), sc.settings.driver(), method=method, family=sc.family,
                       progress=progress)
    return _trajectory(res, sc, layout)


def _slack(sc: Loaded, progress=None) -> Trajectory:
    """The taut/slack hybrid plant under the paper's controller (cablesus.run.hybrid, docs/slack.md)."""
    from cablesus.run import hybrid

    x0 = _with_rotors(sc, np.concatenate([sc.x0, sc.distance0, np.zeros(sc.n)]))
    res = hybrid.run(x0, sc.p, sc.k, sc.layouts, sc.family, sc.settings.driver(), progress=progress,
                     rotors=sc.rotors)
    cl = loader.load(rotors.loop("closed_loop_slack", sc.rotors), family=sc.family)
    tension = np.zeros((len(res.t), sc.n))
    for mode in np.unique(res.mode, axis=0):  # one batched evaluation per active set
        rows = np.flatnonzero((res.mode == mode).all(axis=1))
        out = cl.map(len(rows))(res.x[rows].T, sc.p, sc.k, mode)
        tension[rows] = np.asarray(out[1]).T
    traj = _trajectory(res, sc, rotors.state(slack_state(sc.n), sc.n, sc.rotors), cables=_cables(res, sc, tension))
    traj.events = _impacts(res)
    return traj


def _mpc(sc: Loaded, progress=None) -> Trajectory:
    """The closed loop under the predictive controller (cablesus.mpc.closed_loop, docs/transport.md)."""
    from cablesus.mpc import closed_loop as mpc

    res, log = mpc.run(sc, progress=progress)
    cables = None
    if res.mode is not None:
        name = "closed_loop_slack_thrust" if log.model == "thrust" else "closed_loop_slack_mpc"
        cl = loader.load(rotors.loop(name, sc.rotors), family=sc.family)
        xc = np.hstack([res.x, log.filter])
        tension = np.asarray(cl.map(len(res.t)).call({"x": xc.T, "p": sc.p, "k": sc.k, "taut": res.mode.T,
                                                       **log.drives()})["tension"]).T
        cables = _cables(res, sc, tension)
    base = slack_state(sc.n) if res.mode is not None else sc.layouts.x
    traj = _trajectory(res, sc, rotors.state(base, sc.n, sc.rotors), cables=cables, mpc=log,
                       reference=sc.control.reference.at(res.t)[0])
    traj.events = _impacts(res, (EventKind.IMPACT, EventKind.MPC))
    return traj


def slack_events(traj: Trajectory) -> list[Event]:
    """One event per interval in which a cable of the slack-cable model is slack."""
    if traj.cables is None:
        return []
    return slack_intervals(traj.t, traj.cables["cable_taut"], traj.cables["distance"])


def _min_mu(xs: np.ndarray, sc: Loaded) -> np.ndarray:
    health = loader.load("controller_health", family=sc.family)
    return np.asarray(health.map(xs.shape[1])(xs, sc.p, sc.k)[0]).ravel()


def _dop853(sc: Loaded, progress=None) -> Trajectory:
    from scipy.integrate import solve_ivp

    f = loader.load(rotors.loop("closed_loop", sc.rotors), family=sc.family)
    s = sc.settings
    grid = integrate.record_grid(s.t_final, s.record_dt)

    def rhs(t, x):
        if progress is not None:
            progress(t)
        return np.asarray(f(x, sc.p, sc.k)[0] if sc.rotors else f(x, sc.p, sc.k)).ravel()

    t0 = time.perf_counter()
    sol = solve_ivp(rhs, (0.0, s.t_final), _with_rotors(sc, sc.x0), method="DOP853", rtol=s.rtol, atol=s.atol,
                    t_eval=grid, max_step=s.dt_max)
    wall = time.perf_counter() - t0
    xs, ts = sol.y, sol.t
    stop = "" if sol.status == 0 else f"DOP853 stopped at t = {ts[-1] if len(ts) else 0:.6g} s: {sol.message}"
    status = Status.DONE if sol.status == 0 else Status.FAILED
    if not np.isfinite(xs).all():
        j = int(np.argmin(np.isfinite(xs).all(axis=0)))
        stop, xs, ts, status = f"diverged: non-finite state at t = {ts[j]:.6g} s", xs[:, :j], ts[:j], Status.NONFINITE
    nx = sc.layouts.x.size
    low = np.flatnonzero(_min_mu(xs[:nx], sc) < s.min_tension_command) if xs.shape[1] else []
    if len(low):
        j = int(low[0])
        stop, xs, ts, status = singular_message(ts[j], xs[:nx, j], sc), xs[:, :j], ts[:j], Status.SINGULAR
    more = {"rotor_thrust": xs[rotors.thrust_slice(sc.layouts.x, sc.n)].T} if sc.rotors else {}
    return Trajectory(ts, xs[:nx].T, stop or "reached t_final", wall_s=wall, n_eval=sol.nfev, status=status,
                      n_accept=len(ts), **more)


def run(sc: Loaded, integrator: str | None = None, progress=None) -> Trajectory:
    integrator = integrator or sc.settings.integrator
    if _min_mu(sc.x0[:, None], sc)[0] < sc.settings.min_tension_command:
        # the same for every integrator: keep x0 as the only state
        traj = Trajectory(np.zeros(1), sc.x0[None, :].copy(), singular_message(0.0, sc.x0, sc),
                          status=Status.SINGULAR)
        if sc.rotors:
            traj.rotor_thrust = rotor_start(sc, sc.x0)[None, :]
        traj.events = pushing_events(traj, sc) + saturation_events(traj, sc)
        return traj
    if integrator in integrators.COMPILED and loader.backend() != "compiled":
        warnings.warn(f"cablesus: {integrator} needs the compiled C; using SciPy's DOP853 instead", stacklevel=2)
        integrator = integrators.SCIPY_DOP853
    if sc.control.kind == "mpc":
        traj = _mpc(sc, progress=progress)
        more = slack_events(traj) if traj.cables is not None else pushing_events(traj, sc)
        traj.events = sorted(traj.events + more + clearance_events(traj, sc) + saturation_events(traj, sc),
                             key=lambda e: e.t)
        return traj
    if sc.settings.cable_model == "slack":
        traj = _slack(sc, progress=progress)
        traj.events = sorted(slack_events(traj) + traj.events + clearance_events(traj, sc)
                             + saturation_events(traj, sc), key=lambda e: e.t)
        return traj
    if integrator in integrators.COMPILED:
        traj = _compiled(sc, integrator, progress=progress)
    elif integrator == integrators.SCIPY_DOP853:
        traj = _dop853(sc, progress=progress)
    else:
        raise ValueError(f"unknown integrator {integrator!r}")
    traj.events = sorted(pushing_events(traj, sc) + clearance_events(traj, sc) + saturation_events(traj, sc),
                         key=lambda e: e.t)
    return traj


def saturation_events(traj: Trajectory, sc: Loaded) -> list[Event]:
    """With rotors: one event per interval in which a quadrotor's rotors cannot follow its command."""
    if traj.rotor_thrust is None or len(traj.t) == 0:
        return []
    sig = signals(traj, sc)
    return saturation_intervals(traj.t, sig["saturated"], sig["shortfall"])


def clearance_events(traj: Trajectory, sc: Loaded) -> list[Event]:
    """One event per interval in which two quadrotors are closer than simulation.clearance."""
    if len(traj.t) == 0:
        return []
    d, pair = min_quad_distance(traj.x, sc.p, traj.cables)
    return clearance_intervals(traj.t, d, pair, sc.settings.clearance)


def signals(traj: Trajectory, sc: Loaded) -> dict[str, np.ndarray]:
    """Inputs, tensions and attitude errors along the recorded trajectory: one batched closed_loop_signals (or
    its predictive controller's or rotors' version).  With rotors also ``rotor_command``, ``rotor_thrust`` (the
    applied thrusts), ``shortfall``, ``u_applied`` and ``saturated`` (shortfall > rotors.SATURATION_TOL)."""
    key = (len(traj.t), sc.p.tobytes(), sc.k.tobytes())
    if traj._signals is not None and traj._signals[0] == key:
        return traj._signals[1]
    with_rotors = traj.rotor_thrust is not None
    body = "closed_loop_signals" if traj.mpc is None else (
        "closed_loop_thrust_signals" if traj.mpc.model == "thrust" else "closed_loop_mpc_signals")
    f = loader.load(rotors.signals(body, with_rotors), family=sc.family)
    n = len(traj.t)
    # (the thrust model's loop has no desired tensions: no tension, no mu_norm)
    names = tuple(name for name in ("u", "thrust", "tension", "cable_tension", "mu_norm", "e_R", "e_W")
                  if name in f.name_out())
    if with_rotors:
        names += rotors.ROTOR_SIGNALS
    if n == 0:
        sig = {name: np.zeros((0, f.size1_out(name))) for name in names}
        if with_rotors:
            sig["saturated"] = np.zeros((0, sc.n), bool)
        return {**sig, "min_quad_distance": np.zeros(0)}
    args = {"x": (np.hstack([traj.x, traj.rotor_thrust]) if with_rotors else traj.x).T, "p": sc.p, "k": sc.k}
    if traj.mpc is not None:
        args.update(c=traj.mpc.filter.T, **traj.mpc.drives())
    out = f.map(n).call(args)
    sig = {name: np.asarray(out[name]).T for name in names}
    if traj.mpc is not None and traj.mpc.model == "thrust":
        from cablesus.mpc.thrust import planned_tensions

        # no desired tensions below a thrust plan: the tensions its thrust vectors make in its model, at each record
        sig["tension"] = planned_tensions(sc.n, traj.x[:, :sc.layouts.x.size], traj.mpc.filter, sc.p)
        sig["mu_norm"] = np.linalg.norm(sig["tension"].reshape(n, sc.n, 3), axis=2)
    if with_rotors:
        sig["saturated"] = rotors.saturated(sig["shortfall"])
    sig["min_quad_distance"] = min_quad_distance(traj.x, sc.p, traj.cables)[0]
    if traj.cables is not None:  # the rigid plant's tensions do not apply: the hybrid run's own
        sig["cable_tension"] = traj.cables["cable_tension"]
        sig["cable_taut"] = traj.cables["cable_taut"]
    traj._signals = (key, sig)
    return sig


def pushing_events(traj: Trajectory, sc: Loaded) -> list[Event]:
    """One event per interval in which a rigid cable's actual tension is negative: it pushes."""
    if len(traj.t) == 0:
        return []
    return pushing_intervals(traj.t, signals(traj, sc)["cable_tension"])
