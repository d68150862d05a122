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
run with one line, so it can never stall.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from cablesus import integrate, loader
from cablesus.layout import slack_state

CHATTER_EVENTS, CHATTER_WINDOW = 50, 1e-3
AT_LENGTH = 1e-9  # m: a cable this close to its length is a candidate in an impact


@dataclass
class HybridEvent:
    t: float
    kind: str          # "slack" (a cable went slack), "impact" (cables snapped taut)
    cables: list[int]
    message: str
    energy_loss: float = 0.0


@dataclass
class HybridRun:
    t: np.ndarray
    x: np.ndarray                 # x_slack records
    taut: np.ndarray              # (n, N) the mode at each record
    status: str
    stop_t: float
    stop_x: np.ndarray | None
    stop_index: int
    stop_value: float
    events: list[HybridEvent] = field(default_factory=list)
    n_eval: int = 0
    n_accept: int = 0
    n_reject: int = 0
    wall_s: float = 0.0


def _fns(family):
    return (loader.load("closed_loop_slack", family=family), loader.load("slack_impact", family=family),
            loader.load("slack_energy", family=family))


def _lengths(p: np.ndarray, lay) -> np.ndarray:
    return np.array([lay.p.unpack(p)[f"l_{i}"][0] for i in lay.quadrotors()])


def settle(x: np.ndarray, taut: np.ndarray, p, k, family) -> tuple[np.ndarray, list[int]]:
    """Release taut cables whose tension would be negative, most negative first, until none is."""
    cl = _fns(family)[0]
    taut = taut.copy()
    released = []
    for _ in range(len(taut)):
        T = np.asarray(cl(x, p, k, taut)[1]).ravel()
        neg = np.flatnonzero((taut == 1) & (T < 0))
        if not len(neg):
            break
        worst = int(neg[np.argmin(T[neg])])
        taut[worst] = 0.0
        released.append(worst)
    return taut, released


def impact(x: np.ndarray, p, family, lay, xl) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The post-impact state, mode and impulses: the complementarity solution over the cables at length."""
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


def run(x0: np.ndarray, p, k, lay, family, settings: dict, method: str = "lie-dop853",
        progress=None) -> HybridRun:
    """Integrate the slack-cable closed loop from x0 (an x_slack) through its events, to t_final."""
    xl = slack_state(lay.n)
    cl, _, energy = _fns(family)
    lengths = _lengths(p, lay)
    taut = (x0[xl.slice("rho")] >= lengths - AT_LENGTH).astype(float)
    taut, _ = settle(x0, taut, p, k, family)
    x, t = x0.copy(), 0.0
    ts, xs, modes, events = [np.array([0.0])], [x0[None, :]], [taut[None, :]], []
    counts = np.zeros(3, dtype=np.int64)
    wall, recent = 0.0, []
    while True:
        res = integrate.integrate("closed_loop_slack", [None, p, k, taut], x, xl, method_name=method,
                                  family=family, t0=t, progress=progress, **settings)
        counts += (res.n_eval, res.n_accept, res.n_reject)
        wall += res.wall_s
        ts.append(res.t[1:])
        xs.append(res.x[1:])
        modes.append(np.repeat(taut[None, :], len(res.t) - 1, axis=0))
        if res.status != "event":
            return HybridRun(np.concatenate(ts), np.vstack(xs), np.vstack(modes), res.status, res.stop_t,
                             res.stop_x, res.stop_index, res.stop_value, events, *counts.tolist(), wall)
        t, x, i = res.stop_t, res.stop_x, res.stop_index
        recent = [s for s in recent if s > t - CHATTER_WINDOW] + [t]
        if len(recent) > CHATTER_EVENTS:
            return HybridRun(np.concatenate(ts), np.vstack(xs), np.vstack(modes), "chattering", t, x, i,
                             float(len(recent)), events, *counts.tolist(), wall)
        if taut[i]:  # its tension turned negative: it goes slack
            taut = taut.copy()
            taut[i] = 0.0
            events.append(HybridEvent(t, "slack", [i], f"cable {i} went slack at t = {t:.6g} s"))
        else:  # it reached its length while growing: an inelastic impact
            T_before = float(energy(x, p)[0])
            x, taut, lam = impact(x, p, family, lay, xl)
            loss = T_before - float(energy(x, p)[0])
            hit = [int(j) for j in np.flatnonzero(taut)]
            events.append(HybridEvent(t, "impact", hit, (
                f"cable {i} snapped taut at t = {t:.6g} s: impact on cables {hit}, impulses "
                f"{np.round(lam[hit], 4).tolist()} N s, kinetic energy lost {loss:.4g} J"), loss))
        taut, released = settle(x, taut, p, k, family)
        for j in released:
            events.append(HybridEvent(t, "slack", [j], f"cable {j} went slack at t = {t:.6g} s"))
        ts.append(np.array([t]))
        xs.append(x[None, :])
        modes.append(taut[None, :])
