"""Regression and contract: generated/ is fresh, complete and matches the public contract."""

from __future__ import annotations

import difflib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import GENERATED, ROOT

from cablesus.layout import X_BP, K, P, U, X, rotor_state, slack_state
from cablesus.model import loader

ROTOR_SIGNALS = ["xdot", "min_mu", "u", "rotor_command", "rotor_thrust", "u_applied", "shortfall", "thrust",
                 "tension", "mu_norm", "cable_tension", "min_tension", "cond_AAt", "e_R", "e_W"]
ROTOR_SHAPES = [(88, 1), (1, 1), (12, 1), (12, 1), (12, 1), (12, 1), (3, 1), (9, 1), (9, 1), (3, 1), (3, 1), (1, 1),
                (1, 1), (9, 1), (9, 1)]
THRUST_SIGNALS = ["xdot", "min_mu", "u", "thrust", "cable_tension", "min_tension", "e_R", "e_W", "c_rate"]
CONTRACT = {  # docs/interface.md, the functions table
    "full_dynamics": (["x", "u", "p"], [76, 12, 80], ["xdot"], [(76, 1)]),
    "ball_plate_blocks": (["x_bp", "p"], [22, 80], ["M11", "M12", "M22", "N1", "N2"],
                          [(2, 2), (2, 6), (6, 6), (2, 1), (6, 1)]),
    "plate_frame_blocks": (["x_bp", "p"], [22, 80], ["M11", "M12", "M22", "N1", "N2"],
                           [(2, 2), (2, 6), (6, 6), (2, 1), (6, 1)]),
    "energy": (["x", "p"], [76, 80], ["T", "U"], [(1, 1), (1, 1)]),
    "cable_tension": (["x", "u", "p"], [76, 12, 80], ["tension"], [(3, 1)]),
    # the rotors (docs/derivation.md, the rotor stage): x = [x (76) or x_slack (82); rotor_thrust (12); c (75)]
    "rotor_allocation": (["u", "p"], [12, 80], ["command", "demand", "shortfall"], [(12, 1), (12, 1), (3, 1)]),
    "closed_loop_rotors_signals": (["x", "p", "k"], [88, 80, 14], ROTOR_SIGNALS, ROTOR_SHAPES),
    "closed_loop_rotors": (["x", "p", "k"], [88, 80, 14], ["xdot", "min_mu"], [(88, 1), (1, 1)]),
    "closed_loop_slack_rotors": (["x", "p", "k", "taut"], [94, 80, 14, 3], ["xdot", "tension", "guard", "min_mu"],
                                 [(94, 1), (3, 1), (3, 1), (1, 1)]),
    "closed_loop_mpc_rotors_signals": (["x", "p", "k", "c", "target", "omega"], [88, 80, 14, 75, 15, 1],
                                       [*ROTOR_SIGNALS, "c_rate"], [*ROTOR_SHAPES, (75, 1)]),
    "closed_loop_mpc_rotors": (["x", "p", "k", "target", "omega"], [163, 80, 14, 15, 1], ["xdot", "min_mu"],
                               [(163, 1), (1, 1)]),
    "closed_loop_slack_mpc_rotors": (["x", "p", "k", "taut", "target", "omega"], [169, 80, 14, 3, 15, 1],
                                     ["xdot", "tension", "guard", "min_mu"], [(169, 1), (3, 1), (3, 1), (1, 1)]),
    # the thrust model's loops (docs/vehicles.md): c = F (9), its rate F_rate (9); x = [x or x_slack; (rotors;) F]
    "closed_loop_thrust_signals": (["x", "p", "k", "c", "F_rate"], [76, 80, 14, 9, 9], THRUST_SIGNALS,
                                   [(76, 1), (1, 1), (12, 1), (9, 1), (3, 1), (1, 1), (9, 1), (9, 1), (9, 1)]),
    "closed_loop_thrust": (["x", "p", "k", "F_rate"], [85, 80, 14, 9], ["xdot", "min_mu"], [(85, 1), (1, 1)]),
    "closed_loop_slack_thrust": (["x", "p", "k", "taut", "F_rate"], [91, 80, 14, 3, 9],
                                 ["xdot", "tension", "guard", "min_mu"], [(91, 1), (3, 1), (3, 1), (1, 1)]),
    "closed_loop_thrust_rotors_signals": (["x", "p", "k", "c", "F_rate"], [88, 80, 14, 9, 9],
                                          ["xdot", "min_mu", "u", "rotor_command", "rotor_thrust", "u_applied",
                                           "shortfall", "thrust", "cable_tension", "min_tension", "e_R", "e_W",
                                           "c_rate"],
                                          [(88, 1), (1, 1), (12, 1), (12, 1), (12, 1), (12, 1), (3, 1), (9, 1),
                                           (3, 1), (1, 1), (9, 1), (9, 1), (9, 1)]),
    "closed_loop_thrust_rotors": (["x", "p", "k", "F_rate"], [97, 80, 14, 9], ["xdot", "min_mu"],
                                  [(97, 1), (1, 1)]),
    "closed_loop_slack_thrust_rotors": (["x", "p", "k", "taut", "F_rate"], [103, 80, 14, 3, 9],
                                        ["xdot", "tension", "guard", "min_mu"], [(103, 1), (3, 1), (3, 1), (1, 1)]),
}


def _files(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file() and "__pycache__" not in p.parts}


def test_generated_is_fresh(tmp_path):
    """Regenerate into a temporary folder (with a different hash seed) and diff."""
    from derive import toolchain  # other CasADi/SymPy give other bytes: say so, not "stale" (docs/toolchain.md)

    problem = toolchain.freshness_problem(json.loads((GENERATED / "manifest.json").read_text())["tools"])
    assert problem is None, problem
    out = tmp_path / "generated"
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    subprocess.run([sys.executable, "-m", "derive.generate", "--out", str(out)], cwd=ROOT, env=env,
                   check=True, capture_output=True)
    new, old = _files(out), _files(GENERATED)
    problems = []
    for name in sorted(set(new) | set(old)):
        if name not in old:
            problems.append(f"{name}: missing from generated/")
        elif name not in new:
            problems.append(f"{name}: in generated/ but no longer produced")
        elif new[name] != old[name]:
            if name.endswith((".json", ".c", ".h", ".py")):
                diff = difflib.unified_diff(old[name].decode().splitlines(), new[name].decode().splitlines(),
                                            f"generated/{name}", f"regenerated/{name}", lineterm="", n=1)
                problems.append("\n".join(list(diff)[:40]))
            else:
                problems.append(f"{name}: bytes differ")
    assert not problems, "generated/ is stale; run `make regenerate`:\n" + "\n".join(problems)


def test_manifest_matches_contract():
    man = json.loads((GENERATED / "manifest.json").read_text())
    assert set(CONTRACT) <= set(man["functions"])
    for name, (ins, sizes, outs, shapes) in CONTRACT.items():
        fn = man["functions"][name]
        assert [i["name"] for i in fn["inputs"]] == ins
        assert [i["shape"] for i in fn["inputs"]] == [[n, 1] for n in sizes]
        assert [o["name"] for o in fn["outputs"]] == outs
        assert [tuple(o["shape"]) for o in fn["outputs"]] == shapes
        assert fn["n_instructions"] > 0
        f = loader.load(name, "casadi")
        assert [f.name_in(j) for j in range(f.n_in())] == ins
        assert [f.name_out(j) for j in range(f.n_out())] == outs
    assert man["tools"]["casadi"] and man["tools"]["sympy"]
    for name, start in (("closed_loop_rotors", 76), ("closed_loop_slack_rotors", 82), ("closed_loop_mpc_rotors", 76),
                        ("closed_loop_slack_mpc_rotors", 82)):  # the manifest documents the rotor state
        assert ["rotor_thrust", start, 12] in man["functions"][name]["inputs"][0]["layout"]


def test_c_files_carry_the_banner():
    units = json.loads((GENERATED / "manifest.json").read_text())["c_units"]
    assert set(units) == {"plant", "closed_loop", "mismatch", "slack", "mpc", "thrust"}
    for info in units.values():
        for key in ("source", "header"):
            head = (GENERATED / info[key]).read_text()[:4000]
            assert "GENERATED FILE, DO NOT EDIT" in head
            assert "instructions" in head
            for name in info["functions"]:
                assert f" *   {name}(" in head
    umbrella = (GENERATED / "c" / "cablesus_generated.h").read_text()
    assert all(f'#include "{Path(info["header"]).name}"' in umbrella for info in units.values())


def test_layout_matches_contract():
    """Offsets of docs/interface.md, written out independently of the layout module."""
    assert (X.size, U.size, P.size, K.size, X_BP.size) == (76, 12, 80, 14, 22)
    expect_x = {"o_p": 0, "v_p": 3, "R_p": 6, "W_p": 15, "r_b": 18, "v_b": 20}
    for i in range(3):
        expect_x.update({f"q_{i}": 22 + 18 * i, f"w_{i}": 25 + 18 * i, f"R_{i}": 28 + 18 * i,
                         f"W_{i}": 37 + 18 * i})
    assert {n: X.slice(n).start for n in X.names} == expect_x
    assert [U.slice(f"f_{i}").start for i in range(3)] == [0, 4, 8]
    expect_p = {"m_p": 0, "m_b": 1, "J_p": 2, "g": 11}
    for i in range(3):
        expect_p.update({f"m_{i}": 12 + 14 * i, f"J_{i}": 13 + 14 * i, f"l_{i}": 22 + 14 * i,
                         f"x_{i}": 23 + 14 * i, f"drag_{i}": 59 + 2 * i})
    expect_p.update({"wind": 54, "drag_p": 57})
    for i in range(3):  # the rotors after every earlier entry, five per quadrotor
        expect_p.update({f"{name}_{i}": 65 + 5 * i + j for j, name in enumerate(
            ("rotor_arm", "thrust_min", "thrust_max", "yaw_coefficient", "time_constant"))})
    assert {n: P.slice(n).start for n in P.names} == expect_p
    rotors = rotor_state(X, 3)
    assert (rotors.names[:-1], rotors.slice("rotor_thrust")) == (X.names, slice(76, 88))
    assert rotor_state(slack_state(3), 3).slice("rotor_thrust") == slice(82, 94)
    assert rotor_state(X, 3) is rotors  # cached, as slack_state
    assert K.names == ("k1", "k2", "k3", "k4", "k5", "k6", "k7", "k8", "kR", "kW", "eps", "z_d", "k_int", "k_lead")


def test_layout_pack_unpack_roundtrip():
    rng = np.random.default_rng(0)
    x = rng.normal(size=X.size)
    parts = X.unpack(x)
    assert parts["R_p"].shape == (3, 3)
    assert np.array_equal(parts["R_p"], x[6:15].reshape(3, 3))  # row by row
    assert np.array_equal(X.pack(parts), x)
    with pytest.raises(KeyError):
        X.pack({k: v for k, v in parts.items() if k != "o_p"})
    batch = rng.normal(size=(4, X.size))
    assert X.unpack(batch)["R_0"].shape == (4, 3, 3)
