"""Load the generated functions: compiled C when possible, serialized CasADi otherwise.

On first use the generated C source is compiled (``gcc -O3``) into a shared
library in a private per-user cache folder keyed by the source's hash.  The
build happens under a file lock into a temporary file that is renamed into
place, so concurrent first uses neither corrupt nor half-load it.  A library
is loaded only if its recorded hashes match: the recorded C hash must equal
the hash of the package's own generated source, and the library's bytes must
equal the recorded library hash.  Without a working compiler the serialized
``.casadi`` functions are used instead, with one warning line.

Environment: ``CABLESUS_BACKEND`` = ``auto`` (default), ``compiled`` or
``casadi``; ``CABLESUS_CACHE_DIR`` overrides the cache folder; ``CC`` the compiler.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import platform
import shutil
import stat
import subprocess
import tempfile
import warnings
from functools import cache
from importlib import resources
from pathlib import Path

import casadi as ca

CFLAGS = ("-O3", "-fPIC", "-shared", "-std=c99")
LIB_NAME = "libcablesus_generated.so"


class LoaderError(RuntimeError):
    pass


def generated_dir() -> Path:
    return Path(str(resources.files("cablesus.generated")))


@cache
def manifest() -> dict:
    return json.loads((generated_dir() / "manifest.json").read_text())


def function_names() -> list[str]:
    return list(manifest()["functions"])


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _compiler() -> str | None:
    return shutil.which(os.environ.get("CC", "gcc"))


def cache_root() -> Path:
    env = os.environ.get("CABLESUS_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "cablesus"


def _private_dir(path: Path) -> Path:
    """Create ``path`` (mode 0700) or check that an existing one is ours alone."""
    path.mkdir(mode=0o700, parents=True, exist_ok=True)
    st = path.stat()
    if st.st_uid != os.getuid():
        raise LoaderError(f"cache folder {path} belongs to another user")
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise LoaderError(f"cache folder {path} is writable by others")
    return path


def _build_key(c_hash: str, cc: str) -> str:
    h = hashlib.sha256()
    for part in (c_hash, os.path.realpath(cc), " ".join(CFLAGS), platform.machine(), ca.__version__):
        h.update(part.encode() + b"\0")
    return h.hexdigest()[:24]


def library_dir(c_hash: str | None = None, cc: str | None = None) -> Path:
    c_hash = c_hash or _sha256(generated_dir() / manifest()["c_source"])
    cc = cc or _compiler() or "gcc"
    return cache_root() / _build_key(c_hash, cc)


def _record_matches(lib: Path, c_hash: str) -> bool:
    rec = lib.with_suffix(".json")
    if not (lib.is_file() and rec.is_file()):
        return False
    try:
        data = json.loads(rec.read_text())
    except (OSError, ValueError):
        return False
    return data.get("c_source_sha256") == c_hash and data.get("lib_sha256") == _sha256(lib)


def _atomic_write(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def compiled_library(build: bool = True) -> Path | None:
    """Path of the verified compiled library, building it if needed (None if it can't)."""
    src = generated_dir() / manifest()["c_source"]
    c_hash = _sha256(src)
    if c_hash != manifest()["c_source_sha256"]:
        raise LoaderError(f"{src} does not match its manifest (hash differs): regenerate")
    cc = _compiler()
    if cc is None:
        return None
    folder = _private_dir(library_dir(c_hash, cc))
    lib = folder / LIB_NAME
    if _record_matches(lib, c_hash) or not build:
        return lib if _record_matches(lib, c_hash) else None
    with open(folder / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if _record_matches(lib, c_hash):
            return lib
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".build-", suffix=".so")
        os.close(fd)
        try:
            proc = subprocess.run([cc, *CFLAGS, str(src), "-o", tmp, "-lm"],
                                  capture_output=True, text=True)
            if proc.returncode != 0:
                first = (proc.stderr.strip().splitlines() or ["unknown error"])[0]
                raise LoaderError(f"compiling the generated C failed: {first}")
            os.replace(tmp, lib)
        finally:
            Path(tmp).unlink(missing_ok=True)
        record = {"c_source_sha256": c_hash, "lib_sha256": _sha256(lib), "cc": cc, "cflags": list(CFLAGS)}
        _atomic_write(lib.with_suffix(".json"), json.dumps(record, indent=1).encode())
    return lib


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
        lib = compiled_library()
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


@cache
def load(name: str, which: str | None = None) -> ca.Function:
    """The generated function ``name``, from the compiled library or its ``.casadi`` file."""
    if name not in manifest()["functions"]:
        raise KeyError(f"no generated function {name!r}; have {function_names()}")
    which = which or backend()
    if which == "compiled" and not manifest()["functions"][name].get("in_c", True):
        which = "casadi"  # shipped serialized only (see the manifest's in_c)
    if which == "compiled":
        lib = compiled_library()
        if lib is None:
            raise LoaderError("compiled library unavailable")
        return ca.external(name, str(lib))
    if which == "casadi":
        return ca.Function.load(str(generated_dir() / manifest()["functions"][name]["file"]))
    raise ValueError(f"unknown backend {which!r}")


def status() -> dict:
    """For ``cablesus info``: what is built and whether it matches ``generated/``."""
    src = generated_dir() / manifest()["c_source"]
    c_hash = _sha256(src)
    cc = _compiler()
    lib = library_dir(c_hash, cc or "gcc") / LIB_NAME
    return {
        "generated_dir": str(generated_dir()),
        "c_source_matches_manifest": c_hash == manifest()["c_source_sha256"],
        "compiler": cc,
        "library": str(lib),
        "library_built_and_verified": _record_matches(lib, c_hash),
    }
