"""Contract: every scenario and sweep key lands in exactly its entries of p, k and x0 (docs/interface.md)."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import tomlkit

from cablesus import sweep
from cablesus.layout import K, P, X
from cablesus.scenario import config, values

N = 3  # the contract's sizes below are written out for N = 3

# -- the offsets of docs/interface.md, by hand (not from cablesus.layout) -------------------

P_SIZE, K_SIZE, X_SIZE = 17 + 21 * N, 14, 22 + 18 * N  # p: the rotors (5 per quadrotor) last
ROTORS_AT = 17 + 16 * N
"""p[ROTORS_AT:]: arm, thrust_min, thrust_max, yaw_coefficient, time_constant of each quadrotor; a document
without [quadrotor.rotors] (the one below) leaves them at their (inert) defaults."""
ROTOR_DEFAULTS = [0.17, 0.0, 5.0, 0.016, 0.03] * N
GAIN_ORDER = ["k1", "k2", "k3", "k4", "k5", "k6", "k7", "k8", "kR", "kW", "eps", "z_d", "k_int", "k_lead"]
X_BLOCKS = {"o_p": (0, 3), "v_p": (3, 3), "R_p": (6, 9), "W_p": (15, 3), "r_b": (18, 2), "v_b": (20, 2)}
for _i in range(N):
    X_BLOCKS.update({f"q_{_i}": (22 + 18 * _i, 3), f"w_{_i}": (25 + 18 * _i, 3),
                     f"R_{_i}": (28 + 18 * _i, 9), f"W_{_i}": (37 + 18 * _i, 3)})


def p_entries(key: str) -> tuple[str, list[int]]:
    """The entries of p that the scenario key ``key`` (one number) sets, from interface.md."""
    path = values.key_path(key)
    if path == ["gravity"]:
        return "p", [11]
    if path == ["plate", "mass"]:
        return "p", [0]
    if path == ["ball", "mass"]:
        return "p", [1]
    if path[:2] == ["plate", "inertia"]:
        r, c = path[2:]
        return "p", sorted({2 + 3 * r + c, 2 + 3 * c + r})
    aero = 12 + 14 * N  # wind (3), drag_p (2), drag_i (2 each): after every earlier entry
    if path[0] == "wind":
        return "p", [aero + path[1]]
    if path[:2] == ["plate", "drag"]:
        return "p", [aero + 3 + path[2]]
    assert path[0] == "quadrotor", key
    if path[2] == "drag":
        return "p", [aero + 5 + 2 * path[1] + path[3]]
    b = 12 + 14 * path[1]
    field = path[2]
    if field == "mass":
        return "p", [b]
    if field == "inertia":
        r, c = path[3:]
        return "p", sorted({b + 1 + 3 * r + c, b + 1 + 3 * c + r})
    if field == "cable_length":
        return "p", [b + 10]
    if field == "attachment":
        return "p", [b + 11 + path[3]]
    raise AssertionError(f"no interface.md entry for {key}")


def entries(key: str) -> tuple[str, list[int]]:
    """(vector, entries) that a numeric scenario key sets (row-major for matrices)."""
    path = values.key_path(key)
    if path[0] == "gains":
        return "k", [GAIN_ORDER.index(path[1])]
    if path[0] == "initial":
        start, size = X_BLOCKS[path[1]]
        flat = path[2] if len(path) == 3 else 3 * path[2] + path[3]
        assert flat < size
        return "x0", [start + flat]
    if path[0] == "simulation":
        return "settings", []
    return p_entries(key)


def x_block(name: str) -> set[int]:
    start, size = X_BLOCKS[name]
    return set(range(start, start + size))


# -- a scenario in which every physical value is distinct --------------------------------------

def _rotation(axis, angle) -> np.ndarray:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    S = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * S + (1 - math.cos(angle)) * S @ S


def _inertia(moments, axis, angle) -> list[list[float]]:
    Q = _rotation(axis, angle)
    J = Q @ np.diag(moments) @ Q.T
    return ((J + J.T) / 2).tolist()  # exactly symmetric, non-diagonal


def distinct_document() -> dict:
    doc = {
        "gravity": 9.79,
        "wind": [1.3, -2.7, 0.45],
        "plate": {"mass": 0.813, "inertia": _inertia([0.0061, 0.0083, 0.0127], [1, 2, 3], 0.41),
                  "drag": [0.0517, 0.0123]},
        "ball": {"mass": 0.117},
        "quadrotor": [
            {"mass": 0.7 + 0.031 * i, "inertia": _inertia([0.081 + 0.002 * i, 0.0853 + 0.003 * i, 0.139 + 0.001 * i],
                                                         [3 - i, 1 + i, 2], 0.27 + 0.11 * i),
             "cable_length": 0.93 + 0.071 * i,
             "attachment": [0.151 * math.cos(2.1 * i + 0.05), 0.149 * math.sin(2.1 * i + 0.05), 0.0],
             "drag": [0.101 + 0.013 * i, 0.0311 + 0.0017 * i]}
            for i in range(N)],
        "gains": {"k1": 4.1, "k2": 3.9, "k3": 2.2, "k4": 1.3, "k5": 3.3, "k6": 2.45, "k7": 880.0, "k8": 61.0,
                  "kR": 8.7, "kW": 2.6, "eps": 0.11, "z_d": 0.37, "k_int": 0.013, "k_lead": 1.7},
        "simulation": {"t_final": 1.25, "rtol": 3e-9, "atol": 4e-9, "dt": 2e-4, "dt_max": 4e-3,
                       "record_dt": 0.02, "min_tension_command": 2e-6},
    }
    init = {"o_p": [0.11, -0.12, 0.13], "v_p": [0.21, -0.22, 0.23],
            "R_p": _rotation([1, -2, 0.5], 0.7).tolist(), "W_p": [1.1, 1.2, 2.3],
            "r_b": [0.91, 1.02], "v_b": [0.51, 0.47]}
    for i in range(N):
        q = np.array([0.3 + 0.1 * i, -0.2 - 0.05 * i, 0.9])
        q /= np.linalg.norm(q)
        init[f"q_{i}"] = q.tolist()
        w = np.cross(q, [0.4 + 0.1 * i, 0.7, -0.3 * (i + 1)])
        init[f"w_{i}"] = (w - (w @ q) * q).tolist()
        init[f"R_{i}"] = _rotation([i + 1, 2.5 - i, 0.3], 0.5 + 0.2 * i).tolist()  # explicit: no "commanded"
        init[f"W_{i}"] = [0.31 + i, -0.42 - i, 0.53 + 2 * i]
    doc["initial"] = init
    # the keys the runtime adds to [simulation] later take distinct values too
    for j, (name, val) in enumerate(config.default_document()["simulation"].items()):
        if name not in doc["simulation"] and isinstance(val, (int, float)) and not isinstance(val, bool):
            doc["simulation"][name] = (val if math.isfinite(val) else 1e4) * (1.0 + 0.01 * (j + 1))
    return doc


def numeric_keys(doc, prefix: str = "") -> list[tuple[str, float]]:
    """Every number in a scenario document, as a sweep key (``quadrotor[1].inertia[0][2]``)."""
    out: list[tuple[str, float]] = []
    for name, val in doc.items():
        key = f"{prefix}{name}"
        if isinstance(val, dict):
            out += numeric_keys(val, key + ".")
        elif isinstance(val, list) and val and isinstance(val[0], dict):
            for i, sub in enumerate(val):
                out += numeric_keys(sub, f"{key}[{i}].")
        elif isinstance(val, list):
            arr = np.array(val, dtype=object)
            for idx in np.ndindex(*arr.shape):
                out.append((key + "".join(f"[{j}]" for j in idx), arr[idx]))
        elif isinstance(val, (int, float)) and not isinstance(val, bool):
            out.append((key, val))
    return out


@pytest.fixture(scope="module")
def loaded():
    return config.from_document(distinct_document())


def _expected(doc: dict) -> dict[str, np.ndarray]:
    """p, k, x0 written out from the document with the hand offsets above."""
    vec = {"p": np.full(P_SIZE, np.nan), "k": np.full(K_SIZE, np.nan), "x0": np.full(X_SIZE, np.nan)}
    vec["p"][ROTORS_AT:] = ROTOR_DEFAULTS
    for key, val in numeric_keys(doc):
        which, idx = entries(key)
        for j in idx:
            vec[which][j] = val
    return vec


def test_the_scenario_is_distinct():
    """Every value of p, k and x0 is different from every other, except the mirror entries of the
    (symmetric) inertias and the attachment points' z = 0: so a swap of any two changes a vector."""
    doc = distinct_document()
    exp = _expected(doc)
    mirrors = {b + 3 * r + c for b in [2] + [13 + 14 * i for i in range(N)] for r in range(3) for c in range(r)}
    z_zero = {25 + 14 * i for i in range(N)}
    p_vals = [v for j, v in enumerate(exp["p"][:ROTORS_AT]) if j not in mirrors | z_zero]
    assert len(set(p_vals)) == len(p_vals) == ROTORS_AT - len(mirrors) - len(z_zero)
    assert len(set(exp["k"])) == K_SIZE
    assert len(set(np.round(exp["x0"], 12))) == X_SIZE
    for row in doc["plate"]["inertia"]:  # really non-diagonal
        assert all(abs(v) > 1e-5 for v in row)


@pytest.mark.parametrize("vector", ["p", "k", "x0"])
def test_scenario_lands_entry_by_entry(loaded, vector):
    """from_document puts every key in its interface.md entry (entry by entry, by hand offsets)."""
    exp = _expected(distinct_document())[vector]
    got = getattr(loaded, vector)
    assert got.shape == exp.shape and not np.isnan(exp).any()
    tol = 1e-14 if vector == "x0" else 0.0  # x0: q_i normalized, R's re-orthonormalized (to rounding)
    bad = [j for j in range(exp.size) if not abs(got[j] - exp[j]) <= tol * max(1.0, abs(exp[j]))]
    assert not bad, [(j, got[j], exp[j]) for j in bad]


def test_scenario_lands_in_the_layout_fields(loaded):
    """The same through the layout module: P.unpack, K.unpack, X.unpack give back the document."""
    doc = distinct_document()
    ps, ks, xs = P.unpack(loaded.p), K.unpack(loaded.k), X.unpack(loaded.x0)
    assert ps["g"][0] == doc["gravity"] and ps["m_p"][0] == doc["plate"]["mass"]
    assert ps["m_b"][0] == doc["ball"]["mass"]
    assert np.array_equal(ps["J_p"], np.array(doc["plate"]["inertia"]))
    for i, q in enumerate(doc["quadrotor"]):
        assert ps[f"m_{i}"][0] == q["mass"] and ps[f"l_{i}"][0] == q["cable_length"]
        assert np.array_equal(ps[f"J_{i}"], np.array(q["inertia"]))
        assert np.array_equal(ps[f"x_{i}"], np.array(q["attachment"]))
    for name, val in doc["gains"].items():
        assert ks[name][0] == val, name
    for name, val in doc["initial"].items():
        assert np.allclose(xs[name], np.array(val), rtol=0, atol=1e-14), name


def test_settings_land(loaded):
    for name, val in distinct_document()["simulation"].items():
        assert getattr(loaded.settings, name) == val, name


def test_toml_file_reads_the_same(tmp_path, loaded):
    """The TOML reader (config.load) gives the same vectors as the document it was written from."""
    path = tmp_path / "distinct.toml"
    path.write_text(tomlkit.dumps(distinct_document()))
    again = config.load(path)
    for v in ("p", "k", "x0"):
        assert np.array_equal(getattr(again, v), getattr(loaded, v)), v


# -- sweep keys: sweep.set_key on every number of the document ----------------------------------

SWEEP_KEYS = [key for key, _ in numeric_keys(distinct_document())
              if not (key.startswith("quadrotor") and key.endswith("attachment[2]"))]  # z = 0 is a rule


def _perturbed(key: str, val: float) -> float:
    path = values.key_path(key)
    if path[0] == "initial" and (path[1].startswith("R_") or path[1].startswith("w_")):
        return val + 1e-8  # stays within ROT_TOL / ORTHO_TOL, then projected back
    if path[0] == "initial" and path[1].startswith("q_"):
        return val + 1e-7  # within UNIT_TOL (and w_i stays within ORTHO_TOL), then normalized
    return val * 1.001 + 1e-4


@pytest.mark.parametrize("key", SWEEP_KEYS)
def test_sweep_key_lands_in_exactly_its_entries(loaded, key):
    base = distinct_document()
    val = dict(numeric_keys(base))[key]
    doc = copy.deepcopy(base)
    new = _perturbed(key, val)
    sweep.set_key(doc, key, new)
    after = config.from_document(doc)
    which, idx = entries(key)
    changed = {v: set(np.nonzero(getattr(after, v) != getattr(loaded, v))[0].tolist()) for v in ("p", "k", "x0")}
    name = values.key_path(key)[1] if key.startswith("initial.") else None
    if name is not None and name[:2] in ("R_", "q_", "w_"):
        # a constrained field: the entry moves, and only its own block (q_i and w_i together) follows
        allowed = x_block(name) | (x_block("w_" + name[2:]) if name.startswith("q_") else set())
        assert idx[0] in changed["x0"] and changed["x0"] <= allowed, changed
        assert not changed["p"] and not changed["k"]
        return
    if which == "settings":
        assert not any(changed.values()), changed
        assert getattr(after.settings, values.key_path(key)[1]) == new
        return
    want = {"p": set(), "k": set(), "x0": set()}
    want[which] = set(idx)
    assert changed == want, (key, changed, want)
    for j in idx:  # both J[r][c] and J[c][r] for an off-diagonal inertia key
        assert getattr(after, which)[j] == new


def test_off_diagonal_inertia_key_sets_its_mirror():
    doc = distinct_document()
    sweep.set_key(doc, "quadrotor[1].inertia[0][2]", 0.00123)
    J = doc["quadrotor"][1]["inertia"]
    assert J[0][2] == J[2][0] == 0.00123
    p = config.from_document(doc).p
    assert p[12 + 14 + 1 + 2] == p[12 + 14 + 1 + 6] == 0.00123  # J_1[0][2], J_1[2][0]
