"""Compile the generated C and the integration driver into verified libraries in a private cache.

A unit (``generated/c/cablesus_<unit>.c``, listed in the manifest: the plant,
the closed loop (the heavy one), the mismatch variant, the slack-cable model
and the predictive controller's model) is compiled on first use, alone, into
a shared library in a private per-user cache folder keyed by its source hash,
the compiler, the flags, the CasADi version and the CPU.  Builds run under a
file lock into a temporary file that is renamed into place, so concurrent
first uses neither corrupt nor half-load a library, and a library is used
only if its recorded hashes match (the C it was built from, and its own bytes).

Builds are tiered, because a first run should not wait half a minute for the
optimizer: ``quick`` (``-O0``, about 2 s for the closed loop) is built at
once, and an ``optimized`` build (``-O2 -march=native -fno-math-errno``, about
35 s; see ``make bench`` for the speed per level) is started in a detached
background process (``python -m cablesus.model.build``); the next process that
finds it verified uses it.

Environment: ``CABLESUS_BUILD`` = ``tiered`` (default), ``quick`` or
``optimized`` (one level only, built in the foreground);
``CABLESUS_CACHE_DIR`` overrides the cache folder; ``CC`` the compiler.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import shutil
import stat
import sys
from functools import cache
from pathlib import Path

import casadi as ca

from cablesus.driver_contract import SPEC_HEADER
from cablesus.model import artifacts
from cablesus.model.artifacts import LoaderError

# ``optimized`` was chosen by measurement (make bench --only levels): -O3 is no faster than -O2.
# -ffp-contract=fast (FMA) would gain another ~5 %, but it changes the rounding, and then a run would
# depend on which level happened to be built (the quick and optimized builds give the same bits).
LEVELS: dict[str, tuple[str, ...]] = {"quick": ("-O0",), "optimized": ("-O2", "-march=native", "-fno-math-errno")}
COMMON_FLAGS = ("-fPIC", "-shared", "-std=c99")
BUILD_MODES = ("tiered", "quick", "optimized")
DRIVER_SOURCE = SPEC_HEADER.with_name("lie_rk.c")  # beside its contract header, in cablesus/run/csrc/
DRIVER_HEADERS = (SPEC_HEADER,)  # generated from cablesus.driver_contract
DRIVER_FLAGS = ("-O2", *COMMON_FLAGS)


def compiler() -> str | None:
    """The C compiler (``CC``, default gcc), or None where there is none."""
    return shutil.which(os.environ.get("CC", "gcc"))


def build_mode() -> str:
    """CABLESUS_BUILD: tiered (default), quick or optimized; anything else is refused in one line."""
    mode = os.environ.get("CABLESUS_BUILD", "tiered")
    if mode not in BUILD_MODES:
        raise LoaderError(f"CABLESUS_BUILD must be one of {', '.join(BUILD_MODES)}, not {mode!r}")
    return mode


def cache_root() -> Path:
    """The per-user cache: CABLESUS_CACHE_DIR, else $XDG_CACHE_HOME/cablesus or ~/.cache/cablesus."""
    env = os.environ.get("CABLESUS_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "cablesus"


def private_dir(path: Path) -> Path:
    """Create ``path`` (mode 0700) or check that an existing one is ours alone."""
    path.mkdir(mode=0o700, parents=True, exist_ok=True)
    st = path.stat()
    if st.st_uid != os.getuid():
        raise LoaderError(f"cache folder {path} belongs to another user")
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise LoaderError(f"cache folder {path} is writable by others")
    return path


@cache
def _cpu() -> str:
    """The CPU model: -march=native code is only valid on the CPU that built it."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _build_key(c_hash: str, cc: str, flags: tuple[str, ...]) -> str:
    h = hashlib.sha256()
    for part in (c_hash, os.path.realpath(cc), " ".join(flags), platform.machine(), _cpu(), ca.__version__):
        h.update(part.encode() + b"\0")
    return h.hexdigest()[:24]


def verified(lib: Path, c_hash: str) -> bool:
    """Whether ``lib`` exists and its record says it was built from ``c_hash`` and is still those bytes."""
    rec = lib.with_suffix(".json")
    if not (lib.is_file() and rec.is_file()):
        return False
    try:
        data = json.loads(rec.read_text())
    except (OSError, ValueError):
        return False
    return data.get("c_source_sha256") == c_hash and data.get("lib_sha256") == artifacts.sha256(lib)


def inputs_hash(src: Path, headers: tuple[Path, ...] = ()) -> str:
    """The hash of what a library is built from: the C source, and the headers it includes from beside it.

    A source alone is its own hash (what the manifest records for a generated unit).
    """
    if not headers:
        return artifacts.source_sha256(src)
    h = hashlib.sha256()
    for path in (src, *headers):
        h.update(f"{path.name}\0{artifacts.source_sha256(path)}\0".encode())
    return h.hexdigest()


def library_path(src: Path, flags: tuple[str, ...], cc: str | None = None, headers: tuple[Path, ...] = ()) -> Path:
    """Where the library built from ``src`` (and ``headers``) with ``flags`` lives in the cache."""
    cc = cc or compiler() or "gcc"
    return cache_root() / _build_key(inputs_hash(src, headers), cc, flags) / f"lib{src.stem}.so"


def build_library(src: Path, flags: tuple[str, ...], cc: str, headers: tuple[Path, ...] = ()) -> Path:
    """The verified library of ``src``, compiling it under the folder's lock if needed.

    ``headers`` are the files ``src`` includes: a change to any of them is a change to the library.
    """
    c_hash = inputs_hash(src, headers)
    lib = library_path(src, flags, cc, headers)
    folder = private_dir(lib.parent)
    if verified(lib, c_hash):
        return lib
    import fcntl
    import subprocess
    import tempfile

    with open(folder / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if verified(lib, c_hash):
            return lib
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".build-", suffix=".so")
        os.close(fd)
        try:
            proc = subprocess.run([cc, *flags, str(src), "-o", tmp, "-lm"], capture_output=True, text=True)
            if proc.returncode != 0:
                first = (proc.stderr.strip().splitlines() or ["unknown error"])[0]
                raise LoaderError(f"compiling {src.name} failed: {first}")
            os.replace(tmp, lib)
        finally:
            Path(tmp).unlink(missing_ok=True)
        record = {"c_source_sha256": c_hash, "lib_sha256": artifacts.sha256(lib), "cc": cc, "cflags": list(flags)}
        from cablesus.output.outputs import atomic_write_bytes  # the one atomic writer (in the private cache folder)

        atomic_write_bytes(lib.with_suffix(".json"), json.dumps(record, indent=1).encode())
    return lib


def code_library(name: str, code: str, flags: tuple[str, ...], cc: str) -> Path:
    """The verified library ``lib<name>.so`` of C ``code`` made at run time (not a unit of generated/).

    The source is written beside its library, in the folder keyed by its hash (as ``library_path`` keys
    it), by an atomic rename, so that racing writers of the same code leave whole files only; then it is
    built as ``build_library`` builds.
    """
    data = code.encode()
    c_hash = hashlib.sha256(data).hexdigest()
    src = private_dir(cache_root() / _build_key(c_hash, cc, flags)) / f"{name}.c"
    if not (src.is_file() and artifacts.source_sha256(src) == c_hash):
        from cablesus.output.outputs import atomic_write_bytes

        atomic_write_bytes(src, data)
    return build_library(src, flags, cc)


def level_flags(level: str) -> tuple[str, ...]:
    """The compiler flags of a build level."""
    return (*LEVELS[level], *COMMON_FLAGS)


_STARTED: set[tuple[str, str]] = set()


def _failed_marker(lib: Path) -> Path:
    return lib.with_suffix(".failed")


def _start_background(unit: str, level: str, family: Path | None = None) -> None:
    """Build ``unit`` at ``level`` in a detached process (it outlives this one; its lock serializes twins).

    Once per unit and process, and never again after a recorded failure (delete the .failed file to retry).
    """
    src = artifacts.unit_source(unit, family)
    if (str(src), level) in _STARTED or _failed_marker(library_path(src, level_flags(level))).exists():
        return
    _STARTED.add((str(src), level))
    import subprocess

    env = {**os.environ, "CABLESUS_BUILD": level}
    where = [] if family is None else ["--family", str(family)]
    try:
        subprocess.Popen([sys.executable, "-m", "cablesus.model.build", *where, unit], env=env, start_new_session=True,
                         stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    except OSError:
        pass  # the quick build serves; the next run tries again


def unit_library(unit: str, build: bool = True, family: Path | None = None) -> Path | None:
    """The best verified library of ``unit``, building what the build mode asks (None without a compiler)."""
    src = artifacts.unit_source(unit, family)
    cc = compiler()
    if cc is None:
        return None
    mode = build_mode()
    c_hash = artifacts.source_sha256(src)
    optimized = library_path(src, level_flags("optimized"), cc)
    if mode != "quick" and verified(optimized, c_hash):
        return optimized
    if not build:
        quick = library_path(src, level_flags("quick"), cc)
        return quick if mode != "optimized" and verified(quick, c_hash) else None
    if mode == "optimized":
        return build_library(src, level_flags("optimized"), cc)
    lib = build_library(src, level_flags("quick"), cc)
    if mode == "tiered":
        _start_background(unit, "optimized", family)
    return lib


def driver_library() -> Path:
    """The verified library of the integration driver (cablesus/run/csrc/lie_rk.c), built once per machine."""
    cc = compiler()
    if cc is None:
        raise LoaderError("no C compiler found (set CC); the compiled integrator needs one")
    return build_library(DRIVER_SOURCE, DRIVER_FLAGS, cc, DRIVER_HEADERS)


def levels_status(unit: str) -> dict[str, dict]:
    """For ``cablesus info``: per build level of a generated/ unit, its library and whether it is verified."""
    src = artifacts.generated_dir() / artifacts.units()[unit]["source"]  # reported even when it is stale
    c_hash, cc = artifacts.source_sha256(src), compiler()
    return {level: {"library": str(lib), "built_and_verified": verified(lib, c_hash)}
            for level in LEVELS for lib in [library_path(src, level_flags(level), cc)]}


def main(argv: list[str] | None = None) -> int:
    """``python -m cablesus.model.build [--family DIR] UNIT...``: build units at CABLESUS_BUILD's level."""
    args = list(argv if argv is not None else sys.argv[1:])
    family = None
    if args[:1] == ["--family"]:
        family, args = Path(args[1]), args[2:]
    for unit in args or list(artifacts.units(family)):
        try:
            unit_library(unit, family=family)
        except LoaderError as exc:  # remembered, so that no later run starts the same failing build again
            src = artifacts.unit_source(unit, family)
            flags = level_flags(build_mode()) if build_mode() in LEVELS else COMMON_FLAGS
            marker = _failed_marker(library_path(src, flags))
            marker.parent.mkdir(parents=True, exist_ok=True)
            marker.write_text(f"{exc}\n")
            return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
