"""Trajectory files, written atomically: a temporary file in the target folder, then rename."""

from __future__ import annotations

import io
import os
import tempfile
from pathlib import Path

import numpy as np

from cablesus.layout import DIRECTION, for_state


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
        complete=np.array(traj.complete), stop_reason=np.array(traj.stop_reason),
        events=np.array([e.message for e in traj.events], dtype=str),
        **({"reference": traj.reference, "mpc_t": traj.mpc.t, "mpc_solve_time": traj.mpc.solve_time,
            "mpc_iterations": traj.mpc.iterations.astype(np.int64), "mpc_status": traj.mpc.status.astype(np.int64)}
           if traj.mpc is not None else {}))


def npz_bytes(traj, sig: dict[str, np.ndarray], sc) -> bytes:
    buf = io.BytesIO()
    np.savez_compressed(buf, **run_arrays(traj, sig, sc))
    return buf.getvalue()


def csv_bytes(traj, sig: dict[str, np.ndarray]) -> bytes:
    lay = for_state(traj.x.shape[1])
    header = (["t"] + lay.x.entry_names() + lay.u.entry_names()
              + [f"mu_{i}[{j}]" for i, q in enumerate(lay.x.of_kind(DIRECTION)) for j in range(q.size)]
              + [f"tension_{i}" for i in lay.quadrotors()])
    table = np.column_stack([traj.t, traj.x, sig["u"], sig["tension"], sig["cable_tension"]])
    buf = io.StringIO()
    buf.write(",".join(header) + "\n")
    np.savetxt(buf, table, delimiter=",", fmt="%.17g")
    return buf.getvalue().encode()
