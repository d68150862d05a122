"""What a run reports besides its records: events, each of one kind with one meaning.

"Slack" names one thing only: a real cable of the slack-cable model
(``simulation.cable_model = "slack"``) that is not taut.  A rigid cable whose
tension goes negative is *pushing*, which a real cable cannot do; the instant
a slack-cable model's cable leaves the taut mode is its *release*, and the
instant it snaps taut again an *impact*.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cablesus.driver_contract import NamedEnum


class EventKind(NamedEnum):
    """The kinds of event; each value is the string that files and messages carry."""

    SLACK = "slack"          # an interval in which a cable of the slack-cable model is slack
    RELEASE = "release"      # a taut cable of the slack-cable model goes slack (its tension reached zero)
    IMPACT = "impact"        # slack cables snap taut (an inelastic impact)
    PUSHING = "pushing"      # an interval in which a rigid cable's tension is negative: it pushes
    CLEARANCE = "clearance"  # an interval in which two quadrotors are closer than simulation.clearance
    MPC = "mpc"              # the predictive controller fell back (a failed solve)


@dataclass
class Event:
    """Something a run reports: when (the start of an interval), its kind, and one line saying what."""

    t: float
    kind: EventKind
    message: str


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """The runs of True in a 1-D mask, as (first, last) indices, both inclusive."""
    edges = np.flatnonzero(np.diff(np.r_[0, np.asarray(mask, dtype=int), 0]))
    return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2])]


def slack_intervals(t: np.ndarray, taut: np.ndarray, distance: np.ndarray) -> list[Event]:
    """SLACK: one event per interval in which cable i is not taut (``taut``, ``distance``: (n, N))."""
    events = []
    for i in range(taut.shape[1]):
        for j, k in runs(~taut[:, i]):
            events.append(Event(t[j], EventKind.SLACK, (
                f"cable {i} slack for t in [{t[j]:.4f}, {t[k]:.4f}] s, its distance down to "
                f"{distance[j:k + 1, i].min():.4f} m")))
    return events


def pushing_intervals(t: np.ndarray, tension: np.ndarray) -> list[Event]:
    """PUSHING: one event per interval in which a rigid cable's actual tension (n, N) is negative."""
    events = []
    for i in range(tension.shape[1]):
        for j, k in runs(tension[:, i] < 0):
            worst = j + int(np.argmin(tension[j:k + 1, i]))
            events.append(Event(t[j], EventKind.PUSHING, (
                f"cable {i} pushes (its tension is negative: a real cable would go slack) for t in "
                f"[{t[j]:.3f}, {t[k]:.3f}] s, down to {tension[worst, i]:.3g} N at t = {t[worst]:.3f} s")))
    return sorted(events, key=lambda ev: ev.t)


def clearance_intervals(t: np.ndarray, distance: np.ndarray, pair: np.ndarray, clearance: float) -> list[Event]:
    """CLEARANCE: one event per interval in which the closest two quadrotors (``distance``, ``pair`` per
    record) are nearer than ``clearance``, with the interval's smallest distance and where it was."""
    events = []
    for j, k in runs(distance < clearance):
        worst = j + int(np.argmin(distance[j:k + 1]))
        a, b = pair[worst]
        events.append(Event(t[j], EventKind.CLEARANCE, (
            f"quadrotors closer than simulation.clearance = {clearance:g} m for t in "
            f"[{t[j]:.3f}, {t[k]:.3f}] s, down to {distance[worst]:.3f} m (quadrotors {a} and {b}, "
            f"t = {t[worst]:.3f} s)")))
    return events
