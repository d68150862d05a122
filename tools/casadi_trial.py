"""Which CasADi releases load ``generated/``: the experiment behind ``RUNTIME_CASADI`` (docs/toolchain.md).

``python tools/casadi_trial.py 3.7.2 3.8.0 ... [--generated DIR] [--work DIR]``
makes a fresh venv per CasADi version, and in it loads every committed
``.casadi`` file, calls the compiled generated C through ``casadi.external``
and compares both with the values of the pinned CasADi
(``derive/toolchain.py`` ``PINS``).  It prints the table of docs/toolchain.md.

Only the standard library is imported at module level: the trial runs this
file by path inside venvs that hold nothing but CasADi and NumPy.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def pinned_casadi() -> str:
    """The pinned CasADi, read from derive/toolchain.py (imported only outside the trial venvs)."""
    sys.path.insert(0, str(ROOT))
    from derive.toolchain import PINS

    return PINS["casadi"]


def c_units(manifest: dict) -> list[str]:
    """The C files of generated/ (relative paths) that the manifest names."""
    units = manifest.get("c_units")
    if isinstance(units, dict):  # {unit: {"source": "c/cablesus_<unit>.c", ...}}
        return [info["source"] for info in units.values()]
    if isinstance(manifest.get("c_source"), str):  # one file (generated/ before the C units)
        return [manifest["c_source"]]
    raise KeyError("the manifest names no C source")


def _inputs(manifest: dict) -> dict[str, list]:
    """Deterministic inputs per function, away from the singular corners (all entries in [0.5, 1.5])."""
    import numpy as np

    rng = np.random.default_rng(20240611)
    return {name: [rng.uniform(0.5, 1.5, size=tuple(i["shape"])).tolist() for i in fn["inputs"]]
            for name, fn in manifest["functions"].items()}


def _evaluate(f, args) -> list:
    import numpy as np

    return [np.asarray(o, dtype=float).tolist() for o in f.call([np.asarray(a, dtype=float) for a in args])]


def _check(gen: Path, lib: Path | None, ref_path: Path | None, out: Path) -> None:
    """Run inside a trial venv: load, call and compare; write a JSON report."""
    import casadi as ca
    import numpy as np

    man = json.loads((gen / "manifest.json").read_text())
    inputs = _inputs(man)
    ref = json.loads(ref_path.read_text()) if ref_path else None
    report: dict = {"casadi": ca.__version__, "numpy": np.__version__, "load": {}, "external": {}}
    values = {}

    def compare(key, vals):
        if ref is None:
            return "ok"
        err = max(float(np.nanmax(np.abs(np.asarray(a) - np.asarray(b)), initial=0.0))
                  for a, b in zip(vals, ref[key], strict=True))
        same_nan = all(np.array_equal(np.isnan(a), np.isnan(b)) for a, b in zip(vals, ref[key], strict=True))
        scale = max(1.0, *(float(np.nanmax(np.abs(np.asarray(b)), initial=0.0)) for b in ref[key]))
        return "ok" if same_nan and err <= 1e-12 * scale else f"differs by {err:.3g}"

    for name, fn in man["functions"].items():
        try:
            f = ca.Function.load(str(gen / fn["file"]))
            vals = _evaluate(f, inputs[name])
            values[f"load:{name}"] = vals
            report["load"][name] = compare(f"load:{name}", vals)
        except Exception as exc:  # noqa: BLE001 - any failure is the finding
            report["load"][name] = "fails: " + (str(exc).strip().splitlines() or ["?"])[-1][:200]
        if lib is not None and fn.get("in_c", True):
            try:
                vals = _evaluate(ca.external(name, str(lib)), inputs[name])
                values[f"load:{name}"] = values.get(f"load:{name}", vals)
                report["external"][name] = compare(f"load:{name}", vals)
            except Exception as exc:  # noqa: BLE001
                report["external"][name] = "fails: " + (str(exc).strip().splitlines() or ["?"])[-1][:200]
    if ref is None:
        report["values"] = values
    out.write_text(json.dumps(report, indent=1))


def compile_c(gen: Path, lib: Path, cc: str = "gcc", opt: str = "-O0") -> float:
    """Compile every C unit of ``gen`` into one shared library; the seconds it took."""
    man = json.loads((gen / "manifest.json").read_text())
    t0 = time.perf_counter()
    subprocess.run([cc, opt, "-fPIC", "-shared", "-std=c99", *(str(gen / u) for u in c_units(man)),
                    "-o", str(lib), "-lm"], check=True)
    return time.perf_counter() - t0


def trial(versions: list[str], gen: Path, work: Path, pin: str, python: str = sys.executable) -> list[dict]:
    """One fresh venv per CasADi version: install it, load and call generated/, compare with ``pin``."""
    work.mkdir(parents=True, exist_ok=True)
    lib = work / "libgenerated.so"
    if not lib.exists():
        took = compile_c(gen, lib)
        print(f"compiled {', '.join(c_units(json.loads((gen / 'manifest.json').read_text())))} "
              f"with gcc -O0 in {took:.0f} s", flush=True)
    ref = work / "reference.json"
    order = sorted(set(versions) | {pin}, key=lambda v: v != pin)
    results = []
    for version in order:
        env_dir = work / f"venv-casadi-{version}"
        row = {"casadi": version}
        if not (env_dir / "bin" / "python").exists():
            subprocess.run([python, "-m", "venv", str(env_dir)], check=True)
        pip = [str(env_dir / "bin" / "python"), "-m", "pip", "install", "--quiet", "--disable-pip-version-check"]
        env = {k: v for k, v in os.environ.items() if not k.startswith("PIP_CONSTRAINT")}
        proc = subprocess.run([*pip, f"casadi=={version}", "numpy"], capture_output=True, text=True, env=env)
        if proc.returncode == 0:
            probe = subprocess.run([str(env_dir / "bin" / "python"), "-c", "import casadi"],
                                   capture_output=True, text=True)
            if probe.returncode != 0:  # built against NumPy 1
                proc = subprocess.run([*pip, "numpy<2"], capture_output=True, text=True, env=env)
        if proc.returncode != 0:
            row["install"] = "fails: " + (proc.stderr.strip().splitlines() or ["?"])[-1][:200]
            results.append(row)
            continue
        out = work / f"report-{version}.json"
        args = [str(env_dir / "bin" / "python"), str(Path(__file__).resolve()), "_check", str(gen), str(lib),
                str(out)]
        if version != pin:
            args.append(str(ref))
        proc = subprocess.run(args, capture_output=True, text=True)
        if proc.returncode != 0:
            row["check"] = "fails: " + (proc.stderr.strip().splitlines() or ["?"])[-1][:200]
            results.append(row)
            continue
        report = json.loads(out.read_text())
        if version == pin:
            ref.write_text(json.dumps({k: v for k, v in report.pop("values").items()}))
        row.update(report)
        results.append(row)
        print(summary_line(row), flush=True)
    return results


def summary_line(row: dict) -> str:
    if "install" in row or "check" in row:
        return f"casadi {row['casadi']}: {row.get('install') or row.get('check')}"
    parts = []
    for kind in ("load", "external"):
        res = row.get(kind, {})
        bad = {k: v for k, v in res.items() if v != "ok"}
        parts.append(f"{kind}: {len(res) - len(bad)}/{len(res)} ok"
                     + (f" ({'; '.join(f'{k}: {v}' for k, v in list(bad.items())[:2])})" if bad else ""))
    return f"casadi {row['casadi']} (numpy {row.get('numpy')}): " + ", ".join(parts)


def table_row(row: dict, pin: str) -> str:
    """One line of the docs/toolchain.md table."""
    if "install" in row or "check" in row:
        return f"| {row['casadi']} | {row.get('install') or row.get('check')} | |"
    cells = []
    for kind in ("load", "external"):
        res = row.get(kind, {})
        bad = sorted({v for v in res.values() if v != "ok"})
        ok = len(res) - sum(v != "ok" for v in res.values())
        cells.append(("yes" if not bad else "no") + f", {ok}/{len(res)} equal to {pin}"
                     + (f": {bad[0]}" if bad else ""))
    return f"| {row['casadi']} | {cells[0]} | {cells[1]} |"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "_check":  # inside a trial venv
        gen, lib, out, *ref = argv[1:]
        _check(Path(gen), Path(lib) if lib != "-" else None, Path(ref[0]) if ref else None, Path(out))
        return 0
    ap = argparse.ArgumentParser(prog="python tools/casadi_trial.py", description=__doc__.splitlines()[0])
    ap.add_argument("versions", nargs="+")
    ap.add_argument("--generated", type=Path, default=ROOT / "generated")
    ap.add_argument("--work", type=Path, default=None, help="folder for the venvs (default: a temporary one)")
    args = ap.parse_args(argv)
    pin = pinned_casadi()
    work = args.work or Path(tempfile.mkdtemp(prefix="cablesus-trial-"))
    results = trial(args.versions, args.generated.resolve(), work, pin)
    (work / "results.json").write_text(json.dumps(results, indent=1))
    print("\n| CasADi | loads the .casadi files | calls the compiled C (casadi.external) |\n|---|---|---|")
    for row in sorted(results, key=lambda r: [int(x) for x in re.findall(r"\d+", r["casadi"])]):
        print(table_row(row, pin))
    print(f"(details: {work / 'results.json'})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
