"""The compiled integration driver (cablesus/integrate.py, csrc/lie_rk.c).

Kinds of check: *independent* (SciPy's DOP853 on the same closed loop is the
reference for accuracy and dense output; convergence orders are measured,
not assumed), *property* (manifold drift, the record grid, determinism) and
*regression* (every stop ends in seconds with one line).
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cablesus import build, config, driver_contract, integrate, loader, readouts, simulate
from cablesus.layout import DIRECTION, ROTATION, VECTOR, K, X


@pytest.fixture(scope="module")
def reference():
    """SciPy DOP853 at 1e-12 on the compiled closed loop, dense, over the paper's first 0.3 s."""
    sc = config.load(None, t_final=0.3)
    f = loader.load("closed_loop")
    sol = solve_ivp(lambda t, x: np.asarray(f(x, sc.p, sc.k)).ravel(), (0, 0.3), sc.x0, method="DOP853",
                    rtol=1e-12, atol=1e-12, dense_output=True)
    return sc, sol


def _err(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b) / np.maximum(1.0, np.abs(b))))


def _run(sc, **changes):
    for key, val in changes.items():
        setattr(sc.settings, key, val)
    return simulate.run(sc)


def test_segments_come_from_the_kinds():
    seg = integrate.segments(X)
    kinds = {0: VECTOR, 1: ROTATION, 2: DIRECTION}
    assert len(seg) == len(X.fields)
    for row, f in zip(seg, X.fields):
        assert kinds[row[0]] == f.kind and row[1] == X.slice(f.name).start and row[3] == f.size
        assert row[4] == (X.slice(f.rate).start if f.rate else -1)
    assert seg[-1, 2] + X.fields[-1].tangent_size == X.tangent_size == X.size - 6 * len(X.of_kind(ROTATION))


@pytest.mark.parametrize("tol", [1e-6, 1e-8, 1e-10])
def test_lie_dop853_is_as_accurate_as_scipys_dop853_on_the_whole_grid(reference, tol):
    """Every recorded state (dense output included) against the 1e-12 reference, side by side with
    SciPy's DOP853 at the same tolerance: the paper's first 0.3 s amplify errors (cables 80 deg off
    their commands), so the like-for-like method, not the tolerance, is the yardstick."""
    sc, sol = reference
    traj = _run(config.load(None, t_final=0.3), rtol=tol, atol=tol, record_dt=0.003)
    assert traj.complete and len(traj.t) == 101
    assert np.allclose(traj.t, np.linspace(0, 0.3, 101), rtol=0, atol=1e-15)
    ours = max(_err(x, sol.sol(t)) for t, x in zip(traj.t, traj.x))
    f = loader.load("closed_loop")
    theirs = solve_ivp(lambda t, x: np.asarray(f(x, sc.p, sc.k)).ravel(), (0, 0.3), sc.x0, method="DOP853",
                       rtol=tol, atol=tol, t_eval=traj.t)
    scipy_err = max(_err(theirs.y[:, j], sol.sol(t)) for j, t in enumerate(theirs.t))
    assert ours < 3 * scipy_err, (ours, scipy_err)


def test_error_falls_with_the_tolerance(reference):
    sc, sol = reference
    errs = [_err(_run(config.load(None, t_final=0.3), rtol=tol, atol=tol).x[-1], sol.y[:, -1])
            for tol in (1e-6, 1e-8, 1e-10)]
    assert errs[0] > 10 * errs[1] > 100 * errs[2], errs


def test_rkmk4_fixed_has_order_four():
    """Halving h divides the error by about 2^4 (a smooth stretch: the paper's state at t = 5 s, nudged)."""
    base = config.load(None, t_final=5.0)
    x5 = simulate.run(base).x[-1].copy()
    x5[X.slice("W_p")] += 0.2  # a transient to integrate
    sc = config.load(None, t_final=0.1)
    sc.x0 = x5
    f = loader.load("closed_loop")
    ref = solve_ivp(lambda t, x: np.asarray(f(x, sc.p, sc.k)).ravel(), (0, 0.1), x5, method="DOP853",
                    rtol=1e-13, atol=1e-13).y[:, -1]
    errs = []
    for dt in (1e-3, 5e-4, 2.5e-4):
        sc.settings.dt = dt
        traj = simulate.run(sc, "rkmk4-fixed")
        assert traj.complete and traj.t[-1] == pytest.approx(0.1, abs=1e-15)
        errs.append(_err(traj.x[-1], ref))
    ratios = [errs[0] / errs[1], errs[1] / errs[2]]
    assert all(12 < r < 20 for r in ratios), (errs, ratios)


def test_manifold_constraints_hold_to_rounding():
    traj = simulate.run(config.load(None, t_final=10.0))
    assert traj.complete and readouts.constraint_drift(traj.x) < 1e-12


def test_same_run_same_numbers_on_threads():
    """The driver keeps no shared state: runs on parallel threads equal the serial run bit for bit."""
    from concurrent.futures import ThreadPoolExecutor

    sc = config.load(None, t_final=1.0)
    serial = simulate.run(sc)
    with ThreadPoolExecutor(2) as pool:
        par = list(pool.map(lambda _: simulate.run(config.load(None, t_final=1.0)), range(4)))
    for traj in par:
        assert np.array_equal(traj.x, serial.x) and traj.n_eval == serial.n_eval


def test_no_step_cap_unless_asked():
    free = simulate.run(config.load(None, t_final=10.0))
    capped = _run(config.load(None, t_final=10.0), dt_max=5e-3)
    assert capped.complete and capped.n_accept >= 2000 > free.n_accept * 0.5  # 10 s / 5 ms
    assert free.n_accept < capped.n_accept


def test_destabilised_controller_stops_in_seconds():
    """k8 (the cable loop's damping) with its sign flipped: it must stop, not crawl."""
    sc = config.load(None, t_final=2.0)
    sc.k[K.slice("k8")] *= -1
    t0 = time.perf_counter()
    traj = simulate.run(sc)
    assert time.perf_counter() - t0 < 10
    assert not traj.complete and ("diverged" in traj.stop_reason or "stalled" in traj.stop_reason), \
        traj.stop_reason
    assert np.isfinite(traj.x).all()


def test_stall_budget_stops_a_crawling_run():
    sc = config.load(None, t_final=10.0)
    sc.settings.max_steps_per_second = 10.0  # any 2000 attempts must then cover 200 s: the 10 s take ~3100
    t0 = time.perf_counter()
    traj = simulate.run(sc)
    assert time.perf_counter() - t0 < 5
    assert not traj.complete and traj.stop_reason.startswith("stalled at t = ")
    assert "simulation.max_steps_per_second = 10)" in traj.stop_reason and traj.t[-1] < 10.0


def test_divergence_bound_names_the_entry_and_the_key():
    sc = config.load(None, t_final=1.0)
    sc.settings.max_speed = 1.0  # the ball starts sliding faster than this
    traj = simulate.run(sc)
    assert not traj.complete and "is beyond simulation.max_speed = 1" in traj.stop_reason
    speeds = np.hstack([traj.x[:, X.slice(f.name)] for f in X if f.unit == "m/s"])
    assert np.abs(speeds).max() <= 1.0  # nothing beyond the bound is kept


def test_spec_mirror_matches_the_c_struct(tmp_path):
    """The ctypes mirror against the C compiler's own offsetof, field by field, and the status and segment
    codes against the compiled enums."""
    import ctypes
    import subprocess

    names = [name for name, _ in driver_contract.Spec._fields_]
    codes = [f"LRK_{name.upper()}" for name, _ in driver_contract.STATUSES]
    codes += [f"SEG_{kind.upper()}" for kind in driver_contract.SEGMENT_KINDS]
    prog = tmp_path / "offsets.c"
    prog.write_text(f'#include <stddef.h>\n#include <stdio.h>\n#include "{build.DRIVER_SOURCE}"\n'
                    "int main(void) {\n"
                    + "".join(f'  printf("%zu\\n", offsetof(lrk_spec, {n}));\n' for n in names)
                    + "".join(f'  printf("%zu\\n", (size_t){c});\n' for c in codes)
                    + '  printf("%zu\\n", sizeof(lrk_spec));\n  return 0;\n}\n')
    subprocess.run(["gcc", "-std=c99", str(prog), "-o", str(tmp_path / "offsets"), "-lm"], check=True)
    got = [int(v) for v in subprocess.run([str(tmp_path / "offsets")], capture_output=True, text=True,
                                          check=True).stdout.split()]
    want = [getattr(driver_contract.Spec, n).offset for n in names]
    want += [*range(len(driver_contract.STATUSES)), *range(len(driver_contract.SEGMENT_KINDS)),
             ctypes.sizeof(driver_contract.Spec)]
    assert got == want


def test_the_c_contract_is_the_one_generated_from_python():
    """lie_rk_spec.h is spec_header()'s text (``python -m cablesus.driver_contract`` rewrites it), and lie_rk.c
    includes it instead of declaring any of it again."""
    assert driver_contract.SPEC_HEADER.read_text() == driver_contract.spec_header()
    driver = (driver_contract.SPEC_HEADER.parent / "lie_rk.c").read_text()
    assert '#include "lie_rk_spec.h"' in driver
    for declaration in ("} lrk_spec;", "LRK_DONE =", "SEG_VECTOR ="):
        assert declaration not in driver, declaration


def test_quick_and_optimized_builds_give_the_same_bits(tmp_path):
    """A run must not depend on which build level happened to be ready (the tiered loader)."""
    import os
    import subprocess
    import sys

    code = ("import numpy as np, sys; from cablesus import build, config, simulate;"
            "tr = simulate.run(config.load(None, t_final=1.0));"
            "print(build.unit_library('closed_loop')); np.save(sys.argv[1], tr.x)")
    paths = {}
    for level in ("quick", "optimized"):  # the optimized build may take ~35 s the first time
        paths[level] = tmp_path / f"{level}.npy"
        proc = subprocess.run([sys.executable, "-c", code, str(paths[level])], capture_output=True, text=True,
                              env={**os.environ, "CABLESUS_BUILD": level}, timeout=280)
        assert proc.returncode == 0, proc.stderr
    assert np.array_equal(np.load(paths["quick"]), np.load(paths["optimized"]))


def test_bad_arguments_are_refused_before_the_c_reads_them():
    sc = config.load(None, t_final=0.1)
    kw = sc.settings.driver()
    with pytest.raises(ValueError, match="takes"):
        integrate.integrate("closed_loop_mismatch_signals", [None, sc.p, sc.k], sc.x0, X, method_name="lie-dop853",
                            **kw)
    with pytest.raises(ValueError, match="p needs"):
        integrate.integrate("closed_loop_signals", [None, sc.p[:10], sc.k], sc.x0, X, method_name="lie-dop853",
                            **kw)
    bad = sc.x0.copy()
    bad[0] = np.nan
    res = integrate.integrate("closed_loop_signals", [None, sc.p, sc.k], bad, X, method_name="lie-dop853", **kw)
    assert res.status == "nonfinite" and res.n_accept == 0  # at once, not after a stall window
