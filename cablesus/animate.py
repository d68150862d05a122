"""3-D animation of plate, ball, cables and quadrotors (GIF with Pillow, MP4 with ffmpeg)."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np

from cablesus.layout import DIRECTION, P, X
from cablesus.outputs import atomic_write_bytes

PLATE_HALF = (0.18, 0.155)  # a 0.36 m x 0.31 m plate, the size J_p implies for m_p (docs/scenario.md)


def animate(path: Path, t: np.ndarray, x: np.ndarray, p: np.ndarray, frames: int = 120, fps: int = 20) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import animation

    path = Path(path)
    if path.suffix not in (".gif", ".mp4"):
        raise ValueError(f"--animate: {path.name}: the file must end in .gif or .mp4")
    if path.suffix == ".mp4" and shutil.which("ffmpeg") is None:
        raise ValueError("--animate: MP4 needs ffmpeg, which is not installed (use a .gif)")
    xs, ps = X.unpack(x), P.unpack(p)
    cables = X.of_kind(DIRECTION)
    idx = np.unique(np.linspace(0, len(t) - 1, min(frames, len(t))).astype(int))
    a, b = PLATE_HALF
    corners = np.array([[a, b, 0], [-a, b, 0], [-a, -b, 0], [a, -b, 0], [a, b, 0]])
    fig = plt.figure(figsize=(6, 6))
    ax = fig.add_subplot(projection="3d")

    def draw(n: int):
        ax.cla()
        o, R = xs["o_p"][n], xs["R_p"][n]
        plate = o + corners @ R.T
        ax.plot(plate[:, 0], plate[:, 1], plate[:, 2], color="tab:gray")
        rb = xs["r_b"][n]
        ball = o + R @ np.array([*rb, 0.0])
        off = max(abs(rb[0]) - a, abs(rb[1]) - b)
        if off > 0:  # the model's plate is an unbounded plane: draw it out to the ball, dashed
            ea, eb = max(a, abs(rb[0])), max(b, abs(rb[1]))
            plane = o + np.array([[ea, eb, 0], [-ea, eb, 0], [-ea, -eb, 0], [ea, -eb, 0], [ea, eb, 0]]) @ R.T
            ax.plot(plane[:, 0], plane[:, 1], plane[:, 2], color="tab:gray", ls="--", lw=0.8)
        ax.scatter(*ball, color="tab:red", s=40)
        for i in range(len(cables)):
            att = o + R @ ps[f"x_{i}"]
            quad = att + ps[f"l_{i}"][0] * xs[f"q_{i}"][n]
            ax.plot(*np.column_stack([att, quad]), color="k", lw=1)
            ax.scatter(*quad, color="tab:blue", s=30)
            axis = quad + 0.3 * xs[f"R_{i}"][n][:, 2]
            ax.plot(*np.column_stack([quad, axis]), color="tab:blue", lw=2)
        span = 1.6
        note = f"\nball {off:.2f} m off the drawn plate (on its plane, dashed)" if off > 0 else ""
        ax.set(xlim=(o[0] - span, o[0] + span), ylim=(o[1] - span, o[1] + span), zlim=(o[2] - span, o[2] + span),
               xlabel="x [m]", ylabel="y [m]", zlabel="z [m]", title=f"t = {t[n]:.2f} s (view follows the plate){note}")
        return []

    anim = animation.FuncAnimation(fig, lambda j: draw(idx[j]), frames=len(idx), blit=False)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / f"anim{path.suffix}"
        writer = animation.PillowWriter(fps=fps) if path.suffix == ".gif" else animation.FFMpegWriter(fps=fps)
        anim.save(out, writer=writer)
        plt.close(fig)
        atomic_write_bytes(path, out.read_bytes())
    return path
