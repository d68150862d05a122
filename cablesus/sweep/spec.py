"""The sweep file: its axes, its settings and their validation (the format is the package doc)."""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cablesus.scenario import config, values
from cablesus.scenario.values import ScenarioError
from cablesus.sweep.keys import set_key

TOLERANCES = {"attitude_deg": 0.5, "r_b": 0.01, "height": 0.01, "position": 0.05}
SWEEP_KEYS = {"scenario", "sweep"}
SECTION_KEYS = {"method", "samples", "seed", "t_final", "batch", "vary", "mismatch", "tolerances", "plot"}
AXIS_KEYS = {"key", "low", "high", "values", "count"}
METHODS = ("sobol", "lhs", "grid")
PLANT_SECTIONS = config.PLANT_SECTIONS  # what a plant mismatch can change: the physical parameters' tables


@dataclass
class Axis:
    """One swept key: its values (a grid's list, or a sampled range low..high), for both or the plant only."""

    key: str
    target: str  # "both" or "plant"
    low: float | None = None
    high: float | None = None
    values: list[float] | None = None
    count: int | None = None

    @property
    def column(self) -> str:
        """Its column in the results (``plant.`` before a mismatch key)."""
        return ("plant." if self.target == "plant" else "") + self.key


@dataclass
class SweepSpec:
    """A validated sweep file: the base scenario, the axes, how they are sampled, batched and judged."""

    base: dict[str, Any]           # the merged base scenario document
    axes: list[Axis]
    method: str
    samples: int
    seed: int
    batch: int
    tolerances: dict[str, float]
    plot: list[str]

    def to_dict(self) -> dict[str, Any]:
        """Plain data (picklable, for Dask workers, and recorded as the results folder's sweep.json)."""
        return {"base": self.base, "axes": [a.__dict__ for a in self.axes], "method": self.method,
                "samples": self.samples, "seed": self.seed, "batch": self.batch, "tolerances": self.tolerances,
                "plot": self.plot}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SweepSpec:
        """The spec ``to_dict`` gave."""
        return cls(d["base"], [Axis(**a) for a in d["axes"]], d["method"], d["samples"], d["seed"], d["batch"],
                   d["tolerances"], d["plot"])


def _axis(entry: Any, where: str, target: str, base: dict) -> Axis:
    if not isinstance(entry, dict):
        raise ScenarioError(where, "must be a table (write [[sweep.vary]] / [[sweep.mismatch]])")
    values.check_keys(entry, AXIS_KEYS, f"{where}.")
    if "key" not in entry or not isinstance(entry["key"], str):
        raise ScenarioError(f"{where}.key", "missing (a scenario key such as gains.k1)")
    ax = Axis(entry["key"], target)
    if target == "plant" and values.key_path(ax.key)[0] not in PLANT_SECTIONS:
        raise ScenarioError(f"{where}.key", f"{ax.key}: a mismatch changes the plant's physical parameters "
                                            f"({', '.join(PLANT_SECTIONS)}); use [[sweep.vary]] for the rest")
    set_key(copy.deepcopy(base), ax.key, 0.0)  # the key must exist and name a number
    if "values" in entry:
        vals = entry["values"]
        if not isinstance(vals, list) or not vals:
            raise ScenarioError(f"{where}.values", "must be a non-empty array of numbers")
        ax.values = [values.read_number(v, f"{where}.values") for v in vals]
    else:
        for name in ("low", "high"):
            if name not in entry:
                raise ScenarioError(f"{where}.{name}", "missing (give low and high, or values)")
        ax.low, ax.high = (values.read_number(entry[n], f"{where}.{n}") for n in ("low", "high"))
        if ax.high < ax.low:
            raise ScenarioError(f"{where}.high", f"must be >= low ({ax.low:g}), got {ax.high:g}")
        if "count" in entry:
            c = entry["count"]
            if isinstance(c, bool) or not isinstance(c, int) or c < 1:
                raise ScenarioError(f"{where}.count", f"must be a positive integer, got {c!r}")
            ax.count = c
    return ax


def _count(sec: dict, name: str, default: int, minimum: int) -> int:
    """An integer setting of [sweep] (a bool is not one), at least ``minimum``."""
    v = sec.get(name, default)
    if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
        what = "a positive integer" if minimum == 1 else "a non-negative integer"
        raise ScenarioError(f"sweep.{name}", f"must be {what}, got {v!r}")
    return v


def _base(doc: dict, sec: dict, path: Path) -> dict:
    """The merged base scenario document: ``scenario`` (relative to the sweep file) or the default, validated
    once, with sweep.t_final applied."""
    if "scenario" in doc:
        if not isinstance(doc["scenario"], str):
            raise ScenarioError("scenario", f"must be a file name, got {doc['scenario']!r}")
        scen = Path(doc["scenario"])
        base = config.load(scen if scen.is_absolute() else path.parent / scen).document
    else:
        base = config.load(None).document
    if "t_final" in sec:
        base["simulation"]["t_final"] = values.read_number(sec["t_final"], "sweep.t_final", positive=True)
    return base


def _axes(sec: dict, base: dict) -> list[Axis]:
    """[[sweep.vary]] then [[sweep.mismatch]]: at least one, each column once."""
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
    return axes


def _method(sec: dict) -> str:
    method = sec.get("method", "sobol")
    if method not in METHODS:
        raise ScenarioError("sweep.method", f"must be one of {', '.join(METHODS)}, got {method!r}"
                            + values.suggestion(str(method), METHODS))
    return method


def _samples(sec: dict, method: str, axes: list[Axis]) -> int:
    """The samples a method draws (a grid's come from its axes: ``samples`` is then unused), each axis fitting
    the method."""
    if method == "grid":
        for ax in axes:
            if ax.values is None and ax.count is None:
                raise ScenarioError(f"sweep axis {ax.key}", "a grid needs values = [...] or count")
        return sec.get("samples", 16)
    n = _count(sec, "samples", 16, 1)
    for ax in axes:
        if ax.values is not None:
            raise ScenarioError(f"sweep axis {ax.key}", f"{method} samples a range: give low and high")
    return n


def _tolerances(sec: dict) -> dict[str, float]:
    """TOLERANCES, with [sweep.tolerances]' values."""
    tol = dict(TOLERANCES)
    if not isinstance(sec.get("tolerances", {}), dict):
        raise ScenarioError("sweep.tolerances", "must be a table")
    for k_, v in sec.get("tolerances", {}).items():
        if k_ not in TOLERANCES:
            raise ScenarioError(f"sweep.tolerances.{k_}", "unknown key" + values.suggestion(k_, TOLERANCES))
        tol[k_] = values.read_number(v, f"sweep.tolerances.{k_}", positive=True)
    return tol


def _plot(sec: dict, axes: list[Axis]) -> list[str]:
    """The one or two swept columns the convergence map draws (default: the first two)."""
    plot = sec.get("plot", [a.column for a in axes[:2]])
    columns = [a.column for a in axes]
    if not isinstance(plot, list) or len(plot) not in (1, 2) or any(c not in columns for c in plot):
        raise ScenarioError("sweep.plot", f"must name one or two swept columns out of {columns}")
    return plot


def load_spec(path: str | Path) -> SweepSpec:
    """Read and check a sweep file; any bad value raises a ScenarioError naming its key."""
    path = Path(path)
    doc = values.read_toml(path, "sweep")
    values.check_keys(doc, SWEEP_KEYS, "")
    if "sweep" not in doc or not isinstance(doc["sweep"], dict):
        raise ScenarioError("sweep", "missing [sweep] table")
    sec = doc["sweep"]
    values.check_keys(sec, SECTION_KEYS, "sweep.")
    base = _base(doc, sec, path)
    method = _method(sec)
    axes = _axes(sec, base)
    n = _samples(sec, method, axes)
    return SweepSpec(base, axes, method, n, _count(sec, "seed", 0, 0), _count(sec, "batch", 8, 1),
                     _tolerances(sec), _plot(sec, axes))
