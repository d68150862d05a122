"""make bench: start-up, compiled vs serialized vs NumPy reference, measured in one run.

    python -m tests.bench [--n N] [--only startup|functions|levels|simulation|rotors|sweep|mpc|thrust]

Batched evaluations go through ``Function.map`` with CasADi DM inputs
converted once, so the figure is the function's own cost, not Python's.
"""

from __future__ import annotations

import argparse
import atexit
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

from cablesus.model import artifacts, build, loader
from tests import reference as ref
from tests import samples


def _best(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _gains(rng: np.random.Generator) -> np.ndarray:
    from cablesus.layout import K

    vals = {f"k{j}": rng.uniform(0.5, 6.0) for j in range(1, 9)}
    vals.update(kR=rng.uniform(0.5, 5.0), kW=rng.uniform(0.5, 3.0), eps=rng.uniform(0.05, 0.5), z_d=1.0, k_int=0.0,
                k_lead=0.0)
    return K.pack(vals)


def per_eval_us(f: ca.Function, args: list[np.ndarray], n: int, repeat: int = 5) -> float:
    fm = f.map(n, "serial")
    dms = [ca.DM(np.asarray(a)[:, :n]) for a in args]
    fm(*dms)
    return _best(lambda: fm(*dms), repeat) / n * 1e6


CBENCH = Path(__file__).resolve().parent / "cbench" / "bench.c"


def c_loop_ns(names: list[str], problems: list[tuple[np.ndarray, ...]], args_of: dict, n_eval: int = 400000,
              defines: tuple[str, ...] = (), flags: tuple[str, ...] | None = None) -> dict[str, float]:
    """ns per call of each generated function in a plain C loop (no Python), compiled with ``flags``."""
    cc = shutil.which("gcc")
    if cc is None:
        return {}
    flags = flags or build.LEVELS["optimized"]
    key = (*flags, *defines)
    if key not in _C_LOOPS:  # one compile of every unit per flag set and process
        srcs = [str(artifacts.generated_dir() / info["source"]) for info in artifacts.units().values()]
        exe = Path(tempfile.mkdtemp(prefix="cablesus-cbench-")) / "bench"
        subprocess.run([cc, *flags, "-std=c99", *[f"-D{d}" for d in defines],
                        f"-I{artifacts.generated_dir() / 'c'}", str(CBENCH), *srcs, "-lm", "-o", str(exe)], check=True)
        atexit.register(shutil.rmtree, exe.parent, True)
        _C_LOOPS[key] = exe
    exe, out = _C_LOOPS[key], {}
    for name in names:
        sets = [np.concatenate([np.ravel(a) for a in args_of[name](*pr)]) for pr in problems]
        text = f"{len(sets)}\n" + "\n".join(" ".join(repr(float(v)) for v in s) for s in sets)
        run = subprocess.run([str(exe), name, str(n_eval)], input=text, capture_output=True, text=True, check=True)
        out[name] = float(run.stdout.split()[0])
    return out


_C_LOOPS: dict[tuple[str, ...], Path] = {}
"""The compiled C-loop benchmark per flag set, kept for the process (its folder is removed at exit)."""


def bench_levels() -> None:
    """closed_loop_signals per optimization level: compile time and C-loop cost (how LEVELS were chosen)."""
    rng = np.random.default_rng(0)
    problems = [(*samples.problem(s), _gains(rng)) for s in range(16)]
    args_of = {"closed_loop_signals": lambda x, u, p, k: (x, p, k)}
    src = artifacts.generated_dir() / artifacts.units()["closed_loop"]["source"]
    print("\nclosed_loop_signals by optimization level (compile of its unit alone; C-loop cost):")
    for flags in (("-O0",), ("-O1",), ("-O2",), ("-O2", "-march=native"), ("-O3", "-march=native"),
                  build.LEVELS["optimized"], ("-O3", *build.LEVELS["optimized"][1:])):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            subprocess.run(["gcc", *flags, "-fPIC", "-shared", "-std=c99", str(src), "-o", f"{tmp}/u.so", "-lm"],
                           check=True)
            compile_s = time.perf_counter() - t0
        ns = c_loop_ns(["closed_loop_signals"], problems, args_of, n_eval=20000, flags=flags)
        used = [lvl for lvl, f in build.LEVELS.items() if f == flags]
        print(f"  {' '.join(flags):22s} compile {compile_s:5.1f} s, {ns['closed_loop_signals'] / 1000:6.2f} µs"
              + (f"   <- the loader's '{used[0]}' level" if used else ""))


def bench_plant(n: int) -> None:
    rng = np.random.default_rng(0)
    problems = [(*samples.problem(s), _gains(rng)) for s in range(64)]
    cols = [np.tile(np.stack([pr[j] for pr in problems], axis=1), (1, n // 64 + 1))[:, :n] for j in range(4)]
    man = artifacts.manifest()["functions"]
    print(f"machine: {platform.machine()}, {platform.processor() or 'cpu'}; batch of {n} evaluations")
    args_of = {"full_dynamics": lambda x, u, p, k: (x, u, p), "cable_tension": lambda x, u, p, k: (x, u, p),
               "energy": lambda x, u, p, k: (x, p), "ball_plate_blocks": lambda x, u, p, k: (x[:22], p),
               "controller": lambda x, u, p, k: (x, p, k), "closed_loop": lambda x, u, p, k: (x, p, k),
               "closed_loop_no_feedforward": lambda x, u, p, k: (x, p, k)}
    args_of["closed_loop_signals"] = lambda x, u, p, k: (x, p, k)
    c_ns = c_loop_ns(list(args_of), problems, args_of)
    del args_of["closed_loop_signals"]
    print("compiled = generated C (the loader's build) batched through Function.map; C loop = the same code "
          "(the optimized level's flags) called from a plain C loop")
    print(f"{'function':26s} {'instr':>6s} {'compiled µs':>12s} {'C loop µs':>10s} {'VM µs':>9s} "
          f"{'NumPy µs':>9s} {'VM/compiled':>11s} {'NumPy/compiled':>14s}")
    cases = {
        "full_dynamics": (cols[:3], lambda x, u, p: ref.full_dynamics(x, u, p)),
        "cable_tension": (cols[:3], lambda x, u, p: ref.cable_tension(x, u, p)),
        "energy": ([cols[0], cols[2]], lambda x, p: ref.energy(x, p)),
        "ball_plate_blocks": ([cols[0][:22], cols[2]], lambda x, p: ref.ball_plate_blocks(x, p)),
        # the reference has no command derivatives: its no-feedforward closed loop is the comparison
        "controller": ([cols[0], cols[2], cols[3]], lambda x, p, k: ref.controller(x, p, k)),
        "closed_loop": ([cols[0], cols[2], cols[3]],
                        lambda x, p, k: ref.full_dynamics(x, ref.controller(x, p, k)["u"], p)),
        "closed_loop_no_feedforward": ([cols[0], cols[2], cols[3]],
                                       lambda x, p, k: ref.full_dynamics(x, ref.controller(x, p, k)["u"], p)),
        "closed_loop_signals": ([cols[0], cols[2], cols[3]],
                                lambda x, p, k: ref.full_dynamics(x, ref.controller(x, p, k)["u"], p)),
    }
    for name, (args, numpy_fn) in cases.items():
        comp = per_eval_us(loader.load(name, "compiled"), args, n)
        vm = per_eval_us(loader.load(name, "casadi"), args, 200, repeat=3)
        n_ref = 300
        ref_args = [[a[:, j] for a in args] for j in range(n_ref)]
        t_ref = _best(lambda: [numpy_fn(*a) for a in ref_args], 3) / n_ref * 1e6  # noqa: B023
        c_us = c_ns.get(name, float("nan")) / 1000
        print(f"{name:26s} {man[name]['n_instructions']:6d} {comp:12.3f} {c_us:10.3f} {vm:9.2f} {t_ref:9.1f} "
              f"{vm / comp:11.1f}x {t_ref / comp:13.0f}x")
    bench_loops()


def bench_loops() -> None:
    """The closed loops the slack-cable and predictive runs integrate, in the plain C loop, at the paper's start
    (taut cables, the command filter at rest): what a sampled or slack run pays per evaluation."""
    from cablesus.scenario import config

    sc = config.load(None)
    n, mpc = sc.n, loader.load("closed_loop_mpc")
    c = np.zeros(mpc.size1_in(0) - sc.x0.size)  # the command filter's state, at rest
    xs = np.concatenate([sc.x0, sc.distance0, np.zeros(n)])
    u0 = np.asarray(loader.load("controller")(sc.x0, sc.p, sc.k)[0]).ravel()
    target, omega, taut = np.zeros(mpc.size1_in(mpc.index_in("target"))), [20.0], np.ones(n)
    args_of = {
        "closed_loop": lambda: (sc.x0, sc.p, sc.k),
        "slack_dynamics": lambda: (xs, u0, sc.p, taut),
        "closed_loop_slack": lambda: (xs, sc.p, sc.k, taut),
        "closed_loop_mpc": lambda: (np.concatenate([sc.x0, c]), sc.p, sc.k, target, omega),
        "closed_loop_slack_mpc": lambda: (np.concatenate([xs, c]), sc.p, sc.k, taut, target, omega),
    }
    ns = c_loop_ns(list(args_of), [()], args_of, n_eval=20000)
    if ns:
        print("the loops of slack and predictive runs, C loop at the paper's start: "
              + ", ".join(f"{name} {v / 1000:.2f} µs" for name, v in ns.items()))


def _final_error(x: np.ndarray, ref_x: np.ndarray) -> float:
    return float(np.max(np.abs(x - ref_x) / np.maximum(1.0, np.abs(ref_x))))


def scipy_dop853(f: ca.Function, x0: np.ndarray, args: tuple, t_sim: float, rtol: float
                 ) -> tuple[float, int, np.ndarray]:
    """The peer a user would pick first: SciPy's ``solve_ivp(DOP853)`` at rtol = atol on the compiled ``f``'s
    xdot (its first output), from x0 over t_sim: (wall s, evaluations, final state)."""
    from scipy.integrate import solve_ivp

    n = [0]

    def rhs(t, x):
        n[0] += 1
        return np.asarray(f.call([x, *args])[0]).ravel()

    t0 = time.perf_counter()
    sol = solve_ivp(rhs, (0, t_sim), x0, method="DOP853", rtol=rtol, atol=rtol)
    return time.perf_counter() - t0, n[0], sol.y[:, -1]


def cvodes(f: ca.Function, x0: np.ndarray, args: tuple, t_sim: float, rtol: float) -> tuple[float, int, np.ndarray]:
    """CasADi's CVODES (Adams, functional iteration) at rtol = atol on the serialized ``f(x, p, k)``'s xdot (its
    first output; CVODES needs a CasADi function's Jacobian), from x0 over t_sim: (wall s, evaluations, final
    state)."""
    xs = ca.MX.sym("x", x0.size)
    par = [ca.MX.sym(f.name_in(j), f.size1_in(j)) for j in range(1, f.n_in())]
    dae = {"x": xs, "p": ca.vertcat(*par), "ode": f.call([xs, *par])[0]}
    opts = {"abstol": rtol, "reltol": rtol, "linear_multistep_method": "adams",
            "nonlinear_solver_iteration": "functional", "max_num_steps": 10 ** 7}
    integ = ca.integrator("cv", "cvodes", dae, 0.0, t_sim, opts)
    t0 = time.perf_counter()
    out = integ(x0=x0, p=np.concatenate([np.asarray(a, float).ravel() for a in args]))
    return time.perf_counter() - t0, integ.stats().get("nfevals", -1), np.asarray(out["xf"]).ravel()


def bench_simulation(t_sim: float = 10.0) -> None:
    """The paper's scenario: our driver vs SciPy DOP853 and CasADi CVODES on the same closed loop."""
    import resource
    import sys

    from scipy.integrate import solve_ivp

    from cablesus.output import readouts
    from cablesus.run import simulate
    from cablesus.scenario import config

    sc = config.load(None, t_final=t_sim)
    tol = sc.settings.rtol
    f = loader.load("closed_loop")
    print(f"\nsimulation of the paper's scenario, {t_sim:g} s simulated, rtol = atol = {tol:g} unless stated "
          "(one process, one core); error = final state vs SciPy DOP853 at 1e-12, relative to max(1, |x|):")

    def scipy_run(rtol):
        return scipy_dop853(f, sc.x0, (sc.p, sc.k), t_sim, rtol)

    t0 = time.perf_counter()
    _, ref_n, ref_x = scipy_run(1e-12)
    print(f"  reference: SciPy DOP853 at 1e-12, {ref_n} evaluations, {time.perf_counter() - t0:.1f} s")

    def ours(rtol, method="lie-dop853"):
        run = config.load(None, t_final=t_sim)
        run.settings.rtol = run.settings.atol = rtol
        simulate.run(run, method)  # warm
        trajs = [simulate.run(run, method) for _ in range(3)]
        return min(r.wall_s for r in trajs), trajs[0]

    wall, traj = ours(tol)
    err = _final_error(traj.x[-1], ref_x)
    sp_wall, sp_n, sp_x = min((scipy_run(tol) for _ in range(2)), key=lambda r: r[0])
    sp_err = _final_error(sp_x, ref_x)

    cv_wall, cv_n, cv_x = cvodes(loader.load("closed_loop", "casadi"), sc.x0, (sc.p, sc.k), t_sim, tol)
    cv_err = _final_error(cv_x, ref_x)
    rival = min(sp_wall, cv_wall)
    print(f"  {'integrator':52s} {'wall s':>8s} {'evals':>8s} {'final error':>12s} {'speed-up':>9s}")
    print(f"  {'cablesus lie-dop853 (compiled driver)':52s} {wall:8.3f} {traj.n_eval:8d} {err:12.2e} "
          f"{rival / wall:8.1f}x")
    print(f"  {'SciPy solve_ivp DOP853, compiled closed_loop':52s} {sp_wall:8.3f} {sp_n:8d} {sp_err:12.2e}")
    print(f"  {'CasADi cvodes (Adams, functional), closed_loop.casadi':52s} {cv_wall:8.3f} {cv_n:8d} "
          f"{cv_err:12.2e}")
    print(f"  lie-dop853: {traj.n_accept} steps accepted, {traj.n_reject} rejected, "
          f"{wall / traj.n_eval * 1e6:.2f} µs per evaluation; constraint drift {readouts.constraint_drift(traj.x):.1e}")
    print("  lie-dop853 by tolerance (error should fall with it):")
    for rtol in (1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10):
        w, tr = ours(rtol)
        e = _final_error(tr.x[-1], ref_x)
        beats = [name for name, (rw, re) in {"SciPy": (sp_wall, sp_err), "cvodes": (cv_wall, cv_err)}.items()
                 if e <= re]
        print(f"    {rtol:7.0e}: {w:6.3f} s, {tr.n_eval:6d} evals, error {e:.2e}"
              + "".join(f"; as accurate as {b} at {tol:g}: {dict(SciPy=sp_wall, cvodes=cv_wall)[b] / w:.1f}x"
                        for b in beats))
    fixed = config.load(None, t_final=t_sim)
    fixed.settings.dt = 5e-3
    traj = simulate.run(fixed, "rkmk4-fixed")
    print(f"  rkmk4-fixed at dt = 5 ms (the attitude loop's stability limit; a reference, not accurate here): "
          f"{traj.wall_s:.3f} s, {traj.stop_reason}")

    import os

    for label, cache in (("first use, empty cache", tempfile.mkdtemp()), ("warm cache", None)):
        env = {**os.environ, **({"CABLESUS_CACHE_DIR": cache} if cache else {})}
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "cablesus.cli", "simulate", "--quiet"], env=env,
                              capture_output=True, text=True)
        print(f"  whole `cablesus simulate` (20 s simulated), {label}: {time.perf_counter() - t0:.2f} s "
              f"(exit {proc.returncode})")
        if cache:  # let its background optimized build finish, so it does not slow what follows
            subprocess.run([sys.executable, "-m", "cablesus.model.build"], env={**env, "CABLESUS_BUILD": "optimized"},
                           capture_output=True)
            shutil.rmtree(cache, ignore_errors=True)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "cablesus.cli", "simulate", "--out", f"{tmp}/p.npz", "--csv",
                               f"{tmp}/p.csv", "--plots", f"{tmp}/plots", "--animate", f"{tmp}/p.gif", "--quiet"],
                              capture_output=True, text=True)
        print(f"  warm `make simulate` equivalent (npz, CSV, plots, GIF): {time.perf_counter() - t0:.2f} s "
              f"(exit {proc.returncode})")
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(f"  peak memory of a child process {peak:.0f} MiB")

    # The hand-written reference has no command derivatives, and without them the loop diverges on
    # this scenario at t = 0.04 s (docs/controller.md), so it cannot run the 10 s.  Same dynamics,
    # same integrator: the no-feedforward loop under solve_ivp DOP853 on the first 0.03 s, with the
    # NumPy right-hand side and with the compiled one.
    t_ref = 0.03
    compiled = loader.load("closed_loop_no_feedforward")

    def timed(rhs):
        t0 = time.perf_counter()
        sol = solve_ivp(rhs, (0, t_ref), sc.x0, method="DOP853", rtol=1e-8, atol=1e-8)
        return time.perf_counter() - t0, sol

    ref_wall, ref_sol = timed(lambda t, x: ref.full_dynamics(x, ref.controller(x, sc.p, sc.k)["u"], sc.p))
    our_wall, our_sol = min((timed(lambda t, x: np.asarray(compiled(x, sc.p, sc.k)).ravel()) for _ in range(3)),
                            key=lambda r: r[0])
    agree = np.abs(ref_sol.y[:, -1] - our_sol.y[:, -1]).max()
    print(f"  no-feedforward loop, first {t_ref:g} s, solve_ivp DOP853: NumPy reference {ref_wall:.3f} s, "
          f"compiled RHS {our_wall:.4f} s; ratio {ref_wall / our_wall:.0f}x ({our_sol.nfev} calls); "
          f"end states agree to {agree:.1e}")


def realistic_pfl(t_sim: float):
    """examples/scenarios/realistic_hold.toml's team and start (rotors 0-5 N, 30 ms motor lag) under the
    paper's controller with the gains that keep its rotors inside their range (docs/vehicles.md, "Where it
    stands": kR 3.2, kW 0.25, k7 9, k8 6), rigid cables, for ``t_sim`` seconds."""
    from cablesus.scenario import config
    from cablesus.scenario.values import read_toml

    doc = read_toml(Path(__file__).resolve().parent.parent / "examples" / "scenarios" / "realistic_hold.toml")
    for table in ("mpc", "reference"):
        doc.pop(table, None)
    doc["controller"] = {"kind": "pfl"}
    doc["gains"] = {**doc["gains"], "kR": 3.2, "kW": 0.25, "k7": 9.0, "k8": 6.0}
    doc["simulation"] = {**doc["simulation"], "cable_model": "rigid", "t_final": t_sim}
    return config.from_document(doc)


def bench_rotors(t_sim: float = 5.0) -> None:
    """The realistic vehicle with its motor lag (``realistic_pfl``): our driver and SciPy's DOP853 on the same
    compiled ``closed_loop_rotors``, CasADi's CVODES on its serialized ``closed_loop_rotors.casadi`` (CVODES
    needs the Jacobian of a CasADi function), at the same tolerance, each final state judged against SciPy's
    DOP853 at 1e-12: issue 26's ratio with the motor lag's stiffer loop."""

    from cablesus.run import simulate

    sc = realistic_pfl(t_sim)
    tol = sc.settings.rtol
    x0 = np.concatenate([sc.x0, simulate.rotor_start(sc, sc.x0)])
    nx = sc.layouts.x.size
    f = loader.load("closed_loop_rotors")
    print(f"\nthe realistic vehicle (rotors 0-5 N, 30 ms motor lag; examples/scenarios/realistic_hold.toml's "
          f"team and start) under the paper's controller, rigid cables, {t_sim:g} s, rtol = atol = {tol:g}; "
          f"error = final rigid state vs SciPy DOP853 at 1e-12, relative to max(1, |x|):")

    def scipy_run(rtol):
        wall, n, x = scipy_dop853(f, x0, (sc.p, sc.k), t_sim, rtol)
        return wall, n, x[:nx]

    _, ref_n, ref_x = scipy_run(1e-12)
    simulate.run(sc)  # warm
    trajs = [simulate.run(sc) for _ in range(3)]
    traj = min(trajs, key=lambda r: r.wall_s)
    sat = 100.0 * simulate.signals(traj, sc)["saturated"].any(axis=1).mean()
    wall, err = traj.wall_s, _final_error(traj.x[-1, :nx], ref_x)
    sp_wall, sp_n, sp_x = min((scipy_run(tol) for _ in range(2)), key=lambda r: r[0])
    cv_wall, cv_n, cv_x = cvodes(loader.load("closed_loop_rotors", "casadi"), x0, (sc.p, sc.k), t_sim, tol)
    cv_err = _final_error(cv_x[:nx], ref_x)
    rival = min(sp_wall, cv_wall)
    print(f"  {traj.stop_reason}; rotors saturated {sat:.1f} % of the records; reference {ref_n} evaluations")
    print(f"  {'integrator':62s} {'wall s':>8s} {'evals':>8s} {'final error':>12s} {'speed-up':>9s}")
    print(f"  {'cablesus lie-dop853 (compiled driver)':62s} {wall:8.3f} {traj.n_eval:8d} {err:12.2e} "
          f"{rival / wall:8.1f}x")
    print(f"  {'SciPy solve_ivp DOP853, compiled closed_loop_rotors':62s} {sp_wall:8.3f} {sp_n:8d} "
          f"{_final_error(sp_x, ref_x):12.2e}")
    print(f"  {'CasADi cvodes (Adams, functional), closed_loop_rotors.casadi':62s} {cv_wall:8.3f} {cv_n:8d} "
          f"{cv_err:12.2e}")


def bench_sweep(n_runs: int, t_sim: float) -> None:
    """A sweep of the paper's scenario at its full horizon: per-run cost on 1 and 2 threads, and Dask."""
    from scipy.integrate import solve_ivp

    from cablesus import sweep
    from cablesus.scenario import config

    print(f"\nsweep of the paper's scenario: {n_runs} runs of {t_sim:g} s (initial r_b[0] within 1 %):")
    one = config.load(None, t_final=t_sim)
    f = loader.load("closed_loop")
    t0 = time.perf_counter()
    solve_ivp(lambda t, x: np.asarray(f(x, one.p, one.k)).ravel(), (0, t_sim), one.x0, method="DOP853",
              rtol=one.settings.rtol, atol=one.settings.atol)
    scipy_one = time.perf_counter() - t0
    print(f"  one SciPy DOP853 run (same tolerance): {scipy_one:.2f} s")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "sweep.toml"
        path.write_text(f'[sweep]\nmethod = "lhs"\nsamples = {n_runs}\nseed = 1\nt_final = {t_sim}\nbatch = 8\n'
                        '[[sweep.vary]]\nkey = "initial.r_b[0]"\nlow = 0.99\nhigh = 1.01\n')
        spec = sweep.load_spec(path)
        cases = (("in-process, 1 thread", {"threads": 1}), ("in-process, 2 threads", {"threads": 2}),
                 ("local Dask, 2 workers", {"local_workers": 2}))
        for label, kw in cases:
            out = Path(tmp) / label.replace(" ", "_").replace(",", "")
            info = sweep.run_sweep(spec, out, progress=False, **kw)
            per_run = info["wall_s"] / n_runs
            print(f"  {label}: {info['wall_s']:.2f} s wall, {per_run:.3f} s per run "
                  f"= 1/{scipy_one / per_run:.1f} of one SciPy run")
            shutil.rmtree(out)


def bench_startup(runs: int = 5) -> None:
    """A warm ``cablesus simulate --t-final 0.01`` beside a bare ``python -c "import numpy, casadi"``.

    Medians of ``runs`` fresh processes each, interleaved, after one untimed run of each (warm: the
    compiled libraries and the OS file cache are in place).  The processes byte-compile cablesus into a
    temporary folder (PYTHONPYCACHEPREFIX), as an installed package is, even where PYTHONDONTWRITEBYTECODE
    is set.  Goal: the whole run within 1.5 x the bare imports.
    """
    script = Path(sys.executable).parent / "cablesus"
    cli = [str(script)] if script.is_file() else [sys.executable, "-m", "cablesus.cli"]
    with tempfile.TemporaryDirectory() as tmp:
        env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
        env["PYTHONPYCACHEPREFIX"] = str(Path(tmp) / "pycache")
        commands = {"import numpy, casadi": [sys.executable, "-c", "import numpy, casadi"],
                    "cablesus simulate --t-final 0.01": [*cli, "simulate", "--t-final", "0.01", "--quiet",
                                                         "--out", str(Path(tmp) / "run.npz")]}
        times: dict[str, list[float]] = {name: [] for name in commands}
        for rep in range(runs + 1):
            for name, cmd in commands.items():
                t0 = time.perf_counter()
                subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                if rep:  # the first of each is the warm-up
                    times[name].append(time.perf_counter() - t0)
    bare, whole = (statistics.median(times[name]) for name in commands)
    print(f"\nstart-up (median of {runs} warm processes each, interleaved):")
    for name in commands:
        print(f"  {name:34s} {statistics.median(times[name]):6.3f} s   "
              f"(runs: {', '.join(f'{t:.3f}' for t in times[name])})")
    print(f"  ratio {whole / bare:.2f} (goal <= 1.5)")


def bench_mpc(ipopt_samples: int = 25, runs: int = 3) -> None:
    """The predictive controller on examples/scenarios/hold.toml (the paper's plate and ball, slack cables,
    20 s at 50 Hz): a new process's first sample (median of ``runs`` warm processes; goal <= 1.5 s), solve
    times, the whole warm run, and ipopt solving the same OCP to convergence at states of that run (every
    k-th sample), as the baseline a user would pick instead."""
    from pathlib import Path

    from cablesus.mpc import planner
    from cablesus.run import simulate
    from cablesus.scenario import config

    path = Path(__file__).resolve().parent.parent / "examples" / "scenarios" / "hold.toml"
    script = Path(sys.executable).parent / "cablesus"
    cli = [str(script)] if script.is_file() else [sys.executable, "-m", "cablesus.cli"]
    first = []
    with tempfile.TemporaryDirectory() as tmp:  # the working folder: it stays empty
        for rep in range(runs + 1):  # the first warms the caches (the planner's library, the OS file cache)
            t0 = time.perf_counter()
            subprocess.run([*cli, "simulate", str(path), "--t-final", "0.02", "--quiet"], cwd=tmp, check=True,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            if rep:
                first.append(time.perf_counter() - t0)
        left = os.listdir(tmp)
    print(f"\nMPC: a new process running one 0.02 s sample of {path.name} (warm cache): median "
          f"{statistics.median(first):.2f} s wall (runs: {', '.join(f'{t:.2f}' for t in first)}; goal <= 1.5 s); "
          f"left in the working folder: {left or 'nothing'}")
    sc = config.load(path)
    t = time.perf_counter()
    planner.Planner(sc)  # builds both RTIs (the OCP and its fallback without the clearance constraint)
    build = time.perf_counter() - t
    t = time.perf_counter()
    traj = simulate.run(sc)
    wall = time.perf_counter() - t
    st = traj.mpc.solve_time * 1e3
    print(f"MPC (RTI, HPIPM) on {path.name}: {sc.settings.t_final:g} s at {sc.control.mpc.rate:g} Hz, "
          f"{sc.settings.cable_model} cables; build {build:.2f} s (once per process)")
    print(f"  solve: median {np.median(st):.2f} ms, 99th percentile {np.percentile(st, 99):.2f} ms, "
          f"max {st.max():.2f} ms over {len(st)} samples; QP iterations median {np.median(traj.mpc.iterations):.0f}")
    print(f"  whole run (warm): {wall:.2f} s wall, of which solves {st.sum() / 1e3:.2f} s and the compiled driver "
          f"{traj.wall_s:.2f} s ({len(st)} restarts); complete: {traj.complete}")
    # ipopt to convergence on the same OCP, at every k-th sample's state of this run
    from cablesus.mpc.ipopt import build_ipopt

    rti = planner.solver(sc)[0]
    ipopt = build_ipopt(rti.ocp)
    lay = sc.layouts
    idx = np.linspace(0, len(traj.mpc.t) - 1, ipopt_samples).astype(int)
    times, iters = [], []
    for j in idx:
        tj = traj.mpc.t[j]
        row = int(np.argmin(np.abs(traj.t - tj)))
        x_bp = traj.x[row, :lay.x_bp.size]
        ref = planner.reference_nodes(sc, tj + rti.ocp.settings.dt_node * np.arange(rti.ocp.settings.nodes + 1))
        X, W = rti.initial_guess(x_bp)
        t = time.perf_counter()
        res = ipopt.solve(x_bp, sc.p, ref, X, W)
        times.append(time.perf_counter() - t)
        iters.append(res.iterations)
    ip = np.array(times) * 1e3
    print(f"  ipopt to convergence, same OCP, {len(idx)} states of this run: median {np.median(ip):.1f} ms "
          f"({np.median(iters):.0f} iterations), max {ip.max():.1f} ms")
    print(f"  ratio ipopt / RTI per solve (medians): {np.median(ip) / np.median(st):.0f}x; a 20 s run with "
          f"ipopt would spend about {np.median(ip) * len(st) / 1e3:.0f} s in solves against {st.sum() / 1e3:.2f} s")


def bench_thrust(runs: int = 2) -> None:
    """The predictive controller's thrust model on examples/scenarios/realistic_recover.toml (the realistic team
    levelling a tilted, spinning plate, slack cables, 12 s at 50 Hz): the solve times and where a sample's time
    goes (the QP assembly, the QP), the compiled driver, the whole warm run (median of ``runs``)."""
    from pathlib import Path

    from cablesus.mpc import planner
    from cablesus.run import simulate
    from cablesus.scenario import config

    path = Path(__file__).resolve().parent.parent / "examples" / "scenarios" / "realistic_recover.toml"
    sc = config.load(path)
    planner.solver(sc)  # built (and its linearization compiled) outside the timed runs
    walls, trajs = [], []
    for _ in range(runs):
        t = time.perf_counter()
        trajs.append(simulate.run(sc))
        walls.append(time.perf_counter() - t)
    traj = trajs[-1]
    st = traj.mpc.solve_time[1:] * 1e3
    rti = planner.solver(sc)[0]
    lay, o = sc.layouts, rti.ocp
    from cablesus.mpc.thrust import hover_thrust, plan_start

    x_plan = plan_start(sc.n, traj.x[len(traj.t) // 2][:lay.x.size], hover_thrust(sc.n, sc.p))
    ref = np.zeros((9, o.settings.nodes + 1))
    X, W = rti.initial_guess(x_plan)
    for _ in range(3):
        r = rti.step(x_plan, sc.p, ref, X, W, shift=0.0)
        X, W = r.X, r.W
    free = np.zeros(o.layout.tangent_size)
    prep = []
    for _ in range(20):
        t = time.perf_counter()
        H, g, A, lba, uba, lbx, ubx, _, _ = rti.prepare(x_plan, sc.p, ref, X, W, 0.0, free, 1.0)
        prep.append(time.perf_counter() - t)
    qp = []
    for _ in range(20):
        t = time.perf_counter()
        rti.qp(h=H, g=g, a=A, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
        qp.append(time.perf_counter() - t)
    print(f"\nMPC, thrust model (RTI, HPIPM) on {path.name}: {sc.settings.t_final:g} s at {sc.control.mpc.rate:g} Hz, "
          f"{sc.settings.cable_model} cables, nx {o.layout.tangent_size} (local) + nw {o.nw} per node, "
          f"{o.settings.nodes} nodes")
    print(f"  solve: median {np.median(st):.2f} ms, 99th percentile {np.percentile(st, 99):.2f} ms, "
          f"max {st.max():.2f} ms over {len(st)} samples (the first left out); QP iterations median "
          f"{np.median(traj.mpc.iterations):.0f}")
    print(f"  a sample at mid-run: QP assembly {np.median(prep) * 1e3:.2f} ms, QP {np.median(qp) * 1e3:.2f} ms "
          f"({rti.qp.stats().get('iter_count')} iterations)")
    print(f"  whole run (warm): {statistics.median(walls):.2f} s wall (runs: {', '.join(f'{w:.2f}' for w in walls)}), "
          f"the compiled driver {traj.wall_s:.2f} s; complete: {traj.complete}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20000, help="evaluations per batch")
    ap.add_argument("--only", choices=["startup", "functions", "levels", "simulation", "rotors", "sweep", "mpc",
                                       "thrust"],
                    help="run one part")
    ap.add_argument("--startup-runs", type=int, default=5, help="processes per command in the start-up benchmark")
    ap.add_argument("--sweep-runs", type=int, default=16, help="runs in the sweep benchmark")
    ap.add_argument("--sweep-t", type=float, default=10.0, help="simulated seconds per sweep run")
    args = ap.parse_args(argv)
    if args.only in (None, "startup"):
        bench_startup(args.startup_runs)
    if args.only in (None, "functions"):
        bench_plant(args.n)
    if args.only in (None, "levels"):
        bench_levels()
    if args.only in (None, "simulation"):
        bench_simulation()
    if args.only in (None, "rotors"):
        bench_rotors()
    if args.only in (None, "sweep"):
        bench_sweep(args.sweep_runs, args.sweep_t)
    if args.only in (None, "mpc"):
        bench_mpc()
    if args.only in (None, "thrust"):
        bench_thrust()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
