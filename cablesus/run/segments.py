"""The segmented runner: one run of the compiled driver, segment by segment, and its one result.

Every run of the compiled driver comes through :func:`run`.  It advances a
generated closed loop (a :class:`Loop`) with :func:`cablesus.run.integrate.integrate`
from t = 0 to t_final, in segments that end where Python has something to do:

* at an event of a hybrid model (its :class:`Modes`; the taut/slack cables of
  cablesus.run.hybrid): the driver stops where a guard turns negative, the
  model resolves the event (a release, an impact) and chooses the next mode,
  and the run goes on from there;
* at a sample of a sampled controller (a :class:`Sampler`; the predictive
  controller of cablesus.mpc.closed_loop): at each t_j = j / rate the callback
  sees the state and sets what the closed loop holds until the next sample.

The stall budget's window (:class:`cablesus.run.integrate.StallWindow`) spans
every segment, samples and events alike: a fresh window per segment would never
fill when segments are short, so a run whose segments pile up (events that
converge in time, or samples that each take many attempts) would never stall.

The result is :class:`cablesus.run.integrate.Result`, for every run: the
records, the mode and sample at each record, how the run ended, the driver's
counts and wall time, and the events.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

import numpy as np

from cablesus.driver_contract import Status
from cablesus.layout import VectorLayout
from cablesus.output.events import Event
from cablesus.run import integrate


class Resolved(NamedTuple):
    """An event resolved: the state and mode to go on from, and what happened; or a rule that ends the run
    there (``stop``: its status and the value it judged, e.g. CHATTERING and the events counted)."""

    x: np.ndarray
    mode: np.ndarray
    events: list[Event]
    stop: tuple[Status, float] | None = None


class Modes(Protocol):
    """A hybrid model's modes, passed to the generated closed loop after its fixed inputs (cablesus.run.hybrid's
    SlackCables: which cables are taut)."""

    def first(self, x: np.ndarray, held: tuple) -> np.ndarray:
        """The mode the run starts in, at state x (``held``: the inputs after the mode)."""

    def resolve(self, t: float, x: np.ndarray, guard: int, mode: np.ndarray, held: tuple) -> Resolved:
        """The event of guard ``guard`` at (t, x) in ``mode``."""


class Hold(NamedTuple):
    """What a sampled controller holds over one sample: the state to go on from (the controller may set its
    own entries), the closed loop's inputs after the mode, and its events (e.g. a fallback)."""

    x: np.ndarray
    inputs: tuple
    events: list[Event]


def spans(rate: float, t_final: float) -> list[tuple[float, float]]:
    """(start, end) of every sample at ``rate`` (Hz) from t = 0 to t_final (the last one cut there)."""
    m = int(math.ceil(t_final * rate * (1 - 1e-12)))
    return [(j / rate, min((j + 1) / rate, t_final)) for j in range(m)]


@dataclass(frozen=True)
class Sampler:
    """A sampled controller: its rate (Hz) and, at each sample j (t = j / rate, state x), what it holds."""

    rate: float
    at: Callable[[int, float, np.ndarray], Hold]


@dataclass(frozen=True)
class Loop:
    """A generated closed loop to run: its name, its inputs after x (before the mode), the layout of x, and
    a hybrid model's modes (None: one mode, e.g. rigid links)."""

    function: str
    inputs: tuple
    layout: VectorLayout
    modes: Modes | None = None


@dataclass
class _Records:
    """The run so far: records, with the mode and sample of each, events, counts and the stall window."""

    t: list[np.ndarray] = field(default_factory=list)
    x: list[np.ndarray] = field(default_factory=list)
    mode: list[np.ndarray] = field(default_factory=list)
    sample: list[np.ndarray] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    counts: np.ndarray = field(default_factory=lambda: np.zeros(3, dtype=np.int64))
    wall: float = 0.0
    window: integrate.StallWindow | None = None
    last: tuple[np.ndarray, np.ndarray | None] | None = None  # the last record's state and mode
    h_next: float | None = None  # the step a sample's segment continues with (None: the driver chooses afresh)

    def add(self, t: np.ndarray, x: np.ndarray, mode: np.ndarray | None, sample: int) -> None:
        self.t.append(t)
        self.x.append(x)
        if mode is not None:
            self.mode.append(np.repeat(mode[None, :], len(t), axis=0))
        self.sample.append(np.full(len(t), sample))
        if len(t):
            self.last = x[-1], mode

    def segment(self, res: integrate.Result, mode: np.ndarray | None, sample: int) -> None:
        """A driver call's records after its first (the state it started from, recorded already)."""
        self.window = res.stall_window
        # a segment that reached its end hands its step size on to the next sample's; after an event or a stop
        # the next segment starts afresh (an impact changes the state, the step that suited it says nothing)
        self.h_next = res.h_next if res.status is Status.DONE else None
        self.counts += (res.n_eval, res.n_accept, res.n_reject)
        self.wall += res.wall_s
        self.add(res.t[1:], res.x[1:], mode, sample)

    def result(self, status: Status, stop_t: float, stop_x: np.ndarray | None, stop_index: int,
               stop_value: float, modes: bool, sampled: bool) -> integrate.Result:
        return integrate.Result(np.concatenate(self.t), np.vstack(self.x), status, stop_t, stop_x, stop_index,
                                stop_value, *self.counts.tolist(), self.wall, self.window,
                                np.vstack(self.mode) if modes else None,
                                np.concatenate(self.sample) if sampled else None, self.events)


def run(loop: Loop, x0: np.ndarray, settings: dict, *, method: str, family=None,
        sampler: Sampler | None = None, progress: Callable[[float], None] | None = None) -> integrate.Result:
    """Run ``loop`` from x0 at t = 0 to ``settings["t_final"]`` (``settings``: the driver's keywords,
    cablesus.scenario.settings.Settings.driver()), through its events and samples (see the module doc).

    With a ``sampler``, x0 is what its first sample sees, and the first record is the state that sample
    holds."""
    t_final = settings["t_final"]
    times = spans(sampler.rate, t_final) if sampler is not None else [(0.0, t_final)]
    rec, mode, x = _Records(), None, x0
    for j, (start, end) in enumerate(times):
        held: tuple = ()
        if sampler is not None:
            x, held, events = sampler.at(j, start, x)
            rec.events += events
        if j == 0:
            mode = loop.modes.first(x, held) if loop.modes is not None else None
            rec.add(np.array([start]), x[None, :], mode, 0)
        stop = _span(loop, rec, x, mode, held, start, {**settings, "t_final": end}, method, family, j, progress)
        if stop is not None:
            return rec.result(*stop, loop.modes is not None, sampler is not None)
        x, mode = rec.last  # the next sample starts where this one ended
    return rec.result(Status.DONE, math.nan, None, -1, math.nan, loop.modes is not None, sampler is not None)


def _span(loop: Loop, rec: _Records, x: np.ndarray, mode: np.ndarray | None, held: tuple, t: float, settings: dict,
          method: str, family, sample: int, progress) -> tuple | None:
    """From (t, x) to settings["t_final"], event by event; None when it got there, else the stop's fields."""
    h_init = rec.h_next  # the last sample's step: a sample changes the held inputs (the controller's own entries
    # of x at most), not the plant's state, so the step that suited the plant goes on suiting it
    while True:
        args = [None, *loop.inputs, *(() if mode is None else (mode,)), *held]
        res = integrate.integrate(loop.function, args, x, loop.layout, method_name=method, family=family, t0=t,
                                  progress=progress, stall_window=rec.window, h_init=h_init, **settings)
        h_init = None
        rec.segment(res, mode, sample)
        if res.status is not Status.EVENT:
            return None if res.status is Status.DONE else (res.status, res.stop_t, res.stop_x, res.stop_index,
                                                           res.stop_value)
        t, x, guard = res.stop_t, res.stop_x, res.stop_index
        resolved = loop.modes.resolve(t, x, guard, mode, held)
        if resolved.stop is not None:
            return resolved.stop[0], t, x, guard, resolved.stop[1]
        x, mode = resolved.x, resolved.mode
        rec.events += resolved.events
        rec.add(np.array([t]), x[None, :], mode, sample)
