"""The generated artifacts of a family: its manifest, its functions, its C units and their hashes.

A family is a folder laid out like ``generated/`` (``manifest.json``, the
``.casadi`` files, ``c/``); ``None`` names ``generated/`` itself (N = 3), and
``cablesus.model.family`` derives the others.  Nothing here compiles or loads: that
is ``cablesus.model.build`` and ``cablesus.model.loader``.
"""

from __future__ import annotations

import hashlib
import json
from functools import cache
from pathlib import Path


class LoaderError(RuntimeError):
    """Why a generated function cannot be found, built or loaded, in one line."""


@cache
def generated_dir() -> Path:
    """``generated/``, where the installed package finds it (the package ``cablesus.generated``).

    Its ``__file__`` says where, in an editable install and a wheel alike; importlib.resources
    would say the same at a start-up cost of its own, on every run.
    """
    import cablesus.generated

    return Path(cablesus.generated.__file__).resolve().parent


def family_root(family: Path | None) -> Path:
    """The folder of a family (None: generated/)."""
    return generated_dir() if family is None else Path(family)


def manifest(family: Path | None = None) -> dict:
    """The family's ``manifest.json``, read once per process."""
    return _manifest(family_root(family))


@cache
def _manifest(root: Path) -> dict:
    return json.loads((root / "manifest.json").read_text())


def manifest_cache_clear() -> None:
    """Read every manifest afresh on its next use."""
    _manifest.cache_clear()


def function_names(family: Path | None = None) -> list[str]:
    """The generated functions of a family, in the manifest's order."""
    return list(manifest(family)["functions"])


def units(family: Path | None = None) -> dict[str, dict]:
    """The C units of a family: {unit: {source, header, sha256, functions}}."""
    return manifest(family)["c_units"]


def unit_of(name: str, family: Path | None = None) -> str | None:
    """The C unit holding function ``name`` (None: serialized only)."""
    return manifest(family)["functions"][name].get("c_unit")


def sha256(path: Path) -> str:
    """The SHA-256 of a file's bytes (hex)."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def source_sha256(path: Path) -> str:
    """The hash of a C source, hashed once per process and version of the file (a library is always rehashed)."""
    st = path.stat()
    return _hash_of(str(path), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)


@cache
def _hash_of(path: str, *stamp: int) -> str:
    return sha256(Path(path))


def unit_source(unit: str, family: Path | None = None) -> Path:
    """The C source of ``unit``, refused in one line if it is not the one its manifest hashed."""
    info = units(family)[unit]
    src = family_root(family) / info["source"]
    if source_sha256(src) != info["sha256"]:
        raise LoaderError(f"{src} does not match its manifest (hash differs): regenerate")
    return src
