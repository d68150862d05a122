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
- ``python -m derive.toolchain verify-env`` (run by ``.ci/run``) fails unless
  the environment holds exactly ``constraints.txt``.

The experiment that fixed the runtime's CasADi range (``RUNTIME_CASADI``) is a
maintainer's tool: ``tools/casadi_trial.py``.
"""

from __future__ import annotations

import argparse
import re
import sys
from importlib import metadata
from pathlib import Path

# The bytes of generated/ depend on these (CasADi serializes and writes the C;
# SymPy does the derivation; the manifest records the Python minor version).
# NumPy and SciPy do not reach generated/.
PINS = {"casadi": "3.8.2", "sympy": "1.14.0"}
PYTHON = "3.11"
# What the runtime needs: the CasADi releases that load the committed .casadi
# files and call the compiled C (found by tools/casadi_trial.py, table in
# docs/toolchain.md: 3.8.2 writes serialization format 9, which 3.8.1 and older
# cannot read; the compiled C works through casadi.external on every release from 3.6.0).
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m derive.toolchain", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("show", help="the pins and the installed versions")
    sub.add_parser("verify-env", help="exit 1 unless this environment holds exactly constraints.txt")
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    if args.cmd == "show":
        print(f"pinned:    {describe(pinned())}")
        print(f"installed: {describe(installed())}")
        print(f"runtime casadi{RUNTIME_CASADI}")
        return 0
    diff = environment_differences()
    if diff:
        print(f"{sys.prefix} differs from constraints.txt: {'; '.join(diff)} (make venv installs the pins)",
              file=sys.stderr)
        return 1
    print(f"{sys.prefix}: exactly the {len(read_constraints())} pins of constraints.txt")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
