"""3-D animation of plate, ball, cables and quadrotors (GIF with Pillow, MP4 with ffmpeg).

The artists are made once and only their data change per frame, and each
frame is drawn once (matplotlib's FuncAnimation draws every frame twice).
GIF frames are rendered in worker processes, a share of the frames each, and
quantized there; the parent only writes the file.  Rendering is
deterministic, so the frames do not depend on how they were shared out.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from cablesus.layout import DIRECTION, for_state
from cablesus.output.outputs import atomic_write_bytes

PLATE_HALF = (0.18, 0.155)  # a 0.36 m x 0.31 m plate, the size J_p implies for m_p (docs/scenario.md)
SPAN = 1.6  # half-width of the view around the plate's centre, m
DPI = 100


class Scene:
    """One figure with every artist of the animation; ``show(n)`` moves them to frame n."""

    def __init__(self, t: np.ndarray, x: np.ndarray, p: np.ndarray, cables: dict | None = None) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        lay = for_state(x.shape[1])
        self.t, self.xs, self.ps = t, lay.x.unpack(x), lay.p.unpack(p)
        self.directions = lay.x.of_kind(DIRECTION)
        self.cable_state = cables  # a slack-cable run's cable state: a slack cable is drawn dashed, at its distance
        from cablesus.output.readouts import quad_positions

        self.quad_pos = quad_positions(x, p, cables)  # (n, N, 3): the simulator's, at each state
        self.fig = plt.figure(figsize=(6, 6), dpi=DPI)
        ax = self.ax = self.fig.add_subplot(projection="3d")
        ax.set(xlabel="x [m]", ylabel="y [m]", zlabel="z [m]")
        ax.locator_params(nbins=4)  # tick labels are most of a 3-D frame's drawing time
        self.plate, = ax.plot([], [], [], color="tab:gray")
        self.plane, = ax.plot([], [], [], color="tab:gray", ls="--", lw=0.8)
        self.ball, = ax.plot([], [], [], "o", color="tab:red", ms=6)
        self.lines = [ax.plot([], [], [], color="k", lw=1)[0] for _ in self.directions]
        self.quads = [ax.plot([], [], [], "o", color="tab:blue", ms=5)[0] for _ in self.directions]
        self.axes = [ax.plot([], [], [], color="tab:blue", lw=2)[0] for _ in self.directions]
        self.title = ax.set_title("")

    @staticmethod
    def _set(line, pts: np.ndarray) -> None:
        pts = np.atleast_2d(pts)
        line.set_data_3d(pts[:, 0], pts[:, 1], pts[:, 2])

    def show(self, n: int) -> None:
        xs, ps = self.xs, self.ps
        a, b = PLATE_HALF
        o, R = xs["o_p"][n], xs["R_p"][n]
        rect = lambda ea, eb: o + np.array([[ea, eb, 0], [-ea, eb, 0], [-ea, -eb, 0], [ea, -eb, 0],  # noqa: E731
                                            [ea, eb, 0]]) @ R.T
        self._set(self.plate, rect(a, b))
        rb = xs["r_b"][n]
        off = max(abs(rb[0]) - a, abs(rb[1]) - b)
        # the model's plate is an unbounded plane: when the ball leaves the drawn plate, draw the plane to it
        self._set(self.plane, rect(max(a, abs(rb[0])), max(b, abs(rb[1]))) if off > 0 else np.full((1, 3), np.nan))
        self._set(self.ball, o + R @ np.array([*rb, 0.0]))
        for i, (line, quad, axis) in enumerate(zip(self.lines, self.quads, self.axes)):
            att, q = o + R @ ps[f"x_{i}"], self.quad_pos[n, i]
            self._set(line, np.stack([att, q]))
            line.set_linestyle("-" if self.cable_state is None or self.cable_state["cable_taut"][n, i] else ":")
            self._set(quad, q)
            self._set(axis, np.stack([q, q + 0.3 * xs[f"R_{i}"][n][:, 2]]))
        self.ax.set(xlim=(o[0] - SPAN, o[0] + SPAN), ylim=(o[1] - SPAN, o[1] + SPAN),
                    zlim=(o[2] - SPAN, o[2] + SPAN))
        note = f"\nball {off:.2f} m off the drawn plate (on its plane, dashed)" if off > 0 else ""
        self.title.set_text(f"t = {self.t[n]:.2f} s (view follows the plate){note}")

    def rgb(self, n: int) -> np.ndarray:
        self.show(n)
        self.fig.canvas.draw()
        return np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()


def _render_gif_frames(t: np.ndarray, x: np.ndarray, p: np.ndarray, frames: list[int], cables=None) -> list:
    """Worker: the given frames as palette images (Pillow's fast octree, no dithering)."""
    from PIL import Image

    scene = Scene(t, x, p, cables)
    return [Image.fromarray(scene.rgb(n)).quantize(256, method=Image.Quantize.FASTOCTREE,
                                                   dither=Image.Dither.NONE) for n in frames]


def frame_indices(n_states: int, frames: int) -> np.ndarray:
    return np.unique(np.linspace(0, n_states - 1, min(frames, n_states)).astype(int))


def animate(path: Path, t: np.ndarray, x: np.ndarray, p: np.ndarray, frames: int = 120, fps: int = 20,
            workers: int | None = None, cables: dict | None = None) -> Path:
    path = Path(path)
    if path.suffix not in (".gif", ".mp4"):
        raise ValueError(f"--animate: {path.name}: the file must end in .gif or .mp4")
    if path.suffix == ".mp4" and shutil.which("ffmpeg") is None:
        raise ValueError("--animate: MP4 needs ffmpeg, which is not installed (use a .gif)")
    idx = frame_indices(len(t), frames).tolist()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / f"anim{path.suffix}"
        if path.suffix == ".gif":
            workers = max(1, min(workers or os.cpu_count() or 1, 4, len(idx)))
            shares = [idx[j::workers] for j in range(workers)]
            if workers == 1:
                parts = [_render_gif_frames(t, x, p, idx, cables)]
            else:
                from concurrent.futures import ProcessPoolExecutor
                from multiprocessing import get_context

                with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
                    parts = list(pool.map(_render_gif_frames, *zip(*[(t, x, p, s, cables) for s in shares])))
            images = [None] * len(idx)
            for j, part in enumerate(parts):
                images[j::workers] = part
            images[0].save(out, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
        else:
            from matplotlib import animation

            scene = Scene(t, x, p, cables)
            writer = animation.FFMpegWriter(fps=fps)
            with writer.saving(scene.fig, str(out), DPI):
                for n in idx:
                    scene.show(n)
                    writer.grab_frame()
        atomic_write_bytes(path, out.read_bytes())
    return path
