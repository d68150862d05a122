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

The rules are :class:`SlackCables`, the modes that the segmented runner
(cablesus.run.segments) resolves events with: :func:`run` here, and each sample
of the predictive controller over slack cables (cablesus.mpc.closed_loop).
"""

from __future__ import annotations

import itertools

import numpy as np

from cablesus.driver_contract import Status
from cablesus.layout import slack_state
from cablesus.model import loader
from cablesus.output.events import Event, EventKind
from cablesus.run import integrate, integrators, segments
from cablesus.run import rotors as rotor_stage

CHATTER_EVENTS, CHATTER_WINDOW = 50, 1e-3
AT_LENGTH = 1e-9  # m: a cable this close to its length is a candidate in an impact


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


def release_event(t: float, cable: int) -> Event:
    """RELEASE: taut cable ``cable`` went slack at t."""
    return Event(t, EventKind.RELEASE, f"cable {cable} went slack at t = {t:.6g} s", {"cable": cable})


class SlackCables:
    """The taut/slack modes for the segmented runner (cablesus.run.segments.Modes): the mode is which cables
    are taut (1.0), an input of ``function`` after (x, p, k); the events are resolved by the rules of the
    module doc.  One per run: it keeps the chattering rule's recent events."""

    def __init__(self, p: np.ndarray, k: np.ndarray, lay, family, function: str = "closed_loop_slack") -> None:
        self.p, self.k, self.lay, self.family, self.function = p, k, lay, family, function
        self.xl = slack_state(lay.n)
        self.energy = _fns(family, function)[2]
        self.recent: list[float] = []  # the events' times within CHATTER_WINDOW of the last

    def first(self, x: np.ndarray, held: tuple) -> np.ndarray:
        """The cables at their length, then settled."""
        taut = (x[self.xl.slice("rho")] >= _lengths(self.p, self.lay) - AT_LENGTH).astype(float)
        return settle(x, taut, self.p, self.k, self.family, self.function, held)[0]

    def resolve(self, t: float, x: np.ndarray, guard: int, taut: np.ndarray, held: tuple) -> segments.Resolved:
        """Cable ``guard``'s event at (t, x): a release or an impact, then the tensions settled."""
        self.recent = [s for s in self.recent if s > t - CHATTER_WINDOW] + [t]
        if len(self.recent) > CHATTER_EVENTS:
            return segments.Resolved(x, taut, [], (Status.CHATTERING, float(len(self.recent))))
        if taut[guard]:  # its tension turned negative: it goes slack
            taut = taut.copy()
            taut[guard] = 0.0
            events = [release_event(t, guard)]
        else:  # it reached its length while growing: an inelastic impact
            x, taut, event = self._impact(t, x, guard)
            events = [event]
        taut, released = settle(x, taut, self.p, self.k, self.family, self.function, held)
        return segments.Resolved(x, taut, events + [release_event(t, j) for j in released])

    def _impact(self, t: float, x: np.ndarray, cable: int) -> tuple[np.ndarray, np.ndarray, Event]:
        xl, p = self.xl, self.p
        plant, held = x[:xl.size], x[xl.size:]  # the slack state; rotor thrusts, a held command: no impact moves
        before = float(self.energy(plant, p)[0])
        plant, taut, lam = impact(plant, p, self.family, self.lay, xl)
        loss = before - float(self.energy(plant, p)[0])
        hit = [int(j) for j in np.flatnonzero(taut)]
        event = Event(t, EventKind.IMPACT, (
            f"cable {cable} snapped taut at t = {t:.6g} s: impact on cables {hit}, impulses "
            f"{np.round(lam[hit], 4).tolist()} N s, kinetic energy lost {loss:.4g} J of {before:.4g} J"),
            {"cable": cable, "cables": hit, "impulses": [float(v) for v in lam[hit]], "energy_lost": loss,
             "energy_before": before})
        return np.concatenate([plant, held]), taut, event


def run(x0: np.ndarray, p, k, lay, family, settings: dict, method: str = integrators.DEFAULT,
        progress=None, rotors: bool = False) -> integrate.Result:
    """Integrate the slack-cable closed loop (``closed_loop_slack``) from x0 (an x_slack) at t = 0 through its
    events to settings["t_final"], starting with the cables at their length taut (then settled).  ``rotors``:
    ``closed_loop_slack_rotors`` on rotor_state(x_slack) instead (x0 ends with the rotors' thrusts, which an
    impact leaves as they are: they follow the x_slack entries, as a held command does)."""
    function = rotor_stage.loop("closed_loop_slack", rotors)
    loop = segments.Loop(function, (p, k), rotor_stage.state(slack_state(lay.n), lay.n, rotors),
                         SlackCables(p, k, lay, family, function))
    return segments.run(loop, x0, settings, method=method, family=family, progress=progress)
