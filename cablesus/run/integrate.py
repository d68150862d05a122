"""The one integration driver: compiled Runge--Kutta--Munthe-Kaas over a generated closed loop.

Every run (``simulate``'s and ``sweep``'s, through cablesus.run.segments) comes
here: :func:`integrate` hands a generated function (``closed_loop_signals``,
``closed_loop_mismatch_signals``, a slack or predictive-control closed loop) and
the layout's kinds to the C driver ``cablesus/run/csrc/lie_rk.c``, which takes
every step without Python.  Python only starts it and collects records, in
slices of ``SLICE`` attempts so that a progress bar can move.  The ctypes calls
release the GIL, so a sweep's threads each run their own integration, with
their own steps.

Methods (``docs/integration.md`` says why):

* ``lie-dop853``: Dormand--Prince 8(5,3) in RKMK form, with exact dexp^{-1}
  of so(3), so order 8, the embedded 5th/3rd-order error estimate and the
  7th-order continuous extension all carry over.  The tableau is SciPy's
  (``scipy.integrate.DOP853``), held as constants in ``cablesus/run/tableau.py`` (tested
  bitwise against SciPy's), so SciPy's DOP853 on the same closed loop is a
  like-for-like reference.  Per-step accept/reject with
  Hairer's PI (Lund-stabilised) controller; the record grid comes from the
  dense output, so recording never shortens a step.
* ``rkmk4-fixed``: classical RK4 in the same RKMK form, with h = ``dt``.

Stops, each with one line and the data so far: a non-finite state, a
singular command (min |mu_i| from the FSAL evaluation, so free), a step
below ``DT_MIN``, a state beyond the divergence bounds (``max_speed`` on
every m/s field, ``max_rate`` on every rad/s field), and a stall: a window of
``STALL_WINDOW`` attempts that advances t by less than
``STALL_WINDOW / max_steps_per_second``.  A run of several driver calls (the
slack model's events, the predictive controller's samples: cablesus.run.segments)
goes on in each call with the window the last one ended with (:class:`StallWindow`).

The C <-> Python contract (``lrk_spec``, the statuses, the segment kinds, the
session API) is declared once, in ``cablesus.driver_contract``.
"""

from __future__ import annotations

import ctypes
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cache

import numpy as np

from cablesus import driver_contract as contract
from cablesus.driver_contract import DOUBLE_P, INT_P, KIND_CODE, RUNNING, STOPS, Spec, Status
from cablesus.layout import VectorLayout
from cablesus.model import artifacts, loader
from cablesus.output.events import Event
from cablesus.run import integrators, tableau

DT_MIN = 1e-9
"""A step below this (s) is a collapse: the run stops."""
STALL_WINDOW = 2000
"""Attempts per stall window."""
SLICE = 4000
"""Attempts per driver call (the progress bar's granularity)."""
SAFETY, FAC_MIN, FAC_MAX, BETA = 0.9, 0.333, 6.0, 0.04
"""Hairer's step-size controller: safety factor, bounds on h_new/h, Lund's PI exponent beta."""

EVENT_TOL = 1e-10
"""An event (a guard of a hybrid model turning negative) is located to this, in s."""

@dataclass(frozen=True)
class Method:
    """An explicit Runge--Kutta tableau, with what the adaptive method adds (else None)."""

    name: str
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    adaptive: bool
    E3: np.ndarray | None = None
    E5: np.ndarray | None = None
    A_extra: np.ndarray | None = None
    D: np.ndarray | None = None
    error_order: int = 0


@cache
def method(name: str) -> Method:
    """LIE_DOP853 (SciPy's DOP853 coefficients, cablesus.run.tableau) or RKMK4_FIXED (classical RK4)."""
    if name == integrators.LIE_DOP853:
        A, B, C, E3, E5, A_extra, D = (np.array(getattr(tableau, key), dtype=np.float64)
                                       for key in ("A", "B", "C", "E3", "E5", "A_EXTRA", "D"))
        return Method(name, A, B, C, True, E3, E5, A_extra, D, tableau.ERROR_ESTIMATOR_ORDER)
    if name == integrators.RKMK4_FIXED:
        A = np.zeros((4, 4))
        A[1, 0], A[2, 1], A[3, 2] = 0.5, 0.5, 1.0
        return Method(name, A, np.array([1, 2, 2, 1]) / 6, np.array([0, 0.5, 0.5, 1.0]), False)
    raise ValueError(f"unknown method {name!r}")


def segments(layout: VectorLayout) -> np.ndarray:
    """Rows (kind, x offset, tangent offset, size, rate's x offset): the driver's view of the layout's kinds."""
    rows, t = [], 0
    for f in layout:
        sl = layout.slice(f.name)
        rate = layout.slice(f.rate).start if f.rate else -1
        rows.append((KIND_CODE[f.kind], sl.start, t, f.size, rate))
        t += f.tangent_size
    return np.array(rows, dtype=np.intc).reshape(-1, 5)


def bounds(layout: VectorLayout, max_speed: float, max_rate: float) -> np.ndarray:
    """Per-entry divergence bound: ``max_speed`` on m/s fields, ``max_rate`` on rad/s fields, else none."""
    out = np.full(layout.size, math.inf)
    for f in layout:
        if f.unit == "m/s":
            out[layout.slice(f.name)] = max_speed
        elif f.unit == "rad/s":
            out[layout.slice(f.name)] = max_rate
    return out


@dataclass(frozen=True)
class StallWindow:
    """The stall budget's window in progress: its attempts so far, and the time it began.

    A run continued in a new driver call (cablesus.run.segments: at an event of the slack model, at a sample
    of the predictive controller) goes on with the window it ended with, so that short segments piling up
    still stall: each call would otherwise open a fresh window, and never fill it."""

    attempts: int
    t_start: float


@dataclass
class Result:
    """A run's records and how it ended: one driver call's (:func:`integrate`) or a whole run's, segment by
    segment (cablesus.run.segments: the slack model's modes and events, the predictive controller's samples).
    Every run of the compiled driver reports this one type."""

    t: np.ndarray           # recorded times
    x: np.ndarray           # recorded states, one row each
    status: Status          # DONE or another stop (a str enum: compares equal to its name)
    stop_t: float           # where the stop was met (nan if done)
    stop_x: np.ndarray | None  # the offending state of a singular/bound stop (an event's state)
    stop_index: int         # the x entry of a bound stop (an event's guard)
    stop_value: float       # min |mu| of a singular stop, the entry's value of a bound stop
    n_eval: int
    n_accept: int
    n_reject: int
    wall_s: float           # wall seconds in the driver
    stall_window: StallWindow | None = None  # the window in progress at the end (None: not a driver run)
    mode: np.ndarray | None = None    # (n, N) per record: which cables are taut (1.0) in the slack model; None: rigid
    sample: np.ndarray | None = None  # per record: the index of the controller's sample in force; None: not sampled
    events: list[Event] = field(default_factory=list)  # what the run met (releases, impacts, fallbacks), in order
    h_next: float = math.nan  # the step the driver would take next (lrk_h_next): where a continuation starts


def _driver() -> ctypes.CDLL:
    return contract.declare(loader.driver())


def _stall_window(lib: ctypes.CDLL, session: int) -> StallWindow:
    attempts, t_start = ctypes.c_long(0), ctypes.c_double(0.0)
    lib.lrk_stall_window(session, ctypes.byref(attempts), ctypes.byref(t_start))
    return StallWindow(attempts.value, t_start.value)


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(DOUBLE_P)


class _Pinned:
    """The arrays the C reads by pointer, kept alive here until the run ends."""

    def __init__(self) -> None:
        self.arrays: list = []

    def __call__(self, a, dtype=np.float64) -> np.ndarray:
        a = np.ascontiguousarray(a, dtype=dtype)
        self.arrays.append(a)
        return a

    def ptr(self, a):
        """A pointer to a float64 copy of ``a`` that lives as long as this."""
        return _ptr(self(a))


def record_grid(t_final: float, record_dt: float) -> np.ndarray:
    """0, record_dt, 2 record_dt, ... and t_final itself, without a near-duplicate last point."""
    n = int(np.floor(t_final / record_dt * (1 - 1e-12)))
    grid = np.append(record_dt * np.arange(n + 1), t_final)
    return grid[np.concatenate([np.diff(grid) > 1e-12 * t_final, [True]])]


def check_args(function: str, info: dict, args: Sequence[np.ndarray | None], x0: np.ndarray,
               layout: VectorLayout) -> None:
    """Refuse arguments whose sizes are not the manifest's: the C reads these buffers blindly."""
    in_names = [a["name"] for a in info["inputs"]]
    if len(args) != len(in_names) or args[in_names.index("x")] is not None:
        raise ValueError(f"{function} takes {in_names}, with None for x; got {len(args)} arguments")
    for name, spec, a in zip(in_names, info["inputs"], args):
        want = spec["shape"][0] * spec["shape"][1]
        if name == "x":
            if np.size(x0) != want or layout.size != want:
                raise ValueError(f"{function}: x has {want} entries; x0 has {np.size(x0)}, the layout {layout.size}")
        elif np.size(a) != want:
            raise ValueError(f"{function}: {name} needs {want} entries, got {np.size(a)}")


def _function_spec(spec: Spec, function: str, info: dict, args: Sequence[np.ndarray | None], layout: VectorLayout,
                   family, pin: _Pinned) -> None:
    """The generated function, its fixed inputs and outputs, and the layout's segments."""
    in_names = [a["name"] for a in info["inputs"]]
    out_names = [a["name"] for a in info["outputs"]]
    sym = loader.c_function(function, family)
    fixed = (DOUBLE_P * len(args))()
    for j, a in enumerate(args):
        fixed[j] = pin.ptr(a) if a is not None else None
    spec.eval, spec.work, spec.checkout, spec.release = sym["eval"], sym["work"], sym["checkout"], sym["release"]
    spec.n_in, spec.n_out, spec.x_arg = len(in_names), len(out_names), in_names.index("x")
    spec.xdot_out, spec.minmu_out = out_names.index("xdot"), out_names.index("min_mu")
    spec.fixed_args = fixed
    pin.arrays.append(fixed)
    seg = pin(segments(layout), np.intc)
    col = [pin(seg[:, j], np.intc) for j in range(5)]
    spec.nx, spec.nt, spec.nseg = layout.size, layout.tangent_size, len(seg)
    spec.seg_kind, spec.seg_x, spec.seg_t, spec.seg_n, spec.seg_rate = (c.ctypes.data_as(INT_P) for c in col)
    spec.guard_out = out_names.index("guard") if "guard" in out_names else -1
    spec.n_guard = info["outputs"][spec.guard_out]["shape"][0] if spec.guard_out >= 0 else 0
    spec.event_tol = EVENT_TOL


def _method_spec(spec: Spec, m: Method, *, rtol: float, atol: float, dt: float, dt_max: float, t_final: float,
                 pin: _Pinned, h_init: float | None = None) -> None:
    """The tableau and the step-size control; ``h_init``: an adaptive method's first step (None: Hairer's)."""
    s = m.A.shape[0]
    nk = s + 1 + (0 if m.A_extra is None else m.A_extra.shape[0])
    spec.stages = s
    spec.A, spec.B, spec.C = pin.ptr(m.A), pin.ptr(m.B), pin.ptr(m.C)
    spec.adaptive = int(m.adaptive)
    if m.adaptive:
        spec.E3, spec.E5 = pin.ptr(m.E3), pin.ptr(m.E5)
        spec.n_extra = m.A_extra.shape[0]
        spec.A_extra = pin.ptr(m.A_extra[:, :nk])
        spec.D, spec.n_dense = pin.ptr(m.D[:, :nk]), m.D.shape[0]
        spec.err_exponent = 1.0 / (m.error_order + 1)
        spec.h_init = 0.0 if h_init is None else h_init  # the driver caps it at h_max
    else:
        spec.h_init = dt  # the fixed step is dt itself: dt_max does not apply
    spec.rtol, spec.atol, spec.h_min, spec.t_final = rtol, atol, DT_MIN, t_final
    spec.h_max = dt_max if m.adaptive else math.inf
    spec.safety, spec.fac_min, spec.fac_max, spec.beta = SAFETY, FAC_MIN, FAC_MAX, BETA


def _stops_spec(spec: Spec, m: Method, layout: VectorLayout, *, min_tension_command: float, max_speed: float,
                max_rate: float, max_steps_per_second: float, window: StallWindow, pin: _Pinned) -> None:
    """The stops: a singular command, the divergence bounds, the stall budget (and the window carried in)."""
    spec.min_mu = min_tension_command
    spec.bound = pin.ptr(bounds(layout, max_speed, max_rate))
    spec.stall_window = STALL_WINDOW if m.adaptive else 0  # a fixed step cannot stall
    spec.stall_min_dt = STALL_WINDOW / max_steps_per_second
    spec.stall_attempts0, spec.stall_t0 = window.attempts, window.t_start


def integrate(function: str, args: Sequence[np.ndarray | None], x0: np.ndarray, layout: VectorLayout, *,
              method_name: str, t_final: float, record_dt: float, rtol: float, atol: float, dt: float,
              dt_max: float, min_tension_command: float, max_speed: float, max_rate: float,
              max_steps_per_second: float, progress: Callable[[float], None] | None = None,
              family=None, t0: float = 0.0, stall_window: StallWindow | None = None,
              h_init: float | None = None) -> Result:
    """Integrate ``function``'s ``xdot`` from x0 at t0 to t_final (see the module doc): one driver call.

    ``args`` are the generated function's inputs in order, with ``None`` in the
    state's slot; its outputs must include ``xdot`` and ``min_mu``.  ``family`` is the generated family
    (cablesus.model.family; None: generated/).  A function with a ``guard`` output (a hybrid model's mode)
    ends with status "event" where a guard turns negative: ``stop_t``, ``stop_x`` and ``stop_index`` (the
    guard) give the event, located to EVENT_TOL on the dense output, and the records run up to it.
    ``stall_window`` (a previous call's ``Result.stall_window``) continues that call's stall window; None opens
    a fresh one at t0.  ``h_init`` (an adaptive method's first step; a previous call's ``Result.h_next``)
    continues that call's step size; None: Hairer's choice from x0.  A run of several calls is
    cablesus.run.segments'.
    """
    m = method(method_name)
    info = artifacts.manifest(family)["functions"][function]
    check_args(function, info, args, x0, layout)
    pin = _Pinned()
    spec = Spec()
    _function_spec(spec, function, info, args, layout, family, pin)
    _method_spec(spec, m, rtol=rtol, atol=atol, dt=dt, dt_max=dt_max, t_final=t_final, pin=pin, h_init=h_init)
    _stops_spec(spec, m, layout, min_tension_command=min_tension_command, max_speed=max_speed, max_rate=max_rate,
                max_steps_per_second=max_steps_per_second, window=stall_window or StallWindow(0, t0), pin=pin)
    # adaptive: the grid times themselves (dense output); fixed: the first step end at or after each
    grid = record_grid(t_final, record_dt)
    rec_t = pin(grid[grid > t0 * (1 + 1e-15) + 1e-300])
    return _drive(spec, t0, pin(x0), rec_t, t_final, layout.size, progress)


def _drive(spec: Spec, t0: float, x0: np.ndarray, rec_t: np.ndarray, t_final: float, nx: int,
           progress: Callable[[float], None] | None) -> Result:
    """One driver session from (t0, x0): its records at ``rec_t`` (and at the stop), how it ended, its counts."""
    rec_x = np.full((len(rec_t), nx), np.nan)
    rec_tout = np.full(len(rec_t), np.nan)
    nxt = ctypes.c_long(0)
    lib = _driver()
    started = time.perf_counter()
    S = lib.lrk_new(ctypes.byref(spec), t0, _ptr(x0))
    if not S:
        raise MemoryError("the integrator could not allocate its work arrays")
    try:
        status = lib.lrk_status(S)
        while status == RUNNING:
            status = lib.lrk_advance(S, t_final, SLICE, _ptr(rec_t), len(rec_t), ctypes.byref(nxt),
                                     _ptr(rec_x), _ptr(rec_tout))
            if progress is not None:
                progress(lib.lrk_t_now(S))
        wall = time.perf_counter() - started
        counts = (ctypes.c_long * 3)()
        lib.lrk_counts(S, counts)
        n = nxt.value
        t_rec = np.concatenate([[t0], rec_tout[:n]])
        x_rec = np.vstack([x0[None, :], rec_x[:n]])
        t_now = lib.lrk_t_now(S)
        status = STOPS[status]
        if status is not Status.DONE and t_now > t_rec[-1]:  # keep the last good state too
            t_rec = np.append(t_rec, t_now)
            x_rec = np.vstack([x_rec, np.ctypeslib.as_array(lib.lrk_x_now(S), (nx,)).copy()])
        stop_x = None
        if status in (Status.SINGULAR, Status.BOUND, Status.EVENT):
            stop_x = np.ctypeslib.as_array(lib.lrk_x_stop(S), (nx,)).copy()
        keepers = np.concatenate([np.diff(t_rec) > 0, [True]]) if len(t_rec) > 1 else np.ones(1, bool)
        keepers[0] = True
        return Result(t_rec[keepers], x_rec[keepers], status,
                      math.nan if status is Status.DONE else lib.lrk_stop_t(S), stop_x,
                      lib.lrk_stop_index(S), lib.lrk_stop_value(S), counts[0], counts[1], counts[2], wall,
                      _stall_window(lib, S), h_next=lib.lrk_h_next(S))
    finally:
        lib.lrk_free(S)
