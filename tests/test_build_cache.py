"""The build cache and the backend choice: verified libraries, tiered levels, a private folder, racing builders,
and the serialized fallback without a compiler (cablesus/model/build.py, cablesus/model/loader.py)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from cablesus.model import artifacts, build, loader

# A real compile of the generated C takes most of a minute, so the cache logic is
# exercised with a stand-in compiler that copies the library the default cache
# already holds (built once per machine by the first load) and logs each call.

@pytest.fixture(autouse=True)
def _one_level(monkeypatch):
    # one build level in the foreground, in the subprocesses too: the tiered default would start background builds
    monkeypatch.setenv("CABLESUS_BUILD", "quick")


@pytest.fixture(scope="module")
def fake_cc(tmp_path_factory):
    real = build.unit_library("plant")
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


def test_compiled_library_is_cached_and_verified(private_cache, monkeypatch, fake_cc):
    cc, log = fake_cc
    monkeypatch.setenv("CC", str(cc))
    before = _calls(log)
    lib = build.unit_library("plant")
    assert lib is not None and lib.is_file() and _calls(log) == before + 1
    assert (lib.parent.stat().st_mode & 0o777) == 0o700
    assert build.unit_library("plant") == lib and _calls(log) == before + 1  # cached: no rebuild
    good = lib.read_bytes()
    lib.write_bytes(good[:-16] + b"\0" * 16)  # tampered: the record no longer matches
    assert build.unit_library("plant", build=False) is None
    assert build.unit_library("plant") == lib and lib.read_bytes() == good and _calls(log) == before + 2
    record = json.loads(lib.with_suffix(".json").read_text())
    assert record["c_source_sha256"] == artifacts.units()["plant"]["sha256"]


def test_tiered_build_prefers_a_verified_optimized_library(private_cache, monkeypatch, fake_cc):
    cc, log = fake_cc
    monkeypatch.setenv("CC", str(cc))
    monkeypatch.setenv("CABLESUS_BUILD", "optimized")
    opt = build.unit_library("plant")
    assert "-march=native" in json.loads(opt.with_suffix(".json").read_text())["cflags"]
    monkeypatch.setenv("CABLESUS_BUILD", "tiered")
    assert build.unit_library("plant") == opt  # found verified: used, nothing built
    monkeypatch.setenv("CABLESUS_BUILD", "quick")
    quick = build.unit_library("plant")
    assert quick != opt and "-O0" in json.loads(quick.with_suffix(".json").read_text())["cflags"]
    monkeypatch.setenv("CABLESUS_BUILD", "fast")
    with pytest.raises(loader.LoaderError, match="CABLESUS_BUILD must be one of"):
        build.unit_library("plant")


def test_loader_refuses_a_shared_cache_folder(private_cache):
    src = artifacts.generated_dir() / artifacts.units()["plant"]["source"]
    folder = build.library_path(src, (*build.LEVELS["quick"], *build.COMMON_FLAGS)).parent
    folder.mkdir(parents=True)
    folder.chmod(0o777)
    with pytest.raises(loader.LoaderError, match="writable by others"):
        build.unit_library("plant")


_SNIPPET = """
import warnings, numpy as np
warnings.simplefilter("always")
from cablesus.model import loader
f = loader.load("full_dynamics")
print(loader.backend(), float(np.asarray(f(np.ones(76), np.ones(12), np.ones(80)))[3, 0]))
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


def test_the_driver_is_keyed_by_its_header_too(tmp_path):
    """A change to lie_rk_spec.h alone (the struct the ctypes mirror fills in) is a new driver library."""
    src, header = tmp_path / "lie_rk.c", tmp_path / "lie_rk_spec.h"
    src.write_bytes(build.DRIVER_SOURCE.read_bytes())
    header.write_bytes(build.DRIVER_HEADERS[0].read_bytes())
    before = build.library_path(src, build.DRIVER_FLAGS, headers=(header,))
    assert before == build.library_path(src, build.DRIVER_FLAGS, headers=(header,))
    header.write_text(header.read_text().replace("} lrk_spec;", "  int added;\n} lrk_spec;"))
    assert build.library_path(src, build.DRIVER_FLAGS, headers=(header,)) != before
    assert build.inputs_hash(src) == artifacts.source_sha256(src)  # a source alone: its own hash
