"""The predictive controller with the thrust model in closed loop (``[mpc] model = "thrust"``, docs/vehicles.md).

At each sample t_j the real-time iteration of ``cablesus.mpc.rti`` plans the thrust vectors F over the horizon
on the model of ``cablesus.mpc.thrust``, from the state predicted one sample ahead (the plan's computation is
a sample's delay: its first rate acts from t_{j+1}).  Between samples the thrust vectors move at the plan's
rate, F(t) = F_j + (t - t_j) dF, and the compiled driver integrates them with the plant through
``closed_loop_thrust`` (rigid links) or ``closed_loop_slack_thrust`` (the hybrid plant), their rotor versions
with ``[quadrotor.rotors]``: the attitude loops track F exactly, nothing else runs below the plan.

The run starts from the scenario's state as it is, whatever the cables do: F_0 is each quadrotor's thrust axis
R_i e3 at t = 0 times the thrust that carries its weight and its cable's hover share, and with rotors every rotor
starts at a quarter of it.  A failed sample falls back as the command model's do
(``cablesus.mpc.planner.STATUS``): without the clearance, else the last plan's rate while it lasts, else F held.
"""

from __future__ import annotations

import time

import numpy as np

from cablesus.layout import VectorLayout, slack_state
from cablesus.mpc.closed_loop import MPCRun, fallback_event
from cablesus.mpc.planner import FIRST_DAMPING, reference_nodes, solver
from cablesus.mpc.thrust import hover_thrust, plan_start, plan_step, thrust_vectors
from cablesus.run import hybrid, integrate, rotors, segments
from cablesus.scenario.config import Loaded


def thrust_state(base: VectorLayout, n: int) -> VectorLayout:
    """A state followed by the planned thrust vectors F (3N), which the integrator carries between samples."""
    return VectorLayout(base.name + "_thrust", list(base.fields) + [thrust_vectors(n)],
                        base.doc + " with the planned thrust vectors")


class ThrustPlanner:
    """One sample at a time: the plan and its warm start (the plan and each QP's duals), the rate in force and
    the one planned for the next sample, and the fallbacks."""

    def __init__(self, sc: Loaded) -> None:
        self.sc = sc
        self.rti = solver(sc)[0]
        self.relaxed = solver(sc, relaxed=True)[0]
        self.duals: dict = {self.rti: None, self.relaxed: None}
        s = self.rti.ocp.settings
        self.ts, self.dt_node, self.K, self.nc = s.ts, s.dt_node, s.nodes, self.rti.ocp.nc
        self.ahead = plan_step(sc.n, self.ts)
        self.X = self.W = None
        self.plan_t = np.nan
        self.rate = np.zeros(self.nc)  # F's rate over the sample now: the last sample's plan's first

    def _step(self, rti, x_plan, ref, X, W, shift: float, damping: float = 1.0):
        r = rti.step(x_plan, self.sc.p, ref, X, W, shift=shift, duals=self.duals[rti], damping=damping)
        self.duals[rti] = r.duals
        return r

    def _iterate(self, rti, x_plan, ref, X, W):
        for factor in FIRST_DAMPING:
            r = self._step(rti, x_plan, ref, X, W, 0.0, factor)
            if not r.success or not np.isfinite(r.w0).all():
                break
            X, W = r.X, r.W
        return X, W

    def sample(self, t: float, x: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, float, int, int]:
        """(F's rate over the sample from t, solve seconds, QP iterations, status): the rate the last sample
        planned, while this sample plans the next one's from the state predicted at t + ts."""
        start = time.perf_counter()
        now = self.rate
        s_now = plan_start(self.sc.n, x, F)
        x_plan = np.asarray(self.ahead(s_now, now * self.ts, self.sc.p)).ravel()
        t_next = t + self.ts
        ref = reference_nodes(self.sc, t_next + self.dt_node * np.arange(self.K + 1))
        if self.X is None:  # the first sample: from F held, the relaxed problem (no clearance), then the full one
            X, W = self._iterate(self.relaxed, x_plan, ref, *self.rti.initial_guess(x_plan))
            X, W = self._iterate(self.rti, x_plan, ref, X, W)
            shift = 0.0
        else:
            X, W, shift = self.X, self.W, (t_next - self.plan_t) / self.dt_node
        r = self._step(self.rti, x_plan, ref, X, W, shift)
        iters, status = r.qp_iter, 0
        if not (r.success and np.isfinite(r.w0).all()):
            r = self._step(self.relaxed, x_plan, ref, X, W, shift)
            iters, status = iters + r.qp_iter, 4
        elapsed = time.perf_counter() - start
        if r.success and np.isfinite(r.w0).all() and np.isfinite(r.X).all():
            self.X, self.W, self.plan_t = r.X, r.W, t_next
            self.rate = r.w0[:self.nc] / self.dt_node
            return now, elapsed, iters, status
        status = 1 if np.isfinite(r.w0).all() else 2
        if self.X is not None and t_next - self.plan_t < self.K * self.dt_node:  # the last good plan, there
            k = min(int((t_next - self.plan_t) / self.dt_node), self.K - 1)
            self.rate = self.W[:self.nc, k] / self.dt_node
        else:
            self.rate, status = np.zeros(self.nc), 3
        return now, elapsed, iters, status


def initial_thrust(sc: Loaded, x: np.ndarray) -> np.ndarray:
    """F_0 (3N): each quadrotor's thrust axis R_i e3 at t = 0 times its hover thrust's magnitude (its weight and
    its cable's share of the plate's and the ball's)."""
    lay = sc.layouts
    v = lay.x.unpack(x[:lay.x.size])
    size = np.linalg.norm(hover_thrust(sc.n, sc.p).reshape(sc.n, 3), axis=1)
    return np.concatenate([size[i] * v[f"R_{i}"][:, 2] for i in range(sc.n)])


class _Samples:
    """The sampler's callback: at each sample the planner's rate, logged; at the first, F_0 and the rotors."""

    def __init__(self, sc: Loaded, base_size: int, samples: int, rotor_thrust: slice | None) -> None:
        self.sc, self.base_size, self.rotor_thrust = sc, base_size, rotor_thrust
        self.planner = ThrustPlanner(sc)
        nc = 3 * sc.n
        self.log = MPCRun(np.zeros(samples), np.zeros(samples), np.zeros(samples, int), np.zeros(samples, int),
                          np.zeros((samples, nc)), model="thrust")
        self.done = 0
        self.rates: list[np.ndarray] = []

    def __call__(self, j: int, t: float, x: np.ndarray) -> segments.Hold:
        x_now = x[:self.base_size]
        F = x[self.base_size:] if j else initial_thrust(self.sc, x_now)
        if not j and self.rotor_thrust is not None:  # every rotor at the thrust its F_0 asks, at rest
            x_now = x_now.copy()
            x_now[self.rotor_thrust] = self._rotor_start(F)
        rate, took, iters, code = self.planner.sample(t, x_now, F)
        log = self.log
        log.t[j], log.solve_time[j], log.iterations[j], log.status[j], log.command[j] = t, took, iters, code, F
        self.done = j + 1
        self.rates.append(rate)
        return segments.Hold(np.concatenate([x_now, F]), (rate,), [fallback_event(t, code)] if code else [])

    def _rotor_start(self, F: np.ndarray) -> np.ndarray:
        n = self.sc.n
        u = np.concatenate([np.r_[np.linalg.norm(F[3 * i:3 * i + 3]), 0.0, 0.0, 0.0] for i in range(n)])
        return rotors.start(u, self.sc.p, self.sc.family)

    def finish(self, res: integrate.Result):
        log = self.log
        for name in ("t", "solve_time", "iterations", "status", "command"):
            setattr(log, name, getattr(log, name)[:self.done])
        log.filter = np.ascontiguousarray(res.x[:, self.base_size:])
        log.target = np.asarray(self.rates)[res.sample]
        return log


def run(sc: Loaded, progress=None):
    """The closed loop under the predictive controller's thrust model: (the run, its samples' log), as
    ``cablesus.mpc.closed_loop.run`` gives them (records without F; the log's ``filter`` holds F per record and
    ``target`` its rate)."""
    s = sc.settings
    slack = s.cable_model == "slack"
    plant = slack_state(sc.n) if slack else sc.layouts.x
    base = rotors.state(plant, sc.n, sc.rotors)
    xl = thrust_state(base, sc.n)
    x0 = np.concatenate([sc.x0, sc.distance0, np.zeros(sc.n)]) if slack else sc.x0.copy()
    if sc.rotors:
        x0 = np.concatenate([x0, np.zeros(base.size - plant.size)])
    x0 = np.concatenate([x0, np.zeros(3 * sc.n)])
    rate = sc.control.mpc.rate
    samples = _Samples(sc, base.size, len(segments.spans(rate, s.t_final)),
                       rotors.thrust_slice(plant, sc.n) if sc.rotors else None)
    if slack:
        function = rotors.loop("closed_loop_slack_thrust", sc.rotors)
        loop = segments.Loop(function, (sc.p, sc.k), xl,
                             hybrid.SlackCables(sc.p, sc.k, sc.layouts, sc.family, function))
    else:
        loop = segments.Loop(rotors.loop("closed_loop_thrust", sc.rotors), (sc.p, sc.k), xl)
    res = segments.run(loop, x0, s.driver(), method=s.integrator, family=sc.family,
                       sampler=segments.Sampler(rate, samples), progress=progress)
    log = samples.finish(res)
    res.x = np.ascontiguousarray(res.x[:, :base.size])
    return res, log
