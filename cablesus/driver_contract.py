"""The contract between ``cablesus/run/csrc/lie_rk.c`` and Python, declared once.

The spec struct that Python fills in, the statuses a session ends with and
the segment kinds of a state are declared here as data.  Both sides are
generated from it: the ctypes mirror (:class:`Spec`, :func:`declare`) and the
C header ``cablesus/run/csrc/lie_rk_spec.h`` that lie_rk.c includes
(:func:`spec_header`; ``python -m cablesus.driver_contract`` rewrites it, and a
test checks the committed one, the C compiler's offsets and every code).
"""

from __future__ import annotations

import ctypes
import enum
from collections.abc import Sequence
from pathlib import Path

from cablesus.layout import DIRECTION, ROTATION, VECTOR

SPEC_HEADER = Path(__file__).resolve().parent / "run" / "csrc" / "lie_rk_spec.h"

SEGMENT_KINDS = (VECTOR, ROTATION, DIRECTION)
"""The layout's kinds in the driver's segment codes (the index): C's SEG_VECTOR, SEG_ROTATION, SEG_DIRECTION."""

STATUSES: tuple[tuple[str, str], ...] = (
    ("running", "the attempt budget is used: call again"),
    ("done", "t_final reached"),
    ("nonfinite", "a non-finite state"),
    ("singular", "min |mu_i| below min_mu at a new state"),
    ("collapse", "a step below h_min"),
    ("stalled", "a stall window advanced t by less than stall_min_dt"),
    ("bound", "|x_i| beyond bound_i at a new state"),
    ("failed", "the generated function failed to evaluate"),
    ("event", "a guard turned negative"),
)
"""The driver's statuses, in code order (C's LRK_RUNNING, LRK_DONE, ...), each with what it means."""

SPEC: tuple[tuple[str, tuple[tuple[str, str, str], ...]], ...] = (
    ("the generated function: its CasADi C API", (
        ("eval", "void *", "int (*)(const double **arg, double **res, cs_int *iw, double *w, int mem)"),
        ("work", "void *", "int (*)(cs_int *sz_arg, cs_int *sz_res, cs_int *sz_iw, cs_int *sz_w)"),
        ("checkout", "void *", "int (*)(void); NULL: memory slot 0"),
        ("release", "void *", "void (*)(int); NULL: nothing to release"),
        ("n_in", "int", "inputs"),
        ("n_out", "int", "outputs"),
        ("x_arg", "int", "the state's input"),
        ("xdot_out", "int", "the xdot output"),
        ("minmu_out", "int", "the min |mu| output; < 0: none"),
        ("fixed_args", "const double **", "n_in pointers; the x slot is ignored"),
    )),
    ("the layout", (
        ("nx", "int", "state entries"),
        ("nt", "int", "local coordinates"),
        ("nseg", "int", "segments"),
        ("seg_kind", "const int *", "nseg: each segment's SEG_* kind"),
        ("seg_x", "const int *", "nseg: its offset in x"),
        ("seg_t", "const int *", "nseg: its offset in the local coordinates"),
        ("seg_n", "const int *", "nseg: its size in x"),
        ("seg_rate", "const int *", "nseg: its rate's offset in x; < 0: none (a vector)"),
    )),
    ("the method", (
        ("stages", "int", "s; K has s+1 rows (the last is the FSAL stage)"),
        ("A", "const double *", "s x s, row major"),
        ("B", "const double *", "s"),
        ("C", "const double *", "s"),
        ("adaptive", "int", "1: error control with E3/E5 (DOP853 form); 0: fixed h"),
        ("E3", "const double *", "s+1"),
        ("E5", "const double *", "s+1"),
        ("n_extra", "int", "dense output: extra stages (3 for DOP853)"),
        ("A_extra", "const double *", "n_extra x (s+1+n_extra)"),
        ("D", "const double *", "n_dense x (s+1+n_extra)"),
        ("n_dense", "int", "rows of D (4 for DOP853)"),
        ("err_exponent", "double", "1/(order of the error estimator + 1)"),
    )),
    ("settings", (
        ("rtol", "double", "relative tolerance"),
        ("atol", "double", "absolute tolerance"),
        ("h_init", "double", "first step; <= 0: Hairer's choice (the fixed method's h)"),
        ("h_max", "double", "largest step"),
        ("h_min", "double", "a smaller step is a collapse"),
        ("t_final", "double", "the run's end"),
        ("safety", "double", "step-size controller: safety factor"),
        ("fac_min", "double", "smallest h_new/h"),
        ("fac_max", "double", "largest h_new/h"),
        ("beta", "double", "Lund's PI exponent"),
        ("min_mu", "double", "stop when min |mu_i| < this"),
        ("bound", "const double *", "nx: stop when |x_i| > bound_i (inf: none)"),
        ("stall_window", "long", "attempts per stall window; 0: no stall stop"),
        ("stall_min_dt", "double", "t must advance by this per window"),
        ("stall_attempts0", "long", "attempts already in the window at the start (carried over a restart)"),
        ("stall_t0", "double", "where that window began (a fresh run: its t0)"),
    )),
    ("events (hybrid models): a guard output that turns negative ends the run at its root", (
        ("guard_out", "int", "< 0: none"),
        ("n_guard", "int", "guard entries"),
        ("event_tol", "double", "the root is located to this, in t"),
    )),
)
"""``lrk_spec``, what Python fills in: (group, ((field, C type, meaning), ...)), in the struct's order."""

_P = ctypes.c_void_p
DOUBLE_P, INT_P = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int)
"""The pointer types the session API and the spec's arrays take."""
_C_TYPES = {"void *": _P, "int": ctypes.c_int, "long": ctypes.c_long, "double": ctypes.c_double,
            "const int *": INT_P, "const double *": DOUBLE_P, "const double **": ctypes.POINTER(DOUBLE_P)}

PYTHON_STATUSES: tuple[tuple[str, str], ...] = (
    ("chattering", "more than hybrid.CHATTER_EVENTS events within hybrid.CHATTER_WINDOW (the hybrid run's rule)"),
)
"""How a run can end beyond the driver's statuses: set in Python, between driver calls (no C code)."""


class NamedEnum(str, enum.Enum):
    """A str enum that prints as its value (``done``, not ``Status.DONE``): the base of every status and
    kind the runtime reports (Status here, cablesus.output.events.EventKind, cablesus.sweep.RunStatus)."""

    def __str__(self) -> str:
        return self.value


Status = NamedEnum("Status", [(name.upper(), name) for name, _ in (*STATUSES, *PYTHON_STATUSES)], module=__name__)
Status.__doc__ = ("How a run ends (or RUNNING): the driver's statuses, whose ``code`` is C's LRK_* value "
                  "(STATUSES' order), then PYTHON_STATUSES (``code`` None).")
for _code, _member in enumerate(Status):
    _member.code = _code if _code < len(STATUSES) else None
RUNNING = Status.RUNNING.code
STOPS = {member.code: member for member in Status if member.code is not None and member is not Status.RUNNING}
"""The driver's statuses that end a run, by code ("done" among them)."""
KIND_CODE = {kind: code for code, kind in enumerate(SEGMENT_KINDS)}
"""A layout kind's segment code (C's SEG_*)."""


class Spec(ctypes.Structure):
    """``lrk_spec``, built from SPEC."""

    _fields_ = [(name, _C_TYPES[c_type]) for _, fields in SPEC for name, c_type, _ in fields]


def _c_enum(prefix: str, names: Sequence[str], docs: Sequence[str]) -> list[str]:
    rows = [f"  {prefix}{name.upper()} = {code},{f' /* {doc} */' if doc else ''}"
            for code, (name, doc) in enumerate(zip(names, docs))]
    return ["enum {", *rows, "};"]


def spec_header() -> str:
    """The text of ``cablesus/run/csrc/lie_rk_spec.h``: the contract of SEGMENT_KINDS, STATUSES and SPEC in C."""
    lines = ["/* Generated from cablesus/driver_contract.py (SEGMENT_KINDS, STATUSES, SPEC) -- do not edit.",
             " * Change the declaration there, then run: python -m cablesus.driver_contract */",
             "#ifndef CABLESUS_LIE_RK_SPEC_H", "#define CABLESUS_LIE_RK_SPEC_H", "",
             "/* segment kinds: how a segment of the state moves (cablesus.layout's kinds) */",
             *_c_enum("SEG_", SEGMENT_KINDS, [""] * len(SEGMENT_KINDS)), "",
             "/* the statuses of a session (lrk_status, lrk_advance) */",
             *_c_enum("LRK_", [name for name, _ in STATUSES], [doc for _, doc in STATUSES]), "",
             "/* what Python fills in (cablesus/driver_contract.py builds its ctypes mirror from the same",
             "   declaration) */",
             "typedef struct {"]
    for group, fields in SPEC:
        lines.append(f"  /* {group} */")
        lines += [f"  {c_type}{'' if c_type.endswith('*') else ' '}{name}; /* {doc} */" for name, c_type, doc in fields]
    lines += ["} lrk_spec;", "", "#endif", ""]
    return "\n".join(lines)


def declare(lib: ctypes.CDLL) -> ctypes.CDLL:
    """Give the session API of a loaded driver its C signatures (once per library)."""
    if not getattr(lib, "_cablesus_typed", False):
        lib.lrk_new.restype = _P
        lib.lrk_new.argtypes = [ctypes.POINTER(Spec), ctypes.c_double, DOUBLE_P]
        lib.lrk_free.argtypes = [_P]
        lib.lrk_advance.restype = ctypes.c_int
        lib.lrk_advance.argtypes = [_P, ctypes.c_double, ctypes.c_long, DOUBLE_P, ctypes.c_long,
                                    ctypes.POINTER(ctypes.c_long), DOUBLE_P, DOUBLE_P]
        for name in ("lrk_t_now", "lrk_stop_t", "lrk_stop_value", "lrk_h_next"):
            getattr(lib, name).restype = ctypes.c_double
            getattr(lib, name).argtypes = [_P]
        for name in ("lrk_x_now", "lrk_x_stop"):
            getattr(lib, name).restype = DOUBLE_P
            getattr(lib, name).argtypes = [_P]
        for name in ("lrk_stop_index", "lrk_status"):
            getattr(lib, name).restype = ctypes.c_int
            getattr(lib, name).argtypes = [_P]
        lib.lrk_counts.argtypes = [_P, ctypes.POINTER(ctypes.c_long)]
        lib.lrk_stall_window.argtypes = [_P, ctypes.POINTER(ctypes.c_long), DOUBLE_P]
        lib._cablesus_typed = True
    return lib


def main() -> int:
    """``python -m cablesus.driver_contract``: write cablesus/run/csrc/lie_rk_spec.h from the declaration here."""
    SPEC_HEADER.write_text(spec_header())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
