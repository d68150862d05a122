"""Regression, independent reference and contract: the simulation runtime against SciPy and against the
hand-written NumPy model, geometry, the paper's claims, clean stops and outputs."""

from __future__ import annotations

import os
import subprocess
import sys
from functools import cache
from pathlib import Path

import numpy as np
import pytest
import tomllib
from helpers import ROOT

from cablesus import cli
from cablesus.layout import X
from cablesus.output import readouts
from cablesus.run import simulate
from cablesus.scenario import config

T_CHECK = 10.0  # covers the whole violent transient of the paper's scenario (docs/scenario.md)


@cache
def paper_runs():
    sc = config.load(None, t_final=T_CHECK)
    default = simulate.run(sc)
    ref = config.load(None, t_final=T_CHECK)
    ref.settings.rtol = ref.settings.atol = 1e-11
    reference = simulate.run(ref, "dop853")
    return sc, default, reference


def test_default_integrator_matches_the_adaptive_reference():
    """At t_final the default (compiled lie-dop853) is within 1e-6 of DOP853 at 1e-11."""
    _, default, reference = paper_runs()
    assert default.complete and reference.complete
    assert default.t[-1] == reference.t[-1] == T_CHECK
    err = np.abs(default.x[-1] - reference.x[-1]) / np.maximum(1.0, np.abs(reference.x[-1]))
    assert err.max() <= 1e-6, (err.max(), X.entry_names()[int(err.argmax())])


def test_default_integrator_stays_on_the_manifold():
    _, default, _ = paper_runs()
    assert readouts.constraint_drift(default.x) <= 1e-12


def test_transient_matches_the_independent_model():
    """The violent first 0.5 s against tests/reference.py's plant (written without derive/) driven by the
    generated controller's u, under SciPy DOP853 at 1e-10.  A model error the controller shares still
    converges, so the paper-claims test below cannot see it; this one does (a 1 % error in the ball's
    kinetic energy gives a difference of about 0.7, against 1.2e-8 for the derived model)."""
    import reference as ref
    from scipy.integrate import solve_ivp

    from cablesus.model import loader

    sc = config.load(None, t_final=0.5)
    traj = simulate.run(sc)
    ctrl = loader.load("controller")
    sol = solve_ivp(lambda t, x: ref.full_dynamics(x, np.asarray(ctrl(x, sc.p, sc.k)[0]).ravel(), sc.p),
                    (0, 0.5), sc.x0, method="DOP853", rtol=1e-10, atol=1e-10)
    err = np.abs(traj.x[-1] - sol.y[:, -1]) / np.maximum(1.0, np.abs(sol.y[:, -1]))
    assert traj.complete and err.max() <= 1e-6, (err.max(), X.entry_names()[int(err.argmax())])


def test_paper_claims_hold_on_the_default_horizon():
    sc = config.load(None)  # 20 s
    traj = simulate.run(sc)
    xs = X.unpack(traj.x)
    assert traj.complete
    R = xs["R_p"][-1]
    assert np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))) < 1e-3  # attitude to identity
    assert np.linalg.norm(xs["r_b"][-1]) < 1e-5  # ball to the centre
    assert abs(xs["o_p"][-1, 2] - sc.k[sc.layouts.k.slice("z_d")][0]) < 1e-5  # height to z_d
    # horizontal velocity to a constant: over the last 5 s it moves by < 1e-6 of itself, and the
    # horizontal acceleration has decayed by more than 1e5 from its peak
    late = traj.t > 15
    v = xs["v_p"][:, :2]
    assert np.abs(v[late] - v[-1]).max() < 1e-6 * np.linalg.norm(v[-1])
    acc = np.linalg.norm(np.diff(v, axis=0), axis=1) / np.diff(traj.t)
    assert acc[-10:].max() < 1e-5 * acc.max()
    # the literal initial condition makes some cable push for a moment: reported, not hidden
    assert any(e.kind == "pushing" for e in traj.events)


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(text)
    return path


def test_divergence_stops_cleanly_and_keeps_the_data(tmp_path, capsys):
    # a fixed step far beyond the attitude loop's stability limit
    path = _write(tmp_path, "[simulation]\nintegrator = \"rkmk4-fixed\"\ndt = 0.02\nt_final = 5.0\n")
    out = tmp_path / "run.npz"
    code = cli.main(["simulate", str(path), "--out", str(out), "--quiet"])
    stdout = capsys.readouterr().out
    assert code == 1
    # it stops at the documented rate bound, before any value is absurd
    assert "PARTIAL" in stdout and "diverged at t =" in stdout and "is beyond simulation.max_" in stdout
    data = np.load(out)
    assert not bool(data["complete"]) and "diverged" in str(data["stop_reason"])
    assert len(data["t"]) >= 1 and np.isfinite(data["x"]).all()
    assert np.abs(data["x"][:, 15:18]).max() <= 1e6  # every kept state is within the bounds


def test_without_bounds_the_same_run_goes_non_finite(tmp_path, capsys):
    path = _write(tmp_path, "[simulation]\nintegrator = \"rkmk4-fixed\"\ndt = 0.02\nt_final = 5.0\n"
                            "max_rate = inf\nmax_speed = inf\n")
    code = cli.main(["simulate", str(path), "--out", str(tmp_path / "r.npz"), "--quiet"])
    assert code == 1 and "non-finite state at t =" in capsys.readouterr().out


def test_gif_frames_do_not_depend_on_the_worker_count(tmp_path):
    from cablesus.output.animate import animate

    traj = simulate.run(config.load(None, t_final=0.2))
    sc = config.load(None)
    one = animate(tmp_path / "one.gif", traj.t, traj.x, sc.p, frames=6, workers=1).read_bytes()
    two = animate(tmp_path / "two.gif", traj.t, traj.x, sc.p, frames=6, workers=2).read_bytes()
    assert one == two and one[:6] == b"GIF89a"


def test_singular_command_stops_cleanly(tmp_path, capsys):
    path = _write(tmp_path, "[simulation]\nmin_tension_command = 1000.0\nt_final = 1.0\n")
    out = tmp_path / "run.npz"
    code = cli.main(["simulate", str(path), "--out", str(out), "--quiet"])
    stdout = capsys.readouterr().out
    assert code == 1 and "singular tension command at t = " in stdout and "|mu_" in stdout
    data = np.load(out)
    assert not bool(data["complete"])


def test_outputs(tmp_path, capsys):
    out, csv, plots, gif = tmp_path / "r.npz", tmp_path / "r.csv", tmp_path / "plots", tmp_path / "a.gif"
    code = cli.main(["simulate", "--t-final", "1.0", "--out", str(out), "--csv", str(csv), "--plots", str(plots),
                     "--animate", str(gif), "--quiet"])
    stdout = capsys.readouterr().out
    assert code == 0
    for word in ("final: plate attitude error", "worst constraint drift", "min cable tension", "real-time factor"):
        assert word in stdout
    data = np.load(out)
    n = len(data["t"])
    assert data["x"].shape == (n, 76) and data["u"].shape == (n, 12) and data["tension"].shape == (n, 9)
    assert data["cable_tension"].shape == (n, 3) and data["e_R"].shape == (n, 9)
    assert data["t"][0] == 0 and data["t"][-1] == 1.0 and bool(data["complete"])
    scenario = tomllib.loads(str(data["scenario"]))
    assert scenario["simulation"]["t_final"] == 1.0
    assert np.array_equal(config.from_document(scenario).x0, data["x"][0])
    header = csv.read_text().splitlines()[0].split(",")
    assert header[0] == "t" and header[1:4] == ["o_p[0]", "o_p[1]", "o_p[2]"] and len(header) == 1 + 76 + 12 + 9 + 3
    assert len(csv.read_text().splitlines()) == n + 1
    names = {p.name for p in plots.iterdir()}
    assert {"plate_attitude_quaternion.png", "plate_angular_velocity.png", "plate_position.png",
            "plate_velocity.png", "ball_position.png", "ball_velocity.png", "cable_tensions.png",
            "quadrotor_attitude_errors.png"} <= names
    assert gif.read_bytes()[:6] in (b"GIF89a", b"GIF87a")
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporaries left


def test_installed_package_runs_from_another_folder(tmp_path):
    """pip install . (not editable) into a fresh venv; generated/ ships as package data."""
    wheel_dir = tmp_path / "wheel"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                    str(wheel_dir), str(ROOT)], check=True, capture_output=True)
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    wheel = next(wheel_dir.glob("cablesus-*.whl"))
    target = venv / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target),
                    str(wheel)], check=True, capture_output=True)
    # dependencies come from this environment's site-packages on PYTHONPATH, which (not
    # being a site dir) does not run the editable install's .pth finder
    deps = [p for p in sys.path if p.endswith("site-packages")]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(deps)}
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    py = venv / "bin" / "python"
    where = subprocess.run([str(py), "-c", "import cablesus, cablesus.model.artifacts as a; print(cablesus.__file__);"
                            "print(a.generated_dir())"], cwd=elsewhere, env=env, capture_output=True, text=True)
    assert where.returncode == 0, where.stderr
    assert all(str(venv) in line for line in where.stdout.split()), where.stdout
    run = subprocess.run([str(py), "-m", "cablesus.cli", "simulate", "--t-final", "0.2", "--quiet", "--out",
                          "r.npz"], cwd=elsewhere, env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    assert (elsewhere / "r.npz").exists()


@pytest.mark.parametrize("integrator", ["rkmk4-fixed", "dop853"])
def test_other_integrators_agree_on_a_short_run(integrator):
    sc = config.load(None, t_final=0.5)
    base = simulate.run(sc)
    other = config.load(None, t_final=0.5)
    other.settings.dt = 2e-5
    other.settings.rtol = other.settings.atol = 1e-10
    traj = simulate.run(other, integrator)
    assert traj.complete
    assert np.abs(traj.x[-1] - base.x[-1]).max() < 1e-4


@pytest.mark.parametrize("integrator", ["lie-dop853", "rkmk4-fixed", "dop853"])
def test_singular_initial_state_is_handled_alike(integrator):
    sc = config.from_document({"simulation": {"min_tension_command": 1000.0, "t_final": 0.1}})
    traj = simulate.run(sc, integrator)
    assert not traj.complete and "singular tension command at t = 0 s" in traj.stop_reason
    assert traj.t.tolist() == [0.0] and np.array_equal(traj.x[0], sc.x0)


def test_dop853_record_grid_with_round_t_final():
    """0.07 / 0.01 is where np.arange used to repeat t_final in the output grid."""
    sc = config.from_document({"simulation": {"t_final": 0.07, "record_dt": 0.01, "integrator": "dop853"}})
    traj = simulate.run(sc)
    assert traj.complete and np.all(np.diff(traj.t) > 0) and traj.t[-1] == 0.07 and len(traj.t) == 8


def test_adaptive_divergence_is_reported_as_non_finite():
    sc = config.from_document({"initial": {"W_p": [300.0, 300.0, 300.0]}, "simulation": {"t_final": 0.3}})
    traj = simulate.run(sc)
    assert not traj.complete and "diverged" in traj.stop_reason


def test_the_viewer_reads_p_and_k_from_the_file(tmp_path):
    """A trajectory file holds the p and k it ran with; the viewer takes them from there, and a file
    written before (no p, k) gives the same page through its scenario."""
    from cablesus.output.outputs import run_arrays
    from cablesus.output.view import page_data

    sc = config.load(None, t_final=0.05)
    traj = simulate.run(sc)
    run = run_arrays(traj, simulate.signals(traj, sc), sc)
    assert np.array_equal(run["p"], sc.p) and np.array_equal(run["k"], sc.k)
    old = {key: val for key, val in run.items() if key not in ("p", "k")}
    assert page_data(run) == page_data(old)
