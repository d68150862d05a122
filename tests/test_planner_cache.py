"""The planner at run time: its compiled linearization and terminal weight cached across processes
(cablesus/mpc/cache.py, cablesus/model/build.py), and an MPC run without derive/ or SymPy.

Kinds of check: *contract* (a run with derive and sympy refused, leaving only its output in the working
folder), *property* (a second process compiles nothing and plans the same bits; a damaged or partial
cache entry is rebuilt, and nothing else is).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from helpers import EXAMPLES

from cablesus.mpc import cache

_REFUSE = """
import sys
class Refuse:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("derive", "sympy"):
            raise ModuleNotFoundError(f"{name} is refused by this test")
sys.meta_path.insert(0, Refuse())
from cablesus import cli
code = cli.main(["simulate", sys.argv[1], "--t-final", "0.04", "--out", "run.npz", "--quiet"])
assert not [m for m in sys.modules if m.split(".")[0] in ("derive", "sympy")]
sys.exit(code)
"""


def test_mpc_run_needs_neither_derive_nor_sympy_and_leaves_only_its_output(tmp_path):
    proc = subprocess.run([sys.executable, "-c", _REFUSE, str(EXAMPLES / "hold.toml")], cwd=tmp_path,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert os.listdir(tmp_path) == ["run.npz"]
    assert len(np.load(tmp_path / "run.npz")["mpc_t"]) == 2


@pytest.fixture(scope="module")
def counting_cc(tmp_path_factory):
    """A compiler that logs each call and runs the real one (gcc's code, so the libraries load and run)."""
    real = shutil.which("gcc")
    if real is None:
        pytest.skip("needs gcc")
    folder = tmp_path_factory.mktemp("cc")
    log, script = folder / "calls.log", folder / "cc"
    # (the pause widens the window for racing builders)
    script.write_text(f"#!/bin/sh\necho \"$@\" >> {log}\nsleep 0.3\nexec {real} \"$@\"\n")
    script.chmod(0o755)
    return script, log


def _calls(log: Path) -> int:
    return len(log.read_text().splitlines()) if log.exists() else 0


_PLAN = """
import hashlib
import numpy as np
from cablesus.layout import layouts
from cablesus.mpc.ocp import REF_SIZE, default_parameters
from cablesus.mpc.rti import build_rti
from cablesus.scenario.initial import INITIAL
rti = build_rti(3)
x = layouts(3).x_bp.pack(o_p=np.zeros(3), v_p=np.zeros(3), R_p=np.array(INITIAL["R_p"], float), W_p=INITIAL["W_p"],
                         r_b=INITIAL["r_b"], v_b=INITIAL["v_b"])
ref = np.zeros((REF_SIZE, rti.ocp.settings.nodes + 1))
r = rti.step(x, default_parameters(3), ref, *rti.initial_guess(x), shift=0.0)
print(rti.stage.class_name(), hashlib.sha256(r.X.tobytes() + r.W.tobytes() + rti.ocp.P.tobytes()).hexdigest())
"""


def _stage_builds(log: Path) -> int:
    return sum("mpc_stage_lin" in line for line in log.read_text().splitlines()) if log.exists() else 0


def test_a_second_process_loads_the_linearization_without_compiling(tmp_path, counting_cc):
    cc, log = counting_cc
    env = {**os.environ, "CABLESUS_CACHE_DIR": str(tmp_path / "cache"), "CC": str(cc), "CABLESUS_BUILD": "quick"}

    def plan() -> str:
        proc = subprocess.run([sys.executable, "-c", _PLAN], cwd=tmp_path, env=env, capture_output=True, text=True,
                              timeout=900)
        assert proc.returncode == 0, proc.stderr
        return proc.stdout.split()

    before = _stage_builds(log)
    kind, first = plan()
    assert kind == "External" and _stage_builds(log) == before + 1
    (lib,) = (tmp_path / "cache").glob("*/libmpc_stage_lin.so")
    record = json.loads(lib.with_suffix(".json").read_text())
    assert record["cflags"] == list(cache.FLAGS)
    stamp = lib.stat().st_mtime_ns
    kind, second = plan()
    assert kind == "External" and second == first
    assert _stage_builds(log) == before + 1 and lib.stat().st_mtime_ns == stamp
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cache"]  # nothing in the working folder


_SMALL = """
x = ca.SX.sym("x", 3)
f = ca.Function("planner_cache_probe", [x], [ca.sin(x) * x[0] + ca.exp(x[1]) * x[2]], ["x"], ["y"])
"""
"""A function that compiles in a fraction of a second (the linearization takes seconds)."""


def _small() -> ca.Function:
    scope = {"ca": ca}
    exec(_SMALL, scope)
    return scope["f"]


def test_damaged_or_partial_entries_are_rebuilt(private_cache, monkeypatch, counting_cc):
    cc, log = counting_cc
    monkeypatch.setenv("CC", str(cc))
    f = _small()
    n = _calls(log)
    lib = cache.library(f)
    assert _calls(log) == n + 1 and (lib.parent.stat().st_mode & 0o777) == 0o700
    assert cache.library(f) == lib and _calls(log) == n + 1  # cached
    good = lib.read_bytes()
    lib.write_bytes(good[: len(good) // 2])  # a truncated library: no longer the recorded bytes
    assert cache.library(f) == lib and _calls(log) == n + 2 and lib.read_bytes() == good
    lib.with_suffix(".json").unlink()  # killed between the rename and the record: unverified, rebuilt
    assert cache.library(f) == lib and _calls(log) == n + 3
    src = lib.parent / "planner_cache_probe.c"
    src.write_text(src.read_text()[:100])  # a damaged source beside a verified library: rewritten, not rebuilt
    (lib.parent / ".build-killed.so").write_bytes(b"half")  # a compile killed midway leaves its temporary
    assert cache.library(f) == lib and _calls(log) == n + 3
    assert "planner_cache_probe" in src.read_text()
    x = np.array([0.3, -0.2, 0.5])
    y = np.asarray(cache.compiled(f)(x)).ravel()
    assert cache.compiled(f).class_name() == "External"
    assert np.allclose(y, np.sin(x) * x[0] + np.exp(x[1]) * x[2], rtol=1e-15, atol=0)


_PROBE = ("import casadi as ca\nfrom cablesus.mpc import cache\n" + _SMALL
          + "print(cache.library(f), cache.compiled(f)([1, 2, 3]))")


def test_concurrent_first_uses_compile_once(tmp_path, counting_cc):
    cc, log = counting_cc
    n = _calls(log)
    env = {**os.environ, "CABLESUS_CACHE_DIR": str(tmp_path / "cache"), "CC": str(cc)}
    procs = [subprocess.Popen([sys.executable, "-c", _PROBE], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(3)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    assert len({out for out, _ in outs}) == 1 and _calls(log) == n + 1


def test_the_terminal_weight_is_solved_once_and_a_damaged_entry_again(private_cache):
    from scipy.linalg import solve_discrete_are

    rng = np.random.default_rng(5)
    A, B = np.eye(4) + 0.1 * rng.normal(size=(4, 4)), rng.normal(size=(4, 2))
    Q, R, S = np.eye(4), np.eye(2), np.zeros((4, 2))
    want = solve_discrete_are(A, B, Q, R, s=S)
    assert np.array_equal(cache.dare(A, B, Q, R, S), want)
    (entry,) = (private_cache / "mpc").glob("dare-*.npz")
    stamp = entry.stat().st_mtime_ns
    assert np.array_equal(cache.dare(A, B, Q, R, S), want) and entry.stat().st_mtime_ns == stamp
    entry.write_bytes(entry.read_bytes()[:50])
    assert np.array_equal(cache.dare(A, B, Q, R, S), want) and entry.stat().st_mtime_ns != stamp
    assert np.array_equal(cache.dare(A, B, 2 * Q, R, S), solve_discrete_are(A, B, 2 * Q, R, s=S))
    assert len(list((private_cache / "mpc").glob("dare-*.npz"))) == 2


def test_one_solver_per_process_and_model_shared_by_threads_and_the_relaxed_problem():
    import threading

    from cablesus.mpc import planner
    from cablesus.mpc.ocp import clearance_rows, path_bounds
    from cablesus.scenario import config

    sc = config.load(EXAMPLES / "hold.toml")
    rti = planner.solver(sc)[0]
    seen = []
    worker = threading.Thread(target=lambda: seen.append(planner.solver(sc)[0]))
    worker.start()
    worker.join()
    assert seen == [rti] and planner.solver(config.load(EXAMPLES / "hold.toml"))[0] is rti
    relaxed = planner.solver(sc, relaxed=True)[0]
    assert relaxed is not rti and relaxed.stage is rti.stage and relaxed.ocp.step is rti.ocp.step
    assert relaxed.ocp.settings.clearance == 0 < rti.ocp.settings.clearance
    assert np.array_equal(relaxed.ocp.lh, path_bounds(sc.n, relaxed.ocp.settings))
    pairs = clearance_rows(sc.n)
    assert (relaxed.ocp.lh[pairs] == 0).all() and (rti.ocp.lh[pairs] == rti.ocp.settings.clearance).all()
    outside = np.ones(rti.ocp.lh.size, bool)
    outside[pairs] = False
    assert np.array_equal(relaxed.ocp.lh[outside], rti.ocp.lh[outside])
    # the warm start lives in each planner, not in the shared solver
    a, b = planner.Planner(sc), planner.Planner(sc)
    a.sample(0.0, sc.x0[:sc.layouts.x_bp.size], None)
    assert a.duals[a.rti] is not None and b.duals[b.rti] is None and not hasattr(rti, "lam_g")


def test_without_a_compiler_the_function_itself_serves_with_one_warning(private_cache, monkeypatch):
    monkeypatch.setenv("CC", "/nonexistent/cc")
    f = _small()
    with pytest.warns(UserWarning, match="no C compiler found") as caught:
        assert cache.compiled(f) is f
    assert len(caught) == 1 and not private_cache.exists()
