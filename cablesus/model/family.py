"""The generated family for N quadrotors: generated/ for the paper's N = 3, derived on first use otherwise.

A family is a folder laid out like ``generated/`` (manifest, ``.casadi``
files, the C units), written by ``derive.generate`` for one N.  Families for
N != 3 live in the user cache under ``families/``, keyed by N, the hash of
the derivation sources and the CasADi version, so a changed derivation or
toolchain derives them anew.  The first use derives and writes one under a
file lock into a temporary folder that is renamed into place, with a progress
line on stderr; concurrent first uses wait for the one that derives.
"""

from __future__ import annotations

import hashlib
import sys
import time
from functools import cache
from pathlib import Path

import casadi as ca

from cablesus.layout import N_QUAD, layouts
from cablesus.model import artifacts, build


class FamilyError(RuntimeError):
    """A family that cannot be had: the message is one line saying what to do."""


def _key(n: int) -> str:
    """The family's cache key: N, the derivation sources' hash and the CasADi version.

    The sources are hashed once per process and version of the files: an edited source (another size or
    time stamp) is hashed anew, so the key still follows the derivation.
    """
    from derive import sources

    stamp = tuple((st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)
                  for st in (path.stat() for path in sources.SOURCES))
    return _key_of(n, sources.sources_hash, stamp, ca.__version__)


@cache
def _key_of(n: int, sources_hash, stamp: tuple, casadi_version: str) -> str:
    h = hashlib.sha256(f"{n}\0{sources_hash()}\0{casadi_version}".encode())
    return f"n{n}-{h.hexdigest()[:20]}"


def family_dir(n: int, derive: bool = True, progress: bool = True) -> Path:
    """The folder of the family for ``n`` quadrotors, deriving it on first use (``derive=False``: don't)."""
    layouts(n)  # refuses n < 3
    if n == N_QUAD:
        return artifacts.generated_dir()
    try:
        key = _key(n)
    except ImportError:
        raise FamilyError(f"the family for N = {n} needs the derivation sources (derive/), which are not "
                          "installed: pip install 'cablesus[derive]'") from None
    root = build.private_dir(build.cache_root() / "families")
    target = root / key
    if (target / "manifest.json").is_file():
        return target
    if not derive:
        raise FamilyError(f"the family for N = {n} is not generated yet")
    try:
        import sympy  # noqa: F401

        from derive.generate import write_all
    except ImportError:
        raise FamilyError(f"the model for N = {n} quadrotors is derived on first use, which needs SymPy: "
                          f"pip install 'cablesus[derive]' (or, where SymPy is, run "
                          f"cablesus generate --quadrotors {n} --out DIR)") from None
    import fcntl
    import shutil
    import tempfile

    with open(root / f".{key}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if (target / "manifest.json").is_file():
            return target
        if progress:
            # measured: 7.5 s for N = 4, 14 s for N = 6 (one core); the line through them
            print(f"cablesus: deriving the model for N = {n} quadrotors (once; about {3.25 * n - 5.5:.0f} s) ...",
                  file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        tmp = Path(tempfile.mkdtemp(prefix=f".{key}-", dir=root))
        try:
            write_all(tmp / "out", n)
            (tmp / "out").rename(target)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        if progress:
            print(f"cablesus: derived N = {n} in {time.perf_counter() - t0:.1f} s into {target}",
                  file=sys.stderr, flush=True)
    return target


def family_of(n: int) -> Path | None:
    """What the loader takes as ``family``: None for generated/ (N = 3), else the derived folder."""
    return None if n == N_QUAD else family_dir(n)
