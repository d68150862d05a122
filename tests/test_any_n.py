"""Any number of quadrotors: the families for N = 4 and 6, derived on first use, and the runtime on them.

Kinds of check: *independent reference* (the derived plant and allocation for
N = 4 and 6 against tests/reference.py, which never reads derive/), *property*
(internal tension leaves the plate's wrench alone; linearization), and
*contract* (scenarios with N tables, one-line errors, the generate command).
The families for N = 4 and 6 are derived on first use (about 10 and 20 s).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import reference as ref
import samples
from helpers import EXAMPLES

from cablesus import cli
from cablesus.layout import layouts
from cablesus.model import artifacts, loader
from cablesus.model.family import family_dir
from cablesus.output import readouts
from cablesus.run import linearize, simulate
from cablesus.scenario import config, values


def _gains(rng, k_int=0.0):
    from helpers import gains

    k = gains(rng)
    k[layouts(3).k.slice("k_int")] = k_int
    return k


@pytest.fixture(scope="module", params=[4, 6])
def n(request):
    family_dir(request.param)  # derive once, outside the timed parts
    return request.param


def test_layout_sizes_come_from_n():
    for n in (3, 4, 6, 9):
        lay = layouts(n)
        assert (lay.x.size, lay.u.size, lay.p.size) == (22 + 18 * n, 4 * n, 17 + 21 * n)
        assert lay.x.tangent_size == lay.x.size - 6 * (n + 1)
    with pytest.raises(ValueError, match=">= 3"):
        layouts(2)


def test_plant_matches_the_reference(n):
    fam = family_dir(n)
    fd, ct = loader.load("full_dynamics", family=fam), loader.load("cable_tension", family=fam)
    en = loader.load("energy", family=fam)
    for seed in range(8):
        x, u, p = samples.problem(seed, planar=seed % 2 == 0, n=n)  # half with attachments off the plane
        want = ref.full_dynamics(x, u, p)
        got = np.asarray(fd(x, u, p)).ravel()
        assert np.abs(got - want).max() <= 1e-10 * max(1.0, np.abs(want).max())
        assert np.allclose(np.asarray(ct(x, u, p)).ravel(), ref.cable_tension(x, u, p), rtol=1e-10, atol=1e-10)
        T, U = (float(v) for v in en(x, p))
        assert np.allclose([T, U], ref.energy(x, p), rtol=1e-11, atol=1e-11)


def test_energy_balances(n):
    """Property: d/dt (T + U) along full_dynamics equals the power of thrusts and moments."""
    import casadi as ca

    fam = family_dir(n)
    lay = layouts(n)
    x, u, p = samples.problem(3, planar=False, n=n)
    xs = ca.SX.sym("x", lay.x.size)
    T, U = loader.load("energy", "casadi", family=fam)(xs, p)
    grad = ca.Function("g", [xs], [ca.gradient(T + U, xs)])
    xdot = np.asarray(loader.load("full_dynamics", family=fam)(x, u, p)).ravel()
    dE = float(np.asarray(grad(x)).ravel() @ xdot)
    st = ref.unpack_x(x)
    f, M = ref.unpack_u(u)
    pr = ref.unpack_p(p)
    # moments on the body rates, thrusts f_i R_i e3 on each quadrotor's velocity (reference kinematics)
    power = sum(float(M[i] @ q.W) for i, q in enumerate(st.quads))
    vq = [st.v_p + st.R_p @ np.cross(st.W_p, pr.xa[i]) + pr.l[i] * np.cross(q.w, q.q) for i, q in enumerate(st.quads)]
    power += sum(float(ref.thrust_vectors(x, u)[i] @ vq[i]) for i in range(n))
    assert abs(dE - power) <= 1e-9 * max(1.0, abs(power))


@pytest.mark.parametrize("k_int", [0.0, 1.5])
def test_tensions_match_the_reference_allocation(n, k_int):
    """mu of the generated controller against the reference's pseudo-inverse (+ SVD null space)."""
    fam = family_dir(n)
    ctrl = loader.load("controller", family=fam)
    rng = np.random.default_rng(n)
    for seed in range(6):
        x, _, p = samples.problem(seed, planar=seed % 2 == 1, n=n)
        k = _gains(rng, k_int)
        mu = np.asarray(ctrl(x, p, k)[2]).reshape(n, 3)
        want = ref.controller(x, p, k)["mu"]
        assert np.abs(mu - want).max() <= 1e-9 * max(1.0, np.abs(want).max())


def test_internal_tension_leaves_the_wrench_unchanged(n):
    fam = family_dir(n)
    ctrl = loader.load("controller", family=fam)
    rng = np.random.default_rng(1)
    x, _, p = samples.problem(2, planar=False, n=n)
    k0, k1 = _gains(rng, 0.0), None
    k1 = k0.copy()
    k1[layouts(n).k.slice("k_int")] = 2.0
    mu0, mu1 = (np.asarray(ctrl(x, p, k)[2]).reshape(n, 3) for k in (k0, k1))
    R = ref.unpack_x(x).R_p
    xa = ref.unpack_p(p).xa
    d = mu1 - mu0
    assert np.abs(d).max() > 0.1  # it does pull
    assert np.abs(d.sum(axis=0)).max() <= 1e-12 * np.abs(mu1).max()
    torque = sum(np.cross(xa[i], R.T @ d[i]) for i in range(n))
    assert np.abs(torque).max() <= 1e-12 * np.abs(mu1).max()


def test_linearize_at_n(n):
    sc = config.load(EXAMPLES / ("four.toml" if n == 4 else "six.toml"))
    lin = linearize.linearize(sc)
    assert lin.residual < 1e-10
    marginal = np.abs(lin.eig.real) < 1e-6
    assert marginal.sum() == 4  # the plate's horizontal position and velocity
    assert lin.eig.real[~marginal].max() < -0.1


@pytest.mark.parametrize("name", ["four.toml", "six.toml", "clearance.toml"])
def test_example_scenarios_reach_the_equilibrium(name):
    sc = config.load(EXAMPLES / name)
    traj = simulate.run(sc)
    assert traj.complete, traj.stop_reason
    xs = sc.layouts.x.unpack(traj.x[-1])
    ang = np.degrees(np.arccos(np.clip((np.trace(xs["R_p"]) - 1) / 2, -1, 1)))
    assert ang < 1e-3 and np.linalg.norm(xs["r_b"]) < 1e-5 and abs(xs["o_p"][2]) < 1e-5
    assert readouts.constraint_drift(traj.x) < 1e-12


def test_internal_tension_keeps_the_team_apart():
    """The clearance study of docs/any_n.md: k_int = 0 brings two vehicles within 0.3 m, k_int = 2 N not 1 m."""
    doc = values.read_toml(EXAMPLES / "clearance.toml")
    spread = config.from_document(doc)
    doc["gains"]["k_int"] = 0.0  # the cables then start along the paper's (near-vertical) commands
    paper = config.from_document(doc)
    runs = [simulate.run(sc) for sc in (paper, spread)]
    assert all(r.complete for r in runs)
    d_paper, d_spread = (readouts.min_quad_distance(r.x, sc.p)[0] for r, sc in zip(runs, (paper, spread)))
    assert d_paper.min() < 0.3 and d_spread.min() >= 1.0
    assert any(e.kind == "clearance" for e in runs[0].events) and not any(e.kind == "clearance"
                                                                         for e in runs[1].events)


HEADER = "[[quadrotor]]\nattachment = [{x}, {y}, 0.0]\n"


@pytest.mark.parametrize("text, key, reason", [
    (HEADER.format(x=0.1, y=0) * 2, "quadrotor", "at least 3"),
    ("".join(HEADER.format(x=0.1 * i, y=0.0) for i in range(4)), "quadrotor[*].attachment", "collinear"),
    ("".join(HEADER.format(x=0.1, y=0.1) for _ in range(4)), "quadrotor[*].attachment", "coincident"),
    ("[initial]\nq_3 = [0.0, 0.0, 1.0]\n", "initial.q_3", "unknown key"),
    ("[gains]\nk_int = -1.0\n", "gains.k_int", ">= 0"),
])
def test_bad_team_gets_one_line(tmp_path, capsys, text, key, reason):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    code = cli.main(["simulate", str(path), "--out", str(tmp_path / "r.npz"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err and key in err and reason in err, err
    assert not (tmp_path / "r.npz").exists()


def test_missing_family_without_sympy_is_one_line(tmp_path):
    """A fresh cache and SymPy blocked: N = 5 cannot be derived, and says what to install."""
    path = tmp_path / "five.toml"
    path.write_text("".join(f"[[quadrotor]]\nattachment = [{0.15 * np.cos(a)}, {0.15 * np.sin(a)}, 0.0]\n"
                            for a in np.linspace(0, 2 * np.pi, 5, endpoint=False)))
    code = ("import sys; sys.modules['sympy'] = None; from cablesus import cli; "
            f"raise SystemExit(cli.main(['simulate', {str(path)!r}, '--quiet']))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "CABLESUS_CACHE_DIR": str(tmp_path / "cache")})
    err = proc.stderr.strip()
    assert proc.returncode == 2 and "\n" not in err and "pip install 'cablesus[derive]'" in err, err
    assert "cablesus generate --quadrotors 5" in err


def test_generate_command_writes_the_family_and_refuses_two(tmp_path, capsys):
    assert cli.main(["generate", "--quadrotors", "2", "--out", str(tmp_path / "x")]) == 2
    assert "at least 3" in capsys.readouterr().err
    out = tmp_path / "n4"
    assert cli.main(["generate", "--quadrotors", "4", "--out", str(out)]) == 0
    fam = family_dir(4)
    for rel in ("manifest.json", "closed_loop_signals.casadi", "c/cablesus_closed_loop.c", "c/cablesus_generated.h"):
        assert (out / rel).read_bytes() == (fam / rel).read_bytes(), rel  # first use derives the same bytes


def _family_folder(path: Path) -> Path:
    path.mkdir()
    from derive.generate import GENERATED_BY

    (path / "manifest.json").write_text(json.dumps({"generated_by": GENERATED_BY}))
    return path


def _file(path: Path) -> Path:
    path.write_text("x")
    return path


def _stranger(path: Path) -> Path:
    (path / "notes").mkdir(parents=True)
    return path


GENERATED_DIR = object()  # stands for the package's generated/
TARGETS = {  # name: (n, make the target, regenerating, the refusal's start or None)
    "two quadrotors": (2, None, False, "--quadrotors: the model needs at least 3 quadrotors, got 2"),
    "a file": (4, _file, False, "--out: "),
    "a folder of other things": (4, _stranger, False, "--out: "),
    "generated/ from the CLI": (3, GENERATED_DIR, False, "--out: "),
    "N = 4 into generated/": (4, GENERATED_DIR, True, "--quadrotors: generated/ holds the paper's N = 3"),
    "generated/ by make regenerate": (3, GENERATED_DIR, True, None),
    "a new folder": (4, None, False, None),
    "an empty folder": (4, lambda path: path.mkdir() or path, False, None),
    "an earlier family": (5, _family_folder, False, None),
}


@pytest.mark.parametrize("name", TARGETS)
def test_generate_target_rules(name, tmp_path):
    """derive.generate.target_problem, which both `cablesus generate` and `python -m derive.generate` apply."""
    from derive.generate import target_problem

    n, make, regenerating, refusal = TARGETS[name]
    out = artifacts.generated_dir() if make is GENERATED_DIR else tmp_path / "target"
    if callable(make):
        make(out)
    problem = target_problem(out, n, artifacts.generated_dir(), regenerating)
    if refusal is None:
        assert problem is None
    else:
        assert problem is not None and problem.startswith(refusal) and "\n" not in problem, problem


def test_outputs_plots_animation_and_sweep_take_any_n(tmp_path):
    """Every consumer of a trajectory reads N from it: npz, CSV, plots, GIF and a sweep at N = 4."""
    from cablesus import sweep

    out = tmp_path / "r.npz"
    code = cli.main(["simulate", str(EXAMPLES / "four.toml"), "--t-final", "0.3", "--out", str(out), "--csv",
                     str(tmp_path / "r.csv"), "--plots", str(tmp_path / "plots"), "--animate",
                     str(tmp_path / "r.gif"), "--quiet"])
    assert code == 0
    data = np.load(out)
    assert data["x"].shape[1] == layouts(4).x.size and data["cable_tension"].shape[1] == 4
    assert data["min_quad_distance"].shape == data["t"].shape
    header = (tmp_path / "r.csv").read_text().splitlines()[0].split(",")
    assert "tension_3" in header and "R_3[2][2]" in header
    assert len(list((tmp_path / "plots").glob("*.png"))) == 8 and (tmp_path / "r.gif").stat().st_size > 0
    spec_file = tmp_path / "sweep.toml"
    spec_file.write_text(f'scenario = "{EXAMPLES / "four.toml"}"\n[sweep]\nmethod = "grid"\nt_final = 0.2\n'
                         '[[sweep.vary]]\nkey = "quadrotor[3].mass"\nvalues = [0.85, 0.95]\n')
    info = sweep.run_sweep(sweep.load_spec(spec_file), tmp_path / "sweep", progress=False, threads=2)
    assert info["runs"] == 2


def test_generate_refuses_to_replace_a_folder_that_is_not_a_family(tmp_path, capsys):
    victim = tmp_path / "victim"
    (victim / "important").mkdir(parents=True)
    (victim / "important" / "thesis.txt").write_text("keep me")
    assert cli.main(["generate", "--quadrotors", "4", "--out", str(victim)]) == 2
    assert "non-empty folder" in capsys.readouterr().err
    assert (victim / "important" / "thesis.txt").read_text() == "keep me"
    assert cli.main(["generate", "--out", str(artifacts.generated_dir())]) == 2
