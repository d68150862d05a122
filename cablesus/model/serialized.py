"""Loading a serialized `.casadi` function that the installed CasADi cannot read (docs/toolchain.md).

CasADi reads the serialization formats of its own and older releases only:
a ``.casadi`` file written by 3.8.2 (format 9) fails to load in 3.8.0 (formats
1 to 8) and earlier.  The generated C carries no such dependence, and calling
it through ``casadi.external`` works on every release tried.  So when a
serialized function cannot be loaded the loader says so in one line (which
version wrote the file, which one is installed, what to install) and uses the
compiled C instead where the function is in it (``in_c`` in the manifest).
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Callable
from pathlib import Path

import casadi as ca


def writer_version(manifest: dict) -> str | None:
    """The CasADi that wrote a family (its manifest's tools.casadi)."""
    return manifest.get("tools", {}).get("casadi")


def compare(manifest: dict) -> str | None:
    """None when the installed CasADi is the one that wrote generated/, else a short phrase."""
    wrote = writer_version(manifest)
    if wrote == ca.__version__:
        return None
    return f"generated/ was written by CasADi {wrote}; CasADi {ca.__version__} is installed"


def unreadable_line(path: Path, manifest: dict, exc: BaseException) -> str:
    """The one line for a ``.casadi`` file that the installed CasADi cannot load."""
    wrote = writer_version(manifest)
    reason = " ".join(str(exc).split())
    m = re.search(r"written in version \d+ but can only read version [\d.]+", reason)
    reason = m.group(0) if m else (reason[-160:] or type(exc).__name__)
    if wrote != ca.__version__:
        return (f"cablesus: generated/{path.name} was written by CasADi {wrote} and the installed CasADi "
                f"{ca.__version__} cannot read it ({reason}); install the version that wrote it: "
                f"pip install casadi=={wrote}")
    return (f"cablesus: generated/{path.name} cannot be loaded by CasADi {ca.__version__}, the version that "
            f"wrote it ({reason}); the file is damaged: reinstall cablesus or run make regenerate")


def load_serialized(name: str, path: Path, manifest: dict, compiled: Callable[[], Path | None] | None,
                    error: type[Exception]) -> ca.Function:
    """``ca.Function.load(path)``; if that fails, the compiled C (one warning line) or ``error`` (one line).

    ``compiled`` gives the verified library holding ``name`` (None without a
    compiler); it is None itself when ``name`` is not in the generated C.
    """
    try:
        return ca.Function.load(str(path))
    except RuntimeError as exc:
        line = unreadable_line(path, manifest, exc)
    if compiled is None:
        raise error(f"{line}; {name} is not in the generated C, so there is no fallback")
    try:
        lib = compiled()
    except error as exc:
        raise error(f"{line}; the compiled C is unavailable too ({exc})") from None
    if lib is None:
        raise error(f"{line}; no C compiler found (set CC) for the compiled fallback")
    warnings.warn(f"{line}; using the compiled C for {name}", stacklevel=4)
    return ca.external(name, str(lib))
