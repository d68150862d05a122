"""The interactive viewer in a real headless Chromium (cablesus/output/view.py, docs/viewer.md).

Kinds of check: *contract* (one self-contained file, nothing fetched, the test hook
``window.cablesusViewer``, the CLI) and *independent reference* (the poses the page
shows are recomputed here from the trajectory file, with the contract's layout).
Chromium is Debian's, which ``make test`` installs where it is missing; outside CI a
machine without it skips these tests with that reason, and in CI they fail instead.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT

from cablesus import cli

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
FLAGS = ["--no-sandbox", "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--no-first-run", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]

if not Path(CHROMIUM).exists():
    if os.environ.get("CI"):
        raise RuntimeError("CI needs Debian's chromium for the viewer tests: make test installs it (make browser)")
    pytest.skip("Debian's chromium is not installed (apt-get install chromium, or make browser)",
                allow_module_level=True)


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        yield b
        b.close()


def _run(tmp: Path, scenario: str | None, t_final: str, name: str) -> tuple[Path, dict]:
    out, html = tmp / f"{name}.npz", tmp / f"{name}.html"
    args = ["simulate", *([scenario] if scenario else []), "--t-final", t_final, "--out", str(out),
            "--html", str(html), "--quiet"]
    assert cli.main(args) in (0, 1)
    with np.load(out) as data:
        return html, {k: data[k] for k in data.files}


def _open(browser, html: Path):
    page = browser.new_page(viewport={"width": 1200, "height": 800})
    errors, requests = [], []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("request", lambda r: requests.append(r.url))
    page.goto(html.as_uri())
    page.wait_for_function("window.cablesusViewer !== undefined", timeout=20000)
    return page, errors, requests


def _expected_pose(run: dict, j: int) -> dict:
    """From the file's x and scenario, by the contract's offsets (not through cablesus.output.view)."""
    import tomllib

    x, n = run["x"][j], run["cable_tension"].shape[1]
    doc = tomllib.loads(str(run["scenario"]))
    R = x[6:15].reshape(3, 3)
    o = x[0:3]
    quads = []
    for i in range(n):
        q = x[22 + 18 * i:25 + 18 * i]
        att = o + R @ np.array(doc["quadrotor"][i]["attachment"])
        dist = run["distance"][j, i] if "distance" in run else doc["quadrotor"][i]["cable_length"]
        quads.append(att + dist * q)
    return {"t": run["t"][j], "plate": o, "plate_R": R.reshape(-1), "ball": o + R @ np.r_[x[18:20], 0.0],
            "quads": np.array(quads)}


@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("paper"), None, "20", "paper")


def test_the_paper_run_is_one_small_offline_file(paper, browser):
    html, run = paper
    assert html.stat().st_size <= 5e6  # the paper's 20 s at the default record_dt
    text = html.read_text()
    assert "http://" not in text.split("window.CABLESUS_DATA")[1][:200] and "<script src" not in text
    page, errors, requests = _open(browser, html)
    assert errors == [] and all(r.startswith("file:") for r in requests), (errors, requests)
    assert page.evaluate("window.cablesusViewer.t_final") == pytest.approx(float(run["t"][-1]))
    page.close()


@pytest.mark.parametrize("t", [0.0, 0.137, 3.3, 12.5, 20.0])
def test_seek_shows_the_recorded_pose(paper, browser, t):
    html, run = paper
    page, errors, _ = _open(browser, html)
    shown = page.evaluate(f"window.cablesusViewer.seek({t})")
    j = int(np.argmin(np.abs(run["t"] - t)))
    assert shown == pytest.approx(run["t"][j], abs=1e-6)
    got, want = page.evaluate("window.cablesusViewer.pose()"), _expected_pose(run, j)
    for key in ("plate", "plate_R", "ball", "quads"):
        assert np.allclose(np.asarray(got[key]), want[key], rtol=1e-5, atol=2e-6), key
    # and what is drawn: the scene's own objects (float32 in three.js)
    drawn = page.evaluate("window.cablesusViewer.drawn()")
    for key in ("plate", "plate_R", "ball", "quads"):
        assert np.allclose(np.asarray(drawn[key]), want[key], rtol=1e-5, atol=1e-5), key
    assert np.allclose(np.asarray(drawn["cable_ends"]), want["quads"], rtol=1e-5, atol=1e-5)
    assert errors == []
    page.close()


def test_any_n_and_slack_cables(tmp_path, browser):
    scenario = tmp_path / "four_slack.toml"
    scenario.write_text((ROOT / "examples" / "scenarios" / "four.toml").read_text()
                        .replace("[simulation]", '[simulation]\ncable_model = "slack"'))
    html, run = _run(tmp_path, str(scenario), "0.3", "four")
    page, errors, _ = _open(browser, html)
    j = int(np.argmax(~run["cable_taut"].all(axis=1)))  # a record with a slack cable
    page.evaluate(f"window.cablesusViewer.seek({float(run['t'][j])})")
    got, want = page.evaluate("window.cablesusViewer.pose()"), _expected_pose(run, j)
    assert len(got["quads"]) == 4 and np.allclose(got["quads"], want["quads"], rtol=1e-5, atol=2e-6)
    drawn = page.evaluate("window.cablesusViewer.drawn()")  # slack cables drawn at their real distance
    assert np.allclose(drawn["quads"], want["quads"], rtol=1e-5, atol=1e-5)
    assert np.allclose(drawn["cable_ends"], want["quads"], rtol=1e-5, atol=1e-5)
    kinds = page.evaluate("window.cablesusViewer.events.map(e => e.kind)")
    assert "slack" in kinds and errors == []
    page.close()


def test_mpc_run_draws_its_reference_path(tmp_path, browser):
    """A predictive-control run: the page draws the reference the file holds (read back from the scene)."""
    html, run = _run(tmp_path, str(ROOT / "examples" / "scenarios" / "transport.toml"), "1.0", "transport")
    page, errors, _ = _open(browser, html)
    drawn = np.asarray(page.evaluate("window.cablesusViewer.reference()")).reshape(-1, 3)
    assert drawn.shape == run["reference"].shape and np.allclose(drawn, run["reference"], atol=1e-5)
    assert np.abs(drawn[-1] - drawn[0]).max() > 0.01 and errors == []  # the path moves in the first second
    page.close()


SLACK_SCENARIO = '[simulation]\ncable_model = "slack"\n'  # the paper's: slack, impact, clearance by 0.15 s
MPC_FALLBACK = """[controller]
kind = "mpc"
[reference]
position = [0.3, -0.2, 0.0]
[initial]
R_p = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
W_p = [0.0, 0.0, 0.0]
q_0 = "commanded"
q_1 = "commanded"
q_2 = "commanded"
[mpc]
tension_min = 25.0
"""  # tension_min far above hover's: the plan is infeasible, the controller falls back (an "mpc" event)


@pytest.fixture(scope="module")
def slack_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("slack")
    (tmp / "slack.toml").write_text(SLACK_SCENARIO)
    return _run(tmp, str(tmp / "slack.toml"), "0.15", "slack")


def test_a_slack_cable_draws_its_quadrotor_at_its_distance(slack_run, browser):
    """The paper's start with slack cables: at the record where a cable is slackest (l_i - rho_i: tens of
    centimetres by 0.15 s), each quadrotor is drawn along its cable q_i at its own cable's distance rho_i from its
    attachment, not at l_i nor at another cable's distance (there they all differ by centimetres)."""
    import tomllib

    html, run = slack_run
    doc = tomllib.loads(str(run["scenario"]))
    n = run["distance"].shape[1]
    lengths = np.array([float(doc["quadrotor"][i]["cable_length"]) for i in range(n)])
    gap = lengths - run["distance"]
    j = int(np.argmax(gap.max(axis=1)))
    rho, x = run["distance"][j], run["x"][j]
    slackest = int(np.argmax(gap[j]))
    assert gap[j, slackest] > 0.1 and not run["cable_taut"][j, slackest], gap[j]
    assert all(abs(rho[i] - rho[m]) > 0.01 for i in range(n) for m in range(n) if m != i), rho  # a wrong one shows
    R, o = x[6:15].reshape(3, 3), x[0:3]
    page, errors, _ = _open(browser, html)
    assert page.evaluate(f"window.cablesusViewer.seek({float(run['t'][j])})") == pytest.approx(run["t"][j], abs=1e-6)
    shown, drawn = page.evaluate("window.cablesusViewer.pose()"), page.evaluate("window.cablesusViewer.drawn()")
    for i in range(n):
        att, q = o + R @ np.array(doc["quadrotor"][i]["attachment"]), x[22 + 18 * i:25 + 18 * i]
        for where in (shown["quads"][i], drawn["quads"][i], drawn["cable_ends"][i]):
            d = np.asarray(where) - att
            assert abs(np.linalg.norm(d) - rho[i]) <= 1e-5, (i, np.linalg.norm(d), rho[i], lengths[i])
            assert np.abs(d / np.linalg.norm(d) - q).max() <= 1e-5, i
    assert errors == []
    page.close()


def _file_marks(run: dict) -> list[tuple[str, float, float]]:
    """The marks a page should show for a file with its events as data: (kind, t0, t1), read here from the
    file's own keys (an instant's t1 is its t0), with the stop of a partial run at its last record."""
    import json

    marks = [(k, t, json.loads(d).get("t_end", t))
             for k, t, d in zip(run["event_kind"].tolist(), run["event_t"].tolist(), run["event_data"].tolist())]
    if not bool(run["complete"]):
        marks.append(("stop", float(run["t"][-1]), float(run["t"][-1])))
    return sorted(marks)


def _check_marks_are_drawn(page, run: dict) -> list[dict]:
    """The timeline's marks as laid out: each in its kind's lane, at its times' pixels, one colour per kind."""
    marks = page.evaluate("window.cablesusViewer.timeline()")
    t0, t1 = float(run["t"][0]), float(run["t"][-1])

    def px(t, track):  # a time's pixel on a lane's track (a run of one record: its left end)
        return track[0] + (track[1] - track[0]) * (t - t0) / max(t1 - t0, 1e-12)

    for m in marks:
        assert m["lane"] == m["kind"]
        if m["t1"] > m["t0"]:  # an interval: a bar from t0 to t1 (2 px at least)
            assert abs(m["left"] - px(m["t0"], m["track"])) <= 1, m
            assert abs(m["right"] - max(px(m["t1"], m["track"]), m["left"] + 2)) <= 1, m
        else:  # an instant: a tick centred on it
            assert abs((m["left"] + m["right"]) / 2 - px(m["t0"], m["track"])) <= 1 and m["right"] - m["left"] <= 4, m
    colour = {}
    for m in marks:
        colour.setdefault(m["kind"], set()).add(m["color"])
    assert all(len(c) == 1 for c in colour.values())
    assert len({c.pop() for c in colour.values()}) == len(colour)  # each kind its own colour
    return marks


@pytest.mark.parametrize("case", ["slack", "mpc"])
def test_the_timeline_marks_every_event_of_the_file(case, slack_run, browser, tmp_path):
    """Read back from the page: one mark per event of the file (kind, times), its message on hover and in
    the list."""
    if case == "slack":
        html, run = slack_run
        kinds = {"slack", "impact", "clearance"}
    else:
        (tmp_path / "fallback.toml").write_text(MPC_FALLBACK)
        html, run = _run(tmp_path, str(tmp_path / "fallback.toml"), "0.1", "fallback")
        kinds = {"mpc"}
    assert kinds <= set(run["event_kind"].tolist())
    page, errors, _ = _open(browser, html)
    marks = _check_marks_are_drawn(page, run)
    assert sorted((m["kind"], m["t0"], m["t1"]) for m in marks) == _file_marks(run)
    messages = run["events"].tolist() + ([] if bool(run["complete"]) else [str(run["stop_reason"])])
    assert sorted(m["title"].split(": ", 1)[1] for m in marks) == sorted(messages)  # the hover text
    items = page.locator("#eventlist li").all_inner_texts()
    assert len(items) == len(messages) and all(any(msg in item for item in items) for msg in messages)
    assert errors == []
    page.close()


ROTOR_SCENARIO = """[initial]
R_p = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
W_p = [0.0, 0.0, 0.0]
r_b = [0.08, -0.05]
v_b = [0.0, 0.0]
q_0 = "commanded"
q_1 = "commanded"
q_2 = "commanded"
R_1 = [[0.8660254037844387, -0.5, 0.0], [0.5, 0.8660254037844387, 0.0], [0.0, 0.0, 1.0]]
[gains]
kR = 1.0
kW = 0.16
eps = 1.0
k7 = 36.0
k8 = 12.0
""" + "".join("[[quadrotor]]\ninertia = [[0.0079, 0, 0], [0, 0.0079, 0], [0, 0, 0.0123]]\n[quadrotor.rotors]\n"
           for _ in range(3))  # the realistic team; quadrotor 1 yawed 30 degrees off: saturated while it turns


def test_a_saturated_quadrotor_is_marked(tmp_path, browser):
    """A run with rotors: the page colours each quadrotor by the file's ``saturated`` at every record it shows
    (read back from the scene's materials), and its timeline marks the file's saturated intervals."""
    (tmp_path / "rotors.toml").write_text(ROTOR_SCENARIO)
    html, run = _run(tmp_path, str(tmp_path / "rotors.toml"), "0.4", "rotors")
    sat = run["saturated"]
    assert sat[:, 1].any() and not sat[:, 1].all() and not sat[:, 0].any()
    page, errors, _ = _open(browser, html)
    colors = page.evaluate("window.cablesusViewer.colors")
    assert colors["quad"] != colors["saturated"]
    for j in sorted({0, int(np.argmin(sat[:, 1])), len(run["t"]) - 1, int(np.flatnonzero(sat[:, 1])[-1])}):
        page.evaluate(f"window.cablesusViewer.seek({float(run['t'][j])})")
        drawn = page.evaluate("window.cablesusViewer.drawn()")["quad_colors"]
        assert drawn == [colors["saturated"] if s else colors["quad"] for s in sat[j]], j
    marks = _check_marks_are_drawn(page, run)
    assert sorted((m["kind"], m["t0"], m["t1"]) for m in marks) == _file_marks(run)
    lanes = page.locator('#timeline .lane[data-kind="saturated"] .lane-label').all_inner_texts()
    assert lanes == sorted({f"saturated {i}" for i in np.flatnonzero(sat.any(axis=0))})  # a lane per quadrotor
    assert errors == []
    page.close()


@pytest.mark.parametrize("case", ["paper", "slack"])
def test_an_older_file_without_event_data_still_views(case, paper, slack_run, browser, tmp_path):
    """A file written before the events were data (``events`` text alone): `cablesus view` opens it and marks
    what its records hold (pushing or slack, clearance), as the file with the data does; its impacts are
    instants the records do not hold."""
    _, run = paper if case == "paper" else slack_run
    old = {k: v for k, v in run.items() if k not in ("event_kind", "event_t", "event_data")}
    np.savez_compressed(tmp_path / "old.npz", **old)
    assert cli.main(["view", str(tmp_path / "old.npz"), "--out", str(tmp_path / "old.html")]) == 0
    page, errors, _ = _open(browser, tmp_path / "old.html")
    marks = _check_marks_are_drawn(page, old)
    want = [m for m in _file_marks(run) if m[0] != "impact"]
    assert sorted((m["kind"], m["t0"], m["t1"]) for m in marks) == want
    assert {m[0] for m in want} == ({"pushing", "clearance"} if case == "paper" else {"slack", "clearance"})
    assert errors == []
    page.close()


def test_screenshot_of_the_real_page(paper, browser, tmp_path):
    """The README's picture is this page's (CABLESUS_UPDATE_SCREENSHOT=1 writes docs/viewer.png)."""
    html, _ = paper
    page, errors, _ = _open(browser, html)
    page.evaluate("window.cablesusViewer.seek(2.0)")
    target = ROOT / "docs" / "viewer.png" if os.environ.get("CABLESUS_UPDATE_SCREENSHOT") else tmp_path / "v.png"
    page.screenshot(path=str(target))
    assert target.stat().st_size > 20000 and errors == []  # a rendered scene, not a blank page
    page.close()


@pytest.mark.parametrize("args, reason", [
    (["view", "missing.npz"], "no such trajectory file"),
    (["view", "{bad}"], "not a trajectory file"),
])
def test_view_bad_input_is_one_line(tmp_path, capsys, args, reason):
    bad = tmp_path / "bad.npz"
    bad.write_text("not a zip")
    args = [a.replace("{bad}", str(bad)) for a in args]
    assert cli.main(args) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and reason in err, err
