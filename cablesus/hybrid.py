"""Cables that go slack: the taut/slack hybrid run (docs/slack.md).

The compiled driver integrates one mode (an active set: which cables are
taut) of ``closed_loop_slack`` until a guard turns negative, and locates
that event to 1e-10 s on its dense output.  Here, between driver calls, the
event is resolved and the next mode chosen:

* a taut cable whose tension would turn negative goes slack (no reset);
* a slack cable that reaches its length while growing snaps taut: an
  inelastic impact (``slack_impact``).  Every cable at its length is a
  candidate; the cables taut afterwards are the set A for which every impulse
  is >= 0 and every other candidate ends with rho_i' <= 0 (the impact's
  linear complementarity problem, solved by enumerating the at most 2^N sets);
* then, in the new mode, any taut cable whose tension is negative is released,
  until every tension is >= 0.

Chattering (impacts that converge in time) is caught by a documented rule:
more than ``CHATTER_EVENTS`` events within ``CHATTER_WINDOW`` seconds stop the
run with one line.  Behind it, the driver's stall budget spans the events: each
restart goes on with the stall window the last segment ended with (not a fresh
one, which a pile-up of events would never fill), so a run whose events pile up
faster than the rule can see still ends, "stalled", with its data.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from cablesus import integrate, integrators, loader
from cablesus.driver_contract import Status
from cablesus.events import EventKind
from cablesus.layout import slack_state

CHATTER_EVENTS, CHATTER_WINDOW = 50, 1e-3
AT_LENGTH = 1e-9  # m: a cable this close to its length is a candidate in an impact


@dataclass
class HybridEvent:
    t: float
    kind: EventKind    # RELEASE (a taut cable went slack) or IMPACT (slack cables snapped taut)
    cables: list[int]
    message: str
    energy_loss: float = 0.0


@dataclass
class HybridRun:
    t: np.ndarray
    x: np.ndarray                 # x_slack records
    taut: np.ndarray              # (n, N) the mode at each record
    status: Status                # DONE, a driver stop, or CHATTERING
    stop_t: float
    stop_x: np.ndarray | None
    stop_index: int
    stop_value: float
    events: list[HybridEvent] = field(default_factory=list)
    n_eval: int = 0
    n_accept: int = 0
    n_reject: int = 0
    wall_s: float = 0.0


def _fns(family, function: str = "closed_loop_slack"):
    return (loader.load(function, family=family), loader.load("slack_impact", family=family),
            loader.load("slack_energy", family=family))


def _lengths(p: np.ndarray, lay) -> np.ndarray:
    return np.array([lay.p.unpack(p)[f"l_{i}"][0] for i in lay.quadrotors()])


def settle(x: np.ndarray, taut: np.ndarray, p, k, family, function: str = "closed_loop_slack",
           extra: tuple = ()) -> tuple[np.ndarray, list[int]]:
    """Release taut cables whose tension would be negative, most negative first, until none is."""
    cl = _fns(family, function)[0]
    taut = taut.copy()
    released = []
    for _ in range(len(taut)):
        T = np.asarray(cl(x, p, k, taut, *extra)[1]).ravel()
        neg = np.flatnonzero((taut == 1) & (T < 0))
        if not len(neg):
            break
        worst = int(neg[np.argmin(T[neg])])
        taut[worst] = 0.0
        released.append(worst)
    return taut, released


def impact(x: np.ndarray, p, family, lay, xl) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The post-impact slack state ``x``, mode and impulses: the complementarity solution over the cables at
    length."""
    imp = _fns(family)[1]
    cand = np.flatnonzero(x[xl.slice("rho")] >= _lengths(p, lay) - AT_LENGTH)
    for size in range(len(cand), 0, -1):
        for A in itertools.combinations(cand, size):
            taut = np.zeros(lay.n)
            taut[list(A)] = 1.0
            x_plus, lam = (np.asarray(v).ravel() for v in imp(x, p, taut))
            rest = [j for j in cand if j not in A]
            if (lam[list(A)] >= -1e-12).all() and (x_plus[xl.slice("rho_dot")][rest] <= 1e-12).all():
                x_plus[xl.slice("rho")][list(A)] = _lengths(p, lay)[list(A)]  # exactly at length
                return x_plus, taut, lam
    return x, np.zeros(lay.n), np.zeros(lay.n)


def run(x0: np.ndarray, p, k, lay, family, settings: dict, method: str = integrators.DEFAULT,
        progress=None, t0: float = 0.0, taut0: np.ndarray | None = None, function: str = "closed_loop_slack",
        extra: tuple = (), layout=None) -> HybridRun:
    """Integrate the slack-cable closed loop from x0 (an x_slack) at t0 through its events, to t_final.

    ``taut0`` is the mode to start in (default: the cables at their length, then settled); ``function``
    and ``extra`` (inputs after ``taut``) select a commanded closed loop (``closed_loop_slack_mpc``), which
    the predictive controller runs one sample at a time (cablesus.mpc) on ``layout``, the slack state
    followed by the command."""
    xl = slack_state(lay.n)
    layout = layout or xl
    _, _, energy = _fns(family, function)
    lengths = _lengths(p, lay)
    if taut0 is None:
        taut = (x0[xl.slice("rho")] >= lengths - AT_LENGTH).astype(float)
        taut, _ = settle(x0, taut, p, k, family, function, extra)
    else:
        taut = np.asarray(taut0, float).copy()
    x, t = x0.copy(), t0
    ts, xs, modes, events = [np.array([t0])], [x0[None, :]], [taut[None, :]], []
    counts = np.zeros(3, dtype=np.int64)
    wall, recent, window = 0.0, [], None
    while True:
        res = integrate.integrate(function, [None, p, k, taut, *extra], x, layout, method_name=method,
                                  family=family, t0=t, progress=progress, stall_window=window, **settings)
        window = res.stall_window
        counts += (res.n_eval, res.n_accept, res.n_reject)
        wall += res.wall_s
        ts.append(res.t[1:])
        xs.append(res.x[1:])
        modes.append(np.repeat(taut[None, :], len(res.t) - 1, axis=0))
        if res.status is not Status.EVENT:
            return HybridRun(np.concatenate(ts), np.vstack(xs), np.vstack(modes), res.status, res.stop_t,
                             res.stop_x, res.stop_index, res.stop_value, events, *counts.tolist(), wall)
        t, x, i = res.stop_t, res.stop_x, res.stop_index
        recent = [s for s in recent if s > t - CHATTER_WINDOW] + [t]
        if len(recent) > CHATTER_EVENTS:
            return HybridRun(np.concatenate(ts), np.vstack(xs), np.vstack(modes), Status.CHATTERING, t, x, i,
                             float(len(recent)), events, *counts.tolist(), wall)
        if taut[i]:  # its tension turned negative: it goes slack
            taut = taut.copy()
            taut[i] = 0.0
            events.append(HybridEvent(t, EventKind.RELEASE, [i], f"cable {i} went slack at t = {t:.6g} s"))
        else:  # it reached its length while growing: an inelastic impact
            plant, held = x[:xl.size], x[xl.size:]  # the slack state, and a held command (which no impact moves)
            T_before = float(energy(plant, p)[0])
            plant, taut, lam = impact(plant, p, family, lay, xl)
            loss = T_before - float(energy(plant, p)[0])
            x = np.concatenate([plant, held])
            hit = [int(j) for j in np.flatnonzero(taut)]
            events.append(HybridEvent(t, EventKind.IMPACT, hit, (
                f"cable {i} snapped taut at t = {t:.6g} s: impact on cables {hit}, impulses "
                f"{np.round(lam[hit], 4).tolist()} N s, kinetic energy lost {loss:.4g} J of {T_before:.4g} J"), loss))
        taut, released = settle(x, taut, p, k, family, function, extra)
        for j in released:
            events.append(HybridEvent(t, EventKind.RELEASE, [j], f"cable {j} went slack at t = {t:.6g} s"))
        ts.append(np.array([t]))
        xs.append(x[None, :])
        modes.append(taut[None, :])
