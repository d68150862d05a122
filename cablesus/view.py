"""One self-contained HTML file per run: the run replayed in 3-D, with plots (docs/viewer.md).

three.js r159 (its UMD build, vendored from the npm package with its MIT
licence in cablesus/viewer/) and the page's own script are inlined, with the
run's data as JSON, so the file works offline and can be mailed.  The page
exposes ``window.cablesusViewer`` (``t_final``, ``seek(t)``, ``pose()``) for
tests and scripts.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

import numpy as np

from cablesus import config, values
from cablesus.animate import PLATE_HALF
from cablesus.events import EventKind, runs
from cablesus.layout import for_state, rotation_angle_deg
from cablesus.outputs import atomic_write_bytes
from cablesus.readouts import quad_positions, target_height


def _asset(name: str) -> str:
    return (resources.files("cablesus.viewer") / name).read_text()


def _intervals(t: np.ndarray, mask: np.ndarray, kind: str) -> list[dict]:
    return [{"kind": kind, "cable": i, "t0": float(t[a]), "t1": float(t[b])}
            for i in range(mask.shape[1]) for a, b in runs(mask[:, i])]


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
    events = (_intervals(t, ~cables["cable_taut"], EventKind.SLACK.value) if cables is not None
              else _intervals(t, T < 0, EventKind.PUSHING.value))
    if not bool(run["complete"]):
        events.append({"kind": "stop", "cable": -1, "t0": float(t[-1]), "t1": float(t[-1]),
                       "message": str(run["stop_reason"])})

    def r(a):
        return np.round(np.asarray(a, dtype=float), 6).tolist()

    return {"n": lay.n, "t": r(t), "plate": r(xs["o_p"]), "plate_R": r(R.reshape(len(t), 9)), "r_b": r(xs["r_b"]),
            "quads": r(quads), "quad_R": r(np.stack([xs[f"R_{i}"].reshape(len(t), 9) for i in lay.quadrotors()], 1)),
            "thrust": r(np.asarray(run["thrust"]).reshape(len(t), lay.n, 3)), "q_d": r(q_d),
            "tension": r(T), "taut": None if cables is None else cables["cable_taut"].astype(int).tolist(),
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
<canvas id="view"></canvas>
<div id="plots"><canvas id="p_tension" width="400" height="120"></canvas>
<canvas id="p_att" width="400" height="120"></canvas>
<canvas id="p_rb" width="400" height="120"></canvas><canvas id="p_h" width="400" height="120"></canvas></div>
<script>/* three.js r159, MIT licence: cablesus/viewer/THREE_LICENSE */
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
    return arrays


def write_html(path: Path, run: dict) -> Path:
    """Write the viewer page for a run (the arrays of a trajectory file) to ``path``, atomically."""
    data = page_data(run)
    html = TEMPLATE.format(title=data["title"], three=_asset("three.min.js"), viewer=_asset("viewer.js"),
                           data=json.dumps(data, separators=(",", ":")).replace("</", "<\\/"))
    atomic_write_bytes(Path(path), html.encode())
    return Path(path)
