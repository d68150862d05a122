"""The compiled integration driver (cablesus/run/integrate.py, csrc/lie_rk.c) and the segmented runner over it
(cablesus/run/segments.py: one result for every run, the stall window across samples).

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

from cablesus import driver_contract
from cablesus.layout import DIRECTION, ROTATION, VECTOR, K, X
from cablesus.model import build, loader
from cablesus.output import readouts
from cablesus.run import integrate, simulate
from cablesus.scenario import config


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

    code = ("import numpy as np, sys; from cablesus.model import build; from cablesus.scenario import config;"
            "from cablesus.run import simulate;"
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


def _mpc_scenario(t_final: float, model: str = "rigid") -> config.Loaded:
    """A short predictive-control run (the plate level, moving to a nearby target) at 50 Hz."""
    level = {"R_p": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], "W_p": [0.0, 0.0, 0.0],
             "r_b": [0.08, -0.05], "v_b": [0.0, 0.0], **{f"q_{i}": "commanded" for i in range(3)}}
    return config.from_document({"controller": {"kind": "mpc"}, "reference": {"position": [0.3, -0.2, 0.0]},
                                 "initial": level, "simulation": {"t_final": t_final, "cable_model": model}})


def test_every_run_reports_the_one_result():
    """One result type for every run: a driver call, the rigid run, the slack model's hybrid run and the
    predictive controller's sampled run, each with its records, the mode and sample at each, its events."""
    from cablesus.mpc import closed_loop
    from cablesus.output.events import Event
    from cablesus.run import hybrid, segments

    sc = config.load(None, t_final=0.3)
    one = integrate.integrate("closed_loop_signals", [None, sc.p, sc.k], sc.x0, X, method_name="lie-dop853",
                              **sc.settings.driver())
    rigid = segments.run(segments.Loop("closed_loop_signals", (sc.p, sc.k), X), sc.x0, sc.settings.driver(),
                         method="lie-dop853")
    for res in (one, rigid):
        assert type(res) is integrate.Result and res.mode is None and res.sample is None and res.events == []
    assert np.array_equal(rigid.t, one.t) and np.array_equal(rigid.x, one.x)
    assert (rigid.n_eval, rigid.n_accept, rigid.n_reject) == (one.n_eval, one.n_accept, one.n_reject)

    sc = config.from_document({"simulation": {"cable_model": "slack", "t_final": 0.1}})
    x0 = np.concatenate([sc.x0, sc.distance0, np.zeros(sc.n)])
    slack = hybrid.run(x0, sc.p, sc.k, sc.layouts, sc.family, sc.settings.driver())
    assert type(slack) is integrate.Result and slack.sample is None and slack.status == "done"
    assert slack.mode.shape == (len(slack.t), sc.n) == (len(slack.x), 3) and set(np.unique(slack.mode)) == {0.0, 1.0}
    assert slack.n_eval > slack.n_accept > 0 and slack.wall_s > 0 and slack.stall_window is not None
    releases = [e for e in slack.events if e.kind == "release"]
    assert releases and all(isinstance(e, Event) for e in slack.events)
    for e in releases:  # the cable named is slack from the event's record on
        row = np.flatnonzero(slack.t == e.t)[-1]
        assert e.data == {"cable": e.data["cable"]} and slack.mode[row, e.data["cable"]] == 0.0
    assert any(e.kind == "impact" and set(e.data) == {"cable", "cables", "impulses", "energy_lost",
                                                       "energy_before"} for e in slack.events)

    sc = _mpc_scenario(0.1)
    sampled, log = closed_loop.run(sc)
    assert type(sampled) is integrate.Result and sampled.mode is None and sampled.status == "done"
    assert sampled.x.shape == (len(sampled.t), sc.layouts.x.size) and len(sampled.sample) == len(sampled.t)
    assert np.array_equal(np.unique(sampled.sample), np.arange(5)) and (np.diff(sampled.sample) >= 0).all()
    start = log.t[sampled.sample]  # each record lies in the sample it is attributed to
    assert (sampled.t >= start).all() and (sampled.t <= start + 1 / 50 + 1e-12).all()
    assert np.array_equal(log.target, log.command[sampled.sample]) and len(log.filter) == len(sampled.t)


WINDOW = 40  # attempts: this run's samples take 8-16 each (measured), so no sample alone fills a window


@pytest.mark.timeout(120)
def test_the_stall_window_spans_the_predictive_controllers_samples(monkeypatch):
    """The stall budget's window carries across samples: samples that each take fewer attempts than a window
    still stall when together they crawl.  (Each sample used to open a fresh window, which a 0.02 s sample
    never filled: a run could spend 1e5 attempts per simulated second against a budget of 5e4.)"""
    from cablesus.mpc import closed_loop

    attempts = []
    real = integrate.integrate

    def counted(*args, **kw):
        res = real(*args, **kw)
        attempts.append(res.n_accept + res.n_reject)
        return res

    monkeypatch.setattr(integrate, "integrate", counted)
    monkeypatch.setattr(integrate, "STALL_WINDOW", WINDOW)
    sc = _mpc_scenario(0.4)
    sc.settings.max_steps_per_second = WINDOW / 0.2  # a window's attempts must cover 0.2 s: 10 samples
    res, log = closed_loop.run(sc)
    assert res.status == "stalled" and len(log.t) < 20, (res.status, len(log.t))
    assert len(attempts) == len(log.t) >= 2 and max(attempts) < WINDOW, attempts  # no sample alone fills one
    assert res.stop_t == res.t[-1] < 0.4 and np.isfinite(res.x).all()


@pytest.mark.timeout(180)
def test_a_sampled_run_continues_its_step_size_across_samples(monkeypatch):
    """Each sample's segment starts with the step the last one would have taken next (``Result.h_next``:
    the proposal after the last step its end did not cut), not with Hairer's fresh choice: the same run to the
    tolerance, with fewer evaluations (measured here: 2 109 against 2 440 over 0.4 s).  After an event the next
    segment starts afresh."""
    from cablesus.mpc import closed_loop

    calls = []
    real = integrate.integrate

    def recorded(*args, **kw):
        res = real(*args, **kw)
        calls.append((kw.get("h_init"), res))
        return res

    def fresh(*args, **kw):
        return real(*args, **{**kw, "h_init": None})

    sc = _mpc_scenario(0.4)
    monkeypatch.setattr(integrate, "integrate", recorded)
    cont, _ = closed_loop.run(sc)
    monkeypatch.setattr(integrate, "integrate", fresh)
    afresh, _ = closed_loop.run(sc)
    assert cont.status == afresh.status == "done" and len(calls) == 20
    assert calls[0][0] is None  # the first sample: nothing to continue
    for (_, before), (h_init, _) in zip(calls, calls[1:]):
        assert before.status == "done" and h_init == before.h_next and 0 < h_init <= sc.settings.dt_max
    assert cont.n_eval < 0.95 * afresh.n_eval, (cont.n_eval, afresh.n_eval)
    # the same trajectory to the tolerance (rtol 1e-8 per step; the records are on the same grid)
    assert np.array_equal(cont.t, afresh.t)
    assert np.abs(cont.x - afresh.x).max() <= 1e-6  # measured: 1.2e-7


def test_a_segment_after_an_event_starts_afresh(monkeypatch):
    """The step size carries from a sample's end to the next sample, never across an event: the slack-cable
    model's releases and impacts, sampled at 50 Hz (a sampler that holds nothing), restart with the driver's
    own first step while each sample that follows a completed one continues that one's."""
    from cablesus.layout import slack_state
    from cablesus.run import hybrid, segments
    from cablesus.run.segments import Hold

    calls = []
    real = integrate.integrate

    def recorded(*args, **kw):
        res = real(*args, **kw)
        calls.append((kw.get("h_init"), kw["t0"], res))
        return res

    monkeypatch.setattr(integrate, "integrate", recorded)
    sc = config.from_document({"simulation": {"cable_model": "slack", "t_final": 0.1}})
    x0 = np.concatenate([sc.x0, sc.distance0, np.zeros(sc.n)])
    loop = segments.Loop("closed_loop_slack", (sc.p, sc.k), slack_state(sc.n),
                         hybrid.SlackCables(sc.p, sc.k, sc.layouts, sc.family, "closed_loop_slack"))
    res = segments.run(loop, x0, sc.settings.driver(), method="lie-dop853",
                       sampler=segments.Sampler(50.0, lambda j, t, x: Hold(x, (), [])))
    assert res.status == "done" and any(e.kind == "release" for e in res.events)
    assert calls[0][0] is None  # the run's first segment: nothing to continue
    samples = {round(j / 50.0, 12) for j in range(5)}
    events = continued = 0
    for (_, _, before), (h_init, t0, _) in zip(calls, calls[1:]):
        if before.status == "event":
            events += 1
            assert h_init is None
        elif round(t0, 12) in samples:
            continued += 1
            assert h_init == before.h_next > 0
    assert events and continued == 4, (events, continued)
