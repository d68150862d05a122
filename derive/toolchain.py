"""The generator toolchain: the exact versions that the bytes of ``generated/`` depend on.

This module is the one place in code that names them (docs/toolchain.md).
``constraints.txt`` (everything ``make`` installs) and the ``derive`` extra of
``pyproject.toml`` repeat them; ``tests/test_toolchain.py`` checks that all
three agree with each other and with ``generated/manifest.json``.

- ``python -m derive.generate`` refuses, in one line, to run with other
  versions unless it is given ``--toolchain-change`` (``make regenerate
  TOOLCHAIN_CHANGE=1``); the manifest then records the versions it ran with.
- ``tests/test_generated.py::test_generated_is_fresh`` first compares the
  installed toolchain with the pins and the manifest, so a different SymPy or
  CasADi reads as "the toolchain differs", not as "generated/ is stale".

``python -m derive.toolchain trial 3.7.2 3.8.0 ...`` repeats the experiment
that fixed the runtime's CasADi range (the table in docs/toolchain.md): in a
fresh venv per version it loads every committed ``.casadi`` file, calls the
compiled generated C through ``casadi.external`` and compares both with the
values of the pinned CasADi.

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
from importlib import metadata
from pathlib import Path

# The bytes of generated/ depend on these (CasADi serializes and writes the C;
# SymPy does the derivation; the manifest records the Python minor version).
# NumPy and SciPy do not reach generated/.
PINS = {"casadi": "3.8.2", "sympy": "1.14.0"}
PYTHON = "3.11"
# What the runtime needs: the CasADi releases that load the committed .casadi
# files and call the compiled C (found by `trial`, table in docs/toolchain.md:
# 3.8.2 writes serialization format 9, which 3.8.1 and older cannot read; the
# compiled C works through casadi.external on every release from 3.6.0).
# The upper bound is the series tried; widen it after a trial passes.
RUNTIME_CASADI = ">=3.8.2,<3.9"

ROOT = Path(__file__).resolve().parent.parent
CONSTRAINTS = ROOT / "constraints.txt"
UPGRADE_DOC = "docs/toolchain.md"
OVERRIDE_FLAG = "--toolchain-change"


def pinned() -> dict[str, str]:
    return {**PINS, "python": PYTHON}


def installed() -> dict[str, str | None]:
    """The versions of the pinned tools that this interpreter imports (None: not installed)."""
    import importlib

    have: dict[str, str | None] = {}
    for name in PINS:
        try:
            have[name] = importlib.import_module(name).__version__
        except ImportError:
            have[name] = None
    have["python"] = ".".join(map(str, sys.version_info[:2]))
    return have


def describe(tools: dict) -> str:
    """``casadi 3.8.2, sympy 1.14.0, python 3.11``."""
    return ", ".join(f"{name} {tools.get(name) or 'none'}" for name in pinned())


def differences(have: dict, want: dict | None = None) -> list[str]:
    """``['casadi 3.9.0 (pinned 3.8.2)', ...]`` for each tool whose version differs."""
    want = want or pinned()
    return [f"{name} {have.get(name) or 'not installed'} (pinned {want[name]})"
            for name in want if have.get(name) != want[name]]


def refusal(have: dict | None = None) -> str | None:
    """The one line ``derive.generate`` prints when the installed toolchain is not the pinned one."""
    diff = differences(installed() if have is None else have)
    if not diff:
        return None
    return (f"derive.generate: refusing to regenerate with {', '.join(diff)}; generated/ is pinned to "
            f"{describe(pinned())}: install the pins (make venv) or pass {OVERRIDE_FLAG} "
            f"(make regenerate TOOLCHAIN_CHANGE=1) to regenerate with this toolchain ({UPGRADE_DOC})")


def freshness_problem(manifest_tools: dict, have: dict | None = None) -> str | None:
    """Why a byte-for-byte freshness check would be meaningless here, or None.

    A toolchain other than the pins gives other bytes from the same sources:
    that is not a stale generated/.  Nor is a manifest written outside the pins
    one that the pinned toolchain should reproduce.
    """
    have = installed() if have is None else have
    diff = differences(have)
    if diff:
        return (f"the toolchain differs from the pins: installed {', '.join(diff)}; this is not a stale "
                f"generated/ (generated/ was written by {describe(manifest_tools)}): install the pins "
                f"(make venv, constraints.txt) or move generated/ to new versions as {UPGRADE_DOC} describes")
    recorded = differences(manifest_tools)
    if recorded:
        return (f"generated/manifest.json records {', '.join(recorded)}: generated/ was written outside the "
                f"pins; regenerate with the pins (make regenerate) or bump the pins ({UPGRADE_DOC})")
    return None


def read_constraints(path: Path = CONSTRAINTS) -> dict[str, str]:
    """``{normalized name: version}`` of every ``name==version`` line of a constraints file."""
    pins = {}
    for raw in path.read_text().splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        m = re.fullmatch(r"([A-Za-z0-9._-]+)(?:\[[^\]]*\])?==([^\s;]+)(?:\s*;.*)?", line)
        if not m:
            raise ValueError(f"{path}: not a name==version line: {raw!r}")
        pins[normalize(m.group(1))] = m.group(2)
    return pins


def normalize(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def environment_differences(pins: dict[str, str] | None = None) -> list[str]:
    """How this interpreter's installed distributions differ from constraints.txt (empty: exactly the pins)."""
    pins = read_constraints() if pins is None else pins
    have = {normalize(d.metadata["Name"]): d.version for d in metadata.distributions() if d.metadata["Name"]}
    out = [f"{name} {have.get(name) or 'missing'} (pinned {v})" for name, v in sorted(pins.items())
           if have.get(name) != v]
    out += [f"{name} {have[name]} (not in constraints.txt)" for name in sorted(set(have) - set(pins) - {"cablesus"})]
    return out


# -- the runtime trial: which CasADi releases load generated/ ------------------------------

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


def trial(versions: list[str], gen: Path, work: Path, python: str = sys.executable) -> list[dict]:
    """One fresh venv per CasADi version: install it, load and call generated/, compare with the pins."""
    work.mkdir(parents=True, exist_ok=True)
    lib = work / "libgenerated.so"
    if not lib.exists():
        took = compile_c(gen, lib)
        print(f"compiled {', '.join(c_units(json.loads((gen / 'manifest.json').read_text())))} "
              f"with gcc -O0 in {took:.0f} s", flush=True)
    ref = work / "reference.json"
    order = sorted(set(versions) | {PINS["casadi"]}, key=lambda v: v != PINS["casadi"])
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
        if version != PINS["casadi"]:
            args.append(str(ref))
        proc = subprocess.run(args, capture_output=True, text=True)
        if proc.returncode != 0:
            row["check"] = "fails: " + (proc.stderr.strip().splitlines() or ["?"])[-1][:200]
            results.append(row)
            continue
        report = json.loads(out.read_text())
        if version == PINS["casadi"]:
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


def table_row(row: dict) -> str:
    """One line of the docs/toolchain.md table."""
    if "install" in row or "check" in row:
        return f"| {row['casadi']} | {row.get('install') or row.get('check')} | |"
    cells = []
    for kind in ("load", "external"):
        res = row.get(kind, {})
        bad = sorted({v for v in res.values() if v != "ok"})
        ok = len(res) - sum(v != "ok" for v in res.values())
        cells.append(("yes" if not bad else "no") + f", {ok}/{len(res)} equal to {PINS['casadi']}"
                     + (f": {bad[0]}" if bad else ""))
    return f"| {row['casadi']} | {cells[0]} | {cells[1]} |"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "_check":  # inside a trial venv
        gen, lib, out, *ref = argv[1:]
        _check(Path(gen), Path(lib) if lib != "-" else None, Path(ref[0]) if ref else None, Path(out))
        return 0
    ap = argparse.ArgumentParser(prog="python -m derive.toolchain", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("show", help="the pins and the installed versions")
    sub.add_parser("verify-env", help="exit 1 unless this environment holds exactly constraints.txt")
    t = sub.add_parser("trial", help="which CasADi releases load generated/ (a fresh venv per version)")
    t.add_argument("versions", nargs="+")
    t.add_argument("--generated", type=Path, default=ROOT / "generated")
    t.add_argument("--work", type=Path, default=None, help="folder for the venvs (default: a temporary one)")
    args = ap.parse_args(argv)
    if args.cmd == "show":
        print(f"pinned:    {describe(pinned())}")
        print(f"installed: {describe(installed())}")
        print(f"runtime casadi{RUNTIME_CASADI}")
        return 0
    if args.cmd == "verify-env":
        diff = environment_differences()
        if diff:
            print(f"{sys.prefix} differs from constraints.txt: {'; '.join(diff)} (make venv installs the pins)",
                  file=sys.stderr)
            return 1
        print(f"{sys.prefix}: exactly the {len(read_constraints())} pins of constraints.txt")
        return 0
    work = args.work or Path(tempfile.mkdtemp(prefix="cablesus-trial-"))
    results = trial(args.versions, args.generated.resolve(), work)
    (work / "results.json").write_text(json.dumps(results, indent=1))
    print("\n| CasADi | loads the .casadi files | calls the compiled C (casadi.external) |\n|---|---|---|")
    for row in sorted(results, key=lambda r: [int(x) for x in re.findall(r"\d+", r["casadi"])]):
        print(table_row(row))
    print(f"(details: {work / 'results.json'})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
