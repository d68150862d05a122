"""Load the generated functions: compiled C when possible, serialized CasADi otherwise.

The generated C comes in units (``generated/c/cablesus_<unit>.c``, listed in
the manifest): the plant, the closed loop (the heavy one), the mismatch
variant and the slack-cable model.  A unit is compiled on first use, alone, into a shared library in a
private per-user cache folder keyed by its source hash, the compiler, the
flags, the CasADi version and the CPU.  Builds run under a file lock into a
temporary file that is renamed into place, so concurrent first uses neither
corrupt nor half-load a library, and a library is loaded only if its recorded
hashes match (the C it was built from, and its own bytes).

Builds are tiered, because a first run should not wait half a minute for the
optimizer: ``quick`` (``-O0``, about 2 s for the closed loop) is built at
once, and an ``optimized`` build (``-O2 -march=native -fno-math-errno``, about 35 s; see
``make bench`` for the speed per level) is started in a detached background
process; the next process that finds it verified uses it.

Without a working compiler the serialized ``.casadi`` functions are used
instead, with one warning line.

Environment: ``CABLESUS_BACKEND`` = ``auto`` (default), ``compiled`` or
``casadi``; ``CABLESUS_BUILD`` = ``tiered`` (default), ``quick`` or
``optimized`` (one level only, built in the foreground); ``CABLESUS_CACHE_DIR``
overrides the cache folder; ``CC`` the compiler.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import platform
import shutil
import stat
import sys
import warnings
from functools import cache
from importlib import resources
from pathlib import Path

import casadi as ca

from cablesus import toolchain

# ``optimized`` was chosen by measurement (make bench --only levels): -O3 is no faster than -O2.
# -ffp-contract=fast (FMA) would gain another ~5 %, but it changes the rounding, and then a run would
# depend on which level happened to be built (the quick and optimized builds give the same bits).
LEVELS: dict[str, tuple[str, ...]] = {"quick": ("-O0",), "optimized": ("-O2", "-march=native", "-fno-math-errno")}
COMMON_FLAGS = ("-fPIC", "-shared", "-std=c99")
BUILD_MODES = ("tiered", "quick", "optimized")
DRIVER_SOURCE = Path(__file__).resolve().parent / "csrc" / "lie_rk.c"
DRIVER_FLAGS = ("-O2", "-fPIC", "-shared", "-std=c99")


class LoaderError(RuntimeError):
    pass


def generated_dir() -> Path:
    return Path(str(resources.files("cablesus.generated")))


def _root(family: Path | None) -> Path:
    """A family is a folder laid out like generated/ (manifest, .casadi, c/); None is generated/ (N = 3)."""
    return generated_dir() if family is None else Path(family)


def manifest(family: Path | None = None) -> dict:
    return _manifest(_root(family))


@cache
def _manifest(root: Path) -> dict:
    return json.loads((root / "manifest.json").read_text())


def function_names(family: Path | None = None) -> list[str]:
    return list(manifest(family)["functions"])


def units(family: Path | None = None) -> dict[str, dict]:
    """The C units of a family: {unit: {source, header, sha256, functions}}."""
    return manifest(family)["c_units"]


def unit_of(name: str, family: Path | None = None) -> str | None:
    """The C unit holding function ``name`` (None: serialized only)."""
    return manifest(family)["functions"][name].get("c_unit")


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _source_sha256(path: Path) -> str:
    """The hash of a C source, hashed once per process and version of the file (a library is always rehashed)."""
    st = path.stat()
    return _hash_of(str(path), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)


@cache
def _hash_of(path: str, *stamp: int) -> str:
    return _sha256(Path(path))


def _compiler() -> str | None:
    return shutil.which(os.environ.get("CC", "gcc"))


def build_mode() -> str:
    mode = os.environ.get("CABLESUS_BUILD", "tiered")
    if mode not in BUILD_MODES:
        raise LoaderError(f"CABLESUS_BUILD must be one of {', '.join(BUILD_MODES)}, not {mode!r}")
    return mode


def cache_root() -> Path:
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


def _record_matches(lib: Path, c_hash: str) -> bool:
    rec = lib.with_suffix(".json")
    if not (lib.is_file() and rec.is_file()):
        return False
    try:
        data = json.loads(rec.read_text())
    except (OSError, ValueError):
        return False
    return data.get("c_source_sha256") == c_hash and data.get("lib_sha256") == _sha256(lib)


def library_path(src: Path, flags: tuple[str, ...], cc: str | None = None) -> Path:
    """Where the library built from ``src`` with ``flags`` lives in the cache."""
    cc = cc or _compiler() or "gcc"
    return cache_root() / _build_key(_source_sha256(src), cc, flags) / f"lib{src.stem}.so"


def _build(src: Path, flags: tuple[str, ...], cc: str) -> Path:
    """The verified library of ``src``, compiling it under the folder's lock if needed."""
    c_hash = _source_sha256(src)
    lib = library_path(src, flags, cc)
    folder = private_dir(lib.parent)
    if _record_matches(lib, c_hash):
        return lib
    import fcntl
    import subprocess
    import tempfile

    with open(folder / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if _record_matches(lib, c_hash):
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
        record = {"c_source_sha256": c_hash, "lib_sha256": _sha256(lib), "cc": cc, "cflags": list(flags)}
        from cablesus.outputs import atomic_write_bytes  # the one atomic writer (in the private cache folder)

        atomic_write_bytes(lib.with_suffix(".json"), json.dumps(record, indent=1).encode())
    return lib


def _unit_source(unit: str, family: Path | None = None) -> Path:
    info = units(family)[unit]
    src = _root(family) / info["source"]
    if _source_sha256(src) != info["sha256"]:
        raise LoaderError(f"{src} does not match its manifest (hash differs): regenerate")
    return src


_STARTED: set[tuple[str, str]] = set()


def _failed_marker(lib: Path) -> Path:
    return lib.with_suffix(".failed")


def _start_background(unit: str, level: str, family: Path | None = None) -> None:
    """Build ``unit`` at ``level`` in a detached process (it outlives this one; its lock serializes twins).

    Once per unit and process, and never again after a recorded failure (delete the .failed file to retry).
    """
    src = _unit_source(unit, family)
    if (str(src), level) in _STARTED or _failed_marker(library_path(src, (*LEVELS[level], *COMMON_FLAGS))).exists():
        return
    _STARTED.add((str(src), level))
    import subprocess

    env = {**os.environ, "CABLESUS_BUILD": level}
    where = [] if family is None else ["--family", str(family)]
    try:
        subprocess.Popen([sys.executable, "-m", "cablesus.loader", *where, unit], env=env, start_new_session=True,
                         stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    except OSError:
        pass  # the quick build serves; the next run tries again


def unit_library(unit: str, build: bool = True, family: Path | None = None) -> Path | None:
    """The best verified library of ``unit``, building what the build mode asks (None without a compiler)."""
    src = _unit_source(unit, family)
    cc = _compiler()
    if cc is None:
        return None
    mode = build_mode()
    optimized = library_path(src, (*LEVELS["optimized"], *COMMON_FLAGS), cc)
    if mode != "quick" and _record_matches(optimized, _source_sha256(src)):
        return optimized
    if not build:
        quick = library_path(src, (*LEVELS["quick"], *COMMON_FLAGS), cc)
        return quick if mode != "optimized" and _record_matches(quick, _source_sha256(src)) else None
    if mode == "optimized":
        return _build(src, (*LEVELS["optimized"], *COMMON_FLAGS), cc)
    lib = _build(src, (*LEVELS["quick"], *COMMON_FLAGS), cc)
    if mode == "tiered":
        _start_background(unit, "optimized", family)
    return lib


@cache
def _cdll(path: str) -> ctypes.CDLL:
    return ctypes.CDLL(path)


@cache  # every integration asks; the library found first serves the whole process (same bits at every level)
def c_function(name: str, family: Path | None = None) -> dict[str, int]:
    """Addresses of the compiled ``name``'s C API (eval, work, checkout, release), for the C driver."""
    unit = unit_of(name, family)
    if unit is None:
        raise LoaderError(f"{name} is shipped serialized only (not in the generated C)")
    lib = unit_library(unit, family=family)
    if lib is None:
        raise LoaderError("no C compiler found (set CC); the compiled integrator needs one")
    dll = _cdll(str(lib))
    return {part: ctypes.cast(getattr(dll, name if part == "eval" else f"{name}_{part}"), ctypes.c_void_p).value
            for part in ("eval", "work", "checkout", "release")}


@cache
def driver() -> ctypes.CDLL:
    """The compiled integration driver (cablesus/csrc/lie_rk.c), built once per machine."""
    cc = _compiler()
    if cc is None:
        raise LoaderError("no C compiler found (set CC); the compiled integrator needs one")
    return _cdll(str(_build(DRIVER_SOURCE, DRIVER_FLAGS, cc)))


def backend() -> str:
    """The backend ``load`` will use: 'compiled' or 'casadi'."""
    return _backend()


@cache
def _backend() -> str:
    choice = os.environ.get("CABLESUS_BACKEND", "auto")
    if choice not in ("auto", "compiled", "casadi"):
        raise LoaderError(f"CABLESUS_BACKEND must be auto, compiled or casadi, not {choice!r}")
    if choice == "casadi":
        return "casadi"
    try:
        lib = unit_library("plant")
    except LoaderError as exc:
        if choice == "compiled":
            raise
        warnings.warn(f"cablesus: {exc}; using the serialized CasADi functions (slower)", stacklevel=3)
        return "casadi"
    if lib is None:
        if choice == "compiled":
            raise LoaderError("no C compiler found (set CC); cannot use the compiled backend")
        warnings.warn("cablesus: no C compiler found (set CC); using the serialized CasADi "
                      "functions (slower)", stacklevel=3)
        return "casadi"
    return "compiled"


def load(name: str, which: str | None = None, family: Path | None = None) -> ca.Function:
    """The generated function ``name`` of a family (default generated/), compiled or from its ``.casadi``."""
    return _load(name, which, _root(family))


@cache
def _load(name: str, which: str | None, root: Path) -> ca.Function:
    man = manifest(root)
    if name not in man["functions"]:
        raise KeyError(f"no generated function {name!r}; have {function_names(root)}")
    which = which or backend()
    unit = unit_of(name, root)
    if which == "compiled" and unit is None:
        which = "casadi"  # shipped serialized only (see the manifest's in_c)
    if which == "compiled":
        lib = unit_library(unit, family=root)
        if lib is None:
            raise LoaderError("compiled library unavailable")
        return ca.external(name, str(lib))
    if which == "casadi":  # a file this CasADi cannot read: one line, and the compiled C where it serves
        return toolchain.load_serialized(name, root / man["functions"][name]["file"], man,
                                         None if unit is None else (lambda: unit_library(unit, family=root)),
                                         LoaderError)
    raise ValueError(f"unknown backend {which!r}")


def status() -> dict:
    """For ``cablesus info``: each C unit, whether it matches generated/, and which builds are verified."""
    cc = _compiler()
    out = {"generated_dir": str(generated_dir()), "compiler": cc, "build_mode": build_mode(), "units": {},
           "casadi_installed": ca.__version__, "casadi_wrote_generated": toolchain.writer_version(manifest())}
    for unit, info in units().items():
        src = generated_dir() / info["source"]
        c_hash = _source_sha256(src)
        levels = {}
        for level, flags in LEVELS.items():
            lib = library_path(src, (*flags, *COMMON_FLAGS), cc)
            levels[level] = {"library": str(lib), "built_and_verified": _record_matches(lib, c_hash)}
        out["units"][unit] = {"source": info["source"], "matches_manifest": c_hash == info["sha256"],
                              "functions": info["functions"], "levels": levels}
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m cablesus.loader [--family DIR] UNIT...``: build units at CABLESUS_BUILD's level."""
    args = list(argv if argv is not None else sys.argv[1:])
    family = None
    if args[:1] == ["--family"]:
        family, args = Path(args[1]), args[2:]
    for unit in args or list(units(family)):
        try:
            unit_library(unit, family=family)
        except LoaderError as exc:  # remembered, so that no later run starts the same failing build again
            src = _unit_source(unit, family)
            flags = (*LEVELS[build_mode()], *COMMON_FLAGS) if build_mode() in LEVELS else COMMON_FLAGS
            marker = _failed_marker(library_path(src, flags))
            marker.parent.mkdir(parents=True, exist_ok=True)
            marker.write_text(f"{exc}\n")
            return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
