"""The ``cablesus`` command line: config, simulate, sweep, linearize, info.

Bad input gets one line naming the key and the reason, exit status 2, and no
output file.  A run that diverges or meets a singular command stops cleanly,
writes what it has (marked partial) and exits with status 1.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from cablesus.model import artifacts, loader
from cablesus.run import integrators
from cablesus.scenario import config, values


class UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2, no usage dump
        raise UsageError(message)


def _info(args: argparse.Namespace) -> int:
    man = artifacts.manifest()
    print(f"generated/ from derivation sources {man['sources_sha256'][:16]}… "
          f"(CasADi {man['tools']['casadi']}, SymPy {man['tools']['sympy']})")
    for name, fn in man["functions"].items():
        ins = ", ".join(f"{i['name']}[{i['shape'][0]}x{i['shape'][1]}]" for i in fn["inputs"])
        outs = ", ".join(f"{o['name']}[{o['shape'][0]}x{o['shape'][1]}]" for o in fn["outputs"])
        print(f"  {name}({ins}) -> {outs}   {fn['n_instructions']} instructions")
        print(f"      {fn['doc']}")
    st = loader.status()
    print(f"compiler: {st['compiler'] or 'none found'}; build mode: {st['build_mode']}")
    for unit, info in st["units"].items():
        print(f"C unit {unit} ({info['source']}, matches manifest: {'yes' if info['matches_manifest'] else 'NO'})")
        for level, lib in info["levels"].items():
            built = "built and verified" if lib["built_and_verified"] else "not built yet"
            print(f"  {level}: {lib['library']} ({built})")
    if "casadi_installed" in st:
        print(f"CasADi installed {st['casadi_installed']}, generated/ written by {st.get('casadi_wrote_generated')}")
    return 0


def _config(args: argparse.Namespace) -> int:
    sys.stdout.write(config.default_toml())
    return 0


def _check_writable(key: str, path: Path) -> None:
    """The first existing ancestor of ``path``'s folder must be a writable folder."""
    import os

    parent = path.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise values.ScenarioError(key, f"{path}: {parent} is not a folder")
    if not os.access(parent, os.W_OK):
        raise values.ScenarioError(key, f"{path}: {parent} is not writable")


def _check_paths(args: argparse.Namespace) -> None:
    if args.t_final is not None and not (np.isfinite(args.t_final) and args.t_final > 0):
        raise values.ScenarioError("--t-final", f"must be > 0, got {args.t_final:g}")
    if args.animate is not None and Path(args.animate).suffix not in (".gif", ".mp4"):
        raise values.ScenarioError("--animate", f"{args.animate}: the file must end in .gif or .mp4")
    if args.animate is not None and Path(args.animate).suffix == ".mp4":
        import shutil

        if shutil.which("ffmpeg") is None:
            raise values.ScenarioError("--animate", "MP4 needs ffmpeg, which is not installed (use a .gif)")
    for opt in ("out", "csv", "animate", "plots", "html"):
        val = getattr(args, opt)
        if val is None:
            continue
        if opt != "plots" and Path(val).is_dir():
            raise values.ScenarioError(f"--{opt}", f"{val} is a folder, not a file")
        _check_writable(f"--{opt}", Path(val))
    if args.plots is not None and Path(args.plots).exists() and not Path(args.plots).is_dir():
        raise values.ScenarioError("--plots", f"{args.plots} exists and is not a folder")


def _simulate(args: argparse.Namespace) -> int:
    t_start = time.perf_counter()
    _check_paths(args)
    # command-line overrides are scenario values: the same checks, the same one-line refusals
    overrides = {key: value for key, value in (("simulation.t_final", args.t_final),
                                               ("simulation.integrator", args.integrator)) if value is not None}
    sc = config.load(args.scenario, overrides=overrides)
    from cablesus.output.outputs import atomic_write_bytes, csv_bytes, npz_bytes
    from cablesus.run import simulate

    bar = None
    progress = None
    if not args.quiet:
        from tqdm import tqdm

        bar = tqdm(total=sc.settings.t_final, unit="s sim", delay=0.5, file=sys.stderr,
                   bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} s simulated [{elapsed}<{remaining}]")

        def progress(t: float) -> None:
            bar.update(max(0.0, min(t, sc.settings.t_final) - bar.n))

    traj = simulate.run(sc, progress=progress)
    if bar is not None:
        bar.close()
    sig = simulate.signals(traj, sc)
    gif = None
    if args.animate and Path(args.animate).suffix == ".gif":
        # GIF frames render in worker processes: start them first, write the rest meanwhile
        from concurrent.futures import ThreadPoolExecutor

        from cablesus.output.animate import animate

        pool = ThreadPoolExecutor(1)
        gif = pool.submit(animate, Path(args.animate), traj.t, traj.x, sc.p, cables=traj.cables)
        pool.shutdown(wait=False)
    if args.out:
        atomic_write_bytes(Path(args.out), npz_bytes(traj, sig, sc))
    if args.html:
        from cablesus.output.outputs import run_arrays
        from cablesus.output.view import write_html

        write_html(Path(args.html), run_arrays(traj, sig, sc))
    if args.csv:
        atomic_write_bytes(Path(args.csv), csv_bytes(traj, sig))
    if args.plots:
        from cablesus.output.plots import write_plots

        write_plots(Path(args.plots), traj.t, traj.x, sig, traj.mpc, traj.reference, p=sc.p)
    if gif is not None:
        gif.result()
    elif args.animate:
        from cablesus.output.animate import animate

        animate(Path(args.animate), traj.t, traj.x, sc.p, cables=traj.cables)
    for e in traj.events:
        print(f"event: {e.message}")
    from cablesus.output.report import run_summary

    for line in run_summary(traj, sig, sc, time.perf_counter() - t_start):
        print(line)
    written = [str(v) for v in (args.out, args.csv, args.plots, args.animate, args.html) if v]
    if written:
        print("wrote " + ", ".join(written) + (" (partial trajectory)" if not traj.complete else ""))
    return 0 if traj.complete else 1


def _linearize(args: argparse.Namespace) -> int:
    if args.out is not None and Path(args.out).suffix != ".npz":
        raise values.ScenarioError("--out", f"{args.out}: the file must end in .npz")
    sc = config.load(args.scenario)
    from cablesus.output.outputs import atomic_write_bytes
    from cablesus.run import linearize

    lin = linearize.linearize(sc)
    for line in linearize.report(lin, sc, args.scenario or "the default scenario"):
        print(line)
    if args.matrices:
        with np.printoptions(precision=6, linewidth=200, threshold=10**6, suppress=True):
            for name, M in (("A", lin.A), ("B", lin.B), ("A_cl", lin.A_cl)):
                print(f"{name} =\n{M}")
    if args.out:
        atomic_write_bytes(Path(args.out), linearize.npz_bytes(lin, sc))
        print(f"wrote {args.out}")
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from cablesus import sweep

    spec = sweep.load_spec(args.sweep)
    if args.local_workers is not None and args.local_workers < 1:
        raise values.ScenarioError("--local-workers", f"must be >= 1, got {args.local_workers}")
    out = Path(args.out) if args.out else Path(args.sweep).with_suffix("").with_name(Path(args.sweep).stem + "_results")
    if out.exists() and not out.is_dir():
        raise values.ScenarioError("--out", f"{out} exists and is not a folder")
    if args.threads is not None and args.threads < 1:
        raise values.ScenarioError("--threads", f"must be >= 1, got {args.threads}")
    info = sweep.run_sweep(spec, out, scheduler=args.scheduler, local_workers=args.local_workers or 0,
                           progress=not args.quiet, threads=args.threads)
    t = sweep.read_results(out)
    counts = {s: t["status"].count(s) for s in sorted(set(t["status"]))}
    print(f"{info['runs']} runs ({info['new']} new, {info['runs'] - info['new']} resumed from {out / 'runs'}) "
          f"in {info['wall_s']:.2f} s: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    if args.plots:
        from cablesus.output.plots import write_sweep_plots

        write_sweep_plots(Path(args.plots), t, spec.plot)
        print(f"wrote {args.plots}")
    return 0


def _view(args: argparse.Namespace) -> int:
    from cablesus.output.view import read_run, write_html

    run = Path(args.run)
    out = Path(args.out) if args.out else run.with_suffix(".html")
    if out.is_dir():
        raise UsageError(f"--out: {out} is a folder, not a file")
    write_html(out, read_run(run))
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB)")
    return 0


def _generate(args: argparse.Namespace) -> int:
    try:
        from derive import generate
    except ImportError:
        raise UsageError("generate needs SymPy: pip install 'cablesus[derive]'") from None
    out = Path(args.out or f"generated_n{args.quadrotors}")
    problem = generate.target_problem(out, args.quadrotors, artifacts.generated_dir(), regenerating=False)
    if problem:
        raise UsageError(problem)
    t0 = time.perf_counter()
    manifest = generate.regenerate(out, args.quadrotors)
    count = {name: info["n_instructions"] for name, info in manifest["functions"].items()}
    print(f"wrote the family for N = {args.quadrotors} to {out} in {time.perf_counter() - t0:.1f} s "
          f"(closed_loop_signals {count['closed_loop_signals']} instructions, full_dynamics "
          f"{count['full_dynamics']})")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = _Parser(prog="cablesus", description="ball on a plate slung from N quadrotors: simulation toolchain")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sub.add_parser("info", help="generated functions and the compiled library").set_defaults(func=_info)
    sub.add_parser("config", help="print the default scenario (the paper's simulation)").set_defaults(func=_config)
    gen = sub.add_parser("generate", help="derive and write the generated family for N quadrotors")
    gen.add_argument("--quadrotors", type=int, default=3, help="N >= 3 (default 3, the paper's)")
    gen.add_argument("--out", help="target folder (default generated_n<N>); same names and C API as generated/")
    gen.set_defaults(func=_generate)
    lin = sub.add_parser("linearize", help="A, B and closed-loop eigenvalues at the hover equilibrium")
    lin.add_argument("scenario", nargs="?", help="scenario TOML (default: the paper's simulation)")
    lin.add_argument("--out", help="write x, u, A, B, A_cl, T, eig to this .npz")
    lin.add_argument("--matrices", action="store_true", help="also print A, B and A_cl in full")
    lin.set_defaults(func=_linearize)
    sw = sub.add_parser("sweep", help="Monte-Carlo / grid / mismatch studies, streamed to Parquet")
    sw.add_argument("sweep", help="sweep TOML (docs/sweeps.md)")
    sw.add_argument("--out", help="results folder (default: <sweep>_results); rerun to resume")
    sw.add_argument("--scheduler", help="address of a Dask distributed scheduler")
    sw.add_argument("--local-workers", type=int, help="run on a local Dask cluster with N workers")
    sw.add_argument("--threads", type=int, help="threads for in-process batches (default: every core)")
    sw.add_argument("--plots", help="folder for the convergence map and histograms")
    sw.add_argument("--quiet", action="store_true", help="no progress bar")
    sw.set_defaults(func=_sweep)
    vw = sub.add_parser("view", help="write the interactive 3-D viewer of a trajectory file (.npz) as HTML")
    vw.add_argument("run", help="trajectory file written by simulate --out")
    vw.add_argument("--out", help="HTML file (default: the run's name with .html)")
    vw.set_defaults(func=_view)
    sim = sub.add_parser("simulate", help="run a scenario")
    sim.add_argument("scenario", nargs="?", help="scenario TOML (default: the paper's simulation)")
    sim.add_argument("--t-final", type=float, help="override simulation.t_final [s]")
    sim.add_argument("--out", help="trajectory file (.npz)")
    sim.add_argument("--csv", help="trajectory as CSV")
    sim.add_argument("--plots", help="folder for the PNG figures")
    sim.add_argument("--animate", help="animation file (.gif, or .mp4 with ffmpeg)")
    sim.add_argument("--html", help="interactive 3-D viewer, one self-contained HTML file (docs/viewer.md)")
    sim.add_argument("--integrator", choices=integrators.ALL, help="override simulation.integrator")
    sim.add_argument("--quiet", action="store_true", help="no progress bar")
    sim.set_defaults(func=_simulate)
    try:
        args = ap.parse_args(argv)
        return args.func(args)
    # one line and exit 2 for every refusal: bad usage, a bad scenario (ScenarioError is a ValueError),
    # a bad output option (ValueError), a generated family or library that cannot be had
    except (UsageError, ValueError, loader.LoaderError, _family_error()) as exc:
        print(f"cablesus: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # e.g. the disk filled up while writing an output
        print(f"cablesus: error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("cablesus: interrupted", file=sys.stderr)
        return 130


def _family_error() -> type[Exception]:
    from cablesus.model.family import FamilyError

    return FamilyError


if __name__ == "__main__":
    raise SystemExit(main())
