"""The pinned generator toolchain and what happens outside it (docs/toolchain.md)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import venv
import warnings
from importlib import metadata
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from helpers import GENERATED, ROOT
from packaging.requirements import Requirement
from packaging.specifiers import SpecifierSet

from cablesus.model import artifacts, loader, serialized
from derive import toolchain

try:
    import tomllib
except ImportError:  # Python 3.10
    import tomli as tomllib

PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
EXTRAS = ("derive", "test", "dev", "sweep")  # what the Makefile installs


def _requirements(group: str) -> dict[str, Requirement]:
    reqs = PYPROJECT["project"]["dependencies"] if group == "runtime" else \
        PYPROJECT["project"]["optional-dependencies"][group]
    return {toolchain.normalize(r.name): r for r in map(Requirement, reqs)}


# -- the pins: one set, everywhere -----------------------------------------------------

def test_pins_agree_everywhere():
    """derive/toolchain.py, constraints.txt, the derive extra and generated/manifest.json name one toolchain."""
    constraints = toolchain.read_constraints()
    derive_extra = _requirements("derive")
    for name, version in toolchain.PINS.items():
        assert constraints[name] == version, f"constraints.txt pins {name}=={constraints[name]}, not {version}"
        assert str(derive_extra[name].specifier) == f"=={version}", f"the derive extra asks {derive_extra[name]}"
    assert set(derive_extra) == set(toolchain.PINS)
    assert "cablesus[derive]" in PYPROJECT["project"]["optional-dependencies"]["test"]
    manifest = json.loads((GENERATED / "manifest.json").read_text())
    assert manifest["tools"] == toolchain.pinned(), "generated/ was written outside the pins"


def test_runtime_range_is_the_tried_one_and_holds_the_pin():
    casadi = _requirements("runtime")["casadi"]
    assert casadi.specifier == SpecifierSet(toolchain.RUNTIME_CASADI)
    assert toolchain.PINS["casadi"] in casadi.specifier
    assert toolchain.RUNTIME_CASADI in (ROOT / "docs" / "toolchain.md").read_text()


def test_constraints_cover_every_requirement():
    """Everything make installs (cablesus[derive,test,dev,sweep], their requirements, the build) is pinned."""
    constraints = toolchain.read_constraints()
    missing, todo, seen = [], [(r, ()) for g in ("runtime", *EXTRAS) for r in _requirements(g).values()], set()
    todo += [(Requirement(r), ()) for r in PYPROJECT["build-system"]["requires"]]
    while todo:
        req, extras = todo.pop()
        name = toolchain.normalize(req.name)
        if name == "cablesus":
            todo += [(r, ()) for e in req.extras for r in _requirements(e).values()]
            continue
        if (name, extras) in seen or (req.marker and not any(req.marker.evaluate({"extra": e})
                                                            for e in (extras or ("",)))):
            continue
        seen.add((name, extras))
        if name not in constraints:
            missing.append(str(req))
            continue
        assert constraints[name] in req.specifier, f"constraints.txt pins {name}=={constraints[name]}, not {req}"
        try:
            dist = metadata.distribution(name)
        except metadata.PackageNotFoundError:
            continue  # reported by the next test
        todo += [(Requirement(r), tuple(req.extras)) for r in dist.requires or []]
    assert not missing, f"not pinned in constraints.txt: {missing}"


def test_installed_environment_is_the_pinned_one():
    """In a venv that make set up, every pin is installed at exactly its version (`make venv` fixes this)."""
    diff = [d for d in toolchain.environment_differences() if "not in constraints.txt" not in d]
    assert not diff, f"{sys.prefix} is not the pinned set: {'; '.join(diff)}; run `make venv`"


def test_makefile_and_ci_install_from_the_pins():
    make = (ROOT / "Makefile").read_text()
    assert "export PIP_CONSTRAINT := $(CURDIR)/constraints.txt" in make
    assert "export PIP_BUILD_CONSTRAINT := $(CURDIR)/constraints.txt" in make  # pip >= 26.2: the build env
    assert "$(STAMP): pyproject.toml constraints.txt" in make
    ci = (ROOT / ".ci" / "run").read_text()
    assert "derive.toolchain verify-env" in ci and "make test" in ci


# -- outside the pins: derive.generate refuses -----------------------------------------

def _generate_with(fake: dict[str, str], *args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    """Run ``python -m derive.generate ARGS`` with the named modules' versions faked."""
    code = "\n".join([*(f"import {m}; {m}.__version__ = {v!r}" for m, v in fake.items()),
                      "import runpy, sys", f"sys.argv = ['derive.generate', *{list(args)!r}]",
                      "runpy.run_module('derive.generate', run_name='__main__', alter_sys=True)"])
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, timeout=600,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})


def test_generate_refuses_a_different_toolchain(tmp_path):
    out = tmp_path / "generated"
    proc = _generate_with({"sympy": "1.99.0"}, "--out", str(out))
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    pins = toolchain.PINS
    assert "sympy 1.99.0 (pinned 1.14.0)" in lines[0]
    assert f"casadi {pins['casadi']}, sympy {pins['sympy']}, python {toolchain.PYTHON}" in lines[0]
    assert toolchain.OVERRIDE_FLAG in lines[0] and "TOOLCHAIN_CHANGE=1" in lines[0]
    assert not out.exists() and not proc.stdout


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_generate_with_the_override_records_the_new_versions(tmp_path):
    out = tmp_path / "generated"
    proc = _generate_with({"casadi": "3.99.0"}, "--out", str(out), toolchain.OVERRIDE_FLAG)
    assert proc.returncode == 0, proc.stderr
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["tools"] == {**toolchain.pinned(), "casadi": "3.99.0"}


def test_freshness_problem_is_a_toolchain_message():
    tools = toolchain.pinned()
    assert toolchain.freshness_problem(tools, tools) is None
    msg = toolchain.freshness_problem(tools, {**tools, "casadi": "3.9.0"})
    assert msg.startswith("the toolchain differs from the pins: installed casadi 3.9.0 (pinned 3.8.2)")
    assert "this is not a stale generated/" in msg and "\n" not in msg
    msg = toolchain.freshness_problem({**tools, "sympy": "1.15.0"}, tools)
    assert "manifest.json records sympy 1.15.0 (pinned 1.14.0)" in msg


def test_casadi_trial_check_compares_every_function(tmp_path):
    """The trial's in-venv check, run here: the pinned CasADi equals itself, and a changed value is reported."""
    from tools import casadi_trial

    first = tmp_path / "first.json"
    casadi_trial._check(GENERATED, None, None, first)  # noqa: SLF001 - the entry point the venvs run by path
    report = json.loads(first.read_text())
    names = json.loads((GENERATED / "manifest.json").read_text())["functions"]
    assert set(report["load"]) == set(names) and set(report["load"].values()) == {"ok"}
    values = report.pop("values")
    ref = tmp_path / "ref.json"
    ref.write_text(json.dumps(values))
    again = tmp_path / "again.json"
    casadi_trial._check(GENERATED, None, ref, again)  # noqa: SLF001
    assert set(json.loads(again.read_text())["load"].values()) == {"ok"}
    key = "load:energy"
    values[key][0] = (np.asarray(values[key][0]) + 1e-6).tolist()
    ref.write_text(json.dumps(values))
    casadi_trial._check(GENERATED, None, ref, again)  # noqa: SLF001
    load = json.loads(again.read_text())["load"]
    assert load["energy"].startswith("differs by") and sum(v != "ok" for v in load.values()) == 1
    row = {"casadi": "3.8.2", "numpy": np.__version__, "load": load, "external": {}}
    assert casadi_trial.table_row(row, "3.8.2").startswith("| 3.8.2 | no, ")
    assert "energy: differs by" in casadi_trial.summary_line(row)


def test_freshness_test_says_the_toolchain_differs():
    """tests/test_generated.py::test_generated_is_fresh under another SymPy: not "stale"."""
    code = ("import sympy, sys, pytest; sympy.__version__ = '1.99.0'; "
            "sys.exit(pytest.main(['-q', '-p', 'no:cacheprovider', "
            "'tests/test_generated.py::test_generated_is_fresh']))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "the toolchain differs from the pins: installed sympy 1.99.0 (pinned 1.14.0)" in proc.stdout
    assert "this is not a stale generated/" in proc.stdout
    assert "generated/ is stale" not in proc.stdout


# -- outside the pins: the loader ------------------------------------------------------

def _decode(raw: bytes) -> bytearray:  # CasADi's text form: each byte as two letters, low nibble first
    return bytearray(((raw[i + 1] - 97) << 4) | (raw[i] - 97) for i in range(0, len(raw) - 1, 2))


def _encode(data: bytes) -> bytes:
    return bytes(c for x in data for c in (97 + (x & 15), 97 + (x >> 4)))


def _written_by_newer_casadi(path: Path, name: str) -> None:
    """Rewrite ``path`` as a newer CasADi would: its FunctionInternal format one above the installed one."""
    data = _decode(path.read_bytes())
    key = name.encode() + b"\0\0\0\0\x01"
    at = data.find(key)
    assert at > 0 and _encode(data) == path.read_bytes(), f"{path.name}: unknown serialization layout"
    data[at + len(key)] += 1
    path.write_bytes(_encode(data))
    with pytest.raises(RuntimeError, match="Object written in version"):
        ca.Function.load(str(path))


@pytest.fixture
def newer_generated(tmp_path, monkeypatch, private_cache):
    """A copy of generated/ whose manifest says a newer CasADi wrote it, with two files that this one can't read."""
    src = artifacts.generated_dir()
    gen = tmp_path / "generated"
    shutil.copytree(src, gen, ignore=shutil.ignore_patterns("__pycache__"))
    manifest = json.loads((gen / "manifest.json").read_text())
    manifest["tools"]["casadi"] = "3.99.0"
    (gen / "manifest.json").write_text(json.dumps(manifest))
    serialized_only = next(n for n, f in manifest["functions"].items() if not f.get("in_c", True))
    for name in ("full_dynamics", serialized_only):
        _written_by_newer_casadi(gen / manifest["functions"][name]["file"], name)
    monkeypatch.setattr(artifacts, "generated_dir", lambda: gen)
    loader.clear_caches()
    yield gen, serialized_only
    loader.clear_caches()


def test_loader_names_both_versions_and_falls_back_to_the_c(newer_generated):
    gen, _ = newer_generated
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        f = loader.load("full_dynamics", "casadi")
    lines = [str(w.message) for w in caught if "cablesus:" in str(w.message)]
    assert len(lines) == 1 and "\n" not in lines[0], lines
    line = lines[0]
    assert f"was written by CasADi 3.99.0 and the installed CasADi {ca.__version__} cannot read it" in line
    assert "pip install casadi==3.99.0" in line and "using the compiled C for full_dynamics" in line
    assert "written in version" in line  # CasADi's own reason, shortened
    assert f.class_name() != "SXFunction"  # the compiled C through casadi.external
    rng = np.random.default_rng(3)
    args = [rng.uniform(0.5, 1.5, size=n) for n in (76, 12, 80)]
    want = ca.Function.load(str(GENERATED / "full_dynamics.casadi"))
    np.testing.assert_allclose(np.asarray(f(*args)), np.asarray(want(*args)), rtol=1e-12, atol=1e-12)
    assert loader.status()["casadi_wrote_generated"] == "3.99.0"


def test_loader_without_a_fallback_says_so_in_one_line(newer_generated):
    gen, serialized_only = newer_generated
    with pytest.raises(loader.LoaderError) as info:
        loader.load(serialized_only, "casadi")
    msg = str(info.value)
    assert "\n" not in msg and "written by CasADi 3.99.0" in msg and "pip install casadi==3.99.0" in msg
    assert f"{serialized_only} is not in the generated C, so there is no fallback" in msg


def test_damaged_file_under_the_pinned_casadi(tmp_path):
    """Same version on both sides: the message does not blame the toolchain."""
    path = tmp_path / "energy.casadi"
    path.write_bytes(b"not a casadi file")
    manifest = {"tools": {"casadi": ca.__version__}, "functions": {"energy": {"in_c": True}}}
    with pytest.raises(loader.LoaderError, match="the file is damaged.*no C compiler found"):
        serialized.load_serialized("energy", path, manifest, lambda: None, loader.LoaderError)
    assert serialized.compare(manifest) is None
    assert serialized.compare({"tools": {"casadi": "3.7.2"}}) == \
        f"generated/ was written by CasADi 3.7.2; CasADi {ca.__version__} is installed"


# -- a fresh venv from the pins runs the freshness test --------------------------------

def _tree_copy(dst: Path) -> None:
    """The working tree as a fresh clone would see it: tracked and untracked-but-not-ignored files."""
    files = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                           capture_output=True, check=True).stdout.decode().split("\0")
    for rel in filter(None, files):
        src = ROOT / rel
        if src.is_file():
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_fresh_venv_from_the_pins_finds_generated_fresh(tmp_path):
    """pip installs cablesus[derive] (and pytest) from constraints.txt into a new venv; there the freshness test
    passes.  The pip cache that `make venv` filled serves the wheels."""
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("needs a git checkout to copy")
    tree = tmp_path / "tree"
    _tree_copy(tree)
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    py = str(env_dir / "bin" / "python")
    pins = str(tree / "constraints.txt")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env.update(PIP_CONSTRAINT=pins, PIP_BUILD_CONSTRAINT=pins, PIP_DISABLE_PIP_VERSION_CHECK="1",
               PYTHONHASHSEED="0")
    for step in (["pip", "setuptools", "wheel"], ["-e", ".[derive]", "pytest", "pytest-timeout"]):
        proc = subprocess.run([py, "-m", "pip", "install", "--quiet", *step], cwd=tree, env=env,
                              capture_output=True, text=True, timeout=400)
        assert proc.returncode == 0, f"pip install {' '.join(step)}: {proc.stderr[-2000:]}"
    pinned = toolchain.read_constraints()
    freeze = subprocess.run([py, "-m", "pip", "list", "--format=json"], env=env, capture_output=True, text=True,
                            check=True).stdout
    for dist in json.loads(freeze):
        name = toolchain.normalize(dist["name"])
        if name != "cablesus":
            assert pinned.get(name) == dist["version"], f"{name} {dist['version']} is not the pin"
    proc = subprocess.run([py, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           "tests/test_generated.py::test_generated_is_fresh"], cwd=tree, env=env,
                          capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-1000:]
