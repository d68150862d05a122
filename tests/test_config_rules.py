"""Contract: every validation rule of scenarios and sweeps, for every key, gives one line naming exactly that key."""

from __future__ import annotations

import copy
import math
import re

import numpy as np
import pytest
import tomlkit

from cablesus import cli, sweep
from cablesus.scenario import config
from cablesus.scenario.values import ScenarioError

# The table is generated from the default scenario document (what ``cablesus config`` prints), so a
# key added later gets its cases without an edit here.  Every scalar is positive except these:
SIGNED = {"gains.z_d", "gains.k_int", "gains.k_lead"}  # k_int, k_lead >= 0 have their own cases below
# where inf is a valid value (no upper bound) the finite rule is checked with nan only
INF_ALLOWED_SECTIONS = {"simulation"}

NOT_A_NUMBER = "must be a number"
FINITE = "finite"
POSITIVE = r"> 0|positive"
SHAPE = r"shape"


def _leaves(doc, prefix=""):
    """(key, path, value) for every leaf of a scenario document; quadrotor tables indexed."""
    for name, val in doc.items():
        key = f"{prefix}{name}"
        if isinstance(val, dict):
            yield from _leaves(val, key + ".")
        elif isinstance(val, list) and val and isinstance(val[0], dict):
            for i, sub in enumerate(val):
                yield from _leaves(sub, f"{key}[{i}].")
        else:
            yield key, val


def _override(key: str, value) -> dict:
    """The smallest scenario document that sets ``key`` (default document keys) to ``value``."""
    doc: dict = {}
    node = doc
    parts = key.split(".")
    for j, part in enumerate(parts):
        m = re.fullmatch(r"(\w+)\[(\d+)\]", part)
        last = j == len(parts) - 1
        if m:
            name, i = m.group(1), int(m.group(2))
            tables = [{} for _ in config.default_document()[name]]
            node[name] = tables
            node = tables[i]
        elif last:
            node[part] = value
        else:
            node = node.setdefault(part, {})
    return doc


def _cases_for(key: str, val) -> list[tuple[str, object, str]]:
    """(label, bad value, reason regex) for one key of the default document."""
    section = key.split(".")[0].split("[")[0]
    name = key.rsplit(".", 1)[-1]
    out: list[tuple[str, object, str]] = []
    if isinstance(val, bool):
        return [("string", "yes", r"must be"), ("number", 1.5, r"must be")]
    if isinstance(val, str):
        if name.startswith("R_"):  # a quadrotor attitude: "commanded" or a rotation matrix
            return [("other string", "commandd", SHAPE)] + _cases_for(key, np.eye(3).tolist())
        return [("unknown choice", "bogus", r"one of|must be"), ("number", 3, r"one of|must be")]
    if isinstance(val, (int, float)):
        out += [("nan", math.nan, FINITE), ("string", "abc", NOT_A_NUMBER), ("bool", True, NOT_A_NUMBER),
                ("array", [val], NOT_A_NUMBER)]
        if section not in INF_ALLOWED_SECTIONS:
            out.append(("inf", math.inf, FINITE))
        if key not in SIGNED:
            out += [("-1", -1.0, POSITIVE), ("0", 0.0, POSITIVE)]
        return out
    arr = np.array(val, dtype=float)
    entry = (0,) * arr.ndim

    def with_entry(v):
        a = np.array(val, dtype=object)
        a[entry] = v
        return a.tolist()

    out += [("scalar", 1.0, SHAPE), ("one entry more", np.append(arr.ravel(), 0.0).tolist(), SHAPE),
            ("nested", [arr.tolist()], SHAPE), ("nan entry", with_entry(math.nan), FINITE),
            ("inf entry", with_entry(math.inf), FINITE), ("string entry", with_entry("x"), NOT_A_NUMBER),
            ("bool entry", with_entry(True), NOT_A_NUMBER)]
    if arr.ndim == 2:
        ragged = arr.tolist()
        ragged[1] = ragged[1][:2]
        out += [("ragged", ragged, SHAPE), ("transposed shape", arr[:2].tolist(), SHAPE)]
    if name == "inertia":
        d = np.diag(arr)
        s = d.sum()
        asym = arr.copy()
        asym[0, 1] += 0.1 * d.min()
        out += [("asymmetric", asym.tolist(), "symmetric"),
                ("negative moment", np.diag([-d[0], d[1], d[2]]).tolist(), "positive definite"),
                ("zero moment", np.diag([0.0, s / 2, s / 2]).tolist(), "positive definite"),
                ("triangle inequality", np.diag([0.05 * s, 0.05 * s, s]).tolist(), "triangle inequality"),
                ("triangle inequality, rotated", _rotated(np.diag([0.05 * s, 0.05 * s, s])).tolist(),
                 "triangle inequality")]
    elif name.startswith("R_"):
        out += [("not orthogonal", [[1, 0, 0], [0, 1, 0], [0, 0, 1.1]], "rotation"),
                ("reflection", [[1, 0, 0], [0, 1, 0], [0, 0, -1]], "rotation")]
        if name == "R_p":
            out.append(("commanded", "commanded", SHAPE))  # only a quadrotor attitude can be commanded
    elif re.fullmatch(r"q_\d+", name):
        out += [("too long", (1.01 * arr).tolist(), "unit vector"), ("zero", [0.0, 0.0, 0.0], "unit vector")]
    elif re.fullmatch(r"w_\d+", name):
        q = np.array(config.default_document()["initial"]["q_" + name[2:]], float)
        out.append(("along q", (arr + 0.5 * q).tolist(), "perpendicular"))
    return out


def _rotated(J: np.ndarray) -> np.ndarray:
    c, s = math.cos(0.3), math.sin(0.3)
    Q = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    M = Q @ J @ Q.T
    return (M + M.T) / 2


def scenario_cases() -> dict[str, tuple[dict, str, str]]:
    """label -> (override document, key the one line must name, reason regex)."""
    base = config.default_document()
    cases: dict[str, tuple[dict, str, str]] = {}
    for key, val in _leaves(base):
        for label, bad, reason in _cases_for(key, val):
            cases[f"{key}: {label}"] = (_override(key, bad), key, reason)
    # structure: unknown keys and non-tables at every level, the number of quadrotors
    tables = [("", base)] + [(f"{k}.", v) for k, v in base.items() if isinstance(v, dict)]
    tables += [(f"quadrotor[{i}].", q) for i, q in enumerate(base["quadrotor"])]
    for where, _ in tables:
        bogus = where + "bogus_key"
        doc = _override(bogus, 1.0) if where else {"bogus_key": 1.0}
        cases[f"{bogus}: unknown"] = (doc, bogus, "unknown key")
    for k, v in base.items():
        if isinstance(v, dict):
            cases[f"{k}: not a table"] = ({k: 3.0}, k, "must be a table")
    n = len(base["quadrotor"])
    cases["quadrotor: too few"] = ({"quadrotor": [{}] * 2}, "quadrotor", "at least 3")
    cases["gains.k_int: -1"] = ({"gains": {"k_int": -1.0}}, "gains.k_int", ">= 0")
    cases["gains.k_lead: -1"] = ({"gains": {"k_lead": -1.0}}, "gains.k_lead", ">= 0")
    cases["gains.k_int: > 0 with the predictive controller"] = (
        {"controller": {"kind": "mpc"}, "gains": {"k_int": 0.5}}, "gains.k_int", "must be 0 with controller.kind")
    # coincident attachments make A A^T singular (collinear ones are in test_any_n.py)
    cases["quadrotor[*].attachment: coincident"] = (
        {"quadrotor": [{"attachment": [0.1, 0.1, 0.0]}] * n}, "quadrotor[*].attachment", "coincident")
    cases["quadrotor: not an array"] = ({"quadrotor": {"mass": 1.0}}, "quadrotor", "array of tables")
    cases["quadrotor[1]: not a table"] = ({"quadrotor": [{}, 3.0, {}]}, "quadrotor[1]", "must be a table")
    a = [q["attachment"] for q in base["quadrotor"]]
    mid = [(a[0][0] + a[1][0]) / 2, (a[0][1] + a[1][1]) / 2, 0.0]
    cases["attachments collinear"] = ({"quadrotor": [{}, {}, {"attachment": mid}]}, "quadrotor[*].attachment",
                                      "collinear")
    cases.update(rotor_cases(n))
    return cases


def _rotors_on_every_quadrotor(n: int, i: int | None = None, **table) -> dict:
    """A document with a [quadrotor.rotors] table on each of n quadrotors, quadrotor i's with ``table``."""
    return {"quadrotor": [{"rotors": dict(table) if j == i else {}} for j in range(n)]}


def rotor_cases(n: int) -> dict[str, tuple[dict, str, str]]:
    """The optional [quadrotor.rotors] table (not in the default document: a scenario without it has the ideal
    actuators): every rule of each of its keys, on quadrotor 1 of a team that has the table everywhere, and
    the rules across them."""
    fields = [f for f in config.layouts(n).p if config.is_rotor_field(f) and f.key.startswith("quadrotor[1].")]
    assert [f.key.rsplit(".", 1)[1] for f in fields] == ["arm", "thrust_min", "thrust_max", "yaw_coefficient",
                                                          "time_constant"]
    cases: dict[str, tuple[dict, str, str]] = {}
    for f in fields:
        name = f.key.rsplit(".", 1)[1]
        for label, bad, reason in _cases_for(f.key, f.default):
            if f.rule == "nonnegative" and label == "0":
                continue  # no lag, no idle thrust: valid
            if f.rule == "nonnegative" and label == "-1":
                reason = ">= 0"
            cases[f"{f.key}: {label}"] = (_rotors_on_every_quadrotor(n, 1, **{name: bad}), f.key, reason)
    cases["quadrotor[1].rotors.bogus_key: unknown"] = (_rotors_on_every_quadrotor(n, 1, bogus_key=1.0),
                                                       "quadrotor[1].rotors.bogus_key", "unknown key")
    cases["quadrotor[1].rotors: not a table"] = (
        {"quadrotor": [{"rotors": 3.0 if j == 1 else {}} for j in range(n)]}, "quadrotor[1].rotors",
        "must be a table")
    cases["quadrotor[0].rotors: on some quadrotors only"] = (
        {"quadrotor": [{"rotors": {}} if j else {} for j in range(n)]}, "quadrotor[0].rotors",
        "every quadrotor needs one")
    cases["quadrotor[1].rotors.thrust_max: not above thrust_min"] = (
        _rotors_on_every_quadrotor(n, 1, thrust_min=2.0, thrust_max=2.0), "quadrotor[1].rotors.thrust_max",
        "must be > thrust_min")
    cases["quadrotor[1].rotors.thrust_max: below the weight"] = (  # 4 x 1.85 N < 0.755 kg x 9.81 m/s^2
        _rotors_on_every_quadrotor(n, 1, thrust_max=1.85), "quadrotor[1].rotors.thrust_max", "weight")
    return cases


SCENARIO_CASES = scenario_cases()


def test_every_key_of_the_default_document_has_cases():
    keyed = {key for _, key, _ in SCENARIO_CASES.values()}
    for key, _ in _leaves(config.default_document()):
        assert key in keyed, key
    assert len(SCENARIO_CASES) > 400


@pytest.mark.parametrize("label", list(SCENARIO_CASES))
def test_bad_scenario_value(label):
    doc, key, reason = SCENARIO_CASES[label]
    with pytest.raises(ScenarioError) as info:
        config.from_document(copy.deepcopy(doc))
    err = info.value
    assert err.key == key, (label, str(err))
    assert "\n" not in str(err) and str(err).startswith(f"{key}: ")
    assert re.search(reason, err.reason), (label, str(err))


# a few of the table's cases through the command line: exit 2, one line on stderr, no output file
CLI_CASES = ["quadrotor[1].mass: -1", "quadrotor[2].inertia: asymmetric", "plate.inertia: triangle inequality",
             "gains.k7: nan", "initial.R_p: reflection", "initial.q_2: too long", "simulation.t_final: 0",
             "quadrotor[0].cable_length: string", "quadrotor[*].attachment: coincident", "gains.k_int: -1",
             "quadrotor[1].rotors.time_constant: -1", "quadrotor[0].rotors: on some quadrotors only",
             "quadrotor[1].rotors.thrust_max: below the weight"]


@pytest.mark.parametrize("label", CLI_CASES)
@pytest.mark.parametrize("command", ["simulate", "linearize"])
def test_bad_scenario_value_on_the_command_line(label, command, tmp_path, capsys):
    doc, key, reason = SCENARIO_CASES[label]
    path = tmp_path / "bad.toml"
    path.write_text(tomlkit.dumps(doc))
    out = tmp_path / "out.npz"
    code = cli.main([command, str(path), "--out", str(out)] + (["--quiet"] if command == "simulate" else []))
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and f"{key}: " in lines[0] and re.search(reason, lines[0]), err
    assert not out.exists()


# -- sweep files -----------------------------------------------------------------------------

AXIS = {"key": "gains.k1", "low": 1.0, "high": 2.0}


def _sweep_text(section: dict, top: dict | None = None) -> str:
    doc = dict(top or {})
    doc["sweep"] = section
    return tomlkit.dumps(doc)


def _section(**kw) -> dict:
    sec = {"method": "sobol", "samples": 4, "seed": 1, "t_final": 0.5, "batch": 2, "vary": [dict(AXIS)]}
    for k, v in kw.items():
        if v is None:
            sec.pop(k, None)
        else:
            sec[k] = v
    return sec


def sweep_cases() -> dict[str, tuple[str, str, str]]:
    """label -> (sweep file text, key the one line must name, reason regex)."""
    cases: dict[str, tuple[str, str, str]] = {}

    def add(label, section, key, reason, top=None):
        cases[label] = (_sweep_text(section, top), key, reason)

    for name, bads in {"samples": [0, -1, 1.5, True, "4"], "seed": [-1, 1.5, True, "1"],
                       "batch": [0, -1, 1.5, True, "2"]}.items():
        for bad in bads:
            add(f"sweep.{name} = {bad!r}", _section(**{name: bad}), f"sweep.{name}", r"integer")
    for bad, reason in ((math.nan, FINITE), (-1.0, POSITIVE), (0.0, POSITIVE), ("x", NOT_A_NUMBER)):
        add(f"sweep.t_final = {bad!r}", _section(t_final=bad), "sweep.t_final", reason)
        for tol in sweep.TOLERANCES:
            add(f"sweep.tolerances.{tol} = {bad!r}", _section(tolerances={tol: bad}), f"sweep.tolerances.{tol}",
                reason)
    add("sweep.tolerances unknown", _section(tolerances={"atitude_deg": 1.0}), "sweep.tolerances.atitude_deg",
        "unknown key")
    add("sweep.tolerances not a table", _section(tolerances=3), "sweep.tolerances", "must be a table")
    add("sweep.method", _section(method="random"), "sweep.method", "one of")
    add("sweep unknown key", _section(methdo="grid"), "sweep.methdo", "did you mean 'method'")
    add("top-level unknown key", _section(), "simulation", "unknown key", top={"simulation": {"t_final": 1.0}})
    add("scenario not a name", _section(), "scenario", "file name", top={"scenario": 3})
    cases["missing [sweep]"] = ("scenario = 'x.toml'\n", "sweep", "missing")
    add("nothing to sweep", _section(vary=None), "sweep.vary", "nothing to sweep")
    for axes in ("vary", "mismatch"):
        add(f"sweep.{axes} not an array", _section(**{axes: 3}), f"sweep.{axes}", "array of tables")
        where = f"sweep.{axes}[0]"
        key = "ball.mass" if axes == "mismatch" else "gains.k1"
        ax = {"key": key, "low": 0.1, "high": 0.2}

        def axis_case(label, entry, k, reason, method="sobol", axes=axes):
            add(f"{axes}: {label}", _section(**{"method": method, "vary": None, axes: [entry]}), k, reason)

        axis_case("not a table", 3, where, "must be a table")
        axis_case("unknown key", {**ax, "hgih": 1.0}, f"{where}.hgih", "unknown key")
        axis_case("no key", {"low": 0.1, "high": 0.2}, f"{where}.key", "missing")
        axis_case("key not a string", {**ax, "key": 3}, f"{where}.key", "missing")
        axis_case("no such scenario key", {**ax, "key": "ball.mas"}, "ball.mas", "no such scenario key")
        axis_case("not a number", {**ax, "key": "ball"}, "ball", "must name a number")
        axis_case("index out of range", {**ax, "key": "quadrotor[3].mass"}, "quadrotor[3].mass", "out of range")
        axis_case("malformed key", {**ax, "key": "ball..mass"}, "ball..mass", "not a scenario key")
        for bound in ("low", "high"):
            axis_case(f"no {bound}", {k: v for k, v in ax.items() if k != bound}, f"{where}.{bound}", "missing")
            for bad, reason in ((math.nan, FINITE), (math.inf, FINITE), ("x", NOT_A_NUMBER), (True, NOT_A_NUMBER)):
                axis_case(f"{bound} = {bad!r}", {**ax, bound: bad}, f"{where}.{bound}", reason)
        axis_case("high below low", {**ax, "low": 0.2, "high": 0.1}, f"{where}.high", "must be >= low")
        for bad in (0, -1, 1.5, True):
            axis_case(f"count = {bad!r}", {**ax, "count": bad}, f"{where}.count", "positive integer", "grid")
        for bad, reason in (([], "non-empty"), (3, "non-empty"), ([math.nan], FINITE), (["x"], NOT_A_NUMBER)):
            axis_case(f"values = {bad!r}", {"key": key, "values": bad}, f"{where}.values", reason, "grid")
        axis_case("grid without values or count", ax, f"sweep axis {key}", "values = \\[...\\] or count", "grid")
        axis_case("sobol with values", {"key": key, "values": [0.1]}, f"sweep axis {key}", "low and high")
    for section in ("gains.k1", "initial.r_b[0]", "simulation.t_final"):
        add(f"mismatch of {section}", _section(vary=None, mismatch=[{**AXIS, "key": section}]),
            "sweep.mismatch[0].key", "physical parameters")
    add("duplicate axis", _section(vary=[dict(AXIS), dict(AXIS)]), "sweep axis gains.k1", "appears twice")
    add("plot names an unswept column", _section(plot=["gains.k2"]), "sweep.plot", "swept columns")
    add("plot not a list", _section(plot="gains.k1"), "sweep.plot", "swept columns")
    add("plot too long", _section(plot=["gains.k1"] * 3), "sweep.plot", "swept columns")
    return cases


SWEEP_CASES = sweep_cases()


@pytest.mark.parametrize("label", list(SWEEP_CASES))
def test_bad_sweep_value(label, tmp_path):
    text, key, reason = SWEEP_CASES[label]
    path = tmp_path / "sweep.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as info:
        sweep.load_spec(path)
    err = info.value
    assert err.key == key, (label, str(err))
    assert "\n" not in str(err) and str(err).startswith(f"{key}: ")
    assert re.search(reason, err.reason), (label, str(err))


def test_bad_base_scenario_of_a_sweep(tmp_path):
    """The base scenario of a sweep goes through the same rules (one of the scenario cases)."""
    doc, key, reason = SCENARIO_CASES["quadrotor[1].mass: -1"]
    (tmp_path / "base.toml").write_text(tomlkit.dumps(doc))
    path = tmp_path / "sweep.toml"
    path.write_text(_sweep_text(_section(), {"scenario": "base.toml"}))
    with pytest.raises(ScenarioError) as info:
        sweep.load_spec(path)
    assert info.value.key == key and re.search(reason, info.value.reason)


@pytest.mark.parametrize("label", ["sweep.samples = 0", "vary: high below low", "sweep.tolerances.r_b = nan",
                                   "mismatch of gains.k1", "vary: values = []"])
def test_bad_sweep_value_on_the_command_line(label, tmp_path, capsys):
    text, key, reason = SWEEP_CASES[label]
    path = tmp_path / "sweep.toml"
    path.write_text(text)
    code = cli.main(["sweep", str(path), "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and f"{key}: " in lines[0] and re.search(reason, lines[0]), err
    assert not (tmp_path / "o").exists()


# -- the file itself -------------------------------------------------------------------------

def _file_cases(tmp_path):
    (tmp_path / "folder.toml").mkdir()
    (tmp_path / "bin.toml").write_bytes(b"gravity = 9.81 # \xff\n")
    (tmp_path / "bad.toml").write_text("[plate\nmass = 1\n")
    (tmp_path / "plain").write_text("x")
    return {"missing": (tmp_path / "nope.toml", "no such file"),
            "folder": (tmp_path / "folder.toml", "is a folder"),
            "not UTF-8": (tmp_path / "bin.toml", "not UTF-8"),
            "under a file": (tmp_path / "plain" / "s.toml", r"cannot read \(Not a directory\)"),
            "malformed": (tmp_path / "bad.toml", "malformed TOML")}


@pytest.mark.parametrize("case", ["missing", "folder", "not UTF-8", "under a file", "malformed"])
@pytest.mark.parametrize("reader", ["scenario", "sweep"])
def test_unreadable_file(case, reader, tmp_path):
    path, reason = _file_cases(tmp_path)[case]
    with pytest.raises(ScenarioError) as info:
        config.load(path) if reader == "scenario" else sweep.load_spec(path)
    assert info.value.key == str(path) and re.search(reason, info.value.reason) and "\n" not in str(info.value)
