"""One self-contained HTML file per run: the run replayed in 3-D, with plots (docs/viewer.md).

three.js r159 (its UMD build, vendored from the npm package with its MIT
licence in cablesus/output/viewer/) and the page's own script are inlined, with the
run's data as JSON, so the file works offline and can be mailed.  The page
exposes ``window.cablesusViewer`` (``t_final``, ``seek(t)``, ``pose()``,
``timeline()``, ...) for tests and scripts.  The events it marks on its
timeline are the trajectory file's (``event_kind``, ``event_t``,
``event_data``); a file written before those keys has them found again from
its records.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

import numpy as np

from cablesus.layout import for_state, rotation_angle_deg
from cablesus.output.animate import PLATE_HALF
from cablesus.output.events import Event, clearance_intervals, pushing_intervals, slack_intervals
from cablesus.output.outputs import atomic_write_bytes, read_events
from cablesus.output.readouts import min_quad_distance, quad_positions, target_height
from cablesus.scenario import config, values


def _asset(name: str) -> str:
    return (resources.files("cablesus.output.viewer") / name).read_text()


def _recomputed_events(run: dict, t: np.ndarray, p: np.ndarray, cables: dict | None) -> list[Event]:
    """The events of a file written before they were stored as data, found again from its arrays by the
    run's own interval finders: slack or pushing, and clearance.  (Its impacts and the predictive
    controller's fallbacks are instants the records do not hold: they stay in its ``events`` text.)"""
    found = (slack_intervals(t, cables["cable_taut"], cables["distance"]) if cables is not None
             else pushing_intervals(t, np.asarray(run["cable_tension"])))
    clearance = values.tomllib.loads(str(run["scenario"])).get("simulation", {}).get("clearance")
    if clearance is not None and len(t):
        d, pair = min_quad_distance(np.asarray(run["x"]), p, cables)
        found += clearance_intervals(t, d, pair, float(clearance))
    return sorted(found, key=lambda e: e.t)


def _mark(e: Event) -> dict:
    """One event as the page marks it: an interval [t0, t1] (an instant has t1 = t0), its kind, the cable or
    quadrotor it names (-1: none), its line and its numbers."""
    cable, quad = e.data.get("cable"), e.data.get("quadrotor")
    return {"kind": str(e.kind), "t0": float(e.t), "t1": float(e.data.get("t_end", e.t)),
            "cable": cable if isinstance(cable, int) else -1, "quadrotor": quad if isinstance(quad, int) else -1,
            "message": e.message, "data": e.data}


def page_data(run: dict) -> dict:
    """Everything the page draws, from a trajectory file's arrays."""
    t, x = np.asarray(run["t"]), np.asarray(run["x"])
    if "p" in run and "k" in run:  # the run's own vectors
        p, k = np.asarray(run["p"], float), np.asarray(run["k"], float)
    else:  # a file written before they were stored: validate its scenario again
        sc = config.from_document(values.tomllib.loads(str(run["scenario"])))
        p, k = sc.p, sc.k
    lay = for_state(x.shape[1])
    xs, ps = lay.x.unpack(x), lay.p.unpack(p)
    cables = None  # a slack-cable run's cable state
    if "cable_taut" in run:
        cables = {"cable_taut": np.asarray(run["cable_taut"]), "distance": np.asarray(run["distance"])}
    quads = quad_positions(x, p, cables)
    mu = np.asarray(run["tension"]).reshape(len(t), lay.n, 3)
    q_d = mu / np.maximum(np.linalg.norm(mu, axis=2, keepdims=True), 1e-300)
    R = xs["R_p"]
    att = rotation_angle_deg(R)
    z_d = target_height(k)
    T = np.asarray(run["cable_tension"])
    stored = read_events(run)
    events = [_mark(e) for e in (stored if stored is not None else _recomputed_events(run, t, p, cables))]
    if not bool(run["complete"]):
        events.append({"kind": "stop", "cable": -1, "quadrotor": -1, "t0": float(t[-1]), "t1": float(t[-1]),
                       "message": str(run["stop_reason"]), "data": {}})

    def r(a):
        return np.round(np.asarray(a, dtype=float), 6).tolist()

    return {"n": lay.n, "t": r(t), "plate": r(xs["o_p"]), "plate_R": r(R.reshape(len(t), 9)), "r_b": r(xs["r_b"]),
            "quads": r(quads), "quad_R": r(np.stack([xs[f"R_{i}"].reshape(len(t), 9) for i in lay.quadrotors()], 1)),
            "thrust": r(np.asarray(run["thrust"]).reshape(len(t), lay.n, 3)), "q_d": r(q_d),
            "tension": r(T), "taut": None if cables is None else cables["cable_taut"].astype(int).tolist(),
            "saturated": np.asarray(run["saturated"]).astype(int).tolist() if "saturated" in run else None,
            "attach": r([ps[f"x_{i}"] for i in lay.quadrotors()]),
            "cable_length": r([ps[f"l_{i}"][0] for i in lay.quadrotors()]), "plate_half": list(PLATE_HALF),
            "att_err": r(att), "rb_norm": r(np.linalg.norm(xs["r_b"], axis=1)),
            "height_err": r(xs["o_p"][:, 2] - z_d), "events": events,
            "reference": r(run["reference"]) if "reference" in run else None,
            "title": f"cablesus run: {lay.n} quadrotors, {t[-1]:.3g} s"
                     + ("" if bool(run["complete"]) else f" (partial: {run['stop_reason']})")}


TEMPLATE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>
body {{ margin: 0; font: 13px sans-serif; background: #fff; }}
#bar {{ padding: 6px 8px; display: flex; gap: 10px; align-items: center; flex-wrap: wrap; }}
#view {{ width: 100%; height: 62vh; display: block; }}
#plots {{ display: grid; grid-template-columns: repeat(4, 1fr); gap: 4px; padding: 4px; }}
#plots canvas {{ width: 100%; height: 120px; border: 1px solid #ddd; }}
#slider {{ flex: 1; min-width: 200px; }}
#offplate {{ color: #a00; }}
#timeline {{ margin: 0 8px 4px; font-size: 11px; }}
.lane {{ display: flex; height: 14px; border-bottom: 1px solid #eee; }}
.lane-label {{ width: 70px; flex: none; }}
.track {{ position: relative; flex: 1; cursor: pointer; }}
.mark {{ position: absolute; top: 2px; height: 10px; min-width: 2px; opacity: 0.75; }}
.mark.instant {{ width: 3px; min-width: 0; transform: translateX(-50%); opacity: 1; }}
.tcursor {{ position: absolute; top: 0; bottom: 0; width: 1px; background: #000; pointer-events: none; }}
#eventbox {{ padding: 4px 8px; }}
#eventlist {{ margin: 4px 0; font-size: 12px; max-height: 30vh; overflow-y: auto; }}
#eventlist li {{ cursor: pointer; }}
.swatch {{ display: inline-block; width: 9px; height: 9px; margin-right: 5px; }}
</style></head>
<body>
<div id="bar"><b>{title}</b>
<button id="play">play</button>
<label>speed <select id="speed"><option>0.1</option><option>0.25</option><option selected>1</option><option>2</option>
<option>5</option><option>20</option></select></label>
<input id="slider" type="range" min="0" value="0" step="1"><span id="time"></span>
<label><input id="follow" type="checkbox" checked> follow the plate</label>
<label><input id="axes" type="checkbox"> plate axes</label>
<label><input id="qid" type="checkbox"> q_id</label>
<span id="offplate"></span></div>
<div id="timeline"></div>
<canvas id="view"></canvas>
<div id="plots"><canvas id="p_tension" width="400" height="120"></canvas>
<canvas id="p_att" width="400" height="120"></canvas>
<canvas id="p_rb" width="400" height="120"></canvas><canvas id="p_h" width="400" height="120"></canvas></div>
<details id="eventbox"><summary id="eventcount"></summary><ol id="eventlist"></ol></details>
<script>/* three.js r159, MIT licence: cablesus/output/viewer/THREE_LICENSE */
{three}</script>
<script>window.CABLESUS_DATA = {data};</script>
<script>{viewer}</script>
</body></html>
"""


REQUIRED = ("t", "x", "tension", "thrust", "cable_tension", "scenario")
"""The arrays of a trajectory file that the page cannot do without."""


class RunFileError(ValueError):
    """A file that is not a trajectory ``cablesus simulate --out`` wrote: one line."""


def read_run(path: Path) -> dict[str, np.ndarray]:
    """The arrays of a trajectory file, refused in one line if it is missing, unreadable or not ours."""
    path = Path(path)
    if not path.is_file():
        raise RunFileError(f"{path}: no such trajectory file")
    try:
        with np.load(path) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError) as exc:
        raise RunFileError(f"{path}: not a trajectory file ({' '.join(str(exc).split())[:80]})") from None
    missing = [k for k in REQUIRED if k not in arrays]
    if missing:
        raise RunFileError(f"{path}: not a cablesus trajectory file (missing {', '.join(missing)})")
    try:
        read_events(arrays)
    except ValueError as exc:
        raise RunFileError(f"{path}: {exc}") from None
    return arrays


def write_html(path: Path, run: dict) -> Path:
    """Write the viewer page for a run (the arrays of a trajectory file) to ``path``, atomically."""
    data = page_data(run)
    html = TEMPLATE.format(title=data["title"], three=_asset("three.min.js"), viewer=_asset("viewer.js"),
                           data=json.dumps(data, separators=(",", ":")).replace("</", "<\\/"))
    atomic_write_bytes(Path(path), html.encode())
    return Path(path)
