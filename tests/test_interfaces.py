"""Contract and property: other tools use the generated model (C, plain CasADi, docs); Jacobians and linearization."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import samples

from cablesus import config, interface_doc, linearize, loader
from cablesus.layout import X

ROOT = Path(__file__).resolve().parent.parent
GENERATED = ROOT / "generated"


def _gains(seed: int) -> np.ndarray:
    from helpers import gains

    return gains(np.random.default_rng(seed))


def test_generated_c_compiles_cleanly(tmp_path):
    for unit, info in loader.units().items():
        proc = subprocess.run(["gcc", "-c", "-std=c99", "-Wall", "-O0", str(GENERATED / info["source"]),
                               "-o", str(tmp_path / f"{unit}.o")], capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        assert "warning" not in proc.stderr, proc.stderr
    # the units link together: every exported name is defined once
    proc = subprocess.run(["gcc", "-shared", *[str(tmp_path / f"{u}.o") for u in loader.units()], "-o",
                           str(tmp_path / "all.so")], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    header = "".join((GENERATED / info["header"]).read_text() for info in loader.units().values())
    for name, fn in loader.manifest()["functions"].items():
        if fn["in_c"]:
            for suffix in ("", "_work", "_n_in", "_n_out", "_sparsity_in", "_checkout", "_release"):
                assert f" {name}{suffix}(" in header, f"{name}{suffix}"


def test_c_example_matches_python(tmp_path):
    lib = loader.unit_library("closed_loop")
    assert lib is not None
    work = tmp_path / "c"
    shutil.copytree(ROOT / "examples" / "c", work)
    subprocess.run(["make", "-s", f"GEN={GENERATED / 'c'}", f"LIB={lib}"], cwd=work, check=True,
                   capture_output=True)
    x, _, p = samples.problem(3)
    k = _gains(3)
    (work / "state.txt").write_text(" ".join(repr(float(v)) for v in np.concatenate([x, p, k])))
    run = subprocess.run([str(work / "closed_loop_demo"), "state.txt"], cwd=work, capture_output=True, text=True,
                         check=True)
    got = np.array([float(v) for v in run.stdout.split()])
    want = np.asarray(loader.load("closed_loop", "casadi")(x, p, k)).ravel()
    assert got.shape == (76,)
    assert np.max(np.abs(got - want)) <= 1e-12 * max(1.0, np.abs(want).max())
    bad = subprocess.run([str(work / "closed_loop_demo"), "missing.txt"], cwd=work, capture_output=True, text=True)
    assert bad.returncode == 2 and "cannot open" in bad.stderr


# shared/interface.md: names and shapes (k: its 12 gains plus the appended k_int), independent of the manifest
CONTRACT = {
    "full_dynamics": ([76, 12, 65], [(76, 1)]),
    "ball_plate_blocks": ([22, 65], [(2, 2), (2, 6), (6, 6), (2, 1), (6, 1)]),
    "energy": ([76, 65], [(1, 1), (1, 1)]),
    "controller": ([76, 65, 13], [(12, 1), (9, 1), (9, 1)]),
    "closed_loop": ([76, 65, 13], [(76, 1)]),
    "cable_tension": ([76, 12, 65], [(3, 1)]),
    "full_dynamics_jac": ([76, 12, 65], [(76, 76), (76, 12)]),
    "closed_loop_jac": ([76, 65, 13], [(76, 76)]),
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
    k = _gains(7)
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


# -- Jacobians -------------------------------------------------------------------------

def _fd_jacobian(f, base: np.ndarray, h: float) -> np.ndarray:
    cols = []
    for j in range(len(base)):
        e = np.zeros(len(base))
        e[j] = h
        cols.append((np.asarray(f(base + e)).ravel() - np.asarray(f(base - e)).ravel()) / (2 * h))
    return np.column_stack(cols)


@pytest.mark.parametrize("seed", range(3))
def test_full_dynamics_jacobian(seed):
    x, u, p = samples.problem(seed)
    fd = loader.load("full_dynamics")
    A, B = (np.asarray(m) for m in loader.load("full_dynamics_jac")(x, u, p))
    A_fd = _fd_jacobian(lambda z: fd(z, u, p), x, 1e-6)
    B_fd = _fd_jacobian(lambda z: fd(x, z, p), u, 1e-6)
    assert np.abs(A - A_fd).max() <= 1e-6 * max(1, np.abs(A).max())
    assert np.abs(B - B_fd).max() <= 1e-6 * max(1, np.abs(B).max())


@pytest.mark.parametrize("seed", range(2))
def test_closed_loop_jacobian(seed):
    x, _, p = samples.problem(seed)
    k = _gains(seed)
    cl = loader.load("closed_loop")
    A = np.asarray(loader.load("closed_loop_jac")(x, p, k))
    A_fd = _fd_jacobian(lambda z: cl(z, p, k), x, 1e-6)
    assert np.abs(A - A_fd).max() <= 1e-5 * max(1, np.abs(A).max())


def test_linearization_at_hover_shows_the_marginal_xy_modes():
    lin = linearize.linearize(config.load(None))
    assert lin.residual < 1e-12  # an equilibrium
    assert lin.A.shape == (76, 76) and lin.B.shape == (76, 12) and lin.T.shape == (76, 46)
    P_t = lin.T @ lin.T.T
    assert np.abs((np.eye(76) - P_t) @ lin.A_cl @ lin.T).max() < 1e-9  # the flow keeps the manifold
    scale = np.abs(lin.eig).max()
    marginal = np.abs(lin.eig) <= 1e-9 * scale
    assert marginal.sum() == 4
    assert (lin.eig[~marginal].real < -0.1).all()
    # the marginal subspace is the plate's horizontal position and velocity
    At = lin.T.T @ lin.A_cl @ lin.T
    null = np.linalg.svd(At @ At)[2][-4:]  # generalized null space (Jordan pairs)
    xy = np.zeros((4, 46))
    for j, idx in enumerate([0, 1, 3, 4]):  # o_p x, y and v_p x, y in the tangent coordinates
        xy[j, idx] = 1
    assert np.linalg.matrix_rank(np.vstack([null, xy]), tol=1e-6) == 4


def test_linearize_command(tmp_path, capsys):
    from cablesus import cli

    out = tmp_path / "lin.npz"
    assert cli.main(["linearize", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "4 marginal eigenvalues" in text and "all others have Re < 0" in text
    data = np.load(out)
    assert data["A_cl"].shape == (76, 76) and data["B"].shape == (76, 12)
    assert cli.main(["linearize", "--out", str(tmp_path / "lin.txt")]) == 2


def test_interface_doc_is_current():
    assert (ROOT / "docs" / "interface.md").read_text() == interface_doc.render(), \
        "docs/interface.md is stale: run `python -m cablesus.interface_doc > docs/interface.md`"
    text = interface_doc.render()
    for f in X:
        assert f"`{f.name}`" in text
