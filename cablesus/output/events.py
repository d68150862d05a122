"""What a run reports besides its records: events, each of one kind with one meaning.

"Slack" names one thing only: a real cable of the slack-cable model
(``simulation.cable_model = "slack"``) that is not taut.  A rigid cable whose
tension goes negative is *pushing*, which a real cable cannot do; the instant
a slack-cable model's cable leaves the taut mode is its *release*, and the
instant it snaps taut again an *impact*.  A quadrotor whose rotors (``[quadrotor.rotors]``)
cannot give what its controller asks is *saturated*.
"""

from __future__ import annotations

from dataclasses import dataclass, field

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
    SATURATED = "saturated"  # an interval in which a quadrotor's rotor commands fall short of its demands


@dataclass
class Event:
    """Something a run reports: when (the start of an interval), its kind, one line saying what, and the
    numbers that line is made of (``data``: names to numbers or lists of numbers, e.g. ``t_end``, ``cable``,
    ``status``), which the trajectory file and the viewer read instead of parsing the line."""

    t: float
    kind: EventKind
    message: str
    data: dict = field(default_factory=dict)


DATA_KEYS: dict[EventKind, tuple[str, ...]] = {
    EventKind.SLACK: ("cable", "t_end", "distance_min", "t_min"),
    EventKind.PUSHING: ("cable", "t_end", "tension_min", "t_min"),
    EventKind.CLEARANCE: ("t_end", "distance_min", "pair", "t_min", "clearance"),
    EventKind.SATURATED: ("quadrotor", "t_end", "shortfall_max", "t_max"),
}
"""The numbers the interval finders below put in ``Event.data`` (docs/interface.md prints them).  The kinds
reported at an instant (release, impact, mpc) carry the numbers of their own message."""


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """The runs of True in a 1-D mask, as (first, last) indices, both inclusive."""
    edges = np.flatnonzero(np.diff(np.r_[0, np.asarray(mask, dtype=int), 0]))
    return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2])]


def slack_intervals(t: np.ndarray, taut: np.ndarray, distance: np.ndarray) -> list[Event]:
    """SLACK: one event per interval in which cable i is not taut (``taut``, ``distance``: (n, N)); its data:
    ``cable``, ``t_end`` (the interval's last record), ``distance_min`` and when (``t_min``)."""
    events = []
    for i in range(taut.shape[1]):
        for j, k in runs(~taut[:, i]):
            worst = j + int(np.argmin(distance[j:k + 1, i]))
            d = {"cable": i, "t_end": float(t[k]), "distance_min": float(distance[worst, i]),
                 "t_min": float(t[worst])}
            events.append(Event(t[j], EventKind.SLACK, (
                f"cable {i} slack for t in [{t[j]:.4f}, {d['t_end']:.4f}] s, its distance down to "
                f"{d['distance_min']:.4f} m"), d))
    return events


def pushing_intervals(t: np.ndarray, tension: np.ndarray) -> list[Event]:
    """PUSHING: one event per interval in which a rigid cable's actual tension (n, N) is negative; its data:
    ``cable``, ``t_end``, the most negative tension ``tension_min`` and when (``t_min``)."""
    events = []
    for i in range(tension.shape[1]):
        for j, k in runs(tension[:, i] < 0):
            worst = j + int(np.argmin(tension[j:k + 1, i]))
            d = {"cable": i, "t_end": float(t[k]), "tension_min": float(tension[worst, i]),
                 "t_min": float(t[worst])}
            events.append(Event(t[j], EventKind.PUSHING, (
                f"cable {i} pushes (its tension is negative: a real cable would go slack) for t in "
                f"[{t[j]:.3f}, {d['t_end']:.3f}] s, down to {d['tension_min']:.3g} N at t = {d['t_min']:.3f} s"), d))
    return sorted(events, key=lambda ev: ev.t)


def clearance_intervals(t: np.ndarray, distance: np.ndarray, pair: np.ndarray, clearance: float) -> list[Event]:
    """CLEARANCE: one event per interval in which the closest two quadrotors (``distance``, ``pair`` per
    record) are nearer than ``clearance``; its data: ``t_end``, the interval's smallest distance
    ``distance_min``, the two quadrotors (``pair``) and when (``t_min``), and the ``clearance`` itself."""
    events = []
    for j, k in runs(distance < clearance):
        worst = j + int(np.argmin(distance[j:k + 1]))
        a, b = (int(q) for q in pair[worst])
        d = {"t_end": float(t[k]), "distance_min": float(distance[worst]), "pair": [a, b],
             "t_min": float(t[worst]), "clearance": float(clearance)}
        events.append(Event(t[j], EventKind.CLEARANCE, (
            f"quadrotors closer than simulation.clearance = {clearance:g} m for t in "
            f"[{t[j]:.3f}, {d['t_end']:.3f}] s, down to {d['distance_min']:.3f} m (quadrotors {a} and {b}, "
            f"t = {d['t_min']:.3f} s)"), d))
    return events


def saturation_intervals(t: np.ndarray, saturated: np.ndarray, shortfall: np.ndarray) -> list[Event]:
    """SATURATED: one event per interval in which quadrotor i is saturated (``saturated``, ``shortfall``: (n, N),
    cablesus.run.rotors); its data: ``quadrotor``, ``t_end``, the largest shortfall ``shortfall_max`` (N: how
    far a rotor's command is from its demand) and when (``t_max``)."""
    events = []
    for i in range(saturated.shape[1]):
        for j, k in runs(saturated[:, i]):
            worst = j + int(np.argmax(shortfall[j:k + 1, i]))
            d = {"quadrotor": i, "t_end": float(t[k]), "shortfall_max": float(shortfall[worst, i]),
                 "t_max": float(t[worst])}
            events.append(Event(t[j], EventKind.SATURATED, (
                f"quadrotor {i} saturated (its rotors cannot give the commanded thrust and moments) for t in "
                f"[{t[j]:.3f}, {d['t_end']:.3f}] s, a rotor up to {d['shortfall_max']:.3g} N short at "
                f"t = {d['t_max']:.3f} s"), d))
    return sorted(events, key=lambda ev: ev.t)
