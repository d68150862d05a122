"""Contract: tools other than our runtime use the generated model: the C units and the C example, plain CasADi
without cablesus, and docs/interface.md, which is generated from the layout and must be current."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import samples
from helpers import GENERATED, ROOT, gains

from cablesus import interface_doc
from cablesus.layout import X
from cablesus.model import artifacts, build, loader


def test_generated_c_compiles_cleanly(tmp_path):
    for unit, info in artifacts.units().items():
        proc = subprocess.run(["gcc", "-c", "-std=c99", "-Wall", "-O0", str(GENERATED / info["source"]),
                               "-o", str(tmp_path / f"{unit}.o")], capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        assert "warning" not in proc.stderr, proc.stderr
    # the units link together: every exported name is defined once
    proc = subprocess.run(["gcc", "-shared", *[str(tmp_path / f"{u}.o") for u in artifacts.units()], "-o",
                           str(tmp_path / "all.so")], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    header = "".join((GENERATED / info["header"]).read_text() for info in artifacts.units().values())
    for name, fn in artifacts.manifest()["functions"].items():
        if fn["in_c"]:
            for suffix in ("", "_work", "_n_in", "_n_out", "_sparsity_in", "_checkout", "_release"):
                assert f" {name}{suffix}(" in header, f"{name}{suffix}"


def test_c_example_matches_python(tmp_path):
    lib = build.unit_library("closed_loop")
    assert lib is not None
    work = tmp_path / "c"
    shutil.copytree(ROOT / "examples" / "c", work)
    subprocess.run(["make", "-s", f"GEN={GENERATED / 'c'}", f"LIB={lib}"], cwd=work, check=True,
                   capture_output=True)
    x, _, p = samples.problem(3)
    k = gains(np.random.default_rng(3))
    (work / "state.txt").write_text(" ".join(repr(float(v)) for v in np.concatenate([x, p, k])))
    run = subprocess.run([str(work / "closed_loop_demo"), "state.txt"], cwd=work, capture_output=True, text=True,
                         check=True)
    got = np.array([float(v) for v in run.stdout.split()])
    want = np.asarray(loader.load("closed_loop", "casadi")(x, p, k)).ravel()
    assert got.shape == (76,)
    assert np.max(np.abs(got - want)) <= 1e-12 * max(1.0, np.abs(want).max())
    bad = subprocess.run([str(work / "closed_loop_demo"), "missing.txt"], cwd=work, capture_output=True, text=True)
    assert bad.returncode == 2 and "cannot open" in bad.stderr


# docs/interface.md: names and shapes (k: its 12 gains plus the appended k_int and k_lead), independent of the manifest
CONTRACT = {
    "full_dynamics": ([76, 12, 80], [(76, 1)]),
    "ball_plate_blocks": ([22, 80], [(2, 2), (2, 6), (6, 6), (2, 1), (6, 1)]),
    "energy": ([76, 80], [(1, 1), (1, 1)]),
    "controller": ([76, 80, 14], [(12, 1), (9, 1), (9, 1)]),
    "closed_loop": ([76, 80, 14], [(76, 1)]),
    "cable_tension": ([76, 12, 80], [(3, 1)]),
    "full_dynamics_jac": ([76, 12, 80], [(76, 76), (76, 12)]),
    "closed_loop_jac": ([76, 80, 14], [(76, 76)]),
}

_PLAIN = r"""
import json, sys
import casadi as ca
import numpy as np
contract, gen, inputs = json.loads(sys.argv[1]), sys.argv[2], np.load(sys.argv[3])
assert "cablesus" not in sys.modules
out = {}
for name, (sizes, shapes) in contract.items():
    f = ca.Function.load(f"{gen}/{name}.casadi")
    assert [f.size1_in(j) for j in range(f.n_in())] == sizes, name
    assert [(f.size1_out(j), f.size2_out(j)) for j in range(f.n_out())] == [tuple(s) for s in shapes], name
    args = [inputs[f.name_in(j)][:sizes[j]] for j in range(f.n_in())]
    out[name] = [np.asarray(v).tolist() for v in f(*args)] if f.n_out() > 1 else [np.asarray(f(*args)).tolist()]
print(json.dumps(out))
assert "cablesus" not in sys.modules
"""


def test_plain_casadi_without_cablesus(tmp_path):
    x, u, p = samples.problem(7)
    k = gains(np.random.default_rng(7))
    np.savez(tmp_path / "in.npz", x=x, u=u, p=p, k=k, x_bp=x)
    proc = subprocess.run([sys.executable, "-I", "-c", _PLAIN, json.dumps(CONTRACT), str(GENERATED),
                           str(tmp_path / "in.npz")], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout)
    args = {"x": x, "u": u, "p": p, "k": k, "x_bp": x[:22]}
    for name in CONTRACT:
        f = loader.load(name)
        ref_args = [args[f.name_in(j)] for j in range(f.n_in())]
        want = f(*ref_args)
        want = list(want) if isinstance(want, tuple) else [want]
        for g, w in zip(got[name], want):
            assert np.allclose(np.asarray(g), np.asarray(w), rtol=1e-12, atol=1e-12), name


def test_plain_casadi_example_runs():
    proc = subprocess.run([sys.executable, "-I", str(ROOT / "examples" / "plain_casadi.py"), str(GENERATED)],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "hover: max |xdot| =" in proc.stdout
    assert float(proc.stdout.split("hover: max |xdot| =")[1].split()[0]) < 1e-12



def test_interface_doc_is_current():
    assert (ROOT / "docs" / "interface.md").read_text() == interface_doc.render(), \
        "docs/interface.md is stale: run `python -m cablesus.interface_doc > docs/interface.md`"
    text = interface_doc.render()
    for f in X:
        assert f"`{f.name}`" in text
