"""The predictive controller in closed loop: sampled data, the paper's inner loops, either cable model.

At each sample t_j = j / rate the real-time iteration of ``cablesus.mpc.rti`` (one
structured QP, HPIPM) plans the plate's accelerations U and the internal
tensions z over the horizon, from the ball-plate state predicted one sample
ahead.  Its first command is the target of a fifth-order filter whose state
the compiled driver integrates with the plant until the next sample, through
``closed_loop_mpc`` (rigid links) or ``closed_loop_slack_mpc`` (the taut/slack
hybrid plant, events and impacts included); the filter makes the command
smooth enough for every derivative the inner loops take of it to be exact
(docs/transport.md).  Everything below the command -- the PFL wrench, the
allocation, u_par, the cable loop and the attitude loop -- is the paper's.

The run is the segmented runner's (cablesus.run.segments): a :class:`Sampler` whose callback asks
the planner for each sample's target, over the rigid or the slack plant (whose modes and impacts
inside a sample the same runner resolves), with the stall budget's window carried across samples.

With ``[quadrotor.rotors]`` the closed loops are their rotor versions (cablesus.run.rotors), on the plant's
state followed by the rotors' thrusts, which start at their commands for the first sample's inner loops.

A failed sample never stops the run silently.  Its status is recorded
(``STATUS``) and the command falls back: to the same step without the
clearance constraint, else to the last successful plan at the node nearest
to now while that plan lasts, else to hover (U = 0, no internal tension).
Each failure is an event, with its status code and sample time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cablesus.layout import command_size, commanded_state, slack_state
from cablesus.model import loader
from cablesus.mpc.planner import STATUS, Planner, filter_order, initial_command
from cablesus.output.events import Event, EventKind
from cablesus.run import hybrid, integrate, rotors, segments
from cablesus.scenario.config import Loaded


@dataclass
class MPCRun:
    """What the sampled-data run adds to a trajectory (the trajectory file's ``mpc_*`` keys)."""

    t: np.ndarray              # sample times
    solve_time: np.ndarray     # wall seconds per solve
    iterations: np.ndarray     # QP iterations per solve
    status: np.ndarray         # STATUS codes
    command: np.ndarray        # (m, 6 + 3N): the plan's command v at each sample (the filter's target)
    filter: np.ndarray | None = None   # (n, order (6 + 3N)): the command filter's state [v; v'; ...] per record
    target: np.ndarray | None = None   # (n, 6 + 3N): the target it was moving to there
    omega: float = 0.0                 # the filter's bandwidth (rad/s)
    model: str = "command"             # the plan's model; "thrust": command (m, 3N) is F at each sample, filter
    # (n, 3N) F at each record and target (n, 3N) its rate there (cablesus.mpc.thrust_loop)

    def drives(self) -> dict[str, np.ndarray | float]:
        """The closed loop's inputs after the command's state c, per record (columns), by name."""
        if self.model == "thrust":
            return {"F_rate": self.target.T}
        return {"target": self.target.T, "omega": self.omega}


def fallback_event(t: float, code: int) -> Event:
    """MPC: the sample at t failed with status ``code`` (STATUS) and fell back."""
    return Event(t, EventKind.MPC, f"MPC sample at t = {t:.4g} s: {STATUS[code]}", {"status": int(code),
                                                                                   "t_sample": float(t)})


class _Samples:
    """The sampler's callback: at each sample the planner's target, logged; at the first, the filter's start."""

    def __init__(self, sc: Loaded, base_size: int, samples: int, rotor_thrust: slice | None = None) -> None:
        self.sc, self.base_size, self.order = sc, base_size, filter_order(sc)
        self.rotor_thrust = rotor_thrust  # where the rotors' thrusts are in the state (None: ideal actuators)
        self.planner, self.nv, self.omega = Planner(sc), command_size(sc.n), sc.control.mpc.command_bandwidth
        self.log = MPCRun(np.zeros(samples), np.zeros(samples), np.zeros(samples, int), np.zeros(samples, int),
                          np.zeros((samples, 6 + 3 * sc.n)))
        self.done = 0
        self.steps = self.planner.filter.steps  # the sampler's calls per sample: the target's ramp
        self.targets: list[np.ndarray] = []  # the target held over each of the sampler's steps

    def __call__(self, j: int, t: float, x: np.ndarray) -> segments.Hold:
        """Step j at t (the sampler runs ``target_steps`` times per sample): at a sample's first step the plan
        and the first target of its ramp, at the others the ramp's next target; the state x is the plant's
        (and, after the first sample, the filter's)."""
        if j % self.steps:
            target = self.planner.step_targets[j % self.steps]
            self.targets.append(target)
            return segments.Hold(x, (target, self.omega), [])
        return self._sample(j // self.steps, t, x)

    def _sample(self, j: int, t: float, x: np.ndarray) -> segments.Hold:
        """Sample j at t: the plan, and the filter's first target over the sample's first step."""
        lay, nv = self.sc.layouts, self.nv
        x_now, c_now = x[:self.base_size], (x[self.base_size:] if j else None)
        target, took, iters, code = self.planner.sample(t, x_now[:lay.x_bp.size], None if c_now is None else c_now[:nv])
        if c_now is None:  # the filter starts on the command the actual cables carry, bumpless
            x_rigid, v0 = initial_command(self.sc, x_now[:lay.x.size], target)
            x_now = np.concatenate([x_rigid, x_now[lay.x.size:]])
            c_now = self.planner.begin(x_rigid, v0)
            if self.rotor_thrust is not None:  # every rotor at its command for the inner loops' first u
                x_now[self.rotor_thrust] = self._rotor_start(x_rigid, c_now, self.planner.step_targets[0])
        log = self.log
        log.t[j], log.solve_time[j], log.iterations[j], log.status[j], log.command[j] = t, took, iters, code, target
        self.done = j + 1
        first = self.planner.step_targets[0]
        self.targets.append(first)
        return segments.Hold(np.concatenate([x_now, c_now]), (first, self.omega),
                             [fallback_event(t, code)] if code else [])

    def _rotor_start(self, x: np.ndarray, c: np.ndarray, target: np.ndarray) -> np.ndarray:
        sc = self.sc
        signals = loader.load("closed_loop_mpc_signals", family=sc.family)
        u = signals.call({"x": x, "p": sc.p, "k": sc.k, "c": c, "target": target, "omega": self.omega})["u"]
        return rotors.start(np.asarray(u).ravel(), sc.p, sc.family)

    def finish(self, res: integrate.Result) -> MPCRun:
        """The log of the samples taken, with the filter's state and target at each of the run's records."""
        log = self.log
        for name in ("t", "solve_time", "iterations", "status", "command"):
            setattr(log, name, getattr(log, name)[:self.done])
        log.filter = np.ascontiguousarray(res.x[:, self.base_size:])
        log.target, log.omega = np.asarray(self.targets)[res.sample], self.omega
        return log


def run(sc: Loaded, progress=None) -> tuple[integrate.Result, MPCRun]:
    """The closed loop under the predictive controller: the run (its records ``x`` the rigid state's or
    x_slack's, with rotors followed by the rotors' thrusts, the command filter's state dropped; ``mode`` the
    slack model's at each record, None for rigid links; ``events`` the impacts, releases and fallbacks) and
    the samples' log."""
    if sc.control.mpc.model == "thrust":
        from cablesus.mpc import thrust_loop

        return thrust_loop.run(sc, progress)
    s = sc.settings
    slack = s.cable_model == "slack"
    plant = slack_state(sc.n) if slack else sc.layouts.x
    base = rotors.state(plant, sc.n, sc.rotors)
    xl = commanded_state(base, sc.n, filter_order(sc))
    x0 = np.concatenate([sc.x0, sc.distance0, np.zeros(sc.n)]) if slack else sc.x0.copy()
    if sc.rotors:  # their thrusts are set at the first sample, with the filter's start
        x0 = np.concatenate([x0, np.zeros(base.size - plant.size)])
    rate = sc.control.mpc.rate
    samples = _Samples(sc, base.size, len(segments.spans(rate, s.t_final)),
                       rotors.thrust_slice(plant, sc.n) if sc.rotors else None)
    if slack:
        function = rotors.loop("closed_loop_slack_mpc", sc.rotors)
        loop = segments.Loop(function, (sc.p, sc.k), xl,
                             hybrid.SlackCables(sc.p, sc.k, sc.layouts, sc.family, function))
    else:
        loop = segments.Loop(rotors.loop("closed_loop_mpc", sc.rotors), (sc.p, sc.k), xl)
    res = segments.run(loop, x0, s.driver(), method=s.integrator, family=sc.family,
                       sampler=segments.Sampler(rate * sc.control.mpc.target_steps, samples), progress=progress)
    log = samples.finish(res)
    res.x = np.ascontiguousarray(res.x[:, :base.size])
    return res, log
