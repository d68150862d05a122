"""Regression and contract: generated/ is fresh, complete and matches the public contract; the loader is safe."""

from __future__ import annotations

import difflib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cablesus import loader
from cablesus.layout import X_BP, K, P, U, X

ROOT = Path(__file__).resolve().parent.parent
GENERATED = ROOT / "generated"

CONTRACT = {  # shared/interface.md, the functions table
    "full_dynamics": (["x", "u", "p"], [76, 12, 65], ["xdot"], [(76, 1)]),
    "ball_plate_blocks": (["x_bp", "p"], [22, 65], ["M11", "M12", "M22", "N1", "N2"],
                          [(2, 2), (2, 6), (6, 6), (2, 1), (6, 1)]),
    "energy": (["x", "p"], [76, 65], ["T", "U"], [(1, 1), (1, 1)]),
    "cable_tension": (["x", "u", "p"], [76, 12, 65], ["tension"], [(3, 1)]),
}


def _files(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file() and "__pycache__" not in p.parts}


def test_generated_is_fresh(tmp_path):
    """Regenerate into a temporary folder (with a different hash seed) and diff."""
    from derive import toolchain  # other CasADi/SymPy give other bytes: say so, not "stale" (docs/toolchain.md)

    problem = toolchain.freshness_problem(json.loads((GENERATED / "manifest.json").read_text())["tools"])
    assert problem is None, problem
    out = tmp_path / "generated"
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    subprocess.run([sys.executable, "-m", "derive.generate", "--out", str(out)], cwd=ROOT, env=env,
                   check=True, capture_output=True)
    new, old = _files(out), _files(GENERATED)
    problems = []
    for name in sorted(set(new) | set(old)):
        if name not in old:
            problems.append(f"{name}: missing from generated/")
        elif name not in new:
            problems.append(f"{name}: in generated/ but no longer produced")
        elif new[name] != old[name]:
            if name.endswith((".json", ".c", ".h", ".py")):
                diff = difflib.unified_diff(old[name].decode().splitlines(), new[name].decode().splitlines(),
                                            f"generated/{name}", f"regenerated/{name}", lineterm="", n=1)
                problems.append("\n".join(list(diff)[:40]))
            else:
                problems.append(f"{name}: bytes differ")
    assert not problems, "generated/ is stale; run `make regenerate`:\n" + "\n".join(problems)


def test_manifest_matches_contract():
    man = json.loads((GENERATED / "manifest.json").read_text())
    assert set(CONTRACT) <= set(man["functions"])
    for name, (ins, sizes, outs, shapes) in CONTRACT.items():
        fn = man["functions"][name]
        assert [i["name"] for i in fn["inputs"]] == ins
        assert [i["shape"] for i in fn["inputs"]] == [[n, 1] for n in sizes]
        assert [o["name"] for o in fn["outputs"]] == outs
        assert [tuple(o["shape"]) for o in fn["outputs"]] == shapes
        assert fn["n_instructions"] > 0
        f = loader.load(name, "casadi")
        assert [f.name_in(j) for j in range(f.n_in())] == ins
        assert [f.name_out(j) for j in range(f.n_out())] == outs
    assert man["tools"]["casadi"] and man["tools"]["sympy"]


def test_c_files_carry_the_banner():
    units = json.loads((GENERATED / "manifest.json").read_text())["c_units"]
    assert set(units) == {"plant", "closed_loop", "mismatch", "slack", "mpc"}
    for info in units.values():
        for key in ("source", "header"):
            head = (GENERATED / info[key]).read_text()[:4000]
            assert "GENERATED FILE, DO NOT EDIT" in head
            assert "instructions" in head
            for name in info["functions"]:
                assert f" *   {name}(" in head
    umbrella = (GENERATED / "c" / "cablesus_generated.h").read_text()
    assert all(f'#include "{Path(info["header"]).name}"' in umbrella for info in units.values())


def test_layout_matches_contract():
    """Offsets of shared/interface.md, written out independently of the layout module."""
    assert (X.size, U.size, P.size, K.size, X_BP.size) == (76, 12, 65, 13, 22)
    expect_x = {"o_p": 0, "v_p": 3, "R_p": 6, "W_p": 15, "r_b": 18, "v_b": 20}
    for i in range(3):
        expect_x.update({f"q_{i}": 22 + 18 * i, f"w_{i}": 25 + 18 * i, f"R_{i}": 28 + 18 * i,
                         f"W_{i}": 37 + 18 * i})
    assert {n: X.slice(n).start for n in X.names} == expect_x
    assert [U.slice(f"f_{i}").start for i in range(3)] == [0, 4, 8]
    expect_p = {"m_p": 0, "m_b": 1, "J_p": 2, "g": 11}
    for i in range(3):
        expect_p.update({f"m_{i}": 12 + 14 * i, f"J_{i}": 13 + 14 * i, f"l_{i}": 22 + 14 * i,
                         f"x_{i}": 23 + 14 * i, f"drag_{i}": 59 + 2 * i})
    expect_p.update({"wind": 54, "drag_p": 57})
    assert {n: P.slice(n).start for n in P.names} == expect_p
    assert K.names == ("k1", "k2", "k3", "k4", "k5", "k6", "k7", "k8", "kR", "kW", "eps", "z_d", "k_int")


def test_layout_pack_unpack_roundtrip():
    rng = np.random.default_rng(0)
    x = rng.normal(size=X.size)
    parts = X.unpack(x)
    assert parts["R_p"].shape == (3, 3)
    assert np.array_equal(parts["R_p"], x[6:15].reshape(3, 3))  # row by row
    assert np.array_equal(X.pack(parts), x)
    with pytest.raises(KeyError):
        X.pack({k: v for k, v in parts.items() if k != "o_p"})
    batch = rng.normal(size=(4, X.size))
    assert X.unpack(batch)["R_0"].shape == (4, 3, 3)


# -- the loader ----------------------------------------------------------------------
# A real compile of the generated C takes most of a minute, so the cache logic is
# exercised with a stand-in compiler that copies the library the default cache
# already holds (built once per machine by the first load) and logs each call.

@pytest.fixture(autouse=True)
def _one_level(monkeypatch):
    # one build level in the foreground: the tiered default would start background builds
    monkeypatch.setenv("CABLESUS_BUILD", "quick")


@pytest.fixture(scope="module")
def fake_cc(tmp_path_factory):
    real = loader.unit_library("plant")
    assert real is not None, "these tests need a C compiler"
    folder = tmp_path_factory.mktemp("fakecc")
    log = folder / "calls.log"
    script = folder / "cc"
    script.write_text(f"""#!{sys.executable}
import shutil, sys, time
out = sys.argv[sys.argv.index("-o") + 1]
with open({str(log)!r}, "a") as fh:
    fh.write(out + "\\n")
time.sleep(0.5)  # widen the window for racing builders
shutil.copyfile({str(real)!r}, out)
""")
    script.chmod(0o755)
    return script, log


def _calls(log: Path) -> int:
    return len(log.read_text().splitlines()) if log.exists() else 0


def test_compiled_library_is_cached_and_verified(tmp_path, monkeypatch, fake_cc):
    cc, log = fake_cc
    monkeypatch.setenv("CABLESUS_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("CC", str(cc))
    before = _calls(log)
    lib = loader.unit_library("plant")
    assert lib is not None and lib.is_file() and _calls(log) == before + 1
    assert (lib.parent.stat().st_mode & 0o777) == 0o700
    assert loader.unit_library("plant") == lib and _calls(log) == before + 1  # cached: no rebuild
    good = lib.read_bytes()
    lib.write_bytes(good[:-16] + b"\0" * 16)  # tampered: the record no longer matches
    assert loader.unit_library("plant", build=False) is None
    assert loader.unit_library("plant") == lib and lib.read_bytes() == good and _calls(log) == before + 2
    record = json.loads(lib.with_suffix(".json").read_text())
    assert record["c_source_sha256"] == loader.units()["plant"]["sha256"]


def test_tiered_build_prefers_a_verified_optimized_library(tmp_path, monkeypatch, fake_cc):
    cc, log = fake_cc
    monkeypatch.setenv("CABLESUS_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("CC", str(cc))
    monkeypatch.setenv("CABLESUS_BUILD", "optimized")
    opt = loader.unit_library("plant")
    assert "-march=native" in json.loads(opt.with_suffix(".json").read_text())["cflags"]
    monkeypatch.setenv("CABLESUS_BUILD", "tiered")
    assert loader.unit_library("plant") == opt  # found verified: used, nothing built
    monkeypatch.setenv("CABLESUS_BUILD", "quick")
    quick = loader.unit_library("plant")
    assert quick != opt and "-O0" in json.loads(quick.with_suffix(".json").read_text())["cflags"]
    monkeypatch.setenv("CABLESUS_BUILD", "fast")
    with pytest.raises(loader.LoaderError, match="CABLESUS_BUILD must be one of"):
        loader.unit_library("plant")


def test_loader_refuses_a_shared_cache_folder(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv("CABLESUS_CACHE_DIR", str(cache))
    src = loader.generated_dir() / loader.units()["plant"]["source"]
    folder = loader.library_path(src, (*loader.LEVELS["quick"], *loader.COMMON_FLAGS)).parent
    folder.mkdir(parents=True)
    folder.chmod(0o777)
    with pytest.raises(loader.LoaderError, match="writable by others"):
        loader.unit_library("plant")


_SNIPPET = """
import warnings, numpy as np
warnings.simplefilter("always")
from cablesus import loader
f = loader.load("full_dynamics")
print(loader.backend(), float(np.asarray(f(np.ones(76), np.ones(12), np.ones(65)))[3, 0]))
"""


def _run(env_extra: dict) -> subprocess.CompletedProcess:
    env = {**os.environ, **env_extra}
    return subprocess.run([sys.executable, "-c", _SNIPPET], env=env, capture_output=True, text=True,
                          timeout=300)


def test_concurrent_first_builds(tmp_path, fake_cc):
    """Three processes start on an empty cache at once: one builds, all load the same library."""
    cc, log = fake_cc
    before = _calls(log)
    env = {**os.environ, "CABLESUS_CACHE_DIR": str(tmp_path / "cache"), "CC": str(cc), "CABLESUS_BUILD": "quick"}
    procs = [subprocess.Popen([sys.executable, "-c", _SNIPPET], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(3)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    assert all(o.startswith("compiled") for o, _ in outs)
    assert len({o.split()[1] for o, _ in outs}) == 1
    assert _calls(log) == before + 1


def test_fallback_without_compiler(tmp_path):
    proc = _run({"CABLESUS_CACHE_DIR": str(tmp_path / "cache"), "CC": "/nonexistent/cc"})
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("casadi")
    warning_lines = [line for line in proc.stderr.splitlines() if "cablesus:" in line]
    assert len(warning_lines) == 1 and "no C compiler" in warning_lines[0]
    compiled = _run({})
    assert compiled.stdout.startswith("compiled")
    assert compiled.stdout.split()[1] == proc.stdout.split()[1]
