"""What the planner keeps across processes in the private cache: its compiled functions and its terminal weight.

The per-node linearization is most of a sample's time when the CasADi VM evaluates it.  Instead of CasADi's
JIT, which compiled it afresh in every process (4-9 s before the first sample) and wrote its files into the
working folder, its C is generated here (milliseconds) and compiled into the private build cache by
``cablesus.model.build.code_library``: keyed by the hash of that C, the compiler and the flags, built under
the folder's lock into a temporary file renamed into place, used only once verified.  A later process
finds the library and loads it with ``ca.external``.

The terminal weight is a DARE solved by SciPy, whose import alone (0.3-0.8 s here) took longer than the
rest of the planner's set-up; its solution is kept under the hash of the DARE's inputs.
"""

from __future__ import annotations

import hashlib
import warnings
import zipfile
from pathlib import Path

import casadi as ca
import numpy as np

from cablesus.model import build

FLAGS = ("-O2", "-march=native", "-fPIC", "-shared")
"""Exactly what CasADi's shell JIT compiled the linearization with (-O2 -march=native, -fPIC; -shared to
link), so the machine code and the plans' bits are the JIT's.  In particular no -std=c99: GCC's default GNU
dialect contracts a * b + c into fused multiply-adds on a CPU that has them, as the JIT's build did."""


def compiled(f: ca.Function) -> ca.Function:
    """``f`` as a compiled library of the private cache (built on first use), loaded with ``ca.external``.

    Without a C compiler, ``f`` itself (evaluated by CasADi's VM: slower, and the last bits differ), with
    one warning.
    """
    cc = build.compiler()
    if cc is None:
        warnings.warn(f"cablesus: no C compiler found (set CC); the planner evaluates {f.name()} uncompiled "
                      "(slower)", stacklevel=2)
        return f
    return ca.external(f.name(), str(library(f, cc)))


def library(f: ca.Function, cc: str | None = None) -> Path:
    """The verified library of ``f``'s generated C in the cache, compiled with ``FLAGS`` if needed."""
    gen = ca.CodeGenerator(f"{f.name()}.c", {"prefix": "jit"})  # the JIT's generator options
    gen.add(f)
    return build.code_library(f.name(), gen.dump(), FLAGS, cc or build.compiler() or "gcc")


def dare(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, S: np.ndarray) -> np.ndarray:
    """``scipy.linalg.solve_discrete_are(A, B, Q, R, s=S)``, solved once per machine for these inputs.

    Kept in the cache under the hash of the inputs' bytes and of SciPy's and NumPy's versions, in a file
    written by an atomic rename that records the hash of the solution, which is checked on every read.
    """
    import scipy

    mats = [np.ascontiguousarray(m, dtype=float) for m in (A, B, Q, R, S)]
    h = hashlib.sha256(f"dare\0{scipy.__version__}\0{np.__version__}\0".encode())
    for m in mats:
        h.update(f"{m.shape}\0".encode() + m.tobytes())
    path = build.private_dir(build.cache_root() / "mpc") / f"dare-{h.hexdigest()[:32]}.npz"
    try:
        with np.load(path) as data:
            P, digest = data["P"], str(data["sha256"])
        if P.shape == A.shape and hashlib.sha256(P.tobytes()).hexdigest() == digest:
            return P
    except (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile):
        pass  # absent, partial or damaged: solved again and rewritten
    import io

    from scipy.linalg import solve_discrete_are

    from cablesus.output.outputs import atomic_write_bytes

    P = np.ascontiguousarray(solve_discrete_are(*mats[:4], s=mats[4]))
    buf = io.BytesIO()
    np.savez(buf, P=P, sha256=np.array(hashlib.sha256(P.tobytes()).hexdigest()))
    atomic_write_bytes(path, buf.getvalue())
    return P
