"""The paper's six figures, plus cable tensions and quadrotor attitude errors (and, with rotors, the rotors'
thrusts against their bounds); a sweep's convergence map and histograms (PNG)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from cablesus.layout import ROTORS_PER_QUADROTOR, for_state


def quaternion(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (w, x, y, z), sign-continuous along the trajectory."""
    out = np.empty((len(R), 4))
    for n, M in enumerate(R):
        tr = np.trace(M)
        if tr > 0:
            s = 2 * np.sqrt(1 + tr)
            q = [s / 4, (M[2, 1] - M[1, 2]) / s, (M[0, 2] - M[2, 0]) / s, (M[1, 0] - M[0, 1]) / s]
        else:
            i = int(np.argmax(np.diag(M)))
            j, k = (i + 1) % 3, (i + 2) % 3
            s = 2 * np.sqrt(1 + M[i, i] - M[j, j] - M[k, k])
            q = np.empty(4)
            q[0] = (M[k, j] - M[j, k]) / s
            q[1 + i] = s / 4
            q[1 + j] = (M[j, i] + M[i, j]) / s
            q[1 + k] = (M[k, i] + M[i, k]) / s
        q = np.asarray(q)
        if n and q @ out[n - 1] < 0:
            q = -q
        out[n] = q
    return out


def _save(fig, folder: Path, name: str, written: list[Path]) -> None:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path = folder / f"{name}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(path)


def write_plots(folder: Path, t: np.ndarray, x: np.ndarray, sig: dict[str, np.ndarray], mpc=None,
                reference: np.ndarray | None = None, p: np.ndarray | None = None) -> list[Path]:
    """The run's figures; a predictive-control run (``mpc``: cablesus.mpc.closed_loop.MPCRun, ``reference``: (n, 3))
    adds the plate's position against its reference and the solve times; a run with rotors (``sig`` has
    ``rotor_thrust``; ``p``: the run's parameters, for the bounds) adds the rotors' thrusts."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    lay = for_state(x.shape[1])
    xs = lay.x.unpack(x)
    figures = [
        ("plate_attitude_quaternion", "plate attitude quaternion", "", quaternion(xs["R_p"]), ["w", "x", "y", "z"]),
        ("plate_angular_velocity", "plate angular velocity Ω_p (body)", "rad/s", xs["W_p"], ["x", "y", "z"]),
        ("plate_position", "plate position o_p", "m", xs["o_p"], ["x", "y", "z"]),
        ("plate_velocity", "plate velocity ȯ_p", "m/s", xs["v_p"], ["x", "y", "z"]),
        ("ball_position", "ball position r_b (plate frame)", "m", xs["r_b"], ["x", "y"]),
        ("ball_velocity", "ball velocity ṙ_b (plate frame)", "m/s", xs["v_b"], ["x", "y"]),
    ]
    written = []
    for name, title, unit, data, labels in figures:
        fig, ax = plt.subplots(figsize=(7, 4))
        for j, lab in enumerate(labels):
            ax.plot(t, data[:, j], label=lab)
        ax.set(title=title, xlabel="time [s]", ylabel=f"[{unit}]" if unit else "")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best")
        _save(fig, folder, name, written)

    fig, ax = plt.subplots(figsize=(7, 4))
    for i in lay.quadrotors():
        line, = ax.plot(t, sig["cable_tension"][:, i], label=f"cable {i} actual")
        ax.plot(t, np.linalg.norm(sig["tension"][:, 3 * i:3 * i + 3], axis=1), "--", color=line.get_color(),
                label=f"|μ_{i}| desired")
    ax.axhline(0, color="k", lw=0.8)
    title = "cable tensions (negative: the rigid cable pushes; a real one would go slack)"
    if "cable_taut" in sig:  # the slack-cable model: shade each cable's slack phases
        title = "cable tensions (slack-cable model; shaded: slack)"
        from cablesus.output.events import runs

        for i in lay.quadrotors():
            for a, b in runs(~sig["cable_taut"][:, i]):
                ax.axvspan(t[a], t[b], color=f"C{i}", alpha=0.15, lw=0)
    ax.set(title=title, xlabel="time [s]", ylabel="[N]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    _save(fig, folder, "cable_tensions", written)

    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for i in lay.quadrotors():
        axes[0].semilogy(t, np.linalg.norm(sig["e_R"][:, 3 * i:3 * i + 3], axis=1) + 1e-16, label=f"quad {i}")
        axes[1].semilogy(t, np.linalg.norm(sig["e_W"][:, 3 * i:3 * i + 3], axis=1) + 1e-16, label=f"quad {i}")
    axes[0].set(title="quadrotor attitude errors", ylabel="|e_R|")
    axes[1].set(xlabel="time [s]", ylabel="|e_Ω| [rad/s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    _save(fig, folder, "quadrotor_attitude_errors", written)
    if "rotor_thrust" in sig and p is not None:
        _rotor_thrusts(folder, t, sig, lay.p.unpack(p), lay.quadrotors(), written)
    if mpc is not None:
        fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
        for j, lab in enumerate("xyz"):
            line, = axes[0].plot(t, xs["o_p"][:, j], label=f"o_p {lab}")
            axes[0].plot(t, reference[:, j], "--", color=line.get_color(), label=f"reference {lab}")
        axes[0].set(title="plate position against its reference", ylabel="[m]")
        axes[1].semilogy(t, np.linalg.norm(xs["o_p"] - reference, axis=1) + 1e-16)
        axes[1].set(xlabel="time [s]", ylabel="|o_p - reference| [m]")
        for ax in axes:
            ax.grid(True, alpha=0.3)
        axes[0].legend(loc="best", fontsize=8, ncol=2)
        _save(fig, folder, "plate_position_tracking", written)
        fig, ax = plt.subplots(figsize=(7, 4))
        ms = mpc.solve_time * 1e3
        ax.plot(mpc.t, ms, ".", ms=3, label="solve")
        bad = mpc.status != 0
        if bad.any():
            ax.plot(mpc.t[bad], ms[bad], "rx", label="failed (fallback)")
        ax.axhline(np.median(ms), color="k", lw=0.8, label=f"median {np.median(ms):.2f} ms")
        ax.set(title="MPC solve time per sample", xlabel="time [s]", ylabel="[ms]", yscale="log")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
        _save(fig, folder, "mpc_solve_time", written)
    return written


def _rotor_thrusts(folder: Path, t: np.ndarray, sig: dict[str, np.ndarray], ps: dict[str, np.ndarray],
                   quads: range, written: list[Path]) -> None:
    """One panel per quadrotor: each rotor's actual thrust (solid) and command (dotted), the rotors' bounds
    (dashed), the saturated intervals shaded."""
    import matplotlib.pyplot as plt

    from cablesus.output.events import runs

    fig, axes = plt.subplots(len(quads), 1, figsize=(7, 1.9 * len(quads) + 0.6), sharex=True, squeeze=False)
    for i, ax in zip(quads, axes[:, 0]):
        for j in range(ROTORS_PER_QUADROTOR):
            col = ROTORS_PER_QUADROTOR * i + j
            line, = ax.plot(t, sig["rotor_thrust"][:, col], lw=1.0, label=f"rotor {j}")
            ax.plot(t, sig["rotor_command"][:, col], ":", lw=0.8, color=line.get_color())
        for name in ("thrust_min", "thrust_max"):
            ax.axhline(float(ps[f"{name}_{i}"][0]), color="k", ls="--", lw=0.8)
        for a, b in runs(sig["saturated"][:, i]):
            ax.axvspan(t[a], t[b], color="tab:red", alpha=0.15, lw=0)
        ax.set(ylabel=f"quad {i} [N]")
        ax.grid(True, alpha=0.3)
    axes[0, 0].set_title("rotor thrusts (dotted: commands; dashed: bounds; shaded: saturated)")
    axes[0, 0].legend(loc="best", fontsize=7, ncol=ROTORS_PER_QUADROTOR)
    axes[-1, 0].set(xlabel="time [s]")
    _save(fig, folder, "rotor_thrusts", written)


def write_sweep_plots(folder: Path, results: dict[str, list[Any]], plot: list[str]) -> list[Path]:
    """A sweep's convergence map over its ``plot`` columns (one or two), and histograms of its settle times and
    minimum tensions; ``results``: its rows column by column (cablesus.sweep.read_results)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cablesus.sweep import RunStatus

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    a, b = (plot + ["t_end"])[:2]  # one swept column: plotted against how far each run got
    fig, ax = plt.subplots(figsize=(6, 5))
    status = np.array(results["status"])
    for st in RunStatus:  # every status has its colour: none vanishes from the map
        sel = status == st.value
        if sel.any():
            ax.scatter(np.array(results[a])[sel], np.array(results[b], dtype=float)[sel], c=st.colour, s=25,
                       label=f"{st.value} ({sel.sum()})")
    ax.set(xlabel=a, ylabel=b if b != "t_end" else "time reached [s]",
           title="convergence map (region of attraction)")
    ax.legend(fontsize=8, loc="best")
    ax.grid(True, alpha=0.3)
    paths: list[Path] = []
    _save(fig, folder, "convergence_map", paths)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    settle = np.array([v for v in results["settle_time"] if v is not None and np.isfinite(v)])
    axes[0].hist(settle, bins=20, color="tab:blue")
    axes[0].set(xlabel="settle time [s]", ylabel="runs", title=f"settle time ({len(settle)} converged)")
    tmin = np.array([v for v in results["min_tension"] if v is not None and np.isfinite(v)])
    axes[1].hist(tmin, bins=20, color="tab:gray")
    axes[1].axvline(0, color="k", lw=0.8)
    axes[1].set(xlabel="min actual cable tension [N]", ylabel="runs",
                title="minimum tension (< 0: a rigid cable pushed)")
    _save(fig, folder, "histograms", paths)
    return paths
