"""The hybrid run's rules and the events' figures, each checked where a small bug would hide.

Kinds of check: *property* (the located guard root is a root, to the location's tolerance) and
*contract* (the slack model releases the most negative tension first; the clearance event reports the
interval's smallest distance; events that pile up end the run, by the chattering rule or, without it,
by the stall budget).
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from helpers import EXAMPLES

from cablesus.layout import slack_state
from cablesus.output.events import clearance_intervals
from cablesus.run import hybrid, integrate, simulate
from cablesus.scenario import config, values


def test_the_located_event_is_a_root_of_its_guard():
    """The paper's scenario with real cables: the first event is located within EVENT_TOL = 1e-10 s of its
    guard's root, i.e. |guard| <= |d guard/dt| EVENT_TOL at the located state (about 6e-7 N here, the tension
    falling at 6e3 N/s; a bisection stopped at 1e-6 s would leave up to 6e-3 N)."""
    sc = config.from_document({"simulation": {"cable_model": "slack", "t_final": 0.2}})
    n, xl = sc.n, slack_state(sc.n)
    x0 = np.concatenate([sc.x0, sc.distance0, np.zeros(n)])
    taut = np.ones(n)
    taut, _ = hybrid.settle(x0, taut, sc.p, sc.k, sc.family)
    res = integrate.integrate("closed_loop_slack", [None, sc.p, sc.k, taut], x0, xl, method_name="lie-dop853",
                              family=sc.family, **sc.settings.driver())
    assert res.status == "event"
    cl = hybrid._fns(sc.family)[0]  # noqa: SLF001 (the run's own closed loop)
    x = res.stop_x
    guard = np.asarray(cl(x, sc.p, sc.k, taut)[2]).ravel()
    rate = np.asarray(cl(x, sc.p, sc.k, taut)[0]).ravel()
    assert np.isfinite(rate).all()
    h = 1e-6  # s: the guard's rate along the flow, by central differences
    ahead, behind = (np.asarray(cl(x + s * h * rate, sc.p, sc.k, taut)[2]).ravel() for s in (1, -1))
    guard_rate = (ahead - behind)[res.stop_index] / (2 * h)
    assert abs(guard_rate) > 0
    assert abs(guard[res.stop_index]) <= abs(guard_rate) * integrate.EVENT_TOL, (guard[res.stop_index], guard_rate)


class _FakeLoop:
    """Tensions that depend on the mode: releasing cable 1 (the most negative) lets cable 0 pull again."""

    def __call__(self, x, p, k, taut, *extra):
        taut = np.asarray(taut, float)
        T = np.array([-1.0, -3.0, 2.0]) if taut[1] else np.array([0.5, 0.0, 2.0])
        return None, T * taut


def test_the_slack_model_releases_the_most_negative_tension_first(monkeypatch):
    monkeypatch.setattr(hybrid, "_fns", lambda family, function="closed_loop_slack": (_FakeLoop(), None, None))
    taut, released = hybrid.settle(np.zeros(1), np.ones(3), None, None, None)
    assert released == [1] and taut.tolist() == [1.0, 0.0, 1.0]


def test_the_clearance_event_reports_the_smallest_distance():
    t = np.linspace(0.0, 1.0, 11)
    d = np.array([0.9, 0.45, 0.3, 0.2, 0.35, 0.6, 0.7, 0.4, 0.41, 0.8, 0.9])
    pair = np.tile([0, 1], (len(t), 1))
    events = clearance_intervals(t, d, pair, 0.5)
    assert len(events) == 2
    assert "down to 0.200 m" in events[0].message and "t = 0.300 s" in events[0].message
    assert "down to 0.400 m" in events[1].message


def test_the_family_key_follows_the_derivation(monkeypatch):
    """An edited derivation (another sources hash) must key a new family for N != 3, never reuse a stale one."""
    from cablesus.model import family
    from derive import sources

    before = family._key(4)  # noqa: SLF001
    assert family._key(4) == before and family._key(5) != before  # noqa: SLF001
    monkeypatch.setattr(sources, "sources_hash", lambda: "an edited derivation")
    assert family._key(4) != before  # noqa: SLF001


def _four_with_real_cables() -> config.Loaded:
    """examples/scenarios/four.toml with slack cables: its cable events pile up at t = 0.0623 s, about 1e-8 s
    apart, each segment between them a couple of attempts."""
    doc = values.read_toml(EXAMPLES / "four.toml")
    doc["simulation"].update(cable_model="slack", t_final=2.0)
    return config.from_document(doc)


def test_events_that_pile_up_meet_the_chattering_rule():
    traj = simulate.run(_four_with_real_cables())
    assert traj.status == "chattering" and traj.stop_reason.startswith("chattering at t = 0.0623"), traj.stop_reason


@pytest.mark.timeout(90)  # a stall window that each restart at an event opened afresh never filled: this hung
def test_events_that_pile_up_still_stall_without_the_chattering_rule(monkeypatch):
    """With the chattering rule out of the way, the stall budget must end the pile-up, as "stalled" with the
    data so far: its window spans the restarts at events.  A window of 200 attempts (4 ms of t at the
    default max_steps_per_second) keeps this short; the default 2000 would take some 2000 restarts."""
    monkeypatch.setattr(hybrid, "CHATTER_EVENTS", 10**9)
    monkeypatch.setattr(integrate, "STALL_WINDOW", 200)
    started = time.perf_counter()
    traj = simulate.run(_four_with_real_cables())
    assert time.perf_counter() - started < 60
    assert traj.status == "stalled" and traj.stop_reason.startswith("stalled at t = 0.0623"), traj.stop_reason
    assert "200 attempts advanced t by less than 0.004 s" in traj.stop_reason
    assert len([e for e in traj.events if e.kind == "impact"]) > 50  # more than the chattering rule lets by
    assert traj.t[-1] == pytest.approx(0.0623, abs=1e-4) and np.isfinite(traj.x).all()
    assert len(traj.cables["distance"]) == len(traj.t)
