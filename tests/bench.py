"""make bench: compiled vs serialized vs NumPy reference, measured in one run.

    python -m tests.bench [--n N]

Batched evaluations go through ``Function.map`` with CasADi DM inputs
converted once, so the figure is the function's own cost, not Python's.
"""

from __future__ import annotations

import argparse
import platform
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

from cablesus import loader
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
    vals.update(kR=rng.uniform(0.5, 5.0), kW=rng.uniform(0.5, 3.0), eps=rng.uniform(0.05, 0.5), z_d=1.0)
    return K.pack(vals)


def per_eval_us(f: ca.Function, args: list[np.ndarray], n: int, repeat: int = 5) -> float:
    fm = f.map(n, "serial")
    dms = [ca.DM(np.asarray(a)[:, :n]) for a in args]
    fm(*dms)
    return _best(lambda: fm(*dms), repeat) / n * 1e6


CBENCH = Path(__file__).resolve().parent / "cbench" / "bench.c"


def c_loop_ns(names: list[str], problems: list[tuple[np.ndarray, ...]], args_of: dict, n_eval: int = 400000,
              defines: tuple[str, ...] = ()) -> dict[str, float]:
    """ns per call of each generated function in a plain C loop (gcc -O3, no Python)."""
    cc = shutil.which("gcc")
    if cc is None:
        return {}
    src = loader.generated_dir() / loader.manifest()["c_source"]
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        exe = Path(tmp) / "bench"
        subprocess.run([cc, "-O3", "-std=c99", *[f"-D{d}" for d in defines], f"-I{src.parent}", str(CBENCH),
                        str(src), "-lm", "-o", str(exe)], check=True)
        for name in names:
            sets = [np.concatenate([np.ravel(a) for a in args_of[name](*pr)]) for pr in problems]
            text = f"{len(sets)}\n" + "\n".join(" ".join(repr(float(v)) for v in s) for s in sets)
            run = subprocess.run([str(exe), name, str(n_eval)], input=text, capture_output=True, text=True,
                                 check=True)
            out[name] = float(run.stdout.split()[0])
    return out


def bench_plant(n: int) -> None:
    rng = np.random.default_rng(0)
    problems = [(*samples.problem(s), _gains(rng)) for s in range(64)]
    cols = [np.tile(np.stack([pr[j] for pr in problems], axis=1), (1, n // 64 + 1))[:, :n] for j in range(4)]
    man = loader.manifest()["functions"]
    print(f"machine: {platform.machine()}, {platform.processor() or 'cpu'}; batch of {n} evaluations")
    args_of = {"full_dynamics": lambda x, u, p, k: (x, u, p), "cable_tension": lambda x, u, p, k: (x, u, p),
               "energy": lambda x, u, p, k: (x, p), "ball_plate_blocks": lambda x, u, p, k: (x[:22], p),
               "controller": lambda x, u, p, k: (x, p, k), "closed_loop": lambda x, u, p, k: (x, p, k),
               "closed_loop_no_feedforward": lambda x, u, p, k: (x, p, k)}
    c_ns = c_loop_ns(list(args_of), problems, args_of)
    print("compiled = generated C (gcc -O3) batched through Function.map; C loop = the same code "
          "called from a plain C loop")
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


def bench_simulation(t_sim: float = 10.0) -> None:
    """The paper's scenario: compiled runtime vs the NumPy reference closed loop under solve_ivp."""
    import resource
    import sys

    from scipy.integrate import solve_ivp

    from cablesus import config, simulate

    print(f"\nsimulation of the paper's scenario, {t_sim:g} s simulated (one process, one core):")
    sc = config.load(None, t_final=t_sim)
    simulate.run(sc)  # warm: library loaded, caches filled
    runs = [simulate.run(sc) for _ in range(3)]
    best = min(r.wall_s for r in runs)
    print(f"  runtime, default (adaptive RKMK4 at rtol=atol={sc.settings.rtol:g}): {best:.3f} s wall, "
          f"real-time factor {t_sim / best:.3g}, {runs[0].n_steps} RKMK4 steps (4 closed_loop calls each)")
    ch = np.array(runs[0].chunks)
    for a, b in ((0, 0.25), (0.25, 1), (1, 3), (3, t_sim)):
        sel = (ch[:, 0] >= a) & (ch[:, 0] < b)
        if sel.any():
            print(f"    t in [{a:g}, {b:g}) s: step {ch[sel, 1].min():.2e}..{ch[sel, 1].max():.2e} s, "
                  f"{3 * 50 * sel.sum()} steps")
    fixed = config.load(None, t_final=t_sim)
    fixed.settings.dt = 5e-3
    traj = simulate.run(fixed, "rkmk4-fixed")
    print(f"  runtime, fixed RKMK4 at dt = 5 ms (stability limit of the attitude loop; not accurate "
          f"here): {traj.wall_s:.3f} s wall, real-time factor {traj.t[-1] / traj.wall_s:.3g}, "
          f"{'complete' if traj.complete else traj.stop_reason}")

    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "cablesus.cli", "simulate", "--t-final", f"{t_sim:g}",
                           "--quiet"], capture_output=True, text=True)
    whole = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(f"  whole `cablesus simulate --t-final {t_sim:g}` process (no plots): {whole:.2f} s "
          f"(exit {proc.returncode}), peak memory {peak:.0f} MiB")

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
    print(f"  no-feedforward loop, first {t_ref:g} s, solve_ivp DOP853: NumPy reference {ref_wall:.3f} s "
          f"(real-time factor {t_ref / ref_wall:.3g}), compiled RHS {our_wall:.4f} s (real-time factor "
          f"{t_ref / our_wall:.3g}); ratio {ref_wall / our_wall:.0f}x (Python-bound: {our_sol.nfev} calls); "
          f"end states agree to {agree:.1e}")
    print(f"  peak memory of this process {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


def bench_sweep(n_runs: int, t_sim: float) -> None:
    """Throughput of a sweep of the paper's scenario: in-process batches and a 2-worker local Dask cluster."""
    import shutil

    from cablesus import config, simulate, sweep

    print(f"\nsweep of the paper's scenario: {n_runs} runs of {t_sim:g} s (initial r_b[0] within 1 %):")
    one = config.load(None, t_final=t_sim)
    simulate.run(one)
    single = min(simulate.run(one).wall_s for _ in range(3))
    rtf_single = t_sim / single
    print(f"  single run: {single:.3f} s wall, real-time factor {rtf_single:.3g}")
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
            rate = n_runs * t_sim / info["wall_s"]
            print(f"  {label}: {info['wall_s']:.2f} s wall, {rate:.3g} simulated s per wall s "
                  f"= {rate / rtf_single:.2f}x the single-run real-time factor")
            shutil.rmtree(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20000, help="evaluations per batch")
    ap.add_argument("--only", choices=["functions", "simulation", "sweep"], help="run one part")
    ap.add_argument("--sweep-runs", type=int, default=1000, help="runs in the sweep benchmark")
    ap.add_argument("--sweep-t", type=float, default=0.05, help="simulated seconds per sweep run")
    args = ap.parse_args(argv)
    if args.only in (None, "functions"):
        bench_plant(args.n)
    if args.only in (None, "simulation"):
        bench_simulation()
    if args.only in (None, "sweep"):
        bench_sweep(args.sweep_runs, args.sweep_t)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
