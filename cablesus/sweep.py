"""Sweeps: many runs of one scenario with sampled keys, batched, streamed to Parquet.

A sweep file names a base scenario and the keys to vary::

    scenario = "base.toml"          # optional: the default scenario otherwise
    [sweep]
    method = "sobol"                # "sobol", "lhs" (scipy.stats.qmc) or "grid"
    samples = 64                    # sobol / lhs
    seed = 1
    t_final = 10.0                  # optional override
    batch = 8                       # runs per batch (one Parquet part; its runs share the threads)
    [[sweep.vary]]                  # controller and plant both see it
    key = "initial.r_b[0]"
    low = -1.0
    high = 1.0                      # grid: values = [...] or low/high/count
    [[sweep.mismatch]]              # the plant only: the controller keeps the nominal value
    key = "ball.mass"
    low = 0.05
    high = 0.2

Every run is classified by the first of these that applies:
- ``diverged``: the state became non-finite, passed a divergence bound
  (simulation.max_speed / max_rate), or the step size collapsed;
- ``stalled``: the integration stopped advancing (simulation.max_steps_per_second);
- ``singular``: some |mu_i| fell under simulation.min_tension_command;
- ``not_converged``: the final errors are above the tolerances;
- ``slack``: the run converged, but some actual cable tension went negative
  on the way;
- ``converged``.

The row of a run also holds its sampled values, its final errors, its settle
time (the last time any error was above tolerance), and its min/max actual
tension and min |mu_i|.

Each run is integrated by the simulator's driver (cablesus.integrate), on
``closed_loop_signals``, or on ``closed_loop_mismatch_signals`` when its plant
differs from the controller's model; the runs of a batch share the batch's
threads, and each keeps its own steps, so a run's result does not depend on
which batch or thread it is in: a sweep on Dask
workers gives the same rows as in-process. Each finished batch is written as
its own Parquet part (atomically). An interrupted sweep therefore resumes by
skipping the run ids already on disk, and no process holds more than one
batch of states.
"""

from __future__ import annotations

import copy
import enum
import itertools
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cablesus import config
from cablesus.config import ScenarioError
from cablesus.layout import for_state, rotation_angle_deg

TOLERANCES = {"attitude_deg": 0.5, "r_b": 0.01, "height": 0.01, "position": 0.05}
SWEEP_KEYS = {"scenario", "sweep"}
SECTION_KEYS = {"method", "samples", "seed", "t_final", "batch", "vary", "mismatch", "tolerances", "plot"}
AXIS_KEYS = {"key", "low", "high", "values", "count"}
METHODS = ("sobol", "lhs", "grid")


@dataclass
class Axis:
    key: str
    target: str  # "both" or "plant"
    low: float | None = None
    high: float | None = None
    values: list[float] | None = None
    count: int | None = None

    @property
    def column(self) -> str:
        return ("plant." if self.target == "plant" else "") + self.key


@dataclass
class SweepSpec:
    base: dict[str, Any]           # the merged base scenario document
    axes: list[Axis]
    method: str
    samples: int
    seed: int
    batch: int
    tolerances: dict[str, float]
    plot: list[str]

    def to_dict(self) -> dict[str, Any]:  # picklable, for Dask workers
        return {"base": self.base, "axes": [a.__dict__ for a in self.axes], "method": self.method,
                "samples": self.samples, "seed": self.seed, "batch": self.batch, "tolerances": self.tolerances,
                "plot": self.plot}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SweepSpec:
        return cls(d["base"], [Axis(**a) for a in d["axes"]], d["method"], d["samples"], d["seed"], d["batch"],
                   d["tolerances"], d["plot"])


# -- keys into a scenario document ----------------------------------------------------

def set_key(doc: dict[str, Any], key: str, value: float) -> None:
    """Set the number ``key`` names; an off-diagonal inertia entry sets its mirror too (J stays symmetric)."""
    node: Any = doc
    parts = config.key_path(key)
    visited: list[Any] = []
    for j, part in enumerate(parts):
        visited.append(node)
        last = j == len(parts) - 1
        if isinstance(part, str):
            if not isinstance(node, dict) or part not in node:
                allowed = list(node) if isinstance(node, dict) else []
                raise ScenarioError(key, f"no such scenario key {part!r}" + config._suggest(part, allowed))
        elif not isinstance(node, list) or part >= len(node):
            raise ScenarioError(key, f"index [{part}] out of range")
        if last:
            if isinstance(node[part], (dict, list, str)):
                raise ScenarioError(key, "must name a number (add an index for arrays, e.g. r_b[0])")
            node[part] = float(value)
            if len(parts) >= 3 and parts[-3] == "inertia" and isinstance(parts[-2], int) and parts[-2] != part:
                visited[-2][part][parts[-2]] = float(value)  # J[c][r] = J[r][c]
        else:
            node = node[part]


# -- reading a sweep file ---------------------------------------------------------------

PLANT_SECTIONS = config.PLANT_SECTIONS  # what a plant mismatch can change: the physical parameters' tables


def _axis(entry: Any, where: str, target: str, base: dict) -> Axis:
    if not isinstance(entry, dict):
        raise ScenarioError(where, "must be a table (write [[sweep.vary]] / [[sweep.mismatch]])")
    config._check_keys(entry, AXIS_KEYS, f"{where}.")
    if "key" not in entry or not isinstance(entry["key"], str):
        raise ScenarioError(f"{where}.key", "missing (a scenario key such as gains.k1)")
    ax = Axis(entry["key"], target)
    if target == "plant" and config.key_path(ax.key)[0] not in PLANT_SECTIONS:
        raise ScenarioError(f"{where}.key", f"{ax.key}: a mismatch changes the plant's physical parameters "
                                            f"({', '.join(PLANT_SECTIONS)}); use [[sweep.vary]] for the rest")
    set_key(copy.deepcopy(base), ax.key, 0.0)  # the key must exist and name a number
    if "values" in entry:
        vals = entry["values"]
        if not isinstance(vals, list) or not vals:
            raise ScenarioError(f"{where}.values", "must be a non-empty array of numbers")
        ax.values = [config._number(v, f"{where}.values") for v in vals]
    else:
        for name in ("low", "high"):
            if name not in entry:
                raise ScenarioError(f"{where}.{name}", "missing (give low and high, or values)")
        ax.low, ax.high = (config._number(entry[n], f"{where}.{n}") for n in ("low", "high"))
        if ax.high < ax.low:
            raise ScenarioError(f"{where}.high", f"must be >= low ({ax.low:g}), got {ax.high:g}")
        if "count" in entry:
            c = entry["count"]
            if isinstance(c, bool) or not isinstance(c, int) or c < 1:
                raise ScenarioError(f"{where}.count", f"must be a positive integer, got {c!r}")
            ax.count = c
    return ax


def load_spec(path: str | Path) -> SweepSpec:
    path = Path(path)
    doc = config.read_toml(path, "sweep")
    config._check_keys(doc, SWEEP_KEYS, "")
    if "sweep" not in doc or not isinstance(doc["sweep"], dict):
        raise ScenarioError("sweep", "missing [sweep] table")
    sec = doc["sweep"]
    config._check_keys(sec, SECTION_KEYS, "sweep.")
    if "scenario" in doc:
        if not isinstance(doc["scenario"], str):
            raise ScenarioError("scenario", f"must be a file name, got {doc['scenario']!r}")
        scen = Path(doc["scenario"])
        scen = scen if scen.is_absolute() else path.parent / scen
        base_loaded = config.load(scen)
    else:
        base_loaded = config.load(None)
    base = base_loaded.document
    if "t_final" in sec:
        base["simulation"]["t_final"] = config._number(sec["t_final"], "sweep.t_final", positive=True)
    method = sec.get("method", "sobol")
    if method not in METHODS:
        raise ScenarioError("sweep.method", f"must be one of {', '.join(METHODS)}, got {method!r}"
                            + config._suggest(str(method), METHODS))
    for name in ("vary", "mismatch"):
        if not isinstance(sec.get(name, []), list):
            raise ScenarioError(f"sweep.{name}", f"must be an array of tables ([[sweep.{name}]])")
    axes = [_axis(e, f"sweep.vary[{j}]", "both", base) for j, e in enumerate(sec.get("vary", []))]
    axes += [_axis(e, f"sweep.mismatch[{j}]", "plant", base) for j, e in enumerate(sec.get("mismatch", []))]
    seen: set[str] = set()
    for ax in axes:
        if ax.column in seen:
            raise ScenarioError(f"sweep axis {ax.column}", "appears twice")
        seen.add(ax.column)
    if not axes:
        raise ScenarioError("sweep.vary", "nothing to sweep: give at least one [[sweep.vary]] or [[sweep.mismatch]]")
    n = sec.get("samples", 16)
    if method != "grid" and (isinstance(n, bool) or not isinstance(n, int) or n < 1):
        raise ScenarioError("sweep.samples", f"must be a positive integer, got {n!r}")
    if method == "grid":
        for j, ax in enumerate(axes):
            if ax.values is None and ax.count is None:
                raise ScenarioError(f"sweep axis {ax.key}", "a grid needs values = [...] or count")
    else:
        for ax in axes:
            if ax.values is not None:
                raise ScenarioError(f"sweep axis {ax.key}", f"{method} samples a range: give low and high")
    seed = sec.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError("sweep.seed", f"must be a non-negative integer, got {seed!r}")
    batch = sec.get("batch", 8)
    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise ScenarioError("sweep.batch", f"must be a positive integer, got {batch!r}")
    tol = dict(TOLERANCES)
    if not isinstance(sec.get("tolerances", {}), dict):
        raise ScenarioError("sweep.tolerances", "must be a table")
    for k_, v in sec.get("tolerances", {}).items():
        if k_ not in TOLERANCES:
            raise ScenarioError(f"sweep.tolerances.{k_}", "unknown key" + config._suggest(k_, TOLERANCES))
        tol[k_] = config._number(v, f"sweep.tolerances.{k_}", positive=True)
    plot = sec.get("plot", [a.column for a in axes[:2]])
    columns = [a.column for a in axes]
    if not isinstance(plot, list) or len(plot) not in (1, 2) or any(c not in columns for c in plot):
        raise ScenarioError("sweep.plot", f"must name one or two swept columns out of {columns}")
    return SweepSpec(base, axes, method, n, seed, batch, tol, plot)


def sample_table(spec: SweepSpec) -> np.ndarray:
    """One row of sampled values per run, in run-id order."""
    if spec.method == "grid":
        grids = [ax.values if ax.values is not None else list(np.linspace(ax.low, ax.high, ax.count))
                 for ax in spec.axes]
        return np.array(list(itertools.product(*grids)), dtype=float)
    from scipy.stats import qmc

    d = len(spec.axes)
    if spec.method == "sobol":
        import warnings

        with warnings.catch_warnings():  # a non-power-of-2 count only loses balance, which is the user's call
            warnings.simplefilter("ignore")
            unit = qmc.Sobol(d, scramble=True, seed=spec.seed).random(spec.samples)
    else:
        unit = qmc.LatinHypercube(d, seed=spec.seed).random(spec.samples)
    lo = np.array([a.low for a in spec.axes])
    hi = np.array([a.high for a in spec.axes])
    return lo + unit * (hi - lo)


# -- running a batch -------------------------------------------------------------------


def _prepare(spec: SweepSpec, values: np.ndarray):
    nominal, plant = copy.deepcopy(spec.base), copy.deepcopy(spec.base)
    for ax, v in zip(spec.axes, values):
        set_key(plant, ax.key, v)
        if ax.target == "both":
            set_key(nominal, ax.key, v)
    sc = config.from_document(nominal)
    p_plant = config.from_document(plant).p
    return sc, p_plant


def _errors(x: np.ndarray, z_d: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Attitude error [deg], |r_b|, height error of states (one row each)."""
    xs = for_state(x.shape[-1]).x.unpack(x)
    R = xs["R_p"]
    ang = rotation_angle_deg(R)
    return ang, np.linalg.norm(xs["r_b"], axis=-1), np.abs(xs["o_p"][..., 2] - z_d)


class RunStatus(str, enum.Enum):
    """A run's classification (the module doc), with its colour in the convergence map."""

    DIVERGED = "diverged"
    STALLED = "stalled"
    SINGULAR = "singular"
    NOT_CONVERGED = "not_converged"
    SLACK = "slack"
    CONVERGED = "converged"
    INVALID = "invalid"

    @property
    def colour(self) -> str:
        return {"diverged": "tab:red", "stalled": "tab:brown", "singular": "tab:purple",
                "not_converged": "tab:orange", "slack": "tab:olive", "converged": "tab:green",
                "invalid": "tab:gray"}[self.value]


def _kind(driver_status: str) -> str:
    """The failure a driver's stop means ("" for none): the driver's status, never its message."""
    if driver_status == "done":
        return ""
    if driver_status in (RunStatus.SINGULAR, RunStatus.STALLED):
        return RunStatus(driver_status).value
    return RunStatus.DIVERGED.value


def run_one(spec: SweepSpec, sc: config.Loaded, p_plant: np.ndarray) -> dict[str, Any]:
    """Integrate one run with the simulator's driver and summarize it (status, errors, tensions)."""
    from cablesus import integrate, loader, simulate

    t0 = time.perf_counter()
    if (sc.settings.cable_model == "slack" or sc.control.kind == "mpc"
            or sc.settings.integrator not in config.COMPILED_INTEGRATORS):
        return _run_one_simulated(spec, sc, p_plant, t0)
    mismatch = not np.array_equal(p_plant, sc.p)
    name = "closed_loop_mismatch_signals" if mismatch else "closed_loop_signals"
    args = [None, p_plant, sc.p, sc.k] if mismatch else [None, sc.p, sc.k]
    res = integrate.integrate(name, args, sc.x0, sc.layouts.x, method_name=sc.settings.integrator, family=sc.family,
                              **sc.settings.driver())
    f = loader.load(name, family=sc.family).map(len(res.t))
    out = f.call(dict(zip(["x", "p_plant", "p_nominal", "k"] if mismatch else ["x", "p", "k"],
                          [res.x.T, *args[1:]])))
    T, min_mu = np.asarray(out["cable_tension"]), np.asarray(out["min_mu"]).ravel()
    x_end, z_d = res.x[-1], sc.z_d
    ang, rb, hz = _errors(res.x, z_d)
    tol = spec.tolerances
    outside = (ang > tol["attitude_deg"]) | (rb > tol["r_b"]) | (hz > tol["height"])
    settle = float(res.t[np.nonzero(outside)[0][-1]]) if outside.any() else 0.0
    kind = _kind(res.status)
    stop = (simulate.singular_message(res.stop_t, res.stop_x, sc) if res.status == "singular"
            else simulate.stop_message(res, sc.settings, sc.layouts.x))
    return {"x": x_end, "t": float(res.t[-1]), "k": sc.k, "min_T": float(T.min()), "max_T": float(T.max()),
            "min_mu": float(min_mu.min()), "settle": settle, "stop": stop, "kind": kind, "steps": res.n_accept,
            "t0": t0}


def _run_one_simulated(spec: SweepSpec, sc: config.Loaded, p_plant: np.ndarray, t0: float) -> dict[str, Any]:
    """A run through simulate.run: the slack-cable model (its time spent slack and its impacts too) or the
    predictive controller (its final position error too)."""
    from cablesus import simulate

    if not np.array_equal(p_plant, sc.p):
        what = ("the slack cable model" if sc.settings.cable_model == "slack" else "the predictive controller"
                if sc.control.kind == "mpc" else f"simulation.integrator = {sc.settings.integrator!r}")
        raise ScenarioError("sweep.mismatch", f"{what} takes no model mismatch yet")
    traj = simulate.run(sc)
    T = traj.slack["cable_tension"] if traj.slack is not None else simulate.signals(traj, sc)["cable_tension"]
    z_d = sc.z_d
    ang, rb, hz = _errors(traj.x, z_d)
    tol = spec.tolerances
    outside = (ang > tol["attitude_deg"]) | (rb > tol["r_b"]) | (hz > tol["height"])
    pos = float("nan")
    if traj.reference is not None:
        err = np.linalg.norm(sc.layouts.x.unpack(traj.x)["o_p"] - traj.reference, axis=1)
        outside |= err > tol["position"]
        pos = float(err[-1])
    reason = traj.stop_reason if not traj.complete else ""
    kind = _kind(traj.status)
    out = {"x": traj.x[-1], "t": float(traj.t[-1]), "k": sc.k, "min_T": float(T.min()), "max_T": float(T.max()),
           "min_mu": float("nan"), "settle": float(traj.t[np.nonzero(outside)[0][-1]]) if outside.any() else 0.0,
           "stop": reason, "kind": kind, "steps": traj.n_accept, "t0": t0, "position_error": pos}
    if traj.slack is not None:
        slack_rows = ~traj.slack["cable_taut"].all(axis=1)
        dt = np.diff(traj.t, append=traj.t[-1])
        out.update(slack_time=float(dt[slack_rows].sum()), impacts=sum(e.kind == "impact" for e in traj.events))
    return out


def run_batch(spec_dict: dict[str, Any], run_ids: list[int], threads: int = 1) -> list[dict[str, Any]]:
    """Integrate the given runs, each with its own steps, on ``threads`` threads; one summary row each.

    The driver releases the GIL, so the threads run in parallel; a run's row
    does not depend on its batch or thread (Dask workers give the same rows).
    """
    from concurrent.futures import ThreadPoolExecutor

    spec = SweepSpec.from_dict(spec_dict)
    table = sample_table(spec)
    rows: dict[int, dict[str, Any]] = {}
    todo = []
    for rid in run_ids:
        row: dict[str, Any] = {"run_id": rid, **{a.column: float(table[rid, j]) for j, a in enumerate(spec.axes)}}
        try:
            sc, p_plant = _prepare(spec, table[rid])
        except ScenarioError as exc:
            row.update(status=RunStatus.INVALID.value, message=str(exc))
        else:
            todo.append((rid, sc, p_plant))
        rows[rid] = row
    with ThreadPoolExecutor(max(1, min(threads, len(todo) or 1))) as pool:
        done = pool.map(lambda job: (job[0], run_one(spec, job[1], job[2])), todo)
        for rid, r in done:
            rows[rid].update(_summary(r, spec))
    return [rows[rid] for rid in run_ids]


def _summary(r: dict[str, Any], spec: SweepSpec) -> dict[str, Any]:
    lay = for_state(len(r["x"]))
    ang, rb, hz = (float(v) for v in _errors(r["x"], float(r["k"][lay.k.slice("z_d")][0])))
    tol = spec.tolerances
    pos = r.get("position_error", float("nan"))  # the predictive controller holds a position: so must the run
    converged = ((not r["kind"]) and ang <= tol["attitude_deg"] and rb <= tol["r_b"] and hz <= tol["height"]
                 and not pos > tol["position"])
    slack = r["min_T"] < 0
    if r["kind"]:
        status = RunStatus(r["kind"])
    elif not converged:
        status = RunStatus.NOT_CONVERGED
    else:
        status = RunStatus.SLACK if slack else RunStatus.CONVERGED
    return {"status": status.value, "converged": bool(converged), "slack": bool(slack), "t_end": r["t"],
            "final_attitude_deg": ang, "final_r_b": rb, "final_height_error": hz,
            "final_vx": float(r["x"][lay.x.slice("v_p")][0]), "final_vy": float(r["x"][lay.x.slice("v_p")][1]),
            "settle_time": r["settle"] if converged else float("nan"),
            "min_tension": r["min_T"], "max_tension": r["max_T"], "min_mu": r["min_mu"],
            "steps": r["steps"], "wall_s": time.perf_counter() - r["t0"], "message": r["stop"],
            "slack_time": r.get("slack_time", 0.0), "impacts": r.get("impacts", 0), "final_position_error": pos}


# -- the sweep: batches, Parquet parts, resume, Dask --------------------------------------

SCHEMA_FIXED = [("run_id", "int64"), ("status", "string"), ("converged", "bool"), ("slack", "bool"),
                ("t_end", "float64"), ("final_attitude_deg", "float64"), ("final_r_b", "float64"),
                ("final_height_error", "float64"), ("final_vx", "float64"), ("final_vy", "float64"),
                ("settle_time", "float64"), ("min_tension", "float64"), ("max_tension", "float64"),
                ("min_mu", "float64"), ("steps", "int64"), ("wall_s", "float64"), ("message", "string"),
                ("slack_time", "float64"), ("impacts", "int64"), ("final_position_error", "float64")]


def _schema(spec: SweepSpec):
    import pyarrow as pa

    fields = [pa.field(a.column, pa.float64()) for a in spec.axes]
    types = {"int64": pa.int64(), "string": pa.string(), "bool": pa.bool_(), "float64": pa.float64()}
    fields += [pa.field(n, types[t]) for n, t in SCHEMA_FIXED]
    return pa.schema(fields)


def _write_part(folder: Path, rows: list[dict[str, Any]], spec: SweepSpec) -> None:
    import io

    import pyarrow as pa
    import pyarrow.parquet as pq

    from cablesus.outputs import atomic_write_bytes

    schema = _schema(spec)
    cols = {f.name: [row.get(f.name) for row in rows] for f in schema}
    for name in ("converged", "slack"):
        cols[name] = [bool(v) if v is not None else False for v in cols[name]]
    table = pa.table(cols, schema=schema)
    buf = io.BytesIO()
    pq.write_table(table, buf)
    first = min(row["run_id"] for row in rows)
    atomic_write_bytes(folder / f"part-{first:07d}-{len(rows):04d}.parquet", buf.getvalue())


def done_ids(folder: Path) -> set[int]:
    import pyarrow.parquet as pq

    ids: set[int] = set()
    for part in sorted(folder.glob("part-*.parquet")):
        ids.update(pq.read_table(part, columns=["run_id"]).column("run_id").to_pylist())
    return ids


def write_plots(folder: Path, results_dir: Path, spec: SweepSpec) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pyarrow.parquet as pq

    t = pq.read_table(Path(results_dir) / "runs").to_pydict()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    a, b = (spec.plot + ["t_end"])[:2]  # one swept column: plotted against how far each run got
    fig, ax = plt.subplots(figsize=(6, 5))
    status = np.array(t["status"])
    for st in RunStatus:  # every status has its colour: none vanishes from the map
        sel = status == st.value
        if sel.any():
            ax.scatter(np.array(t[a])[sel], np.array(t[b], dtype=float)[sel], c=st.colour, s=25,
                       label=f"{st.value} ({sel.sum()})")
    ax.set(xlabel=a, ylabel=b if b != "t_end" else "time reached [s]",
           title="convergence map (region of attraction)")
    ax.legend(fontsize=8, loc="best")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    paths = [folder / "convergence_map.png"]
    fig.savefig(paths[0], dpi=110)
    plt.close(fig)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    settle = np.array([v for v in t["settle_time"] if v is not None and np.isfinite(v)])
    axes[0].hist(settle, bins=20, color="tab:blue")
    axes[0].set(xlabel="settle time [s]", ylabel="runs", title=f"settle time ({len(settle)} converged)")
    tmin = np.array([v for v in t["min_tension"] if v is not None and np.isfinite(v)])
    axes[1].hist(tmin, bins=20, color="tab:gray")
    axes[1].axvline(0, color="k", lw=0.8)
    axes[1].set(xlabel="min actual cable tension [N]", ylabel="runs", title="minimum tension (< 0: slack)")
    fig.tight_layout()
    paths.append(folder / "histograms.png")
    fig.savefig(paths[1], dpi=110)
    plt.close(fig)
    return paths


def run_sweep(spec: SweepSpec, out: Path, scheduler: str | None = None, local_workers: int = 0,
              progress: bool = True, threads: int | None = None) -> dict[str, Any]:
    """In-process on ``threads`` threads (default: every core), or one thread per Dask worker."""
    import json

    from cablesus.outputs import atomic_write_bytes

    out = Path(out)
    n_runs = len(sample_table(spec))
    record = json.dumps(spec.to_dict(), sort_keys=True, indent=1)
    if (out / "sweep.json").exists() and (out / "sweep.json").read_text() != record:
        raise ScenarioError(str(out), "holds the results of a different sweep (its sweep.json differs): "
                                      "use another --out, or delete it to start over")
    parts = out / "runs"
    parts.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "sweep.json", record.encode())
    todo = [i for i in range(n_runs) if i not in done_ids(parts)]
    batches = [todo[i:i + spec.batch] for i in range(0, len(todo), spec.batch)]
    spec_dict = spec.to_dict()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_runs, initial=n_runs - len(todo), unit="run", file=sys.stderr, smoothing=0.1)
    t0 = time.perf_counter()
    if scheduler or local_workers:
        from dask.distributed import Client, LocalCluster, as_completed

        cluster = None
        if scheduler:
            client = Client(scheduler)
        else:
            cluster = LocalCluster(n_workers=local_workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            client = Client(cluster)
        try:
            futures = [client.submit(run_batch, spec_dict, b, pure=False) for b in batches]
            for fut in as_completed(futures):
                rows = fut.result()
                _write_part(parts, rows, spec)
                if bar is not None:
                    bar.update(len(rows))
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    else:
        threads = threads or os.cpu_count() or 1
        for b in batches:
            rows = run_batch(spec_dict, b, threads)
            _write_part(parts, rows, spec)
            if bar is not None:
                bar.update(len(rows))
    if bar is not None:
        bar.close()
    return {"runs": n_runs, "new": len(todo), "wall_s": time.perf_counter() - t0}
