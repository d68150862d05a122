"""Events as data in the trajectory file (cablesus/output/events.py, outputs.py; docs/interface.md).

Kinds of check: *round trip* (kind, time and numbers of every event of a real run, written to a file by the
function ``cablesus simulate --out`` uses and read back) and *independent reference* (each interval
finder's numbers against the file's own records: the interval is the run of records in which the condition
holds, its minimum and when are those of the records; the clearance pair is recomputed from the positions).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from cablesus.output.events import DATA_KEYS, Event, EventKind
from cablesus.output.outputs import event_arrays, npz_bytes, read_events
from cablesus.output.readouts import min_quad_distance
from cablesus.output.view import RunFileError, read_run
from cablesus.run import simulate
from cablesus.scenario import config


def _written(tmp_path, doc: dict, name: str):
    """A run of the scenario ``doc``, its trajectory file (as ``cablesus simulate --out`` writes it) read back."""
    sc = config.from_document(doc)
    traj = simulate.run(sc)
    path = tmp_path / f"{name}.npz"
    path.write_bytes(npz_bytes(traj, simulate.signals(traj, sc), sc))
    with np.load(path) as data:
        return traj, {k: data[k] for k in data.files}


@pytest.fixture(scope="module")
def slack(tmp_path_factory):
    """The paper's scenario on slack cables: slack, impact and clearance events in its first 0.15 s."""
    return _written(tmp_path_factory.mktemp("slack"), {"simulation": {"t_final": 0.15, "cable_model": "slack"}},
                    "slack")


@pytest.fixture(scope="module")
def rigid(tmp_path_factory):
    """The paper's scenario on rigid cables: two cables push in its first 0.2 s; the quadrotors are close."""
    return _written(tmp_path_factory.mktemp("rigid"), {"simulation": {"t_final": 0.3}}, "rigid")


def _as_json(data: dict) -> str:
    return json.dumps(data, default=lambda v: v.tolist(), sort_keys=True)


@pytest.mark.parametrize("case, kinds", [("slack", {"slack", "impact", "clearance"}),
                                         ("rigid", {"pushing", "clearance"})])
def test_every_event_round_trips_through_the_file(case, kinds, request):
    traj, run = request.getfixturevalue(case)
    assert {str(e.kind) for e in traj.events} == kinds
    assert run["event_kind"].dtype.kind == "U" and run["event_t"].dtype == np.float64
    assert run["event_data"].dtype.kind == "U"  # plain strings: np.load needs no pickle
    back = read_events(run)
    assert len(back) == len(traj.events) == len(run["events"])
    for got, want, message in zip(back, traj.events, run["events"]):
        assert got.kind == want.kind and isinstance(got.kind, EventKind)
        assert got.t == want.t  # bitwise: float64 both ways
        assert got.message == want.message == message  # the text key is unchanged, entry for entry
        assert _as_json(got.data) == _as_json(want.data)
    for e in back:
        if e.kind in DATA_KEYS:
            assert set(e.data) == set(DATA_KEYS[e.kind]), e


def _interval(t, mask, e: Event) -> np.ndarray:
    """The rows of the event's interval, checked to be a maximal run of ``mask``."""
    j, k = np.searchsorted(t, e.t), np.searchsorted(t, e.data["t_end"])
    assert t[j] == e.t and t[k] == e.data["t_end"]
    assert mask[j:k + 1].all()
    assert (j == 0 or not mask[j - 1]) and (k == len(t) - 1 or not mask[k + 1])
    return np.arange(j, k + 1)


def test_slack_numbers_are_the_records(slack):
    _, run = slack
    t, taut, dist = run["t"], run["cable_taut"], run["distance"]
    events = [e for e in read_events(run) if e.kind == EventKind.SLACK]
    assert len(events) >= 3
    for e in events:
        i = e.data["cable"]
        rows = _interval(t, ~taut[:, i], e)
        assert e.data["distance_min"] == dist[rows, i].min()
        assert dist[np.searchsorted(t, e.data["t_min"]), i] == e.data["distance_min"]
        assert f"cable {i} slack" in e.message and f"{e.data['distance_min']:.4f} m" in e.message
    # every slack record belongs to one event of its cable
    covered = np.zeros_like(taut)
    for e in events:
        covered[np.searchsorted(t, e.t):np.searchsorted(t, e.data["t_end"]) + 1, e.data["cable"]] = True
    assert np.array_equal(covered, ~taut)


def test_pushing_numbers_are_the_records(rigid):
    _, run = rigid
    t, T = run["t"], run["cable_tension"]
    events = [e for e in read_events(run) if e.kind == EventKind.PUSHING]
    assert {e.data["cable"] for e in events} == {1, 2}
    for e in events:
        i = e.data["cable"]
        rows = _interval(t, T[:, i] < 0, e)
        assert e.data["tension_min"] == T[rows, i].min() < 0
        assert T[np.searchsorted(t, e.data["t_min"]), i] == e.data["tension_min"]
        assert f"{e.data['tension_min']:.3g} N" in e.message
    assert sum(len(_interval(t, T[:, e.data["cable"]] < 0, e)) for e in events) == int((T < 0).sum())


@pytest.mark.parametrize("case", ["slack", "rigid"])
def test_clearance_numbers_are_the_records(case, request):
    _, run = request.getfixturevalue(case)
    t, d = run["t"], run["min_quad_distance"]
    clearance = float(config.from_document({}).settings.clearance)
    events = [e for e in read_events(run) if e.kind == EventKind.CLEARANCE]
    assert events
    cables = {"distance": run["distance"]} if "distance" in run else None
    pos_d, pairs = min_quad_distance(run["x"], run["p"], cables)
    assert np.array_equal(pos_d, d)
    for e in events:
        rows = _interval(t, d < clearance, e)
        assert e.data["distance_min"] == d[rows].min() and e.data["clearance"] == clearance
        j = np.searchsorted(t, e.data["t_min"])
        assert d[j] == e.data["distance_min"] and e.data["pair"] == pairs[j].tolist()
    assert sum(len(_interval(t, d < clearance, e)) for e in events) == int((d < clearance).sum())


def test_no_events_and_an_older_file():
    empty = event_arrays([])
    assert all(len(a) == 0 for a in empty.values())
    assert read_events({**empty, "events": np.array([], dtype=str)}) == []
    assert read_events({"events": np.array(["cable 1 slack for t in ..."])}) is None  # written before


def test_arrays_that_disagree_are_refused_in_one_line(slack, tmp_path):
    _, run = slack
    n = len(run["events"])
    path = tmp_path / "bad.npz"
    np.savez(path, **dict(run, event_t=run["event_t"][:-1]))
    with pytest.raises(RunFileError, match=f"events: {n} messages but {n} kinds, {n - 1} times") as info:
        read_run(path)
    assert "\n" not in str(info.value)
    np.savez(path, **dict(run, event_data=np.array(["[1]"] * len(run["events"]))))
    with pytest.raises(RunFileError, match="event_data: not a JSON object"):
        read_run(path)


def test_the_viewer_takes_the_events_from_the_file(slack):
    """The page's events are the file's (the impacts included), not recomputed from the records."""
    from cablesus.output.view import page_data

    _, run = slack
    marks = page_data(run)["events"]
    assert [(m["kind"], m["t0"]) for m in marks] == list(zip(run["event_kind"].tolist(), run["event_t"].tolist()))
    assert [m["message"] for m in marks] == run["events"].tolist()

