"""Scenario files: TOML in, validated vectors out, one clear line per mistake.

The keys follow docs/interface.md.  Any key left out takes its default, and
the default scenario is the paper's simulation (``cablesus config`` prints
it).  Every check raises ``ScenarioError`` naming the key and the reason.
Tolerances are stated where they apply:

* |q_i| must be within ``UNIT_TOL`` = 1e-3 of 1.  The paper prints 4 digits,
  so q_1(0) = q_2(0) has |q| = 1.000025.  Accepted values are normalized.
* |w_i . q_i| <= ``ORTHO_TOL`` (1 + |w_i|), with ORTHO_TOL = 1e-6.
* |R^T R - I| <= ``ROT_TOL`` = 1e-6 and det R > 0.  Accepted values are
  re-orthonormalized (polar factor), so the state starts on SO(3) to rounding.
"""

from __future__ import annotations

import copy
import difflib
import math
import re
import sys
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib
import tomlkit

from cablesus import integrators
from cablesus import scenario as paper
from cablesus.layout import MIN_QUADROTORS, N_QUAD, Field, Layouts, layouts, target_height

UNIT_TOL = 1e-3
ORTHO_TOL = 1e-6
ROT_TOL = 1e-6
CABLE_MODELS = ("rigid", "slack")


class ScenarioError(ValueError):
    """A bad scenario: ``key`` names the entry, the message says why."""

    def __init__(self, key: str, reason: str) -> None:
        super().__init__(f"{key}: {reason}")
        self.key, self.reason = key, reason


def key_path(key: str) -> list[str | int]:
    """A scenario key split into its steps: ``quadrotor[1].inertia[0][2]`` -> quadrotor, 1, inertia, 0, 2."""
    parts: list[str | int] = []
    for tok in key.split("."):
        m = _TOKEN.match(tok)
        if not m:
            raise ScenarioError(key, "not a scenario key (expected e.g. gains.k1, initial.r_b[0], "
                                     "quadrotor[1].mass)")
        parts.append(m.group(1))
        parts += [int(i) for i in re.findall(r"\[(\d+)\]", m.group(2))]
    return parts


_TOKEN = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$")

PLANT_SECTIONS = tuple(dict.fromkeys(key_path(f.key)[0] for f in layouts(N_QUAD).p))
"""The top-level entries that hold physical parameters (what a model mismatch may change)."""


def _put(doc: dict[str, Any], key: str, value: Any) -> None:
    """Set ``key`` in ``doc``, making the tables on its path (a ``[[quadrotor]]`` entry must exist)."""
    *head, last = key_path(key)
    node: Any = doc
    for part in head:
        node = node.setdefault(part, {}) if isinstance(part, str) else node[part]
    node[last] = value


def _get(doc: dict[str, Any], key: str) -> Any:
    node: Any = doc
    for part in key_path(key):
        node = node[part]
    return node


def _toml_value(value: Any) -> Any:
    return [_toml_value(v) for v in value] if isinstance(value, (tuple, list)) else value


def _declared_document(lay: Layouts) -> dict[str, Any]:
    """Every declared parameter and gain at its key, with its default; top-level numbers before tables
    (TOML's order), each part in declaration order."""
    doc: dict[str, Any] = {"quadrotor": [{} for _ in lay.quadrotors()]}
    for f in [*lay.p, *lay.k]:
        _put(doc, f.key, _toml_value(f.default))
    scalars = {k: v for k, v in doc.items() if not isinstance(v, (dict, list))}
    order = [f.key.split(".")[0].split("[")[0] for f in [*lay.p, *lay.k]]
    tables = {k: doc[k] for k in dict.fromkeys(order) if k not in scalars}
    return {**scalars, **tables}


def default_document(n: int = N_QUAD) -> dict[str, Any]:
    """The paper's scenario as a TOML-ready document; for n != 3 quadrotors, the paper's quadrotor n times,
    attachments evenly spaced on the same circle and cables starting vertical (docs/any_n.md)."""
    initial: dict[str, Any] = {"o_p": [0.0, 0.0, 0.0], "v_p": [0.0, 0.0, 0.0],
                               "R_p": paper.INITIAL["R_p"], "W_p": paper.INITIAL["W_p"],
                               "r_b": paper.INITIAL["r_b"], "v_b": paper.INITIAL["v_b"]}
    for i in range(n):
        printed = n == N_QUAD
        initial.update({f"q_{i}": paper.INITIAL[f"q_{i}"] if printed else [0.0, 0.0, 1.0],
                        f"w_{i}": paper.INITIAL[f"w_{i}"] if printed else [0.0, 0.0, 0.0],
                        f"R_{i}": "commanded", f"W_{i}": [0.0, 0.0, 0.0]})
    initial["distance"] = "taut"  # the slack-cable model's rho_i(0): "taut" (= l_i) or one distance per cable
    return {**_declared_document(layouts(n)), "initial": initial,
            "simulation": {f.name: f.default for f in fields(Settings)}}


def default_toml() -> str:
    head = ("# cablesus scenario: the paper's simulation (Section IV).\n"
            "# Values the paper does not give are chosen in docs/scenario.md.\n"
            "# R_i = \"commanded\" starts quadrotor i at its commanded attitude (e_R = 0).\n")
    return head + tomlkit.dumps(default_document())


def suggestion(key: str, allowed) -> str:
    near = difflib.get_close_matches(key, list(allowed), n=1)
    return f" (did you mean {near[0]!r}?)" if near else ""


def check_keys(section: dict, allowed, where: str) -> None:
    for key in section:
        if key not in allowed:
            raise ScenarioError(f"{where}{key}", "unknown key" + suggestion(key, allowed))


def read_number(value: Any, key: str, positive: bool = False, allow_inf: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(key, f"must be a number, got {type(value).__name__} {value!r}")
    try:
        finite = math.isfinite(value)
    except OverflowError:  # TOML integers have no size limit
        finite = False
    if allow_inf and value == math.inf:
        return math.inf
    if not finite:
        raise ScenarioError(key, f"must be finite, got {str(value)[:20]}")
    if positive and value <= 0:
        raise ScenarioError(key, f"must be > 0, got {value!r}")
    return float(value)


def _array(value: Any, shape: tuple[int, ...], key: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=object)
    except ValueError:
        arr = None
    if arr is None or arr.shape != shape:
        got = "a ragged list" if arr is None else f"shape {arr.shape}" if arr.shape else repr(value)
        raise ScenarioError(key, f"must be an array of shape {shape}, got {got}")
    out = np.empty(shape)
    for idx in np.ndindex(*shape):
        out[idx] = read_number(arr[idx], key)
    return out


def _inertia(value: Any, key: str) -> np.ndarray:
    J = _array(value, (3, 3), key)
    scale = np.abs(J).max()
    if np.abs(J - J.T).max() > 1e-9 * max(scale, 1e-300):
        raise ScenarioError(key, "must be symmetric")
    ev = np.linalg.eigvalsh(J)
    if ev.min() <= 0:
        raise ScenarioError(key, f"must be positive definite (eigenvalues {np.round(ev, 12).tolist()})")
    a, b, c = np.sort(ev)
    if c > a + b + 1e-9 * c:
        raise ScenarioError(key, f"principal moments {[a, b, c]} violate the triangle inequality "
                                 "(no rigid body has them)")
    return J


def _setting(default: Any, rule: str | tuple[str, ...], unit: str, doc: str, driver: bool = True):
    """One [simulation] setting: its default, rule (a RULES name, "positive_or_inf", or the allowed
    choices), unit and meaning; ``driver``: passed to the integration driver (cablesus.integrate)."""
    return field(default=default, metadata={"rule": rule, "unit": unit, "doc": doc, "driver": driver})


@dataclass
class Settings:
    """The run's ``[simulation]`` settings, each declared once: the default document, the reader and its
    one-line errors, the command-line overrides and the driver's keywords all come from these fields."""

    t_final: float = _setting(20.0, "positive", "s", "simulated time")
    integrator: str = _setting(integrators.DEFAULT, integrators.ALL, "", "integration method (docs/integration.md)",
                               driver=False)
    rtol: float = _setting(1e-8, "positive", "", "relative error tolerance per step")
    atol: float = _setting(1e-8, "positive", "", "absolute error tolerance per step")
    dt: float = _setting(1e-4, "positive", "s", "first step (the fixed step of rkmk4-fixed)")
    dt_max: float = _setting(math.inf, "positive_or_inf", "s", "largest step (inf: no cap)")
    record_dt: float = _setting(0.01, "positive", "s", "spacing of the recorded states")
    min_tension_command: float = _setting(1e-6, "positive", "N", "smallest |mu_i| before the cable command "
                                                                 "is singular (the run stops)")
    max_speed: float = _setting(1e3, "positive_or_inf", "m/s", "divergence bound on every m/s entry")
    max_rate: float = _setting(1e6, "positive_or_inf", "rad/s", "divergence bound on every rad/s entry")
    max_steps_per_second: float = _setting(5e4, "positive_or_inf", "1/s", "stall budget: attempts per "
                                                                           "simulated second")
    clearance: float = _setting(0.5, "positive", "m", "closest allowed pair of quadrotors (an event below)",
                                driver=False)
    cable_model: str = _setting("rigid", CABLE_MODELS, "", "rigid links (the paper) or slack cables",
                                driver=False)

    @classmethod
    def from_section(cls, sim: dict[str, Any]) -> Settings:
        """Validate a merged [simulation] table, setting by setting, then across settings."""
        s = cls(**_read_table(cls, sim, "simulation"))
        rtol_min = 100 * np.finfo(float).eps  # SciPy's floor: a smaller rtol cannot be met in double precision
        if s.rtol < rtol_min:
            raise ScenarioError("simulation.rtol", f"must be >= {rtol_min:.3g} (100 machine epsilons), "
                                                   f"got {s.rtol:g}")
        if s.dt_max < 1e-9:
            raise ScenarioError("simulation.dt_max", f"must be >= 1e-09 s (the step-collapse limit), "
                                                     f"got {s.dt_max:g}")
        if s.t_final / s.record_dt > 1e7:
            raise ScenarioError("simulation.record_dt", f"{s.record_dt:g} s would record "
                                                        f"{s.t_final / s.record_dt:.3g} states; at most 1e7")
        if s.cable_model == "slack" and s.integrator != integrators.LIE_DOP853:
            raise ScenarioError("simulation.integrator",
                                f"the slack cable model needs {integrators.LIE_DOP853} (its events are located "
                                f"on the dense output), got {s.integrator!r}")
        return s

    def driver(self) -> dict[str, float]:
        """The keywords of cablesus.integrate.integrate that these settings give."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.metadata["driver"]}


def _read_table(cls, section: dict[str, Any], where: str) -> dict[str, Any]:
    """Each declared field of ``cls`` (``_setting``) read from a merged table and checked by its rule."""
    values = {}
    for f in fields(cls):
        key, rule, value = f"{where}.{f.name}", f.metadata["rule"], section[f.name]
        if isinstance(rule, tuple):
            if value not in rule:
                raise ScenarioError(key, f"must be one of {', '.join(rule)}, got {value!r}"
                                    + suggestion(str(value), rule))
            values[f.name] = value
        elif rule == "count":
            if isinstance(value, bool) or not isinstance(value, int) or value < 2:
                raise ScenarioError(key, f"must be an integer >= 2, got {value!r}")
            values[f.name] = value
        else:
            values[f.name] = read_number(value, key, positive=True, allow_inf=rule == "positive_or_inf")
    return values


CONTROLLERS = ("pfl", "mpc")
CONTROL_TABLES = ("controller", "reference", "mpc")
"""The tables that choose the controller; [reference] and [mpc] belong to kind = "mpc" only."""


@dataclass
class MPCOptions:
    """``[mpc]``: the predictive controller's settings (docs/transport.md), each declared once."""

    rate: float = _setting(50.0, "positive", "Hz", "samples per second; between them the command filter moves "
                                                  "the command to the plan's")
    tension_min: float = _setting(0.5, "positive", "N", "smallest desired |mu_i| on every predicted node")
    tension_max: float = _setting(30.0, "positive", "N", "largest desired |mu_i| on every predicted node")
    cone: float = _setting(45.0, "positive", "deg", "half-angle about e3 of the cone every mu_i stays in")
    horizon: float = _setting(1.2, "positive", "s", "prediction horizon")
    nodes: int = _setting(24, "count", "", "OCP intervals over the horizon")
    command_bandwidth: float = _setting(60.0, "positive", "rad/s", "the pole (of order 5) of the filter that "
                                                                   "takes the command to each plan's value, smoothly")
    solver: str = _setting("rti", ("rti", "ipopt"), "", "one real-time iteration per sample (HPIPM), or "
                                                        "ipopt to convergence (the baseline)")

    @classmethod
    def from_section(cls, sec: dict[str, Any]) -> MPCOptions:
        check_keys(sec, {f.name for f in fields(cls)}, "mpc.")
        m = cls(**_read_table(cls, {**{f.name: f.default for f in fields(cls)}, **sec}, "mpc"))
        if m.tension_min >= m.tension_max:
            raise ScenarioError("mpc.tension_min", f"must be < mpc.tension_max = {m.tension_max:g} N, "
                                                   f"got {m.tension_min:g}")
        if m.cone >= 90:
            raise ScenarioError("mpc.cone", f"must be < 90 deg (every cable above its attachment), got {m.cone:g}")
        if m.horizon < 2.0 / m.rate:
            raise ScenarioError("mpc.horizon", f"must cover at least two samples (>= {2.0 / m.rate:g} s), "
                                               f"got {m.horizon:g}")
        return m


@dataclass
class Reference:
    """The plate's reference position: waypoints (t_j, p_j), joined by minimum-jerk segments (rest to rest:
    zero velocity and acceleration at every waypoint), held before the first and after the last."""

    t: np.ndarray          # (m,) increasing
    position: np.ndarray   # (m, 3)

    def at(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and acceleration at each time (shape (len(t), 3) each)."""
        t = np.atleast_1d(np.asarray(t, float))
        pos = np.empty((len(t), 3))
        vel, acc = np.zeros((len(t), 3)), np.zeros((len(t), 3))
        pos[:] = self.position[0]
        for j in range(len(self.t) - 1):
            t0, t1 = self.t[j], self.t[j + 1]
            d = self.position[j + 1] - self.position[j]
            inside = (t >= t0) & (t <= t1)
            tau = (t[inside] - t0) / (t1 - t0)
            s = 10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5
            ds = (30 * tau ** 2 - 60 * tau ** 3 + 30 * tau ** 4) / (t1 - t0)
            dds = (60 * tau - 180 * tau ** 2 + 120 * tau ** 3) / (t1 - t0) ** 2
            pos[inside] = self.position[j] + s[:, None] * d
            vel[inside], acc[inside] = ds[:, None] * d, dds[:, None] * d
        pos[t > self.t[-1]] = self.position[-1]
        return pos, vel, acc


@dataclass
class Control:
    """The controller a scenario asks for: the paper's (``pfl``) or the predictive one with its reference."""

    kind: str = "pfl"
    reference: Reference | None = None
    mpc: MPCOptions | None = None


def _control(tables: dict[str, Any], x0: np.ndarray, z_d: float, lay: Layouts) -> Control:
    ctrl = tables.get("controller", {})
    if not isinstance(ctrl, dict):
        raise ScenarioError("controller", "must be a table")
    check_keys(ctrl, {"kind"}, "controller.")
    kind = ctrl.get("kind", "pfl")
    if kind not in CONTROLLERS:
        raise ScenarioError("controller.kind", f"must be one of {', '.join(CONTROLLERS)}, got {kind!r}"
                            + suggestion(str(kind), CONTROLLERS))
    for name in ("reference", "mpc"):
        if name in tables and not isinstance(tables[name], dict):
            raise ScenarioError(name, "must be a table")
        if kind == "pfl" and name in tables:
            raise ScenarioError(name, f'[{name}] belongs to controller.kind = "mpc"; the paper\'s "pfl" takes none')
    if kind == "pfl":
        return Control()
    ref = tables.get("reference", {})
    check_keys(ref, {"position", "waypoint"}, "reference.")
    if "position" in ref and "waypoint" in ref:
        raise ScenarioError("reference", "give a position or waypoints, not both")
    if "waypoint" in ref:
        wps = ref["waypoint"]
        if not isinstance(wps, list) or not wps or not all(isinstance(w, dict) for w in wps):
            raise ScenarioError("reference.waypoint", "must be one or more [[reference.waypoint]] tables")
        ts, ps = [], []
        for j, w in enumerate(wps):
            check_keys(w, {"t", "position"}, f"reference.waypoint[{j}].")
            for need in ("t", "position"):
                if need not in w:
                    raise ScenarioError(f"reference.waypoint[{j}].{need}", "is missing")
            ts.append(read_number(w["t"], f"reference.waypoint[{j}].t"))
            if ts[-1] < 0 or j and ts[-1] <= ts[-2]:
                raise ScenarioError(f"reference.waypoint[{j}].t", f"must be >= 0 and after the waypoint before it, "
                                                                 f"got {ts[-1]:g}")
            ps.append(_array(w["position"], (3,), f"reference.waypoint[{j}].position"))
        reference = Reference(np.array(ts), np.array(ps))
    else:
        o = lay.x.unpack(x0)["o_p"]
        default = [o[0], o[1], z_d]
        reference = Reference(np.zeros(1), _array(ref.get("position", default), (3,), "reference.position")[None])
    return Control("mpc", reference, MPCOptions.from_section(tables.get("mpc", {})))


@dataclass
class Loaded:
    x0: np.ndarray
    p: np.ndarray
    k: np.ndarray
    settings: Settings
    document: dict[str, Any]
    layouts: Layouts
    distance0: np.ndarray | None = None  # rho_i(0) of the slack-cable model (default: the cable lengths)
    control: Control = field(default_factory=Control)  # the paper's PFL unless [controller] kind = "mpc"
    commanded: tuple[tuple[int, ...], tuple[int, ...]] = ((), ())  # the cables, quadrotors set "commanded"

    @property
    def n(self) -> int:
        """Number of quadrotors."""
        return self.layouts.n

    @property
    def z_d(self) -> float:
        """The plate's target height (gains.z_d)."""
        return target_height(self.k)

    @property
    def family(self):
        """The generated family for this N, as the loader takes it (None: generated/, N = 3)."""
        from cablesus.family import family_of

        return family_of(self.n)

    def toml(self) -> str:
        return tomlkit.dumps(self.document)


def _merge(base: dict, override: dict, where: str = "") -> dict:
    out = copy.deepcopy(base)
    check_keys(override, base, where)
    for key, val in override.items():
        if key == "quadrotor":
            if not isinstance(val, list):
                raise ScenarioError("quadrotor", "must be an array of tables ([[quadrotor]])")
            if len(val) != len(base["quadrotor"]):
                raise ScenarioError("quadrotor", f"need {len(base['quadrotor'])} [[quadrotor]] tables, "
                                                 f"got {len(val)}")
            merged = []
            for i, q in enumerate(val):
                if not isinstance(q, dict):
                    raise ScenarioError(f"quadrotor[{i}]", "must be a table")
                merged.append(_merge(base["quadrotor"][i], q, f"quadrotor[{i}]."))
            out[key] = merged
        elif isinstance(base[key], dict):
            if not isinstance(val, dict):
                raise ScenarioError(f"{where}{key}", "must be a table")
            out[key] = _merge(base[key], val, f"{where}{key}.")
        else:
            out[key] = val
    return out


def quadrotor_count(doc: dict[str, Any]) -> int:
    """N: the number of [[quadrotor]] tables (the paper's 3 when there are none)."""
    quads = doc.get("quadrotor", None)
    if quads is None:
        return N_QUAD
    if not isinstance(quads, list):
        raise ScenarioError("quadrotor", "must be an array of tables ([[quadrotor]])")
    if len(quads) < MIN_QUADROTORS:
        raise ScenarioError("quadrotor", f"need at least {MIN_QUADROTORS} [[quadrotor]] tables (fewer cables "
                                         f"cannot hold the plate's attitude), got {len(quads)}")
    return len(quads)


def _check_allocation(pv: dict[str, Any], n: int) -> None:
    """A (6 x 3N, [I ...; hat(x_i) ...]) must have rank 6: else no torque allocation exists."""
    xs = [pv[f"x_{i}"] for i in range(n)]
    hat = lambda v: np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])  # noqa: E731
    A = np.vstack([np.hstack([np.eye(3)] * n), np.hstack([hat(v) for v in xs])])
    sv = np.linalg.svd(A, compute_uv=False)
    if sv[-1] <= 1e-6 * sv[0]:  # nearer to singular, the tensions run to megannewtons (measured)
        raise ScenarioError("quadrotor[*].attachment", "the attachment points are coincident or collinear "
                                                       f"(rank of A is {int((sv > 1e-9 * sv[0]).sum())} < 6: "
                                                       "A A^T is singular, no torque allocation)")


def declared_value(doc: dict[str, Any], f: Field) -> Any:
    """The value of a declared parameter or gain in a merged document, checked against its rule."""
    value, key = _get(doc, f.key), f.key
    if f.rule == "inertia":
        return _inertia(value, key)
    arr = read_number(value, key) if f.size == 1 else _array(value, f.shape, key)
    if f.rule == "positive" and np.any(arr <= 0):
        raise ScenarioError(key, f"must be > 0, got {value!r}")
    if f.rule == "nonnegative" and np.any(arr < 0):
        raise ScenarioError(key, f"must be >= 0, got {value!r}")
    return arr


def from_document(doc: dict[str, Any], t_final: float | None = None,
                  overrides: dict[str, Any] | None = None) -> Loaded:
    """Validate a scenario document.  ``overrides`` (scenario key -> value, e.g. the command line's
    ``simulation.integrator``) replace the document's values and pass through the same checks;
    ``t_final`` is short for the ``simulation.t_final`` override."""
    n = quadrotor_count(doc)
    lay = layouts(n)
    tables = {name: doc[name] for name in CONTROL_TABLES if name in doc}
    doc = _merge(default_document(n), {key: v for key, v in doc.items() if key not in CONTROL_TABLES})
    overrides = {**(overrides or {}), **({} if t_final is None else {"simulation.t_final": t_final})}
    for key, value in overrides.items():
        _get(doc, key)  # exists
        _put(doc, key, value)
    pv = {f.name: declared_value(doc, f) for f in lay.p}
    _check_allocation(pv, n)
    kv = {f.name: declared_value(doc, f) for f in lay.k}
    settings = Settings.from_section(doc["simulation"])

    p, k = lay.p.pack(pv), lay.k.pack(kv)
    x0, commanded, cables = _initial_state(doc["initial"], lay)
    control = _control(tables, x0, float(kv["z_d"]), lay)
    if control.kind == "mpc" and settings.integrator not in integrators.COMPILED:
        raise ScenarioError("simulation.integrator", "the predictive controller runs in the compiled driver (its "
                                                     f"command filter is a state there): one of "
                                                     f"{', '.join(integrators.COMPILED)}, got {settings.integrator!r}")
    doc.update(copy.deepcopy(tables))
    loaded = Loaded(x0, p, k, settings, doc, lay, _distance(doc["initial"]["distance"], pv, n), control,
                    (tuple(cables), tuple(commanded)))
    if cables:
        loaded.x0 = paper.commanded_cables(loaded.x0, p, k, only=cables, family=_family(loaded))
    if commanded:
        loaded.x0 = paper.commanded_attitudes(loaded.x0, p, k, only=commanded, family=_family(loaded))
    return loaded


def _family(loaded: Loaded):
    from cablesus.family import FamilyError

    try:
        return loaded.family
    except FamilyError as exc:
        raise ScenarioError("quadrotor", str(exc)) from None


def _distance(value: Any, pv: dict[str, Any], n: int) -> np.ndarray:
    """initial.distance: "taut" or one distance per cable, each in (0, l_i]."""
    lengths = np.array([pv[f"l_{i}"] for i in range(n)])
    if isinstance(value, str):
        if value != "taut":
            raise ScenarioError("initial.distance", f'must be "taut" or an array of {n} distances, got {value!r}')
        return lengths
    d = _array(value, (n,), "initial.distance")
    for i in range(n):
        if not 0 < d[i] <= lengths[i]:
            raise ScenarioError("initial.distance", f"cable {i}: {d[i]:g} m must be in (0, l_{i} = {lengths[i]:g} m] "
                                                    "(a cable cannot be longer than its length)")
    return d


def _rotation(value: Any, key: str) -> np.ndarray:
    R = _array(value, (3, 3), key)
    err = np.abs(R.T @ R - np.eye(3)).max()
    if err > ROT_TOL or np.linalg.det(R) <= 0:
        raise ScenarioError(key, f"must be a rotation matrix (|R^T R - I| = {err:.1e} > {ROT_TOL:g} "
                                 f"or det R = {np.linalg.det(R):.3g} <= 0)")
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt


def _initial_state(init: dict[str, Any], lay: Layouts) -> tuple[np.ndarray, list[int], list[int]]:
    """x0, the quadrotors whose R_i is "commanded", and the cables whose q_i is "commanded"."""
    X = lay.x
    vals: dict[str, Any] = {}
    commanded, cables = [], []
    for f in X:
        key = f"initial.{f.name}"
        v = init[f.name]  # (initial.distance belongs to the slack-cable model: see _distance)
        if f.name.startswith("q_") and v == "commanded":
            w = _array(init[f.rate], (3,), f"initial.{f.rate}") if f.rate else np.zeros(3)
            if np.any(w != 0):
                raise ScenarioError(f"initial.{f.rate}", f'must be [0, 0, 0] when {f.name} is "commanded" '
                                                         "(the cable starts at rest along its command)")
            cables.append(int(f.name[2:]))
            vals[f.name] = np.array([0.0, 0.0, 1.0])  # replaced once mu is known
        elif f.name.startswith("R_"):
            if f.name != "R_p" and v == "commanded":
                commanded.append(int(f.name[2:]))
                vals[f.name] = np.eye(3)
            else:
                vals[f.name] = _rotation(v, key)
        else:
            vals[f.name] = _array(v, f.shape, key)
    for i in lay.quadrotors():
        q, w = vals[f"q_{i}"], vals[f"w_{i}"]
        n = np.linalg.norm(q)
        if abs(n - 1) > UNIT_TOL:
            raise ScenarioError(f"initial.q_{i}", f"must be a unit vector (|q| = {n:.6g}, tolerance {UNIT_TOL:g})")
        q = q / n
        if abs(w @ q) > ORTHO_TOL * (1 + np.linalg.norm(w)):
            raise ScenarioError(f"initial.w_{i}", f"must be perpendicular to q_{i} (w.q = {w @ q:.3g})")
        vals[f"q_{i}"], vals[f"w_{i}"] = q, w - (w @ q) * q
    return X.pack(vals), commanded, cables


def read_toml(path: str | Path, what: str = "scenario") -> dict[str, Any]:
    """Parse a TOML file; any failure is one ScenarioError naming the file."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ScenarioError(str(path), "no such file") from None
    except IsADirectoryError:
        raise ScenarioError(str(path), f"is a folder, not a {what} file") from None
    except UnicodeDecodeError:
        raise ScenarioError(str(path), "not UTF-8 text") from None
    except OSError as exc:
        raise ScenarioError(str(path), f"cannot read ({exc.strerror})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(str(path), f"malformed TOML: {exc}") from None


def load(path: str | Path | None, t_final: float | None = None,
         overrides: dict[str, Any] | None = None) -> Loaded:
    """Read and validate a scenario file (None: the default scenario); see ``from_document``."""
    return from_document({} if path is None else read_toml(path), t_final, overrides)
