"""Trajectory files, written atomically: a temporary file in the target folder, then rename."""

from __future__ import annotations

import io
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from cablesus.layout import DIRECTION, ROTORS_PER_QUADROTOR, for_state
from cablesus.output.events import Event, EventKind


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp's 0600 is for the temporary, not the result
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def run_arrays(traj, sig: dict[str, np.ndarray], sc) -> dict[str, np.ndarray]:
    """A run as the trajectory file's arrays (docs/interface.md): what npz files and the viewer hold."""
    return dict(
        t=traj.t, x=traj.x, u=sig["u"], tension=sig["tension"], thrust=sig["thrust"],
        cable_tension=sig["cable_tension"], e_R=sig["e_R"], e_W=sig["e_W"], scenario=np.array(sc.toml()),
        p=sc.p, k=sc.k,  # what the run used, so that a reader (the viewer) need not validate the scenario again
        min_quad_distance=sig["min_quad_distance"],
        **({"cable_taut": traj.cables["cable_taut"], "distance": traj.cables["distance"]} if traj.cables else {}),
        **({name: sig[name] for name in ROTOR_KEYS} if "saturated" in sig else {}),
        complete=np.array(traj.complete), stop_reason=np.array(traj.stop_reason),
        events=np.array([e.message for e in traj.events], dtype=str), **event_arrays(traj.events),
        **({"reference": traj.reference, "mpc_t": traj.mpc.t, "mpc_solve_time": traj.mpc.solve_time,
            "mpc_iterations": traj.mpc.iterations.astype(np.int64), "mpc_status": traj.mpc.status.astype(np.int64)}
           if traj.mpc is not None else {}))


ROTOR_KEYS = ("rotor_thrust", "rotor_command", "saturated")
"""A run with rotors ([quadrotor.rotors]): the actual thrusts (n x 4N; quadrotor i's rotor j at 4 i + j), what
the motors are asked for after desaturation and clipping (n x 4N) and which quadrotors are saturated (n x N)."""

EVENT_KEYS = ("event_kind", "event_t", "event_data")
"""The events as data, one entry per entry of ``events`` (its message), in the same order."""


def _plain(value):
    """A NumPy number or array as the JSON value it stands for (json.dumps' ``default``)."""
    if isinstance(value, (np.generic, np.ndarray)):
        return value.tolist()
    raise TypeError(f"event data holds a {type(value).__name__}, not a number or a list of numbers")


def event_arrays(events: list[Event]) -> dict[str, np.ndarray]:
    """The events as three arrays beside their messages: ``event_kind`` (str), ``event_t`` (float64) and
    ``event_data`` (str, one JSON object per event: its ``data``).  Plain strings and floats, so a reader
    needs neither pickle nor cablesus; JSON because each kind has its own numbers."""
    return {"event_kind": np.array([str(e.kind) for e in events], dtype=str),
            "event_t": np.array([e.t for e in events], dtype=np.float64),
            "event_data": np.array([json.dumps(e.data, default=_plain) for e in events], dtype=str)}


def read_events(run: dict) -> list[Event] | None:
    """The events of a trajectory file's arrays, or None for a file written before they were stored as data
    (``events`` alone).  A kind this version does not know is kept as its string.  ValueError, in one line,
    for arrays that do not agree."""
    if not all(key in run for key in EVENT_KEYS):
        return None
    kinds, ts, data = (np.atleast_1d(np.asarray(run[key])) for key in EVENT_KEYS)
    messages = np.atleast_1d(np.asarray(run.get("events", np.array([], dtype=str))))
    if not len(kinds) == len(ts) == len(data) == len(messages):
        raise ValueError(f"events: {len(messages)} messages but {len(kinds)} kinds, {len(ts)} times and "
                         f"{len(data)} data")
    known = {kind.value: kind for kind in EventKind}
    out = []
    for kind, t, text, message in zip(kinds.tolist(), ts.tolist(), data.tolist(), messages.tolist()):
        try:
            values = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"event_data: not a JSON object ({exc.msg})") from None
        if not isinstance(values, dict):
            raise ValueError("event_data: not a JSON object")
        out.append(Event(float(t), known.get(kind, kind), str(message), values))
    return out


def npz_bytes(traj, sig: dict[str, np.ndarray], sc) -> bytes:
    buf = io.BytesIO()
    np.savez_compressed(buf, **run_arrays(traj, sig, sc))
    return buf.getvalue()


def csv_bytes(traj, sig: dict[str, np.ndarray]) -> bytes:
    lay = for_state(traj.x.shape[1])
    header = (["t"] + lay.x.entry_names() + lay.u.entry_names()
              + [f"mu_{i}[{j}]" for i, q in enumerate(lay.x.of_kind(DIRECTION)) for j in range(q.size)]
              + [f"tension_{i}" for i in lay.quadrotors()])
    columns = [traj.t, traj.x, sig["u"], sig["tension"], sig["cable_tension"]]
    if "saturated" in sig:  # with rotors: each rotor's thrust and command, each quadrotor's saturation (0/1)
        header += [f"{name}_{i}[{j}]" for name in ROTOR_KEYS[:2] for i in lay.quadrotors()
                   for j in range(ROTORS_PER_QUADROTOR)]
        header += [f"saturated_{i}" for i in lay.quadrotors()]
        columns += [sig["rotor_thrust"], sig["rotor_command"], sig["saturated"].astype(float)]
    table = np.column_stack(columns)
    buf = io.StringIO()
    buf.write(",".join(header) + "\n")
    np.savetxt(buf, table, delimiter=",", fmt="%.17g")
    return buf.getvalue().encode()
