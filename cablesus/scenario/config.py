"""Scenario files: TOML in, validated vectors out, one clear line per mistake.

The keys follow docs/interface.md.  Any key left out takes its default, and
the default scenario is the paper's simulation (``cablesus config`` prints
it).  Every check raises ``ScenarioError`` (cablesus.scenario.values) naming the key
and the reason.  The tables have their own modules: ``[simulation]`` is
cablesus.scenario.settings, ``[controller]``, ``[reference]`` and ``[mpc]`` are
cablesus.scenario.control.  Tolerances are stated where they apply:

* |q_i| must be within ``UNIT_TOL`` = 1e-3 of 1.  The paper prints 4 digits,
  so q_1(0) = q_2(0) has |q| = 1.000025.  Accepted values are normalized.
* |w_i . q_i| <= ``ORTHO_TOL`` (1 + |w_i|), with ORTHO_TOL = 1e-6.
* |R^T R - I| <= ``values.ROT_TOL`` = 1e-6 and det R > 0.  Accepted values are
  re-orthonormalized (polar factor), so the state starts on SO(3) to rounding.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from cablesus.layout import MIN_QUADROTORS, N_QUAD, Field, Layouts, layouts
from cablesus.output.readouts import target_height
from cablesus.run import integrators
from cablesus.scenario import initial as paper
from cablesus.scenario.control import CONTROL_TABLES, Control, check_gains, read_control
from cablesus.scenario.settings import Settings
from cablesus.scenario.values import (
    ScenarioError,
    check_keys,
    get,
    key_path,
    put,
    read_array,
    read_inertia,
    read_number,
    read_rotation,
    read_toml,
)

UNIT_TOL = 1e-3
ORTHO_TOL = 1e-6


PLANT_SECTIONS = tuple(dict.fromkeys(key_path(f.key)[0] for f in layouts(N_QUAD).p))
"""The top-level entries that hold physical parameters (what a model mismatch may change)."""

ROTORS = "rotors"
"""``[quadrotor.rotors]``: a quadrotor's four rotors (their fields in cablesus/layout/), on every quadrotor or on
none.  Without them the quadrotors have the paper's ideal actuators and the rotor entries of p keep their
(inert) defaults; so the default document has no such table, and a document without one runs as before."""


def is_rotor_field(f: Field) -> bool:
    """Whether a declared parameter is a rotor's (its key ``quadrotor[i].rotors.<name>``)."""
    parts = key_path(f.key)
    return len(parts) == 4 and parts[0] == "quadrotor" and parts[2] == ROTORS


def rotor_defaults(lay: Layouts) -> dict[str, Any]:
    """The ``[quadrotor.rotors]`` table of its defaults (every quadrotor's are the same)."""
    return {key_path(f.key)[3]: toml_value(f.default) for f in lay.p
            if is_rotor_field(f) and key_path(f.key)[1] == 0}


def toml_value(value: Any) -> Any:
    """A declared default as TOML writes it: tuples (any depth) as lists."""
    return [toml_value(v) for v in value] if isinstance(value, (tuple, list)) else value


def _declared_document(lay: Layouts) -> dict[str, Any]:
    """Every declared parameter and gain at its key, with its default; top-level numbers before tables
    (TOML's order), each part in declaration order."""
    doc: dict[str, Any] = {"quadrotor": [{} for _ in lay.quadrotors()]}
    for f in [*lay.p, *lay.k]:
        if not is_rotor_field(f):  # an optional table: see ROTORS
            put(doc, f.key, toml_value(f.default))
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
    import tomlkit  # here, not at the top: a run that writes no file does not pay for it at start-up

    text = tomlkit.dumps(default_document())
    second = text.index("[[quadrotor]]", text.index("[[quadrotor]]") + 1)  # after the first quadrotor's keys
    return head + text[:second] + _rotors_comment(layouts(N_QUAD)) + text[second:]


def _rotors_comment(lay: Layouts) -> str:
    """The optional ``[quadrotor.rotors]`` table, commented out, where it goes (see ROTORS)."""
    lines = ["# Real rotors, optional: this table under every quadrotor or under none (none: the paper's ideal",
             "# actuators). Each rotor's thrust is limited to [thrust_min, thrust_max] and lags its command.",
             f"# [quadrotor.{ROTORS}]"]
    for f in lay.p:
        if is_rotor_field(f) and key_path(f.key)[1] == 0:
            what = f.doc.removeprefix("quadrotor 0 ")
            lines.append(f"# {key_path(f.key)[3]} = {toml_value(f.default)!r}".ljust(28) + f"# {f.unit}: {what}")
    return "\n".join(lines) + "\n\n"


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
    rotors: bool = False  # [quadrotor.rotors] on every quadrotor: the rotor closed loops (else ideal actuators)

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
        from cablesus.model.family import family_of

        return family_of(self.n)

    def toml(self) -> str:
        import tomlkit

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
                own = base["quadrotor"][i]
                if ROTORS in q and ROTORS not in own:  # the optional table: its defaults under the given keys
                    own = {**own, ROTORS: rotor_defaults(layouts(len(val)))}
                merged.append(_merge(own, q, f"quadrotor[{i}]."))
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


def _has_rotors(quads: list[dict[str, Any]]) -> bool:
    """Whether every quadrotor has a [quadrotor.rotors] table (none: False; some only: refused)."""
    have = [ROTORS in q for q in quads]
    if any(have) and not all(have):
        i, j = have.index(False), have.index(True)
        raise ScenarioError(f"quadrotor[{i}].{ROTORS}", f"missing: quadrotor {j} has a [quadrotor.{ROTORS}] "
                                                        "table, so every quadrotor needs one (or none, for the "
                                                        "ideal actuators)")
    return all(have)


def _check_rotors(pv: dict[str, Any], n: int) -> None:
    """Each quadrotor's rotors: a thrust range, and four of them able to lift the vehicle."""
    for i in range(n):
        lo, hi = pv[f"thrust_min_{i}"], pv[f"thrust_max_{i}"]
        key = f"quadrotor[{i}].{ROTORS}.thrust_max"
        if hi <= lo:
            raise ScenarioError(key, f"must be > thrust_min = {lo:g} N, got {hi:g} N")
        weight = pv[f"m_{i}"] * pv["g"]
        if 4 * hi < weight:
            raise ScenarioError(key, f"4 rotors of {hi:g} N ({4 * hi:g} N) cannot lift the quadrotor's weight "
                                     f"m g = {weight:.4g} N")


def declared_value(doc: dict[str, Any], f: Field) -> Any:
    """The value of a declared parameter or gain in a merged document, checked against its rule."""
    value, key = get(doc, f.key), f.key
    if f.rule == "inertia":
        return read_inertia(value, key)
    arr = read_number(value, key) if f.size == 1 else read_array(value, f.shape, key)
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
        get(doc, key)  # exists
        put(doc, key, value)
    rotors = _has_rotors(doc["quadrotor"])
    pv = {f.name: declared_value(doc, f) if rotors or not is_rotor_field(f) else f.default
          for f in lay.p}
    if rotors:
        _check_rotors(pv, n)
    _check_allocation(pv, n)
    kv = {f.name: declared_value(doc, f) for f in lay.k}
    settings = Settings.from_section(doc["simulation"])

    p, k = lay.p.pack(pv), lay.k.pack(kv)
    x0, commanded, cables = _initial_state(doc["initial"], lay)
    control = read_control(tables, x0, float(kv["z_d"]), lay)
    check_gains(control, kv)
    if control.kind == "mpc" and settings.integrator not in integrators.COMPILED:
        raise ScenarioError("simulation.integrator", "the predictive controller runs in the compiled driver (its "
                                                     f"command filter is a state there): one of "
                                                     f"{', '.join(integrators.COMPILED)}, got {settings.integrator!r}")
    doc.update(copy.deepcopy(tables))
    loaded = Loaded(x0, p, k, settings, doc, lay, _distance(doc["initial"]["distance"], pv, n), control,
                    (tuple(cables), tuple(commanded)), rotors)
    if cables:
        loaded.x0 = paper.commanded_cables(loaded.x0, p, k, only=cables, family=_family(loaded))
    if commanded:
        loaded.x0 = paper.commanded_attitudes(loaded.x0, p, k, only=commanded, family=_family(loaded))
    return loaded


def _family(loaded: Loaded):
    from cablesus.model.family import FamilyError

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
    d = read_array(value, (n,), "initial.distance")
    for i in range(n):
        if not 0 < d[i] <= lengths[i]:
            raise ScenarioError("initial.distance", f"cable {i}: {d[i]:g} m must be in (0, l_{i} = {lengths[i]:g} m] "
                                                    "(a cable cannot be longer than its length)")
    return d


def _initial_state(init: dict[str, Any], lay: Layouts) -> tuple[np.ndarray, list[int], list[int]]:
    """x0, the quadrotors whose R_i is "commanded", and the cables whose q_i is "commanded"."""
    X = lay.x
    vals: dict[str, Any] = {}
    commanded, cables = [], []
    for f in X:
        key = f"initial.{f.name}"
        v = init[f.name]  # (initial.distance belongs to the slack-cable model: see _distance)
        if f.name.startswith("q_") and v == "commanded":
            w = read_array(init[f.rate], (3,), f"initial.{f.rate}") if f.rate else np.zeros(3)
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
                vals[f.name] = read_rotation(v, key)
        else:
            vals[f.name] = read_array(v, f.shape, key)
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


def load(path: str | Path | None, t_final: float | None = None,
         overrides: dict[str, Any] | None = None) -> Loaded:
    """Read and validate a scenario file (None: the default scenario); see ``from_document``."""
    return from_document({} if path is None else read_toml(path), t_final, overrides)
