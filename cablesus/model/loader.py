"""Load the generated functions: compiled C when possible, serialized CasADi otherwise.

Where the artifacts are and what they hold is ``cablesus.model.artifacts``; how the
C becomes a verified library is ``cablesus.model.build``.  This module chooses the
backend and hands out the functions: as ``casadi.Function`` objects
(:func:`load`), or as the C API addresses the integration driver calls
(:func:`c_function`, :func:`driver`).

Without a working compiler the serialized ``.casadi`` functions are used
instead, with one warning line.  Environment: ``CABLESUS_BACKEND`` = ``auto``
(default), ``compiled`` or ``casadi`` (and ``cablesus.model.build``'s variables).
"""

from __future__ import annotations

import ctypes
import os
import warnings
from functools import cache
from pathlib import Path

import casadi as ca

from cablesus.model import artifacts, build, serialized
from cablesus.model.artifacts import LoaderError

__all__ = ["LoaderError", "backend", "c_function", "clear_caches", "driver", "load", "status"]


@cache
def _cdll(path: str) -> ctypes.CDLL:
    return ctypes.CDLL(path)


@cache  # every integration asks; the library found first serves the whole process (same bits at every level)
def c_function(name: str, family: Path | None = None) -> dict[str, int]:
    """Addresses of the compiled ``name``'s C API (eval, work, checkout, release), for the C driver."""
    unit = artifacts.unit_of(name, family)
    if unit is None:
        raise LoaderError(f"{name} is shipped serialized only (not in the generated C)")
    lib = build.unit_library(unit, family=family)
    if lib is None:
        raise LoaderError("no C compiler found (set CC); the compiled integrator needs one")
    dll = _cdll(str(lib))
    return {part: ctypes.cast(getattr(dll, name if part == "eval" else f"{name}_{part}"), ctypes.c_void_p).value
            for part in ("eval", "work", "checkout", "release")}


@cache
def driver() -> ctypes.CDLL:
    """The compiled integration driver (cablesus/run/csrc/lie_rk.c), built once per machine."""
    return _cdll(str(build.driver_library()))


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
        lib = build.unit_library("plant")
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
    return _load(name, which, artifacts.family_root(family))


@cache
def _load(name: str, which: str | None, root: Path) -> ca.Function:
    man = artifacts.manifest(root)
    if name not in man["functions"]:
        raise KeyError(f"no generated function {name!r}; have {artifacts.function_names(root)}")
    which = which or backend()
    unit = artifacts.unit_of(name, root)
    if which == "compiled" and unit is None:
        which = "casadi"  # shipped serialized only (see the manifest's in_c)
    if which == "compiled":
        lib = build.unit_library(unit, family=root)
        if lib is None:
            raise LoaderError("compiled library unavailable")
        return ca.external(name, str(lib))
    if which == "casadi":  # a file this CasADi cannot read: one line, and the compiled C where it serves
        return serialized.load_serialized(name, root / man["functions"][name]["file"], man,
                                          None if unit is None else (lambda: build.unit_library(unit, family=root)),
                                          LoaderError)
    raise ValueError(f"unknown backend {which!r}")


def clear_caches() -> None:
    """Forget every manifest, function and backend choice read so far (after a family's files changed)."""
    for fn in (artifacts.manifest_cache_clear, _load.cache_clear, _backend.cache_clear, c_function.cache_clear):
        fn()


def status() -> dict:
    """For ``cablesus info``: each C unit, whether it matches generated/, and which builds are verified."""
    man = artifacts.manifest()
    out = {"generated_dir": str(artifacts.generated_dir()), "compiler": build.compiler(),
           "build_mode": build.build_mode(), "units": {}, "casadi_installed": ca.__version__,
           "casadi_wrote_generated": serialized.writer_version(man)}
    for unit, info in artifacts.units().items():
        fresh = artifacts.source_sha256(artifacts.generated_dir() / info["source"]) == info["sha256"]
        out["units"][unit] = {"source": info["source"], "matches_manifest": fresh,
                              "functions": info["functions"], "levels": build.levels_status(unit)}
    return out
